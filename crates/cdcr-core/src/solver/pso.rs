//! Global-best particle swarm optimisation (the paper's PSO-MPC baseline), with Clerc's
//! constriction defaults `w = 0.7298`, `c₁ = c₂ = 1.49618`:
//!
//! `v ← w·v + c₁·r₁·(P_i − x) + c₂·r₂·(P_g − x)`, `x ← x + v`,
//!
//! `r₁, r₂` uniform on `[0, 1)` per dimension; velocities clamped to the box width, positions to
//! the box.

use serde::{Deserialize, Serialize};

use crate::cost::check_range;
use crate::error::CoreError;

use super::rng::{SwarmDraws, SwarmRng};
use super::swarm::{Particles, Swarm, SwarmObjective, SwarmRule, SwarmSettings, clamp};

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
        check_range("inertia", self.inertia, 0.0, 1.5)?;
        check_range("cognitive", self.cognitive, 0.0, 4.0)?;
        check_range("social", self.social, 0.0, 4.0)
    }
}

/// What one coordinate's move needs besides its arrays: the coefficients (`c₁`, `c₂` already
/// scaled by `2⁻³²`), the leader's coordinate and the box's side.
#[derive(Clone, Copy)]
struct Pulls {
    inertia: f64,
    cognitive: f64,
    social: f64,
    global: f64,
    lo: f64,
    hi: f64,
}

/// One coordinate of every particle moved: velocities pulled towards the personal and global
/// bests, clamped to the box's width, positions clamped to the box. A function of its own, so
/// its loop has the registers to itself.
#[inline(never)]
fn move_coordinate(
    pulls: Pulls,
    position: &mut [f64],
    velocity: &mut [f64],
    best: &[f64],
    raw: &[u64],
) {
    let Pulls {
        inertia,
        cognitive,
        social,
        global,
        lo,
        hi,
    } = pulls;
    let width = hi - lo;
    let moving = position.iter_mut().zip(velocity.iter_mut());
    for ((x, v), (&own, &raw)) in moving.zip(best.iter().zip(raw)) {
        let (r1, r2) = SwarmRng::whole_pair_from(raw);
        let velocity = inertia * *v + cognitive * r1 * (own - *x) + social * r2 * (global - *x);
        let velocity = clamp(velocity, -width, width);
        *v = velocity;
        *x = clamp(*x + velocity, lo, hi);
    }
}

/// PSO over the box of the step's problem.
pub type PsoSolver = Swarm<PsoRule>;

/// PSO's move: every particle's velocity pulled towards its personal best and the global best.
#[derive(Clone, Debug, Default)]
pub struct PsoRule {
    velocity: Vec<f64>,
    /// One generation's raw 64-bit draws, coordinate by coordinate.
    raw: Vec<u64>,
}

impl SwarmRule for PsoRule {
    const NAME: &'static str = "pso";
    type Settings = PsoSettings;

    /// Initial velocities: half the way to another random point of the box (SPSO 2011).
    #[inline(always)]
    fn begin<O: SwarmObjective + ?Sized>(
        &mut self,
        _settings: &PsoSettings,
        objective: &O,
        particles: &Particles,
        rng: &mut SwarmDraws,
    ) {
        let (n, count) = (objective.dim(), particles.count);
        self.velocity.clear();
        self.velocity.resize(n * count, 0.0);
        for i in 0..count {
            for d in 0..n {
                let k = d * count + i;
                let target = rng.between(objective.lower()[d], objective.upper()[d]);
                self.velocity[k] = 0.5 * (target - particles.position[k]);
            }
        }
    }

    #[inline(always)]
    fn advance<O: SwarmObjective + ?Sized>(
        &mut self,
        settings: &PsoSettings,
        _t: usize,
        objective: &O,
        p: &mut Particles,
        rng: &mut SwarmDraws,
    ) {
        let PsoSettings {
            inertia,
            cognitive,
            social,
            ..
        } = *settings;
        let (n, count) = (objective.dim(), p.count);
        // c·r with r = k·2⁻³² (k whole) is (c·2⁻³²)·k bit for bit: the scale folded in.
        let (cognitive, social) = (cognitive * SwarmRng::UNIT32, social * SwarmRng::UNIT32);
        // The generation's raw draws, coordinate by coordinate, particle by particle (a loop of
        // their own, which vectorises); each gives that particle-dimension's (r₁, r₂).
        self.raw.resize(n * count, 0);
        rng.fill(&mut self.raw);
        for d in 0..n {
            let (lo, hi) = (objective.lower()[d], objective.upper()[d]);
            let range = d * count..(d + 1) * count;
            move_coordinate(
                Pulls {
                    inertia,
                    cognitive,
                    social,
                    global: p.leader_coordinate(d),
                    lo,
                    hi,
                },
                &mut p.position[range.clone()],
                &mut self.velocity[range.clone()],
                &p.best[range.clone()],
                &self.raw[range],
            );
        }
    }

    fn budget(settings: &PsoSettings) -> SwarmSettings {
        settings.swarm
    }
}
