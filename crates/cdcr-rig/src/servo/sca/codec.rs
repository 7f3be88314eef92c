//! The SCA protocol's messages as a sans-IO codec, the fixed-point scalings and the
//! configuration.

use std::fmt;

use crate::error::{DecodeError, RigError};
use crate::frame::{CanFrame, FrameError, MAX_STANDARD_ID};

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
pub(crate) const I24_MIN: i32 = -(1 << 23);
pub(crate) const I24_MAX: i32 = (1 << 23) - 1;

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
    ///
    /// [`Actuator::poll`]: crate::servo::Actuator::poll
    pub heartbeat_interval_ms: u64,
    /// How long the heartbeat's reply may take, ms. Default 20.
    pub heartbeat_timeout_ms: u64,
    /// Whether [`Actuator::poll`] also reads the alarm word with each heartbeat and fails with
    /// [`RigError::Alarm`] when it is not zero. Default true.
    ///
    /// [`Actuator::poll`]: crate::servo::Actuator::poll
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
    ///
    /// [`Actuator::read`]: crate::servo::Actuator::read
    pub combined_read: bool,
    /// Whether [`Actuator::enable`] clears latched alarms before powering on. Default false:
    /// an alarm at enable is reported, and [`Actuator::clear_faults`] clears it on purpose.
    ///
    /// [`Actuator::enable`]: crate::servo::Actuator::enable
    /// [`Actuator::clear_faults`]: crate::servo::Actuator::clear_faults
    pub clear_alarms_on_enable: bool,
    /// Position limits `[lower, upper]`, motor turns, that [`Actuator::enable`] programs into
    /// the drive (`84`, `83`) and enables (`8C 01`); also checked before sending a target.
    /// Default none (the drive's own settings are left alone).
    ///
    /// [`Actuator::enable`]: crate::servo::Actuator::enable
    pub drive_limits: Option<[f64; 2]>,
    /// How many times a request that timed out is sent again during enable before the
    /// actuator counts as not answering. Default 2.
    pub enable_retries: u8,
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
            enable_retries: 2,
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
