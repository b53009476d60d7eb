//! The network's layers: the one-layer GRU encoder and the `Linear → tanh → Linear`
//! heads of docs/checkpoint-format.md §3-5, with their widths.
//!
//! Weights are held transposed (one row per input), so that a product streams the rows
//! past a block of outputs held in registers. [`Gru::run_windows`] is the one loop over
//! a window's steps: every path of the forward pass (one window, a batch of windows, the
//! rollout, the stream) runs its windows through it and differs only in how it forms a
//! step's input projection.

use super::simd::{dispatch, sigmoid_fast, tanh_fast};

/// Input width of the GRU: `[z, dz]`.
pub(crate) const GRU_IN: usize = 38;
/// Width of the per-sample feature vectors `z` and `dz`, and of the current-feature
/// vector `c` the gate and log-variance heads read beside the embedding.
pub(crate) const FEAT: usize = 19;

/// `w` (`rows × cols`, row-major) transposed.
fn transpose(w: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    let mut t = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

/// `out = bias + Wᵀ x` for `w_t` holding `W` transposed (`x.len()` rows of `n`):
/// register-blocked over 32 outputs (8 AVX2 accumulators), so each output block stays
/// in registers while the rows stream past. Plain multiply and add (no `mul_add`: where
/// the FMA feature is not enabled at compile time it would become a slow library call).
#[inline(always)]
fn matvec_t(out: &mut [f64], bias: Option<&[f64]>, x: &[f64], w_t: &[f64], n: usize) {
    const BLK: usize = 32;
    let full = n / BLK * BLK;
    let mut c0 = 0;
    while c0 < full {
        let mut acc = [0.0; BLK];
        if let Some(b) = bias {
            acc.copy_from_slice(&b[c0..c0 + BLK]);
        }
        for (k, &xk) in x.iter().enumerate() {
            let row = &w_t[k * n + c0..k * n + c0 + BLK];
            for l in 0..BLK {
                acc[l] += xk * row[l];
            }
        }
        out[c0..c0 + BLK].copy_from_slice(&acc);
        c0 += BLK;
    }
    for c in full..n {
        let mut a = bias.map_or(0.0, |b| b[c]);
        for (k, &xk) in x.iter().enumerate() {
            a += xk * w_t[k * n + c];
        }
        out[c] = a;
    }
}

/// A one-layer GRU with PyTorch's gate order (r, z, n).
#[derive(Debug, Clone)]
pub(crate) struct Gru {
    /// Hidden size.
    pub nh: usize,
    /// `weight_ih_l0` transposed: `[GRU_IN][3 nh]`.
    pub w_ih_t: Vec<f64>,
    /// `weight_hh_l0` transposed: `[nh][3 nh]`.
    w_hh_t: Vec<f64>,
    /// `bias_ih_l0`.
    pub b_ih: Vec<f64>,
    /// `bias_hh_l0`.
    b_hh: Vec<f64>,
}

/// How [`Gru::run_windows`] forms the hidden projection `b_hh + W_hh h` of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Hidden {
    /// One window: a matrix-vector product, the bias first.
    One,
    /// This many windows at once: one matrix-matrix product (`dgemm`) over every
    /// window's hidden state, the bias added to each row after.
    Batch(usize),
}

impl Gru {
    /// A GRU from PyTorch's tensors (`w_ih` is `[3 nh][inp]`, `w_hh` is `[3 nh][nh]`).
    pub fn new(
        nh: usize,
        inp: usize,
        w_ih: &[f64],
        w_hh: &[f64],
        b_ih: &[f64],
        b_hh: &[f64],
    ) -> Gru {
        Gru {
            nh,
            w_ih_t: transpose(w_ih, 3 * nh, inp),
            w_hh_t: transpose(w_hh, 3 * nh, nh),
            b_ih: b_ih.to_vec(),
            b_hh: b_hh.to_vec(),
        }
    }

    /// `out = [b_ih +] W_ih[:, col0..col0 + v.len()] v`.
    #[inline(always)]
    pub fn project(&self, col0: usize, v: &[f64], out: &mut [f64], with_bias: bool) {
        let g3 = 3 * self.nh;
        let w = &self.w_ih_t[col0 * g3..(col0 + v.len()) * g3];
        matvec_t(
            out,
            if with_bias { Some(&self.b_ih) } else { None },
            v,
            w,
            g3,
        );
    }

    /// `out = b_hh + W_hh h` at batch 1.
    #[inline(always)]
    fn hidden_proj(&self, h: &[f64], out: &mut [f64]) {
        matvec_t(out, Some(&self.b_hh), h, &self.w_hh_t, 3 * self.nh);
    }

    /// The gate update for one sample: `gi` input projection (bias included), `gh`
    /// hidden projection (bias included), `h` updated in place.
    #[inline(always)]
    fn cell(&self, gi: &[f64], gh: &[f64], h: &mut [f64]) {
        let nh = self.nh;
        let (gir, rest) = gi.split_at(nh);
        let (giz, gin) = rest.split_at(nh);
        let (ghr, rest) = gh.split_at(nh);
        let (ghz, ghn) = rest.split_at(nh);
        let (gin, ghn, h) = (&gin[..nh], &ghn[..nh], &mut h[..nh]);
        for j in 0..nh {
            let r = sigmoid_fast(gir[j] + ghr[j]);
            let z = sigmoid_fast(giz[j] + ghz[j]);
            let n = tanh_fast(gin[j] + r * ghn[j]);
            h[j] = (1.0 - z) * n + z * h[j];
        }
    }

    /// Runs windows of `steps` samples from `h_0 = 0`, the one window loop of the
    /// forward pass. At each step `k`, for each window `b` (in order), `input(k, b, gi)`
    /// writes the step's input projection `b_ih + W_ih g_k` into `gi` (`3 nh`), then the
    /// window's hidden state (`h[b nh..(b + 1) nh]`) takes the gate update with the
    /// hidden projection formed as `hidden` says. `gh` holds `3 nh` per window.
    ///
    /// Allocates nothing; `#[inline(always)]` so that it is compiled into the caller's
    /// [`dispatch`] (AVX2) context with `input` inlined.
    #[inline(always)]
    pub fn run_windows(
        &self,
        hidden: Hidden,
        steps: usize,
        gi: &mut [f64],
        gh: &mut [f64],
        h: &mut [f64],
        mut input: impl FnMut(usize, usize, &mut [f64]),
    ) {
        let (nh, g3) = (self.nh, 3 * self.nh);
        h.fill(0.0);
        for k in 0..steps {
            match hidden {
                Hidden::One => {
                    input(k, 0, gi);
                    self.hidden_proj(h, gh);
                    self.cell(gi, gh, h);
                }
                Hidden::Batch(b) => {
                    // gh = H · W_hhᵀ (b × 3 nh); the bias is added per row below.
                    // SAFETY: `h` holds b × nh values, `gh` b × 3 nh, `w_hh_t` nh × 3 nh,
                    // all row-major with the strides given.
                    unsafe {
                        matrixmultiply::dgemm(
                            b,
                            nh,
                            g3,
                            1.0,
                            h.as_ptr(),
                            nh as isize,
                            1,
                            self.w_hh_t.as_ptr(),
                            g3 as isize,
                            1,
                            0.0,
                            gh.as_mut_ptr(),
                            g3 as isize,
                            1,
                        );
                    }
                    for bi in 0..b {
                        input(k, bi, gi);
                        let ghr = &mut gh[bi * g3..(bi + 1) * g3];
                        for (v, bb) in ghr.iter_mut().zip(&self.b_hh) {
                            *v += bb;
                        }
                        self.cell(gi, ghr, &mut h[bi * nh..(bi + 1) * nh]);
                    }
                }
            }
        }
    }
}

/// `Linear(inp, hid) → tanh → Linear(hid, out)`.
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    inp: usize,
    hid: usize,
    out: usize,
    w0_t: Vec<f64>,
    b0: Vec<f64>,
    w2_t: Vec<f64>,
    b2: Vec<f64>,
}

impl Mlp {
    /// A head from PyTorch's tensors (`w0` is `[hid][inp]`, `w2` is `[out][hid]`).
    pub fn new(
        inp: usize,
        hid: usize,
        out: usize,
        w0: &[f64],
        b0: &[f64],
        w2: &[f64],
        b2: &[f64],
    ) -> Mlp {
        Mlp {
            inp,
            hid,
            out,
            w0_t: transpose(w0, hid, inp),
            b0: b0.to_vec(),
            w2_t: transpose(w2, out, hid),
            b2: b2.to_vec(),
        }
    }

    /// Evaluates the head; `tmp` has length `hid`, `out` length `out`.
    #[inline]
    pub fn forward(&self, x: &[f64], tmp: &mut [f64], out: &mut [f64]) {
        debug_assert_eq!(x.len(), self.inp);
        dispatch(
            #[inline(always)]
            || {
                matvec_t(tmp, Some(&self.b0), x, &self.w0_t, self.hid);
                for t in tmp.iter_mut() {
                    *t = tanh_fast(*t);
                }
                matvec_t(out, Some(&self.b2), tmp, &self.w2_t, self.out);
            },
        )
    }
}
