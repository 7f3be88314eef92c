//! Simulated devices that answer on a [`VirtualBus`](crate::bus::VirtualBus) (and through
//! socketcand) frame for frame as the real ones do, moved by the core's plant.
//!
//! - [`sca_servo`]: a QDD-NU80-6 speaking the SCA protocol.
//! - [`cia402_drive`]: a CiA 402 drive in profile position mode.
//! - [`mti`]: an MTi-630 with CAN output.
//! - [`rig`]: four servos and the IMU on one bus, driven by a
//!   [`SimulatedPlant`](cdcr_core::plant::SimulatedPlant).
//! - [`cables`]: what commissioning needs of it: slack cables at power-up, encoders that read
//!   anything, the cables' tension and the currents that hold it.

pub mod cables;
pub mod cia402_drive;
pub mod mti;
pub mod rig;
pub mod sca_servo;

use cdcr_core::estimate::ImuSample;

use crate::bus::VirtualNode;

/// A simulated servo: the protocol side answers frames on the bus ([`VirtualNode`]), the plant
/// side moves it.
pub trait SimServo: VirtualNode {
    /// The position the drive is commanded to hold, motor turns; `None` while it is not
    /// enabled (the motor is free, or holds where it is).
    fn target(&self) -> Option<f64>;
    /// The motion the plant produced: position (motor turns), speed (turns/s), current (A).
    fn set_feedback(&mut self, position: f64, speed: f64, current: f64);
    /// Fault injection: a silent device answers nothing and sends no heartbeat.
    fn set_silent(&mut self, silent: bool);
    /// Whether the drive follows targets with the motor powered (CiA 402 OPERATION ENABLED;
    /// SCA powered in a position mode).
    fn is_enabled(&self) -> bool;
    /// The device's state, as its protocol names it (for reports).
    fn state_name(&self) -> String;
    /// The latest heartbeat consumer timeout, if the device has a consumer and it timed out:
    /// (last heartbeat heard, timeout detected), simulated time, s.
    fn heartbeat_loss(&self) -> Option<(f64, f64)> {
        None
    }
    /// Fault injection: raises the device's alarm or fault (an SCA alarm word, a CiA 402
    /// EMCY error code); the drive disables itself as the real one would.
    fn raise_fault(&mut self, code: u32);
}

/// A simulated IMU: its frames go out on the bus ([`VirtualNode`]), the plant's measurements
/// come in.
pub trait SimImu: VirtualNode {
    /// A new measurement at plant time `time` s, as the core's IMU model produced it
    /// (orientation of the end disk in the base frame, free acceleration in its axes,
    /// cm/s²); sent at the next tick.
    fn set_sample(&mut self, time: f64, sample: &ImuSample);
    /// Fault injection: a silent IMU sends nothing.
    fn set_silent(&mut self, silent: bool);
    /// Fault injection: an Error message with `code`, sent at the next tick.
    fn queue_error(&mut self, code: u8);
}
