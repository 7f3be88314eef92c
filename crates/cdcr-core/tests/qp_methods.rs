//! The exact solver's two methods against each other on every MPC step of every task × plant ×
//! both readings of `Md`: the dense active-set method and Clarabel (at tight tolerances) reach
//! the same optimum, each checked by its KKT conditions; `auto` and `active_set` runs complete,
//! and a failed active-set solve is Clarabel's step.
//!
//! Run with `--nocapture` to see the counts and the largest gaps.

#![allow(clippy::print_stderr)] // the tests report what they measure

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_core::controller::{Controller, ControllerConfig};
use cdcr_core::cost::{Bounds, QpProblem};
use cdcr_core::experiment::{self, ControllerSpec, ExperimentConfig, no_clock};
use cdcr_core::model::ControlReading;
use cdcr_core::plant::PlantConfig;
use cdcr_core::solver::{ActiveSetFailure, QpMethod, QpSettings, QpSolver, Solver};
use cdcr_core::trajectory::Task;
use nalgebra::{DMatrix, DVector};

/// The largest relative cost gap accepted between the two methods.
const GAP: f64 = 1e-9;

/// Below this cost the gap is measured against it instead (absolute): Clarabel's absolute
/// tolerance here, and an ideal plant's steady state has costs of `1e-23`, where a relative gap
/// measures rounding alone.
const COST_FLOOR: f64 = 1e-12;

/// Clarabel itself at the tolerance `tol` on the gaps and residuals (its default equilibration
/// and refinement), on a conic form written out here from [`constraints`]; only `Solved` counts
/// (`AlmostSolved`, `InsufficientProgress` are steps it did not solve at `tol`). The increments
/// snapped onto the box, or `None`.
fn clarabel_at(p: &QpProblem, tol: f64) -> Option<Vec<f64>> {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
    };
    let n = p.dim;
    let mut g = vec![vec![0.0; n + 1]; n + 1];
    for i in 0..n {
        for j in 0..n {
            g[i][j] = p.hessian[i * n + j] + p.hessian[j * n + i];
        }
    }
    g[n][n] = 2.0 * p.slack_weight;
    let pm = CscMatrix::from(g.iter().map(|r| r.iter())).to_triu();
    let mut q = p.linear.clone();
    q.push(0.0);
    let rows = constraints(p);
    let a: Vec<Vec<f64>> = rows
        .iter()
        .map(|(normal, _)| normal.iter().map(|v| -v).collect())
        .collect();
    let am = CscMatrix::from(a.iter().map(|r| r.iter()));
    let b: Vec<f64> = rows.iter().map(|(_, b)| -b).collect();
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .max_iter(200)
        .build()
        .expect("settings");
    let mut solver = DefaultSolver::new(
        &pm,
        &q,
        &am,
        &b,
        &[SupportedConeT::NonnegativeConeT(b.len())],
        settings,
    )
    .expect("a valid problem");
    solver.solve();
    (solver.solution.status == SolverStatus::Solved).then(|| {
        (0..n)
            .map(|i| solver.solution.x[i].clamp(p.lower[i], p.upper[i]))
            .collect()
    })
}

fn method(method: QpMethod) -> QpSettings {
    QpSettings {
        method,
        ..QpSettings::default()
    }
}

/// The paper's MPC for `task` on `plant` with `Md` read as `reading` and the QP solved by
/// `settings`.
fn mpc(task: Task, plant: &str, reading: ControlReading, settings: QpSettings) -> ExperimentConfig {
    let mut controller =
        ControllerConfig::with_solver(cdcr_core::solver::SolverConfig::Qp(settings));
    controller.horizon.reading = reading;
    ExperimentConfig::paper(
        task,
        ControllerSpec::Linear(controller),
        PlantConfig::preset(plant).expect("preset"),
        1,
    )
}

fn linear(config: &ExperimentConfig) -> &ControllerConfig {
    match &config.controller {
        ControllerSpec::Linear(c) => c,
        _ => unreachable!("a linear MPC"),
    }
}

/// Every step's QP of a run of `config`: the run, then its controller replayed on the logged
/// estimates and controls (the same QPs, checked by re-solving them to the logged costs).
fn problems(config: &ExperimentConfig) -> Vec<QpProblem> {
    let (log, _) = experiment::run(config, &mut no_clock).expect("run");
    let reference = config.reference().expect("reference");
    let mut controller = Controller::new(
        linear(config).clone(),
        config.geometry,
        config.period,
        config.controller_seed(),
    )
    .expect("controller");
    let cdcr_core::solver::SolverConfig::Qp(settings) = linear(config).solver else {
        unreachable!("the exact solver")
    };
    let mut replay = QpSolver::new(settings);
    let mut previous = [0.0; 2];
    let mut out = Vec::with_capacity(log.records.len());
    for (k, r) in log.records.iter().enumerate() {
        controller.set_previous_control(previous);
        let p = controller
            .problem(&r.estimate, &reference.window(k))
            .expect("problem")
            .clone();
        let again = replay.solve(&p, None).expect("solve");
        assert_eq!(
            again.cost.to_bits(),
            r.cost.to_bits(),
            "step {k}: the replayed QP is the run's"
        );
        out.push(p);
        previous = r.control;
    }
    out
}

/// The constraints `nᵢ·z ≥ bᵢ` over `z = [x; ε]` of `p`, as `(normal, b)`, finite sides only:
/// written out again here from [`QpProblem`]'s definition, apart from the solver's.
fn constraints(p: &QpProblem) -> Vec<(Vec<f64>, f64)> {
    let n = p.dim;
    let unit = |j: usize, sign: f64| {
        let mut v = vec![0.0; n + 1];
        v[j] = sign;
        v
    };
    let mut out = Vec::new();
    for j in 0..n {
        out.push((unit(j, -1.0), -p.upper[j]));
        out.push((unit(j, 1.0), p.lower[j]));
    }
    out.push((unit(n, 1.0), 0.0));
    for (rows, slack) in [(&p.hard, 0.0), (&p.soft, 1.0)] {
        for r in 0..rows.len() {
            let a = &rows.coefficients[r * n..(r + 1) * n];
            if rows.upper[r].is_finite() {
                let mut v: Vec<f64> = a.iter().map(|c| -c).collect();
                v.push(slack);
                out.push((v, -rows.upper[r]));
            }
            if rows.lower[r].is_finite() {
                let mut v = a.to_vec();
                v.push(slack);
                out.push((v, rows.lower[r]));
            }
        }
    }
    out
}

/// How far a point is from satisfying the KKT conditions of its QP.
#[derive(Clone, Copy, Debug, Default)]
struct Kkt {
    /// Largest constraint violation, over `1 + |b|`.
    primal: f64,
    /// `‖G·z + a − N·u‖∞` over `1 + ‖G·z‖∞ + ‖a‖∞`, with `u ≥ 0` the best multipliers of the
    /// constraints active within `1e-7` (non-negative least squares), zero for the others.
    stationarity: f64,
}

/// The KKT check of increments `x` (with their smallest slack) for `p`.
fn kkt(p: &QpProblem, x: &[f64]) -> Kkt {
    let n = p.dim;
    let mut z = x.to_vec();
    z.push(p.minimal_slack(x));
    let mut gz = vec![0.0; n + 1];
    for i in 0..n {
        for j in 0..n {
            gz[i] += (p.hessian[i * n + j] + p.hessian[j * n + i]) * z[j];
        }
    }
    gz[n] = 2.0 * p.slack_weight * z[n];
    let g: Vec<f64> = (0..=n)
        .map(|i| gz[i] + if i < n { p.linear[i] } else { 0.0 })
        .collect();
    let mut primal: f64 = 0.0;
    let mut near: Vec<Vec<f64>> = Vec::new();
    for (normal, b) in constraints(p) {
        let s: f64 = normal.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>() - b;
        let scale = 1.0 + b.abs();
        primal = primal.max(-s / scale);
        if s <= 1e-7 * scale {
            near.push(normal);
        }
    }
    let gv = DVector::from_vec(g.clone());
    let residual = if near.is_empty() {
        gv
    } else {
        let nmat = DMatrix::from_fn(n + 1, near.len(), |i, j| near[j][i]);
        let u = nnls(&nmat, &gv);
        gv - &nmat * u
    };
    let inf = |v: &[f64]| v.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    Kkt {
        primal,
        stationarity: residual.amax() / (1.0 + inf(&gz) + inf(&p.linear)),
    }
}

/// `argmin ‖A·u − b‖` over `u ≥ 0` (Lawson and Hanson's active-set method).
fn nnls(a: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    let k = a.ncols();
    let mut u = DVector::zeros(k);
    let mut passive = vec![false; k];
    let scale = 1e-14 * (1.0 + b.amax()) * (1.0 + a.amax());
    for _ in 0..3 * k + 10 {
        let w = a.transpose() * (b - a * &u);
        let Some(j) = (0..k)
            .filter(|&j| !passive[j] && w[j] > scale)
            .max_by(|&i, &j| w[i].total_cmp(&w[j]))
        else {
            break;
        };
        passive[j] = true;
        loop {
            let columns: Vec<usize> = (0..k).filter(|&j| passive[j]).collect();
            if columns.is_empty() {
                break;
            }
            let ap = a.select_columns(&columns);
            let s = ap.svd(true, true).solve(b, 1e-14).expect("least squares");
            if s.iter().all(|&v| v > 0.0) {
                u.fill(0.0);
                for (c, &j) in columns.iter().enumerate() {
                    u[j] = s[c];
                }
                break;
            }
            // Step towards s until the first coefficient reaches zero; it leaves the set.
            let mut alpha = f64::INFINITY;
            let mut blocking = columns[0];
            for (c, &j) in columns.iter().enumerate() {
                if s[c] <= 0.0 && u[j] / (u[j] - s[c]) < alpha {
                    alpha = u[j] / (u[j] - s[c]);
                    blocking = j;
                }
            }
            for (c, &j) in columns.iter().enumerate() {
                u[j] += alpha * (s[c] - u[j]);
                if j == blocking || u[j] <= 0.0 {
                    u[j] = 0.0;
                    passive[j] = false;
                }
            }
        }
    }
    u
}

/// `|a − b| / max(|b|, COST_FLOOR)`.
fn relative_gap(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(COST_FLOOR)
}

/// The reference's tolerances, tightest first: each step's reference is Clarabel at the first
/// of them it reports `Solved` at.
///
/// No one tolerance is both tight and reliably `Solved`. Clarabel minimises `F − c` (it never
/// sees the constant `c`, the cost of holding), so its error is about `tol·|F − c|`, large
/// against `F` when a step starts far from its optimum (`c = 296`, `F = 0.028` at a
/// paper-reading set-point step). At `1e-13` it agrees with the exact optimum to `5e-11` of `F`
/// but reports `Solved` at only 28 % of the moves reading's steps and 69 % of the paper
/// reading's (`AlmostSolved` or `InsufficientProgress` at the rest); at `1e-10` alone it solves
/// 98 % of them, but only to `6e-8` of `F` at the worst (`8e-11` of `|F| + |F − c|`).
const TIERS: [f64; 4] = [1e-13, 1e-12, 1e-11, 1e-10];

#[derive(Debug, Default)]
struct Tally {
    steps: usize,
    active_set_failed: usize,
    /// Steps compared with the reference at each of [`TIERS`].
    compared: [usize; 4],
    /// The largest gap on `F` against each tier's reference (asserted `≤ GAP`).
    max_gap: [f64; 4],
    /// The largest gap on `|F| + |F − c|`, over every tier.
    max_gap_objective: f64,
    /// Where the largest gap on `F` is.
    worst: String,
    /// Compared steps of a cost below [`COST_FLOOR`].
    below_floor: usize,
    /// Steps Clarabel solved at no tier: skipped.
    clarabel_failed: usize,
    active_set_lower: usize,
    kkt_active_set: Kkt,
    kkt_clarabel: Kkt,
    max_iterations: u32,
    active_set_iterations: u64,
}

fn worse(a: Kkt, b: Kkt) -> Kkt {
    Kkt {
        primal: a.primal.max(b.primal),
        stationarity: a.stationarity.max(b.stationarity),
    }
}

#[test]
fn both_methods_reach_the_same_optimum_at_every_step_of_every_run() {
    let mut all = Tally::default();
    for reading in [ControlReading::Moves, ControlReading::Paper] {
        let mut tally = Tally::default();
        for task in Task::BUILT_IN {
            for plant in PlantConfig::PRESETS {
                let name = format!("{} {plant} {}", task.name(), reading.name());
                let qps = problems(&mpc(
                    task.clone(),
                    plant,
                    reading,
                    method(QpMethod::InteriorPoint),
                ));
                // One active-set solver through the run: warm started as in a run.
                let mut active = QpSolver::new(method(QpMethod::ActiveSet));
                for (k, p) in qps.iter().enumerate() {
                    tally.steps += 1;
                    let before = active.stats().active_set_failures;
                    let candidate = active.solve(p, None).expect("active set");
                    if active.stats().active_set_failures > before {
                        tally.active_set_failed += 1;
                        eprintln!(
                            "{name} step {k}: active set failed: {:?}",
                            active.stats().last_failure
                        );
                        continue;
                    }
                    tally.max_iterations = tally.max_iterations.max(candidate.iterations);
                    tally.active_set_iterations += u64::from(candidate.iterations);
                    let kkt_as = kkt(p, &candidate.increments);
                    assert!(
                        kkt_as.primal <= 1e-9 && kkt_as.stationarity <= 1e-9,
                        "{name} step {k}: the active-set optimum fails its KKT check: {kkt_as:?}"
                    );
                    tally.kkt_active_set = worse(tally.kkt_active_set, kkt_as);
                    let Some((tier, reference)) = TIERS
                        .iter()
                        .enumerate()
                        .find_map(|(t, &tol)| clarabel_at(p, tol).map(|x| (t, x)))
                    else {
                        tally.clarabel_failed += 1;
                        continue;
                    };
                    let kkt_ip = kkt(p, &reference);
                    assert!(
                        kkt_ip.primal <= 1e-9 && kkt_ip.stationarity <= 1e-6,
                        "{name} step {k}: Clarabel's optimum fails its KKT check: {kkt_ip:?}"
                    );
                    tally.kkt_clarabel = worse(tally.kkt_clarabel, kkt_ip);
                    let reference_cost = p.cost(&reference);
                    if candidate.cost < reference_cost {
                        tally.active_set_lower += 1;
                    }
                    if reference_cost.abs() < COST_FLOOR {
                        tally.below_floor += 1;
                    }
                    tally.compared[tier] += 1;
                    let difference = (candidate.cost - reference_cost).abs();
                    let scale = reference_cost.abs() + (reference_cost - p.constant).abs();
                    tally.max_gap_objective = tally
                        .max_gap_objective
                        .max(difference / scale.max(COST_FLOOR));
                    let gap = relative_gap(candidate.cost, reference_cost);
                    if tally.max_gap.iter().all(|&g| gap > g) {
                        tally.worst = format!(
                            "{name} step {k}: {} vs Clarabel {reference_cost}",
                            candidate.cost
                        );
                    }
                    tally.max_gap[tier] = tally.max_gap[tier].max(gap);
                }
            }
        }
        eprintln!("Md read as {}: {tally:#?}", reading.name());
        assert_eq!(tally.active_set_failed, 0, "{tally:?}");
        assert!(tally.max_gap.iter().all(|&g| g <= GAP), "{tally:?}");
        assert!(tally.max_gap_objective <= GAP, "{tally:?}");
        assert!(tally.compared[0] > 0, "{tally:?}");
        assert!(tally.clarabel_failed * 20 < tally.steps, "{tally:?}");
        all.steps += tally.steps;
        for t in 0..TIERS.len() {
            all.compared[t] += tally.compared[t];
            all.max_gap[t] = all.max_gap[t].max(tally.max_gap[t]);
        }
        all.clarabel_failed += tally.clarabel_failed;
        all.max_gap_objective = all.max_gap_objective.max(tally.max_gap_objective);
    }
    eprintln!(
        "all: {} steps; compared at tolerances {TIERS:?}: {:?}, max gap on F {:?}; max gap on \
         |F| + |F − c| {:.1e}; {} Clarabel did not solve (skipped)",
        all.steps,
        all.compared,
        all.max_gap
            .iter()
            .map(|g| format!("{g:.1e}"))
            .collect::<Vec<_>>(),
        all.max_gap_objective,
        all.clarabel_failed
    );
}

#[test]
fn auto_and_active_set_runs_complete_and_track_as_the_interior_point_runs_do() {
    for reading in [ControlReading::Moves, ControlReading::Paper] {
        for task in Task::BUILT_IN {
            let ip = experiment::run(
                &mpc(
                    task.clone(),
                    "lab",
                    reading,
                    method(QpMethod::InteriorPoint),
                ),
                &mut no_clock,
            )
            .expect("run")
            .1;
            for m in [QpMethod::Auto, QpMethod::ActiveSet] {
                let (log, metrics) =
                    experiment::run(&mpc(task.clone(), "lab", reading, method(m)), &mut no_clock)
                        .expect("the run completes");
                assert_eq!(log.records.len(), ip.steps);
                assert_eq!(metrics.fallbacks, 0, "{} {}", task.name(), m.name());
                let gap = relative_gap(metrics.mean_error_cm, ip.mean_error_cm);
                eprintln!(
                    "{} {} {}: mean error {:.6} cm (interior point {:.6}), relative {gap:.1e}",
                    task.name(),
                    reading.name(),
                    m.name(),
                    metrics.mean_error_cm,
                    ip.mean_error_cm
                );
                // Not the same bits: a cost gap δ moves the argmin by up to √δ along a flat
                // direction, and the lab plant's noise and lag carry that on.
                assert!(gap < 1e-4, "{} {}: {gap}", task.name(), m.name());
            }
        }
    }
}

#[test]
fn a_failed_active_set_solve_is_clarabels_step() {
    // A budget of one iteration: every step whose optimum needs more goes to Clarabel.
    let starved = QpSettings {
        active_set_iterations: 1,
        ..method(QpMethod::ActiveSet)
    };
    let config = mpc(
        Task::Setpoint,
        "lab",
        ControlReading::Paper,
        method(QpMethod::InteriorPoint),
    );
    let qps = problems(&config);
    let mut active = QpSolver::new(starved);
    let mut handed = 0;
    for p in &qps {
        let before = active.stats().active_set_failures;
        let s = active.solve(p, None).expect("solve");
        if active.stats().active_set_failures > before {
            handed += 1;
            assert!(matches!(
                active.stats().last_failure,
                Some(ActiveSetFailure::IterationLimit { iterations: 1 })
            ));
            let ip = QpSolver::new(method(QpMethod::InteriorPoint))
                .solve(p, None)
                .expect("solve");
            assert_eq!(s, ip, "Clarabel's solution, bit for bit");
            assert!(!s.fallback);
        }
    }
    let stats = active.stats();
    eprintln!("budget 1 on {} steps: {stats:?}", qps.len());
    assert!(handed > 0, "some steps need more than one iteration");
    assert_eq!(stats.active_set_failures, handed);
    assert_eq!(stats.interior_point, handed);
    assert_eq!(stats.active_set + stats.interior_point, qps.len() as u64);
    assert_eq!(stats.fallbacks, 0);
    // The whole run with the starved method completes with no fallback applied.
    let (_, m) = experiment::run(
        &mpc(Task::Setpoint, "lab", ControlReading::Paper, starved),
        &mut no_clock,
    )
    .expect("run");
    assert_eq!(m.fallbacks, 0);
}

#[test]
fn near_hard_bounds_that_stop_clarabel_are_solved_by_the_active_set_method() {
    // The setting of tests/experiment.rs where Clarabel stops short (ρ = 1e9, θ ≤ 5π/6 − 0.1,
    // the first presets).
    let lab_v1 = PlantConfig::preset_of("lab", 1).expect("version 1");
    let near_hard = |settings: QpSettings| {
        let mut c = ExperimentConfig::paper(
            Task::Cardioid,
            ControllerSpec::Linear(ControllerConfig::with_solver(
                cdcr_core::solver::SolverConfig::Qp(settings),
            )),
            lab_v1.clone(),
            0,
        );
        if let ControllerSpec::Linear(linear) = &mut c.controller {
            linear.bounds = Bounds::box_v1();
            linear.weights.slack = 1e9;
            linear.bounds.state_max[3] = Some(5.0 * core::f64::consts::PI / 6.0 - 0.1);
        }
        experiment::run(&c, &mut no_clock).expect("run").1
    };
    let ip = near_hard(method(QpMethod::InteriorPoint));
    let active = near_hard(method(QpMethod::ActiveSet));
    eprintln!(
        "ρ = 1e9: fallbacks {} (interior point) vs {} (active set); mean error {:.4} vs {:.4} cm",
        ip.fallbacks, active.fallbacks, ip.mean_error_cm, active.mean_error_cm
    );
    assert!(ip.fallbacks > 0);
    assert!(active.fallbacks < ip.fallbacks);
}

#[test]
fn solver_trait_name_is_unchanged() {
    assert_eq!(QpSolver::new(method(QpMethod::Auto)).name(), "qp");
}
