//! Parity with PyTorch: every checkpoint under `models/*/` that ships a
//! `golden.safetensors`, and `$USTAR_CI_MODEL` when set (the CI trains and exports a tiny
//! model first), must reproduce the PyTorch outputs: one-step outputs within 1e-5 and
//! the 50-step rollout within 1e-4 (relative, or absolute below 1).
//! `$USTAR_PARITY_EXTRA` (colon-separated folders) adds more checkpoints.

use std::path::{Path, PathBuf};

use ustar::model::golden::{compare, Golden};
use ustar::model::Model;

/// Relative errors are taken against max(|torch|, 1): "absolute near zero".
const FLOOR: f64 = 1.0;

fn checkpoints() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(root.join("models")) {
        for e in rd.flatten() {
            if e.path().join("golden.safetensors").is_file() {
                out.push(e.path());
            }
            // A switch's experts are checkpoints of their own (tests/switch.rs: its rule).
            if ustar::model::switch::is_switch(&e.path()) {
                for x in ["nominal", "robust"] {
                    out.push(e.path().join(x));
                }
            }
        }
    }
    for var in ["USTAR_CI_MODEL", "USTAR_PARITY_EXTRA"] {
        if let Ok(v) = std::env::var(var) {
            for p in v.split(':').filter(|s| !s.is_empty()) {
                let p = PathBuf::from(p);
                assert!(
                    p.join("golden.safetensors").is_file(),
                    "${var}: {} has no golden.safetensors",
                    p.display()
                );
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn check(dir: &Path) -> Result<String, String> {
    let m = Model::load(dir).map_err(|e| e.to_string())?;
    let g =
        Golden::read(&dir.join("golden.safetensors"), m.history()).map_err(|e| e.to_string())?;
    if g.x.len() < 64 || g.rollout_mean.len() < 50 {
        return Err(format!(
            "golden has {} windows and {} rollout steps (need >= 64 and >= 50)",
            g.x.len(),
            g.rollout_mean.len()
        ));
    }
    let worst = compare(&m, &g, FLOOR);
    let mut lines = Vec::new();
    let mut bad = false;
    for w in &worst {
        let tol = if w.output == "rollout" { 1e-4 } else { 1e-5 };
        let ok = w.error <= tol;
        bad |= !ok;
        lines.push(format!(
            "  {:<14} worst rel err {:.3e} (window/step {}, component {}: rust {} torch {}) {}",
            w.output,
            w.error,
            w.index,
            w.component,
            w.rust,
            w.torch,
            if ok { "ok" } else { "FAIL" }
        ));
    }
    let text = format!(
        "{} ({}):\n{}",
        dir.display(),
        m.card().variant.as_str(),
        lines.join("\n")
    );
    if bad {
        Err(text)
    } else {
        Ok(text)
    }
}

#[test]
fn golden_parity_with_pytorch() {
    let cps = checkpoints();
    if cps.is_empty() {
        println!("SKIP: no models/*/golden.safetensors and USTAR_CI_MODEL not set");
        return;
    }
    let mut failures = Vec::new();
    for dir in &cps {
        match check(dir) {
            Ok(t) => println!("{t}"),
            Err(t) => {
                println!("{t}");
                failures.push(t);
            }
        }
    }
    assert!(
        failures.is_empty(),
        "parity failed:\n{}",
        failures.join("\n")
    );
}

/// `--precision f32`: the batched one-step path at float32 against PyTorch float32 on the
/// same golden windows (`f32.*` tensors) within 1e-4 relative, and the rollout within
/// 1e-3. Every bundled checkpoint's golden file must carry the float32 outputs
/// (scripts/add-f32-golden.py), so this cannot pass by finding none.
#[test]
fn golden_parity_with_pytorch_float32() {
    let cps = checkpoints();
    if cps.is_empty() {
        println!("SKIP: no models/*/golden.safetensors and USTAR_CI_MODEL not set");
        return;
    }
    let mut failures = Vec::new();
    for dir in &cps {
        let m = Model::load(dir)
            .unwrap()
            .with_precision(ustar::model::Precision::F32);
        let g = Golden::read(&dir.join("golden.safetensors"), m.history()).unwrap();
        let Some(worst) = ustar::model::golden::compare_f32(&m, &g, FLOOR) else {
            failures.push(format!(
                "{}: golden.safetensors has no f32.* outputs (scripts/add-f32-golden.py)",
                dir.display()
            ));
            continue;
        };
        assert!(
            worst.iter().any(|w| w.output == "mean") && worst.iter().any(|w| w.output == "rollout")
        );
        for w in &worst {
            let tol = if w.output == "rollout" { 1e-3 } else { 1e-4 };
            let line = format!(
                "{} f32 {:<8} worst rel err {:.3e} (window/step {}, component {}: rust {} torch {})",
                dir.display(),
                w.output,
                w.error,
                w.index,
                w.component,
                w.rust,
                w.torch
            );
            println!("{line}");
            if w.error > tol {
                failures.push(line);
            }
        }
    }
    assert!(
        failures.is_empty(),
        "float32 parity failed:\n{}",
        failures.join("\n")
    );
}
