//! Bench-only entry points to the lockstep GRU recurrence (`benches/gru_product_bench.rs`):
//! the project's kernel ([`gru_kernel::Lockstep`](super::gru_kernel)) and the same step
//! written as a faer matrix product (`W_hh · Hᵀ`, one thread) followed by the same gate
//! math, so the two can be timed on the same inputs. Not used by any command.
//!
//! Both run the windows of one flight from `h_0 = 0` over `steps` steps, window `w`
//! reading the per-sample projections `P`, `Q` (`[3 nh][n]`, rows of samples) from sample
//! `w` on, and return the sum of the final hidden states (a checksum that keeps the work
//! from being optimised away and lets the bench check that both agree).

use super::gru_kernel::{isa, madd, sigmoid_lanes, tanh_lanes, Block, Isa, Lockstep, Real};
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Lanes per chunk of the faer path's gate math.
const CHUNK: usize = 16;

/// The inputs of a flight: `P`, `Q` (`[3 nh][n]`) and the constant per-row input.
#[derive(Debug, Clone, Copy)]
pub struct Flight<'a> {
    /// Per-sample input projections, `pt[g n + i]`.
    pub pt: &'a [f64],
    /// The `dz` part, added from the second step on, same layout.
    pub qt: &'a [f64],
    /// Samples per row.
    pub n: usize,
    /// Per-row constant input (`3 nh`): `b_hh` of the r and z gates, 0 for n.
    pub base: &'a [f64],
    /// Windows (window `w` starts at sample `w`; `windows - 1 + steps <= n`).
    pub windows: usize,
    /// Steps per window.
    pub steps: usize,
}

/// The project's hand kernel, generic over the float type.
struct Hand<T> {
    k: Lockstep<T>,
    nh: usize,
    gi: Vec<T>,
    h: Vec<T>,
    h2: Vec<T>,
    base: Vec<T>,
    /// `(P, P + Q)` of the last flight run, keyed by its row buffers' addresses and
    /// length: rows rewritten in place between runs would be served stale, which the
    /// bench and the test never do (each flight's rows are built once).
    #[allow(clippy::type_complexity)]
    rows: Option<((usize, usize, usize), Vec<T>, Vec<T>)>,
}

impl<T: Real> Hand<T> {
    fn new(nh: usize, w_hh_t: &[f64], b_hh: &[f64]) -> Hand<T> {
        let k = Lockstep::<T>::new(nh, w_hh_t, b_hh);
        let l = k.lanes();
        Hand {
            k,
            nh,
            gi: vec![T::ZERO; 3 * nh * l],
            h: vec![T::ZERO; nh * l],
            h2: vec![T::ZERO; nh * l],
            base: Vec::new(),
            rows: None,
        }
    }

    fn run(&mut self, f: &Flight<'_>) -> f64 {
        let l = self.k.lanes();
        let g3 = 3 * self.nh;
        self.base.clear();
        for g in 0..g3 {
            self.base.extend(std::iter::repeat_n(T::of(f.base[g]), l));
        }
        // The step-input rows, formed once per flight as the one-step path does (kept
        // for the next call on the same flight, so the timing is of the steps).
        let key = (f.pt.as_ptr() as usize, f.qt.as_ptr() as usize, f.n);
        if self.rows.as_ref().is_none_or(|r| r.0 != key) {
            let (p, pq) = T::step_rows(f.pt.to_vec(), f.qt.to_vec());
            self.rows = Some((key, p, pq));
        }
        let (_, p, pq) = self.rows.as_ref().expect("formed above");
        let mut sum = 0.0;
        let mut s0 = 0;
        while s0 < f.windows {
            let used = l.min(f.windows - s0);
            let mut b = Block {
                p,
                pq,
                n: f.n,
                base: &self.base,
                s0,
                used,
                steps: f.steps,
                gi: &mut self.gi,
                h: &mut self.h,
                h2: &mut self.h2,
            };
            self.k.run_block(&mut b);
            for j in 0..self.nh {
                sum += self.h[j * l..j * l + used]
                    .iter()
                    .map(|v| v.to_f64())
                    .sum::<f64>();
            }
            s0 += used;
        }
        sum
    }
}

/// The faer path: per step `GH = W_hh · Hᵀ` by `faer::linalg::matmul` (`Par::Seq`), then
/// the gate math lane-wise with the kernel's sigmoid and tanh.
struct Faer<T> {
    nh: usize,
    /// `W_hh` (`[3 nh × nh]`), column-major: column `k` is row `k` of `W_hhᵀ`.
    w: Vec<T>,
    b_hn: Vec<T>,
    batch: usize,
    gi: Vec<T>,
    gh: Vec<T>,
    ha: Vec<T>,
    hb: Vec<T>,
}

impl<T: Real + faer::traits::ComplexField> Faer<T> {
    fn new(nh: usize, w_hh_t: &[f64], b_hh: &[f64], batch: usize) -> Faer<T> {
        let batch = batch.max(1);
        Faer {
            nh,
            w: w_hh_t[..3 * nh * nh].iter().map(|&v| T::of(v)).collect(),
            b_hn: b_hh[2 * nh..3 * nh].iter().map(|&v| T::of(v)).collect(),
            batch,
            gi: vec![T::ZERO; 3 * nh * batch],
            gh: vec![T::ZERO; 3 * nh * batch],
            ha: vec![T::ZERO; nh * batch],
            hb: vec![T::ZERO; nh * batch],
        }
    }

    fn run(&mut self, f: &Flight<'_>) -> f64 {
        let (nh, g3) = (self.nh, 3 * self.nh);
        let mut sum = 0.0;
        let mut s0 = 0;
        while s0 < f.windows {
            let bl = self.batch.min(f.windows - s0);
            self.ha[..nh * bl].fill(T::ZERO);
            for step in 0..f.steps {
                let s = s0 + step;
                for g in 0..g3 {
                    let out = &mut self.gi[g * bl..(g + 1) * bl];
                    let p = &f.pt[g * f.n + s..g * f.n + s + bl];
                    let q = &f.qt[g * f.n + s..g * f.n + s + bl];
                    let base = f.base[g];
                    if step == 0 {
                        for l in 0..bl {
                            out[l] = T::of(p[l] + base);
                        }
                    } else {
                        for l in 0..bl {
                            out[l] = T::of(p[l] + q[l] + base);
                        }
                    }
                }
                {
                    let w = MatRef::from_column_major_slice(&self.w, g3, nh);
                    let h = MatRef::from_row_major_slice(&self.ha[..nh * bl], nh, bl);
                    let gh = MatMut::from_row_major_slice_mut(&mut self.gh[..g3 * bl], g3, bl);
                    matmul(gh, Accum::Replace, w, h, T::ONE, Par::Seq);
                }
                gates_dispatch(
                    &self.gh[..g3 * bl],
                    &self.gi[..g3 * bl],
                    &self.b_hn,
                    &self.ha[..nh * bl],
                    &mut self.hb[..nh * bl],
                    nh,
                    bl,
                );
                std::mem::swap(&mut self.ha, &mut self.hb);
            }
            sum += self.ha[..nh * bl].iter().map(|v| v.to_f64()).sum::<f64>();
            s0 += bl;
        }
        sum
    }
}

/// The GRU gate update of one step on rows of `bl` lanes: `r = σ(gi_r + gh_r)`,
/// `z = σ(gi_z + gh_z)`, `n = tanh(gi_n + r (gh_n + b_hn))`, `h' = z (h - n) + n`.
#[inline(always)]
fn gates<T: Real, const F: bool>(
    gh: &[T],
    gi: &[T],
    b_hn: &[T],
    ha: &[T],
    hb: &mut [T],
    nh: usize,
    bl: usize,
) {
    for (j, &bn) in b_hn.iter().enumerate().take(nh) {
        let (rr, zr, nr) = (j * bl, (nh + j) * bl, (2 * nh + j) * bl);
        let mut l0 = 0;
        while l0 < bl {
            let m = CHUNK.min(bl - l0);
            let mut r = [T::ZERO; CHUNK];
            let mut z = [T::ZERO; CHUNK];
            let mut nn = [T::ZERO; CHUNK];
            for l in 0..m {
                r[l] = gi[rr + l0 + l] + gh[rr + l0 + l];
                z[l] = gi[zr + l0 + l] + gh[zr + l0 + l];
            }
            sigmoid_lanes::<T, CHUNK, F>(&mut r);
            sigmoid_lanes::<T, CHUNK, F>(&mut z);
            for l in 0..m {
                nn[l] = madd::<T, F>(r[l], gh[nr + l0 + l] + bn, gi[nr + l0 + l]);
            }
            tanh_lanes::<T, CHUNK, F>(&mut nn);
            for l in 0..m {
                let o = j * bl + l0 + l;
                hb[o] = madd::<T, F>(z[l], ha[o] - nn[l], nn[l]);
            }
            l0 += m;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn gates_avx512<T: Real>(
    gh: &[T],
    gi: &[T],
    b_hn: &[T],
    ha: &[T],
    hb: &mut [T],
    nh: usize,
    bl: usize,
) {
    gates::<T, true>(gh, gi, b_hn, ha, hb, nh, bl)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gates_avx2<T: Real>(
    gh: &[T],
    gi: &[T],
    b_hn: &[T],
    ha: &[T],
    hb: &mut [T],
    nh: usize,
    bl: usize,
) {
    gates::<T, true>(gh, gi, b_hn, ha, hb, nh, bl)
}

fn gates_dispatch<T: Real>(
    gh: &[T],
    gi: &[T],
    b_hn: &[T],
    ha: &[T],
    hb: &mut [T],
    nh: usize,
    bl: usize,
) {
    match isa() {
        // SAFETY: `isa()` found the features these functions are compiled for.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { gates_avx512(gh, gi, b_hn, ha, hb, nh, bl) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { gates_avx2(gh, gi, b_hn, ha, hb, nh, bl) },
        _ => gates::<T, false>(gh, gi, b_hn, ha, hb, nh, bl),
    }
}

macro_rules! entry {
    ($hand:ident, $faer:ident, $t:ty, $what:literal) => {
        #[doc = concat!("The project's lockstep kernel at ", $what, ".")]
        pub struct $hand(Hand<$t>);

        impl $hand {
            /// Packs `w_hh_t` (`W_hh` transposed, `[nh][3 nh]`) and `b_hh` (`3 nh`).
            pub fn new(nh: usize, w_hh_t: &[f64], b_hh: &[f64]) -> $hand {
                $hand(Hand::new(nh, w_hh_t, b_hh))
            }

            /// Windows per block of this CPU's code path.
            pub fn lanes(&self) -> usize {
                self.0.k.lanes()
            }

            /// Runs every window of `f`; the sum of the final hidden states.
            pub fn run(&mut self, f: &Flight<'_>) -> f64 {
                self.0.run(f)
            }
        }

        #[doc = concat!("faer's matmul plus the kernel's gate math at ", $what, ".")]
        pub struct $faer(Faer<$t>);

        impl $faer {
            /// `W_hh` and `b_hh` as for the kernel; `batch` windows per product.
            pub fn new(nh: usize, w_hh_t: &[f64], b_hh: &[f64], batch: usize) -> $faer {
                $faer(Faer::new(nh, w_hh_t, b_hh, batch))
            }

            /// Runs every window of `f`; the sum of the final hidden states.
            pub fn run(&mut self, f: &Flight<'_>) -> f64 {
                self.0.run(f)
            }
        }
    };
}

entry!(HandF64, FaerF64, f64, "float64");
entry!(HandF32, FaerF32, f32, "float32");

#[cfg(test)]
mod tests {
    use super::*;

    /// The faer path computes the same recurrence as the kernel (so the bench compares
    /// like with like), at both precisions and for a batch that is not a lane multiple.
    #[test]
    fn faer_path_matches_the_kernel() {
        let nh = 8;
        let g3 = 3 * nh;
        let mut x: u64 = 18;
        let mut next = move || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.6
        };
        let w_hh_t: Vec<f64> = (0..nh * g3).map(|_| next()).collect();
        let b_hh: Vec<f64> = (0..g3).map(|_| next()).collect();
        let n = 60;
        let pt: Vec<f64> = (0..g3 * n).map(|_| next()).collect();
        let qt: Vec<f64> = (0..g3 * n).map(|_| next()).collect();
        let mut base = b_hh.clone();
        base[2 * nh..].fill(0.0);
        let f = Flight {
            pt: &pt,
            qt: &qt,
            n,
            base: &base,
            windows: 51,
            steps: 10,
        };
        let hand = HandF64::new(nh, &w_hh_t, &b_hh).run(&f);
        let faer = FaerF64::new(nh, &w_hh_t, &b_hh, 7).run(&f);
        assert!(
            (hand - faer).abs() < 1e-10 * hand.abs().max(1.0),
            "{hand} {faer}"
        );
        let hand32 = HandF32::new(nh, &w_hh_t, &b_hh).run(&f);
        let faer32 = FaerF32::new(nh, &w_hh_t, &b_hh, 51).run(&f);
        assert!((hand32 - faer32).abs() < 1e-4 * hand32.abs().max(1.0));
        assert!((hand32 - hand).abs() < 1e-3 * hand.abs().max(1.0));
    }
}
