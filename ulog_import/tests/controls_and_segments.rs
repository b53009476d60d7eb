//! Control conventions and segmentation on real logs.
//!
//! Sign test: in JSBSim c172x data (shared/notes/jsbsim-c172x.md) a positive elevator
//! gives negative pitch acceleration, a positive aileron positive roll acceleration and a
//! positive rudder negative yaw acceleration. In closed-loop flight the raw correlation
//! is confounded by the controller's own feedback and by trim offsets, so the test uses
//! the partial correlation between the command at row k and the angular acceleration
//! from k to k+1, both with the angular rate at k and a constant regressed out (the rate
//! carries the damping and the rate controller's feedback). Its sign must be JSBSim's.

mod common;

use std::path::{Path, PathBuf};

use ulog_import::{import_path, import_ulog_bytes, ImportOptions};
use ustar_episode::{Episode, DT};

fn residual(y: &[f64], x: &[f64]) -> Vec<f64> {
    // y - (a + b x), least squares
    let n = y.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxx: f64 = x.iter().map(|v| (v - mx) * (v - mx)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    y.iter()
        .zip(x)
        .map(|(yv, xv)| yv - my - b * (xv - mx))
        .collect()
}

fn corr(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma) * (x - ma)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb) * (y - mb)).sum();
    cov / (va * vb).sqrt()
}

/// Partial correlation of control `c` with the acceleration of rate state `s`.
fn sign_corr(eps: &[Episode], c: usize, s: usize) -> f64 {
    let (mut u, mut acc, mut w) = (Vec::new(), Vec::new(), Vec::new());
    for ep in eps {
        for k in 0..ep.len().saturating_sub(1) {
            u.push(ep.controls[k][c]);
            acc.push((ep.state[k + 1][s] - ep.state[k][s]) / DT);
            w.push(ep.state[k][s]);
        }
    }
    corr(&residual(&u, &w), &residual(&acc, &w))
}

const AXES: [(&str, usize, usize, f64); 3] = [
    ("elevator vs q-dot", 0, 4, -1.0),
    ("aileron vs p-dot", 1, 3, 1.0),
    ("rudder vs r-dot", 2, 5, -1.0),
];

#[test]
fn recovered_commands_have_jsbsim_signs_against_angular_acceleration() {
    // SITL (servo path): all three axes are exercised by the mission's turns and climbs.
    for log in common::sitl_logs() {
        let imp = import_path(&log, &ImportOptions::default()).unwrap();
        for (what, c, s, sign) in AXES {
            let r = sign_corr(&imp.episodes, c, s);
            println!(
                "{}: {what}: partial correlation {r:+.3} (JSBSim sign {sign:+})",
                log.file_name().unwrap().to_string_lossy()
            );
            assert!(
                r * sign > 0.1,
                "{}: {what} has partial correlation {r}",
                log.display()
            );
        }
    }
    // Real F-16 RC flight (actuator_controls_0 path). Only the elevator is exercised
    // (std 0.36, it reaches full nose-up); aileron (std 0.012) and rudder (mostly 0, one
    // pulse) barely move in this 7.5 s flight, so their correlations are printed only.
    let log = common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg");
    let imp = import_path(&log, &ImportOptions::default()).unwrap();
    for (what, c, s, sign) in AXES {
        let r = sign_corr(&imp.episodes, c, s);
        println!("real F-16: {what}: partial correlation {r:+.3} (JSBSim sign {sign:+})");
        if c == 0 {
            assert!(r * sign > 0.1, "real F-16 {what}: {r}");
        }
    }
}

#[test]
fn airframe_file_overrides_the_log_mapping() {
    let log = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let base = import_path(&log, &ImportOptions::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let af = dir.path().join("reversed.toml");
    // The elevator servo declared reversed (negative pitch torque), throttle motor 0.
    std::fs::write(
        &af,
        "[[servo]]\nslot = 0\ntype = 15\n[[servo]]\nslot = 1\ntype = \"elevator\"\ntorque = [0.0, -1.0, 0.0]\n[[servo]]\nslot = 2\ntype = \"rudder\"\n[throttle]\nmotors = [0]\n",
    )
    .unwrap();
    let rev = import_path(
        &log,
        &ImportOptions {
            airframe: Some(ulog_import::AirframeFile::read(&af).unwrap()),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(rev.summary.control_mapping.source.contains("reversed.toml"));
    for (a, b) in base.episodes[0]
        .controls
        .iter()
        .zip(&rev.episodes[0].controls)
    {
        assert_eq!(a[0], -b[0]);
        assert_eq!(a[1..], b[1..]);
    }
    // A broken airframe file is an error naming the file and what is wrong.
    std::fs::write(&af, "[[servo]]\nslot = 9\ntype = \"elevator\"\n").unwrap();
    let e = ulog_import::AirframeFile::read(&af)
        .unwrap_err()
        .to_string();
    assert!(e.contains("reversed.toml") && e.contains("slot 9"), "{e}");
    std::fs::write(&af, "[[servo]]\nslot = 1\ntype = \"wing\"\n").unwrap();
    let e = ulog_import::AirframeFile::read(&af)
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown type"), "{e}");
}

/// Rewrites the data records of the log: `edit(topic, timestamp_us, payload)` returns
/// false to drop a record. The topic of each msg_id comes from the `A` records.
fn rewrite(bytes: &[u8], mut edit: impl FnMut(&str, u64, &mut [u8]) -> bool) -> Vec<u8> {
    let mut out = bytes[..16].to_vec();
    let mut names = std::collections::HashMap::new();
    let mut pos = 16;
    while pos + 3 <= bytes.len() {
        let size = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]) as usize;
        let end = pos + 3 + size;
        let mut rec = bytes[pos..end].to_vec();
        match rec[2] {
            b'A' => {
                let id = u16::from_le_bytes([rec[4], rec[5]]);
                names.insert(id, String::from_utf8_lossy(&rec[6..]).into_owned());
            }
            b'D' => {
                let id = u16::from_le_bytes([rec[3], rec[4]]);
                let ts = u64::from_le_bytes(rec[5..13].try_into().unwrap());
                let name = names.get(&id).cloned().unwrap_or_default();
                if !edit(&name, ts, &mut rec[3..]) {
                    pos = end;
                    continue;
                }
            }
            _ => {}
        }
        out.extend_from_slice(&rec);
        pos = end;
    }
    out
}

fn sitl_bytes() -> (PathBuf, Vec<u8>) {
    let p = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let b = std::fs::read(&p).unwrap();
    (p, b)
}

#[test]
fn a_gap_longer_than_the_threshold_splits_the_flight_and_is_reported() {
    let (p, bytes) = sitl_bytes();
    // Drop 1.5 s of vehicle_local_position in mid-flight.
    let cut = rewrite(&bytes, |t, ts, _| {
        !(t == "vehicle_local_position" && (150_000_000..151_500_000).contains(&ts))
    });
    let imp = import_ulog_bytes(Path::new("gap.ulg"), &cut, &ImportOptions::default()).unwrap();
    assert_eq!(imp.episodes.len(), 2, "{:?}", imp.summary.segments);
    let first = &imp.summary.segments[0];
    assert!(
        first.ended_by.contains("gap of") && first.ended_by.contains("vehicle_local_position"),
        "{first:?}"
    );
    assert!(first.t_end < 150.0 && imp.summary.segments[1].t_start > 151.4);
    assert!(
        imp.summary
            .warnings
            .iter()
            .any(|w| w.contains("flight split")),
        "{:?}",
        imp.summary.warnings
    );
    let lpos = imp
        .summary
        .topics
        .iter()
        .find(|t| t.topic == "vehicle_local_position")
        .unwrap();
    assert_eq!(lpos.gaps, 1);
    assert!((lpos.max_gap_s - 1.52).abs() < 0.03, "{lpos:?}");
    // A longer threshold bridges it (and interpolates across).
    let bridged = import_ulog_bytes(
        Path::new("gap.ulg"),
        &cut,
        &ImportOptions {
            gap_threshold_s: 2.0,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(bridged.episodes.len(), 1);
    let _ = p;
}

#[test]
fn two_flights_in_one_log_become_two_episodes() {
    let (_, bytes) = sitl_bytes();
    // The land detector reports "landed" from 120 s to 140 s: two airborne stretches.
    // vehicle_land_detected (v1.16): timestamp, freefall, ground_contact, maybe_landed, landed.
    let edited = rewrite(&bytes, |t, ts, payload| {
        if t == "vehicle_land_detected" && (120_000_000..140_000_000).contains(&ts) {
            payload[2 + 8 + 3] = 1;
        }
        true
    });
    let imp = import_ulog_bytes(Path::new("two.ulg"), &edited, &ImportOptions::default()).unwrap();
    assert_eq!(imp.episodes.len(), 2, "{:?}", imp.summary.segments);
    assert_eq!(
        imp.summary.segments[0].ended_by,
        "landed (vehicle_land_detected.landed)"
    );
    assert_eq!(imp.episodes[0].id + 1, imp.episodes[1].id);
    assert!(imp.summary.segments[0].t_end < 121.0 && imp.summary.segments[1].t_start > 139.0);
    assert!(imp.episodes.iter().all(|e| e.name.starts_with("two#")));
}

/// `W s` for a servo vector `s` produced by PX4's allocator `s = B^-1 tau`.
fn unmix(af: &ulog_import::Allocation, s: &[f64]) -> [f64; 3] {
    let w = af.torque_rows();
    let mut out = [0.0; 3];
    for (a, row) in w.iter().enumerate() {
        out[a] = row.iter().zip(s).map(|(x, y)| x * y).sum();
    }
    out
}

#[test]
fn elevons_of_the_real_flying_wing_unmix_into_roll_and_pitch() {
    // The v1.17 flying wing's own parameters: CS0 left elevon (R -0.5, P 0.5), CS1 right (R 0.5, P 0.5).
    let log = ulog_import::source::read_path(
        &common::fixture("fw_real_v1.17rc_flyingwing_trimmed5topics.ulg"),
        &[],
    )
    .unwrap();
    let af = ulog_import::Allocation::from_params(&log.params, "log")
        .unwrap()
        .expect("CA_SV_CS_COUNT present");
    assert_eq!(af.servos.len(), 2);
    assert_eq!(af.servos[0].role, ulog_import::SurfaceRole::LeftElevon);
    // Allocation of roll 0.3, pitch 0.2: left = -roll + pitch, right = roll + pitch.
    let (roll, pitch) = (0.3, 0.2);
    let t = unmix(&af, &[-roll + pitch, roll + pitch]);
    assert!(
        (t[0] - roll).abs() < 1e-12 && (t[1] - pitch).abs() < 1e-12 && t[2] == 0.0,
        "{t:?}"
    );
}

#[test]
fn v_tail_unmixes_into_pitch_and_yaw() {
    let af = ulog_import::AirframeFile::parse(
        Path::new("vtail.toml"),
        "[[servo]]\nslot = 0\ntype = \"left_aileron\"\n[[servo]]\nslot = 1\ntype = \"right_aileron\"\n\
         [[servo]]\nslot = 2\ntype = \"left_v_tail\"\n[[servo]]\nslot = 3\ntype = 8\n",
    )
    .unwrap()
    .allocation(&Default::default(), "none")
    .unwrap()
    .unwrap();
    // PX4 defaults: V-tail left (P 0.5, Y 0.5), right (P 0.5, Y -0.5); split ailerons -0.5/+0.5.
    let (roll, pitch, yaw) = (-0.4, 0.25, 0.1);
    let t = unmix(&af, &[-roll, roll, pitch + yaw, pitch - yaw]);
    assert!(
        (t[0] - roll).abs() < 1e-12 && (t[1] - pitch).abs() < 1e-12 && (t[2] - yaw).abs() < 1e-12,
        "{t:?}"
    );
}

/// Byte offset of `field` in the data of `topic` (after the 2-byte message id, as the
/// `rewrite` edit sees it), from the log's format definitions. Basic types only.
fn field_offset(bytes: &[u8], topic: &str, field: &str) -> usize {
    let mut pos = 16;
    while pos + 3 <= bytes.len() {
        let size = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]) as usize;
        let rec = &bytes[pos..pos + 3 + size];
        pos += 3 + size;
        if rec[2] != b'F' {
            continue;
        }
        let text = String::from_utf8_lossy(&rec[3..]).into_owned();
        let Some((name, fields)) = text.split_once(':') else {
            continue;
        };
        if name != topic {
            continue;
        }
        let mut off = 2;
        for f in fields.split(';').filter(|f| !f.is_empty()) {
            let (ty, fname) = f.split_once(' ').unwrap();
            let (base, n) = match ty.split_once('[') {
                Some((b, rest)) => (b, rest.trim_end_matches(']').parse::<usize>().unwrap()),
                None => (ty, 1),
            };
            if fname == field {
                return off;
            }
            let sz = match base {
                "int8_t" | "uint8_t" | "bool" | "char" => 1,
                "int16_t" | "uint16_t" => 2,
                "int32_t" | "uint32_t" | "float" => 4,
                "int64_t" | "uint64_t" | "double" => 8,
                other => panic!("nested type {other} in {topic}"),
            };
            off += sz * n;
        }
        panic!("{topic} has no field {field}");
    }
    panic!("no format for {topic}");
}

fn put_f32(rec: &mut [u8], off: usize, v: f32) {
    rec[off..off + 4].copy_from_slice(&v.to_le_bytes());
}

#[test]
fn airborne_without_a_land_detector_is_decided_by_evidence() {
    let (_, bytes) = sitl_bytes();
    let normal = import_ulog_bytes(Path::new("n.ulg"), &bytes, &ImportOptions::default()).unwrap();
    let no_land = rewrite(&bytes, |t, _, _| t != "vehicle_land_detected");
    let imp =
        import_ulog_bytes(Path::new("noland.ulg"), &no_land, &ImportOptions::default()).unwrap();
    let w = &imp.summary.warnings;
    assert!(
        w.iter()
            .any(|w| w.contains("airborne decided by the evidence rule")
                && w.contains("airspeed_validated.indicated_airspeed_m_s >= ")
                && w.contains("FW_AIRSPD_STALL")),
        "{w:?}"
    );
    let span =
        |s: &[ulog_import::SegmentSummary]| s.iter().map(|g| g.t_end - g.t_start).sum::<f64>();
    let (a, b) = (span(&normal.summary.segments), span(&imp.summary.segments));
    eprintln!(
        "land detector: {a:.1} s in {:?}; evidence: {b:.1} s in {:?}",
        normal
            .summary
            .segments
            .iter()
            .map(|s| (s.t_start, s.t_end))
            .collect::<Vec<_>>(),
        imp.summary
            .segments
            .iter()
            .map(|s| (s.t_start, s.t_end))
            .collect::<Vec<_>>()
    );
    // the flight is still a flight: within 10 % of what the land detector gave (the
    // evidence starts on the take-off roll and ends on the landing roll)
    assert!((b / a - 1.0).abs() < 0.10, "{a} s vs {b} s");
    let first = &normal.summary.segments[0];
    assert!(imp
        .summary
        .segments
        .iter()
        .any(|s| s.t_start <= first.t_start + 1.0 && s.t_end > first.t_start + 10.0));
}

#[test]
fn a_bench_run_without_a_land_detector_is_refused_with_the_evidence() {
    // The SITL flight made a bench test: no land detector; after arming, the attitude
    // rolled 84 deg and held, the position still (altitude fixed), indicated airspeed
    // 3 m/s, the motor as flown.
    let (_, bytes) = sitl_bytes();
    let q_off = field_offset(&bytes, "vehicle_attitude", "q");
    let lp: Vec<usize> = ["x", "y", "z", "vx", "vy", "vz"]
        .iter()
        .map(|f| field_offset(&bytes, "vehicle_local_position", f))
        .collect();
    let ias = field_offset(&bytes, "airspeed_validated", "indicated_airspeed_m_s");
    let tas = field_offset(&bytes, "airspeed_validated", "true_airspeed_m_s");
    let half = 84f32.to_radians() / 2.0;
    let bench = rewrite(&bytes, |t, _, rec| {
        match t {
            "vehicle_land_detected" => return false,
            "vehicle_attitude" => {
                for (k, v) in [half.cos(), half.sin(), 0.0, 0.0].into_iter().enumerate() {
                    put_f32(rec, q_off + 4 * k, v);
                }
            }
            "vehicle_local_position" => {
                for (k, &o) in lp.iter().enumerate() {
                    put_f32(rec, o, if k == 2 { -1.5 } else { 0.0 });
                }
            }
            "airspeed_validated" => {
                put_f32(rec, ias, 3.0);
                put_f32(rec, tas, 3.0);
            }
            _ => {}
        }
        true
    });
    let e = import_ulog_bytes(Path::new("bench.ulg"), &bench, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no airborne fixed-wing segment")
            && e.contains("evidence says it never flew")
            && e.contains("at most 3.0 m/s"),
        "{e}"
    );
    // with the airspeed as flown, the altitude and the attitude still refuse it
    let still = rewrite(&bytes, |t, _, rec| {
        match t {
            "vehicle_land_detected" => return false,
            "vehicle_attitude" => {
                for (k, v) in [half.cos(), half.sin(), 0.0, 0.0].into_iter().enumerate() {
                    put_f32(rec, q_off + 4 * k, v);
                }
            }
            "vehicle_local_position" => {
                put_f32(rec, lp[2], -1.5);
                put_f32(rec, lp[5], 0.0);
            }
            _ => {}
        }
        true
    });
    let e = import_ulog_bytes(Path::new("rig.ulg"), &still, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("altitude changes by 0.0 m") && e.contains("median |roll| 84 deg"),
        "{e}"
    );
}
