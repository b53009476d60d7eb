//! PX4 flight logs to 50 Hz ustar episodes.
//!
//! Two layers, as in pyulog:
//! - the file-format layer ([`source`]) reads a `.ulg` file or a folder of pyulog
//!   `ulog2csv` CSVs into plain topic tables (timestamps and the named fields this
//!   importer needs), plus parameters and a completeness report;
//! - the PX4-meaning layer ([`meaning`]) turns those tables into states, controls, wind
//!   and airborne fixed-wing segments, resampled onto one 50 Hz clock.
//!
//! [`import_path`] runs both and returns the episodes with an [`ImportSummary`].

use std::path::{Path, PathBuf};

use serde::Serialize;

pub mod meaning;
pub mod source;

pub use ustar_airframe::{AirframeFile, Allocation, ServoDef, SurfaceRole};

/// Which wind estimate becomes the episode's `wind_n`, `wind_e` (`wind_d` is always 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WindSource {
    /// EKF2 `wind` (else `wind_estimate`) if logged, else `airspeed_wind` from an airspeed
    /// sensor (`source` >= 1), else `airspeed_wind` sideslip-only (`source` 0), else zero
    /// wind with a warning. The default (evidence: ulog_import/README.md, "Wind source").
    Auto,
    /// `airspeed_wind`, whatever its `source` (sensor instance first, else sideslip-only):
    /// the source the paper used, and `auto` before issue 19.
    AirspeedWind,
    /// `airspeed_wind` instance whose `source` field says "airspeed sensor" (>= 1).
    AirspeedSensor,
    /// `airspeed_wind` instance whose `source` field is 0 (sideslip fusion only).
    SideslipOnly,
    /// EKF2 `wind` (PX4 >= 1.13), or `wind_estimate` in older logs.
    Ekf,
    /// Zero wind; no warning.
    Zero,
}

impl std::str::FromStr for WindSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(WindSource::Auto),
            "airspeed-wind" | "airspeed_wind" => Ok(WindSource::AirspeedWind),
            "airspeed-sensor" | "airspeed_sensor" => Ok(WindSource::AirspeedSensor),
            "sideslip" | "sideslip-only" | "sideslip_only" => Ok(WindSource::SideslipOnly),
            "ekf" => Ok(WindSource::Ekf),
            "zero" | "none" => Ok(WindSource::Zero),
            _ => Err(format!(
                "unknown wind source {s:?} (expected auto, airspeed-wind, airspeed-sensor, sideslip, ekf or zero)"
            )),
        }
    }
}

/// Settings of one import. Every field documents its default ([`Default`]).
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// Airframe file whose `[params]` take precedence over the log's parameters and whose
    /// `[[servo]]` / `[throttle]` tables override the layout (`docs/airframe-format.md`),
    /// parsed once with [`AirframeFile::read`]. Default `None` (use the log).
    pub airframe: Option<AirframeFile>,
    /// Wind estimate to use. Default [`WindSource::Auto`].
    pub wind_source: WindSource,
    /// A gap longer than this (seconds) in any required topic splits the flight there,
    /// and is reported. Default 0.5 s (25 samples at 50 Hz; the slowest required topic,
    /// `vehicle_local_position`, is logged at 10 Hz on real aircraft).
    pub gap_threshold_s: f64,
    /// Airborne segments shorter than this (seconds) are dropped with a warning.
    /// Default 2.0 s (100 samples).
    pub min_segment_s: f64,
    /// Longest time (seconds) a wind sample is held before it counts as a gap. Wind is
    /// logged at about 1 Hz on older logs. Default 5.0 s.
    pub wind_max_age_s: f64,
    /// Time (seconds) trimmed from each end of an airborne segment so that take-off roll
    /// and touch-down transients stay out. Default 0.0 s.
    pub trim_s: f64,
    /// `episode_id` of the first episode of this file; later ones count up. Default 0.
    pub first_episode_id: i64,
    /// Threads one import may use: with 2 or more, a very large file is read ahead on a
    /// second thread, the attitude, rate and position series are prepared on two, and
    /// the rows of the episodes are computed on several. The output does not depend on
    /// it. Default 2 (1 keeps everything on the calling thread, as when many logs are
    /// imported in parallel).
    pub threads: usize,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            airframe: None,
            wind_source: WindSource::Auto,
            gap_threshold_s: 0.5,
            min_segment_s: 2.0,
            wind_max_age_s: 5.0,
            trim_s: 0.0,
            first_episode_id: 0,
            threads: 2,
        }
    }
}

/// The result of importing one log.
#[derive(Debug, Clone)]
pub struct Imported {
    /// One episode per airborne fixed-wing segment, `split` = `real`, in time order.
    pub episodes: Vec<ustar_episode::Episode>,
    /// What was read and decided (written as the per-input summary JSON).
    pub summary: ImportSummary,
}

/// Topics that publish slowly by design (state changes, not streams): their long
/// intervals are not gaps in the flight data, so [`TopicSummary::gaps`] is 0 for them
/// (their `max_gap_s` is still reported). The one list; `ustar import`'s console uses it too.
pub const SLOW_TOPICS: [&str; 5] = [
    "vehicle_land_detected",
    "vehicle_status",
    "commander_state",
    "vehicle_control_mode",
    "actuator_armed",
];

/// Whether `topic` is one of [`SLOW_TOPICS`].
pub fn is_slow_topic(topic: &str) -> bool {
    SLOW_TOPICS.contains(&topic)
}

/// Rate, gaps and dropouts of one topic instance as read from the log.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicSummary {
    /// Topic name, e.g. `vehicle_attitude`.
    pub topic: String,
    /// Multi-instance id (0 for single-instance topics).
    pub instance: u8,
    /// Messages read.
    pub messages: usize,
    /// First and last timestamp, seconds on the log clock.
    pub t_first: f64,
    /// Last timestamp, seconds.
    pub t_last: f64,
    /// Mean rate over the span the topic covers, Hz.
    pub rate_hz: f64,
    /// Intervals between consecutive messages longer than the gap threshold; always 0 for
    /// the [`SLOW_TOPICS`], which publish on change.
    pub gaps: usize,
    /// Longest interval between consecutive messages, seconds.
    pub max_gap_s: f64,
    /// Messages whose timestamp is not after the previous one (reordered or duplicated).
    pub non_monotonic: usize,
}

/// The servo/motor-to-command mapping used, and where it came from.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ControlMappingSummary {
    /// `actuator_servos+actuator_motors` or `actuator_controls_0`.
    pub schema: String,
    /// `log parameters CA_SV_CS*`, `airframe file PATH`, or `fixed: control[0..3] = roll, pitch, yaw, throttle`.
    pub source: String,
    /// Per servo slot: its role name and torque shares (roll, pitch, yaw).
    pub servos: Vec<ServoSummary>,
    /// Rows elevator, aileron, rudder: the weights applied to servo slots
    /// (`ctrl = W * servo`), after sign conversion to the JSBSim convention.
    pub unmix: Vec<Vec<f64>>,
    /// The sign conventions applied.
    pub convention: String,
}

/// One servo slot of the mapping.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ServoSummary {
    /// Slot index in `actuator_servos.control[]`.
    pub slot: usize,
    /// Role (e.g. `elevator`, `left_elevon`).
    pub role: String,
    /// Roll, pitch, yaw torque shares.
    pub torque: [f64; 3],
}

/// The wind estimate used.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WindSummary {
    /// Topic used (`airspeed_wind`, `wind`, `wind_estimate`) or `none`.
    pub topic: String,
    /// Instance used.
    pub instance: Option<u8>,
    /// The `source` field of the chosen `airspeed_wind` instance, if any.
    pub source_field: Option<u8>,
    /// Why this one (what was asked for and what was available).
    pub reason: String,
}

/// Whether the whole file could be read.
#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum Completeness {
    /// Every byte was framed.
    Complete,
    /// Reading stopped at byte `at_byte` of `file_bytes`; data before it were used.
    Truncated {
        /// Offset of the first byte not used.
        at_byte: u64,
        /// File size.
        file_bytes: u64,
        /// What was wrong there.
        reason: String,
    },
}

/// One exported flight segment.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SegmentSummary {
    /// `episode_id` of the episode.
    pub episode_id: i64,
    /// First sample time, seconds (log clock).
    pub t_start: f64,
    /// Last sample time, seconds.
    pub t_end: f64,
    /// Samples (50 Hz rows).
    pub samples: usize,
    /// What ended it: `landed`, `gap in TOPIC`, `left fixed-wing mode`, `end of log`...
    pub ended_by: String,
}

/// Everything the importer read and decided for one input.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ImportSummary {
    /// The input path.
    pub input: PathBuf,
    /// `ulog` or `ulog2csv`.
    pub format: String,
    /// PX4 software version from the log (`ver_sw_release` decoded, or `ver_sw`), if any.
    pub px4_version: Option<String>,
    /// Vehicle classification used for the fixed-wing check.
    pub vehicle: String,
    /// Per topic instance read: rate, gaps, reordering.
    pub topics: Vec<TopicSummary>,
    /// Dropout records in the file (ULog `O` messages): count and total milliseconds.
    pub dropouts: usize,
    /// Total dropped milliseconds.
    pub dropout_ms: u64,
    /// Control mapping and its source.
    pub control_mapping: ControlMappingSummary,
    /// Wind source chosen.
    pub wind: WindSummary,
    /// Complete or truncated at byte N.
    pub completeness: Completeness,
    /// Exported segments.
    pub segments: Vec<SegmentSummary>,
    /// Everything partial, skipped or assumed, in words.
    pub warnings: Vec<String>,
}

/// Why a log could not be imported. Each variant names the file and, where it applies,
/// the topic and field.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// The file or folder could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not a ULog file and not a folder of ulog2csv CSVs.
    #[error("{path}: not a PX4 ULog file or ulog2csv folder: {reason}")]
    NotALog {
        /// The path.
        path: PathBuf,
        /// What was found instead.
        reason: String,
    },
    /// The ULog definitions section is unusable (nothing at all could be read).
    #[error("{path}: ULog header/definitions unreadable at byte {offset}: {reason}")]
    Format {
        /// The path.
        path: PathBuf,
        /// Byte offset of the problem.
        offset: u64,
        /// What was wrong.
        reason: String,
    },
    /// The vehicle is not a fixed-wing (or a VTOL that never flew as one).
    #[error("{path}: not a fixed-wing flight log: {reason}")]
    NotFixedWing {
        /// The path.
        path: PathBuf,
        /// The evidence (vehicle_type, is_vtol, MAV_TYPE, CA_AIRFRAME...).
        reason: String,
    },
    /// Topics the importer needs are absent.
    #[error("{path}: missing topic(s) {}: {why}", topics.join(", "))]
    MissingTopics {
        /// The path.
        path: PathBuf,
        /// Missing topic names (with alternatives as `a or b`).
        topics: Vec<String>,
        /// What they are needed for.
        why: String,
    },
    /// A topic is present but lacks a field the importer needs.
    #[error("{path}: topic `{topic}` has no field `{field}`")]
    MissingField {
        /// The path.
        path: PathBuf,
        /// Topic name.
        topic: String,
        /// Field name.
        field: String,
    },
    /// A CSV of a ulog2csv folder is malformed.
    #[error("{path}: topic `{topic}`: {reason}")]
    Csv {
        /// The CSV file.
        path: PathBuf,
        /// Topic of that file.
        topic: String,
        /// What was wrong (row, column).
        reason: String,
    },
    /// The control mapping is unusable (parameters or airframe file).
    #[error("{path}: control mapping: {reason}")]
    Mapping {
        /// The log or airframe file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// A consistency check inside the importer failed: a bug, to be reported with the log.
    #[error("{path}: internal error: {reason}")]
    Internal {
        /// The log.
        path: PathBuf,
        /// Which check failed.
        reason: String,
    },
    /// An explicit `--wind-source` (not `auto`) that the log cannot honour.
    #[error("{path}: wind source {requested} requested but not in the log ({available})")]
    WindSource {
        /// The log.
        path: PathBuf,
        /// The source asked for (`ekf`, `airspeed-wind`, ...).
        requested: String,
        /// The wind topics the log has.
        available: String,
    },
    /// Nothing airborne and fixed-wing long enough to export.
    #[error("{path}: no airborne fixed-wing segment to export: {reason}")]
    NoFlight {
        /// The path.
        path: PathBuf,
        /// Why (never airborne, too short, gaps...).
        reason: String,
    },
}

/// Imports one `.ulg` file or one folder of `ulog2csv` CSVs (see the module docs).
pub fn import_path(path: &Path, opts: &ImportOptions) -> Result<Imported, ImportError> {
    let airframe = opts.airframe.as_ref();
    let narrow = |params: &_| meaning::used_fields(path, params, airframe);
    let log = source::read_path_narrowed(
        path,
        &meaning::NEEDED_TOPICS,
        Some(&narrow),
        opts.threads > 1,
    )?;
    meaning::build(path, &log, airframe, opts)
}

/// Imports a ULog held in memory; `name` only labels errors and episodes. This is the
/// fuzz target's entry point, and the same path [`import_path`] takes for a `.ulg` file.
pub fn import_ulog_bytes(
    name: &Path,
    bytes: &[u8],
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    let airframe = opts.airframe.as_ref();
    let narrow = |params: &_| meaning::used_fields(name, params, airframe);
    let log =
        source::ulog::read_bytes_narrowed(name, bytes, &meaning::NEEDED_TOPICS, Some(&narrow))?;
    meaning::build(name, &log, airframe, opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same summary and the same episodes (NaN compared as text, through `Debug`).
    fn assert_same_import(a: &Imported, b: &Imported, what: &str) {
        assert_eq!(
            serde_json::to_string(&a.summary).unwrap(),
            serde_json::to_string(&b.summary).unwrap(),
            "{what}"
        );
        assert_eq!(
            format!("{:?}", a.episodes),
            format!("{:?}", b.episodes),
            "{what}"
        );
    }

    /// Decoding only the servo and motor fields the mapping uses must give the same
    /// episodes and summary as decoding every requested field.
    #[test]
    fn narrowed_decoding_gives_the_same_import_as_full_decoding() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/ulog");
        let opts = ImportOptions::default();
        for name in [
            "fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg",
            "fw_real_v1.11_f16rc_manual_actctl0.ulg",
        ] {
            let path = dir.join(name);
            let full = source::read_path(&path, &meaning::NEEDED_TOPICS).unwrap();
            let want = meaning::build(&path, &full, None, &opts).unwrap();
            let got = import_path(&path, &opts).unwrap();
            let bytes = std::fs::read(&path).unwrap();
            let mem = import_ulog_bytes(&path, &bytes, &opts).unwrap();
            for imp in [&got, &mem] {
                assert_same_import(imp, &want, name);
            }
        }
    }

    /// The narrowing keeps only the mapped servo slots and throttle motors.
    #[test]
    fn used_fields_follow_the_log_parameters() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/ulog/fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
        let full = source::read_path(&path, &meaning::NEEDED_TOPICS).unwrap();
        let used = meaning::used_fields(&path, &full.params, None);
        let servos = &used.iter().find(|u| u.0 == "actuator_servos").unwrap().1;
        let motors = &used.iter().find(|u| u.0 == "actuator_motors").unwrap().1;
        assert_eq!(servos, &["control[0]", "control[1]", "control[2]"]);
        assert_eq!(motors, &["control[0]"]);
        let narrowed = import_path(&path, &ImportOptions::default()).unwrap();
        assert!(!narrowed.episodes.is_empty());
        // Without CA_SV_CS_COUNT nothing is narrowed (build reports the missing mapping).
        assert!(meaning::used_fields(&path, &std::collections::BTreeMap::new(), None).is_empty());
    }

    fn test_log(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/ulog")
            .join(name)
    }

    /// Regression guard for the parallel 50 Hz assembly: computing the kept rows in any
    /// number of parts (cuts inside and between episodes, parts of several episodes)
    /// gives the same episodes, segment reasons and warnings as one part, with gaps
    /// and trims placing runs and cuts at every kind of boundary.
    #[test]
    fn assembly_cut_into_parts_gives_the_same_import_as_one_part() {
        let mut most_episodes = 0;
        for name in [
            "fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg",
            "fw_real_v1.11_f16rc_manual_actctl0.ulg",
        ] {
            let path = test_log(name);
            let log = source::read_path(&path, &meaning::NEEDED_TOPICS).unwrap();
            let variants = [
                ImportOptions::default(),
                // Hundreds of short runs (SITL) and ten (F16), most skipped as short.
                ImportOptions {
                    gap_threshold_s: 0.024,
                    min_segment_s: 0.0,
                    ..ImportOptions::default()
                },
                ImportOptions {
                    gap_threshold_s: 0.105,
                    min_segment_s: 0.2,
                    trim_s: 0.06,
                    ..ImportOptions::default()
                },
            ];
            for opts in &variants {
                let one = meaning::build_parts(&path, &log, None, opts, Some(1));
                for parts in [2, 3, 5, 7, 16, 61] {
                    let many = meaning::build_parts(&path, &log, None, opts, Some(parts));
                    match (&one, &many) {
                        (Ok(a), Ok(b)) => {
                            most_episodes = most_episodes.max(a.episodes.len());
                            assert_same_import(a, b, &format!("{name} {parts} parts {opts:?}"));
                        }
                        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
                        _ => panic!("{name} {parts} parts: one part and many disagree"),
                    }
                }
            }
        }
        assert!(
            most_episodes >= 100,
            "the variants must split flights ({most_episodes})"
        );
    }

    /// The read-ahead reader gives the same log as the windowed reader for chunk sizes
    /// that put chunk ends inside records, on whole and truncated files.
    #[test]
    fn read_ahead_gives_the_same_log_as_the_windowed_reader() {
        let dir = tempfile::tempdir().unwrap();
        let mut paths = Vec::new();
        for name in [
            "fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg",
            "fw_real_v1.11_f16rc_manual_actctl0.ulg",
            "mc_bench_v1.6dev_fmuv4pro_appended_multiple.ulg",
        ] {
            let path = test_log(name);
            let bytes = std::fs::read(&path).unwrap();
            let cut = dir.path().join(format!("cut_{name}"));
            std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5 + 7]).unwrap();
            paths.push(path);
            paths.push(cut);
        }
        let show = |l: &source::Log| {
            format!(
                "{:?} {:?} {:?} {:?} {:?} {:?} {} {}",
                l.topics,
                l.completeness,
                l.params,
                l.warnings,
                l.all_topics,
                l.info,
                l.dropouts,
                l.dropout_ms
            )
        };
        for path in &paths {
            let want = show(&source::ulog::read_file(path, &meaning::NEEDED_TOPICS).unwrap());
            for chunk in [65_536, 100_003, 1 << 20] {
                let got =
                    source::ulog::read_file_ahead_chunked(path, &meaning::NEEDED_TOPICS, chunk)
                        .unwrap();
                assert!(want == show(&got), "{} chunk {chunk}", path.display());
            }
        }
    }

    /// Local-position samples flagged invalid leave a gap, and an estimator reset splits
    /// the flight: no row interpolates across either (checked on the SITL log, as
    /// recorded and with a reset and an invalid stretch written into it).
    #[test]
    fn invalid_local_position_and_estimator_resets_split_flights() {
        let path = test_log("fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg");
        let log = source::read_path(&path, &meaning::NEEDED_TOPICS).unwrap();
        let opts = ImportOptions::default();
        // As recorded: the attitude reset at 13.43 s (heading realigned in the air) ends
        // the first 1.5 s of flight, which is too short to keep.
        let imp = meaning::build(&path, &log, None, &opts).unwrap();
        let s = &imp.summary;
        assert_eq!(s.segments.len(), 1);
        assert!(s.segments[0].t_start >= 13.43, "{}", s.segments[0].t_start);
        assert!(s.warnings.iter().any(|w| w.contains("shorter than")
            && w.contains(
                "estimator reset at 13.43 s (vehicle_attitude quat_reset_counter 1 -> 2)"
            )));

        let mut edited = log.clone();
        let lp = edited
            .topics
            .iter_mut()
            .find(|t| t.topic == "vehicle_local_position")
            .unwrap();
        let col = |td: &source::TopicData, n: &str| td.fields.iter().position(|f| f == n).unwrap();
        let (valid, counter) = (col(lp, "xy_valid"), col(lp, "xy_reset_counter"));
        let edit = |c: &mut source::Column, i: usize, f: &dyn Fn(f64) -> f64| match c {
            source::Column::F32(v) => v[i] = f(v[i] as f64) as f32,
            source::Column::F64(v) => v[i] = f(v[i]),
        };
        for i in 0..lp.len() {
            let t = lp.timestamp[i] as f64 / 1e6;
            if (100.0..101.5).contains(&t) {
                edit(&mut lp.columns[valid], i, &|_| 0.0);
            }
            if t >= 200.0 {
                edit(&mut lp.columns[counter], i, &|v| v + 1.0);
            }
        }
        let imp = meaning::build(&path, &edited, None, &opts).unwrap();
        let s = &imp.summary;
        assert_eq!(s.segments.len(), 3, "{:?}", s.segments);
        let (a, b) = (&s.segments[0], &s.segments[1]);
        assert!(
            a.t_end < 100.0 && a.ended_by.starts_with("gap of 1.5"),
            "{a:?}"
        );
        assert!(a.ended_by.contains("vehicle_local_position"), "{a:?}");
        assert!(b.t_start > 101.4 && b.t_end < 200.0, "{b:?}");
        assert!(
            b.ended_by.starts_with("estimator reset at 200.0")
                && b.ended_by.contains("xy_reset_counter 4 -> 5"),
            "{b:?}"
        );
        assert!(s.segments[2].t_start >= 200.0);
        assert!(s.warnings.iter().any(|w| w.contains("flagged invalid")));
        // No row of any episode lies in the invalid stretch or spans the reset.
        for ep in &imp.episodes {
            assert!(ep.t.iter().all(|&t| !(100.0..101.5).contains(&t)));
            assert!(ep.t.first().unwrap() >= &200.0 || ep.t.last().unwrap() < &200.0);
        }

        // A log without the flags and counters (older PX4) is read as before.
        let mut old = log.clone();
        for t in old.topics.iter_mut() {
            let keep: Vec<bool> = t
                .fields
                .iter()
                .map(|f| !f.ends_with("_valid") && !f.ends_with("reset_counter"))
                .collect();
            let mut k = keep.iter();
            t.fields.retain(|_| *k.next().unwrap());
            let mut k = keep.iter();
            t.columns.retain(|_| *k.next().unwrap());
        }
        let imp = meaning::build(&path, &old, None, &opts).unwrap();
        // Before the 13.43 s reset; EKF2 `wind` (auto's wind) starts at 12.09 s.
        assert!(imp.summary.segments[0].t_start < 12.5);
        assert!(!imp
            .summary
            .warnings
            .iter()
            .any(|w| w.contains("reset") || w.contains("invalid")));
    }
}
