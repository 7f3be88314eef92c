//! IMU drivers. [`mti`]: the Xsens MTi-600 series' CAN output.
//!
//! A driver assembles the sensor's messages into [`ImuReading`]s; [`ImuMounting`] turns a
//! reading into the core's [`ImuSample`] (end-disk orientation in the robot's base frame, free
//! acceleration in the disk's axes) for the estimators of [`cdcr_core::estimate`].

pub mod mti;

use std::time::Duration;

use cdcr_core::estimate::ImuSample;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::error::{FrameStats, RigError};

/// One complete IMU output: the fields the sensor is configured to send, in SI units.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ImuReading {
    /// The sensor's sample time, s (wraps as the sensor's counter does).
    pub sample_time: Option<f64>,
    /// The sensor's group (packet) counter.
    pub counter: Option<u16>,
    /// Orientation of the sensor in its reference frame, `[w, x, y, z]`, unit.
    pub quaternion: Option<[f64; 4]>,
    /// Acceleration including gravity in the sensor frame, m/s².
    pub acceleration: Option<[f64; 3]>,
    /// Acceleration with gravity removed, in the reference frame, m/s².
    pub free_acceleration: Option<[f64; 3]>,
    /// Angular rate in the sensor frame, rad/s.
    pub rate_of_turn: Option<[f64; 3]>,
    /// The sensor's status word.
    pub status: Option<u32>,
}

/// An IMU on the bus.
pub trait ImuDriver: Send {
    /// Takes in the waiting frames and returns the oldest complete reading not yet returned,
    /// or `None` when there is none: call it until `None` to get every sample in order (an
    /// estimator needs each one, not only the newest).
    ///
    /// # Errors
    /// A bus error; an error message from the sensor.
    fn poll(&mut self) -> Result<Option<ImuReading>, RigError>;

    /// The newest reading and how long ago it arrived.
    fn latest(&self) -> Option<(ImuReading, Duration)>;

    /// Fails if the newest reading is older than the driver's staleness limit (or there is
    /// none).
    ///
    /// # Errors
    /// [`RigError::StaleImu`].
    fn check_fresh(&self) -> Result<(), RigError>;

    /// Traffic counters.
    fn stats(&self) -> FrameStats;
}

/// How the sensor sits on the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuMounting {
    /// The sensor's reference frame expressed in the robot's base frame.
    pub base_from_reference: UnitQuaternion<f64>,
    /// The sensor's axes expressed in the end disk's frame.
    pub disk_from_sensor: UnitQuaternion<f64>,
}

impl Default for ImuMounting {
    /// The sensor aligned with the end disk, its reference frame aligned with the base (after
    /// an alignment reset at the straight pose).
    fn default() -> Self {
        Self {
            base_from_reference: UnitQuaternion::identity(),
            disk_from_sensor: UnitQuaternion::identity(),
        }
    }
}

impl ImuMounting {
    /// The core's sample from a reading that has an orientation and a free acceleration;
    /// `interval` is the time since the previous sample, s.
    #[must_use]
    pub fn sample(&self, reading: &ImuReading, interval: f64) -> Option<ImuSample> {
        let [w, x, y, z] = reading.quaternion?;
        let q = Quaternion::new(w, x, y, z);
        if q.norm().is_nan() || q.norm() < 0.5 {
            return None;
        }
        let reference_from_sensor = UnitQuaternion::from_quaternion(q);
        let base_from_disk =
            self.base_from_reference * reference_from_sensor * self.disk_from_sensor.inverse();
        let a = reading.free_acceleration?;
        let a_base = self.base_from_reference * Vector3::new(a[0], a[1], a[2]);
        let a_disk = base_from_disk.inverse() * a_base * 100.0;
        let orientation: Matrix3<f64> = base_from_disk.to_rotation_matrix().into_inner();
        Some(ImuSample {
            interval,
            orientation,
            acceleration: a_disk,
        })
    }
}
