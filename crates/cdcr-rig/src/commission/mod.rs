//! Commissioning a rig: tension the cables, find the spool zeros, check the IMU
//! (`cdcr-rig commission`, and the bridge's operator command).
//!
//! A robot with relative encoders does not know where its cables are at power-up: each may
//! hang slack by any amount, and each encoder reads anything. Commissioning finds, for each
//! cable, the motor position at which the robot is straight with its cables pretensioned:
//! the spool zero ([`Spool::zero`](crate::servo::Spool::zero)). It never tightens one cable
//! alone (that bends a free robot): the two cables of each antagonistic pair (1–3 and 2–4)
//! move together.
//!
//! 1. **Enable** ([`Stage::Enable`]): the drives hold where they are; their positions become
//!    provisional zeros (the cables read 0 cm there; [`Rig::zero_known`](crate::rig::Rig::zero_known)
//!    is false until the end).
//! 2. **Release** ([`Stage::Release`]): every cable is paid out by
//!    [`release_cm`](CommissionConfig::release_cm) (0.3 cm) at
//!    [`speed_cm_s`](CommissionConfig::speed_cm_s) (0.25 cm/s), then after
//!    [`settle_s`](CommissionConfig::settle_s) (0.3 s) the rest currents `I₀` are averaged over
//!    [`measure_s`](CommissionConfig::measure_s) (0.3 s), every cable slack. From then on a
//!    cable's *load* is `L = |I − I₀|` (A; which sign a drive gives a holding current does not
//!    matter).
//! 3. **Take-up** ([`Stage::TakeUp`]): both cables of each pair are pulled in together at the
//!    same speed; a cable whose load reaches [`contact_a`](CommissionConfig::contact_a)
//!    (0.05 A) twice in a row is tight and holds while its partner goes on. A cable pulled in
//!    [`max_take_up_cm`](CommissionConfig::max_take_up_cm) (3 cm) past its released position
//!    without tightening aborts ([`CommissionError::NeverTightens`]).
//! 4. **Tension** ([`Stage::Tension`]): at rest, each pair's loads `(L_a, L_b)` are driven to
//!    the pretension `P` ([`pretension_a`](CommissionConfig::pretension_a), 0.25 A) and to each
//!    other: `|P − (L_a + L_b)/2| ≤` [`pretension_tolerance_a`](CommissionConfig::pretension_tolerance_a)
//!    (0.02 A) and `|L_a − L_b| ≤` [`balance_tolerance_a`](CommissionConfig::balance_tolerance_a)
//!    (0.005 A), by moves of both cables (common mode: both in; differential: one in, the
//!    other out; [`balance`]) of at most [`max_step_cm`](CommissionConfig::max_step_cm)
//!    (0.1 cm), each followed by a rest and a measurement, at most
//!    [`max_moves`](CommissionConfig::max_moves) (40; else [`CommissionError::Unbalanced`]).
//!    A balanced pair holds no bend: its tension difference is what holds one
//!    (`r·(T_a − T_b) = EI·θ/L`), so the robot is straight by its tensions, not by its IMU.
//! 5. **Tilt** ([`Stage::Tilt`]): the IMU's acceleration is averaged at rest over
//!    [`tilt_window_s`](CommissionConfig::tilt_window_s) (2 s); its tilt against gravity (roll
//!    and pitch only: heading is not observable without a magnetometer; [`tilt`]) beyond
//!    [`tilt_tolerance_deg`](CommissionConfig::tilt_tolerance_deg) (2°) aborts
//!    ([`CommissionError::Tilt`]). Within it, the tilt is the IMU's misalignment on the end
//!    disk: it becomes the mounting correction ([`ImuMounting`](crate::imu::ImuMounting)'s
//!    `disk_from_sensor`, [`correct_mounting`](CommissionConfig::correct_mounting)); heading is
//!    aligned on the device ([`tilt::ALIGNMENT_RESET_ADVICE`]).
//! 6. **Done** ([`Stage::Done`]): the motor positions at the balanced pose are the zeros, put in
//!    use on the rig ([`Rig::set_spool_zeros`](crate::rig::Rig::set_spool_zeros) with `known`),
//!    and the corrected mounting with them; [`save_commissioning`] stores both in the rig
//!    configuration file, atomically, the previous file kept as `NAME.bak` ([`mod@file`]).
//!
//! Throughout, every drive's current beyond [`current_limit_a`](CommissionConfig::current_limit_a)
//! (1 A) aborts ([`CommissionError::OverCurrent`]), as does a device fault, a rig error, or
//! [`Commissioning::cancel`]. Every abort e-stops the rig (every drive disabled: the cables
//! relax, the robot straightens on its own) and puts the previous zeros back, before the error
//! is returned.
//!
//! [`Commissioning`] is the routine as a state machine: [`Commissioning::step`] covers one
//! control period, so the bridge's control thread keeps servicing the rig, honours an e-stop
//! between steps and forwards each step's [`CommissionProgress`] (everything here is
//! `serde::Serialize`). [`commission`] runs it to the end (the CLI).
//!
//! The thresholds are currents because that is what the drives report (SCA current; CiA 402
//! torque actual 0x6077 as the torque-producing current, or current actual 0x6078 where the
//! drive has no 0x6077). A load `L` stands for a tension `T = L·N·k_t/r`; the defaults suit the
//! simulated rig (`sim:commissioning`, [`crate::sim::cables`]: 1 A is 20 N, so the pretension
//! is 5 N) and each is documented with its unit in [`CommissionConfig`]; a rig configuration
//! carries its own ([`RigConfig::commission`](crate::select::RigConfig::commission)).

pub mod balance;
mod config;
pub mod file;
mod report;
mod routine;
mod run;
pub mod tilt;

pub use config::CommissionConfig;
pub use file::{ConfigFileError, SavedConfig, backup_path, save_commissioning};
pub use report::{
    CommissionAbort, CommissionError, CommissionProgress, CommissionResult, CommissionStatus, Stage,
};
pub use routine::{Commissioning, PAIRS};
pub use run::{commission, real_time_pace};
pub use tilt::Tilt;
