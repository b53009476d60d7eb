//! The network's layers: the one-layer GRU encoder and the `Linear → tanh → Linear`
//! heads of docs/checkpoint-format.md §3-5, with their widths.
//!
//! Weights are held transposed (one row per input), so that a product streams the rows
//! past a block of outputs held in registers. [`Gru::run_windows`] is the one loop over
//! a window's steps at batch 1: the one-window, rollout and stream paths run their
//! windows through it and differ only in how they form a step's input projection. The
//! windows of a flight run in lockstep instead, through the packed copies of `W_hh` the
//! GRU holds for `gru_kernel` (float64 and float32).

use super::gru_kernel::Lockstep;
use super::simd::{avx2, avx512, dispatch, sigmoid_fast, tanh_fast};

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
/// register-blocked over `BLK` outputs, so each output block stays in registers while the
/// rows stream past: 64 on AVX-512 (8 accumulators of 8), else 32. Fused multiply-adds
/// where the CPU has FMA ([`avx2`]; called inside [`dispatch`], the FMA branch is only
/// taken in the AVX2/AVX-512 builds), multiply then add elsewhere (where `mul_add` would
/// be a slow library call).
#[inline(always)]
fn matvec_t(out: &mut [f64], bias: Option<&[f64]>, x: &[f64], w_t: &[f64], n: usize) {
    if avx512() {
        matvec_blk::<64, true>(out, bias, x, w_t, n)
    } else if avx2() {
        matvec_blk::<32, true>(out, bias, x, w_t, n)
    } else {
        matvec_blk::<32, false>(out, bias, x, w_t, n)
    }
}

#[inline(always)]
fn matvec_blk<const BLK: usize, const F: bool>(
    out: &mut [f64],
    bias: Option<&[f64]>,
    x: &[f64],
    w_t: &[f64],
    n: usize,
) {
    let fma = |a: f64, b: f64, c: f64| if F { a.mul_add(b, c) } else { a * b + c };
    let full = n / BLK * BLK;
    let mut c0 = 0;
    while c0 < full {
        let mut acc = [0.0; BLK];
        if let Some(b) = bias {
            acc.copy_from_slice(&b[c0..c0 + BLK]);
        }
        for (k, &xk) in x.iter().enumerate() {
            let row: &[f64; BLK] = w_t[k * n + c0..k * n + c0 + BLK]
                .try_into()
                .expect("BLK values");
            for l in 0..BLK {
                acc[l] = fma(xk, row[l], acc[l]);
            }
        }
        out[c0..c0 + BLK].copy_from_slice(&acc);
        c0 += BLK;
    }
    for c in full..n {
        let mut a = bias.map_or(0.0, |b| b[c]);
        for (k, &xk) in x.iter().enumerate() {
            a = fma(xk, w_t[k * n + c], a);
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
    /// `W_hh`, `b_hh` packed for the lockstep kernel at float64 (`gru_kernel`).
    pub lock64: Lockstep<f64>,
    /// The same at float32.
    pub lock32: Lockstep<f32>,
}

/// How [`Gru::run_windows`] forms the hidden projection `b_hh + W_hh h` of a step (the
/// batched windows of a flight run in `gru_kernel` instead).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Hidden {
    /// One window: a matrix-vector product, the bias first.
    One,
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
        let w_hh_t = transpose(w_hh, 3 * nh, nh);
        Gru {
            nh,
            w_ih_t: transpose(w_ih, 3 * nh, inp),
            lock64: Lockstep::new(nh, &w_hh_t, b_hh),
            lock32: Lockstep::new(nh, &w_hh_t, b_hh),
            w_hh_t,
            b_ih: b_ih.to_vec(),
            b_hh: b_hh.to_vec(),
        }
    }

    /// `bias_hh_l0`.
    pub fn b_hh(&self) -> &[f64] {
        &self.b_hh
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
        h.fill(0.0);
        for k in 0..steps {
            match hidden {
                Hidden::One => {
                    input(k, 0, gi);
                    self.hidden_proj(h, gh);
                    self.cell(gi, gh, h);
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
