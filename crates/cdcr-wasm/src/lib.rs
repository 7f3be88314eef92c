//! WebAssembly bindings of `cdcr-core`: newtypes over the core's types that pass flat numbers,
//! typed arrays and JSON strings, and turn the core's errors into `JsError`s carrying the core's
//! message. No logic lives here; everything these functions compute, the core computes.

use cdcr_core::catalog;
use cdcr_core::experiment::{ControllerSpec, Experiment, ExperimentConfig, StepRecord};
use cdcr_core::kinematics::{JointState, RobotGeometry, tip_position};
use cdcr_core::plant::PlantConfig;
use cdcr_core::share;
use cdcr_core::solver::SwarmTrace;
use cdcr_core::trajectory::Task;
use wasm_bindgen::prelude::*;

fn js(error: impl core::fmt::Display) -> JsError {
    JsError::new(&error.to_string())
}

/// Seconds from a monotonic clock (`performance.now()` in the browser), for solver timing.
fn clock() -> f64 {
    thread_local! {
        static START: web_time::Instant = web_time::Instant::now();
    }
    START.with(|start| start.elapsed().as_secs_f64())
}

/// The names of the built-in tasks, in the core's order (`Task::BUILT_IN`).
#[wasm_bindgen(js_name = taskNames)]
#[must_use]
pub fn task_names() -> Vec<String> {
    Task::BUILT_IN.iter().map(|t| t.name().to_owned()).collect()
}

/// The names of the controllers the core knows (`ControllerSpec::NAMES`).
#[wasm_bindgen(js_name = controllerNames)]
#[must_use]
pub fn controller_names() -> Vec<String> {
    ControllerSpec::NAMES
        .iter()
        .map(|&n| n.to_owned())
        .collect()
}

/// The names of the plant presets the core knows (`PlantConfig::PRESETS`).
#[wasm_bindgen(js_name = plantPresets)]
#[must_use]
pub fn plant_presets() -> Vec<String> {
    PlantConfig::PRESETS.iter().map(|&n| n.to_owned()).collect()
}

/// The name of the controller of a JSON configuration (one of [`controller_names`]).
///
/// # Errors
/// An invalid configuration.
#[wasm_bindgen(js_name = controllerOf)]
pub fn controller_of(json: &str) -> Result<String, JsError> {
    Ok(ExperimentConfig::from_json(json)
        .map_err(js)?
        .controller
        .name()
        .to_owned())
}

/// What the core offers and enforces, as JSON (`cdcr_core::catalog::Catalog`): `{tasks: [{name,
/// description, period, duration}], controllers: [{name, description, swarm, config}], plants:
/// [{name, description, config}], ranges: [{path, min, max, integer}]}`; `swarm` is the JSON
/// path of the controller's swarm settings (null for the exact QP), `config` the controller's
/// or the plant's default configuration, `path` a JSON path (`controller.weights.state.3`).
#[wasm_bindgen]
#[must_use]
pub fn catalog() -> String {
    catalog::catalog().to_json()
}

/// What a JSON configuration is, as JSON: `{task, controller, plant_preset, plant_base, swarm}`
/// (`plant_preset` null for a modified preset; `plant_base` the preset a link writes it
/// relative to; `swarm` as in [`catalog()`]).
///
/// # Errors
/// An invalid configuration.
#[wasm_bindgen(js_name = describeConfig)]
pub fn describe_config(json: &str) -> Result<String, JsError> {
    Ok(catalog::describe(&ExperimentConfig::from_json(json).map_err(js)?).to_json())
}

/// Validates a JSON configuration: the JSON `null` if it is valid, else `{path, value, reason,
/// message}`, `path` the JSON path of the first invalid value (null when the JSON itself is
/// broken), `value` that value (null if not a number), `reason` what it must satisfy,
/// `message` the core's whole message.
#[wasm_bindgen(js_name = validateConfig)]
#[must_use]
pub fn validate_config(json: &str) -> String {
    catalog::validate_json(json).map_or_else(|| "null".to_owned(), |p| p.to_json())
}

/// The configuration of the paper's setting for a task, controller and plant preset, as JSON.
///
/// # Errors
/// An unknown name.
#[wasm_bindgen(js_name = paperConfig)]
pub fn paper_config(
    task: &str,
    controller: &str,
    plant: &str,
    seed: u64,
) -> Result<String, JsError> {
    let task = Task::from_name(task).ok_or_else(|| js(format!("unknown task '{task}'")))?;
    let controller = ControllerSpec::from_name(controller)
        .ok_or_else(|| js(format!("unknown controller '{controller}'")))?;
    let plant = PlantConfig::preset(plant).ok_or_else(|| js(format!("unknown plant '{plant}'")))?;
    Ok(ExperimentConfig::paper(task, controller, plant, seed).to_json())
}

/// The URL query of a JSON configuration (see `cdcr_core::share`).
///
/// # Errors
/// An invalid configuration.
#[wasm_bindgen(js_name = configToQuery)]
pub fn config_to_query(json: &str) -> Result<String, JsError> {
    Ok(share::to_query(
        &ExperimentConfig::from_json(json).map_err(js)?,
    ))
}

/// The JSON configuration of a URL query (or whole URL), validated.
///
/// # Errors
/// A broken or hostile query, with the reason.
#[wasm_bindgen(js_name = queryToConfig)]
pub fn query_to_config(query: &str) -> Result<String, JsError> {
    Ok(share::from_query(query).map_err(js)?.to_json())
}

/// The tip position `[x, y, z]`, cm, of a joint state (eq 6).
#[wasm_bindgen(js_name = tipPosition)]
#[must_use]
pub fn tip_position_js(theta: f64, alpha: f64, length: f64) -> Vec<f64> {
    let geometry = RobotGeometry {
        length,
        ..RobotGeometry::default()
    };
    tip_position(&geometry, JointState::new(theta, alpha))
        .as_slice()
        .to_vec()
}

/// An experiment, run whole or step by step.
#[wasm_bindgen]
pub struct JsExperiment(Experiment);

#[wasm_bindgen]
impl JsExperiment {
    /// An experiment from its JSON configuration.
    ///
    /// # Errors
    /// A malformed or invalid configuration.
    #[wasm_bindgen(constructor)]
    pub fn new(json: &str) -> Result<JsExperiment, JsError> {
        let config = ExperimentConfig::from_json(json).map_err(js)?;
        Ok(Self(Experiment::new(config).map_err(js)?))
    }

    /// An experiment from its URL query (or whole URL).
    ///
    /// # Errors
    /// A broken or hostile query.
    #[wasm_bindgen(js_name = fromQuery)]
    pub fn from_query(query: &str) -> Result<JsExperiment, JsError> {
        let config = share::from_query(query).map_err(js)?;
        Ok(Self(Experiment::new(config).map_err(js)?))
    }

    /// Takes up to `count` steps; returns the number taken (fewer at the end).
    ///
    /// # Errors
    /// A controller failure.
    pub fn step(&mut self, count: u32) -> Result<u32, JsError> {
        let mut taken = 0;
        while taken < count && !self.0.is_finished() {
            self.0.step(&mut clock).map_err(js)?;
            taken += 1;
        }
        Ok(taken)
    }

    /// Takes one step (none once finished), recording the generations of its swarm: the
    /// particles of the step's optimisation for a live view. The step is the same, bit for bit,
    /// as [`step`](Self::step)'s; the trace is empty (no particles) for the exact QP.
    ///
    /// # Errors
    /// A controller failure.
    #[wasm_bindgen(js_name = stepTraced)]
    pub fn step_traced(&mut self) -> Result<JsSwarmTrace, JsError> {
        let mut trace = SwarmTrace::default();
        self.0.step_observed(&mut clock, &mut trace).map_err(js)?;
        Ok(JsSwarmTrace(trace))
    }

    /// Runs to the end; returns the metrics as JSON.
    ///
    /// # Errors
    /// A controller failure.
    pub fn run(&mut self) -> Result<String, JsError> {
        while !self.0.is_finished() {
            self.0.step(&mut clock).map_err(js)?;
        }
        Ok(self.metrics())
    }

    /// Steps taken.
    #[wasm_bindgen(getter, js_name = stepsDone)]
    #[must_use]
    pub fn steps_done(&self) -> u32 {
        u32::try_from(self.0.steps_done()).unwrap_or(u32::MAX)
    }

    /// Steps in the run.
    #[wasm_bindgen(getter, js_name = stepsTotal)]
    #[must_use]
    pub fn steps_total(&self) -> u32 {
        u32::try_from(self.0.steps_total()).unwrap_or(u32::MAX)
    }

    /// Whether the run is over.
    #[wasm_bindgen(getter)]
    #[must_use]
    pub fn finished(&self) -> bool {
        self.0.is_finished()
    }

    /// The true state `[x, y, z, θ, α]` now.
    #[must_use]
    pub fn state(&self) -> Vec<f64> {
        cdcr_core::plant::Plant::state(self.0.plant()).to_vec()
    }

    /// The true cable length changes `Δl₁..₄` now, cm.
    #[must_use]
    pub fn cables(&self) -> Vec<f64> {
        cdcr_core::plant::Plant::cable_lengths(self.0.plant()).to_vec()
    }

    /// The reference states of the whole run, flat `[x, y, z, θ, α]` per sample.
    #[wasm_bindgen(js_name = referencePath)]
    #[must_use]
    pub fn reference_path(&self) -> Vec<f64> {
        self.0
            .reference()
            .samples
            .iter()
            .flat_map(|s| s.state)
            .collect()
    }

    /// One column of the log, a number per step. Columns: `time`, `error`, `x`, `y`, `z`,
    /// `theta`, `alpha`, `ref_x` … `ref_alpha`, `est_x` … `est_alpha`, `theta_dot`,
    /// `alpha_dot`, `dl1` … `dl4`, `cost`, `slack`, `iterations`, `solver_time_us`.
    ///
    /// # Errors
    /// An unknown column name.
    pub fn column(&self, name: &str) -> Result<Vec<f64>, JsError> {
        let pick = column_picker(name).ok_or_else(|| js(format!("unknown log column '{name}'")))?;
        Ok(self.0.log().records.iter().map(pick).collect())
    }

    /// The metrics so far, as JSON.
    #[must_use]
    pub fn metrics(&self) -> String {
        self.0.metrics().to_json()
    }

    /// The digest of the log so far (hexadecimal), equal natively and in the browser.
    #[must_use]
    pub fn digest(&self) -> String {
        format!("{:016x}", self.0.log().digest())
    }

    /// The log as CSV (with the solver-time column if `timing`).
    #[wasm_bindgen(js_name = toCsv)]
    #[must_use]
    pub fn to_csv(&self, timing: bool) -> String {
        self.0.log().to_csv(timing)
    }

    /// The configuration as JSON.
    #[wasm_bindgen(js_name = configJson)]
    #[must_use]
    pub fn config_json(&self) -> String {
        self.0.config().to_json()
    }

    /// The configuration as a URL query.
    #[must_use]
    pub fn query(&self) -> String {
        share::to_query(self.0.config())
    }
}

/// The generations of one step's swarm (see `cdcr_core::solver::SwarmTrace`), as typed arrays.
#[wasm_bindgen]
pub struct JsSwarmTrace(SwarmTrace);

#[wasm_bindgen]
impl JsSwarmTrace {
    /// Dimension of the search space (`2·Md`; the first two are the first move `Δθ̇`, `Δα̇`).
    #[wasm_bindgen(getter)]
    #[must_use]
    pub fn dim(&self) -> u32 {
        u32::try_from(self.0.dim).unwrap_or(u32::MAX)
    }

    /// Particles `N` (0: no swarm).
    #[wasm_bindgen(getter)]
    #[must_use]
    pub fn particles(&self) -> u32 {
        u32::try_from(self.0.particles).unwrap_or(u32::MAX)
    }

    /// Generations recorded: the initial scatter and one per iteration.
    #[wasm_bindgen(getter)]
    #[must_use]
    pub fn generations(&self) -> u32 {
        u32::try_from(self.0.generations()).unwrap_or(u32::MAX)
    }

    /// Lower corner of the box, rad/s.
    #[must_use]
    pub fn lower(&self) -> Vec<f64> {
        self.0.lower.clone()
    }

    /// Upper corner of the box, rad/s.
    #[must_use]
    pub fn upper(&self) -> Vec<f64> {
        self.0.upper.clone()
    }

    /// Positions: coordinate `d` of particle `i` at generation `g` is at `(g·dim + d)·N + i`.
    #[must_use]
    pub fn positions(&self) -> Vec<f64> {
        self.0.positions.clone()
    }

    /// The global best after each generation, at `g·dim + d`.
    #[must_use]
    pub fn leader(&self) -> Vec<f64> {
        self.0.leader.clone()
    }

    /// The global best's cost after each generation.
    #[wasm_bindgen(js_name = leaderCost)]
    #[must_use]
    pub fn leader_cost(&self) -> Vec<f64> {
        self.0.leader_cost.clone()
    }

    /// `mbest`, the mean of the personal bests (eq 26), after each generation, at `g·dim + d`.
    #[wasm_bindgen(js_name = meanBest)]
    #[must_use]
    pub fn mean_best(&self) -> Vec<f64> {
        self.0.mean_best.clone()
    }

    /// QPSO's `η` for the move from each generation (NaN for PSO and after the last).
    #[must_use]
    pub fn eta(&self) -> Vec<f64> {
        self.0.eta.clone()
    }
}

type Picker = fn(&StepRecord) -> f64;

fn column_picker(name: &str) -> Option<Picker> {
    let pickers: [(&str, Picker); 27] = [
        ("time", |r| r.time),
        ("error", StepRecord::tracking_error),
        ("x", |r| r.state[0]),
        ("y", |r| r.state[1]),
        ("z", |r| r.state[2]),
        ("theta", |r| r.state[3]),
        ("alpha", |r| r.state[4]),
        ("ref_x", |r| r.reference[0]),
        ("ref_y", |r| r.reference[1]),
        ("ref_z", |r| r.reference[2]),
        ("ref_theta", |r| r.reference[3]),
        ("ref_alpha", |r| r.reference[4]),
        ("est_x", |r| r.estimate[0]),
        ("est_y", |r| r.estimate[1]),
        ("est_z", |r| r.estimate[2]),
        ("est_theta", |r| r.estimate[3]),
        ("est_alpha", |r| r.estimate[4]),
        ("theta_dot", |r| r.control[0]),
        ("alpha_dot", |r| r.control[1]),
        ("dl1", |r| r.cables[0]),
        ("dl2", |r| r.cables[1]),
        ("dl3", |r| r.cables[2]),
        ("dl4", |r| r.cables[3]),
        ("cost", |r| r.cost),
        ("slack", |r| r.slack),
        ("iterations", |r| f64::from(r.iterations)),
        ("solver_time_us", |r| r.solver_time * 1e6),
    ];
    pickers.iter().find(|(n, _)| *n == name).map(|(_, p)| *p)
}
