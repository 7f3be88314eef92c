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

use crate::cost::{QpProblem, check_range};
use crate::error::CoreError;

use super::rng::{NaturalLog, SwarmRng};
use super::swarm::{
    Objective, Particles, SwarmObjective, SwarmObserver, SwarmResult, SwarmSettings, clamp, mean_of,
};
use super::{Solution, Solver};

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

impl QpsoSettings {
    /// Checks the budget and `0 < η ≤ 2` at both ends (QPSO diverges for `η` much above 1.78).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.swarm.validate()?;
        check_range("qpso.eta_start", self.eta_start, 1e-6, 2.0)?;
        check_range("qpso.eta_end", self.eta_end, 1e-6, 2.0)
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
#[derive(Clone, Debug)]
pub struct QpsoSolver {
    settings: QpsoSettings,
    rng: SwarmRng,
    objective: Objective,
    particles: Particles,
    /// One generation's raw 64-bit draws.
    raw: Vec<u64>,
    /// One generation's `(σ, ±ln(1/u))`, particle by particle.
    draws: Vec<(f64, f64)>,
    log: NaturalLog,
}

impl QpsoSolver {
    /// A solver with `settings`, its random stream started from `seed`.
    #[must_use]
    pub fn new(settings: QpsoSettings, seed: u64) -> Self {
        Self {
            settings,
            rng: SwarmRng::from_seed(seed),
            objective: Objective::default(),
            particles: Particles::default(),
            raw: Vec::new(),
            draws: Vec::new(),
            log: NaturalLog,
        }
    }
}

impl Solver for QpsoSolver {
    fn name(&self) -> &'static str {
        "qpso"
    }

    fn solve(
        &mut self,
        problem: &QpProblem,
        warm_start: Option<&[f64]>,
    ) -> Result<Solution, CoreError> {
        self.solve_observed(problem, warm_start, &mut ())
    }
}

impl QpsoSolver {
    /// As [`Solver::solve`], with `observer` watching the generations (same result).
    ///
    /// # Errors
    /// [`CoreError::DimensionMismatch`] for an inconsistent problem.
    pub fn solve_observed<W: SwarmObserver + ?Sized>(
        &mut self,
        problem: &QpProblem,
        warm_start: Option<&[f64]>,
        observer: &mut W,
    ) -> Result<Solution, CoreError> {
        problem.validate()?;
        let mut objective = core::mem::take(&mut self.objective);
        objective.prepare(problem, self.settings.swarm.penalty);
        let result = self.minimize_observed(&mut objective, warm_start, observer);
        self.objective = objective;
        Ok(result.into_solution(problem))
    }

    /// Minimises any [`SwarmObjective`] over its box; `warm_start` seeds one particle if the
    /// settings allow it.
    pub fn minimize<O: SwarmObjective + ?Sized>(
        &mut self,
        objective: &mut O,
        warm_start: Option<&[f64]>,
    ) -> SwarmResult {
        self.minimize_observed(objective, warm_start, &mut ())
    }

    /// As [`minimize`](Self::minimize), with `observer` watching every generation (same result).
    #[inline]
    pub fn minimize_observed<O: SwarmObjective + ?Sized, W: SwarmObserver + ?Sized>(
        &mut self,
        objective: &mut O,
        warm_start: Option<&[f64]>,
        observer: &mut W,
    ) -> SwarmResult {
        let swarm = self.settings.swarm;
        let (n, count) = (objective.dim(), swarm.particles);
        let warm = if swarm.warm_start { warm_start } else { None };
        let p = &mut self.particles;
        p.initialize(objective, count, warm, &mut self.rng);
        observer.begin(objective.lower(), objective.upper(), count);
        observer.generation(0, p, Some(self.settings.eta(0, swarm.iterations)));
        // A local copy keeps the generator's state in registers.
        let mut rng = self.rng.clone();
        #[allow(clippy::cast_precision_loss)]
        let inv_count = 1.0 / count as f64;

        for t in 0..swarm.iterations {
            let eta = self.settings.eta(t, swarm.iterations);
            // The generation's (σ, ±ln(1/u)), coordinate by coordinate, particle by particle;
            // the sign of eq 28 is chosen without a branch on the coin.
            // Raw draws first, then their transformation, so the generator's serial chain and
            // the independent logarithms each run in a loop of their own.
            self.raw.resize(n * count, 0);
            for raw in &mut self.raw {
                *raw = rng.next_u64();
            }
            self.draws.resize(n * count, (0.0, 0.0));
            for (draw, &raw) in self.draws.iter_mut().zip(&self.raw) {
                let (sigma, u, plus) = SwarmRng::qpso_triple_from(raw);
                let magnitude = -self.log.ln(u);
                *draw = (sigma, if plus { magnitude } else { -magnitude });
            }
            for d in 0..n {
                let range = d * count..(d + 1) * count;
                // Eq 26: mbest, the mean of the personal bests.
                let mean_best = mean_of(&p.best[range.clone()], inv_count);
                let global = p.leader_coordinate(d);
                let (lo, hi) = (objective.lower()[d], objective.upper()[d]);
                let moving = p.position[range.clone()].iter_mut();
                let pulls = p.best[range.clone()].iter().zip(&self.draws[range]);
                for (x, (&own, &(sigma, signed_log))) in moving.zip(pulls) {
                    // Eq 27: the local attractor between personal and global best.
                    let attractor = sigma * own + (1.0 - sigma) * global;
                    // Eq 28.
                    let step = eta * (mean_best - *x).abs() * signed_log;
                    *x = clamp(attractor + step, lo, hi);
                }
            }
            objective.evaluate(&p.position, &mut p.cost);
            p.keep_better();
            p.elect_leader();
            let next =
                (t + 1 < swarm.iterations).then(|| self.settings.eta(t + 1, swarm.iterations));
            observer.generation(t + 1, p, next);
        }
        self.rng = rng;
        p.result(n, swarm.iterations)
    }
}
