//! `ustar replay`: validate the flags, load the checkpoint and the flights, replay them
//! one-step and recursively against Persistence, write the four reports and print the
//! summary table.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};

use ustar::model::Model;
use ustar::replay::{read_inputs, replay, ReplayOptions};
use ustar::report::{console_summary, write_all, Report};

/// Default checkpoint folder.
const DEFAULT_MODEL: &str = "models/e5-default";
/// Default input folder (the bundled sample flights).
const DEFAULT_INPUT: &str = "data/samples";
/// Default output folder.
const DEFAULT_OUT: &str = "reports/latest";

/// Flags of `ustar replay`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Checkpoint folder holding model.safetensors and model.json.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Output folder for flights.csv, report.json, report.md and report.html (created if
    /// missing; existing reports there are replaced).
    #[arg(long, value_name = "DIR", default_value = DEFAULT_OUT)]
    pub out: PathBuf,
    /// Skip the recursive rollout (one-step metrics only). Default: run it.
    #[arg(long)]
    pub no_rollout: bool,
    /// Worker threads. Default: RAYON_NUM_THREADS, else one per core.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Episode CSVs, folders of them (every *.csv and *.ulg inside, sorted), or PX4 .ulg
    /// logs. Default: the bundled sample flights in data/samples/.
    #[arg(value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// Print report.json on stdout (the text summary goes to stderr).
    #[arg(long)]
    pub json: bool,
    /// Calibration file of `ustar calibrate` for this checkpoint: reports the calibrated
    /// intervals beside the raw ones (and the rollout band, with --rollout-samples).
    /// Default: none.
    #[arg(long, value_name = "FILE")]
    pub calibration: Option<PathBuf>,
    /// Adaptive intervals per state on each flight's time-ordered windows (quantile
    /// tracking; docs/metrics.md). Default: off.
    #[arg(long)]
    pub adaptive: bool,
    /// Learning rate of --adaptive on the log score. Default: 0.1.
    #[arg(long, value_name = "G", requires = "adaptive")]
    pub gamma: Option<f64>,
    /// Monte Carlo rollout with N sampled trajectories per flight (needs a log-variance
    /// head): horizon-wise intervals. Default: off.
    #[arg(long, value_name = "N")]
    pub rollout_samples: Option<usize>,
    /// Seed of the Monte Carlo draws. Default: 0.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 0,
        requires = "rollout_samples"
    )]
    pub seed: u64,
}

/// Exit status when an explicitly named INPUT gave no flight (reports still written).
pub const EXIT_INPUT_SKIPPED: u8 = 4;

/// The explicitly named inputs that gave no flight (a file skipped whole, a folder with
/// nothing usable in it).
fn skipped_inputs(named: &[PathBuf], flights: &[ustar::replay::InputFlight]) -> Vec<PathBuf> {
    named
        .iter()
        .filter(|p| !flights.iter().any(|f| f.source.starts_with(p.as_path())))
        .cloned()
        .collect()
}

/// A default path relative to the working directory, else to the source checkout this
/// binary was built from (so `target/release/ustar replay` works from anywhere in it).
fn resolve_default(p: &Path, given: bool) -> PathBuf {
    if given || p.exists() {
        return p.to_path_buf();
    }
    let alt = Path::new(env!("CARGO_MANIFEST_DIR")).join(p);
    if alt.exists() {
        alt
    } else {
        p.to_path_buf()
    }
}

/// Runs `ustar replay`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let model_given = args.model != Path::new(DEFAULT_MODEL);
    let model_dir = resolve_default(&args.model, model_given);
    let inputs: Vec<PathBuf> = if args.inputs.is_empty() {
        vec![resolve_default(Path::new(DEFAULT_INPUT), false)]
    } else {
        args.inputs.clone()
    };

    // Validate everything before any work.
    if !model_dir.is_dir() {
        bail!(
            "--model {}: no such checkpoint folder (expected model.safetensors and model.json in it){}",
            model_dir.display(),
            if model_given { "" } else { "; train and export one (README) or pass --model DIR" }
        );
    }
    for f in ["model.safetensors", "model.json"] {
        if let Some(why) = ustar_episode::paths::not_a_regular_file(&model_dir.join(f)) {
            bail!("--model {}: {f} {why}", model_dir.display());
        }
    }
    for p in &inputs {
        if let Some(why) = ustar_episode::paths::unresolvable(p) {
            bail!("input {}: {why}", p.display());
        }
    }
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {}: exists and is not a folder", args.out.display());
    }
    if let Some(n) = args.threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("--threads: cannot start the worker pool")?;
    }
    // Held until the reports are published: a second run into the same --out fails here.
    let _lock = ustar_episode::atomic::DirLock::acquire(&args.out)
        .with_context(|| format!("--out {}", args.out.display()))?;
    ustar::report::publish::check_out_folder(&args.out)?;

    let model = Model::load(&model_dir).context("loading the checkpoint")?;
    ustar::replay::check_model_dt(&model)
        .with_context(|| format!("--model {}", model_dir.display()))?;
    let settings = super::calibrate::interval_settings(
        &model,
        args.calibration.as_deref(),
        args.adaptive,
        args.gamma,
        args.rollout_samples,
        args.seed,
        !args.no_rollout,
    )?;
    let inputs_read =
        read_inputs(&inputs, model.history().saturating_add(1)).context("reading the flights")?;
    let opts = ReplayOptions {
        rollout: !args.no_rollout,
        keep_traces: true,
        calibration: settings.calibration,
        adaptive: settings.adaptive,
        mc: settings.mc,
    };

    let skipped = if args.inputs.is_empty() {
        Vec::new()
    } else {
        skipped_inputs(&args.inputs, &inputs_read.flights)
    };
    let n = inputs_read.flights.len();
    let samples: usize = inputs_read.flights.iter().map(|f| f.episode.len()).sum();
    eprintln!(
        "ustar replay: {} ({}) on {n} flight(s), {samples} samples, {} input(s) skipped{}",
        model.card().name,
        model.card().variant.as_str(),
        skipped.len(),
        if opts.rollout {
            ", one-step and recursive rollout"
        } else {
            ", one-step only"
        }
    );
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "  {bar:40} {pos}/{len} flights  {elapsed_precise}  {msg}",
        )
        .expect("valid progress template"),
    );
    let started = Instant::now();
    let result = replay(&model, &inputs_read, &opts, &|f| {
        bar.set_message(f.name.clone());
        bar.inc(1);
    });
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();

    let report = Report::new(&model, &inputs, &result, opts.rollout);
    let paths = write_all(&args.out, &report, &result).context("writing the reports")?;
    let mut text = console_summary(&report);
    text.push_str(&format!("Replayed in {secs:.2} s. Reports:\n"));
    for p in &paths {
        text.push_str(&format!("  {}\n", p.display()));
    }
    for p in &skipped {
        text.push_str(&format!(
            "skipped input: {} gave no flight (see the input warnings); exit status {EXIT_INPUT_SKIPPED}\n",
            p.display()
        ));
    }
    if args.json {
        eprint!("{text}");
        println!(
            "{}",
            std::fs::read_to_string(&paths[1])
                .context("reading back report.json")?
                .trim_end()
        );
    } else {
        print!("{text}");
    }
    if !skipped.is_empty() {
        return Ok(ExitCode::from(EXIT_INPUT_SKIPPED));
    }
    Ok(ExitCode::SUCCESS)
}
