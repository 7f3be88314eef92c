//! The lab rig: CAN transports, servo and IMU drivers, and simulated devices that speak the same
//! frames, so the same driver code runs in simulation and on the robot.
//!
//! - [`frame`]: the CAN frame.
//! - [`bus`]: the [`CanBus`](bus::CanBus) trait and its backends (virtual, socketcand,
//!   SocketCAN), and a bus shared by several drivers.
//! - [`servo`]: the [`Actuator`](servo::Actuator) trait, the SCA and CiA 402 drivers, the spool.
//! - [`imu`]: the [`ImuDriver`](imu::ImuDriver) trait and the MTi-600 CAN driver.
//! - [`sim`]: simulated devices moved by the core's plant.
//! - [`rig`]: the whole rig behind the [`Rig`](rig::Rig) trait, and the pure simulation.
//! - [`driver_rig`]: the rig through its drivers and a host-side estimator.
//! - [`run`]: an experiment on any rig.
//! - [`select`]: a rig from a spec (`sim`, `socketcan:can0`, `socketcand:HOST:PORT:can0`) and a configuration.
//! - [`probe`]: what is on the buses against the configuration (`cdcr-rig probe`).
//! - [`commission`]: tension the cables, find the spool zeros, check the IMU
//!   (`cdcr-rig commission`).
//! - [`error`]: typed errors and frame counters.
//!
//! `docs/rig.md` has the wiring, identifiers, bit rates and bring-up.

pub mod bus;
pub mod commission;
pub mod driver_rig;
pub mod error;
pub mod frame;
pub mod imu;
pub mod probe;
pub mod rig;
pub mod run;
pub mod select;
pub mod servo;
pub mod sim;

pub use error::{BusError, DecodeError, FrameStats, RigError};
pub use frame::{CanFrame, FrameError};
