//! The control loop: one `std::thread` that owns the rig and ticks at the running experiment's
//! period (or the idle period), away from the async runtime so a busy network never delays a
//! control step, and a planner thread beside it that runs the controller, so a slow controller
//! never delays a stop.
//!
//! Everything the loop is told arrives in one inbox ([`Input`]): the clients' commands through
//! the hub, and the planner's answers. Between ticks the thread waits on the inbox, handling a
//! command (an e-stop above all) the moment it arrives, and services the rig every
//! [`ControlConfig::service_interval`] (heartbeats, faults, stops in progress); the last
//! [`ControlConfig::spin`] before a deadline is spent spinning, for a punctual wake-up. Each
//! tick first reads whatever waits in the inbox, whatever happened before (a late tick too),
//! then samples the rig and, by mode, holds, moves towards a jog target at bounded rates, or
//! takes one experiment step, then publishes the tick's telemetry, always, fault or not.
//!
//! An experiment step is the rig crate's loop ([`RigRun`]) split around the planner thread:
//! [`RigRun::observe`] here, [`Planner::plan`] there, the [`SafetyPolicy`] here, then
//! [`RigRun::apply`]. The loop waits for the plan until [`PLAN_SHARE`] of the period, still
//! handling commands; a plan not ready by then is a late tick (the rig holds), and
//! [`ControlConfig::max_late_ticks`] late ticks in a row end the run with an `overrun` fault.
//! Before a run starts, its controller is measured on the planner thread for
//! [`ControlConfig::admission_steps`] steps; a step slower than
//! [`ControlConfig::admission_share`] of the period refuses the run.
//!
//! Faults: a device fault (the rig stops every drive by itself, [`RigEvent::Fault`]) latches the
//! e-stop, in every mode; so does an overrun (the rig is stopped the same way). A failed check
//! or a controller error ends a run with a controlled stop. Motion stops by itself when the
//! operator's [`Watchdog`] runs out.
//!
//! Here: the loop, its inbox, its modes, stops and faults, and telemetry. Beside it:
//! `experiment.rs` (a run: start, admission, steps, end), `planner.rs` (the planner thread),
//! `commission.rs` (commissioning), `timing.rs` (the loop's timing).
//!
//! [`RigRun`]: cdcr_rig::run::RigRun
//! [`RigRun::observe`]: cdcr_rig::run::RigRun::observe
//! [`RigRun::apply`]: cdcr_rig::run::RigRun::apply
//! [`Planner::plan`]: cdcr_core::experiment::Planner::plan

mod commission;
mod experiment;
mod planner;
mod timing;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use cdcr_core::experiment::{ExperimentConfig, Plan};
use cdcr_rig::commission::CommissionConfig;
use cdcr_rig::rig::{DeviceFault, Rig, RigEvent, RigSample};
use tokio::sync::{oneshot, watch};

use crate::lease::ClientId;
use crate::protocol::{
    ConfigJson, ErrorCode, Event, ImuStatus, Mode, RunProgress, ServoStatus, SolverStatus,
    Telemetry,
};
use crate::runlog::{RunLogWriter, unix_now};
use crate::safety::{SafetyError, SafetyPolicy, Watchdog};
use experiment::{PendingStart, RunningExperiment};
use planner::{Job, planner_thread};
use timing::Timing;

/// The share of the period the loop waits for the step's plan; what is left is for sending it.
pub const PLAN_SHARE: f64 = 0.7;

/// How the loop runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ControlConfig {
    /// The period when no experiment runs (holding, jogging), s.
    pub idle_period: f64,
    /// How long before each deadline the thread stops sleeping and spins.
    pub spin: Duration,
    /// Run the loop under the real-time `SCHED_FIFO` policy at this priority (1–99), so other
    /// work on the machine cannot delay a tick; `None` keeps the normal scheduler. Needs root
    /// or `CAP_SYS_NICE` (or an `rtprio` limit); if refused, the loop runs normally and says so.
    pub realtime_priority: Option<u8>,
    /// Ticks in a row whose step was not planned in time after which a run stops with an
    /// `overrun` fault. Default 3.
    pub max_late_ticks: u32,
    /// The share of the period one controller step may take, measured on the planner thread
    /// before a run is accepted. Default 0.5.
    pub admission_share: f64,
    /// Controller steps measured before a run is accepted. Default 5.
    pub admission_steps: usize,
    /// The share of the period one call to the rig may wait on its devices. Default 0.2.
    pub io_share: f64,
    /// How often the rig is serviced between ticks (heartbeats, faults, stops in progress).
    /// Default 5 ms.
    pub service_interval: Duration,
    /// Attempts to enable the rig at start-up when it times out, before the e-stop latches.
    /// Default 3.
    pub enable_attempts: u32,
    /// For fault-injection tests only: every step the planner plans for a run (not the
    /// admission's) takes at least this long, so that a run passes the admission check and
    /// then overruns.
    #[doc(hidden)]
    pub test_slow_step: Option<Duration>,
    /// Commissioning's pretension, thresholds and tolerances (the rig configuration's
    /// `commission`).
    pub commission: CommissionConfig,
    /// The rig configuration file that commissioning stores the zeros in (`--rig-config`);
    /// `None`: they are in use until the bridge stops.
    pub rig_config_path: Option<PathBuf>,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            idle_period: 0.02,
            spin: Duration::from_micros(200),
            realtime_priority: None,
            max_late_ticks: 3,
            admission_share: 0.5,
            admission_steps: 5,
            io_share: 0.2,
            service_interval: Duration::from_millis(5),
            enable_attempts: 3,
            test_slow_step: None,
            commission: CommissionConfig::default(),
            rig_config_path: None,
        }
    }
}

/// Puts the calling thread under `SCHED_FIFO` at `priority`.
#[cfg(unix)]
fn make_realtime(priority: u8) -> Result<(), String> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let value = ThreadPriorityValue::try_from(priority)?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| e.to_string())
}

#[cfg(not(unix))]
fn make_realtime(_priority: u8) -> Result<(), String> {
    Err("real-time scheduling is only supported on Unix".into())
}

/// What the loop can be asked to do.
#[derive(Clone, Debug, PartialEq)]
pub enum ControlCommand {
    /// Run an experiment: the configuration as the core read it (validated there, and not
    /// again: `ExperimentConfig::from_json`), and the JSON text it was read from (what the run
    /// log stores and `run_started` forwards).
    Start(Box<ExperimentConfig>, ConfigJson),
    /// Move to `[θ, α]`, rad.
    Jog {
        /// Target bend, rad.
        theta: f64,
        /// Target bending-plane angle, rad.
        alpha: f64,
    },
    /// Controlled stop, with the reason reported in the event.
    Stop {
        /// `command`, `heartbeat_timeout`, `disconnected`, `lease_released`, `taken_over`.
        reason: String,
    },
    /// Emergency stop.
    EStop {
        /// Who asked.
        by: Option<ClientId>,
    },
    /// Commission the rig (tension, zeros, IMU tilt).
    Commission,
    /// Clear the e-stop and re-enable the rig.
    ResetEStop {
        /// Who asked.
        by: Option<ClientId>,
    },
    /// Stop the rig and end the thread.
    Shutdown,
}

impl ControlCommand {
    fn is_motion(&self) -> bool {
        matches!(
            self,
            ControlCommand::Start(..) | ControlCommand::Jog { .. } | ControlCommand::Commission
        )
    }

    /// Whether the command stops something: the rig's long calls give up for it.
    #[must_use]
    pub fn is_stop(&self) -> bool {
        matches!(
            self,
            ControlCommand::Stop { .. } | ControlCommand::EStop { .. } | ControlCommand::Shutdown
        )
    }
}

/// A successful command's outcome.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControlReply {
    /// Done.
    Done,
    /// The run with this id started.
    RunStarted(i64),
}

/// Why the loop refused a command.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    /// The e-stop is latched.
    #[error("the e-stop is latched: reset it first ({0})")]
    EstopLatched(String),
    /// A check against the rig's limits failed.
    #[error(transparent)]
    Safety(#[from] SafetyError),
    /// The core refused the configuration.
    #[error("invalid experiment: {0}")]
    Config(String),
    /// The rig refused or failed.
    #[error("rig: {0}")]
    Rig(String),
    /// The lease changed hands after the command was checked.
    #[error("the operator lease changed while the command was on its way")]
    LeaseChanged,
    /// The operator's heartbeat has run out.
    #[error("no live operator (heartbeat missing)")]
    NoOperator,
    /// A run is in progress, or being admitted.
    #[error("an experiment is running: stop it first")]
    Running,
    /// The experiment's controller step does not fit its period on this machine.
    #[error(
        "the controller's step took {measured_ms:.1} ms on this machine, more than \
         {budget_ms:.1} ms ({share:.0} % of the {period_ms:.1} ms period): choose a longer \
         period or a smaller budget"
    )]
    TooSlow {
        /// The slowest of the measured steps, ms.
        measured_ms: f64,
        /// What a step may take, ms.
        budget_ms: f64,
        /// The share of the period that is, %.
        share: f64,
        /// The period, ms.
        period_ms: f64,
    },
    /// The rig's zeros are unknown: it must be commissioned before it moves.
    #[error(
        "the rig's spool zeros are unknown since it was opened (relative encoders): commission \
         it first (the `commission` command, or `cdcr-rig commission`), or declare \
         absolute_encoders in its configuration"
    )]
    ZeroUnknown,
    /// Commissioning is in progress.
    #[error("the rig is being commissioned: stop it first")]
    Commissioning,
    /// A stop came while the run's controller was being measured.
    #[error("the start was cancelled by a stop ({0})")]
    Cancelled(String),
    /// The loop has stopped.
    #[error("the control loop has stopped")]
    ShuttingDown,
}

impl ControlError {
    /// The protocol's code for it.
    #[must_use]
    pub fn code(&self) -> ErrorCode {
        match self {
            ControlError::EstopLatched(_) => ErrorCode::EstopLatched,
            ControlError::Safety(_) => ErrorCode::OutOfRange,
            ControlError::Config(_) => ErrorCode::InvalidConfig,
            ControlError::Rig(_) => ErrorCode::Rig,
            ControlError::LeaseChanged | ControlError::NoOperator => ErrorCode::NotOperator,
            ControlError::Running | ControlError::Cancelled(_) | ControlError::Commissioning => {
                ErrorCode::Busy
            }
            ControlError::ZeroUnknown => ErrorCode::ZeroUnknown,
            ControlError::TooSlow { .. } => ErrorCode::TooSlow,
            ControlError::ShuttingDown => ErrorCode::ShuttingDown,
        }
    }
}

/// A command on its way to the loop.
#[derive(Debug)]
pub struct ControlRequest {
    /// The command.
    pub command: ControlCommand,
    /// The lease generation a motion command was checked under.
    pub generation: Option<u64>,
    /// When the bridge received it (for the e-stop latency).
    pub received: Instant,
    /// Where the outcome goes.
    pub reply: Option<oneshot::Sender<Result<ControlReply, ControlError>>>,
}

/// What the loop's inbox holds.
#[derive(Debug)]
pub enum Input {
    /// A client's command, through the hub.
    Command(ControlRequest),
    /// The planner's plan for a step.
    Planned {
        /// The request it answers.
        request: u64,
        /// The plan, or the controller's error.
        result: Result<Plan, String>,
    },
    /// The planner's measure of a run's controller before it starts.
    Admitted {
        /// The request it answers.
        request: u64,
        /// The slowest measured step, s, or why the controller could not be built.
        result: Result<f64, String>,
    },
}

/// What the loop and the connection handlers share.
#[derive(Debug)]
pub struct ControlShared {
    /// The operator's heartbeat.
    pub watchdog: Watchdog,
    /// The lease's generation, kept by the lease holder's side.
    pub lease_generation: AtomicU64,
    /// Whether the e-stop is latched (kept by the loop).
    pub estop_latched: AtomicBool,
    /// Set by the hub when a stop is on its way: the rig's long calls give up for it.
    pub interrupt: Arc<AtomicBool>,
    /// Why the e-stop is latched, if it is.
    pub estop_reason: Mutex<Option<String>>,
    /// What the rig's start-up found (optional objects, watchdogs, retries).
    pub notes: Mutex<Vec<String>>,
}

impl ControlShared {
    /// Shared state with a heartbeat `timeout`.
    #[must_use]
    pub fn new(timeout: Duration) -> Self {
        Self {
            watchdog: Watchdog::new(timeout),
            lease_generation: AtomicU64::new(0),
            estop_latched: AtomicBool::new(false),
            interrupt: Arc::new(AtomicBool::new(false)),
            estop_reason: Mutex::new(None),
            notes: Mutex::new(Vec::new()),
        }
    }

    /// Why the e-stop is latched.
    #[must_use]
    pub fn estop_reason(&self) -> Option<String> {
        self.estop_reason
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The rig's notes.
    #[must_use]
    pub fn notes(&self) -> Vec<String> {
        self.notes
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    fn set_estop_reason(&self, reason: Option<String>) {
        *self
            .estop_reason
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = reason;
    }
}

/// The running loop, from outside.
#[derive(Debug)]
pub struct ControlHandle {
    /// The inbox (commands go in as [`Input::Command`]).
    pub inbox: Sender<Input>,
    /// The latest tick's telemetry.
    pub telemetry: watch::Receiver<Arc<Telemetry>>,
    /// Events out (lease-independent: run, stop, e-stop, fault, jog).
    pub events: tokio::sync::mpsc::Receiver<Event>,
    /// The thread.
    pub thread: JoinHandle<()>,
}

impl ControlHandle {
    /// Sends a command.
    ///
    /// # Errors
    /// The loop has ended.
    pub fn send(&self, request: ControlRequest) -> Result<(), ControlError> {
        self.inbox
            .send(Input::Command(request))
            .map_err(|_| ControlError::ShuttingDown)
    }
}

// ---------------------------------------------------------------------------------------------
// The planner thread

// ---------------------------------------------------------------------------------------------
// The loop

enum Activity {
    Idle,
    Jog { target: [f64; 2], until: Instant },
    Experiment(Box<RunningExperiment>),
    Commission(Box<commission::Commissioning>),
}

/// What one tick did, for telemetry.
#[derive(Default)]
struct TickReport {
    control: [f64; 2],
    reference: Option<[f64; 5]>,
    error_cm: Option<f64>,
    solver: Option<SolverStatus>,
}

/// The loop's state, owned by its thread.
struct ControlLoop {
    rig: Box<dyn Rig>,
    kind: String,
    policy: SafetyPolicy,
    config: ControlConfig,
    shared: Arc<ControlShared>,
    runlog: RunLogWriter,
    inbox: Receiver<Input>,
    planner: Sender<Job>,
    planner_thread: Option<JoinHandle<()>>,
    telemetry: watch::Sender<Arc<Telemetry>>,
    events: tokio::sync::mpsc::Sender<Event>,
    activity: Activity,
    pending_start: Option<PendingStart>,
    period: f64,
    deadline: Instant,
    timing: Timing,
    fault: Option<String>,
    tick: u64,
    last_sample: Option<RigSample>,
    last_service: Instant,
    next_request: u64,
    notes: Vec<String>,
    /// Set once the loop has stopped the rig on its way out.
    finished: bool,
    /// Set by the shutdown command: the loop ends at its next chance.
    quit: bool,
    /// E-stops pressed while the e-stop was already latched, not yet written to the run log.
    repeated_estops: RepeatedEstops,
}

/// E-stops pressed while already latched: each still re-sends the stops, but the run log gets
/// one row for all of them (who, first and last time, how many) when the latch is reset or the
/// bridge stops, instead of a row each (a flood of 5,000 e-stops is one row, not 5,000).
#[derive(Debug, Default)]
struct RepeatedEstops {
    count: u64,
    first: f64,
    last: f64,
    clients: Vec<ClientId>,
}

impl RepeatedEstops {
    /// At most this many distinct clients are named (the count counts them all).
    const NAMED: usize = 16;

    fn record(&mut self, by: Option<ClientId>) {
        let now = crate::runlog::unix_now();
        if self.count == 0 {
            self.first = now;
        }
        self.count += 1;
        self.last = now;
        if let Some(client) = by
            && !self.clients.contains(&client)
            && self.clients.len() < Self::NAMED
        {
            self.clients.push(client);
        }
    }

    /// The run-log row for the e-stops recorded so far, if any, and a fresh start.
    fn take(&mut self) -> Option<String> {
        if self.count == 0 {
            return None;
        }
        let row = format!(
            "{} more e-stop(s) while latched, by clients {:?}, from {:.3} to {:.3} (unix s)",
            self.count, self.clients, self.first, self.last
        );
        *self = Self::default();
        Some(row)
    }
}

impl Drop for ControlLoop {
    /// The last line of defence: a loop that ends without its orderly shutdown (a panic in a
    /// driver) e-stops the rig as it unwinds.
    fn drop(&mut self) {
        if !self.finished {
            self.shared.estop_latched.store(true, Ordering::Release);
            let result = self.rig.estop();
            tracing::error!("the control loop ended abnormally; rig e-stopped ({result:?})");
        }
    }
}

/// Starts the loop on its own thread, and the planner on another; the loop enables the rig
/// first.
///
/// # Errors
/// A thread could not be spawned.
pub fn spawn(
    mut rig: Box<dyn Rig>,
    policy: SafetyPolicy,
    config: ControlConfig,
    shared: Arc<ControlShared>,
    runlog: RunLogWriter,
) -> std::io::Result<ControlHandle> {
    let (inbox_tx, inbox_rx) = std::sync::mpsc::channel();
    let (jobs_tx, jobs_rx) = std::sync::mpsc::channel();
    let (telemetry_tx, telemetry_rx) = watch::channel(Arc::new(Telemetry::default()));
    let (events_tx, events_rx) = tokio::sync::mpsc::channel(1024);
    let kind = rig.kind();
    rig.set_interrupt(Arc::clone(&shared.interrupt));
    rig.set_io_budget(Duration::from_secs_f64(
        config.idle_period * config.io_share,
    ));
    let answers = inbox_tx.clone();
    let slow = config.test_slow_step;
    let planner_thread = std::thread::Builder::new()
        .name("cdcr-planner".into())
        .spawn(move || planner_thread(&jobs_rx, &answers, slow))?;
    let thread = std::thread::Builder::new()
        .name("cdcr-control".into())
        .spawn(move || {
            let realtime = config
                .realtime_priority
                .is_some_and(|p| match make_realtime(p) {
                    Ok(()) => true,
                    Err(e) => {
                        tracing::warn!(
                            "control loop stays on the normal scheduler: SCHED_FIFO {p}: {e}"
                        );
                        false
                    }
                });
            ControlLoop {
                rig,
                kind,
                policy,
                period: config.idle_period,
                config,
                shared,
                runlog,
                inbox: inbox_rx,
                planner: jobs_tx,
                planner_thread: Some(planner_thread),
                telemetry: telemetry_tx,
                events: events_tx,
                activity: Activity::Idle,
                pending_start: None,
                deadline: Instant::now(),
                timing: Timing::new(realtime),
                fault: None,
                tick: 0,
                last_sample: None,
                last_service: Instant::now(),
                next_request: 0,
                notes: Vec::new(),
                finished: false,
                quit: false,
                repeated_estops: RepeatedEstops::default(),
            }
            .run();
        })?;
    Ok(ControlHandle {
        inbox: inbox_tx,
        telemetry: telemetry_rx,
        events: events_rx,
        thread,
    })
}

fn micros(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

impl ControlLoop {
    fn run(mut self) {
        self.start_up();
        self.deadline = Instant::now();
        loop {
            if !self.wait_for_deadline() {
                break;
            }
            let woke = Instant::now();
            let late = woke.saturating_duration_since(self.deadline);
            self.timing.woke(late);
            // Whatever happened before (a late tick too): the inbox first.
            if !self.drain_inbox() {
                break;
            }
            let report = self.tick();
            if self.quit {
                break;
            }
            let done = Instant::now();
            let busy = done.saturating_duration_since(woke);
            self.tick += 1;
            let next = self.deadline + Duration::from_secs_f64(self.period);
            self.timing.worked(busy, done > next);
            self.deadline = if done > next { done } else { next };
            self.publish(report);
        }
        self.shutdown();
    }

    /// Enables the rig, trying again after a timeout; on failure the e-stop latches with the
    /// reason.
    fn start_up(&mut self) {
        let attempts = self.config.enable_attempts.max(1);
        let mut failure = None;
        for attempt in 1..=attempts {
            match self.rig.enable() {
                Ok(()) => {
                    failure = None;
                    if attempt > 1 {
                        self.notes.push(format!(
                            "the rig enabled at attempt {attempt} of {attempts}"
                        ));
                    }
                    break;
                }
                Err(e) => {
                    let transient = matches!(e, cdcr_rig::RigError::Timeout { .. });
                    tracing::warn!("enable attempt {attempt} of {attempts}: {e}");
                    failure = Some((e, attempt));
                    if !transient || self.shared.interrupt.load(Ordering::Acquire) {
                        break;
                    }
                    self.rig.service().ok();
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
        self.notes.extend(self.rig.notes());
        *self
            .shared
            .notes
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = self.notes.clone();
        for note in &self.notes {
            self.runlog.event("note", note.clone());
        }
        if let Some((e, attempt)) = failure {
            self.latch_estop(
                None,
                Instant::now(),
                &format!("the rig did not enable: {e} (attempt {attempt} of {attempts})"),
            );
        }
        self.take_rig_events();
    }

    /// Waits for the deadline, handling inputs as they come and servicing the rig; false when
    /// told to end.
    fn wait_for_deadline(&mut self) -> bool {
        loop {
            let now = Instant::now();
            let wake = self
                .deadline
                .checked_sub(self.config.spin)
                .unwrap_or(self.deadline);
            if now >= wake {
                break;
            }
            if now.duration_since(self.last_service) >= self.config.service_interval {
                self.service();
            }
            let wait = (wake - now).min(self.config.service_interval);
            match self.inbox.recv_timeout(wait) {
                Ok(input) => {
                    if !self.handle_input(input) {
                        return false;
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return false,
            }
        }
        while Instant::now() < self.deadline {
            std::hint::spin_loop();
        }
        true
    }

    /// Handles everything in the inbox now; false when told to end.
    fn drain_inbox(&mut self) -> bool {
        self.shared.interrupt.store(false, Ordering::Release);
        loop {
            match self.inbox.try_recv() {
                Ok(input) => {
                    if !self.handle_input(input) {
                        return false;
                    }
                }
                Err(TryRecvError::Empty) => return true,
                Err(TryRecvError::Disconnected) => return false,
            }
        }
    }

    fn service(&mut self) {
        self.last_service = Instant::now();
        if let Err(e) = self.rig.service() {
            tracing::warn!("rig service: {e}");
        }
        self.take_rig_events();
    }

    fn emit(&self, event: Event) {
        // The control loop never blocks on the network side: a full queue drops the event
        // (it is in the run log too).
        let _ = self.events.try_send(event);
    }

    /// Handles one input; false for shutdown (then [`quit`](Self::quit) stays set).
    fn handle_input(&mut self, input: Input) -> bool {
        if self.quit {
            return false;
        }
        match input {
            Input::Command(request) => self.handle(request),
            Input::Planned { request, result } => {
                if let Activity::Experiment(run) = &mut self.activity
                    && run.request == Some(request)
                {
                    run.ready = Some(result);
                }
                true
            }
            Input::Admitted { request, result } => {
                if self
                    .pending_start
                    .as_ref()
                    .is_some_and(|p| p.request == request)
                    && let Some(pending) = self.pending_start.take()
                {
                    self.admit(pending, result);
                }
                true
            }
        }
    }

    /// Handles one command; false for shutdown.
    fn handle(&mut self, request: ControlRequest) -> bool {
        let ControlRequest {
            command,
            generation,
            received,
            reply,
        } = request;
        if command.is_stop() {
            // The stop the rig's long calls gave up for is being executed now.
            self.shared.interrupt.store(false, Ordering::Release);
        }
        if matches!(command, ControlCommand::Shutdown) {
            self.shutdown();
            self.quit = true;
            if let Some(reply) = reply {
                let _ = reply.send(Ok(ControlReply::Done));
            }
            return false;
        }
        if let ControlCommand::Start(config, json) = command {
            // Answered once the controller is measured.
            if let Err(e) = self.start(config, json, generation, reply) {
                tracing::debug!("start refused: {e}");
            }
            return true;
        }
        let outcome = self.execute(command, generation, received);
        if let Some(reply) = reply {
            let _ = reply.send(outcome);
        }
        true
    }

    fn check_motion(&self, generation: Option<u64>) -> Result<(), ControlError> {
        if self.shared.estop_latched.load(Ordering::Acquire) {
            return Err(ControlError::EstopLatched(
                self.shared
                    .estop_reason()
                    .unwrap_or_else(|| "latched".into()),
            ));
        }
        if generation != Some(self.shared.lease_generation.load(Ordering::Acquire)) {
            return Err(ControlError::LeaseChanged);
        }
        if !self.shared.watchdog.alive(Instant::now()) {
            return Err(ControlError::NoOperator);
        }
        if matches!(self.activity, Activity::Experiment(_)) || self.pending_start.is_some() {
            return Err(ControlError::Running);
        }
        if matches!(self.activity, Activity::Commission(_)) {
            return Err(ControlError::Commissioning);
        }
        Ok(())
    }

    /// Whether the rig may move by a jog or a run: its zeros are known.
    fn check_zero(&self) -> Result<(), ControlError> {
        if self.rig.zero_known() {
            Ok(())
        } else {
            Err(ControlError::ZeroUnknown)
        }
    }

    fn execute(
        &mut self,
        command: ControlCommand,
        generation: Option<u64>,
        received: Instant,
    ) -> Result<ControlReply, ControlError> {
        if command.is_motion() {
            self.check_motion(generation)?;
        }
        match command {
            ControlCommand::Start(..) | ControlCommand::Shutdown => Ok(ControlReply::Done),
            ControlCommand::Jog { theta, alpha } => {
                self.check_zero()?;
                self.policy.check_jog(theta, alpha)?;
                let from = match &self.last_sample {
                    Some(s) => s.estimate,
                    None => {
                        self.rig
                            .sample()
                            .map_err(|e| ControlError::Rig(e.to_string()))?
                            .estimate
                    }
                };
                let travel = [
                    (theta - from[3]).abs() / self.policy.jog_rate[0],
                    cdcr_core::kinematics::wrap_angle(alpha - from[4]).abs()
                        / self.policy.jog_rate[1],
                ];
                let allowed = Duration::from_secs_f64(travel[0].max(travel[1]) + 5.0);
                self.fault = None;
                self.activity = Activity::Jog {
                    target: [theta, alpha],
                    until: Instant::now() + allowed,
                };
                self.runlog.event(
                    "jog",
                    format!("target theta {theta} rad, alpha {alpha} rad"),
                );
                Ok(ControlReply::Done)
            }
            ControlCommand::Commission => self.start_commission(),
            ControlCommand::Stop { reason } => {
                self.refuse_pending(ControlError::Cancelled(reason.clone()));
                self.controlled_stop(&reason, "stopped");
                Ok(ControlReply::Done)
            }
            ControlCommand::EStop { by } => {
                if self.shared.estop_latched.load(Ordering::Acquire) {
                    // Already latched: stop again (harmless, and the robot may have been
                    // moved by hand), count it, write one row for all of them later.
                    let _ = self.rig.estop();
                    self.repeated_estops.record(by);
                    self.take_rig_events();
                } else {
                    self.latch_estop(by, received, "e-stop command");
                }
                Ok(ControlReply::Done)
            }
            ControlCommand::ResetEStop { by } => {
                if !self.shared.estop_latched.load(Ordering::Acquire) {
                    return Ok(ControlReply::Done);
                }
                self.rig
                    .enable()
                    .map_err(|e| ControlError::Rig(e.to_string()))?;
                self.shared.estop_latched.store(false, Ordering::Release);
                self.shared.set_estop_reason(None);
                self.fault = None;
                if let Some(row) = self.repeated_estops.take() {
                    self.runlog.event("estop_repeated", row);
                }
                self.runlog
                    .event("estop_reset", format!("by client {by:?}"));
                self.emit(Event::EstopReset { by });
                Ok(ControlReply::Done)
            }
        }
    }

    fn set_period(&mut self, period: f64) {
        self.period = period;
        self.rig
            .set_io_budget(Duration::from_secs_f64(period * self.config.io_share));
    }

    /// Holds the rig where it is; a run ends with `status`. The stop is announced when
    /// something was moving or when a client asked for it (the bridge's own stops of a robot
    /// already at rest, e.g. on a lease change, pass silently).
    fn controlled_stop(&mut self, reason: &str, status: &str) {
        if matches!(self.activity, Activity::Commission(_)) {
            // Commissioning cannot hold half done: it stops as every abort of it does.
            self.abort_commission(reason);
            return;
        }
        let was_moving = !matches!(self.activity, Activity::Idle);
        let result = self.rig.stop();
        let announce = was_moving || reason == "command";
        // Logged before the run ends, so the row belongs to the run it stopped.
        if announce {
            self.runlog.event("stop", reason);
        }
        self.end_run(status);
        if announce {
            self.emit(Event::Stopped {
                reason: reason.to_owned(),
            });
        }
        if let Err(e) = result {
            self.latch_estop(
                None,
                Instant::now(),
                &format!("the controlled stop failed: {e}"),
            );
        }
        self.take_rig_events();
    }

    fn latch_estop(&mut self, by: Option<ClientId>, received: Instant, reason: &str) {
        let result = self.rig.estop();
        let latency = micros(received.elapsed());
        self.shared.estop_latched.store(true, Ordering::Release);
        let why = match by {
            Some(client) => format!("{reason} by client {client}"),
            None => reason.to_owned(),
        };
        self.shared.set_estop_reason(Some(why));
        self.refuse_pending(ControlError::EstopLatched(reason.to_owned()));
        let detail = match &result {
            Ok(()) => format!("{reason} (client {by:?}), stops sent in {latency:.0} µs"),
            Err(e) => format!("{reason} (client {by:?}): an actuator did not answer: {e}"),
        };
        // Logged before the run ends, so the row belongs to the run it stopped.
        self.runlog.event("estop", detail);
        self.end_run("estopped");
        self.emit(Event::Estop {
            by,
            latency_us: latency,
            reason: reason.to_owned(),
        });
        if let Err(e) = result {
            self.fault(format!("e-stop: {e}"));
        }
        self.take_rig_events();
    }

    /// A failure that is not a device's: the rig is stopped (a run ends as `fault`) and the
    /// reason kept for telemetry.
    fn fault(&mut self, reason: String) {
        self.report_fault(&reason, None);
        if matches!(self.activity, Activity::Idle) {
            return;
        }
        let result = self.rig.stop();
        self.end_run("fault");
        if let Err(e) = result {
            self.latch_estop(
                None,
                Instant::now(),
                &format!("the stop after a fault failed: {e}"),
            );
        }
    }

    /// A failure of the loop itself (it cannot keep its period): every drive is stopped as for
    /// a device fault, and the e-stop latches.
    fn hard_fault(&mut self, reason: String) {
        self.report_fault(&reason, None);
        let result = self.rig.fault_stop();
        self.shared.estop_latched.store(true, Ordering::Release);
        self.shared.set_estop_reason(Some(reason.clone()));
        self.runlog.event("estop", reason.clone());
        self.refuse_pending(ControlError::EstopLatched(reason));
        self.end_run("fault");
        if let Err(e) = result {
            self.report_fault(&format!("fault stop: {e}"), None);
        }
        self.take_rig_events();
    }

    fn report_fault(&mut self, reason: &str, device: Option<&DeviceFault>) {
        if self.fault.as_deref() == Some(reason) {
            return;
        }
        tracing::warn!("control loop fault: {reason}");
        self.runlog.event("fault", reason.to_owned());
        self.emit(Event::Fault {
            reason: reason.to_owned(),
            device: device.map(|d| d.device.clone()),
            kind: device.map(|d| d.kind),
            at_unix_s: Some(device.map_or_else(unix_now, |d| d.at_unix_s)),
        });
        self.fault = Some(reason.to_owned());
    }

    /// What the rig reported: a device fault latches the e-stop (the rig has already stopped
    /// every drive); a finished stop is logged and announced.
    fn take_rig_events(&mut self) {
        while let Some(event) = self.rig.poll_event() {
            match event {
                RigEvent::Fault(f) => {
                    let reason = format!("{} ({:?}): {}", f.device, f.kind, f.detail);
                    self.report_fault(&reason, Some(&f));
                    if !self.shared.estop_latched.load(Ordering::Acquire) {
                        self.shared.estop_latched.store(true, Ordering::Release);
                        self.shared
                            .set_estop_reason(Some(format!("device fault: {reason}")));
                        self.runlog
                            .event("estop", format!("device fault: {reason}"));
                    }
                    self.refuse_pending(ControlError::EstopLatched(reason.clone()));
                    self.end_run("fault");
                }
                RigEvent::Stopped(report) => {
                    let detail = serde_json::to_string(&report).unwrap_or_default();
                    self.runlog.event("stop_report", detail);
                    self.emit(Event::StopReport {
                        report,
                        at_unix_s: unix_now(),
                    });
                }
            }
        }
    }

    fn tick(&mut self) -> TickReport {
        let sample = match self.rig.sample() {
            Ok(s) => s,
            Err(e) => {
                self.fault(format!("rig sample: {e}"));
                self.take_rig_events();
                return TickReport::default();
            }
        };
        self.take_rig_events();
        let moving = !matches!(self.activity, Activity::Idle);
        // Commissioning moves the cables with zeros not yet known (the estimate means nothing
        // until it ends): it checks the drives' currents and faults itself.
        let commissioning = matches!(self.activity, Activity::Commission(_));
        if moving && !self.shared.watchdog.alive(Instant::now()) {
            self.controlled_stop("heartbeat_timeout", "stopped");
        } else if moving
            && !commissioning
            && let Err(e) = self.policy.check_sample(&sample)
        {
            self.fault(format!("rig state: {e}"));
        }
        let report = match &self.activity {
            Activity::Idle => TickReport::default(),
            Activity::Jog { .. } => self.jog_tick(&sample),
            Activity::Experiment(_) => self.experiment_tick(&sample),
            Activity::Commission(_) => self.commission_tick(),
        };
        self.take_rig_events();
        self.last_sample = Some(sample);
        report
    }

    fn jog_tick(&mut self, sample: &RigSample) -> TickReport {
        let Activity::Jog { target, until } = self.activity else {
            return TickReport::default();
        };
        let here = [sample.estimate[3], sample.estimate[4]];
        let error = [
            target[0] - here[0],
            cdcr_core::kinematics::wrap_angle(target[1] - here[1]),
        ];
        if error[0].abs() < 0.02 && (error[1].abs() < 0.02 || target[0] < 0.02) {
            let result = self.rig.stop();
            self.activity = Activity::Idle;
            self.runlog.event("jog_done", format!("{target:?}"));
            self.emit(Event::JogDone { target });
            if let Err(e) = result {
                self.fault(format!("rig stop: {e}"));
            }
            return TickReport::default();
        }
        if Instant::now() > until {
            self.fault(format!(
                "the jog did not reach {target:?} in time (at {here:?})"
            ));
            return TickReport::default();
        }
        let control = self.policy.jog_control(here, target);
        if let Err(e) = self.policy.check_control(control) {
            self.fault(format!("jog control: {e}"));
            return TickReport::default();
        }
        if let Err(e) = self.rig.apply(control, self.period) {
            self.fault(format!("rig apply: {e}"));
            return TickReport::default();
        }
        TickReport {
            control,
            ..TickReport::default()
        }
    }

    fn publish(&mut self, report: TickReport) {
        let Some(sample) = &self.last_sample else {
            return;
        };
        let latched = self.shared.estop_latched.load(Ordering::Acquire);
        let (mode, run, jog_target) = match &self.activity {
            Activity::Idle if latched => (Mode::Estopped, None, None),
            Activity::Idle => (Mode::Idle, None, None),
            Activity::Jog { target, .. } => (Mode::Jog, None, Some(*target)),
            Activity::Commission(_) => (Mode::Commission, None, None),
            Activity::Experiment(r) => (
                Mode::Experiment,
                Some(RunProgress {
                    id: r.id,
                    k: r.run.next_step() as u64,
                    steps: r.run.steps() as u64,
                    task: r.run.config().task.name().to_owned(),
                    controller: r.run.config().controller.name().to_owned(),
                    mean_error_cm: r.mean_error(),
                }),
                None,
            ),
        };
        let loop_timing = self.timing.status(self.period);
        let telemetry = Telemetry {
            seq: 0,
            sent_at_ms: 0.0,
            tick: self.tick,
            rig_time_s: sample.time,
            mode,
            run,
            estimate: sample.estimate,
            truth: sample.truth,
            reference: report.reference,
            jog_target,
            control: report.control,
            tracking_error_cm: report.error_cm,
            cables_cm: sample.cables,
            cable_targets_cm: sample.cable_targets,
            servos: core::array::from_fn(|i| ServoStatus::from(&sample.servos[i])),
            imu: sample.imu.map(|r| ImuStatus::new(&r, sample.imu_age)),
            solver: report.solver,
            loop_timing,
            estop_latched: latched,
            operator: None,
            clients: 0,
            fault: self.fault.clone(),
            estop_reason: self.shared.estop_reason(),
            health: Some(sample.health.clone()),
            notes: self.notes.clone(),
            zero_known: Some(self.rig.zero_known()),
        };
        self.telemetry.send_replace(Arc::new(telemetry));
    }

    /// Stops the rig on the way out: holds, then disables every drive and waits (briefly)
    /// for the drives to confirm.
    fn shutdown(&mut self) {
        if self.finished {
            return;
        }
        self.finished = true;
        if let Some(row) = self.repeated_estops.take() {
            self.runlog.event("estop_repeated", row);
        }
        self.refuse_pending(ControlError::ShuttingDown);
        let held = self.rig.stop();
        self.end_run("aborted");
        let _ = self.rig.estop();
        let until = Instant::now() + Duration::from_millis(200);
        while Instant::now() < until {
            let _ = self.rig.service();
            let mut done = false;
            while let Some(event) = self.rig.poll_event() {
                if let RigEvent::Stopped(report) = event {
                    let detail = serde_json::to_string(&report).unwrap_or_default();
                    self.runlog.event("stop_report", detail);
                    done = true;
                }
            }
            if done {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        self.shared.estop_latched.store(true, Ordering::Release);
        self.runlog
            .event("shutdown", "the bridge stopped; every drive disabled");
        if let Err(e) = held {
            tracing::error!("hold at shutdown failed: {e}");
        }
        let _ = self.planner.send(Job::End);
        if let Some(thread) = self.planner_thread.take() {
            // The planner ends when its queue closes with the loop; do not wait for a step
            // that may be slow.
            drop(thread);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicBool;

    use cdcr_core::kinematics::RobotGeometry;
    use cdcr_rig::RigError;
    use cdcr_rig::rig::RigLimits;

    use super::*;

    /// A rig whose driver panics on the first motion command.
    struct PanickingRig {
        estopped: Arc<AtomicBool>,
    }

    impl Rig for PanickingRig {
        fn kind(&self) -> String {
            "panicking".into()
        }
        fn limits(&self) -> RigLimits {
            RigLimits::for_robot(&RobotGeometry::default(), 5.0)
        }
        fn geometry(&self) -> RobotGeometry {
            RobotGeometry::default()
        }
        fn enable(&mut self) -> Result<(), RigError> {
            Ok(())
        }
        fn apply(&mut self, _: [f64; 2], _: f64) -> Result<(), RigError> {
            panic!("a driver bug");
        }
        fn command_cables(&mut self, _: [f64; 4], _: f64) -> Result<(), RigError> {
            Ok(())
        }
        fn idle(&mut self, _: f64) -> Result<(), RigError> {
            Ok(())
        }
        fn sample(&mut self) -> Result<RigSample, RigError> {
            Ok(RigSample::default())
        }
        fn stop(&mut self) -> Result<(), RigError> {
            Ok(())
        }
        fn estop(&mut self) -> Result<(), RigError> {
            self.estopped.store(true, Ordering::SeqCst);
            Ok(())
        }
    }

    #[test]
    fn a_panicking_loop_estops_the_rig() {
        let dir = tempfile::tempdir().unwrap();
        let log = crate::runlog::RunLog::open(&dir.path().join("runs.sqlite")).unwrap();
        let estopped = Arc::new(AtomicBool::new(false));
        let rig = Box::new(PanickingRig {
            estopped: Arc::clone(&estopped),
        });
        let policy = SafetyPolicy::new(rig.limits(), rig.geometry());
        let shared = Arc::new(ControlShared::new(Duration::from_secs(5)));
        shared.watchdog.feed(Instant::now());
        let handle = spawn(
            rig,
            policy,
            ControlConfig::default(),
            Arc::clone(&shared),
            log.writer(),
        )
        .unwrap();
        handle
            .send(ControlRequest {
                command: ControlCommand::Jog {
                    theta: 1.0,
                    alpha: 0.0,
                },
                generation: Some(0),
                received: Instant::now(),
                reply: None,
            })
            .unwrap();
        assert!(handle.thread.join().is_err(), "the loop panicked");
        assert!(estopped.load(Ordering::SeqCst), "and e-stopped the rig");
        assert!(shared.estop_latched.load(Ordering::SeqCst));
    }
}
