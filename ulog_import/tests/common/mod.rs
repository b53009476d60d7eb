//! Shared helpers of the importer's integration tests: fixture paths and the pyulog venv.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use ulog_import::source::TopicRequest;

/// Repository root (the workspace).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// A fixture in `tests/data/ulog/`.
pub fn fixture(name: &str) -> PathBuf {
    repo().join("tests/data/ulog").join(name)
}

/// Every fixture `.ulg` in `tests/data/ulog/`, sorted.
pub fn all_fixtures() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(repo().join("tests/data/ulog"))
        .expect("tests/data/ulog")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "ulg"))
        .collect();
    v.sort();
    v
}

/// The shared data folder's larger SITL logs that are not copied into the repository,
/// when this machine has them (`None` entries are reported by the caller).
pub fn shared_sitl_logs() -> Vec<PathBuf> {
    let base = repo().join("..").join("shared").join("data");
    [
        base.join("ulog/fw_sitl_sih_px4v1.16_mission_01.ulg"),
        base.join("mavlink/fw_sitl_sih_px4v1.16_mission_05.ulg"),
    ]
    .into_iter()
    .filter(|p| {
        let ok = p.exists();
        if !ok {
            println!("note: {} not present; not tested here", p.display());
        }
        ok
    })
    .collect()
}

/// The SITL fixed-wing logs available: the copy in the repository plus the shared ones.
pub fn sitl_logs() -> Vec<PathBuf> {
    let mut v = vec![fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg")];
    v.extend(shared_sitl_logs());
    v
}

/// The project venv's Python if it has pyulog; `None` (with the reason printed) if not.
pub fn pyulog_python() -> Option<PathBuf> {
    let py = repo().join(".venv/bin/python");
    if !py.exists() {
        println!(
            "SKIP: {} missing (run scripts/setup.sh); pyulog comparison not run",
            py.display()
        );
        return None;
    }
    let ok = std::process::Command::new(&py)
        .args(["-c", "import pyulog"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        println!(
            "SKIP: pyulog not importable in {}; pyulog comparison not run",
            py.display()
        );
        return None;
    }
    Some(py)
}

/// The PX4 SITL ground-truth topics and the fields the tests compare.
pub const GROUND_TRUTH: [TopicRequest; 3] = [
    TopicRequest {
        topic: "vehicle_attitude_groundtruth",
        fields: &["q[0]", "q[1]", "q[2]", "q[3]"],
    },
    TopicRequest {
        topic: "vehicle_angular_velocity_groundtruth",
        fields: &["xyz[0]", "xyz[1]", "xyz[2]"],
    },
    TopicRequest {
        topic: "vehicle_local_position_groundtruth",
        fields: &["x", "y", "z", "vx", "vy", "vz"],
    },
];
