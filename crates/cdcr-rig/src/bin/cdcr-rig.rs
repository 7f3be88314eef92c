//! `cdcr-rig`: tools for the lab rig's buses.
//!
//! ```text
//! cdcr-rig probe --rig SPEC [--rig-config FILE] [--json] [--listen-ms MS] [--scan]
//! ```
//!
//! `probe` listens and asks on the buses of `--rig` (`socketcan:can0,can1`,
//! `socketcand:HOST:PORT:can0,can1`, or `sim`) and prints what it found against the
//! configuration (`--rig-config`, the JSON `RigConfig` the bridge takes; default the lab rig of
//! `docs/rig.md`): each servo, the MTi, unconfigured devices, unknown ids, the buses, and the
//! findings ([`cdcr_rig::probe`]). It only reads: it never powers, enables or moves a drive.
//!
//! Exit status: 0 when every configured device is there and nothing is an error (warnings
//! allowed), 1 when the rig is incomplete or misconfigured, 2 for bad arguments or a bus that
//! cannot be opened or fails.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use cdcr_rig::probe::{DEFAULT_LISTEN_MS, ProbeOptions, probe};
use cdcr_rig::select::RigConfig;
use clap::{Parser, Subcommand};

/// Tools for the lab rig's buses (docs/rig.md).
#[derive(Debug, Parser)]
#[command(name = "cdcr-rig", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List what is on the rig's buses and check it against the configuration; read-only.
    ///
    /// Exit status: 0 the configured rig is all there and nothing is an error, 1 it is
    /// incomplete or misconfigured, 2 bad arguments or a bus that cannot be opened.
    Probe(ProbeArgs),
}

#[derive(Debug, clap::Args)]
struct ProbeArgs {
    /// The rig: socketcan:IFACE[,IMU_IFACE], socketcand:HOST:PORT:BUS[,IMU_BUS], or sim
    /// (docs/rig.md).
    #[arg(long)]
    rig: String,
    /// The rig's configuration as JSON, as the bridge takes it (servo protocol and ids, IMU
    /// identifiers, plant preset). Default: the lab rig.
    #[arg(long)]
    rig_config: Option<PathBuf>,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Listen at least this long, ms (heartbeats, the MTi's rate, unknown ids).
    #[arg(long, default_value_t = DEFAULT_LISTEN_MS)]
    listen_ms: u64,
    /// Also ask every unconfigured id (SCA 1-255, CiA 402 nodes 1-127), one request a ms.
    #[arg(long)]
    scan: bool,
}

fn read_config(path: Option<&PathBuf>) -> Result<RigConfig, String> {
    let Some(path) = path else {
        return Ok(RigConfig::default());
    };
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

fn run_probe(args: &ProbeArgs) -> Result<u8, String> {
    let config = read_config(args.rig_config.as_ref())?;
    let options = ProbeOptions {
        listen: Duration::from_millis(args.listen_ms),
        scan: args.scan,
        ..ProbeOptions::default()
    };
    let report = probe(&args.rig, &config, &options).map_err(|e| e.to_string())?;
    let text = if args.json {
        serde_json::to_string_pretty(&report).map_err(|e| e.to_string())? + "\n"
    } else {
        report.to_string()
    };
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| format!("cannot write the report: {e}"))?;
    Ok(report.exit_code())
}

#[allow(clippy::print_stderr)]
fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Probe(args) => match run_probe(&args) {
            Ok(code) => ExitCode::from(code),
            Err(e) => {
                eprintln!("cdcr-rig probe: {e}");
                ExitCode::from(2)
            }
        },
    }
}
