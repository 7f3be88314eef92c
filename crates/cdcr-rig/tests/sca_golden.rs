//! Golden frames of the SCA protocol, both directions: the expected bytes are written out by
//! hand from the wiki's tables and worked examples (`innfos/wiki`
//! `en/pages/CAN_Communication_Protocol.md`) and the SDK's parsers
//! (`mintasca/INNFOS_CAN_SDK_STM32` `SCA/SCA_Protocol.c`), never produced by the encoder.

use std::sync::{Arc, Mutex};

use cdcr_rig::bus::{CanBus, VirtualBus};
use cdcr_rig::servo::Actuator;
use cdcr_rig::servo::sca::{AlarmBits, Mode, Reply, Request, ScaCodec, ScaConfig, ScaServo};
use cdcr_rig::sim::SimServo;
use cdcr_rig::sim::sca_servo::SimScaServo;
use cdcr_rig::{CanFrame, DecodeError};

fn codec() -> ScaCodec {
    ScaConfig::default().codec().expect("default codec")
}

fn f(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("a valid frame")
}

/// Host → actuator: each request's exact frame, and the frame decoded back.
#[test]
fn requests_golden() {
    let c = codec();
    let cases: Vec<(Request, Vec<u8>)> = vec![
        (Request::Heartbeat, vec![0x00]),
        (Request::Power(true), vec![0x2A, 0x01]),
        (Request::Power(false), vec![0x2A, 0x00]),
        (Request::ReadPower, vec![0x2B]),
        (Request::SetMode(Mode::Current), vec![0x07, 0x01]),
        (Request::SetMode(Mode::Speed), vec![0x07, 0x02]),
        (Request::SetMode(Mode::Position), vec![0x07, 0x03]),
        (
            Request::SetMode(Mode::TrapezoidalPosition),
            vec![0x07, 0x06],
        ),
        (Request::SetMode(Mode::TrapezoidalSpeed), vec![0x07, 0x07]),
        (Request::SetMode(Mode::Homing), vec![0x07, 0x08]),
        (Request::ReadMode, vec![0x55]),
        // The wiki's example 2: position 5.0 turns = 5 · 2²⁴ = 0x0500_0000.
        (
            Request::SetPosition(0x0500_0000),
            vec![0x0A, 0x05, 0x00, 0x00, 0x00],
        ),
        // Appendix D: 60 turns = 1006632960 = 0x3C00_0000.
        (
            Request::SetPosition(1_006_632_960),
            vec![0x0A, 0x3C, 0x00, 0x00, 0x00],
        ),
        // The wiki's IQ example: −2.0 = −33554432 = 0xFE00_0000.
        (
            Request::SetPosition(-33_554_432),
            vec![0x0A, 0xFE, 0x00, 0x00, 0x00],
        ),
        (Request::ReadPosition, vec![0x06]),
        // The wiki's example 1: read speed.
        (Request::ReadSpeed, vec![0x05]),
        (Request::ReadCurrent, vec![0x04]),
        (Request::ReadCombined, vec![0x94]),
        (Request::ReadAlarms, vec![0xFF]),
        (Request::ClearAlarms, vec![0xFE]),
        // 127 turns = 0x7F00_0000; −127 turns = 0x8100_0000.
        (
            Request::SetPositionLimitHigh(0x7F00_0000),
            vec![0x83, 0x7F, 0x00, 0x00, 0x00],
        ),
        (
            Request::SetPositionLimitLow(-0x7F00_0000),
            vec![0x84, 0x81, 0x00, 0x00, 0x00],
        ),
        (Request::EnablePositionLimits(true), vec![0x8C, 0x01]),
        (Request::EnablePositionLimits(false), vec![0x8C, 0x00]),
    ];
    for (request, bytes) in cases {
        let frame = c.encode_request(&request).unwrap();
        assert_eq!(frame, f(1, &bytes), "{request:?}");
        assert_eq!(c.decode_request(&f(1, &bytes)).unwrap(), request);
    }
}

/// Actuator → host: each reply's exact frame, and the frame decoded back.
#[test]
fn replies_golden() {
    let c = codec();
    let cases: Vec<(Reply, Vec<u8>)> = vec![
        (Reply::Heartbeat { online: true }, vec![0x00, 0x01]),
        (Reply::Heartbeat { online: false }, vec![0x00, 0x00]),
        (
            Reply::Ack {
                command: 0x2A,
                success: true,
            },
            vec![0x2A, 0x01],
        ),
        (
            Reply::Ack {
                command: 0x2A,
                success: false,
            },
            vec![0x2A, 0x00],
        ),
        (
            Reply::Ack {
                command: 0x07,
                success: true,
            },
            vec![0x07, 0x01],
        ),
        (
            Reply::Ack {
                command: 0xFE,
                success: true,
            },
            vec![0xFE, 0x01],
        ),
        (
            Reply::Ack {
                command: 0x83,
                success: true,
            },
            vec![0x83, 0x01],
        ),
        (
            Reply::Ack {
                command: 0x84,
                success: true,
            },
            vec![0x84, 0x01],
        ),
        (
            Reply::Ack {
                command: 0x8C,
                success: true,
            },
            vec![0x8C, 0x01],
        ),
        (Reply::Power { enabled: true }, vec![0x2B, 0x01]),
        (Reply::Mode(Mode::Position), vec![0x55, 0x03]),
        // 0.5 in IQ24 is 0x0080_0000.
        (
            Reply::Position(0x0080_0000),
            vec![0x06, 0x00, 0x80, 0x00, 0x00],
        ),
        (
            Reply::Speed(0x0080_0000),
            vec![0x05, 0x00, 0x80, 0x00, 0x00],
        ),
        (
            Reply::Current(-0x0080_0000),
            vec![0x04, 0xFF, 0x80, 0x00, 0x00],
        ),
        // 1.5 turns in IQ16 = 0x01_8000; speed −0.25 in IQ14 = −4096 = 0xF000; current 0.5 in
        // IQ14 = 0x2000.
        (
            Reply::Combined {
                position: 0x01_8000,
                speed: -4096,
                current: 0x2000,
            },
            vec![0x94, 0x01, 0x80, 0x00, 0xF0, 0x00, 0x20, 0x00],
        ),
        // −1.0 turn in IQ16 = −65536 = 0xFF_0000 as an i24.
        (
            Reply::Combined {
                position: -65_536,
                speed: 0,
                current: 0,
            },
            vec![0x94, 0xFF, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00],
        ),
        (Reply::Alarms(AlarmBits(0x0200)), vec![0xFF, 0x02, 0x00]),
        // The wiki's appendix C example: 0x05 = over-voltage and locked rotor.
        (Reply::Alarms(AlarmBits(0x0005)), vec![0xFF, 0x00, 0x05]),
    ];
    for (reply, bytes) in cases {
        assert_eq!(c.encode_reply(&reply).unwrap(), f(1, &bytes), "{reply:?}");
        assert_eq!(c.decode_reply(&f(1, &bytes)).unwrap(), reply);
    }
}

/// The values behind the golden replies, through the default scalings.
#[test]
fn golden_values_scale_as_documented() {
    let s = ScaConfig::default().scaling();
    // The wiki: IQ24 0.5 of the 6000 rpm full scale is 3000 rpm = 50 turns/s.
    assert_eq!(s.speed_from_raw(0x0080_0000), 50.0);
    // 0.5 of 33 A.
    assert_eq!(s.current_from_raw(0x0080_0000), 16.5);
    assert_eq!(s.position_from_raw(0x0500_0000), 5.0);
    let (p, v, i) = s.combined_from_raw(0x01_8000, -4096, 0x2000);
    assert_eq!((p, v, i), (1.5, -25.0, 16.5));
    // One unit is six motor turns when the IQ24 value counts output turns.
    let geared = ScaConfig {
        turns_per_unit: 6.0,
        ..ScaConfig::default()
    }
    .scaling();
    assert_eq!(geared.position_from_raw(0x0100_0000), 6.0);
    assert_eq!(geared.position_to_raw(3.0), 0x0080_0000);
    assert_eq!(
        AlarmBits(0x0005).names(),
        vec!["over-voltage", "locked rotor"]
    );
}

#[test]
fn a_configured_position_opcode_moves_only_the_target() {
    let c = ScaConfig {
        id: 0x12,
        position_opcode: 0x09,
        ..ScaConfig::default()
    }
    .codec()
    .unwrap();
    assert_eq!(
        c.encode_request(&Request::SetPosition(0x0100_0000))
            .unwrap(),
        f(0x12, &[0x09, 0x01, 0x00, 0x00, 0x00])
    );
    assert_eq!(
        c.encode_request(&Request::ReadCombined).unwrap(),
        f(0x12, &[0x94])
    );
    // 0x0A is then an unknown command.
    assert!(matches!(
        c.decode_request(&f(0x12, &[0x0A, 0, 0, 0, 0])),
        Err(DecodeError::Content { .. })
    ));
}

#[test]
fn decoders_classify_bad_frames() {
    let c = codec();
    assert!(matches!(
        c.decode_reply(&f(2, &[0x00, 0x01])),
        Err(DecodeError::UnknownId(_))
    ));
    assert!(matches!(
        c.decode_reply(&CanFrame::new_extended(1, &[0x00, 0x01]).unwrap()),
        Err(DecodeError::UnknownId(_))
    ));
    assert!(matches!(
        c.decode_reply(&f(1, &[0x94, 1, 2, 3])),
        Err(DecodeError::Length {
            got: 4,
            expected: 8,
            ..
        })
    ));
    assert!(matches!(
        c.decode_reply(&f(1, &[])),
        Err(DecodeError::Length { .. })
    ));
    assert!(matches!(
        c.decode_reply(&f(1, &[0x2A, 0x07])),
        Err(DecodeError::Content { .. })
    ));
    assert!(matches!(
        c.decode_reply(&f(1, &[0x33, 0x01])),
        Err(DecodeError::Content { .. })
    ));
    assert!(matches!(
        c.decode_request(&f(1, &[0x07, 0x05])),
        Err(DecodeError::Content { .. })
    ));
    assert!(matches!(
        c.decode_request(&f(1, &[0x0A, 1, 2])),
        Err(DecodeError::Length {
            got: 3,
            expected: 5,
            ..
        })
    ));
}

/// The whole enable sequence as a third node on the bus sees it, byte for byte.
#[test]
fn enable_sequence_on_the_wire() {
    let bus = VirtualBus::new();
    let sim = Arc::new(Mutex::new(SimScaServo::new(&ScaConfig::default())));
    // The motor sits at 1.5 turns.
    sim.lock().unwrap().set_feedback(1.5, 0.0, 0.0);
    bus.attach(sim.clone());
    let mut spy = bus.endpoint();
    let mut servo = ScaServo::new(bus.endpoint(), ScaConfig::default()).unwrap();
    servo.enable().unwrap();
    let mut seen = Vec::new();
    while let Some(frame) = spy.try_recv().unwrap() {
        seen.push(frame);
    }
    let expected: Vec<CanFrame> = [
        &[0x00][..],
        &[0x00, 0x01],
        &[0xFF],
        &[0xFF, 0x00, 0x00],
        &[0x2A, 0x01],
        &[0x2A, 0x01],
        &[0x07, 0x03],
        &[0x07, 0x01],
        &[0x94],
        &[0x94, 0x01, 0x80, 0x00, 0x00, 0x00, 0x00, 0x00],
        &[0x0A, 0x01, 0x80, 0x00, 0x00],
    ]
    .iter()
    .map(|d| f(1, d))
    .collect();
    assert_eq!(seen, expected);
}
