//! Benchmark: `ulog_import` against a pyulog-based extraction of the same topics from the
//! same file (`benches/ulog_vs_pyulog.py`), end to end (process start, parse, resample to
//! 50 Hz, and optionally write CSV), each in its own process under `/usr/bin/time`, so
//! CPU time and peak RSS are the kernel's figures for that process. Wall time is
//! reported too, but on a shared machine CPU time is the steadier comparison. Also the
//! framing and decoding throughput on a large log.
//!
//! Run: `cargo bench --bench ulog_vs_pyulog` (needs `.venv` with pyulog for the peer).
//! Env: `ULOG_BENCH_RUNS` (default 5) runs per side (at most 5 on the large log), minimum reported;
//! `ULOG_BENCH_REPEAT` (default 8) copies of the SITL flight in the large log;
//! `ULOG_BENCH_THREADS` sets `ImportOptions::threads` of the Rust side (default 2).
//! The large log is written under `work-data/bench/` (git-ignored): the SITL log's data
//! section repeated with timestamps shifted by the log span each time, so it imports as
//! that many flights.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use ulog_import::meaning::NEEDED_TOPICS;
use ulog_import::source::ulog::{frame_only, read_bytes};
use ulog_import::{import_path, ImportOptions};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Peak resident memory of this process, kB (Linux `VmHWM`).
fn peak_rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

/// The child side: import one log (and write its episodes when `write`), print time and
/// memory as JSON.
fn child(log: &Path, out: &Path, write: bool) {
    let t0 = Instant::now();
    let mut opts = ImportOptions::default();
    if let Some(t) = std::env::var("ULOG_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        opts.threads = t;
    }
    let imp = import_path(log, &opts).expect("import");
    if write {
        for (k, ep) in imp.episodes.iter().enumerate() {
            let p = out.join(format!(
                "{}.{k}.csv",
                log.file_stem().unwrap().to_string_lossy()
            ));
            ustar_episode::write_episodes(&p, std::slice::from_ref(ep)).expect("write");
        }
    }
    let rows: usize = imp.episodes.iter().map(|e| e.len()).sum();
    println!(
        "{{\"seconds\": {}, \"max_rss_kb\": {}, \"rows\": {rows}}}",
        t0.elapsed().as_secs_f64(),
        peak_rss_kb()
    );
}

struct Run {
    wall: f64,
    cpu: f64,
    rss_kb: u64,
    rows: u64,
}

/// Runs a child under `/usr/bin/time` (its CPU time and peak RSS as the kernel counts
/// them); wall time is measured here, process start to exit.
fn run(cmd: &mut Command) -> Run {
    let mut timed = Command::new("/usr/bin/time");
    timed
        .args(["-f", "TIME %U %S %M"])
        .arg(cmd.get_program())
        .args(cmd.get_args());
    let t0 = Instant::now();
    let out = timed.output().expect("spawn /usr/bin/time");
    let wall = t0.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{:?} failed: {}",
        cmd,
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or("");
    let rows = line
        .split("\"rows\": ")
        .nth(1)
        .and_then(|r| r.split([',', '}']).next())
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let t: Vec<f64> = stderr
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("TIME "))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|v| v.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    assert_eq!(t.len(), 3, "no /usr/bin/time output: {stderr}");
    Run {
        wall,
        cpu: t[0] + t[1],
        rss_kb: t[2] as u64,
        rows,
    }
}

/// Writes `n` copies of the log's data section, each shifted in time by the log span.
fn make_large_log(src: &Path, dst: &Path, n: usize) {
    let b = std::fs::read(src).unwrap();
    let mut pos = 16;
    let mut first_data = None;
    let (mut t_min, mut t_max) = (u64::MAX, 0u64);
    while pos + 3 <= b.len() {
        let size = u16::from_le_bytes([b[pos], b[pos + 1]]) as usize;
        if b[pos + 2] == b'D' {
            first_data.get_or_insert(pos);
            let ts = u64::from_le_bytes(b[pos + 5..pos + 13].try_into().unwrap());
            if ts > 0 {
                t_min = t_min.min(ts);
                t_max = t_max.max(ts);
            }
        }
        pos += 3 + size;
    }
    let start = first_data.unwrap();
    let span = t_max - t_min + 10_000_000;
    let mut out = b[..start].to_vec();
    for k in 0..n as u64 {
        let mut p = start;
        while p + 3 <= b.len() {
            let size = u16::from_le_bytes([b[p], b[p + 1]]) as usize;
            let mut rec = b[p..p + 3 + size].to_vec();
            match rec[2] {
                // PX4 messages start with `uint64 timestamp`, after the 2-byte msg_id.
                b'D' => {
                    let ts = u64::from_le_bytes(rec[5..13].try_into().unwrap()) + k * span;
                    rec[5..13].copy_from_slice(&ts.to_le_bytes());
                }
                // formats and subscriptions only once; the rest is copied as is
                b'A' | b'F' | b'B' if k > 0 => {
                    p += 3 + size;
                    continue;
                }
                _ => {}
            }
            out.extend_from_slice(&rec);
            p += 3 + size;
        }
    }
    std::fs::write(dst, out).unwrap();
}

fn min_by<F: Fn(&Run) -> f64>(v: &[Run], f: F) -> f64 {
    v.iter().map(f).fold(f64::INFINITY, f64::min)
}

fn compare(log: &Path, runs: usize, py: Option<&Path>, out: &Path, write: bool) {
    let me = std::env::current_exe().unwrap();
    let mode = if write { "write" } else { "memory" };
    let what = if write {
        "to episode CSV files (fsync'd on both sides)"
    } else {
        "to 50 Hz arrays in memory"
    };
    let mb = std::fs::metadata(log).unwrap().len() as f64 / 1e6;
    let (mut rust, mut peer) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        rust.push(run(Command::new(&me)
            .arg("--child")
            .arg(log)
            .arg(out)
            .arg(mode)));
        if let Some(py) = py {
            let script = repo().join("benches/ulog_vs_pyulog.py");
            peer.push(run(Command::new(py)
                .arg(&script)
                .arg(log)
                .arg(out)
                .arg(mode)));
        }
    }
    let name = log.file_name().unwrap().to_string_lossy();
    println!("{name} ({mb:.1} MB), file {what}, process start to exit, minimum of {runs} runs:");
    let (rw, rc, rm) = summarize("ulog_import", &rust, mb);
    if !peer.is_empty() {
        let (pw, pc, pm) = summarize("pyulog", &peer, mb);
        println!(
            "  speed ratio pyulog / ulog_import: wall {:.1}x, CPU {:.1}x; peak memory ratio {:.2}x",
            pw / rw,
            pc / rc.max(1e-3),
            pm as f64 / rm.max(1) as f64
        );
    }
}

/// Prints one side's line (minimum wall and CPU, maximum peak RSS over its runs) and
/// returns those three.
fn summarize(label: &str, runs: &[Run], mb: f64) -> (f64, f64, u64) {
    let wall = min_by(runs, |r| r.wall);
    let cpu = min_by(runs, |r| r.cpu);
    let rss = runs.iter().map(|r| r.rss_kb).max().unwrap_or(0);
    println!(
        "  {label:<11} wall {:7.3} s ({:4.0} MB/s), CPU {:7.3} s, peak RSS {:6.1} MB, {} rows",
        wall,
        mb / wall,
        cpu,
        rss as f64 / 1024.0,
        runs[0].rows
    );
    (wall, cpu, rss)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() == 5 && args[1] == "--child" {
        child(Path::new(&args[2]), Path::new(&args[3]), args[4] == "write");
        return;
    }
    if args.iter().any(|a| a == "--list") {
        return;
    }
    let runs: usize = std::env::var("ULOG_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let repeat: usize = std::env::var("ULOG_BENCH_REPEAT")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8);
    let py = repo().join(".venv/bin/python");
    let py = if py.exists() {
        Some(py)
    } else {
        println!("NOTE: {} missing: pyulog side not run", py.display());
        None
    };
    let work = repo().join("work-data/bench");
    std::fs::create_dir_all(&work).unwrap();
    let out = tempfile::tempdir_in(&work).unwrap();
    let sitl = repo().join("tests/data/ulog/fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    compare(&sitl, runs, py.as_deref(), out.path(), false);
    compare(&sitl, runs, py.as_deref(), out.path(), true);

    let large = work.join(format!("large_x{repeat}.ulg"));
    if !large.exists() {
        make_large_log(&sitl, &large, repeat);
    }
    compare(&large, runs.min(5), py.as_deref(), out.path(), false);
    compare(&large, runs.min(5), py.as_deref(), out.path(), true);

    // Throughput on the large log, in process (page cache warm), minimum of runs.
    let map = std::fs::read(&large).unwrap();
    let gb = map.len() as f64 / 1e9;
    let mut frame = f64::INFINITY;
    let mut decode = f64::INFINITY;
    let mut records = 0;
    for _ in 0..5 {
        let t0 = Instant::now();
        records = frame_only(&map).records;
        frame = frame.min(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let log = read_bytes(&large, &map, &NEEDED_TOPICS).unwrap();
        decode = decode.min(t0.elapsed().as_secs_f64());
        assert!(log.topics.iter().any(|t| !t.is_empty()));
    }
    println!(
        "{} ({:.0} MB, {records} records): framing {:.2} GB/s; framing + px4-ulog parse + decoding the needed topics {:.2} GB/s",
        large.file_name().unwrap().to_string_lossy(),
        gb * 1e3,
        gb / frame,
        gb / decode
    );
}
