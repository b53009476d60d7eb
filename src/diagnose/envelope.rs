//! Training-envelope excursions (docs/metrics.md "Training envelope"): each flight's
//! quantities (the model inputs and airspeed, angle of attack, sideslip, wind speed)
//! against the trained min–max the card records (outside: a value training never saw),
//! the fraction of windows outside, the farthest excursion, the fraction in the trained
//! tails (beyond the 0.5–99.5 % quantiles), and the one-step RMSE inside versus outside.

use serde::Serialize;

use crate::metrics::{Groups, SqAcc};
use crate::model::envelope::{EnvelopeCard, EnvelopeRange};
use ustar_episode::frames::ned_to_body;

/// (name, unit) of every quantity, in report order; the same list as
/// `training/ustar_train/envelope.py` `QUANTITIES`.
pub const QUANTITIES: [(&str, &str); 20] = [
    ("u", "m/s"),
    ("v", "m/s"),
    ("w", "m/s"),
    ("p", "rad/s"),
    ("q", "rad/s"),
    ("r", "rad/s"),
    ("phi", "rad"),
    ("theta", "rad"),
    ("psi", "rad"),
    ("elevator", "1"),
    ("aileron", "1"),
    ("rudder", "1"),
    ("throttle", "1"),
    ("wind_n", "m/s"),
    ("wind_e", "m/s"),
    ("wind_d", "m/s"),
    ("airspeed", "m/s"),
    ("alpha", "rad"),
    ("beta", "rad"),
    ("wind_speed", "m/s"),
];
/// Index of airspeed in [`QUANTITIES`].
pub const AIRSPEED: usize = 16;
/// Index of |wind| in [`QUANTITIES`].
pub const WIND_SPEED: usize = 19;
/// Index of the angle of attack in [`QUANTITIES`].
pub const ALPHA: usize = 17;

/// A value counts as outside when it lies more than this many trained widths
/// (`q99.5 − q0.5`) beyond the trained min–max. Flight-level quantities (a flight's
/// cruise airspeed, its trim elevator) take one value per training flight, so the
/// trained min–max of a few dozen flights is itself a sample: a new flight drawn the
/// same way lands just beyond it about once in twenty.
pub const MARGIN: f64 = 0.1;

/// The rule that makes a value outside, as the report states it.
pub const OUTSIDE_RULE: &str =
    "beyond the trained min–max by more than 0.1 × the trained 0.5–99.5 % width";

/// The quantities of one sample: states 0-8, controls, NED wind, airspeed `|v_r|`,
/// `alpha = atan2(w_r, u_r)`, `beta = asin(clamp(v_r/|v_r|))` (0 at zero airspeed) and
/// `|w_ned|`, with `v_r = [u, v, w] - R^T w_ned`.
pub fn quantities(x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) -> [f64; 20] {
    let wb = ned_to_body(*w, [x[6], x[7], x[8]]);
    let (ur, vr, wr) = (x[0] - wb[0], x[1] - wb[1], x[2] - wb[2]);
    let va = (ur * ur + vr * vr + wr * wr).sqrt();
    let beta = if va > 0.0 {
        (vr / va).clamp(-1.0, 1.0).asin()
    } else {
        0.0
    };
    let ws = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let mut q = [0.0; 20];
    q[..9].copy_from_slice(&x[..9]);
    q[9..13].copy_from_slice(u);
    q[13..16].copy_from_slice(w);
    q[16] = va;
    q[17] = wr.atan2(ur);
    q[18] = beta;
    q[19] = ws;
    q
}

/// The card's ranges in [`QUANTITIES`] order (None for a quantity the card lacks).
pub fn ranges(card: &EnvelopeCard) -> [Option<EnvelopeRange>; 20] {
    std::array::from_fn(|k| card.quantities.get(QUANTITIES[k].0).map(|q| q.range))
}

/// The trained width `q99.5 − q0.5` (floored at 1e-3 of max − min and at 1e-12).
fn width(r: &EnvelopeRange) -> f64 {
    (r.q995 - r.q005).max((r.max - r.min) * 1e-3).max(1e-12)
}

/// Excursion of `v` beyond the trained min–max in units of the trained width; 0 inside.
/// A window is outside when it exceeds [`MARGIN`].
pub fn excursion(r: &EnvelopeRange, v: f64) -> f64 {
    if v > r.max {
        (v - r.max) / width(r)
    } else if v < r.min {
        (r.min - v) / width(r)
    } else {
        0.0
    }
}

/// Whether `v` lies in a trained tail: beyond the 0.5–99.5 % quantiles (about 1 % of the
/// samples of a flight drawn like the training flights).
pub fn in_tail(r: &EnvelopeRange, v: f64) -> bool {
    v > r.q995 || v < r.q005
}

/// Per-quantity sums of one flight or the pool.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuantityAcc {
    /// Windows counted.
    pub n: u64,
    /// Windows outside (excursion > [`MARGIN`]).
    pub outside: u64,
    /// Windows in a trained tail ([`in_tail`]).
    pub tail: u64,
    /// Smallest and largest value seen.
    pub lo: f64,
    /// Largest value seen.
    pub hi: f64,
    /// Farthest excursion.
    pub farthest: f64,
}

impl Default for QuantityAcc {
    fn default() -> Self {
        QuantityAcc {
            n: 0,
            outside: 0,
            tail: 0,
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
            farthest: 0.0,
        }
    }
}

/// One-step error sums of the three predictors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ErrAcc {
    /// The model.
    pub model: SqAcc,
    /// Persistence.
    pub persistence: SqAcc,
    /// Physics-only, when present.
    pub physics: Option<SqAcc>,
}

impl ErrAcc {
    /// Adds one window's errors.
    pub fn push(&mut self, m: &[f64; 12], p: &[f64; 12], ph: Option<&[f64; 12]>) {
        self.model.push(m);
        self.persistence.push(p);
        if let Some(e) = ph {
            self.physics.get_or_insert_with(SqAcc::default).push(e);
        }
    }
    /// Adds another accumulator.
    pub fn merge(&mut self, o: &ErrAcc) {
        self.model.merge(&o.model);
        self.persistence.merge(&o.persistence);
        if let Some(b) = &o.physics {
            self.physics.get_or_insert_with(SqAcc::default).merge(b);
        }
    }
    /// Grouped RMSE of the three.
    pub fn summary(&self) -> ErrGroups {
        ErrGroups {
            windows: self.model.n,
            model: self.model.groups(),
            persistence: self.persistence.groups(),
            physics: self.physics.as_ref().map(SqAcc::groups),
        }
    }
}

/// Grouped one-step RMSE of the three predictors over some windows.
#[derive(Debug, Clone, Serialize)]
pub struct ErrGroups {
    /// Windows.
    pub windows: u64,
    /// The model.
    pub model: Groups,
    /// Persistence.
    pub persistence: Groups,
    /// Physics-only (null without physics).
    pub physics: Option<Groups>,
}

/// Envelope sums of one flight or the pool.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EnvelopeAcc {
    /// Per quantity, [`QUANTITIES`] order.
    pub per: [QuantityAcc; 20],
    /// Windows with every quantity inside.
    pub inside: ErrAcc,
    /// Windows with some quantity outside.
    pub outside: ErrAcc,
}

impl EnvelopeAcc {
    /// Adds the window whose current sample has quantities `q`, with the three
    /// predictors' one-step errors.
    pub fn push(
        &mut self,
        ranges: &[Option<EnvelopeRange>; 20],
        q: &[f64; 20],
        e: (&[f64; 12], &[f64; 12], Option<&[f64; 12]>),
    ) {
        let mut any = false;
        for k in 0..20 {
            let Some(r) = &ranges[k] else { continue };
            let a = &mut self.per[k];
            let x = excursion(r, q[k]);
            a.n += 1;
            a.lo = a.lo.min(q[k]);
            a.hi = a.hi.max(q[k]);
            a.farthest = a.farthest.max(x);
            a.tail += u64::from(in_tail(r, q[k]));
            if x > MARGIN {
                a.outside += 1;
                any = true;
            }
        }
        if any {
            self.outside.push(e.0, e.1, e.2);
        } else {
            self.inside.push(e.0, e.1, e.2);
        }
    }
    /// Adds another accumulator.
    pub fn merge(&mut self, o: &EnvelopeAcc) {
        for k in 0..20 {
            let (a, b) = (&mut self.per[k], &o.per[k]);
            a.n += b.n;
            a.outside += b.outside;
            a.tail += b.tail;
            a.lo = a.lo.min(b.lo);
            a.hi = a.hi.max(b.hi);
            a.farthest = a.farthest.max(b.farthest);
        }
        self.inside.merge(&o.inside);
        self.outside.merge(&o.outside);
    }
    /// The report section.
    pub fn summary(&self, ranges: &[Option<EnvelopeRange>; 20]) -> EnvelopeReport {
        let quantities: Vec<QuantityReport> = (0..20)
            .filter_map(|k| {
                let r = ranges[k]?;
                let a = &self.per[k];
                Some(QuantityReport {
                    name: QUANTITIES[k].0,
                    unit: QUANTITIES[k].1,
                    trained: [r.q005, r.q995],
                    trained_median: r.q50,
                    trained_min_max: [r.min, r.max],
                    flight: (a.n > 0).then_some([a.lo, a.hi]),
                    outside_fraction: (a.n > 0).then(|| a.outside as f64 / a.n as f64),
                    tail_fraction: (a.n > 0).then(|| a.tail as f64 / a.n as f64),
                    farthest_excursion: (a.n > 0).then_some(a.farthest),
                })
            })
            .collect();
        let n = self.inside.model.n + self.outside.model.n;
        let finding = finding(&quantities);
        EnvelopeReport {
            outside_rule: OUTSIDE_RULE,
            windows: n,
            outside_any_fraction: (n > 0).then(|| self.outside.model.n as f64 / n as f64),
            one_step_inside: self.inside.summary(),
            one_step_outside: self.outside.summary(),
            quantities,
            finding,
        }
    }
}

/// One quantity of the envelope section.
#[derive(Debug, Clone, Serialize)]
pub struct QuantityReport {
    /// Quantity name ([`QUANTITIES`]).
    pub name: &'static str,
    /// SI unit.
    pub unit: &'static str,
    /// Trained 0.5 % and 99.5 % quantiles.
    pub trained: [f64; 2],
    /// Trained median.
    pub trained_median: f64,
    /// Trained min and max.
    pub trained_min_max: [f64; 2],
    /// This flight's (or the pool's) min and max.
    pub flight: Option<[f64; 2]>,
    /// Fraction of windows outside ([`OUTSIDE_RULE`]).
    pub outside_fraction: Option<f64>,
    /// Fraction of windows in a trained tail (beyond the 0.5–99.5 % quantiles; about 1 %
    /// on a flight drawn like the training flights).
    pub tail_fraction: Option<f64>,
    /// Farthest excursion beyond the trained min–max, in trained widths.
    pub farthest_excursion: Option<f64>,
}

/// report.json `envelope` of a flight or the pool.
#[derive(Debug, Clone, Serialize)]
pub struct EnvelopeReport {
    /// [`OUTSIDE_RULE`].
    pub outside_rule: &'static str,
    /// Windows compared.
    pub windows: u64,
    /// Fraction of windows with any quantity outside.
    pub outside_any_fraction: Option<f64>,
    /// One-step RMSE over the windows with every quantity inside.
    pub one_step_inside: ErrGroups,
    /// One-step RMSE over the windows with some quantity outside.
    pub one_step_outside: ErrGroups,
    /// Per quantity.
    pub quantities: Vec<QuantityReport>,
    /// Plain-language finding (null when nothing is outside on more than 1 % of windows).
    pub finding: Option<String>,
}

/// Quantities named first when equally far outside: what a user can act on.
const PRIORITY: [&str; 4] = ["airspeed", "alpha", "beta", "wind_speed"];

fn fmt_value(v: f64, unit: &str) -> String {
    if unit == "rad" || unit == "rad/s" {
        let d = v.to_degrees();
        format!("{d:.1}")
    } else {
        let a = v.abs();
        if a >= 10.0 {
            format!("{v:.1}")
        } else {
            format!("{v:.2}")
        }
    }
}

fn fmt_unit(unit: &str) -> &str {
    match unit {
        "rad" => "°",
        "rad/s" => "°/s",
        "1" => "",
        u => u,
    }
}

/// One quantity as text: "airspeed 8.2–14.1 m/s (100 % of samples outside); trained 43.3–59.4 m/s"
/// (the trained min–max).
pub fn describe(q: &QuantityReport) -> Option<String> {
    let f = q.flight?;
    let frac = q.outside_fraction?;
    let u = fmt_unit(q.unit);
    let sp = if u.is_empty() || u.starts_with('°') {
        ""
    } else {
        " "
    };
    Some(format!(
        "{} {}–{}{sp}{u} ({:.0} % of samples outside); trained {}–{}{sp}{u}",
        q.name,
        fmt_value(f[0], q.unit),
        fmt_value(f[1], q.unit),
        frac * 100.0,
        fmt_value(q.trained_min_max[0], q.unit),
        fmt_value(q.trained_min_max[1], q.unit),
    ))
}

/// The quantities outside on more than 1 % of windows, most outside first (ties within
/// 5 percentage points: [`PRIORITY`] first, then the farthest excursion).
pub fn ranked(qs: &[QuantityReport]) -> Vec<&QuantityReport> {
    let mut v: Vec<&QuantityReport> = qs
        .iter()
        .filter(|q| q.outside_fraction.is_some_and(|f| f > 0.01))
        .collect();
    let prio = |n: &str| {
        PRIORITY
            .iter()
            .position(|p| *p == n)
            .unwrap_or(PRIORITY.len())
    };
    v.sort_by(|a, b| {
        let (fa, fb) = (
            a.outside_fraction.unwrap_or(0.0),
            b.outside_fraction.unwrap_or(0.0),
        );
        let band = |f: f64| (f * 20.0).round() as i64;
        band(fb)
            .cmp(&band(fa))
            .then(prio(a.name).cmp(&prio(b.name)))
            .then(
                b.farthest_excursion
                    .unwrap_or(0.0)
                    .total_cmp(&a.farthest_excursion.unwrap_or(0.0)),
            )
    });
    v
}

fn finding(qs: &[QuantityReport]) -> Option<String> {
    let r = ranked(qs);
    let first = describe(r.first()?)?;
    let more = r.len() - 1;
    Some(if more > 0 {
        format!("outside the training envelope: {first} (and {more} more quantities)")
    } else {
        format!("outside the training envelope: {first}")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same case as training/tests/test_diagnose.py `test_derived_quantities`.
    #[test]
    fn derived_quantities_of_a_head_wind() {
        let mut x = [0.0; 12];
        x[0] = 50.0;
        x[2] = 5.0;
        let q = quantities(&x, &[0.0; 4], &[-10.0, 0.0, 0.0]);
        assert!((q[AIRSPEED] - 60f64.hypot(5.0)).abs() < 1e-12);
        assert!((q[ALPHA] - 5f64.atan2(60.0)).abs() < 1e-12);
        assert!(q[18].abs() < 1e-12);
        assert!((q[WIND_SPEED] - 10.0).abs() < 1e-12);
        let r = EnvelopeRange {
            q005: 0.0,
            q50: 0.5,
            q995: 1.0,
            min: -0.1,
            max: 1.1,
        };
        // Width q99.5 − q0.5 = 1, measured beyond the trained min–max.
        assert_eq!(excursion(&r, 0.5), 0.0);
        assert_eq!(excursion(&r, 1.05), 0.0);
        assert!(in_tail(&r, 1.05) && !in_tail(&r, 0.5));
        assert!((excursion(&r, 1.6) - 0.5).abs() < 1e-12);
        assert!((excursion(&r, -2.1) - 2.0).abs() < 1e-12);
    }

    /// Regression: id_test flight 51 had 5.3 % of its pitch-rate samples "outside" when
    /// outside meant 10 % of the 0.5–99.5 % width beyond those quantiles, although every
    /// sample of a training-like flight but a tail lies within what training saw.
    #[test]
    fn a_value_in_the_trained_tail_is_not_outside() {
        let r = EnvelopeRange {
            q005: -0.055,
            q50: 0.0,
            q995: 0.056,
            min: -0.134,
            max: 0.095,
        };
        let mut acc = EnvelopeAcc::default();
        let mut ranges = [None; 20];
        ranges[4] = Some(r);
        let e = [0.0; 12];
        // 0.1 is beyond max 0.095 by 0.005 < 0.1 × 0.111: tail, not outside; 0.12 is out.
        for v in [0.0, 0.07, 0.1, 0.12] {
            let mut q = [0.0; 20];
            q[4] = v;
            acc.push(&ranges, &q, (&e, &e, None));
        }
        let s = acc.summary(&ranges);
        let q = &s.quantities[0];
        assert_eq!(q.outside_fraction, Some(0.25));
        assert_eq!(q.tail_fraction, Some(0.75));
    }
}
