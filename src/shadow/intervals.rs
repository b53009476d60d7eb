//! Live intervals of the shadow (`--calibration`, `--adaptive`): the calibrated 95 %
//! interval `μ ± q σ` (or the raw `μ ± z₉₅ σ` without a calibration), the adaptive one
//! (quantile tracking, `crate::conformal::adaptive`), and interval monitoring as a shift
//! detector: when the fixed interval's miss rate over the last 10 s rises above a
//! threshold, a shift alert is raised (STATUSTEXT on `--republish`), and re-armed once the
//! rate falls below half of it.

use std::collections::VecDeque;

use serde::Serialize;

use crate::conformal::adaptive::{Tracker, ALPHA, WINDOW_S};
use crate::conformal::local::{LocalScale, LocalScaleParams};
use crate::metrics::Z95;

/// Default miss rate over [`WINDOW_S`] that raises a shift alert (3 × α).
pub const DEFAULT_MISS_ALERT: f64 = 0.15;

/// Settings of the live intervals.
#[derive(Debug, Clone, PartialEq)]
pub struct IntervalConfig {
    /// Calibrated 95 % factors per state (`--calibration`), else None (raw z₉₅).
    pub calibrated95: Option<[f64; 12]>,
    /// γ of `--adaptive`, else None.
    pub gamma: Option<f64>,
    /// Miss rate over the last [`WINDOW_S`] that raises a shift alert (0: off).
    pub miss_alert: f64,
    /// Row interval, seconds (sets the window length).
    pub dt: f64,
    /// The model has a log-variance head (σ); without one the scores are absolute.
    pub has_sigma: bool,
    /// The calibration's local scale (σ × the stream's running residual scale), if any.
    pub local_scale: Option<LocalScaleParams>,
}

/// A shift alert: the fixed interval missed too often over the last window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShiftAlert {
    /// Vehicle time, seconds.
    pub t: f64,
    /// Miss rate over the window (all states).
    pub miss_rate: f64,
    /// The window, seconds.
    pub window_s: f64,
}

/// The live interval state.
#[derive(Debug, Clone)]
pub struct LiveIntervals {
    cfg: IntervalConfig,
    tracker: Option<Tracker>,
    local: Option<LocalScale>,
    window: VecDeque<u32>,
    window_misses: u64,
    window_len: usize,
    armed: bool,
    /// Steps scored.
    pub n: u64,
    /// (step, state) pairs inside the fixed (calibrated or raw) 95 % interval.
    pub fixed_inside: u64,
    /// (step, state) pairs inside the adaptive interval.
    pub adaptive_inside: u64,
    /// Every shift alert.
    pub shift_alerts: Vec<ShiftAlert>,
}

impl LiveIntervals {
    /// Starts the intervals; the adaptive tracker starts at the calibrated factor, else at
    /// z₉₅ (σ units) or 1 (absolute units).
    pub fn new(cfg: IntervalConfig) -> LiveIntervals {
        let q1 = cfg
            .calibrated95
            .unwrap_or(if cfg.has_sigma { [Z95; 12] } else { [1.0; 12] });
        let window_len = (WINDOW_S / cfg.dt).round().max(1.0) as usize;
        LiveIntervals {
            tracker: cfg.gamma.map(|g| Tracker::new(&q1, g)),
            local: cfg.local_scale.as_ref().map(LocalScale::new),
            cfg,
            window: VecDeque::new(),
            window_misses: 0,
            window_len,
            armed: true,
            n: 0,
            fixed_inside: 0,
            adaptive_inside: 0,
            shift_alerts: Vec::new(),
        }
    }

    /// Factors of the fixed interval.
    fn fixed(&self) -> [f64; 12] {
        self.cfg.calibrated95.unwrap_or([Z95; 12])
    }

    /// `σ` times the local scale (when the calibration has one).
    fn scaled(&self, sigma: &[f64; 12]) -> [f64; 12] {
        match &self.local {
            Some(l) => {
                let k = l.scale();
                std::array::from_fn(|j| sigma[j] * k[j])
            }
            None => *sigma,
        }
    }

    /// The half-widths to publish with a prediction of scale `sigma`: adaptive when on,
    /// else calibrated, else raw (times the local scale when the calibration has one).
    pub fn half_widths(&self, sigma: &[f64; 12]) -> [f64; 12] {
        let q = self
            .tracker
            .as_ref()
            .map(Tracker::factors)
            .unwrap_or_else(|| self.fixed());
        let s = self.scaled(sigma);
        std::array::from_fn(|j| q[j] * s[j])
    }

    /// Mean adaptive factor over the states (the republished `aci_q`).
    pub fn adaptive_factor(&self) -> Option<f64> {
        self.tracker
            .as_ref()
            .map(|t| t.factors().iter().sum::<f64>() / 12.0)
    }

    /// Miss rate of the fixed interval over the last window (None until it is full).
    pub fn window_miss_rate(&self) -> Option<f64> {
        (self.window.len() == self.window_len)
            .then(|| self.window_misses as f64 / (self.window_len * 12) as f64)
    }

    /// Forgets the window (the history broke); the tracker keeps its factors.
    pub fn break_window(&mut self) {
        self.window.clear();
        self.window_misses = 0;
    }

    /// Scores one step at vehicle time `t` (errors `e`, scales `sigma`).
    pub fn step(&mut self, t: f64, e: &[f64; 12], sigma: &[f64; 12]) -> Option<ShiftAlert> {
        let q = self.fixed();
        let s = self.scaled(sigma);
        let mut misses = 0u32;
        for j in 0..12 {
            if e[j].abs() <= q[j] * s[j] {
                self.fixed_inside += 1;
            } else {
                misses += 1;
            }
        }
        if let Some(tr) = self.tracker.as_mut() {
            let (ins, _) = tr.step(e, &s);
            self.adaptive_inside += ins.iter().filter(|v| **v).count() as u64;
        }
        if let Some(l) = self.local.as_mut() {
            l.update(e, sigma);
        }
        self.n += 1;
        self.window.push_back(misses);
        self.window_misses += u64::from(misses);
        if self.window.len() > self.window_len {
            self.window_misses -= u64::from(self.window.pop_front().unwrap_or(0));
        }
        let rate = self.window_miss_rate()?;
        if self.cfg.miss_alert <= 0.0 {
            return None;
        }
        if self.armed && rate > self.cfg.miss_alert {
            self.armed = false;
            let a = ShiftAlert {
                t,
                miss_rate: rate,
                window_s: WINDOW_S,
            };
            self.shift_alerts.push(a.clone());
            return Some(a);
        }
        if !self.armed && rate < self.cfg.miss_alert / 2.0 {
            self.armed = true;
        }
        None
    }

    /// The summary block.
    pub fn summary(&self) -> IntervalsSummary {
        let pairs = (self.n * 12) as f64;
        IntervalsSummary {
            calibrated: self.cfg.calibrated95.is_some(),
            fixed_picp95: (self.n > 0).then(|| self.fixed_inside as f64 / pairs),
            adaptive_picp95: (self.n > 0 && self.tracker.is_some())
                .then(|| self.adaptive_inside as f64 / pairs),
            gamma: self.cfg.gamma,
            miss_alert: self.cfg.miss_alert,
            nominal_miss: ALPHA,
            shift_alert_count: self.shift_alerts.len(),
            shift_alerts: self.shift_alerts.iter().take(100).cloned().collect(),
        }
    }
}

/// `intervals` of the shadow summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IntervalsSummary {
    /// Whether the fixed interval is the calibrated one (else raw z₉₅ σ).
    pub calibrated: bool,
    /// Coverage of the fixed interval.
    pub fixed_picp95: Option<f64>,
    /// Coverage of the adaptive interval.
    pub adaptive_picp95: Option<f64>,
    /// γ of the adaptive interval.
    pub gamma: Option<f64>,
    /// Miss-rate threshold of the shift alert.
    pub miss_alert: f64,
    /// The nominal miss rate (0.05).
    pub nominal_miss: f64,
    /// Shift alerts raised.
    pub shift_alert_count: usize,
    /// The first 100.
    pub shift_alerts: Vec<ShiftAlert>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sustained_miss_rate_alerts_once_and_rearms() {
        let cfg = IntervalConfig {
            calibrated95: None,
            gamma: Some(0.05),
            miss_alert: 0.15,
            dt: 0.02,
            has_sigma: true,
            local_scale: None,
        };
        let mut li = LiveIntervals::new(cfg);
        let s = [1.0; 12];
        let mut alerts = Vec::new();
        // 20 s in-distribution: misses at 5 % of steps (one state in 20 % of steps... here
        // every 20th step misses on all states).
        for k in 0..1000 {
            let e = if k % 20 == 0 { [3.0; 12] } else { [0.5; 12] };
            alerts.extend(li.step(k as f64 * 0.02, &e, &s));
        }
        assert!(alerts.is_empty());
        // A shift: errors doubled past the interval for 10 s.
        for k in 1000..1500 {
            alerts.extend(li.step(k as f64 * 0.02, &[2.5; 12], &s));
        }
        assert_eq!(alerts.len(), 1, "one alert per rising edge");
        assert!(alerts[0].miss_rate > 0.15);
        // Back to normal, then a second shift: a second alert.
        for k in 1500..2500 {
            alerts.extend(li.step(k as f64 * 0.02, &[0.5; 12], &s));
        }
        for k in 2500..3000 {
            alerts.extend(li.step(k as f64 * 0.02, &[2.5; 12], &s));
        }
        assert_eq!(alerts.len(), 2);
        // The adaptive interval widened during the shifts.
        let s = li.summary();
        assert!(s.adaptive_picp95.unwrap() > s.fixed_picp95.unwrap());
        assert_eq!(s.shift_alert_count, 2);
    }
}
