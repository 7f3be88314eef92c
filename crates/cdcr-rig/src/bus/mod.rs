//! The CAN transports behind one trait.
//!
//! - [`virtual_bus`]: an in-process bus with any number of endpoints and devices attached
//!   ([`VirtualNode`]: the simulated ones of [`crate::sim`]); what the tests and `--rig sim`
//!   use.
//! - [`socketcand`]: a client of the socketcand daemon (CAN over TCP, so a bridge can reach a
//!   bus on another host), and a server that exposes any [`CanBus`] the same way.
//! - [`socketcan`]: Linux SocketCAN through the `socketcan` crate (the robot PC's `can0`).
//! - [`shared`]: one bus shared by several drivers, each with its own filtered queue.

pub mod shared;
pub mod socketcan;
pub mod socketcand;
pub mod virtual_bus;

use std::time::Duration;

use crate::error::BusError;
use crate::frame::CanFrame;

pub use shared::{IdFilter, SharedBus, SharedEndpoint};
pub use virtual_bus::{VirtualBus, VirtualEndpoint, VirtualNode};

/// The CAN controller's fault-confinement state (ISO 11898-1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum BusState {
    /// Normal operation.
    ErrorActive,
    /// Error counters above 127: the controller still talks but sends passive error flags.
    ErrorWarning,
    /// Error counters above 127.
    ErrorPassive,
    /// Transmit errors above 255: the controller has left the bus.
    BusOff,
    /// The transport cannot tell (e.g. socketcand without state reporting).
    Unknown,
}

/// A CAN bus: send a frame, receive one with a timeout, report the controller state.
///
/// Receiving returns every frame on the bus that the transport sees, whoever it is for; drivers
/// pick theirs out and count the rest ([`crate::error::FrameStats`]).
pub trait CanBus: Send {
    /// Puts `frame` on the bus.
    ///
    /// # Errors
    /// [`BusError`] if the transport is closed or bus-off, or the OS refuses the write.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;

    /// The next frame, waiting at most `timeout`; `Ok(None)` if none came in time.
    ///
    /// # Errors
    /// [`BusError`] if the transport is closed or broken.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError>;

    /// The next frame if one is already waiting.
    ///
    /// # Errors
    /// As [`recv_timeout`](Self::recv_timeout).
    fn try_recv(&mut self) -> Result<Option<CanFrame>, BusError> {
        self.recv_timeout(Duration::ZERO)
    }

    /// The controller state.
    ///
    /// # Errors
    /// [`BusError`] if the transport is closed.
    fn state(&mut self) -> Result<BusState, BusError>;
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        (**self).recv_timeout(timeout)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, BusError> {
        (**self).try_recv()
    }
    fn state(&mut self) -> Result<BusState, BusError> {
        (**self).state()
    }
}
