//! Issue 6's closed loop: controller → servo drivers → simulated devices → IMU driver →
//! estimator → controller, in lockstep on one virtual bus pair, against the same experiment in
//! pure simulation (the core's plant driven directly).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, Metrics, Planner, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_rig::rig::Rig;
use cdcr_rig::run::{RigRun, accept_all};
use cdcr_rig::select::{DEVICE_STEP, RigConfig, ServoProtocol, SimulatedDriverRig};

/// The paper's experiment on `plant`.
fn experiment(task: Task, plant: &str, seed: u64) -> ExperimentConfig {
    ExperimentConfig::paper(
        task,
        ControllerSpec::from_name("qpso-mpc").unwrap(),
        PlantConfig::preset(plant).unwrap(),
        seed,
    )
}

/// Runs `config` through the drivers, the devices advanced in lockstep.
fn through_drivers(config: &ExperimentConfig, servo: ServoProtocol, plant: &str) -> (Metrics, u64) {
    let rig_config = RigConfig {
        servo,
        plant: plant.into(),
        seed: config.plant_stream_seed(),
        ..RigConfig::default()
    };
    let mut rig = SimulatedDriverRig::lockstep(&rig_config).unwrap();
    rig.enable().unwrap();
    let mut run = RigRun::new(config.clone()).unwrap();
    let mut planner = Planner::new(config).unwrap();
    let devices = rig.simulation().clone();
    let mut pace = |period: f64| devices.lock().unwrap().run_for(period, DEVICE_STEP);
    run.rest(&mut rig, &mut pace).unwrap();
    while !run.is_finished() {
        run.step(
            &mut rig,
            &mut planner,
            &mut accept_all,
            &mut || 0.0,
            &mut pace,
        )
        .unwrap();
    }
    let stats = rig.drivers().stats();
    for s in &stats {
        assert_eq!(s.malformed, 0, "{stats:?}");
        assert!(s.received > 0, "{stats:?}");
    }
    (run.metrics(), rig.drivers().imu_samples())
}

fn compare(servo: ServoProtocol, plant: &str) {
    let mut ratios = Vec::new();
    for seed in [1, 2, 3] {
        let config = experiment(Task::Circle, plant, seed);
        let (_, pure) = run(&config, &mut || 0.0).unwrap();
        let (drivers, imu_samples) = through_drivers(&config, servo, plant);
        let ratio = drivers.mean_error_cm / pure.mean_error_cm;
        println!(
            "{servo:?} {plant} seed {seed}: pure {:.3} cm, drivers {:.3} cm (ratio {ratio:.3}), \
             max {:.3} / {:.3} cm, {imu_samples} IMU samples",
            pure.mean_error_cm, drivers.mean_error_cm, pure.max_error_cm, drivers.max_error_cm
        );
        // A run that did nothing would also have a small ratio on a bad pure run: check
        // the tracking itself.
        assert!(drivers.mean_error_cm < 6.0, "{drivers:?}");
        // The IMU reached the estimator: the rest and the run at 100 Hz.
        let expected = (config.plant.rest_time + config.duration) * 100.0;
        assert!(
            imu_samples as f64 > 0.9 * expected,
            "{imu_samples} of ~{expected}"
        );
        ratios.push(ratio);
    }
    for r in &ratios {
        assert!(*r <= 1.5, "drivers vs pure simulation: {ratios:?}");
    }
}

#[test]
fn sca_servos_track_the_circle_within_1_5x_of_pure_simulation() {
    compare(ServoProtocol::Sca, "lab");
}

#[test]
fn cia402_drives_track_the_circle_within_1_5x_of_pure_simulation() {
    compare(ServoProtocol::Cia402, "lab");
}

#[test]
fn on_the_ideal_plant_the_drivers_reproduce_the_pure_simulation() {
    // Exact servos, no noise: what the drivers add is only the fixed-point encoding of
    // targets and encoder readings (IQ24 turns: 6e-8 turn).
    let config = experiment(Task::Circle, "ideal", 1);
    let (_, pure) = run(&config, &mut || 0.0).unwrap();
    for servo in [ServoProtocol::Sca, ServoProtocol::Cia402] {
        let (drivers, _) = through_drivers(&config, servo, "ideal");
        assert!(
            (drivers.mean_error_cm - pure.mean_error_cm).abs() < 1e-3,
            "{servo:?}: {} vs {}",
            drivers.mean_error_cm,
            pure.mean_error_cm
        );
    }
}
