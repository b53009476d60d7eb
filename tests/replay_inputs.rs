//! Replay inputs that are bad or partial: missing columns, NaNs, time gaps, short or
//! empty inputs give a clear error or a reported skip, never a panic or a silent number;
//! and the CLI end to end (exit codes, the four reports, warnings in each).

use std::path::{Path, PathBuf};
use std::process::Command;

use ustar::model::fixture::{synthetic_episode, write_fixture, FixtureSpec};
use ustar::model::Model;
use ustar::replay::{read_inputs, replay, InputError, ReplayOptions};
use ustar_episode::{write_episodes, Episode};

fn episode(id: i64, n: usize, seed: u64) -> Episode {
    synthetic_episode(id, "id_test", n, seed)
}

fn write_csv(dir: &Path, name: &str, eps: &[Episode]) -> PathBuf {
    let p = dir.join(name);
    write_episodes(&p, eps).unwrap();
    p
}

/// Rewrites a CSV through `f(row index (0 = header), fields)`; None drops the row.
fn edit_csv(p: &Path, f: impl Fn(usize, Vec<String>) -> Option<Vec<String>>) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<String> = line.split(',').map(str::to_string).collect();
        if let Some(r) = f(i, fields) {
            out.push_str(&r.join(","));
            out.push('\n');
        }
    }
    std::fs::write(p, out).unwrap();
}

fn model(td: &Path) -> (PathBuf, Model) {
    let dir = td.join("model");
    write_fixture(&dir, &FixtureSpec::default()).unwrap();
    let m = Model::load(&dir).unwrap();
    (dir, m)
}

#[test]
fn missing_column_is_an_error_naming_file_and_column() {
    let td = tempfile::tempdir().unwrap();
    let p = write_csv(td.path(), "f.csv", &[episode(1, 200, 1)]);
    let col = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "pd")
        .unwrap();
    edit_csv(&p, |_, mut r| {
        r.remove(col);
        Some(r)
    });
    let e = read_inputs(std::slice::from_ref(&p), 51).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, InputError::Episode(_)), "{msg}");
    assert!(msg.contains("f.csv") && msg.contains("\"pd\""), "{msg}");
}

#[test]
fn nan_rows_split_the_flight_and_are_reported() {
    let td = tempfile::tempdir().unwrap();
    let p = write_csv(td.path(), "f.csv", &[episode(3, 300, 2)]);
    let col = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "q")
        .unwrap();
    edit_csv(&p, |i, mut r| {
        if (120..125).contains(&i) {
            r[col] = "nan".into();
        }
        Some(r)
    });
    let inp = read_inputs(&[p], 51).unwrap();
    assert_eq!(inp.flights.len(), 2, "split into two usable segments");
    assert!(
        inp.warnings
            .iter()
            .any(|w| w.message.contains("non-finite") && w.message.contains("`q`")),
        "{:?}",
        inp.warnings
    );
    let (_, m) = model(td.path());
    let res = replay(&m, &inp, &ReplayOptions::default(), &|_| {});
    for s in res.flight_summaries() {
        assert!(s.one_step.model.all.unwrap().is_finite());
    }
    assert_eq!(res.flights.iter().map(|f| f.samples).sum::<usize>(), 295);
}

#[test]
fn time_gap_splits_and_short_segments_are_skipped_with_a_warning() {
    let td = tempfile::tempdir().unwrap();
    let p = write_csv(td.path(), "g.csv", &[episode(4, 300, 3)]);
    // Drop rows 31..40 (data rows 30..39): a 30-sample head (< H + 1, skipped) and a tail.
    edit_csv(
        &p,
        |i, r| if (31..41).contains(&i) { None } else { Some(r) },
    );
    let inp = read_inputs(&[p], 51).unwrap();
    assert_eq!(inp.flights.len(), 1);
    assert_eq!(inp.flights[0].episode.len(), 260);
    let msgs: Vec<&str> = inp.warnings.iter().map(|w| w.message.as_str()).collect();
    assert!(msgs.iter().any(|m| m.contains("time gap")), "{msgs:?}");
    assert!(
        msgs.iter().any(|m| m.contains("only 30 samples")),
        "{msgs:?}"
    );
}

#[test]
fn nothing_usable_is_an_error() {
    let td = tempfile::tempdir().unwrap();
    let p = write_csv(td.path(), "short.csv", &[episode(5, 40, 4)]);
    let e = read_inputs(&[p], 51).unwrap_err();
    assert!(matches!(e, InputError::NoFlights { needed: 51, .. }), "{e}");
    assert!(e.to_string().contains("short.csv"), "{e}");
}

#[test]
fn unknown_types_missing_paths_and_empty_folders_are_errors() {
    let td = tempfile::tempdir().unwrap();
    let txt = td.path().join("notes.txt");
    std::fs::write(&txt, "hello").unwrap();
    assert!(matches!(
        read_inputs(&[txt], 51).unwrap_err(),
        InputError::UnknownType { .. }
    ));
    assert!(matches!(
        read_inputs(&[td.path().join("nope.csv")], 51).unwrap_err(),
        InputError::Unreadable { .. }
    ));
    let empty = td.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    assert!(matches!(
        read_inputs(&[empty], 51).unwrap_err(),
        InputError::EmptyFolder { .. }
    ));
    let garbage = td.path().join("bad.csv");
    std::fs::write(&garbage, "episode_id,t\n1,zzz\n").unwrap();
    assert!(read_inputs(&[garbage], 51).is_err());
}

#[test]
fn cli_writes_four_reports_with_warnings_and_exit_code_zero() {
    let td = tempfile::tempdir().unwrap();
    let (mdir, _) = model(td.path());
    let data = td.path().join("data");
    std::fs::create_dir(&data).unwrap();
    write_csv(&data, "a.csv", &[episode(1, 260, 5), episode(2, 240, 6)]);
    let p = write_csv(&data, "b.csv", &[episode(7, 300, 7)]);
    edit_csv(&p, |i, r| if i == 200 { None } else { Some(r) });
    let out = td.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["replay", "--model"])
        .arg(&mdir)
        .arg("--out")
        .arg(&out)
        .arg(&data)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "exit {:?}\n{}\n{}",
        o.status,
        stdout,
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("All-state") && stdout.contains("a#1"),
        "{stdout}"
    );
    for f in ["flights.csv", "report.json", "report.md", "report.html"] {
        let text = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(text.contains("time gap"), "{f} lacks the gap warning");
    }
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for k in ["name", "variant", "card_sha256"] {
        assert!(j["model"][k].is_string(), "model.{k}");
    }
    let f0 = &j["flights"][0];
    for g in [
        "all",
        "body_velocity",
        "angular_rate",
        "attitude",
        "position",
    ] {
        assert!(f0["one_step"]["model"][g].is_number(), "one_step.model.{g}");
        assert!(
            f0["one_step"]["persistence"][g].is_number(),
            "one_step.persistence.{g}"
        );
        assert!(j["pooled"]["one_step"]["model"][g].is_number());
    }
    assert!(f0["samples"].is_number() && f0["name"].is_string());
    assert!(f0["rollout"]["position_rmse"].is_number());
    for h in ["0.2", "1", "3"] {
        assert!(f0["rollout"]["horizons"][h].is_number(), "horizon {h}");
    }
    assert!(
        f0["rollout"]["horizons"]["20"].is_null(),
        "a 5 s flight has no 20 s horizon"
    );
    for k in ["picp90", "picp95", "mpiw95", "nll"] {
        assert!(f0["uncertainty"][k].is_number(), "uncertainty.{k}");
    }
    for k in ["mean_diff", "ci95_low", "ci95_high"] {
        assert!(j["paired"][k].is_number(), "paired.{k}");
    }
    assert_eq!(j["paired"]["n"], 4);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.matches("<svg").count() >= 3 + 4 * 12,
        "bar, horizon, coverage charts and 12 panels per flight"
    );
    assert!(!html.contains("<script"), "no scripts in the HTML");
    let csv = std::fs::read_to_string(out.join("flights.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 4, "header and four flights");
    assert!(
        csv.lines()
            .filter(|l| l.contains("time gap"))
            .all(|l| l.starts_with("b#7")),
        "the gap belongs to b.csv's flight"
    );
    // No temporary files left behind.
    let left: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .filter(|n| n.to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn cli_no_rollout_leaves_rollout_null() {
    let td = tempfile::tempdir().unwrap();
    let (mdir, _) = model(td.path());
    let p = write_csv(td.path(), "a.csv", &[episode(1, 200, 5)]);
    let out = td.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["replay", "--no-rollout", "--model"])
        .arg(&mdir)
        .arg("--out")
        .arg(&out)
        .arg(&p)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(j["flights"][0]["rollout"].is_null());
    assert_eq!(j["rollout"], false);
}

#[test]
fn cli_bad_flags_exit_2_with_a_clear_message() {
    let td = tempfile::tempdir().unwrap();
    let (mdir, _) = model(td.path());
    let p = write_csv(td.path(), "a.csv", &[episode(1, 200, 5)]);
    let run = |args: Vec<PathBuf>| {
        let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
            .arg("replay")
            .args(args)
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    let (code, err) = run(vec![
        "--model".into(),
        td.path().join("missing"),
        "--out".into(),
        td.path().join("o"),
        p.clone(),
    ]);
    assert_eq!(code, Some(2));
    assert!(err.contains("--model") && err.contains("missing"), "{err}");
    let (code, err) = run(vec![
        "--model".into(),
        mdir.clone(),
        "--out".into(),
        td.path().join("o"),
        td.path().join("none.csv"),
    ]);
    assert_eq!(code, Some(2));
    assert!(err.contains("none.csv"), "{err}");
    // A corrupt checkpoint is reported with the file.
    std::fs::write(mdir.join("model.safetensors"), b"xx").unwrap();
    let (code, err) = run(vec![
        "--model".into(),
        mdir.clone(),
        "--out".into(),
        td.path().join("o"),
        p.clone(),
    ]);
    assert_eq!(code, Some(2));
    assert!(err.contains("model.safetensors"), "{err}");
    // --out pointing at a file.
    let (code, err) = run(vec!["--model".into(), mdir, "--out".into(), p.clone(), p]);
    assert_eq!(code, Some(2));
    assert!(err.contains("--out"), "{err}");
}

#[test]
fn a_bad_file_among_several_is_skipped_with_a_warning() {
    let td = tempfile::tempdir().unwrap();
    let good = write_csv(td.path(), "good.csv", &[episode(1, 200, 1)]);
    let bad = write_csv(td.path(), "bad.csv", &[episode(2, 200, 2)]);
    edit_csv(&bad, |i, mut r| {
        if i == 0 {
            r.retain(|c| c != "psi");
        }
        Some(r)
    });
    let inp = read_inputs(&[good, bad.clone()], 51).unwrap();
    assert_eq!(inp.flights.len(), 1);
    let w = inp
        .warnings
        .iter()
        .find(|w| w.source == bad)
        .expect("a warning for bad.csv");
    assert!(
        w.message.contains("file skipped") && w.message.contains("psi"),
        "{}",
        w.message
    );
    // Alone, the same file is an error.
    assert!(read_inputs(&[bad], 51).is_err());
}
