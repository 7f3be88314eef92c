//! `cdcr fk` and `cdcr ik`.

use cdcr_core::kinematics::{
    JointState, RobotGeometry, inverse_kinematics, reach_error, tip_position,
};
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
}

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

/// Inverse kinematics from a position (θ = 2·atan2(ρ, z), α = atan2(y, x)).
pub fn ik(args: &IkArgs) -> Result<String, Failure> {
    let p = Vector3::new(
        finite("x", args.x)?,
        finite("y", args.y)?,
        finite("z", args.z)?,
    );
    let geometry = geometry(args.length)?;
    let off = reach_error(&geometry, &p);
    if off > 1e-6 * geometry.length {
        return Err(Failure::input(format!(
            "({}, {}, {}) cm is {off:.4} cm off the surface a {} cm section can reach",
            p.x, p.y, p.z, geometry.length
        )));
    }
    let joint = inverse_kinematics(&p);
    Ok(json!({ "theta": joint.theta, "alpha": joint.alpha }).to_string())
}
