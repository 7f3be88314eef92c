//! cdcr's MCAP files read by an independent reader: Foxglove's Python `mcap` library
//! (tests/python/list_channels.py) lists the channels, schemas and message counts of a
//! simulated circle and of a run with a prediction and events, decompressing every chunk and
//! checking every message against its channel's JSON Schema.
//!
//! Python 3 with `venv` and `pip` must be there (CI has them): the test makes a virtual
//! environment in `target/mcap-venv` with the versions tests/python/requirements.txt pins, once
//! (again when that file changes), and fails, saying why, if it cannot.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, no_clock, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_mcap::{RunEvent, RunRecord, topic, write_to_vec};
use serde_json::Value;

/// The Python side: the program and the pinned requirements.
const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python");

/// Runs `command`, failing the test with its output unless it succeeds; its stdout.
fn run_checked(command: &mut Command, what: &str) -> String {
    let output = command
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {command:?}: {e}"));
    assert!(
        output.status.success(),
        "{what} failed ({}): {command:?}\n{}{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// The virtual environment's python, made (or remade) if it is missing, broken or has other
/// requirements; and what was done.
fn venv_python() -> (PathBuf, String) {
    // CARGO_TARGET_TMPDIR is `<target>/tmp`: the environment sits beside it, kept between runs.
    let target = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("CARGO_TARGET_TMPDIR has a parent (the target directory)");
    let venv = target.join("mcap-venv");
    let requirements_file = Path::new(DIR).join("requirements.txt");
    let requirements = fs::read_to_string(&requirements_file).unwrap();
    let python = venv.join("bin").join("python");
    let stamp = venv.join("cdcr-requirements.txt");
    let check = |python: &Path| {
        Command::new(python)
            .args(["-c", "import mcap, zstandard; print(mcap.__version__)"])
            .stdin(Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    // One test process at a time makes it (the lock is released when the file closes).
    let lock = File::create(target.join("mcap-venv.lock")).unwrap();
    lock.lock().unwrap();
    let started = Instant::now();
    if fs::read_to_string(&stamp).ok().as_deref() == Some(requirements.as_str())
        && let Some(version) = check(&python)
    {
        return (
            python,
            format!("reused {} (mcap {version})", venv.display()),
        );
    }
    match Command::new("python3")
        .arg("--version")
        .stdin(Stdio::null())
        .output()
    {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "python3 --version failed ({}): this test needs Python 3 with venv and pip (CI has \
             them)\n{}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!(
            "python3 is not on PATH ({e}): this test needs Python 3 with venv and pip (CI has \
             them; on Debian: apt-get install python3 python3-venv python3-pip)"
        ),
    }
    run_checked(
        Command::new("python3")
            .args(["-m", "venv", "--clear"])
            .arg(&venv),
        "making the virtual environment (python3 -m venv; on Debian it needs python3-venv)",
    );
    run_checked(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "--no-input",
                "--quiet",
                "-r",
            ])
            .arg(&requirements_file),
        "installing the pinned mcap (pip install -r requirements.txt)",
    );
    let version = check(&python).unwrap_or_else(|| {
        panic!(
            "{} cannot import mcap after pip installed it",
            python.display()
        )
    });
    fs::write(&stamp, &requirements).unwrap();
    (
        python,
        format!(
            "made {} in {:.1} s (mcap {version})",
            venv.display(),
            started.elapsed().as_secs_f64()
        ),
    )
}

/// What list_channels.py says of `bytes`.
fn list(python: &Path, dir: &Path, name: &str, bytes: &[u8]) -> Value {
    let file = dir.join(name);
    fs::write(&file, bytes).unwrap();
    let out = run_checked(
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
