//! The swarm trace (the teaching page's live view of the particles): watching a solve records
//! every generation and changes nothing.

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_core::cost::{LinearRows, QpProblem};
use cdcr_core::experiment::{ControllerSpec, Experiment, ExperimentConfig, no_clock};
use cdcr_core::plant::PlantConfig;
use cdcr_core::solver::{
    PsoSettings, PsoSolver, QpsoSettings, QpsoSolver, Solver, SwarmSettings, SwarmTrace,
};
use cdcr_core::trajectory::Task;

fn problem() -> QpProblem {
    QpProblem {
        dim: 2,
        hessian: vec![2.0, 0.3, 0.3, 1.0],
        linear: vec![-1.5, 0.4],
        constant: 0.2,
        slack_weight: 1000.0,
        lower: vec![-0.5, -0.4],
        upper: vec![0.5, 0.3],
        hard: LinearRows::default(),
        // x₀ + x₁ ≤ 0.2, softened.
        soft: LinearRows {
            coefficients: vec![1.0, 1.0],
            lower: vec![f64::NEG_INFINITY],
            upper: vec![0.2],
        },
    }
}

/// Checks a trace of `particles` × `iterations` against the solve it watched.
fn check(trace: &SwarmTrace, particles: usize, iterations: usize, best: &[f64]) {
    let problem = problem();
    assert_eq!((trace.dim, trace.particles), (2, particles));
    assert_eq!(
        (&trace.lower, &trace.upper),
        (&problem.lower, &problem.upper)
    );
    assert_eq!(trace.generations(), iterations + 1);
    assert_eq!(trace.positions.len(), (iterations + 1) * 2 * particles);
    for g in 0..trace.generations() {
        for d in 0..2 {
            let x = trace.coordinate(g, d);
            assert!(
                x.iter()
                    .all(|v| (problem.lower[d]..=problem.upper[d]).contains(v))
            );
            let mean = trace.mean_best[g * 2 + d];
            assert!((problem.lower[d]..=problem.upper[d]).contains(&mean));
        }
        if g > 0 {
            assert!(
                trace.leader_cost[g] <= trace.leader_cost[g - 1],
                "the global best got worse"
            );
        }
    }
    // The last generation's global best is the solution.
    assert_eq!(&trace.leader[2 * iterations..], best);
}

#[test]
fn watching_qpso_records_every_generation_and_changes_nothing() {
    let settings = QpsoSettings {
        swarm: SwarmSettings {
            particles: 17,
            iterations: 9,
            ..SwarmSettings::default()
        },
        ..QpsoSettings::default()
    };
    let mut plain = QpsoSolver::new(settings, 5);
    let mut watched = QpsoSolver::new(settings, 5);
    let mut trace = SwarmTrace::default();
    for _ in 0..3 {
        let expected = plain.solve(&problem(), None).expect("solve");
        let got = watched
            .solve_observed(&problem(), None, &mut trace)
            .expect("solve");
        assert_eq!(got, expected);
        check(&trace, 17, 9, &got.increments);
        // η falls from η_start over the moves; none follows the last generation.
        assert_eq!(trace.eta[0], settings.eta_start);
        assert!(trace.eta[..9].windows(2).all(|w| w[1] < w[0]));
        assert!((trace.eta[8] - settings.eta_end).abs() < 1e-15);
        assert!(trace.eta[9].is_nan());
    }
}

#[test]
fn watching_pso_records_every_generation_and_changes_nothing() {
    let settings = PsoSettings {
        swarm: SwarmSettings {
            particles: 12,
            iterations: 6,
            ..SwarmSettings::default()
        },
        ..PsoSettings::default()
    };
    let mut plain = PsoSolver::new(settings, 8);
    let mut watched = PsoSolver::new(settings, 8);
    let mut trace = SwarmTrace::default();
    let expected = plain.solve(&problem(), None).expect("solve");
    let got = watched
        .solve_observed(&problem(), None, &mut trace)
        .expect("solve");
    assert_eq!(got, expected);
    check(&trace, 12, 6, &got.increments);
    assert!(trace.eta.iter().all(|e| e.is_nan()));
}

#[test]
fn a_watched_run_is_the_same_run() {
    for name in ControllerSpec::NAMES {
        let controller = ControllerSpec::from_name(name).expect("known");
        let mut config = ExperimentConfig::paper(Task::Circle, controller, PlantConfig::lab(), 4);
        config.duration = 1.0;
        let mut plain = Experiment::new(config.clone()).expect("valid");
        let mut watched = Experiment::new(config).expect("valid");
        while !plain.is_finished() {
            plain.step(&mut no_clock).expect("step");
            let mut trace = SwarmTrace::default();
            watched
                .step_observed(&mut no_clock, &mut trace)
                .expect("step");
            let record = watched.log().records.last().expect("a record");
            if name == "mpc" {
                assert_eq!(trace, SwarmTrace::default(), "the exact QP has no swarm");
            } else {
                // Table 1: 50 particles, 50 iterations, the first increment (θ̇, α̇).
                assert_eq!(
                    (trace.dim, trace.particles, trace.generations()),
                    (2, 50, 51)
                );
                assert_eq!(record.iterations, 50);
            }
        }
        assert_eq!(watched.log().digest(), plain.log().digest(), "{name}");
    }
}
