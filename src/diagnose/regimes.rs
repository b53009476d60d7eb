//! Regime-binned one-step RMSE (docs/metrics.md "Regimes"): the model, Persistence and
//! the physics-only branch per state group, with the windows binned by airspeed, |bank|,
//! |angle of attack|, wind speed and control activity at the window's current sample,
//! plus the paper's high-manoeuvre segments (§4.3).

use serde::Serialize;

use super::envelope::{ErrAcc, ErrGroups};
use super::rank::quantile;

/// A binned variable: key, unit, bin edges (the last bin is open above).
pub struct Variable {
    /// report.json key.
    pub key: &'static str,
    /// Unit of the edges.
    pub unit: &'static str,
    /// Lower edges of the bins; bin k is `[edges[k], edges[k+1])`, the last one open.
    pub edges: &'static [f64],
}

/// The binned variables, in report order.
pub const VARIABLES: [Variable; 5] = [
    Variable {
        key: "airspeed",
        unit: "m/s",
        edges: &[0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0],
    },
    Variable {
        key: "abs_bank",
        unit: "deg",
        edges: &[0.0, 5.0, 15.0, 30.0, 45.0],
    },
    Variable {
        key: "abs_alpha",
        unit: "deg",
        edges: &[0.0, 2.0, 5.0, 10.0],
    },
    Variable {
        key: "wind_speed",
        unit: "m/s",
        edges: &[0.0, 1.0, 2.0, 5.0, 10.0],
    },
    Variable {
        key: "control_activity",
        unit: "1/s",
        edges: &[0.0, 0.05, 0.2, 1.0],
    },
];

/// Maneuver-score quantile that qualifies a sample (paper §4.3: 75th percentile).
pub const MANOEUVRE_QUANTILE: f64 = 0.75;
/// Qualifying intervals this close (s) are merged.
pub const MANOEUVRE_MERGE_S: f64 = 0.10;
/// Merged intervals at least this long (s) are kept.
pub const MANOEUVRE_MIN_S: f64 = 0.20;

/// Maneuver score `m_t = min(1, ‖(p, q, r) / S_x[3..6]‖ / √3)` (training/PROTOCOL.md, L_pos).
pub fn manoeuvre_score(x: &[f64; 12], x_scale: &[f64; 12]) -> f64 {
    let s: f64 = (3..6).map(|j| (x[j] / x_scale[j]).powi(2)).sum();
    (s.sqrt() / 3f64.sqrt()).min(1.0)
}

/// High-manoeuvre segments of a flight as inclusive sample ranges `[start, end]`: among
/// the post-warm-start samples `t >= h`, those with a score at or above the flight's
/// 75th percentile; runs separated by at most 0.10 s merged; merged runs lasting
/// (`(end − start) dt`) at least 0.20 s kept.
pub fn manoeuvre_segments(
    x: &[[f64; 12]],
    x_scale: &[f64; 12],
    h: usize,
    dt: f64,
) -> Vec<(usize, usize)> {
    if x.len() <= h {
        return Vec::new();
    }
    let score: Vec<f64> = x[h..].iter().map(|s| manoeuvre_score(s, x_scale)).collect();
    let Some(thr) = quantile(&score, MANOEUVRE_QUANTILE) else {
        return Vec::new();
    };
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for (i, &m) in score.iter().enumerate() {
        if m < thr {
            continue;
        }
        let t = h + i;
        match runs.last_mut() {
            Some((_, e)) if (t - *e) as f64 * dt <= MANOEUVRE_MERGE_S + 1e-9 => *e = t,
            _ => runs.push((t, t)),
        }
    }
    runs.retain(|(s, e)| (e - s) as f64 * dt >= MANOEUVRE_MIN_S - 1e-9);
    runs
}

/// Regime sums of one flight or the pool.
#[derive(Debug, Clone, PartialEq)]
pub struct RegimeAcc {
    /// Per variable, per bin.
    pub bins: Vec<Vec<ErrAcc>>,
    /// Windows whose target sample lies in a high-manoeuvre segment.
    pub manoeuvre: ErrAcc,
    /// Segments.
    pub segments: u64,
    /// Samples in segments.
    pub segment_samples: u64,
    /// Seconds in segments (Σ (end − start) dt).
    pub segment_seconds: f64,
}

impl Default for RegimeAcc {
    fn default() -> Self {
        RegimeAcc {
            bins: VARIABLES
                .iter()
                .map(|v| vec![ErrAcc::default(); v.edges.len()])
                .collect(),
            manoeuvre: ErrAcc::default(),
            segments: 0,
            segment_samples: 0,
            segment_seconds: 0.0,
        }
    }
}

fn bin(edges: &[f64], v: f64) -> Option<usize> {
    if !v.is_finite() || v < edges[0] {
        return None;
    }
    Some(edges.iter().rposition(|e| v >= *e).unwrap_or(0))
}

impl RegimeAcc {
    /// Adds one window: `vals` the five variables at its current sample, `in_segment`
    /// whether its target is in a high-manoeuvre segment, `e` the three predictors' errors.
    pub fn push(
        &mut self,
        vals: &[f64; 5],
        in_segment: bool,
        e: (&[f64; 12], &[f64; 12], Option<&[f64; 12]>),
    ) {
        for (k, v) in VARIABLES.iter().enumerate() {
            if let Some(b) = bin(v.edges, vals[k]) {
                self.bins[k][b].push(e.0, e.1, e.2);
            }
        }
        if in_segment {
            self.manoeuvre.push(e.0, e.1, e.2);
        }
    }
    /// Adds another accumulator.
    pub fn merge(&mut self, o: &RegimeAcc) {
        for (a, b) in self.bins.iter_mut().zip(&o.bins) {
            for (x, y) in a.iter_mut().zip(b) {
                x.merge(y);
            }
        }
        self.manoeuvre.merge(&o.manoeuvre);
        self.segments += o.segments;
        self.segment_samples += o.segment_samples;
        self.segment_seconds += o.segment_seconds;
    }
    /// The report section (bins without windows left out).
    pub fn summary(&self) -> RegimesReport {
        let variables = VARIABLES
            .iter()
            .zip(&self.bins)
            .map(|(v, bins)| RegimeVariable {
                variable: v.key,
                unit: v.unit,
                bins: bins
                    .iter()
                    .enumerate()
                    .filter(|(_, a)| a.model.n > 0)
                    .map(|(k, a)| RegimeBin {
                        range: [
                            v.edges[k],
                            v.edges.get(k + 1).copied().unwrap_or(f64::INFINITY),
                        ]
                        .map(|x| x.is_finite().then_some(x)),
                        one_step: a.summary(),
                    })
                    .collect(),
            })
            .collect();
        let fast = |a: &crate::metrics::SqAcc| {
            (a.n > 0).then(|| (a.sum_sq[1..6].iter().sum::<f64>() / (a.n * 5) as f64).sqrt())
        };
        RegimesReport {
            variables,
            high_manoeuvre: Manoeuvre {
                segments: self.segments,
                samples: self.segment_samples,
                seconds: self.segment_seconds,
                one_step: self.manoeuvre.summary(),
                fast_state_rmse: FastState {
                    model: fast(&self.manoeuvre.model),
                    persistence: fast(&self.manoeuvre.persistence),
                    physics: self.manoeuvre.physics.as_ref().and_then(fast),
                },
            },
        }
    }
}

/// One bin.
#[derive(Debug, Clone, Serialize)]
pub struct RegimeBin {
    /// `[low, high)`, high null for the open last bin.
    pub range: [Option<f64>; 2],
    /// One-step RMSE of the three predictors over the bin's windows.
    pub one_step: ErrGroups,
}

/// One binned variable.
#[derive(Debug, Clone, Serialize)]
pub struct RegimeVariable {
    /// Key ([`VARIABLES`]).
    pub variable: &'static str,
    /// Unit of the bin edges.
    pub unit: &'static str,
    /// Bins with windows.
    pub bins: Vec<RegimeBin>,
}

/// RMSE over the fast states v, w, p, q, r (paper §4.3).
#[derive(Debug, Clone, Serialize)]
pub struct FastState {
    /// The model.
    pub model: Option<f64>,
    /// Persistence.
    pub persistence: Option<f64>,
    /// Physics-only.
    pub physics: Option<f64>,
}

/// The high-manoeuvre segments.
#[derive(Debug, Clone, Serialize)]
pub struct Manoeuvre {
    /// Segments retained.
    pub segments: u64,
    /// Samples in them.
    pub samples: u64,
    /// Total duration, s.
    pub seconds: f64,
    /// One-step RMSE over the windows whose target is in a segment.
    pub one_step: ErrGroups,
    /// Fast-state RMSE there.
    pub fast_state_rmse: FastState,
}

/// report.json `regimes` of a flight or the pool.
#[derive(Debug, Clone, Serialize)]
pub struct RegimesReport {
    /// Binned variables.
    pub variables: Vec<RegimeVariable>,
    /// High-manoeuvre segments.
    pub high_manoeuvre: Manoeuvre,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same series as training/tests/test_diagnose.py `test_manoeuvre_segments`.
    #[test]
    fn segments_merge_and_drop_as_documented() {
        let mut x = vec![[0.0; 12]; 200];
        let scale = [1.0; 12];
        // Bursts of p: 20..40 (0.38 s), 44..60 (gap 0.08 s: merged), 100..105 (0.08 s: dropped).
        for (a, b) in [(20, 40), (44, 60), (100, 105)] {
            for s in &mut x[a..b] {
                s[3] = 1.0;
            }
        }
        for (k, s) in x.iter_mut().enumerate() {
            s[4] = 1e-3 * k as f64 / 200.0;
        }
        let seg = manoeuvre_segments(&x, &scale, 10, 0.02);
        assert_eq!(seg.first().copied(), Some((20, 59)), "{seg:?}");
        assert!(
            !seg.iter().any(|&(s, _)| (100..105).contains(&s)),
            "{seg:?}"
        );
    }
}
