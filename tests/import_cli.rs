//! `ustar import` end to end: many logs at once, outputs per segment and per input,
//! refusals reported, flags validated before anything runs.

use std::path::PathBuf;
use std::process::Command;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/ulog")
        .join(name)
}

#[test]
fn import_writes_one_csv_per_segment_and_a_summary_per_input() {
    let out = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .arg("import")
        .arg(fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg"))
        .arg(fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg"))
        .arg(fixture("mc_real_v1.15_fmuv6c_actuator_motors.ulg"))
        .arg("--out")
        .arg(out.path())
        .args(["--wind-source", "ekf", "--jobs", "2"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "one input is refused: {stdout}");
    assert!(stdout.contains("2 imported, 1 refused"), "{stdout}");
    assert!(stdout.contains("not a fixed-wing flight log"), "{stdout}");
    for stem in [
        "fw_real_v1.11_f16rc_manual_actctl0",
        "fw_sitl_sih_px4v1.16_mission_03_windpatch",
    ] {
        let csv = out.path().join(format!("{stem}.0.csv"));
        let rep = ustar_episode::read_episodes(&csv, &Default::default()).unwrap();
        assert_eq!(rep.episodes.len(), 1);
        assert_eq!(rep.episodes[0].split, "real");
        let s: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out.path().join(format!("{stem}.summary.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(s["completeness"]["status"], "complete");
        assert_eq!(s["segments"].as_array().unwrap().len(), 1);
        assert!(
            s["wind"]["reason"]
                .as_str()
                .unwrap()
                .contains("ekf requested"),
            "{}",
            s["wind"]
        );
    }
    let refused: serde_json::Value = serde_json::from_slice(
        &std::fs::read(
            out.path()
                .join("mc_real_v1.15_fmuv6c_actuator_motors.summary.json"),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(refused["status"], "refused");
    // No temporary files are left behind.
    assert!(std::fs::read_dir(out.path()).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".tmp")));
}

#[test]
fn bad_flags_are_rejected_before_any_log_is_read() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("never");
    let log = fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg");
    for (args, msg) in [
        (vec!["--gap", "-1"], "--gap must be a positive"),
        (vec!["--wind-source", "breeze"], "unknown wind source"),
        (
            vec!["--airframe", "/nonexistent/af.toml"],
            "/nonexistent/af.toml",
        ),
        (vec!["--min-segment", "nan"], "--min-segment"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
            .arg("import")
            .arg(&log)
            .arg("--out")
            .arg(&dir)
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(msg), "{args:?}: {err}");
        assert!(!dir.exists(), "{args:?} created the output folder");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["import", "/nonexistent.ulg", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.ulg: no such file"));
}
