//! Experiments: one serde configuration (task, period, duration, controller, plant, seed) with a
//! stable, versioned JSON form; a runner that logs every step; and the paper's metrics.
//!
//! The runner is pure like the rest of the core: the only outside input is a clock, passed in
//! as a function, which times the controller steps. Solver time is the one quantity of a log
//! that differs from run to run; [`RunLog::digest`] and the default CSV leave it out, so the
//! same configuration gives the same digest and the same CSV bytes on every machine.

use core::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::controller::{Controller, ControllerConfig, TrackingController};
use crate::cost::{Bounds, Range};
use crate::error::CoreError;
use crate::kinematics::RobotGeometry;
use crate::model::{Horizon, STATE_DIM};
use crate::nmpc::{NmpcConfig, NonlinearController};
use crate::plant::{Plant, PlantConfig, ServoConfig, SimulatedPlant};
use crate::solver::rng::SwarmGenerator;
use crate::solver::{PsoSettings, QpMethod, QpSettings, QpsoSettings, SolverConfig, SwarmObserver};
use crate::trajectory::{ReferenceTrajectory, Task};

/// The version of the JSON form written by this code. Readers accept it and version 1, which
/// they upgrade ([`ExperimentConfig::from_json`]).
///
/// Version 2 (December 2026) is also the second generation of the defaults and presets: the
/// lab servo's 200 rpm is its output speed (20.9 cm/s of cable, not 3.49), the controls are
/// bounded by that cable speed (and a ±10 rad/s sanity box) rather than the box
/// `|θ̇| ≤ 2, |α̇| ≤ 4`, and new fields exist (`plant_seed`, `swarm_seed`,
/// `controller.horizon.reading`, `controller.bounds.cable_speed_max`,
/// `plant.servo.output_speed`, `controller.solver.fallback`). A version-1 file or link means
/// what it meant when it was written: the upgrade writes out the old defaults it relied on.
///
/// Version 3 (December 2026) changes two defaults of the solvers, for speed: the exact QP's
/// `method` is `auto` (the dense active-set method for small problems, Clarabel for large ones;
/// the same optimum to 1e-9, other last bits), and the swarms' `generator` is `lanes` (four
/// xoshiro256++ streams side by side, QPSO's jumps from an `f32` logarithm; other random
/// numbers). A version-2 form is upgraded with `method: "interior_point"` and
/// `generator: "stream"` written out, so it replays bit for bit.
pub const CONFIG_VERSION: u32 = 3;

/// Largest seed accepted: `2⁵³ − 1`, so a seed survives a round trip through JavaScript.
pub const MAX_SEED: u64 = (1 << 53) - 1;

/// Most control steps one experiment may have (a guard against freezing a browser tab).
pub const MAX_STEPS: usize = 200_000;

/// The range of the sampling period `T`, s.
pub const PERIOD: Range = Range::new(1e-4, 1.0);

/// The range of an experiment's duration, s (and at most [`MAX_STEPS`] periods).
pub const DURATION: Range = Range::new(1e-4, 3600.0);

/// The controller of an experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
#[non_exhaustive]
pub enum ControllerSpec {
    /// The paper's linear error-model MPC, its QP solved by the configured solver (exact QP,
    /// PSO or QPSO).
    Linear(ControllerConfig),
    /// QPSO on the nonlinear PCC rollout (beyond the paper).
    Nonlinear(NmpcConfig),
}

impl ControllerSpec {
    /// The names accepted by [`from_name`](Self::from_name), in the order tables list them.
    pub const NAMES: [&'static str; 4] = ["qpso-mpc", "pso-mpc", "mpc", "qpso-nmpc"];

    /// A controller at Table 1 settings from its name: `mpc`, `pso-mpc`, `qpso-mpc` or
    /// `qpso-nmpc`.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "mpc" => ControllerSpec::Linear(ControllerConfig::mpc()),
            "pso-mpc" => ControllerSpec::Linear(ControllerConfig::pso_mpc()),
            "qpso-mpc" => ControllerSpec::Linear(ControllerConfig::qpso_mpc()),
            "qpso-nmpc" => ControllerSpec::Nonlinear(NmpcConfig::default()),
            _ => return None,
        })
    }

    /// The controller's name (see [`from_name`](Self::from_name)).
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            ControllerSpec::Linear(c) => match c.solver {
                SolverConfig::Qp(_) => "mpc",
                SolverConfig::Pso(_) => "pso-mpc",
                SolverConfig::Qpso(_) => "qpso-mpc",
            },
            ControllerSpec::Nonlinear(_) => "qpso-nmpc",
        }
    }

    /// Turns the swarm's warm start on or off (no effect on the exact QP).
    pub fn set_warm_start(&mut self, on: bool) {
        match self {
            ControllerSpec::Linear(c) => match &mut c.solver {
                SolverConfig::Pso(PsoSettings { swarm, .. })
                | SolverConfig::Qpso(QpsoSettings { swarm, .. }) => swarm.warm_start = on,
                SolverConfig::Qp(QpSettings { .. }) => {}
            },
            ControllerSpec::Nonlinear(c) => c.qpso.swarm.warm_start = on,
        }
    }

    /// Checks every parameter.
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn validate(&self) -> Result<(), CoreError> {
        match self {
            ControllerSpec::Linear(c) => c.validate(),
            ControllerSpec::Nonlinear(c) => c.validate(),
        }
    }

    /// The controller's horizons.
    #[must_use]
    pub fn horizon(&self) -> Horizon {
        match self {
            ControllerSpec::Linear(c) => c.horizon,
            ControllerSpec::Nonlinear(c) => c.horizon,
        }
    }

    /// The controller for a robot of `geometry` sampled every `period` s, its swarm seeded
    /// with `seed` (an experiment passes [`ExperimentConfig::controller_seed`]).
    ///
    /// # Errors
    /// An invalid controller configuration.
    pub fn build(
        &self,
        geometry: RobotGeometry,
        period: f64,
        seed: u64,
    ) -> Result<Box<dyn TrackingController>, CoreError> {
        Ok(match self {
            ControllerSpec::Linear(c) => {
                Box::new(Controller::new(c.clone(), geometry, period, seed)?)
            }
            ControllerSpec::Nonlinear(c) => {
                Box::new(NonlinearController::new(*c, geometry, period, seed)?)
            }
        })
    }
}

/// Everything that defines an experiment. Its JSON form is stable within a
/// [`CONFIG_VERSION`]: a saved configuration replays bit for bit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Format version, [`CONFIG_VERSION`].
    #[serde(deserialize_with = "version_field")]
    pub version: u32,
    /// What the tip follows.
    pub task: Task,
    /// Sampling period `T`, s.
    pub period: f64,
    /// Duration, s; the run has `⌊duration/T⌋` control steps.
    pub duration: f64,
    /// The robot as the controller models it (the plant may differ: model mismatch).
    #[serde(default)]
    pub geometry: RobotGeometry,
    /// The controller.
    pub controller: ControllerSpec,
    /// The simulated robot.
    pub plant: PlantConfig,
    /// Seed of every random number: the swarm's, the plant's noise. The controller and the plant
    /// draw from streams derived from it, unless [`plant_seed`](Self::plant_seed) or
    /// [`swarm_seed`](Self::swarm_seed) overrides one of them.
    pub seed: u64,
    /// Seed of the plant's noise, bias and drift; `None` (the default) uses
    /// [`seed`](Self::seed). Fix it and vary [`swarm_seed`](Self::swarm_seed) to see the
    /// swarm's randomness alone. `plant_seed = s` draws exactly what `seed = s` draws.
    #[serde(default)]
    pub plant_seed: Option<u64>,
    /// Seed of the controller's swarm (PSO, QPSO; the exact QP draws nothing); `None` (the
    /// default) uses [`seed`](Self::seed).
    #[serde(default)]
    pub swarm_seed: Option<u64>,
}

impl ExperimentConfig {
    /// The paper's setting for `task` with `controller`: the task's sampling period and natural
    /// duration, Table 1 parameters, on `plant`.
    ///
    /// ```
    /// use cdcr_core::experiment::{self, ControllerSpec, ExperimentConfig};
    /// use cdcr_core::plant::PlantConfig;
    /// use cdcr_core::trajectory::Task;
    ///
    /// // Simulation 2 (eq 30, the circle) with QPSO-MPC on the ideal robot, seed 0.
    /// let qpso = ControllerSpec::from_name("qpso-mpc").unwrap();
    /// let config = ExperimentConfig::paper(Task::Circle, qpso, PlantConfig::ideal(), 0);
    /// let (log, metrics) = experiment::run(&config, &mut experiment::no_clock).unwrap();
    /// assert_eq!(log.records.len(), 125); // 2π s at T = 0.05 s
    /// // It starts straight, far from the circle, and ends on it.
    /// assert!(metrics.final_error_cm < 0.01, "{metrics:?}");
    /// // The same configuration, saved and read back, replays bit for bit.
    /// let again = ExperimentConfig::from_json(&config.to_json()).unwrap();
    /// let (replayed, _) = experiment::run(&again, &mut experiment::no_clock).unwrap();
    /// assert_eq!(replayed.digest(), log.digest());
    /// ```
    #[must_use]
    pub fn paper(task: Task, controller: ControllerSpec, plant: PlantConfig, seed: u64) -> Self {
        Self {
            version: CONFIG_VERSION,
            period: task.paper_period(),
            duration: task.natural_duration(),
            task,
            geometry: RobotGeometry::default(),
            controller,
            plant,
            seed,
            plant_seed: None,
            swarm_seed: None,
        }
    }

    /// Reads the JSON form, validating everything. A version-1 form is upgraded first: every
    /// field it left to a default that version 2 changed is written out with its version-1
    /// value (the lab servo's `motor_speed: 200`, the box `|θ̇| ≤ 2, |α̇| ≤ 4` without a
    /// cable-speed bound), so it replays as it did.
    ///
    /// # Errors
    /// [`ConfigError`] naming the problem: malformed JSON, a wrong version, an invalid value.
    ///
    /// ```
    /// use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
    /// use cdcr_core::plant::PlantConfig;
    /// use cdcr_core::trajectory::Task;
    ///
    /// let mpc = ControllerSpec::from_name("mpc").unwrap();
    /// let config = ExperimentConfig::paper(Task::Spiral, mpc, PlantConfig::lab(), 7);
    /// assert_eq!(ExperimentConfig::from_json(&config.to_json()).unwrap(), config);
    /// // A field the format does not have is refused, not ignored.
    /// let typo = config.to_json().replacen("\"seed\"", "\"sede\"", 1);
    /// assert!(ExperimentConfig::from_json(&typo).is_err());
    /// ```
    pub fn from_json(text: &str) -> Result<Self, ConfigError> {
        // The current version in one typed read: the version is one of its fields.
        let typed = serde_json::from_str::<Self>(text);
        if let Ok(config) = &typed
            && config.version == CONFIG_VERSION
        {
            config.validate().map_err(ConfigError::Invalid)?;
            return typed.map_err(|e| ConfigError::Malformed(e.to_string()));
        }
        // Another version, or not readable as the current one: which version it says.
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| ConfigError::Malformed(e.to_string()))?;
        if value.get("version").and_then(serde_json::Value::as_u64)
            == Some(u64::from(CONFIG_VERSION))
            && let Err(e) = typed
        {
            // The typed read's reason, with its line and column.
            return Err(ConfigError::Malformed(e.to_string()));
        }
        Self::from_value(value)
    }

    /// Reads the JSON form from a parsed JSON value (a message that carried a configuration
    /// inside it), validating everything, with one deserialisation of the configuration: the
    /// version is read from the value's `version` first (a version-1 form is upgraded in place,
    /// as [`from_json`](Self::from_json) does).
    ///
    /// # Errors
    /// [`ConfigError`] naming the problem: not an object, a wrong version, an invalid value.
    ///
    /// ```
    /// use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
    /// use cdcr_core::plant::PlantConfig;
    /// use cdcr_core::trajectory::Task;
    ///
    /// let mpc = ControllerSpec::from_name("mpc").unwrap();
    /// let config = ExperimentConfig::paper(Task::Circle, mpc, PlantConfig::ideal(), 1);
    /// let message: serde_json::Value =
    ///     serde_json::from_str(&format!(r#"{{"config": {}}}"#, config.to_json())).unwrap();
    /// let read = ExperimentConfig::from_value(message["config"].clone()).unwrap();
    /// assert_eq!(read, config);
    /// ```
    pub fn from_value(mut value: serde_json::Value) -> Result<Self, ConfigError> {
        use serde::Deserialize as _;
        let malformed = |e: serde_json::Error| ConfigError::Malformed(e.to_string());
        let serde_json::Value::Object(fields) = &value else {
            return Err(ConfigError::Malformed(
                "a configuration is a JSON object".into(),
            ));
        };
        let version = match fields.get("version") {
            None | Some(serde_json::Value::Null) => None,
            Some(v) => Some(u32::deserialize(v).map_err(malformed)?),
        };
        match version {
            Some(CONFIG_VERSION) => {}
            Some(1) => {
                upgrade_v1(&mut value);
                upgrade_v2(&mut value);
            }
            Some(2) => upgrade_v2(&mut value),
            found => {
                return Err(ConfigError::Version {
                    found,
                    expected: CONFIG_VERSION,
                });
            }
        }
        let config: Self = serde_json::from_value(value).map_err(malformed)?;
        config.validate().map_err(ConfigError::Invalid)?;
        Ok(config)
    }

    /// The JSON form, pretty-printed.
    #[must_use]
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks every parameter, and that the run is not absurdly long.
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn validate(&self) -> Result<(), CoreError> {
        #[cfg(feature = "counters")]
        counters::VALIDATED.fetch_add(1, core::sync::atomic::Ordering::Relaxed);
        if self.version != CONFIG_VERSION {
            return Err(CoreError::invalid(
                "version",
                f64::from(self.version),
                "unsupported configuration version",
            ));
        }
        PERIOD.check("period", self.period)?;
        DURATION.check("duration", self.duration)?;
        #[allow(clippy::cast_precision_loss)]
        if self.duration / self.period > MAX_STEPS as f64 {
            return Err(CoreError::invalid(
                "duration",
                self.duration,
                "more than 200000 control steps",
            ));
        }
        for (name, seed) in [
            ("seed", Some(self.seed)),
            ("plant_seed", self.plant_seed),
            ("swarm_seed", self.swarm_seed),
        ] {
            if let Some(seed) = seed.filter(|&s| s > MAX_SEED) {
                #[allow(clippy::cast_precision_loss)]
                return Err(CoreError::invalid(
                    name,
                    seed as f64,
                    "must be at most 2^53 - 1",
                ));
            }
        }
        self.geometry.validate().map_err(|e| e.within("geometry"))?;
        self.task
            .validate(&self.geometry)
            .map_err(|e| e.within("task"))?;
        self.controller
            .validate()
            .map_err(|e| e.within("controller"))?;
        self.plant.validate().map_err(|e| e.within("plant"))
    }

    /// Validates the configuration and builds what a run of it needs besides the plant: the
    /// sampled reference (going on past the run's end, so the last steps predict the path, not
    /// a stop) and the controller. The bridge and the rig crate run experiments on other
    /// plants with these.
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn reference_and_controller(
        &self,
    ) -> Result<(ReferenceTrajectory, Box<dyn TrackingController>), CoreError> {
        let reference = self.reference()?;
        let controller =
            self.controller
                .build(self.geometry, self.period, self.controller_seed())?;
        Ok((reference, controller))
    }

    /// Validates the configuration and samples its reference: the run's steps and the
    /// controller's look-ahead past the end (what the controller will see, and what a rig
    /// checks against its limits).
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn reference(&self) -> Result<ReferenceTrajectory, CoreError> {
        self.validate()?;
        self.sample_reference()
    }

    /// Samples the reference as [`reference`](Self::reference) does, without validating the
    /// configuration again: for one that [`from_json`](Self::from_json) or
    /// [`from_value`](Self::from_value) returned, or [`validate`](Self::validate) accepted (the
    /// bridge validates a run's configuration once, where it reads it). The sampling still
    /// checks what it needs itself (the period, the duration, the number of steps, the
    /// waypoints); an unchecked controller or plant is not looked at here.
    ///
    /// # Errors
    /// An invalid period, duration or task.
    pub fn sample_reference(&self) -> Result<ReferenceTrajectory, CoreError> {
        ReferenceTrajectory::sample_with_lookahead(
            &self.task,
            &self.geometry,
            self.period,
            self.duration,
            self.controller.horizon().prediction + 1,
        )
    }

    /// The seed of the controller's random stream, derived from
    /// [`swarm_seed`](Self::swarm_seed) or else [`seed`](Self::seed).
    #[must_use]
    pub fn controller_seed(&self) -> u64 {
        split_seed(self.swarm_seed.unwrap_or(self.seed), 1)
    }

    /// The seed of the plant's random stream, derived from [`plant_seed`](Self::plant_seed)
    /// or else [`seed`](Self::seed).
    #[must_use]
    pub fn plant_stream_seed(&self) -> u64 {
        split_seed(self.plant_seed.unwrap_or(self.seed), 2)
    }
}

/// Rewrites a version-1 configuration's JSON as version 2 with the same meaning: the fields
/// it left to defaults that changed get their version-1 values. Anything malformed is left for
/// the reader to reject.
fn upgrade_v1(value: &mut serde_json::Value) {
    use serde_json::{Value, json};
    let Value::Object(root) = value else { return };
    root.insert("version".into(), json!(2));
    if let Some(Value::Object(plant)) = root.get_mut("plant") {
        let servo = plant
            .entry("servo")
            .or_insert_with(|| serde_json::to_value(ServoConfig::lab_v1()).unwrap_or_default());
        if let Value::Object(servo) = servo {
            servo.entry("motor_speed").or_insert(json!(200.0));
            servo.entry("output_speed").or_insert(Value::Null);
        }
    }
    if let Some(Value::Object(controller)) = root.get_mut("controller") {
        let old = Bounds::box_v1();
        let bounds = controller
            .entry("bounds")
            .or_insert_with(|| serde_json::to_value(old).unwrap_or_default());
        if let Value::Object(bounds) = bounds {
            bounds
                .entry("control_min")
                .or_insert(json!(old.control_min));
            bounds
                .entry("control_max")
                .or_insert(json!(old.control_max));
            bounds.entry("cable_speed_max").or_insert(Value::Null);
        }
    }
}

/// Rewrites a version-2 configuration's JSON as version 3 with the same meaning: an exact QP
/// without a `method` gets `interior_point`, a swarm without a `generator` gets `stream` (the
/// linear controller's `solver`, the nonlinear one's `qpso`). Anything malformed is left for the
/// reader to reject.
fn upgrade_v2(value: &mut serde_json::Value) {
    use serde_json::{Value, json};
    let Value::Object(root) = value else { return };
    root.insert("version".into(), json!(3));
    let Some(Value::Object(controller)) = root.get_mut("controller") else {
        return;
    };
    let kind = controller
        .get("kind")
        .and_then(Value::as_str)
        .map(str::to_owned);
    let (solver, key, old) = match kind.as_deref() {
        Some("linear") => match controller.get_mut("solver") {
            Some(Value::Object(solver)) => {
                let key = if solver.get("kind").and_then(Value::as_str) == Some("qp") {
                    ("method", QpMethod::InteriorPoint.name())
                } else {
                    ("generator", SwarmGenerator::Stream.name())
                };
                (solver, key.0, key.1)
            }
            _ => return,
        },
        Some("nonlinear") => match controller.entry("qpso").or_insert_with(|| json!({})) {
            Value::Object(qpso) => (qpso, "generator", SwarmGenerator::Stream.name()),
            _ => return,
        },
        _ => return,
    };
    solver.entry(key).or_insert(json!(old));
}

/// The solver settings a version-1 or version-2 form left to defaults that version 3 changed,
/// set to their old values: the exact QP by interior point, the swarms' single stream (what an
/// old link's base is built with).
pub(crate) fn keep_version_2_solvers(controller: &mut ControllerSpec) {
    match controller {
        ControllerSpec::Linear(c) => match &mut c.solver {
            SolverConfig::Qp(s) => s.method = QpMethod::InteriorPoint,
            SolverConfig::Pso(s) => s.swarm.generator = SwarmGenerator::Stream,
            SolverConfig::Qpso(s) => s.swarm.generator = SwarmGenerator::Stream,
        },
        ControllerSpec::Nonlinear(c) => c.qpso.swarm.generator = SwarmGenerator::Stream,
    }
}

/// Derives independent stream seeds from one experiment seed (SplitMix64's finaliser).
fn split_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The `version` field: read like any `u32`, and counted as one deserialisation of a
/// configuration where the `counters` feature is on (every configuration has the field).
fn version_field<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    #[cfg(feature = "counters")]
    counters::DESERIALISED.fetch_add(1, core::sync::atomic::Ordering::Relaxed);
    <u32 as serde::Deserialize>::deserialize(d)
}

/// How many times an [`ExperimentConfig`] was deserialised and validated in this process
/// (feature `counters`, for tests that count: the bridge's one-parse test).
#[cfg(feature = "counters")]
pub mod counters {
    use core::sync::atomic::{AtomicUsize, Ordering};

    pub(super) static DESERIALISED: AtomicUsize = AtomicUsize::new(0);
    pub(super) static VALIDATED: AtomicUsize = AtomicUsize::new(0);

    /// Deserialisations of a configuration so far (each typed read of one, by any entry
    /// point).
    #[must_use]
    pub fn deserialised() -> usize {
        DESERIALISED.load(Ordering::Relaxed)
    }

    /// Calls of [`ExperimentConfig::validate`](super::ExperimentConfig::validate) so far.
    #[must_use]
    pub fn validated() -> usize {
        VALIDATED.load(Ordering::Relaxed)
    }
}

/// Why a configuration could not be read.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// Not JSON, or not the shape of a configuration.
    #[error("malformed configuration: {0}")]
    Malformed(String),
    /// A version this code does not read.
    #[error("unsupported configuration version {found:?}: this build reads version {expected}")]
    Version {
        /// The version found, if any.
        found: Option<u32>,
        /// The version this build reads.
        expected: u32,
    },
    /// Well-formed but invalid.
    #[error("invalid configuration: {0}")]
    Invalid(#[from] CoreError),
}

/// One logged control step: the state at `t_k = k·T` and what the controller did about it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Time `t_k`, s.
    pub time: f64,
    /// Reference state `s_d(k)`.
    pub reference: [f64; STATE_DIM],
    /// True state `s(k)`.
    pub state: [f64; STATE_DIM],
    /// The estimate the controller was given.
    pub estimate: [f64; STATE_DIM],
    /// Control applied over `[t_k, t_{k+1})`, rad/s.
    pub control: [f64; 2],
    /// True cable length changes `Δl_i`, cm.
    pub cables: [f64; 4],
    /// The optimiser's cost at its solution.
    pub cost: f64,
    /// The slack `ε` of the state bounds at the solution.
    pub slack: f64,
    /// Optimiser iterations.
    pub iterations: u32,
    /// Whether the exact solver failed this step and its fallback was applied
    /// ([`crate::solver::QpFallback`]).
    #[serde(default)]
    pub fallback: bool,
    /// Wall time of the controller step, s (measured; not deterministic).
    pub solver_time: f64,
}

impl StepRecord {
    /// The record's vectors in CSV column order: reference, state, estimate, control, cables.
    pub fn vectors(&self) -> impl Iterator<Item = &f64> {
        self.reference
            .iter()
            .chain(&self.state)
            .chain(&self.estimate)
            .chain(&self.control)
            .chain(&self.cables)
    }

    /// Euclidean distance from the tip to the reference position, cm (the paper's error).
    #[must_use]
    pub fn tracking_error(&self) -> f64 {
        tracking_error(&self.state, &self.reference)
    }
}

/// The paper's tracking error: the Euclidean distance between the tip positions of `state`
/// and `reference` (`[x, y, z, θ, α]`), cm.
#[must_use]
pub fn tracking_error(state: &[f64; STATE_DIM], reference: &[f64; STATE_DIM]) -> f64 {
    let d = [
        state[0] - reference[0],
        state[1] - reference[1],
        state[2] - reference[2],
    ];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// The log of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunLog {
    /// Sampling period, s.
    pub period: f64,
    /// One record per control step.
    pub records: Vec<StepRecord>,
}

/// The CSV header (without the optional timing column).
pub const CSV_HEADER: &str = "step,time_s,ref_x_cm,ref_y_cm,ref_z_cm,ref_theta_rad,ref_alpha_rad,\
x_cm,y_cm,z_cm,theta_rad,alpha_rad,est_x_cm,est_y_cm,est_z_cm,est_theta_rad,est_alpha_rad,\
theta_dot_rad_s,alpha_dot_rad_s,dl1_cm,dl2_cm,dl3_cm,dl4_cm,error_cm,cost,slack,iterations,fallback";

impl RunLog {
    /// An empty log for a run of `config` with room for `steps` records.
    #[must_use]
    pub fn for_run(config: &ExperimentConfig, steps: usize) -> Self {
        Self {
            period: config.period,
            records: Vec::with_capacity(steps),
        }
    }

    /// The log as CSV, one row per step, numbers in Rust's shortest round-trip form. With
    /// `timing`, a last column `solver_time_us` (which differs between runs).
    #[must_use]
    pub fn to_csv(&self, timing: bool) -> String {
        let mut out = String::with_capacity(400 * (self.records.len() + 1));
        out.push_str(CSV_HEADER);
        out.push_str(if timing { ",solver_time_us\n" } else { "\n" });
        for (k, r) in self.records.iter().enumerate() {
            let _ = write!(out, "{k},{}", r.time);
            for v in r.vectors() {
                let _ = write!(out, ",{v}");
            }
            let _ = write!(
                out,
                ",{},{},{},{},{}",
                r.tracking_error(),
                r.cost,
                r.slack,
                r.iterations,
                u8::from(r.fallback)
            );
            if timing {
                let _ = write!(out, ",{}", r.solver_time * 1e6);
            }
            out.push('\n');
        }
        out
    }

    /// A 64-bit FNV-1a digest of every deterministic number of the log (all but solver time),
    /// bit for bit: equal digests mean the same run.
    #[must_use]
    pub fn digest(&self) -> u64 {
        let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
        let mut feed = |bits: u64| {
            for byte in bits.to_le_bytes() {
                hash ^= u64::from(byte);
                hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        feed(self.period.to_bits());
        for r in &self.records {
            feed(r.time.to_bits());
            for v in r.vectors() {
                feed(v.to_bits());
            }
            feed(r.cost.to_bits());
            feed(r.slack.to_bits());
            feed(u64::from(r.iterations));
            // Only a fallback step feeds a mark, so a run without one keeps the digest it had
            // before fallbacks existed (old links replay to their old digest).
            if r.fallback {
                feed(0xfa11_bac4);
            }
        }
        hash
    }
}

/// The metrics of a run (times in s, distances in cm).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// The controller's name.
    pub controller: String,
    /// The task's name.
    pub task: String,
    /// Control steps.
    pub steps: usize,
    /// Mean Euclidean tracking error over the whole run, approach included (the paper's
    /// measure), cm.
    pub mean_error_cm: f64,
    /// Standard deviation of the tracking error, cm.
    pub std_error_cm: f64,
    /// Largest tracking error, cm.
    pub max_error_cm: f64,
    /// Tracking error at the last step, cm.
    pub final_error_cm: f64,
    /// Largest tracking error from 4 s on (`null` for shorter runs), cm.
    pub steady_error_cm: Option<f64>,
    /// Response time, relative: the earliest time after which the error stays within 5 % of
    /// its initial value for the rest of the run (`null` if it never settles), s. On a plant
    /// with an error floor near that 5 % (the lab plant) it measures the noise, not the
    /// approach; see [`response_time_band_s`](Self::response_time_band_s).
    pub response_time_s: Option<f64>,
    /// Response time, absolute: the earliest time after which the error stays within
    /// [`RESPONSE_BAND_CM`] for the rest of the run (`null` if it never does), s. The paper's
    /// "response time" (the time the tip takes to reach the path and stay on it) read with a
    /// fixed band.
    #[serde(default)]
    pub response_time_band_s: Option<f64>,
    /// Set-point only: how far the tip passes the target along the start→target line, as a
    /// percentage of that distance, %.
    pub overshoot_percent: Option<f64>,
    /// Median controller-step time, µs.
    pub solver_time_median_us: f64,
    /// 99th-percentile controller-step time, µs.
    pub solver_time_p99_us: f64,
    /// Largest slack `ε` any step needed (0 when the state bounds never bind).
    pub max_slack: f64,
    /// Steps at which the exact solver failed and its fallback was applied (always 0 for the
    /// swarms).
    #[serde(default)]
    pub fallbacks: usize,
    /// The log's digest, in hexadecimal (see [`RunLog::digest`]).
    pub digest: String,
}

/// The band of [`Metrics::response_time_band_s`], cm: the tip is "on the path" within 2 cm.
/// About a tenth of the circle's 22 cm initial error, and twice the `lab` plant's error floor
/// on it (after 3 s: 1.0 cm mean, 1.3 cm largest, seeds 0–9), so it times the approach and not
/// the noise: 1.55–1.85 s on `lab` for every seed, where a 1 cm band is left and re-entered
/// until the end (4 of 10 seeds never settle) and the relative 5 % (1.1 cm) settles at
/// 5.1 ± 1.2 s. `docs/reproduction.md`, "Response time".
pub const RESPONSE_BAND_CM: f64 = 2.0;

/// The time from which `errors` stays within `band`, or `None`.
fn settling_time(errors: &[f64], band: f64, period: f64) -> Option<f64> {
    let last_outside = errors.iter().rposition(|&e| e > band);
    #[allow(clippy::cast_precision_loss)]
    match last_outside {
        None => Some(0.0),
        Some(k) if k + 1 < errors.len() => Some((k + 1) as f64 * period),
        Some(_) => None,
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss
    )]
    let index = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[index.min(sorted.len() - 1)]
}

impl Metrics {
    /// The metrics as pretty-printed JSON.
    #[must_use]
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The metrics of `log`, a run of `config`.
    #[must_use]
    pub fn of(config: &ExperimentConfig, log: &RunLog) -> Self {
        let errors: Vec<f64> = log.records.iter().map(StepRecord::tracking_error).collect();
        #[allow(clippy::cast_precision_loss)]
        let n = errors.len().max(1) as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let variance = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let max = errors.iter().copied().fold(0.0, f64::max);
        let initial = errors.first().copied().unwrap_or(0.0);
        let steady_from = (4.0 / log.period - 1e-9).ceil();
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let steady_from = steady_from as usize;
        let steady = (steady_from < errors.len())
            .then(|| errors[steady_from..].iter().copied().fold(0.0, f64::max));
        let overshoot = matches!(config.task, Task::Setpoint).then(|| {
            let (start, target) = log
                .records
                .first()
                .map_or(([0.0; STATE_DIM], [0.0; STATE_DIM]), |r| {
                    (r.state, r.reference)
                });
            let line = [
                target[0] - start[0],
                target[1] - start[1],
                target[2] - start[2],
            ];
            let length = (line[0] * line[0] + line[1] * line[1] + line[2] * line[2])
                .sqrt()
                .max(1e-12);
            let beyond = log
                .records
                .iter()
                .map(|r| {
                    let along = ((r.state[0] - start[0]) * line[0]
                        + (r.state[1] - start[1]) * line[1]
                        + (r.state[2] - start[2]) * line[2])
                        / length;
                    along - length
                })
                .fold(0.0, f64::max);
            100.0 * beyond / length
        });
        let mut times: Vec<f64> = log.records.iter().map(|r| r.solver_time * 1e6).collect();
        times.sort_by(f64::total_cmp);
        Self {
            controller: config.controller.name().to_owned(),
            task: config.task.name().to_owned(),
            steps: log.records.len(),
            mean_error_cm: mean,
            std_error_cm: variance.sqrt(),
            max_error_cm: max,
            final_error_cm: errors.last().copied().unwrap_or(0.0),
            steady_error_cm: steady,
            response_time_s: settling_time(&errors, 0.05 * initial, log.period),
            response_time_band_s: settling_time(&errors, RESPONSE_BAND_CM, log.period),
            overshoot_percent: overshoot,
            solver_time_median_us: percentile(&times, 0.5),
            solver_time_p99_us: percentile(&times, 0.99),
            max_slack: log.records.iter().map(|r| r.slack).fold(0.0, f64::max),
            fallbacks: log.records.iter().filter(|r| r.fallback).count(),
            digest: format!("{:016x}", log.digest()),
        }
    }
}

/// The controller side of one control step, shared by every loop that runs an experiment (the
/// core's [`Experiment`] on the simulated plant, the rig crate's loop on a real or simulated
/// rig, the bridge, which plans on a thread of its own): the sampled reference and the
/// controller, turning the estimate at step `k` into a [`Plan`].
pub struct Planner {
    reference: ReferenceTrajectory,
    controller: Box<dyn TrackingController>,
    period: f64,
}

impl core::fmt::Debug for Planner {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Planner")
            .field("steps", &self.reference.steps())
            .field("period", &self.period)
            .finish_non_exhaustive()
    }
}

impl Planner {
    /// Validates `config` and builds its reference and controller
    /// ([`ExperimentConfig::reference_and_controller`]).
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn new(config: &ExperimentConfig) -> Result<Self, CoreError> {
        let (reference, controller) = config.reference_and_controller()?;
        Ok(Self {
            reference,
            controller,
            period: config.period,
        })
    }

    /// Builds `config`'s controller around `reference`, already sampled from it
    /// ([`ExperimentConfig::sample_reference`]), without validating the configuration again:
    /// for one validated where it was read. The controller checks its own settings.
    ///
    /// # Errors
    /// An invalid controller setting.
    pub fn with_reference(
        config: &ExperimentConfig,
        reference: ReferenceTrajectory,
    ) -> Result<Self, CoreError> {
        let controller =
            config
                .controller
                .build(config.geometry, config.period, config.controller_seed())?;
        Ok(Self {
            reference,
            controller,
            period: config.period,
        })
    }

    /// The sampled reference.
    #[must_use]
    pub fn reference(&self) -> &ReferenceTrajectory {
        &self.reference
    }

    /// Steps in the whole run.
    #[must_use]
    pub fn steps(&self) -> usize {
        self.reference.steps()
    }

    /// The control for step `k` from `estimate` (`[x, y, z, θ, α]`), the controller timed by
    /// `clock` (s), with `observer` watching the step's swarm if given.
    ///
    /// # Errors
    /// The controller's error.
    pub fn plan(
        &mut self,
        k: usize,
        estimate: &[f64; STATE_DIM],
        clock: &mut dyn FnMut() -> f64,
        observer: Option<&mut dyn SwarmObserver>,
    ) -> Result<Plan, CoreError> {
        let window = self.reference.window(k);
        let started = clock();
        let step = match observer {
            Some(observer) => self.controller.step_observed(estimate, &window, observer)?,
            None => self.controller.step(estimate, &window)?,
        };
        let solver_time = (clock() - started).max(0.0);
        #[allow(clippy::cast_precision_loss)]
        let time = k as f64 * self.period;
        Ok(Plan {
            k,
            time,
            reference: window.at(0).state,
            estimate: *estimate,
            control: step.control,
            cost: step.solution.cost,
            slack: step.solution.slack,
            iterations: step.solution.iterations,
            fallback: step.solution.fallback,
            solver_time,
        })
    }
}

/// One planned control step: what the controller decided at step `k`, before it is applied.
/// Plain data, so it can cross threads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plan {
    /// The step.
    pub k: usize,
    /// Time `t_k = k·T`, s.
    pub time: f64,
    /// Reference state `s_d(k)`.
    pub reference: [f64; STATE_DIM],
    /// The estimate the controller was given.
    pub estimate: [f64; STATE_DIM],
    /// The control `h(k) = [θ̇, α̇]`, rad/s.
    pub control: [f64; 2],
    /// The optimiser's cost at its solution.
    pub cost: f64,
    /// The slack `ε` of the state bounds at the solution.
    pub slack: f64,
    /// Optimiser iterations.
    pub iterations: u32,
    /// Whether the exact solver's fallback was applied.
    pub fallback: bool,
    /// Wall time of the controller step, s.
    pub solver_time: f64,
}

impl Plan {
    /// The step's record once applied, with the state `s(k)` it was planned at (the true one
    /// where known, else the estimate) and the cable length changes then, cm.
    #[must_use]
    pub fn record(&self, state: [f64; STATE_DIM], cables: [f64; 4]) -> StepRecord {
        StepRecord {
            time: self.time,
            reference: self.reference,
            state,
            estimate: self.estimate,
            control: self.control,
            cables,
            cost: self.cost,
            slack: self.slack,
            iterations: self.iterations,
            fallback: self.fallback,
            solver_time: self.solver_time,
        }
    }
}

/// An experiment being run step by step on the simulated plant (the browser drives it one
/// period at a time; [`run`] drives it to the end).
pub struct Experiment {
    config: ExperimentConfig,
    planner: Planner,
    plant: SimulatedPlant,
    log: RunLog,
}

impl core::fmt::Debug for Experiment {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Experiment")
            .field("config", &self.config)
            .field("step", &self.log.records.len())
            .finish_non_exhaustive()
    }
}

impl Experiment {
    /// Validates `config` and sets the experiment up at `t = 0`, the robot straight.
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn new(config: ExperimentConfig) -> Result<Self, CoreError> {
        let planner = Planner::new(&config)?;
        let plant =
            SimulatedPlant::new(&config.plant, config.geometry, config.plant_stream_seed())?;
        let log = RunLog::for_run(&config, planner.steps());
        Ok(Self {
            config,
            planner,
            plant,
            log,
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
        self.planner.reference()
    }

    /// Steps taken so far.
    #[must_use]
    pub fn steps_done(&self) -> usize {
        self.log.records.len()
    }

    /// Steps in the whole run.
    #[must_use]
    pub fn steps_total(&self) -> usize {
        self.planner.steps()
    }

    /// Whether every step has been taken.
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.steps_done() >= self.steps_total()
    }

    /// The plant.
    #[must_use]
    pub fn plant(&self) -> &SimulatedPlant {
        &self.plant
    }

    /// The log so far.
    #[must_use]
    pub fn log(&self) -> &RunLog {
        &self.log
    }

    /// Takes one control step (nothing once finished); `clock` returns seconds and times the
    /// controller. Returns the step's record.
    ///
    /// # Errors
    /// The controller's error.
    pub fn step(
        &mut self,
        clock: &mut dyn FnMut() -> f64,
    ) -> Result<Option<&StepRecord>, CoreError> {
        self.step_with(clock, None)
    }

    /// As [`step`](Self::step), with `observer` watching the generations of the step's swarm
    /// (nothing for the exact QP, or once finished). The run is the same, bit for bit, watched
    /// or not: a live view of the swarm, or an inspection of any one step by replaying the same
    /// configuration up to it.
    ///
    /// # Errors
    /// The controller's error.
    pub fn step_observed(
        &mut self,
        clock: &mut dyn FnMut() -> f64,
        observer: &mut dyn SwarmObserver,
    ) -> Result<Option<&StepRecord>, CoreError> {
        self.step_with(clock, Some(observer))
    }

    /// The shared step ([`Planner::plan`], then [`Plan::record`]) with the plant in the rig's
    /// place.
    fn step_with(
        &mut self,
        clock: &mut dyn FnMut() -> f64,
        observer: Option<&mut dyn SwarmObserver>,
    ) -> Result<Option<&StepRecord>, CoreError> {
        let k = self.steps_done();
        if k >= self.steps_total() {
            return Ok(None);
        }
        let state = self.plant.state();
        let cables = self.plant.cable_lengths();
        let plan = self
            .planner
            .plan(k, &self.plant.measurement(), clock, observer)?;
        self.plant.advance(plan.control, self.config.period);
        self.log.records.push(plan.record(state, cables));
        Ok(self.log.records.last())
    }

    /// The metrics of the log so far.
    #[must_use]
    pub fn metrics(&self) -> Metrics {
        Metrics::of(&self.config, &self.log)
    }

    /// Ends the experiment, returning its log.
    #[must_use]
    pub fn into_log(self) -> RunLog {
        self.log
    }
}

/// Runs `config` to the end; `clock` returns seconds and times the controller steps.
///
/// # Errors
/// An invalid configuration, or a controller error.
pub fn run(
    config: &ExperimentConfig,
    clock: &mut dyn FnMut() -> f64,
) -> Result<(RunLog, Metrics), CoreError> {
    let mut experiment = Experiment::new(config.clone())?;
    while !experiment.is_finished() {
        experiment.step(clock)?;
    }
    let metrics = experiment.metrics();
    Ok((experiment.into_log(), metrics))
}

/// A clock that always reads zero: for runs whose timing does not matter.
pub fn no_clock() -> f64 {
    0.0
}
