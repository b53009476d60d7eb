//! The network's layers: the one-layer GRU encoder and the `Linear → tanh → Linear`
//! heads of docs/checkpoint-format.md §3-5, with their widths.
//!
//! Weights are held transposed (one row per input), so that a product streams the rows
//! past a block of outputs held in registers. The GRU's recurrence runs in the packed
//! copies of `W_hh` it holds, float64 and float32: the windows of a flight in lockstep
//! (`gru_kernel`), one window at batch 1 (`gru_one`: the one-window, rollout and stream
//! paths, which differ only in how they form a step's input projection).

use super::gru_kernel::Lockstep;
use super::gru_one::OneStep;
use super::simd::{avx2, avx512, dispatch, tanh_fast};

/// Input width of the GRU without innovation inputs: `[z, dz]` (and of the FNO's lift).
pub(crate) const GRU_IN: usize = 38;
/// Width of the per-sample feature vectors `z` and `dz`, and of the current-feature
/// vector `c` the gate and log-variance heads read beside the embedding.
pub(crate) const FEAT: usize = 19;
/// Width of the innovation inputs `i` (§3a), read after `dz` when the card turns them on.
pub(crate) const INNOV: usize = 6;
/// Widest per-sample difference part `[dz, i]`: buffers for either width are this long.
pub(crate) const DZ_MAX: usize = FEAT + INNOV;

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
    let mut c0 = 0;
    while c0 + BLK <= n {
        outputs::<BLK, F>(out, bias, x, w_t, n, c0);
        c0 += BLK;
    }
    // The rest (all of the 6- and 12-wide output layers of the heads) in register blocks
    // of 8, 4, 2, 1: one output after the other waited on each FMA's latency, half the
    // heads' time. Each output's order of terms, so its bits, stays the same.
    while c0 + 8 <= n {
        outputs::<8, F>(out, bias, x, w_t, n, c0);
        c0 += 8;
    }
    if c0 + 4 <= n {
        outputs::<4, F>(out, bias, x, w_t, n, c0);
        c0 += 4;
    }
    if c0 + 2 <= n {
        outputs::<2, F>(out, bias, x, w_t, n, c0);
        c0 += 2;
    }
    if c0 < n {
        outputs::<1, F>(out, bias, x, w_t, n, c0);
    }
}

/// Outputs `c0 .. c0 + W` of [`matvec_blk`], accumulated in registers over the inputs.
#[inline(always)]
fn outputs<const W: usize, const F: bool>(
    out: &mut [f64],
    bias: Option<&[f64]>,
    x: &[f64],
    w_t: &[f64],
    n: usize,
    c0: usize,
) {
    let fma = |a: f64, b: f64, c: f64| if F { a.mul_add(b, c) } else { a * b + c };
    let mut acc = [0.0; W];
    if let Some(b) = bias {
        acc.copy_from_slice(&b[c0..c0 + W]);
    }
    for (k, &xk) in x.iter().enumerate() {
        let row: &[f64; W] = w_t[k * n + c0..k * n + c0 + W]
            .try_into()
            .expect("W values");
        for l in 0..W {
            acc[l] = fma(xk, row[l], acc[l]);
        }
    }
    out[c0..c0 + W].copy_from_slice(&acc);
}

/// A one-layer GRU with PyTorch's gate order (r, z, n).
#[derive(Debug, Clone)]
pub(crate) struct Gru {
    /// Hidden size.
    pub nh: usize,
    /// `weight_ih_l0` transposed: `[GRU_IN][3 nh]`.
    pub w_ih_t: Vec<f64>,
    /// `bias_ih_l0`.
    pub b_ih: Vec<f64>,
    /// `bias_hh_l0`.
    b_hh: Vec<f64>,
    /// `W_hh`, `b_hh` packed for the lockstep kernel at float64 (`gru_kernel`).
    pub lock64: Lockstep<f64>,
    /// The same at float32.
    pub lock32: Lockstep<f32>,
    /// `W_hh`, `b_hh` packed for the batch-1 kernel at float64 (`gru_one`).
    pub one64: OneStep<f64>,
    /// The same at float32.
    pub one32: OneStep<f32>,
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
            one64: OneStep::new(nh, &w_hh_t, b_hh),
            one32: OneStep::new(nh, &w_hh_t, b_hh),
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

#[cfg(test)]
mod tests {
    use super::super::simd::{avx2, dispatch};
    use super::matvec_t;

    /// The output blocks (64 or 32 wide, then 8, 4, 2, 1 for the rest) keep every
    /// output's sum in its old order: `bias` first, then the inputs in turn, fused where
    /// the CPU has FMA. So each output is bit for bit the plain sequential sum, for
    /// widths that exercise every block size (the heads' 6 and 12 among them).
    #[test]
    fn matvec_tail_blocks_keep_each_sum_order() {
        let mut rnd = super::super::gru_kernel::testing::rng(99);
        for &(k, n) in &[
            (64, 6),
            (64, 12),
            (83, 64),
            (19, 1),
            (7, 3),
            (70, 77),
            (5, 135),
        ] {
            let x: Vec<f64> = (0..k).map(|_| rnd()).collect();
            let w_t: Vec<f64> = (0..k * n).map(|_| rnd()).collect();
            let b: Vec<f64> = (0..n).map(|_| rnd()).collect();
            let mut out = vec![0.0; n];
            dispatch(
                #[inline(always)]
                || matvec_t(&mut out, Some(&b), &x, &w_t, n),
            );
            let fused = avx2();
            for c in 0..n {
                let mut a = b[c];
                for (kk, &xk) in x.iter().enumerate() {
                    a = if fused {
                        xk.mul_add(w_t[kk * n + c], a)
                    } else {
                        xk * w_t[kk * n + c] + a
                    };
                }
                assert_eq!(out[c].to_bits(), a.to_bits(), "k {k} n {n} output {c}");
            }
        }
    }
}
