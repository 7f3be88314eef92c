//! [`Cia402Servo`]: the blocking adapter of [`Cia402Drive`], one drive on one bus, each call
//! waiting for its own outcome (for tests and hand checks; the rig runs the sans-IO driver).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::codec::{Emergency, NmtCommand, NmtState, NodeId, ObjectAddress, SdoRequest, SdoValue};
use super::drive::{Cia402Drive, Cia402Event, Cia402Outcome};
use super::profile::{Cia402Config, DriveState, object, state_name};
use crate::bus::CanBus;
use crate::error::{FrameStats, RigError};
use crate::servo::{
    Actuator, OpId, ServoDriver, ServoOp, ServoReading, StopLevel, Time, run_blocking, take_waiting,
};

/// Frames one poll takes off the bus at most (the rest wait for the next).
const MAX_POLL_FRAMES: usize = 4096;
/// Spontaneous faults kept for the next [`Actuator::poll`] at most (the first ones are kept).
const MAX_FAULTS: usize = 32;
/// The longest one wait on the bus blocks before the driver's timers are looked at again.
const SLICE: Duration = Duration::from_millis(5);

/// A CiA 402 drive in profile position mode on `bus`, through [`Cia402Drive`]. Every call
/// returns within the driver's configured timeouts: a silent drive is a [`RigError::Timeout`],
/// never a hang. Heartbeats and EMCY frames that arrive while a call waits are kept for the
/// next [`Actuator::poll`].
pub struct Cia402Servo<B: CanBus> {
    bus: B,
    drive: Cia402Drive,
    epoch: Instant,
    faults: VecDeque<RigError>,
}

impl<B: CanBus> Cia402Servo<B> {
    /// A driver for the drive `config` describes on `bus`. Sends nothing until
    /// [`enable`](Actuator::enable).
    ///
    /// # Errors
    /// [`RigError::Config`] if the configuration is invalid.
    pub fn new(bus: B, config: Cia402Config) -> Result<Self, RigError> {
        Ok(Self {
            bus,
            drive: Cia402Drive::new(config)?,
            epoch: Instant::now(),
            faults: VecDeque::new(),
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &Cia402Config {
        self.drive.config()
    }

    /// The node id.
    #[must_use]
    pub fn node(&self) -> NodeId {
        self.drive.node()
    }

    /// The NMT state of the drive's latest heartbeat, if one came.
    #[must_use]
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.drive.nmt_state()
    }

    /// What the latest enable found that a user should know (see [`ServoDriver::notes`]).
    #[must_use]
    pub fn notes(&self) -> Vec<String> {
        crate::servo::ServoDriver::notes(&self.drive)
    }

    /// The latest emergency message from the drive (including "error reset" ones).
    #[must_use]
    pub fn last_emergency(&self) -> Option<Emergency> {
        self.drive.last_emergency()
    }

    /// The motor rated current in use, mA (configured or read from 0x6075 at enable).
    #[must_use]
    pub fn rated_current_ma(&self) -> Option<u32> {
        self.drive.rated_current_ma()
    }

    /// The sans-IO driver.
    #[must_use]
    pub fn driver(&self) -> &Cia402Drive {
        &self.drive
    }

    /// Gives the bus back.
    pub fn into_bus(self) -> B {
        self.bus
    }

    fn now(&self) -> Time {
        self.epoch.elapsed()
    }

    fn keep(faults: &mut VecDeque<RigError>, fault: RigError) {
        if faults.len() < MAX_FAULTS {
            faults.push_back(fault);
        }
    }

    /// Runs the bus until operation `id` is done.
    fn wait(&mut self, id: OpId) -> Result<Cia402Outcome, RigError> {
        let epoch = self.epoch;
        let faults = &mut self.faults;
        run_blocking(
            &mut self.bus,
            &mut self.drive,
            &move || epoch.elapsed(),
            SLICE,
            |drive| {
                while let Some(event) = drive.poll_cia402_event() {
                    match event {
                        Cia402Event::Done { id: done, result } if done == id => {
                            return Some(result);
                        }
                        Cia402Event::Done { .. } => {}
                        Cia402Event::Fault(e) => Self::keep(faults, e),
                    }
                }
                None
            },
        )
    }

    fn op(&mut self, op: ServoOp) -> Result<Cia402Outcome, RigError> {
        let id = self.drive.start(op, self.now());
        self.wait(id)
    }

    /// Sends NMT `command` to this node.
    ///
    /// # Errors
    /// A bus error.
    pub fn nmt(&mut self, command: NmtCommand) -> Result<(), RigError> {
        let id = self.drive.start_nmt(command, self.now());
        self.wait(id).map(|_| ())
    }

    /// Reads object `index.subindex` (expedited SDO upload).
    ///
    /// # Errors
    /// [`RigError::Timeout`] without a reply within the SDO timeout, [`RigError::SdoAbort`] if
    /// the drive aborts, a bus error.
    pub fn sdo_upload(&mut self, index: u16, subindex: u8) -> Result<SdoValue, RigError> {
        let id = self.drive.start_sdo(
            SdoRequest::upload(ObjectAddress::new(index, subindex)),
            self.now(),
        );
        match self.wait(id)? {
            Cia402Outcome::Value(v) => Ok(v),
            other => Err(RigError::State {
                device: self.drive.name().to_owned(),
                what: format!("unexpected outcome {other:?} of an SDO upload"),
            }),
        }
    }

    /// Writes `value` to object `index.subindex` (expedited SDO download).
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload).
    pub fn sdo_download(
        &mut self,
        index: u16,
        subindex: u8,
        value: SdoValue,
    ) -> Result<(), RigError> {
        let id = self.drive.start_sdo(
            SdoRequest::download(ObjectAddress::new(index, subindex), value),
            self.now(),
        );
        self.wait(id).map(|_| ())
    }

    /// Reads the statusword 0x6041.
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload); [`RigError::State`] for a reply of the wrong width.
    pub fn statusword(&mut self) -> Result<u16, RigError> {
        let value = self.sdo_upload(object::STATUSWORD, 0)?;
        value.to_u16().ok_or_else(|| {
            self.drive.count_malformed_reply();
            RigError::State {
                device: self.drive.name().to_owned(),
                what: format!(
                    "SDO {:#06x}.0 replied with {} bytes, expected 2",
                    object::STATUSWORD,
                    value.size().unwrap_or(4)
                ),
            }
        })
    }

    /// Reads the statusword and decodes the drive state.
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload); [`RigError::State`] for an undefined statusword.
    pub fn drive_state(&mut self) -> Result<DriveState, RigError> {
        let sw = self.statusword()?;
        DriveState::from_statusword(sw).ok_or_else(|| RigError::State {
            device: self.drive.name().to_owned(),
            what: state_name(sw),
        })
    }

    /// Writes the controlword 0x6040.
    ///
    /// # Errors
    /// As [`sdo_upload`](Self::sdo_upload).
    pub fn write_controlword(&mut self, cw: u16) -> Result<(), RigError> {
        self.sdo_download(object::CONTROLWORD, 0, SdoValue::from_u16(cw))
    }
}

impl<B: CanBus> Actuator for Cia402Servo<B> {
    fn name(&self) -> &str {
        self.drive.name()
    }

    fn enable(&mut self) -> Result<(), RigError> {
        // What happened before this enable is over with it; an emergency that the enable's
        // fault reset cleared is a note of the drive's, not a fault (see `Cia402Drive`).
        self.faults.clear();
        self.op(ServoOp::Enable)?;
        match self.faults.pop_front() {
            Some(fault) => {
                self.faults.clear();
                Err(fault)
            }
            None => Ok(()),
        }
    }

    fn set_target(&mut self, turns: f64) -> Result<(), RigError> {
        self.op(ServoOp::Target(turns)).map(|_| ())
    }

    fn read(&mut self) -> Result<ServoReading, RigError> {
        match self.op(ServoOp::Read)? {
            Cia402Outcome::Reading(r) => Ok(r),
            other => Err(RigError::State {
                device: self.drive.name().to_owned(),
                what: format!("unexpected outcome {other:?} of a read"),
            }),
        }
    }

    fn poll(&mut self) -> Result<(), RigError> {
        let epoch = self.epoch;
        take_waiting(
            &mut self.bus,
            &mut self.drive,
            &move || epoch.elapsed(),
            MAX_POLL_FRAMES,
        )?;
        self.drive.handle_timeout(self.now());
        while let Some(frame) = self.drive.poll_transmit() {
            self.bus.send(&frame)?;
        }
        while let Some(event) = self.drive.poll_cia402_event() {
            if let Cia402Event::Fault(e) = event {
                Self::keep(&mut self.faults, e);
            }
        }
        if let Some(first) = self.faults.pop_front() {
            self.faults.clear();
            return Err(first);
        }
        match self.drive.heartbeat_overdue(self.now()) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn stop(&mut self) -> Result<(), RigError> {
        self.op(ServoOp::Stop(StopLevel::QuickStop)).map(|_| ())
    }

    fn disable(&mut self) -> Result<(), RigError> {
        self.op(ServoOp::Stop(StopLevel::Disable)).map(|_| ())
    }

    fn clear_faults(&mut self) -> Result<(), RigError> {
        self.op(ServoOp::ClearFaults)?;
        self.faults.clear();
        Ok(())
    }

    fn stats(&self) -> FrameStats {
        self.drive.stats()
    }
}
