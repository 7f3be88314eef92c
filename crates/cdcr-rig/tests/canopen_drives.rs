//! The CiA 402 driver against an independent CANopen stack: four drives made of python-canopen
//! `LocalNode`s (its SDO server, NMT slave, heartbeat producer and EMCY producer, over
//! python-can's socketcand interface) with a minimal CiA 402 state machine and profile position
//! mode written after python-canopen's `canopen/profiles/p402.py` (tests/canopen/drives.py),
//! on a `cdcr-socketcand` bus; the rig opened with `socketcand:HOST:PORT:can0,can0` as on the
//! robot. The project's own simulated drive shares the driver's reading of the standard; these
//! do not.
//!
//! - Enable walks every drive to OPERATION ENABLED (node 3 powers up in FAULT and is
//!   fault-reset), writes 0x1017, 0x6060 and the heartbeat consumer entry 0x1016.1 =
//!   `127 << 16 | 100`; the drives see the host heartbeat (0x77F, `[05]`) every 20 ms; node 4
//!   has no 0x606C, which the rig notes and reads around.
//! - Motion goes through the set-point handshake (bit 4 / bit 12) and the encoders follow
//!   (cables 1 and 3 opposite); e-stop is disable voltage, confirmed by every drive.
//! - An EMCY from one drive is a fault that quick-stops every drive; enable brings them back
//!   (fault reset; transition 16 from QUICK STOP ACTIVE).
//!
//! Python 3 with `venv` and `pip` must be there (CI has them): the test makes a virtual
//! environment in `target/canopen-venv` with the versions tests/canopen/requirements.txt pins,
//! once (again when that file changes), and fails, saying why, if it cannot.
//! `CDCR_CANOPEN_TRACE=1` shows every frame the Python drives received.
#![allow(clippy::print_stdout, clippy::unwrap_used)]

#[path = "../../../tests/support/python_venv.rs"]
mod python_venv;

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cdcr_core::kinematics::{JointState, cable_length_changes};
use cdcr_rig::rig::{FaultKind, Rig, RigEvent, RigSample, StopCause, StopReport};
use cdcr_rig::select::{RigConfig, ServoProtocol, open};
use cdcr_rig::servo::StopLevel;

mod common;

/// The Python side: the program and the pinned requirements.
const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/canopen");
/// The drives' node ids (the rig's default `servo_ids`).
const NODES: [u8; 4] = [1, 2, 3, 4];
/// The drive without velocity actual value 0x606C.
const WITHOUT_VELOCITY: u8 = 4;
/// The drive that powers up in FAULT (enable must fault-reset it).
const IN_FAULT: u8 = 3;
/// Control periods of motion.
const PERIODS: usize = 10;
const PERIOD: f64 = 0.05;

const OE: &str = "OPERATION ENABLED";
const SOD: &str = "SWITCH ON DISABLED";

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// Whether drives.py prints every frame it receives on its stderr (shown at the end), for
/// looking into a disagreement: `CDCR_CANOPEN_TRACE=1`.
fn trace() -> bool {
    std::env::var_os("CDCR_CANOPEN_TRACE").is_some_and(|v| !v.is_empty() && v != "0")
}

/// The virtual environment's python (tests/support/python_venv.rs), and what was done.
fn venv_python() -> (PathBuf, String) {
    python_venv::venv_python(
        env!("CARGO_TARGET_TMPDIR"),
        "canopen-venv",
        &Path::new(DIR).join("requirements.txt"),
        "import canopen, can; print(canopen.__version__, can.__version__)",
        "canopen, python-can",
    )
}

/// The Python drives: killed when dropped, whatever happened.
struct Python {
    child: Child,
    stdin: Option<ChildStdin>,
    rx: Receiver<String>,
    /// Every stdout line so far.
    lines: Vec<String>,
    stderr: Arc<Mutex<String>>,
}

impl Drop for Python {
    fn drop(&mut self) {
        drop(self.stdin.take());
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Python {
    fn start(python: &Path, host: &str, port: &str, start_in_fault: &[u8]) -> Self {
        let mut child = Command::new(python)
            .arg(Path::new(DIR).join("drives.py"))
            .args(["--host", host, "--port", port, "--channel", "can0"])
            .arg("--nodes")
            .arg(NODES.map(|n| n.to_string()).join(","))
            .args(["--without-velocity", &WITHOUT_VELOCITY.to_string()])
            .arg("--start-in-fault")
            .arg(
                start_in_fault
                    .iter()
                    .map(u8::to_string)
                    .collect::<Vec<_>>()
                    .join(","),
            )
            .args(trace().then_some("--trace"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", python.display()));
        let stdout = child.stdout.take().unwrap();
        let mut stderr_pipe = child.stderr.take().unwrap();
        let stdin = child.stdin.take();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(String::new()));
        let sink = Arc::clone(&stderr);
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = stderr_pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        Self {
            child,
            stdin,
            rx,
            lines: Vec::new(),
            stderr,
        }
    }

    fn take_lines(&mut self) {
        while let Ok(line) = self.rx.try_recv() {
            self.lines.push(line);
        }
    }

    fn send(&mut self, command: &str) {
        let stdin = self.stdin.as_mut().unwrap();
        writeln!(stdin, "{command}").unwrap();
        stdin.flush().unwrap();
    }

    fn stderr(&self) -> String {
        self.stderr
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The tail of what the program said, for failure messages.
    fn context(&mut self) -> String {
        self.take_lines();
        let tail = self.lines.len().saturating_sub(60);
        let exited = match self.child.try_wait() {
            Ok(Some(status)) => format!(" (it exited: {status})"),
            _ => String::new(),
        };
        format!(
            "--- drives.py stdout, last lines{exited}:\n{}\n--- drives.py stderr:\n{}",
            self.lines[tail..].join("\n"),
            self.stderr()
        )
    }

    fn with(&self, prefix: &str) -> Vec<&str> {
        self.lines
            .iter()
            .filter(|l| l.starts_with(prefix))
            .map(String::as_str)
            .collect()
    }

    /// Node `node`'s CiA 402 states, in order, with their wall-clock times.
    fn states(&self, node: u8) -> Vec<(f64, String)> {
        self.with(&format!("state {node} "))
            .iter()
            .map(|l| {
                let mut words = l.splitn(4, ' ').skip(2);
                let t = words.next().unwrap().parse().unwrap();
                (t, words.next().unwrap().to_owned())
            })
            .collect()
    }

    fn state(&self, node: u8) -> Option<String> {
        self.states(node).pop().map(|(_, s)| s)
    }

    /// The values node `node` accepted for `index`.`sub`, in order.
    fn writes(&self, node: u8, index: u16, sub: u8) -> Vec<u32> {
        self.with(&format!("write {node} 0x{index:04x} {sub} "))
            .iter()
            .map(|l| {
                let raw = l.split(' ').nth(4).unwrap();
                u32::from_str_radix(raw.trim_start_matches("0x"), 16).unwrap()
            })
            .collect()
    }

    /// The set-points node `node` took, counts.
    fn setpoints(&self, node: u8) -> Vec<i64> {
        self.with(&format!("setpoint {node} "))
            .iter()
            .map(|l| l.split(' ').nth(2).unwrap().parse().unwrap())
            .collect()
    }
}

/// The rig, the Python drives, the rig's events and the daemon (dropped in that order).
struct Bench {
    rig: Box<dyn Rig>,
    py: Python,
    events: Vec<RigEvent>,
    _daemon: common::Daemon,
}

/// The rig's configuration: CiA 402 on the default ids, the `ideal` preset (its estimator reads
/// the encoders alone: no IMU on the bus).
fn config() -> RigConfig {
    RigConfig {
        servo: ServoProtocol::Cia402,
        plant: "ideal".into(),
        ..RigConfig::default()
    }
}

impl Bench {
    /// The daemon, the Python drives (those in `start_in_fault` powered up in FAULT) once ready,
    /// and the rig opened on them.
    fn start(python: &Path, start_in_fault: &[u8]) -> Self {
        let (daemon, addr) = common::start(&["--bus", "can0"]);
        let (host, port) = addr.rsplit_once(':').unwrap();
        let mut py = Python::start(python, host, port, start_in_fault);
        let deadline = Instant::now() + Duration::from_secs(60);
        while !py.lines.iter().any(|l| l == "ready") {
            if let Ok(line) = py.rx.recv_timeout(Duration::from_millis(100)) {
                py.lines.push(line);
            }
            if Instant::now() >= deadline || py.child.try_wait().unwrap().is_some() {
                let context = py.context();
                panic!("drives.py did not get ready within 60 s\n{context}");
            }
        }
        for n in NODES {
            let want = if start_in_fault.contains(&n) {
                "FAULT"
            } else {
                SOD
            };
            assert_eq!(py.state(n).as_deref(), Some(want), "node {n} at power-up");
        }
        let rig = open(&format!("socketcand:{addr}:can0,can0"), &config())
            .unwrap_or_else(|e| panic!("opening the rig: {e}\n{}", py.context()));
        Self {
            rig,
            py,
            events: Vec::new(),
            _daemon: daemon,
        }
    }

    /// Enables the rig, failing with the drives' story; returns the time it took, ms.
    fn enable(&mut self) -> f64 {
        // As the rig's own: what happened before an enable is over with it.
        self.events.clear();
        let t = Instant::now();
        let enabled = self.rig.enable();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if let Err(e) = enabled {
            self.fail(&format!("rig.enable() failed after {ms:.0} ms: {e}"));
        }
        self.wait_until(
            "every Python drive reporting OPERATION ENABLED",
            Duration::from_secs(2),
            |b| {
                NODES
                    .iter()
                    .all(|&n| b.py.state(n).as_deref() == Some(OE))
                    .then_some(())
            },
        );
        ms
    }

    /// The first stop report among the events from `from` on.
    fn stopped(&mut self, from: usize) -> StopReport {
        self.wait_until("a RigEvent::Stopped", Duration::from_secs(3), |b| {
            b.events[from.min(b.events.len())..]
                .iter()
                .find_map(|e| match e {
                    RigEvent::Stopped(r) => Some(r.clone()),
                    RigEvent::Fault(_) => None,
                })
        })
    }

    /// Services the rig (host heartbeat, replies) and takes in the drives' lines.
    fn pump(&mut self) {
        self.rig.service().unwrap();
        while let Some(e) = self.rig.poll_event() {
            self.events.push(e);
        }
        self.py.take_lines();
    }

    fn service_for(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.pump();
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Services the rig until `f` gives something, failing with `what` after `timeout`.
    fn wait_until<T>(
        &mut self,
        what: &str,
        timeout: Duration,
        mut f: impl FnMut(&Bench) -> Option<T>,
    ) -> T {
        let end = Instant::now() + timeout;
        loop {
            self.pump();
            if let Some(t) = f(self) {
                return t;
            }
            if Instant::now() >= end {
                let context = self.py.context();
                panic!(
                    "{what}: not within {timeout:?}\nrig events: {:?}\n{context}",
                    self.events
                );
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Samples until `ok` holds: a read still running when a call's I/O budget ran out (a
    /// loaded machine) is taken in by a later call, so one sample may show older readings.
    fn sample_until(&mut self, what: &str, mut ok: impl FnMut(&RigSample) -> bool) -> RigSample {
        let end = Instant::now() + Duration::from_secs(2);
        loop {
            let sample = match self.rig.sample() {
                Ok(s) => s,
                Err(e) => self.fail(&format!("rig.sample(): {e}")),
            };
            self.pump();
            if ok(&sample) {
                return sample;
            }
            if Instant::now() >= end {
                self.fail(&format!("{what}: not within 2 s; last sample {sample:?}"));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn fail(&mut self, what: &str) -> ! {
        let context = self.py.context();
        panic!("{what}\nrig events: {:?}\n{context}", self.events)
    }
}

/// One test at a time: both run the rig in real time against Python on a small machine.
fn serial() -> MutexGuard<'static, ()> {
    static SERIAL: Mutex<()> = Mutex::new(());
    SERIAL.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The aborts of the driver's probe of torque actual 0x6077 (the python drives have none, so
/// the driver reads 0x6078): how many, and the other aborts.
fn torque_probes(aborts: Vec<&str>) -> (usize, Vec<&str>) {
    let (torque, others): (Vec<&str>, Vec<&str>) = aborts
        .into_iter()
        .partition(|a| a.contains(" 0x6077 0 0x06020000"));
    (torque.len(), others)
}

#[test]
fn the_cia402_driver_runs_drives_made_with_python_canopen() {
    let _serial = serial();
    let test_start = Instant::now();
    let (python, venv) = venv_python();
    let venv_s = test_start.elapsed().as_secs_f64();
    println!("venv: {venv}");

    let config = config();
    let mut b = Bench::start(&python, &[IN_FAULT]);

    // ---- enable: every drive through the state machine to OPERATION ENABLED.
    let enable_ms = b.enable();
    for n in NODES {
        let states: Vec<String> = b.py.states(n).into_iter().map(|(_, s)| s).collect();
        let walk: &[&str] = if n == IN_FAULT {
            &["FAULT REACTION ACTIVE", "FAULT", SOD]
        } else {
            &[SOD]
        };
        let expected: Vec<&str> = walk
            .iter()
            .copied()
            .chain(["READY TO SWITCH ON", "SWITCHED ON", OE])
            .collect();
        assert_eq!(states, expected, "node {n}'s CiA 402 states");
        assert!(
            b.py.with(&format!("nmt {n} "))
                .contains(&format!("nmt {n} OPERATIONAL").as_str()),
            "node {n} was started (NMT OPERATIONAL): {:?}",
            b.py.with(&format!("nmt {n} "))
        );
        assert_eq!(
            b.py.writes(n, 0x1017, 0),
            vec![u32::from(config.cia402.heartbeat_producer_ms)],
            "node {n}: heartbeat producer time 0x1017"
        );
        assert_eq!(
            b.py.writes(n, 0x6060, 0),
            vec![1],
            "node {n}: modes of operation 0x6060 = profile position"
        );
        // The heartbeat consumer entry on the host's heartbeat, cleared first.
        let entry = (u32::from(config.cia402.host_node_id) << 16)
            | u32::from(config.cia402.consumer_time_ms);
        assert_eq!(entry, 0x007F_0064);
        assert_eq!(
            b.py.writes(n, 0x1016, 1),
            vec![0, entry],
            "node {n}: heartbeat consumer 0x1016 sub 1 (0, then host 127 << 16 | 100 ms)"
        );
    }
    assert!(
        b.py.with(&format!("fault-reset {IN_FAULT}")).len() == 1
            && b.py.writes(IN_FAULT, 0x6040, 0).contains(&0x0080),
        "node {IN_FAULT} was fault-reset (controlword bit 7 rising edge): {:?}",
        b.py.writes(IN_FAULT, 0x6040, 0)
    );

    // ---- notes: node 4 has no 0x606C, and says so.
    let notes = b.rig.notes();
    assert!(
        notes
            .iter()
            .any(|n| n.contains(&format!("node {WITHOUT_VELOCITY}")) && n.contains("0x606C")),
        "rig.notes() mention node {WITHOUT_VELOCITY}'s missing 0x606C: {notes:#?}"
    );
    assert!(
        !notes
            .iter()
            .any(|n| n.contains("0x606C") && !n.contains(&format!("node {WITHOUT_VELOCITY}"))),
        "only node {WITHOUT_VELOCITY} lacks 0x606C: {notes:#?}"
    );

    // ---- the host's heartbeat, as the drives see it.
    b.py.send("count-heartbeats 1.0");
    let heartbeats = b.wait_until(
        "the drives' count of the host heartbeat",
        Duration::from_secs(5),
        |b| b.py.with("heartbeats ").last().map(|l| (*l).to_owned()),
    );
    let words: Vec<&str> = heartbeats.split(' ').collect();
    let (hb_count, hb_mean, hb_min, hb_max, hb_bad): (u32, f64, f64, f64, u32) = (
        words[2].parse().unwrap(),
        words[3].parse().unwrap(),
        words[4].parse().unwrap(),
        words[5].parse().unwrap(),
        words[6].parse().unwrap(),
    );
    assert_eq!(
        words[1], "127",
        "the drives watch node 127's heartbeat: {heartbeats}"
    );
    assert_eq!(
        hb_bad, 0,
        "host heartbeats 0x77F with data [0x05]: {heartbeats}"
    );
    // The host beats whenever the rig is called (here every millisecond or so), keeping its
    // phase; a test thread descheduled on a loaded machine loses a beat now and then.
    assert!(
        (33..=60).contains(&hb_count) && (17.0..=30.0).contains(&hb_mean),
        "about one host heartbeat every 20 ms over 1 s: {heartbeats}"
    );

    // ---- motion: targets through the set-point handshake, encoders following.
    let before: Vec<usize> = NODES.iter().map(|&n| b.py.setpoints(n).len()).collect();
    for k in 0..PERIODS {
        if let Err(e) = b.rig.apply([0.5, 0.0], PERIOD) {
            b.fail(&format!("rig.apply() in period {k}: {e}"));
        }
        b.service_for(Duration::from_secs_f64(PERIOD));
    }
    let sample = b.sample_until("every cable at its target, every drive enabled", |s| {
        (0..4).all(|i| (s.cables[i] - s.cable_targets[i]).abs() < 1e-3)
            && s.servos.iter().all(|r| r.enabled)
    });
    b.wait_until(
        "a set-point per period on every drive",
        Duration::from_secs(2),
        |b| {
            NODES
                .iter()
                .zip(&before)
                .all(|(&n, &k)| b.py.setpoints(n).len() >= k + PERIODS)
                .then_some(())
        },
    );
    let theta = sample.estimate[3];
    let expected = cable_length_changes(&b.rig.geometry(), JointState::new(theta, 0.0));
    println!(
        "after {PERIODS} periods of [0.5, 0.0]: theta {theta:.4} rad, alpha {:.4}; cables {:?} cm, \
         targets {:?} cm",
        sample.estimate[4], sample.cables, sample.cable_targets
    );
    assert!(
        (0.2..=0.3).contains(&theta),
        "bent by about 0.25 rad: {sample:?}"
    );
    assert!(
        sample.cables[0] * sample.cables[2] < 0.0
            && sample.cables[0].signum() == expected[0].signum()
            && sample.cables[2].signum() == expected[2].signum(),
        "cables 1 and 3 moved opposite ways, as eq 29 has it ({expected:?}): {:?}",
        sample.cables
    );
    for i in 0..4 {
        assert!(
            (sample.cables[i] - sample.cable_targets[i]).abs() < 1e-3,
            "cable {} followed its target: {:?} vs {:?}",
            i + 1,
            sample.cables,
            sample.cable_targets
        );
        let counts = (config.spools[i].turns(sample.cable_targets[i])
            * config.cia402.counts_per_turn)
            .round();
        #[allow(clippy::cast_possible_truncation)]
        let counts = counts as i64;
        let node = NODES[i];
        assert_eq!(
            b.py.setpoints(node).last().copied(),
            Some(counts),
            "node {node}'s last set-point 0x607A is cable {}'s target",
            i + 1
        );
        // Each set-point: bit 4 raised (0x3F: enable operation, change set immediately), then
        // lowered (0x2F) once acknowledged.
        let cw = b.py.writes(node, 0x6040, 0);
        let raised = cw.iter().filter(|&&w| w == 0x003F).count();
        assert_eq!(
            raised,
            b.py.setpoints(node).len(),
            "node {node}: one set-point per rising edge of bit 4: {cw:x?}"
        );
        assert!(
            cw.windows(2)
                .filter(|w| w[0] == 0x003F)
                .all(|w| w[1] == 0x002F),
            "node {node}: bit 4 lowered after each acknowledge: {cw:x?}"
        );
    }
    assert!(
        sample
            .servos
            .iter()
            .all(|r| r.enabled && r.speed.is_finite()),
        "every drive enabled and read: {:?}",
        sample.servos
    );
    assert!(
        sample.health.devices[..4].iter().all(|d| d.ok),
        "{:?}",
        sample.health
    );
    assert_eq!(
        sample.health.malformed_frames,
        0,
        "replies the driver could not take: {:?}",
        b.rig.sample().map(|s| s.health)
    );

    // ---- e-stop: disable voltage on every drive, confirmed.
    let estop_at = unix_now();
    let t = Instant::now();
    if let Err(e) = b.rig.estop() {
        b.fail(&format!("rig.estop(): {e}"));
    }
    let report = b.stopped(0);
    let stopped_ms = t.elapsed().as_secs_f64() * 1e3;
    b.wait_until(
        "every Python drive reporting SWITCH ON DISABLED",
        Duration::from_secs(2),
        |b| {
            NODES
                .iter()
                .all(|&n| b.py.state(n).as_deref() == Some(SOD))
                .then_some(())
        },
    );
    let last_sod = NODES
        .iter()
        .map(|&n| b.py.states(n).last().unwrap().0)
        .fold(f64::MIN, f64::max);
    let estop_ms = (last_sod - estop_at) * 1e3;
    assert_eq!(report.cause, StopCause::Estop, "{report:?}");
    for d in &report.drives {
        assert_eq!(
            (d.sent.as_slice(), d.confirmed),
            (&[StopLevel::Disable][..], Some(StopLevel::Disable)),
            "{} confirmed disable voltage, nothing stronger needed: {report:?}",
            d.device
        );
    }
    assert!(report.confirmed && report.done, "{report:?}");
    for n in NODES {
        assert_eq!(
            b.py.writes(n, 0x6040, 0).last(),
            Some(&0x0000),
            "node {n}: disable voltage 0x00 last"
        );
    }
    assert!(
        b.py.with("nmt ").iter().all(|l| !l.ends_with("STOPPED")),
        "no NMT stop was needed: {:?}",
        b.py.with("nmt ")
    );
    let after = b.sample_until("every drive read as disabled", |s| {
        s.servos.iter().all(|r| !r.enabled)
    });

    // ---- over the whole run: no fault, no abort but node 4's 0x606C, nothing unexpected.
    b.service_for(Duration::from_millis(100));
    let faults: Vec<&RigEvent> = b
        .events
        .iter()
        .filter(|e| matches!(e, RigEvent::Fault(_)))
        .collect();
    assert!(faults.is_empty(), "no fault over the run: {faults:#?}");
    let (torque, aborts) = torque_probes(b.py.with("sdo-abort "));
    assert_eq!(
        aborts,
        vec![format!("sdo-abort {WITHOUT_VELOCITY} 0x606c 0 0x06020000")],
        "python-canopen aborted only node {WITHOUT_VELOCITY}'s probe of 0x606C (object does not \
         exist)"
    );
    assert_eq!(
        torque, 4,
        "each drive's probe of 0x6077 at enable (absent: 0x6078 is read)"
    );
    let odd: Vec<&str> =
        b.py.lines
            .iter()
            .filter(|l| l.starts_with("error") || l.starts_with("setpoint-refused"))
            .map(String::as_str)
            .collect();
    assert!(odd.is_empty(), "drives.py saw: {odd:#?}");
    let consumer_timeouts = b.py.with("consumer-timeout ").len();
    let foreign = after.health.foreign_frames;
    let stderr = b.py.stderr();
    assert!(
        !stderr.contains("Traceback") && !stderr.contains("ERROR"),
        "drives.py stderr:\n{stderr}"
    );
    let confirmed: Vec<String> = report
        .drives
        .iter()
        .map(|d| format!("{:.1}", d.confirmed_after_ms.unwrap_or(f64::NAN)))
        .collect();

    b.py.send("quit");
    let quit = Instant::now();
    while b.py.child.try_wait().unwrap().is_none() && quit.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }

    println!(
        "enable: {enable_ms:.0} ms for four drives (node {IN_FAULT} fault-reset first); \
         {} SDO-driven state lines",
        b.py.with("state ").len()
    );
    println!(
        "host heartbeat seen by the drives: {hb_count} in 1 s, period mean {hb_mean:.2} ms \
         (min {hb_min:.2}, max {hb_max:.2}); consumer timeouts reported: {consumer_timeouts}"
    );
    println!(
        "set-points taken: {:?}",
        NODES.map(|n| b.py.setpoints(n).len())
    );
    println!(
        "e-stop: last drive SWITCH ON DISABLED {estop_ms:.1} ms after rig.estop(); confirmed \
         after {confirmed:?} ms; RigEvent::Stopped after {stopped_ms:.1} ms"
    );
    if trace() {
        println!("--- drives.py stderr (--trace):\n{stderr}");
    }
    println!(
        "foreign frames {foreign}; venv {venv_s:.1} s; whole test {:.1} s",
        test_start.elapsed().as_secs_f64()
    );
}

/// The drive that faults in the second test.
const FAULTING: u8 = 2;
/// Its emergency: continuous overcurrent (device output side).
const FAULT_CODE: u16 = 0x2310;

#[test]
fn an_emergency_from_a_python_drive_quick_stops_the_others_and_enable_resets_it() {
    let _serial = serial();
    let (python, venv) = venv_python();
    println!("venv: {venv}");
    let mut b = Bench::start(&python, &[]);
    b.enable();
    b.service_for(Duration::from_millis(100));
    assert!(b.events.is_empty(), "a quiet start: {:?}", b.events);

    // ---- python-canopen's EMCY producer: the rig sees the fault and quick-stops every drive.
    let t = Instant::now();
    b.py.send(&format!("fault {FAULTING} {FAULT_CODE:#06x}"));
    let fault = b.wait_until("a RigEvent::Fault", Duration::from_secs(2), |b| {
        b.events.iter().find_map(|e| match e {
            RigEvent::Fault(f) => Some(f.clone()),
            RigEvent::Stopped(_) => None,
        })
    });
    let fault_ms = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(
        (fault.device.as_str(), fault.kind),
        (
            format!("CiA 402 node {FAULTING}").as_str(),
            FaultKind::Emergency
        ),
        "{fault:?}"
    );
    assert!(
        fault.detail.contains(&format!("{FAULT_CODE:#06x}")),
        "the EMCY code reached the rig: {fault:?}"
    );
    let report = b.stopped(0);
    let quick_stopped: Vec<f64> = report
        .drives
        .iter()
        .map(|d| d.confirmed_after_ms.unwrap_or(f64::NAN))
        .collect();
    assert_eq!(report.cause, StopCause::Fault, "{report:?}");
    for d in &report.drives {
        assert_eq!(
            (d.sent.as_slice(), d.confirmed),
            (&[StopLevel::QuickStop][..], Some(StopLevel::QuickStop)),
            "{} confirmed the quick stop (the faulted one by being in FAULT): {report:?}",
            d.device
        );
    }
    b.wait_until(
        "the other drives in QUICK STOP ACTIVE",
        Duration::from_secs(2),
        |b| {
            NODES
                .iter()
                .all(|&n| {
                    let want = if n == FAULTING {
                        "FAULT"
                    } else {
                        "QUICK STOP ACTIVE"
                    };
                    b.py.state(n).as_deref() == Some(want)
                })
                .then_some(())
        },
    );
    for n in NODES {
        if n != FAULTING {
            assert_eq!(
                b.py.writes(n, 0x6040, 0).last(),
                Some(&0x0002),
                "node {n}: quick stop 0x02"
            );
        }
    }
    assert!(
        b.rig.apply([0.5, 0.0], PERIOD).is_err(),
        "no motion after a fault until enable"
    );

    // ---- enable again: the faulted drive fault-reset, the others back from QUICK STOP ACTIVE
    // (transition 16).
    let marks: Vec<usize> = NODES.iter().map(|&n| b.py.states(n).len()).collect();
    let enable_ms = b.enable();
    for (i, &n) in NODES.iter().enumerate() {
        let states: Vec<String> = b.py.states(n)[marks[i]..]
            .iter()
            .map(|(_, s)| s.clone())
            .collect();
        let expected: &[&str] = if n == FAULTING {
            &[SOD, "READY TO SWITCH ON", "SWITCHED ON", OE]
        } else {
            &[OE]
        };
        assert_eq!(states, expected, "node {n}'s way back to OPERATION ENABLED");
    }
    assert_eq!(
        b.py.with(&format!("fault-reset {FAULTING}")).len(),
        1,
        "node {FAULTING} fault-reset once"
    );
    b.service_for(Duration::from_millis(100));
    b.sample_until("every drive enabled, the alarm cleared", |s| {
        s.servos.iter().all(|r| r.enabled && r.alarms == 0)
    });
    assert!(
        b.events.is_empty(),
        "no fault after the re-enable (python-canopen's EMCY reset is no fault): {:?}",
        b.events
    );

    let t = Instant::now();
    b.rig.estop().unwrap();
    let report = b.stopped(0);
    let estop_ms = t.elapsed().as_secs_f64() * 1e3;
    assert!(
        report.cause == StopCause::Estop
            && report
                .drives
                .iter()
                .all(|d| d.confirmed == Some(StopLevel::Disable)),
        "{report:?}"
    );
    let (torque, aborts) = torque_probes(b.py.with("sdo-abort "));
    assert_eq!(
        aborts,
        vec![format!("sdo-abort {WITHOUT_VELOCITY} 0x606c 0 0x06020000"); 2],
        "python-canopen aborted only node {WITHOUT_VELOCITY}'s probes of 0x606C, one per enable"
    );
    assert_eq!(torque, 8, "each drive's probe of 0x6077, one per enable");
    b.py.send("quit");
    println!(
        "EMCY {FAULT_CODE:#06x} from node {FAULTING}: RigEvent::Fault {fault_ms:.1} ms after the \
         command, every drive quick-stopped (confirmed after {quick_stopped:.1?} ms); re-enable \
         {enable_ms:.0} ms; e-stop {estop_ms:.1} ms"
    );
}
