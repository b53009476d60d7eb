//! Adaptive online coverage: the quantile-tracking form of conformal PID control
//! (Angelopoulos, Candès & Tibshirani 2023; an adaptive conformal inference in the sense
//! of Gibbs & Candès 2021), per state, on the logarithm of the conformity score.
//!
//! For state j, the interval at step t is `μ_j ± q_{t,j} σ_j`, and after the step
//! `ln q_{t+1,j} = ln q_{t,j} + γ (miss_{t,j} − α)` with α = 0.05: the interval at t uses
//! only residuals before t, and q stays positive and finite, so no interval is ever
//! infinite. Summing the update gives, for every stream whatever its order,
//! `mean_t(miss) − α = (ln q_{T+1} − ln q_1) / (γ T)`; with log scores in `[a, b]` and
//! `ln q_1` in it, `|mean(miss) − α| ≤ (b − a + γ) / (γ T)`.

use serde::Serialize;

use super::interval_score;

/// Default learning rate γ of `--adaptive` (on the log score).
pub const DEFAULT_GAMMA: f64 = 0.1;
/// Nominal miscoverage α of the adaptive intervals (95 %).
pub const ALPHA: f64 = 0.05;
/// Length of the sliding window of the worst-window coverage, seconds.
pub const WINDOW_S: f64 = 10.0;

/// One quantile tracker per state.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracker {
    /// `ln q` per state.
    pub log_q: [f64; 12],
    /// Learning rate γ.
    pub gamma: f64,
}

impl Tracker {
    /// A tracker starting at `q1` (per state, > 0) with learning rate `gamma`.
    pub fn new(q1: &[f64; 12], gamma: f64) -> Tracker {
        Tracker {
            log_q: q1.map(f64::ln),
            gamma,
        }
    }
    /// The current factors `q` per state.
    pub fn factors(&self) -> [f64; 12] {
        self.log_q.map(f64::exp)
    }
    /// Scores one step (errors `e`, scales `sigma`) with the current factors, then updates
    /// them. Returns per state whether the value was inside and the half-width used.
    pub fn step(&mut self, e: &[f64; 12], sigma: &[f64; 12]) -> ([bool; 12], [f64; 12]) {
        let mut inside = [false; 12];
        let mut half = [0.0; 12];
        for j in 0..12 {
            let w = self.log_q[j].exp() * sigma[j];
            // A non-finite error (a diverged prediction) counts as a miss.
            let ok = e[j].abs() <= w;
            inside[j] = ok;
            half[j] = w;
            let miss = if ok { 0.0 } else { 1.0 };
            self.log_q[j] += self.gamma * (miss - ALPHA);
        }
        (inside, half)
    }
}

/// Sums of the adaptive intervals of one flight (or a pool of flights).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AdaptiveAcc {
    /// Count of (step, state) pairs inside.
    pub inside: u64,
    /// Σ `2 q σ` over (step, state) pairs.
    pub width: f64,
    /// Σ interval score at 95 %.
    pub score: f64,
    /// Steps (windows) scored.
    pub n: u64,
    /// Worst coverage over any [`WINDOW_S`] window of consecutive steps (None when no
    /// flight is that long); pooled: the worst flight's.
    pub worst_window: Option<f64>,
    /// γ used.
    pub gamma: f64,
}

impl AdaptiveAcc {
    /// Runs the tracker over one flight's time-ordered windows (`res[i]`: errors and
    /// scales), starting from `q1`; `dt` sets the length of the sliding window.
    pub fn from_flight(
        res: &[([f64; 12], [f64; 12])],
        q1: &[f64; 12],
        gamma: f64,
        dt: f64,
    ) -> AdaptiveAcc {
        let mut t = Tracker::new(q1, gamma);
        let mut a = AdaptiveAcc {
            gamma,
            ..Default::default()
        };
        let mut per_step: Vec<u32> = Vec::with_capacity(res.len());
        for (e, s) in res {
            let (ins, half) = t.step(e, s);
            let mut c = 0;
            for j in 0..12 {
                if ins[j] {
                    c += 1;
                }
                a.width += 2.0 * half[j];
                a.score += interval_score(e[j].abs(), half[j], ALPHA);
            }
            a.inside += u64::from(c);
            per_step.push(c);
            a.n += 1;
        }
        a.worst_window = worst_window(&per_step, (WINDOW_S / dt).round() as usize);
        a
    }
    /// Adds another flight.
    pub fn merge(&mut self, o: &AdaptiveAcc) {
        self.inside += o.inside;
        self.width += o.width;
        self.score += o.score;
        self.n += o.n;
        self.worst_window = match (self.worst_window, o.worst_window) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        if self.gamma == 0.0 {
            self.gamma = o.gamma;
        }
    }
    /// The metrics.
    pub fn summary(&self) -> AdaptiveUncertainty {
        let pairs = (self.n * 12) as f64;
        let ok = self.n > 0;
        AdaptiveUncertainty {
            picp95: ok.then(|| self.inside as f64 / pairs),
            worst_window_picp95: self.worst_window,
            window_s: WINDOW_S,
            mpiw95: ok.then(|| self.width / pairs),
            interval_score95: ok.then(|| self.score / pairs),
            gamma: self.gamma,
            windows: self.n,
        }
    }
}

/// Smallest mean of `per_step / 12` over any `len` consecutive steps; None when fewer.
fn worst_window(per_step: &[u32], len: usize) -> Option<f64> {
    if len == 0 || per_step.len() < len {
        return None;
    }
    let mut s: u64 = per_step[..len].iter().map(|&c| u64::from(c)).sum();
    let mut worst = s;
    for i in len..per_step.len() {
        s = s + u64::from(per_step[i]) - u64::from(per_step[i - len]);
        worst = worst.min(s);
    }
    Some(worst as f64 / (len * 12) as f64)
}

/// `uncertainty.adaptive` of report.json.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AdaptiveUncertainty {
    /// Long-run coverage over all (step, state) pairs.
    pub picp95: Option<f64>,
    /// Worst coverage over any `window_s` window of consecutive steps of one flight.
    pub worst_window_picp95: Option<f64>,
    /// The sliding window, seconds.
    pub window_s: f64,
    /// Mean width of the adaptive 95 % interval (mixed units).
    pub mpiw95: Option<f64>,
    /// Mean interval score (mixed units).
    pub interval_score95: Option<f64>,
    /// Learning rate γ on the log score.
    pub gamma: f64,
    /// Steps scored.
    pub windows: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_window_slides() {
        let v = [12, 12, 0, 12, 12];
        assert_eq!(worst_window(&v, 2), Some(0.5));
        assert_eq!(worst_window(&v, 6), None);
    }

    #[test]
    fn long_run_bound_holds_on_an_adversarial_stream() {
        // The adversary sees q_t and puts the score just above it (a miss) while that
        // stays inside [a, b], else at a: coverage is pushed as far from 95 % as the
        // bound allows.
        let (a, b) = (0.1f64, 50.0f64);
        for gamma in [0.005, 0.05, 0.5] {
            for t_len in [100usize, 2000, 20000] {
                let mut tr = Tracker::new(&[1.96; 12], gamma);
                let mut misses = 0u64;
                for _ in 0..t_len {
                    let q = tr.factors();
                    let e: [f64; 12] = std::array::from_fn(|j| {
                        let s = q[j] * 1.0001;
                        if s <= b {
                            s
                        } else {
                            a
                        }
                    });
                    let (ins, _) = tr.step(&e, &[1.0; 12]);
                    misses += ins.iter().filter(|x| !**x).count() as u64;
                }
                let miss_rate = misses as f64 / (12 * t_len) as f64;
                let bound = ((b.ln() - a.ln()) + gamma) / (gamma * t_len as f64);
                assert!(
                    (miss_rate - ALPHA).abs() <= bound,
                    "gamma {gamma} T {t_len}: miss rate {miss_rate}, bound {bound}"
                );
                // The identity the bound comes from.
                let drift = tr.log_q[0] - 1.96f64.ln();
                assert!((miss_rate - ALPHA - drift / (gamma * t_len as f64)).abs() < 1e-9);
            }
        }
        // The adversary does push coverage off nominal when T is short: the bound is
        // what keeps it, not luck.
        let mut tr = Tracker::new(&[1.96; 12], 0.005);
        let mut misses = 0u64;
        for _ in 0..100 {
            let q = tr.factors();
            let (ins, _) = tr.step(&q.map(|v| v * 1.0001), &[1.0; 12]);
            misses += ins.iter().filter(|x| !**x).count() as u64;
        }
        assert_eq!(misses, 1200);
    }
}
