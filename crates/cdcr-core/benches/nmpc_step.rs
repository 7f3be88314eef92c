//! One whole QPSO-NMPC step (set the rollout objective up, run the swarm over the nonlinear
//! rollout) at Table 1 settings (`Mq = 20`, `Md = 1`, `N = 50`, 50 iterations), with the state
//! constraints in place: the same two situations as `controller_step`, to be read beside its
//! `qpso_mpc` numbers, and the cardioid's corner, where the reference's rates change within the
//! horizon. `qpso_nmpc` follows the reference's rates (the default), `qpso_nmpc_held` holds the
//! actual control (`reference_feedforward: false`).
//!
//! `cargo bench -p cdcr-core --bench controller_step --bench nmpc_step`

use std::hint::black_box;

use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::nmpc::{NmpcConfig, NonlinearController};
use cdcr_core::trajectory::Task;
use criterion::{Criterion, criterion_group, criterion_main};

mod common;
use common::situation;

fn bench(c: &mut Criterion) {
    let geometry = RobotGeometry::default();
    let scenarios = [
        ("circle_k10", Task::Circle, 10),
        ("setpoint_k40", Task::Setpoint, 40),
        ("cardioid_k50", Task::Cardioid, 50),
    ];
    for (scenario, task, k) in scenarios {
        let (reference, measured, previous) = situation(&task, k);
        let mut group = c.benchmark_group(format!("nmpc_step/{scenario}"));
        let window = reference.window(k);
        for (name, reference_feedforward) in [("qpso_nmpc", true), ("qpso_nmpc_held", false)] {
            let config = NmpcConfig {
                reference_feedforward,
                ..NmpcConfig::default()
            };
            let mut controller = NonlinearController::new(config, geometry, reference.period, 7)
                .expect("controller");
            group.bench_function(name, |b| {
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
