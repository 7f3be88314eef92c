//! What PSO and QPSO share: their budget, the objective they minimise, the particles' storage,
//! the loop they both run ([`Swarm`], which leaves only the move from one generation to the next
//! to a [`SwarmRule`]), and an opt-in, read-only observer of the generations ([`SwarmObserver`],
//! recorded by [`SwarmTrace`]) for teaching and inspection.
//!
//! The objective of a decision `x = ΔW` inside the box is
//! `xᵀ·H·x + L·x + c + ρ·ε(x)² + μ·Σ max(0, hard-row violation)²`, where `ε(x)` is the smallest
//! slack satisfying the soft rows. Before a solve, rows that no point of the box can violate are
//! set aside (an exact test by interval arithmetic), so a step whose predicted `θ` stays well
//! inside its bounds costs no more to evaluate than an unconstrained one.
//!
//! Particles are stored coordinate by coordinate (`x[d·N + i]` is coordinate `d` of particle
//! `i`) and every update runs as a loop over the particles of one coordinate: a generation is
//! then a handful of long, branch-free loops that the compiler vectorises, with the same bits as
//! their scalar form.

use serde::{Deserialize, Serialize};

use crate::cost::{LinearRows, QpProblem, Range, check_range};
use crate::error::CoreError;

use super::rng::{SwarmDraws, SwarmGenerator};
use super::{Solution, Solver};

/// Most particles or iterations a swarm accepts (a guard against freezing a browser tab).
pub const MAX_SWARM_SIZE: usize = 10_000;

/// The budget of a swarm (Table 1: `N = 50` particles, 50 iterations).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SwarmSettings {
    /// Number of particles `N`.
    pub particles: usize,
    /// Number of generations after the initial one.
    pub iterations: usize,
    /// Start one particle at the previous step's `ΔW` (clamped to the new box). Off by default,
    /// as in the paper.
    pub warm_start: bool,
    /// Weight `μ` of the squared violation of the hard rows (control bounds beyond the first
    /// step), per (rad/s)².
    pub penalty: f64,
    /// The random numbers drawn: `lanes` (the default) or `stream` (configuration versions 1
    /// and 2, which an upgraded configuration names).
    pub generator: SwarmGenerator,
}

impl Default for SwarmSettings {
    fn default() -> Self {
        Self {
            particles: 50,
            iterations: 50,
            warm_start: false,
            penalty: 1e6,
            generator: SwarmGenerator::Lanes,
        }
    }
}

/// The range of a swarm's particles and of its iterations per step (whole numbers).
#[allow(clippy::cast_precision_loss)]
pub const SWARM_SIZE: Range = Range::new(1.0, MAX_SWARM_SIZE as f64);

impl SwarmSettings {
    /// Checks `1 ≤ N ≤ 10000`, `1 ≤ iterations ≤ 10000`, `N·iterations ≤ 10⁶` and `μ > 0`.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the setting.
    pub fn validate(&self) -> Result<(), CoreError> {
        #[allow(clippy::cast_precision_loss)]
        let (n, it) = (self.particles as f64, self.iterations as f64);
        SWARM_SIZE.check("particles", n)?;
        SWARM_SIZE.check("iterations", it)?;
        if n * it > 1e6 {
            return Err(CoreError::invalid(
                "particles",
                n,
                "particles × iterations must not exceed 1e6 per step",
            ));
        }
        check_range("penalty", self.penalty, 1e-9, 1e15)
    }
}

/// What a swarm minimises: a cost over a box, evaluated for a whole swarm at once.
pub trait SwarmObjective {
    /// Dimension of the search space.
    fn dim(&self) -> usize;
    /// Lower corner of the box.
    fn lower(&self) -> &[f64];
    /// Upper corner of the box.
    fn upper(&self) -> &[f64];
    /// `cost[i]` of the particle whose coordinates are `x[d·N + i]`, `N = cost.len()`.
    fn evaluate(&mut self, x: &[f64], cost: &mut [f64]);
}

/// The best point a swarm found and its cost under the swarm's objective.
#[derive(Clone, Debug, PartialEq)]
pub struct SwarmResult {
    /// The global best position.
    pub position: Vec<f64>,
    /// Its objective value.
    pub cost: f64,
    /// Generations run.
    pub iterations: usize,
    /// Objective evaluations (particles × (generations + 1)).
    pub evaluations: usize,
}

/// `x` clamped to `[lo, hi]` by two comparisons, which compile to one `max` and one `min`
/// instruction: the same as `f64::clamp` for the finite values particles hold, without its NaN
/// handling and ordering assertion.
#[inline(always)]
pub(crate) fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    let x = if x < lo { lo } else { x };
    if x > hi { hi } else { x }
}

/// `a` where `mask` is all ones, `b` where it is zero: the bits of one of them, chosen by bit
/// operations rather than a branch (which the compiler would otherwise form, moving each side's
/// computation under it, and then not vectorise the lanes).
#[inline(always)]
pub(crate) fn pick(mask: u64, a: f64, b: f64) -> f64 {
    f64::from_bits((a.to_bits() & mask) | (b.to_bits() & !mask))
}

/// Linear rows `|a·x − mid| ≤ half`, every one two-sided and finite.
#[derive(Clone, Debug, Default)]
struct RowBlock {
    /// `a_r`, row-major.
    coefficients: Vec<f64>,
    mid: Vec<f64>,
    half: Vec<f64>,
}

impl RowBlock {
    fn len(&self) -> usize {
        self.mid.len()
    }

    /// Keeps the rows of `rows` that some point of the box `[lower, upper]` violates. A
    /// one-sided row gets a far side one below its least value on the box, which no point of the
    /// box reaches.
    fn prepare(&mut self, rows: &LinearRows, lower: &[f64], upper: &[f64]) {
        let n = lower.len();
        self.coefficients.clear();
        self.mid.clear();
        self.half.clear();
        for r in 0..rows.len() {
            let a = &rows.coefficients[r * n..(r + 1) * n];
            let (mut lo, mut hi) = (0.0, 0.0);
            for i in 0..n {
                let (p, q) = (a[i] * lower[i], a[i] * upper[i]);
                lo += p.min(q);
                hi += p.max(q);
            }
            if lo < rows.lower[r] || hi > rows.upper[r] {
                let below = if rows.lower[r].is_finite() {
                    rows.lower[r]
                } else {
                    lo - 1.0
                };
                let above = if rows.upper[r].is_finite() {
                    rows.upper[r]
                } else {
                    hi + 1.0
                };
                self.coefficients.extend_from_slice(a);
                self.mid.push(0.5 * (below + above));
                self.half.push(0.5 * (above - below));
            }
        }
    }

    /// Of rows whose coefficient vectors are positive multiples of one direction `u` (the
    /// predicted θ of every step, with `Md = 1`), keeps only those whose upper or lower
    /// violation is the largest somewhere on the box: with `t = u·x`, each side is a line in `t`
    /// and the rows that never reach the upper envelope of the lines over the box's range of
    /// `t` never decide `max_r violation_r`. Only for the soft rows, whose violations enter as a
    /// maximum.
    fn prune_to_envelope(&mut self, lower: &[f64], upper: &[f64]) {
        let n = lower.len();
        let k = self.len();
        if k < 2 || n == 0 {
            return;
        }
        // Direction and scale of each row: a = scale·u with u's first non-zero entry ±1.
        let mut scale = vec![0.0; k];
        let mut direction = vec![0.0; k * n];
        for r in 0..k {
            let a = &self.coefficients[r * n..(r + 1) * n];
            let first = a.iter().copied().find(|v| *v != 0.0).unwrap_or(0.0).abs();
            scale[r] = first;
            for d in 0..n {
                direction[r * n + d] = if first > 0.0 { a[d] / first } else { a[d] };
            }
        }
        let mut keep = vec![true; k];
        let mut grouped = vec![false; k];
        for r in 0..k {
            if grouped[r] || scale[r] == 0.0 {
                continue;
            }
            let u = &direction[r * n..(r + 1) * n];
            let group: Vec<usize> = (r..k)
                .filter(|&q| !grouped[q] && scale[q] > 0.0 && direction[q * n..(q + 1) * n] == *u)
                .collect();
            for &q in &group {
                grouped[q] = true;
            }
            if group.len() < 2 {
                continue;
            }
            let (mut t_lo, mut t_hi) = (0.0, 0.0);
            for d in 0..n {
                let (p, q) = (u[d] * lower[d], u[d] * upper[d]);
                t_lo += p.min(q);
                t_hi += p.max(q);
            }
            let tolerance = 1e-12 * (1.0 + f64::abs(t_lo) + f64::abs(t_hi));
            if t_hi - t_lo <= tolerance {
                continue; // the box is flat along u: nothing to choose between
            }
            // Upper side: s·t − (mid + half); lower side: (mid − half) − s·t.
            let upper_line = |q: usize| (scale[q], -(self.mid[q] + self.half[q]));
            let lower_line = |q: usize| (-scale[q], self.mid[q] - self.half[q]);
            let on_envelope = |line: &dyn Fn(usize) -> (f64, f64), q: usize| {
                let (mq, bq) = line(q);
                let (mut from, mut to) = (t_lo, t_hi);
                for &j in &group {
                    if j == q {
                        continue;
                    }
                    let (mj, bj) = line(j);
                    let (dm, db) = (mq - mj, bj - bq);
                    if dm > 0.0 {
                        from = from.max(db / dm);
                    } else if dm < 0.0 {
                        to = to.min(db / dm);
                    } else if db > 0.0 || (db == 0.0 && j < q) {
                        return false; // parallel and below, or a duplicate of an earlier row
                    }
                }
                // A line on top over an interval; one that only touches the envelope at a point
                // shares that value with a neighbour, which is kept.
                from < to - tolerance
            };
            for &q in &group {
                keep[q] = on_envelope(&upper_line, q) || on_envelope(&lower_line, q);
            }
        }
        let mut slot = 0;
        for r in 0..k {
            if keep[r] {
                for d in 0..n {
                    self.coefficients[slot * n + d] = self.coefficients[r * n + d];
                }
                self.mid[slot] = self.mid[r];
                self.half[slot] = self.half[r];
                slot += 1;
            }
        }
        self.coefficients.truncate(slot * n);
        self.mid.truncate(slot);
        self.half.truncate(slot);
    }
}

/// The objective of one solve, with the rows that can matter inside the box.
#[derive(Clone, Debug, Default)]
pub struct Objective {
    dim: usize,
    hessian: Vec<f64>,
    linear: Vec<f64>,
    constant: f64,
    slack_weight: f64,
    penalty: f64,
    lower: Vec<f64>,
    upper: Vec<f64>,
    soft: RowBlock,
    hard: RowBlock,
    /// Per-particle scratch: a row's value, then the worst violation.
    row_value: Vec<f64>,
    worst: Vec<f64>,
}

impl Objective {
    /// Copies `problem` in, keeping only the rows some point of the box can violate.
    pub fn prepare(&mut self, problem: &QpProblem, penalty: f64) {
        self.dim = problem.dim;
        self.hessian.clone_from(&problem.hessian);
        self.linear.clone_from(&problem.linear);
        self.constant = problem.constant;
        self.slack_weight = problem.slack_weight;
        self.penalty = penalty;
        self.lower.clone_from(&problem.lower);
        self.upper.clone_from(&problem.upper);
        self.soft
            .prepare(&problem.soft, &problem.lower, &problem.upper);
        self.soft.prune_to_envelope(&problem.lower, &problem.upper);
        self.hard
            .prepare(&problem.hard, &problem.lower, &problem.upper);
    }

    /// Rows kept (soft, hard).
    #[must_use]
    pub fn active_rows(&self) -> (usize, usize) {
        (self.soft.len(), self.hard.len())
    }
}

impl SwarmObjective for Objective {
    fn dim(&self) -> usize {
        self.dim
    }

    fn lower(&self) -> &[f64] {
        &self.lower
    }

    fn upper(&self) -> &[f64] {
        &self.upper
    }

    fn evaluate(&mut self, x: &[f64], cost: &mut [f64]) {
        let (n, count) = (self.dim, cost.len());
        let x = &x[..n * count];
        // xᵀ·H·x + L·x, as Σ_j x_j·(L_j + Σ_k H_jk·x_k).
        self.row_value.resize(count, 0.0);
        if n == 2 {
            // Md = 1 (Table 1): one pass over the particles, the same operations in the same
            // order as the general passes, so the same bits.
            let (x0, x1) = x.split_at(count);
            let [h00, h01, h10, h11] = [
                self.hessian[0],
                self.hessian[1],
                self.hessian[2],
                self.hessian[3],
            ];
            let (l0, l1, constant) = (self.linear[0], self.linear[1], self.constant);
            for ((c, &p), &q) in cost.iter_mut().zip(x0).zip(x1) {
                let first = l0 + h00 * p + h01 * q;
                let second = l1 + h10 * p + h11 * q;
                *c = constant + p * first + q * second;
            }
        } else {
            cost.fill(self.constant);
            for j in 0..n {
                self.row_value.fill(self.linear[j]);
                for k in 0..n {
                    let h = self.hessian[j * n + k];
                    for (acc, &xk) in self
                        .row_value
                        .iter_mut()
                        .zip(&x[k * count..(k + 1) * count])
                    {
                        *acc += h * xk;
                    }
                }
                for ((c, &acc), &xj) in cost
                    .iter_mut()
                    .zip(&self.row_value)
                    .zip(&x[j * count..(j + 1) * count])
                {
                    *c += xj * acc;
                }
            }
        }
        // ρ·ε², ε the worst soft-row violation (0 if none).
        if self.soft.len() > 0 {
            self.worst.clear();
            self.worst.resize(count, 0.0);
            if n == 2 {
                // Md = 1 (Table 1): each row's value fused into its violation, one pass over
                // the particles per row. `0.0 + a₀x₀ + a₁x₁` is `row_values`' sum, bit for bit.
                let (x0, x1) = x.split_at(count);
                for r in 0..self.soft.len() {
                    let (a0, a1) = (
                        self.soft.coefficients[2 * r],
                        self.soft.coefficients[2 * r + 1],
                    );
                    let (mid, half) = (self.soft.mid[r], self.soft.half[r]);
                    for ((w, &p), &q) in self.worst.iter_mut().zip(x0).zip(x1) {
                        let v = 0.0 + a0 * p + a1 * q;
                        let violation = (v - mid).abs() - half;
                        *w = if violation > *w { violation } else { *w };
                    }
                }
            }
            for r in (0..self.soft.len()).filter(|_| n != 2) {
                row_values(&self.soft, r, n, x, &mut self.row_value);
                let (mid, half) = (self.soft.mid[r], self.soft.half[r]);
                for (w, &v) in self.worst.iter_mut().zip(&self.row_value) {
                    let violation = (v - mid).abs() - half;
                    *w = if violation > *w { violation } else { *w };
                }
            }
            for (c, &w) in cost.iter_mut().zip(&self.worst) {
                *c += self.slack_weight * w * w;
            }
        }
        // μ·Σ violation² of the hard rows.
        if self.hard.len() > 0 {
            for r in 0..self.hard.len() {
                row_values(&self.hard, r, n, x, &mut self.row_value);
                let (mid, half) = (self.hard.mid[r], self.hard.half[r]);
                for (c, &v) in cost.iter_mut().zip(&self.row_value) {
                    let violation = (v - mid).abs() - half;
                    let violation = if violation > 0.0 { violation } else { 0.0 };
                    *c += self.penalty * violation * violation;
                }
            }
        }
    }
}

/// `out[i] = a_r·x_i` for every particle.
fn row_values(rows: &RowBlock, r: usize, n: usize, x: &[f64], out: &mut [f64]) {
    let count = out.len();
    out.fill(0.0);
    for d in 0..n {
        let a = rows.coefficients[r * n + d];
        for (o, &xd) in out.iter_mut().zip(&x[d * count..(d + 1) * count]) {
            *o += a * xd;
        }
    }
}

/// The particles of a swarm, coordinate by coordinate (`position[d·N + i]`), reused between
/// solves.
#[derive(Clone, Debug, Default)]
pub struct Particles {
    /// Number of particles `N`.
    pub count: usize,
    /// Current positions.
    pub position: Vec<f64>,
    /// Costs of the current positions.
    pub cost: Vec<f64>,
    /// Personal best positions `P_i`.
    pub best: Vec<f64>,
    /// Costs of the personal bests.
    pub best_cost: Vec<f64>,
    /// Index of the particle holding the global best `P_g`.
    pub leader: usize,
    /// Scratch: which particles improved in the last generation, as bit masks.
    improved: Vec<u64>,
}

impl Particles {
    /// Scatters `count` particles uniformly over the box (particle by particle, coordinate by
    /// coordinate), particle 0 at `warm_start` if given, and evaluates them.
    pub fn initialize<O: SwarmObjective + ?Sized>(
        &mut self,
        objective: &mut O,
        count: usize,
        warm_start: Option<&[f64]>,
        rng: &mut SwarmDraws,
    ) {
        let n = objective.dim();
        self.count = count;
        self.position.clear();
        self.position.resize(n * count, 0.0);
        for i in 0..count {
            for d in 0..n {
                self.position[d * count + i] =
                    rng.between(objective.lower()[d], objective.upper()[d]);
            }
        }
        if let Some(start) = warm_start.filter(|s| s.len() == n) {
            for d in 0..n {
                self.position[d * count] =
                    clamp(start[d], objective.lower()[d], objective.upper()[d]);
            }
        }
        self.cost.clear();
        self.cost.resize(count, 0.0);
        objective.evaluate(&self.position, &mut self.cost);
        self.best.clone_from(&self.position);
        self.best_cost.clone_from(&self.cost);
        self.elect_leader();
    }

    /// Coordinate `d` of the global best.
    #[must_use]
    pub fn leader_coordinate(&self, d: usize) -> f64 {
        self.best[d * self.count + self.leader]
    }

    /// Replaces each personal best by the current position where that costs less. Branch-free:
    /// whether a random particle improves is a coin flip the processor cannot predict.
    pub fn keep_better(&mut self) {
        let count = self.count;
        if self.best.len() == 2 * count {
            // Md = 1 (Table 1): the costs and both coordinates in one pass.
            let (b0, b1) = self.best.split_at_mut(count);
            let (x0, x1) = self.position[..2 * count].split_at(count);
            let kept = self.best_cost.iter_mut().zip(&self.cost);
            for (((bc, &c), (b0, b1)), (&x0, &x1)) in kept
                .zip(b0.iter_mut().zip(b1.iter_mut()))
                .zip(x0.iter().zip(x1))
            {
                let mask = 0u64.wrapping_sub(u64::from(c < *bc));
                *bc = pick(mask, c, *bc);
                *b0 = pick(mask, x0, *b0);
                *b1 = pick(mask, x1, *b1);
            }
            return;
        }
        // All-ones where the new position is better; selecting by mask keeps it branch-free.
        self.improved.clear();
        self.improved.extend(
            self.cost
                .iter()
                .zip(&self.best_cost)
                .map(|(&c, &bc)| 0u64.wrapping_sub(u64::from(c < bc))),
        );
        for (d, best) in self.best.chunks_exact_mut(count).enumerate() {
            let position = &self.position[d * count..(d + 1) * count];
            for ((b, &x), &mask) in best.iter_mut().zip(position).zip(&self.improved) {
                *b = pick(mask, x, *b);
            }
        }
        for ((bc, &c), &mask) in self
            .best_cost
            .iter_mut()
            .zip(&self.cost)
            .zip(&self.improved)
        {
            *bc = pick(mask, c, *bc);
        }
    }

    /// Makes the particle with the lowest personal-best cost the leader (the first on ties).
    /// The swarms call it once per generation (synchronous update, the textbook form of both).
    ///
    /// Without a branch per particle (which particle leads is a coin flip the processor cannot
    /// predict): the least cost in four interleaved running minima, then the first particle
    /// holding it. The same particle as a scan keeping the first strictly lower cost: a NaN
    /// never becomes the leader, and a NaN first particle stays it.
    pub fn elect_leader(&mut self) {
        let costs = &self.best_cost;
        let Some(&first) = costs.first() else {
            self.leader = 0;
            return;
        };
        let chunks = costs.chunks_exact(4);
        let tail = chunks.remainder();
        let partial = running_minima(first, chunks);
        let mut least = lower(lower(partial[0], partial[1]), lower(partial[2], partial[3]));
        for &c in tail {
            least = lower(least, c);
        }
        self.leader = first_holding(costs, least);
    }

    /// The global best after `iterations` generations of a `dim`-dimensional search.
    #[must_use]
    pub fn result(&self, dim: usize, iterations: usize) -> SwarmResult {
        SwarmResult {
            position: (0..dim).map(|d| self.leader_coordinate(d)).collect(),
            cost: self.best_cost[self.leader],
            iterations,
            evaluations: self.count * (iterations + 1),
        }
    }
}

/// `c` if `c < m`, else `m`: the running minimum that keeps the first of equal costs and never
/// takes a NaN.
#[inline(always)]
fn lower(m: f64, c: f64) -> f64 {
    if c < m { c } else { m }
}

/// Four interleaved running minima by [`lower`] over `chunks`, each from `first`.
#[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
#[inline(always)]
fn running_minima(first: f64, chunks: core::slice::ChunksExact<'_, f64>) -> [f64; 4] {
    let mut partial = [first; 4];
    for chunk in chunks {
        for (m, &c) in partial.iter_mut().zip(chunk) {
            *m = lower(*m, c);
        }
    }
    partial
}

/// [`running_minima`] in WebAssembly: the same minima as two `f64x2.pmin` lanes (`pmin(m, c)` is
/// `c < m ? c : m`, [`lower`] exactly). Written out because the compiler leaves the four lanes
/// scalar there, as compare-and-`f64.select`s, which V8 on x86-64 most likely compiles to
/// branches (it has no floating-point conditional move), unpredictable while the swarm's costs
/// fall: the election took 14 % of a PSO run's samples in Chromium against 8 % natively, where
/// the same code is `minpd`, and this cut the whole run by 8 %.
#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
#[inline(always)]
fn running_minima(first: f64, chunks: core::slice::ChunksExact<'_, f64>) -> [f64; 4] {
    use core::arch::wasm32::{f64x2, f64x2_extract_lane, f64x2_pmin, f64x2_splat};
    let (mut low, mut high) = (f64x2_splat(first), f64x2_splat(first));
    for chunk in chunks {
        low = f64x2_pmin(low, f64x2(chunk[0], chunk[1]));
        high = f64x2_pmin(high, f64x2(chunk[2], chunk[3]));
    }
    [
        f64x2_extract_lane::<0>(low),
        f64x2_extract_lane::<1>(low),
        f64x2_extract_lane::<0>(high),
        f64x2_extract_lane::<1>(high),
    ]
}

/// The first index whose value equals `least` (0 if none: `least` is NaN), four at a time.
#[inline]
fn first_holding(values: &[f64], least: f64) -> usize {
    let chunks = values.chunks_exact(4);
    let tail = chunks.remainder();
    for (q, chunk) in chunks.enumerate() {
        let hit = chunk.iter().fold(false, |any, &c| any | (c == least));
        if hit {
            return 4 * q + chunk.iter().position(|&c| c == least).unwrap_or(0);
        }
    }
    let start = values.len() - tail.len();
    tail.iter()
        .position(|&c| c == least)
        .map_or(0, |i| start + i)
}

/// The mean of `values` (eq 26's `mbest` along one coordinate, `inv_count = 1/N`), in four
/// interleaved partial sums: a fixed order, so the same bits everywhere.
#[inline(always)]
pub(crate) fn mean_of(values: &[f64], inv_count: f64) -> f64 {
    let mut partial = [0.0f64; 4];
    for (i, &b) in values.iter().enumerate() {
        partial[i % 4] += b;
    }
    ((partial[0] + partial[1]) + (partial[2] + partial[3])) * inv_count
}

/// Watches a swarm minimise, generation by generation, without changing it: the swarms call it
/// with shared references only, so a solve gives the same bits watched or not. `()` watches
/// nothing; the solvers' plain `minimize` passes it, and the calls compile away.
pub trait SwarmObserver {
    /// A solve begins: `count` particles in the box `[lower, upper]`.
    fn begin(&mut self, lower: &[f64], upper: &[f64], count: usize) {
        let _ = (lower, upper, count);
    }

    /// Generation `t` (0: the initial scatter) is evaluated and the personal and global bests
    /// updated. `eta` is QPSO's contraction–expansion coefficient for the move from this
    /// generation to the next (`None` for PSO and after the last generation).
    fn generation(&mut self, t: usize, particles: &Particles, eta: Option<f64>) {
        let _ = (t, particles, eta);
    }
}

impl SwarmObserver for () {}

/// A record of one solve's generations (the [`SwarmObserver`] for a live view of the swarm):
/// per generation, every particle's position, the global best and its cost, `mbest` and `η`.
/// Empty (no particles) until a swarm has run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SwarmTrace {
    /// Dimension of the search space (`2·Md`: the increments `ΔW`).
    pub dim: usize,
    /// Particles `N`.
    pub particles: usize,
    /// Lower corner of the box.
    pub lower: Vec<f64>,
    /// Upper corner of the box.
    pub upper: Vec<f64>,
    /// Positions, coordinate by coordinate as the swarm stores them: coordinate `d` of particle
    /// `i` at generation `g` is `positions[(g·dim + d)·N + i]`.
    pub positions: Vec<f64>,
    /// The global best `P_g` after each generation: `leader[g·dim + d]`.
    pub leader: Vec<f64>,
    /// Its cost under the swarm's objective, per generation.
    pub leader_cost: Vec<f64>,
    /// `mbest`, the mean of the personal bests (eq 26), after each generation:
    /// `mean_best[g·dim + d]` (the value QPSO's next move uses).
    pub mean_best: Vec<f64>,
    /// QPSO's `η` for the move from each generation to the next; NaN for PSO and the last.
    pub eta: Vec<f64>,
}

impl SwarmTrace {
    /// Generations recorded (the initial scatter and every iteration: `iterations + 1`).
    #[must_use]
    pub fn generations(&self) -> usize {
        self.leader_cost.len()
    }

    /// Coordinate `d` of every particle at generation `g`.
    #[must_use]
    pub fn coordinate(&self, g: usize, d: usize) -> &[f64] {
        let start = (g * self.dim + d) * self.particles;
        &self.positions[start..start + self.particles]
    }
}

impl SwarmObserver for SwarmTrace {
    fn begin(&mut self, lower: &[f64], upper: &[f64], count: usize) {
        *self = Self {
            dim: lower.len(),
            particles: count,
            lower: lower.to_vec(),
            upper: upper.to_vec(),
            ..Self::default()
        };
    }

    fn generation(&mut self, _t: usize, particles: &Particles, eta: Option<f64>) {
        let count = particles.count;
        #[allow(clippy::cast_precision_loss)]
        let inv_count = 1.0 / count as f64;
        self.positions
            .extend_from_slice(&particles.position[..self.dim * count]);
        for d in 0..self.dim {
            self.leader.push(particles.leader_coordinate(d));
            self.mean_best.push(mean_of(
                &particles.best[d * count..(d + 1) * count],
                inv_count,
            ));
        }
        self.leader_cost.push(particles.best_cost[particles.leader]);
        self.eta.push(eta.unwrap_or(f64::NAN));
    }
}

impl SwarmResult {
    /// The result as the [`Solution`] of a QP step, its cost measured on the full problem.
    #[must_use]
    pub fn into_solution(self, problem: &QpProblem) -> Solution {
        let slack = problem.minimal_slack(&self.position);
        Solution {
            cost: problem.cost(&self.position),
            increments: self.position,
            slack,
            iterations: u32::try_from(self.iterations).unwrap_or(u32::MAX),
            evaluations: u32::try_from(self.evaluations).unwrap_or(u32::MAX),
            fallback: false,
        }
    }
}

/// The rule that tells one swarm from another: how the particles move from one generation to
/// the next ([`PsoRule`](super::pso::PsoRule): velocities; [`QpsoRule`](super::qpso::QpsoRule):
/// `mbest` and the attractor, eqs 26–28). The rule holds only its scratch; [`Swarm`] holds its
/// settings, passes them in, and runs everything else, the same for both.
pub trait SwarmRule: Default {
    /// The solver's short name ([`Solver::name`]).
    const NAME: &'static str;
    /// The settings: the budget and the rule's own coefficients.
    type Settings: Copy;

    /// The budget in `settings`: particles, iterations, warm start, penalty.
    fn budget(settings: &Self::Settings) -> SwarmSettings;

    /// The coefficient shown to the observer for the move from generation `t` to `t + 1`
    /// (QPSO's `η`); `None` by default.
    fn eta(settings: &Self::Settings, t: usize) -> Option<f64> {
        let _ = (settings, t);
        None
    }

    /// Once per solve, after the initial scatter is evaluated and its leader elected: the rule's
    /// own start, drawing from `rng` (PSO's initial velocities). Nothing by default.
    fn begin<O: SwarmObjective + ?Sized>(
        &mut self,
        settings: &Self::Settings,
        objective: &O,
        particles: &Particles,
        rng: &mut SwarmDraws,
    ) {
        let _ = (settings, objective, particles, rng);
    }

    /// Moves every position from generation `t` to `t + 1` inside the objective's box, drawing
    /// from `rng`; the swarm then evaluates them and updates the personal and global bests.
    fn advance<O: SwarmObjective + ?Sized>(
        &mut self,
        settings: &Self::Settings,
        t: usize,
        objective: &O,
        particles: &mut Particles,
        rng: &mut SwarmDraws,
    );
}

/// A swarm that moves by the rule `R` over the box of the step's problem: the loop both swarms
/// run (scatter and evaluate, then per generation move, evaluate, keep the personal bests and
/// elect the leader, the observer watching each generation). [`PsoSolver`](super::PsoSolver)
/// and [`QpsoSolver`](super::QpsoSolver) are its two instances.
#[derive(Clone, Debug)]
pub struct Swarm<R: SwarmRule> {
    settings: R::Settings,
    rule: R,
    rng: SwarmDraws,
    objective: Objective,
    particles: Particles,
}

impl<R: SwarmRule> Swarm<R> {
    /// A solver with `settings`, its random stream started from `seed`.
    #[must_use]
    pub fn new(settings: R::Settings, seed: u64) -> Self {
        Self {
            settings,
            rule: R::default(),
            rng: SwarmDraws::new(R::budget(&settings).generator, seed),
            objective: Objective::default(),
            particles: Particles::default(),
        }
    }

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
        objective.prepare(problem, R::budget(&self.settings).penalty);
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
        let settings = self.settings;
        let swarm = R::budget(&settings);
        let (n, count) = (objective.dim(), swarm.particles);
        let warm = if swarm.warm_start { warm_start } else { None };
        let p = &mut self.particles;
        p.initialize(objective, count, warm, &mut self.rng);
        observer.begin(objective.lower(), objective.upper(), count);
        observer.generation(0, p, R::eta(&settings, 0));
        // A local copy keeps the generator's state in registers.
        let mut rng = self.rng.clone();
        self.rule.begin(&settings, objective, p, &mut rng);
        for t in 0..swarm.iterations {
            self.rule.advance(&settings, t, objective, p, &mut rng);
            objective.evaluate(&p.position, &mut p.cost);
            p.keep_better();
            p.elect_leader();
            let next = if t + 1 < swarm.iterations {
                R::eta(&settings, t + 1)
            } else {
                None
            };
            observer.generation(t + 1, p, next);
        }
        self.rng = rng;
        p.result(n, swarm.iterations)
    }
}

impl<R: SwarmRule> Solver for Swarm<R> {
    fn name(&self) -> &'static str {
        R::NAME
    }

    fn solve(
        &mut self,
        problem: &QpProblem,
        warm_start: Option<&[f64]>,
    ) -> Result<Solution, CoreError> {
        self.solve_observed(problem, warm_start, &mut ())
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;

    fn problem_with_rows() -> QpProblem {
        let mut problem = QpProblem {
            dim: 2,
            hessian: vec![2.0, 0.5, 0.5, 1.0],
            linear: vec![0.3, -0.1],
            constant: 0.7,
            slack_weight: 10.0,
            lower: vec![-1.0, -1.0],
            upper: vec![1.0, 1.0],
            ..QpProblem::default()
        };
        // x + y ≤ 3 never binds on the unit box; x − y ≤ 1 does.
        problem.soft = LinearRows {
            coefficients: vec![1.0, 1.0, 1.0, -1.0],
            lower: vec![f64::NEG_INFINITY; 2],
            upper: vec![3.0, 1.0],
        };
        // −0.5 ≤ y binds, as a penalised hard row.
        problem.hard = LinearRows {
            coefficients: vec![0.0, 1.0],
            lower: vec![-0.5],
            upper: vec![f64::INFINITY],
        };
        problem
    }

    #[test]
    fn batch_evaluation_equals_the_problem_cost() {
        let problem = problem_with_rows();
        let mut objective = Objective::default();
        objective.prepare(&problem, 1e6);
        assert_eq!(objective.active_rows(), (1, 1));
        let points = [
            [1.0, -1.0],
            [0.5, 0.2],
            [-1.0, 1.0],
            [1.0, 1.0],
            [0.9, -0.3],
            [0.0, -0.8],
        ];
        let count = points.len();
        let mut x = vec![0.0; 2 * count];
        for (i, p) in points.iter().enumerate() {
            x[i] = p[0];
            x[count + i] = p[1];
        }
        let mut cost = vec![0.0; count];
        objective.evaluate(&x, &mut cost);
        for (p, c) in points.iter().zip(&cost) {
            let hard = problem.hard.squared_violation(p);
            let expect = problem.cost(p) + 1e6 * hard;
            assert!(
                (c - expect).abs() <= 1e-12 * expect.abs().max(1.0),
                "at {p:?}: {c} vs {expect}"
            );
        }
    }

    #[test]
    fn parallel_rows_off_the_envelope_are_set_aside_without_changing_the_cost() {
        // Twenty rows t_j = j·x₀ ≤ 1 + 0.9·j/20 (the shape of the predicted-θ rows), on a box
        // where several can bind: only the envelope's rows stay, and the cost is unchanged.
        let mut problem = QpProblem {
            dim: 2,
            hessian: vec![1.0, 0.0, 0.0, 1.0],
            linear: vec![-3.0, 0.5],
            slack_weight: 100.0,
            lower: vec![-0.5, -0.5],
            upper: vec![0.5, 0.5],
            ..QpProblem::default()
        };
        for j in 1..=20 {
            let j = f64::from(j);
            problem.soft.coefficients.extend([0.05 * j, 0.0]);
            problem.soft.lower.push(-0.2);
            problem.soft.upper.push(0.2 + 0.004 * j);
        }
        let mut objective = Objective::default();
        objective.prepare(&problem, 1e6);
        let (kept, _) = objective.active_rows();
        assert!(kept < 5, "kept {kept} of 20 rows");
        let count = 41;
        let mut x = vec![0.0; 2 * count];
        for i in 0..count {
            x[i] = -0.5 + f64::from(u32::try_from(i).expect("small")) * 0.025;
            x[count + i] = 0.1;
        }
        let mut cost = vec![0.0; count];
        objective.evaluate(&x, &mut cost);
        for i in 0..count {
            let expect = problem.cost(&[x[i], x[count + i]]);
            assert!(
                (cost[i] - expect).abs() <= 1e-12 * expect.abs().max(1.0),
                "at x₀ = {}: {} vs {expect}",
                x[i],
                cost[i]
            );
        }
    }

    #[test]
    fn personal_bests_keep_the_lower_cost() {
        let mut p = Particles {
            count: 2,
            position: vec![1.0, 2.0, 3.0, 4.0],
            cost: vec![5.0, 1.0],
            best: vec![0.0; 4],
            best_cost: vec![2.0, 2.0],
            leader: 0,
            improved: Vec::new(),
        };
        p.keep_better();
        assert_eq!(p.best, vec![0.0, 2.0, 0.0, 4.0]);
        assert_eq!(p.best_cost, vec![2.0, 1.0]);
        p.elect_leader();
        assert_eq!(p.leader, 1);
        assert_eq!(p.leader_coordinate(1), 4.0);
    }

    #[test]
    fn the_leader_is_the_first_strictly_lower_cost_of_a_scan() {
        // Every length from 1 to 13 (whole chunks of four and tails), with ties, signed zeros and
        // NaNs anywhere: the leader of a plain scan that keeps the first strictly lower cost.
        let values = [3.0, 1.0, f64::NAN, 1.0, -0.0, 0.0, 2.5, -1.0, -1.0, 7.0];
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut draw =
            || values[usize::try_from(crate::xorshift64(&mut state) % 10).expect("small")];
        for count in 1..=13 {
            for _ in 0..200 {
                let costs: Vec<f64> = (0..count).map(|_| draw()).collect();
                let mut scan = 0;
                for (i, &c) in costs.iter().enumerate() {
                    if c < costs[scan] {
                        scan = i;
                    }
                }
                let mut p = Particles {
                    count,
                    position: vec![0.0; count],
                    cost: costs.clone(),
                    best: vec![0.0; count],
                    best_cost: costs.clone(),
                    leader: usize::MAX,
                    improved: Vec::new(),
                };
                p.elect_leader();
                assert_eq!(p.leader, scan, "{costs:?}");
            }
        }
    }

    #[test]
    fn the_two_coordinate_pass_keeps_what_the_general_one_keeps() {
        // Md = 1's one pass against the rule itself, with ties, signed zeros and NaNs.
        let values = [3.0, 1.0, f64::NAN, 1.0, -0.0, 0.0, 2.5, -1.0, 7.0];
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut draw =
            || values[usize::try_from(crate::xorshift64(&mut state) % 9).expect("small")];
        for count in 1..=9 {
            let mut p = Particles {
                count,
                position: (0..2 * count).map(|_| draw()).collect(),
                cost: (0..count).map(|_| draw()).collect(),
                best: (0..2 * count).map(|_| draw()).collect(),
                best_cost: (0..count).map(|_| draw()).collect(),
                leader: 0,
                improved: Vec::new(),
            };
            let before = p.clone();
            p.keep_better();
            for i in 0..count {
                let better = before.cost[i] < before.best_cost[i];
                let from = if better {
                    &before.position
                } else {
                    &before.best
                };
                let cost = if better {
                    before.cost[i]
                } else {
                    before.best_cost[i]
                };
                assert_eq!(p.best_cost[i].to_bits(), cost.to_bits());
                for d in 0..2 {
                    assert_eq!(
                        p.best[d * count + i].to_bits(),
                        from[d * count + i].to_bits()
                    );
                }
            }
        }
    }

    #[test]
    fn absurd_budgets_are_refused() {
        assert!(SwarmSettings::default().validate().is_ok());
        let huge = SwarmSettings {
            particles: 1_000_000,
            ..SwarmSettings::default()
        };
        assert!(huge.validate().is_err());
        let product = SwarmSettings {
            particles: 5000,
            iterations: 5000,
            ..SwarmSettings::default()
        };
        assert!(product.validate().is_err());
        let zero = SwarmSettings {
            iterations: 0,
            ..SwarmSettings::default()
        };
        assert!(zero.validate().is_err());
    }
}
