//! Metrics of the paper (§4) exactly as `docs/metrics.md` defines them: grouped one-step
//! RMSE, derivative RMSE, rollout RMSE at fixed horizons, NLL, PICP, MPIW, calibration,
//! and the flight-level paired t interval against Persistence.
//!
//! Everything is accumulated as sums (squared errors, counts), so per-flight values and
//! pooled values come from the same code: pooled = sums over flights, never a mean of
//! per-flight RMSEs. The sums take one sample at a time ([`SqAcc::push_errors`]), so the
//! live shadow (`crate::shadow::score`) scores its steps with the same code as replay.

pub mod stats;

use std::ops::Range;
use std::sync::OnceLock;

use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;

use ustar_episode::frames::wrap_angle;

/// The state groups of the metrics, with the `all` group last.
pub const GROUPS: [(&str, Range<usize>); 5] = [
    ("body_velocity", 0..3),
    ("angular_rate", 3..6),
    ("attitude", 6..9),
    ("position", 9..12),
    ("all", 0..12),
];

/// Rollout horizons (label, seconds) of paper Table 7.
pub const HORIZONS: [(&str, f64); 6] = [
    ("0.2", 0.2),
    ("1", 1.0),
    ("3", 3.0),
    ("5", 5.0),
    ("10", 10.0),
    ("20", 20.0),
];

/// Nominal levels of the calibration curve.
pub const CALIBRATION_LEVELS: [f64; 11] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99];
const I90: usize = 8;
const I95: usize = 9;

/// Spacing of the normalised horizon curve (paper Fig. 9), seconds; the curve runs to
/// the end of the flight.
pub const CURVE_STEP_S: f64 = 0.2;

/// Error of state `j`: `wrap(pred - ref)` for the angles (j = 6, 7, 8), else the plain
/// difference.
pub fn state_error(j: usize, pred: f64, reference: f64) -> f64 {
    if (6..9).contains(&j) {
        wrap_angle(pred - reference)
    } else {
        pred - reference
    }
}

/// z of the two-sided 95 % interval, `Φ⁻¹(0.975)` (docs/metrics.md): the 0.95 entry of
/// [`z_levels`], as a constant.
pub const Z95: f64 = 1.959963984540054;

/// `z_p = Φ⁻¹((1 + p) / 2)` for each of [`CALIBRATION_LEVELS`].
pub fn z_levels() -> &'static [f64; 11] {
    static Z: OnceLock<[f64; 11]> = OnceLock::new();
    Z.get_or_init(|| CALIBRATION_LEVELS.map(|p| stats::normal_quantile((1.0 + p) / 2.0)))
}

/// Sums of squared errors per state over a number of rows, added one row at a time.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct SqAcc {
    /// Σ e² per state.
    #[serde(with = "crate::batch::bits")]
    pub sum_sq: [f64; 12],
    /// Rows added.
    pub n: u64,
}

/// RMSE of each state group (`null` with no data).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Groups {
    /// States 0-11.
    pub all: Option<f64>,
    /// States 0-2.
    pub body_velocity: Option<f64>,
    /// States 3-5.
    pub angular_rate: Option<f64>,
    /// States 6-8.
    pub attitude: Option<f64>,
    /// States 9-11.
    pub position: Option<f64>,
}

impl SqAcc {
    /// Adds one row of errors.
    #[inline]
    pub fn push(&mut self, e: &[f64; 12]) {
        for (s, e) in self.sum_sq.iter_mut().zip(e) {
            *s += e * e;
        }
        self.n += 1;
    }
    /// Adds the errors of one prediction against its reference ([`errors`]: angles
    /// wrapped) and returns them.
    #[inline]
    pub fn push_errors(&mut self, pred: &[f64; 12], reference: &[f64; 12]) -> [f64; 12] {
        let e = errors(pred, reference);
        self.push(&e);
        e
    }
    /// Adds another accumulator.
    pub fn merge(&mut self, o: &SqAcc) {
        for j in 0..12 {
            self.sum_sq[j] += o.sum_sq[j];
        }
        self.n += o.n;
    }
    /// RMSE over the states of `r` and all rows (`None` before the first row).
    pub fn rmse(&self, r: Range<usize>) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let len = r.len() as u64;
        let s: f64 = self.sum_sq[r].iter().sum();
        Some((s / (self.n * len) as f64).sqrt())
    }
    /// RMSE of every group of [`GROUPS`], in that order, with the group names.
    pub fn named_groups(&self) -> [(&'static str, Option<f64>); 5] {
        GROUPS.map(|(name, r)| (name, self.rmse(r)))
    }
    /// Per-state RMSE.
    pub fn per_state(&self) -> [Option<f64>; 12] {
        std::array::from_fn(|j| self.rmse(j..j + 1))
    }
    /// Group RMSEs.
    pub fn groups(&self) -> Groups {
        Groups {
            body_velocity: self.rmse(0..3),
            angular_rate: self.rmse(3..6),
            attitude: self.rmse(6..9),
            position: self.rmse(9..12),
            all: self.rmse(0..12),
        }
    }
}

/// Sums for the one-step uncertainty metrics.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct UncAcc {
    /// Count of `|e| <= z_p σ` per level (of [`CALIBRATION_LEVELS`]) and state.
    pub inside: [[u64; 12]; 11],
    /// Σ 2 z σ per state at 90 % and 95 %.
    #[serde(with = "crate::batch::bits")]
    pub width: [[f64; 12]; 2],
    /// Σ ½ (e²/σ² + s) per state.
    #[serde(with = "crate::batch::bits")]
    pub nll: [f64; 12],
    /// Σ Winkler interval score of the 95 % interval per state.
    pub score95: [f64; 12],
    /// Windows added.
    pub n: usize,
}

/// The uncertainty metrics of one flight or a pool.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Uncertainty {
    /// Fraction of (window, state) pairs inside the 90 % interval.
    pub picp90: Option<f64>,
    /// The same at 95 %.
    pub picp95: Option<f64>,
    /// Mean 90 % interval width (mixed units).
    pub mpiw90: Option<f64>,
    /// Mean 95 % interval width (mixed units).
    pub mpiw95: Option<f64>,
    /// Mean ½ (e²/σ² + s) (paper Eq. 18, no log 2π).
    pub nll: Option<f64>,
    /// `|PICP95 - 0.95|`.
    pub calibration_error95: Option<f64>,
    /// Mean Winkler interval score of the 95 % interval (mixed units).
    pub interval_score95: Option<f64>,
    /// `[nominal, observed]` at each of [`CALIBRATION_LEVELS`].
    pub calibration_curve: Vec<[f64; 2]>,
    /// PICP90, PICP95, MPIW95 and the interval score per state group (serialised as a
    /// map keyed by group).
    #[serde(serialize_with = "groups_as_map")]
    pub groups: Vec<GroupUncertainty>,
    /// The split-conformal intervals (with `--calibration`), else null.
    pub calibrated: Option<crate::conformal::CalibratedUncertainty>,
    /// The adaptive intervals (with `--adaptive`), else null.
    pub adaptive: Option<crate::conformal::AdaptiveUncertainty>,
}

fn groups_as_map<S: Serializer>(g: &[GroupUncertainty], s: S) -> Result<S::Ok, S::Error> {
    let mut m = s.serialize_map(Some(g.len()))?;
    for x in g {
        m.serialize_entry(
            &x.group,
            &serde_json::json!({"picp90": x.picp90, "picp95": x.picp95, "mpiw95": x.mpiw95,
                "interval_score95": x.interval_score95}),
        )?;
    }
    m.end()
}

/// One value per state; serialises as a map keyed by state name, in state order.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StateValues(pub [Option<f64>; 12]);

impl Serialize for StateValues {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(12))?;
        for (j, n) in ustar_episode::STATE_NAMES.iter().enumerate() {
            m.serialize_entry(n, &self.0[j])?;
        }
        m.end()
    }
}

/// Uncertainty of one state group.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct GroupUncertainty {
    /// Group name.
    pub group: String,
    /// PICP at 90 %.
    pub picp90: Option<f64>,
    /// PICP at 95 %.
    pub picp95: Option<f64>,
    /// MPIW at 95 %.
    pub mpiw95: Option<f64>,
    /// Mean interval score at 95 %.
    pub interval_score95: Option<f64>,
}

impl UncAcc {
    /// Adds one window: errors `e` (wrapped for angles) and log-variances `s`.
    pub fn push(&mut self, e: &[f64; 12], s: &[f64; 12]) {
        let z = z_levels();
        for j in 0..12 {
            let sigma = (s[j] / 2.0).exp();
            let a = e[j].abs();
            for (l, zl) in z.iter().enumerate() {
                if a <= zl * sigma {
                    self.inside[l][j] += 1;
                }
            }
            self.width[0][j] += 2.0 * z[I90] * sigma;
            self.width[1][j] += 2.0 * z[I95] * sigma;
            self.nll[j] += 0.5 * (e[j] * e[j] / (sigma * sigma) + s[j]);
            self.score95[j] += crate::conformal::interval_score(a, z[I95] * sigma, 0.05);
        }
        self.n += 1;
    }
    /// Adds another accumulator.
    pub fn merge(&mut self, o: &UncAcc) {
        for l in 0..11 {
            for j in 0..12 {
                self.inside[l][j] += o.inside[l][j];
            }
        }
        for k in 0..2 {
            for j in 0..12 {
                self.width[k][j] += o.width[k][j];
            }
        }
        for j in 0..12 {
            self.nll[j] += o.nll[j];
            self.score95[j] += o.score95[j];
        }
        self.n += o.n;
    }
    fn picp(&self, level: usize, r: Range<usize>) -> Option<f64> {
        (self.n > 0).then(|| {
            self.inside[level][r.clone()].iter().sum::<u64>() as f64 / (self.n * r.len()) as f64
        })
    }
    fn mpiw(&self, k: usize, r: Range<usize>) -> Option<f64> {
        (self.n > 0)
            .then(|| self.width[k][r.clone()].iter().sum::<f64>() / (self.n * r.len()) as f64)
    }
    fn mean_score(&self, r: Range<usize>) -> Option<f64> {
        (self.n > 0)
            .then(|| self.score95[r.clone()].iter().sum::<f64>() / (self.n * r.len()) as f64)
    }
    /// The metrics.
    pub fn summary(&self) -> Uncertainty {
        let all = 0..12;
        let picp95 = self.picp(I95, all.clone());
        Uncertainty {
            picp90: self.picp(I90, all.clone()),
            picp95,
            mpiw90: self.mpiw(0, all.clone()),
            mpiw95: self.mpiw(1, all.clone()),
            nll: (self.n > 0).then(|| self.nll.iter().sum::<f64>() / (self.n * 12) as f64),
            calibration_error95: picp95.map(|p| (p - 0.95).abs()),
            interval_score95: self.mean_score(all.clone()),
            calibration_curve: if self.n > 0 {
                CALIBRATION_LEVELS
                    .iter()
                    .enumerate()
                    .map(|(l, p)| [*p, self.picp(l, 0..12).unwrap_or(f64::NAN)])
                    .collect()
            } else {
                Vec::new()
            },
            groups: GROUPS
                .iter()
                .take(4)
                .map(|(g, r)| GroupUncertainty {
                    group: g.to_string(),
                    picp90: self.picp(I90, r.clone()),
                    picp95: self.picp(I95, r.clone()),
                    mpiw95: self.mpiw(1, r.clone()),
                    interval_score95: self.mean_score(r.clone()),
                })
                .collect(),
            calibrated: None,
            adaptive: None,
        }
    }
}

/// Reference derivative at every sample (docs/metrics.md "Derivative RMSE").
pub fn reference_derivative(x: &[[f64; 12]], dt: f64) -> Vec<[f64; 12]> {
    let n = x.len();
    let diff = |a: &[f64; 12], b: &[f64; 12], j: usize| {
        if (6..9).contains(&j) {
            wrap_angle(a[j] - b[j])
        } else {
            a[j] - b[j]
        }
    };
    (0..n)
        .map(|t| {
            std::array::from_fn(|j| {
                if n < 2 {
                    0.0
                } else if t == 0 {
                    diff(&x[1], &x[0], j) / dt
                } else if t == n - 1 {
                    diff(&x[n - 1], &x[n - 2], j) / dt
                } else {
                    diff(&x[t + 1], &x[t - 1], j) / (2.0 * dt)
                }
            })
        })
        .collect()
}

/// Row of errors `pred - reference` (angles wrapped).
#[inline]
pub fn errors(pred: &[f64; 12], reference: &[f64; 12]) -> [f64; 12] {
    std::array::from_fn(|j| state_error(j, pred[j], reference[j]))
}

/// One-step sums of one flight.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct OneStepAcc {
    /// Model mean errors.
    pub model: SqAcc,
    /// Persistence errors.
    pub persistence: SqAcc,
    /// Physics-only baseline errors, when the checkpoint has physics.
    pub physics: Option<SqAcc>,
    /// Derivative errors (plain differences).
    pub derivative: SqAcc,
    /// Uncertainty sums, when the checkpoint has a log-variance head.
    pub uncertainty: Option<UncAcc>,
}

impl OneStepAcc {
    /// Accumulates a flight: `x` the recorded states (N), `h` the history, `mean[i]`
    /// etc. the outputs of the window ending at `h - 1 + i`.
    pub fn from_flight(
        x: &[[f64; 12]],
        h: usize,
        dt: f64,
        mean: &[[f64; 12]],
        xdot: &[[f64; 12]],
        logvar: Option<&[[f64; 12]]>,
        physics: Option<&[[f64; 12]]>,
    ) -> OneStepAcc {
        let dref = reference_derivative(x, dt);
        let mut a = OneStepAcc {
            physics: physics.map(|_| SqAcc::default()),
            uncertainty: logvar.map(|_| UncAcc::default()),
            ..Default::default()
        };
        for (i, m) in mean.iter().enumerate() {
            let t = h - 1 + i;
            let target = &x[t + 1];
            let e = a.model.push_errors(m, target);
            a.persistence.push_errors(&x[t], target);
            if let (Some(p), Some(acc)) = (physics, a.physics.as_mut()) {
                acc.push_errors(&p[i], target);
            }
            let de: [f64; 12] = std::array::from_fn(|j| xdot[i][j] - dref[t][j]);
            a.derivative.push(&de);
            if let (Some(l), Some(acc)) = (logvar, a.uncertainty.as_mut()) {
                acc.push(&e, &l[i]);
            }
        }
        a
    }
    /// Adds another flight.
    pub fn merge(&mut self, o: &OneStepAcc) {
        self.model.merge(&o.model);
        self.persistence.merge(&o.persistence);
        merge_opt(&mut self.physics, &o.physics, SqAcc::merge);
        self.derivative.merge(&o.derivative);
        merge_opt(&mut self.uncertainty, &o.uncertainty, UncAcc::merge);
    }
}

fn merge_opt<T: Clone>(a: &mut Option<T>, b: &Option<T>, f: impl Fn(&mut T, &T)) {
    match (a.as_mut(), b) {
        (Some(x), Some(y)) => f(x, y),
        (None, Some(y)) => *a = Some(y.clone()),
        _ => {}
    }
}

/// Rollout sums of one predictor over one flight.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct RolloutAcc {
    /// Sums over the first `round(h / dt)` steps per horizon of [`HORIZONS`] (None when
    /// the flight is shorter).
    pub horizons: [Option<SqAcc>; 6],
    /// Sums over every step.
    pub whole: SqAcc,
    /// Normalised sums (error / `scalers.x.scale`) at every [`CURVE_STEP_S`] to the end.
    pub curve: Vec<SqAcc>,
    /// First rollout step with a non-finite prediction (a diverged rollout).
    pub diverged_at: Option<usize>,
    /// Spacing of `curve`, seconds (`round(0.2 / dt)` steps).
    #[serde(with = "crate::batch::bits")]
    pub curve_step_s: f64,
}

/// Rollout metrics of one predictor.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RolloutSummary {
    /// Horizon RMSE, all states (mixed units), keyed "0.2", "1", "3", "5", "10", "20".
    pub horizons: Horizons,
    /// Whole-flight RMSE per group.
    pub whole_flight: Groups,
    /// Whole-flight RMSE of the positions (metres).
    pub position_rmse: Option<f64>,
    /// `[horizon_s, normalised RMSE]` points.
    pub normalised_curve: Vec<[f64; 2]>,
    /// First rollout step whose prediction was not finite, when it diverged.
    pub diverged_at_step: Option<usize>,
}

/// Horizon values in [`HORIZONS`] order; serialises as an ordered map.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Horizons(pub [Option<f64>; 6]);

impl Serialize for Horizons {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(6))?;
        for (k, (label, _)) in HORIZONS.iter().enumerate() {
            m.serialize_entry(label, &self.0[k])?;
        }
        m.end()
    }
}

/// Steps of a horizon: `round(h / dt)`.
pub fn horizon_steps(h: f64, dt: f64) -> usize {
    (h / dt).round() as usize
}

impl RolloutAcc {
    /// Accumulates predictions `pred[k]` of samples `h + k` against the recorded `x`.
    /// Non-finite predictions mark the rollout as diverged: sums that would include them
    /// become unavailable (`None`, whole flight: NaN).
    pub fn from_flight(
        x: &[[f64; 12]],
        h: usize,
        dt: f64,
        x_scale: &[f64; 12],
        pred: &[[f64; 12]],
    ) -> RolloutAcc {
        let k = pred.len();
        let mut a = RolloutAcc {
            curve_step_s: horizon_steps(CURVE_STEP_S, dt).max(1) as f64 * dt,
            ..Default::default()
        };
        let nh: Vec<usize> = HORIZONS
            .iter()
            .map(|(_, s)| horizon_steps(*s, dt))
            .collect();
        let curve_steps: Vec<usize> = {
            let step = horizon_steps(CURVE_STEP_S, dt).max(1);
            (1..=k / step).map(|i| i * step).collect()
        };
        let mut run = SqAcc::default();
        let mut nrun = SqAcc::default();
        let mut ci = 0;
        let mut hs: [Option<SqAcc>; 6] = Default::default();
        for (s, p) in pred.iter().enumerate() {
            let e = errors(p, &x[h + s]);
            if a.diverged_at.is_none() && e.iter().any(|v| !v.is_finite()) {
                a.diverged_at = Some(s);
            }
            run.push(&e);
            let en: [f64; 12] = std::array::from_fn(|j| e[j] / x_scale[j]);
            nrun.push(&en);
            for (i, &n) in nh.iter().enumerate() {
                if s + 1 == n {
                    hs[i] = Some(run.clone());
                }
            }
            while ci < curve_steps.len() && curve_steps[ci] == s + 1 {
                a.curve.push(nrun.clone());
                ci += 1;
            }
        }
        a.horizons = hs;
        a.whole = run;
        a
    }

    /// Adds another flight (horizons and curve points from the flights that have them).
    pub fn merge(&mut self, o: &RolloutAcc) {
        for i in 0..6 {
            merge_opt(&mut self.horizons[i], &o.horizons[i], SqAcc::merge);
        }
        self.whole.merge(&o.whole);
        for (i, c) in o.curve.iter().enumerate() {
            if i < self.curve.len() {
                self.curve[i].merge(c);
            } else {
                self.curve.push(c.clone());
            }
        }
        if self.diverged_at.is_none() {
            self.diverged_at = o.diverged_at;
        }
        if self.curve_step_s == 0.0 {
            self.curve_step_s = o.curve_step_s;
        }
    }

    /// The metrics; values touched by a non-finite prediction are `None`.
    pub fn summary(&self) -> RolloutSummary {
        let fin = |v: Option<f64>| v.filter(|x| x.is_finite());
        let g = self.whole.groups();
        RolloutSummary {
            horizons: Horizons(std::array::from_fn(|i| {
                fin(self.horizons[i].as_ref().and_then(|a| a.rmse(0..12)))
            })),
            whole_flight: Groups {
                all: fin(g.all),
                body_velocity: fin(g.body_velocity),
                angular_rate: fin(g.angular_rate),
                attitude: fin(g.attitude),
                position: fin(g.position),
            },
            position_rmse: fin(g.position),
            normalised_curve: self
                .curve
                .iter()
                .enumerate()
                .filter_map(|(i, c)| {
                    fin(c.rmse(0..12))
                        .map(|v| [((i + 1) as f64 * self.curve_step_s * 1e9).round() / 1e9, v])
                })
                .collect(),
            diverged_at_step: self.diverged_at,
        }
    }
}

/// Flight-level paired comparison (docs/metrics.md).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Paired {
    /// Mean of `d_i = RMSE_all(Persistence) - RMSE_all(model)`; positive: the model wins.
    pub mean_diff: Option<f64>,
    /// Standard deviation of d (denominator n - 1).
    pub sd: Option<f64>,
    /// Lower end of the two-sided 95 % Student t interval.
    pub ci95_low: Option<f64>,
    /// Upper end.
    pub ci95_high: Option<f64>,
    /// `t_{0.975, n-1}`.
    pub t_crit: Option<f64>,
    /// Flights compared.
    pub n: usize,
    /// Flights where the model's one-step RMSE is below Persistence's.
    pub model_wins: usize,
}

/// The paired t interval of the differences `d`.
pub fn paired(d: &[f64]) -> Paired {
    let n = d.len();
    let mut p = Paired {
        n,
        model_wins: d.iter().filter(|v| **v > 0.0).count(),
        ..Default::default()
    };
    if n == 0 {
        return p;
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    p.mean_diff = Some(mean);
    if n >= 2 {
        let var = d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let sd = var.sqrt();
        let t = stats::t_quantile(0.975, (n - 1) as f64);
        let half = t * sd / (n as f64).sqrt();
        p.sd = Some(sd);
        p.t_crit = Some(t);
        p.ci95_low = Some(mean - half);
        p.ci95_high = Some(mean + half);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_errors_wrap() {
        assert!((state_error(8, 3.1, -3.1) - (6.2 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
        assert_eq!(state_error(9, 3.1, -3.1), 6.2);
    }

    #[test]
    fn z95_is_the_095_calibration_level() {
        assert_eq!(CALIBRATION_LEVELS[I95], 0.95);
        assert_eq!(z_levels()[I95].to_bits(), Z95.to_bits());
    }

    #[test]
    fn named_groups_follow_groups() {
        let mut a = SqAcc::default();
        let e = a.push_errors(&[1.0; 12], &[0.0; 12]);
        assert_eq!(e, [1.0; 12]);
        let g = a.named_groups();
        assert_eq!(g.map(|(n, _)| n), GROUPS.map(|(n, _)| n));
        assert_eq!(g[4], ("all", a.rmse(0..12)));
    }

    #[test]
    fn pooled_rmse_is_not_mean_of_rmses() {
        let mut a = SqAcc::default();
        a.push(&[1.0; 12]);
        let mut b = SqAcc::default();
        for _ in 0..3 {
            b.push(&[3.0; 12]);
        }
        a.merge(&b);
        assert!((a.rmse(0..12).unwrap() - (28.0f64 / 4.0).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn paired_interval_matches_hand_computation() {
        let d = [0.1, 0.3, 0.2, 0.4];
        let p = paired(&d);
        let mean = 0.25;
        let sd = (((0.15f64).powi(2) + 0.05f64.powi(2) * 2.0 + 0.15f64.powi(2)) / 3.0).sqrt();
        let half = 3.182446305284263 * sd / 2.0;
        assert!((p.mean_diff.unwrap() - mean).abs() < 1e-15);
        assert!((p.ci95_low.unwrap() - (mean - half)).abs() < 1e-9);
        assert!((p.ci95_high.unwrap() - (mean + half)).abs() < 1e-9);
        assert_eq!(paired(&[0.5]).ci95_low, None);
        assert_eq!(paired(&[]).mean_diff, None);
    }

    #[test]
    fn uncertainty_counts_follow_the_definition() {
        let mut u = UncAcc::default();
        // σ = 1 (s = 0): an error of 1.7 is outside the 90 % interval (z = 1.645) and
        // inside the 95 % one (z = 1.96).
        u.push(&[1.7; 12], &[0.0; 12]);
        let s = u.summary();
        assert_eq!(s.picp90, Some(0.0));
        assert_eq!(s.picp95, Some(1.0));
        assert!((s.nll.unwrap() - 0.5 * 1.7 * 1.7).abs() < 1e-15);
        assert!((s.mpiw95.unwrap() - 2.0 * 1.959963984540054).abs() < 1e-12);
        assert!((s.calibration_error95.unwrap() - 0.05).abs() < 1e-15);
    }

    #[test]
    fn horizons_need_enough_steps() {
        let x = vec![[0.0; 12]; 60];
        let pred = vec![[1.0; 12]; 10];
        let a = RolloutAcc::from_flight(&x, 50, 0.02, &[1.0; 12], &pred);
        let s = a.summary();
        assert_eq!(s.horizons.0[0], Some(1.0));
        assert_eq!(s.horizons.0[1], None);
        assert_eq!(s.normalised_curve, vec![[0.2, 1.0]]);
    }

    #[test]
    fn reference_derivative_wraps_angles() {
        let mut x = vec![[0.0; 12]; 3];
        x[0][8] = 3.1;
        x[1][8] = -3.13;
        x[2][8] = -3.1;
        let d = reference_derivative(&x, 0.02);
        let want = wrap_angle(-3.1 - 3.1) / 0.04;
        assert!((d[1][8] - want).abs() < 1e-9);
    }
}
