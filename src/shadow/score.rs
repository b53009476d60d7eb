//! Live one-step scoring: keeps the warm-up history, asks the predictor for the next row,
//! scores the prediction when that row arrives (model and Persistence, per group, angles
//! wrapped as in `docs/metrics.md`), checks it against the 95 % interval and raises an
//! alert when a state stays outside for N consecutive steps.
//!
//! The windows scored are exactly those of `ustar replay`'s one-step run on the recorded
//! episode: within each contiguous segment of N rows, the windows ending at H-1 .. N-2.
//! The error rule, the sums, the groups and the 95 % z are those of [`crate::metrics`].

use std::collections::VecDeque;
use std::time::Instant;

use ustar_episode::format::STATE_NAMES;

use super::assemble::Row;
use crate::metrics::SqAcc;
pub use crate::metrics::{state_error, GROUPS, Z95};

/// A one-step prediction of the next row's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Mean of the next state.
    pub mean: [f64; 12],
    /// Standard deviation per state, for models with a log-variance head.
    pub std: Option<[f64; 12]>,
}

/// Anything that predicts the next state from the last `history()` rows (oldest first).
pub trait Predictor {
    /// Rows of history a prediction needs.
    fn history(&self) -> usize;
    /// Row interval the predictor was trained for, seconds.
    fn dt(&self) -> f64;
    /// Predicts the state one `dt` after the last row.
    fn predict(&self, x: &[[f64; 12]], u: &[[f64; 4]], w: &[[f64; 3]]) -> Prediction;
    /// An incremental form fed one row at a time that predicts what [`Predictor::predict`]
    /// predicts on the last `history()` rows, for predictors that can reuse work between
    /// overlapping windows. Default: `None` (the scorer calls `predict` on every window).
    fn stream(&self) -> Option<Box<dyn PredictorStream + '_>> {
        None
    }
    /// For a switch ([`super::switched`]): each history segment's expert so far, for the
    /// summary. Default: `None` (one checkpoint).
    fn switch_choices(&self) -> Option<Vec<crate::model::switch::SwitchChoice>> {
        None
    }
}

/// The incremental form of a [`Predictor`] (see [`Predictor::stream`]).
pub trait PredictorStream {
    /// Forgets every row (the history broke: a gap or a reboot).
    fn reset(&mut self);
    /// Appends the next row.
    fn push(&mut self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]);
    /// Predicts the row after the last one pushed; `None` before `history()` rows are in.
    fn predict(&mut self) -> Option<Prediction>;
}

fn prediction_of(out: crate::model::StepOutput) -> Prediction {
    Prediction {
        mean: out.mean,
        std: out.logvar.map(|s| s.map(|v| (v / 2.0).exp())),
    }
}

impl Predictor for crate::model::Model {
    fn history(&self) -> usize {
        crate::model::Model::history(self)
    }
    fn dt(&self) -> f64 {
        crate::model::Model::dt(self)
    }
    fn predict(&self, x: &[[f64; 12]], u: &[[f64; 4]], w: &[[f64; 3]]) -> Prediction {
        prediction_of(self.predict_one(x, u, w))
    }
    fn stream(&self) -> Option<Box<dyn PredictorStream + '_>> {
        Some(Box::new(crate::model::Model::stream(self)))
    }
}

impl PredictorStream for crate::model::StreamPredictor<'_> {
    fn reset(&mut self) {
        crate::model::StreamPredictor::reset(self)
    }
    fn push(&mut self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) {
        crate::model::StreamPredictor::push(self, x, u, w)
    }
    fn predict(&mut self) -> Option<Prediction> {
        crate::model::StreamPredictor::predict(self).map(prediction_of)
    }
}

/// Running sums of squared errors per state, one scored step at a time: the metrics'
/// [`SqAcc`] (`n` is the number of scored steps), with the shadow's views of it.
#[derive(Debug, Clone, Default)]
pub struct Sums(pub SqAcc);

impl std::ops::Deref for Sums {
    type Target = SqAcc;
    fn deref(&self) -> &SqAcc {
        &self.0
    }
}

impl Sums {
    /// RMSE of a group (`None` before the first scored step).
    pub fn group_rmse(&self, range: std::ops::Range<usize>) -> Option<f64> {
        self.0.rmse(range)
    }
    /// RMSE of every group, in [`GROUPS`] order.
    pub fn groups(&self) -> Vec<(&'static str, Option<f64>)> {
        self.0.named_groups().to_vec()
    }
}

/// An alert: a state left its 95 % interval for `steps` consecutive steps.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Alert {
    /// Vehicle time of the step that completed the run, seconds.
    pub t: f64,
    /// State name.
    pub state: &'static str,
    /// Consecutive steps outside.
    pub steps: u32,
    /// Error of that step.
    pub error: f64,
    /// Half-width of the 95 % interval of that step.
    pub half_width: f64,
}

impl std::fmt::Display for Alert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "ALERT t={:.2} s: {} outside the 95 % interval for {} steps (error {:+.4}, half-width {:.4})",
            self.t, self.state, self.steps, self.error, self.half_width
        )
    }
}

/// What one row did to the scorer.
#[derive(Debug, Clone, Default)]
pub struct Step {
    /// The prediction made earlier for this row, if there was one.
    pub predicted: Option<Prediction>,
    /// Model error of this row's prediction.
    pub error: Option<[f64; 12]>,
    /// Alerts raised on this row.
    pub alerts: Vec<Alert>,
    /// The prediction for the next row, made now.
    pub next: Option<Prediction>,
    /// A shift alert raised on this row (`--calibration` / `--adaptive`).
    pub shift: Option<super::intervals::ShiftAlert>,
}

/// The live scorer; `'p` is the lifetime of the predictor's incremental form, if any.
#[derive(Debug)]
pub struct Scorer<'p> {
    h: usize,
    stream: Stream<'p>,
    x: VecDeque<[f64; 12]>,
    u: VecDeque<[f64; 4]>,
    w: VecDeque<[f64; 3]>,
    last_tick: Option<i64>,
    pending: Option<(i64, Prediction)>,
    alert_steps: u32,
    run_out: [u32; 12],
    /// Model squared errors.
    pub model: Sums,
    /// Persistence squared errors.
    pub persistence: Sums,
    /// (state, inside the 95 % interval) counts per state.
    pub inside95: [u64; 12],
    /// Steps with an interval.
    pub with_interval: u64,
    /// Times the history broke and warm-up restarted.
    pub history_restarts: u64,
    /// Every alert raised.
    pub alerts: Vec<Alert>,
    /// Prediction latencies, microseconds.
    pub latencies_us: Vec<f64>,
    /// Calibrated / adaptive intervals and the shift monitor, when on.
    pub intervals: Option<super::intervals::LiveIntervals>,
}

/// The predictor's incremental form, kept in step with the scorer's history.
struct Stream<'p>(Option<Box<dyn PredictorStream + 'p>>);

impl std::fmt::Debug for Stream<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "Stream(incremental)"
        } else {
            "Stream(per window)"
        })
    }
}

impl<'p> Scorer<'p> {
    /// A scorer for a predictor with `history` rows; alerts after `alert_steps` (0: off).
    /// It calls [`Predictor::predict`] on each window unless given a stream
    /// ([`Scorer::with_stream`]).
    pub fn new(history: usize, alert_steps: u32) -> Scorer<'p> {
        Scorer {
            h: history.max(1),
            stream: Stream(None),
            x: VecDeque::new(),
            u: VecDeque::new(),
            w: VecDeque::new(),
            last_tick: None,
            pending: None,
            alert_steps,
            run_out: [0; 12],
            model: Sums::default(),
            persistence: Sums::default(),
            inside95: [0; 12],
            with_interval: 0,
            history_restarts: 0,
            alerts: Vec::new(),
            latencies_us: Vec::new(),
            intervals: None,
        }
    }

    /// Scores the calibrated / adaptive intervals too (see [`super::intervals`]).
    pub fn with_intervals(mut self, li: Option<super::intervals::LiveIntervals>) -> Scorer<'p> {
        self.intervals = li;
        self
    }

    /// Predicts through `stream` (the predictor's [`Predictor::stream`]; `None` keeps the
    /// per-window calls). The stream must be empty and belong to the predictor passed to
    /// [`Scorer::push`].
    pub fn with_stream(mut self, stream: Option<Box<dyn PredictorStream + 'p>>) -> Scorer<'p> {
        self.stream = Stream(stream);
        self
    }

    /// Rows held toward the warm-up history.
    pub fn warm(&self) -> usize {
        self.x.len()
    }

    /// Forgets the history (a gap or a reboot); the next row starts a new warm-up.
    pub fn break_history(&mut self) {
        if !self.x.is_empty() {
            self.history_restarts += 1;
        }
        self.x.clear();
        self.u.clear();
        self.w.clear();
        if let Some(s) = self.stream.0.as_mut() {
            s.reset();
        }
        self.pending = None;
        self.last_tick = None;
        self.run_out = [0; 12];
        if let Some(li) = self.intervals.as_mut() {
            li.break_window();
        }
    }

    /// Takes one row: scores the prediction made for it, then predicts the next one.
    pub fn push<P: Predictor + ?Sized>(&mut self, row: &Row, predictor: &P) -> Step {
        let mut step = Step::default();
        if self.last_tick.is_some_and(|k| row.tick != k + 1) {
            self.break_history();
        }
        if let Some((k, pred)) = self.pending.take() {
            if k == row.tick {
                let prev = *self.x.back().expect("a pending prediction implies history");
                let e = self.model.0.push_errors(&pred.mean, &row.x);
                self.persistence.0.push_errors(&prev, &row.x);
                if let Some(sd) = pred.std {
                    self.with_interval += 1;
                    for j in 0..12 {
                        let hw = Z95 * sd[j];
                        if e[j].abs() <= hw {
                            self.inside95[j] += 1;
                            self.run_out[j] = 0;
                        } else {
                            self.run_out[j] += 1;
                            if self.alert_steps > 0 && self.run_out[j] == self.alert_steps {
                                let a = Alert {
                                    t: row.t,
                                    state: STATE_NAMES[j],
                                    steps: self.alert_steps,
                                    error: e[j],
                                    half_width: hw,
                                };
                                self.alerts.push(a.clone());
                                step.alerts.push(a);
                            }
                        }
                    }
                }
                if let Some(li) = self.intervals.as_mut() {
                    step.shift = li.step(row.t, &e, &pred.std.unwrap_or([1.0; 12]));
                }
                step.predicted = Some(pred);
                step.error = Some(e);
            }
        }
        self.x.push_back(row.x);
        self.u.push_back(row.u);
        self.w.push_back(row.w);
        while self.x.len() > self.h {
            self.x.pop_front();
            self.u.pop_front();
            self.w.pop_front();
        }
        self.last_tick = Some(row.tick);
        let t0 = Instant::now();
        let streamed = self.stream.0.as_mut().map(|s| {
            s.push(&row.x, &row.u, &row.w);
            if self.x.len() == self.h {
                s.predict()
            } else {
                None
            }
        });
        if self.x.len() == self.h {
            // The stream is reset and fed with the history, so it is warm exactly when the
            // history is full; the window call is the fallback for a stream that is not.
            debug_assert!(
                streamed.is_none() || streamed.flatten().is_some(),
                "stream out of step with the history"
            );
            let pred = match streamed.flatten() {
                Some(p) => p,
                None => predictor.predict(
                    self.x.make_contiguous(),
                    self.u.make_contiguous(),
                    self.w.make_contiguous(),
                ),
            };
            self.latencies_us.push(t0.elapsed().as_secs_f64() * 1e6);
            if pred.mean.iter().all(|v| v.is_finite()) {
                self.pending = Some((row.tick + 1, pred));
                step.next = Some(pred);
            }
        }
        step
    }

    /// PICP(0.95) over all states and steps with an interval.
    pub fn picp95(&self) -> Option<f64> {
        (self.with_interval > 0)
            .then(|| self.inside95.iter().sum::<u64>() as f64 / (12 * self.with_interval) as f64)
    }
}

/// The p-th percentile (0-100, nearest rank) of `v`.
pub fn percentile(v: &[f64], p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let rank = ((p / 100.0) * s.len() as f64).ceil().max(1.0) as usize;
    Some(s[rank.min(s.len()) - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Predicts constant body velocity and rates: position advances by the NED velocity.
    struct ConstantRate;
    impl Predictor for ConstantRate {
        fn history(&self) -> usize {
            3
        }
        fn dt(&self) -> f64 {
            0.02
        }
        fn predict(&self, x: &[[f64; 12]], _u: &[[f64; 4]], _w: &[[f64; 3]]) -> Prediction {
            let mut m = *x.last().unwrap();
            m[9] += 0.02 * m[0];
            Prediction {
                mean: m,
                std: Some([0.01; 12]),
            }
        }
    }

    fn row(tick: i64, pn: f64) -> Row {
        let mut x = [0.0; 12];
        x[0] = 10.0;
        x[9] = pn;
        Row {
            tick,
            t: tick as f64 * 0.02,
            x,
            u: [0.0; 4],
            w: [0.0; 3],
        }
    }

    #[test]
    fn scores_only_windows_with_full_history_and_restarts_after_a_gap() {
        let mut s = Scorer::new(3, 2);
        for k in 0..10 {
            s.push(&row(k, 0.2 * k as f64), &ConstantRate);
        }
        // rows 0..9: predictions from rows 2..8 are scored on rows 3..9
        assert_eq!(s.model.n, 7);
        assert!(s.model.group_rmse(9..12).unwrap() < 1e-12);
        assert!((s.persistence.group_rmse(9..12).unwrap() - (0.04f64 / 3.0).sqrt()).abs() < 1e-12);
        s.push(&row(20, 4.0), &ConstantRate);
        assert_eq!(s.history_restarts, 1);
        assert_eq!(s.model.n, 7);
    }

    #[test]
    fn alert_after_n_consecutive_steps_outside() {
        let mut s = Scorer::new(3, 2);
        for k in 0..5 {
            s.push(&row(k, 0.2 * k as f64), &ConstantRate);
        }
        assert!(s.alerts.is_empty());
        s.push(&row(5, 5.0), &ConstantRate); // jump: outside
        s.push(&row(6, 10.0), &ConstantRate); // outside again -> alert
        assert_eq!(s.alerts.len(), 1);
        assert_eq!(s.alerts[0].state, "pn");
    }

    #[test]
    fn streaming_scorer_predicts_what_per_window_calls_predict_across_a_gap() {
        use crate::model::fixture::{synthetic_flight, write_fixture, FixtureSpec};
        let td = tempfile::tempdir().unwrap();
        write_fixture(td.path(), &FixtureSpec::default()).unwrap();
        let m = crate::model::Model::load(td.path()).unwrap();
        let h = m.history();
        let (x, u, w) = synthetic_flight(200, 5);
        let mut streamed = Scorer::new(h, 0).with_stream(Predictor::stream(&m));
        let mut windowed = Scorer::new(h, 0);
        let mut predictions = 0;
        for i in 0..x.len() {
            // rows 120.. arrive after a 7-tick gap: both scorers restart the warm-up
            let tick = if i < 120 { i as i64 } else { i as i64 + 7 };
            let r = Row {
                tick,
                t: tick as f64 * 0.02,
                x: x[i],
                u: u[i],
                w: w[i],
            };
            let (a, b) = (streamed.push(&r, &m), windowed.push(&r, &m));
            assert_eq!(a.next.is_some(), b.next.is_some(), "row {i}");
            if let (Some(a), Some(b)) = (a.next, b.next) {
                predictions += 1;
                for j in 0..12 {
                    assert!(
                        (a.mean[j] - b.mean[j]).abs() <= 1e-12 * b.mean[j].abs().max(1e-3),
                        "row {i} mean[{j}]"
                    );
                    let (sa, sb) = (a.std.unwrap()[j], b.std.unwrap()[j]);
                    assert!((sa - sb).abs() <= 1e-12 * sb, "row {i} std[{j}]");
                }
            }
        }
        assert_eq!(predictions, (120 - (h - 1)) + (80 - (h - 1)));
        assert_eq!(streamed.history_restarts, 1);
        assert_eq!(streamed.model.n, windowed.model.n);
    }

    #[test]
    fn angle_errors_wrap() {
        assert!((state_error(8, 3.1, -3.1) - (6.2 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
        assert_eq!(state_error(0, 3.1, -3.1), 6.2);
    }
}
