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
    #[command(after_help = "Examples:
  ustar replay                                   # models/e5-default on data/samples
  ustar replay --model models/e2-gru flights/    # a folder of episode CSVs
  ustar replay --no-rollout --json log.ulg       # a PX4 log, one-step only, report.json on stdout

  ustar replay --model models/e5-default --model models/e2-gru --model models/e1-physics   # compare checkpoints
  ustar replay --cache target/replay-cache logs/             # a folder walked recursively; reruns compute only what is new
  ustar replay --shard 2/4 --out parts/ logs/                # one shard; then: ustar report merge parts/ --out DIR

Exit status: 0 replayed; 2 error (nothing written); 4 some input gave no flight: an INPUT named on the command line, or a file found in a folder that could not be used (listed in the warnings; reports written for the rest).")]
    Replay(cmd::replay::Args),
    /// Reports from earlier runs: `ustar report merge` (shard parts into one report set).
    #[command(subcommand)]
    Report(cmd::report::Sub),
    /// Import PX4 ULog files or ulog2csv folders into 50 Hz episodes.
    #[command(after_help = "Examples:
  ustar import logs/*.ulg --out episodes/
  ustar import logs/*.ulg --airframe px4_sih_airplane --out episodes/
  ustar import flight.ulg --out episodes/ --threads 2 --json

Exit status: 0 every input imported; 1 some were refused (their summary.json says why); 2 error.")]
    Import(cmd::import::Args),
    /// Calibrate a checkpoint's intervals (split conformal) on calibration flights.
    #[command(after_help = "Examples:
  ustar calibrate --model models/e5-default --out e5.calibration.json data/id_val.csv
  ustar calibrate --model models/e5-default --out e5.calibration.json --rollout-samples 16 data/id_val.csv
  ustar replay --model models/e5-default --calibration e5.calibration.json data/id_test.csv

Exit status: 0 written; 2 error (nothing written).")]
    Calibrate(cmd::calibrate::Args),
    /// Run the model live beside a vehicle over MAVLink (or a recorded .tlog).
    #[command(after_help = "Examples:
  ustar shadow --connect udpin:127.0.0.1:14550 --model models/e5-default --record live.csv
  ustar shadow --connect file:capture.tlog --airframe px4_sih_airplane --model models/e5-default
  ustar shadow --connect file:mission.tlog --model models/e5-default --write-airframe my_plane.toml

Exit status: 0 something scored; 2 error; 3 nothing scored (the reason is printed first: no frames, not a tlog, no controls mapping, vehicle disarmed).")]
    Shadow(cmd::shadow::Args),
    /// Re-identify a checkpoint's physics prior from a vehicle's own flights.
    #[command(after_help = "Examples:
  ustar identify --model models/e5-default --flights a.ulg b.ulg --holdout c.ulg --out models/mine-identified
  ustar identify --model models/e5-default --flights episodes/ --airframe my_plane.toml --out id/ --json

Exit status: 0 written; 2 error (nothing written).")]
    Identify(cmd::identify::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Replay(a) => cmd::replay::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Import(a) => cmd::import::run(a),
        Command::Calibrate(a) => cmd::calibrate::run(a),
        Command::Shadow(a) => cmd::shadow::run(a),
        Command::Identify(a) => cmd::identify::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("ustar: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
