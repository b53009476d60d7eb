//! Every fixture log: fixed-wing logs import, the others are refused with a reason, and
//! the episodes obey the shared format (`docs/data-format.md`).

mod common;

use std::path::Path;

use ulog_import::{import_path, Completeness, ImportError, ImportOptions, WindSource};
use ustar_episode::{read_episodes, write_episodes, ReadOptions, DT};

fn fixed_wing_logs() -> Vec<std::path::PathBuf> {
    let mut v = vec![common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg")];
    v.extend(common::sitl_logs());
    v
}

#[test]
fn every_fixed_wing_log_imports_into_valid_episodes() {
    for p in fixed_wing_logs() {
        let imp = import_path(&p, &ImportOptions::default())
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(!imp.episodes.is_empty(), "{}", p.display());
        assert_eq!(imp.summary.completeness, Completeness::Complete);
        assert_eq!(imp.summary.segments.len(), imp.episodes.len());
        for ep in &imp.episodes {
            assert_eq!(ep.split, "real");
            for w in ep.t.windows(2) {
                assert!(
                    (w[1] - w[0] - DT).abs() < 1e-6,
                    "{}: step {} -> {}",
                    p.display(),
                    w[0],
                    w[1]
                );
            }
            // t on the log clock, on multiples of DT
            assert!(ep
                .t
                .iter()
                .all(|t| ((t / DT).round() * DT - t).abs() < 1e-9));
            for (i, s) in ep.state.iter().enumerate() {
                assert!(s.iter().all(|x| x.is_finite()));
                assert!(s[6] > -std::f64::consts::PI && s[6] <= std::f64::consts::PI);
                assert!(s[8] > -std::f64::consts::PI && s[8] <= std::f64::consts::PI);
                let c = ep.controls[i];
                assert!(
                    c[..3].iter().all(|x| (-1.0..=1.0).contains(x)) && (0.0..=1.0).contains(&c[3])
                );
                assert_eq!(ep.wind[i][2], 0.0);
                assert_eq!(ep.obs_mask[i], 0);
            }
            assert!(ep.obs.is_empty(), "an imported flight has no observations");
        }
        // The episodes written and read back through the shared format are identical.
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("e.csv");
        write_episodes(&f, &imp.episodes).unwrap();
        let back = read_episodes(&f, &ReadOptions::default()).unwrap();
        assert!(back.warnings.is_empty(), "{:?}", back.warnings);
        assert_eq!(back.episodes.len(), imp.episodes.len());
        for (a, b) in back.episodes.iter().zip(&imp.episodes) {
            assert_eq!(a.t, b.t);
            assert_eq!(a.state, b.state);
            assert_eq!(a.controls, b.controls);
        }
        println!(
            "{}: {} episode(s), {} rows, wind {}",
            p.file_name().unwrap().to_string_lossy(),
            imp.episodes.len(),
            imp.episodes.iter().map(|e| e.len()).sum::<usize>(),
            imp.summary.wind.reason
        );
    }
}

#[test]
fn sitl_flight_is_one_airborne_segment_between_takeoff_and_landing() {
    let p = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let imp = import_path(&p, &ImportOptions::default()).unwrap();
    assert_eq!(imp.episodes.len(), 1);
    let ep = &imp.episodes[0];
    let s = &imp.summary;
    // Land detector: takeoff about 1.5 s after arming (~10 s); landing before the end.
    assert!(ep.t[0] > 9.0 && ep.t[0] < 16.0, "starts {}", ep.t[0]);
    assert!(ep.len() as f64 * DT > 280.0, "{} s", ep.len() as f64 * DT);
    // SIH airplane cruises at 12-15 m/s true airspeed; the ground speed is along body x.
    let mean_u = ep.state.iter().map(|s| s[0]).sum::<f64>() / ep.len() as f64;
    assert!(mean_u > 9.0 && mean_u < 17.0, "mean u {mean_u}");
    let max_alt = ep.state.iter().map(|s| -s[11]).fold(f64::MIN, f64::max);
    assert!(max_alt > 60.0 && max_alt < 90.0, "max altitude {max_alt}");
    assert_eq!(s.control_mapping.schema, "actuator_servos+actuator_motors");
    assert!(s.control_mapping.source.contains("log parameters"));
    assert_eq!(s.px4_version.as_deref(), Some("v1.16.0"));
    // The wind patch blows N -3, E +2 m/s; auto takes EKF2 `wind` (PROVENANCE: -3.00, +2.13).
    let mid = &ep.wind[ep.len() / 4..3 * ep.len() / 4];
    let wn = mid.iter().map(|w| w[0]).sum::<f64>() / mid.len() as f64;
    let we = mid.iter().map(|w| w[1]).sum::<f64>() / mid.len() as f64;
    assert!(
        (wn + 3.0).abs() < 0.5 && (we - 2.0).abs() < 0.5,
        "wind {wn} {we}"
    );
    assert_eq!(s.wind.topic, "wind");
    assert!(s.wind.reason.contains("auto"), "{}", s.wind.reason);
    // Topic summary: the 100 Hz topics read as 100 Hz, with no gaps.
    let servo = s
        .topics
        .iter()
        .find(|t| t.topic == "actuator_servos")
        .unwrap();
    assert!(
        (servo.rate_hz - 100.0).abs() < 1.0 && servo.gaps == 0,
        "{servo:?}"
    );
    let json = serde_json::to_string(s).unwrap();
    assert!(json.contains("\"completeness\":{\"status\":\"complete\"}"));
}

#[test]
fn wind_source_choice_is_applied_and_reported() {
    let p = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let ekf = import_path(
        &p,
        &ImportOptions {
            wind_source: WindSource::Ekf,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(ekf.summary.wind.topic, "wind");
    let zero = import_path(
        &p,
        &ImportOptions {
            wind_source: WindSource::Zero,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(zero.episodes[0].wind.iter().all(|w| *w == [0.0; 3]));
    // EKF2 `wind` averages N -3.00, E +2.13 m/s in flight (PROVENANCE).
    let ep = &ekf.episodes[0];
    let mid = &ep.wind[ep.len() / 4..3 * ep.len() / 4];
    let wn = mid.iter().map(|w| w[0]).sum::<f64>() / mid.len() as f64;
    assert!((wn + 3.0).abs() < 0.5, "EKF wind north {wn}");
}

#[test]
fn explicit_wind_source_that_cannot_be_honoured_is_an_error() {
    // This log has only a sideslip-only airspeed_wind: asking for the sensor one is refused,
    // naming the source and the log (no quiet fallback).
    let p = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let err = import_path(
        &p,
        &ImportOptions {
            wind_source: WindSource::AirspeedSensor,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(err, ImportError::WindSource { .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("airspeed-sensor"), "{msg}");
    assert!(msg.contains("mission_03_windpatch"), "{msg}");
    // The old-schema F-16 log has only wind_estimate: airspeed-wind cannot be honoured.
    let f16 = common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg");
    let err = import_path(
        &f16,
        &ImportOptions {
            wind_source: WindSource::AirspeedWind,
            ..Default::default()
        },
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("airspeed-wind") && msg.contains("f16rc"),
        "{msg}"
    );
}

#[test]
fn auto_wind_prefers_ekf_wind() {
    // Evidence (ulog_import/README.md, scripts/wind-source-evidence.py): EKF2 `wind` is
    // nearer the SIH truth than airspeed_wind on every SITL log; auto takes it and says so.
    let p = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let auto = import_path(&p, &ImportOptions::default()).unwrap();
    assert_eq!(auto.summary.wind.topic, "wind");
    assert!(
        auto.summary.wind.reason.contains("auto") && auto.summary.wind.reason.contains("EKF2 wind"),
        "{}",
        auto.summary.wind.reason
    );
    // The paper's source stays selectable by name.
    let aw = import_path(
        &p,
        &ImportOptions {
            wind_source: WindSource::AirspeedWind,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(aw.summary.wind.topic, "airspeed_wind");
    assert_eq!(aw.summary.wind.source_field, Some(0));
    assert_eq!(
        "airspeed_wind".parse::<WindSource>(),
        Ok(WindSource::AirspeedWind)
    );
}

#[test]
fn slow_topics_are_not_counted_as_gaps() {
    // vehicle_land_detected publishes on change (1 s apart on the SIH logs): its long
    // intervals are reported in max_gap_s but are no gaps.
    let p = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let imp = import_path(&p, &ImportOptions::default()).unwrap();
    let slow: Vec<_> = imp
        .summary
        .topics
        .iter()
        .filter(|t| ulog_import::is_slow_topic(&t.topic))
        .collect();
    assert!(slow.iter().any(|t| t.max_gap_s > 0.5), "{slow:?}");
    assert!(slow.iter().all(|t| t.gaps == 0), "{slow:?}");
    assert!(ulog_import::SLOW_TOPICS.contains(&"vehicle_status"));
}

#[test]
fn ended_by_names_the_last_sample_and_the_last_grid_row() {
    // mission_03: actuator_motors' last sample is 316.452 s, after the last 50 Hz row
    // (316.44 s), which is where the segment ends; the text says both.
    let p = common::fixture("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
    let imp = import_path(&p, &ImportOptions::default()).unwrap();
    let seg = &imp.summary.segments[0];
    assert_eq!(
        seg.ended_by,
        "actuator_motors 0 ends: last sample at 316.452 s, beyond the last 50 Hz row 316.44 s"
    );
    assert!((seg.t_end - 316.44).abs() < 1e-9, "{seg:?}");
    assert!(seg.ended_by.contains(&format!("row {:.2} s", seg.t_end)));
}

#[test]
fn old_schema_real_flight_uses_actuator_controls_0_and_wind_estimate() {
    let p = common::fixture("fw_real_v1.11_f16rc_manual_actctl0.ulg");
    let imp = import_path(&p, &ImportOptions::default()).unwrap();
    let s = &imp.summary;
    assert_eq!(s.control_mapping.schema, "actuator_controls_0");
    assert_eq!(s.wind.topic, "wind_estimate");
    assert_eq!(s.px4_version.as_deref(), Some("v1.11.3"));
    // Takeoff at 52.5 s after log start (PROVENANCE); still in the air when the log stops.
    let ep = &imp.episodes[0];
    assert!(
        ep.len() as f64 * DT > 5.0 && ep.len() as f64 * DT < 9.0,
        "{} rows",
        ep.len()
    );
    assert_eq!(s.segments[0].ended_by, "end of log");
    // Pitch command reaches +1 (nose up) in PX4 terms: -1 in ours.
    let min_el = ep.controls.iter().map(|c| c[0]).fold(f64::MAX, f64::min);
    assert!(min_el < -0.95, "min elevator {min_el}");
}

fn refusal(p: &Path) -> ImportError {
    match import_path(p, &ImportOptions::default()) {
        Ok(imp) => panic!(
            "{} imported {} episodes but must be refused",
            p.display(),
            imp.episodes.len()
        ),
        Err(e) => e,
    }
}

#[test]
fn multicopter_logs_are_refused_with_the_reason() {
    for name in [
        "mc_real_v1.15_fmuv6c_actuator_motors.ulg",
        "mc_sitl_v1.15dev_actuator_motors_events.ulg",
        "mc_sitl_v1.13dev_tagged_default_params.ulg",
        "mc_bench_v1.6dev_fmuv4pro_appended_multiple.ulg",
        "mc_bench_old_auavx21_unordered.ulg",
    ] {
        let p = common::fixture(name);
        let e = refusal(&p);
        let msg = e.to_string();
        assert!(matches!(e, ImportError::NotFixedWing { .. }), "{msg}");
        assert!(msg.contains(name), "names the file: {msg}");
        assert!(
            msg.contains("multicopter") && msg.contains("MAV_TYPE 2 (quadrotor)"),
            "{msg}"
        );
        assert!(msg.contains("vehicle_status."), "gives the evidence: {msg}");
        println!("{msg}");
    }
}

#[test]
fn vtol_that_never_flew_fixed_wing_is_refused() {
    let e = refusal(&common::fixture(
        "vtol_real_v1.11_cubeorange_ground_actctl01.ulg",
    ));
    let msg = e.to_string();
    assert!(
        msg.contains("VTOL that never flew in fixed-wing mode") && msg.contains("MAV_TYPE 22"),
        "{msg}"
    );
}

#[test]
fn trimmed_v117_log_names_its_missing_topics() {
    let e = refusal(&common::fixture(
        "fw_real_v1.17rc_flyingwing_trimmed5topics.ulg",
    ));
    let msg = e.to_string();
    match &e {
        ImportError::MissingTopics { topics, .. } => {
            assert!(topics.iter().any(|t| t == "vehicle_attitude"), "{topics:?}");
            assert!(
                topics.iter().any(|t| t == "vehicle_angular_velocity"),
                "{topics:?}"
            );
            assert!(
                topics
                    .iter()
                    .any(|t| t.contains("actuator_servos") && t.contains("actuator_controls_0")),
                "{topics:?}"
            );
            // vehicle_local_position is in the trimmed log and must not be listed.
            assert!(
                !topics.iter().any(|t| t == "vehicle_local_position"),
                "{topics:?}"
            );
        }
        other => panic!("expected MissingTopics, got {other}"),
    }
    println!("{msg}");
}

#[test]
fn not_a_log_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("notes.ulg");
    std::fs::write(&p, b"this is not a ULog file at all").unwrap();
    let msg = import_path(&p, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("notes.ulg") && msg.contains("magic"), "{msg}");
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let msg = import_path(&empty, &ImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("no `<log>_<topic>_<instance>.csv` files"),
        "{msg}"
    );
}
