//! `cdcr-bridge`: the server on the robot PC. It serves the teaching page and a versioned
//! WebSocket protocol over the rig (one operator, many viewers), checks every command against
//! the rig's limits, runs the control loop on its own thread and records every run in SQLite.
//!
//! - [`protocol`]: the messages (`docs/protocol.md` documents them).
//! - [`lease`]: the operator lease and its token.
//! - [`safety`]: limit checks and the heartbeat watchdog.
//! - [`control`]: the control loop thread.
//! - [`runlog`]: the SQLite run log.
//! - [`server`]: axum, the hub, telemetry fan-out.
//! - [`rig_select`]: `--rig` specifications to rigs.
//!
//! Units as in the core: cm, rad, s; telemetry timing in µs, wall-clock times in Unix s (ms
//! where the field says so).

pub mod access;
pub mod control;
pub mod lease;
pub mod listen;
pub mod protocol;
pub mod rig_select;
pub mod runlog;
pub mod safety;
pub mod server;

pub use server::{Bridge, BridgeConfig, BridgeError, BridgeStats};
