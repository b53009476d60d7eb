//! `ustar import`: PX4 ULog files or ulog2csv folders to episode CSVs, many at once.
//!
//! Flags are checked before any log is read. Each input is imported on the rayon pool;
//! each airborne fixed-wing segment becomes `<stem>.<k>.csv` (one episode, `split` =
//! `real`) and each input gets `<stem>.summary.json` (the [`ImportSummary`], or the
//! reason it was refused). Every file is written to a temporary name and renamed.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use ulog_import::{import_path, ImportOptions, ImportSummary, WindSource};

/// Flags of `ustar import`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// `.ulg` files and/or folders of pyulog `ulog2csv` CSVs.
    #[arg(required = true, value_name = "LOG_OR_FOLDER")]
    pub inputs: Vec<PathBuf>,
    /// Output folder (created if absent).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Airframe file (docs/airframe-format.md) over the logs' own CA_SV_CS*/CA_ROTOR*
    /// parameters, or the bare name of one in airframes/ (e.g. px4_sih_airplane).
    #[arg(long, value_name = "FILE")]
    pub airframe: Option<PathBuf>,
    /// Wind estimate: auto (EKF first), airspeed-wind (the paper's), airspeed-sensor,
    /// sideslip, ekf or zero; an explicit source the log lacks refuses the log.
    #[arg(long, default_value = "auto", value_parser = parse_wind)]
    pub wind_source: WindSource,
    /// A gap longer than this (seconds) in a needed topic splits a flight.
    #[arg(
        long,
        default_value_t = 0.5,
        value_name = "SECONDS",
        allow_negative_numbers = true
    )]
    pub gap: f64,
    /// Segments shorter than this (seconds) are skipped.
    #[arg(
        long,
        default_value_t = 2.0,
        value_name = "SECONDS",
        allow_negative_numbers = true
    )]
    pub min_segment: f64,
    /// Seconds trimmed from each end of every segment.
    #[arg(
        long,
        default_value_t = 0.0,
        value_name = "SECONDS",
        allow_negative_numbers = true
    )]
    pub trim: f64,
    /// Worker threads (default: all cores; the old name jobs still works).
    #[arg(long = "threads", alias = "jobs", value_name = "N")]
    pub jobs: Option<usize>,
    /// Print the batch summary (the import-manifest.json content) as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_wind(s: &str) -> Result<WindSource, String> {
    s.parse()
}

/// Input stem used for output names: file stem, or folder name.
fn stem(p: &Path) -> String {
    let s = if p.is_dir() {
        p.file_name()
    } else {
        p.file_stem()
    };
    s.map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "log".into())
}

fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(ustar_episode::atomic::write_atomic(path, bytes)?)
}

enum Outcome {
    Done(Box<ImportSummary>, Vec<PathBuf>, Vec<Option<[f64; 3]>>),
    Failed(String),
}

/// Imports one input into `stage` (the staging folder of `out`, see [`stage_out`]);
/// returned paths name the files as they will be in `out`. The summary lists exactly the
/// segment files written (`files`).
fn import_one(
    input: &Path,
    out: &Path,
    stage: &Path,
    opts: &ImportOptions,
) -> anyhow::Result<Outcome> {
    let st = stem(input);
    let summary_path = stage.join(format!("{st}.summary.json"));
    match import_path(input, opts) {
        Ok(imp) => {
            let mut written = Vec::new();
            let mut names = Vec::new();
            for (k, ep) in imp.episodes.iter().enumerate() {
                let name = format!("{st}.{k}.csv");
                ustar_episode::write_episodes(&stage.join(&name), std::slice::from_ref(ep))?;
                written.push(out.join(&name));
                names.push(name);
            }
            let mut json = serde_json::to_value(&imp.summary)?;
            if let Some(o) = json.as_object_mut() {
                o.insert("files".into(), serde_json::json!(names));
            }
            write_atomic(&summary_path, &serde_json::to_vec_pretty(&json)?)?;
            let winds = imp.episodes.iter().map(mean_wind).collect();
            Ok(Outcome::Done(Box::new(imp.summary), written, winds))
        }
        Err(e) => {
            let msg = e.to_string();
            let json = serde_json::to_vec_pretty(&serde_json::json!({
                "input": input, "status": "refused", "error": msg, "files": [],
            }))?;
            write_atomic(&summary_path, &json)?;
            Ok(Outcome::Failed(msg))
        }
    }
}

/// True for a file an import of an input with stem `st` owns: `<st>.summary.json` and
/// `<st>.<k>.csv` (k digits). A re-import replaces all of them, so fewer segments leave
/// no stale `<st>.<k>.csv` behind.
fn owned_by(name: &str, st: &str) -> bool {
    let Some(rest) = name.strip_prefix(st).and_then(|r| r.strip_prefix('.')) else {
        return false;
    };
    rest == "summary.json"
        || rest
            .strip_suffix(".csv")
            .is_some_and(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()))
}

/// The next `out` folder, staged beside it: every entry of `out` that no input of this
/// run owns (other logs' episodes, the user's files) hard-linked in (copied where links
/// fail), the owned ones left out. Publishing it replaces `out` as one set, so a kill
/// leaves the previous folder or the new one, never a mix. A sub-folder in `out` is
/// refused (it cannot be linked, and it would be lost).
fn stage_out(out: &Path, stems: &[String]) -> anyhow::Result<ustar_episode::atomic::StagedDir> {
    ustar_episode::atomic::remove_stale_siblings(out);
    let staged = ustar_episode::atomic::StagedDir::new(out)?;
    let rd = match std::fs::read_dir(out) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(staged),
        Err(e) => return Err(e).with_context(|| format!("--out {}", out.display())),
    };
    for e in rd {
        let e = e.with_context(|| format!("--out {}", out.display()))?;
        let name = e.file_name();
        let n = name.to_string_lossy();
        // the batch manifest is always rewritten, inside the staged set
        if n == MANIFEST || stems.iter().any(|st| owned_by(&n, st)) {
            continue;
        }
        let (from, to) = (e.path(), staged.path().join(&name));
        let ft = e.file_type()?;
        if ft.is_dir() {
            bail!(
                "--out {}: holds the folder {n:?}; import replaces the output folder as a whole, so it may hold files only",
                out.display()
            );
        }
        #[cfg(unix)]
        if ft.is_symlink() {
            std::os::unix::fs::symlink(std::fs::read_link(&from)?, &to)?;
            continue;
        }
        if std::fs::hard_link(&from, &to).is_err() {
            std::fs::copy(&from, &to)
                .with_context(|| format!("--out {}: copying {n:?}", out.display()))?;
        }
    }
    Ok(staged)
}

/// Runs `ustar import`. Exit status 0 when every input imported, 1 when some were refused.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    // Validate everything before reading any log.
    if !(args.gap.is_finite() && args.gap > 0.0) {
        bail!(
            "--gap must be a positive number of seconds, got {}",
            args.gap
        );
    }
    if !(args.min_segment.is_finite() && args.min_segment >= 0.0) {
        bail!(
            "--min-segment must be zero or more seconds, got {}",
            args.min_segment
        );
    }
    if !(args.trim.is_finite() && args.trim >= 0.0) {
        bail!("--trim must be zero or more seconds, got {}", args.trim);
    }
    if args.jobs == Some(0) {
        bail!("--threads must be at least 1");
    }
    let mut stems = std::collections::HashMap::new();
    for p in &args.inputs {
        if let Some(why) = ustar_episode::paths::unresolvable(p) {
            bail!("{}: {why}", p.display());
        }
        if let Some(prev) = stems.insert(stem(p), p.clone()) {
            bail!("{} and {} would write the same output names; import them into different --out folders", prev.display(), p.display());
        }
    }
    // Parsed once, here; its errors name the file.
    let airframe = match &args.airframe {
        Some(a) => Some(super::read_airframe(a)?),
        None => None,
    };
    // One import at a time per --out; the new folder is staged and published as one.
    let _lock = ustar_episode::atomic::DirLock::acquire(&args.out)
        .with_context(|| format!("--out {}", args.out.display()))?;
    // Canonical, so `.`, `dir/..` and a symbolic link name the real folder that is replaced.
    let out = match std::fs::symlink_metadata(&args.out) {
        Ok(_) => std::fs::canonicalize(&args.out)
            .with_context(|| format!("--out {}", args.out.display()))?,
        Err(_) => args.out.clone(),
    };
    if out.exists() && !out.is_dir() {
        bail!("--out {}: exists and is not a folder", args.out.display());
    }
    let all_stems: Vec<String> = args.inputs.iter().map(|p| stem(p)).collect();
    let staged = stage_out(&out, &all_stems)?;
    let opts = ImportOptions {
        airframe,
        wind_source: args.wind_source,
        gap_threshold_s: args.gap,
        min_segment_s: args.min_segment,
        trim_s: args.trim,
        // Several logs already keep every core busy, one per worker.
        threads: if args.inputs.len() > 1 { 1 } else { 2 },
        ..ImportOptions::default()
    };
    let pool = {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(j) = args.jobs {
            b = b.num_threads(j);
        }
        b.build().context("starting the worker pool")?
    };
    let bar = ProgressBar::new(args.inputs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} logs {elapsed} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let results: Vec<(PathBuf, anyhow::Result<Outcome>)> = pool.install(|| {
        args.inputs
            .par_iter()
            .map(|p| {
                let r = import_one(p, &args.out, staged.path(), &opts);
                bar.set_message(stem(p));
                bar.inc(1);
                (p.clone(), r)
            })
            .collect()
    });
    bar.finish_and_clear();
    let batch = batch_report(&results, &args.out);
    // the manifest is part of the set: a kill leaves the previous set or the new one
    staged.write(MANIFEST, &serde_json::to_vec_pretty(&batch.manifest)?)?;
    staged.publish().with_context(|| {
        format!(
            "--out {}: publishing the imported files",
            args.out.display()
        )
    })?;
    let manifest_path = args.out.join(MANIFEST);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&batch.manifest)?);
    } else {
        print!("{}", batch.text);
        println!(
            "{} imported, {} refused; output in {}; manifest {}",
            batch.ok,
            batch.failed,
            args.out.display(),
            manifest_path.display()
        );
    }
    let failed = batch.failed;
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// Mean wind (north, east, down) of one episode, m/s.
fn mean_wind(ep: &ustar_episode::Episode) -> Option<[f64; 3]> {
    let n = ep.wind.len();
    (n > 0).then(|| {
        let mut m = [0.0; 3];
        for w in &ep.wind {
            for k in 0..3 {
                m[k] += w[k] / n as f64;
            }
        }
        m
    })
}

/// The console report and the `<out>/import-manifest.json` content of a batch: per input its status,
/// per segment its times, how it ended, mean wind and its source, warnings inline.
fn batch_report(results: &[(PathBuf, anyhow::Result<Outcome>)], out: &Path) -> BatchReport {
    let (mut ok, mut failed) = (0, 0);
    let mut entries = Vec::new();
    let mut text = String::new();
    use std::fmt::Write as _;
    for (p, r) in results {
        let summary_path = out.join(format!("{}.summary.json", stem(p)));
        match r {
            Ok(Outcome::Done(s, files, winds)) => {
                ok += 1;
                let secs: f64 = s
                    .segments
                    .iter()
                    .map(|g| g.samples as f64 * ustar_episode::DT)
                    .sum();
                let trunc = match &s.completeness {
                    ulog_import::Completeness::Complete => String::new(),
                    ulog_import::Completeness::Truncated { at_byte, .. } => {
                        format!(", TRUNCATED at byte {at_byte}")
                    }
                };
                let gaps: Vec<String> = s
                    .topics
                    .iter()
                    .filter(|t| t.gaps > 0 && !ulog_import::is_slow_topic(&t.topic))
                    .map(|t| format!("{} {} (max {:.2} s)", t.topic, t.gaps, t.max_gap_s))
                    .collect();
                let _ = writeln!(
                    text,
                    "ok       {}: {} segment(s), {:.1} s; controls {}; wind {} ({}){}; {} warning(s); summary {}",
                    p.display(),
                    files.len(),
                    secs,
                    s.control_mapping.schema,
                    s.wind.topic,
                    s.wind.reason,
                    trunc,
                    s.warnings.len(),
                    summary_path.display()
                );
                if !gaps.is_empty() {
                    let _ = writeln!(text, "         topic gaps: {}", gaps.join(", "));
                }
                let mut segs = Vec::new();
                for (k, g) in s.segments.iter().enumerate() {
                    let w = winds.get(k).copied().flatten();
                    let ws = w.map_or("–".to_string(), |w| {
                        format!("({:.1}, {:.1}, {:.1}) m/s", w[0], w[1], w[2])
                    });
                    let _ = writeln!(
                        text,
                        "         segment {k}: t {:.2} .. {:.2} s ({:.1} s), ended by {}, mean wind NED {ws} from {}{}",
                        g.t_start,
                        g.t_end,
                        g.t_end - g.t_start,
                        g.ended_by,
                        s.wind.topic,
                        files.get(k).map_or(String::new(), |f| format!(" -> {}", f.display()))
                    );
                    segs.push(serde_json::json!({
                        "t_start": g.t_start, "t_end": g.t_end, "ended_by": g.ended_by,
                        "mean_wind_ned": w, "wind_source": s.wind.topic,
                        "file": files.get(k),
                    }));
                }
                for w in &s.warnings {
                    let _ = writeln!(text, "         warning: {w}");
                }
                entries.push(serde_json::json!({
                    "input": p, "status": if trunc.is_empty() { "imported" } else { "imported_truncated" },
                    "summary": summary_path, "segments": segs, "warnings": s.warnings,
                    "topic_gaps": gaps,
                }));
            }
            Ok(Outcome::Failed(msg)) => {
                failed += 1;
                let _ = writeln!(text, "refused  {msg}; summary {}", summary_path.display());
                entries.push(serde_json::json!({
                    "input": p, "status": "refused", "error": msg, "summary": summary_path,
                }));
            }
            Err(e) => {
                failed += 1;
                let _ = writeln!(text, "error    {}: {e:#}", p.display());
                entries.push(serde_json::json!({
                    "input": p, "status": "error", "error": format!("{e:#}"),
                }));
            }
        }
    }
    let manifest = serde_json::json!({
        "schema": "ustar-import-manifest", "schema_version": 1,
        "out": out, "imported": ok, "refused": failed, "inputs": entries,
    });
    BatchReport {
        manifest,
        text,
        ok,
        failed,
    }
}

/// The batch manifest file in `--out`.
const MANIFEST: &str = "import-manifest.json";

/// What [`batch_report`] found: the manifest, the console lines, the counts.
struct BatchReport {
    manifest: serde_json::Value,
    text: String,
    ok: usize,
    failed: usize,
}
