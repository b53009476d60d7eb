//! `ustar replay`: validate the flags, load the checkpoints and expand the inputs, replay
//! every file with every checkpoint one-step and recursively against Persistence
//! (`ustar::batch`: skip-and-continue, `--cache`, `--shard`), write the four reports (or a
//! shard part) and print the summary table; the first checkpoint's diagnostics
//! (`ustar::diagnose`) join the report when the per-sample series are at hand.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};

use ustar::batch::{self, part, BatchOptions, Checkpoint, FileResult};
use ustar::diagnose::wind::WindPerturbation;
use ustar::model::Model;
use ustar::replay::input::read_inputs;
use ustar::replay::{ReplayOptions, ReplayResult};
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
    /// Checkpoint folder holding model.safetensors and model.json, or a folder of such
    /// folders. Repeat to compare checkpoints on the same windows (the report then opens
    /// with the comparison). Default: models/e5-default.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_MODEL)]
    pub model: Vec<PathBuf>,
    /// Replay an ensemble of checkpoints instead of --model: a checkpoint folder, or a
    /// folder whose sub-folders are checkpoints (all of them); repeatable. One-step: the
    /// mixture of the members' Gaussians; rollout: the members' rollouts, mean and SD
    /// (docs/metrics.md). Default: none.
    #[arg(long, value_name = "DIR")]
    pub ensemble: Vec<PathBuf>,
    /// Output folder for flights.csv, report.json, report.md and report.html (created if
    /// missing; existing reports there are replaced); with --shard, the folder the part
    /// file part-I-of-N.json is written to.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_OUT)]
    pub out: PathBuf,
    /// Skip the recursive rollout (one-step metrics only). Default: run it.
    #[arg(long)]
    pub no_rollout: bool,
    /// Worker threads. Default: RAYON_NUM_THREADS, else one per core.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Episode CSVs, PX4 .ulg logs, ulog2csv folders, or folders walked recursively for
    /// all of them (sorted by path). Default: the bundled sample flights in data/samples/.
    #[arg(value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// Print report.json on stdout (the text summary goes to stderr).
    #[arg(long)]
    pub json: bool,
    /// Keep each file's results per checkpoint in DIR, keyed by the checkpoint's SHA-256,
    /// the input's SHA-256 and the options: a rerun or an extended batch computes only
    /// what is new. Default: no cache.
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// Replay only shard I of N (every N-th input file from the I-th) and write
    /// part-I-of-N.json into --out, for `ustar report merge`. Default: everything, reports.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Skip the diagnostics (training envelope, noise floor, regimes, gate). Default: run them.
    #[arg(long)]
    pub no_diagnostics: bool,
    /// Also rerun with the recorded wind perturbed at every graded severity (bias 1/2/4 m/s,
    /// noise 0.5/1/2 m/s, delay 0.2/0.5/1 s, scale 0.5/1.5, zero). Default: off.
    #[arg(long)]
    pub wind_sweep: bool,
    /// Also rerun with one wind perturbation, e.g. `bias=2,noise=1,delay=0.5`, `scale=1.5`
    /// or `zero` (repeatable). Default: none.
    #[arg(long, value_name = "SPEC")]
    pub wind: Vec<String>,
    /// Seed of the wind perturbations' random bias directions and noise. Default: 42.
    #[arg(long, value_name = "N", default_value_t = 42)]
    pub wind_seed: u64,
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
    /// The Monte Carlo rollout.
    #[command(flatten)]
    pub mc: super::calibrate::McArgs,
    /// Float type of the GRU encoder, one-step and rollout: f64 (the parity reference)
    /// or f32 (faster; one-step metrics within 1e-4 relative). Heads, physics and
    /// integration stay float64. Default: f64.
    #[arg(long, value_name = "P", default_value = "f64", value_parser = ["f64", "f32"])]
    pub precision: String,
}

/// Exit status when some input gave no flight: a named INPUT, or a file found in a folder
/// that could not be used (reports still written for the rest).
pub const EXIT_INPUT_SKIPPED: u8 = 4;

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

/// The checkpoint folders of one `--model` argument: the folder itself when it holds
/// model.json or is a switch, else its sub-folders that are either (sorted); none: the
/// folder as given (the check that follows names what is missing).
fn checkpoint_dirs(dir: &Path) -> Vec<PathBuf> {
    let one = |d: &Path| d.join("model.json").exists() || ustar::model::switch::is_switch(d);
    if one(dir) || !dir.is_dir() {
        return vec![dir.to_path_buf()];
    }
    let mut subs: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.is_dir() && one(p))
                .collect()
        })
        .unwrap_or_default();
    subs.sort();
    if subs.is_empty() {
        vec![dir.to_path_buf()]
    } else {
        subs
    }
}

/// Checks one checkpoint folder before anything is loaded.
fn check_model_dir(model_dir: &Path, given: bool) -> anyhow::Result<()> {
    if !model_dir.is_dir() {
        bail!(
            "--model {}: no such checkpoint folder (expected model.safetensors and model.json in it){}",
            model_dir.display(),
            if given { "" } else { "; train and export one (README) or pass --model DIR" }
        );
    }
    for f in ["model.safetensors", "model.json"] {
        if let Some(why) = ustar_episode::paths::not_a_regular_file(&model_dir.join(f)) {
            bail!("--model {}: {f} {why}", model_dir.display());
        }
    }
    Ok(())
}

/// The progress bar over input files: count, elapsed, ETA and the current file.
pub fn file_bar(n: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "  {bar:40} {pos}/{len} files  {elapsed_precise}  ETA {eta_precise}  {msg}",
        )
        .expect("valid progress template"),
    );
    bar
}

/// Runs `ustar replay`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut model_dirs = Vec::new();
    let mut member_dirs = Vec::new();
    for m in &args.ensemble {
        for d in checkpoint_dirs(m) {
            if ustar::model::switch::is_switch(&d) {
                bail!("--ensemble {}: {} is a switch, not a checkpoint to mix; name its experts ({}/nominal, {}/robust) or replay it with --model", m.display(), d.display(), d.display(), d.display());
            }
            check_model_dir(&d, true).with_context(|| format!("--ensemble {}", m.display()))?;
            member_dirs.push(d);
        }
    }
    if !member_dirs.is_empty() {
        if args.model.iter().any(|m| m != Path::new(DEFAULT_MODEL)) {
            bail!("--ensemble replaces --model: give one or the other");
        }
        if args.calibration.is_some()
            || args.adaptive
            || args.mc.rollout_samples.is_some()
            || args.cache.is_some()
            || args.shard.is_some()
        {
            bail!("--ensemble does not combine with --calibration, --adaptive, --rollout-samples, --cache or --shard in this version");
        }
    }
    for m in args.model.iter().filter(|_| member_dirs.is_empty()) {
        let given = m != Path::new(DEFAULT_MODEL);
        for d in checkpoint_dirs(&resolve_default(m, given)) {
            // A switch folder is checked by its loader (both experts and the rule).
            if !ustar::model::switch::is_switch(&d) {
                check_model_dir(&d, given)?;
            }
            model_dirs.push(d);
        }
    }
    if let Some(d) = model_dirs
        .iter()
        .find(|d| ustar::model::switch::is_switch(d))
    {
        if args.calibration.is_some()
            || args.adaptive
            || args.mc.rollout_samples.is_some()
            || args.cache.is_some()
            || args.shard.is_some()
            || !args.wind.is_empty()
            || args.wind_sweep
        {
            bail!("--model {}: a switch does not combine with --calibration, --adaptive, --rollout-samples, --cache, --shard, --wind or --wind-sweep in this version", d.display());
        }
    }
    let inputs: Vec<PathBuf> = if args.inputs.is_empty() {
        vec![resolve_default(Path::new(DEFAULT_INPUT), false)]
    } else {
        args.inputs.clone()
    };
    let shard = args
        .shard
        .as_deref()
        .map(batch::parse_shard)
        .transpose()
        .map_err(anyhow::Error::msg)?;

    // Validate everything before any work.
    for p in &inputs {
        if let Some(why) = ustar_episode::paths::unresolvable(p) {
            bail!("input {}: {why}", p.display());
        }
    }
    let mut wind_runs: Vec<(&'static str, f64, WindPerturbation)> = Vec::new();
    for spec in &args.wind {
        let p = WindPerturbation::parse(spec)?;
        wind_runs.push(("custom", 0.0, p));
    }
    if args.wind_sweep {
        wind_runs.extend(ustar::diagnose::wind::sweep());
    }
    if !wind_runs.is_empty() && args.no_diagnostics {
        bail!("--wind/--wind-sweep need the diagnostics; drop --no-diagnostics");
    }
    if !wind_runs.is_empty() && (args.cache.is_some() || args.shard.is_some()) {
        bail!("--wind/--wind-sweep rerun the flights from their samples, which --cache and --shard do not keep; drop them for a wind sweep");
    }
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {}: exists and is not a folder", args.out.display());
    }
    if let Some(c) = &args.cache {
        if c.exists() && !c.is_dir() {
            bail!("--cache {}: exists and is not a folder", c.display());
        }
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
    // Shards of one batch share --out (each writes its own part file): no lock.
    let _lock = match shard {
        None => {
            let l = ustar_episode::atomic::DirLock::acquire(&args.out)
                .with_context(|| format!("--out {}", args.out.display()))?;
            ustar::report::publish::check_out_folder(&args.out)?;
            Some(l)
        }
        Some(_) => None,
    };

    // A switch replays as its nominal expert, the switch riding along per checkpoint.
    let mut models = Vec::new();
    let mut switches = Vec::new();
    for d in model_dirs.iter().chain(&member_dirs) {
        let (mut model, switch) = if ustar::model::switch::is_switch(d) {
            let sw = ustar::model::switch::Switch::load(d)
                .with_context(|| format!("loading the switch {}", d.display()))?;
            (sw.nominal().clone(), Some(sw))
        } else {
            let m = Model::load(d)
                .with_context(|| format!("loading the checkpoint {}", d.display()))?;
            (m, None)
        };
        let switch = switch.map(|mut sw| {
            if args.precision == "f32" {
                sw.set_precision(ustar::model::Precision::F32);
            }
            std::sync::Arc::new(sw)
        });
        if args.precision == "f32" {
            model.set_precision(ustar::model::Precision::F32);
        }
        ustar::replay::check_model_dt(&model)
            .with_context(|| format!("--model {}", d.display()))?;
        models.push(model);
        switches.push(switch);
    }
    // An ensemble replays as its first member carrying the ensemble in the options.
    let ensemble = if member_dirs.is_empty() {
        None
    } else {
        let e = ustar::model::ensemble::Ensemble::new(std::mem::take(&mut models))?;
        models.push(e.members()[0].clone());
        switches.truncate(1);
        Some(std::sync::Arc::new(e))
    };
    let mut checkpoints: Vec<Checkpoint> = models.iter().map(Checkpoint::of).collect();
    if let Some(e) = &ensemble {
        checkpoints[0].info.ensemble = Some(e.member_infos());
        eprintln!(
            "ustar replay: ensemble of {} member(s); the diagnostics are the first member's",
            e.members().len()
        );
    }
    for (c, sw) in checkpoints.iter_mut().zip(&switches) {
        let Some(sw) = sw else { continue };
        let i = sw.info();
        c.info.name = i.name.clone();
        c.info.dir = i.dir.clone();
        c.info.switch = Some(i.clone());
        eprintln!(
            "ustar replay: switch {}: nominal expert {}, robust expert {}, threshold {:.4}",
            i.name, i.nominal.name, i.robust.name, i.threshold
        );
    }
    let first_is_switch = switches.first().is_some_and(Option::is_some);
    if first_is_switch && !args.no_diagnostics {
        eprintln!("ustar replay: the diagnostics are not computed when the first --model is a switch (its flights have two checkpoints) in this version");
    }
    let infos: Vec<_> = checkpoints.iter().map(|c| c.info.clone()).collect();
    ustar::report::compare::check_same_windows(&infos)?;
    let files = ustar::replay::input::expand(&inputs).context("reading the flights")?;
    let todo = batch::shard_files(&files, shard);
    let intervals =
        args.calibration.is_some() || args.adaptive || args.mc.rollout_samples.is_some();
    if intervals && models.len() > 1 {
        bail!("--calibration, --adaptive and --rollout-samples apply to one checkpoint: give one --model");
    }
    if intervals && (args.cache.is_some() || shard.is_some()) {
        bail!("--calibration, --adaptive and --rollout-samples are not kept by --cache or --shard parts: drop those for interval runs");
    }
    let settings = super::calibrate::interval_settings(
        &models[0],
        args.calibration.as_deref(),
        args.adaptive,
        args.gamma,
        args.mc.rollout_samples,
        args.mc.seed,
        !args.no_rollout,
    )?;
    let opts = BatchOptions {
        replay: ReplayOptions {
            rollout: !args.no_rollout,
            keep_traces: shard.is_none(),
            calibration: settings.calibration,
            adaptive: settings.adaptive,
            mc: settings.mc,
            ensemble,
            switch: None,
        },
        switches: switches.clone(),
        cache: args.cache.clone(),
        several: files.len() > 1,
    };
    let names: Vec<String> = models
        .iter()
        .zip(&switches)
        .map(|(m, sw)| match sw {
            Some(sw) => format!("switch {}", sw.info().name),
            None => format!("{} ({})", m.card().name, m.card().variant.as_str()),
        })
        .collect();
    eprintln!(
        "ustar replay: {} on {} input file(s){}{}",
        names.join(", "),
        todo.len(),
        match shard {
            Some((i, n)) => format!(" (shard {i}/{n} of {})", files.len()),
            None => String::new(),
        },
        if opts.replay.rollout {
            ", one-step and recursive rollout"
        } else {
            ", one-step only"
        }
    );
    let bar = file_bar(todo.len());
    let started = Instant::now();
    let done = batch::replay_files(&models, &todo, &opts, &|f: &FileResult| {
        bar.set_message(f.source.display().to_string());
        bar.inc(1);
    });
    bar.finish_and_clear();
    let done = done.context("reading the flights")?;
    let secs = started.elapsed().as_secs_f64();
    let from_cache = done.iter().filter(|f| f.cached).count();
    let flights: usize = done.iter().map(|f| f.flights[0].len()).sum();
    let timing = format!("Replayed in {secs:.2} s.");
    if opts.cache.is_some() {
        eprintln!(
            "ustar replay: {flights} flight(s) from {} file(s) in {secs:.2} s; --cache: {from_cache} file(s) from the cache, {} computed",
            done.len(),
            done.len() - from_cache
        );
    }
    let min_samples = batch::min_samples(&models);
    let b = part::Batch {
        inputs: inputs.clone(),
        inputs_named: !args.inputs.is_empty(),
        files_total: files.len(),
        rollout: opts.replay.rollout,
        min_samples,
        checkpoints,
        shards: shard.map_or(1, |s| s.1),
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        calibration_sha256: opts.replay.calibration.as_ref().map(|c| c.sha256.clone()),
    };
    if let Some((i, n)) = shard {
        if !args.no_diagnostics {
            eprintln!("ustar replay: diagnostics not computed for a shard part (parts keep no per-sample series); `ustar report merge` writes the report of a --no-diagnostics run");
        }
        let skipped = batch::files_without_flight(&done).len();
        let p = part::Part {
            format: part::PART_FORMAT.into(),
            version: part::PART_VERSION,
            shard: i,
            batch: b,
            files: done,
        };
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("--out {}", args.out.display()))?;
        let path = args.out.join(part::part_name(i, n));
        let bytes = serde_json::to_vec(&p).context("serialising the part")?;
        ustar_episode::atomic::write_atomic(&path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("{timing}\nPart: {}", path.display());
        if skipped > 0 {
            println!("{skipped} input file(s) of this shard gave no flight (see the part's warnings); exit status {EXIT_INPUT_SKIPPED}");
            return Ok(ExitCode::from(EXIT_INPUT_SKIPPED));
        }
        return Ok(ExitCode::SUCCESS);
    }
    // The diagnostics need each flight's per-sample outputs, which cached files and shard
    // parts do not carry: with --cache or --shard they are not computed (said on stderr).
    // A switch's flights have two checkpoints; the diagnostics read one (said above).
    let diag =
        (!args.no_diagnostics && args.cache.is_none() && !first_is_switch).then(|| Diagnostics {
            model: &models[0],
            inputs: &inputs,
            wind_runs,
            wind_seed: args.wind_seed,
        });
    if !args.no_diagnostics && diag.is_none() && !first_is_switch {
        eprintln!("ustar replay: diagnostics not computed with --cache (the cache keeps no per-sample series); run without it for them");
    }
    publish(&args.out, &b, &done, args.json, &timing, diag.as_ref())
}

/// Adds the diagnostics (and the wind reruns) of the first checkpoint to a report: they
/// need every flight's samples and per-sample outputs, so the inputs are read again and
/// matched to the replayed flights.
pub struct Diagnostics<'a> {
    /// The first checkpoint.
    pub model: &'a Model,
    /// INPUT arguments.
    pub inputs: &'a [PathBuf],
    /// Wind perturbations to rerun (empty: none).
    pub wind_runs: Vec<(&'static str, f64, WindPerturbation)>,
    /// Seed of the wind perturbations.
    pub wind_seed: u64,
}

impl Diagnostics<'_> {
    fn attach(
        &self,
        report: &mut Report,
        result: &ReplayResult,
        rollout: bool,
    ) -> anyhow::Result<()> {
        let t = Instant::now();
        let read = read_inputs(self.inputs, self.model.history().saturating_add(1))
            .context("reading the flights for the diagnostics")?;
        // the replayed flights, in their order (each matched by file, episode and start time)
        let mut pool: Vec<Option<ustar::replay::input::InputFlight>> =
            read.flights.into_iter().map(Some).collect();
        let mut flights = Vec::with_capacity(result.flights.len());
        for f in &result.flights {
            let k = pool.iter().position(|c| {
                c.as_ref().is_some_and(|c| {
                    c.source == f.source
                        && c.episode.id == f.episode_id
                        && c.episode.t.first().copied() == Some(f.t_range.0)
                })
            });
            match k.and_then(|k| pool[k].take()) {
                Some(x) => flights.push(x),
                None => anyhow::bail!(
                    "{}: the flight {} changed while it was replayed; diagnostics not computed",
                    f.source.display(),
                    f.name
                ),
            }
        }
        let inputs = ustar::replay::input::Inputs {
            flights,
            warnings: Vec::new(),
        };
        report.attach_diagnostics(ustar::diagnose::diagnose(self.model, &inputs, result));
        eprintln!("  diagnostics in {:.2} s", t.elapsed().as_secs_f64());
        if !self.wind_runs.is_empty() {
            let t = Instant::now();
            let (f, p) = ustar::diagnose::wind::run(
                self.model,
                &inputs,
                &self.wind_runs,
                rollout,
                self.wind_seed,
            );
            report.attach_wind_sweep(f, p);
            eprintln!(
                "  wind sensitivity ({} reruns) in {:.2} s",
                self.wind_runs.len(),
                t.elapsed().as_secs_f64()
            );
        }
        Ok(())
    }
}

/// Writes the four reports of a whole batch and prints the summary; shared by `ustar
/// replay` and `ustar report merge`. Exit status 4 when some input gave no flight.
pub fn publish(
    out: &Path,
    b: &part::Batch,
    files: &[FileResult],
    json: bool,
    timing: &str,
    diagnostics: Option<&Diagnostics<'_>>,
) -> anyhow::Result<ExitCode> {
    let mut results =
        batch::assemble(&b.checkpoints, files, b.min_samples).context("reading the flights")?;
    results[0].calibration_sha256 = b.calibration_sha256.clone();
    let mut report = batch::build_report(&b.checkpoints, &b.inputs, &results, b.rollout);
    if let Some(d) = diagnostics {
        d.attach(&mut report, &results[0], b.rollout)?;
    }
    let paths = write_all(out, &report, &results[0]).context("writing the reports")?;
    let mut text = console_summary(&report);
    text.push_str(&format!("{timing} Reports:\n"));
    for p in &paths {
        text.push_str(&format!("  {}\n", p.display()));
    }
    // Named inputs that gave no flight, then files found in folders that gave none.
    let mut skipped: Vec<PathBuf> = Vec::new();
    if b.inputs_named {
        for p in &b.inputs {
            if !results[0].flights.iter().any(|f| f.source.starts_with(p)) {
                skipped.push(p.clone());
            }
        }
    }
    for f in batch::files_without_flight(files) {
        if !skipped.iter().any(|s| f.source.starts_with(s)) {
            skipped.push(f.source.clone());
        }
    }
    let samples: usize = results[0].flights.iter().map(|f| f.samples).sum();
    eprintln!(
        "ustar replay: {} flight(s), {samples} samples, {} input(s) skipped",
        results[0].flights.len(),
        skipped.len()
    );
    for p in &skipped {
        text.push_str(&format!(
            "skipped input: {} gave no flight (see the input warnings); exit status {EXIT_INPUT_SKIPPED}\n",
            p.display()
        ));
    }
    if json {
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
