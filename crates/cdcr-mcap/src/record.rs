//! The neutral run record every source is turned into before it is written.

use cdcr_core::experiment::{Experiment, ExperimentConfig, Metrics, RunLog, no_clock};

use crate::ExportError;

/// A state `[x, y, z, θ, α]` (cm, cm, cm, rad, rad), as in the core.
pub type State = [f64; 5];

/// A run: what is known of it, its steps and its events.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRecord {
    /// Where it came from and how it went.
    pub info: RunInfo,
    /// The experiment's configuration, when known.
    pub config: Option<ExperimentConfig>,
    /// One sample per control step, in step order.
    pub samples: Vec<Sample>,
    /// What happened, in time order.
    pub events: Vec<RunEvent>,
}

/// What is known of a run besides its samples.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunInfo {
    /// `simulation` (the core's plant), `bridge` (a rig's run log), `core-csv`, `bridge-csv`.
    pub source: String,
    /// The bridge's run id.
    pub id: Option<i64>,
    /// Task name.
    pub task: Option<String>,
    /// Controller name.
    pub controller: Option<String>,
    /// The rig it ran on (`sim`, `plant`, `socketcan:…`; `None` for the core's simulation).
    pub rig: Option<String>,
    /// `completed`, `stopped`, `estopped`, `fault`, `aborted`, `interrupted`, `running`.
    pub status: Option<String>,
    /// Control period `T`, s.
    pub period: f64,
    /// Steps planned.
    pub steps: Option<u64>,
    /// Start, Unix s (0 when the source has no clock).
    pub started_at: f64,
    /// End, Unix s.
    pub ended_at: Option<f64>,
    /// Mean tracking error, cm.
    pub mean_error_cm: Option<f64>,
}

/// One control step.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Step index from 0.
    pub k: u64,
    /// Run time `k·T`, s.
    pub t: f64,
    /// Reference `s_d(k)`.
    pub reference: State,
    /// The state the controller was given: the measurement through the estimator.
    pub measured: State,
    /// The true state, on a simulated plant.
    pub truth: Option<State>,
    /// The core's simulation of the same configuration at this step.
    pub predicted: Option<Prediction>,
    /// The commanded joint rates `[θ̇, α̇]`, rad/s.
    pub control: [f64; 2],
    /// Cable length changes `Δl_1 … Δl_4`, cm (the encoders on a rig, the truth in simulation).
    pub cables: [f64; 4],
    /// Cable length targets, cm (rigs).
    pub cable_targets: Option<[f64; 4]>,
    /// Tracking error, cm, as the source computed it (the truth where there is one).
    pub error_cm: f64,
    /// The controller step.
    pub solver: SolverStep,
    /// The bridge loop's timing of the tick.
    pub timing: Option<LoopTiming>,
}

/// The prediction at one step: the core's simulated plant under its own controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction {
    /// The simulated true state.
    pub state: State,
    /// Its controller's joint rates, rad/s.
    pub control: [f64; 2],
    /// Its cable length changes, cm.
    pub cables: [f64; 4],
}

/// What the controller did in one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolverStep {
    /// Wall time of the step, µs.
    pub time_us: f64,
    /// Optimiser iterations.
    pub iterations: u32,
    /// Optimiser cost at its solution.
    pub cost: f64,
    /// Slack `ε` of the state bounds (the core's log).
    pub slack: Option<f64>,
    /// Whether the exact solver's fallback was applied (the core's log).
    pub fallback: Option<bool>,
}

/// The bridge loop's timing of one tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopTiming {
    /// How long after its deadline the tick began, µs.
    pub late_us: f64,
    /// The tick's work time, µs.
    pub busy_us: f64,
    /// Deadline misses of the loop so far.
    pub deadline_misses: u64,
}

/// Something that happened during a run.
#[derive(Clone, Debug, PartialEq)]
pub struct RunEvent {
    /// Run time, s from the start.
    pub t: f64,
    /// `run_started`, `run_finished`, `estop`, `fault`, `stop`, `lease`, … (the bridge's event
    /// kinds).
    pub kind: String,
    /// What it says.
    pub detail: String,
}

impl RunEvent {
    /// The `foxglove.Log` level: 4 (error) for e-stops and faults, 3 (warning) for stops and
    /// a run that did not complete, 2 (info) for the rest.
    #[must_use]
    pub fn level(&self) -> u8 {
        match self.kind.as_str() {
            "estop" | "estop_repeated" | "fault" => 4,
            "stop" | "stop_report" | "start_refused" | "shutdown" => 3,
            "run_finished" if !self.detail.starts_with("completed") => 3,
            _ => 2,
        }
    }
}

/// The samples of the core's log: measured is the estimate, truth the plant's state.
pub(crate) fn samples_of(log: &RunLog) -> Vec<Sample> {
    log.records
        .iter()
        .enumerate()
        .map(|(k, r)| Sample {
            k: k as u64,
            t: r.time,
            reference: r.reference,
            measured: r.estimate,
            truth: Some(r.state),
            predicted: None,
            control: r.control,
            cables: r.cables,
            cable_targets: None,
            error_cm: r.tracking_error(),
            solver: SolverStep {
                time_us: r.solver_time * 1e6,
                iterations: r.iterations,
                cost: r.cost,
                slack: Some(r.slack),
                fallback: Some(r.fallback),
            },
            timing: None,
        })
        .collect()
}

impl RunRecord {
    /// A run of the core's simulated plant (`cdcr run`): measured is the estimate the plant's
    /// sensors gave the controller, truth the plant's state; no prediction (the run is the
    /// simulation). `started_at`: Unix s.
    #[must_use]
    pub fn from_simulation(config: &ExperimentConfig, log: &RunLog, started_at: f64) -> Self {
        let metrics = Metrics::of(config, log);
        let samples = samples_of(log);
        let steps = config.reference().map(|r| r.steps() as u64).ok();
        let status = if steps.is_some_and(|s| s > samples.len() as u64) {
            "stopped"
        } else {
            "completed"
        };
        let end = samples.last().map_or(0.0, |s| s.t + config.period);
        let mut record = Self {
            info: RunInfo {
                source: "simulation".into(),
                id: None,
                task: Some(metrics.task.clone()),
                controller: Some(metrics.controller.clone()),
                rig: None,
                status: Some(status.into()),
                period: config.period,
                steps,
                started_at,
                ended_at: Some(started_at + end),
                mean_error_cm: Some(metrics.mean_error_cm),
            },
            config: Some(config.clone()),
            samples,
            events: Vec::new(),
        };
        record.add_start_and_end_events();
        record
    }

    /// Adds `run_started` at 0 and, if the run ended, `run_finished` at its end (its status and
    /// mean error), from [`RunInfo`].
    pub fn add_start_and_end_events(&mut self) {
        let info = &self.info;
        let mut started = format!(
            "{} with {}",
            info.task.as_deref().unwrap_or("a task"),
            info.controller.as_deref().unwrap_or("a controller")
        );
        if let Some(rig) = &info.rig {
            started.push_str(&format!(" on the {rig} rig"));
        }
        if let Some(steps) = info.steps {
            started.push_str(&format!(", {steps} steps of {} s", info.period));
        }
        self.events.insert(
            0,
            RunEvent {
                t: 0.0,
                kind: "run_started".into(),
                detail: started,
            },
        );
        if let Some(status) = info.status.as_deref().filter(|s| *s != "running") {
            let end = info.ended_at.map_or_else(
                || self.samples.last().map_or(0.0, |s| s.t),
                |e| e - info.started_at,
            );
            let mut detail = format!("{status}, {} steps", self.samples.len());
            if let Some(mean) = info.mean_error_cm {
                detail.push_str(&format!(", mean error {mean:.3} cm"));
            }
            self.events.push(RunEvent {
                t: end.max(0.0),
                kind: "run_finished".into(),
                detail,
            });
        }
        self.events.sort_by(|a, b| a.t.total_cmp(&b.t));
    }

    /// Fills every sample's [`Prediction`] from the core's simulation of `config` (the one the
    /// run was given, from the straight robot, as the page predicts a rig's run), up to the last
    /// recorded step. Returns the steps simulated.
    ///
    /// # Errors
    /// [`ExportError::Prediction`] if the core cannot run `config`.
    pub fn add_prediction(&mut self, config: &ExperimentConfig) -> Result<usize, ExportError> {
        let mut experiment = Experiment::new(config.clone())?;
        let wanted = self
            .samples
            .iter()
            .map(|s| s.k + 1)
            .max()
            .unwrap_or(0)
            .min(experiment.steps_total() as u64);
        while (experiment.steps_done() as u64) < wanted {
            experiment.step(&mut no_clock)?;
        }
        let log = experiment.log();
        for sample in &mut self.samples {
            sample.predicted = usize::try_from(sample.k)
                .ok()
                .and_then(|k| log.records.get(k))
                .map(|r| Prediction {
                    state: r.state,
                    control: r.control,
                    cables: r.cables,
                });
        }
        Ok(log.records.len())
    }
}
