//! Commissioning through the bridge (issue 16): a simulated rig that comes up as a real one
//! with relative encoders does (`sim:commissioning`: slack cables, encoders anywhere, zeros
//! unknown) refuses jogs and runs until the operator commissions it; commissioning reports its
//! progress, stores the zeros in the rig configuration file (the previous one kept) and leaves
//! the robot straight; a stop in the middle disables every drive and latches the e-stop.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

mod common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use cdcr_bridge::protocol::{ErrorCode, Event, Mode};
use cdcr_bridge::rig_select::RigOptions;
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_rig::select::RigConfig;
use common::TestBridge;
use serde_json::json;

/// A bridge on `sim:commissioning` whose rig configuration file is `rig.json` in its
/// directory (written first, so that commissioning keeps it as `rig.json.bak`).
async fn slack_rig() -> (TestBridge, PathBuf) {
    let config = RigConfig::default();
    let mut path = PathBuf::new();
    let bridge = TestBridge::start_rig(
        "sim:commissioning",
        &RigOptions {
            seed: 5,
            config: Some(config.clone()),
        },
        |bridge, dir| {
            path = dir.join("rig.json");
            std::fs::write(&path, serde_json::to_string_pretty(&config).unwrap()).unwrap();
            bridge.control.rig_config_path = Some(path.clone());
        },
    )
    .await;
    (bridge, path)
}

fn circle() -> ExperimentConfig {
    let mut config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("qpso-mpc").unwrap(),
        PlantConfig::lab(),
        1,
    );
    config.duration = 1.0;
    config
}

#[tokio::test]
async fn a_rig_with_unknown_zeros_moves_only_once_commissioned_and_then_stands_straight() {
    let (bridge, path) = slack_rig().await;
    let mut operator = bridge.client().await;
    let hello = operator.hello().await;
    assert!(hello.capabilities.iter().any(|c| c == "commission"));
    operator.acquire().await;
    operator.keep_alive(true);
    let t = operator.fresh_telemetry().await;
    assert_eq!(t.zero_known, Some(false));

    // Nothing moves a rig whose zeros are unknown.
    let reason = operator
        .expect_error(
            json!({"type": "jog", "theta": 0.5, "alpha": 0.0}),
            ErrorCode::ZeroUnknown,
        )
        .await;
    assert!(reason.contains("commission"), "{reason}");
    operator
        .expect_error(
            json!({"type": "start_experiment", "config": circle()}),
            ErrorCode::ZeroUnknown,
        )
        .await;

    // Commissioning, with progress through every stage.
    let started = Instant::now();
    operator.expect_ack(json!({"type": "commission"})).await;
    let mut stages = Vec::new();
    let mut modes = Vec::new();
    let done = operator
        .take(Duration::from_secs(90), |m| match m {
            cdcr_bridge::protocol::ServerMessage::Event(Event::Commission { progress }) => {
                // (`take` looks at the messages it set aside again: first sightings only.)
                let stage = progress["stage"].as_str().unwrap().to_owned();
                if !stages.contains(&stage) {
                    stages.push(stage);
                }
                None
            }
            cdcr_bridge::protocol::ServerMessage::Telemetry(t) => {
                if !modes.contains(&t.mode) {
                    modes.push(t.mode);
                }
                None
            }
            cdcr_bridge::protocol::ServerMessage::Event(Event::CommissionDone {
                result,
                saved,
                previous,
                not_saved,
            }) => Some((
                result.clone(),
                saved.clone(),
                previous.clone(),
                not_saved.clone(),
            )),
            cdcr_bridge::protocol::ServerMessage::Event(Event::CommissionFailed {
                code,
                reason,
            }) => panic!("commissioning failed: {code}: {reason}"),
            _ => None,
        })
        .await
        .expect("commissioning to finish");
    let took = started.elapsed();
    let (result, saved, previous, not_saved) = done;
    println!(
        "commissioned in {:.1} s (rig time {:.1} s): stages {stages:?}, zeros {}, loads {}, tilt {}",
        took.as_secs_f64(),
        result["duration_s"],
        result["zeros"],
        result["loads_a"],
        result["tilt"]["tilt_deg"]
    );
    // The first step enables the drives and begins the release.
    let stages: Vec<&str> = stages
        .iter()
        .map(String::as_str)
        .filter(|s| *s != "enable")
        .collect();
    assert_eq!(
        stages,
        ["release", "take_up", "tension", "tilt"],
        "the stages in order"
    );
    assert!(modes.contains(&Mode::Commission), "{modes:?}");
    assert_eq!(not_saved, None);
    assert_eq!(saved.as_deref(), Some(path.to_str().unwrap()));
    let backup = previous.expect("the previous file kept");
    assert!(backup.ends_with("rig.json.bak"), "{backup}");
    // The stored zeros are the result's, and the file still reads as a rig configuration.
    let stored: RigConfig = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let zeros = result["zeros"].as_array().unwrap();
    for (spool, zero) in stored.spools.iter().zip(zeros) {
        assert!(
            (spool.zero - zero.as_f64().unwrap()).abs() < 1e-9,
            "{stored:?} vs {zeros:?}"
        );
    }
    let old: RigConfig = serde_json::from_str(&std::fs::read_to_string(&backup).unwrap()).unwrap();
    assert_eq!(old, RigConfig::default());

    // Straight (the simulated robot's true bend), and the zeros known: a jog is accepted now.
    let t = operator
        .telemetry_until(Duration::from_secs(2), |t| t.mode == Mode::Idle)
        .await
        .unwrap();
    assert_eq!(t.zero_known, Some(true));
    let bend_deg = t.truth.unwrap()[3].to_degrees();
    println!("true bend after commissioning: {bend_deg:.3}°");
    assert!(bend_deg < 0.5, "bent {bend_deg}°");
    operator
        .expect_ack(json!({"type": "jog", "theta": 0.3, "alpha": 0.5}))
        .await;
    let reached = operator
        .event(Duration::from_secs(20), |e| match e {
            Event::JogDone { target } => Some(*target),
            _ => None,
        })
        .await;
    assert_eq!(reached, Some([0.3, 0.5]));
}

#[tokio::test]
async fn a_stop_during_commissioning_disables_every_drive_and_latches_the_estop() {
    let (bridge, path) = slack_rig().await;
    let before = std::fs::read_to_string(&path).unwrap();
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    operator.expect_ack(json!({"type": "commission"})).await;
    // Stopped while it takes up the slack.
    operator
        .event(Duration::from_secs(30), |e| match e {
            Event::Commission { progress } if progress["stage"] == "take_up" => Some(()),
            _ => None,
        })
        .await
        .expect("the take-up");
    operator.expect_ack(json!({"type": "stop"})).await;
    let failed = operator
        .event(Duration::from_secs(2), |e| match e {
            Event::CommissionFailed { code, reason } => Some((code.clone(), reason.clone())),
            _ => None,
        })
        .await
        .expect("commissioning to end");
    println!("{failed:?}");
    assert_eq!(failed.0, "cancelled");
    let t = operator
        .telemetry_until(Duration::from_secs(2), |t| t.estop_latched)
        .await
        .expect("the e-stop latched");
    assert!(
        t.estop_reason
            .as_deref()
            .unwrap_or("")
            .contains("commissioning stopped"),
        "{:?}",
        t.estop_reason
    );
    assert!(
        t.servos.iter().all(|s| !s.enabled),
        "every drive disabled: {:?}",
        t.servos
    );
    assert_eq!(t.zero_known, Some(false), "the zeros are unknown still");
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        before,
        "the file is unchanged"
    );
    // The e-stop is reset as any other; the rig still refuses to move until commissioned.
    operator.expect_ack(json!({"type": "reset_estop"})).await;
    operator
        .expect_error(
            json!({"type": "jog", "theta": 0.5, "alpha": 0.0}),
            ErrorCode::ZeroUnknown,
        )
        .await;
    // A viewer may not commission.
    let mut viewer = bridge.client().await;
    viewer.hello().await;
    viewer
        .expect_error(json!({"type": "commission"}), ErrorCode::NotOperator)
        .await;
}

#[tokio::test]
async fn an_estop_or_a_lost_operator_during_commissioning_stops_every_drive() {
    let (bridge, _path) = slack_rig().await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let mut viewer = bridge.client().await;
    viewer.hello().await;

    // A viewer's e-stop in the middle of the take-up gets through.
    operator.expect_ack(json!({"type": "commission"})).await;
    operator
        .event(Duration::from_secs(30), |e| match e {
            Event::Commission { progress } if progress["stage"] == "take_up" => Some(()),
            _ => None,
        })
        .await
        .expect("the take-up");
    let sent = Instant::now();
    viewer.expect_ack(json!({"type": "estop"})).await;
    let latency = operator
        .event(Duration::from_secs(2), |e| match e {
            Event::Estop { latency_us, .. } => Some(*latency_us),
            _ => None,
        })
        .await
        .expect("the e-stop event");
    let t = operator
        .telemetry_until(Duration::from_secs(2), |t| {
            t.mode == Mode::Estopped && t.servos.iter().all(|s| !s.enabled)
        })
        .await
        .expect("every drive disabled");
    println!(
        "e-stop during commissioning: actuators off in {latency:.0} µs in the loop, every drive \
         reported disabled {:.0} ms after the command was sent; zero_known {:?}",
        sent.elapsed().as_secs_f64() * 1e3,
        t.zero_known
    );
    assert_eq!(t.zero_known, Some(false));

    // The operator falls silent in the middle: the heartbeat's timeout ends it the same way.
    operator.expect_ack(json!({"type": "reset_estop"})).await;
    operator.expect_ack(json!({"type": "commission"})).await;
    operator
        .event(Duration::from_secs(30), |e| match e {
            Event::Commission { progress } if progress["stage"] == "take_up" => Some(()),
            _ => None,
        })
        .await
        .expect("the take-up again");
    operator.keep_alive(false);
    let silent = Instant::now();
    let failed = viewer
        .event(Duration::from_secs(3), |e| match e {
            // (The viewer still holds the first commissioning's end, the e-stop's.)
            Event::CommissionFailed { code, reason } if reason.contains("heartbeat_timeout") => {
                Some((code.clone(), reason.clone()))
            }
            _ => None,
        })
        .await
        .expect("commissioning to end without its operator");
    let t = viewer
        .telemetry_until(Duration::from_secs(2), |t| {
            t.estop_latched && t.servos.iter().all(|s| !s.enabled)
        })
        .await
        .expect("every drive disabled");
    println!(
        "operator silent: {failed:?} after {:.0} ms; e-stop reason {:?}",
        silent.elapsed().as_secs_f64() * 1e3,
        t.estop_reason
    );
    assert_eq!(failed.0, "cancelled");
    assert!(failed.1.contains("heartbeat_timeout"), "{failed:?}");
}
