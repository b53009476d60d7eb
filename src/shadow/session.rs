//! One shadow session, the loop that runs it: poll the vehicle link, hand each message to
//! the vehicle protocol (`vehicle`) and to the measurements (`ingest`), turn the
//! assembler's rows into predictions and scores, then show (`display`), alert, republish
//! (`republish`) and record (`recorder`) them; at the end, the [`Summary`].

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ustar_episode::format::EpisodeError;

use super::airframe::Params;
use super::assemble::{AssembleConfig, Assembler, Event};
use super::display::{Display, Status};
use super::ingest::Ingest;
use super::link::{connect, Incoming, Link, LinkError, Poll};
use super::recorder::Recorder;
use super::republish::Republisher;
use super::score::{Predictor, Scorer};
use super::summary::{latency_us, picp95_by_group};
pub use super::summary::{LinkSummary, Rate, RateRequest, Summary};
use super::vehicle::{default_rates, msg_name, Vehicle};

/// Errors that end a session.
#[derive(Debug, thiserror::Error)]
pub enum ShadowError {
    /// Opening or reading a link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The recording could not be written.
    #[error("recording: {0}")]
    Record(#[from] EpisodeError),
    /// The summary or a part file could not be written.
    #[error("{path}: {err}")]
    Io { path: PathBuf, err: std::io::Error },
    /// The predictor's time step is not one the assembler can use.
    #[error("the model's dt is {0} s; the shadow needs a positive dt of at most 1 s")]
    BadDt(f64),
    /// The model's time step is not the shadow's 50 Hz assembly grid.
    #[error("the model card's dt is {model} s but the shadow assembles rows every {grid} s (50 Hz, the rate it requests and the importer's grid): a model trained at another rate would be fed rows at the wrong interval (relative tolerance {tol:e})")]
    DtMismatch { model: f64, grid: f64, tol: f64 },
}

/// Checks the model's time step against the shadow's assembly grid
/// (`ustar_episode::format::DT`, 50 Hz): both values in the error.
pub fn check_model_dt(dt: f64) -> Result<(), ShadowError> {
    if !(dt > 0.0 && dt <= 1.0) {
        return Err(ShadowError::BadDt(dt));
    }
    // the rule `ustar replay` applies to a card's dt against the data
    let grid = ustar_episode::format::DT;
    ustar_episode::check_dt(dt, grid).map_err(|_| ShadowError::DtMismatch {
        model: dt,
        grid,
        tol: ustar_episode::DT_MATCH_REL_TOLERANCE,
    })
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
    /// Airframe file (`docs/airframe-format.md`): its `[params]` override those read over the
    /// link, its `[[servo]]` / `[throttle]` the layout. Default none.
    pub airframe: Option<ustar_airframe::AirframeFile>,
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
    /// Write the collected CA_* / PWM_MAIN_* parameters as an airframe file here. Default none.
    pub write_airframe: Option<PathBuf>,
    /// Only this system can be the vehicle. Default none: the first sender of attitude,
    /// position or outputs.
    pub target_system: Option<u8>,
    /// Only this component can be the vehicle. Default none.
    pub target_component: Option<u8>,
    /// Calibrated / adaptive intervals and the shift monitor. Default none.
    pub intervals: Option<super::intervals::IntervalConfig>,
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
            rates: default_rates(),
            quiet: false,
            exit_after_silence: None,
            write_airframe: None,
            target_system: None,
            target_component: None,
            intervals: None,
        }
    }
}

struct Session<'a, P: Predictor + ?Sized> {
    cfg: &'a Config,
    predictor: &'a P,
    link: Link,
    vehicle: Vehicle,
    ingest: Ingest,
    asm: Assembler,
    scorer: Scorer<'a>,
    republish: Option<Republisher>,
    recorder: Option<Recorder>,
    display: Display<'a>,
    first_row_t: Option<f64>,
    last_row_t: Option<f64>,
    started: Instant,
    alert_lines: super::alerts::AlertLines,
}

/// Runs a session to its end (file end, `duration`, or `stop` set) and returns the summary.
pub fn run<P: Predictor + ?Sized>(
    cfg: &Config,
    predictor: &P,
    out: &mut dyn Write,
    stop: Arc<AtomicBool>,
) -> Result<Summary, ShadowError> {
    let dt = predictor.dt();
    check_model_dt(dt)?;
    let params = match &cfg.airframe {
        Some(f) => Params::from_file(f.clone()),
        None => Params::default(),
    };
    let link = connect(&cfg.connect, cfg.realtime)?;
    let republish = match &cfg.republish {
        Some(a) => Some(Republisher::open(a)?),
        None => None,
    };
    let recorder = match &cfg.record {
        Some(p) => Some(Recorder::new(p, cfg.flush_rows)?),
        None => None,
    };
    let tty = cfg.tty.unwrap_or_else(|| std::io::stdout().is_terminal());
    let mut s = Session {
        cfg,
        predictor,
        link,
        vehicle: Vehicle::new(params, &cfg.rates)
            .with_target(cfg.target_system, cfg.target_component),
        ingest: Ingest::default(),
        asm: Assembler::new(AssembleConfig {
            dt,
            ..Default::default()
        }),
        scorer: Scorer::new(predictor.history(), cfg.alert_steps)
            .with_stream(predictor.stream())
            .with_intervals(
                cfg.intervals
                    .clone()
                    .map(super::intervals::LiveIntervals::new),
            ),
        republish,
        recorder,
        display: Display::new(out, tty, cfg.quiet),
        first_row_t: None,
        last_row_t: None,
        started: Instant::now(),
        alert_lines: Default::default(),
    };
    if let Some(m) = s.vehicle.mixer() {
        let line = format!("controls mapping (airframe file): {}", m.description);
        s.display.event(&line);
    }
    let line = format!(
        "ustar shadow: {} — model history {} rows, dt {} s, intervals {}",
        cfg.connect,
        predictor.history(),
        dt,
        if cfg.alert_steps > 0 {
            format!("on, alert after {} steps", cfg.alert_steps)
        } else {
            "alerts off".into()
        }
    );
    s.display.event(&line);
    s.main_loop(&stop)?;
    s.finish()
}

impl<P: Predictor + ?Sized> Session<'_, P> {
    fn main_loop(&mut self, stop: &AtomicBool) -> Result<(), ShadowError> {
        let mut file_t0: Option<f64> = None;
        let mut events = Vec::new();
        loop {
            if stop.load(Ordering::Relaxed) {
                self.display.event("stopping (interrupted)");
                break;
            }
            if let Some(d) = self.cfg.duration {
                let elapsed = if self.link.is_file() {
                    match (file_t0, self.ingest.last_rx()) {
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
            // silence counts from the last frame, or from the start when none came yet
            if let (Some(limit), false) = (self.cfg.exit_after_silence, self.link.is_file()) {
                let l = self.ingest.last_rx().unwrap_or(0.0);
                if self.rx_now() - l > limit {
                    self.display
                        .event(&format!("link silent for {limit} s: ending the session"));
                    break;
                }
            }
            let msgs = match self.link.poll(Duration::from_millis(50))? {
                Poll::End => break,
                Poll::Messages(m) => m,
            };
            for m in msgs {
                file_t0.get_or_insert(m.rx_time);
                self.handle(m);
            }
            self.asm.drain(&mut events);
            for ev in events.drain(..) {
                self.on_event(ev)?;
            }
            self.housekeeping();
        }
        // the rows still due at the end
        self.asm.drain(&mut events);
        for ev in events.drain(..) {
            self.on_event(ev)?;
        }
        Ok(())
    }

    /// Now on the receive clock: the last receive time for a recording, else the wall clock.
    fn rx_now(&self) -> f64 {
        if self.link.is_file() {
            self.ingest.last_rx().unwrap_or(0.0)
        } else {
            self.started.elapsed().as_secs_f64()
        }
    }

    fn handle(&mut self, m: Incoming) {
        let rx = m.rx_time;
        self.ingest
            .arrival(rx, self.cfg.silence_s, &mut self.display);
        if !self.vehicle.accept(&m, &mut self.link, &mut self.display) {
            return;
        }
        self.ingest.sequence(m.header.sequence);
        let Some(msg) = m.msg else { return };
        self.vehicle.count(&msg, rx);
        self.ingest
            .measure(&msg, rx, &mut self.asm, self.vehicle.mixer());
        self.vehicle.answer(&msg, rx, &mut self.display);
    }

    fn on_event(&mut self, ev: Event) -> Result<(), ShadowError> {
        match ev {
            Event::Row(row) => {
                self.first_row_t.get_or_insert(row.t);
                self.last_row_t = Some(row.t);
                let step = self.scorer.push(&row, self.predictor);
                let vehicle = self.vehicle.id();
                if let Some(r) = &mut self.republish {
                    r.scored(step.error);
                }
                if let Some(r) = &mut self.recorder {
                    r.push(&row, step.predicted.as_ref())?;
                }
                for a in &step.alerts {
                    // at most one console line per state per ALERT_LINE_S, with a count
                    let n = self.scorer.alerts.len();
                    if let Some(line) = self.alert_lines.line(a, n) {
                        self.display.event(&line);
                    }
                    if let Some(r) = &mut self.republish {
                        r.alert(vehicle, a, row.t);
                    }
                }
                if let Some(a) = &step.shift {
                    self.display.event(&format!(
                        "SHIFT t={:.2} s: the 95 % interval missed {:.1} % of the last {:.0} s (nominal 5 %): the model may no longer fit this flight",
                        a.t,
                        a.miss_rate * 100.0,
                        a.window_s
                    ));
                    if let Some(r) = &mut self.republish {
                        r.shift_alert(vehicle, a);
                    }
                }
                if let (Some(p), Some(r)) = (&step.next, &mut self.republish) {
                    r.prediction(vehicle, p, row.t + self.predictor.dt(), &self.scorer);
                }
            }
            Event::Gap {
                t_from,
                rows,
                reason,
            } => {
                self.display.event(&format!(
                    "gap: {rows} row(s) from t={t_from:.2} s missing ({reason}); warm-up restarts"
                ));
                self.scorer.break_history();
            }
            Event::Reboot { t_from, t_to } => {
                self.display.event(&format!(
                    "vehicle clock went back from {t_from:.2} s to {t_to:.2} s: reboot; warm-up restarts, stream rates requested again"
                ));
                self.scorer.break_history();
                self.vehicle.rerequest_rates();
            }
        }
        Ok(())
    }

    fn housekeeping(&mut self) {
        let live = !self.link.is_file();
        let now = self.rx_now();
        if let Some(hb) = self.vehicle.heartbeat(&mut self.link) {
            if let Some(r) = &mut self.republish {
                r.send(self.vehicle.id(), &hb);
            }
        }
        self.vehicle
            .requests(&mut self.link, now, &mut self.display);
        if live {
            self.ingest
                .silence(now, self.cfg.silence_s, &mut self.display);
        }
        self.vehicle
            .rate_window(now, !live, self.ingest.controls_source(), &mut self.display);
        if self.display.due() {
            let status = Status {
                last_row_t: self.last_row_t,
                assembly: &self.asm.stats,
                scorer: &self.scorer,
                history: self.predictor.history(),
                lost_frames: self.ingest.health.lost_frames,
                malformed: self.link.stats().malformed,
                waiting: self.waiting_for(),
            };
            self.display.status(&status);
        }
        if let Some(r) = &mut self.republish {
            r.scores(self.vehicle.id(), self.last_row_t, &self.scorer);
        }
    }

    /// What the session waits for before it can score, in the order a user would check
    /// (the live twin of `summary::failure_reason`); `None` once steps are being scored.
    fn waiting_for(&self) -> Option<String> {
        if self.scorer.model.n > 0 && self.scorer.warm() >= self.predictor.history() {
            return None;
        }
        let a = &self.asm.stats;
        Some(if self.link.stats().frames == 0 {
            format!("no MAVLink frames yet on {}", self.cfg.connect)
        } else if self.vehicle.id().is_none() {
            "no vehicle yet (a sender of attitude, position or outputs)".into()
        } else if self.vehicle.mixer().is_none() {
            format!(
                "no controls mapping: parameters {} missing (--airframe FILE)",
                self.vehicle.params_missing().join(", ")
            )
        } else if a.rows == 0 && a.missing_disarmed > 0 {
            "the vehicle is disarmed: no controls to predict from".into()
        } else if a.rows == 0 {
            "no complete 50 Hz row yet (state, controls and wind)".into()
        } else {
            format!(
                "model warm-up, {}/{} rows",
                self.scorer.warm(),
                self.predictor.history()
            )
        })
    }

    fn finish(mut self) -> Result<Summary, ShadowError> {
        let file = self.link.is_file();
        self.vehicle
            .report_session_rates(file, self.ingest.controls_source(), &mut self.display);
        if self.vehicle.mixer().is_none() {
            let w = format!(
                "no controls mapping: parameters {:?} missing (pass --airframe FILE.toml)",
                self.vehicle.params_missing()
            );
            self.display.warnings.push(w);
        }
        if self.scorer.model.n > 0 && self.scorer.with_interval == 0 {
            self.display
                .warnings
                .push("the model has no log-variance head: no intervals, no alerts".into());
        }
        let link_stats = LinkSummary {
            decode: self.link.stats().clone(),
            reconnects: self.link.reconnects,
            send_failures: self.link.send_failures,
            ..self.ingest.health.clone()
        };
        let recorded_rows = match self.recorder.take() {
            Some(r) => r.finish()?,
            None => 0,
        };
        let summary = Summary {
            link: self.cfg.connect.clone(),
            vehicle: self.vehicle.id(),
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
            picp95_by_group: picp95_by_group(&self.scorer),
            intervals: self.scorer.intervals.as_ref().map(|li| li.summary()),
            alert_count: self.scorer.alerts.len(),
            alerts: self.scorer.alerts.iter().take(100).cloned().collect(),
            latency_us: latency_us(&self.scorer),
            history_restarts: self.scorer.history_restarts,
            assembly: self.asm.stats.clone(),
            link_stats,
            rates: self.vehicle.rates(),
            rate_requests: if file {
                Vec::new()
            } else {
                self.vehicle.rate_requests().to_vec()
            },
            controls_mapping: self.vehicle.controls_mapping(),
            params_known: self.vehicle.params_known(),
            controls_source: self.ingest.controls_source().map(msg_name),
            recorded: self.cfg.record.clone(),
            recorded_rows,
            warnings: std::mem::take(&mut self.display.warnings),
            failure: None,
            airframe_written: None,
            switch: self.predictor.switch_choices(),
        };
        let mut summary = summary;
        summary.failure = super::summary::failure_reason(&summary, &self.vehicle.params_missing());
        if let Some(p) = &self.cfg.write_airframe {
            match super::summary::airframe_toml(self.vehicle.params().values(), &self.cfg.connect) {
                Some(text) => {
                    ustar_episode::atomic::write_atomic(p, text.as_bytes()).map_err(|e| {
                        ShadowError::Io {
                            path: e.path,
                            err: e.source,
                        }
                    })?;
                    summary.airframe_written = Some(p.clone());
                }
                None => summary.warnings.push(format!(
                    "--write-airframe {}: not written, the capture holds no CA_*/PWM_MAIN_* PARAM_VALUE messages",
                    p.display()
                )),
            }
        }
        if let Some(p) = &self.cfg.summary {
            summary.write_json(p)?;
        }
        Ok(summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shadow_refuses_a_model_dt_off_the_50hz_grid() {
        assert!(check_model_dt(0.02).is_ok());
        assert!(check_model_dt(0.02 * (1.0 + 1e-4)).is_ok());
        let e = check_model_dt(0.01).unwrap_err().to_string();
        assert!(e.contains("0.01 s") && e.contains("0.02 s"), "{e}");
        let e = check_model_dt(0.02 * (1.0 + 2e-3)).unwrap_err().to_string();
        assert!(e.contains("0.02 s (50 Hz"), "{e}");
        assert!(matches!(check_model_dt(0.0), Err(ShadowError::BadDt(_))));
    }
}
