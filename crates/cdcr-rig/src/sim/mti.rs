//! A simulated MTi-630 with CAN output ([`crate::imu::mti`]), fed by the core's IMU model.
//!
//! Each measurement given to [`SimImu::set_sample`] goes out at the next [`VirtualNode::tick`] as
//! one group, in this order: SampleTime, GroupCounter, StatusWord, Quaternion, Acceleration,
//! FreeAcceleration, RateOfTurn (so `group_end: rate_of_turn` lets the driver complete each
//! reading without waiting for the next group). With the identity mounting
//! ([`ImuMounting::default`](crate::imu::ImuMounting)), the sensor is the end disk and its
//! reference frame the base:
//! - Quaternion: the sample's orientation (end disk in base);
//! - FreeAcceleration: the sample's free acceleration (cm/s², disk axes) turned into the
//!   reference frame, in m/s²;
//! - Acceleration: what the accelerometer feels, free acceleration plus 9.81 m/s² upward
//!   (the reference frame's `z` is up, Xsens' ENU), in the sensor frame;
//! - RateOfTurn: the rotation from the previous sample's orientation to this one over the
//!   sample's interval, sensor frame (0 for the first sample);
//! - StatusWord: self-test ok and orientation valid (0x03); for an orientation that is not a
//!   rotation matrix (non-finite or out-of-range entries) 0x01, with a zero quaternion and zero
//!   vectors in the frame-dependent fields;
//! - SampleTime: the plant time in the configured unit, wrapping at 2³².
//!
//! The MTi takes no commands over CAN (it is configured over UART), so received frames are
//! ignored.
//!
//! A sensor mounted askew on the end disk ([`SimMti::mounted`]: its axes turned by
//! `disk_from_sensor`) reports the orientation of its own axes, `base_from_disk ·
//! disk_from_sensor`, and every sensor-frame field in them: what the IMU alignment check of
//! commissioning finds and corrects ([`crate::commission`]).

use cdcr_core::estimate::ImuSample;
use nalgebra::{Rotation3, UnitQuaternion, Vector3};

use crate::bus::VirtualNode;
use crate::frame::CanFrame;
use crate::imu::mti::{
    ACCELERATION_LSB, MtiCodec, MtiConfig, MtiMessage, RATE_LSB, STATUS_ORIENTATION_VALID,
    STATUS_SELF_TEST_OK, SampleTimeUnit, quaternion_to_raw, vector_to_raw,
};
use crate::sim::SimImu;

/// Standard gravity as the simulated accelerometer feels it, m/s².
pub const GRAVITY: f64 = 9.81;

/// A simulated MTi-630.
#[derive(Clone, Debug)]
pub struct SimMti {
    codec: MtiCodec,
    unit: SampleTimeUnit,
    pending: Option<(f64, ImuSample)>,
    previous: Option<UnitQuaternion<f64>>,
    errors: Vec<u8>,
    counter: u16,
    silent: bool,
    groups: u64,
    disk_from_sensor: UnitQuaternion<f64>,
}

impl SimMti {
    /// A sensor sending with `config`'s identifiers, byte order and sample-time unit. A
    /// configuration that does not validate falls back to the defaults, so that a bad
    /// configuration shows up in the driver, which refuses it.
    #[must_use]
    pub fn new(config: &MtiConfig) -> Self {
        Self {
            codec: MtiCodec::new(config).unwrap_or_default(),
            unit: config.sample_time_unit,
            pending: None,
            previous: None,
            errors: Vec::new(),
            counter: 0,
            silent: false,
            groups: 0,
            disk_from_sensor: UnitQuaternion::identity(),
        }
    }

    /// The same sensor mounted on the end disk with its axes turned by `disk_from_sensor`
    /// (the sensor's axes in the disk's frame).
    #[must_use]
    pub fn mounted(mut self, disk_from_sensor: UnitQuaternion<f64>) -> Self {
        self.disk_from_sensor = disk_from_sensor;
        self
    }

    /// Fault injection: an Error message with `code` goes out at the next tick, before any
    /// group (0x01: output buffer overflow).
    pub fn queue_error(&mut self, code: u8) {
        self.errors.push(code);
    }

    /// Groups sent so far.
    #[must_use]
    pub fn groups(&self) -> u64 {
        self.groups
    }

    /// The messages of one group.
    fn group(&mut self, time: f64, sample: &ImuSample) -> [MtiMessage; 7] {
        // Closed form, then renormalised: the core's orientations are orthonormal to rounding.
        // (nalgebra's iterative `Rotation3::from_matrix` can loop forever on non-finite input.)
        let raw = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            sample.orientation,
        ))
        .into_inner();
        let valid = sample
            .orientation
            .iter()
            .all(|v| v.is_finite() && v.abs() <= 1.0 + 1e-6)
            && raw.norm().is_finite()
            && raw.norm() > 0.5;
        let disk = if valid {
            UnitQuaternion::new_normalize(raw)
        } else {
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(0.0, 0.0, 0.0, 0.0))
        };
        // The sensor's own axes (the disk's, unless mounted askew).
        let mut q = if valid {
            disk * self.disk_from_sensor
        } else {
            disk
        };
        // One of the two quaternions of a rotation: the one with w ≥ 0.
        if q.w < 0.0 {
            q = UnitQuaternion::new_unchecked(-q.into_inner());
        }
        let free_disk = sample.acceleration / 100.0;
        let free_reference = disk * free_disk;
        let felt = q.inverse() * (free_reference + Vector3::new(0.0, 0.0, GRAVITY));
        let rate = match self.previous {
            Some(previous) if sample.interval > 0.0 => {
                (previous.inverse() * q).scaled_axis() / sample.interval
            }
            _ => Vector3::zeros(),
        };
        if valid {
            self.previous = Some(q);
        }
        let counts = (time / self.unit.seconds()).round();
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let sample_time = if counts.is_finite() {
            counts.rem_euclid(4_294_967_296.0) as u32
        } else {
            0
        };
        let counter = self.counter;
        self.counter = self.counter.wrapping_add(1);
        [
            MtiMessage::SampleTime(sample_time),
            MtiMessage::GroupCounter(counter),
            MtiMessage::StatusWord(if valid {
                STATUS_SELF_TEST_OK | STATUS_ORIENTATION_VALID
            } else {
                STATUS_SELF_TEST_OK
            }),
            MtiMessage::Quaternion(quaternion_to_raw([q.w, q.i, q.j, q.k])),
            MtiMessage::Acceleration(vector_to_raw(felt.into(), ACCELERATION_LSB)),
            MtiMessage::FreeAcceleration(vector_to_raw(free_reference.into(), ACCELERATION_LSB)),
            MtiMessage::RateOfTurn(vector_to_raw(rate.into(), RATE_LSB)),
        ]
    }
}

impl VirtualNode for SimMti {
    /// The MTi takes no commands over CAN.
    fn on_frame(&mut self, _frame: &CanFrame, _out: &mut Vec<CanFrame>) {}

    fn tick(&mut self, _now: f64, out: &mut Vec<CanFrame>) {
        if self.silent {
            self.pending = None;
            self.errors.clear();
            return;
        }
        for code in std::mem::take(&mut self.errors) {
            if let Ok(f) = self.codec.encode(&MtiMessage::Error(code)) {
                out.push(f);
            }
        }
        if let Some((time, sample)) = self.pending.take() {
            for message in self.group(time, &sample) {
                if let Ok(f) = self.codec.encode(&message) {
                    out.push(f);
                }
            }
            self.groups += 1;
        }
    }
}

impl SimImu for SimMti {
    fn set_sample(&mut self, time: f64, sample: &ImuSample) {
        self.pending = Some((time, *sample));
    }

    fn queue_error(&mut self, code: u8) {
        SimMti::queue_error(self, code);
    }

    fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }
}
