//! What the core offers and enforces, for an interface to show instead of repeating it: the
//! tasks, controllers and plant presets with their defaults; the range of every bounded
//! parameter by its JSON path (the very constants validation checks); what a configuration is
//! (its task, controller and plant preset, as [`share`] names them); and
//! validation that names the JSON path of the first invalid value.
//!
//! JSON paths are the fields' names joined by dots, an array's element by its index:
//! `controller.weights.state.3`, `plant.servo.time_constant` (what `cdcr run --set` takes).

use serde::Serialize;

use crate::cost::{
    CABLE_SPEED_MAX, CONTROL_MAX, CONTROL_MIN, INCREMENT_MAX, INCREMENT_WEIGHT, Range,
    SLACK_WEIGHT, STATE_BOUND, STATE_WEIGHT,
};
use crate::error::CoreError;
use crate::experiment::{
    ConfigError, ControllerSpec, DURATION, ExperimentConfig, MAX_SEED, PERIOD,
};
use crate::model::{CONTROL_DIM, MAX_PREDICTION_HORIZON, STATE_DIM};
use crate::plant::PlantConfig;
use crate::plant::config::{BACKLASH, MISMATCH, ORIENTATION_NOISE, SERVO_SPEED, TIME_CONSTANT};
use crate::share;
use crate::solver::SolverConfig;
use crate::solver::qpso::ETA;
use crate::solver::swarm::SWARM_SIZE;
use crate::trajectory::Task;

/// A built-in task.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskEntry {
    /// Its name ([`Task::name`]).
    pub name: &'static str,
    /// One line about it.
    pub description: &'static str,
    /// The paper's sampling period for it, s.
    pub period: f64,
    /// Its natural duration, s.
    pub duration: f64,
}

/// A controller the core knows by name.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ControllerEntry {
    /// Its name ([`ControllerSpec::NAMES`]).
    pub name: &'static str,
    /// One line about it.
    pub description: &'static str,
    /// The JSON path of its swarm's settings (`controller.solver`, `controller.qpso`), `None`
    /// for the exact QP.
    pub swarm: Option<&'static str>,
    /// Its configuration at Table 1 settings (the `controller` of an experiment).
    pub config: ControllerSpec,
}

/// A plant preset.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlantEntry {
    /// Its name ([`PlantConfig::PRESETS`]).
    pub name: &'static str,
    /// One line about it.
    pub description: &'static str,
    /// Its configuration (the `plant` of an experiment).
    pub config: PlantConfig,
}

/// The range validation enforces on the parameter at a JSON path.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FieldRange {
    /// The parameter's JSON path.
    pub path: String,
    /// Smallest value accepted.
    pub min: f64,
    /// Largest value accepted.
    pub max: f64,
    /// Whether the parameter is a whole number.
    pub integer: bool,
}

/// Everything [`catalog`] lists.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Catalog {
    /// The built-in tasks, in the paper's order.
    pub tasks: Vec<TaskEntry>,
    /// The controllers, in the order tables list them.
    pub controllers: Vec<ControllerEntry>,
    /// The plant presets.
    pub plants: Vec<PlantEntry>,
    /// The ranges of the bounded parameters of every controller's configuration (a path
    /// that only some controllers have is listed once). Some parameters are bounded by
    /// others too: `controller.horizon.control` by the prediction horizon, a duration by
    /// [`MAX_STEPS`](crate::experiment::MAX_STEPS) periods, a swarm's particles × iterations
    /// by 10⁶.
    pub ranges: Vec<FieldRange>,
}

fn task_description(task: &Task) -> &'static str {
    match task {
        Task::Setpoint => "a step to a fixed point (simulation 1)",
        Task::Circle => "a circle, eq 30 (simulation 2)",
        Task::Cardioid => "a cardioid, eq 31 (simulation 3)",
        Task::Polyline => "a polyline, eq 32 (simulation 4)",
        Task::Spiral => "a spiral, eq 33 (simulation 5)",
        Task::Waypoints { .. } => "custom waypoints",
    }
}

fn controller_description(name: &str) -> &'static str {
    match name {
        "mpc" => "the paper's MPC: its QP solved exactly",
        "pso-mpc" => "the paper's PSO-MPC: the QP's cost minimised by PSO",
        "qpso-mpc" => "the paper's QPSO-MPC: the QP's cost minimised by quantum-behaved PSO",
        "qpso-nmpc" => "beyond the paper: QPSO on the nonlinear PCC rollout",
        _ => "",
    }
}

fn plant_description(name: &str) -> &'static str {
    match name {
        "ideal" => "the robot exactly as the controller models it",
        "lab" => "the lab rig: mismatch, servo lag and speed limit, backlash, IMU noise, fusion",
        "lab-ekf" => "the lab rig measured by the paper's EKF",
        _ => "",
    }
}

/// The JSON path of a controller's swarm settings, `None` for the exact QP.
#[must_use]
pub fn swarm_path(controller: &ControllerSpec) -> Option<&'static str> {
    match controller {
        ControllerSpec::Linear(c) => match c.solver {
            SolverConfig::Qp(_) => None,
            SolverConfig::Pso(_) | SolverConfig::Qpso(_) => Some("controller.solver"),
        },
        ControllerSpec::Nonlinear(_) => Some("controller.qpso"),
    }
}

/// The ranges validation enforces, by JSON path (see [`Catalog::ranges`]).
#[must_use]
#[allow(clippy::cast_precision_loss)]
pub fn ranges() -> Vec<FieldRange> {
    let mut out = Vec::new();
    let mut push = |path: String, range: Range, integer: bool| {
        out.push(FieldRange {
            path,
            min: range.min,
            max: range.max,
            integer,
        });
    };
    let seed = Range::new(0.0, MAX_SEED as f64);
    let horizon = Range::new(1.0, MAX_PREDICTION_HORIZON as f64);
    push("period".into(), PERIOD, false);
    push("duration".into(), DURATION, false);
    for name in ["seed", "plant_seed", "swarm_seed"] {
        push(name.into(), seed, true);
    }
    push("controller.horizon.prediction".into(), horizon, true);
    push("controller.horizon.control".into(), horizon, true);
    for swarm in ["controller.solver", "controller.qpso"] {
        push(format!("{swarm}.particles"), SWARM_SIZE, true);
        push(format!("{swarm}.iterations"), SWARM_SIZE, true);
        push(format!("{swarm}.eta_start"), ETA, false);
        push(format!("{swarm}.eta_end"), ETA, false);
    }
    for i in 0..STATE_DIM {
        push(format!("controller.weights.state.{i}"), STATE_WEIGHT, false);
    }
    for i in 0..CONTROL_DIM {
        push(
            format!("controller.weights.increment.{i}"),
            INCREMENT_WEIGHT,
            false,
        );
    }
    push("controller.weights.slack".into(), SLACK_WEIGHT, false);
    for i in 0..CONTROL_DIM {
        push(
            format!("controller.bounds.control_min.{i}"),
            CONTROL_MIN,
            false,
        );
        push(
            format!("controller.bounds.control_max.{i}"),
            CONTROL_MAX,
            false,
        );
        push(
            format!("controller.bounds.increment_max.{i}"),
            INCREMENT_MAX,
            false,
        );
    }
    push(
        "controller.bounds.cable_speed_max".into(),
        CABLE_SPEED_MAX,
        false,
    );
    for i in 0..STATE_DIM {
        push(
            format!("controller.bounds.state_min.{i}"),
            STATE_BOUND,
            false,
        );
        push(
            format!("controller.bounds.state_max.{i}"),
            STATE_BOUND,
            false,
        );
    }
    push("plant.mismatch.length".into(), MISMATCH, false);
    push("plant.mismatch.routing_radius".into(), MISMATCH, false);
    push("plant.servo.time_constant".into(), TIME_CONSTANT, false);
    push("plant.servo.motor_speed".into(), SERVO_SPEED, false);
    push("plant.servo.output_speed".into(), SERVO_SPEED, false);
    push("plant.cable.backlash".into(), BACKLASH, false);
    push(
        "plant.imu.orientation_noise".into(),
        ORIENTATION_NOISE,
        false,
    );
    out
}

/// The tasks, controllers and plant presets with their defaults, and the ranges.
#[must_use]
pub fn catalog() -> Catalog {
    Catalog {
        tasks: Task::BUILT_IN
            .iter()
            .map(|task| TaskEntry {
                name: task.name(),
                description: task_description(task),
                period: task.paper_period(),
                duration: task.natural_duration(),
            })
            .collect(),
        controllers: ControllerSpec::NAMES
            .iter()
            .filter_map(|&name| {
                let config = ControllerSpec::from_name(name)?;
                Some(ControllerEntry {
                    name,
                    description: controller_description(name),
                    swarm: swarm_path(&config),
                    config,
                })
            })
            .collect(),
        plants: PlantConfig::PRESETS
            .iter()
            .filter_map(|&name| {
                Some(PlantEntry {
                    name,
                    description: plant_description(name),
                    config: PlantConfig::preset(name)?,
                })
            })
            .collect(),
        ranges: ranges(),
    }
}

impl Catalog {
    /// The JSON form (what the page's `catalog()` returns).
    #[must_use]
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// What a configuration is, in the catalog's names.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Description {
    /// The task's name ([`Task::name`]; `waypoints` for custom ones).
    pub task: &'static str,
    /// The controller's name ([`ControllerSpec::name`]).
    pub controller: &'static str,
    /// The plant preset the plant equals, `None` for a modified preset.
    pub plant_preset: Option<&'static str>,
    /// The preset the plant is written relative to in a link ([`share::plant_base`]): the
    /// equal preset, else one with the same estimator, else `lab`.
    pub plant_base: &'static str,
    /// The JSON path of the controller's swarm settings ([`swarm_path`]).
    pub swarm: Option<&'static str>,
}

impl Description {
    /// The JSON form (what the page's `describeConfig` returns).
    #[must_use]
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// Describes `config` (preset detection as [`share`] does it, the controller's name).
#[must_use]
pub fn describe(config: &ExperimentConfig) -> Description {
    Description {
        task: config.task.name(),
        controller: config.controller.name(),
        plant_preset: share::plant_preset(&config.plant),
        plant_base: share::plant_base(&config.plant),
        swarm: swarm_path(&config.controller),
    }
}

/// Why a configuration's JSON is refused.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Problem {
    /// The JSON path of the invalid value; `None` where the JSON itself is broken (not JSON,
    /// an unknown field, a value of the wrong type) or the version is not read.
    pub path: Option<String>,
    /// The invalid value, if it is a number.
    pub value: Option<f64>,
    /// What the value must satisfy (or what is wrong with the JSON).
    pub reason: String,
    /// The whole message ([`ConfigError`]'s text).
    pub message: String,
}

impl Problem {
    /// The JSON form (what the page's `validateConfig` returns for a refused configuration).
    #[must_use]
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// The problem of a configuration refused by [`ExperimentConfig::from_json`].
    #[must_use]
    pub fn of(error: &ConfigError) -> Self {
        let message = error.to_string();
        let (path, value, reason) = match error {
            ConfigError::Invalid(core) => match core {
                CoreError::InvalidParameter {
                    path,
                    value,
                    reason,
                } => (Some(path.to_string()), Some(*value), (*reason).to_owned()),
                CoreError::InvalidHorizon {
                    path,
                    prediction,
                    control,
                } => {
                    #[allow(clippy::cast_precision_loss)]
                    let value = if path.ends_with("prediction") {
                        *prediction as f64
                    } else {
                        *control as f64
                    };
                    (
                        Some(path.to_string()),
                        Some(value),
                        format!(
                            "need Mq ≥ Md ≥ 1 and Mq ≤ {MAX_PREDICTION_HORIZON} (Mq = {prediction}, Md = {control})"
                        ),
                    )
                }
                other => (None, None, other.to_string()),
            },
            ConfigError::Malformed(text) => (None, None, text.clone()),
            other => (None, None, other.to_string()),
        };
        Problem {
            path,
            value,
            reason,
            message,
        }
    }
}

/// Reads and validates a configuration's JSON: `None` if it is valid, else the problem.
#[must_use]
pub fn validate_json(json: &str) -> Option<Problem> {
    ExperimentConfig::from_json(json)
        .err()
        .map(|e| Problem::of(&e))
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use serde_json::Value;

    use super::*;

    /// Every controller × plant preset on the circle, and one on custom waypoints.
    fn configs() -> Vec<ExperimentConfig> {
        let mut out = Vec::new();
        for controller in ControllerSpec::NAMES {
            for plant in PlantConfig::PRESETS {
                out.push(ExperimentConfig::paper(
                    Task::Circle,
                    ControllerSpec::from_name(controller).unwrap(),
                    PlantConfig::preset(plant).unwrap(),
                    3,
                ));
            }
        }
        let mut waypoints = ExperimentConfig::paper(
            Task::Waypoints {
                points: vec![[0.0, 0.0, 30.0], [10.0, 0.0, 27.0]],
                segment_time: 2.0,
            },
            ControllerSpec::from_name("qpso-mpc").unwrap(),
            PlantConfig::lab(),
            3,
        );
        waypoints.plant_seed = Some(4);
        waypoints.swarm_seed = Some(5);
        waypoints.controller.set_warm_start(true);
        out.push(waypoints);
        out
    }

    /// Every numeric leaf of `value`: its JSON path and whether it is a whole number.
    fn leaves(path: &str, value: &Value, out: &mut Vec<(String, bool)>) {
        let join = |key: &str| {
            if path.is_empty() {
                key.to_owned()
            } else {
                format!("{path}.{key}")
            }
        };
        match value {
            Value::Number(n) => out.push((path.to_owned(), n.is_u64() || n.is_i64())),
            // An absent optional number (`null`): set as a fractional one.
            Value::Null => out.push((path.to_owned(), false)),
            Value::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    leaves(&join(&i.to_string()), item, out);
                }
            }
            Value::Object(fields) => {
                for (key, item) in fields {
                    leaves(&join(key), item, out);
                }
            }
            _ => {}
        }
    }

    fn get<'a>(json: &'a Value, path: &str) -> Option<&'a Value> {
        path.split('.').try_fold(json, |at, key| match at {
            Value::Array(items) => items.get(key.parse::<usize>().ok()?),
            Value::Object(fields) => fields.get(key),
            _ => None,
        })
    }

    fn set(json: &mut Value, path: &str, to: Value) {
        let mut at = json;
        for key in path.split('.') {
            at = match at {
                Value::Array(items) => &mut items[key.parse::<usize>().unwrap()],
                Value::Object(fields) => fields.get_mut(key).unwrap(),
                _ => unreachable!(),
            };
        }
        *at = to;
    }

    fn with(
        config: &ExperimentConfig,
        path: &str,
        to: Value,
    ) -> Result<ExperimentConfig, ConfigError> {
        let mut json = serde_json::to_value(config).unwrap();
        set(&mut json, path, to);
        ExperimentConfig::from_json(&json.to_string())
    }

    /// The absurd values that are accepted: a seed of 0 (in range).
    fn accepted_is_expected(path: &str, value: &Value) -> bool {
        value.as_u64() == Some(0) && path.ends_with("seed")
    }

    #[test]
    fn every_numeric_leaf_out_of_range_is_refused_at_its_own_path() {
        let mut misreported = Vec::new();
        let mut accepted = Vec::new();
        let mut leaves_seen = 0;
        for config in configs() {
            let json = serde_json::to_value(&config).unwrap();
            let mut found = Vec::new();
            leaves("", &json, &mut found);
            for (path, integer) in found {
                leaves_seen += 1;
                let values: Vec<Value> = if integer {
                    vec![Value::from(0_u64), Value::from(u64::MAX)]
                } else {
                    vec![Value::from(-1e300), Value::from(1e300)]
                };
                for value in values {
                    match with(&config, &path, value.clone()) {
                        Ok(_) if accepted_is_expected(&path, &value) => {}
                        Ok(_) => accepted.push(format!("{path} = {value}")),
                        Err(ConfigError::Invalid(error)) => {
                            if error.path() != Some(path.as_str()) {
                                misreported.push(format!("{path} = {value}: {error}"));
                            }
                        }
                        // The reader refuses it before validation (a u32 given 1e15, the
                        // version): no path to check.
                        Err(ConfigError::Malformed(_) | ConfigError::Version { .. }) => {}
                    }
                }
            }
        }
        assert!(leaves_seen > 400, "{leaves_seen} leaves");
        assert!(
            misreported.is_empty(),
            "misreported:\n{}",
            misreported.join("\n")
        );
        assert!(accepted.is_empty(), "accepted:\n{}", accepted.join("\n"));
    }

    #[test]
    fn every_range_is_the_one_validation_enforces_at_its_path() {
        let ranges = ranges();
        let mut checked = 0;
        for range in &ranges {
            for config in configs() {
                let json = serde_json::to_value(&config).unwrap();
                let mut found = Vec::new();
                leaves("", &json, &mut found);
                let Some(&(_, integer)) = found.iter().find(|(p, _)| *p == range.path) else {
                    continue;
                };
                if get(&json, &range.path).is_some_and(Value::is_number) {
                    assert_eq!(integer, range.integer, "{}", range.path);
                } else if range.integer {
                    continue; // an absent seed: set as a whole number below only if present
                }
                checked += 1;
                let outside: Vec<Value> = if range.integer {
                    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                    let above = range.max as u64 + 1;
                    let mut v = vec![Value::from(above)];
                    if range.min >= 1.0 {
                        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                        v.push(Value::from(range.min as u64 - 1));
                    }
                    v
                } else {
                    vec![
                        Value::from(range.max + range.max.abs().max(1.0) * 1e-3),
                        Value::from(range.min - range.min.abs().max(1.0) * 1e-3),
                    ]
                };
                for value in outside {
                    let error = with(&config, &range.path, value.clone()).unwrap_err();
                    let ConfigError::Invalid(error) = error else {
                        panic!("{} = {value}: {error}", range.path)
                    };
                    assert_eq!(
                        error.path(),
                        Some(range.path.as_str()),
                        "{} = {value}",
                        range.path
                    );
                }
            }
        }
        assert!(checked > 100, "{checked}");
        // Every path of the table exists in some configuration.
        for range in &ranges {
            assert!(
                configs().iter().any(|c| {
                    let mut found = Vec::new();
                    leaves("", &serde_json::to_value(c).unwrap(), &mut found);
                    found.iter().any(|(p, _)| *p == range.path)
                }),
                "{}",
                range.path
            );
        }
    }

    #[test]
    fn a_sub_structs_own_validation_keeps_its_local_path() {
        let mut config = ExperimentConfig::paper(
            Task::Circle,
            ControllerSpec::from_name("qpso-mpc").unwrap(),
            PlantConfig::lab(),
            0,
        );
        let ControllerSpec::Linear(c) = &mut config.controller else {
            unreachable!()
        };
        c.weights.state[3] = -1.0;
        assert_eq!(c.weights.validate().unwrap_err().path(), Some("state.3"));
        assert_eq!(c.validate().unwrap_err().path(), Some("weights.state.3"));
        let error = config.validate().unwrap_err();
        assert_eq!(error.path(), Some("controller.weights.state.3"));
        assert_eq!(
            error.to_string(),
            "invalid controller.weights.state.3 = -1: out of its valid range"
        );
    }

    #[test]
    fn describe_names_the_presets_as_share_does() {
        for controller in ControllerSpec::NAMES {
            for plant in PlantConfig::PRESETS {
                let config = ExperimentConfig::paper(
                    Task::Spiral,
                    ControllerSpec::from_name(controller).unwrap(),
                    PlantConfig::preset(plant).unwrap(),
                    1,
                );
                let d = describe(&config);
                assert_eq!(
                    (d.task, d.controller, d.plant_preset, d.plant_base),
                    ("spiral", controller, Some(plant), plant)
                );
                assert!(share::to_query(&config).contains(&format!("plant={plant}&")));
            }
        }
        let mut config = ExperimentConfig::paper(
            Task::Circle,
            ControllerSpec::from_name("mpc").unwrap(),
            PlantConfig::lab_ekf(),
            1,
        );
        config.plant.cable.backlash = 0.2;
        let d = describe(&config);
        assert_eq!(
            (d.plant_preset, d.plant_base, d.swarm),
            (None, "lab-ekf", None)
        );
    }

    #[test]
    fn a_problem_names_path_value_and_reason() {
        let mut config = ExperimentConfig::paper(
            Task::Circle,
            ControllerSpec::from_name("qpso-nmpc").unwrap(),
            PlantConfig::lab(),
            0,
        );
        assert_eq!(validate_json(&config.to_json()), None);
        config.plant.servo.time_constant = 11.0;
        let problem = validate_json(&config.to_json()).unwrap();
        assert_eq!(problem.path.as_deref(), Some("plant.servo.time_constant"));
        assert_eq!(problem.value, Some(11.0));
        assert_eq!(problem.reason, "out of its valid range");
        assert_eq!(
            problem.message,
            "invalid configuration: invalid plant.servo.time_constant = 11: out of its valid range"
        );
        config.plant.servo.time_constant = 0.01;
        if let ControllerSpec::Nonlinear(c) = &mut config.controller {
            c.horizon.control = 0;
        }
        let problem = validate_json(&config.to_json()).unwrap();
        assert_eq!(problem.path.as_deref(), Some("controller.horizon.control"));
        assert_eq!(problem.value, Some(0.0));
        let broken = validate_json("{").unwrap();
        assert_eq!(broken.path, None);
    }
}
