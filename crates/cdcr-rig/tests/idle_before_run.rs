//! A rig that idles before a run (as the bridge's does between runs) tracks as one that does
//! not. Resting, the estimate of the straight robot drifts, and its bending plane `α`, which
//! means nothing there, wanders with it; the rigs keep their own `α` near the straight pose
//! (`straight_theta`), so that drift does not aim the first bend. Checked for the pure
//! simulation rig (`PlantRig`) and the drivers (`DriverRig` on simulated SCA servos), on the
//! lab plant, against the same experiment in pure simulation.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, Metrics, Planner, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_rig::rig::{PlantRig, Rig};
use cdcr_rig::run::{RigRun, accept_all};
use cdcr_rig::select::{DEVICE_STEP, RigConfig, ServoProtocol, SimulatedDriverRig};

fn circle(seed: u64) -> ExperimentConfig {
    ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("qpso-mpc").unwrap(),
        PlantConfig::lab(),
        seed,
    )
}

/// Enables `rig`, idles it for `idle` seconds, then runs `config` on it (rest included).
fn idle_then_run(
    rig: &mut dyn Rig,
    config: &ExperimentConfig,
    idle: f64,
    pace: &mut dyn FnMut(f64),
) -> Metrics {
    rig.enable().unwrap();
    for _ in 0..(idle / config.period).round() as u64 {
        rig.idle(config.period).unwrap();
        pace(config.period);
    }
    let mut run = RigRun::new(config.clone()).unwrap();
    let mut planner = Planner::new(config).unwrap();
    run.rest(rig, pace).unwrap();
    while !run.is_finished() {
        run.step(rig, &mut planner, &mut accept_all, &mut || 0.0, pace)
            .unwrap();
    }
    run.metrics()
}

#[test]
fn after_idling_the_rigs_track_as_the_pure_simulation_does() {
    for seed in [1, 2, 3] {
        let config = circle(seed);
        let pure = run(&config, &mut || 0.0).unwrap().1.mean_error_cm;
        for idle in [1.0, 3.0] {
            let mut plant =
                PlantRig::new(&config.plant, config.geometry, config.plant_stream_seed()).unwrap();
            let plant_rig = idle_then_run(&mut plant, &config, idle, &mut |_| {}).mean_error_cm;

            let rig_config = RigConfig {
                servo: ServoProtocol::Sca,
                plant: "lab".into(),
                seed: config.plant_stream_seed(),
                ..RigConfig::default()
            };
            let mut drivers = SimulatedDriverRig::lockstep(&rig_config).unwrap();
            let devices = drivers.simulation().clone();
            let mut pace = |period: f64| devices.lock().unwrap().run_for(period, DEVICE_STEP);
            let driver_rig = idle_then_run(&mut drivers, &config, idle, &mut pace).mean_error_cm;

            println!(
                "seed {seed}, idle {idle} s: pure {pure:.3} cm, PlantRig {plant_rig:.3} cm, \
                 DriverRig {driver_rig:.3} cm"
            );
            for (rig, mean) in [("PlantRig", plant_rig), ("DriverRig", driver_rig)] {
                assert!(
                    mean <= 1.5 * pure,
                    "{rig} after {idle} s idle, seed {seed}: {mean:.3} cm against {pure:.3} cm \
                     in pure simulation"
                );
            }
        }
    }
}
