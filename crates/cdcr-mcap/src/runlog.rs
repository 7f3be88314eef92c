//! The bridge's run log (its SQLite database, `bridge/src/runlog.rs`) read for export: a run's
//! row, its samples and its events, as a [`RunRecord`]. The one reader of it outside the
//! bridge, shared by `cdcr export --run-log` and the bridge's `GET /runs/{id}.mcap`; it reads
//! columns by name and checks the schema version, so a changed log fails loudly here (the
//! bridge's tests read its own log through this module).

use std::path::Path;
use std::time::Duration;

use cdcr_core::experiment::ExperimentConfig;
use rusqlite::{Connection, OpenFlags, OptionalExtension};

use crate::csv::{CABLES, TARGETS, state_columns};
use crate::record::{LoopTiming, RunEvent, RunInfo, RunRecord, Sample, SolverStep};
use crate::{ExportError, write_to_vec};

/// The run log's schema version this module reads (the bridge's `runlog::SCHEMA_VERSION`).
pub const SCHEMA_VERSION: u32 = 1;

/// How long after a run's end an event attached to no run still counts as the run's, s.
const ENDING_EVENTS_S: f64 = 1.0;

fn sqlite(path: &Path) -> impl Fn(rusqlite::Error) -> ExportError + '_ {
    move |source| ExportError::RunLog {
        path: path.to_owned(),
        source,
    }
}

/// Run `id` of the run log at `path`, or `None` if there is no such run. Measured is the
/// estimate the controller was given; truth is there on the bridge's simulated rigs; the
/// events are the log's for the run and those attached to no run up to a second after its end
/// (the e-stop, stop or fault that ended it: the bridge logs them after closing the run), times
/// from its start, with `run_started` and `run_finished` added. No prediction: see
/// [`RunRecord::add_prediction`].
///
/// # Errors
/// [`ExportError::RunLog`] (SQLite), [`ExportError::Schema`] for another schema version.
pub fn read(path: &Path, id: i64) -> Result<Option<RunRecord>, ExportError> {
    let err = sqlite(path);
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(&err)?;
    conn.busy_timeout(Duration::from_secs(5)).map_err(&err)?;
    let version: Option<String> = conn
        .query_row(
            "SELECT value FROM meta WHERE key = 'schema_version'",
            [],
            |r| r.get(0),
        )
        .optional()
        .map_err(&err)?;
    let found = version.and_then(|v| v.parse().ok()).unwrap_or(0);
    if found != SCHEMA_VERSION {
        return Err(ExportError::Schema {
            path: path.to_owned(),
            found,
            expected: SCHEMA_VERSION,
        });
    }
    let run = conn
        .query_row(
            "SELECT config, rig, task, controller, period, steps, started_at, ended_at, status,
                    mean_error_cm FROM runs WHERE id = ?1",
            [id],
            |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    RunInfo {
                        source: "bridge".into(),
                        id: Some(id),
                        rig: Some(r.get(1)?),
                        task: Some(r.get(2)?),
                        controller: Some(r.get(3)?),
                        period: r.get(4)?,
                        steps: u64::try_from(r.get::<_, i64>(5)?).ok(),
                        started_at: r.get(6)?,
                        ended_at: r.get(7)?,
                        status: Some(r.get(8)?),
                        mean_error_cm: r.get(9)?,
                    },
                ))
            },
        )
        .optional()
        .map_err(&err)?;
    let Some((config, info)) = run else {
        return Ok(None);
    };
    // Written by the bridge from a parsed configuration; unreadable only if edited by hand,
    // and then the run is still exported, without it.
    let config = ExperimentConfig::from_json(&config).ok();

    let reference = state_columns("ref_");
    let estimate = state_columns("est_");
    let truth = state_columns("true_");
    let mut columns: Vec<&str> = vec!["k", "t_s"];
    columns.extend(reference.iter().map(String::as_str));
    columns.extend(estimate.iter().map(String::as_str));
    columns.extend(truth.iter().map(String::as_str));
    columns.extend(["theta_dot_rad_s", "alpha_dot_rad_s"]);
    columns.extend(CABLES);
    columns.extend(TARGETS);
    columns.extend([
        "error_cm",
        "solver_us",
        "iterations",
        "cost",
        "late_us",
        "busy_us",
        "deadline_misses",
    ]);
    let mut statement = conn
        .prepare(&format!(
            "SELECT {} FROM samples WHERE run = ?1 ORDER BY k",
            columns.join(", ")
        ))
        .map_err(&err)?;
    let samples = statement
        .query_map([id], |r| {
            let real = |i: usize| r.get::<_, f64>(i);
            let array = |from: usize| -> rusqlite::Result<[f64; 5]> {
                Ok([
                    real(from)?,
                    real(from + 1)?,
                    real(from + 2)?,
                    real(from + 3)?,
                    real(from + 4)?,
                ])
            };
            let four = |from: usize| -> rusqlite::Result<[f64; 4]> {
                Ok([
                    real(from)?,
                    real(from + 1)?,
                    real(from + 2)?,
                    real(from + 3)?,
                ])
            };
            let truth = match r.get::<_, Option<f64>>(12)? {
                Some(_) => Some(array(12)?),
                None => None,
            };
            Ok(Sample {
                k: u64::try_from(r.get::<_, i64>(0)?).unwrap_or(0),
                t: real(1)?,
                reference: array(2)?,
                measured: array(7)?,
                truth,
                predicted: None,
                control: [real(17)?, real(18)?],
                cables: four(19)?,
                cable_targets: Some(four(23)?),
                error_cm: real(27)?,
                solver: SolverStep {
                    time_us: real(28)?,
                    iterations: u32::try_from(r.get::<_, i64>(29)?).unwrap_or(0),
                    cost: real(30)?,
                    slack: None,
                    fallback: None,
                },
                timing: Some(LoopTiming {
                    late_us: real(31)?,
                    busy_us: real(32)?,
                    deadline_misses: u64::try_from(r.get::<_, i64>(33)?).unwrap_or(0),
                }),
            })
        })
        .map_err(&err)?
        .collect::<Result<Vec<_>, _>>()
        .map_err(&err)?;

    let started_at = info.started_at;
    // The run's events, and those attached to no run from its start to just after its end:
    // the bridge ends a run before it logs the e-stop, stop or fault that ended it.
    let mut statement = conn
        .prepare(
            "SELECT at, kind, detail FROM events
             WHERE run = ?1 OR (run IS NULL AND at >= ?2 AND at <= ?3)
             ORDER BY at, id",
        )
        .map_err(&err)?;
    let until = info
        .ended_at
        .map_or(f64::NEG_INFINITY, |e| e + ENDING_EVENTS_S);
    let events = statement
        .query_map(rusqlite::params![id, started_at, until], |r| {
            Ok(RunEvent {
                t: r.get::<_, f64>(0)? - started_at,
                kind: r.get(1)?,
                detail: r.get(2)?,
            })
        })
        .map_err(&err)?
        .collect::<Result<Vec<_>, _>>()
        .map_err(&err)?;

    let mut record = RunRecord {
        info,
        config,
        samples,
        events,
    };
    record.add_start_and_end_events();
    Ok(Some(record))
}

/// Run `id` of the run log at `path` as MCAP, with the prediction (the core's simulation of
/// its configuration) unless `predict` is false; `None` if there is no such run.
///
/// # Errors
/// As [`read`] and [`crate::write()`]; a configuration the core cannot run leaves the prediction
/// out rather than failing (it is then a run of an older or edited log).
pub fn export(path: &Path, id: i64, predict: bool) -> Result<Option<Vec<u8>>, ExportError> {
    let Some(mut record) = read(path, id)? else {
        return Ok(None);
    };
    if predict && let Some(config) = record.config.clone() {
        // A configuration the bridge accepted runs in the core; if not, no prediction.
        let _ = record.add_prediction(&config);
    }
    Ok(Some(write_to_vec(&record)?.0))
}
