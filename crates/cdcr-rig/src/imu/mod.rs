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

/// How the sensor sits on the robot. In a configuration file (JSON) each rotation is a unit
/// quaternion `[w, x, y, z]`: `{"base_from_reference": [1, 0, 0, 0], "disk_from_sensor":
/// [1, 0, 0, 0]}` is the default.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "MountingQuaternions", into = "MountingQuaternions")]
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

/// [`ImuMounting`] as a file holds it: unit quaternions `[w, x, y, z]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MountingQuaternions {
    base_from_reference: [f64; 4],
    disk_from_sensor: [f64; 4],
}

/// How far from 1 a stored quaternion's norm may be (the file's rounding).
const QUATERNION_NORM_TOLERANCE: f64 = 1e-6;

fn unit_quaternion(name: &str, [w, x, y, z]: [f64; 4]) -> Result<UnitQuaternion<f64>, String> {
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(format!(
            "imu mounting {name} = [{w}, {x}, {y}, {z}] is not a unit quaternion [w, x, y, z] \
             (norm {norm})"
        ));
    }
    // Unit to rounding: kept as written, so that a file round-trips bit for bit.
    if (norm - 1.0).abs() <= 8.0 * f64::EPSILON {
        return Ok(UnitQuaternion::new_unchecked(q));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

impl TryFrom<MountingQuaternions> for ImuMounting {
    type Error = String;
    fn try_from(m: MountingQuaternions) -> Result<Self, String> {
        Ok(Self {
            base_from_reference: unit_quaternion("base_from_reference", m.base_from_reference)?,
            disk_from_sensor: unit_quaternion("disk_from_sensor", m.disk_from_sensor)?,
        })
    }
}

impl From<ImuMounting> for MountingQuaternions {
    fn from(m: ImuMounting) -> Self {
        let wxyz = |q: UnitQuaternion<f64>| [q.w, q.i, q.j, q.k];
        Self {
            base_from_reference: wxyz(m.base_from_reference),
            disk_from_sensor: wxyz(m.disk_from_sensor),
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
