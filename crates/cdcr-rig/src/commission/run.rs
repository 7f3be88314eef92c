//! Running [`Commissioning`] to its end: what `cdcr-rig commission` does (the bridge drives the
//! steps from its own control loop instead), and the result as text.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::rig::Rig;

use super::config::CommissionConfig;
use super::report::{CommissionError, CommissionProgress, CommissionResult, CommissionStatus};
use super::routine::Commissioning;

/// How often the rig is serviced while [`real_time_pace`] waits out a period.
const SERVICE_EVERY: Duration = Duration::from_millis(5);

/// Commissions `rig` by `config`, one step every `period` s: after each step `pace(rig,
/// period)` lets the period pass (the rig serviced meanwhile, [`real_time_pace`]; or a lockstep
/// simulation advanced), and `on_progress` sees each step's progress. Once `cancel` is set
/// (Ctrl-C in `cdcr-rig commission`), the next step cancels it instead
/// ([`Commissioning::cancel`]: every drive stopped, the previous zeros back).
///
/// # Errors
/// The routine's ([`Commissioning::step`]), or [`CommissionError::Cancelled`]: the drives are
/// stopped when it returns.
pub fn commission(
    rig: &mut dyn Rig,
    config: CommissionConfig,
    period: f64,
    cancel: &AtomicBool,
    pace: &mut dyn FnMut(&mut dyn Rig, f64),
    on_progress: &mut dyn FnMut(&CommissionProgress),
) -> Result<CommissionResult, CommissionError> {
    let mut routine = Commissioning::new(config);
    loop {
        if cancel.load(Ordering::Acquire) {
            return Err(routine.cancel(rig));
        }
        match routine.step(rig, period)? {
            CommissionStatus::InProgress(progress) => on_progress(&progress),
            CommissionStatus::Done(result) => return Ok(result),
        }
        pace(rig, period);
    }
}

/// A pace for a rig that moves by itself (hardware, a simulation on its own thread): waits out
/// each period from the end of the previous one, servicing the rig every 5 ms meanwhile.
pub fn real_time_pace() -> impl FnMut(&mut dyn Rig, f64) {
    let mut next: Option<Instant> = None;
    move |rig: &mut dyn Rig, period: f64| {
        let period = Duration::from_secs_f64(period);
        let now = Instant::now();
        let due = match next {
            // Keep the phase unless a step overran a whole period.
            Some(n) if n + period > now => n + period,
            _ => now + period,
        };
        next = Some(due);
        loop {
            let now = Instant::now();
            if now >= due {
                break;
            }
            std::thread::sleep((due - now).min(SERVICE_EVERY));
            let _ = rig.service();
        }
    }
}

fn list(values: &[f64; 4], precision: usize) -> String {
    values
        .iter()
        .map(|v| format!("{v:+.precision$}"))
        .collect::<Vec<_>>()
        .join("  ")
}

impl fmt::Display for CommissionResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "                 cable 1    cable 2    cable 3    cable 4"
        )?;
        writeln!(f, "rest current A   {}", list(&self.rest_currents_a, 6))?;
        writeln!(f, "slack cm         {}", list(&self.slack_cm, 6))?;
        writeln!(f, "pulled in cm     {}", list(&self.take_up_cm, 6))?;
        writeln!(f, "load A           {}", list(&self.loads_a, 6))?;
        writeln!(f, "zero turns       {}", list(&self.zeros, 6))?;
        writeln!(f, "previous turns   {}", list(&self.previous_zeros, 6))?;
        writeln!(
            f,
            "pretension {} A per cable; balancing moves: {}; {:.1} s from the enable",
            self.pretension_a, self.moves, self.duration_s
        )?;
        match self.tilt {
            Some(t) => {
                writeln!(
                    f,
                    "IMU tilt at the balanced pose {:.3}° (roll {:+.3}°, pitch {:+.3}°): the \
                     IMU's misalignment",
                    t.tilt_deg, t.roll_deg, t.pitch_deg
                )?;
                if self.mounting_corrected {
                    writeln!(f, "mounting corrected in roll and pitch (imu_mounting)")?;
                }
            }
            None => writeln!(f, "IMU tilt not checked")?,
        }
        write!(f, "{}", self.alignment_advice)
    }
}
