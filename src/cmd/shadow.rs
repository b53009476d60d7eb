//! `ustar shadow`: run the model live beside a vehicle over MAVLink, or through a recorded
//! `.tlog` on the same path. Checks the flags, loads the model, then hands over to
//! [`ustar::shadow::run`]; Ctrl-C ends the session cleanly (recording and summary written).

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
    /// End a live session once the link has been silent for S seconds after data.
    #[arg(long, value_name = "S")]
    pub exit_after_silence: Option<f64>,
    /// Plain output even on a terminal (no refreshing lines).
    #[arg(long)]
    pub plain: bool,
    /// Follow this MAVLink system id only (default: the first sender of attitude,
    /// position or outputs; the others heard are listed).
    #[arg(long, value_name = "N")]
    pub target_system: Option<u8>,
    /// Follow this MAVLink component id only (with or without --target-system).
    #[arg(long, value_name = "N")]
    pub target_component: Option<u8>,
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
    let airframe = args
        .airframe
        .as_deref()
        .map(super::read_airframe)
        .transpose()?;
    let model = Model::load(&args.model)
        .with_context(|| format!("loading the model from {}", args.model.display()))?;
    let cfg = Config {
        connect: args.connect.clone(),
        record: args.record,
        republish: args.republish,
        duration: args.duration,
        realtime: args.realtime,
        airframe,
        alert_steps: args.alert_steps,
        summary: args.summary,
        exit_after_silence: args.exit_after_silence,
        tty: if args.plain { Some(false) } else { None },
        target_system: args.target_system,
        target_component: args.target_component,
        ..Config::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    // a second Ctrl-C while finishing is left to the default handler's successor: ignore errors
    let _ = ctrlc::set_handler(move || s2.store(true, Ordering::Relaxed));
    let mut stdout = std::io::stdout();
    let summary = shadow::run(&cfg, &model, &mut stdout, stop)
        .with_context(|| format!("shadow on {}", args.connect))?;
    shadow::print_summary(&summary, &mut stdout)?;
    Ok(ExitCode::SUCCESS)
}
