//! Any CiA 402 drive in profile position mode, over CANopen (CiA 301) NMT, SDO, heartbeat and
//! EMCY.
//!
//! - [`codec`]: CiA 301's messages, each a sans-IO codec.
//! - [`profile`]: CiA 402's objects, controlword, statusword and state machine; the
//!   configuration and unit scaling.
//! - [`drive`]: [`Cia402Drive`], the driver as a sans-IO state machine
//!   ([`ServoDriver`](crate::servo::ServoDriver)).
//! - [`blocking`]: [`Cia402Servo`], its blocking adapter ([`Actuator`](crate::servo::Actuator)).
//!
//! Sources: CiA 301 (communication profile) and CiA 402 (drive profile) as the python `canopen`
//! library implements them (`canopen/nmt.py`, `canopen/sdo/client.py`,
//! `canopen/sdo/constants.py`, `canopen/emcy.py`, `canopen/profiles/p402.py`); see
//! `RIG-PROTOCOLS.md`.
//!
//! Conventions:
//! - Identifiers (COB-IDs) are the CiA 301 predefined connection set: NMT `0x000`, SYNC `0x080`,
//!   EMCY `0x080 + node`, SDO server→client `0x580 + node`, client→server `0x600 + node`,
//!   heartbeat `0x700 + node`; nodes are 1..=127 ([`NodeId`]).
//! - Multi-byte fields are little-endian (CiA 301 §7.1).
//! - Every SDO frame has eight data bytes; only expedited transfers (at most four data bytes)
//!   are supported: every object the driver uses fits.
//! - The driver uses SDO only (no PDO: their mappings are vendor-specific), so each operation
//!   is a few request/response round trips; four drives on one bus run theirs at the same
//!   time.
//! - The host sends a heartbeat of its own (`0x700 + host_node_id`, default node 127 every
//!   20 ms) and each drive is told to watch it (0x1016): a drive that stops hearing it raises
//!   EMCY 0x8130 and stops by itself.
//! - Units on the drive side are vendor-specific: position in encoder counts (default
//!   [`DEFAULT_COUNTS_PER_TURN`]), velocity in counts/s unless [`VelocityUnit`] says otherwise,
//!   current in per-mille of the motor's rated current (object 0x6075, mA).

pub mod blocking;
pub mod codec;
pub mod drive;
pub mod profile;

pub use blocking::Cia402Servo;
pub use codec::*;
pub use drive::{Cia402Drive, Cia402Event, Cia402Outcome};
pub use profile::*;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statusword_masks_decode_every_state_and_ignore_other_bits() {
        for state in [
            DriveState::NotReadyToSwitchOn,
            DriveState::SwitchOnDisabled,
            DriveState::ReadyToSwitchOn,
            DriveState::SwitchedOn,
            DriveState::OperationEnabled,
            DriveState::QuickStopActive,
            DriveState::FaultReactionActive,
            DriveState::Fault,
        ] {
            let bits = state.statusword_bits();
            assert_eq!(DriveState::from_statusword(bits), Some(state));
            // Voltage enabled, warning, remote, target reached, set-point ack do not matter.
            assert_eq!(DriveState::from_statusword(bits | 0x1690), Some(state));
        }
        // Switched on without ready to switch on: not a defined state.
        assert_eq!(DriveState::from_statusword(0x0022), None);
    }

    #[test]
    fn error_register_follows_the_code_class() {
        assert_eq!(error_register::for_code(0x0000), 0);
        assert_eq!(error_register::for_code(0x2310), 0x03);
        assert_eq!(error_register::for_code(0x3210), 0x05);
        assert_eq!(error_register::for_code(0x4310), 0x09);
        assert_eq!(error_register::for_code(0x8130), 0x11);
        assert_eq!(error_register::for_code(0x8611), 0x21);
        assert_eq!(error_register::for_code(0xFF01), 0x81);
        assert_eq!(error_register::for_code(0x5000), 0x01);
    }

    #[test]
    fn scaling_rounds_and_refuses_what_does_not_fit() {
        let s = Cia402Config::default().scaling();
        assert_eq!(s.position_counts(1.0).unwrap(), 131_072);
        assert_eq!(s.position_counts(-0.5).unwrap(), -65_536);
        assert!(s.position_counts(f64::NAN).is_err());
        assert!(s.position_counts(20_000.0).is_err());
        assert_eq!(s.position_turns(262_144), 2.0);
        assert_eq!(s.profile_velocity(2.0).unwrap(), 262_144);
        assert!(s.profile_velocity(-1.0).is_err());
        let rpm = Cia402Config {
            velocity_unit: VelocityUnit::Rpm,
            ..Cia402Config::default()
        }
        .scaling();
        assert_eq!(rpm.speed_turns_per_s(120), 2.0);
        assert!((current_amps(500, 10_000) - 5.0).abs() < 1e-12);
        assert_eq!(current_per_mille(5.0, 10_000), 500);
    }
}
