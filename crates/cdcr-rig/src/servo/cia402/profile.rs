//! CiA 402, the drive profile: the objects the driver uses, the controlword and statusword,
//! the drive state machine, and the configuration and unit scaling shared by the driver and
//! the simulated drive.

use std::fmt;

use crate::error::RigError;
use crate::servo::cia402::NodeId;

// ---------------------------------------------------------------------------------------------
// CiA 402 objects, controlword, statusword

/// Object indices the driver and the simulated drive use (CiA 301, CiA 402).
pub mod object {
    /// Device type (u32, RO): `0x0002_0192` for a CiA 402 servo drive.
    pub const DEVICE_TYPE: u16 = 0x1000;
    /// Error register (u8, RO).
    pub const ERROR_REGISTER: u16 = 0x1001;
    /// Consumer heartbeat time (array; sub 1.. u32 `node << 16 | ms`, RW; 0 = off).
    pub const HEARTBEAT_CONSUMER_TIME: u16 = 0x1016;
    /// Producer heartbeat time (u16, ms, RW; 0 = off).
    pub const HEARTBEAT_PRODUCER_TIME: u16 = 0x1017;
    /// Identity (record, RO): sub 1 vendor id, 2 product code, 3 revision number, 4 serial
    /// number, each u32 (sub 1 is mandatory in CiA 301, the others optional).
    pub const IDENTITY: u16 = 0x1018;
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
    /// Torque actual value (i16, per-mille of rated torque 0x6076, RO): the load the driver reads
    /// where the drive has it (else 0x6078).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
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

/// A statusword as text: its state's name and the word.
#[must_use]
pub fn state_name(sw: u16) -> String {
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
    /// The node id of the host's heartbeat (the bridge's), which each drive is told to watch
    /// (heartbeat consumer, object 0x1016). Default 127. Must differ from every drive's id.
    pub host_node_id: u8,
    /// How often the host sends its heartbeat (`0x700 + host_node_id`, state OPERATIONAL), ms.
    /// Default 20.
    pub host_heartbeat_ms: u16,
    /// The drive's heartbeat consumer time for the host's heartbeat, written to 0x1016 sub 1 at
    /// enable, ms: a drive that hears no host heartbeat for this long raises EMCY 0x8130 and
    /// stops by itself (the robot PC died, froze, or the cable was pulled). Default 100; 0
    /// leaves 0x1016 alone (not recommended).
    pub consumer_time_ms: u16,
    /// How many times an SDO transfer that timed out is sent again during enable before the
    /// drive counts as not answering (a real drive may miss one reply while it boots).
    /// Default 2.
    pub enable_retries: u8,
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
            host_node_id: 127,
            host_heartbeat_ms: 20,
            consumer_time_ms: 100,
            enable_retries: 2,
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
        let host = NodeId::new(self.host_node_id)?;
        if host.get() == self.node_id {
            return bad(format!(
                "host_node_id {} is the drive's own node id",
                self.host_node_id
            ));
        }
        if self.consumer_time_ms > 0
            && (self.host_heartbeat_ms == 0 || self.consumer_time_ms <= self.host_heartbeat_ms)
        {
            return bad(format!(
                "consumer_time_ms {} must exceed host_heartbeat_ms {} (and that must not be 0)",
                self.consumer_time_ms, self.host_heartbeat_ms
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
