//! The fault-injection suite: a bridge (in this process) drives simulated CiA 402 drives or
//! SCA actuators and an MTi that `cdcr-socketcand --sim` serves from another process over
//! socketcand, as a real bus would carry them. The daemon takes fault commands on stdin
//! (silence, slow, fault a device) and reports every servo state change with its time.
//!
//! Each scenario prints its figures. In each:
//! - the fault is detected within its documented bound (`docs/rig.md`, "Faults"): a silent
//!   drive by its heartbeat (CiA 402: 100 ms + 30 ms over socketcand) or two missed replies
//!   (SCA: 2 × 50 ms and a period), a silent IMU by its silence limit (100 ms + 30 ms), an
//!   emergency at once, an SCA alarm by the next alarm poll (100 ms), an overrun after three
//!   late ticks; asserted with a margin for a loaded machine (180 ms for the silences);
//! - every other drive receives a stop and leaves its enabled state within 100 ms of the
//!   detection;
//! - an operator e-stop sent during the fault is executed within one period + 50 ms;
//! - telemetry keeps arriving at 80 % of its rate or more;
//! - the run log records the fault.
//!
//! Scenarios run one after the other (the machine's two cores shared by the daemon, the
//! bridge and this process); a name on the command line runs only the scenarios containing it.
//! Also here, as the issue asks: the e-stop latency to the last of four drives, over 20 trials,
//! with well-behaved drives and with one that does not confirm.

#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr)]

mod common;

use std::fmt::Write as _;
use std::future::Future;
use std::pin::Pin;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use cdcr_bridge::lease::Token;
use cdcr_bridge::protocol::{Event, ServerMessage};
use cdcr_bridge::{Bridge, BridgeConfig};
use cdcr_core::experiment::{ControllerSpec, ExperimentConfig};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_rig::rig::FaultKind;
use cdcr_rig::select::{RigConfig, ServoProtocol, open};
use common::daemon::{Daemon, Flooder, Sniffer, unix_now};
use common::{Client, TOKEN};
use serde_json::json;

/// The idle period and the runs' period, s.
const PERIOD: f64 = 0.02;
/// Telemetry rate, Hz.
const TELEMETRY_HZ: f64 = 50.0;

type Outcome = Result<String, String>;

macro_rules! ensure {
    ($cond:expr, $($arg:tt)*) => {
        let holds: bool = $cond;
        if !holds {
            return Err(format!($($arg)*));
        }
    };
}

/// A bridge on a daemon's simulated rig, with an operator connected.
struct Setup {
    daemon: Daemon,
    bridge: Option<Bridge>,
    dir: tempfile::TempDir,
    operator: Client,
}

fn protocol_name(servo: ServoProtocol) -> &'static str {
    match servo {
        ServoProtocol::Sca => "sca",
        ServoProtocol::Cia402 => "cia402",
    }
}

async fn setup(servo: ServoProtocol, adjust: impl FnOnce(&mut BridgeConfig)) -> Setup {
    setup_with(servo, &[], |_| {}, adjust).await
}

async fn setup_with(
    servo: ServoProtocol,
    daemon_args: &[&str],
    rig: impl FnOnce(&mut RigConfig),
    adjust: impl FnOnce(&mut BridgeConfig),
) -> Setup {
    let mut args = vec![
        "--servo",
        protocol_name(servo),
        "--plant",
        "lab",
        "--seed",
        "3",
    ];
    args.extend_from_slice(daemon_args);
    let daemon = Daemon::start(&args);
    let mut rig_config = RigConfig {
        servo,
        // The simulated drives start where the stored zeros say (no power-up offsets).
        absolute_encoders: true,
        ..RigConfig::default()
    };
    rig(&mut rig_config);
    let rig = open(
        &format!("socketcand:{}:can0,can1", daemon.addr),
        &rig_config,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut config = BridgeConfig::new(Token::new(TOKEN).unwrap());
    config.bind = "127.0.0.1:0".parse().unwrap();
    config.db = dir.path().join("runs.sqlite");
    config.web_dir = None;
    config.telemetry_hz = TELEMETRY_HZ;
    config.control.idle_period = PERIOD;
    adjust(&mut config);
    let bridge = Bridge::start(config, rig).await.unwrap();
    let mut operator = Client::connect(&format!("ws://{}/ws", bridge.local_addr())).await;
    operator.hello().await;
    operator.acquire().await;
    operator.keep_alive(true);
    // The bridge has enabled the rig: every drive follows.
    let until = Instant::now() + Duration::from_secs(10);
    while !daemon.all_enabled() && Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(daemon.all_enabled(), "the rig did not come up");
    Setup {
        daemon,
        bridge: Some(bridge),
        dir,
        operator,
    }
}

impl Setup {
    async fn finish(mut self) {
        self.operator.close();
        if let Some(bridge) = self.bridge.take() {
            bridge.shutdown().await;
        }
    }

    /// Starts the lab circle at [`PERIOD`] with `controller`.
    async fn start_run(&mut self, controller: &str) -> i64 {
        let mut config = ExperimentConfig::paper(
            Task::Circle,
            ControllerSpec::from_name(controller).unwrap(),
            PlantConfig::lab(),
            3,
        );
        config.period = PERIOD;
        config.duration = 20.0;
        self.operator
            .expect_ack(json!({"type": "start_experiment", "config": config}))
            .await
            .unwrap()
    }

    /// The run log's events of `kind`.
    fn logged(&self, kind: &str) -> Vec<String> {
        // The writer commits every 200 ms.
        std::thread::sleep(Duration::from_millis(300));
        let conn = rusqlite::Connection::open(self.dir.path().join("runs.sqlite")).unwrap();
        let mut statement = conn
            .prepare("SELECT detail FROM events WHERE kind = ?1 ORDER BY id")
            .unwrap();
        statement
            .query_map([kind], |r| r.get(0))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap()
    }
}

/// What a scenario measured once the fault was injected.
struct Fault {
    device: Option<String>,
    kind: Option<FaultKind>,
    /// From the injection to the bridge's detection, ms.
    detection_ms: f64,
    detected_unix: f64,
}

/// Waits for the bridge's fault event (a device fault when `device`).
async fn fault_event(
    operator: &mut Client,
    injected_unix: f64,
    device: bool,
    within: Duration,
) -> Result<Fault, String> {
    operator
        .event(within, |e| match e {
            Event::Fault {
                device: d,
                kind,
                at_unix_s,
                ..
            } if d.is_some() || !device => Some(Fault {
                device: d.clone(),
                kind: *kind,
                detected_unix: at_unix_s.unwrap_or_else(unix_now),
                detection_ms: (at_unix_s.unwrap_or_else(unix_now) - injected_unix) * 1e3,
            }),
            _ => None,
        })
        .await
        .ok_or_else(|| format!("no fault event within {within:?}"))
}

/// The checks every scenario shares, after the fault: the other drives left their enabled
/// state, an e-stop executes, telemetry goes on, the run log has the fault.
async fn after_fault(
    s: &mut Setup,
    injected: f64,
    fault: &Fault,
    faulty: Option<usize>,
    period: f64,
    figures: &mut String,
) -> Result<(), String> {
    // The e-stop during the fault.
    let sent = Instant::now();
    let reply = s.operator.request(json!({"type": "estop"})).await;
    let estop_ms = sent.elapsed().as_secs_f64() * 1e3;
    ensure!(
        matches!(reply, ServerMessage::Ack { .. }),
        "the e-stop was refused: {reply:?}"
    );
    // Telemetry published in the second after the detection.
    let received = s.operator.drain_for(Duration::from_millis(1100)).await;
    let window = fault.detected_unix..fault.detected_unix + 1.0;
    let telemetry = received
        .iter()
        .filter(|(_, m)| {
            matches!(m, ServerMessage::Telemetry(t) if window.contains(&(t.sent_at_ms / 1e3)))
        })
        .count();
    let last = received.iter().rev().find_map(|(_, m)| match m {
        ServerMessage::Telemetry(t) => Some(t.clone()),
        _ => None,
    });
    // The drives that were not at fault.
    let stopped = s.daemon.disabled_after(injected);
    let mut worst = f64::NEG_INFINITY;
    for (i, at) in stopped.iter().enumerate() {
        if Some(i + 1) == faulty {
            continue;
        }
        let Some(at) = at else {
            return Err(format!("servo {} never left its enabled state", i + 1));
        };
        worst = worst.max((at - fault.detected_unix) * 1e3);
    }
    let logged = s.logged("fault");
    let _ = write!(
        figures,
        "detected after {:.1} ms ({:?} {:?}); the other drives left their enabled state \
         {:.1} ms after the detection at the latest; e-stop executed in {:.1} ms; {} telemetry \
         messages in the next second ({:.0} % of {} Hz); {} fault rows in the run log",
        fault.detection_ms,
        fault.device,
        fault.kind,
        worst,
        estop_ms,
        telemetry,
        telemetry as f64 / TELEMETRY_HZ * 100.0,
        TELEMETRY_HZ,
        logged.len()
    );
    if let Some(t) = &last
        && let Some(h) = &t.health
        && let Some(stop) = &h.stop
    {
        let _ = write!(
            figures,
            "; stop report: {}",
            stop.drives
                .iter()
                .map(|d| format!(
                    "{} sent {:?} confirmed {:?}",
                    d.device,
                    d.sent.iter().map(|l| l.name()).collect::<Vec<_>>(),
                    d.confirmed.map(|l| l.name())
                ))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    ensure!(
        worst <= 100.0,
        "a drive left its enabled state {worst:.1} ms after the detection"
    );
    ensure!(
        estop_ms <= period * 1e3 + 50.0,
        "the e-stop took {estop_ms:.1} ms"
    );
    ensure!(
        telemetry as f64 >= 0.8 * TELEMETRY_HZ,
        "only {telemetry} telemetry messages in a second"
    );
    ensure!(!logged.is_empty(), "no fault in the run log");
    let last = last.ok_or("no telemetry")?;
    ensure!(
        last.estop_latched,
        "telemetry does not show the e-stop latched"
    );
    ensure!(last.fault.is_some(), "telemetry does not show the fault");
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    Idle,
    Jog,
    Run,
}

/// Servo 2 goes silent while the rig is idle, jogging or running.
async fn drive_silenced(servo: ServoProtocol, mode: Mode) -> Outcome {
    let mut s = setup(servo, |_| {}).await;
    let mut figures = String::new();
    match mode {
        Mode::Idle => tokio::time::sleep(Duration::from_millis(300)).await,
        Mode::Jog => {
            s.operator
                .expect_ack(json!({"type": "jog", "theta": 1.2, "alpha": 0.3}))
                .await;
            tokio::time::sleep(Duration::from_millis(400)).await;
        }
        Mode::Run => {
            s.start_run("mpc").await;
            tokio::time::sleep(Duration::from_millis(1000)).await;
        }
    }
    let injected = s.daemon.command("silence servo 2");
    let bound = match servo {
        // The heartbeat timeout (100 ms + 30 ms over socketcand), a service interval, margin
        // for a loaded machine.
        ServoProtocol::Cia402 => 180.0,
        // Two replies missed (2 × (20 + 30) ms) and a period, or the heartbeat's reply (50 ms)
        // while idle between ticks; margin.
        ServoProtocol::Sca => 180.0,
    };
    let fault = fault_event(&mut s.operator, injected, true, Duration::from_secs(3)).await?;
    let result = after_fault(&mut s, injected, &fault, Some(2), PERIOD, &mut figures).await;
    s.finish().await;
    result?;
    ensure!(
        fault.device.as_deref().is_some_and(|d| d.ends_with('2')),
        "the fault names {:?}, not servo 2",
        fault.device
    );
    ensure!(
        fault.kind == Some(FaultKind::Silent),
        "a silent drive reported as {:?}",
        fault.kind
    );
    ensure!(
        fault.detection_ms <= bound,
        "detected after {:.1} ms, bound {bound} ms",
        fault.detection_ms
    );
    Ok(figures)
}

/// Servo 2 falls silent and comes back, three times: while it is silent the reset is refused
/// and names it; once it is back (a CiA 402 drive then reports the host heartbeat it missed,
/// EMCY 0x8130, before the reset) the reset enables every drive again.
async fn drive_restored(servo: ServoProtocol, rig: fn(&mut RigConfig)) -> Outcome {
    let mut s = setup_with(servo, &[], rig, |_| {}).await;
    let mut figures = String::new();
    let mut outcome = Ok(());
    for round in 1..=3 {
        outcome = restore_round(&mut s, round, &mut figures).await;
        if outcome.is_err() {
            break;
        }
    }
    s.finish().await;
    outcome.map(|()| figures)
}

async fn restore_round(s: &mut Setup, round: usize, figures: &mut String) -> Result<(), String> {
    // What the last round left queued (the EMCY that followed the restore) is not this fault.
    s.operator.drain_for(Duration::from_millis(50)).await;
    let injected = s.daemon.command("silence servo 2");
    let fault = fault_event(&mut s.operator, injected, true, Duration::from_secs(3)).await?;
    ensure!(
        fault.kind == Some(FaultKind::Silent),
        "round {round}: servo 2 silenced, reported as {:?}",
        fault.kind
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    let reply = s.operator.request(json!({"type": "reset_estop"})).await;
    let ServerMessage::Error { reason, .. } = &reply else {
        return Err(format!(
            "round {round}: the reset with servo 2 silent: {reply:?}"
        ));
    };
    ensure!(
        reason.contains('2'),
        "round {round}: the refusal does not name servo 2: {reason}"
    );
    let restored = s.daemon.command("restore servo 2");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let reply = s.operator.request(json!({"type": "reset_estop"})).await;
    ensure!(
        matches!(reply, ServerMessage::Ack { .. }),
        "round {round}: the reset after servo 2 came back: {reply:?}\n{}",
        s.daemon
            .lines_since(Instant::now() - Duration::from_secs(3))
            .iter()
            .map(|l| l.text.as_str())
            .collect::<Vec<_>>()
            .join("\n")
    );
    let until = Instant::now() + Duration::from_secs(3);
    while !s.daemon.all_enabled() && Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    ensure!(
        s.daemon.all_enabled(),
        "round {round}: not every drive enabled after the reset"
    );
    let _ = write!(
        figures,
        "{}round {round}: every drive enabled {:.0} ms after servo 2 came back (500 ms of it waiting)",
        if round == 1 { "" } else { "; " },
        (unix_now() - restored) * 1e3
    );
    Ok(())
}

/// The MTi goes silent during a run (the lab estimator fuses it, so it is supervised).
async fn imu_silenced() -> Outcome {
    let mut s = setup(ServoProtocol::Cia402, |_| {}).await;
    let mut figures = String::new();
    s.start_run("mpc").await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let injected = s.daemon.command("silence imu");
    let fault = fault_event(&mut s.operator, injected, true, Duration::from_secs(3)).await?;
    let result = after_fault(&mut s, injected, &fault, None, PERIOD, &mut figures).await;
    s.finish().await;
    result?;
    ensure!(
        fault.device.as_deref() == Some("MTi") && fault.kind == Some(FaultKind::Silent),
        "{:?} {:?}",
        fault.device,
        fault.kind
    );
    // The silence limit, 100 ms + 30 ms over socketcand, and margin.
    ensure!(
        fault.detection_ms <= 180.0,
        "detected after {:.1} ms",
        fault.detection_ms
    );
    Ok(figures)
}

/// Servo 3 raises an alarm (SCA) or an emergency (CiA 402) during a run.
async fn drive_alarm(servo: ServoProtocol) -> Outcome {
    let mut s = setup(servo, |_| {}).await;
    let mut figures = String::new();
    s.start_run("mpc").await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let code = match servo {
        ServoProtocol::Sca => "0x0008",
        ServoProtocol::Cia402 => "0x2310",
    };
    let injected = s.daemon.command(&format!("fault servo 3 {code}"));
    let fault = fault_event(&mut s.operator, injected, true, Duration::from_secs(3)).await?;
    let result = after_fault(&mut s, injected, &fault, Some(3), PERIOD, &mut figures).await;
    s.finish().await;
    result?;
    let (kind, bound) = match servo {
        // The next alarm poll: every 100 ms while the actuator is idle between ticks.
        ServoProtocol::Sca => (FaultKind::Alarm, 250.0),
        // The EMCY frame itself.
        ServoProtocol::Cia402 => (FaultKind::Emergency, 50.0),
    };
    ensure!(fault.kind == Some(kind), "reported as {:?}", fault.kind);
    ensure!(
        fault.detection_ms <= bound,
        "detected after {:.1} ms, bound {bound} ms",
        fault.detection_ms
    );
    Ok(figures)
}

/// A controller that passes the admission check and then overruns every tick.
async fn overrun() -> Outcome {
    let slow = Duration::from_secs_f64(PERIOD * 1.5);
    let mut s = setup(ServoProtocol::Cia402, |c| {
        c.control.test_slow_step = Some(slow);
    })
    .await;
    let mut figures = String::new();
    let injected = unix_now();
    s.start_run("mpc").await;
    let fault = fault_event(&mut s.operator, injected, false, Duration::from_secs(3)).await?;
    let result = after_fault(&mut s, injected, &fault, None, PERIOD, &mut figures).await;
    s.finish().await;
    result?;
    ensure!(fault.device.is_none(), "an overrun is the loop's own fault");
    // Three late ticks, and the run's start.
    ensure!(
        fault.detection_ms <= 8.0 * PERIOD * 1e3,
        "detected {:.1} ms after the start",
        fault.detection_ms
    );
    Ok(figures)
}

/// A flood of frames nobody owns on the servos' bus during a run: the run goes on, the frames
/// are counted.
async fn foreign_flood() -> Outcome {
    let mut s = setup(ServoProtocol::Cia402, |_| {}).await;
    s.start_run("mpc").await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = s
        .operator
        .fresh_telemetry()
        .await
        .health
        .map_or(0, |h| h.foreign_frames);
    let flood = Flooder::start(&s.daemon.addr, "can0", 0x123, 5000);
    let received = s.operator.drain_for(Duration::from_secs(2)).await;
    let sent = flood.sent();
    drop(flood);
    let telemetry: Vec<_> = received
        .iter()
        .filter_map(|(_, m)| match m {
            ServerMessage::Telemetry(t) => Some(t.clone()),
            _ => None,
        })
        .collect();
    let faults: Vec<_> = received
        .iter()
        .filter(|(_, m)| matches!(m, ServerMessage::Event(Event::Fault { .. })))
        .collect();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let after = s.operator.fresh_telemetry().await;
    let counted = after.health.as_ref().map_or(0, |h| h.foreign_frames) - before;
    let running = after.run.is_some();
    let late = after.loop_timing.deadline_misses;
    s.finish().await;
    let figures = format!(
        "{sent} foreign frames in 2 s ({:.0}/s); the bridge counted {counted}; {} telemetry \
         messages ({:.0} % of {TELEMETRY_HZ} Hz); {} faults; the run still going: {running}; \
         {late} deadline misses in all",
        sent as f64 / 2.0,
        telemetry.len(),
        telemetry.len() as f64 / (2.0 * TELEMETRY_HZ) * 100.0,
        faults.len()
    );
    ensure!(faults.is_empty(), "a fault during the flood: {faults:?}");
    ensure!(running, "the run stopped");
    ensure!(
        telemetry.len() as f64 >= 0.8 * 2.0 * TELEMETRY_HZ,
        "telemetry fell to {}",
        telemetry.len()
    );
    ensure!(
        counted as f64 >= 0.9 * sent as f64,
        "{counted} of {sent} foreign frames counted"
    );
    Ok(figures)
}

/// A CiA 402 drive without velocity actual value 0x606C (optional in profile position mode)
/// runs a whole experiment.
async fn drive_without_velocity() -> Outcome {
    let mut s = setup_with(
        ServoProtocol::Cia402,
        &["--cia402-without", "0x606c"],
        |_| {},
        |_| {},
    )
    .await;
    let notes = s.operator.fresh_telemetry().await.notes;
    let mut config = ExperimentConfig::paper(
        Task::Circle,
        ControllerSpec::from_name("mpc").unwrap(),
        PlantConfig::lab(),
        3,
    );
    config.period = PERIOD;
    config.duration = 3.0;
    let run = s
        .operator
        .expect_ack(json!({"type": "start_experiment", "config": config}))
        .await
        .unwrap();
    let finished = s
        .operator
        .event(Duration::from_secs(10), |e| match e {
            Event::RunFinished {
                run: r,
                status,
                steps,
                mean_error_cm,
            } if *r == run => Some((status.clone(), *steps, *mean_error_cm)),
            _ => None,
        })
        .await;
    s.finish().await;
    let (status, steps, error) = finished.ok_or("the run did not finish")?;
    let figures = format!(
        "run {run}: {status} after {steps} steps, mean error {error:.3} cm (estimate); notes: \
         {notes:?}"
    );
    ensure!(status == "completed", "the run ended {status}");
    ensure!(
        notes.iter().any(|n| n.contains("0x606C")),
        "no note of the missing object"
    );
    ensure!(error < 5.0, "tracked badly: {error} cm");
    Ok(figures)
}

/// The e-stop latency to the last of four drives: from the client sending `estop` to the
/// last drive's stop frame on the bus (the sniffer's view), 20 trials, with well-behaved drives
/// and with servo 2 answering 500 ms late (made slow just before the e-stop, so it does not
/// confirm in time, and made well again before the next trial's reset).
async fn estop_latency(servo: ServoProtocol) -> Outcome {
    let mut s = setup(servo, |_| {}).await;
    let sniffer = Sniffer::start(&s.daemon.addr, "can0");
    let mut figures = String::new();
    for slow in [false, true] {
        let mut last_drive = Vec::new();
        let mut acks = Vec::new();
        let mut escalated = 0;
        for trial in 0..20 {
            tokio::time::sleep(Duration::from_millis(100)).await;
            if slow {
                s.daemon.command("slow servo 2 500");
            }
            let sent = Instant::now();
            let reply = s.operator.request(json!({"type": "estop"})).await;
            acks.push(sent.elapsed().as_secs_f64() * 1e3);
            ensure!(
                matches!(reply, ServerMessage::Ack { .. }),
                "e-stop refused: {reply:?}"
            );
            tokio::time::sleep(Duration::from_millis(150)).await;
            let frames = sniffer.since(sent);
            let mut worst: f64 = 0.0;
            for n in 1..=4u32 {
                let first = frames.iter().find(|(_, f)| stop_frame(servo, n, f));
                let Some((at, _)) = first else {
                    return Err(format!(
                        "trial {trial}: no stop frame for drive {n} among {} frames",
                        frames.len()
                    ));
                };
                worst = worst.max((*at - sent).as_secs_f64() * 1e3);
            }
            // The stronger stops the slow drive got.
            if frames
                .iter()
                .filter(|(_, f)| stop_frame(servo, 2, f))
                .count()
                > 1
            {
                escalated += 1;
            }
            last_drive.push(worst);
            if slow {
                s.daemon.command("slow servo 2 0");
                // Its held replies come out, its heartbeat is back.
                tokio::time::sleep(Duration::from_millis(700)).await;
            }
            let reply = s.operator.request(json!({"type": "reset_estop"})).await;
            if !matches!(reply, ServerMessage::Ack { .. }) {
                let t = s.operator.fresh_telemetry().await;
                return Err(format!(
                    "trial {trial}: reset refused: {reply:?}; faults {:?}",
                    t.health.map(|h| h.faults)
                ));
            }
        }
        last_drive.sort_by(f64::total_cmp);
        acks.sort_by(f64::total_cmp);
        let _ = write!(
            figures,
            "{}: stop at the last of four drives median {:.1} ms, max {:.1} ms (ack median \
             {:.1} ms, max {:.1} ms; the slow drive got a stronger stop in {escalated} of 20); ",
            if slow {
                "servo 2 answering 500 ms late"
            } else {
                "well-behaved drives"
            },
            last_drive[10],
            last_drive[19],
            acks[10],
            acks[19]
        );
        ensure!(
            last_drive[19] <= PERIOD * 1e3 + 50.0,
            "the last drive's stop came {:.1} ms after the e-stop",
            last_drive[19]
        );
        if slow {
            ensure!(
                escalated == 20,
                "the slow drive got a stronger stop in only {escalated} of 20 trials"
            );
        }
    }
    drop(sniffer);
    s.finish().await;
    Ok(figures)
}

/// Whether `frame` is the host's stop to drive `node`: CiA 402 controlword 0x0000 (disable
/// voltage) or NMT stop; SCA power off.
fn stop_frame(servo: ServoProtocol, node: u32, frame: &cdcr_rig::CanFrame) -> bool {
    let d = frame.data();
    match servo {
        ServoProtocol::Cia402 => {
            (frame.id() == 0x600 + node
                && d.len() == 8
                && d[1..3] == [0x40, 0x60]
                && d[4..6] == [0, 0])
                || (frame.id() == 0 && d == [0x02, u8::try_from(node).unwrap_or(0)])
        }
        ServoProtocol::Sca => frame.id() == node && d == [0x2A, 0x00],
    }
}

type Scenario = fn() -> Pin<Box<dyn Future<Output = Outcome>>>;

fn main() -> ExitCode {
    let scenarios: Vec<(&str, Scenario)> = vec![
        ("cia402 drive silenced while idle", || {
            Box::pin(drive_silenced(ServoProtocol::Cia402, Mode::Idle))
        }),
        ("cia402 drive silenced during a jog", || {
            Box::pin(drive_silenced(ServoProtocol::Cia402, Mode::Jog))
        }),
        ("cia402 drive silenced mid-run", || {
            Box::pin(drive_silenced(ServoProtocol::Cia402, Mode::Run))
        }),
        ("sca drive silenced while idle", || {
            Box::pin(drive_silenced(ServoProtocol::Sca, Mode::Idle))
        }),
        ("sca drive silenced during a jog", || {
            Box::pin(drive_silenced(ServoProtocol::Sca, Mode::Jog))
        }),
        ("sca drive silenced mid-run", || {
            Box::pin(drive_silenced(ServoProtocol::Sca, Mode::Run))
        }),
        ("cia402 drive silenced and restored, reset", || {
            Box::pin(drive_restored(ServoProtocol::Cia402, |_| {}))
        }),
        (
            "cia402 drive silenced and restored, reset, 600 ms timeouts",
            || {
                Box::pin(drive_restored(ServoProtocol::Cia402, |r| {
                    // The Rig panel's test (web/tests/rig.test.mjs) runs with these.
                    r.cia402.heartbeat_timeout_ms = 600;
                    r.cia402.consumer_time_ms = 600;
                    r.imu.silence_limit_ms = 600;
                    r.socketcand_extra_timeout_ms = 100;
                }))
            },
        ),
        ("sca drive silenced and restored, reset", || {
            Box::pin(drive_restored(ServoProtocol::Sca, |_| {}))
        }),
        ("imu silenced mid-run", || Box::pin(imu_silenced())),
        ("cia402 emergency mid-run", || {
            Box::pin(drive_alarm(ServoProtocol::Cia402))
        }),
        ("sca alarm mid-run", || {
            Box::pin(drive_alarm(ServoProtocol::Sca))
        }),
        ("overrun after admission", || Box::pin(overrun())),
        ("foreign frame flood mid-run", || Box::pin(foreign_flood())),
        ("cia402 drive without 0x606C runs an experiment", || {
            Box::pin(drive_without_velocity())
        }),
        ("cia402 e-stop latency, 20 trials", || {
            Box::pin(estop_latency(ServoProtocol::Cia402))
        }),
        ("sca e-stop latency, 20 trials", || {
            Box::pin(estop_latency(ServoProtocol::Sca))
        }),
    ];
    let filters: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    if std::env::args().any(|a| a == "--list") {
        for (name, _) in &scenarios {
            println!("{name}: test");
        }
        return ExitCode::SUCCESS;
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let mut failed = Vec::new();
    let mut ran = 0;
    for (name, scenario) in &scenarios {
        if !filters.is_empty() && !filters.iter().any(|f| name.contains(f.as_str())) {
            continue;
        }
        ran += 1;
        let started = Instant::now();
        match runtime.block_on(scenario()) {
            Ok(figures) => println!(
                "fault suite: {name} ... ok ({:.1} s)\n    {figures}",
                started.elapsed().as_secs_f64()
            ),
            Err(e) => {
                println!("fault suite: {name} ... FAILED\n    {e}");
                failed.push(*name);
            }
        }
    }
    println!(
        "fault suite: {} of {ran} scenarios passed{}",
        ran - failed.len(),
        if failed.is_empty() {
            String::new()
        } else {
            format!("; failed: {failed:?}")
        }
    );
    if failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
