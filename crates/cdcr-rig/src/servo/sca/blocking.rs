//! [`ScaServo`]: the blocking adapter of [`ScaDrive`], one actuator on one bus, each call
//! waiting for its own outcome (for tests and hand checks; the rig runs the sans-IO driver).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::codec::{AlarmBits, Mode, Reply, Request, ScaCodec, ScaConfig};
use super::drive::{ScaDrive, ScaEvent, ScaOutcome};
use crate::bus::CanBus;
use crate::error::{FrameStats, RigError};
use crate::servo::{
    Actuator, OpId, ServoDriver, ServoOp, ServoReading, StopLevel, Time, run_blocking, take_waiting,
};

/// Frames one poll takes in at most.
const MAX_POLL_FRAMES: usize = 256;
/// Faults kept for the next [`Actuator::poll`] at most.
const MAX_FAULTS: usize = 32;
/// The longest one wait on the bus blocks before the driver's timers are looked at again.
const SLICE: Duration = Duration::from_millis(5);

/// One SCA actuator driven over a [`CanBus`], in position mode, through [`ScaDrive`].
///
/// Calls are blocking and bounded: each request waits at most its configured timeout for the
/// reply, so a silent actuator is a [`RigError::Timeout`], never a hang. The protocol has no
/// communication-loss watchdog in the drive, so the host must call [`poll`](Actuator::poll)
/// and stop the robot when it fails.
pub struct ScaServo<B: CanBus> {
    bus: B,
    drive: ScaDrive,
    epoch: Instant,
    faults: VecDeque<RigError>,
}

impl<B: CanBus> ScaServo<B> {
    /// A driver for the actuator `config.id` on `bus`. Nothing is sent until a call.
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration does not validate.
    pub fn new(bus: B, config: ScaConfig) -> Result<Self, RigError> {
        let mut drive = ScaDrive::new(config)?;
        drive.set_auto_ping(false);
        Ok(Self {
            bus,
            drive,
            epoch: Instant::now(),
            faults: VecDeque::new(),
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ScaConfig {
        self.drive.config()
    }

    /// The codec.
    #[must_use]
    pub fn codec(&self) -> &ScaCodec {
        self.drive.codec()
    }

    /// The last position target sent, motor turns.
    #[must_use]
    pub fn last_target(&self) -> Option<f64> {
        self.drive.last_target()
    }

    /// The last reading taken.
    #[must_use]
    pub fn last_reading(&self) -> Option<ServoReading> {
        self.drive.last_reading()
    }

    /// The sans-IO driver.
    #[must_use]
    pub fn driver(&self) -> &ScaDrive {
        &self.drive
    }

    /// Gives the bus back.
    pub fn into_bus(self) -> B {
        self.bus
    }

    fn now(&self) -> Time {
        self.epoch.elapsed()
    }

    fn wait(&mut self, id: OpId) -> Result<ScaOutcome, RigError> {
        let epoch = self.epoch;
        let faults = &mut self.faults;
        run_blocking(
            &mut self.bus,
            &mut self.drive,
            &move || epoch.elapsed(),
            SLICE,
            |drive| {
                while let Some(event) = drive.poll_sca_event() {
                    match event {
                        ScaEvent::Done { id: done, result } if done == id => return Some(result),
                        ScaEvent::Done { .. } => {}
                        ScaEvent::Fault(e) => {
                            if faults.len() < MAX_FAULTS {
                                faults.push_back(e);
                            }
                        }
                    }
                }
                None
            },
        )
    }

    fn op(&mut self, op: ServoOp) -> Result<ScaOutcome, RigError> {
        let id = self.drive.start(op, self.now());
        self.wait(id)
    }

    fn raw(&mut self, request: Request) -> Result<Reply, RigError> {
        let id = self.drive.start_raw(request, self.now());
        match self.wait(id)? {
            ScaOutcome::Raw(Some(reply)) => Ok(reply),
            other => Err(RigError::State {
                device: self.drive.name().to_owned(),
                what: format!("unexpected outcome {other:?} of {request:?}"),
            }),
        }
    }

    fn unexpected(&self, reply: Reply) -> RigError {
        RigError::State {
            device: self.drive.name().to_owned(),
            what: format!("unexpected reply {reply:?}"),
        }
    }

    /// Sends a heartbeat and waits for its answer.
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence; [`RigError::State`] if the actuator answers "not ready".
    pub fn heartbeat(&mut self) -> Result<(), RigError> {
        match self.raw(Request::Heartbeat)? {
            Reply::Heartbeat { online: true } => Ok(()),
            Reply::Heartbeat { online: false } => Err(RigError::State {
                device: self.drive.name().to_owned(),
                what: "heartbeat reports the actuator not ready".into(),
            }),
            other => Err(self.unexpected(other)),
        }
    }

    /// Reads the alarm word.
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_alarms(&mut self) -> Result<AlarmBits, RigError> {
        match self.raw(Request::ReadAlarms)? {
            Reply::Alarms(bits) => Ok(bits),
            other => Err(self.unexpected(other)),
        }
    }

    /// Reads whether the motor is powered (`2B`).
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_power(&mut self) -> Result<bool, RigError> {
        match self.raw(Request::ReadPower)? {
            Reply::Power { enabled } => Ok(enabled),
            other => Err(self.unexpected(other)),
        }
    }

    /// Reads the operating mode (`55`).
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_mode(&mut self) -> Result<Mode, RigError> {
        match self.raw(Request::ReadMode)? {
            Reply::Mode(mode) => Ok(mode),
            other => Err(self.unexpected(other)),
        }
    }

    /// Selects an operating mode (`07 m`).
    ///
    /// # Errors
    /// [`RigError::State`] if the actuator refuses it; a timeout or bus error.
    pub fn set_mode(&mut self, mode: Mode) -> Result<(), RigError> {
        self.raw(Request::SetMode(mode)).map(|_| ())
    }

    /// Reads the position, motor turns (`06`).
    ///
    /// # Errors
    /// [`RigError::Timeout`] on silence, or a bus error.
    pub fn read_position(&mut self) -> Result<f64, RigError> {
        match self.raw(Request::ReadPosition)? {
            Reply::Position(raw) => Ok(self.drive.config().scaling().position_from_raw(raw)),
            other => Err(self.unexpected(other)),
        }
    }
}

impl<B: CanBus> Actuator for ScaServo<B> {
    fn name(&self) -> &str {
        self.drive.name()
    }

    fn enable(&mut self) -> Result<(), RigError> {
        self.op(ServoOp::Enable).map(|_| ())
    }

    fn set_target(&mut self, turns: f64) -> Result<(), RigError> {
        self.op(ServoOp::Target(turns)).map(|_| ())
    }

    fn read(&mut self) -> Result<ServoReading, RigError> {
        match self.op(ServoOp::Read)? {
            ScaOutcome::Reading(r) => Ok(r),
            other => Err(RigError::State {
                device: self.drive.name().to_owned(),
                what: format!("unexpected outcome {other:?} of a read"),
            }),
        }
    }

    /// Every [`heartbeat_interval_ms`](ScaConfig::heartbeat_interval_ms): a heartbeat, and the
    /// alarm word if [`poll_alarms`](ScaConfig::poll_alarms). Between them, only takes in
    /// waiting frames.
    fn poll(&mut self) -> Result<(), RigError> {
        let epoch = self.epoch;
        take_waiting(
            &mut self.bus,
            &mut self.drive,
            &move || epoch.elapsed(),
            MAX_POLL_FRAMES,
        )?;
        if let Some(first) = self.faults.pop_front() {
            self.faults.clear();
            return Err(first);
        }
        if self.drive.ping_due(self.now()) {
            let id = self.drive.start_ping(self.now());
            self.wait(id)?;
        }
        Ok(())
    }

    /// Holds the present position: reads it and sets it as the target (the protocol has no
    /// stop short of power off, [`disable`](Actuator::disable)).
    fn stop(&mut self) -> Result<(), RigError> {
        if !self.drive.is_enabled() {
            return Ok(());
        }
        let reading = self.read()?;
        self.set_target(reading.position)
    }

    fn disable(&mut self) -> Result<(), RigError> {
        self.op(ServoOp::Stop(StopLevel::Disable)).map(|_| ())
    }

    /// Clears the alarms (`FE`) and reads them back: an alarm whose cause persists is returned
    /// as [`RigError::Alarm`].
    fn clear_faults(&mut self) -> Result<(), RigError> {
        self.op(ServoOp::ClearFaults).map(|_| ())
    }

    fn stats(&self) -> FrameStats {
        self.drive.stats()
    }
}
