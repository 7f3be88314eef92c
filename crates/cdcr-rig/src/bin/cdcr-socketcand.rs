//! `cdcr-socketcand`: a socketcand server for a virtual CAN bus, so drivers, bridges and
//! python-can (`interface="socketcand"`) in other processes or on other hosts share one bus
//! without kernel CAN.
//!
//! ```text
//! cdcr-socketcand --listen 127.0.0.1:29536 [--bus can0]
//! cdcr-socketcand --sim [--servo sca|cia402] [--plant lab] [--seed N] [--bus can0] [--imu-bus can1]
//! ```
//!
//! Every `< open BUS >` of the named bus is a new endpoint of one shared
//! [`VirtualBus`]: what one client sends, the others receive. With `--sim` the server is a
//! whole simulated rig: four simulated servos on `--bus` and a simulated MTi-630 on
//! `--imu-bus`, moved in real time by the core's plant, so a bridge started with
//! `--rig socketcand:HOST:PORT:can0,can1` drives it through the real drivers. The first line
//! on stdout is `listening HOST:PORT` with the bound address (so `--listen 127.0.0.1:0` can be
//! used and the port read back). The server runs until killed.

use std::io::Write as _;
use std::process::ExitCode;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use cdcr_rig::BusError;
use cdcr_rig::bus::socketcand::{DEFAULT_PORT, SocketcandServer, validate_bus_name};
use cdcr_rig::bus::{CanBus, VirtualBus};
use cdcr_rig::select::{RigConfig, ServoProtocol, simulated_devices};
use cdcr_rig::sim::rig::SimRigRunner;

const USAGE: &str = "usage: cdcr-socketcand [--listen HOST:PORT] [--bus NAME] [--sim [OPTIONS]]

Serves a virtual CAN bus with the socketcand protocol.
  --listen HOST:PORT   address to listen on (default 127.0.0.1:29536; port 0 picks one)
  --bus NAME           the bus name clients open (default can0)
  --sim                serve a simulated rig: servos on --bus, the IMU on --imu-bus
  --servo sca|cia402   the simulated servos' protocol (default sca)
  --plant PRESET       the simulated robot: ideal, lab, lab-ekf (default lab)
  --seed N             seed of its noise (default 1)
  --imu-bus NAME       the IMU's bus name (default can1)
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
            "-h" | "--help" => return Ok(None),
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    validate_bus_name(&options.bus)?;
    validate_bus_name(&options.imu_bus)?;
    if options.sim && options.imu_bus == options.bus {
        return Err("--imu-bus must differ from --bus".into());
    }
    Ok(Some(options))
}

/// The buses a server exposes, by name.
type Buses = Vec<(String, VirtualBus)>;

/// The buses the server exposes, and the simulation moving their devices (with `--sim`).
fn build_buses(options: &Options) -> Result<(Buses, Option<SimRigRunner>), String> {
    let servo_bus = VirtualBus::new();
    if !options.sim {
        return Ok((vec![(options.bus.clone(), servo_bus)], None));
    }
    let imu_bus = VirtualBus::new();
    let config = RigConfig {
        servo: options.servo,
        plant: options.plant.clone(),
        seed: options.seed,
        ..RigConfig::default()
    };
    let sim = simulated_devices(&config, &servo_bus, &imu_bus).map_err(|e| e.to_string())?;
    let runner = SimRigRunner::start(Arc::new(Mutex::new(sim)), Duration::from_millis(1))
        .map_err(|e| e.to_string())?;
    Ok((
        vec![
            (options.bus.clone(), servo_bus),
            (options.imu_bus.clone(), imu_bus),
        ],
        Some(runner),
    ))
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
    let (buses, _simulation) = match build_buses(&options) {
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
    }
}
