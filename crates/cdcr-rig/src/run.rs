//! An experiment on any [`Rig`]: the same configuration, reference and controller as
//! [`cdcr_core::experiment`], with the rig in the plant's place.
//!
//! Each step `k`: [`Rig::sample`] gives the estimate, the controller computes the control for
//! the reference window at `k`, [`Rig::apply`] sends it, and `pace(period)` lets one period
//! pass (a lockstep simulation advances its devices; a real rig's loop waits for the next
//! deadline). Before step 0 the rig rests, still, for the plant configuration's `rest_time`,
//! so the estimator has the straight robot's IMU samples (as the simulated plant's host does).

use cdcr_core::CoreError;
use cdcr_core::TrackingController;
use cdcr_core::experiment::{ExperimentConfig, Metrics, RunLog, StepRecord};
use cdcr_core::trajectory::ReferenceTrajectory;

use crate::error::RigError;
use crate::rig::{Rig, RigSample};

/// Why a run on a rig stopped early.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The configuration or the controller failed.
    #[error(transparent)]
    Core(#[from] CoreError),
    /// The rig failed (the caller should stop it).
    #[error(transparent)]
    Rig(#[from] RigError),
}

/// An experiment being run on a rig, one step at a time.
pub struct RigRun {
    config: ExperimentConfig,
    reference: ReferenceTrajectory,
    controller: Box<dyn TrackingController>,
    log: RunLog,
    last: Option<RigSample>,
}

impl RigRun {
    /// Sets `config` up: validates it, samples the reference, builds the controller.
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn new(config: ExperimentConfig) -> Result<Self, CoreError> {
        let (reference, controller) = config.reference_and_controller()?;
        let log = RunLog {
            period: config.period,
            records: Vec::with_capacity(reference.steps()),
        };
        Ok(Self {
            config,
            reference,
            controller,
            log,
            last: None,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ExperimentConfig {
        &self.config
    }

    /// The sampled reference.
    #[must_use]
    pub fn reference(&self) -> &ReferenceTrajectory {
        &self.reference
    }

    /// Whether every step has been taken.
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.log.records.len() >= self.reference.steps()
    }

    /// The rig's sample at the latest step.
    #[must_use]
    pub fn last_sample(&self) -> Option<&RigSample> {
        self.last.as_ref()
    }

    /// Lets the rig rest for the configuration's `rest_time`, idling period by period.
    ///
    /// # Errors
    /// A rig fault.
    pub fn rest(&mut self, rig: &mut dyn Rig, pace: &mut dyn FnMut(f64)) -> Result<(), RigError> {
        let period = self.config.period;
        let steps = libm::ceil(self.config.plant.rest_time / period - 1e-9).max(0.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        for _ in 0..steps as u64 {
            rig.idle(period)?;
            pace(period);
        }
        Ok(())
    }

    /// Takes one step (nothing once finished): sample, control, apply, then `pace(period)`.
    /// `clock` (s) times the controller. Returns the step's record.
    ///
    /// # Errors
    /// A controller error or a rig fault.
    pub fn step(
        &mut self,
        rig: &mut dyn Rig,
        clock: &mut dyn FnMut() -> f64,
        pace: &mut dyn FnMut(f64),
    ) -> Result<Option<&StepRecord>, RunError> {
        let k = self.log.records.len();
        if k >= self.reference.steps() {
            return Ok(None);
        }
        let sample = rig.sample()?;
        let window = self.reference.window(k);
        let started = clock();
        let step = self.controller.step(&sample.estimate, &window)?;
        let solver_time = (clock() - started).max(0.0);
        rig.apply(step.control, self.config.period)?;
        pace(self.config.period);
        #[allow(clippy::cast_precision_loss)]
        let time = k as f64 * self.config.period;
        self.log.records.push(StepRecord {
            time,
            reference: window.at(0).state,
            state: sample.truth.unwrap_or(sample.estimate),
            estimate: sample.estimate,
            control: step.control,
            cables: sample.cables,
            cost: step.solution.cost,
            slack: step.solution.slack,
            iterations: step.solution.iterations,
            solver_time,
        });
        self.last = Some(sample);
        Ok(self.log.records.last())
    }

    /// The log so far.
    #[must_use]
    pub fn log(&self) -> &RunLog {
        &self.log
    }

    /// The metrics of the log so far (against the true state where the rig is simulated,
    /// else against the estimate).
    #[must_use]
    pub fn metrics(&self) -> Metrics {
        Metrics::of(&self.config, &self.log)
    }
}
