//! `cdcr`: the command line of the cdcr project.
//!
//! ```text
//! cdcr fk --theta RAD --alpha RAD [--length CM]      tip position, JSON
//! cdcr ik --x CM --y CM --z CM [--length CM]         nearest joint state and residual, JSON
//! cdcr run --task T --controller C [--plant P] …     one experiment's metrics, JSON
//! cdcr export --mcap OUT --csv FILE [--config FILE]  a run as MCAP, from a CSV
//! cdcr export --mcap OUT --run-log DB --run ID       …or from the bridge's run log
//! cdcr table [--plant P] [--seeds K]                 the paper's Table 2 beside ours, Markdown
//! cdcr bench                                         time per controller step, Markdown
//! cdcr share --config FILE                           the experiment as a URL query
//! cdcr replay 'URL'                                  run a shared experiment, JSON metrics
//! cdcr figure --task T [--plant P] [--out DIR] …      paths and errors per controller, SVG/PNG
//! cdcr sweep --axis PATH=V1,V2 … --out DIR          a grid of runs in parallel: CSV, JSON, Markdown
//! cdcr sweep merge DIR… --out DIR                   joins the slices of `sweep --shard I/N`
//! ```
//!
//! Bad input gets a one-line error naming the problem and exit code 2.

mod bench;
mod export;
mod figure;
mod kinematics;
mod paper;
mod parallel;
mod run;
mod set;
mod sweep;
mod table;

use std::io::Write;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Cable-driven continuum robot tracking: PCC kinematics, QPSO-MPC and its baselines.
#[derive(Parser)]
#[command(name = "cdcr", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Forward kinematics: the tip position (cm) of a joint state, as JSON {"x","y","z"}.
    Fk(kinematics::FkArgs),
    /// Inverse kinematics from a tip position (cm): the nearest reachable joint state, as JSON
    /// {"theta","alpha"} (rad) with "residual_cm", its distance from the point.
    Ik(kinematics::IkArgs),
    /// Runs one experiment and prints its metrics as JSON.
    Run(Box<run::RunArgs>),
    /// Writes a run as MCAP (for Foxglove, Lichtblick, PlotJuggler) from `cdcr run --csv`'s
    /// CSV, the bridge's `/runs/{id}.csv` and `.json`, or the bridge's run log.
    Export(export::ExportArgs),
    /// Prints the paper's Table 2 and circle simulation beside ours (mean ± std over seeds).
    Table(table::TableArgs),
    /// Prints the time per controller step for each controller and task.
    Bench(bench::BenchArgs),
    /// Prints the URL query that shares an experiment (from a JSON configuration).
    Share(run::ShareArgs),
    /// Runs a shared experiment from its URL (or query) and prints its metrics as JSON.
    Replay(run::ReplayArgs),
    /// Draws a task's tip paths and tracking errors per controller, as SVG and PNG.
    Figure(figure::FigureArgs),
    /// Runs a grid of experiments in parallel (axes × seeds) into CSV, JSON and a Markdown table;
    /// `sweep merge` joins the slices of `--shard` runs.
    Sweep(Box<sweep::SweepArgs>),
}

/// A failure to report: a one-line message and the exit code.
#[derive(Debug)]
pub struct Failure {
    /// What went wrong, naming the problem.
    pub message: String,
    /// 2 for bad input, 1 for anything else.
    pub code: u8,
}

impl Failure {
    /// Bad input (exit code 2).
    pub fn input(message: impl Into<String>) -> Self {
        Self {
            message: message.into(),
            code: 2,
        }
    }

    /// A failure while running (exit code 1).
    pub fn runtime(message: impl Into<String>) -> Self {
        Self {
            message: message.into(),
            code: 1,
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version are not errors; clap's usage errors exit 2.
            let _ = e.print();
            return ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(2));
        }
    };
    let result = match cli.command {
        Command::Fk(args) => kinematics::fk(&args),
        Command::Ik(args) => kinematics::ik(&args),
        Command::Run(args) => run::run(&args),
        Command::Export(args) => export::export(&args),
        Command::Table(args) => table::table(&args),
        Command::Bench(args) => bench::bench(&args),
        Command::Share(args) => run::share(&args),
        Command::Replay(args) => run::replay(&args),
        Command::Figure(args) => figure::figure(&args),
        Command::Sweep(args) => sweep::sweep(&args),
    };
    match result {
        Ok(output) => {
            let mut out = std::io::stdout().lock();
            match writeln!(out, "{output}").and_then(|()| out.flush()) {
                Ok(()) => ExitCode::SUCCESS,
                // A reader that stopped early (`cdcr run … | head`) is not a failure of ours.
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
                Err(e) => {
                    #[allow(clippy::print_stderr)]
                    {
                        eprintln!("error: writing the output: {e}");
                    }
                    ExitCode::from(1)
                }
            }
        }
        Err(failure) => {
            #[allow(clippy::print_stderr)]
            {
                eprintln!("error: {}", failure.message.replace('\n', " "));
            }
            ExitCode::from(failure.code)
        }
    }
}
