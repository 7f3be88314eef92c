//! Random frames into the MTi decoder, the assembler and the simulated sensor never panic;
//! messages round-trip; any orientation and acceleration survive the trip through the sensor,
//! the bus and the driver within quantisation.

use std::sync::{Arc, Mutex};

use cdcr_core::estimate::ImuSample;
use cdcr_rig::CanFrame;
use cdcr_rig::bus::{VirtualBus, VirtualNode};
use cdcr_rig::imu::mti::{
    ByteOrder, MtiAssembler, MtiCodec, MtiConfig, MtiImu, MtiMessage, MtiMessageKind,
};
use cdcr_rig::imu::{ImuDriver, ImuMounting};
use cdcr_rig::sim::SimImu;
use cdcr_rig::sim::mti::SimMti;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

fn any_frame() -> impl Strategy<Value = CanFrame> {
    (
        any::<bool>(),
        prop_oneof![
            prop_oneof![
                Just(0x001u32),
                Just(0x005),
                Just(0x006),
                Just(0x011),
                Just(0x021),
                Just(0x022),
                Just(0x032),
                Just(0x034),
                Just(0x035)
            ],
            0u32..=0x1FFF_FFFF
        ],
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

fn triple() -> impl Strategy<Value = [i16; 3]> {
    [any::<i16>(), any::<i16>(), any::<i16>()]
}

fn any_message() -> impl Strategy<Value = MtiMessage> {
    prop_oneof![
        any::<u8>().prop_map(MtiMessage::Error),
        any::<u32>().prop_map(MtiMessage::SampleTime),
        any::<u16>().prop_map(MtiMessage::GroupCounter),
        any::<u32>().prop_map(MtiMessage::StatusWord),
        [any::<i16>(), any::<i16>(), any::<i16>(), any::<i16>()].prop_map(MtiMessage::Quaternion),
        triple().prop_map(MtiMessage::EulerAngles),
        triple().prop_map(MtiMessage::RateOfTurn),
        triple().prop_map(MtiMessage::Acceleration),
        triple().prop_map(MtiMessage::FreeAcceleration),
    ]
}

fn configs() -> [MtiConfig; 3] {
    [
        MtiConfig::default(),
        MtiConfig {
            byte_order: ByteOrder::LittleEndian,
            ..MtiConfig::default()
        },
        MtiConfig {
            extended_ids: true,
            group_end: Some(MtiMessageKind::SampleTime),
            ..MtiConfig::default()
        },
    ]
}

proptest! {
    #[test]
    fn decoder_and_assembler_never_panic(frames in proptest::collection::vec(any_frame(), 0..64)) {
        for config in configs() {
            let codec = MtiCodec::new(&config).unwrap();
            let mut assembler = MtiAssembler::new(&config);
            let mut out = Vec::new();
            for f in &frames {
                if let Ok(m) = codec.decode(f) {
                    assembler.push(&m, &mut out);
                }
            }
            let _ = assembler.flush();
        }
    }

    #[test]
    fn the_driver_never_panics_on_junk(frames in proptest::collection::vec(any_frame(), 0..64)) {
        let bus = VirtualBus::new();
        let mut imu = MtiImu::new(bus.endpoint(), MtiConfig::default()).unwrap();
        for f in frames {
            bus.inject(f);
        }
        let _ = imu.poll();
        let _ = imu.check_fresh();
        let s = imu.stats();
        prop_assert!(s.received + s.malformed + s.foreign <= 64);
    }

    #[test]
    fn the_simulated_sensor_never_panics(
        frames in proptest::collection::vec(any_frame(), 0..16),
        values in proptest::collection::vec(prop_oneof![any::<f64>(), -1e3f64..1e3], 12..=12),
        time in prop_oneof![any::<f64>(), 0.0f64..1e6],
    ) {
        for config in configs() {
            let mut sim = SimMti::new(&config);
            let mut out = Vec::new();
            for f in &frames {
                sim.on_frame(f, &mut out);
            }
            prop_assert!(out.is_empty());
            let sample = ImuSample {
                interval: values[0],
                orientation: Matrix3::from_iterator(values[1..10].iter().copied()),
                acceleration: Vector3::new(values[9], values[10], values[11]),
            };
            sim.set_sample(time, &sample);
            sim.tick(time, &mut out);
            prop_assert_eq!(out.len(), 7);
            let codec = MtiCodec::new(&config).unwrap();
            for f in &out {
                prop_assert!(codec.decode(f).is_ok());
            }
        }
    }

    #[test]
    fn messages_round_trip(message in any_message()) {
        for config in configs() {
            let codec = MtiCodec::new(&config).unwrap();
            let frame = codec.encode(&message).unwrap();
            prop_assert_eq!(codec.decode(&frame).unwrap(), message);
        }
    }

    #[test]
    fn samples_round_trip_through_sensor_bus_and_driver(
        axis in [-3.1f64..3.1, -3.1f64..3.1, -3.1f64..3.1],
        acceleration in [-3000.0f64..3000.0, -3000.0f64..3000.0, -3000.0f64..3000.0],
    ) {
        let config = MtiConfig {
            group_end: Some(MtiMessageKind::RateOfTurn),
            ..MtiConfig::default()
        };
        let bus = VirtualBus::new();
        let sim = Arc::new(Mutex::new(SimMti::new(&config)));
        bus.attach(sim.clone());
        let mut imu = MtiImu::new(bus.endpoint(), config).unwrap();
        let rotation = UnitQuaternion::from_scaled_axis(Vector3::from(axis));
        let sent = ImuSample {
            interval: 0.01,
            orientation: rotation.to_rotation_matrix().into_inner(),
            acceleration: Vector3::from(acceleration),
        };
        sim.lock().unwrap().set_sample(1.0, &sent);
        bus.tick(1.0);
        let reading = imu.poll().unwrap().unwrap();
        let back = ImuMounting::default().sample(&reading, 0.01).unwrap();
        let angle = Rotation3::from_matrix_unchecked(sent.orientation.transpose() * back.orientation).angle();
        prop_assert!(angle < 1e-4, "orientation off by {}", angle);
        let da = (back.acceleration - sent.acceleration).norm();
        prop_assert!(da < 0.5, "acceleration off by {} cm/s²", da);
    }
}
