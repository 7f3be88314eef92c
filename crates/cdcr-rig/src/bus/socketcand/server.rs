//! The socketcand server: [`SocketcandServer`] serves any [`CanBus`] to socketcand clients, a
//! thread per client, each session stepping through the daemon's modes.

use std::fmt;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TryRecvError};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use super::client::CLIENT_QUEUE;
use super::codec::{CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED, Element, ElementDecoder};
use crate::bus::{BusState, CanBus};
use crate::error::BusError;

/// Opens an endpoint of the bus a client names in `< open BUS >`.
type Factory = dyn Fn(&str) -> Result<Box<dyn CanBus>, BusError> + Send + Sync;

/// How long a session waits on its bus before it looks at the client's commands again: the
/// worst extra latency of a command while a bus is open.
const POLL: Duration = Duration::from_millis(1);

/// How often a session asks its bus for the controller state (to report changes as error
/// frames).
const STATE_POLL: Duration = Duration::from_millis(10);

/// A session's writes that take longer than this end it (a client that stopped reading).
const WRITE_TIMEOUT: Duration = Duration::from_secs(5);

/// Frames forwarded to a client in one go before its commands are looked at again.
const BURST: usize = 64;

/// A socketcand server for any [`CanBus`]: a simulated rig on a [`VirtualBus`](crate::bus::VirtualBus) reached
/// over the network, or a local bus re-exported.
///
/// It listens from [`bind`](Self::bind) on, with a thread per client. Each client goes through
/// the daemon's modes (`protocol.md`): NO_BUS (`< hi >`, then `< open BUS >` opens an endpoint
/// through the factory), BCM (after `open`: `send` and `echo` work; broadcast-manager jobs such
/// as `add` and `subscribe` are answered with an error, this server has none) and RAW (after
/// `< rawmode >`: every frame the endpoint receives is sent as `< frame ... >`). As in
/// socketcand, a bus that cannot be opened is answered `< error could not open bus ... >` and the
/// connection closed, and an unknown command is answered `< error unknown command >` with the
/// connection kept. Unlike socketcand, malformed elements are answered with an error too, and
/// `< echo >` works in every mode. In RAW mode, changes of the endpoint's
/// [`state`](CanBus::state) are sent as error frames (bus-off `0x40`, restarted `0x100`, other
/// changes `0x04`), as socketcand does with `-e`. Frame timestamps are the server's wall clock
/// when the frame left the endpoint.
pub struct SocketcandServer {
    local_addr: SocketAddr,
    stop: Arc<AtomicBool>,
    accept: Option<JoinHandle<()>>,
}

impl fmt::Debug for SocketcandServer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SocketcandServer")
            .field("local_addr", &self.local_addr)
            .field("stopped", &self.stop.load(Ordering::Relaxed))
            .finish_non_exhaustive()
    }
}

impl SocketcandServer {
    /// Listens on `addr` (`host:port`; port 0 picks a free one, see
    /// [`local_addr`](Self::local_addr)) and serves clients on background threads until
    /// [`shutdown`](Self::shutdown) or drop. `open` is called with the name in each client's
    /// `< open BUS >` and returns that client's endpoint, or an error for a bus it does not
    /// serve.
    ///
    /// # Errors
    /// [`BusError::Open`] if the address cannot be bound.
    pub fn bind(
        addr: &str,
        open: impl Fn(&str) -> Result<Box<dyn CanBus>, BusError> + Send + Sync + 'static,
    ) -> Result<Self, BusError> {
        let fail = |reason: String| BusError::Open {
            interface: addr.to_owned(),
            reason,
        };
        let listener = TcpListener::bind(addr).map_err(|e| fail(format!("cannot listen: {e}")))?;
        let local_addr = listener
            .local_addr()
            .map_err(|e| fail(format!("no local address: {e}")))?;
        let stop = Arc::new(AtomicBool::new(false));
        let factory: Arc<Factory> = Arc::new(open);
        let accept_stop = Arc::clone(&stop);
        let accept = thread::Builder::new()
            .name(format!("socketcand {local_addr}"))
            .spawn(move || accept_loop(&listener, &factory, &accept_stop))
            .map_err(|e| fail(format!("cannot start the accept thread: {e}")))?;
        Ok(Self {
            local_addr,
            stop,
            accept: Some(accept),
        })
    }

    /// The address the server listens on (with the port the system chose for port 0).
    #[must_use]
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Blocks the calling thread while the server serves, that is until the process ends (for
    /// a daemon's `main`; to stop serving, keep the server and call
    /// [`shutdown`](Self::shutdown) instead).
    pub fn serve_forever(mut self) {
        if let Some(accept) = self.accept.take() {
            let _ = accept.join();
        }
    }

    /// Stops accepting, ends every session (their clients see the connection close) and waits
    /// for the threads. Idempotent; also done on drop.
    pub fn shutdown(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(accept) = self.accept.take() {
            // Wake the blocking accept() with a connection of our own.
            let mut wake = self.local_addr;
            if wake.ip().is_unspecified() {
                wake.set_ip(match wake {
                    SocketAddr::V4(_) => std::net::Ipv4Addr::LOCALHOST.into(),
                    SocketAddr::V6(_) => std::net::Ipv6Addr::LOCALHOST.into(),
                });
            }
            let _ = TcpStream::connect_timeout(&wake, Duration::from_secs(1));
            let _ = accept.join();
        }
    }
}

impl Drop for SocketcandServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn accept_loop(listener: &TcpListener, factory: &Arc<Factory>, stop: &Arc<AtomicBool>) {
    let mut sessions: Vec<JoinHandle<()>> = Vec::new();
    for conn in listener.incoming() {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        sessions.retain(|h| !h.is_finished());
        match conn {
            Ok(stream) => {
                let factory = Arc::clone(factory);
                let stop = Arc::clone(stop);
                if let Ok(handle) = thread::Builder::new()
                    .name("socketcand session".into())
                    .spawn(move || Session::run(stream, &factory, &stop))
                {
                    sessions.push(handle);
                }
            }
            // Out of descriptors or a connection reset before accept: wait, do not spin.
            Err(_) => thread::sleep(Duration::from_millis(10)),
        }
    }
    for handle in sessions {
        let _ = handle.join();
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    NoBus,
    Bcm,
    Raw,
}

enum Flow {
    Continue,
    Close,
}

/// One client of a [`SocketcandServer`].
struct Session {
    stream: TcpStream,
    mode: Mode,
    bus: Option<Box<dyn CanBus>>,
    reported: BusState,
    last_state_poll: Instant,
}

impl Session {
    fn run(stream: TcpStream, factory: &Arc<Factory>, stop: &AtomicBool) {
        let Ok(reader) = stream.try_clone() else {
            return;
        };
        let (tx, rx) = mpsc::sync_channel(1024);
        let Ok(reader) = thread::Builder::new()
            .name("socketcand reader".into())
            .spawn(move || read_commands(reader, &tx))
        else {
            return;
        };
        let mut session = Self {
            stream,
            mode: Mode::NoBus,
            bus: None,
            reported: BusState::ErrorActive,
            last_state_poll: Instant::now(),
        };
        let _ = session.serve(&rx, factory, stop);
        let _ = session.stream.shutdown(Shutdown::Both);
        drop(rx);
        let _ = reader.join();
    }

    fn serve(
        &mut self,
        commands: &mpsc::Receiver<Result<Element, BusError>>,
        factory: &Arc<Factory>,
        stop: &AtomicBool,
    ) -> Result<(), BusError> {
        self.stream.set_nodelay(true)?;
        self.stream.set_write_timeout(Some(WRITE_TIMEOUT))?;
        self.write(&Element::Hi)?;
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(());
            }
            loop {
                match commands.try_recv() {
                    Ok(item) => {
                        if let Flow::Close = self.handle(item, factory)? {
                            return Ok(());
                        }
                    }
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => return Ok(()),
                }
            }
            if self.bus.is_some() {
                self.forward()?;
                self.report_state()?;
            } else {
                match commands.recv_timeout(POLL * 10) {
                    Ok(item) => {
                        if let Flow::Close = self.handle(item, factory)? {
                            return Ok(());
                        }
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => return Ok(()),
                }
            }
        }
    }

    fn write(&mut self, element: &Element) -> Result<(), BusError> {
        self.stream.write_all(element.encode().as_bytes())?;
        Ok(())
    }

    fn error(&mut self, message: impl Into<String>) -> Result<(), BusError> {
        self.write(&Element::Error {
            message: message.into(),
        })
    }

    /// Frames from the bus to the client (RAW mode) or to nowhere (BCM mode: no subscriptions).
    fn forward(&mut self) -> Result<(), BusError> {
        let Some(bus) = self.bus.as_mut() else {
            return Ok(());
        };
        let mut frames = Vec::new();
        let mut next = bus.recv_timeout(POLL)?;
        while let Some(frame) = next {
            frames.push(frame);
            if frames.len() >= BURST {
                break;
            }
            next = bus.try_recv()?;
        }
        if self.mode == Mode::Raw && !frames.is_empty() {
            let timestamp = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .unwrap_or_default();
            let mut text = String::new();
            for frame in frames {
                text.push_str(&Element::Frame { frame, timestamp }.encode());
            }
            self.stream.write_all(text.as_bytes())?;
        }
        Ok(())
    }

    /// Sends an error frame when the bus state changed (RAW mode only, as socketcand).
    fn report_state(&mut self) -> Result<(), BusError> {
        if self.last_state_poll.elapsed() < STATE_POLL {
            return Ok(());
        }
        self.last_state_poll = Instant::now();
        let Some(bus) = self.bus.as_mut() else {
            return Ok(());
        };
        let state = bus.state()?;
        self.report(state)
    }

    fn report(&mut self, state: BusState) -> Result<(), BusError> {
        if state == self.reported || state == BusState::Unknown {
            return Ok(());
        }
        let class = match (self.reported, state) {
            (_, BusState::BusOff) => CAN_ERR_BUSOFF,
            (BusState::BusOff, BusState::ErrorActive) => CAN_ERR_RESTARTED,
            _ => CAN_ERR_CRTL,
        };
        self.reported = state;
        if self.mode != Mode::Raw {
            return Ok(());
        }
        let timestamp = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        self.write(&Element::ErrorFrame { class, timestamp })
    }

    fn handle(
        &mut self,
        item: Result<Element, BusError>,
        factory: &Arc<Factory>,
    ) -> Result<Flow, BusError> {
        let element = match item {
            Ok(element) => element,
            Err(e) => {
                self.error(format!("malformed: {e}"))?;
                return Ok(Flow::Continue);
            }
        };
        match (self.mode, element) {
            (_, Element::Echo) => self.write(&Element::Echo)?,
            (Mode::NoBus, Element::Open { bus }) => match factory(&bus) {
                Ok(endpoint) => {
                    self.bus = Some(endpoint);
                    self.mode = Mode::Bcm;
                    self.write(&Element::Ok)?;
                }
                Err(e) => {
                    self.error(format!("could not open bus {bus}: {e}"))?;
                    return Ok(Flow::Close);
                }
            },
            (Mode::Bcm | Mode::Raw, Element::Send(frame)) => {
                let Some(bus) = self.bus.as_mut() else {
                    return Ok(Flow::Close);
                };
                match bus.send(&frame) {
                    Ok(()) => {}
                    Err(BusError::BusOff) => {
                        if self.mode == Mode::Raw {
                            self.report(BusState::BusOff)?;
                        } else {
                            self.error("bus-off: frame not sent")?;
                        }
                    }
                    // socketcand ends the session when the raw socket refuses a frame.
                    Err(_) => return Ok(Flow::Close),
                }
            }
            (Mode::Bcm, Element::RawMode) => {
                if let Some(bus) = self.bus.as_mut() {
                    // A new raw socket sees only frames from now on.
                    for _ in 0..CLIENT_QUEUE {
                        if bus.try_recv()?.is_none() {
                            break;
                        }
                    }
                }
                self.mode = Mode::Raw;
                self.write(&Element::Ok)?;
                // The client knows nothing yet: report any state but error-active.
                self.reported = BusState::ErrorActive;
                if let Some(bus) = self.bus.as_mut() {
                    let state = bus.state()?;
                    self.report(state)?;
                }
            }
            (Mode::Raw, Element::BcmMode) => {
                self.mode = Mode::Bcm;
                self.write(&Element::Ok)?;
            }
            (Mode::Bcm | Mode::Raw, Element::ControlMode | Element::IsotpMode) => {
                self.error("mode not supported by this server")?;
            }
            (Mode::Bcm, Element::Other { words })
                if words.first().is_some_and(|w| {
                    matches!(
                        w.as_str(),
                        "add"
                            | "update"
                            | "delete"
                            | "filter"
                            | "muxfilter"
                            | "subscribe"
                            | "unsubscribe"
                    )
                }) =>
            {
                self.error("broadcast-manager jobs are not supported by this server")?;
            }
            _ => self.error("unknown command")?,
        }
        Ok(Flow::Continue)
    }
}

/// The session's reader: elements from the client, in order, until it hangs up.
fn read_commands(mut stream: TcpStream, tx: &SyncSender<Result<Element, BusError>>) {
    let mut decoder = ElementDecoder::new();
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => {
                decoder.feed(buf.get(..n).unwrap_or_default());
                while let Some(item) = decoder.next_element() {
                    if tx.send(item).is_err() {
                        return;
                    }
                }
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(_) => return,
        }
    }
}
