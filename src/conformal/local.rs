//! The local scale of the conformity score (docs/metrics.md "Conformal intervals"): a
//! flight's own recent normalised residuals, so that calibration transfers across flights
//! that are not exchangeable window by window (one flight flies harder than another, and
//! the variance head does not follow it). With `z_i = |e_i| / σ_i` the normalised
//! residual of window i, the scale of window t uses windows before t only:
//!
//! `ŝ_t² = (k + Σ_{i<t} a^{t−1−i} z_i²) / (k + Σ_{i<t} a^{t−1−i})`, `a = 0.5^(1/n½)`,
//!
//! per state, with `k` = [`PRIOR_WINDOWS`] pseudo-windows of `z² = 1` (the variance head's
//! own scale) and `n½` the half-life in windows. The score is `z_t / ŝ_t` and the
//! interval `μ ± q σ ŝ_t`.

use serde::{Deserialize, Serialize};

/// Pseudo-windows of the prior `z² = 1` in the local scale (its value at a flight's
/// first window is 1).
pub const PRIOR_WINDOWS: f64 = 1.0;
/// Default half-life of the local scale, seconds (`ustar calibrate --local-half-life`).
pub const DEFAULT_HALF_LIFE_S: f64 = 5.0;

/// The local-scale settings a calibration file records.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalScaleParams {
    /// Half-life of the weights, in windows (the half-life in seconds over the model's dt).
    pub half_life_windows: f64,
    /// Pseudo-windows of the prior `z² = 1`.
    pub prior_windows: f64,
}

impl LocalScaleParams {
    /// A half-life of `half_life_s` seconds at row interval `dt`, with [`PRIOR_WINDOWS`].
    pub fn from_seconds(half_life_s: f64, dt: f64) -> LocalScaleParams {
        LocalScaleParams {
            half_life_windows: half_life_s / dt,
            prior_windows: PRIOR_WINDOWS,
        }
    }
    /// Why the settings are unusable, if they are.
    pub fn check(&self) -> Result<(), String> {
        if !(self.half_life_windows.is_finite() && self.half_life_windows > 0.0) {
            return Err(format!(
                "local_scale.half_life_windows {} is not a positive number",
                self.half_life_windows
            ));
        }
        if !(self.prior_windows.is_finite() && self.prior_windows > 0.0) {
            return Err(format!(
                "local_scale.prior_windows {} is not a positive number",
                self.prior_windows
            ));
        }
        Ok(())
    }
}

/// The running local scale of one flight (one stream in the shadow).
#[derive(Debug, Clone, PartialEq)]
pub struct LocalScale {
    decay: f64,
    prior: f64,
    sum: [f64; 12],
    weight: f64,
}

impl LocalScale {
    /// A new stream (scale 1).
    pub fn new(p: &LocalScaleParams) -> LocalScale {
        LocalScale {
            decay: 0.5f64.powf(1.0 / p.half_life_windows),
            prior: p.prior_windows,
            sum: [0.0; 12],
            weight: 0.0,
        }
    }
    /// `ŝ` for the next window, per state.
    pub fn scale(&self) -> [f64; 12] {
        std::array::from_fn(|j| ((self.prior + self.sum[j]) / (self.prior + self.weight)).sqrt())
    }
    /// Adds a window's errors `e` and scales `sigma` (non-finite `z` are skipped, so one
    /// bad prediction does not poison the rest of the flight).
    pub fn update(&mut self, e: &[f64; 12], sigma: &[f64; 12]) {
        self.weight = self.decay * self.weight + 1.0;
        for j in 0..12 {
            let z = e[j] / sigma[j];
            let z2 = if z.is_finite() { z * z } else { 1.0 };
            self.sum[j] = self.decay * self.sum[j] + z2;
        }
    }
}

/// The residuals of one flight's time-ordered windows with each σ multiplied by the
/// local scale of its window.
pub fn localise(
    res: &[([f64; 12], [f64; 12])],
    p: &LocalScaleParams,
) -> Vec<([f64; 12], [f64; 12])> {
    let mut ls = LocalScale::new(p);
    res.iter()
        .map(|(e, s)| {
            let k = ls.scale();
            let out = (*e, std::array::from_fn(|j| s[j] * k[j]));
            ls.update(e, s);
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_starts_at_one_and_follows_the_flight() {
        let p = LocalScaleParams {
            half_life_windows: 1.0,
            prior_windows: 1.0,
        };
        let mut ls = LocalScale::new(&p);
        assert_eq!(ls.scale(), [1.0; 12]);
        // One window with z = 3: ŝ² = (1 + 9) / (1 + 1) = 5.
        ls.update(&[3.0; 12], &[1.0; 12]);
        assert!((ls.scale()[0] - 5f64.sqrt()).abs() < 1e-12);
        // A second with z = 1 (decay 0.5): ŝ² = (1 + 0.5·9 + 1) / (1 + 0.5 + 1) = 2.6.
        ls.update(&[2.0; 12], &[2.0; 12]);
        assert!((ls.scale()[5] - 2.6f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn localise_uses_only_earlier_windows() {
        let p = LocalScaleParams::from_seconds(5.0, 0.02);
        assert!((p.half_life_windows - 250.0).abs() < 1e-9);
        let res = vec![([10.0; 12], [1.0; 12]), ([0.0; 12], [1.0; 12])];
        let l = localise(&res, &p);
        assert_eq!(l[0].1, [1.0; 12]);
        assert!(l[1].1[0] > 7.0, "{:?}", l[1].1);
    }
}
