//! The control loop: one `std::thread` that owns the rig and ticks at the running experiment's
//! period (or the idle period), away from the async runtime so a busy network never delays a
//! control step.
//!
//! Each tick: sample the rig; then, by mode, hold (`idle`), move towards a jog target at
//! bounded rates, or take one experiment step (reference window → controller → safety check →
//! `apply`); then publish the tick's telemetry and log the step. Between ticks the thread waits
//! on its command queue, so a command (an e-stop above all) is handled the moment it arrives,
//! not at the next tick; the last [`ControlConfig::spin`] before a deadline is spent spinning,
//! for a punctual wake-up.
//!
//! Motion stops by itself when the operator's [`Watchdog`] runs out,
//! and any rig error or failed check stops the rig (and e-stops it if the stop fails too).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use cdcr_core::controller::TrackingController;
use cdcr_core::experiment::{ExperimentConfig, tracking_error};
use cdcr_core::trajectory::ReferenceTrajectory;
use cdcr_rig::rig::{Rig, RigSample};
use tokio::sync::{oneshot, watch};

use crate::lease::ClientId;
use crate::protocol::{
    ErrorCode, Event, ImuStatus, LoopStatus, Mode, RunProgress, ServoStatus, SolverStatus,
    Telemetry,
};
use crate::runlog::{LogEntry, RunLogWriter, SampleRow, unix_now};
use crate::safety::{SafetyError, SafetyPolicy, Watchdog};

/// How the loop runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlConfig {
    /// The period when no experiment runs (holding, jogging), s.
    pub idle_period: f64,
    /// How long before each deadline the thread stops sleeping and spins.
    pub spin: Duration,
    /// Run the loop under the real-time `SCHED_FIFO` policy at this priority (1–99), so other
    /// work on the machine cannot delay a tick; `None` keeps the normal scheduler. Needs root
    /// or `CAP_SYS_NICE` (or an `rtprio` limit); if refused, the loop runs normally and says so.
    pub realtime_priority: Option<u8>,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            idle_period: 0.02,
            spin: Duration::from_micros(200),
            realtime_priority: None,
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
    /// Run an experiment.
    Start(Box<ExperimentConfig>),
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
        matches!(self, ControlCommand::Start(_) | ControlCommand::Jog { .. })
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
    #[error("the e-stop is latched: reset it first")]
    EstopLatched,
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
    /// A run is in progress.
    #[error("an experiment is running: stop it first")]
    Running,
    /// The loop has stopped.
    #[error("the control loop has stopped")]
    ShuttingDown,
}

impl ControlError {
    /// The protocol's code for it.
    #[must_use]
    pub fn code(&self) -> ErrorCode {
        match self {
            ControlError::EstopLatched => ErrorCode::EstopLatched,
            ControlError::Safety(_) => ErrorCode::OutOfRange,
            ControlError::Config(_) => ErrorCode::InvalidConfig,
            ControlError::Rig(_) => ErrorCode::Rig,
            ControlError::LeaseChanged | ControlError::NoOperator => ErrorCode::NotOperator,
            ControlError::Running => ErrorCode::Busy,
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

/// What the loop and the connection handlers share.
#[derive(Debug)]
pub struct ControlShared {
    /// The operator's heartbeat.
    pub watchdog: Watchdog,
    /// The lease's generation, kept by the lease holder's side.
    pub lease_generation: AtomicU64,
    /// Whether the e-stop is latched (kept by the loop).
    pub estop_latched: AtomicBool,
}

impl ControlShared {
    /// Shared state with a heartbeat `timeout`.
    #[must_use]
    pub fn new(timeout: Duration) -> Self {
        Self {
            watchdog: Watchdog::new(timeout),
            lease_generation: AtomicU64::new(0),
            estop_latched: AtomicBool::new(false),
        }
    }
}

/// The running loop, from outside.
#[derive(Debug)]
pub struct ControlHandle {
    /// Commands in.
    pub commands: Sender<ControlRequest>,
    /// The latest tick's telemetry.
    pub telemetry: watch::Receiver<Arc<Telemetry>>,
    /// Events out (lease-independent: run, stop, e-stop, fault, jog).
    pub events: tokio::sync::mpsc::Receiver<Event>,
    /// The thread.
    pub thread: JoinHandle<()>,
}

/// Lateness and work-time histogram: 1 µs bins to 1 ms, 10 µs to 11 ms, 1 ms to 1 s.
#[derive(Clone, Debug)]
struct Histogram {
    bins: Vec<u64>,
    count: u64,
    max_us: f64,
}

impl Histogram {
    const BINS: usize = 1000 + 1000 + 990 + 1;

    fn new() -> Self {
        Self {
            bins: vec![0; Self::BINS],
            count: 0,
            max_us: 0.0,
        }
    }

    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    fn bin(us: f64) -> usize {
        let us = us.max(0.0);
        if us < 1000.0 {
            us as usize
        } else if us < 11_000.0 {
            1000 + ((us - 1000.0) / 10.0) as usize
        } else if us < 1_001_000.0 {
            2000 + ((us - 11_000.0) / 1000.0) as usize
        } else {
            Self::BINS - 1
        }
    }

    #[allow(clippy::cast_precision_loss)]
    fn bin_floor(bin: usize) -> f64 {
        if bin < 1000 {
            bin as f64
        } else if bin < 2000 {
            1000.0 + 10.0 * (bin - 1000) as f64
        } else {
            11_000.0 + 1000.0 * (bin - 2000) as f64
        }
    }

    fn record(&mut self, us: f64) {
        self.bins[Self::bin(us)] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    /// The `q` quantile, to the bin's lower edge, µs.
    #[allow(
        clippy::cast_precision_loss,
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss
    )]
    fn quantile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((self.count as f64 * q).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return Self::bin_floor(i).min(self.max_us);
            }
        }
        self.max_us
    }
}

#[derive(Debug)]
struct Timing {
    late: Histogram,
    busy: Histogram,
    ticks: u64,
    misses: u64,
    last_late_us: f64,
    last_busy_us: f64,
    status: LoopStatus,
}

impl Timing {
    fn status(&mut self, period: f64) -> LoopStatus {
        // Quantiles scan the histogram: refresh them a few times a second, not every tick.
        if self.ticks % 16 == 1 || self.status.ticks == 0 {
            self.status.late_p50_us = self.late.quantile(0.5);
            self.status.late_p99_us = self.late.quantile(0.99);
            self.status.busy_p99_us = self.busy.quantile(0.99);
        }
        self.status.period_s = period;
        self.status.ticks = self.ticks;
        self.status.deadline_misses = self.misses;
        self.status.late_us = self.last_late_us;
        self.status.late_max_us = self.late.max_us;
        self.status.busy_us = self.last_busy_us;
        self.status
    }
}

struct RunningExperiment {
    id: i64,
    config: ExperimentConfig,
    reference: ReferenceTrajectory,
    controller: Box<dyn TrackingController>,
    k: usize,
    error_sum: f64,
}

impl RunningExperiment {
    #[allow(clippy::cast_precision_loss)]
    fn mean_error(&self) -> f64 {
        if self.k == 0 {
            0.0
        } else {
            self.error_sum / self.k as f64
        }
    }
}

enum Activity {
    Idle,
    Jog { target: [f64; 2], until: Instant },
    Experiment(Box<RunningExperiment>),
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
    commands: Receiver<ControlRequest>,
    telemetry: watch::Sender<Arc<Telemetry>>,
    events: tokio::sync::mpsc::Sender<Event>,
    activity: Activity,
    period: f64,
    deadline: Instant,
    timing: Timing,
    fault: Option<String>,
    tick: u64,
    last_sample: Option<RigSample>,
    /// Set once the loop has stopped the rig on its way out.
    finished: bool,
}

impl Drop for ControlLoop {
    /// The last line of defence: a loop that ends without its orderly shutdown (a panic in a
    /// controller or a driver) e-stops the rig as it unwinds.
    fn drop(&mut self) {
        if !self.finished {
            self.shared.estop_latched.store(true, Ordering::Release);
            let result = self.rig.estop();
            tracing::error!("the control loop ended abnormally; rig e-stopped ({result:?})");
        }
    }
}

/// Starts the loop on its own thread; it enables the rig first.
///
/// # Errors
/// The thread could not be spawned.
pub fn spawn(
    rig: Box<dyn Rig>,
    policy: SafetyPolicy,
    config: ControlConfig,
    shared: Arc<ControlShared>,
    runlog: RunLogWriter,
) -> std::io::Result<ControlHandle> {
    let (commands_tx, commands_rx) = std::sync::mpsc::channel();
    let (telemetry_tx, telemetry_rx) = watch::channel(Arc::new(Telemetry::default()));
    let (events_tx, events_rx) = tokio::sync::mpsc::channel(1024);
    let kind = rig.kind();
    // The loop is built on its thread: a running experiment's controller is not `Send`.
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
                commands: commands_rx,
                telemetry: telemetry_tx,
                events: events_tx,
                activity: Activity::Idle,
                deadline: Instant::now(),
                timing: Timing {
                    late: Histogram::new(),
                    busy: Histogram::new(),
                    ticks: 0,
                    misses: 0,
                    last_late_us: 0.0,
                    last_busy_us: 0.0,
                    status: LoopStatus {
                        realtime,
                        ..LoopStatus::default()
                    },
                },
                fault: None,
                tick: 0,
                last_sample: None,
                finished: false,
            }
            .run();
        })?;
    Ok(ControlHandle {
        commands: commands_tx,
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
        if let Err(e) = self.rig.enable() {
            self.latch_estop(
                None,
                Instant::now(),
                &format!("the rig did not enable: {e}"),
            );
        }
        self.deadline = Instant::now();
        loop {
            if !self.wait_for_deadline() {
                break;
            }
            let woke = Instant::now();
            let late = woke.saturating_duration_since(self.deadline);
            self.timing.last_late_us = micros(late);
            let report = self.tick();
            let done = Instant::now();
            let busy = done.saturating_duration_since(woke);
            self.timing.last_busy_us = micros(busy);
            self.timing.late.record(micros(late));
            self.timing.busy.record(micros(busy));
            self.timing.ticks += 1;
            self.tick += 1;
            let next = self.deadline + Duration::from_secs_f64(self.period);
            if done > next {
                self.timing.misses += 1;
                self.deadline = done;
            } else {
                self.deadline = next;
            }
            self.publish(report);
        }
        self.shutdown();
    }

    /// Waits for the deadline, handling commands as they come; false when told to end.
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
            match self.commands.recv_timeout(wake - now) {
                Ok(request) => {
                    if !self.handle(request) {
                        return false;
                    }
                }
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => return false,
            }
        }
        while Instant::now() < self.deadline {
            std::hint::spin_loop();
        }
        true
    }

    fn emit(&self, event: Event) {
        // The control loop never blocks on the network side: a full queue drops the event
        // (it is in the run log too).
        let _ = self.events.try_send(event);
    }

    /// Handles one command; false for shutdown.
    fn handle(&mut self, request: ControlRequest) -> bool {
        let ControlRequest {
            command,
            generation,
            received,
            reply,
        } = request;
        let shutdown = matches!(command, ControlCommand::Shutdown);
        let outcome = self.execute(command, generation, received);
        if let Some(reply) = reply {
            let _ = reply.send(outcome);
        }
        !shutdown
    }

    fn execute(
        &mut self,
        command: ControlCommand,
        generation: Option<u64>,
        received: Instant,
    ) -> Result<ControlReply, ControlError> {
        if command.is_motion() {
            if self.shared.estop_latched.load(Ordering::Acquire) {
                return Err(ControlError::EstopLatched);
            }
            if generation != Some(self.shared.lease_generation.load(Ordering::Acquire)) {
                return Err(ControlError::LeaseChanged);
            }
            if !self.shared.watchdog.alive(Instant::now()) {
                return Err(ControlError::NoOperator);
            }
            if matches!(self.activity, Activity::Experiment(_)) {
                return Err(ControlError::Running);
            }
        }
        match command {
            ControlCommand::Start(config) => self.start(*config),
            ControlCommand::Jog { theta, alpha } => {
                self.policy.check_jog(theta, alpha)?;
                let from = self
                    .rig
                    .sample()
                    .map_err(|e| ControlError::Rig(e.to_string()))?;
                let travel = [
                    (theta - from.estimate[3]).abs() / self.policy.jog_rate[0],
                    cdcr_core::kinematics::wrap_angle(alpha - from.estimate[4]).abs()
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
            ControlCommand::Stop { reason } => {
                self.controlled_stop(&reason, "stopped");
                Ok(ControlReply::Done)
            }
            ControlCommand::EStop { by } => {
                self.latch_estop(by, received, "e-stop command");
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
                self.fault = None;
                self.runlog
                    .event("estop_reset", format!("by client {by:?}"));
                self.emit(Event::EstopReset { by });
                Ok(ControlReply::Done)
            }
            ControlCommand::Shutdown => Ok(ControlReply::Done),
        }
    }

    fn start(&mut self, config: ExperimentConfig) -> Result<ControlReply, ControlError> {
        let (reference, controller) = config
            .reference_and_controller()
            .map_err(|e| ControlError::Config(e.to_string()))?;
        self.policy.check_experiment(&config, &reference)?;
        let id = self.runlog.next_run_id();
        let steps = reference.steps() as u64;
        self.runlog.send(LogEntry::RunStarted {
            id,
            config: serde_json::to_string(&config).unwrap_or_default(),
            rig: self.kind.clone(),
            task: config.task.name().to_owned(),
            controller: config.controller.name().to_owned(),
            period: config.period,
            steps,
            started_at: unix_now(),
        });
        self.runlog.set_current_run(Some(id));
        self.emit(Event::RunStarted {
            run: id,
            task: config.task.name().to_owned(),
            controller: config.controller.name().to_owned(),
            steps,
            period_s: config.period,
            config: serde_json::to_value(&config).unwrap_or_default(),
        });
        self.period = config.period;
        self.deadline = Instant::now();
        self.fault = None;
        self.activity = Activity::Experiment(Box::new(RunningExperiment {
            id,
            config,
            reference,
            controller,
            k: 0,
            error_sum: 0.0,
        }));
        Ok(ControlReply::RunStarted(id))
    }

    /// Ends a run in progress with `status`.
    fn end_run(&mut self, status: &str) {
        if let Activity::Experiment(run) = std::mem::replace(&mut self.activity, Activity::Idle) {
            let mean = run.mean_error();
            self.runlog.send(LogEntry::RunFinished {
                id: run.id,
                ended_at: unix_now(),
                status: status.to_owned(),
                mean_error_cm: mean,
            });
            self.runlog.set_current_run(None);
            self.emit(Event::RunFinished {
                run: run.id,
                status: status.to_owned(),
                steps: run.k as u64,
                mean_error_cm: mean,
            });
            self.period = self.config.idle_period;
        }
        self.activity = Activity::Idle;
    }

    /// Holds the rig where it is; a run ends with `status`. The stop is announced when
    /// something was moving or when a client asked for it (the bridge's own stops of a robot
    /// already at rest, e.g. on a lease change, pass silently).
    fn controlled_stop(&mut self, reason: &str, status: &str) {
        let was_moving = !matches!(self.activity, Activity::Idle);
        let result = self.rig.stop();
        self.end_run(status);
        if was_moving || reason == "command" {
            self.runlog.event("stop", reason);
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
    }

    fn latch_estop(&mut self, by: Option<ClientId>, received: Instant, reason: &str) {
        let result = self.rig.estop();
        let latency = micros(received.elapsed());
        self.shared.estop_latched.store(true, Ordering::Release);
        self.end_run("estopped");
        let detail = match &result {
            Ok(()) => format!("{reason} (client {by:?}), {latency:.0} µs"),
            Err(e) => format!("{reason} (client {by:?}): an actuator did not answer: {e}"),
        };
        self.runlog.event("estop", detail);
        self.emit(Event::Estop {
            by,
            latency_us: latency,
            reason: reason.to_owned(),
        });
        if let Err(e) = result {
            self.fault(format!("e-stop: {e}"));
        }
    }

    /// A failure: the rig is stopped and the reason kept for telemetry.
    fn fault(&mut self, reason: String) {
        if self.fault.as_deref() != Some(reason.as_str()) {
            tracing::warn!("control loop fault: {reason}");
            self.runlog.event("fault", reason.clone());
            self.emit(Event::Fault {
                reason: reason.clone(),
            });
            self.fault = Some(reason);
        }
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

    fn tick(&mut self) -> TickReport {
        let sample = match self.rig.sample() {
            Ok(s) => s,
            Err(e) => {
                self.fault(format!("rig sample: {e}"));
                let _ = self.rig.idle(self.period);
                return TickReport::default();
            }
        };
        let moving = !matches!(self.activity, Activity::Idle);
        if moving && !self.shared.watchdog.alive(Instant::now()) {
            self.controlled_stop("heartbeat_timeout", "stopped");
        } else if moving && let Err(e) = self.policy.check_sample(&sample) {
            self.fault(format!("rig state: {e}"));
        }
        let report = match &self.activity {
            Activity::Idle => {
                if let Err(e) = self.rig.idle(self.period) {
                    self.fault(format!("rig idle: {e}"));
                }
                TickReport::default()
            }
            Activity::Jog { .. } => self.jog_tick(&sample),
            Activity::Experiment(_) => self.experiment_tick(&sample),
        };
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

    fn experiment_tick(&mut self, sample: &RigSample) -> TickReport {
        let period = self.period;
        let Activity::Experiment(run) = &mut self.activity else {
            return TickReport::default();
        };
        let k = run.k;
        let window = run.reference.window(k);
        let reference = window.at(0).state;
        let started = Instant::now();
        let step = match run.controller.step(&sample.estimate, &window) {
            Ok(step) => step,
            Err(e) => {
                self.fault(format!("controller at step {k}: {e}"));
                return TickReport::default();
            }
        };
        let solver_us = micros(started.elapsed());
        if let Err(e) = self.policy.check_control(step.control) {
            self.fault(format!("controller at step {k}: {e}"));
            return TickReport::default();
        }
        if let Err(e) = self.rig.apply(step.control, period) {
            self.fault(format!("rig apply at step {k}: {e}"));
            return TickReport::default();
        }
        let error = tracking_error(
            sample.truth.as_ref().unwrap_or(&sample.estimate),
            &reference,
        );
        run.error_sum += error;
        run.k += 1;
        #[allow(clippy::cast_precision_loss)]
        let t = k as f64 * period;
        self.runlog.send(LogEntry::Sample(Box::new(SampleRow {
            run: run.id,
            k: k as u64,
            t,
            wall: unix_now(),
            rig_time: sample.time,
            reference,
            estimate: sample.estimate,
            truth: sample.truth,
            control: step.control,
            cables: sample.cables,
            cable_targets: sample.cable_targets,
            error_cm: error,
            solver_us,
            iterations: step.solution.iterations,
            cost: step.solution.cost,
            late_us: self.timing.last_late_us,
            busy_us: micros(started.elapsed()),
            deadline_misses: self.timing.misses,
        })));
        let finished = run.k >= run.reference.steps();
        let report = TickReport {
            control: step.control,
            reference: Some(reference),
            error_cm: Some(error),
            solver: Some(SolverStatus {
                time_us: solver_us,
                iterations: step.solution.iterations,
                cost: step.solution.cost,
            }),
        };
        if finished {
            let result = self.rig.stop();
            self.end_run("completed");
            if let Err(e) = result {
                self.fault(format!("rig stop at the end of the run: {e}"));
            }
        }
        report
    }

    fn publish(&mut self, report: TickReport) {
        let Some(sample) = self.last_sample.take() else {
            return;
        };
        let (mode, run, jog_target) = match &self.activity {
            Activity::Idle if self.shared.estop_latched.load(Ordering::Acquire) => {
                (Mode::Estopped, None, None)
            }
            Activity::Idle => (Mode::Idle, None, None),
            Activity::Jog { target, .. } => (Mode::Jog, None, Some(*target)),
            Activity::Experiment(r) => (
                Mode::Experiment,
                Some(RunProgress {
                    id: r.id,
                    k: r.k as u64,
                    steps: r.reference.steps() as u64,
                    task: r.config.task.name().to_owned(),
                    controller: r.config.controller.name().to_owned(),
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
            estop_latched: self.shared.estop_latched.load(Ordering::Acquire),
            operator: None,
            clients: 0,
            fault: self.fault.clone(),
        };
        self.telemetry.send_replace(Arc::new(telemetry));
    }

    fn shutdown(&mut self) {
        self.finished = true;
        let result = self.rig.stop();
        self.end_run("aborted");
        self.runlog.event("shutdown", "the bridge stopped");
        if let Err(e) = result {
            let _ = self.rig.estop();
            tracing::error!("stop at shutdown failed, e-stopped: {e}");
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
            .commands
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

    #[test]
    fn the_histogram_finds_quantiles() {
        let mut h = Histogram::new();
        for us in 0..1000 {
            h.record(f64::from(us));
        }
        assert_eq!(h.quantile(0.5), 499.0);
        assert_eq!(h.quantile(0.99), 989.0);
        h.record(5000.0);
        h.record(50_000.0);
        assert_eq!(h.max_us, 50_000.0);
        assert_eq!(h.quantile(1.0), 50_000.0);
        assert_eq!(Histogram::bin_floor(Histogram::bin(5_005.0)), 5_000.0);
        assert_eq!(Histogram::bin(1e9), Histogram::BINS - 1);
    }
}
