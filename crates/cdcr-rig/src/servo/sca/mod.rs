//! The INNFOS (later Mintasca) SCA protocol of the paper's QDD-NU80-6 actuator.
//!
//! Sources: the `innfos/wiki` pages `en/pages/CAN_Communication_Protocol.md` (command tables,
//! appendices B–D) and `en/pages/QDD-NU80-6_v3_2.md` (6:1 gearing, 33 A full scale, ±127 turns),
//! and `mintasca/INNFOS_CAN_SDK_STM32` `SCA/SCA_Protocol.h/.c` and `SCA/SCA_API.c` (the reply
//! parsers, the combined read's packing, the alarm bits, the power-on sequence).
//!
//! # Frames
//!
//! CAN 2.0A at 1 Mbit/s. The 11-bit identifier is the actuator id in both directions (requests
//! and replies use the same id; 0 is broadcast). Byte 0 is the command, parameters follow
//! big-endian:
//!
//! | request | bytes | reply |
//! |---|---|---|
//! | heartbeat | `00` | `00 s` (s = 1: online) |
//! | power on / off | `2A 01` / `2A 00` | `2A s` (s = 1: success, 0: failed) |
//! | read power state | `2B` | `2B e` (e = 1: enabled) |
//! | set mode | `07 m` ([`Mode`]) | `07 s` |
//! | read mode | `55` | `55 m` |
//! | set position | `0A <i32 IQ24 turns>` | none (the wiki's "special agreement") |
//! | read current / speed / position | `04` / `05` / `06` | `cmd <i32 IQ24>` |
//! | combined read | `94` | `94 <i24 position IQ16> <i16 speed IQ14> <i16 current IQ14>` |
//! | read alarms | `FF` | `FF <u16 alarm bits>` ([`AlarmBits`]) |
//! | clear alarms | `FE` | `FE s` |
//! | position limit high / low | `83` / `84 <i32 IQ24 turns>` | `cmd s` |
//! | position limits on / off | `8C 01` / `8C 00` | `8C s` |
//!
//! Speeds are per-unit of the 6000 rpm full scale, currents per-unit of the actuator's current
//! full scale (33 A for the NU80-6). The combined read packs the three values into one 8-byte
//! frame: the SDK's `R4dataProcess` reads bytes 1–3 as the top 24 bits of an IQ24 position
//! (i.e. an i24 with 16 fractional bits, 2⁻¹⁶ turn resolution) and bytes 4–5 and 6–7 as the top
//! 16 bits of IQ30 per-unit speed and current (i16 with 14 fractional bits, range ±2).
//!
//! The codec ([`ScaCodec`]) is sans-IO: it turns [`Request`]s and [`Reply`]s into frames and
//! back, with raw fixed-point values; [`ScaScaling`] converts them to motor turns, turns/s and
//! amperes. [`ScaDrive`] is the driver as a sans-IO state machine
//! ([`ServoDriver`](crate::servo::ServoDriver)); [`ScaServo`] its blocking adapter on one bus
//! ([`Actuator`](crate::servo::Actuator)).

pub mod blocking;
pub mod codec;
pub mod drive;

pub use blocking::ScaServo;
pub use codec::*;
pub use drive::{ScaDrive, ScaEvent, ScaOutcome};

#[cfg(test)]
mod tests {
    use super::codec::I24_MAX;
    use super::*;

    #[test]
    fn modes_round_trip_and_unknown_bytes_are_refused() {
        for b in 0..=255u8 {
            if let Some(m) = Mode::from_byte(b) {
                assert_eq!(m.byte(), b);
            }
        }
        assert_eq!(Mode::from_byte(4), None);
        assert!(Mode::TrapezoidalPosition.is_position());
        assert!(!Mode::Speed.is_position());
    }

    #[test]
    fn alarm_names() {
        assert_eq!(AlarmBits(0).to_string(), "none");
        assert_eq!(AlarmBits(0x0005).to_string(), "over-voltage, locked rotor");
        assert_eq!(
            AlarmBits(0x0200).names(),
            vec!["position step over one turn ignored"]
        );
        assert_eq!(AlarmBits(0x0800).names(), vec!["device fault"]);
    }

    #[test]
    fn config_refuses_broadcast_and_clashing_opcodes() {
        let bad = |c: ScaConfig| c.validate().is_err();
        assert!(bad(ScaConfig {
            id: 0,
            ..ScaConfig::default()
        }));
        assert!(bad(ScaConfig {
            id: 0x800,
            ..ScaConfig::default()
        }));
        assert!(bad(ScaConfig {
            position_opcode: 0x94,
            ..ScaConfig::default()
        }));
        assert!(bad(ScaConfig {
            max_step: 1.5,
            ..ScaConfig::default()
        }));
        assert!(bad(ScaConfig {
            drive_limits: Some([2.0, 1.0]),
            ..ScaConfig::default()
        }));
        assert!(ScaConfig::default().validate().is_ok());
        assert!(
            ScaConfig {
                id: 0x7FF,
                position_opcode: 0x09,
                ..ScaConfig::default()
            }
            .validate()
            .is_ok()
        );
    }

    #[test]
    fn scaling_round_trips_within_resolution() {
        let s = ScaConfig::default().scaling();
        for turns in [-127.0, -1.5, 0.0, 1e-3, 60.0, 127.0] {
            assert!((s.position_from_raw(s.position_to_raw(turns)) - turns).abs() < 1e-7);
        }
        // 3000 rpm = 0.5 per-unit.
        assert_eq!(s.speed_to_raw(50.0), 1 << 23);
        assert!((s.current_from_raw(1 << 23) - 16.5).abs() < 1e-12);
        let (p, v, c) = s.combined_to_raw(2.5, -10.0, 3.3);
        let (p2, v2, c2) = s.combined_from_raw(p, v, c);
        assert!((p2 - 2.5).abs() < 1.0 / 65536.0);
        assert!((v2 + 10.0).abs() < 100.0 / 16384.0);
        assert!((c2 - 3.3).abs() < 33.0 / 16384.0);
        // Saturation instead of wrap-around.
        assert_eq!(
            s.combined_to_raw(500.0, 1e9, -1e9),
            (I24_MAX, i16::MAX, i16::MIN)
        );
        assert_eq!(s.position_to_raw(f64::NAN), 0);
    }
}
