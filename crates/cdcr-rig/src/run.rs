//! The closed loop of an experiment on any [`Rig`]: the same configuration, reference and
//! controller as [`cdcr_core::experiment`], and the same step ([`Planner::plan`], then
//! [`Plan::record`]), with the rig in the plant's place.
//!
//! Each step `k` is two halves with a check between them:
//! 1. [`RigRun::observe`]: the rig's sample becomes the planner's input (step, estimate);
//! 2. a [`Planner`] plans the control (here, or on another thread: the bridge plans on one of
//!    its own, so that a slow controller never holds up its control loop);
//! 3. the caller's guard checks the plan (the bridge's safety policy);
//! 4. [`RigRun::apply`]: the control goes to the rig and the step is recorded.
//!
//! [`RigRun::step`] does all four in one call with a local planner and lets one period pass
//! (`pace`: a lockstep simulation advances its devices; a real rig's caller waits for the next
//! deadline). The bridge calls the halves itself; both run this code. Before step 0 the rig
//! rests, still, for the plant configuration's `rest_time`, so the estimator has the straight
//! robot's IMU samples (as the simulated plant's host does).

use cdcr_core::CoreError;
use cdcr_core::experiment::{ExperimentConfig, Metrics, Plan, Planner, RunLog, StepRecord};
use cdcr_core::model::STATE_DIM;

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
    /// The guard refused the plan: nothing was sent.
    #[error("refused at step {k}: {reason}")]
    Refused {
        /// The step.
        k: usize,
        /// Why.
        reason: String,
    },
    /// The plan is not for the step the run is at.
    #[error("a plan for step {plan} at step {expected}")]
    WrongStep {
        /// The plan's step.
        plan: usize,
        /// The run's.
        expected: usize,
    },
}

/// What the planner needs for the next step, and the rig's sample it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// The step.
    pub k: usize,
    /// The rig's sample at the step.
    pub sample: RigSample,
}

impl Observation {
    /// The estimate the controller is given.
    #[must_use]
    pub fn estimate(&self) -> &[f64; STATE_DIM] {
        &self.sample.estimate
    }
}

/// An experiment being run on a rig, one step at a time.
pub struct RigRun {
    config: ExperimentConfig,
    steps: usize,
    log: RunLog,
    last: Option<RigSample>,
}

impl RigRun {
    /// Sets `config` up: validates it and counts its steps (the planner is the caller's:
    /// [`Planner::new`] with the same configuration; the reference a rig checks against its
    /// limits is [`ExperimentConfig::reference`]).
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn new(config: ExperimentConfig) -> Result<Self, CoreError> {
        let steps = config.reference()?.steps();
        Ok(Self::with_steps(config, steps))
    }

    /// Sets up `config`, validated already, whose reference has `steps` steps (the caller
    /// sampled it: [`ExperimentConfig::sample_reference`]).
    #[must_use]
    pub fn with_steps(config: ExperimentConfig, steps: usize) -> Self {
        let log = RunLog::for_run(&config, steps);
        Self {
            config,
            steps,
            log,
            last: None,
        }
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ExperimentConfig {
        &self.config
    }

    /// Steps in the whole run.
    #[must_use]
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The next step to take.
    #[must_use]
    pub fn next_step(&self) -> usize {
        self.log.records.len()
    }

    /// Whether every step has been taken.
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.next_step() >= self.steps()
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

    /// The first half of the next step: what the planner needs, from the rig's `sample`.
    /// `None` once finished.
    #[must_use]
    pub fn observe(&self, sample: RigSample) -> Option<Observation> {
        (!self.is_finished()).then(|| Observation {
            k: self.next_step(),
            sample,
        })
    }

    /// The second half: `plan` (the planner's for `observation`) goes to the rig for one
    /// period, and the step is recorded (against the true state where the rig is simulated,
    /// else the estimate).
    ///
    /// # Errors
    /// [`RunError::WrongStep`] for a plan of another step; the rig's refusal or failure.
    pub fn apply(
        &mut self,
        rig: &mut dyn Rig,
        observation: Observation,
        plan: &Plan,
    ) -> Result<&StepRecord, RunError> {
        let expected = self.next_step();
        if plan.k != expected || observation.k != expected {
            return Err(RunError::WrongStep {
                plan: plan.k,
                expected,
            });
        }
        rig.apply(plan.control, self.config.period)?;
        let sample = observation.sample;
        let state = sample.truth.unwrap_or(sample.estimate);
        self.log.records.push(plan.record(state, sample.cables));
        self.last = Some(sample);
        self.log.records.last().ok_or(RunError::WrongStep {
            plan: plan.k,
            expected,
        })
    }

    /// One whole step (nothing once finished): sample, plan with `planner`, `guard` the plan
    /// (an `Err` refuses it: nothing is sent), apply, then `pace(period)`. `clock` (s) times
    /// the controller.
    ///
    /// # Errors
    /// A controller error, the guard's refusal, or a rig fault.
    pub fn step(
        &mut self,
        rig: &mut dyn Rig,
        planner: &mut Planner,
        guard: &mut dyn FnMut(&Plan, &RigSample) -> Result<(), String>,
        clock: &mut dyn FnMut() -> f64,
        pace: &mut dyn FnMut(f64),
    ) -> Result<Option<&StepRecord>, RunError> {
        let Some(observation) = self.observe(rig.sample()?) else {
            return Ok(None);
        };
        let plan = planner.plan(observation.k, observation.estimate(), clock, None)?;
        guard(&plan, &observation.sample).map_err(|reason| RunError::Refused {
            k: observation.k,
            reason,
        })?;
        self.apply(rig, observation, &plan)?;
        pace(self.config.period);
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

/// A guard that accepts every plan (for runs without a safety policy of their own; the rig
/// still checks its limits).
pub fn accept_all(_plan: &Plan, _sample: &RigSample) -> Result<(), String> {
    Ok(())
}
