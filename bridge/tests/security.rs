//! The bridge against an attacker, over real sockets: foreign origins and rebinding hosts,
//! token guessing, connection floods, TLS, the class code on a network bind, e-stop floods in
//! the run log, the audit trail, and what of `web/` is served.

#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use cdcr_bridge::lease::Token;
use cdcr_bridge::protocol::{ErrorCode, ServerMessage};
use common::{Client, TOKEN, TestBridge, http_get};
use futures_util::StreamExt;
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Sends a raw request and returns the status code of the answer.
async fn status_of(addr: SocketAddr, request: &str) -> u16 {
    let mut stream = TcpStream::connect(addr).await.unwrap();
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut buf = vec![0_u8; 512];
    let mut got = 0;
    while !buf[..got].windows(2).any(|w| w == b"\r\n") {
        let n = tokio::time::timeout(Duration::from_secs(5), stream.read(&mut buf[got..]))
            .await
            .expect("an answer within 5 s")
            .unwrap();
        assert!(n > 0, "closed without an answer");
        got += n;
    }
    let line = String::from_utf8_lossy(&buf[..got]);
    line.split(' ').nth(1).unwrap().parse().unwrap()
}

/// The status of a WebSocket upgrade with this `Host` and (optionally) `Origin`.
async fn upgrade_status(addr: SocketAddr, path: &str, host: &str, origin: Option<&str>) -> u16 {
    let origin = origin.map_or(String::new(), |o| format!("Origin: {o}\r\n"));
    let request = format!(
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n{origin}\r\n"
    );
    status_of(addr, &request).await
}

async fn get_status(addr: SocketAddr, path: &str, host: &str) -> u16 {
    status_of(
        addr,
        &format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"),
    )
    .await
}

#[tokio::test]
async fn only_the_bridges_own_page_may_open_the_websocket() {
    let bridge = TestBridge::start_with(|c| {
        c.allow_origins = vec!["https://lab.example.org".into()];
    })
    .await;
    let addr = bridge.bridge.local_addr();
    let host = addr.to_string();
    let own = format!("http://{addr}");
    assert_eq!(upgrade_status(addr, "/ws", &host, Some(&own)).await, 101);
    assert_eq!(
        upgrade_status(addr, "/ws", &host, None).await,
        101,
        "no Origin: a script"
    );
    let localhost = format!("localhost:{}", addr.port());
    assert_eq!(
        upgrade_status(
            addr,
            "/ws",
            &localhost,
            Some(&format!("http://{localhost}"))
        )
        .await,
        101
    );
    assert_eq!(
        upgrade_status(addr, "/ws", &host, Some("https://lab.example.org")).await,
        101,
        "--allow-origin"
    );
    for foreign in [
        "http://evil.example",
        "null",
        "file://",
        "http://localhost:1",
        &format!("https://{addr}"),
    ] {
        assert_eq!(
            upgrade_status(addr, "/ws", &host, Some(foreign)).await,
            403,
            "{foreign}"
        );
    }
}

#[tokio::test]
async fn a_rebinding_host_reads_nothing() {
    let bridge = TestBridge::start_with(|c| c.allow_hosts = vec!["lab-pc.local".into()]).await;
    let addr = bridge.bridge.local_addr();
    let port = addr.port();
    for path in ["/runs", "/", "/runs/1.json", "/audit"] {
        assert_eq!(
            get_status(addr, path, &format!("evil.example:{port}")).await,
            421,
            "{path}"
        );
    }
    assert_eq!(
        upgrade_status(
            addr,
            "/ws",
            &format!("evil.example:{port}"),
            Some(&format!("http://evil.example:{port}"))
        )
        .await,
        421
    );
    assert_eq!(get_status(addr, "/runs", &addr.to_string()).await, 200);
    assert_eq!(
        get_status(addr, "/runs", &format!("lab-pc.local:{port}")).await,
        200
    );
    assert_eq!(
        get_status(addr, "/runs", &format!("localhost:{port}")).await,
        200
    );
}

#[tokio::test]
async fn token_guesses_are_throttled_while_watching_and_estop_go_on() {
    let bridge = TestBridge::start_with(|c| c.token_lockout = Duration::from_secs(2)).await;
    let mut guesser = bridge.client().await;
    guesser.hello().await;
    for i in 0..5 {
        let reason = guesser
            .expect_error(
                json!({"type": "acquire_lease", "token": format!("guess-number-{i}")}),
                ErrorCode::BadToken,
            )
            .await;
        assert!(!reason.contains("guess-number"), "never echoed: {reason}");
    }
    // Locked out: even the right token is refused, on this connection and on a new one.
    let started = Instant::now();
    let reason = guesser
        .expect_error(
            json!({"type": "acquire_lease", "token": TOKEN}),
            ErrorCode::TokenLocked,
        )
        .await;
    assert!(reason.contains("refused"), "{reason}");
    let mut other = bridge.client().await;
    other.hello().await;
    other
        .expect_error(
            json!({"type": "acquire_lease", "token": TOKEN}),
            ErrorCode::TokenLocked,
        )
        .await;
    // Watching and the e-stop are never locked.
    let telemetry = guesser.fresh_telemetry().await;
    assert!(telemetry.seq > 0);
    guesser.expect_ack(json!({"type": "estop"})).await;
    // After the lockout the right token works.
    tokio::time::sleep(Duration::from_secs(2).saturating_sub(started.elapsed())).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    other
        .expect_ack(json!({"type": "acquire_lease", "token": TOKEN}))
        .await;
    other.expect_ack(json!({"type": "reset_estop"})).await;
}

#[tokio::test]
async fn a_flood_of_half_open_connections_does_not_keep_a_new_client_out() {
    // Caps small enough for a test: 64 connections in all and from one address.
    let bridge = TestBridge::start_with(|c| {
        c.limits.max_connections = 64;
        c.limits.max_per_peer = 64;
    })
    .await;
    let addr = bridge.bridge.local_addr();
    // An operator connected before the flood.
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    // 200 slowloris connections: each sends half a request line and waits.
    let mut flood = Vec::new();
    for _ in 0..200 {
        if let Ok(mut s) = TcpStream::connect(addr).await {
            let _ = s.write_all(b"GET /runs HTTP/1.1\r\nHost: ").await;
            flood.push(s);
        }
    }
    // A fresh client still gets in and e-stops; the operator's connection was never closed.
    let started = Instant::now();
    let mut fresh = bridge.client().await;
    fresh.hello().await;
    fresh.expect_ack(json!({"type": "estop"})).await;
    let latency = started.elapsed();
    eprintln!(
        "a fresh client's connect + hello + e-stop past 200 half-open connections: {latency:?}"
    );
    assert!(latency < Duration::from_secs(2), "{latency:?}");
    assert!(!operator.closed);
    operator.expect_ack(json!({"type": "reset_estop"})).await;
    let stats = bridge.bridge.stats();
    assert!(stats.evicted >= 130, "{stats:?}");
    // HTTP still answers too.
    assert_eq!(http_get(addr, "/runs").await.0, 200);
    drop(flood);
}

#[tokio::test]
async fn the_header_timeout_closes_a_slow_request() {
    let bridge = TestBridge::start_with(|c| {
        c.limits.header_timeout = Duration::from_millis(300);
    })
    .await;
    let mut slow = TcpStream::connect(bridge.bridge.local_addr())
        .await
        .unwrap();
    slow.write_all(b"GET /runs HTTP/1.1\r\n").await.unwrap();
    let started = Instant::now();
    let mut buf = [0_u8; 256];
    let read = tokio::time::timeout(Duration::from_secs(3), slow.read(&mut buf))
        .await
        .expect("closed within 3 s");
    // hyper answers 408 or just closes.
    let n = read.unwrap_or(0);
    let text = String::from_utf8_lossy(&buf[..n]);
    assert!(n == 0 || text.contains("408"), "{text}");
    assert!(started.elapsed() >= Duration::from_millis(250));
}

/// A self-signed certificate for `localhost`, written to `dir`.
fn self_signed(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf, Vec<u8>) {
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let cert_path = dir.join("cert.pem");
    let key_path = dir.join("key.pem");
    std::fs::write(&cert_path, cert.cert.pem()).unwrap();
    std::fs::write(&key_path, cert.signing_key.serialize_pem()).unwrap();
    (cert_path, key_path, cert.cert.der().to_vec())
}

#[tokio::test]
async fn tls_round_trip_with_a_self_signed_certificate() {
    use tokio_rustls::rustls;
    let certs = tempfile::tempdir().unwrap();
    let (cert, key, der) = self_signed(certs.path());
    let bridge = TestBridge::start_with(|c| c.tls = Some((cert, key))).await;
    let addr = bridge.bridge.local_addr();
    let mut roots = rustls::RootCertStore::empty();
    roots
        .add(rustls_pki_types::CertificateDer::from(der))
        .unwrap();
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let connector = tokio_rustls::TlsConnector::from(Arc::new(config));
    let tcp = TcpStream::connect(addr).await.unwrap();
    let name = rustls_pki_types::ServerName::try_from("localhost").unwrap();
    let tls = connector.connect(name, tcp).await.unwrap();
    let url = format!("wss://localhost:{}/ws", addr.port());
    let (mut ws, response) = tokio_tungstenite::client_async(url, tls).await.unwrap();
    assert_eq!(response.status(), 101);
    let first = tokio::time::timeout(Duration::from_secs(5), ws.next())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let hello: ServerMessage = serde_json::from_str(first.to_text().unwrap()).unwrap();
    assert!(matches!(hello, ServerMessage::Hello(_)), "{hello:?}");
    // Plain HTTP on the TLS port gets nothing.
    let mut plain = TcpStream::connect(addr).await.unwrap();
    plain
        .write_all(b"GET /runs HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .await
        .unwrap();
    let mut buf = [0_u8; 64];
    let n = tokio::time::timeout(Duration::from_secs(6), plain.read(&mut buf))
        .await
        .map_or(0, |r| r.unwrap_or(0));
    assert!(!String::from_utf8_lossy(&buf[..n]).contains("200 OK"));
}

#[tokio::test]
async fn on_a_network_bind_viewers_need_the_class_code() {
    let bridge = TestBridge::start_with(|c| {
        c.bind = "0.0.0.0:0".parse().unwrap();
        c.viewer_code = Some(Token::new("class-code-2026-fall").unwrap());
    })
    .await;
    let port = bridge.bridge.local_addr().port();
    let addr: SocketAddr = ([127, 0, 0, 1], port).into();
    let host = addr.to_string();
    assert_eq!(upgrade_status(addr, "/ws", &host, None).await, 403);
    assert_eq!(
        upgrade_status(addr, "/ws?code=wrong-code-000", &host, None).await,
        403
    );
    assert_eq!(get_status(addr, "/runs", &host).await, 403);
    assert_eq!(
        upgrade_status(addr, "/ws?code=class-code-2026-fall", &host, None).await,
        101
    );
    assert_eq!(
        get_status(addr, "/runs?code=class-code-2026-fall", &host).await,
        200
    );
    // The operator token also lets one in; with the code a viewer watches and e-stops.
    assert_eq!(
        upgrade_status(addr, &format!("/ws?token={TOKEN}"), &host, None).await,
        101
    );
    let mut viewer = Client::connect(&format!("ws://{addr}/ws?code=class-code-2026-fall")).await;
    viewer.hello().await;
    viewer.expect_ack(json!({"type": "estop"})).await;
    // A loopback bind needs no code whatever is configured.
    let local = TestBridge::start_with(|c| {
        c.viewer_code = Some(Token::new("class-code-2026-fall").unwrap());
    })
    .await;
    let addr = local.bridge.local_addr();
    assert_eq!(
        upgrade_status(addr, "/ws", &addr.to_string(), None).await,
        101
    );
}

fn query_db(dir: &std::path::Path, sql: &str) -> Vec<Vec<String>> {
    let conn = rusqlite::Connection::open(dir.join("runs.sqlite")).unwrap();
    let mut statement = conn.prepare(sql).unwrap();
    let columns = statement.column_count();
    statement
        .query_map([], |r| {
            (0..columns)
                .map(|i| {
                    r.get::<_, rusqlite::types::Value>(i).map(|v| match v {
                        rusqlite::types::Value::Text(t) => t,
                        rusqlite::types::Value::Integer(i) => i.to_string(),
                        other => format!("{other:?}"),
                    })
                })
                .collect()
        })
        .unwrap()
        .map(Result::unwrap)
        .collect()
}

#[tokio::test]
async fn an_estop_flood_is_one_row_and_the_audit_trail_names_who_did_what() {
    let bridge = TestBridge::start().await;
    let mut viewer = bridge.client().await;
    viewer.hello().await;
    for _ in 0..500 {
        viewer.expect_ack(json!({"type": "estop"})).await;
    }
    let mut operator = bridge.client().await;
    operator.hello().await;
    operator
        .expect_error(
            json!({"type": "acquire_lease", "token": "not-the-token"}),
            ErrorCode::BadToken,
        )
        .await;
    operator.acquire().await;
    operator.keep_alive(true);
    operator.expect_ack(json!({"type": "reset_estop"})).await;
    operator
        .expect_ack(json!({"type": "jog", "theta": 0.3, "alpha": 0.0}))
        .await;
    // A viewer that tries to drive is refused, and audited (a flood of refusals is a few rows).
    for _ in 0..200 {
        viewer
            .expect_error(
                json!({"type": "jog", "theta": 0.3, "alpha": 0.0}),
                ErrorCode::NotOperator,
            )
            .await;
    }
    // The run log is written by its own thread: give it a moment.
    tokio::time::sleep(Duration::from_millis(700)).await;
    let dir = bridge.dir.path();
    let estops = query_db(
        dir,
        "SELECT kind, detail FROM events WHERE kind LIKE 'estop%' ORDER BY id",
    );
    let kinds: Vec<&str> = estops.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(
        kinds,
        ["estop", "estop_repeated", "estop_reset"],
        "{estops:?}"
    );
    // 499 repeats of the first; 500 if the first e-stop came while the rig was still enabling
    // at start-up (it interrupts the enable, which latches the e-stop itself).
    let repeats = &estops[1][1];
    assert!(
        repeats.starts_with("499 more e-stop(s)") || repeats.starts_with("500 more e-stop(s)"),
        "{estops:?}"
    );
    // The audit trail over HTTP, for the operator only.
    let addr = bridge.bridge.local_addr();
    assert_eq!(http_get(addr, "/audit").await.0, 403);
    let (status, body) = http_get(addr, &format!("/audit?token={TOKEN}")).await;
    assert_eq!(status, 200, "{body}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(&body).unwrap();
    let has = |action: &str, outcome: &str| {
        rows.iter()
            .any(|r| r["action"] == action && r["outcome"] == outcome)
    };
    assert!(has("estop", "ok") || repeats.starts_with("500"), "{rows:?}");
    assert!(has("acquire_lease", "bad_token"));
    assert!(has("acquire_lease", "ok"));
    assert!(has("reset_estop", "ok"));
    assert!(has("jog", "ok"));
    assert!(has("jog", "not_operator"));
    assert!(
        !body.contains("not-the-token") && !body.contains(TOKEN),
        "no token in the trail"
    );
    let estop_rows = rows.iter().filter(|r| r["action"] == "estop").count();
    assert!(
        estop_rows <= 1,
        "repeated e-stops are counted, not audited one by one"
    );
    let refused = rows
        .iter()
        .filter(|r| r["action"] == "jog" && r["outcome"] == "not_operator")
        .count();
    assert!(
        (1..=40).contains(&refused),
        "{refused} rows for 200 refusals"
    );
    assert!(rows.iter().all(|r| {
        r["peer"]
            .as_str()
            .is_some_and(|p| p.starts_with("127.0.0.1:"))
    }));
}

#[tokio::test]
async fn only_the_files_the_page_loads_are_served() {
    let web = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(web.path().join("src")).unwrap();
    std::fs::write(
        web.path().join("index.html"),
        "<!doctype html><title>page</title>",
    )
    .unwrap();
    std::fs::write(web.path().join("src/main.js"), "export {};").unwrap();
    std::fs::write(web.path().join("package.json"), "{}").unwrap();
    std::fs::write(web.path().join("README.md"), "# notes").unwrap();
    std::fs::write(
        web.path().join("manifest.json"),
        r#"{"files": ["index.html", "src/main.js", "../secret", "/etc/passwd"]}"#,
    )
    .unwrap();
    let dir = web.path().to_owned();
    let bridge = TestBridge::start_with(move |c| c.web_dir = Some(dir)).await;
    let addr = bridge.bridge.local_addr();
    assert_eq!(http_get(addr, "/").await.0, 200);
    assert_eq!(http_get(addr, "/index.html").await.0, 200);
    assert_eq!(http_get(addr, "/src/main.js").await.0, 200);
    for path in [
        "/package.json",
        "/README.md",
        "/manifest.json",
        "/../secret",
        "/src/",
    ] {
        assert_eq!(http_get(addr, path).await.0, 404, "{path}");
    }
}
