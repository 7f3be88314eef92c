//! Servo drivers, and the spool that turns cable length into motor turns.
//!
//! - [`sca`]: the INNFOS/Mintasca SCA protocol of the paper's QDD-NU80-6.
//! - [`cia402`]: any CiA 402 drive in profile position mode (CANopen NMT, SDO, heartbeat, EMCY).
//!
//! Each protocol's driver is a sans-IO state machine behind [`ServoDriver`]: frames and time
//! in, frames and events out, no bus and no clock of its own (as the simulated devices are, and
//! as `quinn-proto` is for QUIC). The rig ([`crate::driver_rig`]) owns the bus and the clock
//! and runs four of them at once, so "stop all four, wait for four confirmations" is one
//! exchange on the bus, not four timeouts in a row. Each protocol also has a thin blocking
//! adapter behind [`Actuator`] (`ScaServo`, `Cia402Servo`): one servo on one bus, each call
//! waiting for its own outcome, for tests and hand checks.

pub mod cia402;
pub mod sca;

use std::time::Duration;

use crate::error::{FrameStats, RigError};
use crate::frame::CanFrame;

/// A time on the rig's clock: since an arbitrary epoch, monotonic. The drivers never read a
/// clock; they are told the time with every input.
pub type Time = Duration;

/// Identifies one operation started on a [`ServoDriver`]; its [`ServoEvent::Done`] carries it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct OpId(pub u64);

/// What the rig can ask of a servo, whatever its protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ServoOp {
    /// From power-on (or a fault, or a stop) to following position targets, holding where it
    /// is.
    Enable,
    /// Read position, speed, current and status.
    Read,
    /// A new position target, motor turns.
    Target(f64),
    /// Stop at this strength ([`StopLevel`]).
    Stop(StopLevel),
    /// Clear latched alarms or faults (the servo stays disabled until [`ServoOp::Enable`]).
    ClearFaults,
}

/// How hard a stop is, weakest first. A protocol without a level maps it to the next stronger
/// one it has ([`ServoDriver::stop_chain`]).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum StopLevel {
    /// Stop now and hold, powered: CiA 402 quick stop (controlword 0x02).
    QuickStop,
    /// Remove power from the motor: CiA 402 disable voltage (controlword 0x00), SCA power off
    /// (`2A 00`).
    Disable,
    /// Take the node out of operation altogether: CiA 301 NMT stop (`000#02 node`), which a
    /// drive whose controlword is no longer heard still obeys.
    NmtStop,
}

impl StopLevel {
    /// The level's name on the wire (`quick_stop`, `disable`, `nmt_stop`).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::QuickStop => "quick_stop",
            Self::Disable => "disable",
            Self::NmtStop => "nmt_stop",
        }
    }
}

/// What a finished operation produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Completed {
    /// [`ServoOp::Enable`]: following targets, holding where it is.
    Enabled,
    /// [`ServoOp::Read`].
    Reading(ServoReading),
    /// [`ServoOp::Target`]: the servo took the target.
    TargetSet,
    /// [`ServoOp::Stop`]: the servo confirmed the stop at this level.
    Stopped(StopLevel),
    /// [`ServoOp::ClearFaults`].
    Cleared,
    /// A protocol-specific request of a blocking adapter (its value is kept by the driver).
    Raw,
}

/// Something a [`ServoDriver`] reports.
#[derive(Debug)]
pub enum ServoEvent {
    /// An operation finished (or failed, or was preempted by a stop).
    Done {
        /// Which.
        id: OpId,
        /// What it produced.
        result: Result<Completed, RigError>,
    },
    /// The servo failed on its own: an alarm, an emergency, a lost heartbeat, a reboot.
    Fault(RigError),
}

/// One servo's protocol as a sans-IO state machine (see the [module documentation](self)).
///
/// The caller puts every frame the servo [`accepts`](Self::accepts) into
/// [`handle_frame`](Self::handle_frame), calls [`handle_timeout`](Self::handle_timeout) no later
/// than [`poll_timeout`](Self::poll_timeout), sends what [`poll_transmit`](Self::poll_transmit)
/// gives, and takes [`poll_event`](Self::poll_event)s. Operations run one at a time: a stop
/// preempts whatever runs (that operation ends with an error); others wait behind the running
/// one, a newer one of the same kind replacing an older waiting one.
pub trait ServoDriver: Send {
    /// A name for messages, e.g. `SCA 0x01`.
    fn name(&self) -> &str;

    /// Whether `frame` is this servo's (its replies, heartbeats, emergencies).
    fn accepts(&self, frame: &CanFrame) -> bool;

    /// Takes in one frame the servo accepts, received at `now`.
    fn handle_frame(&mut self, frame: &CanFrame, now: Time);

    /// Time is `now`: reply timeouts expire, periodic requests and supervision run.
    fn handle_timeout(&mut self, now: Time);

    /// The next frame to put on the bus.
    fn poll_transmit(&mut self) -> Option<CanFrame>;

    /// When [`handle_timeout`](Self::handle_timeout) must be called next, at the latest.
    fn poll_timeout(&self) -> Option<Time>;

    /// The next event.
    fn poll_event(&mut self) -> Option<ServoEvent>;

    /// Starts `op` at `now` (see the trait's documentation for the order).
    fn start(&mut self, op: ServoOp, now: Time) -> OpId;

    /// Whether an operation runs or waits.
    fn is_busy(&self) -> bool;

    /// The stops to try, weakest first, for a stop that starts at `first`: each is sent if the
    /// one before it is not confirmed in time.
    fn stop_chain(&self, first: StopLevel) -> Vec<StopLevel>;

    /// Whether the servo was last seen following targets (enabled).
    fn is_enabled(&self) -> bool;

    /// What enable found that a user should know (optional objects the drive lacks, a missing
    /// heartbeat consumer, retried transfers).
    fn notes(&self) -> Vec<String>;

    /// Traffic counters.
    fn stats(&self) -> FrameStats;

    /// Counts a frame on the bus that is nobody's.
    fn count_foreign(&mut self) {}
}

impl<D: ServoDriver + ?Sized> ServoDriver for Box<D> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn accepts(&self, frame: &CanFrame) -> bool {
        (**self).accepts(frame)
    }
    fn handle_frame(&mut self, frame: &CanFrame, now: Time) {
        (**self).handle_frame(frame, now);
    }
    fn handle_timeout(&mut self, now: Time) {
        (**self).handle_timeout(now);
    }
    fn poll_transmit(&mut self) -> Option<CanFrame> {
        (**self).poll_transmit()
    }
    fn poll_timeout(&self) -> Option<Time> {
        (**self).poll_timeout()
    }
    fn poll_event(&mut self) -> Option<ServoEvent> {
        (**self).poll_event()
    }
    fn start(&mut self, op: ServoOp, now: Time) -> OpId {
        (**self).start(op, now)
    }
    fn is_busy(&self) -> bool {
        (**self).is_busy()
    }
    fn stop_chain(&self, first: StopLevel) -> Vec<StopLevel> {
        (**self).stop_chain(first)
    }
    fn is_enabled(&self) -> bool {
        (**self).is_enabled()
    }
    fn notes(&self) -> Vec<String> {
        (**self).notes()
    }
    fn stats(&self) -> FrameStats {
        (**self).stats()
    }
    fn count_foreign(&mut self) {
        (**self).count_foreign();
    }
}

/// The operations of a driver waiting behind the running one: ids, order, and which ones a new
/// operation ends (a preempting one ends all; one of a kind replaces an older waiting one).
#[derive(Debug)]
pub(crate) struct OpQueue<W> {
    next_id: u64,
    waiting: std::collections::VecDeque<(OpId, W, bool)>,
}

/// Operations waiting behind the running one at most.
const MAX_QUEUED: usize = 4;

impl<W> OpQueue<W> {
    pub(crate) fn new() -> Self {
        Self {
            next_id: 0,
            waiting: std::collections::VecDeque::new(),
        }
    }

    /// Queues `work` (`internal`: the driver's own, not reported); returns its id and the
    /// operations it ends, with why: all waiting ones and `running` if `preempts`, else an
    /// older waiting one of the same kind, or the oldest if too many wait. Internal ones are
    /// left out of the list.
    pub(crate) fn submit(
        &mut self,
        work: W,
        internal: bool,
        preempts: bool,
        same_kind: impl Fn(&W, &W) -> bool,
        running: Option<(OpId, bool)>,
    ) -> (OpId, Vec<(OpId, &'static str)>) {
        self.next_id += 1;
        let id = OpId(self.next_id);
        let mut ended = Vec::new();
        let mut end = |old: OpId, internal: bool, why: &'static str| {
            if !internal {
                ended.push((old, why));
            }
        };
        if preempts {
            const WHY: &str = "preempted by a stop or an enable";
            if let Some((old, internal)) = running {
                end(old, internal, WHY);
            }
            for (old, _, internal) in self.waiting.drain(..) {
                end(old, internal, WHY);
            }
        } else if let Some(at) = self
            .waiting
            .iter()
            .position(|(_, w, _)| same_kind(w, &work))
        {
            if let Some((old, _, internal)) = self.waiting.remove(at) {
                end(old, internal, "superseded by a newer request");
            }
        } else if self.waiting.len() >= MAX_QUEUED
            && let Some((old, _, internal)) = self.waiting.pop_front()
        {
            end(old, internal, "too many requests waiting");
        }
        self.waiting.push_back((id, work, internal));
        (id, ended)
    }

    /// The next operation to run.
    pub(crate) fn pop(&mut self) -> Option<(OpId, W, bool)> {
        self.waiting.pop_front()
    }

    /// Whether nothing waits.
    pub(crate) fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }

    /// Whether anything reported waits.
    pub(crate) fn has_reported(&self) -> bool {
        self.waiting.iter().any(|(_, _, internal)| !internal)
    }
}

/// The blocking adapters' pump: sends what `driver` has to send, then `done` looks at its
/// events (it returns the awaited outcome, if it came), else waits on `bus` for a frame (no
/// longer than the driver's next timer, and never longer than `slice`) and runs the timers.
///
/// # Errors
/// A bus error; whatever error the outcome is.
pub(crate) fn run_blocking<B: crate::bus::CanBus, D: ServoDriver, T>(
    bus: &mut B,
    driver: &mut D,
    now: &dyn Fn() -> Time,
    slice: Duration,
    mut done: impl FnMut(&mut D) -> Option<Result<T, RigError>>,
) -> Result<T, RigError> {
    loop {
        while let Some(frame) = driver.poll_transmit() {
            bus.send(&frame)?;
        }
        if let Some(outcome) = done(driver) {
            return outcome;
        }
        let at = now();
        let wait = driver
            .poll_timeout()
            .map_or(slice, |t| t.saturating_sub(at))
            .min(slice);
        if let Some(frame) = bus.recv_timeout(wait)? {
            driver.handle_frame(&frame, now());
        }
        driver.handle_timeout(now());
    }
}

/// Takes in at most `max` frames already waiting on `bus`, without blocking.
///
/// # Errors
/// A bus error.
pub(crate) fn take_waiting<B: crate::bus::CanBus, D: ServoDriver>(
    bus: &mut B,
    driver: &mut D,
    now: &dyn Fn() -> Time,
    max: usize,
) -> Result<(), RigError> {
    for _ in 0..max {
        let Some(frame) = bus.try_recv()? else {
            break;
        };
        driver.handle_frame(&frame, now());
    }
    Ok(())
}

/// A milliseconds figure of a [`Duration`], saturating.
#[must_use]
pub(crate) fn millis(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

/// One position-controlled servo, whatever its protocol. Positions are motor turns and speeds
/// motor turns per second, on the motor side of any gearbox the driver's configuration does
/// not already account for; [`Spool`] maps them to cable length.
///
/// Every call returns within the driver's configured timeouts: a silent device is a
/// [`RigError::Timeout`], never a hang.
pub trait Actuator: Send {
    /// A name for messages, e.g. `SCA 0x01`.
    fn name(&self) -> &str;

    /// Brings the servo from power-on to following position targets, holding where it is.
    ///
    /// # Errors
    /// A timeout, an alarm or fault, or a drive that does not reach the enabled state.
    fn enable(&mut self) -> Result<(), RigError>;

    /// Commands a new position target, motor turns.
    ///
    /// # Errors
    /// A bus error, or a target the driver cannot represent.
    fn set_target(&mut self, turns: f64) -> Result<(), RigError>;

    /// Reads position, speed and current, and the servo's status.
    ///
    /// # Errors
    /// A timeout or bus error; an alarm or fault the servo reports.
    fn read(&mut self) -> Result<ServoReading, RigError>;

    /// Liveness: exchanges or checks heartbeats and takes in any spontaneous messages (EMCY).
    /// Call it at least once per control period.
    ///
    /// # Errors
    /// [`RigError::Timeout`] if the servo's heartbeat is overdue; an emergency it sent.
    fn poll(&mut self) -> Result<(), RigError>;

    /// Stops now and holds position (CiA 402 quick stop; SCA: the target set to the present
    /// position). The servo stays powered.
    ///
    /// # Errors
    /// A bus error or timeout.
    fn stop(&mut self) -> Result<(), RigError>;

    /// Removes power from the motor.
    ///
    /// # Errors
    /// A bus error or timeout.
    fn disable(&mut self) -> Result<(), RigError>;

    /// Clears latched alarms or faults (the servo stays disabled until [`enable`](Self::enable)).
    ///
    /// # Errors
    /// A bus error or timeout.
    fn clear_faults(&mut self) -> Result<(), RigError>;

    /// Traffic counters.
    fn stats(&self) -> FrameStats;
}

impl<A: Actuator + ?Sized> Actuator for Box<A> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn enable(&mut self) -> Result<(), RigError> {
        (**self).enable()
    }
    fn set_target(&mut self, turns: f64) -> Result<(), RigError> {
        (**self).set_target(turns)
    }
    fn read(&mut self) -> Result<ServoReading, RigError> {
        (**self).read()
    }
    fn poll(&mut self) -> Result<(), RigError> {
        (**self).poll()
    }
    fn stop(&mut self) -> Result<(), RigError> {
        (**self).stop()
    }
    fn disable(&mut self) -> Result<(), RigError> {
        (**self).disable()
    }
    fn clear_faults(&mut self) -> Result<(), RigError> {
        (**self).clear_faults()
    }
    fn stats(&self) -> FrameStats {
        (**self).stats()
    }
}

/// What a servo reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ServoReading {
    /// Position, motor turns.
    pub position: f64,
    /// Speed, motor turns per second.
    pub speed: f64,
    /// Motor current, A (`None` if the protocol's read does not carry it). On a CiA 402 drive
    /// that has torque actual 0x6077, the torque-producing current its torque stands for:
    /// `τ/τ_rated · I_rated` (a synchronous motor's torque is `k_t·i_q`, and its rated torque
    /// 0x6076 is `k_t` times its rated current 0x6075, so per-unit torque is per-unit current);
    /// else the current actual 0x6078.
    pub current: Option<f64>,
    /// Torque, per-unit of the motor's rated torque (CiA 402 torque actual 0x6077 / 1000), where
    /// the drive reports it.
    pub torque: Option<f64>,
    /// Whether the servo is enabled and following targets.
    pub enabled: bool,
    /// Raw alarm or fault bits (SCA alarm word; CiA 402 last EMCY error code), 0 if none.
    pub alarms: u32,
}

/// A cable spool on a geared motor: cable length change (cm, positive paid out, eq 2's sign)
/// ↔ motor turns.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spool {
    /// Spool radius, cm.
    pub radius: f64,
    /// Motor turns per spool turn.
    pub gear_ratio: f64,
    /// `+1` if positive motor turns pay cable out, `-1` if they reel it in.
    pub direction: f64,
    /// Motor position at which the cable is at its straight-robot length, turns.
    pub zero: f64,
}

impl Default for Spool {
    /// The simulated rig's spool ([`cdcr_core::plant::ServoConfig`]): 1 cm radius, 6:1.
    fn default() -> Self {
        Self {
            radius: 1.0,
            gear_ratio: 6.0,
            direction: 1.0,
            zero: 0.0,
        }
    }
}

impl Spool {
    /// Motor turns for a cable length change of `cable` cm.
    #[must_use]
    pub fn turns(&self, cable: f64) -> f64 {
        self.zero
            + self.direction * cable * self.gear_ratio / (core::f64::consts::TAU * self.radius)
    }

    /// Cable length change, cm, at motor position `turns`.
    #[must_use]
    pub fn cable(&self, turns: f64) -> f64 {
        (turns - self.zero) * self.direction * core::f64::consts::TAU * self.radius
            / self.gear_ratio
    }

    /// Cable speed, cm/s, at a motor speed of `turns_per_s`.
    #[must_use]
    pub fn cable_speed(&self, turns_per_s: f64) -> f64 {
        turns_per_s * self.direction * core::f64::consts::TAU * self.radius / self.gear_ratio
    }

    /// Motor speed, turns/s, for a cable speed of `cable_speed` cm/s.
    #[must_use]
    pub fn motor_speed(&self, cable_speed: f64) -> f64 {
        self.direction * cable_speed * self.gear_ratio / (core::f64::consts::TAU * self.radius)
    }

    /// Checks the spool is physical.
    ///
    /// # Errors
    /// [`RigError::Config`] for a non-positive radius or gear ratio, a direction other than ±1,
    /// or a non-finite zero.
    pub fn validate(&self) -> Result<(), RigError> {
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(RigError::Config(format!(
                "spool radius {} cm must be positive",
                self.radius
            )));
        }
        if !(self.gear_ratio.is_finite() && self.gear_ratio > 0.0) {
            return Err(RigError::Config(format!(
                "gear ratio {} must be positive",
                self.gear_ratio
            )));
        }
        if self.direction != 1.0 && self.direction != -1.0 {
            return Err(RigError::Config(format!(
                "spool direction {} must be +1 or -1",
                self.direction
            )));
        }
        if !self.zero.is_finite() {
            return Err(RigError::Config("spool zero must be finite".into()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spool_round_trips_and_matches_the_plant_speed() {
        let s = Spool {
            direction: -1.0,
            zero: 3.25,
            ..Spool::default()
        };
        for cable in [-2.0, 0.0, 0.7, 5.0] {
            assert!((s.cable(s.turns(cable)) - cable).abs() < 1e-12);
        }
        // 200 rpm at the output is 1200 rpm at the motor through 6:1; onto a 1 cm spool that
        // is the `lab` plant's 20.94 cm/s (`PlantConfig::lab().servo.cable_speed_limit()`).
        let d = Spool::default();
        assert!((d.cable_speed(1200.0 / 60.0) - 20.944).abs() < 1e-3);
        assert!(
            (d.cable_speed(1200.0 / 60.0)
                - cdcr_core::plant::PlantConfig::lab()
                    .servo
                    .cable_speed_limit())
            .abs()
                < 1e-9
        );
        assert!((s.cable_speed(s.motor_speed(2.5)) - 2.5).abs() < 1e-12);
        assert!(Spool { radius: 0.0, ..d }.validate().is_err());
        assert!(
            Spool {
                direction: 0.5,
                ..d
            }
            .validate()
            .is_err()
        );
    }
}
