//! The simulated IMU on the end disk (an Xsens MTi-630, paper "Experiment results").
//!
//! - Orientation: the true orientation of eq 5 turned by a small error rotation about the
//!   sensor's own axes, `R̂ = R·Exp(δ)`, with each component of the rotation vector `δ` a
//!   first-order Gauss–Markov process of standard deviation `σ` and correlation time `τ`
//!   (white, independent at each sample, for `τ = 0`). The tilt of the end disk's `z` axis,
//!   which is what eqs 9–10 read, then errs by `σ` in each direction; the rotation about `z`
//!   does not affect it.
//! - Acceleration: the MTi's free acceleration (gravity removed), in the sensor frame:
//!   `Rᵀ·a + b + n`, with `a` the tip's mean acceleration over the sample interval (the change of
//!   the simulated tip velocity over it, as a strapdown velocity increment reports it), `b` a
//!   constant bias drawn from the seed (standard deviation per axis as configured) and `n`
//!   white noise. The orientation error is not coupled into it: the constant part of that
//!   leakage is lumped into `b` (see `docs/plant.md`).

use nalgebra::{Matrix3, Vector3};

use crate::estimate::ImuSample;

use super::config::ImuConfig;
use super::noise::GaussianNoise;

/// Noise streams of one seed (see [`super::noise::stream_seed`]).
const STREAM_BIAS: u64 = 1;
const STREAM_ORIENTATION: u64 = 2;
const STREAM_ACCELERATION: u64 = 3;

/// A seeded MTi-630 model.
#[derive(Clone, Debug)]
pub struct ImuModel {
    config: ImuConfig,
    bias: Vector3<f64>,
    error: Vector3<f64>,
    orientation_rng: GaussianNoise,
    acceleration_rng: GaussianNoise,
}

impl ImuModel {
    /// A sensor with its bias and its initial orientation error drawn from `seed`.
    #[must_use]
    pub fn new(config: &ImuConfig, seed: u64) -> Self {
        let mut bias_rng = GaussianNoise::new(seed, STREAM_BIAS);
        let mut orientation_rng = GaussianNoise::new(seed, STREAM_ORIENTATION);
        let b = config.acceleration_bias;
        let bias = Vector3::new(bias_rng.sample(b), bias_rng.sample(b), bias_rng.sample(b));
        let s = config.orientation_noise;
        // Start in the stationary distribution of the error process.
        let error = Vector3::new(
            orientation_rng.sample(s),
            orientation_rng.sample(s),
            orientation_rng.sample(s),
        );
        Self {
            config: *config,
            bias,
            error,
            orientation_rng,
            acceleration_rng: GaussianNoise::new(seed, STREAM_ACCELERATION),
        }
    }

    /// The accelerometer's constant bias in the sensor frame, cm/s² (hidden from the
    /// estimators; for analysis and tests).
    #[must_use]
    pub fn bias(&self) -> Vector3<f64> {
        self.bias
    }

    /// The current orientation error, a rotation vector in the sensor frame, rad.
    #[must_use]
    pub fn orientation_error(&self) -> Vector3<f64> {
        self.error
    }

    /// Samples the sensor after `interval` seconds, with the end disk's true orientation
    /// `rotation` and its true mean acceleration over the interval `acceleration` (base frame,
    /// cm/s²).
    pub fn sample(
        &mut self,
        interval: f64,
        rotation: &Matrix3<f64>,
        acceleration: &Vector3<f64>,
    ) -> ImuSample {
        let s = self.config.orientation_noise;
        if s > 0.0 {
            let tau = self.config.orientation_correlation_time;
            let phi = if tau > 0.0 {
                libm::exp(-interval / tau)
            } else {
                0.0
            };
            let fresh = s * (1.0 - phi * phi).sqrt();
            for i in 0..3 {
                self.error[i] = phi * self.error[i] + self.orientation_rng.sample(fresh);
            }
        }
        let n = self.config.acceleration_noise;
        let noise = Vector3::new(
            self.acceleration_rng.sample(n),
            self.acceleration_rng.sample(n),
            self.acceleration_rng.sample(n),
        );
        ImuSample {
            interval,
            orientation: rotation * exp_rotation(&self.error),
            acceleration: rotation.transpose() * acceleration + self.bias + noise,
        }
    }
}

/// The rotation matrix of a rotation vector (Rodrigues): `I + (sin φ/φ)·K + ((1 − cos φ)/φ²)·K²`
/// with `φ = |δ|`, `K = [δ]×`; series below 1e-4 rad.
#[must_use]
pub fn exp_rotation(delta: &Vector3<f64>) -> Matrix3<f64> {
    let angle2 = delta.norm_squared();
    let k = Matrix3::new(
        0.0, -delta.z, delta.y, delta.z, 0.0, -delta.x, -delta.y, delta.x, 0.0,
    );
    let (a, b) = if angle2 < 1e-8 {
        (1.0 - angle2 / 6.0, 0.5 - angle2 / 24.0)
    } else {
        let angle = angle2.sqrt();
        let half = libm::sin(0.5 * angle);
        (libm::sin(angle) / angle, 2.0 * half * half / angle2)
    };
    Matrix3::identity() + k * a + k * k * b
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::kinematics::{JointState, orientation};

    fn std_dev(values: &[f64]) -> f64 {
        #[allow(clippy::cast_precision_loss)]
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt()
    }

    #[test]
    fn rodrigues_is_a_rotation_by_the_angle() {
        for delta in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1e-6, -2e-6, 3e-7),
            Vector3::new(0.3, -0.2, 0.9),
        ] {
            let r = exp_rotation(&delta);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-14);
            assert!((r * delta - delta).norm() < 1e-14, "the axis is fixed");
            let angle = libm::acos(((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0));
            assert!((angle - delta.norm()).abs() < 1e-7);
        }
    }

    #[test]
    fn orientation_noise_has_the_configured_spread() {
        let sigma = 0.5_f64.to_radians();
        for tau in [0.0, 0.05] {
            let config = ImuConfig {
                orientation_correlation_time: tau,
                ..ImuConfig::lab()
            };
            let mut imu = ImuModel::new(&config, 21);
            let truth = orientation(JointState::new(1.2, 0.4));
            let (mut tilt_x, mut tilt_y) = (Vec::new(), Vec::new());
            for _ in 0..40_000 {
                let s = imu.sample(0.01, &truth, &Vector3::zeros());
                // The measured z axis in the true sensor frame: (δ_y, −δ_x, 1) to first order.
                let z = truth.transpose() * s.orientation.column(2);
                tilt_x.push(z.x);
                tilt_y.push(z.y);
            }
            for spread in [std_dev(&tilt_x), std_dev(&tilt_y)] {
                assert!(
                    (spread / sigma - 1.0).abs() < 0.05,
                    "τ = {tau}: tilt spread {spread} vs σ = {sigma}"
                );
            }
        }
    }

    #[test]
    fn accelerometer_bias_is_seeded_with_the_configured_spread() {
        let config = ImuConfig::lab();
        assert_eq!(
            ImuModel::new(&config, 3).bias(),
            ImuModel::new(&config, 3).bias()
        );
        assert_ne!(
            ImuModel::new(&config, 3).bias(),
            ImuModel::new(&config, 4).bias()
        );
        let biases: Vec<f64> = (0..3000)
            .flat_map(|seed| {
                let b = ImuModel::new(&config, seed).bias();
                [b.x, b.y, b.z]
            })
            .collect();
        let spread = std_dev(&biases);
        assert!(
            (spread / config.acceleration_bias - 1.0).abs() < 0.05,
            "{spread}"
        );
        // The bias and noise appear in the reading, in the sensor frame.
        let mut imu = ImuModel::new(&config, 5);
        let bias = imu.bias();
        let truth = orientation(JointState::new(0.7, -1.0));
        let a = Vector3::new(3.0, -4.0, 1.0);
        let n = 20_000;
        let mut mean = Vector3::zeros();
        for _ in 0..n {
            mean += imu.sample(0.01, &truth, &a).acceleration;
        }
        mean /= f64::from(n);
        let expect = truth.transpose() * a + bias;
        assert!((mean - expect).norm() < 0.05, "{mean} vs {expect}");
    }
}
