//! The simulated robot that a controller drives.
//!
//! [`IdealPlant`] is the robot exactly as the controller models it: the joint state integrates
//! the commanded rates and the tip follows the PCC kinematics, measured without noise. It is the
//! reference against which richer plants (servo lag, cable hysteresis, model mismatch, IMU
//! estimation) are compared.

use crate::kinematics::{JointState, RobotGeometry, tip_position};
use crate::model::STATE_DIM;

/// A simulated robot advanced one sampling period at a time.
pub trait Plant {
    /// Applies the control `h = [θ̇, α̇]` (rad/s) for `period` seconds.
    fn advance(&mut self, control: [f64; 2], period: f64);
    /// The true state `[x, y, z, θ, α]` (cm, rad).
    fn state(&self) -> [f64; STATE_DIM];
    /// The state as the controller measures it.
    fn measurement(&self) -> [f64; STATE_DIM];
}

/// The kinematic model itself, integrated exactly over each period (the rates are constant over
/// it), starting straight.
#[derive(Clone, Debug, PartialEq)]
pub struct IdealPlant {
    geometry: RobotGeometry,
    joint: JointState,
}

impl IdealPlant {
    /// A straight robot of `geometry`: `s₀ = [0, 0, l, 0, 0]`.
    #[must_use]
    pub fn new(geometry: RobotGeometry) -> Self {
        Self {
            geometry,
            joint: JointState::default(),
        }
    }

    /// The joint state, rad.
    #[must_use]
    pub fn joint(&self) -> JointState {
        self.joint
    }
}

impl Plant for IdealPlant {
    fn advance(&mut self, control: [f64; 2], period: f64) {
        let mut theta = self.joint.theta + period * control[0];
        let mut alpha = self.joint.alpha + period * control[1];
        // Bending through straight flips the bending plane.
        if theta < 0.0 {
            theta = -theta;
            alpha += core::f64::consts::PI;
        }
        self.joint = JointState::new(theta, alpha);
    }

    fn state(&self) -> [f64; STATE_DIM] {
        let p = tip_position(&self.geometry, self.joint);
        [p.x, p.y, p.z, self.joint.theta, self.joint.alpha]
    }

    fn measurement(&self) -> [f64; STATE_DIM] {
        self.state()
    }
}
