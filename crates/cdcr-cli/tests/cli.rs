//! The `cdcr` binary end to end: outputs, exit codes, replay.

use std::path::PathBuf;
use std::process::{Command, Output};

fn cdcr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cdcr"))
        .args(args)
        .output()
        .expect("cdcr runs")
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn json(output: &Output) -> serde_json::Value {
    assert!(output.status.success(), "failed: {}", stderr(output));
    serde_json::from_str(&stdout(output)).expect("JSON on stdout")
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cdcr-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

/// Exit code 2 and a one-line message that names `needle`.
fn assert_bad_input(output: &Output, needle: &str) {
    assert_eq!(output.status.code(), Some(2), "stderr: {}", stderr(output));
    let message = stderr(output);
    assert!(
        message.contains(needle),
        "message {message:?} should name {needle:?}"
    );
    assert!(!message.contains("panicked"), "{message}");
}

#[test]
fn fk_reproduces_the_paper_check_value() {
    let theta = (5.0 * std::f64::consts::PI / 6.0).to_string();
    let alpha = (std::f64::consts::PI / 3.0).to_string();
    let p = json(&cdcr(&["fk", "--theta", &theta, "--alpha", &alpha]));
    for (key, want) in [("x", 10.69), ("y", 18.52), ("z", 5.73)] {
        let got = p[key].as_f64().expect("number");
        assert!((got - want).abs() < 0.01, "{key} = {got}");
    }
}

#[test]
fn ik_inverts_fk() {
    let p = json(&cdcr(&[
        "fk", "--theta", "1.2", "--alpha", "-2.5", "--length", "25",
    ]));
    let (x, y, z) = (p["x"].to_string(), p["y"].to_string(), p["z"].to_string());
    let j = json(&cdcr(&[
        "ik", "--x", &x, "--y", &y, "--z", &z, "--length", "25",
    ]));
    assert!((j["theta"].as_f64().expect("θ") - 1.2).abs() < 1e-9);
    assert!((j["alpha"].as_f64().expect("α") + 2.5).abs() < 1e-9);
}

#[test]
fn bad_input_exits_2_with_a_message() {
    assert_bad_input(&cdcr(&["fk", "--theta", "NaN", "--alpha", "0"]), "theta");
    assert_bad_input(
        &cdcr(&["fk", "--theta", "1", "--alpha", "0", "--length", "-3"]),
        "length",
    );
    assert_bad_input(
        &cdcr(&["ik", "--x", "40", "--y", "0", "--z", "30"]),
        "off the surface",
    );
    assert_bad_input(&cdcr(&["run", "--task", "lemniscate"]), "lemniscate");
    assert_bad_input(&cdcr(&["run", "--controller", "lqr"]), "lqr");
    assert_bad_input(&cdcr(&["run", "--plant", "moon"]), "moon");
    assert_bad_input(&cdcr(&["run", "--period", "-0.05"]), "period");
    assert_bad_input(&cdcr(&["run", "--duration", "NaN"]), "duration");
    assert_bad_input(&cdcr(&["table", "--seeds", "0"]), "seeds");
    assert_bad_input(&cdcr(&["frobnicate"]), "frobnicate");
}

#[test]
fn bad_configs_exit_2_naming_the_problem() {
    let base = stdout(&cdcr(&[
        "run",
        "--print-config",
        "--controller",
        "qpso-mpc",
    ]));
    let mut value: serde_json::Value = serde_json::from_str(&base).expect("config JSON");
    value["controller"]["horizon"] = serde_json::json!({ "prediction": 3, "control": 5 });
    let path = temp("md-gt-mq.json");
    std::fs::write(&path, value.to_string()).expect("write");
    assert_bad_input(
        &cdcr(&["run", "--config", path.to_str().expect("path")]),
        "Md = 5",
    );

    let path = temp("malformed.json");
    std::fs::write(&path, "{ \"version\": 1, \"task\": ").expect("write");
    assert_bad_input(
        &cdcr(&["run", "--config", path.to_str().expect("path")]),
        "malformed",
    );

    let mut value: serde_json::Value = serde_json::from_str(&base).expect("config JSON");
    value["version"] = serde_json::json!(99);
    let path = temp("version.json");
    std::fs::write(&path, value.to_string()).expect("write");
    assert_bad_input(
        &cdcr(&["run", "--config", path.to_str().expect("path")]),
        "version",
    );

    let mut value: serde_json::Value = serde_json::from_str(&base).expect("config JSON");
    value["controller"]["solver"]["particles"] = serde_json::json!(1_000_000);
    let path = temp("absurd.json");
    std::fs::write(&path, value.to_string()).expect("write");
    assert_bad_input(
        &cdcr(&["run", "--config", path.to_str().expect("path")]),
        "particles",
    );

    assert_bad_input(
        &cdcr(&["run", "--config", "/nonexistent/cdcr.json"]),
        "cannot read",
    );
}

#[test]
fn a_printed_config_replays_the_same_run() {
    let args = [
        "--task",
        "cardioid",
        "--controller",
        "pso-mpc",
        "--plant",
        "lab",
        "--seed",
        "4",
    ];
    let direct = json(&cdcr(&[&["run"], &args[..]].concat()));
    let config = stdout(&cdcr(&[&["run", "--print-config"], &args[..]].concat()));
    let path = temp("replay.json");
    std::fs::write(&path, config).expect("write");
    let replayed = json(&cdcr(&["run", "--config", path.to_str().expect("path")]));
    assert_eq!(direct["digest"], replayed["digest"]);
    assert_eq!(direct["mean_error_cm"], replayed["mean_error_cm"]);
    assert_eq!(direct["controller"], "pso-mpc");
}

#[test]
fn same_seed_same_csv_bytes_other_seed_other_bytes() {
    let csv = |seed: &str, name: &str| {
        let path = temp(name);
        let out = cdcr(&[
            "run",
            "--task",
            "circle",
            "--controller",
            "qpso-mpc",
            "--plant",
            "lab",
            "--seed",
            seed,
            "--csv",
            path.to_str().expect("path"),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        std::fs::read(&path).expect("csv written")
    };
    let a = csv("7", "a.csv");
    let b = csv("7", "b.csv");
    let c = csv("8", "c.csv");
    assert_eq!(a, b, "same seed must give byte-identical CSV");
    assert_ne!(a, c, "another seed must change a swarm run");
    let text = String::from_utf8(a).expect("utf-8");
    assert_eq!(text.lines().count(), 126, "header + 125 steps");
}

#[test]
fn bench_and_table_print_markdown() {
    let out = cdcr(&[
        "table",
        "--plant",
        "ideal",
        "--seeds",
        "1",
        "--controllers",
        "mpc,qpso-mpc",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("| qpso-mpc |") && text.contains("(2.19)"),
        "{text}"
    );
}

#[test]
fn share_then_replay_gives_the_same_metrics_as_run() {
    let args = [
        "--task",
        "spiral",
        "--controller",
        "qpso-mpc",
        "--plant",
        "lab",
        "--seed",
        "11",
    ];
    let direct = json(&cdcr(&[&["run"], &args[..]].concat()));
    let config = stdout(&cdcr(&[&["run", "--print-config"], &args[..]].concat()));
    let path = temp("share.json");
    std::fs::write(&path, config).expect("write");
    let query = cdcr(&["share", "--config", path.to_str().expect("path")]);
    assert!(query.status.success(), "{}", stderr(&query));
    let query = stdout(&query).trim().to_owned();
    assert!(
        query.starts_with("v=3&task=spiral&controller=qpso-mpc&plant=lab&seed=11"),
        "{query}"
    );
    let url = format!("https://cdcr.example/?{query}");
    let replayed = json(&cdcr(&["replay", &url]));
    assert_eq!(direct["digest"], replayed["digest"]);
    assert_bad_input(
        &cdcr(&[
            "replay",
            "https://cdcr.example/?v=1&task=spiral&controller.solver.particles=99999999",
        ]),
        "particles",
    );
    assert_bad_input(&cdcr(&["replay", "v=7"]), "version");
}

/// A link made by cdcr 0.1.0 before presets were versioned (`cdcr share` of `run --task spiral
/// --controller qpso-mpc --plant lab --seed 11 --print-config`), with the digest and mean error
/// that version's `cdcr replay` printed for it. `plant=lab` then meant a servo of 200 rpm at the
/// *motor* and a |θ̇| ≤ 2, |α̇| ≤ 4 box; version 1 keeps that meaning.
#[test]
fn a_link_from_before_the_preset_change_replays_as_it_did() {
    let old = "https://cdcr.example/?v=1&task=spiral&controller=qpso-mpc&plant=lab&seed=11";
    let replayed = json(&cdcr(&["replay", old]));
    assert_eq!(replayed["digest"], "07d384d2dfda80b2", "{replayed}");
    assert_eq!(replayed["mean_error_cm"], 22.575724097061084, "{replayed}");
    // The same query under today's version means today's lab rig: a different run, far better.
    let today = json(&cdcr(&["replay", &old.replace("v=1", "v=3")]));
    assert_ne!(today["digest"], replayed["digest"]);
    assert!(
        today["mean_error_cm"].as_f64().expect("error") < 3.07,
        "{today}"
    );
}

/// A `v=2` link (December 2026, before the solvers' defaults changed) replays with the exact QP
/// by interior point and the swarms' single stream: the digests `tests/golden/digests-v2.txt`
/// of the core records for the same runs.
#[test]
fn a_version_2_link_replays_with_the_solvers_it_was_made_with() {
    let golden = include_str!("../../cdcr-core/tests/golden/digests-v2.txt");
    for (controller, digest) in golden
        .lines()
        .filter(|l| l.starts_with("spiral "))
        .map(|l| {
            let mut parts = l.split_whitespace().skip(1);
            (
                parts.next().expect("controller"),
                parts.next().expect("digest"),
            )
        })
    {
        let link = format!(
            "https://cdcr.example/?v=2&task=spiral&controller={controller}&plant=lab&seed=7"
        );
        let replayed = json(&cdcr(&["replay", &link]));
        assert_eq!(replayed["digest"], digest, "{controller}: {replayed}");
    }
}

#[test]
fn every_plant_flag_lists_every_preset() {
    for command in ["run", "table", "bench", "figure", "sweep"] {
        let help = stdout(&cdcr(&[command, "--help"]));
        let plant = help
            .split("--plant")
            .nth(1)
            .unwrap_or_else(|| panic!("{command} has --plant: {help}"));
        let line: String = plant.lines().take(3).collect::<Vec<_>>().join(" ");
        for preset in cdcr_core::plant::PlantConfig::PRESETS {
            assert!(
                line.contains(preset),
                "`cdcr {command} --help` names {preset} for --plant: {line}"
            );
        }
    }
}

#[test]
fn a_reader_that_stops_early_is_not_a_failure() {
    // `cdcr run … | head -0`: the pipe's reader is gone before cdcr writes (the run takes longer
    // than closing it). Broken pipe is the reader's choice: exit 0, no panic.
    let mut child = Command::new(env!("CARGO_BIN_EXE_cdcr"))
        .args(["run", "--task", "circle", "--controller", "qpso-mpc"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("cdcr runs");
    drop(child.stdout.take());
    let output = child.wait_with_output().expect("cdcr ends");
    assert!(!stderr(&output).contains("panicked"), "{}", stderr(&output));
    assert!(
        output.status.success(),
        "{:?}: {}",
        output.status,
        stderr(&output)
    );
}
