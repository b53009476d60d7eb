//! Replay speed against the PyTorch reference, same machine, checkpoint, windows and
//! thread count, measured in one run; prints the ratios.
//!
//! (a) one-step replay throughput: `Model::one_step_flight` over every window of the
//!     flights vs `ustar_train.evaluate.one_step_predictions` (torch float64, batch 256);
//! (b) rollout per-step latency at batch 1: `Model::rollout` vs `UStarModel.rollout`
//!     (torch eager).
//!
//! `cargo bench --bench replay_vs_torch`. Environment (defaults in brackets):
//! `USTAR_BENCH_MODEL` [models/e5-default], `USTAR_BENCH_DATA` (an episode CSV) [data/samples/sim_id_test_48.csv, else the first
//! CSV in data/samples/, else a synthetic 40 s flight], `USTAR_BENCH_THREADS` [2],
//! `USTAR_BENCH_ROLLOUT_STEPS` [100], `USTAR_BENCH_REPEATS` [3]; `USTAR_BENCH_NO_TORCH`
//! skips the peer (for profiling the Rust side alone).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use ustar::model::fixture::synthetic_episode;
use ustar::model::Model;
use ustar_episode::{read_episodes, write_episodes, ReadOptions};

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
    // (a) one-step.
    let mut best = f64::INFINITY;
    let mut sink = 0.0;
    for _ in 0..repeats {
        let t0 = Instant::now();
        pool.install(|| {
            for e in &eps {
                let o = model.one_step_flight(&e.state, &e.controls, &e.wind);
                sink += o.mean[0][0];
            }
        });
        best = best.min(t0.elapsed().as_secs_f64());
    }
    let rust_wps = windows as f64 / best;
    // (b) rollout at batch 1, single thread (it is sequential).
    let e = eps.iter().max_by_key(|e| e.len()).expect("a flight");
    let k = steps.min(e.len() - h);
    let _ = model.rollout(&e.state, &e.controls, &e.wind, Some(2));
    let mut rbest = f64::INFINITY;
    for _ in 0..repeats {
        let t0 = Instant::now();
        let r = model.rollout(&e.state, &e.controls, &e.wind, Some(k));
        rbest = rbest.min(t0.elapsed().as_secs_f64());
        sink += r.mean[k - 1][0];
    }
    let rust_step_ms = rbest / k as f64 * 1e3;
    // predict_one (the live shadow path), batch 1.
    let n1 = 200.min(e.len() - h);
    let t0 = Instant::now();
    for i in 0..n1 {
        let o = model.predict_one(&e.state[i..i + h], &e.controls[i..i + h], &e.wind[i..i + h]);
        sink += o.mean[0];
    }
    let p1_ms = t0.elapsed().as_secs_f64() / n1 as f64 * 1e3;
    std::hint::black_box(sink);

    println!(
        "  rust  one-step: {:.0} windows/s ({:.4} ms per window, best of {repeats})",
        rust_wps,
        1e3 / rust_wps
    );
    println!("  rust  rollout : {rust_step_ms:.4} ms per step at batch 1 ({k} steps)");
    println!("  rust  predict_one (shadow path): {p1_ms:.4} ms per call");
    println!("  paper: 0.0266 ms per one-step forward (E5, RTX 4070, batch 256); rust per-window time here is {:.2}x that", (1e3 / rust_wps) / 0.0266);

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
    let t_wps = j["one_step_windows_per_s"]
        .as_f64()
        .expect("one_step_windows_per_s");
    let t_step = j["rollout_step_ms"].as_f64().expect("rollout_step_ms");
    assert_eq!(
        j["windows"].as_u64(),
        Some(windows as u64),
        "both sides must see the same windows"
    );
    println!(
        "  torch one-step: {:.0} windows/s ({:.4} ms per window, batch {}, torch {})",
        t_wps,
        1e3 / t_wps,
        j["batch"],
        j["torch"]
    );
    println!("  torch rollout : {t_step:.4} ms per step at batch 1 (eager)");
    println!(
        "(a) one-step throughput ratio rust/torch: {:.1}x (target >= 5x)",
        rust_wps / t_wps
    );
    println!(
        "(b) rollout per-step latency ratio torch/rust: {:.1}x (target >= 20x)",
        t_step / rust_step_ms
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
