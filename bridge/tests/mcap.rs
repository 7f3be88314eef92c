//! `GET /runs/{id}.mcap`: a run on the simulated rig, e-stopped halfway, comes back as an MCAP
//! file that the `mcap` crate reads: every recorded step on each channel, the truth of the
//! simulated rig, the prediction beside it, the e-stop among the events, the run and its
//! configuration as metadata. The run log is read through cdcr-mcap's reader, the one that
//! `cdcr export --run-log` uses, so this is also its test against the real schema.

#![allow(clippy::unwrap_used)]

mod common;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::Duration;

use cdcr_bridge::protocol::Event;
use cdcr_bridge::runlog::{RunSummary, SCHEMA_VERSION};
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use common::{TestBridge, http_request};
use serde_json::{Value, json};

/// A GET whose body is bytes: the status, the headers (lower-case names) and the body.
async fn get_bytes(addr: SocketAddr, path: &str) -> (u16, BTreeMap<String, String>, Vec<u8>) {
    let reply = http_request(addr, path, &[]).await;
    let headers: BTreeMap<String, String> = reply.headers.into_iter().collect();
    assert!(
        !headers
            .get("transfer-encoding")
            .is_some_and(|t| t.contains("chunked")),
        "a whole body with its length"
    );
    (reply.status, headers, reply.body)
}

#[test]
fn the_reader_reads_this_schema_version() {
    assert_eq!(cdcr_mcap::runlog::SCHEMA_VERSION, SCHEMA_VERSION);
}

#[tokio::test]
async fn an_estopped_run_comes_back_as_mcap() {
    let mut config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("mpc").unwrap(),
        PlantConfig::lab(),
        4,
    );
    config.duration = 2.0;
    let bridge = TestBridge::start_seeded(config.plant_stream_seed(), |_| {}).await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let run_id = operator
        .expect_ack(json!({"type": "start_experiment", "config": config}))
        .await
        .unwrap();
    operator
        .telemetry_until(Duration::from_secs(3), |t| {
            t.run.as_ref().is_some_and(|r| r.k >= 10)
        })
        .await
        .unwrap();
    operator.expect_ack(json!({"type": "estop"})).await;
    let status = operator
        .event(Duration::from_secs(2), |e| match e {
            Event::RunFinished { run, status, .. } if *run == run_id => Some(status.clone()),
            _ => None,
        })
        .await;
    assert_eq!(status.as_deref(), Some("estopped"));
    // The run log commits within 200 ms.
    tokio::time::sleep(Duration::from_millis(400)).await;
    let runs: Vec<RunSummary> = serde_json::from_str(&bridge.get("/runs").await.1).unwrap();
    let samples = runs[0].samples;
    assert!((10..40).contains(&samples), "{:?}", runs[0]);

    let (code, headers, body) =
        get_bytes(bridge.bridge.local_addr(), &format!("/runs/{run_id}.mcap")).await;
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    assert_eq!(headers["content-type"], "application/octet-stream");
    assert_eq!(
        headers["content-disposition"],
        format!("attachment; filename=\"cdcr-run-{run_id}.mcap\"")
    );
    assert_eq!(headers["x-cdcr-bridge"], "1");
    assert_eq!(headers["content-length"], body.len().to_string());

    let summary = mcap::Summary::read(&body).unwrap().expect("a summary");
    let counts: BTreeMap<String, u64> = summary
        .stats
        .as_ref()
        .unwrap()
        .channel_message_counts
        .iter()
        .map(|(id, n)| (summary.channels[id].topic.clone(), *n))
        .collect();
    for topic in [
        "/tip/reference",
        "/tip/measured",
        "/tip/truth",
        "/tip/predicted",
        "/robot",
        "/state",
        "/control",
        "/cables",
        "/solver",
    ] {
        assert_eq!(counts[topic], samples, "{topic}");
    }
    assert_eq!(counts["/reference_path"], 1);
    let mut messages: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for message in mcap::MessageStream::new(&body).unwrap() {
        let message = message.unwrap();
        messages
            .entry(message.channel.topic.clone())
            .or_default()
            .push((
                message.log_time,
                serde_json::from_slice(&message.data).unwrap(),
            ));
    }
    // The reference path as planned, 2 s of it, though the run stopped halfway.
    let path = &messages["/reference_path"][0].1["entities"][0]["lines"][0]["points"];
    assert_eq!(path.as_array().unwrap().len(), 40);
    // Log time: the run's start plus k·T.
    let started_ns = (runs[0].started_at * 1e9).round() as u64;
    for (k, (time, state)) in messages["/state"].iter().enumerate() {
        assert_eq!(state["k"], k);
        assert_eq!(*time, started_ns + (0.05 * k as f64 * 1e9).round() as u64);
        // The bridge's cable targets and loop timing are there.
        assert!(state["truth"]["x_cm"].is_number() && state["predicted"]["x_cm"].is_number());
    }
    let cables = &messages["/cables"][3].1;
    assert!(cables["target"]["dl1_cm"].is_number(), "{cables}");
    assert!(messages["/solver"][3].1["busy_us"].is_number());
    // The e-stop is an error among the events, between the start and the end.
    let events: Vec<(i64, String)> = messages["/events"]
        .iter()
        .map(|(_, m)| {
            (
                m["level"].as_i64().unwrap(),
                m["message"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    assert!(
        events[0]
            .1
            .starts_with("run_started: circle with mpc on the sim rig"),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|(level, m)| *level == 4 && m.starts_with("estop: ")),
        "{events:?}"
    );
    // (The bridge logs the e-stop just after it ends the run: the run's end comes first.)
    assert!(
        events
            .iter()
            .any(|(level, m)| *level == 3 && m.starts_with("run_finished: estopped")),
        "{events:?}"
    );
    assert_eq!(
        messages["/events"]
            .iter()
            .map(|(_, m)| m["name"].as_str().unwrap())
            .collect::<Vec<_>>(),
        vec!["cdcr-bridge"; events.len()]
    );

    let metadata: BTreeMap<String, BTreeMap<String, String>> = summary
        .metadata_indexes
        .iter()
        .map(|index| {
            let m = mcap::read::metadata(&body, index).unwrap();
            (m.name, m.metadata)
        })
        .collect();
    let run = &metadata["cdcr.run"];
    assert_eq!(run["source"], "bridge");
    assert_eq!(run["id"], run_id.to_string());
    assert_eq!(run["rig"], "sim");
    assert_eq!(run["status"], "estopped");
    assert_eq!(run["samples"], samples.to_string());
    assert_eq!(
        ExperimentConfig::from_json(&metadata["cdcr.config"]["json"]).unwrap(),
        config
    );

    // The same reader on the database file, as `cdcr export --run-log` runs it.
    let record = cdcr_mcap::runlog::read(&bridge.dir.path().join("runs.sqlite"), run_id)
        .unwrap()
        .unwrap();
    assert_eq!(record.samples.len() as u64, samples);
    assert!(record.samples.iter().all(|s| s.truth.is_some()));

    let (code, _, _) = get_bytes(bridge.bridge.local_addr(), "/runs/99.mcap").await;
    assert_eq!(code, 404);
    bridge.bridge.shutdown().await;
}
