//! Typed errors: every way the bus or a device can fail, so a caller (the bridge's control loop)
//! can stop the robot for the right reason instead of hanging or panicking.

use crate::frame::{CanFrame, FrameError};

/// A transport failure.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The interface could not be opened or configured.
    #[error("cannot open CAN interface {interface}: {reason}")]
    Open {
        /// The interface, e.g. `can0` or `host:port:can0`.
        interface: String,
        /// Why not.
        reason: String,
    },
    /// The controller is bus-off (too many transmit errors): nothing can be sent until it is
    /// restarted (`ip link set can0 type can restart-ms 100`, or down and up).
    #[error("the CAN controller is bus-off")]
    BusOff,
    /// The transport is closed (the socketcand server hung up, the virtual bus was dropped).
    #[error("the CAN transport is closed")]
    Closed,
    /// The peer broke the transport's own protocol (e.g. a socketcand line that does not parse).
    #[error("transport protocol error: {0}")]
    Protocol(String),
    /// An operating-system I/O error.
    #[error("I/O error on the CAN transport: {0}")]
    Io(#[from] std::io::Error),
    /// A frame that cannot exist on a classic CAN bus.
    #[error(transparent)]
    Frame(#[from] FrameError),
}

/// What went wrong with a device or its messages.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The transport failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A device did not answer, or its heartbeat stopped, within its timeout.
    #[error("{device} is silent: no {expected} within {timeout_ms} ms")]
    Timeout {
        /// The device, e.g. `servo 1 (SCA id 0x01)`.
        device: String,
        /// What was awaited, e.g. `reply to 0x94` or `heartbeat`.
        expected: String,
        /// The timeout, ms.
        timeout_ms: u64,
    },
    /// A servo reported alarms.
    #[error("{device} alarm {code:#06x}: {text}")]
    Alarm {
        /// The device.
        device: String,
        /// The raw alarm bits.
        code: u32,
        /// The decoded alarm names.
        text: String,
    },
    /// A CiA 402 drive sent an emergency message or is in FAULT.
    #[error("{device} emergency {code:#06x} (error register {register:#04x}): {text}")]
    Emergency {
        /// The device.
        device: String,
        /// The CiA 301 emergency error code.
        code: u16,
        /// The error register (object 0x1001).
        register: u8,
        /// What the code means.
        text: String,
    },
    /// A CiA 301 SDO transfer was aborted by the drive.
    #[error("{device} aborted SDO {index:#06x}.{subindex}: {code:#010x} ({text})")]
    SdoAbort {
        /// The device.
        device: String,
        /// The object index.
        index: u16,
        /// The subindex.
        subindex: u8,
        /// The abort code.
        code: u32,
        /// What the code means.
        text: &'static str,
    },
    /// A device did not reach the state a command sequence needs.
    #[error("{device}: {what}")]
    State {
        /// The device.
        device: String,
        /// What state it is in and which it should be in.
        what: String,
    },
    /// The IMU's latest sample is older than allowed.
    #[error("IMU data is stale: last sample {age_ms} ms ago (limit {limit_ms} ms)")]
    StaleImu {
        /// Age of the newest sample, ms.
        age_ms: u64,
        /// The configured limit, ms.
        limit_ms: u64,
    },
    /// A value outside what a device or the configuration allows.
    #[error("{what} = {value} is out of range: {reason}")]
    OutOfRange {
        /// The quantity.
        what: &'static str,
        /// The value.
        value: f64,
        /// The allowed range or why.
        reason: &'static str,
    },
    /// An invalid configuration.
    #[error("invalid rig configuration: {0}")]
    Config(String),
    /// An operation that did not run to its end because a stop (or a newer request of the same
    /// kind) took its place.
    #[error("{device}: {reason}")]
    Preempted {
        /// The device.
        device: String,
        /// What took its place.
        reason: &'static str,
    },
    /// A long operation (enable) given up because a stop was asked for.
    #[error("interrupted: a stop was asked for")]
    Interrupted,
    /// A drive's current (or the torque-producing current its torque reading stands for) beyond
    /// the limit configured for its cable ([`crate::driver_rig::DriverRigConfig::current_limits`]).
    #[error("{device}: current {current_a:.3} A beyond the limit {limit_a:.3} A of cable {cable}")]
    OverCurrent {
        /// The device.
        device: String,
        /// The cable, 1–4.
        cable: usize,
        /// The current read, A.
        current_a: f64,
        /// The limit, A.
        limit_a: f64,
    },
}

/// Why a received frame was not understood: such frames are counted and dropped by the drivers.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The identifier belongs to no message this decoder knows.
    #[error("unknown CAN id in {0}")]
    UnknownId(CanFrame),
    /// A known message with the wrong number of bytes.
    #[error("{message}: {got} data bytes, expected {expected}")]
    Length {
        /// The message.
        message: &'static str,
        /// Bytes received.
        got: usize,
        /// Bytes expected (or the minimum).
        expected: usize,
    },
    /// A known message whose content is not valid (unknown command byte, reserved value).
    #[error("{message}: {reason}")]
    Content {
        /// The message.
        message: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Counters of a driver's traffic: malformed frames are counted here and dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct FrameStats {
    /// Frames sent.
    pub sent: u64,
    /// Frames received and understood.
    pub received: u64,
    /// Frames with this driver's identifiers that did not decode (wrong length, bad content).
    pub malformed: u64,
    /// Frames on the bus for other devices (ignored).
    pub foreign: u64,
}

impl FrameStats {
    /// Counts one decode failure.
    pub fn count(&mut self, error: &DecodeError) {
        match error {
            DecodeError::UnknownId(_) => self.foreign += 1,
            _ => self.malformed += 1,
        }
    }
}
