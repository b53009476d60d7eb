//! Issue 20 (Hardening): one regression test per defect, named after it. The pieces
//! tested in their own crates are named in the final report: episode/src/format.rs,
//! atomic.rs, paths.rs, rate.rs; ulog_import/tests/robustness.rs; src/report/escape.rs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ustar::model::fixture::{synthetic_episode, write_fixture, FixtureSpec};
use ustar::model::{Model, ModelError};
use ustar_episode::write_episodes;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ustar"))
}

fn model_dir(td: &Path) -> PathBuf {
    let dir = td.join("model");
    write_fixture(&dir, &FixtureSpec::default()).unwrap();
    dir
}

fn edit_card(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("model.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

fn flight(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    write_episodes(&p, &[synthetic_episode(1, "id_test", 200, 3)]).unwrap();
    p
}

fn replay(model: &Path, out: &Path, inputs: &[&Path]) -> Output {
    bin()
        .arg("replay")
        .arg("--model")
        .arg(model)
        .arg("--out")
        .arg(out)
        .arg("--threads")
        .arg("1")
        .args(inputs)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Item 1.
#[test]
fn card_history_u64_max_is_refused_not_a_panic() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    for h in [u64::MAX, 10_000_000, 10_001] {
        edit_card(&dir, |v| v["architecture"]["history"] = h.into());
        let e = Model::load(&dir).unwrap_err();
        assert!(
            matches!(&e, ModelError::Card { field, .. } if field == "architecture.history"),
            "{e}"
        );
        assert!(e.to_string().contains("at most 10000"), "{e}");
    }
    edit_card(&dir, |v| {
        v["architecture"]["history"] = 50.into();
        v["architecture"]["hidden_size"] = u64::MAX.into();
    });
    let e = Model::load(&dir).unwrap_err();
    assert!(e.to_string().contains("hidden_size"), "{e}");
    // And through the binary: an error, not a panic or an abort.
    edit_card(&dir, |v| {
        v["architecture"]["hidden_size"] = 16.into();
        v["architecture"]["history"] = u64::MAX.into();
    });
    let f = flight(td.path(), "f.csv");
    let o = replay(&dir, &td.path().join("out"), &[&f]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("architecture.history"),
        "{}",
        stderr(&o)
    );
}

/// Item 2.
#[test]
fn card_dt_that_differs_from_the_data_is_refused_naming_both() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    let f = flight(td.path(), "f.csv");
    for dt in [0.01, 1e-300] {
        edit_card(&dir, |v| v["architecture"]["dt"] = dt.into());
        let o = replay(&dir, &td.path().join("out"), &[&f]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{e}");
        assert!(
            e.contains(&format!("{dt} s")) && e.contains("0.02 s"),
            "{e}"
        );
        assert!(!td.path().join("out").join("report.json").exists());
    }
}

/// Item 3.
#[test]
fn blocked_report_md_keeps_the_previous_set_whole_and_leaves_no_temporaries() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    let out = td.path().join("out");
    let f = flight(td.path(), "f.csv");
    let o = replay(&dir, &out, &[&f]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let before: Vec<Vec<u8>> = ["flights.csv", "report.json", "report.html"]
        .iter()
        .map(|n| std::fs::read(out.join(n)).unwrap())
        .collect();
    std::fs::remove_file(out.join("report.md")).unwrap();
    std::fs::create_dir(out.join("report.md")).unwrap();
    let g = flight(td.path(), "g.csv");
    let o = replay(&dir, &out, &[&f, &g]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("report.md"), "{}", stderr(&o));
    let after: Vec<Vec<u8>> = ["flights.csv", "report.json", "report.html"]
        .iter()
        .map(|n| std::fs::read(out.join(n)).unwrap())
        .collect();
    assert!(before == after, "the previous set changed");
    assert_eq!(
        listing(&out),
        ["flights.csv", "report.html", "report.json", "report.md"]
    );
    // Nothing staged is left beside the folder either (only the lock file).
    for n in listing(td.path()) {
        assert!(!n.contains("ustar-new") && !n.ends_with(".tmp"), "{n}");
    }
    // A folder holding a user's file is refused, not emptied.
    std::fs::remove_dir(out.join("report.md")).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let o = replay(&dir, &out, &[&f]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("notes.txt"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        "mine"
    );
}

/// Item 4.
#[test]
fn second_replay_into_one_out_fails_with_a_clear_message() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    let out = td.path().join("out");
    let f = flight(td.path(), "f.csv");
    let held = ustar_episode::atomic::DirLock::acquire(&out).unwrap();
    let o = replay(&dir, &out, &[&f]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("another ustar run is writing"),
        "{}",
        stderr(&o)
    );
    drop(held);
    let o = replay(&dir, &out, &[&f]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
}

/// Item 5.
#[cfg(unix)]
#[test]
fn planted_temporary_symlinks_in_out_are_not_followed() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    let out = td.path().join("outB");
    std::fs::create_dir(&out).unwrap();
    let victim = td.path().join("victim");
    std::fs::write(&victim, "keep").unwrap();
    for n in [
        ".report.json.tmp",
        ".flights.csv.tmp",
        ".ustar-write-test.tmp",
    ] {
        std::os::unix::fs::symlink(&victim, out.join(n)).unwrap();
    }
    let f = flight(td.path(), "f.csv");
    let o = replay(&dir, &out, &[&f]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    // import: `<stem>.0.csv.tmp` planted
    let iout = td.path().join("imp");
    std::fs::create_dir(&iout).unwrap();
    let stem = "fw_real_v1.11_f16rc_manual_actctl0";
    std::os::unix::fs::symlink(&victim, iout.join(format!("{stem}.0.csv.tmp"))).unwrap();
    let o = bin()
        .arg("import")
        .arg(ulog(&format!("{stem}.ulg")))
        .arg("--out")
        .arg(&iout)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
}

fn ulog(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/ulog")
        .join(name)
}

/// Item 6.
#[test]
fn reimport_with_fewer_segments_leaves_no_stale_segment_file() {
    let td = tempfile::tempdir().unwrap();
    let out = td.path().join("eps");
    std::fs::create_dir(&out).unwrap();
    let stem = "fw_real_v1.11_f16rc_manual_actctl0";
    // What an earlier import with other options left: more segments than this one makes.
    for k in [1, 2, 7] {
        write_episodes(
            &out.join(format!("{stem}.{k}.csv")),
            &[synthetic_episode(k, "real", 60, 1)],
        )
        .unwrap();
    }
    std::fs::write(out.join("other.0.csv"), "someone else's").unwrap();
    let o = bin()
        .arg("import")
        .arg(ulog(&format!("{stem}.ulg")))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join(format!("{stem}.summary.json"))).unwrap())
            .unwrap();
    let mut listed: Vec<String> = s["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    listed.push(format!("{stem}.summary.json"));
    listed.push("import-manifest.json".into()); // the batch manifest of the last import
    listed.push("other.0.csv".into());
    listed.sort();
    assert_eq!(listing(&out), listed);
    assert_eq!(
        std::fs::read_to_string(out.join("other.0.csv")).unwrap(),
        "someone else's"
    );
    // Replaying the folder now scores each flight once.
    let names = listing(&out);
    assert_eq!(
        names
            .iter()
            .filter(|n| n.starts_with(stem) && n.ends_with(".csv"))
            .count(),
        1
    );
}

/// Item 7 (replay of a FIFO, a /dev/zero link; the shadow's `file:` link).
#[cfg(unix)]
#[test]
fn non_regular_inputs_are_refused_up_front_not_read_or_waited_on() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    let fifo = td.path().join("fifo.csv");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let zero = td.path().join("zero.csv");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    for (p, what) in [(&fifo, "a FIFO"), (&zero, "a device")] {
        let o = replay(&dir, &td.path().join("out"), &[p]);
        assert_eq!(o.status.code(), Some(2));
        assert!(stderr(&o).contains(what), "{}", stderr(&o));
    }
    let e = ustar::shadow::link::connect(&format!("file:{}", fifo.display()), false)
        .err()
        .expect("a FIFO is refused");
    assert!(e.to_string().contains("not a regular file"), "{e}");
    let tlog = td.path().join("zero.tlog");
    std::os::unix::fs::symlink("/dev/zero", &tlog).unwrap();
    assert!(ustar::shadow::link::connect(&format!("file:{}", tlog.display()), false).is_err());
    // ulog2csv topic CSV linked to /dev/zero
    let folder = td.path().join("csvs");
    std::fs::create_dir(&folder).unwrap();
    std::os::unix::fs::symlink("/dev/zero", folder.join("log_vehicle_attitude_0.csv")).unwrap();
    let e = match ulog_import::import_path(&folder, &Default::default()) {
        Ok(_) => panic!("a /dev/zero topic CSV is refused"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("not a regular file"), "{e}");
}

/// Item 11 end to end: a hostile file name in flights.csv and report.md.
#[test]
fn hostile_file_names_are_escaped_in_report_md_and_neutralised_in_flights_csv() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    let out = td.path().join("out");
    let f = flight(td.path(), "=HYPERLINK(x)_<b>[a](b).csv");
    let o = replay(&dir, &out, &[&f]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("flights.csv")).unwrap();
    let row = csv.lines().nth(1).unwrap();
    assert!(row.starts_with("'=HYPERLINK"), "{row}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(!md.contains("<b>") && !md.contains("[a](b)"), "{md}");
    assert!(md.contains("\\<b\\>"), "{md}");
}

/// "Also": a symlink loop says so; a folder named model.json is called a folder.
#[cfg(unix)]
#[test]
fn symlink_loop_and_directory_model_json_are_named_as_such() {
    let td = tempfile::tempdir().unwrap();
    let dir = model_dir(td.path());
    let a = td.path().join("a.csv");
    let b = td.path().join("b.csv");
    std::os::unix::fs::symlink(&b, &a).unwrap();
    std::os::unix::fs::symlink(&a, &b).unwrap();
    let o = replay(&dir, &td.path().join("out"), &[&a]);
    assert!(stderr(&o).contains("symbolic link loop"), "{}", stderr(&o));
    let o = bin()
        .arg("import")
        .arg(&a)
        .arg("--out")
        .arg(td.path().join("imp"))
        .output()
        .unwrap();
    assert!(stderr(&o).contains("symbolic link loop"), "{}", stderr(&o));
    std::fs::remove_file(dir.join("model.json")).unwrap();
    std::fs::create_dir(dir.join("model.json")).unwrap();
    let f = flight(td.path(), "f.csv");
    let o = replay(&dir, &td.path().join("out"), &[&f]);
    assert!(
        stderr(&o).contains("model.json is a directory"),
        "{}",
        stderr(&o)
    );
}

/// "Also": beats_persistence is null where the advantage is (a non-finite model RMSE).
#[test]
fn beats_persistence_is_null_where_the_advantage_is_null() {
    let mut os = ustar::metrics::OneStepAcc::default();
    os.model.push(&[f64::NAN; 12]);
    os.persistence.push(&[1.0; 12]);
    let s = ustar::replay::summarize("f", 10, &os, None);
    assert_eq!(s.diff_vs_persistence, None);
    let mut os = ustar::metrics::OneStepAcc::default();
    os.model.push(&[0.5; 12]);
    os.persistence.push(&[1.0; 12]);
    let s = ustar::replay::summarize("f", 10, &os, None);
    assert_eq!(s.diff_vs_persistence, Some(0.5));
}
