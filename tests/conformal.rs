//! Conformal intervals end to end (issue 12): `ustar calibrate` writes a calibration file,
//! `ustar replay --calibration` applies it and refuses one made for another card, an
//! over-wide calibration shows in the interval score, checkpoints without a log-variance
//! head get calibrated intervals, and `--adaptive` reports long-run and worst-window
//! coverage. Uses the bundled checkpoints and sample flights (a few seconds).

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn sample(name: &str) -> PathBuf {
    root().join("data/samples").join(name)
}

fn ustar(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("run ustar")
}

fn calibrate(model: &str, out: &Path, flights: &[PathBuf]) {
    calibrate_with(model, out, &[], flights);
}

fn calibrate_with(
    model: &str,
    out: &Path,
    extra: &[&str],
    flights: &[PathBuf],
) -> std::process::Output {
    let mut a: Vec<&std::ffi::OsStr> = vec![
        "calibrate".as_ref(),
        "--model".as_ref(),
        model.as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    a.extend(extra.iter().map(std::ffi::OsStr::new));
    a.extend(flights.iter().map(|p| p.as_os_str()));
    let o = ustar(&a);
    assert!(
        o.status.success(),
        "calibrate failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn replay_json(model: &str, out: &Path, extra: &[&str], flights: &[PathBuf]) -> Value {
    let mut a: Vec<&std::ffi::OsStr> = vec![
        "replay".as_ref(),
        "--model".as_ref(),
        model.as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--json".as_ref(),
    ];
    // The rollout only where the Monte Carlo band is asked for (it is the slow part).
    if !extra.contains(&"--rollout-samples") {
        a.push("--no-rollout".as_ref());
    }
    a.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
    a.extend(flights.iter().map(|p| p.as_os_str()));
    let o = ustar(&a);
    assert!(
        o.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("report.json on stdout")
}

#[test]
fn calibration_is_applied_refused_for_another_card_and_over_width_shows() {
    let td = tempfile::tempdir().unwrap();
    let cal = td.path().join("e5.json");
    let cal_flights = [sample("sim_id_test_48.csv")];
    let test_flights = [sample("sim_id_test_49.csv")];
    calibrate("models/e5-default", &cal, &cal_flights);
    let c: Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(c["format"], "ustar-calibration");
    assert_eq!(c["version"], 2);
    assert_eq!(c["score"], "normalised");
    // The default local scale: 5 s at the model's 50 Hz.
    assert_eq!(c["local_scale"]["half_life_windows"], 250.0);
    assert_eq!(c["levels"][1]["level"], 0.95);

    // Applied: calibrated values beside the raw ones; the file's hash in `model`.
    let r = replay_json(
        "models/e5-default",
        &td.path().join("r1"),
        &["--calibration", cal.to_str().unwrap()],
        &test_flights,
    );
    assert_eq!(r["schema_version"], 4);
    let sha = ustar::conformal::file::sha256_file(&cal).unwrap();
    assert_eq!(r["model"]["calibration_sha256"], Value::String(sha));
    let u = &r["pooled"]["uncertainty"];
    let good = u["calibrated"]["interval_score95"].as_f64().unwrap();
    assert!(u["interval_score95"].as_f64().unwrap() > 0.0);
    for g in ["body_velocity", "angular_rate", "attitude", "position"] {
        assert!(u["calibrated"]["groups"][g]["picp95"].as_f64().is_some());
    }
    assert!(r["flights"][0]["uncertainty"]["calibrated"]["picp90"]
        .as_f64()
        .is_some());

    // A deliberately over-wide calibration (every factor x 20): coverage near 1, but the
    // interval score says it is worse, and MPIW shows why.
    let mut wide = c.clone();
    for l in wide["levels"].as_array_mut().unwrap() {
        for f in l["factors"].as_array_mut().unwrap() {
            *f = Value::from(f.as_f64().unwrap() * 20.0);
        }
    }
    let wide_path = td.path().join("wide.json");
    std::fs::write(&wide_path, serde_json::to_string(&wide).unwrap()).unwrap();
    let rw = replay_json(
        "models/e5-default",
        &td.path().join("r2"),
        &["--calibration", wide_path.to_str().unwrap()],
        &test_flights,
    );
    let uw = &rw["pooled"]["uncertainty"]["calibrated"];
    assert!(uw["picp95"].as_f64().unwrap() > 0.99);
    let bad = uw["interval_score95"].as_f64().unwrap();
    assert!(
        bad > 3.0 * good,
        "over-wide interval score {bad} vs calibrated {good}"
    );
    assert!(uw["mpiw95"].as_f64().unwrap() > 10.0 * u["calibrated"]["mpiw95"].as_f64().unwrap());

    // A calibration made for another card is refused, naming the file and both hashes.
    let e2cal = td.path().join("e2.json");
    calibrate("models/e2-gru", &e2cal, &cal_flights);
    let e2: Value = serde_json::from_str(&std::fs::read_to_string(&e2cal).unwrap()).unwrap();
    assert_eq!(e2["score"], "absolute");
    let o = ustar(&[
        "replay".as_ref(),
        "--model".as_ref(),
        "models/e5-default".as_ref(),
        "--out".as_ref(),
        td.path().join("r3").as_os_str(),
        "--calibration".as_ref(),
        e2cal.as_os_str(),
        test_flights[0].as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("made for model.json sha256") && err.contains("e2.json"),
        "{err}"
    );
    assert!(!td.path().join("r3/report.json").exists());

    // A checkpoint without a log-variance head gets calibrated (absolute) intervals.
    let r2 = replay_json(
        "models/e2-gru",
        &td.path().join("r4"),
        &["--calibration", e2cal.to_str().unwrap(), "--adaptive"],
        &test_flights,
    );
    let u2 = &r2["pooled"]["uncertainty"];
    assert!(u2["picp95"].is_null());
    assert!(u2["calibrated"]["picp95"].as_f64().unwrap() > 0.5);
    assert!(u2["calibrated"]["mpiw95"].as_f64().unwrap() > 0.0);
    assert!(u2["adaptive"]["picp95"].as_f64().is_some());
}

#[test]
fn a_damaged_calibration_file_is_refused() {
    let td = tempfile::tempdir().unwrap();
    let cal = td.path().join("c.json");
    calibrate("models/e5-default", &cal, &[sample("sim_id_test_48.csv")]);
    let model = ustar::model::Model::load(&root().join("models/e5-default")).unwrap();
    let sha = model.card_sha256().to_string();
    assert!(ustar::conformal::Calibration::read(&cal, &sha).is_ok());
    let c: Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    for (what, edit) in [
        ("format", ("format", Value::from("other"))),
        ("version", ("version", Value::from(3))),
        ("version 1 has no local_scale", ("version", Value::from(1))),
        (
            "half_life_windows",
            (
                "local_scale",
                serde_json::json!({"half_life_windows": 0.0, "prior_windows": 1.0}),
            ),
        ),
    ] {
        let mut d = c.clone();
        d[edit.0] = edit.1;
        std::fs::write(&cal, serde_json::to_string(&d).unwrap()).unwrap();
        let e = ustar::conformal::Calibration::read(&cal, &sha).unwrap_err();
        assert!(e.to_string().contains(what), "{e}");
    }
    let mut d = c.clone();
    d["levels"][0]["factors"][3] = Value::from(-1.0);
    std::fs::write(&cal, serde_json::to_string(&d).unwrap()).unwrap();
    let e = ustar::conformal::Calibration::read(&cal, &sha).unwrap_err();
    assert!(e.to_string().contains("finite positive"), "{e}");
    std::fs::write(&cal, "{").unwrap();
    let e = ustar::conformal::Calibration::read(&cal, &sha).unwrap_err();
    assert!(
        e.to_string().contains("not a ustar calibration file"),
        "{e}"
    );
}

#[test]
fn adaptive_reports_long_run_and_worst_window_coverage() {
    let td = tempfile::tempdir().unwrap();
    let r = replay_json(
        "models/e5-default",
        &td.path().join("r"),
        &["--adaptive", "--gamma", "0.05"],
        &[sample("sim_ood_param_68.csv")],
    );
    let a = &r["flights"][0]["uncertainty"]["adaptive"];
    let p = a["picp95"].as_f64().unwrap();
    let worst = a["worst_window_picp95"].as_f64().unwrap();
    assert_eq!(a["gamma"], 0.05);
    assert_eq!(a["window_s"], 10.0);
    assert!(worst <= p);
    assert!(a["mpiw95"].as_f64().unwrap() > 0.0);
    // The long-run bound: |coverage - 95 %| <= (range of ln q + gamma) / (gamma T); with
    // T ~ 1950 windows and a drift of a few units of ln q this is a few percent at most.
    assert!((p - 0.95).abs() < 0.03, "adaptive coverage {p}");
}

#[test]
fn shadow_calibrated_and_adaptive_intervals_raise_a_shift_alert() {
    // The bundled 60 s SITL capture is another airframe than the C172 model: its raw
    // intervals miss nearly always, which the shift monitor must report, while the
    // adaptive intervals widen to cover.
    let td = tempfile::tempdir().unwrap();
    // With the plain score (`--local-half-life 0`) the fixed interval misses; with the
    // default local scale it follows the flight's own residuals and covers.
    let intervals = |cal: &Path| -> Value {
        let o = ustar(&[
            "shadow".as_ref(),
            "--connect".as_ref(),
            "file:tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog".as_ref(),
            "--model".as_ref(),
            "models/e5-default".as_ref(),
            "--airframe".as_ref(),
            "px4_sih_airplane".as_ref(),
            "--calibration".as_ref(),
            cal.as_os_str(),
            "--adaptive".as_ref(),
            "--json".as_ref(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout);
        let j: Value = serde_json::from_str(&text[text.find('{').unwrap()..]).unwrap();
        j["intervals"].clone()
    };
    let cal = td.path().join("e5.json");
    calibrate_with(
        "models/e5-default",
        &cal,
        &["--local-half-life", "0"],
        &[sample("sim_id_test_48.csv")],
    );
    let iv = intervals(&cal);
    assert_eq!(iv["calibrated"], true);
    let fixed = iv["fixed_picp95"].as_f64().unwrap();
    let ada = iv["adaptive_picp95"].as_f64().unwrap();
    assert!(fixed < 0.5 && ada > 0.85, "fixed {fixed}, adaptive {ada}");
    assert!(iv["shift_alert_count"].as_u64().unwrap() >= 1);
    assert!(iv["shift_alerts"][0]["miss_rate"].as_f64().unwrap() > 0.15);
    let local = td.path().join("e5-local.json");
    calibrate("models/e5-default", &local, &[sample("sim_id_test_48.csv")]);
    let iv = intervals(&local);
    let fixed = iv["fixed_picp95"].as_f64().unwrap();
    assert!(fixed > 0.85, "local-scale fixed {fixed}");
    // Another card's calibration is refused here too.
    let e2 = td.path().join("e2.json");
    calibrate("models/e2-gru", &e2, &[sample("sim_id_test_48.csv")]);
    let o = ustar(&[
        "shadow".as_ref(),
        "--connect".as_ref(),
        "file:tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog".as_ref(),
        "--model".as_ref(),
        "models/e5-default".as_ref(),
        "--calibration".as_ref(),
        e2.as_os_str(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("made for model.json sha256"));
}

#[test]
fn rollout_band_is_calibrated_over_trajectories_and_applied_in_replay() {
    let td = tempfile::tempdir().unwrap();
    let cal = td.path().join("e5-mc.json");
    let o = calibrate_with(
        "models/e5-default",
        &cal,
        &["--rollout-samples", "4", "--seed", "3"],
        &[sample("sim_id_test_48.csv")],
    );
    // It says what the band was calibrated on, and that one flight is too few.
    assert!(String::from_utf8_lossy(&o.stdout).contains("rollout band: 1 flight(s)"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("warning") && err.contains("fewer than 20"),
        "{err}"
    );
    let c: Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    let t = &c["trajectory"];
    assert_eq!(t["start_every_s"], 5.0);
    assert_eq!(t["local_scale"], c["local_scale"]);
    // A 40 s flight: starts at 1, 6, ..., 36 s; the first is only the second's past
    // (previous_scale), so seven are scored at 0.2 s and three reach 20 s.
    assert_eq!(t["previous_scale"], true);
    assert_eq!(t["flights"][0], 7);
    assert_eq!(t["flights"][5], 3);
    let r = replay_json(
        "models/e5-default",
        &td.path().join("r"),
        &[
            "--calibration",
            cal.to_str().unwrap(),
            "--rollout-samples",
            "4",
        ],
        &[sample("sim_id_test_49.csv")],
    );
    let h = &r["pooled"]["rollout"]["uncertainty"]["horizons"];
    for k in ["0.2", "1", "5", "20"] {
        let p = h[k]["calibrated"]["picp95"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&p), "{k}: {p}");
        assert!(h[k]["calibrated"]["mpiw95"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(h["0.2"]["flights"], 7);
}
