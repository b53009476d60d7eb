//! The verdict of a checkpoint adapted by `ustar-train finetune --airframe` names what its
//! card says it was adapted to (models/e5-px4-sih: `training.airframe` px4_sih_airplane,
//! `training.adapted_from` c172x) and does not flag the PX4 SITL sample as another airframe;
//! the zero-shot e5-default on the same flight still is flagged (trained on c172x).

use std::path::PathBuf;
use std::process::Command;

fn report(model: &str) -> serde_json::Value {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(&root)
        .args(["replay", "--model", model, "--threads", "2", "--no-rollout"])
        .args(["--no-diagnostics", "--json", "--out"])
        .arg(dir.path().join("r"))
        .arg("data/samples/px4_sitl_mission_03_windpatch.csv")
        .output()
        .expect("run ustar replay");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("report.json on stdout")
}

#[test]
fn adapted_checkpoint_verdict_names_its_airframe() {
    let r = report("models/e5-px4-sih");
    let v = &r["verdict"];
    assert_eq!(v["model_airframe"], "px4_sih_airplane");
    assert_eq!(v["model_airframe_assumed"], false);
    assert!(v["flights"][0]["airframe_mismatch"].is_null(), "{v}");
    let headline: Vec<&str> = v["headline"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|l| l.as_str())
        .collect();
    assert!(
        headline
            .iter()
            .any(|l| l.contains("Model adapted to px4_sih_airplane (from c172x")),
        "{headline:?}"
    );
    assert!(
        !headline.iter().any(|l| l.contains("c172x (assumed")),
        "{headline:?}"
    );
}

#[test]
fn zero_shot_checkpoint_is_flagged_on_the_px4_flight() {
    let r = report("models/e5-default");
    let v = &r["verdict"];
    assert_eq!(v["model_airframe"], "c172x");
    let m = v["flights"][0]["airframe_mismatch"]
        .as_str()
        .expect("a mismatch");
    assert!(m.contains("model trained on c172x"), "{m}");
}
