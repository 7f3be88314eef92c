//! socketcand: CAN over TCP with a text protocol, so a bridge can reach a bus on another host.
//!
//! The protocol is linux-can/socketcand's `doc/protocol.md`, checked against its server
//! (`src/state_nobus.c`, `src/state_raw.c`, `src/socketcand.c`) and python-can's client
//! (`can/interfaces/socketcand/socketcand.py`). Everything is a sequence of *elements*,
//! `< word word ... >`, with no line ends; one TCP read may hold part of an element or several.
//!
//! A session as [`SocketcandClient`] runs it (and as python-can does):
//!
//! ```text
//! server: < hi >
//! client: < open can0 >        server: < ok >       (the bus is open, BCM mode)
//! client: < rawmode >          server: < ok >       (every frame on the bus is forwarded)
//! client: < send 123 2 1 f1 >                       (ID hex, length, bytes: lowercase unpadded hex)
//! server: < frame 123 1700000000.000001 01F1 >      (ID, SECS.USECS, bytes: uppercase, contiguous)
//! client: < echo >             server: < echo >
//! ```
//!
//! Identifiers are written with three hex digits (11-bit) or eight (29-bit): the *number of
//! digits* says which, as socketcand's `element_length(buf, 2) == 8` test and python-can's
//! `len(id) != 3` test do. A frame without data is written `< frame 123 23.424242  >` (two
//! spaces before `>`), byte for byte what socketcand's `sprintf` calls produce; python-can's
//! parser needs that empty field.
//!
//! Error frames (socketcand `-e MASK`) arrive as `< error CLASS SECS.USECS >` with the error
//! class (the `can_id` bits of `linux/can/error.h`) and no data bytes; command errors arrive as
//! `< error TEXT >` (e.g. `< error unknown command >`). The daemon has no element for the
//! controller state: the client derives it from error frames ([`bus_state_from_error`]), so it
//! reports [`BusState::Unknown`](super::BusState::Unknown) until the server sends bus-off (class
//! `0x40`) or restarted (`0x100`). Error-warning and error-passive are in the error frame's data
//! byte 1, which socketcand does not send, so they cannot be told over socketcand.
//! (`< stat ... >` statistics exist only in CONTROL mode and carry byte counts, not a state.)
//!
//! - [`codec`]: the elements and their decoder from a byte stream, pure (sans-IO); the error
//!   classes of `linux/can/error.h` and the bus state they announce.
//! - [`client`]: [`SocketcandClient`], a [`CanBus`](super::CanBus) on a socketcand server.
//! - [`server`]: [`SocketcandServer`], any [`CanBus`](super::CanBus) served to socketcand
//!   clients.

pub mod client;
pub mod codec;
pub mod server;

pub use client::{CLIENT_QUEUE, SocketcandClient, parse_target};
pub use codec::{
    CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE, CAN_ERR_CRTL_PASSIVE, CAN_ERR_CRTL_WARNING,
    CAN_ERR_RESTARTED, Element, ElementDecoder, MAX_BUS_NAME, MAX_ELEMENT, bus_state_from_error,
    validate_bus_name,
};
pub use server::SocketcandServer;

/// The port socketcand listens on by default (`socketcand -p`).
pub const DEFAULT_PORT: u16 = 29536;
