//! Why a model fails on a flight: diagnostics computed from what the replay already
//! has (recorded states, controls, wind and the one-step outputs), per flight and pooled
//! (docs/metrics.md, docs/report-schema.md):
//! - `envelope`: the flight against the training envelope the card records;
//! - `noise`: the noise floor of the recorded states, and whose fault a loss to
//!   Persistence is;
//! - `regimes`: one-step RMSE binned by flight regime and in high-manoeuvre segments;
//! - `gate`: the trust-gate statistics of paper §4.4;
//! - `wind`: reruns with the recorded wind perturbed (`--wind`, `--wind-sweep`).
//!
//! [`findings`] ranks what explains most of the model's error, for the top of every
//! report.

pub mod envelope;
pub mod gate;
pub mod noise;
pub mod rank;
pub mod regimes;
pub mod wind;

use rayon::prelude::*;
use serde::Serialize;

use crate::metrics::{errors, SqAcc};
use crate::model::envelope::EnvelopeRange;
use crate::model::Model;
use crate::replay::{Inputs, ReplayResult};
use envelope::{EnvelopeAcc, EnvelopeReport, ErrAcc};
use gate::{GateAcc, GateReport};
use noise::{NoiseAcc, NoiseReport};
use regimes::{RegimeAcc, RegimesReport};

/// The sums of one flight (or the pool).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DiagAcc {
    /// Envelope sums (None when the card has no envelope).
    pub envelope: Option<EnvelopeAcc>,
    /// Noise sums.
    pub noise: NoiseAcc,
    /// Regime sums.
    pub regimes: RegimeAcc,
    /// Gate values (None without a gate).
    pub gate: Option<GateAcc>,
    /// Model, Persistence, physics one-step errors over all windows.
    pub all: ErrAcc,
}

impl DiagAcc {
    fn merge(&mut self, o: &DiagAcc) {
        match (self.envelope.as_mut(), &o.envelope) {
            (Some(a), Some(b)) => a.merge(b),
            (None, Some(b)) => self.envelope = Some(b.clone()),
            _ => {}
        }
        self.noise.merge(&o.noise);
        self.regimes.merge(&o.regimes);
        match (self.gate.as_mut(), &o.gate) {
            (Some(a), Some(b)) => a.merge(b),
            (None, Some(b)) => self.gate = Some(b.clone()),
            _ => {}
        }
        self.all.merge(&o.all);
    }
}

/// Mean absolute control rate over the window ending at `t` (Σ over the four controls
/// of `|u_k(i) − u_k(i−1)| / dt`, averaged over the window's H − 1 steps), 1/s.
pub fn control_activity(u: &[[f64; 4]], t: usize, h: usize, dt: f64) -> f64 {
    let a = t + 1 - h;
    if h < 2 {
        return 0.0;
    }
    let s: f64 = (a + 1..=t)
        .map(|i| (0..4).map(|k| (u[i][k] - u[i - 1][k]).abs()).sum::<f64>())
        .sum();
    s / ((h - 1) as f64 * dt)
}

/// Accumulates one flight: recorded states `x`, controls `u`, wind `w`, and the one-step
/// outputs `mean[i]`, `physics[i]`, `gate[i]` of the window ending at `h − 1 + i`.
#[allow(clippy::too_many_arguments)]
pub fn flight_acc(
    x: &[[f64; 12]],
    u: &[[f64; 4]],
    w: &[[f64; 3]],
    h: usize,
    dt: f64,
    x_scale: &[f64; 12],
    ranges: Option<&[Option<EnvelopeRange>; 20]>,
    mean: &[[f64; 12]],
    physics: Option<&[[f64; 12]]>,
    gate: Option<&[[f64; 6]]>,
) -> DiagAcc {
    let mut a = DiagAcc {
        envelope: ranges.map(|_| EnvelopeAcc::default()),
        noise: NoiseAcc::of_flight(x),
        gate: gate.map(|_| GateAcc::default()),
        ..Default::default()
    };
    let segs = regimes::manoeuvre_segments(x, x_scale, h, dt);
    a.regimes.segments = segs.len() as u64;
    a.regimes.segment_samples = segs.iter().map(|(s, e)| (e - s + 1) as u64).sum();
    a.regimes.segment_seconds = segs.iter().map(|(s, e)| (e - s) as f64 * dt).sum();
    let mut in_seg = vec![false; x.len()];
    for &(s, e) in &segs {
        in_seg[s..=e].iter_mut().for_each(|b| *b = true);
    }
    for (i, m) in mean.iter().enumerate() {
        let t = h - 1 + i;
        let target = &x[t + 1];
        let em = errors(m, target);
        let ep = errors(&x[t], target);
        let eph = physics.map(|p| errors(&p[i], target));
        let e = (&em, &ep, eph.as_ref());
        a.all.push(e.0, e.1, e.2);
        let q = envelope::quantities(&x[t], &u[t], &w[t]);
        if let (Some(r), Some(acc)) = (ranges, a.envelope.as_mut()) {
            acc.push(r, &q, e);
        }
        let vals = [
            q[envelope::AIRSPEED],
            x[t][6].abs().to_degrees(),
            q[envelope::ALPHA].abs().to_degrees(),
            q[envelope::WIND_SPEED],
            control_activity(u, t, h, dt),
        ];
        a.regimes.push(&vals, in_seg[t + 1], e);
        if let (Some(g), Some(acc)) = (gate, a.gate.as_mut()) {
            let mm = match &eph {
                Some(p) => std::array::from_fn(|j| p[j].abs()),
                None => [f64::NAN; 6],
            };
            acc.push(&g[i], q[envelope::WIND_SPEED], mm);
        }
    }
    a
}

/// report.json diagnostics of one flight or the pool.
#[derive(Debug, Clone, Serialize)]
pub struct Diagnostics {
    /// Training-envelope excursions (null when the card has no envelope).
    pub envelope: Option<EnvelopeReport>,
    /// Regime-binned one-step RMSE.
    pub regimes: RegimesReport,
    /// Gate statistics (null without a gate).
    pub gate: Option<GateReport>,
    /// Noise floor of the recorded states.
    pub noise_floor: NoiseReport,
    /// Wind-perturbation reruns (null unless `--wind` or `--wind-sweep`).
    pub wind_sweep: Option<wind::SweepReport>,
}

fn summarize(a: &DiagAcc, ranges: Option<&[Option<EnvelopeRange>; 20]>) -> Diagnostics {
    Diagnostics {
        envelope: match (&a.envelope, ranges) {
            (Some(e), Some(r)) => Some(e.summary(r)),
            _ => None,
        },
        regimes: a.regimes.summary(),
        gate: a.gate.as_ref().and_then(GateAcc::summary),
        noise_floor: a
            .noise
            .summary(&a.all.model.per_state(), &a.all.persistence.per_state()),
        wind_sweep: None,
    }
}

/// Everything the diagnostics found: per flight (input order), pooled, and the ranked
/// findings.
#[derive(Debug, Clone, Serialize)]
pub struct DiagnoseReport {
    /// Per flight, the order of the replay's flights.
    pub flights: Vec<Diagnostics>,
    /// Pooled over all flights.
    pub pooled: Diagnostics,
    /// What explains the error, most first (see [`findings`]).
    pub findings: Vec<Finding>,
    /// Per losing state group: whether the loss to Persistence is the model's or the data's.
    pub fault: Vec<Fault>,
}

/// Runs the diagnostics over a replay that kept its traces (`ReplayOptions::keep_traces`);
/// `inputs` are the flights it replayed, in the same order. Flights without traces are
/// left out of the pool and get empty sections.
pub fn diagnose(model: &Model, inputs: &Inputs, result: &ReplayResult) -> DiagnoseReport {
    let h = model.history();
    let dt = model.dt();
    let scale = model.x_scale();
    // (x_scale sizes the manoeuvre score; the findings weight by Persistence's error.)
    let ranges = model.card().envelope.as_ref().map(envelope::ranges);
    let accs: Vec<DiagAcc> = result
        .flights
        .par_iter()
        .zip(inputs.flights.par_iter())
        .map(|(f, inp)| {
            let Some(tr) = &f.traces else {
                return DiagAcc::default();
            };
            let ep = &inp.episode;
            flight_acc(
                &ep.state,
                &ep.controls,
                &ep.wind,
                h,
                dt,
                &scale,
                ranges.as_ref(),
                &tr.one_step.mean,
                tr.one_step.physics_mean.as_deref(),
                tr.one_step.gate.as_deref(),
            )
        })
        .collect();
    let mut pool = DiagAcc::default();
    for a in &accs {
        pool.merge(a);
    }
    let flights = accs.iter().map(|a| summarize(a, ranges.as_ref())).collect();
    let pooled = summarize(&pool, ranges.as_ref());
    let findings = findings(&pool, &pooled);
    let fault = faults(&pooled.noise_floor);
    DiagnoseReport {
        flights,
        pooled,
        findings,
        fault,
    }
}

/// One ranked finding.
#[derive(Debug, Clone, Serialize)]
pub struct Finding {
    /// `envelope`, `noise`, `regime`.
    pub kind: &'static str,
    /// Share of the model's normalised one-step squared error it accounts for (0..1).
    pub contribution: f64,
    /// One line of text.
    pub text: String,
}

/// Whose fault a group's loss to Persistence is.
#[derive(Debug, Clone, Serialize)]
pub struct Fault {
    /// State group.
    pub group: &'static str,
    /// `model` or `data`.
    pub fault: &'static str,
    /// Persistence RMSE / noise floor.
    pub persistence_over_floor: Option<f64>,
    /// One line of text.
    pub text: String,
}

/// Σ_j w_j sum_sq[j] over states `r`: squared errors weighted by [`weights`], so that
/// metres, m/s and rad add up.
fn normalised(a: &SqAcc, w: &[f64; 12], r: std::ops::Range<usize>) -> f64 {
    r.map(|j| a.sum_sq[j] * w[j]).sum()
}

/// `w_j = 1 / MSE_j(Persistence)` over all windows (0 where Persistence is exact): an
/// error counts in units of Persistence's error on the same state.
pub fn weights(persistence: &SqAcc) -> [f64; 12] {
    std::array::from_fn(|j| {
        let mse = persistence.sum_sq[j] / persistence.n.max(1) as f64;
        if mse > 0.0 {
            1.0 / mse
        } else {
            0.0
        }
    })
}

const GROUP_LABELS: [(&str, &str, std::ops::Range<usize>); 4] = [
    ("body_velocity", "body velocity", 0..3),
    ("angular_rate", "angular rate", 3..6),
    ("attitude", "attitude", 6..9),
    ("position", "position", 9..12),
];

fn faults(n: &NoiseReport) -> Vec<Fault> {
    n.groups
        .iter()
        .filter_map(|g| {
            let (m, p) = (g.model?, g.persistence?);
            if m <= p * 1.02 {
                return None;
            }
            let label = GROUP_LABELS.iter().find(|l| l.0 == g.group)?.1;
            let ratio = g.persistence_over_floor;
            let data = g.noise_dominated == Some(true);
            let text = if data {
                format!(
                    "{label}: loses to Persistence ({} vs {}), but Persistence is only {:.2}× the noise floor σ_n = {}: the recorded values are noise-dominated, the data's limit more than the model's",
                    crate::report::sig(Some(m)), crate::report::sig(Some(p)), ratio.unwrap_or(f64::NAN), crate::report::sig(g.floor))
            } else {
                format!(
                    "{label}: loses to Persistence ({} vs {}) with Persistence {} the noise floor σ_n = {}: the model's fault",
                    crate::report::sig(Some(m)), crate::report::sig(Some(p)),
                    ratio.map_or("–".to_string(), |r| format!("{r:.1}×")), crate::report::sig(g.floor))
            };
            Some(Fault {
                group: g.group,
                fault: if data { "data" } else { "model" },
                persistence_over_floor: ratio,
                text,
            })
        })
        .collect()
}

/// The findings, most error first: the windows outside the training envelope (their
/// share of the model's weighted one-step squared error), the noise floor (the share no
/// predictor can remove), each state group the model loses to Persistence in (its share,
/// with whose fault it is), and the regime bin whose share of the error most exceeds its
/// share of the windows. Shares are of `Σ_j w_j e_j²` over all windows and states, with
/// [`weights`] (docs/metrics.md "Findings").
pub fn findings(pool: &DiagAcc, pooled: &Diagnostics) -> Vec<Finding> {
    let scale = &weights(&pool.all.persistence);
    let total = normalised(&pool.all.model, scale, 0..12);
    if total.is_nan() || total <= 0.0 {
        return Vec::new();
    }
    let mut out = Vec::new();
    if let (Some(acc), Some(rep)) = (&pool.envelope, &pooled.envelope) {
        if let Some(text) = &rep.finding {
            let share = normalised(&acc.outside.model, scale, 0..12) / total;
            let n_out = rep.outside_any_fraction.unwrap_or(0.0);
            out.push(Finding {
                kind: "envelope",
                contribution: share,
                text: format!("{text}; {:.0} % of windows outside", n_out * 100.0),
            });
        }
    }
    for f in faults(&pooled.noise_floor) {
        let r = GROUP_LABELS
            .iter()
            .find(|l| l.0 == f.group)
            .map(|l| l.2.clone());
        let Some(r) = r else { continue };
        let share = normalised(&pool.all.model, scale, r) / total;
        out.push(Finding {
            kind: "noise",
            contribution: share,
            text: f.text,
        });
    }
    // The noise floor: n σ_j² of every state is in every predictor's error.
    let sig = pool.noise.sigmas();
    let n = pool.all.model.n as f64;
    let floor: f64 = (0..12)
        .map(|j| n * sig[j].unwrap_or(0.0).powi(2) * scale[j])
        .sum();
    if floor / total > 0.05 {
        let noisy: Vec<String> = pooled
            .noise_floor
            .groups
            .iter()
            .filter(|g| g.noise_dominated == Some(true))
            .filter_map(|g| GROUP_LABELS.iter().find(|l| l.0 == g.group))
            .map(|l| l.1.to_string())
            .collect();
        out.push(Finding {
            kind: "noise_floor",
            contribution: floor / total,
            text: format!(
                "measurement noise (σ_n from the differenced series) is {:.0} % of the model's error and no predictor can remove it{}",
                100.0 * floor / total,
                if noisy.is_empty() {
                    String::new()
                } else {
                    format!("; noise-dominated: {}", noisy.join(", "))
                }
            ),
        });
    }
    // The regime bin with the largest excess of error share over window share.
    let nw = pool.all.model.n as f64;
    let mut best: Option<(f64, f64, String)> = None;
    for (v, bins) in regimes::VARIABLES.iter().zip(&pool.regimes.bins) {
        for (k, b) in bins.iter().enumerate() {
            if b.model.n == 0 || nw == 0.0 {
                continue;
            }
            let share = normalised(&b.model, scale, 0..12) / total;
            let wshare = b.model.n as f64 / nw;
            let excess = share - wshare;
            if excess > 0.05 && best.as_ref().is_none_or(|x| excess > x.0) {
                let hi = v
                    .edges
                    .get(k + 1)
                    .map_or("∞".to_string(), |e| format!("{e}"));
                best = Some((
                    excess,
                    share,
                    format!(
                        "errors concentrate at {} {}–{} {}: {:.0} % of windows, {:.0} % of the model's error",
                        v.key.replace('_', " "),
                        v.edges[k],
                        hi,
                        v.unit,
                        wshare * 100.0,
                        share * 100.0
                    ),
                ));
            }
        }
    }
    if let Some((_, share, text)) = best {
        out.push(Finding {
            kind: "regime",
            contribution: share,
            text,
        });
    }
    out.sort_by(|a, b| b.contribution.total_cmp(&a.contribution));
    out
}
