//! What commissioning reports: its stages, its progress at every step, its result, and why it
//! stopped. Every type is `serde::Serialize` (the bridge forwards them as JSON).

use std::fmt;

use crate::imu::ImuMounting;
use crate::rig::DeviceFault;

use super::tilt::Tilt;

/// A stage of commissioning, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Enabling the drives (they hold where they are) and taking the present positions as
    /// provisional zeros.
    Enable,
    /// Paying every cable out by `release_cm`, then reading the rest currents with every cable
    /// slack.
    Release,
    /// Pulling both cables of each pair in together until each reports the contact load.
    TakeUp,
    /// Balancing each pair to the pretension at rest.
    Tension,
    /// Reading the IMU's tilt at the balanced pose.
    Tilt,
    /// Finished: the zeros are in use.
    Done,
}

impl Stage {
    /// The stage's name (`take_up`, …).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Enable => "enable",
            Self::Release => "release",
            Self::TakeUp => "take_up",
            Self::Tension => "tension",
            Self::Tilt => "tilt",
            Self::Done => "done",
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where commissioning is, after a step.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CommissionProgress {
    /// The stage.
    pub stage: Stage,
    /// What it does now, in words.
    pub detail: String,
    /// How much of the whole is done, 0–1 (an estimate: how much slack there is is not known
    /// before it is taken up).
    pub fraction: f64,
    /// Time since the drives were enabled, s (the sum of the steps' periods).
    pub elapsed_s: f64,
    /// The cable targets from the power-up positions, cm (negative: pulled in).
    pub cables_cm: [f64; 4],
    /// The drives' latest currents, A.
    pub currents_a: [Option<f64>; 4],
    /// The latest loads above the rest currents, A (0 before the rest currents are read).
    pub loads_a: [f64; 4],
    /// The cables found tight.
    pub tight: [bool; 4],
    /// Balancing moves so far.
    pub moves: u32,
    /// The tilt, once measured.
    pub tilt: Option<Tilt>,
}

/// What commissioning found, and what it put in place on the rig.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CommissionResult {
    /// The spools' new zeros, motor turns (cables 1–4): the motor positions at the balanced,
    /// pretensioned straight pose. In use on the rig; [`super::save_commissioning`] stores
    /// them in the configuration file.
    pub zeros: [f64; 4],
    /// The zeros in use before, motor turns.
    pub previous_zeros: [f64; 4],
    /// How far each cable was pulled in from its power-up position until it first reported
    /// the contact load, cm (about the slack it had; negative: it was tight at power-up).
    pub slack_cm: [f64; 4],
    /// How far each cable was pulled in from its power-up position to the balanced pose, cm.
    pub take_up_cm: [f64; 4],
    /// The rest currents read with every cable slack, A.
    pub rest_currents_a: [f64; 4],
    /// Each cable's load at the balanced pose, A above its rest current.
    pub loads_a: [f64; 4],
    /// The pretension aimed at, A.
    pub pretension_a: f64,
    /// Balancing moves taken.
    pub moves: u32,
    /// The end disk's tilt measured by the IMU at the balanced pose, with the mounting in use
    /// before (`None` if the tilt was not checked).
    pub tilt: Option<Tilt>,
    /// The IMU's misalignment: the tilt the balanced (straight by tension) pose showed,
    /// attributed to the mounting, deg.
    pub imu_misalignment_deg: Option<f64>,
    /// The IMU mounting in use now (corrected, if `mounting_corrected`).
    pub mounting: Option<ImuMounting>,
    /// Whether the misalignment was applied as a mounting correction.
    pub mounting_corrected: bool,
    /// How to align the IMU's heading on the device (not observable from gravity).
    pub alignment_advice: String,
    /// Time from the enable to the end, s.
    pub duration_s: f64,
}

/// A step's outcome.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum CommissionStatus {
    /// Call [`Commissioning::step`](super::Commissioning::step) again after the period.
    InProgress(CommissionProgress),
    /// Finished: the zeros (and the mounting correction) are in use on the rig.
    Done(CommissionResult),
}

/// Why commissioning stopped. Whatever it is, every drive was stopped (the rig e-stopped: every
/// drive disabled) and the zeros in use before were put back before the error was returned.
#[derive(Debug, thiserror::Error)]
pub enum CommissionError {
    /// A cable reached `max_take_up_cm` without reporting the contact load.
    #[error(
        "cable {cable} never tightened: pulled in {pulled_cm:.2} cm past its released position \
         (max_take_up_cm {limit_cm}) with a load of {load_a:.3} A, below contact_a {contact_a} A: \
         is it hooked, on its spool, routed? (every drive stopped)"
    )]
    NeverTightens {
        /// The cable, 1–4.
        cable: usize,
        /// How far it was pulled in past its released position, cm.
        pulled_cm: f64,
        /// The configured most, cm.
        limit_cm: f64,
        /// Its load then, A.
        load_a: f64,
        /// The contact load, A.
        contact_a: f64,
    },
    /// A drive's current beyond `current_limit_a`.
    #[error(
        "cable {cable}: current {current_a:.3} A beyond the commissioning limit {limit_a} A \
         (every drive stopped)"
    )]
    OverCurrent {
        /// The cable, 1–4.
        cable: usize,
        /// The current read, A.
        current_a: f64,
        /// The limit, A.
        limit_a: f64,
    },
    /// The end disk tilts beyond `tilt_tolerance_deg` at the balanced pose.
    #[error(
        "the robot is not straight at the balanced pose: the IMU tilts {:.2}° (roll {:.2}°, \
         pitch {:.2}°), beyond the tolerance {tolerance_deg}°: check the cables' routing and \
         the IMU's mounting (every drive stopped)",
        tilt.tilt_deg,
        tilt.roll_deg,
        tilt.pitch_deg
    )]
    Tilt {
        /// The tilt.
        tilt: Tilt,
        /// The tolerance, deg.
        tolerance_deg: f64,
    },
    /// A pair not balanced within `max_moves`.
    #[error(
        "pair {pair} did not balance in {moves} moves: loads {load_a:.3} A and {load_b:.3} A, \
         pretension {pretension_a} A (every drive stopped)"
    )]
    Unbalanced {
        /// The pair, e.g. `1-3`.
        pair: String,
        /// Moves taken.
        moves: u32,
        /// Its first cable's load, A.
        load_a: f64,
        /// Its second cable's load, A.
        load_b: f64,
        /// The pretension, A.
        pretension_a: f64,
    },
    /// A drive that reports no current (CiA 402 without 0x6077 and 0x6078, or without a rated
    /// current 0x6075: configure `cia402.rated_current_ma`).
    #[error(
        "cable {cable} ({device}) reports no current: commissioning needs it (every drive stopped)"
    )]
    NoCurrent {
        /// The cable, 1–4.
        cable: usize,
        /// Its drive.
        device: String,
    },
    /// Too few IMU readings at the balanced pose.
    #[error(
        "{samples} IMU readings in {window_s} s at the balanced pose: is the MTi's output on \
         (Acceleration or Quaternion)? Set commission.check_tilt = false for a rig without an \
         IMU (every drive stopped)"
    )]
    NoImu {
        /// Readings taken.
        samples: usize,
        /// The window, s.
        window_s: f64,
    },
    /// A device fault the rig reported (it stopped every drive itself).
    #[error("device fault: {}: {} (every drive stopped)", .0.device, .0.detail)]
    Fault(DeviceFault),
    /// The rig refused a command or failed.
    #[error("rig: {0} (every drive stopped)")]
    Rig(#[from] crate::error::RigError),
    /// A rig that cannot be commissioned (no spools: the pure simulation).
    #[error("cannot commission this rig: {0}")]
    Unsupported(String),
    /// [`Commissioning::cancel`](super::Commissioning::cancel).
    #[error("commissioning cancelled (every drive stopped)")]
    Cancelled,
    /// A step after the end.
    #[error("commissioning has ended: start a new one")]
    Ended,
}

impl CommissionError {
    /// A stable name of the error's kind (`never_tightens`, `over_current`, `tilt`,
    /// `unbalanced`, `no_current`, `no_imu`, `fault`, `rig`, `unsupported`, `cancelled`,
    /// `ended`).
    #[must_use]
    pub fn code(&self) -> &'static str {
        match self {
            Self::NeverTightens { .. } => "never_tightens",
            Self::OverCurrent { .. } => "over_current",
            Self::Tilt { .. } => "tilt",
            Self::Unbalanced { .. } => "unbalanced",
            Self::NoCurrent { .. } => "no_current",
            Self::NoImu { .. } => "no_imu",
            Self::Fault(_) => "fault",
            Self::Rig(_) => "rig",
            Self::Unsupported(_) => "unsupported",
            Self::Cancelled => "cancelled",
            Self::Ended => "ended",
        }
    }

    /// The error as the bridge forwards it.
    #[must_use]
    pub fn report(&self) -> CommissionAbort {
        CommissionAbort {
            code: self.code(),
            message: self.to_string(),
        }
    }
}

/// A [`CommissionError`] as JSON: its code and its message.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct CommissionAbort {
    /// [`CommissionError::code`].
    pub code: &'static str,
    /// The message.
    pub message: String,
}
