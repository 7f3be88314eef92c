//! Balancing one antagonistic pair at rest: from the loads of its two cables to the next move.
//!
//! A pair `(a, b)` (cables 1–3 or 2–4) has two modes. Its *common* mode pulls both cables in
//! together: the mean load `L̄ = (L_a + L_b)/2` rises, the robot does not bend. Its
//! *differential* mode pulls `a` in by `Δ` and pays `b` out by `Δ`: the load difference
//! `L_a − L_b` rises, the shape changes. The errors
//!
//! ```text
//! e_c = P − L̄            (P: the pretension)
//! e_d = L_a − L_b
//! ```
//!
//! are driven to zero by the move (cm, positive paid out)
//!
//! ```text
//! Δ_c = −g_c·e_c,  Δ_d = g_d·e_d,   Δa = Δ_c + Δ_d,  Δb = Δ_c − Δ_d
//! ```
//!
//! with gains `g = 1/S` from the sensitivities `S_c = ∂L̄/∂(pull-in)` and `S_d = ∂(L_a − L_b)/
//! ∂Δ` (A/cm). A balanced pair (`e_d = 0`) holds no bend: `L_a − L_b = −c·k_b·u` (see
//! [`crate::sim::cables`]). The sensitivities are the robot's and not known in advance: each
//! starts at the configuration's guess and is re-estimated from what each move did (a secant,
//! blended geometrically with the estimate so far: `S ← √(S·S_seen)`, `S_seen = |Δe/Δx|`). A
//! move whose error did not change the way it should (play in the cable, noise) makes the mode
//! look less sensitive (`S ← S/1.6`: the next move is larger). Each estimate stays within 1/10
//! to 10 times its guess, and moves too small to tell anything (their expected change below
//! three tolerances) teach nothing. Moves are clamped to [`CommissionConfig::max_step_cm`] per
//! cable, both modes scaled together.

use super::config::CommissionConfig;

/// A move teaches a sensitivity only if it was expected to change the error by this many
/// tolerances (smaller changes drown in the noise).
const LEARN_ABOVE: f64 = 3.0;
/// The range of each sensitivity around its guess.
const SENSITIVITY_RANGE: f64 = 10.0;
/// How much less sensitive a mode that did not answer a move is taken to be.
const UNANSWERED: f64 = 1.6;

/// One pair's balancing state (see the [module documentation](self)).
#[derive(Clone, Debug, PartialEq)]
pub struct PairBalance {
    /// `S_c`, `S_d`, A/cm.
    sensitivity: [f64; 2],
    guess: [f64; 2],
    /// The errors `(e_c, e_d)` and the mode moves `(Δ_c, Δ_d)` of the last move.
    last: Option<([f64; 2], [f64; 2])>,
}

/// The errors of a pair at loads `(l_a, l_b)` (A): `(e_c, e_d)`.
#[must_use]
pub fn pair_errors(config: &CommissionConfig, l_a: f64, l_b: f64) -> (f64, f64) {
    (config.pretension_a - 0.5 * (l_a + l_b), l_a - l_b)
}

/// Whether a pair at loads `(l_a, l_b)` is pretensioned and balanced within the tolerances.
#[must_use]
pub fn converged(config: &CommissionConfig, l_a: f64, l_b: f64) -> bool {
    let (e_c, e_d) = pair_errors(config, l_a, l_b);
    e_c.abs() <= config.pretension_tolerance_a && e_d.abs() <= config.balance_tolerance_a
}

/// A mode's sensitivity after a move `moved` (cm) changed its error by `change` (A); `sign`:
/// how the error answers a positive move (`+1` common, `−1` differential).
fn learn(s: f64, guess: f64, moved: f64, change: f64, sign: f64, tolerance: f64) -> f64 {
    if s * moved.abs() < LEARN_ABOVE * tolerance {
        return s;
    }
    let seen = sign * change / moved;
    let next = if seen > 0.0 {
        (s * seen).sqrt()
    } else {
        s / UNANSWERED
    };
    next.clamp(guess / SENSITIVITY_RANGE, guess * SENSITIVITY_RANGE)
}

impl PairBalance {
    /// A pair's balancing with the configuration's guesses.
    #[must_use]
    pub fn new(config: &CommissionConfig) -> Self {
        let guess = [config.common_a_per_cm, config.differential_a_per_cm];
        Self {
            sensitivity: guess,
            guess,
            last: None,
        }
    }

    /// The sensitivities in use `(S_c, S_d)`, A/cm.
    #[must_use]
    pub fn sensitivities(&self) -> (f64, f64) {
        (self.sensitivity[0], self.sensitivity[1])
    }

    /// The next move `[Δa, Δb]` (cm, positive paid out) of a pair at loads `(l_a, l_b)` (A);
    /// `[0, 0]` for a converged pair.
    pub fn next_move(&mut self, config: &CommissionConfig, l_a: f64, l_b: f64) -> [f64; 2] {
        let (e_c, e_d) = pair_errors(config, l_a, l_b);
        let tolerance = [config.pretension_tolerance_a, config.balance_tolerance_a];
        if let Some((before, moved)) = self.last.take() {
            // Pulling in (Δ_c < 0) raises the mean load: e_c falls by S_c·|Δ_c|, i.e. changes by
            // +S_c·Δ_c; paying a out (Δ_d > 0) lowers L_a − L_b by S_d·Δ_d.
            for (k, (error, sign)) in [(e_c, 1.0), (e_d, -1.0)].into_iter().enumerate() {
                self.sensitivity[k] = learn(
                    self.sensitivity[k],
                    self.guess[k],
                    moved[k],
                    error - before[k],
                    sign,
                    tolerance[k],
                );
            }
        }
        if converged(config, l_a, l_b) {
            return [0.0; 2];
        }
        // A mode already within its tolerance is left alone.
        let common = if e_c.abs() > tolerance[0] {
            -e_c / self.sensitivity[0]
        } else {
            0.0
        };
        let differential = if e_d.abs() > tolerance[1] {
            e_d / self.sensitivity[1]
        } else {
            0.0
        };
        let largest = (common + differential)
            .abs()
            .max((common - differential).abs());
        let scale = if largest > config.max_step_cm {
            config.max_step_cm / largest
        } else {
            1.0
        };
        let (common, differential) = (common * scale, differential * scale);
        self.last = Some(([e_c, e_d], [common, differential]));
        [common + differential, common - differential]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear pair: the mean load rises by `s_c` A per cm pulled in, the difference by `s_d`
    /// per differential cm, which reaches the shape through `play` cm of dead band; returns
    /// the moves it took and the loads there.
    fn settle(s_c: f64, s_d: f64, play: f64, config: &CommissionConfig) -> (usize, f64, f64) {
        let mut balance = PairBalance::new(config);
        let (mut pull, mut diff, mut driven) = (0.0_f64, 0.13_f64, 0.13_f64);
        for k in 0..config.max_moves as usize {
            let mean = s_c * pull;
            let d = s_d * driven;
            let (l_a, l_b) = (mean + d / 2.0, mean - d / 2.0);
            if converged(config, l_a, l_b) {
                return (k, l_a, l_b);
            }
            let [da, db] = balance.next_move(config, l_a, l_b);
            pull -= 0.5 * (da + db);
            diff -= 0.5 * (da - db);
            driven = driven.clamp(diff - play / 2.0, diff + play / 2.0);
        }
        (config.max_moves as usize, f64::NAN, f64::NAN)
    }

    #[test]
    fn a_pair_balances_whatever_its_stiffness_within_a_decade() {
        let config = CommissionConfig::default();
        for (s_c, s_d, play, most) in [
            (2.5, 1.0, 0.0, 3),
            (2.5, 1.0, 0.05, 5),
            (10.0, 4.0, 0.0, 7),
            (0.6, 0.3, 0.0, 8),
            (25.0, 1.0, 0.05, 13),
            (2.5, 8.0, 0.0, 7),
        ] {
            let (moves, l_a, l_b) = settle(s_c, s_d, play, &config);
            assert!(
                moves <= most,
                "S = ({s_c}, {s_d}), play {play}: {moves} moves, more than {most}"
            );
            assert!((l_a - l_b).abs() <= config.balance_tolerance_a);
            assert!((0.5 * (l_a + l_b) - config.pretension_a).abs() <= 0.02);
        }
    }

    #[test]
    fn moves_pull_in_below_the_pretension_and_shift_towards_the_lighter_cable() {
        let config = CommissionConfig::default();
        let mut b = PairBalance::new(&config);
        // Both light, a heavier: pull both in, a less than b.
        let [da, db] = b.next_move(&config, 0.12, 0.08);
        assert!(da < 0.0 && db < 0.0 && da > db, "{da} {db}");
        // Both at the pretension, a heavier: pay a out, pull b in, by as much.
        let mut b = PairBalance::new(&config);
        let [da, db] = b.next_move(&config, 0.26, 0.24);
        assert!(da > 0.0 && (da + db).abs() < 1e-12, "{da} {db}");
        // Far off: clamped to the largest step.
        let mut b = PairBalance::new(&config);
        let [da, db] = b.next_move(&config, 0.0, 0.0);
        assert!((da.abs().max(db.abs()) - config.max_step_cm).abs() < 1e-12);
        assert_eq!(b.next_move(&config, 0.25, 0.25), [0.0, 0.0]);
    }
}
