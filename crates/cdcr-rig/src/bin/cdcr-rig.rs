//! `cdcr-rig`: tools for the lab rig's buses.
//!
//! ```text
//! cdcr-rig probe --rig SPEC [--rig-config FILE] [--json] [--listen-ms MS] [--scan]
//! cdcr-rig commission --rig SPEC [--rig-config FILE] [--dry-run] [--json] [--period-ms MS]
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
//!
//! `commission` tensions the cables of `--rig`, finds the spool zeros and checks the IMU
//! ([`cdcr_rig::commission`]), by the configuration's `commission` figures; it stores the zeros
//! and the IMU's mounting correction in `--rig-config` (created if missing; written
//! atomically, the previous file kept as `FILE.bak`), unless `--dry-run`. It moves the robot:
//! keep the e-stop within reach. Every drive is disabled when it exits. Exit status: 0
//! commissioned, 1 aborted (a cable that never tightens, a current beyond the limit, a tilt,
//! a fault: every drive stopped), 2 bad arguments, a rig that cannot be opened, or a
//! configuration file that cannot be read or written.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use cdcr_rig::commission::{
    CommissionError, CommissionProgress, CommissionResult, SavedConfig, Stage, commission,
    real_time_pace, save_commissioning,
};
use cdcr_rig::probe::{DEFAULT_LISTEN_MS, ProbeOptions, probe};
use cdcr_rig::select::{RigConfig, open};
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
    /// Tension the cables, find the spool zeros, check the IMU, and store them in the rig
    /// configuration. It moves the robot.
    ///
    /// Exit status: 0 commissioned, 1 aborted (every drive stopped), 2 bad arguments, a rig
    /// that cannot be opened, or a configuration file that cannot be read or written.
    Commission(CommissionArgs),
}

#[derive(Debug, clap::Args)]
struct CommissionArgs {
    /// The rig: socketcan:IFACE[,IMU_IFACE], socketcand:HOST:PORT:BUS[,IMU_BUS],
    /// sim:commissioning (a simulated rig that comes up slack), or sim (docs/rig.md).
    #[arg(long)]
    rig: String,
    /// The rig's configuration as JSON, as the bridge takes it; its `commission` section sets
    /// the pretension and the limits. The zeros and the IMU mounting are stored in it (created
    /// if it does not exist; the previous file kept as FILE.bak). Without it: the lab rig,
    /// nothing stored.
    #[arg(long)]
    rig_config: Option<PathBuf>,
    /// Commission, but store nothing.
    #[arg(long)]
    dry_run: bool,
    /// Print the result as JSON instead of text.
    #[arg(long)]
    json: bool,
    /// The control period, ms.
    #[arg(long, default_value_t = 20)]
    period_ms: u64,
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
    read_existing(path)
}

fn read_existing(path: &PathBuf) -> Result<RigConfig, String> {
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

/// One line of progress, when something worth a line happened.
struct ProgressLines {
    stage: Option<Stage>,
    tight: [bool; 4],
    moves: u32,
}

impl ProgressLines {
    fn line(&mut self, p: &CommissionProgress) -> Option<String> {
        let changed = self.stage != Some(p.stage) || self.tight != p.tight || self.moves != p.moves;
        self.stage = Some(p.stage);
        self.tight = p.tight;
        self.moves = p.moves;
        changed.then(|| format!("{:7.2} s  {:<8} {}", p.elapsed_s, p.stage.name(), p.detail))
    }
}

fn write_out(text: &str) -> Result<(), String> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| format!("cannot write to stdout: {e}"))
}

fn run_commission(args: &CommissionArgs) -> Result<u8, String> {
    let config = match &args.rig_config {
        Some(path) if path.exists() => read_existing(path)?,
        _ => RigConfig::default(),
    };
    if !(1..=1000).contains(&args.period_ms) {
        return Err(format!(
            "--period-ms {} must be in 1..=1000",
            args.period_ms
        ));
    }
    #[allow(clippy::cast_precision_loss)]
    let period = args.period_ms as f64 * 1e-3;
    let mut rig = open(&args.rig, &config).map_err(|e| e.to_string())?;
    rig.set_io_budget(Duration::from_millis(args.period_ms) / 5);
    let c = &config.commission;
    if !args.json {
        write_out(&format!(
            "cdcr-rig commission {}: {:?} servos, pretension {} A, contact {} A, limit {} A, \
             tilt tolerance {}°\n",
            args.rig,
            config.servo,
            c.pretension_a,
            c.contact_a,
            c.current_limit_a,
            c.tilt_tolerance_deg
        ))?;
    }
    let mut lines = ProgressLines {
        stage: None,
        tight: [false; 4],
        moves: 0,
    };
    let json = args.json;
    let mut pace = real_time_pace();
    // Ctrl-C (SIGINT, SIGTERM) cancels: every drive stopped before the command exits. A second
    // one while the stop is sent waits for it too (the handler only sets the flag).
    let cancel = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&cancel);
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Release)) {
        let _ = writeln!(
            std::io::stderr(),
            "cdcr-rig commission: Ctrl-C cannot stop the drives ({e}): keep the e-stop within reach"
        );
    }
    let outcome = commission(
        rig.as_mut(),
        c.clone(),
        period,
        &cancel,
        &mut pace,
        &mut |p| {
            if !json && let Some(line) = lines.line(p) {
                let _ = write_out(&(line + "\n"));
            }
        },
    );
    // Nothing stays enabled behind a command that has exited.
    let _ = rig.estop();
    let result = match outcome {
        Ok(result) => result,
        Err(e @ CommissionError::Unsupported(_)) => return Err(e.to_string()),
        Err(e) => {
            if json {
                let text = serde_json::json!({ "error": e.report() });
                write_out(&format!("{text:#}\n"))?;
            } else {
                write_out(&format!("ABORTED: {e}\n"))?;
            }
            return Ok(1);
        }
    };
    let saved = match (&args.rig_config, args.dry_run) {
        (Some(path), false) => Some(save_commissioning(path, &result).map_err(|e| e.to_string())?),
        _ => None,
    };
    report(&result, saved.as_ref(), args)?;
    Ok(0)
}

fn report(
    result: &CommissionResult,
    saved: Option<&SavedConfig>,
    args: &CommissionArgs,
) -> Result<(), String> {
    if args.json {
        let text = serde_json::json!({ "result": result, "saved": saved });
        return write_out(&format!("{text:#}\n"));
    }
    let stored = match (saved, &args.rig_config) {
        (Some(s), _) => match &s.previous {
            Some(previous) => format!(
                "stored in {} (the previous file kept as {})",
                s.path.display(),
                previous.display()
            ),
            None => format!("stored in {} (a new file)", s.path.display()),
        },
        (None, Some(path)) => format!("not stored (--dry-run): {} unchanged", path.display()),
        (None, None) => "not stored: no --rig-config".into(),
    };
    write_out(&format!("{result}\ncommissioned: {stored}\n"))
}

#[allow(clippy::print_stderr)]
fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Commission(args) => match run_commission(&args) {
            Ok(code) => ExitCode::from(code),
            Err(e) => {
                eprintln!("cdcr-rig commission: {e}");
                ExitCode::from(2)
            }
        },
        Command::Probe(args) => match run_probe(&args) {
            Ok(code) => ExitCode::from(code),
            Err(e) => {
                eprintln!("cdcr-rig probe: {e}");
                ExitCode::from(2)
            }
        },
    }
}
