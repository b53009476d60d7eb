//! The 50 Hz rows: the grid of times where every needed signal is present, and the
//! two passes over it. Pass 1 samples each grid time once to find the usable runs
//! (armed, airborne, fixed-wing, no gap, no estimator reset) and what ended each; the
//! runs long enough become episodes with zeroed columns. Pass 2 computes the rows'
//! values into those columns, cut into parts computed in parallel.

use std::path::Path;

use ustar_episode::frames::{ned_to_body, quat_normalize, quat_to_euler};
use ustar_episode::resample::{self, HoldCursor, LinearCursor};
use ustar_episode::{Episode, DT};

use super::controls::Controls;
use super::resets::{reset_epochs, resets_warning, Counters, Epochs};
use super::series::{all_finite, columns, join2, Series};
use super::summary::truncation_note;
use crate::source::{Log, TopicData, Values};
use crate::{Completeness, ImportError, ImportOptions, SegmentSummary};

/// Fewest rows per thread when the rows of the episodes are computed on several.
const MIN_ROWS_PER_THREAD: usize = 4096;

/// The topics of the state (each the first instance with messages).
#[derive(Clone, Copy)]
pub(super) struct StateTopics<'a> {
    /// `vehicle_attitude`.
    pub(super) att: &'a TopicData,
    /// `vehicle_angular_velocity`.
    pub(super) av: &'a TopicData,
    /// `vehicle_local_position`.
    pub(super) lp: &'a TopicData,
}

/// The attitude, angular-rate and local-position series, their estimator-reset epochs
/// and the resets found.
pub(super) struct State<'a> {
    topics: StateTopics<'a>,
    q: Series<'a>,
    rates: Series<'a>,
    lpos: Series<'a>,
    att_epoch: Epochs,
    lpos_epoch: Epochs,
    /// Time and description of each estimator reset, numbered as [`NotUsable::Reset`].
    resets: Vec<(f64, String)>,
}

impl<'a> State<'a> {
    /// The state series of `topics` (flags and counters from `counters`); warns of
    /// local-position samples dropped and of estimator resets.
    pub(super) fn new(
        log: &Log,
        topics: StateTopics<'a>,
        counters: &'a Counters<'a>,
        opts: &ImportOptions,
        warnings: &mut Vec<String>,
    ) -> Result<State<'a>, ImportError> {
        let gap = opts.gap_threshold_s;
        let StateTopics { att, av, lp } = topics;
        let mut qc = columns(log, att, &["q[0]", "q[1]", "q[2]", "q[3]"])?;
        qc.extend(counters.att.iter().map(|&(_, c)| c));
        let rc = columns(log, av, &["xyz[0]", "xyz[1]", "xyz[2]"])?;
        // x..vz, then one column standing for the validity flags and reset counters the
        // log has: NaN where a flag is 0, else the counters packed into one exact number.
        let mut lc = columns(log, lp, &["x", "y", "z", "vx", "vy", "vz"])?;
        lc.extend(counters.lpos_signature.as_deref().map(Values::F64));
        // The three state series, the angular rates and local position on a second thread.
        let (q, (rates, lpos)) = join2(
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
        if invalid > 0 && !counters.lpos_valid.is_empty() {
            warnings.push(format!(
                "vehicle_local_position: {invalid} of {} samples dropped as not finite or flagged invalid ({} = 0); a gap they leave longer than {gap} s splits the flight",
                lp.len(),
                counters.lpos_valid.iter().map(|v| v.0).collect::<Vec<_>>().join(", ")
            ));
        }
        // Estimator resets: a row never interpolates across one, so the flight splits there.
        let mut resets = Vec::new();
        let att_epoch = reset_epochs(&q, 4, &counters.att, "vehicle_attitude", &mut resets);
        let lpos_epoch = reset_epochs(
            &lpos,
            6,
            &counters.lpos,
            "vehicle_local_position",
            &mut resets,
        );
        warnings.extend(resets_warning(&resets));
        Ok(State {
            topics,
            q,
            rates,
            lpos,
            att_epoch,
            lpos_epoch,
            resets,
        })
    }
}

/// Every series the rows are sampled from.
pub(super) struct Sources<'a> {
    /// Attitude, rates, local position.
    pub(super) state: State<'a>,
    /// Control surfaces and throttle.
    pub(super) ctl: Controls<'a>,
    /// North and east wind, and its topic; `None`: zero wind.
    pub(super) wind: Option<(Series<'a>, &'a TopicData)>,
    /// `vehicle_land_detected.landed`.
    pub(super) land: Option<Series<'a>>,
    /// `vehicle_status.arming_state`.
    pub(super) armed: Option<Series<'a>>,
    /// Fixed-wing mode (see [`super::vehicle::VehicleMode`]).
    pub(super) fw: Option<Series<'static>>,
    /// Without a land detector: the evidence that decides airborne. `None` with one.
    pub(super) evidence: Option<super::vehicle::Evidence<'a>>,
    /// Longest interval a signal is interpolated or held across, seconds.
    pub(super) gap: f64,
    /// The same for the wind.
    pub(super) wind_gap: f64,
}

impl<'a> Sources<'a> {
    /// Cursors over every signal, at the start.
    fn signals(&self) -> Signals<'_, 'a> {
        let (st, ctl, gap) = (&self.state, &self.ctl, self.gap);
        Signals {
            att: LinearCursor::new(&st.q.t, gap),
            rates: LinearCursor::new(&st.rates.t, gap),
            lpos: LinearCursor::new(&st.lpos.t, gap),
            surf: HoldCursor::new(&ctl.surf.t, gap),
            thr: HoldCursor::new(&ctl.thr.t, gap),
            wind: self
                .wind
                .as_ref()
                .map(|(w, _)| (LinearCursor::new(&w.t, self.wind_gap), w)),
            land: self
                .land
                .as_ref()
                .map(|s| (HoldCursor::new(&s.t, f64::INFINITY), s)),
            armed: self
                .armed
                .as_ref()
                .map(|s| (HoldCursor::new(&s.t, f64::INFINITY), s)),
            fw: self
                .fw
                .as_ref()
                .map(|s| (HoldCursor::new(&s.t, f64::INFINITY), s)),
            speed: self.evidence.as_ref().map(|e| {
                (
                    e.airspeed
                        .as_ref()
                        .map(|(a, _)| (LinearCursor::new(&a.t, e.airspeed_gap), a)),
                    e.floor,
                )
            }),
            q_series: &st.q,
            rates_series: &st.rates,
            lpos_series: &st.lpos,
            att_epoch: &st.att_epoch,
            lpos_epoch: &st.lpos_epoch,
            ctl,
        }
    }
}

/// The values of one usable 50 Hz row.
struct Row {
    state: [f64; 12],
    controls: [f64; 4],
    wind: [f64; 3],
}

/// Why a grid row is not usable.
#[derive(Debug, Clone, Copy)]
pub(super) enum NotUsable {
    /// `vehicle_status.arming_state` is not 2 (armed).
    Disarmed,
    /// `vehicle_land_detected.landed`.
    Landed,
    /// Before the first `vehicle_land_detected` sample.
    NoLandedState,
    /// Not in fixed-wing flight mode.
    NotFixedWing,
    /// A gap in the named signal.
    Gap(&'static str),
    /// The row would interpolate across estimator reset number `k` (its time and
    /// description are `resets[k]` of the [`State`]).
    Reset(usize),
    /// No land detector, and the airspeed is below the airborne floor.
    BelowAirspeedFloor,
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
            NotUsable::BelowAirspeedFloor => {
                f.write_str("airspeed below the airborne floor (no land detector)")
            }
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
    /// Without a land detector: the airspeed cursor (`None`: ground speed) and the floor.
    #[allow(clippy::type_complexity)]
    speed: Option<(Option<(LinearCursor<'s>, &'s Series<'a>)>, f64)>,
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
        if let Some((air, floor)) = &mut self.speed {
            let floor = *floor;
            let airspeed = air
                .as_mut()
                .and_then(|(cur, a)| cur.at(t).map(|p| p.lerp_by(|k| a.v[0].get(k))));
            let speed = airspeed.unwrap_or_else(|| {
                let v = |k: usize| pos.lerp_by(|i| self.lpos_series.v[k].get(i));
                (v(3).powi(2) + v(4).powi(2) + v(5).powi(2)).sqrt()
            });
            if speed.is_nan() || speed < floor {
                return Err(NotUsable::BelowAirspeedFloor);
            }
        }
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
        let r = |k: usize| self.rates_series.v[k].get(s.rate.nearest());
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

/// The intervals both `a` and `b` cover (each sorted, disjoint).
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

/// A run of usable consecutive grid rows and what ended it.
pub(super) struct Run {
    /// Grid index of the first row.
    start: usize,
    /// Number of rows.
    len: usize,
    /// What ended it, in words (a segment's `ended_by`).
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

/// The grid: multiples of [`DT`] where every needed signal is covered, in covered
/// intervals; what ends an interval is named from the signals' coverage.
pub(super) struct Grid {
    /// Grid times, seconds.
    t: Vec<f64>,
    /// Per grid time, its interval in `cover`.
    interval_of: Vec<usize>,
    /// The intervals every needed signal covers.
    cover: Vec<(f64, f64)>,
    needs: Vec<Need>,
    /// Last timestamp of the log, seconds.
    log_end: f64,
    truncated: bool,
    gap: f64,
}

impl Grid {
    /// The grid of `src` on `log`'s clock.
    pub(super) fn new(log: &Log, src: &Sources) -> Grid {
        let (st, ctl, gap) = (&src.state, &src.ctl, src.gap);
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
                name: format!("vehicle_attitude {}", st.topics.att.instance),
                cover: coverage(&st.q.t, gap),
            },
            Need {
                name: format!("vehicle_angular_velocity {}", st.topics.av.instance),
                cover: coverage(&st.rates.t, gap),
            },
            Need {
                name: format!("vehicle_local_position {}", st.topics.lp.instance),
                cover: coverage(&st.lpos.t, gap),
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
        if let Some((w, td)) = &src.wind {
            needs.push(Need {
                name: format!("{} {}", td.topic, td.instance),
                cover: coverage(&w.t, src.wind_gap),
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
        Grid {
            t: grid,
            interval_of,
            cover,
            needs,
            log_end,
            truncated: matches!(log.completeness, Completeness::Truncated { .. }),
            gap,
        }
    }

    /// What ends covered interval `k`: the end of the log, or the signal whose
    /// coverage stops there, in the words of [`last_sample_words`].
    fn end_reason(&self, k: usize) -> String {
        let end = self.cover[k].1;
        if (self.log_end - end).abs() < self.gap {
            return if self.truncated {
                "end of data (file truncated)".into()
            } else {
                "end of log".into()
            };
        }
        for n in &self.needs {
            if let Some(&(_, b)) = n
                .cover
                .iter()
                .find(|c| c.0 <= end + 1e-9 && c.1 >= end - 1e-9)
            {
                if (b - end).abs() < 1e-6 {
                    let next = n.cover.iter().find(|c| c.0 > end).map(|c| c.0);
                    let last = last_sample_words(end);
                    return match next {
                        Some(nx) => format!(
                            "gap of {:.3} s in {} ({last}; next sample at {:.3} s)",
                            nx - end,
                            n.name,
                            nx
                        ),
                        None => format!("{} ends: {last}", n.name),
                    };
                }
            }
        }
        "gap in data".into()
    }
}

/// The rule for a signal's end in `ended_by`: the time of its last sample, and, when that
/// is not itself a grid time, the last 50 Hz row it covered (the segment's last row, before
/// any trim): "last sample at 316.452 s, beyond the last 50 Hz row 316.44 s".
fn last_sample_words(end: f64) -> String {
    let row = (end / DT + 1e-6).floor() * DT;
    if (end - row).abs() < 1e-6 {
        format!("last sample at {end:.3} s, the last 50 Hz row")
    } else {
        format!("last sample at {end:.3} s, beyond the last 50 Hz row {row:.2} s")
    }
}

/// Pass 1: which grid rows are usable, as runs of consecutive rows and what ended each.
pub(super) fn usable_runs(src: &Sources, grid: &Grid) -> Vec<Run> {
    let describe = |why: NotUsable| match why {
        NotUsable::Reset(k) => src.state.resets[k].1.clone(),
        w => w.to_string(),
    };
    let interval_of = &grid.interval_of;
    let mut found: Vec<Run> = Vec::new();
    let mut sig = src.signals();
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
    for i in 0..grid.t.len() {
        if i > 0 && interval_of[i] != interval_of[i - 1] {
            close(&mut cur, &|| grid.end_reason(interval_of[i - 1]));
        }
        match (sig.sample(grid.t[i]), &mut cur) {
            (Ok(_), Some((_, len))) => *len += 1,
            (Ok(_), None) => cur = Some((i, 1)),
            (Err(why), _) => close(&mut cur, &|| describe(why)),
        }
    }
    if let Some((start, len)) = cur {
        close(&mut cur, &|| grid.end_reason(interval_of[start + len - 1]));
    }
    found
}

/// Without a land detector: keeps the runs of armed rows above the airspeed floor that
/// also climb or descend by [`super::vehicle::MIN_ALTITUDE_CHANGE_M`] and fly level
/// enough (median |roll| and |pitch| within [`super::vehicle::MAX_MEDIAN_ROLL_DEG`] and
/// [`super::vehicle::MAX_MEDIAN_PITCH_DEG`]); a warning for each run rejected and one
/// naming the rule, or `NoFlight` with the evidence when it never flew. With a land
/// detector the runs are returned as they are.
pub(super) fn airborne_by_evidence(
    path: &Path,
    src: &Sources,
    grid: &Grid,
    found: Vec<Run>,
    warnings: &mut Vec<String>,
) -> Result<Vec<Run>, ImportError> {
    use super::vehicle::{MAX_MEDIAN_PITCH_DEG, MAX_MEDIAN_ROLL_DEG, MIN_ALTITUDE_CHANGE_M};
    let Some(ev) = &src.evidence else {
        return Ok(found);
    };
    let rule = ev.rule();
    let mut kept = Vec::new();
    let mut rejected = Vec::new();
    let mut sig = src.signals();
    for run in found {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut roll, mut pitch) = (Vec::new(), Vec::new());
        for i in run.start..run.start + run.len {
            let Ok(smp) = sig.sample(grid.t[i]) else {
                continue;
            };
            let r = sig.values(&smp);
            lo = lo.min(-r.state[11]);
            hi = hi.max(-r.state[11]);
            roll.push(r.state[6].abs().to_degrees());
            pitch.push(r.state[7].abs().to_degrees());
        }
        let (climb, mr, mp) = (hi - lo, median(&mut roll), median(&mut pitch));
        let t0 = grid.t[run.start];
        let mut why = Vec::new();
        if climb.is_nan() || climb < MIN_ALTITUDE_CHANGE_M {
            why.push(format!(
                "altitude changes by {climb:.1} m (< {MIN_ALTITUDE_CHANGE_M} m)"
            ));
        }
        if mr.is_nan() || mr > MAX_MEDIAN_ROLL_DEG {
            why.push(format!(
                "median |roll| {mr:.0} deg (> {MAX_MEDIAN_ROLL_DEG} deg)"
            ));
        }
        if mp.is_nan() || mp > MAX_MEDIAN_PITCH_DEG {
            why.push(format!(
                "median |pitch| {mp:.0} deg (> {MAX_MEDIAN_PITCH_DEG} deg)"
            ));
        }
        if why.is_empty() {
            kept.push(run);
        } else {
            let line = format!(
                "armed segment at {t0:.2} s ({:.2} s) is not airborne by the evidence: {}",
                run.len as f64 * DT,
                why.join(", ")
            );
            warnings.push(line.clone());
            rejected.push(line);
        }
    }
    warnings.push(format!(
        "no vehicle_land_detected: airborne decided by the evidence rule ({rule}): {} segment(s) kept, {} rejected",
        kept.len(),
        rejected.len()
    ));
    if kept.is_empty() {
        let reason = if rejected.is_empty() {
            format!(
                "no vehicle_land_detected, and the evidence says it never flew: {} (rule: {rule})",
                ev.never_above_floor()
            )
        } else {
            format!(
                "no vehicle_land_detected, and the evidence says it never flew: {} (rule: {rule})",
                rejected.join("; ")
            )
        };
        return Err(ImportError::NoFlight {
            path: path.into(),
            reason,
        });
    }
    Ok(kept)
}

/// The median of `v` (reordered), NaN when empty.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The episodes of the kept runs, their rows not yet computed.
pub(super) struct Kept {
    /// One per kept run, columns zeroed.
    pub(super) episodes: Vec<Episode>,
    /// Grid row of each episode's first row.
    starts: Vec<usize>,
    /// One per episode.
    pub(super) segments: Vec<SegmentSummary>,
}

/// The runs long enough to keep (less the trim) as episodes with zeroed columns; a
/// warning for each run skipped as short and each flight split by a gap. `NoFlight`
/// when none is kept.
pub(super) fn keep(
    path: &Path,
    log: &Log,
    grid: &Grid,
    found: Vec<Run>,
    opts: &ImportOptions,
    warnings: &mut Vec<String>,
) -> Result<Kept, ImportError> {
    let grid = &grid.t;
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
    Ok(Kept {
        episodes,
        starts,
        segments,
    })
}

/// Pass 2: the rows' values, the kept rows cut into exactly `parts` parts when given,
/// else as many as `threads` and the row count allow, computed in parallel.
pub(super) fn fill(
    path: &Path,
    src: &Sources,
    grid: &Grid,
    kept: &mut Kept,
    parts: Option<usize>,
    threads: usize,
) -> Result<(), ImportError> {
    let grid = &grid.t;
    let rows: usize = kept.episodes.iter().map(|e| e.len()).sum();
    let parts = match parts {
        Some(p) => p,
        None => threads.min(rows / MIN_ROWS_PER_THREAD).max(1),
    };
    let compute = |fills: Vec<Fill>| -> Result<(), f64> {
        let mut sig = src.signals();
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
    let mut jobs = fills(&mut kept.episodes, &kept.starts, parts).into_iter();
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
    Ok(())
}
