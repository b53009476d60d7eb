//! Cross-check of the conformal intervals: `ustar replay --calibration FILE --adaptive`
//! and `ustar-train evaluate --calibration FILE --adaptive` give the same calibrated and
//! adaptive metrics (and the raw interval score), per flight and pooled, to 1e-6
//! relative. The calibration is made here with the library (on `id_val`), the comparison
//! runs on `$USTAR_CI_PRESET` (default `id_test`).
//!
//! Needs `.venv/bin/ustar-train`, `$USTAR_CI_MODEL` and `$USTAR_CI_DATA` (as
//! tests/replay_crosscheck.rs); without them the test prints why it is skipped.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use serde_json::Value;
use ustar::conformal::{calibrate, LoadedCalibration, LocalScaleParams};
use ustar::model::Model;
use ustar::replay::{read_inputs, replay, InputFlight, Inputs, ReplayOptions, Summary};

const TOL: f64 = 1e-6;

fn split(all: &Inputs, preset: &str) -> Inputs {
    Inputs {
        flights: all
            .flights
            .iter()
            .filter(|f| f.episode.split == preset)
            .cloned()
            .collect::<Vec<InputFlight>>(),
        warnings: Vec::new(),
    }
}

fn check(what: &str, rust: Option<f64>, py: &Value, fails: &mut Vec<String>, n: &mut usize) {
    match (rust, py.as_f64()) {
        (None, None) => {}
        (Some(a), Some(b)) if (a - b).abs() <= TOL * a.abs().max(b.abs()) + 1e-300 => *n += 1,
        (a, _) => fails.push(format!("{what}: rust {a:?} vs python {py}")),
    }
}

fn compare(what: &str, s: &Summary, py: &Value, fails: &mut Vec<String>, n: &mut usize) {
    let u = s.uncertainty.as_ref().expect("uncertainty");
    let pu = &py["uncertainty"];
    check(
        &format!("{what}.interval_score95"),
        u.interval_score95,
        &pu["interval_score95"],
        fails,
        n,
    );
    let c = u.calibrated.as_ref().expect("calibrated");
    let pc = &pu["calibrated"];
    for (k, v) in [
        ("picp90", c.picp90),
        ("picp95", c.picp95),
        ("mpiw90", c.mpiw90),
        ("mpiw95", c.mpiw95),
        ("interval_score95", c.interval_score95),
    ] {
        check(&format!("{what}.calibrated.{k}"), v, &pc[k], fails, n);
    }
    for g in &c.groups {
        let pg = &pc["groups"][g.group];
        for (k, v) in [
            ("picp90", g.picp90),
            ("picp95", g.picp95),
            ("mpiw95", g.mpiw95),
            ("interval_score95", g.interval_score95),
        ] {
            check(
                &format!("{what}.calibrated.{}.{k}", g.group),
                v,
                &pg[k],
                fails,
                n,
            );
        }
    }
    let a = u.adaptive.as_ref().expect("adaptive");
    let pa = &pu["adaptive"];
    for (k, v) in [
        ("picp95", a.picp95),
        ("worst_window_picp95", a.worst_window_picp95),
        ("mpiw95", a.mpiw95),
        ("interval_score95", a.interval_score95),
        ("gamma", Some(a.gamma)),
    ] {
        check(&format!("{what}.adaptive.{k}"), v, &pa[k], fails, n);
    }
}

#[test]
fn calibrated_and_adaptive_replay_match_ustar_train_evaluate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let exe = root.join(".venv/bin/ustar-train");
    if !exe.is_file() {
        println!(
            "SKIP conformal_crosscheck: {} not found (run scripts/setup.sh)",
            exe.display()
        );
        return;
    }
    let (Ok(model_dir), Ok(data_dir)) = (
        std::env::var("USTAR_CI_MODEL"),
        std::env::var("USTAR_CI_DATA"),
    ) else {
        println!("SKIP conformal_crosscheck: USTAR_CI_MODEL and USTAR_CI_DATA are not both set");
        return;
    };
    let preset = std::env::var("USTAR_CI_PRESET").unwrap_or_else(|_| "id_test".into());
    let model = Model::load(Path::new(&model_dir)).unwrap();
    let all = read_inputs(&[PathBuf::from(&data_dir)], model.history() + 1).unwrap();
    let cal_in = split(&all, "id_val");
    assert!(
        !cal_in.flights.is_empty(),
        "no id_val flights in {data_dir}"
    );
    // The plain score and the local-scale one (the default of `ustar calibrate`).
    for local in [None, Some(LocalScaleParams::from_seconds(5.0, model.dt()))] {
        let cal = calibrate(&model, &cal_in, &[0.9, 0.95], local).unwrap();
        let td = tempfile::tempdir().unwrap();
        let cal_path = td.path().join("cal.json");
        cal.write(&cal_path).unwrap();
        let out = td.path().join("eval.json");
        let st = Command::new(&exe)
            .args([
                "evaluate", "--model", &model_dir, "--data", &data_dir, "--preset", &preset,
            ])
            .args([
                "--no-rollout",
                "--adaptive",
                "--gamma",
                "0.05",
                "--calibration",
            ])
            .arg(&cal_path)
            .arg("--out")
            .arg(&out)
            // This checkout's ustar_train, whichever checkout the venv was installed from.
            .env("PYTHONPATH", root.join("training"))
            .status()
            .expect("run ustar-train evaluate");
        assert!(st.success(), "ustar-train evaluate failed: {st}");
        let py: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(
            py["model"]["calibration_sha256"].as_str(),
            Some(
                ustar::conformal::file::sha256_file(&cal_path)
                    .unwrap()
                    .as_str()
            )
        );

        let loaded = LoadedCalibration::read(&cal_path, model.card_sha256()).unwrap();
        let res = replay(
            &model,
            &split(&all, &preset),
            &ReplayOptions {
                rollout: false,
                keep_traces: false,
                calibration: Some(Arc::new(loaded)),
                adaptive: Some(0.05),
                mc: None,
                ensemble: None,
                switch: None,
            },
            &|_| {},
        );
        let (mut fails, mut n) = (Vec::new(), 0usize);
        let eps = py["flights"].as_array().expect("flights");
        assert_eq!(eps.len(), res.flights.len());
        for (f, s) in res.flights.iter().zip(res.flight_summaries()) {
            let pe = eps
                .iter()
                .find(|e| e["episode_id"].as_i64() == Some(f.episode_id))
                .expect("episode in python output");
            compare(&f.name, &s, pe, &mut fails, &mut n);
        }
        compare("pooled", &res.pooled(), &py["pooled"], &mut fails, &mut n);
        println!(
            "conformal_crosscheck: {n} values agree on {} {preset} flights (local scale {local:?})",
            res.flights.len()
        );
        assert!(n > 40, "too few values compared ({n})");
        assert!(
            fails.is_empty(),
            "{} mismatches:\n{}",
            fails.len(),
            fails.join("\n")
        );
    }
}
