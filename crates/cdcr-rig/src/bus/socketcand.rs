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
//! reports [`BusState::Unknown`] until the server sends bus-off (class `0x40`) or restarted
//! (`0x100`). Error-warning and error-passive are in the error frame's data byte 1, which
//! socketcand does not send, so they cannot be told over socketcand.
//! (`< stat ... >` statistics exist only in CONTROL mode and carry byte counts, not a state.)

use std::collections::VecDeque;
use std::fmt;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TryRecvError};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use super::{BusState, CanBus};
use crate::error::BusError;
use crate::frame::CanFrame;

/// The port socketcand listens on by default (`socketcand -p`).
pub const DEFAULT_PORT: u16 = 29536;

/// The longest element the decoder holds, bytes; a longer one is dropped with an error.
/// socketcand's own buffer (`MAXLEN`, sized for ISO-TP PDUs) is about this size.
pub const MAX_ELEMENT: usize = 8192;

/// The longest bus name socketcand accepts in `< open ... >` (protocol.md: "at maximum 16
/// characters").
pub const MAX_BUS_NAME: usize = 16;

/// Frames a [`SocketcandClient`] holds that were read but not yet asked for (while waiting for
/// an echo, or polling the state); past this the oldest is dropped, as a controller FIFO would.
pub const CLIENT_QUEUE: usize = 4096;

/// `linux/can/error.h` `CAN_ERR_CRTL`: controller problem; details in data byte 1.
pub const CAN_ERR_CRTL: u32 = 0x0000_0004;
/// `linux/can/error.h` `CAN_ERR_BUSOFF`: the controller went bus-off.
pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
/// `linux/can/error.h` `CAN_ERR_RESTARTED`: the controller was restarted (error-active again).
pub const CAN_ERR_RESTARTED: u32 = 0x0000_0100;
/// `linux/can/error.h` `CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING` (data byte 1).
pub const CAN_ERR_CRTL_WARNING: u8 = 0x04 | 0x08;
/// `linux/can/error.h` `CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE` (data byte 1).
pub const CAN_ERR_CRTL_PASSIVE: u8 = 0x10 | 0x20;
/// `linux/can/error.h` `CAN_ERR_CRTL_ACTIVE` (data byte 1): recovered to error-active.
pub const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;

/// The controller state an error frame announces, if it announces one.
///
/// `class` is the error class (the `can_id` bits, `linux/can/error.h`); `controller` is data
/// byte 1 when the transport carries it (SocketCAN does, socketcand does not). Bus-off wins over
/// the rest; a controller problem without its data byte says nothing about the state.
#[must_use]
pub fn bus_state_from_error(class: u32, controller: Option<u8>) -> Option<BusState> {
    if class & CAN_ERR_BUSOFF != 0 {
        return Some(BusState::BusOff);
    }
    if let (true, Some(status)) = (class & CAN_ERR_CRTL != 0, controller) {
        if status & CAN_ERR_CRTL_PASSIVE != 0 {
            return Some(BusState::ErrorPassive);
        }
        if status & CAN_ERR_CRTL_WARNING != 0 {
            return Some(BusState::ErrorWarning);
        }
        if status & CAN_ERR_CRTL_ACTIVE != 0 {
            return Some(BusState::ErrorActive);
        }
    }
    if class & CAN_ERR_RESTARTED != 0 {
        return Some(BusState::ErrorActive);
    }
    None
}

/// One socketcand element, `< ... >`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Element {
    /// `< hi >`: the server's greeting.
    Hi,
    /// `< ok >`: the server accepted `open` or a mode switch.
    Ok,
    /// `< echo >`: a liveness probe; the server answers with the same element.
    Echo,
    /// `< open BUS >`: select a bus (NO_BUS mode).
    Open {
        /// The bus name, e.g. `can0`.
        bus: String,
    },
    /// `< rawmode >`: forward every frame on the bus.
    RawMode,
    /// `< bcmmode >`: back to broadcast-manager mode (the mode after `open`).
    BcmMode,
    /// `< controlmode >`: statistics mode.
    ControlMode,
    /// `< isotpmode >`: ISO-TP mode.
    IsotpMode,
    /// `< send ID LEN B0 B1 ... >`: put one frame on the bus (BCM and RAW modes).
    Send(CanFrame),
    /// `< frame ID SECS.USECS DATA >`: a frame received on the bus (RAW mode).
    Frame {
        /// The frame.
        frame: CanFrame,
        /// Reception time since the Unix epoch (socketcand: the kernel's `SO_TIMESTAMP`), µs
        /// resolution.
        timestamp: Duration,
    },
    /// `< error CLASS SECS.USECS >`: an error frame received on the bus (RAW mode, socketcand
    /// `-e`).
    ErrorFrame {
        /// The error class bits (`linux/can/error.h`, e.g. [`CAN_ERR_BUSOFF`]).
        class: u32,
        /// Reception time since the Unix epoch, µs resolution.
        timestamp: Duration,
    },
    /// `< error TEXT >`: the server refused a command.
    Error {
        /// What the server said, e.g. `unknown command`.
        message: String,
    },
    /// `< stat RBYTES RPACKETS TBYTES TPACKETS >`: bus statistics (CONTROL mode).
    Stat {
        /// Bytes received.
        rx_bytes: u64,
        /// Frames received.
        rx_packets: u64,
        /// Bytes sent.
        tx_bytes: u64,
        /// Frames sent.
        tx_packets: u64,
    },
    /// Any other well-formed element (BCM commands such as `add` or `subscribe`, `pdu`, bus
    /// configuration): its words, in order.
    Other {
        /// The words between `<` and `>`.
        words: Vec<String>,
    },
}

fn protocol(what: impl Into<String>) -> BusError {
    BusError::Protocol(what.into())
}

/// At most 60 characters of `bytes`, for error messages.
fn snippet(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    let mut out: String = text.chars().take(60).collect();
    if text.chars().count() > 60 {
        out.push('…');
    }
    out
}

/// A CAN identifier: 1 to 8 hex digits; eight digits mean a 29-bit identifier.
fn parse_id(token: &str) -> Result<(u32, bool), BusError> {
    if token.is_empty() || token.len() > 8 || !token.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(protocol(format!("bad CAN id {token:?}")));
    }
    let id =
        u32::from_str_radix(token, 16).map_err(|e| protocol(format!("CAN id {token:?}: {e}")))?;
    Ok((id, token.len() == 8))
}

/// `SECS.USECS`: decimal seconds, a dot, 1 to 9 decimal digits of fraction (socketcand writes
/// six).
fn parse_timestamp(token: &str) -> Option<Duration> {
    let (secs, frac) = token.split_once('.')?;
    if secs.is_empty()
        || secs.len() > 20
        || frac.is_empty()
        || frac.len() > 9
        || !secs.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    let secs: u64 = secs.parse().ok()?;
    let digits: u32 = frac.parse().ok()?;
    #[allow(clippy::cast_possible_truncation)]
    let scale = 10u32.pow(9 - frac.len() as u32);
    Some(Duration::new(secs, digits * scale))
}

fn parse_u64(token: &str) -> Option<u64> {
    if token.is_empty() || !token.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    token.parse().ok()
}

fn hex_nibble(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

/// Contiguous hex, two digits a byte, at most eight bytes (the `frame` element's data field).
fn parse_contiguous_hex(token: &str) -> Result<Vec<u8>, BusError> {
    let bytes = token.as_bytes();
    if !bytes.len().is_multiple_of(2) || bytes.len() > 16 {
        return Err(protocol(format!(
            "frame data {token:?}: expected 0 to 8 bytes as contiguous hex"
        )));
    }
    bytes
        .chunks_exact(2)
        .map(|pair| match pair {
            [hi, lo] => match (hex_nibble(*hi), hex_nibble(*lo)) {
                (Some(h), Some(l)) => Ok((h << 4) | l),
                _ => Err(protocol(format!("frame data {token:?} is not hex"))),
            },
            _ => Err(protocol("unreachable: chunk of two")),
        })
        .collect()
}

/// One data byte of `send`: one or two hex digits.
fn parse_hex_byte(token: &str) -> Result<u8, BusError> {
    match token.as_bytes() {
        [d] => hex_nibble(*d),
        [hi, lo] => hex_nibble(*hi).and_then(|h| hex_nibble(*lo).map(|l| (h << 4) | l)),
        _ => None,
    }
    .ok_or_else(|| {
        protocol(format!(
            "send data byte {token:?} is not one or two hex digits"
        ))
    })
}

/// Replaces what would end or split an element (`<`, `>`, control characters) in free text.
fn sanitize(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c == '<' || c == '>' || c.is_control() {
                '?'
            } else {
                c
            }
        })
        .collect()
}

fn write_id(out: &mut String, frame: &CanFrame) {
    use fmt::Write as _;
    // Writing to a String cannot fail.
    let _ = if frame.is_extended() {
        write!(out, "{:08X}", frame.id())
    } else {
        write!(out, "{:03X}", frame.id())
    };
}

impl Element {
    /// Parses one element, `< ... >`; whitespace between words may be any amount of ASCII
    /// whitespace (socketcand itself writes single spaces).
    ///
    /// # Errors
    /// [`BusError::Protocol`] if the text is not one well-formed element, or a `send`, `frame`,
    /// `error` (frame), `stat` or `open` element has bad fields.
    pub fn parse(text: &str) -> Result<Self, BusError> {
        let inner = text
            .trim()
            .strip_prefix('<')
            .and_then(|t| t.strip_suffix('>'))
            .ok_or_else(|| {
                protocol(format!(
                    "{:?} is not an element < ... >",
                    snippet(text.as_bytes())
                ))
            })?;
        if inner.contains(['<', '>']) {
            return Err(protocol(format!(
                "nested < or > in {:?}",
                snippet(text.as_bytes())
            )));
        }
        let words: Vec<&str> = inner.split_ascii_whitespace().collect();
        let Some((&command, args)) = words.split_first() else {
            return Err(protocol("empty element < >"));
        };
        let element = match (command, args) {
            ("hi", []) => Self::Hi,
            ("ok", []) => Self::Ok,
            ("echo", []) => Self::Echo,
            ("rawmode", []) => Self::RawMode,
            ("bcmmode", []) => Self::BcmMode,
            ("controlmode", []) => Self::ControlMode,
            ("isotpmode", []) => Self::IsotpMode,
            ("open", [bus]) => {
                validate_bus_name(bus).map_err(protocol)?;
                Self::Open {
                    bus: (*bus).to_owned(),
                }
            }
            ("open", _) => return Err(protocol("open takes one bus name")),
            ("send", [id, len, data @ ..]) => Self::Send(parse_send(id, len, data)?),
            ("send", _) => return Err(protocol("send needs an id and a length")),
            ("frame", [id, timestamp, rest @ ..]) => {
                let (id, extended) = parse_id(id)?;
                let timestamp = parse_timestamp(timestamp).ok_or_else(|| {
                    protocol(format!("frame timestamp {timestamp:?} is not SECS.USECS"))
                })?;
                let data = match rest {
                    [] => Vec::new(),
                    [hex] => parse_contiguous_hex(hex)?,
                    _ => return Err(protocol("frame data must be one contiguous hex field")),
                };
                Self::Frame {
                    frame: CanFrame::with_format(id, extended, &data)
                        .map_err(|e| protocol(e.to_string()))?,
                    timestamp,
                }
            }
            ("frame", _) => return Err(protocol("frame needs an id and a timestamp")),
            ("error", [class, timestamp])
                if class.len() <= 8
                    && class.bytes().all(|b| b.is_ascii_hexdigit())
                    && parse_timestamp(timestamp).is_some() =>
            {
                Self::ErrorFrame {
                    class: u32::from_str_radix(class, 16)
                        .map_err(|e| protocol(format!("error class {class:?}: {e}")))?,
                    timestamp: parse_timestamp(timestamp)
                        .ok_or_else(|| protocol("unreachable: timestamp checked"))?,
                }
            }
            ("error", message) => Self::Error {
                message: message.join(" "),
            },
            ("stat", [a, b, c, d]) => {
                match (parse_u64(a), parse_u64(b), parse_u64(c), parse_u64(d)) {
                    (Some(rx_bytes), Some(rx_packets), Some(tx_bytes), Some(tx_packets)) => {
                        Self::Stat {
                            rx_bytes,
                            rx_packets,
                            tx_bytes,
                            tx_packets,
                        }
                    }
                    _ => return Err(protocol("stat needs four unsigned integers")),
                }
            }
            ("stat", _) => return Err(protocol("stat needs four unsigned integers")),
            _ => Self::Other {
                words: words.iter().map(|w| (*w).to_owned()).collect(),
            },
        };
        Ok(element)
    }

    /// Parses one element from raw bytes (it must be UTF-8).
    ///
    /// # Errors
    /// As [`parse`](Self::parse), and [`BusError::Protocol`] for bytes that are not UTF-8.
    pub fn parse_bytes(bytes: &[u8]) -> Result<Self, BusError> {
        let text = std::str::from_utf8(bytes)
            .map_err(|_| protocol(format!("element {:?} is not UTF-8", snippet(bytes))))?;
        Self::parse(text)
    }

    /// The element as socketcand writes it, e.g. `< send 1AAAAAAA 2 1 f1 >`.
    ///
    /// Free text (`Error` messages, `Other` words) has `<`, `>` and control characters replaced
    /// by `?` so it cannot break the framing.
    #[must_use]
    pub fn encode(&self) -> String {
        use fmt::Write as _;
        let mut out = String::with_capacity(48);
        // Writing to a String cannot fail: the results below are ignored for that reason.
        match self {
            Self::Hi => out.push_str("< hi >"),
            Self::Ok => out.push_str("< ok >"),
            Self::Echo => out.push_str("< echo >"),
            Self::RawMode => out.push_str("< rawmode >"),
            Self::BcmMode => out.push_str("< bcmmode >"),
            Self::ControlMode => out.push_str("< controlmode >"),
            Self::IsotpMode => out.push_str("< isotpmode >"),
            Self::Open { bus } => {
                let _ = write!(out, "< open {} >", sanitize(bus));
            }
            Self::Send(frame) => {
                // protocol.md: "The data is lowercase unpadded hex with spaces inbetween."
                out.push_str("< send ");
                write_id(&mut out, frame);
                let _ = write!(out, " {}", frame.len());
                for b in frame.data() {
                    let _ = write!(out, " {b:x}");
                }
                out.push_str(" >");
            }
            Self::Frame { frame, timestamp } => {
                // state_raw.c: "< frame %03X|%08X %lld.%06lld " then "%02X" per byte, " >".
                out.push_str("< frame ");
                write_id(&mut out, frame);
                let _ = write!(
                    out,
                    " {}.{:06} ",
                    timestamp.as_secs(),
                    timestamp.subsec_micros()
                );
                for b in frame.data() {
                    let _ = write!(out, "{b:02X}");
                }
                out.push_str(" >");
            }
            Self::ErrorFrame { class, timestamp } => {
                // state_raw.c: "< error %03X %lld.%06lld >".
                let _ = write!(
                    out,
                    "< error {class:03X} {}.{:06} >",
                    timestamp.as_secs(),
                    timestamp.subsec_micros()
                );
            }
            Self::Error { message } => {
                let _ = write!(out, "< error {} >", sanitize(message));
            }
            Self::Stat {
                rx_bytes,
                rx_packets,
                tx_bytes,
                tx_packets,
            } => {
                let _ = write!(
                    out,
                    "< stat {rx_bytes} {rx_packets} {tx_bytes} {tx_packets} >"
                );
            }
            Self::Other { words } => {
                out.push('<');
                for w in words {
                    out.push(' ');
                    out.push_str(&sanitize(w));
                }
                out.push_str(" >");
            }
        }
        out
    }
}

/// The `< send ... >` fields: id, decimal length 0 to 8 (socketcand reads it with `%hhu`), and
/// exactly that many bytes of one or two hex digits each.
fn parse_send(id: &str, len: &str, data: &[&str]) -> Result<CanFrame, BusError> {
    let (id, extended) = parse_id(id)?;
    let len = match len.as_bytes() {
        [d @ b'0'..=b'8'] => usize::from(d - b'0'),
        _ => return Err(protocol(format!("send length {len:?} is not 0 to 8"))),
    };
    if data.len() != len {
        return Err(protocol(format!(
            "send says {len} bytes but has {}",
            data.len()
        )));
    }
    let bytes = data
        .iter()
        .map(|t| parse_hex_byte(t))
        .collect::<Result<Vec<u8>, _>>()?;
    CanFrame::with_format(id, extended, &bytes).map_err(|e| protocol(e.to_string()))
}

impl fmt::Display for Element {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.encode())
    }
}

/// Checks a bus name for `< open ... >`: 1 to [`MAX_BUS_NAME`] printable ASCII characters,
/// none of them `<` or `>`.
///
/// # Errors
/// Why the name is not usable.
pub fn validate_bus_name(bus: &str) -> Result<(), String> {
    if bus.is_empty() || bus.len() > MAX_BUS_NAME {
        return Err(format!(
            "bus name {bus:?} must have 1 to {MAX_BUS_NAME} characters"
        ));
    }
    if !bus
        .bytes()
        .all(|b| b.is_ascii_graphic() && b != b'<' && b != b'>')
    {
        return Err(format!(
            "bus name {bus:?} must be printable ASCII without spaces, < or >"
        ));
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scan {
    /// Between elements; counts bytes that are neither whitespace nor `<`.
    Between { stray: usize },
    /// Inside an element (the buffer starts with `<`).
    Inside,
    /// Dropping the rest of an over-long element, up to its `>` or the next `<`.
    Skipping,
}

/// Splits a byte stream into elements, however the stream was cut into reads.
///
/// It works byte by byte, so what comes out depends only on the bytes, not on where the reads
/// ended. Bytes between elements are skipped (whitespace silently; anything else is reported
/// once, when the next `<` comes); a `<` inside an element reports the cut-off element and starts
/// a new one; an element longer than [`MAX_ELEMENT`] is reported and skipped. Every report is a
/// [`BusError::Protocol`] in the output sequence; decoding goes on after it.
#[derive(Debug)]
pub struct ElementDecoder {
    scan: Scan,
    element: Vec<u8>,
    out: VecDeque<Result<Element, BusError>>,
}

impl Default for ElementDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl ElementDecoder {
    /// A decoder at the start of a stream.
    #[must_use]
    pub fn new() -> Self {
        Self {
            scan: Scan::Between { stray: 0 },
            element: Vec::with_capacity(64),
            out: VecDeque::new(),
        }
    }

    /// Adds bytes read from the stream.
    pub fn feed(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.byte(b);
        }
    }

    /// The next element (or error) decoded so far, oldest first.
    pub fn next_element(&mut self) -> Option<Result<Element, BusError>> {
        self.out.pop_front()
    }

    /// Whether decoded elements are waiting.
    #[must_use]
    pub fn has_output(&self) -> bool {
        !self.out.is_empty()
    }

    fn start(&mut self) {
        self.element.clear();
        self.element.push(b'<');
        self.scan = Scan::Inside;
    }

    fn byte(&mut self, b: u8) {
        match self.scan {
            Scan::Between { stray } => {
                if b == b'<' {
                    if stray > 0 {
                        self.out.push_back(Err(protocol(format!(
                            "{stray} stray bytes between elements"
                        ))));
                    }
                    self.start();
                } else if !b.is_ascii_whitespace() {
                    self.scan = Scan::Between {
                        stray: stray.saturating_add(1),
                    };
                }
            }
            Scan::Inside => {
                if b == b'>' {
                    self.element.push(b);
                    self.out.push_back(Element::parse_bytes(&self.element));
                    self.element.clear();
                    self.scan = Scan::Between { stray: 0 };
                } else if b == b'<' {
                    self.out.push_back(Err(protocol(format!(
                        "element {:?} cut off by a new <",
                        snippet(&self.element)
                    ))));
                    self.start();
                } else if self.element.len() >= MAX_ELEMENT {
                    self.out.push_back(Err(protocol(format!(
                        "element {:?} longer than {MAX_ELEMENT} bytes",
                        snippet(&self.element)
                    ))));
                    self.element.clear();
                    self.scan = Scan::Skipping;
                } else {
                    self.element.push(b);
                }
            }
            Scan::Skipping => {
                if b == b'>' {
                    self.scan = Scan::Between { stray: 0 };
                } else if b == b'<' {
                    self.start();
                }
            }
        }
    }
}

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
    /// reports one (see the module doc). Reads what has already arrived (without waiting), so a
    /// server that hung up gives [`BusError::Closed`].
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

/// A socketcand server for any [`CanBus`]: a simulated rig on a [`super::VirtualBus`] reached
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

#[cfg(test)]
mod tests {
    use super::*;

    fn decode_all(bytes: &[u8]) -> Vec<Result<Element, String>> {
        let mut d = ElementDecoder::new();
        d.feed(bytes);
        std::iter::from_fn(|| d.next_element())
            .map(|r| r.map_err(|e| e.to_string()))
            .collect()
    }

    #[test]
    fn timestamps_scale_their_fraction() {
        assert_eq!(
            parse_timestamp("23.424242"),
            Some(Duration::new(23, 424_242_000))
        );
        assert_eq!(parse_timestamp("1.5"), Some(Duration::new(1, 500_000_000)));
        assert_eq!(parse_timestamp("0.000000001"), Some(Duration::new(0, 1)));
        assert_eq!(parse_timestamp("1"), None);
        assert_eq!(parse_timestamp("1."), None);
        assert_eq!(parse_timestamp(".5"), None);
        assert_eq!(parse_timestamp("-1.5"), None);
        assert_eq!(parse_timestamp("1.0000000001"), None);
    }

    #[test]
    fn error_classes_map_to_states() {
        assert_eq!(
            bus_state_from_error(CAN_ERR_BUSOFF, None),
            Some(BusState::BusOff)
        );
        assert_eq!(
            bus_state_from_error(CAN_ERR_RESTARTED, None),
            Some(BusState::ErrorActive)
        );
        assert_eq!(bus_state_from_error(CAN_ERR_CRTL, None), None);
        assert_eq!(
            bus_state_from_error(CAN_ERR_CRTL, Some(0x20)),
            Some(BusState::ErrorPassive)
        );
        assert_eq!(
            bus_state_from_error(CAN_ERR_CRTL, Some(0x04)),
            Some(BusState::ErrorWarning)
        );
        assert_eq!(
            bus_state_from_error(CAN_ERR_CRTL, Some(0x40)),
            Some(BusState::ErrorActive)
        );
        assert_eq!(bus_state_from_error(0x20, None), None);
    }

    #[test]
    fn the_decoder_reports_cut_off_and_stray_input_then_goes_on() {
        let got = decode_all(b"xx< hi < ok >  junk<echo>");
        assert_eq!(got.len(), 5, "{got:?}");
        assert!(got[0].as_ref().is_err_and(|e| e.contains("2 stray bytes")));
        assert!(got[1].as_ref().is_err_and(|e| e.contains("cut off")));
        assert_eq!(got[2], Ok(Element::Ok));
        assert!(got[3].as_ref().is_err_and(|e| e.contains("4 stray bytes")));
        assert_eq!(got[4], Ok(Element::Echo));
    }

    #[test]
    fn over_long_elements_are_skipped() {
        let mut stream = b"< ".to_vec();
        stream.extend(std::iter::repeat_n(b'a', MAX_ELEMENT + 10));
        stream.extend_from_slice(b" >< hi >");
        let got = decode_all(&stream);
        assert_eq!(got.len(), 2, "{got:?}");
        assert!(got[0].as_ref().is_err_and(|e| e.contains("longer than")));
        assert_eq!(got[1], Ok(Element::Hi));
    }
}
