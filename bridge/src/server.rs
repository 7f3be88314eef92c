//! The HTTP side: axum serves the built page, `/ws` (the protocol), `/runs` and
//! `/runs/{id}.csv`; the hub keeps the clients, the lease and the fan-out of telemetry and
//! events.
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

use axum::Router;
use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::serve::ListenerExt;
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_rig::rig::Rig;
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use tokio::sync::{Notify, broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;

use crate::control::{
    self, ControlCommand, ControlConfig, ControlError, ControlReply, ControlRequest, ControlShared,
    Input,
};
use crate::lease::{Acquired, ClientId, Lease, Token};
use crate::protocol::{
    ClientMessage, Command, ErrorCode, Event, Hello, MAX_FRAME_BYTES, MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION, RigInfo, Role, ServerMessage, Telemetry,
};
use crate::runlog::{self, RunLog, RunLogError, RunLogWriter, unix_now};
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
            web_dir: Some(PathBuf::from("web")),
            heartbeat_timeout: Duration::from_millis(DEFAULT_HEARTBEAT_TIMEOUT_MS),
            telemetry_hz: 50.0,
            telemetry_buffer: 8,
            client_queue: 256,
            tcp_send_buffer: None,
            control: ControlConfig::default(),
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
}

struct ClientEntry {
    queue: mpsc::Sender<Utf8Bytes>,
    kick: Arc<Notify>,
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
        text: &str,
        url_token: Option<&str>,
        rate: &AtomicU64,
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
        let reply = move |outcome: Result<Option<i64>, Refusal>| match outcome {
            Ok(run) => ServerMessage::Ack {
                id,
                command: name.to_owned(),
                run,
            },
            Err((code, reason)) => ServerMessage::Error { id, code, reason },
        };
        match self.execute(client, message.command, url_token, rate) {
            Outcome::Now(outcome) => self.send_to(client, &reply(outcome)),
            Outcome::Later(pending) => {
                let hub = Arc::clone(self);
                tokio::spawn(async move {
                    let outcome = answer(pending).await.map(|r| match r {
                        ControlReply::RunStarted(id) => Some(id),
                        ControlReply::Done => None,
                    });
                    hub.send_to(client, &reply(outcome));
                });
            }
        }
    }

    fn execute(
        &self,
        client: ClientId,
        command: Command,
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
                    Err(e) => return Outcome::Now(Err((ErrorCode::BadToken, e.to_string()))),
                }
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
            Command::StartExperiment { config } => {
                match ExperimentConfig::from_json(&config.to_string()) {
                    Ok(config) => {
                        later(self.send_command(
                            ControlCommand::Start(Box::new(config)),
                            Some(generation),
                        ))
                    }
                    Err(e) => Outcome::Now(Err((ErrorCode::InvalidConfig, e.to_string()))),
                }
            }
            Command::Jog { theta, alpha } => {
                later(self.send_command(ControlCommand::Jog { theta, alpha }, Some(generation)))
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
        let released = {
            let mut state = self.state();
            state.clients.remove(&client);
            let released = state.lease.release(client);
            if released {
                self.lease_changed(&state);
            }
            released
        };
        if released {
            self.stop_now("disconnected");
            self.lease_event(None, "disconnected");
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
                    true
                }
                _ => false,
            }
        };
        if expired {
            self.stop_now("heartbeat_timeout");
            self.lease_event(None, "heartbeat_timeout");
        }
    }
}

/// A running bridge.
pub struct Bridge {
    addr: SocketAddr,
    hub: Arc<Hub>,
    shutdown: watch::Sender<bool>,
    server: JoinHandle<std::io::Result<()>>,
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
        let runlog = RunLog::open(&config.db)?;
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
        let (telemetry_tx, _) = broadcast::channel(config.telemetry_buffer.max(1));
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let mut capabilities: Vec<String> = [
            "experiment",
            "jog",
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
        });
        let tasks = vec![
            tokio::spawn(publish_telemetry(Arc::clone(&hub), control.telemetry)),
            tokio::spawn(forward_events(Arc::clone(&hub), control.events)),
            tokio::spawn(watch_heartbeat(Arc::clone(&hub))),
        ];
        let app = router(Arc::clone(&hub), config.web_dir.as_deref());
        let send_buffer = config.tcp_send_buffer;
        let listener = listener.tap_io(move |tcp| {
            if let Err(e) = tcp.set_nodelay(true) {
                tracing::debug!("TCP_NODELAY: {e}");
            }
            if let Some(bytes) = send_buffer
                && let Err(e) = socket2::SockRef::from(&*tcp).set_send_buffer_size(bytes)
            {
                tracing::debug!("SO_SNDBUF {bytes}: {e}");
            }
        });
        let mut stop = hub.shutdown.clone();
        let server = tokio::spawn(
            axum::serve(listener, app)
                .with_graceful_shutdown(async move { shutting_down(&mut stop).await })
                .into_future(),
        );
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
    router_of(hub, web_dir).layer(axum::middleware::map_response(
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
        .with_state(hub);
    match web_dir {
        Some(dir) => {
            if !dir.join("index.html").is_file() {
                tracing::warn!(
                    "no index.html in {}: the page will not be served",
                    dir.display()
                );
            }
            router.fallback_service(tower_http::services::ServeDir::new(dir))
        }
        None => router,
    }
}

async fn websocket(
    State(hub): State<Arc<Hub>>,
    Query(query): Query<WsQuery>,
    upgrade: WebSocketUpgrade,
) -> Response {
    upgrade
        .max_message_size(MAX_FRAME_BYTES)
        .max_frame_size(MAX_FRAME_BYTES)
        .on_upgrade(move |socket| connection(hub, socket, query.token))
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

/// `/runs/{id}.json` (the run and its configuration) and `/runs/{id}.csv` (its samples).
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
        _ => (
            StatusCode::NOT_FOUND,
            "a run is /runs/{id}.json (its summary and configuration) or /runs/{id}.csv (its samples)",
        )
            .into_response(),
    }
}

async fn connection(hub: Arc<Hub>, socket: WebSocket, url_token: Option<String>) {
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
                    hub.on_text(client, text.as_str(), url_token.as_deref(), &rate).await;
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

async fn publish_telemetry(hub: Arc<Hub>, mut snapshots: watch::Receiver<Arc<Telemetry>>) {
    let mut interval = tokio::time::interval(Duration::from_secs_f64(1.0 / hub.telemetry_hz));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut shutdown = hub.shutdown.clone();
    let mut seq = 0;
    loop {
        tokio::select! {
            _ = interval.tick() => {}
            () = shutting_down(&mut shutdown) => break,
        }
        match snapshots.has_changed() {
            Ok(true) => {}
            Ok(false) => continue,
            Err(_) => break,
        }
        let snapshot = Arc::clone(&snapshots.borrow_and_update());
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
