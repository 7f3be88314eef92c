//! The WebSocket protocol: every message a client sends ([`Command`]) and every message the
//! bridge sends ([`ServerMessage`]), as serde types. Each message is one JSON text frame with a
//! `type` field; `docs/protocol.md` has an example of each.
//!
//! Versioning: the bridge speaks exactly [`PROTOCOL_VERSION`], announced in the [`Hello`].
//! Adding a message type, an event, an error code or an optional field keeps the version;
//! removing or renaming anything, or changing a unit or a meaning, bumps it. Clients ignore
//! fields and events they do not know.

use cdcr_core::kinematics::RobotGeometry;
use cdcr_rig::imu::ImuReading;
use cdcr_rig::rig::{FaultKind, RigHealth, RigLimits, StopReport};
use cdcr_rig::servo::ServoReading;
use serde::{Deserialize, Serialize};

use crate::lease::ClientId;

/// The protocol version this build speaks.
pub const PROTOCOL_VERSION: u32 = 1;

/// Largest client message the bridge reads, bytes. Larger messages get an
/// [`ErrorCode::TooLarge`] reply and change nothing.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024;

/// Largest WebSocket message the transport accepts at all, bytes: beyond it the connection is
/// closed (a guard against memory exhaustion, far above any real command).
pub const MAX_FRAME_BYTES: usize = 1024 * 1024;

/// A client message: an optional request `id`, echoed in the reply, and the command.
#[derive(Clone, Debug, PartialEq)]
pub struct ClientMessage {
    /// The client's request id, echoed in the [`ServerMessage::Ack`] or
    /// [`ServerMessage::Error`] that answers it.
    pub id: Option<u64>,
    /// What the client asks for.
    pub command: Command,
}

/// What a client can ask for. Viewers may send [`AcquireLease`](Command::AcquireLease),
/// [`Heartbeat`](Command::Heartbeat), [`SetTelemetryRate`](Command::SetTelemetryRate) and
/// [`EStop`](Command::EStop); everything else needs the operator lease.
///
/// Read by [`ClientMessage::parse`] (not by serde's `Deserialize`: the parse reads each
/// message once and keeps a configuration's bytes as they came); written with `Serialize`.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Command {
    /// Become the operator. Needs the operator token, here or as the `token` query parameter of
    /// the WebSocket URL; takes the lease over from another operator.
    AcquireLease {
        /// The operator token (`None`: the one given in the URL).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        token: Option<String>,
    },
    /// Give the lease up (the rig is stopped first).
    ReleaseLease,
    /// Run an experiment on the rig: the page's configuration (the core's `ExperimentConfig`
    /// JSON, `version` included). Its `plant` section is the browser's simulation and is not
    /// used by the rig.
    StartExperiment {
        /// The configuration, the bytes it came as (read into the core's `ExperimentConfig`
        /// once, by the bridge's server; stored in the run log and forwarded as they are).
        config: ConfigJson,
    },
    /// Move to a joint target at bounded joint rates.
    Jog {
        /// Target bend `θ`, rad, in `[0, θ_max]`.
        theta: f64,
        /// Target bending-plane angle `α`, rad (reached the short way round).
        alpha: f64,
    },
    /// Commission the rig: tension the cables pair by pair, find the spool zeros at the
    /// straight, pretensioned pose and check the IMU's tilt (the rig crate's
    /// `cdcr_rig::commission`), with [`Event::Commission`] progress; the zeros are then in use
    /// and, if the bridge was given `--rig-config FILE`, stored there (the previous file kept as
    /// `FILE.bak`). A stop, an e-stop, a lost operator or any limit aborts it: every drive is
    /// disabled and the e-stop latches. Operator only. Added within protocol 1.
    Commission,
    /// Controlled stop: the rig holds where it is; a running experiment ends as `stopped`.
    Stop,
    /// Emergency stop: every actuator disabled at once; latched until
    /// [`ResetEStop`](Command::ResetEStop). Any client may send it.
    #[serde(rename = "estop")]
    EStop,
    /// Clear a latched e-stop and re-enable the rig (operator only).
    #[serde(rename = "reset_estop")]
    ResetEStop,
    /// The operator's keep-alive: without a message from the operator for the heartbeat
    /// timeout, the rig stops and the lease is released.
    Heartbeat,
    /// This client's telemetry rate, Hz: 0 pauses it; at most the bridge's publishing rate.
    SetTelemetryRate {
        /// Messages per second.
        hz: f64,
    },
}

impl Command {
    /// The `type` of every command, as sent on the wire.
    pub const TYPES: [&'static str; 10] = [
        "acquire_lease",
        "release_lease",
        "start_experiment",
        "jog",
        "commission",
        "stop",
        "estop",
        "reset_estop",
        "heartbeat",
        "set_telemetry_rate",
    ];

    /// The fields a command of type `kind` may have besides `type` and `id`; `None` for a type
    /// this protocol does not have.
    #[must_use]
    pub fn fields(kind: &str) -> Option<&'static [&'static str]> {
        Some(match kind {
            "acquire_lease" => &["token"],
            "start_experiment" => &["config"],
            "jog" => &["theta", "alpha"],
            "set_telemetry_rate" => &["hz"],
            "release_lease" | "commission" | "stop" | "estop" | "reset_estop" | "heartbeat" => &[],
            _ => return None,
        })
    }

    /// The command of type `kind` from its fields (checked against [`fields`](Self::fields)
    /// by the caller), each read from the text it came as.
    fn from_fields(
        kind: &str,
        fields: &std::collections::BTreeMap<String, &serde_json::value::RawValue>,
    ) -> Result<Self, String> {
        fn read<T: serde::de::DeserializeOwned>(
            fields: &std::collections::BTreeMap<String, &serde_json::value::RawValue>,
            name: &str,
        ) -> Result<Option<T>, String> {
            fields
                .get(name)
                .map(|raw| serde_json::from_str(raw.get()).map_err(|e| format!("{name}: {e}")))
                .transpose()
        }
        let need = |name: &str| format!("missing field `{name}`");
        Ok(match kind {
            "acquire_lease" => Command::AcquireLease {
                token: read::<Option<String>>(fields, "token")?.flatten(),
            },
            "release_lease" => Command::ReleaseLease,
            "start_experiment" => Command::StartExperiment {
                config: ConfigJson(
                    fields
                        .get("config")
                        .map(|raw| (*raw).to_owned())
                        .ok_or_else(|| need("config"))?,
                ),
            },
            "jog" => Command::Jog {
                theta: read(fields, "theta")?.ok_or_else(|| need("theta"))?,
                alpha: read(fields, "alpha")?.ok_or_else(|| need("alpha"))?,
            },
            "commission" => Command::Commission,
            "stop" => Command::Stop,
            "estop" => Command::EStop,
            "reset_estop" => Command::ResetEStop,
            "heartbeat" => Command::Heartbeat,
            "set_telemetry_rate" => Command::SetTelemetryRate {
                hz: read(fields, "hz")?.ok_or_else(|| need("hz"))?,
            },
            other => return Err(format!("unknown message type {other:?}")),
        })
    }

    /// The command's `type`.
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Command::AcquireLease { .. } => "acquire_lease",
            Command::ReleaseLease => "release_lease",
            Command::StartExperiment { .. } => "start_experiment",
            Command::Jog { .. } => "jog",
            Command::Commission => "commission",
            Command::Stop => "stop",
            Command::EStop => "estop",
            Command::ResetEStop => "reset_estop",
            Command::Heartbeat => "heartbeat",
            Command::SetTelemetryRate { .. } => "set_telemetry_rate",
        }
    }

    /// Whether a viewer (a client without the lease) may send it.
    #[must_use]
    pub fn viewer_allowed(&self) -> bool {
        matches!(
            self,
            Command::AcquireLease { .. }
                | Command::Heartbeat
                | Command::SetTelemetryRate { .. }
                | Command::EStop
        )
    }
}

/// A configuration inside a message, kept as the JSON text it came as: the message's parse
/// finds its extent and checks its syntax, nothing more (the core reads it, once).
#[derive(Clone, Debug, Serialize)]
#[serde(transparent)]
pub struct ConfigJson(Box<serde_json::value::RawValue>);

impl ConfigJson {
    /// The JSON text, exactly as the client sent it.
    #[must_use]
    pub fn get(&self) -> &str {
        self.0.get()
    }

    /// Wraps JSON text.
    ///
    /// # Errors
    /// Text that is not one JSON value.
    pub fn from_text(text: impl Into<String>) -> Result<Self, serde_json::Error> {
        serde_json::value::RawValue::from_string(text.into()).map(Self)
    }
}

/// For clients of this crate reading the bridge's messages (the text comes back written
/// compactly): serde's tagged enums hand a field over as a parsed value, not as text.
impl<'de> Deserialize<'de> for ConfigJson {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let value = serde_json::Value::deserialize(d)?;
        Self::from_text(value.to_string()).map_err(serde::de::Error::custom)
    }
}

impl PartialEq for ConfigJson {
    fn eq(&self, other: &Self) -> bool {
        self.get() == other.get()
    }
}

/// Why a client message was not understood.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseError {
    /// Over [`MAX_MESSAGE_BYTES`].
    #[error("message of {size} bytes is over the limit of {limit} bytes")]
    TooLarge {
        /// The message's size, bytes.
        size: usize,
        /// The limit, bytes.
        limit: usize,
    },
    /// Not JSON, not an object, or a known type with the wrong fields.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// A `type` this protocol version does not have.
    #[error("unknown message type {0:?}")]
    UnknownType(String),
}

impl ParseError {
    /// The error code sent back for it.
    #[must_use]
    pub fn code(&self) -> ErrorCode {
        match self {
            ParseError::TooLarge { .. } => ErrorCode::TooLarge,
            ParseError::Malformed(_) => ErrorCode::Malformed,
            ParseError::UnknownType(_) => ErrorCode::UnknownType,
        }
    }
}

/// What could be read of a message that failed to parse: its id, if it had one, for the reply.
#[derive(Clone, Debug, PartialEq)]
pub struct Rejected {
    /// The request id, if the message was JSON with an integer `id`.
    pub id: Option<u64>,
    /// Why it was rejected.
    pub error: ParseError,
}

impl ClientMessage {
    /// Parses one text message.
    ///
    /// # Errors
    /// [`Rejected`] with the reason and, where it could be read, the request id.
    pub fn parse(text: &str) -> Result<Self, Rejected> {
        if text.len() > MAX_MESSAGE_BYTES {
            return Err(Rejected {
                id: None,
                error: ParseError::TooLarge {
                    size: text.len(),
                    limit: MAX_MESSAGE_BYTES,
                },
            });
        }
        // One pass over the message: its fields, each kept as the text it came as.
        let mut fields: std::collections::BTreeMap<String, &serde_json::value::RawValue> =
            serde_json::from_str(text).map_err(|e| Rejected {
                id: None,
                error: ParseError::Malformed(if e.is_data() {
                    "a message is a JSON object".into()
                } else {
                    e.to_string()
                }),
            })?;
        let id = match fields.remove("id").map(serde_json::value::RawValue::get) {
            None | Some("null") => None,
            Some(raw) => Some(raw.parse::<u64>().map_err(|_| Rejected {
                id: None,
                error: ParseError::Malformed(format!(
                    "id must be a non-negative integer, got {raw}"
                )),
            })?),
        };
        let reject = |error| Rejected { id, error };
        let kind: String = match fields.remove("type") {
            Some(raw) => serde_json::from_str(raw.get())
                .map_err(|_| reject(ParseError::Malformed("type must be a string".into())))?,
            None => return Err(reject(ParseError::Malformed("no type field".into()))),
        };
        let Some(known) = Command::fields(&kind) else {
            return Err(reject(ParseError::UnknownType(kind)));
        };
        if let Some(field) = fields.keys().find(|f| !known.contains(&f.as_str())) {
            return Err(reject(ParseError::Malformed(format!(
                "{kind}: unknown field {field:?}"
            ))));
        }
        let command = Command::from_fields(&kind, &fields)
            .map_err(|e| reject(ParseError::Malformed(format!("{kind}: {e}"))))?;
        Ok(Self { id, command })
    }
}

/// Everything the bridge sends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// The first message on every connection.
    Hello(Hello),
    /// The rig's state, at the client's telemetry rate.
    Telemetry(Box<Telemetry>),
    /// A command was accepted.
    Ack {
        /// The command's request id.
        id: Option<u64>,
        /// The command's `type`.
        command: String,
        /// The run started by a `start_experiment`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        run: Option<i64>,
    },
    /// A message was refused; nothing changed.
    Error {
        /// The request id, if the message had a readable one.
        id: Option<u64>,
        /// A machine-readable reason.
        code: ErrorCode,
        /// A human-readable reason, with the numbers involved.
        reason: String,
    },
    /// Something happened that every client should know.
    Event(Event),
}

impl ServerMessage {
    /// The message as JSON text.
    #[must_use]
    pub fn to_json(&self) -> String {
        // Serialising these types cannot fail: no maps with non-string keys, no custom
        // serialisers; non-finite floats become null.
        serde_json::to_string(self).unwrap_or_else(|e| {
            format!(r#"{{"type":"error","id":null,"code":"internal","reason":"{e}"}}"#)
        })
    }
}

/// Machine-readable reasons of an [`ServerMessage::Error`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum ErrorCode {
    /// Not JSON, not an object, or a known type with the wrong fields.
    Malformed,
    /// Over [`MAX_MESSAGE_BYTES`].
    TooLarge,
    /// A type this protocol version does not have.
    UnknownType,
    /// A binary frame: the protocol is text only.
    Binary,
    /// The command needs the operator lease.
    NotOperator,
    /// No operator token, or the wrong one.
    BadToken,
    /// Too many wrong tokens from this address: token attempts are refused for a while (the
    /// right token too); watching and the e-stop are not affected.
    TokenLocked,
    /// The e-stop is latched: reset it first.
    EstopLatched,
    /// A target or a configuration outside the rig's limits.
    OutOfRange,
    /// An experiment configuration the core refuses.
    InvalidConfig,
    /// The rig refused or failed.
    Rig,
    /// The control loop did not answer in time, or its queue is full, or a run is in
    /// progress.
    Busy,
    /// The experiment's controller step, measured on the bridge's machine, does not fit its
    /// period.
    TooSlow,
    /// The rig's spool zeros are unknown since power-up (relative encoders): commission it
    /// first (`commission`). Added within protocol 1.
    ZeroUnknown,
    /// The bridge is shutting down.
    ShuttingDown,
    /// A bug in the bridge.
    Internal,
}

/// The rig as the hello describes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigInfo {
    /// The rig kind, e.g. `sim`, `socketcan:can0`.
    pub kind: String,
    /// The limits every command is checked against.
    pub limits: RigLimits,
    /// The geometry the rig's estimator and cable mapping assume.
    pub geometry: RobotGeometry,
    /// Whether telemetry carries the true state (simulated rigs).
    pub has_truth: bool,
}

/// The first message on every connection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// `cdcr-bridge` and its version.
    pub server: String,
    /// This connection's id (as in `operator` fields).
    pub client_id: ClientId,
    /// `viewer` or `operator`.
    pub role: Role,
    /// The rig.
    pub rig: RigInfo,
    /// What this bridge can do: `experiment`, `jog`, `commission`, `stop`, `estop`,
    /// `telemetry_rate`, `run_log`, and `truth` on a simulated rig.
    pub capabilities: Vec<String>,
    /// The operator's heartbeat timeout, ms.
    pub heartbeat_timeout_ms: u64,
    /// The telemetry rate this client starts at, Hz.
    pub telemetry_hz: f64,
    /// The highest telemetry rate, Hz.
    pub telemetry_max_hz: f64,
    /// [`MAX_MESSAGE_BYTES`].
    pub max_message_bytes: usize,
    /// The operator's client id, if there is one.
    pub operator: Option<ClientId>,
    /// Whether the e-stop is latched.
    pub estop_latched: bool,
    /// The controller names `start_experiment` accepts.
    pub controllers: Vec<String>,
    /// Why the e-stop is latched (a failed start-up, a device fault, a client), if it is.
    /// Added within protocol 1.
    #[serde(default)]
    pub estop_reason: Option<String>,
    /// What the rig's start-up found that a user should know: objects its drives lack, a
    /// missing watchdog, retried transfers. Added within protocol 1.
    #[serde(default)]
    pub notes: Vec<String>,
}

/// A client's role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Read-only.
    Viewer,
    /// Holds the lease.
    Operator,
}

/// What the control loop is doing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Holding position.
    #[default]
    Idle,
    /// Moving to a jog target.
    Jog,
    /// Running an experiment.
    Experiment,
    /// Commissioning (tensioning the cables, finding the zeros). Added within protocol 1.
    Commission,
    /// E-stopped: actuators disabled, latched.
    Estopped,
}

/// The run in progress.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunProgress {
    /// The run's id in the run log.
    pub id: i64,
    /// The step being taken, from 0.
    pub k: u64,
    /// Steps in the whole run.
    pub steps: u64,
    /// The task's name.
    pub task: String,
    /// The controller's name.
    pub controller: String,
    /// Mean tracking error so far, cm.
    pub mean_error_cm: f64,
}

/// One servo's status.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ServoStatus {
    /// Position, motor turns.
    pub position_turns: f64,
    /// Speed, motor turns/s.
    pub speed_turns_s: f64,
    /// Motor current, A, where the drive reports it.
    pub current_a: Option<f64>,
    /// Enabled and following targets.
    pub enabled: bool,
    /// Raw alarm or fault bits, 0 if none.
    pub alarms: u32,
}

impl From<&ServoReading> for ServoStatus {
    fn from(r: &ServoReading) -> Self {
        Self {
            position_turns: r.position,
            speed_turns_s: r.speed,
            current_a: r.current,
            enabled: r.enabled,
            alarms: r.alarms,
        }
    }
}

/// The IMU's latest output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImuStatus {
    /// Orientation `[w, x, y, z]`, unit quaternion.
    pub quaternion: Option<[f64; 4]>,
    /// Acceleration including gravity, sensor frame, m/s².
    pub acceleration: Option<[f64; 3]>,
    /// Angular rate, sensor frame, rad/s.
    pub rate_of_turn: Option<[f64; 3]>,
    /// Status word.
    pub status: Option<u32>,
    /// Age of the reading, s.
    pub age_s: Option<f64>,
}

impl ImuStatus {
    /// The wire form of a reading of age `age` (s).
    #[must_use]
    pub fn new(r: &ImuReading, age: Option<f64>) -> Self {
        Self {
            quaternion: r.quaternion,
            acceleration: r.acceleration,
            rate_of_turn: r.rate_of_turn,
            status: r.status,
            age_s: age,
        }
    }
}

/// The controller's last step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SolverStatus {
    /// Wall time of the controller step, µs.
    pub time_us: f64,
    /// Optimiser iterations.
    pub iterations: u32,
    /// The optimiser's cost at its solution.
    pub cost: f64,
}

/// The control loop's timing. Lateness is how long after its deadline a tick started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopStatus {
    /// The loop's period now, s.
    pub period_s: f64,
    /// Ticks since the bridge started.
    pub ticks: u64,
    /// Ticks whose work ended after the next tick's deadline.
    pub deadline_misses: u64,
    /// Lateness of the last tick, µs.
    pub late_us: f64,
    /// Median lateness since start, µs.
    pub late_p50_us: f64,
    /// 99th-percentile lateness since start, µs.
    pub late_p99_us: f64,
    /// Largest lateness since start, µs.
    pub late_max_us: f64,
    /// Work time of the last tick (sample, controller, command), µs.
    pub busy_us: f64,
    /// 99th-percentile work time since start, µs.
    pub busy_p99_us: f64,
    /// Whether the loop runs under the real-time scheduler (`SCHED_FIFO`).
    #[serde(default)]
    pub realtime: bool,
}

/// The rig's state at one control tick.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Telemetry sequence number (per bridge, gaps where a client was too slow).
    pub seq: u64,
    /// When the bridge sent it, Unix time, ms.
    pub sent_at_ms: f64,
    /// The control tick it describes.
    pub tick: u64,
    /// Rig time, s.
    pub rig_time_s: f64,
    /// What the loop is doing.
    pub mode: Mode,
    /// The run in progress.
    pub run: Option<RunProgress>,
    /// The estimate `[x, y, z, θ, α]`, cm and rad.
    pub estimate: [f64; 5],
    /// The true state on a simulated rig, cm and rad.
    pub truth: Option<[f64; 5]>,
    /// The reference `s_d(k)` of the running experiment, cm and rad.
    pub reference: Option<[f64; 5]>,
    /// The jog target `[θ, α]`, rad.
    pub jog_target: Option<[f64; 2]>,
    /// The joint rates commanded this tick `[θ̇, α̇]`, rad/s.
    pub control: [f64; 2],
    /// Tip distance to the reference, cm (the true state where known, else the estimate).
    pub tracking_error_cm: Option<f64>,
    /// Cable length changes from the encoders, cm.
    pub cables_cm: [f64; 4],
    /// Cable targets last commanded, cm.
    pub cable_targets_cm: [f64; 4],
    /// The four servos.
    pub servos: [ServoStatus; 4],
    /// The IMU.
    pub imu: Option<ImuStatus>,
    /// The controller's step.
    pub solver: Option<SolverStatus>,
    /// Loop timing.
    #[serde(rename = "loop")]
    pub loop_timing: LoopStatus,
    /// Whether the e-stop is latched.
    pub estop_latched: bool,
    /// The operator's client id.
    pub operator: Option<ClientId>,
    /// Connected clients.
    pub clients: usize,
    /// The last fault, until the next motion command.
    pub fault: Option<String>,
    /// Why the e-stop is latched, if it is. Added within protocol 1.
    #[serde(default)]
    pub estop_reason: Option<String>,
    /// Each device's health, the faults since the last enable, the latest stop of every drive
    /// and the frames nobody claimed (`null` from a rig that does not watch its devices).
    /// Added within protocol 1.
    #[serde(default)]
    pub health: Option<RigHealth>,
    /// The rig's start-up notes (as in the hello). Added within protocol 1.
    #[serde(default)]
    pub notes: Vec<String>,
    /// Whether the rig's spool zeros are known (absolute encoders, a simulated rig, or
    /// commissioned since the bridge opened it); jogs and experiments are refused until they
    /// are. Added within protocol 1: `null` from a bridge that does not say.
    #[serde(default)]
    pub zero_known: Option<bool>,
}

/// Something every client is told about.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
#[non_exhaustive]
pub enum Event {
    /// The lease changed hands.
    Lease {
        /// The new operator, if any.
        operator: Option<ClientId>,
        /// `acquired`, `taken_over`, `released`, `heartbeat_timeout`, `disconnected`.
        reason: String,
    },
    /// A run started.
    RunStarted {
        /// Its id.
        run: i64,
        /// Task name.
        task: String,
        /// Controller name.
        controller: String,
        /// Control steps.
        steps: u64,
        /// Control period, s.
        period_s: f64,
        /// The configuration it runs (the core's `ExperimentConfig` JSON, as the bridge
        /// accepted it), so that every client can simulate the same experiment beside the rig.
        /// Added within protocol 1: `null` from a bridge that does not send it. Sent as the
        /// bytes the operator's client sent.
        #[serde(default)]
        config: Option<ConfigJson>,
    },
    /// A run ended.
    RunFinished {
        /// Its id.
        run: i64,
        /// `completed`, `stopped`, `estopped`, `fault`, `aborted`.
        status: String,
        /// Steps taken.
        steps: u64,
        /// Mean tracking error, cm.
        mean_error_cm: f64,
    },
    /// A controlled stop.
    Stopped {
        /// `command`, `heartbeat_timeout`, `disconnected`, `lease_released`, `fault`.
        reason: String,
    },
    /// The e-stop was triggered and is latched.
    Estop {
        /// Who: a client id, or none for the bridge itself.
        by: Option<ClientId>,
        /// From the command reaching the control loop to the actuators disabled, µs.
        latency_us: f64,
        /// Why, for a bridge-initiated e-stop.
        reason: String,
    },
    /// The e-stop was reset; the rig is enabled again.
    EstopReset {
        /// Who reset it.
        by: Option<ClientId>,
    },
    /// The rig or a safety check failed.
    Fault {
        /// What happened.
        reason: String,
        /// The device that failed, for a device fault (the rig has stopped every drive and
        /// the e-stop is latched). Added within protocol 1.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        device: Option<String>,
        /// What kind of device fault. Added within protocol 1.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        kind: Option<FaultKind>,
        /// When the bridge detected it, Unix time, s. Added within protocol 1.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        at_unix_s: Option<f64>,
    },
    /// A stop of every drive is over: what each drive was sent and confirmed. Added within
    /// protocol 1.
    StopReport {
        /// The report.
        report: StopReport,
        /// When it ended, Unix time, s.
        at_unix_s: f64,
    },
    /// A jog reached its target.
    JogDone {
        /// The target `[θ, α]`, rad.
        target: [f64; 2],
    },
    /// Commissioning's progress (at most 10 a second, and at every change of stage): the rig
    /// crate's `CommissionProgress` (`stage`, `detail`, `fraction`, `elapsed_s`, `cables_cm`,
    /// `currents_a`, `loads_a`, `tight`, `moves`, `tilt`). Added within protocol 1.
    Commission {
        /// The progress.
        progress: serde_json::Value,
    },
    /// Commissioning finished: the zeros are in use. Added within protocol 1.
    CommissionDone {
        /// The rig crate's `CommissionResult` (`zeros`, `previous_zeros`, `slack_cm`,
        /// `loads_a`, `pretension_a`, `tilt`, `imu_misalignment_deg`, `mounting`,
        /// `alignment_advice`, `duration_s`, …).
        result: serde_json::Value,
        /// The rig configuration file the zeros were stored in (`--rig-config`), if any.
        saved: Option<String>,
        /// The previous version of that file, kept.
        previous: Option<String>,
        /// Why they were not stored, if they were not (no `--rig-config`, a write error): they
        /// are in use until the bridge stops.
        not_saved: Option<String>,
    },
    /// Commissioning stopped before the end: every drive was disabled and the e-stop is
    /// latched; the zeros in use before are back. Added within protocol 1.
    CommissionFailed {
        /// `never_tightens`, `over_current`, `tilt`, `unbalanced`, `cancelled`, … (the rig
        /// crate's `CommissionError::code`).
        code: String,
        /// What happened, with the figures.
        reason: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse_with_and_without_ids() {
        let m = ClientMessage::parse(r#"{"type":"jog","id":4,"theta":1.0,"alpha":0.5}"#).unwrap();
        assert_eq!(m.id, Some(4));
        assert_eq!(
            m.command,
            Command::Jog {
                theta: 1.0,
                alpha: 0.5
            }
        );
        let m = ClientMessage::parse(r#"{"type":"estop"}"#).unwrap();
        assert_eq!((m.id, m.command), (None, Command::EStop));
        let m = ClientMessage::parse(r#"{"type":"acquire_lease"}"#).unwrap();
        assert_eq!(m.command, Command::AcquireLease { token: None });
        for name in Command::TYPES {
            // Every listed type is a real variant: a bare message fails only on missing fields.
            match ClientMessage::parse(&format!(r#"{{"type":"{name}"}}"#)) {
                Ok(m) => assert_eq!(m.command.name(), name),
                Err(r) => assert_eq!(r.error.code(), ErrorCode::Malformed, "{name}"),
            }
        }
    }

    #[test]
    fn bad_messages_are_told_apart() {
        let code = |s: &str| ClientMessage::parse(s).unwrap_err().error.code();
        assert_eq!(code("{not json"), ErrorCode::Malformed);
        assert_eq!(code("[1,2]"), ErrorCode::Malformed);
        assert_eq!(code(r#"{"id":1}"#), ErrorCode::Malformed);
        assert_eq!(code(r#"{"type":"dance"}"#), ErrorCode::UnknownType);
        assert_eq!(
            code(r#"{"type":"jog","theta":"far"}"#),
            ErrorCode::Malformed
        );
        assert_eq!(
            code(r#"{"type":"stop","extra":1}"#),
            ErrorCode::Malformed,
            "unknown fields are refused"
        );
        assert_eq!(
            code(r#"{"type":"jog","theta":1,"alpha":0,"speed":9}"#),
            ErrorCode::Malformed
        );
        assert!(ClientMessage::parse(r#"{"type":"acquire_lease","token":null}"#).is_ok());
        let big = format!(r#"{{"type":"heartbeat","pad":"{}"}}"#, "x".repeat(70_000));
        assert_eq!(code(&big), ErrorCode::TooLarge);
        let r = ClientMessage::parse(r#"{"type":"dance","id":9}"#).unwrap_err();
        assert_eq!(r.id, Some(9), "the id is echoed even for an unknown type");
    }

    #[test]
    fn a_configuration_is_kept_as_the_text_it_came_as() {
        let config = r#"{ "version": 2,  "seed": 7 }"#;
        let m = ClientMessage::parse(&format!(
            r#"{{"type":"start_experiment","id":3,"config":{config}}}"#
        ))
        .unwrap();
        let Command::StartExperiment { config: json } = &m.command else {
            panic!("{m:?}");
        };
        assert_eq!(json.get(), config, "the bytes, spaces and all");
        // Written back as it came, inside the message.
        let written = serde_json::to_string(&m.command).unwrap();
        assert!(written.contains(config), "{written}");
        // Fields are checked against the type's own, whatever their value.
        let code = |s: &str| ClientMessage::parse(s).unwrap_err().error.code();
        assert_eq!(
            code(r#"{"type":"start_experiment","config":{},"confg":null}"#),
            ErrorCode::Malformed
        );
        assert_eq!(code(r#"{"type":"start_experiment"}"#), ErrorCode::Malformed);
        assert_eq!(
            code(r#"{"type":"start_experiment","config":{"#),
            ErrorCode::Malformed
        );
        assert_eq!(code(r#"{"type":7}"#), ErrorCode::Malformed);
        assert_eq!(
            code(r#"{"type":"jog","id":-1,"theta":1,"alpha":0}"#),
            ErrorCode::Malformed
        );
    }

    #[test]
    fn server_messages_round_trip() {
        let messages = [
            ServerMessage::Ack {
                id: Some(1),
                command: "jog".into(),
                run: None,
            },
            ServerMessage::Error {
                id: None,
                code: ErrorCode::NotOperator,
                reason: "x".into(),
            },
            ServerMessage::Event(Event::Lease {
                operator: Some(3),
                reason: "acquired".into(),
            }),
            ServerMessage::Telemetry(Box::default()),
        ];
        for m in messages {
            let text = m.to_json();
            let back: ServerMessage = serde_json::from_str(&text).unwrap();
            assert_eq!(back, m, "{text}");
        }
        let text = ServerMessage::Event(Event::Estop {
            by: None,
            latency_us: 1.0,
            reason: "r".into(),
        })
        .to_json();
        assert!(text.contains(r#""type":"event""#) && text.contains(r#""event":"estop""#));
    }
}
