//! One whole controller step (linearise, build `Ψ` and `Γ`, build the cost, solve) at Table 1
//! settings (`Mq = 20`, `Md = 1`, `N = 50`, 50 iterations), for each solver, with the state
//! constraints in place.
//!
//! Two situations: mid-approach on the circle (tracking error, θ bounds far away), and the
//! set-point near the θ bound (state rows that can bind inside the search box).
//!
//! `cargo bench -p cdcr-core --bench controller_step`

use std::hint::black_box;

use cdcr_core::controller::{Controller, ControllerConfig};
use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::trajectory::Task;
use criterion::{Criterion, criterion_group, criterion_main};

mod common;
use common::situation;

fn bench(c: &mut Criterion) {
    let geometry = RobotGeometry::default();
    let scenarios = [
        ("circle_k10", Task::Circle, 10),
        ("setpoint_k40", Task::Setpoint, 40),
    ];
    let controllers = [
        ("mpc_qp", ControllerConfig::mpc()),
        ("pso_mpc", ControllerConfig::pso_mpc()),
        ("qpso_mpc", ControllerConfig::qpso_mpc()),
    ];
    for (scenario, task, k) in scenarios {
        let (reference, measured, previous) = situation(&task, k);
        let mut group = c.benchmark_group(format!("controller_step/{scenario}"));
        for (name, config) in &controllers {
            let mut controller =
                Controller::new(config.clone(), geometry, reference.period, 7).expect("controller");
            let window = reference.window(k);
            group.bench_function(*name, |b| {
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
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
