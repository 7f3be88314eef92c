//! The IMU's tilt against gravity at the balanced pose, and the mounting correction it implies.
//!
//! At rest the accelerometer feels only the reaction to gravity: its mean reading `ā` (sensor
//! frame, the MTi's Acceleration message) points up. Turned into the end disk's frame by the
//! mounting in use, `g_d = disk_from_sensor · ā / |ā|`. At the straight pose the end disk's
//! frame is the base's, so `g_d` should be the base's up `ẑ_up`
//! ([`CommissionConfig::up`](super::CommissionConfig::up)); the tilt is the angle between them,
//!
//! ```text
//! tilt = acos(g_d · ẑ_up)
//! roll = atan2(g_y, g_z),  pitch = atan2(−g_x, √(g_y² + g_z²))     (g in a frame where up is z)
//! ```
//!
//! Only roll and pitch are observable: gravity says nothing about heading (a rotation about
//! the vertical), which needs a magnetometer or an alignment reset on the device. Where the
//! readings carry no acceleration, the orientation quaternion's vertical stands in
//! (`ā ∝ R⁻¹·ẑ`, `R` the sensor's orientation in its gravity-aligned reference frame).
//!
//! The mounting correction is the smallest rotation `C` that takes `g_d` onto `ẑ_up` (its axis
//! is horizontal: it changes roll and pitch, never heading): the new mounting's
//! `disk_from_sensor` is `C · disk_from_sensor`, with which the same reading shows no tilt.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::imu::{ImuMounting, ImuReading};

/// A tilt of the end disk from the base's vertical.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Tilt {
    /// The angle between the disk's up and the base's, deg.
    pub tilt_deg: f64,
    /// Rotation about the base's x axis, deg.
    pub roll_deg: f64,
    /// Rotation about the base's y axis, deg.
    pub pitch_deg: f64,
}

/// The upward direction a reading sees in the sensor's frame (unit), from its acceleration, or
/// its orientation where it has none.
#[must_use]
pub fn up_in_sensor(reading: &ImuReading) -> Option<Vector3<f64>> {
    if let Some([x, y, z]) = reading.acceleration {
        let a = Vector3::new(x, y, z);
        let norm = a.norm();
        if norm.is_finite() && norm > 1.0 {
            return Some(a / norm);
        }
    }
    let [w, x, y, z] = reading.quaternion?;
    let q = Quaternion::new(w, x, y, z);
    if !(q.norm().is_finite() && q.norm() > 0.5) {
        return None;
    }
    Some(UnitQuaternion::from_quaternion(q).inverse() * Vector3::z())
}

/// The rotation that takes `up` onto `+z` (a half turn about `x` for `up = −z`).
fn to_z(up: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(up, &Vector3::z()).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f64::consts::PI)
    })
}

/// The tilt of `measured` (the disk's up seen by the IMU, disk frame, unit) from `up` (the
/// base's, unit).
#[must_use]
pub fn tilt_between(measured: &Vector3<f64>, up: &Vector3<f64>) -> Tilt {
    let g = to_z(up) * measured;
    let cos = measured.dot(up).clamp(-1.0, 1.0);
    Tilt {
        tilt_deg: cos.acos().to_degrees(),
        roll_deg: g.y.atan2(g.z).to_degrees(),
        pitch_deg: (-g.x).atan2(g.y.hypot(g.z)).to_degrees(),
    }
}

/// The disk's up in the disk's frame, from the sensor's mean up (unit) through `mounting`.
#[must_use]
pub fn up_in_disk(mounting: &ImuMounting, up_sensor: &Vector3<f64>) -> Vector3<f64> {
    mounting.disk_from_sensor * up_sensor
}

/// `mounting` corrected so that the sensor's mean up `up_sensor` reads as the base's `up` at
/// the straight pose (see the [module documentation](self)); heading is left as it is.
#[must_use]
pub fn corrected_mounting(
    mounting: &ImuMounting,
    up_sensor: &Vector3<f64>,
    up: &Vector3<f64>,
) -> ImuMounting {
    let measured = up_in_disk(mounting, up_sensor);
    let correction =
        UnitQuaternion::rotation_between(&measured, up).unwrap_or_else(UnitQuaternion::identity);
    ImuMounting {
        disk_from_sensor: correction * mounting.disk_from_sensor,
        ..*mounting
    }
}

/// The mean of unit vectors, normalised (`None` for none, or for vectors that cancel).
#[must_use]
pub fn mean_direction(sum: &Vector3<f64>, count: usize) -> Option<Vector3<f64>> {
    if count == 0 {
        return None;
    }
    let norm = sum.norm();
    (norm.is_finite() && norm > 1e-9).then(|| sum / norm)
}

/// How to align the MTi's own reference frame (its heading too) on the device.
pub const ALIGNMENT_RESET_ADVICE: &str = "Heading is not observable from gravity: to align the \
    MTi's reference frame with the base (heading included), do an alignment reset on the \
    device with the robot at this commissioned straight pose: MT Manager's orientation reset \
    'Alignment reset' (Xbus ResetOrientation, MID 0xA4, code 0x0004 in measurement mode: \
    FA FF A4 02 00 04 57), stored in the device with code 0x0000 in config mode \
    (FA FF A4 02 00 00 5B). After a reset on the device the sensor's outputs are the disk's: \
    set imu_mounting back to the identity and commission again.";

#[cfg(test)]
mod tests {
    use super::*;

    fn reading_with(acceleration: Vector3<f64>) -> ImuReading {
        ImuReading {
            acceleration: Some([acceleration.x, acceleration.y, acceleration.z]),
            ..ImuReading::default()
        }
    }

    #[test]
    fn a_tilted_sensor_is_measured_and_corrected_in_roll_and_pitch_only() {
        let up = Vector3::z();
        // The sensor pitched 1.5° about y and rolled 0.5° about x on the disk.
        let mount =
            UnitQuaternion::from_euler_angles(0.5_f64.to_radians(), 1.5_f64.to_radians(), 0.3);
        let felt = mount.inverse() * Vector3::new(0.0, 0.0, 9.81);
        let up_sensor = up_in_sensor(&reading_with(felt)).unwrap();
        let mounting = ImuMounting::default();
        let tilt = tilt_between(&up_in_disk(&mounting, &up_sensor), &up);
        let expected = (0.5_f64.to_radians().cos() * 1.5_f64.to_radians().cos()).acos();
        assert!(
            (tilt.tilt_deg - expected.to_degrees()).abs() < 1e-9,
            "{tilt:?}"
        );
        let corrected = corrected_mounting(&mounting, &up_sensor, &up);
        let after = tilt_between(&up_in_disk(&corrected, &up_sensor), &up);
        assert!(after.tilt_deg < 1e-6, "{after:?}");
        // The correction's axis is horizontal: it turns no vertical vector about the vertical.
        let c = corrected.disk_from_sensor * mounting.disk_from_sensor.inverse();
        if let Some(axis) = c.axis() {
            assert!(axis.z.abs() < 1e-9, "{axis:?}");
        }
        assert_eq!(corrected.base_from_reference, mounting.base_from_reference);
    }

    #[test]
    fn roll_and_pitch_have_their_signs_and_a_hanging_base_works() {
        // Up leaning towards +y in the disk frame: a positive roll, atan2(g_y, g_z).
        let g = Vector3::new(0.0, 0.02, 1.0).normalize();
        let t = tilt_between(&g, &Vector3::z());
        assert!(t.roll_deg > 0.0 && t.pitch_deg.abs() < 1e-9, "{t:?}");
        let g = Vector3::new(0.02, 0.0, 1.0).normalize();
        let t = tilt_between(&g, &Vector3::z());
        assert!(t.pitch_deg < 0.0 && t.roll_deg.abs() < 1e-9, "{t:?}");
        // A robot hanging from its base: up is −z; straight reads no tilt.
        let t = tilt_between(&-Vector3::z(), &-Vector3::z());
        assert!(t.tilt_deg.abs() < 1e-9 && t.roll_deg.abs() < 1e-9, "{t:?}");
        // From the quaternion where the reading has no acceleration.
        let q = UnitQuaternion::from_euler_angles(0.02, 0.0, 0.0);
        let r = ImuReading {
            quaternion: Some([q.w, q.i, q.j, q.k]),
            ..ImuReading::default()
        };
        let t = tilt_between(&up_in_sensor(&r).unwrap(), &Vector3::z());
        assert!((t.tilt_deg - 0.02_f64.to_degrees()).abs() < 1e-9, "{t:?}");
        assert!(up_in_sensor(&ImuReading::default()).is_none());
        assert!(mean_direction(&Vector3::zeros(), 3).is_none());
    }
}
