//! Cross-check of the Monte Carlo rollout intervals: `ustar replay --calibration FILE
//! --rollout-samples N --seed S` and `ustar-train evaluate --calibration FILE
//! --rollout-samples N --rollout-seed S` draw the same sample paths (SplitMix64, Box-Muller,
//! the same stream seeds), so their `rollout.uncertainty` (raw and calibrated PICP95 and
//! MPIW95 per horizon, band coverage, trajectory counts) agree to 1e-6 relative, per flight
//! and pooled. Kept quick: the first 12 s of one `id_test` flight, calibrated on itself
//! with 3 samples (the Python rollout is a float64 torch loop).
//!
//! Needs `.venv/bin/ustar-train`, `$USTAR_CI_MODEL` and `$USTAR_CI_DATA` (as
//! tests/conformal_crosscheck.rs); without them the test prints why it is skipped.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

const TOL: f64 = 1e-6;
/// Rows of the cut flight (12 s at 50 Hz plus one: scored trajectories from 6 s and 11 s).
const ROWS: usize = 601;

fn walk(what: &str, a: &Value, b: &Value, fails: &mut Vec<String>, n: &mut usize) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, v) in x {
                walk(
                    &format!("{what}.{k}"),
                    v,
                    y.get(k).unwrap_or(&Value::Null),
                    fails,
                    n,
                );
            }
            if x.len() != y.len() {
                fails.push(format!("{what}: keys {:?} vs {:?}", x.keys(), y.keys()));
            }
        }
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            if (x - y).abs() <= TOL * x.abs().max(y.abs()) {
                *n += 1;
            } else {
                fails.push(format!("{what}: rust {x} vs python {y}"));
            }
        }
        (x, y) if x == y => {}
        (x, y) => fails.push(format!("{what}: rust {x} vs python {y}")),
    }
}

#[test]
fn mc_rollout_intervals_of_replay_match_ustar_train_evaluate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let exe = root.join(".venv/bin/ustar-train");
    if !exe.is_file() {
        println!(
            "SKIP mc_rollout_crosscheck: {} not found (run scripts/setup.sh)",
            exe.display()
        );
        return;
    }
    let (Ok(model_dir), Ok(data_dir)) = (
        std::env::var("USTAR_CI_MODEL"),
        std::env::var("USTAR_CI_DATA"),
    ) else {
        println!("SKIP mc_rollout_crosscheck: USTAR_CI_MODEL and USTAR_CI_DATA are not both set");
        return;
    };
    let td = tempfile::tempdir().unwrap();
    let data = td.path().join("data");
    std::fs::create_dir(&data).unwrap();
    let text = std::fs::read_to_string(Path::new(&data_dir).join("id_test.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let first = lines
        .clone()
        .next()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .to_string();
    let rows: Vec<&str> = lines
        .filter(|l| l.split(',').next() == Some(first.as_str()))
        .take(ROWS)
        .collect();
    assert_eq!(
        rows.len(),
        ROWS,
        "id_test's first flight is shorter than {ROWS} rows"
    );
    let csv = data.join("id_test.csv");
    std::fs::write(&csv, format!("{header}\n{}\n", rows.join("\n"))).unwrap();
    let cal = td.path().join("cal.json");
    let ustar = env!("CARGO_BIN_EXE_ustar");
    let mc = ["--rollout-samples", "3"];
    let st = Command::new(ustar)
        .args(["calibrate", "--model", &model_dir, "--seed", "5"])
        .args(mc)
        .arg("--out")
        .arg(&cal)
        .arg(&csv)
        .status()
        .unwrap();
    assert!(st.success(), "ustar calibrate failed: {st}");
    let rep = td.path().join("rep");
    let st = Command::new(ustar)
        .args(["replay", "--model", &model_dir, "--seed", "9"])
        .args(mc)
        .arg("--calibration")
        .arg(&cal)
        .arg("--out")
        .arg(&rep)
        .arg(&csv)
        .status()
        .unwrap();
    assert!(st.success(), "ustar replay failed: {st}");
    let out = td.path().join("eval.json");
    let st = Command::new(&exe)
        .args([
            "evaluate",
            "--model",
            &model_dir,
            "--preset",
            "id_test",
            "--rollout-seed",
            "9",
        ])
        .args(mc)
        .arg("--data")
        .arg(&data)
        .arg("--calibration")
        .arg(&cal)
        .arg("--out")
        .arg(&out)
        .env("PYTHONPATH", root.join("training"))
        .status()
        .expect("run ustar-train evaluate");
    assert!(st.success(), "ustar-train evaluate failed: {st}");
    let read =
        |p: &Path| -> Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let (r, p) = (read(&rep.join("report.json")), read(&out));
    let (mut fails, mut n) = (Vec::new(), 0usize);
    let ru = &r["pooled"]["rollout"]["uncertainty"];
    assert!(ru.is_object(), "replay wrote no rollout.uncertainty");
    // Calibrated values are present (the cut flight reaches the 0.2 to 5 s horizons).
    assert!(
        ru["horizons"]["1"]["calibrated"]["picp95"].is_number(),
        "{ru}"
    );
    walk(
        "pooled",
        ru,
        &p["pooled"]["rollout"]["uncertainty"],
        &mut fails,
        &mut n,
    );
    let (rf, pf) = (
        r["flights"].as_array().unwrap(),
        p["flights"].as_array().unwrap(),
    );
    assert_eq!(rf.len(), pf.len());
    for (a, b) in rf.iter().zip(pf) {
        walk(
            "flight",
            &a["rollout"]["uncertainty"],
            &b["rollout"]["uncertainty"],
            &mut fails,
            &mut n,
        );
    }
    println!("mc_rollout_crosscheck: {n} values agree");
    assert!(n > 30, "too few values compared ({n})");
    assert!(
        fails.is_empty(),
        "{} mismatches:\n{}",
        fails.len(),
        fails.join("\n")
    );
}
