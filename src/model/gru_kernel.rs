//! The lockstep batched GRU of [`Model::one_step_flight`](super::Model::one_step_flight),
//! at float64 or float32.
//!
//! The windows of a flight advance through their H steps together, `L` windows (lanes)
//! at a time. Everything is held transposed, one row of `L` lanes per hidden unit or gate
//! row, so the hidden product of a step is `GHᵀ = W_hh Hᵀ` (`[3 nh × nh] · [nh × L]`) and the
//! gate math runs lane-wise on whole vectors. The product is register-blocked over `J`
//! hidden units: the `3 J` gate rows of units `j0 .. j0 + J` (`r`, `z` and `n` rows of
//! each) accumulate in registers over the `nh` inputs and the gate update of those units
//! follows at once, so `GH` is never stored. The step inputs (the per-sample projections
//! `P` and `P + Q` of `forward`, formed in float64 and held at `T`:
//! [`Real::step_rows`]) start the `r` and `z` accumulators.
//!
//! Three code paths, chosen at run time ([`Isa`]): AVX-512F (+FMA), AVX2+FMA, and plain
//! scalar code (multiply then add, no FMA) for other CPUs. The lane count per path:
//! [`Real::lanes`]. [`exp_lanes`], [`sigmoid_lanes`] and [`tanh_lanes`] are the
//! branch-free elementwise functions (error bounds on each).

use std::ops::{Add, Div, Mul, Sub};

/// The instruction set a kernel is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Isa {
    /// AVX-512F with FMA.
    Avx512,
    /// AVX2 with FMA.
    Avx2,
    /// Plain code (SSE2 on x86-64), no FMA.
    Scalar,
}

/// The best [`Isa`] this CPU runs (detected once). `USTAR_ISA=avx2|scalar` caps it (for
/// tests and benches of the other paths).
pub(crate) fn isa() -> Isa {
    use std::sync::OnceLock;
    static S: OnceLock<Isa> = OnceLock::new();
    *S.get_or_init(|| {
        let cap = std::env::var("USTAR_ISA").ok();
        let detected = detect();
        match (cap.as_deref(), detected) {
            (Some("scalar"), _) => Isa::Scalar,
            (Some("avx2"), Isa::Avx512) => Isa::Avx2,
            _ => detected,
        }
    })
}

/// The best [`Isa`] of this CPU, without the `USTAR_ISA` cap.
pub(crate) fn detect() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        let fma = std::is_x86_feature_detected!("fma");
        if fma && std::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if fma && std::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Scalar
}

/// A float type the kernel runs in (f32, f64).
pub(crate) trait Real:
    Copy
    + Default
    + PartialOrd
    + Send
    + Sync
    + std::fmt::Debug
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// From f64 (rounded to nearest).
    fn of(v: f64) -> Self;
    /// To f64 (exact).
    fn to_f64(self) -> f64;
    /// `self * a + b` fused (only called where FMA is enabled at compile time).
    fn fused(self, a: Self, b: Self) -> Self;
    /// `e^x` of one lane, branch-free (see [`exp_lanes`]).
    fn exp_one<const F: bool>(x: Self) -> Self;
    /// Lanes per block on `isa`.
    fn lanes(isa: Isa) -> usize;
    /// Units per register block on `isa`.
    fn units(isa: Isa) -> usize;
    /// Runs one block (see [`Lockstep::run_block`]) with the kernel for `isa`.
    fn run_block(k: &Lockstep<Self>, isa: Isa, b: &mut Block<'_, Self>);
    /// The step-input rows of [`Block`] from the float64 projections (`[3 nh][n]`
    /// each): `(P, P + Q)` rounded to this type, the sum formed in float64. At float64 a
    /// step input `(P + Q) + base` is then the sum it always was, bit for bit; at float32
    /// the kernel reads half the bytes, and one addition per lane and step is gone.
    fn step_rows(pt: Vec<f64>, qt: Vec<f64>) -> (Vec<Self>, Vec<Self>);
}

/// `a * b + c`, fused when `F` (FMA enabled in the calling context), else multiply then add.
#[inline(always)]
pub(crate) fn madd<T: Real, const F: bool>(a: T, b: T, c: T) -> T {
    if F {
        a.fused(b, c)
    } else {
        a * b + c
    }
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    const ONE: f64 = 1.0;
    #[inline(always)]
    fn of(v: f64) -> f64 {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn fused(self, a: f64, b: f64) -> f64 {
        self.mul_add(a, b)
    }
    /// Range reduction `x = k ln2 + r` (two-part ln2, |r| ≤ ln2/2), degree-13 Taylor
    /// polynomial (truncation < 1e-17), `2^k` from the exponent bits; x clamped to ±708.
    #[inline(always)]
    fn exp_one<const F: bool>(x: f64) -> f64 {
        const LOG2E: f64 = std::f64::consts::LOG2_E;
        const LN2_HI: f64 = 6.931_471_803_691_238e-1;
        const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
        const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52
        const C: [f64; 14] = [
            1.0 / 6_227_020_800.0,
            1.0 / 479_001_600.0,
            1.0 / 39_916_800.0,
            1.0 / 3_628_800.0,
            1.0 / 362_880.0,
            1.0 / 40_320.0,
            1.0 / 5_040.0,
            1.0 / 720.0,
            1.0 / 120.0,
            1.0 / 24.0,
            1.0 / 6.0,
            0.5,
            1.0,
            1.0,
        ];
        let x = x.clamp(-708.0, 708.0);
        let t = madd::<f64, F>(x, LOG2E, MAGIC);
        let k = t - MAGIC;
        let r = madd::<f64, F>(-k, LN2_LO, madd::<f64, F>(-k, LN2_HI, x));
        let mut p = C[0];
        for c in &C[1..] {
            p = madd::<f64, F>(p, r, *c);
        }
        let ki = (t.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
        p * f64::from_bits((ki.wrapping_add(1023) << 52) as u64)
    }
    fn lanes(isa: Isa) -> usize {
        match isa {
            Isa::Avx512 => 32,
            Isa::Avx2 => 12,
            Isa::Scalar => 4,
        }
    }
    fn units(isa: Isa) -> usize {
        match isa {
            Isa::Avx512 => 2,
            Isa::Avx2 => 1,
            Isa::Scalar => 2,
        }
    }
    fn run_block(k: &Lockstep<f64>, isa: Isa, b: &mut Block<'_, f64>) {
        match isa {
            // SAFETY: `isa()` found the features these kernels are compiled for.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { run_avx512::<f64, 32, 2>(k, b) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { run_avx2::<f64, 12, 1>(k, b) },
            _ => run_generic::<f64, 4, 2, false>(k, b),
        }
    }
    fn step_rows(pt: Vec<f64>, mut qt: Vec<f64>) -> (Vec<f64>, Vec<f64>) {
        // In place: no copy of the flight's rows.
        for (q, p) in qt.iter_mut().zip(&pt) {
            *q += *p;
        }
        (pt, qt)
    }
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    const ONE: f32 = 1.0;
    #[inline(always)]
    fn of(v: f64) -> f32 {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn fused(self, a: f32, b: f32) -> f32 {
        self.mul_add(a, b)
    }
    /// Range reduction as for f64 (|r| ≤ ln2/2), degree-7 Taylor polynomial (truncation
    /// < 3e-9), x clamped to ±87 (so `2^k` stays a normal float).
    #[inline(always)]
    fn exp_one<const F: bool>(x: f32) -> f32 {
        const LOG2E: f32 = std::f32::consts::LOG2_E;
        const LN2_HI: f32 = 355.0 / 512.0; // exact, 9 bits
        const LN2_LO: f32 = -2.121_944_4e-4;
        const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
        const C: [f32; 8] = [
            1.0 / 5_040.0,
            1.0 / 720.0,
            1.0 / 120.0,
            1.0 / 24.0,
            1.0 / 6.0,
            0.5,
            1.0,
            1.0,
        ];
        let x = x.clamp(-87.0, 87.0);
        let t = madd::<f32, F>(x, LOG2E, MAGIC);
        let k = t - MAGIC;
        let r = madd::<f32, F>(-k, LN2_LO, madd::<f32, F>(-k, LN2_HI, x));
        let mut p = C[0];
        for c in &C[1..] {
            p = madd::<f32, F>(p, r, *c);
        }
        let ki = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
        p * f32::from_bits((ki.wrapping_add(127) << 23) as u32)
    }
    fn lanes(isa: Isa) -> usize {
        match isa {
            Isa::Avx512 => 32,
            Isa::Avx2 => 24,
            Isa::Scalar => 4,
        }
    }
    fn units(isa: Isa) -> usize {
        match isa {
            Isa::Avx512 => 4,
            Isa::Avx2 => 1,
            Isa::Scalar => 2,
        }
    }
    fn run_block(k: &Lockstep<f32>, isa: Isa, b: &mut Block<'_, f32>) {
        match isa {
            // SAFETY: `isa()` found the features these kernels are compiled for.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { run_avx512::<f32, 32, 4>(k, b) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { run_avx2::<f32, 24, 1>(k, b) },
            _ => run_generic::<f32, 4, 2, false>(k, b),
        }
    }
    fn step_rows(pt: Vec<f64>, qt: Vec<f64>) -> (Vec<f32>, Vec<f32>) {
        let pq = pt.iter().zip(&qt).map(|(&p, &q)| (p + q) as f32).collect();
        (pt.iter().map(|&p| p as f32).collect(), pq)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn run_avx512<T: Real, const L: usize, const J: usize>(
    k: &Lockstep<T>,
    b: &mut Block<'_, T>,
) {
    run_generic::<T, L, J, true>(k, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2<T: Real, const L: usize, const J: usize>(k: &Lockstep<T>, b: &mut Block<'_, T>) {
    run_generic::<T, L, J, true>(k, b)
}

/// `e^x` lane-wise, branch-free. Relative error: f64 ≤ 1e-15 on [-708, 708]; f32 ≤ 5e-7
/// on [-87, 87] (tested: `exp_bounds`). Outside those ranges x is clamped.
#[cfg_attr(not(test), allow(dead_code))] // the gate functions call `exp_one` directly
#[inline(always)]
pub(crate) fn exp_lanes<T: Real, const L: usize, const F: bool>(x: &mut [T; L]) {
    for v in x.iter_mut() {
        *v = T::exp_one::<F>(*v);
    }
}

/// Logistic sigmoid `1 / (1 + e^-x)` lane-wise. Absolute error: f64 ≤ 5e-16, f32 ≤ 3e-7
/// (tested: `gate_function_bounds`); saturates to 0 and 1 as x → ∓∞.
#[inline(always)]
pub(crate) fn sigmoid_lanes<T: Real, const L: usize, const F: bool>(x: &mut [T; L]) {
    for v in x.iter_mut() {
        *v = T::ONE / (T::ONE + T::exp_one::<F>(T::ZERO - *v));
    }
}

/// `tanh x = 1 - 2 / (e^{2x} + 1)` lane-wise. Absolute error: f64 ≤ 5e-16, f32 ≤ 3e-7
/// (tested: `gate_function_bounds`); exactly ±1 for |x| > 44.
#[inline(always)]
pub(crate) fn tanh_lanes<T: Real, const L: usize, const F: bool>(x: &mut [T; L]) {
    let two = T::ONE + T::ONE;
    for v in x.iter_mut() {
        *v = T::ONE - two / (T::exp_one::<F>(two * *v) + T::ONE);
    }
}

/// The hidden-state weights and biases of a GRU, packed for the lockstep kernel.
#[derive(Debug, Clone)]
pub(crate) struct Lockstep<T> {
    nh: usize,
    /// Units in blocks of `J` ([`Real::units`]), the last `nh % J` units singly:
    /// block at unit `j0` of `jb` units holds, for each input `kk`, the `3 jb` weights
    /// `W_hh[gate nh + j0 + j][kk]` (gate r, z, n outer; j inner) at `3 nh j0 + kk 3 jb`.
    w: Vec<T>,
    /// `b_hh` of the `n` gate (the `r` and `z` parts go into the step inputs).
    b_hn: Vec<T>,
    /// The code path the packing was made for.
    isa: Isa,
}

/// One block of lanes for [`Lockstep::run_block`].
pub(crate) struct Block<'a, T> {
    /// Per-sample input projections `P`, transposed, at `T`: `p[g n + i]` (`3 nh` rows
    /// of `n`); a window's first step.
    pub p: &'a [T],
    /// `P + Q` (`Q` the `dz` part), the same layout; a window's later steps. See
    /// [`Real::step_rows`].
    pub pq: &'a [T],
    /// Samples per row of `p` and `pq`.
    pub n: usize,
    /// Per-lane constant input (`b_hh` of r and z minus the position shift), `[3 nh][L]`.
    pub base: &'a [T],
    /// Lane `l` is the window that starts at sample `s0 + l`.
    pub s0: usize,
    /// Lanes in use (the rest get zero input).
    pub used: usize,
    /// Steps per window (H).
    pub steps: usize,
    /// Working memory (`3 nh L`), any contents.
    pub gi: &'a mut [T],
    /// Hidden state `[nh][L]`, the result after the call.
    pub h: &'a mut [T],
    /// The other hidden-state buffer.
    pub h2: &'a mut [T],
}

impl<T: Real> Lockstep<T> {
    /// Packs `w_hh_t` (`W_hh` transposed, `[nh][3 nh]`) and `b_hh` for this CPU.
    pub fn new(nh: usize, w_hh_t: &[f64], b_hh: &[f64]) -> Lockstep<T> {
        Lockstep::new_for(isa(), nh, w_hh_t, b_hh)
    }

    /// [`Lockstep::new`] for a given code path (the CPU must have it).
    pub fn new_for(isa: Isa, nh: usize, w_hh_t: &[f64], b_hh: &[f64]) -> Lockstep<T> {
        let g3 = 3 * nh;
        let j = T::units(isa);
        let mut w = Vec::with_capacity(nh * g3);
        let mut j0 = 0;
        while j0 < nh {
            // Blocks of `j` units, then single units (as `run_generic` walks them).
            let jb = if j0 + j <= nh { j } else { 1 };
            for kk in 0..nh {
                for gate in 0..3 {
                    for jj in 0..jb {
                        w.push(T::of(w_hh_t[kk * g3 + gate * nh + j0 + jj]));
                    }
                }
            }
            j0 += jb;
        }
        Lockstep {
            nh,
            w,
            b_hn: b_hh[2 * nh..].iter().map(|&v| T::of(v)).collect(),
            isa,
        }
    }

    /// Lanes per block.
    pub fn lanes(&self) -> usize {
        T::lanes(self.isa)
    }

    /// Runs the windows of one block from `h_0 = 0` over `b.steps` steps; the final
    /// hidden state of lane `l` is `b.h[j L + l]`. Slices sized as [`Block`] says
    /// (checked).
    pub fn run_block(&self, b: &mut Block<'_, T>) {
        let l = self.lanes();
        let g3 = 3 * self.nh;
        assert!(
            b.gi.len() >= g3 * l
                && b.h.len() >= self.nh * l
                && b.h2.len() >= self.nh * l
                && b.base.len() >= g3 * l
                && b.used <= l
                && (b.used == 0 || b.s0 + b.used - 1 + b.steps <= b.n)
                && b.p.len() >= g3 * b.n
                && b.pq.len() >= g3 * b.n,
            "lockstep block: buffers do not match the kernel"
        );
        T::run_block(self, self.isa, b);
    }
}

/// The kernel body, inlined into each `target_feature` wrapper.
#[inline(always)]
fn run_generic<T: Real, const L: usize, const J: usize, const F: bool>(
    k: &Lockstep<T>,
    b: &mut Block<'_, T>,
) {
    let nh = k.nh;
    let g3 = 3 * nh;
    let n = b.n;
    let gi = &mut b.gi[..g3 * L];
    let (mut ha, mut hb) = (&mut b.h[..nh * L], &mut b.h2[..nh * L]);
    ha.fill(T::ZERO);
    for step in 0..b.steps {
        // Step inputs of every lane: (P at the first step, else P + Q) + base.
        let s = b.s0 + step;
        let src = if step == 0 { b.p } else { b.pq };
        for g in 0..g3 {
            let out = &mut gi[g * L..(g + 1) * L];
            let base = &b.base[g * L..(g + 1) * L];
            let v = &src[g * n + s..g * n + s + b.used];
            if b.used == L {
                // Fixed length: vectorised without a scalar remainder loop. Loaded into
                // locals first: with loads and stores interleaved through the slices
                // LLVM could not rule out that `out` overlaps them and left the loop
                // scalar (a tenth of the kernel's time).
                let (v, base): ([T; L], [T; L]) = (
                    v.try_into().expect("L lanes"),
                    base.try_into().expect("L lanes"),
                );
                let mut o = [T::ZERO; L];
                for l in 0..L {
                    o[l] = v[l] + base[l];
                }
                out.copy_from_slice(&o);
            } else {
                for l in 0..b.used {
                    out[l] = v[l] + base[l];
                }
                out[b.used..].fill(T::ZERO);
            }
        }
        let mut j0 = 0;
        while j0 + J <= nh {
            units::<T, L, J, F>(k, j0, gi, ha, hb);
            j0 += J;
        }
        while j0 < nh {
            units::<T, L, 1, F>(k, j0, gi, ha, hb);
            j0 += 1;
        }
        std::mem::swap(&mut ha, &mut hb);
    }
    if b.steps % 2 == 1 {
        // The result is in `h2`: copy it back.
        let (h, h2) = (&mut *b.h, &*b.h2);
        h[..nh * L].copy_from_slice(&h2[..nh * L]);
    }
}

/// The gate rows of units `j0 .. j0 + J` over all lanes and the update of those units:
/// reads `ha` (the state before the step), writes `hb`.
#[inline(always)]
fn units<T: Real, const L: usize, const J: usize, const F: bool>(
    k: &Lockstep<T>,
    j0: usize,
    gi: &[T],
    ha: &[T],
    hb: &mut [T],
) {
    let nh = k.nh;
    let lane = |s: &[T], row: usize| -> [T; L] {
        let mut a = [T::ZERO; L];
        a.copy_from_slice(&s[row * L..(row + 1) * L]);
        a
    };
    let ar: [[T; L]; J] = std::array::from_fn(|j| lane(gi, j0 + j));
    let az: [[T; L]; J] = std::array::from_fn(|j| lane(gi, nh + j0 + j));
    let an: [[T; L]; J] = std::array::from_fn(|j| [k.b_hn[j0 + j]; L]);
    let w = &k.w[3 * nh * j0..3 * nh * (j0 + J)];
    let (mut ar, mut az, an) = accumulate::<T, L, J, F>(ar, az, an, w, ha);
    for j in 0..J {
        sigmoid_lanes::<T, L, F>(&mut ar[j]);
        sigmoid_lanes::<T, L, F>(&mut az[j]);
        let gin = lane(gi, 2 * nh + j0 + j);
        let mut nn = [T::ZERO; L];
        for l in 0..L {
            nn[l] = madd::<T, F>(ar[j][l], an[j][l], gin[l]);
        }
        tanh_lanes::<T, L, F>(&mut nn);
        let hold = lane(ha, j0 + j);
        let out = &mut hb[(j0 + j) * L..(j0 + j + 1) * L];
        for l in 0..L {
            out[l] = madd::<T, F>(az[j][l], hold[l] - nn[l], nn[l]);
        }
    }
}

/// `acc += W_block · Hᵀ` over the `nh` inputs. The accumulators are passed in and out
/// by value: held in a caller's arrays that are later borrowed, LLVM kept them in
/// registers but also stored them to the stack on every input (half the speed).
#[inline(always)]
#[allow(clippy::type_complexity)]
fn accumulate<T: Real, const L: usize, const J: usize, const F: bool>(
    mut ar: [[T; L]; J],
    mut az: [[T; L]; J],
    mut an: [[T; L]; J],
    w: &[T],
    ha: &[T],
) -> ([[T; L]; J], [[T; L]; J], [[T; L]; J]) {
    for (wk, hk) in w.chunks_exact(3 * J).zip(ha.chunks_exact(L)) {
        let mut hv = [T::ZERO; L];
        hv.copy_from_slice(hk);
        for j in 0..J {
            let (wr, wz, wn) = (wk[j], wk[J + j], wk[2 * J + j]);
            for l in 0..L {
                ar[j][l] = madd::<T, F>(wr, hv[l], ar[j][l]);
                az[j][l] = madd::<T, F>(wz, hv[l], az[j][l]);
                an[j][l] = madd::<T, F>(wn, hv[l], an[j][l]);
            }
        }
    }
    (ar, az, an)
}

/// Helpers of the kernels' tests.
#[cfg(test)]
pub(crate) mod testing {
    use super::{detect, Isa};

    /// A seeded uniform draw in [-0.3, 0.3) (an LCG: the same numbers everywhere).
    pub fn rng(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.6
        }
    }

    /// Every code path this CPU runs, the scalar one first.
    pub fn paths() -> &'static [Isa] {
        match detect() {
            Isa::Avx512 => &[Isa::Scalar, Isa::Avx2, Isa::Avx512],
            Isa::Avx2 => &[Isa::Scalar, Isa::Avx2],
            Isa::Scalar => &[Isa::Scalar],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> impl Iterator<Item = f64> {
        (0..200_001).map(|i| -50.0 + i as f64 * 5e-4)
    }

    /// The scalar (`F = false`) and fused (`F = true`) evaluations both meet the bounds
    /// stated on [`exp_lanes`].
    #[test]
    fn exp_bounds() {
        let (mut w64, mut w32) = (0.0f64, 0.0f64);
        let mut x: f64 = -700.0;
        while x < 700.0 {
            let e = x.exp();
            let (mut a, mut b) = ([x; 4], [x; 4]);
            exp_lanes::<f64, 4, false>(&mut a);
            exp_lanes::<f64, 4, true>(&mut b);
            for v in [a[0], b[0]] {
                w64 = w64.max((v - e).abs() / e);
            }
            if x.abs() < 87.0 {
                let e32 = (x as f32 as f64).exp();
                for v in [
                    f32::exp_one::<false>(x as f32),
                    f32::exp_one::<true>(x as f32),
                ] {
                    w32 = w32.max((v as f64 - e32).abs() / e32);
                }
            }
            x += 0.00731;
        }
        assert!(w64 <= 1e-15, "f64 exp worst relative error {w64:e}");
        assert!(w32 <= 5e-7, "f32 exp worst relative error {w32:e}");
    }

    /// Sigmoid and tanh meet the absolute bounds stated on them, and saturate.
    #[test]
    fn gate_function_bounds() {
        let (mut s64, mut t64, mut s32, mut t32) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for x in grid() {
            let mut a = [x; 4];
            let mut b = [x; 4];
            sigmoid_lanes::<f64, 4, false>(&mut a);
            tanh_lanes::<f64, 4, true>(&mut b);
            let xs = x as f32;
            let mut c = [xs; 4];
            let mut d = [xs; 4];
            sigmoid_lanes::<f32, 4, true>(&mut c);
            tanh_lanes::<f32, 4, false>(&mut d);
            let xe = xs as f64;
            s64 = s64.max((a[0] - 1.0 / (1.0 + (-x).exp())).abs());
            t64 = t64.max((b[0] - x.tanh()).abs());
            s32 = s32.max((c[0] as f64 - 1.0 / (1.0 + (-xe).exp())).abs());
            t32 = t32.max((d[0] as f64 - xe.tanh()).abs());
        }
        assert!(s64 <= 5e-16, "f64 sigmoid {s64:e}");
        assert!(t64 <= 5e-16, "f64 tanh {t64:e}");
        assert!(s32 <= 3e-7, "f32 sigmoid {s32:e}");
        assert!(t32 <= 3e-7, "f32 tanh {t32:e}");
        let mut big = [-1e6, 1e6, -60.0, 60.0];
        tanh_lanes::<f64, 4, false>(&mut big);
        assert_eq!(big, [-1.0, 1.0, -1.0, 1.0]);
        let mut big = [-1e6f32, 1e6, -60.0, 60.0];
        sigmoid_lanes::<f32, 4, false>(&mut big);
        assert!(big[0] < 1e-37 && big[2] < 1e-25 && big[1] == 1.0 && big[3] == 1.0);
    }

    /// Every path this CPU has (and the scalar one) gives the same final states as a
    /// plain per-window GRU, at f64 to 1e-12 and at f32 to 1e-5, including a hidden size
    /// that is not a multiple of the unit block and a partly used block.
    #[test]
    fn lockstep_matches_plain_gru() {
        let mut rnd = testing::rng(12345);
        for nh in [7usize, 8] {
            let g3 = 3 * nh;
            let steps = 5;
            let n = 40;
            let w_hh_t: Vec<f64> = (0..nh * g3).map(|_| rnd()).collect();
            let b_hh: Vec<f64> = (0..g3).map(|_| rnd()).collect();
            let pt: Vec<f64> = (0..g3 * n).map(|_| 3.0 * rnd()).collect();
            let qt: Vec<f64> = (0..g3 * n).map(|_| rnd()).collect();
            // Reference: window starting at sample s, inputs pt + qt (+ b_hh r,z, which
            // the caller folds into `base`; here base = b_hh r,z for every lane).
            let reference = |s: usize| -> Vec<f64> {
                let mut h = vec![0.0; nh];
                for k in 0..steps {
                    let gi: Vec<f64> = (0..g3)
                        .map(|g| pt[g * n + s + k] + if k > 0 { qt[g * n + s + k] } else { 0.0 })
                        .collect();
                    let gh: Vec<f64> = (0..g3)
                        .map(|g| {
                            b_hh[g] + (0..nh).map(|kk| w_hh_t[kk * g3 + g] * h[kk]).sum::<f64>()
                        })
                        .collect();
                    let hn: Vec<f64> = (0..nh)
                        .map(|j| {
                            let r = 1.0 / (1.0 + (-(gi[j] + gh[j])).exp());
                            let z = 1.0 / (1.0 + (-(gi[nh + j] + gh[nh + j])).exp());
                            let c = (gi[2 * nh + j] + r * gh[2 * nh + j]).tanh();
                            (1.0 - z) * c + z * h[j]
                        })
                        .collect();
                    h = hn;
                }
                h
            };
            #[allow(clippy::too_many_arguments)]
            fn check<T: Real>(
                isa: Isa,
                nh: usize,
                w_hh_t: &[f64],
                b_hh: &[f64],
                pt: &[f64],
                qt: &[f64],
                n: usize,
                steps: usize,
                reference: &dyn Fn(usize) -> Vec<f64>,
                tol: f64,
            ) {
                let g3 = 3 * nh;
                let k = Lockstep::<T>::new_for(isa, nh, w_hh_t, b_hh);
                let l = k.lanes();
                let mut base = vec![T::ZERO; g3 * l];
                for g in 0..2 * nh {
                    base[g * l..(g + 1) * l].fill(T::of(b_hh[g]));
                }
                let (p, pq) = T::step_rows(pt.to_vec(), qt.to_vec());
                let used = (l - 1).min(n - steps);
                let (mut gi, mut h, mut h2) = (
                    vec![T::ZERO; g3 * l],
                    vec![T::ZERO; nh * l],
                    vec![T::ZERO; nh * l],
                );
                let s0 = 2;
                k.run_block(&mut Block {
                    p: &p,
                    pq: &pq,
                    n,
                    base: &base,
                    s0,
                    used: used.min(n - steps - s0 + 1),
                    steps,
                    gi: &mut gi,
                    h: &mut h,
                    h2: &mut h2,
                });
                for lane in 0..used.min(n - steps - s0 + 1) {
                    let r = reference(s0 + lane);
                    for j in 0..nh {
                        let e = (h[j * l + lane].to_f64() - r[j]).abs();
                        assert!(
                            e <= tol,
                            "{isa:?} {}: nh {nh} lane {lane} unit {j}: error {e:e}",
                            std::any::type_name::<T>()
                        );
                    }
                }
            }
            // Every path this CPU can run, the scalar one always.
            let paths: &[Isa] = match detect() {
                Isa::Avx512 => &[Isa::Scalar, Isa::Avx2, Isa::Avx512],
                Isa::Avx2 => &[Isa::Scalar, Isa::Avx2],
                Isa::Scalar => &[Isa::Scalar],
            };
            for &isa in paths {
                check::<f64>(
                    isa, nh, &w_hh_t, &b_hh, &pt, &qt, n, steps, &reference, 1e-12,
                );
                check::<f32>(
                    isa, nh, &w_hh_t, &b_hh, &pt, &qt, n, steps, &reference, 1e-5,
                );
            }
        }
    }
}
