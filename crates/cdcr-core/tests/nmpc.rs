//! QPSO-NMPC: its objective against a scalar rollout, and the controller in closed loop with the
//! ideal robot, beside the linear MPC.

#![allow(clippy::print_stderr)] // the tests report the errors they check

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use core::f64::consts::PI;

use cdcr_core::controller::{Controller, ControllerConfig, TrackingController};
use cdcr_core::kinematics::{JointState, RobotGeometry, tip_position, wrap_angle};
use cdcr_core::model::Horizon;
use cdcr_core::nmpc::{NmpcConfig, NonlinearController};
use cdcr_core::plant::{IdealPlant, Plant};
use cdcr_core::solver::rng::SwarmRng;
use cdcr_core::solver::swarm::SwarmObjective;
use cdcr_core::trajectory::{Reference, ReferenceTrajectory, ReferenceWindow, Task};

/// Eq 20 on the nonlinear rollout, written out step by step with the kinematics' own
/// `tip_position` and `wrap_angle`, plus the swarm's penalty on later control bounds. The
/// increments act on the control error `w̃ = h − h_d` and the control is `h = h_d + w̃`
/// (eqs 17–19); holding the actual control (`reference_feedforward: false`) is the same with
/// `h_d = 0`.
fn scalar_rollout_cost(
    config: &NmpcConfig,
    geometry: &RobotGeometry,
    period: f64,
    measured: &[f64; 5],
    previous: [f64; 2],
    window: &ReferenceWindow<'_>,
    dw: &[f64],
) -> f64 {
    let (w, b) = (&config.weights, &config.bounds);
    let reference_rate = |j: usize| {
        if config.reference_feedforward {
            window.at(j).control
        } else {
            [0.0; 2]
        }
    };
    // w̃(k−1) = h(k−1) − h_d(k).
    let now = reference_rate(0);
    let mut error = [previous[0] - now[0], previous[1] - now[1]];
    let (mut theta, mut alpha) = (measured[3], measured[4]);
    let mut cost = 0.0;
    let mut slack: f64 = 0.0;
    let mut violation = 0.0;
    for j in 0..config.horizon.prediction {
        let h_d = reference_rate(j);
        if j < config.horizon.control {
            for c in 0..2 {
                let d = dw[2 * j + c];
                error[c] += d;
                cost += w.increment[c] * d * d;
            }
        }
        let h = [h_d[0] + error[0], h_d[1] + error[1]];
        if j > 0 && j < config.horizon.control {
            for c in 0..2 {
                let v = (h[c] - b.control_max[c])
                    .max(b.control_min[c] - h[c])
                    .max(0.0);
                violation += v * v;
            }
        }
        theta += period * h[0];
        alpha += period * h[1];
        let p = tip_position(geometry, JointState::new(theta, alpha));
        let target = window.at(j + 1).state;
        let e_alpha = wrap_angle(alpha - target[4]);
        let state = [p.x, p.y, p.z, theta, target[4] + e_alpha];
        for c in 0..5 {
            let e = if c == 4 {
                e_alpha
            } else {
                state[c] - target[c]
            };
            cost += w.state[c] * e * e;
            if let Some(lo) = b.state_min[c] {
                slack = slack.max(lo - state[c]);
            }
            if let Some(hi) = b.state_max[c] {
                slack = slack.max(state[c] - hi);
            }
        }
    }
    cost + w.slack * slack * slack + config.qpso.swarm.penalty * violation
}

/// A reference that winds `α` and sweeps `θ` down through 0, so a rollout meets the series
/// branch, the θ bounds and angle wrapping, at rates that change every step (so that following
/// them and holding the control differ).
fn sweeping_reference(geometry: &RobotGeometry) -> Vec<Reference> {
    (0..60)
        .map(|k| {
            let t = 0.05 * f64::from(k);
            let j = JointState::new(
                0.3 - 0.4 * t + 0.1 * libm::sin(4.0 * t),
                1.0 + 2.0 * t + 0.5 * libm::sin(2.0 * t),
            );
            let p = tip_position(geometry, j);
            Reference {
                state: [p.x, p.y, p.z, j.theta, j.alpha],
                control: [-0.4 + 0.4 * libm::cos(4.0 * t), 2.0 + libm::cos(2.0 * t)],
            }
        })
        .collect()
}

#[test]
fn objective_equals_a_scalar_rollout_of_eq_20() {
    objective_equals_the_scalar_rollout(true);
}

#[test]
fn held_control_objective_equals_a_scalar_rollout_of_eq_20() {
    objective_equals_the_scalar_rollout(false);
}

/// The swarm objective against [`scalar_rollout_cost`] over random points, the box's corners and
/// 0, in cases that meet every branch, following the reference's rates or holding the control.
fn objective_equals_the_scalar_rollout(reference_feedforward: bool) {
    let geometry = RobotGeometry::default();
    let refs = sweeping_reference(&geometry);
    let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
    let period = 0.05;
    let mut tight = NmpcConfig::default();
    tight.bounds.state_max[3] = Some(0.35);
    tight.bounds.state_min[0] = Some(-1.0);
    let mut long_control = NmpcConfig {
        horizon: Horizon::new(12, 4),
        ..NmpcConfig::default()
    };
    long_control.bounds.control_max = [0.6, 4.0];
    // A horizon over which α may turn by more than 2π: the general wrap.
    let long_horizon = NmpcConfig {
        horizon: Horizon::new(45, 1),
        ..NmpcConfig::default()
    };
    let cases = [
        // (config, measured θ, α, previous control)
        (NmpcConfig::default(), 0.32, 1.05, [-0.3, 1.8]),
        (NmpcConfig::default(), 1.7, -2.9, [1.5, -3.5]),
        // A measured α wrapped while the reference's runs on past π: the error must wrap.
        (NmpcConfig::default(), 0.25, 1.1 - 2.0 * PI, [-0.4, 2.0]),
        (tight, 0.3, 1.0, [0.2, 2.0]),
        (long_control, 0.05, 0.9, [-0.2, 1.0]),
        (long_horizon, 0.25, 1.1 + 2.0 * PI, [0.3, 3.9]),
        // Straight start.
        (NmpcConfig::default(), 0.0, 0.0, [0.0, 0.0]),
    ];
    let mut rng = SwarmRng::from_seed(3);
    for (case, (config, theta, alpha, previous)) in cases.iter().enumerate() {
        let config = &NmpcConfig {
            reference_feedforward,
            ..*config
        };
        let other = NmpcConfig {
            reference_feedforward: !reference_feedforward,
            ..*config
        };
        let mut apart: f64 = 0.0;
        let p = tip_position(&geometry, JointState::new(*theta, *alpha));
        let measured = [p.x, p.y, p.z, *theta, *alpha];
        let mut controller =
            NonlinearController::new(*config, geometry, period, 0).expect("controller");
        controller.set_previous_control(*previous);
        let mut objective = controller
            .objective(&measured, &window)
            .expect("finite")
            .clone();
        let dim = objective.dim();
        assert_eq!(dim, 2 * config.horizon.control);
        // A swarm of random points in the box, its corners and 0, coordinate-major.
        let mut points: Vec<Vec<f64>> = (0..40)
            .map(|_| {
                (0..dim)
                    .map(|d| rng.between(objective.lower()[d], objective.upper()[d]))
                    .collect()
            })
            .collect();
        points.push(vec![0.0; dim]);
        points.push(objective.lower().to_vec());
        points.push(objective.upper().to_vec());
        let count = points.len();
        let mut x = vec![0.0; dim * count];
        for (i, point) in points.iter().enumerate() {
            for d in 0..dim {
                x[d * count + i] = point[d];
            }
        }
        let mut cost = vec![0.0; count];
        objective.evaluate(&x, &mut cost);
        for (point, &got) in points.iter().zip(&cost) {
            let want = scalar_rollout_cost(
                config, &geometry, period, &measured, *previous, &window, point,
            );
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1e-12),
                "case {case} at {point:?}: {got} vs {want}"
            );
            let assessed = objective.assess(point).expect("right length");
            let penalised = assessed.cost + config.qpso.swarm.penalty * assessed.control_violation;
            assert_eq!(penalised.to_bits(), got.to_bits(), "case {case}");
            let otherwise = scalar_rollout_cost(
                &other, &geometry, period, &measured, *previous, &window, point,
            );
            apart = apart.max((otherwise - want).abs() / want.abs().max(1e-12));
        }
        // The reference's changing rates make the two rollouts differ.
        assert!(apart > 1e-3, "case {case}: the semantics agree ({apart:e})");
    }
}

struct Run {
    errors: Vec<f64>,
    controls: Vec<[f64; 2]>,
    states: Vec<[f64; 5]>,
}

/// Drives the ideal robot for `steps` steps of `reference` (which may run on further, so that
/// the controller's horizon sees the path continue).
fn run(
    controller: &mut dyn TrackingController,
    reference: &ReferenceTrajectory,
    steps: usize,
) -> Run {
    let mut plant = IdealPlant::new(RobotGeometry::default());
    let mut out = Run {
        errors: Vec::new(),
        controls: Vec::new(),
        states: Vec::new(),
    };
    for k in 0..steps {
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

fn sampled(task: &Task, extra: f64) -> ReferenceTrajectory {
    ReferenceTrajectory::sample(
        task,
        &RobotGeometry::default(),
        task.paper_period(),
        task.natural_duration() + extra,
    )
    .expect("task")
}

/// The task's natural run, with the reference sampled one horizon (`Mq·T`) further: past its
/// end a reference window holds the last sample, which a controller that compares its rollout
/// with the reference reads as "stop there" (see `circle_end_is_read_as_a_stop`).
fn run_task(config: &ControllerChoice, task: &Task, seed: u64) -> Run {
    let natural = sampled(task, 0.0).steps();
    #[allow(clippy::cast_precision_loss)]
    let horizon = NmpcConfig::default().horizon.prediction as f64 * task.paper_period();
    let reference = sampled(task, horizon);
    let geometry = RobotGeometry::default();
    match config {
        ControllerChoice::Nonlinear(config) => {
            let mut controller =
                NonlinearController::new(*config, geometry, reference.period, seed)
                    .expect("controller");
            run(&mut controller, &reference, natural)
        }
        ControllerChoice::Linear(config) => {
            let mut controller = Controller::new(config.clone(), geometry, reference.period, seed)
                .expect("controller");
            run(&mut controller, &reference, natural)
        }
    }
}

enum ControllerChoice {
    Nonlinear(NmpcConfig),
    Linear(ControllerConfig),
}

fn run_nmpc(task: &Task, seed: u64) -> Run {
    run_task(
        &ControllerChoice::Nonlinear(NmpcConfig::default()),
        task,
        seed,
    )
}

fn mean(values: &[f64]) -> f64 {
    #[allow(clippy::cast_precision_loss)]
    let n = values.len() as f64;
    values.iter().sum::<f64>() / n
}

#[test]
fn qpso_nmpc_tracks_the_circle_on_the_ideal_robot() {
    let r = run_nmpc(&Task::Circle, 1);
    let l = run_task(
        &ControllerChoice::Linear(ControllerConfig::qpso_mpc()),
        &Task::Circle,
        1,
    );
    let steady = |errors: &[f64]| errors[80..].iter().copied().fold(0.0, f64::max);
    eprintln!(
        "circle: qpso-nmpc mean {:.3} cm, max after 4 s {:.4} cm; \
         qpso-mpc mean {:.3} cm, max after 4 s {:.4} cm",
        mean(&r.errors),
        steady(&r.errors),
        mean(&l.errors),
        steady(&l.errors),
    );
    // After 4 s (80 steps at 0.05 s) the error is below 0.06 cm (0.052 cm at 4.05 s, then
    // falling by a factor 0.93 a step). The exact model converges a little more slowly than the
    // linear MPC (0.043 cm there), whose frozen linearisation over-predicts how a θ error grows
    // along the turning circle and so corrects harder.
    assert!(
        steady(&r.errors) < 0.06,
        "steady-state error {} cm",
        steady(&r.errors)
    );
    assert!(r.errors[90..].iter().all(|&e| e < 0.05));
    assert!(*r.errors.last().expect("steps") < 0.005);
}

#[test]
fn circle_end_is_read_as_a_stop() {
    // Sampled only over its natural duration, the circle's window holds the end point past
    // t = 2π, and its last rate: the rollout, predicting that rate to carry on (Md = 1, the
    // error held), brakes early and trails the last second of the circle. The linear MPC, which never compares its prediction
    // with future reference states, does not.
    let reference = sampled(&Task::Circle, 0.0);
    let mut controller = NonlinearController::new(
        NmpcConfig::default(),
        RobotGeometry::default(),
        reference.period,
        1,
    )
    .expect("controller");
    let r = run(&mut controller, &reference, reference.steps());
    let last = *r.errors.last().expect("steps");
    let braking = r.controls.last().expect("steps")[1];
    eprintln!("circle ending at its window: final error {last:.3} cm, final α̇ {braking:.3} rad/s");
    assert!(r.errors[100] < 0.05 && last > 1.0 && braking < 0.6);
}

#[test]
fn following_the_reference_rates_beats_holding_the_control_on_the_cardioid() {
    // With Md = 1, one actual control held over the horizon cannot follow the cardioid's turn of
    // θ̇_d from +2/3 to −2/3 rad/s at t = π: from a horizon before it the optimum compromises and
    // the error peaks at ≈ 3.6 cm just after it, against ≈ 0.3 cm holding the control error
    // (elsewhere h_d is constant and the two agree). Measured at seed 1: mean 0.928 cm against
    // 1.559 cm.
    let follow = run_nmpc(&Task::Cardioid, 1);
    let held = run_task(
        &ControllerChoice::Nonlinear(NmpcConfig {
            reference_feedforward: false,
            ..NmpcConfig::default()
        }),
        &Task::Cardioid,
        1,
    );
    let (follow, held) = (mean(&follow.errors), mean(&held.errors));
    eprintln!("cardioid: qpso-nmpc mean {follow:.3} cm following h_d, {held:.3} cm holding h");
    assert!(follow < 0.7 * held, "{follow} cm against {held} cm");
}

#[test]
fn qpso_nmpc_reaches_the_setpoint_within_bounds() {
    let r = run_nmpc(&Task::Setpoint, 2);
    let last = *r.errors.last().expect("steps");
    assert!(last < 0.05, "final error {last} cm");
    let bounds = NmpcConfig::default().bounds;
    let theta_max = bounds.state_max[3].expect("bounded θ");
    let mut peak: f64 = 0.0;
    for (c, s) in r.controls.iter().zip(&r.states) {
        for i in 0..2 {
            assert!(
                c[i] >= bounds.control_min[i] && c[i] <= bounds.control_max[i],
                "control {c:?}"
            );
        }
        assert!(s[3] >= 0.0 && s[3] <= theta_max + 1e-9, "θ = {}", s[3]);
        peak = peak.max(s[3]);
    }
    let mut previous = [0.0; 2];
    for c in &r.controls {
        for i in 0..2 {
            assert!(
                (c[i] - previous[i]).abs() <= bounds.increment_max[i] + 1e-9,
                "increment {previous:?} → {c:?}"
            );
        }
        previous = *c;
    }
    let settled = r.errors.iter().position(|&e| e < 0.05).expect("settles");
    eprintln!(
        "setpoint: final error {last:.2e} cm, mean {:.3} cm, below 0.05 cm from step {settled}, \
         peak θ {peak:.4} rad (bound {theta_max:.4})",
        mean(&r.errors)
    );
}

#[test]
fn same_seed_same_bits_other_seed_other_bits() {
    let a = run_nmpc(&Task::Cardioid, 9);
    let b = run_nmpc(&Task::Cardioid, 9);
    assert_eq!(a.controls, b.controls, "same seed must give the same run");
    let c = run_nmpc(&Task::Cardioid, 10);
    assert_ne!(
        a.controls, c.controls,
        "another seed must change the swarm's run"
    );
}

#[test]
fn for_a_small_error_the_first_control_is_close_to_the_linear_mpcs() {
    // Where the linearisation is accurate, the nonlinear optimum is close to the exact QP's. At a
    // set-point (reference at rest) it is accurate to first order in the error: the gap is
    // second order (≈ 0.1 % of the correction at 0.01 rad, 0.01 % at 0.001 rad). On a moving
    // reference the linear model is frozen at step k for the whole 1 s horizon while the
    // Jacobian turns with α_d, so a gap of 5–20 % of the correction remains however small the
    // error.
    let geometry = RobotGeometry::default();
    let cases = [
        // (task, step, perturbation of (θ, α) in rad, largest gap / correction)
        (Task::Setpoint, 20, [0.01, -0.01], 0.01),
        (Task::Setpoint, 20, [-0.005, 0.02], 0.01),
        (Task::Setpoint, 20, [0.001, -0.001], 0.001),
        (Task::Circle, 40, [0.01, 0.01], 0.3),
        (Task::Circle, 40, [-0.01, 0.005], 0.3),
        (Task::Circle, 40, [0.001, 0.001], 0.3),
        (Task::Spiral, 300, [0.005, -0.005], 0.1),
        (Task::Spiral, 300, [0.0005, -0.0005], 0.1),
    ];
    for (task, k, [dtheta, dalpha], tolerance) in cases {
        let reference = sampled(&task, 0.0);
        let now = reference.samples[k];
        let joint = JointState::new(now.state[3] + dtheta, now.state[4] + dalpha);
        let p = tip_position(&geometry, joint);
        let measured = [p.x, p.y, p.z, joint.theta, joint.alpha];
        let window = reference.window(k);
        let mut linear =
            Controller::new(ControllerConfig::mpc(), geometry, reference.period, 0).expect("mpc");
        linear.set_previous_control(now.control);
        let exact = linear.step(&measured, &window).expect("step").control;
        let mut nonlinear =
            NonlinearController::new(NmpcConfig::default(), geometry, reference.period, 5)
                .expect("nmpc");
        nonlinear.set_previous_control(now.control);
        let swarm = nonlinear.step(&measured, &window).expect("step").control;
        let correction =
            cdcr_core::kinematics::hypot(exact[0] - now.control[0], exact[1] - now.control[1]);
        let gap = cdcr_core::kinematics::hypot(swarm[0] - exact[0], swarm[1] - exact[1]);
        eprintln!(
            "{} k={k} δΘ=({dtheta}, {dalpha}): mpc {exact:?}, qpso-nmpc {swarm:?}, \
             correction {correction:.2e}, gap {:.2} %",
            task.name(),
            100.0 * gap / correction
        );
        assert!(correction > 1e-4, "{}: a real correction", task.name());
        assert!(
            gap <= tolerance * correction,
            "{} δΘ=({dtheta}, {dalpha}): gap {gap} for a correction of {correction}",
            task.name()
        );
    }
}
