//! `kill -9` in the middle of a run keeps every sample older than one second: the real
//! binary, a real run, SIGKILL, then the database is read back.

#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::time::{Duration, Instant};

use cdcr_bridge::protocol::ServerMessage;
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use common::Client;
use common::daemon::BridgeProcess;
use serde_json::json;

#[tokio::test]
async fn a_killed_bridge_keeps_every_sample_older_than_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("runs.sqlite");
    let mut bridge = BridgeProcess::start(dir.path(), &[]);
    let addr = bridge.addr.clone();

    let mut operator = Client::connect(&format!("ws://{addr}/ws")).await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let period = 0.02;
    let mut config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("mpc").unwrap(),
        PlantConfig::lab(),
        3,
    );
    config.period = period;
    config.duration = 30.0;
    let run = operator
        .expect_ack(json!({"type": "start_experiment", "config": config}))
        .await
        .unwrap();
    let started = Instant::now();
    let received = operator.drain_for(Duration::from_millis(2500)).await;
    let killed_at = Instant::now();
    bridge.child.kill().unwrap(); // SIGKILL
    bridge.child.wait().unwrap();
    let elapsed = (killed_at - started).as_secs_f64();

    // Steps the bridge had reported done more than a second before the kill.
    let reported = received
        .iter()
        .filter(|(at, _)| *at + Duration::from_secs(1) <= killed_at)
        .filter_map(|(_, m)| match m {
            ServerMessage::Telemetry(t) => t.run.as_ref().filter(|r| r.id == run).map(|r| r.k),
            _ => None,
        })
        .max()
        .unwrap();

    let conn = rusqlite::Connection::open(&db).unwrap();
    let ks: Vec<u64> = conn
        .prepare("SELECT k FROM samples WHERE run = ?1 ORDER BY k")
        .unwrap()
        .query_map([run], |r| r.get(0))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let count = ks.len() as u64;
    assert!(
        ks.iter().copied().eq(0..count),
        "samples are not contiguous from 0: {ks:?}"
    );
    assert!(
        count >= reported,
        "{count} samples kept, but {reported} steps were reported more than 1 s before the kill"
    );
    // In steps of the period: everything up to a second before the kill, and not more than
    // was possible at all.
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let (floor, ceiling) = (
        ((elapsed - 1.0) / period).floor() as u64,
        (elapsed / period).ceil() as u64 + 1,
    );
    assert!(
        count + 2 >= floor && count <= ceiling,
        "{count} samples after {elapsed:.3} s at {period} s: expected {floor}..={ceiling}"
    );
    eprintln!("kept {count} samples after {elapsed:.3} s; {reported} reported by then − 1 s");
    let status: String = conn
        .query_row("SELECT status FROM runs WHERE id = ?1", [run], |r| r.get(0))
        .unwrap();
    assert_eq!(status, "running", "nothing marked it finished");
    drop(conn);
    // The next bridge to open the log marks the run interrupted.
    let log = cdcr_bridge::runlog::RunLog::open(&db).unwrap();
    log.close();
    let runs = cdcr_bridge::runlog::list_runs(&db).unwrap();
    assert_eq!(runs[0].status, "interrupted");
    assert_eq!(runs[0].samples, count);
}
