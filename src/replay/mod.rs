//! One-step and recursive replay of flights against Persistence (and the checkpoint's
//! physics-only branch where it has one), and the metrics of each flight and the pool.
//!
//! One-step: every window rebuilt from the recorded states (batched, parallel over
//! windows). Rollout: warm start from the first H recorded states, then the predicted
//! means fed back with the recorded controls and wind (parallel over flights).

pub mod input;

use std::path::PathBuf;
use std::sync::Arc;

use rayon::prelude::*;
use serde::Serialize;

use crate::conformal::adaptive::AdaptiveAcc;
use crate::conformal::trajectory::{
    mc_trajectories, McSettings, RolloutUncAcc, RolloutUncertainty, TrajectoryLayout, START_EVERY_S,
};
use crate::conformal::{window_residuals, ConformalAcc, IntervalAcc, LoadedCalibration};
use crate::metrics::{
    paired, Groups, OneStepAcc, Paired, RolloutAcc, RolloutSummary, SqAcc, StateValues, Uncertainty,
};
use crate::model::{FlightOneStep, Model, RolloutOutput};
pub use input::{read_inputs, InputError, InputFlight, InputWarning, Inputs};

/// Options of [`replay`].
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Run the recursive rollout. Default true.
    pub rollout: bool,
    /// Keep the per-sample predictions for plots. Default true.
    pub keep_traces: bool,
    /// Split-conformal calibration to apply (`--calibration`). Default none.
    pub calibration: Option<Arc<LoadedCalibration>>,
    /// Adaptive intervals with this learning rate γ (`--adaptive [--gamma G]`). Default
    /// none.
    pub adaptive: Option<f64>,
    /// Monte Carlo rollout (`--rollout-samples N`, with `rollout`). Default none.
    pub mc: Option<McSettings>,
    /// Replay this ensemble instead of the model passed (`--ensemble`; the model is then
    /// its first member). Default none.
    pub ensemble: Option<Arc<crate::model::ensemble::Ensemble>>,
    /// Replay each flight by the expert this switch picks from its warm start (`--model`
    /// of a switch folder; the model passed is then its nominal expert). Default none.
    pub switch: Option<Arc<crate::model::switch::Switch>>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            rollout: true,
            keep_traces: true,
            calibration: None,
            adaptive: None,
            mc: None,
            ensemble: None,
            switch: None,
        }
    }
}

/// Rollout sums of one flight, per predictor.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct RolloutAccs {
    /// The model.
    pub model: RolloutAcc,
    /// Persistence (holding `x_{H-1}`).
    pub persistence: RolloutAcc,
    /// The physics-only baseline, when the checkpoint has physics.
    pub physics: Option<RolloutAcc>,
}

impl RolloutAccs {
    /// Adds another flight's sums.
    pub fn merge(&mut self, o: &RolloutAccs) {
        self.model.merge(&o.model);
        self.persistence.merge(&o.persistence);
        match (self.physics.as_mut(), &o.physics) {
            (Some(a), Some(b)) => a.merge(b),
            (None, Some(b)) => self.physics = Some(b.clone()),
            _ => {}
        }
    }
}

/// Everything replay computed for one flight (serialised without the traces: `--cache`
/// entries and shard parts, `crate::batch`).
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct FlightResult {
    /// Episode name (`<file stem>#<id>[.<segment>]`).
    pub name: String,
    /// Input file.
    pub source: PathBuf,
    /// `split` label.
    pub split: String,
    /// Episode id.
    pub episode_id: i64,
    /// Samples N.
    pub samples: usize,
    /// First and last sample time, seconds.
    #[serde(with = "crate::batch::bits")]
    pub t_range: (f64, f64),
    /// One-step sums.
    pub one_step: OneStepAcc,
    /// Rollout sums (None with `--no-rollout`).
    pub rollout: Option<RolloutAccs>,
    /// Mean gate over the windows, when the checkpoint has a gate.
    #[serde(with = "crate::batch::bits")]
    pub gate_mean: Option<[f64; 6]>,
    /// The expert a switch replayed the flight by, and the score (None without a switch).
    #[serde(default)]
    pub switch: Option<crate::model::switch::SwitchChoice>,
    /// Per-sample data for plots (when `keep_traces`; never serialised).
    #[serde(skip)]
    pub traces: Option<Traces>,
    /// Calibrated and adaptive interval sums (with `--calibration` / `--adaptive`; not
    /// kept by the cache or shard parts, which refuse those flags).
    #[serde(skip)]
    pub conformal: Option<ConformalAcc>,
    /// Monte Carlo rollout interval sums (with `--rollout-samples`; not kept either).
    #[serde(skip)]
    pub rollout_uncertainty: Option<RolloutUncAcc>,
}

/// Per-sample series of one flight, for the plots.
#[derive(Debug, Clone)]
pub struct Traces {
    /// Sample times.
    pub t: Vec<f64>,
    /// Recorded states.
    pub recorded: Vec<[f64; 12]>,
    /// One-step outputs (index i predicts sample H + i).
    pub one_step: FlightOneStep,
    /// Rollout (index k predicts sample H + k).
    pub rollout: Option<RolloutOutput>,
}

/// A whole replay: flights, pool, paired comparison, warnings.
#[derive(Debug, Clone)]
pub struct ReplayResult {
    /// Flights replayed, input order.
    pub flights: Vec<FlightResult>,
    /// Read warnings and skips.
    pub warnings: Vec<InputWarning>,
    /// History H.
    pub history: usize,
    /// dt.
    pub dt: f64,
    /// SHA-256 of the calibration file applied, when one was.
    pub calibration_sha256: Option<String>,
}

/// Refuses a model whose card dt differs from the episodes' sample interval
/// [`ustar_episode::DT`] (tolerance [`ustar_episode::DT_MATCH_REL_TOLERANCE`]); naming both.
pub fn check_model_dt(model: &Model) -> Result<(), ustar_episode::DtMismatch> {
    ustar_episode::check_dt(model.dt(), ustar_episode::DT)
}

/// Runs one flight; with a switch in `opts`, by the expert it picks (the rollout's
/// normalised errors then on the nominal expert's state scale, one scale for the pool).
pub fn replay_flight(model: &Model, f: &InputFlight, opts: &ReplayOptions) -> FlightResult {
    let Some(sw) = opts.switch.as_deref() else {
        return replay_flight_with(model, f, opts, model.x_scale());
    };
    let ep = &f.episode;
    let (expert, choice) = sw.choose(&ep.state, &ep.controls, &ep.wind);
    let inner = ReplayOptions {
        switch: None,
        ..opts.clone()
    };
    let mut r = replay_flight_with(expert, f, &inner, sw.nominal().x_scale());
    r.switch = choice;
    r
}

/// [`replay_flight`] by `model`, the rollout's normalised errors on `scale`.
fn replay_flight_with(
    model: &Model,
    f: &InputFlight,
    opts: &ReplayOptions,
    scale: [f64; 12],
) -> FlightResult {
    let ep = &f.episode;
    let h = model.history();
    let dt = model.dt();
    let ens = opts.ensemble.as_deref();
    let os = match ens {
        Some(e) => e.one_step_flight(&ep.state, &ep.controls, &ep.wind),
        None => model.one_step_flight(&ep.state, &ep.controls, &ep.wind),
    };
    // The ensemble rollout (centre, spread, first member's physics), once.
    let ens_ro = ens
        .filter(|_| opts.rollout)
        .map(|e| e.rollout(&ep.state, &ep.controls, &ep.wind));
    let acc = OneStepAcc::from_flight(
        &ep.state,
        h,
        dt,
        &os.mean,
        &os.xdot,
        os.logvar.as_deref(),
        os.physics_mean.as_deref(),
    );
    let gate_mean = os.gate.as_ref().filter(|g| !g.is_empty()).map(|g| {
        let mut s = [0.0; 6];
        for r in g {
            for j in 0..6 {
                s[j] += r[j];
            }
        }
        s.map(|v| v / g.len() as f64)
    });
    let cal = opts.calibration.as_ref().map(|c| &c.calibration);
    let tc = cal.and_then(|c| c.trajectory.as_ref());
    let traj_local = tc
        .and_then(|t| t.local_scale.as_ref())
        .filter(|_| opts.rollout && opts.mc.is_some());
    // The one-step residuals, once, for the intervals and the trajectories' local scale.
    let raw_res = (cal.is_some() || opts.adaptive.is_some() || traj_local.is_some())
        .then(|| window_residuals(&ep.state, h, &os));
    let conformal = (cal.is_some() || opts.adaptive.is_some()).then(|| {
        let raw = raw_res.as_deref().unwrap_or(&[]);
        // With a local-scale calibration both the calibrated and the adaptive intervals
        // use the localised σ (the adaptive tracker starts at the calibrated factor).
        let res = match cal.and_then(|c| c.local_scale.as_ref()) {
            Some(l) => crate::conformal::localise(raw, l),
            None => raw.to_vec(),
        };
        let calibrated = cal.map(|c| {
            let q = c.report_factors();
            let mut a = IntervalAcc::default();
            for (e, s) in &res {
                a.push(e, s, &q);
            }
            a
        });
        let adaptive = opts.adaptive.map(|gamma| {
            // Start: the calibrated 95 % factor, else the Gaussian z95 (σ units) or 1
            // (absolute units, no log-variance head).
            let q1 = cal
                .map(|c| c.report_factors()[1])
                .unwrap_or(if model.has_logvar() {
                    [crate::metrics::Z95; 12]
                } else {
                    [1.0; 12]
                });
            AdaptiveAcc::from_flight(&res, &q1, gamma, dt)
        });
        ConformalAcc {
            calibrated,
            adaptive,
        }
    });
    let rollout_uncertainty = match (opts.rollout, opts.mc, &ens_ro) {
        (_, _, Some((centre_spread, _))) => Some(crate::model::ensemble::rollout_acc(
            &ep.state,
            h,
            dt,
            centre_spread,
            ens.map_or(1, |e| e.members().len()),
        )),
        (true, Some(mc), None) => {
            // Trajectories as the calibration made them (else a start every
            // START_EVERY_S, no local scale: raw intervals only).
            let layout = match tc {
                Some(t) => t.layout(raw_res.as_deref()),
                None => TrajectoryLayout {
                    start_every_s: Some(START_EVERY_S),
                    ..Default::default()
                },
            };
            let ts = mc_trajectories(
                model,
                &ep.name,
                &ep.state,
                &ep.controls,
                &ep.wind,
                mc,
                layout,
            );
            let mut acc: Option<RolloutUncAcc> = None;
            for t in &ts {
                let a = RolloutUncAcc::from_trajectory(&ep.state, h, dt, t, mc, tc);
                match acc.as_mut() {
                    Some(x) => x.merge(&a),
                    None => acc = Some(a),
                }
            }
            acc
        }
        _ => None,
    };
    let (rollout, ro) = if opts.rollout {
        let r = match ens_ro {
            Some((c, physics_mean)) => RolloutOutput {
                mean: c.centre,
                physics_mean,
            },
            None => model.rollout(&ep.state, &ep.controls, &ep.wind, None),
        };
        let pers = vec![ep.state[h - 1]; r.mean.len()];
        let accs = RolloutAccs {
            model: RolloutAcc::from_flight(&ep.state, h, dt, &scale, &r.mean),
            persistence: RolloutAcc::from_flight(&ep.state, h, dt, &scale, &pers),
            physics: r
                .physics_mean
                .as_ref()
                .map(|p| RolloutAcc::from_flight(&ep.state, h, dt, &scale, p)),
        };
        (Some(accs), Some(r))
    } else {
        (None, None)
    };
    FlightResult {
        name: ep.name.clone(),
        source: f.source.clone(),
        split: ep.split.clone(),
        episode_id: ep.id,
        samples: ep.len(),
        t_range: (ep.t[0], *ep.t.last().expect("non-empty episode")),
        one_step: acc,
        rollout,
        gate_mean,
        switch: None,
        traces: opts.keep_traces.then(|| Traces {
            t: ep.t.clone(),
            recorded: ep.state.clone(),
            one_step: os,
            rollout: ro,
        }),
        conformal,
        rollout_uncertainty,
    }
}

/// Replays every flight in parallel; `on_done` is called after each flight. A single
/// flight is replayed on the calling thread, so that its one-step windows spread over
/// rayon's pool and its rollout runs the GRU on two threads (`Model::rollout`).
pub fn replay(
    model: &Model,
    inputs: &Inputs,
    opts: &ReplayOptions,
    on_done: &(dyn Fn(&FlightResult) + Sync),
) -> ReplayResult {
    let one = |f: &InputFlight| {
        let r = replay_flight(model, f, opts);
        on_done(&r);
        r
    };
    let flights: Vec<FlightResult> = if inputs.flights.len() == 1 {
        inputs.flights.iter().map(one).collect()
    } else {
        inputs.flights.par_iter().map(one).collect()
    };
    ReplayResult {
        flights,
        warnings: inputs.warnings.clone(),
        history: model.history(),
        dt: model.dt(),
        calibration_sha256: opts.calibration.as_ref().map(|c| c.sha256.clone()),
    }
}

/// One-step RMSE of the three predictors.
#[derive(Debug, Clone, Serialize)]
pub struct OneStepSummary {
    /// The model.
    pub model: Groups,
    /// Persistence.
    pub persistence: Groups,
    /// The physics-only baseline (null without physics).
    pub physics: Option<Groups>,
}

/// Per-state one-step RMSE, by predictor then state name.
#[derive(Debug, Clone, Serialize)]
pub struct PerState {
    /// The model.
    pub model: StateValues,
    /// Persistence.
    pub persistence: StateValues,
    /// The physics-only baseline.
    pub physics: Option<StateValues>,
}

/// Derivative RMSE.
#[derive(Debug, Clone, Serialize)]
pub struct DerivativeSummary {
    /// Grouped.
    #[serde(flatten)]
    pub groups: Groups,
    /// Per state.
    pub per_state: StateValues,
}

/// Rollout metrics: the model's at the top level (as the report schema requires), the
/// baselines beside.
#[derive(Debug, Clone, Serialize)]
pub struct RolloutReport {
    /// The model's rollout.
    #[serde(flatten)]
    pub model: RolloutSummary,
    /// Persistence's rollout.
    pub persistence: RolloutSummary,
    /// The physics-only rollout.
    pub physics: Option<RolloutSummary>,
    /// Monte Carlo rollout intervals (with `--rollout-samples`), else null.
    pub uncertainty: Option<RolloutUncertainty>,
}

/// The metrics of one flight or of the pool (report.json "flights" items and "pooled").
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Flight name (pooled: "pooled").
    pub name: String,
    /// Samples (pooled: sum).
    pub samples: usize,
    /// One-step windows (pooled: sum).
    pub windows: usize,
    /// One-step grouped RMSE.
    pub one_step: OneStepSummary,
    /// One-step per-state RMSE.
    pub one_step_per_state: PerState,
    /// Derivative RMSE of the fused derivative.
    pub derivative: DerivativeSummary,
    /// Rollout (null with `--no-rollout`).
    pub rollout: Option<RolloutReport>,
    /// Uncertainty (null without a log-variance head).
    pub uncertainty: Option<Uncertainty>,
    /// `RMSE_all(Persistence) - RMSE_all(model)`; positive: the model wins.
    pub diff_vs_persistence: Option<f64>,
}

fn per_state(a: &SqAcc) -> StateValues {
    StateValues(a.per_state())
}

/// Builds a [`Summary`] from sums.
pub fn summarize(name: &str, samples: usize, os: &OneStepAcc, ro: Option<&RolloutAccs>) -> Summary {
    summarize_with(name, samples, os, ro, None, None)
}

/// [`summarize`] with the calibrated / adaptive sums (`conf`) and the Monte Carlo
/// rollout sums (`ro_unc`), when run.
pub fn summarize_with(
    name: &str,
    samples: usize,
    os: &OneStepAcc,
    ro: Option<&RolloutAccs>,
    conf: Option<&ConformalAcc>,
    ro_unc: Option<&RolloutUncAcc>,
) -> Summary {
    let m = os.model.groups();
    let p = os.persistence.groups();
    Summary {
        name: name.to_string(),
        samples,
        windows: os.model.n as usize,
        one_step: OneStepSummary {
            model: m,
            persistence: p,
            physics: os.physics.as_ref().map(SqAcc::groups),
        },
        one_step_per_state: PerState {
            model: per_state(&os.model),
            persistence: per_state(&os.persistence),
            physics: os.physics.as_ref().map(per_state),
        },
        derivative: DerivativeSummary {
            groups: os.derivative.groups(),
            per_state: per_state(&os.derivative),
        },
        rollout: ro.map(|r| RolloutReport {
            model: r.model.summary(),
            persistence: r.persistence.summary(),
            physics: r.physics.as_ref().map(RolloutAcc::summary),
            uncertainty: ro_unc.map(RolloutUncAcc::summary),
        }),
        uncertainty: match (os.uncertainty.as_ref(), conf) {
            (None, None) => None,
            (u, c) => {
                let mut s = u.map(|u| u.summary()).unwrap_or_default();
                if let Some(c) = c {
                    s.calibrated = c.calibrated.as_ref().map(IntervalAcc::summary);
                    s.adaptive = c.adaptive.as_ref().map(AdaptiveAcc::summary);
                }
                Some(s)
            }
        },
        // Null (not NaN, which JSON writes as null anyway) unless both RMSEs are finite,
        // so that `beats_persistence` is null too rather than `NaN > 0` = false.
        diff_vs_persistence: match (p.all, m.all) {
            (Some(a), Some(b)) if (a - b).is_finite() => Some(a - b),
            _ => None,
        },
    }
}

/// The summary of some flights pooled: their sums merged, then [`summarize`]d.
pub fn pool<'a>(name: &str, flights: impl IntoIterator<Item = &'a FlightResult>) -> Summary {
    let mut os = OneStepAcc::default();
    let mut ro: Option<RolloutAccs> = None;
    let mut conf: Option<ConformalAcc> = None;
    let mut ro_unc: Option<RolloutUncAcc> = None;
    let mut samples = 0;
    for f in flights {
        os.merge(&f.one_step);
        if let Some(c) = &f.conformal {
            conf.get_or_insert_with(ConformalAcc::default).merge(c);
        }
        if let Some(r) = &f.rollout_uncertainty {
            ro_unc.get_or_insert_with(RolloutUncAcc::default).merge(r);
        }
        samples += f.samples;
        if let Some(r) = &f.rollout {
            match ro.as_mut() {
                Some(a) => a.merge(r),
                None => ro = Some(r.clone()),
            }
        }
    }
    summarize_with(
        name,
        samples,
        &os,
        ro.as_ref(),
        conf.as_ref(),
        ro_unc.as_ref(),
    )
}

impl ReplayResult {
    /// Per-flight summaries.
    pub fn flight_summaries(&self) -> Vec<Summary> {
        self.flights
            .iter()
            .map(|f| {
                summarize_with(
                    &f.name,
                    f.samples,
                    &f.one_step,
                    f.rollout.as_ref(),
                    f.conformal.as_ref(),
                    f.rollout_uncertainty.as_ref(),
                )
            })
            .collect()
    }
    /// The pooled summary (sums over all flights).
    pub fn pooled(&self) -> Summary {
        pool("pooled", self.flights.iter())
    }
    /// Flight-level paired comparison of one-step all-state RMSE against Persistence.
    pub fn paired(&self) -> Paired {
        let d: Vec<f64> = self
            .flights
            .iter()
            .filter_map(|f| {
                Some(f.one_step.persistence.rmse(0..12)? - f.one_step.model.rmse(0..12)?)
            })
            .collect();
        paired(&d)
    }
}
