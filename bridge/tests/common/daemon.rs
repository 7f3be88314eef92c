//! A simulated rig in another process: `cdcr-socketcand --sim --report`, with its fault
//! commands on stdin and its device state reports on stdout; a bus sniffer and a flooder,
//! each a socketcand client of their own.

#![allow(dead_code, clippy::unwrap_used, clippy::print_stderr)]

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cdcr_rig::CanFrame;
use cdcr_rig::bus::CanBus;
use cdcr_rig::bus::socketcand::SocketcandClient;

/// Unix time now, s.
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The `cdcr-socketcand` binary beside the bridge's (built if this test run did not build it).
pub fn daemon_binary() -> PathBuf {
    let bridge = Path::new(env!("CARGO_BIN_EXE_cdcr-bridge"));
    let path = bridge.with_file_name(format!("cdcr-socketcand{}", std::env::consts::EXE_SUFFIX));
    if !path.exists() {
        let release = bridge.components().any(|c| c.as_os_str() == "release");
        let mut build = Command::new(env!("CARGO"));
        build.args(["build", "-p", "cdcr-rig", "--bin", "cdcr-socketcand"]);
        if release {
            build.arg("--release");
        }
        let status = build.status().expect("cargo runs");
        assert!(status.success(), "cdcr-socketcand does not build");
    }
    path
}

/// One line the daemon printed, with when it arrived.
#[derive(Clone, Debug)]
pub struct Line {
    /// When this process read it.
    pub at: Instant,
    /// The same, Unix time, s.
    pub unix: f64,
    /// The line.
    pub text: String,
}

/// A servo's state change as the daemon reported it.
#[derive(Clone, Debug, PartialEq)]
pub struct StateChange {
    /// The servo, 1–4.
    pub servo: usize,
    /// Following targets, powered.
    pub enabled: bool,
    /// When the daemon saw it, Unix time, s.
    pub unix: f64,
    /// The state's name.
    pub state: String,
}

/// The daemon, killed when dropped.
pub struct Daemon {
    child: Child,
    stdin: Option<ChildStdin>,
    /// `HOST:PORT`.
    pub addr: String,
    lines: Arc<Mutex<Vec<Line>>>,
}

impl Daemon {
    /// Starts `cdcr-socketcand --sim --report --listen 127.0.0.1:0` with `args`.
    pub fn start(args: &[&str]) -> Self {
        let mut child = Command::new(daemon_binary())
            .args(["--listen", "127.0.0.1:0", "--sim", "--report"])
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("cdcr-socketcand starts");
        let stdin = child.stdin.take();
        let stdout = child.stdout.take().expect("piped stdout");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let (first_tx, first_rx) = std::sync::mpsc::channel();
        let sink = Arc::clone(&lines);
        std::thread::spawn(move || {
            let mut first = Some(first_tx);
            for line in BufReader::new(stdout).lines() {
                let Ok(text) = line else { break };
                if let Some(tx) = first.take() {
                    let _ = tx.send(text.clone());
                }
                sink.lock().unwrap().push(Line {
                    at: Instant::now(),
                    unix: unix_now(),
                    text,
                });
            }
        });
        let first = first_rx
            .recv_timeout(Duration::from_secs(10))
            .expect("the daemon's first line");
        let addr = first
            .strip_prefix("listening ")
            .unwrap_or_else(|| panic!("unexpected first line {first:?}"))
            .to_owned();
        Self {
            child,
            stdin,
            addr,
            lines,
        }
    }

    /// Sends a fault command and waits for its `ok` (at most 2 s); returns the Unix time it
    /// was written.
    pub fn command(&mut self, command: &str) -> f64 {
        let sent = Instant::now();
        let at = unix_now();
        let stdin = self.stdin.as_mut().expect("stdin");
        writeln!(stdin, "{command}").unwrap();
        stdin.flush().unwrap();
        let ok = format!("ok {command}");
        let until = sent + Duration::from_secs(2);
        while Instant::now() < until {
            if self
                .lines_since(sent)
                .iter()
                .any(|l| l.text == ok || l.text.starts_with(&format!("error {command}")))
            {
                let refused = self
                    .lines_since(sent)
                    .into_iter()
                    .find(|l| l.text.starts_with("error "));
                assert!(refused.is_none(), "refused: {refused:?}");
                return at;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        panic!("no answer to {command:?}");
    }

    /// The lines read since `since`.
    pub fn lines_since(&self, since: Instant) -> Vec<Line> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter(|l| l.at >= since)
            .cloned()
            .collect()
    }

    /// Every state change reported, in order.
    pub fn states(&self) -> Vec<StateChange> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter_map(|l| {
                let mut words = l.text.splitn(6, ' ');
                if words.next()? != "state" || words.next()? != "servo" {
                    return None;
                }
                let servo = words.next()?.parse().ok()?;
                let enabled = words.next()? == "1";
                let unix = words.next()?.parse::<f64>().ok()? / 1e6;
                let state = words.next().unwrap_or_default().to_owned();
                Some(StateChange {
                    servo,
                    enabled,
                    unix,
                    state,
                })
            })
            .collect()
    }

    /// Whether every servo reported itself enabled (after the bridge's enable).
    pub fn all_enabled(&self) -> bool {
        let states = self.states();
        (1..=4).all(|n| {
            states
                .iter()
                .rev()
                .find(|s| s.servo == n)
                .is_some_and(|s| s.enabled)
        })
    }

    /// For each servo, the first time after `after` (Unix s) it reported leaving its enabled
    /// state.
    pub fn disabled_after(&self, after: f64) -> [Option<f64>; 4] {
        let states = self.states();
        core::array::from_fn(|i| {
            states
                .iter()
                .find(|s| s.servo == i + 1 && !s.enabled && s.unix >= after)
                .map(|s| s.unix)
        })
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The `cdcr-bridge` binary, run with a run log and no page in `dir` and `args`, the
/// operator token [`crate::common::TOKEN`]; killed when dropped.
pub struct BridgeProcess {
    /// The process.
    pub child: Child,
    /// `HOST:PORT` it serves on.
    pub addr: String,
}

impl BridgeProcess {
    /// Starts it and reads its address off its first line.
    pub fn start(dir: &Path, args: &[std::ffi::OsString]) -> Self {
        Self::start_limited(dir, args, None)
    }

    /// Starts it under an open-file limit (`ulimit -n`), if given.
    pub fn start_limited(dir: &Path, args: &[std::ffi::OsString], open_files: Option<u32>) -> Self {
        let mut command = match open_files {
            Some(limit) => {
                let mut c = Command::new("bash");
                c.arg("-c")
                    .arg(format!(r#"ulimit -n {limit} && exec "$0" "$@""#))
                    .arg(env!("CARGO_BIN_EXE_cdcr-bridge"));
                c
            }
            None => Command::new(env!("CARGO_BIN_EXE_cdcr-bridge")),
        };
        let mut child = command
            .args(["--bind", "127.0.0.1:0", "--web-dir"])
            .arg(dir.join("no-page"))
            .arg("--db")
            .arg(dir.join("runs.sqlite"))
            .args(args)
            .env("CDCR_BRIDGE_TOKEN", super::TOKEN)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        // Keep reading, so the bridge's later lines never block it.
        std::thread::spawn(move || for _ in stdout.lines() {});
        let addr = line
            .split("http://")
            .nth(1)
            .and_then(|rest| rest.split('/').next())
            .unwrap_or_else(|| panic!("no address in {line:?}"))
            .to_owned();
        Self { child, addr }
    }

    /// Sends `signal` (`KILL`, `STOP`, `INT`, `TERM`, …) with `kill`.
    pub fn signal(&self, signal: &str) {
        let status = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(self.child.id().to_string())
            .status()
            .unwrap();
        assert!(status.success(), "kill -{signal}");
    }

    /// Waits for the process to end, at most `limit`: how long it took, and how it ended.
    pub fn wait_exit(&mut self, limit: Duration) -> Option<(Duration, std::process::ExitStatus)> {
        let started = Instant::now();
        while started.elapsed() < limit {
            if let Some(status) = self.child.try_wait().unwrap() {
                return Some((started.elapsed(), status));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg("-CONT")
            .arg(self.child.id().to_string())
            .status();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A client on one of the daemon's buses that records every frame with its arrival time.
pub struct Sniffer {
    frames: Arc<Mutex<Vec<(Instant, CanFrame)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Sniffer {
    /// Listens on `bus` of the daemon at `addr`.
    pub fn start(addr: &str, bus: &str) -> Self {
        let mut client =
            SocketcandClient::connect(addr, bus, Duration::from_secs(5)).expect("sniffer");
        let frames = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (sink, flag) = (Arc::clone(&frames), Arc::clone(&stop));
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Acquire) {
                match client.recv_timeout(Duration::from_millis(20)) {
                    Ok(Some(frame)) => sink.lock().unwrap().push((Instant::now(), frame)),
                    Ok(None) => {}
                    Err(_) => break,
                }
            }
        });
        Self {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    /// The frames received since `since`.
    pub fn since(&self, since: Instant) -> Vec<(Instant, CanFrame)> {
        self.frames
            .lock()
            .unwrap()
            .iter()
            .filter(|(at, _)| *at >= since)
            .copied()
            .collect()
    }
}

impl Drop for Sniffer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A client that floods a bus with frames nobody owns until dropped.
pub struct Flooder {
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl Flooder {
    /// `rate` frames a second of id `id` on `bus`.
    pub fn start(addr: &str, bus: &str, id: u32, rate: u32) -> Self {
        let mut client =
            SocketcandClient::connect(addr, bus, Duration::from_secs(5)).expect("flooder");
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let (flag, count) = (Arc::clone(&stop), Arc::clone(&sent));
        let thread = std::thread::spawn(move || {
            let start = Instant::now();
            let mut n: u64 = 0;
            while !flag.load(Ordering::Acquire) {
                let due = (start.elapsed().as_secs_f64() * f64::from(rate)) as u64;
                while n < due {
                    let frame = CanFrame::new(id, &n.to_le_bytes()).unwrap();
                    if client.send(&frame).is_err() {
                        return;
                    }
                    n += 1;
                    count.store(n, Ordering::Release);
                }
                // Read what the bus sends back, so this client's queue does not fill.
                while let Ok(Some(_)) = client.try_recv() {}
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Self {
            stop,
            sent,
            thread: Some(thread),
        }
    }

    /// Frames sent so far.
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::Acquire)
    }
}

impl Drop for Flooder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
