//! The bridge's benchmark (not a timed test): `cargo bench -p cdcr-bridge --bench bridge`.
//!
//! 1. Fan-out: 100 viewers on loopback at 50 Hz telemetry, plus one deliberately slow client
//!    (a 4 KiB receive buffer, reading one message a second): latency from the bridge's
//!    `sent_at_ms` to each viewer's receipt (p50, p99, max), telemetry dropped for the slow
//!    client, and the process's resident memory over the run.
//! 2. The control loop at 100 Hz: idle, and running a spiral with QPSO-MPC at its paper period
//!    0.01 s: tick lateness (p50, p99, max), work time, deadline misses.
//!
//! Without `--bench` (as `cargo test --benches` runs it) it does a one-second smoke run.

#![allow(clippy::unwrap_used, clippy::print_stdout, missing_docs)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use cdcr_bridge::lease::Token;
use cdcr_bridge::protocol::{Event, LoopStatus, ServerMessage};
use cdcr_bridge::rig_select::{RigOptions, open_rig};
use cdcr_bridge::{Bridge, BridgeConfig};
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use tokio::runtime::Runtime;
use tokio_tungstenite::tungstenite::Message;

const TOKEN: &str = "bench-operator-token";

fn runtime(threads: usize) -> Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads)
        .enable_all()
        .build()
        .unwrap()
}

fn start(
    server: &Runtime,
    dir: &std::path::Path,
    name: &str,
    idle_period: f64,
    realtime: Option<u8>,
) -> Bridge {
    let mut config = BridgeConfig::new(Token::new(TOKEN).unwrap());
    config.bind = "127.0.0.1:0".parse().unwrap();
    config.db = dir.join(format!("{name}.sqlite"));
    config.web_dir = None;
    config.telemetry_hz = 50.0;
    config.control.idle_period = idle_period;
    config.control.realtime_priority = realtime;
    // A small kernel buffer: the slow client lags within seconds instead of after megabytes.
    config.tcp_send_buffer = Some(16 * 1024);
    let rig = open_rig(
        "sim",
        &RigOptions {
            seed: 1,
            config: None,
        },
    )
    .unwrap();
    server.block_on(Bridge::start(config, rig)).unwrap()
}

fn unix_ms() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
        * 1e3
}

/// `sent_at_ms` read straight from the text, as a viewer that only plots would.
fn sent_at(text: &str) -> Option<f64> {
    let rest = &text[text.find("\"sent_at_ms\":")? + 13..];
    let end = rest.find([',', '}'])?;
    rest[..end].parse().ok()
}

fn resident_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss
)]
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1]
}

struct FanOut {
    latencies: Vec<f64>,
    messages_per_viewer: f64,
    bytes: usize,
    rss: Vec<(f64, u64)>,
    dropped: u64,
    slow_received: usize,
    loop_status: LoopStatus,
}

fn fan_out(viewers: usize, seconds: f64, dir: &std::path::Path) -> FanOut {
    let server = runtime(2);
    let clients = runtime(2);
    let bridge = start(&server, dir, "fanout", 0.01, None);
    let url = format!("ws://{}/ws", bridge.local_addr());
    let warmup = Duration::from_secs(2);
    let measure = Duration::from_secs_f64(seconds);
    let result = clients.block_on(async {
        let begin = Instant::now();
        let measure_from = begin + warmup;
        let end = measure_from + measure;
        let stop = Arc::new(AtomicBool::new(false));
        let mut tasks = Vec::new();
        for _ in 0..viewers {
            let url = url.clone();
            tasks.push(tokio::spawn(async move {
                let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
                let mut latencies = Vec::with_capacity(1024);
                let mut count = 0_usize;
                let mut bytes = 0;
                loop {
                    let left = end.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    let Ok(Some(Ok(Message::Text(text)))) =
                        tokio::time::timeout(left, ws.next()).await
                    else {
                        continue;
                    };
                    let received = unix_ms();
                    if let Some(sent) = sent_at(text.as_str())
                        && Instant::now() >= measure_from
                    {
                        latencies.push(received - sent);
                        count += 1;
                        bytes = text.len();
                    }
                }
                let _ = ws.close(None).await;
                (latencies, count, bytes)
            }));
        }
        // The slow client: a tiny receive window, one message a second.
        let slow_stop = Arc::clone(&stop);
        let slow_url = url.clone();
        let addr = bridge.local_addr();
        let slow = tokio::spawn(async move {
            let socket = tokio::net::TcpSocket::new_v4().unwrap();
            socket.set_recv_buffer_size(4096).unwrap();
            let stream = socket.connect(addr).await.unwrap();
            let (mut ws, _) = tokio_tungstenite::client_async(&slow_url, stream)
                .await
                .unwrap();
            let mut received = 0;
            while !slow_stop.load(Ordering::Relaxed) {
                if let Ok(Some(Ok(_))) =
                    tokio::time::timeout(Duration::from_millis(50), ws.next()).await
                {
                    received += 1;
                }
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            received
        });
        let mut rss = Vec::new();
        while Instant::now() < end {
            if let Some(kib) = resident_kib() {
                rss.push((begin.elapsed().as_secs_f64(), kib));
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        let mut latencies = Vec::new();
        let mut counts = 0;
        let mut bytes = 0;
        for t in tasks {
            let (l, c, b) = t.await.unwrap();
            latencies.extend(l);
            counts += c;
            bytes = bytes.max(b);
        }
        // One more viewer reads the loop's figures.
        let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
        let mut loop_status = LoopStatus::default();
        while let Some(Ok(message)) = ws.next().await {
            if let Message::Text(text) = message
                && let Ok(ServerMessage::Telemetry(t)) = serde_json::from_str(text.as_str())
            {
                loop_status = t.loop_timing;
                break;
            }
        }
        stop.store(true, Ordering::Relaxed);
        let slow_received = slow.await.unwrap();
        #[allow(clippy::cast_precision_loss)]
        let per_viewer = counts as f64 / viewers as f64;
        (
            latencies,
            per_viewer,
            bytes,
            rss,
            slow_received,
            loop_status,
        )
    });
    let dropped = bridge.stats().telemetry_dropped;
    server.block_on(bridge.shutdown());
    let (mut latencies, messages_per_viewer, bytes, rss, slow_received, loop_status) = result;
    latencies.sort_by(f64::total_cmp);
    FanOut {
        latencies,
        messages_per_viewer,
        bytes,
        rss,
        dropped,
        slow_received,
        loop_status,
    }
}

/// The loop's figures after `seconds` idle at 100 Hz, or after a whole spiral run at 0.01 s.
fn control_loop(
    seconds: f64,
    experiment: bool,
    realtime: Option<u8>,
    dir: &std::path::Path,
) -> (LoopStatus, u64) {
    let server = runtime(2);
    let clients = runtime(1);
    let name = format!(
        "{}-{realtime:?}",
        if experiment { "spiral" } else { "idle" }
    );
    let bridge = start(&server, dir, &name, 0.01, realtime);
    let url = format!("ws://{}/ws", bridge.local_addr());
    let status = clients.block_on(async {
        let (ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
        let (mut sink, mut stream) = ws.split();
        let mut steps = 0;
        if experiment {
            let mut config = ExperimentConfig::paper(
                Task::Spiral,
                ControllerSpec::from_name("qpso-mpc").unwrap(),
                PlantConfig::lab(),
                1,
            );
            config.duration = config.duration.min(seconds);
            let start = json!({"type": "acquire_lease", "token": TOKEN}).to_string();
            sink.send(Message::text(start)).await.unwrap();
            let run = json!({"type": "start_experiment", "config": config}).to_string();
            sink.send(Message::text(run)).await.unwrap();
        }
        let until = Instant::now() + Duration::from_secs_f64(seconds + 5.0);
        let mut idle_end = Instant::now() + Duration::from_secs_f64(seconds);
        let mut beat = tokio::time::interval(Duration::from_millis(100));
        let mut last = LoopStatus::default();
        loop {
            tokio::select! {
                _ = beat.tick() => {
                    let hb = json!({"type": "heartbeat"}).to_string();
                    if sink.send(Message::text(hb)).await.is_err() { break }
                }
                message = stream.next() => {
                    let Some(Ok(Message::Text(text))) = message else { break };
                    match serde_json::from_str::<ServerMessage>(text.as_str()) {
                        Ok(ServerMessage::Telemetry(t)) => {
                            last = t.loop_timing;
                            if !experiment && Instant::now() >= idle_end {
                                break;
                            }
                        }
                        Ok(ServerMessage::Event(Event::RunFinished { steps: s, .. })) => {
                            steps = s;
                            // The next telemetry carries the run's last figures.
                            idle_end = Instant::now();
                            if experiment { break; }
                        }
                        Ok(ServerMessage::Error { reason, .. }) => panic!("{reason}"),
                        _ => {}
                    }
                }
            }
            if Instant::now() > until {
                break;
            }
        }
        (last, steps)
    });
    server.block_on(bridge.shutdown());
    status
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let (viewers, seconds) = if full { (100, 10.0) } else { (5, 1.0) };
    let dir = tempfile::tempdir().unwrap();

    let f = fan_out(viewers, seconds, dir.path());
    println!(
        "fan-out: {viewers} viewers + 1 slow client, 50 Hz telemetry ({} bytes a message), \
         {seconds} s after a 2 s warm-up",
        f.bytes
    );
    println!(
        "  received {:.0} messages per viewer ({:.1} Hz); latency p50 {:.2} ms, p99 {:.2} ms, \
         max {:.2} ms",
        f.messages_per_viewer,
        f.messages_per_viewer / seconds,
        quantile(&f.latencies, 0.5),
        quantile(&f.latencies, 0.99),
        f.latencies.last().copied().unwrap_or(f64::NAN),
    );
    println!(
        "  slow client: read {} messages; telemetry dropped for slow clients: {}",
        f.slow_received, f.dropped
    );
    if let (Some(first), Some(last)) = (f.rss.iter().find(|(t, _)| *t >= 2.0), f.rss.last()) {
        let max = f.rss.iter().map(|r| r.1).max().unwrap_or(0);
        println!(
            "  resident memory: {} KiB at {:.1} s, {} KiB at {:.1} s, max {} KiB",
            first.1, first.0, last.1, last.0, max
        );
    }
    let l = f.loop_status;
    println!(
        "  control loop meanwhile (100 Hz idle): lateness p50 {:.0} µs, p99 {:.0} µs, max {:.0} \
         µs; {} misses in {} ticks",
        l.late_p50_us, l.late_p99_us, l.late_max_us, l.deadline_misses, l.ticks
    );

    for realtime in [None, Some(80)] {
        let scheduler = match realtime {
            None => "normal scheduler".to_owned(),
            Some(p) => format!("SCHED_FIFO {p}"),
        };
        let (idle, _) = control_loop(seconds, false, realtime, dir.path());
        println!(
            "control loop, 100 Hz idle for {seconds} s, {scheduler} (applied: {}): lateness p50 \
             {:.0} µs, p99 {:.0} µs, max {:.0} µs; work p99 {:.0} µs; {} misses in {} ticks",
            idle.realtime,
            idle.late_p50_us,
            idle.late_p99_us,
            idle.late_max_us,
            idle.busy_p99_us,
            idle.deadline_misses,
            idle.ticks
        );
        let (spiral, steps) =
            control_loop(if full { 7.0 } else { 1.0 }, true, realtime, dir.path());
        println!(
            "control loop, spiral with QPSO-MPC at 0.01 s ({steps} steps), {scheduler}: lateness \
             p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs; work p99 {:.0} µs; {} misses in {} ticks",
            spiral.late_p50_us,
            spiral.late_p99_us,
            spiral.late_max_us,
            spiral.busy_p99_us,
            spiral.deadline_misses,
            spiral.ticks
        );
    }
    if let Ok(load) = std::fs::read_to_string("/proc/loadavg") {
        println!("load average at the end: {}", load.trim());
    }
}
