//! The rolling optimisation: three solvers of the step's [`QpProblem`] behind one trait.
//!
//! | solver | module | the paper's controller |
//! |---|---|---|
//! | exact interior-point QP ([`clarabel`]) | [`qp`] | MPC |
//! | exact dense dual active-set QP (Goldfarb–Idnani), for small problems | [`active_set`] | MPC (`method = active_set`, `auto`) |
//! | global-best PSO, Clerc constriction | [`pso`] | PSO-MPC |
//! | quantum-behaved PSO (eqs 26–28) | [`qpso`] | QPSO-MPC |
//!
//! The swarms share the objective in [`swarm`]: the slack `ε` is not a search dimension but
//! the smallest one that satisfies the softened state bounds for the particle's `ΔW` (which
//! is the QP's optimal `ε` for that `ΔW`), so the swarms minimise exactly the function the QP
//! solver does; rows that are not box bounds (control bounds beyond the first step) enter as
//! penalties.

pub mod active_set;
pub mod pso;
pub mod qp;
pub mod qpso;
pub mod rng;
pub mod swarm;

use serde::{Deserialize, Serialize};

use crate::cost::QpProblem;
use crate::error::CoreError;

pub use active_set::{ActiveSetFailure, ActiveSetSolver};
pub use pso::{PsoSettings, PsoSolver};
pub use qp::{QpFallback, QpMethod, QpSettings, QpSolver, QpStats};
pub use qpso::{QpsoSettings, QpsoSolver};
pub use swarm::{SwarmObserver, SwarmSettings, SwarmTrace};

/// The result of one rolling optimisation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Solution {
    /// The control increments `ΔW`, rad/s (2·Md).
    pub increments: Vec<f64>,
    /// The slack `ε` of the softened state bounds (the smallest that `ΔW` needs).
    pub slack: f64,
    /// The cost `F(ΔW, ε)` of eq 20 at the solution, including the constant term.
    pub cost: f64,
    /// Iterations taken (interior-point iterations, or swarm generations).
    pub iterations: u32,
    /// Objective evaluations (swarms) or linear-system solves (QP), for budgets and reports.
    pub evaluations: u32,
    /// Whether the exact solver failed to reach an optimum and these increments are its
    /// documented fallback ([`qp::QpFallback`]); always `false` for the swarms.
    pub fallback: bool,
}

/// A solver of the step's quadratic program.
pub trait Solver {
    /// A short name for logs and tables (`"qp"`, `"pso"`, `"qpso"`).
    fn name(&self) -> &'static str;

    /// Minimises `problem`. `warm_start`, if given, is a previous `ΔW` that a swarm seeds one
    /// particle with (the exact solver ignores it).
    ///
    /// # Errors
    /// [`CoreError::DimensionMismatch`] for an inconsistent problem, [`CoreError::QpNotSolved`]
    /// if the exact solver fails.
    fn solve(
        &mut self,
        problem: &QpProblem,
        warm_start: Option<&[f64]>,
    ) -> Result<Solution, CoreError>;
}

/// Which solver a controller uses, with its settings: the serde form of a choice of solver.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SolverConfig {
    /// The exact QP solver (the paper's MPC).
    Qp(QpSettings),
    /// Particle swarm optimisation (PSO-MPC).
    Pso(PsoSettings),
    /// Quantum-behaved particle swarm optimisation (QPSO-MPC).
    Qpso(QpsoSettings),
}

impl SolverConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        match self {
            SolverConfig::Qp(s) => s.validate(),
            SolverConfig::Pso(s) => s.validate(),
            SolverConfig::Qpso(s) => s.validate(),
        }
    }

    /// Builds the solver; `seed` drives the swarms' random numbers.
    ///
    /// # Errors
    /// As [`validate`](Self::validate).
    pub fn build(&self, seed: u64) -> Result<AnySolver, CoreError> {
        self.validate()?;
        Ok(match self {
            SolverConfig::Qp(s) => AnySolver::Qp(Box::new(QpSolver::new(*s))),
            SolverConfig::Pso(s) => AnySolver::Pso(PsoSolver::new(*s, seed)),
            SolverConfig::Qpso(s) => AnySolver::Qpso(QpsoSolver::new(*s, seed)),
        })
    }
}

/// Any of the three solvers, dispatched without boxing.
#[derive(Debug)]
pub enum AnySolver {
    /// The exact QP solver (boxed: it holds a whole Clarabel instance).
    Qp(Box<QpSolver>),
    /// PSO.
    Pso(PsoSolver),
    /// QPSO.
    Qpso(QpsoSolver),
}

impl AnySolver {
    /// As [`Solver::solve`], with `observer` watching a swarm's generations (the exact solver
    /// has none to show). The same result as `solve`, bit for bit.
    ///
    /// # Errors
    /// As [`Solver::solve`].
    pub fn solve_observed(
        &mut self,
        problem: &QpProblem,
        warm_start: Option<&[f64]>,
        observer: &mut dyn SwarmObserver,
    ) -> Result<Solution, CoreError> {
        match self {
            AnySolver::Qp(s) => s.solve(problem, warm_start),
            AnySolver::Pso(s) => s.solve_observed(problem, warm_start, observer),
            AnySolver::Qpso(s) => s.solve_observed(problem, warm_start, observer),
        }
    }
}

impl Solver for AnySolver {
    fn name(&self) -> &'static str {
        match self {
            AnySolver::Qp(s) => s.name(),
            AnySolver::Pso(s) => s.name(),
            AnySolver::Qpso(s) => s.name(),
        }
    }

    fn solve(
        &mut self,
        problem: &QpProblem,
        warm_start: Option<&[f64]>,
    ) -> Result<Solution, CoreError> {
        match self {
            AnySolver::Qp(s) => s.solve(problem, warm_start),
            AnySolver::Pso(s) => s.solve(problem, warm_start),
            AnySolver::Qpso(s) => s.solve(problem, warm_start),
        }
    }
}
