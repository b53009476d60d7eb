//! Replay speed against the PyTorch reference, same machine, checkpoint, windows and
//! thread count, measured in one run; prints the ratios.
//!
//! (a) one-step replay throughput: `Model::one_step_flight` over every window of the
//!     flights, at float64 and at float32 (`Precision`), vs PyTorch at its best of the
//!     same precision (benches/replay_vs_torch.py: inference mode, batch sweep 64..8192,
//!     `torch.compile` at float32, and at float64 `ustar-train evaluate`'s own path under
//!     `no_grad` when that was faster), and vs that evaluate path alone;
//! (b) rollout per-step latency at batch 1: `Model::rollout` vs `UStarModel.rollout`
//!     (torch eager), at float64 and at float32 (`Precision` against the float32 model).
//!
//! The 1-minute load average is read before anything runs; when it is above
//! [`QUIET_LOAD_PER_CORE`] per core the ratios are withheld ("ratio withheld: load X"),
//! since PyTorch's threads collapse on a busy machine (its batch-1 rollout went from
//! 1.9 ms to 60 ms per step while another process held a core).
//!
//! `cargo bench --bench replay_vs_torch`. Environment (defaults in brackets):
//! `USTAR_BENCH_MODEL` [models/e5-default], `USTAR_BENCH_DATA` (an episode CSV) [data/samples/sim_id_test_48.csv, else the first
//! CSV in data/samples/, else a synthetic 40 s flight], `USTAR_BENCH_THREADS` [2],
//! `USTAR_BENCH_ROLLOUT_STEPS` [100], `USTAR_BENCH_REPEATS` [3], `USTAR_BENCH_ROLLOUT_REPEATS`
//! (timed rollouts per precision) [`USTAR_BENCH_REPEATS`]; `USTAR_BENCH_NO_TORCH`
//! skips the peer (for profiling the Rust side alone), `USTAR_BENCH_NO_COMPILE` skips the
//! `torch.compile` attempt (it compiles for about 20 s).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use ustar::model::fixture::synthetic_episode;
use ustar::model::{Model, Precision};
use ustar_episode::{read_episodes, write_episodes, ReadOptions};

/// Above this 1-minute load average per core (at the start), ratios are not printed.
const QUIET_LOAD_PER_CORE: f64 = 0.5;

/// The 1-minute load average (`/proc/loadavg`), when readable.
fn load1() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn env_or<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn pick_data(root: &Path, tmp: &Path) -> PathBuf {
    if let Ok(p) = std::env::var("USTAR_BENCH_DATA") {
        return PathBuf::from(p);
    }
    // The paper's representative id_test episode (1951 windows): a fixed, full-length input.
    let preferred = root.join("data/samples/sim_id_test_48.csv");
    if preferred.is_file() {
        return preferred;
    }
    if let Ok(rd) = std::fs::read_dir(root.join("data/samples")) {
        let mut v: Vec<PathBuf> = rd
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "csv"))
            .collect();
        v.sort();
        if let Some(p) = v.into_iter().next() {
            return p;
        }
    }
    let ep = synthetic_episode(0, "bench", 2001, 11);
    let p = tmp.join("bench_synthetic.csv");
    write_episodes(&p, &[ep]).expect("write synthetic flight");
    p
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model_dir = std::env::var("USTAR_BENCH_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join("models/e5-default"));
    let threads: usize = env_or("USTAR_BENCH_THREADS", 2);
    let steps: usize = env_or("USTAR_BENCH_ROLLOUT_STEPS", 100);
    let repeats: usize = env_or("USTAR_BENCH_REPEATS", 3);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let load_start = load1();
    let model = match Model::load(&model_dir) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("replay_vs_torch: cannot load the checkpoint ({e}); set USTAR_BENCH_MODEL to a checkpoint folder");
            std::process::exit(2);
        }
    };
    let tmp = std::env::temp_dir().join(format!("ustar-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("temp dir");
    let data = pick_data(root, &tmp);
    let eps = read_episodes(
        &data,
        &ReadOptions {
            min_samples: model.history() + 1,
        },
    )
    .expect("read bench data")
    .episodes;
    let h = model.history();
    let windows: usize = eps.iter().map(|e| e.len() - h).sum();
    println!("replay_vs_torch: checkpoint {} ({}), data {} ({} flights, {windows} windows), {threads} thread(s)", model.card().name, model.card().variant.as_str(), data.display(), eps.len());

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    // (a) one-step, both precisions.
    let mut sink = 0.0;
    let mut one_step = |m: &Model| -> f64 {
        let mut best = f64::INFINITY;
        for _ in 0..repeats {
            let t0 = Instant::now();
            pool.install(|| {
                for e in &eps {
                    let o = m.one_step_flight(&e.state, &e.controls, &e.wind);
                    sink += o.mean[0][0];
                }
            });
            best = best.min(t0.elapsed().as_secs_f64());
        }
        best / windows as f64 * 1e3
    };
    let rust_ms_f64 = one_step(&model);
    let rust_ms_f32 = one_step(&model.clone().with_precision(Precision::F32));
    // (b) rollout at batch 1, single thread (it is sequential), both precisions.
    let e = eps.iter().max_by_key(|e| e.len()).expect("a flight");
    let k = steps.min(e.len() - h);
    let rollout_repeats: usize = env_or("USTAR_BENCH_ROLLOUT_REPEATS", repeats);
    let mut rollout = |m: &Model| -> f64 {
        let _ = m.rollout(&e.state, &e.controls, &e.wind, Some(2));
        let mut rbest = f64::INFINITY;
        for _ in 0..rollout_repeats {
            let t0 = Instant::now();
            let r = m.rollout(&e.state, &e.controls, &e.wind, Some(k));
            rbest = rbest.min(t0.elapsed().as_secs_f64());
            sink += r.mean[k - 1][0];
        }
        rbest / k as f64 * 1e3
    };
    let rust_step_ms = rollout(&model);
    let rust_step_ms_f32 = rollout(&model.clone().with_precision(Precision::F32));
    // predict_one (the live shadow path), batch 1.
    let n1 = 200.min(e.len() - h);
    let t0 = Instant::now();
    for i in 0..n1 {
        let o = model.predict_one(&e.state[i..i + h], &e.controls[i..i + h], &e.wind[i..i + h]);
        sink += o.mean[0];
    }
    let p1_ms = t0.elapsed().as_secs_f64() / n1 as f64 * 1e3;
    std::hint::black_box(sink);

    for (p, ms) in [("f64", rust_ms_f64), ("f32", rust_ms_f32)] {
        println!(
            "  rust  one-step {p}: {ms:.4} ms per window ({:.0} windows/s, best of {repeats}); paper 0.0266 ms (E5, RTX 4070, batch 256): {:.2}x that",
            1e3 / ms,
            ms / 0.0266
        );
    }
    println!("  rust  rollout f64: {rust_step_ms:.4} ms per step at batch 1 ({k} steps, best of {rollout_repeats})");
    println!("  rust  rollout f32: {rust_step_ms_f32:.4} ms per step at batch 1 ({k} steps, best of {rollout_repeats})");
    println!("  rust  predict_one (shadow path): {p1_ms:.4} ms per call");
    let threshold = QUIET_LOAD_PER_CORE * cores as f64;
    let quiet = match load_start {
        Some(l) => {
            println!("  load average (1 min) at start: {l:.2} on {cores} core(s); ratios need <= {threshold:.2} ({QUIET_LOAD_PER_CORE} per core)");
            l <= threshold
        }
        None => {
            println!("  load average unreadable (/proc/loadavg): ratios withheld");
            false
        }
    };
    let ratio = |r: f64, target: &str| -> String {
        if quiet {
            format!("{r:.1}x (target {target})")
        } else {
            format!("ratio withheld: load {:.2}", load_start.unwrap_or(f64::NAN))
        }
    };
    let py = root.join(".venv/bin/python");
    if std::env::var_os("USTAR_BENCH_NO_TORCH").is_some() {
        println!("  torch peer skipped (USTAR_BENCH_NO_TORCH set)");
        return;
    }
    if !py.is_file() {
        println!(
            "  torch peer skipped: {} not found (scripts/setup.sh)",
            py.display()
        );
        return;
    }
    let out = Command::new(&py)
        .arg(root.join("benches/replay_vs_torch.py"))
        .arg("--model")
        .arg(&model_dir)
        .arg("--data")
        .arg(&data)
        .args([
            "--threads",
            &threads.to_string(),
            "--rollout-steps",
            &k.to_string(),
            "--repeats",
            &repeats.to_string(),
        ])
        .args(std::env::var_os("USTAR_BENCH_NO_COMPILE").map(|_| "--no-compile"))
        .output()
        .expect("run the torch peer");
    if !out.status.success() {
        println!(
            "  torch peer failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::process::exit(1);
    }
    let line = String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()
        .unwrap_or("")
        .to_string();
    let j: serde_json::Value = serde_json::from_str(&line).expect("torch peer JSON");
    assert_eq!(
        j["windows"].as_u64(),
        Some(windows as u64),
        "both sides must see the same windows"
    );
    let ms = |v: &serde_json::Value| v["ms_per_window"].as_f64();
    let evaluate = ms(&j["evaluate_f64"]).expect("evaluate_f64");
    let t64 = ms(&j["f64"]).expect("f64");
    let t32_eager = ms(&j["f32"]).expect("f32");
    let compiled = ms(&j["f32_compiled"]);
    println!("  torch {}: one-step f64 {t64:.4} ms per window (best batch {}, inference mode); `ustar-train evaluate` path {evaluate:.4} (batch 256)", j["torch"], j["f64"]["batch"]);
    println!(
        "  torch one-step f32 eager: {t32_eager:.4} ms per window (best batch {})",
        j["f32"]["batch"]
    );
    match compiled {
        Some(c) => println!(
            "  torch one-step f32 torch.compile: {c:.4} ms per window (batch {}, compile {:.1} s)",
            j["f32_compiled"]["batch"],
            j["f32_compiled"]["compile_s"].as_f64().unwrap_or(f64::NAN)
        ),
        None => println!(
            "  torch one-step f32 torch.compile: not used ({})",
            j["f32_compiled"]["error"].as_str().unwrap_or("?")
        ),
    }
    let t32 = compiled.map_or(t32_eager, |c| c.min(t32_eager));
    // The best float64 configuration: the sweep's or the evaluate path's (`no_grad`,
    // batch 256), whichever was faster in this run.
    let t64 = t64.min(evaluate);
    let t_step = j["rollout_step_ms_f64"]
        .as_f64()
        .expect("rollout_step_ms_f64");
    let t_step32 = j["rollout_step_ms_f32"]
        .as_f64()
        .expect("rollout_step_ms_f32");
    println!("  torch rollout f64: {t_step:.4} ms per step at batch 1 (eager)");
    println!("  torch rollout f32: {t_step32:.4} ms per step at batch 1 (eager)");
    println!(
        "(a) one-step f64 ratio rust/torch-best: {}",
        ratio(t64 / rust_ms_f64, ">= 5x")
    );
    println!(
        "(a) one-step f32 ratio rust/torch-best: {}",
        ratio(t32 / rust_ms_f32, ">= 5x")
    );
    println!(
        "(a) one-step f64 ratio rust/`ustar-train evaluate`: {}",
        ratio(evaluate / rust_ms_f64, "-")
    );
    println!(
        "(b) rollout f64 per-step latency ratio torch/rust: {}",
        ratio(t_step / rust_step_ms, ">= 25x")
    );
    println!(
        "(b) rollout f32 per-step latency ratio torch/rust: {}",
        ratio(t_step32 / rust_step_ms_f32, ">= 25x")
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
