//! Golden frames of the MTi-600 CAN output: the expected bytes are written out by hand from the
//! message table (identifiers, payload layout, scalings) in `RIG-PROTOCOLS.md` / the Movella
//! CAN page, never produced by the encoder. The sensor only sends, so "both directions" is the
//! simulated sensor's encoding and the driver's decoding of the same bytes.

use std::sync::{Arc, Mutex};

use cdcr_core::estimate::ImuSample;
use cdcr_rig::CanFrame;
use cdcr_rig::bus::{CanBus, VirtualBus};
use cdcr_rig::imu::mti::{ByteOrder, MtiCodec, MtiConfig, MtiMessage, SampleTimeUnit};
use cdcr_rig::sim::SimImu;
use cdcr_rig::sim::mti::SimMti;
use nalgebra::{Matrix3, Vector3};

fn f(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("a valid frame")
}

fn codec(config: &MtiConfig) -> MtiCodec {
    MtiCodec::new(config).expect("a valid configuration")
}

/// Every message, big-endian on the default identifiers.
#[test]
fn messages_golden_big_endian() {
    let c = codec(&MtiConfig::default());
    let cases: Vec<(MtiMessage, CanFrame)> = vec![
        (MtiMessage::Error(0x01), f(0x001, &[0x01])),
        // 12345678 = 0x00BC_614E.
        (
            MtiMessage::SampleTime(12_345_678),
            f(0x005, &[0x00, 0xBC, 0x61, 0x4E]),
        ),
        (MtiMessage::GroupCounter(0x1234), f(0x006, &[0x12, 0x34])),
        (
            MtiMessage::StatusWord(0x0000_0003),
            f(0x011, &[0x00, 0x00, 0x00, 0x03]),
        ),
        // w = 32767 (1.0), x = 0, y = −16384, z = 16384.
        (
            MtiMessage::Quaternion([32767, 0, -16384, 16384]),
            f(0x021, &[0x7F, 0xFF, 0x00, 0x00, 0xC0, 0x00, 0x40, 0x00]),
        ),
        // 10° = 1280 = 0x0500, −45° = −5760 = 0xE980, 180° = 23040 = 0x5A00 (2⁻⁷ deg).
        (
            MtiMessage::EulerAngles([1280, -5760, 23040]),
            f(0x022, &[0x05, 0x00, 0xE9, 0x80, 0x5A, 0x00]),
        ),
        // 1 rad/s = 512 = 0x0200, −0.5 rad/s = −256 = 0xFF00 (2⁻⁹ rad/s).
        (
            MtiMessage::RateOfTurn([512, -256, 0]),
            f(0x032, &[0x02, 0x00, 0xFF, 0x00, 0x00, 0x00]),
        ),
        // 9.8125 m/s² = 2512 = 0x09D0 (2⁻⁸ m/s²).
        (
            MtiMessage::Acceleration([0, 0, 2512]),
            f(0x034, &[0x00, 0x00, 0x00, 0x00, 0x09, 0xD0]),
        ),
        // 1, −2, 0.5 m/s² = 256, −512, 128.
        (
            MtiMessage::FreeAcceleration([256, -512, 128]),
            f(0x035, &[0x01, 0x00, 0xFE, 0x00, 0x00, 0x80]),
        ),
    ];
    for (message, frame) in cases {
        assert_eq!(c.encode(&message).unwrap(), frame, "{message:?}");
        assert_eq!(c.decode(&frame).unwrap(), message, "{frame}");
    }
}

#[test]
fn little_endian_and_extended_ids_when_configured() {
    let c = codec(&MtiConfig {
        byte_order: ByteOrder::LittleEndian,
        ..MtiConfig::default()
    });
    assert_eq!(
        c.encode(&MtiMessage::SampleTime(12_345_678)).unwrap(),
        f(0x005, &[0x4E, 0x61, 0xBC, 0x00])
    );
    assert_eq!(
        c.decode(&f(0x006, &[0x34, 0x12])).unwrap(),
        MtiMessage::GroupCounter(0x1234)
    );
    assert_eq!(
        c.decode(&f(0x035, &[0x00, 0x01, 0x00, 0xFE, 0x80, 0x00]))
            .unwrap(),
        MtiMessage::FreeAcceleration([256, -512, 128])
    );
    let mut config = MtiConfig {
        extended_ids: true,
        ..MtiConfig::default()
    };
    config.ids.quaternion = 0x1ABC_0021;
    let x = codec(&config);
    let frame = CanFrame::new_extended(0x1ABC_0021, &[0x7F, 0xFF, 0, 0, 0, 0, 0, 0]).unwrap();
    assert_eq!(
        x.encode(&MtiMessage::Quaternion([32767, 0, 0, 0])).unwrap(),
        frame
    );
    assert_eq!(
        x.decode(&frame).unwrap(),
        MtiMessage::Quaternion([32767, 0, 0, 0])
    );
    // An 11-bit frame on a 29-bit configuration is someone else's.
    assert!(x.decode(&f(0x005, &[0, 0, 0, 0])).is_err());
}

/// What the simulated sensor puts on the bus for one sample, byte for byte.
#[test]
fn simulated_group_golden() {
    let bus = VirtualBus::new();
    let sim = Arc::new(Mutex::new(SimMti::new(&MtiConfig::default())));
    bus.attach(sim.clone());
    let mut spy = bus.endpoint();
    let sample = ImuSample {
        interval: 0.01,
        orientation: Matrix3::identity(),
        // cm/s²: 1, −2, 0.5 m/s².
        acceleration: Vector3::new(100.0, -200.0, 50.0),
    };
    sim.lock().unwrap().set_sample(0.25, &sample);
    bus.tick(0.25);
    let mut seen = Vec::new();
    while let Some(frame) = spy.try_recv().unwrap() {
        seen.push(frame);
    }
    let expected = vec![
        // 0.25 s = 2500 ticks of 100 µs = 0x09C4.
        f(0x005, &[0x00, 0x00, 0x09, 0xC4]),
        f(0x006, &[0x00, 0x00]),
        f(0x011, &[0x00, 0x00, 0x00, 0x03]),
        f(0x021, &[0x7F, 0xFF, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00]),
        // Felt: (1, −2, 0.5 + 9.81) m/s² = 256, −512, round(10.31 · 256 = 2639.36) = 0x0A4F.
        f(0x034, &[0x01, 0x00, 0xFE, 0x00, 0x0A, 0x4F]),
        f(0x035, &[0x01, 0x00, 0xFE, 0x00, 0x00, 0x80]),
        // The first sample has no previous orientation: no rate.
        f(0x032, &[0x00, 0x00, 0x00, 0x00, 0x00, 0x00]),
    ];
    assert_eq!(seen, expected);
    // A tick without a new sample sends nothing; the next group counts on.
    bus.tick(0.26);
    assert_eq!(spy.try_recv().unwrap(), None);
    sim.lock().unwrap().set_sample(0.26, &sample);
    bus.tick(0.26);
    assert_eq!(
        spy.try_recv().unwrap(),
        Some(f(0x005, &[0x00, 0x00, 0x0A, 0x28]))
    );
    assert_eq!(spy.try_recv().unwrap(), Some(f(0x006, &[0x00, 0x01])));
}

#[test]
fn microsecond_sample_time() {
    let config = MtiConfig {
        sample_time_unit: SampleTimeUnit::Microseconds,
        ..MtiConfig::default()
    };
    let bus = VirtualBus::new();
    let sim = Arc::new(Mutex::new(SimMti::new(&config)));
    bus.attach(sim.clone());
    let mut spy = bus.endpoint();
    let sample = ImuSample {
        interval: 0.01,
        orientation: Matrix3::identity(),
        acceleration: Vector3::zeros(),
    };
    sim.lock().unwrap().set_sample(0.25, &sample);
    bus.tick(0.25);
    // 250000 µs = 0x0003_D090.
    assert_eq!(
        spy.try_recv().unwrap(),
        Some(f(0x005, &[0x00, 0x03, 0xD0, 0x90]))
    );
}
