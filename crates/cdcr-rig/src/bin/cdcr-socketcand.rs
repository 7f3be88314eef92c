//! `cdcr-socketcand`: a socketcand server for a virtual CAN bus, so drivers, bridges and
//! python-can (`interface="socketcand"`) in other processes or on other hosts share one bus
//! without kernel CAN.
//!
//! ```text
//! cdcr-socketcand --listen 127.0.0.1:29536 [--bus can0]
//! ```
//!
//! Every `< open BUS >` of the named bus is a new endpoint of one shared
//! [`VirtualBus`]: what one client sends, the others receive. The
//! first line on stdout is `listening HOST:PORT` with the bound address (so `--listen
//! 127.0.0.1:0` can be used and the port read back). The server runs until killed.

use std::io::Write as _;
use std::process::ExitCode;

use cdcr_rig::BusError;
use cdcr_rig::bus::socketcand::{DEFAULT_PORT, SocketcandServer, validate_bus_name};
use cdcr_rig::bus::{CanBus, VirtualBus};

const USAGE: &str = "usage: cdcr-socketcand [--listen HOST:PORT] [--bus NAME]

Serves a virtual CAN bus with the socketcand protocol.
  --listen HOST:PORT   address to listen on (default 127.0.0.1:29536; port 0 picks one)
  --bus NAME           the bus name clients open (default can0)
The first line printed is `listening HOST:PORT`.";

/// The command line.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Options {
    /// Where to listen, `host:port`.
    listen: String,
    /// The bus name clients give in `< open ... >`.
    bus: String,
}

/// Parses the arguments after the program name; `Ok(None)` for `--help`.
fn parse_args(args: impl IntoIterator<Item = String>) -> Result<Option<Options>, String> {
    let mut options = Options {
        listen: format!("127.0.0.1:{DEFAULT_PORT}"),
        bus: "can0".into(),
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
            "-h" | "--help" => return Ok(None),
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    validate_bus_name(&options.bus)?;
    Ok(Some(options))
}

/// The bus the server exposes. Simulated devices are attached here.
fn build_bus(_options: &Options) -> VirtualBus {
    VirtualBus::new()
}

/// Binds the server: each `< open >` of `options.bus` gets a new endpoint of `bus`.
fn serve(options: &Options, bus: VirtualBus) -> Result<SocketcandServer, BusError> {
    let name = options.bus.clone();
    SocketcandServer::bind(&options.listen, move |requested| {
        if requested == name {
            Ok(Box::new(bus.endpoint()) as Box<dyn CanBus>)
        } else {
            Err(BusError::Open {
                interface: requested.to_owned(),
                reason: format!("this server serves only {name}"),
            })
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
    let bus = build_bus(&options);
    let server = match serve(&options, bus) {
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
        assert_eq!(
            parse_args(args(&[])).unwrap(),
            Some(Options {
                listen: "127.0.0.1:29536".into(),
                bus: "can0".into()
            })
        );
        assert_eq!(
            parse_args(args(&["--listen", "0.0.0.0:0", "--bus=vcan1"])).unwrap(),
            Some(Options {
                listen: "0.0.0.0:0".into(),
                bus: "vcan1".into()
            })
        );
        assert_eq!(parse_args(args(&["--help"])).unwrap(), None);
        assert!(parse_args(args(&["--listen"])).is_err());
        assert!(parse_args(args(&["--bogus"])).is_err());
        assert!(parse_args(args(&["--bus", "has space"])).is_err());
    }
}
