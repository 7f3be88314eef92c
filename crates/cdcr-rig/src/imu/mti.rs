//! The Xsens MTi-600 series' (the rig's MTi-630) CAN output.
//!
//! Sources: `nobleo/xsens_mti_driver` (`lib/xspublic/xstypes/xscandataidentifier.h`,
//! `xsstatusflag.h`) and Movella's "CAN messages" documentation page
//! (`mtidocs.movella.com/canmessages`).
//!
//! # Messages
//!
//! The sensor only sends (its CAN output is configured over UART, off by default, 250 kbit/s by
//! default). Each message is one frame on its own identifier (all configurable, defaults below):
//!
//! | message | default id | payload | scaling |
//! |---|---|---|---|
//! | Error | 0x001 | u8 error code | 0x01: output buffer overflow |
//! | SampleTime | 0x005 | u32 | 100 µs ticks (or µs, see [`SampleTimeUnit`]) |
//! | GroupCounter | 0x006 | u16 | |
//! | StatusWord | 0x011 | u32 | bit 0 self-test ok, bit 1 orientation valid |
//! | Quaternion | 0x021 | 4 × i16 `w, x, y, z` | / 32767 |
//! | EulerAngles | 0x022 | 3 × i16 roll, pitch, yaw | 2⁻⁷ deg |
//! | RateOfTurn | 0x032 | 3 × i16 | 2⁻⁹ rad/s |
//! | Acceleration | 0x034 | 3 × i16 | 2⁻⁸ m/s² |
//! | FreeAcceleration | 0x035 | 3 × i16 | 2⁻⁸ m/s² |
//!
//! The transcription of the CAN manual does not state the byte order; the default is
//! big-endian, the Xbus rule ([`ByteOrder`]). The sources disagree on the SampleTime unit: the
//! header's comment says µs, the Movella page 100 µs ticks of a 10 kHz clock; the default is
//! the page's.
//!
//! # Groups
//!
//! One sample arrives as a group of messages. [`MtiAssembler`] puts them together by this rule:
//! - SampleTime and GroupCounter are the group's markers. A marker starts a new group (closing
//!   the open one) when the open group already holds that marker or any data message; so
//!   `SampleTime, GroupCounter` in either order open one group.
//! - A data message (status, orientation, rates, accelerations) that the open group already
//!   holds also starts a new group, for outputs configured without markers.
//! - With [`MtiConfig::group_end`] set, the group also closes as soon as that message arrives:
//!   set it to the last message of the sensor's configured output to have each reading without
//!   waiting for the next group (by default a reading completes when the next group starts, one
//!   output period late). [`crate::sim::mti::SimMti`] sends RateOfTurn last.
//! - A group that closes becomes one [`ImuReading`] with the fields it held; a group with
//!   EulerAngles but no Quaternion gets its quaternion from the angles
//!   (`R = Rz(yaw)·Ry(pitch)·Rx(roll)`, Xsens' convention).
//!
//! The reading's orientation is the sensor in its reference frame (Xsens' default ENU, `z` up),
//! acceleration includes gravity in the sensor frame, free acceleration is in the reference
//! frame; [`ImuMounting`](crate::imu::ImuMounting) maps them onto the robot.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use nalgebra::UnitQuaternion;

use crate::bus::CanBus;
use crate::error::{DecodeError, FrameStats, RigError};
use crate::frame::{CanFrame, FrameError, MAX_EXTENDED_ID, MAX_STANDARD_ID};
use crate::imu::{ImuDriver, ImuReading};
use crate::servo::{Time, millis};

/// The quaternion's scale: a component is `raw / 32767`.
pub const QUATERNION_SCALE: f64 = 32767.0;
/// Euler angles: `raw · 2⁻⁷` degrees.
pub const EULER_LSB_DEG: f64 = 1.0 / 128.0;
/// Rate of turn: `raw · 2⁻⁹` rad/s.
pub const RATE_LSB: f64 = 1.0 / 512.0;
/// Acceleration and free acceleration: `raw · 2⁻⁸` m/s².
pub const ACCELERATION_LSB: f64 = 1.0 / 256.0;
/// The Error message's code for a full output buffer (`CEI_OutputBufferOverflow`).
pub const ERROR_OUTPUT_BUFFER_OVERFLOW: u8 = 0x01;
/// StatusWord bit: the self-test passed (`XSF_SelfTestOk`).
pub const STATUS_SELF_TEST_OK: u32 = 0x01;
/// StatusWord bit: the orientation is valid (`XSF_OrientationValid`).
pub const STATUS_ORIENTATION_VALID: u32 = 0x02;

/// The byte order of the multi-byte fields.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ByteOrder {
    /// Most significant byte first (the Xbus rule; the default).
    #[default]
    BigEndian,
    /// Least significant byte first.
    LittleEndian,
}

/// The unit of the SampleTime counter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleTimeUnit {
    /// 100 µs ticks of a 10 kHz clock (Movella's CAN page; the default). Wraps after 4.97 days.
    #[default]
    Ticks100us,
    /// Microseconds (the comment in `xscandataidentifier.h`). Wraps after 71.6 minutes.
    Microseconds,
}

impl SampleTimeUnit {
    /// Seconds per count.
    #[must_use]
    pub fn seconds(self) -> f64 {
        match self {
            Self::Ticks100us => 1e-4,
            Self::Microseconds => 1e-6,
        }
    }
}

/// Which message a frame carries (for configuration: [`MtiConfig::group_end`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MtiMessageKind {
    /// Error.
    Error,
    /// SampleTime.
    SampleTime,
    /// GroupCounter.
    GroupCounter,
    /// StatusWord.
    StatusWord,
    /// Quaternion.
    Quaternion,
    /// EulerAngles.
    EulerAngles,
    /// RateOfTurn.
    RateOfTurn,
    /// Acceleration.
    Acceleration,
    /// FreeAcceleration.
    FreeAcceleration,
}

impl MtiMessageKind {
    /// Every message, in the order of the table in the module docs.
    pub const ALL: [Self; 9] = [
        Self::Error,
        Self::SampleTime,
        Self::GroupCounter,
        Self::StatusWord,
        Self::Quaternion,
        Self::EulerAngles,
        Self::RateOfTurn,
        Self::Acceleration,
        Self::FreeAcceleration,
    ];

    /// The payload length, bytes.
    #[must_use]
    pub fn payload_len(self) -> usize {
        match self {
            Self::Error => 1,
            Self::GroupCounter => 2,
            Self::SampleTime | Self::StatusWord => 4,
            Self::Quaternion => 8,
            Self::EulerAngles | Self::RateOfTurn | Self::Acceleration | Self::FreeAcceleration => 6,
        }
    }

    /// The message's name, e.g. `MTi Quaternion`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Error => "MTi Error",
            Self::SampleTime => "MTi SampleTime",
            Self::GroupCounter => "MTi GroupCounter",
            Self::StatusWord => "MTi StatusWord",
            Self::Quaternion => "MTi Quaternion",
            Self::EulerAngles => "MTi EulerAngles",
            Self::RateOfTurn => "MTi RateOfTurn",
            Self::Acceleration => "MTi Acceleration",
            Self::FreeAcceleration => "MTi FreeAcceleration",
        }
    }
}

/// The CAN identifier of each message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MtiIds {
    /// Error, default 0x001.
    pub error: u32,
    /// SampleTime, default 0x005.
    pub sample_time: u32,
    /// GroupCounter, default 0x006.
    pub group_counter: u32,
    /// StatusWord, default 0x011.
    pub status_word: u32,
    /// Quaternion, default 0x021.
    pub quaternion: u32,
    /// EulerAngles, default 0x022.
    pub euler_angles: u32,
    /// RateOfTurn, default 0x032.
    pub rate_of_turn: u32,
    /// Acceleration, default 0x034.
    pub acceleration: u32,
    /// FreeAcceleration, default 0x035.
    pub free_acceleration: u32,
}

impl Default for MtiIds {
    fn default() -> Self {
        Self {
            error: 0x001,
            sample_time: 0x005,
            group_counter: 0x006,
            status_word: 0x011,
            quaternion: 0x021,
            euler_angles: 0x022,
            rate_of_turn: 0x032,
            acceleration: 0x034,
            free_acceleration: 0x035,
        }
    }
}

impl MtiIds {
    /// The identifier of a message.
    #[must_use]
    pub fn id(&self, kind: MtiMessageKind) -> u32 {
        match kind {
            MtiMessageKind::Error => self.error,
            MtiMessageKind::SampleTime => self.sample_time,
            MtiMessageKind::GroupCounter => self.group_counter,
            MtiMessageKind::StatusWord => self.status_word,
            MtiMessageKind::Quaternion => self.quaternion,
            MtiMessageKind::EulerAngles => self.euler_angles,
            MtiMessageKind::RateOfTurn => self.rate_of_turn,
            MtiMessageKind::Acceleration => self.acceleration,
            MtiMessageKind::FreeAcceleration => self.free_acceleration,
        }
    }

    /// The message an identifier carries, if any.
    #[must_use]
    pub fn kind(&self, id: u32) -> Option<MtiMessageKind> {
        MtiMessageKind::ALL.into_iter().find(|&k| self.id(k) == id)
    }
}

/// How to read the sensor's CAN output. Every field has a default (`#[serde(default)]`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MtiConfig {
    /// The identifier of each message (defaults: the table in the module docs).
    pub ids: MtiIds,
    /// Whether the identifiers are 29-bit (the MTi can use either format). Default false.
    pub extended_ids: bool,
    /// The byte order of the payloads. Default big-endian.
    pub byte_order: ByteOrder,
    /// The unit of SampleTime. Default 100 µs ticks.
    pub sample_time_unit: SampleTimeUnit,
    /// How old the newest reading may be before [`ImuDriver::check_fresh`] fails, ms.
    /// Default 50 (five periods at the 100 Hz the rig uses).
    pub staleness_limit_ms: u64,
    /// The message that closes a group as soon as it arrives; none by default (a group closes
    /// when the next one starts, see the module docs).
    pub group_end: Option<MtiMessageKind>,
    /// How long the sensor may be silent, once supervised, before it is a fault (the rig then
    /// stops), ms. Default 100 (ten periods at 100 Hz). At least the staleness limit.
    pub silence_limit_ms: u64,
}

impl Default for MtiConfig {
    fn default() -> Self {
        Self {
            ids: MtiIds::default(),
            extended_ids: false,
            byte_order: ByteOrder::BigEndian,
            sample_time_unit: SampleTimeUnit::Ticks100us,
            staleness_limit_ms: 50,
            group_end: None,
            silence_limit_ms: 100,
        }
    }
}

impl MtiConfig {
    /// Checks the configuration.
    ///
    /// # Errors
    /// [`RigError::Config`] for identifiers that do not fit their format or are not distinct,
    /// a zero staleness limit, or a group end that is the Error message.
    pub fn validate(&self) -> Result<(), RigError> {
        let max = if self.extended_ids {
            MAX_EXTENDED_ID
        } else {
            MAX_STANDARD_ID
        };
        for (i, a) in MtiMessageKind::ALL.into_iter().enumerate() {
            let id = self.ids.id(a);
            if id > max {
                return Err(RigError::Config(format!(
                    "MTi {} id {id:#x} does not fit the identifier format",
                    a.name()
                )));
            }
            for b in MtiMessageKind::ALL.into_iter().skip(i + 1) {
                if self.ids.id(b) == id {
                    return Err(RigError::Config(format!(
                        "MTi ids of {} and {} are both {id:#x}",
                        a.name(),
                        b.name()
                    )));
                }
            }
        }
        if self.silence_limit_ms < self.staleness_limit_ms {
            return Err(RigError::Config(format!(
                "MTi silence_limit_ms {} must be at least staleness_limit_ms {}",
                self.silence_limit_ms, self.staleness_limit_ms
            )));
        }
        if self.staleness_limit_ms == 0 {
            return Err(RigError::Config(
                "MTi staleness_limit_ms must not be 0".into(),
            ));
        }
        if self.group_end == Some(MtiMessageKind::Error) {
            return Err(RigError::Config(
                "MTi group_end cannot be the Error message, which belongs to no group".into(),
            ));
        }
        Ok(())
    }
}

/// One decoded MTi message, raw values as on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MtiMessage {
    /// Error code (0x01: output buffer overflow).
    Error(u8),
    /// Sample time, counts of [`SampleTimeUnit`].
    SampleTime(u32),
    /// Group counter.
    GroupCounter(u16),
    /// Status word.
    StatusWord(u32),
    /// Quaternion `w, x, y, z`, each `/ 32767`.
    Quaternion([i16; 4]),
    /// Roll, pitch, yaw, each `· 2⁻⁷` deg.
    EulerAngles([i16; 3]),
    /// Rate of turn in the sensor frame, each `· 2⁻⁹` rad/s.
    RateOfTurn([i16; 3]),
    /// Acceleration with gravity, sensor frame, each `· 2⁻⁸` m/s².
    Acceleration([i16; 3]),
    /// Free acceleration, reference frame, each `· 2⁻⁸` m/s².
    FreeAcceleration([i16; 3]),
}

impl MtiMessage {
    /// Which message this is.
    #[must_use]
    pub fn kind(&self) -> MtiMessageKind {
        match self {
            Self::Error(_) => MtiMessageKind::Error,
            Self::SampleTime(_) => MtiMessageKind::SampleTime,
            Self::GroupCounter(_) => MtiMessageKind::GroupCounter,
            Self::StatusWord(_) => MtiMessageKind::StatusWord,
            Self::Quaternion(_) => MtiMessageKind::Quaternion,
            Self::EulerAngles(_) => MtiMessageKind::EulerAngles,
            Self::RateOfTurn(_) => MtiMessageKind::RateOfTurn,
            Self::Acceleration(_) => MtiMessageKind::Acceleration,
            Self::FreeAcceleration(_) => MtiMessageKind::FreeAcceleration,
        }
    }
}

/// What an error code means.
#[must_use]
pub fn error_text(code: u8) -> &'static str {
    match code {
        ERROR_OUTPUT_BUFFER_OVERFLOW => "output buffer overflow: at least one message was dropped",
        _ => "unknown error code",
    }
}

/// The sans-IO codec of the MTi's CAN messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MtiCodec {
    ids: MtiIds,
    extended: bool,
    order: ByteOrder,
}

impl Default for MtiCodec {
    /// The default identifiers, 11-bit, big-endian.
    fn default() -> Self {
        Self {
            ids: MtiIds::default(),
            extended: false,
            order: ByteOrder::BigEndian,
        }
    }
}

impl MtiCodec {
    /// The codec of a configuration.
    ///
    /// # Errors
    /// As [`MtiConfig::validate`].
    pub fn new(config: &MtiConfig) -> Result<Self, RigError> {
        config.validate()?;
        Ok(Self {
            ids: config.ids,
            extended: config.extended_ids,
            order: config.byte_order,
        })
    }

    /// The identifiers.
    #[must_use]
    pub fn ids(&self) -> &MtiIds {
        &self.ids
    }

    fn u16_at(&self, data: &[u8], i: usize) -> u16 {
        let b = [
            data.get(i).copied().unwrap_or(0),
            data.get(i + 1).copied().unwrap_or(0),
        ];
        match self.order {
            ByteOrder::BigEndian => u16::from_be_bytes(b),
            ByteOrder::LittleEndian => u16::from_le_bytes(b),
        }
    }

    fn i16_at(&self, data: &[u8], i: usize) -> i16 {
        i16::from_ne_bytes(self.u16_at(data, i).to_ne_bytes())
    }

    fn u32_at(&self, data: &[u8]) -> u32 {
        let mut b = [0u8; 4];
        for (dst, src) in b.iter_mut().zip(data) {
            *dst = *src;
        }
        match self.order {
            ByteOrder::BigEndian => u32::from_be_bytes(b),
            ByteOrder::LittleEndian => u32::from_le_bytes(b),
        }
    }

    fn put_u16(&self, out: &mut Vec<u8>, v: u16) {
        match self.order {
            ByteOrder::BigEndian => out.extend_from_slice(&v.to_be_bytes()),
            ByteOrder::LittleEndian => out.extend_from_slice(&v.to_le_bytes()),
        }
    }

    fn put_i16s(&self, out: &mut Vec<u8>, v: &[i16]) {
        for &x in v {
            self.put_u16(out, u16::from_ne_bytes(x.to_ne_bytes()));
        }
    }

    fn put_u32(&self, out: &mut Vec<u8>, v: u32) {
        match self.order {
            ByteOrder::BigEndian => out.extend_from_slice(&v.to_be_bytes()),
            ByteOrder::LittleEndian => out.extend_from_slice(&v.to_le_bytes()),
        }
    }

    /// The message a frame carries.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] for an identifier (or format) that is none of the MTi's,
    /// [`DecodeError::Length`] for a payload of the wrong length.
    pub fn decode(&self, frame: &CanFrame) -> Result<MtiMessage, DecodeError> {
        if frame.is_extended() != self.extended {
            return Err(DecodeError::UnknownId(*frame));
        }
        let kind = self
            .ids
            .kind(frame.id())
            .ok_or(DecodeError::UnknownId(*frame))?;
        let data = frame.data();
        if data.len() != kind.payload_len() {
            return Err(DecodeError::Length {
                message: kind.name(),
                got: data.len(),
                expected: kind.payload_len(),
            });
        }
        let triple = || {
            [
                self.i16_at(data, 0),
                self.i16_at(data, 2),
                self.i16_at(data, 4),
            ]
        };
        Ok(match kind {
            MtiMessageKind::Error => MtiMessage::Error(data.first().copied().unwrap_or(0)),
            MtiMessageKind::SampleTime => MtiMessage::SampleTime(self.u32_at(data)),
            MtiMessageKind::GroupCounter => MtiMessage::GroupCounter(self.u16_at(data, 0)),
            MtiMessageKind::StatusWord => MtiMessage::StatusWord(self.u32_at(data)),
            MtiMessageKind::Quaternion => MtiMessage::Quaternion([
                self.i16_at(data, 0),
                self.i16_at(data, 2),
                self.i16_at(data, 4),
                self.i16_at(data, 6),
            ]),
            MtiMessageKind::EulerAngles => MtiMessage::EulerAngles(triple()),
            MtiMessageKind::RateOfTurn => MtiMessage::RateOfTurn(triple()),
            MtiMessageKind::Acceleration => MtiMessage::Acceleration(triple()),
            MtiMessageKind::FreeAcceleration => MtiMessage::FreeAcceleration(triple()),
        })
    }

    /// The frame of a message (what the simulated sensor sends).
    ///
    /// # Errors
    /// None in practice (identifiers were checked at construction); the frame constructor's
    /// error is passed on rather than unwrapped.
    pub fn encode(&self, message: &MtiMessage) -> Result<CanFrame, FrameError> {
        let mut data = Vec::with_capacity(8);
        match message {
            MtiMessage::Error(code) => data.push(*code),
            MtiMessage::SampleTime(v) | MtiMessage::StatusWord(v) => self.put_u32(&mut data, *v),
            MtiMessage::GroupCounter(v) => self.put_u16(&mut data, *v),
            MtiMessage::Quaternion(q) => self.put_i16s(&mut data, q),
            MtiMessage::EulerAngles(v)
            | MtiMessage::RateOfTurn(v)
            | MtiMessage::Acceleration(v)
            | MtiMessage::FreeAcceleration(v) => self.put_i16s(&mut data, v),
        }
        CanFrame::with_format(self.ids.id(message.kind()), self.extended, &data)
    }
}

/// Rounds `x / lsb` to the nearest i16, saturating (NaN → 0).
#[must_use]
#[allow(clippy::cast_possible_truncation)]
pub fn to_i16(x: f64, lsb: f64) -> i16 {
    // `as` saturates and maps NaN to 0.
    (x / lsb).round() as i16
}

/// A quaternion `[w, x, y, z]` as the wire's i16s.
#[must_use]
pub fn quaternion_to_raw(q: [f64; 4]) -> [i16; 4] {
    q.map(|c| to_i16(c, 1.0 / QUATERNION_SCALE))
}

/// A vector as the wire's i16s with least significant bit `lsb`.
#[must_use]
pub fn vector_to_raw(v: [f64; 3], lsb: f64) -> [i16; 3] {
    v.map(|c| to_i16(c, lsb))
}

fn vector_from_raw(v: [i16; 3], lsb: f64) -> [f64; 3] {
    v.map(|c| f64::from(c) * lsb)
}

/// Which fields the open group holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Held(u16);

impl Held {
    fn bit(kind: MtiMessageKind) -> u16 {
        1 << (kind as u16)
    }
    fn has(self, kind: MtiMessageKind) -> bool {
        self.0 & Self::bit(kind) != 0
    }
    fn add(&mut self, kind: MtiMessageKind) {
        self.0 |= Self::bit(kind);
    }
    fn has_data(self) -> bool {
        let markers =
            Self::bit(MtiMessageKind::SampleTime) | Self::bit(MtiMessageKind::GroupCounter);
        self.0 & !markers != 0
    }
}

/// Puts the messages of one sample together into an [`ImuReading`] (the rule is in the module
/// docs). Sans-IO: feed it decoded messages.
#[derive(Clone, Debug, PartialEq)]
pub struct MtiAssembler {
    unit: SampleTimeUnit,
    group_end: Option<MtiMessageKind>,
    open: ImuReading,
    euler: Option<[f64; 3]>,
    held: Held,
}

impl MtiAssembler {
    /// An assembler with `config`'s sample-time unit and group end.
    #[must_use]
    pub fn new(config: &MtiConfig) -> Self {
        Self {
            unit: config.sample_time_unit,
            group_end: config.group_end,
            open: ImuReading::default(),
            euler: None,
            held: Held::default(),
        }
    }

    /// Takes in one message; the readings of the groups it closed go in `out` (none, one, or
    /// two when a message both starts a group and is the configured group end). Error messages
    /// belong to no group and are ignored here.
    pub fn push(&mut self, message: &MtiMessage, out: &mut Vec<ImuReading>) {
        let kind = message.kind();
        if kind == MtiMessageKind::Error {
            return;
        }
        let is_marker = matches!(
            kind,
            MtiMessageKind::SampleTime | MtiMessageKind::GroupCounter
        );
        if self.held.has(kind) || (is_marker && self.held.has_data()) {
            out.extend(self.flush());
        }
        self.held.add(kind);
        match *message {
            MtiMessage::Error(_) => {}
            MtiMessage::SampleTime(t) => {
                self.open.sample_time = Some(f64::from(t) * self.unit.seconds());
            }
            MtiMessage::GroupCounter(c) => self.open.counter = Some(c),
            MtiMessage::StatusWord(s) => self.open.status = Some(s),
            MtiMessage::Quaternion(q) => {
                self.open.quaternion = Some(q.map(|c| f64::from(c) / QUATERNION_SCALE));
            }
            MtiMessage::EulerAngles(e) => {
                self.euler = Some(vector_from_raw(e, EULER_LSB_DEG).map(f64::to_radians));
            }
            MtiMessage::RateOfTurn(v) => {
                self.open.rate_of_turn = Some(vector_from_raw(v, RATE_LSB))
            }
            MtiMessage::Acceleration(v) => {
                self.open.acceleration = Some(vector_from_raw(v, ACCELERATION_LSB));
            }
            MtiMessage::FreeAcceleration(v) => {
                self.open.free_acceleration = Some(vector_from_raw(v, ACCELERATION_LSB));
            }
        }
        if self.group_end == Some(kind) {
            out.extend(self.flush());
        }
    }

    /// Closes the open group now; its reading, if it held anything.
    pub fn flush(&mut self) -> Option<ImuReading> {
        if self.held == Held::default() {
            return None;
        }
        let mut reading = std::mem::take(&mut self.open);
        if reading.quaternion.is_none()
            && let Some([roll, pitch, yaw]) = self.euler
        {
            let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
            reading.quaternion = Some([q.w, q.i, q.j, q.k]);
        }
        self.euler = None;
        self.held = Held::default();
        Some(reading)
    }
}

/// Frames taken in by one [`ImuDriver::poll`] at most, so that a flooded bus cannot keep the
/// caller there.
const MAX_FRAMES_PER_POLL: usize = 4096;

/// Readings kept for [`MtiReceiver::poll_reading`] before the oldest is dropped (10 s at
/// 100 Hz: a caller that stops taking them does not grow memory).
const MAX_PENDING_READINGS: usize = 1000;

/// Something [`MtiReceiver`] reports.
#[derive(Debug)]
pub enum MtiEvent {
    /// The sensor sent an Error message.
    Error(RigError),
    /// The sensor has been silent longer than its silence limit (once per silence).
    Silent(RigError),
}

/// The MTi's CAN output as a sans-IO receiver: frames and the time in; complete readings,
/// staleness and faults out.
pub struct MtiReceiver {
    config: MtiConfig,
    codec: MtiCodec,
    assembler: MtiAssembler,
    stats: FrameStats,
    latest: Option<(ImuReading, Time)>,
    created: Time,
    supervised_since: Option<Time>,
    silence_reported: bool,
    errors: u64,
    completed: Vec<ImuReading>,
    pending: VecDeque<ImuReading>,
    events: VecDeque<MtiEvent>,
}

impl MtiReceiver {
    /// A receiver for the sensor `config` describes, made at `now`.
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration does not validate.
    pub fn new(config: MtiConfig, now: Time) -> Result<Self, RigError> {
        let codec = MtiCodec::new(&config)?;
        Ok(Self {
            assembler: MtiAssembler::new(&config),
            codec,
            config,
            stats: FrameStats::default(),
            latest: None,
            created: now,
            supervised_since: None,
            silence_reported: false,
            errors: 0,
            completed: Vec::new(),
            pending: VecDeque::new(),
            events: VecDeque::new(),
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &MtiConfig {
        &self.config
    }

    /// Error messages received from the sensor.
    #[must_use]
    pub fn errors(&self) -> u64 {
        self.errors
    }

    /// Traffic counters.
    #[must_use]
    pub fn stats(&self) -> FrameStats {
        self.stats
    }

    /// Whether `frame` is one of the sensor's messages (by identifier and format).
    #[must_use]
    pub fn accepts(&self, frame: &CanFrame) -> bool {
        frame.is_extended() == self.config.extended_ids
            && self.config.ids.kind(frame.id()).is_some()
    }

    /// Counts a frame on the sensor's bus that is nobody's.
    pub fn count_foreign(&mut self) {
        self.stats.foreign += 1;
    }

    /// Takes in one frame received at `now`.
    pub fn handle_frame(&mut self, frame: &CanFrame, now: Time) {
        let message = match self.codec.decode(frame) {
            Ok(m) => m,
            Err(e) => {
                self.stats.count(&e);
                return;
            }
        };
        self.stats.received += 1;
        if let MtiMessage::Error(code) = message {
            self.errors += 1;
            self.events.push_back(MtiEvent::Error(RigError::State {
                device: "MTi".into(),
                what: format!("error message {code:#04x}: {}", error_text(code)),
            }));
            return;
        }
        self.assembler.push(&message, &mut self.completed);
        for reading in self.completed.drain(..) {
            self.latest = Some((reading, now));
            self.silence_reported = false;
            if self.pending.len() >= MAX_PENDING_READINGS {
                self.pending.pop_front();
            }
            self.pending.push_back(reading);
        }
    }

    /// Starts (or restarts, from `now`) the silence supervision: from then on, a sensor silent
    /// for longer than `silence_limit_ms` is an [`MtiEvent::Silent`].
    pub fn supervise(&mut self, now: Time) {
        self.supervised_since = Some(now);
        self.silence_reported = false;
    }

    /// Stops the silence supervision.
    pub fn unsupervise(&mut self) {
        self.supervised_since = None;
    }

    fn silence_limit(&self) -> Duration {
        Duration::from_millis(self.config.silence_limit_ms)
    }

    /// Time is `now`: a supervised sensor silent too long is reported.
    pub fn handle_timeout(&mut self, now: Time) {
        let Some(since) = self.supervised_since else {
            return;
        };
        if self.silence_reported {
            return;
        }
        let last = self.latest.map_or(since, |(_, at)| at.max(since));
        let silent = now.saturating_sub(last);
        if silent > self.silence_limit() {
            self.silence_reported = true;
            self.events.push_back(MtiEvent::Silent(RigError::Timeout {
                device: "MTi".into(),
                expected: "IMU output".into(),
                timeout_ms: self.config.silence_limit_ms,
            }));
        }
    }

    /// When [`handle_timeout`](Self::handle_timeout) must be called next.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Time> {
        let since = self.supervised_since.filter(|_| !self.silence_reported)?;
        let last = self.latest.map_or(since, |(_, at)| at.max(since));
        Some(last + self.silence_limit() + Duration::from_micros(1))
    }

    /// The oldest complete reading not yet taken: call until `None` for every sample in order.
    pub fn poll_reading(&mut self) -> Option<ImuReading> {
        self.pending.pop_front()
    }

    /// The next event.
    pub fn poll_event(&mut self) -> Option<MtiEvent> {
        self.events.pop_front()
    }

    /// The newest reading and its age at `now`.
    #[must_use]
    pub fn latest(&self, now: Time) -> Option<(ImuReading, Duration)> {
        self.latest.map(|(r, at)| (r, now.saturating_sub(at)))
    }

    /// Fails when the newest reading is older than the staleness limit at `now`; with none yet,
    /// when the receiver has waited longer than the limit since it was made (the age reported
    /// is that wait), so a sensor that never speaks is flagged too.
    ///
    /// # Errors
    /// [`RigError::StaleImu`].
    pub fn check_fresh(&self, now: Time) -> Result<(), RigError> {
        let limit = Duration::from_millis(self.config.staleness_limit_ms);
        let age = match self.latest {
            Some((_, at)) => now.saturating_sub(at),
            None => now
                .saturating_sub(self.created)
                .max(limit + Duration::from_millis(1)),
        };
        if age > limit {
            Err(RigError::StaleImu {
                age_ms: millis(age),
                limit_ms: self.config.staleness_limit_ms,
            })
        } else {
            Ok(())
        }
    }
}

/// The MTi on a [`CanBus`] (the blocking adapter of [`MtiReceiver`]): takes in its messages and
/// keeps the newest complete reading, timed by the wall clock.
pub struct MtiImu<B: CanBus> {
    bus: B,
    receiver: MtiReceiver,
    epoch: Instant,
}

impl<B: CanBus> MtiImu<B> {
    /// A driver for the sensor on `bus`.
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration does not validate.
    pub fn new(bus: B, config: MtiConfig) -> Result<Self, RigError> {
        Ok(Self {
            bus,
            receiver: MtiReceiver::new(config, Duration::ZERO)?,
            epoch: Instant::now(),
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &MtiConfig {
        self.receiver.config()
    }

    /// Error messages received from the sensor.
    #[must_use]
    pub fn errors(&self) -> u64 {
        self.receiver.errors()
    }

    /// Gives the bus back.
    pub fn into_bus(self) -> B {
        self.bus
    }

    fn now(&self) -> Time {
        self.epoch.elapsed()
    }
}

impl<B: CanBus> ImuDriver for MtiImu<B> {
    /// Takes in every waiting frame (at most 4096) and returns the oldest reading they (or
    /// earlier frames) completed that was not yet returned: call it until `None` for every
    /// sample in order. An Error message from the sensor is returned as [`RigError::State`]
    /// after all the frames are taken in (the readings they completed stay queued).
    fn poll(&mut self) -> Result<Option<ImuReading>, RigError> {
        for _ in 0..MAX_FRAMES_PER_POLL {
            let Some(frame) = self.bus.try_recv()? else {
                break;
            };
            let now = self.now();
            self.receiver.handle_frame(&frame, now);
        }
        let mut error = None;
        while let Some(event) = self.receiver.poll_event() {
            let (MtiEvent::Error(e) | MtiEvent::Silent(e)) = event;
            error.get_or_insert(e);
        }
        match error {
            Some(e) => Err(e),
            None => Ok(self.receiver.poll_reading()),
        }
    }

    fn latest(&self) -> Option<(ImuReading, Duration)> {
        self.receiver.latest(self.now())
    }

    fn check_fresh(&self) -> Result<(), RigError> {
        self.receiver.check_fresh(self.now())
    }

    fn stats(&self) -> FrameStats {
        self.receiver.stats()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn push_all(a: &mut MtiAssembler, messages: &[MtiMessage]) -> Vec<ImuReading> {
        let mut out = Vec::new();
        for m in messages {
            a.push(m, &mut out);
        }
        out
    }

    #[test]
    fn markers_in_either_order_open_one_group() {
        let mut a = MtiAssembler::new(&MtiConfig::default());
        let group = |t: u32, c: u16| {
            [
                MtiMessage::GroupCounter(c),
                MtiMessage::SampleTime(t),
                MtiMessage::Quaternion([32767, 0, 0, 0]),
                MtiMessage::RateOfTurn([512, 0, -512]),
            ]
        };
        assert!(push_all(&mut a, &group(100, 1)).is_empty());
        let done = push_all(&mut a, &group(200, 2));
        assert_eq!(done.len(), 1);
        assert_eq!(done[0].counter, Some(1));
        assert_eq!(done[0].sample_time, Some(0.01));
        assert_eq!(done[0].rate_of_turn, Some([1.0, 0.0, -1.0]));
        assert_eq!(a.flush().unwrap().counter, Some(2));
        assert_eq!(a.flush(), None);
    }

    #[test]
    fn a_repeated_data_message_starts_a_group_without_markers() {
        let mut a = MtiAssembler::new(&MtiConfig::default());
        let q = MtiMessage::Quaternion([32767, 0, 0, 0]);
        let acc = MtiMessage::FreeAcceleration([256, 0, 0]);
        assert!(push_all(&mut a, &[q, acc]).is_empty());
        let done = push_all(&mut a, &[q]);
        assert_eq!(done.len(), 1);
        assert_eq!(done[0].free_acceleration, Some([1.0, 0.0, 0.0]));
    }

    #[test]
    fn group_end_closes_at_once_and_euler_fills_the_quaternion() {
        let mut a = MtiAssembler::new(&MtiConfig {
            group_end: Some(MtiMessageKind::EulerAngles),
            ..MtiConfig::default()
        });
        // Yaw 90° = 11520 · 2⁻⁷.
        let done = push_all(
            &mut a,
            &[
                MtiMessage::SampleTime(5),
                MtiMessage::EulerAngles([0, 0, 11520]),
            ],
        );
        assert_eq!(done.len(), 1);
        let [w, x, y, z] = done[0].quaternion.unwrap();
        let h = core::f64::consts::FRAC_1_SQRT_2;
        assert!((w - h).abs() < 1e-12 && x.abs() < 1e-12 && y.abs() < 1e-12);
        assert!((z - h).abs() < 1e-12);
    }

    #[test]
    fn config_refuses_clashing_and_oversized_ids() {
        let mut c = MtiConfig::default();
        c.ids.quaternion = c.ids.sample_time;
        assert!(c.validate().is_err());
        let mut c = MtiConfig::default();
        c.ids.error = 0x800;
        assert!(c.validate().is_err());
        c.extended_ids = true;
        assert!(c.validate().is_ok());
        assert!(
            MtiConfig {
                staleness_limit_ms: 0,
                ..MtiConfig::default()
            }
            .validate()
            .is_err()
        );
    }
}
