//! The MPC cost and constraints (paper eqs 20–25), as one quadratic program per step.
//!
//! Cost (eq 20), tracking error driven to zero:
//! `F = Σ_{j=1..Mq} ‖s̃(k+j)‖²_B + Σ_{j=0..Md−1} ‖Δw(k+j)‖²_C + ρ·ε²`.
//! With `Z = Ψ·ξ + Γ·ΔW` (eq 19) and `B̄`, `C̄` the block-diagonal weights, this is the quadratic
//! `F = ΔWᵀ·H·ΔW + L·ΔW + c + ρ·ε²` with `H = Γᵀ·B̄·Γ + C̄`, `L = 2·(Ψξ)ᵀ·B̄·Γ` (eq 24) and
//! `c = (Ψξ)ᵀ·B̄·(Ψξ)`, so `F` is the true cost, never negative.
//!
//! Constraints:
//! - control bounds `h_min ≤ h(k+j) ≤ h_max` for `j < Md` (eqs 21–22, on `w̃ = h − h_d`);
//! - increment bounds `|Δw(k+j)| ≤ Δw_max` (eq 23);
//! - state bounds `s_min − ε ≤ s(k+j) ≤ s_max + ε` for `j = 1..Mq` (eq 25), softened by the
//!   slack `ε ≥ 0` that the cost penalises.
//!
//! For `j = 0` the control bounds are box bounds on `Δw(k)` and are intersected with the
//! increment box; for `j ≥ 1` (only when `Md > 1`) they bound running sums of increments and stay
//! general rows.

use core::f64::consts::PI;

use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use crate::error::CoreError;
use crate::model::{AugmentedVector, CONTROL_DIM, Prediction, STATE_DIM};
use crate::trajectory::ReferenceWindow;

/// Weights of the cost (eq 20). `PAPER.md` defaults: `B = diag(1, 1, 1, 10, 10)`, `C = 0.1·I₂`,
/// `ρ = 1000`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    /// Diagonal of `B`, per unit² of `[x, y, z, θ, α]` (cm⁻², cm⁻², cm⁻², rad⁻², rad⁻²).
    pub state: [f64; STATE_DIM],
    /// Diagonal of `C`, per (rad/s)² of the increments `[Δθ̇, Δα̇]`.
    pub increment: [f64; CONTROL_DIM],
    /// `ρ`, the weight of the squared slack `ε²`.
    pub slack: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            state: [1.0, 1.0, 1.0, 10.0, 10.0],
            increment: [0.1, 0.1],
            slack: 1000.0,
        }
    }
}

/// The range of each state weight (the diagonal of `B`).
pub const STATE_WEIGHT: Range = Range::new(0.0, 1e9);
/// The range of each increment weight (the diagonal of `C`).
pub const INCREMENT_WEIGHT: Range = Range::new(1e-9, 1e9);
/// The range of the slack weight `ρ`.
pub const SLACK_WEIGHT: Range = Range::new(1e-9, 1e12);

impl Weights {
    /// Checks every weight is finite and non-negative, the increment weights and `ρ` positive
    /// (so `H` is strictly convex), and none absurd (≤ 1e9).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the weight.
    pub fn validate(&self) -> Result<(), CoreError> {
        for (i, &w) in self.state.iter().enumerate() {
            STATE_WEIGHT.check_at("state", i, w)?;
        }
        for (i, &w) in self.increment.iter().enumerate() {
            INCREMENT_WEIGHT.check_at("increment", i, w)?;
        }
        SLACK_WEIGHT.check("slack", self.slack)
    }
}

/// Bounds of the constraints (eqs 21–25).
///
/// Defaults (generation 2 of the defaults, December 2026): cable speed `|l̇_i| ≤ 20.94 cm/s`
/// (the QDD-NU80-6's 200 rpm at the output on a 1 cm spool), a sanity box `|θ̇|, |α̇| ≤ 10 rad/s`,
/// `|Δw| ≤ 0.5 rad/s` per step, `θ ∈ [0, 5π/6 + 0.3]`. The first defaults bounded the controls
/// by the box `|θ̇| ≤ 2`, `|α̇| ≤ 4 rad/s` alone, "derived" from a misread servo speed;
/// [`Bounds::box_v1`] keeps them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Bounds {
    /// Lower bound of the control `h = [θ̇, α̇]`, rad/s.
    pub control_min: [f64; CONTROL_DIM],
    /// Upper bound of the control, rad/s.
    pub control_max: [f64; CONTROL_DIM],
    /// Largest cable speed `|l̇_i|`, cm/s (eq 29: `l̇ = r·R(α)·[θ̇, θ·α̇]`, so the bound depends on
    /// the state); `None` bounds the controls by the box alone. The QP bounds the speed of
    /// cables 1 and 2 (3 and 4 are their negatives) at every free move: the first at the
    /// measured state (exact), later ones at the reference's state (linearised there), so it
    /// stays a QP; the control applied is scaled down onto the bound at the measured state if
    /// the solver's is not within it.
    pub cable_speed_max: Option<f64>,
    /// Largest magnitude of one control increment `Δw`, rad/s per step.
    pub increment_max: [f64; CONTROL_DIM],
    /// Lower bounds of the predicted state `[x, y, z, θ, α]`; `None` is unbounded.
    pub state_min: [Option<f64>; STATE_DIM],
    /// Upper bounds of the predicted state; `None` is unbounded.
    pub state_max: [Option<f64>; STATE_DIM],
}

/// The range of each lower bound of the control, rad/s.
pub const CONTROL_MIN: Range = Range::new(-1e3, 0.0);
/// The range of each upper bound of the control, rad/s.
pub const CONTROL_MAX: Range = Range::new(0.0, 1e3);
/// The range of each bound of a control increment, rad/s per step.
pub const INCREMENT_MAX: Range = Range::new(1e-9, 1e3);
/// The range of the cable-speed bound, cm/s (when there is one).
pub const CABLE_SPEED_MAX: Range = Range::new(1e-6, 1e4);
/// The range of each state bound (when there is one).
pub const STATE_BOUND: Range = Range::new(-1e6, 1e6);

/// Margin above the paper's largest bend `5π/6` that the default state bound allows, rad.
pub const THETA_MARGIN: f64 = 0.3;

/// The lab servo's cable speed limit, cm/s: 200 rpm at the output on a 1 cm spool,
/// `200/60·2π·1`.
pub const LAB_CABLE_SPEED: f64 = 200.0 / 60.0 * core::f64::consts::TAU;

impl Default for Bounds {
    fn default() -> Self {
        Self {
            control_min: [-10.0, -10.0],
            control_max: [10.0, 10.0],
            cable_speed_max: Some(LAB_CABLE_SPEED),
            increment_max: [0.5, 0.5],
            state_min: [None, None, None, Some(0.0), None],
            state_max: [None, None, None, Some(5.0 * PI / 6.0 + THETA_MARGIN), None],
        }
    }
}

impl Bounds {
    /// The bounds of the first defaults (generation 1): the fixed box `|θ̇| ≤ 2`, `|α̇| ≤ 4`
    /// rad/s and no cable-speed bound. What links and configurations made before December
    /// 2026 mean, and the "box" option of the tables.
    #[must_use]
    pub fn box_v1() -> Self {
        Self {
            control_min: [-2.0, -4.0],
            control_max: [2.0, 4.0],
            cable_speed_max: None,
            ..Self::default()
        }
    }

    /// A short description for table headers: `cable ≤ 20.9 cm/s` or `box |θ̇| ≤ 2, |α̇| ≤ 4`.
    #[must_use]
    pub fn describe(&self) -> String {
        let b = |v: f64| {
            let text = format!("{v:.2}");
            text.trim_end_matches('0').trim_end_matches('.').to_owned()
        };
        let symmetric = self.control_min[0] == -self.control_max[0]
            && self.control_min[1] == -self.control_max[1];
        let rates = if symmetric {
            format!(
                "|θ̇| ≤ {}, |α̇| ≤ {} rad/s",
                b(self.control_max[0]),
                b(self.control_max[1])
            )
        } else {
            format!(
                "θ̇ ∈ [{}, {}], α̇ ∈ [{}, {}] rad/s",
                b(self.control_min[0]),
                b(self.control_max[0]),
                b(self.control_min[1]),
                b(self.control_max[1])
            )
        };
        match self.cable_speed_max {
            Some(v) => format!("cable speed ≤ {v:.1} cm/s, {rates}"),
            None => format!("box {rates}"),
        }
    }

    /// Checks every bound is finite, ordered and not absurd.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the bound.
    pub fn validate(&self) -> Result<(), CoreError> {
        for i in 0..CONTROL_DIM {
            CONTROL_MIN.check_at("control_min", i, self.control_min[i])?;
            CONTROL_MAX.check_at("control_max", i, self.control_max[i])?;
            INCREMENT_MAX.check_at("increment_max", i, self.increment_max[i])?;
        }
        if let Some(v) = self.cable_speed_max {
            CABLE_SPEED_MAX.check("cable_speed_max", v)?;
        }
        for i in 0..STATE_DIM {
            if let Some(v) = self.state_min[i] {
                STATE_BOUND.check_at("state_min", i, v)?;
            }
            if let Some(v) = self.state_max[i] {
                STATE_BOUND.check_at("state_max", i, v)?;
            }
            if let (Some(lo), Some(hi)) = (self.state_min[i], self.state_max[i])
                && lo > hi
            {
                return Err(CoreError::invalid(
                    i.to_string(),
                    lo,
                    "exceeds the matching state_max",
                )
                .within("state_min"));
            }
        }
        Ok(())
    }

    /// The control actually applied: `control` clamped to the box, then, if a cable would run
    /// faster than [`cable_speed_max`](Self::cable_speed_max) at the joint state
    /// `(theta, alpha)`, scaled down (direction kept) until the fastest cable is at the bound.
    #[must_use]
    pub fn limit(
        &self,
        routing_radius: f64,
        theta: f64,
        alpha: f64,
        control: [f64; CONTROL_DIM],
    ) -> [f64; CONTROL_DIM] {
        let mut h = [0.0; CONTROL_DIM];
        for c in 0..CONTROL_DIM {
            h[c] = control[c].clamp(self.control_min[c], self.control_max[c]);
        }
        if let Some(v) = self.cable_speed_max {
            let [a1, a2] = cable_rows(routing_radius, theta, alpha);
            let fastest = dot(&a1, &h).abs().max(dot(&a2, &h).abs());
            if fastest > v {
                let scale = v / fastest;
                h = [h[0] * scale, h[1] * scale];
            }
        }
        h
    }
}

/// The gradients of cables 1 and 2's speeds with respect to `h = [θ̇, α̇]` at the joint state
/// `(θ, α)` (eq 29 with `Γ_i = (i−1)·π/2`): `l̇₁ = r·(θ̇·cos α − θ·α̇·sin α)`,
/// `l̇₂ = r·(θ̇·sin α + θ·α̇·cos α)`; cables 3 and 4 move at `−l̇₁`, `−l̇₂`. `θ` is taken as at
/// least 0 (a bend is never negative).
#[must_use]
pub fn cable_rows(routing_radius: f64, theta: f64, alpha: f64) -> [[f64; CONTROL_DIM]; 2] {
    let r = routing_radius;
    let rt = r * theta.max(0.0);
    let (s, c) = (libm::sin(alpha), libm::cos(alpha));
    [[r * c, -rt * s], [r * s, rt * c]]
}

/// The closed range `[min, max]` a finite parameter must lie in: what validation checks, and
/// what the page's catalog shows (each range is a constant beside the validation that uses it).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Range {
    /// Smallest value accepted.
    pub min: f64,
    /// Largest value accepted.
    pub max: f64,
}

impl Range {
    /// `[min, max]`.
    #[must_use]
    pub const fn new(min: f64, max: f64) -> Self {
        Self { min, max }
    }

    /// Whether `value` is finite and within the range.
    #[must_use]
    pub fn contains(self, value: f64) -> bool {
        value.is_finite() && value >= self.min && value <= self.max
    }

    /// `Ok` if `value` is within the range, else an [`CoreError::InvalidParameter`] at `path`.
    ///
    /// # Errors
    /// As said.
    pub fn check(self, path: &'static str, value: f64) -> Result<(), CoreError> {
        check_range(path, value, self.min, self.max)
    }

    /// As [`check`](Self::check), for element `index` of the array at `path` (`path.index`).
    ///
    /// # Errors
    /// As said.
    pub fn check_at(self, path: &'static str, index: usize, value: f64) -> Result<(), CoreError> {
        if self.contains(value) {
            Ok(())
        } else {
            Err(CoreError::invalid(
                format!("{path}.{index}"),
                value,
                OUT_OF_RANGE,
            ))
        }
    }
}

/// The reason of a value out of its [`Range`].
pub const OUT_OF_RANGE: &str = "out of its valid range";

pub(crate) fn check_range(
    path: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
) -> Result<(), CoreError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(CoreError::invalid(path, value, OUT_OF_RANGE))
    }
}

/// Linear rows `lower ≤ a·x ≤ upper` over the decision `x`, row-major, either side possibly
/// infinite.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinearRows {
    /// Row coefficients, `rows × dim`, row-major.
    pub coefficients: Vec<f64>,
    /// Lower sides, `−∞` for none.
    pub lower: Vec<f64>,
    /// Upper sides, `+∞` for none.
    pub upper: Vec<f64>,
}

impl LinearRows {
    /// Number of rows.
    #[must_use]
    pub fn len(&self) -> usize {
        self.lower.len()
    }

    /// Whether there are no rows.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.lower.is_empty()
    }

    fn clear(&mut self) {
        self.coefficients.clear();
        self.lower.clear();
        self.upper.clear();
    }

    fn push(&mut self, coefficients: impl IntoIterator<Item = f64>, lower: f64, upper: f64) {
        self.coefficients.extend(coefficients);
        self.lower.push(lower);
        self.upper.push(upper);
    }

    /// The largest amount by which `x` violates any row, 0 if it satisfies all.
    #[inline]
    #[must_use]
    pub fn max_violation(&self, x: &[f64]) -> f64 {
        let dim = x.len();
        let mut worst: f64 = 0.0;
        for r in 0..self.len() {
            let a = &self.coefficients[r * dim..(r + 1) * dim];
            let value = dot(a, x);
            worst = worst.max(value - self.upper[r]).max(self.lower[r] - value);
        }
        worst
    }

    /// The sum of squared violations of `x`.
    #[must_use]
    pub fn squared_violation(&self, x: &[f64]) -> f64 {
        let dim = x.len();
        let mut total = 0.0;
        for r in 0..self.len() {
            let a = &self.coefficients[r * dim..(r + 1) * dim];
            let value = dot(a, x);
            let v = (value - self.upper[r]).max(self.lower[r] - value).max(0.0);
            total += v * v;
        }
        total
    }
}

#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |acc, (x, y)| acc + x * y)
}

/// One step's rolling optimisation as a quadratic program over `x = ΔW` (2·Md) and the slack
/// `ε ≥ 0`:
///
/// minimise `xᵀ·H·x + L·x + c + ρ·ε²`
/// subject to `lower ≤ x ≤ upper`, `hard` rows, and the `soft` rows widened by `ε` on both sides.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QpProblem {
    /// Number of decision variables `n = 2·Md`.
    pub dim: usize,
    /// `H`, `n × n`, symmetric, row-major.
    pub hessian: Vec<f64>,
    /// `L`, `n`.
    pub linear: Vec<f64>,
    /// `c`, the cost of `x = 0` without slack.
    pub constant: f64,
    /// `ρ`.
    pub slack_weight: f64,
    /// Box lower bounds of `x`.
    pub lower: Vec<f64>,
    /// Box upper bounds of `x`.
    pub upper: Vec<f64>,
    /// Rows that must hold exactly (control bounds beyond the first step).
    pub hard: LinearRows,
    /// Rows softened by the slack (state bounds).
    pub soft: LinearRows,
}

impl QpProblem {
    /// The quadratic part `xᵀ·H·x + L·x + c`.
    #[must_use]
    pub fn quadratic(&self, x: &[f64]) -> f64 {
        let n = self.dim;
        let mut value = self.constant;
        for i in 0..n {
            let row = &self.hessian[i * n..(i + 1) * n];
            value += x[i] * (dot(row, x) + self.linear[i]);
        }
        value
    }

    /// The smallest slack `ε ≥ 0` for which `x` satisfies the soft rows.
    #[must_use]
    pub fn minimal_slack(&self, x: &[f64]) -> f64 {
        self.soft.max_violation(x)
    }

    /// The cost `F(x, ε)` with the smallest admissible slack: the true value of decision `x`.
    #[must_use]
    pub fn cost(&self, x: &[f64]) -> f64 {
        let slack = self.minimal_slack(x);
        self.quadratic(x) + self.slack_weight * slack * slack
    }

    /// Checks that every array has the length `dim` implies and the box is ordered.
    ///
    /// # Errors
    /// [`CoreError::DimensionMismatch`] or [`CoreError::InvalidParameter`].
    pub fn validate(&self) -> Result<(), CoreError> {
        let n = self.dim;
        let checks = [
            ("hessian", n * n, self.hessian.len()),
            ("linear", n, self.linear.len()),
            ("lower", n, self.lower.len()),
            ("upper", n, self.upper.len()),
            (
                "hard rows",
                self.hard.len() * n,
                self.hard.coefficients.len(),
            ),
            (
                "soft rows",
                self.soft.len() * n,
                self.soft.coefficients.len(),
            ),
        ];
        for (what, expected, got) in checks {
            if expected != got {
                return Err(CoreError::DimensionMismatch {
                    what,
                    expected,
                    got,
                });
            }
        }
        for i in 0..n {
            if !(self.lower[i].is_finite()
                && self.upper[i].is_finite()
                && self.lower[i] <= self.upper[i])
            {
                return Err(CoreError::invalid(
                    format!("lower.{i}"),
                    self.lower[i],
                    "box bounds must be finite and ordered",
                ));
            }
        }
        Ok(())
    }
}

/// The box of the decision `ΔW` (2·Md), written into `lower` and `upper`: the increment bound,
/// intersected for the first step with the control bound `h_min ≤ h(k−1) + Δw(k) ≤ h_max`. Both
/// contain 0 while `h(k−1)` is within bounds; if it is not, the control bound wins (it is the
/// actuator's limit) and the box collapses onto its nearest point.
pub(crate) fn increment_box(
    bounds: &Bounds,
    previous_control: [f64; CONTROL_DIM],
    md: usize,
    lower: &mut Vec<f64>,
    upper: &mut Vec<f64>,
) {
    lower.clear();
    upper.clear();
    for i in 0..CONTROL_DIM * md {
        let c = i % CONTROL_DIM;
        let (mut lo, mut hi) = (-bounds.increment_max[c], bounds.increment_max[c]);
        if i < CONTROL_DIM {
            let (clo, chi) = (
                bounds.control_min[c] - previous_control[c],
                bounds.control_max[c] - previous_control[c],
            );
            lo = lo.max(clo);
            hi = hi.min(chi);
            if lo > hi {
                let v = if chi < -bounds.increment_max[c] {
                    chi
                } else {
                    clo
                };
                (lo, hi) = (v, v);
            }
        }
        lower.push(lo);
        upper.push(hi);
    }
}

/// Builds the step's [`QpProblem`] from the prediction (eqs 20–25), reusing its storage.
#[derive(Clone, Debug, Default)]
pub struct CostBuilder {
    problem: QpProblem,
    free: DVector<f64>,
    weighted_gamma: Vec<f64>,
}

impl CostBuilder {
    /// The problem built last.
    #[must_use]
    pub fn problem(&self) -> &QpProblem {
        &self.problem
    }

    /// The problem of one step.
    ///
    /// `xi` is the augmented state `[s̃(k); w̃(k−1)]`, `previous_control` is `h(k−1)` (rad/s),
    /// `reference` the window from step `k`, `routing_radius` the cables' distance from the
    /// backbone `r` (cm, for the cable-speed rows).
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        &mut self,
        prediction: &Prediction,
        xi: &AugmentedVector,
        previous_control: [f64; CONTROL_DIM],
        reference: &ReferenceWindow<'_>,
        weights: &Weights,
        bounds: &Bounds,
        routing_radius: f64,
    ) -> &QpProblem {
        let horizon = prediction.horizon();
        let (mq, md) = (horizon.prediction, horizon.control);
        let n = CONTROL_DIM * md;
        let rows = STATE_DIM * mq;
        let gamma = &prediction.gamma;
        // Ψ·ξ into the reused buffer (no allocation per step once sized).
        self.free.resize_vertically_mut(rows, 0.0);
        self.free.gemv(1.0, &prediction.psi, xi, 0.0);
        let free = &self.free;

        // B̄·Γ, row-major, reused for H and L.
        self.weighted_gamma.clear();
        self.weighted_gamma.resize(rows * n, 0.0);
        let mut constant = 0.0;
        for r in 0..rows {
            let w = weights.state[r % STATE_DIM];
            constant += w * free[r] * free[r];
            for c in 0..n {
                self.weighted_gamma[r * n + c] = w * gamma[(r, c)];
            }
        }

        let p = &mut self.problem;
        p.dim = n;
        p.constant = constant;
        p.slack_weight = weights.slack;
        p.hessian.clear();
        p.hessian.resize(n * n, 0.0);
        p.linear.clear();
        p.linear.resize(n, 0.0);
        for r in 0..rows {
            let wg = &self.weighted_gamma[r * n..(r + 1) * n];
            for i in 0..n {
                p.linear[i] += 2.0 * free[r] * wg[i];
                let gi = gamma[(r, i)];
                for j in 0..n {
                    p.hessian[i * n + j] += gi * wg[j];
                }
            }
        }
        for i in 0..n {
            p.hessian[i * n + i] += weights.increment[i % CONTROL_DIM];
        }

        increment_box(bounds, previous_control, md, &mut p.lower, &mut p.upper);

        // Control bounds for later steps (Md > 1): h(k+j) = h_d(k+j) + w̃(k−1) + Σ_{i≤j} Δw(k+i).
        p.hard.clear();
        let w_prev = [xi[STATE_DIM], xi[STATE_DIM + 1]];
        for j in 1..md {
            let h_d = reference.at(j).control;
            for c in 0..CONTROL_DIM {
                let base = h_d[c] + w_prev[c];
                let coefficients = (0..n).map(|col| {
                    if col % CONTROL_DIM == c && col / CONTROL_DIM <= j {
                        1.0
                    } else {
                        0.0
                    }
                });
                p.hard.push(
                    coefficients,
                    bounds.control_min[c] - base,
                    bounds.control_max[c] - base,
                );
            }
        }

        // Cable speeds (eq 29), |a_i(Θ)·h(k+j)| ≤ v for cables 1 and 2 at every free move j:
        // at the measured state for j = 0, where h(k) = h(k−1) + Δw(k) (exact), and at the
        // reference's state for j ≥ 1, where h(k+j) = h_d(k+j) + w̃(k−1) + Σ_{i≤j} Δw(k+i)
        // (linearised there).
        if let Some(v) = bounds.cable_speed_max {
            for j in 0..md {
                let at = reference.at(j);
                let (theta, alpha, base) = if j == 0 {
                    (at.state[3] + xi[3], at.state[4] + xi[4], previous_control)
                } else {
                    (
                        at.state[3],
                        at.state[4],
                        [at.control[0] + w_prev[0], at.control[1] + w_prev[1]],
                    )
                };
                for a in cable_rows(routing_radius, theta, alpha) {
                    let offset = dot(&a, &base);
                    let coefficients = (0..n).map(|col| {
                        if col / CONTROL_DIM <= j {
                            a[col % CONTROL_DIM]
                        } else {
                            0.0
                        }
                    });
                    let (mut lo, mut hi) = (-v - offset, v - offset);
                    if j == 0 {
                        // Keep the first move's row reachable within the box: if h(k−1) is
                        // already too fast for the new state (the state moved), the row asks
                        // for the slowest the box allows.
                        let (reach_lo, reach_hi) =
                            (0..CONTROL_DIM).fold((0.0, 0.0), |(l, u), c| {
                                let (x, y) = (a[c] * p.lower[c], a[c] * p.upper[c]);
                                (l + x.min(y), u + x.max(y))
                            });
                        if hi < reach_lo {
                            (lo, hi) = (reach_lo, reach_lo);
                        } else if lo > reach_hi {
                            (lo, hi) = (reach_hi, reach_hi);
                        }
                    }
                    p.hard.push(coefficients, lo, hi);
                }
            }
        }

        // State bounds (eq 25): s_min ≤ s_d(k+j) + Z_j ≤ s_max, with Z = Ψξ + Γ·ΔW.
        p.soft.clear();
        for j in 1..=mq {
            let s_d = reference.at(j).state;
            for c in 0..STATE_DIM {
                let (lo, hi) = (bounds.state_min[c], bounds.state_max[c]);
                if lo.is_none() && hi.is_none() {
                    continue;
                }
                let r = STATE_DIM * (j - 1) + c;
                let offset = s_d[c] + free[r];
                p.soft.push(
                    (0..n).map(|col| gamma[(r, col)]),
                    lo.map_or(f64::NEG_INFINITY, |v| v - offset),
                    hi.map_or(f64::INFINITY, |v| v - offset),
                );
            }
        }
        &self.problem
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::kinematics::{JointState, RobotGeometry, tip_position};
    use crate::model::{ErrorModel, Horizon};
    use crate::trajectory::Reference;

    /// The default geometry's routing radius, cm.
    const RADIUS: f64 = 1.5;

    fn setup(horizon: Horizon) -> (Prediction, Vec<Reference>) {
        let g = RobotGeometry::default();
        let refs: Vec<Reference> = (0..40)
            .map(|k| {
                let j = JointState::new(1.0 + 0.01 * f64::from(k), 0.05 * f64::from(k));
                let p = tip_position(&g, j);
                Reference {
                    state: [p.x, p.y, p.z, j.theta, j.alpha],
                    control: [0.2, 1.0],
                }
            })
            .collect();
        let model = ErrorModel::linearize(&g, &refs[0]).discretize(0.05);
        let mut prediction = Prediction::new(horizon).expect("valid");
        prediction.update(&model);
        (prediction, refs)
    }

    #[test]
    fn quadratic_cost_equals_the_sum_of_eq_20() {
        let horizon = Horizon::new(8, 3);
        let (prediction, refs) = setup(horizon);
        let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
        let xi = AugmentedVector::from([0.3, -0.2, 0.5, 0.05, -0.1, 0.02, 0.3]);
        let weights = Weights::default();
        let mut builder = CostBuilder::default();
        let problem = builder
            .build(
                &prediction,
                &xi,
                [0.1, 0.4],
                &window,
                &weights,
                &Bounds::default(),
                RADIUS,
            )
            .clone();
        let dw = [0.1, -0.2, 0.05, 0.3, -0.1, 0.2];
        let z = prediction.predict(&xi, &dw).expect("length");
        let mut direct = 0.0;
        for (r, v) in z.iter().enumerate() {
            direct += weights.state[r % STATE_DIM] * v * v;
        }
        for (i, v) in dw.iter().enumerate() {
            direct += weights.increment[i % CONTROL_DIM] * v * v;
        }
        assert!((problem.quadratic(&dw) - direct).abs() < 1e-9 * direct.abs().max(1.0));
        // H is symmetric.
        let n = problem.dim;
        for i in 0..n {
            for j in 0..n {
                assert!((problem.hessian[i * n + j] - problem.hessian[j * n + i]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn soft_rows_measure_the_predicted_theta_against_its_bounds() {
        let horizon = Horizon::new(5, 1);
        let (prediction, refs) = setup(horizon);
        let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
        let xi = AugmentedVector::zeros();
        let mut bounds = Bounds::default();
        // Bound θ just above the reference so that pushing θ̇ up violates it.
        bounds.state_max[3] = Some(refs[5].state[3] + 0.001);
        let mut builder = CostBuilder::default();
        let problem = builder
            .build(
                &prediction,
                &xi,
                [0.2, 1.0],
                &window,
                &Weights::default(),
                &bounds,
                RADIUS,
            )
            .clone();
        assert_eq!(problem.soft.len(), 5);
        assert_eq!(problem.minimal_slack(&[0.0, 0.0]), 0.0);
        let dw = [0.3, 0.0];
        let z = prediction.predict(&xi, &dw).expect("length");
        let worst = (1..=5)
            .map(|j| refs[j].state[3] + z[5 * (j - 1) + 3] - (refs[5].state[3] + 0.001))
            .fold(0.0, f64::max);
        assert!(worst > 0.0);
        assert!((problem.minimal_slack(&dw) - worst).abs() < 1e-12);
    }

    #[test]
    fn later_control_bounds_are_hard_rows_on_running_sums() {
        let horizon = Horizon::new(6, 3);
        let (prediction, refs) = setup(horizon);
        let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
        let mut xi = AugmentedVector::zeros();
        xi[STATE_DIM] = 1.5; // w̃(k−1) for θ̇: h(k−1) = h_d + 1.5 = 1.7
        let mut builder = CostBuilder::default();
        let problem = builder
            .build(
                &prediction,
                &xi,
                [1.7, 1.0],
                &window,
                &Weights::default(),
                &Bounds::box_v1(),
                RADIUS,
            )
            .clone();
        assert_eq!(problem.hard.len(), 4);
        // Box: Δθ̇ ≤ min(0.5, 2 − 1.7).
        assert!((problem.upper[0] - 0.3).abs() < 1e-12);
        // Three increments of +0.3 would reach θ̇ = 2.6 at the third step.
        assert!(problem.hard.max_violation(&[0.3, 0.0, 0.3, 0.0, 0.3, 0.0]) > 0.5);
        assert_eq!(
            problem.hard.max_violation(&[0.3, 0.0, 0.0, 0.0, -0.3, 0.0]),
            0.0
        );
    }

    #[test]
    fn cable_rows_bound_eq_29_at_the_measured_state_then_at_the_reference() {
        let horizon = Horizon::new(6, 2);
        let (prediction, refs) = setup(horizon);
        let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
        let g = RobotGeometry::default();
        // Measured 0.2 rad more bent and 0.3 rad further round than the reference.
        let mut xi = AugmentedVector::zeros();
        xi[3] = 0.2;
        xi[4] = 0.3;
        let previous = [0.2, 1.0];
        let bounds = Bounds {
            cable_speed_max: Some(1.5),
            ..Bounds::default()
        };
        let mut builder = CostBuilder::default();
        let problem = builder
            .build(
                &prediction,
                &xi,
                previous,
                &window,
                &Weights::default(),
                &bounds,
                g.routing_radius,
            )
            .clone();
        // Two later-control rows per later move, two cable rows per move.
        assert_eq!(problem.hard.len(), 2 + 4);
        let measured = JointState::new(refs[0].state[3] + 0.2, refs[0].state[4] + 0.3);
        let second = JointState::new(refs[1].state[3], refs[1].state[4]);
        for dw in [[0.3, -0.4, 0.1, 0.2], [-0.5, 0.5, 0.5, -0.5], [0.0; 4]] {
            let h0 = [previous[0] + dw[0], previous[1] + dw[1]];
            let h1 = [
                refs[1].control[0] + (previous[0] - refs[0].control[0]) + dw[0] + dw[2],
                refs[1].control[1] + (previous[1] - refs[0].control[1]) + dw[1] + dw[3],
            ];
            let fastest = |joint, h| {
                crate::kinematics::cable_speeds(&g, joint, h)
                    .iter()
                    .fold(0.0_f64, |m, v| m.max(v.abs()))
            };
            let speed = fastest(measured, h0).max(fastest(second, h1));
            let violation = problem.hard.max_violation(&dw);
            // The rows measure exactly eq 29's excess over the bound (the later-control rows
            // are far from binding here).
            assert!(
                (violation - (speed - 1.5).max(0.0)).abs() < 1e-9,
                "{dw:?}: {violation} vs {speed}"
            );
        }
        // The control applied is scaled onto the bound at the measured state.
        let applied = bounds.limit(g.routing_radius, measured.theta, measured.alpha, [5.0, 8.0]);
        let fastest = crate::kinematics::cable_speeds(&g, measured, applied)
            .iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()));
        assert!((fastest - 1.5).abs() < 1e-12, "{fastest}");
        assert!((applied[1] / applied[0] - 8.0 / 5.0).abs() < 1e-12);
        // Without the bound the rows are gone and only the box limits the control.
        let problem = builder.build(
            &prediction,
            &xi,
            previous,
            &window,
            &Weights::default(),
            &Bounds::box_v1(),
            g.routing_radius,
        );
        assert_eq!(problem.hard.len(), 2);
        assert_eq!(
            Bounds::box_v1().limit(1.0, 1.0, 0.0, [5.0, -8.0]),
            [2.0, -4.0]
        );
    }

    #[test]
    fn a_first_move_that_cannot_slow_enough_asks_for_the_slowest_reachable() {
        let horizon = Horizon::new(4, 1);
        let (prediction, refs) = setup(horizon);
        let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
        let bounds = Bounds {
            cable_speed_max: Some(0.1),
            ..Bounds::default()
        };
        // θ̇ = 3 rad/s at α ≈ 0: cable 1 runs at ≈ 3·r cm/s, and one increment of 0.5 cannot
        // bring it under 0.1 cm/s; the row collapses onto the box's slowest point.
        let mut builder = CostBuilder::default();
        let problem = builder.build(
            &prediction,
            &AugmentedVector::zeros(),
            [3.0, 0.0],
            &window,
            &Weights::default(),
            &bounds,
            RADIUS,
        );
        assert_eq!(problem.hard.max_violation(&[-0.5, 0.0]), 0.0);
        assert!(problem.hard.max_violation(&[0.0, 0.0]) > 0.1);
    }

    #[test]
    fn defaults_validate_and_bad_values_are_named() {
        assert_eq!(RobotGeometry::default().routing_radius, RADIUS);
        assert!((LAB_CABLE_SPEED - 20.943_951).abs() < 1e-6);
        assert_eq!(
            Bounds::default().describe(),
            "cable speed ≤ 20.9 cm/s, |θ̇| ≤ 10, |α̇| ≤ 10 rad/s"
        );
        assert_eq!(Bounds::box_v1().describe(), "box |θ̇| ≤ 2, |α̇| ≤ 4 rad/s");
        assert!(Weights::default().validate().is_ok());
        assert!(Bounds::default().validate().is_ok());
        let w = Weights {
            slack: f64::NAN,
            ..Weights::default()
        };
        assert!(matches!(
            w.validate(),
            Err(CoreError::InvalidParameter { path, .. }) if path == "slack"
        ));
        let b = Bounds {
            increment_max: [0.0, 0.5],
            ..Bounds::default()
        };
        assert!(b.validate().is_err());
    }
}
