//! `cdcr sweep`, its shards and `merge`, and `--set` on `run`, `table` and `sweep`, end to end.
//! Every run is half a second of the circle (10 steps), so the whole file takes seconds.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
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

fn succeeds(output: &Output) -> String {
    assert!(output.status.success(), "failed: {}", stderr(output));
    stdout(output)
}

/// Exit code 2 and a one-line message that names every one of `needles`.
fn assert_bad_input(output: &Output, needles: &[&str]) {
    assert_eq!(output.status.code(), Some(2), "stderr: {}", stderr(output));
    let message = stderr(output);
    assert_eq!(message.trim_end().lines().count(), 1, "{message}");
    for needle in needles {
        assert!(
            message.contains(needle),
            "message {message:?} should name {needle:?}"
        );
    }
}

/// A fresh directory for one test.
fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cdcr-sweep-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).expect("file written")
}

/// 2 controllers × 2 control horizons × 2 seeds on the lab plant, half a second each.
const GRID: [&str; 10] = [
    "--axis",
    "controller=qpso-mpc,pso-mpc",
    "--axis",
    "md=1,2",
    "--axis",
    "seeds=2",
    "--set",
    "duration=0.5",
    "--plant",
    "lab",
];

fn sweep(out: &Path, extra: &[&str]) -> Output {
    cdcr(&[&["sweep"], &GRID[..], &["--out", path(out)], extra].concat())
}

#[test]
fn a_small_grid_writes_a_row_per_run_and_a_row_per_cell() {
    let out = temp("grid");
    let printed = succeeds(&sweep(&out, &["--metrics", "mean_error_cm,max_error_cm"]));

    let csv = read(&out, "runs.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert_eq!(header[..5], ["run", "cell", "controller", "md", "seed"]);
    for column in ["mean_error_cm", "max_error_cm", "steps", "digest", "error"] {
        assert!(header.contains(&column), "{column} in {header:?}");
    }
    assert!(!csv.contains("solver_time"), "timings stay out of runs.csv");
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 8);
    let combos: BTreeSet<(&str, &str, &str)> = rows.iter().map(|r| (r[2], r[3], r[4])).collect();
    let mut want = BTreeSet::new();
    for c in ["qpso-mpc", "pso-mpc"] {
        for md in ["1", "2"] {
            for seed in ["0", "1"] {
                want.insert((c, md, seed));
            }
        }
    }
    assert_eq!(combos, want);
    let steps = header.iter().position(|h| *h == "steps").expect("steps");
    assert!(
        rows.iter().all(|r| r[steps] == "10"),
        "duration=0.5 at 0.05 s"
    );
    // The seed changes a swarm run on the lab plant; the metric `controller` keeps its column.
    assert_ne!(rows[0], rows[1]);
    assert!(header.contains(&"metric.controller"));

    let json: serde_json::Value = serde_json::from_str(&read(&out, "runs.json")).expect("JSON");
    assert_eq!(json["runs"].as_array().expect("runs").len(), 8);
    assert_eq!(json["grid"]["runs"], 8);
    assert_eq!(json["runs"][2]["axes"]["md"], 2);
    assert!(json["runs"][0]["metrics"]["mean_error_cm"].is_f64());

    let summary = read(&out, "summary.md");
    assert_eq!(
        printed.trim_end(),
        summary.trim_end(),
        "the table is printed too"
    );
    assert!(
        summary.contains("| controller | md | runs | mean_error_cm | max_error_cm |"),
        "{summary}"
    );
    let cells: Vec<&str> = summary.lines().filter(|l| l.contains("-mpc |")).collect();
    assert_eq!(cells.len(), 4, "{summary}");
    assert!(
        cells
            .iter()
            .all(|c| c.contains(" | 2 | ") && c.contains(" ± "))
    );

    let timing = read(&out, "timing.csv");
    assert!(
        timing.starts_with("run,wall_time_s,solver_time"),
        "{timing}"
    );
    assert_eq!(timing.lines().count(), 9);
}

#[test]
fn shards_merge_into_the_bytes_of_the_unsharded_run() {
    let dir = temp("shards");
    let (full, again) = (dir.join("full"), dir.join("again"));
    succeeds(&sweep(&full, &["--threads", "2"]));
    succeeds(&sweep(&again, &["--threads", "1"]));
    let shards: Vec<PathBuf> = (1..=3).map(|i| dir.join(format!("shard{i}"))).collect();
    for (i, shard) in shards.iter().enumerate() {
        let slice = format!("{}/3", i + 1);
        let printed = succeeds(&sweep(shard, &["--shard", &slice]));
        assert!(printed.contains(&format!("Shard {slice}")), "{printed}");
        let rows = read(shard, "runs.csv").lines().count() - 1;
        assert!(rows == 2 || rows == 3, "8 runs over 3 shards: {rows}");
    }
    let merged = dir.join("merged");
    succeeds(&cdcr(&[
        "sweep",
        "merge",
        path(&shards[2]),
        path(&shards[0]),
        path(&shards[1]),
        "--out",
        path(&merged),
    ]));
    for name in ["runs.csv", "runs.json", "summary.md"] {
        let bytes = std::fs::read(full.join(name)).expect("full");
        assert_eq!(
            bytes,
            std::fs::read(again.join(name)).expect("again"),
            "{name}"
        );
        assert_eq!(
            bytes,
            std::fs::read(merged.join(name)).expect("merged"),
            "{name}"
        );
    }
    let runs = |dir: &Path| -> Vec<String> {
        read(dir, "timing.csv")
            .lines()
            .map(|l| l.split(',').next().unwrap_or_default().to_owned())
            .collect()
    };
    assert_eq!(runs(&full), runs(&merged), "timing rows in run order");

    let partial = dir.join("partial");
    assert_bad_input(
        &cdcr(&[
            "sweep",
            "merge",
            path(&shards[0]),
            path(&shards[1]),
            "--out",
            path(&partial),
        ]),
        &["missing"],
    );
    assert_bad_input(
        &cdcr(&[
            "sweep",
            "merge",
            path(&shards[0]),
            path(&shards[0]),
            "--out",
            path(&partial),
        ]),
        &["two of the directories"],
    );
}

#[test]
fn set_on_run_changes_the_printed_config() {
    let printed = succeeds(&cdcr(&[
        "run",
        "--print-config",
        "--set",
        "period=0.02",
        "--set",
        "controller.horizon.control=2",
        "--set",
        "plant.servo.time_constant=0.05",
        "--set",
        "particles=20",
        "--set",
        "controller.weights.state.3=5",
    ]));
    let config: serde_json::Value = serde_json::from_str(&printed).expect("config JSON");
    assert_eq!(config["period"], 0.02);
    assert_eq!(config["controller"]["horizon"]["control"], 2);
    assert_eq!(config["plant"]["servo"]["time_constant"], 0.05);
    assert_eq!(config["controller"]["solver"]["particles"], 20);
    assert_eq!(config["controller"]["weights"]["state"][3], 5.0);

    let named = succeeds(&cdcr(&[
        "run",
        "--print-config",
        "--set",
        "task=spiral",
        "--set",
        "controller=qpso-nmpc",
        "--set",
        "budget=7x9",
    ]));
    let config: serde_json::Value = serde_json::from_str(&named).expect("config JSON");
    assert_eq!(config["task"]["kind"], "spiral");
    assert_eq!(config["period"], 0.01, "the task's paper period");
    assert_eq!(config["controller"]["kind"], "nonlinear");
    assert_eq!(config["controller"]["qpso"]["particles"], 7);
    assert_eq!(config["controller"]["qpso"]["iterations"], 9);

    let metrics = succeeds(&cdcr(&["run", "--set", "duration=0.5"]));
    assert!(metrics.contains("\"steps\": 10"), "{metrics}");

    assert_bad_input(
        &cdcr(&["run", "--set", "controller.horizon.contrl=2"]),
        &[
            "controller.horizon.contrl",
            "nearest",
            "controller.horizon.control",
        ],
    );
    assert_bad_input(&cdcr(&["run", "--set", "perod=0.02"]), &["perod", "period"]);
    assert_bad_input(&cdcr(&["run", "--set", "period=-1"]), &["period=-1"]);
    assert_bad_input(&cdcr(&["run", "--set", "period=fast"]), &["period=fast"]);
    assert_bad_input(&cdcr(&["run", "--set", "md=30"]), &["md=30", "Md = 30"]);
    assert_bad_input(
        &cdcr(&["run", "--controller", "mpc", "--set", "particles=5"]),
        &["particles", "no swarm"],
    );
    assert_bad_input(&cdcr(&["run", "--set", "period"]), &["PATH=VALUE"]);
}

#[test]
fn set_on_table_applies_to_every_configuration() {
    let out = succeeds(&cdcr(&[
        "table",
        "--plant",
        "ideal",
        "--seeds",
        "1",
        "--controllers",
        "mpc,qpso-mpc",
        "--set",
        "duration=0.3",
        "--set",
        "particles=5",
    ]));
    assert!(
        out.contains("Overridden for every run: `duration=0.3`, `particles=5`"),
        "{out}"
    );
    assert!(out.contains("| qpso-mpc |"), "{out}");
    assert_bad_input(
        &cdcr(&["table", "--seeds", "1", "--set", "plant.sevro.backlash=0"]),
        &["plant.sevro.backlash", "plant.cable.backlash"],
    );
}

#[test]
fn bad_sweeps_exit_2_before_running() {
    let out = temp("bad");
    let run = |extra: &[&str]| {
        cdcr(
            &[
                &["sweep", "--set", "duration=0.2", "--out", path(&out)],
                extra,
            ]
            .concat(),
        )
    };
    assert_bad_input(
        &run(&["--axis", "controller.horizon.contrl=1,2"]),
        &["controller.horizon.contrl", "controller.horizon.control"],
    );
    assert_bad_input(&run(&["--axis", "md=1,30"]), &["md=30", "run 1"]);
    assert_bad_input(&run(&["--axis", "controller=mpc,lqr"]), &["lqr"]);
    assert_bad_input(&run(&["--axis", "md=1", "--set", "md=2"]), &["md"]);
    assert_bad_input(&run(&["--shard", "4/3"]), &["--shard"]);
    assert_bad_input(
        &run(&["--metrics", "accuracy"]),
        &["accuracy", "mean_error_cm"],
    );
    assert_bad_input(
        &run(&["--metrics", "solver_time_median_us"]),
        &["timing.csv"],
    );
    assert_bad_input(
        &run(&["--controller", "mpc", "--axis", "particles=5,10"]),
        &["particles", "swarm"],
    );
    assert!(
        !out.join("runs.csv").exists(),
        "nothing is written for bad input"
    );
}
