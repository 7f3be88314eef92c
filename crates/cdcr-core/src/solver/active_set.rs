//! A dense dual active-set solver of the step's QP: the method of Goldfarb and Idnani, for the
//! small strictly convex problems the MPC produces.
//!
//! D. Goldfarb and A. Idnani, *A numerically stable dual method for solving strictly convex
//! quadratic programs*, Mathematical Programming 27 (1983) 1–33; the same method as Powell's
//! `ZQPCVX` and Turlach's `quadprog`, written here from the paper.
//!
//! # The problem
//!
//! Over `z = [x; ε]` (`x = ΔW`, `2·Md` of them, and the slack) the step's [`QpProblem`] is
//!
//! minimise `½·zᵀ·G·z + aᵀ·z + c` with `G = 2·diag(H, ρ)` and `a = [L; 0]`,
//! subject to `nᵢᵀ·z ≥ bᵢ` for every constraint `i`.
//!
//! Every constraint is one side of a two-sided row, numbered `2k` (upper side) and `2k + 1`
//! (lower side) for row `k`:
//!
//! | row `k` | upper side `2k`: `nᵢ`, `bᵢ` | lower side `2k + 1`: `nᵢ`, `bᵢ` |
//! |---|---|---|
//! | `j < n`: the box on `xⱼ` | `−e_j`, `−upperⱼ` | `e_j`, `lowerⱼ` |
//! | `n`: the slack | (none) | `e_ε`, `0` (`ε ≥ 0`) |
//! | `n + 1 + r`: hard row `r` | `[−aᵣ, 0]`, `−upperᵣ` | `[aᵣ, 0]`, `lowerᵣ` |
//! | after them: soft row `r` | `[−aᵣ, 1]`, `−upperᵣ` | `[aᵣ, 1]`, `lowerᵣ` |
//!
//! An infinite side is a constraint that is never violated, so the numbering depends only on
//! `n` and the numbers of rows, and an active set carries over from one step to the next. Both
//! sides of a row share `aᵣ·x`, so a scan of the constraints costs one dot product per row.
//! `G` is positive definite whenever `H` is (the increment weights and `ρ` are positive), which is
//! what the dual method needs: no phase 1, because the unconstrained minimum `−G⁻¹·a` is where it
//! starts (a primal active-set method would first need a feasible point, which the hard rows do
//! not always leave at `x = 0`), and an infeasible problem is detected, not iterated on.
//!
//! # The method
//!
//! With `G = L·Lᵀ` (Cholesky) and the active normals `N`, the method keeps `J = L⁻ᵀ·Q` and the
//! upper triangle `R` of the QR factorisation `L⁻¹·N = Q·[R; 0]`, so that `Jᵀ·G·J = I`,
//! `Jᵀ·N = [R; 0]`, and, splitting `J = [J₁ J₂]` after the active columns, `J₂·J₂ᵀ` is the
//! inverse of the reduced Hessian `ZᵀGZ` on the active constraints' null space (GI's `H`) and
//! `R⁻¹·J₁ᵀ` the pseudo-inverse `N*` that gives the multipliers. Each iteration takes the most
//! violated constraint `p` (by its violation over `‖nₚ‖`) and moves along the primal direction
//! `J₂·J₂ᵀ·nₚ` and the dual direction `−R⁻¹·J₁ᵀ·nₚ`: a full step makes `p` active (a column added
//! to `R` by Givens rotations of `J`); a partial step drops the active constraint whose
//! multiplier reaches zero first (a column removed, `R` made triangular again by rotations) and
//! tries again. The dual objective rises at each step, so no active set repeats; when no
//! constraint is violated the point is the optimum and the multipliers prove it (every one is
//! `≥ 0`, `G·z + a = N·u`). A violated constraint that no step can reach (`nₚ` a combination of
//! the active normals with no multiplier that can give way) proves the problem infeasible.
//!
//! Warm start: the active set of the previous solve (same numbering) is factorised first,
//! skipping normals that depend on those before, the equality-constrained minimum and its
//! multipliers are computed directly, and constraints with negative multipliers are dropped
//! (most negative first) until all are `≥ 0`: a dual-feasible start, from which the method
//! continues as above. When the set is still right, the solve ends after one scan of the
//! constraints.
//!
//! Every buffer is kept in the solver and only resized when the problem's shape changes, so a
//! solve allocates nothing once the first one has sized them.

use thiserror::Error;

use crate::cost::{QpProblem, dot};
use crate::error::CoreError;

/// Most iterations (constraints added or dropped) by default.
pub const DEFAULT_ITERATIONS: u32 = 100;

/// A constraint is violated when `nᵢᵀ·z − bᵢ < −FEASIBILITY·(1 + |bᵢ| + ‖nᵢ‖₁·‖z‖∞)`.
pub const FEASIBILITY: f64 = 1e-12;

/// A normal counts as dependent on the active ones when the part of `L⁻¹·nₚ` outside their span
/// is smaller than this fraction of the whole.
pub const DEPENDENCE: f64 = 1e-11;

/// Why the active-set method gave up (the exact solver then hands the step to Clarabel).
#[derive(Clone, Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum ActiveSetFailure {
    /// The problem's arrays disagree with its dimensions.
    #[error("invalid problem: {0}")]
    InvalidProblem(CoreError),
    /// `G = 2·diag(H, ρ)` is not numerically positive definite: its Cholesky factorisation met
    /// a pivot `value` (of the diagonal `diagonal`) at `index`.
    #[error("the Hessian is not positive definite: pivot {index} is {value:e} of {diagonal:e}")]
    NotPositiveDefinite {
        /// The variable at which the factorisation failed.
        index: usize,
        /// The pivot found.
        value: f64,
        /// The diagonal entry of `G` there.
        diagonal: f64,
    },
    /// The constraint `constraint` is violated by `violation` and no step can satisfy it with
    /// the `active` constraints held: the constraints have no common point.
    #[error(
        "infeasible: constraint {constraint} ({kind:?}) is violated by {violation:e} and cannot \
         be met with the {active} active constraints"
    )]
    Infeasible {
        /// The constraint's index.
        constraint: usize,
        /// What it is.
        kind: Constraint,
        /// `bᵢ − nᵢᵀ·z`, its violation.
        violation: f64,
        /// How many constraints were active.
        active: usize,
    },
    /// No optimum within the iteration budget.
    #[error("no optimum within {iterations} active-set iterations")]
    IterationLimit {
        /// The budget, spent.
        iterations: u32,
    },
    /// A NaN or an infinity appeared (a problem of absurd scale).
    #[error("a non-finite value appeared in the active-set iterations")]
    NonFinite,
}

/// One constraint of the problem (see the [module](self)'s table).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Constraint {
    /// `xⱼ ≤ upperⱼ`.
    BoxUpper(usize),
    /// `xⱼ ≥ lowerⱼ`.
    BoxLower(usize),
    /// `ε ≥ 0`.
    Slack,
    /// `aᵣ·x ≤ upperᵣ` of the hard rows.
    HardUpper(usize),
    /// `aᵣ·x ≥ lowerᵣ` of the hard rows.
    HardLower(usize),
    /// `aᵣ·x ≤ upperᵣ + ε` of the soft rows.
    SoftUpper(usize),
    /// `aᵣ·x ≥ lowerᵣ − ε` of the soft rows.
    SoftLower(usize),
}

impl Constraint {
    /// The constraint numbered `index` in a problem of `dim` variables and `hard` hard rows
    /// (the soft rows follow). The slack's row has no upper side; its index `2·dim` reads as
    /// [`Constraint::Slack`] too.
    #[must_use]
    pub fn of_index(index: usize, dim: usize, hard: usize) -> Self {
        let (row, upper) = (index / 2, index.is_multiple_of(2));
        if row < dim {
            return if upper {
                Constraint::BoxUpper(row)
            } else {
                Constraint::BoxLower(row)
            };
        }
        if row == dim {
            return Constraint::Slack;
        }
        let r = row - dim - 1;
        match (r < hard, upper) {
            (true, true) => Constraint::HardUpper(r),
            (true, false) => Constraint::HardLower(r),
            (false, true) => Constraint::SoftUpper(r - hard),
            (false, false) => Constraint::SoftLower(r - hard),
        }
    }

    /// Its index in a problem of `dim` variables and `hard` hard rows.
    #[must_use]
    pub fn index(self, dim: usize, hard: usize) -> usize {
        let first = 2 * (dim + 1);
        match self {
            Constraint::BoxUpper(j) => 2 * j,
            Constraint::BoxLower(j) => 2 * j + 1,
            Constraint::Slack => 2 * dim + 1,
            Constraint::HardUpper(r) => first + 2 * r,
            Constraint::HardLower(r) => first + 2 * r + 1,
            Constraint::SoftUpper(r) => first + 2 * (hard + r),
            Constraint::SoftLower(r) => first + 2 * (hard + r) + 1,
        }
    }
}

/// What one successful solve did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ActiveSetReport {
    /// Iterations: constraints added or dropped, the warm start's drops included.
    pub iterations: u32,
    /// Constraints of the previous active set taken as the start.
    pub warm_started: usize,
    /// Constraints active at the optimum.
    pub active: usize,
}

/// The dense dual active-set solver ([module](self) documentation). Reuse one instance from
/// step to step: it keeps its buffers and the last active set (the warm start).
#[derive(Clone, Debug)]
pub struct ActiveSetSolver {
    max_iterations: u32,
    /// Variables `nz = n + 1` and constraints `m` of the current form, and its shape
    /// `(n, hard rows, soft rows)`.
    nz: usize,
    m: usize,
    shape: (usize, usize, usize),
    /// `G`, then its Cholesky factor `L` in the lower triangle (row-major, `nz × nz`).
    l: Vec<f64>,
    /// `a`.
    a: Vec<f64>,
    /// The rows from the slack's on (row `n + k` here is row `k` of the table), `[aᵣ, s]` with
    /// `s` the slack's coefficient, row-major `(rows − n) × nz`; the box rows are implicit.
    rows: Vec<f64>,
    /// Each row's sides (`−∞`, `+∞` for none).
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// `J`, column-major `nz × nz`.
    j: Vec<f64>,
    /// `R`, column-major `nz × nz`, upper triangle of the first `q` columns.
    r: Vec<f64>,
    /// Work vectors of `nz`.
    d: Vec<f64>,
    primal: Vec<f64>,
    dual: Vec<f64>,
    work: Vec<f64>,
    /// The iterate `z`.
    z: Vec<f64>,
    /// Active constraints and their multipliers, in factorisation order.
    active: Vec<usize>,
    multipliers: Vec<f64>,
    is_active: Vec<bool>,
    /// The previous optimum's active set and the shape `(n, hard rows, soft rows)` it is for.
    warm: Vec<usize>,
    warm_shape: (usize, usize, usize),
}

impl Default for ActiveSetSolver {
    fn default() -> Self {
        Self::new(DEFAULT_ITERATIONS)
    }
}

impl ActiveSetSolver {
    /// A solver that gives up after `max_iterations` iterations.
    #[must_use]
    pub fn new(max_iterations: u32) -> Self {
        Self {
            max_iterations,
            nz: 0,
            m: 0,
            shape: (0, 0, 0),
            l: Vec::new(),
            a: Vec::new(),
            rows: Vec::new(),
            lower: Vec::new(),
            upper: Vec::new(),
            j: Vec::new(),
            r: Vec::new(),
            d: Vec::new(),
            primal: Vec::new(),
            dual: Vec::new(),
            work: Vec::new(),
            z: Vec::new(),
            active: Vec::new(),
            multipliers: Vec::new(),
            is_active: Vec::new(),
            warm: Vec::new(),
            warm_shape: (0, 0, 0),
        }
    }

    /// The iteration budget.
    #[must_use]
    pub fn max_iterations(&self) -> u32 {
        self.max_iterations
    }

    /// Forgets the last active set: the next solve starts cold.
    pub fn forget(&mut self) {
        self.warm.clear();
    }

    /// The point `z = [x; ε]` of the last successful solve (`n + 1` values).
    #[must_use]
    pub fn point(&self) -> &[f64] {
        &self.z
    }

    /// The active constraints of the last successful solve, with their multipliers (`≥ 0`).
    pub fn active(&self) -> impl Iterator<Item = (Constraint, f64)> + '_ {
        let (dim, hard) = (self.shape.0, self.shape.1);
        self.active
            .iter()
            .zip(&self.multipliers)
            .map(move |(&i, &u)| (Constraint::of_index(i, dim, hard), u))
    }

    /// Solves `problem` (its arrays checked first).
    ///
    /// # Errors
    /// [`ActiveSetFailure`]; the warm start is then forgotten.
    pub fn solve(&mut self, problem: &QpProblem) -> Result<ActiveSetReport, ActiveSetFailure> {
        problem
            .validate()
            .map_err(ActiveSetFailure::InvalidProblem)?;
        self.solve_valid(problem)
    }

    /// As [`solve`](Self::solve), for a problem already validated.
    pub(crate) fn solve_valid(
        &mut self,
        problem: &QpProblem,
    ) -> Result<ActiveSetReport, ActiveSetFailure> {
        let shape = (problem.dim, problem.hard.len(), problem.soft.len());
        let result = self.run(problem, shape);
        match result {
            Ok(_) => {
                self.warm.clear();
                self.warm.extend_from_slice(&self.active);
                self.warm_shape = shape;
            }
            Err(_) => self.warm.clear(),
        }
        result
    }

    fn run(
        &mut self,
        problem: &QpProblem,
        shape: (usize, usize, usize),
    ) -> Result<ActiveSetReport, ActiveSetFailure> {
        let warm_valid = shape == self.warm_shape;
        self.load(problem);
        self.factorise()?;
        let mut iterations = 0_u32;
        let warm_started = if warm_valid { self.warm_start() } else { 0 };
        self.equality_point();
        if warm_started > 0 {
            // Drop negative multipliers, most negative first, until the start is dual feasible.
            while let Some(k) = self.most_negative_multiplier() {
                self.count(&mut iterations)?;
                self.drop_active(k);
                self.equality_point();
            }
        }
        while let Some(p) = self.most_violated() {
            self.add(p, &mut iterations)?;
        }
        if !self.z.iter().all(|v| v.is_finite()) {
            return Err(ActiveSetFailure::NonFinite);
        }
        Ok(ActiveSetReport {
            iterations,
            warm_started,
            active: self.active.len(),
        })
    }

    fn count(&self, iterations: &mut u32) -> Result<(), ActiveSetFailure> {
        *iterations += 1;
        if *iterations > self.max_iterations {
            Err(ActiveSetFailure::IterationLimit {
                iterations: self.max_iterations,
            })
        } else {
            Ok(())
        }
    }

    /// The dense form of `problem` into the buffers.
    fn load(&mut self, problem: &QpProblem) {
        let n = problem.dim;
        let nz = n + 1;
        let (hard, soft) = (&problem.hard, &problem.soft);
        let rows = n + 1 + hard.len() + soft.len();
        let m = 2 * rows;
        self.nz = nz;
        self.m = m;
        self.shape = (n, hard.len(), soft.len());
        for (buffer, len) in [
            (&mut self.l, nz * nz),
            (&mut self.j, nz * nz),
            (&mut self.r, nz * nz),
        ] {
            buffer.clear();
            buffer.resize(len, 0.0);
        }
        for buffer in [
            &mut self.a,
            &mut self.d,
            &mut self.primal,
            &mut self.dual,
            &mut self.work,
            &mut self.z,
        ] {
            buffer.clear();
            buffer.resize(nz, 0.0);
        }
        self.is_active.clear();
        self.is_active.resize(m, false);
        self.active.clear();
        self.multipliers.clear();
        self.active.reserve(nz);
        self.multipliers.reserve(nz);

        for i in 0..n {
            for j in 0..n {
                self.l[i * nz + j] = problem.hessian[i * n + j] + problem.hessian[j * n + i];
            }
        }
        self.l[n * nz + n] = 2.0 * problem.slack_weight;
        self.a[..n].copy_from_slice(&problem.linear);

        self.lower.clear();
        self.upper.clear();
        self.lower.extend_from_slice(&problem.lower);
        self.upper.extend_from_slice(&problem.upper);
        self.rows.clear();
        self.rows.resize(nz, 0.0);
        self.rows[n] = 1.0;
        self.lower.push(0.0);
        self.upper.push(f64::INFINITY);
        for (set, slack) in [(hard, 0.0), (soft, 1.0)] {
            for r in 0..set.len() {
                self.rows
                    .extend_from_slice(&set.coefficients[r * n..(r + 1) * n]);
                self.rows.push(slack);
            }
            self.lower.extend_from_slice(&set.lower);
            self.upper.extend_from_slice(&set.upper);
        }
    }

    /// `bᵢ` of constraint `i` (`−∞` for a side that is none).
    fn rhs(&self, i: usize) -> f64 {
        let k = i / 2;
        if i.is_multiple_of(2) {
            -self.upper[k]
        } else {
            self.lower[k]
        }
    }

    /// `nᵢᵀ·v`.
    fn normal_dot(&self, i: usize, v: &[f64]) -> f64 {
        let (k, n, nz) = (i / 2, self.nz - 1, self.nz);
        let sign = if i.is_multiple_of(2) { -1.0 } else { 1.0 };
        if k < n {
            return sign * v[k];
        }
        let row = &self.rows[(k - n) * nz..(k - n + 1) * nz];
        sign * dot(&row[..n], &v[..n]) + row[n] * v[n]
    }

    /// `‖nᵢ‖₁` and `‖nᵢ‖₂`.
    fn norms(&self, i: usize) -> (f64, f64) {
        let (k, n, nz) = (i / 2, self.nz - 1, self.nz);
        if k < n {
            return (1.0, 1.0);
        }
        let row = &self.rows[(k - n) * nz..(k - n + 1) * nz];
        (row.iter().map(|v| v.abs()).sum(), dot(row, row).sqrt())
    }

    /// `G = L·Lᵀ` in place, then `J = L⁻ᵀ` (upper triangular), `R` empty.
    fn factorise(&mut self) -> Result<(), ActiveSetFailure> {
        let nz = self.nz;
        let l = &mut self.l;
        for c in 0..nz {
            let diagonal = l[c * nz + c];
            let mut pivot = diagonal;
            for k in 0..c {
                pivot -= l[c * nz + k] * l[c * nz + k];
            }
            // A NaN fails this test too.
            if !(pivot > diagonal * 1e-14 && pivot.is_finite()) {
                return Err(ActiveSetFailure::NotPositiveDefinite {
                    index: c,
                    value: pivot,
                    diagonal,
                });
            }
            let lcc = pivot.sqrt();
            l[c * nz + c] = lcc;
            for i in c + 1..nz {
                let mut v = l[i * nz + c];
                for k in 0..c {
                    v -= l[i * nz + k] * l[c * nz + k];
                }
                l[i * nz + c] = v / lcc;
            }
            for i in 0..c {
                l[i * nz + c] = 0.0;
            }
        }
        // Column c of J solves Lᵀ·y = e_c (back substitution; y is zero below c).
        for c in 0..nz {
            let column = &mut self.j[c * nz..(c + 1) * nz];
            column[c] = 1.0 / self.l[c * nz + c];
            for i in (0..c).rev() {
                let mut v = 0.0;
                for k in i + 1..=c {
                    v -= self.l[k * nz + i] * column[k];
                }
                column[i] = v / self.l[i * nz + i];
            }
        }
        Ok(())
    }

    /// Factorises the previous active set (skipping what no longer applies or depends on the
    /// constraints before it); the number taken.
    fn warm_start(&mut self) -> usize {
        let mut taken = 0;
        for w in 0..self.warm.len() {
            let i = self.warm[w];
            if i >= self.m || self.is_active[i] || !self.rhs(i).is_finite() {
                continue;
            }
            if self.active.len() == self.nz {
                break;
            }
            self.set_d(i);
            if self.dependent() {
                continue;
            }
            self.append(i, 0.0);
            taken += 1;
        }
        taken
    }

    /// The minimum of the objective with the active constraints as equalities, and their
    /// multipliers: `z = −J₂·J₂ᵀ·a + J₁·R⁻ᵀ·b_A`, `u = R⁻¹·(R⁻ᵀ·b_A + J₁ᵀ·a)`.
    fn equality_point(&mut self) {
        let (nz, q) = (self.nz, self.active.len());
        // work = Jᵀ·a.
        for c in 0..nz {
            self.work[c] = dot(&self.j[c * nz..(c + 1) * nz], &self.a);
        }
        // dual[..q] = R⁻ᵀ·b_A (forward substitution; Rᵀ is lower triangular).
        for k in 0..q {
            let mut v = self.rhs(self.active[k]);
            for i in 0..k {
                v -= self.r[k * nz + i] * self.dual[i];
            }
            self.dual[k] = v / self.r[k * nz + k];
        }
        self.z.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..nz {
            let weight = if c < q { self.dual[c] } else { -self.work[c] };
            axpy(weight, &self.j[c * nz..(c + 1) * nz], &mut self.z);
        }
        for k in 0..q {
            self.dual[k] += self.work[k];
        }
        self.multipliers.clear();
        self.multipliers.resize(q, 0.0);
        back_substitute(&self.r, nz, q, &self.dual, &mut self.multipliers);
    }

    fn most_negative_multiplier(&self) -> Option<usize> {
        let mut worst = None;
        let mut value = 0.0;
        for (k, &u) in self.multipliers.iter().enumerate() {
            if u < value {
                value = u;
                worst = Some(k);
            }
        }
        worst
    }

    /// The most violated inactive constraint, by violation over `‖nᵢ‖₂`, if any is violated
    /// beyond [`FEASIBILITY`].
    fn most_violated(&self) -> Option<usize> {
        let (n, nz) = (self.nz - 1, self.nz);
        let size = self.z.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let slack = self.z[n];
        let mut best = None;
        let mut worst = 0.0;
        let mut consider = |i: usize, s: f64, b: f64| {
            // `s < 0` first: the norms are only needed for the rare violated side.
            if s < 0.0 && !self.is_active[i] {
                let (norm1, norm2) = self.norms(i);
                if s < -FEASIBILITY * (1.0 + b.abs() + norm1 * size) {
                    let scaled = s / norm2.max(f64::MIN_POSITIVE);
                    if scaled < worst {
                        worst = scaled;
                        best = Some(i);
                    }
                }
            }
        };
        for k in 0..self.lower.len() {
            let (value, widened) = if k < n {
                (self.z[k], 0.0)
            } else {
                let row = &self.rows[(k - n) * nz..(k - n + 1) * nz];
                (dot(&row[..n], &self.z[..n]), row[n] * slack)
            };
            // Upper side: upper − a·x + s·ε ≥ 0; lower side: a·x + s·ε − lower ≥ 0.
            consider(2 * k, self.upper[k] - value + widened, self.upper[k]);
            consider(2 * k + 1, value + widened - self.lower[k], self.lower[k]);
        }
        best
    }

    /// `d = Jᵀ·nᵢ`.
    fn set_d(&mut self, i: usize) {
        let nz = self.nz;
        for c in 0..nz {
            let value = self.normal_dot(i, &self.j[c * nz..(c + 1) * nz]);
            self.d[c] = value;
        }
    }

    /// Whether the current `d` lies (numerically) in the span of the active normals.
    fn dependent(&self) -> bool {
        let q = self.active.len();
        let outside: f64 = self.d[q..].iter().map(|v| v * v).sum();
        let whole: f64 = self.d.iter().map(|v| v * v).sum();
        outside <= DEPENDENCE * DEPENDENCE * whole
    }

    /// Makes the violated constraint `p` active: GI's step 2, partial steps (drops) included.
    fn add(&mut self, p: usize, iterations: &mut u32) -> Result<(), ActiveSetFailure> {
        let nz = self.nz;
        let mut u_plus = 0.0;
        loop {
            self.count(iterations)?;
            let q = self.active.len();
            self.set_d(p);
            let dependent = self.dependent();
            // Primal direction J₂·d₂, dual direction R⁻¹·d₁.
            self.primal.iter_mut().for_each(|v| *v = 0.0);
            if !dependent {
                for c in q..nz {
                    axpy(self.d[c], &self.j[c * nz..(c + 1) * nz], &mut self.primal);
                }
            }
            back_substitute(&self.r, nz, q, &self.d, &mut self.dual);
            let mut partial = f64::INFINITY;
            let mut leaving = None;
            for k in 0..q {
                let r = self.dual[k];
                if r > 0.0 {
                    let t = self.multipliers[k] / r;
                    if t < partial {
                        partial = t;
                        leaving = Some(k);
                    }
                }
            }
            let violation = self.rhs(p) - self.normal_dot(p, &self.z);
            let full = if dependent {
                f64::INFINITY
            } else {
                let curvature: f64 = self.d[q..].iter().map(|v| v * v).sum();
                violation / curvature
            };
            if full.is_nan() || partial.is_nan() {
                return Err(ActiveSetFailure::NonFinite);
            }
            match leaving {
                Some(k) if partial < full => {
                    // Partial step: the multiplier of active constraint k reaches zero first.
                    if !dependent {
                        axpy(partial, &self.primal, &mut self.z);
                    }
                    for i in 0..q {
                        self.multipliers[i] =
                            (self.multipliers[i] - partial * self.dual[i]).max(0.0);
                    }
                    self.multipliers[k] = 0.0;
                    u_plus += partial;
                    self.drop_active(k);
                }
                _ if full.is_finite() => {
                    // Full step: p becomes active.
                    axpy(full, &self.primal, &mut self.z);
                    for i in 0..q {
                        self.multipliers[i] = (self.multipliers[i] - full * self.dual[i]).max(0.0);
                    }
                    self.append(p, u_plus + full);
                    return Ok(());
                }
                _ => {
                    return Err(ActiveSetFailure::Infeasible {
                        constraint: p,
                        kind: Constraint::of_index(p, self.shape.0, self.shape.1),
                        violation,
                        active: q,
                    });
                }
            }
        }
    }

    /// Adds constraint `i` (its `d = Jᵀ·nᵢ` current, independent of the active ones) with
    /// multiplier `u`: rotations of `J`'s trailing columns fold `d₂` into one entry, which
    /// closes the new column of `R`.
    fn append(&mut self, i: usize, u: f64) {
        let (nz, q) = (self.nz, self.active.len());
        for c in (q + 1..nz).rev() {
            let (cos, sin, rho) = givens(self.d[c - 1], self.d[c]);
            if sin == 0.0 && cos == 1.0 {
                continue;
            }
            self.d[c - 1] = rho;
            self.d[c] = 0.0;
            rotate_columns(&mut self.j, nz, c - 1, c, cos, sin);
        }
        self.r[q * nz..q * nz + q + 1].copy_from_slice(&self.d[..=q]);
        self.active.push(i);
        self.multipliers.push(u);
        self.is_active[i] = true;
    }

    /// Removes the `k`-th active constraint: its column leaves `R`, and rotations of rows of
    /// `R` (and the matching columns of `J`) make it triangular again.
    fn drop_active(&mut self, k: usize) {
        let (nz, q) = (self.nz, self.active.len());
        for c in k..q - 1 {
            self.r
                .copy_within((c + 1) * nz..(c + 1) * nz + c + 2, c * nz);
        }
        for c in k..q - 1 {
            let (cos, sin, rho) = givens(self.r[c * nz + c], self.r[c * nz + c + 1]);
            self.r[c * nz + c] = rho;
            self.r[c * nz + c + 1] = 0.0;
            if sin == 0.0 && cos == 1.0 {
                continue;
            }
            for col in c + 1..q - 1 {
                let (x, y) = (self.r[col * nz + c], self.r[col * nz + c + 1]);
                self.r[col * nz + c] = cos * x + sin * y;
                self.r[col * nz + c + 1] = -sin * x + cos * y;
            }
            rotate_columns(&mut self.j, nz, c, c + 1, cos, sin);
        }
        let i = self.active.remove(k);
        self.multipliers.remove(k);
        self.is_active[i] = false;
    }
}

/// `y += alpha·x`.
fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * x;
    }
}

/// `out[..q] = R⁻¹·v[..q]`, `R` column-major with leading dimension `nz`.
fn back_substitute(r: &[f64], nz: usize, q: usize, v: &[f64], out: &mut [f64]) {
    for i in (0..q).rev() {
        let mut s = v[i];
        for k in i + 1..q {
            s -= r[k * nz + i] * out[k];
        }
        out[i] = s / r[i * nz + i];
    }
}

/// The rotation `(c, s)` with `c·a + s·b = ρ`, `−s·a + c·b = 0`, and `ρ`.
fn givens(a: f64, b: f64) -> (f64, f64, f64) {
    if b == 0.0 {
        return (1.0, 0.0, a);
    }
    let scale = a.abs().max(b.abs());
    let (x, y) = (a / scale, b / scale);
    let rho = scale * (x * x + y * y).sqrt();
    (a / rho, b / rho, rho)
}

/// Rotates columns `p` and `q` of the column-major `nz × nz` matrix `m` by `(c, s)`.
fn rotate_columns(m: &mut [f64], nz: usize, p: usize, q: usize, c: f64, s: f64) {
    let (head, tail) = m.split_at_mut(q * nz);
    let first = &mut head[p * nz..(p + 1) * nz];
    let second = &mut tail[..nz];
    for (x, y) in first.iter_mut().zip(second.iter_mut()) {
        let (a, b) = (*x, *y);
        *x = c * a + s * b;
        *y = -s * a + c * b;
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::cost::LinearRows;

    /// `xᵀ·H·x + L·x` with `H = diag(1, 2)`, `L = (−2, −4)`: unconstrained optimum `(1, 1)`.
    fn base() -> QpProblem {
        QpProblem {
            dim: 2,
            hessian: vec![1.0, 0.0, 0.0, 2.0],
            linear: vec![-2.0, -4.0],
            constant: 3.0,
            slack_weight: 10.0,
            lower: vec![-5.0, -5.0],
            upper: vec![5.0, 5.0],
            hard: LinearRows::default(),
            soft: LinearRows::default(),
        }
    }

    fn solve(problem: &QpProblem) -> (Vec<f64>, Vec<(Constraint, f64)>, ActiveSetReport) {
        let mut solver = ActiveSetSolver::default();
        let report = solver.solve(problem).expect("solved");
        (solver.point().to_vec(), solver.active().collect(), report)
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + b.abs())
    }

    #[test]
    fn unconstrained_optimum_inside_the_box() {
        let (z, active, report) = solve(&base());
        assert!(close(z[0], 1.0) && close(z[1], 1.0) && z[2] == 0.0, "{z:?}");
        assert!(active.is_empty());
        assert_eq!(report.iterations, 0);
        assert!(close(base().cost(&z[..2]), 0.0));
    }

    #[test]
    fn a_box_bound_becomes_active_with_its_multiplier() {
        let mut p = base();
        p.upper[1] = 0.5;
        let (z, active, _) = solve(&p);
        assert!(close(z[0], 1.0) && close(z[1], 0.5), "{z:?}");
        assert_eq!(active.len(), 1);
        let (c, u) = active[0];
        assert_eq!(c, Constraint::BoxUpper(1));
        // ∂F/∂x₁ = 4·x₁ − 4 = −2 at 0.5: the bound pushes back with u = 2.
        assert!(close(u, 2.0), "{u}");
    }

    #[test]
    fn a_general_row_becomes_active() {
        // x₀ + x₁ ≤ 1: minimise (x₀−1)² + 2(x₁−1)² on the line: x₀ = 1 − x₁, 2(x₁ − 1)·… gives
        // x = (1/3·… ) — solved by hand: stationarity 2(x₀−1) = 4(x₁−1) = −u, x₀ + x₁ = 1 ⇒
        // x₀ = 1/3, x₁ = 2/3, u = 4/3.
        let mut p = base();
        p.hard = LinearRows {
            coefficients: vec![1.0, 1.0],
            lower: vec![f64::NEG_INFINITY],
            upper: vec![1.0],
        };
        let (z, active, _) = solve(&p);
        assert!(close(z[0], 1.0 / 3.0) && close(z[1], 2.0 / 3.0), "{z:?}");
        assert_eq!(active.len(), 1);
        assert_eq!(active[0].0, Constraint::HardUpper(0));
        assert!(close(active[0].1, 4.0 / 3.0), "{active:?}");
    }

    #[test]
    fn a_soft_row_buys_slack_at_its_price() {
        // x₀ ≤ 0 softened: minimise (x₀−1)² + ρ·ε² with x₀ ≤ ε: x₀ = ε = 1/(1 + ρ).
        let mut p = base();
        p.soft = LinearRows {
            coefficients: vec![1.0, 0.0],
            lower: vec![-1.0],
            upper: vec![0.0],
        };
        let (z, active, _) = solve(&p);
        let e = 1.0 / 11.0;
        assert!(
            close(z[0], e) && close(z[2], e) && close(z[1], 1.0),
            "{z:?}"
        );
        assert_eq!(active[0].0, Constraint::SoftUpper(0));
        assert!(close(p.minimal_slack(&z[..2]), e));
    }

    #[test]
    fn degenerate_rows_and_a_collapsed_box() {
        // Three rows through the optimum's corner (one redundant) and a fixed variable.
        let mut p = base();
        p.lower[1] = 0.25;
        p.upper[1] = 0.25;
        p.hard = LinearRows {
            coefficients: vec![1.0, 0.0, 1.0, 1.0, 2.0, 1.0],
            lower: vec![f64::NEG_INFINITY; 3],
            upper: vec![0.5, 0.75, 1.25],
        };
        let (z, _, _) = solve(&p);
        assert!(close(z[0], 0.5) && close(z[1], 0.25), "{z:?}");
    }

    #[test]
    fn infeasible_rows_are_a_typed_failure() {
        let mut p = base();
        p.hard = LinearRows {
            coefficients: vec![1.0, 1.0, 1.0, 1.0],
            lower: vec![f64::NEG_INFINITY, 2.0],
            upper: vec![1.0, f64::INFINITY],
        };
        let mut solver = ActiveSetSolver::default();
        let failure = solver.solve(&p).expect_err("infeasible");
        assert!(
            matches!(failure, ActiveSetFailure::Infeasible { .. }),
            "{failure}"
        );
        // A row beyond the box: x₀ ≥ 6 with x₀ ≤ 5.
        let mut p = base();
        p.hard = LinearRows {
            coefficients: vec![1.0, 0.0],
            lower: vec![6.0],
            upper: vec![f64::INFINITY],
        };
        assert!(matches!(
            solver.solve(&p),
            Err(ActiveSetFailure::Infeasible { .. })
        ));
    }

    #[test]
    fn an_indefinite_hessian_and_a_short_budget_are_typed_failures() {
        let mut p = base();
        p.hessian = vec![1.0, 2.0, 2.0, 1.0];
        assert!(matches!(
            ActiveSetSolver::default().solve(&p),
            Err(ActiveSetFailure::NotPositiveDefinite { index: 1, .. })
        ));
        let mut p = base();
        p.upper = vec![0.0, 0.0];
        assert!(matches!(
            ActiveSetSolver::new(1).solve(&p),
            Err(ActiveSetFailure::IterationLimit { iterations: 1 })
        ));
        assert!(ActiveSetSolver::new(2).solve(&p).is_ok());
        p.linear.pop();
        assert!(matches!(
            ActiveSetSolver::default().solve(&p),
            Err(ActiveSetFailure::InvalidProblem(_))
        ));
    }

    #[test]
    fn the_warm_start_reuses_the_active_set_and_drops_what_no_longer_binds() {
        let mut p = base();
        p.upper = vec![0.0, 0.0];
        let mut solver = ActiveSetSolver::default();
        let cold = solver.solve(&p).expect("solved");
        assert_eq!((cold.iterations, cold.active, cold.warm_started), (2, 2, 0));
        let warm = solver.solve(&p).expect("solved");
        assert_eq!((warm.iterations, warm.active, warm.warm_started), (0, 2, 2));
        // One bound moves out of the way: the warm start drops it (one iteration).
        p.upper[0] = 3.0;
        let moved = solver.solve(&p).expect("solved");
        assert_eq!((moved.iterations, moved.active), (1, 1), "{moved:?}");
        assert!(close(solver.point()[0], 1.0) && close(solver.point()[1], 0.0));
        solver.forget();
        assert_eq!(solver.solve(&p).expect("solved").warm_started, 0);
    }

    #[test]
    fn constraint_numbering_round_trips() {
        let (dim, hard) = (4, 3);
        for index in 0..2 * (dim + 1 + hard + 5) {
            let c = Constraint::of_index(index, dim, hard);
            if index == 2 * dim {
                // The slack's row has no upper side.
                assert_eq!(c, Constraint::Slack);
                continue;
            }
            assert_eq!(c.index(dim, hard), index, "{c:?}");
        }
    }
}
