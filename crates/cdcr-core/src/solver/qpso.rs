//! Quantum-behaved particle swarm optimisation (paper eqs 26–28; Sun et al., Evol. Comput.
//! 20(3), 2012), the rolling optimisation of QPSO-MPC.
//!
//! Each generation, with `mbest` the mean of the personal bests (eq 26), every particle moves
//! per dimension to
//!
//! `p = σ·P_i + (1 − σ)·P_g` (eq 27), `x ← p ± η·|mbest − x|·ln(1/u)` (eq 28),
//!
//! `σ` uniform on `[0, 1)`, `u` uniform on `(0, 1]`, the sign a fair coin; the
//! contraction–expansion coefficient `η` falls linearly from `η_start = 1.0` to
//! `η_end = 0.5` over the generations; positions are clamped to the box.

use serde::{Deserialize, Serialize};

use crate::cost::Range;
use crate::error::CoreError;

use super::rng::{SwarmDraws, SwarmGenerator, qpso_draws, qpso_draws_v2};
use super::swarm::{Particles, Swarm, SwarmObjective, SwarmRule, SwarmSettings, clamp, mean_of};

/// Settings of [`QpsoSolver`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QpsoSettings {
    /// Particles, iterations, warm start.
    #[serde(flatten)]
    pub swarm: SwarmSettings,
    /// Contraction–expansion coefficient `η` at the first generation.
    pub eta_start: f64,
    /// `η` at the last generation.
    pub eta_end: f64,
}

impl Default for QpsoSettings {
    fn default() -> Self {
        Self {
            swarm: SwarmSettings::default(),
            eta_start: 1.0,
            eta_end: 0.5,
        }
    }
}

/// The range of `η` at the start and at the end of a step's generations.
pub const ETA: Range = Range::new(1e-6, 2.0);

impl QpsoSettings {
    /// Checks the budget and `0 < η ≤ 2` at both ends (QPSO diverges for `η` much above 1.78).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.swarm.validate()?;
        ETA.check("eta_start", self.eta_start)?;
        ETA.check("eta_end", self.eta_end)
    }

    /// `η` at generation `t` of `iterations` (eq 28's schedule).
    #[must_use]
    pub fn eta(&self, t: usize, iterations: usize) -> f64 {
        if iterations <= 1 {
            return self.eta_start;
        }
        #[allow(clippy::cast_precision_loss)]
        let fraction = t as f64 / (iterations - 1) as f64;
        self.eta_start + (self.eta_end - self.eta_start) * fraction
    }
}

/// QPSO over the box of the step's problem.
pub type QpsoSolver = Swarm<QpsoRule>;

/// QPSO's move (eqs 26–28): every particle jumps about its local attractor, by a distance drawn
/// in proportion to its distance from `mbest`.
#[derive(Clone, Debug, Default)]
pub struct QpsoRule {
    /// One generation's raw 64-bit draws.
    raw: Vec<u64>,
    /// One generation's `σ`, coordinate by coordinate, particle by particle.
    sigma: Vec<f64>,
    /// One generation's `±ln(1/u)`, likewise.
    jump: Vec<f64>,
}

impl SwarmRule for QpsoRule {
    const NAME: &'static str = "qpso";
    type Settings = QpsoSettings;

    fn eta(settings: &QpsoSettings, t: usize) -> Option<f64> {
        Some(settings.eta(t, settings.swarm.iterations))
    }

    #[inline(always)]
    fn advance<O: SwarmObjective + ?Sized>(
        &mut self,
        settings: &QpsoSettings,
        t: usize,
        objective: &O,
        p: &mut Particles,
        rng: &mut SwarmDraws,
    ) {
        let (n, count) = (objective.dim(), p.count);
        #[allow(clippy::cast_precision_loss)]
        let inv_count = 1.0 / count as f64;
        let eta = settings.eta(t, settings.swarm.iterations);
        // The generation's σ and ±ln(1/u), coordinate by coordinate, particle by particle:
        // raw draws first, then their transformation, each a loop that vectorises.
        self.raw.resize(n * count, 0);
        rng.fill(&mut self.raw);
        self.sigma.resize(n * count, 0.0);
        self.jump.resize(n * count, 0.0);
        match rng.generator() {
            SwarmGenerator::Lanes => qpso_draws(&self.raw, &mut self.sigma, &mut self.jump),
            SwarmGenerator::Stream => qpso_draws_v2(&self.raw, &mut self.sigma, &mut self.jump),
        }
        for d in 0..n {
            let range = d * count..(d + 1) * count;
            // Eq 26: mbest, the mean of the personal bests.
            let mean_best = mean_of(&p.best[range.clone()], inv_count);
            let global = p.leader_coordinate(d);
            let (lo, hi) = (objective.lower()[d], objective.upper()[d]);
            let moving = p.position[range.clone()].iter_mut();
            let draws = self.sigma[range.clone()]
                .iter()
                .zip(&self.jump[range.clone()]);
            for ((x, &own), (&sigma, &jump)) in moving.zip(&p.best[range]).zip(draws) {
                // Eq 27: the local attractor between personal and global best.
                let attractor = sigma * own + (1.0 - sigma) * global;
                // Eq 28.
                let step = eta * (mean_best - *x).abs() * jump;
                *x = clamp(attractor + step, lo, hi);
            }
        }
    }

    fn budget(settings: &QpsoSettings) -> SwarmSettings {
        settings.swarm
    }
}
