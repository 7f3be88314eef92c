//! The exact solver of the step's QP (the paper's conventional MPC): the Clarabel interior-point
//! solver, or the dense dual active-set method of [`super::active_set`] for small problems, as
//! [`QpSettings::method`] chooses.
//!
//! Clarabel: variables `z = [ΔW; ε]`; Clarabel minimises `½·zᵀ·P·z + qᵀ·z` subject to
//! `A·z + s = b`, `s ≥ 0`, so `P = 2·diag(H, ρ)`, `q = [L; 0]`, and every constraint is a row
//! `a·z ≤ b`: the box on `ΔW`, `ε ≥ 0`, the finite sides of the hard rows, and the finite sides of
//! the soft rows widened by `ε`. Nothing is dropped. The sparsity pattern depends only on the
//! horizon and on which bounds are finite, so one Clarabel instance is kept and only its data is
//! rewritten from step to step (no new symbolic factorisation); equilibration is off so that the
//! result of a solve does not depend on the problems solved before it.
//!
//! The active-set method solves the same problem (the same rows, the same `z`) exactly, warm
//! started from the previous step's active set, within
//! [`QpSettings::active_set_iterations`]; if it fails (the budget spent, an infeasible or
//! numerically indefinite problem) the step goes to Clarabel, and if Clarabel fails too, to
//! [`QpSettings::fallback`]. [`QpSolver::stats`] counts each path.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::{Deserialize, Serialize};

use crate::cost::{QpProblem, check_range};
use crate::error::CoreError;

use super::active_set::{ActiveSetFailure, ActiveSetReport, ActiveSetSolver, DEFAULT_ITERATIONS};
use super::{Solution, Solver};

/// Which method solves the step's QP.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QpMethod {
    /// Clarabel's interior-point method for every step (what configuration versions 1 and 2
    /// used, and an upgraded configuration names).
    InteriorPoint,
    /// The dense dual active-set method ([`super::active_set`]) for every step, Clarabel for a
    /// step it fails.
    ActiveSet,
    /// The active-set method for problems of at most [`AUTO_ACTIVE_SET_MAX_DIM`] increments
    /// (`2·Md` in moves), Clarabel for larger ones. The default from configuration version 3.
    #[default]
    Auto,
}

/// The largest number of increments `n = 2·Md` (moves) for which [`QpMethod::Auto`] takes the
/// active-set method: a dense method's work grows as `n²` per constraint scan and `n³` in
/// all, Clarabel's sparse factorisation less steeply. At `Mq = 20` the active-set method is still
/// faster at `n = 40` (`Md = 20`).
pub const AUTO_ACTIVE_SET_MAX_DIM: usize = 40;

impl QpMethod {
    /// Its name in configurations: `interior_point`, `active_set` or `auto`.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            QpMethod::InteriorPoint => "interior_point",
            QpMethod::ActiveSet => "active_set",
            QpMethod::Auto => "auto",
        }
    }

    /// Whether a problem of `dim` increments goes to the active-set method first.
    #[must_use]
    pub const fn uses_active_set(self, dim: usize) -> bool {
        match self {
            QpMethod::InteriorPoint => false,
            QpMethod::ActiveSet => true,
            QpMethod::Auto => dim <= AUTO_ACTIVE_SET_MAX_DIM,
        }
    }
}

/// What the exact solver returns when Clarabel stops short of an optimum (for example
/// `InsufficientProgress` with near-hard state bounds, `ρ = 1e9`): the run goes on, and the step
/// is counted as a fallback in the solution, the log and the metrics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QpFallback {
    /// The better of the point Clarabel stopped at (its iterate, snapped into the box) and
    /// holding the last control (`ΔW = 0` snapped into the box): the one that violates the
    /// hard rows less (by more than `1e-6`), else the one of lower cost. The default.
    #[default]
    BestPoint,
    /// Hold the last control: `ΔW = 0`, snapped into the box (the nearest increment the box
    /// allows, if the last control is now out of bounds).
    Hold,
}

impl QpFallback {
    /// Its name in configurations: `best_point` or `hold`.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            QpFallback::BestPoint => "best_point",
            QpFallback::Hold => "hold",
        }
    }
}

/// Settings of [`QpSolver`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QpSettings {
    /// Absolute tolerance of the duality gap and residuals (Clarabel's `tol_gap_abs` etc.).
    pub tolerance: f64,
    /// Most interior-point iterations.
    pub max_iterations: u32,
    /// Refine each KKT solve iteratively. These systems are small and regularised, and the
    /// refinement roughly doubles the cost of an iteration for a change in the optimum far below
    /// the tolerance, so it is off by default.
    pub iterative_refinement: bool,
    /// What a failed solve returns (the run never aborts on one).
    pub fallback: QpFallback,
    /// Which method solves the QP: `auto` (the default), `interior_point` or `active_set`.
    pub method: QpMethod,
    /// Most iterations (constraints added or dropped) of the active-set method before it hands
    /// the step to Clarabel.
    pub active_set_iterations: u32,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-8,
            max_iterations: 100,
            iterative_refinement: false,
            fallback: QpFallback::BestPoint,
            method: QpMethod::Auto,
            active_set_iterations: DEFAULT_ITERATIONS,
        }
    }
}

impl QpSettings {
    /// Checks `1e-14 ≤ tolerance ≤ 1e-2`, `1 ≤ max_iterations ≤ 1000` and
    /// `1 ≤ active_set_iterations ≤ 10000`.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_range("tolerance", self.tolerance, 1e-14, 1e-2)?;
        check_range(
            "max_iterations",
            f64::from(self.max_iterations),
            1.0,
            1000.0,
        )?;
        check_range(
            "active_set_iterations",
            f64::from(self.active_set_iterations),
            1.0,
            10_000.0,
        )
    }

    /// A short description for headers: `interior point`, or the method and its budget
    /// (`active set (≤ 100 iterations), then interior point`).
    #[must_use]
    pub fn describe(&self) -> String {
        let then = "then interior point";
        match self.method {
            QpMethod::InteriorPoint => "interior point".to_owned(),
            QpMethod::ActiveSet => format!(
                "active set (≤ {} iterations), {then}",
                self.active_set_iterations
            ),
            QpMethod::Auto => format!(
                "auto: active set (≤ {} iterations) up to {AUTO_ACTIVE_SET_MAX_DIM} increments, \
                 {then}",
                self.active_set_iterations
            ),
        }
    }

    fn clarabel(&self) -> DefaultSettings<f64> {
        let mut s = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .equilibrate_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(self.max_iterations)
            .build()
            .unwrap_or_default();
        s.tol_gap_abs = self.tolerance;
        s.tol_gap_rel = self.tolerance;
        s.tol_feas = self.tolerance;
        s.verbose = false;
        s.presolve_enable = false;
        s.equilibrate_enable = false;
        s.iterative_refinement_enable = self.iterative_refinement;
        s
    }
}

/// The problem in Clarabel's form, rebuilt each step into reused buffers.
#[derive(Clone, Debug, Default)]
struct ConicForm {
    /// `A` in compressed columns, and `b`.
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
    b: Vec<f64>,
    /// `P` (upper triangle) in compressed columns, and `q`.
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    p_nzval: Vec<f64>,
    q: Vec<f64>,
}

/// One row `a·z ≤ b` with its coefficients over `ΔW` and over `ε`.
struct Row<'a> {
    coefficients: RowCoefficients<'a>,
    sign: f64,
    slack: f64,
    bound: f64,
}

enum RowCoefficients<'a> {
    Unit(usize),
    Dense(&'a [f64]),
    None,
}

impl ConicForm {
    fn build(&mut self, problem: &QpProblem) {
        let n = problem.dim;
        let mut rows: Vec<Row<'_>> =
            Vec::with_capacity(2 * n + 1 + 2 * (problem.hard.len() + problem.soft.len()));
        for i in 0..n {
            rows.push(Row {
                coefficients: RowCoefficients::Unit(i),
                sign: 1.0,
                slack: 0.0,
                bound: problem.upper[i],
            });
            rows.push(Row {
                coefficients: RowCoefficients::Unit(i),
                sign: -1.0,
                slack: 0.0,
                bound: -problem.lower[i],
            });
        }
        rows.push(Row {
            coefficients: RowCoefficients::None,
            sign: 1.0,
            slack: -1.0,
            bound: 0.0,
        });
        for (set, slack) in [(&problem.hard, 0.0), (&problem.soft, -1.0)] {
            for r in 0..set.len() {
                let a = &set.coefficients[r * n..(r + 1) * n];
                if set.upper[r].is_finite() {
                    rows.push(Row {
                        coefficients: RowCoefficients::Dense(a),
                        sign: 1.0,
                        slack,
                        bound: set.upper[r],
                    });
                }
                if set.lower[r].is_finite() {
                    rows.push(Row {
                        coefficients: RowCoefficients::Dense(a),
                        sign: -1.0,
                        slack,
                        bound: -set.lower[r],
                    });
                }
            }
        }

        // A by columns: column c < n holds every row's non-zero coefficient of ΔW_c; column n
        // holds ε's. Exact zeros are structural here (the predicted θ does not depend on α̇'s
        // increments), so leaving them out keeps the pattern fixed from step to step while the
        // KKT system stays as sparse as the model is; if the pattern does change, the solver is
        // rebuilt.
        self.colptr.clear();
        self.rowval.clear();
        self.nzval.clear();
        self.colptr.push(0);
        for c in 0..n {
            for (r, row) in rows.iter().enumerate() {
                let value = match row.coefficients {
                    RowCoefficients::Unit(i) if i == c => Some(1.0),
                    RowCoefficients::Dense(a) if a[c] != 0.0 => Some(a[c]),
                    _ => None,
                };
                if let Some(v) = value {
                    self.rowval.push(r);
                    self.nzval.push(row.sign * v);
                }
            }
            self.colptr.push(self.rowval.len());
        }
        for (r, row) in rows.iter().enumerate() {
            if row.slack != 0.0 {
                self.rowval.push(r);
                self.nzval.push(row.slack);
            }
        }
        self.colptr.push(self.rowval.len());
        self.b.clear();
        self.b.extend(rows.iter().map(|row| row.bound));

        // P = 2·diag(H, ρ), upper triangle, dense in the ΔW block.
        self.p_colptr.clear();
        self.p_rowval.clear();
        self.p_nzval.clear();
        self.p_colptr.push(0);
        for c in 0..n {
            for r in 0..=c {
                self.p_rowval.push(r);
                self.p_nzval
                    .push(problem.hessian[r * n + c] + problem.hessian[c * n + r]);
            }
            self.p_colptr.push(self.p_rowval.len());
        }
        self.p_rowval.push(n);
        self.p_nzval.push(2.0 * problem.slack_weight);
        self.p_colptr.push(self.p_rowval.len());
        self.q.clear();
        self.q.extend_from_slice(&problem.linear);
        self.q.push(0.0);
    }

    fn a(&self) -> CscMatrix<f64> {
        CscMatrix::new(
            self.b.len(),
            self.q.len(),
            self.colptr.clone(),
            self.rowval.clone(),
            self.nzval.clone(),
        )
    }

    fn p(&self) -> CscMatrix<f64> {
        let n = self.q.len();
        CscMatrix::new(
            n,
            n,
            self.p_colptr.clone(),
            self.p_rowval.clone(),
            self.p_nzval.clone(),
        )
    }
}

/// How often each path of the exact solver was taken, since it was built.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QpStats {
    /// Steps the active-set method solved.
    pub active_set: u64,
    /// Steps the active-set method failed and handed to Clarabel.
    pub active_set_failures: u64,
    /// Steps Clarabel solved (its own and those handed to it).
    pub interior_point: u64,
    /// Steps Clarabel failed too: [`QpSettings::fallback`] applied ([`Solution::fallback`]).
    pub fallbacks: u64,
    /// The last active-set failure.
    pub last_failure: Option<ActiveSetFailure>,
}

/// The exact QP solver.
pub struct QpSolver {
    settings: QpSettings,
    form: ConicForm,
    /// The Clarabel instance and the pattern (`A`'s and `P`'s columns and rows) it was built for.
    cached: Option<Cached>,
    active_set: ActiveSetSolver,
    stats: QpStats,
}

/// A Clarabel instance and the sparsity pattern (`A`'s column pointers and row indices, row
/// count) it was built for.
struct Cached {
    solver: DefaultSolver<f64>,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    rows: usize,
}

impl core::fmt::Debug for QpSolver {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("QpSolver")
            .field("settings", &self.settings)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl QpSolver {
    /// A solver with `settings`.
    #[must_use]
    pub fn new(settings: QpSettings) -> Self {
        Self {
            settings,
            form: ConicForm::default(),
            cached: None,
            active_set: ActiveSetSolver::new(settings.active_set_iterations),
            stats: QpStats::default(),
        }
    }

    /// The settings.
    #[must_use]
    pub fn settings(&self) -> &QpSettings {
        &self.settings
    }

    /// How often each path was taken.
    #[must_use]
    pub fn stats(&self) -> &QpStats {
        &self.stats
    }

    /// The active-set solver: its last point and active set with their multipliers.
    #[must_use]
    pub fn active_set(&self) -> &ActiveSetSolver {
        &self.active_set
    }

    /// The solution of the active-set method's optimum (its increments snapped onto the box,
    /// which they meet to rounding).
    fn active_set_solution(&self, problem: &QpProblem, report: ActiveSetReport) -> Solution {
        let increments: Vec<f64> = self.active_set.point()[..problem.dim]
            .iter()
            .enumerate()
            .map(|(i, v)| v.clamp(problem.lower[i], problem.upper[i]))
            .collect();
        Solution {
            cost: problem.cost(&increments),
            slack: problem.minimal_slack(&increments),
            increments,
            iterations: report.iterations,
            evaluations: report.iterations,
            fallback: false,
        }
    }

    fn solver_for_current_form(&mut self) -> Result<&mut DefaultSolver<f64>, CoreError> {
        let form = &self.form;
        if let Some(cached) = self.cached.as_mut()
            && cached.colptr == form.colptr
            && cached.rowval == form.rowval
            && cached.rows == form.b.len()
        {
            let solver = &mut cached.solver;
            let updated = solver
                .update_P(&form.p_nzval)
                .and_then(|()| solver.update_q(&form.q))
                .and_then(|()| solver.update_A(&form.nzval))
                .and_then(|()| solver.update_b(&form.b));
            if updated.is_ok() {
                return self
                    .cached
                    .as_mut()
                    .map(|c| &mut c.solver)
                    .ok_or_else(not_solved);
            }
        }
        let cones = [SupportedConeT::NonnegativeConeT(form.b.len())];
        let solver = DefaultSolver::new(
            &form.p(),
            &form.q,
            &form.a(),
            &form.b,
            &cones,
            self.settings.clarabel(),
        )
        .map_err(|e| CoreError::QpNotSolved {
            status: e.to_string(),
            iterations: 0,
        })?;
        self.cached = Some(Cached {
            solver,
            colptr: form.colptr.clone(),
            rowval: form.rowval.clone(),
            rows: form.b.len(),
        });
        self.cached
            .as_mut()
            .map(|c| &mut c.solver)
            .ok_or_else(not_solved)
    }
}

fn not_solved() -> CoreError {
    CoreError::QpNotSolved {
        status: "no solver instance".into(),
        iterations: 0,
    }
}

impl Solver for QpSolver {
    fn name(&self) -> &'static str {
        "qp"
    }

    /// Solves by the configured [`QpMethod`]; `warm_start` is not used (the active-set method
    /// starts from its own last active set).
    fn solve(
        &mut self,
        problem: &QpProblem,
        _warm_start: Option<&[f64]>,
    ) -> Result<Solution, CoreError> {
        problem.validate()?;
        if self.settings.method.uses_active_set(problem.dim) {
            match self.active_set.solve_valid(problem) {
                Ok(report) => {
                    self.stats.active_set += 1;
                    return Ok(self.active_set_solution(problem, report));
                }
                Err(failure) => {
                    self.stats.active_set_failures += 1;
                    self.stats.last_failure = Some(failure);
                }
            }
        }
        self.solve_interior_point(problem)
    }
}

impl QpSolver {
    /// The Clarabel path, then the fallback policy if Clarabel fails.
    fn solve_interior_point(&mut self, problem: &QpProblem) -> Result<Solution, CoreError> {
        self.form.build(problem);
        let solver = self.solver_for_current_form()?;
        solver.solve();
        let result = &solver.solution;
        let n = problem.dim;
        let solved = matches!(
            result.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        );
        // Interior points sit a hair inside the box; snap onto it.
        let reached: Option<Vec<f64>> = result
            .x
            .get(..n)
            .filter(|x| x.iter().all(|v| v.is_finite()))
            .map(|x| {
                x.iter()
                    .enumerate()
                    .map(|(i, v)| v.clamp(problem.lower[i], problem.upper[i]))
                    .collect()
            });
        let iterations = result.iterations;
        let (increments, fallback) = match reached {
            Some(x) if solved => (x, false),
            reached => (
                fallback_point(problem, reached, self.settings.fallback),
                true,
            ),
        };
        if fallback {
            self.stats.fallbacks += 1;
        } else {
            self.stats.interior_point += 1;
        }
        let slack = problem.minimal_slack(&increments);
        Ok(Solution {
            cost: problem.cost(&increments),
            increments,
            slack,
            iterations,
            evaluations: iterations,
            fallback,
        })
    }
}

/// The increments of a failed solve under `policy` ([`QpFallback`]), `reached` the finite
/// point Clarabel stopped at, if any.
fn fallback_point(problem: &QpProblem, reached: Option<Vec<f64>>, policy: QpFallback) -> Vec<f64> {
    let hold: Vec<f64> = (0..problem.dim)
        .map(|i| 0.0_f64.clamp(problem.lower[i], problem.upper[i]))
        .collect();
    match (policy, reached) {
        (QpFallback::BestPoint, Some(reached)) => {
            let (vr, vh) = (
                problem.hard.max_violation(&reached),
                problem.hard.max_violation(&hold),
            );
            let better = if (vr - vh).abs() > 1e-6 {
                vr < vh
            } else {
                problem.cost(&reached) <= problem.cost(&hold)
            };
            if better { reached } else { hold }
        }
        _ => hold,
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::cost::LinearRows;

    /// `xᵀHx + Lᵀx` with `H = 2·I`, `L = (−2, 1)`: unconstrained optimum `(0.5, −0.25)`, inside
    /// the box; the hard row `x₀ ≤ 0.25` moves it to `(0.25, −0.25)`.
    fn problem() -> QpProblem {
        let mut problem = QpProblem {
            dim: 2,
            hessian: vec![2.0, 0.0, 0.0, 2.0],
            linear: vec![-2.0, 1.0],
            slack_weight: 10.0,
            lower: vec![-1.0, -1.0],
            upper: vec![1.0, 1.0],
            ..QpProblem::default()
        };
        problem.hard = LinearRows {
            coefficients: vec![1.0, 0.0],
            lower: vec![f64::NEG_INFINITY],
            upper: vec![0.25],
        };
        problem
    }

    /// Clarabel alone, with `max_iterations` and `fallback`.
    fn settings(max_iterations: u32, fallback: QpFallback) -> QpSettings {
        QpSettings {
            max_iterations,
            fallback,
            method: QpMethod::InteriorPoint,
            ..QpSettings::default()
        }
    }

    #[test]
    fn a_solved_problem_is_no_fallback() {
        let s = QpSolver::new(QpSettings::default())
            .solve(&problem(), None)
            .unwrap();
        assert!(!s.fallback);
        assert!((s.increments[0] - 0.25).abs() < 1e-6, "{s:?}");
        assert!((s.increments[1] + 0.25).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn a_solve_cut_short_falls_back_instead_of_failing() {
        // One interior-point iteration cannot converge: Clarabel stops at MaxIterations.
        let hold = QpSolver::new(settings(1, QpFallback::Hold))
            .solve(&problem(), None)
            .unwrap();
        assert!(hold.fallback);
        assert_eq!(hold.increments, vec![0.0, 0.0], "hold the last control");
        let best = QpSolver::new(settings(1, QpFallback::BestPoint))
            .solve(&problem(), None)
            .unwrap();
        assert!(best.fallback);
        // The better of Clarabel's point and holding: both meet the hard row, so the cheaper.
        assert!(best.cost <= hold.cost + 1e-12, "{best:?} vs {hold:?}");
        assert!(problem().hard.max_violation(&best.increments) <= 1e-6);
        for (i, v) in best.increments.iter().enumerate() {
            assert!(
                (-1.0..=1.0).contains(v),
                "increment {i} = {v} outside the box"
            );
        }
    }

    fn with_method(method: QpMethod, active_set_iterations: u32) -> QpSettings {
        QpSettings {
            method,
            active_set_iterations,
            ..QpSettings::default()
        }
    }

    #[test]
    fn the_active_set_method_finds_clarabels_optimum_and_counts_its_path() {
        let mut exact = QpSolver::new(with_method(QpMethod::ActiveSet, 100));
        let s = exact.solve(&problem(), None).unwrap();
        assert!(!s.fallback);
        assert_eq!(
            s.increments,
            vec![0.25, -0.25],
            "the active row is met exactly"
        );
        let tight = QpSettings {
            tolerance: 1e-12,
            ..QpSettings::default()
        };
        let ip = QpSolver::new(tight).solve(&problem(), None).unwrap();
        assert!(
            (s.cost - ip.cost).abs() <= 1e-9 * ip.cost.abs(),
            "{s:?} {ip:?}"
        );
        let stats = exact.stats();
        assert_eq!((stats.active_set, stats.interior_point), (1, 0));
        // Auto takes it too (2 increments); interior_point never does.
        let mut auto = QpSolver::new(with_method(QpMethod::Auto, 100));
        auto.solve(&problem(), None).unwrap();
        assert_eq!(auto.stats().active_set, 1);
        assert!(!QpMethod::InteriorPoint.uses_active_set(2));
        assert!(!QpMethod::Auto.uses_active_set(AUTO_ACTIVE_SET_MAX_DIM + 1));
    }

    #[test]
    fn a_failed_active_set_solve_goes_to_clarabel_then_to_the_fallback() {
        // The optimum at a corner of the box takes two iterations (two bounds added): a
        // budget of one fails.
        let mut p = problem();
        p.upper = vec![0.1, -0.5];
        let mut exact = QpSolver::new(with_method(QpMethod::ActiveSet, 1));
        let s = exact.solve(&p, None).unwrap();
        assert!(!s.fallback, "Clarabel solved it");
        let ip = QpSolver::new(with_method(QpMethod::InteriorPoint, 1))
            .solve(&p, None)
            .unwrap();
        assert_eq!(s, ip, "the step is Clarabel's, bit for bit");
        let stats = exact.stats();
        assert_eq!(
            (
                stats.active_set,
                stats.active_set_failures,
                stats.interior_point
            ),
            (0, 1, 1)
        );
        assert!(matches!(
            stats.last_failure,
            Some(ActiveSetFailure::IterationLimit { iterations: 1 })
        ));
        // Infeasible hard rows: the active-set method says so, Clarabel fails, hold applies.
        let mut p = problem();
        p.hard = LinearRows {
            coefficients: vec![1.0, 0.0, 1.0, 0.0],
            lower: vec![f64::NEG_INFINITY, 0.5],
            upper: vec![0.25, f64::INFINITY],
        };
        let mut exact = QpSolver::new(QpSettings {
            fallback: QpFallback::Hold,
            ..with_method(QpMethod::ActiveSet, 100)
        });
        let s = exact.solve(&p, None).unwrap();
        assert!(s.fallback);
        assert_eq!(s.increments, vec![0.0, 0.0]);
        let stats = exact.stats();
        assert_eq!((stats.active_set_failures, stats.fallbacks), (1, 1));
        assert!(matches!(
            stats.last_failure,
            Some(ActiveSetFailure::Infeasible { .. })
        ));
    }

    #[test]
    fn the_method_is_read_from_the_configuration_and_absent_means_auto() {
        // Configuration version 3's default; an upgraded version-2 form names interior_point.
        let old: QpSettings = serde_json::from_str(r#"{"fallback": "hold"}"#).unwrap();
        assert_eq!(old.method, QpMethod::Auto);
        assert_eq!(old.active_set_iterations, DEFAULT_ITERATIONS);
        for method in [QpMethod::InteriorPoint, QpMethod::ActiveSet, QpMethod::Auto] {
            let text = format!(r#"{{"method": "{}"}}"#, method.name());
            let read: QpSettings = serde_json::from_str(&text).unwrap();
            assert_eq!(read.method, method);
            let back: QpSettings =
                serde_json::from_str(&serde_json::to_string(&read).unwrap()).unwrap();
            assert_eq!(back, read);
        }
        assert!(serde_json::from_str::<QpSettings>(r#"{"method": "simplex"}"#).is_err());
        assert!(serde_json::from_str::<QpSettings>(r#"{"methods": "auto"}"#).is_err());
        assert!(with_method(QpMethod::ActiveSet, 0).validate().is_err());
        assert_eq!(
            with_method(QpMethod::InteriorPoint, 100).describe(),
            "interior point"
        );
        assert!(
            QpSettings::default()
                .describe()
                .starts_with("auto: active set")
        );
        assert_eq!(
            with_method(QpMethod::ActiveSet, 100).describe(),
            "active set (≤ 100 iterations), then interior point"
        );
    }

    #[test]
    fn holding_snaps_into_a_box_that_excludes_zero() {
        let mut p = problem();
        p.lower = vec![0.2, -1.0];
        let hold = fallback_point(&p, None, QpFallback::Hold);
        assert_eq!(hold, vec![0.2, 0.0]);
        // Holding violates the hard row less than a point far outside it.
        let best = fallback_point(&p, Some(vec![0.9, 0.0]), QpFallback::BestPoint);
        assert_eq!(best, hold);
    }
}
