//! The Fourier neural operator encoder of the operator variants e6-e8
//! (docs/checkpoint-format.md §3b), in float64, and the entry points' FNO paths.
//!
//! The window's T = H steps are lifted to W channels; each spectral layer takes the DFT
//! of every channel restricted to the M kept modes (a direct sum, exact: no FFT needed),
//! mixes channels per mode with a complex weight, and returns to the time domain as the
//! inverse real DFT of those modes, plus a pointwise linear path; GELU (tanh form) between
//! layers. Only the last time step of the last layer is needed (the embedding is the
//! projection of `v_{T-1}`), so that layer's inverse DFT and pointwise path are evaluated
//! at that step alone. Working memory is per thread, so a prediction does not allocate.
//! The one-step, rollout and streaming entry points of [`Model`] call in here when the
//! checkpoint's encoder is an FNO; the heads, physics and integration are `Model::finish`.

use std::cell::RefCell;

use rayon::prelude::*;

use super::forward::{FlightOneStep, HeadScratch, Prev, RolloutOutput};
use super::layers::{Mlp, FEAT, GRU_IN};
use super::load::TensorFile;
use super::tensors::{FnoSizes, Tensor};
use super::{Model, ModelError, StepOutput};

/// sqrt(2/pi), as PyTorch forms it for `gelu(approximate="tanh")`.
const GELU_BETA: f64 = std::f64::consts::SQRT_2 * std::f64::consts::FRAC_2_SQRT_PI * 0.5;

#[inline]
fn gelu_tanh(x: f64) -> f64 {
    0.5 * x * (1.0 + (GELU_BETA * (x + 0.044715 * x * x * x)).tanh())
}

/// The FNO encoder and the residual head that reads its embedding.
#[derive(Debug, Clone)]
pub(crate) struct Fno {
    /// Window length T (= history).
    t: usize,
    sizes: FnoSizes,
    /// Embedding width (`hidden_size`).
    pub nh: usize,
    /// `lift.weight` `[W][38]` (PyTorch's out, in) and `lift.bias`.
    lift_w: Vec<f64>,
    lift_b: Vec<f64>,
    /// Per layer: `spectral.l.weight_re` / `_im` `[M][W][W]`, `pointwise.l.weight` `[W][W]`, bias.
    spec_re: Vec<Vec<f64>>,
    spec_im: Vec<Vec<f64>>,
    pw_w: Vec<Vec<f64>>,
    pw_b: Vec<Vec<f64>>,
    /// `proj.weight` `[nh][W]` and `proj.bias`.
    proj_w: Vec<f64>,
    proj_b: Vec<f64>,
    /// `cos(2 pi m k / T)`, `sin(2 pi m k / T)`, `[T][M]`.
    cos: Vec<f64>,
    sin: Vec<f64>,
    /// Weight of mode m in the inverse real DFT: 1/T for m = 0, 2/T otherwise.
    amp: Vec<f64>,
    /// The residual head (`residual_head.*`).
    pub residual_head: Mlp,
}

impl Fno {
    /// From the tensors `t` of [`super::tensors::fno`] (their order) in `tf`.
    pub fn new(
        tf: &TensorFile,
        t: &[Tensor],
        sizes: FnoSizes,
        history: usize,
        nh: usize,
        residual_head: Mlp,
    ) -> Result<Fno, ModelError> {
        let get = |i: usize| -> Result<Vec<f64>, ModelError> {
            Ok(tf.get(&t[i].name, &t[i].shape)?.to_vec())
        };
        let (mut spec_re, mut spec_im, mut pw_w, mut pw_b) = (vec![], vec![], vec![], vec![]);
        for l in 0..sizes.layers {
            spec_re.push(get(2 + 4 * l)?);
            spec_im.push(get(3 + 4 * l)?);
            pw_w.push(get(4 + 4 * l)?);
            pw_b.push(get(5 + 4 * l)?);
        }
        let np = 2 + 4 * sizes.layers;
        let m = sizes.modes;
        let mut cos = vec![0.0; history * m];
        let mut sin = vec![0.0; history * m];
        for k in 0..history {
            for j in 0..m {
                let a = 2.0 * std::f64::consts::PI * (k * j) as f64 / history as f64;
                cos[k * m + j] = a.cos();
                sin[k * m + j] = a.sin();
            }
        }
        let amp = (0..m)
            .map(|j| if j == 0 { 1.0 } else { 2.0 } / history as f64)
            .collect();
        Ok(Fno {
            t: history,
            sizes,
            nh,
            lift_w: get(0)?,
            lift_b: get(1)?,
            spec_re,
            spec_im,
            pw_w,
            pw_b,
            proj_w: get(np)?,
            proj_b: get(np + 1)?,
            cos,
            sin,
            amp,
            residual_head,
        })
    }

    /// The embedding `e` (`nh` values) of window features `g` (`[T][38]`) into `s.e`.
    fn encode(&self, s: &mut FnoScratch) {
        let (t, w, m) = (self.t, self.sizes.width, self.sizes.modes);
        s.fit(t, w, m, self.nh);
        let FnoScratch {
            g,
            v,
            u,
            xr,
            xi,
            yr,
            yi,
            e,
        } = s;
        for k in 0..t {
            let gk = &g[k * GRU_IN..(k + 1) * GRU_IN];
            for c in 0..w {
                let row = &self.lift_w[c * GRU_IN..(c + 1) * GRU_IN];
                v[k * w + c] = self.lift_b[c] + row.iter().zip(gk).map(|(a, b)| a * b).sum::<f64>();
            }
        }
        let nl = self.sizes.layers;
        for l in 0..nl {
            // V_m = sum_k v_k exp(-2 pi i m k / T)
            xr.fill(0.0);
            xi.fill(0.0);
            for k in 0..t {
                let vk = &v[k * w..(k + 1) * w];
                for j in 0..m {
                    let (cs, sn) = (self.cos[k * m + j], self.sin[k * m + j]);
                    for c in 0..w {
                        xr[j * w + c] += vk[c] * cs;
                        xi[j * w + c] -= vk[c] * sn;
                    }
                }
            }
            // Y_m = V_m (W_re + i W_im), channels in -> out
            yr.fill(0.0);
            yi.fill(0.0);
            let (wr, wi) = (&self.spec_re[l], &self.spec_im[l]);
            for j in 0..m {
                for c in 0..w {
                    let (a, b) = (xr[j * w + c], xi[j * w + c]);
                    let base = (j * w + c) * w;
                    for o in 0..w {
                        let (p, q) = (wr[base + o], wi[base + o]);
                        yr[j * w + o] += a * p - b * q;
                        yi[j * w + o] += a * q + b * p;
                    }
                }
            }
            let last = l + 1 == nl;
            let steps = if last { t - 1..t } else { 0..t };
            for k in steps {
                let vk = &v[k * w..(k + 1) * w];
                for o in 0..w {
                    let mut sp = 0.0;
                    for j in 0..m {
                        sp += self.amp[j]
                            * (yr[j * w + o] * self.cos[k * m + j]
                                - yi[j * w + o] * self.sin[k * m + j]);
                    }
                    let row = &self.pw_w[l][o * w..(o + 1) * w];
                    let pw = self.pw_b[l][o] + row.iter().zip(vk).map(|(a, b)| a * b).sum::<f64>();
                    let y = sp + pw;
                    u[k * w + o] = if last { y } else { gelu_tanh(y) };
                }
            }
            std::mem::swap(v, u);
        }
        let vt = &v[(t - 1) * w..t * w];
        for ((ej, row), b) in e
            .iter_mut()
            .zip(self.proj_w.chunks_exact(w))
            .zip(&self.proj_b)
        {
            *ej = b + row.iter().zip(vt).map(|(a, b)| a * b).sum::<f64>();
        }
    }
}

/// Per-thread working memory of [`Fno::encode`] and the heads.
#[derive(Default)]
struct FnoScratch {
    g: Vec<f64>,
    v: Vec<f64>,
    u: Vec<f64>,
    xr: Vec<f64>,
    xi: Vec<f64>,
    yr: Vec<f64>,
    yi: Vec<f64>,
    e: Vec<f64>,
}

impl FnoScratch {
    fn fit(&mut self, t: usize, w: usize, m: usize, nh: usize) {
        self.g.resize(t * GRU_IN, 0.0);
        self.v.resize(t * w, 0.0);
        self.u.resize(t * w, 0.0);
        for b in [&mut self.xr, &mut self.xi, &mut self.yr, &mut self.yi] {
            b.resize(m * w, 0.0);
        }
        self.e.resize(nh, 0.0);
    }
}

thread_local! {
    static SCRATCH: RefCell<(FnoScratch, HeadScratch)> = RefCell::new(Default::default());
}

impl Model {
    /// One window through the FNO path; `at(k)` gives sample k of the window (k = 0..H-1,
    /// the current sample last).
    pub(super) fn fno_predict<'a>(
        &self,
        f: &Fno,
        at: impl Fn(usize) -> (&'a [f64; 12], &'a [f64; 4], &'a [f64; 3]),
    ) -> StepOutput {
        let h = self.history;
        let (xt, ut, wt) = at(h - 1);
        let pref = [xt[9], xt[10], xt[11]];
        SCRATCH.with(|cell| {
            let mut b = cell.borrow_mut();
            let (s, hs) = &mut *b;
            s.fit(h, f.sizes.width, f.sizes.modes, f.nh);
            // g_k = [z_k, dz_k] exactly as the GRU path forms it (dz_0 = 0)
            for k in 0..h {
                let (x, u, w) = at(k);
                let gk = &mut s.g[k * GRU_IN..(k + 1) * GRU_IN];
                self.z_rel(x, u, w, &pref, &mut gk[..FEAT]);
                if k == 0 {
                    gk[FEAT..].fill(0.0);
                } else {
                    let (xp, up, wp) = at(k - 1);
                    self.dz(xp, up, wp, x, u, w, true, None, &mut gk[FEAT..]);
                }
            }
            f.encode(s);
            self.finish(Some(&s.e), xt, ut, wt, Prev::None, hs)
        })
    }

    /// [`Model::one_step_flight`] for an FNO checkpoint (windows in parallel).
    pub(super) fn fno_one_step_flight(
        &self,
        f: &Fno,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> FlightOneStep {
        let n = x.len().min(u.len()).min(w.len());
        let h = self.history;
        let nw = n.saturating_sub(h);
        let outs: Vec<StepOutput> = (0..nw)
            .into_par_iter()
            .map(|i| self.fno_predict(f, |k| (&x[i + k], &u[i + k], &w[i + k])))
            .collect();
        FlightOneStep {
            mean: outs.iter().map(|s| s.mean).collect(),
            xdot: outs.iter().map(|s| s.xdot).collect(),
            logvar: self.has_logvar().then(|| {
                outs.iter()
                    .map(|s| s.logvar.expect("logvar head"))
                    .collect()
            }),
            gate: self
                .has_gate()
                .then(|| outs.iter().map(|s| s.gate.expect("gate head")).collect()),
            physics_mean: self.has_physics().then(|| {
                outs.iter()
                    .map(|s| s.physics_mean.expect("physics"))
                    .collect()
            }),
        }
    }

    /// [`Model::rollout`] for an FNO checkpoint: each step encodes the last H buffer states.
    pub(super) fn fno_rollout(
        &self,
        f: &Fno,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
        steps: Option<usize>,
    ) -> RolloutOutput {
        let n = x.len().min(u.len()).min(w.len());
        let h = self.history;
        if n <= h {
            return RolloutOutput {
                mean: Vec::new(),
                physics_mean: self.has_physics().then(Vec::new),
            };
        }
        let kmax = steps.map_or(n - h, |s| s.min(n - h));
        let mut buf: Vec<[f64; 12]> = Vec::with_capacity(h + kmax);
        buf.extend_from_slice(&x[..h]);
        for k in 0..kmax {
            let o = self.fno_predict(f, |j| (&buf[k + j], &u[k + j], &w[k + j]));
            buf.push(o.mean);
        }
        let physics_mean = self.has_physics().then(|| {
            let mut xs = x[h - 1];
            (0..kmax)
                .map(|k| {
                    let t = h - 1 + k;
                    xs = self.physics_step(&xs, &u[t], &w[t]).expect("physics");
                    xs
                })
                .collect()
        });
        RolloutOutput {
            mean: buf[h..].to_vec(),
            physics_mean,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gelu_tanh_matches_its_formula_and_limits() {
        assert_eq!(gelu_tanh(0.0), 0.0);
        assert!((gelu_tanh(10.0) - 10.0).abs() < 1e-12);
        assert!(gelu_tanh(-10.0).abs() < 1e-12);
        // 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3))) at x = 1
        let want = 0.5 * (1.0 + ((2.0 / std::f64::consts::PI).sqrt() * 1.044715f64).tanh());
        assert!((gelu_tanh(1.0) - want).abs() < 1e-15);
    }
}
