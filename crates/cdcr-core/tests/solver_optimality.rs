//! The swarms against the exact solver on random strictly convex box-bounded QPs, at Table 1
//! settings (N = 50 particles, 50 iterations), and on the real MPC problems of a tracking run.
//!
//! Run with `--nocapture` to see the distribution of the relative cost gap.

#![allow(clippy::print_stderr)] // the tests report the distributions they check

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_core::controller::{Controller, ControllerConfig};
use cdcr_core::cost::{LinearRows, QpProblem};
use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::{IdealPlant, Plant};
use cdcr_core::solver::rng::{SwarmGenerator, SwarmRng};
use cdcr_core::solver::{
    PsoSettings, PsoSolver, QpSettings, QpSolver, QpsoSettings, QpsoSolver, Solver, SwarmSettings,
};
use cdcr_core::trajectory::{ReferenceTrajectory, Task};

/// A random strictly convex QP in `dim` variables whose box contains 0, as every MPC step's does.
fn random_qp(rng: &mut SwarmRng, dim: usize) -> QpProblem {
    let m: Vec<f64> = (0..dim * dim).map(|_| rng.between(-1.0, 1.0)).collect();
    let mut hessian = vec![0.0; dim * dim];
    for i in 0..dim {
        for j in 0..dim {
            hessian[i * dim + j] = (0..dim)
                .map(|k| m[k * dim + i] * m[k * dim + j])
                .sum::<f64>();
        }
        hessian[i * dim + i] += rng.between(0.05, 1.0);
    }
    let scale = libm::pow(10.0, rng.between(-2.0, 2.0));
    for h in &mut hessian {
        *h *= scale;
    }
    QpProblem {
        dim,
        hessian,
        linear: (0..dim).map(|_| scale * rng.between(-2.0, 2.0)).collect(),
        constant: 0.0,
        slack_weight: 1000.0,
        lower: (0..dim).map(|_| -rng.between(0.05, 1.0)).collect(),
        upper: (0..dim).map(|_| rng.between(0.05, 1.0)).collect(),
        hard: LinearRows::default(),
        soft: LinearRows::default(),
    }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss
    )]
    let index = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[index]
}

fn report(label: &str, gaps: &mut [f64]) -> f64 {
    gaps.sort_by(f64::total_cmp);
    let median = quantile(gaps, 0.5);
    eprintln!(
        "{label}: n={} min={:.2e} p25={:.2e} median={:.2e} p75={:.2e} p90={:.2e} p99={:.2e} max={:.2e}",
        gaps.len(),
        gaps[0],
        quantile(gaps, 0.25),
        median,
        quantile(gaps, 0.75),
        quantile(gaps, 0.9),
        quantile(gaps, 0.99),
        gaps[gaps.len() - 1],
    );
    median
}

fn gaps_on_random_qps(dim: usize, count: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = SwarmRng::from_seed(seed);
    let mut exact = QpSolver::new(QpSettings {
        tolerance: 1e-10,
        ..QpSettings::default()
    });
    let mut pso = PsoSolver::new(PsoSettings::default(), seed + 1);
    let mut qpso = QpsoSolver::new(QpsoSettings::default(), seed + 2);
    let (mut pso_gaps, mut qpso_gaps) = (Vec::new(), Vec::new());
    for _ in 0..count {
        let problem = random_qp(&mut rng, dim);
        let best = exact.solve(&problem, None).expect("exact solve").cost;
        assert!(
            best < 0.0,
            "a box around 0 and L ≠ 0 give a negative optimum"
        );
        let p = pso.solve(&problem, None).expect("pso").cost;
        let q = qpso.solve(&problem, None).expect("qpso").cost;
        // A swarm cannot beat the optimum by more than the exact solver's tolerance.
        assert!(
            p >= best - 1e-6 * best.abs() && q >= best - 1e-6 * best.abs(),
            "{p:e} {q:e} < {best:e}"
        );
        pso_gaps.push((p - best) / best.abs());
        qpso_gaps.push((q - best) / best.abs());
    }
    (pso_gaps, qpso_gaps)
}

#[test]
fn swarms_reach_the_exact_optimum_of_random_box_qps_at_table_1_settings() {
    // Md = 1: two increments, the shape of every Table 1 step.
    let (mut pso, mut qpso) = gaps_on_random_qps(2, 300, 11);
    let pso_median = report("PSO  relative gap, n=2", &mut pso);
    let qpso_median = report("QPSO relative gap, n=2", &mut qpso);
    assert!(pso_median <= 1e-6, "PSO median gap {pso_median:e}");
    assert!(qpso_median <= 1e-6, "QPSO median gap {qpso_median:e}");
}

#[test]
fn swarm_gaps_grow_with_the_control_horizon() {
    // Md = 2 and 3 (n = 4, 6) with the same budget: reported, and still small.
    for dim in [4, 6] {
        let (mut pso, mut qpso) = gaps_on_random_qps(dim, 100, 23);
        let p = report(&format!("PSO  relative gap, n={dim}"), &mut pso);
        let q = report(&format!("QPSO relative gap, n={dim}"), &mut qpso);
        assert!(p < 1e-2 && q < 1e-2, "n={dim}: medians {p:e}, {q:e}");
    }
}

#[test]
fn swarms_match_the_exact_solver_on_the_mpc_problems_of_a_circle_run() {
    // Drive the ideal robot round the circle with the exact MPC, and at every step solve the
    // same QP (state bounds and all) with both swarms.
    let mut pso = PsoSolver::new(PsoSettings::default(), 5);
    let mut qpso = QpsoSolver::new(QpsoSettings::default(), 6);
    let (mut pso_gaps, mut qpso_gaps) = (Vec::new(), Vec::new());
    for (problem, best) in problems_with_optima(0, 0, 0) {
        let scale = best.abs().max(1e-9);
        pso_gaps.push((pso.solve(&problem, None).expect("pso").cost - best) / scale);
        qpso_gaps.push((qpso.solve(&problem, None).expect("qpso").cost - best) / scale);
    }
    let p = report("PSO  relative gap, circle MPC steps", &mut pso_gaps);
    let q = report("QPSO relative gap, circle MPC steps", &mut qpso_gaps);
    // Near convergence the optimum is a ΔW of ~1e-5 rad/s in a box 1 rad/s wide: QPSO's
    // contraction finds it within 50 generations, PSO's constriction only roughly.
    assert!(q <= 1e-6, "QPSO median {q:e}");
    assert!(p <= 1e-4, "PSO median {p:e}");
}

/// The problems of the tests above: `count` random QPs in `dim` variables, or (`dim = 0`) the
/// MPC problems of the circle run, each with its exact optimum.
fn problems_with_optima(dim: usize, count: usize, seed: u64) -> Vec<(QpProblem, f64)> {
    let mut exact = QpSolver::new(QpSettings {
        tolerance: 1e-10,
        ..QpSettings::default()
    });
    let mut out = Vec::new();
    if dim > 0 {
        let mut rng = SwarmRng::from_seed(seed);
        for _ in 0..count {
            let problem = random_qp(&mut rng, dim);
            let best = exact.solve(&problem, None).expect("exact").cost;
            out.push((problem, best));
        }
        return out;
    }
    let geometry = RobotGeometry::default();
    let task = Task::Circle;
    let reference = ReferenceTrajectory::sample(
        &task,
        &geometry,
        task.paper_period(),
        task.natural_duration(),
    )
    .expect("task");
    let mut controller = Controller::new(ControllerConfig::mpc(), geometry, reference.period, 0)
        .expect("controller");
    let mut plant = IdealPlant::new(geometry);
    for k in 0..reference.steps() {
        let window = reference.window(k);
        let problem = controller
            .problem(&plant.measurement(), &window)
            .expect("problem")
            .clone();
        let best = exact.solve(&problem, None).expect("exact").cost;
        out.push((problem, best));
        let step = controller
            .step(&plant.measurement(), &window)
            .expect("step");
        plant.advance(step.control, reference.period);
    }
    out
}

/// The random numbers of configuration version 3 (`lanes`: four streams, QPSO's jumps from an
/// `f32` logarithm) against those of version 2 (`stream`), on the same problems, pooled over 8
/// seeds of each swarm so that the comparison is not one draw's luck: the relative gap's median
/// and p99 per generator (reported; BENCHMARKS.md's table), each within a factor of the other's
/// (sampling noise of a few hundred problems is that large at the tails).
#[cfg(not(target_family = "wasm"))]
#[test]
fn the_lane_generator_reaches_the_quality_of_the_single_stream() {
    const SEEDS: u64 = 8;
    let sets = [
        ("n=2", problems_with_optima(2, 300, 11)),
        ("n=4", problems_with_optima(4, 100, 23)),
        ("n=6", problems_with_optima(6, 100, 23)),
        ("circle MPC steps", problems_with_optima(0, 0, 0)),
    ];
    for (label, problems) in &sets {
        for swarm_name in ["PSO ", "QPSO"] {
            let mut quantiles = Vec::new();
            for generator in [SwarmGenerator::Stream, SwarmGenerator::Lanes] {
                let swarm = SwarmSettings {
                    generator,
                    ..SwarmSettings::default()
                };
                let mut gaps = Vec::new();
                for seed in 0..SEEDS {
                    let mut solver: Box<dyn Solver> = if swarm_name == "PSO " {
                        Box::new(PsoSolver::new(
                            PsoSettings {
                                swarm,
                                ..PsoSettings::default()
                            },
                            100 + seed,
                        ))
                    } else {
                        Box::new(QpsoSolver::new(
                            QpsoSettings {
                                swarm,
                                ..QpsoSettings::default()
                            },
                            200 + seed,
                        ))
                    };
                    for (problem, best) in problems {
                        let cost = solver.solve(problem, None).expect("swarm").cost;
                        gaps.push((cost - best) / best.abs().max(1e-9));
                    }
                }
                gaps.sort_by(f64::total_cmp);
                let (median, p99) = (quantile(&gaps, 0.5), quantile(&gaps, 0.99));
                eprintln!(
                    "{swarm_name} {label:>16} {:>6}: median {median:.2e} p99 {p99:.2e} (n = {})",
                    generator.name(),
                    gaps.len()
                );
                quantiles.push((median, p99));
            }
            let ((m_stream, p_stream), (m_lanes, p_lanes)) = (quantiles[0], quantiles[1]);
            // Gaps at the exact solver's tolerance are noise, not quality.
            let floor = 1e-12;
            assert!(
                m_lanes <= 2.0 * m_stream.max(floor),
                "{swarm_name} {label}: median {m_lanes:e} vs {m_stream:e}"
            );
            assert!(
                p_lanes <= 2.0 * p_stream.max(floor),
                "{swarm_name} {label}: p99 {p_lanes:e} vs {p_stream:e}"
            );
        }
    }
}
