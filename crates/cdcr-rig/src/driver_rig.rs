//! The rig through its drivers: four [`Actuator`]s, an [`ImuDriver`] and a host-side state
//! estimator, behind the [`Rig`] trait. The same code drives simulated devices on a virtual
//! bus, a bus reached through socketcand, and the robot's `can0`.
//!
//! Each control period ([`Rig::apply`]): the joint rates become cable targets by eq 29 from
//! the estimated state (all four scaled together to the servo speed, as the simulated plant's
//! host does), checked against the [`RigLimits`], turned into motor turns through each
//! [`Spool`] and sent. Each [`Rig::sample`]: every servo is read (encoders → cable lengths),
//! every IMU reading that arrived is handed to the estimator with the sensor's own sample time
//! mapped onto the host clock, and the estimator gives the state.
//!
//! Near the straight pose the rig keeps its own bending plane `α` ([`BendingPlane`]): the
//! estimate's is noise there, and would aim the first bend in a random direction.

use cdcr_core::estimate::{Ekf, EstimatorConfig, Fusion, SensorModel, StateEstimator};
use cdcr_core::kinematics::{JointState, RobotGeometry, joint_from_cable_lengths, tip_position};
use cdcr_core::model::STATE_DIM;
use cdcr_core::plant::PlantConfig;

use crate::error::RigError;
use crate::imu::{ImuDriver, ImuMounting, ImuReading};
use crate::rig::{
    BendingPlane, Rig, RigLimits, RigSample, cable_targets_for, check_period, straight_theta,
};
use crate::servo::{Actuator, ServoReading, Spool};

/// Where a sample interval cannot be read from the sensor's clock, the IMU is assumed to run
/// at this rate, Hz (the MTi-630's configured output rate on the lab rig).
const NOMINAL_IMU_RATE: f64 = 100.0;

/// How the host side of a rig is set up.
#[derive(Clone, Debug, PartialEq)]
pub struct DriverRigConfig {
    /// The robot as the estimator and the cable mapping assume it.
    pub geometry: RobotGeometry,
    /// Cable `i`'s spool on servo `i` (cables 1–4 at `α = 0, π/2, π, 3π/2`).
    pub spools: [Spool; 4],
    /// How the IMU sits on the end disk.
    pub mounting: ImuMounting,
    /// The state estimator. [`EstimatorConfig::Exact`] has no meaning on hardware: it reads
    /// the state from the encoders alone (eqs 3–4 and the forward kinematics).
    pub estimator: EstimatorConfig,
    /// What the estimator assumes of the IMU.
    pub sensors: SensorModel,
    /// The limits enforced on every command.
    pub limits: RigLimits,
}

impl DriverRigConfig {
    /// The host side of a rig modelled by `plant` (its estimator, its IMU's datasheet figures,
    /// its servo speed), with default spools and mounting.
    #[must_use]
    pub fn for_plant(plant: &PlantConfig, geometry: RobotGeometry) -> Self {
        Self {
            geometry,
            spools: [Spool::default(); 4],
            mounting: ImuMounting::default(),
            estimator: plant.estimator.clone(),
            sensors: plant.imu.sensor_model(),
            limits: RigLimits::for_robot(&geometry, plant.servo.cable_speed_limit()),
        }
    }

    /// The lab rig: [`PlantConfig::lab`]'s fusion estimator and MTi-630 figures.
    #[must_use]
    pub fn lab() -> Self {
        Self::for_plant(&PlantConfig::lab(), RobotGeometry::default())
    }
}

enum Estimator {
    Encoders,
    Filter(Box<dyn StateEstimator + Send>),
}

/// A clock in seconds, shared by whoever times the rig.
pub type Clock = Box<dyn Fn() -> f64 + Send>;

/// The rig through its drivers (see the [module documentation](self)).
pub struct DriverRig {
    kind: String,
    config: DriverRigConfig,
    servos: Vec<Box<dyn Actuator>>,
    imu: Box<dyn ImuDriver>,
    estimator: Estimator,
    clock: Clock,
    enabled: bool,
    targets: [f64; 4],
    encoders: [f64; 4],
    readings: [ServoReading; 4],
    imu_reading: Option<ImuReading>,
    last_sensor_time: Option<f64>,
    clock_offset: Option<f64>,
    estimate: [f64; STATE_DIM],
    plane: BendingPlane,
    imu_samples: u64,
}

impl DriverRig {
    /// A rig named `kind` from its four servos (cables 1–4 in order), its IMU and `config`;
    /// `clock` gives the host time in seconds (wall time on hardware, the simulation's time
    /// in lockstep).
    ///
    /// # Errors
    /// [`RigError::Config`] for other than four servos, an invalid spool or an invalid
    /// estimator configuration.
    pub fn new(
        kind: impl Into<String>,
        servos: Vec<Box<dyn Actuator>>,
        imu: Box<dyn ImuDriver>,
        config: DriverRigConfig,
        clock: Clock,
    ) -> Result<Self, RigError> {
        if servos.len() != 4 {
            return Err(RigError::Config(format!(
                "the rig drives four cables, {} servos given",
                servos.len()
            )));
        }
        for spool in &config.spools {
            spool.validate()?;
        }
        config
            .estimator
            .validate()
            .map_err(|e| RigError::Config(e.to_string()))?;
        let estimator = match &config.estimator {
            EstimatorConfig::Exact => Estimator::Encoders,
            EstimatorConfig::Ekf(s) => {
                Estimator::Filter(Box::new(Ekf::new(*s, config.sensors, config.geometry)))
            }
            EstimatorConfig::Fusion(s) => {
                Estimator::Filter(Box::new(Fusion::new(*s, config.sensors, config.geometry)))
            }
        };
        let straight = tip_position(&config.geometry, JointState::default());
        let plane = BendingPlane::new(straight_theta(&config.sensors));
        Ok(Self {
            kind: kind.into(),
            config,
            servos,
            imu,
            estimator,
            clock,
            enabled: false,
            targets: [0.0; 4],
            encoders: [0.0; 4],
            readings: [ServoReading::default(); 4],
            imu_reading: None,
            last_sensor_time: None,
            clock_offset: None,
            estimate: [straight.x, straight.y, straight.z, 0.0, 0.0],
            plane,
            imu_samples: 0,
        })
    }

    /// IMU samples handed to the estimator so far.
    #[must_use]
    pub fn imu_samples(&self) -> u64 {
        self.imu_samples
    }

    /// The drivers' traffic counters: the four servos, then the IMU.
    #[must_use]
    pub fn stats(&self) -> [crate::error::FrameStats; 5] {
        let mut s = [crate::error::FrameStats::default(); 5];
        for (i, servo) in self.servos.iter().enumerate() {
            s[i] = servo.stats();
        }
        s[4] = self.imu.stats();
        s
    }

    fn require_enabled(&self) -> Result<(), RigError> {
        if self.enabled {
            Ok(())
        } else {
            Err(RigError::State {
                device: self.kind.clone(),
                what: "not enabled (stopped by an e-stop, or never enabled)".into(),
            })
        }
    }

    fn send_targets(&mut self, targets: [f64; 4]) -> Result<(), RigError> {
        for (i, servo) in self.servos.iter_mut().enumerate() {
            servo.set_target(self.config.spools[i].turns(targets[i]))?;
        }
        self.targets = targets;
        Ok(())
    }

    fn read_servos(&mut self) -> Result<(), RigError> {
        for (i, servo) in self.servos.iter_mut().enumerate() {
            let r = servo.read()?;
            self.readings[i] = r;
            self.encoders[i] = self.config.spools[i].cable(r.position);
        }
        Ok(())
    }

    /// Hands every IMU reading that arrived to the estimator.
    fn take_imu(&mut self) -> Result<(), RigError> {
        while let Some(reading) = self.imu.poll()? {
            self.imu_reading = Some(reading);
            let now = (self.clock)();
            let sensor_time = reading.sample_time;
            let interval = match (sensor_time, self.last_sensor_time) {
                (Some(t), Some(prev)) if t > prev && t - prev < 1.0 => t - prev,
                _ => 1.0 / NOMINAL_IMU_RATE,
            };
            // The sensor's clock mapped onto the host's by the smallest delay seen so far.
            let time = match sensor_time {
                Some(t) => {
                    let offset = self
                        .clock_offset
                        .map_or(now - t, |o: f64| o.min(now - t))
                        .max(now - t - 1.0);
                    self.clock_offset = Some(offset);
                    t + offset
                }
                None => now,
            };
            self.last_sensor_time = sensor_time;
            if let (Some(sample), Estimator::Filter(filter)) = (
                self.config.mounting.sample(&reading, interval),
                &mut self.estimator,
            ) {
                filter.observe(time, &sample, &self.encoders);
                self.imu_samples += 1;
            }
        }
        Ok(())
    }

    fn update_estimate(&mut self) {
        let now = (self.clock)();
        let mut state = match &mut self.estimator {
            Estimator::Filter(filter) => {
                filter.read_encoders(now, &self.encoders);
                filter.estimate()
            }
            Estimator::Encoders => {
                let joint = joint_from_cable_lengths(&self.config.geometry, self.encoders);
                let tip = tip_position(&self.config.geometry, joint);
                [tip.x, tip.y, tip.z, joint.theta, joint.alpha]
            }
        };
        self.plane.apply_to(&mut state);
        self.estimate = state;
    }

    fn poll_all(&mut self) -> Result<(), RigError> {
        for servo in &mut self.servos {
            servo.poll()?;
        }
        self.take_imu()
    }
}

impl Rig for DriverRig {
    fn kind(&self) -> String {
        self.kind.clone()
    }

    fn limits(&self) -> RigLimits {
        self.config.limits
    }

    fn geometry(&self) -> RobotGeometry {
        self.config.geometry
    }

    fn enable(&mut self) -> Result<(), RigError> {
        for servo in &mut self.servos {
            servo.enable()?;
        }
        self.read_servos()?;
        // Hold where the cables are.
        let here = self.encoders;
        self.send_targets(here)?;
        self.enabled = true;
        self.take_imu()?;
        self.update_estimate();
        Ok(())
    }

    fn apply(&mut self, control: [f64; 2], period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.config.limits.check_control(control)?;
        self.require_enabled()?;
        let [.., theta, alpha] = self.estimate;
        if theta + period * control[0] > self.config.limits.theta_max {
            return Err(RigError::OutOfRange {
                what: "theta",
                value: theta + period * control[0],
                reason: "the command would bend past theta_max",
            });
        }
        let (targets, scale) = cable_targets_for(
            &self.config.geometry,
            JointState::new(theta, alpha),
            self.targets,
            control,
            period,
            self.config.limits.cable_speed_max,
        );
        self.config.limits.check_cables(&targets)?;
        if let Estimator::Filter(filter) = &mut self.estimator {
            filter.command([scale * control[0], scale * control[1]]);
        }
        self.send_targets(targets)?;
        self.plane.commanded(theta, scale * control[1], period);
        self.poll_all()
    }

    fn command_cables(&mut self, targets: [f64; 4], period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.config.limits.check_cables(&targets)?;
        self.config
            .limits
            .check_cable_step(&self.targets, &targets, period)?;
        self.require_enabled()?;
        if let Estimator::Filter(filter) = &mut self.estimator {
            filter.command([0.0; 2]);
        }
        self.send_targets(targets)?;
        self.poll_all()
    }

    fn idle(&mut self, period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.poll_all()
    }

    fn sample(&mut self) -> Result<RigSample, RigError> {
        self.read_servos()?;
        self.take_imu()?;
        self.update_estimate();
        let latest = self.imu.latest();
        Ok(RigSample {
            time: (self.clock)(),
            estimate: self.estimate,
            truth: None,
            cables: self.encoders,
            cable_targets: self.targets,
            servos: self.readings,
            imu: latest.map(|(r, _)| r),
            imu_age: latest.map(|(_, age)| age.as_secs_f64()),
            imu_stale: self.imu.check_fresh().is_err(),
        })
    }

    fn stop(&mut self) -> Result<(), RigError> {
        self.read_servos()?;
        let here = self.encoders;
        self.send_targets(here)
    }

    fn estop(&mut self) -> Result<(), RigError> {
        self.enabled = false;
        let mut first = None;
        for servo in &mut self.servos {
            if let Err(e) = servo.disable() {
                first.get_or_insert(e);
            }
        }
        first.map_or(Ok(()), Err)
    }
}
