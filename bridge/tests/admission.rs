//! A run whose controller cannot keep its period is refused before it starts, the operator's
//! heartbeats are read while the bridge measures it, and a stop is executed while it does.

#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::time::{Duration, Instant};

use cdcr_bridge::protocol::{ErrorCode, Event, Mode, ServerMessage};
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use common::TestBridge;
use serde_json::json;

/// QPSO-NMPC with 1000 particles × 1000 generations (within the core's 10⁶ cap): hundreds of
/// milliseconds a step on this kind of machine, against a 20 ms period.
fn heavy() -> ExperimentConfig {
    let mut controller = ControllerSpec::from_name("qpso-nmpc").unwrap();
    if let ControllerSpec::Nonlinear(c) = &mut controller {
        c.qpso.swarm.particles = 1000;
        c.qpso.swarm.iterations = 1000;
    }
    let mut config = ExperimentConfig::paper(Task::Circle, controller, PlantConfig::lab(), 1);
    config.period = 0.02;
    config
}

#[tokio::test]
async fn a_controller_too_slow_for_its_period_is_refused_and_heartbeats_go_on_meanwhile() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let started = Instant::now();
    let reply = operator
        .request(json!({"type": "start_experiment", "config": heavy()}))
        .await;
    let took = started.elapsed();
    eprintln!("refused after {took:?}: {reply:?}");
    match reply {
        ServerMessage::Error { code, reason, .. } => {
            assert_eq!(code, ErrorCode::TooSlow, "{reason}");
            assert!(reason.contains("ms"), "{reason}");
        }
        other => panic!("a heavy controller was accepted: {other:?}"),
    }
    // The operator's heartbeats were read all along: still the operator, nothing moving.
    let lost = operator
        .event(Duration::from_millis(10), |e| match e {
            Event::Lease { reason, .. } if reason == "heartbeat_timeout" => Some(()),
            _ => None,
        })
        .await;
    assert!(lost.is_none(), "the operator lost its lease");
    let t = operator.fresh_telemetry().await;
    assert_eq!(t.mode, Mode::Idle);
    assert!(t.operator.is_some());
    // An e-stop while the bridge measures: executed at once, the start refused.
    let id = operator.next_id;
    operator.next_id += 1;
    operator.send_raw(json!({"type": "start_experiment", "id": id, "config": heavy()}).to_string());
    tokio::time::sleep(Duration::from_millis(30)).await;
    let sent = Instant::now();
    let estop = operator.request(json!({"type": "estop"})).await;
    let estop_ms = sent.elapsed().as_secs_f64() * 1e3;
    assert!(matches!(estop, ServerMessage::Ack { .. }), "{estop:?}");
    assert!(estop_ms < 70.0, "the e-stop waited {estop_ms:.1} ms");
    let start = operator.reply(Some(id)).await;
    assert!(
        matches!(
            start,
            ServerMessage::Error {
                code: ErrorCode::EstopLatched,
                ..
            }
        ),
        "{start:?}"
    );
    eprintln!("an e-stop during the measure took {estop_ms:.1} ms");
    operator.expect_ack(json!({"type": "reset_estop"})).await;
    // A controller that fits is accepted.
    let mut fits = heavy();
    fits.controller = ControllerSpec::from_name("mpc").unwrap();
    operator
        .expect_ack(json!({"type": "start_experiment", "config": fits}))
        .await;
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn a_step_that_overruns_after_admission_stops_the_run_and_latches() {
    let bridge = TestBridge::start_with(|c| {
        c.control.test_slow_step = Some(Duration::from_millis(30));
    })
    .await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let mut config = heavy();
    config.controller = ControllerSpec::from_name("mpc").unwrap();
    let run = operator
        .expect_ack(json!({"type": "start_experiment", "config": config}))
        .await
        .unwrap();
    let status = operator
        .event(Duration::from_secs(3), |e| match e {
            Event::RunFinished { run: r, status, .. } if *r == run => Some(status.clone()),
            _ => None,
        })
        .await;
    assert_eq!(status.as_deref(), Some("fault"));
    let t = operator
        .telemetry_until(Duration::from_secs(2), |t| t.estop_latched)
        .await
        .expect("the e-stop latched");
    assert!(
        t.estop_reason
            .as_deref()
            .is_some_and(|r| r.contains("overrun")),
        "{:?}",
        t.estop_reason
    );
    assert_eq!(t.mode, Mode::Estopped);
    // Telemetry did not stop.
    let later = operator.fresh_telemetry().await;
    assert!(later.tick > t.tick);
    bridge.bridge.shutdown().await;
}
