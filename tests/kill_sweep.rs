//! Issue 20 "Also": kill -9 sweep. `ustar replay` and `ustar import` are killed at seeded
//! random moments (between renames included: the delays span the whole run, publish
//! included); after every kill the output folder holds the previous set intact or the
//! new one complete, never a mix. Bounded: 24 kills of each command, well under 60 s.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use ustar::model::fixture::{synthetic_episode, write_fixture, FixtureSpec};
use ustar_episode::write_episodes;

const KILLS: usize = 24;

/// SplitMix64: seeded, so a failing delay can be replayed.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// Runs `cmd`, killing it with SIGKILL after `delay` (if still running). True if it ran to the end.
fn run_or_kill(mut cmd: Command, delay: Duration) -> bool {
    let mut child = cmd
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        if let Some(_st) = child.try_wait().unwrap() {
            return true;
        }
        if t0.elapsed() >= delay {
            let _ = child.kill(); // SIGKILL on unix
            let _ = child.wait();
            return false;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

fn timed(cmd: Command) -> Duration {
    let t0 = Instant::now();
    assert!(run_or_kill(cmd, Duration::from_secs(120)));
    t0.elapsed()
}

/// Replay sets: all four present and telling of the same run (flight count), or no folder.
fn check_replay_set(out: &Path) -> Option<usize> {
    if !out.exists() {
        return None;
    }
    let names: Vec<String> = std::fs::read_dir(out)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    let mut sorted = names.clone();
    sorted.sort();
    assert_eq!(
        sorted,
        ["flights.csv", "report.html", "report.json", "report.md"],
        "a mixed or partial set: {names:?}"
    );
    let csv_rows = std::fs::read_to_string(out.join("flights.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let json_flights = json["flights"].as_array().unwrap().len();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(csv_rows, json_flights, "flights.csv and report.json differ");
    assert!(
        md.contains(&format!("on {csv_rows} flight(s)")),
        "report.md is of another run"
    );
    assert!(
        html.trim_end().ends_with("</html>"),
        "report.html incomplete"
    );
    Some(csv_rows)
}

#[test]
fn replay_killed_at_random_moments_leaves_the_previous_or_the_new_set() {
    let td = tempfile::tempdir().unwrap();
    let model = td.path().join("model");
    write_fixture(&model, &FixtureSpec::default()).unwrap();
    let mut files: Vec<PathBuf> = Vec::new();
    for k in 0..3 {
        let p = td.path().join(format!("f{k}.csv"));
        write_episodes(&p, &[synthetic_episode(k, "id_test", 1500, k as u64 + 1)]).unwrap();
        files.push(p);
    }
    let out = td.path().join("out");
    let cmd = |n: usize| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_ustar"));
        c.arg("replay")
            .arg("--model")
            .arg(&model)
            .arg("--out")
            .arg(&out)
            .args(["--threads", "1"])
            .args(&files[..n]);
        c
    };
    let full = timed(cmd(3));
    assert_eq!(check_replay_set(&out), Some(3));
    let mut rng = Rng(0x5eed_0020);
    let (mut kills, mut i) = (0, 0);
    while kills < KILLS && i < 3 * KILLS {
        let before = check_replay_set(&out);
        let n = 1 + (i % 3);
        i += 1;
        let delay = Duration::from_micros(rng.below(full.as_micros() as u64 * 11 / 10));
        let done = run_or_kill(cmd(n), delay);
        let after = check_replay_set(&out);
        if done {
            assert_eq!(after, Some(n));
        } else {
            kills += 1;
            assert!(
                after == before || after == Some(n),
                "{before:?} -> {after:?}"
            );
        }
    }
    assert!(
        kills >= 20,
        "only {kills} runs were killed before they finished"
    );
}

/// Import sets: every stem's summary lists exactly its segment files present.
fn check_import_set(out: &Path) {
    if !out.exists() {
        return;
    }
    let names: Vec<String> = std::fs::read_dir(out)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    let mut listed: Vec<String> = Vec::new();
    for n in names.iter().filter(|n| n.ends_with(".summary.json")) {
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join(n)).unwrap()).unwrap();
        for f in s["files"].as_array().unwrap() {
            let f = f.as_str().unwrap();
            assert!(out.join(f).is_file(), "{n} lists {f}, which is missing");
            ustar_episode::read_episodes(&out.join(f), &Default::default()).unwrap();
            listed.push(f.to_string());
        }
    }
    for n in names.iter().filter(|n| n.ends_with(".csv")) {
        assert!(
            listed.contains(n),
            "{n} is listed by no summary (stale or partial)"
        );
    }
    for n in &names {
        assert!(!n.ends_with(".tmp"), "temporary {n} in the folder");
    }
}

#[test]
fn import_killed_at_random_moments_leaves_the_previous_or_the_new_set() {
    let td = tempfile::tempdir().unwrap();
    let log = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/ulog/fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let out = td.path().join("eps");
    let cmd = |min_segment: &str| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_ustar"));
        c.arg("import").arg(&log).arg("--out").arg(&out).args([
            "--jobs",
            "1",
            "--min-segment",
            min_segment,
        ]);
        c
    };
    let full = timed(cmd("2"));
    check_import_set(&out);
    let mut rng = Rng(0x5eed_0021);
    let (mut kills, mut i) = (0, 0);
    while kills < KILLS && i < 3 * KILLS {
        // Alternating options give different sets (segments, or a refusal with none).
        let ms = if i % 2 == 0 { "100000" } else { "2" };
        i += 1;
        let delay = Duration::from_micros(rng.below(full.as_micros() as u64 * 11 / 10));
        if !run_or_kill(cmd(ms), delay) {
            kills += 1;
        }
        check_import_set(&out);
    }
    assert!(
        kills >= 20,
        "only {kills} runs were killed before they finished"
    );
}
