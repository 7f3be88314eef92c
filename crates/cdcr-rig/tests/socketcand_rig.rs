//! The whole rig across processes: `cdcr-socketcand --sim` serves simulated servos and an IMU
//! moved in real time; this process opens `socketcand:127.0.0.1:PORT:can0,can1` with the same
//! drivers as on the robot and runs the circle at its real pace.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::time::{Duration, Instant};

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, Planner, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_rig::run::{RigRun, accept_all};
use cdcr_rig::select::{RigConfig, open};

mod common;
use common::start;

#[test]
fn the_circle_runs_through_socketcand_in_real_time() {
    let (_daemon, addr) = start(&["--sim", "--servo", "sca", "--plant", "lab", "--seed", "4"]);
    let mut rig = open(
        &format!("socketcand:{addr}:can0,can1"),
        &RigConfig::default(),
    )
    .unwrap();
    assert!(rig.kind().starts_with("socketcand:"), "{}", rig.kind());
    rig.enable().unwrap();

    let config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("qpso-mpc").unwrap(),
        PlantConfig::lab(),
        4,
    );
    let (_, pure) = run(&config, &mut || 0.0).unwrap();

    let mut experiment = RigRun::new(config.clone()).unwrap();
    let mut planner = Planner::new(&config).unwrap();
    let start = Instant::now();
    let mut deadline = start;
    let mut late = 0u32;
    let mut pace = |period: f64| {
        deadline += Duration::from_secs_f64(period);
        match deadline.checked_duration_since(Instant::now()) {
            Some(wait) => std::thread::sleep(wait),
            None => late += 1,
        }
    };
    experiment.rest(rig.as_mut(), &mut pace).unwrap();
    let run_start = Instant::now();
    while !experiment.is_finished() {
        experiment
            .step(
                rig.as_mut(),
                &mut planner,
                &mut accept_all,
                &mut || 0.0,
                &mut pace,
            )
            .unwrap();
    }
    let elapsed = run_start.elapsed().as_secs_f64();
    let sample = rig.sample().unwrap();
    rig.stop().unwrap();
    rig.estop().unwrap();

    // No truth over the network: the metrics are against the rig's own estimate.
    let m = experiment.metrics();
    println!(
        "through socketcand: {:.3} cm (estimate) vs pure simulation {:.3} cm; {elapsed:.2} s \
         for {:.2} s of run, {late} late periods; IMU age {:?}",
        m.mean_error_cm, pure.mean_error_cm, config.duration, sample.imu_age
    );
    assert!(
        (elapsed - config.duration).abs() < 1.0,
        "ran at its pace: {elapsed} s"
    );
    assert!(!sample.imu_stale, "{sample:?}");
    assert!(
        m.mean_error_cm < 2.0 * pure.mean_error_cm,
        "{} vs {}",
        m.mean_error_cm,
        pure.mean_error_cm
    );
}
