//! The simulated rig, at cable level.
//!
//! The chain, once per substep (at most [`PlantConfig::substep`], 1 ms by default):
//!
//! 1. **Command.** At the start of each control period the host turns `h = [θ̇, α̇]` into cable
//!    speed commands by eq 29, with the *nominal* geometry and the *estimated* joint state
//!    `Θ̂` (all the controller's side knows). The servo targets integrate those speeds along
//!    the joint path `Θ̂ + τ·h` the command implies; since eq 29 is the time derivative of eq 2,
//!    the integral is exact: `target_i(τ) = target_i(0) + s·(Δl_i(Θ̂ + τ·h) − Δl_i(Θ̂))`, where
//!    `s ≤ 1` scales the period's increments so that no cable is asked to move faster than the
//!    servos can (`s = 1` unless the command exceeds the speed limit).
//! 2. **Servos** (position mode): each spool tracks its target with a first-order lag under a
//!    speed limit ([`servo_step`]).
//! 3. **Cables**: a play band per cable ([`play`]), then the antagonistic pairs 1–3 and 2–4,
//!    which can pull but not push ([`pair_shape`]), plus a slow drift: the shape's cable length
//!    changes `(Δl₁, Δl₂) = (u, v)`.
//! 4. **Shape**: joint space by eqs 3–4 with the *true* routing radius, tip by eq 6 with the
//!    *true* length.
//! 5. **Sensors**: the IMU ([`ImuModel`]) at its own rate, the encoders (the spool positions,
//!    quantised), both fed to the estimator, whose output is [`Plant::measurement`].

use nalgebra::Vector3;

use crate::error::CoreError;
use crate::estimate::{Ekf, EstimatorConfig, Fusion, ImuSample, StateEstimator};
use crate::kinematics::{
    JointState, RobotGeometry, cable_length_changes, orientation, tip_position, unwrap_angle,
};
use crate::model::STATE_DIM;

use super::Plant;
use super::actuation::{pair_shape, pair_slack, play, servo_step};
use super::config::{DisturbanceConfig, PlantConfig};
use super::imu::ImuModel;
use super::noise::GaussianNoise;

/// Most substeps one call to [`Plant::advance`] takes; a longer period gets longer substeps.
pub const MAX_SUBSTEPS: u32 = 100_000;

/// Noise stream of the drift (see [`super::noise::stream_seed`]).
const STREAM_DRIFT: u64 = 4;

/// Sinusoids per axis in the drift.
const DRIFT_TERMS: usize = 3;

/// The slow joint-space drift: per axis a sum of sinusoids, minus its value at `t = 0`.
#[derive(Clone, Debug, PartialEq)]
struct Drift {
    amplitude: [[f64; DRIFT_TERMS]; 2],
    omega: [[f64; DRIFT_TERMS]; 2],
    phase: [[f64; DRIFT_TERMS]; 2],
    origin: [f64; 2],
}

impl Drift {
    fn new(config: &DisturbanceConfig, seed: u64) -> Self {
        let mut drift = Self {
            amplitude: [[0.0; DRIFT_TERMS]; 2],
            omega: [[0.0; DRIFT_TERMS]; 2],
            phase: [[0.0; DRIFT_TERMS]; 2],
            origin: [0.0; 2],
        };
        if config.amplitude == 0.0 {
            return drift;
        }
        let mut rng = GaussianNoise::new(seed, STREAM_DRIFT);
        let top = core::f64::consts::TAU * config.bandwidth;
        for axis in 0..2 {
            let mut weights = [0.0; DRIFT_TERMS];
            for w in &mut weights {
                *w = rng.uniform(0.5, 1.0);
            }
            // Σ a_k²/2 = A²: the sum's standard deviation is the configured amplitude.
            let norm = (2.0 / weights.iter().map(|w| w * w).sum::<f64>()).sqrt();
            for k in 0..DRIFT_TERMS {
                drift.amplitude[axis][k] = config.amplitude * weights[k] * norm;
                drift.omega[axis][k] = rng.uniform(0.1 * top, top);
                drift.phase[axis][k] = rng.uniform(0.0, core::f64::consts::TAU);
                drift.origin[axis] += drift.amplitude[axis][k] * libm::sin(drift.phase[axis][k]);
            }
        }
        drift
    }

    fn is_zero(&self) -> bool {
        self.amplitude.iter().flatten().all(|a| *a == 0.0)
    }

    /// A cursor that steps the drift from time `start` in steps of `dt` by rotating each
    /// sinusoid's phasor (exact at `start`, a few ulps of drift per step after).
    fn cursor(&self, start: f64, dt: f64) -> DriftCursor {
        let mut cursor = DriftCursor {
            amplitude: self.amplitude,
            origin: self.origin,
            sin: [[0.0; DRIFT_TERMS]; 2],
            cos: [[0.0; DRIFT_TERMS]; 2],
            step_sin: [[0.0; DRIFT_TERMS]; 2],
            step_cos: [[1.0; DRIFT_TERMS]; 2],
            active: !self.is_zero(),
        };
        if cursor.active {
            for axis in 0..2 {
                for k in 0..DRIFT_TERMS {
                    let angle = self.omega[axis][k] * start + self.phase[axis][k];
                    cursor.sin[axis][k] = libm::sin(angle);
                    cursor.cos[axis][k] = libm::cos(angle);
                    cursor.step_sin[axis][k] = libm::sin(self.omega[axis][k] * dt);
                    cursor.step_cos[axis][k] = libm::cos(self.omega[axis][k] * dt);
                }
            }
        }
        cursor
    }
}

struct DriftCursor {
    amplitude: [[f64; DRIFT_TERMS]; 2],
    origin: [f64; 2],
    sin: [[f64; DRIFT_TERMS]; 2],
    cos: [[f64; DRIFT_TERMS]; 2],
    step_sin: [[f64; DRIFT_TERMS]; 2],
    step_cos: [[f64; DRIFT_TERMS]; 2],
    active: bool,
}

impl DriftCursor {
    /// Advances one step and returns the drift `(d_u, d_v)` there, cm.
    fn step(&mut self) -> [f64; 2] {
        if !self.active {
            return [0.0; 2];
        }
        let mut out = [0.0; 2];
        for axis in 0..2 {
            let mut sum = 0.0;
            for k in 0..DRIFT_TERMS {
                let (s, c) = (self.sin[axis][k], self.cos[axis][k]);
                let (ss, cs) = (self.step_sin[axis][k], self.step_cos[axis][k]);
                self.sin[axis][k] = s * cs + c * ss;
                self.cos[axis][k] = c * cs - s * ss;
                sum += self.amplitude[axis][k] * self.sin[axis][k];
            }
            out[axis] = sum - self.origin[axis];
        }
        out
    }
}

/// The estimator the plant runs.
#[derive(Clone, Debug)]
enum Estimator {
    Exact,
    Ekf(Box<Ekf>),
    Fusion(Box<Fusion>),
}

impl Estimator {
    fn filter(&mut self) -> Option<&mut dyn StateEstimator> {
        match self {
            Estimator::Exact => None,
            Estimator::Ekf(f) => Some(f.as_mut()),
            Estimator::Fusion(f) => Some(f.as_mut()),
        }
    }
}

/// The simulated rig: servos, cables with play and slack, model mismatch, a slow drift, an IMU
/// and encoders, and a state estimator (see the [module documentation](self)).
#[derive(Clone, Debug)]
pub struct SimulatedPlant {
    config: PlantConfig,
    nominal: RobotGeometry,
    truth: RobotGeometry,
    speed_limit: f64,
    imu_interval: f64,
    time: f64,
    targets: [f64; 4],
    spools: [f64; 4],
    spool_speeds: [f64; 4],
    driven: [f64; 4],
    shape: [f64; 2],
    slack: [bool; 4],
    joint: JointState,
    tip: Vector3<f64>,
    velocity: Vector3<f64>,
    drift: Drift,
    imu: ImuModel,
    next_imu: f64,
    last_imu_time: f64,
    last_imu_velocity: Vector3<f64>,
    last_imu: Option<ImuSample>,
    encoders: [f64; 4],
    estimator: Estimator,
}

impl SimulatedPlant {
    /// A straight, still rig configured by `config`, for a controller that believes the
    /// geometry is `nominal`; `seed` draws every noise (the same seed gives the same run, bit
    /// for bit). If `config.rest_time > 0`, the IMU and the estimator first run that long on the
    /// still robot; the plant's clock then starts at 0.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] for an invalid configuration or nominal geometry, or a
    /// mismatch that makes the true geometry impossible (named `mismatch.*`).
    pub fn new(
        config: &PlantConfig,
        nominal: RobotGeometry,
        seed: u64,
    ) -> Result<SimulatedPlant, CoreError> {
        config.validate()?;
        nominal.validate()?;
        let truth = RobotGeometry {
            length: nominal.length * (1.0 + config.mismatch.length),
            routing_radius: nominal.routing_radius * (1.0 + config.mismatch.routing_radius),
            ..nominal
        };
        if truth.validate().is_err() {
            return Err(CoreError::invalid(
                "mismatch.routing_radius",
                config.mismatch.routing_radius,
                "puts the true routing radius outside the disk",
            ));
        }
        let sensors = config.imu.sensor_model();
        let estimator = match &config.estimator {
            EstimatorConfig::Exact => Estimator::Exact,
            EstimatorConfig::Ekf(s) => Estimator::Ekf(Box::new(Ekf::new(*s, sensors, nominal))),
            EstimatorConfig::Fusion(s) => {
                Estimator::Fusion(Box::new(Fusion::new(*s, sensors, nominal)))
            }
        };
        let imu_interval = 1.0 / config.imu.rate;
        let mut plant = Self {
            speed_limit: config.servo.cable_speed_limit(),
            imu_interval,
            time: 0.0,
            targets: [0.0; 4],
            spools: [0.0; 4],
            spool_speeds: [0.0; 4],
            driven: [0.0; 4],
            shape: [0.0; 2],
            slack: [false; 4],
            joint: JointState::default(),
            tip: tip_position(&truth, JointState::default()),
            velocity: Vector3::zeros(),
            drift: Drift::new(&config.disturbance, seed),
            imu: ImuModel::new(&config.imu, seed),
            next_imu: imu_interval,
            last_imu_time: 0.0,
            last_imu_velocity: Vector3::zeros(),
            last_imu: None,
            encoders: [0.0; 4],
            estimator,
            config: config.clone(),
            nominal,
            truth,
        };
        plant.rest();
        Ok(plant)
    }

    /// The rest before the run: IMU samples of the straight, still robot, the last one at `t = 0`.
    fn rest(&mut self) {
        let samples = (self.config.rest_time / self.imu_interval + 1e-9).floor();
        if samples < 1.0 {
            return;
        }
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let samples = samples as u32;
        let rotation = orientation(self.joint);
        for k in (0..samples).rev() {
            let time = -f64::from(k) * self.imu_interval;
            let sample = self
                .imu
                .sample(self.imu_interval, &rotation, &Vector3::zeros());
            let encoders = self.encoders;
            if let Some(filter) = self.estimator.filter() {
                filter.observe(time, &sample, &encoders);
            }
            self.last_imu = Some(sample);
        }
    }

    /// Drives the servos to explicit cable-length targets (cm), held for `period` seconds: what
    /// a host in position mode sends when it steps the targets rather than streaming eq 29.
    /// A non-positive or non-finite period does nothing.
    pub fn advance_cable_targets(&mut self, targets: [f64; 4], period: f64) {
        if !(period.is_finite() && period > 0.0) {
            return;
        }
        if let Some(filter) = self.estimator.filter() {
            filter.command([0.0; 2]);
        }
        self.integrate(period, 0.0, |_| targets);
    }

    /// [`Plant::advance`] from the joint state `from` instead of the estimate: what a host
    /// does that keeps its own reading of part of the state (a rig holding the bending plane
    /// near the straight pose, where the estimate's `α` is noise). Returns the factor by which
    /// the increments were scaled down to the servo speed (1 if not; 1 for a period that does
    /// nothing).
    pub fn advance_from(&mut self, from: JointState, control: [f64; 2], period: f64) -> f64 {
        if !(period.is_finite() && period > 0.0) {
            return 1.0;
        }
        let nominal = self.nominal;
        let base = cable_length_changes(&nominal, from);
        let path = move |elapsed: f64| {
            cable_length_changes(
                &nominal,
                JointState::new(
                    from.theta + elapsed * control[0],
                    from.alpha + elapsed * control[1],
                ),
            )
        };
        let end = path(period);
        let fastest = (0..4)
            .map(|i| (end[i] - base[i]).abs() / period)
            .fold(0.0, f64::max);
        let scale = if fastest > self.speed_limit {
            self.speed_limit / fastest
        } else {
            1.0
        };
        let start = self.targets;
        if let Some(filter) = self.estimator.filter() {
            filter.command([scale * control[0], scale * control[1]]);
        }
        self.integrate(period, scale * control[1], |elapsed| {
            let along = path(elapsed);
            [
                start[0] + scale * (along[0] - base[0]),
                start[1] + scale * (along[1] - base[1]),
                start[2] + scale * (along[2] - base[2]),
                start[3] + scale * (along[3] - base[3]),
            ]
        });
        scale
    }

    /// The substeps of one period; `targets_at(τ)` gives the servo targets `τ` seconds in.
    fn integrate(&mut self, period: f64, alpha_rate: f64, targets_at: impl Fn(f64) -> [f64; 4]) {
        let raw = (period / self.config.substep - 1e-9).ceil();
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let n = raw.clamp(1.0, f64::from(MAX_SUBSTEPS)) as u32;
        let dt = period / f64::from(n);
        let tau_servo = self.config.servo.time_constant;
        let lag_gain = if tau_servo > 0.0 {
            1.0 - libm::exp(-dt / tau_servo)
        } else {
            1.0
        };
        let max_step = self.speed_limit * dt;
        let half_play = 0.5 * self.config.cable.backlash;
        let start = self.time;
        let mut drift = self.drift.cursor(start, dt);
        for step in 1..=n {
            let elapsed = period * (f64::from(step) / f64::from(n));
            let targets = targets_at(elapsed);
            for i in 0..4 {
                let next = servo_step(self.spools[i], targets[i], lag_gain, max_step);
                self.spool_speeds[i] = (next - self.spools[i]) / dt;
                self.spools[i] = next;
                self.driven[i] = play(self.driven[i], next, half_play);
            }
            self.targets = targets;
            let u = pair_shape(self.driven[0], self.driven[2]);
            let v = pair_shape(self.driven[1], self.driven[3]);
            let (slack_1, slack_3) = pair_slack(self.driven[0], self.driven[2], u);
            let (slack_2, slack_4) = pair_slack(self.driven[1], self.driven[3], v);
            self.slack = [slack_1, slack_2, slack_3, slack_4];
            let d = drift.step();
            self.shape = [u + d[0], v + d[1]];
            self.time = start + elapsed;
            self.update_shape(alpha_rate * dt);
            let tip = tip_position(&self.truth, self.joint);
            self.velocity = (tip - self.tip) / dt;
            self.tip = tip;
            if self.time + 0.5 * dt >= self.next_imu {
                self.sample_imu(dt);
            }
        }
        self.encoders = self.encoder_reading();
        let (time, encoders) = (self.time, self.encoders);
        if let Some(filter) = self.estimator.filter() {
            filter.read_encoders(time, &encoders);
        }
    }

    /// Joint space from the shape (eqs 3–4 with the true routing radius): `θ = |(u, v)|/r`,
    /// `α = atan2(v, u)` unwrapped; at the exactly straight pose `α` is undefined and carried on
    /// by the commanded rate (`alpha_step`, rad), as the ideal plant does.
    fn update_shape(&mut self, alpha_step: f64) {
        let [u, v] = self.shape;
        let bend = crate::kinematics::hypot(u, v);
        let alpha = if bend > 0.0 {
            unwrap_angle(self.joint.alpha, libm::atan2(v, u))
        } else {
            self.joint.alpha + alpha_step
        };
        self.joint = JointState::new(bend / self.truth.routing_radius, alpha);
    }

    fn sample_imu(&mut self, dt: f64) {
        let interval = self.time - self.last_imu_time;
        let acceleration = (self.velocity - self.last_imu_velocity) / interval;
        let sample = self
            .imu
            .sample(interval, &orientation(self.joint), &acceleration);
        let encoders = self.encoder_reading();
        let time = self.time;
        if let Some(filter) = self.estimator.filter() {
            filter.observe(time, &sample, &encoders);
        }
        self.last_imu = Some(sample);
        self.last_imu_time = self.time;
        self.last_imu_velocity = self.velocity;
        self.next_imu += self.imu_interval;
        if self.next_imu <= self.time + 0.5 * dt {
            // The IMU is faster than the substeps: one sample per substep.
            self.next_imu = self.time + self.imu_interval;
        }
    }

    fn encoder_reading(&self) -> [f64; 4] {
        let q = self.config.servo.encoder_resolution;
        if q > 0.0 {
            self.spools.map(|p| (p / q).round() * q)
        } else {
            self.spools
        }
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// The geometry the controller believes in.
    #[must_use]
    pub fn nominal_geometry(&self) -> &RobotGeometry {
        &self.nominal
    }

    /// The robot's true geometry (the nominal one with the configured mismatch).
    #[must_use]
    pub fn true_geometry(&self) -> &RobotGeometry {
        &self.truth
    }

    /// Simulated time since the run started, s.
    #[must_use]
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The true joint state, rad.
    #[must_use]
    pub fn joint(&self) -> JointState {
        self.joint
    }

    /// The servos' current targets: commanded cable length changes, cm.
    #[must_use]
    pub fn servo_targets(&self) -> [f64; 4] {
        self.targets
    }

    /// The spools' speeds over the last substep, cm/s of cable.
    #[must_use]
    pub fn servo_speeds(&self) -> [f64; 4] {
        self.spool_speeds
    }

    /// The encoder readings the host has: spool positions quantised to the encoder resolution,
    /// cm.
    #[must_use]
    pub fn encoder_readings(&self) -> [f64; 4] {
        self.encoders
    }

    /// Which cables hang slack (paid out beyond what the shape needs).
    #[must_use]
    pub fn slack_cables(&self) -> [bool; 4] {
        self.slack
    }

    /// The latest IMU sample, if any was taken.
    #[must_use]
    pub fn imu_sample(&self) -> Option<&ImuSample> {
        self.last_imu.as_ref()
    }

    /// Plant time of the latest IMU sample, s (0 before the first).
    #[must_use]
    pub fn imu_time(&self) -> f64 {
        self.last_imu_time
    }

    /// The IMU model (its hidden bias and orientation error, for analysis).
    #[must_use]
    pub fn imu(&self) -> &ImuModel {
        &self.imu
    }

    /// The tip's true velocity over the last substep, cm/s.
    #[must_use]
    pub fn tip_velocity(&self) -> Vector3<f64> {
        self.velocity
    }
}

impl Plant for SimulatedPlant {
    /// One control period: `control = [θ̇, α̇]` (rad/s) becomes cable-speed commands by eq 29 at
    /// the estimated state with the nominal geometry, integrated into servo targets over
    /// `period` seconds. If that asks a cable to move faster than the servos can, the host
    /// scales all four increments by one factor, which slows the motion but keeps its direction
    /// in joint space (streaming targets the servos cannot follow would wind up: they would
    /// run on towards stale targets after the command reverses). A non-positive or non-finite
    /// period does nothing.
    fn advance(&mut self, control: [f64; 2], period: f64) {
        let estimate = self.measurement();
        self.advance_from(JointState::new(estimate[3], estimate[4]), control, period);
    }

    fn state(&self) -> [f64; STATE_DIM] {
        [
            self.tip.x,
            self.tip.y,
            self.tip.z,
            self.joint.theta,
            self.joint.alpha,
        ]
    }

    fn measurement(&self) -> [f64; STATE_DIM] {
        match &self.estimator {
            Estimator::Exact => self.state(),
            Estimator::Ekf(f) => f.estimate(),
            Estimator::Fusion(f) => f.estimate(),
        }
    }

    fn cable_lengths(&self) -> [f64; 4] {
        let [u, v] = self.shape;
        [u, v, -u, -v]
    }

    fn servo_positions(&self) -> [f64; 4] {
        self.spools
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::print_stderr)] // the closed-loop tests report what they measure

    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::controller::{Controller, ControllerConfig};
    use crate::estimate::EkfSettings;
    use crate::kinematics::wrap_angle;
    use crate::plant::IdealPlant;
    use crate::plant::config::{
        CableConfig, DisturbanceConfig, ImuConfig, MismatchConfig, ServoConfig,
    };
    use crate::trajectory::{ReferenceTrajectory, Task};
    use proptest::prelude::*;

    /// What a closed-loop run measured.
    #[derive(Debug, Default)]
    struct Run {
        controls: Vec<[f64; 2]>,
        states: Vec<[f64; 5]>,
        measurements: Vec<[f64; 5]>,
        /// Mean distance between the true tip and the reference, cm.
        mean_error: f64,
        /// RMS estimation errors: position (cm), θ (rad), α (rad, where θ > 0.1).
        rms_position: f64,
        rms_theta: f64,
        rms_alpha: f64,
    }

    fn rms(values: &[f64]) -> f64 {
        #[allow(clippy::cast_precision_loss)]
        let n = values.len().max(1) as f64;
        (values.iter().map(|v| v * v).sum::<f64>() / n).sqrt()
    }

    fn distance(a: &[f64; 5], b: &[f64; 5]) -> f64 {
        ((a[0] - b[0]) * (a[0] - b[0])
            + (a[1] - b[1]) * (a[1] - b[1])
            + (a[2] - b[2]) * (a[2] - b[2]))
            .sqrt()
    }

    /// The loop of `tests/closed_loop.rs`, on any plant, with estimation errors.
    fn closed_loop(
        plant: &mut dyn Plant,
        controller: ControllerConfig,
        task: &Task,
        period: f64,
        duration: f64,
        seed: u64,
    ) -> Run {
        let geometry = RobotGeometry::default();
        let reference = ReferenceTrajectory::sample(task, &geometry, period, duration).unwrap();
        let mut controller = Controller::new(controller, geometry, period, seed).unwrap();
        let mut run = Run::default();
        let (mut errors, mut position, mut theta, mut alpha) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..reference.steps() {
            let step = controller
                .step(&plant.measurement(), &reference.window(k))
                .unwrap();
            plant.advance(step.control, period);
            let s = plant.state();
            let m = plant.measurement();
            errors.push(distance(&s, &reference.samples[k + 1].state));
            position.push(distance(&s, &m));
            theta.push(m[3] - s[3]);
            if s[3] > 0.1 {
                alpha.push(wrap_angle(m[4] - s[4]));
            }
            run.controls.push(step.control);
            run.states.push(s);
            run.measurements.push(m);
        }
        #[allow(clippy::cast_precision_loss)]
        let n = errors.len() as f64;
        run.mean_error = errors.iter().sum::<f64>() / n;
        run.rms_position = rms(&position);
        run.rms_theta = rms(&theta);
        run.rms_alpha = rms(&alpha);
        run
    }

    fn simulated(config: &PlantConfig, seed: u64) -> SimulatedPlant {
        SimulatedPlant::new(config, RobotGeometry::default(), seed).unwrap()
    }

    fn circle(plant: &mut dyn Plant, period: f64, seed: u64) -> Run {
        closed_loop(
            plant,
            ControllerConfig::mpc(),
            &Task::Circle,
            period,
            Task::Circle.natural_duration(),
            seed,
        )
    }

    /// The ideal preset with one part of the lab rig switched on.
    fn ideal_with(change: impl FnOnce(&mut PlantConfig)) -> PlantConfig {
        let mut config = PlantConfig::ideal();
        change(&mut config);
        config
    }

    #[test]
    fn ideal_preset_reproduces_the_ideal_plant() {
        let geometry = RobotGeometry::default();
        for task in [Task::Circle, Task::Setpoint, Task::Spiral] {
            let period = task.paper_period();
            let duration = task.natural_duration();
            let expected = closed_loop(
                &mut IdealPlant::new(geometry),
                ControllerConfig::mpc(),
                &task,
                period,
                duration,
                1,
            );
            let got = closed_loop(
                &mut simulated(&PlantConfig::ideal(), 1),
                ControllerConfig::mpc(),
                &task,
                period,
                duration,
                1,
            );
            let mut worst: f64 = 0.0;
            for (a, b) in expected.states.iter().zip(&got.states) {
                for i in 0..4 {
                    worst = worst.max((a[i] - b[i]).abs());
                }
                worst = worst.max(wrap_angle(a[4] - b[4]).abs());
            }
            assert!(worst < 1e-12, "{}: differs by {worst:e}", task.name());
            assert_eq!(got.states, got.measurements, "the exact estimator");
            // And under the same open-loop control sequence.
            let mut ideal = IdealPlant::new(geometry);
            let mut plant = simulated(&PlantConfig::ideal(), 9);
            for control in &expected.controls {
                ideal.advance(*control, period);
                plant.advance(*control, period);
                let (a, b) = (ideal.state(), plant.state());
                for i in 0..4 {
                    assert!((a[i] - b[i]).abs() < 1e-12);
                }
                let (la, lb) = (ideal.cable_lengths(), plant.cable_lengths());
                for i in 0..4 {
                    assert!((la[i] - lb[i]).abs() < 1e-12);
                }
                assert_eq!(plant.servo_positions(), plant.servo_targets());
            }
        }
    }

    #[test]
    fn servo_step_respects_the_speed_limit_and_the_lag() {
        // Cable 1 is asked to pay out 1 cm at once (cable 3 holds, so the robot stays straight).
        let config = ideal_with(|c| c.servo = ServoConfig::lab());
        let limit = config.servo.cable_speed_limit();
        let tau = config.servo.time_constant;
        let mut plant = simulated(&config, 1);
        let mut previous = 0.0;
        let mut time = 0.0;
        let period = 0.01;
        for _ in 0..100 {
            plant.advance_cable_targets([1.0, 0.0, 0.0, 0.0], period);
            time += period;
            let p = plant.servo_positions()[0];
            assert!(
                p - previous <= limit * period * (1.0 + 1e-12),
                "too fast at {time}"
            );
            assert!(p >= previous && p <= 1.0, "overshoot at {time}");
            assert!(plant.servo_speeds()[0] <= limit * (1.0 + 1e-12));
            previous = p;
        }
        // Rate-limited until the lag's demand (error/τ) falls below the limit, then
        // exponential: within 0.1 % after (1 − τ·v)/v + 7τ.
        let settle = (1.0 - tau * limit) / limit + 7.0 * tau;
        assert!(settle < 1.0);
        assert!((previous - 1.0).abs() < 1e-3, "{previous}");
        // Without the limit, the exact first-order response: 1 − e^{−t/τ}.
        let lag_only = ideal_with(|c| {
            c.servo = ServoConfig {
                motor_speed: None,
                output_speed: None,
                ..ServoConfig::lab()
            };
        });
        let mut plant = simulated(&lag_only, 1);
        plant.advance_cable_targets([1.0, 0.0, 0.0, 0.0], tau);
        let p = plant.servo_positions()[0];
        assert!((p - (1.0 - libm::exp(-1.0))).abs() < 1e-12, "{p}");
        // The same whether the period is 0.01 s or 0.05 s: the substeps resolve the servo.
        let mut fine = simulated(&config, 1);
        let mut coarse = simulated(&config, 1);
        for _ in 0..5 {
            fine.advance_cable_targets([0.3, -0.2, 0.0, 0.1], 0.01);
        }
        coarse.advance_cable_targets([0.3, -0.2, 0.0, 0.1], 0.05);
        for i in 0..4 {
            assert!((fine.servo_positions()[i] - coarse.servo_positions()[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn backlash_is_a_dead_band_when_reversing() {
        let backlash = 0.05;
        let config = ideal_with(|c| c.cable = CableConfig { backlash });
        let mut plant = simulated(&config, 1);
        // Bend in the plane of cables 1–3 by paying out 1 and pulling 3 symmetrically.
        let drive = |plant: &mut SimulatedPlant, x: f64| {
            plant.advance_cable_targets([x, 0.0, -x, 0.0], 0.001);
            plant.cable_lengths()[0]
        };
        let mut x = 0.0;
        for _ in 0..500 {
            x += 0.001;
            drive(&mut plant, x);
        }
        // Going up, the shape trails the spools by half the play.
        let top = plant.cable_lengths()[0];
        assert!((top - (x - 0.5 * backlash)).abs() < 1e-9, "{top}");
        // Reversing: nothing moves until the spools have taken up the play.
        let turn = x;
        let mut moved_at = None;
        for _ in 0..200 {
            x -= 0.001;
            let shape = drive(&mut plant, x);
            if moved_at.is_none() && shape < top - 1e-12 {
                moved_at = Some(turn - x);
            }
        }
        let band = moved_at.unwrap();
        assert!((band - backlash).abs() < 1.5e-3, "dead band {band} cm");
        // Going down, the shape leads the spools by half the play.
        assert!((plant.cable_lengths()[0] - (x + 0.5 * backlash)).abs() < 1e-9);
    }

    #[test]
    fn a_slack_cable_never_pushes() {
        let config = PlantConfig::ideal();
        let mut plant = simulated(&config, 1);
        // Pay out cable 1 by 1 cm, cable 3 holds: the robot stays straight, cable 1 hangs slack.
        plant.advance_cable_targets([1.0, 0.0, 0.0, 0.0], 0.1);
        assert_eq!(plant.cable_lengths(), [0.0; 4]);
        assert_eq!(plant.state()[3], 0.0);
        assert_eq!(plant.slack_cables(), [true, false, false, false]);
        // Pull cable 3 in by 0.3 cm: it alone sets the shape, bending towards it.
        plant.advance_cable_targets([1.0, 0.0, -0.3, 0.0], 0.1);
        let lengths = plant.cable_lengths();
        assert!((lengths[0] - 0.3).abs() < 1e-15 && (lengths[2] + 0.3).abs() < 1e-15);
        assert!((plant.state()[3] - 0.3 / plant.true_geometry().routing_radius).abs() < 1e-14);
        assert!(
            plant.state()[4].abs() < 1e-15,
            "bends towards +x, away from cable 3"
        );
        assert_eq!(plant.slack_cables(), [true, false, false, false]);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn cables_only_pull(steps in prop::collection::vec(prop::array::uniform4(-1.0f64..1.0), 1..4)) {
            let mut plant = simulated(&PlantConfig::ideal(), 1);
            for targets in steps {
                plant.advance_cable_targets(targets, 0.05);
                let lengths = plant.cable_lengths();
                let spools = plant.servo_positions();
                for (a, b) in [(0, 2), (1, 3)] {
                    let u = lengths[a];
                    prop_assert!(lengths[b] == -u);
                    if spools[a] + spools[b] >= 0.0 {
                        // No cable's path is longer than the cable let out...
                        prop_assert!(u <= spools[a] && -u <= spools[b]);
                        // ...and none pushes: the robot is as straight as the taut cable allows.
                        let nearest = 0.0_f64.clamp(-spools[b], spools[a]);
                        prop_assert!(u == nearest, "u = {u}, expected {nearest}");
                        prop_assert!(plant.slack_cables()[a] == (spools[a] > u + 1e-9));
                    } else {
                        // Both pulled past each other: both taut, the backbone compressed.
                        prop_assert!(u == 0.5 * (spools[a] - spools[b]));
                    }
                }
            }
        }
    }

    #[test]
    fn same_seed_same_bits_other_seed_other_noise() {
        let config = PlantConfig::lab();
        let a = circle(&mut simulated(&config, 7), 0.05, 7);
        let b = circle(&mut simulated(&config, 7), 0.05, 7);
        let bits = |run: &Run| -> Vec<u64> {
            run.measurements
                .iter()
                .chain(&run.states)
                .flatten()
                .map(|v| v.to_bits())
                .collect()
        };
        assert_eq!(bits(&a), bits(&b));
        let c = circle(&mut simulated(&config, 8), 0.05, 7);
        assert_ne!(a.measurements, c.measurements);
        assert_eq!(
            simulated(&config, 7).imu().bias(),
            simulated(&config, 7).imu().bias()
        );
        assert_ne!(
            simulated(&config, 7).imu().bias(),
            simulated(&config, 8).imu().bias()
        );
    }

    /// FNV-1a over the bits of an open-loop `lab` run (plant and estimator only; a sinusoidal
    /// command, so no solver is involved).
    pub(crate) fn lab_run_checksum(config: &PlantConfig, seed: u64) -> u64 {
        let mut plant = SimulatedPlant::new(config, RobotGeometry::default(), seed).unwrap();
        let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
        for k in 0..300 {
            let t = 0.02 * f64::from(k);
            plant.advance([0.8 * libm::cos(0.7 * t), 1.0], 0.02);
            let values = plant
                .state()
                .into_iter()
                .chain(plant.measurement())
                .chain(plant.cable_lengths())
                .chain(plant.encoder_readings());
            for v in values {
                for byte in v.to_bits().to_le_bytes() {
                    hash ^= u64::from(byte);
                    hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
                }
            }
        }
        hash
    }

    #[test]
    fn a_seeded_lab_run_gives_pinned_bits() {
        // Pinned on x86_64; the same value in wasm32 is the native/wasm parity check. A change
        // here changes every shared lab experiment: update it only on purpose.
        assert_eq!(
            lab_run_checksum(&PlantConfig::lab(), 42),
            PINNED_LAB,
            "lab, fusion"
        );
        assert_eq!(
            lab_run_checksum(&PlantConfig::lab_ekf(), 42),
            PINNED_LAB_EKF,
            "lab, EKF"
        );
    }

    const PINNED_LAB: u64 = 13_253_645_325_791_473_567;
    const PINNED_LAB_EKF: u64 = 15_755_201_103_686_669_547;

    #[test]
    fn invalid_inputs_are_rejected_or_ignored() {
        let wide = PlantConfig {
            mismatch: MismatchConfig {
                routing_radius: 0.4,
                ..MismatchConfig::lab()
            },
            ..PlantConfig::lab()
        };
        // 1.5 cm · 1.4 = 2.1 cm, outside the 2 cm disk.
        assert!(matches!(
            SimulatedPlant::new(&wide, RobotGeometry::default(), 1),
            Err(CoreError::InvalidParameter { path, .. }) if path == "mismatch.routing_radius"
        ));
        let bad_geometry = RobotGeometry {
            length: 0.0,
            ..RobotGeometry::default()
        };
        assert!(SimulatedPlant::new(&PlantConfig::lab(), bad_geometry, 1).is_err());
        let mut plant = simulated(&PlantConfig::lab(), 1);
        let before = (plant.state(), plant.measurement(), plant.time());
        for period in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            plant.advance([1.0, 1.0], period);
        }
        assert_eq!((plant.state(), plant.measurement(), plant.time()), before);
    }

    #[test]
    fn lab_rig_tracks_the_circle_and_fusion_beats_the_ekf() {
        // The numbers of docs/plant.md: `cargo test -p cdcr-core --lib lab_rig -- --nocapture`.
        let mut worst_mean: f64 = 0.0;
        let mut sums = [[0.0; 4]; 2];
        let seeds = [1, 2, 3, 4, 5];
        for seed in seeds {
            let fusion = circle(&mut simulated(&PlantConfig::lab(), seed), 0.05, seed);
            let ekf = circle(&mut simulated(&PlantConfig::lab_ekf(), seed), 0.05, seed);
            for (row, run) in sums.iter_mut().zip([&fusion, &ekf]) {
                row[0] += run.mean_error;
                row[1] += run.rms_position;
                row[2] += run.rms_theta;
                row[3] += run.rms_alpha;
            }
            eprintln!(
                "seed {seed}: fusion mean {:.2} cm, RMS pos {:.2} cm | ekf mean {:.2} cm, RMS pos {:.2} cm",
                fusion.mean_error, fusion.rms_position, ekf.mean_error, ekf.rms_position
            );
            worst_mean = worst_mean.max(fusion.mean_error);
            assert!(
                fusion.rms_position < ekf.rms_position,
                "seed {seed}: fusion {} cm vs EKF {} cm",
                fusion.rms_position,
                ekf.rms_position
            );
        }
        #[allow(clippy::cast_precision_loss)]
        let n = seeds.len() as f64;
        eprintln!("circle, T = 0.05 s, MPC, {n} seeds (means):");
        eprintln!("estimator | tracking mean (cm) | RMS position (cm) | RMS θ (rad) | RMS α (rad)");
        for (name, row) in ["fusion", "ekf"].iter().zip(&sums) {
            eprintln!(
                "{name:9} | {:.2} | {:.2} | {:.4} | {:.4}",
                row[0] / n,
                row[1] / n,
                row[2] / n,
                row[3] / n
            );
        }
        assert!(worst_mean < 4.0, "lab tracking {worst_mean} cm");
    }

    #[test]
    fn ekf_applies_zero_velocity_updates_when_the_servos_stop() {
        let config = PlantConfig {
            estimator: EstimatorConfig::Ekf(EkfSettings::default()),
            ..PlantConfig::lab()
        };
        let mut plant = simulated(&config, 3);
        let Estimator::Ekf(ekf) = &plant.estimator else {
            panic!("an EKF")
        };
        // 1 s of rest at 100 Hz: the first sample has no previous encoder reading.
        assert_eq!(ekf.zero_velocity_updates(), 99);
        for _ in 0..50 {
            plant.advance([1.0, 0.5], 0.02);
        }
        let Estimator::Ekf(ekf) = &plant.estimator else {
            panic!("an EKF")
        };
        let moving = ekf.zero_velocity_updates();
        // Stopped: the servos settle within a few lags, then every sample is a ZUPT and the
        // velocity estimate returns to zero.
        for _ in 0..100 {
            plant.advance([0.0, 0.0], 0.02);
        }
        let Estimator::Ekf(ekf) = &plant.estimator else {
            panic!("an EKF")
        };
        assert!(ekf.zero_velocity_updates() > moving + 150);
        assert!(ekf.velocity().norm() < 0.5, "{}", ekf.velocity());
    }

    #[test]
    fn each_non_ideality_alone_keeps_the_loop_stable() {
        let parts: [(&str, PlantConfig); 6] = [
            (
                "mismatch",
                ideal_with(|c| c.mismatch = MismatchConfig::lab()),
            ),
            ("servo", ideal_with(|c| c.servo = ServoConfig::lab())),
            ("backlash", ideal_with(|c| c.cable = CableConfig::lab())),
            (
                "drift",
                ideal_with(|c| c.disturbance = DisturbanceConfig::lab()),
            ),
            (
                "imu",
                ideal_with(|c| {
                    c.imu = ImuConfig::lab();
                    c.estimator = EstimatorConfig::default();
                }),
            ),
            ("lab", PlantConfig::lab()),
        ];
        let ideal = circle(&mut IdealPlant::new(RobotGeometry::default()), 0.05, 1).mean_error;
        for (name, config) in parts {
            let run = circle(&mut simulated(&config, 1), 0.05, 1);
            eprintln!(
                "{name}: circle mean error {:.2} cm (ideal {ideal:.2})",
                run.mean_error
            );
            assert!(run.mean_error < ideal + 1.5, "{name}: {}", run.mean_error);
        }
    }

    /// The table of docs/plant.md over every task (slow in debug builds):
    /// `cargo test -p cdcr-core --release --lib all_tasks -- --ignored --nocapture`.
    #[test]
    #[ignore = "a report, run by hand"]
    fn estimator_comparison_on_all_tasks() {
        let mut rows: Vec<(String, Task, f64, String, PlantConfig)> = Vec::new();
        let mut tasks: Vec<(String, Task, f64)> = Task::BUILT_IN
            .iter()
            .map(|t| (t.name().to_owned(), t.clone(), t.natural_duration()))
            .collect();
        tasks.push((
            "circle ×3".to_owned(),
            Task::Circle,
            3.0 * core::f64::consts::TAU,
        ));
        for (label, task, duration) in tasks {
            for name in PlantConfig::PRESETS {
                let config = PlantConfig::preset(name).unwrap();
                rows.push((
                    label.clone(),
                    task.clone(),
                    duration,
                    name.to_owned(),
                    config,
                ));
            }
        }
        // Sensitivity: the IMU's orientation error white instead of correlated over 1 s.
        for name in ["lab", "lab-ekf"] {
            let mut config = PlantConfig::preset(name).unwrap();
            config.imu.orientation_correlation_time = 0.0;
            rows.push((
                "circle".to_owned(),
                Task::Circle,
                Task::Circle.natural_duration(),
                format!("{name}, white IMU error"),
                config,
            ));
        }
        eprintln!(
            "task | preset | tracking mean (cm) | RMS position (cm) | RMS θ (rad) | RMS α (rad)"
        );
        let seeds = [1, 2, 3, 4, 5];
        for (label, task, duration, name, config) in &rows {
            let mut sums = [0.0; 4];
            for seed in seeds {
                let run = closed_loop(
                    &mut simulated(config, seed),
                    ControllerConfig::mpc(),
                    task,
                    task.paper_period(),
                    *duration,
                    seed,
                );
                for (s, v) in sums.iter_mut().zip([
                    run.mean_error,
                    run.rms_position,
                    run.rms_theta,
                    run.rms_alpha,
                ]) {
                    *s += v / 5.0;
                }
            }
            eprintln!(
                "{label} | {name} | {:.2} | {:.2} | {:.4} | {:.4}",
                sums[0], sums[1], sums[2], sums[3]
            );
        }
    }
}
