//! Choosing and opening a rig from a command-line spec and a configuration: the one place that
//! knows the kinds of rig.
//!
//! | spec | what it opens |
//! |---|---|
//! | `sim` | simulated devices on two virtual buses (servos, IMU), moved in real time by the plant, driven through the same drivers as the robot |
//! | `sim:commissioning` | the same, come up as a real rig with relative encoders does: slack cables, encoders at arbitrary positions, its zeros unknown until commissioned; the drives report the current that holds their cable's tension ([`SimOptions::commissioning`]) |
//! | `plant` | the core's simulated plant directly, no drivers (the pure simulation) |
//! | `socketcan:SERVO_IF[,IMU_IF]` | the robot PC's SocketCAN interfaces (default IMU interface `can1`; give the same name twice for one shared bus) |
//! | `socketcand:HOST:PORT:SERVO_BUS[,IMU_BUS]` | the buses of a socketcand host (`cdcr-socketcand --sim` serves a simulated rig this way) |

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::{DisturbanceConfig, PlantConfig};

use crate::bus::socketcan::SocketCanBus;
use crate::bus::socketcand::{SocketcandClient, parse_target};
use crate::bus::{CanBus, VirtualBus};
use crate::commission::CommissionConfig;
use crate::driver_rig::{Clock, DriverRig, DriverRigConfig, HostHeartbeat, Pacing, RigBuses};
use crate::error::RigError;
use crate::imu::ImuMounting;
use crate::imu::mti::{MtiConfig, MtiReceiver};
use crate::rig::{PlantRig, Rig, RigEvent, RigLimits, RigSample};
use crate::servo::cia402::{Cia402Config, Cia402Drive};
use crate::servo::sca::{ScaConfig, ScaDrive};
use crate::servo::{ServoDriver, Spool};
use crate::sim::cables::{CableMechanics, PowerUp};
use crate::sim::cia402_drive::SimCia402Drive;
use crate::sim::mti::SimMti;
use crate::sim::rig::{SimRig, SimRigRunner};
use crate::sim::sca_servo::SimScaServo;

/// Which protocol the four servos speak.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ServoProtocol {
    /// INNFOS/Mintasca SCA (the paper's QDD-NU80-6).
    #[default]
    Sca,
    /// CiA 402 profile position mode over CANopen SDO.
    Cia402,
}

/// Everything about the rig that is not the transport. Every field has a default: the lab
/// rig of `docs/rig.md`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// The servos' protocol.
    pub servo: ServoProtocol,
    /// The servos' ids (SCA actuator ids, or CiA 402 node ids), cables 1–4.
    pub servo_ids: [u8; 4],
    /// SCA settings (the id is taken from `servo_ids`).
    pub sca: ScaConfig,
    /// CiA 402 settings (the node id is taken from `servo_ids`).
    pub cia402: Cia402Config,
    /// The MTi's CAN output.
    pub imu: MtiConfig,
    /// Cable `i`'s spool; its `zero` is what commissioning stores (`cdcr-rig commission`).
    pub spools: [Spool; 4],
    /// Whether the motors' encoders keep their position through a power cycle (absolute,
    /// multi-turn), so that the spool zeros stored here hold from the start. Default false:
    /// the rig's zeros are unknown at every start until it is commissioned, and the bridge
    /// refuses jogs and runs until then. The `sim` rig ignores it (its zeros are known unless
    /// `sim:commissioning`). The QDD-NU80-6 has a multi-turn absolute encoder (±127 turns):
    /// once commissioned, an SCA rig can set this, until its cables are re-hooked.
    pub absolute_encoders: bool,
    /// Each cable's largest drive current during every run, A (in magnitude; the
    /// torque-producing current where a CiA 402 drive reports torque 0x6077): beyond it the
    /// rig stops every drive with an `over_current` fault. `None` (default): not watched.
    pub current_limits: Option<[f64; 4]>,
    /// How the MTi sits on the end disk; commissioning stores its mounting correction here.
    pub imu_mounting: ImuMounting,
    /// Commissioning's pretension, thresholds and tolerances ([`CommissionConfig`]).
    pub commission: CommissionConfig,
    /// The plant preset (`ideal`, `lab`, `lab-ekf`): the estimator and IMU figures the host
    /// uses, and the robot a `sim` rig simulates.
    pub plant: String,
    /// Seed of a simulated rig's noise.
    pub seed: u64,
    /// How long a SocketCAN or socketcand connection may take to open, ms.
    pub connect_timeout_ms: u64,
    /// Added to every reply, heartbeat and staleness timeout when the bus is reached through
    /// socketcand, ms: TCP and the daemon's polling add latency a local bus does not have.
    pub socketcand_extra_timeout_ms: u64,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            servo: ServoProtocol::Sca,
            servo_ids: [1, 2, 3, 4],
            sca: ScaConfig::default(),
            cia402: Cia402Config::default(),
            imu: MtiConfig::default(),
            spools: [Spool::default(); 4],
            absolute_encoders: false,
            current_limits: None,
            imu_mounting: ImuMounting::default(),
            commission: CommissionConfig::default(),
            plant: "lab".into(),
            seed: 1,
            connect_timeout_ms: 2000,
            socketcand_extra_timeout_ms: 30,
        }
    }
}

impl RigConfig {
    /// This configuration with `extra` ms added to every device timeout.
    #[must_use]
    pub fn with_extra_timeouts(&self, extra: u64) -> Self {
        let mut c = self.clone();
        c.sca.reply_timeout_ms += extra;
        c.sca.heartbeat_timeout_ms += extra;
        c.sca.power_timeout_ms += extra;
        c.cia402.sdo_timeout_ms += extra;
        c.cia402.state_timeout_ms += extra;
        c.cia402.heartbeat_timeout_ms += extra;
        c.imu.staleness_limit_ms += extra;
        c.imu.silence_limit_ms += extra;
        c
    }

    /// The plant preset.
    ///
    /// # Errors
    /// [`RigError::Config`] for an unknown preset.
    pub fn plant_config(&self) -> Result<PlantConfig, RigError> {
        PlantConfig::preset(&self.plant).ok_or_else(|| {
            RigError::Config(format!(
                "unknown plant preset {:?} (known: {})",
                self.plant,
                PlantConfig::PRESETS.join(", ")
            ))
        })
    }

    /// The host side of the rig.
    ///
    /// # Errors
    /// [`RigError::Config`] for an unknown preset.
    pub fn driver_config(&self) -> Result<DriverRigConfig, RigError> {
        let plant = self.plant_config()?;
        let (host_heartbeat, notes) = match self.servo {
            ServoProtocol::Sca => (
                None,
                vec![
                    "SCA: the protocol has no communication watchdog in the actuator: if the \
                     robot PC dies or freezes, the actuators hold their last target until \
                     power is cut (docs/rig.md)"
                        .to_owned(),
                ],
            ),
            ServoProtocol::Cia402 => (
                (self.cia402.host_heartbeat_ms > 0).then_some(HostHeartbeat {
                    node: self.cia402.host_node_id,
                    period_ms: self.cia402.host_heartbeat_ms,
                }),
                Vec::new(),
            ),
        };
        Ok(DriverRigConfig {
            spools: self.spools,
            mounting: self.imu_mounting,
            absolute_encoders: self.absolute_encoders,
            current_limits: self.current_limits,
            host_heartbeat,
            notes,
            ..DriverRigConfig::for_plant(&plant, RobotGeometry::default())
        })
    }

    /// Servo `i`'s sans-IO driver.
    fn servo_driver(&self, i: usize) -> Result<Box<dyn ServoDriver>, RigError> {
        let id = self.servo_ids[i];
        Ok(match self.servo {
            ServoProtocol::Sca => Box::new(ScaDrive::new(ScaConfig {
                id: u32::from(id),
                ..self.sca.clone()
            })?),
            ServoProtocol::Cia402 => Box::new(Cia402Drive::new(Cia402Config {
                node_id: id,
                ..self.cia402.clone()
            })?),
        })
    }

    /// Checks the ids are distinct and the spools physical.
    ///
    /// # Errors
    /// [`RigError::Config`].
    pub fn validate(&self) -> Result<(), RigError> {
        for (i, a) in self.servo_ids.iter().enumerate() {
            if self.servo_ids[..i].contains(a) {
                return Err(RigError::Config(format!("servo id {a} is used twice")));
            }
        }
        for s in &self.spools {
            s.validate()?;
        }
        if let Some(limits) = self.current_limits
            && let Some(bad) = limits.iter().find(|l| !(l.is_finite() && **l > 0.0))
        {
            return Err(RigError::Config(format!(
                "current limit {bad} A must be positive"
            )));
        }
        self.commission.validate()?;
        self.imu.validate()?;
        self.plant_config().map(|_| ())
    }
}

/// A parsed rig spec.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RigSpec {
    /// Simulated devices on virtual buses, through the drivers; `commissioning`: come up as a
    /// rig with relative encoders (`sim:commissioning`, [`SimOptions::commissioning`]).
    Sim {
        /// Slack cables, arbitrary encoder readings, zeros unknown, currents reported.
        commissioning: bool,
    },
    /// The pure simulation.
    Plant,
    /// SocketCAN interfaces.
    SocketCan {
        /// The servos' interface.
        servo: String,
        /// The IMU's interface.
        imu: String,
    },
    /// Buses on a socketcand host.
    Socketcand {
        /// `HOST:PORT`.
        addr: String,
        /// The servos' bus.
        servo: String,
        /// The IMU's bus.
        imu: String,
    },
}

fn split_buses(buses: &str) -> Result<(String, String), RigError> {
    let mut parts = buses.split(',');
    let servo = parts.next().unwrap_or_default().trim().to_string();
    let imu = parts.next().map_or("can1", str::trim).to_string();
    if servo.is_empty() || imu.is_empty() || parts.next().is_some() {
        return Err(RigError::Config(format!(
            "bus list {buses:?} must be SERVO_BUS or SERVO_BUS,IMU_BUS"
        )));
    }
    Ok((servo, imu))
}

impl RigSpec {
    /// Parses `sim`, `sim:commissioning`, `plant`, `socketcan:IF[,IF]` or
    /// `socketcand:HOST:PORT:BUS[,BUS]`.
    ///
    /// # Errors
    /// [`RigError::Config`] naming what is wrong.
    pub fn parse(spec: &str) -> Result<Self, RigError> {
        if spec == "sim" {
            return Ok(Self::Sim {
                commissioning: false,
            });
        }
        if let Some(option) = spec.strip_prefix("sim:") {
            return match option {
                "commissioning" => Ok(Self::Sim {
                    commissioning: true,
                }),
                _ => Err(RigError::Config(format!(
                    "unknown simulated rig option {option:?} in {spec:?}: expected \
                     sim:commissioning"
                ))),
            };
        }
        if spec == "plant" {
            return Ok(Self::Plant);
        }
        if let Some(rest) = spec.strip_prefix("socketcan:") {
            let (servo, imu) = split_buses(rest)?;
            return Ok(Self::SocketCan { servo, imu });
        }
        if let Some(rest) = spec.strip_prefix("socketcand:") {
            let (addr, buses) = match rest.rsplit_once(':') {
                Some((addr, buses)) if buses.contains(',') => (addr.to_string(), buses.to_string()),
                _ => parse_target(rest).map_err(|e| RigError::Config(e.to_string()))?,
            };
            let (servo, imu) = split_buses(&buses)?;
            return Ok(Self::Socketcand { addr, servo, imu });
        }
        Err(RigError::Config(format!(
            "unknown rig {spec:?}: expected sim, sim:commissioning, plant, socketcan:IF[,IF] \
             or socketcand:HOST:PORT:BUS[,BUS]"
        )))
    }
}

/// Builds the simulated rig a `sim` spec and `cdcr-socketcand --sim` serve: the plant of
/// `config`, its four servos on `servo_bus` and the MTi on `imu_bus`.
///
/// # Errors
/// [`RigError::Config`] for an invalid configuration.
pub fn simulated_devices(
    config: &RigConfig,
    servo_bus: &VirtualBus,
    imu_bus: &VirtualBus,
) -> Result<SimRig, RigError> {
    simulated_devices_without(config, servo_bus, imu_bus, &[])
}

/// As [`simulated_devices`], with simulated CiA 402 drives that lack the objects `without`
/// (e.g. 0x606C, optional in profile position mode).
///
/// # Errors
/// [`RigError::Config`] for an invalid configuration.
pub fn simulated_devices_without(
    config: &RigConfig,
    servo_bus: &VirtualBus,
    imu_bus: &VirtualBus,
    without: &[u16],
) -> Result<SimRig, RigError> {
    let options = SimOptions {
        without: without.to_vec(),
        ..SimOptions::default()
    };
    simulated_devices_with(config, servo_bus, imu_bus, &options)
}

/// How a simulated rig differs from the lab rig of `docs/rig.md` (whose devices the default
/// builds).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SimOptions {
    /// CiA 402 objects the simulated drives lack (e.g. 0x606C).
    pub without: Vec<u16>,
    /// Whether the simulated CiA 402 drives have torque actual 0x6077.
    pub torque_actual: bool,
    /// The motor rated current the simulated CiA 402 drives report in 0x6075 (and scale
    /// 0x6077/0x6078 by), mA, when the configuration gives none (`None`: 10 A).
    pub rated_current_ma: Option<u32>,
    /// The cables' tension and the drives' currents ([`SimRig::set_mechanics`]); `None`: every
    /// current reads 0.
    pub mechanics: Option<CableMechanics>,
    /// How the rig comes up ([`SimRig::power_up`]): slack cables, encoders reading anything,
    /// and the host's zeros unknown until commissioned. `None`: taut at the straight pose, each
    /// encoder at its configured zero there, the zeros known (absolute encoders).
    pub power_up: Option<PowerUp>,
    /// The MTi's axes in the end disk's frame (mounted askew); `None`: aligned.
    pub imu_tilt: Option<nalgebra::UnitQuaternion<f64>>,
    /// The robot the devices simulate, in place of the configuration's plant preset (whose
    /// estimator and IMU figures the host still uses).
    pub plant: Option<PlantConfig>,
    /// Whether the simulated robot leaves out its plant's slow drift (the `lab` preset's
    /// 0.02 cm of shape below 0.1 Hz: up to 2° of bend, whatever the cables' tensions, for the
    /// controllers to fight), so that its straight pose is its tensions'.
    pub without_drift: bool,
}

impl SimOptions {
    /// The `sim:commissioning` rig: slack and encoder readings drawn from `seed`
    /// ([`PowerUp::drawn`]), the default [`CableMechanics`], CiA 402 drives with 0x6077 and a
    /// 2 A rated current (2 mA a count of 0x6077/0x6078), and no drift.
    #[must_use]
    pub fn commissioning(seed: u64) -> Self {
        Self {
            torque_actual: true,
            rated_current_ma: Some(2000),
            mechanics: Some(CableMechanics::default()),
            power_up: Some(PowerUp::drawn(seed)),
            without_drift: true,
            ..Self::default()
        }
    }
}

/// As [`simulated_devices`], differing as `options` say.
///
/// # Errors
/// [`RigError::Config`] for an invalid configuration or options.
pub fn simulated_devices_with(
    config: &RigConfig,
    servo_bus: &VirtualBus,
    imu_bus: &VirtualBus,
    options: &SimOptions,
) -> Result<SimRig, RigError> {
    config.validate()?;
    let mut plant = match &options.plant {
        Some(p) => p.clone(),
        None => config.plant_config()?,
    };
    if options.without_drift {
        plant.disturbance = DisturbanceConfig::none();
    }
    let mut sim = SimRig::new(
        &plant,
        RobotGeometry::default(),
        config.seed,
        servo_bus.clone(),
        imu_bus.clone(),
    )?;
    for (i, &id) in config.servo_ids.iter().enumerate() {
        match config.servo {
            ServoProtocol::Sca => {
                let c = ScaConfig {
                    id: u32::from(id),
                    ..config.sca.clone()
                };
                sim.add_servo(SimScaServo::new(&c), config.spools[i])?;
            }
            ServoProtocol::Cia402 => {
                let c = Cia402Config {
                    node_id: id,
                    rated_current_ma: config.cia402.rated_current_ma.or(options.rated_current_ma),
                    ..config.cia402.clone()
                };
                let mut drive = SimCia402Drive::new(&c).without(&options.without);
                if options.torque_actual {
                    drive = drive.with_torque_actual();
                }
                sim.add_servo(drive, config.spools[i])?;
            }
        }
    }
    let mut mti = SimMti::new(&config.imu);
    if let Some(tilt) = options.imu_tilt {
        mti = mti.mounted(tilt);
    }
    sim.set_imu(mti);
    if let Some(mechanics) = options.mechanics {
        sim.set_mechanics(mechanics)?;
    }
    if let Some(power_up) = &options.power_up {
        sim.power_up(power_up)?;
    }
    Ok(sim)
}

/// The drivers of `config` on a servo bus and an IMU bus (the same bus if `imu_bus` is
/// `None`), timed by `clock`.
///
/// # Errors
/// [`RigError::Config`] for an invalid configuration.
pub fn driver_rig(
    kind: impl Into<String>,
    config: &RigConfig,
    servo_bus: Box<dyn CanBus>,
    imu_bus: Option<Box<dyn CanBus>>,
    clock: Clock,
    pacing: Pacing,
) -> Result<DriverRig, RigError> {
    config.validate()?;
    let servos = (0..4)
        .map(|i| config.servo_driver(i))
        .collect::<Result<Vec<_>, _>>()?;
    let imu = MtiReceiver::new(
        config.imu.clone(),
        Duration::from_secs_f64(clock().max(0.0)),
    )?;
    DriverRig::new(
        kind,
        RigBuses {
            servo: servo_bus,
            imu: imu_bus,
        },
        servos,
        imu,
        config.driver_config()?,
        clock,
        pacing,
    )
}

fn wall_clock() -> Clock {
    let start = Instant::now();
    Box::new(move || start.elapsed().as_secs_f64())
}

/// The `sim` rig: the drivers, talking to simulated devices that a thread moves in real time
/// ([`open`](Self::open)) or that the caller advances ([`lockstep`](Self::lockstep),
/// deterministic). Its samples carry the simulation's true state.
pub struct SimulatedDriverRig {
    inner: DriverRig,
    sim: Arc<Mutex<SimRig>>,
    runner: Option<SimRigRunner>,
}

/// How finely [`SimulatedDriverRig::advance`] steps the devices' time, s: fine enough for the
/// IMU's 100 Hz output and the drives' heartbeats.
pub const DEVICE_STEP: f64 = 1e-3;

impl SimulatedDriverRig {
    fn build(config: &RigConfig, pacing: Pacing, options: &SimOptions) -> Result<Self, RigError> {
        let servo_bus = VirtualBus::new();
        let imu_bus = VirtualBus::new();
        let sim = simulated_devices_with(config, &servo_bus, &imu_bus, options)?;
        let clock = sim.clock();
        // Without a power-up the simulated encoders read their zeros at the straight pose:
        // absolute encoders, whatever the configuration says.
        let host = RigConfig {
            absolute_encoders: options.power_up.is_none(),
            ..config.clone()
        };
        let kind = if options.power_up.is_some() {
            "sim:commissioning"
        } else {
            "sim"
        };
        let inner = driver_rig(
            kind,
            &host,
            Box::new(servo_bus.endpoint()),
            Some(Box::new(imu_bus.endpoint())),
            Box::new(clock),
            pacing,
        )?;
        Ok(Self {
            inner,
            sim: Arc::new(Mutex::new(sim)),
            runner: None,
        })
    }

    /// Opens it with the devices moving in real time on their own thread.
    ///
    /// # Errors
    /// [`RigError::Config`] for an invalid configuration.
    pub fn open(config: &RigConfig) -> Result<Self, RigError> {
        Self::open_with(config, &SimOptions::default())
    }

    /// Opens it as [`open`](Self::open) does, the devices differing as `options` say.
    ///
    /// # Errors
    /// [`RigError::Config`] for an invalid configuration or options.
    pub fn open_with(config: &RigConfig, options: &SimOptions) -> Result<Self, RigError> {
        let mut rig = Self::build(config, Pacing::RealTime, options)?;
        rig.runner = Some(SimRigRunner::start(
            Arc::clone(&rig.sim),
            Duration::from_millis(1),
        )?);
        Ok(rig)
    }

    /// Opens it with the devices' time standing still until [`advance`](Self::advance).
    ///
    /// # Errors
    /// [`RigError::Config`] for an invalid configuration.
    pub fn lockstep(config: &RigConfig) -> Result<Self, RigError> {
        Self::lockstep_with(config, &SimOptions::default())
    }

    /// Opens it as [`lockstep`](Self::lockstep) does, the devices differing as `options` say.
    ///
    /// # Errors
    /// [`RigError::Config`] for an invalid configuration or options.
    pub fn lockstep_with(config: &RigConfig, options: &SimOptions) -> Result<Self, RigError> {
        Self::build(config, Pacing::Lockstep, options)
    }

    /// Advances a lockstep rig's devices by `period` s in steps of about [`DEVICE_STEP`]
    /// (does nothing while a real-time thread moves them).
    pub fn advance(&self, period: f64) {
        if self.runner.is_none() {
            self.sim
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .run_for(period, DEVICE_STEP);
        }
    }

    /// The simulated rig (the true state, fault injection).
    #[must_use]
    pub fn simulation(&self) -> &Arc<Mutex<SimRig>> {
        &self.sim
    }

    /// The drivers' side.
    #[must_use]
    pub fn drivers(&self) -> &DriverRig {
        &self.inner
    }
}

impl Rig for SimulatedDriverRig {
    fn kind(&self) -> String {
        self.inner.kind()
    }
    fn limits(&self) -> RigLimits {
        self.inner.limits()
    }
    fn geometry(&self) -> RobotGeometry {
        self.inner.geometry()
    }
    fn notes(&self) -> Vec<String> {
        self.inner.notes()
    }
    fn set_interrupt(&mut self, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) {
        self.inner.set_interrupt(flag);
    }
    fn set_io_budget(&mut self, budget: Duration) {
        self.inner.set_io_budget(budget);
    }
    fn service(&mut self) -> Result<(), RigError> {
        self.inner.service()
    }
    fn poll_event(&mut self) -> Option<RigEvent> {
        self.inner.poll_event()
    }
    fn enable(&mut self) -> Result<(), RigError> {
        self.inner.enable()
    }
    fn apply(&mut self, control: [f64; 2], period: f64) -> Result<(), RigError> {
        self.inner.apply(control, period)
    }
    fn command_cables(&mut self, targets: [f64; 4], period: f64) -> Result<(), RigError> {
        self.inner.command_cables(targets, period)
    }
    fn idle(&mut self, period: f64) -> Result<(), RigError> {
        self.inner.idle(period)
    }
    fn sample(&mut self) -> Result<RigSample, RigError> {
        let mut s = self.inner.sample()?;
        s.truth = Some(
            self.sim
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .truth(),
        );
        Ok(s)
    }
    fn stop(&mut self) -> Result<(), RigError> {
        self.inner.stop()
    }
    fn estop(&mut self) -> Result<(), RigError> {
        self.inner.estop()
    }
    fn fault_stop(&mut self) -> Result<(), RigError> {
        self.inner.fault_stop()
    }
    fn zero_known(&self) -> bool {
        self.inner.zero_known()
    }
    fn spool_zeros(&self) -> Option<[f64; 4]> {
        self.inner.spool_zeros()
    }
    fn set_spool_zeros(&mut self, zeros: [f64; 4], known: bool) -> Result<(), RigError> {
        self.inner.set_spool_zeros(zeros, known)
    }
    fn imu_mounting(&self) -> Option<ImuMounting> {
        self.inner.imu_mounting()
    }
    fn set_imu_mounting(&mut self, mounting: ImuMounting) -> Result<(), RigError> {
        self.inner.set_imu_mounting(mounting)
    }
}

/// The drivers on real buses opened by `open_bus`: the servos' bus, and the IMU's unless it is
/// the same one; timed by the wall clock.
fn hardware_rig(
    kind: String,
    config: &RigConfig,
    servo: &str,
    imu: &str,
    open_bus: impl Fn(&str) -> Result<Box<dyn CanBus>, RigError>,
) -> Result<DriverRig, RigError> {
    let servo_bus = open_bus(servo)?;
    let imu_bus = if imu == servo {
        None
    } else {
        Some(open_bus(imu)?)
    };
    driver_rig(
        kind,
        config,
        servo_bus,
        imu_bus,
        wall_clock(),
        Pacing::RealTime,
    )
}

/// Opens the rig `spec` names, configured by `config`.
///
/// # Errors
/// [`RigError::Config`] for a bad spec or configuration; [`RigError::Bus`] if an interface or
/// host cannot be opened.
///
/// ```
/// use cdcr_rig::select::{RigConfig, open};
///
/// // The simulated rig: SCA servos and an MTi on virtual buses, behind the real drivers.
/// let mut rig = open("sim", &RigConfig::default()).unwrap();
/// assert!(rig.zero_known(), "the simulation knows where its cables are");
/// rig.enable().unwrap();
/// // Bend a little (θ̇ = 0.2 rad/s) for a few periods of 20 ms, then hold and stop.
/// for _ in 0..5 {
///     rig.apply([0.2, 0.0], 0.02).unwrap();
/// }
/// let sample = rig.sample().unwrap();
/// assert!(sample.estimate[3] >= 0.0 && sample.servos.iter().all(|s| s.enabled));
/// rig.stop().unwrap();
///
/// // One that comes up as a real rig with relative encoders does: commission it first.
/// let slack = open("sim:commissioning", &RigConfig::default()).unwrap();
/// assert!(!slack.zero_known());
/// // And a spec this crate does not know.
/// assert!(open("robot", &RigConfig::default()).is_err());
/// ```
pub fn open(spec: &str, config: &RigConfig) -> Result<Box<dyn Rig>, RigError> {
    config.validate()?;
    let timeout = Duration::from_millis(config.connect_timeout_ms);
    Ok(match RigSpec::parse(spec)? {
        RigSpec::Plant => Box::new(PlantRig::new(
            &config.plant_config()?,
            RobotGeometry::default(),
            config.seed,
        )?),
        RigSpec::Sim { commissioning } => Box::new(SimulatedDriverRig::open_with(
            config,
            &if commissioning {
                SimOptions::commissioning(config.seed)
            } else {
                SimOptions::default()
            },
        )?),
        RigSpec::SocketCan { servo, imu } => Box::new(hardware_rig(
            format!("socketcan:{servo},{imu}"),
            config,
            &servo,
            &imu,
            |bus| Ok(Box::new(SocketCanBus::open(bus)?)),
        )?),
        RigSpec::Socketcand { addr, servo, imu } => Box::new(hardware_rig(
            format!("socketcand:{addr}:{servo},{imu}"),
            &config.with_extra_timeouts(config.socketcand_extra_timeout_ms),
            &servo,
            &imu,
            |bus| Ok(Box::new(SocketcandClient::connect(&addr, bus, timeout)?)),
        )?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        assert_eq!(
            RigSpec::parse("sim").unwrap(),
            RigSpec::Sim {
                commissioning: false
            }
        );
        assert_eq!(
            RigSpec::parse("sim:commissioning").unwrap(),
            RigSpec::Sim {
                commissioning: true
            }
        );
        assert_eq!(
            RigSpec::parse("socketcan:can0").unwrap(),
            RigSpec::SocketCan {
                servo: "can0".into(),
                imu: "can1".into()
            }
        );
        assert_eq!(
            RigSpec::parse("socketcand:10.0.0.2:29536:can0").unwrap(),
            RigSpec::Socketcand {
                addr: "10.0.0.2:29536".into(),
                servo: "can0".into(),
                imu: "can1".into()
            }
        );
        assert_eq!(
            RigSpec::parse("socketcand:[::1]:29536:can0,can0").unwrap(),
            RigSpec::Socketcand {
                addr: "[::1]:29536".into(),
                servo: "can0".into(),
                imu: "can0".into()
            }
        );
        for bad in [
            "",
            "simulator",
            "sim:x",
            "sim:",
            "socketcan:",
            "socketcand:host:can0",
            "socketcan:a,b,c",
        ] {
            assert!(RigSpec::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn configs_are_checked() {
        let c = RigConfig {
            servo_ids: [1, 2, 2, 4],
            ..RigConfig::default()
        };
        assert!(c.validate().is_err());
        let c = RigConfig {
            plant: "moon".into(),
            ..RigConfig::default()
        };
        assert!(c.validate().is_err());
        let json = r#"{"servo":"cia402","servo_ids":[5,6,7,8]}"#;
        let c: RigConfig = serde_json::from_str(json).unwrap();
        assert_eq!(c.servo, ServoProtocol::Cia402);
        assert!(serde_json::from_str::<RigConfig>(r#"{"servos":"sca"}"#).is_err());
    }

    #[test]
    fn the_sim_rig_moves_in_real_time_through_its_drivers() {
        for servo in [ServoProtocol::Sca, ServoProtocol::Cia402] {
            let config = RigConfig {
                servo,
                ..RigConfig::default()
            };
            let mut rig = open("sim", &config).unwrap();
            assert_eq!(rig.kind(), "sim");
            assert!(rig.apply([0.5, 0.0], 0.05).is_err(), "not enabled");
            rig.enable().unwrap();
            for _ in 0..10 {
                rig.apply([1.0, 0.0], 0.05).unwrap();
                std::thread::sleep(Duration::from_millis(50));
            }
            let s = rig.sample().unwrap();
            let truth = s.truth.unwrap();
            assert!(truth[3] > 0.2, "{servo:?} bent: {s:?}");
            assert!((s.estimate[3] - truth[3]).abs() < 0.1, "{s:?}");
            assert!(s.servos.iter().all(|r| r.enabled), "{s:?}");
            rig.estop().unwrap();
            assert!(
                rig.apply([0.5, 0.0], 0.05).is_err(),
                "latched until enabled"
            );
            let s = rig.sample().unwrap();
            assert!(s.servos.iter().all(|r| !r.enabled), "{s:?}");
        }
    }

    #[test]
    fn the_commissioning_fields_parse_and_are_checked() {
        let json = r#"{"absolute_encoders": true, "current_limits": [2, 2, 2.5, 2],
            "imu_mounting": {"base_from_reference": [1, 0, 0, 0],
                             "disk_from_sensor": [0.6, 0.8, 0, 0]},
            "commission": {"pretension_a": 0.3}}"#;
        let c: RigConfig = serde_json::from_str(json).unwrap();
        c.validate().unwrap();
        assert!(c.absolute_encoders);
        assert_eq!(c.current_limits, Some([2.0, 2.0, 2.5, 2.0]));
        assert!((c.imu_mounting.disk_from_sensor.i - 0.8).abs() < 1e-12);
        assert!((c.commission.pretension_a - 0.3).abs() < 1e-12);
        let back: RigConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        let d = c.driver_config().unwrap();
        assert!(d.absolute_encoders);
        assert_eq!(d.current_limits, c.current_limits);
        assert_eq!(d.mounting, c.imu_mounting);
        // A limit that is not positive; a mounting that is not a rotation.
        let c = RigConfig {
            current_limits: Some([1.0, 0.0, 1.0, 1.0]),
            ..RigConfig::default()
        };
        assert!(c.validate().is_err());
        let bad = r#"{"imu_mounting": {"base_from_reference": [1, 0, 0, 0],
                                       "disk_from_sensor": [1, 1, 0, 0]}}"#;
        assert!(serde_json::from_str::<RigConfig>(bad).is_err());
        let c = RigConfig {
            commission: CommissionConfig {
                contact_a: 2.0,
                ..CommissionConfig::default()
            },
            ..RigConfig::default()
        };
        assert!(c.validate().is_err());
    }

    #[test]
    fn zeros_are_known_on_the_sim_and_with_absolute_encoders_only() {
        let config = RigConfig::default();
        let sim = SimulatedDriverRig::lockstep(&config).unwrap();
        assert_eq!(sim.kind(), "sim");
        assert!(sim.zero_known(), "the sim declares absolute encoders");
        let mut slack =
            SimulatedDriverRig::lockstep_with(&config, &SimOptions::commissioning(3)).unwrap();
        assert_eq!(slack.kind(), "sim:commissioning");
        assert!(!slack.zero_known());
        assert_eq!(slack.spool_zeros(), Some([0.0; 4]));
        // The power-up's encoder readings, whatever the configured zeros.
        slack.enable().unwrap();
        let s = slack.sample().unwrap();
        let expected = SimOptions::commissioning(3).power_up.unwrap().encoder_turns;
        for (r, e) in s.servos.iter().zip(expected) {
            assert!(
                (r.position - e).abs() < 1e-4,
                "{:?} vs {expected:?}",
                s.servos
            );
        }
        // Provisional zeros: still unknown; commissioned ones: known.
        slack.set_spool_zeros(expected, false).unwrap();
        assert!(!slack.zero_known());
        assert!(
            slack
                .sample()
                .unwrap()
                .cables
                .iter()
                .all(|c| c.abs() < 1e-4)
        );
        slack.set_spool_zeros(expected, true).unwrap();
        assert!(slack.zero_known());
        assert!(slack.set_spool_zeros([f64::NAN; 4], true).is_err());
        // Hardware: as the configuration declares.
        for absolute in [false, true] {
            let bus = VirtualBus::new();
            let c = RigConfig {
                absolute_encoders: absolute,
                ..RigConfig::default()
            };
            let rig = driver_rig(
                "test",
                &c,
                Box::new(bus.endpoint()),
                None,
                Box::new(|| 0.0),
                Pacing::Lockstep,
            )
            .unwrap();
            assert_eq!(rig.zero_known(), absolute);
        }
        // The pure simulation has no spools, and nothing to zero.
        let mut plant = open("plant", &config).unwrap();
        assert!(plant.zero_known());
        assert_eq!(plant.spool_zeros(), None);
        assert!(plant.set_spool_zeros([0.0; 4], true).is_err());
    }

    #[test]
    fn no_kernel_can_is_a_clear_error() {
        match open("socketcan:cdcrtest0", &RigConfig::default()) {
            Err(RigError::Bus(e)) => assert!(e.to_string().contains("cdcrtest0"), "{e}"),
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("opened a CAN interface that does not exist"),
        }
    }
}
