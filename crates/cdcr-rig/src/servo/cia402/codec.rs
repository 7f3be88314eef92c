//! CiA 301, the CANopen communication profile: identifiers, NMT, heartbeat, SYNC, EMCY and
//! expedited SDO, each a sans-IO codec (frames to messages and back).

use std::fmt;

use crate::error::{DecodeError, RigError};
use crate::frame::{CanFrame, FrameError};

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

    /// The COB-ID `base + node`.
    #[must_use]
    pub fn cob_id(self, base: u32) -> u32 {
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

/// Where an object sits in a CANopen object dictionary: its 16-bit index and 8-bit sub-index,
/// together the SDO "multiplexer" of CiA 301 §7.2.4.3 (bytes 1–3 of every SDO frame, the index
/// little-endian). Shown as `0x6041.0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObjectAddress {
    /// Object index (in CiA 301's dictionary: `0x1000..=0x1FFF` communication profile,
    /// `0x2000..=0x5FFF` manufacturer-specific, `0x6000..=0x9FFF` device profiles).
    pub index: u16,
    /// Sub-index within the object (0 for a simple variable).
    pub subindex: u8,
}

impl ObjectAddress {
    /// Object `index`, sub-index `subindex`.
    #[must_use]
    pub const fn new(index: u16, subindex: u8) -> Self {
        Self { index, subindex }
    }
}

impl fmt::Display for ObjectAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#06x}.{}", self.index, self.subindex)
    }
}

fn sdo_frame(id: u32, cmd: u8, object: ObjectAddress, d: [u8; 4]) -> Result<CanFrame, FrameError> {
    let [i0, i1] = object.index.to_le_bytes();
    frame(id, &[cmd, i0, i1, object.subindex, d[0], d[1], d[2], d[3]])
}

fn unsupported(cmd: u8, message: &'static str) -> DecodeError {
    DecodeError::Content {
        message,
        reason: format!("command {cmd:#04x} is not an expedited SDO transfer (not supported)"),
    }
}

/// A client→server (host→drive) SDO message on `0x600 + node`: what it does, to which object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SdoRequest {
    /// The object it addresses.
    pub object: ObjectAddress,
    /// What it asks.
    pub kind: SdoRequestKind,
}

/// What an [`SdoRequest`] asks, by its client command specifier (CiA 301 §7.2.4.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SdoRequestKind {
    /// Expedited download (write) of the value: command `0x23`/`0x27`/`0x2B`/`0x2F`
    /// (4/3/2/1 bytes) or `0x22` (size not indicated).
    Download(SdoValue),
    /// Initiate upload (read): command `0x40`.
    Upload,
    /// Abort transfer: command `0x80`, the u32 abort code ([`abort`]) in bytes 4–7.
    Abort(u32),
}

impl SdoRequest {
    /// An expedited download (write) of `value` to `object`.
    #[must_use]
    pub fn download(object: ObjectAddress, value: SdoValue) -> Self {
        Self {
            object,
            kind: SdoRequestKind::Download(value),
        }
    }

    /// An upload (read) of `object`.
    #[must_use]
    pub fn upload(object: ObjectAddress) -> Self {
        Self {
            object,
            kind: SdoRequestKind::Upload,
        }
    }

    /// The client's abort, with `code` ([`abort`]), of the transfer of `object`.
    #[must_use]
    pub fn abort(object: ObjectAddress, code: u32) -> Self {
        Self {
            object,
            kind: SdoRequestKind::Abort(code),
        }
    }

    /// The frame to `node`.
    ///
    /// # Errors
    /// None in practice; typed for uniformity.
    pub fn encode(&self, node: NodeId) -> Result<CanFrame, FrameError> {
        let (cmd, data) = match self.kind {
            SdoRequestKind::Download(value) => (expedited_command(0x20, value.size), value.data),
            SdoRequestKind::Upload => (0x40, [0; 4]),
            SdoRequestKind::Abort(code) => (0x80, code.to_le_bytes()),
        };
        sdo_frame(node.cob_id(SDO_REQUEST_BASE), cmd, self.object, data)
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
            object,
            data,
        } = SdoFields::decode(frame, SDO_REQUEST_BASE, MESSAGE)?;
        let kind = match cmd >> 5 {
            1 => SdoRequestKind::Download(expedited_value(cmd, data, MESSAGE)?),
            2 => SdoRequestKind::Upload,
            4 => SdoRequestKind::Abort(u32::from_le_bytes(data)),
            _ => return Err(unsupported(cmd, MESSAGE)),
        };
        Ok((node, Self { object, kind }))
    }
}

/// The fields every expedited SDO frame has, whichever way it goes.
struct SdoFields {
    node: NodeId,
    cmd: u8,
    object: ObjectAddress,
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
            object: ObjectAddress::new(u16::from_le_bytes([i0, i1]), subindex),
            data: [d0, d1, d2, d3],
        })
    }
}

/// A server→client (drive→host) SDO message on `0x580 + node`: how it answers, for which
/// object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SdoResponse {
    /// The object it answers for.
    pub object: ObjectAddress,
    /// The answer.
    pub kind: SdoResponseKind,
}

/// How an [`SdoResponse`] answers, by its server command specifier (CiA 301 §7.2.4.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SdoResponseKind {
    /// Download acknowledged: command `0x60`.
    Downloaded,
    /// Expedited upload response with the value: `0x43`/`0x47`/`0x4B`/`0x4F` (4/3/2/1 bytes)
    /// or `0x42` (size not indicated).
    Uploaded(SdoValue),
    /// Transfer aborted: command `0x80`, the u32 abort code ([`abort`], [`sdo_abort_text`]) in
    /// bytes 4–7.
    Abort(u32),
}

impl SdoResponse {
    /// The acknowledgement of a download to `object`.
    #[must_use]
    pub fn downloaded(object: ObjectAddress) -> Self {
        Self {
            object,
            kind: SdoResponseKind::Downloaded,
        }
    }

    /// The expedited upload of `value` from `object`.
    #[must_use]
    pub fn uploaded(object: ObjectAddress, value: SdoValue) -> Self {
        Self {
            object,
            kind: SdoResponseKind::Uploaded(value),
        }
    }

    /// The server's abort, with `code` ([`abort`]), of the transfer of `object`.
    #[must_use]
    pub fn abort(object: ObjectAddress, code: u32) -> Self {
        Self {
            object,
            kind: SdoResponseKind::Abort(code),
        }
    }

    /// The frame from `node`.
    ///
    /// # Errors
    /// None in practice; typed for uniformity.
    pub fn encode(&self, node: NodeId) -> Result<CanFrame, FrameError> {
        let (cmd, data) = match self.kind {
            SdoResponseKind::Downloaded => (0x60, [0; 4]),
            SdoResponseKind::Uploaded(value) => (expedited_command(0x40, value.size), value.data),
            SdoResponseKind::Abort(code) => (0x80, code.to_le_bytes()),
        };
        sdo_frame(node.cob_id(SDO_RESPONSE_BASE), cmd, self.object, data)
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
            object,
            data,
        } = SdoFields::decode(frame, SDO_RESPONSE_BASE, MESSAGE)?;
        let kind = match cmd >> 5 {
            2 => SdoResponseKind::Uploaded(expedited_value(cmd, data, MESSAGE)?),
            3 => SdoResponseKind::Downloaded,
            4 => SdoResponseKind::Abort(u32::from_le_bytes(data)),
            _ => return Err(unsupported(cmd, MESSAGE)),
        };
        Ok((node, Self { object, kind }))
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
