//! The socketcand server and client in one process: the exact bytes the server writes to a
//! plain TCP client, and `SocketcandClient`s exchanging frames through it with a virtual bus.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use cdcr_rig::bus::socketcand::{SocketcandClient, SocketcandServer};
use cdcr_rig::bus::{BusState, CanBus, VirtualBus};
use cdcr_rig::{BusError, CanFrame};

const WAIT: Duration = Duration::from_secs(5);

/// A server on a free loopback port serving `bus` as `vcan0`.
fn server(bus: &VirtualBus) -> SocketcandServer {
    let bus = bus.clone();
    SocketcandServer::bind("127.0.0.1:0", move |name| {
        if name == "vcan0" {
            Ok(Box::new(bus.endpoint()) as Box<dyn CanBus>)
        } else {
            Err(BusError::Open {
                interface: name.to_owned(),
                reason: "not served".into(),
            })
        }
    })
    .expect("a loopback port to listen on")
}

/// A plain TCP client that reads exact elements.
struct Raw {
    stream: TcpStream,
    buf: Vec<u8>,
}

impl Raw {
    fn connect(server: &SocketcandServer) -> Self {
        let stream = TcpStream::connect(server.local_addr()).expect("the server accepts");
        stream.set_read_timeout(Some(WAIT)).expect("a read timeout");
        Self {
            stream,
            buf: Vec::new(),
        }
    }

    fn send(&mut self, text: &str) {
        self.stream
            .write_all(text.as_bytes())
            .expect("the server reads");
    }

    /// The next element's exact text, `< ... >`; `None` on EOF.
    fn element(&mut self) -> Option<String> {
        loop {
            if let Some(end) = self.buf.iter().position(|&b| b == b'>') {
                let text: Vec<u8> = self.buf.drain(..=end).collect();
                return Some(String::from_utf8(text).expect("the server writes ASCII"));
            }
            let mut chunk = [0u8; 512];
            let n = self
                .stream
                .read(&mut chunk)
                .expect("read within the timeout");
            if n == 0 {
                return None;
            }
            self.buf.extend_from_slice(&chunk[..n]);
        }
    }

    fn expect(&mut self, text: &str) {
        assert_eq!(self.element().as_deref(), Some(text));
    }
}

#[test]
fn the_server_speaks_socketcand_byte_for_byte() {
    let bus = VirtualBus::new();
    let srv = server(&bus);
    let mut local = bus.endpoint();
    let mut raw = Raw::connect(&srv);
    raw.expect("< hi >");
    raw.send("< bogus >");
    raw.expect("< error unknown command >");
    raw.send("< open vcan0 >");
    raw.expect("< ok >");
    // BCM mode: send works, frames are not forwarded, BCM jobs are refused.
    raw.send("< send 1AAAAAAA 2 1 f1 >");
    assert_eq!(
        local.recv_timeout(WAIT).unwrap(),
        Some(CanFrame::new_extended(0x1AAA_AAAA, &[0x01, 0xF1]).unwrap())
    );
    raw.send("< subscribe 0 0 123 >");
    raw.expect("< error broadcast-manager jobs are not supported by this server >");
    raw.send("< rawmode >");
    raw.expect("< ok >");
    raw.send("< rawmode >");
    raw.expect("< error unknown command >");
    raw.send("< echo >");
    raw.expect("< echo >");

    local
        .send(&CanFrame::new(0x123, &[0x1A, 0x22, 0x03, 0x44]).unwrap())
        .unwrap();
    let frame = raw.element().unwrap();
    let fields: Vec<&str> = frame.split(' ').collect();
    assert_eq!(fields.len(), 6, "{frame:?}");
    assert_eq!((fields[0], fields[1], fields[2]), ("<", "frame", "123"));
    assert_eq!((fields[4], fields[5]), ("1A220344", ">"));
    let (secs, usecs) = fields[3].split_once('.').unwrap();
    assert!(
        secs.parse::<u64>().unwrap() > 1_600_000_000,
        "wall clock: {frame:?}"
    );
    assert_eq!(usecs.len(), 6);
    assert!(usecs.bytes().all(|b| b.is_ascii_digit()));

    local
        .send(&CanFrame::new_extended(0x5, &[]).unwrap())
        .unwrap();
    let frame = raw.element().unwrap();
    assert!(frame.starts_with("< frame 00000005 "), "{frame:?}");
    assert!(
        frame.ends_with("  >"),
        "empty data keeps its field: {frame:?}"
    );

    // Malformed commands are answered and the session goes on.
    raw.send("< send 123 2 1 >");
    let reply = raw.element().unwrap();
    assert!(reply.starts_with("< error malformed"), "{reply:?}");
    raw.send("< send 7FF 0 >");
    assert_eq!(
        local.recv_timeout(WAIT).unwrap(),
        Some(CanFrame::new(0x7FF, &[]).unwrap())
    );

    // Bus-off is reported as socketcand reports error frames.
    bus.set_state(BusState::BusOff);
    let error = raw.element().unwrap();
    assert!(error.starts_with("< error 040 "), "{error:?}");
    bus.set_state(BusState::ErrorActive);
    let error = raw.element().unwrap();
    assert!(error.starts_with("< error 100 "), "{error:?}");

    raw.send("< bcmmode >");
    raw.expect("< ok >");
}

#[test]
fn an_unknown_bus_is_refused_and_the_connection_closed() {
    let bus = VirtualBus::new();
    let srv = server(&bus);
    let mut raw = Raw::connect(&srv);
    raw.expect("< hi >");
    raw.send("< open can9 >");
    let reply = raw.element().unwrap();
    assert!(
        reply.starts_with("< error could not open bus can9"),
        "{reply:?}"
    );
    assert_eq!(raw.element(), None);
}

#[test]
fn a_client_handshakes_and_exchanges_frames() {
    let bus = VirtualBus::new();
    let srv = server(&bus);
    let addr = srv.local_addr().to_string();
    let mut a = SocketcandClient::connect(&addr, "vcan0", WAIT).unwrap();
    let mut b = SocketcandClient::connect(&addr, "vcan0", WAIT).unwrap();
    let mut local = bus.endpoint();
    assert_eq!(a.interface(), format!("{addr}:vcan0"));

    let frames = [
        CanFrame::new(0x000, &[]).unwrap(),
        CanFrame::new(0x7FF, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
        CanFrame::new_extended(0x1FFF_FFFF, &[0xFF; 8]).unwrap(),
        CanFrame::new_extended(0x0000_0001, &[]).unwrap(),
    ];
    for frame in &frames {
        a.send(frame).unwrap();
    }
    for frame in &frames {
        assert_eq!(b.recv_timeout(WAIT).unwrap(), Some(*frame));
        assert_eq!(local.recv_timeout(WAIT).unwrap(), Some(*frame));
    }
    // A client does not hear itself.
    assert_eq!(a.recv_timeout(Duration::from_millis(50)).unwrap(), None);
    assert!(b.last_timestamp().is_some());

    // And the other way, from the local endpoint to both clients.
    let frame = CanFrame::new(0x55, &[0xAA]).unwrap();
    local.send(&frame).unwrap();
    assert_eq!(a.recv_timeout(WAIT).unwrap(), Some(frame));
    assert_eq!(b.recv_timeout(WAIT).unwrap(), Some(frame));

    assert!(a.ping(WAIT).unwrap() < WAIT);
    assert_eq!(a.state().unwrap(), BusState::Unknown);
}

#[test]
fn timeouts_return_on_time_and_zero_does_not_block() {
    let bus = VirtualBus::new();
    let srv = server(&bus);
    let mut a = SocketcandClient::connect(&srv.local_addr().to_string(), "vcan0", WAIT).unwrap();
    let start = Instant::now();
    assert_eq!(a.recv_timeout(Duration::from_millis(100)).unwrap(), None);
    let took = start.elapsed();
    assert!(took >= Duration::from_millis(100), "{took:?}");
    assert!(took < Duration::from_secs(2), "{took:?}");
    let start = Instant::now();
    assert_eq!(a.try_recv().unwrap(), None);
    assert!(start.elapsed() < Duration::from_millis(500));
}

#[test]
fn frames_kept_during_a_ping_are_delivered_in_order() {
    let bus = VirtualBus::new();
    let srv = server(&bus);
    let mut a = SocketcandClient::connect(&srv.local_addr().to_string(), "vcan0", WAIT).unwrap();
    let mut local = bus.endpoint();
    for i in 0..20u8 {
        local.send(&CanFrame::new(0x100, &[i]).unwrap()).unwrap();
    }
    // Wait until the server forwarded them (they are now in the socket), then ping.
    std::thread::sleep(Duration::from_millis(100));
    a.ping(WAIT).unwrap();
    for i in 0..20u8 {
        assert_eq!(
            a.recv_timeout(WAIT).unwrap(),
            Some(CanFrame::new(0x100, &[i]).unwrap())
        );
    }
}

#[test]
fn bus_off_reaches_the_client_state() {
    let bus = VirtualBus::new();
    let srv = server(&bus);
    let mut a = SocketcandClient::connect(&srv.local_addr().to_string(), "vcan0", WAIT).unwrap();
    bus.set_state(BusState::BusOff);
    let deadline = Instant::now() + WAIT;
    while a.state().unwrap() != BusState::BusOff {
        assert!(Instant::now() < deadline, "bus-off never reported");
        std::thread::sleep(Duration::from_millis(5));
    }
    bus.set_state(BusState::ErrorActive);
    while a.state().unwrap() != BusState::ErrorActive {
        assert!(Instant::now() < deadline, "restart never reported");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn the_handshake_fails_with_open_errors() {
    let bus = VirtualBus::new();
    let srv = server(&bus);
    let addr = srv.local_addr().to_string();
    match SocketcandClient::connect(&addr, "can9", WAIT) {
        Err(BusError::Open { interface, reason }) => {
            assert_eq!(interface, format!("{addr}:can9"));
            assert!(reason.contains("could not open bus"), "{reason}");
        }
        other => panic!("expected an open error, got {other:?}"),
    }
    assert!(matches!(
        SocketcandClient::connect(&addr, "bad name", WAIT),
        Err(BusError::Open { .. })
    ));
    // A port nobody listens on (the server's, after it stopped).
    let mut stopped = server(&bus);
    let gone = stopped.local_addr().to_string();
    stopped.shutdown();
    assert!(matches!(
        SocketcandClient::connect(&gone, "vcan0", WAIT),
        Err(BusError::Open { .. })
    ));
}

#[test]
fn a_silent_server_times_the_handshake_out() {
    // Accepts but never says < hi >.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let start = Instant::now();
    let result = SocketcandClient::connect(&addr, "can0", Duration::from_millis(200));
    assert!(matches!(result, Err(BusError::Open { .. })), "{result:?}");
    assert!(start.elapsed() < Duration::from_secs(3));
    drop(listener);
}

#[test]
fn shutdown_closes_the_clients() {
    let bus = VirtualBus::new();
    let mut srv = server(&bus);
    let mut a = SocketcandClient::connect(&srv.local_addr().to_string(), "vcan0", WAIT).unwrap();
    srv.shutdown();
    let start = Instant::now();
    let result = a.recv_timeout(WAIT);
    assert!(matches!(result, Err(BusError::Closed)), "{result:?}");
    assert!(start.elapsed() < WAIT);
    assert!(matches!(a.state(), Err(BusError::Closed)));
    assert!(matches!(
        a.send(&CanFrame::new(1, &[]).unwrap()),
        Err(BusError::Closed)
    ));
}

/// Answers a request on 0x601 with the same bytes on 0x581, and sends 0x701 each tick.
struct Responder;

impl cdcr_rig::bus::VirtualNode for Responder {
    fn on_frame(&mut self, frame: &CanFrame, out: &mut Vec<CanFrame>) {
        if frame.id() == 0x601 {
            out.push(CanFrame::new(0x581, frame.data()).expect("a valid reply"));
        }
    }
    fn tick(&mut self, _now: f64, out: &mut Vec<CanFrame>) {
        out.push(CanFrame::new(0x701, &[0x05]).expect("a valid heartbeat"));
    }
}

#[test]
fn a_simulated_device_answers_over_the_network() {
    let bus = VirtualBus::new();
    bus.attach(std::sync::Arc::new(std::sync::Mutex::new(Responder)));
    let srv = server(&bus);
    let mut a = SocketcandClient::connect(&srv.local_addr().to_string(), "vcan0", WAIT).unwrap();
    let mut b = SocketcandClient::connect(&srv.local_addr().to_string(), "vcan0", WAIT).unwrap();
    a.send(&CanFrame::new(0x601, &[0x40, 0x41, 0x60, 0x00]).unwrap())
        .unwrap();
    // The requester gets the reply; the other client sees request and reply, in bus order.
    assert_eq!(
        a.recv_timeout(WAIT).unwrap(),
        Some(CanFrame::new(0x581, &[0x40, 0x41, 0x60, 0x00]).unwrap())
    );
    assert_eq!(b.recv_timeout(WAIT).unwrap().map(|f| f.id()), Some(0x601));
    assert_eq!(b.recv_timeout(WAIT).unwrap().map(|f| f.id()), Some(0x581));
    bus.tick(0.01);
    assert_eq!(
        a.recv_timeout(WAIT).unwrap(),
        Some(CanFrame::new(0x701, &[0x05]).unwrap())
    );
    assert_eq!(
        b.recv_timeout(WAIT).unwrap(),
        Some(CanFrame::new(0x701, &[0x05]).unwrap())
    );
}
