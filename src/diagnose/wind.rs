//! Wind-estimate sensitivity (docs/metrics.md "Wind sensitivity"): the one-step and
//! rollout replay rerun with the recorded wind perturbed. A perturbation combines a
//! constant bias (magnitude in m/s, in a seeded random horizontal direction per flight),
//! white noise (σ in m/s on each NED component, seeded per flight), a delay (the wind
//! of `delay` seconds earlier, the first sample held), a scale factor, or the wind
//! withheld (zero). `--wind-sweep` runs the graded severities of [`sweep`].

use serde::Serialize;

use crate::metrics::Groups;
use crate::model::Model;
use crate::replay::{replay, Inputs, ReplayOptions};

/// Why a `--wind` specification was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WindSpecError {
    /// A key that is not bias, noise, delay, scale or zero.
    #[error("--wind: unknown key {0:?} (expected bias=M/S, noise=M/S, delay=S, scale=F or zero)")]
    UnknownKey(String),
    /// A value that is not a finite number in range.
    #[error("--wind: {key}={value:?} is not {want}")]
    BadValue {
        key: String,
        value: String,
        want: &'static str,
    },
    /// Nothing given.
    #[error("--wind: empty specification")]
    Empty,
}

/// One wind perturbation (defaults: none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WindPerturbation {
    /// Horizontal bias magnitude, m/s.
    pub bias: f64,
    /// White-noise σ per component, m/s.
    pub noise: f64,
    /// Delay, s.
    pub delay: f64,
    /// Scale factor.
    pub scale: f64,
    /// Wind withheld (all zero).
    pub zero: bool,
}

impl Default for WindPerturbation {
    fn default() -> Self {
        WindPerturbation {
            bias: 0.0,
            noise: 0.0,
            delay: 0.0,
            scale: 1.0,
            zero: false,
        }
    }
}

impl WindPerturbation {
    /// Parses `bias=2,noise=1,delay=0.5,scale=1.5` or `zero`.
    pub fn parse(s: &str) -> Result<WindPerturbation, WindSpecError> {
        let mut p = WindPerturbation::default();
        let mut any = false;
        for part in s.split(',').map(str::trim).filter(|x| !x.is_empty()) {
            any = true;
            if part == "zero" {
                p.zero = true;
                continue;
            }
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| WindSpecError::UnknownKey(part.to_string()))?;
            let bad = |want| WindSpecError::BadValue {
                key: k.to_string(),
                value: v.to_string(),
                want,
            };
            let x: f64 = v.trim().parse().map_err(|_| bad("a number"))?;
            if !x.is_finite() {
                return Err(bad("a finite number"));
            }
            match k.trim() {
                "bias" => p.bias = x,
                "noise" if x >= 0.0 => p.noise = x,
                "delay" if x >= 0.0 => p.delay = x,
                "scale" => p.scale = x,
                "noise" | "delay" => return Err(bad("a number >= 0")),
                other => return Err(WindSpecError::UnknownKey(other.to_string())),
            }
        }
        if !any {
            return Err(WindSpecError::Empty);
        }
        Ok(p)
    }

    /// A short label (`bias=2`, `zero`, ...).
    pub fn label(&self) -> String {
        if self.zero {
            return "zero".into();
        }
        let mut v = Vec::new();
        if self.bias != 0.0 {
            v.push(format!("bias={}", self.bias));
        }
        if self.noise != 0.0 {
            v.push(format!("noise={}", self.noise));
        }
        if self.delay != 0.0 {
            v.push(format!("delay={}", self.delay));
        }
        if self.scale != 1.0 {
            v.push(format!("scale={}", self.scale));
        }
        if v.is_empty() {
            "recorded".into()
        } else {
            v.join(",")
        }
    }

    /// The perturbed wind of flight number `flight` (seeded by `seed` and `flight`).
    pub fn apply(&self, w: &[[f64; 3]], dt: f64, seed: u64, flight: u64) -> Vec<[f64; 3]> {
        if self.zero {
            return vec![[0.0; 3]; w.len()];
        }
        let mut rng = SplitMix64::new(seed ^ flight.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let ang = rng.uniform() * std::f64::consts::TAU;
        let b = [self.bias * ang.cos(), self.bias * ang.sin(), 0.0];
        let lag = (self.delay / dt).round() as usize;
        (0..w.len())
            .map(|t| {
                let src = w[t.saturating_sub(lag)];
                std::array::from_fn(|k| {
                    let n = if self.noise > 0.0 {
                        self.noise * rng.normal()
                    } else {
                        0.0
                    };
                    self.scale * src[k] + b[k] + n
                })
            })
            .collect()
    }
}

/// The graded severities of `--wind-sweep`: bias 1/2/4 m/s, noise σ 0.5/1/2 m/s, delay
/// 0.2/0.5/1 s, scale 0.5/1.5, withheld.
pub fn sweep() -> Vec<(&'static str, f64, WindPerturbation)> {
    let d = WindPerturbation::default();
    let mut v = Vec::new();
    for b in [1.0, 2.0, 4.0] {
        v.push(("bias", b, WindPerturbation { bias: b, ..d }));
    }
    for n in [0.5, 1.0, 2.0] {
        v.push(("noise", n, WindPerturbation { noise: n, ..d }));
    }
    for s in [0.2, 0.5, 1.0] {
        v.push(("delay", s, WindPerturbation { delay: s, ..d }));
    }
    for f in [0.5, 1.5] {
        v.push(("scale", f, WindPerturbation { scale: f, ..d }));
    }
    v.push(("zero", 1.0, WindPerturbation { zero: true, ..d }));
    v
}

/// splitmix64 (Steele, Lea, Flood 2014): a small seeded generator, the same stream on
/// every platform.
struct SplitMix64(u64);

impl SplitMix64 {
    fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller, one value per call).
    fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The metrics of one rerun, one flight or pooled.
#[derive(Debug, Clone, Serialize)]
pub struct SweepMetrics {
    /// One-step grouped RMSE: model.
    pub one_step_model: Groups,
    /// Persistence (does not use the wind: unchanged).
    pub one_step_persistence: Groups,
    /// Physics-only.
    pub one_step_physics: Option<Groups>,
    /// Rollout whole-flight all-state RMSE of the model (null with --no-rollout).
    pub rollout_model_all: Option<f64>,
    /// Rollout position RMSE of the model, m.
    pub rollout_model_position: Option<f64>,
    /// Rollout whole-flight all-state RMSE of the physics-only branch.
    pub rollout_physics_all: Option<f64>,
}

/// One row of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepRow {
    /// bias, noise, delay, scale, zero, recorded (the unperturbed replay), custom.
    pub kind: &'static str,
    /// Severity in the kind's unit (m/s, m/s, s, factor; 1 for zero, 0 for recorded).
    pub severity: f64,
    /// The perturbation.
    pub perturbation: WindPerturbation,
    /// Label.
    pub label: String,
    /// Metrics.
    pub metrics: SweepMetrics,
}

/// report.json `wind_sweep` of a flight or the pool.
#[derive(Debug, Clone, Serialize)]
pub struct SweepReport {
    /// The seed of the random bias directions and noise.
    pub seed: u64,
    /// The rows: the recorded wind first, then each perturbation.
    pub rows: Vec<SweepRow>,
}

fn metrics(s: &crate::replay::Summary) -> SweepMetrics {
    SweepMetrics {
        one_step_model: s.one_step.model,
        one_step_persistence: s.one_step.persistence,
        one_step_physics: s.one_step.physics,
        rollout_model_all: s.rollout.as_ref().and_then(|r| r.model.whole_flight.all),
        rollout_model_position: s.rollout.as_ref().and_then(|r| r.model.position_rmse),
        rollout_physics_all: s
            .rollout
            .as_ref()
            .and_then(|r| r.physics.as_ref())
            .and_then(|p| p.whole_flight.all),
    }
}

/// Reruns the replay once per perturbation (`runs`: kind, severity, perturbation) and
/// returns the per-flight reports (input order) and the pooled one. The first row of
/// each is the recorded wind.
pub fn run(
    model: &Model,
    inputs: &Inputs,
    runs: &[(&'static str, f64, WindPerturbation)],
    rollout: bool,
    seed: u64,
) -> (Vec<SweepReport>, SweepReport) {
    let opts = ReplayOptions {
        rollout,
        keep_traces: false,
        calibration: None,
        adaptive: None,
        mc: None,
        ensemble: None,
        switch: None,
    };
    let dt = model.dt();
    let n = inputs.flights.len();
    let mut flights: Vec<SweepReport> = (0..n)
        .map(|_| SweepReport {
            seed,
            rows: Vec::new(),
        })
        .collect();
    let mut pooled = SweepReport {
        seed,
        rows: Vec::new(),
    };
    let all =
        std::iter::once(("recorded", 0.0, WindPerturbation::default())).chain(runs.iter().copied());
    for (kind, severity, p) in all {
        let perturbed = Inputs {
            flights: inputs
                .flights
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let mut f = f.clone();
                    if kind != "recorded" {
                        f.episode.wind = p.apply(&f.episode.wind, dt, seed, i as u64);
                    }
                    f
                })
                .collect(),
            warnings: Vec::new(),
        };
        let r = replay(model, &perturbed, &opts, &|_| {});
        let row = |m: SweepMetrics| SweepRow {
            kind,
            severity,
            perturbation: p,
            label: p.label(),
            metrics: m,
        };
        for (fr, s) in flights.iter_mut().zip(r.flight_summaries()) {
            fr.rows.push(row(metrics(&s)));
        }
        pooled.rows.push(row(metrics(&r.pooled())));
    }
    (flights, pooled)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_labels() {
        let p = WindPerturbation::parse("bias=2,noise=1,delay=0.5").unwrap();
        assert_eq!(
            (p.bias, p.noise, p.delay, p.scale, p.zero),
            (2.0, 1.0, 0.5, 1.0, false)
        );
        assert_eq!(p.label(), "bias=2,noise=1,delay=0.5");
        assert!(WindPerturbation::parse("zero").unwrap().zero);
        assert!(matches!(
            WindPerturbation::parse("gust=3"),
            Err(WindSpecError::UnknownKey(_))
        ));
        assert!(matches!(
            WindPerturbation::parse("noise=-1"),
            Err(WindSpecError::BadValue { .. })
        ));
        assert!(matches!(
            WindPerturbation::parse(""),
            Err(WindSpecError::Empty)
        ));
    }

    #[test]
    fn apply_is_seeded_delayed_and_biased() {
        let w: Vec<[f64; 3]> = (0..100).map(|t| [t as f64, 0.0, 0.0]).collect();
        let d = WindPerturbation::parse("delay=0.2")
            .unwrap()
            .apply(&w, 0.02, 1, 0);
        assert_eq!(d[50][0], 40.0);
        assert_eq!(d[3][0], 0.0);
        let b = WindPerturbation::parse("bias=2").unwrap();
        let x = b.apply(&w, 0.02, 7, 3);
        let m = ((x[5][0] - 5.0).powi(2) + x[5][1].powi(2)).sqrt();
        assert!((m - 2.0).abs() < 1e-12 && x[5][2] == 0.0);
        let n = WindPerturbation::parse("noise=1").unwrap();
        assert_eq!(n.apply(&w, 0.02, 7, 3), n.apply(&w, 0.02, 7, 3));
        assert_ne!(n.apply(&w, 0.02, 7, 3), n.apply(&w, 0.02, 8, 3));
    }
}
