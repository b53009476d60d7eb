//! `ustar identify`: re-identifies a checkpoint's physics prior for the vehicle that flew
//! `--flights` and writes a new checkpoint folder (docs/identification.md).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};

use ustar::identify::write::{read_flights, summary_lines, write_checkpoint, Record};
use ustar::identify::{fixed, identify, IdentifyOptions, Prior, ACCEL_NAMES};
use ustar::model::Model;

/// Flags of `ustar identify`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Parent checkpoint folder (read only); its physics.nominal is the prior.
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Fit flights: PX4 .ulg logs (their parameters give mass and inertia), episode CSVs
    /// or folders of them.
    #[arg(long, value_name = "F", num_args = 1.., required = true)]
    pub flights: Vec<PathBuf>,
    /// Held-out flights, scored and never fitted (default: none).
    #[arg(long, value_name = "F", num_args = 1..)]
    pub holdout: Vec<PathBuf>,
    /// Airframe file whose [physics] table gives values the logs lack (a path, or a name
    /// in airframes/).
    #[arg(long, value_name = "FILE")]
    pub airframe: Option<PathBuf>,
    /// Output checkpoint folder (written whole, replacing an earlier one).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Name in the new model.json. Default: the --out folder's name.
    #[arg(long)]
    pub name: Option<String>,
    /// Width of the moving average over the finite differences, samples (odd).
    #[arg(long, default_value_t = 5)]
    pub smooth: usize,
    /// Ridge weight toward the prior (per sample, on unit-RMS regressors).
    #[arg(long, default_value_t = 1e-4)]
    pub ridge: f64,
    /// Fewest excited airborne samples for a coefficient to be fitted (else its prior is
    /// kept) and fewest usable samples of a fit flight (else it is refused).
    #[arg(long, default_value_t = 250)]
    pub min_excited: usize,
    /// Largest per-coefficient condition index of a fitted coefficient.
    #[arg(long, default_value_t = 1000.0)]
    pub max_condition: f64,
    /// Print the identification record as JSON on stdout (the summary goes to stderr).
    #[arg(long)]
    pub json: bool,
}

/// Runs `ustar identify`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if args.smooth == 0 || args.smooth.is_multiple_of(2) {
        bail!("--smooth must be odd and >= 1, found {}", args.smooth);
    }
    if !(args.ridge.is_finite() && args.ridge >= 0.0) {
        bail!("--ridge must be finite and >= 0, found {}", args.ridge);
    }
    if !(args.max_condition.is_finite() && args.max_condition >= 1.0) {
        bail!(
            "--max-condition must be finite and >= 1, found {}",
            args.max_condition
        );
    }
    if args.min_excited == 0 {
        bail!("--min-excited must be at least 1");
    }
    let opts = IdentifyOptions {
        smooth: args.smooth,
        ridge: args.ridge,
        min_excited: args.min_excited,
        max_condition: args.max_condition,
        ..IdentifyOptions::default()
    };
    let model =
        Model::load(&args.model).with_context(|| format!("loading {}", args.model.display()))?;
    let card = model.card();
    let Some(ph) = card.physics.as_ref() else {
        return Err(ustar::identify::IdentifyError::NoPhysics {
            path: args.model.clone(),
        }
        .into());
    };
    let prior = Prior {
        nominal: ph.nominal.clone(),
        scales: std::array::from_fn(|i| ph.scales[i]),
    };
    let airframe = args
        .airframe
        .as_deref()
        .map(super::read_airframe)
        .transpose()?;
    let fit = read_flights(&args.flights, "fit", &opts)?;
    let hold = read_flights(&args.holdout, "holdout", &opts)?;
    for h in &hold.records {
        if let Some(f) = fit.records.iter().find(|f| f.sha256 == h.sha256) {
            bail!(
                "{} is both a fit and a held-out flight (same bytes as {}): a flight is never both fitted and evaluated",
                h.path.display(),
                f.path.display()
            );
        }
    }
    for w in fit.warnings.iter().chain(&hold.warnings) {
        eprintln!("ustar: warning: {w}");
    }
    let resolved = fixed::resolve(
        &fit.params,
        airframe.as_ref().map(|a| (a.path.as_path(), &a.physics)),
        &prior.effective(),
    )?;
    let ident = identify(&prior, &resolved, &fit.samples, &hold.samples, &opts)?;
    let name = match &args.name {
        Some(n) => n.clone(),
        None => args
            .out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "identified".into()),
    };
    let record = Record {
        tool: format!("ustar identify {}", env!("CARGO_PKG_VERSION")),
        parent_name: card.name.clone(),
        parent_sha256: model.card_sha256().to_string(),
        options: opts,
        airframe: airframe.as_ref().map(|a| {
            a.path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        }),
        flights: fit.records.iter().chain(&hold.records).cloned().collect(),
        result: &ident,
    };
    write_checkpoint(&model, &args.out, &name, &record)?;
    // Summary (stderr with --json).
    let mut lines = vec![format!(
        "identified {} from {} fit sample(s) of {} file(s); held out: {} sample(s) of {} file(s)",
        args.out.display(),
        fit.samples.len(),
        fit.records.len(),
        hold.samples.len(),
        hold.records.len()
    )];
    lines.extend(summary_lines(&ident));
    for ax in &ident.axes {
        lines.push(format!(
            "axis {:<16} samples {:>7}  condition {:>10}  in-sample R2 {:.4}  RMSE {:.4e}",
            ax.axis,
            ax.samples,
            ax.condition_number
                .map(|c| format!("{c:.3e}"))
                .unwrap_or_else(|| "-".into()),
            ax.r2,
            ax.rmse
        ));
    }
    for (title, sc) in std::iter::once(("fit", &ident.fit_scores))
        .chain(ident.holdout_scores.as_ref().map(|h| ("held-out", h)))
    {
        for k in ACCEL_NAMES {
            lines.push(format!(
                "{title:>8} {k}: R2 identified {:.4} (parent {:.4}), RMSE identified {:.4e} (parent {:.4e}), bias identified {:.3e}, measured std {:.4e}",
                sc.identified[k].r2, sc.parent[k].r2, sc.identified[k].rmse, sc.parent[k].rmse, sc.identified[k].bias, sc.identified[k].std
            ));
        }
    }
    for k in &ident.kept {
        lines.push(format!("kept prior: {k}"));
    }
    for l in &lines {
        if args.json {
            eprintln!("{l}");
        } else {
            println!("{l}");
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&record)?);
    }
    Ok(ExitCode::SUCCESS)
}
