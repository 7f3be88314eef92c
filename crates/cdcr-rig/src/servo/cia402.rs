//! Any CiA 402 drive in profile position mode, over CANopen (CiA 301) NMT, SDO, heartbeat and
//! EMCY: a sans-IO codec for each message, and [`Cia402Servo`], an [`Actuator`] that drives one
//! node through a [`CanBus`].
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
//! - The driver uses SDO only (no PDO: their mappings are vendor-specific), so each call is a
//!   few request/response round trips; heartbeats and EMCY frames that arrive while it waits for
//!   a reply are kept for the next [`Actuator::poll`].
//! - Units on the drive side are vendor-specific: position in encoder counts (default
//!   [`DEFAULT_COUNTS_PER_TURN`]), velocity in counts/s unless [`VelocityUnit`] says otherwise,
//!   current in per-mille of the motor's rated current (object 0x6075, mA).

use std::collections::VecDeque;
use std::fmt;
use std::time::{Duration, Instant};

use crate::bus::CanBus;
use crate::error::{BusError, DecodeError, FrameStats, RigError};
use crate::frame::{CanFrame, FrameError};
use crate::servo::{Actuator, ServoReading};

// ---------------------------------------------------------------------------------------------
// Identifiers

/// NMT command identifier (CiA 301 §7.2.8.3.1).
pub const NMT_ID: u32 = 0x000;
/// SYNC identifier (CiA 301 §7.2.5).
pub const SYNC_ID: u32 = 0x080;
/// EMCY identifier base: the node's emergency messages are on `EMCY_BASE + node`.
pub const EMCY_BASE: u32 = 0x080;
/// SDO server→client (drive→host) identifier base: replies are on `SDO_RESPONSE_BASE + node`.
pub const SDO_RESPONSE_BASE: u32 = 0x580;
/// SDO client→server (host→drive) identifier base: requests go to `SDO_REQUEST_BASE + node`.
pub const SDO_REQUEST_BASE: u32 = 0x600;
/// Heartbeat (and boot-up) identifier base: `HEARTBEAT_BASE + node`.
pub const HEARTBEAT_BASE: u32 = 0x700;

/// A CANopen node id, 1..=127 (CiA 301 §7.3.2.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

impl NodeId {
    /// The node id `id`.
    ///
    /// # Errors
    /// [`RigError::Config`] unless `1 <= id <= 127`.
    pub fn new(id: u8) -> Result<Self, RigError> {
        Self::from_raw(id)
            .ok_or_else(|| RigError::Config(format!("CANopen node id {id} is outside 1..=127")))
    }

    /// `id` clamped into 1..=127.
    #[must_use]
    pub fn clamped(id: u8) -> Self {
        Self(id.clamp(1, 127))
    }

    fn from_raw(id: u8) -> Option<Self> {
        (1..=127).contains(&id).then_some(Self(id))
    }

    /// Node `id` from a COB-ID `base + id`, if that is a valid node.
    fn from_cob_id(id: u32, base: u32) -> Option<Self> {
        let n = id.checked_sub(base)?;
        u8::try_from(n).ok().and_then(Self::from_raw)
    }

    /// The number, 1..=127.
    #[must_use]
    pub fn get(self) -> u8 {
        self.0
    }

    fn cob_id(self, base: u32) -> u32 {
        base + u32::from(self.0)
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

fn frame(id: u32, data: &[u8]) -> Result<CanFrame, FrameError> {
    CanFrame::new(id, data)
}

fn check_len(frame: &CanFrame, message: &'static str, expected: usize) -> Result<(), DecodeError> {
    if frame.len() == expected {
        Ok(())
    } else {
        Err(DecodeError::Length {
            message,
            got: frame.len(),
            expected,
        })
    }
}

/// The eight data bytes of an SDO or EMCY frame, after its length was checked.
fn eight(frame: &CanFrame, message: &'static str) -> Result<[u8; 8], DecodeError> {
    <[u8; 8]>::try_from(frame.data()).map_err(|_| DecodeError::Length {
        message,
        got: frame.len(),
        expected: 8,
    })
}

// ---------------------------------------------------------------------------------------------
// NMT

/// An NMT command (CiA 301 §7.2.8.3.1), byte 0 of the NMT frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    /// Start remote node (`0x01`): to OPERATIONAL.
    Start,
    /// Stop remote node (`0x02`): to STOPPED (only NMT and heartbeat work there).
    Stop,
    /// Enter PRE-OPERATIONAL (`0x80`): SDO works, PDO does not.
    EnterPreOperational,
    /// Reset node (`0x81`): application and communication reset, then boot-up.
    ResetNode,
    /// Reset communication (`0x82`): communication parameters reset, then boot-up.
    ResetCommunication,
}

impl NmtCommand {
    /// The command byte.
    #[must_use]
    pub fn byte(self) -> u8 {
        match self {
            Self::Start => 0x01,
            Self::Stop => 0x02,
            Self::EnterPreOperational => 0x80,
            Self::ResetNode => 0x81,
            Self::ResetCommunication => 0x82,
        }
    }

    /// The command with byte `b`, if any.
    #[must_use]
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x01 => Self::Start,
            0x02 => Self::Stop,
            0x80 => Self::EnterPreOperational,
            0x81 => Self::ResetNode,
            0x82 => Self::ResetCommunication,
            _ => return None,
        })
    }
}

/// An NMT command frame: id `0x000`, data `[command, node]`, node 0 meaning every node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Nmt {
    /// The command.
    pub command: NmtCommand,
    /// The addressed node; `None` for all nodes (byte 1 = 0).
    pub node: Option<NodeId>,
}

impl Nmt {
    /// The frame.
    ///
    /// # Errors
    /// None in practice (the identifier and length are fixed); typed for uniformity.
    pub fn encode(&self) -> Result<CanFrame, FrameError> {
        frame(
            NMT_ID,
            &[self.command.byte(), self.node.map_or(0, NodeId::get)],
        )
    }

    /// Decodes an NMT command frame.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] for another identifier, [`DecodeError::Length`] unless two
    /// bytes, [`DecodeError::Content`] for an unknown command or a node above 127.
    pub fn decode(frame: &CanFrame) -> Result<Self, DecodeError> {
        if frame.is_extended() || frame.id() != NMT_ID {
            return Err(DecodeError::UnknownId(*frame));
        }
        let (cmd, node) = match frame.data() {
            [c, n] => (*c, *n),
            _ => {
                return Err(DecodeError::Length {
                    message: "NMT command",
                    got: frame.len(),
                    expected: 2,
                });
            }
        };
        let command = NmtCommand::from_byte(cmd).ok_or_else(|| DecodeError::Content {
            message: "NMT command",
            reason: format!("unknown command {cmd:#04x}"),
        })?;
        let node = match node {
            0 => None,
            n => Some(NodeId::from_raw(n).ok_or_else(|| DecodeError::Content {
                message: "NMT command",
                reason: format!("node {n} is outside 0..=127"),
            })?),
        };
        Ok(Self { command, node })
    }
}

/// A node's NMT state as its heartbeat reports it (CiA 301 §7.2.8.3.2.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// `0x00`: the boot-up message, sent once after a reset.
    BootUp,
    /// `0x04`: STOPPED.
    Stopped,
    /// `0x05`: OPERATIONAL.
    Operational,
    /// `0x7F`: PRE-OPERATIONAL.
    PreOperational,
}

impl NmtState {
    /// The heartbeat byte.
    #[must_use]
    pub fn byte(self) -> u8 {
        match self {
            Self::BootUp => 0x00,
            Self::Stopped => 0x04,
            Self::Operational => 0x05,
            Self::PreOperational => 0x7F,
        }
    }

    /// The state with heartbeat byte `b`, if any.
    #[must_use]
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x00 => Self::BootUp,
            0x04 => Self::Stopped,
            0x05 => Self::Operational,
            0x7F => Self::PreOperational,
            _ => return None,
        })
    }
}

/// A heartbeat or boot-up frame: id `0x700 + node`, one byte, the NMT state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Heartbeat {
    /// The sender.
    pub node: NodeId,
    /// Its NMT state ([`NmtState::BootUp`] for the boot-up message).
    pub state: NmtState,
}

impl Heartbeat {
    /// The frame.
    ///
    /// # Errors
    /// None in practice; typed for uniformity.
    pub fn encode(&self) -> Result<CanFrame, FrameError> {
        frame(self.node.cob_id(HEARTBEAT_BASE), &[self.state.byte()])
    }

    /// Decodes a heartbeat.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] outside `0x701..=0x77F`, [`DecodeError::Length`] unless one
    /// byte, [`DecodeError::Content`] for a state byte CiA 301 does not define.
    pub fn decode(frame: &CanFrame) -> Result<Self, DecodeError> {
        let node = (!frame.is_extended())
            .then(|| NodeId::from_cob_id(frame.id(), HEARTBEAT_BASE))
            .flatten()
            .ok_or(DecodeError::UnknownId(*frame))?;
        check_len(frame, "heartbeat", 1)?;
        let b = frame.data().first().copied().unwrap_or_default();
        let state = NmtState::from_byte(b).ok_or_else(|| DecodeError::Content {
            message: "heartbeat",
            reason: format!("unknown NMT state {b:#04x}"),
        })?;
        Ok(Self { node, state })
    }
}

/// A SYNC frame: id `0x080`, no data, or one byte of counter 1..=240 (CiA 301 §7.2.5.3.1).
/// The driver does not need SYNC (it uses no PDOs); the codec is here for bus tools.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SyncMessage {
    /// The optional counter.
    pub counter: Option<u8>,
}

impl SyncMessage {
    /// The frame.
    ///
    /// # Errors
    /// None in practice; typed for uniformity.
    pub fn encode(&self) -> Result<CanFrame, FrameError> {
        match self.counter {
            Some(c) => frame(SYNC_ID, &[c]),
            None => frame(SYNC_ID, &[]),
        }
    }

    /// Decodes a SYNC frame.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] for another id, [`DecodeError::Length`] for more than one byte,
    /// [`DecodeError::Content`] for a counter outside 1..=240.
    pub fn decode(frame: &CanFrame) -> Result<Self, DecodeError> {
        if frame.is_extended() || frame.id() != SYNC_ID {
            return Err(DecodeError::UnknownId(*frame));
        }
        match frame.data() {
            [] => Ok(Self { counter: None }),
            [c @ 1..=240] => Ok(Self { counter: Some(*c) }),
            [c] => Err(DecodeError::Content {
                message: "SYNC",
                reason: format!("counter {c} is outside 1..=240"),
            }),
            _ => Err(DecodeError::Length {
                message: "SYNC",
                got: frame.len(),
                expected: 1,
            }),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// EMCY

/// An emergency message: id `0x080 + node`, eight bytes: error code (u16 LE), error register
/// (object 0x1001), five manufacturer-specific bytes (CiA 301 §7.2.7.3.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Emergency {
    /// The sender.
    pub node: NodeId,
    /// The CiA 301 / CiA 402 error code; `0x00xx` means "error reset or no error".
    pub code: u16,
    /// The error register (object 0x1001; bits in [`error_register`]).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

impl Emergency {
    /// The frame.
    ///
    /// # Errors
    /// None in practice; typed for uniformity.
    pub fn encode(&self) -> Result<CanFrame, FrameError> {
        let [c0, c1] = self.code.to_le_bytes();
        let [v0, v1, v2, v3, v4] = self.vendor;
        frame(
            self.node.cob_id(EMCY_BASE),
            &[c0, c1, self.register, v0, v1, v2, v3, v4],
        )
    }

    /// Decodes an emergency message.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] outside `0x081..=0x0FF`, [`DecodeError::Length`] unless eight
    /// bytes.
    pub fn decode(frame: &CanFrame) -> Result<Self, DecodeError> {
        let node = (!frame.is_extended())
            .then(|| NodeId::from_cob_id(frame.id(), EMCY_BASE))
            .flatten()
            .ok_or(DecodeError::UnknownId(*frame))?;
        let [c0, c1, register, v0, v1, v2, v3, v4] = eight(frame, "EMCY")?;
        Ok(Self {
            node,
            code: u16::from_le_bytes([c0, c1]),
            register,
            vendor: [v0, v1, v2, v3, v4],
        })
    }

    /// Whether this is the "error reset / no error" message (codes `0x0000..=0x00FF`), which a
    /// device sends when its errors clear.
    #[must_use]
    pub fn is_reset(&self) -> bool {
        self.code & 0xFF00 == 0
    }

    /// What the code means ([`emergency_text`]).
    #[must_use]
    pub fn text(&self) -> &'static str {
        emergency_text(self.code)
    }
}

/// Bits of the error register, object 0x1001 (CiA 301 §7.5.2.2).
pub mod error_register {
    /// Generic error: set whenever any error is present.
    pub const GENERIC: u8 = 0x01;
    /// Current.
    pub const CURRENT: u8 = 0x02;
    /// Voltage.
    pub const VOLTAGE: u8 = 0x04;
    /// Temperature.
    pub const TEMPERATURE: u8 = 0x08;
    /// Communication error (overrun, error state).
    pub const COMMUNICATION: u8 = 0x10;
    /// Device profile specific.
    pub const PROFILE: u8 = 0x20;
    /// Manufacturer specific.
    pub const MANUFACTURER: u8 = 0x80;

    /// The error register a device sets for emergency code `code`: [`GENERIC`] and the bit of
    /// the code's class; 0 for the "no error" codes `0x00xx`.
    #[must_use]
    pub fn for_code(code: u16) -> u8 {
        if code & 0xFF00 == 0 {
            return 0;
        }
        GENERIC
            | match code >> 12 {
                0x2 => CURRENT,
                0x3 => VOLTAGE,
                0x4 => TEMPERATURE,
                0x8 if code >> 8 == 0x81 => COMMUNICATION,
                0x8 => PROFILE,
                0xF if code >> 8 == 0xFF => MANUFACTURER,
                _ => 0,
            }
    }
}

/// What an emergency error code means: the exact CiA 301 / CiA 402 code where it is a common one,
/// else its class (CiA 301 Table 21; the drive classes `0x83xx..0x88xx` from CiA 402).
#[must_use]
pub fn emergency_text(code: u16) -> &'static str {
    match code {
        0x0000..=0x00FF => "error reset or no error",
        0x1000 => "generic error",
        0x2310 => "continuous overcurrent",
        0x3210 => "DC link overvoltage",
        0x3220 => "DC link undervoltage",
        0x4310 => "excess drive temperature",
        0x7305 => "incremental sensor 1 fault",
        0x8100 => "communication error",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8200 => "protocol error",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8250 => "RPDO timeout",
        0x8611 => "following error",
        0x8612 => "reference limit",
        _ => match code >> 8 {
            0x10 => "generic error",
            0x21 => "current, device input side",
            0x22 => "current inside the device",
            0x23 => "current, device output side",
            0x31 => "mains voltage",
            0x32 => "voltage inside the device",
            0x33 => "output voltage",
            0x41 => "ambient temperature",
            0x42 => "device temperature",
            0x43 => "drive temperature",
            0x50..=0x5F => "device hardware",
            0x61 => "internal software",
            0x62 => "user software",
            0x63 => "data set",
            0x70..=0x7F => "additional modules",
            0x81 => "communication",
            0x82 => "protocol error",
            0x83 => "torque control",
            0x84 => "velocity speed controller",
            0x85 => "position controller",
            0x86 => "positioning controller",
            0x87 => "sync controller",
            0x88 => "winding controller",
            0x90..=0x9F => "external error",
            0xF0 => "additional functions",
            0xFF => "device specific",
            _ => match code >> 12 {
                0x1 => "generic error",
                0x2 => "current",
                0x3 => "voltage",
                0x4 => "temperature",
                0x6 => "device software",
                0x8 => "monitoring",
                _ => "unknown error code",
            },
        },
    }
}

// ---------------------------------------------------------------------------------------------
// SDO

/// Standard SDO abort codes (CiA 301 Table 22).
pub mod abort {
    /// Toggle bit not alternated.
    pub const TOGGLE_BIT: u32 = 0x0503_0000;
    /// SDO protocol timed out.
    pub const TIMEOUT: u32 = 0x0504_0000;
    /// Client/server command specifier not valid or unknown.
    pub const COMMAND_SPECIFIER: u32 = 0x0504_0001;
    /// Unsupported access to an object.
    pub const UNSUPPORTED_ACCESS: u32 = 0x0601_0000;
    /// Attempt to read a write-only object.
    pub const WRITE_ONLY: u32 = 0x0601_0001;
    /// Attempt to write a read-only object.
    pub const READ_ONLY: u32 = 0x0601_0002;
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: u32 = 0x0602_0000;
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH_MISMATCH: u32 = 0x0607_0010;
    /// Sub-index does not exist.
    pub const NO_SUBINDEX: u32 = 0x0609_0011;
    /// Invalid value for parameter / value range of parameter exceeded (download only).
    pub const VALUE_RANGE: u32 = 0x0609_0030;
    /// General error.
    pub const GENERAL: u32 = 0x0800_0000;
    /// Data cannot be transferred or stored to the application because of the device state.
    pub const DEVICE_STATE: u32 = 0x0800_0022;
}

/// What an SDO abort code means (CiA 301 Table 22).
#[must_use]
pub fn sdo_abort_text(code: u32) -> &'static str {
    match code {
        0x0503_0000 => "toggle bit not alternated",
        0x0504_0000 => "SDO protocol timed out",
        0x0504_0001 => "client/server command specifier not valid or unknown",
        0x0504_0002 => "invalid block size",
        0x0504_0003 => "invalid sequence number",
        0x0504_0004 => "CRC error",
        0x0504_0005 => "out of memory",
        0x0601_0000 => "unsupported access to an object",
        0x0601_0001 => "attempt to read a write-only object",
        0x0601_0002 => "attempt to write a read-only object",
        0x0602_0000 => "object does not exist in the object dictionary",
        0x0604_0041 => "object cannot be mapped to the PDO",
        0x0604_0042 => {
            "the number and length of the objects to be mapped would exceed the PDO length"
        }
        0x0604_0043 => "general parameter incompatibility",
        0x0604_0047 => "general internal incompatibility in the device",
        0x0606_0000 => "access failed due to a hardware error",
        0x0607_0010 => "data type does not match, length of service parameter does not match",
        0x0607_0012 => "data type does not match, length of service parameter too high",
        0x0607_0013 => "data type does not match, length of service parameter too low",
        0x0609_0011 => "sub-index does not exist",
        0x0609_0030 => "invalid value for parameter (value range exceeded)",
        0x0609_0031 => "value of parameter written too high",
        0x0609_0032 => "value of parameter written too low",
        0x0609_0036 => "maximum value is less than minimum value",
        0x060A_0023 => "resource not available: SDO connection",
        0x0800_0000 => "general error",
        0x0800_0020 => "data cannot be transferred or stored to the application",
        0x0800_0021 => {
            "data cannot be transferred or stored to the application because of local control"
        }
        0x0800_0022 => {
            "data cannot be transferred or stored to the application because of the present device state"
        }
        0x0800_0023 => {
            "object dictionary dynamic generation failed or no object dictionary present"
        }
        0x0800_0024 => "no data available",
        _ => "unknown abort code",
    }
}

/// The data of an expedited SDO transfer: one to four bytes, little-endian, with or without the
/// size indicated in the command byte.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SdoValue {
    data: [u8; 4],
    /// 1..=4 when the command byte indicates the size; `None` when it does not (then all four
    /// bytes are sent and the receiver takes as many as the object has).
    size: Option<u8>,
}

impl SdoValue {
    /// An unsigned 8-bit value.
    #[must_use]
    pub fn from_u8(v: u8) -> Self {
        Self::sized(u32::from(v), 1)
    }
    /// A signed 8-bit value.
    #[must_use]
    pub fn from_i8(v: i8) -> Self {
        Self::sized(u32::from(v.to_le_bytes()[0]), 1)
    }
    /// An unsigned 16-bit value.
    #[must_use]
    pub fn from_u16(v: u16) -> Self {
        Self::sized(u32::from(v), 2)
    }
    /// A signed 16-bit value.
    #[must_use]
    pub fn from_i16(v: i16) -> Self {
        Self::sized(u32::from(u16::from_le_bytes(v.to_le_bytes())), 2)
    }
    /// An unsigned 32-bit value.
    #[must_use]
    pub fn from_u32(v: u32) -> Self {
        Self::sized(v, 4)
    }
    /// A signed 32-bit value.
    #[must_use]
    pub fn from_i32(v: i32) -> Self {
        Self::sized(u32::from_le_bytes(v.to_le_bytes()), 4)
    }

    fn sized(v: u32, size: u8) -> Self {
        Self {
            data: v.to_le_bytes(),
            size: Some(size),
        }
    }

    /// `bytes` (1 to 4 of them) with the size indicated; `None` for other lengths.
    #[must_use]
    pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
        if !(1..=4).contains(&bytes.len()) {
            return None;
        }
        let mut data = [0; 4];
        data[..bytes.len()].copy_from_slice(bytes);
        Some(Self {
            data,
            size: u8::try_from(bytes.len()).ok(),
        })
    }

    /// Four bytes sent without a size indication (command `0x22` / `0x42`).
    #[must_use]
    pub fn size_not_indicated(data: [u8; 4]) -> Self {
        Self { data, size: None }
    }

    /// The indicated size in bytes, `None` if not indicated.
    #[must_use]
    pub fn size(&self) -> Option<usize> {
        self.size.map(usize::from)
    }

    /// The data bytes: the indicated number, or all four.
    #[must_use]
    pub fn bytes(&self) -> &[u8] {
        let n = self.size.map_or(4, usize::from);
        self.data.get(..n).unwrap_or(&self.data)
    }

    /// Whether the value can stand for an object of `n` bytes: the size is `n` or unindicated.
    #[must_use]
    pub fn fits(&self, n: usize) -> bool {
        self.size.is_none_or(|s| usize::from(s) == n)
    }

    /// As a `u8`, if it [`fits`](Self::fits) one byte.
    #[must_use]
    pub fn to_u8(&self) -> Option<u8> {
        self.fits(1).then_some(self.data[0])
    }
    /// As an `i8`, if it fits one byte.
    #[must_use]
    pub fn to_i8(&self) -> Option<i8> {
        self.fits(1).then(|| i8::from_le_bytes([self.data[0]]))
    }
    /// As a `u16`, if it fits two bytes.
    #[must_use]
    pub fn to_u16(&self) -> Option<u16> {
        self.fits(2)
            .then(|| u16::from_le_bytes([self.data[0], self.data[1]]))
    }
    /// As an `i16`, if it fits two bytes.
    #[must_use]
    pub fn to_i16(&self) -> Option<i16> {
        self.fits(2)
            .then(|| i16::from_le_bytes([self.data[0], self.data[1]]))
    }
    /// As a `u32`, if it fits four bytes.
    #[must_use]
    pub fn to_u32(&self) -> Option<u32> {
        self.fits(4).then(|| u32::from_le_bytes(self.data))
    }
    /// As an `i32`, if it fits four bytes.
    #[must_use]
    pub fn to_i32(&self) -> Option<i32> {
        self.fits(4).then(|| i32::from_le_bytes(self.data))
    }
}

/// Command byte for an expedited initiate with `size` (`0x23`/`0x27`/`0x2B`/`0x2F` for a download
/// of 4/3/2/1 bytes, `0x22` unindicated; `base` 0x40 gives the upload response forms).
fn expedited_command(base: u8, size: Option<u8>) -> u8 {
    match size {
        Some(n @ 1..=4) => base | 0x03 | ((4 - n) << 2),
        _ => base | 0x02,
    }
}

/// The value of an expedited initiate frame with command byte `cmd` and data `d`.
fn expedited_value(cmd: u8, d: [u8; 4], message: &'static str) -> Result<SdoValue, DecodeError> {
    if cmd & 0x02 == 0 {
        return Err(DecodeError::Content {
            message,
            reason: format!("command {cmd:#04x} starts a segmented transfer (not supported)"),
        });
    }
    Ok(if cmd & 0x01 == 0 {
        SdoValue::size_not_indicated(d)
    } else {
        let n = 4 - usize::from((cmd >> 2) & 0x03);
        SdoValue {
            data: d,
            size: u8::try_from(n).ok(),
        }
    })
}

fn sdo_frame(
    id: u32,
    cmd: u8,
    index: u16,
    subindex: u8,
    d: [u8; 4],
) -> Result<CanFrame, FrameError> {
    let [i0, i1] = index.to_le_bytes();
    frame(id, &[cmd, i0, i1, subindex, d[0], d[1], d[2], d[3]])
}

fn unsupported(cmd: u8, message: &'static str) -> DecodeError {
    DecodeError::Content {
        message,
        reason: format!("command {cmd:#04x} is not an expedited SDO transfer (not supported)"),
    }
}

/// A client→server (host→drive) SDO message on `0x600 + node`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SdoRequest {
    /// Expedited download (write): command `0x23`/`0x27`/`0x2B`/`0x2F` (4/3/2/1 bytes) or
    /// `0x22` (size not indicated).
    Download {
        /// Object index.
        index: u16,
        /// Subindex.
        subindex: u8,
        /// The value.
        value: SdoValue,
    },
    /// Initiate upload (read): command `0x40`.
    Upload {
        /// Object index.
        index: u16,
        /// Subindex.
        subindex: u8,
    },
    /// Abort transfer: command `0x80`, u32 abort code in bytes 4–7.
    Abort {
        /// Object index.
        index: u16,
        /// Subindex.
        subindex: u8,
        /// The abort code ([`abort`]).
        code: u32,
    },
}

impl SdoRequest {
    /// The object index.
    #[must_use]
    pub fn index(&self) -> u16 {
        match *self {
            Self::Download { index, .. }
            | Self::Upload { index, .. }
            | Self::Abort { index, .. } => index,
        }
    }

    /// The subindex.
    #[must_use]
    pub fn subindex(&self) -> u8 {
        match *self {
            Self::Download { subindex, .. }
            | Self::Upload { subindex, .. }
            | Self::Abort { subindex, .. } => subindex,
        }
    }

    /// The frame to `node`.
    ///
    /// # Errors
    /// None in practice; typed for uniformity.
    pub fn encode(&self, node: NodeId) -> Result<CanFrame, FrameError> {
        let id = node.cob_id(SDO_REQUEST_BASE);
        match *self {
            Self::Download {
                index,
                subindex,
                value,
            } => sdo_frame(
                id,
                expedited_command(0x20, value.size),
                index,
                subindex,
                value.data,
            ),
            Self::Upload { index, subindex } => sdo_frame(id, 0x40, index, subindex, [0; 4]),
            Self::Abort {
                index,
                subindex,
                code,
            } => sdo_frame(id, 0x80, index, subindex, code.to_le_bytes()),
        }
    }

    /// Decodes a request and the node it is addressed to.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] outside `0x601..=0x67F`, [`DecodeError::Length`] unless eight
    /// bytes, [`DecodeError::Content`] for segmented or block transfers and unknown commands.
    pub fn decode(frame: &CanFrame) -> Result<(NodeId, Self), DecodeError> {
        const MESSAGE: &str = "SDO request";
        let SdoFields {
            node,
            cmd,
            index,
            subindex,
            data: d,
        } = SdoFields::decode(frame, SDO_REQUEST_BASE, MESSAGE)?;
        let request = match cmd >> 5 {
            1 => Self::Download {
                index,
                subindex,
                value: expedited_value(cmd, d, MESSAGE)?,
            },
            2 => Self::Upload { index, subindex },
            4 => Self::Abort {
                index,
                subindex,
                code: u32::from_le_bytes(d),
            },
            _ => return Err(unsupported(cmd, MESSAGE)),
        };
        Ok((node, request))
    }
}

/// The fields every expedited SDO frame has, whichever way it goes.
struct SdoFields {
    node: NodeId,
    cmd: u8,
    index: u16,
    subindex: u8,
    data: [u8; 4],
}

impl SdoFields {
    /// The fields of an SDO frame on `base + node`.
    fn decode(frame: &CanFrame, base: u32, message: &'static str) -> Result<Self, DecodeError> {
        let node = (!frame.is_extended())
            .then(|| NodeId::from_cob_id(frame.id(), base))
            .flatten()
            .ok_or(DecodeError::UnknownId(*frame))?;
        let [cmd, i0, i1, subindex, d0, d1, d2, d3] = eight(frame, message)?;
        Ok(Self {
            node,
            cmd,
            index: u16::from_le_bytes([i0, i1]),
            subindex,
            data: [d0, d1, d2, d3],
        })
    }
}

/// A server→client (drive→host) SDO message on `0x580 + node`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SdoResponse {
    /// Download acknowledged: command `0x60`.
    Downloaded {
        /// Object index.
        index: u16,
        /// Subindex.
        subindex: u8,
    },
    /// Expedited upload response: `0x43`/`0x47`/`0x4B`/`0x4F` (4/3/2/1 bytes) or `0x42` (size
    /// not indicated).
    Uploaded {
        /// Object index.
        index: u16,
        /// Subindex.
        subindex: u8,
        /// The value.
        value: SdoValue,
    },
    /// Transfer aborted: command `0x80`, u32 abort code in bytes 4–7.
    Abort {
        /// Object index.
        index: u16,
        /// Subindex.
        subindex: u8,
        /// The abort code ([`abort`], [`sdo_abort_text`]).
        code: u32,
    },
}

impl SdoResponse {
    /// The object index.
    #[must_use]
    pub fn index(&self) -> u16 {
        match *self {
            Self::Downloaded { index, .. }
            | Self::Uploaded { index, .. }
            | Self::Abort { index, .. } => index,
        }
    }

    /// The subindex.
    #[must_use]
    pub fn subindex(&self) -> u8 {
        match *self {
            Self::Downloaded { subindex, .. }
            | Self::Uploaded { subindex, .. }
            | Self::Abort { subindex, .. } => subindex,
        }
    }

    /// The frame from `node`.
    ///
    /// # Errors
    /// None in practice; typed for uniformity.
    pub fn encode(&self, node: NodeId) -> Result<CanFrame, FrameError> {
        let id = node.cob_id(SDO_RESPONSE_BASE);
        match *self {
            Self::Downloaded { index, subindex } => sdo_frame(id, 0x60, index, subindex, [0; 4]),
            Self::Uploaded {
                index,
                subindex,
                value,
            } => sdo_frame(
                id,
                expedited_command(0x40, value.size),
                index,
                subindex,
                value.data,
            ),
            Self::Abort {
                index,
                subindex,
                code,
            } => sdo_frame(id, 0x80, index, subindex, code.to_le_bytes()),
        }
    }

    /// Decodes a response and the node that sent it.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] outside `0x581..=0x5FF`, [`DecodeError::Length`] unless eight
    /// bytes, [`DecodeError::Content`] for segmented or block transfers and unknown commands.
    pub fn decode(frame: &CanFrame) -> Result<(NodeId, Self), DecodeError> {
        const MESSAGE: &str = "SDO response";
        let SdoFields {
            node,
            cmd,
            index,
            subindex,
            data: d,
        } = SdoFields::decode(frame, SDO_RESPONSE_BASE, MESSAGE)?;
        let response = match cmd >> 5 {
            2 => Self::Uploaded {
                index,
                subindex,
                value: expedited_value(cmd, d, MESSAGE)?,
            },
            3 => Self::Downloaded { index, subindex },
            4 => Self::Abort {
                index,
                subindex,
                code: u32::from_le_bytes(d),
            },
            _ => return Err(unsupported(cmd, MESSAGE)),
        };
        Ok((node, response))
    }
}

/// Any of the messages above, dispatched on the identifier.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CanOpenMessage {
    /// NMT command.
    Nmt(Nmt),
    /// SYNC.
    Sync(SyncMessage),
    /// Emergency.
    Emergency(Emergency),
    /// SDO request to a node.
    SdoRequest(NodeId, SdoRequest),
    /// SDO response from a node.
    SdoResponse(NodeId, SdoResponse),
    /// Heartbeat or boot-up.
    Heartbeat(Heartbeat),
}

impl CanOpenMessage {
    /// Decodes any NMT, SYNC, EMCY, SDO or heartbeat frame.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] for other identifiers (PDOs, LSS, 29-bit frames); the
    /// message's own decoder's error otherwise.
    pub fn decode(frame: &CanFrame) -> Result<Self, DecodeError> {
        if frame.is_extended() {
            return Err(DecodeError::UnknownId(*frame));
        }
        match frame.id() {
            NMT_ID => Nmt::decode(frame).map(Self::Nmt),
            SYNC_ID => SyncMessage::decode(frame).map(Self::Sync),
            0x081..=0x0FF => Emergency::decode(frame).map(Self::Emergency),
            0x581..=0x5FF => SdoResponse::decode(frame).map(|(n, r)| Self::SdoResponse(n, r)),
            0x601..=0x67F => SdoRequest::decode(frame).map(|(n, r)| Self::SdoRequest(n, r)),
            0x701..=0x77F => Heartbeat::decode(frame).map(Self::Heartbeat),
            _ => Err(DecodeError::UnknownId(*frame)),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// CiA 402 objects, controlword, statusword

/// Object indices the driver and the simulated drive use (CiA 301, CiA 402).
pub mod object {
    /// Device type (u32, RO): `0x0002_0192` for a CiA 402 servo drive.
    pub const DEVICE_TYPE: u16 = 0x1000;
    /// Error register (u8, RO).
    pub const ERROR_REGISTER: u16 = 0x1001;
    /// Producer heartbeat time (u16, ms, RW; 0 = off).
    pub const HEARTBEAT_PRODUCER_TIME: u16 = 0x1017;
    /// Error code (u16, RO): the last CiA 402 error, 0 when none.
    pub const ERROR_CODE: u16 = 0x603F;
    /// Controlword (u16, RW).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (u16, RO).
    pub const STATUSWORD: u16 = 0x6041;
    /// Modes of operation (i8, RW).
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display (i8, RO).
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    /// Position actual value (i32, counts, RO).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Position window (u32, counts, RW): target reached when within it.
    pub const POSITION_WINDOW: u16 = 0x6067;
    /// Velocity actual value (i32, velocity units, RO).
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Motor rated current (u32, mA, RW).
    pub const MOTOR_RATED_CURRENT: u16 = 0x6075;
    /// Current actual value (i16, per-mille of rated current, RO).
    pub const CURRENT_ACTUAL: u16 = 0x6078;
    /// Target position (i32, counts, RW).
    pub const TARGET_POSITION: u16 = 0x607A;
    /// Profile velocity (u32, velocity units, RW).
    pub const PROFILE_VELOCITY: u16 = 0x6081;
    /// Profile acceleration (u32, acceleration units, RW).
    pub const PROFILE_ACCELERATION: u16 = 0x6083;

    /// The device profile number in the low 16 bits of [`DEVICE_TYPE`].
    pub const PROFILE_402: u32 = 402;
    /// The device type of a CiA 402 servo drive (type 0x0002, profile 402).
    pub const DEVICE_TYPE_SERVO_402: u32 = 0x0002_0192;
    /// Mode of operation: profile position.
    pub const MODE_PROFILE_POSITION: i8 = 1;
}

/// Controlword (0x6040) commands and bits (CiA 402 §6.3.1, Table 4).
pub mod controlword {
    /// Disable voltage (transitions 7, 9, 10, 12): to SWITCH ON DISABLED.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop (transitions 7, 10, 11).
    pub const QUICK_STOP: u16 = 0x0002;
    /// Shutdown (transitions 2, 6, 8): to READY TO SWITCH ON.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on (transition 3) or disable operation (5): to SWITCHED ON.
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation (transitions 4, 16; from READY TO SWITCH ON 3 + 4).
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Fault reset, on the rising edge of this bit (transition 15).
    pub const FAULT_RESET: u16 = 0x0080;

    /// Bit 4, profile position: new set-point.
    pub const NEW_SET_POINT: u16 = 0x0010;
    /// Bit 5, profile position: change set immediately (else finish the running move first).
    pub const CHANGE_SET_IMMEDIATELY: u16 = 0x0020;
    /// Bit 6, profile position: the target is relative.
    pub const RELATIVE: u16 = 0x0040;
    /// Bit 8: halt.
    pub const HALT: u16 = 0x0100;
}

/// Statusword (0x6041) bits (CiA 402 §6.3.2).
pub mod statusword {
    /// Ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 0x0001;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 0x0002;
    /// Operation enabled.
    pub const OPERATION_ENABLED: u16 = 0x0004;
    /// Fault.
    pub const FAULT: u16 = 0x0008;
    /// Voltage enabled (high voltage applied).
    pub const VOLTAGE_ENABLED: u16 = 0x0010;
    /// Quick stop (active low: 0 while a quick stop is active).
    pub const QUICK_STOP: u16 = 0x0020;
    /// Switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 0x0040;
    /// Warning.
    pub const WARNING: u16 = 0x0080;
    /// Remote: the controlword is processed.
    pub const REMOTE: u16 = 0x0200;
    /// Bit 10: target reached.
    pub const TARGET_REACHED: u16 = 0x0400;
    /// Bit 12, profile position: set-point acknowledge.
    pub const SET_POINT_ACKNOWLEDGE: u16 = 0x1000;
    /// Bit 13, profile position: following error.
    pub const FOLLOWING_ERROR: u16 = 0x2000;
}

/// A state of the CiA 402 drive state machine (CiA 402 §6.2, Figure 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DriveState {
    /// Initialising; the drive moves on by itself (transition 1).
    NotReadyToSwitchOn,
    /// Initialised; no power to the motor.
    SwitchOnDisabled,
    /// Ready; no power to the motor.
    ReadyToSwitchOn,
    /// Power stage on, motor not driven.
    SwitchedOn,
    /// The motor follows the set-points.
    OperationEnabled,
    /// Stopping or stopped by a quick stop, motor powered.
    QuickStopActive,
    /// Reacting to a fault; goes to FAULT by itself (transition 14).
    FaultReactionActive,
    /// Faulted; no power to the motor until a fault reset.
    Fault,
}

impl DriveState {
    /// The state a statusword shows (masks `0x4F` / `0x6F`), `None` for a pattern the standard
    /// does not define.
    #[must_use]
    pub fn from_statusword(sw: u16) -> Option<Self> {
        match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => Some(Self::NotReadyToSwitchOn),
            (0x40, _) => Some(Self::SwitchOnDisabled),
            (0x0F, _) => Some(Self::FaultReactionActive),
            (0x08, _) => Some(Self::Fault),
            (_, 0x21) => Some(Self::ReadyToSwitchOn),
            (_, 0x23) => Some(Self::SwitchedOn),
            (_, 0x27) => Some(Self::OperationEnabled),
            (_, 0x07) => Some(Self::QuickStopActive),
            _ => None,
        }
    }

    /// The statusword bits that define the state (bits 0–3, 5, 6).
    #[must_use]
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x00,
            Self::SwitchOnDisabled => 0x40,
            Self::ReadyToSwitchOn => 0x21,
            Self::SwitchedOn => 0x23,
            Self::OperationEnabled => 0x27,
            Self::QuickStopActive => 0x07,
            Self::FaultReactionActive => 0x0F,
            Self::Fault => 0x08,
        }
    }

    /// The state's name as CiA 402 writes it.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::NotReadyToSwitchOn => "NOT READY TO SWITCH ON",
            Self::SwitchOnDisabled => "SWITCH ON DISABLED",
            Self::ReadyToSwitchOn => "READY TO SWITCH ON",
            Self::SwitchedOn => "SWITCHED ON",
            Self::OperationEnabled => "OPERATION ENABLED",
            Self::QuickStopActive => "QUICK STOP ACTIVE",
            Self::FaultReactionActive => "FAULT REACTION ACTIVE",
            Self::Fault => "FAULT",
        }
    }

    /// Whether the drive is faulted or reacting to a fault.
    #[must_use]
    pub fn is_fault(self) -> bool {
        matches!(self, Self::Fault | Self::FaultReactionActive)
    }
}

impl fmt::Display for DriveState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

fn state_name(sw: u16) -> String {
    DriveState::from_statusword(sw).map_or_else(
        || format!("statusword {sw:#06x}, an undefined state"),
        |s| format!("{s} (statusword {sw:#06x})"),
    )
}

// ---------------------------------------------------------------------------------------------
// Configuration and scaling

/// Encoder counts per motor turn when the configuration does not say: 2¹⁷, a common 17-bit
/// single-turn encoder. Vendor-specific: check the drive's feed constant / encoder resolution.
pub const DEFAULT_COUNTS_PER_TURN: f64 = 131_072.0;

/// Motor rated current the simulated drive reports in 0x6075 when the configuration gives none,
/// mA.
pub const DEFAULT_SIM_RATED_CURRENT_MA: u32 = 10_000;

/// The unit of the drive's velocities (0x606C velocity actual, 0x6081 profile velocity).
/// Vendor-specific (the CiA 402 factor group); the default reading is counts per second.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocityUnit {
    /// Encoder counts per second (the default).
    #[default]
    CountsPerSecond,
    /// Motor revolutions per minute.
    Rpm,
    /// Any other unit, given as drive units per motor turn per second (e.g. 600 for 0.1 rpm).
    PerTurnPerSecond(f64),
}

/// Conversions between motor turns and the drive's integer units, shared by the driver and the
/// simulated drive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cia402Scaling {
    /// Encoder counts per motor turn (0x607A, 0x6064).
    pub counts_per_turn: f64,
    /// Velocity units (0x606C, 0x6081) per motor turn per second; acceleration units (0x6083)
    /// are taken as velocity units per second (the CiA 402 factor group's default reading).
    pub velocity_per_turn_per_s: f64,
}

impl Cia402Scaling {
    /// Counts for a position of `turns`, rounded.
    ///
    /// # Errors
    /// [`RigError::OutOfRange`] for a non-finite position or one beyond the drive's i32 range.
    pub fn position_counts(&self, turns: f64) -> Result<i32, RigError> {
        to_i32(turns * self.counts_per_turn).ok_or(RigError::OutOfRange {
            what: "CiA 402 target position (turns)",
            value: turns,
            reason: "must be finite and within the drive's 32-bit count range",
        })
    }

    /// Counts for `turns`, saturated at the i32 range (NaN gives 0): for simulated feedback.
    #[must_use]
    pub fn position_counts_saturating(&self, turns: f64) -> i32 {
        #[allow(clippy::cast_possible_truncation)]
        let counts = (turns * self.counts_per_turn).round() as i32;
        counts
    }

    /// Turns at `counts`.
    #[must_use]
    pub fn position_turns(&self, counts: i32) -> f64 {
        f64::from(counts) / self.counts_per_turn
    }

    /// Turns per second at a drive velocity of `velocity` units.
    #[must_use]
    pub fn speed_turns_per_s(&self, velocity: i32) -> f64 {
        f64::from(velocity) / self.velocity_per_turn_per_s
    }

    /// Drive velocity units for `turns_per_s`, saturated (NaN gives 0): for simulated feedback.
    #[must_use]
    pub fn velocity_saturating(&self, turns_per_s: f64) -> i32 {
        #[allow(clippy::cast_possible_truncation)]
        let v = (turns_per_s * self.velocity_per_turn_per_s).round() as i32;
        v
    }

    /// Profile velocity (0x6081) units for `turns_per_s`.
    ///
    /// # Errors
    /// [`RigError::OutOfRange`] unless finite, non-negative and within u32.
    pub fn profile_velocity(&self, turns_per_s: f64) -> Result<u32, RigError> {
        to_u32(turns_per_s * self.velocity_per_turn_per_s).ok_or(RigError::OutOfRange {
            what: "CiA 402 profile velocity (turns/s)",
            value: turns_per_s,
            reason: "must be finite, non-negative and within the drive's 32-bit range",
        })
    }

    /// Profile acceleration (0x6083) units for `turns_per_s2`.
    ///
    /// # Errors
    /// [`RigError::OutOfRange`] unless finite, non-negative and within u32.
    pub fn profile_acceleration(&self, turns_per_s2: f64) -> Result<u32, RigError> {
        to_u32(turns_per_s2 * self.velocity_per_turn_per_s).ok_or(RigError::OutOfRange {
            what: "CiA 402 profile acceleration (turns/s²)",
            value: turns_per_s2,
            reason: "must be finite, non-negative and within the drive's 32-bit range",
        })
    }
}

#[allow(clippy::cast_possible_truncation)]
fn to_i32(x: f64) -> Option<i32> {
    let r = x.round();
    (r.is_finite() && r >= f64::from(i32::MIN) && r <= f64::from(i32::MAX)).then_some(r as i32)
}

#[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
fn to_u32(x: f64) -> Option<u32> {
    let r = x.round();
    (r.is_finite() && r >= 0.0 && r <= f64::from(u32::MAX)).then_some(r as u32)
}

/// Motor current, A, from 0x6078 (`per_mille` of the rated current) and 0x6075 (`rated_ma`, mA).
#[must_use]
pub fn current_amps(per_mille: i16, rated_ma: u32) -> f64 {
    f64::from(per_mille) * f64::from(rated_ma) / 1e6
}

/// 0x6078 per-mille for `amps` at a rated current of `rated_ma` mA, saturated (0 if unrated).
#[must_use]
pub fn current_per_mille(amps: f64, rated_ma: u32) -> i16 {
    if rated_ma == 0 {
        return 0;
    }
    #[allow(clippy::cast_possible_truncation)]
    let pm = (amps * 1e6 / f64::from(rated_ma)).round() as i16;
    pm
}

/// One CiA 402 drive on the bus. A plain serde struct; every field has a default, so a
/// configuration file may give only `node_id`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Cia402Config {
    /// CANopen node id, 1..=127. Default 1.
    pub node_id: u8,
    /// Encoder counts per motor turn. Vendor-specific; default [`DEFAULT_COUNTS_PER_TURN`]
    /// (2¹⁷).
    pub counts_per_turn: f64,
    /// The drive's velocity unit. Default counts per second.
    pub velocity_unit: VelocityUnit,
    /// Motor rated current, mA, to turn 0x6078 into amperes. `None` (default): read 0x6075 at
    /// enable; if the drive has no such object, currents are reported as `None`.
    pub rated_current_ma: Option<u32>,
    /// How long to wait for each SDO reply, ms. Default 50.
    pub sdo_timeout_ms: u64,
    /// How long the drive may take for one state-machine transition, a mode change or a
    /// set-point acknowledge, ms. Default 200.
    pub state_timeout_ms: u64,
    /// Heartbeat consumer time: the host reports the drive silent when no heartbeat came for
    /// this long, ms. Default 100.
    pub heartbeat_timeout_ms: u64,
    /// Heartbeat producer time written to the drive's 0x1017 at enable, ms. Default 20; 0 turns
    /// the drive's heartbeat off and with it the host's check (not recommended).
    pub heartbeat_producer_ms: u16,
    /// Profile velocity to write to 0x6081 at enable, motor turns/s. Default `None` (leave the
    /// drive's).
    pub profile_velocity: Option<f64>,
    /// Profile acceleration to write to 0x6083 at enable, motor turns/s². Default `None`.
    pub profile_acceleration: Option<f64>,
    /// Whether new set-points interrupt the running move (controlword bit 5). Default `true`:
    /// the host streams targets and the newest one wins.
    pub change_set_immediately: bool,
}

impl Default for Cia402Config {
    fn default() -> Self {
        Self {
            node_id: 1,
            counts_per_turn: DEFAULT_COUNTS_PER_TURN,
            velocity_unit: VelocityUnit::CountsPerSecond,
            rated_current_ma: None,
            sdo_timeout_ms: 50,
            state_timeout_ms: 200,
            heartbeat_timeout_ms: 100,
            heartbeat_producer_ms: 20,
            profile_velocity: None,
            profile_acceleration: None,
            change_set_immediately: true,
        }
    }
}

impl Cia402Config {
    /// The default configuration for node `node_id`.
    #[must_use]
    pub fn for_node(node_id: u8) -> Self {
        Self {
            node_id,
            ..Self::default()
        }
    }

    /// The node id.
    ///
    /// # Errors
    /// [`RigError::Config`] unless 1..=127.
    pub fn node(&self) -> Result<NodeId, RigError> {
        NodeId::new(self.node_id)
    }

    /// The unit conversions this configuration implies.
    #[must_use]
    pub fn scaling(&self) -> Cia402Scaling {
        let velocity_per_turn_per_s = match self.velocity_unit {
            VelocityUnit::CountsPerSecond => self.counts_per_turn,
            VelocityUnit::Rpm => 60.0,
            VelocityUnit::PerTurnPerSecond(k) => k,
        };
        Cia402Scaling {
            counts_per_turn: self.counts_per_turn,
            velocity_per_turn_per_s,
        }
    }

    /// Checks every field.
    ///
    /// # Errors
    /// [`RigError::Config`] naming the first bad field.
    pub fn validate(&self) -> Result<(), RigError> {
        self.node()?;
        let bad = |what: String| Err(RigError::Config(what));
        if !(self.counts_per_turn.is_finite() && self.counts_per_turn > 0.0) {
            return bad(format!(
                "counts_per_turn {} must be positive",
                self.counts_per_turn
            ));
        }
        let v = self.scaling().velocity_per_turn_per_s;
        if !(v.is_finite() && v > 0.0) {
            return bad(format!("velocity unit scale {v} must be positive"));
        }
        if self.rated_current_ma == Some(0) {
            return bad("rated_current_ma must be positive".into());
        }
        if self.sdo_timeout_ms == 0 || self.state_timeout_ms == 0 || self.heartbeat_timeout_ms == 0
        {
            return bad("sdo, state and heartbeat timeouts must be at least 1 ms".into());
        }
        if self.heartbeat_producer_ms > 0
            && self.heartbeat_timeout_ms <= u64::from(self.heartbeat_producer_ms)
        {
            return bad(format!(
                "heartbeat_timeout_ms {} must exceed heartbeat_producer_ms {}",
                self.heartbeat_timeout_ms, self.heartbeat_producer_ms
            ));
        }
        let scaling = self.scaling();
        if let Some(v) = self.profile_velocity {
            scaling
                .profile_velocity(v)
                .map_err(|e| RigError::Config(e.to_string()))?;
        }
        if let Some(a) = self.profile_acceleration {
            scaling
                .profile_acceleration(a)
                .map_err(|e| RigError::Config(e.to_string()))?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// The driver

/// Events kept for the next [`Actuator::poll`] at most (the first ones are kept).
const MAX_EVENTS: usize = 32;
/// Frames one poll takes off the bus at most (the rest wait for the next).
const MAX_POLL_FRAMES: usize = 4096;
/// Frames an SDO wait still reads after its deadline before giving up (a flooded bus).
const MAX_LATE_FRAMES: usize = 256;
/// Pause between statusword reads while waiting for the drive to change state.
const STATE_POLL_INTERVAL: Duration = Duration::from_millis(1);
/// State-machine steps `enable` takes at most (fault → … → OPERATION ENABLED is five).
const MAX_ENABLE_STEPS: usize = 8;

/// Something the drive sent spontaneously, kept for the next poll.
#[derive(Clone, Copy, Debug)]
enum Event {
    Emergency(Emergency),
    Rebooted,
    Stopped,
}

/// A CiA 402 drive in profile position mode, driven over SDO.
///
/// - [`enable`](Actuator::enable): NMT pre-operational (a drive whose 0x6007 abort-connection
///   option treats NMT state changes as a communication error may object; call it for
///   bring-up, not while moving); checks 0x1000 is a CiA 402 device;
///   writes the heartbeat producer time 0x1017, mode 0x6060 = 1 (profile position, verified in
///   0x6061) and the optional profile velocity/acceleration; reads 0x6075 if the rated current is
///   not configured; NMT start; then walks the state machine from wherever it is to OPERATION
///   ENABLED (fault reset 0x00 → 0x80 if faulted, then 0x06 → 0x07 → 0x0F), checking each
///   step in 0x6041. From QUICK STOP ACTIVE it sends enable operation (transition 16); a drive
///   whose quick-stop option code does not allow that is taken through SWITCH ON DISABLED.
/// - [`set_target`](Actuator::set_target): checks OPERATION ENABLED, writes 0x607A, sets
///   controlword bits 4 (new set-point) and 5 (if configured), waits for statusword bit 12
///   (set-point acknowledge), clears bit 4.
/// - [`read`](Actuator::read): 0x6041, 0x6064, 0x606C and (if the rated current is known)
///   0x6078; a drive in FAULT is a [`RigError::Emergency`] with 0x603F and 0x1001.
/// - [`poll`](Actuator::poll): takes in heartbeats and EMCY frames; the first emergency since
///   the last poll, a reboot (boot-up after enable), NMT STOPPED or an overdue heartbeat is an
///   error. Heartbeats are supervised from the moment enable writes a non-zero 0x1017.
/// - [`stop`](Actuator::stop): quick stop (0x02); the drive holds in QUICK STOP ACTIVE until
///   [`enable`](Actuator::enable) brings it back.
/// - [`disable`](Actuator::disable): disable voltage (0x00), to SWITCH ON DISABLED from any
///   powered state (shutdown 0x06 would not leave QUICK STOP ACTIVE).
/// - [`clear_faults`](Actuator::clear_faults): in FAULT, a rising edge of bit 7 (0x00 → 0x80),
///   then 0x00; the drive is left in SWITCH ON DISABLED.
pub struct Cia402Servo<B: CanBus> {
    bus: B,
    config: Cia402Config,
    node: NodeId,
    scaling: Cia402Scaling,
    name: String,
    stats: FrameStats,
    sdo_timeout: Duration,
    state_timeout: Duration,
    heartbeat_timeout: Duration,
    rated_current_ma: Option<u32>,
    nmt_state: Option<NmtState>,
    last_heartbeat: Option<Instant>,
    /// When heartbeat supervision started (enable configured 0x1017), if it has.
    watch_since: Option<Instant>,
    /// Whether enable configured the drive since its last boot-up.
    configured: bool,
    events: VecDeque<Event>,
    alarms: u16,
    last_emergency: Option<Emergency>,
}

impl<B: CanBus> Cia402Servo<B> {
    /// A driver for the drive `config` describes on `bus`. Sends nothing until
    /// [`enable`](Actuator::enable).
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration is invalid.
    pub fn new(bus: B, config: Cia402Config) -> Result<Self, RigError> {
        config.validate()?;
        let node = config.node()?;
        Ok(Self {
            bus,
            node,
            scaling: config.scaling(),
            name: format!("CiA 402 node {node}"),
            stats: FrameStats::default(),
            sdo_timeout: Duration::from_millis(config.sdo_timeout_ms),
            state_timeout: Duration::from_millis(config.state_timeout_ms),
            heartbeat_timeout: Duration::from_millis(config.heartbeat_timeout_ms),
            rated_current_ma: config.rated_current_ma,
            nmt_state: None,
            last_heartbeat: None,
            watch_since: None,
            configured: false,
            events: VecDeque::new(),
            alarms: 0,
            last_emergency: None,
            config,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &Cia402Config {
        &self.config
    }

    /// The node id.
    #[must_use]
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The NMT state of the drive's latest heartbeat, if one came.
    #[must_use]
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.nmt_state
    }

    /// The latest emergency message from the drive (including "error reset" ones).
    #[must_use]
    pub fn last_emergency(&self) -> Option<Emergency> {
        self.last_emergency
    }

    /// The motor rated current in use, mA (configured or read from 0x6075 at enable).
    #[must_use]
    pub fn rated_current_ma(&self) -> Option<u32> {
        self.rated_current_ma
    }

    /// Sends NMT `command` to this node.
    ///
    /// # Errors
    /// A bus error.
    pub fn nmt(&mut self, command: NmtCommand) -> Result<(), RigError> {
        let frame = Nmt {
            command,
            node: Some(self.node),
        }
        .encode()
        .map_err(BusError::from)?;
        self.send(&frame)
    }

    /// Reads object `index.subindex` (expedited SDO upload).
    ///
    /// # Errors
    /// [`RigError::Timeout`] without a reply within the SDO timeout, [`RigError::SdoAbort`] if
    /// the drive aborts, a bus error.
    pub fn sdo_upload(&mut self, index: u16, subindex: u8) -> Result<SdoValue, RigError> {
        match self.transfer(SdoRequest::Upload { index, subindex })? {
            SdoResponse::Uploaded { value, .. } => Ok(value),
            other => Err(self.unexpected(other)),
        }
    }

    /// Writes `value` to object `index.subindex` (expedited SDO download).
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload).
    pub fn sdo_download(
        &mut self,
        index: u16,
        subindex: u8,
        value: SdoValue,
    ) -> Result<(), RigError> {
        match self.transfer(SdoRequest::Download {
            index,
            subindex,
            value,
        })? {
            SdoResponse::Downloaded { .. } => Ok(()),
            other => Err(self.unexpected(other)),
        }
    }

    /// Reads the statusword 0x6041.
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload).
    pub fn statusword(&mut self) -> Result<u16, RigError> {
        self.read_typed(object::STATUSWORD, 0, 2, SdoValue::to_u16)
    }

    /// Reads the statusword and decodes the drive state.
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload); [`RigError::State`] for an undefined statusword.
    pub fn drive_state(&mut self) -> Result<DriveState, RigError> {
        let sw = self.statusword()?;
        DriveState::from_statusword(sw).ok_or_else(|| self.state_error(state_name(sw)))
    }

    /// Writes the controlword 0x6040.
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload).
    pub fn write_controlword(&mut self, cw: u16) -> Result<(), RigError> {
        self.sdo_download(object::CONTROLWORD, 0, SdoValue::from_u16(cw))
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), RigError> {
        self.bus.send(frame)?;
        self.stats.sent += 1;
        Ok(())
    }

    fn state_error(&self, what: String) -> RigError {
        RigError::State {
            device: self.name.clone(),
            what,
        }
    }

    fn unexpected(&self, response: SdoResponse) -> RigError {
        self.state_error(format!("unexpected SDO response {response:?}"))
    }

    /// Files a received frame: heartbeats and EMCY are taken in, this node's SDO responses are
    /// returned (not yet counted), everything else is counted.
    fn take(&mut self, frame: &CanFrame) -> Option<SdoResponse> {
        let id = frame.id();
        if frame.is_extended() {
            self.stats.foreign += 1;
        } else if id == self.node.cob_id(HEARTBEAT_BASE) {
            match Heartbeat::decode(frame) {
                Ok(hb) => {
                    self.stats.received += 1;
                    self.on_heartbeat(hb.state);
                }
                Err(e) => self.stats.count(&e),
            }
        } else if id == self.node.cob_id(EMCY_BASE) {
            match Emergency::decode(frame) {
                Ok(emcy) => {
                    self.stats.received += 1;
                    self.on_emergency(emcy);
                }
                Err(e) => self.stats.count(&e),
            }
        } else if id == self.node.cob_id(SDO_RESPONSE_BASE) {
            match SdoResponse::decode(frame) {
                Ok((_, response)) => return Some(response),
                Err(e) => self.stats.count(&e),
            }
        } else {
            self.stats.foreign += 1;
        }
        None
    }

    fn push_event(&mut self, event: Event) {
        if self.events.len() < MAX_EVENTS {
            self.events.push_back(event);
        }
    }

    fn on_heartbeat(&mut self, state: NmtState) {
        self.last_heartbeat = Some(Instant::now());
        let previous = self.nmt_state.replace(state);
        match state {
            NmtState::BootUp if self.configured => {
                self.configured = false;
                self.push_event(Event::Rebooted);
            }
            NmtState::Stopped if self.configured && previous != Some(NmtState::Stopped) => {
                self.push_event(Event::Stopped);
            }
            _ => {}
        }
    }

    fn on_emergency(&mut self, emcy: Emergency) {
        self.last_emergency = Some(emcy);
        if emcy.is_reset() {
            self.alarms = 0;
        } else {
            self.alarms = emcy.code;
            self.push_event(Event::Emergency(emcy));
        }
    }

    fn event_error(&self, event: Event) -> RigError {
        match event {
            Event::Emergency(e) => RigError::Emergency {
                device: self.name.clone(),
                code: e.code,
                register: e.register,
                text: e.text().to_string(),
            },
            Event::Rebooted => self.state_error(
                "the drive rebooted (boot-up message): it is disabled and unconfigured".into(),
            ),
            Event::Stopped => {
                self.state_error("the drive went to NMT STOPPED: SDO no longer works".into())
            }
        }
    }

    fn timeout(&self, expected: String, timeout: Duration) -> RigError {
        RigError::Timeout {
            device: self.name.clone(),
            expected,
            timeout_ms: u64::try_from(timeout.as_millis()).unwrap_or(u64::MAX),
        }
    }

    /// One SDO request and its reply, matched on index and subindex; aborts become
    /// [`RigError::SdoAbort`].
    fn transfer(&mut self, request: SdoRequest) -> Result<SdoResponse, RigError> {
        let (index, subindex) = (request.index(), request.subindex());
        let frame = request.encode(self.node).map_err(BusError::from)?;
        self.send(&frame)?;
        let deadline = Instant::now() + self.sdo_timeout;
        let mut late = 0;
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                late += 1;
                if late > MAX_LATE_FRAMES {
                    break;
                }
            }
            let Some(frame) = self.bus.recv_timeout(remaining)? else {
                break;
            };
            let Some(response) = self.take(&frame) else {
                continue;
            };
            let answers = response.index() == index
                && response.subindex() == subindex
                && matches!(
                    (request, response),
                    (SdoRequest::Upload { .. }, SdoResponse::Uploaded { .. })
                        | (SdoRequest::Download { .. }, SdoResponse::Downloaded { .. })
                        | (_, SdoResponse::Abort { .. })
                );
            if !answers {
                self.stats.malformed += 1;
                continue;
            }
            self.stats.received += 1;
            if let SdoResponse::Abort { code, .. } = response {
                return Err(RigError::SdoAbort {
                    device: self.name.clone(),
                    index,
                    subindex,
                    code,
                    text: sdo_abort_text(code),
                });
            }
            return Ok(response);
        }
        Err(self.timeout(
            format!("SDO reply for {index:#06x}.{subindex}"),
            self.sdo_timeout,
        ))
    }

    fn read_typed<T>(
        &mut self,
        index: u16,
        subindex: u8,
        size: usize,
        convert: impl Fn(&SdoValue) -> Option<T>,
    ) -> Result<T, RigError> {
        let value = self.sdo_upload(index, subindex)?;
        convert(&value).ok_or_else(|| {
            self.stats.received = self.stats.received.saturating_sub(1);
            self.stats.malformed += 1;
            self.state_error(format!(
                "SDO {index:#06x}.{subindex} replied with {} bytes, expected {size}",
                value.size().unwrap_or(4)
            ))
        })
    }

    /// Reads the statusword until `done` holds for the state, or the state timeout. A fault on
    /// the way is an emergency unless `allow_fault`.
    fn wait_state(
        &mut self,
        step: &str,
        want: &str,
        allow_fault: bool,
        done: impl Fn(Option<DriveState>, u16) -> bool,
    ) -> Result<u16, RigError> {
        let deadline = Instant::now() + self.state_timeout;
        loop {
            let sw = self.statusword()?;
            let state = DriveState::from_statusword(sw);
            if done(state, sw) {
                return Ok(sw);
            }
            if !allow_fault && state.is_some_and(DriveState::is_fault) {
                return Err(self.fault_error());
            }
            if Instant::now() >= deadline {
                return Err(self.state_error(format!(
                    "after {step}: {}, expected {want} within {} ms",
                    state_name(sw),
                    self.state_timeout.as_millis()
                )));
            }
            std::thread::sleep(STATE_POLL_INTERVAL);
        }
    }

    fn command(&mut self, cw: u16, step: &str, want: DriveState) -> Result<(), RigError> {
        self.write_controlword(cw)?;
        self.wait_state(step, want.name(), false, |s, _| s == Some(want))
            .map(|_| ())
    }

    /// The emergency a faulted drive reports: 0x603F and 0x1001 if it has them, else the latest
    /// EMCY.
    fn fault_error(&mut self) -> RigError {
        let code = match self.read_typed(object::ERROR_CODE, 0, 2, SdoValue::to_u16) {
            Ok(c) if c != 0 => c,
            Ok(_) | Err(RigError::SdoAbort { .. }) => self.alarms,
            Err(e) => return e,
        };
        let register = match self.read_typed(object::ERROR_REGISTER, 0, 1, SdoValue::to_u8) {
            Ok(r) => r,
            Err(RigError::SdoAbort { .. }) => self.last_emergency.map_or(0, |e| e.register),
            Err(e) => return e,
        };
        if code != 0 {
            self.alarms = code;
        }
        RigError::Emergency {
            device: self.name.clone(),
            code,
            register,
            text: format!("{} (drive in FAULT)", emergency_text(code)),
        }
    }

    /// `Ok` if `sw` shows OPERATION ENABLED; the drive's emergency if it shows a fault.
    fn require_enabled(&mut self, sw: u16) -> Result<(), RigError> {
        match DriveState::from_statusword(sw) {
            Some(DriveState::OperationEnabled) => Ok(()),
            Some(s) if s.is_fault() => Err(self.fault_error()),
            _ => Err(self.state_error(format!(
                "cannot take a target in {}: not OPERATION ENABLED",
                state_name(sw)
            ))),
        }
    }

    /// Fault reset: a rising edge of controlword bit 7, then wait to leave FAULT.
    fn fault_reset(&mut self) -> Result<(), RigError> {
        self.write_controlword(controlword::DISABLE_VOLTAGE)?;
        self.write_controlword(controlword::FAULT_RESET)?;
        let left = self.wait_state("fault reset (0x80)", "SWITCH ON DISABLED", true, |s, _| {
            !s.is_some_and(DriveState::is_fault)
        });
        match left {
            Ok(_) => {
                self.alarms = 0;
                self.events.clear();
                Ok(())
            }
            Err(RigError::State { .. }) => Err(self.fault_error()),
            Err(e) => Err(e),
        }
    }

    /// Configuration in PRE-OPERATIONAL, then NMT start.
    fn configure(&mut self) -> Result<(), RigError> {
        self.nmt(NmtCommand::EnterPreOperational)?;
        let device_type = self.read_typed(object::DEVICE_TYPE, 0, 4, SdoValue::to_u32)?;
        if device_type & 0xFFFF != object::PROFILE_402 {
            return Err(self.state_error(format!(
                "device type {device_type:#010x} is not a CiA 402 drive (profile {})",
                device_type & 0xFFFF
            )));
        }
        let producer = self.config.heartbeat_producer_ms;
        self.sdo_download(
            object::HEARTBEAT_PRODUCER_TIME,
            0,
            SdoValue::from_u16(producer),
        )?;
        if producer > 0 {
            self.watch_since = Some(Instant::now());
            self.last_heartbeat = None;
        } else {
            self.watch_since = None;
        }
        self.sdo_download(
            object::MODES_OF_OPERATION,
            0,
            SdoValue::from_i8(object::MODE_PROFILE_POSITION),
        )?;
        if let Some(v) = self.config.profile_velocity {
            let units = self.scaling.profile_velocity(v)?;
            self.sdo_download(object::PROFILE_VELOCITY, 0, SdoValue::from_u32(units))?;
        }
        if let Some(a) = self.config.profile_acceleration {
            let units = self.scaling.profile_acceleration(a)?;
            self.sdo_download(object::PROFILE_ACCELERATION, 0, SdoValue::from_u32(units))?;
        }
        if self.config.rated_current_ma.is_none() {
            self.rated_current_ma =
                match self.read_typed(object::MOTOR_RATED_CURRENT, 0, 4, SdoValue::to_u32) {
                    Ok(0) | Err(RigError::SdoAbort { .. }) => None,
                    Ok(ma) => Some(ma),
                    Err(e) => return Err(e),
                };
        }
        let deadline = Instant::now() + self.state_timeout;
        loop {
            let mode =
                self.read_typed(object::MODES_OF_OPERATION_DISPLAY, 0, 1, SdoValue::to_i8)?;
            if mode == object::MODE_PROFILE_POSITION {
                break;
            }
            if Instant::now() >= deadline {
                return Err(self.state_error(format!(
                    "modes of operation display 0x6061 shows {mode}, not 1 (profile position)"
                )));
            }
            std::thread::sleep(STATE_POLL_INTERVAL);
        }
        self.nmt(NmtCommand::Start)?;
        self.configured = true;
        Ok(())
    }
}

impl<B: CanBus> Actuator for Cia402Servo<B> {
    fn name(&self) -> &str {
        &self.name
    }

    fn enable(&mut self) -> Result<(), RigError> {
        use DriveState as S;
        self.configure()?;
        for _ in 0..MAX_ENABLE_STEPS {
            let state = self.drive_state()?;
            match state {
                S::OperationEnabled => return Ok(()),
                S::NotReadyToSwitchOn => {
                    self.wait_state("power-on", "SWITCH ON DISABLED", false, |s, _| {
                        s != Some(S::NotReadyToSwitchOn)
                    })?;
                }
                S::SwitchOnDisabled => {
                    self.command(controlword::SHUTDOWN, "shutdown (0x06)", S::ReadyToSwitchOn)?;
                }
                S::ReadyToSwitchOn => {
                    self.command(controlword::SWITCH_ON, "switch on (0x07)", S::SwitchedOn)?;
                }
                S::SwitchedOn => self.command(
                    controlword::ENABLE_OPERATION,
                    "enable operation (0x0F)",
                    S::OperationEnabled,
                )?,
                S::QuickStopActive => {
                    match self.command(
                        controlword::ENABLE_OPERATION,
                        "enable operation from quick stop (0x0F)",
                        S::OperationEnabled,
                    ) {
                        Ok(()) => return Ok(()),
                        // The quick-stop option code does not allow transition 16.
                        Err(RigError::State { .. }) => self.command(
                            controlword::DISABLE_VOLTAGE,
                            "disable voltage (0x00)",
                            S::SwitchOnDisabled,
                        )?,
                        Err(e) => return Err(e),
                    }
                }
                S::FaultReactionActive => {
                    self.wait_state("fault reaction", "FAULT", true, |s, _| s == Some(S::Fault))?;
                }
                S::Fault => self.fault_reset()?,
            }
        }
        let state = self.drive_state()?;
        if state == S::OperationEnabled {
            Ok(())
        } else {
            Err(self.state_error(format!(
                "still {state} after {MAX_ENABLE_STEPS} state-machine steps"
            )))
        }
    }

    fn set_target(&mut self, turns: f64) -> Result<(), RigError> {
        let counts = self.scaling.position_counts(turns)?;
        // The state is checked before bit 4 is written: 0x1F/0x3F is also the enable-operation
        // command, which would bring a stopped drive back (transition 16).
        let sw = self.statusword()?;
        self.require_enabled(sw)?;
        let mut base = controlword::ENABLE_OPERATION;
        if self.config.change_set_immediately {
            base |= controlword::CHANGE_SET_IMMEDIATELY;
        } else if sw & statusword::SET_POINT_ACKNOWLEDGE != 0 {
            // Buffered set-points: wait until the drive can take another.
            let sw = self.wait_state(
                "the previous set-point",
                "a free set-point buffer (bit 12 clear)",
                false,
                |s, sw| {
                    s != Some(DriveState::OperationEnabled)
                        || sw & statusword::SET_POINT_ACKNOWLEDGE == 0
                },
            )?;
            self.require_enabled(sw)?;
        }
        self.sdo_download(object::TARGET_POSITION, 0, SdoValue::from_i32(counts))?;
        self.write_controlword(base | controlword::NEW_SET_POINT)?;
        let acked = self.wait_state(
            "new set-point (bit 4)",
            "set-point acknowledge (bit 12)",
            false,
            |s, sw| {
                sw & statusword::SET_POINT_ACKNOWLEDGE != 0
                    || !s.is_some_and(|s| s == DriveState::OperationEnabled || s.is_fault())
            },
        );
        let sw = match acked {
            Ok(sw) => sw,
            Err(e) => {
                // Leave bit 4 low whatever happened, so the next set-point is a rising edge.
                let _ = self.write_controlword(base);
                return Err(e);
            }
        };
        if let Err(e) = self.require_enabled(sw) {
            let _ = self.write_controlword(base);
            return Err(e);
        }
        self.write_controlword(base)
    }

    fn read(&mut self) -> Result<ServoReading, RigError> {
        let sw = self.statusword()?;
        let state = DriveState::from_statusword(sw);
        if state.is_some_and(DriveState::is_fault) {
            return Err(self.fault_error());
        }
        let position = self.read_typed(object::POSITION_ACTUAL, 0, 4, SdoValue::to_i32)?;
        let velocity = self.read_typed(object::VELOCITY_ACTUAL, 0, 4, SdoValue::to_i32)?;
        let current = match self.rated_current_ma {
            Some(rated) => {
                let pm = self.read_typed(object::CURRENT_ACTUAL, 0, 2, SdoValue::to_i16)?;
                Some(current_amps(pm, rated))
            }
            None => None,
        };
        Ok(ServoReading {
            position: self.scaling.position_turns(position),
            speed: self.scaling.speed_turns_per_s(velocity),
            current,
            enabled: state == Some(DriveState::OperationEnabled),
            alarms: u32::from(self.alarms),
        })
    }

    fn poll(&mut self) -> Result<(), RigError> {
        for _ in 0..MAX_POLL_FRAMES {
            let Some(frame) = self.bus.try_recv()? else {
                break;
            };
            if self.take(&frame).is_some() {
                // An SDO reply nobody waits for (a late one after a timeout).
                self.stats.malformed += 1;
            }
        }
        if let Some(event) = self.events.pop_front() {
            self.events.clear();
            return Err(self.event_error(event));
        }
        // Supervised once enable configured a producer time; until then a lone boot-up
        // message is no promise of more heartbeats.
        if let Some(since) = self.watch_since {
            let last = self.last_heartbeat.map_or(since, |t| t.max(since));
            if last.elapsed() > self.heartbeat_timeout {
                return Err(self.timeout("heartbeat".into(), self.heartbeat_timeout));
            }
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), RigError> {
        self.write_controlword(controlword::QUICK_STOP)?;
        self.wait_state(
            "quick stop (0x02)",
            "a state other than OPERATION ENABLED",
            true,
            |s, _| s != Some(DriveState::OperationEnabled),
        )
        .map(|_| ())
    }

    fn disable(&mut self) -> Result<(), RigError> {
        self.write_controlword(controlword::DISABLE_VOLTAGE)?;
        self.wait_state(
            "disable voltage (0x00)",
            "SWITCH ON DISABLED",
            true,
            |s, _| {
                matches!(
                    s,
                    Some(
                        DriveState::SwitchOnDisabled
                            | DriveState::NotReadyToSwitchOn
                            | DriveState::Fault
                            | DriveState::FaultReactionActive
                    )
                )
            },
        )
        .map(|_| ())
    }

    fn clear_faults(&mut self) -> Result<(), RigError> {
        let state = self.drive_state()?;
        if state == DriveState::FaultReactionActive {
            self.wait_state("fault reaction", "FAULT", true, |s, _| {
                s == Some(DriveState::Fault)
            })?;
        }
        if state.is_fault() {
            self.fault_reset()?;
            self.write_controlword(controlword::DISABLE_VOLTAGE)?;
        }
        self.alarms = 0;
        self.events.clear();
        Ok(())
    }

    fn stats(&self) -> FrameStats {
        self.stats
    }
}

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
