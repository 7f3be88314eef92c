//! The socketcand client: [`SocketcandClient`], one TCP connection to a socketcand server
//! in RAW mode, as a [`CanBus`]; and [`parse_target`], the `HOST:PORT:BUS` it connects to.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use super::codec::{Element, ElementDecoder, bus_state_from_error, protocol, validate_bus_name};
use crate::bus::{BusState, CanBus};
use crate::error::BusError;
use crate::frame::CanFrame;

/// Frames a [`SocketcandClient`] holds that were read but not yet asked for (while waiting for
/// an echo, or polling the state); past this the oldest is dropped, as a controller FIFO would.
pub const CLIENT_QUEUE: usize = 4096;

/// Splits `HOST:PORT:BUS` (what follows `socketcand:` in the bridge's `--rig` option) into the
/// address to connect to, `HOST:PORT`, and the bus name. The bus is after the last colon, so an
/// IPv6 host works in brackets: `[::1]:29536:can0`.
///
/// # Errors
/// [`BusError::Open`] if a part is missing, the port is not a number, or the bus name is not
/// usable ([`validate_bus_name`]).
pub fn parse_target(target: &str) -> Result<(String, String), BusError> {
    let fail = |reason: String| BusError::Open {
        interface: target.to_owned(),
        reason,
    };
    let (addr, bus) = target
        .rsplit_once(':')
        .ok_or_else(|| fail("expected HOST:PORT:BUS, e.g. 192.168.1.20:29536:can0".into()))?;
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| fail("expected HOST:PORT:BUS, e.g. 192.168.1.20:29536:can0".into()))?;
    if host.is_empty() {
        return Err(fail("the host is empty".into()));
    }
    port.parse::<u16>()
        .map_err(|_| fail(format!("port {port:?} is not a number 0 to 65535")))?;
    validate_bus_name(bus).map_err(fail)?;
    Ok((addr.to_owned(), bus.to_owned()))
}

fn is_disconnect(kind: ErrorKind) -> bool {
    matches!(
        kind,
        ErrorKind::BrokenPipe
            | ErrorKind::ConnectionReset
            | ErrorKind::ConnectionAborted
            | ErrorKind::NotConnected
            | ErrorKind::UnexpectedEof
    )
}

/// A [`CanBus`] on a socketcand server: one TCP connection, one bus, RAW mode.
///
/// Blocking I/O on a [`TcpStream`] with `TCP_NODELAY`; every wait is bounded by a read timeout
/// and every write by a write timeout (the connect timeout), so no call hangs. The client does
/// not receive its own frames (socketcand's raw socket does not loop them back to itself).
#[derive(Debug)]
pub struct SocketcandClient {
    stream: TcpStream,
    decoder: ElementDecoder,
    pending: VecDeque<CanFrame>,
    dropped: u64,
    state: BusState,
    closed: bool,
    echoes: u64,
    last_timestamp: Option<Duration>,
    interface: String,
    read_buf: Box<[u8; 4096]>,
}

impl SocketcandClient {
    /// Connects to the socketcand server at `addr` (`host:port`), opens `bus` and switches to
    /// RAW mode: `< hi >`, `< open bus >` / `< ok >`, `< rawmode >` / `< ok >`, all within
    /// `timeout`.
    ///
    /// # Errors
    /// [`BusError::Open`] if the server cannot be reached, refuses the bus, or answers anything
    /// but the handshake in time.
    pub fn connect(addr: &str, bus: &str, timeout: Duration) -> Result<Self, BusError> {
        let interface = format!("{addr}:{bus}");
        let fail = |reason: String| BusError::Open {
            interface: interface.clone(),
            reason,
        };
        validate_bus_name(bus).map_err(fail)?;
        let deadline = Instant::now() + timeout;
        let addrs: Vec<SocketAddr> = addr
            .to_socket_addrs()
            .map_err(|e| fail(format!("cannot resolve {addr}: {e}")))?
            .collect();
        let mut last_error = format!("{addr} resolves to no address");
        let mut stream = None;
        for a in &addrs {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                last_error = format!("no connection to {addr} within {timeout:?}");
                break;
            }
            match TcpStream::connect_timeout(a, left) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last_error = format!("cannot connect to {a}: {e}"),
            }
        }
        let stream = stream.ok_or_else(|| fail(last_error))?;
        let setup = |s: &TcpStream| -> std::io::Result<()> {
            s.set_nodelay(true)?;
            s.set_write_timeout(Some(timeout.max(Duration::from_millis(1))))
        };
        setup(&stream).map_err(|e| fail(format!("cannot configure the socket: {e}")))?;
        let mut client = Self {
            stream,
            decoder: ElementDecoder::new(),
            pending: VecDeque::new(),
            dropped: 0,
            state: BusState::Unknown,
            closed: false,
            echoes: 0,
            last_timestamp: None,
            interface: interface.clone(),
            read_buf: Box::new([0; 4096]),
        };
        client
            .expect(&Element::Hi, deadline)
            .map_err(|e| fail(format!("no greeting: {e}")))?;
        client
            .write_element(&Element::Open {
                bus: bus.to_owned(),
            })
            .map_err(|e| fail(e.to_string()))?;
        client
            .expect(&Element::Ok, deadline)
            .map_err(|e| fail(format!("open {bus}: {e}")))?;
        client
            .write_element(&Element::RawMode)
            .map_err(|e| fail(e.to_string()))?;
        client
            .expect(&Element::Ok, deadline)
            .map_err(|e| fail(format!("rawmode: {e}")))?;
        Ok(client)
    }

    /// Reads the next element, which must be `want`, before `deadline`.
    fn expect(&mut self, want: &Element, deadline: Instant) -> Result<(), BusError> {
        loop {
            if let Some(item) = self.decoder.next_element() {
                let got = item?;
                return if &got == want {
                    Ok(())
                } else if let Element::Error { message } = got {
                    Err(protocol(format!("the server refused: {message}")))
                } else {
                    Err(protocol(format!("expected {want}, got {got}")))
                };
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(protocol(format!("no {want} in time")));
            }
            self.read_some(left)?;
        }
    }

    /// Reads what arrives within `wait` (a non-blocking attempt if zero) into the decoder.
    fn read_some(&mut self, wait: Duration) -> Result<(), BusError> {
        let result = if wait.is_zero() {
            self.stream.set_nonblocking(true)?;
            let r = self.stream.read(&mut self.read_buf[..]);
            self.stream.set_nonblocking(false)?;
            r
        } else {
            self.stream.set_read_timeout(Some(wait))?;
            self.stream.read(&mut self.read_buf[..])
        };
        match result {
            Ok(0) => {
                self.closed = true;
                Err(BusError::Closed)
            }
            Ok(n) => {
                self.decoder
                    .feed(self.read_buf.get(..n).unwrap_or_default());
                Ok(())
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                Ok(())
            }
            Err(e) if is_disconnect(e.kind()) => {
                self.closed = true;
                Err(BusError::Closed)
            }
            Err(e) => Err(BusError::Io(e)),
        }
    }

    fn write_element(&mut self, element: &Element) -> Result<(), BusError> {
        if self.closed {
            return Err(BusError::Closed);
        }
        match self.stream.write_all(element.encode().as_bytes()) {
            Ok(()) => Ok(()),
            Err(e) if is_disconnect(e.kind()) => {
                self.closed = true;
                Err(BusError::Closed)
            }
            Err(e) => Err(BusError::Io(e)),
        }
    }

    fn queue(&mut self, frame: CanFrame) {
        if self.pending.len() >= CLIENT_QUEUE {
            self.pending.pop_front();
            self.dropped += 1;
        }
        self.pending.push_back(frame);
    }

    /// Handles decoded elements until one frame is queued or the decoder is empty.
    fn drain_decoder(&mut self, stop_at_frame: bool) -> Result<(), BusError> {
        while let Some(item) = self.decoder.next_element() {
            match item? {
                Element::Frame { frame, timestamp } => {
                    self.last_timestamp = Some(timestamp);
                    self.queue(frame);
                    if stop_at_frame {
                        return Ok(());
                    }
                }
                Element::ErrorFrame { class, .. } => {
                    if let Some(state) = bus_state_from_error(class, None) {
                        self.state = state;
                    }
                }
                Element::Echo => self.echoes += 1,
                Element::Error { message } => {
                    return Err(protocol(format!("the server reported: {message}")));
                }
                // Greetings, acknowledgements, statistics and unknown elements carry no frame.
                _ => {}
            }
        }
        Ok(())
    }

    /// Sends `< echo >` and waits for the server's echo; frames that arrive meanwhile are kept
    /// for [`recv_timeout`](CanBus::recv_timeout). Returns the round-trip time.
    ///
    /// # Errors
    /// [`BusError::Protocol`] if no echo comes within `timeout`; [`BusError::Closed`] if the
    /// server hung up.
    pub fn ping(&mut self, timeout: Duration) -> Result<Duration, BusError> {
        let start = Instant::now();
        let deadline = start + timeout;
        let before = self.echoes;
        self.write_element(&Element::Echo)?;
        loop {
            self.drain_decoder(false)?;
            if self.echoes > before {
                return Ok(start.elapsed());
            }
            if self.closed {
                return Err(BusError::Closed);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(protocol(format!("no echo within {timeout:?}")));
            }
            self.read_some(left)?;
        }
    }

    /// The server's timestamp of the last frame received (since the Unix epoch, µs resolution).
    #[must_use]
    pub fn last_timestamp(&self) -> Option<Duration> {
        self.last_timestamp
    }

    /// Frames dropped because [`CLIENT_QUEUE`] was full.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// `host:port:bus`, for messages.
    #[must_use]
    pub fn interface(&self) -> &str {
        &self.interface
    }
}

impl CanBus for SocketcandClient {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.write_element(&Element::Send(*frame))
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        let deadline = Instant::now() + timeout;
        let mut first = true;
        loop {
            if let Some(frame) = self.pending.pop_front() {
                return Ok(Some(frame));
            }
            self.drain_decoder(true)?;
            if !self.pending.is_empty() {
                continue;
            }
            if self.closed {
                return Err(BusError::Closed);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() && !first {
                return Ok(None);
            }
            first = false;
            self.read_some(left)?;
        }
    }

    /// The state the server last reported through error frames; [`BusState::Unknown`] until it
    /// reports one (see the [module doc](super)). Reads what has already arrived (without
    /// waiting), so a server that hung up gives [`BusError::Closed`].
    fn state(&mut self) -> Result<BusState, BusError> {
        if !self.closed {
            // Keep frames for recv; state-changing error frames are applied on the way.
            let read = self.read_some(Duration::ZERO);
            self.drain_decoder(false)?;
            read?;
        }
        if self.closed {
            return Err(BusError::Closed);
        }
        Ok(self.state)
    }
}

impl Drop for SocketcandClient {
    fn drop(&mut self) {
        let _ = self.stream.shutdown(Shutdown::Both);
    }
}
