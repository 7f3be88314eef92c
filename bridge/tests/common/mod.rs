//! What the integration tests share: a bridge on a free loopback port with a temporary run
//! log, a WebSocket client that can keep the heartbeat going by itself, and a bare HTTP GET.

#![allow(dead_code, clippy::unwrap_used)]

pub mod daemon;

use std::time::{Duration, Instant};

use cdcr_bridge::lease::Token;
use cdcr_bridge::protocol::{ErrorCode, Event, Hello, ServerMessage, Telemetry};
use cdcr_bridge::rig_select::{RigOptions, open_rig};
use cdcr_bridge::{Bridge, BridgeConfig};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;

pub const TOKEN: &str = "test-operator-token";

/// A bridge under test and the directory of its run log.
pub struct TestBridge {
    pub bridge: Bridge,
    pub dir: tempfile::TempDir,
}

impl TestBridge {
    pub async fn start() -> Self {
        Self::start_with(|_| {}).await
    }

    pub async fn start_with(adjust: impl FnOnce(&mut BridgeConfig)) -> Self {
        Self::start_seeded(7, adjust).await
    }

    /// A bridge whose simulated rig draws its noise from `seed`.
    pub async fn start_seeded(seed: u64, adjust: impl FnOnce(&mut BridgeConfig)) -> Self {
        Self::start_rig("sim", &RigOptions { seed, config: None }, |config, _| {
            adjust(config);
        })
        .await
    }

    /// A bridge on the rig `spec` opened with `options`; `adjust` is given the configuration
    /// and the run log's (temporary) directory.
    pub async fn start_rig(
        spec: &str,
        options: &RigOptions,
        adjust: impl FnOnce(&mut BridgeConfig, &std::path::Path),
    ) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let mut config = BridgeConfig::new(Token::new(TOKEN).unwrap());
        config.bind = "127.0.0.1:0".parse().unwrap();
        config.db = dir.path().join("runs.sqlite");
        config.web_dir = None;
        adjust(&mut config, dir.path());
        let rig = open_rig(spec, options).unwrap();
        let bridge = Bridge::start(config, rig).await.unwrap();
        Self { bridge, dir }
    }

    pub fn ws_url(&self) -> String {
        format!("ws://{}/ws", self.bridge.local_addr())
    }

    pub async fn client(&self) -> Client {
        Client::connect(&self.ws_url()).await
    }

    pub async fn get(&self, path: &str) -> (u16, String) {
        http_get(self.bridge.local_addr(), path).await
    }
}

/// A bare HTTP/1.1 GET: the status and the body.
pub async fn http_get(addr: std::net::SocketAddr, path: &str) -> (u16, String) {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).await.unwrap();
    let text = String::from_utf8(response).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    let chunked = head
        .lines()
        .any(|l| l.eq_ignore_ascii_case("transfer-encoding: chunked"));
    let body = if chunked {
        dechunk(body)
    } else {
        body.to_owned()
    };
    (status, body)
}

/// A response: status, headers (names in lower case) and the body's bytes.
pub struct Reply {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }
}

/// A bare HTTP/1.1 GET with `extra` header lines, its body as bytes; the bridge answers page
/// files and runs with a Content-Length, so the body is everything after the head.
pub async fn http_request(addr: std::net::SocketAddr, path: &str, extra: &[(&str, &str)]) -> Reply {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (name, value) in extra {
        request.push_str(&format!("{name}: {value}\r\n"));
    }
    request.push_str("\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).await.unwrap();
    let split = response.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8(response[..split].to_vec()).unwrap();
    let mut lines = head.lines();
    let status = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_owned()))
        .collect();
    Reply {
        status,
        headers,
        body: response[split + 4..].to_vec(),
    }
}

fn dechunk(mut body: &str) -> String {
    let mut out = String::new();
    loop {
        let (size, rest) = body.split_once("\r\n").unwrap();
        let size = usize::from_str_radix(size.trim(), 16).unwrap();
        if size == 0 {
            return out;
        }
        out.push_str(&rest[..size]);
        body = &rest[size + 2..];
    }
}

/// A protocol client. Everything it receives is kept in order; the helpers search it.
pub struct Client {
    outgoing: mpsc::UnboundedSender<Outgoing>,
    incoming: mpsc::UnboundedReceiver<Option<ServerMessage>>,
    pub next_id: u64,
    /// Messages received and not yet taken by a helper.
    pub inbox: Vec<ServerMessage>,
    pub closed: bool,
}

enum Outgoing {
    Text(String),
    Binary(Vec<u8>),
    KeepAlive(bool),
    Close,
}

impl Client {
    pub async fn connect(url: &str) -> Self {
        let (ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        let (mut sink, mut stream) = ws.split();
        let (out_tx, mut out_rx) = mpsc::unbounded_channel::<Outgoing>();
        let (in_tx, in_rx) = mpsc::unbounded_channel();
        tokio::spawn(async move {
            let mut keep_alive = false;
            let mut beat = tokio::time::interval(Duration::from_millis(100));
            loop {
                tokio::select! {
                    message = out_rx.recv() => match message {
                        Some(Outgoing::Text(t)) => {
                            if sink.send(Message::text(t)).await.is_err() { break }
                        }
                        Some(Outgoing::Binary(b)) => {
                            if sink.send(Message::binary(b)).await.is_err() { break }
                        }
                        Some(Outgoing::KeepAlive(on)) => keep_alive = on,
                        Some(Outgoing::Close) | None => {
                            let _ = sink.close().await;
                            break;
                        }
                    },
                    _ = beat.tick(), if keep_alive => {
                        let beat = json!({"type": "heartbeat"}).to_string();
                        if sink.send(Message::text(beat)).await.is_err() { break }
                    }
                }
            }
        });
        tokio::spawn(async move {
            while let Some(message) = stream.next().await {
                match message {
                    Ok(Message::Text(text)) => {
                        let parsed: ServerMessage = serde_json::from_str(text.as_str())
                            .unwrap_or_else(|e| panic!("unparsable server message {text}: {e}"));
                        if in_tx.send(Some(parsed)).is_err() {
                            break;
                        }
                    }
                    Ok(Message::Close(_)) | Err(_) => break,
                    Ok(_) => {}
                }
            }
            let _ = in_tx.send(None);
        });
        Self {
            outgoing: out_tx,
            incoming: in_rx,
            next_id: 1,
            inbox: Vec::new(),
            closed: false,
        }
    }

    pub fn send_raw(&self, text: impl Into<String>) {
        let _ = self.outgoing.send(Outgoing::Text(text.into()));
    }

    pub fn send_binary(&self, bytes: Vec<u8>) {
        let _ = self.outgoing.send(Outgoing::Binary(bytes));
    }

    /// Sends a heartbeat every 100 ms (or stops).
    pub fn keep_alive(&self, on: bool) {
        let _ = self.outgoing.send(Outgoing::KeepAlive(on));
    }

    pub fn close(&self) {
        let _ = self.outgoing.send(Outgoing::Close);
    }

    /// Receives into the inbox for up to `wait`.
    async fn pump(&mut self, wait: Duration) -> bool {
        match tokio::time::timeout(wait, self.incoming.recv()).await {
            Ok(Some(Some(m))) => {
                self.inbox.push(m);
                true
            }
            Ok(Some(None) | None) => {
                self.closed = true;
                false
            }
            Err(_) => false,
        }
    }

    /// Takes the first message matching `pick`, waiting up to `timeout`.
    pub async fn take<T>(
        &mut self,
        timeout: Duration,
        mut pick: impl FnMut(&ServerMessage) -> Option<T>,
    ) -> Option<T> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(i) = self.inbox.iter().position(|m| pick(m).is_some()) {
                let m = self.inbox.remove(i);
                return pick(&m);
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() || self.closed {
                return None;
            }
            self.pump(left).await;
            // Telemetry piles up: keep only the newest 200 messages of it.
            if self.inbox.len() > 400 {
                let mut telemetry_seen = 0;
                let total = self
                    .inbox
                    .iter()
                    .filter(|m| matches!(m, ServerMessage::Telemetry(_)))
                    .count();
                self.inbox.retain(|m| {
                    if matches!(m, ServerMessage::Telemetry(_)) {
                        telemetry_seen += 1;
                        telemetry_seen > total.saturating_sub(200)
                    } else {
                        true
                    }
                });
            }
        }
    }

    /// Everything received during `duration` (the inbox first), with when it was taken in.
    pub async fn drain_for(&mut self, duration: Duration) -> Vec<(Instant, ServerMessage)> {
        let now = Instant::now();
        let mut out: Vec<(Instant, ServerMessage)> =
            self.inbox.drain(..).map(|m| (now, m)).collect();
        let until = now + duration;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() || self.closed {
                return out;
            }
            if self.pump(left).await
                && let Some(m) = self.inbox.pop()
            {
                out.push((Instant::now(), m));
            }
        }
    }

    pub async fn hello(&mut self) -> Hello {
        self.take(Duration::from_secs(5), |m| match m {
            ServerMessage::Hello(h) => Some(h.clone()),
            _ => None,
        })
        .await
        .expect("a hello")
    }

    /// Sends `command` with a fresh id and returns the Ack or Error that answers it.
    pub async fn request(&mut self, mut command: Value) -> ServerMessage {
        let id = self.next_id;
        self.next_id += 1;
        command["id"] = json!(id);
        self.send_raw(command.to_string());
        self.reply(Some(id)).await
    }

    /// The Ack or Error with this id.
    pub async fn reply(&mut self, id: Option<u64>) -> ServerMessage {
        self.take(Duration::from_secs(10), |m| match m {
            ServerMessage::Ack { id: i, .. } | ServerMessage::Error { id: i, .. } if *i == id => {
                Some(m.clone())
            }
            _ => None,
        })
        .await
        .unwrap_or_else(|| panic!("no reply to request {id:?}"))
    }

    /// The Error with this id (the heartbeats' acks have no id either).
    pub async fn error_reply(&mut self, id: Option<u64>) -> ServerMessage {
        self.take(Duration::from_secs(10), |m| match m {
            ServerMessage::Error { id: i, .. } if *i == id => Some(m.clone()),
            _ => None,
        })
        .await
        .unwrap_or_else(|| panic!("no error reply with id {id:?}"))
    }

    pub async fn expect_ack(&mut self, command: Value) -> Option<i64> {
        match self.request(command.clone()).await {
            ServerMessage::Ack { run, .. } => run,
            other => panic!("{command} was refused: {other:?}"),
        }
    }

    pub async fn expect_error(&mut self, command: Value, code: ErrorCode) -> String {
        match self.request(command.clone()).await {
            ServerMessage::Error {
                code: c, reason, ..
            } if c == code => reason,
            other => panic!("{command}: expected {code:?}, got {other:?}"),
        }
    }

    /// The first event matching `pick` within `timeout`.
    pub async fn event<T>(
        &mut self,
        timeout: Duration,
        mut pick: impl FnMut(&Event) -> Option<T>,
    ) -> Option<T> {
        self.take(timeout, |m| match m {
            ServerMessage::Event(e) => pick(e),
            _ => None,
        })
        .await
    }

    /// Takes in what has arrived so far and drops its telemetry: what comes next is newer.
    fn forget_telemetry(&mut self) {
        loop {
            match self.incoming.try_recv() {
                Ok(Some(m)) => self.inbox.push(m),
                Ok(None) => self.closed = true,
                Err(_) => break,
            }
        }
        self.inbox
            .retain(|m| !matches!(m, ServerMessage::Telemetry(_)));
    }

    /// The next telemetry message received from now on (older ones are dropped).
    pub async fn fresh_telemetry(&mut self) -> Telemetry {
        self.forget_telemetry();
        self.take(Duration::from_secs(5), |m| match m {
            ServerMessage::Telemetry(t) => Some((**t).clone()),
            _ => None,
        })
        .await
        .expect("telemetry")
    }

    /// The first telemetry from now on that `pick` matches, within `timeout`.
    pub async fn telemetry_until(
        &mut self,
        timeout: Duration,
        mut pick: impl FnMut(&Telemetry) -> bool,
    ) -> Option<Telemetry> {
        self.forget_telemetry();
        self.take(timeout, |m| match m {
            ServerMessage::Telemetry(t) if pick(t) => Some((**t).clone()),
            _ => None,
        })
        .await
    }

    pub async fn acquire(&mut self) {
        self.expect_ack(json!({"type": "acquire_lease", "token": TOKEN}))
            .await;
    }
}
