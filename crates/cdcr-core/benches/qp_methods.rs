//! The exact MPC step with each QP method, side by side in one run: Clarabel's interior point,
//! the dense dual active-set method, and `auto`, at Table 1 settings (`Mq = 20`, `Md = 1`) under
//! both readings of `Md` (`moves`: 2 increments; `paper`: `Md + 1`, 4 increments), with the state
//! and cable-speed constraints in place. The same two situations as `controller_step`:
//! mid-approach on the circle, and the set-point near the θ bound.
//!
//! Per situation and reading (`qp_methods/{situation}/{reading}/…`):
//! - `build`: linearise, `Ψ`, `Γ`, the QP (what every method pays);
//! - `step/{method}`: one whole controller step (build + solve), the step repeated, so the
//!   active-set method is warm started from the same step's active set;
//! - `solve/{interior_point, active_set_warm, active_set_cold}`: the solve alone on the built
//!   QP, the active-set method warm (the last active set) and cold (forgotten each time).
//!
//! Then `qp_methods/size/md{Md}`: the solve alone for `Md = 1 … 20` moves at `Mq = 20` (the
//! basis of `auto`'s size limit).
//!
//! `cargo bench -p cdcr-core --bench qp_methods`

use std::hint::black_box;
use std::time::Duration;

use cdcr_core::controller::{Controller, ControllerConfig};
use cdcr_core::cost::QpProblem;
use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::model::{ControlReading, Horizon};
use cdcr_core::solver::{ActiveSetSolver, QpMethod, QpSettings, QpSolver, Solver, SolverConfig};
use cdcr_core::trajectory::{ReferenceTrajectory, Task};
use criterion::{Criterion, criterion_group, criterion_main};

mod common;

fn config(horizon: Horizon, method: QpMethod) -> ControllerConfig {
    let mut c = ControllerConfig::with_solver(SolverConfig::Qp(QpSettings {
        method,
        ..QpSettings::default()
    }));
    c.horizon = horizon;
    c
}

/// The ideal robot driven by the exact MPC of `horizon` for `steps` steps: the reference, the
/// measured state and the last control there.
fn situation(
    task: &Task,
    horizon: Horizon,
    steps: usize,
) -> (ReferenceTrajectory, [f64; 5], [f64; 2]) {
    let config = config(horizon, QpMethod::InteriorPoint);
    let (reference, measured, controller) = common::drive_with(config, task, steps);
    (reference, measured, controller.previous_control())
}

/// The QP of step `k` of `situation`.
fn problem_at(
    horizon: Horizon,
    reference: &ReferenceTrajectory,
    measured: &[f64; 5],
    previous: [f64; 2],
    k: usize,
) -> QpProblem {
    let mut controller = Controller::new(
        config(horizon, QpMethod::InteriorPoint),
        RobotGeometry::default(),
        reference.period,
        0,
    )
    .expect("mpc");
    controller.set_previous_control(previous);
    controller
        .problem(measured, &reference.window(k))
        .expect("problem")
        .clone()
}

fn solves(c: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>, p: &QpProblem) {
    let mut ip = QpSolver::new(QpSettings::default());
    c.bench_function("solve/interior_point", |b| {
        b.iter(|| black_box(ip.solve(black_box(p), None).expect("solve")));
    });
    let mut warm = ActiveSetSolver::default();
    c.bench_function("solve/active_set_warm", |b| {
        b.iter(|| black_box(warm.solve(black_box(p)).expect("solve")));
    });
    let mut cold = ActiveSetSolver::default();
    c.bench_function("solve/active_set_cold", |b| {
        b.iter(|| {
            cold.forget();
            black_box(cold.solve(black_box(p)).expect("solve"))
        });
    });
}

fn bench(c: &mut Criterion) {
    let geometry = RobotGeometry::default();
    let situations = [
        ("circle_k10", Task::Circle, 10),
        ("setpoint_k40", Task::Setpoint, 40),
    ];
    for (name, task, k) in situations {
        for reading in [ControlReading::Moves, ControlReading::Paper] {
            let horizon = Horizon {
                reading,
                ..Horizon::default()
            };
            let (reference, measured, previous) = situation(&task, horizon, k);
            let window = reference.window(k);
            let mut group = c.benchmark_group(format!("qp_methods/{name}/{}", reading.name()));
            let mut builder = Controller::new(
                config(horizon, QpMethod::InteriorPoint),
                geometry,
                reference.period,
                7,
            )
            .expect("controller");
            group.bench_function("build", |b| {
                b.iter(|| {
                    builder.set_previous_control(previous);
                    black_box(
                        builder
                            .problem(black_box(&measured), &window)
                            .expect("problem")
                            .dim,
                    )
                });
            });
            for method in [QpMethod::InteriorPoint, QpMethod::ActiveSet, QpMethod::Auto] {
                let mut controller =
                    Controller::new(config(horizon, method), geometry, reference.period, 7)
                        .expect("controller");
                group.bench_function(format!("step/{}", method.name()), |b| {
                    b.iter(|| {
                        controller.set_previous_control(previous);
                        black_box(
                            controller
                                .step(black_box(&measured), &window)
                                .expect("step"),
                        )
                    });
                });
            }
            solves(
                &mut group,
                &problem_at(horizon, &reference, &measured, previous, k),
            );
            group.finish();
        }
    }
    for md in [1, 2, 5, 10, 20] {
        let horizon = Horizon::new(20, md);
        let (reference, measured, previous) = situation(&Task::Circle, horizon, 10);
        let p = problem_at(horizon, &reference, &measured, previous, 10);
        let mut group = c.benchmark_group(format!("qp_methods/size/md{md}"));
        solves(&mut group, &p);
        group.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(50)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
