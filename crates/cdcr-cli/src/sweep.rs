//! `cdcr sweep`: a grid of experiments (the Cartesian product of axes, seeds innermost) run in
//! parallel, deterministically, into a directory of CSV, JSON and Markdown; `--shard I/N` runs a
//! slice of it and `cdcr sweep merge` joins the slices into what the unsharded sweep writes.
//! `docs/sweep.md` describes the axes, the files and the recipes.
//!
//! Each run's configuration is the base (`--config` or the default, then `--task`,
//! `--controller`, `--plant`, `--seed`), then the axes that replace a whole part (`task`,
//! `controller`, `plant`), then the other axes in the order given, then the seed, then `--set`:
//! all through [`crate::set`], so the core validates every configuration before anything runs.

use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};
use std::time::Instant;

use cdcr_core::experiment::{self, ExperimentConfig, Metrics, RunLog};
use clap::{Args, Subcommand};
use serde::de::{IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::{Map, Value};

use crate::Failure;
use crate::run::wall_clock;
use crate::set::{self, Scope, Setting};

/// Arguments of `cdcr sweep`.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    command: Option<SweepCommand>,
    #[command(flatten)]
    grid: GridArgs,
}

#[derive(Subcommand)]
enum SweepCommand {
    /// Joins the directories of `--shard` runs into what the unsharded sweep writes.
    Merge(MergeArgs),
}

#[derive(Args)]
struct GridArgs {
    /// An axis: a dotted path or an alias and its values, comma-separated (md=1,2,5;
    /// controller=qpso-mpc,mpc; budget=5x5,10x10; seeds=10 for seeds 0..9). Repeatable.
    #[arg(long = "axis", value_name = "PATH=V1,V2,…")]
    axes: Vec<String>,
    /// Override a field of every run's configuration (applied after the axes). Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    set: Vec<String>,
    /// Base configuration (JSON, as printed by `cdcr run --print-config`).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Base task: setpoint, circle, cardioid, polyline or spiral (default circle, or the config's).
    #[arg(long)]
    task: Option<String>,
    /// Base controller: mpc, pso-mpc, qpso-mpc or qpso-nmpc (default qpso-mpc, or the config's).
    #[arg(long)]
    controller: Option<String>,
    /// Base plant preset: ideal, lab or lab-ekf (default ideal, or the config's).
    #[arg(long)]
    plant: Option<String>,
    /// Base seed, when no axis varies it (default 0, or the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Metrics of the Markdown table, comma-separated (names of `cdcr run`'s JSON).
    #[arg(long, value_delimiter = ',', default_value = "mean_error_cm")]
    metrics: Vec<String>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// Run only runs r with r mod N = I − 1 (I from 1 to N), e.g. 2/8.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Output directory (created if needed; its sweep files are overwritten).
    #[arg(long, value_name = "DIR", required = true)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct MergeArgs {
    /// The directories `--shard` runs wrote, in any order.
    #[arg(required = true, value_name = "DIR")]
    dirs: Vec<PathBuf>,
    /// Output directory.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Metrics of the Markdown table (default: the shards').
    #[arg(long, value_delimiter = ',')]
    metrics: Option<Vec<String>>,
}

/// The file format's name and version in `runs.json`.
const FORMAT: &str = "cdcr-sweep";
const FORMAT_VERSION: u32 = 1;

/// Most runs one grid may have.
const MAX_RUNS: usize = 1_000_000;

/// Metrics whose names start with this are timings: they differ from run to run, so they go to
/// `timing.csv`, not into the deterministic files.
const TIMING_PREFIX: &str = "solver_time";

/// The grid, as `runs.json` records it: what every shard of one sweep shares.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Grid {
    /// The base configuration, before axes and `--set`.
    base: Value,
    /// The axes, slowest first (seeds apart).
    axes: Vec<AxisRecord>,
    /// The seeds of every cell, innermost.
    seeds: Vec<u64>,
    /// The `--set` overrides, as given.
    set: Vec<String>,
    /// The metrics of the Markdown table.
    metrics: Vec<String>,
    /// The metrics of each run, in `cdcr run`'s order, timings apart.
    metric_columns: Vec<String>,
    /// The timing metrics, in `timing.csv`.
    timing_columns: Vec<String>,
    /// Runs in the whole grid.
    runs: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct AxisRecord {
    name: String,
    values: Vec<Value>,
}

/// A slice of the grid: runs r with `r mod count = index − 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
struct Shard {
    index: usize,
    count: usize,
}

impl Shard {
    fn parse(text: &str) -> Result<Self, Failure> {
        let bad = || {
            Failure::input(format!(
                "--shard {text}: expected I/N with 1 ≤ I ≤ N, e.g. 2/8"
            ))
        };
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if index == 0 || index > count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }

    fn holds(self, run: usize) -> bool {
        run % self.count == self.index - 1
    }
}

/// One run's outcome, as `runs.json` records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RunRecord {
    run: usize,
    cell: usize,
    axes: Map<String, Value>,
    seed: u64,
    metrics: Option<Map<String, Value>>,
    error: Option<String>,
}

/// `runs.json`.
#[derive(Debug, Serialize, Deserialize)]
struct SweepFile {
    format: String,
    version: u32,
    grid: Grid,
    shard: Option<Shard>,
    runs: Vec<RunRecord>,
}

/// One axis: its name and one setting per value.
struct Axis {
    name: String,
    settings: Vec<Setting>,
}

/// Runs the grid, or merges shards.
///
/// # Errors
/// Bad input (exit 2) before anything runs; a failed run or an unwritable file (exit 1).
pub fn sweep(args: &SweepArgs) -> Result<String, Failure> {
    match &args.command {
        Some(SweepCommand::Merge(merge_args)) => merge(merge_args),
        None => run_grid(&args.grid),
    }
}

fn base_config(args: &GridArgs) -> Result<ExperimentConfig, Failure> {
    let config = crate::run::config_file_or_default(args.config.as_deref())?;
    let mut flags = Vec::new();
    for (name, value) in [
        ("task", &args.task),
        ("controller", &args.controller),
        ("plant", &args.plant),
    ] {
        if let Some(value) = value {
            // A name, even one that reads as JSON.
            let quoted = Value::String(value.clone()).to_string();
            flags.push(Setting::new(name, &quoted)?);
        }
    }
    if let Some(seed) = args.seed {
        flags.push(Setting::new("seed", &seed.to_string())?);
    }
    set::apply(&config, &flags, Scope::One).map(|(c, _)| c)
}

/// Splits `text` at the commas outside brackets, braces and quotes.
fn split_values(text: &str) -> Vec<String> {
    let (mut parts, mut current, mut depth, mut quoted, mut escaped) =
        (Vec::new(), String::new(), 0_i32, false, false);
    for c in text.chars() {
        match c {
            _ if escaped => escaped = false,
            '\\' if quoted => escaped = true,
            '"' => quoted = !quoted,
            '[' | '{' if !quoted => depth += 1,
            ']' | '}' if !quoted => depth -= 1,
            ',' if !quoted && depth == 0 => {
                parts.push(std::mem::take(&mut current));
                continue;
            }
            _ => {}
        }
        current.push(c);
    }
    parts.push(current);
    parts.into_iter().map(|p| p.trim().to_owned()).collect()
}

/// The axes and the seeds of `specs`.
fn parse_axes(specs: &[String], base_seed: u64) -> Result<(Vec<Axis>, Vec<u64>), Failure> {
    let mut axes: Vec<Axis> = Vec::new();
    let mut seeds = None;
    for spec in specs {
        let (name, list) = spec.split_once('=').ok_or_else(|| {
            Failure::input(format!(
                "--axis {spec}: expected PATH=V1,V2,…, e.g. md=1,2,5"
            ))
        })?;
        let name = name.trim();
        let values = split_values(list);
        if values.iter().any(String::is_empty) {
            return Err(Failure::input(format!("--axis {spec}: an empty value")));
        }
        if name == "seeds" || name == "seed" {
            if seeds.is_some() {
                return Err(Failure::input(format!("--axis {spec}: a second seed axis")));
            }
            let bad = |v: &str| {
                Failure::input(format!(
                    "--axis {spec}: '{v}' is not a non-negative integer"
                ))
            };
            let list: Vec<u64> = if name == "seeds" {
                let [count] = values.as_slice() else {
                    return Err(Failure::input(format!(
                        "--axis {spec}: seeds=K runs seeds 0..K−1; list seeds as seed=1,5,9"
                    )));
                };
                let count: u64 = count.parse().map_err(|_| bad(count))?;
                if count == 0 {
                    return Err(Failure::input(format!("--axis {spec}: at least one seed")));
                }
                (0..count).collect()
            } else {
                values
                    .iter()
                    .map(|v| v.parse().map_err(|_| bad(v)))
                    .collect::<Result<_, _>>()?
            };
            seeds = Some(list);
            continue;
        }
        let settings = values
            .iter()
            .map(|v| Setting::new(name, v))
            .collect::<Result<Vec<_>, _>>()?;
        let key = settings[0].key();
        if let Some(other) = axes.iter().find(|a| a.settings[0].key() == key) {
            return Err(Failure::input(format!(
                "--axis {name}: the same field as --axis {}",
                other.name
            )));
        }
        axes.push(Axis {
            name: name.to_owned(),
            settings,
        });
    }
    Ok((axes, seeds.unwrap_or_else(|| vec![base_seed])))
}

/// The keys of a JSON object, in the order of `text`.
fn key_order(text: &str) -> Result<Vec<String>, serde_json::Error> {
    struct Keys(Vec<String>);
    struct KeysVisitor;
    impl<'de> Visitor<'de> for KeysVisitor {
        type Value = Keys;
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a JSON object")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Keys, A::Error> {
            let mut keys = Vec::new();
            while let Some((key, IgnoredAny)) = map.next_entry::<String, IgnoredAny>()? {
                keys.push(key);
            }
            Ok(Keys(keys))
        }
    }
    impl<'de> Deserialize<'de> for Keys {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            d.deserialize_map(KeysVisitor)
        }
    }
    serde_json::from_str::<Keys>(text).map(|k| k.0)
}

/// The metrics of `cdcr run`'s JSON.
struct MetricNames {
    /// The names, in `cdcr run`'s order, timings apart.
    columns: Vec<String>,
    /// The timings' names.
    timing: Vec<String>,
    /// The metrics of an empty run, which show each one's type.
    probe: Map<String, Value>,
}

/// The metric names, from the metrics of an empty run of `config`.
fn metric_names(config: &ExperimentConfig) -> Result<MetricNames, Failure> {
    let probe = Metrics::of(config, &RunLog::for_run(config, 0));
    let text = serde_json::to_string(&probe).map_err(|e| Failure::runtime(e.to_string()))?;
    let keys = key_order(&text).map_err(|e| Failure::runtime(e.to_string()))?;
    let Ok(Value::Object(values)) = serde_json::to_value(&probe) else {
        return Err(Failure::runtime("metrics are not a JSON object"));
    };
    let (timing, columns) = keys.into_iter().partition(|k| k.starts_with(TIMING_PREFIX));
    Ok(MetricNames {
        columns,
        timing,
        probe: values,
    })
}

/// Checks the names of `--metrics`.
fn check_metrics(
    wanted: &[String],
    metric_columns: &[String],
    timing: &[String],
    probe: &Map<String, Value>,
) -> Result<(), Failure> {
    for name in wanted {
        if timing.contains(name) {
            return Err(Failure::input(format!(
                "--metrics {name}: a timing, which differs from run to run; it is in timing.csv"
            )));
        }
        if !metric_columns.contains(name) {
            return Err(Failure::input(format!(
                "--metrics {name}: unknown metric; expected one of {}",
                metric_columns.join(", ")
            )));
        }
        if probe.get(name).is_some_and(Value::is_string) {
            return Err(Failure::input(format!("--metrics {name}: not a number")));
        }
    }
    if wanted.is_empty() {
        return Err(Failure::input("--metrics: name at least one metric"));
    }
    Ok(())
}

/// A value as a CSV or Markdown cell: a string as itself, anything else as JSON.
fn display(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        Value::Null => String::new(),
        other => other.to_string(),
    }
}

/// The axis value indices of `cell`, the last axis fastest.
fn cell_indices(cell: usize, lengths: &[usize]) -> Vec<usize> {
    let mut rest = cell;
    let mut indices = vec![0; lengths.len()];
    for (i, len) in lengths.iter().enumerate().rev() {
        indices[i] = rest % len;
        rest /= len;
    }
    indices
}

/// A run to do: its index, cell, axis values, seed and configuration.
struct Job {
    run: usize,
    cell: usize,
    axes: Map<String, Value>,
    seed: u64,
    config: ExperimentConfig,
}

/// What a run gave: its metrics and timings, or why it failed.
type Outcome = Result<(Map<String, Value>, Map<String, Value>, f64), String>;

fn run_grid(args: &GridArgs) -> Result<String, Failure> {
    let out = args
        .out
        .as_ref()
        .ok_or_else(|| Failure::input("--out DIR is required"))?;
    let base = base_config(args)?;
    let (axes, seeds) = parse_axes(&args.axes, base.seed)?;
    let overrides = set::parse_all(&args.set)?;
    for setting in &overrides {
        let key = setting.key();
        if key == "seed" {
            return Err(Failure::input(format!(
                "--set {}: the seed is the sweep's own; use --seed S or --axis seed=…",
                setting.name()
            )));
        }
        if let Some(axis) = axes.iter().find(|a| a.settings[0].key() == key) {
            return Err(Failure::input(format!(
                "--set {}: the same field as --axis {}",
                setting.name(),
                axis.name
            )));
        }
    }
    let shard = args.shard.as_deref().map(Shard::parse).transpose()?;
    let MetricNames {
        columns: metric_columns,
        timing: timing_columns,
        probe,
    } = metric_names(&base)?;
    check_metrics(&args.metrics, &metric_columns, &timing_columns, &probe)?;

    let lengths: Vec<usize> = axes.iter().map(|a| a.settings.len()).collect();
    let cells = lengths
        .iter()
        .try_fold(1_usize, |n, &len| n.checked_mul(len))
        .filter(|&n| n <= MAX_RUNS);
    let total = cells
        .and_then(|c| c.checked_mul(seeds.len()))
        .filter(|&n| n <= MAX_RUNS)
        .ok_or_else(|| Failure::input(format!("the grid has more than {MAX_RUNS} runs")))?;

    // Axes that replace a whole part of the configuration apply first, so the others refine it.
    let mut order: Vec<usize> = (0..axes.len()).collect();
    order.sort_by_key(|&a| !axes[a].settings[0].replaces_part());
    let mut used = vec![false; axes.len() + overrides.len()];
    let mut jobs = Vec::new();
    for run in 0..total {
        let cell = run / seeds.len();
        let seed = seeds[run % seeds.len()];
        let indices = cell_indices(cell, &lengths);
        let mut settings: Vec<Setting> = order
            .iter()
            .map(|&a| axes[a].settings[indices[a]].clone())
            .collect();
        settings.push(Setting::new("seed", &seed.to_string())?);
        settings.extend(overrides.iter().cloned());
        let mut values = Map::new();
        for (axis, &i) in axes.iter().zip(&indices) {
            values.insert(axis.name.clone(), axis.settings[i].value().clone());
        }
        let (config, applied) = set::apply(&base, &settings, Scope::Many).map_err(|f| {
            let mut where_ = values
                .iter()
                .map(|(k, v)| format!("{k}={}", display(v)))
                .collect::<Vec<_>>();
            where_.push(format!("seed={seed}"));
            Failure::input(format!("run {run} ({}): {}", where_.join(", "), f.message))
        })?;
        for (k, &a) in order.iter().enumerate() {
            used[a] |= applied[k];
        }
        for (k, u) in used[axes.len()..].iter_mut().enumerate() {
            *u |= applied[order.len() + 1 + k];
        }
        if shard.is_none_or(|s| s.holds(run)) {
            jobs.push(Job {
                run,
                cell,
                axes: values,
                seed,
                config,
            });
        }
    }
    if let Some(i) = used.iter().position(|u| !u) {
        let name = if i < axes.len() {
            format!("--axis {}", axes[i].name)
        } else {
            format!("--set {}", overrides[i - axes.len()].name())
        };
        return Err(Failure::input(format!(
            "{name}: no controller of the grid has a swarm"
        )));
    }

    let outcomes = run_parallel(&jobs, args.threads);
    let mut runs = Vec::with_capacity(jobs.len());
    let mut timing = Vec::with_capacity(jobs.len());
    for (job, outcome) in jobs.into_iter().zip(outcomes) {
        let (metrics, error) = match outcome {
            Ok((metrics, times, wall)) => {
                let mut row = format!("{},{wall:.6}", job.run);
                for name in &timing_columns {
                    let _ = write!(row, ",{}", times.get(name).map(display).unwrap_or_default());
                }
                timing.push(row);
                (Some(metrics), None)
            }
            Err(e) => {
                timing.push(format!("{},{}", job.run, ",".repeat(timing_columns.len())));
                (None, Some(e))
            }
        };
        runs.push(RunRecord {
            run: job.run,
            cell: job.cell,
            axes: job.axes,
            seed: job.seed,
            metrics,
            error,
        });
    }
    let grid = Grid {
        base: serde_json::to_value(&base).map_err(|e| Failure::runtime(e.to_string()))?,
        axes: axes
            .iter()
            .map(|a| AxisRecord {
                name: a.name.clone(),
                values: a.settings.iter().map(|s| s.value().clone()).collect(),
            })
            .collect(),
        seeds,
        set: args.set.clone(),
        metrics: args.metrics.clone(),
        metric_columns,
        timing_columns,
        runs: total,
    };
    let file = SweepFile {
        format: FORMAT.to_owned(),
        version: FORMAT_VERSION,
        grid,
        shard,
        runs,
    };
    write_outputs(out, &file, &timing)
}

/// Runs every job on `threads` workers (default one per core), in any order, each result in
/// its job's place.
fn run_parallel(jobs: &[Job], threads: Option<usize>) -> Vec<Outcome> {
    crate::parallel::run_all(jobs, threads, |job| run_one(&job.config))
        .into_iter()
        .map(|o| o.unwrap_or_else(|| Err("the run did not finish (a worker panicked)".into())))
        .collect()
}

/// One run: its metrics split into the deterministic ones and the timings, and its wall time, s.
fn run_one(config: &ExperimentConfig) -> Outcome {
    let start = Instant::now();
    let (_, metrics) = experiment::run(config, &mut wall_clock()).map_err(|e| e.to_string())?;
    let wall = start.elapsed().as_secs_f64();
    let Ok(Value::Object(all)) = serde_json::to_value(&metrics) else {
        return Err("metrics are not a JSON object".into());
    };
    let (timing, metrics) = all
        .into_iter()
        .partition::<Map<String, Value>, _>(|(k, _)| k.starts_with(TIMING_PREFIX));
    Ok((metrics, timing, wall))
}

/// A CSV field, quoted if it must be.
fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

/// `runs.csv`: one row per run.
fn runs_csv(file: &SweepFile) -> String {
    let grid = &file.grid;
    let fixed = ["run", "cell", "seed", "error"];
    let axis_names: Vec<&str> = grid.axes.iter().map(|a| a.name.as_str()).collect();
    let mut header: Vec<String> = vec!["run".into(), "cell".into()];
    header.extend(axis_names.iter().map(|n| (*n).to_owned()));
    header.push("seed".into());
    for name in &grid.metric_columns {
        // A metric named like an axis (`controller`, `task`) keeps its own column.
        if axis_names.contains(&name.as_str()) || fixed.contains(&name.as_str()) {
            header.push(format!("metric.{name}"));
        } else {
            header.push(name.clone());
        }
    }
    header.push("error".into());
    let mut out = header
        .iter()
        .map(|h| csv_field(h))
        .collect::<Vec<_>>()
        .join(",");
    out.push('\n');
    for r in &file.runs {
        let mut row = vec![r.run.to_string(), r.cell.to_string()];
        row.extend(
            axis_names
                .iter()
                .map(|n| r.axes.get(*n).map(display).unwrap_or_default()),
        );
        row.push(r.seed.to_string());
        for name in &grid.metric_columns {
            row.push(
                r.metrics
                    .as_ref()
                    .and_then(|m| m.get(name))
                    .map(display)
                    .unwrap_or_default(),
            );
        }
        row.push(r.error.clone().unwrap_or_default());
        out.push_str(
            &row.iter()
                .map(|f| csv_field(f))
                .collect::<Vec<_>>()
                .join(","),
        );
        out.push('\n');
    }
    out
}

/// Mean and sample standard deviation (0 for one value).
fn mean_std(values: &[f64]) -> (f64, f64) {
    #[allow(clippy::cast_precision_loss)]
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// Three decimals, or three significant digits in scientific form when that would hide the value.
fn number(x: f64) -> String {
    if x != 0.0 && (x.abs() < 0.01 || x.abs() >= 1e6) {
        format!("{x:.2e}")
    } else {
        format!("{x:.3}")
    }
}

/// The seeds, as a range when they are one.
fn seed_list(seeds: &[u64]) -> String {
    match seeds {
        [one] => format!("seed {one}"),
        [first, .., last] if seeds.windows(2).all(|w| w[1] == w[0] + 1) => {
            format!("seeds {first}–{last}")
        }
        _ => format!(
            "seeds {}",
            seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// `summary.md`: mean ± std over seeds per cell of the chosen metrics.
fn summary(file: &SweepFile) -> String {
    let grid = &file.grid;
    let cells = grid.runs / grid.seeds.len().max(1);
    let mut out = String::new();
    let _ = write!(
        out,
        "Sweep of {} runs: {} cells × {} ({}); mean ± sample std over the seeds of each cell.",
        grid.runs,
        cells,
        grid.seeds.len(),
        seed_list(&grid.seeds)
    );
    if !grid.set.is_empty() {
        let _ = write!(
            out,
            " Overrides: {}.",
            grid.set
                .iter()
                .map(|s| format!("`{s}`"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Some(shard) = file.shard {
        let _ = write!(
            out,
            " Shard {}/{}: runs r with r mod {} = {}.",
            shard.index,
            shard.count,
            shard.count,
            shard.index - 1
        );
    }
    out.push_str("\n\n");
    let escape = |s: String| s.replace('|', "\\|");
    let mut header: Vec<String> = grid.axes.iter().map(|a| escape(a.name.clone())).collect();
    header.push("runs".into());
    header.extend(grid.metrics.iter().cloned());
    let _ = writeln!(out, "| {} |", header.join(" | "));
    let _ = writeln!(out, "|{}", "---|".repeat(header.len()));
    let lengths: Vec<usize> = grid.axes.iter().map(|a| a.values.len()).collect();
    let mut by_cell: Vec<Vec<&RunRecord>> = vec![Vec::new(); cells];
    for r in &file.runs {
        if let Some(c) = by_cell.get_mut(r.cell) {
            c.push(r);
        }
    }
    for (cell, runs) in by_cell.iter().enumerate() {
        if runs.is_empty() {
            continue;
        }
        let mut row: Vec<String> = cell_indices(cell, &lengths)
            .iter()
            .zip(&grid.axes)
            .map(|(&i, a)| escape(display(&a.values[i])))
            .collect();
        let done: Vec<&Map<String, Value>> =
            runs.iter().filter_map(|r| r.metrics.as_ref()).collect();
        let failed = runs.len() - done.len();
        row.push(if failed == 0 {
            done.len().to_string()
        } else {
            format!("{} ({failed} failed)", done.len())
        });
        for name in &grid.metrics {
            let values: Vec<f64> = done.iter().filter_map(|m| m.get(name)?.as_f64()).collect();
            row.push(if values.is_empty() {
                "–".into()
            } else {
                let (mean, std) = mean_std(&values);
                let mut text = format!("{} ± {}", number(mean), number(std));
                if values.len() < done.len() {
                    let _ = write!(text, " ({} of {})", values.len(), done.len());
                }
                text
            });
        }
        let _ = writeln!(out, "| {} |", row.join(" | "));
    }
    out
}

/// Writes `runs.csv`, `runs.json`, `summary.md` and `timing.csv` (rows in run order) into `dir`,
/// and returns the summary. Failed runs are written too, then reported (exit 1).
fn write_outputs(dir: &Path, file: &SweepFile, timing: &[String]) -> Result<String, Failure> {
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text)
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", path.display())))
    };
    std::fs::create_dir_all(dir)
        .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", dir.display())))?;
    let json = serde_json::to_string_pretty(file).map_err(|e| Failure::runtime(e.to_string()))?;
    let summary = summary(file);
    write("runs.csv", &runs_csv(file))?;
    write("runs.json", &(json + "\n"))?;
    write("summary.md", &summary)?;
    let mut timing_text = timing_header(&file.grid);
    for row in timing {
        timing_text.push_str(row);
        timing_text.push('\n');
    }
    write("timing.csv", &timing_text)?;
    let failed: Vec<&RunRecord> = file.runs.iter().filter(|r| r.error.is_some()).collect();
    if let Some(first) = failed.first() {
        return Err(Failure::runtime(format!(
            "{} of {} runs failed (written to {}), first run {}: {}",
            failed.len(),
            file.runs.len(),
            dir.display(),
            first.run,
            first.error.as_deref().unwrap_or_default()
        )));
    }
    Ok(summary.trim_end().to_owned())
}

fn timing_header(grid: &Grid) -> String {
    let mut header = String::from("run,wall_time_s");
    for name in &grid.timing_columns {
        let _ = write!(header, ",{name}");
    }
    header.push('\n');
    header
}

/// `cdcr sweep merge`: the shards' runs in run order, checked to be one grid, each run once.
fn merge(args: &MergeArgs) -> Result<String, Failure> {
    let mut grid: Option<Grid> = None;
    let mut runs: Vec<Option<RunRecord>> = Vec::new();
    let mut timing: Vec<Option<String>> = Vec::new();
    for dir in &args.dirs {
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read_to_string(&path)
                .map_err(|e| Failure::input(format!("cannot read {}: {e}", path.display())))
        };
        let file: SweepFile = serde_json::from_str(&read("runs.json")?).map_err(|e| {
            Failure::input(format!("{}: not a sweep's runs.json: {e}", dir.display()))
        })?;
        if file.format != FORMAT || file.version != FORMAT_VERSION {
            return Err(Failure::input(format!(
                "{}: format {} version {}, expected {FORMAT} version {FORMAT_VERSION}",
                dir.display(),
                file.format,
                file.version
            )));
        }
        match &grid {
            None => {
                runs = vec![None; file.grid.runs];
                timing = vec![None; file.grid.runs];
                grid = Some(file.grid.clone());
            }
            Some(g) if *g != file.grid => {
                return Err(Failure::input(format!(
                    "{}: another grid than {} (axes, seeds, --set, base or metrics differ)",
                    dir.display(),
                    args.dirs[0].display()
                )));
            }
            Some(_) => {}
        }
        for record in file.runs {
            let slot = runs.get_mut(record.run).ok_or_else(|| {
                Failure::input(format!(
                    "{}: run {} is outside the grid",
                    dir.display(),
                    record.run
                ))
            })?;
            if slot.is_some() {
                return Err(Failure::input(format!(
                    "{}: run {} is in two of the directories",
                    dir.display(),
                    record.run
                )));
            }
            *slot = Some(record);
        }
        let text = read("timing.csv")?;
        let mut lines = text.lines();
        for line in lines.by_ref().skip(1) {
            let run: Option<usize> = line.split(',').next().and_then(|r| r.parse().ok());
            match run.and_then(|r| timing.get_mut(r)) {
                Some(slot) => *slot = Some(line.to_owned()),
                None => {
                    return Err(Failure::input(format!(
                        "{}: timing.csv: bad row '{line}'",
                        dir.display()
                    )));
                }
            }
        }
    }
    let mut grid = grid.ok_or_else(|| Failure::input("merge: name the shard directories"))?;
    let missing: Vec<usize> = (0..runs.len())
        .filter(|&r| runs[r].is_none() || timing[r].is_none())
        .collect();
    if !missing.is_empty() {
        let shown: Vec<String> = missing.iter().take(5).map(usize::to_string).collect();
        return Err(Failure::input(format!(
            "merge: {} of {} runs are missing (runs {}{}): merge every shard",
            missing.len(),
            runs.len(),
            shown.join(", "),
            if missing.len() > 5 { ", …" } else { "" }
        )));
    }
    if let Some(metrics) = &args.metrics {
        let probe = Map::new();
        check_metrics(metrics, &grid.metric_columns, &grid.timing_columns, &probe)?;
        grid.metrics.clone_from(metrics);
    }
    let file = SweepFile {
        format: FORMAT.to_owned(),
        version: FORMAT_VERSION,
        grid,
        shard: None,
        runs: runs.into_iter().flatten().collect(),
    };
    let timing: Vec<String> = timing.into_iter().flatten().collect();
    write_outputs(&args.out, &file, &timing)
}

#[cfg(test)]
mod tests {
    use cdcr_core::experiment::ControllerSpec;

    use super::*;

    #[test]
    fn values_split_at_top_level_commas() {
        assert_eq!(split_values("1,2, 5"), ["1", "2", "5"]);
        assert_eq!(split_values("[1,2],[3,4]"), ["[1,2]", "[3,4]"]);
        assert_eq!(
            split_values(r#"{"a":1,"b":"x,y"},qpso-mpc"#),
            [r#"{"a":1,"b":"x,y"}"#, "qpso-mpc"]
        );
    }

    #[test]
    fn shards_interleave_and_cover_the_grid() {
        let shards: Vec<Shard> = (1..=3)
            .map(|i| Shard::parse(&format!("{i}/3")).expect("shard"))
            .collect();
        for run in 0..10 {
            assert_eq!(shards.iter().filter(|s| s.holds(run)).count(), 1);
        }
        assert!(shards[1].holds(4));
        for bad in ["0/3", "4/3", "1", "a/b", "1/0"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn cells_count_the_last_axis_fastest() {
        assert_eq!(cell_indices(0, &[2, 3]), [0, 0]);
        assert_eq!(cell_indices(1, &[2, 3]), [0, 1]);
        assert_eq!(cell_indices(3, &[2, 3]), [1, 0]);
        assert_eq!(cell_indices(5, &[2, 3]), [1, 2]);
        assert!(cell_indices(0, &[]).is_empty());
    }

    #[test]
    fn metric_names_keep_the_run_order_and_set_timings_apart() {
        let config = ExperimentConfig::paper(
            cdcr_core::trajectory::Task::Circle,
            ControllerSpec::from_name("mpc").expect("mpc"),
            cdcr_core::plant::PlantConfig::ideal(),
            0,
        );
        let MetricNames {
            columns: metrics,
            timing,
            ..
        } = metric_names(&config).expect("names");
        assert_eq!(metrics[0], "controller");
        assert!(
            metrics.iter().position(|m| m == "mean_error_cm")
                < metrics.iter().position(|m| m == "max_error_cm")
        );
        assert!(timing.iter().all(|t| t.starts_with(TIMING_PREFIX)) && !timing.is_empty());
        assert!(!metrics.iter().any(|m| m.starts_with(TIMING_PREFIX)));
    }

    #[test]
    fn csv_fields_are_quoted_when_needed() {
        assert_eq!(csv_field("plain"), "plain");
        assert_eq!(csv_field("[1,2]"), "\"[1,2]\"");
        assert_eq!(csv_field("say \"hi\""), "\"say \"\"hi\"\"\"");
    }

    #[test]
    fn seed_lists_read_as_ranges() {
        assert_eq!(seed_list(&[0]), "seed 0");
        assert_eq!(seed_list(&[0, 1, 2]), "seeds 0–2");
        assert_eq!(seed_list(&[1, 5]), "seeds 1, 5");
    }
}
