//! # cdcr-core
//!
//! The pure numerical core of cdcr: kinematics of a single-section cable-driven continuum robot
//! (CDCR) under the piecewise-constant-curvature (PCC) assumption, the linear error model and its
//! prediction, the MPC cost and constraints, and three solvers for the rolling optimisation
//! (an exact QP solver, PSO and QPSO), after Chen, Qin and Li, *QPSO-MPC based tracking algorithm
//! for cable-driven continuum robots*, Front. Neurorobot. 16:1014163 (2022).
//!
//! The pipeline follows the paper's block diagram, one module per block:
//!
//! [`kinematics`] (eqs 1–10, 12, 29) → [`trajectory`] (eqs 30–33) → [`model`] (eqs 11–19) →
//! [`cost`] (eqs 20–25) → [`solver`] (exact QP; PSO; QPSO, eqs 26–28) → [`controller`] →
//! [`plant`] (the simulated rig: servos, cables, IMU) ← [`estimate`] (what the controller
//! measures of it: the paper's EKF, an orientation–encoder fusion) → [`experiment`]
//! (configuration, runner, log, metrics; [`share`] turns an experiment into a URL). Beyond the
//! paper, [`nmpc`] runs the same QPSO on the nonlinear rollout.
//!
//! ## Conventions
//!
//! - Units: centimetres for lengths and positions, radians for angles, seconds for time.
//! - Joint space `Θ = (θ, α)`: bending angle `θ ≥ 0`, bending-plane angle `α ∈ (−π, π]` when
//!   wrapped (trajectories carry it unwrapped, see [`kinematics::unwrap_angle`]).
//! - Frames: the base frame has `z` along the straight backbone; the straight robot's tip is at
//!   `(0, 0, l)`. Cable `i = 1..4` sits at angle `α_i = α − (i−1)·π/2` (eq 2).
//! - State `s = [x, y, z, θ, α]` (cm, cm, cm, rad, rad), control `h = [θ̇, α̇]` (rad/s).
//! - Errors are `s̃ = s − s_d` and `w̃ = h − h_d` (the paper writes `s_d − s`; one sign is used
//!   everywhere, this one).
//!
//! ## Determinism
//!
//! The core has no I/O, no clock, no threads; randomness comes in as an explicit seed. Every
//! transcendental function goes through [`libm`] and no code uses `mul_add`, so the same inputs
//! and seed give the same bits natively and in WebAssembly. The crate's `clippy.toml` forbids the
//! `std` versions. The operations IEEE 754 defines exactly (`sqrt`, `floor`, `ceil`, `round`) are
//! `std`'s, the instructions on both targets (libm's are software loops in WebAssembly), and
//! `hypot` is [`kinematics::hypot`], libm's bit for bit on that `sqrt`.

pub mod catalog;
pub mod controller;
pub mod cost;
pub mod error;
pub mod estimate;
pub mod experiment;
pub mod kinematics;
pub mod model;
pub mod nmpc;
pub mod plant;
pub mod share;
pub mod solver;
pub mod trajectory;

pub use controller::{Controller, ControllerConfig, ControllerStep, TrackingController};
pub use error::CoreError;
pub use kinematics::{JointState, RobotGeometry};
pub use nalgebra;

// The same tests run natively and, through this, in a headless browser.
#[cfg(all(test, target_family = "wasm"))]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

/// The unit tests' small generator (Marsaglia's xorshift64): the next number of the fixed
/// sequence from `state`, which it advances.
#[cfg(test)]
pub(crate) fn xorshift64(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}
