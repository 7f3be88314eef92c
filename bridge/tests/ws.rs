//! The protocol over a real WebSocket: hello, lease, safety, e-stop, bad messages.

#![allow(clippy::unwrap_used)]

mod common;

use std::time::{Duration, Instant};

use cdcr_bridge::protocol::{ErrorCode, Event, MAX_MESSAGE_BYTES, Mode, Role, ServerMessage};
use common::{Client, TOKEN, TestBridge};
use serde_json::json;

const SECOND: Duration = Duration::from_secs(1);

#[tokio::test]
async fn the_hello_describes_the_bridge_and_telemetry_follows() {
    let bridge = TestBridge::start().await;
    let mut client = bridge.client().await;
    let hello = client.hello().await;
    assert_eq!(hello.protocol_version, 1);
    assert_eq!(hello.rig.kind, "sim");
    assert!(hello.rig.has_truth);
    assert_eq!(hello.role, Role::Viewer);
    assert_eq!(hello.heartbeat_timeout_ms, 300);
    assert_eq!(hello.max_message_bytes, MAX_MESSAGE_BYTES);
    assert_eq!(hello.operator, None);
    assert!(!hello.estop_latched);
    for capability in ["experiment", "jog", "stop", "estop", "run_log", "truth"] {
        assert!(
            hello.capabilities.iter().any(|c| c == capability),
            "{capability} in {:?}",
            hello.capabilities
        );
    }
    assert!((hello.rig.limits.theta_max - (5.0 * std::f64::consts::PI / 6.0 + 0.3)).abs() < 1e-12);
    assert!(hello.controllers.iter().any(|c| c == "qpso-mpc"));
    let t = client.fresh_telemetry().await;
    assert_eq!(t.mode, Mode::Idle);
    assert!(t.truth.is_some());
    assert!(t.sent_at_ms > 1.0e12, "Unix ms: {}", t.sent_at_ms);
    assert!((t.loop_timing.period_s - 0.02).abs() < 1e-12);
    let later = client.fresh_telemetry().await;
    assert!(later.seq > t.seq && later.tick > t.tick);
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn a_viewer_is_refused_and_nothing_moves() {
    let bridge = TestBridge::start().await;
    let mut viewer = bridge.client().await;
    viewer.hello().await;
    let before = viewer.fresh_telemetry().await;
    for command in [
        json!({"type": "jog", "theta": 1.0, "alpha": 0.0}),
        json!({"type": "stop"}),
        json!({"type": "reset_estop"}),
        json!({"type": "release_lease"}),
        json!({"type": "start_experiment", "config": {"version": 1}}),
    ] {
        let reason = viewer.expect_error(command, ErrorCode::NotOperator).await;
        assert!(reason.contains("operator lease"), "{reason}");
    }
    // Viewers may pace their own telemetry and send heartbeats.
    viewer
        .expect_ack(json!({"type": "set_telemetry_rate", "hz": 10}))
        .await;
    viewer.expect_ack(json!({"type": "heartbeat"})).await;
    tokio::time::sleep(SECOND / 2).await;
    let after = viewer.fresh_telemetry().await;
    assert_eq!(after.mode, Mode::Idle);
    // Nothing was commanded: the cable targets are where they were. (The true bend drifts a
    // little on its own: the lab plant's disturbance, ~0.01 rad.)
    assert_eq!(after.cable_targets_cm, before.cable_targets_cm);
    assert!(
        (after.truth.unwrap()[3] - before.truth.unwrap()[3]).abs() < 0.02,
        "the robot moved: {before:?} → {after:?}"
    );
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn the_operator_is_obeyed() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    let hello = operator.hello().await;
    operator.acquire().await;
    let me = hello.client_id;
    let lease = operator
        .event(SECOND, |e| match e {
            Event::Lease { operator, reason } => Some((*operator, reason.clone())),
            _ => None,
        })
        .await;
    assert_eq!(lease, Some((Some(me), "acquired".into())));
    operator.keep_alive(true);
    operator
        .expect_ack(json!({"type": "jog", "theta": 0.6, "alpha": 0.4}))
        .await;
    let moving = operator
        .telemetry_until(2 * SECOND, |t| t.mode == Mode::Jog)
        .await
        .unwrap();
    assert_eq!(moving.jog_target, Some([0.6, 0.4]));
    assert_eq!(moving.operator, Some(me));
    // 0.6 rad at 0.5 rad/s: a little over a second, plus the approach.
    let done = operator
        .event(6 * SECOND, |e| match e {
            Event::JogDone { target } => Some(*target),
            _ => None,
        })
        .await;
    assert_eq!(done, Some([0.6, 0.4]));
    let t = operator.fresh_telemetry().await;
    assert_eq!(t.mode, Mode::Idle);
    assert!((t.estimate[3] - 0.6).abs() < 0.03, "{:?}", t.estimate);
    assert!((t.estimate[4] - 0.4).abs() < 0.03, "{:?}", t.estimate);
    // The rate limit held all along: the servos' lag aside, never faster than the jog rate.
    operator.expect_ack(json!({"type": "stop"})).await;
    operator
        .expect_error(
            json!({"type": "jog", "theta": 3.5, "alpha": 0.0}),
            ErrorCode::OutOfRange,
        )
        .await;
    operator
        .expect_error(
            json!({"type": "set_telemetry_rate", "hz": 1000}),
            ErrorCode::OutOfRange,
        )
        .await;
    operator.expect_ack(json!({"type": "release_lease"})).await;
    operator
        .expect_error(json!({"type": "stop"}), ErrorCode::NotOperator)
        .await;
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn the_token_in_the_url_works_too() {
    let bridge = TestBridge::start().await;
    let mut client = Client::connect(&format!("{}?token={TOKEN}", bridge.ws_url())).await;
    client.hello().await;
    client.expect_ack(json!({"type": "acquire_lease"})).await;
    let mut wrong = Client::connect(&format!("{}?token=guessing-game", bridge.ws_url())).await;
    wrong.hello().await;
    wrong
        .expect_error(json!({"type": "acquire_lease"}), ErrorCode::BadToken)
        .await;
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn the_lease_is_taken_over_only_with_the_token() {
    let bridge = TestBridge::start().await;
    let mut first = bridge.client().await;
    let first_id = first.hello().await.client_id;
    first.acquire().await;
    first.keep_alive(true);
    let mut second = bridge.client().await;
    let hello = second.hello().await;
    assert_eq!(hello.operator, Some(first_id));
    let second_id = hello.client_id;
    second
        .expect_error(json!({"type": "acquire_lease"}), ErrorCode::BadToken)
        .await;
    second
        .expect_error(
            json!({"type": "acquire_lease", "token": "test-operator-tokeN"}),
            ErrorCode::BadToken,
        )
        .await;
    second
        .expect_error(
            json!({"type": "jog", "theta": 0.3, "alpha": 0.0}),
            ErrorCode::NotOperator,
        )
        .await;
    // The first operator still commands.
    first
        .expect_ack(json!({"type": "jog", "theta": 0.3, "alpha": 0.0}))
        .await;
    second.acquire().await;
    let told = first
        .event(SECOND, |e| match e {
            Event::Lease { operator, reason } if reason == "taken_over" => Some(*operator),
            _ => None,
        })
        .await;
    assert_eq!(told, Some(Some(second_id)));
    // A takeover stops the robot: the new operator starts from rest.
    let stopped = first
        .event(SECOND, |e| match e {
            Event::Stopped { reason } => Some(reason.clone()),
            _ => None,
        })
        .await;
    assert_eq!(stopped.as_deref(), Some("taken_over"));
    first
        .expect_error(
            json!({"type": "jog", "theta": 0.3, "alpha": 0.0}),
            ErrorCode::NotOperator,
        )
        .await;
    second.keep_alive(true);
    second
        .expect_ack(json!({"type": "jog", "theta": 0.2, "alpha": 0.0}))
        .await;
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn missing_heartbeats_stop_the_rig_and_release_the_lease() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    let mut viewer = bridge.client().await;
    viewer.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    // A long jog: 2 rad at 0.5 rad/s.
    operator
        .expect_ack(json!({"type": "jog", "theta": 2.0, "alpha": 0.0}))
        .await;
    tokio::time::sleep(SECOND / 2).await;
    operator.keep_alive(false);
    let silent_from = Instant::now();
    let reason = viewer
        .event(2 * SECOND, |e| match e {
            Event::Stopped { reason } => Some(reason.clone()),
            _ => None,
        })
        .await;
    let after = silent_from.elapsed();
    assert_eq!(reason.as_deref(), Some("heartbeat_timeout"));
    // The last heartbeat went out up to 100 ms before the silence began.
    assert!(
        after >= Duration::from_millis(190) && after <= Duration::from_millis(600),
        "stopped {after:?} after the heartbeats ended (timeout 300 ms)"
    );
    let released = viewer
        .event(SECOND, |e| match e {
            Event::Lease { operator, reason } if reason != "acquired" => {
                Some((*operator, reason.clone()))
            }
            _ => None,
        })
        .await;
    assert_eq!(released, Some((None, "heartbeat_timeout".into())));
    let t1 = viewer
        .telemetry_until(SECOND, |t| t.mode == Mode::Idle && t.operator.is_none())
        .await
        .unwrap();
    tokio::time::sleep(SECOND / 2).await;
    let t2 = viewer.fresh_telemetry().await;
    let (a, b) = (t1.truth.unwrap()[3], t2.truth.unwrap()[3]);
    assert!(a > 0.1, "it had moved: θ = {a}");
    assert!(
        (b - a).abs() < 0.02,
        "still moving after the stop: {a} → {b}"
    );
    operator
        .expect_error(
            json!({"type": "jog", "theta": 1.0, "alpha": 0.0}),
            ErrorCode::NotOperator,
        )
        .await;
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn a_disconnected_operator_stops_the_rig() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    let mut viewer = bridge.client().await;
    viewer.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    operator
        .expect_ack(json!({"type": "jog", "theta": 2.0, "alpha": 0.0}))
        .await;
    tokio::time::sleep(SECOND / 3).await;
    operator.close();
    let reason = viewer
        .event(SECOND, |e| match e {
            Event::Stopped { reason } => Some(reason.clone()),
            _ => None,
        })
        .await;
    assert_eq!(reason.as_deref(), Some("disconnected"));
    let lease = viewer
        .event(SECOND, |e| match e {
            Event::Lease { operator, reason } if reason != "acquired" => {
                Some((*operator, reason.clone()))
            }
            _ => None,
        })
        .await;
    assert_eq!(lease, Some((None, "disconnected".into())));
    // Telemetry published before the stop may still be on its way; then it stays idle.
    viewer
        .telemetry_until(SECOND, |t| t.mode == Mode::Idle)
        .await
        .unwrap();
    tokio::time::sleep(SECOND / 4).await;
    assert_eq!(viewer.fresh_telemetry().await.mode, Mode::Idle);
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn the_estop_latches_until_reset() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    let mut viewer = bridge.client().await;
    let viewer_id = viewer.hello().await.client_id;
    operator.acquire().await;
    operator.keep_alive(true);
    operator
        .expect_ack(json!({"type": "jog", "theta": 1.5, "alpha": 0.0}))
        .await;
    operator
        .telemetry_until(2 * SECOND, |t| t.truth.unwrap()[3] > 0.1)
        .await
        .unwrap();
    // Anyone may e-stop.
    viewer.expect_ack(json!({"type": "estop"})).await;
    let (by, latency_us) = operator
        .event(SECOND, |e| match e {
            Event::Estop { by, latency_us, .. } => Some((*by, *latency_us)),
            _ => None,
        })
        .await
        .unwrap();
    assert_eq!(by, Some(viewer_id));
    // Within one control period (20 ms idle period), from the command reaching the loop.
    assert!(latency_us < 20_000.0, "e-stop took {latency_us} µs");
    let t = operator
        .telemetry_until(SECOND, |t| t.mode == Mode::Estopped)
        .await
        .unwrap();
    assert!(t.estop_latched);
    assert!(t.servos.iter().all(|s| !s.enabled), "{:?}", t.servos);
    for command in [
        json!({"type": "jog", "theta": 0.5, "alpha": 0.0}),
        json!({"type": "start_experiment", "config": circle(3.0)}),
    ] {
        operator
            .expect_error(command, ErrorCode::EstopLatched)
            .await;
    }
    tokio::time::sleep(SECOND / 4).await;
    let a = operator.fresh_telemetry().await.truth.unwrap()[3];
    tokio::time::sleep(SECOND / 2).await;
    let b = operator.fresh_telemetry().await.truth.unwrap()[3];
    assert!((a - b).abs() < 0.02, "moving while e-stopped: {a} → {b}");
    viewer
        .expect_error(json!({"type": "reset_estop"}), ErrorCode::NotOperator)
        .await;
    assert!(
        operator.fresh_telemetry().await.estop_latched,
        "still latched"
    );
    operator.expect_ack(json!({"type": "reset_estop"})).await;
    operator
        .event(SECOND, |e| {
            matches!(e, Event::EstopReset { .. }).then_some(())
        })
        .await
        .unwrap();
    let t = operator
        .telemetry_until(SECOND, |t| !t.estop_latched)
        .await
        .unwrap();
    assert_eq!(t.mode, Mode::Idle);
    operator
        .expect_ack(json!({"type": "jog", "theta": 0.5, "alpha": 0.0}))
        .await;
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn bad_messages_get_errors_change_nothing_and_the_connection_survives() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    let me = operator.hello().await.client_id;
    operator.acquire().await;
    operator.keep_alive(true);
    let before = operator.fresh_telemetry().await;
    let cases: [(String, ErrorCode); 6] = [
        ("{\"type\": \"jog\", \"theta\": 1.0,".into(), ErrorCode::Malformed),
        ("[]".into(), ErrorCode::Malformed),
        (
            json!({"type": "jog", "theta": "far", "alpha": 0}).to_string(),
            ErrorCode::Malformed,
        ),
        (
            json!({"type": "jog", "theta": 1.0, "alpha": 0, "speed": 10}).to_string(),
            ErrorCode::Malformed,
        ),
        (json!({"type": "teleport", "x": 1}).to_string(), ErrorCode::UnknownType),
        (
            json!({"type": "jog", "theta": 1.0, "alpha": 0.0, "pad": "x".repeat(MAX_MESSAGE_BYTES)})
                .to_string(),
            ErrorCode::TooLarge,
        ),
    ];
    for (text, code) in cases {
        operator.send_raw(text.clone());
        match operator.error_reply(None).await {
            ServerMessage::Error { code: c, .. } if c == code => {}
            other => panic!(
                "{}: expected {code:?}, got {other:?}",
                &text[..text.len().min(60)]
            ),
        }
    }
    // The id is echoed when it can be read.
    operator.send_raw(json!({"type": "teleport", "id": 77}).to_string());
    assert!(matches!(
        operator.reply(Some(77)).await,
        ServerMessage::Error {
            code: ErrorCode::UnknownType,
            ..
        }
    ));
    operator.send_binary(vec![1, 2, 3]);
    assert!(matches!(
        operator.error_reply(None).await,
        ServerMessage::Error {
            code: ErrorCode::Binary,
            ..
        }
    ));
    tokio::time::sleep(SECOND / 2).await;
    let after = operator.fresh_telemetry().await;
    assert_eq!(after.mode, Mode::Idle, "nothing started");
    assert_eq!(after.operator, Some(me), "still the operator");
    assert_eq!(
        after.cable_targets_cm, before.cable_targets_cm,
        "nothing commanded"
    );
    assert!((after.truth.unwrap()[3] - before.truth.unwrap()[3]).abs() < 0.02);
    // And the connection still works.
    operator
        .expect_ack(json!({"type": "jog", "theta": 0.2, "alpha": 0.0}))
        .await;
    assert!(!operator.closed);
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn experiments_beyond_the_rig_are_refused() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let mut fast = circle(3.0);
    fast["controller"]["bounds"]["control_max"] = json!([11.0, 4.0]);
    let reason = operator
        .expect_error(
            json!({"type": "start_experiment", "config": fast}),
            ErrorCode::OutOfRange,
        )
        .await;
    assert!(reason.contains("control_max"), "{reason}");
    let mut old = circle(3.0);
    old["version"] = json!(0);
    operator
        .expect_error(
            json!({"type": "start_experiment", "config": old}),
            ErrorCode::InvalidConfig,
        )
        .await;
    let mut short = circle(3.0);
    short["period"] = json!(-1.0);
    operator
        .expect_error(
            json!({"type": "start_experiment", "config": short}),
            ErrorCode::InvalidConfig,
        )
        .await;
    assert_eq!(operator.fresh_telemetry().await.mode, Mode::Idle);
    bridge.bridge.shutdown().await;
}

/// A circle experiment of `duration` s at the paper's settings, as JSON.
fn circle(duration: f64) -> serde_json::Value {
    let mut config = cdcr_core::experiment::ExperimentConfig::paper(
        cdcr_core::trajectory::Task::Circle,
        cdcr_core::experiment::ControllerSpec::from_name("mpc").unwrap(),
        cdcr_core::plant::PlantConfig::lab(),
        1,
    );
    config.duration = duration;
    serde_json::to_value(&config).unwrap()
}
