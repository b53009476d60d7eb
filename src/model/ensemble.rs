//! Ensembles of checkpoints (`ustar replay --ensemble DIR`): the one-step prediction is
//! the equal-weight mixture of the members' Gaussians, the rollout is each member's own
//! deterministic rollout with the members' mean as the centre and their standard
//! deviation as the spread (scored by `crate::conformal::trajectory` like a Monte Carlo
//! rollout). Members must share history length, dt, integrator and the log-variance head.

use serde::Serialize;

use super::{FlightOneStep, Model};
use crate::conformal::trajectory::{McRollout, McSettings, McTrajectory, RolloutUncAcc};

/// Why a set of checkpoints cannot form an ensemble.
#[derive(Debug, thiserror::Error)]
pub enum EnsembleError {
    /// No member given.
    #[error("an ensemble needs at least one checkpoint")]
    Empty,
    /// A member differs from the first in something the mixture needs shared.
    #[error("ensemble member {member}: {what} is {got}, but the first member {first} has {want}; members must share history length, dt, integrator and the log-variance head")]
    Mismatch {
        /// The member's folder.
        member: String,
        /// The first member's folder.
        first: String,
        /// What differs.
        what: &'static str,
        /// The member's value.
        got: String,
        /// The first member's value.
        want: String,
    },
}

/// One member as report.json's `model.ensemble` lists it.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct MemberInfo {
    /// Checkpoint name from the card.
    pub name: String,
    /// Checkpoint folder.
    pub dir: String,
    /// SHA-256 of the member's model.json.
    pub card_sha256: String,
}

/// What `m` does not share with `first` of what one replay fixes for all its checkpoints
/// (history length, dt, integrator, the log-variance head), as (what, m's value, first's);
/// None when they agree. Ensembles and switches (`super::switch`) check it.
pub(crate) fn unshared(m: &Model, first: &Model) -> Option<(&'static str, String, String)> {
    if m.history() != first.history() {
        return Some((
            "history length",
            m.history().to_string(),
            first.history().to_string(),
        ));
    }
    if (m.dt() - first.dt()).abs() > 1e-9 * first.dt().abs() {
        return Some(("dt", m.dt().to_string(), first.dt().to_string()));
    }
    if m.integrator != first.integrator {
        return Some((
            "the integrator",
            format!("{:?}", m.integrator),
            format!("{:?}", first.integrator),
        ));
    }
    if m.has_logvar() != first.has_logvar() {
        let say = |b: bool| if b { "present" } else { "absent" }.to_string();
        return Some((
            "the log-variance head",
            say(m.has_logvar()),
            say(first.has_logvar()),
        ));
    }
    None
}

/// Checkpoints combined into one predictor.
#[derive(Debug, Clone)]
pub struct Ensemble {
    members: Vec<Model>,
}

/// The mixture of equal-weight Gaussians at one window: `mu = mean_i mu_i`,
/// `var = mean_i(sigma_i^2 + mu_i^2) - mu^2`; without log-variances (`logvars` None)
/// `var` is the spread of the `mu_i` alone (population variance, denominator M).
pub fn mixture(mus: &[[f64; 12]], logvars: Option<&[[f64; 12]]>) -> ([f64; 12], [f64; 12]) {
    let m = mus.len() as f64;
    let mu: [f64; 12] = std::array::from_fn(|j| mus.iter().map(|r| r[j]).sum::<f64>() / m);
    // mean_i(σ_i² + μ_i²) − μ², written as mean_i σ_i² + mean_i (μ_i − μ)²: the same
    // value without the cancellation of two large squares (positions of hundreds of
    // metres against variances of 1e-6 m²).
    let var: [f64; 12] = std::array::from_fn(|j| {
        mus.iter()
            .enumerate()
            .map(|(i, r)| (r[j] - mu[j]).powi(2) + logvars.map_or(0.0, |lv| lv[i][j].exp()))
            .sum::<f64>()
            / m
    });
    (mu, var)
}

impl Ensemble {
    /// Checks that the members can be mixed (the first is the reference; the error names
    /// the member that differs).
    pub fn new(members: Vec<Model>) -> Result<Ensemble, EnsembleError> {
        let first = members.first().ok_or(EnsembleError::Empty)?;
        for m in &members[1..] {
            let mismatch = |what, got: String, want: String| EnsembleError::Mismatch {
                member: m.dir().display().to_string(),
                first: first.dir().display().to_string(),
                what,
                got,
                want,
            };
            if let Some((what, got, want)) = unshared(m, first) {
                return Err(mismatch(what, got, want));
            }
        }
        Ok(Ensemble { members })
    }
    /// The members, in the order given.
    pub fn members(&self) -> &[Model] {
        &self.members
    }
    /// The members as report.json names them.
    pub fn member_infos(&self) -> Vec<MemberInfo> {
        self.members
            .iter()
            .map(|m| MemberInfo {
                name: m.card().name.clone(),
                dir: m.dir().display().to_string(),
                card_sha256: m.card_sha256().to_string(),
            })
            .collect()
    }
    /// One-step outputs of a flight: per window the [`mixture`] (mean, and the log of the
    /// mixture variance as `logvar`: always present, from the spread alone when the
    /// members have no log-variance head), the members' mean derivative and physics step;
    /// no gate.
    pub fn one_step_flight(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> FlightOneStep {
        let outs: Vec<FlightOneStep> = self
            .members
            .iter()
            .map(|m| m.one_step_flight(x, u, w))
            .collect();
        let n = outs.iter().map(|o| o.mean.len()).min().unwrap_or(0);
        let mut mean = Vec::with_capacity(n);
        let mut logvar = Vec::with_capacity(n);
        for i in 0..n {
            let mus: Vec<[f64; 12]> = outs.iter().map(|o| o.mean[i]).collect();
            let lvs: Option<Vec<[f64; 12]>> = outs
                .iter()
                .map(|o| o.logvar.as_ref().map(|l| l[i]))
                .collect();
            let (mu, var) = mixture(&mus, lvs.as_deref());
            mean.push(mu);
            logvar.push(var.map(|v| v.max(f64::MIN_POSITIVE).ln()));
        }
        let avg = |rows: Vec<&[[f64; 12]]>| -> Vec<[f64; 12]> {
            let m = rows.len() as f64;
            (0..n)
                .map(|i| std::array::from_fn(|j| rows.iter().map(|r| r[i][j]).sum::<f64>() / m))
                .collect()
        };
        let xdot = avg(outs.iter().map(|o| o.xdot.as_slice()).collect());
        let physics: Option<Vec<&[[f64; 12]]>> =
            outs.iter().map(|o| o.physics_mean.as_deref()).collect();
        FlightOneStep {
            mean,
            xdot,
            logvar: Some(logvar),
            gate: None,
            physics_mean: physics.map(avg),
        }
    }
    /// Each member's deterministic rollout of a flight; the centre is their mean and the
    /// spread their standard deviation (denominator M - 1; 0 for one member). Also
    /// returns the first member's physics-only rollout, when it has physics.
    pub fn rollout(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> (McRollout, Option<Vec<[f64; 12]>>) {
        let mut outs: Vec<super::RolloutOutput> = self
            .members
            .iter()
            .map(|m| m.rollout(x, u, w, None))
            .collect();
        let physics = outs.first_mut().and_then(|o| o.physics_mean.take());
        let rs: Vec<Vec<[f64; 12]>> = outs.into_iter().map(|o| o.mean).collect();
        (McRollout::from_paths(&rs), physics)
    }
}

/// The horizon-wise PICP95/MPIW95 sums of an ensemble rollout of a flight (`x` the whole
/// recorded flight, `ro` from [`Ensemble::rollout`], one trajectory from sample H):
/// scored as a Monte Carlo rollout with `centre ± z95 · spread`, `samples` = members.
pub fn rollout_acc(
    x: &[[f64; 12]],
    h: usize,
    dt: f64,
    ro: &McRollout,
    members: usize,
) -> RolloutUncAcc {
    let t = McTrajectory {
        start: h,
        rollout: ro.clone(),
        scale: [1.0; 12],
    };
    let set = McSettings {
        samples: members,
        seed: 0,
    };
    let mut a = RolloutUncAcc::from_trajectory(x, h, dt, &t, set, None);
    a.ensemble = true;
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixture_of_one_is_the_member_and_spread_only_without_heads() {
        let mu = [[1.5; 12]];
        let lv = [[0.3; 12]];
        let (m, v) = mixture(&mu, Some(&lv));
        assert_eq!(m, [1.5; 12]);
        assert!(v.iter().all(|&x| (x - 0.3f64.exp()).abs() < 1e-12));
        let (m, v) = mixture(&[[1.0; 12], [3.0; 12]], None);
        assert_eq!(m, [2.0; 12]);
        assert!(v.iter().all(|&x| (x - 1.0).abs() < 1e-12));
        let (_, v) = mixture(&[[1.0; 12], [3.0; 12]], Some(&[[0.0; 12], [0.0; 12]]));
        assert!(v.iter().all(|&x| (x - 2.0).abs() < 1e-12));
    }
}
