//! The `ustar` command line: turns raw flags into validated settings, then runs one
//! subcommand. Library errors are typed (`thiserror`); only this binary uses `anyhow`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cmd;

/// Tells, flight by flight, whether a learned fixed-wing dynamics model predicts a real
/// aircraft better than Persistence, how far it drifts recursively, and whether its
/// uncertainty can be trusted.
#[derive(Parser)]
#[command(name = "ustar", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replay flights one-step and recursively against Persistence and write reports.
    Replay(cmd::replay::Args),
    /// Import PX4 ULog files or ulog2csv folders into 50 Hz episodes.
    Import(cmd::import::Args),
    /// Run the model live beside a vehicle over MAVLink (or a recorded .tlog).
    Shadow(cmd::shadow::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Replay(a) => cmd::replay::run(a),
        Command::Import(a) => cmd::import::run(a),
        Command::Shadow(a) => cmd::shadow::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("ustar: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
