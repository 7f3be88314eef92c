//! The run log: every run, its samples at the control rate and the bridge's events, in one
//! SQLite database (bundled SQLite, WAL journal).
//!
//! Writes go through a queue to one writer thread, which groups them into transactions and
//! commits at least every [`COMMIT_INTERVAL`], so the control loop never waits for the disk and
//! a `kill -9` loses at most the last interval's samples (WAL with `synchronous=NORMAL`: a
//! committed transaction survives the process dying; a power cut may lose the last commits).
//! Readers ([`list_runs`], [`export_csv`]) open their own connections, which WAL lets read
//! while the writer writes.
//!
//! A [`Retention`] (`--keep-runs`, `--max-db-size`) bounds the log: at start-up and after each
//! run ends the writer deletes the oldest runs with their samples and events, in one
//! transaction, never the newest run nor a run in progress ([`RunLog::prune`]).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use rusqlite::{Connection, OpenFlags, params};
use serde::{Deserialize, Serialize};

/// Longest time a written sample waits for its commit.
pub const COMMIT_INTERVAL: Duration = Duration::from_millis(200);

/// Entries the writer's queue holds; past that, samples are counted as lost (the disk is
/// stalled far beyond anything a commit needs).
pub const QUEUE_CAPACITY: usize = 1 << 16;

/// How long a connection waits for a lock another holds.
const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

/// The schema's version, in `meta`.
pub const SCHEMA_VERSION: u32 = 1;

/// The sample columns, in table and CSV order, with their units.
pub const SAMPLE_COLUMNS: [&str; 36] = [
    "k",
    "t_s",
    "wall_s",
    "rig_time_s",
    "ref_x_cm",
    "ref_y_cm",
    "ref_z_cm",
    "ref_theta_rad",
    "ref_alpha_rad",
    "est_x_cm",
    "est_y_cm",
    "est_z_cm",
    "est_theta_rad",
    "est_alpha_rad",
    "true_x_cm",
    "true_y_cm",
    "true_z_cm",
    "true_theta_rad",
    "true_alpha_rad",
    "theta_dot_rad_s",
    "alpha_dot_rad_s",
    "dl1_cm",
    "dl2_cm",
    "dl3_cm",
    "dl4_cm",
    "target1_cm",
    "target2_cm",
    "target3_cm",
    "target4_cm",
    "error_cm",
    "solver_us",
    "iterations",
    "cost",
    "late_us",
    "busy_us",
    "deadline_misses",
];

/// A run-log failure.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunLogError {
    /// SQLite refused.
    #[error("run log {path}: {source}")]
    Sqlite {
        /// The database file.
        path: PathBuf,
        /// SQLite's error.
        source: rusqlite::Error,
    },
    /// A database written by a newer bridge.
    #[error("run log {path} has schema version {found}; this bridge reads {expected}")]
    Schema {
        /// The database file.
        path: PathBuf,
        /// Its version.
        found: u32,
        /// This build's.
        expected: u32,
    },
    /// The writer thread could not be started.
    #[error("run log writer thread: {0}")]
    Thread(std::io::Error),
    /// The writer thread has stopped (a request it should have answered was not).
    #[error("run log {0}: the writer has stopped")]
    Stopped(PathBuf),
}

/// One control step of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleRow {
    /// The run.
    pub run: i64,
    /// Step index from 0.
    pub k: u64,
    /// Run time `k·T`, s.
    pub t: f64,
    /// Wall-clock time of the tick, Unix s.
    pub wall: f64,
    /// Rig time, s.
    pub rig_time: f64,
    /// Reference `s_d(k)`, cm and rad.
    pub reference: [f64; 5],
    /// The estimate given to the controller, cm and rad.
    pub estimate: [f64; 5],
    /// The true state on a simulated rig.
    pub truth: Option<[f64; 5]>,
    /// The control applied, rad/s.
    pub control: [f64; 2],
    /// Cable length changes from the encoders, cm.
    pub cables: [f64; 4],
    /// Cable targets, cm.
    pub cable_targets: [f64; 4],
    /// Tracking error, cm.
    pub error_cm: f64,
    /// Controller step time, µs.
    pub solver_us: f64,
    /// Optimiser iterations.
    pub iterations: u32,
    /// Optimiser cost.
    pub cost: f64,
    /// Tick lateness, µs.
    pub late_us: f64,
    /// Tick work time, µs.
    pub busy_us: f64,
    /// The loop's deadline misses so far.
    pub deadline_misses: u64,
}

/// What the writer records.
#[derive(Clone, Debug, PartialEq)]
pub enum LogEntry {
    /// A run began.
    RunStarted {
        /// Its id (from [`RunLogWriter::next_run_id`]).
        id: i64,
        /// The configuration as JSON.
        config: String,
        /// The rig kind.
        rig: String,
        /// Task name.
        task: String,
        /// Controller name.
        controller: String,
        /// Control period, s.
        period: f64,
        /// Steps planned.
        steps: u64,
        /// Unix s.
        started_at: f64,
    },
    /// One step.
    Sample(Box<SampleRow>),
    /// A run ended.
    RunFinished {
        /// Its id.
        id: i64,
        /// Unix s.
        ended_at: f64,
        /// `completed`, `stopped`, `estopped`, `fault`, `aborted`.
        status: String,
        /// Mean tracking error, cm.
        mean_error_cm: f64,
    },
    /// Who did what to the rig: a lease change, a command that moved the rig or was refused.
    Audit(AuditRow),
    /// Something happened (e-stop, fault, lease change, stop).
    Event {
        /// The run it happened in.
        run: Option<i64>,
        /// Unix s.
        at: f64,
        /// Kind, e.g. `estop`, `fault`, `lease`.
        kind: String,
        /// Detail.
        detail: String,
    },
}

/// One row of the audit trail (`GET /audit`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AuditRow {
    /// Unix s.
    pub at: f64,
    /// The client (`None` for the bridge itself, e.g. a heartbeat timeout).
    pub client: Option<u64>,
    /// The client's address and port.
    pub peer: String,
    /// `acquire_lease`, `release_lease`, `start_experiment`, `jog`, `stop`, `estop`,
    /// `reset_estop`, `lease_lost`, …
    pub action: String,
    /// `ok`, or the refusal's error code (`bad_token`, `not_operator`, `token_locked`, …).
    pub outcome: String,
    /// What else matters: the task and controller of an experiment, a jog's target, the
    /// refusal's reason. Never a token.
    pub detail: String,
}

/// Unix time now, s.
#[must_use]
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The sending side of the log: cheap to clone, never blocks.
#[derive(Clone, Debug)]
pub struct RunLogWriter {
    tx: SyncSender<Message>,
    next_id: Arc<AtomicI64>,
    current_run: Arc<AtomicI64>,
    lost: Arc<AtomicU64>,
}

impl RunLogWriter {
    /// A fresh run id.
    #[must_use]
    pub fn next_run_id(&self) -> i64 {
        self.next_id.fetch_add(1, Ordering::Relaxed)
    }

    /// Marks `run` as the one in progress (events without a run are attached to it).
    pub fn set_current_run(&self, run: Option<i64>) {
        self.current_run.store(run.unwrap_or(0), Ordering::Relaxed);
    }

    /// The run in progress.
    #[must_use]
    pub fn current_run(&self) -> Option<i64> {
        Some(self.current_run.load(Ordering::Relaxed)).filter(|&r| r > 0)
    }

    /// Queues an entry; counts it as lost if the queue is full or the writer has stopped.
    pub fn send(&self, entry: LogEntry) {
        match self.tx.try_send(Message::Entry(entry)) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.lost.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Records a row of the audit trail.
    pub fn audit(&self, row: AuditRow) {
        self.send(LogEntry::Audit(row));
    }

    /// Records an event in the current run.
    pub fn event(&self, kind: &str, detail: impl Into<String>) {
        self.send(LogEntry::Event {
            run: self.current_run(),
            at: unix_now(),
            kind: kind.to_owned(),
            detail: detail.into(),
        });
    }

    /// Entries that could not be queued.
    #[must_use]
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }
}

/// What the writer thread receives.
#[derive(Debug)]
enum Message {
    Entry(LogEntry),
    /// Commit, prune with this retention, answer.
    Prune(Retention, SyncSender<rusqlite::Result<PruneReport>>),
    /// Commit and end, whoever still holds a writer.
    Close,
}

/// The open run log: its writer thread and its path.
#[derive(Debug)]
pub struct RunLog {
    path: PathBuf,
    retention: Retention,
    writer: RunLogWriter,
    thread: Option<JoinHandle<()>>,
}

fn sqlite(path: &Path) -> impl Fn(rusqlite::Error) -> RunLogError + '_ {
    move |source| RunLogError::Sqlite {
        path: path.to_owned(),
        source,
    }
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs(
    id INTEGER PRIMARY KEY,
    config TEXT NOT NULL,
    rig TEXT NOT NULL,
    task TEXT NOT NULL,
    controller TEXT NOT NULL,
    period REAL NOT NULL,
    steps INTEGER NOT NULL,
    started_at REAL NOT NULL,
    ended_at REAL,
    status TEXT NOT NULL,
    mean_error_cm REAL
);
CREATE TABLE IF NOT EXISTS events(
    id INTEGER PRIMARY KEY,
    run INTEGER,
    at REAL NOT NULL,
    kind TEXT NOT NULL,
    detail TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS audit(
    id INTEGER PRIMARY KEY,
    at REAL NOT NULL,
    client INTEGER,
    peer TEXT NOT NULL,
    action TEXT NOT NULL,
    outcome TEXT NOT NULL,
    detail TEXT NOT NULL
);
";

fn samples_table() -> String {
    let mut sql = String::from("CREATE TABLE IF NOT EXISTS samples(run INTEGER NOT NULL");
    for c in SAMPLE_COLUMNS {
        let kind = match c {
            "k" | "iterations" | "deadline_misses" => "INTEGER NOT NULL",
            c if c.starts_with("true_") => "REAL",
            _ => "REAL NOT NULL",
        };
        let _ = write!(sql, ", {c} {kind}");
    }
    sql.push_str(", PRIMARY KEY(run, k)) WITHOUT ROWID;");
    sql
}

fn insert_sample_sql() -> String {
    format!(
        "INSERT OR REPLACE INTO samples(run, {}) VALUES (?{})",
        SAMPLE_COLUMNS.join(", "),
        ", ?".repeat(SAMPLE_COLUMNS.len())
    )
}

impl RunLog {
    /// Opens (creating if needed) the database at `path`, marks runs a previous bridge left
    /// `running` as `interrupted`, and starts the writer thread; keeps every run.
    ///
    /// # Errors
    /// [`RunLogError`] if the file cannot be opened or has a newer schema.
    pub fn open(path: &Path) -> Result<Self, RunLogError> {
        Self::open_with(path, Retention::KEEP_ALL)
    }

    /// [`open`](Self::open), then prunes the log to `retention` (logging what it deleted),
    /// and again after each run ends.
    ///
    /// # Errors
    /// [`RunLogError`] if the file cannot be opened, has a newer schema or cannot be pruned.
    pub fn open_with(path: &Path, retention: Retention) -> Result<Self, RunLogError> {
        let err = sqlite(path);
        let conn = Connection::open(path).map_err(&err)?;
        // A new file is made with incremental auto-vacuum, so that pruning can give the space
        // back to the file system; an existing file keeps its mode (only a VACUUM changes it).
        let pages: i64 = conn
            .query_row("PRAGMA page_count", [], |r| r.get(0))
            .map_err(&err)?;
        if pages == 0 {
            conn.pragma_update(None, "auto_vacuum", "INCREMENTAL")
                .map_err(&err)?;
        }
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(&err)?;
        // After a checkpoint, a WAL file grown past this (by a large prune) is cut back to it.
        conn.pragma_update(None, "journal_size_limit", WAL_SIZE_LIMIT)
            .map_err(&err)?;
        conn.pragma_update(None, "synchronous", "NORMAL")
            .map_err(&err)?;
        conn.busy_timeout(BUSY_TIMEOUT).map_err(&err)?;
        conn.execute_batch(SCHEMA).map_err(&err)?;
        conn.execute_batch(&samples_table()).map_err(&err)?;
        let found: Option<String> = conn
            .query_row(
                "SELECT value FROM meta WHERE key = 'schema_version'",
                [],
                |r| r.get(0),
            )
            .map_or_else(
                |e| match e {
                    rusqlite::Error::QueryReturnedNoRows => Ok(None),
                    e => Err(e),
                },
                |v| Ok(Some(v)),
            )
            .map_err(&err)?;
        match found.map(|v| v.parse::<u32>()) {
            None => {
                conn.execute(
                    "INSERT INTO meta(key, value) VALUES ('schema_version', ?1)",
                    [SCHEMA_VERSION.to_string()],
                )
                .map_err(&err)?;
            }
            Some(Ok(SCHEMA_VERSION)) => {}
            Some(Ok(found)) => {
                return Err(RunLogError::Schema {
                    path: path.to_owned(),
                    found,
                    expected: SCHEMA_VERSION,
                });
            }
            Some(Err(_)) => {
                return Err(RunLogError::Schema {
                    path: path.to_owned(),
                    found: 0,
                    expected: SCHEMA_VERSION,
                });
            }
        }
        conn.execute(
            "UPDATE runs SET status = 'interrupted',
                 ended_at = (SELECT MAX(wall_s) FROM samples WHERE samples.run = runs.id)
             WHERE status = 'running'",
            [],
        )
        .map_err(&err)?;
        let max_id: i64 = conn
            .query_row("SELECT COALESCE(MAX(id), 0) FROM runs", [], |r| r.get(0))
            .map_err(&err)?;
        let report = prune(&conn, path, retention, None).map_err(&err)?;
        log_prune(path, retention, &report);
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE_CAPACITY);
        let writer = RunLogWriter {
            tx,
            next_id: Arc::new(AtomicI64::new(max_id + 1)),
            current_run: Arc::new(AtomicI64::new(0)),
            lost: Arc::new(AtomicU64::new(0)),
        };
        let thread_path = path.to_owned();
        let current_run = Arc::clone(&writer.current_run);
        let thread = std::thread::Builder::new()
            .name("cdcr-runlog".into())
            .spawn(move || write_loop(&conn, &thread_path, &rx, retention, &current_run))
            .map_err(RunLogError::Thread)?;
        Ok(Self {
            path: path.to_owned(),
            retention,
            writer,
            thread: Some(thread),
        })
    }

    /// What the log keeps (pruned to at start-up and after each run).
    #[must_use]
    pub fn retention(&self) -> Retention {
        self.retention
    }

    /// Prunes the log to `retention` now, on the writer thread (after committing what is
    /// queued), and logs what it deleted; the run in progress and the newest run are kept.
    ///
    /// # Errors
    /// [`RunLogError::Sqlite`], or [`RunLogError::Stopped`] if the writer thread has ended.
    pub fn prune(&self, retention: Retention) -> Result<PruneReport, RunLogError> {
        let (reply, answer) = std::sync::mpsc::sync_channel(1);
        let stopped = || RunLogError::Stopped(self.path.clone());
        self.writer
            .tx
            .send(Message::Prune(retention, reply))
            .map_err(|_| stopped())?;
        answer
            .recv()
            .map_err(|_| stopped())?
            .map_err(sqlite(&self.path))
    }

    /// The database file.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A handle to send entries.
    #[must_use]
    pub fn writer(&self) -> RunLogWriter {
        self.writer.clone()
    }

    /// Commits everything queued so far and stops the writer; entries sent afterwards through
    /// other handles are counted as lost.
    pub fn close(mut self) {
        self.finish();
    }

    fn finish(&mut self) {
        if let Some(thread) = self.thread.take() {
            // A blocking send: the queue may be full, and the writer is draining it.
            let _ = self.writer.tx.send(Message::Close);
            let _ = thread.join();
        }
    }
}

impl Drop for RunLog {
    fn drop(&mut self) {
        self.finish();
    }
}

fn write_loop(
    conn: &Connection,
    path: &Path,
    rx: &Receiver<Message>,
    retention: Retention,
    current_run: &AtomicI64,
) {
    let insert_sample = insert_sample_sql();
    let mut open_transaction = false;
    let mut last_commit = Instant::now();
    let commit = |open: &mut bool, last: &mut Instant| {
        if *open {
            if let Err(e) = conn.execute_batch("COMMIT") {
                tracing::error!(path = %path.display(), "run log commit failed: {e}");
            }
            *open = false;
        }
        *last = Instant::now();
    };
    loop {
        let wait = if open_transaction {
            COMMIT_INTERVAL.saturating_sub(last_commit.elapsed())
        } else {
            Duration::from_secs(3600)
        };
        match rx.recv_timeout(wait) {
            Ok(Message::Entry(entry)) => {
                if !open_transaction {
                    if let Err(e) = conn.execute_batch("BEGIN") {
                        tracing::error!(path = %path.display(), "run log: cannot begin: {e}");
                        continue;
                    }
                    open_transaction = true;
                    if last_commit.elapsed() > COMMIT_INTERVAL {
                        // After a quiet spell, the first entry opens a new interval.
                        last_commit = Instant::now();
                    }
                }
                let urgent = !matches!(entry, LogEntry::Sample(_));
                if let Err(e) = write_entry(conn, &insert_sample, &entry) {
                    tracing::error!(path = %path.display(), "run log write failed: {e}");
                }
                if urgent || last_commit.elapsed() >= COMMIT_INTERVAL {
                    commit(&mut open_transaction, &mut last_commit);
                }
                if matches!(entry, LogEntry::RunFinished { .. }) && !retention.keeps_everything() {
                    // A run ended (and is committed, being urgent): the oldest may go.
                    let in_progress = Some(current_run.load(Ordering::Relaxed)).filter(|&r| r > 0);
                    match prune(conn, path, retention, in_progress) {
                        Ok(report) => log_prune(path, retention, &report),
                        Err(e) => {
                            tracing::error!(path = %path.display(), "run log prune failed: {e}")
                        }
                    }
                }
            }
            Ok(Message::Prune(asked, reply)) => {
                commit(&mut open_transaction, &mut last_commit);
                let in_progress = Some(current_run.load(Ordering::Relaxed)).filter(|&r| r > 0);
                let report = prune(conn, path, asked, in_progress);
                if let Ok(report) = &report {
                    log_prune(path, asked, report);
                }
                let _ = reply.send(report);
            }
            Err(RecvTimeoutError::Timeout) => commit(&mut open_transaction, &mut last_commit),
            Ok(Message::Close) | Err(RecvTimeoutError::Disconnected) => {
                commit(&mut open_transaction, &mut last_commit);
                break;
            }
        }
    }
}

fn write_entry(conn: &Connection, insert_sample: &str, entry: &LogEntry) -> rusqlite::Result<()> {
    match entry {
        LogEntry::RunStarted {
            id,
            config,
            rig,
            task,
            controller,
            period,
            steps,
            started_at,
        } => {
            conn.prepare_cached(
                "INSERT INTO runs(id, config, rig, task, controller, period, steps, started_at, \
                 status) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, 'running')",
            )?
            .execute(params![
                id,
                config,
                rig,
                task,
                controller,
                period,
                i64::try_from(*steps).unwrap_or(i64::MAX),
                started_at
            ])?;
        }
        LogEntry::Sample(s) => {
            let mut values: Vec<rusqlite::types::Value> = Vec::with_capacity(37);
            let int =
                |v: u64| rusqlite::types::Value::Integer(i64::try_from(v).unwrap_or(i64::MAX));
            let real = rusqlite::types::Value::Real;
            values.push(rusqlite::types::Value::Integer(s.run));
            values.push(int(s.k));
            values.extend([s.t, s.wall, s.rig_time].map(real));
            values.extend(s.reference.map(real));
            values.extend(s.estimate.map(real));
            match s.truth {
                Some(truth) => values.extend(truth.map(real)),
                None => values.extend([(); 5].map(|()| rusqlite::types::Value::Null)),
            }
            values.extend(s.control.map(real));
            values.extend(s.cables.map(real));
            values.extend(s.cable_targets.map(real));
            values.extend([s.error_cm, s.solver_us].map(real));
            values.push(int(u64::from(s.iterations)));
            values.extend([s.cost, s.late_us, s.busy_us].map(real));
            values.push(int(s.deadline_misses));
            conn.prepare_cached(insert_sample)?
                .execute(rusqlite::params_from_iter(values))?;
        }
        LogEntry::RunFinished {
            id,
            ended_at,
            status,
            mean_error_cm,
        } => {
            conn.prepare_cached(
                "UPDATE runs SET ended_at = ?2, status = ?3, mean_error_cm = ?4 WHERE id = ?1",
            )?
            .execute(params![id, ended_at, status, mean_error_cm])?;
        }
        LogEntry::Audit(row) => {
            conn.prepare_cached(
                "INSERT INTO audit(at, client, peer, action, outcome, detail)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            )?
            .execute(params![
                row.at,
                row.client.and_then(|c| i64::try_from(c).ok()),
                row.peer,
                row.action,
                row.outcome,
                row.detail
            ])?;
        }
        LogEntry::Event {
            run,
            at,
            kind,
            detail,
        } => {
            conn.prepare_cached(
                "INSERT INTO events(run, at, kind, detail) VALUES (?1, ?2, ?3, ?4)",
            )?
            .execute(params![run, at, kind, detail])?;
        }
    }
    Ok(())
}

/// After a checkpoint, a write-ahead log grown past this is cut back to it, bytes.
const WAL_SIZE_LIMIT: i64 = 8 << 20;

/// How much of the run log to keep (`--keep-runs`, `--max-db-size`); the default keeps
/// everything. Both bounds may be given; the oldest runs go first. The newest run and a run in
/// progress are never deleted, whatever the bounds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Retention {
    /// Keep the newest this many runs (at least 1), the run in progress counted.
    pub keep_runs: Option<u64>,
    /// Keep the database's used bytes ([`Storage::used_bytes`]) at most this.
    pub max_bytes: Option<u64>,
}

impl Retention {
    /// Keep every run.
    pub const KEEP_ALL: Self = Self {
        keep_runs: None,
        max_bytes: None,
    };

    /// Whether nothing is ever pruned.
    #[must_use]
    pub fn keeps_everything(&self) -> bool {
        self.keep_runs.is_none() && self.max_bytes.is_none()
    }
}

impl std::fmt::Display for Retention {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.keep_runs, self.max_bytes) {
            (None, None) => write!(f, "every run"),
            (Some(n), None) => write!(f, "the newest {n} runs"),
            (None, Some(b)) => write!(f, "at most {b} bytes"),
            (Some(n), Some(b)) => write!(f, "the newest {n} runs in at most {b} bytes"),
        }
    }
}

/// A database's auto-vacuum mode (`PRAGMA auto_vacuum`), fixed when its first table is made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AutoVacuum {
    /// Deleted pages stay in the file, on its free list, and are reused by later writes: the
    /// file does not shrink (run logs made before retention existed).
    None,
    /// The file shrinks at every commit.
    Full,
    /// The file shrinks when asked (`PRAGMA incremental_vacuum`, which pruning does): run logs
    /// this bridge creates.
    Incremental,
}

/// How big the run log is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Storage {
    /// Bytes a page.
    pub page_size: u64,
    /// Pages in the database (`PRAGMA page_count`, the write-ahead log's included).
    pub pages: u64,
    /// Of which free (`PRAGMA freelist_count`): deleted, reusable.
    pub free_pages: u64,
    /// The auto-vacuum mode.
    pub auto_vacuum: AutoVacuum,
    /// The database file's length on disk, bytes.
    pub file_bytes: u64,
    /// The write-ahead log's (`-wal`) length on disk, bytes.
    pub wal_bytes: u64,
}

impl Storage {
    /// The bytes the data takes: `(page_count − freelist_count)·page_size`. This is what
    /// `--max-db-size` bounds; free pages are not counted, since later runs reuse them.
    #[must_use]
    pub fn used_bytes(&self) -> u64 {
        self.pages.saturating_sub(self.free_pages) * self.page_size
    }
}

fn storage_of(conn: &Connection, path: &Path) -> rusqlite::Result<Storage> {
    let get = |pragma: &str| {
        conn.query_row(&format!("PRAGMA {pragma}"), [], |r| r.get::<_, i64>(0))
            .map(|v| u64::try_from(v).unwrap_or(0))
    };
    let auto_vacuum = match get("auto_vacuum")? {
        1 => AutoVacuum::Full,
        2 => AutoVacuum::Incremental,
        _ => AutoVacuum::None,
    };
    let (file_bytes, wal_bytes) = disk_bytes(path);
    Ok(Storage {
        page_size: get("page_size")?,
        pages: get("page_count")?,
        free_pages: get("freelist_count")?,
        auto_vacuum,
        file_bytes,
        wal_bytes,
    })
}

/// The database file's and its write-ahead log's lengths, bytes (0 for a missing file).
fn disk_bytes(path: &Path) -> (u64, u64) {
    let len = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.len());
    let mut wal = path.as_os_str().to_owned();
    wal.push("-wal");
    (len(path), len(Path::new(&wal)))
}

/// The run log's size at `path`, read through a connection of its own.
///
/// # Errors
/// [`RunLogError::Sqlite`].
pub fn storage(path: &Path) -> Result<Storage, RunLogError> {
    let conn = open_reader(path)?;
    storage_of(&conn, path).map_err(sqlite(path))
}

/// What one pruning did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PruneReport {
    /// The runs deleted, oldest first.
    pub deleted: Vec<i64>,
    /// Their samples.
    pub samples_deleted: u64,
    /// [`Storage::used_bytes`] before and after.
    pub used_before: u64,
    /// See `used_before`.
    pub used_after: u64,
    /// The database file and its write-ahead log on disk before and after, bytes.
    pub disk_before: u64,
    /// See `disk_before`.
    pub disk_after: u64,
    /// Still over `max_bytes` with nothing left that may be deleted.
    pub over_limit: bool,
    /// How long it took.
    pub elapsed: Duration,
}

impl PruneReport {
    /// The used bytes the deleted runs took.
    #[must_use]
    pub fn freed_bytes(&self) -> u64 {
        self.used_before.saturating_sub(self.used_after)
    }
}

/// Deletes the oldest runs (with their samples and events) beyond `retention`, in one
/// transaction; never a run `running` in the database, nor `in_progress`, nor the newest. Then,
/// in a file with incremental auto-vacuum, gives the freed pages back to the file system.
fn prune(
    conn: &Connection,
    path: &Path,
    retention: Retention,
    in_progress: Option<i64>,
) -> rusqlite::Result<PruneReport> {
    let started = Instant::now();
    let before = storage_of(conn, path)?;
    let mut report = PruneReport {
        used_before: before.used_bytes(),
        used_after: before.used_bytes(),
        disk_before: before.file_bytes + before.wal_bytes,
        disk_after: before.file_bytes + before.wal_bytes,
        ..PruneReport::default()
    };
    if retention.keeps_everything() {
        return Ok(report);
    }
    let tx = rusqlite::Transaction::new_unchecked(conn, rusqlite::TransactionBehavior::Immediate)?;
    let (total, newest): (i64, Option<i64>) =
        tx.query_row("SELECT COUNT(*), MAX(id) FROM runs", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })?;
    // Run ids start at 1: 0 stands for none.
    let candidates: Vec<i64> = tx
        .prepare(
            "SELECT id FROM runs WHERE status != 'running' AND id != ?1 AND id != ?2 ORDER BY id",
        )?
        .query_map(
            params![newest.unwrap_or(0), in_progress.unwrap_or(0)],
            |r| r.get(0),
        )?
        .collect::<Result<_, _>>()?;
    let mut candidates = candidates.into_iter();
    if let Some(keep) = retention.keep_runs {
        let excess = u64::try_from(total)
            .unwrap_or(0)
            .saturating_sub(keep.max(1));
        for id in candidates
            .by_ref()
            .take(usize::try_from(excess).unwrap_or(usize::MAX))
        {
            report.samples_deleted += delete_run(&tx, id)?;
            report.deleted.push(id);
        }
    }
    if let Some(limit) = retention.max_bytes {
        // Measured inside the transaction: its deletions are counted.
        while storage_of(&tx, path)?.used_bytes() > limit {
            let Some(id) = candidates.next() else {
                report.over_limit = true;
                break;
            };
            report.samples_deleted += delete_run(&tx, id)?;
            report.deleted.push(id);
        }
    }
    tx.commit()?;
    if !report.deleted.is_empty() {
        if before.auto_vacuum == AutoVacuum::Incremental {
            // It frees a page a step (a row each): stepped to its end.
            let mut vacuum = conn.prepare("PRAGMA incremental_vacuum")?;
            let mut steps = vacuum.query([])?;
            while steps.next()?.is_some() {}
        }
        // The deletions went through the write-ahead log (each emptied page once): a complete
        // checkpoint cuts the database file to its new length and the log to nothing. Without
        // waiting: a reader in the way leaves that to the automatic checkpoints (and the log's
        // length to `WAL_SIZE_LIMIT`).
        conn.busy_timeout(Duration::ZERO)?;
        let checkpoint = conn.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |r| {
            r.get::<_, i64>(0)
        });
        conn.busy_timeout(BUSY_TIMEOUT)?;
        match checkpoint {
            Ok(0) => {}
            Ok(_) => {
                tracing::debug!(path = %path.display(), "run log: checkpoint after pruning blocked by a reader")
            }
            Err(e) => {
                tracing::debug!(path = %path.display(), "run log: checkpoint after pruning: {e}")
            }
        }
    }
    let after = storage_of(conn, path)?;
    report.used_after = after.used_bytes();
    report.disk_after = after.file_bytes + after.wal_bytes;
    report.elapsed = started.elapsed();
    Ok(report)
}

/// Deletes run `id` and every row of it; returns its samples' count.
fn delete_run(conn: &Connection, id: i64) -> rusqlite::Result<u64> {
    let samples = conn
        .prepare_cached("DELETE FROM samples WHERE run = ?1")?
        .execute([id])?;
    conn.prepare_cached("DELETE FROM events WHERE run = ?1")?
        .execute([id])?;
    conn.prepare_cached("DELETE FROM runs WHERE id = ?1")?
        .execute([id])?;
    Ok(u64::try_from(samples).unwrap_or(u64::MAX))
}

/// Logs what a pruning deleted (info), and that the log stays over its size (warning).
fn log_prune(path: &Path, retention: Retention, report: &PruneReport) {
    if !report.deleted.is_empty() {
        tracing::info!(
            path = %path.display(),
            elapsed_ms = report.elapsed.as_secs_f64() * 1e3,
            "run log: pruned {} runs ({}, {} samples) to keep {retention}: {} bytes freed, {} \
             used ({} on disk, was {})",
            report.deleted.len(),
            id_ranges(&report.deleted),
            report.samples_deleted,
            report.freed_bytes(),
            report.used_after,
            report.disk_after,
            report.disk_before,
        );
    }
    if report.over_limit {
        tracing::warn!(
            path = %path.display(),
            used_bytes = report.used_after,
            "run log: {} bytes used, over the {} bytes of --max-db-size, with nothing more that \
             may be deleted: the newest run, a run in progress, the audit trail and events of no \
             run are kept",
            report.used_after,
            retention.max_bytes.unwrap_or(0),
        );
    }
}

/// `1-3, 5, 7-9`.
fn id_ranges(ids: &[i64]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < ids.len() {
        let mut j = i;
        while j + 1 < ids.len() && ids[j + 1] == ids[j] + 1 {
            j += 1;
        }
        if !out.is_empty() {
            out.push_str(", ");
        }
        let _ = if j > i {
            write!(out, "{}-{}", ids[i], ids[j])
        } else {
            write!(out, "{}", ids[i])
        };
        i = j + 1;
    }
    out
}

/// A `--max-db-size` that is not a size.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseSizeError {
    /// Not a whole number with a suffix.
    #[error(
        "{0:?} is not a size: a whole number of bytes, optionally with K, M, G, T (powers of \
         1024; also KiB, MiB, …) or KB, MB, GB, TB (powers of 1000), e.g. 500M"
    )]
    Malformed(String),
    /// An unknown suffix.
    #[error(
        "{text:?}: unknown unit {unit:?}; use K, M, G, T (powers of 1024; also KiB, MiB, …) or \
         KB, MB, GB, TB (powers of 1000)"
    )]
    Unit {
        /// The whole text.
        text: String,
        /// The suffix.
        unit: String,
    },
    /// More than `u64::MAX` bytes.
    #[error("{0:?} is more bytes than 64 bits hold")]
    Overflow(String),
    /// Zero.
    #[error("{0:?}: a size must be positive")]
    Zero(String),
}

/// Parses a size: bytes (`1048576`, `1048576B`), or with a binary suffix `K`, `M`, `G`, `T`
/// (also `KiB`, `MiB`, `GiB`, `TiB`: powers of 1024, so `2G` = 2·1024³) or a decimal one `KB`,
/// `MB`, `GB`, `TB` (powers of 1000, so `2GB` = 2·10⁹). Letters in either case; a space
/// before the unit is allowed.
///
/// # Errors
/// [`ParseSizeError`] for anything else, and for 0.
pub fn parse_size(text: &str) -> Result<u64, ParseSizeError> {
    let trimmed = text.trim();
    let split = trimmed
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(trimmed.len());
    let (digits, unit) = trimmed.split_at(split);
    if digits.is_empty() {
        return Err(ParseSizeError::Malformed(text.to_owned()));
    }
    let unit = unit.trim_start();
    let scale: u64 = match unit.to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "k" | "kib" => 1 << 10,
        "m" | "mib" => 1 << 20,
        "g" | "gib" => 1 << 30,
        "t" | "tib" => 1 << 40,
        "kb" => 1_000,
        "mb" => 1_000_000,
        "gb" => 1_000_000_000,
        "tb" => 1_000_000_000_000,
        _ if unit.chars().all(|c| c.is_ascii_alphabetic()) => {
            return Err(ParseSizeError::Unit {
                text: text.to_owned(),
                unit: unit.to_owned(),
            });
        }
        _ => return Err(ParseSizeError::Malformed(text.to_owned())),
    };
    let value = digits
        .parse::<u64>()
        .ok()
        .and_then(|n| n.checked_mul(scale))
        .ok_or_else(|| ParseSizeError::Overflow(text.to_owned()))?;
    if value == 0 {
        return Err(ParseSizeError::Zero(text.to_owned()));
    }
    Ok(value)
}

/// A run as `GET /runs` lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// The run's id.
    pub id: i64,
    /// Task name.
    pub task: String,
    /// Controller name.
    pub controller: String,
    /// The rig it ran on.
    pub rig: String,
    /// Control period, s.
    pub period: f64,
    /// Steps planned.
    pub steps: u64,
    /// Samples recorded.
    pub samples: u64,
    /// Start, Unix s.
    pub started_at: f64,
    /// End, Unix s.
    pub ended_at: Option<f64>,
    /// `running`, `completed`, `stopped`, `estopped`, `fault`, `aborted`, `interrupted`.
    pub status: String,
    /// Mean tracking error, cm (when it ended).
    pub mean_error_cm: Option<f64>,
}

fn open_reader(path: &Path) -> Result<Connection, RunLogError> {
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(sqlite(path))?;
    conn.busy_timeout(BUSY_TIMEOUT).map_err(sqlite(path))?;
    Ok(conn)
}

/// A run as `GET /runs/{id}.json` gives it: its summary and the configuration it ran
/// (the core's `ExperimentConfig` JSON), so that a client that did not start it can simulate it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunDetail {
    /// What `GET /runs` lists of it.
    #[serde(flatten)]
    pub summary: RunSummary,
    /// The configuration, as the bridge accepted it.
    pub config: serde_json::Value,
}

/// The newest `limit` rows of the audit trail, newest first.
///
/// # Errors
/// [`RunLogError::Sqlite`].
pub fn audit(path: &Path, limit: usize) -> Result<Vec<AuditRow>, RunLogError> {
    let err = sqlite(path);
    let conn = open_reader(path)?;
    let mut statement = conn
        .prepare(
            "SELECT at, client, peer, action, outcome, detail FROM audit
             ORDER BY id DESC LIMIT ?1",
        )
        .map_err(&err)?;
    let rows = statement
        .query_map([i64::try_from(limit).unwrap_or(i64::MAX)], |r| {
            Ok(AuditRow {
                at: r.get(0)?,
                client: r
                    .get::<_, Option<i64>>(1)?
                    .and_then(|c| u64::try_from(c).ok()),
                peer: r.get(2)?,
                action: r.get(3)?,
                outcome: r.get(4)?,
                detail: r.get(5)?,
            })
        })
        .map_err(&err)?;
    rows.collect::<Result<_, _>>().map_err(&err)
}

/// Every run, newest first.
///
/// # Errors
/// [`RunLogError::Sqlite`].
pub fn list_runs(path: &Path) -> Result<Vec<RunSummary>, RunLogError> {
    Ok(query_runs(path, None)?
        .into_iter()
        .map(|(s, _)| s)
        .collect())
}

/// Run `id` with its configuration, or `None` for an unknown run.
///
/// # Errors
/// [`RunLogError::Sqlite`].
pub fn run_detail(path: &Path, id: i64) -> Result<Option<RunDetail>, RunLogError> {
    Ok(query_runs(path, Some(id))?
        .pop()
        .map(|(summary, config)| RunDetail {
            summary,
            // The text the operator's client sent, which the core read; unreadable only if
            // edited by hand.
            config: serde_json::from_str(&config).unwrap_or(serde_json::Value::Null),
        }))
}

/// Every run (or run `only`), newest first, with its configuration's JSON text.
fn query_runs(path: &Path, only: Option<i64>) -> Result<Vec<(RunSummary, String)>, RunLogError> {
    let err = sqlite(path);
    let conn = open_reader(path)?;
    let mut statement = conn
        .prepare(
            "SELECT id, task, controller, rig, period, steps,
                    (SELECT COUNT(*) FROM samples WHERE samples.run = runs.id),
                    started_at, ended_at, status, mean_error_cm, config
             FROM runs WHERE ?1 IS NULL OR id = ?1 ORDER BY id DESC",
        )
        .map_err(&err)?;
    let rows = statement
        .query_map([only], |r| {
            Ok((
                RunSummary {
                    id: r.get(0)?,
                    task: r.get(1)?,
                    controller: r.get(2)?,
                    rig: r.get(3)?,
                    period: r.get(4)?,
                    steps: u64::try_from(r.get::<_, i64>(5)?).unwrap_or(0),
                    samples: u64::try_from(r.get::<_, i64>(6)?).unwrap_or(0),
                    started_at: r.get(7)?,
                    ended_at: r.get(8)?,
                    status: r.get(9)?,
                    mean_error_cm: r.get(10)?,
                },
                r.get(11)?,
            ))
        })
        .map_err(&err)?;
    rows.collect::<Result<Vec<_>, _>>().map_err(err)
}

/// Run `id`'s samples as CSV (header: [`SAMPLE_COLUMNS`]; empty cells where the rig has no
/// true state), or `None` for an unknown run.
///
/// # Errors
/// [`RunLogError::Sqlite`].
pub fn export_csv(path: &Path, id: i64) -> Result<Option<String>, RunLogError> {
    let err = sqlite(path);
    let conn = open_reader(path)?;
    let exists: i64 = conn
        .query_row("SELECT COUNT(*) FROM runs WHERE id = ?1", [id], |r| {
            r.get(0)
        })
        .map_err(&err)?;
    if exists == 0 {
        return Ok(None);
    }
    let mut statement = conn
        .prepare(&format!(
            "SELECT {} FROM samples WHERE run = ?1 ORDER BY k",
            SAMPLE_COLUMNS.join(", ")
        ))
        .map_err(&err)?;
    let mut out = SAMPLE_COLUMNS.join(",");
    out.push('\n');
    let mut rows = statement.query([id]).map_err(&err)?;
    while let Some(row) = rows.next().map_err(&err)? {
        for i in 0..SAMPLE_COLUMNS.len() {
            if i > 0 {
                out.push(',');
            }
            match row.get_ref(i).map_err(&err)? {
                rusqlite::types::ValueRef::Integer(v) => {
                    let _ = write!(out, "{v}");
                }
                rusqlite::types::ValueRef::Real(v) => {
                    let _ = write!(out, "{v}");
                }
                _ => {}
            }
        }
        out.push('\n');
    }
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(run: i64, k: u64) -> SampleRow {
        #[allow(clippy::cast_precision_loss)]
        let t = k as f64 * 0.05;
        SampleRow {
            run,
            k,
            t,
            wall: 1.0e9 + t,
            rig_time: t,
            reference: [1.0, 2.0, 3.0, 0.5, 0.25],
            estimate: [1.5; 5],
            truth: k.is_multiple_of(2).then_some([2.0; 5]),
            control: [0.1, -0.2],
            cables: [0.0; 4],
            cable_targets: [0.5; 4],
            error_cm: 0.75,
            solver_us: 12.0,
            iterations: 7,
            cost: 3.5,
            late_us: 20.0,
            busy_us: 30.0,
            deadline_misses: 0,
        }
    }

    #[test]
    fn runs_are_written_listed_and_exported() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.sqlite");
        let log = RunLog::open(&path).unwrap();
        let w = log.writer();
        let id = w.next_run_id();
        assert_eq!(id, 1);
        w.send(LogEntry::RunStarted {
            id,
            config: "{}".into(),
            rig: "sim".into(),
            task: "circle".into(),
            controller: "mpc".into(),
            period: 0.05,
            steps: 3,
            started_at: 1.0e9,
        });
        w.set_current_run(Some(id));
        for k in 0..3 {
            w.send(LogEntry::Sample(Box::new(sample(id, k))));
        }
        w.event("estop", "test");
        w.send(LogEntry::RunFinished {
            id,
            ended_at: 1.0e9 + 1.0,
            status: "completed".into(),
            mean_error_cm: 0.75,
        });
        drop(w);
        log.close();

        let runs = list_runs(&path).unwrap();
        assert_eq!(runs.len(), 1);
        assert_eq!(runs[0].samples, 3);
        assert_eq!(runs[0].status, "completed");
        let csv = export_csv(&path, id).unwrap().unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 4);
        assert_eq!(lines[0].split(',').count(), SAMPLE_COLUMNS.len());
        assert!(lines[1].starts_with("0,0,"), "{}", lines[1]);
        assert!(
            lines[2].contains(",,,,,"),
            "no truth at k = 1: {}",
            lines[2]
        );
        assert_eq!(export_csv(&path, 99).unwrap(), None);
        let conn = Connection::open(&path).unwrap();
        let events: i64 = conn
            .query_row("SELECT COUNT(*) FROM events WHERE run = 1", [], |r| {
                r.get(0)
            })
            .unwrap();
        assert_eq!(events, 1);
    }

    #[test]
    fn a_reopened_log_marks_unfinished_runs_and_continues_ids() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.sqlite");
        let log = RunLog::open(&path).unwrap();
        let w = log.writer();
        let id = w.next_run_id();
        w.send(LogEntry::RunStarted {
            id,
            config: "{}".into(),
            rig: "sim".into(),
            task: "circle".into(),
            controller: "mpc".into(),
            period: 0.05,
            steps: 3,
            started_at: 1.0e9,
        });
        w.send(LogEntry::Sample(Box::new(sample(id, 0))));
        drop(w);
        log.close();
        let log = RunLog::open(&path).unwrap();
        assert_eq!(log.writer().next_run_id(), 2);
        let runs = list_runs(&path).unwrap();
        assert_eq!(runs[0].status, "interrupted");
        assert_eq!(runs[0].ended_at, Some(1.0e9));
    }

    #[test]
    fn sizes_parse_binary_and_decimal() {
        assert_eq!(parse_size("1048576"), Ok(1 << 20));
        assert_eq!(parse_size("64K"), Ok(64 << 10));
        assert_eq!(parse_size("500M"), Ok(500 << 20));
        assert_eq!(parse_size("500m"), Ok(500 << 20));
        assert_eq!(parse_size("2G"), Ok(2 * 1024 * 1024 * 1024));
        assert_eq!(parse_size("2GiB"), Ok(2 << 30));
        assert_eq!(parse_size("2 G"), Ok(2 << 30));
        assert_eq!(parse_size("1T"), Ok(1 << 40));
        assert_eq!(parse_size("512B"), Ok(512));
        assert_eq!(parse_size("2GB"), Ok(2_000_000_000));
        assert_eq!(parse_size("64kB"), Ok(64_000));
        assert!(matches!(parse_size("2X"), Err(ParseSizeError::Unit { .. })));
        assert!(matches!(
            parse_size("2Gb/s"),
            Err(ParseSizeError::Malformed(_))
        ));
        assert!(matches!(
            parse_size("1.5G"),
            Err(ParseSizeError::Malformed(_))
        ));
        assert!(matches!(parse_size("G"), Err(ParseSizeError::Malformed(_))));
        assert!(matches!(parse_size(""), Err(ParseSizeError::Malformed(_))));
        assert!(matches!(
            parse_size("-1"),
            Err(ParseSizeError::Malformed(_))
        ));
        assert!(matches!(parse_size("0K"), Err(ParseSizeError::Zero(_))));
        assert!(matches!(
            parse_size("20000000T"),
            Err(ParseSizeError::Overflow(_))
        ));
        assert!(matches!(
            parse_size("99999999999999999999"),
            Err(ParseSizeError::Overflow(_))
        ));
    }

    #[test]
    fn pruned_ids_are_logged_as_ranges() {
        assert_eq!(id_ranges(&[]), "");
        assert_eq!(id_ranges(&[4]), "4");
        assert_eq!(id_ranges(&[1, 2, 3, 5, 7, 8]), "1-3, 5, 7-8");
    }

    #[test]
    fn a_new_file_has_incremental_auto_vacuum_and_an_old_one_keeps_its_mode() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.sqlite");
        RunLog::open(&path).unwrap().close();
        assert_eq!(storage(&path).unwrap().auto_vacuum, AutoVacuum::Incremental);
        let old = dir.path().join("old.sqlite");
        Connection::open(&old)
            .unwrap()
            .execute_batch("CREATE TABLE meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);")
            .unwrap();
        RunLog::open(&old).unwrap().close();
        assert_eq!(storage(&old).unwrap().auto_vacuum, AutoVacuum::None);
    }

    #[test]
    fn samples_are_committed_within_the_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.sqlite");
        let log = RunLog::open(&path).unwrap();
        let w = log.writer();
        let id = w.next_run_id();
        w.send(LogEntry::RunStarted {
            id,
            config: "{}".into(),
            rig: "sim".into(),
            task: "circle".into(),
            controller: "mpc".into(),
            period: 0.05,
            steps: 100,
            started_at: 1.0e9,
        });
        for k in 0..10 {
            w.send(LogEntry::Sample(Box::new(sample(id, k))));
        }
        // Without closing: another connection sees them once an interval has passed.
        std::thread::sleep(COMMIT_INTERVAL * 3);
        let conn = Connection::open(&path).unwrap();
        let n: i64 = conn
            .query_row("SELECT COUNT(*) FROM samples", [], |r| r.get(0))
            .unwrap();
        assert_eq!(n, 10);
        drop(w);
    }
}
