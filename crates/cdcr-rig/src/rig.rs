//! The whole rig as the bridge's control loop sees it: four cable servos, an IMU and a state
//! estimator behind one [`Rig`] trait, whatever the transport.
//!
//! - [`PlantRig`]: the core's [`SimulatedPlant`] directly, no drivers: the pure simulation
//!   every other rig is compared with.
//! - [`crate::driver_rig::DriverRig`]: the drivers on a CAN bus (simulated devices on a virtual
//!   bus, socketcand, or SocketCAN), with the estimator fed by what the drivers decode.
//!
//! Time: [`Rig::apply`], [`Rig::command_cables`] and [`Rig::idle`] each cover one control
//! period. A real rig moves on its own while the caller waits out the period; a lockstep
//! simulation (`PlantRig`) advances by the period inside the call. Either way a
//! [`Rig::sample`] after the call sees the end of that period.
//!
//! Faults: a rig watches its devices all the time (replies, heartbeats, emergencies, alarms,
//! the IMU's output, the bus). A device fault stops every drive at once, whatever the rig was
//! doing ([`Rig::fault_stop`], which a rig through drivers starts by itself), and is reported
//! as a [`RigEvent::Fault`]; every stop ends with a [`RigEvent::Stopped`] naming what each
//! drive confirmed. Between control ticks the caller calls [`Rig::service`], so faults are seen
//! and stops escalated even while nothing else happens. No call blocks for long: each is
//! bounded by the rig's I/O budget, and a stop still unconfirmed at the end of a call goes on
//! in the next.

use cdcr_core::cost::{Bounds, THETA_MARGIN};
use cdcr_core::estimate::SensorModel;
use cdcr_core::kinematics::{JointState, RobotGeometry, cable_length_changes, unwrap_angle};
use cdcr_core::model::STATE_DIM;
use cdcr_core::plant::{Plant, PlantConfig, SimulatedPlant};

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use crate::error::RigError;
use crate::imu::{ImuMounting, ImuReading};
use crate::servo::{ServoReading, StopLevel};

/// What kind of failure a device fault is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// No reply, no heartbeat, or no IMU output within the device's limit.
    Silent,
    /// A servo's alarm word.
    Alarm,
    /// A CiA 402 emergency message or a drive in FAULT.
    Emergency,
    /// The device rebooted, or left the state the rig put it in by itself.
    State,
    /// The CAN transport (bus-off, closed).
    Bus,
    /// The IMU reported an error.
    Imu,
    /// A drive's current beyond the limit configured for its cable.
    OverCurrent,
}

impl FaultKind {
    /// The kind of fault a device error is.
    #[must_use]
    pub fn of(error: &RigError) -> Self {
        match error {
            RigError::Timeout { .. } | RigError::StaleImu { .. } => Self::Silent,
            RigError::Alarm { .. } => Self::Alarm,
            RigError::Emergency { .. } => Self::Emergency,
            RigError::Bus(_) => Self::Bus,
            RigError::OverCurrent { .. } => Self::OverCurrent,
            _ => Self::State,
        }
    }
}

/// A device failure the rig detected.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DeviceFault {
    /// The device, e.g. `CiA 402 node 2`, `SCA 0x01`, `MTi`, `bus`.
    pub device: String,
    /// What kind of failure.
    pub kind: FaultKind,
    /// What happened, with the numbers.
    pub detail: String,
    /// Rig time of the detection, s.
    pub at: f64,
    /// Wall-clock time of the detection, Unix time, s (to compare with other processes').
    pub at_unix_s: f64,
}

/// Why a rig stopped its drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopCause {
    /// An emergency stop ([`Rig::estop`]): every drive disabled.
    Estop,
    /// A device fault ([`Rig::fault_stop`]): every drive quick-stopped.
    Fault,
}

/// What one drive did in a stop.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriveStopReport {
    /// The drive.
    pub device: String,
    /// The stops sent to it, in order: a stop not confirmed in time is followed by the next
    /// stronger one.
    pub sent: Vec<StopLevel>,
    /// The stop it confirmed, if it did.
    pub confirmed: Option<StopLevel>,
    /// From the start of the stop to the confirmation, ms.
    pub confirmed_after_ms: Option<f64>,
}

/// How a stop of every drive went.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StopReport {
    /// Why.
    pub cause: StopCause,
    /// Rig time the stop started, s.
    pub started_at: f64,
    /// Each drive.
    pub drives: Vec<DriveStopReport>,
    /// Whether every drive confirmed a stop.
    pub confirmed: bool,
    /// Whether the stop is over: every drive confirmed, or was sent the strongest stop it
    /// has and did not confirm.
    pub done: bool,
}

impl StopReport {
    /// The drives that did not confirm, by name.
    #[must_use]
    pub fn unconfirmed(&self) -> Vec<&str> {
        self.drives
            .iter()
            .filter(|d| d.confirmed.is_none())
            .map(|d| d.device.as_str())
            .collect()
    }
}

/// Something a rig reports.
#[derive(Clone, Debug, PartialEq)]
pub enum RigEvent {
    /// A device failed. A rig through drivers has already begun to stop every drive.
    Fault(DeviceFault),
    /// A stop of every drive is over.
    Stopped(StopReport),
}

/// One device's health.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DeviceHealth {
    /// The device.
    pub device: String,
    /// No fault since the last enable.
    pub ok: bool,
    /// The fault, if any.
    pub fault: Option<String>,
    /// Time since the device was last heard, s.
    pub silent_s: Option<f64>,
}

/// The rig's health at a sample: each device, the faults since the last enable, the latest
/// stop and the traffic nobody claimed.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RigHealth {
    /// The four servos, then the IMU.
    pub devices: Vec<DeviceHealth>,
    /// The faults since the last enable, in order.
    pub faults: Vec<DeviceFault>,
    /// The latest stop of every drive.
    pub stop: Option<StopReport>,
    /// Frames on the rig's buses that belong to no device, in all.
    pub foreign_frames: u64,
    /// Frames of the rig's devices that did not decode, in all.
    pub malformed_frames: u64,
}

/// What the rig reports at a control instant.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RigSample {
    /// Rig time since it was made, s.
    pub time: f64,
    /// The estimator's state `[x, y, z, θ, α]`, cm and rad: what a controller is given.
    pub estimate: [f64; STATE_DIM],
    /// The true state, where the rig is simulated (`None` on hardware).
    pub truth: Option<[f64; STATE_DIM]>,
    /// Cable length changes from the servo encoders through the spools, cm.
    pub cables: [f64; 4],
    /// The cable targets last commanded, cm.
    pub cable_targets: [f64; 4],
    /// Each servo's latest reading.
    pub servos: [ServoReading; 4],
    /// The IMU's latest reading.
    pub imu: Option<ImuReading>,
    /// Age of the IMU reading, s.
    pub imu_age: Option<f64>,
    /// Whether the IMU reading is older than the driver's limit (the estimate then rests on
    /// the encoders alone).
    pub imu_stale: bool,
    /// Each device's health, the faults, the latest stop.
    pub health: RigHealth,
}

/// Limits the hardware write path enforces, whoever sends the command.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigLimits {
    /// Largest bend `θ`, rad.
    pub theta_max: f64,
    /// Largest joint rates `[θ̇, α̇]`, rad/s.
    pub joint_rate_max: [f64; 2],
    /// Largest cable speed, cm/s.
    pub cable_speed_max: f64,
    /// Largest cable length change either way, cm.
    pub cable_max: f64,
}

impl RigLimits {
    /// The limits of a robot of `geometry` on servos as fast as `cable_speed_max` (cm/s):
    /// `θ ≤ 5π/6 + 0.3`, the core's default joint-rate box (`|θ̇| ≤ 10`, `|α̇| ≤ 10`
    /// rad/s: a sanity limit; what the servos impose is `cable_speed_max`, checked per cable
    /// step), and the cable travel `r·θ_max` that bend needs.
    #[must_use]
    pub fn for_robot(geometry: &RobotGeometry, cable_speed_max: f64) -> Self {
        let bounds = Bounds::default();
        let theta_max = 5.0 * core::f64::consts::PI / 6.0 + THETA_MARGIN;
        Self {
            theta_max,
            joint_rate_max: [bounds.control_max[0], bounds.control_max[1]],
            cable_speed_max,
            cable_max: geometry.routing_radius * theta_max,
        }
    }

    /// Checks a joint target.
    ///
    /// # Errors
    /// [`RigError::OutOfRange`] for a non-finite `α` or a `θ` outside `[0, θ_max]`.
    pub fn check_joint(&self, theta: f64, alpha: f64) -> Result<(), RigError> {
        if !(theta.is_finite() && (0.0..=self.theta_max).contains(&theta)) {
            return Err(RigError::OutOfRange {
                what: "theta",
                value: theta,
                reason: "outside [0, theta_max]",
            });
        }
        if !alpha.is_finite() {
            return Err(RigError::OutOfRange {
                what: "alpha",
                value: alpha,
                reason: "not finite",
            });
        }
        Ok(())
    }

    /// Checks a control `h = [θ̇, α̇]`.
    ///
    /// # Errors
    /// [`RigError::OutOfRange`] for a non-finite rate or one above its limit.
    pub fn check_control(&self, control: [f64; 2]) -> Result<(), RigError> {
        for (i, (&rate, &max)) in control.iter().zip(&self.joint_rate_max).enumerate() {
            if !(rate.is_finite() && rate.abs() <= max) {
                return Err(RigError::OutOfRange {
                    what: if i == 0 { "theta_rate" } else { "alpha_rate" },
                    value: rate,
                    reason: "above the joint rate limit",
                });
            }
        }
        Ok(())
    }

    /// Checks a step of the cable targets from `from` to `to` over `period` s against the
    /// servo speed (with 1 % of slack for rounding).
    ///
    /// # Errors
    /// [`RigError::OutOfRange`] if a cable would have to move faster than `cable_speed_max`.
    pub fn check_cable_step(
        &self,
        from: &[f64; 4],
        to: &[f64; 4],
        period: f64,
    ) -> Result<(), RigError> {
        for (a, b) in from.iter().zip(to) {
            let speed = (b - a).abs() / period;
            if speed.is_nan() || speed > 1.01 * self.cable_speed_max {
                return Err(RigError::OutOfRange {
                    what: "cable_speed",
                    value: speed,
                    reason: "a cable target step faster than the servos can follow",
                });
            }
        }
        Ok(())
    }

    /// Checks cable targets against the travel limit.
    ///
    /// # Errors
    /// [`RigError::OutOfRange`] for a non-finite target or one beyond `cable_max`.
    pub fn check_cables(&self, targets: &[f64; 4]) -> Result<(), RigError> {
        for &t in targets {
            if !(t.is_finite() && t.abs() <= self.cable_max) {
                return Err(RigError::OutOfRange {
                    what: "cable_target",
                    value: t,
                    reason: "beyond the cable travel limit",
                });
            }
        }
        Ok(())
    }
}

/// A rig the control loop drives. Implementations check every command against their
/// [`RigLimits`] before it reaches an actuator.
pub trait Rig: Send {
    /// What kind of rig this is, e.g. `sim`, `sim-drivers`, `socketcan:can0`.
    fn kind(&self) -> String;

    /// The limits this rig enforces.
    fn limits(&self) -> RigLimits;

    /// The geometry the rig's estimator and cable mapping assume.
    fn geometry(&self) -> RobotGeometry;

    /// What a user of this rig should know: what its devices lack (optional objects, a
    /// heartbeat consumer), what enable had to retry, what its protocol cannot do.
    fn notes(&self) -> Vec<String> {
        Vec::new()
    }

    /// A flag that, once set, makes the long calls ([`enable`](Self::enable)) give up early
    /// with [`RigError::Interrupted`] and the others return at once, so that a stop asked for
    /// meanwhile is executed without waiting for them.
    fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        let _ = flag;
    }

    /// How long one call may wait on the devices at most (a fraction of the control period).
    fn set_io_budget(&mut self, budget: Duration) {
        let _ = budget;
    }

    /// Between calls: takes in what the devices sent, sends what is due (heartbeats), and
    /// advances a stop in progress. Call it often (every few milliseconds) while nothing else
    /// runs.
    ///
    /// # Errors
    /// None so far; a rig may report a transport it cannot use any more.
    fn service(&mut self) -> Result<(), RigError> {
        Ok(())
    }

    /// The next event (faults, finished stops).
    fn poll_event(&mut self) -> Option<RigEvent> {
        None
    }

    /// Brings every device up (enabled, holding position); clears a previous stop.
    ///
    /// # Errors
    /// The first device that fails to come up.
    fn enable(&mut self) -> Result<(), RigError>;

    /// One control period with the joint rates `control = [θ̇, α̇]` (rad/s): cable targets by
    /// eq 29 from the estimated state, all four scaled down together if a cable would exceed
    /// the servo speed.
    ///
    /// # Errors
    /// A limit violation (nothing is sent), a device fault or timeout.
    fn apply(&mut self, control: [f64; 2], period: f64) -> Result<(), RigError>;

    /// One control period driving the cables to explicit targets (cm).
    ///
    /// # Errors
    /// A limit violation (nothing is sent), a device fault or timeout.
    fn command_cables(&mut self, targets: [f64; 4], period: f64) -> Result<(), RigError>;

    /// One control period holding the present targets (heartbeats, sensor reads go on).
    ///
    /// # Errors
    /// A device fault or timeout.
    fn idle(&mut self, period: f64) -> Result<(), RigError>;

    /// The rig's state now.
    ///
    /// # Errors
    /// A device fault or timeout.
    fn sample(&mut self) -> Result<RigSample, RigError>;

    /// Controlled stop: the targets become the present positions and are held.
    ///
    /// # Errors
    /// A device fault or timeout (the caller should then [`estop`](Self::estop)).
    fn stop(&mut self) -> Result<(), RigError>;

    /// Emergency stop: every actuator disabled at once, best effort on all of them even if
    /// one fails, a drive that does not confirm sent the next stronger stop; the rig refuses
    /// motion until [`enable`](Self::enable). Returns once the stop is sent (and, within the
    /// I/O budget, confirmed); the rest goes on in later calls and ends with a
    /// [`RigEvent::Stopped`].
    ///
    /// # Errors
    /// The first actuator that could not be reached (the others were still disabled).
    fn estop(&mut self) -> Result<(), RigError>;

    /// The stop after a device fault: every actuator stopped at once (quick stop where the
    /// protocol has one), escalated as [`estop`](Self::estop) is; the rig refuses motion until
    /// [`enable`](Self::enable).
    ///
    /// # Errors
    /// As [`estop`](Self::estop).
    fn fault_stop(&mut self) -> Result<(), RigError> {
        self.estop()
    }

    /// Whether the cables' zeros are known: the spool zeros in use put every cable at its
    /// straight-robot length. True for absolute encoders whose zeros the configuration holds
    /// ([`crate::select::RigConfig::absolute_encoders`]), after
    /// [`set_spool_zeros`](Self::set_spool_zeros) with `known` (commissioning,
    /// [`crate::commission`]), and for a simulation without power-up offsets (the default).
    /// A rig with relative encoders starts with its zeros unknown at every power-up (for the
    /// host: every time it is opened); a caller must not jog or run it until they are known.
    fn zero_known(&self) -> bool {
        true
    }

    /// The spools' zeros in use, motor turns (cables 1–4), where the rig has spools.
    fn spool_zeros(&self) -> Option<[f64; 4]> {
        None
    }

    /// Puts the spools' zeros (the motor position of each cable at its straight-robot length,
    /// turns) in place of the present ones. The drives hold where they are: the present
    /// targets and readings are re-expressed in the new zeros (a cable at the new zero reads
    /// 0 cm). `known`: whether these zeros are the robot's (commissioned) or provisional
    /// (commissioning measures from where the cables happen to be);
    /// [`zero_known`](Self::zero_known) says so from then on.
    ///
    /// # Errors
    /// [`RigError::Config`] for a rig without spools or a non-finite zero.
    fn set_spool_zeros(&mut self, zeros: [f64; 4], known: bool) -> Result<(), RigError> {
        let _ = (zeros, known);
        Err(RigError::Config(format!(
            "{}: the rig has no spools to zero",
            self.kind()
        )))
    }

    /// How the IMU sits on the robot, where the rig has one.
    fn imu_mounting(&self) -> Option<ImuMounting> {
        None
    }

    /// Puts `mounting` in place of the IMU mounting in use (a mounting correction found by
    /// commissioning); the estimator takes it from the next IMU reading.
    ///
    /// # Errors
    /// [`RigError::Config`] for a rig without an IMU.
    fn set_imu_mounting(&mut self, mounting: ImuMounting) -> Result<(), RigError> {
        let _ = mounting;
        Err(RigError::Config(format!(
            "{}: the rig has no IMU",
            self.kind()
        )))
    }
}

/// Cable targets for one period of `control` from the joint state `from`, by eq 29 integrated
/// exactly along the joint path, with all four increments scaled by one factor if a cable
/// would move faster than `speed_limit` (cm/s). Returns the targets and the scale.
#[must_use]
pub fn cable_targets_for(
    geometry: &RobotGeometry,
    from: JointState,
    start: [f64; 4],
    control: [f64; 2],
    period: f64,
    speed_limit: f64,
) -> ([f64; 4], f64) {
    let base = cable_length_changes(geometry, from);
    let end = cable_length_changes(
        geometry,
        JointState::new(
            from.theta + period * control[0],
            from.alpha + period * control[1],
        ),
    );
    let fastest = (0..4)
        .map(|i| (end[i] - base[i]).abs() / period)
        .fold(0.0, f64::max);
    let scale = if fastest > speed_limit {
        speed_limit / fastest
    } else {
        1.0
    };
    (
        core::array::from_fn(|i| start[i] + scale * (end[i] - base[i])),
        scale,
    )
}

/// The bend below which a rig does not use the estimated `α`, rad: four standard deviations of
/// the IMU's orientation error (where the estimators' bending-plane readings are fully faded
/// in), and at least 1 mrad.
#[must_use]
pub fn straight_theta(sensors: &SensorModel) -> f64 {
    (4.0 * sensors.orientation_noise).max(1e-3)
}

/// The bending plane a rig uses. Near the straight pose `α` means nothing (every `α` is the
/// same shape) and its estimate is noise: a robot that rested a second has drifted a hundredth
/// of a radian in some direction, and the estimator's `α` follows that. Used as is, it would
/// point the first bend (eq 29 from that `α`) and the controller's first moves in a random
/// direction. So below [`straight_theta`] the rig keeps its own `α`: 0 at the start (the
/// simulated plant's convention), carried on by the commanded `α̇`; above it, the estimate's
/// `α` on the `2π` branch nearest the held one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BendingPlane {
    straight: f64,
    alpha: f64,
}

impl BendingPlane {
    /// Holding `α = 0` below `straight` rad of bend.
    #[must_use]
    pub fn new(straight: f64) -> Self {
        Self {
            straight,
            alpha: 0.0,
        }
    }

    /// The bend below which `α` is held, rad.
    #[must_use]
    pub fn straight(&self) -> f64 {
        self.straight
    }

    /// Puts the rig's `α` into `estimate` (`[x, y, z, θ, α]`), following the estimate's own
    /// above the straight bend.
    pub fn apply_to(&mut self, estimate: &mut [f64; STATE_DIM]) {
        if estimate[3] >= self.straight {
            self.alpha = unwrap_angle(self.alpha, estimate[4]);
        }
        estimate[4] = self.alpha;
    }

    /// One period of `alpha_rate` (rad/s) commanded at bend `theta`: the held `α` moves with it.
    pub fn commanded(&mut self, theta: f64, alpha_rate: f64, period: f64) {
        if theta < self.straight {
            self.alpha += period * alpha_rate;
        }
    }
}

/// The pure simulation: the core's [`SimulatedPlant`] with its own estimator, no bus. Its
/// bending plane near the straight pose is the rig's own ([`BendingPlane`]), as on the drivers'
/// rig.
#[derive(Clone, Debug)]
pub struct PlantRig {
    plant: SimulatedPlant,
    limits: RigLimits,
    enabled: bool,
    plane: BendingPlane,
}

impl PlantRig {
    /// A rig simulated by `config` for a controller that assumes `geometry`; `seed` draws the
    /// noise.
    ///
    /// # Errors
    /// [`RigError::Config`] for a configuration the core refuses.
    pub fn new(config: &PlantConfig, geometry: RobotGeometry, seed: u64) -> Result<Self, RigError> {
        let plant = SimulatedPlant::new(config, geometry, seed)
            .map_err(|e| RigError::Config(e.to_string()))?;
        let limits = RigLimits::for_robot(&geometry, config.servo.cable_speed_limit());
        Ok(Self {
            plant,
            limits,
            enabled: false,
            plane: BendingPlane::new(straight_theta(&config.imu.sensor_model())),
        })
    }

    /// The estimate, with the rig's bending plane.
    fn estimate(&mut self) -> [f64; STATE_DIM] {
        let mut estimate = self.plant.measurement();
        self.plane.apply_to(&mut estimate);
        estimate
    }

    /// The plant.
    #[must_use]
    pub fn plant(&self) -> &SimulatedPlant {
        &self.plant
    }

    fn require_enabled(&self) -> Result<(), RigError> {
        if self.enabled {
            Ok(())
        } else {
            Err(RigError::State {
                device: "simulated rig".into(),
                what: "not enabled (stopped by an e-stop, or never enabled)".into(),
            })
        }
    }
}

/// Checks a control period is in (0, 1] s.
///
/// # Errors
/// [`RigError::OutOfRange`] otherwise.
pub fn check_period(period: f64) -> Result<(), RigError> {
    if period.is_finite() && period > 0.0 && period <= 1.0 {
        Ok(())
    } else {
        Err(RigError::OutOfRange {
            what: "period",
            value: period,
            reason: "must be in (0, 1] s",
        })
    }
}

impl Rig for PlantRig {
    fn kind(&self) -> String {
        "sim".into()
    }

    fn limits(&self) -> RigLimits {
        self.limits
    }

    fn geometry(&self) -> RobotGeometry {
        *self.plant.nominal_geometry()
    }

    fn enable(&mut self) -> Result<(), RigError> {
        self.enabled = true;
        Ok(())
    }

    fn apply(&mut self, control: [f64; 2], period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.limits.check_control(control)?;
        self.require_enabled()?;
        let m = self.estimate();
        if m[3] + period * control[0] > self.limits.theta_max {
            return Err(RigError::OutOfRange {
                what: "theta",
                value: m[3] + period * control[0],
                reason: "the command would bend past theta_max",
            });
        }
        let scale = self
            .plant
            .advance_from(JointState::new(m[3], m[4]), control, period);
        self.plane.commanded(m[3], scale * control[1], period);
        Ok(())
    }

    fn command_cables(&mut self, targets: [f64; 4], period: f64) -> Result<(), RigError> {
        check_period(period)?;
        self.limits.check_cables(&targets)?;
        self.limits
            .check_cable_step(&self.plant.servo_targets(), &targets, period)?;
        self.require_enabled()?;
        self.plant.advance_cable_targets(targets, period);
        Ok(())
    }

    fn idle(&mut self, period: f64) -> Result<(), RigError> {
        check_period(period)?;
        let hold = if self.enabled {
            self.plant.servo_targets()
        } else {
            // Disabled motors: the spools stay where they are.
            self.plant.encoder_readings()
        };
        self.plant.advance_cable_targets(hold, period);
        Ok(())
    }

    fn sample(&mut self) -> Result<RigSample, RigError> {
        let speeds = self.plant.servo_speeds();
        let spool = crate::servo::Spool::default();
        let encoders = self.plant.encoder_readings();
        Ok(RigSample {
            time: self.plant.time(),
            estimate: self.estimate(),
            truth: Some(self.plant.state()),
            cables: encoders,
            cable_targets: self.plant.servo_targets(),
            servos: core::array::from_fn(|i| ServoReading {
                position: spool.turns(encoders[i]),
                speed: spool.motor_speed(speeds[i]),
                current: None,
                torque: None,
                enabled: self.enabled,
                alarms: 0,
            }),
            imu: None,
            imu_age: None,
            imu_stale: false,
            health: RigHealth::default(),
        })
    }

    fn stop(&mut self) -> Result<(), RigError> {
        let here = self.plant.encoder_readings();
        self.plant.advance_cable_targets(here, 1e-6);
        Ok(())
    }

    fn estop(&mut self) -> Result<(), RigError> {
        self.enabled = false;
        let here = self.plant.encoder_readings();
        self.plant.advance_cable_targets(here, 1e-6);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plant_rig_moves_holds_and_refuses_after_estop() {
        let geometry = RobotGeometry::default();
        let mut rig = PlantRig::new(&PlantConfig::lab(), geometry, 3).unwrap();
        assert!(rig.apply([0.5, 0.0], 0.05).is_err(), "not enabled yet");
        rig.enable().unwrap();
        for _ in 0..20 {
            rig.apply([0.5, 0.2], 0.05).unwrap();
        }
        let s = rig.sample().unwrap();
        assert!(s.truth.unwrap()[3] > 0.3, "{s:?}");
        assert!(rig.apply([11.0, 0.0], 0.05).is_err(), "rate limit");
        assert!(rig.command_cables([99.0, 0.0, 0.0, 0.0], 0.05).is_err());
        let t = rig.sample().unwrap().cable_targets;
        assert!(
            rig.command_cables([t[0] + 1.2, t[1], t[2], t[3]], 0.05)
                .is_err(),
            "1.2 cm in 50 ms (24 cm/s) is faster than the servos (20.9 cm/s)"
        );
        rig.estop().unwrap();
        assert!(rig.apply([0.1, 0.0], 0.05).is_err());
        let before = rig.sample().unwrap().truth.unwrap()[3];
        for _ in 0..10 {
            rig.idle(0.05).unwrap();
        }
        let after = rig.sample().unwrap().truth.unwrap()[3];
        assert!((after - before).abs() < 0.02, "{before} → {after}");
    }

    #[test]
    fn targets_scale_to_the_servo_speed() {
        let g = RobotGeometry::default();
        let from = JointState::new(0.5, 0.0);
        let (t, scale) = cable_targets_for(&g, from, [0.0; 4], [2.0, 0.0], 0.1, 1.0);
        assert!(scale < 1.0);
        let fastest = t.iter().map(|x| x.abs()).fold(0.0, f64::max) / 0.1;
        assert!((fastest - 1.0).abs() < 1e-9, "{fastest}");
    }
}
