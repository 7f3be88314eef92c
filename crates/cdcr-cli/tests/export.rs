//! `cdcr run --mcap` and `cdcr export`: the files read back with the `mcap` crate, and bad input
//! refused with exit code 2. (The bridge's run log itself is read in bridge/tests/mcap.rs.)

#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn cdcr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cdcr"))
        .args(args)
        .output()
        .expect("cdcr runs")
}

fn ok(output: &Output) -> String {
    assert!(
        output.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn bad_input(output: &Output, needle: &str) {
    let message = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "stderr: {message}");
    assert!(
        message.contains(needle),
        "{message:?} should name {needle:?}"
    );
    assert!(!message.contains("panicked"), "{message}");
}

fn path(dir: &Path, name: &str) -> (PathBuf, String) {
    let p = dir.join(name);
    let s = p.to_str().unwrap().to_owned();
    (p, s)
}

/// Messages per topic, from the file's summary.
fn counts(file: &Path) -> BTreeMap<String, u64> {
    let bytes = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    // Every message decompresses and is JSON.
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        serde_json::from_slice::<serde_json::Value>(&message.data).unwrap();
    }
    summary
        .stats
        .unwrap()
        .channel_message_counts
        .iter()
        .map(|(id, n)| (summary.channels[id].topic.clone(), *n))
        .collect()
}

#[test]
fn a_simulated_run_and_its_csv_export_as_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let (config_path, config) = path(dir.path(), "circle.json");
    let (_, csv) = path(dir.path(), "circle.csv");
    let (run_file, run_mcap) = path(dir.path(), "run.mcap");
    let (export_file, export_mcap) = path(dir.path(), "export.mcap");
    let printed = ok(&cdcr(&[
        "run",
        "--task",
        "circle",
        "--controller",
        "mpc",
        "--duration",
        "1",
        "--print-config",
    ]));
    std::fs::write(&config_path, printed).unwrap();
    let metrics = ok(&cdcr(&[
        "run", "--config", &config, "--csv", &csv, "--mcap", &run_mcap,
    ]));
    // `run` still prints its metrics.
    assert!(metrics.contains("mean_error_cm"), "{metrics}");
    let from_run = counts(&run_file);
    assert_eq!(from_run["/tip/measured"], 20);
    assert_eq!(from_run["/tip/truth"], 20);
    assert_eq!(from_run["/events"], 2);
    assert!(!from_run.contains_key("/tip/predicted"));

    let out: serde_json::Value = serde_json::from_str(&ok(&cdcr(&[
        "export",
        "--csv",
        &csv,
        "--config",
        &config,
        "--mcap",
        &export_mcap,
    ])))
    .unwrap();
    assert_eq!(out["source"], "core-csv");
    assert_eq!(out["samples"], 20);
    assert_eq!(
        out["predicted"], false,
        "a simulated run is its own prediction"
    );
    assert_eq!(
        out["metadata"],
        serde_json::json!(["cdcr.run", "cdcr.config"])
    );
    assert_eq!(
        out["bytes"].as_u64().unwrap(),
        std::fs::metadata(&export_file).unwrap().len()
    );
    let from_csv = counts(&export_file);
    assert_eq!(from_csv, from_run, "the same channels and counts");
    let printed: BTreeMap<String, u64> = serde_json::from_value(out["messages"].clone()).unwrap();
    assert_eq!(printed, from_csv);
}

#[test]
fn bad_sources_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (_, out) = path(dir.path(), "out.mcap");
    let (not_csv_path, not_csv) = path(dir.path(), "notes.csv");
    std::fs::write(&not_csv_path, "a,b\n1,2\n").unwrap();
    bad_input(
        &cdcr(&["export", "--csv", &not_csv, "--mcap", &out]),
        "not a cdcr CSV",
    );
    bad_input(
        &cdcr(&["export", "--csv", "missing.csv", "--mcap", &out]),
        "cannot read missing.csv",
    );
    // No source, and a run log without a run: clap's usage errors, also 2.
    assert_eq!(cdcr(&["export", "--mcap", &out]).status.code(), Some(2));
    assert_eq!(
        cdcr(&["export", "--run-log", "x.sqlite", "--mcap", &out])
            .status
            .code(),
        Some(2)
    );
    bad_input(
        &cdcr(&[
            "export",
            "--run-log",
            "x.sqlite",
            "--run",
            "1",
            "--mcap",
            &out,
        ]),
        "no run log at x.sqlite",
    );

    // A run log (only what the reader looks at before the samples) without run 3, and one
    // of another schema version.
    let (db_path, db) = path(dir.path(), "runs.sqlite");
    let conn = rusqlite::Connection::open(&db_path).unwrap();
    conn.execute_batch(
        "CREATE TABLE meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
         INSERT INTO meta VALUES ('schema_version', '1');
         CREATE TABLE runs(id INTEGER PRIMARY KEY, config TEXT NOT NULL, rig TEXT NOT NULL,
             task TEXT NOT NULL, controller TEXT NOT NULL, period REAL NOT NULL,
             steps INTEGER NOT NULL, started_at REAL NOT NULL, ended_at REAL,
             status TEXT NOT NULL, mean_error_cm REAL);",
    )
    .unwrap();
    bad_input(
        &cdcr(&["export", "--run-log", &db, "--run", "3", "--mcap", &out]),
        "no run 3",
    );
    conn.execute("UPDATE meta SET value = '9'", []).unwrap();
    drop(conn);
    bad_input(
        &cdcr(&["export", "--run-log", &db, "--run", "3", "--mcap", &out]),
        "schema version 9",
    );
    assert!(!Path::new(&out).exists(), "nothing written on bad input");
}
