//! The noise floor of the recorded states (docs/metrics.md "Noise floor"): for y = s + n
//! with white measurement noise n of variance σ², the one-sample differences Δy have
//! lag-1 autocovariance γ₁ = γₛ(1) − σ² and variance γ₀ = γₛ(0) + 2σ², so for a signal
//! smooth at the sample rate (γₛ(0) ≈ γₛ(1)) `σ² = (γ₀ − γ₁) / 3`. No predictor of the
//! next recorded value can have an RMSE below σ; Persistence's headroom is its RMSE
//! above σ.

use serde::Serialize;

use crate::metrics::{state_error, StateValues, GROUPS};

/// Persistence within this factor of the group's noise floor: its loss is the data's
/// (pure white noise gives Persistence √2 σ).
pub const NOISE_DOMINATED: f64 = 1.6;
/// The estimates from first and from second differences agree within this fraction: the
/// series' high-frequency part is white (measurement noise) rather than a rough signal.
pub const WHITE_AGREEMENT: f64 = 0.15;

/// Sums of one state's differenced series.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DiffSums {
    /// Differences.
    pub n: u64,
    /// Σ d.
    pub s: f64,
    /// Σ d².
    pub ss: f64,
    /// Consecutive pairs (d_t, d_{t+1}) within a flight.
    pub np: u64,
    /// Σ d_t over the pairs.
    pub sa: f64,
    /// Σ d_{t+1} over the pairs.
    pub sb: f64,
    /// Σ d_t d_{t+1}.
    pub sab: f64,
}

impl DiffSums {
    /// Sums of a series (no angle handling).
    pub fn of(y: &[f64]) -> DiffSums {
        let d: Vec<f64> = y.windows(2).map(|w| w[1] - w[0]).collect();
        Self::of_diffs(&d)
    }
    /// Sums of a series of differences.
    pub fn of_diffs(d: &[f64]) -> DiffSums {
        let mut a = DiffSums::default();
        for (i, &v) in d.iter().enumerate() {
            a.n += 1;
            a.s += v;
            a.ss += v * v;
            if let Some(&b) = d.get(i + 1) {
                a.np += 1;
                a.sa += v;
                a.sb += b;
                a.sab += v * b;
            }
        }
        a
    }
    /// Adds another series.
    pub fn merge(&mut self, o: &DiffSums) {
        self.n += o.n;
        self.s += o.s;
        self.ss += o.ss;
        self.np += o.np;
        self.sa += o.sa;
        self.sb += o.sb;
        self.sab += o.sab;
    }
    /// `(γ₀, γ₁)`: variance and lag-1 autocovariance (means removed), None with < 2 pairs.
    pub fn autocov(&self) -> Option<(f64, f64)> {
        if self.np < 2 {
            return None;
        }
        let n = self.n as f64;
        let g0 = self.ss / n - (self.s / n).powi(2);
        let np = self.np as f64;
        let g1 = self.sab / np - (self.sa / np) * (self.sb / np);
        Some((g0, g1))
    }
    /// σ of the white noise, `sqrt(max(0, (γ₀ − γ₁) / 3))`.
    pub fn sigma(&self) -> Option<f64> {
        self.autocov()
            .map(|(g0, g1)| ((g0 - g1) / 3.0).max(0.0).sqrt())
    }
    /// `sqrt(max(0, −γ₁))`, the estimate that assumes uncorrelated signal differences.
    pub fn sigma_lag1(&self) -> Option<f64> {
        self.autocov().map(|(_, g1)| (-g1).max(0.0).sqrt())
    }
    /// Lag-1 autocorrelation γ₁ / γ₀ of the differences.
    pub fn lag1_autocorrelation(&self) -> Option<f64> {
        self.autocov()
            .and_then(|(g0, g1)| (g0 > 0.0).then(|| g1 / g0))
    }
}

/// Noise sums of every state of a flight or the pool.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NoiseAcc {
    /// Per state, first differences.
    pub per: [DiffSums; 12],
    /// Per state, second differences (their γ₀ − γ₁ = 10 σ² for a smooth signal).
    pub second: [DiffSums; 12],
}

impl NoiseAcc {
    /// The recorded states of one flight (angle differences wrapped).
    pub fn of_flight(x: &[[f64; 12]]) -> NoiseAcc {
        let mut a = NoiseAcc::default();
        for j in 0..12 {
            let d: Vec<f64> = x
                .windows(2)
                .map(|w| state_error(j, w[1][j], w[0][j]))
                .collect();
            a.per[j] = DiffSums::of_diffs(&d);
            let d2: Vec<f64> = d.windows(2).map(|w| w[1] - w[0]).collect();
            a.second[j] = DiffSums::of_diffs(&d2);
        }
        a
    }
    /// Adds another flight.
    pub fn merge(&mut self, o: &NoiseAcc) {
        for j in 0..12 {
            self.per[j].merge(&o.per[j]);
            self.second[j].merge(&o.second[j]);
        }
    }
    /// σ per state from the second differences, `sqrt(max(0, (γ₀ − γ₁) / 10))`.
    pub fn sigmas_second(&self) -> [Option<f64>; 12] {
        std::array::from_fn(|j| {
            self.second[j]
                .autocov()
                .map(|(g0, g1)| ((g0 - g1) / 10.0).max(0.0).sqrt())
        })
    }
    /// Per state: the two estimates agree within [`WHITE_AGREEMENT`] (and are > 0).
    pub fn white(&self) -> [Option<bool>; 12] {
        let (a, b) = (self.sigmas(), self.sigmas_second());
        std::array::from_fn(|j| match (a[j], b[j]) {
            (Some(x), Some(y)) if x > 0.0 => Some((y / x - 1.0).abs() <= WHITE_AGREEMENT),
            (Some(_), Some(_)) => Some(false),
            _ => None,
        })
    }
    /// σ per state.
    pub fn sigmas(&self) -> [Option<f64>; 12] {
        std::array::from_fn(|j| self.per[j].sigma())
    }
    /// The report section, with the model's and Persistence's per-state one-step RMSE.
    pub fn summary(
        &self,
        model: &[Option<f64>; 12],
        persistence: &[Option<f64>; 12],
    ) -> NoiseReport {
        let sig = self.sigmas();
        let white = self.white();
        let groups = GROUPS[..4]
            .iter()
            .map(|(name, r)| {
                let floor = mean_sq(&sig[r.clone()]);
                let m = mean_sq(&model[r.clone()]);
                let p = mean_sq(&persistence[r.clone()]);
                let ratio = match (p, floor) {
                    (Some(p), Some(f)) if f > 0.0 => Some(p / f),
                    _ => None,
                };
                let all_white = white[r.clone()].iter().all(|w| *w == Some(true));
                let noise_dominated = ratio.map(|x| x <= NOISE_DOMINATED && all_white);
                GroupNoise {
                    group: name,
                    floor,
                    model: m,
                    persistence: p,
                    persistence_headroom: match (p, floor) {
                        (Some(p), Some(f)) => Some(p - f),
                        _ => None,
                    },
                    persistence_over_floor: ratio,
                    noise_dominated,
                }
            })
            .collect();
        NoiseReport {
            sigma: StateValues(sig),
            sigma_second: StateValues(self.sigmas_second()),
            white: white.to_vec(),
            sigma_lag1: StateValues(std::array::from_fn(|j| self.per[j].sigma_lag1())),
            lag1_autocorrelation: StateValues(std::array::from_fn(|j| {
                self.per[j].lag1_autocorrelation()
            })),
            persistence_headroom: StateValues(std::array::from_fn(|j| {
                Some(persistence[j]? - sig[j]?)
            })),
            groups,
        }
    }
}

/// Root of the mean square of the values (None if any is missing).
fn mean_sq(v: &[Option<f64>]) -> Option<f64> {
    let mut s = 0.0;
    for x in v {
        s += (*x)? * (*x)?;
    }
    Some((s / v.len() as f64).sqrt())
}

/// One state group's noise floor beside model and Persistence.
#[derive(Debug, Clone, Serialize)]
pub struct GroupNoise {
    /// Group name.
    pub group: &'static str,
    /// `sqrt(mean σ_j²)` over the group: the least one-step RMSE possible.
    pub floor: Option<f64>,
    /// The model's one-step group RMSE.
    pub model: Option<f64>,
    /// Persistence's one-step group RMSE.
    pub persistence: Option<f64>,
    /// Persistence RMSE − floor.
    pub persistence_headroom: Option<f64>,
    /// Persistence RMSE / floor.
    pub persistence_over_floor: Option<f64>,
    /// Persistence within [`NOISE_DOMINATED`] × floor and every state of the group
    /// [`NoiseReport::white`].
    pub noise_dominated: Option<bool>,
}

/// report.json `noise_floor` of a flight or the pool.
#[derive(Debug, Clone, Serialize)]
pub struct NoiseReport {
    /// σ_n per state, `sqrt((γ₀ − γ₁)/3)`.
    pub sigma: StateValues,
    /// `sqrt((γ₀ − γ₁)/10)` of the second differences, per state.
    pub sigma_second: StateValues,
    /// Per state (u .. pd order): the two estimates agree within [`WHITE_AGREEMENT`], so
    /// the high-frequency part is white noise rather than a rough signal.
    pub white: Vec<Option<bool>>,
    /// `sqrt(−γ₁)` per state (0 where γ₁ ≥ 0).
    pub sigma_lag1: StateValues,
    /// γ₁ / γ₀ of the one-sample differences.
    pub lag1_autocorrelation: StateValues,
    /// Persistence one-step RMSE − σ_n, per state.
    pub persistence_headroom: StateValues,
    /// Per state group.
    pub groups: Vec<GroupNoise>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_noise_alone_gives_minus_half_autocorrelation() {
        // Deterministic pseudo-noise: a linear congruential generator, uniform in ±0.5.
        let mut s: u64 = 7;
        let y: Vec<f64> = (0..20000)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect();
        let d = DiffSums::of(&y);
        let rho = d.lag1_autocorrelation().unwrap();
        assert!((rho + 0.5).abs() < 0.03, "{rho}");
        let want = (1.0f64 / 12.0).sqrt();
        assert!((d.sigma().unwrap() / want - 1.0).abs() < 0.05);
    }
}
