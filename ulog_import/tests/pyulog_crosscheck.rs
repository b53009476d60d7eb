//! Cross-checks against pyulog (the reference ULog reader, in the project venv):
//! the raw topic values the importer reads equal pyulog's for the same file, and a
//! folder written by pyulog's `ulog2csv` imports to the same episodes as the `.ulg`.
//! Each test prints SKIP and returns when the venv or pyulog is missing.

mod common;

use std::path::Path;
use std::process::Command;

use ulog_import::meaning::NEEDED_TOPICS;
use ulog_import::source::{read_path, TopicRequest};
use ulog_import::{import_path, ImportOptions};

fn requests() -> Vec<TopicRequest> {
    NEEDED_TOPICS
        .iter()
        .chain(common::GROUND_TRUTH.iter())
        .copied()
        .collect()
}

fn pyulog_dump(py: &Path, log: &Path, reqs: &[TopicRequest]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dump.json");
    let script = common::repo().join("ulog_import/tests/pyulog_dump.py");
    let specs: Vec<String> = reqs
        .iter()
        .map(|r| format!("{}:{}", r.topic, r.fields.join(",")))
        .collect();
    let st = Command::new(py)
        .arg(&script)
        .arg(log)
        .arg(&out)
        .args(&specs)
        .status()
        .unwrap();
    assert!(st.success(), "pyulog dump of {} failed", log.display());
    serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap()
}

#[test]
fn raw_topic_values_equal_pyulog_on_every_log() {
    let Some(py) = common::pyulog_python() else {
        return;
    };
    let reqs = requests();
    let mut logs = common::all_fixtures();
    logs.extend(common::shared_sitl_logs());
    for log in logs {
        let ours = read_path(&log, &reqs).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
        assert_eq!(
            ours.completeness,
            ulog_import::Completeness::Complete,
            "{}",
            log.display()
        );
        let theirs = pyulog_dump(&py, &log, &reqs);
        let topics = theirs["topics"].as_array().unwrap();
        let name = log.file_name().unwrap().to_string_lossy();
        assert_eq!(
            ours.topics.len(),
            topics.len(),
            "{name}: number of topic instances"
        );
        let mut values = 0usize;
        for t in topics {
            let topic = t["topic"].as_str().unwrap();
            let inst = t["instance"].as_u64().unwrap() as u8;
            let td = ours
                .topic(topic, inst)
                .unwrap_or_else(|| panic!("{name}: {topic} {inst} not read"));
            let ts: Vec<u64> = t["timestamp"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect();
            assert_eq!(td.timestamp, ts, "{name}: {topic} {inst} timestamps");
            let fields = t["fields"].as_object().unwrap();
            assert_eq!(
                td.fields.len(),
                fields.len(),
                "{name}: {topic} fields {:?} vs {:?}",
                td.fields,
                fields.keys()
            );
            for (f, vals) in fields {
                let col = td
                    .column(f)
                    .unwrap_or_else(|| panic!("{name}: {topic}.{f} not read"));
                let vals = vals.as_array().unwrap();
                assert_eq!(col.len(), vals.len());
                for (i, (a, b)) in col.iter().zip(vals).enumerate() {
                    match b.as_f64() {
                        Some(b) => assert!(a == b, "{name}: {topic}.{f}[{i}]: {a} vs pyulog {b}"),
                        None => assert!(a.is_nan(), "{name}: {topic}.{f}[{i}]: {a} vs pyulog NaN"),
                    }
                    values += 1;
                }
            }
        }
        println!(
            "{name}: {} topic instances, {values} values equal to pyulog",
            topics.len()
        );
    }
}

fn ulog2csv(py: &Path, log: &Path, dir: &Path, topics: Option<&str>) {
    let bin = py.parent().unwrap();
    let mut c = Command::new(bin.join("ulog2csv"));
    if let Some(t) = topics {
        c.args(["-m", t]);
    }
    let st = c
        .arg("-o")
        .arg(dir)
        .arg(log)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "ulog2csv {}", log.display());
}

/// Writes pyulog's `ulog_params -i` output as `<stem>_params.csv` into `dir`.
fn ulog_params(py: &Path, log: &Path, dir: &Path) {
    let stem = log.file_stem().unwrap().to_string_lossy();
    let st = Command::new(py.parent().unwrap().join("ulog_params"))
        .arg("-i")
        .arg(log)
        .arg(dir.join(format!("{stem}_params.csv")))
        .status()
        .unwrap();
    assert!(st.success());
}

fn assert_same_episodes(a: &ulog_import::Imported, b: &ulog_import::Imported, what: &str) {
    assert_eq!(a.episodes.len(), b.episodes.len(), "{what}");
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        assert_eq!(x.t, y.t, "{what}: t");
        assert_eq!(x.controls, y.controls, "{what}: controls");
        assert_eq!(x.wind, y.wind, "{what}: wind");
        assert_eq!(x.state, y.state, "{what}: state");
    }
    assert_eq!(a.summary.segments, b.summary.segments, "{what}");
    assert_eq!(
        a.summary.control_mapping.unmix, b.summary.control_mapping.unmix,
        "{what}"
    );
    assert_eq!(a.summary.wind.topic, b.summary.wind.topic, "{what}");
}

#[test]
fn ulog2csv_folder_imports_to_the_same_episodes_as_the_ulg() {
    let Some(py) = common::pyulog_python() else {
        return;
    };
    let opts = ImportOptions::default();
    // Old schema, every topic converted (the layout a dataset distributes).
    let log = common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg");
    let dir = tempfile::tempdir().unwrap();
    ulog2csv(&py, &log, dir.path(), None);
    let from_csv = import_path(dir.path(), &opts).unwrap();
    let from_ulg = import_path(&log, &opts).unwrap();
    assert_eq!(from_csv.summary.format, "ulog2csv");
    assert_same_episodes(&from_csv, &from_ulg, "v1.11 folder");

    // New schema: servos need the CA_SV_CS* parameters, from ulog_params output.
    let log = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let topics: Vec<&str> = NEEDED_TOPICS.iter().map(|r| r.topic).collect();
    let dir = tempfile::tempdir().unwrap();
    ulog2csv(&py, &log, dir.path(), Some(&topics.join(",")));
    let e = import_path(dir.path(), &opts).unwrap_err().to_string();
    assert!(
        e.contains("no parameters (CA_SV_CS*)") && e.contains("airframe"),
        "{e}"
    );
    ulog_params(&py, &log, dir.path());
    let from_csv = import_path(dir.path(), &opts).unwrap();
    let from_ulg = import_path(&log, &opts).unwrap();
    assert_same_episodes(&from_csv, &from_ulg, "v1.16 folder");

    // An airframe file stands in for missing parameters.
    std::fs::remove_file(
        dir.path()
            .join("fw_sitl_sih_px4v1.16_mission_03_windpatch_params.csv"),
    )
    .unwrap();
    let af = dir.path().join("sih.toml");
    std::fs::write(
        &af,
        "[[servo]]\nslot = 0\ntype = \"single_channel_aileron\"\n[[servo]]\nslot = 1\ntype = \"elevator\"\n[[servo]]\nslot = 2\ntype = \"rudder\"\n",
    )
    .unwrap();
    let with_af = import_path(
        dir.path(),
        &ImportOptions {
            airframe: Some(ulog_import::AirframeFile::read(&af).unwrap()),
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(with_af.episodes[0].controls, from_ulg.episodes[0].controls);
    assert!(with_af
        .summary
        .control_mapping
        .source
        .contains("airframe file"));
}
