//! The control commands: which servo slots and motors the control mapping reads, and
//! how their raw samples become the episode's elevator, aileron, rudder and throttle.
//!
//! With `actuator_servos` (PX4 >= 1.13) the servo commands are unmixed with the torque
//! rows of the log's `CA_SV_CS*` parameters or an airframe file ([`Airframe`]), and the
//! throttle is the mean of the mapped `actuator_motors` slots. Older logs give roll,
//! pitch, yaw and throttle directly in `actuator_controls_0` (`_1` on a VTOL). Either
//! way the PX4 torque commands are turned into the JSBSim convention ([`CONVENTION`]).

use std::collections::BTreeMap;
use std::path::Path;

use super::series::{all_finite, columns, missing_field, Series};
use super::summary::truncation_note;
use crate::airframe::{Airframe, MAX_MOTORS, MAX_SERVOS};
use crate::source::{Log, LogFormat, Values};
use crate::{Completeness, ControlMappingSummary, ImportError, ServoSummary};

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
    over: Option<&Airframe>,
) -> Vec<(&'static str, Vec<&'static str>)> {
    let from_log;
    let af = match over {
        Some(a) => a,
        None => {
            let log = Log {
                path: path.to_path_buf(),
                format: LogFormat::Ulog,
                bytes: 0,
                params: params.clone(),
                param_changes: Vec::new(),
                info: BTreeMap::new(),
                topics: Vec::new(),
                all_topics: Vec::new(),
                dropouts: 0,
                dropout_ms: 0,
                completeness: Completeness::Complete,
                warnings: Vec::new(),
            };
            match Airframe::from_params(&log) {
                Ok(Some(a)) => {
                    from_log = a;
                    &from_log
                }
                _ => return Vec::new(),
            }
        }
    };
    let w = af.torque_rows();
    let servos = (0..MAX_SERVOS)
        .filter(|&s| w.iter().any(|r| r[s] != 0.0))
        .map(|s| SERVO_FIELDS[s])
        .collect();
    let motors = af
        .throttle_motors
        .iter()
        .filter(|&&m| m < MAX_MOTORS)
        .map(|&m| MOTOR_FIELDS[m])
        .collect();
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
    /// `ctrl_k = clamp(sum_j unmix[k][used[j]] (servo_j - trim_j), -1, 1)` over the used
    /// servo columns; throttle = clamp(mean of the motor columns, 0, 1).
    Servo {
        used: Vec<usize>,
        trims: Vec<f64>,
        unmix: Vec<Vec<f64>>,
    },
    /// actuator_controls: elevator = -control[1], aileron = control[0],
    /// rudder = -control[2], throttle = control[3].
    Legacy,
}

impl Controls<'_> {
    /// Elevator, aileron, rudder from surface sample `i`.
    pub(super) fn surfaces(&self, i: usize) -> [f64; 3] {
        let v = &self.surf.v;
        match &self.mix {
            Mix::Servo { used, trims, unmix } => {
                let mut out = [0.0; 3];
                for (k, row) in unmix.iter().enumerate() {
                    let mut acc = 0.0;
                    for (j, &s) in used.iter().enumerate() {
                        acc += row[s] * (v[j].get(i) - trims[j]);
                    }
                    out[k] = acc.clamp(-1.0, 1.0);
                }
                out
            }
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
            Mix::Servo { .. } => {
                (v.iter().map(|c| c.get(i)).sum::<f64>() / v.len() as f64).clamp(0.0, 1.0)
            }
            Mix::Legacy => v[3].get(i).clamp(0.0, 1.0),
        }
    }
}

/// The control series and their mapping: `actuator_servos` with the airframe `over`
/// or the log's `CA_SV_CS*` parameters, else `actuator_controls_0` (`_1` on a VTOL,
/// `is_vtol`). Warns when an axis has no servo or the airframe file goes unused.
pub(super) fn controls<'a>(
    log: &'a Log,
    over: Option<&Airframe>,
    is_vtol: bool,
    warnings: &mut Vec<String>,
) -> Result<Controls<'a>, ImportError> {
    if let Some(servos) = log.first("actuator_servos") {
        let af = match over {
            Some(a) => a.clone(),
            None => Airframe::from_params(log)?.ok_or_else(|| ImportError::Mapping {
                path: log.path.clone(),
                reason: match log.format {
                    LogFormat::Ulog2Csv => "actuator_servos is present but the folder has no parameters (CA_SV_CS*); add pyulog's `ulog_params` output as `<log>_params.csv` or pass an airframe file".into(),
                    LogFormat::Ulog => "actuator_servos is present but the log has no CA_SV_CS_COUNT parameter; pass an airframe file".into(),
                },
            })?,
        };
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
        let w = af.torque_rows();
        let axes = ["roll", "pitch", "yaw"];
        for (a, row) in w.iter().enumerate() {
            if row.iter().all(|v| *v == 0.0) {
                warnings.push(format!(
                    "{}: no servo makes {} torque; that command is 0",
                    af.source, axes[a]
                ));
            }
        }
        let used: Vec<usize> = (0..MAX_SERVOS)
            .filter(|&s| w.iter().any(|r| r[s] != 0.0))
            .collect();
        let mut cols = Vec::new();
        for &s in &used {
            cols.push(
                servos
                    .column(SERVO_FIELDS[s])
                    .ok_or_else(|| missing_field(log, "actuator_servos", SERVO_FIELDS[s]))?,
            );
        }
        let trims: Vec<f64> = used
            .iter()
            .map(|s| {
                af.servos
                    .iter()
                    .find(|d| d.slot == *s)
                    .map_or(0.0, |d| d.trim)
            })
            .collect();
        let surf = Series::from_topic(servos, &cols, all_finite);
        // ctrl = S W (servo - trim), S = diag(-1 pitch->elevator, +1 roll->aileron, -1 yaw->rudder)
        let sign_rows: [(usize, f64); 3] = [(1, -1.0), (0, 1.0), (2, -1.0)];
        let unmix: Vec<Vec<f64>> = sign_rows
            .iter()
            .map(|&(axis, sg)| (0..MAX_SERVOS).map(|s| sg * w[axis][s] + 0.0).collect())
            .collect();
        let mcols: Vec<Values> = af
            .throttle_motors
            .iter()
            .filter(|&&m| m < MAX_MOTORS)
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
        return Ok(Controls {
            surf,
            thr,
            mix: Mix::Servo {
                used,
                trims,
                unmix: unmix.clone(),
            },
            surf_topic: format!("actuator_servos {}", servos.instance),
            thr_topic: format!("actuator_motors {}", motors.instance),
            summary: ControlMappingSummary {
                schema: "actuator_servos+actuator_motors".into(),
                source: format!(
                    "{}; throttle = mean of actuator_motors control{:?}",
                    af.source, af.throttle_motors
                ),
                servos: servo_sum,
                unmix,
                convention: CONVENTION.into(),
            },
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
            "{} ignored: this log has no actuator_servos ({topic} is used)",
            a.source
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
