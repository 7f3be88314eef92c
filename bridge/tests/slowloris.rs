//! A slowloris against the bridge as a process under a desktop's open-file limit (`ulimit -n
//! 1024`): 1,100 half-sent requests, re-opened as fast as the bridge closes them, while a fresh
//! client connects and e-stops, 20 times. Prints the latency figures (BENCHMARKS.md, "Bridge
//! security").

#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use common::Client;
use common::daemon::BridgeProcess;
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const SLOWLORIS: usize = 1100;
const TRIALS: usize = 20;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fresh_client_estops_through_a_slowloris_under_ulimit_1024() {
    let dir = tempfile::tempdir().unwrap();
    // Killed when dropped.
    let bridge = BridgeProcess::start_limited(dir.path(), &[], Some(1024));
    let addr: std::net::SocketAddr = bridge.addr.parse().unwrap();
    let limits = std::fs::read_to_string(format!("/proc/{}/limits", bridge.child.id())).unwrap();
    let open_files = limits
        .lines()
        .find(|l| l.starts_with("Max open files"))
        .unwrap()
        .to_owned();
    assert!(
        open_files.split_whitespace().nth(3) == Some("1024"),
        "{open_files}"
    );

    // The operator, connected before the attack.
    let mut operator = Client::connect(&format!("ws://{addr}/ws")).await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);

    // The attacker: 1,100 connections that each send half a request line, re-opened whenever
    // the bridge closes one.
    let stop = Arc::new(AtomicBool::new(false));
    let opened = Arc::new(AtomicU64::new(0));
    let mut attackers = Vec::new();
    for _ in 0..SLOWLORIS {
        let stop = Arc::clone(&stop);
        let opened = Arc::clone(&opened);
        attackers.push(tokio::spawn(async move {
            while !stop.load(Ordering::Relaxed) {
                let Ok(mut s) = TcpStream::connect(addr).await else {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                opened.fetch_add(1, Ordering::Relaxed);
                let _ = s.write_all(b"GET /runs HTTP/1.1\r\nHost: 127").await;
                // Hold it until the bridge closes it (or the test ends).
                let mut buf = [0_u8; 64];
                loop {
                    tokio::select! {
                        r = s.read(&mut buf) => if matches!(r, Ok(0) | Err(_)) {
                            // Closed by the bridge: open another, as a slowloris tool does.
                            tokio::time::sleep(Duration::from_millis(10)).await;
                            break;
                        },
                        () = tokio::time::sleep(Duration::from_millis(100)) => {
                            if stop.load(Ordering::Relaxed) { return; }
                        }
                    }
                }
            }
        }));
    }
    // Let the flood fill every slot.
    let deadline = Instant::now() + Duration::from_secs(10);
    while opened.load(Ordering::Relaxed) < SLOWLORIS as u64 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = opened.load(Ordering::Relaxed);

    let mut latencies = Vec::new();
    for _ in 0..TRIALS {
        let started = Instant::now();
        let mut fresh = Client::connect(&format!("ws://{addr}/ws")).await;
        fresh.hello().await;
        fresh.expect_ack(json!({"type": "estop"})).await;
        latencies.push(started.elapsed());
        fresh.close();
        operator.expect_ack(json!({"type": "reset_estop"})).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let reopened = opened.load(Ordering::Relaxed) - before;
    stop.store(true, Ordering::Relaxed);
    assert!(
        !operator.closed,
        "the operator's connection was never closed"
    );
    latencies.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    eprintln!(
        "slowloris of {SLOWLORIS} under ulimit -n 1024: a fresh client's connect + hello + e-stop ack in {:.1} ms median, {:.1} ms p95, {:.1} ms max over {TRIALS} trials; the attacker re-opened {reopened} connections meanwhile",
        ms(latencies[TRIALS / 2]),
        ms(latencies[TRIALS * 95 / 100 - 1]),
        ms(latencies[TRIALS - 1])
    );
    assert!(
        latencies[TRIALS - 1] < Duration::from_secs(2),
        "{latencies:?}"
    );
    for a in attackers {
        a.abort();
    }
}
