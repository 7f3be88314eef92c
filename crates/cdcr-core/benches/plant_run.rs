//! One whole run of the simulated rig alone: 628 control steps at 0.01 s (the circle, 2π s),
//! 1 ms substeps, replaying the controls an exact MPC produced on the same rig, so only the
//! plant (servos, cables, IMU, estimator) is timed. Construction (with the `lab` preset's 1 s
//! rest of IMU samples) is included.
//!
//! `cargo bench -p cdcr-core --bench plant_run`

use std::hint::black_box;

use cdcr_core::controller::{Controller, ControllerConfig};
use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::{Plant, PlantConfig, SimulatedPlant};
use cdcr_core::trajectory::{ReferenceTrajectory, Task};
use criterion::{Criterion, criterion_group, criterion_main};

const PERIOD: f64 = 0.01;

/// The controls of a closed-loop circle run on `config`.
fn controls(config: &PlantConfig) -> Vec<[f64; 2]> {
    let geometry = RobotGeometry::default();
    let reference = ReferenceTrajectory::sample(
        &Task::Circle,
        &geometry,
        PERIOD,
        Task::Circle.natural_duration(),
    )
    .expect("circle");
    let mut controller =
        Controller::new(ControllerConfig::mpc(), geometry, PERIOD, 1).expect("mpc");
    let mut plant = SimulatedPlant::new(config, geometry, 1).expect("plant");
    (0..reference.steps())
        .map(|k| {
            let step = controller
                .step(&plant.measurement(), &reference.window(k))
                .expect("step");
            plant.advance(step.control, PERIOD);
            step.control
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let geometry = RobotGeometry::default();
    let mut group = c.benchmark_group("plant_run/circle_628_steps_0.01s");
    for name in PlantConfig::PRESETS {
        let config = PlantConfig::preset(name).expect("preset");
        let sequence = controls(&config);
        assert_eq!(sequence.len(), 628);
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut plant = SimulatedPlant::new(&config, geometry, 1).expect("plant");
                for control in &sequence {
                    plant.advance(*control, PERIOD);
                    black_box(plant.measurement());
                }
                black_box(plant.state())
            });
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
