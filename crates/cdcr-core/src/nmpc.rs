//! QPSO-NMPC: the QPSO swarm of QPSO-MPC, minimising the cost of eq 20 on the *nonlinear* PCC
//! rollout instead of the linear error model (eqs 14–19).
//!
//! The decision is the same as the linear MPC's: the control increments
//! `ΔW = [Δw(k); …; Δw(k+Md−1)]` (2·Md, rad/s) in the same box (the increment bound intersected
//! with the first step's control bound around `h(k−1)`, see [`cost`](crate::cost)). So are its
//! semantics: the increments act on the control error `w̃ = h − h_d` (eqs 17–19), and after `Md`
//! steps the last error is held, so the predicted control follows the reference's own rates.
//! From the measured joint state `Θ(k) = (s₃, s₄)` the rollout is
//!
//! - `w̃(k+j) = h(k−1) − h_d(k) + Σ_{i≤min(j, Md−1)} Δw(k+i)` and `h(k+j) = h_d(k+j) + w̃(k+j)`
//!   (at `j = 0` that is `h(k−1) + Δw(k)`, the control applied),
//! - `Θ(k+j+1) = Θ(k+j) + T·h(k+j)` (the plant's own integration of the rates),
//! - `s(k+j) = [p(Θ(k+j)), Θ(k+j)]` with `p` the tip position of the nominal geometry (eq 6),
//!
//! and the cost is eq 20 on it:
//! `F = Σ_{j=1..Mq} ‖s(k+j) − s_d(k+j)‖²_B + Σ_{j<Md} ‖Δw(k+j)‖²_C + ρ·ε²`, the `α` error wrapped
//! to `(−π, π]` and `ε` the largest violation of the state bounds over the horizon. Control bounds
//! beyond the first step (`1 ≤ j < Md`, the linear MPC's rows) enter on `h_d(k+j) + w̃(k+j)` as
//! the penalty `μ·Σ violation²`, as in the linear swarms.
//!
//! With [`NmpcConfig::reference_feedforward`] off, the rollout instead holds the actual control,
//! `h(k+j) = h(k−1) + Σ_{i≤min(j, Md−1)} Δw(k+i)`: with `Md = 1` one control over the whole
//! horizon, so where the reference's rates change within it (the cardioid's and the polyline's
//! corners) the optimum compromises. The two agree wherever `h_d` is constant over the horizon.
//!
//! Past the end of a reference the window holds its last sample, which the rollout reads as a
//! stop (the reference state halts while its last rate, and so the predicted control, carries
//! on), braking up to a horizon early.
//!
//! ## Speed
//!
//! A rollout step must cost a few nanoseconds (Table 1: 50 particles × 51 evaluations × 20 steps
//! per control step). Over a stretch of constant control, `θ/2` and `α` advance by the same angle
//! every step, so their sines and cosines follow by the angle-addition recurrence (four
//! multiplications and two additions each) from one `libm::sincos` per particle and control
//! change; the shared start `Θ(k)` costs two more per step of the controller. Following the
//! reference's rates, a step's turn is `h_d(k+j)`'s followed by `w̃`'s: the first is computed once
//! per controller step (one `sincos` per angle and horizon step, shared by every particle), the
//! second once per particle and increment, and where `h_d` changes (at every step, by rounding,
//! even on the circle; never at a set-point) one more angle addition per changed angle joins them.
//! With the half angle, `sin θ = 2·sin(θ/2)·cos(θ/2)` and `1 − cos θ = 2·sin²(θ/2)` keep full
//! relative precision, and below 0.1 rad, where dividing by `θ` would lose it, the shape functions
//! come from [`ShapeTerms::at`]'s Taylor series. `θ` itself is the path of the reference's rates,
//! `θ(k) + T·Σ θ̇_d`, computed once per controller step, plus the particle's lag `T·Σ w̃_θ` (`θ(k)`
//! and `T·Σ θ̇` when holding the actual control). The `α` error is likewise the step's
//! `wrap(α_path(k+j) − α_d(k+j))`, computed once per controller step, plus the rollout's lag
//! `T·Σ w̃_α` (its turn `α(k+j) − α(k)` when holding), brought back to `(−π, π]` by one
//! conditional `±2π` when no rollout in the box can lag by 2π over the horizon (by [`wrap_angle`]
//! otherwise). The recurrence drifts by about one rounding per step (≈ 1e-15 over a horizon);
//! every operation runs in a fixed order, so the bits are the same on every target.
//!
//! The swarm is rolled out four particles at a time: each operation of a horizon step runs across
//! them in a loop the compiler vectorises (two `f64` lanes per instruction natively, and in
//! WebAssembly's `simd128`), whose independent iterations also hide the recurrences' latency
//! that one rollout alone waits on. A lane rounds as the scalar operation does, and every choice
//! the scalar code made by a branch is made per lane to the same effect: the turns' sines and
//! cosines come from libm's own `sincos` kernel evaluated lane by lane (the same polynomials in
//! the same order, so the same bits, for every turn within π/4, the library itself beyond);
//! `g` and `h` take, per lane, the closed form or the series as the 0.1 rad test says, the
//! series computed only when some lane needs it; the padding lanes of a last, partial block are
//! computed and dropped. So each particle's cost is the one its rollout alone gives, bit for
//! bit, and [`RolloutObjective::assess`] runs the same code on one lane.

use core::f64::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

use crate::controller::{ControllerStep, TrackingController, check_finite};
use crate::cost::{Bounds, Weights, check_range, increment_box};
use crate::error::CoreError;
use crate::kinematics::{RobotGeometry, SERIES_THRESHOLD, ShapeTerms, wrap_angle};
use crate::model::{CONTROL_DIM, Horizon, STATE_DIM};
use crate::solver::swarm::{SwarmObjective, pick};
use crate::solver::{QpsoSettings, QpsoSolver, Solution, SwarmObserver};
use crate::trajectory::ReferenceWindow;

/// Everything that defines a QPSO-NMPC controller. Defaults are Table 1 and `PAPER.md`'s, the
/// same as QPSO-MPC's: `Mq = 20`, `Md = 1`, `N = 50` particles, 50 iterations; and the rollout
/// follows the reference's rates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NmpcConfig {
    /// `Mq` and `Md`.
    pub horizon: Horizon,
    /// `B`, `C`, `ρ` of eq 20.
    pub weights: Weights,
    /// Control, increment and state bounds (the same fields, and meaning, as the linear MPC's).
    pub bounds: Bounds,
    /// The swarm's budget and `η` schedule; `swarm.penalty` is the weight `μ` of violated
    /// control bounds beyond the first step.
    pub qpso: QpsoSettings,
    /// Predict the control as the reference rate plus a held error,
    /// `h(k+j) = h_d(k+j) + w̃(k+j)`, as the linear error model does (eqs 17–19); `false` holds
    /// the actual control, `h(k+j) = h(k−1) + Σ Δw`. Default `true`.
    #[serde(default = "feedforward_by_default")]
    pub reference_feedforward: bool,
}

fn feedforward_by_default() -> bool {
    true
}

impl Default for NmpcConfig {
    fn default() -> Self {
        Self {
            horizon: Horizon::default(),
            weights: Weights::default(),
            bounds: Bounds::default(),
            qpso: QpsoSettings::default(),
            reference_feedforward: feedforward_by_default(),
        }
    }
}

impl NmpcConfig {
    /// Checks every part.
    ///
    /// # Errors
    /// The first problem found, naming the parameter.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.horizon.validate().map_err(|e| e.within("horizon"))?;
        self.weights.validate().map_err(|e| e.within("weights"))?;
        self.bounds.validate().map_err(|e| e.within("bounds"))?;
        self.qpso.validate().map_err(|e| e.within("qpso"))
    }
}

/// The value of one decision `ΔW` under the rollout cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RolloutCost {
    /// `F(ΔW, ε)` of eq 20 on the nonlinear rollout, with the smallest admissible slack.
    pub cost: f64,
    /// That slack `ε`: the largest violation of a state bound over the horizon (rad for `θ`).
    pub slack: f64,
    /// Sum of squared violations of the control bounds beyond the first step, (rad/s)², and of
    /// the cable-speed bound at every free move, (cm/s)², on the rollout's own states; the
    /// swarm adds it to `cost` weighted by `μ`.
    pub control_violation: f64,
}

/// The sine and cosine of an angle.
#[derive(Clone, Copy, Debug, Default)]
struct Rotation {
    sin: f64,
    cos: f64,
}

impl Rotation {
    fn of(angle: f64) -> Self {
        let (sin, cos) = libm::sincos(angle);
        Self { sin, cos }
    }

    /// This angle plus `turn`'s, by angle addition (four multiplications, two additions).
    #[inline(always)]
    fn by(self, turn: Self) -> Self {
        Self {
            sin: self.sin * turn.cos + self.cos * turn.sin,
            cos: self.cos * turn.cos - self.sin * turn.sin,
        }
    }
}

/// A joint state of a rollout: `θ` and the sines and cosines of `θ/2` and `α` that the
/// recurrences and the tip position use.
#[derive(Clone, Copy, Debug, Default)]
struct JointAngles {
    theta: f64,
    half_theta: Rotation,
    alpha: Rotation,
}

/// How many particles a rollout carries side by side: every operation of a horizon step runs
/// over them in a loop the compiler vectorises (and whose iterations are independent, so they
/// overlap where one rollout's recurrences would wait on each other).
const LANES: usize = 4;

/// One value per particle of a block of [`LANES`].
type Lanes = [f64; LANES];

/// `b` if `a < b`, else `a`: [`f64::max`] wherever `a` is not NaN (the rollout's first
/// arguments never are), ties included (libm's `fmax` returns its first argument then too), in one
/// instruction on every target. WebAssembly has no `maxnum`, so there `f64::max` is a call to
/// libm's `fmax` per lane, which keeps the loop from vectorising; this compare-and-select is
/// `f64x2.pmax` (natively, `maxpd`).
#[inline(always)]
fn larger(a: f64, b: f64) -> f64 {
    if a < b { b } else { a }
}

/// The sines and cosines of [`LANES`] angles.
#[derive(Clone, Copy, Debug, Default)]
struct RotationLanes {
    sin: Lanes,
    cos: Lanes,
}

impl RotationLanes {
    fn splat(rotation: Rotation) -> Self {
        Self {
            sin: [rotation.sin; LANES],
            cos: [rotation.cos; LANES],
        }
    }

    /// Each angle plus `turn`'s, by [`Rotation::by`].
    #[inline(always)]
    fn turn_by(&mut self, turn: &Self) {
        for p in 0..LANES {
            let turned = Rotation {
                sin: self.sin[p],
                cos: self.cos[p],
            }
            .by(Rotation {
                sin: turn.sin[p],
                cos: turn.cos[p],
            });
            self.sin[p] = turned.sin;
            self.cos[p] = turned.cos;
        }
    }

    /// `first` followed by each of these angles, `first.by(self[p])` (the order matters for
    /// the bits: [`Rotation::by`] is not symmetric in rounding).
    #[inline(always)]
    fn after(&self, first: Rotation) -> Self {
        let mut out = Self::default();
        for p in 0..LANES {
            let turned = first.by(Rotation {
                sin: self.sin[p],
                cos: self.cos[p],
            });
            out.sin[p] = turned.sin;
            out.cos[p] = turned.cos;
        }
        out
    }
}

/// The joint states of [`LANES`] rollouts, as [`JointAngles`].
#[derive(Clone, Copy, Debug, Default)]
struct JointLanes {
    theta: Lanes,
    half_theta: RotationLanes,
    alpha: RotationLanes,
}

impl JointLanes {
    fn splat(at: &JointAngles) -> Self {
        Self {
            theta: [at.theta; LANES],
            half_theta: RotationLanes::splat(at.half_theta),
            alpha: RotationLanes::splat(at.alpha),
        }
    }
}

/// The [`StepTurn`]s of [`LANES`] rates.
#[derive(Clone, Copy, Debug, Default)]
struct TurnLanes {
    half_theta: RotationLanes,
    alpha: RotationLanes,
}

impl TurnLanes {
    /// [`StepTurn::of`] each rate, bit for bit: the same angles, through [`sincos_lanes`].
    #[inline(always)]
    fn of(rate: &[Lanes; CONTROL_DIM], period: f64) -> Self {
        let (mut half, mut alpha) = ([0.0; LANES], [0.0; LANES]);
        for p in 0..LANES {
            half[p] = 0.5 * (period * rate[0][p]);
            alpha[p] = period * rate[1][p];
        }
        Self {
            half_theta: sincos_lanes(&half),
            alpha: sincos_lanes(&alpha),
        }
    }
}

/// `libm::sincos` of each angle, bit for bit, vectorisable where every `|x|` is within `π/4`
/// (a rollout's turn over one period, `T·h` or `T·θ̇/2`, is far inside it).
///
/// There `libm::sincos` (0.2, after FreeBSD's `s_sincos.c`) evaluates its kernels `k_sin(x, 0,
/// 0)` and `k_cos(x, 0)` (or returns `(x, 1)` below `2⁻²⁷·√2`): this is the same polynomials,
/// constants and order of operations, so the same bits, with the choice made by [`pick`]
/// instead of a branch. If any lane is outside (`|x| > π/4`, or not finite), every lane calls
/// `libm::sincos`. `sincos_lanes_is_libms` checks the bits against the library's.
#[inline(always)]
fn sincos_lanes(x: &Lanes) -> RotationLanes {
    // The kernels' coefficients, from the words libm's source gives beside their decimals.
    const S1: f64 = f64::from_bits(0xbfc55555_55555549);
    const S2: f64 = f64::from_bits(0x3f811111_1110f8a6);
    const S3: f64 = f64::from_bits(0xbf2a01a0_19c161d5);
    const S4: f64 = f64::from_bits(0x3ec71de3_57b1fe7d);
    const S5: f64 = f64::from_bits(0xbe5ae5e6_8a2b9ceb);
    const S6: f64 = f64::from_bits(0x3de5d93a_5acfd57c);
    const C1: f64 = f64::from_bits(0x3fa55555_5555554c);
    const C2: f64 = f64::from_bits(0xbf56c16c_16c15177);
    const C3: f64 = f64::from_bits(0x3efa01a0_19cb1590);
    const C4: f64 = f64::from_bits(0xbe927e4f_809c52ad);
    const C5: f64 = f64::from_bits(0x3e21ee9e_bdb4b1c4);
    const C6: f64 = f64::from_bits(0xbda8fae9_be8838d4);
    // |x| ≲ π/4 and |x| < 2⁻²⁷·√2, on the high word as libm tests them.
    let high = |x: f64| ((x.to_bits() >> 32) as u32) & 0x7fff_ffff;
    let mut out = RotationLanes::default();
    if x.iter().any(|&x| high(x) > 0x3fe9_21fb) {
        for p in 0..LANES {
            (out.sin[p], out.cos[p]) = libm::sincos(x[p]);
        }
        return out;
    }
    for p in 0..LANES {
        let x = x[p];
        let y = 0.0;
        // k_sin(x, 0, 0).
        let z = x * x;
        let w = z * z;
        let r = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
        let v = z * x;
        let sin = x + v * (S1 + z * r);
        // k_cos(x, 0).
        let r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
        let hz = 0.5 * z;
        let w = 1.0 - hz;
        let cos = w + (((1.0 - w) - hz) + (z * r - x * y));
        let tiny = u64::from(high(x) < 0x3e46_a09e).wrapping_neg();
        out.sin[p] = pick(tiny, x, sin);
        out.cos[p] = pick(tiny, 1.0, cos);
    }
    out
}

/// [`RolloutCost`]s of [`LANES`] rollouts.
#[derive(Clone, Copy, Debug)]
struct LaneCosts {
    cost: Lanes,
    slack: Lanes,
    control_violation: Lanes,
}

/// The per-step rotations of a constant rate `h` over one period: `T·θ̇/2` and `T·α̇`.
#[derive(Clone, Copy, Debug, Default)]
struct StepTurn {
    half_theta: Rotation,
    alpha: Rotation,
}

impl StepTurn {
    #[inline(always)]
    fn of(rate: [f64; CONTROL_DIM], period: f64) -> Self {
        Self {
            half_theta: Rotation::of(0.5 * (period * rate[0])),
            alpha: Rotation::of(period * rate[1]),
        }
    }
}

/// The reference at one step of the horizon: `targets[j]` is the step from `k+j` to `k+j+1`.
#[derive(Clone, Copy, Debug)]
struct StepTarget {
    /// `s_d(k+j+1)`.
    state: [f64; STATE_DIM],
    /// `h_d(k+j)`, the reference rate over the step, rad/s.
    rate: [f64; CONTROL_DIM],
    /// The turn of `h_d(k+j)` over the step.
    reference_turn: StepTurn,
    /// Whether `h_d(k+j)` differs from `h_d(k+j−1)`, per component (always for `j = 0`).
    rate_changed: [bool; CONTROL_DIM],
    /// Where the reference's rates alone take `θ`: `θ(k) + T·Σ_{i≤j} θ̇_d(k+i)` (`θ(k)` when
    /// the rollout holds the actual control), rad.
    path_theta: f64,
    /// `wrap(α_path(k+j+1) − α_d(k+j+1))`, `α_path` the same path as `path_theta`'s: the `α`
    /// error of the rollout is this plus its own lag behind the path, wrapped again.
    alpha_offset: f64,
}

/// A bounded state component: index into `s`, lower and upper bound (±∞ for none).
#[derive(Clone, Copy, Debug)]
struct StateLimit {
    component: usize,
    lower: f64,
    upper: f64,
}

/// The swarm's objective for one step: the rollout cost of every particle's `ΔW`.
///
/// Built by [`NonlinearController::objective`]; evaluated through [`SwarmObjective`] (a whole
/// swarm, coordinate-major) or [`assess`](Self::assess) (one decision).
#[derive(Clone, Debug, Default)]
pub struct RolloutObjective {
    horizon: Horizon,
    period: f64,
    length: f64,
    weights: Weights,
    penalty: f64,
    control_min: [f64; CONTROL_DIM],
    control_max: [f64; CONTROL_DIM],
    /// `(r, v)`: the routing radius (cm) and the cable-speed bound (cm/s), if bounded.
    cable: Option<(f64, f64)>,
    /// Whether the rollout follows the reference's rates ([`NmpcConfig::reference_feedforward`]).
    feedforward: bool,
    /// What the increments act on: `w̃(k−1) = h(k−1) − h_d(k)` when following the reference's
    /// rates, `h(k−1)` when holding the actual control, rad/s.
    held: [f64; CONTROL_DIM],
    lower: Vec<f64>,
    upper: Vec<f64>,
    start: JointAngles,
    /// The references for `j = 0..Mq`.
    targets: Vec<StepTarget>,
    limits: Vec<StateLimit>,
    /// Whether no rollout in the box turns `α` by 2π or more away from the path over the
    /// horizon, so that one conditional `±2π` wraps every `α` error (else [`wrap_angle`] does).
    wrap_once: bool,
}

impl RolloutObjective {
    /// Sets the objective up for the step from the measured state `measured` (only its joint
    /// part `Θ(k)` is used) with the previous control `previous_control`.
    fn prepare(
        &mut self,
        config: &NmpcConfig,
        geometry: &RobotGeometry,
        period: f64,
        measured: &[f64; STATE_DIM],
        previous_control: [f64; CONTROL_DIM],
        reference: &ReferenceWindow<'_>,
    ) {
        let bounds = &config.bounds;
        let feedforward = config.reference_feedforward;
        self.horizon = config.horizon.in_moves();
        self.period = period;
        self.length = geometry.length;
        self.weights = config.weights;
        self.penalty = config.qpso.swarm.penalty;
        self.control_min = bounds.control_min;
        self.control_max = bounds.control_max;
        self.cable = bounds.cable_speed_max.map(|v| (geometry.routing_radius, v));
        self.feedforward = feedforward;
        self.held = if feedforward {
            let now = reference.at(0).control;
            [previous_control[0] - now[0], previous_control[1] - now[1]]
        } else {
            previous_control
        };
        increment_box(
            bounds,
            previous_control,
            self.horizon.control,
            &mut self.lower,
            &mut self.upper,
        );
        let (theta, alpha) = (measured[3], measured[4]);
        self.start = JointAngles {
            theta,
            half_theta: Rotation::of(0.5 * theta),
            alpha: Rotation::of(alpha),
        };
        self.targets.clear();
        let (mut path_theta, mut path_alpha) = (theta, alpha);
        let mut last_rate = [f64::NAN; CONTROL_DIM];
        for j in 0..config.horizon.prediction {
            let rate = reference.at(j).control;
            let state = reference.at(j + 1).state;
            let (reference_turn, rate_changed) = if feedforward {
                path_theta += period * rate[0];
                path_alpha += period * rate[1];
                let changed = [rate[0] != last_rate[0], rate[1] != last_rate[1]];
                last_rate = rate;
                (StepTurn::of(rate, period), changed)
            } else {
                (StepTurn::default(), [false; CONTROL_DIM])
            };
            self.targets.push(StepTarget {
                state,
                rate,
                reference_turn,
                rate_changed,
                path_theta,
                alpha_offset: wrap_angle(path_alpha - state[4]),
            });
        }
        // |w̃_α| (or |α̇|) over the box, and after Md − 1 further increments, bounds the lag of
        // α behind the path.
        let md = self.horizon.control;
        let first_rate = (self.held[1] + self.lower[1])
            .abs()
            .max((self.held[1] + self.upper[1]).abs());
        #[allow(clippy::cast_precision_loss)]
        let (later, steps) = ((md - 1) as f64, config.horizon.prediction as f64);
        let turn = steps * period * (first_rate + later * bounds.increment_max[1]);
        // The offset is within π of 0, so a turn below 2π (with room for rounding) keeps the
        // error within 3π: one ±2π brings it to (−π, π].
        self.wrap_once = turn < 6.0;
        self.limits.clear();
        for c in 0..STATE_DIM {
            let (lo, hi) = (bounds.state_min[c], bounds.state_max[c]);
            if lo.is_some() || hi.is_some() {
                self.limits.push(StateLimit {
                    component: c,
                    lower: lo.unwrap_or(f64::NEG_INFINITY),
                    upper: hi.unwrap_or(f64::INFINITY),
                });
            }
        }
    }

    /// The cost of the decision `increments` (`ΔW`, 2·Md, rad/s).
    ///
    /// # Errors
    /// [`CoreError::DimensionMismatch`] if `increments` is not 2·Md long.
    pub fn assess(&self, increments: &[f64]) -> Result<RolloutCost, CoreError> {
        let dim = self.lower.len();
        if increments.len() != dim {
            return Err(CoreError::DimensionMismatch {
                what: "control increments ΔW",
                expected: dim,
                got: increments.len(),
            });
        }
        let value = self.rollouts(increments, 1, 0);
        Ok(RolloutCost {
            cost: value.cost[0],
            slack: value.slack[0],
            control_violation: value.control_violation[0],
        })
    }

    /// The costs of the particles `first..first + LANES` (those that exist) of a swarm of
    /// `count` stored coordinate-major in `x`.
    #[inline(always)]
    fn rollouts(&self, x: &[f64], count: usize, first: usize) -> LaneCosts {
        match (self.feedforward, self.wrap_once) {
            (true, true) => self.rollouts_on_path::<true>(x, count, first),
            (true, false) => self.rollouts_on_path::<false>(x, count, first),
            (false, true) => self.rollouts_held::<true>(x, count, first),
            (false, false) => self.rollouts_held::<false>(x, count, first),
        }
    }

    /// Coordinate `c` of the particles `first..first + LANES`, 0 for those past `count`.
    #[inline(always)]
    fn coordinate(x: &[f64], count: usize, first: usize, c: usize) -> Lanes {
        let mut out = [0.0; LANES];
        let n = LANES.min(count - first);
        let start = c * count + first;
        out[..n].copy_from_slice(&x[start..start + n]);
        out
    }

    /// Adds the squared excess of the fastest cable over the bound (eq 29) at the rollouts'
    /// states `at` under the rates `h` to `violation`, (cm/s)²; nothing when within it or
    /// unbounded (adding 0 to a sum of squares, which is never −0, leaves its bits).
    #[inline(always)]
    fn add_cable_excess(&self, at: &JointLanes, h: &[Lanes; CONTROL_DIM], violation: &mut Lanes) {
        if let Some((r, v)) = self.cable {
            for p in 0..LANES {
                let along = r * h[0][p];
                let across = r * larger(at.theta[p], 0.0) * h[1][p];
                let (s, c) = (at.alpha.sin[p], at.alpha.cos[p]);
                let fastest = larger(
                    (along * c - across * s).abs(),
                    (along * s + across * c).abs(),
                );
                let excess = larger(fastest - v, 0.0);
                violation[p] += excess * excess;
            }
        }
    }

    /// The first move of the [`LANES`] particles from `first`: the rate `h(k) + Δw(k)` (the held
    /// control plus each particle's first increment) and the increments' cost `Σ_d c_d·Δw_d²`
    /// so far.
    #[inline(always)]
    fn first_move(&self, x: &[f64], count: usize, first: usize) -> ([Lanes; CONTROL_DIM], Lanes) {
        let c = &self.weights.increment;
        let dw = [
            Self::coordinate(x, count, first, 0),
            Self::coordinate(x, count, first, 1),
        ];
        let mut rate = [[0.0; LANES]; CONTROL_DIM];
        let mut increments = [0.0; LANES];
        for p in 0..LANES {
            rate[0][p] = self.held[0] + dw[0][p];
            rate[1][p] = self.held[1] + dw[1][p];
            increments[p] = c[0] * dw[0][p] * dw[0][p] + c[1] * dw[1][p] * dw[1][p];
        }
        (rate, increments)
    }

    /// The rollouts following the reference's rates: `h(k+j) = h_d(k+j) + w̃(k+j)`.
    #[inline(always)]
    fn rollouts_on_path<const WRAP_ONCE: bool>(
        &self,
        x: &[f64],
        count: usize,
        first: usize,
    ) -> LaneCosts {
        let period = self.period;
        let c = &self.weights.increment;
        let md = self.horizon.control;

        // w̃(k) = w̃(k−1) + Δw(k).
        let (mut error, mut increments) = self.first_move(x, count, first);
        let mut control_violation = [0.0; LANES];
        // The turn of w̃ over one period, and the step's whole turn (h_d's, then w̃'s).
        let mut own = TurnLanes::of(&error, period);
        let mut turn = own;

        // Θ(k+j); and the lag T·Σ w̃ behind the path of the reference's rates, in θ and α.
        let mut at = JointLanes::splat(&self.start);
        let (mut lag_theta, mut lag_alpha) = ([0.0; LANES], [0.0; LANES]);
        let mut tracking = [0.0; LANES];
        let mut worst = [0.0; LANES];

        for (j, target) in self.targets.iter().enumerate() {
            if j < md {
                if j > 0 {
                    // w̃(k+j) = w̃(k+j−1) + Δw(k+j); the bounds of h_d(k+j) + w̃(k+j) as
                    // penalties.
                    for d in 0..CONTROL_DIM {
                        let dw = Self::coordinate(x, count, first, CONTROL_DIM * j + d);
                        for p in 0..LANES {
                            error[d][p] += dw[p];
                            increments[p] += c[d] * dw[p] * dw[p];
                            let rate = target.rate[d] + error[d][p];
                            let v = larger(
                                larger(rate - self.control_max[d], self.control_min[d] - rate),
                                0.0,
                            );
                            control_violation[p] += v * v;
                        }
                    }
                    own = TurnLanes::of(&error, period);
                }
                turn.half_theta = own.half_theta.after(target.reference_turn.half_theta);
                turn.alpha = own.alpha.after(target.reference_turn.alpha);
                let mut rate = [[0.0; LANES]; CONTROL_DIM];
                for p in 0..LANES {
                    rate[0][p] = target.rate[0] + error[0][p];
                    rate[1][p] = target.rate[1] + error[1][p];
                }
                self.add_cable_excess(&at, &rate, &mut control_violation);
            } else {
                // w̃ is held: the turn changes only where the reference's rate does.
                if target.rate_changed[0] {
                    turn.half_theta = own.half_theta.after(target.reference_turn.half_theta);
                }
                if target.rate_changed[1] {
                    turn.alpha = own.alpha.after(target.reference_turn.alpha);
                }
            }
            // Θ(k+j+1) = Θ(k+j) + T·h(k+j), and the angle-addition recurrences alongside.
            for p in 0..LANES {
                lag_theta[p] += period * error[0][p];
                lag_alpha[p] += period * error[1][p];
                at.theta[p] = target.path_theta + lag_theta[p];
            }
            at.half_theta.turn_by(&turn.half_theta);
            at.alpha.turn_by(&turn.alpha);
            self.score_any::<WRAP_ONCE>(target, &at, &lag_alpha, &mut tracking, &mut worst);
        }
        self.total(&tracking, &increments, &worst, control_violation)
    }

    /// The rollouts holding the actual control: `h(k+j) = h(k−1) + Σ Δw`.
    #[inline(always)]
    fn rollouts_held<const WRAP_ONCE: bool>(
        &self,
        x: &[f64],
        count: usize,
        first: usize,
    ) -> LaneCosts {
        let period = self.period;
        let c = &self.weights.increment;
        let md = self.horizon.control;

        let (mut rate, mut increments) = self.first_move(x, count, first);
        let mut control_violation = [0.0; LANES];
        let mut turn = TurnLanes::of(&rate, period);

        // Θ(k+j), and the turn α(k+j) − α(k).
        let mut at = JointLanes::splat(&self.start);
        let mut turned = [0.0; LANES];
        let mut tracking = [0.0; LANES];
        let mut worst = [0.0; LANES];

        for (j, target) in self.targets.iter().enumerate() {
            if j > 0 && j < md {
                // h(k+j) = h(k+j−1) + Δw(k+j), its bounds as penalties.
                for d in 0..CONTROL_DIM {
                    let dw = Self::coordinate(x, count, first, CONTROL_DIM * j + d);
                    for p in 0..LANES {
                        rate[d][p] += dw[p];
                        increments[p] += c[d] * dw[p] * dw[p];
                        let v = larger(
                            larger(
                                rate[d][p] - self.control_max[d],
                                self.control_min[d] - rate[d][p],
                            ),
                            0.0,
                        );
                        control_violation[p] += v * v;
                    }
                }
                turn = TurnLanes::of(&rate, period);
            }
            if j < md {
                self.add_cable_excess(&at, &rate, &mut control_violation);
            }
            // Θ(k+j+1) = Θ(k+j) + T·h(k+j), and the angle-addition recurrences alongside.
            for p in 0..LANES {
                at.theta[p] += period * rate[0][p];
                turned[p] += period * rate[1][p];
            }
            at.half_theta.turn_by(&turn.half_theta);
            at.alpha.turn_by(&turn.alpha);
            self.score_any::<WRAP_ONCE>(target, &at, &turned, &mut tracking, &mut worst);
        }
        self.total(&tracking, &increments, &worst, control_violation)
    }

    /// [`score`](Self::score), with the Taylor series of `g` and `h` evaluated only where a lane
    /// needs it (mostly none does: `θ` is rarely below 0.1 rad).
    #[inline(always)]
    fn score_any<const WRAP_ONCE: bool>(
        &self,
        target: &StepTarget,
        at: &JointLanes,
        lag: &Lanes,
        tracking: &mut Lanes,
        worst: &mut Lanes,
    ) {
        if at.theta.iter().any(|t| t.abs() < SERIES_THRESHOLD) {
            self.score::<WRAP_ONCE, true>(target, at, lag, tracking, worst);
        } else {
            self.score::<WRAP_ONCE, false>(target, at, lag, tracking, worst);
        }
    }

    /// Adds the weighted squared error of the rollouts' states at `at` to `tracking`, and their
    /// state-bound violations to `worst`; `lag` is each rollout's `α` lag behind the target's
    /// path, added to its `alpha_offset`. `WRAP_ONCE` is [`wrap_once`](Self::wrap_once);
    /// `SERIES` whether any lane's `|θ|` is below [`SERIES_THRESHOLD`].
    ///
    /// Branch-free, so that the lanes vectorise: with `SERIES`, both forms of `g` and `h` are
    /// computed and the one the scalar branch would take is picked (the other, `0/0` at `θ = 0`,
    /// is dropped); without, every lane takes the closed form, as the branch would.
    #[inline(always)]
    fn score<const WRAP_ONCE: bool, const SERIES: bool>(
        &self,
        target: &StepTarget,
        at: &JointLanes,
        lag: &Lanes,
        tracking: &mut Lanes,
        worst: &mut Lanes,
    ) {
        let (l, b) = (self.length, &self.weights.state);
        let goal = &target.state;
        let mut state = [[0.0; LANES]; STATE_DIM];
        for p in 0..LANES {
            let theta = at.theta[p];
            let (sin, cos) = (at.half_theta.sin[p], at.half_theta.cos[p]);
            // g(θ) = (1 − cos θ)/θ, h(θ) = sin θ/θ (eq 6).
            let scale = 2.0 * sin / theta;
            let closed = (scale * sin, scale * cos);
            let (g, h) = if SERIES {
                let series = ShapeTerms::series(theta);
                let mask = u64::from(theta.abs() < SERIES_THRESHOLD).wrapping_neg();
                (
                    pick(mask, series.0, closed.0),
                    pick(mask, series.1, closed.1),
                )
            } else {
                closed
            };
            let lg = l * g;
            let raw = target.alpha_offset + lag[p];
            let error_alpha = if WRAP_ONCE {
                // One conditional ±2π (the two conditions exclude each other).
                let below = if raw > PI { raw - TAU } else { raw };
                if raw <= -PI { raw + TAU } else { below }
            } else {
                wrap_angle(raw)
            };
            let s = [
                lg * at.alpha.cos[p],
                lg * at.alpha.sin[p],
                l * h,
                theta,
                goal[4] + error_alpha,
            ];
            let error = [
                s[0] - goal[0],
                s[1] - goal[1],
                s[2] - goal[2],
                s[3] - goal[3],
                error_alpha,
            ];
            tracking[p] += b[0] * error[0] * error[0]
                + b[1] * error[1] * error[1]
                + b[2] * error[2] * error[2]
                + b[3] * error[3] * error[3]
                + b[4] * error[4] * error[4];
            state[0][p] = s[0];
            state[1][p] = s[1];
            state[2][p] = s[2];
            state[3][p] = s[3];
            state[4][p] = s[4];
        }
        for limit in &self.limits {
            let values = &state[limit.component];
            for p in 0..LANES {
                let v = values[p];
                worst[p] = larger(larger(worst[p], limit.lower - v), v - limit.upper);
            }
        }
    }

    /// The rollouts' costs from their parts.
    #[inline(always)]
    fn total(
        &self,
        tracking: &Lanes,
        increments: &Lanes,
        worst: &Lanes,
        control_violation: Lanes,
    ) -> LaneCosts {
        let mut cost = [0.0; LANES];
        for p in 0..LANES {
            cost[p] = tracking[p] + increments[p] + self.weights.slack * worst[p] * worst[p];
        }
        LaneCosts {
            cost,
            slack: *worst,
            control_violation,
        }
    }
}

impl SwarmObjective for RolloutObjective {
    fn dim(&self) -> usize {
        self.lower.len()
    }

    fn lower(&self) -> &[f64] {
        &self.lower
    }

    fn upper(&self) -> &[f64] {
        &self.upper
    }

    fn evaluate(&mut self, x: &[f64], cost: &mut [f64]) {
        let count = cost.len();
        for (block, out) in cost.chunks_mut(LANES).enumerate() {
            let value = self.rollouts(x, count, block * LANES);
            for (p, out) in out.iter_mut().enumerate() {
                *out = value.cost[p] + self.penalty * value.control_violation[p];
            }
        }
    }
}

/// The QPSO-NMPC tracking controller: per step, the QPSO swarm minimises the rollout cost of
/// [`RolloutObjective`] and the first increment is applied, `h(k) = h(k−1) + Δw(k)`.
#[derive(Debug)]
pub struct NonlinearController {
    config: NmpcConfig,
    geometry: RobotGeometry,
    period: f64,
    solver: QpsoSolver,
    objective: RolloutObjective,
    previous_control: [f64; CONTROL_DIM],
    previous_solution: Option<Vec<f64>>,
}

impl NonlinearController {
    /// The controller's short name, as used on the command line and in tables.
    pub const NAME: &'static str = "qpso-nmpc";

    /// A controller for a robot of (nominal) `geometry`, sampled every `period` seconds; `seed`
    /// drives the swarm's random numbers. It starts at rest (`h(−1) = 0`).
    ///
    /// # Errors
    /// The first invalid parameter.
    pub fn new(
        config: NmpcConfig,
        geometry: RobotGeometry,
        period: f64,
        seed: u64,
    ) -> Result<Self, CoreError> {
        config.validate()?;
        geometry.validate()?;
        check_range("period", period, 1e-5, 1.0)?;
        Ok(Self {
            solver: QpsoSolver::new(config.qpso, seed),
            objective: RolloutObjective::default(),
            config,
            geometry,
            period,
            previous_control: [0.0; CONTROL_DIM],
            previous_solution: None,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &NmpcConfig {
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

    /// Builds the step's objective without optimising it (for inspection and tests).
    ///
    /// # Errors
    /// [`CoreError::NonFinite`] for a non-finite measurement, previous control, or reference
    /// state or (when following the reference's rates) control over the horizon.
    pub fn objective(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
    ) -> Result<&RolloutObjective, CoreError> {
        check_finite("measured state", measured)?;
        check_finite("previous control", &self.previous_control)?;
        for j in 1..=self.config.horizon.prediction {
            check_finite("reference state", &reference.at(j).state)?;
        }
        if self.config.reference_feedforward {
            for j in 0..self.config.horizon.prediction {
                check_finite("reference control", &reference.at(j).control)?;
            }
        }
        self.objective.prepare(
            &self.config,
            &self.geometry,
            self.period,
            measured,
            self.previous_control,
            reference,
        );
        Ok(&self.objective)
    }

    /// One sampling period: the control `h(k)` for the measured state `s(k)` (the same as
    /// [`TrackingController::step`]). The step's [`Solution`] reports the rollout cost.
    ///
    /// # Errors
    /// [`CoreError::NonFinite`] for bad inputs.
    pub fn step(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
    ) -> Result<ControllerStep, CoreError> {
        self.step_observed(measured, reference, &mut ())
    }

    /// As [`step`](Self::step), with `observer` watching the swarm's generations.
    ///
    /// # Errors
    /// As [`step`](Self::step).
    pub fn step_observed<W: SwarmObserver + ?Sized>(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
        observer: &mut W,
    ) -> Result<ControllerStep, CoreError> {
        self.objective(measured, reference)?;
        let warm = self.previous_solution.as_deref();
        let result = self
            .solver
            .minimize_observed(&mut self.objective, warm, observer);
        let value = self.objective.assess(&result.position)?;
        let control = self.config.bounds.limit(
            self.geometry.routing_radius,
            measured[3],
            measured[4],
            [
                self.previous_control[0] + result.position[0],
                self.previous_control[1] + result.position[1],
            ],
        );
        self.previous_control = control;
        match &mut self.previous_solution {
            Some(previous) => previous.clone_from(&result.position),
            None => self.previous_solution = Some(result.position.clone()),
        }
        let solution = Solution {
            increments: result.position,
            slack: value.slack,
            cost: value.cost,
            iterations: u32::try_from(result.iterations).unwrap_or(u32::MAX),
            evaluations: u32::try_from(result.evaluations).unwrap_or(u32::MAX),
            fallback: false,
        };
        Ok(ControllerStep { control, solution })
    }
}

impl TrackingController for NonlinearController {
    fn step(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
    ) -> Result<ControllerStep, CoreError> {
        NonlinearController::step(self, measured, reference)
    }

    fn step_observed(
        &mut self,
        measured: &[f64; STATE_DIM],
        reference: &ReferenceWindow<'_>,
        observer: &mut dyn SwarmObserver,
    ) -> Result<ControllerStep, CoreError> {
        NonlinearController::step_observed(self, measured, reference, observer)
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::controller::{Controller, ControllerConfig};
    use crate::kinematics::{JointState, tip_position};
    use crate::solver::SwarmSettings;
    use crate::trajectory::{Reference, ReferenceTrajectory, Task};

    fn circle() -> ReferenceTrajectory {
        ReferenceTrajectory::sample(&Task::Circle, &RobotGeometry::default(), 0.05, 8.0)
            .expect("circle")
    }

    fn controller(config: NmpcConfig) -> NonlinearController {
        NonlinearController::new(config, RobotGeometry::default(), 0.05, 0).expect("valid")
    }

    #[test]
    fn defaults_are_table_1_and_the_budget_of_qpso_mpc() {
        let config = NmpcConfig::default();
        assert_eq!(config.horizon, Horizon::default());
        assert_eq!((config.horizon.prediction, config.horizon.control), (20, 1));
        assert_eq!(config.weights, Weights::default());
        assert_eq!(config.bounds, Bounds::default());
        assert_eq!(config.qpso, QpsoSettings::default());
        assert!(config.reference_feedforward);
        assert_eq!(
            (config.qpso.swarm.particles, config.qpso.swarm.iterations),
            (50, 50)
        );
        let linear = ControllerConfig::qpso_mpc();
        assert_eq!(
            (linear.horizon, linear.weights, linear.bounds),
            (config.horizon, config.weights, config.bounds)
        );
        assert!(config.validate().is_ok());
    }

    #[test]
    fn configuration_round_trips_and_rejects_unknown_fields() {
        let config = NmpcConfig {
            horizon: Horizon::new(10, 2),
            ..NmpcConfig::default()
        };
        let json = serde_json::to_string(&config).expect("serialise");
        let back: NmpcConfig = serde_json::from_str(&json).expect("deserialise");
        assert_eq!(back, config);
        let partial: NmpcConfig =
            serde_json::from_str(r#"{"qpso": {"particles": 30}}"#).expect("partial");
        assert_eq!(partial.qpso.swarm.particles, 30);
        assert_eq!(partial.horizon, Horizon::default());
        assert!(
            partial.reference_feedforward,
            "follows the reference's rates by default"
        );
        let held: NmpcConfig =
            serde_json::from_str(r#"{"reference_feedforward": false}"#).expect("opt-out");
        assert!(!held.reference_feedforward);
        assert_eq!(held.horizon, Horizon::default());
        assert!(serde_json::from_str::<NmpcConfig>(r#"{"solver": {}}"#).is_err());
    }

    #[test]
    fn invalid_settings_are_refused_by_name() {
        let bad_horizon = NmpcConfig {
            horizon: Horizon::new(2, 3),
            ..NmpcConfig::default()
        };
        assert!(matches!(
            bad_horizon.validate(),
            Err(CoreError::InvalidHorizon { .. })
        ));
        let bad_swarm = NmpcConfig {
            qpso: QpsoSettings {
                swarm: SwarmSettings {
                    particles: 0,
                    ..SwarmSettings::default()
                },
                ..QpsoSettings::default()
            },
            ..NmpcConfig::default()
        };
        assert!(matches!(
            bad_swarm.validate(),
            Err(CoreError::InvalidParameter { path, .. }) if path == "qpso.particles"
        ));
        let geometry = RobotGeometry::default();
        assert!(NonlinearController::new(NmpcConfig::default(), geometry, 0.0, 0).is_err());
        assert!(NonlinearController::new(bad_swarm, geometry, 0.05, 0).is_err());
    }

    #[test]
    fn the_box_is_the_linear_mpcs() {
        let reference = circle();
        let window = reference.window(3);
        let measured = reference.samples[3].state;
        for (md, reference_feedforward) in [(1, true), (3, true), (1, false), (3, false)] {
            let horizon = Horizon::new(20, md);
            let mut nonlinear = controller(NmpcConfig {
                horizon,
                reference_feedforward,
                ..NmpcConfig::default()
            });
            let mut linear = Controller::new(
                ControllerConfig {
                    horizon,
                    ..ControllerConfig::mpc()
                },
                RobotGeometry::default(),
                0.05,
                0,
            )
            .expect("mpc");
            // Inside the bounds, at a bound, and outside them (the box collapses).
            for previous in [[0.0, 1.0], [1.8, -3.9], [2.0, 4.0], [2.7, -4.8]] {
                nonlinear.set_previous_control(previous);
                linear.set_previous_control(previous);
                let objective = nonlinear.objective(&measured, &window).expect("finite");
                let problem = linear.problem(&measured, &window).expect("finite");
                assert_eq!(objective.lower(), problem.lower.as_slice(), "{previous:?}");
                assert_eq!(objective.upper(), problem.upper.as_slice(), "{previous:?}");
                if previous[0].abs() <= 2.0 && previous[1].abs() <= 4.0 {
                    for d in 0..2 * md {
                        assert!(objective.lower()[d] <= 0.0 && objective.upper()[d] >= 0.0);
                    }
                }
            }
        }
    }

    #[test]
    fn holding_the_control_of_a_reference_the_robot_is_on_costs_nothing() {
        // On the circle at rate (0, 1) rad/s, ΔW = 0 keeps the rollout on the reference.
        let reference = circle();
        let mut nonlinear = controller(NmpcConfig::default());
        nonlinear.set_previous_control([0.0, 1.0]);
        let k = 30;
        let measured = reference.samples[k].state;
        let objective = nonlinear
            .objective(&measured, &reference.window(k))
            .expect("finite");
        let at_zero = objective.assess(&[0.0, 0.0]).expect("length");
        assert!(at_zero.cost < 1e-20, "{at_zero:?}");
        assert_eq!((at_zero.slack, at_zero.control_violation), (0.0, 0.0));
        let moved = objective.assess(&[0.1, 0.0]).expect("length");
        assert!(moved.cost > 1.0, "{moved:?}");
        assert!(matches!(
            objective.assess(&[0.0; 3]),
            Err(CoreError::DimensionMismatch {
                expected: 2,
                got: 3,
                ..
            })
        ));
    }

    #[test]
    fn following_a_reference_whose_rates_change_costs_nothing() {
        // A reference that is the rollout's own integration of rates that change mid-horizon:
        // from its first sample, at its first rate, ΔW = 0 stays on it when the rollout follows
        // the reference's rates, and leaves it when it holds the control.
        let geometry = RobotGeometry::default();
        let period = 0.05;
        let (mut theta, mut alpha) = (0.8, 0.2);
        let refs: Vec<Reference> = (0..30)
            .map(|k| {
                let rate = if k < 10 { [0.3, 1.0] } else { [-0.4, 2.0] };
                let p = tip_position(&geometry, JointState::new(theta, alpha));
                let here = Reference {
                    state: [p.x, p.y, p.z, theta, alpha],
                    control: rate,
                };
                theta += period * rate[0];
                alpha += period * rate[1];
                here
            })
            .collect();
        let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
        for reference_feedforward in [true, false] {
            let mut nonlinear = controller(NmpcConfig {
                reference_feedforward,
                ..NmpcConfig::default()
            });
            nonlinear.set_previous_control(refs[0].control);
            let objective = nonlinear
                .objective(&refs[0].state, &window)
                .expect("finite");
            let at_zero = objective.assess(&[0.0, 0.0]).expect("length");
            if reference_feedforward {
                assert!(at_zero.cost < 1e-20, "{at_zero:?}");
            } else {
                assert!(at_zero.cost > 1.0, "{at_zero:?}");
            }
        }
    }

    #[test]
    fn the_slack_is_the_worst_predicted_theta_overshoot() {
        let geometry = RobotGeometry::default();
        let mut config = NmpcConfig::default();
        config.bounds.state_max[3] = Some(1.05);
        let refs: Vec<Reference> = (0..30)
            .map(|_| {
                let p = tip_position(&geometry, JointState::new(1.0, 0.5));
                Reference {
                    state: [p.x, p.y, p.z, 1.0, 0.5],
                    control: [0.0, 0.0],
                }
            })
            .collect();
        let window = ReferenceWindow::new(&refs, 0).expect("non-empty");
        let mut nonlinear = controller(config);
        nonlinear.set_previous_control([0.1, 0.0]);
        let objective = nonlinear
            .objective(&refs[0].state, &window)
            .expect("finite");
        // θ̇ = 0.1 + 0.2 for 20 steps of 0.05 s: θ ends at 1.3, 0.25 above the bound.
        let value = objective.assess(&[0.2, 0.0]).expect("length");
        assert!((value.slack - 0.25).abs() < 1e-12, "{value:?}");
        let below = objective.assess(&[-0.1, 0.0]).expect("length");
        assert_eq!(below.slack, 0.0);
    }

    #[test]
    fn later_control_bounds_are_penalised_not_boxed() {
        let reference = circle();
        let mut nonlinear = controller(NmpcConfig {
            horizon: Horizon::new(6, 3),
            bounds: Bounds::box_v1(),
            ..NmpcConfig::default()
        });
        nonlinear.set_previous_control([1.7, 1.0]);
        let objective = nonlinear
            .objective(&reference.samples[5].state, &reference.window(5))
            .expect("finite");
        assert!((objective.upper()[0] - 0.3).abs() < 1e-12);
        // Three increments of +0.3 reach θ̇ = 2.3 at the second step, 2.6 at the third.
        let over = objective
            .assess(&[0.3, 0.0, 0.3, 0.0, 0.3, 0.0])
            .expect("length");
        assert!(
            (over.control_violation - (0.09 + 0.36)).abs() < 1e-12,
            "{over:?}"
        );
        let within = objective
            .assess(&[0.3, 0.0, 0.0, 0.0, -0.3, 0.0])
            .expect("length");
        assert_eq!(within.control_violation, 0.0);
    }

    #[test]
    fn larger_is_libms_fmax_wherever_the_first_is_not_nan() {
        // Ties of signed zeros, infinities, subnormals, NaN second arguments: the bits of libm's
        // `fmax` (what `f64::max` calls in WebAssembly), and the value of `f64::max`.
        let values = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            1e-310,
            -1e-310,
            2.5,
            f64::MAX,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        for &a in values.iter().filter(|a| !a.is_nan()) {
            for &b in &values {
                let got = larger(a, b);
                assert_eq!(
                    got.to_bits(),
                    libm::fmax(a, b).to_bits(),
                    "larger({a:e}, {b:e})"
                );
                assert!(got == a.max(b), "larger({a:e}, {b:e}) = {got:e}");
            }
        }
    }

    #[test]
    fn sincos_lanes_is_libms() {
        // A spread over ±1 rad (past π/4, where the lanes fall back to libm), small angles, and
        // the edges of libm's two tests.
        let mut seed = 0x2545_f491_4f6c_dd1d_u64;
        let mut uniform = || {
            #[allow(clippy::cast_precision_loss)]
            let u = (crate::xorshift64(&mut seed) >> 11) as f64 / (1_u64 << 53) as f64;
            2.0 * u - 1.0
        };
        let mut cases = vec![
            0.0,
            -0.0,
            1e-310,
            -1e-310,
            f64::MIN_POSITIVE,
            f64::from_bits(0x3e46_a09d_ffff_ffff),
            f64::from_bits(0x3e46_a09e_0000_0000),
            f64::from_bits(0x3fe9_21fb_ffff_ffff),
            -f64::from_bits(0x3fe9_21fb_ffff_ffff),
            f64::from_bits(0x3fe9_21fc_0000_0000),
            core::f64::consts::FRAC_PI_4,
            f64::NAN,
            f64::INFINITY,
        ];
        for _ in 0..20_000 {
            let u = uniform();
            cases.extend([u, 0.8 * u, 0.05 * u, 1e-8 * u]);
        }
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        for &x in &cases {
            // Alone, and among in-range neighbours.
            let mut together = [0.3; LANES];
            (together[0], together[LANES - 1]) = (-0.7, 1e-10);
            together[1] = x;
            for lanes in [[x; LANES], together] {
                let got = sincos_lanes(&lanes);
                for p in 0..LANES {
                    let (sin, cos) = libm::sincos(lanes[p]);
                    assert!(
                        same(got.sin[p], sin) && same(got.cos[p], cos),
                        "{:e}: ({:e}, {:e}) vs libm ({sin:e}, {cos:e})",
                        lanes[p],
                        got.sin[p],
                        got.cos[p]
                    );
                }
            }
        }
    }

    #[test]
    fn a_swarm_is_scored_as_its_particles_one_by_one() {
        // A swarm that fills two blocks of lanes and part of a third, on both rollouts, with
        // one and three increments, from a bend where some particles' θ passes below 0.1 rad
        // (the series of g and h) and others stay above.
        let reference = circle();
        let k = 5;
        let mut measured = reference.samples[k].state;
        measured[3] = 0.12;
        let count = 2 * LANES + 3;
        for (md, reference_feedforward) in [(1, true), (3, true), (1, false), (3, false)] {
            let mut nonlinear = controller(NmpcConfig {
                horizon: Horizon::new(20, md),
                reference_feedforward,
                ..NmpcConfig::default()
            });
            nonlinear.set_previous_control([-0.1, 0.8]);
            let mut objective = nonlinear
                .objective(&measured, &reference.window(k))
                .expect("finite")
                .clone();
            let dim = objective.dim();
            let mut x = vec![0.0; dim * count];
            for d in 0..dim {
                for i in 0..count {
                    #[allow(clippy::cast_precision_loss)]
                    let t = ((i * 7 + d * 3) % count) as f64 / (count - 1) as f64;
                    x[d * count + i] =
                        objective.lower()[d] + t * (objective.upper()[d] - objective.lower()[d]);
                }
            }
            let mut cost = vec![0.0; count];
            objective.evaluate(&x, &mut cost);
            for (i, &c) in cost.iter().enumerate() {
                let particle: Vec<f64> = (0..dim).map(|d| x[d * count + i]).collect();
                let value = objective.assess(&particle).expect("length");
                let expected = value.cost + objective.penalty * value.control_violation;
                assert_eq!(c.to_bits(), expected.to_bits(), "md {md}, particle {i}");
            }
        }
    }

    #[test]
    fn non_finite_inputs_are_named() {
        let reference = circle();
        let mut nonlinear = controller(NmpcConfig::default());
        let mut measured = reference.samples[0].state;
        measured[4] = f64::NAN;
        assert!(matches!(
            nonlinear.step(&measured, &reference.window(0)),
            Err(CoreError::NonFinite {
                what: "measured state",
                index: 4
            })
        ));
        nonlinear.set_previous_control([f64::INFINITY, 0.0]);
        assert!(matches!(
            nonlinear.step(&reference.samples[0].state, &reference.window(0)),
            Err(CoreError::NonFinite {
                what: "previous control",
                ..
            })
        ));
    }

    #[test]
    fn a_step_applies_the_first_increment_and_reports_the_rollout_cost() {
        let reference = circle();
        let mut nonlinear = controller(NmpcConfig::default());
        nonlinear.set_previous_control([0.3, 0.8]);
        let measured = reference.samples[0].state;
        let step = nonlinear
            .step(&measured, &reference.window(0))
            .expect("step");
        let dw = &step.solution.increments;
        assert_eq!(dw.len(), 2);
        assert_eq!(step.control, [0.3 + dw[0], 0.8 + dw[1]]);
        assert_eq!(nonlinear.previous_control(), step.control);
        assert_eq!(step.solution.evaluations, 50 * 51);
        // The reported cost is the objective's at the chosen ΔW, and no worse than holding.
        nonlinear.set_previous_control([0.3, 0.8]);
        let objective = nonlinear
            .objective(&measured, &reference.window(0))
            .expect("finite");
        let value = objective.assess(dw).expect("length");
        assert_eq!(value.cost, step.solution.cost);
        assert_eq!(value.slack, step.solution.slack);
        assert!(value.cost <= objective.assess(&[0.0, 0.0]).expect("length").cost);
    }
}
