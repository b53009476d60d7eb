//! End-to-end tests of `ustar shadow` with real MAVLink peers on loopback (127.0.0.1):
//! a pymavlink program flying JSBSim the way PX4 streams (tests/python/px4_peer.py), real
//! PX4 telemetry from a .tlog through `file:` and replayed over UDP, TCP (both directions)
//! and a pseudo-terminal as the serial port, and a fault-injecting proxy. Every child process runs under a timeout; the whole file takes well under a
//! minute of wall time on two cores.
//!
//! Model: `$USTAR_CI_MODEL`, else `models/e5-default`, else the early e5 checkpoint in
//! `work-data/early-model/e5`; the tests print why and return when none exists (and when
//! the project's Python environment `.venv` is missing).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn model_dir() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("USTAR_CI_MODEL") {
        return Some(PathBuf::from(p));
    }
    [
        root().join("models/e5-default"),
        root().join("work-data/early-model/e5"),
    ]
    .into_iter()
    .find(|p| p.join("model.json").is_file())
}

fn python() -> Option<PathBuf> {
    let p = root().join(".venv/bin/python");
    p.is_file().then_some(p)
}

/// The model and Python, or a printed reason to skip.
fn setup(test: &str) -> Option<(PathBuf, PathBuf)> {
    match (model_dir(), python()) {
        (Some(m), Some(p)) => Some((m, p)),
        (None, _) => {
            eprintln!("{test}: SKIPPED: no model ($USTAR_CI_MODEL, models/e5-default, work-data/early-model/e5)");
            None
        }
        (_, None) => {
            eprintln!("{test}: SKIPPED: no Python environment at .venv/bin/python");
            None
        }
    }
}

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn tmpdir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Waits for a child at most `secs`, killing it on timeout. Its stdout and stderr are
/// drained while it runs, so a child printing more than a pipe holds cannot block.
fn wait(mut c: Child, secs: u64, what: &str) -> Output {
    fn drain<R: std::io::Read + Send + 'static>(r: Option<R>) -> std::thread::JoinHandle<Vec<u8>> {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            if let Some(mut r) = r {
                let _ = r.read_to_end(&mut v);
            }
            v
        })
    }
    let (out, err) = (drain(c.stdout.take()), drain(c.stderr.take()));
    let t0 = Instant::now();
    let status = loop {
        match c.try_wait().unwrap() {
            Some(s) => break s,
            None if t0.elapsed() > Duration::from_secs(secs) => {
                let _ = c.kill();
                let _ = c.wait();
                panic!(
                    "{what} did not finish within {secs} s\nstdout:\n{}\nstderr:\n{}",
                    String::from_utf8_lossy(&out.join().unwrap()),
                    String::from_utf8_lossy(&err.join().unwrap())
                );
            }
            None => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    Output {
        status,
        stdout: out.join().unwrap(),
        stderr: err.join().unwrap(),
    }
}

fn ok(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what} failed ({})\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn shadow(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_ustar"))
        .arg("shadow")
        .args(args)
        .arg("--plain")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn py(python: &Path, script: &str, args: &[&str]) -> Child {
    Command::new(python)
        .arg(root().join("tests/python").join(script))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn json(p: &Path) -> Value {
    serde_json::from_str(
        &std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number: {x}"))
}

const GROUPS: [&str; 5] = [
    "body_velocity",
    "angular_rate",
    "attitude",
    "position",
    "all",
];

/// Live one-step RMSE and `ustar replay` of the recorded CSV must agree to this relative
/// tolerance. Both run the same float64 forward pass on the same numbers (the CSV writes
/// every double so that it reads back bit-exact), over the same windows (each contiguous
/// recorded segment, windows ending at H-1 .. N-2); only the order of the sums differs, so
/// the difference is rounding, far below 1e-9.
const REPLAY_TOL: f64 = 1e-9;

#[test]
fn jsbsim_peer_live_rmse_matches_replay() {
    let Some((model, python)) = setup("jsbsim_peer_live_rmse_matches_replay") else {
        return;
    };
    let d = tmpdir("shadow_jsbsim");
    let port = free_udp_port();
    let (csv, summary) = (d.join("live.csv"), d.join("summary.json"));
    let sh = shadow(&[
        "--connect",
        &format!("udpin:127.0.0.1:{port}"),
        "--model",
        model.to_str().unwrap(),
        "--record",
        csv.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
        "--duration",
        "60",
        "--exit-after-silence",
        "2",
    ]);
    std::thread::sleep(Duration::from_millis(300));
    let peer = py(
        &python,
        "px4_peer.py",
        &[
            "--target",
            &format!("127.0.0.1:{port}"),
            "--duration",
            "30",
            "--speed",
            "4",
            "--max-wall",
            "40",
        ],
    );
    ok(&wait(peer, 60, "px4_peer.py"), "px4_peer.py");
    let out = wait(sh, 30, "ustar shadow");
    ok(&out, "ustar shadow");
    let s = json(&summary);
    // the stream requests were acknowledged and raised the rates above PX4's NORMAL defaults
    let reqs = s["rate_requests"].as_array().unwrap();
    // (ODOMETRY among them, for its estimator reset_counter)
    assert_eq!(reqs.len(), 6, "{reqs:?}");
    assert!(
        reqs.iter().all(|r| r["result"] == "MAV_RESULT_ACCEPTED"),
        "{reqs:?}"
    );
    // receive-clock rate: 50 Hz x speed 4 once raised (NORMAL default would be 1 Hz x 4)
    assert!(
        num(&s, &["rates", "LOCAL_POSITION_NED", "last_window_hz"]) > 100.0,
        "{}",
        s["rates"]
    );
    assert!(s["controls_mapping"].as_str().unwrap().contains("ch2=CS1"));
    let scored = num(&s, &["scored_steps"]);
    assert!(scored > 1000.0, "only {scored} steps scored");
    assert_eq!(num(&s, &["link_stats", "lost_frames"]), 0.0);
    // the same flight through `ustar replay`
    let rep = d.join("replay");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args([
            "replay",
            "--no-rollout",
            "--model",
            model.to_str().unwrap(),
            "--out",
            rep.to_str().unwrap(),
            csv.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    ok(&o, "ustar replay");
    let r = json(&rep.join("report.json"));
    assert_eq!(
        num(&r, &["pooled", "windows"]),
        scored,
        "replay scored a different number of windows"
    );
    for g in GROUPS {
        for (live, replay) in [("model_rmse", "model"), ("persistence_rmse", "persistence")] {
            let a = num(&s, &[live, g]);
            let b = num(&r, &["pooled", "one_step", replay, g]);
            assert!(
                (a - b).abs() <= REPLAY_TOL * b.abs().max(1e-12),
                "{live}.{g}: live {a} vs replay {b}"
            );
        }
    }
}

#[test]
fn px4_tlog_through_file_and_udp_replay() {
    let Some((model, python)) = setup("px4_tlog_through_file_and_udp_replay") else {
        return;
    };
    let d = tmpdir("shadow_tlog");
    let tlog = root().join("tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog");
    let airframe = root().join("airframes/px4_sih_airplane.toml");
    let m = model.to_str().unwrap();
    let file_summary = d.join("file.json");
    let o = wait(
        shadow(&[
            "--connect",
            &format!("file:{}", tlog.display()),
            "--model",
            m,
            "--airframe",
            airframe.to_str().unwrap(),
            "--record",
            d.join("file.csv").to_str().unwrap(),
            "--summary",
            file_summary.to_str().unwrap(),
        ]),
        60,
        "ustar shadow file:",
    );
    ok(&o, "ustar shadow file:");
    let f = json(&file_summary);
    let rows = num(&f, &["rows"]);
    // 60.1 s of flight at 50 Hz, less the wait for the first wind sample and the warm-up
    assert!(rows > 2500.0, "only {rows} rows from the 60 s capture");
    assert!(num(&f, &["scored_steps"]) > 2000.0);
    assert_eq!(num(&f, &["link_stats", "decode", "malformed"]), 0.0);
    assert!(num(&f, &["rates", "WIND_COV", "count"]) > 300.0);
    assert!(f["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .all(|w| !w.as_str().unwrap().contains("no controls mapping")));
    // the same capture over UDP loopback at 10x its recorded pace
    let port = free_udp_port();
    let udp_summary = d.join("udp.json");
    let sh = shadow(&[
        "--connect",
        &format!("udpin:127.0.0.1:{port}"),
        "--model",
        m,
        "--airframe",
        airframe.to_str().unwrap(),
        "--summary",
        udp_summary.to_str().unwrap(),
        "--duration",
        "40",
        "--exit-after-silence",
        "2",
    ]);
    std::thread::sleep(Duration::from_millis(300));
    let rp = py(
        &python,
        "tlog_send.py",
        &[
            "--tlog",
            tlog.to_str().unwrap(),
            "--target",
            &format!("udp:127.0.0.1:{port}"),
            "--speed",
            "10",
        ],
    );
    ok(&wait(rp, 40, "tlog_send.py"), "tlog_send.py");
    ok(&wait(sh, 30, "ustar shadow udpin:"), "ustar shadow udpin:");
    let u = json(&udp_summary);
    let lost = num(&u, &["link_stats", "lost_frames"]);
    if lost == 0.0 {
        // nothing lost: the live path saw exactly what file: saw
        assert_eq!(num(&u, &["rows"]), rows);
        for g in GROUPS {
            let (a, b) = (num(&u, &["model_rmse", g]), num(&f, &["model_rmse", g]));
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{g}: udp {a} vs file {b}");
        }
    } else {
        // a loaded machine may drop datagrams: then the rows lost are counted, never invented
        eprintln!("udp replay lost {lost} frames on this machine");
        assert!(num(&u, &["rows"]) <= rows && num(&u, &["rows"]) > rows * 0.5);
    }
}

fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The byte-stream transports lose nothing, so the same capture sent over TCP (the shadow
/// listening, then connecting) and through a pseudo-terminal opened as `serial:` must
/// give exactly the rows and errors of reading the file.
#[test]
fn px4_tlog_over_tcp_both_ways_and_serial_equals_file() {
    let Some((model, python)) = setup("px4_tlog_over_tcp_both_ways_and_serial_equals_file") else {
        return;
    };
    if !cfg!(unix) {
        eprintln!("px4_tlog_over_tcp_both_ways_and_serial_equals_file: SKIPPED: needs a Unix pseudo-terminal");
        return;
    }
    let d = tmpdir("shadow_streams");
    let tlog = root().join("tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog");
    let airframe = root().join("airframes/px4_sih_airplane.toml");
    let (m, af, tl) = (
        model.to_str().unwrap(),
        airframe.to_str().unwrap(),
        tlog.to_str().unwrap(),
    );
    let run_shadow = |connect: &str, summary: &Path| {
        shadow(&[
            "--connect",
            connect,
            "--model",
            m,
            "--airframe",
            af,
            "--summary",
            summary.to_str().unwrap(),
            "--duration",
            "40",
            "--exit-after-silence",
            "2",
        ])
    };
    let file_summary = d.join("file.json");
    let o = wait(
        shadow(&[
            "--connect",
            &format!("file:{tl}"),
            "--model",
            m,
            "--airframe",
            af,
            "--summary",
            file_summary.to_str().unwrap(),
        ]),
        60,
        "ustar shadow file:",
    );
    ok(&o, "ustar shadow file:");
    let f = json(&file_summary);
    let same_as_file = |what: &str, summary: &Path| {
        let u = json(summary);
        assert_eq!(
            num(&u, &["link_stats", "decode", "malformed"]),
            0.0,
            "{what}"
        );
        assert_eq!(num(&u, &["rows"]), num(&f, &["rows"]), "{what}: rows");
        assert_eq!(
            num(&u, &["scored_steps"]),
            num(&f, &["scored_steps"]),
            "{what}: scored steps"
        );
        for g in GROUPS {
            let (a, b) = (num(&u, &["model_rmse", g]), num(&f, &["model_rmse", g]));
            assert!(
                (a - b).abs() <= 1e-12 * b.abs(),
                "{what} {g}: {a} vs file {b}"
            );
        }
        assert!(
            num(&u, &["link_stats", "reconnects"]) >= 1.0 || what == "serial",
            "{what}"
        );
    };

    // tcpin: the shadow listens, the sender connects
    let port = free_tcp_port();
    let s_in = d.join("tcpin.json");
    let sh = run_shadow(&format!("tcpin:127.0.0.1:{port}"), &s_in);
    let tx = py(
        &python,
        "tlog_send.py",
        &[
            "--tlog",
            tl,
            "--target",
            &format!("tcp-connect:127.0.0.1:{port}"),
            "--speed",
            "20",
        ],
    );
    ok(
        &wait(tx, 40, "tlog_send.py tcp-connect"),
        "tlog_send.py tcp-connect",
    );
    ok(&wait(sh, 30, "ustar shadow tcpin:"), "ustar shadow tcpin:");
    same_as_file("tcpin", &s_in);

    // tcpout: the sender listens, the shadow connects (and retries until it can)
    let port = free_tcp_port();
    let s_out = d.join("tcpout.json");
    let tx = py(
        &python,
        "tlog_send.py",
        &[
            "--tlog",
            tl,
            "--target",
            &format!("tcp-listen:127.0.0.1:{port}"),
            "--speed",
            "20",
        ],
    );
    std::thread::sleep(Duration::from_millis(300));
    let sh = run_shadow(&format!("tcpout:127.0.0.1:{port}"), &s_out);
    ok(
        &wait(tx, 40, "tlog_send.py tcp-listen"),
        "tlog_send.py tcp-listen",
    );
    ok(
        &wait(sh, 30, "ustar shadow tcpout:"),
        "ustar shadow tcpout:",
    );
    same_as_file("tcpout", &s_out);

    // serial: a pseudo-terminal; the sender prints its device path, then streams
    use std::io::BufRead;
    let mut tx = py(
        &python,
        "tlog_send.py",
        &[
            "--tlog",
            tl,
            "--target",
            "pty",
            "--speed",
            "20",
            "--pty-wait",
            "1.5",
        ],
    );
    let mut line = String::new();
    std::io::BufReader::new(tx.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let dev = line.trim().to_string();
    assert!(
        dev.starts_with("/dev/"),
        "no pseudo-terminal path from tlog_send.py: {line:?}"
    );
    let s_ser = d.join("serial.json");
    let sh = run_shadow(&format!("serial:{dev}:57600"), &s_ser);
    ok(&wait(tx, 40, "tlog_send.py pty"), "tlog_send.py pty");
    ok(
        &wait(sh, 30, "ustar shadow serial:"),
        "ustar shadow serial:",
    );
    same_as_file("serial", &s_ser);
}

#[test]
fn fault_proxy_drops_reorders_corrupts_and_cuts_the_link() {
    let Some((model, python)) = setup("fault_proxy_drops_reorders_corrupts_and_cuts_the_link")
    else {
        return;
    };
    let d = tmpdir("shadow_faults");
    let (sp, pp) = (free_udp_port(), free_udp_port());
    let summary = d.join("summary.json");
    let csv = d.join("faults.csv");
    let sh = shadow(&[
        "--connect",
        &format!("udpin:127.0.0.1:{sp}"),
        "--model",
        model.to_str().unwrap(),
        "--record",
        csv.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
        "--duration",
        "60",
        "--exit-after-silence",
        "8",
    ]);
    let proxy = py(
        &python,
        "fault_proxy.py",
        &[
            "--listen",
            &format!("127.0.0.1:{pp}"),
            "--forward",
            &format!("127.0.0.1:{sp}"),
            "--cut-at",
            "4",
            "--cut-for",
            "5",
            "--idle",
            "3",
            "--max-wall",
            "60",
        ],
    );
    std::thread::sleep(Duration::from_millis(400));
    // 36 s of flight at 3x: 12 s of wall time; the clock restarts (reboot) at 30 s
    let peer = py(
        &python,
        "px4_peer.py",
        &[
            "--target",
            &format!("127.0.0.1:{pp}"),
            "--duration",
            "36",
            "--speed",
            "3",
            "--reboot-at",
            "30",
            "--max-wall",
            "40",
        ],
    );
    ok(&wait(peer, 60, "px4_peer.py"), "px4_peer.py");
    let po = wait(proxy, 60, "fault_proxy.py");
    ok(&po, "fault_proxy.py");
    let out = wait(sh, 40, "ustar shadow");
    ok(&out, "ustar shadow");
    let s = json(&summary);
    let l = &s["link_stats"];
    let a = &s["assembly"];
    let msg = format!("{s:#}\nproxy: {}", String::from_utf8_lossy(&po.stderr));
    assert!(
        num(l, &["decode", "malformed"]) > 0.0,
        "corrupt frames not counted: {msg}"
    );
    assert!(num(l, &["lost_frames"]) > 0.0, "{msg}");
    assert!(
        num(l, &["out_of_sequence"]) > 0.0,
        "reordered/duplicated frames not seen: {msg}"
    );
    assert!(
        num(l, &["outages"]) >= 1.0 && num(l, &["longest_outage_s"]) > 4.0,
        "the 5 s cut was not reported: {msg}"
    );
    assert!(
        num(a, &["gaps"]) >= 1.0 && num(a, &["missing_rows"]) > 200.0,
        "{msg}"
    );
    assert_eq!(num(a, &["reboots"]), 1.0, "{msg}");
    // a rebooted PX4 is back at its default rates: the shadow asked for them again
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("stream rates requested again"),
        "{msg}"
    );
    assert!(num(&s, &["history_restarts"]) >= 2.0, "{msg}");
    // ~36 s of flight less 15 s cut, warm-ups and the 1 Hz default outputs after the reboot
    assert!(num(&s, &["scored_steps"]) > 300.0, "{msg}");
    // the recording is a valid episode file, split at the gaps and the reboot
    let rep = ustar_episode::format::read_episodes(&csv, &Default::default()).unwrap();
    assert!(rep.episodes.len() >= 3, "{} episodes", rep.episodes.len());
    assert!(rep.episodes.iter().all(|e| e.split == "shadow"));
}

#[test]
fn mission_tlog_params_match_the_airframe_file() {
    let Some((model, _)) = setup("mission_tlog_params_match_the_airframe_file") else {
        return;
    };
    let shared = root().join("../shared/data/mavlink/fw_sitl_sih_px4v1.16_mission_05.tlog");
    if !shared.is_file() {
        eprintln!(
            "mission_tlog_params_match_the_airframe_file: SKIPPED: {} not present",
            shared.display()
        );
        return;
    }
    let d = tmpdir("shadow_params");
    let run = |extra: &[&str], name: &str| {
        let p = d.join(name);
        let mut args = vec![
            "--connect".to_string(),
            format!("file:{}", shared.display()),
            "--model".into(),
            model.to_str().unwrap().into(),
            "--duration".into(),
            "20".into(),
            "--summary".into(),
            p.to_str().unwrap().into(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        ok(&wait(shadow(&a), 60, "ustar shadow"), "ustar shadow");
        json(&p)
    };
    let own = run(&[], "own.json");
    let file = run(
        &[
            "--airframe",
            root()
                .join("airframes/px4_sih_airplane.toml")
                .to_str()
                .unwrap(),
        ],
        "file.json",
    );
    let map = |v: &Value| {
        v["controls_mapping"]
            .as_str()
            .unwrap_or("none")
            .split(';')
            .next()
            .unwrap()
            .to_string()
    };
    assert_eq!(map(&own), map(&file));
    assert!(
        num(&own, &["params_known"]) > 900.0,
        "the tlog's parameter list was not read"
    );
    assert_eq!(num(&own, &["rows"]), num(&file, &["rows"]));
}

/// The shared flight recorded both ways (ULog and tlog), or a printed reason to skip.
fn mission_pair(test: &str) -> Option<(PathBuf, PathBuf)> {
    let d = root().join("../shared/data/mavlink");
    let (ulg, tlog) = (
        d.join("fw_sitl_sih_px4v1.16_mission_05.ulg"),
        d.join("fw_sitl_sih_px4v1.16_mission_05.tlog"),
    );
    if ulg.is_file() && tlog.is_file() {
        Some((ulg, tlog))
    } else {
        eprintln!("{test}: SKIPPED: {} not present", d.display());
        None
    }
}

/// One tlog record: the 8-byte big-endian µs timestamp and a MAVLink v2 frame.
fn tlog_record(
    out: &mut Vec<u8>,
    t_us: u64,
    sys: u8,
    comp: u8,
    seq: u8,
    msg: &mavlink::dialects::common::MavMessage,
) {
    use mavlink::{MavHeader, MavlinkVersion};
    out.extend_from_slice(&t_us.to_be_bytes());
    let h = MavHeader {
        system_id: sys.into(),
        component_id: comp,
        sequence: seq,
    };
    mavlink::write_versioned_msg(out, MavlinkVersion::V2, h, msg).unwrap();
}

/// The mission tlog with `n` records of a foreign system 100 (component 1) before the
/// vehicle's first message, 20 ms apart: its HEARTBEATs (a PX4 fixed-wing), and, when
/// `with_state`, an ATTITUDE_QUATERNION after each.
fn foreign_first_tlog(tlog: &Path, dir: &Path, n: u64, with_state: bool) -> PathBuf {
    use mavlink::dialects::common::*;
    let orig = std::fs::read(tlog).unwrap();
    let t0 = u64::from_be_bytes(orig[..8].try_into().unwrap());
    let mut out = Vec::new();
    for i in 0..n {
        let t = t0 - (n - i) * 20_000;
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_FIXED_WING,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        tlog_record(&mut out, t, 100, 1, (2 * i) as u8, &hb);
        if with_state {
            let q = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: (i * 20) as u32,
                q1: 1.0,
                ..Default::default()
            });
            tlog_record(&mut out, t + 10, 100, 1, (2 * i + 1) as u8, &q);
        }
    }
    out.extend_from_slice(&orig);
    let p = dir.join(if with_state {
        "foreign_state.tlog"
    } else {
        "foreign_hb.tlog"
    });
    std::fs::write(&p, out).unwrap();
    p
}

#[test]
fn foreign_heartbeats_first_do_not_capture_the_shadow() {
    let test = "foreign_heartbeats_first_do_not_capture_the_shadow";
    let (Some((model, _)), Some((_, tlog))) = (setup(test), mission_pair(test)) else {
        return;
    };
    let d = tmpdir("shadow_target");
    let run = |tlog: &Path, extra: &[&str], name: &str| {
        let p = d.join(name);
        let mut args = vec![
            "--connect".to_string(),
            format!("file:{}", tlog.display()),
            "--model".into(),
            model.to_str().unwrap().into(),
            "--duration".into(),
            "60".into(),
            "--summary".into(),
            p.to_str().unwrap().into(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        let o = wait(shadow(&a), 120, "ustar shadow");
        // exit 3: nothing scored, as when the shadow follows a sender without a mapping
        if o.status.code() != Some(3) {
            ok(&o, "ustar shadow");
        }
        (json(&p), String::from_utf8_lossy(&o.stdout).into_owned())
    };
    // 20 s of system 100's heartbeats before the vehicle's first message: ignored
    let hb = foreign_first_tlog(&tlog, &d, 1000, false);
    let (s, out) = run(&hb, &[], "hb.json");
    assert_eq!(s["vehicle"], serde_json::json!([1, 1]), "{out}");
    assert!(num(&s, &["rows"]) > 1000.0, "{out}");
    assert!(
        out.contains("vehicle: system 1 component 1")
            && out.contains("other senders seen: system 100 component 1 (HEARTBEAT only"),
        "the choice and the others seen are not printed:\n{out}"
    );
    // system 100 sends state first: the default follows it and warns about system 1;
    // --target-system 1 follows the real vehicle
    let st = foreign_first_tlog(&tlog, &d, 50, true);
    let (s, out) = run(&st, &[], "state.json");
    assert_eq!(s["vehicle"], serde_json::json!([100, 1]), "{out}");
    let warnings = s["warnings"].to_string();
    assert!(
        warnings.contains("system 1 component 1 also sends"),
        "no warning about the ignored system: {warnings}"
    );
    let (s, out) = run(
        &st,
        &["--target-system", "1", "--target-component", "1"],
        "target.json",
    );
    assert_eq!(s["vehicle"], serde_json::json!([1, 1]), "{out}");
    assert!(num(&s, &["rows"]) > 1000.0, "{out}");
    assert!(
        out.contains("(--target-system 1 --target-component 1)"),
        "{out}"
    );
}

/// The states `[u..pd]` of an episode CSV by 50 Hz tick, with the episode id.
fn states_by_tick(p: &Path) -> std::collections::BTreeMap<i64, (String, [f64; 12])> {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let names = [
        "u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "pn", "pe", "pd",
    ];
    let (it, ie) = (col("t"), col("episode_id"));
    let ix: Vec<usize> = names.iter().map(|n| col(n)).collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let t: f64 = f[it].parse().unwrap();
            let mut x = [0.0; 12];
            for (k, &i) in ix.iter().enumerate() {
                x[k] = f[i].parse().unwrap();
            }
            ((t * 50.0).round() as i64, (f[ie].to_string(), x))
        })
        .collect()
}

/// Persistence's one-step RMSE per group (body velocity, angular rate, attitude,
/// position) over the steps k -> k+1 whose both rows are in both recordings, each pair
/// within one episode; angles wrapped as in docs/metrics.md.
fn persistence_on_common_steps(
    a: &std::collections::BTreeMap<i64, (String, [f64; 12])>,
    b: &std::collections::BTreeMap<i64, (String, [f64; 12])>,
) -> ([f64; 4], [f64; 4], usize) {
    let wrap = ustar_episode::frames::wrap_angle;
    let mut sums = ([0.0; 4], [0.0; 4]);
    let mut n = 0;
    for (k, (ea, xa)) in a {
        let (Some((ea1, xa1)), Some((eb, xb)), Some((eb1, xb1))) =
            (a.get(&(k + 1)), b.get(k), b.get(&(k + 1)))
        else {
            continue;
        };
        if ea != ea1 || eb != eb1 {
            continue;
        }
        n += 1;
        for (s, x0, x1) in [(&mut sums.0, xa, xa1), (&mut sums.1, xb, xb1)] {
            for j in 0..12 {
                let mut d = x1[j] - x0[j];
                if (6..9).contains(&j) {
                    d = wrap(d);
                }
                s[j / 3] += d * d;
            }
        }
    }
    let rmse = |s: [f64; 4]| s.map(|v| (v / (3 * n) as f64).sqrt());
    (rmse(sums.0), rmse(sums.1), n)
}

#[test]
fn live_and_offline_persistence_agree_per_group() {
    let test = "live_and_offline_persistence_agree_per_group";
    let (Some((model, _)), Some((ulg, tlog))) = (setup(test), mission_pair(test)) else {
        return;
    };
    let d = tmpdir("shadow_vs_import");
    let imp = d.join("import");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args([
            "import",
            ulg.to_str().unwrap(),
            "--out",
            imp.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    ok(&o, "ustar import");
    let csv = imp.join("fw_sitl_sih_px4v1.16_mission_05.0.csv");
    let rep = d.join("replay");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["replay", csv.to_str().unwrap(), "--no-rollout", "--model"])
        .arg(&model)
        .arg("--out")
        .arg(&rep)
        .output()
        .unwrap();
    ok(&o, "ustar replay");
    let rec = d.join("shadow.csv");
    let sum = d.join("shadow.json");
    let o = wait(
        shadow(&[
            "--connect",
            &format!("file:{}", tlog.display()),
            "--model",
            model.to_str().unwrap(),
            "--record",
            rec.to_str().unwrap(),
            "--summary",
            sum.to_str().unwrap(),
        ]),
        180,
        "ustar shadow",
    );
    ok(&o, "ustar shadow");
    let (live, offline, n) =
        persistence_on_common_steps(&states_by_tick(&rec), &states_by_tick(&csv));
    let r = json(&rep.join("report.json"));
    let s = json(&sum);
    for (g, name) in GROUPS[..4].iter().enumerate() {
        eprintln!(
            "{name}: persistence on {n} common steps live {:.5} offline {:.5} ({:+.2} %); whole runs: shadow {:.5}, replay {:.5}",
            live[g],
            offline[g],
            100.0 * (live[g] / offline[g] - 1.0),
            num(&s, &["persistence_rmse", name]),
            num(&r, &["pooled", "one_step", "persistence", name]),
        );
    }
    assert!(n > 15_000, "only {n} common steps");
    for (g, name) in GROUPS[..4].iter().enumerate() {
        let rel = (live[g] / offline[g] - 1.0).abs();
        assert!(
            rel < 0.05,
            "{name}: Persistence live {} offline {} differ by {:.1} %",
            live[g],
            offline[g],
            100.0 * rel
        );
    }
}

#[test]
fn estimator_reset_splits_the_shadow_as_the_importer_does() {
    let test = "estimator_reset_splits_the_shadow_as_the_importer_does";
    let (Some((model, _)), Some((_, tlog))) = (setup(test), mission_pair(test)) else {
        return;
    };
    let d = tmpdir("shadow_reset");
    let sum = d.join("s.json");
    let o = wait(
        shadow(&[
            "--connect",
            &format!("file:{}", tlog.display()),
            "--model",
            model.to_str().unwrap(),
            "--duration",
            "30",
            "--summary",
            sum.to_str().unwrap(),
        ]),
        120,
        "ustar shadow",
    );
    ok(&o, "ustar shadow");
    let out = String::from_utf8_lossy(&o.stdout);
    let s = json(&sum);
    // The ULog's in-flight reset: vehicle_local_position heading_reset_counter at
    // 14.236 s, vehicle_attitude quat_reset_counter at 14.244 s (a 0.032 rad heading
    // realignment); the import's first segment starts after it (14.26 s).
    let line = out
        .lines()
        .find(|l| l.contains("(estimator reset)"))
        .unwrap_or_else(|| panic!("no estimator-reset gap:\n{out}"));
    let t: f64 = line
        .split("t=")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!((t - 14.24).abs() < 0.1, "reset gap at {t} s: {line}");
    assert!(num(&s, &["assembly", "estimator_resets"]) >= 1.0);
    assert!(num(&s, &["history_restarts"]) >= 1.0);
    // no false resets: one in flight, at most the pre-takeoff ones besides
    assert!(
        num(&s, &["assembly", "estimator_resets"]) <= 3.0,
        "{}",
        s["assembly"]
    );
}

/// `--republish` read back by a ground station built on MAVSDK (`mavsdk` from PyPI, its
/// bundled library, the MavlinkDirect plugin): the NAMED_VALUE_FLOAT values, the
/// DEBUG_VECT 3-vectors, DEBUG_FLOAT_ARRAY `ustar_pred` and STATUSTEXT arrive under the
/// vehicle's system id and ustar's component id.
#[test]
fn republished_values_are_read_back_by_a_mavsdk_ground_station() {
    let Some((_, python)) = setup("republished_values_are_read_back_by_a_mavsdk_ground_station")
    else {
        return;
    };
    let dir = tmpdir("mavsdk_readback");
    let cal = dir.join("cal.json");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["calibrate", "--model", "models/e5-default", "--out"])
        .arg(&cal)
        .arg(root().join("data/samples/sim_id_test_48.csv"))
        .current_dir(root())
        .output()
        .unwrap();
    ok(&o, "ustar calibrate");
    let port = free_udp_port();
    let out = dir.join("gcs.json");
    let expect = "rmse_mdl,rmse_pers,picp_fix,picp_ada,aci_q,pred_vel,pred_rate,hw95_vel,hw95_rate";
    let gcs = py(
        &python,
        "mavsdk_listener.py",
        &[
            "--port",
            &port.to_string(),
            "--out",
            out.to_str().unwrap(),
            "--duration",
            "30",
            "--expect",
            expect,
        ],
    );
    std::thread::sleep(Duration::from_millis(1500));
    let tlog = root().join("tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog");
    let sh = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .arg("shadow")
        .arg("--connect")
        .arg(format!("file:{}", tlog.display()))
        .args([
            "--model",
            "models/e5-default",
            "--airframe",
            "px4_sih_airplane",
        ])
        .arg("--calibration")
        .arg(&cal)
        .args(["--adaptive", "--realtime", "--duration", "6", "--plain"])
        .arg("--republish")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    ok(&wait(sh, 60, "ustar shadow --republish"), "ustar shadow");
    ok(&wait(gcs, 60, "mavsdk_listener.py"), "mavsdk_listener.py");
    let g = json(&out);
    assert_eq!(g["system_ids"], serde_json::json!([1]), "{g}");
    assert_eq!(g["component_ids"], serde_json::json!([191]), "{g}");
    for name in ["rmse_mdl", "rmse_pers", "picp_fix", "picp_ada", "aci_q"] {
        let v = num(&g, &["named", name]);
        assert!(v.is_finite() && v > 0.0, "{name} = {v}");
    }
    for p in ["picp_fix", "picp_ada"] {
        assert!(num(&g, &["named", p]) <= 1.0);
    }
    for name in ["pred_vel", "pred_rate", "hw95_vel", "hw95_rate"] {
        let v = g["vectors"][name]
            .as_array()
            .unwrap_or_else(|| panic!("{name}: {g}"));
        assert_eq!(v.len(), 3);
        assert!(
            v.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)),
            "{name}: {v:?}"
        );
    }
    // Forward speed of the SIH airplane (10-20 m/s), positive 95 % half-widths.
    let u = g["vectors"]["pred_vel"][0].as_f64().unwrap();
    assert!((5.0..30.0).contains(&u), "pred_vel u = {u}");
    assert!(g["vectors"]["hw95_vel"]
        .as_array()
        .unwrap()
        .iter()
        .all(|x| x.as_f64().unwrap() > 0.0));
    assert!(num(&g, &["arrays", "ustar_pred"]) > 10.0, "{g}");
    assert!(
        g["statustext"]
            .as_array()
            .unwrap()
            .iter()
            .any(|t| t.as_str().unwrap_or("").starts_with("ustar: ")),
        "{g}"
    );
}
