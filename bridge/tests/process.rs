//! The bridge as a process over a simulated rig in another process (`cdcr-socketcand --sim`):
//! the drives' heartbeat consumer stops them by themselves when the bridge dies (`kill -9`) or
//! freezes (`SIGSTOP`: its sockets stay open, its frames stop), within their consumer time and
//! not before; SIGINT and SIGTERM stop the rig and end the bridge within a second whatever it
//! is doing.

#![allow(clippy::unwrap_used, clippy::print_stderr)]

mod common;

use std::time::{Duration, Instant};

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use common::Client;
use common::daemon::{BridgeProcess, Daemon, Sniffer};
use serde_json::json;

/// One test at a time: each runs a rig and a bridge, and measures times.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The drives' consumer time for the host heartbeat (the default), ms.
const CONSUMER_MS: f64 = 100.0;
/// The host heartbeat's node (the default): frames on 0x77F.
const HOST_HEARTBEAT: u32 = 0x77F;

/// The bridge binary on the daemon's rig, once it has enabled it.
struct RigBridge {
    process: BridgeProcess,
    _dir: tempfile::TempDir,
}

impl RigBridge {
    fn start(daemon: &Daemon, servo: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let rig_config = dir.path().join("rig.json");
        // The simulated drives start where the stored zeros say: absolute encoders.
        std::fs::write(
            &rig_config,
            json!({ "servo": servo, "absolute_encoders": true }).to_string(),
        )
        .unwrap();
        let process = BridgeProcess::start(
            dir.path(),
            &[
                "--rig".into(),
                format!("socketcand:{}:can0,can1", daemon.addr).into(),
                "--rig-config".into(),
                rig_config.into(),
            ],
        );
        let until = Instant::now() + Duration::from_secs(10);
        while !daemon.all_enabled() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(daemon.all_enabled(), "the bridge did not enable the rig");
        Self { process, _dir: dir }
    }
}

impl std::ops::Deref for RigBridge {
    type Target = BridgeProcess;
    fn deref(&self) -> &BridgeProcess {
        &self.process
    }
}

impl std::ops::DerefMut for RigBridge {
    fn deref_mut(&mut self) -> &mut BridgeProcess {
        &mut self.process
    }
}

/// The EMCY 0x8130 (heartbeat error) frames of the four drives since `since`: arrival times.
fn heartbeat_errors(sniffer: &Sniffer, since: Instant) -> [Option<Instant>; 4] {
    let frames = sniffer.since(since);
    core::array::from_fn(|i| {
        let id = 0x081 + u32::try_from(i).unwrap();
        frames
            .iter()
            .find(|(_, f)| f.id() == id && f.data().len() == 8 && f.data()[..2] == [0x30, 0x81])
            .map(|(at, _)| *at)
    })
}

/// The bridge stops sending (killed or frozen by `signal`); the drives stop by themselves.
fn drives_stop_by_themselves(signal: &str) {
    let _serial = serial();
    let daemon = Daemon::start(&["--servo", "cia402", "--plant", "lab", "--seed", "2"]);
    let sniffer = Sniffer::start(&daemon.addr, "can0");
    let bridge = RigBridge::start(&daemon, "cia402");
    // Alive for two seconds: the drives watch the heartbeat and stay enabled.
    let watched = Instant::now();
    std::thread::sleep(Duration::from_secs(2));
    let early = heartbeat_errors(&sniffer, watched);
    assert!(
        early.iter().all(Option::is_none),
        "a drive gave up on a live bridge: {early:?}"
    );
    assert!(daemon.all_enabled(), "a drive left its enabled state");
    let beats = sniffer
        .since(watched)
        .iter()
        .filter(|(_, f)| f.id() == HOST_HEARTBEAT)
        .count();
    assert!(beats >= 80, "{beats} host heartbeats in 2 s");
    bridge.signal(signal);
    let signalled = Instant::now();
    std::thread::sleep(Duration::from_millis(600));
    let frames = sniffer.since(watched);
    let last_beat = frames
        .iter()
        .rev()
        .find(|(_, f)| f.id() == HOST_HEARTBEAT)
        .map(|(at, _)| *at)
        .expect("host heartbeats");
    let errors = heartbeat_errors(&sniffer, signalled);
    let mut after = Vec::new();
    for (i, at) in errors.iter().enumerate() {
        let at = at.unwrap_or_else(|| panic!("drive {} did not stop by itself", i + 1));
        after.push((at - last_beat).as_secs_f64() * 1e3);
    }
    let losses: Vec<String> = daemon
        .lines_since(signalled)
        .into_iter()
        .filter(|l| l.text.starts_with("consumer-timeout"))
        .map(|l| l.text)
        .collect();
    eprintln!(
        "{signal}: the drives raised EMCY 0x8130 {after:.1?} ms after the last host heartbeat \
         (consumer time {CONSUMER_MS} ms; {beats} heartbeats in the 2 s before); the drives' own \
         record: {losses:?}"
    );
    for ms in &after {
        assert!(
            (CONSUMER_MS - 10.0..=CONSUMER_MS + 40.0).contains(ms),
            "stopped {ms:.1} ms after the last heartbeat"
        );
    }
    std::thread::sleep(Duration::from_millis(50));
    let states = daemon.states();
    for n in 1..=4 {
        let last = states.iter().rev().find(|s| s.servo == n).unwrap();
        assert!(!last.enabled, "drive {n} still {}", last.state);
        assert!(last.state.contains("FAULT"), "drive {n}: {}", last.state);
    }
    drop(bridge);
}

#[test]
fn the_drives_stop_by_themselves_when_the_bridge_is_killed() {
    drives_stop_by_themselves("KILL");
}

#[test]
fn the_drives_stop_by_themselves_when_the_bridge_freezes() {
    drives_stop_by_themselves("STOP");
}

#[derive(Clone, Copy, Debug)]
enum State {
    Idle,
    Jog,
    Run,
    /// A drive silent: the rig faulted and latched.
    Faulted,
    /// A heavy controller being measured for admission.
    Admitting,
}

fn circle(controller: ControllerSpec) -> ExperimentConfig {
    let mut config = ExperimentConfig::paper(Task::Circle, controller, PlantConfig::lab(), 1);
    config.period = 0.02;
    config.duration = 20.0;
    config
}

/// SIGINT or SIGTERM in `state`: the bridge stops the rig and ends within a second.
async fn signal_in(signal: &str, state: State) {
    let mut daemon = Daemon::start(&["--servo", "cia402", "--plant", "lab", "--seed", "5"]);
    let mut bridge = RigBridge::start(&daemon, "cia402");
    let mut operator = Client::connect(&format!("ws://{}/ws", bridge.addr)).await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    let mut silent = None;
    match state {
        State::Idle => {}
        State::Jog => {
            operator
                .expect_ack(json!({"type": "jog", "theta": 1.0, "alpha": 0.5}))
                .await;
        }
        State::Run => {
            operator
                .expect_ack(json!({
                    "type": "start_experiment",
                    "config": circle(ControllerSpec::from_name("qpso-mpc").unwrap())
                }))
                .await;
        }
        State::Faulted => {
            daemon.command("silence servo 4");
            silent = Some(4);
            tokio::time::sleep(Duration::from_millis(400)).await;
        }
        State::Admitting => {
            let mut heavy = ControllerSpec::from_name("qpso-nmpc").unwrap();
            if let ControllerSpec::Nonlinear(c) = &mut heavy {
                c.qpso.swarm.particles = 1000;
                c.qpso.swarm.iterations = 1000;
            }
            operator.send_raw(
                json!({"type": "start_experiment", "id": 99, "config": circle(heavy)}).to_string(),
            );
        }
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let sent = common::daemon::unix_now();
    bridge.signal(signal);
    let (took, status) = bridge
        .wait_exit(Duration::from_secs(3))
        .unwrap_or_else(|| panic!("{signal} in {state:?}: still running after 3 s"));
    std::thread::sleep(Duration::from_millis(50));
    let disabled = daemon.disabled_after(sent);
    eprintln!(
        "{signal} in {state:?}: exited ({status}) after {:.0} ms; drives left enabled at {:?}",
        took.as_secs_f64() * 1e3,
        disabled
            .iter()
            .map(|d| d.map(|t| format!("{:+.0} ms", (t - sent) * 1e3)))
            .collect::<Vec<_>>()
    );
    assert!(
        took <= Duration::from_secs(1),
        "{signal} in {state:?}: took {took:?}"
    );
    assert!(status.success(), "{signal} in {state:?}: {status}");
    let states = daemon.states();
    for n in 1..=4 {
        if Some(n) == silent {
            continue;
        }
        let last = states.iter().rev().find(|s| s.servo == n).unwrap();
        assert!(
            !last.enabled,
            "{signal} in {state:?}: drive {n} still {}",
            last.state
        );
    }
}

#[test]
fn sigint_and_sigterm_stop_the_rig_and_exit_within_a_second_in_any_state() {
    let _serial = serial();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    for (signal, state) in [
        ("INT", State::Idle),
        ("TERM", State::Jog),
        ("INT", State::Run),
        ("TERM", State::Faulted),
        ("INT", State::Admitting),
        ("TERM", State::Run),
    ] {
        runtime.block_on(signal_in(signal, state));
    }
}
