//! Trajectory-level uncertainty of the recursive rollout: a seeded Monte Carlo rollout
//! (each step samples from the one-step Gaussian `N(μ, σ²)` and feeds the sample back)
//! gives per step a centre (the sample mean) and a spread (the sample standard deviation);
//! the horizon-wise interval is `centre ± z σ_MC` raw, or `centre ± q_{h,j} σ_MC` with a
//! per-horizon factor calibrated across flights (docs/metrics.md "Rollout uncertainty").
//!
//! Calibration treats flights, not time steps, as the exchangeable units (as CAFHT, Zhou
//! et al. 2024): the per-horizon factor is the conformal quantile of the scores
//! `|e_{k,j}| / σ_MC,k,j` of all steps k < n_h of every calibration flight, and the
//! sup-norm band factor is the conformal quantile over flights of each flight's largest
//! score up to h (a whole-trajectory statement, available only with enough flights).
//!
//! Trajectories: a rollout starts every [`START_EVERY_S`] of a flight (the first at sample
//! H, the warm start from the recorded states before it), each up to the longest horizon;
//! with a local scale (the calibration's, [`super::local`]) each trajectory's spread is
//! multiplied by the flight's running one-step residual scale at its start, from the
//! one-step windows whose targets lie before it (1 at the first start). With the previous
//! trajectory's scale ([`previous_scale`], the default of `ustar calibrate`) that scale is
//! further multiplied, per state, by the RMS of the calibrated scores of the flight's
//! trajectory that started one start earlier, over its first `start_every_s` (the part
//! already observed at the new start); the flight's first trajectory then only serves as
//! that past and is not scored. A calibration file written before trajectories had starts
//! (no `start_every_s`) keeps one rollout per flight.

use rayon::prelude::*;
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};

use super::local::{LocalScale, LocalScaleParams};
use super::split_quantile;
use crate::metrics::{errors, horizon_steps, HORIZONS, Z95};
use crate::model::fixture::SplitMix;
use crate::model::Model;

/// Level of the rollout intervals and bands.
pub const LEVEL: f64 = 0.95;
/// A Monte Carlo rollout starts every this many seconds of a flight.
pub const START_EVERY_S: f64 = 5.0;
/// `ustar calibrate` warns when the rollout band is calibrated on fewer flights: flights
/// are its exchangeable units, and with few of them (8 id_val flights) its coverage on new
/// flights moves by several points from one calibration set to another.
pub const MIN_CALIBRATION_FLIGHTS: usize = 20;
/// Smallest spread used as a scale (a state the samples never spread on).
const MIN_SPREAD: f64 = 1e-12;

/// Settings of a Monte Carlo rollout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct McSettings {
    /// Sample trajectories per flight.
    pub samples: usize,
    /// Seed of the draws.
    pub seed: u64,
}

/// Centre and spread of the sampled trajectories of one flight; index k predicts sample
/// H + k.
#[derive(Debug, Clone, PartialEq)]
pub struct McRollout {
    /// Sample mean per step.
    pub centre: Vec<[f64; 12]>,
    /// Sample standard deviation (denominator N - 1) per step.
    pub spread: Vec<[f64; 12]>,
}

impl McRollout {
    /// Per step and state the mean and the standard deviation (denominator N - 1; 0 for
    /// one path) of N paths, over the steps all of them reach.
    pub fn from_paths(paths: &[Vec<[f64; 12]>]) -> McRollout {
        let k = paths.iter().map(Vec::len).min().unwrap_or(0);
        let nf = paths.len() as f64;
        let mut centre = vec![[0.0; 12]; k];
        let mut spread = vec![[0.0; 12]; k];
        for step in 0..k {
            for j in 0..12 {
                let m = paths.iter().map(|p| p[step][j]).sum::<f64>() / nf;
                let v = if paths.len() > 1 {
                    paths.iter().map(|p| (p[step][j] - m).powi(2)).sum::<f64>() / (nf - 1.0)
                } else {
                    0.0
                };
                centre[step][j] = m;
                spread[step][j] = v.sqrt();
            }
        }
        McRollout { centre, spread }
    }
}

/// A standard normal draw (Box-Muller on SplitMix64).
fn normal(r: &mut SplitMix) -> f64 {
    let u1 = ((r.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (r.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// The stream of sample `s` of a flight: depends on the seed, the flight name and `s`
/// only (not on threads or input order).
fn stream_seed(seed: u64, flight: &str, s: usize) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in flight.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    seed ^ h ^ (s as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// Monte Carlo rollout of one flight (`x`, `u`, `w` of length N > H): warm start from the
/// first H recorded states, then K = N - H sampled steps. Needs a log-variance head
/// (`None` without one).
pub fn mc_rollout(
    model: &Model,
    name: &str,
    x: &[[f64; 12]],
    u: &[[f64; 4]],
    w: &[[f64; 3]],
    mc: McSettings,
) -> Option<McRollout> {
    let h = model.history();
    let n = x.len().min(u.len()).min(w.len());
    if !model.has_logvar() || n <= h || mc.samples < 2 {
        return None;
    }
    let k = n - h;
    let paths: Vec<Vec<[f64; 12]>> = (0..mc.samples)
        .into_par_iter()
        .map(|s| {
            let mut rng = SplitMix(stream_seed(mc.seed, name, s));
            let mut sp = model.stream();
            for t in 0..h {
                sp.push(&x[t], &u[t], &w[t]);
            }
            let mut out = Vec::with_capacity(k);
            for step in 0..k {
                let t = h - 1 + step;
                let o = sp.predict().expect("warm after H rows");
                let lv = o.logvar.expect("log-variance head");
                let xs: [f64; 12] =
                    std::array::from_fn(|j| o.mean[j] + (lv[j] / 2.0).exp() * normal(&mut rng));
                out.push(xs);
                if step + 1 < k {
                    sp.push_predicted(&xs, &u[t + 1], &w[t + 1]);
                }
            }
            out
        })
        .collect();
    Some(McRollout::from_paths(&paths))
}

/// One Monte Carlo trajectory of a flight: its rollout from sample `start`, and the local
/// scale its spread is multiplied by for the calibrated interval (all 1 without one).
#[derive(Debug, Clone, PartialEq)]
pub struct McTrajectory {
    /// First predicted sample (the warm start is `start − H .. start − 1`).
    pub start: usize,
    /// The rollout.
    pub rollout: McRollout,
    /// Local scale per state at `start`.
    pub scale: [f64; 12],
}

/// How the trajectories of a flight are laid out and scaled.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrajectoryLayout<'a> {
    /// A trajectory starts every this many seconds (None: one, at H).
    pub start_every_s: Option<f64>,
    /// The one-step local scale and the flight's one-step residuals (window i's target is
    /// sample H + i).
    pub local: Option<(&'a LocalScaleParams, &'a [super::Residual])>,
    /// Multiply each trajectory's scale by the previous trajectory's ([`previous_scale`]);
    /// needs `start_every_s`. The first trajectory is then only that past (its rollout
    /// `start_every_s` long) and is not returned.
    pub previous: bool,
}

/// The Monte Carlo trajectories of one flight (`x`, `u`, `w`) as `layout` says, each at
/// most the longest horizon long. Empty without a log-variance head.
pub fn mc_trajectories(
    model: &Model,
    name: &str,
    x: &[[f64; 12]],
    u: &[[f64; 4]],
    w: &[[f64; 3]],
    mc: McSettings,
    layout: TrajectoryLayout<'_>,
) -> Vec<McTrajectory> {
    let TrajectoryLayout {
        start_every_s,
        local,
        previous,
    } = layout;
    let h = model.history();
    let dt = model.dt();
    let n = x.len().min(u.len()).min(w.len());
    let longest = horizon_steps(HORIZONS[HORIZONS.len() - 1].1, dt);
    let every = start_every_s.map(|s| horizon_steps(s, dt).max(1));
    let mut starts = Vec::new();
    let mut t0 = h;
    while t0 < n {
        starts.push(t0);
        match every {
            Some(e) => t0 += e,
            None => break,
        }
    }
    // The local scale at each start, from the windows before it.
    let mut scales = Vec::with_capacity(starts.len());
    let mut ls = local.map(|(p, _)| LocalScale::new(p));
    let mut next = 0usize;
    for &t0 in &starts {
        if let (Some(l), Some((_, res))) = (ls.as_mut(), local) {
            while next < res.len() && h + next < t0 {
                l.update(&res[next].0, &res[next].1);
                next += 1;
            }
        }
        scales.push(ls.as_ref().map_or([1.0; 12], LocalScale::scale));
    }
    let previous = previous && every.is_some();
    let ts: Vec<McTrajectory> = starts
        .into_iter()
        .zip(scales)
        .enumerate()
        .filter_map(|(i, (t0, scale))| {
            // With the previous trajectory's scale, the first trajectory is only the past of
            // the second: its first `every` steps are all that is used.
            let len = match every {
                Some(e) if previous && i == 0 => e,
                _ => longest,
            };
            let end = n.min(t0 + len);
            let tag = if every.is_some() {
                format!("{name}@{t0}")
            } else {
                name.to_string()
            };
            let r = mc_rollout(
                model,
                &tag,
                &x[t0 - h..end],
                &u[t0 - h..end],
                &w[t0 - h..end],
                mc,
            )?;
            Some(McTrajectory {
                start: t0,
                rollout: r,
                scale,
            })
        })
        .collect();
    match every {
        Some(e) if previous => {
            let past: Vec<[f64; 12]> = ts.iter().map(|t| previous_scale(x, h, t, e)).collect();
            // Trajectory i + 1 (starting `e` steps after trajectory i) takes past[i].
            ts.into_iter()
                .skip(1)
                .zip(past)
                .map(|(mut t, r)| {
                    t.scale = std::array::from_fn(|j| t.scale[j] * r[j]);
                    t
                })
                .collect()
        }
        _ => ts,
    }
}

/// The previous-trajectory scale a trajectory `t` passes on to the one starting `every`
/// steps after it: per state, the RMS of its calibrated scores ([`trajectory_scores`], so
/// over its own local scale) over its first `every` steps, the part observed by that start
/// (non-finite scores skipped; 1 when none is finite; at least [`f64::MIN_POSITIVE`]).
pub fn previous_scale(x: &[[f64; 12]], h: usize, t: &McTrajectory, every: usize) -> [f64; 12] {
    let sc = trajectory_scores(x, h, t);
    let seen = &sc[..sc.len().min(every)];
    std::array::from_fn(|j| {
        let (sum, n) = seen
            .iter()
            .map(|r| r[j])
            .filter(|v| v.is_finite())
            .fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
        if n == 0 {
            1.0
        } else {
            (sum / n as f64).sqrt().max(f64::MIN_POSITIVE)
        }
    })
}

/// The calibrated scores of a trajectory: [`rollout_scores`] over its local scale.
pub fn trajectory_scores(x: &[[f64; 12]], h: usize, t: &McTrajectory) -> Vec<[f64; 12]> {
    rollout_scores(&x[t.start - h..], h, &t.rollout)
        .into_iter()
        .map(|s| std::array::from_fn(|j| s[j] / t.scale[j]))
        .collect()
}

/// Normalised scores `|e_{k,j}| / σ_MC,k,j` of a Monte Carlo rollout against the
/// recorded states (non-finite where the rollout diverged).
pub fn rollout_scores(x: &[[f64; 12]], h: usize, mc: &McRollout) -> Vec<[f64; 12]> {
    mc.centre
        .iter()
        .zip(&mc.spread)
        .enumerate()
        .map(|(k, (c, s))| {
            let e = errors(c, &x[h + k]);
            std::array::from_fn(|j| e[j].abs() / s[j].max(MIN_SPREAD))
        })
        .collect()
}

/// The trajectory part of a calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryCalibration {
    /// Always "mc" (Monte Carlo rollout).
    pub method: String,
    /// Samples and seed of the calibration rollouts (replay uses the same by default).
    pub samples: usize,
    /// Seed.
    pub seed: u64,
    /// Level of the factors.
    pub level: f64,
    /// Per horizon of [`HORIZONS`] (label order): the factor per state, or null when no
    /// calibration flight is that long.
    pub per_horizon: Vec<Option<Vec<f64>>>,
    /// Per horizon: the sup-norm band factor (largest score over steps and states), or
    /// null when too few flights reach the horizon (rank ceil((n + 1) level) > n).
    pub sup_band: Vec<Option<f64>>,
    /// Per horizon: calibration trajectories reaching it (one per flight without
    /// `start_every_s`).
    pub flights: Vec<usize>,
    /// A trajectory starts every this many seconds of a flight (absent: one per flight,
    /// files written before starts existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_every_s: Option<f64>,
    /// The local scale of the trajectory scores (absent: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub local_scale: Option<LocalScaleParams>,
    /// Whether each trajectory's scale is multiplied by the previous trajectory's
    /// ([`previous_scale`]; absent: false, files written before it existed).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub previous_scale: bool,
}

impl TrajectoryCalibration {
    /// The layout the calibration trajectories had, for a flight with one-step residuals
    /// `res` (used only with a local scale).
    pub fn layout<'a>(&'a self, res: Option<&'a [super::Residual]>) -> TrajectoryLayout<'a> {
        TrajectoryLayout {
            start_every_s: self.start_every_s,
            local: self.local_scale.as_ref().zip(res),
            previous: self.previous_scale,
        }
    }

    /// Checks the shape (at read time).
    pub fn check(&self) -> Result<(), String> {
        let n = HORIZONS.len();
        if self.method != "mc" || self.samples < 2 {
            return Err(format!(
                "trajectory: method {:?} with {} samples; expected \"mc\" with at least 2",
                self.method, self.samples
            ));
        }
        if self.per_horizon.len() != n || self.sup_band.len() != n || self.flights.len() != n {
            return Err(format!(
                "trajectory: per_horizon, sup_band and flights need {n} entries (horizons {:?})",
                HORIZONS.map(|h| h.0)
            ));
        }
        for f in self.per_horizon.iter().flatten() {
            if f.len() != 12 || f.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(format!("trajectory: a per-horizon factor list is not 12 finite positive numbers: {f:?}"));
            }
        }
        if self
            .sup_band
            .iter()
            .flatten()
            .any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err("trajectory: a sup_band factor is not finite and positive".into());
        }
        if let Some(e) = self.start_every_s {
            if !(e.is_finite() && e > 0.0) {
                return Err(format!(
                    "trajectory: start_every_s {e} is not a positive number"
                ));
            }
        }
        if let Some(l) = &self.local_scale {
            l.check().map_err(|m| format!("trajectory: {m}"))?;
        }
        if self.previous_scale && self.start_every_s.is_none() {
            return Err("trajectory: previous_scale needs start_every_s".into());
        }
        Ok(())
    }

    /// Calibrates from the scores of each calibration trajectory ([`trajectory_scores`]),
    /// recording how the trajectories were made (`start_every_s`, `local_scale`,
    /// `previous_scale`).
    pub fn from_scores(
        flights: &[Vec<[f64; 12]>],
        mc: McSettings,
        dt: f64,
        start_every_s: Option<f64>,
        local_scale: Option<LocalScaleParams>,
        previous_scale: bool,
    ) -> TrajectoryCalibration {
        let mut per_horizon = Vec::new();
        let mut sup_band = Vec::new();
        let mut counts = Vec::new();
        for (_, hs) in HORIZONS {
            let nh = horizon_steps(hs, dt);
            let reach: Vec<&Vec<[f64; 12]>> =
                flights.iter().filter(|f| f.len() >= nh && nh > 0).collect();
            counts.push(reach.len());
            let per: Option<Vec<f64>> = (0..12)
                .map(|j| {
                    let mut s: Vec<f64> = reach
                        .iter()
                        .flat_map(|f| f[..nh].iter().map(move |r| r[j]))
                        .collect();
                    split_quantile(&mut s, LEVEL).map(|q| q.max(f64::MIN_POSITIVE))
                })
                .collect();
            per_horizon.push(if reach.is_empty() { None } else { per });
            let mut sup: Vec<f64> = reach
                .iter()
                .map(|f| {
                    f[..nh]
                        .iter()
                        .flat_map(|r| r.iter().copied())
                        .fold(0.0, f64::max)
                })
                .collect();
            sup_band.push(split_quantile(&mut sup, LEVEL).map(|q| q.max(f64::MIN_POSITIVE)));
        }
        TrajectoryCalibration {
            method: "mc".into(),
            samples: mc.samples,
            seed: mc.seed,
            level: LEVEL,
            per_horizon,
            sup_band,
            flights: counts,
            start_every_s,
            local_scale,
            previous_scale,
        }
    }
}

/// Sums of the rollout intervals of one flight or a pool, per horizon.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RolloutUncAcc {
    /// Per horizon (None when the flight is shorter).
    pub horizons: [Option<HorizonSums>; 6],
    /// Samples per flight.
    pub samples: usize,
    /// Seed.
    pub seed: u64,
    /// The spread is an ensemble's (`samples` = members), not Monte Carlo draws.
    pub ensemble: bool,
}

/// Counts and widths over the steps k < n_h, all states.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HorizonSums {
    /// (step, state) pairs.
    pub n: u64,
    /// Inside the raw `centre ± z95 σ_MC` interval.
    pub inside: u64,
    /// Σ raw width.
    pub width: f64,
    /// Inside the calibrated interval (with a calibration).
    pub cal_inside: u64,
    /// Σ calibrated width.
    pub cal_width: f64,
    /// Trajectories wholly inside the sup-norm band up to h.
    pub band_inside: u64,
    /// Trajectories scored.
    pub flights: u64,
    /// Whether calibrated values were computed.
    pub calibrated: bool,
    /// Whether the sup band existed.
    pub band: bool,
}

impl RolloutUncAcc {
    /// Scores one Monte Carlo trajectory of a flight against the recorded `x` (the whole
    /// flight): raw `centre ± z95 σ_MC`, calibrated `centre ± q σ_MC ŝ`.
    pub fn from_trajectory(
        x: &[[f64; 12]],
        h: usize,
        dt: f64,
        t: &McTrajectory,
        set: McSettings,
        cal: Option<&TrajectoryCalibration>,
    ) -> RolloutUncAcc {
        let mc = &t.rollout;
        let scores = rollout_scores(&x[t.start - h..], h, mc);
        let mut a = RolloutUncAcc {
            samples: set.samples,
            seed: set.seed,
            ..Default::default()
        };
        for (i, (_, hs)) in HORIZONS.iter().enumerate() {
            let nh = horizon_steps(*hs, dt);
            if nh == 0 || scores.len() < nh {
                continue;
            }
            let q = cal.and_then(|c| c.per_horizon[i].as_ref());
            let band = cal.and_then(|c| c.sup_band[i]);
            let mut s = HorizonSums {
                flights: 1,
                calibrated: q.is_some(),
                band: band.is_some(),
                ..Default::default()
            };
            let mut sup = 0.0f64;
            for (sk, spk) in scores[..nh].iter().zip(&mc.spread) {
                for j in 0..12 {
                    let sc = sk[j];
                    let sd = spk[j].max(MIN_SPREAD);
                    s.n += 1;
                    if sc <= Z95 {
                        s.inside += 1;
                    }
                    s.width += 2.0 * Z95 * sd;
                    let cs = sc / t.scale[j];
                    if let Some(q) = q {
                        if cs <= q[j] {
                            s.cal_inside += 1;
                        }
                        s.cal_width += 2.0 * q[j] * sd * t.scale[j];
                    }
                    sup = if cs.is_finite() {
                        sup.max(cs)
                    } else {
                        f64::INFINITY
                    };
                }
            }
            if let Some(b) = band {
                if sup <= b {
                    s.band_inside = 1;
                }
            }
            a.horizons[i] = Some(s);
        }
        a
    }
    /// Adds another flight.
    pub fn merge(&mut self, o: &RolloutUncAcc) {
        for i in 0..6 {
            match (self.horizons[i].as_mut(), &o.horizons[i]) {
                (Some(a), Some(b)) => {
                    a.n += b.n;
                    a.inside += b.inside;
                    a.width += b.width;
                    a.cal_inside += b.cal_inside;
                    a.cal_width += b.cal_width;
                    a.band_inside += b.band_inside;
                    a.flights += b.flights;
                    a.calibrated &= b.calibrated;
                    a.band &= b.band;
                }
                (None, Some(b)) => self.horizons[i] = Some(b.clone()),
                _ => {}
            }
        }
        if self.samples == 0 {
            self.samples = o.samples;
            self.seed = o.seed;
            self.ensemble = o.ensemble;
        }
    }
    /// The metrics (`rollout.uncertainty`).
    pub fn summary(&self) -> RolloutUncertainty {
        RolloutUncertainty {
            method: if self.ensemble { "ensemble" } else { "mc" },
            samples: self.samples,
            seed: self.seed,
            horizons: HorizonUnc(std::array::from_fn(|i| {
                self.horizons[i].as_ref().map(|s| {
                    let n = s.n as f64;
                    HorizonUncertainty {
                        picp95: Some(s.inside as f64 / n),
                        mpiw95: Some(s.width / n).filter(|v| v.is_finite()),
                        calibrated: s.calibrated.then(|| CalibratedHorizon {
                            picp95: Some(s.cal_inside as f64 / n),
                            mpiw95: Some(s.cal_width / n).filter(|v| v.is_finite()),
                            band_coverage: s.band.then(|| s.band_inside as f64 / s.flights as f64),
                        }),
                        flights: s.flights,
                    }
                })
            })),
        }
    }
}

/// `rollout.uncertainty` of report.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RolloutUncertainty {
    /// "mc", or "ensemble" (`--ensemble`: the members' rollouts, `samples` = members).
    pub method: &'static str,
    /// Sample trajectories per flight.
    pub samples: usize,
    /// Seed.
    pub seed: u64,
    /// Per horizon label.
    pub horizons: HorizonUnc,
}

/// Per-horizon values in [`HORIZONS`] order; serialises as an ordered map.
#[derive(Debug, Clone, PartialEq)]
pub struct HorizonUnc(pub [Option<HorizonUncertainty>; 6]);

impl Serialize for HorizonUnc {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(6))?;
        for (k, (label, _)) in HORIZONS.iter().enumerate() {
            m.serialize_entry(label, &self.0[k])?;
        }
        m.end()
    }
}

/// One horizon.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HorizonUncertainty {
    /// Fraction of (step, state) pairs, steps k < n_h, inside `centre ± z95 σ_MC`.
    pub picp95: Option<f64>,
    /// Mean raw width (mixed units).
    pub mpiw95: Option<f64>,
    /// With a trajectory calibration: the calibrated band.
    pub calibrated: Option<CalibratedHorizon>,
    /// Trajectories that reach the horizon (JSON key `flights`, kept from schema 3).
    pub flights: u64,
}

/// Calibrated values of one horizon.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibratedHorizon {
    /// Fraction of (step, state) pairs inside `centre ± q_{h,j} σ_MC`.
    pub picp95: Option<f64>,
    /// Mean calibrated width.
    pub mpiw95: Option<f64>,
    /// Fraction of trajectories wholly inside the sup-norm band up to h (null when the
    /// calibration had too few trajectories for one).
    pub band_coverage: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conformal::window_residuals;
    use crate::model::fixture::{synthetic_flight, write_fixture, FixtureSpec};

    fn model() -> (tempfile::TempDir, Model) {
        let td = tempfile::tempdir().unwrap();
        write_fixture(td.path(), &FixtureSpec::default()).unwrap();
        let m = Model::load(td.path()).unwrap();
        (td, m)
    }

    #[test]
    fn trajectories_start_every_five_seconds_and_are_seeded() {
        let (_td, m) = model();
        let h = m.history();
        // 50 + 600 rows at 50 Hz: starts at 50, 300, 550.
        let (x, u, w) = synthetic_flight(h + 600, 3);
        let mc = McSettings {
            samples: 4,
            seed: 7,
        };
        let every = TrajectoryLayout {
            start_every_s: Some(START_EVERY_S),
            ..Default::default()
        };
        let ts = mc_trajectories(&m, "f", &x, &u, &w, mc, every);
        assert_eq!(
            ts.iter().map(|t| t.start).collect::<Vec<_>>(),
            [50, 300, 550]
        );
        // At most the longest horizon (20 s = 1000 steps) long; to the flight's end here.
        assert_eq!(ts[0].rollout.centre.len(), 600);
        assert_eq!(ts[2].rollout.centre.len(), 100);
        assert!(ts.iter().all(|t| t.scale == [1.0; 12]));
        let again = mc_trajectories(&m, "f", &x, &u, &w, mc, every);
        assert_eq!(ts, again);
        // Without starts: one rollout from H over the whole flight, as files written
        // before starts existed were made.
        let one = mc_trajectories(&m, "f", &x, &u, &w, mc, TrajectoryLayout::default());
        assert_eq!(one.len(), 1);
        assert_eq!(one[0].rollout, mc_rollout(&m, "f", &x, &u, &w, mc).unwrap());
    }

    #[test]
    fn the_local_scale_at_a_start_uses_only_earlier_one_step_windows() {
        let (_td, m) = model();
        let h = m.history();
        let (x, u, w) = synthetic_flight(h + 600, 4);
        let os = m.one_step_flight(&x, &u, &w);
        let res = window_residuals(&x, h, &os);
        let p = LocalScaleParams::from_seconds(5.0, m.dt());
        let mc = McSettings {
            samples: 3,
            seed: 1,
        };
        let layout = TrajectoryLayout {
            start_every_s: Some(5.0),
            local: Some((&p, &res)),
            previous: false,
        };
        let ts = mc_trajectories(&m, "f", &x, &u, &w, mc, layout);
        assert_eq!(ts[0].scale, [1.0; 12]);
        // The scale at start 300: the recursion over windows 0..250 (targets 50..299).
        let mut l = LocalScale::new(&p);
        for (e, s) in &res[..250] {
            l.update(e, s);
        }
        assert_eq!(ts[1].scale, l.scale());
        // Scores are the raw scores over that scale.
        let raw = rollout_scores(&x[300 - h..], h, &ts[1].rollout);
        let sc = trajectory_scores(&x, h, &ts[1]);
        assert!((sc[5][2] * ts[1].scale[2] - raw[5][2]).abs() <= 1e-12 * raw[5][2].abs());
    }

    #[test]
    fn the_previous_trajectory_scales_the_next_and_is_not_scored() {
        let (_td, m) = model();
        let h = m.history();
        let (x, u, w) = synthetic_flight(h + 600, 5);
        let os = m.one_step_flight(&x, &u, &w);
        let res = window_residuals(&x, h, &os);
        let p = LocalScaleParams::from_seconds(5.0, m.dt());
        let mc = McSettings {
            samples: 3,
            seed: 2,
        };
        let base = TrajectoryLayout {
            start_every_s: Some(5.0),
            local: Some((&p, &res)),
            previous: false,
        };
        let plain = mc_trajectories(&m, "f", &x, &u, &w, mc, base);
        let prev = mc_trajectories(
            &m,
            "f",
            &x,
            &u,
            &w,
            mc,
            TrajectoryLayout {
                previous: true,
                ..base
            },
        );
        // Starts 50, 300, 550: the first is only the past of the second.
        assert_eq!(prev.iter().map(|t| t.start).collect::<Vec<_>>(), [300, 550]);
        for (k, t) in prev.iter().enumerate() {
            let before = &plain[k];
            let now = &plain[k + 1];
            // Same draws as without the previous scale; the scale is the local one times the
            // RMS of the previous trajectory's calibrated scores over its first 250 steps.
            assert_eq!(t.rollout, now.rollout);
            let sc = trajectory_scores(&x, h, before);
            for j in [0, 4, 11] {
                let rms = (sc[..250].iter().map(|r| r[j] * r[j]).sum::<f64>() / 250.0).sqrt();
                let want = now.scale[j] * rms;
                assert!(
                    (t.scale[j] - want).abs() <= 1e-12 * want,
                    "{j}: {} vs {want}",
                    t.scale[j]
                );
            }
        }
        // The past trajectory's scale reads only its first `every` steps.
        let mut cut = plain[0].clone();
        cut.rollout.centre.truncate(250);
        cut.rollout.spread.truncate(250);
        assert_eq!(
            previous_scale(&x, h, &cut, 250),
            previous_scale(&x, h, &plain[0], 250)
        );
    }

    #[test]
    fn files_without_previous_scale_read_as_before_and_it_needs_starts() {
        let mc = McSettings {
            samples: 4,
            seed: 0,
        };
        let scores = vec![vec![[1.0; 12]; 1000]; 20];
        let cal = TrajectoryCalibration::from_scores(&scores, mc, 0.02, Some(5.0), None, true);
        assert_eq!(cal.check(), Ok(()));
        let mut v = serde_json::to_value(&cal).unwrap();
        assert_eq!(v["previous_scale"], true);
        // A file written before the field existed: no previous scale.
        v.as_object_mut().unwrap().remove("previous_scale");
        let old: TrajectoryCalibration = serde_json::from_value(v).unwrap();
        assert!(!old.previous_scale);
        assert!(!old.layout(None).previous);
        // The previous trajectory is one start earlier, so it needs starts.
        let bad = TrajectoryCalibration {
            start_every_s: None,
            ..cal
        };
        assert!(bad
            .check()
            .unwrap_err()
            .contains("previous_scale needs start_every_s"));
    }
}
