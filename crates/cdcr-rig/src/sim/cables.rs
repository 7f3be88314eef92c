//! What commissioning needs of the simulated rig: cables that start slack, encoders that read
//! arbitrary positions at power-up, the cables' tension, and the motor currents that hold it.
//!
//! The core's plant ([`cdcr_core::plant::SimulatedPlant`]) moves the cables kinematically: a
//! pair `(a, b)` of driven cable positions (cm paid out from the length at which the cable is
//! just taut at the straight pose, after each cable's play band) takes the shape
//! `u = pair_shape(a, b)` (cable `a`'s path change, eq 2's sign): straight while both are slack,
//! bent by the first one pulled in past taut, and compressed by `δ = −(a + b)/2` when both are
//! pulled in past taut. [`CableMechanics`] adds the forces to that shape:
//!
//! ```text
//! T_a = k_ax·δ⁺ + k_b·max(0, −u)      if cable a is taut, else 0
//! T_b = k_ax·δ⁺ + k_b·max(0,  u)      if cable b is taut, else 0      (δ⁺ = max(0, δ))
//! ```
//!
//! so that a pair's tension difference holds the bend, `T_a − T_b = −k_b·u` (the backbone's
//! bending moment `r·(T_a − T_b) = EI·θ/L` with `|u| = r·θ`: `k_b = EI/(L·r²)`), and the two
//! tensions rise together by `k_ax` per cm a balanced pair is pulled in (the cables' stretch and
//! the backbone's compression in series). Tightening one cable of a free robot bends it; only
//! both together pretension it straight.
//!
//! The drive holding cable `i` reports the current
//!
//! ```text
//! I_i = −d_i·c·T_i + f·sgn(ω_i) + o_i + n
//! ```
//!
//! with `c` the amperes per newton of tension (`c = r_spool/(N·k_t)`: the spool's radius over
//! the gear ratio and the motor's torque constant), `d_i` the spool's direction (a cable under
//! tension pulls towards paying out; the motor holds it with torque the other way), `f` the
//! Coulomb friction current while the motor turns (`ω_i` its speed), `o_i` the current
//! sensor's offset (drawn once) and `n` white noise.

use cdcr_core::plant::actuation::{pair_shape, pair_slack};
use cdcr_core::plant::noise::GaussianNoise;

use crate::error::RigError;

/// Noise streams of the simulated rig's own draws (the plant's are 1–4).
const STREAM_CURRENT_OFFSET: u64 = 0x101;
const STREAM_CURRENT_NOISE: u64 = 0x102;
const STREAM_POWER_UP: u64 = 0x103;

/// Motor speeds below this count as standing still for the friction current, turns/s.
const STANDSTILL: f64 = 1e-6;

/// The simulated cables' forces and the drives' currents (see the [module documentation](self)).
/// The defaults: a 2 mm spring-steel backbone of 30 cm with the cables at 1.5 cm (`EI ≈ 0.16
/// N·m²`: `k_b ≈ 20 N/cm`), a pair that stiffens by 50 N/cm pulled in, motors of `k_t = 0.033
/// N·m/A` behind 6:1 onto 1 cm spools (0.05 A/N: 5 N of tension is 0.25 A).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CableMechanics {
    /// `k_ax`: each cable's tension per cm a balanced pair is pulled in past taut, N/cm.
    pub axial_n_per_cm: f64,
    /// `k_b`: a pair's tension difference per cm of its shape `u`, N/cm.
    pub bending_n_per_cm: f64,
    /// `c`: motor current per newton of cable tension, A/N.
    pub amps_per_newton: f64,
    /// `f`: the friction current while the motor turns, A.
    pub friction_a: f64,
    /// The current sensors' offsets `o_i`: standard deviation of their draw, A.
    pub offset_a: f64,
    /// `n`: standard deviation of each current reading's noise, A.
    pub noise_a: f64,
}

impl Default for CableMechanics {
    fn default() -> Self {
        Self {
            axial_n_per_cm: 50.0,
            bending_n_per_cm: 20.0,
            amps_per_newton: 0.05,
            friction_a: 0.01,
            offset_a: 0.005,
            noise_a: 0.003,
        }
    }
}

impl CableMechanics {
    /// Checks every figure is finite and not negative, and the stiffnesses and `c` positive.
    ///
    /// # Errors
    /// [`RigError::Config`] naming the figure.
    pub fn validate(&self) -> Result<(), RigError> {
        for (name, value, positive) in [
            ("axial_n_per_cm", self.axial_n_per_cm, true),
            ("bending_n_per_cm", self.bending_n_per_cm, true),
            ("amps_per_newton", self.amps_per_newton, true),
            ("friction_a", self.friction_a, false),
            ("offset_a", self.offset_a, false),
            ("noise_a", self.noise_a, false),
        ] {
            if !(value.is_finite() && (value > 0.0 || (!positive && value == 0.0))) {
                return Err(RigError::Config(format!(
                    "simulated cable mechanics: {name} = {value} must be {}",
                    if positive { "positive" } else { "≥ 0" }
                )));
            }
        }
        Ok(())
    }

    /// The tensions of one pair, N, from its driven positions `a`, `b` (cm paid out from taut).
    #[must_use]
    pub fn pair_tensions(&self, a: f64, b: f64) -> (f64, f64) {
        let u = pair_shape(a, b);
        let (slack_a, slack_b) = pair_slack(a, b, u);
        let squeeze = self.axial_n_per_cm * (-(a + b) / 2.0).max(0.0);
        let t_a = if slack_a {
            0.0
        } else {
            squeeze + self.bending_n_per_cm * (-u).max(0.0)
        };
        let t_b = if slack_b {
            0.0
        } else {
            squeeze + self.bending_n_per_cm * u.max(0.0)
        };
        (t_a, t_b)
    }

    /// The four cables' tensions, N, from their driven positions (pairs 1–3 and 2–4).
    #[must_use]
    pub fn tensions(&self, driven: &[f64; 4]) -> [f64; 4] {
        let (t1, t3) = self.pair_tensions(driven[0], driven[2]);
        let (t2, t4) = self.pair_tensions(driven[1], driven[3]);
        [t1, t2, t3, t4]
    }
}

/// The drives' current sensors: the mechanics, each sensor's offset and the noise stream.
#[derive(Clone, Debug)]
pub struct CurrentSensors {
    mechanics: CableMechanics,
    offsets: [f64; 4],
    noise: GaussianNoise,
}

impl CurrentSensors {
    /// Sensors for `mechanics`, their offsets and noise drawn from `seed`.
    #[must_use]
    pub fn new(mechanics: CableMechanics, seed: u64) -> Self {
        let mut draw = GaussianNoise::new(seed, STREAM_CURRENT_OFFSET);
        let offsets = core::array::from_fn(|_| draw.sample(mechanics.offset_a));
        Self {
            mechanics,
            offsets,
            noise: GaussianNoise::new(seed, STREAM_CURRENT_NOISE),
        }
    }

    /// The mechanics.
    #[must_use]
    pub fn mechanics(&self) -> &CableMechanics {
        &self.mechanics
    }

    /// Each sensor's offset, A.
    #[must_use]
    pub fn offsets(&self) -> [f64; 4] {
        self.offsets
    }

    /// What drive `i` reports holding `tension` N through a spool of `direction` (±1) with its
    /// motor turning at `motor_speed` turns/s, A.
    pub fn read(&mut self, i: usize, tension: f64, direction: f64, motor_speed: f64) -> f64 {
        let m = &self.mechanics;
        let friction = if motor_speed.abs() > STANDSTILL {
            m.friction_a * motor_speed.signum()
        } else {
            0.0
        };
        -direction * m.amps_per_newton * tension
            + friction
            + self.offsets.get(i).copied().unwrap_or(0.0)
            + self.noise.sample(m.noise_a)
    }
}

/// How the simulated rig comes up: slack cables and encoders that read anything. The default
/// simulation is taut at the straight pose with every encoder at its configured zero; this is
/// what a real rig with relative encoders looks like after power-on.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PowerUp {
    /// Each cable's slack, cm: paid out beyond its length taut at the straight pose (≥ 0).
    pub slack_cm: [f64; 4],
    /// What each motor's encoder reads, turns.
    pub encoder_turns: [f64; 4],
}

impl PowerUp {
    /// Slack of 0.2–1.0 cm and encoders at −3–3 turns, drawn from `seed`.
    #[must_use]
    pub fn drawn(seed: u64) -> Self {
        let mut draw = GaussianNoise::new(seed, STREAM_POWER_UP);
        let slack_cm = core::array::from_fn(|_| draw.uniform(0.2, 1.0));
        let encoder_turns = core::array::from_fn(|_| draw.uniform(-3.0, 3.0));
        Self {
            slack_cm,
            encoder_turns,
        }
    }

    /// Checks the slack is in `[0, 5]` cm and the encoder readings finite.
    ///
    /// # Errors
    /// [`RigError::Config`].
    pub fn validate(&self) -> Result<(), RigError> {
        for s in self.slack_cm {
            if !(s.is_finite() && (0.0..=5.0).contains(&s)) {
                return Err(RigError::Config(format!(
                    "power-up slack {s} cm must be in [0, 5]"
                )));
            }
        }
        if let Some(t) = self.encoder_turns.iter().find(|t| !t.is_finite()) {
            return Err(RigError::Config(format!(
                "power-up encoder reading {t} turns must be finite"
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pair_pulls_but_never_pushes_and_its_difference_holds_the_bend() {
        let m = CableMechanics::default();
        // Both slack: no tension.
        assert_eq!(m.pair_tensions(0.4, 0.2), (0.0, 0.0));
        // One pulled in past taut, the other slack: it holds the bend alone.
        let (a, b) = m.pair_tensions(-0.1, 0.5);
        assert!((a - 20.0 * 0.1).abs() < 1e-12 && b == 0.0, "{a} {b}");
        // Both pulled in by 0.1 cm: balanced, 5 N each.
        let (a, b) = m.pair_tensions(-0.1, -0.1);
        assert!(
            (a - 5.0).abs() < 1e-12 && (b - 5.0).abs() < 1e-12,
            "{a} {b}"
        );
        // Pulled in unevenly: the difference is k_b·u, the mean rises with the squeeze.
        let (a, b) = m.pair_tensions(-0.15, -0.05);
        let u = pair_shape(-0.15, -0.05);
        assert!(
            (a - b + m.bending_n_per_cm * u).abs() < 1e-12,
            "{a} {b} {u}"
        );
        assert!(a > b, "the cable pulled in more holds the bend");
    }

    #[test]
    fn the_current_holds_the_tension_against_the_spool() {
        let m = CableMechanics {
            offset_a: 0.0,
            noise_a: 0.0,
            ..CableMechanics::default()
        };
        let mut s = CurrentSensors::new(m, 1);
        assert!((s.read(0, 5.0, 1.0, 0.0) + 0.25).abs() < 1e-12);
        assert!((s.read(0, 5.0, -1.0, 0.0) - 0.25).abs() < 1e-12);
        assert!((s.read(0, 0.0, 1.0, -2.0) + 0.01).abs() < 1e-12, "friction");
        assert!(m.validate().is_ok());
        assert!(
            CableMechanics {
                axial_n_per_cm: 0.0,
                ..m
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn power_ups_are_drawn_in_range_and_checked() {
        let p = PowerUp::drawn(7);
        assert!(p.validate().is_ok());
        assert!(p.slack_cm.iter().all(|s| (0.2..1.0).contains(s)), "{p:?}");
        assert!(p.encoder_turns.iter().all(|t| t.abs() <= 3.0), "{p:?}");
        assert_ne!(PowerUp::drawn(7), PowerUp::drawn(8));
        let bad = PowerUp {
            slack_cm: [0.1, -0.1, 0.0, 0.0],
            ..p
        };
        assert!(bad.validate().is_err());
    }
}
