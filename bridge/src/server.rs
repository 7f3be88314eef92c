//! The HTTP side: axum serves the built page, `/ws` (the protocol), `/runs` and
//! `/runs/{id}.json`, `.csv` and `.mcap`; the hub keeps the clients, the lease and the fan-out of
//! telemetry and events.
//!
//! Each connection has a reader (this module's `connection`) and a writer task. The writer
//! sends the connection's replies and events from a bounded queue first, then telemetry from a
//! `tokio::sync::broadcast` ring of [`BridgeConfig::telemetry_buffer`] messages: a client too
//! slow to keep up skips the oldest telemetry (memory stays flat), and a client whose reply
//! queue fills is disconnected.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, Extension, Path, Query, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Router, middleware};
use cdcr_core::experiment::{ConfigError, ControllerSpec, ExperimentConfig};
use cdcr_rig::rig::Rig;
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use tokio::sync::{Notify, broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;

use crate::access::{AccessPolicy, LogOnce, Throttle};
use crate::control::{
    self, ControlCommand, ControlConfig, ControlError, ControlReply, ControlRequest, ControlShared,
    Input,
};
use crate::lease::{Acquired, ClientId, Lease, LeaseError, Token};
use crate::listen::{self, Conn, Limits, ListenStats};
use crate::protocol::{
    ClientMessage, Command, ErrorCode, Event, Hello, MAX_FRAME_BYTES, MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION, RigInfo, Role, ServerMessage, Telemetry,
};
use crate::runlog::{self, AuditRow, RunLog, RunLogError, RunLogWriter, unix_now};
use crate::safety::{DEFAULT_HEARTBEAT_TIMEOUT_MS, SafetyPolicy};

/// Everything the bridge is started with.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// Where to listen (port 0: any free port).
    pub bind: SocketAddr,
    /// The operator token.
    pub token: Token,
    /// The run log's database file.
    pub db: PathBuf,
    /// How much of the run log to keep (`--keep-runs`, `--max-db-size`; default: everything).
    pub retention: runlog::Retention,
    /// The built page to serve at `/` (`None`: no page).
    pub web_dir: Option<PathBuf>,
    /// The operator's heartbeat timeout.
    pub heartbeat_timeout: Duration,
    /// The rate telemetry is published at, and each client's highest, Hz.
    pub telemetry_hz: f64,
    /// Telemetry messages buffered for a slow client before the oldest are dropped.
    pub telemetry_buffer: usize,
    /// Replies and events buffered for a client before it is disconnected.
    pub client_queue: usize,
    /// The kernel send buffer of each connection, bytes (`None`: the system's default). A
    /// small one keeps a slow client's telemetry fresh: the bridge drops old messages instead
    /// of the kernel holding seconds of them.
    pub tcp_send_buffer: Option<usize>,
    /// The control loop's settings.
    pub control: ControlConfig,
    /// Origins a WebSocket upgrade may come from besides the bridge's own page
    /// (`--allow-origin`, e.g. `https://lab.example.org`).
    pub allow_origins: Vec<String>,
    /// Host names the bridge answers to besides IP literals and `localhost` (`--allow-host`).
    pub allow_hosts: Vec<String>,
    /// How long token attempts from an address are refused after
    /// [`Throttle::MAX_FAILURES`] wrong tokens.
    pub token_lockout: Duration,
    /// Connection caps and timeouts.
    pub limits: Limits,
    /// A PEM certificate chain and its private key: serve `https://` and `wss://`.
    pub tls: Option<(PathBuf, PathBuf)>,
    /// The class code viewers need to watch and e-stop when the bind address is not loopback
    /// (ignored on a loopback bind).
    pub viewer_code: Option<Token>,
}

impl BridgeConfig {
    /// The defaults: loopback port 8080, `cdcr-runs.sqlite`, the page in `web/`, 300 ms
    /// heartbeat timeout, telemetry at 50 Hz.
    #[must_use]
    pub fn new(token: Token) -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token,
            db: PathBuf::from("cdcr-runs.sqlite"),
            retention: runlog::Retention::KEEP_ALL,
            web_dir: Some(PathBuf::from("web")),
            heartbeat_timeout: Duration::from_millis(DEFAULT_HEARTBEAT_TIMEOUT_MS),
            telemetry_hz: 50.0,
            telemetry_buffer: 8,
            client_queue: 256,
            tcp_send_buffer: None,
            control: ControlConfig::default(),
            allow_origins: Vec::new(),
            allow_hosts: Vec::new(),
            token_lockout: Duration::from_secs(60),
            limits: Limits::default(),
            tls: None,
            viewer_code: None,
        }
    }
}

/// Why the bridge could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BridgeError {
    /// The run log.
    #[error(transparent)]
    RunLog(#[from] RunLogError),
    /// The socket or a thread.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// A setting out of range.
    #[error("invalid setting: {0}")]
    Config(String),
}

/// Counters for tests and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BridgeStats {
    /// Clients connected now.
    pub clients: usize,
    /// Telemetry messages skipped for slow clients, in all.
    pub telemetry_dropped: u64,
    /// Clients disconnected because their reply queue was full.
    pub kicked: u64,
    /// Connections closed to make room for new ones (a cap was reached).
    pub evicted: u64,
    /// New connections refused (every slot held by an established WebSocket).
    pub refused: u64,
}

struct ClientEntry {
    queue: mpsc::Sender<Utf8Bytes>,
    kick: Arc<Notify>,
    peer: SocketAddr,
}

struct HubState {
    lease: Lease,
    clients: HashMap<ClientId, ClientEntry>,
}

struct Hub {
    state: Mutex<HubState>,
    shared: Arc<ControlShared>,
    commands: std::sync::mpsc::Sender<Input>,
    telemetry: broadcast::Sender<Utf8Bytes>,
    runlog: RunLogWriter,
    db: PathBuf,
    rig: RigInfo,
    capabilities: Vec<String>,
    telemetry_hz: f64,
    heartbeat_timeout: Duration,
    client_queue: usize,
    next_client: AtomicU64,
    telemetry_dropped: AtomicU64,
    kicked: AtomicU64,
    shutdown: watch::Receiver<bool>,
    access: AccessPolicy,
    /// The class code, when the bind needs one.
    viewer_code: Option<Token>,
    operator_token: Token,
    throttle: Throttle,
    log_once: LogOnce,
    listen: Arc<ListenStats>,
}

/// Refused commands audited per connection and second at most; the rest are counted and the
/// count written with the next audited refusal (a flood is a few rows, not one each).
const AUDIT_REFUSALS_PER_S: u32 = 10;

/// A connection's budget of audited refusals.
#[derive(Debug)]
struct AuditGate {
    window: Instant,
    in_window: u32,
    suppressed: u64,
}

impl AuditGate {
    fn new() -> Self {
        Self {
            window: Instant::now(),
            in_window: 0,
            suppressed: 0,
        }
    }

    /// Whether to write this refusal, and how many were left out before it.
    fn admit(&mut self) -> Option<u64> {
        let now = Instant::now();
        if now.duration_since(self.window) >= Duration::from_secs(1) {
            self.window = now;
            self.in_window = 0;
        }
        if self.in_window >= AUDIT_REFUSALS_PER_S {
            self.suppressed += 1;
            return None;
        }
        self.in_window += 1;
        Some(std::mem::take(&mut self.suppressed))
    }
}

type Refusal = (ErrorCode, String);

/// How long a client waits for the control loop's answer to a command at most. The loop answers
/// within a period, or (a run's start) once its controller is measured; only a loop that has
/// stopped misses this.
pub const CONTROL_ANSWER: Duration = Duration::from_secs(10);

/// A command's outcome: now, or once the control loop answers.
enum Outcome {
    Now(Result<Option<i64>, Refusal>),
    Later(oneshot::Receiver<Result<ControlReply, ControlError>>),
}

/// The loop's answer, or why there is none.
async fn answer(
    pending: oneshot::Receiver<Result<ControlReply, ControlError>>,
) -> Result<ControlReply, Refusal> {
    match tokio::time::timeout(CONTROL_ANSWER, pending).await {
        Ok(Ok(Ok(reply))) => Ok(reply),
        Ok(Ok(Err(e))) => Err((e.code(), e.to_string())),
        Ok(Err(_)) => Err((
            ErrorCode::ShuttingDown,
            ControlError::ShuttingDown.to_string(),
        )),
        Err(_) => Err((
            ErrorCode::Busy,
            format!(
                "the control loop did not answer within {} s",
                CONTROL_ANSWER.as_secs()
            ),
        )),
    }
}

impl Hub {
    fn state(&self) -> MutexGuard<'_, HubState> {
        // A panic while holding the lock leaves consistent data (every update is one
        // assignment); keep serving.
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn send_to(&self, client: ClientId, message: &ServerMessage) {
        let text = Utf8Bytes::from(message.to_json());
        let state = self.state();
        if let Some(entry) = state.clients.get(&client) {
            self.enqueue(entry, text);
        }
    }

    fn broadcast(&self, message: &ServerMessage) {
        let text = Utf8Bytes::from(message.to_json());
        let state = self.state();
        for entry in state.clients.values() {
            self.enqueue(entry, text.clone());
        }
    }

    fn enqueue(&self, entry: &ClientEntry, text: Utf8Bytes) {
        if entry.queue.try_send(text).is_err() {
            // Not reading its replies: disconnect it rather than buffer without bound.
            self.kicked.fetch_add(1, Ordering::Relaxed);
            entry.kick.notify_one();
        }
    }

    /// Records a lease change: the loop's generation and the watchdog follow the holder.
    fn lease_changed(&self, state: &HubState) {
        self.shared
            .lease_generation
            .store(state.lease.generation(), Ordering::Release);
        if state.lease.holder().is_some() {
            self.shared.watchdog.feed(Instant::now());
        } else {
            self.shared.watchdog.disarm();
        }
    }

    /// Sends a command to the control loop; its outcome arrives on the returned receiver. A
    /// stop also raises the loop's interrupt, so that a long call on the rig gives up for it.
    fn send_command(
        &self,
        command: ControlCommand,
        generation: Option<u64>,
    ) -> Result<oneshot::Receiver<Result<ControlReply, ControlError>>, Refusal> {
        let (reply, outcome) = oneshot::channel();
        if command.is_stop() {
            self.shared.interrupt.store(true, Ordering::Release);
        }
        let request = ControlRequest {
            command,
            generation,
            received: Instant::now(),
            reply: Some(reply),
        };
        self.commands.send(Input::Command(request)).map_err(|_| {
            (
                ErrorCode::ShuttingDown,
                ControlError::ShuttingDown.to_string(),
            )
        })?;
        Ok(outcome)
    }

    /// Sends a command to the control loop and waits for its outcome (at most
    /// [`CONTROL_ANSWER`]).
    async fn control(
        &self,
        command: ControlCommand,
        generation: Option<u64>,
    ) -> Result<ControlReply, Refusal> {
        let outcome = self.send_command(command, generation)?;
        answer(outcome).await
    }

    /// Tells the loop to stop without waiting (the loop reports the stop as an event).
    fn stop_now(&self, reason: &str) {
        self.shared.interrupt.store(true, Ordering::Release);
        let _ = self.commands.send(Input::Command(ControlRequest {
            command: ControlCommand::Stop {
                reason: reason.to_owned(),
            },
            generation: None,
            received: Instant::now(),
            reply: None,
        }));
    }

    /// Writes a row of the audit trail.
    fn audit(
        &self,
        client: Option<ClientId>,
        peer: SocketAddr,
        action: &str,
        outcome: &str,
        detail: String,
    ) {
        self.runlog.audit(AuditRow {
            at: unix_now(),
            client,
            peer: peer.to_string(),
            action: action.to_owned(),
            outcome: outcome.to_owned(),
            detail,
        });
    }

    /// Audits a command's outcome: every command that moves the rig or changes the lease,
    /// and every refusal (at most [`AUDIT_REFUSALS_PER_S`] a second per connection).
    fn audit_outcome(
        &self,
        client: ClientId,
        peer: SocketAddr,
        action: &str,
        detail: &str,
        outcome: Result<(), &Refusal>,
        gate: &Mutex<AuditGate>,
    ) {
        match outcome {
            Ok(()) => self.audit(Some(client), peer, action, "ok", detail.to_owned()),
            Err((code, reason)) => {
                let admitted = gate
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .admit();
                if let Some(suppressed) = admitted {
                    let code = serde_json::to_value(code)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_owned))
                        .unwrap_or_default();
                    let mut text = format!(
                        "{detail}{}{reason}",
                        if detail.is_empty() { "" } else { ": " }
                    );
                    if suppressed > 0 {
                        text.push_str(&format!(
                            " ({suppressed} more refusals not written before this one)"
                        ));
                    }
                    self.audit(Some(client), peer, action, &code, text);
                }
            }
        }
    }

    fn lease_event(&self, operator: Option<ClientId>, reason: &str) {
        self.runlog
            .event("lease", format!("operator {operator:?}: {reason}"));
        self.broadcast(&ServerMessage::Event(Event::Lease {
            operator,
            reason: reason.to_owned(),
        }));
    }

    fn hello(&self, client: ClientId) -> ServerMessage {
        let operator = self.state().lease.holder();
        ServerMessage::Hello(Hello {
            protocol_version: PROTOCOL_VERSION,
            server: format!("cdcr-bridge {}", env!("CARGO_PKG_VERSION")),
            client_id: client,
            role: Role::Viewer,
            rig: self.rig.clone(),
            capabilities: self.capabilities.clone(),
            heartbeat_timeout_ms: u64::try_from(self.heartbeat_timeout.as_millis())
                .unwrap_or(u64::MAX),
            telemetry_hz: self.telemetry_hz,
            telemetry_max_hz: self.telemetry_hz,
            max_message_bytes: MAX_MESSAGE_BYTES,
            operator,
            estop_latched: self.shared.estop_latched.load(Ordering::Acquire),
            controllers: ControllerSpec::NAMES.map(str::to_owned).to_vec(),
            estop_reason: self.shared.estop_reason(),
            notes: self.shared.notes(),
        })
    }

    /// Handles one text message without waiting on the control loop: a command the loop must
    /// answer is answered by a task of its own when the loop does, so this connection's next
    /// message (a heartbeat, an e-stop) is read at once.
    async fn on_text(
        self: &Arc<Self>,
        client: ClientId,
        peer: SocketAddr,
        text: &str,
        url_token: Option<&str>,
        rate: &AtomicU64,
        gate: &Arc<Mutex<AuditGate>>,
    ) {
        let message = match ClientMessage::parse(text) {
            Err(rejected) => {
                self.send_to(
                    client,
                    &ServerMessage::Error {
                        id: rejected.id,
                        code: rejected.error.code(),
                        reason: rejected.error.to_string(),
                    },
                );
                return;
            }
            Ok(message) => message,
        };
        let name = message.command.name();
        let id = message.id;
        let audited = matches!(
            name,
            "acquire_lease"
                | "release_lease"
                | "start_experiment"
                | "jog"
                | "commission"
                | "stop"
                | "estop"
                | "reset_estop"
        );
        // A configuration is read here, once: the audit's detail and the run come from it.
        let start = match &message.command {
            Command::StartExperiment { config } => Some(ExperimentConfig::from_json(config.get())),
            _ => None,
        };
        let detail = command_detail(&message.command, start.as_ref());
        // An e-stop while latched is counted by the loop, not audited one by one.
        let repeated_estop = name == "estop" && self.shared.estop_latched.load(Ordering::Acquire);
        let reply = move |outcome: Result<Option<i64>, Refusal>| match outcome {
            Ok(run) => ServerMessage::Ack {
                id,
                command: name.to_owned(),
                run,
            },
            Err((code, reason)) => ServerMessage::Error { id, code, reason },
        };
        let audit =
            move |hub: &Hub, outcome: &Result<Option<i64>, Refusal>, gate: &Mutex<AuditGate>| {
                if audited && !(repeated_estop && outcome.is_ok()) {
                    let detail = match outcome {
                        Ok(Some(run)) => format!("{detail} run {run}"),
                        _ => detail.clone(),
                    };
                    hub.audit_outcome(
                        client,
                        peer,
                        name,
                        &detail,
                        outcome.as_ref().map(|_| ()),
                        gate,
                    );
                }
            };
        match self.execute(client, peer, message.command, start, url_token, rate) {
            Outcome::Now(outcome) => {
                audit(self, &outcome, gate);
                self.send_to(client, &reply(outcome));
            }
            Outcome::Later(pending) => {
                let hub = Arc::clone(self);
                let gate = Arc::clone(gate);
                tokio::spawn(async move {
                    let outcome = answer(pending).await.map(|r| match r {
                        ControlReply::RunStarted(id) => Some(id),
                        ControlReply::Done => None,
                    });
                    audit(&hub, &outcome, &gate);
                    hub.send_to(client, &reply(outcome));
                });
            }
        }
    }

    fn execute(
        &self,
        client: ClientId,
        peer: SocketAddr,
        command: Command,
        start: Option<Result<ExperimentConfig, ConfigError>>,
        url_token: Option<&str>,
        rate: &AtomicU64,
    ) -> Outcome {
        let (is_operator, generation) = {
            let state = self.state();
            (state.lease.is_operator(client), state.lease.generation())
        };
        if is_operator {
            self.shared.watchdog.feed(Instant::now());
        } else if !command.viewer_allowed() {
            return Outcome::Now(Err((
                ErrorCode::NotOperator,
                format!(
                    "{} needs the operator lease: send acquire_lease with the token",
                    command.name()
                ),
            )));
        }
        let later = |r: Result<oneshot::Receiver<_>, Refusal>| match r {
            Ok(pending) => Outcome::Later(pending),
            Err(refusal) => Outcome::Now(Err(refusal)),
        };
        match command {
            Command::AcquireLease { token } => {
                let presented = token.as_deref().or(url_token);
                let now = Instant::now();
                if let Err(locked) = self.throttle.check(peer.ip(), now) {
                    return Outcome::Now(Err((
                        ErrorCode::TokenLocked,
                        format!(
                            "too many wrong tokens from {}: token attempts are refused for {} s more (watching and e-stop still work)",
                            peer.ip(),
                            locked.remaining.as_secs().max(1)
                        ),
                    )));
                }
                let outcome = {
                    let mut state = self.state();
                    let outcome = state.lease.acquire(client, presented);
                    self.lease_changed(&state);
                    outcome
                };
                match outcome {
                    Ok(Acquired::Already) => {}
                    Ok(Acquired::Free) => self.lease_event(Some(client), "acquired"),
                    Ok(Acquired::TakenFrom(_)) => {
                        // A new operator starts from a robot at rest.
                        self.stop_now("taken_over");
                        self.lease_event(Some(client), "taken_over");
                    }
                    Err(e) => {
                        if e == LeaseError::WrongToken {
                            // Logged without the guess.
                            match self.throttle.failed(peer.ip(), now) {
                                Some(locked) => tracing::warn!(
                                    "{} wrong operator tokens from {}: its token attempts are refused for {} s",
                                    Throttle::MAX_FAILURES,
                                    peer.ip(),
                                    locked.remaining.as_secs()
                                ),
                                None => tracing::info!("a wrong operator token from {peer}"),
                            }
                        }
                        return Outcome::Now(Err((ErrorCode::BadToken, e.to_string())));
                    }
                }
                self.throttle.succeeded(peer.ip());
                Outcome::Now(Ok(None))
            }
            Command::ReleaseLease => {
                let released = {
                    let mut state = self.state();
                    let released = state.lease.release(client);
                    self.lease_changed(&state);
                    released
                };
                if released {
                    self.stop_now("lease_released");
                    self.lease_event(None, "released");
                }
                Outcome::Now(Ok(None))
            }
            Command::StartExperiment { config: json } => match start {
                Some(Ok(config)) => later(self.send_command(
                    ControlCommand::Start(Box::new(config), json),
                    Some(generation),
                )),
                Some(Err(e)) => Outcome::Now(Err((ErrorCode::InvalidConfig, e.to_string()))),
                None => Outcome::Now(Err((
                    ErrorCode::Internal,
                    "start_experiment without its configuration read".into(),
                ))),
            },
            Command::Jog { theta, alpha } => {
                later(self.send_command(ControlCommand::Jog { theta, alpha }, Some(generation)))
            }
            Command::Commission => {
                later(self.send_command(ControlCommand::Commission, Some(generation)))
            }
            Command::Stop => later(self.send_command(
                ControlCommand::Stop {
                    reason: "command".into(),
                },
                None,
            )),
            Command::EStop => {
                later(self.send_command(ControlCommand::EStop { by: Some(client) }, None))
            }
            Command::ResetEStop => {
                later(self.send_command(ControlCommand::ResetEStop { by: Some(client) }, None))
            }
            Command::Heartbeat => Outcome::Now(Ok(None)),
            Command::SetTelemetryRate { hz } => {
                if !(hz.is_finite() && (0.0..=self.telemetry_hz).contains(&hz)) {
                    return Outcome::Now(Err((
                        ErrorCode::OutOfRange,
                        format!(
                            "telemetry rate {hz} Hz is outside [0, {}]",
                            self.telemetry_hz
                        ),
                    )));
                }
                rate.store(hz.to_bits(), Ordering::Relaxed);
                Outcome::Now(Ok(None))
            }
        }
    }

    fn disconnect(&self, client: ClientId) {
        let (released, peer) = {
            let mut state = self.state();
            let peer = state.clients.remove(&client).map(|e| e.peer);
            let released = state.lease.release(client);
            if released {
                self.lease_changed(&state);
            }
            (released, peer)
        };
        if released {
            self.stop_now("disconnected");
            self.lease_event(None, "disconnected");
            if let Some(peer) = peer {
                self.audit(
                    Some(client),
                    peer,
                    "lease_lost",
                    "disconnected",
                    String::new(),
                );
            }
        }
    }

    /// Releases the lease of an operator whose heartbeat ran out (the loop has already stopped
    /// any motion by itself).
    fn check_heartbeat(&self) {
        let expired = {
            let mut state = self.state();
            match state.lease.holder() {
                Some(holder) if self.shared.watchdog.expired(Instant::now()) => {
                    state.lease.release(holder);
                    self.lease_changed(&state);
                    state.clients.get(&holder).map(|e| (holder, e.peer))
                }
                _ => None,
            }
        };
        if let Some((holder, peer)) = expired {
            self.stop_now("heartbeat_timeout");
            self.lease_event(None, "heartbeat_timeout");
            self.audit(
                Some(holder),
                peer,
                "lease_lost",
                "heartbeat_timeout",
                String::new(),
            );
        }
    }
}

/// A running bridge.
pub struct Bridge {
    addr: SocketAddr,
    hub: Arc<Hub>,
    shutdown: watch::Sender<bool>,
    server: JoinHandle<()>,
    tasks: Vec<JoinHandle<()>>,
    control: Option<std::thread::JoinHandle<()>>,
    runlog: Option<RunLog>,
}

impl std::fmt::Debug for Bridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bridge")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

#[derive(Deserialize)]
struct WsQuery {
    token: Option<String>,
}

impl Bridge {
    /// Opens the run log, starts the control loop on `rig` and serves on `config.bind`.
    ///
    /// # Errors
    /// [`BridgeError`] if the run log, the socket or the control thread cannot be set up.
    pub async fn start(config: BridgeConfig, mut rig: Box<dyn Rig>) -> Result<Self, BridgeError> {
        if !(config.telemetry_hz.is_finite()
            && config.telemetry_hz > 0.0
            && config.telemetry_hz <= 1000.0)
        {
            return Err(BridgeError::Config(format!(
                "telemetry rate {} Hz is outside (0, 1000]",
                config.telemetry_hz
            )));
        }
        let idle = config.control.idle_period;
        if !(idle.is_finite() && (crate::safety::MIN_PERIOD..=1.0).contains(&idle)) {
            return Err(BridgeError::Config(format!(
                "idle period {idle} s is outside [0.001, 1]"
            )));
        }
        let runlog = RunLog::open_with(&config.db, config.retention)?;
        let has_truth = rig.sample().is_ok_and(|s| s.truth.is_some());
        let rig_info = RigInfo {
            kind: rig.kind(),
            limits: rig.limits(),
            geometry: rig.geometry(),
            has_truth,
        };
        let policy = SafetyPolicy::new(rig_info.limits, rig_info.geometry);
        let shared = Arc::new(ControlShared::new(config.heartbeat_timeout));
        let control = control::spawn(
            rig,
            policy,
            config.control,
            Arc::clone(&shared),
            runlog.writer(),
        )
        .map_err(|source| BridgeError::Io {
            what: "control thread".into(),
            source,
        })?;
        let listener = tokio::net::TcpListener::bind(config.bind)
            .await
            .map_err(|source| BridgeError::Io {
                what: format!("bind {}", config.bind),
                source,
            })?;
        let addr = listener.local_addr().map_err(|source| BridgeError::Io {
            what: "local address".into(),
            source,
        })?;
        let tls = match &config.tls {
            Some((cert, key)) => {
                Some(listen::tls_acceptor(cert, key).map_err(BridgeError::Config)?)
            }
            None => None,
        };
        let scheme = if tls.is_some() { "https" } else { "http" };
        let access = AccessPolicy::new(
            scheme,
            addr.port(),
            &config.allow_hosts,
            &config.allow_origins,
        );
        let viewer_code = if addr.ip().is_loopback() {
            None
        } else {
            config.viewer_code.clone()
        };
        let (telemetry_tx, _) = broadcast::channel(config.telemetry_buffer.max(1));
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let mut capabilities: Vec<String> = [
            "experiment",
            "jog",
            "commission",
            "stop",
            "estop",
            "telemetry_rate",
            "run_log",
        ]
        .map(str::to_owned)
        .to_vec();
        if has_truth {
            capabilities.push("truth".into());
        }
        let hub = Arc::new(Hub {
            state: Mutex::new(HubState {
                lease: Lease::new(config.token.clone()),
                clients: HashMap::new(),
            }),
            shared,
            commands: control.inbox,
            telemetry: telemetry_tx,
            runlog: runlog.writer(),
            db: config.db.clone(),
            rig: rig_info,
            capabilities,
            telemetry_hz: config.telemetry_hz,
            heartbeat_timeout: config.heartbeat_timeout,
            client_queue: config.client_queue.max(4),
            next_client: AtomicU64::new(0),
            telemetry_dropped: AtomicU64::new(0),
            kicked: AtomicU64::new(0),
            shutdown: shutdown_rx,
            access,
            viewer_code,
            operator_token: config.token.clone(),
            throttle: Throttle::new(config.token_lockout),
            log_once: LogOnce::default(),
            listen: Arc::new(ListenStats::default()),
        });
        let tasks = vec![
            tokio::spawn(publish_telemetry(Arc::clone(&hub), control.telemetry)),
            tokio::spawn(forward_events(Arc::clone(&hub), control.events)),
            tokio::spawn(watch_heartbeat(Arc::clone(&hub))),
        ];
        let app = router(Arc::clone(&hub), config.web_dir.as_deref());
        let send_buffer = config.tcp_send_buffer;
        let on_accept = move |tcp: &tokio::net::TcpStream| {
            if let Err(e) = tcp.set_nodelay(true) {
                tracing::debug!("TCP_NODELAY: {e}");
            }
            if let Some(bytes) = send_buffer
                && let Err(e) = socket2::SockRef::from(tcp).set_send_buffer_size(bytes)
            {
                tracing::debug!("SO_SNDBUF {bytes}: {e}");
            }
        };
        let server = tokio::spawn(listen::serve(
            listener,
            app,
            tls,
            config.limits,
            Arc::clone(&hub.listen),
            hub.shutdown.clone(),
            on_accept,
        ));
        Ok(Self {
            addr,
            hub,
            shutdown: shutdown_tx,
            server,
            tasks,
            control: Some(control.thread),
            runlog: Some(runlog),
        })
    }

    /// The address it listens on.
    #[must_use]
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Counters.
    #[must_use]
    pub fn stats(&self) -> BridgeStats {
        BridgeStats {
            clients: self.hub.state().clients.len(),
            telemetry_dropped: self.hub.telemetry_dropped.load(Ordering::Relaxed),
            kicked: self.hub.kicked.load(Ordering::Relaxed),
            evicted: self.hub.listen.evicted.load(Ordering::Relaxed),
            refused: self.hub.listen.refused.load(Ordering::Relaxed),
        }
    }

    /// Stops the rig (a run in progress ends as `aborted`, every drive is disabled), closes
    /// every connection, and commits the run log; within [`SHUTDOWN_LIMIT`] whatever state the
    /// rig is in (a step that never ends, a drive that never answers: the loop's own stop is
    /// bounded, and what does not end in time is left behind).
    pub async fn shutdown(mut self) {
        let _ = self.shutdown.send(true);
        let step = SHUTDOWN_LIMIT / 8;
        let _ =
            tokio::time::timeout(step * 4, self.hub.control(ControlCommand::Shutdown, None)).await;
        if let Some(thread) = self.control.take() {
            let _ = tokio::time::timeout(step, off_runtime(move || thread.join())).await;
        }
        let _ = tokio::time::timeout(step, &mut self.server).await;
        self.server.abort();
        for task in &self.tasks {
            task.abort();
        }
        if let Some(runlog) = self.runlog.take() {
            let _ = tokio::time::timeout(step, off_runtime(move || runlog.close())).await;
        }
    }
}

/// Runs `work` on a thread of its own (not the runtime's blocking pool, whose tasks the
/// runtime waits for when it ends: a join that never returns would hold the process).
async fn off_runtime<T: Send + 'static>(work: impl FnOnce() -> T + Send + 'static) {
    let (done, finished) = oneshot::channel();
    let spawned = std::thread::Builder::new()
        .name("cdcr-shutdown".into())
        .spawn(move || {
            let _ = work();
            let _ = done.send(());
        });
    if spawned.is_ok() {
        let _ = finished.await;
    }
}

/// The longest [`Bridge::shutdown`] takes.
pub const SHUTDOWN_LIMIT: Duration = Duration::from_millis(900);

/// The header on every HTTP response that tells the page it is served by a bridge (the page's
/// Rig panel looks for it before it opens `/ws`); its value is the protocol version.
pub const BRIDGE_HEADER: &str = "x-cdcr-bridge";

fn router(hub: Arc<Hub>, web_dir: Option<&std::path::Path>) -> Router {
    router_of(Arc::clone(&hub), web_dir)
        .layer(middleware::from_fn_with_state(hub, guard))
        .layer(axum::middleware::map_response(
            |mut response: Response| async move {
                response.headers_mut().insert(
                    BRIDGE_HEADER,
                    axum::http::HeaderValue::from(PROTOCOL_VERSION),
                );
                response
            },
        ))
}

fn router_of(hub: Arc<Hub>, web_dir: Option<&std::path::Path>) -> Router {
    let router = Router::new()
        .route("/ws", get(websocket))
        .route("/runs", get(runs))
        .route("/runs/{file}", get(run_file))
        .route("/audit", get(audit))
        .with_state(hub);
    match web_dir {
        Some(dir) => {
            let files = Arc::new(PageFiles::load(dir));
            router.fallback(move |request: Request| page_file(Arc::clone(&files), request))
        }
        None => router,
    }
}

/// The files of the page: those `web/manifest.json` lists (written by the page's build,
/// `scripts/web-manifest.mjs`, from what `index.html` loads), and nothing else of the
/// directory.
#[derive(Debug)]
struct PageFiles {
    dir: PathBuf,
    files: std::collections::HashSet<String>,
}

#[derive(Deserialize)]
struct Manifest {
    files: Vec<String>,
}

impl PageFiles {
    fn load(dir: &std::path::Path) -> Self {
        let manifest = dir.join("manifest.json");
        let files = match std::fs::read_to_string(&manifest)
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str::<Manifest>(&t).map_err(|e| e.to_string()))
        {
            Ok(m) => m
                .files
                .into_iter()
                // Only plain relative paths: never "..", never absolute.
                .filter(|f| {
                    !f.starts_with('/')
                        && f.split('/')
                            .all(|part| !part.is_empty() && part != "." && part != "..")
                })
                .collect(),
            Err(e) => {
                tracing::warn!(
                    "{}: {e}: only index.html will be served (build the page with scripts/wasm-bundle.sh, which writes the list)",
                    manifest.display()
                );
                std::iter::once("index.html".to_owned()).collect()
            }
        };
        if !dir.join("index.html").is_file() {
            tracing::warn!(
                "no index.html in {}: the page will not be served",
                dir.display()
            );
        }
        Self {
            dir: dir.to_owned(),
            files,
        }
    }
}

/// Serves one file of the page (`/` is `index.html`), or 404 for anything the manifest does
/// not list. A browser that accepts brotli or gzip gets the copy the page's build wrote beside
/// the file (`web/build.mjs`, `scripts/wasm-bundle.sh`: `dist/page.js.br`, `dist/page.js.gz`),
/// unless that copy is older than the file (a source edited since goes out as it is).
/// `Cache-Control: no-cache` with the file's `Last-Modified` lets the browser keep what it
/// fetched and reuse it after a 304: the worker's request for the wasm right after the page's
/// costs no body.
async fn page_file(files: Arc<PageFiles>, request: Request) -> Response {
    let path = request.uri().path().trim_start_matches('/');
    let file = if path.is_empty() { "index.html" } else { path };
    if !files.files.contains(file) {
        return (StatusCode::NOT_FOUND, "not a file of the page").into_response();
    }
    let full = files.dir.join(file);
    let mut serve = tower_http::services::ServeFile::new(&full);
    if let Ok(modified) = tokio::fs::metadata(&full).await.and_then(|m| m.modified()) {
        if fresh_copy(&full, "br", modified).await {
            serve = serve.precompressed_br();
        }
        if fresh_copy(&full, "gz", modified).await {
            serve = serve.precompressed_gzip();
        }
    }
    let mut response = match tower::ServiceExt::oneshot(serve, request).await {
        Ok(response) => response.map(axum::body::Body::new),
        Err(e) => match e {},
    };
    let headers = response.headers_mut();
    headers.insert(
        header::CACHE_CONTROL,
        axum::http::HeaderValue::from_static("no-cache"),
    );
    headers.insert(
        header::VARY,
        axum::http::HeaderValue::from_static("accept-encoding"),
    );
    response
}

/// Whether the compressed copy `file.ext` exists and is not older than `file`, last modified
/// at `modified`.
async fn fresh_copy(file: &std::path::Path, ext: &str, modified: std::time::SystemTime) -> bool {
    let mut copy = file.as_os_str().to_owned();
    copy.push(".");
    copy.push(ext);
    tokio::fs::metadata(copy)
        .await
        .and_then(|m| m.modified())
        .is_ok_and(|t| t >= modified)
}

/// The query parameters the guard reads: the class code and the operator token.
#[derive(Deserialize, Default)]
struct Credentials {
    code: Option<String>,
    token: Option<String>,
}

/// Checks every request before its handler: the `Host` (421 if it is not the bridge's), the
/// `Origin` of a WebSocket upgrade (403 if it is not the bridge's own page or listed), and,
/// on a network bind with a class code, the code (or the operator token) for watching.
async fn guard(State(hub): State<Arc<Hub>>, request: Request, next: Next) -> Response {
    let peer = request
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map_or_else(|| SocketAddr::from(([0, 0, 0, 0], 0)), |c| c.0);
    let headers = request.headers();
    let text = |name: header::HeaderName| headers.get(name).map(|v| v.to_str().ok());
    let host = text(header::HOST);
    let host_ok = match host {
        None => true,
        Some(None) => false,
        Some(Some(h)) => hub.access.host_allowed(Some(h)),
    };
    if !host_ok {
        if hub.log_once.first(peer, "host") {
            tracing::warn!(
                "refused a request from {peer} for another host ({:?}): 421 (DNS rebinding?); --allow-host names more",
                host.flatten()
            );
        }
        return (
            StatusCode::MISDIRECTED_REQUEST,
            "this bridge does not answer for that host name (see --allow-host)",
        )
            .into_response();
    }
    let host = host.flatten();
    let path = request.uri().path().to_owned();
    if path == "/ws" {
        let origin = text(header::ORIGIN);
        let origin_ok = match origin {
            None => true,
            Some(None) => false,
            Some(Some(o)) => hub.access.origin_allowed(Some(o), host),
        };
        if !origin_ok {
            if hub.log_once.first(peer, "origin") {
                tracing::warn!(
                    "refused a WebSocket from {peer} opened by another site ({:?}): 403; --allow-origin names more",
                    origin.flatten()
                );
            }
            return (
                StatusCode::FORBIDDEN,
                "this bridge accepts WebSockets only from its own page (see --allow-origin)",
            )
                .into_response();
        }
    }
    let watching = path == "/ws" || path == "/runs" || path.starts_with("/runs/");
    if let Some(code) = &hub.viewer_code
        && watching
    {
        let given = Query::<Credentials>::try_from_uri(request.uri())
            .map(|q| q.0)
            .unwrap_or_default();
        let ok = given.code.as_deref().is_some_and(|c| code.matches(c))
            || given
                .token
                .as_deref()
                .is_some_and(|t| hub.operator_token.matches(t));
        if !ok {
            if hub.log_once.first(peer, "code") {
                tracing::info!("refused {peer} without the class code");
            }
            return (
                StatusCode::FORBIDDEN,
                "watching this bridge needs the class code: open the link you were given (…?code=…)",
            )
                .into_response();
        }
    }
    next.run(request).await
}

/// `GET /audit[?limit=N]`: the newest N (default 1000) rows of the audit trail, for the
/// operator only (the token as `Authorization: Bearer …` or `?token=`; wrong tokens count
/// against the address like `acquire_lease`'s).
async fn audit(
    State(hub): State<Arc<Hub>>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    Query(query): Query<HashMap<String, String>>,
) -> Response {
    let bearer = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    let presented = bearer.or(query.get("token").map(String::as_str));
    let now = Instant::now();
    if let Err(locked) = hub.throttle.check(peer.ip(), now) {
        return (
            StatusCode::TOO_MANY_REQUESTS,
            format!(
                "too many wrong tokens from {}: refused for {} s more",
                peer.ip(),
                locked.remaining.as_secs().max(1)
            ),
        )
            .into_response();
    }
    match presented {
        Some(token) if hub.operator_token.matches(token) => hub.throttle.succeeded(peer.ip()),
        Some(_) => {
            hub.throttle.failed(peer.ip(), now);
            return (
                StatusCode::FORBIDDEN,
                "the audit trail is the operator's: wrong token",
            )
                .into_response();
        }
        None => {
            return (
                StatusCode::FORBIDDEN,
                "the audit trail is the operator's: send the token (Authorization: Bearer …)",
            )
                .into_response();
        }
    }
    let limit = query
        .get("limit")
        .and_then(|l| l.parse::<usize>().ok())
        .unwrap_or(1000)
        .clamp(1, 100_000);
    match read_log(&hub, move |db| runlog::audit(db, limit)).await {
        Ok(rows) => axum::Json(rows).into_response(),
        Err(response) => response,
    }
}

async fn websocket(
    State(hub): State<Arc<Hub>>,
    Query(query): Query<WsQuery>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    conn: Option<Extension<Conn>>,
    upgrade: WebSocketUpgrade,
) -> Response {
    // A WebSocket from here on: never closed to make room for others.
    if let Some(Extension(conn)) = conn {
        conn.mark_websocket();
    }
    upgrade
        .max_message_size(MAX_FRAME_BYTES)
        .max_frame_size(MAX_FRAME_BYTES)
        .on_upgrade(move |socket| connection(hub, socket, query.token, peer))
}

/// A short description of a command for the audit trail (never a token); `start` is a
/// `start_experiment`'s configuration as read.
fn command_detail(
    command: &Command,
    start: Option<&Result<ExperimentConfig, ConfigError>>,
) -> String {
    match command {
        Command::StartExperiment { .. } => match start {
            Some(Ok(config)) => format!(
                "task {}, controller {}",
                config.task.name(),
                config.controller.name()
            ),
            _ => "task ?, controller ?".into(),
        },
        Command::Jog { theta, alpha } => format!("theta {theta} rad, alpha {alpha} rad"),
        _ => String::new(),
    }
}

/// Runs `read` on the run log off the async threads; a failure is a 500 response.
async fn read_log<T: Send + 'static>(
    hub: &Hub,
    read: impl FnOnce(&std::path::Path) -> Result<T, runlog::RunLogError> + Send + 'static,
) -> Result<T, Response> {
    let db = hub.db.clone();
    let internal = |e: String| (StatusCode::INTERNAL_SERVER_ERROR, e).into_response();
    match tokio::task::spawn_blocking(move || read(&db)).await {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(e)) => Err(internal(e.to_string())),
        Err(e) => Err(internal(e.to_string())),
    }
}

async fn runs(State(hub): State<Arc<Hub>>) -> Response {
    match read_log(&hub, runlog::list_runs).await {
        Ok(runs) => axum::Json(runs).into_response(),
        Err(response) => response,
    }
}

/// `/runs/{id}.json` (the run and its configuration), `/runs/{id}.csv` (its samples) and
/// `/runs/{id}.mcap` (the run as MCAP).
async fn run_file(State(hub): State<Arc<Hub>>, Path(file): Path<String>) -> Response {
    let no_run = |id: i64| (StatusCode::NOT_FOUND, format!("no run {id}")).into_response();
    let parsed = file
        .rsplit_once('.')
        .and_then(|(id, kind)| Some((id.parse::<i64>().ok()?, kind)));
    match parsed {
        Some((id, "json")) => match read_log(&hub, move |db| runlog::run_detail(db, id)).await {
            Ok(Some(detail)) => axum::Json(detail).into_response(),
            Ok(None) => no_run(id),
            Err(response) => response,
        },
        Some((id, "csv")) => match read_log(&hub, move |db| runlog::export_csv(db, id)).await {
            Ok(Some(csv)) => (
                [
                    (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_owned()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"cdcr-run-{id}.csv\""),
                    ),
                ],
                csv,
            )
                .into_response(),
            Ok(None) => no_run(id),
            Err(response) => response,
        },
        Some((id, "mcap")) => run_mcap(&hub, id).await,
        _ => (
            StatusCode::NOT_FOUND,
            "a run is /runs/{id}.json (its summary and configuration), /runs/{id}.csv (its \
             samples) or /runs/{id}.mcap (the run for Foxglove)",
        )
            .into_response(),
    }
}

/// `/runs/{id}.mcap`: the run as MCAP (crates/cdcr-mcap), its samples and events from the run
/// log and beside them the core's simulation of its configuration; made off the async threads.
async fn run_mcap(hub: &Hub, id: i64) -> Response {
    let db = hub.db.clone();
    let made = tokio::task::spawn_blocking(move || cdcr_mcap::runlog::export(&db, id, true)).await;
    match made {
        Ok(Ok(Some(bytes))) => (
            [
                (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
                (
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"cdcr-run-{id}.mcap\""),
                ),
            ],
            bytes,
        )
            .into_response(),
        Ok(Ok(None)) => (StatusCode::NOT_FOUND, format!("no run {id}")).into_response(),
        Ok(Err(e)) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

async fn connection(hub: Arc<Hub>, socket: WebSocket, url_token: Option<String>, peer: SocketAddr) {
    let gate = Arc::new(Mutex::new(AuditGate::new()));
    let client = hub.next_client.fetch_add(1, Ordering::Relaxed) + 1;
    let (queue_tx, queue_rx) = mpsc::channel(hub.client_queue);
    let kick = Arc::new(Notify::new());
    let rate = Arc::new(AtomicU64::new(hub.telemetry_hz.to_bits()));
    let telemetry = hub.telemetry.subscribe();
    hub.state().clients.insert(
        client,
        ClientEntry {
            queue: queue_tx,
            kick: Arc::clone(&kick),
            peer,
        },
    );
    hub.send_to(client, &hub.hello(client));
    let (sink, mut stream) = socket.split();
    let mut writer = tokio::spawn(write_loop(
        Arc::clone(&hub),
        sink,
        queue_rx,
        telemetry,
        Arc::clone(&rate),
    ));
    let mut shutdown = hub.shutdown.clone();
    loop {
        tokio::select! {
            message = stream.next() => match message {
                Some(Ok(Message::Text(text))) => {
                    hub.on_text(client, peer, text.as_str(), url_token.as_deref(), &rate, &gate)
                        .await;
                }
                Some(Ok(Message::Binary(_))) => hub.send_to(client, &ServerMessage::Error {
                    id: None,
                    code: ErrorCode::Binary,
                    reason: "binary messages are not part of the protocol: send JSON text".into(),
                }),
                Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
                Some(Ok(Message::Close(_)) | Err(_)) | None => break,
            },
            () = kick.notified() => break,
            _ = &mut writer => break,
            () = shutting_down(&mut shutdown) => break,
        }
    }
    writer.abort();
    hub.disconnect(client);
}

async fn write_loop(
    hub: Arc<Hub>,
    mut sink: futures_util::stream::SplitSink<WebSocket, Message>,
    mut queue: mpsc::Receiver<Utf8Bytes>,
    mut telemetry: broadcast::Receiver<Utf8Bytes>,
    rate: Arc<AtomicU64>,
) {
    // Credit-based decimation: each published message adds rate/published; one is sent per
    // whole credit. The first one goes out at once.
    let mut credit = 1.0;
    loop {
        tokio::select! {
            biased;
            message = queue.recv() => {
                let Some(text) = message else { break };
                if sink.send(Message::Text(text)).await.is_err() {
                    break;
                }
            }
            message = telemetry.recv() => match message {
                Ok(text) => {
                    let ratio = (f64::from_bits(rate.load(Ordering::Relaxed)) / hub.telemetry_hz)
                        .clamp(0.0, 1.0);
                    credit = (credit + ratio).min(2.0);
                    if credit >= 1.0 - 1e-9 {
                        credit -= 1.0;
                        if sink.send(Message::Text(text)).await.is_err() {
                            break;
                        }
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    hub.telemetry_dropped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
        }
    }
    let _ = sink.close().await;
}

/// Publishes the control loop's snapshots at most `telemetry_hz` times a second.
///
/// Driven by the snapshots themselves, not by a clock of its own: a second 50 Hz clock beside
/// the loop's 50 Hz ticks aliases with it (a tick that sees two snapshots, the next none), and
/// on a busy machine that cost a fifth of the messages. A token bucket instead: credit accrues
/// at `telemetry_hz` (up to 1.5 messages, which absorbs half a period of jitter), and a fresh
/// snapshot goes out when there is a whole message of credit. A loop faster than the rate is
/// decimated evenly; a loop that stalls publishes nothing.
async fn publish_telemetry(hub: Arc<Hub>, mut snapshots: watch::Receiver<Arc<Telemetry>>) {
    const BURST: f64 = 1.5;
    let mut shutdown = hub.shutdown.clone();
    let mut seq = 0;
    let mut credit = 1.0;
    let mut credited = Instant::now();
    loop {
        tokio::select! {
            changed = snapshots.changed() => if changed.is_err() { break },
            () = shutting_down(&mut shutdown) => break,
        }
        // Seen, published or not (else `changed` returns at once again).
        let snapshot = Arc::clone(&snapshots.borrow_and_update());
        let now = Instant::now();
        credit =
            (credit + now.duration_since(credited).as_secs_f64() * hub.telemetry_hz).min(BURST);
        credited = now;
        if credit < 1.0 - 1e-6 {
            continue;
        }
        credit -= 1.0;
        if hub.telemetry.receiver_count() == 0 {
            continue;
        }
        let (operator, clients) = {
            let state = hub.state();
            (state.lease.holder(), state.clients.len())
        };
        let mut telemetry = (*snapshot).clone();
        seq += 1;
        telemetry.seq = seq;
        telemetry.operator = operator;
        telemetry.clients = clients;
        telemetry.sent_at_ms = unix_now() * 1e3;
        let text = ServerMessage::Telemetry(Box::new(telemetry)).to_json();
        let _ = hub.telemetry.send(Utf8Bytes::from(text));
    }
}

async fn forward_events(hub: Arc<Hub>, mut events: mpsc::Receiver<Event>) {
    while let Some(event) = events.recv().await {
        hub.broadcast(&ServerMessage::Event(event));
    }
}

async fn watch_heartbeat(hub: Arc<Hub>) {
    let mut interval = tokio::time::interval(Duration::from_millis(10));
    let mut shutdown = hub.shutdown.clone();
    loop {
        tokio::select! {
            _ = interval.tick() => hub.check_heartbeat(),
            () = shutting_down(&mut shutdown) => break,
        }
    }
}

/// Resolves once the bridge is shutting down.
async fn shutting_down(shutdown: &mut watch::Receiver<bool>) {
    let _ = shutdown.wait_for(|&s| s).await;
}
