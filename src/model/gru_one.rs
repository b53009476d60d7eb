//! The batch-1 GRU recurrence of [`Model::rollout`](super::Model::rollout),
//! [`Model::predict_one`](super::Model::predict_one) and the stream, at float64 or
//! float32: one window of H steps, each step `W_hh h` (`[3 nh × nh] · [nh]`) fused with
//! the gate update.
//!
//! At batch 1 a step is a matrix-vector product that reads every weight of `W_hh` once
//! (98 KB at float64, 49 KB at float32, against a 48 KB L1), so its speed is the speed
//! the weights arrive at. The hidden units are cut into blocks of `U` units whose `3 U`
//! gate rows are stored together, input by input (a panel streamed front to back), and
//! each block's `r`, `z`, `n` rows accumulate in registers and go straight into the gate
//! update of those units, so the hidden projection is never stored. The blocks are
//! walked forwards at even steps and backwards at odd ones: the blocks read last at one
//! step are the ones still in L1 when the next step starts. The step from `h_0 = 0`
//! skips the product (it is `b_hh`).
//!
//! float64 gives bit for bit what the plain matrix-vector product and gate loop gave
//! (each sum is still `b_hh` first, then the inputs in order, fused where the CPU has
//! FMA; the gate functions are `simd`'s, unfused), so the float64 rollout and its
//! reports are unchanged. float32 fuses the gate math too and stays within the float32
//! parity bounds (tests/model_parity.rs).

use super::gru_kernel::{isa, madd, sigmoid_lanes, tanh_lanes, Isa, Real};
use super::layers::Gru;
use super::Precision;

/// A float type of the batch-1 kernel, with its unit block and gate form.
pub(crate) trait OneReal: Real {
    /// Runs [`OneStep::run`] with the kernel for `k`'s code path.
    fn run_one<I: FnMut(usize, &mut [f64])>(
        k: &OneStep<Self>,
        steps: usize,
        s: &mut OneScratch<Self>,
        input: I,
    );
    /// Units per block.
    const UNITS: usize;
    /// Whether the gate math is fused too (the kernel's `G`).
    const FUSED_GATES: bool;
}

impl OneReal for f64 {
    // Blocks of 16 units: 6 accumulator chains per input instead of 3 (8 units), so
    // the FMA latency is hidden. Zen 5 (AVX-512), one-thread rollout per step: 16 units
    // 0.038 ms, 8 units 0.046, 32 units 0.050. The AVX-512 machine of 2026-12-15 had
    // 8 units 1.25 µs per GRU step against 1.29 (16) and 1.33 (32): a 3 % loss there
    // against 17 % gained here.
    const UNITS: usize = 16;
    const FUSED_GATES: bool = false;
    #[inline(always)]
    fn run_one<I: FnMut(usize, &mut [f64])>(
        k: &OneStep<f64>,
        steps: usize,
        s: &mut OneScratch<f64>,
        input: I,
    ) {
        match k.isa {
            // SAFETY: `isa()` found the features these kernels are compiled for.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { one_avx512::<f64, 16, true, false, I>(k, steps, s, input) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { one_avx2::<f64, 16, true, false, I>(k, steps, s, input) },
            _ => one_generic::<f64, 16, false, false, I>(k, steps, s, input),
        }
    }
}

impl OneReal for f32 {
    // Measured as for f64: blocks of 32 units 0.27 µs per step (16: 0.41, 64: 0.52).
    const UNITS: usize = 32;
    const FUSED_GATES: bool = true;
    #[inline(always)]
    fn run_one<I: FnMut(usize, &mut [f64])>(
        k: &OneStep<f32>,
        steps: usize,
        s: &mut OneScratch<f32>,
        input: I,
    ) {
        match k.isa {
            // SAFETY: as for f64.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { one_avx512::<f32, 32, true, true, I>(k, steps, s, input) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { one_avx2::<f32, 32, true, true, I>(k, steps, s, input) },
            _ => one_generic::<f32, 32, false, false, I>(k, steps, s, input),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn one_avx512<
    T: Real,
    const U: usize,
    const F: bool,
    const G: bool,
    I: FnMut(usize, &mut [f64]),
>(
    k: &OneStep<T>,
    steps: usize,
    s: &mut OneScratch<T>,
    input: I,
) {
    one_generic::<T, U, F, G, I>(k, steps, s, input)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn one_avx2<
    T: Real,
    const U: usize,
    const F: bool,
    const G: bool,
    I: FnMut(usize, &mut [f64]),
>(
    k: &OneStep<T>,
    steps: usize,
    s: &mut OneScratch<T>,
    input: I,
) {
    one_generic::<T, U, F, G, I>(k, steps, s, input)
}

/// `W_hh` and `b_hh` of a GRU packed for the batch-1 kernel.
#[derive(Debug, Clone)]
pub(crate) struct OneStep<T> {
    pub(super) nh: usize,
    /// Units in blocks of [`OneReal::UNITS`], the last `nh % UNITS` singly: the block at
    /// unit `j0` of `jb` units holds, for each input `kk`, the `3 jb` weights
    /// `W_hh[gate nh + j0 + j][kk]` (gate r, z, n outer; j inner) at `3 nh j0 + 3 jb kk`.
    w: Vec<T>,
    /// `b_hh` (r, z, n).
    b: Vec<T>,
    /// The code path.
    pub(super) isa: Isa,
}

/// Working memory of [`OneStep::run`]; [`OneScratch::h`] is the result.
#[derive(Debug, Clone, Default)]
pub(crate) struct OneScratch<T> {
    gi64: Vec<f64>,
    gi: Vec<T>,
    ha: Vec<T>,
    hb: Vec<T>,
    /// The final hidden state of the last [`OneStep::run`], float64.
    pub h: Vec<f64>,
}

impl<T: OneReal> OneScratch<T> {
    /// Resizes for hidden size `nh` (no allocation once sized).
    pub fn fit(&mut self, nh: usize) {
        self.gi64.resize(3 * nh, 0.0);
        self.gi.resize(3 * nh, T::ZERO);
        self.ha.resize(nh, T::ZERO);
        self.hb.resize(nh, T::ZERO);
        self.h.resize(nh, 0.0);
    }
}

impl<T: OneReal> OneStep<T> {
    /// Packs `w_hh_t` (`W_hh` transposed, `[nh][3 nh]`) and `b_hh` for this CPU.
    pub fn new(nh: usize, w_hh_t: &[f64], b_hh: &[f64]) -> OneStep<T> {
        OneStep::new_for(isa(), nh, w_hh_t, b_hh)
    }

    /// [`OneStep::new`] for a given code path (the CPU must have it).
    pub fn new_for(isa: Isa, nh: usize, w_hh_t: &[f64], b_hh: &[f64]) -> OneStep<T> {
        let g3 = 3 * nh;
        let mut w = Vec::with_capacity(nh * g3);
        for (j0, jb) in blocks(nh, T::UNITS) {
            for kk in 0..nh {
                for gate in 0..3 {
                    for jj in 0..jb {
                        w.push(T::of(w_hh_t[kk * g3 + gate * nh + j0 + jj]));
                    }
                }
            }
        }
        OneStep {
            nh,
            w,
            b: b_hh.iter().map(|&v| T::of(v)).collect(),
            isa,
        }
    }

    /// Runs one window of `steps` steps from `h_0 = 0`. At step `k`, `input(k, gi)`
    /// writes the step's input projection `b_ih + W_ih g_k` (`3 nh`, float64) into `gi`;
    /// the final state is left in `s.h`. `s` is sized here if it is not.
    ///
    /// `#[inline(always)]`, with `input` marked so too at the call, so that `input` is
    /// compiled into the kernel's `target_feature` code.
    #[inline(always)]
    pub fn run(&self, steps: usize, s: &mut OneScratch<T>, input: impl FnMut(usize, &mut [f64])) {
        s.fit(self.nh);
        T::run_one(self, steps, s, input);
    }
}

/// Working memory of [`run_window`] at either precision.
#[derive(Debug, Clone, Default)]
pub(crate) struct WindowScratch {
    f64: OneScratch<f64>,
    f32: OneScratch<f32>,
}

impl WindowScratch {
    /// Scratch sized for hidden size `nh` at both precisions, so that [`run_window`]
    /// allocates nothing.
    pub fn new(nh: usize) -> WindowScratch {
        let mut s = WindowScratch::default();
        s.f64.fit(nh);
        s.f32.fit(nh);
        s
    }
}

/// Runs one window of `steps` steps of `gru` at precision `p` (see [`OneStep::run`]);
/// returns the final hidden state (float64).
#[inline(always)]
pub(crate) fn run_window<'s>(
    gru: &Gru,
    p: Precision,
    steps: usize,
    s: &'s mut WindowScratch,
    input: impl FnMut(usize, &mut [f64]),
) -> &'s [f64] {
    match p {
        Precision::F64 => {
            gru.one64.run(steps, &mut s.f64, input);
            &s.f64.h
        }
        Precision::F32 => {
            gru.one32.run(steps, &mut s.f32, input);
            &s.f32.h
        }
    }
}

/// The unit blocks `(j0, jb)` of `nh` units: `nh / u` blocks of `u`, then single units.
fn blocks(nh: usize, u: usize) -> impl Iterator<Item = (usize, usize)> {
    let full = nh / u;
    (0..full)
        .map(move |b| (b * u, u))
        .chain((full * u..nh).map(|j| (j, 1)))
}

/// The kernel body, inlined into each `target_feature` wrapper. `F`: fused multiply-adds
/// in the product; `G`: fused gate math too (float32 only; float64 keeps the unfused
/// gate expressions of `simd`).
#[inline(always)]
fn one_generic<T: Real, const U: usize, const F: bool, const G: bool, I>(
    k: &OneStep<T>,
    steps: usize,
    s: &mut OneScratch<T>,
    mut input: I,
) where
    I: FnMut(usize, &mut [f64]),
{
    let nh = k.nh;
    let g3 = 3 * nh;
    let (gi64, gi) = (&mut s.gi64[..g3], &mut s.gi[..g3]);
    let (mut ha, mut hb) = (&mut s.ha[..nh], &mut s.hb[..nh]);
    ha.fill(T::ZERO);
    for step in 0..steps {
        input(step, gi64);
        for (o, v) in gi.iter_mut().zip(gi64.iter()) {
            *o = T::of(*v);
        }
        let first = step == 0;
        // Plain loops, no closure: a closure called through `for_each` was left out of
        // line, outside the `target_feature` code (and `mul_add` became a libm call).
        let full = nh / U;
        if step % 2 == 0 {
            for b in 0..full {
                unit_block::<T, U, F, G>(k, b * U, first, gi, ha, hb);
            }
            for j in full * U..nh {
                unit_block::<T, 1, F, G>(k, j, first, gi, ha, hb);
            }
        } else {
            for j in (full * U..nh).rev() {
                unit_block::<T, 1, F, G>(k, j, first, gi, ha, hb);
            }
            for b in (0..full).rev() {
                unit_block::<T, U, F, G>(k, b * U, first, gi, ha, hb);
            }
        }
        std::mem::swap(&mut ha, &mut hb);
    }
    for (o, v) in s.h.iter_mut().zip(ha.iter()) {
        *o = v.to_f64();
    }
}

/// The gate rows of units `j0 .. j0 + J` and their update: reads `ha` (the state before
/// the step; all zero when `first`, and the product is then skipped), writes `hb`.
#[inline(always)]
pub(super) fn unit_block<T: Real, const J: usize, const F: bool, const G: bool>(
    k: &OneStep<T>,
    j0: usize,
    first: bool,
    gi: &[T],
    ha: &[T],
    hb: &mut [T],
) {
    let nh = k.nh;
    let (mut ar, mut az, mut an): ([T; J], [T; J], [T; J]) =
        (row(&k.b, j0), row(&k.b, nh + j0), row(&k.b, 2 * nh + j0));
    if !first {
        let w = &k.w[3 * nh * j0..3 * nh * (j0 + J)];
        (ar, az, an) = accumulate::<T, J, F>(ar, az, an, w, ha);
    }
    let (gr, gz, gn): ([T; J], [T; J], [T; J]) =
        (row(gi, j0), row(gi, nh + j0), row(gi, 2 * nh + j0));
    let hold: [T; J] = row(ha, j0);
    for j in 0..J {
        ar[j] = gr[j] + ar[j];
        az[j] = gz[j] + az[j];
    }
    sigmoid_lanes::<T, J, G>(&mut ar);
    sigmoid_lanes::<T, J, G>(&mut az);
    for j in 0..J {
        an[j] = if G {
            madd::<T, true>(ar[j], an[j], gn[j])
        } else {
            gn[j] + ar[j] * an[j]
        };
    }
    tanh_lanes::<T, J, G>(&mut an);
    let out = &mut hb[j0..j0 + J];
    for j in 0..J {
        out[j] = if G {
            madd::<T, true>(az[j], hold[j] - an[j], an[j])
        } else {
            (T::ONE - az[j]) * an[j] + az[j] * hold[j]
        };
    }
}

/// `s[o .. o + J]` as an array.
#[inline(always)]
fn row<T: Real, const J: usize>(s: &[T], o: usize) -> [T; J] {
    let mut a = [T::ZERO; J];
    a.copy_from_slice(&s[o..o + J]);
    a
}

/// `acc += W_block h` over the `nh` inputs, in input order (accumulators by value, as
/// in `gru_kernel::accumulate`).
#[inline(always)]
#[allow(clippy::type_complexity)]
fn accumulate<T: Real, const J: usize, const F: bool>(
    mut ar: [T; J],
    mut az: [T; J],
    mut an: [T; J],
    w: &[T],
    h: &[T],
) -> ([T; J], [T; J], [T; J]) {
    for (wk, &hk) in w.chunks_exact(3 * J).zip(h) {
        for j in 0..J {
            ar[j] = madd::<T, F>(hk, wk[j], ar[j]);
            az[j] = madd::<T, F>(hk, wk[J + j], az[j]);
            an[j] = madd::<T, F>(hk, wk[2 * J + j], an[j]);
        }
    }
    (ar, az, an)
}

#[cfg(test)]
mod tests {
    use super::super::gru_kernel::testing;
    use super::super::simd::{sigmoid_fast, tanh_fast};
    use super::*;

    /// The plain batch-1 GRU the rollout ran before this kernel: `gh = b_hh + W_hh h`
    /// (inputs in order, fused when `fma`), then the unfused gate loop.
    fn plain(nh: usize, w_hh_t: &[f64], b_hh: &[f64], gis: &[Vec<f64>], fma: bool) -> Vec<f64> {
        let g3 = 3 * nh;
        let mut h: Vec<f64> = vec![0.0; nh];
        for gi in gis {
            let gh: Vec<f64> = (0..g3)
                .map(|g| {
                    let mut a: f64 = b_hh[g];
                    for kk in 0..nh {
                        let w = w_hh_t[kk * g3 + g];
                        a = if fma {
                            h[kk].mul_add(w, a)
                        } else {
                            h[kk] * w + a
                        };
                    }
                    a
                })
                .collect();
            for j in 0..nh {
                let r = sigmoid_fast(gi[j] + gh[j]);
                let z = sigmoid_fast(gi[nh + j] + gh[nh + j]);
                let n = tanh_fast(gi[2 * nh + j] + r * gh[2 * nh + j]);
                h[j] = (1.0 - z) * n + z * h[j];
            }
        }
        h
    }

    /// Every path this CPU has: float64 bit for bit the plain GRU (so the float64
    /// rollout is unchanged), float32 within 1e-5; hidden sizes that are and are not a
    /// multiple of the unit blocks, odd and even step counts (both walk orders).
    #[test]
    fn one_step_matches_plain_gru() {
        let mut rnd = testing::rng(777);
        let paths = testing::paths();
        for (nh, steps) in [(64usize, 7usize), (37, 6), (5, 3)] {
            let g3 = 3 * nh;
            let w_hh_t: Vec<f64> = (0..nh * g3).map(|_| rnd()).collect();
            let b_hh: Vec<f64> = (0..g3).map(|_| rnd()).collect();
            let gis: Vec<Vec<f64>> = (0..steps)
                .map(|_| (0..g3).map(|_| 3.0 * rnd()).collect())
                .collect();
            for &isa in paths {
                let fma = isa != Isa::Scalar;
                let want = plain(nh, &w_hh_t, &b_hh, &gis, fma);
                let k64 = OneStep::<f64>::new_for(isa, nh, &w_hh_t, &b_hh);
                let mut s = OneScratch::<f64>::default();
                // Run twice: the scratch's leftovers from the first run must not matter.
                for _ in 0..2 {
                    k64.run(steps, &mut s, |kk, gi| gi.copy_from_slice(&gis[kk]));
                    assert_eq!(s.h, want, "{isa:?} f64 nh {nh} steps {steps}");
                }
                let k32 = OneStep::<f32>::new_for(isa, nh, &w_hh_t, &b_hh);
                let mut s = OneScratch::<f32>::default();
                k32.run(steps, &mut s, |kk, gi| gi.copy_from_slice(&gis[kk]));
                for (j, (a, b)) in s.h.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-5,
                        "{isa:?} f32 nh {nh} unit {j}: {a} vs {b}"
                    );
                }
            }
        }
    }
}
