//! Choosing and opening a rig from a command-line spec and a configuration: the one place that
//! knows the kinds of rig.
//!
//! | spec | what it opens |
//! |---|---|
//! | `sim` | simulated devices on two virtual buses (servos, IMU), moved in real time by the plant, driven through the same drivers as the robot |
//! | `plant` | the core's simulated plant directly, no drivers (the pure simulation) |
//! | `socketcan:SERVO_IF[,IMU_IF]` | the robot PC's SocketCAN interfaces (default IMU interface `can1`; give the same name twice for one shared bus) |
//! | `socketcand:HOST:PORT:SERVO_BUS[,IMU_BUS]` | the buses of a socketcand host (`cdcr-socketcand --sim` serves a simulated rig this way) |

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::PlantConfig;

use crate::bus::socketcan::SocketCanBus;
use crate::bus::socketcand::{SocketcandClient, parse_target};
use crate::bus::{CanBus, VirtualBus};
use crate::driver_rig::{Clock, DriverRig, DriverRigConfig, HostHeartbeat, Pacing, RigBuses};
use crate::error::RigError;
use crate::imu::mti::{MtiConfig, MtiReceiver};
use crate::rig::{PlantRig, Rig, RigEvent, RigLimits, RigSample};
use crate::servo::cia402::{Cia402Config, Cia402Drive};
use crate::servo::sca::{ScaConfig, ScaDrive};
use crate::servo::{ServoDriver, Spool};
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
    /// Cable `i`'s spool.
    pub spools: [Spool; 4],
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
        self.imu.validate()?;
        self.plant_config().map(|_| ())
    }
}

/// A parsed rig spec.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RigSpec {
    /// Simulated devices on virtual buses, through the drivers.
    Sim,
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
    /// Parses `sim`, `plant`, `socketcan:IF[,IF]` or `socketcand:HOST:PORT:BUS[,BUS]`.
    ///
    /// # Errors
    /// [`RigError::Config`] naming what is wrong.
    pub fn parse(spec: &str) -> Result<Self, RigError> {
        if spec == "sim" {
            return Ok(Self::Sim);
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
            "unknown rig {spec:?}: expected sim, plant, socketcan:IF[,IF] or \
             socketcand:HOST:PORT:BUS[,BUS]"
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
    config.validate()?;
    let plant = config.plant_config()?;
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
                    ..config.cia402.clone()
                };
                sim.add_servo(SimCia402Drive::new(&c).without(without), config.spools[i])?;
            }
        }
    }
    sim.set_imu(SimMti::new(&config.imu));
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
    fn build(config: &RigConfig, pacing: Pacing) -> Result<Self, RigError> {
        let servo_bus = VirtualBus::new();
        let imu_bus = VirtualBus::new();
        let sim = simulated_devices(config, &servo_bus, &imu_bus)?;
        let clock = sim.clock();
        let inner = driver_rig(
            "sim",
            config,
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
        let mut rig = Self::build(config, Pacing::RealTime)?;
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
        Self::build(config, Pacing::Lockstep)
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
pub fn open(spec: &str, config: &RigConfig) -> Result<Box<dyn Rig>, RigError> {
    config.validate()?;
    let timeout = Duration::from_millis(config.connect_timeout_ms);
    Ok(match RigSpec::parse(spec)? {
        RigSpec::Plant => Box::new(PlantRig::new(
            &config.plant_config()?,
            RobotGeometry::default(),
            config.seed,
        )?),
        RigSpec::Sim => Box::new(SimulatedDriverRig::open(config)?),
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
        assert_eq!(RigSpec::parse("sim").unwrap(), RigSpec::Sim);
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
    fn no_kernel_can_is_a_clear_error() {
        match open("socketcan:cdcrtest0", &RigConfig::default()) {
            Err(RigError::Bus(e)) => assert!(e.to_string().contains("cdcrtest0"), "{e}"),
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("opened a CAN interface that does not exist"),
        }
    }
}
