//! Reference trajectories (paper eqs 30–33, read as in `PAPER.md`) and custom waypoints, sampled
//! at a period into the references `(s_d, h_d)` the controller tracks.
//!
//! Each task is a joint-space path `Θ_d(t)`; the reference state is `s_d = [p(Θ_d), Θ_d]` with
//! `p` the tip position, and the reference control `h_d = Θ̇_d` is the central difference of the
//! sampled path with `α` unwrapped (one-sided at the ends).

use core::f64::consts::{FRAC_PI_3, FRAC_PI_4, FRAC_PI_6, PI, TAU};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::error::CoreError;
use crate::kinematics::{
    JointState, RobotGeometry, inverse_kinematics, tip_position, unwrap_angle,
};

/// Bending angle of the paper's set-point, rad (simulation 1: `θ = 5π/6`).
pub const SETPOINT_THETA: f64 = 5.0 * PI / 6.0;
/// Bending-plane angle of the paper's set-point, rad (simulation 1: `α = π/3`).
pub const SETPOINT_ALPHA: f64 = FRAC_PI_3;

/// Most samples a trajectory may have (a guard against absurd durations over tiny periods).
pub const MAX_SAMPLES: usize = 1_000_000;

/// One reference sample: the state `s_d = [x, y, z, θ, α]` (cm, cm, cm, rad, rad) and the
/// control `h_d = [θ̇, α̇]` (rad/s) at one time step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Reference state `s_d`.
    pub state: [f64; 5],
    /// Reference control `h_d`.
    pub control: [f64; 2],
}

/// A task: what the tip should follow.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
#[non_exhaustive]
pub enum Task {
    /// Simulation 1: hold `θ = 5π/6, α = π/3`, i.e. the tip at (10.69, 18.52, 5.73) cm.
    Setpoint,
    /// Simulation 2, eq 30: `θ = π/2`, `α = t`, `t ∈ [0, 2π]`.
    Circle,
    /// Task 1, eq 31: `θ = π/6 + 2t/3` on `(0, π]`, `3π/2 − 2t/3` on `(π, 2π]`, `α = t`.
    Cardioid,
    /// Task 2, eq 32: `θ = 0.45·|sin t|` on `[π/4, 3π/4] ∪ [5π/4, 7π/4]`, `0.45·|cos t|`
    /// elsewhere, `α = t`.
    Polyline,
    /// Task 3, eq 33: `θ = t/4 + π/3`, `α = 2t`.
    Spiral,
    /// Straight segments in joint space through tip positions (cm), reached one after another,
    /// each segment taking `segment_time` seconds.
    Waypoints {
        /// Tip positions `[x, y, z]`, cm; each is mapped to joint space by inverse kinematics.
        points: Vec<[f64; 3]>,
        /// Time per segment, s.
        segment_time: f64,
    },
}

impl Task {
    /// The built-in tasks, in the paper's order.
    pub const BUILT_IN: [Task; 5] = [
        Task::Setpoint,
        Task::Circle,
        Task::Cardioid,
        Task::Polyline,
        Task::Spiral,
    ];

    /// The task's short name, as used on the command line and in URLs.
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Task::Setpoint => "setpoint",
            Task::Circle => "circle",
            Task::Cardioid => "cardioid",
            Task::Polyline => "polyline",
            Task::Spiral => "spiral",
            Task::Waypoints { .. } => "waypoints",
        }
    }

    /// A built-in task from its name, `None` for an unknown one.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Task> {
        Task::BUILT_IN.into_iter().find(|t| t.name() == name)
    }

    /// The sampling period the paper uses for this task, s (Table of eqs 30–33).
    #[must_use]
    pub fn paper_period(&self) -> f64 {
        match self {
            Task::Polyline => 0.02,
            Task::Spiral => 0.01,
            _ => 0.05,
        }
    }

    /// The task's natural duration, s: one period `2π` of the parameter for the paths, 8 s for
    /// the set-point (long enough to settle), and all segments for waypoints.
    #[must_use]
    pub fn natural_duration(&self) -> f64 {
        match self {
            Task::Setpoint => 8.0,
            Task::Waypoints {
                points,
                segment_time,
            } => {
                #[allow(clippy::cast_precision_loss)]
                let segments = points.len().saturating_sub(1) as f64;
                segments * segment_time
            }
            _ => TAU,
        }
    }

    /// Checks the task's own parameters.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] for too few, non-finite or unreachable waypoints or a
    /// non-positive segment time.
    pub fn validate(&self, geometry: &RobotGeometry) -> Result<(), CoreError> {
        if let Task::Waypoints {
            points,
            segment_time,
        } = self
        {
            if points.len() < 2 || points.len() > 1000 {
                #[allow(clippy::cast_precision_loss)]
                return Err(CoreError::invalid(
                    "points",
                    points.len() as f64,
                    "need between 2 and 1000 waypoints",
                ));
            }
            if !(segment_time.is_finite() && *segment_time > 0.0 && *segment_time <= 3600.0) {
                return Err(CoreError::invalid(
                    "segment_time",
                    *segment_time,
                    "must be in (0, 3600] s",
                ));
            }
            for (i, p) in points.iter().enumerate() {
                for (j, &c) in p.iter().enumerate() {
                    if !c.is_finite() || c.abs() > 10.0 * geometry.length {
                        return Err(CoreError::invalid(
                            format!("points.{i}.{j}"),
                            c,
                            "coordinates must be finite and within ten robot lengths",
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The task's joint-space path `Θ_d(t)` at time `t` (s), `α` continuous in `t`.
    fn joint_at(&self, t: f64, waypoints: &[JointState]) -> JointState {
        match self {
            Task::Setpoint => JointState::new(SETPOINT_THETA, SETPOINT_ALPHA),
            Task::Circle => JointState::new(PI / 2.0, t),
            Task::Cardioid => {
                let theta = if t <= PI {
                    FRAC_PI_6 + 2.0 * t / 3.0
                } else {
                    1.5 * PI - 2.0 * t / 3.0
                };
                JointState::new(theta, t)
            }
            Task::Polyline => {
                let phase = t.rem_euclid(PI);
                let theta = if (FRAC_PI_4..=3.0 * FRAC_PI_4).contains(&phase) {
                    0.45 * libm::sin(t).abs()
                } else {
                    0.45 * libm::cos(t).abs()
                };
                JointState::new(theta, t)
            }
            Task::Spiral => JointState::new(t / 4.0 + FRAC_PI_3, 2.0 * t),
            Task::Waypoints { segment_time, .. } => {
                let last = waypoints.len() - 1;
                let position = (t / segment_time).max(0.0);
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                let seg = (position.floor() as usize).min(last.saturating_sub(1));
                #[allow(clippy::cast_precision_loss)]
                let frac = (position - seg as f64).clamp(0.0, 1.0);
                let (a, b) = (waypoints[seg], waypoints[(seg + 1).min(last)]);
                JointState::new(
                    a.theta + frac * (b.theta - a.theta),
                    a.alpha + frac * (b.alpha - a.alpha),
                )
            }
        }
    }
}

/// A task sampled at a fixed period: the references `(s_d(k), h_d(k))` for
/// `k = 0..=steps + lookahead`.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceTrajectory {
    /// Sampling period `T`, s.
    pub period: f64,
    /// Samples at `t_k = k·T`: the run's `steps + 1`, then the lookahead.
    pub samples: Vec<Reference>,
    /// Control steps of the run.
    steps: usize,
}

impl ReferenceTrajectory {
    /// Samples `task` over `duration` seconds at `period` seconds: `⌊duration/T⌋` steps.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] for a non-positive or non-finite period or duration, more
    /// than [`MAX_SAMPLES`] samples, or a bad task.
    pub fn sample(
        task: &Task,
        geometry: &RobotGeometry,
        period: f64,
        duration: f64,
    ) -> Result<Self, CoreError> {
        Self::sample_with_lookahead(task, geometry, period, duration, 0)
    }

    /// As [`sample`](Self::sample), with `lookahead` more samples past the end of the run: the
    /// task goes on (the paths are periodic or keep their formula; a set-point and the last
    /// waypoint hold), so a controller near the end predicts the path, not a stop.
    ///
    /// # Errors
    /// As [`sample`](Self::sample), and for a lookahead over 10 000 samples.
    pub fn sample_with_lookahead(
        task: &Task,
        geometry: &RobotGeometry,
        period: f64,
        duration: f64,
        lookahead: usize,
    ) -> Result<Self, CoreError> {
        if lookahead > 10_000 {
            #[allow(clippy::cast_precision_loss)]
            return Err(CoreError::invalid(
                "lookahead",
                lookahead as f64,
                "at most 10000 samples",
            ));
        }
        geometry.validate()?;
        task.validate(geometry)?;
        if !(period.is_finite() && period > 0.0 && period <= 1.0) {
            return Err(CoreError::invalid(
                "period",
                period,
                "sampling period must be in (0, 1] s",
            ));
        }
        if !(duration.is_finite() && duration > 0.0) {
            return Err(CoreError::invalid(
                "duration",
                duration,
                "must be finite and positive",
            ));
        }
        let steps = (duration / period + 1e-9).floor();
        #[allow(clippy::cast_precision_loss)]
        if steps < 1.0 || steps >= MAX_SAMPLES as f64 {
            return Err(CoreError::invalid(
                "duration",
                duration,
                "must give between 1 and 1e6 steps at the sampling period",
            ));
        }
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let steps = steps as usize;

        let waypoints: Vec<JointState> = match task {
            Task::Waypoints { points, .. } => {
                let mut joints: Vec<JointState> = points
                    .iter()
                    .map(|p| inverse_kinematics(&Vector3::from(*p)))
                    .collect();
                for k in 1..joints.len() {
                    joints[k].alpha = unwrap_angle(joints[k - 1].alpha, joints[k].alpha);
                }
                joints
            }
            _ => Vec::new(),
        };

        let last = steps + lookahead;
        #[allow(clippy::cast_precision_loss)]
        let joints: Vec<JointState> = (0..=last)
            .map(|k| task.joint_at(k as f64 * period, &waypoints))
            .collect();
        let samples = joints
            .iter()
            .enumerate()
            .map(|(k, joint)| {
                let p = tip_position(geometry, *joint);
                let (before, after, span) = match k {
                    0 => (joints[0], joints[1.min(last)], period),
                    k if k == last => (joints[k - 1], joints[k], period),
                    k => (joints[k - 1], joints[k + 1], 2.0 * period),
                };
                let control = [
                    (after.theta - before.theta) / span,
                    (unwrap_angle(before.alpha, after.alpha) - before.alpha) / span,
                ];
                Reference {
                    state: [p.x, p.y, p.z, joint.theta, joint.alpha],
                    control,
                }
            })
            .collect();
        Ok(Self {
            period,
            samples,
            steps,
        })
    }

    /// Number of control steps of the run.
    #[must_use]
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The window of references the controller sees at step `k`.
    #[must_use]
    pub fn window(&self, k: usize) -> ReferenceWindow<'_> {
        ReferenceWindow {
            samples: &self.samples,
            start: k,
        }
    }
}

/// The references from step `start` on; past the end, the last sample is held.
#[derive(Clone, Copy, Debug)]
pub struct ReferenceWindow<'a> {
    samples: &'a [Reference],
    start: usize,
}

impl<'a> ReferenceWindow<'a> {
    /// A window over `samples` from `start`.
    ///
    /// # Errors
    /// [`CoreError::ReferenceTooShort`] if `samples` is empty.
    pub fn new(samples: &'a [Reference], start: usize) -> Result<Self, CoreError> {
        if samples.is_empty() {
            return Err(CoreError::ReferenceTooShort {
                given: 0,
                needed: 1,
            });
        }
        Ok(Self { samples, start })
    }

    /// The reference `j` steps ahead of the window's start (`j = 0` is now).
    #[must_use]
    pub fn at(&self, j: usize) -> &Reference {
        let last = self.samples.len() - 1;
        &self.samples[(self.start + j).min(last)]
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;

    fn sampled(task: &Task) -> ReferenceTrajectory {
        ReferenceTrajectory::sample(
            task,
            &RobotGeometry::default(),
            task.paper_period(),
            task.natural_duration(),
        )
        .expect("valid task")
    }

    #[test]
    fn step_counts_match_the_paper_periods() {
        assert_eq!(sampled(&Task::Spiral).steps(), 628);
        assert_eq!(sampled(&Task::Circle).steps(), 125);
        assert_eq!(sampled(&Task::Polyline).steps(), 314);
        assert_eq!(sampled(&Task::Setpoint).steps(), 160);
    }

    #[test]
    fn setpoint_is_the_paper_target() {
        let r = sampled(&Task::Setpoint);
        let s = r.samples[10].state;
        for (got, want) in s
            .iter()
            .zip([10.69, 18.52, 5.73, SETPOINT_THETA, SETPOINT_ALPHA])
        {
            assert!((got - want).abs() < 0.01);
        }
        assert_eq!(r.samples[10].control, [0.0, 0.0]);
    }

    #[test]
    fn reference_controls_are_the_path_derivatives() {
        let circle = sampled(&Task::Circle);
        for s in &circle.samples {
            assert!(s.control[0].abs() < 1e-12 && (s.control[1] - 1.0).abs() < 1e-9);
        }
        let spiral = sampled(&Task::Spiral);
        let mid = &spiral.samples[300];
        assert!((mid.control[0] - 0.25).abs() < 1e-9 && (mid.control[1] - 2.0).abs() < 1e-9);
    }

    #[test]
    fn paper_paths_are_continuous_and_peak_at_five_sixths_pi() {
        for task in [Task::Cardioid, Task::Polyline, Task::Spiral] {
            let r = sampled(&task);
            let mut peak: f64 = 0.0;
            for w in r.samples.windows(2) {
                let jump = (w[1].state[3] - w[0].state[3]).abs();
                // No path bends faster than 2/3 rad/s (the cardioid), so no sample may jump more.
                assert!(
                    jump <= 2.0 / 3.0 * r.period + 1e-12,
                    "{}: θ jumps by {jump}",
                    task.name()
                );
                peak = peak.max(w[1].state[3]);
            }
            assert!(
                peak <= SETPOINT_THETA + 1e-9,
                "{} peaks at {peak}",
                task.name()
            );
        }
        let cardioid = sampled(&Task::Cardioid);
        let peak = cardioid
            .samples
            .iter()
            .map(|s| s.state[3])
            .fold(0.0, f64::max);
        assert!((peak - SETPOINT_THETA).abs() < 0.05);
    }

    #[test]
    fn waypoints_are_reached_in_turn() {
        let g = RobotGeometry::default();
        let a = tip_position(&g, JointState::new(0.5, 3.0));
        let b = tip_position(&g, JointState::new(1.0, -3.0));
        let task = Task::Waypoints {
            points: vec![a.into(), b.into()],
            segment_time: 1.0,
        };
        let r = ReferenceTrajectory::sample(&task, &g, 0.1, 1.0).expect("valid");
        let first = r.samples[0].state;
        let last = r.samples[r.steps()].state;
        assert!((Vector3::new(first[0], first[1], first[2]) - a).norm() < 1e-9);
        assert!((Vector3::new(last[0], last[1], last[2]) - b).norm() < 1e-9);
        // α crosses ±π the short way.
        assert!((r.samples[5].control[1] - (TAU - 6.0) / 1.0).abs() < 1e-9);
    }

    #[test]
    fn bad_inputs_are_rejected() {
        let g = RobotGeometry::default();
        assert!(ReferenceTrajectory::sample(&Task::Circle, &g, -0.05, 1.0).is_err());
        assert!(ReferenceTrajectory::sample(&Task::Circle, &g, f64::NAN, 1.0).is_err());
        assert!(ReferenceTrajectory::sample(&Task::Circle, &g, 0.05, 1e9).is_err());
        let one = Task::Waypoints {
            points: vec![[0.0, 0.0, 30.0]],
            segment_time: 1.0,
        };
        assert!(ReferenceTrajectory::sample(&one, &g, 0.05, 1.0).is_err());
    }

    #[test]
    fn lookahead_continues_the_path_without_changing_the_run() {
        let g = RobotGeometry::default();
        for task in Task::BUILT_IN {
            let plain = sampled(&task);
            let ahead = ReferenceTrajectory::sample_with_lookahead(
                &task,
                &g,
                task.paper_period(),
                task.natural_duration(),
                21,
            )
            .expect("valid");
            assert_eq!(ahead.steps(), plain.steps());
            assert_eq!(ahead.samples.len(), plain.samples.len() + 21);
            // Same samples (the controls at the old end differ: central, not one-sided).
            for (a, b) in ahead.samples.iter().zip(&plain.samples[..plain.steps()]) {
                assert_eq!(a.state, b.state, "{}", task.name());
            }
            for w in ahead.samples.windows(2) {
                assert!(
                    (w[1].state[3] - w[0].state[3]).abs() <= 2.0 / 3.0 * ahead.period + 1e-12,
                    "{}",
                    task.name()
                );
            }
        }
    }

    #[test]
    fn windows_hold_the_last_sample() {
        let r = sampled(&Task::Circle);
        let w = r.window(120);
        assert_eq!(w.at(0), &r.samples[120]);
        assert_eq!(w.at(30), &r.samples[125]);
    }
}
