//! cdcr's MCAP files read by an independent reader: Foxglove's Python `mcap` library
//! (tests/python/list_channels.py) lists the channels, schemas and message counts of a
//! simulated circle and of a run with a prediction and events, decompressing every chunk and
//! checking every message against its channel's JSON Schema.
//!
//! Python 3 with `venv` and `pip` must be there (CI has them): the test makes a virtual
//! environment in `target/mcap-venv` with the versions tests/python/requirements.txt pins, once
//! (again when that file changes), and fails, saying why, if it cannot.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

#[path = "../../../tests/support/python_venv.rs"]
mod python_venv;

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, no_clock, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_mcap::{RunEvent, RunRecord, topic, write_to_vec};
use serde_json::Value;

/// The Python side: the program and the pinned requirements.
const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python");

/// The virtual environment's python (tests/support/python_venv.rs), and what was done.
fn venv_python() -> (PathBuf, String) {
    python_venv::venv_python(
        env!("CARGO_TARGET_TMPDIR"),
        "mcap-venv",
        &Path::new(DIR).join("requirements.txt"),
        "import mcap, zstandard; print(mcap.__version__)",
        "mcap",
    )
}

/// What list_channels.py says of `bytes`.
fn list(python: &Path, dir: &Path, name: &str, bytes: &[u8]) -> Value {
    let file = dir.join(name);
    fs::write(&file, bytes).unwrap();
    let out = python_venv::run(
        Command::new(python)
            .arg(Path::new(DIR).join("list_channels.py"))
            .arg(&file),
        "list_channels.py",
    );
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

/// Asserts that the Python reader saw exactly `expected` (topic → schema, messages), every
/// message JSON that its schema accepts, log times increasing.
fn assert_channels(listed: &Value, expected: &BTreeMap<&str, (&str, u64)>) {
    let channels = listed["channels"].as_object().unwrap();
    let topics: Vec<&str> = channels.keys().map(String::as_str).collect();
    assert_eq!(
        topics,
        expected.keys().copied().collect::<Vec<_>>(),
        "{listed:#}"
    );
    for (topic, (schema, count)) in expected {
        let c = &channels[*topic];
        assert_eq!(c["schema"], *schema, "{topic}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["message_encoding"], "json", "{topic}");
        assert_eq!(c["summary_count"], *count, "{topic}: the summary's count");
        assert_eq!(c["read"], *count, "{topic}: the messages read");
        assert_eq!(c["increasing"], true, "{topic}");
        assert_eq!(c["bad"], serde_json::json!([]), "{topic}");
    }
    assert_eq!(listed["profile"], "");
    assert!(
        listed["library"]
            .as_str()
            .unwrap()
            .starts_with("mcap-rust/"),
        "{}",
        listed["library"]
    );
}

#[test]
fn the_python_mcap_reader_lists_the_expected_channels_and_counts() {
    let (python, how) = venv_python();
    println!("python mcap: {how}");
    let dir = tempfile::tempdir().unwrap();

    // The paper's circle, simulated: 125 steps.
    let config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("qpso-mpc").unwrap(),
        PlantConfig::lab(),
        1,
    );
    let (log, _) = run(&config, &mut no_clock).unwrap();
    let record = RunRecord::from_simulation(&config, &log, 1_797_087_062.0);
    let (bytes, _) = write_to_vec(&record).unwrap();
    let listed = list(&python, dir.path(), "circle.mcap", &bytes);
    let step = |schema| (schema, 125);
    let mut expected = BTreeMap::from([
        (topic::REFERENCE, step("foxglove.PoseInFrame")),
        (topic::MEASURED, step("foxglove.PoseInFrame")),
        (topic::TRUTH, step("foxglove.PoseInFrame")),
        (topic::ROBOT, step("foxglove.SceneUpdate")),
        (topic::REFERENCE_PATH, ("foxglove.SceneUpdate", 1)),
        (topic::STATE, step("cdcr.State")),
        (topic::CONTROL, step("cdcr.Control")),
        (topic::CABLES, step("cdcr.Cables")),
        (topic::SOLVER, step("cdcr.Solver")),
        (topic::EVENTS, ("foxglove.Log", 2)),
    ]);
    assert_channels(&listed, &expected);
    assert_eq!(
        listed["metadata"],
        serde_json::json!({
            "cdcr.config": ["json", "version"],
            "cdcr.run": ["cdcr_version", "controller", "ended_at_unix_s", "mean_error_cm",
                         "period_s", "predicted", "samples", "source", "started_at_unix_s",
                         "status", "steps", "task"],
        })
    );

    // As a rig's run from the core's CSV without timing (solver times unknown: null), with the
    // prediction and an e-stop.
    let mut short = config.clone();
    short.duration = 1.0;
    let (log, _) = run(&short, &mut no_clock).unwrap();
    let mut record = cdcr_mcap::from_csv(&log.to_csv(false), Some(&short.to_json())).unwrap();
    record.add_prediction(&short).unwrap();
    record.events.insert(
        1,
        RunEvent {
            t: 0.5,
            kind: "estop".into(),
            detail: "e-stop command by client 1".into(),
        },
    );
    let (bytes, _) = write_to_vec(&record).unwrap();
    let listed = list(&python, dir.path(), "predicted.mcap", &bytes);
    for (_, count) in expected.values_mut() {
        if *count == 125 {
            *count = 20;
        }
    }
    expected.insert(topic::PREDICTED, ("foxglove.PoseInFrame", 20));
    expected.insert(topic::EVENTS, ("foxglove.Log", 3));
    assert_channels(&listed, &expected);
}
