//! One lockstep GRU step of the batched one-step path (`nh = 64`: the `[3·64 × 64] · [64 × B]`
//! hidden product plus the gate math), timed two ways in one run: (a) faer's matmul
//! (`Par::Seq`, one thread) followed by the kernel's gate math, and (b) the project's
//! hand kernel (`src/model/gru_kernel.rs`, product and gates fused in registers). The
//! kernel's entry runs whole windows, so both run the 50-step window recurrence of every
//! window and the time is divided by the steps. B = 32 windows (one flight's first 32) and
//! B = 1951 (a whole 2000-sample flight; the kernel walks it in blocks of its lanes, faer
//! takes it in one product per step). float64 and float32.
//!
//! Prints ns per step (of all B windows), the ratio faer / hand and the 1-minute load
//! average; ratios taken under load (above 0.5) are marked. Run:
//! `cargo bench --bench gru_product_bench` (about half a minute).

use std::hint::black_box;
use std::time::Instant;
use ustar::model::kernel_bench::{FaerF32, FaerF64, Flight, HandF32, HandF64};

const NH: usize = 64;
const STEPS: usize = 50;

fn uniform(n: usize, seed: u64, scale: f64) -> Vec<f64> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * scale
        })
        .collect()
}

fn load_1min() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Best time of `f` over `reps` calls, seconds.
fn best(reps: usize, mut f: impl FnMut() -> f64) -> f64 {
    let mut t = f64::INFINITY;
    for _ in 0..reps {
        let s = Instant::now();
        black_box(f());
        t = t.min(s.elapsed().as_secs_f64());
    }
    t
}

fn main() {
    let g3 = 3 * NH;
    let n = 2000;
    // Weights of a trained GRU's scale (|w| < 1/sqrt(nh)), projections of order one.
    let w_hh_t = uniform(NH * g3, 1, 1.0 / (NH as f64).sqrt());
    let b_hh = uniform(g3, 2, 0.1);
    let pt = uniform(g3 * n, 3, 1.0);
    let qt = uniform(g3 * n, 4, 0.1);
    let mut base = b_hh.clone();
    base[2 * NH..].fill(0.0);
    let load = load_1min();
    let hand_lanes = HandF64::new(NH, &w_hh_t, &b_hh).lanes();
    let hand_lanes32 = HandF32::new(NH, &w_hh_t, &b_hh).lanes();
    println!(
        "gru_product_bench: nh {NH}, {STEPS} steps per window, one thread; kernel lanes f64 {hand_lanes}, f32 {hand_lanes32}; 1-minute load average {}",
        load.map_or("unreadable".into(), |l| format!("{l:.2}"))
    );
    for windows in [32usize, n - STEPS + 1] {
        let f = Flight {
            pt: &pt,
            qt: &qt,
            n,
            base: &base,
            windows,
            steps: STEPS,
        };
        let reps = if windows <= 32 { 200 } else { 8 };
        let per_step = |t: f64| t * 1e9 / STEPS as f64;
        // float64
        let mut hand = HandF64::new(NH, &w_hh_t, &b_hh);
        let mut faer = FaerF64::new(NH, &w_hh_t, &b_hh, windows);
        let (ch, cf) = (hand.run(&f), faer.run(&f));
        let (mut th, mut tf) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..3 {
            th = th.min(best(reps, || hand.run(&f)));
            tf = tf.min(best(reps, || faer.run(&f)));
        }
        println!(
            "  f64 B={windows:<5} hand {:>10.0} ns/step   faer {:>10.0} ns/step   faer/hand {:.2}   (checksums agree to {:.1e})",
            per_step(th),
            per_step(tf),
            tf / th,
            (ch - cf).abs() / ch.abs().max(1.0)
        );
        // float32
        let mut hand = HandF32::new(NH, &w_hh_t, &b_hh);
        let mut faer = FaerF32::new(NH, &w_hh_t, &b_hh, windows);
        let (ch, cf) = (hand.run(&f), faer.run(&f));
        let (mut th, mut tf) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..3 {
            th = th.min(best(reps, || hand.run(&f)));
            tf = tf.min(best(reps, || faer.run(&f)));
        }
        println!(
            "  f32 B={windows:<5} hand {:>10.0} ns/step   faer {:>10.0} ns/step   faer/hand {:.2}   (checksums agree to {:.1e})",
            per_step(th),
            per_step(tf),
            tf / th,
            (ch - cf).abs() / ch.abs().max(1.0)
        );
    }
    // The same product at the kernel's own block (faer in blocks of the kernel's lanes).
    let f = Flight {
        pt: &pt,
        qt: &qt,
        n,
        base: &base,
        windows: n - STEPS + 1,
        steps: STEPS,
    };
    let mut faer = FaerF64::new(NH, &w_hh_t, &b_hh, hand_lanes);
    let mut hand = HandF64::new(NH, &w_hh_t, &b_hh);
    let (mut th, mut tf) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..3 {
        th = th.min(best(8, || hand.run(&f)));
        tf = tf.min(best(8, || faer.run(&f)));
    }
    println!(
        "  f64 flight, faer in blocks of {hand_lanes}: hand {:.0} ns/step, faer {:.0} ns/step, faer/hand {:.2}",
        th * 1e9 / STEPS as f64,
        tf * 1e9 / STEPS as f64,
        tf / th
    );
    match load {
        Some(l) if l <= 0.5 => println!("  quiet machine (load {l:.2}): ratios stand"),
        Some(l) => println!("  UNDER LOAD ({l:.2} > 0.5): ratios are indicative only"),
        None => println!("  load unknown: ratios are indicative only"),
    }
}
