//! Experiments as URLs: a versioned, readable encoding of a whole [`ExperimentConfig`] into a
//! URL query (or fragment), defined once here for the command line, the browser and the bridge.
//!
//! The query names the experiment's base (`task`, `controller`, `plant`, `seed`) and then only
//! the values that differ from that base, as dotted paths into the configuration's JSON form:
//!
//! ```text
//! v=3&task=circle&controller=qpso-mpc&plant=lab&seed=3&controller.solver.particles=80
//! ```
//!
//! `v` names the version of the defaults the base is built from, so a link keeps its meaning
//! when the defaults change. `v=1` links (made until December 2026) are read against the first
//! defaults: the `lab` servo at 200 rpm *motor* speed (3.49 cm/s of cable) and the control box
//! `|θ̇| ≤ 2, |α̇| ≤ 4` without a cable-speed bound; `v=2` links (made in December 2026) against
//! the second, which differ from today's in two solver defaults: the exact QP by interior point
//! and the swarms' single random stream (`method: interior_point`, `generator: stream`); `v=3`
//! against the current ones. Links are always written as `v=3`.
//!
//! Arrays are written `1,1,1,10,10`, arrays of arrays `0,0,30;10,0,25;` (a `;` after each inner
//! array). Decoding rebuilds the base, applies the values, and then reads the result exactly as a
//! JSON configuration is read: unknown keys, wrong types, bad versions and out-of-range or absurd
//! values are all rejected with a message naming them. Numbers are written in Rust's shortest
//! round-trip form, so a decoded experiment replays bit for bit.

use core::fmt::Write as _;

use serde_json::{Map, Number, Value};

use crate::cost::Bounds;
use crate::experiment::{CONFIG_VERSION, ConfigError, ControllerSpec, ExperimentConfig, MAX_SEED};
use crate::plant::PlantConfig;
use crate::trajectory::Task;

/// Longest query accepted, bytes.
pub const MAX_QUERY_LENGTH: usize = 16_384;
/// Most `key=value` pairs accepted.
pub const MAX_PAIRS: usize = 256;
/// Deepest dotted path accepted.
pub const MAX_DEPTH: usize = 8;

/// Why a shared experiment could not be read.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ShareError {
    /// The query is longer than [`MAX_QUERY_LENGTH`] or has more than [`MAX_PAIRS`] pairs.
    #[error("shared experiment too long: {0}")]
    TooLong(String),
    /// A pair is not `key=value`, a key is not a known path, or a value does not parse.
    #[error("bad shared experiment: {0}")]
    Bad(String),
    /// The version is missing or not one this build reads.
    #[error(
        "unsupported shared-experiment version {}: this build reads v=1 and v=2 (the first \
         and second defaults, until December 2026) and v={expected}",
        found.as_deref().map_or_else(|| "(none given)".to_owned(), |v| format!("'{v}'"))
    )]
    Version {
        /// The version found.
        found: Option<String>,
        /// The version this build reads.
        expected: u32,
    },
    /// The decoded configuration is invalid.
    #[error("{0}")]
    Config(#[from] ConfigError),
}

/// The plant preset a configuration's plant is written relative to: the preset equal to it,
/// else a preset with the same estimator kind (so an edited `lab-ekf` is written as changes to
/// `lab-ekf`, never to `lab` with the fusion filter's fields left over), else `lab`. Every name
/// in [`PlantConfig::PRESETS`] is considered.
#[must_use]
pub fn plant_base(plant: &PlantConfig) -> &'static str {
    let presets = || {
        PlantConfig::PRESETS
            .into_iter()
            .filter_map(|name| PlantConfig::preset(name).map(|preset| (name, preset)))
    };
    presets()
        .find(|(_, preset)| preset == plant)
        .or_else(|| {
            presets().find(|(_, preset)| {
                core::mem::discriminant(&preset.estimator)
                    == core::mem::discriminant(&plant.estimator)
            })
        })
        .map_or("lab", |(name, _)| name)
}

/// The plant preset `plant` equals, `None` for a modified one (what a link writes as the
/// preset and no changes).
#[must_use]
pub fn plant_preset(plant: &PlantConfig) -> Option<&'static str> {
    PlantConfig::PRESETS
        .into_iter()
        .find(|name| PlantConfig::preset(name).as_ref() == Some(plant))
}

/// The versions of the defaults a link may name.
pub const LINK_VERSIONS: [u32; 3] = [1, 2, CONFIG_VERSION];

/// The base a query's pairs are relative to, built from version `version` of the defaults.
fn base(
    version: u32,
    task: &str,
    controller: &str,
    plant: &str,
    seed: u64,
) -> Result<ExperimentConfig, ShareError> {
    let task = if task == "waypoints" {
        Task::Waypoints {
            points: vec![[0.0, 0.0, 30.0], [10.0, 0.0, 27.0]],
            segment_time: 2.0,
        }
    } else {
        Task::from_name(task).ok_or_else(|| ShareError::Bad(format!("unknown task '{task}'")))?
    };
    let mut controller = ControllerSpec::from_name(controller)
        .ok_or_else(|| ShareError::Bad(format!("unknown controller '{controller}'")))?;
    let plant = PlantConfig::preset_of(plant, version)
        .ok_or_else(|| ShareError::Bad(format!("unknown plant '{plant}'")))?;
    if version == 1 {
        match &mut controller {
            ControllerSpec::Linear(c) => c.bounds = Bounds::box_v1(),
            ControllerSpec::Nonlinear(c) => c.bounds = Bounds::box_v1(),
        }
    }
    if version < 3 {
        crate::experiment::keep_version_2_solvers(&mut controller);
    }
    Ok(ExperimentConfig::paper(task, controller, plant, seed))
}

/// Encodes `config` as a URL query (without the leading `?`).
///
/// ```
/// use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
/// use cdcr_core::plant::PlantConfig;
/// use cdcr_core::share::{from_query, to_query};
/// use cdcr_core::trajectory::Task;
///
/// let pso = ControllerSpec::from_name("pso-mpc").unwrap();
/// let mut config = ExperimentConfig::paper(Task::Cardioid, pso, PlantConfig::lab(), 3);
/// config.swarm_seed = Some(11);
/// // A paper setting is a short link: only what differs from the preset is spelled out.
/// let query = to_query(&config);
/// assert!(query.contains("task=cardioid") && query.contains("plant=lab"), "{query}");
/// // Whoever opens it gets the same experiment (a whole URL is read too).
/// assert_eq!(from_query(&format!("https://example.org/cdcr/?{query}")).unwrap(), config);
/// ```
#[must_use]
pub fn to_query(config: &ExperimentConfig) -> String {
    let plant = plant_base(&config.plant);
    let task = config.task.name();
    let controller = config.controller.name();
    let mut out = format!(
        "v={CONFIG_VERSION}&task={task}&controller={controller}&plant={plant}&seed={}",
        config.seed
    );
    if let (Ok(base), Ok(full)) = (
        base(CONFIG_VERSION, task, controller, plant, config.seed),
        serde_json::to_value(config),
    ) && let Ok(base) = serde_json::to_value(&base)
    {
        let mut pairs = Vec::new();
        diff("", &base, &full, &mut pairs);
        for (key, value) in pairs {
            let _ = write!(out, "&{}={}", escape(&key), escape(&value));
        }
    }
    out
}

/// Collects `(path, encoded value)` for every leaf of `full` that differs from `base`.
fn diff(path: &str, base: &Value, full: &Value, out: &mut Vec<(String, String)>) {
    match (base, full) {
        (Value::Object(b), Value::Object(f)) => {
            for (key, value) in f {
                let child = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                diff(&child, b.get(key).unwrap_or(&Value::Null), value, out);
            }
        }
        _ if base == full => {}
        _ => out.push((path.to_owned(), encode_value(full))),
    }
}

fn encode_scalar(value: &Value) -> String {
    match value {
        Value::Null => "null".into(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => n
            .as_f64()
            .filter(|_| n.is_f64())
            .map_or_else(|| n.to_string(), |f| format!("{f:?}")),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn encode_value(value: &Value) -> String {
    match value {
        Value::Array(items) if items.iter().any(Value::is_array) => items
            .iter()
            .map(|item| match item {
                Value::Array(inner) => {
                    inner
                        .iter()
                        .map(encode_scalar)
                        .collect::<Vec<_>>()
                        .join(",")
                        + ";"
                }
                other => encode_scalar(other) + ";",
            })
            .collect(),
        Value::Array(items) => items
            .iter()
            .map(encode_scalar)
            .collect::<Vec<_>>()
            .join(","),
        other => encode_scalar(other),
    }
}

/// Percent-encodes everything but the unreserved characters and the separators `,;`.
fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for byte in text.bytes() {
        if byte.is_ascii_alphanumeric() || b"-._~,;".contains(&byte) {
            out.push(char::from(byte));
        } else {
            let _ = write!(out, "%{byte:02X}");
        }
    }
    out
}

fn unescape(text: &str) -> Result<String, ShareError> {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'%' => {
                let hex = bytes
                    .get(i + 1..i + 3)
                    .and_then(|h| core::str::from_utf8(h).ok());
                let byte = hex
                    .and_then(|h| u8::from_str_radix(h, 16).ok())
                    .ok_or_else(|| ShareError::Bad(format!("bad percent-escape in '{text}'")))?;
                out.push(byte);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            b => {
                out.push(b);
                i += 1;
            }
        }
    }
    String::from_utf8(out).map_err(|_| ShareError::Bad(format!("'{text}' is not UTF-8")))
}

fn parse_scalar(text: &str) -> Result<Value, ShareError> {
    Ok(match text {
        "null" => Value::Null,
        "true" => Value::Bool(true),
        "false" => Value::Bool(false),
        _ => {
            if let Ok(u) = text.parse::<u64>() {
                Value::Number(u.into())
            } else if let Ok(i) = text.parse::<i64>() {
                Value::Number(i.into())
            } else if text.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '.') {
                let f: f64 = text
                    .parse()
                    .map_err(|_| ShareError::Bad(format!("'{text}' is not a number")))?;
                Value::Number(
                    Number::from_f64(f)
                        .ok_or_else(|| ShareError::Bad(format!("'{text}' is not finite")))?,
                )
            } else if text
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
                && text.len() <= 64
            {
                Value::String(text.to_owned())
            } else {
                return Err(ShareError::Bad(format!("'{text}' is not a value")));
            }
        }
    })
}

fn parse_value(text: &str, shape: Option<&Value>) -> Result<Value, ShareError> {
    if text.contains(';') {
        let items = text
            .split(';')
            .filter(|s| !s.is_empty())
            .map(|inner| {
                inner
                    .split(',')
                    .map(parse_scalar)
                    .collect::<Result<Vec<_>, _>>()
                    .map(Value::Array)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Value::Array(items))
    } else if text.contains(',') || matches!(shape, Some(Value::Array(_))) {
        if text.is_empty() {
            return Ok(Value::Array(Vec::new()));
        }
        Ok(Value::Array(
            text.split(',')
                .map(parse_scalar)
                .collect::<Result<_, _>>()?,
        ))
    } else {
        parse_scalar(text)
    }
}

/// Decodes a query (with or without a leading `?` or `#`, or a whole URL) into a validated
/// configuration.
///
/// # Errors
/// [`ShareError`] naming what is wrong.
pub fn from_query(text: &str) -> Result<ExperimentConfig, ShareError> {
    let query = match text.find(['?', '#']) {
        Some(at) => &text[at + 1..],
        None => text,
    };
    if query.len() > MAX_QUERY_LENGTH {
        return Err(ShareError::TooLong(format!(
            "{} bytes, at most {MAX_QUERY_LENGTH}",
            query.len()
        )));
    }
    let mut pairs = Vec::new();
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        if pairs.len() == MAX_PAIRS {
            return Err(ShareError::TooLong(format!(
                "more than {MAX_PAIRS} parameters"
            )));
        }
        let (key, value) = pair
            .split_once('=')
            .ok_or_else(|| ShareError::Bad(format!("'{pair}' is not key=value")))?;
        let key = unescape(key)?;
        if pairs.iter().any(|(k, _)| *k == key) {
            return Err(ShareError::Bad(format!("'{key}' is given twice")));
        }
        pairs.push((key, unescape(value)?));
    }
    let take = |name: &str| {
        pairs
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.clone())
    };
    let found = take("v");
    let version = found
        .as_deref()
        .and_then(|v| v.parse::<u32>().ok())
        .filter(|v| LINK_VERSIONS.contains(v))
        .ok_or(ShareError::Version {
            found,
            expected: CONFIG_VERSION,
        })?;
    let seed = match take("seed") {
        Some(s) => s
            .parse::<u64>()
            .map_err(|_| ShareError::Bad(format!("seed '{s}' is not a whole number")))?,
        None => 0,
    };
    let base = base(
        version,
        take("task").as_deref().unwrap_or("circle"),
        take("controller").as_deref().unwrap_or("qpso-mpc"),
        take("plant").as_deref().unwrap_or("lab"),
        seed,
    )?;
    let mut json = serde_json::to_value(&base).map_err(|e| ShareError::Bad(e.to_string()))?;
    for (key, value) in &pairs {
        if ["v", "task", "controller", "plant", "seed"].contains(&key.as_str()) {
            continue;
        }
        let path: Vec<&str> = key.split('.').collect();
        if path.len() > MAX_DEPTH || path.iter().any(|p| p.is_empty() || p.len() > 64) {
            return Err(ShareError::Bad(format!(
                "'{key}' is not a configuration path"
            )));
        }
        set(&mut json, &path, value, key)?;
    }
    // Seeds above 2^53 - 1 are refused here with the digits as given (the configuration's own
    // check would show them rounded through f64).
    for name in ["seed", "plant_seed", "swarm_seed"] {
        if let Some(seed) = json
            .get(name)
            .and_then(Value::as_u64)
            .filter(|&s| s > MAX_SEED)
        {
            return Err(ShareError::Bad(format!(
                "{name} {seed} is above 2^53 - 1 = {MAX_SEED}, the largest seed a link holds exactly"
            )));
        }
    }
    let text = serde_json::to_string(&json).map_err(|e| ShareError::Bad(e.to_string()))?;
    Ok(ExperimentConfig::from_json(&text)?)
}

/// Sets `json` at `path` to the decoded `value`, creating objects along the way (unknown keys
/// are caught when the result is read as a configuration).
fn set(json: &mut Value, path: &[&str], value: &str, key: &str) -> Result<(), ShareError> {
    let mut node = json;
    for (depth, part) in path.iter().enumerate() {
        let object: &mut Map<String, Value> = match node {
            Value::Object(map) => map,
            other => {
                *other = Value::Object(Map::new());
                match other {
                    Value::Object(map) => map,
                    _ => {
                        return Err(ShareError::Bad(format!(
                            "'{key}' is not a configuration path"
                        )));
                    }
                }
            }
        };
        if depth + 1 == path.len() {
            let decoded = parse_value(value, object.get(*part))?;
            object.insert((*part).to_owned(), decoded);
            return Ok(());
        }
        node = object.entry((*part).to_owned()).or_insert(Value::Null);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::solver::SolverConfig;

    fn every_builtin() -> Vec<ExperimentConfig> {
        let mut all = Vec::new();
        for task in Task::BUILT_IN {
            for name in ControllerSpec::NAMES {
                for plant in PlantConfig::PRESETS {
                    let controller = ControllerSpec::from_name(name).expect("known");
                    let plant = PlantConfig::preset(plant).expect("known");
                    all.push(ExperimentConfig::paper(
                        task.clone(),
                        controller,
                        plant,
                        12_345,
                    ));
                }
            }
        }
        all
    }

    #[test]
    fn builtin_experiments_round_trip_in_short_readable_queries() {
        for config in every_builtin() {
            let query = to_query(&config);
            assert!(query.len() < 200, "{query}");
            assert!(query.contains(&format!("task={}", config.task.name())));
            assert_eq!(from_query(&query).expect("decodes"), config, "{query}");
        }
    }

    #[test]
    fn every_preset_is_written_by_its_own_name() {
        for config in every_builtin() {
            let query = to_query(&config);
            let name = PlantConfig::PRESETS
                .into_iter()
                .find(|n| PlantConfig::preset(n).as_ref() == Some(&config.plant))
                .expect("a preset");
            assert!(query.contains(&format!("&plant={name}&")), "{query}");
            // Nothing of the plant differs from its own preset.
            assert!(!query.contains("plant."), "{query}");
        }
    }

    #[test]
    fn an_edited_lab_ekf_plant_travels_as_changes_to_lab_ekf() {
        let mut config = ExperimentConfig::paper(
            Task::from_name("circle").expect("known"),
            ControllerSpec::from_name("mpc").expect("known"),
            PlantConfig::lab_ekf(),
            4,
        );
        config.plant.cable.backlash = 0.25;
        let query = to_query(&config);
        assert!(query.contains("plant=lab-ekf"), "{query}");
        assert!(!query.contains("estimator"), "{query}");
        assert_eq!(from_query(&query).expect("decodes"), config, "{query}");
    }

    #[test]
    fn version_1_links_keep_their_meaning_for_every_preset() {
        for name in PlantConfig::PRESETS {
            let query = format!("v=1&task=circle&controller=mpc&plant={name}&seed=1");
            let decoded = from_query(&query).expect("decodes");
            assert_eq!(
                Some(decoded.plant),
                PlantConfig::preset_of(name, 1),
                "{query}"
            );
            if let ControllerSpec::Linear(c) = &decoded.controller {
                assert_eq!(c.bounds, Bounds::box_v1(), "{query}");
            }
        }
    }

    #[test]
    fn changed_parameters_travel_and_stay_readable() {
        let mut config = ExperimentConfig::paper(
            Task::Waypoints {
                points: vec![[0.0, 0.0, 30.0], [12.5, -3.25, 24.0], [5.0, 5.0, 28.0]],
                segment_time: 1.5,
            },
            ControllerSpec::from_name("pso-mpc").expect("known"),
            PlantConfig::lab(),
            7,
        );
        config.period = 0.02;
        config.duration = 3.0;
        if let ControllerSpec::Linear(c) = &mut config.controller {
            c.horizon.prediction = 15;
            c.weights.state = [2.0, 2.0, 2.0, 5.0, 0.1 + 0.2];
            c.bounds.state_max[0] = Some(25.0);
            if let SolverConfig::Pso(p) = &mut c.solver {
                p.swarm.particles = 80;
                p.swarm.warm_start = true;
            }
        }
        let query = to_query(&config);
        assert!(query.len() < 2000, "{query}");
        assert!(query.contains("controller.solver.particles=80"), "{query}");
        assert!(query.contains("period=0.02"), "{query}");
        let decoded = from_query(&format!("https://example.org/cdcr/?{query}")).expect("decodes");
        assert_eq!(decoded, config);
        // Bit for bit, including 0.1 + 0.2.
        assert_eq!(to_query(&decoded), query);
    }

    #[test]
    fn hostile_or_broken_queries_are_refused_with_a_reason() {
        let good = to_query(&every_builtin()[0]);
        let cases = [
            ("", "version"),
            ("v=4&task=circle", "version"),
            (&good.replace("task=setpoint", "task=moonwalk"), "moonwalk"),
            (
                &format!("{good}&controller.solver.particles=1000000"),
                "particles",
            ),
            (&format!("{good}&period=-1"), "period"),
            (&format!("{good}&colour=red"), "colour"),
            (&good.replace("seed=12345", "seed=abc"), "seed"),
            (&format!("{good}&seed=3"), "twice"),
            (&format!("{good}&period=NaN"), "NaN"),
            (&format!("{good}&period=1e400"), "1e400"),
            (&format!("{good}&a.b.c.d.e.f.g.h.i=1"), "path"),
            (&format!("{good}&duration=%ZZ"), "percent"),
            (&format!("{good}&noequals"), "noequals"),
        ];
        for (query, needle) in cases {
            let error = from_query(query).expect_err(query).to_string();
            assert!(error.contains(needle), "{query}: {error}");
        }
        // A seed above 2^53 - 1 is named as given, not rounded.
        for key in ["seed", "plant_seed", "swarm_seed"] {
            let query = format!("v=2&task=circle&{key}=9007199254740993");
            let error = from_query(&query).expect_err(&query).to_string();
            assert!(
                error.contains(&format!("{key} 9007199254740993 is above")),
                "{error}"
            );
        }
        // Plain text, no Rust debug formatting.
        let error = from_query("v=99&task=circle")
            .expect_err("v=99")
            .to_string();
        assert!(
            error.contains("version '99'") && !error.contains("Some("),
            "{error}"
        );
        let error = from_query("task=circle").expect_err("no v").to_string();
        assert!(
            error.contains("(none given)") && !error.contains("None"),
            "{error}"
        );
        let long = format!("{good}&{}", "x=1&".repeat(5000));
        assert!(matches!(from_query(&long), Err(ShareError::TooLong(_))));
    }
}
