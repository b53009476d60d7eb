//! What the vehicle is and when it flies: the fixed-wing check (vehicle type, VTOL,
//! multicopters refused), fixed-wing mode per `vehicle_status` sample, and the landed
//! and arming states that bound an airborne segment.

use super::series::{all_finite, Series};
use super::summary::truncation_note;
use crate::source::{Column, Log, TopicData};
use crate::ImportError;

/// MAVLink `MAV_TYPE` in words.
fn mav_type_name(v: i64) -> &'static str {
    match v {
        1 => "fixed wing",
        2 => "quadrotor",
        3 => "coaxial",
        4 => "helicopter",
        13 => "hexarotor",
        14 => "octorotor",
        15 => "tricopter",
        19 => "VTOL tailsitter duo-rotor",
        20 => "VTOL tailsitter quad-rotor",
        21 => "VTOL tiltrotor",
        22 => "VTOL standard",
        23 => "VTOL tailsitter",
        10 => "ground rover",
        _ => "other",
    }
}

/// A VTOL `MAV_TYPE`.
fn is_vtol_mav(v: i64) -> bool {
    (19..=25).contains(&v)
}

/// The vehicle classification: fixed-wing mode per `vehicle_status` sample.
pub(super) struct VehicleMode {
    /// 1 where in fixed-wing flight mode (not in transition), else 0; `None` when the
    /// log has no usable `vehicle_status` (fixed-wing throughout, by `MAV_TYPE`).
    pub(super) series: Option<Series<'static>>,
    /// The classification and its evidence, in words (the summary's `vehicle`).
    pub(super) description: String,
    /// A VTOL (by `MAV_TYPE` or `vehicle_status.is_vtol`).
    pub(super) is_vtol: bool,
}

/// Classifies the vehicle; refuses a multicopter, a VTOL that never flew as a
/// fixed-wing, and a log that cannot tell.
pub(super) fn classify(log: &Log, warnings: &mut Vec<String>) -> Result<VehicleMode, ImportError> {
    let mav = log.param("MAV_TYPE").map(|v| v as i64);
    let mut evidence = Vec::new();
    if let Some(m) = mav {
        evidence.push(format!("MAV_TYPE {m} ({})", mav_type_name(m)));
    }
    if let Some(a) = log.param("CA_AIRFRAME") {
        let name = match a as i64 {
            0 => "multirotor",
            1 => "fixed wing",
            2 => "standard VTOL",
            3 => "tiltrotor VTOL",
            4 => "tailsitter VTOL",
            _ => "other",
        };
        evidence.push(format!("CA_AIRFRAME {} ({name})", a as i64));
    }
    if let Some(v) = log
        .param("VT_TYPE")
        .filter(|_| mav.is_some_and(is_vtol_mav))
    {
        evidence.push(format!("VT_TYPE {}", v as i64));
    }
    let status = log.first("vehicle_status");
    let mut is_vtol = mav.is_some_and(is_vtol_mav);
    if let Some(st) = status {
        let vt = st.column("vehicle_type");
        let rw = st.column("is_rotary_wing");
        let tr = st.column("in_transition_mode");
        if let Some(v) = st.column("is_vtol") {
            is_vtol |= v.contains(1.0);
        }
        if vt.is_some() || rw.is_some() {
            let fw: Vec<f32> = (0..st.len())
                .map(|i| {
                    let fixed = match (vt, rw) {
                        (Some(vt), _) => vt.get(i) == 2.0,
                        (None, Some(rw)) => rw.get(i) == 0.0,
                        _ => false,
                    };
                    let transition = tr.is_some_and(|c| c.get(i) == 1.0);
                    (fixed && !transition) as u8 as f32
                })
                .collect();
            let td = TopicData {
                topic: "vehicle_status".into(),
                instance: st.instance,
                timestamp: st.timestamp.clone(),
                fields: vec!["fw".into()],
                columns: vec![Column::F32(fw)],
            };
            let series = Series::from_topic(&td, &[td.columns[0].values()], |_| true).into_owned();
            let n_fw = series.v[0].values().iter().filter(|&x| x == 1.0).count();
            let field = if vt.is_some() {
                "vehicle_type"
            } else {
                "is_rotary_wing"
            };
            if n_fw == 0 {
                let seen: std::collections::BTreeSet<i64> = vt
                    .or(rw)
                    .iter()
                    .flat_map(|c| c.iter())
                    .map(|x| x as i64)
                    .collect();
                let what = if is_vtol {
                    "a VTOL that never flew in fixed-wing mode"
                } else {
                    "a rotary-wing (multicopter) vehicle"
                };
                evidence.insert(
                    0,
                    format!(
                        "vehicle_status.{field} is {seen:?} in all {} samples (2 = fixed wing)",
                        st.len()
                    ),
                );
                if vt.is_none() {
                    evidence[0] = format!(
                        "vehicle_status.is_rotary_wing is {seen:?} in all {} samples",
                        st.len()
                    );
                }
                return Err(ImportError::NotFixedWing {
                    path: log.path.clone(),
                    reason: format!(
                        "{what}: {}; only airborne fixed-wing flight is imported",
                        evidence.join(", ")
                    ),
                });
            }
            let kind = if is_vtol {
                "VTOL (fixed-wing mode rows only)"
            } else {
                "fixed-wing"
            };
            evidence.insert(
                0,
                format!(
                    "vehicle_status.{field} fixed-wing in {n_fw} of {} samples",
                    series.t.len()
                ),
            );
            return Ok(VehicleMode {
                series: Some(series),
                description: format!("{kind}: {}", evidence.join(", ")),
                is_vtol,
            });
        }
    }
    match mav {
        Some(1) => {
            warnings.push("no usable vehicle_status: MAV_TYPE 1 (fixed wing) taken as fixed-wing throughout".into());
            Ok(VehicleMode { series: None, description: format!("fixed-wing: {}", evidence.join(", ")), is_vtol: false })
        }
        Some(m) => Err(ImportError::NotFixedWing {
            path: log.path.clone(),
            reason: format!(
                "no usable vehicle_status and MAV_TYPE {m} ({}) is not a fixed-wing; only airborne fixed-wing flight is imported",
                mav_type_name(m)
            ),
        }),
        None => Err(ImportError::MissingTopics {
            path: log.path.clone(),
            topics: vec!["vehicle_status".into()],
            why: format!(
                "no vehicle_status and no MAV_TYPE parameter: cannot tell whether this is a fixed-wing{}",
                truncation_note(log)
            ),
        }),
    }
}

/// The landed state (`vehicle_land_detected.landed`) and the arming state
/// (`vehicle_status.arming_state`) series, where the log has them; a warning when
/// airborne must be taken from arming alone.
pub(super) fn land_and_arming<'a>(
    log: &'a Log,
    warnings: &mut Vec<String>,
) -> (Option<Series<'a>>, Option<Series<'a>>) {
    let land = log.first("vehicle_land_detected").and_then(|td| {
        td.column("landed")
            .map(|c| Series::from_topic(td, &[c], all_finite))
    });
    let armed = log.first("vehicle_status").and_then(|td| {
        td.column("arming_state")
            .map(|c| Series::from_topic(td, &[c], all_finite))
    });
    let _ = warnings; // without a land detector the evidence rule reports (rows::airborne_by_evidence)
    (land, armed)
}

/// Least altitude change over an armed segment, m, for it to count as a flight without
/// a land detector: a bench or a rig holds its altitude within a few metres.
pub(super) const MIN_ALTITUDE_CHANGE_M: f64 = 5.0;
/// Largest median |roll| of a flight, degrees (PX4's FW_R_LIM default is 50 deg; a
/// segment spent mostly beyond 45 deg is a vehicle on its side, not a flight).
pub(super) const MAX_MEDIAN_ROLL_DEG: f64 = 45.0;
/// Largest median |pitch| of a flight, degrees (FW_P_LIM_MAX default 30 deg).
pub(super) const MAX_MEDIAN_PITCH_DEG: f64 = 30.0;
/// PX4's default FW_AIRSPD_STALL, m/s: the floor when the log has no such parameter.
pub(super) const DEFAULT_STALL_MS: f64 = 7.0;

/// Without a land detector, the evidence that decides airborne: a row is airborne when
/// armed with the airspeed at or above `floor` (the stall speed), and a run of such rows
/// is a flight when the altitude changes and the attitude stays within flight limits.
pub(super) struct Evidence<'a> {
    /// Airspeed (m/s) and where it comes from; `None`: the ground speed of
    /// `vehicle_local_position` stands in.
    pub(super) airspeed: Option<(Series<'a>, String)>,
    /// Longest interval the airspeed is interpolated across, s (else ground speed).
    pub(super) airspeed_gap: f64,
    /// The floor, m/s, and where it comes from.
    pub(super) floor: f64,
    pub(super) floor_source: String,
}

impl Evidence<'_> {
    /// The rule, in words, for the summary.
    pub(super) fn rule(&self) -> String {
        format!(
            "armed, {} >= {:.1} m/s ({}); per segment an altitude change >= {MIN_ALTITUDE_CHANGE_M} m, median |roll| <= {MAX_MEDIAN_ROLL_DEG} deg, median |pitch| <= {MAX_MEDIAN_PITCH_DEG} deg",
            self.airspeed
                .as_ref()
                .map(|(_, n)| n.as_str())
                .unwrap_or("ground speed (vehicle_local_position; no airspeed topic)"),
            self.floor,
            self.floor_source
        )
    }

    /// Why no armed row reached the floor.
    pub(super) fn never_above_floor(&self) -> String {
        match &self.airspeed {
            Some((a, name)) => {
                let max = (0..a.t.len())
                    .map(|i| a.v[0].get(i))
                    .fold(f64::NEG_INFINITY, f64::max);
                format!(
                    "{name} at most {max:.1} m/s in the log, below the {:.1} m/s floor ({}) in every armed row",
                    self.floor, self.floor_source
                )
            }
            None => format!(
                "ground speed below the {:.1} m/s floor ({}) in every armed row",
                self.floor, self.floor_source
            ),
        }
    }
}

/// The evidence rule for a log without `vehicle_land_detected` (`None` with one):
/// `airspeed_validated.indicated_airspeed_m_s` (else `true_airspeed_m_s`, else ground
/// speed) against FW_AIRSPD_STALL (else PX4's default 7 m/s).
pub(super) fn airborne_evidence<'a>(
    log: &'a Log,
    land: Option<&Series>,
    gap: f64,
) -> Option<Evidence<'a>> {
    if land.is_some() {
        return None;
    }
    let airspeed = log.first("airspeed_validated").and_then(|td| {
        ["indicated_airspeed_m_s", "true_airspeed_m_s"]
            .iter()
            .find_map(|f| {
                let c = td.column(f)?;
                let s = Series::from_topic(td, &[c], |r| r[0].is_finite() && r[0] >= 0.0);
                (!s.t.is_empty()).then(|| (s, format!("airspeed_validated.{f}")))
            })
    });
    let (floor, floor_source) = match log.param("FW_AIRSPD_STALL") {
        Some(v) if v > 0.0 => (v, "FW_AIRSPD_STALL".to_string()),
        _ => (
            DEFAULT_STALL_MS,
            "PX4's default FW_AIRSPD_STALL; the log has none".to_string(),
        ),
    };
    Some(Evidence {
        airspeed,
        airspeed_gap: gap.max(0.5),
        floor,
        floor_source,
    })
}
