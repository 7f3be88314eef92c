//! Commissioning in lockstep on the simulated rig through its drivers (simulated time, so every
//! figure is exact and repeatable): a rig that powers up with slack cables and arbitrary
//! encoder readings is tensioned, balanced and zeroed, and the stored zeros hold the simulated
//! robot straight; the aborts (a cable that never tightens, a tilt, a current beyond the limit)
//! leave every drive stopped and the previous zeros in place; the IMU's misalignment is found
//! and corrected.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use cdcr_core::plant::PlantConfig;
use cdcr_rig::commission::{
    CommissionConfig, CommissionError, CommissionProgress, CommissionResult, CommissionStatus,
    Commissioning, Stage,
};
use cdcr_rig::rig::Rig;
use cdcr_rig::select::{RigConfig, ServoProtocol, SimOptions, SimulatedDriverRig};
use cdcr_rig::sim::cables::PowerUp;
use nalgebra::UnitQuaternion;

const PERIOD: f64 = 0.02;

fn power_up() -> PowerUp {
    PowerUp {
        slack_cm: [0.62, 0.25, 0.9, 0.41],
        encoder_turns: [2.37, -1.15, 0.4, -2.8],
    }
}

fn rig(servo: ServoProtocol, options: SimOptions) -> SimulatedDriverRig {
    let config = RigConfig {
        servo,
        ..RigConfig::default()
    };
    SimulatedDriverRig::lockstep_with(&config, &options).unwrap()
}

/// The `sim:commissioning` rig (the lab robot without its slow drift: a disturbance of the
/// shape that no tension explains, up to 2°), with the power-up above.
fn options() -> SimOptions {
    SimOptions {
        power_up: Some(power_up()),
        ..SimOptions::commissioning(1)
    }
}

/// Steps `routine` to its end on `rig`, advancing the devices a period after each step.
fn run(
    rig: &mut SimulatedDriverRig,
    routine: &mut Commissioning,
    mut each: impl FnMut(&CommissionProgress, &SimulatedDriverRig),
) -> Result<CommissionResult, CommissionError> {
    for _ in 0..20_000 {
        match routine.step(rig, PERIOD)? {
            CommissionStatus::InProgress(p) => each(&p, rig),
            CommissionStatus::Done(result) => return Ok(result),
        }
        rig.advance(PERIOD);
    }
    panic!("commissioning did not end");
}

fn truth_theta_deg(rig: &SimulatedDriverRig) -> f64 {
    rig.simulation().lock().unwrap().truth()[3].to_degrees()
}

#[test]
fn a_slack_rig_is_tensioned_balanced_and_zeroed_straight() {
    // SCA (its current read), CiA 402 with torque actual 0x6077, and without it (0x6078).
    let without_torque = SimOptions {
        without: vec![0x6077],
        ..options()
    };
    for (servo, options) in [
        (ServoProtocol::Sca, options()),
        (ServoProtocol::Cia402, options()),
        (ServoProtocol::Cia402, without_torque),
    ] {
        let torque = options.without.is_empty();
        let mut rig = rig(servo, options);
        assert!(
            !rig.zero_known(),
            "relative encoders: zero unknown at power-up"
        );
        let mut routine = Commissioning::new(CommissionConfig::default());
        let mut stages = Vec::new();
        let mut fractions = Vec::new();
        let mut worst_bend: f64 = 0.0;
        let result = run(&mut rig, &mut routine, |p, rig| {
            if stages.last() != Some(&p.stage) {
                stages.push(p.stage);
                fractions.push(p.fraction);
            }
            assert!((0.0..=1.0).contains(&p.fraction), "{p:?}");
            worst_bend = worst_bend.max(truth_theta_deg(rig));
        })
        .unwrap();
        assert!(fractions.windows(2).all(|w| w[0] < w[1]), "{fractions:?}");
        println!("{servo:?} (0x6077: {torque})\n{result}");
        let sim = rig.simulation().lock().unwrap();
        let theta = sim.truth()[3].to_degrees();
        let tensions = sim.tensions();
        drop(sim);
        println!(
            "{servo:?}: straight within {theta:.3}°, tensions {tensions:?} N, worst bend on the way {worst_bend:.2}°"
        );
        assert_eq!(
            stages,
            [Stage::Release, Stage::TakeUp, Stage::Tension, Stage::Tilt]
        );
        assert!(rig.zero_known());
        assert!(theta < 0.5, "{servo:?}: bent {theta}°");
        for t in tensions {
            assert!((t - 5.0).abs() < 0.5, "{servo:?}: tensions {tensions:?}");
        }
        // The cables read 0 at the commissioned pose.
        let s = rig.sample().unwrap();
        for c in s.cables {
            assert!(c.abs() < 1e-3, "{:?}", s.cables);
        }
        // CiA 402: the load read from 0x6077 where the drive has it, else from 0x6078.
        if servo == ServoProtocol::Cia402 {
            assert_eq!(
                s.servos.iter().all(|r| r.torque.is_some()),
                torque,
                "{:?}",
                s.servos
            );
        }
    }
}

/// Ramps the cable targets from where they are to `to` (cm) at 2 cm/s, then holds 1 s.
fn move_cables(rig: &mut SimulatedDriverRig, to: [f64; 4]) {
    let mut at = rig.sample().unwrap().cable_targets;
    loop {
        let mut done = true;
        for i in 0..4 {
            let d = (to[i] - at[i]).clamp(-2.0 * PERIOD, 2.0 * PERIOD);
            at[i] += d;
            done &= d == 0.0;
        }
        rig.command_cables(at, PERIOD).unwrap();
        rig.advance(PERIOD);
        rig.sample().unwrap();
        if done {
            break;
        }
    }
    for _ in 0..50 {
        rig.idle(PERIOD).unwrap();
        rig.advance(PERIOD);
        rig.sample().unwrap();
    }
}

/// The core plant's play (0.05 cm a cable on the lab robot) is kinematic: it acts on a
/// pretensioned cable too (where a real one's tension keeps the gears loaded one way), so a
/// robot that comes back to its zeros from a bend stops up to half the play short: 0.9° here.
/// Without it, what is left is the commissioning's.
#[test]
fn the_stored_zeros_bring_the_robot_back_straight_after_a_bend() {
    let options = SimOptions {
        plant: Some(PlantConfig {
            cable: cdcr_core::plant::CableConfig::none(),
            ..PlantConfig::lab()
        }),
        ..options()
    };
    let mut rig = rig(ServoProtocol::Sca, options);
    let mut routine = Commissioning::new(CommissionConfig::default());
    run(&mut rig, &mut routine, |_, _| {}).unwrap();
    let geometry = rig.geometry();
    for alpha in [0.0, 1.0, 2.5, 4.0] {
        let bend = cdcr_core::kinematics::cable_length_changes(
            &geometry,
            cdcr_core::kinematics::JointState::new(0.6, alpha),
        );
        move_cables(&mut rig, bend);
        let bent = truth_theta_deg(&rig);
        move_cables(&mut rig, [0.0; 4]);
        let back = truth_theta_deg(&rig);
        println!("α {alpha}: bent {bent:.2}°, back at the zeros {back:.3}°");
        assert!(bent > 30.0, "{bent}");
        assert!(back < 0.5, "α {alpha}: {back}°");
    }
}

/// Every simulated drive disabled, the rig's zeros unknown and back to what they were.
fn assert_stopped(rig: &SimulatedDriverRig, previous: [f64; 4]) {
    let states = rig.simulation().lock().unwrap().servo_states();
    assert!(states.iter().all(|s| !s.enabled), "{states:?}");
    assert!(!rig.zero_known());
    assert_eq!(rig.spool_zeros(), Some(previous));
}

#[test]
fn a_cable_that_never_tightens_stops_every_drive() {
    // Cable 3 unhooked: 4 cm of slack, more than the 3 cm the take-up looks for.
    let mut p = power_up();
    p.slack_cm[2] = 4.0;
    let mut rig = rig(
        ServoProtocol::Cia402,
        SimOptions {
            power_up: Some(p),
            ..options()
        },
    );
    let previous = rig.spool_zeros().unwrap();
    let mut routine = Commissioning::new(CommissionConfig::default());
    let mut reached = Vec::new();
    let error = run(&mut rig, &mut routine, |p, _| {
        if reached.last() != Some(&p.stage) {
            reached.push(p.stage);
        }
    })
    .unwrap_err();
    println!("{error}");
    match error {
        CommissionError::NeverTightens {
            cable, pulled_cm, ..
        } => {
            assert_eq!(cable, 3);
            assert!((pulled_cm - 3.0).abs() < 0.01, "{pulled_cm}");
        }
        e => panic!("{e:?}"),
    }
    assert_eq!(reached.last(), Some(&Stage::TakeUp));
    assert_stopped(&rig, previous);
    assert!(matches!(
        routine.step(&mut rig, PERIOD),
        Err(CommissionError::Ended)
    ));
    // The rig refuses motion until enabled again.
    assert!(rig.command_cables([0.0; 4], PERIOD).is_err());
}

#[test]
fn a_tilt_beyond_the_tolerance_stops_every_drive() {
    // The MTi mounted 3° askew on the end disk: the balanced robot reads 3° of tilt.
    let mut rig = rig(
        ServoProtocol::Sca,
        SimOptions {
            imu_tilt: Some(UnitQuaternion::from_euler_angles(
                0.0,
                3_f64.to_radians(),
                0.0,
            )),
            ..options()
        },
    );
    let previous = rig.spool_zeros().unwrap();
    let mut routine = Commissioning::new(CommissionConfig::default());
    let error = run(&mut rig, &mut routine, |_, _| {}).unwrap_err();
    println!("{error}");
    let CommissionError::Tilt {
        tilt,
        tolerance_deg,
    } = error
    else {
        panic!("{error:?}");
    };
    assert!((tilt.tilt_deg - 3.0).abs() < 0.8, "{tilt:?}");
    assert!((tolerance_deg - 2.0).abs() < 1e-12);
    // It is the mounting, not the robot: the robot was straight by its tensions.
    assert!(truth_theta_deg(&rig) < 0.5);
    assert_stopped(&rig, previous);
}

#[test]
fn a_current_beyond_the_limit_stops_every_drive() {
    let mut rig = rig(ServoProtocol::Sca, options());
    let previous = rig.spool_zeros().unwrap();
    let mut routine = Commissioning::new(CommissionConfig::default());
    let mut snagged = false;
    let error = run(&mut rig, &mut routine, |p, rig| {
        // The first cable to tighten snags: its drive's current jumps 40-fold.
        if !snagged && p.tight.iter().any(|t| *t) {
            snagged = true;
            let mechanics = cdcr_rig::sim::cables::CableMechanics {
                amps_per_newton: 2.0,
                ..Default::default()
            };
            rig.simulation()
                .lock()
                .unwrap()
                .set_mechanics(mechanics)
                .unwrap();
        }
    })
    .unwrap_err();
    println!("{error}");
    assert!(
        matches!(error, CommissionError::OverCurrent { limit_a, current_a, .. }
            if limit_a == 1.0 && current_a.abs() > 1.0),
        "{error:?}"
    );
    assert_stopped(&rig, previous);
}

#[test]
fn the_imu_misalignment_is_measured_and_corrected() {
    // A perfect IMU mounted 1.2° askew (pitch 1.0°, roll 0.66°), on the lab robot without drift.
    let mount = UnitQuaternion::from_euler_angles(0.66_f64.to_radians(), 1.0_f64.to_radians(), 0.4);
    let plant = PlantConfig {
        imu: cdcr_core::plant::ImuConfig::perfect(),
        ..PlantConfig::lab()
    };
    let expected = (0.66_f64.to_radians().cos() * 1.0_f64.to_radians().cos())
        .acos()
        .to_degrees();
    let mut rig = rig(
        ServoProtocol::Sca,
        SimOptions {
            imu_tilt: Some(mount),
            plant: Some(plant),
            ..options()
        },
    );
    let mut routine = Commissioning::new(CommissionConfig::default());
    let result = run(&mut rig, &mut routine, |_, _| {}).unwrap();
    let misalignment = result.imu_misalignment_deg.unwrap();
    let bend = truth_theta_deg(&rig);
    println!("misalignment {misalignment:.3}° (mounted {expected:.3}°), robot bent {bend:.3}°");
    assert!(result.mounting_corrected);
    assert!(
        (misalignment - expected).abs() < bend + 0.02,
        "{misalignment} vs {expected}"
    );
    // With the corrected mounting in use, the IMU reads the straight robot as straight.
    let mounting = rig.imu_mounting().unwrap();
    assert_eq!(Some(mounting), result.mounting);
    for _ in 0..10 {
        rig.idle(PERIOD).unwrap();
        rig.advance(PERIOD);
    }
    let reading = rig.sample().unwrap().imu.unwrap();
    let up = cdcr_rig::commission::tilt::up_in_sensor(&reading).unwrap();
    let z = nalgebra::Vector3::z();
    let before = cdcr_rig::commission::tilt::tilt_between(&up, &z);
    let after = cdcr_rig::commission::tilt::tilt_between(
        &cdcr_rig::commission::tilt::up_in_disk(&mounting, &up),
        &z,
    );
    println!(
        "a reading's tilt: {:.3}° as mounted, {:.3}° corrected",
        before.tilt_deg, after.tilt_deg
    );
    assert!((before.tilt_deg - expected).abs() < bend + 0.02);
    assert!(after.tilt_deg < bend + 0.02, "{after:?}");
}

#[test]
fn every_power_up_commissions_straight() {
    // Ten power-ups (slack 0.2–1.0 cm, encoders at −3–3 turns, drawn from the seed), the lab
    // IMU's noise drawn from the same seed: straight within 0.5° every time.
    for servo in [ServoProtocol::Sca, ServoProtocol::Cia402] {
        let (mut worst, mut longest, mut tilts) = (0.0_f64, 0.0_f64, Vec::new());
        for seed in 1..=10 {
            let config = RigConfig {
                servo,
                seed,
                ..RigConfig::default()
            };
            let mut rig =
                SimulatedDriverRig::lockstep_with(&config, &SimOptions::commissioning(seed))
                    .unwrap();
            let mut routine = Commissioning::new(CommissionConfig::default());
            let result = run(&mut rig, &mut routine, |_, _| {}).unwrap();
            worst = worst.max(truth_theta_deg(&rig));
            longest = longest.max(result.duration_s);
            tilts.push(result.tilt.unwrap().tilt_deg);
        }
        let most_tilt = tilts.iter().copied().fold(0.0, f64::max);
        println!(
            "{servo:?}: 10 power-ups, straight within {worst:.3}°, at most {longest:.1} s, \
             IMU tilt at most {most_tilt:.2}°"
        );
        assert!(worst < 0.5, "{servo:?}: {worst}°");
    }
}
