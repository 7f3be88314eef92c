//! [`ScaDrive`]: one SCA actuator as a sans-IO state machine.
//!
//! Requests go one at a time (replies carry only their command byte); the position target has
//! no reply. Operations:
//! - Enable: heartbeat; the alarm word (cleared first if
//!   [`clear_alarms_on_enable`](ScaConfig::clear_alarms_on_enable), else an alarm fails);
//!   power on (`2A 01`); the drive limits if configured; position mode (`07 03`); then the
//!   position is read and set as the target, so the actuator holds where it is. Power comes
//!   before the mode as in the wiki's "general steps for using the command mode". A request
//!   that times out is sent again up to [`ScaConfig::enable_retries`] times.
//! - Read: the combined read `94` (or `06`, `05`, `04`).
//! - Target: `0A <IQ24>`, refused before anything is sent beyond the position limits or more
//!   than [`max_step`](ScaConfig::max_step) from the last reading (the drive would ignore it and
//!   raise alarm 0x0200).
//! - Stops: the protocol has one, power off (`2A 00`), confirmed by its acknowledgement.
//! - Supervision: every [`heartbeat_interval_ms`](ScaConfig::heartbeat_interval_ms) while idle a
//!   heartbeat and (with [`poll_alarms`](ScaConfig::poll_alarms)) the alarm word; silence or an
//!   alarm is a [`ScaEvent::Fault`].
//!
//! The SCA protocol has no communication watchdog in the actuator (`RIG-PROTOCOLS.md`): if the
//! host dies, the actuators hold their last target. `docs/rig.md` says what that means for
//! the rig.

use std::collections::VecDeque;
use std::time::Duration;

use super::codec::{AlarmBits, Mode, Reply, Request, ScaCodec, ScaConfig, ScaScaling, command};
use crate::error::{BusError, FrameStats, RigError};
use crate::frame::CanFrame;
use crate::servo::{
    Completed, OpId, OpQueue, ServoDriver, ServoEvent, ServoOp, ServoReading, StopLevel, Time,
    millis,
};

/// Events kept at most.
const MAX_EVENTS: usize = 256;

/// What a finished operation of [`ScaDrive`] produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScaOutcome {
    /// Powered on in position mode, holding where it is.
    Enabled,
    /// A read.
    Reading(ServoReading),
    /// The target was sent.
    TargetSet,
    /// Power off acknowledged.
    Stopped(StopLevel),
    /// Alarms cleared.
    Cleared,
    /// The heartbeat (and alarm word) answered, with no alarm.
    Alive,
    /// A raw request's reply (`None` for the position target, which has none).
    Raw(Option<Reply>),
}

/// Something [`ScaDrive`] reports.
#[derive(Debug)]
pub enum ScaEvent {
    /// An operation finished.
    Done {
        /// Which.
        id: OpId,
        /// Its outcome.
        result: Result<ScaOutcome, RigError>,
    },
    /// The actuator failed on its own (silent, or an alarm), seen by the periodic heartbeat.
    Fault(RigError),
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Work {
    Op(ServoOp),
    /// Heartbeat and alarm word.
    Ping,
    Raw(Request),
}

impl Work {
    /// Whether it ends whatever runs or waits: a stop, or an enable (a fresh start).
    fn preempts(&self) -> bool {
        matches!(self, Work::Op(ServoOp::Stop(_) | ServoOp::Enable))
    }

    fn same_kind(&self, other: &Work) -> bool {
        matches!(
            (self, other),
            (Work::Op(ServoOp::Read), Work::Op(ServoOp::Read))
                | (Work::Op(ServoOp::Target(_)), Work::Op(ServoOp::Target(_)))
                | (Work::Op(ServoOp::Enable), Work::Op(ServoOp::Enable))
                | (Work::Ping, Work::Ping)
        )
    }
}

/// Which timeout a request's reply has.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Wait {
    Reply,
    Power,
    Heartbeat,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Branch {
    Online,
    AlarmsAtEnable,
    NoAlarms,
    PoweredOn,
    ForgetReading,
    StoreReading,
    Hold,
    PingAlarms,
    AlarmFault,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Step {
    /// A request and its reply; `optional`: silence is not an error.
    Ask {
        request: Request,
        wait: Wait,
        optional: bool,
    },
    /// A request without a reply.
    Send(Request),
    Branch(Branch),
}

#[derive(Clone, Copy, Debug, Default)]
struct Scratch {
    online: Option<bool>,
    power: Option<bool>,
    alarms: Option<AlarmBits>,
    position: Option<i32>,
    speed: Option<i32>,
    current: Option<i32>,
    combined: Option<(i32, i16, i16)>,
    reply: Option<Reply>,
}

struct Job {
    id: OpId,
    work: Work,
    steps: VecDeque<Step>,
    retries: u8,
    scratch: Scratch,
    internal: bool,
}

struct Pending {
    request: Request,
    wait: Wait,
    optional: bool,
    deadline: Time,
}

/// One SCA actuator in position mode (see the [module documentation](self)).
pub struct ScaDrive {
    config: ScaConfig,
    codec: ScaCodec,
    scaling: ScaScaling,
    name: String,
    stats: FrameStats,
    enabled: bool,
    alarms: AlarmBits,
    last_reading: Option<ServoReading>,
    last_target: Option<f64>,
    /// When the next periodic heartbeat is due; `None`: at once.
    next_ping: Option<Time>,
    /// Whether the driver sends the periodic heartbeat by itself (the rig's use); the blocking
    /// adapter sends it from its `poll`.
    auto_ping: bool,
    job: Option<Job>,
    ops: OpQueue<Work>,
    pending: Option<Pending>,
    tx: VecDeque<CanFrame>,
    events: VecDeque<ScaEvent>,
    notes: Vec<String>,
    retried: u64,
}

impl ScaDrive {
    /// A driver for the actuator `config.id`. Nothing is sent until an operation starts.
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration does not validate.
    pub fn new(config: ScaConfig) -> Result<Self, RigError> {
        config.validate()?;
        let codec = config.codec()?;
        Ok(Self {
            name: format!("SCA {:#04x}", config.id),
            scaling: config.scaling(),
            codec,
            config,
            stats: FrameStats::default(),
            enabled: false,
            alarms: AlarmBits::default(),
            last_reading: None,
            last_target: None,
            next_ping: None,
            auto_ping: true,
            job: None,
            ops: OpQueue::new(),
            pending: None,
            tx: VecDeque::new(),
            events: VecDeque::new(),
            notes: Vec::new(),
            retried: 0,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ScaConfig {
        &self.config
    }

    /// The codec.
    #[must_use]
    pub fn codec(&self) -> &ScaCodec {
        &self.codec
    }

    /// The last position target sent, motor turns.
    #[must_use]
    pub fn last_target(&self) -> Option<f64> {
        self.last_target
    }

    /// The last reading taken.
    #[must_use]
    pub fn last_reading(&self) -> Option<ServoReading> {
        self.last_reading
    }

    /// Requests sent again after a timeout, in all.
    #[must_use]
    pub fn retried(&self) -> u64 {
        self.retried
    }

    /// Whether the driver sends its periodic heartbeat by itself (default true; the blocking
    /// adapter turns it off and sends it from its `poll`).
    pub fn set_auto_ping(&mut self, on: bool) {
        self.auto_ping = on;
    }

    /// Whether the periodic heartbeat is due at `now`.
    #[must_use]
    pub fn ping_due(&self, now: Time) -> bool {
        self.next_ping.is_none_or(|due| now >= due)
    }

    /// Starts the heartbeat (and alarm word) check now; its outcome is [`ScaOutcome::Alive`].
    pub fn start_ping(&mut self, now: Time) -> OpId {
        self.submit(Work::Ping, false, now)
    }

    /// Starts a raw request (what the blocking adapter's reads use); its outcome is
    /// [`ScaOutcome::Raw`].
    pub fn start_raw(&mut self, request: Request, now: Time) -> OpId {
        self.submit(Work::Raw(request), false, now)
    }

    /// The next event, in the driver's own terms.
    pub fn poll_sca_event(&mut self) -> Option<ScaEvent> {
        self.events.pop_front()
    }

    fn push_event(&mut self, event: ScaEvent) {
        if self.events.len() < MAX_EVENTS {
            self.events.push_back(event);
        }
    }

    fn preempted(&self, reason: &'static str) -> RigError {
        RigError::Preempted {
            device: self.name.clone(),
            reason,
        }
    }

    fn state_error(&self, what: impl Into<String>) -> RigError {
        RigError::State {
            device: self.name.clone(),
            what: what.into(),
        }
    }

    fn alarm_error(&self, bits: AlarmBits) -> RigError {
        RigError::Alarm {
            device: self.name.clone(),
            code: u32::from(bits.0),
            text: bits.to_string(),
        }
    }

    fn submit(&mut self, work: Work, internal: bool, now: Time) -> OpId {
        let preempts = work.preempts();
        let running = if preempts {
            // A stop (or an enable) goes first: whatever ran or waited ends now.
            self.pending = None;
            self.job.take().map(|job| (job.id, job.internal))
        } else {
            None
        };
        let (id, ended) = self
            .ops
            .submit(work, internal, preempts, Work::same_kind, running);
        for (old, why) in ended {
            self.push_event(ScaEvent::Done {
                id: old,
                result: Err(self.preempted(why)),
            });
        }
        self.drive(now);
        id
    }

    fn ask(request: Request) -> Step {
        Step::Ask {
            request,
            wait: Wait::Reply,
            optional: false,
        }
    }

    fn read_steps(&self) -> Vec<Step> {
        if self.config.combined_read {
            vec![Self::ask(Request::ReadCombined)]
        } else {
            vec![
                Self::ask(Request::ReadPosition),
                Self::ask(Request::ReadSpeed),
                Self::ask(Request::ReadCurrent),
            ]
        }
    }

    fn begin(&mut self, id: OpId, work: Work, internal: bool, now: Time) {
        let mut retries = 0;
        let steps: Vec<Step> = match work {
            Work::Op(ServoOp::Enable) => {
                retries = self.config.enable_retries;
                self.notes.clear();
                let mut steps = vec![
                    Step::Ask {
                        request: Request::Heartbeat,
                        wait: Wait::Heartbeat,
                        optional: false,
                    },
                    Step::Branch(Branch::Online),
                    Self::ask(Request::ReadAlarms),
                    Step::Branch(Branch::AlarmsAtEnable),
                    Step::Ask {
                        request: Request::Power(true),
                        wait: Wait::Power,
                        optional: false,
                    },
                    Step::Branch(Branch::PoweredOn),
                ];
                if let Some([lower, upper]) = self.config.drive_limits {
                    steps.extend([
                        Self::ask(Request::SetPositionLimitHigh(
                            self.scaling.position_to_raw(upper),
                        )),
                        Self::ask(Request::SetPositionLimitLow(
                            self.scaling.position_to_raw(lower),
                        )),
                        Self::ask(Request::EnablePositionLimits(true)),
                    ]);
                }
                steps.extend([
                    Self::ask(Request::SetMode(Mode::Position)),
                    Step::Branch(Branch::ForgetReading),
                ]);
                steps.extend(self.read_steps());
                steps.extend([
                    Step::Branch(Branch::StoreReading),
                    Step::Branch(Branch::Hold),
                ]);
                steps
            }
            Work::Op(ServoOp::Read) => {
                let mut steps = self.read_steps();
                steps.push(Step::Branch(Branch::StoreReading));
                steps
            }
            Work::Op(ServoOp::Target(turns)) => match self.target_request(turns) {
                Ok(request) => {
                    self.last_target = Some(turns);
                    vec![Step::Send(request)]
                }
                Err(e) => {
                    if !internal {
                        self.push_event(ScaEvent::Done { id, result: Err(e) });
                    }
                    return;
                }
            },
            Work::Op(ServoOp::Stop(_)) => vec![Step::Ask {
                request: Request::Power(false),
                wait: Wait::Power,
                optional: false,
            }],
            Work::Op(ServoOp::ClearFaults) => vec![
                Self::ask(Request::ClearAlarms),
                Self::ask(Request::ReadAlarms),
                Step::Branch(Branch::NoAlarms),
            ],
            Work::Ping => {
                self.next_ping =
                    Some(now + Duration::from_millis(self.config.heartbeat_interval_ms));
                let mut steps = vec![
                    Step::Ask {
                        request: Request::Heartbeat,
                        wait: Wait::Heartbeat,
                        optional: false,
                    },
                    Step::Branch(Branch::Online),
                ];
                if self.config.poll_alarms {
                    steps.extend([
                        Self::ask(Request::ReadAlarms),
                        Step::Branch(Branch::PingAlarms),
                    ]);
                }
                steps
            }
            Work::Raw(request @ Request::SetPosition(_)) => vec![Step::Send(request)],
            Work::Raw(request) => vec![Self::ask(request)],
        };
        self.job = Some(Job {
            id,
            work,
            steps: steps.into(),
            retries,
            scratch: Scratch::default(),
            internal,
        });
    }

    /// The request for a position target, after the checks.
    fn target_request(&self, turns: f64) -> Result<Request, RigError> {
        if !self.enabled {
            return Err(self.state_error("not enabled: call enable() before set_target()"));
        }
        self.check_target(turns)?;
        Ok(Request::SetPosition(self.scaling.position_to_raw(turns)))
    }

    /// Checks a target against the limits and the one-turn step rule.
    fn check_target(&self, turns: f64) -> Result<(), RigError> {
        if !turns.is_finite() {
            return Err(RigError::OutOfRange {
                what: "SCA position target (motor turns)",
                value: turns,
                reason: "not a finite number",
            });
        }
        let units = turns / self.config.turns_per_unit;
        if units.abs() > self.config.position_limit {
            return Err(RigError::OutOfRange {
                what: "SCA position target (motor turns)",
                value: turns,
                reason: "beyond the actuator's position limit (default ±127 turns)",
            });
        }
        if let Some([lower, upper]) = self.config.drive_limits
            && !(lower..=upper).contains(&turns)
        {
            return Err(RigError::OutOfRange {
                what: "SCA position target (motor turns)",
                value: turns,
                reason: "outside the configured drive limits",
            });
        }
        if let Some(reading) = self.last_reading {
            let step = (turns - reading.position) / self.config.turns_per_unit;
            if step.abs() > self.config.max_step {
                return Err(RigError::OutOfRange {
                    what: "SCA position step from the last reading (motor turns)",
                    value: turns - reading.position,
                    reason: "more than one turn: the drive would ignore it (alarm 0x0200)",
                });
            }
        }
        Ok(())
    }

    fn timeout_of(&self, wait: Wait) -> Duration {
        Duration::from_millis(match wait {
            Wait::Reply => self.config.reply_timeout_ms,
            Wait::Power => self.config.power_timeout_ms,
            Wait::Heartbeat => self.config.heartbeat_timeout_ms,
        })
    }

    fn drive(&mut self, now: Time) {
        loop {
            if self.pending.is_some() {
                return;
            }
            let Some(job) = self.job.as_mut() else {
                let Some((id, work, internal)) = self.ops.pop() else {
                    return;
                };
                self.begin(id, work, internal, now);
                continue;
            };
            let Some(step) = job.steps.pop_front() else {
                self.finish();
                continue;
            };
            if let Err(e) = self.run(step, now) {
                self.fail(e);
            }
        }
    }

    fn send(&mut self, request: &Request) -> Result<(), RigError> {
        let frame = self.codec.encode_request(request).map_err(BusError::from)?;
        self.tx.push_back(frame);
        Ok(())
    }

    fn run(&mut self, step: Step, now: Time) -> Result<(), RigError> {
        match step {
            Step::Ask {
                request,
                wait,
                optional,
            } => {
                self.send(&request)?;
                self.pending = Some(Pending {
                    request,
                    wait,
                    optional,
                    deadline: now + self.timeout_of(wait),
                });
            }
            Step::Send(request) => self.send(&request)?,
            Step::Branch(b) => self.branch(b)?,
        }
        Ok(())
    }

    fn job_mut(&mut self) -> Result<&mut Job, RigError> {
        self.job.as_mut().ok_or_else(|| RigError::State {
            device: self.name.clone(),
            what: "no operation running".into(),
        })
    }

    fn push_front(&mut self, steps: &[Step]) -> Result<(), RigError> {
        let job = self.job_mut()?;
        for step in steps.iter().rev() {
            job.steps.push_front(*step);
        }
        Ok(())
    }

    fn branch(&mut self, branch: Branch) -> Result<(), RigError> {
        let s = self.job_mut()?.scratch;
        match branch {
            Branch::Online => {
                if s.online == Some(false) {
                    return Err(self.state_error("heartbeat reports the actuator not ready"));
                }
            }
            Branch::AlarmsAtEnable => {
                let bits = s.alarms.unwrap_or_default();
                if !bits.is_empty() {
                    if !self.config.clear_alarms_on_enable {
                        return Err(self.alarm_error(bits));
                    }
                    self.push_front(&[
                        Self::ask(Request::ClearAlarms),
                        Self::ask(Request::ReadAlarms),
                        Step::Branch(Branch::NoAlarms),
                    ])?;
                }
            }
            Branch::NoAlarms => {
                let bits = s.alarms.unwrap_or_default();
                if !bits.is_empty() {
                    return Err(self.alarm_error(bits));
                }
            }
            Branch::PoweredOn => self.enabled = true,
            Branch::ForgetReading => self.last_reading = None,
            Branch::StoreReading => {
                let (position, speed, current) = match s.combined {
                    Some((p, v, c)) => self.scaling.combined_from_raw(p, v, c),
                    None => (
                        self.scaling.position_from_raw(s.position.unwrap_or(0)),
                        self.scaling.speed_from_raw(s.speed.unwrap_or(0)),
                        self.scaling.current_from_raw(s.current.unwrap_or(0)),
                    ),
                };
                self.last_reading = Some(ServoReading {
                    position,
                    speed,
                    current: Some(current),
                    torque: None,
                    enabled: self.enabled,
                    alarms: u32::from(self.alarms.0),
                });
            }
            Branch::Hold => {
                let here = self.last_reading.map_or(0.0, |r| r.position);
                let request = self.target_request(here)?;
                self.last_target = Some(here);
                self.push_front(&[Step::Send(request)])?;
            }
            Branch::PingAlarms => {
                let bits = s.alarms.unwrap_or_default();
                if !bits.is_empty() {
                    // A fault may have switched the motor off.
                    self.push_front(&[
                        Step::Ask {
                            request: Request::ReadPower,
                            wait: Wait::Reply,
                            optional: true,
                        },
                        Step::Branch(Branch::AlarmFault),
                    ])?;
                }
            }
            Branch::AlarmFault => {
                if let Some(on) = s.power {
                    self.enabled = on;
                }
                return Err(self.alarm_error(s.alarms.unwrap_or_default()));
            }
        }
        Ok(())
    }

    fn finish(&mut self) {
        let Some(job) = self.job.take() else {
            return;
        };
        let outcome = match job.work {
            Work::Op(ServoOp::Enable) => ScaOutcome::Enabled,
            Work::Op(ServoOp::Read) => ScaOutcome::Reading(self.last_reading.unwrap_or_default()),
            Work::Op(ServoOp::Target(_)) => ScaOutcome::TargetSet,
            Work::Op(ServoOp::Stop(level)) => {
                self.enabled = false;
                self.last_target = None;
                ScaOutcome::Stopped(level)
            }
            Work::Op(ServoOp::ClearFaults) => ScaOutcome::Cleared,
            Work::Ping => ScaOutcome::Alive,
            Work::Raw(_) => ScaOutcome::Raw(job.scratch.reply),
        };
        if !job.internal {
            self.push_event(ScaEvent::Done {
                id: job.id,
                result: Ok(outcome),
            });
        }
    }

    fn fail(&mut self, error: RigError) {
        self.pending = None;
        if let Some(job) = self.job.take() {
            if job.internal {
                self.push_event(ScaEvent::Fault(error));
            } else {
                self.push_event(ScaEvent::Done {
                    id: job.id,
                    result: Err(error),
                });
            }
        }
    }

    /// Whether `reply` answers `request`.
    fn answers(request: Request, reply: &Reply) -> bool {
        match (request, reply) {
            (Request::Heartbeat, Reply::Heartbeat { .. })
            | (Request::ReadPower, Reply::Power { .. })
            | (Request::ReadMode, Reply::Mode(_))
            | (Request::ReadPosition, Reply::Position(_))
            | (Request::ReadSpeed, Reply::Speed(_))
            | (Request::ReadCurrent, Reply::Current(_))
            | (Request::ReadCombined, Reply::Combined { .. })
            | (Request::ReadAlarms, Reply::Alarms(_)) => true,
            (request, Reply::Ack { command: c, .. }) => {
                *c == match request {
                    Request::Power(_) => command::POWER,
                    Request::SetMode(_) => command::SET_MODE,
                    Request::ClearAlarms => command::CLEAR_ALARMS,
                    Request::SetPositionLimitHigh(_) => command::POSITION_LIMIT_HIGH,
                    Request::SetPositionLimitLow(_) => command::POSITION_LIMIT_LOW,
                    Request::EnablePositionLimits(_) => command::POSITION_LIMIT_ENABLE,
                    _ => return false,
                }
            }
            _ => false,
        }
    }

    fn on_reply(&mut self, reply: Reply, now: Time) {
        let Some(pending) = &self.pending else {
            return;
        };
        if !Self::answers(pending.request, &reply) {
            return;
        }
        self.pending = None;
        if let Err(e) = self.take_reply(reply) {
            self.fail(e);
        }
        self.drive(now);
    }

    fn take_reply(&mut self, reply: Reply) -> Result<(), RigError> {
        if let Reply::Ack {
            command,
            success: false,
        } = reply
        {
            return Err(self.state_error(format!(
                "refused command {command:#04x} (acknowledged with status 0)"
            )));
        }
        if let Reply::Alarms(bits) = reply {
            self.alarms = bits;
        }
        let s = &mut self.job_mut()?.scratch;
        s.reply = Some(reply);
        match reply {
            Reply::Heartbeat { online } => s.online = Some(online),
            Reply::Power { enabled } => s.power = Some(enabled),
            Reply::Position(v) => s.position = Some(v),
            Reply::Speed(v) => s.speed = Some(v),
            Reply::Current(v) => s.current = Some(v),
            Reply::Combined {
                position,
                speed,
                current,
            } => s.combined = Some((position, speed, current)),
            Reply::Alarms(bits) => s.alarms = Some(bits),
            Reply::Ack { .. } | Reply::Mode(_) => {}
        }
        Ok(())
    }

    fn what(request: Request) -> String {
        match request {
            Request::Heartbeat => "heartbeat reply".into(),
            Request::Power(_)
            | Request::SetMode(_)
            | Request::ClearAlarms
            | Request::SetPositionLimitHigh(_)
            | Request::SetPositionLimitLow(_)
            | Request::EnablePositionLimits(_) => {
                let cmd = match request {
                    Request::Power(_) => command::POWER,
                    Request::SetMode(_) => command::SET_MODE,
                    Request::ClearAlarms => command::CLEAR_ALARMS,
                    Request::SetPositionLimitHigh(_) => command::POSITION_LIMIT_HIGH,
                    Request::SetPositionLimitLow(_) => command::POSITION_LIMIT_LOW,
                    _ => command::POSITION_LIMIT_ENABLE,
                };
                format!("acknowledgement of {cmd:#04x}")
            }
            Request::ReadPower => "reply to 0x2b".into(),
            Request::ReadMode => "reply to 0x55".into(),
            Request::ReadPosition => "reply to 0x06".into(),
            Request::ReadSpeed => "reply to 0x05".into(),
            Request::ReadCurrent => "reply to 0x04".into(),
            Request::ReadCombined => "reply to 0x94".into(),
            Request::ReadAlarms => "reply to 0xff".into(),
            Request::SetPosition(_) => "nothing (no reply)".into(),
        }
    }

    fn check_time(&mut self, now: Time) {
        if let Some(pending) = &self.pending
            && now >= pending.deadline
        {
            let (request, wait, optional) = (pending.request, pending.wait, pending.optional);
            self.pending = None;
            let retry = self.job.as_mut().is_some_and(|job| {
                let retry = job.retries > 0;
                job.retries = job.retries.saturating_sub(1);
                retry
            });
            if optional {
                // Nothing stored: the step that follows goes on without it.
            } else if retry {
                self.retried += 1;
                let note = format!(
                    "{}: {} timed out at enable and was asked again",
                    self.name,
                    Self::what(request)
                );
                if !self.notes.contains(&note) {
                    self.notes.push(note);
                }
                if let Ok(job) = self.job_mut() {
                    job.steps.push_front(Step::Ask {
                        request,
                        wait,
                        optional,
                    });
                }
            } else {
                let e = RigError::Timeout {
                    device: self.name.clone(),
                    expected: Self::what(request),
                    timeout_ms: millis(self.timeout_of(wait)),
                };
                self.fail(e);
            }
        }
        if self.auto_ping && self.job.is_none() && self.ops.is_empty() && self.ping_due(now) {
            self.submit(Work::Ping, true, now);
        }
        self.drive(now);
    }

    /// Takes in any frame from the bus: this actuator's replies are decoded, the rest counted.
    pub fn take_frame(&mut self, frame: &CanFrame, now: Time) {
        match self.codec.decode_reply(frame) {
            Ok(reply) => {
                self.stats.received += 1;
                self.on_reply(reply, now);
            }
            Err(e) => self.stats.count(&e),
        }
    }
}

impl ServoDriver for ScaDrive {
    fn name(&self) -> &str {
        &self.name
    }

    fn accepts(&self, frame: &CanFrame) -> bool {
        !frame.is_extended() && frame.id() == self.codec.id()
    }

    fn handle_frame(&mut self, frame: &CanFrame, now: Time) {
        self.take_frame(frame, now);
    }

    fn handle_timeout(&mut self, now: Time) {
        self.check_time(now);
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        let frame = self.tx.pop_front()?;
        self.stats.sent += 1;
        Some(frame)
    }

    fn poll_timeout(&self) -> Option<Time> {
        let ping = (self.auto_ping && self.job.is_none() && self.ops.is_empty())
            .then(|| self.next_ping.unwrap_or_default());
        match (self.pending.as_ref().map(|p| p.deadline), ping) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    fn poll_event(&mut self) -> Option<ServoEvent> {
        self.events.pop_front().map(|event| match event {
            ScaEvent::Done { id, result } => ServoEvent::Done {
                id,
                result: result.map(|outcome| match outcome {
                    ScaOutcome::Enabled => Completed::Enabled,
                    ScaOutcome::Reading(r) => Completed::Reading(r),
                    ScaOutcome::TargetSet => Completed::TargetSet,
                    ScaOutcome::Stopped(level) => Completed::Stopped(level),
                    ScaOutcome::Cleared => Completed::Cleared,
                    ScaOutcome::Alive | ScaOutcome::Raw(_) => Completed::Raw,
                }),
            },
            ScaEvent::Fault(e) => ServoEvent::Fault(e),
        })
    }

    fn start(&mut self, op: ServoOp, now: Time) -> OpId {
        self.submit(Work::Op(op), false, now)
    }

    fn is_busy(&self) -> bool {
        self.job.as_ref().is_some_and(|j| !j.internal) || self.ops.has_reported()
    }

    /// Power off is the protocol's only stop: it is sent, and sent once more if not confirmed.
    fn stop_chain(&self, _first: StopLevel) -> Vec<StopLevel> {
        vec![StopLevel::Disable, StopLevel::Disable]
    }

    fn is_enabled(&self) -> bool {
        self.enabled
    }

    fn notes(&self) -> Vec<String> {
        self.notes.clone()
    }

    fn stats(&self) -> FrameStats {
        self.stats
    }

    fn count_foreign(&mut self) {
        self.stats.foreign += 1;
    }
}
