//! Faults through the drivers in lockstep (simulated time, so every figure is exact): a drive
//! gone silent is found by its heartbeat (CiA 402) or its missed replies (SCA), every drive is
//! stopped at once, the silent one escalated to the strongest stop; the simulated drive's
//! heartbeat consumer stops it within its consumer time and not before; a drive without the
//! optional 0x606C runs the circle.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, Planner, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_rig::bus::{CanBus, VirtualBus, VirtualNode};
use cdcr_rig::frame::CanFrame;
use cdcr_rig::rig::{FaultKind, Rig, RigEvent, StopReport};
use cdcr_rig::run::{RigRun, accept_all};
use cdcr_rig::select::{
    DEVICE_STEP, RigConfig, ServoProtocol, SimulatedDriverRig, simulated_devices_without,
};
use cdcr_rig::servo::StopLevel;
use cdcr_rig::servo::cia402::{Cia402Config, DriveState};
use cdcr_rig::sim::SimServo;
use cdcr_rig::sim::cia402_drive::SimCia402Drive;

const PERIOD: f64 = 0.02;

/// Idles `rig` (advancing its devices) until `stop` says so, at most `periods`; returns the
/// events seen and the periods taken.
fn idle_until(
    rig: &mut SimulatedDriverRig,
    periods: usize,
    mut stop: impl FnMut(&[RigEvent]) -> bool,
) -> (Vec<RigEvent>, usize) {
    let mut events = Vec::new();
    for k in 1..=periods {
        rig.advance(PERIOD);
        rig.sample().unwrap();
        rig.idle(PERIOD).unwrap();
        while let Some(e) = rig.poll_event() {
            events.push(e);
        }
        if stop(&events) {
            return (events, k);
        }
    }
    (events, periods)
}

fn silent_drive(servo: ServoProtocol) -> (f64, StopReport, Vec<bool>) {
    let config = RigConfig {
        servo,
        ..RigConfig::default()
    };
    let mut rig = SimulatedDriverRig::lockstep(&config).unwrap();
    rig.enable().unwrap();
    let (quiet, _) = idle_until(&mut rig, 50, |_| false);
    assert!(quiet.is_empty(), "a healthy rig reported {quiet:?}");
    let device = rig.simulation().lock().unwrap().servo(1).unwrap();
    device.lock().unwrap().set_silent(true);
    let silenced = rig.simulation().lock().unwrap().time();
    let (events, _) = idle_until(&mut rig, 100, |e| {
        e.iter().any(|e| matches!(e, RigEvent::Stopped(_)))
    });
    let fault = events
        .iter()
        .find_map(|e| match e {
            RigEvent::Fault(f) => Some(f.clone()),
            RigEvent::Stopped(_) => None,
        })
        .expect("a fault");
    assert!(fault.device.ends_with('2'), "{fault:?}");
    assert_eq!(fault.kind, FaultKind::Silent, "{fault:?}");
    let report = events
        .iter()
        .find_map(|e| match e {
            RigEvent::Stopped(r) => Some(r.clone()),
            RigEvent::Fault(_) => None,
        })
        .expect("a stop report");
    let enabled = rig
        .simulation()
        .lock()
        .unwrap()
        .servo_states()
        .iter()
        .map(|s| s.enabled)
        .collect();
    ((fault.at - silenced) * 1e3, report, enabled)
}

#[test]
fn a_silent_cia402_drive_stops_every_drive_and_is_sent_the_strongest_stop() {
    let (after_ms, report, enabled) = silent_drive(ServoProtocol::Cia402);
    println!("CiA 402: detected {after_ms:.1} ms after the silence; {report:?}");
    // The heartbeat timeout, 100 ms, and a period.
    assert!(
        (100.0..=100.0 + PERIOD * 1e3 + 1.0).contains(&after_ms),
        "{after_ms} ms"
    );
    assert_eq!(
        enabled,
        vec![false, true, false, false],
        "drive 2 is silent"
    );
    for (i, d) in report.drives.iter().enumerate() {
        if i == 1 {
            assert_eq!(
                d.sent,
                vec![StopLevel::QuickStop, StopLevel::Disable, StopLevel::NmtStop]
            );
            assert_eq!(d.confirmed, None);
        } else {
            assert_eq!(d.sent, vec![StopLevel::QuickStop]);
            assert_eq!(d.confirmed, Some(StopLevel::QuickStop));
        }
    }
    assert!(report.done && !report.confirmed);
    assert_eq!(report.unconfirmed(), vec!["CiA 402 node 2"]);
}

#[test]
fn a_silent_sca_actuator_stops_every_drive_and_is_sent_power_off_twice() {
    let (after_ms, report, enabled) = silent_drive(ServoProtocol::Sca);
    println!("SCA: detected {after_ms:.1} ms after the silence; {report:?}");
    // Two missed replies of 20 ms each, within a period or two.
    assert!(after_ms <= 3.0 * PERIOD * 1e3, "{after_ms} ms");
    assert_eq!(
        enabled,
        vec![false, true, false, false],
        "drive 2 is silent"
    );
    for (i, d) in report.drives.iter().enumerate() {
        if i == 1 {
            assert_eq!(d.sent, vec![StopLevel::Disable, StopLevel::Disable]);
            assert_eq!(d.confirmed, None);
        } else {
            assert_eq!(d.confirmed, Some(StopLevel::Disable));
        }
    }
}

/// A frame's data as the simulated drive's bus gives it back.
fn heartbeat(node: u32) -> CanFrame {
    CanFrame::new(0x700 + node, &[0x05]).unwrap()
}

#[test]
fn the_simulated_drive_stops_by_itself_within_its_consumer_time_and_not_before() {
    let bus = VirtualBus::new();
    let mut host = bus.endpoint();
    let config = Cia402Config::for_node(1);
    let drive = std::sync::Arc::new(std::sync::Mutex::new(SimCia402Drive::new(&config)));
    let node: std::sync::Arc<std::sync::Mutex<dyn VirtualNode>> = drive.clone();
    bus.attach(node);
    let mut servo =
        cdcr_rig::servo::cia402::Cia402Servo::new(bus.endpoint(), config.clone()).unwrap();
    cdcr_rig::servo::Actuator::enable(&mut servo).unwrap();
    assert_eq!(
        drive.lock().unwrap().heartbeat_consumer(),
        Some((127, 100)),
        "enable wrote 0x1016"
    );
    // Not monitored before the first heartbeat.
    let mut t = 0.0;
    for _ in 0..20 {
        t += 0.01;
        bus.tick(t);
    }
    assert_eq!(drive.lock().unwrap().state(), DriveState::OperationEnabled);
    // Heartbeats every 20 ms for a second: nothing happens.
    let mut last = t;
    for step in 1..=1000 {
        t += 0.001;
        if step % 20 == 0 {
            host.send(&heartbeat(127)).unwrap();
            last = t;
        }
        bus.tick(t);
    }
    assert_eq!(drive.lock().unwrap().state(), DriveState::OperationEnabled);
    // Silence: the drive gives up after 100 ms, not before.
    while drive.lock().unwrap().state() == DriveState::OperationEnabled {
        t += 0.001;
        bus.tick(t);
        assert!(
            t - last < 0.2,
            "still enabled {} ms after",
            (t - last) * 1e3
        );
    }
    let waited = (t - last) * 1e3;
    println!("the drive stopped {waited:.1} ms after the last heartbeat");
    assert!((99.9..=101.5).contains(&waited), "{waited} ms");
    let loss = drive.lock().unwrap().heartbeat_loss().unwrap();
    assert_eq!(loss.node, 127);
    assert_eq!(drive.lock().unwrap().state(), DriveState::Fault);
    assert_eq!(drive.lock().unwrap().error_code(), 0x8130);
    // It said so: EMCY 0x8130 on 0x081.
    let mut emcy = None;
    while let Some(f) = host.try_recv().unwrap() {
        if f.id() == 0x081 {
            emcy = Some(f);
        }
    }
    assert_eq!(emcy.map(|f| f.data()[..2].to_vec()), Some(vec![0x30, 0x81]));
    assert!(!drive.lock().unwrap().is_enabled());
}

#[test]
fn a_cia402_drive_without_velocity_actual_runs_the_circle() {
    let mut config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("qpso-mpc").unwrap(),
        PlantConfig::lab(),
        2,
    );
    config.duration = 4.0;
    let (_, pure) = run(&config, &mut || 0.0).unwrap();
    let rig_config = RigConfig {
        servo: ServoProtocol::Cia402,
        seed: config.plant_stream_seed(),
        ..RigConfig::default()
    };
    // The devices without 0x606C, driven through the drivers in lockstep.
    let servo_bus = VirtualBus::new();
    let imu_bus = VirtualBus::new();
    let sim = simulated_devices_without(&rig_config, &servo_bus, &imu_bus, &[0x606C]).unwrap();
    let clock = sim.clock();
    let devices = std::sync::Arc::new(std::sync::Mutex::new(sim));
    let mut rig = cdcr_rig::select::driver_rig(
        "sim",
        &rig_config,
        Box::new(servo_bus.endpoint()),
        Some(Box::new(imu_bus.endpoint())),
        Box::new(clock),
        cdcr_rig::driver_rig::Pacing::Lockstep,
    )
    .unwrap();
    rig.enable().unwrap();
    let notes = rig.notes();
    assert!(
        notes.iter().filter(|n| n.contains("0x606C")).count() == 4,
        "{notes:?}"
    );
    let mut experiment = RigRun::new(config.clone()).unwrap();
    let mut planner = Planner::new(&config).unwrap();
    let mut pace = |period: f64| devices.lock().unwrap().run_for(period, DEVICE_STEP);
    experiment.rest(&mut rig, &mut pace).unwrap();
    let mut speeds = 0.0f64;
    while !experiment.is_finished() {
        experiment
            .step(
                &mut rig,
                &mut planner,
                &mut accept_all,
                &mut || 0.0,
                &mut pace,
            )
            .unwrap();
        if let Some(s) = experiment.last_sample() {
            speeds = speeds.max(s.servos[0].speed.abs());
        }
    }
    let m = experiment.metrics();
    println!(
        "without 0x606C: {:.3} cm (estimate) against {:.3} cm in pure simulation; largest \
         speed from position changes {speeds:.3} turns/s",
        m.mean_error_cm, pure.mean_error_cm
    );
    assert_eq!(experiment.log().records.len(), experiment.steps());
    assert!(m.mean_error_cm <= 1.5 * pure.mean_error_cm, "{m:?}");
    assert!(speeds > 0.1, "the speed comes from position changes");
    assert!(rig.poll_event().is_none(), "no fault");
}

#[test]
fn a_bus_off_is_a_fault_of_the_bus() {
    let config = RigConfig {
        servo: ServoProtocol::Cia402,
        ..RigConfig::default()
    };
    let mut rig = SimulatedDriverRig::lockstep(&config).unwrap();
    rig.enable().unwrap();
    idle_until(&mut rig, 5, |_| false);
    let bus = rig.simulation().lock().unwrap().bus().clone();
    bus.set_state(cdcr_rig::bus::BusState::BusOff);
    let (events, periods) = idle_until(&mut rig, 10, |e| {
        e.iter().any(|e| matches!(e, RigEvent::Fault(_)))
    });
    let fault = events
        .iter()
        .find_map(|e| match e {
            RigEvent::Fault(f) => Some(f.clone()),
            RigEvent::Stopped(_) => None,
        })
        .expect("a fault");
    println!("bus-off: {fault:?} after {periods} periods");
    assert_eq!(fault.kind, FaultKind::Bus, "{fault:?}");
    assert_eq!(fault.device, "bus");
    assert_eq!(periods, 1, "seen at the first send");
    assert!(rig.apply([0.1, 0.0], PERIOD).is_err(), "no motion after it");
}
