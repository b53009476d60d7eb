//! The PX4-meaning layer: topic tables from [`crate::source`] become 50 Hz episodes of
//! the shared format (`docs/data-format.md`).
//!
//! - State: `vehicle_attitude.q` (slerp) to phi, theta, psi; `vehicle_angular_velocity.xyz`
//!   (the nearest sample, as the shadow takes MAVLink's) to p, q, r; `vehicle_local_position` x, y, z, vx, vy, vz (linear) to pn, pe,
//!   pd and, rotated with the attitude, body u, v, w (ground-relative).
//! - Controls (hold): `actuator_servos` unmixed with the effectiveness matrix of the
//!   log's `CA_SV_CS*` parameters or an airframe file, throttle from `actuator_motors`;
//!   or `actuator_controls_0` (`_1` on a VTOL) in older logs. PX4 commands are torque
//!   demands in FRD (positive pitch = nose up, positive yaw = nose right); the episode
//!   uses the JSBSim c172x convention, so `ctrl_elevator = -pitch`,
//!   `ctrl_aileron = +roll`, `ctrl_rudder = -yaw`.
//! - Wind (linear): `airspeed_wind` (instance chosen by its `source` field), `wind`,
//!   `wind_estimate`; `wind_d` = 0.
//! - Segments: rows where the vehicle is armed, not landed (`vehicle_land_detected`) and
//!   in fixed-wing mode (`vehicle_status`), and every signal is present without a gap
//!   longer than the threshold. Each run becomes one episode. Local-position samples
//!   flagged invalid (`xy_valid`, `z_valid`, `v_xy_valid`, `v_z_valid`) are dropped, and no
//!   row interpolates across an estimator reset (`vehicle_attitude.quat_reset_counter`,
//!   the `vehicle_local_position` reset counters), so a flight splits at each reset.
//!
//! `t` is the log clock (`timestamp` µs / 1e6) on multiples of 0.02 s.
//!
//! Modules, in the order an import uses them: `vehicle` (is it a fixed-wing, when is it
//! airborne), `resets` and `series` (the state signals), `controls`, `wind`, `rows` (the
//! 50 Hz grid and its two passes) and `summary`.

use std::path::Path;

use crate::source::{Log, TopicRequest};
use crate::{ImportError, ImportOptions, Imported};
use ustar_airframe::AirframeFile;

mod controls;
mod resets;
mod rows;
mod series;
mod summary;
mod vehicle;
mod wind;

pub(crate) use controls::used_fields;
pub use controls::CONVENTION;
use controls::{MOTOR_FIELDS, SERVO_FIELDS};
use wind::WIND_FIELDS;

/// Every topic and field the meaning layer reads.
pub const NEEDED_TOPICS: [TopicRequest; 13] = [
    TopicRequest {
        topic: "vehicle_attitude",
        fields: &["q[0]", "q[1]", "q[2]", "q[3]", "quat_reset_counter"],
    },
    TopicRequest {
        topic: "vehicle_angular_velocity",
        fields: &["xyz[0]", "xyz[1]", "xyz[2]"],
    },
    TopicRequest {
        topic: "vehicle_local_position",
        fields: &[
            "x",
            "y",
            "z",
            "vx",
            "vy",
            "vz",
            "xy_valid",
            "z_valid",
            "v_xy_valid",
            "v_z_valid",
            "xy_reset_counter",
            "z_reset_counter",
            "vxy_reset_counter",
            "vz_reset_counter",
            "heading_reset_counter",
        ],
    },
    TopicRequest {
        topic: "vehicle_status",
        fields: &[
            "vehicle_type",
            "is_vtol",
            "in_transition_mode",
            "is_rotary_wing",
            "arming_state",
            "nav_state",
        ],
    },
    TopicRequest {
        topic: "vehicle_land_detected",
        fields: &["landed"],
    },
    TopicRequest {
        topic: "actuator_servos",
        fields: SERVO_FIELDS,
    },
    TopicRequest {
        topic: "actuator_motors",
        fields: &MOTOR_FIELDS,
    },
    TopicRequest {
        topic: "actuator_controls_0",
        fields: &["control[0]", "control[1]", "control[2]", "control[3]"],
    },
    TopicRequest {
        topic: "actuator_controls_1",
        fields: &["control[0]", "control[1]", "control[2]", "control[3]"],
    },
    TopicRequest {
        topic: "airspeed_wind",
        fields: &WIND_FIELDS,
    },
    TopicRequest {
        topic: "wind",
        fields: &WIND_FIELDS,
    },
    TopicRequest {
        topic: "wind_estimate",
        fields: &WIND_FIELDS,
    },
    TopicRequest {
        topic: "airspeed_validated",
        fields: &["indicated_airspeed_m_s", "true_airspeed_m_s"],
    },
];

/// Runs the meaning layer on a read log.
pub fn build(
    path: &Path,
    log: &Log,
    airframe: Option<&AirframeFile>,
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    build_parts(path, log, airframe, opts, None)
}

/// [`build`] with the rows computed in exactly `parts` parts when given (tests of the
/// split), else in as many as [`ImportOptions::threads`] and the row count allow.
pub(crate) fn build_parts(
    path: &Path,
    log: &Log,
    airframe: Option<&AirframeFile>,
    opts: &ImportOptions,
    parts: Option<usize>,
) -> Result<Imported, ImportError> {
    if !(opts.gap_threshold_s > 0.0 && opts.gap_threshold_s.is_finite()) {
        return Err(ImportError::Mapping {
            path: path.into(),
            reason: format!("gap threshold {} s must be positive", opts.gap_threshold_s),
        });
    }
    let gap = opts.gap_threshold_s;
    let mut warnings = summary::log_warnings(log);
    let vehicle = vehicle::classify(log, &mut warnings)?;
    let topics = required_topics(path, log)?;

    // The signals: state, controls, wind, landed and arming state.
    let counters = resets::Counters::of(topics.att, topics.lp);
    let state = rows::State::new(log, topics, &counters, opts, &mut warnings)?;
    let ctl = controls::controls(log, airframe, vehicle.is_vtol, &mut warnings)?;
    let (wind_td, wind_summary) = wind::choose_wind(path, log, opts.wind_source, &mut warnings)?;
    let wind = wind::wind_series(log, wind_td)?;
    let (land, armed) = vehicle::land_and_arming(log, &mut warnings);
    let evidence = vehicle::airborne_evidence(log, land.as_ref(), gap);
    let src = rows::Sources {
        state,
        ctl,
        wind: wind.zip(wind_td),
        land,
        armed,
        fw: vehicle.series,
        evidence,
        gap,
        wind_gap: opts.wind_max_age_s.max(gap),
    };

    // The 50 Hz grid; pass 1: the usable runs, those long enough kept as episodes.
    let grid = rows::Grid::new(log, &src);
    let runs = rows::usable_runs(&src, &grid);
    let runs = rows::airborne_by_evidence(path, &src, &grid, runs, &mut warnings)?;
    let mut kept = rows::keep(path, log, &grid, runs, opts, &mut warnings)?;
    // Pass 2: the rows' values, in parallel.
    rows::fill(path, &src, &grid, &mut kept, parts, opts.threads)?;

    warnings.extend(summary::param_change_warning(log));
    let decided = summary::Decided {
        vehicle: vehicle.description,
        control_mapping: src.ctl.summary,
        wind: wind_summary,
        segments: kept.segments,
        warnings,
    };
    Ok(Imported {
        episodes: kept.episodes,
        summary: summary::summary(path, log, gap, decided),
    })
}

/// The state topics; every missing required topic reported at once (attitude, angular
/// rate, local position, controls, and the landed or arming state).
fn required_topics<'a>(path: &Path, log: &'a Log) -> Result<rows::StateTopics<'a>, ImportError> {
    let mut missing = Vec::new();
    for t in [
        "vehicle_attitude",
        "vehicle_angular_velocity",
        "vehicle_local_position",
    ] {
        if log.first(t).is_none() {
            missing.push(t.to_string());
        }
    }
    let has_servo = log.first("actuator_servos").is_some();
    if !has_servo
        && log.first("actuator_controls_0").is_none()
        && log.first("actuator_controls_1").is_none()
    {
        missing
            .push("actuator_servos + actuator_motors (PX4 >= 1.13) or actuator_controls_0".into());
    }
    if log.first("vehicle_land_detected").is_none()
        && log
            .first("vehicle_status")
            .and_then(|s| s.column("arming_state"))
            .is_none()
    {
        missing.push("vehicle_land_detected".into());
    }
    match (
        log.first("vehicle_attitude"),
        log.first("vehicle_angular_velocity"),
        log.first("vehicle_local_position"),
    ) {
        (Some(att), Some(av), Some(lp)) if missing.is_empty() => {
            Ok(rows::StateTopics { att, av, lp })
        }
        _ => Err(ImportError::MissingTopics {
            path: path.into(),
            topics: missing,
            why: format!(
                "attitude, angular rate, local position, controls and the landed state are needed for the episode{}",
                summary::truncation_note(log)
            ),
        }),
    }
}
