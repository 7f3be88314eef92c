//! The socketcand protocol as a pure codec (sans-IO): one [`Element`] to and from its text,
//! and the [`ElementDecoder`] that splits a TCP byte stream into elements however it was cut
//! into reads; the error classes of `linux/can/error.h` that error frames carry, and the bus
//! state they announce. The protocol itself is in the [module above](super).

use std::collections::VecDeque;
use std::fmt;
use std::time::Duration;

use crate::bus::BusState;
use crate::error::BusError;
use crate::frame::CanFrame;

/// The longest element the decoder holds, bytes; a longer one is dropped with an error.
/// socketcand's own buffer (`MAXLEN`, sized for ISO-TP PDUs) is about this size.
pub const MAX_ELEMENT: usize = 8192;

/// The longest bus name socketcand accepts in `< open ... >` (protocol.md: "at maximum 16
/// characters").
pub const MAX_BUS_NAME: usize = 16;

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

pub(super) fn protocol(what: impl Into<String>) -> BusError {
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
