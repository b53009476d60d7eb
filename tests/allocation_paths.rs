//! One control allocation on both paths: the same PX4 flight through `ustar import` (its
//! ULog) and `ustar shadow` (its tlog), with one airframe file whose torques are not PX4's
//! defaults (halved, cross-coupled, a trim), gives the same normalised controls.
//!
//! The shared mission_05 pair was recorded from one SITL flight. The ULog's actuator
//! records are rewritten from the tlog's SERVO_OUTPUT_RAW through the file's PWM ranges
//! (tests/python/ulog_actuators_from_tlog.py; power-of-two ranges keep them exact in
//! float32), so both paths start from the same actuator values.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

const AIRFRAME: &str = r#"name = "SIH airplane with halved, cross-coupled torques (test)"
[params]
CA_AIRFRAME = 1
CA_ROTOR_COUNT = 1
CA_SV_CS_COUNT = 3
CA_SV_CS0_TRQ_R = 0.5
CA_SV_CS0_TRQ_P = 0.1
CA_SV_CS0_TRQ_Y = 0.0
CA_SV_CS1_TRQ_R = 0.0
CA_SV_CS1_TRQ_P = 0.5
CA_SV_CS1_TRQ_Y = -0.05
CA_SV_CS1_TRIM = 0.02
CA_SV_CS2_TRQ_R = 0.05
CA_SV_CS2_TRQ_P = 0.0
CA_SV_CS2_TRQ_Y = 0.5
PWM_MAIN_FUNC1 = 201
PWM_MAIN_FUNC2 = 202
PWM_MAIN_FUNC3 = 203
PWM_MAIN_FUNC4 = 101
PWM_MAIN_MIN1 = 1000
PWM_MAIN_MAX1 = 2024
PWM_MAIN_MIN2 = 1000
PWM_MAIN_MAX2 = 2024
PWM_MAIN_MIN3 = 1000
PWM_MAIN_MAX3 = 2024
PWM_MAIN_MIN4 = 1000
PWM_MAIN_MAX4 = 2024
"#;

fn run(cmd: &mut Command) -> String {
    let o = cmd.output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "{cmd:?} failed: {text}");
    text
}

/// Controls by 50 Hz tick.
fn controls(csv: &Path) -> BTreeMap<i64, [f64; 4]> {
    let rep = ustar_episode::read_episodes(csv, &Default::default()).unwrap();
    let mut m = BTreeMap::new();
    for e in &rep.episodes {
        for (t, c) in e.t.iter().zip(&e.controls) {
            m.insert((t / ustar_episode::DT).round() as i64, *c);
        }
    }
    m
}

#[test]
fn import_and_shadow_unmix_one_flight_alike_with_a_non_default_airframe() {
    let shared = root().join("../shared/data/mavlink");
    let (ulog, tlog) = (
        shared.join("fw_sitl_sih_px4v1.16_mission_05.ulg"),
        shared.join("fw_sitl_sih_px4v1.16_mission_05.tlog"),
    );
    let python = root().join(".venv/bin/python");
    if !(ulog.is_file() && tlog.is_file() && python.is_file()) {
        eprintln!("SKIPPED: needs ../shared/data/mavlink (mission_05 pair) and .venv");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let af = dir.path().join("halved.toml");
    std::fs::write(&af, AIRFRAME).unwrap();
    let rewritten = dir.path().join("mission_05_actuators.ulg");
    run(Command::new(&python)
        .arg(root().join("tests/python/ulog_actuators_from_tlog.py"))
        .args(["--ulog".as_ref(), ulog.as_os_str()])
        .args(["--tlog".as_ref(), tlog.as_os_str()])
        .args(["--airframe".as_ref(), af.as_os_str()])
        .args(["--source", "SERVO_OUTPUT_RAW", "--out"])
        .arg(&rewritten));
    let bin = env!("CARGO_BIN_EXE_ustar");
    let imported = dir.path().join("imported");
    run(Command::new(bin)
        .arg("import")
        .arg(&rewritten)
        .arg("--airframe")
        .arg(&af)
        .arg("--out")
        .arg(&imported));
    let recorded = dir.path().join("shadow.csv");
    let summary = dir.path().join("shadow.json");
    run(Command::new(bin)
        .arg("shadow")
        .arg("--connect")
        .arg(format!("file:{}", tlog.display()))
        .arg("--model")
        .arg(root().join("models/e5-default"))
        .arg("--airframe")
        .arg(&af)
        .arg("--plain")
        .arg("--record")
        .arg(&recorded)
        .arg("--summary")
        .arg(&summary));
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert_eq!(s["controls_source"], "SERVO_OUTPUT_RAW", "{s}");

    let a = controls(&imported.join("mission_05_actuators.0.csv"));
    let b = controls(&recorded);
    let mut common = 0usize;
    let mut worst = 0.0f64;
    let mut moved = [0.0f64; 4];
    for (tick, ca) in &a {
        let Some(cb) = b.get(tick) else { continue };
        common += 1;
        for k in 0..4 {
            worst = worst.max((ca[k] - cb[k]).abs());
            moved[k] = moved[k].max(ca[k].abs());
        }
    }
    assert!(common > 10_000, "only {common} common time stamps");
    assert!(
        worst <= 1e-9,
        "controls differ by {worst:e} on {common} common rows"
    );
    assert!(
        moved.iter().all(|m| *m > 1e-3),
        "every control moves: {moved:?}"
    );

    // The file's torques took effect: the import with the log's own (unit) torques differs.
    let own = dir.path().join("own");
    run(Command::new(bin)
        .arg("import")
        .arg(&rewritten)
        .arg("--out")
        .arg(&own));
    let c = controls(&own.join("mission_05_actuators.0.csv"));
    let differs = a
        .iter()
        .any(|(t, ca)| c.get(t).is_some_and(|cc| (cc[1] - ca[1]).abs() > 1e-3));
    assert!(differs, "the airframe file changed nothing");
}
