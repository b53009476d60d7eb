//! `ustar calibrate`: split-conformal calibration of a checkpoint's one-step intervals
//! (and, with `--rollout-samples`, of its Monte Carlo rollout band) on calibration
//! flights; writes a calibration file and never touches the checkpoint. Also the shared
//! validation of the interval flags of `ustar replay` and `ustar shadow`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{bail, Context};
use rayon::prelude::*;

use ustar::conformal::trajectory::{
    mc_trajectories, trajectory_scores, McSettings, TrajectoryCalibration, TrajectoryLayout,
    MIN_CALIBRATION_FLIGHTS, START_EVERY_S,
};
use ustar::conformal::window_residuals;
use ustar::conformal::{calibrate, LoadedCalibration, DEFAULT_GAMMA};
use ustar::model::Model;
use ustar::replay::read_inputs;

/// Flags of `ustar calibrate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Checkpoint folder holding model.safetensors and model.json (read only).
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Calibration file to write (JSON, replaced atomically).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Nominal levels, comma separated; must include 0.9 and 0.95. Default: 0.9,0.95.
    #[arg(
        long,
        value_name = "P,P",
        value_delimiter = ',',
        default_value = "0.9,0.95"
    )]
    pub levels: Vec<f64>,
    /// Half-life, seconds, of the score's local scale: each window's σ is multiplied by
    /// the flight's running RMS of its earlier normalised residuals (docs/metrics.md
    /// "Conformal intervals"); 0 turns it off (the plain score |e| / σ). Default: 5.
    #[arg(long, value_name = "SECONDS", default_value_t = ustar::conformal::local::DEFAULT_HALF_LIFE_S)]
    pub local_half_life: f64,
    /// The Monte Carlo rollout (here: also calibrate its band).
    #[command(flatten)]
    pub mc: McArgs,
    /// Print the calibration file's JSON on stdout (the summary goes to stderr).
    #[arg(long)]
    pub json: bool,
    /// Calibration flights: episode CSVs, folders of them, or PX4 .ulg logs (flights of
    /// the same kind as those the calibration will be used on).
    #[arg(value_name = "FLIGHTS", required = true)]
    pub inputs: Vec<PathBuf>,
}

/// Runs `ustar calibrate`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    for l in [0.9, 0.95] {
        if !args.levels.iter().any(|v| (v - l).abs() < 1e-12) {
            bail!("--levels must include 0.9 and 0.95 (the levels every report shows)");
        }
    }
    for p in &args.inputs {
        if let Some(why) = ustar_episode::paths::unresolvable(p) {
            bail!("input {}: {why}", p.display());
        }
    }
    if args.out.is_dir() {
        bail!(
            "--out {}: is a folder; give a file name",
            args.out.display()
        );
    }
    let model = Model::load(&args.model)
        .with_context(|| format!("--model {}: loading the checkpoint", args.model.display()))?;
    ustar::replay::check_model_dt(&model)
        .with_context(|| format!("--model {}", args.model.display()))?;
    let mc = check_samples(&model, args.mc.rollout_samples, args.mc.seed)?;
    let inputs = read_inputs(&args.inputs, model.history() + 1).context("reading the flights")?;
    for w in &inputs.warnings {
        eprintln!("ustar calibrate: {}: {}", w.source.display(), w.message);
    }
    if !(args.local_half_life.is_finite() && args.local_half_life >= 0.0) {
        bail!(
            "--local-half-life {}: give a number of seconds >= 0 (0: no local scale)",
            args.local_half_life
        );
    }
    let local = (args.local_half_life > 0.0).then(|| {
        ustar::conformal::LocalScaleParams::from_seconds(args.local_half_life, model.dt())
    });
    let mut cal = calibrate(&model, &inputs, &args.levels, local)?;
    if let Some(mc) = mc {
        let h = model.history();
        let local = cal.local_scale;
        let scores: Vec<Vec<[f64; 12]>> = inputs
            .flights
            .par_iter()
            .flat_map_iter(|f| {
                let ep = &f.episode;
                let res = local.map(|_| {
                    let os = model.one_step_flight(&ep.state, &ep.controls, &ep.wind);
                    window_residuals(&ep.state, h, &os)
                });
                let layout = TrajectoryLayout {
                    start_every_s: Some(START_EVERY_S),
                    local: local.as_ref().zip(res.as_deref()),
                    previous: true,
                };
                let ts = mc_trajectories(
                    &model,
                    &ep.name,
                    &ep.state,
                    &ep.controls,
                    &ep.wind,
                    mc,
                    layout,
                );
                ts.iter()
                    .map(|t| trajectory_scores(&ep.state, h, t))
                    .collect::<Vec<_>>()
            })
            .collect();
        cal.trajectory = Some(TrajectoryCalibration::from_scores(
            &scores,
            mc,
            model.dt(),
            Some(START_EVERY_S),
            local,
            true,
        ));
    }
    cal.write(&args.out)
        .with_context(|| format!("--out {}", args.out.display()))?;
    let mut text = String::new();
    use std::fmt::Write as _;
    let _ = writeln!(
        text,
        "ustar calibrate: {} ({}) on {} flight(s), {} windows; score {}{}",
        cal.model_name,
        model.card().variant.as_str(),
        cal.flights.len(),
        cal.windows,
        match cal.score {
            ustar::conformal::ScoreKind::Normalised => "|e| / sigma",
            ustar::conformal::ScoreKind::Absolute => "|e| (no log-variance head)",
        },
        match &cal.local_scale {
            Some(_) => format!(
                ", over its local scale (half-life {} s)",
                args.local_half_life
            ),
            None => String::new(),
        }
    );
    for l in &cal.levels {
        let f: Vec<String> = l.factors.iter().map(|v| format!("{v:.4}")).collect();
        let _ = writeln!(text, "  level {}: factors {}", l.level, f.join(" "));
    }
    if let Some(t) = &cal.trajectory {
        let flights = inputs.flights.len();
        let _ = writeln!(
            text,
            "  rollout band: {flights} flight(s), a trajectory every {START_EVERY_S} s from the second start, scaled by the previous one's scores"
        );
        if flights < MIN_CALIBRATION_FLIGHTS {
            eprintln!(
                "ustar calibrate: warning: the rollout band is calibrated on {flights} flight(s), fewer than {MIN_CALIBRATION_FLIGHTS}: flights, not time steps, are its exchangeable units, and with few of them its coverage on new flights varies by several points (docs/metrics.md \"Rollout uncertainty\")"
            );
        }
        for (i, (h, _)) in ustar::metrics::HORIZONS.iter().enumerate() {
            let _ = writeln!(
                text,
                "  rollout {h} s: {} trajectories, sup band factor {}",
                t.flights[i],
                t.sup_band[i].map_or("– (too few trajectories)".into(), |v| format!("{v:.4}"))
            );
        }
    }
    let _ = writeln!(text, "wrote {}", args.out.display());
    if args.json {
        eprint!("{text}");
        println!(
            "{}",
            std::fs::read_to_string(&args.out)
                .context("reading back the calibration file")?
                .trim_end()
        );
    } else {
        print!("{text}");
    }
    Ok(ExitCode::SUCCESS)
}

fn check_samples(model: &Model, n: Option<usize>, seed: u64) -> anyhow::Result<Option<McSettings>> {
    match n {
        None => Ok(None),
        Some(n) if n < 2 => bail!("--rollout-samples must be at least 2"),
        Some(_) if !model.has_logvar() => bail!(
            "--rollout-samples: the checkpoint has no log-variance head, so there is nothing to sample"
        ),
        Some(n) => Ok(Some(McSettings { samples: n, seed })),
    }
}

/// Validated interval settings of `ustar replay` / `ustar shadow`.
pub struct IntervalSettings {
    /// The calibration, read and checked against the checkpoint.
    pub calibration: Option<Arc<LoadedCalibration>>,
    /// γ of `--adaptive`.
    pub adaptive: Option<f64>,
    /// Monte Carlo rollout.
    pub mc: Option<McSettings>,
}

/// `--rollout-samples N [--seed S]`, shared by `calibrate` and `replay`.
#[derive(clap::Args, Debug, Clone)]
pub struct McArgs {
    /// Monte Carlo rollout with N sampled trajectories per flight, each step drawn from the
    /// one-step Gaussian (needs a log-variance head): horizon-wise intervals. Default: off.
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

/// Checks `--calibration`, `--adaptive`/`--gamma` and `--rollout-samples`/`--seed`.
pub fn interval_settings(
    model: &Model,
    calibration: Option<&Path>,
    adaptive: bool,
    gamma: Option<f64>,
    rollout_samples: Option<usize>,
    seed: u64,
    rollout: bool,
) -> anyhow::Result<IntervalSettings> {
    let calibration = calibration
        .map(|p| LoadedCalibration::read(p, model.card_sha256()).context("--calibration"))
        .transpose()?
        .map(Arc::new);
    let adaptive = if adaptive {
        let g = gamma.unwrap_or(DEFAULT_GAMMA);
        if !(g.is_finite() && g > 0.0) {
            bail!("--gamma must be a positive number, got {g}");
        }
        Some(g)
    } else {
        None
    };
    if rollout_samples.is_some() && !rollout {
        bail!("--rollout-samples needs the rollout: drop --no-rollout");
    }
    let mc = check_samples(model, rollout_samples, seed)?;
    Ok(IntervalSettings {
        calibration,
        adaptive,
        mc,
    })
}
