//! Estimator resets and invalid samples: PX4 counts each reset of the attitude
//! (`vehicle_attitude.quat_reset_counter`) and of the local position (the
//! `vehicle_local_position` reset counters), and flags local-position samples invalid.
//! Invalid samples are dropped; each sample of a series gets the number of resets
//! before it (its epoch), so that no row interpolates across a reset.

use ustar_episode::resample;

use super::rows::NotUsable;
use super::series::Series;
use crate::source::{TopicData, Values};

/// `vehicle_attitude` reset counter: the attitude jumps when it changes.
const ATT_RESET_COUNTERS: [&str; 1] = ["quat_reset_counter"];
/// `vehicle_local_position` validity flags: a sample with any of them 0 is dropped.
const LPOS_VALID_FLAGS: [&str; 4] = ["xy_valid", "z_valid", "v_xy_valid", "v_z_valid"];
/// `vehicle_local_position` reset counters: position, velocity or heading jump when one
/// changes.
const LPOS_RESET_COUNTERS: [&str; 5] = [
    "xy_reset_counter",
    "z_reset_counter",
    "vxy_reset_counter",
    "vz_reset_counter",
    "heading_reset_counter",
];

/// The columns of `names` that `td` has (old logs lack some), with their names.
fn present<'a>(td: &'a TopicData, names: &[&'static str]) -> Vec<(&'static str, Values<'a>)> {
    names
        .iter()
        .filter_map(|&n| td.column(n).map(|c| (n, c)))
        .collect()
}

/// The reset counters and validity flags the attitude and local-position topics have,
/// and the local position's flags and counters packed into one column.
pub(super) struct Counters<'a> {
    /// `vehicle_attitude` reset counters present.
    pub(super) att: Vec<(&'static str, Values<'a>)>,
    /// `vehicle_local_position` validity flags present.
    pub(super) lpos_valid: Vec<(&'static str, Values<'a>)>,
    /// `vehicle_local_position` reset counters present.
    pub(super) lpos: Vec<(&'static str, Values<'a>)>,
    /// [`counter_signature`] of the local position's flags and counters.
    pub(super) lpos_signature: Option<Vec<f64>>,
}

impl<'a> Counters<'a> {
    /// The counters and flags of `att` (`vehicle_attitude`) and `lp`
    /// (`vehicle_local_position`).
    pub(super) fn of(att: &'a TopicData, lp: &'a TopicData) -> Counters<'a> {
        let lpos_valid = present(lp, &LPOS_VALID_FLAGS);
        let lpos = present(lp, &LPOS_RESET_COUNTERS);
        let lpos_signature = counter_signature(lp.len(), &lpos_valid, &lpos);
        Counters {
            att: present(att, &ATT_RESET_COUNTERS),
            lpos_valid,
            lpos,
            lpos_signature,
        }
    }
}

/// Per sample of a series, how many estimator resets came before it; reset `e` of the
/// series is `resets[base + e - 1]`.
pub(super) struct Epochs {
    epoch: Vec<u32>,
    base: usize,
}

impl Epochs {
    /// `Err` when an interpolation would span a reset.
    #[inline]
    pub(super) fn check(&self, p: &resample::Interp) -> Result<(), NotUsable> {
        match (self.epoch.get(p.k0), self.epoch.get(p.k1)) {
            (Some(a), Some(b)) if a != b => Err(NotUsable::Reset(self.base + *b as usize - 1)),
            _ => Ok(()),
        }
    }
}

/// One column per sample standing for a topic's validity flags and reset counters:
/// NaN where a flag is not 1, else counter `k` in bits `8k..8k+8` (uint8 counters; five
/// fit exactly in an f64). `None` when the topic has none of them.
fn counter_signature(
    n: usize,
    flags: &[(&'static str, Values)],
    counters: &[(&'static str, Values)],
) -> Option<Vec<f64>> {
    if flags.is_empty() && counters.is_empty() {
        return None;
    }
    Some(
        (0..n)
            .map(|i| {
                if flags.iter().any(|(_, c)| c.get(i) != 1.0) {
                    return f64::NAN;
                }
                counters.iter().enumerate().fold(0.0, |acc, (k, (_, c))| {
                    let v = c.get(i);
                    // uint8 counters (the usual case) exactly, without the general rule's libm calls
                    let byte = if (0.0..256.0).contains(&v) {
                        v as u8 as f64
                    } else {
                        v.rem_euclid(256.0).floor()
                    };
                    acc + byte * (1u64 << (8 * k)) as f64
                })
            })
            .collect(),
    )
}

/// Counter `k` of a value packed by [`counter_signature`] (a lone counter column is its
/// own packing with `k` = 0).
fn unpack(v: f64, k: usize) -> f64 {
    (v / 256f64.powi(k as i32)).floor().rem_euclid(256.0)
}

/// Numbers the resets of `s`, whose column `first` holds its reset counters (packed by
/// [`counter_signature`], or one counter as is; named by `counters`), and appends the
/// time and a description of each to `resets`.
pub(super) fn reset_epochs(
    s: &Series,
    first: usize,
    counters: &[(&'static str, Values)],
    topic: &str,
    resets: &mut Vec<(f64, String)>,
) -> Epochs {
    let base = resets.len();
    let mut epoch = Vec::new();
    if let (Some(col), false) = (s.v.get(first), counters.is_empty()) {
        epoch.reserve_exact(s.t.len());
        let mut e = 0u32;
        for i in 0..s.t.len() {
            if i > 0 && col.get(i) != col.get(i - 1) {
                let changed: Vec<String> = (0..counters.len())
                    .map(|k| {
                        let (a, b) = (col.get(i - 1), col.get(i));
                        (counters[k].0, unpack(a, k), unpack(b, k))
                    })
                    .filter(|(_, a, b)| a != b)
                    .map(|(n, a, b)| format!("{n} {a} -> {b}"))
                    .collect();
                e += 1;
                resets.push((
                    s.t[i],
                    format!(
                        "estimator reset at {:.2} s ({topic} {})",
                        s.t[i],
                        changed.join(", ")
                    ),
                ));
            }
            epoch.push(e);
        }
    }
    Epochs { epoch, base }
}

/// The warning listing the estimator resets (the first five in time order), if any.
pub(super) fn resets_warning(resets: &[(f64, String)]) -> Option<String> {
    if resets.is_empty() {
        return None;
    }
    // in time order to the 0.01 s shown, ties in topic order (each topic's resets
    // were numbered on their own)
    let mut by_time: Vec<&(f64, String)> = resets.iter().collect();
    by_time.sort_by(|a, b| (a.0 * 100.0).round().total_cmp(&(b.0 * 100.0).round()));
    let shown: Vec<&str> = by_time.iter().take(5).map(|r| r.1.as_str()).collect();
    Some(format!(
        "{} estimator reset(s) in the log; no row interpolates across one, so an airborne segment splits at each: {}{}",
        resets.len(),
        shown.join("; "),
        if resets.len() > 5 { "; ..." } else { "" }
    ))
}
