//! [`Commissioning`]: the routine as a state machine, one control period per
//! [`step`](Commissioning::step).

use nalgebra::Vector3;

use crate::imu::ImuReading;
use crate::rig::{Rig, RigSample, check_period};

use super::balance::{PairBalance, converged, pair_errors};
use super::config::CommissionConfig;
use super::report::{CommissionError, CommissionResult, CommissionStatus, Stage};
use super::tilt::{
    ALIGNMENT_RESET_ADVICE, Tilt, corrected_mounting, mean_direction, tilt_between, up_in_disk,
    up_in_sensor,
};

mod progress;

use progress::amps;

/// The antagonistic pairs, as cable indices: cables 1–3 and 2–4.
pub const PAIRS: [(usize, usize); 2] = [(0, 2), (1, 3)];

/// Consecutive readings at or above `contact_a` that make a cable tight (one noisy reading
/// does not).
const CONTACT_READINGS: u8 = 2;

/// IMU readings the tilt needs at least.
const MIN_IMU_READINGS: usize = 5;

/// What a stage is doing within itself.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Moving the targets to the goal at the commissioning speed.
    Move,
    /// Resting until the time (s since the enable).
    Settle(f64),
    /// Averaging until the time.
    Measure(f64),
}

/// Sums over a measurement window.
#[derive(Clone, Copy, Debug, Default)]
struct Window {
    count: usize,
    currents: [f64; 4],
    loads: [f64; 4],
    positions: [f64; 4],
}

impl Window {
    fn mean(sums: [f64; 4], count: usize) -> [f64; 4] {
        #[allow(clippy::cast_precision_loss)]
        let n = count.max(1) as f64;
        sums.map(|s| s / n)
    }
}

/// The IMU readings of the tilt window.
#[derive(Clone, Copy, Debug, Default)]
struct ImuWindow {
    up: Vector3<f64>,
    count: usize,
    last: Option<(Option<f64>, Option<u16>)>,
}

/// Commissioning, driven one control period at a time (see the [module documentation](super)).
///
/// Call [`step`](Self::step) once per period, the rig serviced between calls as usual; each
/// step samples the rig, checks it (faults, currents against `current_limit_a`), decides and
/// commands one period of cable motion (or holds). It returns the progress until the result.
/// On any error the routine has already e-stopped the rig and put the previous zeros back.
#[derive(Clone, Debug)]
pub struct Commissioning {
    config: CommissionConfig,
    stage: Stage,
    phase: Phase,
    ended: bool,
    elapsed: f64,
    /// The zeros and their `known` before the provisional ones, to put back on an abort.
    previous: Option<([f64; 4], bool)>,
    previous_zeros: [f64; 4],
    targets: [f64; 4],
    goal: [f64; 4],
    released: [f64; 4],
    rest: Option<[f64; 4]>,
    tight: [bool; 4],
    above: [u8; 4],
    contact_cm: [f64; 4],
    balances: [PairBalance; 2],
    moves: u32,
    window: Window,
    rest_loads: [f64; 4],
    positions: [f64; 4],
    currents: [Option<f64>; 4],
    loads: [f64; 4],
    imu: ImuWindow,
    tilt: Option<Tilt>,
    /// The worst balancing error at the first measurement, in tolerances (for the fraction).
    first_error: Option<f64>,
    last_error: f64,
    detail: String,
}

impl Commissioning {
    /// A commissioning by `config` (checked at the first step).
    #[must_use]
    pub fn new(config: CommissionConfig) -> Self {
        let balances = [PairBalance::new(&config), PairBalance::new(&config)];
        Self {
            config,
            stage: Stage::Enable,
            phase: Phase::Move,
            ended: false,
            elapsed: 0.0,
            previous: None,
            previous_zeros: [0.0; 4],
            targets: [0.0; 4],
            goal: [0.0; 4],
            released: [0.0; 4],
            rest: None,
            tight: [false; 4],
            above: [0; 4],
            contact_cm: [0.0; 4],
            balances,
            moves: 0,
            window: Window::default(),
            rest_loads: [0.0; 4],
            positions: [0.0; 4],
            currents: [None; 4],
            loads: [0.0; 4],
            imu: ImuWindow::default(),
            tilt: None,
            first_error: None,
            last_error: 0.0,
            detail: "enabling the drives".into(),
        }
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &CommissionConfig {
        &self.config
    }

    /// The stage it is at.
    #[must_use]
    pub fn stage(&self) -> Stage {
        self.stage
    }

    /// Whether it has ended (done, failed or cancelled).
    #[must_use]
    pub fn is_ended(&self) -> bool {
        self.ended
    }

    /// One control period of commissioning on `rig` (see the type's documentation). The first
    /// step enables the rig.
    ///
    /// # Errors
    /// Each abort ([`CommissionError`]); the drives are stopped (the rig e-stopped) and the
    /// previous zeros back in place when it returns. [`CommissionError::Ended`] after the end.
    pub fn step(
        &mut self,
        rig: &mut dyn Rig,
        period: f64,
    ) -> Result<CommissionStatus, CommissionError> {
        if self.ended {
            return Err(CommissionError::Ended);
        }
        let outcome = check_period(period)
            .map_err(CommissionError::from)
            .and_then(|()| self.config.validate().map_err(CommissionError::from))
            .and_then(|()| self.advance(rig, period));
        match outcome {
            Ok(status) => {
                self.ended = matches!(status, CommissionStatus::Done(_));
                Ok(status)
            }
            Err(e) => {
                self.abort(rig);
                Err(e)
            }
        }
    }

    /// Stops commissioning (the operator's cancel): e-stops the rig and puts the previous zeros
    /// back, unless it has ended already.
    pub fn cancel(&mut self, rig: &mut dyn Rig) -> CommissionError {
        if !self.ended {
            self.abort(rig);
        }
        CommissionError::Cancelled
    }

    fn abort(&mut self, rig: &mut dyn Rig) {
        self.ended = true;
        let _ = rig.estop();
        if let Some((zeros, known)) = self.previous.take() {
            let _ = rig.set_spool_zeros(zeros, known);
        }
    }

    fn advance(
        &mut self,
        rig: &mut dyn Rig,
        period: f64,
    ) -> Result<CommissionStatus, CommissionError> {
        if self.stage == Stage::Enable {
            self.enable(rig)?;
            return Ok(CommissionStatus::InProgress(self.progress()));
        }
        let sample = rig.sample()?;
        self.observe(&sample)?;
        let moving = match self.stage {
            Stage::Release => self.release(period),
            Stage::TakeUp => self.take_up(period)?,
            Stage::Tension => self.tension(period)?,
            Stage::Tilt => self.measure_tilt(rig, &sample)?,
            Stage::Enable | Stage::Done => false,
        };
        if self.stage == Stage::Done {
            return Ok(CommissionStatus::Done(self.finish(rig)?));
        }
        for (i, &t) in self.targets.iter().enumerate() {
            if self.released[i] - t > self.config.max_take_up_cm {
                return Err(CommissionError::NeverTightens {
                    cable: i + 1,
                    pulled_cm: self.released[i] - t,
                    limit_cm: self.config.max_take_up_cm,
                    load_a: self.loads[i],
                    contact_a: self.config.contact_a,
                });
            }
        }
        if moving {
            rig.command_cables(self.targets, period)?;
        } else {
            rig.idle(period)?;
        }
        self.elapsed += period;
        Ok(CommissionStatus::InProgress(self.progress()))
    }

    /// Enables the rig and takes the present motor positions as provisional zeros: the cables
    /// read 0 cm where they are at power-up.
    fn enable(&mut self, rig: &mut dyn Rig) -> Result<(), CommissionError> {
        let Some(zeros) = rig.spool_zeros() else {
            return Err(CommissionError::Unsupported(format!(
                "{}: it has no spools (commission a rig through its drivers)",
                rig.kind()
            )));
        };
        let known = rig.zero_known();
        rig.enable()?;
        let sample = rig.sample()?;
        self.observe(&sample)?;
        self.previous_zeros = zeros;
        self.previous = Some((zeros, known));
        rig.set_spool_zeros(sample.servos.map(|r| r.position), false)?;
        self.targets = rig.sample()?.cable_targets;
        self.released = self.targets.map(|t| t + self.config.release_cm);
        self.goal = self.released;
        self.stage = Stage::Release;
        self.phase = Phase::Move;
        self.detail = format!("paying every cable out by {} cm", self.config.release_cm);
        Ok(())
    }

    /// Faults, currents, the limit, and the loads above the rest currents.
    fn observe(&mut self, sample: &RigSample) -> Result<(), CommissionError> {
        if let Some(fault) = sample.health.faults.first() {
            return Err(CommissionError::Fault(fault.clone()));
        }
        for (i, reading) in sample.servos.iter().enumerate() {
            let Some(current) = reading.current else {
                let device = sample
                    .health
                    .devices
                    .get(i)
                    .map_or_else(|| format!("servo {}", i + 1), |d| d.device.clone());
                return Err(CommissionError::NoCurrent {
                    cable: i + 1,
                    device,
                });
            };
            if current.is_nan() || current.abs() > self.config.current_limit_a {
                return Err(CommissionError::OverCurrent {
                    cable: i + 1,
                    current_a: current,
                    limit_a: self.config.current_limit_a,
                });
            }
            self.currents[i] = Some(current);
            self.loads[i] = self.rest.map_or(0.0, |rest| (current - rest[i]).abs());
        }
        if let Phase::Measure(_) = self.phase {
            self.window.count += 1;
            for i in 0..4 {
                self.window.currents[i] += self.currents[i].unwrap_or(0.0);
                self.window.loads[i] += self.loads[i];
                self.window.positions[i] += sample.servos[i].position;
            }
        }
        Ok(())
    }

    /// Moves the targets towards the goal at the commissioning speed; true while any moved.
    fn ramp(&mut self, period: f64) -> bool {
        let most = self.config.speed_cm_s * period;
        let mut moved = false;
        for (t, g) in self.targets.iter_mut().zip(self.goal) {
            let delta = (g - *t).clamp(-most, most);
            if delta != 0.0 {
                *t += delta;
                moved = true;
            }
        }
        moved
    }

    /// The phases every stage goes through: move, rest, measure. Returns whether the targets
    /// moved, and whether the measurement just ended.
    fn cycle(&mut self, period: f64) -> (bool, bool) {
        match self.phase {
            Phase::Move => {
                if self.ramp(period) {
                    return (true, false);
                }
                self.phase = Phase::Settle(self.elapsed + self.config.settle_s);
                (false, false)
            }
            Phase::Settle(until) => {
                if self.elapsed + 1e-9 >= until {
                    self.phase = Phase::Measure(self.elapsed + self.config.measure_s);
                    self.window = Window::default();
                }
                (false, false)
            }
            Phase::Measure(until) => (false, self.elapsed + 1e-9 >= until),
        }
    }

    fn release(&mut self, period: f64) -> bool {
        let (moving, measured) = self.cycle(period);
        if matches!(self.phase, Phase::Settle(_) | Phase::Measure(_)) && !measured {
            self.detail = "reading the rest currents, every cable slack".into();
        }
        if measured {
            let rest = Window::mean(self.window.currents, self.window.count);
            self.rest = Some(rest);
            self.stage = Stage::TakeUp;
            self.phase = Phase::Move;
            self.detail = format!(
                "rest currents {}: taking up the slack pair by pair",
                amps(&rest)
            );
        }
        moving
    }

    /// Both cables of each pair pulled in together; a tight one holds while its partner goes
    /// on.
    fn take_up(&mut self, period: f64) -> Result<bool, CommissionError> {
        let step = self.config.speed_cm_s * period;
        for i in 0..4 {
            if self.tight[i] {
                continue;
            }
            if self.loads[i] >= self.config.contact_a {
                self.above[i] += 1;
                if self.above[i] >= CONTACT_READINGS {
                    self.tight[i] = true;
                    self.contact_cm[i] = self.targets[i];
                    continue;
                }
            } else {
                self.above[i] = 0;
            }
            self.targets[i] -= step;
        }
        let tight: Vec<String> = (0..4)
            .filter(|&i| self.tight[i])
            .map(|i| (i + 1).to_string())
            .collect();
        if tight.len() == 4 {
            self.stage = Stage::Tension;
            self.goal = self.targets;
            self.phase = Phase::Settle(self.elapsed + self.config.settle_s);
            self.detail = "every cable tight: balancing the pairs to the pretension".into();
            return Ok(false);
        }
        self.detail = if tight.is_empty() {
            format!("taking up the slack, loads {}", amps(&self.loads))
        } else {
            format!(
                "taking up the slack: cable(s) {} tight, loads {}",
                tight.join(", "),
                amps(&self.loads)
            )
        };
        Ok(true)
    }

    /// Rest, measure, move each pair towards the pretension and balance, until both are.
    fn tension(&mut self, period: f64) -> Result<bool, CommissionError> {
        let (moving, measured) = self.cycle(period);
        if !measured {
            return Ok(moving);
        }
        let loads = Window::mean(self.window.loads, self.window.count);
        self.rest_loads = loads;
        self.positions = Window::mean(self.window.positions, self.window.count);
        let c = &self.config;
        let worst = PAIRS
            .iter()
            .map(|&(a, b)| {
                let (e_c, e_d) = pair_errors(c, loads[a], loads[b]);
                (e_c.abs() / c.pretension_tolerance_a).max(e_d.abs() / c.balance_tolerance_a)
            })
            .fold(0.0, f64::max);
        self.first_error.get_or_insert(worst.max(1.0));
        self.last_error = worst;
        let summary = PAIRS
            .iter()
            .map(|&(a, b)| format!("pair {}-{} {:.3}/{:.3} A", a + 1, b + 1, loads[a], loads[b]))
            .collect::<Vec<_>>()
            .join(", ");
        if PAIRS.iter().all(|&(a, b)| converged(c, loads[a], loads[b])) {
            self.stage = Stage::Tilt;
            self.imu = ImuWindow::default();
            self.phase = Phase::Measure(self.elapsed + c.tilt_window_s);
            self.detail = format!("balanced ({summary}): reading the IMU's tilt");
            return Ok(false);
        }
        if self.moves >= c.max_moves {
            let (a, b) = PAIRS
                .iter()
                .copied()
                .find(|&(a, b)| !converged(c, loads[a], loads[b]))
                .unwrap_or(PAIRS[0]);
            return Err(CommissionError::Unbalanced {
                pair: format!("{}-{}", a + 1, b + 1),
                moves: self.moves,
                load_a: loads[a],
                load_b: loads[b],
                pretension_a: c.pretension_a,
            });
        }
        self.moves += 1;
        for (p, &(a, b)) in PAIRS.iter().enumerate() {
            let [da, db] = self.balances[p].next_move(&self.config, loads[a], loads[b]);
            self.goal[a] = self.targets[a] + da;
            self.goal[b] = self.targets[b] + db;
        }
        self.phase = Phase::Move;
        self.detail = format!("balancing move {}: {summary}", self.moves);
        Ok(true)
    }

    /// Averages the IMU's up at rest over the tilt window, then checks it.
    fn measure_tilt(
        &mut self,
        rig: &mut dyn Rig,
        sample: &RigSample,
    ) -> Result<bool, CommissionError> {
        if !self.config.check_tilt {
            self.stage = Stage::Done;
            return Ok(false);
        }
        if let Some(reading) = sample.imu.filter(|_| !sample.imu_stale) {
            self.take_imu(&reading);
        }
        let Phase::Measure(until) = self.phase else {
            return Ok(false);
        };
        if self.elapsed + 1e-9 < until {
            return Ok(false);
        }
        let window_s = self.config.tilt_window_s;
        let up_sensor = (self.imu.count >= MIN_IMU_READINGS)
            .then(|| mean_direction(&self.imu.up, self.imu.count))
            .flatten()
            .ok_or(CommissionError::NoImu {
                samples: self.imu.count,
                window_s,
            })?;
        let mounting = rig.imu_mounting().unwrap_or_default();
        let up = Vector3::from(self.config.up);
        let tilt = tilt_between(&up_in_disk(&mounting, &up_sensor), &up);
        self.tilt = Some(tilt);
        if tilt.tilt_deg.is_nan() || tilt.tilt_deg > self.config.tilt_tolerance_deg {
            return Err(CommissionError::Tilt {
                tilt,
                tolerance_deg: self.config.tilt_tolerance_deg,
            });
        }
        self.imu.up = up_sensor;
        self.stage = Stage::Done;
        Ok(false)
    }

    fn take_imu(&mut self, reading: &ImuReading) {
        let key = (reading.sample_time, reading.counter);
        if key.0.is_some() || key.1.is_some() {
            if self.imu.last == Some(key) {
                return;
            }
            self.imu.last = Some(key);
        }
        if let Some(up) = up_in_sensor(reading) {
            self.imu.up += up;
            self.imu.count += 1;
        }
    }

    /// Puts the zeros (and the mounting correction) in place.
    fn finish(&mut self, rig: &mut dyn Rig) -> Result<CommissionResult, CommissionError> {
        let zeros = self.positions;
        rig.set_spool_zeros(zeros, true)?;
        let mut mounting = rig.imu_mounting();
        let mut corrected = false;
        if let (Some(m), Some(_), true) = (mounting, self.tilt, self.config.correct_mounting) {
            let up = Vector3::from(self.config.up);
            let new = corrected_mounting(&m, &self.imu.up, &up);
            rig.set_imu_mounting(new)?;
            mounting = Some(new);
            corrected = true;
        }
        self.previous = None;
        self.detail = "done: the zeros are in use".into();
        Ok(CommissionResult {
            zeros,
            previous_zeros: self.previous_zeros,
            slack_cm: self.contact_cm.map(|c| -c),
            take_up_cm: self.targets.map(|t| -t),
            rest_currents_a: self.rest.unwrap_or_default(),
            loads_a: self.rest_loads,
            pretension_a: self.config.pretension_a,
            moves: self.moves,
            tilt: self.tilt,
            imu_misalignment_deg: self.tilt.map(|t| t.tilt_deg),
            mounting,
            mounting_corrected: corrected,
            alignment_advice: ALIGNMENT_RESET_ADVICE.into(),
            duration_s: self.elapsed,
        })
    }
}
