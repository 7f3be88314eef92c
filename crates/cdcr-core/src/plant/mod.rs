//! The simulated robot that a controller drives.
//!
//! - [`IdealPlant`] is the robot exactly as the controller models it: the joint state
//!   integrates the commanded rates and the tip follows the PCC kinematics, measured without
//!   noise. It is the reference against which the richer plant is compared.
//! - [`SimulatedPlant`] is the rig at cable level: servos in position mode with lag and a speed
//!   limit, cables with play and slack, a true geometry that differs from the nominal one, a
//!   slow drift, an IMU and encoders, and a state estimator ([`crate::estimate`]), configured by
//!   a [`PlantConfig`] (presets `ideal` and `lab`).

pub mod actuation;
pub mod config;
pub mod imu;
pub mod noise;
pub mod simulated;

use crate::kinematics::{JointState, RobotGeometry, cable_length_changes, tip_position};
use crate::model::STATE_DIM;

pub use config::{
    CableConfig, DisturbanceConfig, ImuConfig, MismatchConfig, PlantConfig, ServoConfig,
};
pub use simulated::SimulatedPlant;

/// A simulated robot advanced one sampling period at a time.
pub trait Plant {
    /// Applies the control `h = [θ̇, α̇]` (rad/s) for `period` seconds.
    fn advance(&mut self, control: [f64; 2], period: f64);
    /// The true state `[x, y, z, θ, α]` (cm, rad).
    fn state(&self) -> [f64; STATE_DIM];
    /// The state as the controller measures it.
    fn measurement(&self) -> [f64; STATE_DIM];
    /// The true cable length changes `Δl_i` at the end disk, cm (eq 2's sign: positive is a
    /// longer path, on the outside of the bend): the shape the cables hold, whatever the
    /// servos did to get there.
    fn cable_lengths(&self) -> [f64; 4];
    /// The servos' spool positions, as cable length paid out since the straight start, cm. On a
    /// rig with play, slack or stretch they differ from [`cable_lengths`](Self::cable_lengths);
    /// by default they are the same.
    fn servo_positions(&self) -> [f64; 4] {
        self.cable_lengths()
    }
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

    /// Eq 2 at the joint state.
    fn cable_lengths(&self) -> [f64; 4] {
        cable_length_changes(&self.geometry, self.joint)
    }
}
