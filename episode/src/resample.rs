//! Put irregularly sampled signals onto one uniform clock.
//!
//! Each function takes source times `ts` (seconds, ascending; the caller sorts and drops
//! duplicates) and a target `grid` (ascending) and returns one `Option` per grid point:
//! `None` where the grid point lies outside the source span or the source has a gap
//! wider than `max_gap` around it. All run in O(len(ts) + len(grid)).

use crate::frames::quat_slerp;

/// Grid `t0, t0 + dt, ...` up to and including `t1` (within 1e-9 s). Empty if `t1 < t0`.
#[allow(clippy::neg_cmp_op_on_partial_ord)] // negated so that NaN gives an empty grid
pub fn uniform_grid(t0: f64, t1: f64, dt: f64) -> Vec<f64> {
    if !(t1 >= t0) || !(dt > 0.0) {
        return Vec::new();
    }
    let n = ((t1 - t0) / dt + 1e-9).floor() as usize + 1;
    (0..n).map(|k| t0 + k as f64 * dt).collect()
}

/// Where a grid time falls in a source series for linear interpolation: between samples
/// `k0` and `k1` at fraction `s` (a single-sample source gives `k0 == k1`, `s == 1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interp {
    /// Left sample.
    pub k0: usize,
    /// Right sample.
    pub k1: usize,
    /// Fraction of the way from `k0` to `k1`, in [0, 1].
    pub s: f64,
}

impl Interp {
    /// The interpolated value of column `vs`. At the right end of an interval it is the
    /// sample itself, so a grid point on a source sample gets that exact value.
    #[inline]
    pub fn lerp(&self, vs: &[f64]) -> f64 {
        self.lerp_by(|k| vs[k])
    }

    /// [`Interp::lerp`] of the column whose sample `k` is `v(k)`.
    #[inline]
    pub fn lerp_by(&self, v: impl Fn(usize) -> f64) -> f64 {
        if self.s >= 1.0 {
            v(self.k1)
        } else {
            let a = v(self.k0);
            a + self.s * (v(self.k1) - a)
        }
    }

    /// The sample nearer the grid time, `k0` on a tie: for signals whose samples are
    /// single noisy measurements (angular rate), which a blend of two would low-pass by an
    /// amount that depends on where the grid falls between them (docs in
    /// `ulog_import/README.md`, "What each column comes from").
    #[inline]
    pub fn nearest(&self) -> usize {
        if self.s > 0.5 {
            self.k1
        } else {
            self.k0
        }
    }

    /// The spherical interpolation of unit quaternions, `q(k)` giving sample `k`.
    #[inline]
    pub fn slerp(&self, q: impl Fn(usize) -> [f64; 4]) -> [f64; 4] {
        if self.s >= 1.0 {
            q(self.k1)
        } else {
            quat_slerp(q(self.k0), q(self.k1), self.s)
        }
    }
}

/// Samples a source series at non-decreasing grid times for linear interpolation,
/// without materialising the resampled column: one cursor serves every column sampled
/// at those times. A time earlier than the previous one restarts the search.
#[derive(Debug, Clone)]
pub struct LinearCursor<'a> {
    ts: &'a [f64],
    max_gap: f64,
    i: usize,
    last: f64,
}

impl<'a> LinearCursor<'a> {
    /// A cursor over source times `ts`; grid points in a gap wider than `max_gap` get `None`.
    pub fn new(ts: &'a [f64], max_gap: f64) -> Self {
        LinearCursor {
            ts,
            max_gap,
            i: 0,
            last: f64::NEG_INFINITY,
        }
    }

    /// Where `t` falls, or `None` outside the source span or in a gap.
    #[inline]
    pub fn at(&mut self, t: f64) -> Option<Interp> {
        let ts = self.ts;
        if t < self.last {
            self.i = 0;
        }
        self.last = t;
        if ts.len() == 1 {
            return (t == ts[0]).then_some(Interp {
                k0: 0,
                k1: 0,
                s: 1.0,
            });
        }
        if ts.len() < 2 || t < ts[0] || t > ts[ts.len() - 1] {
            return None;
        }
        while self.i + 2 < ts.len() && ts[self.i + 1] < t {
            self.i += 1;
        }
        let k = self.i;
        let (t0, t1) = (ts[k], ts[k + 1]);
        if t1 - t0 > self.max_gap {
            return None;
        }
        let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
        Some(Interp {
            k0: k,
            k1: k + 1,
            s,
        })
    }
}

/// Samples a source series at non-decreasing grid times for a zero-order hold: the last
/// sample at or before the time, if it is at most `max_age` old. A time earlier than
/// the previous one restarts the search.
#[derive(Debug, Clone)]
pub struct HoldCursor<'a> {
    ts: &'a [f64],
    max_age: f64,
    i: usize,
    last: f64,
}

impl<'a> HoldCursor<'a> {
    /// A cursor over source times `ts`.
    pub fn new(ts: &'a [f64], max_age: f64) -> Self {
        HoldCursor {
            ts,
            max_age,
            i: 0,
            last: f64::NEG_INFINITY,
        }
    }

    /// Index of the held sample at `t`, if any.
    #[inline]
    pub fn at(&mut self, t: f64) -> Option<usize> {
        let ts = self.ts;
        if t < self.last {
            self.i = 0;
        }
        self.last = t;
        if ts.is_empty() || t < ts[0] {
            return None;
        }
        while self.i + 1 < ts.len() && ts[self.i + 1] <= t {
            self.i += 1;
        }
        (t - ts[self.i] <= self.max_age).then_some(self.i)
    }
}

/// Linear interpolation, for continuous signals (rates, velocities, positions, wind).
pub fn linear(ts: &[f64], vs: &[f64], grid: &[f64], max_gap: f64) -> Vec<Option<f64>> {
    debug_assert_eq!(ts.len(), vs.len());
    let mut c = LinearCursor::new(ts, max_gap);
    grid.iter().map(|&t| c.at(t).map(|p| p.lerp(vs))).collect()
}

/// Zero-order hold, for piecewise-constant signals (commands, modes): the last source
/// sample at or before the grid time, if it is at most `max_age` old.
pub fn hold(ts: &[f64], vs: &[f64], grid: &[f64], max_age: f64) -> Vec<Option<f64>> {
    debug_assert_eq!(ts.len(), vs.len());
    let mut c = HoldCursor::new(ts, max_age);
    grid.iter().map(|&t| c.at(t).map(|i| vs[i])).collect()
}

/// Spherical linear interpolation of unit quaternions `[w, x, y, z]`.
pub fn slerp(ts: &[f64], qs: &[[f64; 4]], grid: &[f64], max_gap: f64) -> Vec<Option<[f64; 4]>> {
    debug_assert_eq!(ts.len(), qs.len());
    let mut c = LinearCursor::new(ts, max_gap);
    grid.iter()
        .map(|&t| c.at(t).map(|p| p.slerp(|k| qs[k])))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_includes_end() {
        let g = uniform_grid(1.0, 1.1, 0.02);
        assert_eq!(g.len(), 6);
        assert!((g[5] - 1.1).abs() < 1e-12);
        assert!(uniform_grid(1.0, 0.5, 0.02).is_empty());
    }

    #[test]
    fn linear_interpolates_and_respects_gaps() {
        let ts = [0.0, 1.0, 2.0, 5.0];
        let vs = [0.0, 10.0, 20.0, 50.0];
        let g = [-0.5, 0.5, 1.5, 3.0, 5.0, 6.0];
        let r = linear(&ts, &vs, &g, 1.5);
        assert_eq!(r, vec![None, Some(5.0), Some(15.0), None, None, None]);
        let r = linear(&ts, &vs, &g, 10.0);
        assert_eq!(r[3], Some(30.0));
        assert_eq!(r[4], Some(50.0));
    }

    #[test]
    fn interpolation_at_the_last_source_sample_returns_it_exactly() {
        // Regression: at t == ts[last] the value was v0 + 1.0 * (v1 - v0), which is not
        // always v1 (here -27.250999999999998 for -27.251).
        let ts = [0.0, 0.3];
        let vs = [7.311, -27.251];
        assert_eq!(linear(&ts, &vs, &[0.3], 1.0), vec![Some(vs[1])]);
        let q1 = crate::frames::quat_normalize([0.7, 0.1, -0.3, 0.2]).unwrap();
        let qs = [[1.0, 0.0, 0.0, 0.0], q1];
        assert_eq!(slerp(&ts, &qs, &[0.3], 1.0), vec![Some(q1)]);
    }

    #[test]
    fn hold_keeps_last_value_within_age() {
        let ts = [0.0, 1.0];
        let vs = [3.0, 4.0];
        let r = hold(&ts, &vs, &[-1.0, 0.0, 0.9, 1.0, 1.2, 3.0], 0.5);
        assert_eq!(r, vec![None, Some(3.0), None, Some(4.0), Some(4.0), None]);
    }

    #[test]
    fn cursors_restart_when_time_goes_back() {
        let ts = [0.0, 1.0, 2.0];
        let vs = [0.0, 10.0, 20.0];
        let mut c = LinearCursor::new(&ts, 5.0);
        assert_eq!(c.at(1.5).map(|p| p.lerp(&vs)), Some(15.0));
        assert_eq!(c.at(0.5).map(|p| p.lerp(&vs)), Some(5.0));
        let mut h = HoldCursor::new(&ts, 5.0);
        assert_eq!(h.at(2.0), Some(2));
        assert_eq!(h.at(0.2), Some(0));
    }

    #[test]
    fn single_sample_source_matches_only_its_own_time() {
        let r = linear(&[1.0], &[7.0], &[0.5, 1.0, 1.5], 1.0);
        assert_eq!(r, vec![None, Some(7.0), None]);
    }
}
