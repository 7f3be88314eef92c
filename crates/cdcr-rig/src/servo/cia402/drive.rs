//! [`Cia402Drive`]: one CiA 402 drive in profile position mode as a sans-IO state machine.
//!
//! Every operation is a queue of steps (an NMT command, an SDO transfer, a wait on the
//! statusword, a decision on what the drive answered), run one after the other as replies
//! arrive. One SDO transfer is outstanding at a time (CiA 301's expedited client); NMT commands
//! need no reply. Nothing here reads a clock or touches a bus: the caller gives frames and the
//! time, and takes frames and [`Cia402Event`]s.
//!
//! - Enable: NMT pre-operational; 0x1000 must be a CiA 402 device; heartbeat producer 0x1017;
//!   heartbeat consumer 0x1016 sub 1 on the host's heartbeat (0 first, then
//!   `host_node << 16 | consumer_time_ms`; a drive without 0x1016 is noted, not refused); mode
//!   0x6060 = 1 and the optional profile velocity and acceleration; the optional objects probed
//!   once (0x6075 rated current when not configured, 0x606C velocity actual, 0x6078 current
//!   actual, 0x6077 torque actual: an SDO abort means absent, and reads skip them); 0x6061 = 1;
//!   NMT start; then the
//!   state machine walked from wherever it is to OPERATION ENABLED (fault reset 0x00 → 0x80,
//!   then 0x06 → 0x07 → 0x0F), each step checked in 0x6041. A transfer that times out is sent
//!   again up to [`Cia402Config::enable_retries`] times.
//! - Read: 0x6041, 0x6064, 0x606C (if present; else the speed is the change of position since
//!   the last read), then the load: 0x6077 torque actual where the drive has it (the reading's
//!   `torque`, and as `current` the torque-producing current it stands for, with the rated
//!   current), else 0x6078 current actual (if present and the rated current known). A drive in
//!   FAULT is a
//!   [`RigError::Emergency`] with 0x603F and 0x1001 where it has them.
//! - Target: checks OPERATION ENABLED, writes 0x607A, raises controlword bit 4 (and bit 5 if
//!   configured), waits for statusword bit 12, lowers bit 4.
//! - Stops: quick stop (0x02, confirmed when the drive leaves OPERATION ENABLED), disable
//!   voltage (0x00, confirmed in SWITCH ON DISABLED, NOT READY or FAULT), NMT stop (confirmed by
//!   a heartbeat showing STOPPED, at once if the drive has no heartbeat).
//! - Supervision: a boot-up after enable, an NMT STOPPED the host did not ask for, an emergency
//!   (other than "no error"), and a heartbeat overdue by `heartbeat_timeout_ms` are
//!   [`Cia402Event::Fault`]s. During enable, an emergency that comes before the drive is seen
//!   out of FAULT tells of the fault the enable's reset clears (a drive cut off from the host
//!   sends its heartbeat loss, 0x8130, when the enable takes it out of NMT STOPPED): once the
//!   reset clears it, it is a note; if the drive was not in FAULT, or the enable ends first, it
//!   is a fault.

use std::collections::VecDeque;
use std::time::Duration;

use super::codec::{
    EMCY_BASE, Emergency, HEARTBEAT_BASE, Heartbeat, Nmt, NmtCommand, NmtState, NodeId,
    ObjectAddress, SDO_RESPONSE_BASE, SdoRequest, SdoRequestKind, SdoResponse, SdoResponseKind,
    SdoValue, emergency_text, sdo_abort_text,
};
use super::profile::{
    Cia402Config, Cia402Scaling, DriveState, controlword, current_amps, object, state_name,
    statusword,
};
use crate::error::{BusError, FrameStats, RigError};
use crate::frame::CanFrame;
use crate::servo::{
    Completed, OpId, OpQueue, ServoDriver, ServoEvent, ServoOp, ServoReading, StopLevel, Time,
    millis,
};

/// Events kept at most; beyond it the newest are dropped (the first fault is what matters).
const MAX_EVENTS: usize = 256;
/// Pause between statusword reads while waiting for the drive to change state.
const STATE_POLL_INTERVAL: Duration = Duration::from_millis(1);
/// State-machine steps enable takes at most (fault → … → OPERATION ENABLED is five).
const MAX_ENABLE_STEPS: usize = 8;

/// What a finished operation of [`Cia402Drive`] produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Cia402Outcome {
    /// Enable reached OPERATION ENABLED.
    Enabled,
    /// A read.
    Reading(ServoReading),
    /// The drive acknowledged the set-point.
    TargetSet,
    /// The stop was confirmed.
    Stopped(StopLevel),
    /// Faults cleared.
    Cleared,
    /// A raw SDO upload's value.
    Value(SdoValue),
    /// A raw SDO download was acknowledged, or an NMT command sent.
    Sent,
}

/// Something [`Cia402Drive`] reports.
#[derive(Debug)]
pub enum Cia402Event {
    /// An operation finished.
    Done {
        /// Which.
        id: OpId,
        /// Its outcome.
        result: Result<Cia402Outcome, RigError>,
    },
    /// The drive failed on its own (emergency, reboot, NMT STOPPED, heartbeat lost).
    Fault(RigError),
}

/// What a job does.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Work {
    Op(ServoOp),
    Sdo(SdoRequest),
    Nmt(NmtCommand),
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
        )
    }
}

/// Where an uploaded value goes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Slot {
    Statusword,
    Position,
    Velocity,
    Current,
    Torque,
    DeviceType,
    RatedCurrent,
    ErrorCode,
    ErrorRegister,
    /// A raw upload.
    Value,
    /// 0x606C probed at enable.
    HasVelocity,
    /// 0x6078 probed at enable.
    HasCurrent,
    /// 0x6077 probed at enable.
    HasTorque,
    /// 0x1016 written at enable.
    HasConsumer,
}

/// What to do with an SDO reply.
#[derive(Clone, Copy, Debug, PartialEq)]
enum OnReply {
    /// A download that must succeed.
    Expect,
    /// An upload that must succeed, stored.
    Store(Slot),
    /// An optional object: an abort means the drive does not have it.
    Probe(Slot),
    /// A statusword (or 0x6061) read for a wait.
    Await(Await),
}

/// A condition on the drive a wait holds out for.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Until {
    State(DriveState),
    NotState(DriveState),
    NotFault,
    Disabled,
    /// Statusword bit 12 set, or the drive left OPERATION ENABLED (and is not faulted).
    Acked,
    /// Statusword bit 12 clear, or the drive left OPERATION ENABLED.
    AckFree,
    /// 0x6061 shows profile position.
    ProfilePosition,
}

impl Until {
    fn holds(self, state: Option<DriveState>, word: u16) -> bool {
        use DriveState as S;
        match self {
            Until::State(s) => state == Some(s),
            Until::NotState(s) => state != Some(s),
            Until::NotFault => !state.is_some_and(DriveState::is_fault),
            Until::Disabled => matches!(
                state,
                Some(
                    S::SwitchOnDisabled | S::NotReadyToSwitchOn | S::Fault | S::FaultReactionActive
                )
            ),
            Until::Acked => {
                word & statusword::SET_POINT_ACKNOWLEDGE != 0
                    || !state.is_some_and(|s| s == S::OperationEnabled || s.is_fault())
            }
            Until::AckFree => {
                state != Some(S::OperationEnabled) || word & statusword::SET_POINT_ACKNOWLEDGE == 0
            }
            Until::ProfilePosition => {
                i8::from_le_bytes([word.to_le_bytes()[0]]) == object::MODE_PROFILE_POSITION
            }
        }
    }
}

/// What a wait does when time runs out.
#[derive(Clone, Copy, Debug, PartialEq)]
enum OnTimeout {
    /// Fails with a state error.
    Fail,
    /// Fails with the drive's fault (0x603F, 0x1001).
    Fault,
    /// From QUICK STOP ACTIVE a drive whose quick-stop option code does not allow transition
    /// 16: through SWITCH ON DISABLED instead.
    DisableVoltage,
}

/// Reading the statusword (or 0x6061) until a condition holds, or a timeout.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Await {
    until: Until,
    step: &'static str,
    want: &'static str,
    allow_fault: bool,
    on_timeout: OnTimeout,
    timeout: Duration,
    deadline: Option<Time>,
}

impl Await {
    fn object(&self) -> u16 {
        if self.until == Until::ProfilePosition {
            object::MODES_OF_OPERATION_DISPLAY
        } else {
            object::STATUSWORD
        }
    }
}

/// A decision taken on what the drive answered so far.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Branch {
    CheckDeviceType,
    ArmHeartbeat,
    ConfigureConsumer,
    ConsumerEntry,
    ProbeOptional,
    MarkConfigured,
    Walk,
    FaultResetDone,
    /// A read found the drive in FAULT?
    ReadFault,
    RequireEnabled,
    /// Buffered set-points: wait for a free buffer.
    BufferFree,
    /// Bit 4 left high by a set-point that failed half-way: lowered first, so the next one is
    /// a rising edge (only ever in OPERATION ENABLED).
    LowerSetPoint,
    ClearFaults,
    /// The drive's fault as the job's error.
    FailWithFault,
    /// An NMT stop: wait for the heartbeat showing STOPPED.
    AwaitStopped,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Step {
    Nmt(NmtCommand),
    Sdo(SdoRequest, OnReply),
    Await(Await),
    Pause(Duration),
    Branch(Branch),
}

#[derive(Clone, Copy, Debug, Default)]
struct Scratch {
    sw: Option<u16>,
    position: Option<i32>,
    velocity: Option<i32>,
    current: Option<i16>,
    torque: Option<i16>,
    device_type: Option<u32>,
    error_code: Option<u16>,
    error_register: Option<u8>,
    value: Option<SdoValue>,
}

struct Job {
    id: OpId,
    work: Work,
    steps: VecDeque<Step>,
    /// SDO timeouts this job may still retry.
    retries: u8,
    scratch: Scratch,
    walk_steps: usize,
    paused_until: Option<Time>,
    /// Waiting for a heartbeat showing STOPPED until then.
    stopped_by: Option<Time>,
    internal: bool,
    /// An enable that has not yet seen the drive out of FAULT: an emergency now tells of the
    /// fault its fault reset is about to clear (a drive that was cut off sends the heartbeat
    /// loss it noticed, 0x8130, when NMT lets it), so it waits in `deferred`.
    clearing: bool,
    /// The latest such emergency: dropped (with a note) once the fault reset clears it; a
    /// fault if the drive turns out not to be in FAULT, or the enable ends first.
    deferred: Option<Emergency>,
}

struct Pending {
    request: SdoRequest,
    on: OnReply,
    deadline: Time,
}

/// One CiA 402 drive in profile position mode, driven over SDO (see the
/// [module documentation](self)).
pub struct Cia402Drive {
    config: Cia402Config,
    node: NodeId,
    scaling: Cia402Scaling,
    name: String,
    stats: FrameStats,
    sdo_timeout: Duration,
    state_timeout: Duration,
    heartbeat_timeout: Duration,
    rated_current_ma: Option<u32>,
    has_velocity: bool,
    has_current: bool,
    /// Torque actual 0x6077, as probed at enable (not read before).
    has_torque: bool,
    has_consumer: Option<bool>,
    notes: Vec<String>,
    nmt_state: Option<NmtState>,
    last_heartbeat: Option<Time>,
    /// When heartbeat supervision started (enable configured 0x1017), if it has.
    watch_since: Option<Time>,
    heartbeat_reported: bool,
    configured: bool,
    nmt_stop_sent: Option<Time>,
    alarms: u16,
    last_emergency: Option<Emergency>,
    statusword: Option<u16>,
    last_controlword: Option<u16>,
    reading: ServoReading,
    last_read: Option<(Time, i32)>,
    job: Option<Job>,
    ops: OpQueue<Work>,
    pending: Option<Pending>,
    tx: VecDeque<CanFrame>,
    events: VecDeque<Cia402Event>,
    retried: u64,
}

impl Cia402Drive {
    /// A driver for the drive `config` describes. Sends nothing until an operation starts.
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration is invalid.
    pub fn new(config: Cia402Config) -> Result<Self, RigError> {
        config.validate()?;
        let node = config.node()?;
        Ok(Self {
            node,
            scaling: config.scaling(),
            name: format!("CiA 402 node {node}"),
            stats: FrameStats::default(),
            sdo_timeout: Duration::from_millis(config.sdo_timeout_ms),
            state_timeout: Duration::from_millis(config.state_timeout_ms),
            heartbeat_timeout: Duration::from_millis(config.heartbeat_timeout_ms),
            rated_current_ma: config.rated_current_ma,
            has_velocity: true,
            has_current: true,
            has_torque: false,
            has_consumer: None,
            notes: Vec::new(),
            nmt_state: None,
            last_heartbeat: None,
            watch_since: None,
            heartbeat_reported: false,
            configured: false,
            nmt_stop_sent: None,
            alarms: 0,
            last_emergency: None,
            statusword: None,
            last_controlword: None,
            reading: ServoReading::default(),
            last_read: None,
            job: None,
            ops: OpQueue::new(),
            pending: None,
            tx: VecDeque::new(),
            events: VecDeque::new(),
            retried: 0,
            config,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &Cia402Config {
        &self.config
    }

    /// The node id.
    #[must_use]
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The NMT state of the drive's latest heartbeat, if one came.
    #[must_use]
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.nmt_state
    }

    /// The latest emergency message from the drive (including "error reset" ones).
    #[must_use]
    pub fn last_emergency(&self) -> Option<Emergency> {
        self.last_emergency
    }

    /// The motor rated current in use, mA (configured or read from 0x6075 at enable).
    #[must_use]
    pub fn rated_current_ma(&self) -> Option<u32> {
        self.rated_current_ma
    }

    /// Whether the drive has velocity actual value 0x606C (as probed at enable).
    #[must_use]
    pub fn has_velocity(&self) -> bool {
        self.has_velocity
    }

    /// Whether the drive has torque actual value 0x6077 (as probed at enable; false before):
    /// its reads then report the torque, and the current from it.
    #[must_use]
    pub fn has_torque(&self) -> bool {
        self.has_torque
    }

    /// Whether the drive has a heartbeat consumer 0x1016 (`None` before enable).
    #[must_use]
    pub fn has_consumer(&self) -> Option<bool> {
        self.has_consumer
    }

    /// SDO transfers sent again after a timeout, in all.
    #[must_use]
    pub fn retried(&self) -> u64 {
        self.retried
    }

    /// The latest reading.
    #[must_use]
    pub fn reading(&self) -> ServoReading {
        self.reading
    }

    /// The heartbeat timeout error if the drive's heartbeat is overdue at `now`.
    #[must_use]
    pub fn heartbeat_overdue(&self, now: Time) -> Option<RigError> {
        let since = self.watch_since?;
        let last = self.last_heartbeat.map_or(since, |t| t.max(since));
        (now.saturating_sub(last) > self.heartbeat_timeout)
            .then(|| self.timeout("heartbeat".into(), self.heartbeat_timeout))
    }

    /// Starts a raw SDO transfer (what the blocking adapter's `sdo_upload` and `sdo_download`
    /// use); its outcome is [`Cia402Outcome::Value`] or [`Cia402Outcome::Sent`].
    pub fn start_sdo(&mut self, request: SdoRequest, now: Time) -> OpId {
        self.submit(Work::Sdo(request), false, now)
    }

    /// Sends NMT `command` to this node (outcome [`Cia402Outcome::Sent`]).
    pub fn start_nmt(&mut self, command: NmtCommand, now: Time) -> OpId {
        self.submit(Work::Nmt(command), false, now)
    }

    /// The next event, in the driver's own terms.
    pub fn poll_cia402_event(&mut self) -> Option<Cia402Event> {
        self.events.pop_front()
    }

    /// Counts a reply that did not have the width its object has (the blocking adapter's typed
    /// reads check it).
    pub fn count_malformed_reply(&mut self) {
        self.stats.received = self.stats.received.saturating_sub(1);
        self.stats.malformed += 1;
    }

    fn submit(&mut self, work: Work, internal: bool, now: Time) -> OpId {
        let preempts = work.preempts();
        let running = if preempts {
            // A stop (or an enable) goes first: whatever ran or waited ends now.
            self.pending = None;
            self.end_job().map(|job| (job.id, job.internal))
        } else {
            None
        };
        let (id, ended) = self
            .ops
            .submit(work, internal, preempts, Work::same_kind, running);
        for (old, why) in ended {
            self.push_event(Cia402Event::Done {
                id: old,
                result: Err(self.preempted(why)),
            });
        }
        self.drive(now);
        id
    }

    fn push_event(&mut self, event: Cia402Event) {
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

    fn state_error(&self, what: String) -> RigError {
        RigError::State {
            device: self.name.clone(),
            what,
        }
    }

    fn timeout(&self, expected: String, timeout: Duration) -> RigError {
        RigError::Timeout {
            device: self.name.clone(),
            expected,
            timeout_ms: millis(timeout),
        }
    }

    fn wait(until: Until, step: &'static str, want: &'static str, timeout: Duration) -> Await {
        Await {
            until,
            step,
            want,
            allow_fault: false,
            on_timeout: OnTimeout::Fail,
            timeout,
            deadline: None,
        }
    }

    fn controlword(cw: u16) -> Step {
        Step::Sdo(
            SdoRequest::download(
                ObjectAddress::new(object::CONTROLWORD, 0),
                SdoValue::from_u16(cw),
            ),
            OnReply::Expect,
        )
    }

    fn upload(index: u16, on: OnReply) -> Step {
        Step::Sdo(SdoRequest::upload(ObjectAddress::new(index, 0)), on)
    }

    fn download(index: u16, subindex: u8, value: SdoValue, on: OnReply) -> Step {
        Step::Sdo(
            SdoRequest::download(ObjectAddress::new(index, subindex), value),
            on,
        )
    }

    /// Sets a job up; a job that fails before sending anything reports at once.
    fn begin(&mut self, id: OpId, work: Work, internal: bool) {
        use Step as St;
        let mut retries = 0;
        let steps: Vec<Step> = match work {
            Work::Op(ServoOp::Enable) => {
                retries = self.config.enable_retries;
                self.notes.clear();
                self.nmt_stop_sent = None;
                // Until NMT start, the drive's own state changes (out of an NMT stop, a
                // reboot) are enable's business, not faults.
                self.configured = false;
                let mut steps = vec![
                    St::Nmt(NmtCommand::EnterPreOperational),
                    Self::upload(object::DEVICE_TYPE, OnReply::Store(Slot::DeviceType)),
                    St::Branch(Branch::CheckDeviceType),
                    Self::download(
                        object::HEARTBEAT_PRODUCER_TIME,
                        0,
                        SdoValue::from_u16(self.config.heartbeat_producer_ms),
                        OnReply::Expect,
                    ),
                    St::Branch(Branch::ArmHeartbeat),
                    St::Branch(Branch::ConfigureConsumer),
                    Self::download(
                        object::MODES_OF_OPERATION,
                        0,
                        SdoValue::from_i8(object::MODE_PROFILE_POSITION),
                        OnReply::Expect,
                    ),
                ];
                if let Some(v) = self.config.profile_velocity {
                    match self.scaling.profile_velocity(v) {
                        Ok(units) => steps.push(Self::download(
                            object::PROFILE_VELOCITY,
                            0,
                            SdoValue::from_u32(units),
                            OnReply::Expect,
                        )),
                        Err(e) => return self.refuse(id, internal, e),
                    }
                }
                if let Some(a) = self.config.profile_acceleration {
                    match self.scaling.profile_acceleration(a) {
                        Ok(units) => steps.push(Self::download(
                            object::PROFILE_ACCELERATION,
                            0,
                            SdoValue::from_u32(units),
                            OnReply::Expect,
                        )),
                        Err(e) => return self.refuse(id, internal, e),
                    }
                }
                steps.extend([
                    St::Branch(Branch::ProbeOptional),
                    St::Await(Self::wait(
                        Until::ProfilePosition,
                        "mode 0x6060 = 1",
                        "modes of operation display 0x6061 = 1 (profile position)",
                        self.state_timeout,
                    )),
                    St::Nmt(NmtCommand::Start),
                    St::Branch(Branch::MarkConfigured),
                    Self::upload(object::STATUSWORD, OnReply::Store(Slot::Statusword)),
                    St::Branch(Branch::Walk),
                ]);
                steps
            }
            Work::Op(ServoOp::Read) => {
                let mut steps = vec![
                    Self::upload(object::STATUSWORD, OnReply::Store(Slot::Statusword)),
                    St::Branch(Branch::ReadFault),
                    Self::upload(object::POSITION_ACTUAL, OnReply::Store(Slot::Position)),
                ];
                // Optional objects: an abort here (a read before enable probed them) means absent.
                if self.has_velocity {
                    steps.push(Self::upload(
                        object::VELOCITY_ACTUAL,
                        OnReply::Probe(Slot::Velocity),
                    ));
                }
                // The load: torque actual where the drive has it, else current actual.
                if self.has_torque {
                    steps.push(Self::upload(
                        object::TORQUE_ACTUAL,
                        OnReply::Probe(Slot::Torque),
                    ));
                } else if self.has_current && self.rated_current_ma.is_some() {
                    steps.push(Self::upload(
                        object::CURRENT_ACTUAL,
                        OnReply::Probe(Slot::Current),
                    ));
                }
                steps
            }
            Work::Op(ServoOp::Target(turns)) => {
                let counts = match self.scaling.position_counts(turns) {
                    Ok(c) => c,
                    Err(e) => return self.refuse(id, internal, e),
                };
                let base = self.set_point_base();
                // The state is checked before the controlword is written: 0x0F/0x1F/0x3F are
                // also the enable-operation command, which would bring a stopped drive back
                // (transitions 4 and 16).
                let mut steps = vec![
                    Self::upload(object::STATUSWORD, OnReply::Store(Slot::Statusword)),
                    St::Branch(Branch::RequireEnabled),
                    St::Branch(Branch::LowerSetPoint),
                ];
                if !self.config.change_set_immediately {
                    steps.push(St::Branch(Branch::BufferFree));
                }
                steps.extend([
                    Self::download(
                        object::TARGET_POSITION,
                        0,
                        SdoValue::from_i32(counts),
                        OnReply::Expect,
                    ),
                    Self::controlword(base | controlword::NEW_SET_POINT),
                    St::Await(Self::wait(
                        Until::Acked,
                        "new set-point (bit 4)",
                        "set-point acknowledge (bit 12)",
                        self.state_timeout,
                    )),
                    St::Branch(Branch::RequireEnabled),
                    Self::controlword(base),
                ]);
                steps
            }
            Work::Op(ServoOp::Stop(level)) => match level {
                StopLevel::QuickStop => vec![
                    Self::controlword(controlword::QUICK_STOP),
                    St::Await(Await {
                        allow_fault: true,
                        ..Self::wait(
                            Until::NotState(DriveState::OperationEnabled),
                            "quick stop (0x02)",
                            "a state other than OPERATION ENABLED",
                            self.state_timeout,
                        )
                    }),
                ],
                StopLevel::Disable => vec![
                    Self::controlword(controlword::DISABLE_VOLTAGE),
                    St::Await(Await {
                        allow_fault: true,
                        ..Self::wait(
                            Until::Disabled,
                            "disable voltage (0x00)",
                            "SWITCH ON DISABLED",
                            self.state_timeout,
                        )
                    }),
                ],
                StopLevel::NmtStop => {
                    vec![St::Nmt(NmtCommand::Stop), St::Branch(Branch::AwaitStopped)]
                }
            },
            Work::Op(ServoOp::ClearFaults) => vec![
                Self::upload(object::STATUSWORD, OnReply::Store(Slot::Statusword)),
                St::Branch(Branch::ClearFaults),
            ],
            Work::Sdo(request) if request.kind == SdoRequestKind::Upload => {
                vec![St::Sdo(request, OnReply::Store(Slot::Value))]
            }
            Work::Sdo(request) => vec![St::Sdo(request, OnReply::Expect)],
            Work::Nmt(command) => vec![St::Nmt(command)],
        };
        self.job = Some(Job {
            id,
            work,
            steps: steps.into(),
            retries,
            scratch: Scratch::default(),
            walk_steps: 0,
            paused_until: None,
            stopped_by: None,
            internal,
            clearing: matches!(work, Work::Op(ServoOp::Enable)),
            deferred: None,
        });
    }

    fn set_point_base(&self) -> u16 {
        if self.config.change_set_immediately {
            controlword::ENABLE_OPERATION | controlword::CHANGE_SET_IMMEDIATELY
        } else {
            controlword::ENABLE_OPERATION
        }
    }

    fn refuse(&mut self, id: OpId, internal: bool, error: RigError) {
        if !internal {
            self.push_event(Cia402Event::Done {
                id,
                result: Err(error),
            });
        }
    }

    /// Runs the job as far as it goes without an answer or the passing of time.
    fn drive(&mut self, now: Time) {
        loop {
            if self.pending.is_some() {
                return;
            }
            let Some(job) = self.job.as_mut() else {
                let Some((id, work, internal)) = self.ops.pop() else {
                    return;
                };
                self.begin(id, work, internal);
                continue;
            };
            if let Some(until) = job.paused_until {
                if now < until {
                    return;
                }
                job.paused_until = None;
            }
            if let Some(by) = job.stopped_by {
                if self.nmt_state == Some(NmtState::Stopped) {
                    job.stopped_by = None;
                } else if now >= by {
                    let e = self.timeout(
                        "a heartbeat showing NMT STOPPED".into(),
                        self.heartbeat_timeout,
                    );
                    self.fail(e);
                    continue;
                } else {
                    return;
                }
            }
            let Some(step) = job.steps.pop_front() else {
                self.finish(now);
                continue;
            };
            if let Err(e) = self.run(step, now) {
                self.fail(e);
            }
        }
    }

    fn job_mut(&mut self) -> Result<&mut Job, RigError> {
        self.job.as_mut().ok_or_else(|| RigError::State {
            device: self.name.clone(),
            what: "no operation running".into(),
        })
    }

    fn run(&mut self, step: Step, now: Time) -> Result<(), RigError> {
        match step {
            Step::Nmt(command) => {
                let frame = Nmt {
                    command,
                    node: Some(self.node),
                }
                .encode()
                .map_err(BusError::from)?;
                if command == NmtCommand::Stop {
                    self.nmt_stop_sent = Some(now);
                }
                self.tx.push_back(frame);
            }
            Step::Sdo(request, on) => {
                let frame = request.encode(self.node).map_err(BusError::from)?;
                self.tx.push_back(frame);
                self.pending = Some(Pending {
                    request,
                    on,
                    deadline: now + self.sdo_timeout,
                });
            }
            Step::Await(mut a) => {
                if a.deadline.is_none() {
                    a.deadline = Some(now + a.timeout);
                }
                let read = Self::upload(a.object(), OnReply::Await(a));
                self.job_mut()?.steps.push_front(read);
            }
            Step::Pause(d) => self.job_mut()?.paused_until = Some(now + d),
            Step::Branch(b) => self.branch(b, now)?,
        }
        Ok(())
    }

    fn push_front(&mut self, steps: &[Step]) -> Result<(), RigError> {
        let job = self.job_mut()?;
        for step in steps.iter().rev() {
            job.steps.push_front(*step);
        }
        Ok(())
    }

    /// The job fails with the drive's fault: 0x603F and 0x1001 are read (either may be absent)
    /// first.
    fn fail_with_fault(&mut self) -> Result<(), RigError> {
        let job = self.job_mut()?;
        job.steps.clear();
        job.steps.extend([
            Self::upload(object::ERROR_CODE, OnReply::Probe(Slot::ErrorCode)),
            Self::upload(object::ERROR_REGISTER, OnReply::Probe(Slot::ErrorRegister)),
            Step::Branch(Branch::FailWithFault),
        ]);
        Ok(())
    }

    fn fault_error(&mut self, scratch: &Scratch) -> RigError {
        let code = scratch
            .error_code
            .filter(|&c| c != 0)
            .unwrap_or(self.alarms);
        let register = scratch
            .error_register
            .or_else(|| self.last_emergency.map(|e| e.register))
            .unwrap_or(0);
        if code != 0 {
            self.alarms = code;
        }
        RigError::Emergency {
            device: self.name.clone(),
            code,
            register,
            text: format!("{} (drive in FAULT)", emergency_text(code)),
        }
    }

    fn branch(&mut self, branch: Branch, now: Time) -> Result<(), RigError> {
        use Step as St;
        let scratch = self.job_mut()?.scratch;
        let sw = scratch.sw.unwrap_or(0);
        let state = scratch.sw.and_then(DriveState::from_statusword);
        match branch {
            Branch::CheckDeviceType => {
                let device_type = scratch.device_type.unwrap_or(0);
                if device_type & 0xFFFF != object::PROFILE_402 {
                    return Err(self.state_error(format!(
                        "device type {device_type:#010x} is not a CiA 402 drive (profile {})",
                        device_type & 0xFFFF
                    )));
                }
            }
            Branch::ArmHeartbeat => {
                if self.config.heartbeat_producer_ms > 0 {
                    self.watch_since = Some(now);
                    self.last_heartbeat = None;
                    self.heartbeat_reported = false;
                } else {
                    self.watch_since = None;
                }
            }
            Branch::ConfigureConsumer => {
                if self.config.consumer_time_ms > 0 {
                    // An entry for a node id already watched is refused (CiA 301 0x1016):
                    // clear it first.
                    self.push_front(&[
                        Self::download(
                            object::HEARTBEAT_CONSUMER_TIME,
                            1,
                            SdoValue::from_u32(0),
                            OnReply::Probe(Slot::HasConsumer),
                        ),
                        St::Branch(Branch::ConsumerEntry),
                    ])?;
                } else {
                    self.has_consumer = Some(false);
                    self.notes.push(format!(
                        "{}: heartbeat consumer not configured (consumer_time_ms = 0): the drive \
                         will not stop by itself if the host dies",
                        self.name
                    ));
                }
            }
            Branch::ConsumerEntry => {
                if self.has_consumer == Some(true) {
                    let entry = (u32::from(self.config.host_node_id) << 16)
                        | u32::from(self.config.consumer_time_ms);
                    self.push_front(&[Self::download(
                        object::HEARTBEAT_CONSUMER_TIME,
                        1,
                        SdoValue::from_u32(entry),
                        OnReply::Expect,
                    )])?;
                }
            }
            Branch::ProbeOptional => {
                let mut probes = Vec::new();
                if self.config.rated_current_ma.is_none() {
                    probes.push(Self::upload(
                        object::MOTOR_RATED_CURRENT,
                        OnReply::Probe(Slot::RatedCurrent),
                    ));
                }
                probes.push(Self::upload(
                    object::VELOCITY_ACTUAL,
                    OnReply::Probe(Slot::HasVelocity),
                ));
                probes.push(Self::upload(
                    object::CURRENT_ACTUAL,
                    OnReply::Probe(Slot::HasCurrent),
                ));
                probes.push(Self::upload(
                    object::TORQUE_ACTUAL,
                    OnReply::Probe(Slot::HasTorque),
                ));
                self.push_front(&probes)?;
            }
            Branch::MarkConfigured => self.configured = true,
            Branch::Walk => self.walk(state, sw)?,
            Branch::FaultResetDone => {
                self.alarms = 0;
                self.cleared_by_reset();
            }
            Branch::ReadFault => {
                if state.is_some_and(DriveState::is_fault) {
                    self.fail_with_fault()?;
                }
            }
            Branch::RequireEnabled => match state {
                Some(DriveState::OperationEnabled) => {}
                Some(s) if s.is_fault() => self.fail_with_fault()?,
                _ => {
                    return Err(self.state_error(format!(
                        "cannot take a target in {}: not OPERATION ENABLED",
                        state_name(sw)
                    )));
                }
            },
            Branch::LowerSetPoint => {
                if self
                    .last_controlword
                    .is_some_and(|cw| cw & controlword::NEW_SET_POINT != 0)
                {
                    let base = self.set_point_base();
                    self.push_front(&[Self::controlword(base)])?;
                }
            }
            Branch::BufferFree => {
                if sw & statusword::SET_POINT_ACKNOWLEDGE != 0 {
                    self.push_front(&[
                        St::Await(Self::wait(
                            Until::AckFree,
                            "the previous set-point",
                            "a free set-point buffer (bit 12 clear)",
                            self.state_timeout,
                        )),
                        St::Branch(Branch::RequireEnabled),
                    ])?;
                }
            }
            Branch::ClearFaults => {
                self.alarms = 0;
                match state {
                    Some(DriveState::FaultReactionActive) => self.push_front(&[
                        St::Await(Await {
                            allow_fault: true,
                            ..Self::wait(
                                Until::State(DriveState::Fault),
                                "fault reaction",
                                "FAULT",
                                self.state_timeout,
                            )
                        }),
                        St::Branch(Branch::ClearFaults),
                    ])?,
                    Some(s) if s.is_fault() => {
                        let reset = self.fault_reset_steps();
                        self.push_front(&reset)?;
                        self.push_back(Self::controlword(controlword::DISABLE_VOLTAGE))?;
                    }
                    _ => {}
                }
            }
            Branch::FailWithFault => return Err(self.fault_error(&scratch)),
            Branch::AwaitStopped => {
                if self.config.heartbeat_producer_ms > 0 {
                    let by = now + self.heartbeat_timeout;
                    let job = self.job_mut()?;
                    job.stopped_by = Some(by);
                    // A STOPPED heartbeat from before the command does not count.
                    self.nmt_state = None;
                }
            }
        }
        Ok(())
    }

    fn push_back(&mut self, step: Step) -> Result<(), RigError> {
        self.job_mut()?.steps.push_back(step);
        Ok(())
    }

    fn fault_reset_steps(&self) -> [Step; 4] {
        [
            Self::controlword(controlword::DISABLE_VOLTAGE),
            Self::controlword(controlword::FAULT_RESET),
            Step::Await(Await {
                allow_fault: true,
                on_timeout: OnTimeout::Fault,
                ..Self::wait(
                    Until::NotFault,
                    "fault reset (0x80)",
                    "SWITCH ON DISABLED",
                    self.state_timeout,
                )
            }),
            Step::Branch(Branch::FaultResetDone),
        ]
    }

    /// One step of enable's walk through the state machine.
    fn walk(&mut self, state: Option<DriveState>, sw: u16) -> Result<(), RigError> {
        use DriveState as S;
        use Step as St;
        let job = self.job_mut()?;
        job.walk_steps += 1;
        let steps = job.walk_steps;
        if job.clearing && !matches!(state, Some(S::Fault | S::FaultReactionActive)) {
            // Not in FAULT: what the drive reported is not one a reset clears.
            job.clearing = false;
            if let Some(emcy) = job.deferred.take() {
                self.emergency_fault(emcy);
            }
        }
        let Some(state) = state else {
            return Err(self.state_error(state_name(sw)));
        };
        if state == S::OperationEnabled {
            return Ok(());
        }
        if steps > MAX_ENABLE_STEPS {
            return Err(self.state_error(format!(
                "still {state} after {MAX_ENABLE_STEPS} state-machine steps"
            )));
        }
        let t = self.state_timeout;
        let command = |cw: u16, step: &'static str, want: DriveState, name: &'static str| {
            [
                Self::controlword(cw),
                St::Await(Self::wait(Until::State(want), step, name, t)),
                St::Branch(Branch::Walk),
            ]
        };
        match state {
            S::OperationEnabled => {}
            S::NotReadyToSwitchOn => self.push_front(&[
                St::Await(Self::wait(
                    Until::NotState(S::NotReadyToSwitchOn),
                    "power-on",
                    "SWITCH ON DISABLED",
                    t,
                )),
                St::Branch(Branch::Walk),
            ])?,
            S::SwitchOnDisabled => self.push_front(&command(
                controlword::SHUTDOWN,
                "shutdown (0x06)",
                S::ReadyToSwitchOn,
                "READY TO SWITCH ON",
            ))?,
            S::ReadyToSwitchOn => self.push_front(&command(
                controlword::SWITCH_ON,
                "switch on (0x07)",
                S::SwitchedOn,
                "SWITCHED ON",
            ))?,
            S::SwitchedOn => self.push_front(&command(
                controlword::ENABLE_OPERATION,
                "enable operation (0x0F)",
                S::OperationEnabled,
                "OPERATION ENABLED",
            ))?,
            S::QuickStopActive => self.push_front(&[
                Self::controlword(controlword::ENABLE_OPERATION),
                St::Await(Await {
                    on_timeout: OnTimeout::DisableVoltage,
                    ..Self::wait(
                        Until::State(S::OperationEnabled),
                        "enable operation from quick stop (0x0F)",
                        "OPERATION ENABLED",
                        t,
                    )
                }),
                St::Branch(Branch::Walk),
            ])?,
            S::FaultReactionActive => self.push_front(&[
                St::Await(Await {
                    allow_fault: true,
                    ..Self::wait(Until::State(S::Fault), "fault reaction", "FAULT", t)
                }),
                St::Branch(Branch::Walk),
            ])?,
            S::Fault => {
                let reset = self.fault_reset_steps();
                self.push_front(&[St::Branch(Branch::Walk)])?;
                self.push_front(&reset)?;
            }
        }
        Ok(())
    }

    fn finish(&mut self, now: Time) {
        let Some(job) = self.end_job() else {
            return;
        };
        let s = job.scratch;
        let outcome = match job.work {
            Work::Op(ServoOp::Enable) => Cia402Outcome::Enabled,
            Work::Op(ServoOp::Read) => {
                let position = s.position.unwrap_or(0);
                let speed = match (s.velocity, self.last_read) {
                    (Some(v), _) => self.scaling.speed_turns_per_s(v),
                    // No 0x606C: the change of position since the last read.
                    (None, Some((t, p))) if now > t => {
                        self.scaling.position_turns(position.wrapping_sub(p))
                            / (now - t).as_secs_f64()
                    }
                    (None, _) => 0.0,
                };
                self.last_read = Some((now, position));
                // 0x6077 and 0x6078 are both per-mille of a rated value (torque 0x6076, current
                // 0x6075): per-unit torque is per-unit torque-producing current.
                let current = match (self.rated_current_ma, s.torque.or(s.current)) {
                    (Some(rated), Some(pm)) => Some(current_amps(pm, rated)),
                    _ => None,
                };
                let torque = s.torque.map(|pm| f64::from(pm) / 1000.0);
                let state = s.sw.and_then(DriveState::from_statusword);
                self.reading = ServoReading {
                    position: self.scaling.position_turns(position),
                    speed,
                    current,
                    torque,
                    enabled: state == Some(DriveState::OperationEnabled),
                    alarms: u32::from(self.alarms),
                };
                Cia402Outcome::Reading(self.reading)
            }
            Work::Op(ServoOp::Target(_)) => Cia402Outcome::TargetSet,
            Work::Op(ServoOp::Stop(level)) => Cia402Outcome::Stopped(level),
            Work::Op(ServoOp::ClearFaults) => {
                self.alarms = 0;
                Cia402Outcome::Cleared
            }
            Work::Sdo(request) if request.kind == SdoRequestKind::Upload => match s.value {
                Some(v) => Cia402Outcome::Value(v),
                None => Cia402Outcome::Sent,
            },
            Work::Sdo(_) | Work::Nmt(_) => Cia402Outcome::Sent,
        };
        if !job.internal {
            self.push_event(Cia402Event::Done {
                id: job.id,
                result: Ok(outcome),
            });
        }
    }

    /// Takes the job that ends; an emergency it held back is a fault now.
    fn end_job(&mut self) -> Option<Job> {
        let mut job = self.job.take()?;
        if let Some(emcy) = job.deferred.take() {
            self.emergency_fault(emcy);
        }
        Some(job)
    }

    fn fail(&mut self, error: RigError) {
        self.pending = None;
        if let Some(job) = self.end_job()
            && !job.internal
        {
            self.push_event(Cia402Event::Done {
                id: job.id,
                result: Err(error),
            });
        }
    }

    fn on_heartbeat(&mut self, state: NmtState, now: Time) {
        self.last_heartbeat = Some(now);
        self.heartbeat_reported = false;
        let previous = self.nmt_state.replace(state);
        match state {
            NmtState::BootUp if self.configured => {
                self.configured = false;
                let e = self.state_error(
                    "the drive rebooted (boot-up message): it is disabled and unconfigured".into(),
                );
                self.push_event(Cia402Event::Fault(e));
            }
            NmtState::Stopped
                if self.configured
                    && previous != Some(NmtState::Stopped)
                    && self.nmt_stop_sent.is_none() =>
            {
                let e =
                    self.state_error("the drive went to NMT STOPPED: SDO no longer works".into());
                self.push_event(Cia402Event::Fault(e));
            }
            _ => {}
        }
    }

    fn on_emergency(&mut self, emcy: Emergency) {
        self.last_emergency = Some(emcy);
        if emcy.is_reset() {
            self.alarms = 0;
        } else {
            self.alarms = emcy.code;
            match self.job.as_mut() {
                Some(job) if job.clearing => job.deferred = Some(emcy),
                _ => self.emergency_fault(emcy),
            }
        }
    }

    fn emergency_fault(&mut self, emcy: Emergency) {
        self.push_event(Cia402Event::Fault(RigError::Emergency {
            device: self.name.clone(),
            code: emcy.code,
            register: emcy.register,
            text: emcy.text().to_string(),
        }));
    }

    /// The enable's fault reset cleared what the drive reported before it.
    fn cleared_by_reset(&mut self) {
        let Some(job) = self.job.as_mut() else {
            return;
        };
        job.clearing = false;
        if let Some(emcy) = job.deferred.take() {
            let note = format!(
                "{}: emergency {:#06x} ({}) reported before the enable's fault reset, which \
                 cleared it",
                self.name,
                emcy.code,
                emcy.text()
            );
            if !self.notes.contains(&note) {
                self.notes.push(note);
            }
        }
    }

    fn on_sdo(&mut self, response: SdoResponse, now: Time) {
        let Some(pending) = self.pending.take() else {
            // A reply nobody waits for (a late one after a timeout).
            self.stats.malformed += 1;
            return;
        };
        let request = pending.request;
        let answers = response.object == request.object
            && matches!(
                (request.kind, response.kind),
                (SdoRequestKind::Upload, SdoResponseKind::Uploaded(_))
                    | (SdoRequestKind::Download(_), SdoResponseKind::Downloaded)
                    | (_, SdoResponseKind::Abort(_))
            );
        if !answers {
            self.stats.malformed += 1;
            self.pending = Some(pending);
            return;
        }
        self.stats.received += 1;
        if let Err(e) = self.take_reply(request, response, pending.on, now) {
            self.fail(e);
        }
    }

    fn take_reply(
        &mut self,
        request: SdoRequest,
        response: SdoResponse,
        on: OnReply,
        now: Time,
    ) -> Result<(), RigError> {
        let ObjectAddress { index, subindex } = request.object;
        if let SdoResponseKind::Abort(code) = response.kind {
            if let OnReply::Probe(slot) = on {
                self.absent(slot, code);
                return Ok(());
            }
            return Err(RigError::SdoAbort {
                device: self.name.clone(),
                index,
                subindex,
                code,
                text: sdo_abort_text(code),
            });
        }
        if let (SdoRequestKind::Download(value), SdoResponseKind::Downloaded) =
            (request.kind, response.kind)
            && index == object::CONTROLWORD
        {
            self.last_controlword = value.to_u16();
        }
        let value = match response.kind {
            SdoResponseKind::Uploaded(value) => Some(value),
            _ => None,
        };
        match on {
            OnReply::Expect => Ok(()),
            OnReply::Store(slot) | OnReply::Probe(slot) => self.store(slot, index, value),
            OnReply::Await(a) => self.evaluate(a, index, value, now),
        }
    }

    fn absent(&mut self, slot: Slot, code: u32) {
        let missing = |what: &str| {
            format!(
                "{}: no {what} (SDO abort {code:#010x}, {})",
                self.name,
                sdo_abort_text(code)
            )
        };
        match slot {
            Slot::HasVelocity | Slot::Velocity => {
                self.has_velocity = false;
                let note = missing("velocity actual value 0x606C: speed from position changes");
                self.notes.push(note);
            }
            Slot::HasCurrent | Slot::Current => {
                self.has_current = false;
                let note = missing("current actual value 0x6078: no current reported");
                self.notes.push(note);
            }
            // Common (drives that measure only current): 0x6078 stands in, without a note.
            Slot::HasTorque | Slot::Torque => self.has_torque = false,
            Slot::HasConsumer => {
                self.has_consumer = Some(false);
                let note = missing(
                    "heartbeat consumer 0x1016: it will not stop by itself if the host dies",
                );
                self.notes.push(note);
            }
            Slot::RatedCurrent => self.rated_current_ma = None,
            // 0x603F and 0x1001: the fault is reported from the EMCY instead.
            _ => {}
        }
    }

    fn width(slot: Slot) -> Option<usize> {
        match slot {
            Slot::Statusword
            | Slot::ErrorCode
            | Slot::Current
            | Slot::HasCurrent
            | Slot::Torque
            | Slot::HasTorque => Some(2),
            Slot::Position
            | Slot::Velocity
            | Slot::DeviceType
            | Slot::RatedCurrent
            | Slot::HasVelocity => Some(4),
            Slot::ErrorRegister => Some(1),
            Slot::Value | Slot::HasConsumer => None,
        }
    }

    fn store(&mut self, slot: Slot, index: u16, value: Option<SdoValue>) -> Result<(), RigError> {
        if slot == Slot::HasConsumer {
            self.has_consumer = Some(true);
            return Ok(());
        }
        let Some(value) = value else {
            return Ok(());
        };
        if let Some(n) = Self::width(slot)
            && !value.fits(n)
        {
            self.count_malformed_reply();
            return Err(self.state_error(format!(
                "SDO {index:#06x}.0 replied with {} bytes, expected {n}",
                value.size().unwrap_or(4)
            )));
        }
        let job = self.job_mut()?;
        let s = &mut job.scratch;
        match slot {
            Slot::Statusword => s.sw = value.to_u16(),
            Slot::Position => s.position = value.to_i32(),
            Slot::Velocity => s.velocity = value.to_i32(),
            Slot::Current => s.current = value.to_i16(),
            Slot::Torque => s.torque = value.to_i16(),
            Slot::DeviceType => s.device_type = value.to_u32(),
            Slot::ErrorCode => s.error_code = value.to_u16(),
            Slot::ErrorRegister => s.error_register = value.to_u8(),
            Slot::Value => s.value = Some(value),
            Slot::RatedCurrent => {
                self.rated_current_ma = value.to_u32().filter(|&ma| ma > 0);
            }
            Slot::HasVelocity => self.has_velocity = true,
            Slot::HasCurrent => self.has_current = true,
            Slot::HasTorque => self.has_torque = true,
            Slot::HasConsumer => {}
        }
        if slot == Slot::Statusword {
            self.statusword = value.to_u16();
        }
        Ok(())
    }

    fn evaluate(
        &mut self,
        a: Await,
        index: u16,
        value: Option<SdoValue>,
        now: Time,
    ) -> Result<(), RigError> {
        let slot = if a.until == Until::ProfilePosition {
            Slot::Value
        } else {
            Slot::Statusword
        };
        let Some(value) = value else {
            return Ok(());
        };
        let width = if slot == Slot::Value { 1 } else { 2 };
        if !value.fits(width) {
            self.count_malformed_reply();
            return Err(self.state_error(format!(
                "SDO {index:#06x}.0 replied with {} bytes, expected {width}",
                value.size().unwrap_or(4)
            )));
        }
        let word = if slot == Slot::Value {
            u16::from(value.to_u8().unwrap_or(0))
        } else {
            let sw = value.to_u16().unwrap_or(0);
            self.statusword = Some(sw);
            self.job_mut()?.scratch.sw = Some(sw);
            sw
        };
        let state = if slot == Slot::Statusword {
            DriveState::from_statusword(word)
        } else {
            None
        };
        if a.until.holds(state, word) {
            return Ok(());
        }
        if !a.allow_fault && state.is_some_and(DriveState::is_fault) {
            return self.fail_with_fault();
        }
        if a.deadline.is_some_and(|d| now >= d) {
            return match a.on_timeout {
                OnTimeout::Fault => self.fail_with_fault(),
                OnTimeout::DisableVoltage => self.push_front(&[
                    Self::controlword(controlword::DISABLE_VOLTAGE),
                    Step::Await(Self::wait(
                        Until::State(DriveState::SwitchOnDisabled),
                        "disable voltage (0x00)",
                        "SWITCH ON DISABLED",
                        self.state_timeout,
                    )),
                ]),
                OnTimeout::Fail if a.until == Until::ProfilePosition => {
                    Err(self.state_error(format!(
                        "modes of operation display 0x6061 shows {}, not 1 (profile position)",
                        i8::from_le_bytes([word.to_le_bytes()[0]])
                    )))
                }
                OnTimeout::Fail => Err(self.state_error(format!(
                    "after {}: {}, expected {} within {} ms",
                    a.step,
                    state_name(word),
                    a.want,
                    a.timeout.as_millis()
                ))),
            };
        }
        self.push_front(&[Step::Pause(STATE_POLL_INTERVAL), Step::Await(a)])
    }

    /// Takes in any frame from the bus: this node's heartbeats, emergencies and SDO replies;
    /// everything else is counted as foreign.
    pub fn take_frame(&mut self, frame: &CanFrame, now: Time) {
        let id = frame.id();
        if frame.is_extended() {
            self.stats.foreign += 1;
        } else if id == self.node.cob_id(HEARTBEAT_BASE) {
            match Heartbeat::decode(frame) {
                Ok(hb) => {
                    self.stats.received += 1;
                    self.on_heartbeat(hb.state, now);
                }
                Err(e) => self.stats.count(&e),
            }
        } else if id == self.node.cob_id(EMCY_BASE) {
            match Emergency::decode(frame) {
                Ok(emcy) => {
                    self.stats.received += 1;
                    self.on_emergency(emcy);
                }
                Err(e) => self.stats.count(&e),
            }
        } else if id == self.node.cob_id(SDO_RESPONSE_BASE) {
            match SdoResponse::decode(frame) {
                Ok((_, response)) => self.on_sdo(response, now),
                Err(e) => self.stats.count(&e),
            }
        } else {
            self.stats.foreign += 1;
        }
        self.drive(now);
    }

    fn check_time(&mut self, now: Time) {
        if let Some(pending) = &self.pending
            && now >= pending.deadline
        {
            let (request, on) = (pending.request, pending.on);
            self.pending = None;
            let retry = self.job.as_mut().is_some_and(|job| {
                let retry = job.retries > 0;
                job.retries = job.retries.saturating_sub(1);
                retry
            });
            if retry {
                self.retried += 1;
                let note = format!(
                    "{}: SDO {} timed out at enable and was sent again",
                    self.name, request.object
                );
                if !self.notes.contains(&note) {
                    self.notes.push(note);
                }
                if let Ok(job) = self.job_mut() {
                    job.steps.push_front(Step::Sdo(request, on));
                }
            } else {
                let e = self.timeout(
                    format!("SDO reply for {}", request.object),
                    self.sdo_timeout,
                );
                self.fail(e);
            }
        }
        if !self.heartbeat_reported
            && let Some(e) = self.heartbeat_overdue(now)
        {
            self.heartbeat_reported = true;
            self.push_event(Cia402Event::Fault(e));
        }
        self.drive(now);
    }
}

impl ServoDriver for Cia402Drive {
    fn name(&self) -> &str {
        &self.name
    }

    fn accepts(&self, frame: &CanFrame) -> bool {
        !frame.is_extended()
            && [HEARTBEAT_BASE, EMCY_BASE, SDO_RESPONSE_BASE]
                .iter()
                .any(|&base| frame.id() == self.node.cob_id(base))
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
        let mut earliest: Option<Time> = None;
        let mut take = |t: Time| earliest = Some(earliest.map_or(t, |e| e.min(t)));
        if let Some(p) = &self.pending {
            take(p.deadline);
        }
        if let Some(job) = &self.job {
            if let Some(t) = job.paused_until {
                take(t);
            }
            if let Some(t) = job.stopped_by {
                take(t);
            }
        }
        if !self.heartbeat_reported
            && let Some(since) = self.watch_since
        {
            let last = self.last_heartbeat.map_or(since, |t| t.max(since));
            take(last + self.heartbeat_timeout + Duration::from_micros(1));
        }
        earliest
    }

    fn poll_event(&mut self) -> Option<ServoEvent> {
        self.events.pop_front().map(|event| match event {
            Cia402Event::Done { id, result } => ServoEvent::Done {
                id,
                result: result.map(|outcome| match outcome {
                    Cia402Outcome::Enabled => Completed::Enabled,
                    Cia402Outcome::Reading(r) => Completed::Reading(r),
                    Cia402Outcome::TargetSet => Completed::TargetSet,
                    Cia402Outcome::Stopped(level) => Completed::Stopped(level),
                    Cia402Outcome::Cleared => Completed::Cleared,
                    Cia402Outcome::Value(_) | Cia402Outcome::Sent => Completed::Raw,
                }),
            },
            Cia402Event::Fault(e) => ServoEvent::Fault(e),
        })
    }

    fn start(&mut self, op: ServoOp, now: Time) -> OpId {
        self.submit(Work::Op(op), false, now)
    }

    fn is_busy(&self) -> bool {
        self.job.is_some() || !self.ops.is_empty()
    }

    fn stop_chain(&self, first: StopLevel) -> Vec<StopLevel> {
        [StopLevel::QuickStop, StopLevel::Disable, StopLevel::NmtStop]
            .into_iter()
            .filter(|&l| l >= first)
            .collect()
    }

    fn is_enabled(&self) -> bool {
        self.statusword.and_then(DriveState::from_statusword) == Some(DriveState::OperationEnabled)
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
