//! The situations the step benchmarks share: the ideal robot driven by the exact MPC to a step of
//! a task, so that every bench times its controller at the same state.

use cdcr_core::controller::{Controller, ControllerConfig};
use cdcr_core::cost::QpProblem;
use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::{IdealPlant, Plant};
use cdcr_core::trajectory::{ReferenceTrajectory, Task};

/// Drives the ideal robot with the exact MPC for `steps` steps and returns the reference, the
/// measured state there and the last control, with the controller that got there.
pub fn drive(task: &Task, steps: usize) -> (ReferenceTrajectory, [f64; 5], Controller) {
    drive_with(ControllerConfig::mpc(), task, steps)
}

/// As [`drive`], with the exact MPC of `config` (its horizon, its QP method); the reference
/// sampled past the run's end by the horizon.
pub fn drive_with(
    config: ControllerConfig,
    task: &Task,
    steps: usize,
) -> (ReferenceTrajectory, [f64; 5], Controller) {
    let geometry = RobotGeometry::default();
    let reference = ReferenceTrajectory::sample_with_lookahead(
        task,
        &geometry,
        task.paper_period(),
        task.natural_duration(),
        config.horizon.prediction + 1,
    )
    .expect("built-in task");
    let mut controller = Controller::new(config, geometry, reference.period, 0).expect("mpc");
    let mut plant = IdealPlant::new(geometry);
    for k in 0..steps {
        let step = controller
            .step(&plant.measurement(), &reference.window(k))
            .expect("step");
        plant.advance(step.control, reference.period);
    }
    (reference, plant.measurement(), controller)
}

/// The reference, the measured state and the last control after `steps` steps of `task`.
#[allow(dead_code)] // not every bench uses every situation
pub fn situation(task: &Task, steps: usize) -> (ReferenceTrajectory, [f64; 5], [f64; 2]) {
    let (reference, measured, controller) = drive(task, steps);
    (reference, measured, controller.previous_control())
}

/// The QP of step `steps` of `task` (the exact MPC's, reached as in [`situation`]).
#[allow(dead_code)]
pub fn problem(task: &Task, steps: usize) -> QpProblem {
    let (reference, measured, mut controller) = drive(task, steps);
    controller
        .problem(&measured, &reference.window(steps))
        .expect("problem")
        .clone()
}
