//! `cdcr run`: one experiment.

use std::path::PathBuf;
use std::time::{Instant, SystemTime};

use cdcr_core::experiment::{self, ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::share;
use cdcr_core::trajectory::Task;
use clap::Args;

use crate::Failure;

/// Arguments of `cdcr run`.
#[derive(Args)]
pub struct RunArgs {
    /// Task: setpoint, circle, cardioid, polyline or spiral (default circle, or the config's).
    #[arg(long)]
    task: Option<String>,
    /// Controller: mpc, pso-mpc, qpso-mpc or qpso-nmpc (default qpso-mpc, or the config's).
    #[arg(long)]
    controller: Option<String>,
    /// Simulated robot preset: ideal, lab or lab-ekf (the lab rig with the paper's EKF); docs/plant.md (default ideal, or the config's).
    #[arg(long)]
    plant: Option<String>,
    /// Seed of every random number (default 0, or the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Sampling period, s (default: the paper's for the task).
    #[arg(long, allow_negative_numbers = true)]
    period: Option<f64>,
    /// Duration, s (default: the task's natural duration).
    #[arg(long, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Start one swarm particle at the previous step's solution.
    #[arg(long)]
    warm_start: bool,
    /// Experiment configuration (JSON, as printed by --print-config); flags override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Write the step log as CSV.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Add the solver time per step to the CSV (it differs from run to run).
    #[arg(long, requires = "csv")]
    csv_timing: bool,
    /// Write the run as MCAP (for Foxglove, Lichtblick, PlotJuggler; docs/protocol.md, "Runs
    /// as MCAP"): the measured tip is the simulated sensors' estimate, the truth the plant's.
    #[arg(long, value_name = "FILE")]
    mcap: Option<PathBuf>,
    /// Print the whole configuration as JSON instead of running it.
    #[arg(long)]
    print_config: bool,
    /// Override a field by its dotted path as --print-config prints it (or an alias: md,
    /// particles, budget=PxI, …), the value JSON or else a string; after the other flags.
    /// Repeatable. See docs/sweep.md.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    set: Vec<String>,
}

/// The task named `name`.
pub fn task(name: &str) -> Result<Task, Failure> {
    Task::from_name(name).ok_or_else(|| {
        Failure::input(format!(
            "unknown task '{name}': expected setpoint, circle, cardioid, polyline or spiral"
        ))
    })
}

/// The controller named `name`, at Table 1 settings.
pub fn controller(name: &str) -> Result<ControllerSpec, Failure> {
    ControllerSpec::from_name(name).ok_or_else(|| {
        Failure::input(format!(
            "unknown controller '{name}': expected {}",
            ControllerSpec::NAMES.join(", ")
        ))
    })
}

/// The plant preset named `name`.
pub fn plant(name: &str) -> Result<PlantConfig, Failure> {
    PlantConfig::preset(name).ok_or_else(|| {
        Failure::input(format!(
            "unknown plant '{name}': expected {}",
            PlantConfig::PRESETS.join(", ")
        ))
    })
}

/// The configuration the flags describe.
/// The configuration of `path` (JSON, as `--print-config` prints it), or the default the flags
/// start from: the circle, QPSO-MPC, the ideal plant, seed 0.
///
/// # Errors
/// A file that cannot be read or is not a valid configuration (exit code 2).
pub fn config_file_or_default(path: Option<&std::path::Path>) -> Result<ExperimentConfig, Failure> {
    match path {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| Failure::input(format!("cannot read {}: {e}", path.display())))?;
            ExperimentConfig::from_json(&text)
                .map_err(|e| Failure::input(format!("{}: {e}", path.display())))
        }
        None => Ok(ExperimentConfig::paper(
            Task::Circle,
            controller("qpso-mpc")?,
            PlantConfig::ideal(),
            0,
        )),
    }
}

pub fn config(args: &RunArgs) -> Result<ExperimentConfig, Failure> {
    let mut config = config_file_or_default(args.config.as_deref())?;
    if let Some(name) = &args.task {
        config.task = task(name)?;
        config.period = config.task.paper_period();
        config.duration = config.task.natural_duration();
    }
    if let Some(name) = &args.controller {
        config.controller = controller(name)?;
    }
    if let Some(name) = &args.plant {
        config.plant = plant(name)?;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(period) = args.period {
        config.period = period;
    }
    if let Some(duration) = args.duration {
        config.duration = duration;
    }
    if args.warm_start {
        config.controller.set_warm_start(true);
    }
    config
        .validate()
        .map_err(|e| Failure::input(e.to_string()))?;
    let settings = crate::set::parse_all(&args.set)?;
    Ok(crate::set::apply(&config, &settings, crate::set::Scope::One)?.0)
}

/// A wall clock in seconds since the first call.
pub fn wall_clock() -> impl FnMut() -> f64 {
    let start = Instant::now();
    move || start.elapsed().as_secs_f64()
}

/// Runs the experiment, writes the CSV if asked, returns the metrics JSON.
pub fn run(args: &RunArgs) -> Result<String, Failure> {
    let config = config(args)?;
    if args.print_config {
        return Ok(config.to_json());
    }
    let started_at = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let (log, metrics) = experiment::run(&config, &mut wall_clock())
        .map_err(|e| Failure::runtime(format!("run failed: {e}")))?;
    if let Some(path) = &args.csv {
        std::fs::write(path, log.to_csv(args.csv_timing))
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", path.display())))?;
    }
    if let Some(path) = &args.mcap {
        let record = cdcr_mcap::RunRecord::from_simulation(&config, &log, started_at);
        crate::export::write_mcap(&record, path)?;
    }
    serde_json::to_string_pretty(&metrics).map_err(|e| Failure::runtime(e.to_string()))
}

/// Arguments of `cdcr share`.
#[derive(Args)]
pub struct ShareArgs {
    /// Experiment configuration (JSON, as printed by `cdcr run --print-config`).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
}

/// Arguments of `cdcr replay`.
#[derive(Args)]
pub struct ReplayArgs {
    /// A shared experiment: a whole URL, or its query.
    url: String,
    /// Write the step log as CSV.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
}

/// The URL query of a configuration file.
pub fn share(args: &ShareArgs) -> Result<String, Failure> {
    let path = &args.config;
    let text = std::fs::read_to_string(path)
        .map_err(|e| Failure::input(format!("cannot read {}: {e}", path.display())))?;
    let config = ExperimentConfig::from_json(&text)
        .map_err(|e| Failure::input(format!("{}: {e}", path.display())))?;
    Ok(share::to_query(&config))
}

/// Runs a shared experiment.
pub fn replay(args: &ReplayArgs) -> Result<String, Failure> {
    let config = share::from_query(&args.url).map_err(|e| Failure::input(e.to_string()))?;
    let (log, metrics) = experiment::run(&config, &mut wall_clock())
        .map_err(|e| Failure::runtime(format!("run failed: {e}")))?;
    if let Some(path) = &args.csv {
        std::fs::write(path, log.to_csv(false))
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", path.display())))?;
    }
    serde_json::to_string_pretty(&metrics).map_err(|e| Failure::runtime(e.to_string()))
}
