//! One shadow session: connect, ask the vehicle for the streams and parameters it needs,
//! assemble 50 Hz rows, predict and score them, show a live summary, raise alerts,
//! republish predictions, record the episode CSV, and summarise at the end.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::common::*;
use mavlink::MavHeader;
use ustar_episode::format::{write_episodes, Episode, EpisodeError, STATE_NAMES};

use super::airframe::{param_value, AirframeError, MixError, Mixer, Params};
use super::assemble::{AssembleConfig, AssembleStats, Assembler, Event, Row};
use super::link::{connect, DecodeStats, Incoming, Link, LinkError, Poll};
use super::score::{percentile, Alert, Prediction, Predictor, Scorer, GROUPS, Z95};

/// Errors that end a session.
#[derive(Debug, thiserror::Error)]
pub enum ShadowError {
    /// Opening or reading a link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The airframe file is unusable.
    #[error(transparent)]
    Airframe(#[from] AirframeError),
    /// The recording could not be written.
    #[error("recording: {0}")]
    Record(#[from] EpisodeError),
    /// The summary or a part file could not be written.
    #[error("{path}: {err}")]
    Io { path: PathBuf, err: std::io::Error },
    /// The predictor's time step is not one the assembler can use.
    #[error("the model's dt is {0} s; the shadow needs a positive dt of at most 1 s")]
    BadDt(f64),
}

/// Settings of a session.
#[derive(Debug, Clone)]
pub struct Config {
    /// Vehicle link address (see [`super::link::Address`]).
    pub connect: String,
    /// Episode CSV to record to (written atomically at the end). Default none.
    pub record: Option<PathBuf>,
    /// Link to republish predictions and alerts on. Default none.
    pub republish: Option<String>,
    /// Stop after this many seconds (wall clock live, recorded clock for `file:`). Default: run to the end / forever.
    pub duration: Option<f64>,
    /// Pace a `file:` recording at its recorded speed. Default false (as fast as possible).
    pub realtime: bool,
    /// PX4 parameters from a TOML file, overriding those read over the link. Default none.
    pub airframe: Option<PathBuf>,
    /// Consecutive steps outside the 95 % interval that raise an alert (0: off). Default 10.
    pub alert_steps: u32,
    /// JSON summary file. Default none.
    pub summary: Option<PathBuf>,
    /// Live refreshing display: `None` decides from whether stdout is a terminal.
    pub tty: Option<bool>,
    /// Silence after which the link counts as lost, seconds. Default 1.0.
    pub silence_s: f64,
    /// Rows between flushes of the recording to part files. Default 500 (10 s).
    pub flush_rows: usize,
    /// Stream rates to request, (message id, Hz). Default: attitude, quaternion, position, servo outputs at 50 Hz, WIND_COV at 10 Hz.
    pub rates: Vec<(u32, f64)>,
    /// Write nothing to stdout but the final summary. Default false.
    pub quiet: bool,
    /// End a live session once the link has been silent this long after data, seconds. Default none.
    pub exit_after_silence: Option<f64>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            connect: String::new(),
            record: None,
            republish: None,
            duration: None,
            realtime: false,
            airframe: None,
            alert_steps: 10,
            summary: None,
            tty: None,
            silence_s: 1.0,
            flush_rows: 500,
            rates: vec![(30, 50.0), (31, 50.0), (32, 50.0), (36, 50.0), (231, 10.0)],
            quiet: false,
            exit_after_silence: None,
        }
    }
}

/// Message ids whose rates are measured and reported.
const TRACKED: [(u32, &str); 6] = [
    (30, "ATTITUDE"),
    (31, "ATTITUDE_QUATERNION"),
    (32, "LOCAL_POSITION_NED"),
    (36, "SERVO_OUTPUT_RAW"),
    (375, "ACTUATOR_OUTPUT_STATUS"),
    (231, "WIND_COV"),
];
/// Rates below which a stream is too slow for a 50 Hz shadow (Hz).
fn needed_rate(id: u32) -> f64 {
    match id {
        30..=32 => 25.0,
        36 | 375 => 10.0,
        231 => 0.5,
        _ => 0.0,
    }
}

fn msg_name(id: u32) -> &'static str {
    TRACKED.iter().find(|(i, _)| *i == id).map(|(_, n)| *n).unwrap_or("?")
}

/// One rate request and what became of it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RateRequest {
    /// Message name.
    pub message: &'static str,
    /// Requested interval, µs.
    pub interval_us: f32,
    /// Times sent.
    pub tries: u32,
    /// COMMAND_ACK result (`MAV_RESULT_*`), or null when none came.
    pub result: Option<String>,
}

/// Measured rate of one message.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Rate {
    /// Messages received.
    pub count: u64,
    /// Mean rate over the session (receive clock), Hz.
    pub mean_hz: f64,
    /// Rate over the last full 5 s window, Hz.
    pub last_window_hz: f64,
}

/// Link-level counts.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LinkSummary {
    /// Decoder counts.
    pub decode: DecodeStats,
    /// Vehicle frames missing from the sequence numbers.
    pub lost_frames: u64,
    /// Vehicle frames that arrived behind a newer sequence number (or twice).
    pub out_of_sequence: u64,
    /// Silences longer than the loss limit.
    pub outages: u64,
    /// Longest silence, seconds.
    pub longest_outage_s: f64,
    /// TCP connects and serial reopens ([`crate::shadow::link::Link::reconnects`]).
    pub reconnects: u64,
    /// Frames that could not be sent.
    pub send_failures: u64,
}

/// The end-of-session summary (also written as JSON with `--summary`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    /// Vehicle link address.
    pub link: String,
    /// Vehicle system and component id.
    pub vehicle: Option<(u8, u8)>,
    /// Wall time of the session, seconds.
    pub wall_s: f64,
    /// Vehicle-clock span covered by rows, seconds.
    pub vehicle_span_s: f64,
    /// Rows assembled.
    pub rows: u64,
    /// One-step predictions scored.
    pub scored_steps: u64,
    /// One-step RMSE per group, model.
    pub model_rmse: BTreeMap<&'static str, Option<f64>>,
    /// One-step RMSE per group, Persistence.
    pub persistence_rmse: BTreeMap<&'static str, Option<f64>>,
    /// PICP(0.95) over all states, for models with intervals.
    pub picp95: Option<f64>,
    /// PICP(0.95) per group.
    pub picp95_by_group: BTreeMap<&'static str, Option<f64>>,
    /// Alerts raised.
    pub alert_count: usize,
    /// The first 100 alerts.
    pub alerts: Vec<Alert>,
    /// Prediction latency, µs: p50, p99, max.
    pub latency_us: BTreeMap<&'static str, Option<f64>>,
    /// Warm-up restarts (gaps, reboots).
    pub history_restarts: u64,
    /// Row assembly counts (gaps, duplicates, reordering, reboots).
    pub assembly: AssembleStats,
    /// Link counts.
    pub link_stats: LinkSummary,
    /// Measured message rates.
    pub rates: BTreeMap<&'static str, Rate>,
    /// Rate requests sent and their answers.
    pub rate_requests: Vec<RateRequest>,
    /// Where the parameters came from and the output mapping used.
    pub controls_mapping: Option<String>,
    /// Parameters known.
    pub params_known: usize,
    /// Source of the controls (`SERVO_OUTPUT_RAW` or `ACTUATOR_OUTPUT_STATUS`).
    pub controls_source: Option<&'static str>,
    /// The episode CSV written.
    pub recorded: Option<PathBuf>,
    /// Rows written to it.
    pub recorded_rows: usize,
    /// Everything worth a warning.
    pub warnings: Vec<String>,
}

const OWN_SYSID: u8 = 245;
const OWN_COMPID: u8 = 191; // MAV_COMP_ID_ONBOARD_COMPUTER

struct Recorder {
    path: PathBuf,
    parts: PathBuf,
    episodes: Vec<Episode>,
    last_tick: Option<i64>,
    flushed: (usize, usize), // (episode index, row index) already in part files
    part_no: usize,
    flush_rows: usize,
    rows_since_flush: usize,
}

fn extra_names() -> Vec<String> {
    STATE_NAMES
        .iter()
        .map(|n| format!("pred_{n}"))
        .chain(STATE_NAMES.iter().map(|n| format!("pred_std_{n}")))
        .collect()
}

impl Recorder {
    fn new(path: &Path, flush_rows: usize) -> Result<Recorder, ShadowError> {
        let mut parts = path.as_os_str().to_owned();
        parts.push(".parts");
        let parts = PathBuf::from(parts);
        if parts.exists() {
            std::fs::remove_dir_all(&parts).map_err(|e| ShadowError::Io { path: parts.clone(), err: e })?;
        }
        std::fs::create_dir_all(&parts).map_err(|e| ShadowError::Io { path: parts.clone(), err: e })?;
        Ok(Recorder { path: path.into(), parts, episodes: Vec::new(), last_tick: None, flushed: (0, 0), part_no: 0, flush_rows: flush_rows.max(1), rows_since_flush: 0 })
    }

    fn push(&mut self, row: &Row, pred: Option<&Prediction>) -> Result<(), ShadowError> {
        if self.last_tick.is_none_or(|k| row.tick != k + 1) || self.episodes.is_empty() {
            let id = self.episodes.len() as i64;
            self.episodes.push(Episode { id, split: "shadow".into(), extra_names: extra_names(), ..Default::default() });
        }
        self.last_tick = Some(row.tick);
        let e = self.episodes.last_mut().unwrap();
        e.t.push(row.t);
        e.controls.push(row.u);
        e.wind.push(row.w);
        e.obs_mask.push(1);
        e.state.push(row.x);
        e.obs.push(row.x);
        let mut extra = [f64::NAN; 24];
        if let Some(p) = pred {
            extra[..12].copy_from_slice(&p.mean);
            if let Some(s) = p.std {
                extra[12..].copy_from_slice(&s);
            }
        }
        e.extra.extend_from_slice(&extra);
        self.rows_since_flush += 1;
        if self.rows_since_flush >= self.flush_rows {
            self.flush_part()?;
        }
        Ok(())
    }

    /// Writes the rows not yet in a part file to the next part (each part a valid episode CSV).
    fn flush_part(&mut self) -> Result<(), ShadowError> {
        let (ei, ri) = self.flushed;
        let mut chunk = Vec::new();
        for (i, e) in self.episodes.iter().enumerate().skip(ei) {
            let from = if i == ei { ri } else { 0 };
            if from >= e.len() {
                continue;
            }
            chunk.push(e.tail(from));
        }
        if !chunk.is_empty() {
            self.part_no += 1;
            write_episodes(&self.parts.join(format!("part-{:06}.csv", self.part_no)), &chunk)?;
        }
        let last = self.episodes.len().saturating_sub(1);
        self.flushed = (last, self.episodes.last().map(|e| e.len()).unwrap_or(0));
        self.rows_since_flush = 0;
        Ok(())
    }

    fn finish(self) -> Result<usize, ShadowError> {
        write_episodes(&self.path, &self.episodes)?;
        std::fs::remove_dir_all(&self.parts).map_err(|e| ShadowError::Io { path: self.parts.clone(), err: e })?;
        Ok(self.episodes.iter().map(|e| e.len()).sum())
    }
}

struct RateMeter {
    count: u64,
    window_count: u64,
    first: Option<f64>,
    last: f64,
    last_window_hz: Option<f64>,
}

/// The live terminal display: refreshing lines on a terminal, a plain line every 10 s otherwise.
struct Display {
    tty: bool,
    quiet: bool,
    height: usize,
    last: Option<Instant>,
}

impl Display {
    fn event(&mut self, out: &mut dyn Write, line: &str) {
        if self.quiet {
            return;
        }
        if self.tty && self.height > 0 {
            let _ = write!(out, "\x1b[{}A\x1b[J", self.height);
            self.height = 0;
        }
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
    }
    fn due(&self) -> bool {
        let every = if self.tty { Duration::from_millis(250) } else { Duration::from_secs(10) };
        !self.quiet && self.last.is_none_or(|l| l.elapsed() >= every)
    }
    fn block(&mut self, out: &mut dyn Write, lines: &[String]) {
        self.last = Some(Instant::now());
        if self.tty {
            if self.height > 0 {
                let _ = write!(out, "\x1b[{}A", self.height);
            }
            for l in lines {
                let _ = writeln!(out, "\x1b[2K{l}");
            }
            self.height = lines.len();
        } else {
            let _ = writeln!(out, "{}", lines.join(" | "));
        }
        let _ = out.flush();
    }
}

struct Session<'a, P: Predictor + ?Sized> {
    cfg: &'a Config,
    predictor: &'a P,
    link: Link,
    republish: Option<Link>,
    params: Params,
    mixer: Option<Mixer>,
    vehicle: Option<(u8, u8)>,
    announced: bool,
    asm: Assembler,
    scorer: Scorer<'a>,
    recorder: Option<Recorder>,
    display: Display,
    warnings: Vec<String>,
    seq: Option<u8>,
    link_sum: LinkSummary,
    rates: BTreeMap<u32, RateMeter>,
    window_start: Option<f64>,
    rate_reported: bool,
    requests: Vec<RateRequest>,
    req_next: usize,
    req_sent_at: Option<Instant>,
    params_requested_at: Option<Instant>,
    param_last_rx: Option<f64>,
    param_read_rounds: u32,
    ctl_source: Option<u32>,
    ctl_last_rx: f64,
    prefer_quat_until: f64,
    last_rx: Option<f64>,
    last_heartbeat: Option<Instant>,
    last_named: Option<Instant>,
    silent_reported: bool,
    first_row_t: Option<f64>,
    last_row_t: Option<f64>,
    republish_seq: u8,
    own_seq: u8,
    started: Instant,
    last_scored_error: Option<[f64; 12]>,
    last_statustext: Option<f64>,
}

/// Runs a session to its end (file end, `duration`, or `stop` set) and returns the summary.
pub fn run<P: Predictor + ?Sized>(cfg: &Config, predictor: &P, out: &mut dyn Write, stop: Arc<AtomicBool>) -> Result<Summary, ShadowError> {
    let dt = predictor.dt();
    if !(dt > 0.0 && dt <= 1.0) {
        return Err(ShadowError::BadDt(dt));
    }
    let mut params = match &cfg.airframe {
        Some(p) => Params::from_toml(p)?,
        None => Params::default(),
    };
    params.list_settled = false;
    let link = connect(&cfg.connect, cfg.realtime)?;
    let republish = match &cfg.republish {
        Some(a) => Some(connect(a, false)?),
        None => None,
    };
    let recorder = match &cfg.record {
        Some(p) => Some(Recorder::new(p, cfg.flush_rows)?),
        None => None,
    };
    let tty = cfg.tty.unwrap_or_else(|| std::io::stdout().is_terminal());
    let mixer = Mixer::new(&params);
    let mut s = Session {
        cfg,
        predictor,
        link,
        republish,
        params,
        mixer,
        vehicle: None,
        announced: false,
        asm: Assembler::new(AssembleConfig { dt, ..Default::default() }),
        scorer: Scorer::new(predictor.history(), cfg.alert_steps).with_stream(predictor.stream()),
        recorder,
        display: Display { tty, quiet: cfg.quiet, height: 0, last: None },
        warnings: Vec::new(),
        seq: None,
        link_sum: LinkSummary::default(),
        rates: BTreeMap::new(),
        window_start: None,
        rate_reported: false,
        requests: cfg
            .rates
            .iter()
            .map(|(id, hz)| RateRequest { message: msg_name(*id), interval_us: (1e6 / hz) as f32, tries: 0, result: None })
            .collect(),
        req_next: 0,
        req_sent_at: None,
        params_requested_at: None,
        param_last_rx: None,
        param_read_rounds: 0,
        ctl_source: None,
        ctl_last_rx: f64::NEG_INFINITY,
        prefer_quat_until: f64::NEG_INFINITY,
        last_rx: None,
        last_heartbeat: None,
        last_named: None,
        silent_reported: false,
        first_row_t: None,
        last_row_t: None,
        republish_seq: 0,
        own_seq: 0,
        started: Instant::now(),
        last_scored_error: None,
        last_statustext: None,
    };
    if let Some(m) = &s.mixer {
        let line = format!("controls mapping (airframe file): {}", m.description);
        s.display.event(out, &line);
    }
    let line = format!(
        "ustar shadow: {} — model history {} rows, dt {} s, intervals {}",
        cfg.connect,
        predictor.history(),
        dt,
        if cfg.alert_steps > 0 { format!("on, alert after {} steps", cfg.alert_steps) } else { "alerts off".into() }
    );
    s.display.event(out, &line);
    s.main_loop(out, &stop)?;
    s.finish(out)
}

impl<P: Predictor + ?Sized> Session<'_, P> {
    fn own_header(&mut self) -> MavHeader {
        self.own_seq = self.own_seq.wrapping_add(1);
        MavHeader { system_id: OWN_SYSID, component_id: OWN_COMPID, sequence: self.own_seq }
    }

    fn main_loop(&mut self, out: &mut dyn Write, stop: &AtomicBool) -> Result<(), ShadowError> {
        let mut file_t0: Option<f64> = None;
        let mut events = Vec::new();
        loop {
            if stop.load(Ordering::Relaxed) {
                self.display.event(out, "stopping (interrupted)");
                break;
            }
            if let Some(d) = self.cfg.duration {
                let elapsed = if self.link.is_file() {
                    match (file_t0, self.last_rx) {
                        (Some(a), Some(b)) => b - a,
                        _ => 0.0,
                    }
                } else {
                    self.started.elapsed().as_secs_f64()
                };
                if elapsed >= d {
                    break;
                }
            }
            if let (Some(limit), Some(l), false) = (self.cfg.exit_after_silence, self.last_rx, self.link.is_file()) {
                if self.rx_now() - l > limit {
                    self.display.event(out, &format!("link silent for {limit} s: ending the session"));
                    break;
                }
            }
            let msgs = match self.link.poll(Duration::from_millis(50))? {
                Poll::End => break,
                Poll::Messages(m) => m,
            };
            for m in msgs {
                if file_t0.is_none() {
                    file_t0 = Some(m.rx_time);
                }
                self.handle(out, m);
            }
            self.asm.drain(&mut events);
            for ev in events.drain(..) {
                self.on_event(out, ev)?;
            }
            self.housekeeping(out);
        }
        // the rows still due at the end
        self.asm.drain(&mut events);
        for ev in events.drain(..) {
            self.on_event(out, ev)?;
        }
        Ok(())
    }

    fn rx_now(&self) -> f64 {
        if self.link.is_file() {
            self.last_rx.unwrap_or(0.0)
        } else {
            self.started.elapsed().as_secs_f64()
        }
    }

    fn handle(&mut self, out: &mut dyn Write, m: Incoming) {
        let rx = m.rx_time;
        if let Some(last) = self.last_rx {
            let silence = rx - last;
            if silence > self.cfg.silence_s {
                self.link_sum.outages += 1;
                self.link_sum.longest_outage_s = self.link_sum.longest_outage_s.max(silence);
                self.display.event(out, &format!("link: {silence:.1} s without data, now receiving again"));
            }
        }
        self.silent_reported = false;
        self.last_rx = Some(if self.last_rx.is_some_and(|l| l > rx) { self.last_rx.unwrap() } else { rx });
        let h = m.header;
        if let Some(MavMessage::HEARTBEAT(hb)) = &m.msg {
            let same = self.vehicle.is_none_or(|v| v == (h.system_id, h.component_id));
            if !self.announced && same && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID {
                self.announced = true;
                self.vehicle = Some((h.system_id, h.component_id));
                let line = format!("vehicle: system {} component {} ({:?}, {:?})", h.system_id, h.component_id, hb.mavtype, hb.autopilot);
                self.display.event(out, &line);
                self.on_vehicle(out);
            }
        }
        // before a heartbeat, take the first sender of attitude as the vehicle
        if self.vehicle.is_none() && matches!(m.msg, Some(MavMessage::ATTITUDE(_) | MavMessage::ATTITUDE_QUATERNION(_) | MavMessage::LOCAL_POSITION_NED(_))) {
            self.vehicle = Some((h.system_id, h.component_id));
        }
        if self.vehicle != Some((h.system_id, h.component_id)) {
            return;
        }
        if let Some(prev) = self.seq {
            let d = h.sequence.wrapping_sub(prev);
            if d == 0 || d > 128 {
                // a duplicate, or a frame that arrives behind a newer one: it was not lost after all
                self.link_sum.out_of_sequence += 1;
                if d > 128 {
                    self.link_sum.lost_frames = self.link_sum.lost_frames.saturating_sub(1);
                }
            } else {
                self.link_sum.lost_frames += (d - 1) as u64;
                self.seq = Some(h.sequence);
            }
        } else {
            self.seq = Some(h.sequence);
        }
        let Some(msg) = m.msg else { return };
        let id = mavlink::Message::message_id(&msg);
        if TRACKED.iter().any(|(i, _)| *i == id) {
            let r = self.rates.entry(id).or_insert(RateMeter { count: 0, window_count: 0, first: None, last: rx, last_window_hz: None });
            r.count += 1;
            r.window_count += 1;
            r.first.get_or_insert(rx);
            r.last = rx;
        }
        let t_ref = self.asm.vehicle_time().unwrap_or(0.0);
        match &msg {
            MavMessage::ATTITUDE_QUATERNION(a) => {
                let t = a.time_boot_ms as f64 * 1e-3;
                self.prefer_quat_until = rx + 1.0;
                self.asm.add_attitude(t, [a.q1 as f64, a.q2 as f64, a.q3 as f64, a.q4 as f64], [a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64]);
            }
            MavMessage::ATTITUDE(a) if rx > self.prefer_quat_until => {
                let t = a.time_boot_ms as f64 * 1e-3;
                let q = ustar_episode::frames::euler_to_quat([a.roll as f64, a.pitch as f64, a.yaw as f64]);
                self.asm.add_attitude(t, q, [a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64]);
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                let t = p.time_boot_ms as f64 * 1e-3;
                self.asm.add_position(t, [p.x as f64, p.y as f64, p.z as f64], [p.vx as f64, p.vy as f64, p.vz as f64]);
            }
            MavMessage::SERVO_OUTPUT_RAW(s) if s.port == 0 && self.use_controls(36, rx) => {
                // time_usec is a u32 of µs since boot: unwrap it next to the state clock
                let wrap = 4294.967296;
                let mut t = s.time_usec as f64 * 1e-6;
                t += ((t_ref - t) / wrap).round() * wrap;
                let pwm = [
                    s.servo1_raw, s.servo2_raw, s.servo3_raw, s.servo4_raw, s.servo5_raw, s.servo6_raw, s.servo7_raw, s.servo8_raw,
                    s.servo9_raw, s.servo10_raw, s.servo11_raw, s.servo12_raw, s.servo13_raw, s.servo14_raw, s.servo15_raw, s.servo16_raw,
                ]
                .map(|v| v as f64);
                self.controls(t, &pwm);
            }
            MavMessage::ACTUATOR_OUTPUT_STATUS(a) if self.use_controls(375, rx) => {
                let t = a.time_usec as f64 * 1e-6;
                let pwm: Vec<f64> = (0..32).map(|i| if a.active & (1 << i) != 0 || a.active == 0 { a.actuator[i] as f64 } else { 0.0 }).collect();
                self.controls(t, &pwm);
            }
            MavMessage::WIND_COV(w) => {
                let t = w.time_usec as f64 * 1e-6;
                self.asm.add_wind(t, [w.wind_x as f64, w.wind_y as f64, w.wind_z as f64]);
            }
            MavMessage::PARAM_VALUE(p) => {
                let (name, v) = param_value(p);
                self.params.set_from_link(&name, v, p.param_index, p.param_count);
                self.param_last_rx = Some(rx);
                self.try_mixer(out);
            }
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                // requests go one at a time, so an ACK answers the one in flight
                if let Some(r) = self.requests.get_mut(self.req_next) {
                    if r.tries > 0 && r.result.is_none() {
                        r.result = Some(format!("{:?}", a.result));
                        self.req_next += 1;
                        self.req_sent_at = None;
                        if self.req_next == self.requests.len() {
                            self.window_start = None; // measure rates from here
                            for r in self.rates.values_mut() {
                                r.window_count = 0;
                            }
                        }
                    }
                }
            }
            _ => {}
        }
    }

    /// Locks the control source to the first one seen; switches when it has been silent for 1 s.
    fn use_controls(&mut self, id: u32, rx: f64) -> bool {
        match self.ctl_source {
            Some(s) if s == id => {
                self.ctl_last_rx = rx;
                true
            }
            Some(_) if rx - self.ctl_last_rx < 1.0 => false,
            _ => {
                self.ctl_source = Some(id);
                self.ctl_last_rx = rx;
                true
            }
        }
    }

    fn controls(&mut self, t: f64, pwm: &[f64]) {
        let Some(m) = &self.mixer else { return };
        match m.controls(pwm) {
            Ok(u) => self.asm.add_controls(t, Some(u)),
            Err(MixError::Disarmed) => self.asm.add_controls(t, None),
            Err(MixError::ChannelMissing) => {}
        }
    }

    fn try_mixer(&mut self, out: &mut dyn Write) {
        if self.mixer.is_none() && self.params.complete() {
            if let Some(m) = Mixer::new(&self.params) {
                let line = format!("controls mapping ({} parameters): {}", self.params.len(), m.description);
                self.display.event(out, &line);
                self.mixer = Some(m);
            }
        }
    }

    fn on_vehicle(&mut self, out: &mut dyn Write) {
        if self.link.is_file() {
            return;
        }
        let (sys, comp) = self.vehicle.unwrap();
        let h = self.own_header();
        self.link.send(h, &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: sys, target_component: comp }));
        self.params_requested_at = Some(Instant::now());
        self.display.event(out, "requested the parameter list and message intervals");
    }

    fn housekeeping(&mut self, out: &mut dyn Write) {
        let live = !self.link.is_file();
        // own heartbeat, 1 Hz, on both links
        if live && self.last_heartbeat.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            self.last_heartbeat = Some(Instant::now());
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            });
            let h = self.own_header();
            self.link.send(h, &hb);
            self.send_republish(&hb);
        }
        // rate requests, one at a time, 3 tries of 1 s each
        if let (true, Some((sys, comp))) = (live, self.vehicle) {
            if let Some(r) = self.requests.get_mut(self.req_next) {
                let due = self.req_sent_at.is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
                if due {
                    if r.tries >= 3 {
                        let line = format!("rate request for {} got no COMMAND_ACK after 3 tries", r.message);
                        self.req_next += 1;
                        self.req_sent_at = None;
                        self.warnings.push(line.clone());
                        self.display.event(out, &line);
                    } else {
                        r.tries += 1;
                        let id = TRACKED.iter().find(|(_, n)| *n == r.message).map(|(i, _)| *i).unwrap_or(0);
                        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                            param1: id as f32,
                            param2: r.interval_us,
                            param3: 0.0,
                            param4: 0.0,
                            param5: 0.0,
                            param6: 0.0,
                            param7: 0.0,
                            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                            target_system: sys,
                            target_component: comp,
                            confirmation: (r.tries - 1) as u8,
                        });
                        self.req_sent_at = Some(Instant::now());
                        let h = self.own_header();
                        self.link.send(h, &cmd);
                    }
                }
            }
            // parameters: after the list stalls for 2 s, read the missing ones by name
            if self.mixer.is_none() {
                if let Some(t0) = self.params_requested_at {
                    let stalled = t0.elapsed() >= Duration::from_secs(2)
                        && self.param_last_rx.is_none_or(|t| self.rx_now() - t >= 2.0);
                    if stalled {
                        if self.param_read_rounds < 3 {
                            self.param_read_rounds += 1;
                            self.params_requested_at = Some(Instant::now());
                            for name in self.params.missing() {
                                if name.ends_with('n') {
                                    for n in 1..=8 {
                                        self.read_param(sys, comp, &format!("PWM_MAIN_FUNC{n}"));
                                    }
                                } else {
                                    self.read_param(sys, comp, &name);
                                }
                            }
                            if self.params.missing().is_empty() {
                                self.params.list_settled = true;
                                self.try_mixer(out);
                            }
                        } else if !self.params.list_settled {
                            self.params.list_settled = true;
                            self.try_mixer(out);
                            if self.mixer.is_none() {
                                let line = format!(
                                    "parameters {:?} did not arrive: controls cannot be normalised; pass --airframe FILE.toml",
                                    self.params.missing()
                                );
                                self.warnings.push(line.clone());
                                self.display.event(out, &line);
                            }
                        }
                    }
                }
            }
        }
        if !live && self.mixer.is_none() && !self.params.list_settled {
            // a recording: the list is in it or it is not; settle 3 s after the last value
            if let (Some(t), Some(now)) = (self.param_last_rx, self.last_rx) {
                if now - t >= 3.0 {
                    self.params.list_settled = true;
                    self.try_mixer(out);
                }
            }
        }
        // link silence (live)
        if live && !self.silent_reported {
            if let Some(l) = self.last_rx {
                if self.rx_now() - l > self.cfg.silence_s {
                    self.silent_reported = true;
                    let line = format!("link: no data for {:.1} s", self.rx_now() - l);
                    self.display.event(out, &line);
                }
            }
        }
        // rate windows of 5 s on the receive clock
        let now = self.rx_now();
        let ws = *self.window_start.get_or_insert(now);
        if now - ws >= 5.0 {
            for r in self.rates.values_mut() {
                r.last_window_hz = Some(r.window_count as f64 / (now - ws));
                r.window_count = 0;
            }
            self.window_start = Some(now);
            let requests_done = self.req_next >= self.requests.len();
            if !self.link.is_file() && !self.rate_reported && requests_done && !self.rates.is_empty() {
                self.report_rates(out);
            }
        }
        if self.display.due() {
            let lines = self.status_lines();
            self.display.block(out, &lines);
        }
        if let Some(rl) = &self.republish {
            let _ = rl;
            if self.last_named.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                self.last_named = Some(Instant::now());
                let tb = (self.last_row_t.unwrap_or(0.0) * 1e3) as u32;
                for (name, sums) in [("rmse_mdl", self.scorer.model.clone()), ("rmse_pers", self.scorer.persistence.clone())] {
                    if let Some(v) = sums.group_rmse(0..12) {
                        let m = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA { time_boot_ms: tb, value: v as f32, name: name.into() });
                        self.send_republish(&m);
                    }
                }
            }
        }
    }

    fn read_param(&mut self, sys: u8, comp: u8, name: &str) {
        let h = self.own_header();
        let m = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA { param_index: -1, target_system: sys, target_component: comp, param_id: name.into() });
        self.link.send(h, &m);
    }

    fn report_rates(&mut self, out: &mut dyn Write) {
        let mut parts = Vec::new();
        let mut slow = Vec::new();
        let label = if self.rate_reported || self.link.is_file() { "session mean" } else { "last 5 s" };
        self.rate_reported = true;
        for (id, name) in TRACKED {
            let hz = self.rates.get(&id).and_then(|r| r.last_window_hz).unwrap_or(0.0);
            parts.push(format!("{name} {hz:.1}"));
            let optional = (id == 375 && self.ctl_source != Some(375)) || (id == 36 && self.ctl_source == Some(375)) || (id == 30 && self.rates.contains_key(&31));
            if !optional && hz < 0.9 * needed_rate(id) {
                slow.push(format!("{name} {hz:.1} Hz (needs {} Hz)", needed_rate(id)));
            }
        }
        self.display.event(out, &format!("rates received ({label}, Hz): {}", parts.join(", ")));
        if !slow.is_empty() {
            let line = format!(
                "streams too slow for a 50 Hz shadow: {}. PX4's defaults on a ground-station (NORMAL) link are ATTITUDE 15, LOCAL_POSITION_NED 1, SERVO_OUTPUT_RAW 1, WIND_COV 0.5 Hz; WIND_COV starts only once PX4's wind estimator runs (after arming). If the rate requests were not honoured, use an ONBOARD link or raise the rates on the vehicle (`mavlink stream -r 50 -s LOCAL_POSITION_NED ...`)",
                slow.join(", ")
            );
            self.warnings.push(line.clone());
            self.display.event(out, &line);
        }
    }

    fn send_republish(&mut self, m: &MavMessage) {
        if let Some(l) = &mut self.republish {
            self.republish_seq = self.republish_seq.wrapping_add(1);
            let sys = self.vehicle.map(|v| v.0).unwrap_or(OWN_SYSID);
            l.send(MavHeader { system_id: sys, component_id: OWN_COMPID, sequence: self.republish_seq }, m);
        }
    }

    fn on_event(&mut self, out: &mut dyn Write, ev: Event) -> Result<(), ShadowError> {
        match ev {
            Event::Row(row) => {
                self.first_row_t.get_or_insert(row.t);
                self.last_row_t = Some(row.t);
                let step = self.scorer.push(&row, self.predictor);
                if let Some(e) = step.error {
                    self.last_scored_error = Some(e);
                }
                if let Some(r) = &mut self.recorder {
                    r.push(&row, step.predicted.as_ref())?;
                }
                for a in &step.alerts {
                    // print the first 20 alerts, then every 50th; STATUSTEXT at most once a second
                    let n = self.scorer.alerts.len();
                    if n <= 20 || n.is_multiple_of(50) {
                        let more = if n == 20 { " (further alerts: every 50th shown)" } else { "" };
                        let line = format!("{a} [alert {n}]{more}");
                        self.display.event(out, &line);
                    }
                    if self.last_statustext.is_some_and(|t| row.t - t < 1.0 && row.t >= t) {
                        continue;
                    }
                    self.last_statustext = Some(row.t);
                    let text = format!("ustar: {} out of 95% for {} steps", a.state, a.steps);
                    let m = MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity: MavSeverity::MAV_SEVERITY_WARNING, text: text.as_str().into(), id: 0, chunk_seq: 0 });
                    self.send_republish(&m);
                }
                if let (Some(p), true) = (step.next, self.republish.is_some()) {
                    let mut data = [f32::NAN; 58];
                    for j in 0..12 {
                        data[j] = p.mean[j] as f32;
                        if let Some(s) = p.std {
                            data[12 + j] = (Z95 * s[j]) as f32;
                        }
                        if let Some(e) = self.last_scored_error {
                            data[24 + j] = e[j] as f32;
                        }
                    }
                    data[36] = self.scorer.model.group_rmse(0..12).unwrap_or(f64::NAN) as f32;
                    data[37] = self.scorer.persistence.group_rmse(0..12).unwrap_or(f64::NAN) as f32;
                    let m = MavMessage::DEBUG_FLOAT_ARRAY(DEBUG_FLOAT_ARRAY_DATA {
                        time_usec: ((row.t + self.predictor.dt()) * 1e6) as u64,
                        array_id: 0,
                        name: "ustar_pred".into(),
                        data,
                    });
                    self.send_republish(&m);
                }
            }
            Event::Gap { t_from, rows, reason } => {
                let line = format!("gap: {rows} row(s) from t={t_from:.2} s missing ({reason}); warm-up restarts");
                self.display.event(out, &line);
                self.scorer.break_history();
            }
            Event::Reboot { t_from, t_to } => {
                let line = format!("vehicle clock went back from {t_from:.2} s to {t_to:.2} s: reboot; warm-up restarts, stream rates requested again");
                self.display.event(out, &line);
                self.scorer.break_history();
                // a rebooted PX4 is back at its default rates
                for r in &mut self.requests {
                    r.tries = 0;
                    r.result = None;
                }
                self.req_next = 0;
                self.req_sent_at = None;
            }
        }
        Ok(())
    }

    fn status_lines(&self) -> Vec<String> {
        let fmt = |v: Option<f64>| v.map(|x| format!("{x:9.4}")).unwrap_or_else(|| "        -".into());
        let mut lines = vec![format!(
            "t={} s  rows {}  scored {}  warm {}/{}  gaps {} ({} rows)  reboots {}  lost {}  malformed {}",
            self.last_row_t.map(|t| format!("{t:.2}")).unwrap_or_else(|| "-".into()),
            self.asm.stats.rows,
            self.scorer.model.n,
            self.scorer.warm(),
            self.predictor.history(),
            self.asm.stats.gaps,
            self.asm.stats.missing_rows,
            self.asm.stats.reboots,
            self.link_sum.lost_frames,
            self.link.stats().malformed,
        )];
        if self.display.tty {
            lines.push(format!("{:<14} {:>9} {:>9}", "one-step RMSE", "model", "persist."));
            for (name, r) in GROUPS {
                lines.push(format!("{:<14} {} {}", name, fmt(self.scorer.model.group_rmse(r.clone())), fmt(self.scorer.persistence.group_rmse(r))));
            }
            lines.push(format!(
                "PICP95 {}  alerts {}",
                self.scorer.picp95().map(|p| format!("{p:.3}")).unwrap_or_else(|| "-".into()),
                self.scorer.alerts.len()
            ));
        } else {
            lines.push(format!(
                "RMSE all: model {} persistence {}",
                fmt(self.scorer.model.group_rmse(0..12)).trim(),
                fmt(self.scorer.persistence.group_rmse(0..12)).trim()
            ));
        }
        lines
    }

    fn finish(mut self, out: &mut dyn Write) -> Result<Summary, ShadowError> {
        if !self.rate_reported && !self.rates.is_empty() {
            // a recording or a short session: report the mean rates over the session
            for r in self.rates.values_mut() {
                let span = r.last - r.first.unwrap_or(r.last);
                r.last_window_hz = Some(if span > 0.0 { (r.count.saturating_sub(1)) as f64 / span } else { 0.0 });
            }
            self.report_rates(out);
        }
        if self.mixer.is_none() {
            let w = format!("no controls mapping: parameters {:?} missing (pass --airframe FILE.toml)", self.params.missing());
            self.warnings.push(w);
        }
        if self.predictor_has_no_intervals() {
            self.warnings.push("the model has no log-variance head: no intervals, no alerts".into());
        }
        self.link_sum.decode = self.link.stats().clone();
        self.link_sum.reconnects = self.link.reconnects;
        self.link_sum.send_failures = self.link.send_failures;
        let mut recorded_rows = 0;
        let recorded = self.cfg.record.clone();
        if let Some(r) = self.recorder.take() {
            recorded_rows = r.finish()?;
        }
        let lat = &self.scorer.latencies_us;
        let mut latency = BTreeMap::new();
        latency.insert("p50", percentile(lat, 50.0));
        latency.insert("p99", percentile(lat, 99.0));
        latency.insert("max", lat.iter().copied().reduce(f64::max));
        let mut picp_g = BTreeMap::new();
        for (name, r) in GROUPS {
            let inside: u64 = self.scorer.inside95[r.clone()].iter().sum();
            let n = self.scorer.with_interval * r.len() as u64;
            picp_g.insert(name, (n > 0).then(|| inside as f64 / n as f64));
        }
        let rates = TRACKED
            .iter()
            .filter_map(|(id, name)| {
                let r = self.rates.get(id)?;
                let span = r.last - r.first.unwrap_or(r.last);
                Some((*name, Rate { count: r.count, mean_hz: if span > 0.0 { (r.count - 1) as f64 / span } else { 0.0 }, last_window_hz: r.last_window_hz.unwrap_or(0.0) }))
            })
            .collect();
        let summary = Summary {
            link: self.cfg.connect.clone(),
            vehicle: self.vehicle,
            wall_s: self.started.elapsed().as_secs_f64(),
            vehicle_span_s: match (self.first_row_t, self.last_row_t) {
                (Some(a), Some(b)) => b - a,
                _ => 0.0,
            },
            rows: self.asm.stats.rows,
            scored_steps: self.scorer.model.n,
            model_rmse: self.scorer.model.groups().into_iter().collect(),
            persistence_rmse: self.scorer.persistence.groups().into_iter().collect(),
            picp95: self.scorer.picp95(),
            picp95_by_group: picp_g,
            alert_count: self.scorer.alerts.len(),
            alerts: self.scorer.alerts.iter().take(100).cloned().collect(),
            latency_us: latency,
            history_restarts: self.scorer.history_restarts,
            assembly: self.asm.stats.clone(),
            link_stats: self.link_sum.clone(),
            rates,
            rate_requests: if self.link.is_file() { Vec::new() } else { self.requests.clone() },
            controls_mapping: self.mixer.as_ref().map(|m| m.description.clone()),
            params_known: self.params.len(),
            controls_source: self.ctl_source.map(msg_name),
            recorded,
            recorded_rows,
            warnings: self.warnings.clone(),
        };
        if self.display.tty && self.display.height > 0 {
            self.display.height = 0;
        }
        if let Some(p) = &self.cfg.summary {
            let text = serde_json::to_string_pretty(&summary).expect("summary serialises");
            let tmp = p.with_extension("json.tmp");
            std::fs::write(&tmp, text).map_err(|e| ShadowError::Io { path: tmp.clone(), err: e })?;
            std::fs::rename(&tmp, p).map_err(|e| ShadowError::Io { path: p.clone(), err: e })?;
        }
        Ok(summary)
    }

    fn predictor_has_no_intervals(&self) -> bool {
        self.scorer.model.n > 0 && self.scorer.with_interval == 0
    }
}

/// Prints the final summary in plain text.
pub fn print_summary(s: &Summary, out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(out, "== ustar shadow summary: {}", s.link)?;
    writeln!(
        out,
        "rows {} over {:.1} s of vehicle time, {} one-step predictions scored, wall {:.1} s",
        s.rows, s.vehicle_span_s, s.scored_steps, s.wall_s
    )?;
    writeln!(out, "{:<14} {:>10} {:>12}", "one-step RMSE", "model", "persistence")?;
    for (name, _) in GROUPS {
        let f = |m: &BTreeMap<&str, Option<f64>>| m.get(name).copied().flatten().map(|v| format!("{v:.5}")).unwrap_or_else(|| "-".into());
        writeln!(out, "{:<14} {:>10} {:>12}", name, f(&s.model_rmse), f(&s.persistence_rmse))?;
    }
    let o = |v: Option<f64>, d: usize| v.map(|x| format!("{x:.d$}")).unwrap_or_else(|| "-".into());
    writeln!(out, "PICP95 {}  alerts {}  warm-up restarts {}", o(s.picp95, 3), s.alert_count, s.history_restarts)?;
    writeln!(
        out,
        "latency µs: p50 {} p99 {} max {}",
        o(s.latency_us["p50"], 1),
        o(s.latency_us["p99"], 1),
        o(s.latency_us["max"], 1)
    )?;
    let a = &s.assembly;
    let l = &s.link_stats;
    writeln!(
        out,
        "gaps {} ({} rows: state {}, controls {}, disarmed {}, wind {}), reboots {}, duplicates {}, reordered {}, late {}",
        a.gaps, a.missing_rows, a.missing_state, a.missing_controls, a.missing_disarmed, a.missing_wind, a.reboots, a.duplicates, a.reordered, a.late
    )?;
    writeln!(
        out,
        "link: frames {}, lost {}, out of sequence {}, malformed {}, unknown id {}, outages {} (longest {:.1} s)",
        l.decode.frames, l.lost_frames, l.out_of_sequence, l.decode.malformed, l.decode.unknown_id, l.outages, l.longest_outage_s
    )?;
    if let Some(r) = &s.recorded {
        writeln!(out, "recorded {} rows to {}", s.recorded_rows, r.display())?;
    }
    for w in &s.warnings {
        writeln!(out, "warning: {w}")?;
    }
    Ok(())
}
