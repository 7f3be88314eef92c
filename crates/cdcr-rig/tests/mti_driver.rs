//! The MTi driver against the simulated MTi-630 on a virtual bus.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use cdcr_core::estimate::ImuSample;
use cdcr_rig::bus::{VirtualBus, VirtualEndpoint};
use cdcr_rig::imu::mti::{MtiConfig, MtiImu, MtiMessageKind};
use cdcr_rig::imu::{ImuDriver, ImuMounting, ImuReading};
use cdcr_rig::sim::SimImu;
use cdcr_rig::sim::mti::SimMti;
use cdcr_rig::{CanFrame, RigError};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

struct Rig {
    bus: VirtualBus,
    sim: Arc<Mutex<SimMti>>,
    imu: MtiImu<VirtualEndpoint>,
}

fn rig(config: MtiConfig) -> Rig {
    let bus = VirtualBus::new();
    let sim = Arc::new(Mutex::new(SimMti::new(&config)));
    bus.attach(sim.clone());
    let imu = MtiImu::new(bus.endpoint(), config).expect("a valid configuration");
    Rig { bus, sim, imu }
}

impl Rig {
    /// One sample through the simulated sensor and the bus.
    fn send(&self, time: f64, sample: &ImuSample) {
        self.sim
            .lock()
            .expect("simulated IMU lock")
            .set_sample(time, sample);
        self.bus.tick(time);
    }
}

fn sample(axis_angle: [f64; 3], acceleration: [f64; 3]) -> ImuSample {
    ImuSample {
        interval: 0.01,
        orientation: UnitQuaternion::from_scaled_axis(Vector3::from(axis_angle))
            .to_rotation_matrix()
            .into_inner(),
        acceleration: Vector3::from(acceleration),
    }
}

fn orientation_error(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    Rotation3::from_matrix_unchecked(a.transpose() * b).angle()
}

fn samples() -> Vec<ImuSample> {
    vec![
        sample([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
        sample([0.3, -0.2, 0.1], [12.5, -40.0, 3.0]),
        sample([0.0, 1.2, 0.0], [-250.0, 80.0, 1000.0]),
        sample([-2.0, 0.5, 1.0], [0.7, 0.0, -0.3]),
        sample([0.0, 0.0, 3.1], [2000.0, -2000.0, 500.0]),
        sample([1.5, 1.5, -1.5], [-5.0, 5.0, -5.0]),
    ]
}

/// `ImuMounting::default().sample(reading)` gives back what went into the simulated sensor.
fn check_round_trip(sent: &ImuSample, reading: &ImuReading) {
    let back = ImuMounting::default()
        .sample(reading, sent.interval)
        .expect("orientation and free acceleration present");
    let angle = orientation_error(&sent.orientation, &back.orientation);
    assert!(angle < 1e-4, "orientation off by {angle} rad");
    let da = (back.acceleration - sent.acceleration).norm();
    assert!(da < 0.5, "acceleration off by {da} cm/s²");
    assert_eq!(back.interval, sent.interval);
}

#[test]
fn round_trip_with_the_default_group_rule() {
    let mut r = rig(MtiConfig::default());
    let samples = samples();
    let mut previous: Option<&ImuSample> = None;
    for (k, s) in samples.iter().enumerate() {
        let t = 0.01 * (k as f64 + 1.0);
        r.send(t, s);
        let reading = r.imu.poll().unwrap();
        match previous {
            // The first group stays open until the next one starts.
            None => assert!(reading.is_none()),
            Some(p) => {
                let reading = reading.expect("the previous group closed");
                check_round_trip(p, &reading);
                assert_eq!(reading.counter, Some(u16::try_from(k - 1).unwrap()));
                assert!((reading.sample_time.unwrap() - 0.01 * k as f64).abs() < 1e-9);
                assert_eq!(reading.status, Some(0x03));
            }
        }
        previous = Some(s);
    }
    assert_eq!(r.imu.stats().malformed, 0);
    assert_eq!(r.imu.stats().received, 7 * samples.len() as u64);
}

#[test]
fn round_trip_closing_on_the_last_message() {
    let mut r = rig(MtiConfig {
        group_end: Some(MtiMessageKind::RateOfTurn),
        ..MtiConfig::default()
    });
    for (k, s) in samples().iter().enumerate() {
        r.send(0.01 * k as f64, s);
        let reading = r.imu.poll().unwrap().expect("a reading each sample");
        check_round_trip(s, &reading);
        // At rest (free acceleration 0) the accelerometer feels 9.81 m/s² up.
        if k == 0 {
            let acc = reading.acceleration.unwrap();
            assert!((acc[2] - 9.81).abs() < 0.004);
        }
        assert!(r.imu.latest().is_some());
        r.imu.check_fresh().unwrap();
    }
}

#[test]
fn rate_of_turn_follows_the_orientation() {
    let mut r = rig(MtiConfig {
        group_end: Some(MtiMessageKind::RateOfTurn),
        ..MtiConfig::default()
    });
    // 0.01 rad about z in 0.01 s: 1 rad/s.
    r.send(0.0, &sample([0.0, 0.0, 0.5], [0.0; 3]));
    r.imu.poll().unwrap();
    r.send(0.01, &sample([0.0, 0.0, 0.51], [0.0; 3]));
    let rate = r.imu.poll().unwrap().unwrap().rate_of_turn.unwrap();
    assert!(rate[0].abs() < 2e-3 && rate[1].abs() < 2e-3);
    assert!((rate[2] - 1.0).abs() < 2e-3, "{rate:?}");
}

#[test]
fn stale_data_is_flagged() {
    let mut r = rig(MtiConfig {
        staleness_limit_ms: 20,
        group_end: Some(MtiMessageKind::RateOfTurn),
        ..MtiConfig::default()
    });
    // Nothing received yet: stale.
    assert!(matches!(
        r.imu.check_fresh(),
        Err(RigError::StaleImu { limit_ms: 20, .. })
    ));
    r.send(0.0, &samples()[1]);
    r.imu.poll().unwrap().unwrap();
    r.imu.check_fresh().unwrap();
    // The sensor goes quiet.
    r.sim.lock().unwrap().set_silent(true);
    r.send(0.01, &samples()[2]);
    assert_eq!(r.imu.poll().unwrap(), None);
    std::thread::sleep(Duration::from_millis(30));
    match r.imu.check_fresh() {
        Err(RigError::StaleImu { age_ms, limit_ms }) => {
            assert_eq!(limit_ms, 20);
            assert!(age_ms >= 30, "age {age_ms} ms");
        }
        other => panic!("expected stale IMU data, got {other:?}"),
    }
    let (_, age) = r.imu.latest().unwrap();
    assert!(age >= Duration::from_millis(30));
    // Back: fresh again.
    r.sim.lock().unwrap().set_silent(false);
    r.send(0.02, &samples()[3]);
    r.imu.poll().unwrap().unwrap();
    r.imu.check_fresh().unwrap();
}

#[test]
fn sensor_errors_are_reported_after_taking_in_the_group() {
    let mut r = rig(MtiConfig {
        group_end: Some(MtiMessageKind::RateOfTurn),
        ..MtiConfig::default()
    });
    r.sim.lock().unwrap().queue_error(0x01);
    r.send(0.0, &samples()[1]);
    match r.imu.poll() {
        Err(RigError::State { device, what }) => {
            assert_eq!(device, "MTi");
            assert!(what.contains("0x01"), "{what}");
            assert!(what.contains("output buffer overflow"), "{what}");
        }
        other => panic!("expected the sensor's error, got {other:?}"),
    }
    assert_eq!(r.imu.errors(), 1);
    check_round_trip(&samples()[1], &r.imu.latest().unwrap().0);
}

#[test]
fn malformed_and_foreign_frames_are_counted_and_dropped() {
    let mut r = rig(MtiConfig {
        group_end: Some(MtiMessageKind::RateOfTurn),
        ..MtiConfig::default()
    });
    // A quaternion two bytes short, a sample time with a stray byte, an SCA reply.
    r.bus
        .inject(CanFrame::new(0x021, &[0x7F, 0xFF, 0, 0, 0, 0]).unwrap());
    r.bus
        .inject(CanFrame::new(0x005, &[0, 0, 0, 0, 0]).unwrap());
    r.bus.inject(CanFrame::new(0x001, &[]).unwrap());
    r.bus.inject(CanFrame::new(0x601, &[0x94]).unwrap());
    r.bus
        .inject(CanFrame::new_extended(0x021, &[0x7F, 0xFF, 0, 0, 0, 0, 0, 0]).unwrap());
    r.send(0.0, &samples()[2]);
    let reading = r.imu.poll().unwrap().unwrap();
    check_round_trip(&samples()[2], &reading);
    let stats = r.imu.stats();
    assert_eq!(stats.malformed, 3);
    assert_eq!(stats.foreign, 2);
    assert_eq!(stats.received, 7);
}

#[test]
fn little_endian_microsecond_configuration_round_trips() {
    let mut r = rig(MtiConfig {
        byte_order: cdcr_rig::imu::mti::ByteOrder::LittleEndian,
        sample_time_unit: cdcr_rig::imu::mti::SampleTimeUnit::Microseconds,
        group_end: Some(MtiMessageKind::RateOfTurn),
        ..MtiConfig::default()
    });
    r.send(12.345_678, &samples()[4]);
    let reading = r.imu.poll().unwrap().unwrap();
    check_round_trip(&samples()[4], &reading);
    assert!((reading.sample_time.unwrap() - 12.345_678).abs() < 1e-9);
}

#[test]
fn refuses_clashing_identifiers() {
    let mut config = MtiConfig::default();
    config.ids.rate_of_turn = config.ids.acceleration;
    assert!(matches!(
        MtiImu::new(VirtualBus::new().endpoint(), config),
        Err(RigError::Config(_))
    ));
}

#[test]
fn every_reading_comes_out_in_order_when_polled_late() {
    // An estimator needs each sample, not only the newest: five groups arrive between two
    // polls (a 50 ms control period at 100 Hz).
    let mut r = rig(MtiConfig {
        group_end: Some(MtiMessageKind::RateOfTurn),
        ..MtiConfig::default()
    });
    for k in 1..=5u32 {
        r.send(0.01 * f64::from(k), &samples()[0]);
    }
    let mut times = Vec::new();
    while let Some(reading) = r.imu.poll().expect("no sensor error") {
        times.push(reading.sample_time.expect("a sample time"));
    }
    assert_eq!(times.len(), 5, "{times:?}");
    for (k, t) in times.iter().enumerate() {
        assert!((t - 0.01 * (k as f64 + 1.0)).abs() < 1e-4, "{times:?}");
    }
    assert_eq!(r.imu.poll().expect("no sensor error"), None);
}
