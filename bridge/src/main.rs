//! The `cdcr-bridge` binary: flags, the token, logging, and a clean stop on Ctrl-C.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use cdcr_bridge::lease::{STRONG_TOKEN_BITS, Token};
use cdcr_bridge::rig_select::{RigOptions, open_rig};
use cdcr_bridge::runlog::{Retention, parse_size};
use cdcr_bridge::{Bridge, BridgeConfig};
use clap::Parser;

/// The environment variable that can hold the operator token.
const TOKEN_ENV: &str = "CDCR_BRIDGE_TOKEN";

/// Serve the cdcr page and drive a rig over a WebSocket: one operator, many viewers.
#[derive(Debug, Parser)]
#[command(name = "cdcr-bridge", version)]
struct Args {
    /// The rig: sim, plant, socketcan:IFACE[,IMU_IFACE], or socketcand:HOST:PORT:BUS[,IMU_BUS]
    /// (docs/rig.md).
    #[arg(long, default_value = "sim")]
    rig: String,
    /// The rig's configuration as JSON (servo protocol and ids, spools, IMU identifiers,
    /// estimator; docs/rig.md). Default: the lab rig.
    #[arg(long)]
    rig_config: Option<PathBuf>,
    /// Address to listen on. Loopback by default: anything else lets the network in.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: SocketAddr,
    /// Read the operator token from this file (else $CDCR_BRIDGE_TOKEN, else a random one is
    /// generated and printed).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// The run log (SQLite).
    #[arg(long, default_value = "cdcr-runs.sqlite")]
    db: PathBuf,
    /// Keep only the newest N runs of the run log (at start-up and after each run the oldest
    /// are deleted; the newest and a run in progress never). Default: every run.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    keep_runs: Option<u64>,
    /// Keep the run log's data under SIZE bytes, deleting the oldest runs: a number with K, M,
    /// G, T (powers of 1024) or KB, MB, GB, TB (powers of 1000), e.g. 500M. Default: no limit.
    #[arg(long, value_name = "SIZE", value_parser = parse_size)]
    max_db_size: Option<u64>,
    /// Stop the rig and release the lease when the operator is silent this long, ms.
    #[arg(long, default_value_t = 300)]
    heartbeat_timeout_ms: u64,
    /// The built page to serve at / (web/ with web/pkg built by scripts/wasm-bundle.sh).
    #[arg(long, default_value = "web")]
    web_dir: PathBuf,
    /// Telemetry publishing rate (and each client's highest), Hz.
    #[arg(long, default_value_t = 50.0)]
    telemetry_hz: f64,
    /// Control period when no experiment runs, ms.
    #[arg(long, default_value_t = 20.0)]
    idle_period_ms: f64,
    /// Seed of the simulated rig's noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run the control loop under SCHED_FIFO at this priority (1-99; needs root or
    /// CAP_SYS_NICE).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    realtime_priority: Option<u8>,
    /// Kernel send buffer per connection, bytes (default: the system's).
    #[arg(long)]
    tcp_send_buffer: Option<usize>,
    /// Another origin whose pages may open the WebSocket (e.g. https://lab.example.org);
    /// the bridge's own page always may. Repeatable.
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    allow_origins: Vec<String>,
    /// A host name the bridge answers to besides IP addresses and localhost (for a 0.0.0.0
    /// bind reached by name, e.g. lab-pc.local). Repeatable.
    #[arg(long = "allow-host", value_name = "NAME")]
    allow_hosts: Vec<String>,
    /// After 5 wrong tokens from an address, refuse its token attempts this long, s.
    #[arg(long, default_value_t = 60)]
    token_lockout_s: u64,
    /// Connections at once, in all (default: 512, or fewer under a low open-file limit).
    #[arg(long)]
    max_connections: Option<usize>,
    /// Connections at once from one address.
    #[arg(long, default_value_t = 64)]
    max_per_peer: usize,
    /// Longest wait for a request's headers (and for a TLS handshake), ms.
    #[arg(long, default_value_t = 5000)]
    header_timeout_ms: u64,
    /// PEM certificate chain: serve https:// and wss:// (with --tls-key).
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// The class code viewers need on a non-loopback bind (shared as ?code= in the link);
    /// default: a generated one, printed. Ignored on a loopback bind.
    #[arg(long)]
    viewer_token: Option<String>,
}

fn token(args: &Args) -> Result<(Token, &'static str), String> {
    if let Some(path) = &args.token_file {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read the token file {}: {e}", path.display()))?;
        return Token::new(&text)
            .map(|t| (t, "from the token file"))
            .map_err(|e| e.to_string());
    }
    if let Ok(text) = std::env::var(TOKEN_ENV) {
        return Token::new(&text)
            .map(|t| (t, "from $CDCR_BRIDGE_TOKEN"))
            .map_err(|e| format!("{TOKEN_ENV}: {e}"));
    }
    Token::generate()
        .map(|t| (t, "generated"))
        .map_err(|e| e.to_string())
}

#[allow(clippy::print_stdout, clippy::print_stderr)]
async fn serve(args: Args) -> Result<(), String> {
    let (token, source) = token(&args)?;
    let network = !args.bind.ip().is_loopback();
    if source != "generated" && token.entropy_bits() < STRONG_TOKEN_BITS {
        let message = format!(
            "the operator token ({source}) has about {:.0} bits of entropy, under the {STRONG_TOKEN_BITS:.0} of a generated one",
            token.entropy_bits()
        );
        if network {
            return Err(format!(
                "{message}: refused on a network bind ({}); use a longer random token, e.g. `openssl rand -hex 16`",
                args.bind
            ));
        }
        tracing::warn!("{message}: acceptable on loopback only");
    }
    let rig_config: Option<cdcr_rig::select::RigConfig> = match &args.rig_config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            Some(serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?)
        }
        None => None,
    };
    let commission = rig_config
        .as_ref()
        .map(|c| c.commission.clone())
        .unwrap_or_default();
    let rig = open_rig(
        &args.rig,
        &RigOptions {
            seed: args.seed,
            config: rig_config,
        },
    )
    .map_err(|e| e.to_string())?;
    if !(args.idle_period_ms.is_finite() && args.idle_period_ms > 0.0) {
        return Err(format!(
            "--idle-period-ms {} must be positive",
            args.idle_period_ms
        ));
    }
    let mut config = BridgeConfig::new(token.clone());
    config.bind = args.bind;
    config.db = args.db.clone();
    config.retention = Retention {
        keep_runs: args.keep_runs,
        max_bytes: args.max_db_size,
    };
    config.web_dir = Some(args.web_dir.clone());
    config.heartbeat_timeout = Duration::from_millis(args.heartbeat_timeout_ms);
    config.telemetry_hz = args.telemetry_hz;
    config.control.idle_period = args.idle_period_ms / 1e3;
    config.control.realtime_priority = args.realtime_priority;
    config.control.commission = commission;
    config.control.rig_config_path = args.rig_config.clone();
    config.tcp_send_buffer = args.tcp_send_buffer;
    config.allow_origins = args.allow_origins.clone();
    config.allow_hosts = args.allow_hosts.clone();
    config.token_lockout = Duration::from_secs(args.token_lockout_s);
    if let Some(n) = args.max_connections {
        config.limits.max_connections = n.max(2);
    }
    config.limits.max_per_peer = args.max_per_peer.max(1);
    config.limits.header_timeout = Duration::from_millis(args.header_timeout_ms.max(100));
    config.limits.handshake_timeout = config.limits.header_timeout;
    config.tls = args.tls_cert.clone().zip(args.tls_key.clone());
    let viewer_code = if network {
        Some(match &args.viewer_token {
            Some(code) => Token::new(code).map_err(|e| format!("--viewer-token: {e}"))?,
            None => Token::generate().map_err(|e| e.to_string())?,
        })
    } else {
        None
    };
    config.viewer_code = viewer_code.clone();
    if network && config.tls.is_none() {
        tracing::warn!(
            "listening on {} without TLS: the token and the class code cross the network in \
             clear; give --tls-cert and --tls-key",
            args.bind
        );
    }
    let bridge = Bridge::start(config, rig)
        .await
        .map_err(|e| e.to_string())?;
    let addr = bridge.local_addr();
    let scheme = if args.tls_cert.is_some() {
        "https"
    } else {
        "http"
    };
    println!(
        "cdcr-bridge: rig {} on {scheme}://{addr}/ , run log {}",
        args.rig,
        args.db.display()
    );
    if source == "generated" {
        println!("operator token (generated): {}", token.secret());
        match &viewer_code {
            Some(code) => println!(
                "operator URL: {scheme}://{addr}/?code={}&token={}",
                code.secret(),
                token.secret()
            ),
            None => println!("operator URL: {scheme}://{addr}/?token={}", token.secret()),
        }
    } else {
        println!("operator token {source}");
    }
    if let Some(code) = &viewer_code {
        println!(
            "class link (watch and e-stop): {scheme}://{addr}/?code={}",
            code.secret()
        );
    }
    let signal = stop_signal().await;
    println!("cdcr-bridge: {signal}: stopping the rig and closing the run log");
    // A second signal while stopping: out at once (the drives' own heartbeat consumers, where
    // they have one, stop them).
    tokio::select! {
        () = bridge.shutdown() => {}
        second = stop_signal() => {
            eprintln!("cdcr-bridge: {second} again: exiting now");
            std::process::exit(130);
        }
    }
    Ok(())
}

/// Waits for SIGINT (Ctrl-C) or SIGTERM; returns its name.
#[allow(clippy::print_stderr)]
async fn stop_signal() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => tokio::select! {
                _ = tokio::signal::ctrl_c() => "SIGINT",
                _ = term.recv() => "SIGTERM",
            },
            Err(e) => {
                eprintln!("cdcr-bridge: cannot watch SIGTERM ({e}); Ctrl-C still stops it");
                let _ = tokio::signal::ctrl_c().await;
                "SIGINT"
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        "Ctrl-C"
    }
}

#[allow(clippy::print_stderr)]
fn main() -> ExitCode {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cdcr-bridge: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(serve(args)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cdcr-bridge: {e}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retention_flags_parse() {
        let args = Args::try_parse_from(["cdcr-bridge", "--keep-runs", "3", "--max-db-size", "2G"])
            .unwrap();
        assert_eq!(args.keep_runs, Some(3));
        assert_eq!(args.max_db_size, Some(2 * 1024 * 1024 * 1024));
        let args = Args::try_parse_from(["cdcr-bridge", "--max-db-size", "500MB"]).unwrap();
        assert_eq!(args.max_db_size, Some(500_000_000));
        let args = Args::try_parse_from(["cdcr-bridge"]).unwrap();
        assert_eq!((args.keep_runs, args.max_db_size), (None, None));
        for bad in [
            ["--max-db-size", "2X"],
            ["--max-db-size", "1.5G"],
            ["--max-db-size", "0"],
            ["--keep-runs", "0"],
        ] {
            let e = Args::try_parse_from(["cdcr-bridge", bad[0], bad[1]]).unwrap_err();
            assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation, "{bad:?}");
        }
    }
}
