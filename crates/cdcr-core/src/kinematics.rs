//! Kinematics of one PCC section (paper eqs 1–10, 12, 29).
//!
//! Three spaces: actuation space `L` (the four cable length changes `Δl_i`, cm), joint space
//! `Θ = (θ, α)` (rad) and task space `W` (tip position, cm). Maps between them:
//!
//! | map | function | paper |
//! |---|---|---|
//! | `Θ → L` | [`cable_length_changes`] | eq 2 |
//! | `L → Θ` | [`joint_from_cable_lengths`] | eqs 3–4, read with `atan2`/`hypot` |
//! | `Θ → R` | [`orientation`] | eq 5 |
//! | `Θ → W` | [`tip_position`] | eq 6 scaled by `l` |
//! | `(R, q) → Θ` | [`joint_from_pose`], [`joint_from_orientation`] | eqs 9–10 |
//! | `W → Θ` | [`inverse_kinematics`] | from eq 6: `θ = 2·atan2(ρ, z)` |
//! | `W → Θ`, nearest | [`nearest_reachable`] | eq 6: the closest point of the reachable surface |
//! | `Θ̇ → Ẇ` | [`jacobian`] | eq 12, re-derived |
//! | `Θ̇ → L̇` | [`cable_speeds`] | eq 29 |
//!
//! The tip position is `l·(cos α·g(θ), sin α·g(θ), h(θ))` with `g(θ) = (1 − cos θ)/θ` and
//! `h(θ) = sin θ/θ`; near `θ = 0` both (and their derivatives) are evaluated by their Taylor
//! series, so the straight robot is exactly `(0, 0, l)` and the Jacobian is smooth through it.
//!
//! A section of fixed length reaches only a 2-D surface of task space (eq 6 over
//! `θ ∈ [0, 2π]`, `α ∈ (−π, π]`), so a point typed with rounded coordinates is almost never on
//! it. [`inverse_kinematics`] is the closed form, exact on the surface; [`nearest_reachable`]
//! returns the configuration whose tip is closest to any point, with that distance (the
//! residual), and is the closed form itself, bit for bit, for points on the surface to rounding.
//! Because `g(θ) ≥ 0` on `[0, 2π]`, the nearest tip lies in the half-plane through the axis and
//! the point (`α = atan2(y, x)`), so the search is 1-D: over `θ`, for the distance from `(ρ, z)`
//! to the planar curve `l·(g(θ), h(θ))`.

use core::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{Matrix3, Matrix3x2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::CoreError;

/// Below this bending angle (rad) the shape functions use their Taylor series; above it the
/// closed forms, whose rounding error there is below 1e-13 relative.
pub(crate) const SERIES_THRESHOLD: f64 = 0.1;

/// Geometry of the robot (paper, "Mechanical structure"): one silicone backbone with six joint
/// disks and four cables 90° apart, terminated on the last disk.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotGeometry {
    /// Backbone length `l`, cm. The paper's robot: 30 cm.
    pub length: f64,
    /// Distance `r` from the disk centre to each cable's routing hole, cm. The paper does not give
    /// it; 1.5 cm on its 2 cm-radius disks.
    pub routing_radius: f64,
    /// Number of joint disks along the backbone (the paper: 6, the last one carries the IMU).
    pub disk_count: u32,
    /// Radius of each joint disk, cm (the paper: 4 cm diameter).
    pub disk_radius: f64,
}

impl Default for RobotGeometry {
    fn default() -> Self {
        Self {
            length: 30.0,
            routing_radius: 1.5,
            disk_count: 6,
            disk_radius: 2.0,
        }
    }
}

impl RobotGeometry {
    /// Checks that every dimension is finite and physically possible.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the first offending field.
    pub fn validate(&self) -> Result<(), CoreError> {
        positive("length", self.length)?;
        positive("routing_radius", self.routing_radius)?;
        positive("disk_radius", self.disk_radius)?;
        if self.routing_radius > self.disk_radius {
            return Err(CoreError::invalid(
                "routing_radius",
                self.routing_radius,
                "must not exceed the disk radius",
            ));
        }
        if self.disk_count < 2 {
            return Err(CoreError::invalid(
                "disk_count",
                f64::from(self.disk_count),
                "a section needs at least a base and an end disk",
            ));
        }
        Ok(())
    }

    /// Spacing between consecutive disks, cm (the paper: 6 cm).
    #[must_use]
    pub fn disk_spacing(&self) -> f64 {
        self.length / f64::from(self.disk_count - 1)
    }
}

/// The largest dimension of a robot, cm (100 m: anything larger is a typo).
pub const MAX_DIMENSION: f64 = 1e4;

fn positive(name: &'static str, value: f64) -> Result<(), CoreError> {
    if value.is_finite() && value > 0.0 && value <= MAX_DIMENSION {
        Ok(())
    } else {
        Err(CoreError::invalid(
            name,
            value,
            "must be finite, positive and at most 1e4 cm",
        ))
    }
}

/// A point of joint space.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Bending angle `θ`, rad, `θ ≥ 0` once [normalised](Self::normalized).
    pub theta: f64,
    /// Bending-plane angle `α`, rad (measured from the base `x` axis, about `z`).
    pub alpha: f64,
}

impl JointState {
    /// A joint state from `θ` and `α`, rad.
    #[must_use]
    pub const fn new(theta: f64, alpha: f64) -> Self {
        Self { theta, alpha }
    }

    /// The same configuration with `θ ≥ 0` and `α` wrapped to `(−π, π]`: `(−θ, α)` bends the
    /// same way as `(θ, α + π)`.
    #[must_use]
    pub fn normalized(self) -> Self {
        if self.theta < 0.0 {
            Self {
                theta: -self.theta,
                alpha: wrap_angle(self.alpha + PI),
            }
        } else {
            Self {
                theta: self.theta,
                alpha: wrap_angle(self.alpha),
            }
        }
    }
}

/// The PCC shape functions and their first two derivatives at one `θ`:
/// `g(θ) = (1 − cos θ)/θ`, `h(θ) = sin θ/θ`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShapeTerms {
    /// `g(θ)`, dimensionless.
    pub g: f64,
    /// `h(θ)`, dimensionless.
    pub h: f64,
    /// `g′(θ) = (θ sin θ − 1 + cos θ)/θ²`, per rad.
    pub dg: f64,
    /// `h′(θ) = (θ cos θ − sin θ)/θ²`, per rad.
    pub dh: f64,
    /// `g″(θ)`, per rad².
    pub ddg: f64,
    /// `h″(θ)`, per rad².
    pub ddh: f64,
}

impl ShapeTerms {
    /// `g(θ)` and `h(θ)` by their Taylor series alone, as [`at`](Self::at) evaluates them below
    /// [`SERIES_THRESHOLD`] (the same operations, so the same bits). Branch-free, for callers
    /// that select between it and the closed forms lane by lane.
    #[inline(always)]
    pub(crate) fn series(t: f64) -> (f64, f64) {
        let t2 = t * t;
        // Horner forms of the series, enough terms for full double precision at |θ| < 0.1.
        let g = t
            * (0.5
                - t2 * (1.0 / 24.0
                    - t2 * (1.0 / 720.0 - t2 * (1.0 / 40_320.0 - t2 * (1.0 / 3_628_800.0)))));
        let h = 1.0
            - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5_040.0 - t2 * (1.0 / 362_880.0))));
        (g, h)
    }

    /// Evaluates the shape functions at `θ` (rad, any sign: `g` and its even derivatives are
    /// odd in `θ`, `h` is even), by Taylor series below 0.1 rad and closed forms above.
    #[must_use]
    pub fn at(theta: f64) -> Self {
        let t = theta;
        if t.abs() < SERIES_THRESHOLD {
            let t2 = t * t;
            let (g, h) = Self::series(t);
            let dg = 0.5
                - t2 * (1.0 / 8.0
                    - t2 * (1.0 / 144.0 - t2 * (1.0 / 5_760.0 - t2 * (1.0 / 403_200.0))));
            let dh =
                -t * (1.0 / 3.0 - t2 * (1.0 / 30.0 - t2 * (1.0 / 840.0 - t2 * (1.0 / 45_360.0))));
            let ddg = -t * (0.25 - t2 * (1.0 / 36.0 - t2 * (1.0 / 960.0 - t2 * (1.0 / 50_400.0))));
            let ddh = -(1.0 / 3.0)
                + t2 * (0.1 - t2 * (1.0 / 168.0 - t2 * (1.0 / 6_480.0 - t2 * (1.0 / 443_520.0))));
            Self {
                g,
                h,
                dg,
                dh,
                ddg,
                ddh,
            }
        } else {
            let s = libm::sin(t);
            let c = libm::cos(t);
            let half = libm::sin(0.5 * t);
            // 1 − cos θ without cancellation.
            let v = 2.0 * half * half;
            let t2 = t * t;
            let t3 = t2 * t;
            let dg_num = t * s - v;
            let dh_num = t * c - s;
            Self {
                g: v / t,
                h: s / t,
                dg: dg_num / t2,
                dh: dh_num / t2,
                ddg: c / t - 2.0 * dg_num / t3,
                ddh: -s / t - 2.0 * dh_num / t3,
            }
        }
    }
}

/// Length changes `Δl_i` of the four cables, cm (eq 2): `Δl_i = r·θ·cos α_i` with
/// `α_i = α − (i−1)·π/2`. Positive is lengthening (the cable on the outside of the bend).
#[must_use]
pub fn cable_length_changes(geometry: &RobotGeometry, joint: JointState) -> [f64; 4] {
    let rt = geometry.routing_radius * joint.theta;
    let (s, c) = (libm::sin(joint.alpha), libm::cos(joint.alpha));
    // cos(α − kπ/2) for k = 0..3 is c, s, −c, −s.
    [rt * c, rt * s, -rt * c, -rt * s]
}

/// Joint state from the four cable length changes (eqs 3–4, read robustly): with
/// `c = (Δl₁ − Δl₃)/2 = rθ cos α` and `s = (Δl₂ − Δl₄)/2 = rθ sin α`,
/// `α = atan2(s, c)` and `θ = hypot(c, s)/r`.
///
/// The printed `α = arctan(Δl_{i+1}/Δl_i)` loses the quadrant and `θ = Δl_i/(r cos α)` divides
/// by zero at `α = ±π/2`; using all four cables also averages out an antagonistic pair's common
/// stretch. At `θ = 0`, `α` is undefined and returned as 0.
#[must_use]
pub fn joint_from_cable_lengths(geometry: &RobotGeometry, delta: [f64; 4]) -> JointState {
    let c = 0.5 * (delta[0] - delta[2]);
    let s = 0.5 * (delta[1] - delta[3]);
    JointState {
        theta: hypot(c, s) / geometry.routing_radius,
        alpha: libm::atan2(s, c),
    }
}

/// Orientation of the end disk in the base frame (eq 5): `R = Rz(α)·Ry(θ)·Rz(−α)`.
#[must_use]
pub fn orientation(joint: JointState) -> Matrix3<f64> {
    let (sa, ca) = (libm::sin(joint.alpha), libm::cos(joint.alpha));
    let (st, ct) = (libm::sin(joint.theta), libm::cos(joint.theta));
    Matrix3::new(
        ca * ca * ct + sa * sa,
        ca * sa * ct - ca * sa,
        ca * st,
        ca * sa * ct - ca * sa,
        sa * sa * ct + ca * ca,
        sa * st,
        -ca * st,
        -sa * st,
        ct,
    )
}

/// Tip position in the base frame, cm (eq 6, scaled by the length `l` that the printed equation
/// omits): `(l·cos α·g(θ), l·sin α·g(θ), l·h(θ))`.
///
/// ```
/// use cdcr_core::kinematics::tip_position;
/// use cdcr_core::{JointState, RobotGeometry};
///
/// let robot = RobotGeometry::default(); // the paper's 30 cm section
/// // Straight, the tip is on the z axis at the section's length.
/// let straight = tip_position(&robot, JointState::new(0.0, 0.0));
/// assert!((straight.z - 30.0).abs() < 1e-12 && straight.x.abs() < 1e-12);
/// // Bent by a quarter turn towards +y (α = π/2): an arc of radius l/θ, so the tip is at
/// // (0, l/θ, l/θ) with l/θ = 30/(π/2) ≈ 19.1 cm.
/// let bent = tip_position(&robot, JointState::new(core::f64::consts::FRAC_PI_2, core::f64::consts::FRAC_PI_2));
/// let r = 30.0 / core::f64::consts::FRAC_PI_2;
/// assert!(bent.x.abs() < 1e-12 && (bent.y - r).abs() < 1e-12 && (bent.z - r).abs() < 1e-12);
/// ```
#[must_use]
pub fn tip_position(geometry: &RobotGeometry, joint: JointState) -> Vector3<f64> {
    let shape = ShapeTerms::at(joint.theta);
    let l = geometry.length;
    let (sa, ca) = (libm::sin(joint.alpha), libm::cos(joint.alpha));
    Vector3::new(l * ca * shape.g, l * sa * shape.g, l * shape.h)
}

/// Joint state from the end disk's orientation alone (eq 9 and the direction of its `z` axis
/// `b`): `θ = atan2(hypot(b_x, b_y), b_z)`, which equals the printed `arccos(b_z)` for a unit `b`
/// but keeps full precision near 0, and `α = atan2(b_y, b_x)`. This is what an IMU on the end
/// disk gives.
#[must_use]
pub fn joint_from_orientation(rotation: &Matrix3<f64>) -> JointState {
    let (bx, by, bz) = (rotation[(0, 2)], rotation[(1, 2)], rotation[(2, 2)]);
    JointState {
        theta: libm::atan2(hypot(bx, by), bz),
        alpha: libm::atan2(by, bx),
    }
}

/// Joint state from a full pose (eqs 9–10): `θ` from the orientation as in
/// [`joint_from_orientation`], `α = atan2(q_y, q_x)` from the position (the printed
/// `arctan(q_y/q_x)` loses the quadrant).
#[must_use]
pub fn joint_from_pose(rotation: &Matrix3<f64>, position: &Vector3<f64>) -> JointState {
    let theta = joint_from_orientation(rotation).theta;
    JointState {
        theta,
        alpha: libm::atan2(position.y, position.x),
    }
}

/// Inverse kinematics from a tip position alone, cm → rad: the closed form, exact on the
/// reachable surface.
///
/// With `ρ = hypot(x, y)`, eq 6 gives `ρ/z = (1 − cos θ)/sin θ = tan(θ/2)`, so
/// `θ = 2·atan2(ρ, z)` (valid for `θ ∈ [0, 2π)`), and `α = atan2(y, x)`. A single section
/// only reaches a surface of task space; for a point off it this returns the configuration with
/// the same direction from the base (not the nearest one: that is [`nearest_reachable`]), and
/// [`reach_error`] says how far off the point was.
///
/// ```
/// use cdcr_core::kinematics::{inverse_kinematics, reach_error, tip_position};
/// use cdcr_core::nalgebra::Vector3;
/// use cdcr_core::{JointState, RobotGeometry};
///
/// let robot = RobotGeometry::default();
/// let joint = JointState::new(1.2, -0.7);
/// // A reachable tip position gives back the joint state it came from.
/// let back = inverse_kinematics(&tip_position(&robot, joint));
/// assert!((back.theta - 1.2).abs() < 1e-12 && (back.alpha + 0.7).abs() < 1e-12);
/// // A point off the reachable surface: the same direction, and how far off it was.
/// let off = Vector3::new(5.0, 0.0, 10.0);
/// assert!(reach_error(&robot, &off) > 1.0);
/// ```
#[must_use]
pub fn inverse_kinematics(position: &Vector3<f64>) -> JointState {
    let rho = hypot(position.x, position.y);
    JointState {
        theta: 2.0 * libm::atan2(rho, position.z),
        alpha: libm::atan2(position.y, position.x),
    }
}

/// Distance, cm, from `position` to the tip position of [`inverse_kinematics`]`(position)`:
/// zero (to rounding) for every reachable point, and never below the distance to the surface
/// ([`nearest_reachable`]'s residual).
#[must_use]
pub fn reach_error(geometry: &RobotGeometry, position: &Vector3<f64>) -> f64 {
    (tip_position(geometry, inverse_kinematics(position)) - position).norm()
}

/// Largest bending angle `θ` (rad) that [`nearest_reachable`] considers: the range of the closed
/// form `2·atan2(ρ, z)`, closed at `2π` (the backbone a full circle, the tip back at the base).
pub const THETA_MAX: f64 = TAU;

/// Below this distance from the closed form's tip, relative to the length, a point is on the
/// reachable surface to rounding and [`nearest_reachable`] returns the closed form as it is.
const ON_SURFACE: f64 = 1e-12;

/// Intervals of [`nearest_reachable`]'s coarse scan of `θ ∈ [0, 2π]` (π/32 ≈ 0.1 rad each).
const SCAN_INTERVALS: usize = 64;

/// Most Newton steps of [`nearest_reachable`] in one basin (it converges in about 5).
const NEWTON_STEPS: usize = 40;

/// Most halvings of one Newton step that does not descend.
const HALVINGS: usize = 60;

/// The reachable configuration nearest to a point, and how far the point is from it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reach {
    /// The configuration, rad: `θ ∈ [0, 2π]`, `α = atan2(y, x)` of the point.
    pub joint: JointState,
    /// Distance, cm, from the point to [`tip_position`]`(joint)`: 0 (to rounding) on the surface.
    pub residual: f64,
}

/// Inverse kinematics that meets the point halfway, cm → rad: the configuration within
/// `θ ∈ [0, `[`THETA_MAX`]`]`, `α ∈ (−π, π]` whose tip (eq 6) is nearest to `position`, and the
/// distance between them.
///
/// On the surface (the closed form's tip within `10⁻¹²·l` of the point) this is
/// [`inverse_kinematics`] bit for bit, so the round trip through [`tip_position`] is exact and
/// the straight robot `(0, 0, l)` gives `θ = 0` exactly. Off it: `α = atan2(y, x)` (the nearest
/// tip is in the point's half-plane because `g(θ) ≥ 0`; on the axis every `α` is as near and
/// this one is kept) and `θ` minimises `d²(θ) = (l·g(θ) − ρ)² + (l·h(θ) − z)²`: a scan of
/// 65 (`SCAN_INTERVALS + 1`) values of `θ`, then safeguarded Newton on `d²` (its first and
/// second derivatives from [`ShapeTerms`]) inside the bracket of each local minimum of the
/// scan, keeping the best (and the closed form if it is no farther). About 100 evaluations of
/// the shape functions, a few microseconds; `libm` only and a fixed sequence of operations, so
/// the same bits on every target. Non-finite input gives a non-finite residual.
#[must_use]
#[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN residuals return at once
pub fn nearest_reachable(geometry: &RobotGeometry, position: &Vector3<f64>) -> Reach {
    let closed = inverse_kinematics(position);
    let closed_residual = (tip_position(geometry, closed) - position).norm();
    let l = geometry.length;
    // `!(a > b)` also returns NaN residuals at once.
    if !(closed_residual > ON_SURFACE * l) {
        return Reach {
            joint: closed,
            residual: closed_residual,
        };
    }
    let rho = hypot(position.x, position.y);
    let z = position.z;
    // d²(θ) and its first two derivatives.
    let profile = |theta: f64| {
        let s = ShapeTerms::at(theta);
        let u = l * s.g - rho;
        let w = l * s.h - z;
        [
            u * u + w * w,
            2.0 * l * (u * s.dg + w * s.dh),
            2.0 * l * (l * (s.dg * s.dg + s.dh * s.dh) + u * s.ddg + w * s.ddh),
        ]
    };
    #[allow(clippy::cast_precision_loss)]
    let spacing = THETA_MAX / SCAN_INTERVALS as f64;
    #[allow(clippy::cast_precision_loss)]
    let node = |k: usize| k as f64 * spacing;
    let scan: [f64; SCAN_INTERVALS + 1] = core::array::from_fn(|k| profile(node(k))[0]);
    let mut best: Option<(f64, f64)> = None;
    for k in 0..=SCAN_INTERVALS {
        let left_higher = k == 0 || scan[k] < scan[k - 1];
        let right_not_lower = k == SCAN_INTERVALS || scan[k] <= scan[k + 1];
        if !(left_higher && right_not_lower) {
            continue;
        }
        let lo = node(k.saturating_sub(1));
        let hi = node((k + 1).min(SCAN_INTERVALS));
        let (theta, d2) = newton_minimum(&profile, lo, hi, node(k));
        if best.is_none_or(|(_, b)| d2 < b) {
            best = Some((theta, d2));
        }
    }
    let Some((theta, _)) = best else {
        // Only NaN distances leave no minimum; the closed form then carries them.
        return Reach {
            joint: closed,
            residual: closed_residual,
        };
    };
    let joint = JointState::new(theta, closed.alpha);
    let residual = (tip_position(geometry, joint) - position).norm();
    if closed_residual <= residual {
        Reach {
            joint: closed,
            residual: closed_residual,
        }
    } else {
        Reach { joint, residual }
    }
}

/// A local minimum of `f` on `[lo, hi]` from `start` by Newton's method on `f′`, safeguarded:
/// a step must stay in the bracket and not increase `f` (else it is halved), except the small
/// steps of the quadratically convergent end game; where `f″ ≤ 0` it heads for the downhill end
/// of the bracket. `f` returns `[f, f′, f″]`. Returns `(θ, f(θ))`.
// `!(a <= b)` on purpose: a NaN cost is never a decrease.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn newton_minimum(f: &impl Fn(f64) -> [f64; 3], lo: f64, hi: f64, start: f64) -> (f64, f64) {
    let mut t = start;
    let mut here = f(t);
    for _ in 0..NEWTON_STEPS {
        let [value, slope, curvature] = here;
        let convex = curvature > 0.0;
        let target = if convex {
            t - slope / curvature
        } else if slope > 0.0 {
            lo
        } else {
            hi
        };
        let mut next = target.clamp(lo, hi);
        if next == t || !next.is_finite() {
            break;
        }
        // Within 1e-6 rad of a convex minimum Newton converges quadratically: accept its steps
        // as they are, whose decrease is below the rounding of `f`.
        let end_game = convex && (next - t).abs() <= 1e-6;
        let mut there = f(next);
        if !end_game {
            let mut halvings = 0;
            while !(there[0] <= value) && halvings < HALVINGS {
                next = 0.5 * (t + next);
                there = f(next);
                halvings += 1;
            }
            if !(there[0] <= value) {
                break;
            }
        }
        let moved = (next - t).abs();
        t = next;
        here = there;
        if moved <= 4.0 * f64::EPSILON * (1.0 + t) {
            break;
        }
    }
    (t, here[0])
}

/// The analytic Jacobian `J(Θ) = ∂(x, y, z)/∂(θ, α)`, cm/rad (eq 12, re-derived; the printed
/// entries are garbled):
///
/// `J = l·[[cos α·g′, −sin α·g], [sin α·g′, cos α·g], [h′, 0]]`.
#[must_use]
pub fn jacobian(geometry: &RobotGeometry, joint: JointState) -> Matrix3x2<f64> {
    let shape = ShapeTerms::at(joint.theta);
    let l = geometry.length;
    let (sa, ca) = (libm::sin(joint.alpha), libm::cos(joint.alpha));
    Matrix3x2::new(
        l * ca * shape.dg,
        -l * sa * shape.g,
        l * sa * shape.dg,
        l * ca * shape.g,
        l * shape.dh,
        0.0,
    )
}

/// Derivatives of the Jacobian with respect to `θ` and `α` (cm/rad²), the ingredients of the
/// error model's `E_t` (eq 14): `∂(J·Θ̇)/∂θ = (∂J/∂θ)·Θ̇`.
#[must_use]
pub fn jacobian_partials(
    geometry: &RobotGeometry,
    joint: JointState,
) -> (Matrix3x2<f64>, Matrix3x2<f64>) {
    let shape = ShapeTerms::at(joint.theta);
    let l = geometry.length;
    let (sa, ca) = (libm::sin(joint.alpha), libm::cos(joint.alpha));
    let d_theta = Matrix3x2::new(
        l * ca * shape.ddg,
        -l * sa * shape.dg,
        l * sa * shape.ddg,
        l * ca * shape.dg,
        l * shape.ddh,
        0.0,
    );
    let d_alpha = Matrix3x2::new(
        -l * sa * shape.dg,
        -l * ca * shape.g,
        l * ca * shape.dg,
        -l * sa * shape.g,
        0.0,
        0.0,
    );
    (d_theta, d_alpha)
}

/// Cable speeds `d(Δl_i)/dt`, cm/s (eq 29, with `d = r`, `φ = α`, `Γ_i = (i−1)·π/2`):
/// `r·(θ̇·cos(α − Γ_i) − θ·α̇·sin(α − Γ_i))`. `rates` is `(θ̇, α̇)` in rad/s.
#[must_use]
pub fn cable_speeds(geometry: &RobotGeometry, joint: JointState, rates: [f64; 2]) -> [f64; 4] {
    let r = geometry.routing_radius;
    let (s, c) = (libm::sin(joint.alpha), libm::cos(joint.alpha));
    let [dtheta, dalpha] = rates;
    let along = r * dtheta;
    let across = r * joint.theta * dalpha;
    // (cos, sin)(α − kπ/2) for k = 0..3: (c, s), (s, −c), (−c, −s), (−s, c).
    [
        along * c - across * s,
        along * s + across * c,
        -along * c + across * s,
        -along * s - across * c,
    ]
}

/// `√(x² + y²)` without undue overflow or underflow: `libm::hypot` (libm 0.2's, after musl's
/// `hypot.c`, MIT) bit for bit, with `f64::sqrt` for its square root. IEEE 754 rounds a square
/// root exactly, so the bits are libm's; but libm's own `sqrt` is a software loop in WebAssembly
/// (its instruction needs a nightly feature there), and `f64::sqrt` is the instruction on every
/// target. `hypot_is_libms` checks the bits.
#[must_use]
pub fn hypot(x: f64, y: f64) -> f64 {
    /// `x²` as an unevaluated sum `hi + lo` (Dekker's split at 2²⁷ + 1).
    fn square(x: f64) -> (f64, f64) {
        const SPLIT: f64 = 134_217_729.0;
        let xc = x * SPLIT;
        let xh = x - xc + xc;
        let xl = x - xh;
        let hi = x * x;
        let lo = xh * xh - hi + 2. * xh * xl + xl * xl;
        (hi, lo)
    }
    let (x1p700, x1p_700) = (
        f64::from_bits(0x6bb0_0000_0000_0000),
        f64::from_bits(0x1430_0000_0000_0000),
    );
    // |x| ≥ |y|.
    let (mut ux, mut uy) = (x.to_bits() & (u64::MAX >> 1), y.to_bits() & (u64::MAX >> 1));
    if ux < uy {
        core::mem::swap(&mut ux, &mut uy);
    }
    let (ex, ey) = (ux >> 52, uy >> 52);
    let (mut x, mut y) = (f64::from_bits(ux), f64::from_bits(uy));
    // hypot(±∞, NaN) is +∞.
    if ey == 0x7ff {
        return y;
    }
    if ex == 0x7ff || uy == 0 {
        return x;
    }
    if ex - ey > 64 {
        return x + y;
    }
    // Scaled so that the squares neither overflow nor underflow.
    let mut z = 1.0;
    if ex > 0x3ff + 510 {
        z = x1p700;
        x *= x1p_700;
        y *= x1p_700;
    } else if ey < 0x3ff - 450 {
        z = x1p_700;
        x *= x1p700;
        y *= x1p700;
    }
    let (hx, lx) = square(x);
    let (hy, ly) = square(y);
    z * (ly + lx + hy + hx).sqrt()
}

/// Wraps an angle to `(−π, π]`, rad.
#[must_use]
pub fn wrap_angle(angle: f64) -> f64 {
    let wrapped = angle - TAU * ((angle + PI) / TAU).floor();
    // floor puts exact odd multiples of π at −π; the interval is half-open the other way.
    if wrapped <= -PI {
        wrapped + TAU
    } else {
        wrapped
    }
}

/// The representative of `angle` (mod 2π) closest to `previous`, rad: the step of `α`
/// unwrapping that keeps a sampled trajectory continuous.
#[must_use]
pub fn unwrap_angle(previous: f64, angle: f64) -> f64 {
    previous + wrap_angle(angle - previous)
}

/// Unwraps a sequence of angles in place (rad), so that consecutive samples differ by at most π.
pub fn unwrap_angles(angles: &mut [f64]) {
    for k in 1..angles.len() {
        angles[k] = unwrap_angle(angles[k - 1], angles[k]);
    }
}

/// Angle of cable `i` (0-based) relative to the bending plane: `Γ_i = i·π/2` (eqs 2, 29).
#[must_use]
pub fn cable_angle(index: usize) -> f64 {
    #[allow(clippy::cast_precision_loss)]
    let k = index as f64;
    k * FRAC_PI_2
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use proptest::prelude::*;

    #[test]
    #[allow(clippy::disallowed_methods)] // libm's hypot, the reference
    fn hypot_is_libms() {
        // Every exponent (random bit patterns), near neighbours, zeros, subnormals, infinities
        // and NaNs: the bits of libm::hypot.
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || crate::xorshift64(&mut seed);
        let specials = [
            0.0,
            -0.0,
            1.0,
            -3.0,
            4.0,
            1e-310,
            f64::MIN_POSITIVE,
            f64::MAX,
            1e300,
            1e-300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        let mut pairs: Vec<(f64, f64)> = specials
            .iter()
            .flat_map(|&a| specials.iter().map(move |&b| (a, b)))
            .collect();
        for _ in 0..100_000 {
            let (a, b) = (f64::from_bits(next()), f64::from_bits(next()));
            pairs.push((a, b));
            // Close in magnitude, and within a few hundred exponents of 1, as a robot's are.
            let near = f64::from_bits(a.to_bits() ^ (next() & 0xf_ffff_ffff));
            pairs.push((a, near));
            #[allow(clippy::cast_precision_loss)]
            let scale = ((next() >> 11) as f64 / (1_u64 << 53) as f64 - 0.5) * 100.0;
            pairs.push((scale, scale * 0.37));
        }
        for (a, b) in pairs {
            let (got, want) = (hypot(a, b), libm::hypot(a, b));
            assert!(
                got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
                "hypot({a:e}, {b:e}) = {got:e}, libm {want:e}"
            );
        }
    }

    const PAPER_THETA: f64 = 5.0 * PI / 6.0;
    const PAPER_ALPHA: f64 = PI / 3.0;

    #[test]
    fn paper_check_value() {
        // Paper, simulation 1: θ = 5π/6, α = π/3 gives (10.69, 18.52, 5.73) cm.
        let p = tip_position(
            &RobotGeometry::default(),
            JointState::new(PAPER_THETA, PAPER_ALPHA),
        );
        assert!((p.x - 10.69).abs() < 0.01, "x = {}", p.x);
        assert!((p.y - 18.52).abs() < 0.01, "y = {}", p.y);
        assert!((p.z - 5.73).abs() < 0.01, "z = {}", p.z);
    }

    #[test]
    fn straight_robot_is_on_the_axis() {
        let g = RobotGeometry::default();
        for alpha in [-3.0, -1.0, 0.0, 0.5, 2.0, PI] {
            let p = tip_position(&g, JointState::new(0.0, alpha));
            assert_eq!(p, Vector3::new(0.0, 0.0, g.length));
        }
        let j = inverse_kinematics(&Vector3::new(0.0, 0.0, 30.0));
        assert_eq!(j.theta, 0.0);
    }

    #[test]
    fn series_and_closed_forms_agree_at_the_switch() {
        let below = ShapeTerms::at(SERIES_THRESHOLD * (1.0 - 1e-12));
        let above = ShapeTerms::at(SERIES_THRESHOLD);
        for (a, b) in [
            (below.g, above.g),
            (below.h, above.h),
            (below.dg, above.dg),
            (below.dh, above.dh),
            (below.ddg, above.ddg),
            (below.ddh, above.ddh),
        ] {
            assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn orientation_is_a_rotation_whose_z_axis_gives_the_joint_state() {
        let j = JointState::new(PAPER_THETA, PAPER_ALPHA);
        let r = orientation(j);
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-14);
        assert!((r.determinant() - 1.0).abs() < 1e-14);
        let back = joint_from_orientation(&r);
        assert!((back.theta - j.theta).abs() < 1e-12 && (back.alpha - j.alpha).abs() < 1e-12);
        let pose = joint_from_pose(&r, &tip_position(&RobotGeometry::default(), j));
        assert!((pose.alpha - j.alpha).abs() < 1e-12);
    }

    #[test]
    fn end_disk_z_axis_is_the_backbone_tangent() {
        // Growing the arc at constant curvature moves the tip along the end disk's z axis.
        let g = RobotGeometry::default();
        let j = JointState::new(1.1, -2.3);
        let step = 1e-6;
        let grown = |dl: f64| {
            let l = g.length + dl;
            tip_position(
                &RobotGeometry { length: l, ..g },
                JointState::new(j.theta * l / g.length, j.alpha),
            )
        };
        let tangent = (grown(step) - grown(-step)) / (2.0 * step);
        let b = orientation(j).column(2).into_owned();
        assert!((tangent - b).norm() < 1e-8, "{tangent} vs {b}");
    }

    #[test]
    fn wrap_and_unwrap() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(0.5 + 4.0 * TAU) - 0.5).abs() < 1e-12);
        let mut a: Vec<f64> = (0..200).map(|k| wrap_angle(0.1 * f64::from(k))).collect();
        unwrap_angles(&mut a);
        for (k, v) in a.iter().enumerate() {
            #[allow(clippy::cast_precision_loss)]
            let expect = 0.1 * k as f64;
            assert!((v - expect).abs() < 1e-9, "{k}: {v}");
        }
    }

    #[test]
    fn negative_theta_normalises_to_the_same_shape() {
        let g = RobotGeometry::default();
        let j = JointState::new(-0.7, 0.4);
        let n = j.normalized();
        assert!(n.theta > 0.0);
        assert!((tip_position(&g, j) - tip_position(&g, n)).norm() < 1e-13);
    }

    #[test]
    fn jacobian_matches_central_differences_down_to_tiny_bends() {
        let g = RobotGeometry::default();
        for &theta in &[
            1e-7,
            1e-5,
            1e-3,
            0.05,
            0.0999,
            0.1,
            0.5,
            1.5,
            PAPER_THETA,
            2.9,
        ] {
            for &alpha in &[-2.9, -1.0, 0.0, 0.7, 3.1] {
                let j = JointState::new(theta, alpha);
                let jac = jacobian(&g, j);
                let step = 1e-6;
                let dt = (tip_position(&g, JointState::new(theta + step, alpha))
                    - tip_position(&g, JointState::new(theta - step, alpha)))
                    / (2.0 * step);
                let da = (tip_position(&g, JointState::new(theta, alpha + step))
                    - tip_position(&g, JointState::new(theta, alpha - step)))
                    / (2.0 * step);
                for row in 0..3 {
                    let tol_t = 1e-7 * (1.0 + dt[row].abs());
                    assert!(
                        (jac[(row, 0)] - dt[row]).abs() < tol_t,
                        "θ={theta} α={alpha} ∂/∂θ"
                    );
                    // ∂/∂α scales with θ: compare relative to its own size.
                    let tol_a = 1e-7 * (da.norm() + 1e-12);
                    assert!(
                        (jac[(row, 1)] - da[row]).abs() < tol_a,
                        "θ={theta} α={alpha} ∂/∂α"
                    );
                }
            }
        }
    }

    #[test]
    fn jacobian_partials_match_central_differences() {
        let g = RobotGeometry::default();
        for &theta in &[1e-7, 1e-3, 0.09, 0.11, 1.0, 2.5] {
            for &alpha in &[-2.0, 0.3, 2.8] {
                let j = JointState::new(theta, alpha);
                let (d_theta, d_alpha) = jacobian_partials(&g, j);
                let step = 1e-6;
                let nt = (jacobian(&g, JointState::new(theta + step, alpha))
                    - jacobian(&g, JointState::new(theta - step, alpha)))
                    / (2.0 * step);
                let na = (jacobian(&g, JointState::new(theta, alpha + step))
                    - jacobian(&g, JointState::new(theta, alpha - step)))
                    / (2.0 * step);
                assert!(
                    (d_theta - nt).norm() < 1e-6 * (1.0 + nt.norm()),
                    "θ={theta}"
                );
                assert!(
                    (d_alpha - na).norm() < 1e-6 * (1.0 + na.norm()),
                    "θ={theta}"
                );
            }
        }
    }

    #[test]
    fn cable_speeds_are_the_time_derivative_of_cable_lengths() {
        let g = RobotGeometry::default();
        let j = JointState::new(0.8, -1.2);
        let rates = [0.7, -1.9];
        let step = 1e-6;
        let ahead = cable_length_changes(
            &g,
            JointState::new(j.theta + step * rates[0], j.alpha + step * rates[1]),
        );
        let behind = cable_length_changes(
            &g,
            JointState::new(j.theta - step * rates[0], j.alpha - step * rates[1]),
        );
        let speeds = cable_speeds(&g, j, rates);
        for i in 0..4 {
            let numeric = (ahead[i] - behind[i]) / (2.0 * step);
            assert!((speeds[i] - numeric).abs() < 1e-7, "cable {i}");
            // Eq 29 written with Γ_i.
            let gamma = cable_angle(i);
            let eq29 = g.routing_radius
                * (rates[0] * libm::cos(j.alpha - gamma)
                    - j.theta * rates[1] * libm::sin(j.alpha - gamma));
            assert!((speeds[i] - eq29).abs() < 1e-12, "cable {i} vs eq 29");
        }
    }

    #[test]
    fn opposite_cables_cancel() {
        let d = cable_length_changes(&RobotGeometry::default(), JointState::new(1.3, 0.4));
        assert!((d[0] + d[2]).abs() < 1e-15 && (d[1] + d[3]).abs() < 1e-15);
    }

    #[test]
    fn geometry_validation_names_the_field() {
        let bad = RobotGeometry {
            length: -1.0,
            ..RobotGeometry::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(CoreError::InvalidParameter { path, .. }) if path == "length"
        ));
        let nan = RobotGeometry {
            routing_radius: f64::NAN,
            ..RobotGeometry::default()
        };
        assert!(nan.validate().is_err());
        assert!(RobotGeometry::default().validate().is_ok());
        assert!((RobotGeometry::default().disk_spacing() - 6.0).abs() < 1e-15);
    }

    fn joint_strategy() -> impl Strategy<Value = JointState> {
        // θ ∈ [1e-6, 5π/6 + 0.3], α ∈ (−π, π].
        (1e-6..=(PAPER_THETA + 0.3), -PI..=PI).prop_map(|(theta, alpha): (f64, f64)| {
            JointState::new(theta, if alpha == -PI { PI } else { alpha })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn fk_then_ik_is_identity(j in joint_strategy()) {
            let g = RobotGeometry::default();
            let p = tip_position(&g, j);
            let back = inverse_kinematics(&p);
            prop_assert!((back.theta - j.theta).abs() < 1e-9, "θ {} → {}", j.theta, back.theta);
            prop_assert!(wrap_angle(back.alpha - j.alpha).abs() < 1e-9,
                "α {} → {}", j.alpha, back.alpha);
            prop_assert!((tip_position(&g, back) - p).norm() < 1e-9);
            prop_assert!(reach_error(&g, &p) < 1e-9);
        }

        #[test]
        fn cable_lengths_round_trip(j in joint_strategy(), r in 0.3f64..2.0) {
            let g = RobotGeometry { routing_radius: r, ..RobotGeometry::default() };
            let back = joint_from_cable_lengths(&g, cable_length_changes(&g, j));
            prop_assert!((back.theta - j.theta).abs() < 1e-12 * (1.0 + j.theta));
            prop_assert!(wrap_angle(back.alpha - j.alpha).abs() < 1e-9);
            let again = cable_length_changes(&g, back);
            let orig = cable_length_changes(&g, j);
            for i in 0..4 {
                prop_assert!((again[i] - orig[i]).abs() < 1e-13);
            }
        }

        #[test]
        fn tip_stays_within_reach(j in joint_strategy()) {
            // An inextensible backbone: the chord never exceeds its length.
            let g = RobotGeometry::default();
            prop_assert!(tip_position(&g, j).norm() <= g.length * (1.0 + 1e-14));
        }
    }

    /// The paper's check value as the README types it, rounded to 0.01 cm.
    const README_POINT: [f64; 3] = [10.69, 18.52, 5.73];

    /// Distance from `p` to the tip at `(θ, α)`.
    fn distance(g: &RobotGeometry, theta: f64, alpha: f64, p: &Vector3<f64>) -> f64 {
        (tip_position(g, JointState::new(theta, alpha)) - p).norm()
    }

    /// The unit normal of the reachable surface at `j` (θ away from 0).
    fn surface_normal(g: &RobotGeometry, j: JointState) -> Vector3<f64> {
        let jac = jacobian(g, j);
        jac.column(0).cross(&jac.column(1)).normalize()
    }

    /// Checks what every answer of [`nearest_reachable`] must satisfy at `p`: joint limits, the
    /// residual is the distance to its tip and at most the closed form's, and no nearby
    /// configuration is closer.
    fn assert_nearest(g: &RobotGeometry, p: &Vector3<f64>) -> Reach {
        let reach = nearest_reachable(g, p);
        let Reach { joint, residual } = reach;
        assert!(
            (0.0..=THETA_MAX).contains(&joint.theta),
            "θ = {}",
            joint.theta
        );
        assert!(
            joint.alpha > -PI && joint.alpha <= PI,
            "α = {}",
            joint.alpha
        );
        let to_tip = distance(g, joint.theta, joint.alpha, p);
        assert!(
            (to_tip - residual).abs() <= 1e-12 * g.length,
            "{to_tip} vs {residual}"
        );
        assert!(
            residual <= reach_error(g, p),
            "{p}: {residual} > the closed form's"
        );
        // Rounding of the distance near its minimum: its square is flat there.
        let slack = 1e-9 * g.length;
        for step in [1e-7, 1e-4, 1e-2, 0.3] {
            for (dt, da) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 1.0)] {
                let theta = (joint.theta + dt * step).clamp(0.0, THETA_MAX);
                let other = distance(g, theta, joint.alpha + da * step, p);
                assert!(
                    residual <= other + slack,
                    "{p}: ({theta}, {}) is at {other} < {residual}",
                    joint.alpha + da * step
                );
            }
        }
        reach
    }

    #[test]
    fn nearest_on_the_surface_is_the_closed_form() {
        let g = RobotGeometry::default();
        let p = tip_position(&g, JointState::new(PAPER_THETA, PAPER_ALPHA));
        let reach = nearest_reachable(&g, &p);
        assert_eq!(reach.joint, inverse_kinematics(&p));
        assert!(reach.residual < 1e-13, "{}", reach.residual);
        assert!((reach.joint.theta - PAPER_THETA).abs() < 1e-12);
        assert!((reach.joint.alpha - PAPER_ALPHA).abs() < 1e-12);
    }

    #[test]
    fn nearest_through_the_straight_pose() {
        let g = RobotGeometry::default();
        // On the surface: exactly straight, exactly no residual.
        let straight = nearest_reachable(&g, &Vector3::new(0.0, 0.0, g.length));
        assert_eq!(straight.joint, JointState::new(0.0, 0.0));
        assert_eq!(straight.residual, 0.0);
        // On the axis, off the surface: above l/2 the straight tip is still the nearest.
        for z in [31.0, 29.9, 20.0, 16.0] {
            let p = Vector3::new(0.0, 0.0, z);
            let reach = assert_nearest(&g, &p);
            assert_eq!(reach.joint.theta, 0.0, "z = {z}");
            assert!(
                (reach.residual - (g.length - z).abs()).abs() < 1e-12,
                "z = {z}"
            );
        }
        // Below l/2 the tip folded back onto the base (θ = 2π) is nearer.
        for z in [14.0, 8.0, 0.5] {
            let low = assert_nearest(&g, &Vector3::new(0.0, 0.0, z));
            assert!(
                low.joint.theta > PI && low.residual <= z + 1e-12,
                "z = {z}: {low:?}"
            );
        }
        // Just beside the axis the answer moves continuously through the series branch.
        for x in [1e-9, 1e-6, 1e-3, 0.05] {
            let p = Vector3::new(x, -x, 29.5);
            let reach = assert_nearest(&g, &p);
            assert!(reach.joint.theta < 0.01, "x = {x}: {reach:?}");
            assert!((reach.residual - 0.5).abs() < 1e-3, "x = {x}: {reach:?}");
        }
    }

    #[test]
    fn nearest_meets_the_readme_point_halfway() {
        let g = RobotGeometry::default();
        let p = Vector3::from(README_POINT);
        assert!(
            reach_error(&g, &p) > 1e-4,
            "the rounded point is off the surface"
        );
        let reach = assert_nearest(&g, &p);
        assert!(reach.residual > 0.0 && reach.residual < 1e-3, "{reach:?}");
        assert!((reach.joint.theta - PAPER_THETA).abs() < 1e-3, "{reach:?}");
        assert!((reach.joint.alpha - PAPER_ALPHA).abs() < 1e-3, "{reach:?}");
        // The error is along the surface normal: no first-order improvement is left.
        let miss = tip_position(&g, reach.joint) - p;
        let along = jacobian(&g, reach.joint).transpose() * miss;
        assert!(along.norm() < 1e-9 * g.length, "{along}");
    }

    #[test]
    fn nearest_of_the_base_is_the_closed_circle() {
        // θ = 2π folds the tip back onto the base: the nearest configuration of the origin.
        let g = RobotGeometry::default();
        let reach = assert_nearest(&g, &Vector3::zeros());
        assert!((reach.joint.theta - THETA_MAX).abs() < 1e-9, "{reach:?}");
        assert!(reach.residual < 1e-12, "{reach:?}");
    }

    #[test]
    fn unreachable_far_points_keep_a_large_residual() {
        let g = RobotGeometry::default();
        for p in [
            Vector3::new(100.0, 0.0, 0.0),
            Vector3::new(-40.0, 25.0, 60.0),
            Vector3::new(0.0, 0.0, -80.0),
            Vector3::new(3.0, -70.0, -10.0),
            Vector3::new(1e6, 1e6, 1e6),
        ] {
            let reach = assert_nearest(&g, &p);
            // No tip is farther than l from the base.
            assert!(
                reach.residual >= p.norm() - g.length - 1e-9,
                "{p}: {reach:?}"
            );
            assert!(
                reach.residual > 0.9 * (p.norm() - g.length),
                "{p}: {reach:?}"
            );
        }
        let above = nearest_reachable(&g, &Vector3::new(0.0, 0.0, 100.0));
        assert_eq!(above.joint.theta, 0.0);
        assert!((above.residual - 70.0).abs() < 1e-12);
        let nan = nearest_reachable(&g, &Vector3::new(f64::NAN, 0.0, 1.0));
        assert!(nan.residual.is_nan());
    }

    #[test]
    fn nearest_is_deterministic() {
        let g = RobotGeometry::default();
        let p = Vector3::new(-7.25, 3.5, 12.0);
        let a = nearest_reachable(&g, &p);
        let b = nearest_reachable(&g, &p);
        assert_eq!(a.joint.theta.to_bits(), b.joint.theta.to_bits());
        assert_eq!(a.joint.alpha.to_bits(), b.joint.alpha.to_bits());
        assert_eq!(a.residual.to_bits(), b.residual.to_bits());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1000))]

        #[test]
        fn nearest_round_trips_surface_points(
            theta in 1e-9..(THETA_MAX - 1e-3),
            alpha in -PI..PI,
            length in 5.0f64..60.0,
        ) {
            let g = RobotGeometry { length, ..RobotGeometry::default() };
            let j = JointState::new(theta, alpha);
            let p = tip_position(&g, j);
            let reach = nearest_reachable(&g, &p);
            prop_assert_eq!(reach.joint, inverse_kinematics(&p));
            prop_assert!(reach.residual < 1e-12 * length, "{}", reach.residual);
            prop_assert!((reach.joint.theta - theta).abs() < 1e-9, "θ {} → {}", theta,
                reach.joint.theta);
            prop_assert!(wrap_angle(reach.joint.alpha - alpha).abs() < 1e-9);
            prop_assert!((tip_position(&g, reach.joint) - p).norm() < 1e-12 * length);
        }

        #[test]
        fn nearest_undoes_a_step_along_the_normal(
            theta in 0.2f64..2.8,
            alpha in -3.1f64..3.1,
            offset in -0.8f64..0.8,
        ) {
            // A point `offset` cm off the surface along its normal, closer than the surface's
            // radii of curvature: the nearest configuration is where it came from.
            let g = RobotGeometry::default();
            let j = JointState::new(theta, alpha);
            let p = tip_position(&g, j) + offset * surface_normal(&g, j);
            let reach = assert_nearest(&g, &p);
            prop_assert!((reach.residual - offset.abs()).abs() < 1e-9,
                "{} vs {offset}", reach.residual);
            prop_assert!((reach.joint.theta - theta).abs() < 1e-7, "θ {theta} → {:?}", reach);
            prop_assert!(wrap_angle(reach.joint.alpha - alpha).abs() < 1e-7);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn nearest_beats_a_dense_grid(
            x in -45.0f64..45.0,
            y in -45.0f64..45.0,
            z in -45.0f64..45.0,
        ) {
            // Brute force over θ ∈ [0, 2π] × α ∈ (−π, π]: the answer is at least as near as the
            // best of 1024 × 96 configurations (less the grid's own coarseness, which only
            // helps the grid if our search missed a basin).
            let g = RobotGeometry::default();
            let p = Vector3::new(x, y, z);
            let reach = assert_nearest(&g, &p);
            let mut grid_best = f64::INFINITY;
            for a in 0..96 {
                let alpha = -PI + TAU * (f64::from(a) + 0.5) / 96.0;
                for t in 0..=1024 {
                    let theta = THETA_MAX * f64::from(t) / 1024.0;
                    grid_best = grid_best.min(distance(&g, theta, alpha, &p));
                }
            }
            prop_assert!(reach.residual <= grid_best + 1e-9, "{p}: {reach:?} vs grid {grid_best}");
            // And the grid, with α in the point's half-plane, gets close to it.
            let alpha = reach.joint.alpha;
            let plane_best = (0..=4096)
                .map(|t| distance(&g, THETA_MAX * f64::from(t) / 4096.0, alpha, &p))
                .fold(f64::INFINITY, f64::min);
            prop_assert!(plane_best >= reach.residual - 1e-9);
            prop_assert!(plane_best - reach.residual < 0.01, "{plane_best} vs {reach:?}");
        }
    }
}
