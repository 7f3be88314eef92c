//! `cdcr fk` and `cdcr ik`.
//!
//! `cdcr ik` meets the user halfway: a one-section robot of fixed length reaches only a surface
//! of task space, so it prints the nearest reachable configuration and how far the point is
//! from its tip, `{"alpha":…, "residual_cm":…, "theta":…}`, and refuses (exit 2) only when that
//! distance exceeds `--tolerance` (default 1 % of the length: 0.3 cm for the paper's 30 cm
//! robot).

use cdcr_core::kinematics::{JointState, RobotGeometry, nearest_reachable, tip_position};
use cdcr_core::nalgebra::Vector3;
use clap::Args;
use serde_json::json;

use crate::Failure;

/// Arguments of `cdcr fk`.
#[derive(Args)]
pub struct FkArgs {
    /// Bending angle θ, rad.
    #[arg(long, allow_negative_numbers = true)]
    theta: f64,
    /// Bending-plane angle α, rad.
    #[arg(long, allow_negative_numbers = true)]
    alpha: f64,
    /// Backbone length l, cm.
    #[arg(long, default_value_t = RobotGeometry::default().length, allow_negative_numbers = true)]
    length: f64,
}

/// Arguments of `cdcr ik`.
#[derive(Args)]
pub struct IkArgs {
    /// Tip x, cm.
    #[arg(long, allow_negative_numbers = true)]
    x: f64,
    /// Tip y, cm.
    #[arg(long, allow_negative_numbers = true)]
    y: f64,
    /// Tip z, cm.
    #[arg(long, allow_negative_numbers = true)]
    z: f64,
    /// Backbone length l, cm.
    #[arg(long, default_value_t = RobotGeometry::default().length, allow_negative_numbers = true)]
    length: f64,
    /// Largest accepted distance, cm, from the point to the nearest reachable tip [default: 1 %
    /// of the length, 0.3 cm at 30 cm].
    #[arg(long, allow_negative_numbers = true)]
    tolerance: Option<f64>,
}

/// The default `--tolerance`, as a fraction of the length: 0.3 cm on the paper's 30 cm robot,
/// and it scales with `--length`. Coordinates rounded to 0.01 cm are off the surface by at most
/// `√3·0.005 ≈ 0.009` cm, and rounded to 0.1 cm by 0.09 cm, well inside it; it is about the
/// smallest mean tracking error of our Table 2 and an order below the paper's (2.2–4.3 cm), so
/// the nearest configuration is as good a target as the point. Farther than 1 % of the length
/// is more likely a typo, or a point of another robot, than rounding.
pub const DEFAULT_TOLERANCE: f64 = 0.01;

fn finite(name: &str, value: f64) -> Result<f64, Failure> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(Failure::input(format!(
            "--{name} must be a finite number, got {value}"
        )))
    }
}

fn geometry(length: f64) -> Result<RobotGeometry, Failure> {
    let geometry = RobotGeometry {
        length: finite("length", length)?,
        ..RobotGeometry::default()
    };
    geometry
        .validate()
        .map_err(|e| Failure::input(e.to_string()))?;
    Ok(geometry)
}

/// Forward kinematics (eq 6 scaled by l).
pub fn fk(args: &FkArgs) -> Result<String, Failure> {
    let joint = JointState::new(finite("theta", args.theta)?, finite("alpha", args.alpha)?);
    if joint.theta < 0.0 {
        return Err(Failure::input(format!(
            "--theta must be ≥ 0 (bend the other way with α + π), got {}",
            joint.theta
        )));
    }
    let p = tip_position(&geometry(args.length)?, joint);
    Ok(json!({ "x": p.x, "y": p.y, "z": p.z }).to_string())
}

/// Inverse kinematics from a position: the nearest reachable configuration (θ, α) and the
/// distance from the point to its tip, refused beyond the tolerance.
pub fn ik(args: &IkArgs) -> Result<String, Failure> {
    let p = Vector3::new(
        finite("x", args.x)?,
        finite("y", args.y)?,
        finite("z", args.z)?,
    );
    let geometry = geometry(args.length)?;
    let tolerance = match args.tolerance {
        Some(tolerance) => {
            let tolerance = finite("tolerance", tolerance)?;
            if tolerance < 0.0 {
                return Err(Failure::input(format!(
                    "--tolerance must be ≥ 0 cm, got {tolerance}"
                )));
            }
            tolerance
        }
        None => DEFAULT_TOLERANCE * geometry.length,
    };
    let reach = nearest_reachable(&geometry, &p);
    // A NaN residual (non-finite input) is refused too.
    if reach.residual.is_nan() || reach.residual > tolerance {
        return Err(Failure::input(format!(
            "({}, {}, {}) cm is {:.4} cm off the surface a {} cm section can reach, beyond the \
             tolerance of {tolerance} cm (--tolerance)",
            p.x, p.y, p.z, reach.residual, geometry.length
        )));
    }
    Ok(json!({
        "theta": reach.joint.theta,
        "alpha": reach.joint.alpha,
        "residual_cm": reach.residual,
    })
    .to_string())
}
