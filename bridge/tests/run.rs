//! A whole experiment on the simulated rig, compared with the same experiment in the core's
//! pure simulation; the run log's HTTP endpoints; the page.

#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use cdcr_bridge::protocol::{Event, Mode};
use cdcr_bridge::runlog::{RunDetail, RunSummary, SAMPLE_COLUMNS};
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, no_clock, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use common::TestBridge;
use serde_json::json;

/// The paper's circle (eq 30) at its period, 0.05 s, for 3 s, QPSO-MPC, the lab plant.
fn circle(seed: u64) -> ExperimentConfig {
    let mut config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("qpso-mpc").unwrap(),
        PlantConfig::lab(),
        seed,
    );
    config.duration = 3.0;
    config
}

#[tokio::test]
async fn a_run_on_the_simulated_rig_tracks_as_the_pure_simulation_does() {
    let config = circle(1);
    let bridge = TestBridge::start_seeded(config.plant_stream_seed(), |_| {}).await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let mut viewer = bridge.client().await;
    viewer.hello().await;
    let run_id = operator
        .expect_ack(json!({"type": "start_experiment", "config": config}))
        .await
        .expect("a run id");
    let started = operator
        .event(Duration::from_secs(1), |e| match e {
            Event::RunStarted {
                run,
                steps,
                period_s,
                ..
            } => Some((*run, *steps, *period_s)),
            _ => None,
        })
        .await;
    assert_eq!(started, Some((run_id, 60, 0.05)));
    // A viewer is told the whole configuration, so that it can simulate the same run.
    let told = viewer
        .event(Duration::from_secs(1), |e| match e {
            Event::RunStarted { run, config, .. } if *run == run_id => Some(config.clone()),
            _ => None,
        })
        .await
        .expect("the viewer sees the run start");
    assert_eq!(
        ExperimentConfig::from_json(told.expect("a configuration").get()).unwrap(),
        config
    );
    let live = operator
        .telemetry_until(Duration::from_secs(2), |t| {
            t.mode == Mode::Experiment && t.reference.is_some()
        })
        .await
        .unwrap();
    assert_eq!(live.run.as_ref().unwrap().id, run_id);
    assert!(live.solver.is_some() && live.tracking_error_cm.is_some());
    assert!((live.loop_timing.period_s - 0.05).abs() < 1e-12);
    let (status, steps, bridge_mean) = operator
        .event(Duration::from_secs(10), |e| match e {
            Event::RunFinished {
                run,
                status,
                steps,
                mean_error_cm,
            } if *run == run_id => Some((status.clone(), *steps, *mean_error_cm)),
            _ => None,
        })
        .await
        .expect("the run ends");
    assert_eq!((status.as_str(), steps), ("completed", 60));

    // The same experiment in the core's pure simulation. The rig's plant is seeded as the
    // experiment seeds its plant, so the two differ only in the rig's idle ticks before the
    // run (a few, here): the disturbance drifts and the estimated α of the straight robot
    // wanders meanwhile, though the rig holds its own α near the straight pose, so that idling
    // does not aim the first bend (cdcr-rig's tests/idle_before_run.rs: after 1 or 3 s of idle,
    // as close to the pure run as without). Tolerance: 3 standard deviations of the
    // seed-to-seed spread of the pure simulation's mean error, i.e. no more than noise alone
    // can explain.
    let same = run(&config, &mut no_clock).unwrap().1.mean_error_cm;
    let means: Vec<f64> = (0..8)
        .map(|seed| run(&circle(seed), &mut no_clock).unwrap().1.mean_error_cm)
        .collect();
    #[allow(clippy::cast_precision_loss)]
    let n = means.len() as f64;
    let mean = means.iter().sum::<f64>() / n;
    let std = (means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    assert!(
        (bridge_mean - same).abs() <= 3.0 * std,
        "bridge {bridge_mean:.4} cm vs pure simulation {same:.4} cm, tolerance {:.4} cm \
         (seeds: {means:?})",
        3.0 * std
    );

    // The run log has every step, and the same mean.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (code, body) = bridge.get("/runs").await;
    assert_eq!(code, 200);
    let runs: Vec<RunSummary> = serde_json::from_str(&body).unwrap();
    assert_eq!(runs.len(), 1);
    let summary = &runs[0];
    assert_eq!(summary.id, run_id);
    assert_eq!(
        (summary.task.as_str(), summary.controller.as_str()),
        ("circle", "qpso-mpc")
    );
    assert_eq!(
        (summary.status.as_str(), summary.samples, summary.steps),
        ("completed", 60, 60)
    );
    assert!((summary.mean_error_cm.unwrap() - bridge_mean).abs() < 1e-12);
    let (code, body) = bridge.get(&format!("/runs/{run_id}.json")).await;
    assert_eq!(code, 200);
    let detail: RunDetail = serde_json::from_str(&body).unwrap();
    assert_eq!(&detail.summary, summary);
    assert_eq!(
        ExperimentConfig::from_json(&detail.config.to_string()).unwrap(),
        config
    );
    let (code, csv) = bridge.get(&format!("/runs/{run_id}.csv")).await;
    assert_eq!(code, 200);
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), SAMPLE_COLUMNS.join(","));
    let error_column = SAMPLE_COLUMNS
        .iter()
        .position(|c| *c == "error_cm")
        .unwrap();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 60);
    for (k, row) in rows.iter().enumerate() {
        #[allow(clippy::cast_precision_loss)]
        let k = k as f64;
        assert_eq!(row[0], k);
        assert!((row[1] - 0.05 * k).abs() < 1e-9);
    }
    let csv_mean = rows.iter().map(|r| r[error_column]).sum::<f64>() / 60.0;
    assert!(
        (csv_mean - bridge_mean).abs() < 1e-9,
        "{csv_mean} vs {bridge_mean}"
    );
    // It tracks: from the approach (the tip starts ~20 cm from the circle) to under 2 cm.
    assert!(rows[0][error_column] > 15.0 && rows[59][error_column] < 2.0);
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn the_run_endpoints_answer_for_unknown_runs() {
    let bridge = TestBridge::start().await;
    let (code, body) = bridge.get("/runs").await;
    assert_eq!((code, body.as_str()), (200, "[]"));
    assert_eq!(bridge.get("/runs/3.csv").await.0, 404);
    assert_eq!(bridge.get("/runs/three.csv").await.0, 404);
    assert_eq!(bridge.get("/runs/3.json").await.0, 404);
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn a_stopped_run_is_logged_as_stopped() {
    let bridge = TestBridge::start().await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let mut config = circle(2);
    config.duration = 20.0;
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
    // A second start while one runs is refused.
    operator
        .expect_error(
            json!({"type": "start_experiment", "config": config}),
            cdcr_bridge::protocol::ErrorCode::Busy,
        )
        .await;
    operator.expect_ack(json!({"type": "stop"})).await;
    let status = operator
        .event(Duration::from_secs(2), |e| match e {
            Event::RunFinished { run, status, .. } if *run == run_id => Some(status.clone()),
            _ => None,
        })
        .await;
    assert_eq!(status.as_deref(), Some("stopped"));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let runs: Vec<RunSummary> = serde_json::from_str(&bridge.get("/runs").await.1).unwrap();
    assert_eq!(runs[0].status, "stopped");
    assert!(
        runs[0].samples >= 10 && runs[0].samples < 400,
        "{:?}",
        runs[0]
    );
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn the_page_is_served() {
    let web = tempfile::tempdir().unwrap();
    std::fs::write(
        web.path().join("index.html"),
        "<!doctype html><title>cdcr</title>",
    )
    .unwrap();
    std::fs::create_dir(web.path().join("pkg")).unwrap();
    std::fs::write(web.path().join("pkg").join("core.js"), "export {};").unwrap();
    // The files the page's build lists (scripts/web-manifest.mjs); only those are served.
    std::fs::write(
        web.path().join("manifest.json"),
        r#"{"files": ["index.html", "pkg/core.js"]}"#,
    )
    .unwrap();
    let dir = web.path().to_owned();
    let bridge = TestBridge::start_with(|c| c.web_dir = Some(dir)).await;
    let (code, body) = bridge.get("/").await;
    assert_eq!(code, 200);
    assert!(body.contains("<title>cdcr</title>"));
    assert_eq!(bridge.get("/pkg/core.js").await, (200, "export {};".into()));
    assert_eq!(bridge.get("/missing.js").await.0, 404);
    bridge.bridge.shutdown().await;
}
