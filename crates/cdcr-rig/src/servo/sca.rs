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
//! amperes. [`ScaServo`] drives one actuator over any [`CanBus`].

use std::fmt;
use std::time::{Duration, Instant};

use crate::bus::CanBus;
use crate::error::{BusError, DecodeError, FrameStats, RigError};
use crate::frame::{CanFrame, FrameError, MAX_STANDARD_ID};
use crate::servo::{Actuator, ServoReading};

/// The command bytes (byte 0 of every frame), named as in the SDK's `SCA_Protocol.h`.
pub mod command {
    /// Heartbeat / handshake (`R1_Heartbeat`); the reply's byte 1 is 1 when online.
    pub const HEARTBEAT: u8 = 0x00;
    /// Read the current, IQ24 per-unit of the current full scale (`R3_Current`).
    pub const READ_CURRENT: u8 = 0x04;
    /// Read the speed, IQ24 per-unit of 6000 rpm (`R3_Velocity`).
    pub const READ_SPEED: u8 = 0x05;
    /// Read the position, IQ24 turns (`R3_Position`).
    pub const READ_POSITION: u8 = 0x06;
    /// Set the operating mode (`W1_Mode`).
    pub const SET_MODE: u8 = 0x07;
    /// Set the position target, IQ24 turns (`W3_Position`): the SDK's and the wiki's worked
    /// example's opcode; the wiki's write-command table labels 0x0A as a current/speed value.
    pub const SET_POSITION: u8 = 0x0A;
    /// Power the actuator on (1) or off (0) (`W1_PowerState`).
    pub const POWER: u8 = 0x2A;
    /// Read the power state (`R1_PowerState`).
    pub const READ_POWER: u8 = 0x2B;
    /// Read the operating mode (`R1_Mode`).
    pub const READ_MODE: u8 = 0x55;
    /// Set the upper position limit, IQ24 turns (`W3_PositionLimitH`).
    pub const POSITION_LIMIT_HIGH: u8 = 0x83;
    /// Set the lower position limit, IQ24 turns (`W3_PositionLimitL`).
    pub const POSITION_LIMIT_LOW: u8 = 0x84;
    /// Enable (1) or disable (0) the position limits (`W1_PositionLimitState`).
    pub const POSITION_LIMIT_ENABLE: u8 = 0x8C;
    /// Combined read of position, speed and current in one 8-byte reply (`R4_CVP`).
    pub const READ_COMBINED: u8 = 0x94;
    /// Clear the latched alarms (`W4_ClearError`).
    pub const CLEAR_ALARMS: u8 = 0xFE;
    /// Read the alarm word (`R2_Error`).
    pub const READ_ALARMS: u8 = 0xFF;
}

/// 2²⁴: IQ24 fixed point (positions in turns, per-unit speeds and currents).
const IQ24: f64 = 16_777_216.0;
/// 2¹⁶: the combined read's position (the top 24 bits of an IQ24 value).
const IQ16: f64 = 65_536.0;
/// 2¹⁴: the combined read's speed and current (the top 16 bits of an IQ30 value).
const IQ14: f64 = 16_384.0;
/// The i24 range of the combined read's position.
const I24_MIN: i32 = -(1 << 23);
const I24_MAX: i32 = (1 << 23) - 1;

/// The actuator's operating modes (wiki appendix B, `07 m`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Mode {
    /// Current loop (1).
    Current,
    /// Speed loop (2).
    Speed,
    /// Position loop (3): the mode the driver uses.
    Position,
    /// Position loop with a trapezoidal profile (6).
    TrapezoidalPosition,
    /// Speed loop with a trapezoidal profile (7).
    TrapezoidalSpeed,
    /// Homing (8).
    Homing,
}

impl Mode {
    /// The mode's byte on the wire.
    #[must_use]
    pub fn byte(self) -> u8 {
        match self {
            Self::Current => 1,
            Self::Speed => 2,
            Self::Position => 3,
            Self::TrapezoidalPosition => 6,
            Self::TrapezoidalSpeed => 7,
            Self::Homing => 8,
        }
    }

    /// The mode a byte names, if any.
    #[must_use]
    pub fn from_byte(byte: u8) -> Option<Self> {
        match byte {
            1 => Some(Self::Current),
            2 => Some(Self::Speed),
            3 => Some(Self::Position),
            6 => Some(Self::TrapezoidalPosition),
            7 => Some(Self::TrapezoidalSpeed),
            8 => Some(Self::Homing),
            _ => None,
        }
    }

    /// Whether the actuator follows position targets in this mode.
    #[must_use]
    pub fn is_position(self) -> bool {
        matches!(self, Self::Position | Self::TrapezoidalPosition)
    }
}

/// The alarm word of `FF` (wiki appendix C, the SDK's `warnBitAnaly`). Several bits can be set
/// at once (the wiki's example: 0x0005 is over-voltage and locked rotor).
///
/// The wiki lists `FF` among the "IQ8" reads but marks it special; the SDK's generic IQ8 path
/// would divide the word by 2⁸, yet the SDK then tests bits up to 0xF800, which that scaling
/// could never deliver. This crate reads the two bytes as the raw bit word (big-endian), the
/// only reading consistent with both.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
pub struct AlarmBits(pub u16);

impl AlarmBits {
    /// Over-voltage.
    pub const OVER_VOLTAGE: u16 = 0x0001;
    /// Under-voltage.
    pub const UNDER_VOLTAGE: u16 = 0x0002;
    /// Locked rotor (stall).
    pub const LOCKED_ROTOR: u16 = 0x0004;
    /// Over-temperature.
    pub const OVER_TEMPERATURE: u16 = 0x0008;
    /// Parameter read/write error.
    pub const PARAMETER: u16 = 0x0010;
    /// Multi-turn count error (the absolute position may be lost).
    pub const MULTI_TURN: u16 = 0x0020;
    /// Inverter temperature sensor fault.
    pub const INVERTER_TEMPERATURE_SENSOR: u16 = 0x0040;
    /// CAN communication error.
    pub const CAN: u16 = 0x0080;
    /// Motor temperature sensor fault (the SDK's `WARN_TEMP_SENSOR_MTR`; the wiki's table
    /// repeats "communication is abnormal" for this bit, which looks like a copy error).
    pub const MOTOR_TEMPERATURE_SENSOR: u16 = 0x0100;
    /// A position step of more than one turn, which the drive ignored.
    pub const POSITION_STEP: u16 = 0x0200;
    /// Gate driver (DRV) protection.
    pub const DRV_PROTECTION: u16 = 0x0400;
    /// Any of the remaining bits: a device fault (the SDK's `WARN_DVICE`, the wiki's "other").
    pub const DEVICE: u16 = 0xF800;

    const NAMES: [(u16, &'static str); 12] = [
        (Self::OVER_VOLTAGE, "over-voltage"),
        (Self::UNDER_VOLTAGE, "under-voltage"),
        (Self::LOCKED_ROTOR, "locked rotor"),
        (Self::OVER_TEMPERATURE, "over-temperature"),
        (Self::PARAMETER, "parameter read/write error"),
        (Self::MULTI_TURN, "multi-turn count error"),
        (
            Self::INVERTER_TEMPERATURE_SENSOR,
            "inverter temperature sensor fault",
        ),
        (Self::CAN, "CAN communication error"),
        (
            Self::MOTOR_TEMPERATURE_SENSOR,
            "motor temperature sensor fault",
        ),
        (Self::POSITION_STEP, "position step over one turn ignored"),
        (Self::DRV_PROTECTION, "DRV protection"),
        (Self::DEVICE, "device fault"),
    ];

    /// Whether no alarm is set.
    #[must_use]
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The names of the alarms set, in bit order.
    #[must_use]
    pub fn names(self) -> Vec<&'static str> {
        Self::NAMES
            .iter()
            .filter(|(bits, _)| self.0 & bits != 0)
            .map(|&(_, name)| name)
            .collect()
    }
}

/// The alarm names joined by commas, `none` if no bit is set.
impl fmt::Display for AlarmBits {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_empty() {
            return f.write_str("none");
        }
        f.write_str(&self.names().join(", "))
    }
}

/// A host → actuator message. Values are raw fixed point as on the wire; [`ScaScaling`]
/// converts them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request {
    /// `00`: are you there?
    Heartbeat,
    /// `2A 01` / `2A 00`: power the motor on or off.
    Power(bool),
    /// `2B`: read the power state.
    ReadPower,
    /// `07 m`: select the operating mode.
    SetMode(Mode),
    /// `55`: read the operating mode.
    ReadMode,
    /// `0A <i32>` (or the configured opcode): the position target, IQ24 turns. No reply.
    SetPosition(i32),
    /// `06`: read the position.
    ReadPosition,
    /// `05`: read the speed.
    ReadSpeed,
    /// `04`: read the current.
    ReadCurrent,
    /// `94`: read position, speed and current at once.
    ReadCombined,
    /// `FF`: read the alarm word.
    ReadAlarms,
    /// `FE`: clear the latched alarms.
    ClearAlarms,
    /// `83 <i32>`: the upper position limit, IQ24 turns.
    SetPositionLimitHigh(i32),
    /// `84 <i32>`: the lower position limit, IQ24 turns.
    SetPositionLimitLow(i32),
    /// `8C 01` / `8C 00`: enable or disable the position limits.
    EnablePositionLimits(bool),
}

/// An actuator → host message. Values are raw fixed point as on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reply {
    /// `00 s`: the heartbeat answer; `online` is byte 1 == 1.
    Heartbeat {
        /// Whether the actuator reports itself ready (byte 1 == 1).
        online: bool,
    },
    /// `cmd s` for a write (`2A`, `07`, `FE`, `83`, `84`, `8C`): 1 success, 0 failure.
    Ack {
        /// The command acknowledged.
        command: u8,
        /// Whether it succeeded.
        success: bool,
    },
    /// `2B e`: the power state.
    Power {
        /// Whether the motor is powered.
        enabled: bool,
    },
    /// `55 m`: the operating mode.
    Mode(Mode),
    /// `06 <i32>`: position, IQ24 turns.
    Position(i32),
    /// `05 <i32>`: speed, IQ24 per-unit of the speed full scale.
    Speed(i32),
    /// `04 <i32>`: current, IQ24 per-unit of the current full scale.
    Current(i32),
    /// `94 ...`: the combined read.
    Combined {
        /// Position, i24 with 16 fractional bits, turns (−2²³ ..= 2²³ − 1).
        position: i32,
        /// Speed, i16 with 14 fractional bits, per-unit of the speed full scale.
        speed: i16,
        /// Current, i16 with 14 fractional bits, per-unit of the current full scale.
        current: i16,
    },
    /// `FF <u16>`: the alarm word.
    Alarms(AlarmBits),
}

/// Commands acknowledged with `cmd s`.
const ACKED: [u8; 6] = [
    command::POWER,
    command::SET_MODE,
    command::CLEAR_ALARMS,
    command::POSITION_LIMIT_HIGH,
    command::POSITION_LIMIT_LOW,
    command::POSITION_LIMIT_ENABLE,
];

/// Opcodes other than the position command's: the configured position opcode may be none of
/// these.
const RESERVED: [u8; 14] = [
    command::HEARTBEAT,
    command::READ_CURRENT,
    command::READ_SPEED,
    command::READ_POSITION,
    command::SET_MODE,
    command::POWER,
    command::READ_POWER,
    command::READ_MODE,
    command::POSITION_LIMIT_HIGH,
    command::POSITION_LIMIT_LOW,
    command::POSITION_LIMIT_ENABLE,
    command::READ_COMBINED,
    command::CLEAR_ALARMS,
    command::READ_ALARMS,
];

/// The sans-IO codec for one actuator id: requests and replies to and from frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScaCodec {
    id: u32,
    position_opcode: u8,
}

fn length(message: &'static str, data: &[u8], expected: usize) -> Result<(), DecodeError> {
    if data.len() == expected {
        Ok(())
    } else {
        Err(DecodeError::Length {
            message,
            got: data.len(),
            expected,
        })
    }
}

fn be_i32(data: &[u8]) -> i32 {
    let mut b = [0u8; 4];
    for (dst, src) in b.iter_mut().zip(data.iter().skip(1)) {
        *dst = *src;
    }
    i32::from_be_bytes(b)
}

fn flag(message: &'static str, byte: u8) -> Result<bool, DecodeError> {
    match byte {
        0 => Ok(false),
        1 => Ok(true),
        other => Err(DecodeError::Content {
            message,
            reason: format!("status byte {other:#04x}, expected 0 or 1"),
        }),
    }
}

impl Default for ScaCodec {
    /// Actuator 1 with the position target on 0x0A.
    fn default() -> Self {
        Self {
            id: 1,
            position_opcode: command::SET_POSITION,
        }
    }
}

impl ScaCodec {
    /// A codec for actuator `id`, with the position target on `position_opcode`.
    ///
    /// # Errors
    /// [`RigError::Config`] if `id` is 0 (broadcast) or above 0x7FF, or the position opcode is
    /// another command's.
    pub fn new(id: u32, position_opcode: u8) -> Result<Self, RigError> {
        if id == 0 || id > MAX_STANDARD_ID {
            return Err(RigError::Config(format!(
                "SCA actuator id {id:#x} must be in 1..=0x7FF (0 is broadcast)"
            )));
        }
        if RESERVED.contains(&position_opcode) {
            return Err(RigError::Config(format!(
                "SCA position opcode {position_opcode:#04x} is another command's"
            )));
        }
        Ok(Self {
            id,
            position_opcode,
        })
    }

    /// The actuator id (the CAN identifier of its requests and replies).
    #[must_use]
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The opcode of the position target.
    #[must_use]
    pub fn position_opcode(&self) -> u8 {
        self.position_opcode
    }

    fn frame(&self, data: &[u8]) -> Result<CanFrame, FrameError> {
        CanFrame::new(self.id, data)
    }

    fn check_id(&self, frame: &CanFrame) -> Result<(), DecodeError> {
        if frame.is_extended() || frame.id() != self.id {
            Err(DecodeError::UnknownId(*frame))
        } else {
            Ok(())
        }
    }

    /// The frame of a request.
    ///
    /// # Errors
    /// None in practice (the id was checked at construction); the frame constructor's error is
    /// passed on rather than unwrapped.
    pub fn encode_request(&self, request: &Request) -> Result<CanFrame, FrameError> {
        let with_i32 = |cmd: u8, v: i32| {
            let b = v.to_be_bytes();
            self.frame(&[cmd, b[0], b[1], b[2], b[3]])
        };
        match *request {
            Request::Heartbeat => self.frame(&[command::HEARTBEAT]),
            Request::Power(on) => self.frame(&[command::POWER, u8::from(on)]),
            Request::ReadPower => self.frame(&[command::READ_POWER]),
            Request::SetMode(mode) => self.frame(&[command::SET_MODE, mode.byte()]),
            Request::ReadMode => self.frame(&[command::READ_MODE]),
            Request::SetPosition(v) => with_i32(self.position_opcode, v),
            Request::ReadPosition => self.frame(&[command::READ_POSITION]),
            Request::ReadSpeed => self.frame(&[command::READ_SPEED]),
            Request::ReadCurrent => self.frame(&[command::READ_CURRENT]),
            Request::ReadCombined => self.frame(&[command::READ_COMBINED]),
            Request::ReadAlarms => self.frame(&[command::READ_ALARMS]),
            Request::ClearAlarms => self.frame(&[command::CLEAR_ALARMS]),
            Request::SetPositionLimitHigh(v) => with_i32(command::POSITION_LIMIT_HIGH, v),
            Request::SetPositionLimitLow(v) => with_i32(command::POSITION_LIMIT_LOW, v),
            Request::EnablePositionLimits(on) => {
                self.frame(&[command::POSITION_LIMIT_ENABLE, u8::from(on)])
            }
        }
    }

    /// The request a frame carries (what the actuator, or the simulated one, receives).
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] for another id, [`DecodeError::Length`] for a known command
    /// with the wrong length, [`DecodeError::Content`] for an unknown command or parameter.
    pub fn decode_request(&self, frame: &CanFrame) -> Result<Request, DecodeError> {
        self.check_id(frame)?;
        let data = frame.data();
        let Some(&cmd) = data.first() else {
            return Err(DecodeError::Length {
                message: "SCA request",
                got: 0,
                expected: 1,
            });
        };
        let second = || data.get(1).copied().unwrap_or(0);
        if cmd == self.position_opcode {
            length("SCA set position", data, 5)?;
            return Ok(Request::SetPosition(be_i32(data)));
        }
        let request = match cmd {
            command::HEARTBEAT => {
                length("SCA heartbeat", data, 1)?;
                Request::Heartbeat
            }
            command::POWER => {
                length("SCA power", data, 2)?;
                Request::Power(flag("SCA power", second())?)
            }
            command::READ_POWER => {
                length("SCA read power", data, 1)?;
                Request::ReadPower
            }
            command::SET_MODE => {
                length("SCA set mode", data, 2)?;
                let m = second();
                Request::SetMode(Mode::from_byte(m).ok_or_else(|| DecodeError::Content {
                    message: "SCA set mode",
                    reason: format!("unknown mode {m:#04x}"),
                })?)
            }
            command::READ_MODE => {
                length("SCA read mode", data, 1)?;
                Request::ReadMode
            }
            command::READ_POSITION => {
                length("SCA read position", data, 1)?;
                Request::ReadPosition
            }
            command::READ_SPEED => {
                length("SCA read speed", data, 1)?;
                Request::ReadSpeed
            }
            command::READ_CURRENT => {
                length("SCA read current", data, 1)?;
                Request::ReadCurrent
            }
            command::READ_COMBINED => {
                length("SCA combined read", data, 1)?;
                Request::ReadCombined
            }
            command::READ_ALARMS => {
                length("SCA read alarms", data, 1)?;
                Request::ReadAlarms
            }
            command::CLEAR_ALARMS => {
                length("SCA clear alarms", data, 1)?;
                Request::ClearAlarms
            }
            command::POSITION_LIMIT_HIGH => {
                length("SCA position limit high", data, 5)?;
                Request::SetPositionLimitHigh(be_i32(data))
            }
            command::POSITION_LIMIT_LOW => {
                length("SCA position limit low", data, 5)?;
                Request::SetPositionLimitLow(be_i32(data))
            }
            command::POSITION_LIMIT_ENABLE => {
                length("SCA position limits enable", data, 2)?;
                Request::EnablePositionLimits(flag("SCA position limits enable", second())?)
            }
            other => {
                return Err(DecodeError::Content {
                    message: "SCA request",
                    reason: format!("unknown command {other:#04x}"),
                });
            }
        };
        Ok(request)
    }

    /// The frame of a reply (what the simulated actuator sends). The combined read's position
    /// saturates to the i24 range.
    ///
    /// # Errors
    /// As [`encode_request`](Self::encode_request).
    pub fn encode_reply(&self, reply: &Reply) -> Result<CanFrame, FrameError> {
        let with_i32 = |cmd: u8, v: i32| {
            let b = v.to_be_bytes();
            self.frame(&[cmd, b[0], b[1], b[2], b[3]])
        };
        match *reply {
            Reply::Heartbeat { online } => self.frame(&[command::HEARTBEAT, u8::from(online)]),
            Reply::Ack { command, success } => self.frame(&[command, u8::from(success)]),
            Reply::Power { enabled } => self.frame(&[command::READ_POWER, u8::from(enabled)]),
            Reply::Mode(mode) => self.frame(&[command::READ_MODE, mode.byte()]),
            Reply::Position(v) => with_i32(command::READ_POSITION, v),
            Reply::Speed(v) => with_i32(command::READ_SPEED, v),
            Reply::Current(v) => with_i32(command::READ_CURRENT, v),
            Reply::Combined {
                position,
                speed,
                current,
            } => {
                let p = position.clamp(I24_MIN, I24_MAX).to_be_bytes();
                let s = speed.to_be_bytes();
                let c = current.to_be_bytes();
                self.frame(&[
                    command::READ_COMBINED,
                    p[1],
                    p[2],
                    p[3],
                    s[0],
                    s[1],
                    c[0],
                    c[1],
                ])
            }
            Reply::Alarms(bits) => {
                let b = bits.0.to_be_bytes();
                self.frame(&[command::READ_ALARMS, b[0], b[1]])
            }
        }
    }

    /// The reply a frame carries (what the driver receives).
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] for another id, [`DecodeError::Length`] for a known reply with
    /// the wrong length, [`DecodeError::Content`] for an unknown command or a status byte other
    /// than 0 or 1.
    pub fn decode_reply(&self, frame: &CanFrame) -> Result<Reply, DecodeError> {
        self.check_id(frame)?;
        let data = frame.data();
        let Some(&cmd) = data.first() else {
            return Err(DecodeError::Length {
                message: "SCA reply",
                got: 0,
                expected: 2,
            });
        };
        let second = || data.get(1).copied().unwrap_or(0);
        let reply = match cmd {
            command::HEARTBEAT => {
                length("SCA heartbeat reply", data, 2)?;
                Reply::Heartbeat {
                    online: flag("SCA heartbeat reply", second())?,
                }
            }
            command::READ_POWER => {
                length("SCA power state reply", data, 2)?;
                Reply::Power {
                    enabled: flag("SCA power state reply", second())?,
                }
            }
            command::READ_MODE => {
                length("SCA mode reply", data, 2)?;
                let m = second();
                Reply::Mode(Mode::from_byte(m).ok_or_else(|| DecodeError::Content {
                    message: "SCA mode reply",
                    reason: format!("unknown mode {m:#04x}"),
                })?)
            }
            command::READ_POSITION => {
                length("SCA position reply", data, 5)?;
                Reply::Position(be_i32(data))
            }
            command::READ_SPEED => {
                length("SCA speed reply", data, 5)?;
                Reply::Speed(be_i32(data))
            }
            command::READ_CURRENT => {
                length("SCA current reply", data, 5)?;
                Reply::Current(be_i32(data))
            }
            command::READ_COMBINED => {
                length("SCA combined reply", data, 8)?;
                let byte = |i: usize| data.get(i).copied().unwrap_or(0);
                // The top 24 bits of an i32, shifted back down with sign extension.
                let position = i32::from_be_bytes([byte(1), byte(2), byte(3), 0]) >> 8;
                Reply::Combined {
                    position,
                    speed: i16::from_be_bytes([byte(4), byte(5)]),
                    current: i16::from_be_bytes([byte(6), byte(7)]),
                }
            }
            command::READ_ALARMS => {
                length("SCA alarm reply", data, 3)?;
                let byte = |i: usize| data.get(i).copied().unwrap_or(0);
                Reply::Alarms(AlarmBits(u16::from_be_bytes([byte(1), byte(2)])))
            }
            c if ACKED.contains(&c) => {
                length("SCA write acknowledgement", data, 2)?;
                Reply::Ack {
                    command: c,
                    success: flag("SCA write acknowledgement", second())?,
                }
            }
            other => {
                return Err(DecodeError::Content {
                    message: "SCA reply",
                    reason: format!("unknown command {other:#04x}"),
                });
            }
        };
        Ok(reply)
    }
}

/// Rounds `x · 2^q` to the nearest integer within `[min, max]` (NaN → 0).
#[allow(clippy::cast_possible_truncation)]
fn to_fixed(x: f64, scale: f64, min: i64, max: i64) -> i64 {
    // `as` saturates and maps NaN to 0.
    ((x * scale).round() as i64).clamp(min, max)
}

/// Conversions between the wire's fixed point and SI-ish units: motor turns, motor turns per
/// second, amperes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaScaling {
    /// Motor turns per unit of the actuator's position (see [`ScaConfig::turns_per_unit`]).
    pub turns_per_unit: f64,
    /// The speed that per-unit 1.0 stands for, rpm of the position unit.
    pub speed_full_scale_rpm: f64,
    /// The current that per-unit 1.0 stands for, A.
    pub current_full_scale: f64,
}

impl ScaScaling {
    /// IQ24 position for `turns` motor turns (saturating at the i32 range, ±128 units).
    #[must_use]
    pub fn position_to_raw(&self, turns: f64) -> i32 {
        let v = to_fixed(
            turns / self.turns_per_unit,
            IQ24,
            i64::from(i32::MIN),
            i64::from(i32::MAX),
        );
        i32::try_from(v).unwrap_or(0)
    }

    /// Motor turns of an IQ24 position.
    #[must_use]
    pub fn position_from_raw(&self, raw: i32) -> f64 {
        f64::from(raw) / IQ24 * self.turns_per_unit
    }

    /// IQ24 per-unit speed for `turns_per_s` motor turns per second (saturating).
    #[must_use]
    pub fn speed_to_raw(&self, turns_per_s: f64) -> i32 {
        let v = to_fixed(
            self.speed_per_unit(turns_per_s),
            IQ24,
            i64::from(i32::MIN),
            i64::from(i32::MAX),
        );
        i32::try_from(v).unwrap_or(0)
    }

    /// Motor turns per second of an IQ24 per-unit speed.
    #[must_use]
    pub fn speed_from_raw(&self, raw: i32) -> f64 {
        self.speed_from_per_unit(f64::from(raw) / IQ24)
    }

    /// IQ24 per-unit current for `amperes` (saturating).
    #[must_use]
    pub fn current_to_raw(&self, amperes: f64) -> i32 {
        let v = to_fixed(
            amperes / self.current_full_scale,
            IQ24,
            i64::from(i32::MIN),
            i64::from(i32::MAX),
        );
        i32::try_from(v).unwrap_or(0)
    }

    /// Amperes of an IQ24 per-unit current.
    #[must_use]
    pub fn current_from_raw(&self, raw: i32) -> f64 {
        f64::from(raw) / IQ24 * self.current_full_scale
    }

    /// The combined read's raw fields for a position (motor turns), speed (turns/s) and
    /// current (A), each saturating at its field's range.
    #[must_use]
    pub fn combined_to_raw(&self, turns: f64, turns_per_s: f64, amperes: f64) -> (i32, i16, i16) {
        let p = to_fixed(
            turns / self.turns_per_unit,
            IQ16,
            i64::from(I24_MIN),
            i64::from(I24_MAX),
        );
        let s = to_fixed(
            self.speed_per_unit(turns_per_s),
            IQ14,
            i64::from(i16::MIN),
            i64::from(i16::MAX),
        );
        let c = to_fixed(
            amperes / self.current_full_scale,
            IQ14,
            i64::from(i16::MIN),
            i64::from(i16::MAX),
        );
        (
            i32::try_from(p).unwrap_or(0),
            i16::try_from(s).unwrap_or(0),
            i16::try_from(c).unwrap_or(0),
        )
    }

    /// Position (motor turns), speed (turns/s) and current (A) of the combined read's fields.
    #[must_use]
    pub fn combined_from_raw(&self, position: i32, speed: i16, current: i16) -> (f64, f64, f64) {
        (
            f64::from(position) / IQ16 * self.turns_per_unit,
            self.speed_from_per_unit(f64::from(speed) / IQ14),
            f64::from(current) / IQ14 * self.current_full_scale,
        )
    }

    fn speed_per_unit(&self, turns_per_s: f64) -> f64 {
        turns_per_s / self.turns_per_unit * 60.0 / self.speed_full_scale_rpm
    }

    fn speed_from_per_unit(&self, per_unit: f64) -> f64 {
        per_unit * self.speed_full_scale_rpm / 60.0 * self.turns_per_unit
    }
}

/// How to reach and drive one SCA actuator. Every field has a default (`#[serde(default)]`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScaConfig {
    /// The actuator id, 1..=0x7FF (0 is broadcast and refused). The wiki says only the low
    /// 8 bits are used by the actuators (0x01–0xFF). Default 1.
    pub id: u32,
    /// How long to wait for a reply, ms. Default 20 (replies take about 1 ms at 1 Mbit/s).
    pub reply_timeout_ms: u64,
    /// How long to wait for the reply to power on/off, ms: the SDK waits 256× longer for
    /// these (`CanPowertime` against `CanOvertime`). Default 2000.
    pub power_timeout_ms: u64,
    /// How often [`Actuator::poll`] sends a heartbeat, ms. Default 100.
    pub heartbeat_interval_ms: u64,
    /// How long the heartbeat's reply may take, ms. Default 20.
    pub heartbeat_timeout_ms: u64,
    /// Whether [`Actuator::poll`] also reads the alarm word with each heartbeat and fails with
    /// [`RigError::Alarm`] when it is not zero. Default true.
    pub poll_alarms: bool,
    /// Motor turns per unit of the actuator's IQ24 position (and of its speed, whose rpm are
    /// the same unit per minute).
    ///
    /// Which shaft the actuator's "turns" count is the open question of the 6:1 gear: the wiki
    /// gives positions "in R" without saying which side. Three hints point to the motor side:
    /// the 6000 rpm speed full scale is far above the 366.67 rpm no-load speed at the output;
    /// the 98304 steps per turn resolution is 6 × 16384, an encoder's counts per motor turn
    /// quoted per output turn; and the ±127-turn multi-turn range. The default, 1.0, reads the
    /// IQ24 value as motor turns. If on the rig a commanded change of 1.0 turns one full
    /// revolution of the output, set 6.0 (one unit = six motor turns); the position limits and
    /// the one-turn step rule below stay in the actuator's own units.
    pub turns_per_unit: f64,
    /// The speed per-unit 1.0 stands for, rpm. Default 6000 (the SDK's `Velocity_Max`).
    pub speed_full_scale_rpm: f64,
    /// The current per-unit 1.0 stands for, A. Default 33 (the NU80-6's full range of phase
    /// current).
    pub current_full_scale: f64,
    /// The opcode of the position target. Default 0x0A (the SDK's `W3_Position` and the wiki's
    /// worked example; the wiki's write table labels 0x0A as a current/speed value, hence the
    /// setting).
    pub position_opcode: u8,
    /// The largest position target magnitude, in the actuator's units (turns): checked before
    /// sending. Default 127 (the multi-turn encoder's ±127 turns; IQ24 itself stops at 128).
    pub position_limit: f64,
    /// The largest step between the present position and a new target, actuator units: the
    /// drive ignores larger steps and raises alarm 0x0200 (wiki appendix D), so the driver
    /// refuses them first. Default 1.0.
    pub max_step: f64,
    /// Whether [`Actuator::read`] uses the combined read `94` (one round trip, 2⁻¹⁶ turn and
    /// 2⁻¹⁴ per-unit resolution) instead of `06`, `05`, `04` (three round trips, IQ24).
    /// Default true.
    pub combined_read: bool,
    /// Whether [`Actuator::enable`] clears latched alarms before powering on. Default false:
    /// an alarm at enable is reported, and [`Actuator::clear_faults`] clears it on purpose.
    pub clear_alarms_on_enable: bool,
    /// Position limits `[lower, upper]`, motor turns, that [`Actuator::enable`] programs into
    /// the drive (`84`, `83`) and enables (`8C 01`); also checked before sending a target.
    /// Default none (the drive's own settings are left alone).
    pub drive_limits: Option<[f64; 2]>,
}

impl Default for ScaConfig {
    fn default() -> Self {
        Self {
            id: 1,
            reply_timeout_ms: 20,
            power_timeout_ms: 2000,
            heartbeat_interval_ms: 100,
            heartbeat_timeout_ms: 20,
            poll_alarms: true,
            turns_per_unit: 1.0,
            speed_full_scale_rpm: 6000.0,
            current_full_scale: 33.0,
            position_opcode: command::SET_POSITION,
            position_limit: 127.0,
            max_step: 1.0,
            combined_read: true,
            clear_alarms_on_enable: false,
            drive_limits: None,
        }
    }
}

impl ScaConfig {
    /// Checks the configuration.
    ///
    /// # Errors
    /// [`RigError::Config`] for an id outside 1..=0x7FF, a reserved position opcode, a zero
    /// timeout, non-positive scales, a position limit outside (0, 128), a step outside
    /// (0, 1], or drive limits that are not ordered and within the position limit.
    pub fn validate(&self) -> Result<(), RigError> {
        ScaCodec::new(self.id, self.position_opcode)?;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(RigError::Config(format!("SCA {name} {v} must be positive")))
            }
        };
        positive("turns_per_unit", self.turns_per_unit)?;
        positive("speed_full_scale_rpm", self.speed_full_scale_rpm)?;
        positive("current_full_scale", self.current_full_scale)?;
        for (name, ms) in [
            ("reply_timeout_ms", self.reply_timeout_ms),
            ("power_timeout_ms", self.power_timeout_ms),
            ("heartbeat_interval_ms", self.heartbeat_interval_ms),
            ("heartbeat_timeout_ms", self.heartbeat_timeout_ms),
        ] {
            if ms == 0 {
                return Err(RigError::Config(format!("SCA {name} must not be 0")));
            }
        }
        if !(self.position_limit > 0.0 && self.position_limit < 128.0) {
            return Err(RigError::Config(format!(
                "SCA position_limit {} must be in (0, 128) turns",
                self.position_limit
            )));
        }
        if !(self.max_step > 0.0 && self.max_step <= 1.0) {
            return Err(RigError::Config(format!(
                "SCA max_step {} must be in (0, 1] turns: the drive ignores larger steps",
                self.max_step
            )));
        }
        if let Some([lower, upper]) = self.drive_limits {
            let limit = self.position_limit * self.turns_per_unit;
            if !(lower.is_finite() && upper.is_finite() && lower < upper)
                || lower < -limit
                || upper > limit
            {
                return Err(RigError::Config(format!(
                    "SCA drive_limits [{lower}, {upper}] must be ordered and within ±{limit} \
                     motor turns"
                )));
            }
        }
        Ok(())
    }

    /// The fixed-point conversions of this configuration.
    #[must_use]
    pub fn scaling(&self) -> ScaScaling {
        ScaScaling {
            turns_per_unit: self.turns_per_unit,
            speed_full_scale_rpm: self.speed_full_scale_rpm,
            current_full_scale: self.current_full_scale,
        }
    }

    /// The codec of this configuration.
    ///
    /// # Errors
    /// As [`ScaCodec::new`].
    pub fn codec(&self) -> Result<ScaCodec, RigError> {
        ScaCodec::new(self.id, self.position_opcode)
    }
}

/// One SCA actuator driven over a [`CanBus`], in position mode.
///
/// Calls are blocking and bounded: each request waits at most its configured timeout for the
/// reply, so a silent actuator is a [`RigError::Timeout`], never a hang. The protocol has no
/// communication-loss watchdog in the drive, so the host must call [`poll`](Actuator::poll)
/// and stop the robot when it fails.
pub struct ScaServo<B: CanBus> {
    bus: B,
    config: ScaConfig,
    codec: ScaCodec,
    scaling: ScaScaling,
    name: String,
    stats: FrameStats,
    enabled: bool,
    alarms: AlarmBits,
    last_reading: Option<ServoReading>,
    last_target: Option<f64>,
    next_heartbeat: Option<Instant>,
}

impl<B: CanBus> ScaServo<B> {
    /// A driver for the actuator `config.id` on `bus`. Nothing is sent until a call.
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration does not validate.
    pub fn new(bus: B, config: ScaConfig) -> Result<Self, RigError> {
        config.validate()?;
        let codec = config.codec()?;
        Ok(Self {
            bus,
            name: format!("SCA {:#04x}", config.id),
            scaling: config.scaling(),
            codec,
            config,
            stats: FrameStats::default(),
            enabled: false,
            alarms: AlarmBits::default(),
            last_reading: None,
            last_target: None,
            next_heartbeat: None,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ScaConfig {
        &self.config
    }

    /// The codec.
    #[must_use]
    pub fn codec(&self) -> &ScaCodec {
        &self.codec
    }

    /// The last position target sent, motor turns.
    #[must_use]
    pub fn last_target(&self) -> Option<f64> {
        self.last_target
    }

    /// The last reading taken.
    #[must_use]
    pub fn last_reading(&self) -> Option<ServoReading> {
        self.last_reading
    }

    /// Gives the bus back.
    pub fn into_bus(self) -> B {
        self.bus
    }

    fn timeout_error(&self, expected: String, timeout: Duration) -> RigError {
        RigError::Timeout {
            device: self.name.clone(),
            expected,
            timeout_ms: u64::try_from(timeout.as_millis()).unwrap_or(u64::MAX),
        }
    }

    /// Files one received frame: counts it, and returns its reply if it decoded.
    fn take_in(&mut self, frame: &CanFrame) -> Option<Reply> {
        match self.codec.decode_reply(frame) {
            Ok(reply) => {
                self.stats.received += 1;
                Some(reply)
            }
            Err(e) => {
                self.stats.count(&e);
                None
            }
        }
    }

    /// Takes in frames already waiting (late replies to earlier requests, foreign traffic),
    /// so that they are not mistaken for the answer to the next request.
    fn drain(&mut self) -> Result<(), BusError> {
        // Bounded: a flooded bus cannot keep the driver here.
        for _ in 0..256 {
            match self.bus.try_recv()? {
                Some(frame) => {
                    self.take_in(&frame);
                }
                None => break,
            }
        }
        Ok(())
    }

    fn send(&mut self, request: &Request) -> Result<(), RigError> {
        let frame = self.codec.encode_request(request).map_err(BusError::from)?;
        self.bus.send(&frame)?;
        self.stats.sent += 1;
        Ok(())
    }

    /// Sends `request` and waits up to `timeout` for the first reply `accept` takes.
    fn transact<T>(
        &mut self,
        request: &Request,
        timeout: Duration,
        what: &str,
        mut accept: impl FnMut(&Reply) -> Option<T>,
    ) -> Result<T, RigError> {
        self.drain()?;
        self.send(request)?;
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Err(self.timeout_error(what.to_owned(), timeout));
            }
            let Some(frame) = self.bus.recv_timeout(deadline - now)? else {
                continue;
            };
            if let Some(value) = self.take_in(&frame).as_ref().and_then(&mut accept) {
                return Ok(value);
            }
        }
    }

    fn reply_timeout(&self) -> Duration {
        Duration::from_millis(self.config.reply_timeout_ms)
    }

    /// Sends a write and requires its acknowledgement to report success.
    fn write(&mut self, request: &Request, cmd: u8, timeout: Duration) -> Result<(), RigError> {
        let success = self.transact(
            request,
            timeout,
            &format!("acknowledgement of {cmd:#04x}"),
            |r| match *r {
                Reply::Ack { command, success } if command == cmd => Some(success),
                _ => None,
            },
        )?;
        if success {
            Ok(())
        } else {
            Err(RigError::State {
                device: self.name.clone(),
                what: format!("refused command {cmd:#04x} (acknowledged with status 0)"),
            })
        }
    }

    /// Sends a heartbeat and waits for its answer.
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence; [`RigError::State`] if the actuator answers "not ready".
    pub fn heartbeat(&mut self) -> Result<(), RigError> {
        let timeout = Duration::from_millis(self.config.heartbeat_timeout_ms);
        let online = self.transact(
            &Request::Heartbeat,
            timeout,
            "heartbeat reply",
            |r| match *r {
                Reply::Heartbeat { online } => Some(online),
                _ => None,
            },
        )?;
        if online {
            Ok(())
        } else {
            Err(RigError::State {
                device: self.name.clone(),
                what: "heartbeat reports the actuator not ready".into(),
            })
        }
    }

    /// Reads the alarm word.
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_alarms(&mut self) -> Result<AlarmBits, RigError> {
        let timeout = self.reply_timeout();
        let bits = self.transact(
            &Request::ReadAlarms,
            timeout,
            "reply to 0xff",
            |r| match *r {
                Reply::Alarms(bits) => Some(bits),
                _ => None,
            },
        )?;
        self.alarms = bits;
        Ok(bits)
    }

    /// Reads the alarm word and fails if any alarm is set (then also re-reads the power state,
    /// as a fault may have switched the motor off).
    ///
    /// # Errors
    /// [`RigError::Alarm`] with the decoded names; a timeout or bus error.
    pub fn check_alarms(&mut self) -> Result<(), RigError> {
        let bits = self.read_alarms()?;
        if bits.is_empty() {
            return Ok(());
        }
        if let Ok(enabled) = self.read_power() {
            self.enabled = enabled;
        }
        Err(self.alarm_error(bits))
    }

    fn alarm_error(&self, bits: AlarmBits) -> RigError {
        RigError::Alarm {
            device: self.name.clone(),
            code: u32::from(bits.0),
            text: bits.to_string(),
        }
    }

    /// Reads whether the motor is powered (`2B`).
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_power(&mut self) -> Result<bool, RigError> {
        let timeout = self.reply_timeout();
        self.transact(
            &Request::ReadPower,
            timeout,
            "reply to 0x2b",
            |r| match *r {
                Reply::Power { enabled } => Some(enabled),
                _ => None,
            },
        )
    }

    /// Reads the operating mode (`55`).
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_mode(&mut self) -> Result<Mode, RigError> {
        let timeout = self.reply_timeout();
        self.transact(&Request::ReadMode, timeout, "reply to 0x55", |r| match *r {
            Reply::Mode(mode) => Some(mode),
            _ => None,
        })
    }

    /// Selects an operating mode (`07 m`).
    ///
    /// # Errors
    /// [`RigError::State`] if the actuator refuses it; a timeout or bus error.
    pub fn set_mode(&mut self, mode: Mode) -> Result<(), RigError> {
        let timeout = self.reply_timeout();
        self.write(&Request::SetMode(mode), command::SET_MODE, timeout)
    }

    /// Reads the position, motor turns (`06`).
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_position(&mut self) -> Result<f64, RigError> {
        let timeout = self.reply_timeout();
        let raw = self.transact(
            &Request::ReadPosition,
            timeout,
            "reply to 0x06",
            |r| match *r {
                Reply::Position(v) => Some(v),
                _ => None,
            },
        )?;
        Ok(self.scaling.position_from_raw(raw))
    }

    fn read_separately(&mut self) -> Result<(f64, f64, f64), RigError> {
        let timeout = self.reply_timeout();
        let position = self.read_position()?;
        let speed = self.transact(
            &Request::ReadSpeed,
            timeout,
            "reply to 0x05",
            |r| match *r {
                Reply::Speed(v) => Some(v),
                _ => None,
            },
        )?;
        let current = self.transact(
            &Request::ReadCurrent,
            timeout,
            "reply to 0x04",
            |r| match *r {
                Reply::Current(v) => Some(v),
                _ => None,
            },
        )?;
        Ok((
            position,
            self.scaling.speed_from_raw(speed),
            self.scaling.current_from_raw(current),
        ))
    }

    fn read_combined(&mut self) -> Result<(f64, f64, f64), RigError> {
        let timeout = self.reply_timeout();
        let (p, s, c) =
            self.transact(
                &Request::ReadCombined,
                timeout,
                "reply to 0x94",
                |r| match *r {
                    Reply::Combined {
                        position,
                        speed,
                        current,
                    } => Some((position, speed, current)),
                    _ => None,
                },
            )?;
        Ok(self.scaling.combined_from_raw(p, s, c))
    }

    /// Checks a target against the limits and the one-turn step rule.
    fn check_target(&self, turns: f64) -> Result<(), RigError> {
        if !turns.is_finite() {
            return Err(RigError::OutOfRange {
                what: "SCA position target (motor turns)",
                value: turns,
                reason: "not a finite number",
            });
        }
        let units = turns / self.config.turns_per_unit;
        if units.abs() > self.config.position_limit {
            return Err(RigError::OutOfRange {
                what: "SCA position target (motor turns)",
                value: turns,
                reason: "beyond the actuator's position limit (default ±127 turns)",
            });
        }
        if let Some([lower, upper]) = self.config.drive_limits
            && !(lower..=upper).contains(&turns)
        {
            return Err(RigError::OutOfRange {
                what: "SCA position target (motor turns)",
                value: turns,
                reason: "outside the configured drive limits",
            });
        }
        if let Some(reading) = self.last_reading {
            let step = (turns - reading.position) / self.config.turns_per_unit;
            if step.abs() > self.config.max_step {
                return Err(RigError::OutOfRange {
                    what: "SCA position step from the last reading (motor turns)",
                    value: turns - reading.position,
                    reason: "more than one turn: the drive would ignore it (alarm 0x0200)",
                });
            }
        }
        Ok(())
    }

    fn program_limits(&mut self, lower: f64, upper: f64) -> Result<(), RigError> {
        let timeout = self.reply_timeout();
        let high = self.scaling.position_to_raw(upper);
        let low = self.scaling.position_to_raw(lower);
        self.write(
            &Request::SetPositionLimitHigh(high),
            command::POSITION_LIMIT_HIGH,
            timeout,
        )?;
        self.write(
            &Request::SetPositionLimitLow(low),
            command::POSITION_LIMIT_LOW,
            timeout,
        )?;
        self.write(
            &Request::EnablePositionLimits(true),
            command::POSITION_LIMIT_ENABLE,
            timeout,
        )
    }
}

impl<B: CanBus> Actuator for ScaServo<B> {
    fn name(&self) -> &str {
        &self.name
    }

    /// Heartbeat; the alarm word (cleared first if
    /// [`clear_alarms_on_enable`](ScaConfig::clear_alarms_on_enable), else an alarm fails);
    /// power on (`2A 01`); the drive limits if configured; position mode (`07 03`); then reads
    /// the position and sets the target to it so the actuator holds where it is. Power comes
    /// before the mode as in the wiki's "general steps for using the command mode".
    fn enable(&mut self) -> Result<(), RigError> {
        self.heartbeat()?;
        let mut bits = self.read_alarms()?;
        if !bits.is_empty() && self.config.clear_alarms_on_enable {
            self.clear_faults()?;
            bits = self.alarms;
        }
        if !bits.is_empty() {
            return Err(self.alarm_error(bits));
        }
        let power = Duration::from_millis(self.config.power_timeout_ms);
        self.write(&Request::Power(true), command::POWER, power)?;
        self.enabled = true;
        if let Some([lower, upper]) = self.config.drive_limits {
            self.program_limits(lower, upper)?;
        }
        self.set_mode(Mode::Position)?;
        self.last_reading = None;
        let reading = self.read()?;
        self.set_target(reading.position)
    }

    /// Sends the target (`0A <IQ24>`, no reply). Refused with [`RigError::OutOfRange`] beyond
    /// the position limits or more than [`max_step`](ScaConfig::max_step) from the last reading
    /// (the drive would silently ignore such a step and raise alarm 0x0200); with
    /// [`RigError::State`] while not enabled.
    fn set_target(&mut self, turns: f64) -> Result<(), RigError> {
        if !self.enabled {
            return Err(RigError::State {
                device: self.name.clone(),
                what: "not enabled: call enable() before set_target()".into(),
            });
        }
        self.check_target(turns)?;
        let raw = self.scaling.position_to_raw(turns);
        self.send(&Request::SetPosition(raw))?;
        self.last_target = Some(turns);
        Ok(())
    }

    fn read(&mut self) -> Result<ServoReading, RigError> {
        let (position, speed, current) = if self.config.combined_read {
            self.read_combined()?
        } else {
            self.read_separately()?
        };
        let reading = ServoReading {
            position,
            speed,
            current: Some(current),
            enabled: self.enabled,
            alarms: u32::from(self.alarms.0),
        };
        self.last_reading = Some(reading);
        Ok(reading)
    }

    /// Every [`heartbeat_interval_ms`](ScaConfig::heartbeat_interval_ms): a heartbeat, and the
    /// alarm word if [`poll_alarms`](ScaConfig::poll_alarms). Between them, only takes in
    /// waiting frames.
    fn poll(&mut self) -> Result<(), RigError> {
        self.drain()?;
        let now = Instant::now();
        if self.next_heartbeat.is_some_and(|due| now < due) {
            return Ok(());
        }
        self.next_heartbeat = Some(now + Duration::from_millis(self.config.heartbeat_interval_ms));
        self.heartbeat()?;
        if self.config.poll_alarms {
            self.check_alarms()?;
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), RigError> {
        if !self.enabled {
            return Ok(());
        }
        let reading = self.read()?;
        self.set_target(reading.position)
    }

    fn disable(&mut self) -> Result<(), RigError> {
        let power = Duration::from_millis(self.config.power_timeout_ms);
        self.write(&Request::Power(false), command::POWER, power)?;
        self.enabled = false;
        self.last_target = None;
        Ok(())
    }

    /// Clears the alarms (`FE`) and reads them back: an alarm whose cause persists is returned
    /// as [`RigError::Alarm`].
    fn clear_faults(&mut self) -> Result<(), RigError> {
        let timeout = self.reply_timeout();
        self.write(&Request::ClearAlarms, command::CLEAR_ALARMS, timeout)?;
        let bits = self.read_alarms()?;
        if bits.is_empty() {
            Ok(())
        } else {
            Err(self.alarm_error(bits))
        }
    }

    fn stats(&self) -> FrameStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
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
