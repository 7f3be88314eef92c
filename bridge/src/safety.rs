//! Server-side safety: every motion command and experiment is checked against the rig's
//! [`RigLimits`] before the control loop takes it, whatever the client checked; the operator's
//! heartbeat [`Watchdog`]; and the per-step checks of the control loop.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::kinematics::{JointState, RobotGeometry, cable_length_changes};
use cdcr_core::trajectory::ReferenceTrajectory;
use cdcr_rig::rig::{RigLimits, RigSample};

/// The heartbeat timeout used unless configured, ms.
pub const DEFAULT_HEARTBEAT_TIMEOUT_MS: u64 = 300;

/// Shortest control period accepted, s (1 kHz).
pub const MIN_PERIOD: f64 = 1e-3;

/// How far the estimated bend may stray past `[0, θ_max]` before the loop stops the rig, rad
/// (estimator noise near the straight pose gives small negative readings).
pub const THETA_TOLERANCE: f64 = 0.05;

/// How far a cable may stray past its travel limit before the loop stops the rig, cm.
pub const CABLE_TOLERANCE: f64 = 0.1;

/// A check that failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SafetyError {
    /// A quantity beyond its limit.
    #[error("{what} = {value:.4} is outside the rig's limit {limit}")]
    OutOfRange {
        /// The quantity, with its unit.
        what: String,
        /// Its value.
        value: f64,
        /// The limit, as text (`[0, 2.918]`, `±2`).
        limit: String,
    },
    /// A configuration that cannot run on this rig.
    #[error("unsupported: {0}")]
    Unsupported(String),
}

fn out_of_range(what: impl Into<String>, value: f64, limit: impl Into<String>) -> SafetyError {
    SafetyError::OutOfRange {
        what: what.into(),
        value,
        limit: limit.into(),
    }
}

/// The checks, with the rig's limits and geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyPolicy {
    /// The rig's limits.
    pub limits: RigLimits,
    /// The rig's geometry (for cable lengths).
    pub geometry: RobotGeometry,
    /// Joint rates of a jog `[θ̇, α̇]`, rad/s (capped at the rig's joint rate limits).
    pub jog_rate: [f64; 2],
}

impl SafetyPolicy {
    /// The default jog rates, rad/s: slow enough to watch, a quarter of the core's bounds.
    pub const DEFAULT_JOG_RATE: [f64; 2] = [0.5, 1.0];

    /// A policy for a rig with `limits` and `geometry` at the default jog rate.
    #[must_use]
    pub fn new(limits: RigLimits, geometry: RobotGeometry) -> Self {
        Self {
            limits,
            geometry,
            jog_rate: [
                Self::DEFAULT_JOG_RATE[0].min(limits.joint_rate_max[0]),
                Self::DEFAULT_JOG_RATE[1].min(limits.joint_rate_max[1]),
            ],
        }
    }

    fn theta_limit(&self) -> String {
        format!("[0, {:.4}] rad", self.limits.theta_max)
    }

    fn check_joint(&self, what: &str, joint: JointState) -> Result<(), SafetyError> {
        if !(joint.theta.is_finite() && (0.0..=self.limits.theta_max).contains(&joint.theta)) {
            return Err(out_of_range(
                format!("{what} theta (rad)"),
                joint.theta,
                self.theta_limit(),
            ));
        }
        if !joint.alpha.is_finite() {
            return Err(out_of_range(
                format!("{what} alpha (rad)"),
                joint.alpha,
                "finite",
            ));
        }
        for (i, l) in cable_length_changes(&self.geometry, joint)
            .into_iter()
            .enumerate()
        {
            if l.abs() > self.limits.cable_max {
                return Err(out_of_range(
                    format!("{what} cable {} length change (cm)", i + 1),
                    l,
                    format!("±{:.4} cm", self.limits.cable_max),
                ));
            }
        }
        Ok(())
    }

    /// Checks a jog target.
    ///
    /// # Errors
    /// [`SafetyError::OutOfRange`] for `θ` outside `[0, θ_max]`, a non-finite `α`, or a target
    /// whose cable lengths exceed the travel.
    pub fn check_jog(&self, theta: f64, alpha: f64) -> Result<(), SafetyError> {
        self.check_joint("jog target", JointState::new(theta, alpha))
    }

    /// The jog's control this period: towards `target` at most at the jog rates, slowing over
    /// the last `approach` seconds so the servos' lag does not overshoot. `α` goes the short way
    /// round.
    #[must_use]
    pub fn jog_control(&self, from: [f64; 2], target: [f64; 2]) -> [f64; 2] {
        const APPROACH: f64 = 0.25;
        let error = [
            target[0] - from[0],
            cdcr_core::kinematics::wrap_angle(target[1] - from[1]),
        ];
        core::array::from_fn(|i| (error[i] / APPROACH).clamp(-self.jog_rate[i], self.jog_rate[i]))
    }

    /// Checks an experiment against the rig: its period, its controller's control bounds (the
    /// controller never asks for more than the rig allows) and every sample of its reference
    /// (bend, rates, cable lengths). `reference` is the trajectory the loop will follow.
    ///
    /// # Errors
    /// [`SafetyError`] naming the first violation.
    pub fn check_experiment(
        &self,
        config: &ExperimentConfig,
        reference: &ReferenceTrajectory,
    ) -> Result<(), SafetyError> {
        if !(config.period >= MIN_PERIOD && config.period <= 1.0) {
            return Err(out_of_range(
                "period (s)",
                config.period,
                format!("[{MIN_PERIOD}, 1] s"),
            ));
        }
        let bounds = match &config.controller {
            ControllerSpec::Linear(c) => c.bounds,
            ControllerSpec::Nonlinear(c) => c.bounds,
            _ => {
                return Err(SafetyError::Unsupported(format!(
                    "controller {}",
                    config.controller.name()
                )));
            }
        };
        let names = ["theta rate (rad/s)", "alpha rate (rad/s)"];
        for i in 0..2 {
            let max = self.limits.joint_rate_max[i];
            for (value, side) in [
                (bounds.control_max[i], "max"),
                (bounds.control_min[i], "min"),
            ] {
                if value.abs() > max {
                    return Err(out_of_range(
                        format!("controller bound control_{side} {}", names[i]),
                        value,
                        format!("±{max}"),
                    ));
                }
            }
        }
        for (k, sample) in reference.samples.iter().enumerate() {
            let what = format!("reference at step {k}:");
            self.check_joint(&what, JointState::new(sample.state[3], sample.state[4]))?;
            for i in 0..2 {
                let max = self.limits.joint_rate_max[i];
                if sample.control[i].abs() > max {
                    return Err(out_of_range(
                        format!("{what} {}", names[i]),
                        sample.control[i],
                        format!("±{max}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Checks a control about to be applied.
    ///
    /// # Errors
    /// [`SafetyError::OutOfRange`] for a non-finite rate or one over the rig's limit.
    pub fn check_control(&self, control: [f64; 2]) -> Result<(), SafetyError> {
        let names = ["theta rate (rad/s)", "alpha rate (rad/s)"];
        for i in 0..2 {
            let max = self.limits.joint_rate_max[i];
            if !(control[i].is_finite() && control[i].abs() <= max) {
                return Err(out_of_range(names[i], control[i], format!("±{max}")));
            }
        }
        Ok(())
    }

    /// Checks what the rig reports: the estimated bend and the cable lengths within their
    /// limits (with [`THETA_TOLERANCE`] and [`CABLE_TOLERANCE`]).
    ///
    /// # Errors
    /// [`SafetyError::OutOfRange`] for the first quantity out of bounds.
    pub fn check_sample(&self, sample: &RigSample) -> Result<(), SafetyError> {
        let theta = sample.estimate[3];
        if !(theta.is_finite()
            && (-THETA_TOLERANCE..=self.limits.theta_max + THETA_TOLERANCE).contains(&theta))
        {
            return Err(out_of_range(
                "estimated theta (rad)",
                theta,
                self.theta_limit(),
            ));
        }
        for (i, &l) in sample.cables.iter().enumerate() {
            if !(l.is_finite() && l.abs() <= self.limits.cable_max + CABLE_TOLERANCE) {
                return Err(out_of_range(
                    format!("cable {} length change (cm)", i + 1),
                    l,
                    format!("±{:.4} cm", self.limits.cable_max),
                ));
            }
        }
        Ok(())
    }
}

/// The operator's heartbeat, shared by the connection handlers (which feed it) and the control
/// loop (which stops the rig when it runs out). Lock-free: the control loop reads two atomics.
#[derive(Debug)]
pub struct Watchdog {
    epoch: Instant,
    timeout: Duration,
    /// Deadline in ns since `epoch`; 0 when no operator is armed.
    deadline_ns: AtomicU64,
    armed: AtomicBool,
}

impl Watchdog {
    /// A disarmed watchdog with `timeout`.
    #[must_use]
    pub fn new(timeout: Duration) -> Self {
        Self {
            epoch: Instant::now(),
            timeout,
            deadline_ns: AtomicU64::new(0),
            armed: AtomicBool::new(false),
        }
    }

    /// The timeout.
    #[must_use]
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    fn nanos(&self, at: Instant) -> u64 {
        u64::try_from(at.saturating_duration_since(self.epoch).as_nanos()).unwrap_or(u64::MAX)
    }

    /// A sign of life from the operator at `now`: the deadline moves to `now + timeout`, and
    /// the watchdog is armed.
    pub fn feed(&self, now: Instant) {
        self.deadline_ns
            .store(self.nanos(now + self.timeout), Ordering::Release);
        self.armed.store(true, Ordering::Release);
    }

    /// No operator any more.
    pub fn disarm(&self) {
        self.armed.store(false, Ordering::Release);
        self.deadline_ns.store(0, Ordering::Release);
    }

    /// Whether an operator is alive at `now`: armed and fed within the timeout.
    #[must_use]
    pub fn alive(&self, now: Instant) -> bool {
        self.armed.load(Ordering::Acquire)
            && self.nanos(now) <= self.deadline_ns.load(Ordering::Acquire)
    }

    /// Whether an operator was armed and has gone silent at `now`.
    #[must_use]
    pub fn expired(&self, now: Instant) -> bool {
        self.armed.load(Ordering::Acquire)
            && self.nanos(now) > self.deadline_ns.load(Ordering::Acquire)
    }
}

#[cfg(test)]
mod tests {
    use cdcr_core::experiment::CONFIG_VERSION;
    use cdcr_core::plant::PlantConfig;
    use cdcr_core::trajectory::Task;

    use super::*;

    fn policy() -> SafetyPolicy {
        let g = RobotGeometry::default();
        SafetyPolicy::new(RigLimits::for_robot(&g, 5.0), g)
    }

    #[test]
    fn jog_targets_are_checked() {
        let p = policy();
        assert!(p.check_jog(1.0, 0.5).is_ok());
        assert!(p.check_jog(0.0, -7.0).is_ok(), "any alpha");
        assert!(p.check_jog(-0.01, 0.0).is_err());
        assert!(p.check_jog(p.limits.theta_max + 0.01, 0.0).is_err());
        assert!(p.check_jog(f64::NAN, 0.0).is_err());
        assert!(p.check_jog(1.0, f64::INFINITY).is_err());
        let mut tight = p;
        tight.limits.cable_max = 1.0;
        let err = tight.check_jog(1.0, 0.0).unwrap_err();
        assert!(err.to_string().contains("cable 1"), "{err}");
    }

    #[test]
    fn jog_control_is_bounded_and_goes_the_short_way() {
        let p = policy();
        let u = p.jog_control([0.0, 0.0], [2.0, 0.1]);
        assert_eq!(u[0], p.jog_rate[0]);
        assert!((u[1] - 0.4).abs() < 1e-12);
        let u = p.jog_control([1.0, 3.0], [1.0, -3.0]);
        assert!(
            u[1] > 0.0,
            "from 3 to −3 rad is +0.28 rad the short way: {u:?}"
        );
    }

    #[test]
    fn experiments_are_checked_against_the_rig() {
        let p = policy();
        let mut config = ExperimentConfig::paper(
            Task::Circle,
            ControllerSpec::from_name("mpc").unwrap(),
            PlantConfig::lab(),
            0,
        );
        assert_eq!(config.version, CONFIG_VERSION);
        let reference = |c: &ExperimentConfig| {
            ReferenceTrajectory::sample(&c.task, &c.geometry, c.period, c.duration).unwrap()
        };
        assert!(p.check_experiment(&config, &reference(&config)).is_ok());
        let mut slow = p;
        slow.limits.joint_rate_max = [0.5, 0.5];
        let err = slow
            .check_experiment(&config, &reference(&config))
            .unwrap_err();
        assert!(err.to_string().contains("control_max"), "{err}");
        let mut low = p;
        low.limits.theta_max = 1.0;
        let err = low
            .check_experiment(&config, &reference(&config))
            .unwrap_err();
        assert!(err.to_string().contains("theta"), "{err}");
        config.period = 5e-4;
        assert!(p.check_experiment(&config, &reference(&config)).is_err());
    }

    #[test]
    fn controls_and_samples_are_checked() {
        let p = policy();
        assert!(p.check_control([10.0, -10.0]).is_ok());
        assert!(p.check_control([10.1, 0.0]).is_err());
        assert!(p.check_control([0.0, f64::NAN]).is_err());
        let mut s = RigSample::default();
        assert!(p.check_sample(&s).is_ok());
        s.estimate[3] = -0.2;
        assert!(p.check_sample(&s).is_err());
        s.estimate[3] = 1.0;
        s.cables[2] = 99.0;
        assert!(p.check_sample(&s).is_err());
    }

    #[test]
    fn the_watchdog_runs_out() {
        let w = Watchdog::new(Duration::from_millis(300));
        let t0 = Instant::now();
        assert!(!w.alive(t0) && !w.expired(t0), "disarmed");
        w.feed(t0);
        assert!(w.alive(t0 + Duration::from_millis(299)));
        assert!(w.expired(t0 + Duration::from_millis(301)));
        w.feed(t0 + Duration::from_millis(200));
        assert!(w.alive(t0 + Duration::from_millis(450)));
        w.disarm();
        assert!(!w.alive(t0) && !w.expired(t0 + Duration::from_secs(9)));
    }
}
