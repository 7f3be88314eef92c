//! The probe's state machine ([`Prober`]) on virtual buses in lockstep with simulated devices:
//! rigs built wrong in ways the daemon's flags do not cover, deterministically and without
//! sleeping; and that the probe only ever sends reads.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex};
use std::time::Duration;

use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::PlantConfig;
use cdcr_rig::CanFrame;
use cdcr_rig::bus::{BusState, CanBus, VirtualBus, VirtualEndpoint};
use cdcr_rig::imu::mti::{ByteOrder, MtiConfig};
use cdcr_rig::probe::{BusLayout, BusReport, BusRole, ProbeOptions, ProbeReport, Prober, Severity};
use cdcr_rig::select::{RigConfig, ServoProtocol};
use cdcr_rig::servo::Spool;
use cdcr_rig::servo::cia402::{Cia402Config, SdoRequest, SdoRequestKind};
use cdcr_rig::servo::sca::{Request, ScaCodec, ScaConfig};
use cdcr_rig::sim::SimServo;
use cdcr_rig::sim::cia402_drive::SimCia402Drive;
use cdcr_rig::sim::mti::SimMti;
use cdcr_rig::sim::rig::SimRig;
use cdcr_rig::sim::sca_servo::SimScaServo;

/// The lab rig's devices on two virtual buses, before any is attached.
struct Bench {
    sim: SimRig,
    servo_bus: VirtualBus,
    imu_bus: VirtualBus,
    servo: VirtualEndpoint,
    imu: VirtualEndpoint,
}

fn bench(plant: &PlantConfig) -> Bench {
    let servo_bus = VirtualBus::new();
    let imu_bus = VirtualBus::new();
    Bench {
        servo: servo_bus.endpoint(),
        imu: imu_bus.endpoint(),
        sim: SimRig::new(
            plant,
            RobotGeometry::default(),
            1,
            servo_bus.clone(),
            imu_bus.clone(),
        )
        .unwrap(),
        servo_bus,
        imu_bus,
    }
}

fn lab() -> PlantConfig {
    PlantConfig::preset("lab").unwrap()
}

fn sca(id: u8) -> SimScaServo {
    SimScaServo::new(&ScaConfig {
        id: u32::from(id),
        ..ScaConfig::default()
    })
}

/// Whether a frame the probe sent is a read: SCA `00`, `2B`, `55`, `FF`, `94`, `06`; an SDO
/// upload.
fn is_read(protocol: ServoProtocol, frame: &CanFrame) -> bool {
    match protocol {
        ServoProtocol::Sca => {
            let codec = ScaCodec::new(frame.id(), 0x0A).unwrap();
            matches!(
                codec.decode_request(frame),
                Ok(Request::Heartbeat
                    | Request::ReadPower
                    | Request::ReadMode
                    | Request::ReadAlarms
                    | Request::ReadCombined
                    | Request::ReadPosition)
            )
        }
        ServoProtocol::Cia402 => matches!(
            SdoRequest::decode(frame),
            Ok((
                _,
                SdoRequest {
                    kind: SdoRequestKind::Upload,
                    ..
                }
            ))
        ),
    }
}

/// Runs a probe of `config` on the bench in 1 ms steps of simulated time.
fn run(bench: &mut Bench, config: &RigConfig, options: ProbeOptions) -> ProbeReport {
    let layout = BusLayout {
        servo: "can0".into(),
        imu: "can1".into(),
    };
    let mut prober = Prober::new("lockstep", config, layout, options).unwrap();
    let mut sent = [0u64; 2];
    let mut t = Duration::ZERO;
    let step = Duration::from_millis(1);
    for _ in 0..20_000 {
        while let Some((role, frame)) = prober.poll_transmit(t) {
            assert!(is_read(config.servo, &frame), "the probe sent {frame}");
            let (bus, n) = match role {
                BusRole::Servo => (&mut bench.servo, &mut sent[0]),
                BusRole::Imu => (&mut bench.imu, &mut sent[1]),
            };
            bus.send(&frame).unwrap();
            *n += 1;
        }
        for (role, bus) in [
            (BusRole::Servo, &mut bench.servo),
            (BusRole::Imu, &mut bench.imu),
        ] {
            while let Some(frame) = bus.try_recv().unwrap() {
                prober.handle_frame(role, &frame, t);
            }
        }
        if prober.is_done(t) {
            break;
        }
        bench.sim.advance(step.as_secs_f64());
        t += step;
    }
    assert!(prober.is_done(t), "the probe ends");
    let buses = [("can0", "servos", sent[0]), ("can1", "imu", sent[1])]
        .into_iter()
        .map(|(name, role, sent)| BusReport {
            name: name.into(),
            role: role.into(),
            state: Some(BusState::ErrorActive),
            error: None,
            received: 0,
            sent,
        })
        .collect();
    prober.finish(t, buses)
}

fn options() -> ProbeOptions {
    ProbeOptions {
        listen: Duration::from_millis(300),
        ..ProbeOptions::default()
    }
}

/// The codes of the findings of `severity`.
fn codes(report: &ProbeReport, severity: Severity) -> Vec<&'static str> {
    let mut codes: Vec<_> = report
        .findings
        .iter()
        .filter(|f| f.severity == severity)
        .map(|f| f.code)
        .collect();
    codes.sort_unstable();
    codes
}

fn message<'a>(report: &'a ProbeReport, code: &str) -> &'a str {
    report
        .findings
        .iter()
        .find(|f| f.code == code)
        .map_or("", |f| f.message.as_str())
}

/// The four SCA servos of the lab rig and its MTi; returns the servos.
fn lab_rig(bench: &mut Bench) -> Vec<Arc<Mutex<SimScaServo>>> {
    let servos = (1..=4)
        .map(|id| bench.sim.add_servo(sca(id), Spool::default()).unwrap())
        .collect();
    bench.sim.set_imu(SimMti::new(&MtiConfig::default()));
    servos
}

#[test]
fn the_lab_rig_in_lockstep_is_all_there_and_only_read() {
    let mut bench = bench(&lab());
    lab_rig(&mut bench);
    let options = ProbeOptions {
        scan: true,
        ..options()
    };
    let report = run(&mut bench, &RigConfig::default(), options);
    assert_eq!(report.exit_code(), 0, "{report}");
    assert!(report.findings.is_empty(), "{report}");
    // 20 reads and 251 scan heartbeats; the MTi's rate over 40 groups is exact in lockstep.
    assert_eq!(report.buses[0].sent, 20 + 251);
    let rate = report.imu.rate_hz.unwrap();
    assert!((rate - 100.0).abs() < 3.0, "{rate}");
}

#[test]
fn a_cia402_rig_in_lockstep_is_all_there_and_only_read() {
    let mut bench = bench(&lab());
    for node in 1..=4 {
        let drive = SimCia402Drive::new(&Cia402Config::for_node(node)).without(&[0x1016]);
        bench.sim.add_servo(drive, Spool::default()).unwrap();
    }
    bench.sim.set_imu(SimMti::new(&MtiConfig::default()));
    let config = RigConfig {
        servo: ServoProtocol::Cia402,
        ..RigConfig::default()
    };
    let options = ProbeOptions {
        scan: true,
        ..options()
    };
    let report = run(&mut bench, &config, options);
    assert_eq!(report.exit_code(), 0, "{report}");
    // A drive without a heartbeat consumer cannot notice a dead host: a warning.
    assert_eq!(
        codes(&report, Severity::Warning),
        ["no-heartbeat-consumer"; 4]
    );
    assert!(report.unconfigured.is_empty(), "{report}");
}

#[test]
fn a_servo_on_the_imu_bus_is_found_there() {
    let mut bench = bench(&lab());
    for id in 1..=3 {
        bench.sim.add_servo(sca(id), Spool::default()).unwrap();
    }
    bench.imu_bus.attach(Arc::new(Mutex::new(sca(4))));
    bench.sim.set_imu(SimMti::new(&MtiConfig::default()));
    let report = run(&mut bench, &RigConfig::default(), options());
    assert_eq!(report.exit_code(), 1, "{report}");
    assert_eq!(codes(&report, Severity::Error), ["servo-on-imu-bus"]);
    let s = &report.servos[3];
    assert!(!s.present);
    assert_eq!(s.bus.as_deref(), Some("can1"));
    assert_eq!(
        s.sca.as_ref().and_then(|s| s.online),
        Some(true),
        "read there"
    );
    assert!(report.imu.present, "the MTi is unharmed");
}

#[test]
fn two_actuators_with_one_id_are_a_duplicate() {
    let mut bench = bench(&lab());
    lab_rig(&mut bench);
    bench.servo_bus.attach(Arc::new(Mutex::new(sca(2))));
    let report = run(&mut bench, &RigConfig::default(), options());
    assert_eq!(report.exit_code(), 1, "{report}");
    assert_eq!(codes(&report, Severity::Error), ["duplicate-id"]);
    let f = report
        .findings
        .iter()
        .find(|f| f.code == "duplicate-id")
        .unwrap();
    assert_eq!(f.device.as_deref(), Some("servo 2"));
}

#[test]
fn an_mti_at_another_rate_is_an_error() {
    let mut plant = lab();
    plant.imu.rate = 50.0;
    let mut bench = bench(&plant);
    lab_rig(&mut bench);
    let report = run(&mut bench, &RigConfig::default(), options());
    assert_eq!(report.exit_code(), 1, "{report}");
    assert_eq!(codes(&report, Severity::Error), ["imu-rate"]);
    assert!(
        message(&report, "imu-rate").contains("expects 100 Hz"),
        "{report}"
    );
    let rate = report.imu.rate_hz.unwrap();
    assert!((rate - 50.0).abs() < 3.0, "{rate}");
}

#[test]
fn the_wrong_byte_order_shows_in_the_quaternion_and_status() {
    let mut bench = bench(&lab());
    for id in 1..=4 {
        bench.sim.add_servo(sca(id), Spool::default()).unwrap();
    }
    bench.sim.set_imu(SimMti::new(&MtiConfig {
        byte_order: ByteOrder::LittleEndian,
        ..MtiConfig::default()
    }));
    let report = run(&mut bench, &RigConfig::default(), options());
    assert_eq!(report.exit_code(), 0, "warnings only: {report}");
    assert_eq!(
        codes(&report, Severity::Warning),
        ["imu-quaternion", "imu-status"]
    );
    assert!(message(&report, "imu-quaternion").contains("byte_order"));
}

#[test]
fn alarms_strangers_and_another_host_are_reported() {
    let mut bench = bench(&lab());
    let servos = lab_rig(&mut bench);
    servos[0].lock().unwrap().raise_fault(0x0200);
    // A frame nobody configured, and a bridge asking servo 2 for its position.
    bench
        .servo_bus
        .inject(CanFrame::new(0x123, &[0xDE, 0xAD]).unwrap());
    bench
        .servo_bus
        .inject(CanFrame::new(0x002, &[0x94]).unwrap());
    let report = run(&mut bench, &RigConfig::default(), options());
    assert_eq!(report.exit_code(), 1, "{report}");
    assert_eq!(codes(&report, Severity::Error), ["servo-alarm"]);
    assert!(
        message(&report, "servo-alarm").contains("position step over one turn ignored"),
        "{report}"
    );
    // Servo 2's reply to the other host is not taken for a second device with its id.
    assert_eq!(
        codes(&report, Severity::Warning),
        ["foreign-frames", "other-host"]
    );
    assert_eq!(report.foreign.len(), 1);
    assert_eq!(report.foreign[0].last, "123#DEAD");
}
