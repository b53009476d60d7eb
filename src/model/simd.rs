//! Fast elementwise math for the GRU gates and a runtime switch to AVX-512 and AVX2 code paths.
//!
//! `exp_fast` is branch-free (so loops over it vectorise) and accurate to a few ulp on
//! the whole double range it is used on: range reduction `x = k ln2 + r` with a two-part
//! ln2, a degree-13 Taylor polynomial for `e^r` (truncation below 1e-17 for |r| ≤ ln2/2),
//! and `2^k` built from the exponent bits. Inputs are clamped to ±708 (so sigmoid and
//! tanh saturate exactly as they should).

/// `e^x`, branch-free, relative error a few ulp; `x` clamped to [-708, 708].
#[inline(always)]
pub fn exp_fast(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // 1.5 * 2^52: adding it rounds to an integer held in the low mantissa bits.
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-708.0, 708.0);
    let t = x * LOG2E + MAGIC;
    let k = t - MAGIC;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0; // 1/13!
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    let ki = (t.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
    let scale = f64::from_bits((ki.wrapping_add(1023) << 52) as u64);
    p * scale
}

/// Logistic sigmoid (the batch-1 GRU's gates are `gru_kernel::sigmoid_lanes`, bit for
/// bit this at float64: tested in `gru_one`).
#[cfg_attr(not(test), allow(dead_code))]
#[inline(always)]
pub fn sigmoid_fast(x: f64) -> f64 {
    1.0 / (1.0 + exp_fast(-x))
}

/// Hyperbolic tangent as `1 - 2 / (e^{2x} + 1)` (absolute error ~1e-16).
#[inline(always)]
pub fn tanh_fast(x: f64) -> f64 {
    1.0 - 2.0 / (exp_fast(2.0 * x) + 1.0)
}

/// True when the CPU has AVX2 and FMA (checked once).
#[inline]
pub fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::atomic::{AtomicU8, Ordering};
        static S: AtomicU8 = AtomicU8::new(0);
        match S.load(Ordering::Relaxed) {
            1 => false,
            2 => true,
            _ => {
                let yes =
                    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
                S.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
                yes
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// True when the CPU has AVX-512F as well as AVX2 and FMA (checked once).
#[inline]
pub fn avx512() -> bool {
    super::gru_kernel::isa() == super::gru_kernel::Isa::Avx512
}

/// Runs `f` compiled for AVX-512 (with AVX2 and FMA) or AVX2+FMA when the CPU has them,
/// else as plain code. Code that wants fused multiply-adds checks [`avx2`] at run time
/// (see `layers::matvec_t`): in the plain build that branch is never taken.
///
/// Only code inlined into the `target_feature` wrapper is generated with AVX2, so pass a
/// closure marked `#[inline(always)]` (`dispatch(#[inline(always)] || ...)`): an unmarked
/// closure with a large body stays an out-of-line SSE2 function, which is what made
/// `predict_one` run without AVX2 until the closures were marked.
#[inline(always)]
pub fn dispatch<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx2,fma")]
        unsafe fn run512<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn run<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if avx512() {
            // SAFETY: the CPU supports the features enabled on `run512`.
            return unsafe { run512(f) };
        }
        if avx2() {
            // SAFETY: the CPU supports the features enabled on `run`.
            return unsafe { run(f) };
        }
    }
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_fast_is_accurate() {
        let mut worst: f64 = 0.0;
        let mut x = -700.0;
        while x < 700.0 {
            let rel = (exp_fast(x) - x.exp()).abs() / x.exp();
            worst = worst.max(rel);
            x += 0.0137;
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        assert!(sigmoid_fast(-1e6) < 1e-300);
        assert_eq!(sigmoid_fast(1e6), 1.0);
        assert_eq!(tanh_fast(1e6), 1.0);
        assert_eq!(tanh_fast(-1e6), -1.0);
        for x in [-3.0, -0.5, -1e-9, 0.0, 1e-9, 0.3, 2.0] {
            assert!((tanh_fast(x) - f64::tanh(x)).abs() < 4e-16, "tanh {x}");
            assert!(
                (sigmoid_fast(x) - 1.0 / (1.0 + (-x).exp())).abs() < 4e-16,
                "sigmoid {x}"
            );
        }
    }
}
