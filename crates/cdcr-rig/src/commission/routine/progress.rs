//! How far commissioning is: the fraction done and the progress report.

use super::{Commissioning, Phase};
use crate::commission::report::{CommissionProgress, Stage};

impl Commissioning {
    /// How much is done, 0–1 (see [`CommissionProgress::fraction`]).
    pub(super) fn fraction(&self) -> f64 {
        let c = &self.config;
        match self.stage {
            Stage::Enable => 0.0,
            Stage::Release => match self.phase {
                Phase::Move => 0.02,
                Phase::Settle(_) => 0.06,
                Phase::Measure(_) => 0.08,
            },
            Stage::TakeUp => {
                let parts: f64 = (0..4)
                    .map(|i| {
                        if self.tight[i] {
                            1.0
                        } else {
                            (0.9 * (self.released[i] - self.targets[i]) / c.max_take_up_cm)
                                .clamp(0.0, 0.9)
                        }
                    })
                    .sum();
                0.1 + 0.35 * parts / 4.0
            }
            Stage::Tension => {
                let done = match self.first_error {
                    Some(first) if first > 1.0 => {
                        (1.0 - self.last_error.max(1.0).ln() / first.ln()).clamp(0.0, 1.0)
                    }
                    _ => 0.0,
                };
                0.45 + 0.35 * done
            }
            Stage::Tilt => {
                let left = match self.phase {
                    Phase::Measure(until) => ((until - self.elapsed) / c.tilt_window_s).max(0.0),
                    _ => 1.0,
                };
                0.8 + 0.2 * (1.0 - left.min(1.0))
            }
            Stage::Done => 1.0,
        }
    }

    pub(super) fn progress(&self) -> CommissionProgress {
        CommissionProgress {
            stage: self.stage,
            detail: self.detail.clone(),
            fraction: self.fraction(),
            elapsed_s: self.elapsed,
            cables_cm: self.targets,
            currents_a: self.currents,
            loads_a: self.loads,
            tight: self.tight,
            moves: self.moves,
            tilt: self.tilt,
        }
    }
}

/// Four currents as text, A.
pub(super) fn amps(values: &[f64; 4]) -> String {
    let parts: Vec<String> = values.iter().map(|v| format!("{v:.3}")).collect();
    format!("[{}] A", parts.join(", "))
}
