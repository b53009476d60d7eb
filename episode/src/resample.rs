//! Put irregularly sampled signals onto one uniform clock.
//!
//! Each function takes source times `ts` (seconds, ascending; the caller sorts and drops
//! duplicates) and a target `grid` (ascending) and returns one `Option` per grid point:
//! `None` where the grid point lies outside the source span or the source has a gap
//! wider than `max_gap` around it. All run in O(len(ts) + len(grid)).

use crate::frames::quat_slerp;

/// Grid `t0, t0 + dt, ...` up to and including `t1` (within 1e-9 s). Empty if `t1 < t0`.
pub fn uniform_grid(t0: f64, t1: f64, dt: f64) -> Vec<f64> {
    if !(t1 >= t0) || !(dt > 0.0) {
        return Vec::new();
    }
    let n = ((t1 - t0) / dt + 1e-9).floor() as usize + 1;
    (0..n).map(|k| t0 + k as f64 * dt).collect()
}

/// Index `i` of the source interval `[ts[i], ts[i+1]]` holding `t`, advancing `i` forward.
fn bracket(ts: &[f64], t: f64, i: &mut usize) -> Option<usize> {
    if ts.len() < 2 || t < ts[0] || t > ts[ts.len() - 1] {
        return None;
    }
    while *i + 2 < ts.len() && ts[*i + 1] < t {
        *i += 1;
    }
    Some(*i)
}

/// Linear interpolation, for continuous signals (rates, velocities, positions, wind).
pub fn linear(ts: &[f64], vs: &[f64], grid: &[f64], max_gap: f64) -> Vec<Option<f64>> {
    debug_assert_eq!(ts.len(), vs.len());
    let mut i = 0;
    grid.iter()
        .map(|&t| {
            if ts.len() == 1 {
                return (t == ts[0]).then_some(vs[0]);
            }
            let k = bracket(ts, t, &mut i)?;
            let (t0, t1) = (ts[k], ts[k + 1]);
            if t1 - t0 > max_gap {
                return None;
            }
            let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
            // At the right end of an interval return the sample itself, so a grid point
            // on a source sample gets that exact value wherever the data end.
            Some(if s >= 1.0 { vs[k + 1] } else { vs[k] + s * (vs[k + 1] - vs[k]) })
        })
        .collect()
}

/// Zero-order hold, for piecewise-constant signals (commands, modes): the last source
/// sample at or before the grid time, if it is at most `max_age` old.
pub fn hold(ts: &[f64], vs: &[f64], grid: &[f64], max_age: f64) -> Vec<Option<f64>> {
    debug_assert_eq!(ts.len(), vs.len());
    let mut i = 0usize;
    grid.iter()
        .map(|&t| {
            if ts.is_empty() || t < ts[0] {
                return None;
            }
            while i + 1 < ts.len() && ts[i + 1] <= t {
                i += 1;
            }
            (t - ts[i] <= max_age).then_some(vs[i])
        })
        .collect()
}

/// Spherical linear interpolation of unit quaternions `[w, x, y, z]`.
pub fn slerp(ts: &[f64], qs: &[[f64; 4]], grid: &[f64], max_gap: f64) -> Vec<Option<[f64; 4]>> {
    debug_assert_eq!(ts.len(), qs.len());
    let mut i = 0;
    grid.iter()
        .map(|&t| {
            if ts.len() == 1 {
                return (t == ts[0]).then_some(qs[0]);
            }
            let k = bracket(ts, t, &mut i)?;
            let (t0, t1) = (ts[k], ts[k + 1]);
            if t1 - t0 > max_gap {
                return None;
            }
            let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
            Some(if s >= 1.0 { qs[k + 1] } else { quat_slerp(qs[k], qs[k + 1], s) })
        })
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
}
