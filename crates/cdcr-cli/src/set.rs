//! `--set PATH=VALUE`: overrides of an experiment configuration by dotted path, applied to its
//! JSON form and read back through [`ExperimentConfig::from_json`], so the core validates every
//! value. `run`, `table` and `sweep` share it (a sweep's axes are settings too).
//!
//! - `PATH` is a dotted path of the JSON that `cdcr run --print-config` prints (`period`,
//!   `controller.horizon.control`, `plant.servo.time_constant`); a number indexes an array
//!   (`controller.weights.state.3`). Nothing here lists the configuration's fields: a field the
//!   core adds is settable as soon as it prints it.
//! - `VALUE` is read as JSON (`0.02`, `true`, `null`, `[1,2]`, `{"kind":"exact"}`), or taken as a
//!   string when it is not JSON (`task=spiral`).
//! - The path must exist in the printed form, or its parent object must (a field the printed
//!   form leaves out, such as a default the core skips); a `null` on the way (a section that is
//!   `None`) becomes an object. A field the core then rejects or ignores is an unknown path; the
//!   message names the nearest existing paths.
//! - Aliases: `md` → `controller.horizon.control`, `mq` → `controller.horizon.prediction`;
//!   `particles`, `iterations`, `warm_start` → that field of the swarm, wherever the configured
//!   controller keeps it (`controller.solver.…` or `controller.qpso.…`); `budget=PxI` → particles
//!   and iterations at once; `task`, `controller`, `plant` with a name (`task=spiral`,
//!   `controller=pso-mpc`, `plant=lab`) → the task at its paper period and natural duration, the
//!   controller at Table 1 settings, the plant preset (with any other JSON value they replace that
//!   part as is).
//! - Settings apply in order, each on the result of the one before; the configuration must be
//!   valid after the last.

use cdcr_core::experiment::ExperimentConfig;
use serde_json::{Map, Value};

use crate::Failure;
use crate::run;

/// The short names [`Setting::new`] accepts besides dotted paths.
pub const ALIASES: [&str; 9] = [
    "md",
    "mq",
    "particles",
    "iterations",
    "warm_start",
    "budget",
    "task",
    "controller",
    "plant",
];

/// How many configurations a list of settings is applied to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scope {
    /// One configuration (`run`): every setting must apply.
    One,
    /// Each of many (`table`, `sweep`): a swarm alias (`particles`, `iterations`, `warm_start`,
    /// `budget`) skips a configuration whose controller has no swarm (the exact QP of `mpc`).
    Many,
}

/// What a setting writes.
#[derive(Clone, Debug, PartialEq)]
enum Target {
    /// A dotted path, one segment per element.
    Path(Vec<String>),
    /// `task`, `controller` or `plant` by name.
    Named(Part),
    /// A field of the swarm, wherever the controller keeps it.
    Swarm(&'static str),
    /// `particles` and `iterations` at once, from `PxI`.
    Budget,
}

/// A part of the configuration chosen by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Part {
    Task,
    Controller,
    Plant,
}

/// One override: a path or alias and its value.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    name: String,
    target: Target,
    value: Value,
    text: String,
}

/// What writing a setting into a configuration's JSON did.
enum Written {
    /// Written; `Some(path)` when the field was absent and had to be added.
    Applied(Option<Vec<String>>),
    /// A swarm alias on a controller without a swarm, in [`Scope::Many`].
    Skipped,
}

impl Setting {
    /// `PATH=VALUE`, as given to `--set`.
    ///
    /// # Errors
    /// No `=`, or an empty path.
    pub fn parse(spec: &str) -> Result<Self, Failure> {
        let (name, text) = spec.split_once('=').ok_or_else(|| {
            Failure::input(format!(
                "--set {spec}: expected PATH=VALUE, e.g. period=0.02 or controller.horizon.control=2"
            ))
        })?;
        Self::new(name, text)
    }

    /// The setting of `name` (a dotted path or an alias) to `text` (JSON, or else a string).
    ///
    /// # Errors
    /// An empty path or path segment.
    pub fn new(name: &str, text: &str) -> Result<Self, Failure> {
        let name = name.trim();
        let target = match name {
            "md" => Target::Path(vec![
                "controller".into(),
                "horizon".into(),
                "control".into(),
            ]),
            "mq" => Target::Path(vec![
                "controller".into(),
                "horizon".into(),
                "prediction".into(),
            ]),
            "particles" => Target::Swarm("particles"),
            "iterations" => Target::Swarm("iterations"),
            "warm_start" => Target::Swarm("warm_start"),
            "budget" => Target::Budget,
            "task" => Target::Named(Part::Task),
            "controller" => Target::Named(Part::Controller),
            "plant" => Target::Named(Part::Plant),
            _ => {
                let segments: Vec<String> = name.split('.').map(str::to_owned).collect();
                if segments.iter().any(String::is_empty) {
                    return Err(Failure::input(format!(
                        "'{name}': a path is field names joined by dots, e.g. plant.servo.time_constant"
                    )));
                }
                Target::Path(segments)
            }
        };
        Ok(Self {
            name: name.to_owned(),
            target,
            value: parse_value(text),
            text: text.to_owned(),
        })
    }

    /// The path or alias as written.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The value, as read.
    pub fn value(&self) -> &Value {
        &self.value
    }

    /// What the setting writes, as one string: the dotted path an alias stands for, so `md` and
    /// `controller.horizon.control` compare equal.
    pub fn key(&self) -> String {
        match &self.target {
            Target::Path(path) => path.join("."),
            Target::Named(_) | Target::Swarm(_) | Target::Budget => self.name.clone(),
        }
    }

    /// Whether the setting replaces a whole part of the configuration (`task`, `controller` or
    /// `plant`): such settings go first, so that the others refine what they set.
    pub fn replaces_part(&self) -> bool {
        matches!(self.target, Target::Named(_))
    }

    fn describe(&self) -> String {
        format!("{}={}", self.name, self.text)
    }

    /// Writes the setting into `json`, a configuration's JSON form.
    fn write(&self, json: &mut Value, scope: Scope) -> Result<Written, Failure> {
        match &self.target {
            Target::Named(part) if self.value.is_string() => {
                self.write_named(json, *part)?;
                Ok(Written::Applied(None))
            }
            Target::Named(part) => {
                let key = match part {
                    Part::Task => "task",
                    Part::Controller => "controller",
                    Part::Plant => "plant",
                };
                self.write_path(json, &[key.to_owned()], self.value.clone())
            }
            Target::Path(path) => self.write_path(json, path, self.value.clone()),
            Target::Swarm(key) => self.write_swarm(json, key, self.value.clone(), scope),
            Target::Budget => {
                let (particles, iterations) = self.budget()?;
                if let Written::Skipped = self.write_swarm(json, "particles", particles, scope)? {
                    return Ok(Written::Skipped);
                }
                self.write_swarm(json, "iterations", iterations, scope)
            }
        }
    }

    fn write_path(
        &self,
        json: &mut Value,
        path: &[String],
        value: Value,
    ) -> Result<Written, Failure> {
        let before = json.clone();
        write_at(json, path, value)
            .map(Written::Applied)
            .map_err(|()| self.unknown_path(&before))
    }

    /// The task, controller or plant named by the (string) value.
    fn write_named(&self, json: &mut Value, part: Part) -> Result<(), Failure> {
        let name = self.value.as_str().unwrap_or_default();
        let mut config: ExperimentConfig = serde_json::from_value(json.clone())
            .map_err(|e| Failure::input(format!("{}: {e}", self.describe())))?;
        match part {
            Part::Task => {
                config.task = run::task(name)?;
                config.period = config.task.paper_period();
                config.duration = config.task.natural_duration();
            }
            Part::Controller => config.controller = run::controller(name)?,
            Part::Plant => config.plant = run::plant(name)?,
        }
        *json = serde_json::to_value(&config).map_err(|e| Failure::runtime(e.to_string()))?;
        Ok(())
    }

    /// Writes `value` at the one field named `key` under `controller`.
    fn write_swarm(
        &self,
        json: &mut Value,
        key: &str,
        value: Value,
        scope: Scope,
    ) -> Result<Written, Failure> {
        let mut found = Vec::new();
        if let Some(controller) = json.get("controller") {
            find_key(
                controller,
                key,
                &mut vec!["controller".to_owned()],
                &mut found,
            );
        }
        match found.as_slice() {
            [path] => self.write_path(json, &path.clone(), value),
            [] if scope == Scope::Many => Ok(Written::Skipped),
            [] => {
                let controller = serde_json::from_value::<ExperimentConfig>(json.clone())
                    .map(|c| c.controller.name())
                    .unwrap_or("configured");
                Err(Failure::input(format!(
                    "{}: the {controller} controller has no swarm `{key}`",
                    self.describe()
                )))
            }
            several => Err(Failure::input(format!(
                "{}: ambiguous, `{key}` is at {}; set one by its path",
                self.describe(),
                several
                    .iter()
                    .map(|p| p.join("."))
                    .collect::<Vec<_>>()
                    .join(" and ")
            ))),
        }
    }

    /// `PxI` (or `[P, I]`) as the two numbers.
    fn budget(&self) -> Result<(Value, Value), Failure> {
        let bad = || {
            Failure::input(format!(
                "{}: expected PARTICLESxITERATIONS, e.g. budget=20x50",
                self.describe()
            ))
        };
        match &self.value {
            Value::String(s) => {
                let (p, i) = s.split_once(['x', 'X', '×']).ok_or_else(bad)?;
                let p: u64 = p.trim().parse().map_err(|_| bad())?;
                let i: u64 = i.trim().parse().map_err(|_| bad())?;
                Ok((Value::from(p), Value::from(i)))
            }
            Value::Array(pair) if pair.len() == 2 => Ok((pair[0].clone(), pair[1].clone())),
            _ => Err(bad()),
        }
    }

    fn unknown_path(&self, json: &Value) -> Failure {
        let wanted = match &self.target {
            Target::Path(path) => path.join("."),
            _ => self.name.clone(),
        };
        let nearest = nearest_paths(json, &wanted, 3);
        Failure::input(format!(
            "{}: unknown path '{wanted}'; nearest: {}",
            self.describe(),
            nearest.join(", ")
        ))
    }
}

/// `text` as JSON, or else as a string.
pub fn parse_value(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|_| Value::String(text.to_owned()))
}

/// Each `PATH=VALUE` of `specs`.
///
/// # Errors
/// The first that does not parse.
pub fn parse_all(specs: &[String]) -> Result<Vec<Setting>, Failure> {
    specs.iter().map(|s| Setting::parse(s)).collect()
}

/// `base` with `settings` applied in order, validated by the core, and which settings applied
/// (all of them in [`Scope::One`]; in [`Scope::Many`] a swarm alias skips a controller without a
/// swarm).
///
/// # Errors
/// An unknown path (naming the nearest ones), a value the core rejects (naming the setting), or,
/// in [`Scope::One`], a swarm alias on a controller without a swarm.
pub fn apply(
    base: &ExperimentConfig,
    settings: &[Setting],
    scope: Scope,
) -> Result<(ExperimentConfig, Vec<bool>), Failure> {
    if settings.is_empty() {
        return Ok((base.clone(), Vec::new()));
    }
    let mut json = serde_json::to_value(base).map_err(|e| Failure::runtime(e.to_string()))?;
    let mut applied = Vec::with_capacity(settings.len());
    // The first setting after which the configuration stayed invalid: the one to blame if it
    // is still invalid at the end (a setting may be invalid only until a later one); `None`
    // inside when the base was invalid already.
    let mut invalid_since = base.validate().is_err().then_some(None);
    for (i, setting) in settings.iter().enumerate() {
        let before = json.clone();
        let inserted = match setting.write(&mut json, scope)? {
            Written::Skipped => {
                applied.push(false);
                continue;
            }
            Written::Applied(inserted) => inserted,
        };
        applied.push(true);
        let config: ExperimentConfig = serde_json::from_value(json.clone()).map_err(|e| {
            let message = e.to_string();
            if inserted.is_some() && message.contains("unknown field") {
                setting.unknown_path(&before)
            } else {
                Failure::input(format!("{}: {message}", setting.describe()))
            }
        })?;
        if let Some(path) = inserted
            && !setting.value.is_null()
        {
            // A field the core does not read (and so does not print back) is not a field.
            let back =
                serde_json::to_value(&config).map_err(|e| Failure::runtime(e.to_string()))?;
            if lookup(&back, &path).is_none() {
                return Err(setting.unknown_path(&before));
            }
        }
        match config.validate() {
            Ok(()) => invalid_since = None,
            Err(_) => {
                invalid_since.get_or_insert(Some(i));
            }
        }
    }
    let config =
        ExperimentConfig::from_json(&json.to_string()).map_err(|e| match invalid_since {
            Some(Some(i)) => Failure::input(format!("{}: {e}", settings[i].describe())),
            _ => Failure::input(e.to_string()),
        })?;
    Ok((config, applied))
}

/// Applies `settings` to each of `configs` in [`Scope::Many`].
///
/// # Errors
/// As [`apply`], and a setting that applies to none of the configurations.
pub fn apply_to_all<'a>(
    configs: impl IntoIterator<Item = &'a mut ExperimentConfig>,
    settings: &[Setting],
) -> Result<(), Failure> {
    if settings.is_empty() {
        return Ok(());
    }
    let mut used = vec![false; settings.len()];
    for config in configs {
        let (changed, applied) = apply(config, settings, Scope::Many).map_err(|f| Failure {
            message: format!(
                "{} on {}: {}",
                config.controller.name(),
                config.task.name(),
                f.message
            ),
            code: f.code,
        })?;
        *config = changed;
        for (u, a) in used.iter_mut().zip(applied) {
            *u |= a;
        }
    }
    match used.iter().position(|u| !u) {
        Some(i) => Err(Failure::input(format!(
            "{}: no controller here has a swarm",
            settings[i].describe()
        ))),
        None => Ok(()),
    }
}

/// Writes `value` at `path`; `Ok(Some(path))` if the last field had to be added, `Err` if the
/// path leads nowhere.
fn write_at(json: &mut Value, path: &[String], value: Value) -> Result<Option<Vec<String>>, ()> {
    let Some((last, parents)) = path.split_last() else {
        return Err(());
    };
    let mut node = json;
    for segment in parents {
        node = match node {
            Value::Object(map) => map.get_mut(segment).ok_or(())?,
            Value::Array(items) => {
                let index: usize = segment.parse().map_err(|_| ())?;
                items.get_mut(index).ok_or(())?
            }
            _ => return Err(()),
        };
        if node.is_null() {
            *node = Value::Object(Map::new());
        }
    }
    match node {
        Value::Object(map) => {
            let inserted = !map.contains_key(last);
            map.insert(last.clone(), value);
            Ok(inserted.then(|| path.to_vec()))
        }
        Value::Array(items) => {
            let index: usize = last.parse().map_err(|_| ())?;
            *items.get_mut(index).ok_or(())? = value;
            Ok(None)
        }
        _ => Err(()),
    }
}

/// The value at `path`, if any.
fn lookup<'a>(json: &'a Value, path: &[String]) -> Option<&'a Value> {
    path.iter().try_fold(json, |node, segment| match node {
        Value::Object(map) => map.get(segment),
        Value::Array(items) => items.get(segment.parse::<usize>().ok()?),
        _ => None,
    })
}

/// Every path under `node` (objects only, not into arrays) whose last field is `key`.
fn find_key(node: &Value, key: &str, prefix: &mut Vec<String>, found: &mut Vec<Vec<String>>) {
    if let Value::Object(map) = node {
        for (k, v) in map {
            prefix.push(k.clone());
            if k == key {
                found.push(prefix.clone());
            }
            find_key(v, key, prefix, found);
            prefix.pop();
        }
    }
}

/// Every dotted path of `json`'s objects, not into arrays.
fn all_paths(json: &Value, prefix: &str, out: &mut Vec<String>) {
    if let Value::Object(map) = json {
        for (k, v) in map {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            all_paths(v, &path, out);
            out.push(path);
        }
    }
}

/// The `count` paths of `json` (and aliases) nearest to `wanted` by edit distance.
fn nearest_paths(json: &Value, wanted: &str, count: usize) -> Vec<String> {
    let mut candidates = Vec::new();
    all_paths(json, "", &mut candidates);
    candidates.extend(ALIASES.iter().map(|a| (*a).to_owned()));
    // A bare name may be a field anywhere: compare it with each path's last field too.
    let bare = !wanted.contains('.');
    let mut scored: Vec<(usize, String)> = candidates
        .into_iter()
        .map(|c| {
            let mut score = edit_distance(wanted, &c);
            if bare {
                let last = c.rsplit('.').next().unwrap_or(&c);
                score = score.min(edit_distance(wanted, last) + 1);
            }
            (score, c)
        })
        .collect();
    scored.sort();
    scored.dedup_by(|a, b| a.1 == b.1);
    scored.into_iter().take(count).map(|(_, c)| c).collect()
}

/// Levenshtein distance, in characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let up = row[j + 1];
            row[j + 1] = (diagonal + usize::from(ca != *cb))
                .min(up + 1)
                .min(row[j] + 1);
            diagonal = up;
        }
    }
    row[b.len()]
}

#[cfg(test)]
mod tests {
    use cdcr_core::experiment::ControllerSpec;
    use cdcr_core::plant::PlantConfig;
    use cdcr_core::trajectory::Task;

    use super::*;

    fn base(controller: &str) -> ExperimentConfig {
        ExperimentConfig::paper(
            Task::Circle,
            ControllerSpec::from_name(controller).expect("controller"),
            PlantConfig::ideal(),
            0,
        )
    }

    fn set(config: &ExperimentConfig, specs: &[&str]) -> Result<ExperimentConfig, Failure> {
        let specs: Vec<String> = specs.iter().map(|s| (*s).to_owned()).collect();
        apply(config, &parse_all(&specs)?, Scope::One).map(|(c, _)| c)
    }

    fn json(config: &ExperimentConfig) -> Value {
        serde_json::to_value(config).expect("json")
    }

    #[test]
    fn values_are_json_or_strings() {
        assert_eq!(parse_value("0.02"), Value::from(0.02));
        assert_eq!(parse_value("true"), Value::Bool(true));
        assert_eq!(parse_value("spiral"), Value::from("spiral"));
        assert_eq!(parse_value("[1, 2]"), serde_json::json!([1, 2]));
        assert!(Setting::parse("period").is_err());
        assert!(Setting::parse("plant..servo=1").is_err());
    }

    #[test]
    fn paths_and_aliases_set_the_printed_fields() {
        let c = set(
            &base("qpso-mpc"),
            &[
                "period=0.02",
                "md=2",
                "plant.servo.time_constant=0.05",
                "particles=20",
                "controller.weights.state.3=5",
            ],
        )
        .expect("valid");
        let j = json(&c);
        assert_eq!(j["period"], 0.02);
        assert_eq!(j["controller"]["horizon"]["control"], 2);
        assert_eq!(j["plant"]["servo"]["time_constant"], 0.05);
        assert_eq!(j["controller"]["solver"]["particles"], 20);
        assert_eq!(j["controller"]["weights"]["state"][3], 5.0);

        let n = set(&base("qpso-nmpc"), &["budget=5x7"]).expect("valid");
        let j = json(&n);
        assert_eq!(j["controller"]["qpso"]["particles"], 5);
        assert_eq!(j["controller"]["qpso"]["iterations"], 7);

        let t = set(
            &base("mpc"),
            &["task=spiral", "controller=pso-mpc", "plant=lab"],
        )
        .expect("valid");
        assert_eq!(t.task, Task::Spiral);
        assert!((t.period - Task::Spiral.paper_period()).abs() < 1e-15);
        assert_eq!(t.controller.name(), "pso-mpc");
        assert_eq!(t.plant, PlantConfig::lab());
    }

    #[test]
    fn unknown_paths_name_the_nearest() {
        let e = set(&base("qpso-mpc"), &["controller.horizon.contrl=2"]).expect_err("unknown");
        assert_eq!(e.code, 2);
        assert!(
            e.message.contains("controller.horizon.contrl")
                && e.message.contains("controller.horizon.control"),
            "{}",
            e.message
        );
        // A root field the core rejects, and a path through nothing.
        let e = set(&base("qpso-mpc"), &["perod=0.02"]).expect_err("unknown");
        assert!(e.message.contains("nearest: period"), "{}", e.message);
        let e = set(&base("qpso-mpc"), &["plant.sevro.time_constant=1"]).expect_err("unknown");
        assert!(
            e.message.contains("plant.servo.time_constant"),
            "{}",
            e.message
        );
        let e = set(&base("qpso-mpc"), &["controller.weights.state.9=1"]).expect_err("index");
        assert!(e.message.contains("unknown path"), "{}", e.message);
    }

    #[test]
    fn bad_values_name_the_setting() {
        let e = set(&base("qpso-mpc"), &["period=-1"]).expect_err("invalid");
        assert!(e.message.starts_with("period=-1:"), "{}", e.message);
        let e = set(&base("qpso-mpc"), &["period=abc"]).expect_err("type");
        assert!(e.message.starts_with("period=abc:"), "{}", e.message);
        let e = set(&base("qpso-mpc"), &["controller=lqr"]).expect_err("name");
        assert!(e.message.contains("lqr"), "{}", e.message);
        let e = set(&base("mpc"), &["particles=20"]).expect_err("no swarm");
        assert!(
            e.message.contains("mpc controller has no swarm"),
            "{}",
            e.message
        );
        // Invalid only in between is fine: Md > Mq after the first, not after the second.
        let c = set(&base("qpso-mpc"), &["md=30", "mq=40"]).expect("valid at the end");
        assert_eq!(c.controller.horizon().control, 30);
        let e = set(&base("qpso-mpc"), &["mq=40", "md=50"]).expect_err("invalid");
        assert!(e.message.starts_with("md=50:"), "{}", e.message);
    }

    #[test]
    fn many_skips_swarm_aliases_without_a_swarm() {
        let settings = parse_all(&["particles=7".to_owned()]).expect("parse");
        let (c, applied) = apply(&base("mpc"), &settings, Scope::Many).expect("skipped");
        assert_eq!(applied, vec![false]);
        assert_eq!(c, base("mpc"));
        let mut configs = [base("mpc"), base("pso-mpc")];
        apply_to_all(configs.iter_mut(), &settings).expect("one applies");
        assert_eq!(json(&configs[1])["controller"]["solver"]["particles"], 7);
        let mut configs = [base("mpc")];
        assert!(apply_to_all(configs.iter_mut(), &settings).is_err());
    }

    #[test]
    fn edit_distance_counts_edits() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("same", "same"), 0);
    }
}
