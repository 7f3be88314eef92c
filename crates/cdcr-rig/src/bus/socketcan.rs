//! Linux SocketCAN (`can0` from a USB or PCI adapter) through the `socketcan` crate (3.x): a
//! raw `CAN_RAW` socket bound to one interface.
//!
//! The controller state comes from the kernel's error frames. The socket asks, with
//! `CAN_RAW_ERR_FILTER`, for the classes controller problem (`CAN_ERR_CRTL`, whose data byte 1
//! tells warning, passive and active again), bus-off (`CAN_ERR_BUSOFF`) and restarted
//! (`CAN_ERR_RESTARTED`); [`recv_timeout`](crate::bus::CanBus::recv_timeout) and
//! [`state`](crate::bus::CanBus::state) apply them
//! ([`bus_state_from_error`](super::socketcand::bus_state_from_error)) and never return them as
//! frames. Before the first error frame the state is
//! [`ErrorActive`](crate::bus::BusState::ErrorActive): an interface that is up and has
//! reported nothing is in that state.
//!
//! A write refused with `ENETDOWN` (interface down, or bus-off without `restart-ms`) sets
//! [`BusOff`](crate::bus::BusState::BusOff) and returns
//! [`BusError::BusOff`](crate::BusError::BusOff): either way nothing goes out until
//! `ip link set can0 up type can restart-ms 100` or a down/up. `ENOBUFS` (the transmit queue is
//! full: usually no other node acknowledges) is returned as [`BusError::Io`](crate::BusError::Io)
//! and changes no state, unless the controller already reported bus-off.
//!
//! On other systems the type exists and [`SocketCanBus::open`] fails with
//! [`BusError::Open`](crate::BusError::Open).

#[cfg(target_os = "linux")]
pub use linux::{DEFAULT_WRITE_TIMEOUT, SocketCanBus};
#[cfg(not(target_os = "linux"))]
pub use other::SocketCanBus;

#[cfg(target_os = "linux")]
mod linux {
    use std::collections::VecDeque;
    use std::io::ErrorKind;
    use std::time::{Duration, Instant};

    use socketcan::{
        CanDataFrame, CanErrorFrame, CanSocket, EmbeddedFrame, ExtendedId, Id, Socket,
        SocketOptions, StandardId,
    };

    use crate::bus::socketcand::{
        CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED, CLIENT_QUEUE, bus_state_from_error,
    };
    use crate::bus::{BusState, CanBus};
    use crate::error::BusError;
    use crate::frame::CanFrame;

    /// Linux `errno` `ENODEV`: no such device (the interface does not exist, or is not CAN).
    const ENODEV: i32 = 19;
    /// Linux `errno` `ENETDOWN`: the interface is down.
    const ENETDOWN: i32 = 100;
    /// Linux `errno` `ENOBUFS`: the transmit queue is full.
    const ENOBUFS: i32 = 105;
    /// Linux `errno` `EAFNOSUPPORT`: the kernel has no `AF_CAN`.
    const EAFNOSUPPORT: i32 = 97;

    /// The default write timeout: a write the kernel holds this long fails with
    /// [`BusError::Io`] instead of blocking the caller.
    pub const DEFAULT_WRITE_TIMEOUT: Duration = Duration::from_millis(100);

    /// What one read gave.
    enum Read {
        /// A data frame, now queued.
        Frame,
        /// An error or remote frame, consumed.
        Other,
        /// Nothing within the wait.
        Nothing,
    }

    /// A raw SocketCAN socket on one interface: a [`CanBus`].
    ///
    /// Like every raw socket it receives all frames on the interface except its own (the kernel
    /// loops them back to other sockets only).
    #[derive(Debug)]
    pub struct SocketCanBus {
        socket: CanSocket,
        interface: String,
        state: BusState,
        pending: VecDeque<CanFrame>,
        dropped: u64,
    }

    fn open_error(interface: &str, e: &std::io::Error) -> BusError {
        let hint = match e.raw_os_error() {
            Some(ENODEV) => "; no such CAN interface (see `ip -details link show`)",
            Some(EAFNOSUPPORT) => "; this kernel has no SocketCAN (`modprobe can_raw`)",
            _ => "",
        };
        BusError::Open {
            interface: interface.to_owned(),
            reason: format!("{e}{hint}"),
        }
    }

    /// The `socketcan` crate's frame for `frame`.
    ///
    /// # Errors
    /// [`BusError::Protocol`] only if the crate refuses a frame [`CanFrame`] accepted (it
    /// checks the same limits).
    pub(crate) fn to_socketcan(frame: &CanFrame) -> Result<CanDataFrame, BusError> {
        let id = if frame.is_extended() {
            ExtendedId::new(frame.id()).map(Id::Extended)
        } else {
            u16::try_from(frame.id())
                .ok()
                .and_then(StandardId::new)
                .map(Id::Standard)
        };
        id.and_then(|id| CanDataFrame::new(id, frame.data()))
            .ok_or_else(|| BusError::Protocol(format!("socketcan refuses frame {frame}")))
    }

    /// The frame a `socketcan` data frame carries.
    ///
    /// # Errors
    /// [`BusError::Frame`] if the kernel delivered more than 8 bytes (it does not for a
    /// classic socket).
    pub(crate) fn from_socketcan(frame: &CanDataFrame) -> Result<CanFrame, BusError> {
        let (id, extended) = match EmbeddedFrame::id(frame) {
            Id::Standard(id) => (u32::from(id.as_raw()), false),
            Id::Extended(id) => (id.as_raw(), true),
        };
        Ok(CanFrame::with_format(
            id,
            extended,
            EmbeddedFrame::data(frame),
        )?)
    }

    /// The state an error frame announces (class in the id, controller status in data byte 1).
    #[must_use]
    pub(crate) fn state_from_error_frame(frame: &CanErrorFrame) -> Option<BusState> {
        let controller = EmbeddedFrame::data(frame).get(1).copied();
        bus_state_from_error(frame.error_bits(), controller)
    }

    impl SocketCanBus {
        /// Opens a raw socket on `interface` (e.g. `can0`), asks for the error frames that
        /// carry the controller state, and sets [`DEFAULT_WRITE_TIMEOUT`].
        ///
        /// # Errors
        /// [`BusError::Open`] if the interface does not exist, is not a CAN interface, or the
        /// kernel has no SocketCAN.
        pub fn open(interface: &str) -> Result<Self, BusError> {
            let socket = CanSocket::open(interface).map_err(|e| open_error(interface, &e))?;
            socket
                .set_error_filter(CAN_ERR_CRTL | CAN_ERR_BUSOFF | CAN_ERR_RESTARTED)
                .map_err(|e| open_error(interface, &e))?;
            socket
                .set_write_timeout(DEFAULT_WRITE_TIMEOUT)
                .map_err(|e| open_error(interface, &e))?;
            Ok(Self {
                socket,
                interface: interface.to_owned(),
                state: BusState::ErrorActive,
                pending: VecDeque::new(),
                dropped: 0,
            })
        }

        /// The interface name.
        #[must_use]
        pub fn interface(&self) -> &str {
            &self.interface
        }

        /// Sets how long a write may block before it fails.
        ///
        /// # Errors
        /// [`BusError::Io`] if the kernel refuses the option.
        pub fn set_write_timeout(&mut self, timeout: Duration) -> Result<(), BusError> {
            self.socket
                .set_write_timeout(timeout.max(Duration::from_millis(1)))?;
            Ok(())
        }

        /// Frames dropped because [`CLIENT_QUEUE`] was full while [`state`](CanBus::state)
        /// read ahead.
        #[must_use]
        pub fn dropped(&self) -> u64 {
            self.dropped
        }

        /// One read within `wait`.
        fn read_one(&mut self, wait: Duration) -> Result<Read, BusError> {
            // poll() takes whole milliseconds: round a sub-millisecond wait up, not to zero.
            let wait = if wait.is_zero() {
                wait
            } else {
                wait.max(Duration::from_millis(1))
            };
            match self.socket.read_frame_timeout(wait) {
                Ok(socketcan::CanFrame::Data(frame)) => {
                    let frame = from_socketcan(&frame)?;
                    if self.pending.len() >= CLIENT_QUEUE {
                        self.pending.pop_front();
                        self.dropped += 1;
                    }
                    self.pending.push_back(frame);
                    Ok(Read::Frame)
                }
                Ok(socketcan::CanFrame::Error(frame)) => {
                    if let Some(state) = state_from_error_frame(&frame) {
                        self.state = state;
                    }
                    Ok(Read::Other)
                }
                // No rig protocol uses remote frames.
                Ok(socketcan::CanFrame::Remote(_)) => Ok(Read::Other),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) =>
                {
                    Ok(Read::Nothing)
                }
                Err(e) if e.raw_os_error() == Some(ENETDOWN) => {
                    self.state = BusState::BusOff;
                    Err(BusError::BusOff)
                }
                Err(e) if e.raw_os_error() == Some(ENODEV) => Err(BusError::Closed),
                Err(e) => Err(BusError::Io(e)),
            }
        }
    }

    impl CanBus for SocketCanBus {
        fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
            let raw = to_socketcan(frame)?;
            match self.socket.write_frame(&raw) {
                Ok(()) => Ok(()),
                Err(e) if e.raw_os_error() == Some(ENETDOWN) => {
                    self.state = BusState::BusOff;
                    Err(BusError::BusOff)
                }
                Err(e) if e.raw_os_error() == Some(ENOBUFS) && self.state == BusState::BusOff => {
                    Err(BusError::BusOff)
                }
                Err(e) if e.raw_os_error() == Some(ENODEV) => Err(BusError::Closed),
                Err(e) => Err(BusError::Io(e)),
            }
        }

        fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
            let deadline = Instant::now() + timeout;
            let mut first = true;
            loop {
                if let Some(frame) = self.pending.pop_front() {
                    return Ok(Some(frame));
                }
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() && !first {
                    return Ok(None);
                }
                first = false;
                self.read_one(left)?;
            }
        }

        /// The state from the last error frame (reading, without waiting, what has arrived).
        fn state(&mut self) -> Result<BusState, BusError> {
            for _ in 0..CLIENT_QUEUE {
                if let Read::Nothing = self.read_one(Duration::ZERO)? {
                    break;
                }
            }
            Ok(self.state)
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod other {
    use std::time::Duration;

    use crate::bus::{BusState, CanBus};
    use crate::error::BusError;
    use crate::frame::CanFrame;

    /// SocketCAN exists only on Linux: this type cannot be opened here.
    #[derive(Debug)]
    pub struct SocketCanBus {
        _private: (),
    }

    impl SocketCanBus {
        /// Always fails: SocketCAN is a Linux interface.
        ///
        /// # Errors
        /// [`BusError::Open`], always.
        pub fn open(interface: &str) -> Result<Self, BusError> {
            Err(BusError::Open {
                interface: interface.to_owned(),
                reason: "SocketCAN exists only on Linux; use socketcand to reach a Linux host"
                    .into(),
            })
        }
    }

    impl CanBus for SocketCanBus {
        fn send(&mut self, _frame: &CanFrame) -> Result<(), BusError> {
            Err(BusError::Closed)
        }
        fn recv_timeout(&mut self, _timeout: Duration) -> Result<Option<CanFrame>, BusError> {
            Err(BusError::Closed)
        }
        fn state(&mut self) -> Result<BusState, BusError> {
            Err(BusError::Closed)
        }
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use socketcan::{CanErrorFrame, EmbeddedFrame};

    use super::linux::{from_socketcan, state_from_error_frame, to_socketcan};
    use super::*;
    use crate::bus::BusState;
    use crate::error::BusError;
    use crate::frame::CanFrame;

    #[test]
    fn a_missing_interface_fails_to_open() {
        match SocketCanBus::open("cdcrtest0") {
            Err(BusError::Open { interface, reason }) => {
                assert_eq!(interface, "cdcrtest0");
                // The name lookup fails first (ENODEV), with or without kernel CAN.
                assert!(reason.contains("no such CAN interface"), "{reason}");
            }
            other => panic!("expected BusError::Open, got {other:?}"),
        }
    }

    #[test]
    fn a_non_can_interface_fails_to_open() {
        // `lo` exists everywhere; without AF_CAN the socket fails (EAFNOSUPPORT), with it the
        // bind does (ENODEV: not a CAN device).
        match SocketCanBus::open("lo") {
            Err(BusError::Open { interface, reason }) => {
                assert_eq!(interface, "lo");
                assert!(
                    reason.contains("no SocketCAN") || reason.contains("no such CAN interface"),
                    "{reason}"
                );
            }
            other => panic!("expected BusError::Open, got {other:?}"),
        }
    }

    #[test]
    fn frames_convert_both_ways() {
        for frame in [
            CanFrame::new(0x123, &[]).unwrap(),
            CanFrame::new(0x7FF, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
            CanFrame::new_extended(0x1ABC_DEF0, &[0xAA]).unwrap(),
            CanFrame::new_extended(0x5, &[]).unwrap(),
        ] {
            let raw = to_socketcan(&frame).unwrap();
            assert_eq!(raw.is_extended(), frame.is_extended());
            assert_eq!(raw.data(), frame.data());
            assert_eq!(from_socketcan(&raw).unwrap(), frame);
        }
    }

    #[test]
    fn error_frames_give_states() {
        let busoff = CanErrorFrame::new_error(0x40, &[]).unwrap();
        assert_eq!(state_from_error_frame(&busoff), Some(BusState::BusOff));
        let passive = CanErrorFrame::new_error(0x04, &[0, 0x20]).unwrap();
        assert_eq!(
            state_from_error_frame(&passive),
            Some(BusState::ErrorPassive)
        );
        let warning = CanErrorFrame::new_error(0x04, &[0, 0x08]).unwrap();
        assert_eq!(
            state_from_error_frame(&warning),
            Some(BusState::ErrorWarning)
        );
        let restarted = CanErrorFrame::new_error(0x100, &[]).unwrap();
        assert_eq!(
            state_from_error_frame(&restarted),
            Some(BusState::ErrorActive)
        );
        let ack = CanErrorFrame::new_error(0x20, &[]).unwrap();
        assert_eq!(state_from_error_frame(&ack), None);
    }
}
