//! The float64 forward pass of docs/checkpoint-format.md §1-9.
//!
//! The GRU input projection `W_ih g_k` is linear, and the only window-dependent part of
//! `g_k` is the position relative to the current sample (a constant shift within a
//! window) and `dz_0 = 0`. So for a whole flight we project every sample once,
//! `P_i = W_z z_i + b_ih` (positions relative to the flight's first sample) and
//! `Q_i = W_dz dz_i`, and a window ending at t uses `P_{s+k} - C_t + [k > 0] Q_{s+k}` with
//! `C_t = W_z[:, 9..12] (x_t - x_0)[9..12] / scale`. [`Model::one_step_flight`] runs the
//! windows of a flight in lockstep through `gru_kernel` (the flight part is in `batched`);
//! the batch-1 paths run their windows through the batch-1 kernel, `gru_one::run_window`,
//! at the model's precision, and form only the step inputs themselves.

use std::cell::RefCell;

use rayon::prelude::*;

use super::card::{Integrator, Variant};
use super::gru_one::{run_window, OneReal, WindowScratch};
use super::gru_pair::{with_pair, Pair, Ring};
use super::layers::{Gru, DZ_MAX, FEAT, INNOV};
use super::physics::h_kin;
use super::simd::dispatch;
use super::{Model, Precision, StepOutput};
use ustar_episode::frames::wrap_angle;

#[inline]
fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// `out += a * row` (vectorises).
#[inline(always)]
fn axpy(out: &mut [f64], a: f64, row: &[f64]) {
    for (o, r) in out.iter_mut().zip(row) {
        *o += a * r;
    }
}

/// Per-thread working memory, so that [`Model::predict_one`] does not allocate.
#[derive(Default)]
struct Scratch {
    gru: WindowScratch,
    heads: HeadScratch,
}

/// Working memory of the heads ([`Model::finish`]): `[embedding, c]` and the hidden layer.
#[derive(Debug, Clone, Default)]
pub(super) struct HeadScratch {
    ec: Vec<f64>,
    tmp: Vec<f64>,
}

impl HeadScratch {
    fn fit(&mut self, nh: usize, hh: usize) {
        self.ec.resize(nh + FEAT, 0.0);
        self.tmp.resize(hh, 0.0);
    }
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// All one-step outputs of a flight; element `i` belongs to the window ending at
/// sample `H - 1 + i` and predicts sample `H + i`.
#[derive(Debug, Clone, Default)]
pub struct FlightOneStep {
    /// Next-state means.
    pub mean: Vec<[f64; 12]>,
    /// Fused derivatives.
    pub xdot: Vec<[f64; 12]>,
    /// Log-variances, when the checkpoint has them.
    pub logvar: Option<Vec<[f64; 12]>>,
    /// Gates, when the checkpoint has them.
    pub gate: Option<Vec<[f64; 6]>>,
    /// Physics-only baseline steps, when the checkpoint has physics.
    pub physics_mean: Option<Vec<[f64; 12]>>,
}

/// A recursive rollout; element `k` is the prediction of sample `H + k`.
#[derive(Debug, Clone, Default)]
pub struct RolloutOutput {
    /// Model means fed back.
    pub mean: Vec<[f64; 12]>,
    /// The physics-only baseline rolled out the same way, when the checkpoint has physics.
    pub physics_mean: Option<Vec<[f64; 12]>>,
}

/// What the learned part contributes to the dynamic derivative.
#[derive(Clone, Copy)]
enum Dyn {
    /// `f6dof` alone (e1 and the physics-only baseline).
    Physics,
    /// `res` alone (e2).
    Learned([f64; 6]),
    /// `τ f6dof + add + hold` (e3: add = res; e4/e5: add = α ⊙ res; hold: the held
    /// innovation, zero without one).
    Fused(f64, [f64; 6], [f64; 6]),
}

/// Where the innovation of a window's last step comes from (the held innovation's, §3a).
#[derive(Clone, Copy)]
pub(crate) enum Prev<'a> {
    /// None: the window has one sample, or the step is not both recorded and nothing is
    /// carried.
    None,
    /// The sample before the last, both recorded: the innovation is measured.
    Recorded(&'a [f64; 12], &'a [f64; 4], &'a [f64; 3]),
    /// The step is not both recorded and carries this scaled innovation (the context,
    /// `architecture.innovation_context`).
    Carried(&'a [f64; 6]),
}

impl Model {
    /// `z` of one sample with positions taken relative to `pref` (19 values).
    #[inline]
    pub(crate) fn z_rel(
        &self,
        x: &[f64; 12],
        u: &[f64; 4],
        w: &[f64; 3],
        pref: &[f64; 3],
        z: &mut [f64],
    ) {
        let n = &self.norm;
        for j in 0..9 {
            z[j] = (x[j] - n.x_mean[j]) / n.x_scale[j];
        }
        for j in 0..3 {
            z[9 + j] = (x[9 + j] - pref[j]) / n.x_scale[9 + j];
        }
        for j in 0..4 {
            z[12 + j] = (u[j] - n.u_mean[j]) / n.u_scale[j];
        }
        for j in 0..3 {
            z[16 + j] = (w[j] - n.w_mean[j]) / n.w_scale[j];
        }
    }

    /// The width of a sample's difference part `[dz, i]` (19 without innovation inputs,
    /// 25 with them): how many values [`Model::dz`] writes.
    #[inline]
    pub(crate) fn dz_len(&self) -> usize {
        self.dz_len
    }

    /// `dz` between two consecutive samples (19 values), angles wrapped; with innovation
    /// inputs then `i` (6 values): `((x - xp)[j] / dt - f6dof(xp, up, wp)[j]) / S_xdot[j]`
    /// for the six dynamic states (checkpoint-format.md §3a), zero unless both samples are
    /// `recorded`; otherwise `carried` (a prediction's context, scaled, for a model with
    /// `architecture.innovation_context`) or zero. `d` has [`Model::dz_len`] values.
    #[inline]
    #[allow(clippy::too_many_arguments)] // two samples of three parts each, flags, the output
    pub(crate) fn dz(
        &self,
        xp: &[f64; 12],
        up: &[f64; 4],
        wp: &[f64; 3],
        x: &[f64; 12],
        u: &[f64; 4],
        w: &[f64; 3],
        recorded: bool,
        carried: Option<&[f64; 6]>,
        d: &mut [f64],
    ) {
        let n = &self.norm;
        for j in 0..12 {
            d[j] = if (6..9).contains(&j) {
                wrap_angle(x[j] - xp[j]) / n.x_scale[j]
            } else if j >= 9 {
                (x[j] - xp[j]) / n.x_scale[j]
            } else {
                (x[j] - n.x_mean[j]) / n.x_scale[j] - (xp[j] - n.x_mean[j]) / n.x_scale[j]
            };
        }
        for j in 0..4 {
            d[12 + j] = (u[j] - n.u_mean[j]) / n.u_scale[j] - (up[j] - n.u_mean[j]) / n.u_scale[j];
        }
        for j in 0..3 {
            d[16 + j] = (w[j] - n.w_mean[j]) / n.w_scale[j] - (wp[j] - n.w_mean[j]) / n.w_scale[j];
        }
        if self.dz_len > FEAT && !recorded {
            match carried.filter(|_| self.innovation_context) {
                Some(c) => d[FEAT..FEAT + INNOV].copy_from_slice(c),
                None => d[FEAT..].fill(0.0),
            }
        } else if self.dz_len > FEAT {
            let i = self.innovation(xp, up, wp, x);
            for j in 0..INNOV {
                d[FEAT + j] = i[j] / n.xdot_scale[j];
            }
        }
    }

    /// What the prior missed over the step from `xp` to `x`, unscaled (§3a):
    /// `(x - xp)[j] / dt - f6dof(xp, up, wp)[j]` for the six dynamic states. Read by the
    /// innovation inputs ([`Model::dz`]) and the held innovation.
    #[inline]
    fn innovation(&self, xp: &[f64; 12], up: &[f64; 4], wp: &[f64; 3], x: &[f64; 12]) -> [f64; 6] {
        let f = self
            .physics
            .as_ref()
            .expect("innovation inputs need physics (card check)")
            .f6dof(xp, up, wp);
        std::array::from_fn(|j| (x[j] - xp[j]) / self.dt - f[j])
    }

    /// `F(x) = [ẋ_dyn, h_kin]`.
    #[inline]
    fn deriv(&self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3], d: Dyn) -> [f64; 12] {
        let dynp: [f64; 6] = match d {
            Dyn::Physics => self
                .physics
                .as_ref()
                .expect("physics variant")
                .f6dof(x, u, w),
            Dyn::Learned(r) => r,
            Dyn::Fused(tau, add, hold) => {
                let f = self
                    .physics
                    .as_ref()
                    .expect("fused variant has physics")
                    .f6dof(x, u, w);
                std::array::from_fn(|j| tau * f[j] + add[j] + hold[j])
            }
        };
        let k = h_kin(x);
        let mut out = [0.0; 12];
        out[..6].copy_from_slice(&dynp);
        out[6..].copy_from_slice(&k);
        out
    }

    /// One integration step: `(μ, ẋ)`.
    fn integrate(
        &self,
        x: &[f64; 12],
        u: &[f64; 4],
        w: &[f64; 3],
        d: Dyn,
    ) -> ([f64; 12], [f64; 12]) {
        let dt = self.dt;
        let xdot = match self.integrator {
            Integrator::Euler => self.deriv(x, u, w, d),
            Integrator::Rk4 => {
                let stage = |k: &[f64; 12], h: f64| -> [f64; 12] {
                    std::array::from_fn(|j| x[j] + h * k[j])
                };
                let k1 = self.deriv(x, u, w, d);
                let k2 = self.deriv(&stage(&k1, dt / 2.0), u, w, d);
                let k3 = self.deriv(&stage(&k2, dt / 2.0), u, w, d);
                let k4 = self.deriv(&stage(&k3, dt), u, w, d);
                std::array::from_fn(|j| (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) / 6.0)
            }
        };
        let mut mu: [f64; 12] = std::array::from_fn(|j| x[j] + dt * xdot[j]);
        mu[6] = wrap_angle(mu[6]);
        mu[8] = wrap_angle(mu[8]);
        (mu, xdot)
    }

    /// The physics-only baseline step (§9), for checkpoints with physics.
    pub fn physics_step(&self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) -> Option<[f64; 12]> {
        self.physics.as_ref()?;
        Some(self.integrate(x, u, w, Dyn::Physics).0)
    }

    /// The held innovation `innovation_gain ⊙ i` (§3a), `i` the [`Model::innovation`] from
    /// `prev` to `x` or the carried context (unscaled): zero without
    /// `architecture.innovation_hold` or with [`Prev::None`].
    fn hold(&self, x: &[f64; 12], prev: Prev<'_>) -> [f64; 6] {
        let Some(g) = &self.innovation_gain else {
            return [0.0; 6];
        };
        match prev {
            Prev::Recorded(xp, up, wp) => {
                let i = self.innovation(xp, up, wp, x);
                std::array::from_fn(|j| g[j] * i[j])
            }
            Prev::Carried(c) if self.innovation_context => {
                std::array::from_fn(|j| g[j] * c[j] * self.norm.xdot_scale[j])
            }
            _ => [0.0; 6],
        }
    }

    /// The context a rollout's predictions carry (`architecture.innovation_context`, §3a):
    /// the mean scaled innovation over the warm start's H - 1 steps; None without it.
    pub(crate) fn warm_context(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> Option<[f64; 6]> {
        if !self.innovation_context {
            return None;
        }
        let steps = self.warm_innovations(x, u, w)?;
        let mut c = [0.0; 6];
        for i in &steps {
            for j in 0..INNOV {
                c[j] += i[j];
            }
        }
        let n = steps.len() as f64;
        Some(c.map(|v| v / n))
    }

    /// The scaled innovation of each step of a warm start (`x`, `u`, `w` its samples):
    /// `x.len() - 1` rows; None without physics or with fewer than two samples. The
    /// context above and a switch's rule (`super::switch`) read it.
    pub(crate) fn warm_innovations(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> Option<Vec<[f64; 6]>> {
        if self.physics.is_none() || x.len() < 2 {
            return None;
        }
        Some(
            (1..x.len())
                .map(|k| {
                    let i = self.innovation(&x[k - 1], &u[k - 1], &w[k - 1], &x[k]);
                    std::array::from_fn(|j| i[j] / self.norm.xdot_scale[j])
                })
                .collect(),
        )
    }

    /// Heads, physics and integration from the embedding `e` (None without encoder);
    /// `prev` where the last step's innovation comes from ([`Prev`]).
    pub(super) fn finish(
        &self,
        e: Option<&[f64]>,
        x: &[f64; 12],
        u: &[f64; 4],
        w: &[f64; 3],
        prev: Prev<'_>,
        hs: &mut HeadScratch,
    ) -> StepOutput {
        let mut res = [0.0; 6];
        let mut gate = None;
        let mut logvar = None;
        let residual_head = (self.encoder.as_ref().map(|enc| &enc.residual_head))
            .or_else(|| self.fno.as_ref().map(|f| &f.residual_head));
        if let (Some(e), Some(residual_head)) = (e, residual_head) {
            let nh = e.len();
            hs.fit(nh, self.card.architecture.head_hidden);
            residual_head.forward(e, &mut hs.tmp, &mut res);
            for (r, s) in res.iter_mut().zip(&self.norm.xdot_scale) {
                *r *= s;
            }
            if self.gate_head.is_some() || self.logvar_head.is_some() {
                hs.ec[..nh].copy_from_slice(e);
                // c = z_{H-1}: positions relative to themselves are 0.
                let pref = [x[9], x[10], x[11]];
                let mut c = [0.0; FEAT];
                self.z_rel(x, u, w, &pref, &mut c);
                hs.ec[nh..].copy_from_slice(&c);
            }
            if let Some(g) = &self.gate_head {
                let mut a = [0.0; 6];
                g.forward(&hs.ec, &mut hs.tmp, &mut a);
                for v in a.iter_mut() {
                    *v = sigmoid(*v).max(self.gate_floor);
                }
                gate = Some(a);
            }
            if let Some((l, off)) = &self.logvar_head {
                let mut s = [0.0; 12];
                l.forward(&hs.ec, &mut hs.tmp, &mut s);
                for j in 0..12 {
                    s[j] = s[j].clamp(self.logvar_clip[0], self.logvar_clip[1]) + off[j];
                }
                logvar = Some(s);
            }
        }
        let d = match self.variant {
            Variant::E1 => Dyn::Physics,
            Variant::E2 | Variant::E6 => Dyn::Learned(res),
            Variant::E3 => Dyn::Fused(self.tau.expect("e3 has tau"), res, self.hold(x, prev)),
            Variant::E4 | Variant::E5 | Variant::E7 | Variant::E8 => {
                let a = gate.expect("gated variant has a gate");
                Dyn::Fused(
                    self.tau.expect("gated variant has tau"),
                    std::array::from_fn(|j| a[j] * res[j]),
                    self.hold(x, prev),
                )
            }
        };
        let (mean, xdot) = self.integrate(x, u, w, d);
        let physics_mean = self.physics_step(x, u, w);
        StepOutput {
            mean,
            xdot,
            logvar,
            gate,
            physics_mean,
        }
    }
}

/// [`Model::predict_one`] (slice lengths checked by the caller), in per-thread scratch.
pub(crate) fn predict_one(
    m: &Model,
    x: &[[f64; 12]],
    u: &[[f64; 4]],
    w: &[[f64; 3]],
) -> StepOutput {
    if let Some(f) = m.fno.as_ref() {
        return m.fno_predict(f, |k| (&x[k], &u[k], &w[k]));
    }
    let hlen = x.len();
    let t = hlen - 1;
    SCRATCH.with(|cell| {
        let mut s = cell.borrow_mut();
        let s = &mut *s;
        let Some(enc) = m.encoder.as_ref() else {
            return m.finish(None, &x[t], &u[t], &w[t], Prev::None, &mut s.heads);
        };
        let gru = &enc.gru;
        let pref = [x[t][9], x[t][10], x[t][11]];
        let mut buf = [0.0; FEAT + DZ_MAX];
        let g = &mut buf[..FEAT + m.dz_len()];
        // Step k projects the whole input g_k = [z_k, dz_k(, i_k)] (dz_0 = 0, i_0 = 0).
        let h = run_window(
            gru,
            m.precision,
            hlen,
            &mut s.gru,
            #[inline(always)]
            |k, gi| {
                m.z_rel(&x[k], &u[k], &w[k], &pref, &mut g[..FEAT]);
                if k == 0 {
                    g[FEAT..].fill(0.0);
                } else {
                    m.dz(
                        &x[k - 1],
                        &u[k - 1],
                        &w[k - 1],
                        &x[k],
                        &u[k],
                        &w[k],
                        true,
                        None,
                        &mut g[FEAT..],
                    );
                }
                gru.project(0, g, gi, true);
            },
        );
        let prev = if t > 0 {
            Prev::Recorded(&x[t - 1], &u[t - 1], &w[t - 1])
        } else {
            Prev::None
        };
        m.finish(Some(h), &x[t], &u[t], &w[t], prev, &mut s.heads)
    })
}

/// The per-sample GRU input features of a sequence, row-major: `z_i` (`FEAT` per sample,
/// positions relative to `pref`) and `dz_i` ([`Model::dz_len`] per sample, with the
/// innovation inputs when the model has them; zero for the first sample).
pub(crate) fn sample_features(
    m: &Model,
    x: &[[f64; 12]],
    u: &[[f64; 4]],
    w: &[[f64; 3]],
    pref: &[f64; 3],
) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let dl = m.dz_len();
    let mut za = vec![0.0; n * FEAT];
    let mut dz = vec![0.0; n * dl];
    for i in 0..n {
        m.z_rel(&x[i], &u[i], &w[i], pref, &mut za[i * FEAT..(i + 1) * FEAT]);
        if i > 0 {
            m.dz(
                &x[i - 1],
                &u[i - 1],
                &w[i - 1],
                &x[i],
                &u[i],
                &w[i],
                true,
                None,
                &mut dz[i * dl..(i + 1) * dl],
            );
        }
    }
    (za, dz)
}

/// Per-sample input projections of a sequence: `P_i = W_z z_i + b_ih` (positions
/// relative to `pref`) and `Q_i = W_dz dz_i` (row-major, `3 nh` per sample).
fn project_samples(
    m: &Model,
    gru: &Gru,
    x: &[[f64; 12]],
    u: &[[f64; 4]],
    w: &[[f64; 3]],
    pref: &[f64; 3],
) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let g3 = 3 * gru.nh;
    let (za, dz) = sample_features(m, x, u, w, pref);
    let dl = m.dz_len();
    let mut p = vec![0.0; n * g3];
    for row in p.chunks_exact_mut(g3) {
        row.copy_from_slice(&gru.b_ih);
    }
    let mut q = vec![0.0; n * g3];
    // P (n × g3) += ZA (n × 19) · W_z^T, with W_z^T = w_ih_t rows 0..19.
    unsafe {
        matrixmultiply::dgemm(
            n,
            FEAT,
            g3,
            1.0,
            za.as_ptr(),
            FEAT as isize,
            1,
            gru.w_ih_t.as_ptr(),
            g3 as isize,
            1,
            1.0,
            p.as_mut_ptr(),
            g3 as isize,
            1,
        );
        matrixmultiply::dgemm(
            n,
            dl,
            g3,
            1.0,
            dz.as_ptr(),
            dl as isize,
            1,
            gru.w_ih_t.as_ptr().add(FEAT * g3),
            g3 as isize,
            1,
            0.0,
            q.as_mut_ptr(),
            g3 as isize,
            1,
        );
    }
    (p, q)
}

/// Step input of a window from per-sample projections: `gi = p - c + q`, with `q`
/// left out at the window's first step (where `dz = 0`).
#[inline(always)]
pub(super) fn shifted_input(gi: &mut [f64], p: &[f64], c: &[f64], q: Option<&[f64]>) {
    let g3 = gi.len();
    let (p, c) = (&p[..g3], &c[..g3]);
    match q {
        None => {
            for g in 0..g3 {
                gi[g] = p[g] - c[g];
            }
        }
        Some(q) => {
            let q = &q[..g3];
            for g in 0..g3 {
                gi[g] = p[g] - c[g] + q[g];
            }
        }
    }
}

/// `C = W_z[:, 9..12] (x - pref)[9..12] / scale`.
fn position_shift(m: &Model, gru: &Gru, x: &[f64; 12], pref: &[f64; 3], c: &mut [f64]) {
    let g3 = 3 * gru.nh;
    c.fill(0.0);
    for j in 0..3 {
        let v = (x[9 + j] - pref[j]) / m.norm.x_scale[9 + j];
        axpy(c, v, &gru.w_ih_t[(9 + j) * g3..(10 + j) * g3]);
    }
}

/// Rollout steps from which [`Model::rollout`] runs the GRU on two threads
/// (`gru_pair`; starting the helper costs about as much as one step).
const PAIR_MIN_STEPS: usize = 8;

/// Whether a rollout of `kmax` steps runs its GRU on two threads: when the caller is not
/// itself one of rayon's workers (a replay of several flights already runs one flight
/// per thread), rayon's pool (`--threads`) has at least two threads, and the rollout is
/// long enough to pay for the helper.
fn use_pair(kmax: usize) -> bool {
    kmax >= PAIR_MIN_STEPS
        && rayon::current_thread_index().is_none()
        && rayon::current_num_threads() >= 2
}

/// Where the rollout's windows run: one thread or the pair.
trait Windows {
    /// The window inputs, between windows.
    fn ring(&mut self) -> &mut Ring;
    /// The final hidden state of the window at ring offset `off`.
    fn window(&mut self, off: usize) -> &[f64];
}

impl<T: OneReal> Windows for Pair<'_, T> {
    fn ring(&mut self) -> &mut Ring {
        Pair::ring(self)
    }
    fn window(&mut self, off: usize) -> &[f64] {
        Pair::window(self, off)
    }
}

/// The rollout's windows on the calling thread (`gru_one`).
struct OneThread<'a> {
    gru: &'a Gru,
    precision: Precision,
    hlen: usize,
    ring: Ring,
    sc: WindowScratch,
}

impl Windows for OneThread<'_> {
    fn ring(&mut self) -> &mut Ring {
        &mut self.ring
    }
    fn window(&mut self, off: usize) -> &[f64] {
        let (hlen, ring) = (self.hlen, &self.ring);
        run_window(
            self.gru,
            self.precision,
            hlen,
            &mut self.sc,
            #[inline(always)]
            |kk, gi| ring.step_input(hlen, off, kk, gi),
        )
    }
}

/// The recorded inputs and the growing state buffer of a rollout.
struct RolloutIo<'a> {
    u: &'a [[f64; 4]],
    w: &'a [[f64; 3]],
    pref: [f64; 3],
    kmax: usize,
    /// What the predictions carry ([`Model::warm_context`]).
    context: Option<[f64; 6]>,
    /// The warm-start states, then each prediction.
    buf: &'a mut Vec<[f64; 12]>,
    hs: &'a mut HeadScratch,
}

impl Model {
    /// The rollout's steps with the GRU encoder: per step the window's shift, its GRU
    /// (`win`), the heads; then the new sample projected into the ring slot of the one
    /// leaving the window.
    fn rollout_gru(&self, gru: &Gru, io: &mut RolloutIo<'_>, win: &mut impl Windows) {
        let hlen = self.history;
        let g3 = 3 * gru.nh;
        let (u, w, pref) = (io.u, io.w, io.pref);
        let mut z = [0.0; FEAT];
        let mut dbuf = [0.0; DZ_MAX];
        let d = &mut dbuf[..self.dz_len()];
        for k in 0..io.kmax {
            let t = hlen - 1 + k;
            position_shift(self, gru, &io.buf[t], &pref, &mut win.ring().c);
            let h = win.window(k);
            // only the first window ends on two recorded samples (§3a)
            let prev = match (k, &io.context) {
                (0, _) => Prev::Recorded(&io.buf[t - 1], &u[t - 1], &w[t - 1]),
                (_, Some(c)) => Prev::Carried(c),
                _ => Prev::None,
            };
            let o = self.finish(Some(h), &io.buf[t], &u[t], &w[t], prev, io.hs);
            io.buf.push(o.mean);
            // Project the new sample into the slot of the one leaving the window.
            let i = t + 1;
            if k + 1 < io.kmax {
                let slot = i % hlen;
                let buf = &*io.buf;
                self.z_rel(&buf[i], &u[i], &w[i], &pref, &mut z);
                // sample i is a prediction: no innovation of its own (§3a)
                self.dz(
                    &buf[i - 1],
                    &u[i - 1],
                    &w[i - 1],
                    &buf[i],
                    &u[i],
                    &w[i],
                    false,
                    io.context.as_ref(),
                    d,
                );
                let ring = win.ring();
                dispatch(
                    #[inline(always)]
                    || {
                        gru.project(0, &z, &mut ring.p[slot * g3..(slot + 1) * g3], true);
                        gru.project(FEAT, d, &mut ring.q[slot * g3..(slot + 1) * g3], false);
                    },
                );
            }
        }
    }
}

impl Model {
    /// Every one-step window of one flight (`x`, `u`, `w` of equal length N): windows end
    /// at t = H-1 .. N-2 (N - H of them; none when N <= H). Batched and parallel.
    pub fn one_step_flight(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> FlightOneStep {
        if let Some(f) = self.fno.as_ref() {
            return self.fno_one_step_flight(f, x, u, w);
        }
        let n = x.len().min(u.len()).min(w.len());
        let hlen = self.history;
        if n <= hlen {
            return FlightOneStep {
                logvar: self.has_logvar().then(Vec::new),
                gate: self.has_gate().then(Vec::new),
                physics_mean: self.has_physics().then(Vec::new),
                ..Default::default()
            };
        }
        let nw = n - hlen;
        let outs: Vec<StepOutput> = match self.encoder.as_ref() {
            None => (0..nw)
                .into_par_iter()
                .map_init(HeadScratch::default, |hs, i| {
                    let t = hlen - 1 + i;
                    self.finish(None, &x[t], &u[t], &w[t], Prev::None, hs)
                })
                .collect(),
            Some(enc) => {
                let (gru, x, u, w) = (&enc.gru, &x[..n], &u[..n], &w[..n]);
                match self.precision {
                    super::Precision::F64 => self.lockstep_flight(&gru.lock64, gru, x, u, w),
                    super::Precision::F32 => self.lockstep_flight(&gru.lock32, gru, x, u, w),
                }
            }
        };
        let mut o = FlightOneStep {
            mean: outs.iter().map(|s| s.mean).collect(),
            xdot: outs.iter().map(|s| s.xdot).collect(),
            ..Default::default()
        };
        if self.has_logvar() {
            o.logvar = Some(
                outs.iter()
                    .map(|s| s.logvar.expect("logvar head"))
                    .collect(),
            );
        }
        if self.has_gate() {
            o.gate = Some(outs.iter().map(|s| s.gate.expect("gate head")).collect());
        }
        if self.has_physics() {
            o.physics_mean = Some(
                outs.iter()
                    .map(|s| s.physics_mean.expect("physics"))
                    .collect(),
            );
        }
        o
    }

    /// Recursive rollout over one flight (docs/metrics.md "Recursive rollout"): warm start
    /// from the first H recorded states, then K = N - H steps with the predicted means fed
    /// back and the recorded controls and wind. `steps` caps K (None: the whole flight).
    pub fn rollout(
        &self,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
        steps: Option<usize>,
    ) -> RolloutOutput {
        if let Some(f) = self.fno.as_ref() {
            return self.fno_rollout(f, x, u, w, steps);
        }
        let n = x.len().min(u.len()).min(w.len());
        let hlen = self.history;
        if n <= hlen {
            return RolloutOutput {
                mean: Vec::new(),
                physics_mean: self.has_physics().then(Vec::new),
            };
        }
        let kmax = steps.map_or(n - hlen, |s| s.min(n - hlen));
        let mut buf: Vec<[f64; 12]> = Vec::with_capacity(hlen + kmax);
        buf.extend_from_slice(&x[..hlen]);
        let mut hs = HeadScratch::default();
        match self.encoder.as_ref() {
            None => {
                for k in 0..kmax {
                    let t = hlen - 1 + k;
                    let o = self.finish(None, &buf[t], &u[t], &w[t], Prev::None, &mut hs);
                    buf.push(o.mean);
                }
            }
            Some(enc) => {
                let gru = &enc.gru;
                let pref = [x[0][9], x[0][10], x[0][11]];
                // Ring of the window's projections: slot i % H holds sample i.
                let (p, q) = project_samples(self, gru, &x[..hlen], &u[..hlen], &w[..hlen], &pref);
                let ring = Ring {
                    p,
                    q,
                    c: vec![0.0; 3 * gru.nh],
                };
                let mut io = RolloutIo {
                    u,
                    w,
                    pref,
                    kmax,
                    context: self.warm_context(&x[..hlen], &u[..hlen], &w[..hlen]),
                    buf: &mut buf,
                    hs: &mut hs,
                };
                match (use_pair(kmax), self.precision) {
                    (true, Precision::F64) => with_pair(&gru.one64, hlen, ring, |pair| {
                        self.rollout_gru(gru, &mut io, pair)
                    }),
                    (true, Precision::F32) => with_pair(&gru.one32, hlen, ring, |pair| {
                        self.rollout_gru(gru, &mut io, pair)
                    }),
                    (false, p) => self.rollout_gru(
                        gru,
                        &mut io,
                        &mut OneThread {
                            gru,
                            precision: p,
                            hlen,
                            ring,
                            sc: WindowScratch::new(gru.nh),
                        },
                    ),
                }
            }
        }
        let mean = buf[hlen..].to_vec();
        let physics_mean = self.physics.as_ref().map(|_| {
            let mut xs = x[hlen - 1];
            (0..kmax)
                .map(|k| {
                    let t = hlen - 1 + k;
                    xs = self.physics_step(&xs, &u[t], &w[t]).expect("physics");
                    xs
                })
                .collect()
        });
        RolloutOutput { mean, physics_mean }
    }
}
