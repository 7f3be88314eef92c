//! The rig through its drivers: four sans-IO servo drivers ([`ServoDriver`]), the MTi receiver
//! and a host-side state estimator, behind the [`Rig`] trait. The same code drives simulated
//! devices on a virtual bus, a bus reached through socketcand, and the robot's `can0`.
//!
//! The rig owns the buses and the clock; the drivers own the protocols. Every call starts an
//! operation on all four servos at once and runs the buses until the four are done or the
//! call's I/O budget is spent ([`DriverRigConfig::io_budget`]): a silent drive costs one budget,
//! not four timeouts in a row, and never blocks the caller for longer. What a drive answers
//! after the call returned is taken in by the next one ([`Rig::service`] between ticks).
//!
//! Each control period ([`Rig::apply`]): the joint rates become cable targets by eq 29 from
//! the estimated state (all four scaled together to the servo speed, as the simulated plant's
//! host does), checked against the [`RigLimits`], turned into motor turns through each
//! [`Spool`] and sent. Each [`Rig::sample`]: every servo is read (encoders → cable lengths),
//! every IMU reading that arrived is handed to the estimator with the sensor's own sample time
//! mapped onto the host clock, and the estimator gives the state.
//!
//! Faults: a servo that misses [`DriverRigConfig::timeouts_to_fault`] replies in a row (with no
//! frame of its own in between), or
//! whose driver reports an alarm, an emergency, a reboot or a lost heartbeat; an IMU silent
//! beyond its limit or reporting an error; a bus that fails. The rig then stops every drive at
//! once ([`StopCause::Fault`]: quick stop where the protocol has one), each drive that does not
//! confirm within [`DriverRigConfig::stop_confirm`] gets the next stronger stop
//! ([`ServoDriver::stop_chain`]), and the faults and the stop are reported
//! ([`RigEvent`], [`RigSample::health`]).
//!
//! CiA 402 drives are told at enable to watch the host's heartbeat (0x1016), which this rig
//! sends ([`HostHeartbeat`]) whenever it is called: a host that dies or freezes stops them.
//!
//! Near the straight pose the rig keeps its own bending plane `α` ([`BendingPlane`]): the
//! estimate's is noise there, and would aim the first bend in a random direction.
//!
//! Limits during runs: with [`DriverRigConfig::current_limits`], every servo reading (each
//! [`Rig::sample`], so every tick of every run, and the reads of enable and stop) is checked
//! against its cable's limit: a current beyond it (in magnitude) is a device fault
//! ([`FaultKind::OverCurrent`], [`RigError::OverCurrent`]), and so is a drive that reports no
//! current while its cable has a limit ([`FaultKind::State`]); every drive is then stopped as
//! for any other fault.
//!
//! Zeros: with relative encoders ([`DriverRigConfig::absolute_encoders`] false) the spool zeros
//! are unknown when the rig is opened ([`Rig::zero_known`]) until commissioning sets them
//! ([`Rig::set_spool_zeros`], [`crate::commission`]).

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cdcr_core::estimate::{Ekf, EstimatorConfig, Fusion, SensorModel, StateEstimator};
use cdcr_core::kinematics::{JointState, RobotGeometry, joint_from_cable_lengths, tip_position};
use cdcr_core::model::STATE_DIM;
use cdcr_core::plant::PlantConfig;

use crate::bus::CanBus;
use crate::error::{BusError, FrameStats, RigError};
use crate::frame::CanFrame;
use crate::imu::ImuMounting;
use crate::imu::mti::{MtiEvent, MtiReceiver};
use crate::rig::{
    BendingPlane, DeviceFault, DeviceHealth, DriveStopReport, FaultKind, Rig, RigEvent, RigHealth,
    RigLimits, RigSample, StopCause, StopReport, cable_targets_for, check_period, straight_theta,
};
use crate::servo::{
    Completed, OpId, ServoDriver, ServoEvent, ServoOp, ServoReading, Spool, StopLevel, Time,
};

/// Where a sample interval cannot be read from the sensor's clock, the IMU is assumed to run
/// at this rate, Hz (the MTi-630's configured output rate on the lab rig).
const NOMINAL_IMU_RATE: f64 = 100.0;

/// The longest one wait on a bus blocks before the drivers' timers are looked at again.
const SLICE: Duration = Duration::from_millis(2);

/// Frames one call takes in at most without waiting (a flooded bus cannot keep it there).
const MAX_FRAMES_AT_ONCE: usize = 8192;

/// The host's own heartbeat on a CANopen bus: what CiA 402 drives watch (0x1016).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HostHeartbeat {
    /// The host's node id (the frame goes on `0x700 + node`, state OPERATIONAL).
    pub node: u8,
    /// How often, ms.
    pub period_ms: u16,
}

/// How the host side of a rig is set up.
#[derive(Clone, Debug, PartialEq)]
pub struct DriverRigConfig {
    /// The robot as the estimator and the cable mapping assume it.
    pub geometry: RobotGeometry,
    /// Cable `i`'s spool on servo `i` (cables 1–4 at `α = 0, π/2, π, 3π/2`).
    pub spools: [Spool; 4],
    /// How the IMU sits on the end disk.
    pub mounting: ImuMounting,
    /// The state estimator. [`EstimatorConfig::Exact`] has no meaning on hardware: it reads
    /// the state from the encoders alone (eqs 3–4 and the forward kinematics), and the IMU is
    /// then not supervised.
    pub estimator: EstimatorConfig,
    /// What the estimator assumes of the IMU.
    pub sensors: SensorModel,
    /// The limits enforced on every command.
    pub limits: RigLimits,
    /// How long one call waits on the devices at most. Default 10 ms; the bridge sets a
    /// fraction of its period ([`Rig::set_io_budget`]).
    pub io_budget: Duration,
    /// How long enable may take in all (the SCA's power-on alone may take 2 s). Default 5 s.
    pub enable_timeout: Duration,
    /// How long a drive has to confirm a stop before it gets the next stronger one. Default
    /// 30 ms.
    pub stop_confirm: Duration,
    /// Replies a servo may miss in a row before it is a fault. Default 2.
    pub timeouts_to_fault: u32,
    /// Whether a device fault stops every drive at once, without waiting for the caller.
    /// Default true.
    pub stop_on_fault: bool,
    /// The host heartbeat to send, for CiA 402 drives; `None` for protocols without one.
    pub host_heartbeat: Option<HostHeartbeat>,
    /// Notes about the protocol that a user should know (e.g. the SCA's missing watchdog).
    pub notes: Vec<String>,
    /// Whether the motors' encoders keep their position through a power cycle, so that the
    /// configured spool zeros hold from the start ([`Rig::zero_known`]). Default false: the
    /// zeros are unknown until commissioning.
    pub absolute_encoders: bool,
    /// Each cable's largest drive current, A (in magnitude; for a CiA 402 drive with 0x6077,
    /// the torque-producing current of its torque): beyond it the rig stops with a
    /// [`FaultKind::OverCurrent`] fault. `None` (default): not watched.
    pub current_limits: Option<[f64; 4]>,
}

impl DriverRigConfig {
    /// The host side of a rig modelled by `plant` (its estimator, its IMU's datasheet figures,
    /// its servo speed), with default spools and mounting.
    #[must_use]
    pub fn for_plant(plant: &PlantConfig, geometry: RobotGeometry) -> Self {
        Self {
            geometry,
            spools: [Spool::default(); 4],
            mounting: ImuMounting::default(),
            estimator: plant.estimator.clone(),
            sensors: plant.imu.sensor_model(),
            limits: RigLimits::for_robot(&geometry, plant.servo.cable_speed_limit()),
            io_budget: Duration::from_millis(10),
            enable_timeout: Duration::from_secs(5),
            stop_confirm: Duration::from_millis(30),
            timeouts_to_fault: 2,
            stop_on_fault: true,
            host_heartbeat: None,
            notes: Vec::new(),
            absolute_encoders: false,
            current_limits: None,
        }
    }

    /// The lab rig: [`PlantConfig::lab`]'s fusion estimator and MTi-630 figures.
    #[must_use]
    pub fn lab() -> Self {
        Self::for_plant(&PlantConfig::lab(), RobotGeometry::default())
    }
}

enum Estimator {
    Encoders,
    Filter(Box<dyn StateEstimator + Send>),
}

impl Estimator {
    /// A fresh estimator of `config`, at the straight pose.
    fn of(config: &DriverRigConfig) -> Self {
        match &config.estimator {
            EstimatorConfig::Exact => Estimator::Encoders,
            EstimatorConfig::Ekf(s) => {
                Estimator::Filter(Box::new(Ekf::new(*s, config.sensors, config.geometry)))
            }
            EstimatorConfig::Fusion(s) => {
                Estimator::Filter(Box::new(Fusion::new(*s, config.sensors, config.geometry)))
            }
        }
    }
}

/// A clock in seconds, shared by whoever times the rig.
pub type Clock = Box<dyn Fn() -> f64 + Send>;

/// How the rig's time passes while it waits on the devices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// The clock runs by itself (hardware, or simulated devices moved in real time): the rig
    /// waits on the bus up to its budget.
    RealTime,
    /// The clock stands still until the caller advances the simulated devices: the rig never
    /// waits on the bus; what the devices do not answer at once is answered (or timed out)
    /// in a later call, after time has passed.
    Lockstep,
}

/// The buses a rig's drivers talk on.
pub struct RigBuses {
    /// The servos' bus (and the IMU's, if `imu` is `None`).
    pub servo: Box<dyn CanBus>,
    /// The IMU's own bus, if it has one.
    pub imu: Option<Box<dyn CanBus>>,
}

/// What the rig keeps about each servo.
#[derive(Default)]
struct Track {
    /// Operations a call waits for.
    waiting: Vec<OpId>,
    enable_op: Option<OpId>,
    enable_result: Option<Result<(), RigError>>,
    /// Operations older than this one (the latest enable) no longer count.
    since: Option<OpId>,
    last_heard: Option<Time>,
    timeouts: u32,
    fault: Option<String>,
}

/// One drive's part of a stop.
struct DriveStop {
    chain: Vec<StopLevel>,
    next: usize,
    op: Option<OpId>,
    deadline: Time,
    sent: Vec<StopLevel>,
    confirmed: Option<(StopLevel, Time)>,
    failed: bool,
}

struct StopSequence {
    cause: StopCause,
    first: StopLevel,
    started: Time,
    drives: Vec<DriveStop>,
    reported: bool,
}

impl StopSequence {
    fn done(&self) -> bool {
        self.drives
            .iter()
            .all(|d| d.confirmed.is_some() || (d.next >= d.chain.len() && d.failed))
    }
}

/// What a call of the pump waits for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Until {
    /// The operations in the tracks' waiting lists.
    Ops,
    /// The stop in progress.
    Stopped,
    /// Nothing: take in what is there.
    Nothing,
}

/// The rig through its drivers (see the [module documentation](self)).
pub struct DriverRig {
    kind: String,
    config: DriverRigConfig,
    buses: RigBuses,
    servos: Vec<Box<dyn ServoDriver>>,
    imu: MtiReceiver,
    estimator: Estimator,
    clock: Clock,
    pacing: Pacing,
    interrupt: Option<Arc<AtomicBool>>,
    host_next: Option<Time>,
    enabled: bool,
    targets: [f64; 4],
    encoders: [f64; 4],
    readings: [ServoReading; 4],
    last_sensor_time: Option<f64>,
    clock_offset: Option<f64>,
    estimate: [f64; STATE_DIM],
    plane: BendingPlane,
    imu_samples: u64,
    tracks: [Track; 4],
    imu_fault: Option<String>,
    bus_fault: Option<String>,
    faults: Vec<DeviceFault>,
    events: VecDeque<RigEvent>,
    stop: Option<StopSequence>,
    /// Errors of operations of the running call that are the caller's to see (a target out
    /// of a driver's range).
    call_errors: Vec<RigError>,
    foreign: u64,
    /// Whether the spool zeros in use are the robot's ([`Rig::zero_known`]).
    zero_known: bool,
}

impl DriverRig {
    /// A rig named `kind` from its four servo drivers (cables 1–4 in order) on `buses`, its
    /// IMU receiver and `config`; `clock` gives the host time in seconds (wall time on
    /// hardware, the simulation's time in lockstep), `pacing` how it passes.
    ///
    /// # Errors
    /// [`RigError::Config`] for other than four servos, an invalid spool or an invalid
    /// estimator configuration.
    pub fn new(
        kind: impl Into<String>,
        buses: RigBuses,
        servos: Vec<Box<dyn ServoDriver>>,
        imu: MtiReceiver,
        config: DriverRigConfig,
        clock: Clock,
        pacing: Pacing,
    ) -> Result<Self, RigError> {
        if servos.len() != 4 {
            return Err(RigError::Config(format!(
                "the rig drives four cables, {} servos given",
                servos.len()
            )));
        }
        for spool in &config.spools {
            spool.validate()?;
        }
        config
            .estimator
            .validate()
            .map_err(|e| RigError::Config(e.to_string()))?;
        if let Some(h) = config.host_heartbeat
            && (h.period_ms == 0 || !(1..=127).contains(&h.node))
        {
            return Err(RigError::Config(format!(
                "host heartbeat {h:?}: node must be in 1..=127 and the period positive"
            )));
        }
        if let Some(limits) = config.current_limits
            && let Some(bad) = limits.iter().find(|l| !(l.is_finite() && **l > 0.0))
        {
            return Err(RigError::Config(format!(
                "current limit {bad} A must be positive and finite"
            )));
        }
        let estimator = Estimator::of(&config);
        let straight = tip_position(&config.geometry, JointState::default());
        let plane = BendingPlane::new(straight_theta(&config.sensors));
        Ok(Self {
            kind: kind.into(),
            buses,
            servos,
            imu,
            estimator,
            clock,
            pacing,
            interrupt: None,
            host_next: None,
            enabled: false,
            targets: [0.0; 4],
            encoders: [0.0; 4],
            readings: [ServoReading::default(); 4],
            last_sensor_time: None,
            clock_offset: None,
            estimate: [straight.x, straight.y, straight.z, 0.0, 0.0],
            plane,
            imu_samples: 0,
            tracks: Default::default(),
            imu_fault: None,
            bus_fault: None,
            faults: Vec::new(),
            events: VecDeque::new(),
            stop: None,
            call_errors: Vec::new(),
            foreign: 0,
            zero_known: config.absolute_encoders,
            config,
        })
    }

    /// IMU samples handed to the estimator so far.
    #[must_use]
    pub fn imu_samples(&self) -> u64 {
        self.imu_samples
    }

    /// The drivers' traffic counters: the four servos, then the IMU.
    #[must_use]
    pub fn stats(&self) -> [FrameStats; 5] {
        let mut s = [FrameStats::default(); 5];
        for (i, servo) in self.servos.iter().enumerate() {
            s[i] = servo.stats();
        }
        s[4] = self.imu.stats();
        s
    }

    /// Frames on the buses that no device claimed.
    #[must_use]
    pub fn foreign_frames(&self) -> u64 {
        self.foreign
    }

    /// The faults since the last enable.
    #[must_use]
    pub fn faults(&self) -> &[DeviceFault] {
        &self.faults
    }

    /// The latest stop of every drive.
    #[must_use]
    pub fn last_stop(&self) -> Option<StopReport> {
        self.stop.as_ref().map(|_| self.report())
    }

    /// The drivers.
    #[must_use]
    pub fn servos(&self) -> &[Box<dyn ServoDriver>] {
        &self.servos
    }

    fn now(&self) -> Time {
        Duration::from_secs_f64((self.clock)().max(0.0))
    }

    fn interrupted(&self) -> bool {
        self.interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Acquire))
    }

    fn require_enabled(&self) -> Result<(), RigError> {
        if self.enabled {
            Ok(())
        } else {
            Err(RigError::State {
                device: self.kind.clone(),
                what: "not enabled (stopped by an e-stop or a fault, or never enabled)".into(),
            })
        }
    }

    fn supervises_imu(&self) -> bool {
        matches!(self.estimator, Estimator::Filter(_))
    }

    // -----------------------------------------------------------------------------------
    // The pump: the only place that touches the buses.

    /// Timers: the drivers', the IMU's, the host heartbeat.
    fn tick(&mut self, now: Time) {
        for servo in &mut self.servos {
            servo.handle_timeout(now);
        }
        self.imu.handle_timeout(now);
        if let Some(h) = self.config.host_heartbeat
            && self.host_next.is_none_or(|next| now >= next)
        {
            let period = Duration::from_millis(u64::from(h.period_ms));
            self.host_next = Some(match self.host_next {
                // Keep the beat's phase unless it fell more than a period behind.
                Some(next) if now < next + period => next + period,
                _ => now + period,
            });
            if let Ok(frame) = CanFrame::new(0x700 + u32::from(h.node), &[0x05]) {
                self.send(&frame, now);
            }
        }
    }

    fn send(&mut self, frame: &CanFrame, now: Time) {
        if let Err(e) = self.buses.servo.send(frame) {
            self.bus_failed(&e, now);
        }
    }

    /// Sends what the drivers want sent; true if anything was.
    fn flush(&mut self, now: Time) -> bool {
        let mut sent = false;
        for i in 0..self.servos.len() {
            while let Some(frame) = self.servos[i].poll_transmit() {
                sent = true;
                if let Err(e) = self.buses.servo.send(&frame) {
                    self.bus_failed(&e, now);
                }
            }
        }
        sent
    }

    fn bus_failed(&mut self, error: &BusError, now: Time) {
        if self.bus_fault.is_some() {
            return;
        }
        let detail = error.to_string();
        self.bus_fault = Some(detail.clone());
        self.fault_at("bus".into(), FaultKind::Bus, detail, now);
    }

    fn route(&mut self, frame: &CanFrame, from_imu_bus: bool, now: Time) {
        if from_imu_bus {
            if self.imu.accepts(frame) {
                self.imu.handle_frame(frame, now);
            } else {
                self.foreign += 1;
                self.imu.count_foreign();
            }
            return;
        }
        if let Some(i) = self.servos.iter().position(|s| s.accepts(frame)) {
            // Heard from: whatever timed out before, it is not silent.
            self.tracks[i].last_heard = Some(now);
            self.tracks[i].timeouts = 0;
            self.servos[i].handle_frame(frame, now);
        } else if self.buses.imu.is_none() && self.imu.accepts(frame) {
            self.imu.handle_frame(frame, now);
        } else {
            self.foreign += 1;
        }
    }

    /// Takes in what the IMU's own bus holds, without waiting.
    fn drain_imu(&mut self, now: Time) {
        for _ in 0..MAX_FRAMES_AT_ONCE {
            let received = match self.buses.imu.as_mut() {
                Some(bus) => bus.try_recv(),
                None => return,
            };
            match received {
                Ok(Some(frame)) => self.route(&frame, true, now),
                Ok(None) => return,
                Err(e) => {
                    let detail = format!("the IMU's bus: {e}");
                    if self.imu_fault.is_none() {
                        self.imu_fault = Some(detail.clone());
                        self.fault_at("MTi".into(), FaultKind::Bus, detail, now);
                    }
                    return;
                }
            }
        }
    }

    fn settled(&self, until: Until) -> bool {
        match until {
            Until::Ops => self
                .tracks
                .iter()
                .all(|t| t.waiting.is_empty() || t.fault.is_some()),
            Until::Stopped => self.stop.as_ref().is_none_or(StopSequence::done),
            Until::Nothing => true,
        }
    }

    fn next_timer(&self) -> Option<Time> {
        let mut next = self.imu.poll_timeout();
        for servo in &self.servos {
            if let Some(t) = servo.poll_timeout() {
                next = Some(next.map_or(t, |n| n.min(t)));
            }
        }
        if let Some(t) = self.host_next {
            next = Some(next.map_or(t, |n| n.min(t)));
        }
        if let Some(stop) = &self.stop {
            for d in &stop.drives {
                if d.confirmed.is_none() && !d.failed {
                    next = Some(next.map_or(d.deadline, |n| n.min(d.deadline)));
                }
            }
        }
        next
    }

    /// Runs the buses until `until` holds, the rig's time reaches `deadline`, or (if
    /// `interruptible`) a stop is asked for. [`Until::Nothing`] takes in what already waits
    /// and returns.
    fn pump(&mut self, until: Until, deadline: Time, interruptible: bool) {
        // A wall-clock guard, for a simulated clock that stalls.
        let guard = Instant::now()
            + deadline
                .saturating_sub(self.now())
                .saturating_mul(2)
                .max(Duration::from_millis(5));
        let mut taken = 0usize;
        // What arrived since the last call is taken in before any timer runs: a reply that
        // came in time is not a timeout because nobody read it.
        let now = self.now();
        self.route_waiting(now);
        loop {
            let now = self.now();
            self.tick(now);
            let sent = self.flush(now);
            self.take_events(now);
            self.drain_imu(now);
            if until != Until::Nothing
                && (self.settled(until)
                    || now >= deadline
                    || Instant::now() >= guard
                    || (interruptible && self.interrupted()))
            {
                self.take_waiting(now);
                return;
            }
            let wait = match (self.pacing, until) {
                (Pacing::Lockstep, _) | (_, Until::Nothing) => Duration::ZERO,
                (Pacing::RealTime, _) => self
                    .next_timer()
                    .map_or(deadline, |t| t.min(deadline))
                    .saturating_sub(now)
                    .clamp(Duration::from_micros(100), SLICE),
            };
            match self.buses.servo.recv_timeout(wait) {
                Ok(Some(frame)) => {
                    let now = self.now();
                    self.route(&frame, false, now);
                    taken += 1;
                    if taken >= MAX_FRAMES_AT_ONCE && until == Until::Nothing {
                        self.flush(now);
                        self.take_events(now);
                        return;
                    }
                }
                Ok(None) => {
                    // Nothing more comes without time passing (lockstep), or nothing waits.
                    if until == Until::Nothing || (self.pacing == Pacing::Lockstep && !sent) {
                        let now = self.now();
                        self.flush(now);
                        self.take_events(now);
                        return;
                    }
                }
                Err(e) => {
                    let now = self.now();
                    self.bus_failed(&e, now);
                    self.take_events(now);
                    return;
                }
            }
        }
    }

    /// Routes every frame already waiting on the buses, without blocking or running timers.
    fn route_waiting(&mut self, now: Time) {
        for _ in 0..MAX_FRAMES_AT_ONCE {
            match self.buses.servo.try_recv() {
                Ok(Some(frame)) => self.route(&frame, false, now),
                Ok(None) => break,
                Err(e) => {
                    self.bus_failed(&e, now);
                    break;
                }
            }
        }
        self.drain_imu(now);
    }

    /// Takes in every frame already waiting, without blocking, and what follows from them.
    fn take_waiting(&mut self, now: Time) {
        self.route_waiting(now);
        self.flush(now);
        self.take_events(now);
    }

    // -----------------------------------------------------------------------------------
    // Events: what the drivers report, and what the rig makes of it.

    fn take_events(&mut self, now: Time) {
        for i in 0..self.servos.len() {
            while let Some(event) = self.servos[i].poll_event() {
                match event {
                    ServoEvent::Done { id, result } => self.done(i, id, result, now),
                    ServoEvent::Fault(e) => self.servo_fault(i, &e, now),
                }
            }
        }
        while let Some(event) = self.imu.poll_event() {
            match event {
                MtiEvent::Error(e) => self.imu_failed(FaultKind::Imu, &e, now),
                MtiEvent::Silent(e) => self.imu_failed(FaultKind::Silent, &e, now),
            }
        }
        self.advance_stop(now);
    }

    fn done(&mut self, i: usize, id: OpId, result: Result<Completed, RigError>, now: Time) {
        let track = &mut self.tracks[i];
        let awaited = if let Some(at) = track.waiting.iter().position(|&w| w == id) {
            track.waiting.swap_remove(at);
            true
        } else {
            false
        };
        if let Some(stop) = &mut self.stop
            && let Some(d) = stop.drives.get_mut(i)
            && d.op == Some(id)
        {
            match result {
                Ok(Completed::Stopped(level)) => d.confirmed = Some((level, now)),
                _ => {
                    // Not confirmed: the next stronger stop at once.
                    d.deadline = now;
                    d.op = None;
                }
            }
            return;
        }
        if self.tracks[i].enable_op == Some(id) {
            self.tracks[i].enable_op = None;
            self.tracks[i].enable_result = Some(result.map(|_| ()));
            return;
        }
        if self.tracks[i].since.is_some_and(|since| id < since) {
            // Started before the latest enable: its outcome says nothing now.
            return;
        }
        match result {
            Ok(completed) => {
                if let Completed::Reading(r) = completed {
                    self.readings[i] = r;
                    self.encoders[i] = self.config.spools[i].cable(r.position);
                    self.check_current(i, &r, now);
                }
            }
            Err(RigError::Preempted { .. }) => {}
            Err(e @ (RigError::OutOfRange { .. } | RigError::Config(_))) => {
                if awaited {
                    self.call_errors.push(e);
                }
            }
            Err(e @ RigError::Timeout { .. }) => {
                self.tracks[i].timeouts += 1;
                if self.tracks[i].timeouts >= self.config.timeouts_to_fault {
                    let e = RigError::Timeout {
                        device: self.servos[i].name().to_owned(),
                        expected: format!(
                            "{} replies in a row ({e})",
                            self.config.timeouts_to_fault
                        ),
                        timeout_ms: match e {
                            RigError::Timeout { timeout_ms, .. } => timeout_ms,
                            _ => 0,
                        },
                    };
                    self.servo_fault(i, &e, now);
                }
            }
            Err(e @ RigError::State { .. }) if !self.enabled => {
                if awaited {
                    self.call_errors.push(e);
                }
            }
            Err(e) => self.servo_fault(i, &e, now),
        }
    }

    /// A reading against its cable's current limit, if it has one.
    fn check_current(&mut self, i: usize, reading: &ServoReading, now: Time) {
        let Some(limit) = self.config.current_limits.map(|l| l[i]) else {
            return;
        };
        let device = self.servos[i].name().to_owned();
        match reading.current {
            Some(current) if current.abs() <= limit => {}
            Some(current) => {
                let e = RigError::OverCurrent {
                    device,
                    cable: i + 1,
                    current_a: current,
                    limit_a: limit,
                };
                self.servo_fault(i, &e, now);
            }
            None => {
                let e = RigError::State {
                    device,
                    what: format!(
                        "reports no current, but cable {} has a current limit ({limit} A): \
                         the limit cannot be watched",
                        i + 1
                    ),
                };
                self.servo_fault(i, &e, now);
            }
        }
    }

    fn servo_fault(&mut self, i: usize, error: &RigError, now: Time) {
        if self.tracks[i].fault.is_some() {
            return;
        }
        let detail = error.to_string();
        self.tracks[i].fault = Some(detail.clone());
        let device = self.servos[i].name().to_owned();
        self.fault_at(device, FaultKind::of(error), detail, now);
    }

    fn imu_failed(&mut self, kind: FaultKind, error: &RigError, now: Time) {
        if self.imu_fault.is_some() {
            return;
        }
        let detail = error.to_string();
        self.imu_fault = Some(detail.clone());
        self.fault_at("MTi".into(), kind, detail, now);
    }

    fn fault_at(&mut self, device: String, kind: FaultKind, detail: String, now: Time) {
        let fault = DeviceFault {
            device,
            kind,
            detail,
            at: now.as_secs_f64(),
            at_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        };
        self.faults.push(fault.clone());
        self.events.push_back(RigEvent::Fault(fault));
        let moving = self.enabled || self.servos.iter().any(|s| s.is_enabled());
        if self.config.stop_on_fault && moving {
            self.begin_stop(StopCause::Fault, StopLevel::QuickStop, now);
        }
    }

    // -----------------------------------------------------------------------------------
    // Stops

    /// Starts a stop of every drive at `first` (or carries on a stronger one in progress).
    fn begin_stop(&mut self, cause: StopCause, first: StopLevel, now: Time) {
        self.enabled = false;
        if let Some(stop) = &self.stop
            && !stop.done()
            && stop.first >= first
        {
            // A stop at least as strong is already on its way.
            return;
        }
        let previous = self.stop.take();
        let mut drives = Vec::with_capacity(self.servos.len());
        for i in 0..self.servos.len() {
            let chain = self.servos[i].stop_chain(first);
            let carried = previous
                .as_ref()
                .and_then(|p| p.drives.get(i))
                .and_then(|d| {
                    d.confirmed
                        .filter(|(level, _)| *level >= first)
                        .map(|c| (c, d.sent.clone()))
                });
            let mut d = DriveStop {
                chain,
                next: 0,
                op: None,
                deadline: now,
                sent: Vec::new(),
                confirmed: None,
                failed: false,
            };
            if let Some((confirmed, sent)) = carried {
                d.confirmed = Some(confirmed);
                d.sent = sent;
                d.next = d.chain.len();
            }
            drives.push(d);
        }
        self.stop = Some(StopSequence {
            cause,
            first,
            started: now,
            drives,
            reported: false,
        });
        // Every drive gets its stop now, before anything waits for an answer.
        for i in 0..self.servos.len() {
            self.send_next_stop(i, now);
        }
        self.flush(now);
    }

    fn send_next_stop(&mut self, i: usize, now: Time) {
        let confirm = self.config.stop_confirm;
        let Some(stop) = &mut self.stop else {
            return;
        };
        let Some(d) = stop.drives.get_mut(i) else {
            return;
        };
        if d.confirmed.is_some() {
            return;
        }
        let Some(&level) = d.chain.get(d.next) else {
            d.failed = true;
            return;
        };
        d.next += 1;
        d.sent.push(level);
        d.deadline = now + confirm;
        d.failed = false;
        d.op = Some(self.servos[i].start(ServoOp::Stop(level), now));
    }

    fn advance_stop(&mut self, now: Time) {
        let Some(stop) = &self.stop else {
            return;
        };
        let due: Vec<usize> = stop
            .drives
            .iter()
            .enumerate()
            .filter(|(_, d)| d.confirmed.is_none() && !d.failed && now >= d.deadline)
            .map(|(i, _)| i)
            .collect();
        for i in due {
            self.send_next_stop(i, now);
        }
        if let Some(stop) = &self.stop
            && stop.done()
            && !stop.reported
        {
            let report = self.report();
            if let Some(stop) = &mut self.stop {
                stop.reported = true;
            }
            self.events.push_back(RigEvent::Stopped(report));
        }
    }

    fn report(&self) -> StopReport {
        let Some(stop) = &self.stop else {
            return StopReport {
                cause: StopCause::Estop,
                started_at: 0.0,
                drives: Vec::new(),
                confirmed: true,
                done: true,
            };
        };
        let drives: Vec<DriveStopReport> = stop
            .drives
            .iter()
            .enumerate()
            .map(|(i, d)| DriveStopReport {
                device: self.servos[i].name().to_owned(),
                sent: d.sent.clone(),
                confirmed: d.confirmed.map(|(level, _)| level),
                confirmed_after_ms: d
                    .confirmed
                    .map(|(_, at)| at.saturating_sub(stop.started).as_secs_f64() * 1e3),
            })
            .collect();
        StopReport {
            cause: stop.cause,
            started_at: stop.started.as_secs_f64(),
            confirmed: drives.iter().all(|d| d.confirmed.is_some()),
            drives,
            done: stop.done(),
        }
    }

    // -----------------------------------------------------------------------------------
    // Operations on all four servos

    /// Starts `op` on every servo without a fault (all of them with `all`) and waits for
    /// them within the budget.
    fn on_all(&mut self, op: impl Fn(usize) -> Option<ServoOp>, all: bool) {
        let now = self.now();
        self.call_errors.clear();
        for i in 0..self.servos.len() {
            if !all && self.tracks[i].fault.is_some() {
                continue;
            }
            if let Some(op) = op(i) {
                let id = self.servos[i].start(op, now);
                self.tracks[i].waiting.push(id);
            }
        }
        self.pump(Until::Ops, now + self.config.io_budget, true);
        // Operations still running are not waited for again: their outcome comes later.
        for t in &mut self.tracks {
            t.waiting.clear();
        }
    }

    fn send_targets(&mut self, targets: [f64; 4]) -> Result<(), RigError> {
        let spools = self.config.spools;
        self.targets = targets;
        self.on_all(
            |i| Some(ServoOp::Target(spools[i].turns(targets[i]))),
            false,
        );
        match self.call_errors.drain(..).next() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn read_servos(&mut self) {
        self.on_all(|_| Some(ServoOp::Read), true);
    }

    /// Hands every IMU reading that arrived to the estimator.
    fn take_imu(&mut self) {
        while let Some(reading) = self.imu.poll_reading() {
            let now = (self.clock)();
            let sensor_time = reading.sample_time;
            let interval = match (sensor_time, self.last_sensor_time) {
                (Some(t), Some(prev)) if t > prev && t - prev < 1.0 => t - prev,
                _ => 1.0 / NOMINAL_IMU_RATE,
            };
            // The sensor's clock mapped onto the host's by the smallest delay seen so far.
            let time = match sensor_time {
                Some(t) => {
                    let offset = self
                        .clock_offset
                        .map_or(now - t, |o: f64| o.min(now - t))
                        .max(now - t - 1.0);
                    self.clock_offset = Some(offset);
                    t + offset
                }
                None => now,
            };
            self.last_sensor_time = sensor_time;
            if let (Some(sample), Estimator::Filter(filter)) = (
                self.config.mounting.sample(&reading, interval),
                &mut self.estimator,
            ) {
                filter.observe(time, &sample, &self.encoders);
                self.imu_samples += 1;
            }
        }
    }

    fn update_estimate(&mut self) {
        let now = (self.clock)();
        let mut state = match &mut self.estimator {
            Estimator::Filter(filter) => {
                filter.read_encoders(now, &self.encoders);
                filter.estimate()
            }
            Estimator::Encoders => {
                let joint = joint_from_cable_lengths(&self.config.geometry, self.encoders);
                let tip = tip_position(&self.config.geometry, joint);
                [tip.x, tip.y, tip.z, joint.theta, joint.alpha]
            }
        };
        self.plane.apply_to(&mut state);
        self.estimate = state;
    }

    fn health(&self, now: Time) -> RigHealth {
        let mut devices: Vec<DeviceHealth> = self
            .servos
            .iter()
            .zip(&self.tracks)
            .map(|(s, t)| DeviceHealth {
                device: s.name().to_owned(),
                ok: t.fault.is_none(),
                fault: t.fault.clone(),
                silent_s: t.last_heard.map(|at| now.saturating_sub(at).as_secs_f64()),
            })
            .collect();
        devices.push(DeviceHealth {
            device: "MTi".into(),
            ok: self.imu_fault.is_none(),
            fault: self.imu_fault.clone(),
            silent_s: self.imu.latest(now).map(|(_, age)| age.as_secs_f64()),
        });
        let stats = self.stats();
        RigHealth {
            devices,
            faults: self.faults.clone(),
            stop: self.last_stop(),
            foreign_frames: self.foreign,
            malformed_frames: stats.iter().map(|s| s.malformed).sum(),
        }
    }
}

impl Rig for DriverRig {
    fn kind(&self) -> String {
        self.kind.clone()
    }

    fn limits(&self) -> RigLimits {
        self.config.limits
    }

    fn geometry(&self) -> RobotGeometry {
        self.config.geometry
    }

    fn notes(&self) -> Vec<String> {
        let mut notes = self.config.notes.clone();
        for servo in &self.servos {
            notes.extend(servo.notes());
        }
        notes
    }

    fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        self.interrupt = Some(flag);
    }

    fn set_io_budget(&mut self, budget: Duration) {
        self.config.io_budget = budget.max(Duration::from_micros(500));
    }

    /// Enables the four servos at once (each retrying what timed out, as its driver's
    /// configuration allows); if any fails, the others are disabled again and the first
    /// failure is returned. Then holds where the cables are.
    fn enable(&mut self) -> Result<(), RigError> {
        let now = self.now();
        for t in &mut self.tracks {
            *t = Track::default();
        }
        self.imu_fault = None;
        self.bus_fault = None;
        self.faults.clear();
        self.stop = None;
        self.enabled = false;
        // What happened before this enable is over with it.
        self.events.clear();
        for i in 0..self.servos.len() {
            let id = self.servos[i].start(ServoOp::Enable, now);
            self.tracks[i].enable_op = Some(id);
            self.tracks[i].since = Some(id);
            self.tracks[i].waiting.push(id);
        }
        let deadline = now + self.config.enable_timeout;
        loop {
            self.pump(Until::Ops, deadline.min(self.now() + SLICE * 5), true);
            let pending = self.tracks.iter().any(|t| t.enable_op.is_some());
            let now = self.now();
            if !pending || now >= deadline || self.interrupted() {
                break;
            }
            if self.pacing == Pacing::Lockstep {
                // Time stands still: what did not answer now will not.
                break;
            }
        }
        // The error to report: a device fault detected during the enable (e.g. a drive that
        // fell silent, whose fault stop then preempted the others' enables) names the cause;
        // else a drive's own failure (a timeout, an alarm) before one that was only preempted.
        let fault = self.faults.first().map(|f| RigError::State {
            device: f.device.clone(),
            what: format!("a fault during enable: {}", f.detail),
        });
        let mut first = None;
        let mut preempted = None;
        for i in 0..self.servos.len() {
            let result = match self.tracks[i].enable_result.take() {
                Some(r) => r,
                None if self.interrupted() => Err(RigError::Interrupted),
                None => Err(RigError::Timeout {
                    device: self.servos[i].name().to_owned(),
                    expected: "the end of enable".into(),
                    timeout_ms: crate::servo::millis(self.config.enable_timeout),
                }),
            };
            self.tracks[i].enable_op = None;
            match result {
                Err(e @ RigError::Preempted { .. }) => {
                    preempted.get_or_insert(e);
                }
                Err(e) => {
                    first.get_or_insert(e);
                }
                Ok(()) => {}
            }
        }
        if let Some(e) = first.or(preempted) {
            let e = fault.unwrap_or(e);
            // Leave nothing enabled that the caller believes stopped.
            let now = self.now();
            self.begin_stop(StopCause::Estop, StopLevel::Disable, now);
            self.pump(Until::Stopped, now + self.config.io_budget, false);
            return Err(e);
        }
        self.read_servos();
        // A fault the first read found (a current beyond its limit, or none to watch): its
        // stop is on its way.
        if let Some(f) = self.faults.first() {
            return Err(RigError::State {
                device: f.device.clone(),
                what: format!("a fault during enable: {}", f.detail),
            });
        }
        // Hold where the cables are.
        let here = self.encoders;
        self.enabled = true;
        let held = self.send_targets(here);
        if let Err(e) = held {
            self.enabled = false;
            return Err(e);
        }
        if self.supervises_imu() {
            let now = self.now();
            self.imu.supervise(now);
        }
        self.take_imu();
        self.update_estimate();
        Ok(())
    }

    fn apply(&mut self, control: [f64; 2], period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.config.limits.check_control(control)?;
        self.require_enabled()?;
        let [.., theta, alpha] = self.estimate;
        if theta + period * control[0] > self.config.limits.theta_max {
            return Err(RigError::OutOfRange {
                what: "theta",
                value: theta + period * control[0],
                reason: "the command would bend past theta_max",
            });
        }
        let (targets, scale) = cable_targets_for(
            &self.config.geometry,
            JointState::new(theta, alpha),
            self.targets,
            control,
            period,
            self.config.limits.cable_speed_max,
        );
        self.config.limits.check_cables(&targets)?;
        if let Estimator::Filter(filter) = &mut self.estimator {
            filter.command([scale * control[0], scale * control[1]]);
        }
        self.send_targets(targets)?;
        self.plane.commanded(theta, scale * control[1], period);
        self.take_imu();
        Ok(())
    }

    fn command_cables(&mut self, targets: [f64; 4], period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.config.limits.check_cables(&targets)?;
        self.config
            .limits
            .check_cable_step(&self.targets, &targets, period)?;
        self.require_enabled()?;
        if let Estimator::Filter(filter) = &mut self.estimator {
            filter.command([0.0; 2]);
        }
        self.send_targets(targets)?;
        self.take_imu();
        Ok(())
    }

    fn idle(&mut self, period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.service()
    }

    fn service(&mut self) -> Result<(), RigError> {
        let now = self.now();
        self.pump(Until::Nothing, now, false);
        self.take_imu();
        Ok(())
    }

    fn poll_event(&mut self) -> Option<RigEvent> {
        self.events.pop_front()
    }

    fn sample(&mut self) -> Result<RigSample, RigError> {
        self.read_servos();
        self.take_imu();
        self.update_estimate();
        let now = self.now();
        let latest = self.imu.latest(now);
        Ok(RigSample {
            time: now.as_secs_f64(),
            estimate: self.estimate,
            truth: None,
            cables: self.encoders,
            cable_targets: self.targets,
            servos: self.readings,
            imu: latest.map(|(r, _)| r),
            imu_age: latest.map(|(_, age)| age.as_secs_f64()),
            imu_stale: self.imu.check_fresh(now).is_err(),
            health: self.health(now),
        })
    }

    fn stop(&mut self) -> Result<(), RigError> {
        if !self.enabled {
            return Ok(());
        }
        self.read_servos();
        let here = self.encoders;
        self.send_targets(here)
    }

    fn estop(&mut self) -> Result<(), RigError> {
        let now = self.now();
        self.begin_stop(StopCause::Estop, StopLevel::Disable, now);
        self.pump(Until::Stopped, now + self.config.io_budget, false);
        Ok(())
    }

    fn fault_stop(&mut self) -> Result<(), RigError> {
        let now = self.now();
        self.begin_stop(StopCause::Fault, StopLevel::QuickStop, now);
        self.pump(Until::Stopped, now + self.config.io_budget, false);
        Ok(())
    }

    fn zero_known(&self) -> bool {
        self.zero_known
    }

    fn spool_zeros(&self) -> Option<[f64; 4]> {
        Some(self.config.spools.map(|s| s.zero))
    }

    /// Re-expresses the held targets and the latest readings in the new zeros (the motors do
    /// not move) and starts the estimator afresh from the new cable readings.
    fn set_spool_zeros(&mut self, zeros: [f64; 4], known: bool) -> Result<(), RigError> {
        if let Some(bad) = zeros.iter().find(|z| !z.is_finite()) {
            return Err(RigError::Config(format!("spool zero {bad} must be finite")));
        }
        for (i, &zero) in zeros.iter().enumerate() {
            let old = self.config.spools[i];
            let new = Spool { zero, ..old };
            self.targets[i] = new.cable(old.turns(self.targets[i]));
            self.encoders[i] = new.cable(self.readings[i].position);
            self.config.spools[i] = new;
        }
        self.zero_known = known;
        self.estimator = Estimator::of(&self.config);
        self.plane = BendingPlane::new(straight_theta(&self.config.sensors));
        self.update_estimate();
        Ok(())
    }

    fn imu_mounting(&self) -> Option<ImuMounting> {
        Some(self.config.mounting)
    }

    fn set_imu_mounting(&mut self, mounting: ImuMounting) -> Result<(), RigError> {
        self.config.mounting = mounting;
        Ok(())
    }
}
