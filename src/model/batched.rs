//! Every one-step window of a flight through the lockstep GRU (`gru_kernel`), at the
//! model's [`Precision`](super::Precision).
//!
//! The input projections of every sample are formed once for the flight, transposed
//! (`Pᵀ`, `Qᵀ`: one row of N samples per gate row, float64; see `forward` for why a
//! window's step input is `P - C + Q`; the kernel reads `P` and `P + Q` at its
//! precision), then the windows run in blocks of the kernel's lane count, in parallel
//! over blocks, and each window's heads, physics and integration follow in float64
//! ([`Model::finish`]).

use rayon::prelude::*;

use super::forward::{HeadScratch, Prev};
use super::gru_kernel::{Block, Lockstep, Real};
use super::layers::{Gru, FEAT};
use super::{Model, StepOutput};

/// Lane blocks per parallel task (amortises the per-task buffers).
const BLOCKS_PER_TASK: usize = 2;

impl Model {
    /// The one-step outputs of windows `0 .. N - H` of one flight (N = `x.len()` > H, the
    /// three slices of equal length), the GRU at float type `T`.
    pub(super) fn lockstep_flight<T: Real>(
        &self,
        k: &Lockstep<T>,
        gru: &Gru,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
    ) -> Vec<StepOutput> {
        let n = x.len();
        let hlen = self.history;
        let nw = n - hlen;
        let (nh, g3) = (gru.nh, 3 * gru.nh);
        let pref = [x[0][9], x[0][10], x[0][11]];
        let (pt, qt) = self.project_transposed(gru, x, u, w, &pref);
        let (p, pq) = T::step_rows(pt, qt);
        let l = k.lanes();
        let task = l * BLOCKS_PER_TASK;
        let starts: Vec<usize> = (0..nw).step_by(task).collect();
        let chunks: Vec<Vec<StepOutput>> = starts
            .into_par_iter()
            .map(|t0| {
                let mut out = Vec::with_capacity(task);
                let mut base = vec![T::ZERO; g3 * l];
                let mut gi = vec![T::ZERO; g3 * l];
                let mut h = vec![T::ZERO; nh * l];
                let mut h2 = vec![T::ZERO; nh * l];
                let mut e = vec![0.0; nh];
                let mut heads = HeadScratch::default();
                let mut s0 = t0;
                while s0 < nw.min(t0 + task) {
                    let used = l.min(nw - s0);
                    self.block_base(gru, x, &pref, s0, used, l, &mut base);
                    k.run_block(&mut Block {
                        p: &p,
                        pq: &pq,
                        n,
                        base: &base,
                        s0,
                        used,
                        steps: hlen,
                        gi: &mut gi,
                        h: &mut h,
                        h2: &mut h2,
                    });
                    for lane in 0..used {
                        for (j, v) in e.iter_mut().enumerate() {
                            *v = h[j * l + lane].to_f64();
                        }
                        let t = s0 + lane + hlen - 1;
                        let prev = Prev::Recorded(&x[t - 1], &u[t - 1], &w[t - 1]);
                        out.push(self.finish(Some(&e), &x[t], &u[t], &w[t], prev, &mut heads));
                    }
                    s0 += used;
                }
                out
            })
            .collect();
        chunks.into_iter().flatten().collect()
    }

    /// Per-lane constant inputs of the block of windows starting at `s0 .. s0 + used`:
    /// `base[g][l] = [g < 2 nh] b_hh[g] - C_t[g]` with `C_t` the position shift of the
    /// window ending at `t = s0 + l + H - 1` (formed in float64, rounded to `T`); unused
    /// lanes 0.
    #[allow(clippy::too_many_arguments)]
    fn block_base<T: Real>(
        &self,
        gru: &Gru,
        x: &[[f64; 12]],
        pref: &[f64; 3],
        s0: usize,
        used: usize,
        l: usize,
        base: &mut [T],
    ) {
        let (nh, g3) = (gru.nh, 3 * gru.nh);
        let bh = gru.b_hh();
        base.fill(T::ZERO);
        for lane in 0..used {
            let xt = &x[s0 + lane + self.history - 1];
            let v: [f64; 3] =
                std::array::from_fn(|j| (xt[9 + j] - pref[j]) / self.norm.x_scale[9 + j]);
            for g in 0..g3 {
                let mut c = 0.0;
                for (j, vj) in v.iter().enumerate() {
                    c += vj * gru.w_ih_t[(9 + j) * g3 + g];
                }
                base[g * l + lane] = T::of(if g < 2 * nh { bh[g] - c } else { -c });
            }
        }
    }

    /// `Pᵀ = b_ih + W_z Zᵀ` (positions relative to `pref`) and `Qᵀ = W_dz dZᵀ`, each
    /// `[3 nh][N]` row-major.
    fn project_transposed(
        &self,
        gru: &Gru,
        x: &[[f64; 12]],
        u: &[[f64; 4]],
        w: &[[f64; 3]],
        pref: &[f64; 3],
    ) -> (Vec<f64>, Vec<f64>) {
        let n = x.len();
        let g3 = 3 * gru.nh;
        let (za, dz) = super::forward::sample_features(self, x, u, w, pref);
        let dl = self.dz_len();
        let mut pt = vec![0.0; g3 * n];
        for (row, b) in pt.chunks_exact_mut(n).zip(&gru.b_ih) {
            row.fill(*b);
        }
        let mut qt = vec![0.0; g3 * n];
        // A = W_ih[:, cols] (g3 × 19, then g3 × dl) is w_ih_t read column-major; B = Zᵀ
        // (19 × n), then dZᵀ (dl × n).
        // SAFETY: w_ih_t holds (19 + dl) × g3 values, za n × 19, dz n × dl, pt and qt
        // g3 × n; the strides below stay inside them.
        unsafe {
            matrixmultiply::dgemm(
                g3,
                FEAT,
                n,
                1.0,
                gru.w_ih_t.as_ptr(),
                1,
                g3 as isize,
                za.as_ptr(),
                1,
                FEAT as isize,
                1.0,
                pt.as_mut_ptr(),
                n as isize,
                1,
            );
            matrixmultiply::dgemm(
                g3,
                dl,
                n,
                1.0,
                gru.w_ih_t.as_ptr().add(FEAT * g3),
                1,
                g3 as isize,
                dz.as_ptr(),
                1,
                dl as isize,
                0.0,
                qt.as_mut_ptr(),
                n as isize,
                1,
            );
        }
        (pt, qt)
    }
}
