//! Golden tests of `ustar replay`'s console summary and report.md on the bundled samples
//! (per-group and rollout verdicts against Persistence), and the headline on a flight where
//! the model loses on body velocity. Regenerate the golden files with
//! `scripts/regen-golden.sh` (USTAR_REGEN_GOLDEN=1).

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn replay(out: &Path, inputs: &[&str]) -> (String, std::process::ExitStatus) {
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(root())
        .args([
            "replay",
            "--model",
            "models/e5-default",
            "--threads",
            "2",
            "--out",
        ])
        .arg(out)
        .args(inputs)
        .output()
        .expect("run ustar replay");
    (String::from_utf8_lossy(&o.stdout).into_owned(), o.status)
}

/// Masks what depends on the run: the wall time and the output folder.
fn mask(text: &str, out: &Path) -> String {
    let out_s = out.display().to_string();
    text.lines()
        .map(|l| {
            if l.starts_with("Replayed in ") {
                "Replayed in <secs> s. Reports:".to_string()
            } else {
                l.replace(&out_s, "<out>")
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

fn golden(name: &str, actual: &str) {
    let path = root().join("tests/golden").join(name);
    if std::env::var_os("USTAR_REGEN_GOLDEN").is_some() {
        std::fs::write(&path, actual).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/regen-golden.sh)", path.display()));
    if expected != actual {
        let first = expected
            .lines()
            .zip(actual.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(expected.lines().count().min(actual.lines().count()));
        panic!(
            "{name} differs from the golden file at line {}:\n  golden: {:?}\n  actual: {:?}\n(run scripts/regen-golden.sh if the change is intended)",
            first + 1,
            expected.lines().nth(first),
            actual.lines().nth(first)
        );
    }
}

#[test]
fn golden_console_and_markdown_on_samples() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let (stdout, status) = replay(&out, &["data/samples"]);
    assert!(status.success(), "{stdout}");
    // The ranked findings come first, then the verdict per group, one-step and rollout.
    assert!(stdout.starts_with("Findings (ranked"), "{stdout}");
    let verdict_at = stdout.find("Verdict against Persistence").expect("verdict");
    assert!(stdout[..verdict_at].lines().count() <= 4, "{stdout}");
    assert!(stdout.contains("whole-flight rollout:"), "{stdout}");
    golden("replay_samples_console.txt", &mask(&stdout, &out));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    golden("replay_samples_report.md", &mask(&md, &out));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["schema_version"], 4);
    for k in ["envelope", "regimes", "gate", "noise_floor"] {
        assert!(json["pooled"].get(k).is_some(), "pooled.{k}");
        assert!(json["flights"][0].get(k).is_some(), "flights[0].{k}");
    }
    assert!(json["findings"].as_array().is_some_and(|f| !f.is_empty()));
    assert_eq!(json["verdict"]["flights"].as_array().unwrap().len(), 6);
}

#[test]
fn headline_says_the_model_loses_on_body_velocity() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let (stdout, status) = replay(&out, &["data/samples/px4_sitl_mission_03_windpatch.csv"]);
    assert!(status.success(), "{stdout}");
    let head: Vec<&str> = stdout.lines().take(12).collect();
    let head = head.join("\n");
    assert!(
        head.contains("one-step:             body velocity 0/1"),
        "{head}"
    );
    assert!(head.contains("worse on body velocity ("), "{head}");
    assert!(
        head.contains("whole-flight rollout worse than Persistence"),
        "{head}"
    );
    assert!(head.contains("intervals not trustworthy"), "{head}");
    assert!(head.contains("another vehicle type"), "{head}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let g = &json["verdict"]["flights"][0]["groups"][0];
    assert_eq!(g["group"], "body_velocity");
    assert_eq!(g["one_step"]["winner"], "persistence");
    assert_eq!(
        json["verdict"]["flights"][0]["intervals_trustworthy"],
        false
    );
}

#[test]
fn a_named_input_that_gives_no_flight_exits_4() {
    let dir = tempfile::tempdir().unwrap();
    let short = dir.path().join("short.csv");
    let text = std::fs::read_to_string(root().join("data/samples/sim_id_test_48.csv")).unwrap();
    let head: Vec<&str> = text.lines().take(11).collect();
    std::fs::write(&short, head.join("\n") + "\n").unwrap();
    let out = dir.path().join("r");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(root())
        .args([
            "replay",
            "--model",
            "models/e5-default",
            "--no-rollout",
            "--out",
        ])
        .arg(&out)
        .arg("data/samples/sim_id_test_48.csv")
        .arg(&short)
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(4),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("1 input(s) skipped"), "{err}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("skipped input:"), "{stdout}");
    assert!(out.join("report.json").is_file());
}

#[test]
fn a_truncated_log_error_leads_with_the_truncation() {
    let dir = tempfile::tempdir().unwrap();
    let full =
        std::fs::read(root().join("tests/data/ulog/fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg"))
            .unwrap();
    let cut = dir.path().join("cut.ulg");
    std::fs::write(&cut, &full[..300_000]).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(root())
        .args([
            "replay",
            "--model",
            "models/e5-default",
            "--no-rollout",
            "--out",
        ])
        .arg(dir.path().join("r"))
        .arg(&cut)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    let line = err
        .lines()
        .find(|l| l.starts_with("ustar: error:"))
        .unwrap_or("");
    let lead = format!(
        "ustar: error: reading the flights: {}: truncated log: at byte",
        cut.display()
    );
    assert!(line.starts_with(&lead), "{err}");
}

#[test]
fn json_prints_report_json_on_stdout() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(root())
        .args([
            "replay",
            "--model",
            "models/e5-default",
            "--no-rollout",
            "--json",
            "--out",
        ])
        .arg(&out)
        .arg("data/samples/sim_id_test_48.csv")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["schema"], "ustar-replay-report");
    assert!(j["verdict"]["headline"].as_array().unwrap().len() >= 3);
    // the text summary went to stderr
    assert!(String::from_utf8_lossy(&o.stderr).contains("Verdict against Persistence"));
}
