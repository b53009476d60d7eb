//! `ustar report merge PARTS... --out DIR`: the shard parts of one batch
//! (`ustar replay --shard I/N`) merged into the report set one run over all inputs writes.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;

use ustar::batch::part;

/// Subcommands of `ustar report`.
#[derive(clap::Subcommand, Debug)]
pub enum Sub {
    /// Merge the parts of `ustar replay --shard I/N` into one report set.
    #[command(after_help = "Examples:
  ustar report merge parts/ --out reports/all
  ustar report merge parts/part-1-of-2.json parts/part-2-of-2.json --out reports/all --json

Exit status: 0 merged; 2 error (parts of different batches, a file in two parts, a shard missing; nothing written); 4 some input gave no flight.")]
    Merge(MergeArgs),
}

/// Flags of `ustar report merge`.
#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// Part files (part-I-of-N.json) or folders holding them; every shard of the batch,
    /// each once.
    #[arg(value_name = "PARTS", required = true)]
    pub parts: Vec<PathBuf>,
    /// Output folder for the reports (as `ustar replay --out`).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print report.json on stdout (the text summary goes to stderr).
    #[arg(long)]
    pub json: bool,
}

/// Runs `ustar report SUB`.
pub fn run(sub: Sub) -> anyhow::Result<ExitCode> {
    match sub {
        Sub::Merge(a) => merge(a),
    }
}

fn merge(a: MergeArgs) -> anyhow::Result<ExitCode> {
    if a.out.exists() && !a.out.is_dir() {
        anyhow::bail!("--out {}: exists and is not a folder", a.out.display());
    }
    let _lock = ustar_episode::atomic::DirLock::acquire(&a.out)
        .with_context(|| format!("--out {}", a.out.display()))?;
    ustar::report::publish::check_out_folder(&a.out)?;
    let started = Instant::now();
    let paths = part::find_parts(&a.parts)?;
    let (batch, files) = part::merge(&paths)?;
    let flights: usize = files.iter().map(|f| f.flights[0].len()).sum();
    let timing = format!(
        "Merged {} part(s): {flights} flight(s) from {} file(s) in {:.2} s.",
        paths.len(),
        files.len(),
        started.elapsed().as_secs_f64()
    );
    super::replay::publish(&a.out, &batch, &files, a.json, &timing, None)
}
