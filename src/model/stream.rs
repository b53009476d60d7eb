//! Streaming one-step prediction: rows arrive one at a time (the live shadow) and every
//! row ends a window of the last H rows.
//!
//! Consecutive windows share H-1 samples, and the GRU input projection `W_ih g_k` is
//! linear in `g_k`, so each sample's projection is computed once when it arrives and kept
//! in a ring: `P_k = b_ih + W_ih z'_k` with `z'_k` the features of step 1 of
//! `docs/checkpoint-format.md` with the three position entries set to 0, and
//! `Q_k = W_ih[:, 19..] [dz_k, i_k]` (angles wrapped, step 2; `i_k` with the innovation
//! inputs, §3a). The only window-dependent input
//! is the position relative to the current sample, `(p_k - p_t) / scale`: it is formed
//! exactly as [`Model::predict_one`] forms it and added through the three position
//! columns of `W_ih` (3 of 38 columns), and `dz` of the window's first sample is 0.
//! The recurrence still runs over the whole window (h_0 = 0 in every window), so a
//! prediction costs H hidden-state products instead of H hidden and H input products.
//! Results equal `predict_one` up to the order of the floating-point sums (~1e-15
//! relative).

use super::forward::{HeadScratch, Prev};
use super::gru_one::{run_window, WindowScratch};
use super::layers::{DZ_MAX, FEAT, INNOV};
use super::simd::dispatch;
use super::{Model, StepOutput};

/// An incremental one-step predictor over a stream of rows, from [`Model::stream`].
///
/// [`StreamPredictor::push`] each row in time order; once H rows are in since the last
/// [`StreamPredictor::reset`], [`StreamPredictor::predict`] returns what
/// [`Model::predict_one`] returns for the window of the last H rows. Call `reset` when
/// the rows stop being consecutive (a gap, a reboot). No heap allocation after creation.
#[derive(Debug, Clone)]
pub struct StreamPredictor<'m> {
    model: &'m Model,
    /// Rows pushed since the last reset; row `i` lives in ring slot `i % H`.
    n: usize,
    x: Vec<[f64; 12]>,
    u: Vec<[f64; 4]>,
    w: Vec<[f64; 3]>,
    /// Whether each slot's row was recorded ([`StreamPredictor::push`]) or predicted.
    recorded: Vec<bool>,
    /// Each slot's scaled innovation, when its row and the one before are both recorded
    /// (models with innovation inputs).
    pair: Vec<Option<[f64; 6]>>,
    /// What rows that are not both recorded carry (`architecture.innovation_context`):
    /// the mean of the window's measured innovations when a prediction follows a recorded
    /// row, kept over the predictions after it.
    context: Option<[f64; 6]>,
    /// `P_i` per slot (`3 nh` each); empty without an encoder.
    p: Vec<f64>,
    /// `Q_i` per slot (`3 nh` each; unused for the first row after a reset).
    q: Vec<f64>,
    gru: WindowScratch,
    heads: HeadScratch,
}

impl Model {
    /// A streaming predictor for this model, empty (see [`StreamPredictor`]).
    pub fn stream(&self) -> StreamPredictor<'_> {
        let hl = self.history;
        let g3 = self.encoder.as_ref().map_or(0, |e| 3 * e.gru.nh);
        let nh = g3 / 3;
        // Both factors are bounded by the card check (MAX_HISTORY, MAX_HIDDEN).
        let ring = hl
            .checked_mul(g3)
            .expect("history and hidden size are bounded by the card check");
        StreamPredictor {
            model: self,
            n: 0,
            x: vec![[0.0; 12]; hl],
            u: vec![[0.0; 4]; hl],
            w: vec![[0.0; 3]; hl],
            recorded: vec![true; hl],
            pair: vec![None; hl],
            context: None,
            p: vec![0.0; ring],
            q: vec![0.0; ring],
            gru: WindowScratch::new(nh),
            heads: HeadScratch::default(),
        }
    }
}

impl StreamPredictor<'_> {
    /// Forgets every row; the next [`StreamPredictor::push`] starts a new window.
    pub fn reset(&mut self) {
        self.n = 0;
        self.context = None;
    }

    /// Rows available to the next window (at most H).
    pub fn warm(&self) -> usize {
        self.n.min(self.model.history)
    }

    /// True once H rows have been pushed since the last reset.
    pub fn is_warm(&self) -> bool {
        self.n >= self.model.history
    }

    /// Appends the next row (state, controls, wind), a recorded one, and projects it
    /// through `W_ih` once.
    pub fn push(&mut self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) {
        self.push_row(x, u, w, true);
    }

    /// Appends a predicted row (a Monte Carlo rollout's draw): as [`StreamPredictor::push`],
    /// but the row carries no innovation inputs (docs/checkpoint-format.md §3a), so a model
    /// that reads them sees it as a rollout does. The same as `push` for other models.
    pub fn push_predicted(&mut self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) {
        self.push_row(x, u, w, false);
    }

    fn push_row(&mut self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3], recorded: bool) {
        let m = self.model;
        let hl = m.history;
        let slot = self.n % hl;
        self.x[slot] = *x;
        self.u[slot] = *u;
        self.w[slot] = *w;
        if let Some(enc) = m.encoder.as_ref() {
            let gru = &enc.gru;
            let g3 = 3 * gru.nh;
            // Positions relative to themselves: the position entries of z' are 0.
            let mut z = [0.0; FEAT];
            m.z_rel(x, u, w, &[x[9], x[10], x[11]], &mut z);
            let mut dbuf = [0.0; DZ_MAX];
            let d = &mut dbuf[..m.dz_len()];
            let has_prev = self.n > 0;
            let mut pair = None;
            if has_prev {
                let ps = (self.n - 1) % hl;
                // i_k needs both rows recorded (§3a)
                let both = recorded && self.recorded[ps];
                if !both && m.innovation_context && (self.recorded[ps] || self.context.is_none()) {
                    self.context = self.window_context().or(self.context);
                }
                let carried = self.context;
                m.dz(
                    &self.x[ps],
                    &self.u[ps],
                    &self.w[ps],
                    x,
                    u,
                    w,
                    both,
                    carried.as_ref(),
                    d,
                );
                if both && d.len() > FEAT {
                    pair = Some(std::array::from_fn(|j| d[FEAT + j]));
                }
            }
            self.pair[slot] = pair;
            let (p, q) = (
                &mut self.p[slot * g3..(slot + 1) * g3],
                &mut self.q[slot * g3..(slot + 1) * g3],
            );
            dispatch(
                #[inline(always)]
                || {
                    gru.project(0, &z, p, true);
                    if has_prev {
                        gru.project(FEAT, d, q, false);
                    }
                },
            );
        }
        self.recorded[slot] = recorded;
        self.n += 1;
    }

    /// The mean scaled innovation over the window's measured steps (the steps whose both
    /// rows lie in the last H rows), None where it has none.
    fn window_context(&self) -> Option<[f64; 6]> {
        let hl = self.model.history;
        let rows = self.n.min(hl);
        let mut c = [0.0; 6];
        let mut k = 0usize;
        for r in self.n + 1 - rows..self.n {
            if let Some(i) = &self.pair[r % hl] {
                for j in 0..INNOV {
                    c[j] += i[j];
                }
                k += 1;
            }
        }
        (k > 0).then(|| c.map(|v| v / k as f64))
    }

    /// The one-step prediction from the last H rows (`None` until H rows are in): the
    /// same outputs as [`Model::predict_one`] on that window.
    pub fn predict(&mut self) -> Option<StepOutput> {
        let m = self.model;
        let hl = m.history;
        if self.n < hl {
            return None;
        }
        let t = (self.n - 1) % hl;
        let (xt, ut, wt) = (self.x[t], self.u[t], self.w[t]);
        if let Some(f) = m.fno.as_ref() {
            let (first, xs, us, ws) = (self.n - hl, &self.x, &self.u, &self.w);
            return Some(m.fno_predict(f, |k| {
                let s = (first + k) % hl;
                (&xs[s], &us[s], &ws[s])
            }));
        }
        let Some(enc) = m.encoder.as_ref() else {
            return Some(m.finish(None, &xt, &ut, &wt, Prev::None, &mut self.heads));
        };
        let gru = &enc.gru;
        let g3 = 3 * gru.nh;
        let first = self.n - hl;
        let scale = [m.norm.x_scale[9], m.norm.x_scale[10], m.norm.x_scale[11]];
        let wpos = &gru.w_ih_t[9 * g3..12 * g3];
        let (p, q, xs) = (&self.p, &self.q, &self.x);
        let h = run_window(
            gru,
            m.precision,
            hl,
            &mut self.gru,
            #[inline(always)]
            |k, gi| {
                let slot = (first + k) % hl;
                let pi = &p[slot * g3..(slot + 1) * g3];
                if k == 0 {
                    gi.copy_from_slice(pi);
                } else {
                    let qi = &q[slot * g3..(slot + 1) * g3];
                    for g in 0..g3 {
                        gi[g] = pi[g] + qi[g];
                    }
                }
                if slot != t {
                    // (p_k - p_t) / scale, as step 1 forms it; zero for the current row.
                    let xk = &xs[slot];
                    let v: [f64; 3] = std::array::from_fn(|j| (xk[9 + j] - xt[9 + j]) / scale[j]);
                    let (w0, rest) = wpos.split_at(g3);
                    let (w1, w2) = rest.split_at(g3);
                    for g in 0..g3 {
                        gi[g] += v[0] * w0[g] + v[1] * w1[g] + v[2] * w2[g];
                    }
                }
            },
        );
        // the row before the last, when the window holds it and both are recorded, else
        // the context the last row carries (§3a)
        let ps = (self.n + hl - 2) % hl;
        let prev = match &self.context {
            _ if hl >= 2 && self.recorded[t] && self.recorded[ps] => {
                Prev::Recorded(&self.x[ps], &self.u[ps], &self.w[ps])
            }
            Some(c) if hl >= 2 => Prev::Carried(c),
            _ => Prev::None,
        };
        Some(m.finish(Some(h), &xt, &ut, &wt, prev, &mut self.heads))
    }
}
