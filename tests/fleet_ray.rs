//! `ustar-train fleet` with its own local Ray (2 CPUs, no dashboard): three shards of the
//! bundled samples with two checkpoints, merged, give the same report.json, flights.csv
//! and report.md bytes as one `ustar replay` over the same files, and no Ray process the
//! run started is left behind. Needs `.venv/bin/python` with `ray` (training/requirements.txt);
//! without it the test prints why it is skipped.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Processes of a Ray cluster (GCS, raylet, workers), by pid.
fn ray_processes() -> BTreeSet<u32> {
    let mut out = BTreeSet::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd);
        if [
            "gcs_server",
            "raylet",
            "default_worker.py",
            "ray::",
            "dashboard",
            "log_monitor.py",
        ]
        .iter()
        .any(|k| cmd.contains(k))
        {
            out.insert(pid);
        }
    }
    out
}

#[test]
fn fleet_on_a_local_ray_gives_the_one_run_bytes_and_leaves_no_process() {
    let py = root().join(".venv/bin/python");
    let has_ray = py.exists()
        && Command::new(&py)
            .args(["-c", "import ray"])
            .status()
            .is_ok_and(|s| s.success());
    if !has_ray {
        eprintln!("skipped: .venv/bin/python with ray is needed (scripts/setup.sh)");
        return;
    }
    let td = tempfile::tempdir().unwrap();
    let models = ["--model", "models/e5-default", "--model", "models/e2-gru"];
    let mut files: Vec<String> = std::fs::read_dir(root().join("data/samples"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".csv"))
        .map(|n| format!("data/samples/{n}"))
        .collect();
    files.sort();

    let one = td.path().join("one");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .current_dir(root())
        .args([
            "replay",
            "--no-rollout",
            "--no-diagnostics",
            "--threads",
            "2",
        ])
        .args(models)
        .arg("--out")
        .arg(&one)
        .args(&files)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let before = ray_processes();
    let fleet = td.path().join("fleet");
    let o = Command::new(&py)
        .current_dir(root())
        .env("PYTHONPATH", root().join("training"))
        .env("USTAR_BIN", env!("CARGO_BIN_EXE_ustar"))
        .args([
            "-c",
            "import sys; from ustar_train.cli import main; sys.exit(main())",
            "fleet",
            "--inputs",
            "data/samples/*.csv",
            "--no-rollout",
            "--shards",
            "3",
            "--workers",
            "2",
        ])
        .args(models)
        .arg("--out")
        .arg(&fleet)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("3 shard(s)"), "{err}");
    assert!(err.contains("flights/min"), "{err}");
    for f in ["report.json", "flights.csv", "report.md"] {
        assert!(
            std::fs::read(one.join(f)).unwrap() == std::fs::read(fleet.join(f)).unwrap(),
            "{f} differs between one run and the fleet"
        );
    }
    // ray.shutdown() stops what ray.init() started; give the processes a moment to exit.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let left: Vec<u32> = ray_processes().difference(&before).cloned().collect();
        if left.is_empty() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "Ray processes left behind: {left:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}
