//! `cdcr bench`: time per controller step for every controller and task.

use std::fmt::Write as _;

use cdcr_core::experiment::{self, ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use clap::Args;

use crate::Failure;
use crate::run::{plant, wall_clock};

/// Arguments of `cdcr bench`.
#[derive(Args)]
pub struct BenchArgs {
    /// Simulated robot preset: ideal, lab or lab-ekf (the lab rig with the paper's EKF); docs/plant.md.
    #[arg(long, default_value = "ideal")]
    plant: String,
    /// Repetitions of each run (the medians are over all their steps).
    #[arg(long, default_value_t = 3)]
    repeat: u32,
    /// Print, as JSON, the set the browser benchmark (web/bench/) runs, for a side-by-side
    /// comparison: step times on the circle and spiral, whole spiral runs.
    #[arg(long)]
    json: bool,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    #[allow(
        clippy::cast_precision_loss,
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss
    )]
    let at = (((sorted.len() - 1) as f64) * q).round() as usize;
    sorted[at]
}

/// The browser benchmark's set, natively (web/bench/index.html runs the same).
fn browser_set(repeat: u32) -> Result<String, Failure> {
    let mut steps = serde_json::Map::new();
    for (task, name) in [
        ("circle", "qpso-mpc"),
        ("circle", "pso-mpc"),
        ("circle", "mpc"),
        ("circle", "qpso-nmpc"),
        ("spiral", "qpso-mpc"),
    ] {
        let mut times = Vec::new();
        for seed in 0..repeat {
            let config = ExperimentConfig::paper(
                Task::from_name(task).ok_or_else(|| Failure::runtime("task"))?,
                ControllerSpec::from_name(name).ok_or_else(|| Failure::runtime("controller"))?,
                PlantConfig::ideal(),
                u64::from(seed),
            );
            let (log, _) = experiment::run(&config, &mut wall_clock())
                .map_err(|e| Failure::runtime(e.to_string()))?;
            times.extend(log.records.iter().map(|r| r.solver_time * 1e6));
        }
        times.sort_by(f64::total_cmp);
        steps.insert(
            format!("{task}/{name}"),
            serde_json::json!({ "median_us": quantile(&times, 0.5), "p99_us": quantile(&times, 0.99), "steps": times.len() }),
        );
    }
    let mut runs = serde_json::Map::new();
    // Whole runs: wall time, so the exact MPC's 3 µs step is measured above the browser's 5 µs
    // clock resolution too.
    for (name, plant) in [
        ("qpso-mpc", "ideal"),
        ("qpso-mpc", "lab"),
        ("pso-mpc", "ideal"),
        ("mpc", "ideal"),
        ("qpso-nmpc", "ideal"),
    ] {
        let mut walls = Vec::new();
        for seed in 0..repeat {
            let config = ExperimentConfig::paper(
                Task::Spiral,
                ControllerSpec::from_name(name).ok_or_else(|| Failure::runtime("controller"))?,
                PlantConfig::preset(plant).ok_or_else(|| Failure::runtime("plant"))?,
                u64::from(seed),
            );
            let started = std::time::Instant::now();
            experiment::run(&config, &mut wall_clock())
                .map_err(|e| Failure::runtime(e.to_string()))?;
            walls.push(started.elapsed().as_secs_f64() * 1e3);
        }
        walls.sort_by(f64::total_cmp);
        runs.insert(
            format!("spiral/{name}/{plant}"),
            serde_json::json!({ "median_ms": quantile(&walls, 0.5), "max_ms": walls[walls.len() - 1], "steps": 628 }),
        );
    }
    serde_json::to_string_pretty(&serde_json::json!({ "steps": steps, "runs": runs }))
        .map_err(|e| Failure::runtime(e.to_string()))
}

/// Runs each controller on each task and reports the controller-step time.
pub fn bench(args: &BenchArgs) -> Result<String, Failure> {
    if args.repeat == 0 || args.repeat > 100 {
        return Err(Failure::input(format!(
            "--repeat must be between 1 and 100, got {}",
            args.repeat
        )));
    }
    if args.json {
        return browser_set(args.repeat);
    }
    let plant_config = plant(&args.plant)?;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Controller step time (linearise, predict, build the cost, solve), µs: median / p99 over every step of {} run(s), `{}` plant, one thread.\n",
        args.repeat, args.plant
    );
    let _ = write!(out, "| controller |");
    for task in Task::BUILT_IN {
        let _ = write!(out, " {} |", task.name());
    }
    let _ = writeln!(out, "\n|---|---|---|---|---|---|");
    for name in ControllerSpec::NAMES {
        let spec = ControllerSpec::from_name(name)
            .ok_or_else(|| Failure::runtime("unknown controller"))?;
        let _ = write!(out, "| {name} |");
        for task in Task::BUILT_IN {
            let mut times = Vec::new();
            for seed in 0..args.repeat {
                let config = ExperimentConfig::paper(
                    task.clone(),
                    spec.clone(),
                    plant_config.clone(),
                    u64::from(seed),
                );
                let (log, _) = experiment::run(&config, &mut wall_clock())
                    .map_err(|e| Failure::runtime(e.to_string()))?;
                times.extend(log.records.iter().map(|r| r.solver_time * 1e6));
            }
            times.sort_by(f64::total_cmp);
            #[allow(
                clippy::cast_precision_loss,
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss
            )]
            let at = |q: f64| times[(((times.len() - 1) as f64) * q).round() as usize];
            let _ = write!(out, " {:.1} / {:.1} |", at(0.5), at(0.99));
        }
        let _ = writeln!(out);
    }
    Ok(out)
}
