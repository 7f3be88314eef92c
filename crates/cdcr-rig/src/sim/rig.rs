//! The simulated rig on a bus: four simulated servos and a simulated IMU attached to a
//! [`VirtualBus`], moved by the core's [`SimulatedPlant`].
//!
//! Each [`SimRig::advance`] reads the servos' commanded targets (motor turns → cable length
//! through each [`Spool`]), advances the plant's servos, cables and geometry by that time,
//! writes the spools' motion back into the servos (what their encoders then report), hands a
//! new IMU sample to the IMU, and ticks the bus so the devices send their periodic frames.
//!
//! The devices' plant runs without an estimator of its own (the host estimates from the
//! frames it decodes) and without a rest phase (the host rests the real robot itself).
//! [`SimRigRunner`] advances a shared `SimRig` in real time on its own thread, for a bridge.
//!
//! For commissioning ([`crate::commission`]) the rig can report the drives' currents
//! ([`SimRig::set_mechanics`]: the cables' tension and the current that holds it) and come up
//! as a real one with relative encoders does ([`SimRig::power_up`]: slack cables, encoders that
//! read anything); see [`super::cables`]. Without them (the default) every current reads 0, the
//! cables are taut at the straight pose and each encoder reads its configured zero there.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use cdcr_core::estimate::EstimatorConfig;
use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::actuation::play;
use cdcr_core::plant::{Plant, PlantConfig, SimulatedPlant};

use super::cables::{CableMechanics, CurrentSensors, PowerUp};
use super::{SimImu, SimServo};
use crate::bus::{VirtualBus, VirtualNode};
use crate::error::RigError;
use crate::frame::CanFrame;
use crate::servo::Spool;

struct Servo {
    device: Arc<Mutex<dyn SimServo>>,
    delay: Arc<Mutex<Delayed>>,
    spool: Spool,
}

/// A device's replies held back for a while (fault injection: a slow device): the node the bus
/// sees, in front of the device.
struct Delayed {
    device: Arc<Mutex<dyn SimServo>>,
    delay: f64,
    now: f64,
    held: std::collections::VecDeque<(f64, CanFrame)>,
}

impl VirtualNode for Delayed {
    fn on_frame(&mut self, frame: &CanFrame, out: &mut Vec<CanFrame>) {
        let mut replies = Vec::new();
        self.device
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .on_frame(frame, &mut replies);
        if self.delay > 0.0 {
            let due = self.now + self.delay;
            self.held.extend(replies.into_iter().map(|f| (due, f)));
        } else {
            out.extend(replies);
        }
    }

    fn tick(&mut self, now: f64, out: &mut Vec<CanFrame>) {
        self.now = now;
        let mut frames = Vec::new();
        self.device
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .tick(now, &mut frames);
        if self.delay > 0.0 {
            let due = now + self.delay;
            self.held.extend(frames.into_iter().map(|f| (due, f)));
        } else {
            out.extend(frames);
        }
        while self.held.front().is_some_and(|(due, _)| *due <= now) {
            if let Some((_, frame)) = self.held.pop_front() {
                out.push(frame);
            }
        }
    }
}

/// What a simulated servo reports of itself.
#[derive(Clone, Debug, PartialEq)]
pub struct ServoState {
    /// Following targets with the motor powered.
    pub enabled: bool,
    /// The state as the protocol names it.
    pub state: String,
}

/// Four simulated servos and an IMU on a virtual bus, moved by the plant.
pub struct SimRig {
    bus: VirtualBus,
    imu_bus: VirtualBus,
    plant: SimulatedPlant,
    servos: Vec<Servo>,
    imu: Option<Arc<Mutex<dyn SimImu>>>,
    published_imu: f64,
    clock: Arc<AtomicU64>,
    seed: u64,
    /// The plant time at which the devices' time starts (after [`SimRig::power_up`]), s.
    time_origin: f64,
    /// Each cable's driven end, cm: the spool through the play band (as the plant has it).
    driven: [f64; 4],
    currents: Option<CurrentSensors>,
    last_currents: [f64; 4],
}

/// How long [`SimRig::power_up`] gives the plant's servos to pay the slack out, s.
const POWER_UP_TIME: f64 = 2.0;

impl SimRig {
    /// The rig of `config` (its estimator and rest phase are dropped: see the
    /// [module documentation](self)) for a host that assumes `geometry`, with no devices yet;
    /// the servos go on `bus` and the IMU on `imu_bus` (the MTi's default 250 kbit/s is not the
    /// servos' 1 Mbit/s, so the lab wires it to a second interface; pass the same bus twice
    /// for one shared bus). `seed` draws the plant's noise.
    ///
    /// # Errors
    /// [`RigError::Config`] if the core refuses the configuration.
    pub fn new(
        config: &PlantConfig,
        geometry: RobotGeometry,
        seed: u64,
        bus: VirtualBus,
        imu_bus: VirtualBus,
    ) -> Result<Self, RigError> {
        let device_side = PlantConfig {
            rest_time: 0.0,
            estimator: EstimatorConfig::Exact,
            ..config.clone()
        };
        let plant = SimulatedPlant::new(&device_side, geometry, seed)
            .map_err(|e| RigError::Config(e.to_string()))?;
        Ok(Self {
            bus,
            imu_bus,
            plant,
            servos: Vec::new(),
            imu: None,
            published_imu: 0.0,
            clock: Arc::new(AtomicU64::new(0f64.to_bits())),
            seed,
            time_origin: 0.0,
            driven: [0.0; 4],
            currents: None,
            last_currents: [0.0; 4],
        })
    }

    /// The drives report the current that holds their cable's tension, by `mechanics`
    /// (offsets and noise drawn from the rig's seed); without it they report 0.
    ///
    /// # Errors
    /// [`RigError::Config`] for invalid mechanics.
    pub fn set_mechanics(&mut self, mechanics: CableMechanics) -> Result<(), RigError> {
        mechanics.validate()?;
        self.currents = Some(CurrentSensors::new(mechanics, self.seed));
        Ok(())
    }

    /// Brings the rig up as `power_up` says, before any device time has passed and after the
    /// four servos are attached: the plant's servos pay each cable out by its slack (the robot
    /// stays straight: a slack cable does not push), then each device's spool is re-zeroed so
    /// that its encoder reads `power_up.encoder_turns` there. The devices' time still starts
    /// at 0 ([`SimRig::time`]); the plant's own clock ([`SimRig::plant`]) is
    /// 2 s ahead.
    ///
    /// # Errors
    /// [`RigError::Config`] for an invalid power-up, fewer than four servos, or a rig whose
    /// time has already started.
    pub fn power_up(&mut self, power_up: &PowerUp) -> Result<(), RigError> {
        power_up.validate()?;
        if self.servos.len() != 4 {
            return Err(RigError::Config(format!(
                "power-up needs the four servos attached ({} are)",
                self.servos.len()
            )));
        }
        if self.plant.time() > 0.0 {
            return Err(RigError::Config(
                "power-up after the simulation started".into(),
            ));
        }
        let steps = libm::ceil(POWER_UP_TIME / crate::select::DEVICE_STEP);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        for _ in 0..steps as u32 {
            self.plant
                .advance_cable_targets(power_up.slack_cm, POWER_UP_TIME / steps);
            self.follow_play();
        }
        self.time_origin = self.plant.time();
        self.published_imu = 0.0;
        let encoders = self.plant.encoder_readings();
        for (i, servo) in self.servos.iter_mut().enumerate() {
            let unzeroed = Spool {
                zero: 0.0,
                ..servo.spool
            };
            servo.spool.zero = power_up.encoder_turns[i] - unzeroed.turns(encoders[i]);
            servo
                .device
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .set_feedback(servo.spool.turns(encoders[i]), 0.0, 0.0);
        }
        Ok(())
    }

    /// The driven ends follow the spools through the play band (one substep at a time, as the
    /// plant does).
    fn follow_play(&mut self) {
        let half = 0.5 * self.plant.config().cable.backlash;
        let spools = self.plant.servo_positions();
        for i in 0..4 {
            self.driven[i] = play(self.driven[i], spools[i], half);
        }
    }

    /// Each cable's tension, N (zeros without [`set_mechanics`](Self::set_mechanics)).
    #[must_use]
    pub fn tensions(&self) -> [f64; 4] {
        self.currents
            .as_ref()
            .map_or([0.0; 4], |c| c.mechanics().tensions(&self.driven))
    }

    /// The currents the drives last reported to their device models, A.
    #[must_use]
    pub fn currents(&self) -> [f64; 4] {
        self.last_currents
    }

    /// Each cable's driven end, cm paid out from its length taut at the straight pose.
    #[must_use]
    pub fn driven(&self) -> [f64; 4] {
        self.driven
    }

    /// Attaches a servo driving the next cable (1 to 4, in order) through `spool`; returns
    /// it, for fault injection.
    ///
    /// # Errors
    /// [`RigError::Config`] for a fifth servo or an invalid spool.
    pub fn add_servo<T: SimServo + 'static>(
        &mut self,
        servo: T,
        spool: Spool,
    ) -> Result<Arc<Mutex<T>>, RigError> {
        if self.servos.len() >= 4 {
            return Err(RigError::Config("the rig has four cables".into()));
        }
        spool.validate()?;
        let device = Arc::new(Mutex::new(servo));
        let dynamic: Arc<Mutex<dyn SimServo>> = device.clone();
        let delay = Arc::new(Mutex::new(Delayed {
            device: dynamic.clone(),
            delay: 0.0,
            now: 0.0,
            held: std::collections::VecDeque::new(),
        }));
        let node: Arc<Mutex<dyn VirtualNode>> = delay.clone();
        self.bus.attach(node);
        self.servos.push(Servo {
            device: dynamic,
            delay,
            spool,
        });
        Ok(device)
    }

    /// Attaches the IMU; returns it, for fault injection.
    pub fn set_imu<T: SimImu + 'static>(&mut self, imu: T) -> Arc<Mutex<T>> {
        let device = Arc::new(Mutex::new(imu));
        let node: Arc<Mutex<dyn VirtualNode>> = device.clone();
        self.imu_bus.attach(node);
        self.imu = Some(device.clone());
        device
    }

    /// The number of servos attached.
    #[must_use]
    pub fn servo_count(&self) -> usize {
        self.servos.len()
    }

    /// Servo `i` (0-based, cable `i + 1`), for fault injection.
    #[must_use]
    pub fn servo(&self, i: usize) -> Option<Arc<Mutex<dyn SimServo>>> {
        self.servos.get(i).map(|s| Arc::clone(&s.device))
    }

    /// Fault injection: servo `i` answers `delay` late (zero: at once again). Frames held when
    /// the delay is lifted still come out at their time.
    pub fn set_servo_delay(&self, i: usize, delay: Duration) {
        if let Some(s) = self.servos.get(i) {
            s.delay.lock().unwrap_or_else(PoisonError::into_inner).delay = delay.as_secs_f64();
        }
    }

    /// Fault injection: the IMU silent, or talking again.
    pub fn set_imu_silent(&self, silent: bool) {
        if let Some(imu) = &self.imu {
            imu.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .set_silent(silent);
        }
    }

    /// Fault injection: the IMU sends an Error message with `code`.
    pub fn imu_error(&self, code: u8) {
        if let Some(imu) = &self.imu {
            imu.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .queue_error(code);
        }
    }

    /// Each servo's latest heartbeat consumer timeout (last heard, detected), simulated time.
    #[must_use]
    pub fn heartbeat_losses(&self) -> Vec<Option<(f64, f64)>> {
        self.servos
            .iter()
            .map(|s| {
                s.device
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .heartbeat_loss()
            })
            .collect()
    }

    /// What each servo reports of itself.
    #[must_use]
    pub fn servo_states(&self) -> Vec<ServoState> {
        self.servos
            .iter()
            .map(|s| {
                let d = s.device.lock().unwrap_or_else(PoisonError::into_inner);
                ServoState {
                    enabled: d.is_enabled(),
                    state: d.state_name(),
                }
            })
            .collect()
    }

    /// The bus the servos are on.
    #[must_use]
    pub fn bus(&self) -> &VirtualBus {
        &self.bus
    }

    /// The bus the IMU is on.
    #[must_use]
    pub fn imu_bus(&self) -> &VirtualBus {
        &self.imu_bus
    }

    /// The plant (the true state, for comparison with what the host estimates).
    #[must_use]
    pub fn plant(&self) -> &SimulatedPlant {
        &self.plant
    }

    /// Simulated time since the devices came up, s.
    #[must_use]
    pub fn time(&self) -> f64 {
        self.plant.time() - self.time_origin
    }

    /// A clock that reads this rig's simulated time from any thread (for a host in lockstep).
    pub fn clock(&self) -> impl Fn() -> f64 + Send + Sync + 'static {
        let clock = Arc::clone(&self.clock);
        move || f64::from_bits(clock.load(Ordering::Acquire))
    }

    /// Advances the rig by `dt` seconds (see the [module documentation](self)).
    pub fn advance(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let encoders = self.plant.encoder_readings();
        let mut targets = self.plant.servo_targets();
        for (i, servo) in self.servos.iter().enumerate() {
            let device = servo.device.lock().unwrap_or_else(PoisonError::into_inner);
            // A disabled motor holds where it is (the cables' tension cannot back-drive a
            // geared servo noticeably within a control period).
            targets[i] = device
                .target()
                .map_or(encoders[i], |turns| servo.spool.cable(turns));
        }
        self.plant.advance_cable_targets(targets, dt);
        self.follow_play();
        let encoders = self.plant.encoder_readings();
        let speeds = self.plant.servo_speeds();
        let tensions = self.tensions();
        for (i, servo) in self.servos.iter().enumerate() {
            let turns = servo.spool.turns(encoders[i]);
            let speed = servo.spool.motor_speed(speeds[i]);
            let current = self.currents.as_mut().map_or(0.0, |c| {
                c.read(i, tensions[i], servo.spool.direction, speed)
            });
            self.last_currents[i] = current;
            servo
                .device
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .set_feedback(turns, speed, current);
        }
        if let (Some(imu), Some(sample)) = (&self.imu, self.plant.imu_sample()) {
            let time = self.plant.imu_time() - self.time_origin;
            if time > self.published_imu {
                self.published_imu = time;
                imu.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .set_sample(time, sample);
            }
        }
        let now = self.time();
        self.clock.store(now.to_bits(), Ordering::Release);
        self.bus.tick(now);
        if !self.imu_bus.same_bus(&self.bus) {
            self.imu_bus.tick(now);
        }
    }

    /// Advances the rig by `duration` s in equal steps of at most `step` s.
    pub fn run_for(&mut self, duration: f64, step: f64) {
        if !(duration.is_finite() && duration > 0.0 && step > 0.0) {
            return;
        }
        let steps = libm::ceil(duration / step - 1e-9).max(1.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        for _ in 0..steps as u32 {
            self.advance(duration / steps);
        }
    }

    /// The true state `[x, y, z, θ, α]`, cm and rad.
    #[must_use]
    pub fn truth(&self) -> [f64; 5] {
        self.plant.state()
    }
}

/// Advances a shared [`SimRig`] in real time on its own thread, `step` seconds at a time,
/// until dropped.
pub struct SimRigRunner {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl SimRigRunner {
    /// Starts advancing `rig` every `step` (e.g. 1 ms).
    ///
    /// # Errors
    /// [`RigError::Config`] if the thread cannot be started or `step` is not in (0, 0.1] s.
    pub fn start(rig: Arc<Mutex<SimRig>>, step: Duration) -> Result<Self, RigError> {
        if step.is_zero() || step > Duration::from_millis(100) {
            return Err(RigError::Config(format!(
                "simulation step {step:?} must be in (0, 100 ms]"
            )));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("cdcr-sim-rig".into())
            .spawn(move || {
                let start = Instant::now();
                let mut simulated = Duration::ZERO;
                while !flag.load(Ordering::Acquire) {
                    let due = start.elapsed();
                    if due > simulated {
                        // Catch up, never by more than 100 ms at once, in steps of at most
                        // `step` (the IMU's samples and the drives' heartbeats of a lag all
                        // happen, each at its own simulated time).
                        let lag = (due - simulated).min(Duration::from_millis(100));
                        rig.lock()
                            .unwrap_or_else(PoisonError::into_inner)
                            .run_for(lag.as_secs_f64(), step.as_secs_f64());
                        simulated += lag;
                        if due > simulated + Duration::from_millis(100) {
                            simulated = due;
                        }
                    }
                    std::thread::sleep(step);
                }
            })
            .map_err(|e| RigError::Config(format!("cannot start the simulation thread: {e}")))?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for SimRigRunner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
