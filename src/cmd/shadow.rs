//! `ustar shadow`: run the model live beside a vehicle over MAVLink, or through a recorded
//! `.tlog` on the same path. Checks the flags, loads the model, then hands over to
//! [`ustar::shadow::run`]; Ctrl-C ends the session cleanly (recording and summary written).

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context};
use ustar::model::Model;
use ustar::shadow::{self, Config};

/// Flags of `ustar shadow`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Vehicle link: udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT,
    /// serial:DEVICE:BAUD, or file:PATH.tlog (a recording, replayed through the same path).
    #[arg(long, value_name = "ADDR")]
    pub connect: String,
    /// Checkpoint folder (model.safetensors + model.json).
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Record states, controls, wind and predictions to this episode CSV (split `shadow`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Republish predictions (DEBUG_FLOAT_ARRAY `ustar_pred`, NAMED_VALUE_FLOAT) and alerts
    /// (STATUSTEXT) on this link, e.g. udpout:127.0.0.1:14551.
    #[arg(long, value_name = "ADDR")]
    pub republish: Option<String>,
    /// Stop after S seconds (wall clock live; recorded clock for file:). Default: until the
    /// recording ends or Ctrl-C.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Replay a file: recording at its recorded pace (default: as fast as possible).
    #[arg(long)]
    pub realtime: bool,
    /// Airframe file (docs/airframe-format.md; the same file `ustar import --airframe`
    /// takes) or the bare name of one in airframes/ (e.g. px4_sih_airplane): its [params]
    /// override those read over the link; needed for recordings without a parameter list.
    #[arg(long, value_name = "FILE.toml|NAME")]
    pub airframe: Option<PathBuf>,
    /// Alert when a state stays outside its 95 % interval for N consecutive steps (0: off).
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub alert_steps: u32,
    /// Also write the final summary as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub summary: Option<PathBuf>,
    /// End a live session once the link has been silent for S seconds (counted from the
    /// last frame, or from the start when none has arrived).
    #[arg(long, value_name = "S")]
    pub exit_after_silence: Option<f64>,
    /// Plain output even on a terminal (no refreshing lines).
    #[arg(long)]
    pub plain: bool,
    /// Write the CA_* / PWM_MAIN_* parameters the capture's PARAM_VALUE messages hold as an
    /// airframe file (docs/airframe-format.md), for `--airframe` on captures without them.
    #[arg(long, value_name = "FILE.toml")]
    pub write_airframe: Option<PathBuf>,
    /// Print the summary as JSON on stdout (the --summary layout) instead of the text.
    #[arg(long)]
    pub json: bool,
    /// Follow this MAVLink system id only (default: the first sender of attitude,
    /// position or outputs; the others heard are listed).
    #[arg(long, value_name = "N")]
    pub target_system: Option<u8>,
    /// Follow this MAVLink component id only (with or without --target-system).
    #[arg(long, value_name = "N")]
    pub target_component: Option<u8>,
    /// Calibration file of `ustar calibrate` for this model: the fixed 95 % interval is the
    /// calibrated one (default: the raw z95 sigma interval).
    #[arg(long, value_name = "FILE")]
    pub calibration: Option<PathBuf>,
    /// Adaptive intervals (quantile tracking) beside the fixed one; their half-widths are
    /// republished. Default: off.
    #[arg(long)]
    pub adaptive: bool,
    /// Learning rate of --adaptive on the log score. Default: 0.1.
    #[arg(long, value_name = "G", requires = "adaptive")]
    pub gamma: Option<f64>,
    /// Miss rate of the fixed 95 % interval over the last 10 s that raises a shift alert
    /// (0: off; needs --calibration or --adaptive). Default: 0.15.
    #[arg(long, value_name = "RATE", default_value_t = ustar::shadow::intervals::DEFAULT_MISS_ALERT)]
    pub miss_alert: f64,
    /// Float type of the GRU encoder of the live predictor: f64 (the parity reference) or
    /// f32 (faster; benches/shadow_bench.rs). Default: f64.
    #[arg(long, value_name = "P", default_value = "f64", value_parser = ["f64", "f32"])]
    pub precision: String,
}

/// Exit status when the session scored nothing (the reason is printed first).
pub const EXIT_NOTHING_SCORED: u8 = 3;

/// Checks that a `file:` recording is a MAVLink telemetry log: a PX4 ULog or anything
/// whose first record is not an 8-byte timestamp followed by a MAVLink frame is refused,
/// with what it is instead.
fn check_tlog(path: &std::path::Path) -> Result<(), String> {
    use std::io::Read;
    let mut head = [0u8; 16];
    let n = std::fs::File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(|e| format!("{}: cannot read it ({e})", path.display()))?;
    if n == 0 {
        return Err(format!("{}: the file is empty, not a tlog", path.display()));
    }
    if head.starts_with(b"ULog") {
        return Err(format!(
            "{} is a PX4 ULog (.ulg), not a MAVLink telemetry log (.tlog): `ustar replay {0}` or `ustar import {0}` read it",
            path.display()
        ));
    }
    if n < 9 || !matches!(head[8], 0xFE | 0xFD) {
        return Err(format!(
            "{} is not a tlog: a .tlog is 8-byte timestamps each followed by a MAVLink frame (0xFE or 0xFD), this file starts {:02x?}",
            path.display(),
            &head[..n.min(12)]
        ));
    }
    Ok(())
}

fn nothing_scored(reason: &str) {
    eprintln!("ustar shadow: scored nothing: {reason}");
}

/// Runs `ustar shadow`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if let Some(d) = args.duration {
        if !(d > 0.0 && d.is_finite()) {
            bail!("--duration must be a positive number of seconds, got {d}");
        }
    }
    if args.realtime && !args.connect.starts_with("file:") {
        bail!("--realtime only applies to file: recordings");
    }
    if let Some(p) = args.connect.strip_prefix("file:") {
        if let Err(reason) = check_tlog(std::path::Path::new(p)) {
            nothing_scored(&reason);
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({"link": args.connect, "scored_steps": 0, "failure": reason})
                );
            }
            return Ok(ExitCode::from(EXIT_NOTHING_SCORED));
        }
    }
    let airframe = args
        .airframe
        .as_deref()
        .map(super::read_airframe)
        .transpose()?;
    // A switch (`models/e5-robust`): its nominal expert stands for it in the checks below,
    // and the session picks an expert per history segment (shadow/switched.rs).
    let switch = if ustar::model::switch::is_switch(&args.model) {
        if args.calibration.is_some() || args.adaptive {
            bail!(
                "--model {}: a switch does not combine with --calibration or --adaptive in this version",
                args.model.display()
            );
        }
        let mut sw = ustar::model::switch::Switch::load(&args.model)
            .with_context(|| format!("loading the switch {}", args.model.display()))?;
        if args.precision == "f32" {
            sw.set_precision(ustar::model::Precision::F32);
        }
        Some(shadow::switched::SwitchPredictor::new(sw))
    } else {
        None
    };
    let mut model = match &switch {
        Some(sp) => sp.switch().nominal().clone(),
        None => Model::load(&args.model)
            .with_context(|| format!("loading the model from {}", args.model.display()))?,
    };
    if args.precision == "f32" {
        model.set_precision(ustar::model::Precision::F32);
    }
    if !(args.miss_alert.is_finite() && (0.0..=1.0).contains(&args.miss_alert)) {
        bail!(
            "--miss-alert must be a rate in [0, 1], got {}",
            args.miss_alert
        );
    }
    let settings = super::calibrate::interval_settings(
        &model,
        args.calibration.as_deref(),
        args.adaptive,
        args.gamma,
        None,
        0,
        true,
    )?;
    if !model.has_logvar() && settings.calibration.is_none() && settings.adaptive.is_some() {
        bail!("--adaptive: the model has no log-variance head; give --calibration FILE (absolute-error factors) too");
    }
    let intervals = (settings.calibration.is_some() || settings.adaptive.is_some()).then(|| {
        ustar::shadow::intervals::IntervalConfig {
            calibrated95: settings
                .calibration
                .as_ref()
                .map(|c| c.calibration.report_factors()[1]),
            gamma: settings.adaptive,
            miss_alert: args.miss_alert,
            dt: model.dt(),
            has_sigma: model.has_logvar(),
            local_scale: settings
                .calibration
                .as_ref()
                .and_then(|c| c.calibration.local_scale),
        }
    });
    let cfg = Config {
        intervals,
        connect: args.connect.clone(),
        record: args.record,
        republish: args.republish,
        duration: args.duration,
        realtime: args.realtime,
        airframe,
        alert_steps: args.alert_steps,
        summary: args.summary,
        exit_after_silence: args.exit_after_silence,
        tty: if args.plain || args.json {
            Some(false)
        } else {
            None
        },
        quiet: args.json,
        write_airframe: args.write_airframe.clone(),
        target_system: args.target_system,
        target_component: args.target_component,
        ..Config::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    // a second Ctrl-C while finishing is left to the default handler's successor: ignore errors
    let _ = ctrlc::set_handler(move || s2.store(true, Ordering::Relaxed));
    let mut stdout = std::io::stdout();
    // A recording replayed as fast as possible is buffered, so that a failure's reason can
    // come first; live sessions and --realtime show their lines as they happen.
    let buffered = cfg.connect.starts_with("file:") && !cfg.realtime;
    let mut buf: Vec<u8> = Vec::new();
    let predictor: &dyn shadow::Predictor = match &switch {
        Some(sp) => sp,
        None => &model,
    };
    let summary = if buffered {
        shadow::run(&cfg, predictor, &mut buf, stop)
    } else {
        shadow::run(&cfg, predictor, &mut stdout, stop)
    }
    .with_context(|| format!("shadow on {}", args.connect))?;
    if let Some(reason) = &summary.failure {
        nothing_scored(reason);
        if !args.json {
            writeln!(stdout, "ustar shadow: scored nothing: {reason}")?;
        }
    }
    stdout.write_all(&buf)?;
    if args.json {
        writeln!(
            stdout,
            "{}",
            serde_json::to_string_pretty(&summary).context("summary as JSON")?
        )?;
    } else {
        shadow::print_summary(&summary, &mut stdout)?;
    }
    if let Some(p) = &summary.airframe_written {
        eprintln!("ustar shadow: airframe file written: {}", p.display());
    }
    Ok(if summary.failure.is_some() {
        ExitCode::from(EXIT_NOTHING_SCORED)
    } else {
        ExitCode::SUCCESS
    })
}
