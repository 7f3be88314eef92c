//! The run log's retention (`--keep-runs`, `--max-db-size`): the oldest runs go, with every row
//! of them, in one transaction, at start-up and after each run; never the newest run nor a run
//! in progress. Through the run log's API, the bridge (runs of the simulated rig) and the real
//! binary (start-up pruning, the flags). Prints its figures (`--nocapture`).

#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cdcr_bridge::protocol::Event;
use cdcr_bridge::runlog::{
    self, AutoVacuum, LogEntry, Retention, RunLog, RunLogWriter, SampleRow, list_runs,
};
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use common::TestBridge;
use rusqlite::Connection;
use serde_json::json;

fn sample(run: i64, k: u64) -> SampleRow {
    #[allow(clippy::cast_precision_loss)]
    let t = k as f64 * 0.02;
    // Values that differ from row to row, as a real run's do (so that pages hold what they
    // would).
    #[allow(clippy::cast_precision_loss)]
    let v = t.sin() * 10.0 + run as f64 * 1e-3;
    SampleRow {
        run,
        k,
        t,
        wall: 1.8e9 + t,
        rig_time: t,
        reference: [v, v + 1.0, 20.0 + v, 0.5 * v, 0.25 * v],
        estimate: [v + 0.1, v + 1.1, 20.1 + v, 0.5 * v, 0.26 * v],
        truth: Some([v + 0.2, v + 1.2, 20.2 + v, 0.51 * v, 0.25 * v]),
        control: [0.1 * v, -0.2 * v],
        cables: [v, -v, 2.0 * v, -2.0 * v],
        cable_targets: [v + 0.01, -v, 2.0 * v, -2.0 * v],
        error_cm: 0.7 + 0.01 * v,
        solver_us: 120.0 + v,
        iterations: 7,
        cost: 3.5 + v,
        late_us: 20.0 + v,
        busy_us: 300.0 + v,
        deadline_misses: 0,
    }
}

/// Starts run `id` with `samples` samples and one event, without finishing it.
fn begin(w: &RunLogWriter, samples: u64) -> i64 {
    let id = w.next_run_id();
    w.send(LogEntry::RunStarted {
        id,
        config: "{}".into(),
        rig: "sim".into(),
        task: "circle".into(),
        controller: "mpc".into(),
        period: 0.02,
        steps: samples,
        started_at: 1.8e9,
    });
    w.set_current_run(Some(id));
    for k in 0..samples {
        w.send(LogEntry::Sample(Box::new(sample(id, k))));
    }
    w.event("stop", format!("run {id}"));
    id
}

fn finish(w: &RunLogWriter, id: i64) {
    w.set_current_run(None);
    w.send(LogEntry::RunFinished {
        id,
        ended_at: 1.8e9 + 1.0,
        status: "completed".into(),
        mean_error_cm: 0.7,
    });
}

/// Records `n` whole runs of `samples` samples each; returns their ids.
fn record(w: &RunLogWriter, n: usize, samples: u64) -> Vec<i64> {
    (0..n)
        .map(|_| {
            let id = begin(w, samples);
            finish(w, id);
            id
        })
        .collect()
}

/// Records `n` whole runs like [`record`], each committed before the next is queued (so that
/// the writer's queue, which drops what does not fit, never fills).
fn fill(log: &RunLog, n: usize, samples: u64) -> Vec<i64> {
    let w = log.writer();
    let ids = (0..n)
        .map(|_| {
            let id = record(&w, 1, samples)[0];
            log.prune(Retention::KEEP_ALL).unwrap();
            id
        })
        .collect();
    assert_eq!(w.lost(), 0);
    ids
}

/// Rows of `table` whose `column` is `id`.
fn rows(path: &Path, table: &str, column: &str, id: i64) -> i64 {
    Connection::open(path)
        .unwrap()
        .query_row(
            &format!("SELECT COUNT(*) FROM {table} WHERE {column} = ?1"),
            [id],
            |r| r.get(0),
        )
        .unwrap()
}

fn ids(path: &Path) -> Vec<i64> {
    list_runs(path).unwrap().iter().map(|r| r.id).collect()
}

fn mib(bytes: u64) -> String {
    #[allow(clippy::cast_precision_loss)]
    let m = bytes as f64 / f64::from(1 << 20);
    format!("{m:.2} MiB")
}

/// A run log made before retention existed: no auto-vacuum (only an empty `meta` table, as the
/// bridge makes it, so that `RunLog::open` finds a file that is not new).
fn legacy_file(path: &Path) {
    let conn = Connection::open(path).unwrap();
    conn.execute_batch(
        "PRAGMA auto_vacuum = NONE;
         CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);",
    )
    .unwrap();
}

#[test]
fn keep_runs_keeps_the_newest_with_their_rows() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs.sqlite");
    let log = RunLog::open_with(
        &path,
        Retention {
            keep_runs: Some(3),
            max_bytes: None,
        },
    )
    .unwrap();
    let w = log.writer();
    let all = record(&w, 5, 40);
    assert_eq!(all, [1, 2, 3, 4, 5]);
    drop(w);
    log.close();

    assert_eq!(ids(&path), [5, 4, 3]);
    for run in list_runs(&path).unwrap() {
        assert_eq!((run.samples, run.status.as_str()), (40, "completed"));
        assert_eq!(rows(&path, "events", "run", run.id), 1);
        let csv = runlog::export_csv(&path, run.id).unwrap().unwrap();
        assert_eq!(csv.lines().count(), 41);
    }
    for gone in [1, 2] {
        assert_eq!(rows(&path, "samples", "run", gone), 0);
        assert_eq!(rows(&path, "events", "run", gone), 0);
        assert_eq!(rows(&path, "runs", "id", gone), 0);
        assert_eq!(runlog::run_detail(&path, gone).unwrap(), None);
        assert_eq!(runlog::export_csv(&path, gone).unwrap(), None);
    }
    // Reopened, the ids go on (the newest is never deleted, so none is reused).
    let log = RunLog::open(&path).unwrap();
    assert_eq!(log.writer().next_run_id(), 6);
}

#[test]
fn a_run_in_progress_is_never_deleted_even_the_oldest() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs.sqlite");
    let keep = |n| Retention {
        keep_runs: Some(n),
        max_bytes: None,
    };
    let log = RunLog::open_with(&path, keep(2)).unwrap();
    let w = log.writer();
    // Run 1 stays open (its status `running`) while 2…5 run and end, each end pruning.
    let open = begin(&w, 30);
    assert_eq!(open, 1);
    record(&w, 4, 30);
    let report = log.prune(keep(2)).unwrap();
    assert!(report.deleted.is_empty(), "{report:?}");
    assert_eq!(ids(&path), [5, 1]);
    assert_eq!(rows(&path, "samples", "run", 1), 30);
    assert_eq!(list_runs(&path).unwrap()[1].status, "running");

    // It is also the one in progress for the writer: keep 1 still keeps it and the newest.
    w.set_current_run(Some(open));
    let report = log.prune(keep(1)).unwrap();
    assert!(report.deleted.is_empty(), "{report:?}");
    // A size nothing fits in: the run in progress and the newest stay, with a warning.
    let report = log
        .prune(Retention {
            keep_runs: None,
            max_bytes: Some(1),
        })
        .unwrap();
    assert!(report.over_limit && report.deleted.is_empty(), "{report:?}");
    assert_eq!(ids(&path), [5, 1]);
    assert_eq!(rows(&path, "samples", "run", 1), 30);
    drop(w);
    log.close();

    // A new bridge finds it interrupted: now an old finished run, it goes.
    let log = RunLog::open_with(&path, keep(1)).unwrap();
    drop(log);
    assert_eq!(ids(&path), [5]);
    assert_eq!(rows(&path, "samples", "run", 1), 0);
}

#[test]
fn max_db_size_keeps_the_newest_runs_under_the_limit() {
    for legacy in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.sqlite");
        if legacy {
            legacy_file(&path);
        }
        let log = RunLog::open(&path).unwrap();
        let made = Instant::now();
        fill(&log, 20, 3000);
        let made = made.elapsed();
        let before = runlog::storage(&path).unwrap();
        let mode = if legacy {
            AutoVacuum::None
        } else {
            AutoVacuum::Incremental
        };
        assert_eq!(before.auto_vacuum, mode);
        let limit = before.used_bytes() / 3;
        let report = log
            .prune(Retention {
                keep_runs: None,
                max_bytes: Some(limit),
            })
            .unwrap();
        let after = runlog::storage(&path).unwrap();
        eprintln!(
            "max-db-size ({mode:?}): 20 runs × 3000 samples written in {made:.2?}; used {} \
             (file {} + WAL {}); limit {}: pruned {} runs in {:.1?}, used {} (file {} + WAL {})",
            mib(before.used_bytes()),
            mib(before.file_bytes),
            mib(before.wal_bytes),
            mib(limit),
            report.deleted.len(),
            report.elapsed,
            mib(after.used_bytes()),
            mib(after.file_bytes),
            mib(after.wal_bytes),
        );
        assert!(after.used_bytes() <= limit, "{after:?} over {limit}");
        assert!(!report.over_limit);
        assert_eq!(report.used_after, after.used_bytes());
        // The deletions' write-ahead log is checkpointed away (no reader was in the way).
        assert_eq!(after.wal_bytes, 0);
        assert_eq!(report.disk_after, after.file_bytes);
        // The newest survive, and only the oldest went: a third of the data stays, so about a
        // third of the runs (whole runs, so one less at most).
        let left = ids(&path);
        let kept = i64::try_from(left.len()).unwrap();
        assert_eq!(left, (21 - kept..=20).rev().collect::<Vec<_>>());
        assert!((5..=7).contains(&kept), "{left:?}");
        assert_eq!(report.deleted, (1..=20 - kept).collect::<Vec<_>>());
        for run in list_runs(&path).unwrap() {
            assert_eq!(run.samples, 3000);
        }
        if legacy {
            // The file keeps its length (its pages are free, for the next runs) …
            assert_eq!(after.file_bytes, before.file_bytes);
            assert!(after.free_pages > 0);
        } else {
            // … while a file this bridge made shrinks to about the limit.
            assert!(after.free_pages == 0, "{after:?}");
            assert!(
                after.file_bytes <= limit + (64 << 10),
                "{} > {}",
                after.file_bytes,
                limit
            );
        }
        // More runs: pruned after each, the used size stays under the limit and the file grows
        // no further than one run past it (the free pages are reused first).
        drop(log);
        let log = RunLog::open_with(
            &path,
            Retention {
                keep_runs: None,
                max_bytes: Some(limit),
            },
        )
        .unwrap();
        fill(&log, 10, 3000);
        log.close();
        let last = runlog::storage(&path).unwrap();
        eprintln!(
            "  10 more runs, pruned after each: used {}, file {} + WAL {}, runs {:?}",
            mib(last.used_bytes()),
            mib(last.file_bytes),
            mib(last.wal_bytes),
            ids(&path)
        );
        assert!(last.used_bytes() <= limit);
        assert_eq!(ids(&path).first(), Some(&30));
        assert!(last.file_bytes <= before.file_bytes.max(limit + limit / 2));
    }
}

#[test]
fn pruning_many_runs_takes_one_transaction_and_little_time() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs.sqlite");
    let log = RunLog::open(&path).unwrap();
    fill(&log, 200, 500);
    let before = runlog::storage(&path).unwrap();
    // A reader meanwhile sees all 200 runs or the 10 left, nothing between.
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = {
        let (path, done) = (path.clone(), Arc::clone(&done));
        std::thread::spawn(move || {
            let conn = Connection::open(&path).unwrap();
            let mut seen = std::collections::BTreeSet::new();
            while !done.load(std::sync::atomic::Ordering::Acquire) {
                let n: i64 = conn
                    .query_row("SELECT COUNT(*) FROM runs", [], |r| r.get(0))
                    .unwrap();
                let samples: i64 = conn
                    .query_row("SELECT COUNT(*) FROM samples", [], |r| r.get(0))
                    .unwrap();
                seen.insert((n, samples));
                std::thread::sleep(Duration::from_millis(1));
            }
            seen
        })
    };
    let report = log
        .prune(Retention {
            keep_runs: Some(10),
            max_bytes: None,
        })
        .unwrap();
    std::thread::sleep(Duration::from_millis(20));
    done.store(true, std::sync::atomic::Ordering::Release);
    let seen = reader.join().unwrap();
    assert!(
        seen.iter()
            .all(|s| *s == (200, 200 * 500) || *s == (10, 10 * 500)),
        "{seen:?}"
    );
    let after = runlog::storage(&path).unwrap();
    eprintln!(
        "keep-runs 10 of 200 runs × 500 samples: {} runs ({} samples) pruned in {:.1?}; used {} → \
         {}, on disk {} → {} (file {} + WAL {}); the reader \
         saw (runs, samples) {seen:?}",
        report.deleted.len(),
        report.samples_deleted,
        report.elapsed,
        mib(report.used_before),
        mib(report.used_after),
        mib(before.file_bytes + before.wal_bytes),
        mib(after.file_bytes + after.wal_bytes),
        mib(after.file_bytes),
        mib(after.wal_bytes),
    );
    // The reader gone, the next runs' commits checkpoint and cut the log back.
    fill(&log, 2, 100);
    let later = runlog::storage(&path).unwrap();
    eprintln!(
        "  after 2 more runs: file {} + WAL {}",
        mib(later.file_bytes),
        mib(later.wal_bytes)
    );
    assert!(later.wal_bytes <= 8 << 20, "{later:?}");
    assert!(later.file_bytes < before.file_bytes / 4, "{later:?}");
    assert_eq!(report.deleted, (1..=190).collect::<Vec<_>>());
    assert_eq!(report.samples_deleted, 190 * 500);
    assert_eq!(ids(&path)[2..], (191..=200).rev().collect::<Vec<_>>());
    assert!(report.elapsed < Duration::from_secs(10), "{report:?}");
}

/// The real binary with `args` on the run log in `dir`, its stderr (the log) collected.
struct Binary {
    child: Child,
    addr: String,
    log: Arc<Mutex<Vec<String>>>,
}

impl Binary {
    fn start(dir: &Path, args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_cdcr-bridge"))
            .args(["--bind", "127.0.0.1:0", "--web-dir"])
            .arg(dir.join("no-page"))
            .arg("--db")
            .arg(dir.join("runs.sqlite"))
            .args(args)
            .env("CDCR_BRIDGE_TOKEN", common::TOKEN)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&log);
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        std::thread::spawn(move || for _ in stdout.lines() {});
        let addr = line
            .split("http://")
            .nth(1)
            .and_then(|rest| rest.split('/').next())
            .unwrap_or_else(|| panic!("no address in {line:?}; log {:?}", log.lock().unwrap()))
            .to_owned();
        Self { child, addr, log }
    }
}

impl Drop for Binary {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[tokio::test]
async fn the_binary_prunes_an_existing_log_at_start_up() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs.sqlite");
    let log = RunLog::open(&path).unwrap();
    let w = log.writer();
    record(&w, 5, 200);
    drop(w);
    log.close();
    let before = runlog::storage(&path).unwrap();

    let started = Instant::now();
    let bridge = Binary::start(dir.path(), &["--keep-runs", "2", "--max-db-size", "64M"]);
    let up = started.elapsed();
    let addr: std::net::SocketAddr = bridge.addr.parse().unwrap();
    let (code, body) = common::http_get(addr, "/runs").await;
    assert_eq!(code, 200);
    let listed: Vec<runlog::RunSummary> = serde_json::from_str(&body).unwrap();
    assert_eq!(listed.iter().map(|r| r.id).collect::<Vec<_>>(), [5, 4]);
    for kind in ["json", "csv", "mcap"] {
        for gone in 1..=3 {
            let reply = common::http_request(addr, &format!("/runs/{gone}.{kind}"), &[]).await;
            assert_eq!(reply.status, 404, "/runs/{gone}.{kind}");
        }
        let reply = common::http_request(addr, &format!("/runs/5.{kind}"), &[]).await;
        assert_eq!(reply.status, 200, "/runs/5.{kind}");
    }
    let after = runlog::storage(&path).unwrap();
    let log = bridge.log.lock().unwrap().clone();
    let pruned = log
        .iter()
        .find(|l| l.contains("pruned 3 runs (1-3, 600 samples)"))
        .unwrap_or_else(|| panic!("no pruning logged: {log:#?}"));
    eprintln!(
        "start-up: bridge serving {up:.1?} after its start; used {} → {}; logged: {pruned}",
        mib(before.used_bytes()),
        mib(after.used_bytes()),
    );
    assert!(pruned.contains("INFO"), "{pruned}");
}

#[test]
fn the_binary_refuses_a_size_that_is_not_one() {
    for (bad, says) in [
        ("2X", "unknown unit"),
        ("1.5G", "is not a size"),
        ("0", "must be positive"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_cdcr-bridge"))
            .args(["--max-db-size", bad])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad}: {stderr}");
        assert!(
            stderr.contains("--max-db-size") && stderr.contains(says),
            "{bad}: {stderr}"
        );
    }
    assert_eq!(runlog::parse_size("2G"), Ok(2 << 30));
    assert_eq!(runlog::parse_size("2GB"), Ok(2_000_000_000));
}

/// The bridge itself: runs of the simulated rig, pruned as each ends.
#[tokio::test]
async fn the_bridge_prunes_after_each_run() {
    let bridge = TestBridge::start_with(|c| {
        c.retention = Retention {
            keep_runs: Some(2),
            max_bytes: None,
        };
    })
    .await;
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let mut config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("mpc").unwrap(),
        PlantConfig::lab(),
        1,
    );
    config.duration = 0.3;
    let mut runs = Vec::new();
    for _ in 0..3 {
        let id = operator
            .expect_ack(json!({"type": "start_experiment", "config": config}))
            .await
            .expect("a run id");
        let ended = operator
            .event(Duration::from_secs(10), |e| match e {
                Event::RunFinished { run, status, .. } if *run == id => Some(status.clone()),
                _ => None,
            })
            .await;
        assert_eq!(ended.as_deref(), Some("completed"));
        runs.push(id);
    }
    // The last run's end is committed at once, and pruned right after.
    let until = Instant::now() + Duration::from_secs(5);
    let listed = loop {
        let (code, body) = bridge.get("/runs").await;
        assert_eq!(code, 200);
        let listed: Vec<runlog::RunSummary> = serde_json::from_str(&body).unwrap();
        if listed.len() <= 2 || Instant::now() > until {
            break listed;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(
        listed.iter().map(|r| r.id).collect::<Vec<_>>(),
        [runs[2], runs[1]]
    );
    assert!(
        listed
            .iter()
            .all(|r| r.samples == 6 && r.status == "completed")
    );
    let (code, _) = bridge.get(&format!("/runs/{}.json", runs[0])).await;
    assert_eq!(code, 404);
    let (code, _) = bridge.get(&format!("/runs/{}.csv", runs[1])).await;
    assert_eq!(code, 200);
}
