//! Intervals that can be trusted: split conformal calibration of the one-step intervals
//! (a calibration file made by `ustar calibrate`), adaptive online coverage (quantile
//! tracking on the time-ordered stream) and the interval metrics of both (docs/metrics.md
//! "Conformal intervals").
//!
//! The conformity score of state j in one window is `|e_j| / σ_j` (checkpoints with a
//! log-variance head, `σ_j = exp(s_j / 2)`) or `|e_j|` (checkpoints without one: σ = 1),
//! with `e` the wrapped error of [`crate::metrics::errors`]. Every interval is `μ ± q σ`;
//! a calibration with a local scale ([`local`], the default of `ustar calibrate`)
//! multiplies σ by the flight's running residual scale ŝ_t first.

pub mod adaptive;
pub mod file;
pub mod local;
pub mod trajectory;

use std::ops::Range;

use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;

use crate::metrics::{errors, GROUPS};
use crate::model::FlightOneStep;

pub use adaptive::{AdaptiveAcc, AdaptiveUncertainty, DEFAULT_GAMMA};
pub use file::{calibrate, Calibration, CalibrationError, LoadedCalibration, ScoreKind};
pub use local::{localise, LocalScale, LocalScaleParams};

/// The two levels every report shows (PICP90/95, MPIW90/95); the interval score is at the
/// second.
pub const REPORT_LEVELS: [f64; 2] = [0.9, 0.95];

/// The split-conformal quantile of `scores` at `level` (finite-sample corrected): the
/// `ceil((n + 1) level)`-th smallest score. `None` when that rank exceeds n (too few
/// scores for the level: the interval would be infinite) or when a score is not finite.
pub fn split_quantile(scores: &mut [f64], level: f64) -> Option<f64> {
    let n = scores.len();
    if n == 0 || !(0.0..1.0).contains(&level) || scores.iter().any(|s| !s.is_finite()) {
        return None;
    }
    // The rank in exact arithmetic: (n + 1) level, with a tolerance so that, e.g.,
    // 19 * 0.95 = 18.05 is not rounded up by a last-bit error of 0.95.
    let r = (n as f64 + 1.0) * level;
    let k = (r - 1e-9 * r.max(1.0)).ceil().max(1.0) as usize;
    if k > n {
        return None;
    }
    let (_, kth, _) = scores.select_nth_unstable_by(k - 1, |a, b| a.total_cmp(b));
    Some(*kth)
}

/// One window's wrapped errors and interval scales σ (see [`window_residuals`]).
pub type Residual = ([f64; 12], [f64; 12]);

/// Errors and interval scales of every one-step window of one flight: `e[i]` the wrapped
/// error of the window ending at `h - 1 + i`, `sigma[i]` its `σ` (all 1 without a
/// log-variance head).
pub fn window_residuals(
    x: &[[f64; 12]],
    h: usize,
    os: &FlightOneStep,
) -> Vec<([f64; 12], [f64; 12])> {
    os.mean
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let e = errors(m, &x[h + i]);
            let s = match &os.logvar {
                Some(l) => l[i].map(|v| (v / 2.0).exp()),
                None => [1.0; 12],
            };
            (e, s)
        })
        .collect()
}

/// Winkler interval score of the symmetric interval `μ ± w` at miscoverage `alpha` for the
/// absolute error `a = |y - μ|`: `2w + (2 / alpha) max(0, a - w)`.
#[inline]
pub fn interval_score(a: f64, w: f64, alpha: f64) -> f64 {
    2.0 * w + (2.0 / alpha) * (a - w).max(0.0)
}

/// Sums of the interval metrics at [`REPORT_LEVELS`] for fixed per-state factors (the
/// split-conformal calibration): interval `μ_j ± q_{l,j} σ_j`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IntervalAcc {
    /// Count of `|e_j| <= q σ_j` per level and state.
    pub inside: [[u64; 12]; 2],
    /// Σ `2 q σ_j` per level and state.
    pub width: [[f64; 12]; 2],
    /// Σ interval score at the second level per state.
    pub score: [f64; 12],
    /// Windows added.
    pub n: u64,
}

impl IntervalAcc {
    /// Adds one window: errors `e`, scales `sigma`, factors `q[l][j]` per level and state.
    pub fn push(&mut self, e: &[f64; 12], sigma: &[f64; 12], q: &[[f64; 12]; 2]) {
        let alpha = adaptive::ALPHA;
        for j in 0..12 {
            let a = e[j].abs();
            for (l, ql) in q.iter().enumerate() {
                let w = ql[j] * sigma[j];
                if a <= w {
                    self.inside[l][j] += 1;
                }
                self.width[l][j] += 2.0 * w;
            }
            self.score[j] += interval_score(a, q[1][j] * sigma[j], alpha);
        }
        self.n += 1;
    }
    /// Adds another accumulator.
    pub fn merge(&mut self, o: &IntervalAcc) {
        for l in 0..2 {
            for j in 0..12 {
                self.inside[l][j] += o.inside[l][j];
                self.width[l][j] += o.width[l][j];
            }
        }
        for j in 0..12 {
            self.score[j] += o.score[j];
        }
        self.n += o.n;
    }
    fn frac(&self, l: usize, r: Range<usize>) -> Option<f64> {
        (self.n > 0).then(|| {
            self.inside[l][r.clone()].iter().sum::<u64>() as f64 / (self.n * r.len() as u64) as f64
        })
    }
    fn mean(v: &[f64], n: u64) -> Option<f64> {
        (n > 0).then(|| v.iter().sum::<f64>() / (n * v.len() as u64) as f64)
    }
    /// The metrics.
    pub fn summary(&self) -> CalibratedUncertainty {
        let all = 0..12;
        CalibratedUncertainty {
            picp90: self.frac(0, all.clone()),
            picp95: self.frac(1, all.clone()),
            mpiw90: Self::mean(&self.width[0], self.n),
            mpiw95: Self::mean(&self.width[1], self.n),
            interval_score95: Self::mean(&self.score, self.n),
            groups: GROUPS
                .iter()
                .take(4)
                .map(|(g, r)| IntervalGroup {
                    group: g,
                    picp90: self.frac(0, r.clone()),
                    picp95: self.frac(1, r.clone()),
                    mpiw95: Self::mean(&self.width[1][r.clone()], self.n),
                    interval_score95: Self::mean(&self.score[r.clone()], self.n),
                })
                .collect(),
        }
    }
}

/// `uncertainty.calibrated` of report.json: the split-conformal intervals.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CalibratedUncertainty {
    /// Fraction of (window, state) pairs inside the calibrated 90 % interval.
    pub picp90: Option<f64>,
    /// The same at 95 %.
    pub picp95: Option<f64>,
    /// Mean calibrated 90 % width (mixed units).
    pub mpiw90: Option<f64>,
    /// Mean calibrated 95 % width (mixed units).
    pub mpiw95: Option<f64>,
    /// Mean Winkler interval score of the calibrated 95 % interval (mixed units).
    pub interval_score95: Option<f64>,
    /// Per state group, serialised as a map keyed by group.
    #[serde(serialize_with = "groups_as_map")]
    pub groups: Vec<IntervalGroup>,
}

/// Interval metrics of one state group.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct IntervalGroup {
    /// Group name.
    #[serde(skip)]
    pub group: &'static str,
    /// PICP at 90 %.
    pub picp90: Option<f64>,
    /// PICP at 95 %.
    pub picp95: Option<f64>,
    /// MPIW at 95 %.
    pub mpiw95: Option<f64>,
    /// Interval score at 95 %.
    pub interval_score95: Option<f64>,
}

fn groups_as_map<S: Serializer>(g: &[IntervalGroup], s: S) -> Result<S::Ok, S::Error> {
    let mut m = s.serialize_map(Some(g.len()))?;
    for x in g {
        m.serialize_entry(x.group, x)?;
    }
    m.end()
}

/// What replay computes per flight beyond the raw intervals: the calibrated intervals
/// (with `--calibration`) and the adaptive ones (with `--adaptive`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ConformalAcc {
    /// Split-conformal sums.
    pub calibrated: Option<IntervalAcc>,
    /// Adaptive sums.
    pub adaptive: Option<AdaptiveAcc>,
}

impl ConformalAcc {
    /// Adds another flight.
    pub fn merge(&mut self, o: &ConformalAcc) {
        match (self.calibrated.as_mut(), &o.calibrated) {
            (Some(a), Some(b)) => a.merge(b),
            (None, Some(b)) => self.calibrated = Some(b.clone()),
            _ => {}
        }
        match (self.adaptive.as_mut(), &o.adaptive) {
            (Some(a), Some(b)) => a.merge(b),
            (None, Some(b)) => self.adaptive = Some(b.clone()),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_quantile_is_the_corrected_rank() {
        // n = 19 at 0.95: rank ceil(20 * 0.95) = 19, the largest.
        let mut s: Vec<f64> = (1..=19).map(f64::from).collect();
        assert_eq!(split_quantile(&mut s, 0.95), Some(19.0));
        // n = 18: rank 19 > 18, no finite quantile.
        let mut s: Vec<f64> = (1..=18).map(f64::from).collect();
        assert_eq!(split_quantile(&mut s, 0.95), None);
        // n = 99 at 0.9: rank 90.
        let mut s: Vec<f64> = (1..=99).rev().map(f64::from).collect();
        assert_eq!(split_quantile(&mut s, 0.9), Some(90.0));
        assert_eq!(split_quantile(&mut [1.0, f64::NAN], 0.5), None);
    }

    #[test]
    fn interval_score_penalises_misses() {
        assert_eq!(interval_score(0.5, 1.0, 0.05), 2.0);
        assert!((interval_score(2.0, 1.0, 0.05) - (2.0 + 40.0)).abs() < 1e-12);
    }

    #[test]
    fn interval_acc_counts_per_level() {
        let mut a = IntervalAcc::default();
        let q = [[1.0; 12], [2.0; 12]];
        a.push(&[1.5; 12], &[1.0; 12], &q);
        let s = a.summary();
        assert_eq!(s.picp90, Some(0.0));
        assert_eq!(s.picp95, Some(1.0));
        assert_eq!(s.mpiw95, Some(4.0));
        assert_eq!(s.interval_score95, Some(4.0));
        assert_eq!(s.groups.len(), 4);
    }
}
