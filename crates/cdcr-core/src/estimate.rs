//! State estimators: how the controller's side turns the rig's sensors into the state
//! `s = [x, y, z, θ, α]` (cm, rad) that the MPC needs.
//!
//! Two sensors reach the host (see [`crate::plant`]): the IMU on the end disk (an Xsens MTi-630:
//! orientation and free acceleration, see [`ImuSample`]) and the servos' encoders (the spool
//! positions as cable length changes, cm). Three estimators:
//!
//! | estimator | θ, α | position | |
//! |---|---|---|---|
//! | [`EstimatorConfig::Exact`] | true | true | the `ideal` preset |
//! | [`Ekf`] | IMU orientation, eqs 9–10 | double integration of the acceleration, zero-velocity updates | the paper's |
//! | [`Fusion`] | IMU orientation fused with the encoders (eqs 3–4), a Kalman filter | forward kinematics (eq 6) | ours |
//!
//! Both filters work on the *bending vector* `β = θ·(cos α, sin α)` (rad), which, unlike
//! `(θ, α)`, is smooth through the straight pose; `α` is read from `β` by [`PlaneAngle`], which
//! follows the commanded `α̇` where `θ` is too small for `α` to be observable.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, SVector, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::cost::check_range;
use crate::error::CoreError;
use crate::kinematics::{
    JointState, RobotGeometry, ShapeTerms, joint_from_cable_lengths, joint_from_orientation,
    tip_position, wrap_angle,
};
use crate::model::STATE_DIM;

/// Which estimator the plant's [`measurement`](crate::plant::Plant::measurement) reports, with
/// its settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EstimatorConfig {
    /// The true state, as if measured perfectly (the `ideal` preset).
    Exact,
    /// The paper's extended Kalman filter: position from the accelerometer with zero-velocity
    /// updates, `θ`, `α` from the IMU orientation.
    Ekf(EkfSettings),
    /// Orientation–encoder fusion: `θ`, `α` from a Kalman filter over the IMU orientation and
    /// the encoders, position by forward kinematics.
    Fusion(FusionSettings),
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig::Fusion(FusionSettings::default())
    }
}

impl EstimatorConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        match self {
            EstimatorConfig::Exact => Ok(()),
            EstimatorConfig::Ekf(s) => s.validate(),
            EstimatorConfig::Fusion(s) => s.validate(),
        }
    }

    /// The estimator's short name (`"exact"`, `"ekf"`, `"fusion"`).
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            EstimatorConfig::Exact => "exact",
            EstimatorConfig::Ekf(_) => "ekf",
            EstimatorConfig::Fusion(_) => "fusion",
        }
    }
}

/// Settings of the [`Ekf`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfSettings {
    /// The servos count as still (a zero-velocity update is applied) when every encoder moved
    /// slower than this between two IMU samples, cm/s. Typical 0.05 (about eight steps of the
    /// lab encoder per 10 ms sample).
    pub zupt_speed: f64,
    /// Standard deviation of the zero-velocity pseudo-measurement, cm/s per axis: how still the
    /// tip is when the servos are (the backbone's slow drift). Typical 0.2.
    pub zupt_noise: f64,
    /// Random walk of the accelerometer bias the filter allows, cm/s² per √s. Typical 0.01.
    pub bias_walk: f64,
    /// How fast the true `α` may leave the commanded one, rad/√s (see [`PlaneAngle`]; the
    /// reading's noise is the IMU's orientation noise). Typical 0.5.
    pub plane_rate_noise: f64,
}

impl Default for EkfSettings {
    fn default() -> Self {
        Self {
            zupt_speed: 0.05,
            zupt_noise: 0.2,
            bias_walk: 0.01,
            plane_rate_noise: 0.5,
        }
    }
}

impl EkfSettings {
    /// Checks every setting is finite and in a sane range.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_range("zupt_speed", self.zupt_speed, 0.0, 100.0)?;
        check_range("zupt_noise", self.zupt_noise, 1e-6, 100.0)?;
        check_range("bias_walk", self.bias_walk, 0.0, 100.0)?;
        check_range("plane_rate_noise", self.plane_rate_noise, 0.0, 100.0)
    }
}

/// Settings of the [`Fusion`] filter. Its model: the true bending vector is
/// `β = (1 + κ)·β_enc + o`, with `β_enc` the encoders' bending vector by eqs 3–4 with the
/// nominal geometry, `κ` a scale error common to both axes (a wrong routing radius) and `o` an
/// offset per axis (backlash, slack, cable stretch, drift).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionSettings {
    /// Prior standard deviation of the scale error `κ`, dimensionless. Typical 0.05 (5 %).
    pub scale_prior: f64,
    /// Random walk of `κ`, per √s. Typical 0.001.
    pub scale_walk: f64,
    /// Prior standard deviation of each offset, rad. Typical 0.03 (the backlash over the
    /// routing radius).
    pub offset_prior: f64,
    /// Offset change allowed per unit of encoder motion on the same axis, dimensionless: how
    /// much of a motion the play can swallow when the cables reverse. Typical 0.3.
    pub offset_per_motion: f64,
    /// Random walk of each offset, rad per √s: the drift the encoders cannot see. Typical 0.01.
    pub offset_walk: f64,
    /// Error of the fused bending vector across the bending plane, rad: the noise of the
    /// reading of `α` (see [`PlaneAngle`]). Typical 0.005.
    pub plane_noise: f64,
    /// How fast the true `α` may leave the commanded one, rad/√s. Typical 0.5.
    pub plane_rate_noise: f64,
    /// Innovation gate, in standard deviations: an IMU sample further than this from the
    /// prediction is rejected as an outlier (a robot folded past θ = π reads as less bent).
    /// Typical 5.
    pub gate: f64,
}

impl Default for FusionSettings {
    fn default() -> Self {
        Self {
            scale_prior: 0.05,
            scale_walk: 0.001,
            offset_prior: 0.03,
            offset_per_motion: 0.3,
            offset_walk: 0.01,
            plane_noise: 0.005,
            plane_rate_noise: 0.5,
            gate: 5.0,
        }
    }
}

impl FusionSettings {
    /// Checks every setting is finite and in a sane range.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_range("scale_prior", self.scale_prior, 0.0, 1.0)?;
        check_range("scale_walk", self.scale_walk, 0.0, 1.0)?;
        check_range("offset_prior", self.offset_prior, 0.0, 1.0)?;
        check_range("offset_per_motion", self.offset_per_motion, 0.0, 10.0)?;
        check_range("offset_walk", self.offset_walk, 0.0, 1.0)?;
        check_range("plane_noise", self.plane_noise, 0.0, 1.0)?;
        check_range("plane_rate_noise", self.plane_rate_noise, 0.0, 100.0)?;
        check_range("gate", self.gate, 1.0, 1e3)
    }
}

/// One IMU sample as the host receives it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// Time since the previous sample, s.
    pub interval: f64,
    /// Measured orientation of the end disk in the base frame (eq 5, perturbed).
    pub orientation: Matrix3<f64>,
    /// Measured free acceleration (gravity removed) in the sensor frame, i.e. the end disk's
    /// axes, cm/s²: the mean over `interval`.
    pub acceleration: Vector3<f64>,
}

/// What the filters assume of the sensors: the datasheet figures a filter is tuned with (the
/// plant passes its own IMU configuration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorModel {
    /// Standard deviation of the orientation error about each body axis, rad.
    pub orientation_noise: f64,
    /// Standard deviation of the accelerometer's white noise per sample, cm/s².
    pub acceleration_noise: f64,
    /// Standard deviation of the accelerometer's constant bias per axis, cm/s².
    pub acceleration_bias: f64,
}

/// A state estimator fed by the rig's sensors.
pub trait StateEstimator {
    /// The control `h = [θ̇, α̇]` (rad/s) applied from now on: the command a filter may dead-reckon
    /// with where its sensors say nothing.
    fn command(&mut self, control: [f64; 2]);
    /// One IMU sample at `time` (s) with the encoder reading (cm) taken at the same instant.
    fn observe(&mut self, time: f64, imu: &ImuSample, encoders: &[f64; 4]);
    /// A fresh encoder reading (cm) at `time` (s), at a control instant.
    fn read_encoders(&mut self, time: f64, encoders: &[f64; 4]);
    /// The estimated state `[x, y, z, θ, α]`, cm and rad, `α` unwrapped.
    fn estimate(&self) -> [f64; STATE_DIM];
}

/// The bending-plane angle `α` read from a bending vector `β` (rad) by a scalar Kalman filter.
///
/// At the straight pose `α` is not observable (every `α` is the same shape), and near it the
/// reading `atan2(β_y, β_x)` is mostly noise: its variance is `(σ_β/θ)²` for an error `σ_β`
/// of `β` across the bending plane. So `α` is predicted with the commanded `α̇` (the servos bend
/// the robot in the direction the host commands), its variance grows by `rate_noise²·Δt`, and
/// each reading corrects it with the gain `P/(P + (σ_β/θ)²)`, faded in linearly between
/// `θ = 2σ_β` and `4σ_β` (below, a reading of `θ` is mostly the sensor's own error, whose
/// direction is random). It starts at the straight start's convention `α = 0`, so the
/// controller sees no bending-plane error until the robot has bent enough for the sensors to
/// say where it bends. Bent, the gain is close to 1 and the reading is used almost as is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaneAngle {
    alpha: f64,
    variance: f64,
    rate: f64,
    time: f64,
    noise: f64,
    rate_noise: f64,
}

impl PlaneAngle {
    /// Starts at `α = 0`, known, at rest, at time 0; `noise` is `σ_β` (rad), `rate_noise`
    /// how fast the true `α` may leave the commanded one (rad/√s).
    #[must_use]
    pub fn new(noise: f64, rate_noise: f64) -> Self {
        Self {
            alpha: 0.0,
            variance: 0.0,
            rate: 0.0,
            time: 0.0,
            noise: noise.max(MIN_ORIENTATION_NOISE),
            rate_noise,
        }
    }

    /// The current estimate of `α`, rad, unwrapped.
    #[must_use]
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The variance of the estimate, rad².
    #[must_use]
    pub fn variance(&self) -> f64 {
        self.variance
    }

    /// Sets the commanded `α̇`, rad/s.
    pub fn set_rate(&mut self, rate: f64) {
        self.rate = rate;
    }

    /// Updates with the bending vector `beta` (rad) observed at `time` (s) and returns `α`.
    pub fn update(&mut self, time: f64, beta: [f64; 2]) -> f64 {
        let dt = (time - self.time).max(0.0);
        self.time = time;
        self.alpha += self.rate * dt;
        self.variance += self.rate_noise * self.rate_noise * dt;
        let bent2 = beta[0] * beta[0] + beta[1] * beta[1];
        let fade = ((bent2.sqrt() - 2.0 * self.noise) / (2.0 * self.noise)).clamp(0.0, 1.0);
        if fade > 0.0 && self.variance > 0.0 {
            let reading = self.noise * self.noise / bent2;
            let gain = fade * self.variance / (self.variance + reading);
            self.alpha += gain * wrap_angle(libm::atan2(beta[1], beta[0]) - self.alpha);
            self.variance *= 1.0 - gain;
        }
        self.alpha
    }
}

/// The bending vector `β = θ·(cos α, sin α)` of a joint state, rad.
#[must_use]
pub fn bending_vector(joint: JointState) -> [f64; 2] {
    [
        joint.theta * libm::cos(joint.alpha),
        joint.theta * libm::sin(joint.alpha),
    ]
}

/// The bending vector of the end disk's measured orientation (eqs 9–10), rad.
fn imu_bending(orientation: &Matrix3<f64>) -> [f64; 2] {
    bending_vector(joint_from_orientation(orientation))
}

/// The paper's extended Kalman filter ("Experiment results"): the MTi-630's acceleration,
/// rotated to the base frame by its orientation, is integrated twice for the tip's position and
/// velocity; a zero-velocity update is applied whenever the servos are still, which also pins
/// the accelerometer's bias (the paper's "zero-shift"). `θ` and `α` are read from the IMU's
/// orientation by eqs 9–10.
///
/// State `[p (3), v (3), b (3)]`: position and velocity in the base frame (cm, cm/s), bias in
/// the sensor frame (cm/s²). With the orientation taken from the IMU, the model
/// `p ← p + v·Δt + ½·R̂(a − b)·Δt²`, `v ← v + R̂(a − b)·Δt` is linear in the state, so the
/// extended filter's Jacobians are exact; between zero-velocity updates nothing corrects the
/// position, which drifts, as the paper's does.
#[derive(Clone, Debug)]
pub struct Ekf {
    settings: EkfSettings,
    sensors: SensorModel,
    nominal: RobotGeometry,
    x: SVector<f64, 9>,
    p: SMatrix<f64, 9, 9>,
    plane: PlaneAngle,
    theta: f64,
    previous_encoders: Option<[f64; 4]>,
    zero_velocity_updates: u32,
}

impl Ekf {
    /// A filter for a robot of `nominal` geometry that starts straight and still: position
    /// `(0, 0, l)` and velocity known exactly, bias unknown with the sensor model's spread.
    #[must_use]
    pub fn new(settings: EkfSettings, sensors: SensorModel, nominal: RobotGeometry) -> Self {
        let mut x = SVector::<f64, 9>::zeros();
        x[2] = nominal.length;
        let mut p = SMatrix::<f64, 9, 9>::zeros();
        let bias_var = sensors.acceleration_bias * sensors.acceleration_bias;
        for i in 6..9 {
            p[(i, i)] = bias_var;
        }
        Self {
            settings,
            sensors,
            nominal,
            x,
            p,
            plane: PlaneAngle::new(sensors.orientation_noise, settings.plane_rate_noise),
            theta: 0.0,
            previous_encoders: None,
            zero_velocity_updates: 0,
        }
    }

    /// The estimated accelerometer bias in the sensor frame, cm/s².
    #[must_use]
    pub fn bias(&self) -> Vector3<f64> {
        Vector3::new(self.x[6], self.x[7], self.x[8])
    }

    /// The estimated tip velocity in the base frame, cm/s.
    #[must_use]
    pub fn velocity(&self) -> Vector3<f64> {
        Vector3::new(self.x[3], self.x[4], self.x[5])
    }

    /// How many zero-velocity updates the filter has applied.
    #[must_use]
    pub fn zero_velocity_updates(&self) -> u32 {
        self.zero_velocity_updates
    }

    /// The nominal geometry the filter was built for.
    #[must_use]
    pub fn nominal(&self) -> &RobotGeometry {
        &self.nominal
    }

    fn predict(&mut self, dt: f64, rotation: &Matrix3<f64>, measured: &Vector3<f64>) {
        let bias = self.bias();
        let accel = rotation * (measured - bias);
        let half = 0.5 * dt * dt;
        for i in 0..3 {
            self.x[i] += self.x[3 + i] * dt + half * accel[i];
            self.x[3 + i] += accel[i] * dt;
        }
        // F = [[I, dt·I, −½dt²·R̂], [0, I, −dt·R̂], [0, 0, I]].
        let mut f = SMatrix::<f64, 9, 9>::identity();
        for i in 0..3 {
            f[(i, 3 + i)] = dt;
            for j in 0..3 {
                f[(i, 6 + j)] = -half * rotation[(i, j)];
                f[(3 + i, 6 + j)] = -dt * rotation[(i, j)];
            }
        }
        self.p = f * self.p * f.transpose();
        // White accelerometer noise enters through G = [½dt²·R̂; dt·R̂; 0]; R̂R̂ᵀ = I. The
        // orientation error also rotates the true acceleration: σ_R·|a| more.
        let tilt = self.sensors.orientation_noise * accel.norm();
        let q = self.sensors.acceleration_noise * self.sensors.acceleration_noise + tilt * tilt;
        let walk = self.settings.bias_walk * self.settings.bias_walk * dt;
        for i in 0..3 {
            self.p[(i, i)] += half * half * q;
            self.p[(i, 3 + i)] += half * dt * q;
            self.p[(3 + i, i)] += half * dt * q;
            self.p[(3 + i, 3 + i)] += dt * dt * q;
            self.p[(6 + i, 6 + i)] += walk;
        }
    }

    /// The zero-velocity update: `v = 0` measured with `zupt_noise`.
    fn zero_velocity_update(&mut self) {
        let noise = self.settings.zupt_noise * self.settings.zupt_noise;
        // H = [0 I 0]: S = P_vv + R, K = P[:, v]·S⁻¹.
        let mut s = Matrix3::<f64>::zeros();
        for i in 0..3 {
            for j in 0..3 {
                s[(i, j)] = self.p[(3 + i, 3 + j)];
            }
            s[(i, i)] += noise;
        }
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let mut ph = SMatrix::<f64, 9, 3>::zeros();
        for r in 0..9 {
            for c in 0..3 {
                ph[(r, c)] = self.p[(r, 3 + c)];
            }
        }
        let k = ph * s_inv;
        let innovation = -self.velocity();
        self.x += k * innovation;
        // Joseph form: P ← (I − KH)·P·(I − KH)ᵀ + K·R·Kᵀ, symmetric and positive.
        let mut ikh = SMatrix::<f64, 9, 9>::identity();
        for r in 0..9 {
            for c in 0..3 {
                ikh[(r, 3 + c)] -= k[(r, c)];
            }
        }
        self.p = ikh * self.p * ikh.transpose() + k * k.transpose() * noise;
        self.zero_velocity_updates += 1;
    }
}

impl StateEstimator for Ekf {
    fn command(&mut self, control: [f64; 2]) {
        self.plane.set_rate(control[1]);
    }

    fn observe(&mut self, time: f64, imu: &ImuSample, encoders: &[f64; 4]) {
        if imu.interval > 0.0 {
            self.predict(imu.interval, &imu.orientation, &imu.acceleration);
            if let Some(previous) = self.previous_encoders {
                let still = encoders.iter().zip(&previous).all(|(now, before)| {
                    (now - before).abs() <= self.settings.zupt_speed * imu.interval
                });
                if still {
                    self.zero_velocity_update();
                }
            }
        }
        self.previous_encoders = Some(*encoders);
        let beta = imu_bending(&imu.orientation);
        self.theta = crate::kinematics::hypot(beta[0], beta[1]);
        self.plane.update(time, beta);
    }

    fn read_encoders(&mut self, _time: f64, _encoders: &[f64; 4]) {}

    fn estimate(&self) -> [f64; STATE_DIM] {
        [
            self.x[0],
            self.x[1],
            self.x[2],
            self.theta,
            self.plane.alpha(),
        ]
    }
}

/// Orientation–encoder fusion, what a robotics engineer would build: the encoders are precise
/// and fast but see the cables, not the shape (a wrong routing radius scales them, backlash and
/// slack offset them); the IMU sees the shape but is noisy. A linear Kalman filter estimates the
/// scale and the offsets that map one onto the other, `β = (1 + κ)·β_enc + o`, with state
/// `[o_x, o_y, κ]`:
///
/// - between IMU samples the offsets may wander by `offset_walk·√Δt` plus `offset_per_motion`
///   times the encoder motion on their axis (the play swallows part of a reversal), and `κ` by
///   `scale_walk·√Δt`;
/// - each IMU sample measures `β_imu − β_enc = o + κ·β_enc` with the orientation noise mapped
///   to the bending vector: `σ` along `β` (the `θ` direction) and `σ·θ/sin θ` across it.
///
/// The estimate at a control instant uses that instant's encoder reading, so the encoders' speed
/// carries the estimate between IMU samples. Position: forward kinematics with the nominal
/// length (eq 6); a wrong length is not observable from orientation and stays as a bias.
#[derive(Clone, Debug)]
pub struct Fusion {
    settings: FusionSettings,
    nominal: RobotGeometry,
    orientation_noise: f64,
    x: Vector3<f64>,
    p: Matrix3<f64>,
    encoder_beta: [f64; 2],
    time: f64,
    plane: PlaneAngle,
    beta: [f64; 2],
    rejected: u32,
}

/// The filter's floor on the orientation noise, rad: keeps the update well-posed for a perfect
/// IMU.
const MIN_ORIENTATION_NOISE: f64 = 1e-5;

/// Caps `θ/sin θ` near a fully folded robot, where the IMU's `α` is meaningless anyway.
const MAX_ACROSS_GAIN: f64 = 20.0;

impl Fusion {
    /// A filter for a robot of `nominal` geometry, straight at time 0.
    #[must_use]
    pub fn new(settings: FusionSettings, sensors: SensorModel, nominal: RobotGeometry) -> Self {
        let o = settings.offset_prior * settings.offset_prior;
        let k = settings.scale_prior * settings.scale_prior;
        Self {
            settings,
            nominal,
            orientation_noise: sensors.orientation_noise.max(MIN_ORIENTATION_NOISE),
            x: Vector3::zeros(),
            p: Matrix3::from_diagonal(&Vector3::new(o, o, k)),
            encoder_beta: [0.0; 2],
            time: 0.0,
            plane: PlaneAngle::new(settings.plane_noise, settings.plane_rate_noise),
            beta: [0.0; 2],
            rejected: 0,
        }
    }

    /// The estimated scale error `κ` (true over nominal bending per encoder bending, minus 1).
    #[must_use]
    pub fn scale_error(&self) -> f64 {
        self.x[2]
    }

    /// The estimated offsets `o`, rad.
    #[must_use]
    pub fn offsets(&self) -> [f64; 2] {
        [self.x[0], self.x[1]]
    }

    fn encoder_bending(&self, encoders: &[f64; 4]) -> [f64; 2] {
        // Eqs 3–4 with the nominal geometry, as a vector.
        bending_vector(joint_from_cable_lengths(&self.nominal, *encoders))
    }

    /// How many IMU samples the gate rejected.
    #[must_use]
    pub fn rejected_samples(&self) -> u32 {
        self.rejected
    }

    fn refresh(&mut self) {
        let scale = 1.0 + self.x[2];
        self.beta = [
            scale * self.encoder_beta[0] + self.x[0],
            scale * self.encoder_beta[1] + self.x[1],
        ];
    }
}

impl StateEstimator for Fusion {
    fn command(&mut self, control: [f64; 2]) {
        self.plane.set_rate(control[1]);
    }

    fn observe(&mut self, time: f64, imu: &ImuSample, encoders: &[f64; 4]) {
        let e = self.encoder_bending(encoders);
        let dt = (time - self.time).max(0.0);
        self.time = time;
        let s = &self.settings;
        let walk = s.offset_walk * s.offset_walk * dt;
        for axis in 0..2 {
            let motion = s.offset_per_motion * (e[axis] - self.encoder_beta[axis]);
            self.p[(axis, axis)] += walk + motion * motion;
        }
        self.p[(2, 2)] += s.scale_walk * s.scale_walk * dt;
        self.encoder_beta = e;

        let measured = imu_bending(&imu.orientation);
        let theta = crate::kinematics::hypot(measured[0], measured[1]);
        // Measurement noise of β_imu: σ along β, σ·θ/sin θ across it (eq 5's z axis tilted by
        // the orientation error; α's error is the azimuth error of that axis over sin θ).
        let sigma = self.orientation_noise;
        let noise = if theta > 0.0 {
            let across = (1.0 / ShapeTerms::at(theta).h).min(MAX_ACROSS_GAIN);
            let (n0, n1) = (measured[0] / theta, measured[1] / theta);
            let along = Matrix2::new(n0 * n0, n0 * n1, n0 * n1, n1 * n1);
            let normal = Matrix2::new(n1 * n1, -n0 * n1, -n0 * n1, n0 * n0);
            (along + normal * (across * across)) * (sigma * sigma)
        } else {
            Matrix2::identity() * (sigma * sigma)
        };
        let h = Matrix2x3::new(1.0, 0.0, e[0], 0.0, 1.0, e[1]);
        let z = Vector2::new(measured[0] - e[0], measured[1] - e[1]);
        let innovation = z - h * self.x;
        let s_matrix = h * self.p * h.transpose() + noise;
        if let Some(s_inv) = s_matrix.try_inverse() {
            let distance2 = (innovation.transpose() * s_inv * innovation)[0];
            if distance2 <= self.settings.gate * self.settings.gate {
                let k = self.p * h.transpose() * s_inv;
                self.x += k * innovation;
                let ikh = Matrix3::identity() - k * h;
                self.p = ikh * self.p * ikh.transpose() + k * noise * k.transpose();
            } else {
                self.rejected += 1;
            }
        }
        self.refresh();
    }

    fn read_encoders(&mut self, time: f64, encoders: &[f64; 4]) {
        self.encoder_beta = self.encoder_bending(encoders);
        self.refresh();
        // α is read once per control instant, from the estimate the controller will see.
        self.plane.update(time, self.beta);
    }

    fn estimate(&self) -> [f64; STATE_DIM] {
        let theta = crate::kinematics::hypot(self.beta[0], self.beta[1]);
        let alpha = self.plane.alpha();
        let p = tip_position(&self.nominal, JointState::new(theta, alpha));
        [p.x, p.y, p.z, theta, alpha]
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::kinematics::{cable_length_changes, orientation};

    fn sensors() -> SensorModel {
        SensorModel {
            orientation_noise: 0.5_f64.to_radians(),
            acceleration_noise: 1.0,
            acceleration_bias: 2.0,
        }
    }

    #[test]
    fn plane_angle_follows_the_command_when_straight_and_the_reading_when_bent() {
        let mut plane = PlaneAngle::new(0.01, 0.5);
        plane.set_rate(1.0);
        // Straight or nearly: the command, whatever the noisy reading says.
        assert!((plane.update(0.5, [0.0, 0.0]) - 0.5).abs() < 1e-15);
        let alpha = plane.update(0.51, bending_vector(JointState::new(0.001, -2.0)));
        assert!((alpha - 0.51).abs() < 0.01, "{alpha}");
        // Bent: the reading, within a few samples.
        plane.set_rate(0.0);
        let bent = bending_vector(JointState::new(1.5, 2.0));
        let mut alpha = 0.0;
        for k in 0..5 {
            alpha = plane.update(0.52 + 0.01 * f64::from(k), bent);
        }
        assert!((alpha - 2.0).abs() < 1e-3, "{alpha}");
        // Unwrapped: a reading across ±π continues the angle.
        for k in 0..20 {
            alpha = plane.update(
                0.6 + 0.01 * f64::from(k),
                bending_vector(JointState::new(1.0, 3.2)),
            );
        }
        assert!((alpha - 3.2).abs() < 1e-6, "{alpha}");
    }

    #[test]
    fn ekf_learns_the_bias_at_rest_and_integrates_motion() {
        let g = RobotGeometry::default();
        let mut ekf = Ekf::new(EkfSettings::default(), sensors(), g);
        let bias = Vector3::new(1.5, -2.0, 0.7);
        let sample = ImuSample {
            interval: 0.01,
            orientation: Matrix3::identity(),
            acceleration: bias,
        };
        for k in 1..=200 {
            ekf.observe(f64::from(k) * 0.01, &sample, &[0.0; 4]);
        }
        assert!((ekf.bias() - bias).norm() < 0.01, "{}", ekf.bias());
        assert_eq!(ekf.zero_velocity_updates(), 199);
        let s = ekf.estimate();
        assert!((s[2] - g.length).abs() < 1e-3 && s[0].abs() < 1e-3);
        // A constant 10 cm/s² along x for 1 s, servos moving: x = 5 cm.
        let moving = ImuSample {
            acceleration: bias + Vector3::new(10.0, 0.0, 0.0),
            ..sample
        };
        for k in 1..=100 {
            let t = 2.0 + f64::from(k) * 0.01;
            let enc = [f64::from(k), 0.0, 0.0, 0.0];
            ekf.observe(t, &moving, &enc);
        }
        let s = ekf.estimate();
        assert!((s[0] - 5.0).abs() < 0.01, "x = {}", s[0]);
        assert!((ekf.velocity().x - 10.0).abs() < 0.01);
    }

    #[test]
    fn fusion_learns_a_scale_error() {
        // The true routing radius is 5 % larger than the nominal: the encoders overstate θ.
        let nominal = RobotGeometry::default();
        let truth = RobotGeometry {
            routing_radius: nominal.routing_radius * 1.05,
            ..nominal
        };
        let mut fusion = Fusion::new(FusionSettings::default(), sensors(), nominal);
        for k in 0..=600 {
            let t = f64::from(k) * 0.01;
            let joint =
                JointState::new(core::f64::consts::FRAC_PI_2 * (1.0 - libm::cos(t)) / 2.0, t);
            let enc = cable_length_changes(&truth, joint);
            let imu = ImuSample {
                interval: 0.01,
                orientation: orientation(joint),
                acceleration: Vector3::zeros(),
            };
            fusion.command([0.0, 1.0]);
            fusion.observe(t, &imu, &enc);
            fusion.read_encoders(t, &enc);
            if k > 300 {
                let s = fusion.estimate();
                assert!(
                    (s[3] - joint.theta).abs() < 2e-3,
                    "t = {t}: θ̂ {} vs {}",
                    s[3],
                    joint.theta
                );
                assert!(wrap_angle(s[4] - joint.alpha).abs() < 2e-3);
            }
        }
        // Encoders read θ·1.05: κ = 1/1.05 − 1.
        assert!(
            (fusion.scale_error() - (1.0 / 1.05 - 1.0)).abs() < 5e-3,
            "{}",
            fusion.scale_error()
        );
    }

    #[test]
    fn settings_validate_and_round_trip() {
        for config in [
            EstimatorConfig::Exact,
            EstimatorConfig::Ekf(EkfSettings::default()),
            EstimatorConfig::Fusion(FusionSettings::default()),
        ] {
            assert!(config.validate().is_ok());
            let json = serde_json::to_string(&config).unwrap();
            let back: EstimatorConfig = serde_json::from_str(&json).unwrap();
            assert_eq!(back, config, "{json}");
        }
        let partial: EstimatorConfig =
            serde_json::from_str(r#"{"kind": "ekf", "zupt_speed": 0.1}"#).unwrap();
        assert_eq!(
            partial,
            EstimatorConfig::Ekf(EkfSettings {
                zupt_speed: 0.1,
                ..EkfSettings::default()
            })
        );
        assert!(serde_json::from_str::<EstimatorConfig>(r#"{"kind": "ekf", "bogus": 1}"#).is_err());
        let bad = EstimatorConfig::Fusion(FusionSettings {
            offset_walk: f64::NAN,
            ..FusionSettings::default()
        });
        assert!(matches!(
            bad.validate(),
            Err(CoreError::InvalidParameter { path, .. }) if path == "offset_walk"
        ));
    }
}
