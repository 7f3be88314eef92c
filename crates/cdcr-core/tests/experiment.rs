//! Experiments end to end: configuration round trips, determinism, bounds, the ideal plant.

#![allow(clippy::print_stderr)] // the tests report what they measure

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_core::cost::Bounds;
use cdcr_core::experiment::{self, ConfigError, ControllerSpec, ExperimentConfig, no_clock};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;

fn config(task: Task, controller: &str, plant: PlantConfig, seed: u64) -> ExperimentConfig {
    ExperimentConfig::paper(
        task,
        ControllerSpec::from_name(controller).expect("known"),
        plant,
        seed,
    )
}

#[test]
fn every_controller_tracks_the_circle_on_the_ideal_plant() {
    for name in ControllerSpec::NAMES {
        let (_, m) = experiment::run(
            &config(Task::Circle, name, PlantConfig::ideal(), 3),
            &mut no_clock,
        )
        .expect("run");
        let steady = m.steady_error_cm.expect("a 2π s run has a steady part");
        eprintln!(
            "{name}: circle mean {:.3} cm, after 4 s ≤ {steady:.4} cm",
            m.mean_error_cm
        );
        // The nonlinear rollout corrects the circle's approach more gently than the linear
        // model (whose frozen Jacobian over-predicts how a θ error grows): it is 0.05 cm away
        // around 4 s and well below soon after (see tests/nmpc.rs).
        let bound = if name == "qpso-nmpc" { 0.06 } else { 0.05 };
        assert!(steady < bound, "{name}: steady-state error {steady} cm");
    }
}

#[test]
fn no_logged_step_violates_the_bounds() {
    let bounds = Bounds::default();
    let theta_max = bounds.state_max[3].expect("θ bounded");
    for name in ControllerSpec::NAMES {
        for task in Task::BUILT_IN {
            let (log, m) = experiment::run(
                &config(task.clone(), name, PlantConfig::ideal(), 1),
                &mut no_clock,
            )
            .expect("run");
            let mut previous = [0.0, 0.0];
            for r in &log.records {
                for i in 0..2 {
                    assert!(
                        r.control[i] >= bounds.control_min[i]
                            && r.control[i] <= bounds.control_max[i],
                        "{name} {}: control {:?}",
                        task.name(),
                        r.control
                    );
                    assert!(
                        (r.control[i] - previous[i]).abs() <= bounds.increment_max[i] + 1e-9,
                        "{name} {}: increment",
                        task.name()
                    );
                }
                assert!(
                    r.state[3] >= -1e-12 && r.state[3] <= theta_max + 1e-9,
                    "{name} {}: θ = {}",
                    task.name(),
                    r.state[3]
                );
                previous = r.control;
            }
            // The θ bounds are soft in the prediction (eq 25): a step may use slack, but the
            // robot itself never leaves them (checked above).
            assert!(m.max_slack.is_finite(), "{name} {}", task.name());
        }
    }
}

#[test]
fn same_seed_same_log_other_seed_other_log() {
    for name in ControllerSpec::NAMES {
        let run = |seed| {
            experiment::run(
                &config(Task::Polyline, name, PlantConfig::lab(), seed),
                &mut no_clock,
            )
            .expect("run")
            .0
        };
        let (a, b, c) = (run(5), run(5), run(6));
        assert_eq!(a.to_csv(false), b.to_csv(false), "{name}");
        assert_eq!(a.digest(), b.digest(), "{name}");
        // The plant's noise differs with the seed, so every controller's run does.
        assert_ne!(a.digest(), c.digest(), "{name}");
    }
}

#[test]
fn json_round_trips_and_rejects_what_it_cannot_read() {
    for name in ControllerSpec::NAMES {
        let original = config(Task::Spiral, name, PlantConfig::lab(), 42);
        let text = original.to_json();
        assert_eq!(
            ExperimentConfig::from_json(&text).expect("own output reads back"),
            original
        );
    }
    let text = config(Task::Circle, "qpso-mpc", PlantConfig::ideal(), 0).to_json();
    assert!(matches!(
        ExperimentConfig::from_json("{"),
        Err(ConfigError::Malformed(_))
    ));
    assert!(matches!(
        ExperimentConfig::from_json(&text.replacen("\"version\": 1", "\"version\": 2", 1)),
        Err(ConfigError::Version { found: Some(2), .. })
    ));
    let unknown = text.replacen("\"seed\": 0", "\"seed\": 0, \"colour\": \"red\"", 1);
    assert!(matches!(
        ExperimentConfig::from_json(&unknown),
        Err(ConfigError::Malformed(_))
    ));
    let negative = text.replacen("\"period\": 0.05", "\"period\": -0.05", 1);
    assert!(matches!(
        ExperimentConfig::from_json(&negative),
        Err(ConfigError::Invalid(_))
    ));
}

#[test]
fn setpoint_reports_response_and_overshoot() {
    let (_, m) = experiment::run(
        &config(Task::Setpoint, "mpc", PlantConfig::ideal(), 0),
        &mut no_clock,
    )
    .expect("run");
    let response = m.response_time_s.expect("the set-point settles");
    assert!(response > 0.5 && response < 8.0, "response {response} s");
    let overshoot = m
        .overshoot_percent
        .expect("set-point has an overshoot figure");
    assert!((0.0..50.0).contains(&overshoot), "overshoot {overshoot} %");
    assert!(m.final_error_cm < 0.05);
}
