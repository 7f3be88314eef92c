//! The CiA 402 driver against the simulated drive on a virtual bus: enable, targets, reads,
//! heartbeat supervision, EMCY, fault reset, quick stop, silence and malformed traffic.

// Test helpers outside #[test] functions unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use cdcr_rig::bus::{CanBus, VirtualBus, VirtualEndpoint, VirtualNode};
use cdcr_rig::error::RigError;
use cdcr_rig::frame::CanFrame;
use cdcr_rig::servo::Actuator;
use cdcr_rig::servo::cia402::{
    Cia402Config, Cia402Servo, DriveState, NmtCommand, SdoValue, VelocityUnit,
};
use cdcr_rig::sim::SimServo;
use cdcr_rig::sim::cia402_drive::SimCia402Drive;

struct Rig {
    bus: VirtualBus,
    drive: Arc<Mutex<SimCia402Drive>>,
    servo: Cia402Servo<VirtualEndpoint>,
    /// Simulated time, s.
    t: f64,
}

impl Rig {
    fn new(config: Cia402Config) -> Self {
        let bus = VirtualBus::new();
        let drive = Arc::new(Mutex::new(SimCia402Drive::new(&config)));
        let node: Arc<Mutex<dyn VirtualNode>> = drive.clone();
        bus.attach(node);
        let servo = Cia402Servo::new(bus.endpoint(), config).unwrap();
        Self {
            bus,
            drive,
            servo,
            t: 0.0,
        }
    }

    fn drive(&self) -> MutexGuard<'_, SimCia402Drive> {
        self.drive.lock().unwrap()
    }

    /// Advances simulated time by one heartbeat period and polls the driver.
    fn tick_and_poll(&mut self) -> Result<(), RigError> {
        self.t += 0.02;
        self.bus.tick(self.t);
        self.servo.poll()
    }
}

/// Node 1 with a generous heartbeat timeout, so that a loaded test machine's pauses between
/// polls (wall-clock) do not fail tests about something else; the supervision tests use the
/// 100 ms default.
fn config() -> Cia402Config {
    Cia402Config {
        heartbeat_timeout_ms: 2000,
        ..Cia402Config::for_node(1)
    }
}

fn f(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn drain(endpoint: &mut VirtualEndpoint) -> Vec<CanFrame> {
    let mut out = Vec::new();
    while let Some(frame) = endpoint.try_recv().unwrap() {
        out.push(frame);
    }
    out
}

const CPT: f64 = 131_072.0;

#[test]
fn enable_reaches_operation_enabled_and_follows_a_target() {
    let mut rig = Rig::new(Cia402Config {
        profile_velocity: Some(2.0),
        profile_acceleration: Some(10.0),
        ..config()
    });
    rig.servo.enable().unwrap();
    {
        let drive = rig.drive();
        assert_eq!(drive.state(), DriveState::OperationEnabled);
        assert_eq!(drive.mode(), 1);
        assert_eq!(drive.heartbeat_period_ms(), 20);
        assert_eq!(drive.profile_velocity(), 262_144, "2 turns/s in counts/s");
        assert_eq!(drive.profile_acceleration(), 1_310_720);
        assert_eq!(drive.target(), Some(0.0), "holds where it is");
    }
    assert_eq!(
        rig.servo.rated_current_ma(),
        Some(10_000),
        "read from 0x6075"
    );
    rig.tick_and_poll().unwrap();
    let first = rig.servo.read().unwrap();
    assert!(first.enabled);
    assert_eq!(first.position, 0.0);

    rig.servo.set_target(2.5).unwrap();
    assert_eq!(rig.drive().target(), Some(2.5));
    assert_eq!(rig.drive().target_position(), 327_680);
    // The plant moves the motor toward the target; the driver reads each step.
    for step in 1..=10 {
        let position = 2.5 * f64::from(step) / 10.0;
        rig.drive().set_feedback(position, 2.5, 1.5);
        let reading = rig.servo.read().unwrap();
        assert!(
            (reading.position - position).abs() <= 0.5 / CPT,
            "{reading:?}"
        );
        assert_eq!(reading.speed, 2.5);
        assert_eq!(reading.current, Some(1.5));
        assert!(reading.enabled);
        assert_eq!(reading.alarms, 0);
        rig.tick_and_poll().unwrap();
    }
    let sw = rig.servo.statusword().unwrap();
    assert_ne!(sw & 0x0400, 0, "target reached at 2.5 turns");
    // A second target, backwards, replaces the first.
    rig.servo.set_target(-1.0).unwrap();
    assert_eq!(rig.drive().target(), Some(-1.0));
    assert_eq!(rig.servo.statusword().unwrap() & 0x0400, 0);
    assert_eq!(rig.servo.stats().malformed, 0);
    assert_eq!(rig.servo.stats().foreign, 0);
}

#[test]
fn enable_and_set_target_put_the_cia402_frames_on_the_bus() {
    let mut rig = Rig::new(config());
    let mut sniffer = rig.bus.endpoint();
    rig.servo.enable().unwrap();
    let frames = drain(&mut sniffer);
    let nmt: Vec<_> = frames.iter().filter(|f| f.id() == 0x000).collect();
    assert_eq!(nmt, [&f(0x000, &[0x80, 0x01]), &f(0x000, &[0x01, 0x01])]);
    let sent: Vec<_> = frames.iter().filter(|f| f.id() == 0x601).copied().collect();
    for expected in [
        // Heartbeat producer 20 ms, profile position mode.
        f(0x601, &[0x2B, 0x17, 0x10, 0x00, 0x14, 0x00, 0x00, 0x00]),
        f(0x601, &[0x2F, 0x60, 0x60, 0x00, 0x01, 0x00, 0x00, 0x00]),
    ] {
        assert!(sent.contains(&expected), "{expected} not in {sent:?}");
    }
    let controlwords: Vec<_> = sent
        .iter()
        .filter(|f| f.data()[..4] == [0x2B, 0x40, 0x60, 0x00])
        .copied()
        .collect();
    assert_eq!(
        controlwords,
        [
            f(0x601, &[0x2B, 0x40, 0x60, 0x00, 0x06, 0x00, 0x00, 0x00]),
            f(0x601, &[0x2B, 0x40, 0x60, 0x00, 0x07, 0x00, 0x00, 0x00]),
            f(0x601, &[0x2B, 0x40, 0x60, 0x00, 0x0F, 0x00, 0x00, 0x00]),
        ]
    );
    // Every request was answered on 0x581.
    let replies = frames.iter().filter(|f| f.id() == 0x581).count();
    assert_eq!(replies, sent.len());

    rig.servo.set_target(1.0).unwrap();
    let sent: Vec<_> = drain(&mut sniffer)
        .into_iter()
        .filter(|f| f.id() == 0x601)
        .collect();
    assert_eq!(
        sent,
        [
            f(0x601, &[0x40, 0x41, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00]),
            // 1 turn = 131072 counts = 0x00020000.
            f(0x601, &[0x23, 0x7A, 0x60, 0x00, 0x00, 0x00, 0x02, 0x00]),
            f(0x601, &[0x2B, 0x40, 0x60, 0x00, 0x3F, 0x00, 0x00, 0x00]),
            f(0x601, &[0x40, 0x41, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00]),
            f(0x601, &[0x2B, 0x40, 0x60, 0x00, 0x2F, 0x00, 0x00, 0x00]),
        ]
    );

    // Enabling an enabled drive keeps it powered: no shutdown on the way.
    rig.servo.enable().unwrap();
    let controlwords = drain(&mut sniffer)
        .into_iter()
        .filter(|f| f.id() == 0x601 && f.data()[..3] == [0x2B, 0x40, 0x60])
        .count();
    assert_eq!(controlwords, 0);
    assert_eq!(
        rig.drive().target(),
        Some(1.0),
        "the running target is kept"
    );
}

#[test]
fn a_bad_configuration_is_refused() {
    let bus = VirtualBus::new();
    for bad in [
        Cia402Config::for_node(0),
        Cia402Config::for_node(128),
        Cia402Config {
            counts_per_turn: 0.0,
            ..config()
        },
        Cia402Config {
            velocity_unit: VelocityUnit::PerTurnPerSecond(-1.0),
            ..config()
        },
        Cia402Config {
            heartbeat_timeout_ms: 20,
            ..config()
        },
        Cia402Config {
            sdo_timeout_ms: 0,
            ..config()
        },
        Cia402Config {
            profile_velocity: Some(f64::NAN),
            ..config()
        },
        Cia402Config {
            rated_current_ma: Some(0),
            ..config()
        },
    ] {
        assert!(
            matches!(
                Cia402Servo::new(bus.endpoint(), bad.clone()),
                Err(RigError::Config(_))
            ),
            "{bad:?}"
        );
    }
}

#[test]
fn the_configuration_deserialises_with_defaults() {
    let c: Cia402Config = serde_json::from_str(r#"{"node_id": 3}"#).unwrap();
    assert_eq!(c, Cia402Config::for_node(3));
    assert_eq!(c.counts_per_turn, 131_072.0);
    assert_eq!(c.sdo_timeout_ms, 50);
    assert_eq!(c.heartbeat_timeout_ms, 100);
    assert_eq!(c.heartbeat_producer_ms, 20);
    assert!(c.change_set_immediately);
    let c: Cia402Config = serde_json::from_str(
        r#"{"node_id": 4, "counts_per_turn": 10000, "velocity_unit": "rpm",
            "rated_current_ma": 3000, "profile_velocity": 5.0, "change_set_immediately": false}"#,
    )
    .unwrap();
    assert_eq!(c.velocity_unit, VelocityUnit::Rpm);
    assert_eq!(c.scaling().speed_turns_per_s(600), 10.0);
    let c: Cia402Config =
        serde_json::from_str(r#"{"velocity_unit": {"per_turn_per_second": 600.0}}"#).unwrap();
    assert_eq!(c.scaling().speed_turns_per_s(300), 0.5);
    assert!(serde_json::from_str::<Cia402Config>(r#"{"node": 3}"#).is_err());
}

#[test]
fn a_silent_drive_is_a_timeout_not_a_hang() {
    let mut rig = Rig::new(config());
    rig.drive().set_silent(true);
    let start = Instant::now();
    let err = rig.servo.enable().unwrap_err();
    let elapsed = start.elapsed();
    assert!(
        matches!(&err, RigError::Timeout { timeout_ms: 50, .. }),
        "{err}"
    );
    assert!(elapsed >= Duration::from_millis(50), "{elapsed:?}");
    assert!(elapsed < Duration::from_secs(30), "{elapsed:?}");
    for result in [
        rig.servo.read().map(|_| ()),
        rig.servo.set_target(1.0),
        rig.servo.stop(),
        rig.servo.disable(),
    ] {
        assert!(matches!(result, Err(RigError::Timeout { .. })));
    }
}

#[test]
fn an_overdue_heartbeat_is_a_timeout() {
    let mut rig = Rig::new(Cia402Config::for_node(1));
    rig.servo.enable().unwrap();
    for _ in 0..5 {
        rig.tick_and_poll().unwrap();
    }
    rig.drive().set_silent(true);
    std::thread::sleep(Duration::from_millis(150));
    let err = rig.tick_and_poll().unwrap_err();
    assert!(
        matches!(&err, RigError::Timeout { expected, timeout_ms: 100, .. } if expected == "heartbeat"),
        "{err}"
    );
    // Heartbeats back: healthy again.
    rig.drive().set_silent(false);
    rig.tick_and_poll().unwrap();
    assert_eq!(
        rig.servo.nmt_state(),
        Some(cdcr_rig::servo::cia402::NmtState::Operational)
    );
}

#[test]
fn no_heartbeat_at_all_after_enable_is_a_timeout() {
    let mut rig = Rig::new(Cia402Config::for_node(1));
    // Before enable nothing is supervised.
    rig.servo.poll().unwrap();
    rig.servo.enable().unwrap();
    std::thread::sleep(Duration::from_millis(150));
    assert!(matches!(rig.servo.poll(), Err(RigError::Timeout { .. })));
}

#[test]
fn an_emergency_is_decoded_and_a_fault_reset_recovers() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.drive().raise_fault(0x2310);
    let err = rig.tick_and_poll().unwrap_err();
    match err {
        RigError::Emergency {
            code,
            register,
            ref text,
            ..
        } => {
            assert_eq!(code, 0x2310);
            assert_eq!(register, 0x03);
            assert_eq!(text, "continuous overcurrent");
        }
        other => panic!("{other}"),
    }
    assert_eq!(rig.servo.last_emergency().map(|e| e.code), Some(0x2310));
    // Only the first report is an error; the drive stays in FAULT, which read() reports.
    rig.tick_and_poll().unwrap();
    let err = rig.servo.read().unwrap_err();
    assert!(
        matches!(&err, RigError::Emergency { code: 0x2310, register: 0x03, text, .. } if text.contains("FAULT")),
        "{err}"
    );
    assert!(matches!(
        rig.servo.set_target(1.0),
        Err(RigError::Emergency { code: 0x2310, .. })
    ));
    assert_eq!(rig.drive().state(), DriveState::Fault);

    rig.servo.clear_faults().unwrap();
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    assert_eq!(rig.drive().controlword(), 0x0000);
    // The "error reset" EMCY is not an error.
    rig.tick_and_poll().unwrap();
    let reading = rig.servo.read().unwrap();
    assert!(!reading.enabled);
    assert_eq!(reading.alarms, 0);

    rig.servo.enable().unwrap();
    assert_eq!(rig.drive().state(), DriveState::OperationEnabled);
    rig.servo.set_target(0.5).unwrap();
    assert_eq!(rig.drive().target(), Some(0.5));
}

#[test]
fn enable_resets_a_fault_by_itself() {
    let mut rig = Rig::new(config());
    rig.drive().raise_fault(0x8611);
    rig.servo.enable().unwrap();
    assert_eq!(rig.drive().state(), DriveState::OperationEnabled);
    // Both EMCYs (the fault and its reset) were taken in during enable.
    assert_eq!(rig.servo.last_emergency().map(|e| e.code), Some(0x0000));
    rig.tick_and_poll().unwrap();
}

/// A drive cut off from the host notices the missing host heartbeat (0x8130) and goes to
/// FAULT, but in NMT STOPPED it may not send the EMCY: it sends it when the next enable takes
/// it to pre-operational. That emergency is the fault the enable's reset clears, not a new one.
#[test]
fn an_emergency_held_back_until_enable_is_cleared_by_the_enable() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.tick_and_poll().unwrap();
    rig.servo.nmt(NmtCommand::Stop).unwrap();
    rig.tick_and_poll().unwrap();
    rig.drive().raise_fault(0x8130);
    rig.tick_and_poll().unwrap();
    assert_eq!(rig.drive().state(), DriveState::Fault);
    assert_eq!(
        rig.servo.last_emergency(),
        None,
        "an EMCY left the STOPPED drive"
    );

    rig.servo.enable().unwrap();
    assert_eq!(rig.drive().state(), DriveState::OperationEnabled);
    assert_eq!(rig.servo.last_emergency().map(|e| e.code), Some(0x0000));
    rig.tick_and_poll().unwrap();
    let notes = rig.servo.notes();
    assert!(
        notes
            .iter()
            .any(|n| n.contains("0x8130") && n.contains("cleared")),
        "{notes:?}"
    );
}

/// An emergency during enable from a drive that is not in FAULT (a warning) is a fault: no
/// reset clears it.
#[test]
fn an_emergency_during_enable_without_a_fault_is_reported() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.tick_and_poll().unwrap();
    // Device temperature warning, waiting when the enable starts.
    rig.bus.inject(f(0x081, &[0x10, 0x42, 0x09, 0, 0, 0, 0, 0]));
    let err = rig.servo.enable().unwrap_err();
    assert!(
        matches!(&err, RigError::Emergency { code: 0x4210, .. }),
        "{err}"
    );
}

#[test]
fn quick_stop_holds_and_enable_recovers() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.servo.set_target(1.0).unwrap();
    rig.drive().set_feedback(0.375, 1.0, 0.0);
    rig.servo.stop().unwrap();
    assert_eq!(rig.drive().state(), DriveState::QuickStopActive);
    assert_eq!(rig.drive().target(), Some(0.375));
    // A target must not bring the drive back (0x3F is also "enable operation").
    assert!(matches!(
        rig.servo.set_target(2.0),
        Err(RigError::State { .. })
    ));
    assert_eq!(rig.drive().state(), DriveState::QuickStopActive);
    let reading = rig.servo.read().unwrap();
    assert!(!reading.enabled);
    assert_eq!(reading.position, 0.375);

    rig.servo.enable().unwrap();
    assert_eq!(rig.drive().state(), DriveState::OperationEnabled);
    assert_eq!(rig.drive().target(), Some(0.375), "still holding");
    rig.servo.set_target(2.0).unwrap();
    assert_eq!(rig.drive().target(), Some(2.0));
}

#[test]
fn disable_removes_power() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.servo.disable().unwrap();
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    assert_eq!(rig.drive().target(), None);
    assert!(!rig.servo.read().unwrap().enabled);
    // Also from QUICK STOP ACTIVE.
    rig.servo.enable().unwrap();
    rig.servo.stop().unwrap();
    rig.servo.disable().unwrap();
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
}

#[test]
fn malformed_and_foreign_frames_are_counted_and_dropped() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.tick_and_poll().unwrap();
    let before = rig.servo.stats();
    for frame in [
        // Wrong lengths: SDO reply, heartbeat, EMCY.
        f(0x581, &[0x4B, 0x41, 0x60]),
        f(0x701, &[0x05, 0x00]),
        f(0x081, &[0x10, 0x23, 0x03, 0x00]),
        // A heartbeat state that does not exist.
        f(0x701, &[0x06]),
        // A well-formed SDO reply for an object nobody asked for.
        f(0x581, &[0x4B, 0x00, 0x20, 0x00, 0x01, 0x00, 0x00, 0x00]),
        // A segmented upload response.
        f(0x581, &[0x41, 0x41, 0x60, 0x00, 0x04, 0x00, 0x00, 0x00]),
    ] {
        rig.bus.inject(frame);
    }
    for frame in [
        f(0x702, &[0x05]),
        f(0x123, &[1, 2]),
        f(0x181, &[0x37, 0x02]),
        CanFrame::new_extended(0x0001_0701, &[0x05]).unwrap(),
    ] {
        rig.bus.inject(frame);
    }
    // The next SDO exchange wades through them and still works.
    let reading = rig.servo.read().unwrap();
    assert!(reading.enabled);
    rig.servo.set_target(0.75).unwrap();
    assert_eq!(rig.drive().target(), Some(0.75));
    rig.tick_and_poll().unwrap();
    let after = rig.servo.stats();
    assert_eq!(after.malformed - before.malformed, 6, "{after:?}");
    assert_eq!(after.foreign - before.foreign, 4, "{after:?}");
    // Injected while nobody waits for an SDO reply: poll counts them too.
    rig.bus
        .inject(f(0x581, &[0x60, 0x40, 0x60, 0x00, 0, 0, 0, 0]));
    rig.bus.inject(f(0x081, &[0x00]));
    rig.tick_and_poll().unwrap();
    assert_eq!(rig.servo.stats().malformed - after.malformed, 2);
}

#[test]
fn an_emcy_during_an_sdo_wait_is_kept_for_poll() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.tick_and_poll().unwrap();
    // Device temperature warning from the drive, queued ahead of the next SDO reply.
    rig.bus.inject(f(0x081, &[0x10, 0x42, 0x09, 0, 0, 0, 0, 0]));
    let reading = rig.servo.read().unwrap();
    assert_eq!(reading.alarms, 0x4210);
    let err = rig.tick_and_poll().unwrap_err();
    assert!(
        matches!(&err, RigError::Emergency { code: 0x4210, register: 0x09, text, .. } if text == "device temperature"),
        "{err}"
    );
    rig.tick_and_poll().unwrap();
}

#[test]
fn a_reboot_after_enable_is_reported() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.tick_and_poll().unwrap();
    let mut other = rig.bus.endpoint();
    other.send(&f(0x000, &[0x81, 0x01])).unwrap();
    let err = rig.servo.poll().unwrap_err();
    assert!(
        matches!(&err, RigError::State { what, .. } if what.contains("rebooted")),
        "{err}"
    );
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    // Enabling again configures it again (heartbeat producer back on).
    rig.servo.enable().unwrap();
    assert_eq!(rig.drive().heartbeat_period_ms(), 20);
}

#[test]
fn two_drives_share_a_bus() {
    let bus = VirtualBus::new();
    let drives: Vec<_> = [1u8, 2]
        .iter()
        .map(|&n| {
            let drive = Arc::new(Mutex::new(SimCia402Drive::new(&Cia402Config::for_node(n))));
            let node: Arc<Mutex<dyn VirtualNode>> = drive.clone();
            bus.attach(node);
            drive
        })
        .collect();
    let mut servos: Vec<_> = [1u8, 2]
        .iter()
        .map(|&n| Cia402Servo::new(bus.endpoint(), Cia402Config::for_node(n)).unwrap())
        .collect();
    for servo in &mut servos {
        servo.enable().unwrap();
    }
    servos[0].set_target(1.0).unwrap();
    servos[1].set_target(-3.0).unwrap();
    assert_eq!(drives[0].lock().unwrap().target(), Some(1.0));
    assert_eq!(drives[1].lock().unwrap().target(), Some(-3.0));
    drives[1].lock().unwrap().set_feedback(-3.0, 0.0, 0.0);
    assert_eq!(servos[0].read().unwrap().position, 0.0);
    assert_eq!(servos[1].read().unwrap().position, -3.0);
    for servo in &servos {
        let stats = servo.stats();
        assert!(stats.foreign > 0, "{stats:?}");
        assert_eq!(stats.malformed, 0);
        assert_eq!(servo.name(), format!("CiA 402 node {}", servo.node()));
    }
}

#[test]
fn sdo_aborts_carry_the_code_and_its_text() {
    let mut rig = Rig::new(config());
    let err = rig
        .servo
        .sdo_download(0x6041, 0, SdoValue::from_u16(1))
        .unwrap_err();
    assert!(
        matches!(
            &err,
            RigError::SdoAbort {
                index: 0x6041,
                subindex: 0,
                code: 0x0601_0002,
                text: "attempt to write a read-only object",
                ..
            }
        ),
        "{err}"
    );
    assert!(matches!(
        rig.servo.sdo_upload(0x2000, 0),
        Err(RigError::SdoAbort {
            code: 0x0602_0000,
            ..
        })
    ));
    assert_eq!(
        rig.servo.sdo_upload(0x1000, 0).unwrap().to_u32(),
        Some(0x0002_0192)
    );
}

/// Answers every SDO upload on node 1 with four bytes of 0x0237, whatever the object.
struct WideReplies;

impl VirtualNode for WideReplies {
    fn on_frame(&mut self, frame: &CanFrame, out: &mut Vec<CanFrame>) {
        if frame.id() == 0x601 && frame.data().first() == Some(&0x40) {
            let d = frame.data();
            out.push(f(0x581, &[0x43, d[1], d[2], d[3], 0x37, 0x02, 0, 0]));
        }
    }
    fn tick(&mut self, _now: f64, _out: &mut Vec<CanFrame>) {}
}

#[test]
fn a_reply_of_the_wrong_width_is_malformed() {
    let bus = VirtualBus::new();
    bus.attach(Arc::new(Mutex::new(WideReplies)));
    let mut servo = Cia402Servo::new(bus.endpoint(), config()).unwrap();
    let err = servo.statusword().unwrap_err();
    assert!(
        matches!(&err, RigError::State { what, .. } if what.contains("4 bytes")),
        "{err}"
    );
    assert_eq!(servo.stats().malformed, 1);
    assert_eq!(servo.stats().received, 0);
    // 0x6064 is four bytes: fine.
    assert_eq!(servo.sdo_upload(0x6064, 0).unwrap().to_i32(), Some(0x0237));
}

#[test]
fn buffered_set_points_wait_for_the_drive() {
    let mut rig = Rig::new(Cia402Config {
        change_set_immediately: false,
        state_timeout_ms: 30,
        ..config()
    });
    rig.servo.enable().unwrap();
    rig.servo.set_target(1.0).unwrap();
    assert_eq!(rig.drive().target(), Some(1.0));
    // Still moving: the second set-point is buffered, the buffer is then full.
    rig.servo.set_target(2.0).unwrap();
    assert_eq!(rig.drive().target(), Some(1.0));
    assert!(matches!(
        rig.servo.set_target(3.0),
        Err(RigError::State { .. })
    ));
    // Arrival at 1.0 starts the buffered move and frees the buffer.
    rig.drive().set_feedback(1.0, 0.0, 0.0);
    assert_eq!(rig.drive().target(), Some(2.0));
    rig.servo.set_target(3.0).unwrap();
    rig.drive().set_feedback(2.0, 0.0, 0.0);
    assert_eq!(rig.drive().target(), Some(3.0));
}

#[test]
fn out_of_range_targets_are_refused_before_anything_is_sent() {
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    let sent = rig.servo.stats().sent;
    for turns in [f64::NAN, f64::INFINITY, 1e5, -1e5] {
        assert!(matches!(
            rig.servo.set_target(turns),
            Err(RigError::OutOfRange { .. })
        ));
    }
    assert_eq!(rig.servo.stats().sent, sent);
    // 16383 turns is within i32 at 2^17 counts/turn.
    rig.servo.set_target(16_383.0).unwrap();
}

#[test]
fn a_boot_up_message_alone_does_not_start_supervision() {
    let mut rig = Rig::new(Cia402Config::for_node(1));
    rig.bus.tick(0.0);
    rig.servo.poll().unwrap();
    assert_eq!(
        rig.servo.nmt_state(),
        Some(cdcr_rig::servo::cia402::NmtState::BootUp)
    );
    std::thread::sleep(Duration::from_millis(150));
    rig.servo.poll().unwrap();
}

#[test]
fn torque_actual_is_the_load_where_the_drive_has_it_and_current_actual_where_not() {
    // 0x6077 (per-mille of the rated torque) read instead of 0x6078: the reading's torque,
    // and the torque-producing current it stands for (the same per-unit of the rated current).
    let bus = VirtualBus::new();
    let drive = Arc::new(Mutex::new(
        SimCia402Drive::new(&config()).with_torque_actual(),
    ));
    let node: Arc<Mutex<dyn VirtualNode>> = drive.clone();
    bus.attach(node);
    let mut servo = Cia402Servo::new(bus.endpoint(), config()).unwrap();
    let mut sniffer = bus.endpoint();
    servo.enable().unwrap();
    drain(&mut sniffer);
    drive.lock().unwrap().set_feedback(0.0, 0.0, -1.5);
    let reading = servo.read().unwrap();
    assert_eq!(reading.torque, Some(-0.15), "1.5 A of a 10 A motor");
    assert_eq!(reading.current, Some(-1.5));
    let uploads: Vec<u16> = drain(&mut sniffer)
        .iter()
        .filter(|f| f.id() == 0x601 && f.data()[0] == 0x40)
        .map(|f| u16::from_le_bytes([f.data()[1], f.data()[2]]))
        .collect();
    assert!(
        uploads.contains(&0x6077) && !uploads.contains(&0x6078),
        "{uploads:x?}"
    );

    // Without 0x6077 (the simulated drive's default): 0x6078, no torque.
    let mut rig = Rig::new(config());
    rig.servo.enable().unwrap();
    rig.drive().set_feedback(0.0, 0.0, 2.0);
    let reading = rig.servo.read().unwrap();
    assert_eq!((reading.torque, reading.current), (None, Some(2.0)));

    // 0x6077 without a rated current (no 0x6075, none configured): the torque alone.
    let bus = VirtualBus::new();
    let drive = Arc::new(Mutex::new(
        SimCia402Drive::new(&config())
            .with_torque_actual()
            .without(&[0x6075]),
    ));
    let node: Arc<Mutex<dyn VirtualNode>> = drive.clone();
    bus.attach(node);
    let mut servo = Cia402Servo::new(bus.endpoint(), config()).unwrap();
    servo.enable().unwrap();
    drive.lock().unwrap().set_feedback(0.0, 0.0, 1.0);
    let reading = servo.read().unwrap();
    assert_eq!((reading.torque, reading.current), (Some(0.1), None));
}
