//! Limits during runs, in lockstep: the drives' currents are watched on every tick of a run
//! (`RigConfig::current_limits`); a current beyond its cable's limit stops every drive with an
//! `over_current` fault, and a run within the limits is not disturbed. The simulated drives
//! report the current that holds their cable's tension (`CableMechanics`: bending the robot
//! loads the cable on the inside of the bend).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, Planner};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_rig::RigError;
use cdcr_rig::rig::{FaultKind, Rig, RigEvent};
use cdcr_rig::run::{RigRun, RunError, accept_all};
use cdcr_rig::select::{DEVICE_STEP, RigConfig, ServoProtocol, SimOptions, SimulatedDriverRig};
use cdcr_rig::sim::cables::CableMechanics;

/// The circle on a rig whose cables have `limits` (A); returns how the run ended, the steps
/// taken, the largest current seen (A), the events and whether every drive is enabled.
fn circle(
    servo: ServoProtocol,
    limits: Option<[f64; 4]>,
) -> (Result<(), RunError>, usize, f64, Vec<RigEvent>, bool) {
    let config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("mpc").unwrap(),
        PlantConfig::lab(),
        1,
    );
    let rig_config = RigConfig {
        servo,
        current_limits: limits,
        ..RigConfig::default()
    };
    let options = SimOptions {
        mechanics: Some(CableMechanics::default()),
        ..SimOptions::default()
    };
    let mut rig = SimulatedDriverRig::lockstep_with(&rig_config, &options).unwrap();
    rig.enable().unwrap();
    let mut run = RigRun::new(config.clone()).unwrap();
    let mut planner = Planner::new(&config).unwrap();
    let devices = rig.simulation().clone();
    let mut pace = |period: f64| devices.lock().unwrap().run_for(period, DEVICE_STEP);
    run.rest(&mut rig, &mut pace).unwrap();
    let mut largest: f64 = 0.0;
    let mut outcome = Ok(());
    while !run.is_finished() {
        let step = run
            .step(
                &mut rig,
                &mut planner,
                &mut accept_all,
                &mut || 0.0,
                &mut pace,
            )
            .map(|_| ());
        if let Some(s) = run.last_sample() {
            for r in &s.servos {
                largest = largest.max(r.current.unwrap_or(0.0).abs());
            }
        }
        if let Err(e) = step {
            outcome = Err(e);
            break;
        }
    }
    // Let a stop in progress finish.
    for _ in 0..10 {
        rig.advance(config.period);
        rig.service().unwrap();
    }
    let mut events = Vec::new();
    while let Some(e) = rig.poll_event() {
        events.push(e);
    }
    let enabled = rig
        .simulation()
        .lock()
        .unwrap()
        .servo_states()
        .iter()
        .all(|s| s.enabled);
    (outcome, run.next_step(), largest, events, enabled)
}

#[test]
fn a_current_beyond_the_limit_during_a_run_stops_the_rig_with_an_over_current_fault() {
    for servo in [ServoProtocol::Sca, ServoProtocol::Cia402] {
        // Within the limits: the whole circle, no fault.
        let (outcome, steps, largest, events, enabled) = circle(servo, Some([5.0; 4]));
        println!("{servo:?}: limit 5 A: {steps} steps, largest current {largest:.3} A");
        assert!(outcome.is_ok(), "{outcome:?}");
        assert!(events.is_empty(), "{events:?}");
        assert!(enabled);
        assert!(largest > 0.5, "the bend loads the cables: {largest} A");

        // Below what the circle needs: stopped at the first reading beyond.
        let limit = 0.5 * largest;
        let (outcome, stopped_at, _, events, enabled) = circle(servo, Some([limit; 4]));
        println!("{servo:?}: limit {limit:.3} A: stopped at step {stopped_at} of {steps}");
        assert!(
            matches!(outcome, Err(RunError::Rig(RigError::State { .. }))),
            "the rig refuses motion after the fault stop: {outcome:?}"
        );
        assert!(stopped_at < steps);
        let fault = events
            .iter()
            .find_map(|e| match e {
                RigEvent::Fault(f) => Some(f.clone()),
                RigEvent::Stopped(_) => None,
            })
            .expect("a fault");
        println!("{servo:?}: {fault:?}");
        assert_eq!(fault.kind, FaultKind::OverCurrent, "{fault:?}");
        assert!(fault.detail.contains("beyond the limit"), "{fault:?}");
        let report = events
            .iter()
            .find_map(|e| match e {
                RigEvent::Stopped(r) => Some(r.clone()),
                RigEvent::Fault(_) => None,
            })
            .expect("every drive stopped");
        assert!(report.confirmed, "{report:?}");
        assert!(!enabled, "every drive stopped");
    }
}

#[test]
fn a_limit_on_a_drive_that_reports_no_current_is_a_fault() {
    // CiA 402 drives without 0x6077 and 0x6078: no current to watch.
    let rig_config = RigConfig {
        servo: ServoProtocol::Cia402,
        current_limits: Some([2.0; 4]),
        ..RigConfig::default()
    };
    let options = SimOptions {
        without: vec![0x6077, 0x6078],
        ..SimOptions::default()
    };
    let mut rig = SimulatedDriverRig::lockstep_with(&rig_config, &options).unwrap();
    let error = rig.enable().unwrap_err();
    println!("{error}");
    assert!(error.to_string().contains("reports no current"), "{error}");
    let fault = rig.sample().unwrap().health.faults.first().cloned();
    assert!(
        fault.is_some_and(|f| f.kind == FaultKind::State),
        "the fault is reported"
    );
    assert!(rig.command_cables([0.0; 4], 0.02).is_err());
    let states = rig.simulation().lock().unwrap().servo_states();
    for _ in 0..10 {
        rig.advance(0.02);
        rig.service().unwrap();
    }
    let after = rig.simulation().lock().unwrap().servo_states();
    assert!(after.iter().all(|s| !s.enabled), "{states:?} → {after:?}");
}
