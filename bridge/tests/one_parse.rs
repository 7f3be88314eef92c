//! One parse at the bridge's edge (issue 17): the `start_experiment` message the page sends
//! (captured byte for byte by the page test `web/tests/rig.test.mjs`, "with the token", into
//! `tests/fixtures/page-start-experiment.json`) is accepted with one deserialisation of the
//! core's `ExperimentConfig`, counted by the core's `counters` feature; the run log stores the
//! configuration's bytes as the page sent them, and `run_started` forwards them.
//!
//! One test in this binary: the counters are the process's.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

mod common;

use std::time::Duration;

use cdcr_bridge::protocol::{Event, ServerMessage};
use cdcr_core::experiment::{ExperimentConfig, counters};
use common::TestBridge;

const CAPTURED: &str = include_str!("fixtures/page-start-experiment.json");

#[tokio::test]
async fn the_pages_start_experiment_is_deserialised_once() {
    let message = CAPTURED.trim_end();
    // The configuration's own text inside the message, as the page wrote it.
    let at = message.find(r#""config":"#).unwrap() + r#""config":"#.len();
    let config_text = &message[at..message.len() - 1];
    let expected = ExperimentConfig::from_json(config_text).unwrap();

    let bridge = TestBridge::start_seeded(expected.plant_stream_seed(), |_| {}).await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);

    let (deserialised, validated) = (counters::deserialised(), counters::validated());
    operator.send_raw(message);
    let reply = operator.reply(Some(1)).await;
    let ServerMessage::Ack { run: Some(run), .. } = reply else {
        panic!("the page's start_experiment was refused: {reply:?}");
    };
    let forwarded = operator
        .event(Duration::from_secs(2), |e| match e {
            Event::RunStarted { run: r, config, .. } if *r == run => Some(config.clone()),
            _ => None,
        })
        .await
        .expect("run_started")
        .expect("with its configuration");
    let deserialised = counters::deserialised() - deserialised;
    let validated = counters::validated() - validated;
    println!(
        "the page's start_experiment ({} bytes): {deserialised} deserialisation(s), \
         {validated} validation(s) of the configuration from the message to run_started",
        message.len()
    );
    assert_eq!(deserialised, 1, "one deserialisation per accepted command");
    assert_eq!(validated, 1, "one validation per accepted command");

    // Stored as the page sent it, forwarded with the same content.
    operator
        .expect_ack(serde_json::json!({"type": "stop"}))
        .await;
    let (status, body) = bridge.get(&format!("/runs/{run}.json")).await;
    assert_eq!(status, 200, "{body}");
    let detail: serde_json::Value = serde_json::from_str(&body).unwrap();
    let sent: serde_json::Value = serde_json::from_str(config_text).unwrap();
    assert_eq!(detail["config"], sent, "{body}");
    assert_eq!(
        ExperimentConfig::from_json(forwarded.get()).unwrap(),
        expected
    );
}
