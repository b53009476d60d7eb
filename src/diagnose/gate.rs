//! Gate analysis (paper §4.4, docs/metrics.md "Gate"): for checkpoints with a trust gate,
//! per channel u, v, w, p, q, r the mean, standard deviation, minimum and quantiles of
//! the gate over the one-step windows; Spearman's correlation of the gate with the wind
//! magnitude and with the raw physics mismatch (|physics-only one-step error| of the
//! channel); and the high-wind minus low-wind mean gate.

use serde::Serialize;

use super::rank::{quantile_sorted, spearman};

/// Channel names of the gate.
pub const CHANNELS: [&str; 6] = ["u", "v", "w", "p", "q", "r"];
/// Quantiles reported.
pub const QUANTILES: [f64; 5] = [0.05, 0.25, 0.5, 0.75, 0.95];
/// Windows with wind magnitude at or below this quantile are "low wind", at or above
/// `1 - LOW_HIGH_QUANTILE` "high wind" (over the flight or the pool).
pub const LOW_HIGH_QUANTILE: f64 = 0.25;

/// The per-window values a gate analysis needs (kept for the pool: Spearman and
/// quantiles are not sums).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GateAcc {
    /// Gate per window.
    pub gate: Vec<[f64; 6]>,
    /// |wind| at the window's current sample.
    pub wind: Vec<f64>,
    /// |physics-only one-step error| per channel (NaN without physics).
    pub mismatch: Vec<[f64; 6]>,
}

impl GateAcc {
    /// Adds one window.
    pub fn push(&mut self, gate: &[f64; 6], wind: f64, mismatch: [f64; 6]) {
        self.gate.push(*gate);
        self.wind.push(wind);
        self.mismatch.push(mismatch);
    }
    /// Adds another flight.
    pub fn merge(&mut self, o: &GateAcc) {
        self.gate.extend_from_slice(&o.gate);
        self.wind.extend_from_slice(&o.wind);
        self.mismatch.extend_from_slice(&o.mismatch);
    }
    /// The report section (None without windows).
    pub fn summary(&self) -> Option<GateReport> {
        let n = self.gate.len();
        if n == 0 {
            return None;
        }
        let mut ws: Vec<f64> = self.wind.clone();
        ws.sort_by(f64::total_cmp);
        let lo_thr = quantile_sorted(&ws, LOW_HIGH_QUANTILE);
        let hi_thr = quantile_sorted(&ws, 1.0 - LOW_HIGH_QUANTILE);
        let split = hi_thr > lo_thr;
        let channels = (0..6)
            .map(|j| {
                let g: Vec<f64> = self.gate.iter().map(|r| r[j]).collect();
                let mean = g.iter().sum::<f64>() / n as f64;
                let sd = if n > 1 {
                    (g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
                } else {
                    0.0
                };
                let mut s = g.clone();
                s.sort_by(f64::total_cmp);
                let mm: Vec<f64> = self.mismatch.iter().map(|r| r[j]).collect();
                let mean_where = |f: &dyn Fn(f64) -> bool| {
                    let (sum, k) = g
                        .iter()
                        .zip(&self.wind)
                        .filter(|(_, w)| f(**w))
                        .fold((0.0, 0usize), |(s, k), (x, _)| (s + x, k + 1));
                    (k > 0).then(|| sum / k as f64)
                };
                let low = split.then(|| mean_where(&|w| w <= lo_thr)).flatten();
                let high = split.then(|| mean_where(&|w| w >= hi_thr)).flatten();
                GateChannel {
                    channel: CHANNELS[j],
                    mean,
                    sd,
                    min: s[0],
                    max: s[n - 1],
                    quantiles: QUANTILES.map(|p| [p, quantile_sorted(&s, p)]).to_vec(),
                    spearman_wind: spearman(&g, &self.wind),
                    spearman_physics_mismatch: spearman(&g, &mm),
                    low_wind_mean: low,
                    high_wind_mean: high,
                    high_minus_low_wind: match (high, low) {
                        (Some(h), Some(l)) => Some(h - l),
                        _ => None,
                    },
                }
            })
            .collect();
        Some(GateReport {
            windows: n as u64,
            low_wind_max: split.then_some(lo_thr),
            high_wind_min: split.then_some(hi_thr),
            channels,
        })
    }
}

/// One channel.
#[derive(Debug, Clone, Serialize)]
pub struct GateChannel {
    /// u, v, w, p, q, r.
    pub channel: &'static str,
    /// Mean gate.
    pub mean: f64,
    /// Sample standard deviation (n − 1).
    pub sd: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
    /// `[p, value]` at [`QUANTILES`].
    pub quantiles: Vec<[f64; 2]>,
    /// Spearman ρ of the gate with |wind|.
    pub spearman_wind: Option<f64>,
    /// Spearman ρ of the gate with |physics-only one-step error| of the channel.
    pub spearman_physics_mismatch: Option<f64>,
    /// Mean gate over the low-wind windows.
    pub low_wind_mean: Option<f64>,
    /// Mean gate over the high-wind windows.
    pub high_wind_mean: Option<f64>,
    /// high − low.
    pub high_minus_low_wind: Option<f64>,
}

/// report.json `gate` of a flight or the pool (null without a gate).
#[derive(Debug, Clone, Serialize)]
pub struct GateReport {
    /// Windows.
    pub windows: u64,
    /// Low wind: |wind| at or below this (m/s); null when the wind does not vary.
    pub low_wind_max: Option<f64>,
    /// High wind: |wind| at or above this (m/s).
    pub high_wind_min: Option<f64>,
    /// Per channel.
    pub channels: Vec<GateChannel>,
}
