//! Servo drivers behind one trait, and the spool that turns cable length into motor turns.
//!
//! - [`sca`]: the INNFOS/Mintasca SCA protocol of the paper's QDD-NU80-6.
//! - [`cia402`]: any CiA 402 drive in profile position mode (CANopen NMT, SDO, heartbeat, EMCY).

pub mod cia402;
pub mod sca;

use crate::error::{FrameStats, RigError};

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
    /// Motor current, A (`None` if the protocol's read does not carry it).
    pub current: Option<f64>,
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
        // 200 rpm at the motor through 6:1 onto a 1 cm spool: the plant's 3.49 cm/s.
        let d = Spool::default();
        assert!((d.cable_speed(200.0 / 60.0) - 3.4907).abs() < 1e-4);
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
