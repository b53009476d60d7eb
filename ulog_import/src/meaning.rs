//! The PX4-meaning layer: topic tables from [`crate::source`] become 50 Hz episodes of
//! the shared format (`docs/data-format.md`).
//!
//! - State: `vehicle_attitude.q` (slerp) to phi, theta, psi; `vehicle_angular_velocity.xyz`
//!   (linear) to p, q, r; `vehicle_local_position` x, y, z, vx, vy, vz (linear) to pn, pe,
//!   pd and, rotated with the attitude, body u, v, w (ground-relative).
//! - Controls (hold): `actuator_servos` unmixed with the effectiveness matrix of the
//!   log's `CA_SV_CS*` parameters or an airframe file, throttle from `actuator_motors`;
//!   or `actuator_controls_0` (`_1` on a VTOL) in older logs. PX4 commands are torque
//!   demands in FRD (positive pitch = nose up, positive yaw = nose right); the episode
//!   uses the JSBSim c172x convention, so `ctrl_elevator = -pitch`,
//!   `ctrl_aileron = +roll`, `ctrl_rudder = -yaw`.
//! - Wind (linear): `airspeed_wind` (instance chosen by its `source` field), `wind`,
//!   `wind_estimate`; `wind_d` = 0.
//! - Segments: rows where the vehicle is armed, not landed (`vehicle_land_detected`) and
//!   in fixed-wing mode (`vehicle_status`), and every signal is present without a gap
//!   longer than the threshold. Each run becomes one episode. Local-position samples
//!   flagged invalid (`xy_valid`, `z_valid`, `v_xy_valid`, `v_z_valid`) are dropped, and no
//!   row interpolates across an estimator reset (`vehicle_attitude.quat_reset_counter`,
//!   the `vehicle_local_position` reset counters), so a flight splits at each reset.
//!
//! `t` is the log clock (`timestamp` µs / 1e6) on multiples of 0.02 s.

use std::collections::BTreeMap;
use std::path::Path;

use ustar_episode::frames::{ned_to_body, quat_normalize, quat_to_euler};
use ustar_episode::resample::{self, HoldCursor, LinearCursor};
use ustar_episode::{Episode, DT};

use crate::airframe::{Airframe, MAX_MOTORS, MAX_SERVOS};
use crate::source::{Column, Log, LogFormat, TopicData, TopicRequest, Values};
use crate::{
    Completeness, ControlMappingSummary, ImportError, ImportOptions, ImportSummary, Imported,
    SegmentSummary, ServoSummary, TopicSummary, WindSource, WindSummary,
};

/// `actuator_motors.control[i]`, i < [`MAX_MOTORS`]; the first [`MAX_SERVOS`] name the
/// `actuator_servos` slots too.
const MOTOR_FIELDS: [&str; MAX_MOTORS] = [
    "control[0]",
    "control[1]",
    "control[2]",
    "control[3]",
    "control[4]",
    "control[5]",
    "control[6]",
    "control[7]",
    "control[8]",
    "control[9]",
    "control[10]",
    "control[11]",
];
/// `actuator_servos.control[i]`, i < [`MAX_SERVOS`].
const SERVO_FIELDS: &[&str] = MOTOR_FIELDS.split_at(MAX_SERVOS).0;
const WIND_FIELDS: [&str; 3] = ["windspeed_north", "windspeed_east", "source"];

/// Every topic and field the meaning layer reads.
pub const NEEDED_TOPICS: [TopicRequest; 12] = [
    TopicRequest {
        topic: "vehicle_attitude",
        fields: &["q[0]", "q[1]", "q[2]", "q[3]", "quat_reset_counter"],
    },
    TopicRequest {
        topic: "vehicle_angular_velocity",
        fields: &["xyz[0]", "xyz[1]", "xyz[2]"],
    },
    TopicRequest {
        topic: "vehicle_local_position",
        fields: &[
            "x",
            "y",
            "z",
            "vx",
            "vy",
            "vz",
            "xy_valid",
            "z_valid",
            "v_xy_valid",
            "v_z_valid",
            "xy_reset_counter",
            "z_reset_counter",
            "vxy_reset_counter",
            "vz_reset_counter",
            "heading_reset_counter",
        ],
    },
    TopicRequest {
        topic: "vehicle_status",
        fields: &[
            "vehicle_type",
            "is_vtol",
            "in_transition_mode",
            "is_rotary_wing",
            "arming_state",
            "nav_state",
        ],
    },
    TopicRequest {
        topic: "vehicle_land_detected",
        fields: &["landed"],
    },
    TopicRequest {
        topic: "actuator_servos",
        fields: SERVO_FIELDS,
    },
    TopicRequest {
        topic: "actuator_motors",
        fields: &MOTOR_FIELDS,
    },
    TopicRequest {
        topic: "actuator_controls_0",
        fields: &["control[0]", "control[1]", "control[2]", "control[3]"],
    },
    TopicRequest {
        topic: "actuator_controls_1",
        fields: &["control[0]", "control[1]", "control[2]", "control[3]"],
    },
    TopicRequest {
        topic: "airspeed_wind",
        fields: &WIND_FIELDS,
    },
    TopicRequest {
        topic: "wind",
        fields: &WIND_FIELDS,
    },
    TopicRequest {
        topic: "wind_estimate",
        fields: &WIND_FIELDS,
    },
];

/// The `actuator_servos` and `actuator_motors` fields the control mapping will read,
/// given the log's initial parameters and the airframe override: the servo slots with a
/// torque share and the throttle motors. Empty (decode everything) when the mapping
/// cannot be made from these, so that [`build`] reports the same error as without it.
pub(crate) fn used_fields(
    path: &Path,
    params: &BTreeMap<String, f64>,
    over: Option<&Airframe>,
) -> Vec<(&'static str, Vec<&'static str>)> {
    let from_log;
    let af = match over {
        Some(a) => a,
        None => {
            let log = Log {
                path: path.to_path_buf(),
                format: LogFormat::Ulog,
                bytes: 0,
                params: params.clone(),
                param_changes: Vec::new(),
                info: BTreeMap::new(),
                topics: Vec::new(),
                all_topics: Vec::new(),
                dropouts: 0,
                dropout_ms: 0,
                completeness: Completeness::Complete,
                warnings: Vec::new(),
            };
            match Airframe::from_params(&log) {
                Ok(Some(a)) => {
                    from_log = a;
                    &from_log
                }
                _ => return Vec::new(),
            }
        }
    };
    let w = af.torque_rows();
    let servos = (0..MAX_SERVOS)
        .filter(|&s| w.iter().any(|r| r[s] != 0.0))
        .map(|s| SERVO_FIELDS[s])
        .collect();
    let motors = af
        .throttle_motors
        .iter()
        .filter(|&&m| m < MAX_MOTORS)
        .map(|&m| MOTOR_FIELDS[m])
        .collect();
    vec![("actuator_servos", servos), ("actuator_motors", motors)]
}

/// The sign conventions, as written into the summary.
pub const CONVENTION: &str =
    "PX4 torque commands (FRD: +roll = right wing down, +pitch = nose up, +yaw = nose right) \
to JSBSim c172x: ctrl_elevator = -pitch (+ = nose down), ctrl_aileron = +roll (+ = roll right), \
ctrl_rudder = -yaw (+ = nose left), each clamped to [-1, 1]; ctrl_throttle in [0, 1]";

/// A signal sorted by time with duplicates removed: times in seconds, values per column.
/// Columns are borrowed from the decoded topic when no row had to be dropped or moved.
#[derive(Debug, Clone, Default)]
struct Series<'a> {
    t: Vec<f64>,
    v: Vec<Col<'a>>,
}

/// One column of a [`Series`]: a range of a decoded column, or values of its own
/// (stored as the decoded column was).
#[derive(Debug, Clone)]
enum Col<'a> {
    Borrowed(Values<'a>),
    Owned(Column),
}

impl Col<'_> {
    #[inline]
    fn values(&self) -> Values<'_> {
        match self {
            Col::Borrowed(v) => *v,
            Col::Owned(c) => c.values(),
        }
    }
    /// Value `i`.
    #[inline]
    fn get(&self, i: usize) -> f64 {
        self.values().get(i)
    }
}

impl<'a> Series<'a> {
    /// Sorts `td` by timestamp (stable; a repeated timestamp keeps the last sample) and
    /// keeps the rows where `keep` holds for the selected columns.
    fn from_topic(
        td: &TopicData,
        cols: &[Values<'a>],
        keep: impl Fn(&[f64]) -> bool,
    ) -> Series<'a> {
        let n = td.len();
        let ts = &td.timestamp;
        let mut row = vec![0.0; cols.len()];
        let mut keep_row = |i: usize| {
            for (k, c) in cols.iter().enumerate() {
                row[k] = c.get(i);
            }
            keep(&row)
        };
        // Strictly increasing (the usual case): no sort and no duplicates to drop. When
        // the kept rows are one contiguous run (often: all, or all after the estimator
        // has converged), the columns are borrowed.
        let sorted = ts.windows(2).all(|w| w[0] < w[1]);
        if sorted && cols.iter().all(|c| c.len() == n) {
            let a = (0..n).find(|&i| keep_row(i)).unwrap_or(n);
            let b = (a..n).find(|&i| !keep_row(i)).unwrap_or(n);
            if (b..n).all(|i| !keep_row(i)) {
                return Series {
                    t: ts[a..b].iter().map(|&x| x as f64 / 1e6).collect(),
                    v: cols.iter().map(|c| Col::Borrowed(c.slice(a..b))).collect(),
                };
            }
        }
        let idx: Vec<usize> = if sorted {
            Vec::new()
        } else {
            let mut idx: Vec<usize> = (0..n).collect();
            idx.sort_by_key(|&i| ts[i]);
            idx
        };
        let at = |j: usize| if sorted { j } else { idx[j] };
        let mut t = Vec::with_capacity(n);
        let mut v: Vec<Column> = cols
            .iter()
            .map(|c| match c {
                Values::F32(_) => Column::F32(Vec::with_capacity(n)),
                Values::F64(_) => Column::F64(Vec::with_capacity(n)),
            })
            .collect();
        for j in 0..n {
            let i = at(j);
            if !sorted && j + 1 < n && ts[idx[j + 1]] == ts[i] {
                continue;
            }
            if !keep_row(i) {
                continue;
            }
            t.push(ts[i] as f64 / 1e6);
            for (k, c) in cols.iter().enumerate() {
                // an f32 value back into an f32 column: exact
                v[k].push(c.get(i));
            }
        }
        Series {
            t,
            v: v.into_iter().map(Col::Owned).collect(),
        }
    }

    /// The same series owning its columns.
    fn into_owned(self) -> Series<'static> {
        Series {
            t: self.t,
            v: self
                .v
                .into_iter()
                .map(|c| {
                    Col::Owned(match c {
                        Col::Owned(c) => c,
                        Col::Borrowed(v) => v.to_column(),
                    })
                })
                .collect(),
        }
    }
}

/// `(a(), b())`, with `b` on a second thread when `parallel`.
fn join2<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if !parallel {
        return (a(), b());
    }
    std::thread::scope(|sc| {
        let h = sc.spawn(b);
        let ra = a();
        (
            ra,
            h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)),
        )
    })
}

fn all_finite(r: &[f64]) -> bool {
    r.iter().all(|x| x.is_finite())
}

/// Intervals `[a, b]` (a < b) over which consecutive samples are at most `gap` apart.
fn coverage(t: &[f64], gap: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < t.len() {
        let a = t[i];
        while i + 1 < t.len() && t[i + 1] - t[i] <= gap {
            i += 1;
        }
        if t[i] > a {
            out.push((a, t[i]));
        }
        i += 1;
    }
    out
}

fn intersect(a: &[(f64, f64)], b: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let (mut i, mut j, mut out) = (0, 0, Vec::new());
    while i < a.len() && j < b.len() {
        let lo = a[i].0.max(b[j].0);
        let hi = a[i].1.min(b[j].1);
        if hi > lo {
            out.push((lo, hi));
        }
        if a[i].1 < b[j].1 {
            i += 1;
        } else {
            j += 1;
        }
    }
    out
}

/// The values of one usable 50 Hz row.
struct Row {
    state: [f64; 12],
    controls: [f64; 4],
    wind: [f64; 3],
}

/// Why a grid row is not usable.
#[derive(Debug, Clone, Copy)]
enum NotUsable {
    Disarmed,
    Landed,
    NoLandedState,
    NotFixedWing,
    /// A gap in the named signal.
    Gap(&'static str),
    /// The row would interpolate across estimator reset number `k` (its time and
    /// description are `resets[k]` in [`build`]).
    Reset(usize),
}

impl std::fmt::Display for NotUsable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NotUsable::Disarmed => f.write_str("disarmed"),
            NotUsable::Landed => f.write_str("landed (vehicle_land_detected.landed)"),
            NotUsable::NoLandedState => f.write_str("no landed state yet"),
            NotUsable::NotFixedWing => f.write_str("not in fixed-wing mode (vehicle_status)"),
            NotUsable::Gap(what) => write!(f, "gap in {what}"),
            NotUsable::Reset(k) => write!(f, "estimator reset {k}"),
        }
    }
}

/// Every signal a row needs, each with a cursor that samples it at increasing grid
/// times: nothing is resampled into whole-grid columns.
struct Signals<'s, 'a> {
    att: LinearCursor<'s>,
    rates: LinearCursor<'s>,
    lpos: LinearCursor<'s>,
    surf: HoldCursor<'s>,
    thr: HoldCursor<'s>,
    wind: Option<(LinearCursor<'s>, &'s Series<'a>)>,
    land: Option<(HoldCursor<'s>, &'s Series<'a>)>,
    armed: Option<(HoldCursor<'s>, &'s Series<'a>)>,
    fw: Option<(HoldCursor<'s>, &'s Series<'static>)>,
    q_series: &'s Series<'a>,
    rates_series: &'s Series<'a>,
    lpos_series: &'s Series<'a>,
    att_epoch: &'s Epochs,
    lpos_epoch: &'s Epochs,
    ctl: &'s Controls<'a>,
}

/// Where one usable grid time falls in each signal: enough to compute its [`Row`].
struct Sample {
    att: resample::Interp,
    rate: resample::Interp,
    pos: resample::Interp,
    surf: usize,
    thr: usize,
    wind: Option<resample::Interp>,
}

impl Signals<'_, '_> {
    /// Whether grid time `t` (non-decreasing from call to call) is usable, and where it
    /// falls in each signal; or why it is not usable.
    fn sample(&mut self, t: f64) -> Result<Sample, NotUsable> {
        let held = |c: &mut Option<(HoldCursor, &Series)>| {
            c.as_mut().map(|(cur, s)| cur.at(t).map(|i| s.v[0].get(i)))
        };
        if let Some(a) = held(&mut self.armed) {
            if a != Some(2.0) {
                return Err(NotUsable::Disarmed);
            }
        }
        if let Some(l) = held(&mut self.land) {
            match l {
                Some(0.0) => {}
                Some(_) => return Err(NotUsable::Landed),
                None => return Err(NotUsable::NoLandedState),
            }
        }
        if let Some(f) = held(&mut self.fw) {
            if f != Some(1.0) {
                return Err(NotUsable::NotFixedWing);
            }
        }
        let att = self.att.at(t).ok_or(NotUsable::Gap("vehicle_attitude"))?;
        self.att_epoch.check(&att)?;
        let rate = self
            .rates
            .at(t)
            .ok_or(NotUsable::Gap("vehicle_angular_velocity"))?;
        let pos = self
            .lpos
            .at(t)
            .ok_or(NotUsable::Gap("vehicle_local_position"))?;
        self.lpos_epoch.check(&pos)?;
        let surf = self.surf.at(t).ok_or(NotUsable::Gap("control surfaces"))?;
        let thr = self.thr.at(t).ok_or(NotUsable::Gap("throttle"))?;
        let wind = match &mut self.wind {
            Some((cur, _)) => Some(cur.at(t).ok_or(NotUsable::Gap("wind"))?),
            None => None,
        };
        Ok(Sample {
            att,
            rate,
            pos,
            surf,
            thr,
            wind,
        })
    }

    /// The row of a usable sample.
    fn values(&self, s: &Sample) -> Row {
        let wind = match (&s.wind, &self.wind) {
            (Some(p), Some((_, w))) => [
                p.lerp_by(|k| w.v[0].get(k)),
                p.lerp_by(|k| w.v[1].get(k)),
                0.0,
            ],
            _ => [0.0; 3],
        };
        let qv = &self.q_series.v;
        let q = s.att.slerp(|k| {
            let q = [qv[0].get(k), qv[1].get(k), qv[2].get(k), qv[3].get(k)];
            quat_normalize(q).unwrap_or(q)
        });
        let e = quat_to_euler(q);
        let p = |k: usize| s.pos.lerp_by(|i| self.lpos_series.v[k].get(i));
        let r = |k: usize| s.rate.lerp_by(|i| self.rates_series.v[k].get(i));
        let vb = ned_to_body([p(3), p(4), p(5)], e);
        let [de, da, dr] = self.ctl.surfaces(s.surf);
        Row {
            state: [
                vb[0],
                vb[1],
                vb[2],
                r(0),
                r(1),
                r(2),
                e[0],
                e[1],
                e[2],
                p(0),
                p(1),
                p(2),
            ],
            controls: [de, da, dr, self.ctl.throttle(s.thr)],
            wind,
        }
    }
}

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

/// Per sample of a series, how many estimator resets came before it; reset `e` of the
/// series is `resets[base + e - 1]`.
struct Epochs {
    epoch: Vec<u32>,
    base: usize,
}

impl Epochs {
    /// `Err` when an interpolation would span a reset.
    #[inline]
    fn check(&self, p: &resample::Interp) -> Result<(), NotUsable> {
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
fn reset_epochs(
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

/// Fewest rows per thread when the rows of the episodes are computed on several.
const MIN_ROWS_PER_THREAD: usize = 4096;

/// A run of usable consecutive grid rows and what ended it.
struct Run {
    /// Grid index of the first row.
    start: usize,
    /// Number of rows.
    len: usize,
    reason: String,
}

/// The rows `start..start + state.len()` of the grid that one thread computes into a
/// slice of an episode's columns.
struct Fill<'e> {
    start: usize,
    state: &'e mut [[f64; 12]],
    controls: &'e mut [[f64; 4]],
    wind: &'e mut [[f64; 3]],
}

/// Cuts the rows of `episodes` (episode `k` starting at grid row `starts[k]`) into
/// `parts` runs of about equal length, as slices to fill.
fn fills<'e>(episodes: &'e mut [Episode], starts: &[usize], parts: usize) -> Vec<Vec<Fill<'e>>> {
    let total: usize = episodes.iter().map(|e| e.len()).sum();
    let parts = parts.clamp(1, total.max(1));
    let cut = |p: usize| p * total / parts;
    let mut out: Vec<Vec<Fill>> = (0..parts).map(|_| Vec::new()).collect();
    let (mut done, mut part) = (0, 0);
    for (ep, &start) in episodes.iter_mut().zip(starts) {
        let (mut state, mut controls, mut wind) =
            (&mut ep.state[..], &mut ep.controls[..], &mut ep.wind[..]);
        let mut at = start;
        while !state.is_empty() {
            while done >= cut(part + 1) {
                part += 1;
            }
            let take = state.len().min(cut(part + 1) - done);
            let (s0, s1) = state.split_at_mut(take);
            let (c0, c1) = controls.split_at_mut(take);
            let (w0, w1) = wind.split_at_mut(take);
            out[part].push(Fill {
                start: at,
                state: s0,
                controls: c0,
                wind: w0,
            });
            (state, controls, wind) = (s1, c1, w1);
            at += take;
            done += take;
        }
    }
    out
}

/// A signal the rows need, with its coverage, for naming what ended a segment.
struct Need {
    name: String,
    cover: Vec<(f64, f64)>,
}

fn missing_field(log: &Log, topic: &str, field: &str) -> ImportError {
    ImportError::MissingField {
        path: log.path.clone(),
        topic: topic.into(),
        field: field.into(),
    }
}

fn columns<'a>(
    log: &Log,
    td: &'a TopicData,
    names: &[&str],
) -> Result<Vec<Values<'a>>, ImportError> {
    names
        .iter()
        .map(|n| td.column(n).ok_or_else(|| missing_field(log, &td.topic, n)))
        .collect()
}

fn truncation_note(log: &Log) -> String {
    match &log.completeness {
        Completeness::Complete => String::new(),
        Completeness::Truncated {
            at_byte,
            file_bytes,
            reason,
        } => {
            format!(" (the file is truncated at byte {at_byte} of {file_bytes}: {reason})")
        }
    }
}

fn mav_type_name(v: i64) -> &'static str {
    match v {
        1 => "fixed wing",
        2 => "quadrotor",
        3 => "coaxial",
        4 => "helicopter",
        13 => "hexarotor",
        14 => "octorotor",
        15 => "tricopter",
        19 => "VTOL tailsitter duo-rotor",
        20 => "VTOL tailsitter quad-rotor",
        21 => "VTOL tiltrotor",
        22 => "VTOL standard",
        23 => "VTOL tailsitter",
        10 => "ground rover",
        _ => "other",
    }
}

fn is_vtol_mav(v: i64) -> bool {
    (19..=25).contains(&v)
}

/// Fixed-wing mode per `vehicle_status` sample (1 = fixed-wing flight mode).
struct VehicleMode {
    series: Option<Series<'static>>,
    description: String,
    is_vtol: bool,
}

fn classify(log: &Log, warnings: &mut Vec<String>) -> Result<VehicleMode, ImportError> {
    let mav = log.param("MAV_TYPE").map(|v| v as i64);
    let mut evidence = Vec::new();
    if let Some(m) = mav {
        evidence.push(format!("MAV_TYPE {m} ({})", mav_type_name(m)));
    }
    if let Some(a) = log.param("CA_AIRFRAME") {
        let name = match a as i64 {
            0 => "multirotor",
            1 => "fixed wing",
            2 => "standard VTOL",
            3 => "tiltrotor VTOL",
            4 => "tailsitter VTOL",
            _ => "other",
        };
        evidence.push(format!("CA_AIRFRAME {} ({name})", a as i64));
    }
    if let Some(v) = log
        .param("VT_TYPE")
        .filter(|_| mav.is_some_and(is_vtol_mav))
    {
        evidence.push(format!("VT_TYPE {}", v as i64));
    }
    let status = log.first("vehicle_status");
    let mut is_vtol = mav.is_some_and(is_vtol_mav);
    if let Some(st) = status {
        let vt = st.column("vehicle_type");
        let rw = st.column("is_rotary_wing");
        let tr = st.column("in_transition_mode");
        if let Some(v) = st.column("is_vtol") {
            is_vtol |= v.contains(1.0);
        }
        if vt.is_some() || rw.is_some() {
            let fw: Vec<f32> = (0..st.len())
                .map(|i| {
                    let fixed = match (vt, rw) {
                        (Some(vt), _) => vt.get(i) == 2.0,
                        (None, Some(rw)) => rw.get(i) == 0.0,
                        _ => false,
                    };
                    let transition = tr.is_some_and(|c| c.get(i) == 1.0);
                    (fixed && !transition) as u8 as f32
                })
                .collect();
            let td = TopicData {
                topic: "vehicle_status".into(),
                instance: st.instance,
                timestamp: st.timestamp.clone(),
                fields: vec!["fw".into()],
                columns: vec![Column::F32(fw)],
            };
            let series = Series::from_topic(&td, &[td.columns[0].values()], |_| true).into_owned();
            let n_fw = series.v[0].values().iter().filter(|&x| x == 1.0).count();
            let field = if vt.is_some() {
                "vehicle_type"
            } else {
                "is_rotary_wing"
            };
            if n_fw == 0 {
                let seen: std::collections::BTreeSet<i64> = vt
                    .or(rw)
                    .iter()
                    .flat_map(|c| c.iter())
                    .map(|x| x as i64)
                    .collect();
                let what = if is_vtol {
                    "a VTOL that never flew in fixed-wing mode"
                } else {
                    "a rotary-wing (multicopter) vehicle"
                };
                evidence.insert(
                    0,
                    format!(
                        "vehicle_status.{field} is {seen:?} in all {} samples (2 = fixed wing)",
                        st.len()
                    ),
                );
                if vt.is_none() {
                    evidence[0] = format!(
                        "vehicle_status.is_rotary_wing is {seen:?} in all {} samples",
                        st.len()
                    );
                }
                return Err(ImportError::NotFixedWing {
                    path: log.path.clone(),
                    reason: format!(
                        "{what}: {}; only airborne fixed-wing flight is imported",
                        evidence.join(", ")
                    ),
                });
            }
            let kind = if is_vtol {
                "VTOL (fixed-wing mode rows only)"
            } else {
                "fixed-wing"
            };
            evidence.insert(
                0,
                format!(
                    "vehicle_status.{field} fixed-wing in {n_fw} of {} samples",
                    series.t.len()
                ),
            );
            return Ok(VehicleMode {
                series: Some(series),
                description: format!("{kind}: {}", evidence.join(", ")),
                is_vtol,
            });
        }
    }
    match mav {
        Some(1) => {
            warnings.push("no usable vehicle_status: MAV_TYPE 1 (fixed wing) taken as fixed-wing throughout".into());
            Ok(VehicleMode { series: None, description: format!("fixed-wing: {}", evidence.join(", ")), is_vtol: false })
        }
        Some(m) => Err(ImportError::NotFixedWing {
            path: log.path.clone(),
            reason: format!(
                "no usable vehicle_status and MAV_TYPE {m} ({}) is not a fixed-wing; only airborne fixed-wing flight is imported",
                mav_type_name(m)
            ),
        }),
        None => Err(ImportError::MissingTopics {
            path: log.path.clone(),
            topics: vec!["vehicle_status".into()],
            why: format!(
                "no vehicle_status and no MAV_TYPE parameter: cannot tell whether this is a fixed-wing{}",
                truncation_note(log)
            ),
        }),
    }
}

fn topic_summaries(log: &Log, gap: f64) -> Vec<TopicSummary> {
    log.topics
        .iter()
        .map(|td| {
            let non_monotonic = td.timestamp.windows(2).filter(|w| w[1] <= w[0]).count();
            // Sorted timestamps: borrowed when already in order (the usual case).
            let sorted_copy;
            let ts: &[u64] = if non_monotonic == 0 {
                &td.timestamp
            } else {
                let mut v = td.timestamp.clone();
                v.sort_unstable();
                sorted_copy = v;
                &sorted_copy
            };
            let sec = |x: u64| x as f64 / 1e6;
            let (first, last) = (
                ts.first().map_or(0.0, |&x| sec(x)),
                ts.last().map_or(0.0, |&x| sec(x)),
            );
            let (mut gaps, mut max_gap) = (0usize, 0.0f64);
            for w in ts.windows(2) {
                let d = sec(w[1]) - sec(w[0]);
                gaps += (d > gap) as usize;
                max_gap = max_gap.max(d);
            }
            let span = last - first;
            TopicSummary {
                topic: td.topic.clone(),
                instance: td.instance,
                messages: td.len(),
                t_first: first,
                t_last: last,
                rate_hz: if span > 0.0 {
                    (ts.len() - 1) as f64 / span
                } else {
                    0.0
                },
                gaps,
                max_gap_s: max_gap,
                non_monotonic,
            }
        })
        .collect()
}

/// Mode of an integer-valued column (most frequent value).
fn mode(c: Values) -> Option<i64> {
    let mut counts: BTreeMap<i64, usize> = BTreeMap::new();
    for x in c.iter().filter(|x| x.is_finite()) {
        *counts.entry(x as i64).or_default() += 1;
    }
    counts
        .into_iter()
        .max_by_key(|&(v, n)| (n, -v))
        .map(|(v, _)| v)
}

fn choose_wind<'a>(
    log: &'a Log,
    want: WindSource,
    warnings: &mut Vec<String>,
) -> (Option<&'a TopicData>, WindSummary) {
    let aw: Vec<(&TopicData, Option<i64>)> = log
        .instances("airspeed_wind")
        .into_iter()
        .filter(|t| {
            !t.is_empty()
                && t.column("windspeed_north").is_some()
                && t.column("windspeed_east").is_some()
        })
        .map(|t| (t, t.column("source").and_then(mode)))
        .collect();
    let avail = |topic: &str| {
        log.instances(topic).into_iter().find(|t| {
            !t.is_empty()
                && t.column("windspeed_north").is_some()
                && t.column("windspeed_east").is_some()
        })
    };
    let listing = if aw.is_empty() {
        "no airspeed_wind".to_string()
    } else {
        aw.iter()
            .map(|(t, s)| {
                format!(
                    "airspeed_wind {} source {}",
                    t.instance,
                    s.map_or("?".into(), |v| v.to_string())
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    let sensor = aw
        .iter()
        .find(|(_, s)| s.is_some_and(|v| v >= 1))
        .map(|x| x.0);
    let sideslip = aw.iter().find(|(_, s)| *s == Some(0)).map(|x| x.0);
    let ekf = avail("wind").or_else(|| avail("wind_estimate"));
    let pick_auto = || -> Option<(&TopicData, &'static str)> {
        sensor
            .map(|t| (t, "airspeed_wind from the airspeed sensor (source >= 1)"))
            .or(sideslip.map(|t| (t, "airspeed_wind from sideslip fusion only (source 0)")))
            .or(aw
                .first()
                .map(|x| (x.0, "airspeed_wind (source field absent)")))
            .or(ekf.map(|t| (t, "EKF wind estimate")))
    };
    let (picked, why): (Option<(&TopicData, &str)>, String) = match want {
        WindSource::Zero => {
            return (
                None,
                WindSummary {
                    topic: "none".into(),
                    instance: None,
                    source_field: None,
                    reason: "zero wind requested".into(),
                },
            )
        }
        WindSource::Auto => (
            pick_auto(),
            "auto: airspeed sensor, then sideslip-only, then EKF".into(),
        ),
        WindSource::AirspeedSensor | WindSource::SideslipOnly | WindSource::Ekf => {
            let (got, label) = match want {
                WindSource::AirspeedSensor => (
                    sensor.map(|t| (t, "airspeed_wind from the airspeed sensor (source >= 1)")),
                    "airspeed-sensor",
                ),
                WindSource::SideslipOnly => (
                    sideslip.map(|t| (t, "airspeed_wind from sideslip fusion only (source 0)")),
                    "sideslip",
                ),
                _ => (ekf.map(|t| (t, "EKF wind estimate")), "ekf"),
            };
            match got {
                Some(g) => (Some(g), format!("{label} requested")),
                None => {
                    let alt = pick_auto();
                    warnings.push(format!(
                        "wind source {label} requested but not in the log ({listing}); using {}",
                        alt.map_or("zero wind".to_string(), |a| a.1.to_string())
                    ));
                    (
                        alt,
                        format!("{label} requested but absent; fell back to auto"),
                    )
                }
            }
        }
    };
    match picked {
        Some((t, what)) => {
            let src = if t.topic == "airspeed_wind" {
                t.column("source").and_then(mode)
            } else {
                None
            };
            let src = src.and_then(|v| u8::try_from(v).ok());
            (
                Some(t),
                WindSummary {
                    topic: t.topic.clone(),
                    instance: Some(t.instance),
                    source_field: src,
                    reason: format!(
                        "{why}: used {what}, instance {} (available: {listing})",
                        t.instance
                    ),
                },
            )
        }
        None => {
            warnings.push(
                "no wind topic (airspeed_wind, wind, wind_estimate) in the log: wind set to 0"
                    .into(),
            );
            (
                None,
                WindSummary {
                    topic: "none".into(),
                    instance: None,
                    source_field: None,
                    reason: format!("{why}: no wind topic; zero wind"),
                },
            )
        }
    }
}

/// The control topics at their own sample times, with the map from one raw sample to
/// the episode convention (applied only at the samples the grid holds).
struct Controls<'a> {
    /// Raw samples of the surface commands (servo slots or actuator_controls).
    surf: Series<'a>,
    /// Raw samples of the throttle (motor slots, or the same topic as `surf`).
    thr: Series<'a>,
    mix: Mix,
    surf_topic: String,
    thr_topic: String,
    summary: ControlMappingSummary,
}

/// How raw control samples become `[elevator, aileron, rudder]` and throttle.
enum Mix {
    /// `ctrl_k = clamp(sum_j unmix[k][used[j]] (servo_j - trim_j), -1, 1)` over the used
    /// servo columns; throttle = clamp(mean of the motor columns, 0, 1).
    Servo {
        used: Vec<usize>,
        trims: Vec<f64>,
        unmix: Vec<Vec<f64>>,
    },
    /// actuator_controls: elevator = -control[1], aileron = control[0],
    /// rudder = -control[2], throttle = control[3].
    Legacy,
}

impl Controls<'_> {
    /// Elevator, aileron, rudder from surface sample `i`.
    fn surfaces(&self, i: usize) -> [f64; 3] {
        let v = &self.surf.v;
        match &self.mix {
            Mix::Servo { used, trims, unmix } => {
                let mut out = [0.0; 3];
                for (k, row) in unmix.iter().enumerate() {
                    let mut acc = 0.0;
                    for (j, &s) in used.iter().enumerate() {
                        acc += row[s] * (v[j].get(i) - trims[j]);
                    }
                    out[k] = acc.clamp(-1.0, 1.0);
                }
                out
            }
            Mix::Legacy => [
                (-v[1].get(i)).clamp(-1.0, 1.0),
                v[0].get(i).clamp(-1.0, 1.0),
                (-v[2].get(i)).clamp(-1.0, 1.0),
            ],
        }
    }

    /// Throttle from throttle sample `i`.
    fn throttle(&self, i: usize) -> f64 {
        let v = &self.thr.v;
        match &self.mix {
            Mix::Servo { .. } => {
                (v.iter().map(|c| c.get(i)).sum::<f64>() / v.len() as f64).clamp(0.0, 1.0)
            }
            Mix::Legacy => v[3].get(i).clamp(0.0, 1.0),
        }
    }
}

fn controls<'a>(
    log: &'a Log,
    over: Option<&Airframe>,
    vehicle: &VehicleMode,
    warnings: &mut Vec<String>,
) -> Result<Controls<'a>, ImportError> {
    if let Some(servos) = log.first("actuator_servos") {
        let af = match over {
            Some(a) => a.clone(),
            None => Airframe::from_params(log)?.ok_or_else(|| ImportError::Mapping {
                path: log.path.clone(),
                reason: match log.format {
                    LogFormat::Ulog2Csv => "actuator_servos is present but the folder has no parameters (CA_SV_CS*); add pyulog's `ulog_params` output as `<log>_params.csv` or pass an airframe file".into(),
                    LogFormat::Ulog => "actuator_servos is present but the log has no CA_SV_CS_COUNT parameter; pass an airframe file".into(),
                },
            })?,
        };
        let motors = log
            .first("actuator_motors")
            .ok_or_else(|| ImportError::MissingTopics {
                path: log.path.clone(),
                topics: vec!["actuator_motors".into()],
                why: format!(
                    "the throttle comes from actuator_motors when actuator_servos is used{}",
                    truncation_note(log)
                ),
            })?;
        let w = af.torque_rows();
        let axes = ["roll", "pitch", "yaw"];
        for (a, row) in w.iter().enumerate() {
            if row.iter().all(|v| *v == 0.0) {
                warnings.push(format!(
                    "{}: no servo makes {} torque; that command is 0",
                    af.source, axes[a]
                ));
            }
        }
        let used: Vec<usize> = (0..MAX_SERVOS)
            .filter(|&s| w.iter().any(|r| r[s] != 0.0))
            .collect();
        let mut cols = Vec::new();
        for &s in &used {
            cols.push(
                servos
                    .column(SERVO_FIELDS[s])
                    .ok_or_else(|| missing_field(log, "actuator_servos", SERVO_FIELDS[s]))?,
            );
        }
        let trims: Vec<f64> = used
            .iter()
            .map(|s| {
                af.servos
                    .iter()
                    .find(|d| d.slot == *s)
                    .map_or(0.0, |d| d.trim)
            })
            .collect();
        let surf = Series::from_topic(servos, &cols, all_finite);
        // ctrl = S W (servo - trim), S = diag(-1 pitch->elevator, +1 roll->aileron, -1 yaw->rudder)
        let sign_rows: [(usize, f64); 3] = [(1, -1.0), (0, 1.0), (2, -1.0)];
        let unmix: Vec<Vec<f64>> = sign_rows
            .iter()
            .map(|&(axis, sg)| (0..MAX_SERVOS).map(|s| sg * w[axis][s] + 0.0).collect())
            .collect();
        let mcols: Vec<Values> = af
            .throttle_motors
            .iter()
            .filter(|&&m| m < MAX_MOTORS)
            .map(|&m| {
                motors
                    .column(MOTOR_FIELDS[m])
                    .ok_or_else(|| missing_field(log, "actuator_motors", MOTOR_FIELDS[m]))
            })
            .collect::<Result<_, _>>()?;
        let thr = Series::from_topic(motors, &mcols, all_finite);
        let servo_sum = af
            .servos
            .iter()
            .map(|d| ServoSummary {
                slot: d.slot,
                role: d.role.name().into(),
                torque: d.torque,
            })
            .collect();
        return Ok(Controls {
            surf,
            thr,
            mix: Mix::Servo {
                used,
                trims,
                unmix: unmix.clone(),
            },
            surf_topic: format!("actuator_servos {}", servos.instance),
            thr_topic: format!("actuator_motors {}", motors.instance),
            summary: ControlMappingSummary {
                schema: "actuator_servos+actuator_motors".into(),
                source: format!(
                    "{}; throttle = mean of actuator_motors control{:?}",
                    af.source, af.throttle_motors
                ),
                servos: servo_sum,
                unmix,
                convention: CONVENTION.into(),
            },
        });
    }
    let topic = if vehicle.is_vtol && log.first("actuator_controls_1").is_some() {
        "actuator_controls_1"
    } else {
        "actuator_controls_0"
    };
    let Some(ac) = log.first(topic) else {
        return Err(ImportError::MissingTopics {
            path: log.path.clone(),
            topics: vec![
                "actuator_servos + actuator_motors (PX4 >= 1.13) or actuator_controls_0".into(),
            ],
            why: format!("the control commands{}", truncation_note(log)),
        });
    };
    if let Some(a) = over {
        warnings.push(format!(
            "{} ignored: this log has no actuator_servos ({topic} is used)",
            a.source
        ));
    }
    let cols = columns(
        log,
        ac,
        &["control[0]", "control[1]", "control[2]", "control[3]"],
    )?;
    let surf = Series::from_topic(ac, &cols, all_finite);
    let thr = surf.clone();
    let mut unmix = vec![vec![0.0; 4]; 3];
    unmix[0][1] = -1.0;
    unmix[1][0] = 1.0;
    unmix[2][2] = -1.0;
    Ok(Controls {
        surf,
        thr,
        mix: Mix::Legacy,
        surf_topic: format!("{topic} {}", ac.instance),
        thr_topic: format!("{topic} {}", ac.instance),
        summary: ControlMappingSummary {
            schema: topic.into(),
            source: "fixed: control[0..3] = roll, pitch, yaw, throttle".into(),
            servos: Vec::new(),
            unmix,
            convention: CONVENTION.into(),
        },
    })
}

/// Runs the meaning layer on a read log.
pub fn build(
    path: &Path,
    log: &Log,
    airframe: Option<&Airframe>,
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    build_parts(path, log, airframe, opts, None)
}

/// [`build`] with the rows computed in exactly `parts` parts when given (tests of the
/// split), else in as many as [`ImportOptions::threads`] and the row count allow.
pub(crate) fn build_parts(
    path: &Path,
    log: &Log,
    airframe: Option<&Airframe>,
    opts: &ImportOptions,
    parts: Option<usize>,
) -> Result<Imported, ImportError> {
    if !(opts.gap_threshold_s > 0.0 && opts.gap_threshold_s.is_finite()) {
        return Err(ImportError::Mapping {
            path: path.into(),
            reason: format!("gap threshold {} s must be positive", opts.gap_threshold_s),
        });
    }
    let mut warnings = log.warnings.clone();
    if let Completeness::Truncated {
        at_byte,
        file_bytes,
        reason,
    } = &log.completeness
    {
        warnings.push(format!(
            "file truncated at byte {at_byte} of {file_bytes} ({reason}); data before it are used"
        ));
    }
    let vehicle = classify(log, &mut warnings)?;

    // Required topics, all reported at once.
    let mut missing = Vec::new();
    for t in [
        "vehicle_attitude",
        "vehicle_angular_velocity",
        "vehicle_local_position",
    ] {
        if log.first(t).is_none() {
            missing.push(t.to_string());
        }
    }
    let has_servo = log.first("actuator_servos").is_some();
    if !has_servo
        && log.first("actuator_controls_0").is_none()
        && log.first("actuator_controls_1").is_none()
    {
        missing
            .push("actuator_servos + actuator_motors (PX4 >= 1.13) or actuator_controls_0".into());
    }
    if log.first("vehicle_land_detected").is_none()
        && log
            .first("vehicle_status")
            .and_then(|s| s.column("arming_state"))
            .is_none()
    {
        missing.push("vehicle_land_detected".into());
    }
    if !missing.is_empty() {
        return Err(ImportError::MissingTopics {
            path: path.into(),
            topics: missing,
            why: format!(
                "attitude, angular rate, local position, controls and the landed state are needed for the episode{}",
                truncation_note(log)
            ),
        });
    }
    let gap = opts.gap_threshold_s;
    let att = log.first("vehicle_attitude").expect("checked above");
    let mut qc = columns(log, att, &["q[0]", "q[1]", "q[2]", "q[3]"])?;
    let att_counters = present(att, &ATT_RESET_COUNTERS);
    qc.extend(att_counters.iter().map(|&(_, c)| c));
    let av = log
        .first("vehicle_angular_velocity")
        .expect("checked above");
    let rc = columns(log, av, &["xyz[0]", "xyz[1]", "xyz[2]"])?;
    let lp = log.first("vehicle_local_position").expect("checked above");
    // x..vz, then one column standing for the validity flags and reset counters the log
    // has: NaN where a flag is 0, else the counters packed into one exact number.
    let mut lc = columns(log, lp, &["x", "y", "z", "vx", "vy", "vz"])?;
    let lp_valid = present(lp, &LPOS_VALID_FLAGS);
    let lp_counters = present(lp, &LPOS_RESET_COUNTERS);
    let lp_sig = counter_signature(lp.len(), &lp_valid, &lp_counters);
    lc.extend(lp_sig.as_deref().map(Values::F64));
    // The three state series, the angular rates and local position on a second thread.
    let (q_series, (rates, lpos)) = join2(
        opts.threads > 1,
        || {
            Series::from_topic(att, &qc, |r| {
                all_finite(r) && quat_normalize([r[0], r[1], r[2], r[3]]).is_some()
            })
        },
        || {
            (
                Series::from_topic(av, &rc, all_finite),
                Series::from_topic(lp, &lc, all_finite),
            )
        },
    );
    let invalid = lp.len() - lpos.t.len();
    if invalid > 0 && !lp_valid.is_empty() {
        warnings.push(format!(
            "vehicle_local_position: {invalid} of {} samples dropped as not finite or flagged invalid ({} = 0); a gap they leave longer than {gap} s splits the flight",
            lp.len(),
            lp_valid.iter().map(|v| v.0).collect::<Vec<_>>().join(", ")
        ));
    }
    // Estimator resets: a row never interpolates across one, so the flight splits there.
    let mut resets = Vec::new();
    let att_epoch = reset_epochs(&q_series, 4, &att_counters, "vehicle_attitude", &mut resets);
    let lpos_epoch = reset_epochs(
        &lpos,
        6,
        &lp_counters,
        "vehicle_local_position",
        &mut resets,
    );
    if !resets.is_empty() {
        // in time order to the 0.01 s shown, ties in topic order (each topic's resets
        // were numbered on their own)
        let mut by_time: Vec<&(f64, String)> = resets.iter().collect();
        by_time.sort_by(|a, b| (a.0 * 100.0).round().total_cmp(&(b.0 * 100.0).round()));
        let shown: Vec<&str> = by_time.iter().take(5).map(|r| r.1.as_str()).collect();
        warnings.push(format!(
            "{} estimator reset(s) in the log; no row interpolates across one, so an airborne segment splits at each: {}{}",
            resets.len(),
            shown.join("; "),
            if resets.len() > 5 { "; ..." } else { "" }
        ));
    }
    let ctl = controls(log, airframe, &vehicle, &mut warnings)?;
    let (wind_td, wind_summary) = choose_wind(log, opts.wind_source, &mut warnings);
    let wind = match wind_td {
        Some(td) => Some(Series::from_topic(
            td,
            &columns(log, td, &["windspeed_north", "windspeed_east"])?,
            all_finite,
        )),
        None => None,
    };
    // Landed state and arming.
    let land = log.first("vehicle_land_detected").and_then(|td| {
        td.column("landed")
            .map(|c| Series::from_topic(td, &[c], all_finite))
    });
    let armed = log.first("vehicle_status").and_then(|td| {
        td.column("arming_state")
            .map(|c| Series::from_topic(td, &[c], all_finite))
    });
    if land.is_none() {
        warnings.push("no vehicle_land_detected.landed: airborne taken as armed (vehicle_status.arming_state 2)".into());
    }

    // Coverage of every needed signal; rows exist only where all overlap.
    let log_end = log
        .topics
        .iter()
        .filter_map(|t| t.timestamp.iter().max())
        .max()
        .copied()
        .unwrap_or(0) as f64
        / 1e6;
    let mut needs = vec![
        Need {
            name: format!("vehicle_attitude {}", att.instance),
            cover: coverage(&q_series.t, gap),
        },
        Need {
            name: format!("vehicle_angular_velocity {}", av.instance),
            cover: coverage(&rates.t, gap),
        },
        Need {
            name: format!("vehicle_local_position {}", lp.instance),
            cover: coverage(&lpos.t, gap),
        },
        Need {
            name: ctl.surf_topic.clone(),
            cover: coverage(&ctl.surf.t, gap),
        },
        Need {
            name: ctl.thr_topic.clone(),
            cover: coverage(&ctl.thr.t, gap),
        },
    ];
    if let (Some(w), Some(td)) = (&wind, wind_td) {
        needs.push(Need {
            name: format!("{} {}", td.topic, td.instance),
            cover: coverage(&w.t, opts.wind_max_age_s.max(gap)),
        });
    }
    let mut cover = needs[0].cover.clone();
    for n in &needs[1..] {
        cover = intersect(&cover, &n.cover);
    }
    // The grid: multiples of DT inside each covered interval.
    let mut grid = Vec::new();
    let mut interval_of = Vec::new();
    for (k, &(a, b)) in cover.iter().enumerate() {
        let k0 = (a / DT).ceil() as i64 - 1;
        let k1 = (b / DT).floor() as i64 + 1;
        for j in k0..=k1 {
            let t = j as f64 * DT;
            if t >= a && t <= b {
                grid.push(t);
                interval_of.push(k);
            }
        }
    }
    let make_signals = || Signals {
        att: LinearCursor::new(&q_series.t, gap),
        rates: LinearCursor::new(&rates.t, gap),
        lpos: LinearCursor::new(&lpos.t, gap),
        surf: HoldCursor::new(&ctl.surf.t, gap),
        thr: HoldCursor::new(&ctl.thr.t, gap),
        wind: wind
            .as_ref()
            .map(|w| (LinearCursor::new(&w.t, opts.wind_max_age_s.max(gap)), w)),
        land: land
            .as_ref()
            .map(|s| (HoldCursor::new(&s.t, f64::INFINITY), s)),
        armed: armed
            .as_ref()
            .map(|s| (HoldCursor::new(&s.t, f64::INFINITY), s)),
        fw: vehicle
            .series
            .as_ref()
            .map(|s| (HoldCursor::new(&s.t, f64::INFINITY), s)),
        q_series: &q_series,
        rates_series: &rates,
        lpos_series: &lpos,
        att_epoch: &att_epoch,
        lpos_epoch: &lpos_epoch,
        ctl: &ctl,
    };
    // Name what ends an interval: the signal whose coverage stops there.
    let interval_end_reason = |k: usize| -> String {
        let end = cover[k].1;
        if (log_end - end).abs() < gap {
            return if matches!(log.completeness, Completeness::Truncated { .. }) {
                "end of data (file truncated)".into()
            } else {
                "end of log".into()
            };
        }
        for n in &needs {
            if let Some(&(_, b)) = n
                .cover
                .iter()
                .find(|c| c.0 <= end + 1e-9 && c.1 >= end - 1e-9)
            {
                if (b - end).abs() < 1e-6 {
                    let next = n.cover.iter().find(|c| c.0 > end).map(|c| c.0);
                    return match next {
                        Some(nx) => format!(
                            "gap of {:.3} s in {} ({:.3} s to {:.3} s)",
                            nx - end,
                            n.name,
                            end,
                            nx
                        ),
                        None => format!("{} ends at {:.3} s", n.name, end),
                    };
                }
            }
        }
        "gap in data".into()
    };

    let describe = |why: NotUsable| match why {
        NotUsable::Reset(k) => resets[k].1.clone(),
        w => w.to_string(),
    };
    // Pass 1: which grid rows are usable, as runs of consecutive rows and what ended each.
    let n = grid.len();
    let mut found: Vec<Run> = Vec::new();
    {
        let mut sig = make_signals();
        let mut cur: Option<(usize, usize)> = None;
        // The reason is only worded for a run that is open (most unusable rows end none).
        let mut close = |cur: &mut Option<(usize, usize)>, reason: &dyn Fn() -> String| {
            if let Some((start, len)) = cur.take() {
                found.push(Run {
                    start,
                    len,
                    reason: reason(),
                });
            }
        };
        for i in 0..n {
            if i > 0 && interval_of[i] != interval_of[i - 1] {
                close(&mut cur, &|| interval_end_reason(interval_of[i - 1]));
            }
            match (sig.sample(grid[i]), &mut cur) {
                (Ok(_), Some((_, len))) => *len += 1,
                (Ok(_), None) => cur = Some((i, 1)),
                (Err(why), _) => close(&mut cur, &|| describe(why)),
            }
        }
        if let Some((start, len)) = cur {
            close(&mut cur, &|| {
                interval_end_reason(interval_of[start + len - 1])
            });
        }
    }

    // The runs long enough to keep (less the trim) become episodes, their rows not yet computed.
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "log".into());
    let trim_n = (opts.trim_s.max(0.0) / DT).round() as usize;
    let min_n = ((opts.min_segment_s.max(0.0) / DT).round() as usize).max(2);
    let mut episodes = Vec::new();
    let mut starts = Vec::new();
    let mut segments = Vec::new();
    let runs = found.len();
    let mut id = opts.first_episode_id;
    for run in found {
        let (a, b) = (trim_n, (run.len - 1).saturating_sub(trim_n));
        if b < a || b - a + 1 < min_n {
            let kept = if b >= a { b - a + 1 } else { 0 };
            warnings.push(format!(
                "airborne segment at {:.2} s with {kept} samples ({:.2} s) is shorter than {} s; skipped (ended by {})",
                grid[run.start + a.min(run.len - 1)],
                kept as f64 * DT,
                opts.min_segment_s,
                run.reason
            ));
            continue;
        }
        let (lo, len) = (run.start + a, b - a + 1);
        let t = grid[lo..lo + len].to_vec();
        let ended_by = if trim_n > 0 {
            format!("{} ({} s trimmed from each end)", run.reason, opts.trim_s)
        } else {
            run.reason
        };
        if ended_by.starts_with("gap") {
            warnings.push(format!("flight split at {:.2} s: {ended_by}", t[len - 1]));
        }
        segments.push(SegmentSummary {
            episode_id: id,
            t_start: t[0],
            t_end: t[len - 1],
            samples: len,
            ended_by,
        });
        // Zeroed columns come from the allocator as untouched pages: each is written
        // once, by the thread that computes it.
        episodes.push(Episode {
            id,
            split: "real".into(),
            name: format!("{stem}#{id}"),
            t,
            controls: vec![[0.0; 4]; len],
            wind: vec![[0.0; 3]; len],
            obs_mask: vec![0; len],
            state: vec![[0.0; 12]; len],
            ..Default::default()
        });
        starts.push(lo);
        id += 1;
    }

    // Pass 2: the rows' values, the kept rows cut into parts computed in parallel.
    let rows: usize = episodes.iter().map(|e| e.len()).sum();
    let parts = match parts {
        Some(p) => p,
        None => opts.threads.min(rows / MIN_ROWS_PER_THREAD).max(1),
    };
    let compute = |fills: Vec<Fill>| -> Result<(), f64> {
        let mut sig = make_signals();
        for f in fills {
            for j in 0..f.state.len() {
                let t = grid[f.start + j];
                // Pass 1 found this row usable; the same signals give the same answer.
                let sample = sig.sample(t).map_err(|_| t)?;
                let r = sig.values(&sample);
                (f.state[j], f.controls[j], f.wind[j]) = (r.state, r.controls, r.wind);
            }
        }
        Ok(())
    };
    let mut jobs = fills(&mut episodes, &starts, parts).into_iter();
    let first = jobs.next().unwrap_or_default();
    let done: Vec<Result<(), f64>> = std::thread::scope(|sc| {
        let handles: Vec<_> = jobs.map(|f| sc.spawn(move || compute(f))).collect();
        let mut done = vec![compute(first)];
        for h in handles {
            done.push(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
        done
    });
    if let Some(t) = done.into_iter().find_map(Result::err) {
        return Err(ImportError::Internal {
            path: path.into(),
            reason: format!(
                "the grid row at {t:.2} s was usable in the first pass and not in the second"
            ),
        });
    }
    if episodes.is_empty() {
        let why = if runs == 0 {
            "the vehicle is never armed, airborne and in fixed-wing mode with every signal present"
                .to_string()
        } else {
            format!(
                "all {runs} airborne segment(s) are shorter than {} s",
                opts.min_segment_s
            )
        };
        return Err(ImportError::NoFlight {
            path: path.into(),
            reason: format!("{why}{}", truncation_note(log)),
        });
    }
    if let Some((name, _)) = log
        .param_changes
        .iter()
        .find(|(n, _)| n.starts_with("CA_SV_CS") || n == "CA_SV_CS_COUNT")
    {
        warnings.push(format!(
            "parameter {name} changed during the log; the mapping uses the initial values"
        ));
    }
    let px4_version = log
        .info
        .get("ver_sw_release")
        .and_then(|v| v.parse::<u32>().ok())
        .map(|v| {
            let kind = match v & 0xff {
                0xff => "".to_string(),
                t if t >= 0xc0 => format!(" rc ({t:#x})"),
                t if t >= 0x80 => format!(" beta ({t:#x})"),
                t if t >= 0x40 => format!(" alpha ({t:#x})"),
                t => format!(" dev ({t:#x})"),
            };
            format!(
                "v{}.{}.{}{kind}",
                v >> 24,
                (v >> 16) & 0xff,
                (v >> 8) & 0xff
            )
        })
        .or_else(|| log.info.get("ver_sw").cloned());
    let summary = ImportSummary {
        input: path.to_path_buf(),
        format: match log.format {
            LogFormat::Ulog => "ulog".into(),
            LogFormat::Ulog2Csv => "ulog2csv".into(),
        },
        px4_version,
        vehicle: vehicle.description,
        topics: topic_summaries(log, gap),
        dropouts: log.dropouts,
        dropout_ms: log.dropout_ms,
        control_mapping: ctl.summary,
        wind: wind_summary,
        completeness: log.completeness.clone(),
        segments,
        warnings,
    };
    Ok(Imported { episodes, summary })
}
