//! `cdcr export`: a run as MCAP (crates/cdcr-mcap), from a CSV or from the bridge's run log.

use std::path::{Path, PathBuf};

use cdcr_mcap::{ExportError, RunRecord, Written};
use clap::Args;

use crate::Failure;

/// Arguments of `cdcr export`.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["csv", "run_log"])))]
pub struct ExportArgs {
    /// Write the run as MCAP (for Foxglove, Lichtblick, PlotJuggler).
    #[arg(long, value_name = "FILE")]
    mcap: PathBuf,
    /// The run's CSV: `cdcr run --csv`'s, or the bridge's `GET /runs/{id}.csv`.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// With --csv: its configuration (`cdcr run --print-config`'s JSON) or the bridge's
    /// `GET /runs/{id}.json`; a bridge run's then gets its prediction.
    #[arg(long, value_name = "FILE", requires = "csv")]
    config: Option<PathBuf>,
    /// The bridge's run log (SQLite, its `--db`), read without the bridge running.
    #[arg(long, value_name = "DB", requires = "run")]
    run_log: Option<PathBuf>,
    /// With --run-log: the run's id (as `GET /runs` lists it).
    #[arg(long, value_name = "ID", requires = "run_log")]
    run: Option<i64>,
    /// Leave out the prediction (the core's simulation of the run's configuration, beside a
    /// rig's run).
    #[arg(long)]
    no_prediction: bool,
}

fn read(path: &Path) -> Result<String, Failure> {
    std::fs::read_to_string(path)
        .map_err(|e| Failure::input(format!("cannot read {}: {e}", path.display())))
}

/// Writes `record` to `path` as MCAP; what was written, as the command's JSON.
///
/// # Errors
/// The file cannot be created or written (exit code 1).
pub fn write_mcap(record: &RunRecord, path: &Path) -> Result<(Written, u64), Failure> {
    let failed = |e: &dyn std::fmt::Display| {
        Failure::runtime(format!("cannot write {}: {e}", path.display()))
    };
    let file = std::fs::File::create(path).map_err(|e| failed(&e))?;
    let mut out = std::io::BufWriter::new(file);
    let written = cdcr_mcap::write(record, &mut out).map_err(|e| failed(&e))?;
    let file = out.into_inner().map_err(|e| failed(&e.into_error()))?;
    file.sync_all().map_err(|e| failed(&e))?;
    let bytes = file.metadata().map_err(|e| failed(&e))?.len();
    Ok((written, bytes))
}

/// Exports the run, returns what was written as JSON.
pub fn export(args: &ExportArgs) -> Result<String, Failure> {
    let input = |e: ExportError| Failure::input(e.to_string());
    let mut record = match (&args.csv, &args.run_log, args.run) {
        (Some(csv), _, _) => {
            let json = args.config.as_deref().map(read).transpose()?;
            cdcr_mcap::from_csv(&read(csv)?, json.as_deref())
                .map_err(|e| Failure::input(format!("{}: {e}", csv.display())))?
        }
        (None, Some(db), Some(id)) => {
            if !db.exists() {
                return Err(Failure::input(format!("no run log at {}", db.display())));
            }
            cdcr_mcap::runlog::read(db, id)
                .map_err(input)?
                .ok_or_else(|| Failure::input(format!("no run {id} in {}", db.display())))?
        }
        _ => return Err(Failure::input("give --csv FILE or --run-log DB --run ID")),
    };
    // A simulated run is its own prediction; a rig's gets the core's beside it.
    let rig_run = record.info.source.starts_with("bridge");
    if rig_run
        && !args.no_prediction
        && let Some(config) = record.config.clone()
    {
        record
            .add_prediction(&config)
            .map_err(|e| Failure::runtime(format!("the prediction failed: {e}")))?;
    }
    let (written, bytes) = write_mcap(&record, &args.mcap)?;
    summary(&args.mcap, &record, &written, bytes)
}

/// The JSON `cdcr export` prints (and `cdcr run --mcap` does not: it prints the metrics).
fn summary(
    path: &Path,
    record: &RunRecord,
    written: &Written,
    bytes: u64,
) -> Result<String, Failure> {
    serde_json::to_string_pretty(&serde_json::json!({
        "file": path.display().to_string(),
        "bytes": bytes,
        "source": record.info.source,
        "samples": record.samples.len(),
        "predicted": record.samples.iter().any(|s| s.predicted.is_some()),
        "messages": written.messages,
        "metadata": written.metadata,
    }))
    .map_err(|e| Failure::runtime(e.to_string()))
}
