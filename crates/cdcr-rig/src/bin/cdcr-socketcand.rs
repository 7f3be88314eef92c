//! `cdcr-socketcand`: a socketcand server for a virtual CAN bus, so drivers, bridges and
//! python-can (`interface="socketcand"`) in other processes or on other hosts share one bus
//! without kernel CAN.
//!
//! ```text
//! cdcr-socketcand --listen 127.0.0.1:29536 [--bus can0]
//! cdcr-socketcand --sim [--servo sca|cia402] [--plant lab] [--seed N] [--bus can0] [--imu-bus can1]
//!                 [--servo-ids 1,2,3,4] [--absent-servo N,…] [--imu-on-servo-bus]
//!                 [--commissioning]
//! ```
//!
//! Every `< open BUS >` of the named bus is a new endpoint of one shared
//! [`VirtualBus`]: what one client sends, the others receive. With `--sim` the server is a
//! whole simulated rig: four simulated servos on `--bus` and a simulated MTi-630 on
//! `--imu-bus`, moved in real time by the core's plant, so a bridge started with
//! `--rig socketcand:HOST:PORT:can0,can1` drives it through the real drivers. The first line
//! on stdout is `listening HOST:PORT` with the bound address (so `--listen 127.0.0.1:0` can be
//! used and the port read back). The server runs until killed.
//!
//! # Fault injection (with `--sim`)
//!
//! One command a line on stdin, answered `ok LINE` (or `error LINE: why`) on stdout:
//!
//! | command | what the simulated device does |
//! |---|---|
//! | `silence servo N` / `restore servo N` | servo N (1–4) answers nothing and sends nothing / again |
//! | `slow servo N MS` | servo N answers MS milliseconds late (0: at once again) |
//! | `fault servo N CODE` | servo N raises its alarm (SCA alarm bits) or fault (CiA 402 EMCY code) CODE (hex with `0x`) and disables itself |
//! | `silence imu` / `restore imu` | the MTi sends nothing / again |
//! | `imu-error CODE` | the MTi sends an Error message CODE |
//!
//! With `--report`, each change of a servo's state is a line
//! `state servo N ENABLED UNIX_US NAME` (ENABLED: 1 while it follows targets powered; UNIX_US:
//! the wall clock, µs since the Unix epoch, when the change was seen, within 1 ms), and each
//! heartbeat consumer timeout of a CiA 402 drive `consumer-timeout servo N LAST_HEARD_S
//! DETECTED_S` (simulated time). `--cia402-without 0x606c,...` leaves objects out of the
//! simulated CiA 402 drives.
//!
//! # A rig that is not as configured (with `--sim`)
//!
//! For `cdcr-rig probe` and its tests (`tests/probe_process.rs`), the simulated rig can be
//! built wrong the ways a real one is; without these flags it is the lab rig of `docs/rig.md`:
//!
//! | flag | the simulated rig |
//! |---|---|
//! | `--servo-ids A,B,C,D` | the four servos answer at these ids (SCA ids, or CiA 402 nodes 1–127) instead of 1,2,3,4 |
//! | `--absent-servo N,…` | servo N (1–4) is not on the bus: it answers nothing and sends nothing (as `silence servo N` from the start) |
//! | `--imu-on-servo-bus` | the MTi sends on `--bus`, among the servos; `--imu-bus` is still served, empty |
//!
//! With `--commissioning` the simulated rig comes up as `sim:commissioning` does
//! ([`SimOptions::commissioning`]): slack cables, encoders at arbitrary positions, drives that
//! report the current holding their cable's tension (CiA 402: with 0x6077). A host opening it
//! through socketcand does not know its zeros: `cdcr-rig commission --rig
//! socketcand:HOST:PORT:can0,can1` finds them.

use std::io::Write as _;
use std::process::ExitCode;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use cdcr_rig::BusError;
use cdcr_rig::bus::socketcand::{DEFAULT_PORT, SocketcandServer, validate_bus_name};
use cdcr_rig::bus::{CanBus, VirtualBus};
use cdcr_rig::select::{RigConfig, ServoProtocol, SimOptions, simulated_devices_with};
use cdcr_rig::sim::rig::{SimRig, SimRigRunner};

const USAGE: &str = "usage: cdcr-socketcand [--listen HOST:PORT] [--bus NAME] [--sim [OPTIONS]]

Serves a virtual CAN bus with the socketcand protocol.
  --listen HOST:PORT   address to listen on (default 127.0.0.1:29536; port 0 picks one)
  --bus NAME           the bus name clients open (default can0)
  --sim                serve a simulated rig: servos on --bus, the IMU on --imu-bus
  --servo sca|cia402   the simulated servos' protocol (default sca)
  --plant PRESET       the simulated robot: ideal, lab, lab-ekf (default lab)
  --seed N             seed of its noise (default 1)
  --imu-bus NAME       the IMU's bus name (default can1)
  --cia402-without I,… leave CiA 402 objects out of the simulated drives (e.g. 0x606c)
  --servo-ids A,B,C,D  the simulated servos' ids (default 1,2,3,4)
  --absent-servo N,…   servo N (1-4) is not on the bus: it answers and sends nothing
  --imu-on-servo-bus   the MTi sends on --bus, among the servos (--imu-bus stays, empty)
  --commissioning      the rig comes up slack, its encoders anywhere, currents reported
  --report             print each servo state change (and heartbeat consumer timeout)
Fault injection on stdin (with --sim): silence|restore servo N, slow servo N MS,
fault servo N CODE, silence|restore imu, imu-error CODE.
The first line printed is `listening HOST:PORT`.";

/// The command line.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Options {
    /// Where to listen, `host:port`.
    listen: String,
    /// The bus name clients give in `< open ... >` (the servos' bus with `--sim`).
    bus: String,
    /// Serve a simulated rig.
    sim: bool,
    /// The simulated servos' protocol.
    servo: ServoProtocol,
    /// The simulated robot's preset.
    plant: String,
    /// Seed of the simulation's noise.
    seed: u64,
    /// The IMU's bus name with `--sim`.
    imu_bus: String,
    /// CiA 402 objects the simulated drives lack.
    without: Vec<u16>,
    /// Print servo state changes.
    report: bool,
    /// The simulated servos' ids.
    servo_ids: [u8; 4],
    /// Servos (0-based) that are not on the bus.
    absent: Vec<usize>,
    /// The MTi on the servos' bus.
    imu_on_servo_bus: bool,
    /// Slack cables, arbitrary encoders, currents (`sim:commissioning`).
    commissioning: bool,
}

/// Parses the arguments after the program name; `Ok(None)` for `--help`.
fn parse_args(args: impl IntoIterator<Item = String>) -> Result<Option<Options>, String> {
    let mut options = Options {
        listen: format!("127.0.0.1:{DEFAULT_PORT}"),
        bus: "can0".into(),
        sim: false,
        servo: ServoProtocol::Sca,
        plant: "lab".into(),
        seed: 1,
        imu_bus: "can1".into(),
        without: Vec::new(),
        report: false,
        servo_ids: [1, 2, 3, 4],
        absent: Vec::new(),
        imu_on_servo_bus: false,
        commissioning: false,
    };
    let mut args = args.into_iter();
    while let Some(arg) = args.next() {
        let (flag, inline) = match arg.split_once('=') {
            Some((flag, value)) if flag.starts_with("--") => {
                (flag.to_owned(), Some(value.to_owned()))
            }
            _ => (arg.clone(), None),
        };
        let mut value = || {
            inline
                .clone()
                .or_else(|| args.next())
                .ok_or_else(|| format!("{flag} needs a value"))
        };
        match flag.as_str() {
            "--listen" => options.listen = value()?,
            "--bus" => options.bus = value()?,
            "--sim" => options.sim = true,
            "--servo" => {
                options.servo = match value()?.as_str() {
                    "sca" => ServoProtocol::Sca,
                    "cia402" => ServoProtocol::Cia402,
                    other => return Err(format!("unknown servo protocol {other:?}")),
                }
            }
            "--plant" => options.plant = value()?,
            "--seed" => {
                let v = value()?;
                options.seed = v
                    .parse()
                    .map_err(|_| format!("--seed {v:?} is not a number"))?;
            }
            "--imu-bus" => options.imu_bus = value()?,
            "--report" => options.report = true,
            "--cia402-without" => {
                for item in value()?.split(',') {
                    let hex = item
                        .trim()
                        .trim_start_matches("0x")
                        .trim_start_matches("0X");
                    options.without.push(
                        u16::from_str_radix(hex, 16)
                            .map_err(|_| format!("--cia402-without: {item:?} is not an index"))?,
                    );
                }
            }
            "--servo-ids" => {
                let v = value()?;
                let ids = v
                    .split(',')
                    .map(|id| id.trim().parse::<u8>().ok().filter(|id| *id > 0))
                    .collect::<Option<Vec<u8>>>()
                    .and_then(|ids| <[u8; 4]>::try_from(ids).ok())
                    .ok_or_else(|| format!("--servo-ids {v:?}: four ids 1 to 255, A,B,C,D"))?;
                options.servo_ids = ids;
            }
            "--absent-servo" => {
                for item in value()?.split(',') {
                    match item.trim().parse::<usize>() {
                        Ok(n @ 1..=4) => options.absent.push(n - 1),
                        _ => return Err(format!("--absent-servo: {item:?} is not a servo 1 to 4")),
                    }
                }
            }
            "--imu-on-servo-bus" => options.imu_on_servo_bus = true,
            "--commissioning" => options.commissioning = true,
            "-h" | "--help" => return Ok(None),
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    validate_bus_name(&options.bus)?;
    validate_bus_name(&options.imu_bus)?;
    if options.sim && options.imu_bus == options.bus {
        return Err("--imu-bus must differ from --bus".into());
    }
    if options.servo == ServoProtocol::Cia402 && options.servo_ids.iter().any(|id| *id > 127) {
        return Err("--servo-ids: CiA 402 nodes are 1 to 127".into());
    }
    Ok(Some(options))
}

/// The buses a server exposes, by name.
type Buses = Vec<(String, VirtualBus)>;

/// The simulation behind a `--sim` server: the devices, and the thread moving them.
struct Simulation {
    rig: Arc<Mutex<SimRig>>,
    _runner: SimRigRunner,
}

/// The buses the server exposes, and the simulation moving their devices (with `--sim`).
fn build_buses(options: &Options) -> Result<(Buses, Option<Simulation>), String> {
    let servo_bus = VirtualBus::new();
    if !options.sim {
        return Ok((vec![(options.bus.clone(), servo_bus)], None));
    }
    let imu_bus = VirtualBus::new();
    let config = RigConfig {
        servo: options.servo,
        servo_ids: options.servo_ids,
        plant: options.plant.clone(),
        seed: options.seed,
        ..RigConfig::default()
    };
    let mti_bus = if options.imu_on_servo_bus {
        &servo_bus
    } else {
        &imu_bus
    };
    let mut sim_options = if options.commissioning {
        SimOptions::commissioning(options.seed)
    } else {
        SimOptions::default()
    };
    sim_options.without.clone_from(&options.without);
    let sim = simulated_devices_with(&config, &servo_bus, mti_bus, &sim_options)
        .map_err(|e| e.to_string())?;
    for &i in &options.absent {
        if let Some(servo) = sim.servo(i) {
            servo
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .set_silent(true);
        }
    }
    let rig = Arc::new(Mutex::new(sim));
    let runner = SimRigRunner::start(Arc::clone(&rig), Duration::from_millis(1))
        .map_err(|e| e.to_string())?;
    Ok((
        vec![
            (options.bus.clone(), servo_bus),
            (options.imu_bus.clone(), imu_bus),
        ],
        Some(Simulation {
            rig,
            _runner: runner,
        }),
    ))
}

/// One line on stdout, whole (several threads print).
fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}").and_then(|()| out.flush());
}

fn unix_us() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros())
}

fn lock(rig: &Mutex<SimRig>) -> std::sync::MutexGuard<'_, SimRig> {
    rig.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Applies one fault-injection command.
fn inject(rig: &Mutex<SimRig>, line: &str) -> Result<(), String> {
    let words: Vec<&str> = line.split_whitespace().collect();
    let servo = |word: Option<&&str>| -> Result<usize, String> {
        let n: usize = word
            .ok_or("which servo?")?
            .parse()
            .map_err(|_| "a servo is 1 to 4".to_owned())?;
        (1..=lock(rig).servo_count())
            .contains(&n)
            .then_some(n - 1)
            .ok_or_else(|| format!("no servo {n}"))
    };
    let code = |word: Option<&&str>| -> Result<u32, String> {
        let w = word.ok_or("which code?")?;
        u32::from_str_radix(w.trim_start_matches("0x"), 16).map_err(|_| format!("{w:?} is not hex"))
    };
    let device = |i: usize| {
        lock(rig)
            .servo(i)
            .ok_or_else(|| format!("no servo {}", i + 1))
    };
    match words.as_slice() {
        ["silence" | "restore", "servo", ..] => {
            let i = servo(words.get(2))?;
            let on = words[0] == "silence";
            device(i)?
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .set_silent(on);
        }
        ["slow", "servo", _, ms] => {
            let i = servo(words.get(2))?;
            let ms: u64 = ms
                .parse()
                .map_err(|_| format!("{ms:?} is not a number of ms"))?;
            lock(rig).set_servo_delay(i, Duration::from_millis(ms));
        }
        ["fault", "servo", _, _] => {
            let i = servo(words.get(2))?;
            let code = code(words.get(3))?;
            device(i)?
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .raise_fault(code);
        }
        ["silence" | "restore", "imu"] => lock(rig).set_imu_silent(words[0] == "silence"),
        ["imu-error", _] => {
            let code = code(words.get(1))?;
            lock(rig).imu_error(u8::try_from(code).map_err(|_| "an MTi error code is one byte")?);
        }
        _ => return Err("unknown command".into()),
    }
    Ok(())
}

/// Reads fault-injection commands from stdin until it closes.
fn listen_for_faults(rig: Arc<Mutex<SimRig>>) {
    std::thread::spawn(move || {
        for line in std::io::stdin().lines() {
            let Ok(line) = line else { break };
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            match inject(&rig, line) {
                Ok(()) => say(&format!("ok {line}")),
                Err(e) => say(&format!("error {line}: {e}")),
            }
        }
    });
}

/// Prints every servo state change, looking every millisecond.
fn report_states(rig: Arc<Mutex<SimRig>>) {
    std::thread::spawn(move || {
        let mut seen: Vec<Option<(bool, String)>> = Vec::new();
        let mut losses: Vec<Option<(f64, f64)>> = Vec::new();
        loop {
            let (states, now_losses) = {
                let sim = lock(&rig);
                (sim.servo_states(), sim.heartbeat_losses())
            };
            let at = unix_us();
            seen.resize(states.len(), None);
            losses.resize(now_losses.len(), None);
            for (i, s) in states.iter().enumerate() {
                let now = Some((s.enabled, s.state.clone()));
                if seen[i] != now {
                    say(&format!(
                        "state servo {} {} {at} {}",
                        i + 1,
                        u8::from(s.enabled),
                        s.state
                    ));
                    seen[i] = now;
                }
            }
            for (i, loss) in now_losses.iter().enumerate() {
                if *loss != losses[i] {
                    if let Some((last, detected)) = loss {
                        say(&format!(
                            "consumer-timeout servo {} {last:.4} {detected:.4}",
                            i + 1
                        ));
                    }
                    losses[i] = *loss;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    });
}

/// Binds the server: each `< open NAME >` gets a new endpoint of the bus of that name.
fn serve(options: &Options, buses: Buses) -> Result<SocketcandServer, BusError> {
    SocketcandServer::bind(&options.listen, move |requested| {
        match buses.iter().find(|(name, _)| name == requested) {
            Some((_, bus)) => Ok(Box::new(bus.endpoint()) as Box<dyn CanBus>),
            None => Err(BusError::Open {
                interface: requested.to_owned(),
                reason: format!(
                    "this server serves only {}",
                    buses
                        .iter()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
        }
    })
}

#[allow(clippy::print_stderr)]
fn main() -> ExitCode {
    let options = match parse_args(std::env::args().skip(1)) {
        Ok(Some(options)) => options,
        Ok(None) => {
            eprintln!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("cdcr-socketcand: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    let (buses, simulation) = match build_buses(&options) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("cdcr-socketcand: {e}");
            return ExitCode::from(2);
        }
    };
    let server = match serve(&options, buses) {
        Ok(server) => server,
        Err(e) => {
            eprintln!("cdcr-socketcand: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut stdout = std::io::stdout().lock();
    if writeln!(stdout, "listening {}", server.local_addr())
        .and_then(|()| stdout.flush())
        .is_err()
    {
        return ExitCode::FAILURE;
    }
    drop(stdout);
    if let Some(sim) = &simulation {
        listen_for_faults(Arc::clone(&sim.rig));
        if options.report {
            report_states(Arc::clone(&sim.rig));
        }
    }
    server.serve_forever();
    ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn arguments_parse_with_defaults() {
        let d = parse_args(args(&[])).unwrap().unwrap();
        assert_eq!(
            (d.listen.as_str(), d.bus.as_str(), d.sim),
            ("127.0.0.1:29536", "can0", false)
        );
        let o = parse_args(args(&["--listen", "0.0.0.0:0", "--bus=vcan1"]))
            .unwrap()
            .unwrap();
        assert_eq!((o.listen.as_str(), o.bus.as_str()), ("0.0.0.0:0", "vcan1"));
        let s = parse_args(args(&[
            "--sim",
            "--servo",
            "cia402",
            "--seed",
            "7",
            "--plant=ideal",
        ]))
        .unwrap()
        .unwrap();
        assert!(s.sim);
        assert_eq!(
            (s.servo, s.seed, s.plant.as_str()),
            (ServoProtocol::Cia402, 7, "ideal")
        );
        assert_eq!(parse_args(args(&["--help"])).unwrap(), None);
        assert!(parse_args(args(&["--listen"])).is_err());
        assert!(parse_args(args(&["--bogus"])).is_err());
        assert!(parse_args(args(&["--bus", "has space"])).is_err());
        assert!(parse_args(args(&["--servo", "canopen"])).is_err());
        assert!(parse_args(args(&["--seed", "x"])).is_err());
        assert!(parse_args(args(&["--sim", "--imu-bus", "can0"])).is_err());
        assert_eq!(
            (d.servo_ids, d.absent.len(), d.imu_on_servo_bus),
            ([1, 2, 3, 4], 0, false)
        );
        let w = parse_args(args(&[
            "--sim",
            "--servo-ids=1,2,3,9",
            "--absent-servo",
            "2,4",
            "--imu-on-servo-bus",
        ]))
        .unwrap()
        .unwrap();
        assert_eq!(
            (w.servo_ids, w.absent, w.imu_on_servo_bus),
            ([1, 2, 3, 9], vec![1, 3], true)
        );
        assert!(!d.commissioning);
        let c = parse_args(args(&["--sim", "--commissioning"]))
            .unwrap()
            .unwrap();
        assert!(c.commissioning);
        for bad in [
            &["--servo-ids", "1,2,3"][..],
            &["--servo-ids", "0,1,2,3"],
            &["--servo-ids", "1,2,3,256"],
            &["--absent-servo", "5"],
            &["--servo", "cia402", "--servo-ids", "1,2,3,200"],
        ] {
            assert!(parse_args(args(bad)).is_err(), "{bad:?}");
        }
    }
}
