//! `cdcr table`: the paper's Table 2 and circle simulation, reproduced over several seeds.

use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use cdcr_core::experiment::{self, ControllerSpec, ExperimentConfig, Metrics};
use cdcr_core::trajectory::Task;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::Failure;
use crate::paper;
use crate::run::{controller, plant, wall_clock};

/// Arguments of `cdcr table`.
#[derive(Args)]
pub struct TableArgs {
    /// Simulated robot preset: ideal or lab.
    #[arg(long, default_value = "lab")]
    plant: String,
    /// Seeds per cell (0, 1, …, K−1).
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// Controllers, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "qpso-mpc,pso-mpc,mpc,qpso-nmpc"
    )]
    controllers: Vec<String>,
    /// Start one swarm particle at the previous step's solution.
    #[arg(long)]
    warm_start: bool,
    /// Worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
}

/// The tasks of the table, in column order: simulation 2, tasks 1–3, simulation 1.
const TASKS: [Task; 5] = [
    Task::Circle,
    Task::Cardioid,
    Task::Polyline,
    Task::Spiral,
    Task::Setpoint,
];

/// Mean and sample standard deviation.
fn mean_std(values: &[f64]) -> (f64, f64) {
    #[allow(clippy::cast_precision_loss)]
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

fn cell(values: &[f64], paper: Option<f64>) -> String {
    let (mean, std) = mean_std(values);
    match paper {
        Some(p) => format!("{mean:.2} ± {std:.2} ({p:.2})"),
        None => format!("{mean:.2} ± {std:.2}"),
    }
}

/// Runs every (controller, task, seed) and prints the tables.
pub fn table(args: &TableArgs) -> Result<String, Failure> {
    if args.seeds == 0 || args.seeds > 1000 {
        return Err(Failure::input(format!(
            "--seeds must be between 1 and 1000, got {}",
            args.seeds
        )));
    }
    let plant_config = plant(&args.plant)?;
    let controllers: Vec<ControllerSpec> = args
        .controllers
        .iter()
        .map(|name| {
            let mut spec = controller(name)?;
            spec.set_warm_start(args.warm_start);
            Ok(spec)
        })
        .collect::<Result<_, Failure>>()?;
    let mut jobs = Vec::new();
    for (c, spec) in controllers.iter().enumerate() {
        for (t, task) in TASKS.iter().enumerate() {
            for seed in 0..args.seeds {
                jobs.push((
                    c,
                    t,
                    ExperimentConfig::paper(task.clone(), spec.clone(), plant_config.clone(), seed),
                ));
            }
        }
    }
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        .clamp(1, 64);
    let progress = ProgressBar::new(jobs.len() as u64);
    progress.set_style(
        ProgressStyle::with_template("{elapsed:>4} [{bar:40}] {pos}/{len} runs {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Metrics, String>>>> = Mutex::new(vec![None; jobs.len()]);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some((_, _, config)) = jobs.get(i) else {
                        break;
                    };
                    let outcome = experiment::run(config, &mut wall_clock())
                        .map(|(_, m)| m)
                        .map_err(|e| e.to_string());
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(outcome);
                    }
                    progress.inc(1);
                }
            });
        }
    });
    progress.finish_and_clear();
    let results = results
        .into_inner()
        .map_err(|_| Failure::runtime("a worker thread panicked"))?;

    // metrics[c][t] = one Metrics per seed.
    let mut metrics: Vec<Vec<Vec<Metrics>>> =
        vec![vec![Vec::new(); TASKS.len()]; controllers.len()];
    for ((c, t, config), result) in jobs.iter().zip(results) {
        match result {
            Some(Ok(m)) => metrics[*c][*t].push(m),
            Some(Err(e)) => {
                return Err(Failure::runtime(format!(
                    "{} on {} (seed {}) failed: {e}",
                    config.controller.name(),
                    config.task.name(),
                    config.seed
                )));
            }
            None => return Err(Failure::runtime("a run did not finish")),
        }
    }

    let mut out = String::new();
    let _ = writeln!(
        out,
        "Mean Euclidean tracking error, cm, on the `{}` plant: ours as mean ± std over {} seeds, the paper's in parentheses.\n",
        args.plant, args.seeds
    );
    let _ = writeln!(
        out,
        "| controller | circle (sim. 2) | circle response, s | task 1 cardioid | task 2 polyline | task 3 spiral | average | std |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    for (c, spec) in controllers.iter().enumerate() {
        let name = spec.name();
        let errors = |t: usize| {
            metrics[c][t]
                .iter()
                .map(|m| m.mean_error_cm)
                .collect::<Vec<_>>()
        };
        let response: Vec<f64> = metrics[c][0]
            .iter()
            .filter_map(|m| m.response_time_s)
            .collect();
        let circle = paper::circle(name);
        let table2 = paper::table2(name);
        // Average and std across the three tasks, per seed.
        let (mut averages, mut spreads) = (Vec::new(), Vec::new());
        for s in 0..metrics[c][1].len() {
            let three = [
                metrics[c][1][s].mean_error_cm,
                metrics[c][2][s].mean_error_cm,
                metrics[c][3][s].mean_error_cm,
            ];
            let (m, sd) = mean_std(&three);
            averages.push(m);
            spreads.push(sd);
        }
        let _ = writeln!(
            out,
            "| {name} | {} | {} | {} | {} | {} | {} | {} |",
            cell(&errors(0), circle.map(|p| p.0)),
            cell(&response, circle.map(|p| p.1)),
            cell(&errors(1), table2.map(|p| p[0])),
            cell(&errors(2), table2.map(|p| p[1])),
            cell(&errors(3), table2.map(|p| p[2])),
            cell(&averages, table2.map(|p| p[3])),
            cell(&spreads, table2.map(|p| p[4])),
        );
    }
    let _ = writeln!(
        out,
        "\nSet-point (simulation 1, θ = 5π/6, α = π/3), same seeds:\n"
    );
    let _ = writeln!(
        out,
        "| controller | response, s | overshoot, % | final error, cm | step time median, µs | step time p99, µs |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|");
    for (c, spec) in controllers.iter().enumerate() {
        let set = &metrics[c][4];
        let pick =
            |f: &dyn Fn(&Metrics) -> Option<f64>| set.iter().filter_map(f).collect::<Vec<_>>();
        let all: Vec<&Metrics> = metrics[c].iter().flatten().collect();
        let median = all
            .iter()
            .map(|m| m.solver_time_median_us)
            .collect::<Vec<_>>();
        let p99 = all.iter().map(|m| m.solver_time_p99_us).collect::<Vec<_>>();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {:.1} | {:.1} |",
            spec.name(),
            cell(&pick(&|m| m.response_time_s), None),
            cell(&pick(&|m| m.overshoot_percent), None),
            cell(&pick(&|m| Some(m.final_error_cm)), None),
            mean_std(&median).0,
            mean_std(&p99).0,
        );
    }
    Ok(out)
}
