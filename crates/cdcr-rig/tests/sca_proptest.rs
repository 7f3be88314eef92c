//! Random frames into every SCA decoder and the simulated drive never panic; valid messages
//! round-trip.

use std::sync::{Arc, Mutex};

use cdcr_rig::CanFrame;
use cdcr_rig::bus::{VirtualBus, VirtualNode};
use cdcr_rig::servo::Actuator;
use cdcr_rig::servo::sca::{AlarmBits, Mode, Reply, Request, ScaConfig, ScaServo};
use cdcr_rig::sim::sca_servo::SimScaServo;
use proptest::prelude::*;

fn any_frame() -> impl Strategy<Value = CanFrame> {
    (
        any::<bool>(),
        prop_oneof![0u32..4, 0u32..=0x7FF, 0u32..=0x1FFF_FFFF],
        proptest::collection::vec(any::<u8>(), 0..=8),
    )
        .prop_map(|(extended, id, data)| {
            if extended {
                CanFrame::new_extended(id, &data).expect("a 29-bit frame")
            } else {
                CanFrame::new(id & 0x7FF, &data).expect("an 11-bit frame")
            }
        })
}

/// Frames on the actuator's own id, with a likely command byte.
fn own_frame() -> impl Strategy<Value = CanFrame> {
    (
        prop_oneof![
            Just(0x00u8),
            Just(0x04),
            Just(0x05),
            Just(0x06),
            Just(0x07),
            Just(0x0A),
            Just(0x2A),
            Just(0x2B),
            Just(0x55),
            Just(0x83),
            Just(0x84),
            Just(0x8C),
            Just(0x94),
            Just(0xFE),
            Just(0xFF),
            any::<u8>(),
        ],
        proptest::collection::vec(any::<u8>(), 0..=7),
    )
        .prop_map(|(cmd, mut rest)| {
            rest.insert(0, cmd);
            CanFrame::new(1, &rest).expect("an 8-byte frame")
        })
}

fn any_mode() -> impl Strategy<Value = Mode> {
    prop_oneof![
        Just(Mode::Current),
        Just(Mode::Speed),
        Just(Mode::Position),
        Just(Mode::TrapezoidalPosition),
        Just(Mode::TrapezoidalSpeed),
        Just(Mode::Homing),
    ]
}

fn any_request() -> impl Strategy<Value = Request> {
    prop_oneof![
        Just(Request::Heartbeat),
        any::<bool>().prop_map(Request::Power),
        Just(Request::ReadPower),
        any_mode().prop_map(Request::SetMode),
        Just(Request::ReadMode),
        any::<i32>().prop_map(Request::SetPosition),
        Just(Request::ReadPosition),
        Just(Request::ReadSpeed),
        Just(Request::ReadCurrent),
        Just(Request::ReadCombined),
        Just(Request::ReadAlarms),
        Just(Request::ClearAlarms),
        any::<i32>().prop_map(Request::SetPositionLimitHigh),
        any::<i32>().prop_map(Request::SetPositionLimitLow),
        any::<bool>().prop_map(Request::EnablePositionLimits),
    ]
}

fn any_reply() -> impl Strategy<Value = Reply> {
    prop_oneof![
        any::<bool>().prop_map(|online| Reply::Heartbeat { online }),
        (
            prop_oneof![
                Just(0x2Au8),
                Just(0x07),
                Just(0xFE),
                Just(0x83),
                Just(0x84),
                Just(0x8C)
            ],
            any::<bool>()
        )
            .prop_map(|(command, success)| Reply::Ack { command, success }),
        any::<bool>().prop_map(|enabled| Reply::Power { enabled }),
        any_mode().prop_map(Reply::Mode),
        any::<i32>().prop_map(Reply::Position),
        any::<i32>().prop_map(Reply::Speed),
        any::<i32>().prop_map(Reply::Current),
        (-(1i32 << 23)..(1i32 << 23), any::<i16>(), any::<i16>()).prop_map(
            |(position, speed, current)| Reply::Combined {
                position,
                speed,
                current
            }
        ),
        any::<u16>().prop_map(|b| Reply::Alarms(AlarmBits(b))),
    ]
}

proptest! {
    #[test]
    fn decoders_never_panic(frame in any_frame(), own in own_frame()) {
        let codec = ScaConfig::default().codec().unwrap();
        for f in [frame, own] {
            let _ = codec.decode_request(&f);
            let _ = codec.decode_reply(&f);
        }
    }

    #[test]
    fn the_simulated_drive_never_panics(frames in proptest::collection::vec(
        prop_oneof![any_frame(), own_frame()], 0..64)) {
        let mut sim = SimScaServo::new(&ScaConfig::default());
        let mut out = Vec::new();
        for f in &frames {
            sim.on_frame(f, &mut out);
        }
        sim.tick(1.0, &mut out);
        // Every reply it sent decodes.
        let codec = ScaConfig::default().codec().unwrap();
        for f in &out {
            prop_assert!(codec.decode_reply(f).is_ok(), "{f}");
        }
    }

    #[test]
    fn the_driver_survives_junk_on_the_bus(frames in proptest::collection::vec(own_frame(), 0..16)) {
        let bus = VirtualBus::new();
        let sim = Arc::new(Mutex::new(SimScaServo::new(&ScaConfig::default())));
        bus.attach(sim.clone());
        let mut servo = ScaServo::new(bus.endpoint(), ScaConfig::default()).unwrap();
        for f in frames {
            bus.inject(f);
        }
        // Junk may have changed the drive's state; the driver must answer with a value or a
        // typed error, not a panic or a hang.
        let _ = servo.enable();
        let _ = servo.read();
        let _ = servo.poll();
    }

    #[test]
    fn requests_round_trip(request in any_request()) {
        let codec = ScaConfig::default().codec().unwrap();
        let frame = codec.encode_request(&request).unwrap();
        prop_assert_eq!(codec.decode_request(&frame).unwrap(), request);
    }

    #[test]
    fn replies_round_trip(reply in any_reply()) {
        let codec = ScaConfig::default().codec().unwrap();
        let frame = codec.encode_reply(&reply).unwrap();
        prop_assert_eq!(codec.decode_reply(&frame).unwrap(), reply);
    }

    #[test]
    fn positions_round_trip_within_a_count(turns in -127.0f64..127.0) {
        let s = ScaConfig::default().scaling();
        prop_assert!((s.position_from_raw(s.position_to_raw(turns)) - turns).abs() <= 0.5 / 16_777_216.0 + 1e-12);
        let (p, _, _) = s.combined_to_raw(turns, 0.0, 0.0);
        let (back, _, _) = s.combined_from_raw(p, 0, 0);
        prop_assert!((back - turns).abs() <= 0.5 / 65_536.0 + 1e-12);
    }
}
