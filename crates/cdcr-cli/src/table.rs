//! `cdcr table`: the paper's Table 2 and circle simulation, reproduced over several seeds.

use std::fmt::Write as _;

use cdcr_core::experiment::{self, ControllerSpec, ExperimentConfig, Metrics};
use cdcr_core::model::ControlReading;
use cdcr_core::trajectory::Task;
use clap::Args;

use crate::Failure;
use crate::paper;
use crate::run::{controller, plant, wall_clock};

/// Arguments of `cdcr table`.
#[derive(Args)]
pub struct TableArgs {
    /// Simulated robot preset of the paper's experiments (tasks 1–3): ideal, lab or lab-ekf
    /// (the lab rig with the paper's EKF); docs/plant.md.
    #[arg(long, default_value = "lab")]
    plant: String,
    /// Plant of the paper's simulations (the circle, simulation 2, and the set-point,
    /// simulation 1): ideal (the default, as in the paper), lab or lab-ekf.
    #[arg(long, default_value = "ideal")]
    sim_plant: String,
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
    /// Override a field of every configuration of the table by its dotted path (as `cdcr run
    /// --print-config` prints it) or an alias; swarm aliases skip `mpc`. Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    set: Vec<String>,
}

/// The tasks of the table, in column order: simulation 2, tasks 1–3, simulation 1.
const TASKS: [Task; 5] = [
    Task::Circle,
    Task::Cardioid,
    Task::Polyline,
    Task::Spiral,
    Task::Setpoint,
];

/// Whether the paper ran `task` as a simulation (the circle and the set-point) rather than on
/// the rig (tasks 1–3).
fn is_simulation(task: &Task) -> bool {
    matches!(task, Task::Circle | Task::Setpoint)
}

/// What the table's runs use that the paper leaves open or that changed: the bounds on the
/// control and the reading of the control horizon, one line per distinct setting.
fn settings_line(jobs: &[(usize, usize, ExperimentConfig)]) -> String {
    let mut seen: Vec<String> = Vec::new();
    for (_, _, config) in jobs {
        let bounds = match &config.controller {
            ControllerSpec::Linear(c) => c.bounds.describe(),
            ControllerSpec::Nonlinear(c) => c.bounds.describe(),
            _ => "as the controller's own".to_owned(),
        };
        let h = config.controller.horizon();
        let reading = match h.reading {
            ControlReading::Moves => format!(
                "Md = {} control move{} (`controller.horizon.reading = moves`)",
                h.control,
                if h.control == 1 { "" } else { "s" }
            ),
            ControlReading::Paper => format!(
                "Md = {} read as the paper prints ΔW, Md + 1 = {} control moves (`controller.horizon.reading = paper`)",
                h.control,
                h.moves()
            ),
        };
        let line = format!(
            "{}: Mq = {}, {reading}; bounds: {}",
            config.controller.name(),
            h.prediction,
            bounds
        );
        if !seen.contains(&line) {
            seen.push(line);
        }
    }
    // One line when every controller shares the settings.
    let stripped: Vec<&str> = seen
        .iter()
        .map(|l| l.split_once(": ").map_or(l.as_str(), |(_, rest)| rest))
        .collect();
    if stripped.iter().all(|l| *l == stripped[0]) {
        format!("Settings of every controller: {}.", stripped[0])
    } else {
        format!("Settings: {}.", seen.join("; "))
    }
}

/// One line on what the table shows, from its numbers: QPSO-MPC's spiral against the paper's,
/// and whether the paper's ordering QPSO-MPC < PSO-MPC < MPC appears on the circle and tasks
/// 1–3 (by more than 0.01 cm of the means). `None` without the three linear controllers.
fn summary(controllers: &[ControllerSpec], metrics: &[Vec<Vec<Metrics>>]) -> Option<String> {
    let index = |name: &str| controllers.iter().position(|c| c.name() == name);
    let (q, p, m) = (index("qpso-mpc")?, index("pso-mpc")?, index("mpc")?);
    let mean = |c: usize, t: usize| {
        mean_std(
            &metrics[c][t]
                .iter()
                .map(|x| x.mean_error_cm)
                .collect::<Vec<_>>(),
        )
        .0
    };
    let columns = [0, 1, 2, 3];
    let ordered = columns
        .iter()
        .filter(|&&t| mean(q, t) + 0.01 < mean(p, t) && mean(p, t) + 0.01 < mean(m, t))
        .count();
    let spread = columns
        .iter()
        .map(|&t| {
            let v = [mean(q, t), mean(p, t), mean(m, t)];
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                - v.iter().copied().fold(f64::INFINITY, f64::min)
        })
        .fold(0.0_f64, f64::max);
    let spiral = mean(q, 3);
    let paper = paper::table2("qpso-mpc").map_or(f64::NAN, |t| t[2]);
    Some(format!(
        "In short: QPSO-MPC tracks the spiral (task 3) to {spiral:.2} cm, {} the paper's {paper:.2}; the three linear controllers are within {spread:.2} cm of each other on every column, and the paper's ordering QPSO-MPC < PSO-MPC < MPC holds on {ordered} of the 4 (circle, tasks 1–3).",
        if spiral < paper { "under" } else { "over" }
    ))
}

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

/// A response-time cell: like [`cell`], over the runs that settled, saying how many did when
/// not all of `runs` did ("–" when none did).
fn settled(values: &[f64], runs: usize, paper: Option<f64>) -> String {
    let mut text = if values.is_empty() {
        "–".to_owned()
    } else {
        cell(values, None)
    };
    if !values.is_empty() && values.len() < runs {
        let _ = write!(text, " ({} of {runs})", values.len());
    }
    if let Some(p) = paper {
        let _ = write!(text, " ({p:.2})");
    }
    text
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
    let sim_plant_config = plant(&args.sim_plant)?;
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
            let plant = if is_simulation(task) {
                &sim_plant_config
            } else {
                &plant_config
            };
            for seed in 0..args.seeds {
                jobs.push((
                    c,
                    t,
                    ExperimentConfig::paper(task.clone(), spec.clone(), plant.clone(), seed),
                ));
            }
        }
    }
    let overrides = crate::set::parse_all(&args.set)?;
    crate::set::apply_to_all(jobs.iter_mut().map(|(_, _, config)| config), &overrides)?;
    let results = crate::parallel::run_all(&jobs, args.threads, |(_, _, config)| {
        experiment::run(config, &mut wall_clock())
            .map(|(_, m)| m)
            .map_err(|e| e.to_string())
    });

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
        "Mean Euclidean tracking error, cm: tasks 1–3 on the `{}` plant, the circle and the set-point (the paper's simulations) on `{}`; ours as mean ± std over {} seeds, the paper's in parentheses. Response: the first time after which the error stays within 5 % of its initial value (relative) or within {} cm (absolute).\n",
        args.plant,
        args.sim_plant,
        args.seeds,
        experiment::RESPONSE_BAND_CM
    );
    let _ = writeln!(out, "{}\n", settings_line(&jobs));
    if !args.set.is_empty() {
        let _ = writeln!(
            out,
            "Overridden for every run: `{}`.\n",
            args.set.join("`, `")
        );
    }
    let _ = writeln!(
        out,
        "| controller | circle (sim. 2) | circle response (5 %), s | circle response ({} cm), s | task 1 cardioid | task 2 polyline | task 3 spiral | average | std |",
        experiment::RESPONSE_BAND_CM
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|");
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
        let band: Vec<f64> = metrics[c][0]
            .iter()
            .filter_map(|m| m.response_time_band_s)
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
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {} |",
            cell(&errors(0), circle.map(|p| p.0)),
            settled(&response, metrics[c][0].len(), None),
            settled(&band, metrics[c][0].len(), circle.map(|p| p.1)),
            cell(&errors(1), table2.map(|p| p[0])),
            cell(&errors(2), table2.map(|p| p[1])),
            cell(&errors(3), table2.map(|p| p[2])),
            cell(&averages, table2.map(|p| p[3])),
            cell(&spreads, table2.map(|p| p[4])),
        );
    }
    let fallbacks: usize = metrics
        .iter()
        .flatten()
        .flatten()
        .map(|m| m.fallbacks)
        .sum();
    if fallbacks > 0 {
        let _ = writeln!(
            out,
            "\nThe exact solver fell back {fallbacks} times over all runs (a failed solve; `controller.solver.fallback`)."
        );
    }
    if let Some(line) = summary(&controllers, &metrics) {
        let _ = writeln!(out, "\n{line}");
    }
    let _ = writeln!(
        out,
        "\nSet-point (simulation 1, θ = 5π/6, α = π/3) on `{}`, same seeds:\n",
        args.sim_plant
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
