//! The rolling-horizon controller: error model + cost + solver, one call per sampling period.
//!
//! At step `k`, with the measured state `s(k)`, the reference window from `k` and the control
//! `h(k−1)` applied last:
//!
//! 1. linearise at `(s_d(k), h_d(k))`, discretise, build `Ψ` and `Γ` (eqs 14–19);
//! 2. form `ξ(k) = [s(k) − s_d(k); h(k−1) − h_d(k)]` (the `α` error wrapped to `(−π, π]`);
//! 3. build the QP (eqs 20–25) and solve it;
//! 4. apply the first increment: `h(k) = h(k−1) + Δw(k)`, within the control box and the cable
//!    speed bound at `s(k)` ([`Bounds::limit`]).

use serde::{Deserialize, Serialize};

use crate::cost::{Bounds, CostBuilder, QpProblem, Weights, check_range};
use crate::error::CoreError;
use crate::kinematics::{RobotGeometry, wrap_angle};
use crate::model::{AugmentedVector, CONTROL_DIM, ErrorModel, Horizon, Prediction, STATE_DIM};
use crate::solver::{
    AnySolver, PsoSettings, QpSettings, QpsoSettings, Solution, Solver, SolverConfig, SwarmObserver,
};
use crate::trajectory::ReferenceWindow;

/// Everything that defines a controller (Table 1 and `PAPER.md`'s defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// `Mq` and `Md`.
    #[serde(default)]
    pub horizon: Horizon,
    /// `B`, `C`, `ρ`.
    #[serde(default)]
    pub weights: Weights,
    /// Control, increment and state bounds.
    #[serde(default)]
    pub bounds: Bounds,
    /// The rolling optimisation.
    pub solver: SolverConfig,
}

impl ControllerConfig {
    /// The paper's MPC: the QP solved exactly.
    #[must_use]
    pub fn mpc() -> Self {
        Self::with_solver(SolverConfig::Qp(QpSettings::default()))
    }

    /// The paper's PSO-MPC at Table 1 settings.
    #[must_use]
    pub fn pso_mpc() -> Self {
        Self::with_solver(SolverConfig::Pso(PsoSettings::default()))
    }

    /// The paper's QPSO-MPC at Table 1 settings.
    #[must_use]
    pub fn qpso_mpc() -> Self {
        Self::with_solver(SolverConfig::Qpso(QpsoSettings::default()))
    }

    /// Default horizon, weights and bounds with `solver`.
    #[must_use]
    pub fn with_solver(solver: SolverConfig) -> Self {
        Self {
            horizon: Horizon::default(),
            weights: Weights::default(),
            bounds: Bounds::default(),
            solver,
        }
    }

    /// Checks every part.
    ///
    /// # Errors
    /// The first problem found, naming the parameter.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.horizon.validate().map_err(|e| e.within("horizon"))?;
        self.weights.validate().map_err(|e| e.within("weights"))?;
        self.bounds.validate().map_err(|e| e.within("bounds"))?;
        self.solver.validate().map_err(|e| e.within("solver"))
    }
}

/// A controller of the tracking loop, called once per sampling period: the interface the
/// experiment runner drives, whatever the controller optimises inside.
pub trait TrackingController {
    /// The control `h(k) = [θ̇, α̇]` (rad/s) for the measured state `s(k)` and the references
    /// from step `k`.
    ///
    /// # Errors
    /// [`CoreError::NonFinite`] for bad inputs, or the optimiser's error.
    fn step(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
    ) -> Result<ControllerStep, CoreError>;

    /// As [`step`](Self::step), with `observer` watching the generations of the step's swarm,
    /// if the controller optimises with one (by default it shows nothing). The step is the same,
    /// bit for bit, watched or not.
    ///
    /// # Errors
    /// As [`step`](Self::step).
    fn step_observed(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
        observer: &mut dyn SwarmObserver,
    ) -> Result<ControllerStep, CoreError> {
        let _ = observer;
        self.step(measured, reference)
    }
}

/// What one controller step produced.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerStep {
    /// The control to apply, `h(k) = [θ̇, α̇]`, rad/s.
    pub control: [f64; CONTROL_DIM],
    /// The solver's result for this step.
    pub solution: Solution,
}

/// A QPSO-, PSO- or QP-based MPC tracking controller.
#[derive(Debug)]
pub struct Controller {
    config: ControllerConfig,
    geometry: RobotGeometry,
    period: f64,
    solver: AnySolver,
    prediction: Prediction,
    cost: CostBuilder,
    previous_control: [f64; CONTROL_DIM],
    previous_solution: Option<Vec<f64>>,
}

impl Controller {
    /// A controller for a robot of (nominal) `geometry`, sampled every `period` seconds; `seed`
    /// drives a swarm solver's random numbers. It starts at rest (`h(−1) = 0`).
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn new(
        config: ControllerConfig,
        geometry: RobotGeometry,
        period: f64,
        seed: u64,
    ) -> Result<Self, CoreError> {
        config.validate()?;
        geometry.validate()?;
        check_range("period", period, 1e-5, 1.0)?;
        Ok(Self {
            solver: config.solver.build(seed)?,
            prediction: Prediction::new(config.horizon)?,
            cost: CostBuilder::default(),
            config,
            geometry,
            period,
            previous_control: [0.0; CONTROL_DIM],
            previous_solution: None,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The control applied at the previous step, rad/s.
    #[must_use]
    pub fn previous_control(&self) -> [f64; CONTROL_DIM] {
        self.previous_control
    }

    /// Sets the control taken as applied at the previous step, rad/s: for a bumpless start from
    /// a moving robot, and for benchmarks that repeat one step.
    pub fn set_previous_control(&mut self, control: [f64; CONTROL_DIM]) {
        self.previous_control = control;
    }

    /// Builds the step's QP without solving it (for inspection, teaching and tests).
    ///
    /// # Errors
    /// [`CoreError::NonFinite`] for a non-finite measurement or reference.
    pub fn problem(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
    ) -> Result<&QpProblem, CoreError> {
        check_finite("measured state", measured)?;
        let now = reference.at(0);
        check_finite("reference state", &now.state)?;
        check_finite("reference control", &now.control)?;
        let model = ErrorModel::linearize(&self.geometry, now).discretize(self.period);
        self.prediction.update(&model);
        let mut xi = AugmentedVector::zeros();
        for c in 0..STATE_DIM {
            xi[c] = measured[c] - now.state[c];
        }
        xi[4] = wrap_angle(xi[4]);
        for c in 0..CONTROL_DIM {
            xi[STATE_DIM + c] = self.previous_control[c] - now.control[c];
        }
        Ok(self.cost.build(
            &self.prediction,
            &xi,
            self.previous_control,
            reference,
            &self.config.weights,
            &self.config.bounds,
            self.geometry.routing_radius,
        ))
    }

    /// One sampling period: the control `h(k)` for the measured state `s(k)` (the same as
    /// [`TrackingController::step`]).
    ///
    /// # Errors
    /// [`CoreError::NonFinite`] for bad inputs, or the solver's error.
    pub fn step(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
    ) -> Result<ControllerStep, CoreError> {
        self.step_with(measured, reference, None)
    }

    /// As [`step`](Self::step), with `observer` watching a swarm solver's generations.
    ///
    /// # Errors
    /// As [`step`](Self::step).
    pub fn step_observed(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
        observer: &mut dyn SwarmObserver,
    ) -> Result<ControllerStep, CoreError> {
        self.step_with(measured, reference, Some(observer))
    }

    fn step_with(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
        observer: Option<&mut dyn SwarmObserver>,
    ) -> Result<ControllerStep, CoreError> {
        self.problem(measured, reference)?;
        let problem = self.cost.problem();
        let warm = self.previous_solution.as_deref();
        let solution = match observer {
            Some(observer) => self.solver.solve_observed(problem, warm, observer)?,
            None => self.solver.solve(problem, warm)?,
        };
        let control = self.config.bounds.limit(
            self.geometry.routing_radius,
            measured[3],
            measured[4],
            [
                self.previous_control[0] + solution.increments[0],
                self.previous_control[1] + solution.increments[1],
            ],
        );
        self.previous_control = control;
        match &mut self.previous_solution {
            Some(previous) => previous.clone_from(&solution.increments),
            None => self.previous_solution = Some(solution.increments.clone()),
        }
        Ok(ControllerStep { control, solution })
    }
}

pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<(), CoreError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(CoreError::NonFinite { what, index }),
        None => Ok(()),
    }
}

impl TrackingController for Controller {
    fn step(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
    ) -> Result<ControllerStep, CoreError> {
        Controller::step(self, measured, reference)
    }

    fn step_observed(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
        observer: &mut dyn SwarmObserver,
    ) -> Result<ControllerStep, CoreError> {
        Controller::step_observed(self, measured, reference, observer)
    }
}
