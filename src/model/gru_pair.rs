//! The batch-1 GRU of [`Model::rollout`](super::Model::rollout) on two threads: the
//! hidden units are cut in two halves, one per thread, and the halves meet at a spin
//! barrier after every step.
//!
//! At batch 1 a step is bound by the speed `W_hh` arrives at (98 KB at float64, 49 KB at
//! float32, against this class of CPU's 32-48 KB L1; see `gru_one`); each thread reads
//! only its half of the rows, so the two cores' caches and load ports share the work.
//! Each unit is computed by the same code, in the same order, as in `gru_one`, so the
//! result is bit for bit the one-thread result (test `pair_matches_one_thread`).
//!
//! Each thread keeps a private copy of the full hidden state; after a step it publishes
//! its half into a mailbox (two of them, alternating with a step counter that runs on
//! across windows), raises its step count and waits for the other's, then copies the
//! other half in. The main thread owns the window inputs ([`Ring`]) between windows; the
//! helper reads them only while a window runs (release/acquire on the counters orders
//! the two). A helper panic, or a main thread unwinding, stops the other side.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use super::forward::shifted_input;
use super::gru_kernel::{Isa, Real};
use super::gru_one::{unit_block, OneReal, OneScratch, OneStep};

/// The inputs of the rollout's windows: a ring of `H` per-sample projections (slot
/// `i % H` holds sample `i`), `P` (`b_ih + W_z z`) and `Q` (`W_dz dz`), `3 nh` each, and
/// the window's position shift `C`. Step `kk` of the window at ring offset `off` reads
/// slot `(off + kk) % H`: `P - C`, plus `Q` after the first step.
#[derive(Debug, Clone, Default)]
pub(crate) struct Ring {
    /// `P` rows, `H × 3 nh`.
    pub p: Vec<f64>,
    /// `Q` rows, `H × 3 nh`.
    pub q: Vec<f64>,
    /// `C`, `3 nh`.
    pub c: Vec<f64>,
}

impl Ring {
    /// Step `kk`'s input of the window at ring offset `off` (`3 nh` values), by
    /// `forward::shifted_input`; `window_generic` forms the same rows for one side only.
    #[inline(always)]
    pub fn step_input(&self, hlen: usize, off: usize, kk: usize, gi: &mut [f64]) {
        let g3 = self.c.len();
        let slot = (off + kk) % hlen;
        let q = (kk > 0).then(|| &self.q[slot * g3..(slot + 1) * g3]);
        shifted_input(gi, &self.p[slot * g3..(slot + 1) * g3], &self.c, q);
    }
}

/// `posted` value that ends the helper.
const STOP: usize = usize::MAX;
/// Spins before a waiting thread starts yielding its core (a busy machine).
const SPINS_BEFORE_YIELD: u32 = 1 << 14;

/// What the two threads share.
struct Shared<T> {
    ring: UnsafeCell<Ring>,
    mail: [UnsafeCell<Vec<T>>; 2],
    /// Windows posted by the main thread so far, or [`STOP`].
    posted: AtomicUsize,
    /// Ring offset of the last posted window (written before `posted`).
    offset: AtomicUsize,
    /// Steps completed by the main thread (0) and the helper (1), counted across windows.
    done: [AtomicUsize; 2],
    /// Set when either side has stopped abnormally (panic, unwinding).
    broken: AtomicBool,
}

// SAFETY: the cells are accessed under the protocol of the module docs: `ring` is
// written by the main thread only between windows (while the helper waits for a post)
// and read by both while a window runs; each mailbox half is written by one thread and
// read by the other only after the writer's release of `done` for that step, and not
// rewritten until the reader has passed the next barrier.
unsafe impl<T: Send> Sync for Shared<T> {}

impl<T: Real> Shared<T> {
    fn new(nh: usize, ring: Ring) -> Shared<T> {
        Shared {
            ring: UnsafeCell::new(ring),
            mail: [
                UnsafeCell::new(vec![T::ZERO; nh]),
                UnsafeCell::new(vec![T::ZERO; nh]),
            ],
            posted: AtomicUsize::new(0),
            offset: AtomicUsize::new(0),
            done: [AtomicUsize::new(0), AtomicUsize::new(0)],
            broken: AtomicBool::new(false),
        }
    }
}

/// Waits until `ready()`; panics when the other side broke off.
#[inline(always)]
fn spin_until(broken: &AtomicBool, mut ready: impl FnMut() -> bool) {
    let mut spins = 0u32;
    while !ready() {
        if broken.load(Ordering::Relaxed) {
            panic!("gru_pair: the other thread stopped");
        }
        if spins < SPINS_BEFORE_YIELD {
            spins += 1;
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

/// Marks the pair broken when dropped during a panic (so the other side does not spin).
struct BreakOnUnwind<'a>(&'a AtomicBool);

impl Drop for BreakOnUnwind<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// The units `[lo, hi)` of side `side` (0: the first `full / 2` blocks; 1: the rest and
/// the single units after the blocks).
fn side_units(nh: usize, u: usize, side: usize) -> (usize, usize) {
    let mid = (nh / u / 2) * u;
    if side == 0 {
        (0, mid)
    } else {
        (mid, nh)
    }
}

/// One thread's working memory.
struct Half<T> {
    gi: Vec<T>,
    ha: Vec<T>,
    hb: Vec<T>,
    /// Steps completed (this thread's count in `done`).
    count: usize,
}

impl<T: Real> Half<T> {
    fn new(nh: usize) -> Half<T> {
        Half {
            gi: vec![T::ZERO; 3 * nh],
            ha: vec![T::ZERO; nh],
            hb: vec![T::ZERO; nh],
            count: 0,
        }
    }
}

/// One window on one side: the kernel body, inlined into each `target_feature` wrapper;
/// the final state is left in `half.ha` (the side's copy of the full state).
#[inline(always)]
fn window_generic<T: Real, const U: usize, const F: bool, const G: bool>(
    k: &OneStep<T>,
    sh: &Shared<T>,
    side: usize,
    hlen: usize,
    off: usize,
    half: &mut Half<T>,
) {
    let nh = k.nh;
    let (lo, hi) = side_units(nh, U, side);
    let (olo, ohi) = side_units(nh, U, 1 - side);
    let blocks = (lo / U)..((hi / U).min(nh / U));
    let singles = ((nh / U) * U).max(lo)..hi;
    let Half { gi, ha, hb, count } = half;
    let (mut ha, mut hb) = (&mut ha[..], &mut hb[..]);
    ha.fill(T::ZERO);
    // SAFETY: a window is running, so nobody writes the ring (module docs).
    let ring = unsafe { &*sh.ring.get() };
    let g3 = 3 * nh;
    for step in 0..hlen {
        let slot = (off + step) % hlen;
        let (p, q) = (
            &ring.p[slot * g3..(slot + 1) * g3],
            &ring.q[slot * g3..(slot + 1) * g3],
        );
        for gate in 0..3 {
            for g in gate * nh + lo..gate * nh + hi {
                // `Ring::step_input` for this side's rows, then to `T` (as `gru_one`).
                let v = if step == 0 {
                    p[g] - ring.c[g]
                } else {
                    p[g] - ring.c[g] + q[g]
                };
                gi[g] = T::of(v);
            }
        }
        let first = step == 0;
        if step % 2 == 0 {
            for b in blocks.clone() {
                unit_block::<T, U, F, G>(k, b * U, first, gi, ha, hb);
            }
            for j in singles.clone() {
                unit_block::<T, 1, F, G>(k, j, first, gi, ha, hb);
            }
        } else {
            for j in singles.clone().rev() {
                unit_block::<T, 1, F, G>(k, j, first, gi, ha, hb);
            }
            for b in blocks.clone().rev() {
                unit_block::<T, U, F, G>(k, b * U, first, gi, ha, hb);
            }
        }
        let mail = sh.mail[*count % 2].get();
        // SAFETY: this side alone writes `[lo, hi)` of this mailbox, and the other side
        // last read it before the barrier this side passed at the previous step.
        unsafe {
            let m = (*mail).as_mut_ptr();
            std::ptr::copy_nonoverlapping(hb[lo..hi].as_ptr(), m.add(lo), hi - lo);
        }
        *count += 1;
        sh.done[side].store(*count, Ordering::Release);
        let want = *count;
        spin_until(&sh.broken, || {
            sh.done[1 - side].load(Ordering::Acquire) >= want
        });
        // SAFETY: the other side wrote `[olo, ohi)` before its release of `want`.
        unsafe {
            let m = (*mail).as_ptr();
            std::ptr::copy_nonoverlapping(m.add(olo), hb[olo..ohi].as_mut_ptr(), ohi - olo);
        }
        std::mem::swap(&mut ha, &mut hb);
    }
    if hlen % 2 == 1 {
        // The result is in the second buffer: copy it into the first.
        hb.copy_from_slice(ha);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn window_avx512<T: Real, const U: usize, const G: bool>(
    k: &OneStep<T>,
    sh: &Shared<T>,
    side: usize,
    hlen: usize,
    off: usize,
    half: &mut Half<T>,
) {
    window_generic::<T, U, true, G>(k, sh, side, hlen, off, half)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn window_avx2<T: Real, const U: usize, const G: bool>(
    k: &OneStep<T>,
    sh: &Shared<T>,
    side: usize,
    hlen: usize,
    off: usize,
    half: &mut Half<T>,
) {
    window_generic::<T, U, true, G>(k, sh, side, hlen, off, half)
}

/// One window on one side, with the code path and unit block of `T` (as `gru_one`).
fn window<T: OneReal>(
    k: &OneStep<T>,
    sh: &Shared<T>,
    side: usize,
    hlen: usize,
    off: usize,
    half: &mut Half<T>,
) {
    // The same (U, F, G) per type and path as `OneReal::run_one`.
    macro_rules! go {
        ($u:literal, $g:literal) => {
            match k.isa {
                // SAFETY: `isa()` found the features these kernels are compiled for.
                #[cfg(target_arch = "x86_64")]
                Isa::Avx512 => unsafe { window_avx512::<T, $u, $g>(k, sh, side, hlen, off, half) },
                #[cfg(target_arch = "x86_64")]
                Isa::Avx2 => unsafe { window_avx2::<T, $u, $g>(k, sh, side, hlen, off, half) },
                _ => window_generic::<T, $u, false, false>(k, sh, side, hlen, off, half),
            }
        };
    }
    match (T::UNITS, T::FUSED_GATES) {
        (16, false) => go!(16, false),
        (32, true) => go!(32, true),
        _ => unreachable!("gru_pair: unit block {} not compiled", T::UNITS),
    }
}

/// Windows timed each way before [`Pair::window`] settles on the faster.
const PROBE_WINDOWS: usize = 3;

/// How [`Pair::window`] runs the next window.
#[derive(Debug, Clone, Copy)]
enum Mode {
    /// Alternating pair and one thread, keeping the fastest window time of each.
    Probe {
        n: usize,
        pair: Duration,
        alone: Duration,
    },
    /// On both threads.
    Pair,
    /// On the main thread alone (the helper has been stopped).
    Alone,
}

/// The main thread's end of a running pair: see [`with_pair`].
pub(crate) struct Pair<'a, T> {
    k: &'a OneStep<T>,
    sh: &'a Shared<T>,
    hlen: usize,
    half: Half<T>,
    one: OneScratch<T>,
    posted: usize,
    mode: Mode,
    h: Vec<f64>,
}

impl<T: OneReal> Pair<'_, T> {
    /// The window inputs, to update between windows.
    pub fn ring(&mut self) -> &mut Ring {
        // SAFETY: no window is running (`window` returns only after the helper's last
        // read of the ring for that window), and `&mut self` keeps this borrow from
        // overlapping `window`.
        unsafe { &mut *self.sh.ring.get() }
    }

    /// Runs the window at ring offset `off` over `H` steps from `h_0 = 0`; returns its
    /// final hidden state (float64). Both ways give the same bits, so the first windows
    /// are timed each way and the rest run the faster: on a virtual machine the two
    /// vCPUs may share a physical core, and the pair is then slower than one thread.
    pub fn window(&mut self, off: usize) -> &[f64] {
        match self.mode {
            Mode::Pair => self.window_pair(off),
            Mode::Alone => self.window_alone(off),
            Mode::Probe { n, pair, alone } => {
                let t0 = Instant::now();
                if n % 2 == 0 {
                    self.window_pair(off);
                } else {
                    self.window_alone(off);
                }
                let dt = t0.elapsed();
                let (pair, alone) = if n % 2 == 0 {
                    (pair.min(dt), alone)
                } else {
                    (pair, alone.min(dt))
                };
                self.mode = if n + 1 < 2 * PROBE_WINDOWS {
                    Mode::Probe {
                        n: n + 1,
                        pair,
                        alone,
                    }
                } else if pair < alone {
                    Mode::Pair
                } else {
                    self.sh.posted.store(STOP, Ordering::Release);
                    Mode::Alone
                };
            }
        }
        &self.h
    }

    /// The window on both threads, the result in `self.h`.
    fn window_pair(&mut self, off: usize) {
        self.sh.offset.store(off, Ordering::Relaxed);
        self.posted += 1;
        self.sh.posted.store(self.posted, Ordering::Release);
        window(self.k, self.sh, 0, self.hlen, off, &mut self.half);
        for (o, v) in self.h.iter_mut().zip(&self.half.ha) {
            *o = v.to_f64();
        }
    }

    /// The window on this thread alone (`gru_one`), the result in `self.h`.
    fn window_alone(&mut self, off: usize) {
        let hlen = self.hlen;
        // SAFETY: the helper is waiting for a post (or stopped): it does not read the ring.
        let ring = unsafe { &*self.sh.ring.get() };
        self.k.run(
            hlen,
            &mut self.one,
            #[inline(always)]
            |kk, gi| ring.step_input(hlen, off, kk, gi),
        );
        self.h.copy_from_slice(&self.one.h);
    }
}

/// Runs `body` with a helper thread for `k`'s second half; windows of `hlen` steps read
/// `ring`. The helper starts and ends inside this call.
pub(crate) fn with_pair<T: OneReal, R>(
    k: &OneStep<T>,
    hlen: usize,
    ring: Ring,
    body: impl FnOnce(&mut Pair<'_, T>) -> R,
) -> R {
    let nh = k.nh;
    let sh = Shared::<T>::new(nh, ring);
    std::thread::scope(|s| {
        let shr = &sh;
        s.spawn(move || {
            let _guard = BreakOnUnwind(&shr.broken);
            let mut half = Half::<T>::new(nh);
            let mut seen = 0;
            loop {
                spin_until(&shr.broken, || shr.posted.load(Ordering::Acquire) != seen);
                let posted = shr.posted.load(Ordering::Acquire);
                if posted == STOP {
                    return;
                }
                seen = posted;
                let off = shr.offset.load(Ordering::Relaxed);
                window(k, shr, 1, hlen, off, &mut half);
            }
        });
        let _guard = BreakOnUnwind(&sh.broken);
        let mut pair = Pair {
            k,
            sh: &sh,
            hlen,
            half: Half::new(nh),
            one: OneScratch::default(),
            posted: 0,
            mode: Mode::Probe {
                n: 0,
                pair: Duration::MAX,
                alone: Duration::MAX,
            },
            h: vec![0.0; nh],
        };
        let r = body(&mut pair);
        sh.posted.store(STOP, Ordering::Release);
        r
    })
}

#[cfg(test)]
mod tests {
    use super::super::gru_kernel::testing;
    use super::*;

    /// Windows per check: the probe (both ways) and then the chosen way.
    const WINDOWS: usize = 2 * PROBE_WINDOWS + 3;

    /// Every path this CPU has, both precisions, hidden sizes with and without single
    /// units, odd and even window lengths, several windows (mailbox parity across
    /// windows; the probe's alternation and the way chosen after it): the pair gives bit
    /// for bit the one-thread kernel.
    #[test]
    fn pair_matches_one_thread() {
        let mut rnd = testing::rng(4242);
        let paths = testing::paths();
        for (nh, hlen) in [(64usize, 7usize), (64, 50), (37, 6), (5, 3)] {
            let g3 = 3 * nh;
            let w_hh_t: Vec<f64> = (0..nh * g3).map(|_| rnd()).collect();
            let b_hh: Vec<f64> = (0..g3).map(|_| rnd()).collect();
            let ring = Ring {
                p: (0..hlen * g3).map(|_| 3.0 * rnd()).collect(),
                q: (0..hlen * g3).map(|_| rnd()).collect(),
                c: (0..g3).map(|_| rnd()).collect(),
            };
            for &isa in paths {
                fn check<T: OneReal>(
                    isa: Isa,
                    nh: usize,
                    hlen: usize,
                    w: &[f64],
                    b: &[f64],
                    ring: &Ring,
                ) {
                    let k = OneStep::<T>::new_for(isa, nh, w, b);
                    let mut s = OneScratch::<T>::default();
                    let want: Vec<Vec<f64>> = (0..WINDOWS)
                        .map(|w| {
                            let mut r = ring.clone();
                            r.c.iter_mut().for_each(|c| *c += 0.1 * w as f64);
                            k.run(hlen, &mut s, |kk, gi| r.step_input(hlen, 3 * w, kk, gi));
                            s.h.clone()
                        })
                        .collect();
                    let got = with_pair(&k, hlen, ring.clone(), |pair| {
                        (0..WINDOWS)
                            .map(|w| {
                                pair.ring().c = ring.c.iter().map(|c| c + 0.1 * w as f64).collect();
                                pair.window(3 * w).to_vec()
                            })
                            .collect::<Vec<_>>()
                    });
                    assert_eq!(got, want, "{isa:?} nh {nh} H {hlen}");
                }
                check::<f64>(isa, nh, hlen, &w_hh_t, &b_hh, &ring);
                check::<f32>(isa, nh, hlen, &w_hh_t, &b_hh, &ring);
            }
        }
    }
}
