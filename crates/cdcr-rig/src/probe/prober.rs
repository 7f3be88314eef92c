//! [`Prober`]: the probe as a sans-IO state machine. Frames and the time go in, the requests to
//! send come out, and [`Prober::finish`] builds the [`ProbeReport`]. No bus, no clock.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

use super::report::{
    BusReport, Cia402Status, Finding, ForeignFrames, ImuMessageReport, ImuReport, ObjectProbe,
    ProbeReport, ScaStatus, ServoReport, Severity, UnconfiguredDevice,
};
use crate::bus::BusState;
use crate::error::RigError;
use crate::frame::CanFrame;
use crate::imu::mti::{
    MtiAssembler, MtiCodec, MtiMessage, MtiMessageKind, STATUS_ORIENTATION_VALID,
};
use crate::select::{RigConfig, ServoProtocol};
use crate::servo::Time;
use crate::servo::cia402::{
    CanOpenMessage, Cia402Scaling, DriveState, EMCY_BASE, HEARTBEAT_BASE, NmtState, NodeId,
    ObjectAddress, SDO_REQUEST_BASE, SDO_RESPONSE_BASE, SYNC_ID, SdoRequest, SdoResponse,
    SdoResponseKind, SdoValue, object,
};
use crate::servo::sca::{Reply, Request, ScaCodec, ScaScaling};

/// How long the probe listens by default, ms: ten MTi groups at 10 Hz, fifty heartbeats of a
/// drive beating every 20 ms.
pub const DEFAULT_LISTEN_MS: u64 = 1000;

/// The gap between two requests of a scan: at most one frame a millisecond of the probe's
/// own on a bus that carries about twenty thousand.
pub const SCAN_INTERVAL: Duration = Duration::from_millis(1);

/// The highest SCA id a scan asks (the wiki: actuators use the low 8 bits of the id).
pub const SCA_SCAN_MAX: u8 = 0xFF;

/// The messages `docs/rig.md` has the MTi send.
const RECOMMENDED_MTI: [MtiMessageKind; 7] = [
    MtiMessageKind::SampleTime,
    MtiMessageKind::GroupCounter,
    MtiMessageKind::StatusWord,
    MtiMessageKind::Quaternion,
    MtiMessageKind::Acceleration,
    MtiMessageKind::FreeAcceleration,
    MtiMessageKind::RateOfTurn,
];

/// What to probe and how long.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbeOptions {
    /// How long to listen at least (heartbeats, the MTi's output, unknown ids). Default
    /// [`DEFAULT_LISTEN_MS`].
    pub listen: Duration,
    /// Also ask every unconfigured id (SCA 1..=255 with a heartbeat `00`, CiA 402 nodes
    /// 1..=127 with an SDO upload of 0x1000), one request a millisecond. Default false.
    pub scan: bool,
    /// How many times a request without a reply is sent again. Default 1.
    pub retries: u8,
    /// How far the MTi's measured rate may be from the configured one, as a fraction. Default
    /// 0.2 (±20 %).
    pub rate_tolerance: f64,
}

impl Default for ProbeOptions {
    fn default() -> Self {
        Self {
            listen: Duration::from_millis(DEFAULT_LISTEN_MS),
            scan: false,
            retries: 1,
            rate_tolerance: 0.2,
        }
    }
}

/// Which of the rig's two buses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum BusRole {
    /// The servos' bus (and the MTi's, when they share one).
    Servo,
    /// The MTi's own bus.
    Imu,
}

impl BusRole {
    fn index(self) -> usize {
        match self {
            Self::Servo => 0,
            Self::Imu => 1,
        }
    }
}

/// The names of the two buses; the same name twice is one shared bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BusLayout {
    /// The servos' bus, e.g. `can0`.
    pub servo: String,
    /// The MTi's bus, e.g. `can1`.
    pub imu: String,
}

impl BusLayout {
    /// Whether the servos and the MTi share one bus.
    #[must_use]
    pub fn shared(&self) -> bool {
        self.servo == self.imu
    }

    /// The name of a bus.
    #[must_use]
    pub fn name(&self, role: BusRole) -> &str {
        match role {
            BusRole::Servo => &self.servo,
            BusRole::Imu => &self.imu,
        }
    }

    /// The buses to open: the servos', and the MTi's unless shared.
    #[must_use]
    pub fn roles(&self) -> Vec<BusRole> {
        if self.shared() {
            vec![BusRole::Servo]
        } else {
            vec![BusRole::Servo, BusRole::Imu]
        }
    }
}

/// An SCA read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ScaRead {
    Heartbeat,
    Power,
    Mode,
    Alarms,
    Combined,
    Position,
}

impl ScaRead {
    fn request(self) -> Request {
        match self {
            Self::Heartbeat => Request::Heartbeat,
            Self::Power => Request::ReadPower,
            Self::Mode => Request::ReadMode,
            Self::Alarms => Request::ReadAlarms,
            Self::Combined => Request::ReadCombined,
            Self::Position => Request::ReadPosition,
        }
    }

    fn of(reply: &Reply) -> Option<Self> {
        Some(match reply {
            Reply::Heartbeat { .. } => Self::Heartbeat,
            Reply::Power { .. } => Self::Power,
            Reply::Mode(_) => Self::Mode,
            Reply::Alarms(_) => Self::Alarms,
            Reply::Combined { .. } => Self::Combined,
            Reply::Position(_) => Self::Position,
            Reply::Ack { .. } | Reply::Speed(_) | Reply::Current(_) => return None,
        })
    }

    fn name(self) -> &'static str {
        match self {
            Self::Heartbeat => "heartbeat 00",
            Self::Power => "power state 2B",
            Self::Mode => "mode 55",
            Self::Alarms => "alarms FF",
            Self::Combined => "combined read 94",
            Self::Position => "position 06",
        }
    }
}

/// One request of the probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ask {
    Sca(ScaRead),
    /// An SDO upload of index, subindex.
    Sdo(u16, u8),
}

impl Ask {
    fn name(self) -> String {
        match self {
            Self::Sca(r) => r.name().to_owned(),
            Self::Sdo(index, subindex) => format!("SDO {index:#06x}.{subindex}"),
        }
    }
}

/// The optional objects read from each CiA 402 drive, with their names.
const OPTIONAL_OBJECTS: [(u16, u8, &str); 5] = [
    (object::MOTOR_RATED_CURRENT, 0, "motor rated current"),
    (object::VELOCITY_ACTUAL, 0, "velocity actual"),
    (object::TORQUE_ACTUAL, 0, "torque actual"),
    (object::CURRENT_ACTUAL, 0, "current actual"),
    (object::HEARTBEAT_CONSUMER_TIME, 1, "heartbeat consumer"),
];

/// A request on the bus, waiting for its reply.
#[derive(Clone, Copy, Debug)]
struct Inflight {
    ask: Ask,
    bus: BusRole,
    tries: u8,
    deadline: Time,
}

/// One configured servo being probed.
struct ServoProbe {
    cable: u8,
    id: u8,
    sca: Option<ScaCodec>,
    node: Option<NodeId>,
    /// The requests still to send, on `bus`.
    queue: VecDeque<Ask>,
    bus: BusRole,
    inflight: Option<Inflight>,
    /// Where the first request (the heartbeat, or 0x1000) was answered.
    answered: Option<BusRole>,
    /// Whether the IMU's bus was asked after the servo bus stayed silent.
    asked_imu_bus: bool,
    sca_status: ScaStatus,
    cia: Cia402Status,
    /// 0x1000 answered with an abort.
    device_type_abort: Option<u32>,
    /// Heartbeats or emergencies heard, per bus.
    cia_heard: [u64; 2],
    last_heartbeat: Option<Time>,
    heartbeat_intervals: (Duration, u32),
    /// Replies on its id that no request of the probe was waiting for, per bus.
    extra_replies: [u64; 2],
}

impl ServoProbe {
    fn done(&self) -> bool {
        self.inflight.is_none() && self.queue.is_empty()
    }
}

/// The MTi's messages as heard on one bus.
struct MtiSeen {
    counts: Vec<(MtiMessageKind, u64)>,
    errors: Vec<u8>,
    status: Option<u32>,
    quaternion: Option<[f64; 4]>,
    assembler: MtiAssembler,
}

impl MtiSeen {
    fn new(config: &crate::imu::mti::MtiConfig) -> Self {
        Self {
            counts: MtiMessageKind::ALL.iter().map(|&k| (k, 0)).collect(),
            errors: Vec::new(),
            status: None,
            quaternion: None,
            assembler: MtiAssembler::new(config),
        }
    }

    fn push(&mut self, message: &MtiMessage) {
        let kind = message.kind();
        if let Some((_, n)) = self.counts.iter_mut().find(|(k, _)| *k == kind) {
            *n += 1;
        }
        match *message {
            MtiMessage::Error(code) if self.errors.len() < 16 => self.errors.push(code),
            MtiMessage::StatusWord(s) => self.status = Some(s),
            _ => {}
        }
        let mut done = Vec::new();
        self.assembler.push(message, &mut done);
        self.take(done);
    }

    fn take(&mut self, readings: impl IntoIterator<Item = crate::imu::ImuReading>) {
        for r in readings {
            if r.quaternion.is_some() {
                self.quaternion = r.quaternion;
            }
        }
    }

    fn count(&self, kind: MtiMessageKind) -> u64 {
        self.counts
            .iter()
            .find(|(k, _)| *k == kind)
            .map_or(0, |(_, n)| *n)
    }

    /// The data messages (not Error) heard at least once.
    fn data_kinds(&self) -> usize {
        self.counts
            .iter()
            .filter(|(k, n)| *k != MtiMessageKind::Error && *n > 0)
            .count()
    }
}

/// A device the configuration does not name.
#[derive(Default)]
struct Unconfigured {
    seen: BTreeSet<&'static str>,
    device_type: Option<u32>,
}

/// The probe as a sans-IO state machine: [`poll_transmit`](Self::poll_transmit) gives the
/// requests to send, [`handle_frame`](Self::handle_frame) takes every frame heard on either
/// bus, and [`finish`](Self::finish) builds the report once [`is_done`](Self::is_done).
///
/// It sends only reads: SCA heartbeat `00`, `2B`, `55`, `FF`, `94`/`06`; CiA 402 SDO uploads
/// (0x1000, 0x1018, 0x6041, 0x603F, 0x6064, 0x1017 and the optional objects). No NMT command,
/// no SDO download, nothing that powers or moves a drive.
pub struct Prober {
    config: RigConfig,
    layout: BusLayout,
    options: ProbeOptions,
    spec: String,
    mti: MtiCodec,
    sca_scaling: ScaScaling,
    cia_scaling: Cia402Scaling,
    timeout: Duration,
    start: Option<Time>,
    servos: Vec<ServoProbe>,
    scan: VecDeque<u8>,
    /// The ids the scan asked, and when; removed when answered.
    scanned: BTreeMap<u8, Time>,
    scan_next: Time,
    scan_last: Option<Time>,
    imu_seen: [MtiSeen; 2],
    unconfigured: BTreeMap<(BusRole, u8), Unconfigured>,
    foreign: BTreeMap<(BusRole, u32, bool), (u64, CanFrame)>,
    other_host: BTreeMap<(BusRole, String), u64>,
}

impl Prober {
    /// A probe of the rig `config` describes on the buses `layout` names (`spec` is only
    /// reported). Give the configuration with the timeouts of its transport (as
    /// [`select::open`](crate::select::open) does for socketcand:
    /// [`RigConfig::with_extra_timeouts`]).
    ///
    /// # Errors
    /// [`RigError::Config`] for a configuration that does not validate.
    pub fn new(
        spec: impl Into<String>,
        config: &RigConfig,
        layout: BusLayout,
        options: ProbeOptions,
    ) -> Result<Self, RigError> {
        config.validate()?;
        let mti = MtiCodec::new(&config.imu)?;
        let timeout = Duration::from_millis(match config.servo {
            ServoProtocol::Sca => config.sca.reply_timeout_ms,
            ServoProtocol::Cia402 => config.cia402.sdo_timeout_ms,
        });
        let mut servos = Vec::new();
        for (i, &id) in config.servo_ids.iter().enumerate() {
            let (sca, node, queue) = match config.servo {
                ServoProtocol::Sca => {
                    let codec = ScaCodec::new(u32::from(id), config.sca.position_opcode)?;
                    let position = if config.sca.combined_read {
                        ScaRead::Combined
                    } else {
                        ScaRead::Position
                    };
                    let reads = [
                        ScaRead::Heartbeat,
                        ScaRead::Power,
                        ScaRead::Mode,
                        ScaRead::Alarms,
                        position,
                    ];
                    (Some(codec), None, reads.map(Ask::Sca).into_iter().collect())
                }
                ServoProtocol::Cia402 => {
                    let mut asks = vec![Ask::Sdo(object::DEVICE_TYPE, 0)];
                    asks.extend((1..=4).map(|sub| Ask::Sdo(object::IDENTITY, sub)));
                    asks.extend([
                        Ask::Sdo(object::STATUSWORD, 0),
                        Ask::Sdo(object::POSITION_ACTUAL, 0),
                        Ask::Sdo(object::HEARTBEAT_PRODUCER_TIME, 0),
                    ]);
                    asks.extend(OPTIONAL_OBJECTS.iter().map(|&(i, s, _)| Ask::Sdo(i, s)));
                    (None, Some(NodeId::new(id)?), asks.into_iter().collect())
                }
            };
            servos.push(ServoProbe {
                cable: u8::try_from(i + 1).unwrap_or(u8::MAX),
                id,
                sca,
                node,
                queue,
                bus: BusRole::Servo,
                inflight: None,
                answered: None,
                asked_imu_bus: false,
                sca_status: ScaStatus::default(),
                cia: Cia402Status::default(),
                device_type_abort: None,
                cia_heard: [0; 2],
                last_heartbeat: None,
                heartbeat_intervals: (Duration::ZERO, 0),
                extra_replies: [0; 2],
            });
        }
        let mut prober = Self {
            sca_scaling: config.sca.scaling(),
            cia_scaling: config.cia402.scaling(),
            imu_seen: [MtiSeen::new(&config.imu), MtiSeen::new(&config.imu)],
            config: config.clone(),
            spec: spec.into(),
            mti,
            timeout,
            start: None,
            servos,
            scan: VecDeque::new(),
            scanned: BTreeMap::new(),
            scan_next: Duration::ZERO,
            scan_last: None,
            unconfigured: BTreeMap::new(),
            foreign: BTreeMap::new(),
            other_host: BTreeMap::new(),
            layout,
            options,
        };
        if prober.options.scan {
            prober.scan = prober.scan_ids().into();
        }
        Ok(prober)
    }

    /// The ids a scan asks: every id of the protocol not configured, not the host's, and (on a
    /// shared bus) not one the MTi sends on.
    fn scan_ids(&self) -> Vec<u8> {
        let configured = &self.config.servo_ids;
        let mti_ids = self.mti_standard_ids();
        match self.config.servo {
            ServoProtocol::Sca => (1..=SCA_SCAN_MAX)
                .filter(|id| !configured.contains(id))
                .filter(|id| !(self.layout.shared() && mti_ids.contains(&u32::from(*id))))
                .collect(),
            ServoProtocol::Cia402 => (1..=127u8)
                .filter(|id| !configured.contains(id) && *id != self.config.cia402.host_node_id)
                .filter(|id| {
                    !(self.layout.shared()
                        && mti_ids.contains(&(SDO_REQUEST_BASE + u32::from(*id))))
                })
                .collect(),
        }
    }

    /// The MTi's identifiers if they are 11-bit (29-bit ones collide with nothing here).
    fn mti_standard_ids(&self) -> Vec<u32> {
        if self.config.imu.extended_ids {
            return Vec::new();
        }
        MtiMessageKind::ALL
            .iter()
            .map(|&k| self.config.imu.ids.id(k))
            .collect()
    }

    /// The bus the MTi is configured on.
    fn imu_role(&self) -> BusRole {
        if self.layout.shared() {
            BusRole::Servo
        } else {
            BusRole::Imu
        }
    }

    fn frame_of(&self, servo: usize, ask: Ask) -> Option<CanFrame> {
        let s = self.servos.get(servo)?;
        match ask {
            Ask::Sca(read) => s.sca?.encode_request(&read.request()).ok(),
            Ask::Sdo(index, subindex) => SdoRequest::upload(ObjectAddress::new(index, subindex))
                .encode(s.node?)
                .ok(),
        }
    }

    /// The next request to send at `now`, and on which bus; `None` when nothing is due. Call it
    /// until `None` each time round the I/O loop. Requests whose reply is overdue are sent
    /// again ([`ProbeOptions::retries`]) or given up here.
    pub fn poll_transmit(&mut self, now: Time) -> Option<(BusRole, CanFrame)> {
        if self.start.is_none() {
            self.start = Some(now);
            self.scan_next = now;
        }
        for i in 0..self.servos.len() {
            if let Some(inflight) = self.servos[i].inflight
                && now >= inflight.deadline
            {
                if inflight.tries <= self.options.retries {
                    let frame = self.frame_of(i, inflight.ask)?;
                    self.servos[i].inflight = Some(Inflight {
                        tries: inflight.tries + 1,
                        deadline: now + self.timeout,
                        ..inflight
                    });
                    return Some((inflight.bus, frame));
                }
                self.servos[i].inflight = None;
                self.unanswered(i, inflight);
            }
            if self.servos[i].inflight.is_none()
                && let Some(ask) = self.servos[i].queue.pop_front()
            {
                let bus = self.servos[i].bus;
                let frame = self.frame_of(i, ask)?;
                self.servos[i].inflight = Some(Inflight {
                    ask,
                    bus,
                    tries: 1,
                    deadline: now + self.timeout,
                });
                return Some((bus, frame));
            }
        }
        if now >= self.scan_next
            && let Some(id) = self.scan.pop_front()
        {
            self.scan_next = now + SCAN_INTERVAL;
            self.scan_last = Some(now);
            self.scanned.insert(id, now);
            let frame = match self.config.servo {
                ServoProtocol::Sca => ScaCodec::new(u32::from(id), self.config.sca.position_opcode)
                    .ok()?
                    .encode_request(&Request::Heartbeat)
                    .ok()?,
                ServoProtocol::Cia402 => {
                    SdoRequest::upload(ObjectAddress::new(object::DEVICE_TYPE, 0))
                        .encode(NodeId::new(id).ok()?)
                        .ok()?
                }
            };
            return Some((BusRole::Servo, frame));
        }
        None
    }

    /// A request that got no reply after its retries.
    fn unanswered(&mut self, i: usize, inflight: Inflight) {
        let first = match self.config.servo {
            ServoProtocol::Sca => Ask::Sca(ScaRead::Heartbeat),
            ServoProtocol::Cia402 => Ask::Sdo(object::DEVICE_TYPE, 0),
        };
        let imu_ids = self.mti_standard_ids();
        let shared = self.layout.shared();
        let s = &mut self.servos[i];
        if inflight.ask != first {
            let name = inflight.ask.name();
            match self.config.servo {
                ServoProtocol::Sca => {
                    if let Ask::Sca(read) = inflight.ask {
                        s.sca_status.unanswered.push(read.name());
                    }
                }
                ServoProtocol::Cia402 => s.cia.unanswered.push(name),
            }
            return;
        }
        // Not there: the rest would not be answered either.
        s.queue.clear();
        if inflight.bus == BusRole::Imu || shared || s.cia_heard[BusRole::Servo.index()] > 0 {
            return;
        }
        // Is it on the MTi's bus? Asked there unless the request would go out on an id the
        // MTi sends on.
        let request_id = match self.config.servo {
            ServoProtocol::Sca => u32::from(s.id),
            ServoProtocol::Cia402 => SDO_REQUEST_BASE + u32::from(s.id),
        };
        if !imu_ids.contains(&request_id) {
            s.asked_imu_bus = true;
            s.bus = BusRole::Imu;
            s.queue.push_back(first);
        }
    }

    /// When the probe next needs to be called even if no frame arrives.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Time> {
        let start = self.start?;
        let mut next = start + self.options.listen;
        for s in &self.servos {
            if let Some(i) = s.inflight {
                next = next.min(i.deadline);
            }
        }
        if !self.scan.is_empty() {
            next = next.min(self.scan_next);
        } else if let Some(last) = self.scan_last {
            next = next.min(last + self.timeout * 2);
        }
        Some(next)
    }

    /// Whether every request is answered or given up, the scan's last replies had their time,
    /// and the listening time is over.
    #[must_use]
    pub fn is_done(&self, now: Time) -> bool {
        let Some(start) = self.start else {
            return false;
        };
        now >= start + self.options.listen
            && self.servos.iter().all(ServoProbe::done)
            && self.scan.is_empty()
            && self
                .scan_last
                .is_none_or(|last| now >= last + self.timeout * 2)
    }

    /// A frame heard on `bus` at `now`.
    pub fn handle_frame(&mut self, bus: BusRole, frame: &CanFrame, now: Time) {
        let bus = if self.layout.shared() {
            BusRole::Servo
        } else {
            bus
        };
        match self.config.servo {
            ServoProtocol::Sca => self.on_sca_bus_frame(bus, frame, now),
            ServoProtocol::Cia402 => self.on_canopen_bus_frame(bus, frame, now),
        }
    }

    fn servo_with_id(&self, id: u32) -> Option<usize> {
        self.servos.iter().position(|s| u32::from(s.id) == id)
    }

    /// Whether a frame from `id` on `bus` at `now` can be the reply to the scan's request: on
    /// the servo bus (the scan asks only there), the first within twice the reply timeout.
    /// (The MTi's GroupCounter `00 01` on 0x006 is an SCA heartbeat reply from id 6.)
    fn take_scan_reply(&mut self, bus: BusRole, id: u32, now: Time) -> Option<u8> {
        let id = u8::try_from(id).ok()?;
        let asked = *self.scanned.get(&id)?;
        if bus != BusRole::Servo || now.saturating_sub(asked) > self.timeout * 2 {
            return None;
        }
        self.scanned.remove(&id);
        Some(id)
    }

    fn on_sca_bus_frame(&mut self, bus: BusRole, frame: &CanFrame, now: Time) {
        let standard = !frame.is_extended();
        let configured = standard.then(|| self.servo_with_id(frame.id())).flatten();
        if let Some(i) = configured
            && let Some(codec) = self.servos[i].sca
            && let Ok(reply) = codec.decode_reply(frame)
        {
            self.on_sca_reply(i, bus, &reply);
            return;
        }
        if standard
            && let Ok(codec) = ScaCodec::new(frame.id(), self.config.sca.position_opcode)
            && let Ok(Reply::Heartbeat { .. }) = codec.decode_reply(frame)
            && let Some(id) = self.take_scan_reply(bus, frame.id(), now)
        {
            self.unconfigured
                .entry((bus, id))
                .or_default()
                .seen
                .insert("scan reply");
            return;
        }
        if let Ok(message) = self.mti.decode(frame) {
            self.imu_seen[bus.index()].push(&message);
            return;
        }
        if let Some(i) = configured
            && let Some(codec) = self.servos[i].sca
            && codec.decode_request(frame).is_ok()
        {
            let what = format!("SCA requests to id {:#04x}", frame.id());
            *self.other_host.entry((bus, what)).or_default() += 1;
            return;
        }
        self.foreign(bus, frame);
    }

    fn on_sca_reply(&mut self, i: usize, bus: BusRole, reply: &Reply) {
        let scaling = self.sca_scaling;
        let s = &mut self.servos[i];
        let read = ScaRead::of(reply);
        match (s.inflight, read) {
            (Some(inflight), Some(read))
                if inflight.bus == bus && inflight.ask == Ask::Sca(read) =>
            {
                s.inflight = None;
            }
            _ => {
                s.extra_replies[bus.index()] += 1;
                return;
            }
        }
        if read == Some(ScaRead::Heartbeat) {
            s.answered = Some(bus);
        }
        let status = &mut s.sca_status;
        match *reply {
            Reply::Heartbeat { online } => status.online = Some(online),
            Reply::Power { enabled } => status.powered = Some(enabled),
            Reply::Mode(mode) => status.mode = Some(format!("{mode:?}")),
            Reply::Alarms(bits) => {
                status.alarms = Some(bits.0);
                status.alarm_names = bits.names();
            }
            Reply::Combined {
                position,
                speed,
                current,
            } => {
                let (p, v, c) = scaling.combined_from_raw(position, speed, current);
                status.position_turns = Some(p);
                status.speed_turns_per_s = Some(v);
                status.current_a = Some(c);
            }
            Reply::Position(raw) => status.position_turns = Some(scaling.position_from_raw(raw)),
            Reply::Ack { .. } | Reply::Speed(_) | Reply::Current(_) => {}
        }
    }

    fn on_canopen_bus_frame(&mut self, bus: BusRole, frame: &CanFrame, now: Time) {
        if let Ok(message) = self.mti.decode(frame) {
            self.imu_seen[bus.index()].push(&message);
            return;
        }
        let node_of = |n: NodeId| n.get();
        match CanOpenMessage::decode(frame) {
            Ok(CanOpenMessage::Heartbeat(hb)) => {
                let n = node_of(hb.node);
                if let Some(i) = self.servo_with_id(u32::from(n)) {
                    self.on_heartbeat(i, bus, hb.state, now);
                } else if n == self.config.cia402.host_node_id {
                    let what = format!("heartbeats of node {n}, the host's id");
                    *self.other_host.entry((bus, what)).or_default() += 1;
                } else {
                    let seen = if hb.state == NmtState::BootUp {
                        "boot-up"
                    } else {
                        "heartbeat"
                    };
                    self.unconfigured_node(bus, n, seen);
                }
            }
            Ok(CanOpenMessage::Emergency(e)) => {
                let n = node_of(e.node);
                if let Some(i) = self.servo_with_id(u32::from(n)) {
                    let s = &mut self.servos[i];
                    s.cia_heard[bus.index()] += 1;
                    if !e.is_reset() && s.cia.emergencies.len() < 16 {
                        s.cia.emergencies.push(e.code);
                    }
                } else {
                    self.unconfigured_node(bus, n, "emergency");
                }
            }
            Ok(CanOpenMessage::SdoResponse(node, response)) => {
                let n = node_of(node);
                if let Some(i) = self.servo_with_id(u32::from(n)) {
                    self.on_sdo_response(i, bus, &response);
                } else if self.take_scan_reply(bus, u32::from(n), now).is_some() {
                    let u = self.unconfigured.entry((bus, n)).or_default();
                    u.seen.insert("scan reply");
                    if let SdoResponseKind::Uploaded(value) = response.kind
                        && response.object.index == object::DEVICE_TYPE
                    {
                        u.device_type = Some(value_u32(&value));
                    }
                } else {
                    self.unconfigured_node(bus, n, "SDO reply");
                }
            }
            Ok(CanOpenMessage::SdoRequest(node, _)) => {
                let what = format!("SDO requests to node {}", node.get());
                *self.other_host.entry((bus, what)).or_default() += 1;
            }
            Ok(CanOpenMessage::Nmt(_)) => {
                *self
                    .other_host
                    .entry((bus, "NMT commands".to_owned()))
                    .or_default() += 1;
            }
            Ok(CanOpenMessage::Sync(_)) => {
                *self.other_host.entry((bus, "SYNC".to_owned())).or_default() += 1;
            }
            Err(_) => {
                let id = frame.id();
                let pdo = !frame.is_extended()
                    && (0x181..=0x57F).contains(&id)
                    && id & 0x7F != 0
                    && id != SYNC_ID;
                if pdo && let Ok(n) = u8::try_from(id & 0x7F) {
                    if let Some(i) = self.servo_with_id(u32::from(n)) {
                        self.servos[i].cia_heard[bus.index()] += 1;
                    } else {
                        self.unconfigured_node(bus, n, "PDO");
                    }
                    return;
                }
                self.foreign(bus, frame);
            }
        }
    }

    fn unconfigured_node(&mut self, bus: BusRole, node: u8, seen: &'static str) {
        self.unconfigured
            .entry((bus, node))
            .or_default()
            .seen
            .insert(seen);
    }

    fn on_heartbeat(&mut self, i: usize, bus: BusRole, state: NmtState, now: Time) {
        let s = &mut self.servos[i];
        s.cia_heard[bus.index()] += 1;
        if bus != BusRole::Servo {
            return;
        }
        if state == NmtState::BootUp {
            s.cia.boot_up = true;
            return;
        }
        s.cia.heartbeats += 1;
        s.cia.nmt_state = Some(format!("{state:?}"));
        if let Some(last) = s.last_heartbeat {
            s.heartbeat_intervals.0 += now.saturating_sub(last);
            s.heartbeat_intervals.1 += 1;
        }
        s.last_heartbeat = Some(now);
    }

    fn on_sdo_response(&mut self, i: usize, bus: BusRole, response: &SdoResponse) {
        let ObjectAddress { index, subindex } = response.object;
        let s = &mut self.servos[i];
        match s.inflight {
            Some(inflight) if inflight.bus == bus && inflight.ask == Ask::Sdo(index, subindex) => {
                s.inflight = None;
            }
            _ => {
                s.extra_replies[bus.index()] += 1;
                return;
            }
        }
        let (value, abort) = match response.kind {
            SdoResponseKind::Uploaded(value) => (Some(value), None),
            SdoResponseKind::Abort(code) => (None, Some(code)),
            SdoResponseKind::Downloaded => (None, None),
        };
        let number = value.as_ref().map(value_u32);
        if index == object::DEVICE_TYPE {
            s.answered = Some(bus);
            s.cia.device_type = number;
            s.device_type_abort = abort;
            return;
        }
        let c = &mut s.cia;
        match (index, subindex) {
            (object::IDENTITY, 1) => c.identity.vendor_id = number,
            (object::IDENTITY, 2) => c.identity.product_code = number,
            (object::IDENTITY, 3) => c.identity.revision = number,
            (object::IDENTITY, 4) => c.identity.serial = number,
            (object::STATUSWORD, 0) => {
                let word = value.and_then(|v| v.to_u16());
                c.statusword = word;
                c.state = word.map(crate::servo::cia402::state_name);
                if word
                    .and_then(DriveState::from_statusword)
                    .is_some_and(DriveState::is_fault)
                {
                    s.queue.push_front(Ask::Sdo(object::ERROR_CODE, 0));
                }
            }
            (object::ERROR_CODE, 0) => c.error_code = value.and_then(|v| v.to_u16()),
            (object::POSITION_ACTUAL, 0) => {
                c.position_turns = value
                    .and_then(|v| v.to_i32())
                    .map(|counts| self.cia_scaling.position_turns(counts));
            }
            (object::HEARTBEAT_PRODUCER_TIME, 0) => {
                c.heartbeat_producer_ms = value.and_then(|v| v.to_u16());
            }
            _ => {
                if let Some(&(_, _, name)) = OPTIONAL_OBJECTS
                    .iter()
                    .find(|(i, sub, _)| *i == index && *sub == subindex)
                {
                    c.objects.push(ObjectProbe {
                        index,
                        subindex,
                        name,
                        present: Some(value.is_some()),
                        value: number,
                        abort,
                    });
                }
            }
        }
    }

    fn foreign(&mut self, bus: BusRole, frame: &CanFrame) {
        let entry = self
            .foreign
            .entry((bus, frame.id(), frame.is_extended()))
            .or_insert((0, *frame));
        entry.0 += 1;
        entry.1 = *frame;
    }

    /// The identifiers each configured device uses on the servo bus, with whose they are.
    fn servo_bus_ids(&self) -> Vec<(u32, String)> {
        let mut ids = Vec::new();
        for s in &self.servos {
            let who = format!("servo {}", s.cable);
            match self.config.servo {
                ServoProtocol::Sca => {
                    ids.push((u32::from(s.id), format!("{who}'s SCA id")));
                }
                ServoProtocol::Cia402 => {
                    let n = u32::from(s.id);
                    ids.push((EMCY_BASE + n, format!("{who}'s EMCY")));
                    for (k, base) in [0x180, 0x280, 0x380, 0x480].into_iter().enumerate() {
                        ids.push((base + n, format!("{who}'s TPDO{}", k + 1)));
                    }
                    for (k, base) in [0x200, 0x300, 0x400, 0x500].into_iter().enumerate() {
                        ids.push((base + n, format!("{who}'s RPDO{}", k + 1)));
                    }
                    ids.push((SDO_RESPONSE_BASE + n, format!("{who}'s SDO response")));
                    ids.push((SDO_REQUEST_BASE + n, format!("{who}'s SDO request")));
                    ids.push((HEARTBEAT_BASE + n, format!("{who}'s heartbeat")));
                }
            }
        }
        if self.config.servo == ServoProtocol::Cia402 {
            ids.push((0x000, "NMT".into()));
            ids.push((SYNC_ID, "SYNC".into()));
            ids.push((
                HEARTBEAT_BASE + u32::from(self.config.cia402.host_node_id),
                "the host's heartbeat".into(),
            ));
        }
        ids
    }

    /// The MTi's identifiers that some servo-bus device also uses, as sentences.
    fn collisions(&self) -> Vec<String> {
        if self.config.imu.extended_ids {
            return Vec::new();
        }
        let users = self.servo_bus_ids();
        let mut out = Vec::new();
        for kind in MtiMessageKind::ALL {
            let id = self.config.imu.ids.id(kind);
            for (used, who) in &users {
                if *used == id {
                    out.push(format!("the {} id {id:#05x} is also {who}", kind.name()));
                }
            }
        }
        out
    }

    /// The report, at `now`, with the buses as the I/O loop saw them.
    #[must_use]
    pub fn finish(mut self, now: Time, buses: Vec<BusReport>) -> ProbeReport {
        let elapsed = now.saturating_sub(self.start.unwrap_or(now));
        let mut findings = Findings::default();
        let unconfigured = self.unconfigured_devices();
        let (servos, all_present) = self.servo_reports(&unconfigured, &mut findings);
        let imu = self.imu_report(elapsed, &mut findings);
        self.bus_traffic_findings(&unconfigured, &mut findings);
        bus_findings(&buses, &mut findings);
        let mut findings = findings.0;
        findings.sort_by_key(|f| std::cmp::Reverse(f.severity));
        let complete = all_present && imu.present;
        let ok = complete && !findings.iter().any(|f| f.severity == Severity::Error);
        let foreign = self
            .foreign
            .iter()
            .map(|(&(bus, id, extended), &(count, last))| ForeignFrames {
                bus: self.layout.name(bus).to_owned(),
                id,
                extended,
                count,
                last: last.to_string(),
            })
            .collect();
        ProbeReport {
            rig: self.spec.clone(),
            servo_protocol: self.config.servo,
            listen_ms: u64::try_from(self.options.listen.as_millis()).unwrap_or(u64::MAX),
            duration_ms: u64::try_from(elapsed.as_millis()).unwrap_or(u64::MAX),
            scanned: self.options.scan,
            buses,
            servos,
            imu,
            unconfigured,
            foreign,
            findings,
            complete,
            ok,
        }
    }

    /// A servo's id as its protocol names it.
    fn id_text(&self, id: u8) -> String {
        match self.config.servo {
            ServoProtocol::Sca => format!("SCA id {id:#04x}"),
            ServoProtocol::Cia402 => format!("node {id}"),
        }
    }

    fn unconfigured_devices(&self) -> Vec<UnconfiguredDevice> {
        self.unconfigured
            .iter()
            .map(|(&(bus, id), u)| UnconfiguredDevice {
                bus: self.layout.name(bus).to_owned(),
                protocol: match self.config.servo {
                    ServoProtocol::Sca => "sca",
                    ServoProtocol::Cia402 => "cia402",
                },
                id,
                seen: u.seen.iter().copied().collect(),
                device_type: u.device_type,
            })
            .collect()
    }

    /// The four servos' reports and findings; whether all are present.
    fn servo_reports(
        &self,
        unconfigured: &[UnconfiguredDevice],
        findings: &mut Findings,
    ) -> (Vec<ServoReport>, bool) {
        let servo_bus = &self.layout.servo;
        let imu_bus = &self.layout.imu;
        let other_ids: Vec<String> = unconfigured
            .iter()
            .filter(|u| &u.bus == servo_bus)
            .map(|u| u.id.to_string())
            .collect();
        let talked_to = self
            .other_host
            .keys()
            .any(|(bus, _)| *bus == BusRole::Servo);
        let mut servos = Vec::new();
        let mut all_present = true;
        for s in &self.servos {
            let device = format!("servo {}", s.cable);
            let present =
                s.answered == Some(BusRole::Servo) || s.cia_heard[BusRole::Servo.index()] > 0;
            let on_imu_bus = !self.layout.shared()
                && (s.answered == Some(BusRole::Imu) || s.cia_heard[BusRole::Imu.index()] > 0);
            all_present &= present;
            if on_imu_bus && !present {
                findings.error(
                    "servo-on-imu-bus",
                    &device,
                    format!(
                        "{} answers on {imu_bus}, the MTi's bus, not on {servo_bus}: connect it \
                         to the servos' bus",
                        self.id_text(s.id)
                    ),
                );
            } else if !present {
                let asked = match self.config.servo {
                    ServoProtocol::Sca => "heartbeat 00",
                    ServoProtocol::Cia402 => "heartbeat or SDO 0x1000",
                };
                let elsewhere = if s.asked_imu_bus {
                    format!(" (nor on {imu_bus})")
                } else {
                    String::new()
                };
                let hint = if !other_ids.is_empty() {
                    format!(
                        "; unconfigured ids on the bus: {} (is its id one of these?)",
                        other_ids.join(", ")
                    )
                } else if self.options.scan {
                    String::new()
                } else {
                    "; --scan looks for devices at other ids".into()
                };
                findings.error(
                    "servo-absent",
                    &device,
                    format!(
                        "{} is absent: no {asked} reply on {servo_bus}{elsewhere}{hint}",
                        self.id_text(s.id)
                    ),
                );
            }
            let seen_anywhere = present || on_imu_bus;
            let mut report = ServoReport {
                cable: s.cable,
                id: s.id,
                present,
                bus: if present {
                    Some(servo_bus.clone())
                } else {
                    on_imu_bus.then(|| imu_bus.clone())
                },
                sca: None,
                cia402: None,
            };
            match self.config.servo {
                ServoProtocol::Sca => {
                    if present {
                        self.sca_findings(&s.sca_status, &device, findings);
                    }
                    report.sca = seen_anywhere.then(|| s.sca_status.clone());
                }
                ServoProtocol::Cia402 => {
                    let mut c = s.cia.clone();
                    let (sum, n) = s.heartbeat_intervals;
                    c.heartbeat_period_ms = (n > 0).then(|| sum.as_secs_f64() * 1e3 / f64::from(n));
                    if present {
                        self.cia_findings(s, &c, &device, findings);
                    }
                    report.cia402 = seen_anywhere.then_some(c);
                }
            }
            let extra = s.extra_replies[BusRole::Servo.index()];
            if extra > 0 && !talked_to {
                findings.error(
                    "duplicate-id",
                    &device,
                    format!(
                        "{extra} replies on {} that no request asked for: two devices with the \
                         same id?",
                        self.id_text(s.id)
                    ),
                );
            }
            servos.push(report);
        }
        (servos, all_present)
    }

    /// The findings about one present SCA actuator.
    fn sca_findings(&self, status: &ScaStatus, device: &str, findings: &mut Findings) {
        if status.online == Some(false) {
            findings.warning(
                "servo-not-ready",
                device,
                "its heartbeat reply says it is not ready (00 00)".into(),
            );
        }
        if status.powered == Some(true) {
            findings.warning(
                "servo-powered",
                device,
                "it is powered on: another program may be driving it (the probe never powers \
                 or moves a drive)"
                    .into(),
            );
        }
        if let Some(bits) = status.alarms.filter(|b| *b != 0) {
            let names = status.alarm_names.join(", ");
            if self.config.sca.clear_alarms_on_enable {
                findings.warning(
                    "servo-alarm",
                    device,
                    format!(
                        "alarm {bits:#06x} ({names}): enable clears it (clear_alarms_on_enable)"
                    ),
                );
            } else {
                findings.error(
                    "servo-alarm",
                    device,
                    format!(
                        "alarm {bits:#06x} ({names}): it refuses power-on until the alarms are \
                         cleared (FE)"
                    ),
                );
            }
        }
        if !status.unanswered.is_empty() {
            findings.warning(
                "no-reply",
                device,
                format!("no reply to {}", status.unanswered.join(", ")),
            );
        }
    }

    /// The MTi's report and findings, over `elapsed`.
    fn imu_report(&mut self, elapsed: Duration, findings: &mut Findings) -> ImuReport {
        for seen in &mut self.imu_seen {
            let last = seen.assembler.flush();
            seen.take(last);
        }
        let seconds = elapsed.as_secs_f64().max(1e-3);
        let imu_role = self.imu_role();
        let imu_bus = self.layout.name(imu_role);
        let servo_bus = &self.layout.servo;
        let own = &self.imu_seen[imu_role.index()];
        let present = own.data_kinds() > 0;
        let on_servo_bus =
            !self.layout.shared() && self.imu_seen[BusRole::Servo.index()].data_kinds() >= 2;
        let mut heard_on = Vec::new();
        if present {
            heard_on.push(imu_bus.to_owned());
        }
        if on_servo_bus {
            heard_on.push(servo_bus.clone());
        }
        let expected = self.config.plant_config().map_or(100.0, |p| p.imu.rate);
        #[allow(clippy::cast_precision_loss)]
        let rate = |n: u64| n as f64 / seconds;
        let messages: Vec<ImuMessageReport> = MtiMessageKind::ALL
            .iter()
            .filter(|&&k| own.count(k) > 0)
            .map(|&k| ImuMessageReport {
                message: k.name().trim_start_matches("MTi ").to_owned(),
                id: self.config.imu.ids.id(k),
                count: own.count(k),
                rate_hz: rate(own.count(k)),
            })
            .collect();
        let top = MtiMessageKind::ALL
            .iter()
            .filter(|&&k| k != MtiMessageKind::Error)
            .map(|&k| own.count(k))
            .max()
            .unwrap_or(0);
        let measured = (top > 0).then(|| rate(top));

        let collisions = self.collisions();
        if self.layout.shared() {
            for c in &collisions {
                findings.error(
                    "id-collision",
                    servo_bus,
                    format!(
                        "on the shared bus, {c}: move the MTi's ids in MT Manager and in \
                         RigConfig.imu.ids (docs/rig.md), or give it a bus of its own"
                    ),
                );
            }
        }
        if on_servo_bus {
            let where_else = if present {
                format!("as well as on {imu_bus}")
            } else {
                format!("not on {imu_bus}: connect it to {imu_bus}")
            };
            let clash = if collisions.is_empty() {
                String::new()
            } else {
                format!("; there {}", collisions.join(", "))
            };
            findings.error(
                "imu-on-servo-bus",
                "MTi",
                format!(
                    "the MTi's output arrives on {servo_bus}, the servos' bus, \
                     {where_else}{clash}"
                ),
            );
        } else if !present {
            let unknown = self
                .foreign
                .keys()
                .filter(|(bus, _, _)| *bus == imu_role)
                .count();
            let hint = if unknown > 0 {
                format!(
                    "{unknown} unknown ids arrive there: check RigConfig.imu.ids, extended_ids \
                     and the bit rate"
                )
            } else {
                "is its CAN output switched on (MT Manager)?".into()
            };
            findings.error(
                "imu-absent",
                "MTi",
                format!(
                    "no MTi output on {imu_bus} within {} ms; {hint}",
                    elapsed.as_millis()
                ),
            );
        }
        if present {
            self.imu_findings(own, measured, expected, findings);
        }
        ImuReport {
            bus: imu_bus.to_owned(),
            present,
            heard_on,
            expected_rate_hz: expected,
            rate_hz: measured,
            messages,
            quaternion: own.quaternion,
            status_word: own.status,
            errors: own.errors.clone(),
        }
    }

    /// The findings about the output of a present MTi.
    fn imu_findings(
        &self,
        own: &MtiSeen,
        measured: Option<f64>,
        expected: f64,
        findings: &mut Findings,
    ) {
        if let Some(r) = measured
            && ((r / expected) - 1.0).abs() > self.options.rate_tolerance
        {
            findings.error(
                "imu-rate",
                "MTi",
                format!(
                    "it sends at {r:.1} Hz, the configuration expects {expected:.0} Hz (the plant \
                     preset {:?}'s imu.rate): set the output rate in MT Manager, or the preset",
                    self.config.plant
                ),
            );
        }
        if own.count(MtiMessageKind::Quaternion) == 0 && own.count(MtiMessageKind::EulerAngles) == 0
        {
            findings.error(
                "imu-no-orientation",
                "MTi",
                "it sends neither Quaternion nor EulerAngles: the estimator has no orientation"
                    .into(),
            );
        }
        if let Some([w, x, y, z]) = own.quaternion {
            let norm = (w * w + x * x + y * y + z * z).sqrt();
            if (norm - 1.0).abs() > 0.02 {
                findings.warning(
                    "imu-quaternion",
                    "MTi",
                    format!(
                        "its quaternion's norm is {norm:.3}, not 1: check the byte order \
                         (RigConfig.imu.byte_order)"
                    ),
                );
            }
        }
        if let Some(status) = own.status
            && status & STATUS_ORIENTATION_VALID == 0
        {
            findings.warning(
                "imu-status",
                "MTi",
                format!("its status word {status:#010x} says the orientation is not valid"),
            );
        }
        if !own.errors.is_empty() {
            let codes: Vec<String> = own.errors.iter().map(|c| format!("{c:#04x}")).collect();
            findings.warning(
                "imu-error",
                "MTi",
                format!("Error messages: {}", codes.join(", ")),
            );
        }
        let missing: Vec<&str> = RECOMMENDED_MTI
            .iter()
            .filter(|&&k| own.count(k) == 0)
            .map(|k| k.name().trim_start_matches("MTi "))
            .collect();
        if !missing.is_empty() {
            findings.info(
                "imu-messages",
                "MTi",
                format!("not sent (docs/rig.md has them on): {}", missing.join(", ")),
            );
        }
    }

    /// Unconfigured devices, other hosts and unknown ids.
    fn bus_traffic_findings(&self, unconfigured: &[UnconfiguredDevice], findings: &mut Findings) {
        for u in unconfigured {
            findings.warning(
                "unconfigured-device",
                &u.bus,
                format!(
                    "{} answers or talks ({}) but is not configured (servo_ids {:?})",
                    self.id_text(u.id),
                    u.seen.join(", "),
                    self.config.servo_ids
                ),
            );
        }
        for (&(bus, ref what), &n) in &self.other_host {
            findings.warning(
                "other-host",
                self.layout.name(bus),
                format!(
                    "{what} ({n} frames): another host is on the bus (a bridge running?); its \
                     traffic may mix with the probe's"
                ),
            );
        }
        for role in self.layout.roles() {
            let on_bus: Vec<(u32, bool, u64)> = self
                .foreign
                .iter()
                .filter(|((bus, _, _), _)| *bus == role)
                .map(|(&(_, id, ext), &(n, _))| (id, ext, n))
                .collect();
            if on_bus.is_empty() {
                continue;
            }
            let frames: u64 = on_bus.iter().map(|(_, _, n)| n).sum();
            let ids: Vec<String> = on_bus
                .iter()
                .take(8)
                .map(|&(id, ext, _)| {
                    if ext {
                        format!("{id:#010x}")
                    } else {
                        format!("{id:#05x}")
                    }
                })
                .collect();
            findings.warning(
                "foreign-frames",
                self.layout.name(role),
                format!(
                    "{frames} frames from {} ids nobody configured: {}{}",
                    on_bus.len(),
                    ids.join(", "),
                    if on_bus.len() > ids.len() {
                        ", …"
                    } else {
                        ""
                    }
                ),
            );
        }
    }

    /// The findings about one present CiA 402 drive.
    fn cia_findings(
        &self,
        s: &ServoProbe,
        c: &Cia402Status,
        device: &str,
        findings: &mut Findings,
    ) {
        if let Some(t) = c.device_type
            && t & 0xFFFF != object::PROFILE_402
        {
            findings.error(
                "not-cia402",
                device,
                format!(
                    "its device type {t:#010x} is profile {}, not 402: the driver refuses it",
                    t & 0xFFFF
                ),
            );
        }
        if let Some(code) = s.device_type_abort {
            findings.error(
                "not-cia402",
                device,
                format!(
                    "it aborts the read of device type 0x1000 ({code:#010x}: {}): the driver \
                     refuses it",
                    crate::servo::cia402::sdo_abort_text(code)
                ),
            );
        }
        if s.answered.is_none() {
            if c.nmt_state.as_deref() == Some("Stopped") {
                findings.warning(
                    "sdo-unavailable",
                    device,
                    "it is in NMT STOPPED, where SDO is unavailable: the driver's enable sends \
                     NMT pre-operational first"
                        .into(),
                );
            } else {
                findings.error(
                    "sdo-silent",
                    device,
                    format!(
                        "it sends heartbeats but does not answer SDO on {:#05x}: the driver \
                         cannot enable it",
                        SDO_REQUEST_BASE + u32::from(s.id)
                    ),
                );
            }
        }
        match c.statusword.and_then(DriveState::from_statusword) {
            Some(state) if state.is_fault() => findings.warning(
                "servo-fault",
                device,
                format!(
                    "it is in {state} (error code {}): enable tries a fault reset",
                    c.error_code
                        .map_or_else(|| "?".into(), |code| format!("{code:#06x}"))
                ),
            ),
            Some(DriveState::OperationEnabled) => findings.warning(
                "servo-powered",
                device,
                "it is in OPERATION ENABLED: another program may be driving it (the probe never \
                 enables or moves a drive)"
                    .into(),
            ),
            _ => {}
        }
        if c.heartbeats == 0 {
            match c.heartbeat_producer_ms {
                Some(0) => findings.info(
                    "heartbeat-off",
                    device,
                    format!(
                        "it sends no heartbeat yet (0x1017 = 0): enable sets {} ms",
                        self.config.cia402.heartbeat_producer_ms
                    ),
                ),
                Some(ms) if u128::from(ms) * 3 / 2 <= self.options.listen.as_millis() => findings
                    .warning(
                        "heartbeat-missing",
                        device,
                        format!("0x1017 is {ms} ms but no heartbeat came"),
                    ),
                _ => {}
            }
        }
        if c.boot_up {
            findings.info("boot-up", device, "it booted during the probe".into());
        }
        if !c.emergencies.is_empty() {
            let codes: Vec<String> = c.emergencies.iter().map(|e| format!("{e:#06x}")).collect();
            findings.warning(
                "emergency",
                device,
                format!("emergencies: {}", codes.join(", ")),
            );
        }
        let absent = |index: u16| {
            c.objects
                .iter()
                .any(|o| o.index == index && o.present == Some(false))
        };
        let mut notes = Vec::new();
        if absent(object::VELOCITY_ACTUAL) {
            notes.push("no 0x606C: the speed will be the change of position");
        }
        if absent(object::CURRENT_ACTUAL) {
            notes.push("no 0x6078: no current");
        }
        if absent(object::MOTOR_RATED_CURRENT) && self.config.cia402.rated_current_ma.is_none() {
            notes.push("no 0x6075 and no cia402.rated_current_ma: no current");
        }
        if !notes.is_empty() {
            findings.info("object-absent", device, notes.join("; "));
        }
        if absent(object::HEARTBEAT_CONSUMER_TIME) {
            findings.warning(
                "no-heartbeat-consumer",
                device,
                "no 0x1016: the drive cannot notice that the host died (docs/rig.md)".into(),
            );
        }
        if !c.unanswered.is_empty() {
            findings.warning(
                "no-reply",
                device,
                format!("no reply to {}", c.unanswered.join(", ")),
            );
        }
    }
}

/// The findings as they are made.
#[derive(Default)]
struct Findings(Vec<Finding>);

impl Findings {
    fn add(&mut self, severity: Severity, code: &'static str, device: &str, message: String) {
        self.0.push(Finding {
            severity,
            code,
            device: (!device.is_empty()).then(|| device.to_owned()),
            message,
        });
    }
    fn error(&mut self, code: &'static str, device: &str, message: String) {
        self.add(Severity::Error, code, device, message);
    }
    fn warning(&mut self, code: &'static str, device: &str, message: String) {
        self.add(Severity::Warning, code, device, message);
    }
    fn info(&mut self, code: &'static str, device: &str, message: String) {
        self.add(Severity::Info, code, device, message);
    }
}

/// Buses that failed, and their controller states.
fn bus_findings(buses: &[BusReport], findings: &mut Findings) {
    let mut unknown_state = Vec::new();
    for b in buses {
        if let Some(e) = &b.error {
            findings.error("bus-error", &b.name, e.clone());
        }
        match b.state {
            Some(BusState::BusOff) => findings.error(
                "bus-state",
                &b.name,
                "the controller is bus-off: check wiring, termination and bit rate".into(),
            ),
            Some(BusState::ErrorPassive) => findings.error(
                "bus-state",
                &b.name,
                "the controller is error-passive: frames are failing (termination, bit rate, a \
                 node at another rate?)"
                    .into(),
            ),
            Some(BusState::ErrorWarning) => findings.warning(
                "bus-state",
                &b.name,
                "the controller is at error-warning: some frames failed".into(),
            ),
            Some(BusState::Unknown) => unknown_state.push(b.name.clone()),
            Some(BusState::ErrorActive) | None => {}
        }
    }
    if !unknown_state.is_empty() {
        findings.info(
            "bus-state",
            "",
            format!(
                "the transport does not report the controller state of {} (socketcand reports \
                 bus-off only): `ip -details -statistics link show` on its host",
                unknown_state.join(", ")
            ),
        );
    }
}

/// An SDO value as an unsigned number of its size.
fn value_u32(value: &SdoValue) -> u32 {
    let mut b = [0u8; 4];
    for (dst, src) in b.iter_mut().zip(value.bytes()) {
        *dst = *src;
    }
    u32::from_le_bytes(b)
}
