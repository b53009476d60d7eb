//! `ustar shadow` says what happened: non-zero exit with the reason first when it scored
//! nothing, and `--write-airframe` from a capture with PARAM_VALUE messages makes a file that
//! lets a capture without them score.

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn shadow(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(root())
        .args(["shadow", "--model", "models/e5-default", "--plain"])
        .args(args)
        .output()
        .expect("run ustar shadow")
}

/// The shared mission_05 capture (or `USTAR_MISSION05_TLOG`), or None with a printed skip.
fn mission05() -> Option<PathBuf> {
    let mission = std::env::var_os("USTAR_MISSION05_TLOG")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            root().join("../shared/data/mavlink/fw_sitl_sih_px4v1.16_mission_05.tlog")
        });
    if !mission.is_file() {
        eprintln!("skipped: {} not here (shared data)", mission.display());
        return None;
    }
    Some(mission)
}

const SIXTY: &str = "file:tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog";

#[test]
fn no_airframe_exits_non_zero_with_the_reason_first() {
    let o = shadow(&["--connect", SIXTY]);
    assert_eq!(o.status.code(), Some(3));
    let out = String::from_utf8_lossy(&o.stdout);
    let first = out.lines().next().unwrap_or("");
    assert!(
        first.starts_with("ustar shadow: scored nothing: no controls mapping"),
        "{first}"
    );
    assert!(first.contains("PWM_MAIN_FUNCn"), "{first}");
    assert!(first.contains("--airframe px4_sih_airplane"), "{first}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("scored nothing: no controls mapping"), "{err}");
}

#[test]
fn a_ulog_or_junk_given_to_file_is_not_a_tlog() {
    let dir = tempfile::tempdir().unwrap();
    let ulg = dir.path().join("x.ulg");
    std::fs::write(
        &ulg,
        b"ULog\x01\x12\x35\x01\x00\x00\x00\x00\x00\x00\x00\x00",
    )
    .unwrap();
    let junk = dir.path().join("junk.tlog");
    std::fs::write(&junk, b"hello, this is not mavlink at all").unwrap();
    for (p, what) in [(&ulg, "is a PX4 ULog"), (&junk, "is not a tlog")] {
        let o = shadow(&["--connect", &format!("file:{}", p.display())]);
        assert_eq!(o.status.code(), Some(3));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.lines().next().unwrap_or("").contains(what), "{err}");
    }
}

#[test]
fn write_airframe_then_airframe_records_rows() {
    let Some(mission) = mission05() else { return };
    let dir = tempfile::tempdir().unwrap();
    let af = dir.path().join("af.toml");
    let o = shadow(&[
        "--connect",
        &format!("file:{}", mission.display()),
        "--duration",
        "5",
        "--write-airframe",
        af.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&af)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stderr)));
    assert!(
        text.contains("[params]") && text.contains("PWM_MAIN_FUNC1 = 201"),
        "{text}"
    );
    assert!(text.contains("CA_SV_CS_COUNT = 3"), "{text}");
    let rec = dir.path().join("rec.csv");
    let o = shadow(&[
        "--connect",
        SIXTY,
        "--airframe",
        af.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(s["scored_steps"].as_u64().unwrap() > 0);
    assert!(s["recorded_rows"].as_u64().unwrap() > 0);
    assert!(s["failure"].is_null());
}

#[test]
fn a_live_link_with_no_frames_ends_after_the_silence_and_says_so() {
    // a port nobody sends to: bind one, note it, free it
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("udpin:127.0.0.1:{port}");
    let o = shadow(&["--connect", &addr, "--exit-after-silence", "1"]);
    assert_eq!(o.status.code(), Some(3));
    let err = String::from_utf8_lossy(&o.stderr);
    let first = err.lines().next().unwrap_or("");
    assert!(
        first.contains("scored nothing: no MAVLink frames arrived"),
        "{err}"
    );
    let out = String::from_utf8_lossy(&o.stdout);
    // the live status says what it waits for, and the reason comes before the summary block
    assert!(out.contains("waiting: no MAVLink frames yet"), "{out}");
    let reason = out
        .find("scored nothing: no MAVLink frames")
        .expect("reason");
    let summary = out.find("== ustar shadow summary").expect("summary");
    assert!(reason < summary, "{out}");
}

#[test]
fn a_vehicle_that_stays_disarmed_is_named_as_the_reason() {
    let Some(mission) = mission05() else { return };
    // the capture's first 10 s are on the ground before arming
    let o = shadow(&[
        "--connect",
        &format!("file:{}", mission.display()),
        "--airframe",
        "px4_sih_airplane",
        "--duration",
        "10",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(3));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.lines()
            .next()
            .unwrap_or("")
            .contains("scored nothing: the vehicle stayed disarmed"),
        "{err}"
    );
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["scored_steps"].as_u64(), Some(0));
    assert!(s["assembly"]["missing_disarmed"].as_u64().unwrap() > 0);
    assert!(s["failure"]
        .as_str()
        .unwrap_or("")
        .starts_with("the vehicle stayed disarmed"));
}
