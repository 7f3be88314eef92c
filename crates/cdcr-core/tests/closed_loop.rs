//! The three controllers in closed loop with the ideal robot.

#![allow(clippy::print_stderr)] // the tests report the errors they check

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_core::controller::{Controller, ControllerConfig};
use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::{IdealPlant, Plant};
use cdcr_core::trajectory::{ReferenceTrajectory, Task};

struct Run {
    errors: Vec<f64>,
    controls: Vec<[f64; 2]>,
    states: Vec<[f64; 5]>,
}

fn run(config: &ControllerConfig, task: &Task, seed: u64) -> Run {
    let geometry = RobotGeometry::default();
    let reference = ReferenceTrajectory::sample(
        task,
        &geometry,
        task.paper_period(),
        task.natural_duration(),
    )
    .expect("task");
    let mut controller =
        Controller::new(config.clone(), geometry, reference.period, seed).expect("controller");
    let mut plant = IdealPlant::new(geometry);
    let mut out = Run {
        errors: Vec::new(),
        controls: Vec::new(),
        states: Vec::new(),
    };
    for k in 0..reference.steps() {
        let step = controller
            .step(&plant.measurement(), &reference.window(k))
            .expect("step");
        plant.advance(step.control, reference.period);
        let s = plant.state();
        let d = reference.samples[k + 1].state;
        out.errors.push(
            ((s[0] - d[0]) * (s[0] - d[0])
                + (s[1] - d[1]) * (s[1] - d[1])
                + (s[2] - d[2]) * (s[2] - d[2]))
                .sqrt(),
        );
        out.controls.push(step.control);
        out.states.push(s);
    }
    out
}

fn configs() -> [(&'static str, ControllerConfig); 3] {
    [
        ("mpc", ControllerConfig::mpc()),
        ("pso-mpc", ControllerConfig::pso_mpc()),
        ("qpso-mpc", ControllerConfig::qpso_mpc()),
    ]
}

#[test]
fn every_controller_tracks_the_circle_on_the_ideal_robot() {
    for (name, config) in configs() {
        let r = run(&config, &Task::Circle, 1);
        // After 4 s (80 steps at 0.05 s) the error is below 0.05 cm.
        let steady = r.errors[80..].iter().copied().fold(0.0, f64::max);
        assert!(steady < 0.05, "{name}: steady-state error {steady} cm");
        #[allow(clippy::cast_precision_loss)]
        let mean = r.errors.iter().sum::<f64>() / r.errors.len() as f64;
        eprintln!("{name}: circle mean error {mean:.3} cm, steady max {steady:.4} cm");
    }
}

#[test]
fn every_controller_reaches_the_setpoint_within_bounds() {
    for (name, config) in configs() {
        let r = run(&config, &Task::Setpoint, 2);
        let last = *r.errors.last().expect("steps");
        assert!(last < 0.05, "{name}: final error {last} cm");
        let bounds = config.bounds;
        let theta_max = bounds.state_max[3].expect("bounded θ");
        for (c, s) in r.controls.iter().zip(&r.states) {
            for i in 0..2 {
                assert!(
                    c[i] >= bounds.control_min[i] && c[i] <= bounds.control_max[i],
                    "{name}: control {c:?}"
                );
            }
            assert!(
                s[3] >= 0.0 && s[3] <= theta_max + 1e-9,
                "{name}: θ = {}",
                s[3]
            );
        }
        for w in r.controls.windows(2) {
            for i in 0..2 {
                assert!(
                    (w[1][i] - w[0][i]).abs() <= bounds.increment_max[i] + 1e-9,
                    "{name}: increment"
                );
            }
        }
    }
}

#[test]
fn same_seed_same_bits_other_seed_other_bits() {
    for (name, config) in configs() {
        let a = run(&config, &Task::Cardioid, 9);
        let b = run(&config, &Task::Cardioid, 9);
        assert_eq!(
            a.controls, b.controls,
            "{name}: same seed must give the same run"
        );
        if name != "mpc" {
            let c = run(&config, &Task::Cardioid, 10);
            assert_ne!(
                a.controls, c.controls,
                "{name}: another seed must change the swarm's run"
            );
        }
    }
}
