//! The control commands: which servo slots and motors the control mapping reads, and
//! how their raw samples become the episode's elevator, aileron, rudder and throttle.
//!
//! With `actuator_servos` (PX4 >= 1.13) the servo commands are unmixed by the one rule of
//! the `ustar-airframe` crate (shared with `ustar shadow`): PX4's allocation inverted with
//! the log's `CA_SV_CS*` parameters, or an airframe file over them ([`AirframeFile`]); the
//! throttle is the mean of the forward `actuator_motors` slots. Older logs give roll,
//! pitch, yaw and throttle directly in `actuator_controls_0` (`_1` on a VTOL). Either
//! way the PX4 torque commands are turned into the JSBSim convention ([`CONVENTION`]).

use std::collections::BTreeMap;
use std::path::Path;

use ustar_airframe::{AirframeError, AirframeFile, Allocation, Unmix, MAX_MOTORS, MAX_SERVOS};

use super::series::{all_finite, columns, missing_field, Series};
use super::summary::truncation_note;
use crate::source::{Log, LogFormat, Values};
use crate::{ControlMappingSummary, ImportError, ServoSummary};

/// Where the layout comes from when the log's own parameters give it.
const LOG_SOURCE: &str = "log parameters CA_SV_CS*, CA_ROTOR*";

/// The layout from the log's parameters, with the airframe file over them when given;
/// `None` when neither gives `CA_SV_CS_COUNT` nor a servo list.
fn allocation(
    path: &Path,
    params: &BTreeMap<String, f64>,
    over: Option<&AirframeFile>,
) -> Result<Option<Allocation>, ImportError> {
    let a = match over {
        Some(f) => f.allocation(params, LOG_SOURCE),
        None => Allocation::from_params(params, LOG_SOURCE),
    };
    a.map_err(|e| ImportError::Mapping {
        path: match &e {
            AirframeError::Mapping(_) => path.to_path_buf(),
            AirframeError::Io { path, .. } | AirframeError::Format { path, .. } => path.clone(),
        },
        reason: match e {
            AirframeError::Mapping(r) => r,
            other => other.to_string(),
        },
    })
}

/// `actuator_motors.control[i]`, i < [`MAX_MOTORS`]; the first [`MAX_SERVOS`] name the
/// `actuator_servos` slots too.
pub(super) const MOTOR_FIELDS: [&str; MAX_MOTORS] = [
    "control[0]",
    "control[1]",
    "control[2]",
    "control[3]",
    "control[4]",
    "control[5]",
    "control[6]",
    "control[7]",
    "control[8]",
    "control[9]",
    "control[10]",
    "control[11]",
];
/// `actuator_servos.control[i]`, i < [`MAX_SERVOS`].
pub(super) const SERVO_FIELDS: &[&str] = MOTOR_FIELDS.split_at(MAX_SERVOS).0;

/// The `actuator_servos` and `actuator_motors` fields the control mapping will read,
/// given the log's initial parameters and the airframe override: the servo slots with a
/// torque share and the throttle motors. Empty (decode everything) when the mapping
/// cannot be made from these, so that [`super::build`] reports the same error as without it.
pub(crate) fn used_fields(
    path: &Path,
    params: &BTreeMap<String, f64>,
    over: Option<&AirframeFile>,
) -> Vec<(&'static str, Vec<&'static str>)> {
    let Ok(Some(a)) = allocation(path, params, over) else {
        return Vec::new();
    };
    let u = a.unmix();
    let servos = u.used.iter().map(|&s| SERVO_FIELDS[s]).collect();
    let motors = u.motors.iter().map(|&m| MOTOR_FIELDS[m]).collect();
    vec![("actuator_servos", servos), ("actuator_motors", motors)]
}

/// The sign conventions, as written into the summary.
pub const CONVENTION: &str =
    "PX4 torque commands (FRD: +roll = right wing down, +pitch = nose up, +yaw = nose right) \
to JSBSim c172x: ctrl_elevator = -pitch (+ = nose down), ctrl_aileron = +roll (+ = roll right), \
ctrl_rudder = -yaw (+ = nose left), each clamped to [-1, 1]; ctrl_throttle in [0, 1]";

/// The control topics at their own sample times, with the map from one raw sample to
/// the episode convention (applied only at the samples the grid holds).
pub(super) struct Controls<'a> {
    /// Raw samples of the surface commands (servo slots or actuator_controls).
    pub(super) surf: Series<'a>,
    /// Raw samples of the throttle (motor slots, or the same topic as `surf`).
    pub(super) thr: Series<'a>,
    mix: Mix,
    /// `surf`'s topic and instance, naming it when a gap ends a segment.
    pub(super) surf_topic: String,
    /// `thr`'s topic and instance.
    pub(super) thr_topic: String,
    /// The mapping as written into the summary.
    pub(super) summary: ControlMappingSummary,
}

/// How raw control samples become `[elevator, aileron, rudder]` and throttle.
enum Mix {
    /// The shared unmixing; column j of `surf` is slot `used[j]`, of `thr` motor `motors[j]`.
    Servo(Box<Unmix>),
    /// actuator_controls: elevator = -control[1], aileron = control[0],
    /// rudder = -control[2], throttle = control[3].
    Legacy,
}

impl Controls<'_> {
    /// Elevator, aileron, rudder from surface sample `i`.
    pub(super) fn surfaces(&self, i: usize) -> [f64; 3] {
        let v = &self.surf.v;
        match &self.mix {
            Mix::Servo(u) => u.surfaces(|j| v[j].get(i)),
            Mix::Legacy => [
                (-v[1].get(i)).clamp(-1.0, 1.0),
                v[0].get(i).clamp(-1.0, 1.0),
                (-v[2].get(i)).clamp(-1.0, 1.0),
            ],
        }
    }

    /// Throttle from throttle sample `i`.
    pub(super) fn throttle(&self, i: usize) -> f64 {
        let v = &self.thr.v;
        match &self.mix {
            Mix::Servo(u) => u.throttle(|j| v[j].get(i)),
            Mix::Legacy => v[3].get(i).clamp(0.0, 1.0),
        }
    }
}

/// The control series and their mapping: `actuator_servos` with the airframe `over`
/// or the log's `CA_SV_CS*` parameters, else `actuator_controls_0` (`_1` on a VTOL,
/// `is_vtol`). Warns when an axis has no servo or the airframe file goes unused.
pub(super) fn controls<'a>(
    log: &'a Log,
    over: Option<&AirframeFile>,
    is_vtol: bool,
    warnings: &mut Vec<String>,
) -> Result<Controls<'a>, ImportError> {
    if let Some(servos) = log.first("actuator_servos") {
        let af = allocation(&log.path, &log.params, over)?.ok_or_else(|| ImportError::Mapping {
            path: log.path.clone(),
            reason: match log.format {
                LogFormat::Ulog2Csv => "actuator_servos is present but the folder has no parameters (CA_SV_CS*); add pyulog's `ulog_params` output as `<log>_params.csv` or pass an airframe file".into(),
                LogFormat::Ulog => "actuator_servos is present but the log has no CA_SV_CS_COUNT parameter; pass an airframe file".into(),
            },
        })?;
        let motors = log
            .first("actuator_motors")
            .ok_or_else(|| ImportError::MissingTopics {
                path: log.path.clone(),
                topics: vec!["actuator_motors".into()],
                why: format!(
                    "the throttle comes from actuator_motors when actuator_servos is used{}",
                    truncation_note(log)
                ),
            })?;
        for axis in af.missing_axes() {
            warnings.push(format!(
                "{}: no servo makes {axis} torque; that command is 0",
                af.source
            ));
        }
        let unmix = af.unmix();
        let cols = unmix
            .used
            .iter()
            .map(|&s| {
                servos
                    .column(SERVO_FIELDS[s])
                    .ok_or_else(|| missing_field(log, "actuator_servos", SERVO_FIELDS[s]))
            })
            .collect::<Result<Vec<Values>, _>>()?;
        let surf = Series::from_topic(servos, &cols, all_finite);
        let mcols: Vec<Values> = unmix
            .motors
            .iter()
            .map(|&m| {
                motors
                    .column(MOTOR_FIELDS[m])
                    .ok_or_else(|| missing_field(log, "actuator_motors", MOTOR_FIELDS[m]))
            })
            .collect::<Result<_, _>>()?;
        let thr = Series::from_topic(motors, &mcols, all_finite);
        let servo_sum = af
            .servos
            .iter()
            .map(|d| ServoSummary {
                slot: d.slot,
                role: d.role.name().into(),
                torque: d.torque,
            })
            .collect();
        let summary = ControlMappingSummary {
            schema: "actuator_servos+actuator_motors".into(),
            source: format!(
                "{}; throttle = mean of actuator_motors control{:?}",
                af.source, af.throttle_motors
            ),
            servos: servo_sum,
            unmix: unmix.rows.iter().map(|r| r.to_vec()).collect(),
            convention: CONVENTION.into(),
        };
        return Ok(Controls {
            surf,
            thr,
            mix: Mix::Servo(Box::new(unmix)),
            surf_topic: format!("actuator_servos {}", servos.instance),
            thr_topic: format!("actuator_motors {}", motors.instance),
            summary,
        });
    }
    let topic = if is_vtol && log.first("actuator_controls_1").is_some() {
        "actuator_controls_1"
    } else {
        "actuator_controls_0"
    };
    let Some(ac) = log.first(topic) else {
        return Err(ImportError::MissingTopics {
            path: log.path.clone(),
            topics: vec![
                "actuator_servos + actuator_motors (PX4 >= 1.13) or actuator_controls_0".into(),
            ],
            why: format!("the control commands{}", truncation_note(log)),
        });
    };
    if let Some(a) = over {
        warnings.push(format!(
            "airframe file {} ignored: this log has no actuator_servos ({topic} is used)",
            a.path.display()
        ));
    }
    let cols = columns(
        log,
        ac,
        &["control[0]", "control[1]", "control[2]", "control[3]"],
    )?;
    let surf = Series::from_topic(ac, &cols, all_finite);
    let thr = surf.clone();
    let mut unmix = vec![vec![0.0; 4]; 3];
    unmix[0][1] = -1.0;
    unmix[1][0] = 1.0;
    unmix[2][2] = -1.0;
    Ok(Controls {
        surf,
        thr,
        mix: Mix::Legacy,
        surf_topic: format!("{topic} {}", ac.instance),
        thr_topic: format!("{topic} {}", ac.instance),
        summary: ControlMappingSummary {
            schema: topic.into(),
            source: "fixed: control[0..3] = roll, pitch, yaw, throttle".into(),
            servos: Vec::new(),
            unmix,
            convention: CONVENTION.into(),
        },
    })
}
