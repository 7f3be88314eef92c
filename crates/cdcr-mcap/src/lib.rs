//! # cdcr-mcap
//!
//! A run of cdcr as an [MCAP](https://mcap.dev) file, written with the format's own Rust
//! library (the `mcap` crate), for Foxglove, Lichtblick or PlotJuggler: the tip's poses in 3D,
//! every number of a step on plots, the events as a log, the configuration as metadata.
//!
//! One neutral [`RunRecord`] comes from any source (the core's simulated run, the core's CSV,
//! the bridge's CSV and JSON, or, with the `runlog` feature, the bridge's SQLite run log) and
//! [`write()`] turns it into MCAP, so `cdcr run --mcap`, `cdcr export` and the bridge's
//! `GET /runs/{id}.mcap` write the same channels.
//!
//! ## Channels
//!
//! Every message is JSON (`json` message encoding) with a JSON Schema (`jsonschema`); log and
//! publish time are the run's start plus the step's time `k·T`, in ns (a source without a
//! clock, the core's CSV, starts at 0). Each message also carries that time as `timestamp`.
//!
//! | topic | schema | one per | what |
//! |---|---|---|---|
//! | `/tip/reference` | `foxglove.PoseInFrame` | step | the reference `s_d(k)` |
//! | `/tip/measured` | `foxglove.PoseInFrame` | step | the tip as the controller measured it (the estimate from the encoders and the IMU) |
//! | `/tip/truth` | `foxglove.PoseInFrame` | step with a true state | the simulated truth (`cdcr run`, the bridge's simulated rigs; absent on hardware) |
//! | `/tip/predicted` | `foxglove.PoseInFrame` | step with a prediction | the core's simulation of the same configuration beside a rig's run (absent for a simulated run: it is its own prediction) |
//! | `/robot` | `foxglove.SceneUpdate` | step | the backbone as line strips: `measured`, `truth`, `predicted` |
//! | `/reference_path` | `foxglove.SceneUpdate` | run | the whole reference path as planned, once |
//! | `/state` | `cdcr.State` | step | `reference`, `measured`, `truth`, `predicted` as `x_cm … alpha_rad`; `error_cm`, `predicted_error_cm` |
//! | `/control` | `cdcr.Control` | step | the commanded `theta_dot_rad_s`, `alpha_dot_rad_s` (and the prediction's) |
//! | `/cables` | `cdcr.Cables` | step | cable length changes `dl1_cm … dl4_cm`: `measured`, `target` (rigs), `predicted` |
//! | `/solver` | `cdcr.Solver` | step | `solver_us`, `iterations`, `cost`, and what the source has: `slack`, `fallback`, the bridge loop's `late_us`, `busy_us`, `deadline_misses` |
//! | `/events` | `foxglove.Log` | event | the run's start and end, e-stops and faults (level 4, error), stops (3, warning), the rest (2, info) |
//!
//! The metadata records `cdcr.run` (where the run came from, task, controller, rig, status,
//! steps, start, mean error) and `cdcr.config` (`json`: the whole `ExperimentConfig`).
//!
//! ## Units and frames
//!
//! The 3D topics (`/tip/*`, `/robot`, `/reference_path`) are in metres in the frame `base`
//! (`z` along the straight backbone, as in the core), since Foxglove's 3D panel works in metres;
//! a tip pose's orientation is the end disk's (eq 5). Everything meant for plots keeps the
//! core's units: cm, rad, rad/s, µs.

mod csv;
mod messages;
mod record;
#[cfg(feature = "runlog")]
pub mod runlog;
mod write;

pub use csv::{from_csv, parse_run_json};
pub use record::{LoopTiming, Prediction, RunEvent, RunInfo, RunRecord, Sample, SolverStep, State};
pub use write::{Written, write, write_to_vec};

/// The topics, as [`write()`] names them.
pub mod topic {
    /// The reference tip pose.
    pub const REFERENCE: &str = "/tip/reference";
    /// The measured tip pose.
    pub const MEASURED: &str = "/tip/measured";
    /// The simulated true tip pose.
    pub const TRUTH: &str = "/tip/truth";
    /// The predicted tip pose.
    pub const PREDICTED: &str = "/tip/predicted";
    /// The backbones in 3D.
    pub const ROBOT: &str = "/robot";
    /// The reference path in 3D, once.
    pub const REFERENCE_PATH: &str = "/reference_path";
    /// Every state in cm and rad.
    pub const STATE: &str = "/state";
    /// The commanded joint rates.
    pub const CONTROL: &str = "/control";
    /// The cable length changes.
    pub const CABLES: &str = "/cables";
    /// The controller step.
    pub const SOLVER: &str = "/solver";
    /// The events.
    pub const EVENTS: &str = "/events";
}

/// The 3D topics' frame.
pub const FRAME: &str = "base";

/// A failure to read a run or to write its MCAP.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// The MCAP writer failed.
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A CSV that is not one of cdcr's.
    #[error("CSV line {line}: {reason}")]
    Csv {
        /// The line, from 1 (the header).
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// A configuration or run JSON that cannot be read.
    #[error("configuration: {0}")]
    Config(String),
    /// The core could not simulate the configuration for the prediction.
    #[error("prediction: {0}")]
    Prediction(#[from] cdcr_core::CoreError),
    /// A message could not be serialised.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// SQLite refused (the `runlog` feature).
    #[cfg(feature = "runlog")]
    #[error("run log {path}: {source}")]
    RunLog {
        /// The database file.
        path: std::path::PathBuf,
        /// SQLite's error.
        source: rusqlite::Error,
    },
    /// A run log of another schema version than the one this build reads
    /// (`runlog::SCHEMA_VERSION`).
    #[error("run log {path} has schema version {found}; this reads {expected}")]
    Schema {
        /// The database file.
        path: std::path::PathBuf,
        /// Its version (0: unreadable).
        found: u32,
        /// The one this build reads.
        expected: u32,
    },
}
