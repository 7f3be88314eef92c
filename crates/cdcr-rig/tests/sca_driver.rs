//! The SCA driver against the simulated QDD-NU80-6 on a virtual bus.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cdcr_rig::bus::{BusState, CanBus, VirtualBus, VirtualEndpoint};
use cdcr_rig::servo::Actuator;
use cdcr_rig::servo::sca::{ScaConfig, ScaServo};
use cdcr_rig::sim::SimServo;
use cdcr_rig::sim::sca_servo::SimScaServo;
use cdcr_rig::{BusError, CanFrame, RigError};

struct Rig {
    bus: VirtualBus,
    sim: Arc<Mutex<SimScaServo>>,
    servo: ScaServo<VirtualEndpoint>,
}

fn rig(config: ScaConfig) -> Rig {
    let bus = VirtualBus::new();
    let sim = Arc::new(Mutex::new(SimScaServo::new(&config)));
    bus.attach(sim.clone());
    let servo = ScaServo::new(bus.endpoint(), config).expect("valid configuration");
    Rig { bus, sim, servo }
}

impl Rig {
    fn sim(&self) -> std::sync::MutexGuard<'_, SimScaServo> {
        self.sim.lock().expect("simulated servo lock")
    }

    /// The plant: the motor reaches whatever the drive holds, at `speed` turns/s.
    fn settle(&self, speed: f64, current: f64) {
        let mut sim = self.sim();
        if let Some(t) = sim.target() {
            sim.set_feedback(t, speed, current);
        }
    }
}

#[test]
fn enables_holding_position_and_follows_targets() {
    let mut r = rig(ScaConfig::default());
    r.sim().set_feedback(-3.25, 0.0, 0.0);
    assert_eq!(r.sim().target(), None);
    r.servo.enable().unwrap();
    assert!(r.sim().enabled());
    assert_eq!(r.sim().target(), Some(-3.25));
    let mut turns = -3.25;
    for k in 0..40 {
        turns += 0.4;
        r.servo.set_target(turns).unwrap();
        let held = r.sim().target().unwrap();
        assert!((held - turns).abs() < 1e-7, "step {k}: drive holds {held}");
        r.settle(12.0, 4.5);
        let reading = r.servo.read().unwrap();
        // The combined read's resolution: 2⁻¹⁶ turn, 2⁻¹⁴ of the full scales.
        assert!((reading.position - turns).abs() <= 1.0 / 65536.0);
        assert!((reading.speed - 12.0).abs() <= 100.0 / 16384.0);
        assert!((reading.current.unwrap() - 4.5).abs() <= 33.0 / 16384.0);
        assert!(reading.enabled);
        assert_eq!(reading.alarms, 0);
    }
    assert_eq!(r.sim().alarms().0, 0);
    assert_eq!(r.servo.stats().malformed, 0);
    r.servo.disable().unwrap();
    assert!(!r.sim().enabled());
    assert_eq!(r.sim().target(), None);
}

#[test]
fn separate_reads_carry_iq24() {
    let mut r = rig(ScaConfig {
        combined_read: false,
        ..ScaConfig::default()
    });
    r.sim().set_feedback(10.123_456_7, -2.0, 1.0);
    r.servo.enable().unwrap();
    let reading = r.servo.read().unwrap();
    assert!((reading.position - 10.123_456_7).abs() < 1e-7);
    assert!((reading.speed + 2.0).abs() < 1e-5);
    assert!((reading.current.unwrap() - 1.0).abs() < 1e-5);
}

#[test]
fn refuses_steps_the_drive_would_ignore_and_targets_beyond_limits() {
    let mut r = rig(ScaConfig::default());
    r.servo.enable().unwrap();
    let sent = r.servo.stats().sent;
    let err = r.servo.set_target(1.5).unwrap_err();
    assert!(matches!(err, RigError::OutOfRange { .. }), "{err}");
    assert_eq!(r.servo.stats().sent, sent, "nothing may be sent");
    assert_eq!(r.sim().target(), Some(0.0));
    assert!(matches!(
        r.servo.set_target(f64::NAN),
        Err(RigError::OutOfRange { .. })
    ));
    // Walk up to the edge of the multi-turn range, then past it.
    let mut turns: f64 = 0.0;
    while turns < 126.5 {
        turns += 0.9;
        r.servo.set_target(turns.min(127.0)).unwrap();
        r.settle(0.0, 0.0);
        r.servo.read().unwrap();
    }
    assert!(matches!(
        r.servo.set_target(127.5),
        Err(RigError::OutOfRange { .. })
    ));
    // The simulated drive enforces the rule too, should a target get through.
    let mut ep = r.bus.endpoint();
    ep.send(&CanFrame::new(1, &[0x0A, 0x00, 0x00, 0x00, 0x00]).unwrap())
        .unwrap();
    assert_eq!(r.sim().ignored_steps(), 1);
    assert_eq!(r.sim().alarms().0, 0x0200);
    let err = r.servo.poll().unwrap_err();
    match err {
        RigError::Alarm { code, text, .. } => {
            assert_eq!(code, 0x0200);
            assert_eq!(text, "position step over one turn ignored");
        }
        other => panic!("expected an alarm, got {other}"),
    }
}

#[test]
fn set_target_needs_enable() {
    let mut r = rig(ScaConfig::default());
    assert!(matches!(
        r.servo.set_target(0.0),
        Err(RigError::State { .. })
    ));
}

#[test]
fn a_silent_servo_times_out_without_hanging() {
    let mut r = rig(ScaConfig::default());
    r.servo.enable().unwrap();
    r.sim().set_silent(true);
    let start = Instant::now();
    let err = r.servo.read().unwrap_err();
    let took = start.elapsed();
    match &err {
        RigError::Timeout {
            expected,
            timeout_ms,
            device,
        } => {
            assert_eq!(*timeout_ms, 20);
            assert_eq!(expected, "reply to 0x94");
            assert_eq!(device, "SCA 0x01");
        }
        other => panic!("expected a timeout, got {other}"),
    }
    assert!(took >= Duration::from_millis(20));
    assert!(took < Duration::from_secs(1), "took {took:?}");
    assert!(matches!(r.servo.poll(), Err(RigError::Timeout { .. })));
    // Never powered off by the driver: enable of a silent servo also times out.
    let mut other = ScaServo::new(r.bus.endpoint(), ScaConfig::default()).unwrap();
    assert!(matches!(other.enable(), Err(RigError::Timeout { .. })));
    // Back to life.
    r.sim().set_silent(false);
    r.servo.poll().unwrap();
    r.servo.read().unwrap();
}

#[test]
fn poll_heartbeats_at_the_configured_interval() {
    let mut r = rig(ScaConfig {
        heartbeat_interval_ms: 60_000,
        ..ScaConfig::default()
    });
    r.servo.poll().unwrap();
    // The heartbeat and the alarm read.
    assert_eq!(r.servo.stats().sent, 2);
    r.servo.poll().unwrap();
    assert_eq!(r.servo.stats().sent, 2);
    let mut quiet = rig(ScaConfig {
        poll_alarms: false,
        heartbeat_interval_ms: 1,
        ..ScaConfig::default()
    });
    quiet.servo.poll().unwrap();
    assert_eq!(quiet.servo.stats().sent, 1);
    std::thread::sleep(Duration::from_millis(3));
    quiet.servo.poll().unwrap();
    assert_eq!(quiet.servo.stats().sent, 2);
}

#[test]
fn faults_are_decoded_block_enable_and_clear() {
    let mut r = rig(ScaConfig::default());
    r.servo.enable().unwrap();
    r.sim().raise_fault(0x0008 | 0x0004);
    let err = r.servo.poll().unwrap_err();
    match &err {
        RigError::Alarm { code, text, device } => {
            assert_eq!(*code, 0x000C);
            assert_eq!(text, "locked rotor, over-temperature");
            assert_eq!(device, "SCA 0x01");
        }
        other => panic!("expected an alarm, got {other}"),
    }
    // The fault powered the drive off, and the driver noticed.
    let reading = r.servo.read().unwrap();
    assert!(!reading.enabled);
    assert_eq!(reading.alarms, 0x000C);
    assert!(matches!(
        r.servo.enable(),
        Err(RigError::Alarm { code: 0x000C, .. })
    ));
    assert!(!r.sim().enabled());
    r.servo.clear_faults().unwrap();
    r.servo.enable().unwrap();
    assert!(r.sim().enabled());
    // Or cleared by enable when configured to.
    let mut auto = rig(ScaConfig {
        clear_alarms_on_enable: true,
        ..ScaConfig::default()
    });
    auto.sim().raise_fault(0x0080);
    auto.servo.enable().unwrap();
    assert!(auto.sim().alarms().is_empty());
}

#[test]
fn malformed_and_foreign_frames_are_counted_and_dropped() {
    let mut r = rig(ScaConfig::default());
    r.sim().set_feedback(0.25, 0.0, 0.0);
    r.servo.enable().unwrap();
    let before = r.servo.stats();
    // A combined reply three bytes short, an unknown command, a bad status byte, and traffic
    // for another node, all on the bus before the next request.
    r.bus.inject(CanFrame::new(1, &[0x94, 0x01, 0x02]).unwrap());
    r.bus.inject(CanFrame::new(1, &[0x33, 0x00]).unwrap());
    r.bus.inject(CanFrame::new(1, &[0x2A, 0x09]).unwrap());
    r.bus.inject(CanFrame::new(0x123, &[0x94]).unwrap());
    let reading = r.servo.read().unwrap();
    assert!((reading.position - 0.25).abs() < 1e-4);
    let after = r.servo.stats();
    assert_eq!(after.malformed - before.malformed, 3);
    assert_eq!(after.foreign - before.foreign, 1);
    // The simulated drive counted the same junk as malformed requests, answering none.
    assert_eq!(r.sim().malformed(), 3);
}

#[test]
fn geared_units_and_drive_limits() {
    let config = ScaConfig {
        turns_per_unit: 6.0,
        drive_limits: Some([-30.0, 42.0]),
        ..ScaConfig::default()
    };
    let mut r = rig(config);
    r.sim().set_feedback(12.0, 0.0, 0.0);
    r.servo.enable().unwrap();
    // The drive got its limits in its own units: 42 / 6 = 7, −30 / 6 = −5.
    let (limits, on) = r.sim().position_limits();
    assert!(on);
    assert_eq!(limits, [-5.0, 7.0]);
    // 5 motor turns is 5/6 of the drive's turn: allowed.
    r.servo.set_target(17.0).unwrap();
    assert!((r.sim().target().unwrap() - 17.0).abs() < 1e-6);
    r.settle(0.0, 0.0);
    r.servo.read().unwrap();
    // 7 motor turns is more than one of the drive's turns.
    assert!(r.servo.set_target(24.0).is_err());
    // Beyond the configured limits.
    let mut turns: f64 = 17.0;
    while turns < 41.0 {
        turns += 5.0;
        r.servo.set_target(turns.min(42.0)).unwrap();
        r.settle(0.0, 0.0);
        r.servo.read().unwrap();
    }
    assert!(matches!(
        r.servo.set_target(42.5),
        Err(RigError::OutOfRange { .. })
    ));
}

#[test]
fn stop_holds_the_present_position() {
    let mut r = rig(ScaConfig::default());
    r.servo.enable().unwrap();
    r.servo.set_target(0.8).unwrap();
    // The motor is on its way, at 0.3.
    r.sim().set_feedback(0.3, 5.0, 2.0);
    r.servo.stop().unwrap();
    assert!((r.sim().target().unwrap() - 0.3).abs() < 1e-4);
}

#[test]
fn bus_off_is_a_bus_error() {
    let mut r = rig(ScaConfig::default());
    r.bus.set_state(BusState::BusOff);
    assert!(matches!(
        r.servo.read(),
        Err(RigError::Bus(BusError::BusOff))
    ));
}

#[test]
fn refuses_broadcast_and_oversized_ids() {
    let bus = VirtualBus::new();
    for id in [0, 0x800] {
        let config = ScaConfig {
            id,
            ..ScaConfig::default()
        };
        assert!(matches!(
            ScaServo::new(bus.endpoint(), config),
            Err(RigError::Config(_))
        ));
    }
}

#[test]
fn two_servos_share_a_bus_by_id() {
    let bus = VirtualBus::new();
    let mut servos = Vec::new();
    let mut sims = Vec::new();
    for id in [1, 2] {
        let config = ScaConfig {
            id,
            ..ScaConfig::default()
        };
        let sim = Arc::new(Mutex::new(SimScaServo::new(&config)));
        sim.lock().unwrap().set_feedback(f64::from(id), 0.0, 0.0);
        bus.attach(sim.clone());
        sims.push(sim);
        servos.push(ScaServo::new(bus.endpoint(), config).unwrap());
    }
    for s in &mut servos {
        s.enable().unwrap();
    }
    servos[0].set_target(1.5).unwrap();
    servos[1].set_target(1.25).unwrap();
    assert_eq!(sims[0].lock().unwrap().target(), Some(1.5));
    assert_eq!(sims[1].lock().unwrap().target(), Some(1.25));
    // Each driver sees the other's traffic as foreign, never as its own.
    servos[0].read().unwrap();
    assert!(servos[0].stats().foreign > 0);
    assert_eq!(servos[0].stats().malformed, 0);
    assert_eq!(servos[1].name(), "SCA 0x02");
}
