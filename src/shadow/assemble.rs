//! The 50 Hz state, control and wind rows of the shadow, assembled on the vehicle's own
//! clock (`time_boot_ms` / `time_usec`) from messages that arrive at their own rates, late,
//! twice, out of order or not at all.
//!
//! Row k lies at `t = k · dt`. It is built once attitude and position samples bracket it
//! (interpolated with `ustar_episode::resample`: slerp for attitude, linear for position
//! and velocity, the nearer sample for body rates; velocity is rotated into body axes with
//! `ustar_episode::frames`),
//! controls and wind are held (zero-order) within their maximum age. A row that cannot be
//! built is missing; a run of missing rows is a gap. Time going back by more than a second
//! is a reboot: every buffer is cleared and assembly restarts on the new clock.
//!
//! One rule with the importer (`ulog_import/README.md`, "What each column comes from"),
//! from the MAVLink fields that carry the same PX4 topics as the ULog columns:
//! - attitude: ATTITUDE_QUATERNION `q1..q4` (ATTITUDE's Euler angles only while no
//!   quaternion came for 1 s) = `vehicle_attitude.q`, `time_boot_ms` = its `timestamp`
//!   (ms); slerp between the two samples around the row, as the importer does.
//! - body rates: `rollspeed`, `pitchspeed`, `yawspeed` = `vehicle_angular_velocity.xyz`
//!   (the latest sample when PX4 sends the message, stamped with the attitude's time): the
//!   sample nearer the row, not interpolated, as the importer takes the logged
//!   `vehicle_angular_velocity` sample nearer the row (see [`nearest_rate`]).
//! - position and NED velocity: LOCAL_POSITION_NED = `vehicle_local_position` x..vz,
//!   `time_boot_ms` = its `timestamp`; linear, then rotated into body axes (both paths).
//! - wind: WIND_COV `wind_x`, `wind_y` = `wind` (EKF2), held; the importer prefers
//!   `airspeed_wind` and interpolates (controls: held on both paths).

use std::collections::VecDeque;

use ustar_episode::frames::{ned_to_body, quat_normalize, quat_to_euler};
use ustar_episode::resample;

/// Limits of the assembly, seconds.
#[derive(Debug, Clone, Copy)]
pub struct AssembleConfig {
    /// Row interval (the model's dt). Default 0.02.
    pub dt: f64,
    /// Widest spacing of attitude or position samples to interpolate across. Default 0.1.
    pub state_max_gap: f64,
    /// Oldest control sample a row may hold. Default 0.25 (PX4 ONBOARD sends 10 Hz).
    pub control_max_age: f64,
    /// Oldest wind sample a row may hold. Default 3.0 (PX4 NORMAL sends 0.5 Hz).
    pub wind_max_age: f64,
    /// How far the vehicle clock may run past a row before it is given up. Default 0.25.
    pub wait: f64,
    /// A backwards step of the vehicle clock larger than this is a reboot. Default 1.0.
    pub reboot_step: f64,
}

impl Default for AssembleConfig {
    fn default() -> Self {
        AssembleConfig {
            dt: 0.02,
            state_max_gap: 0.1,
            control_max_age: 0.25,
            wind_max_age: 3.0,
            wait: 0.25,
            reboot_step: 1.0,
        }
    }
}

/// One assembled 50 Hz sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Index on the vehicle clock: `t = tick · dt`.
    pub tick: i64,
    /// Vehicle time, seconds since boot.
    pub t: f64,
    /// State `[u, v, w, p, q, r, phi, theta, psi, pn, pe, pd]`.
    pub x: [f64; 12],
    /// Controls `[elevator, aileron, rudder, throttle]`, JSBSim convention.
    pub u: [f64; 4],
    /// Wind NED, m/s.
    pub w: [f64; 3],
}

/// What the assembler produced.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A complete row.
    Row(Row),
    /// `rows` rows from `t_from` were missing (reason: the first one's).
    Gap {
        t_from: f64,
        rows: u64,
        reason: &'static str,
    },
    /// The vehicle clock went back from `t_from` to `t_to`: the vehicle rebooted.
    Reboot { t_from: f64, t_to: f64 },
}

/// Counts of what was used and what was not.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct AssembleStats {
    /// Rows built.
    pub rows: u64,
    /// Rows that could not be built.
    pub missing_rows: u64,
    /// Runs of missing rows.
    pub gaps: u64,
    /// Vehicle reboots seen (clock went backwards).
    pub reboots: u64,
    /// Samples with a time already held (dropped).
    pub duplicates: u64,
    /// Samples that arrived after a newer one and were put in order.
    pub reordered: u64,
    /// Samples too old to use (their rows were already built or given up).
    pub late: u64,
    /// Missing rows for want of attitude or position.
    pub missing_state: u64,
    /// Missing rows for want of controls (none, too old, or outputs unmapped).
    pub missing_controls: u64,
    /// Missing rows while the outputs read their disarmed values.
    pub missing_disarmed: u64,
    /// Missing rows for want of wind.
    pub missing_wind: u64,
    /// Estimator resets seen (ODOMETRY `reset_counter` changes and state jumps).
    pub estimator_resets: u64,
    /// Missing rows because they would interpolate across an estimator reset.
    pub missing_reset: u64,
}

type Att = (f64, [f64; 4], [f64; 3]);
type Pos = (f64, [f64; 3], [f64; 3]);
/// A control sample: `None` while the outputs are disarmed.
type Ctl = (f64, Option<[f64; 4]>);
type Wind = (f64, [f64; 3]);

/// The 50 Hz assembler. Feed samples with `add_*`, collect events with [`Assembler::drain`].
#[derive(Debug)]
pub struct Assembler {
    cfg: AssembleConfig,
    att: VecDeque<Att>,
    pos: VecDeque<Pos>,
    ctl: VecDeque<Ctl>,
    wind: VecDeque<Wind>,
    next_tick: Option<i64>,
    newest: f64,
    gap: Option<(f64, u64, &'static str)>,
    pending: Vec<Event>,
    /// Estimator resets as intervals `(lo, hi]` of vehicle time the jump lies in.
    resets: VecDeque<(f64, f64)>,
    /// The latest ODOMETRY `(time, reset_counter)`.
    odom_reset: Option<(f64, u8)>,
    /// Counts so far.
    pub stats: AssembleStats,
}

/// Inserts `item` (time `time(&item)`) in time order; returns false for a duplicate or a
/// sample older than `floor`.
fn insert<T>(
    buf: &mut VecDeque<T>,
    item: T,
    time: fn(&T) -> f64,
    floor: f64,
    stats: &mut AssembleStats,
) -> bool {
    let t = time(&item);
    if t < floor {
        stats.late += 1;
        return false;
    }
    let mut i = buf.len();
    while i > 0 && time(&buf[i - 1]) > t {
        i -= 1;
    }
    if i > 0 && time(&buf[i - 1]) == t {
        stats.duplicates += 1;
        return false;
    }
    if i < buf.len() {
        stats.reordered += 1;
    }
    buf.insert(i, item);
    true
}

/// A rotation between two attitude samples that the body rates do not explain by more
/// than this, rad, is an estimator reset. PX4's in-flight heading realignment on the SIH
/// logs is 0.032 rad; the rates' own noise and their change within 20 ms explain less than
/// 0.005 rad on them.
pub const ATTITUDE_JUMP_RAD: f64 = 0.015;
/// A position step that the velocities do not explain by more than this, m, is a reset.
pub const POSITION_JUMP_M: f64 = 0.5;
/// A velocity step larger than this, m/s (and than 100 m/s² over the interval), is a reset.
pub const VELOCITY_JUMP_MS: f64 = 1.0;

/// Whether the rotation from `a` to `b` (body frame) differs from the mean body rate
/// times the interval by more than [`ATTITUDE_JUMP_RAD`].
fn attitude_jump(a: &Att, b: &Att) -> bool {
    let (qa, qb) = (a.1, b.1);
    // q_rel = conj(qa) * qb, [w, x, y, z]
    let (w0, x0, y0, z0) = (qa[0], -qa[1], -qa[2], -qa[3]);
    let (w1, x1, y1, z1) = (qb[0], qb[1], qb[2], qb[3]);
    let mut r = [
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    ];
    if r[0] < 0.0 {
        r = r.map(|c| -c);
    }
    let n = (r[1] * r[1] + r[2] * r[2] + r[3] * r[3]).sqrt();
    let angle = 2.0 * n.atan2(r[0]);
    let k = if n > 1e-12 { angle / n } else { 2.0 };
    let dt = b.0 - a.0;
    let mismatch: f64 = (0..3)
        .map(|i| (r[i + 1] * k - 0.5 * (a.2[i] + b.2[i]) * dt).powi(2))
        .sum::<f64>()
        .sqrt();
    mismatch > ATTITUDE_JUMP_RAD
}

/// Whether the step from `a` to `b` is a position or velocity jump.
fn position_jump(a: &Pos, b: &Pos) -> bool {
    let dt = b.0 - a.0;
    let dp: f64 = (0..3)
        .map(|i| (b.1[i] - a.1[i] - 0.5 * (a.2[i] + b.2[i]) * dt).powi(2))
        .sum::<f64>()
        .sqrt();
    let dv: f64 = (0..3)
        .map(|i| (b.2[i] - a.2[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    dp > POSITION_JUMP_M || dv > VELOCITY_JUMP_MS.max(100.0 * dt)
}

/// The body rates of the attitude sample nearer `t` (`a0` on a tie), never a blend of two:
/// the importer's rule for `vehicle_angular_velocity` (`resample::Interp::nearest`). Each
/// rate sample is one noisy gyro-rate measurement (PX4 fills ATTITUDE_QUATERNION's and
/// ATTITUDE's `rollspeed`..`yawspeed` from the latest `vehicle_angular_velocity` when it
/// sends the message, stamped with the `vehicle_attitude` sample's `timestamp`); a linear
/// blend of two such samples would low-pass the noise by an amount that depends on where
/// the 50 Hz grid falls between them, a different amount on each path.
fn nearest_rate(a0: &Att, a1: &Att, t: f64) -> [f64; 3] {
    if t - a0.0 <= a1.0 - t {
        a0.2
    } else {
        a1.2
    }
}

/// Index `i` with `ts(i) <= t <= ts(i+1)`.
fn bracket(n: usize, ts: impl Fn(usize) -> f64, t: f64) -> Option<usize> {
    if n < 2 || t < ts(0) || t > ts(n - 1) {
        return None;
    }
    (0..n - 1).rev().find(|&i| ts(i) <= t && t <= ts(i + 1))
}

impl Assembler {
    /// A new assembler.
    pub fn new(cfg: AssembleConfig) -> Assembler {
        Assembler {
            cfg,
            att: VecDeque::new(),
            pos: VecDeque::new(),
            ctl: VecDeque::new(),
            wind: VecDeque::new(),
            next_tick: None,
            newest: f64::NEG_INFINITY,
            gap: None,
            pending: Vec::new(),
            resets: VecDeque::new(),
            odom_reset: None,
            stats: AssembleStats::default(),
        }
    }

    /// The newest vehicle time seen on attitude or position, seconds.
    pub fn vehicle_time(&self) -> Option<f64> {
        self.newest.is_finite().then_some(self.newest)
    }

    /// Samples older than this are of no more use.
    fn floor(&self) -> f64 {
        match self.next_tick {
            Some(k) => {
                k as f64 * self.cfg.dt
                    - self.cfg.state_max_gap
                    - self.cfg.wind_max_age.max(self.cfg.control_max_age)
            }
            None => f64::NEG_INFINITY,
        }
    }

    fn state_floor(&self) -> f64 {
        match self.next_tick {
            Some(k) => k as f64 * self.cfg.dt - self.cfg.state_max_gap,
            None => f64::NEG_INFINITY,
        }
    }

    /// Checks a state sample's time for a reboot; true when the sample should be used.
    fn clock(&mut self, t: f64) -> bool {
        if !t.is_finite() {
            return false;
        }
        if self.newest.is_finite() && t < self.newest - self.cfg.reboot_step {
            self.flush_gap();
            self.pending.push(Event::Reboot {
                t_from: self.newest,
                t_to: t,
            });
            self.stats.reboots += 1;
            self.att.clear();
            self.pos.clear();
            self.ctl.clear();
            self.wind.clear();
            self.resets.clear();
            self.odom_reset = None;
            self.next_tick = None;
            self.newest = t;
            return true;
        }
        if t > self.newest {
            self.newest = t;
        }
        true
    }

    /// Attitude quaternion `[w, x, y, z]` (body to NED) and body rates at vehicle time `t`.
    pub fn add_attitude(&mut self, t: f64, q: [f64; 4], rates: [f64; 3]) {
        let Some(q) = quat_normalize(q) else { return };
        if !rates.iter().all(|r| r.is_finite()) || !self.clock(t) {
            return;
        }
        let floor = self.state_floor();
        let prev = self.att.back().copied();
        if insert(
            &mut self.att,
            (t, q, rates),
            |a| a.0,
            floor,
            &mut self.stats,
        ) {
            if let Some(p) = prev.filter(|p| p.0 < t && t - p.0 <= self.cfg.state_max_gap) {
                if attitude_jump(&p, &(t, q, rates)) {
                    self.add_reset(p.0, t);
                }
            }
        }
    }

    /// NED position and velocity at vehicle time `t`.
    pub fn add_position(&mut self, t: f64, p: [f64; 3], v: [f64; 3]) {
        if !p.iter().chain(v.iter()).all(|x| x.is_finite()) || !self.clock(t) {
            return;
        }
        let floor = self.state_floor();
        let prev = self.pos.back().copied();
        if insert(&mut self.pos, (t, p, v), |p| p.0, floor, &mut self.stats) {
            if let Some(q) = prev.filter(|q| q.0 < t && t - q.0 <= self.cfg.state_max_gap) {
                if position_jump(&q, &(t, p, v)) {
                    self.add_reset(q.0, t);
                }
            }
        }
    }

    /// ODOMETRY's `reset_counter` at vehicle time `t`: PX4 counts every EKF2 state reset
    /// in it (attitude, velocity, position), so a change between two samples puts a reset
    /// between their times.
    pub fn add_reset_counter(&mut self, t: f64, counter: u8) {
        if !t.is_finite() {
            return;
        }
        match self.odom_reset {
            Some((t0, c0)) if t > t0 => {
                if c0 != counter {
                    self.add_reset(t0, t);
                }
                self.odom_reset = Some((t, counter));
            }
            Some(_) => {}
            None => self.odom_reset = Some((t, counter)),
        }
    }

    /// Takes note of an estimator reset within `(lo, hi]`: no row interpolates across it
    /// (such a row is missing, reason "estimator reset", so warm-up restarts, as the
    /// importer splits a flight there). A reset learnt after rows across it were built
    /// (a late ODOMETRY) restarts warm-up at the next row.
    fn add_reset(&mut self, lo: f64, hi: f64) {
        if self.resets.iter().any(|&(a, b)| a < hi && b > lo) {
            return; // the same reset, seen on another stream
        }
        self.stats.estimator_resets += 1;
        self.resets.push_back((lo, hi));
        let built_past = self
            .next_tick
            .is_some_and(|k| (k as f64 - 1.0) * self.cfg.dt > lo);
        if built_past {
            self.flush_gap();
            self.pending.push(Event::Gap {
                t_from: hi,
                rows: 0,
                reason: "estimator reset (learnt late)",
            });
        }
    }

    /// Whether samples at `t0 <= t1` lie on both sides of a reset.
    fn across_reset(&self, t0: f64, t1: f64) -> bool {
        self.resets.iter().any(|&(lo, hi)| t0 < hi && t1 > lo)
    }

    /// Controls at vehicle time `t` (`None`: outputs disarmed).
    pub fn add_controls(&mut self, t: f64, u: Option<[f64; 4]>) {
        if !t.is_finite() || (self.newest.is_finite() && t < self.newest - self.cfg.reboot_step) {
            self.stats.late += 1;
            return;
        }
        let floor = self.floor();
        insert(&mut self.ctl, (t, u), |c| c.0, floor, &mut self.stats);
    }

    /// Wind NED at vehicle time `t`.
    pub fn add_wind(&mut self, t: f64, w: [f64; 3]) {
        if !t.is_finite()
            || !w.iter().all(|x| x.is_finite())
            || (self.newest.is_finite() && t < self.newest - self.cfg.reboot_step)
        {
            self.stats.late += 1;
            return;
        }
        let floor = self.floor();
        insert(&mut self.wind, (t, w), |w| w.0, floor, &mut self.stats);
    }

    fn flush_gap(&mut self) {
        if let Some((t_from, rows, reason)) = self.gap.take() {
            self.stats.gaps += 1;
            self.pending.push(Event::Gap {
                t_from,
                rows,
                reason,
            });
        }
    }

    fn missing(&mut self, t: f64, rows: u64, reason: &'static str) {
        self.stats.missing_rows += rows;
        match reason {
            "controls" => self.stats.missing_controls += rows,
            "disarmed" => self.stats.missing_disarmed += rows,
            "wind" => self.stats.missing_wind += rows,
            "estimator reset" => self.stats.missing_reset += rows,
            _ => self.stats.missing_state += rows,
        }
        match &mut self.gap {
            Some(g) => g.1 += rows,
            None => self.gap = Some((t, rows, reason)),
        }
    }

    /// Builds every row that is due and returns the events in order.
    pub fn drain(&mut self, out: &mut Vec<Event>) {
        out.append(&mut self.pending);
        let dt = self.cfg.dt;
        loop {
            let k = match self.next_tick {
                Some(k) => k,
                None => {
                    let (Some(a), Some(p)) = (self.att.front(), self.pos.front()) else {
                        break;
                    };
                    let k = (a.0.max(p.0) / dt - 1e-9).ceil() as i64;
                    self.next_tick = Some(k);
                    k
                }
            };
            let t = k as f64 * dt;
            let (Some(a_last), Some(p_last)) =
                (self.att.back().map(|a| a.0), self.pos.back().map(|p| p.0))
            else {
                break;
            };
            let ctl_last = self.ctl.back().map(|c| c.0).unwrap_or(f64::NEG_INFINITY);
            let state_ready = a_last >= t && p_last >= t;
            let ctl_ready = ctl_last >= t || self.newest >= t + self.cfg.wait;
            if !(state_ready && ctl_ready) && self.newest < t + self.cfg.wait {
                break; // not due yet
            }
            match self.build(k, t) {
                Ok(row) => {
                    self.flush_gap();
                    self.stats.rows += 1;
                    self.pending.push(Event::Row(row));
                    self.next_tick = Some(k + 1);
                }
                Err(reason) => {
                    // after a long silence jump to where attitude and position resume
                    let ra = self.att.iter().map(|a| a.0).find(|&s| s > t);
                    let rp = self.pos.iter().map(|p| p.0).find(|&s| s > t);
                    let mut k_next = k + 1;
                    if reason == "state" {
                        if let (Some(ra), Some(rp)) = (ra, rp) {
                            let kr = (ra.max(rp) / dt - 1e-9).ceil() as i64 - 1;
                            if kr > k_next {
                                k_next = kr;
                            }
                        }
                    }
                    self.missing(t, (k_next - k) as u64, reason);
                    self.next_tick = Some(k_next);
                }
            }
            out.append(&mut self.pending);
            self.prune();
        }
        out.append(&mut self.pending);
    }

    fn prune(&mut self) {
        let Some(k) = self.next_tick else { return };
        let t = k as f64 * self.cfg.dt;
        // keep the last sample before t (needed to bracket or hold) and everything after
        fn keep<T>(buf: &mut VecDeque<T>, time: impl Fn(&T) -> f64, t: f64) {
            while buf.len() >= 2 && time(&buf[1]) < t {
                buf.pop_front();
            }
        }
        keep(&mut self.att, |a| a.0, t);
        keep(&mut self.pos, |p| p.0, t);
        keep(&mut self.ctl, |c| c.0, t);
        keep(&mut self.wind, |w| w.0, t);
        let floor = t - self.cfg.state_max_gap;
        while self.resets.front().is_some_and(|r| r.1 < floor) {
            self.resets.pop_front();
        }
    }

    fn build(&self, tick: i64, t: f64) -> Result<Row, &'static str> {
        let g = self.cfg.state_max_gap;
        let ia = bracket(self.att.len(), |i| self.att[i].0, t).ok_or("state")?;
        let ip = bracket(self.pos.len(), |i| self.pos[i].0, t).ok_or("state")?;
        let (a0, a1) = (&self.att[ia], &self.att[ia + 1]);
        let (p0, p1) = (&self.pos[ip], &self.pos[ip + 1]);
        if self.across_reset(a0.0, a1.0) || self.across_reset(p0.0, p1.0) {
            return Err("estimator reset");
        }
        let q = resample::slerp(&[a0.0, a1.0], &[a0.1, a1.1], &[t], g)[0].ok_or("state")?;
        let lin =
            |t0: f64, t1: f64, v0: f64, v1: f64| resample::linear(&[t0, t1], &[v0, v1], &[t], g)[0];
        let mut rates = [0.0; 3];
        let mut pn = [0.0; 3];
        let mut vn = [0.0; 3];
        for i in 0..3 {
            lin(a0.0, a1.0, a0.2[i], a1.2[i]).ok_or("state")?;
            rates[i] = nearest_rate(a0, a1, t)[i];
            pn[i] = lin(p0.0, p1.0, p0.1[i], p1.1[i]).ok_or("state")?;
            vn[i] = lin(p0.0, p1.0, p0.2[i], p1.2[i]).ok_or("state")?;
        }
        let ct: Vec<f64> = self.ctl.iter().map(|c| c.0).collect();
        let ci: Vec<f64> = (0..self.ctl.len()).map(|i| i as f64).collect();
        let c = resample::hold(&ct, &ci, &[t], self.cfg.control_max_age)[0].ok_or("controls")?;
        let u = self.ctl[c as usize].1.ok_or("disarmed")?;
        let wt: Vec<f64> = self.wind.iter().map(|w| w.0).collect();
        let wi: Vec<f64> = (0..self.wind.len()).map(|i| i as f64).collect();
        let wk = resample::hold(&wt, &wi, &[t], self.cfg.wind_max_age)[0].ok_or("wind")?;
        let w = self.wind[wk as usize].1;
        let e = quat_to_euler(q);
        let vb = ned_to_body(vn, e);
        Ok(Row {
            tick,
            t,
            x: [
                vb[0], vb[1], vb[2], rates[0], rates[1], rates[2], e[0], e[1], e[2], pn[0], pn[1],
                pn[2],
            ],
            u,
            w,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ustar_episode::frames::euler_to_quat;

    /// Feeds a steady level flight at 15 m/s north from `t0` for `n` 20 ms steps.
    fn feed(a: &mut Assembler, t0: f64, n: usize, skip: impl Fn(usize) -> bool) {
        for i in 0..n {
            if skip(i) {
                continue;
            }
            let t = t0 + i as f64 * 0.02;
            a.add_attitude(t, euler_to_quat([0.0, 0.05, 0.0]), [0.0, 0.0, 0.0]);
            a.add_position(t, [15.0 * t, 0.0, -50.0], [15.0, 0.0, 0.0]);
            a.add_controls(t, Some([0.0, 0.0, 0.0, 0.6]));
            if i % 10 == 0 {
                a.add_wind(t, [1.0, 0.0, 0.0]);
            }
        }
    }

    fn rows(ev: &[Event]) -> Vec<&Row> {
        ev.iter()
            .filter_map(|e| if let Event::Row(r) = e { Some(r) } else { None })
            .collect()
    }

    #[test]
    fn steady_flight_gives_one_row_per_tick_in_body_axes() {
        let mut a = Assembler::new(AssembleConfig::default());
        feed(&mut a, 10.0, 100, |_| false);
        let mut ev = Vec::new();
        a.drain(&mut ev);
        let r = rows(&ev);
        assert!(r.len() >= 98, "{}", r.len());
        for w in r.windows(2) {
            assert_eq!(w[1].tick, w[0].tick + 1);
        }
        let x = r[10].x;
        assert!((x[0] - 15.0 * 0.05f64.cos()).abs() < 1e-9, "u {x:?}");
        assert!((x[2] - 15.0 * 0.05f64.sin()).abs() < 1e-9, "w {x:?}");
        assert!((x[9] - 15.0 * r[10].t).abs() < 1e-6);
        let gaps: Vec<&Event> = ev.iter().filter(|e| !matches!(e, Event::Row(_))).collect();
        assert_eq!(
            a.stats.missing_rows,
            0,
            "{gaps:?} {:?} {:?}",
            a.gap,
            r.last().map(|r| r.t)
        );
    }

    #[test]
    fn a_five_second_silence_is_one_gap_and_rows_resume() {
        let mut a = Assembler::new(AssembleConfig::default());
        feed(&mut a, 10.0, 600, |i| (100..350).contains(&i));
        let mut ev = Vec::new();
        a.drain(&mut ev);
        let gaps: Vec<&Event> = ev
            .iter()
            .filter(|e| matches!(e, Event::Gap { .. }))
            .collect();
        assert_eq!(gaps.len(), 1, "{gaps:?}");
        if let Event::Gap { rows, .. } = gaps[0] {
            assert!((249..=252).contains(rows), "{rows}");
        }
        assert!(rows(&ev).len() > 340);
    }

    #[test]
    fn duplicates_and_reordering_do_not_change_rows() {
        let mut clean = Assembler::new(AssembleConfig::default());
        feed(&mut clean, 1.0, 60, |_| false);
        let mut ev0 = Vec::new();
        clean.drain(&mut ev0);
        let mut messy = Assembler::new(AssembleConfig::default());
        for i in (0..60).step_by(2) {
            // pairs swapped, and a sample twice
            for j in [i + 1, i, i + 1] {
                let t = 1.0 + j as f64 * 0.02;
                messy.add_attitude(t, euler_to_quat([0.0, 0.05, 0.0]), [0.0; 3]);
                messy.add_position(t, [15.0 * t, 0.0, -50.0], [15.0, 0.0, 0.0]);
                messy.add_controls(t, Some([0.0, 0.0, 0.0, 0.6]));
                if j % 10 == 0 {
                    messy.add_wind(t, [1.0, 0.0, 0.0]);
                }
            }
        }
        let mut ev1 = Vec::new();
        messy.drain(&mut ev1);
        assert!(
            rows(&ev0) == rows(&ev1),
            "{} vs {} rows",
            rows(&ev0).len(),
            rows(&ev1).len()
        );
        assert!(messy.stats.duplicates > 0 && messy.stats.reordered > 0);
    }

    #[test]
    fn estimator_resets_split_the_rows_from_odometry_or_a_jump() {
        let gaps = |ev: &[Event]| -> Vec<f64> {
            ev.iter()
                .filter_map(|e| match e {
                    Event::Gap { t_from, reason, .. } if reason.starts_with("estimator reset") => {
                        Some(*t_from)
                    }
                    _ => None,
                })
                .collect()
        };
        // ODOMETRY reset_counter 0 -> 1 between 11.00 and 11.10 s
        let mut a = Assembler::new(AssembleConfig::default());
        for (t, c) in [(10.9, 0), (11.0, 0), (11.1, 1), (11.2, 1)] {
            a.add_reset_counter(t, c);
        }
        feed(&mut a, 10.0, 100, |_| false);
        let mut ev = Vec::new();
        a.drain(&mut ev);
        let g = gaps(&ev);
        assert_eq!(g.len(), 1, "{ev:?}");
        assert!((11.0..=11.1).contains(&g[0]), "{g:?}");
        assert_eq!(a.stats.estimator_resets, 1);
        assert!(rows(&ev).iter().all(|r| !(r.t > 11.0 && r.t < 11.1)));
        // a 0.03 rad heading jump the rates do not explain (PX4's realignment)
        let mut b = Assembler::new(AssembleConfig::default());
        for i in 0..100 {
            let t = 10.0 + i as f64 * 0.02;
            let psi = if i >= 50 { 0.03 } else { 0.0 };
            b.add_attitude(t, euler_to_quat([0.0, 0.05, psi]), [0.0; 3]);
            b.add_position(t, [15.0 * t, 0.0, -50.0], [15.0, 0.0, 0.0]);
            b.add_controls(t, Some([0.0, 0.0, 0.0, 0.6]));
            if i % 10 == 0 {
                b.add_wind(t, [1.0, 0.0, 0.0]);
            }
        }
        let mut ev = Vec::new();
        b.drain(&mut ev);
        assert_eq!(b.stats.estimator_resets, 1, "{:?}", b.stats);
        assert_eq!(b.stats.missing_reset, 1);
        // steady flight: no false reset
        let mut c = Assembler::new(AssembleConfig::default());
        feed(&mut c, 10.0, 100, |_| false);
        c.drain(&mut Vec::new());
        assert_eq!(c.stats.estimator_resets, 0);
    }

    #[test]
    fn clock_going_back_is_a_reboot() {
        let mut a = Assembler::new(AssembleConfig::default());
        feed(&mut a, 100.0, 50, |_| false);
        feed(&mut a, 0.5, 50, |_| false);
        let mut ev = Vec::new();
        a.drain(&mut ev);
        assert_eq!(a.stats.reboots, 1);
        assert!(ev.iter().any(|e| matches!(e, Event::Reboot { .. })));
        assert!(rows(&ev).last().unwrap().t < 2.0);
    }
}
