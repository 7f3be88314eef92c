//! Global-best particle swarm optimisation (the paper's PSO-MPC baseline), with Clerc's
//! constriction defaults `w = 0.7298`, `c₁ = c₂ = 1.49618`:
//!
//! `v ← w·v + c₁·r₁·(P_i − x) + c₂·r₂·(P_g − x)`, `x ← x + v`,
//!
//! `r₁, r₂` uniform on `[0, 1)` per dimension; velocities clamped to the box width, positions to
//! the box.

use serde::{Deserialize, Serialize};

use crate::cost::{QpProblem, check_range};
use crate::error::CoreError;

use super::rng::SwarmRng;
use super::swarm::{
    Objective, Particles, SwarmObjective, SwarmObserver, SwarmResult, SwarmSettings, clamp,
};
use super::{Solution, Solver};

/// Settings of [`PsoSolver`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PsoSettings {
    /// Particles, iterations, warm start.
    #[serde(flatten)]
    pub swarm: SwarmSettings,
    /// Inertia weight `w`.
    pub inertia: f64,
    /// Cognitive coefficient `c₁` (pull to the personal best).
    pub cognitive: f64,
    /// Social coefficient `c₂` (pull to the global best).
    pub social: f64,
}

impl Default for PsoSettings {
    fn default() -> Self {
        Self {
            swarm: SwarmSettings::default(),
            inertia: 0.7298,
            cognitive: 1.49618,
            social: 1.49618,
        }
    }
}

impl PsoSettings {
    /// Checks the budget and that the coefficients are finite and in `[0, 4]`.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.swarm.validate()?;
        check_range("pso.inertia", self.inertia, 0.0, 1.5)?;
        check_range("pso.cognitive", self.cognitive, 0.0, 4.0)?;
        check_range("pso.social", self.social, 0.0, 4.0)
    }
}

/// PSO over the box of the step's problem.
#[derive(Clone, Debug)]
pub struct PsoSolver {
    settings: PsoSettings,
    rng: SwarmRng,
    objective: Objective,
    particles: Particles,
    velocity: Vec<f64>,
    /// One generation's `(r₁, r₂)`, coordinate by coordinate.
    draws: Vec<(f64, f64)>,
}

impl PsoSolver {
    /// A solver with `settings`, its random stream started from `seed`.
    #[must_use]
    pub fn new(settings: PsoSettings, seed: u64) -> Self {
        Self {
            settings,
            rng: SwarmRng::from_seed(seed),
            objective: Objective::default(),
            particles: Particles::default(),
            velocity: Vec::new(),
            draws: Vec::new(),
        }
    }
}

impl Solver for PsoSolver {
    fn name(&self) -> &'static str {
        "pso"
    }

    fn solve(
        &mut self,
        problem: &QpProblem,
        warm_start: Option<&[f64]>,
    ) -> Result<Solution, CoreError> {
        self.solve_observed(problem, warm_start, &mut ())
    }
}

impl PsoSolver {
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
        let PsoSettings {
            swarm,
            inertia,
            cognitive,
            social,
        } = self.settings;
        let (n, count) = (objective.dim(), swarm.particles);
        let warm = if swarm.warm_start { warm_start } else { None };
        let p = &mut self.particles;
        p.initialize(objective, count, warm, &mut self.rng);
        observer.begin(objective.lower(), objective.upper(), count);
        observer.generation(0, p, None);
        // A local copy keeps the generator's state in registers.
        let mut rng = self.rng.clone();

        // Initial velocities: half the way to another random point of the box (SPSO 2011).
        self.velocity.clear();
        self.velocity.resize(n * count, 0.0);
        for i in 0..count {
            for d in 0..n {
                let k = d * count + i;
                let target = rng.between(objective.lower()[d], objective.upper()[d]);
                self.velocity[k] = 0.5 * (target - p.position[k]);
            }
        }

        for t in 0..swarm.iterations {
            // The generation's (r₁, r₂), coordinate by coordinate, particle by particle.
            self.draws.resize(n * count, (0.0, 0.0));
            for draw in &mut self.draws {
                *draw = rng.unit_pair();
            }
            for d in 0..n {
                let (lo, hi) = (objective.lower()[d], objective.upper()[d]);
                let width = hi - lo;
                let global = p.leader_coordinate(d);
                let range = d * count..(d + 1) * count;
                let moving = p.position[range.clone()]
                    .iter_mut()
                    .zip(&mut self.velocity[range.clone()]);
                let pulls = p.best[range.clone()].iter().zip(&self.draws[range]);
                for ((x, v), (&own, &(r1, r2))) in moving.zip(pulls) {
                    let velocity =
                        inertia * *v + cognitive * r1 * (own - *x) + social * r2 * (global - *x);
                    let velocity = clamp(velocity, -width, width);
                    *v = velocity;
                    *x = clamp(*x + velocity, lo, hi);
                }
            }
            objective.evaluate(&p.position, &mut p.cost);
            p.keep_better();
            p.elect_leader();
            observer.generation(t + 1, p, None);
        }
        self.rng = rng;
        p.result(n, swarm.iterations)
    }
}
