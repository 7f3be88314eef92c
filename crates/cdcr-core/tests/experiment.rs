//! Experiments end to end: configuration round trips, determinism, bounds, the ideal plant.

#![allow(clippy::print_stderr)] // the tests report what they measure

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_core::cost::Bounds;
use cdcr_core::experiment::{self, ConfigError, ControllerSpec, ExperimentConfig, no_clock};
use cdcr_core::plant::PlantConfig;
use cdcr_core::solver::rng::SwarmGenerator;
use cdcr_core::solver::{QpMethod, QpSettings, SolverConfig};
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
            let geometry = cdcr_core::kinematics::RobotGeometry::default();
            let cable_max = bounds.cable_speed_max.expect("cable speed bounded");
            let mut previous = [0.0, 0.0];
            for r in &log.records {
                // The cable-speed bound (eq 29) holds at the state the control was planned at.
                let joint = cdcr_core::kinematics::JointState::new(r.estimate[3], r.estimate[4]);
                let fastest = cdcr_core::kinematics::cable_speeds(&geometry, joint, r.control)
                    .iter()
                    .fold(0.0_f64, |m, v| m.max(v.abs()));
                assert!(
                    fastest <= cable_max * (1.0 + 1e-9),
                    "{name} {}: cable at {fastest} cm/s",
                    task.name()
                );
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
fn a_version_2_file_reads_with_the_solvers_it_was_run_with() {
    // Version 2 left `method` and `generator` to defaults that version 3 changed: the upgrade
    // writes out the old ones, so the file replays as it did.
    for name in ControllerSpec::NAMES {
        let current = config(Task::Circle, name, PlantConfig::lab(), 5);
        let mut v2: serde_json::Value = serde_json::from_str(&current.to_json()).unwrap();
        v2["version"] = 2.into();
        let settings = if v2["controller"].get("solver").is_some() {
            "solver"
        } else {
            "qpso"
        };
        let solver = v2["controller"][settings].as_object_mut().unwrap();
        solver.remove("method");
        solver.remove("generator");
        let read = ExperimentConfig::from_json(&v2.to_string()).expect("a version-2 file");
        assert_eq!(read.version, experiment::CONFIG_VERSION);
        match &read.controller {
            ControllerSpec::Linear(c) => match &c.solver {
                SolverConfig::Qp(s) => assert_eq!(s.method, QpMethod::InteriorPoint, "{name}"),
                SolverConfig::Pso(s) => assert_eq!(s.swarm.generator, SwarmGenerator::Stream),
                SolverConfig::Qpso(s) => assert_eq!(s.swarm.generator, SwarmGenerator::Stream),
            },
            ControllerSpec::Nonlinear(c) => {
                assert_eq!(c.qpso.swarm.generator, SwarmGenerator::Stream);
            }
            _ => unreachable!("the four named controllers"),
        }
        // What version 3 writes for itself stays version 3's.
        let again = ExperimentConfig::from_json(&current.to_json()).unwrap();
        assert_eq!(again, current, "{name}");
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
        ExperimentConfig::from_json(&text.replacen("\"version\": 3", "\"version\": 4", 1)),
        Err(ConfigError::Version { found: Some(4), .. })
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

/// The IMU's hidden noise state after every step of `config`: orientation error and
/// accelerometer bias, bit for bit, plus the controls applied.
fn noise_and_controls(config: &ExperimentConfig) -> (Vec<[u64; 6]>, Vec<[f64; 2]>) {
    let mut run = experiment::Experiment::new(config.clone()).expect("valid");
    let mut noise = Vec::new();
    let mut controls = Vec::new();
    while let Some(record) = run.step(&mut no_clock).expect("step") {
        controls.push(record.control);
        let imu = run.plant().imu();
        let (e, b) = (imu.orientation_error(), imu.bias());
        noise.push([e[0], e[1], e[2], b[0], b[1], b[2]].map(f64::to_bits));
    }
    (noise, controls)
}

#[test]
fn the_plant_seed_fixes_the_noise_while_the_swarm_seed_changes_the_draws() {
    let mut base = config(Task::Cardioid, "qpso-mpc", PlantConfig::lab(), 0);
    base.duration = 2.0;
    base.plant_seed = Some(11);
    let with_swarm = |swarm| ExperimentConfig {
        swarm_seed: Some(swarm),
        ..base.clone()
    };
    let (noise_a, controls_a) = noise_and_controls(&with_swarm(1));
    let (noise_b, controls_b) = noise_and_controls(&with_swarm(2));
    // The plant's noise and bias: bit-identical; the swarm's draws (hence the controls): not.
    assert_eq!(noise_a, noise_b);
    assert_ne!(controls_a, controls_b);
    // A new plant seed with the same swarm seed changes the noise.
    let (noise_c, _) = noise_and_controls(&ExperimentConfig {
        plant_seed: Some(12),
        ..with_swarm(1)
    });
    assert_ne!(noise_a, noise_c);
    // The old single seed reads as both: seed = s is plant_seed = swarm_seed = s.
    let single = config(Task::Cardioid, "qpso-mpc", PlantConfig::lab(), 11);
    let split = ExperimentConfig {
        seed: 99,
        plant_seed: Some(11),
        swarm_seed: Some(11),
        ..single.clone()
    };
    let digest = |c: &ExperimentConfig| experiment::run(c, &mut no_clock).expect("run").1.digest;
    assert_eq!(digest(&single), digest(&split));
}

#[test]
fn the_exact_mpc_with_near_hard_bounds_completes_and_counts_its_fallbacks() {
    // ρ = 1e9 and θ ≤ 5π/6 − 0.1 on the lab cardioid, seed 0: Clarabel stops short
    // (InsufficientProgress) at some steps; the run goes on with the fallback.
    // The setting the failure was found in: the first presets (lab servo at 3.49 cm/s, the box).
    let lab_v1 = PlantConfig::preset_of("lab", 1).expect("version 1");
    let mut c = config(Task::Cardioid, "mpc", lab_v1, 0);
    if let ControllerSpec::Linear(linear) = &mut c.controller {
        // Clarabel alone (the active-set method of `auto` solves these steps).
        linear.solver = SolverConfig::Qp(QpSettings {
            method: QpMethod::InteriorPoint,
            ..QpSettings::default()
        });
        linear.bounds = Bounds::box_v1();
        linear.weights.slack = 1e9;
        linear.bounds.state_max[3] = Some(5.0 * core::f64::consts::PI / 6.0 - 0.1);
    }
    let (log, m) = experiment::run(&c, &mut no_clock).expect("the run completes");
    eprintln!(
        "ρ = 1e9: {} fallbacks in {} steps, mean error {:.3} cm",
        m.fallbacks, m.steps, m.mean_error_cm
    );
    assert_eq!(m.steps, log.records.len());
    assert!(m.fallbacks > 0, "the near-hard bounds make Clarabel fail");
    assert_eq!(
        m.fallbacks,
        log.records.iter().filter(|r| r.fallback).count()
    );
    // The log says which steps fell back, in its own column.
    let csv = log.to_csv(false);
    assert!(csv.lines().next().expect("header").ends_with(",fallback"));
    assert_eq!(
        csv.lines().skip(1).filter(|l| l.ends_with(",1")).count(),
        m.fallbacks
    );
    assert!(m.mean_error_cm.is_finite() && m.mean_error_cm < 10.0);
}

#[test]
fn a_version_1_configuration_means_what_it_meant() {
    // Written by the first release: the lab servo's 200 rpm as a motor speed, the controls in
    // the box |θ̇| ≤ 2, |α̇| ≤ 4, no cable-speed bound, no per-part seeds.
    let v1 = r#"{"version": 1, "task": {"kind": "spiral"}, "period": 0.05, "duration": 10.0,
        "controller": {"kind": "linear", "horizon": {"prediction": 20, "control": 1},
                       "solver": {"kind": "qpso"}},
        "plant": {"servo": {"time_constant": 0.03}}, "seed": 4}"#;
    let read = ExperimentConfig::from_json(v1).expect("version 1 is upgraded");
    assert_eq!(read.version, experiment::CONFIG_VERSION);
    assert!((read.plant.servo.cable_speed_limit() - 3.490_658_503_988_659).abs() < 1e-12);
    let ControllerSpec::Linear(linear) = &read.controller else {
        panic!("linear")
    };
    assert_eq!(linear.bounds, Bounds::box_v1());
    assert_eq!((read.plant_seed, read.swarm_seed), (None, None));
    // Explicit version-1 values stay as written.
    let explicit = v1.replace(
        r#""time_constant": 0.03"#,
        r#""time_constant": 0.03, "motor_speed": null"#,
    );
    let read = ExperimentConfig::from_json(&explicit).expect("reads");
    assert!(read.plant.servo.cable_speed_limit().is_infinite());
    // Written back, it is version 2 with the same meaning.
    let again = ExperimentConfig::from_json(&read.to_json()).expect("reads");
    assert_eq!(again, read);
}

#[test]
fn the_absolute_response_time_times_the_approach_not_the_noise_floor() {
    // On the lab plant the circle's error floor (~1 cm) sits near 5 % of its initial error
    // (1.1 cm): the relative response time measures the noise. The 2 cm band does not.
    for seed in 0..3 {
        let config = config(Task::Circle, "mpc", PlantConfig::lab(), seed);
        let (_, m) = experiment::run(&config, &mut no_clock).expect("run");
        let band = m.response_time_band_s.expect("settles within the band");
        assert!((1.0..2.5).contains(&band), "seed {seed}: {band} s");
        assert!(
            m.response_time_s
                .is_none_or(|relative| relative > band + 1.0),
            "seed {seed}: relative {:?} s, band {band} s",
            m.response_time_s
        );
    }
    // On the ideal plant both time the approach, within a few steps of each other.
    let config = config(Task::Circle, "mpc", PlantConfig::ideal(), 0);
    let (_, m) = experiment::run(&config, &mut no_clock).expect("run");
    let (relative, band) = (
        m.response_time_s.expect("settles"),
        m.response_time_band_s.expect("settles"),
    );
    assert!(
        band <= relative && relative - band < 0.5,
        "{relative} vs {band}"
    );
}
