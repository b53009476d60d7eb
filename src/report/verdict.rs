//! The verdict of a replay against Persistence, decided once here and rendered by the
//! console summary, report.md, report.html and report.json alike.
//!
//! The all-state one-step RMSE is dominated by the position group (metres against m/s and
//! rad), so a verdict on it alone can read "better on every flight" while body velocity is
//! several times worse than Persistence. The verdict is therefore given per state group,
//! for one-step and for the whole-flight rollout, per flight and pooled; an uncertainty
//! head whose PICP95 is far from nominal is flagged, and a model replayed on another
//! vehicle type than the one it was trained on says so.

use serde::Serialize;

use crate::metrics::Groups;
use crate::replay::Summary;

/// The four state groups: JSON key and display label.
pub const GROUPS: [(&str, &str); 4] = [
    ("body_velocity", "body velocity"),
    ("angular_rate", "angular rate"),
    ("attitude", "attitude"),
    ("position", "position"),
];

/// Relative band within which model and Persistence count as level (|ratio − 1| ≤ 2 %).
pub const TIE_BAND: f64 = 0.02;
/// PICP95 outside [PICP95_LOW, PICP95_HIGH] flags the intervals as not trustworthy.
pub const PICP95_LOW: f64 = 0.90;
/// Upper end of the trusted PICP95 band.
pub const PICP95_HIGH: f64 = 0.99;

/// Who has the lower RMSE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Winner {
    /// The model's RMSE is more than [`TIE_BAND`] below Persistence's.
    Model,
    /// Persistence's RMSE is more than [`TIE_BAND`] below the model's.
    Persistence,
    /// Within [`TIE_BAND`] of each other.
    Level,
}

/// One comparison: model and Persistence RMSE, their ratio, and who wins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Comparison {
    /// Model RMSE.
    pub model: Option<f64>,
    /// Persistence RMSE.
    pub persistence: Option<f64>,
    /// model / persistence (null when either is missing or Persistence is 0).
    pub ratio: Option<f64>,
    /// null when either value is missing or non-finite.
    pub winner: Option<Winner>,
}

impl Comparison {
    /// Compares two RMSE values.
    pub fn new(model: Option<f64>, persistence: Option<f64>) -> Comparison {
        let (winner, ratio) = match (model, persistence) {
            (Some(m), Some(p)) if m.is_finite() && p.is_finite() => {
                let ratio = (p > 0.0).then(|| m / p);
                let w = if (m - p).abs() <= TIE_BAND * m.abs().max(p.abs()) {
                    Winner::Level
                } else if m < p {
                    Winner::Model
                } else {
                    Winner::Persistence
                };
                (Some(w), ratio)
            }
            _ => (None, None),
        };
        Comparison {
            model,
            persistence,
            ratio,
            winner,
        }
    }
}

/// One state group of one flight (or pooled).
#[derive(Debug, Clone, Serialize)]
pub struct GroupVerdict {
    /// `body_velocity`, `angular_rate`, `attitude` or `position`.
    pub group: &'static str,
    /// One-step RMSE against Persistence (prediction x_t).
    pub one_step: Comparison,
    /// Whole-flight rollout RMSE against Persistence (holding the warm-start state); null
    /// without a rollout.
    pub rollout: Option<Comparison>,
}

/// The verdict of one flight (or of the pooled windows).
#[derive(Debug, Clone, Serialize)]
pub struct FlightVerdict {
    /// Flight name (`pooled` for the pooled verdict).
    pub name: String,
    /// Per state group.
    pub groups: Vec<GroupVerdict>,
    /// All-state one-step comparison (dominated by position; shown for reference).
    pub one_step_all: Comparison,
    /// All-state whole-flight rollout comparison.
    pub rollout_all: Option<Comparison>,
    /// PICP95 of the one-step intervals (null without a log-variance head).
    pub picp95: Option<f64>,
    /// false when PICP95 is outside [0.90, 0.99]; null without intervals.
    pub intervals_trustworthy: Option<bool>,
    /// Set when the flight comes from another vehicle type than the model's airframe.
    pub airframe_mismatch: Option<String>,
    /// One sentence: the verdict in words.
    pub headline: String,
}

/// Counts over flights for one group.
#[derive(Debug, Clone, Serialize)]
pub struct GroupTally {
    /// Group key.
    pub group: &'static str,
    /// Flights where the model wins one-step.
    pub one_step_model_wins: usize,
    /// Flights where Persistence wins one-step.
    pub one_step_persistence_wins: usize,
    /// Flights where the rollout comparison exists and the model wins.
    pub rollout_model_wins: usize,
    /// Flights where the rollout comparison exists and Persistence wins.
    pub rollout_persistence_wins: usize,
    /// Flights with a rollout comparison for this group.
    pub rollout_flights: usize,
}

/// The verdicts of a replay (report.json `verdict`).
#[derive(Debug, Clone, Serialize)]
pub struct Verdicts {
    /// Airframe the model was trained on.
    pub model_airframe: String,
    /// true when model.json names no airframe and c172x is assumed (ustar-train cards are
    /// trained on JSBSim c172x data).
    pub model_airframe_assumed: bool,
    /// Flights compared.
    pub flights_n: usize,
    /// Per group: how many flights each side wins.
    pub tally: Vec<GroupTally>,
    /// Pooled over all windows.
    pub pooled: FlightVerdict,
    /// Per flight, input order.
    pub flights: Vec<FlightVerdict>,
    /// The headline lines, as printed first by the console, report.md and report.html.
    pub headline: Vec<String>,
}

/// What the verdict needs of one flight besides its metrics.
pub struct FlightMeta<'a> {
    /// Split label.
    pub split: &'a str,
    /// Input file.
    pub source: &'a str,
}

fn group_value(g: &Groups, key: &str) -> Option<f64> {
    match key {
        "body_velocity" => g.body_velocity,
        "angular_rate" => g.angular_rate,
        "attitude" => g.attitude,
        "position" => g.position,
        _ => g.all,
    }
}

/// The airframe a card was trained on: `training.airframe` or a top-level `airframe` in
/// model.json; without either, c172x (assumed).
pub fn model_airframe(training: &serde_json::Value) -> (String, bool) {
    match training.get("airframe").and_then(|v| v.as_str()) {
        Some(a) => (a.to_string(), false),
        None => ("c172x".to_string(), true),
    }
}

/// Whether the model's airframe name says it is of the vehicle type `vehicle` ("PX4"): a
/// card adapted to a PX4 vehicle (`training.airframe` e.g. `px4_sih_airplane`) is not
/// flagged as another airframe on PX4 logs.
fn same_vehicle_type(model_airframe: &str, vehicle: &str) -> bool {
    model_airframe
        .to_ascii_lowercase()
        .contains(&vehicle.to_ascii_lowercase())
}

/// The parent airframe of an adapted card (`training.adapted_from`, written by
/// `ustar-train finetune`), if any.
pub fn adapted_from(training: &serde_json::Value) -> Option<&str> {
    training.get("adapted_from").and_then(|v| v.as_str())
}

/// Whether a flight is a logged vehicle (PX4) rather than the simulator the model was
/// trained on: split `real`, or the file or flight name says PX4.
pub fn flight_vehicle(split: &str, source: &str, name: &str) -> Option<&'static str> {
    let px4 = |s: &str| s.to_ascii_lowercase().contains("px4");
    if split.eq_ignore_ascii_case("real") || px4(source) || px4(name) || px4(split) {
        Some("PX4")
    } else {
        None
    }
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

fn ratio_words(c: &Comparison) -> String {
    match c.ratio {
        Some(r) if r >= 1.0 => format!("{r:.1}x Persistence"),
        Some(r) if r > 0.0 => format!("1/{:.1} of Persistence", 1.0 / r),
        _ => "–".into(),
    }
}

fn list(names: &[String]) -> String {
    match names.len() {
        0 => "none".into(),
        1 => names[0].clone(),
        n => format!("{} and {}", names[..n - 1].join(", "), names[n - 1]),
    }
}

/// Decides one flight's verdict.
pub fn flight_verdict(
    s: &Summary,
    meta: Option<&FlightMeta<'_>>,
    model_airframe: &str,
) -> FlightVerdict {
    let groups: Vec<GroupVerdict> = GROUPS
        .iter()
        .map(|(k, _)| GroupVerdict {
            group: k,
            one_step: Comparison::new(
                group_value(&s.one_step.model, k),
                group_value(&s.one_step.persistence, k),
            ),
            rollout: s.rollout.as_ref().map(|ro| {
                Comparison::new(
                    group_value(&ro.model.whole_flight, k),
                    group_value(&ro.persistence.whole_flight, k),
                )
            }),
        })
        .collect();
    let one_step_all = Comparison::new(s.one_step.model.all, s.one_step.persistence.all);
    let rollout_all = s
        .rollout
        .as_ref()
        .map(|ro| Comparison::new(ro.model.whole_flight.all, ro.persistence.whole_flight.all));
    let picp95 = s.uncertainty.as_ref().and_then(|u| u.picp95);
    let intervals_trustworthy = picp95.map(|p| (PICP95_LOW..=PICP95_HIGH).contains(&p));
    let airframe_mismatch = meta.and_then(|m| {
        flight_vehicle(m.split, m.source, &s.name)
            .filter(|v| !same_vehicle_type(model_airframe, v))
            .map(|v| {
                format!(
                    "model trained on {model_airframe}, flight is a {v} vehicle (split {}): another airframe",
                    m.split
                )
            })
    });

    fn label(k: &'static str) -> &'static str {
        GROUPS.iter().find(|(g, _)| *g == k).map_or(k, |(_, l)| *l)
    }
    let side = |pick: &dyn Fn(&GroupVerdict) -> Option<Comparison>, w: Winner| -> Vec<String> {
        groups
            .iter()
            .filter_map(|g| {
                let c = pick(g)?;
                (c.winner == Some(w)).then(|| match (w, c.ratio) {
                    (Winner::Persistence, Some(r)) => format!("{} ({r:.1}x)", label(g.group)),
                    _ => label(g.group).to_string(),
                })
            })
            .collect()
    };
    let mut parts = Vec::new();
    let os_better = side(&|g| Some(g.one_step), Winner::Model);
    let os_worse = side(&|g| Some(g.one_step), Winner::Persistence);
    parts.push(format!(
        "one-step: better than Persistence on {}, worse on {}",
        list(&os_better),
        list(&os_worse)
    ));
    if let Some(ra) = &rollout_all {
        let ro_worse = side(&|g| g.rollout, Winner::Persistence);
        let verdict = match ra.winner {
            Some(Winner::Model) => "better than",
            Some(Winner::Persistence) => "worse than",
            Some(Winner::Level) => "level with",
            None => "not comparable with",
        };
        parts.push(format!(
            "whole-flight rollout {verdict} Persistence ({}; worse on {})",
            ratio_words(ra),
            list(&ro_worse)
        ));
    }
    if intervals_trustworthy == Some(false) {
        parts.push(format!(
            "intervals not trustworthy {} (PICP95 {}, nominal 95 %)",
            if meta.is_some() {
                "on this flight"
            } else {
                "pooled"
            },
            pct(picp95.unwrap_or(f64::NAN))
        ));
    }
    if let Some(a) = &airframe_mismatch {
        parts.push(a.clone());
    }
    FlightVerdict {
        name: s.name.clone(),
        groups,
        one_step_all,
        rollout_all,
        picp95,
        intervals_trustworthy,
        airframe_mismatch,
        headline: parts.join("; "),
    }
}

/// Decides every verdict of a replay: per flight, pooled, the tallies and the headline.
pub fn verdicts(
    flights: &[(&Summary, FlightMeta<'_>)],
    pooled: &Summary,
    training: &serde_json::Value,
) -> Verdicts {
    let (airframe, assumed) = model_airframe(training);
    let fv: Vec<FlightVerdict> = flights
        .iter()
        .map(|(s, m)| flight_verdict(s, Some(m), &airframe))
        .collect();
    let pooled_v = flight_verdict(pooled, None, &airframe);
    let tally: Vec<GroupTally> = GROUPS
        .iter()
        .enumerate()
        .map(|(i, (k, _))| {
            let os = |w| {
                fv.iter()
                    .filter(|f| f.groups[i].one_step.winner == Some(w))
                    .count()
            };
            let ro = |w| {
                fv.iter()
                    .filter(|f| f.groups[i].rollout.and_then(|c| c.winner) == Some(w))
                    .count()
            };
            GroupTally {
                group: k,
                one_step_model_wins: os(Winner::Model),
                one_step_persistence_wins: os(Winner::Persistence),
                rollout_model_wins: ro(Winner::Model),
                rollout_persistence_wins: ro(Winner::Persistence),
                rollout_flights: fv
                    .iter()
                    .filter(|f| f.groups[i].rollout.is_some_and(|c| c.winner.is_some()))
                    .count(),
            }
        })
        .collect();
    let n = fv.len();
    let mut headline = Vec::new();
    headline.push(format!(
        "Verdict against Persistence on {n} flight(s), per state group (flights where the model is better / worse; level within {:.0} %):",
        100.0 * TIE_BAND
    ));
    let row = |f: &dyn Fn(&GroupTally) -> (usize, usize)| -> String {
        tally
            .iter()
            .map(|t| {
                let (b, w) = f(t);
                format!(
                    "{} {b}/{w}",
                    GROUPS.iter().find(|g| g.0 == t.group).unwrap().1
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    headline.push(format!(
        "  one-step:             {}",
        row(&|t| (t.one_step_model_wins, t.one_step_persistence_wins))
    ));
    if pooled.rollout.is_some() {
        headline.push(format!(
            "  whole-flight rollout: {}",
            row(&|t| (t.rollout_model_wins, t.rollout_persistence_wins))
        ));
    }
    headline.push(format!("  pooled: {}.", pooled_v.headline));
    let os_all_wins = fv
        .iter()
        .filter(|f| f.one_step_all.winner == Some(Winner::Model))
        .count();
    headline.push(format!(
        "  The all-state one-step RMSE (model better on {os_all_wins} of {n}) is dominated by the position group; read the groups above."
    ));
    let untrusted: Vec<&str> = fv
        .iter()
        .filter(|f| f.intervals_trustworthy == Some(false))
        .map(|f| f.name.as_str())
        .collect();
    if !untrusted.is_empty() {
        headline.push(format!(
            "  Intervals not trustworthy (PICP95 outside 90-99 %) on {} of {n}: {}.",
            untrusted.len(),
            untrusted.join(", ")
        ));
    }
    let other: Vec<&str> = fv
        .iter()
        .filter(|f| f.airframe_mismatch.is_some())
        .map(|f| f.name.as_str())
        .collect();
    if !other.is_empty() {
        let how = match adapted_from(training) {
            Some(parent) => format!("adapted to {airframe} (from {parent})"),
            None => format!("trained on {airframe}"),
        };
        headline.push(format!(
            "  Model {how}{}; {} flight(s) are another vehicle type (PX4 logs): {}.",
            if assumed {
                " (assumed: model.json names no airframe; ustar-train cards are trained on JSBSim c172x)"
            } else {
                ""
            },
            other.len(),
            other.join(", ")
        ));
    } else if let Some(parent) = adapted_from(training) {
        headline.push(format!(
            "  Model adapted to {airframe} (from {parent}; model.json training.airframe)."
        ));
    }
    Verdicts {
        model_airframe: airframe,
        model_airframe_assumed: assumed,
        flights_n: n,
        tally,
        pooled: pooled_v,
        flights: fv,
        headline,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn comparison_bands() {
        assert_eq!(
            Comparison::new(Some(1.0), Some(2.0)).winner,
            Some(Winner::Model)
        );
        assert_eq!(
            Comparison::new(Some(4.0), Some(1.0)).winner,
            Some(Winner::Persistence)
        );
        assert_eq!(
            Comparison::new(Some(1.01), Some(1.0)).winner,
            Some(Winner::Level)
        );
        assert_eq!(Comparison::new(None, Some(1.0)).winner, None);
        assert_eq!(Comparison::new(Some(f64::NAN), Some(1.0)).winner, None);
    }

    #[test]
    fn airframe_and_vehicle() {
        assert_eq!(
            model_airframe(&serde_json::json!({})),
            ("c172x".to_string(), true)
        );
        assert_eq!(
            model_airframe(&serde_json::json!({"airframe": "x8"})),
            ("x8".to_string(), false)
        );
        assert_eq!(flight_vehicle("real", "a.csv", "a#0"), Some("PX4"));
        assert!(same_vehicle_type("px4_sih_airplane", "PX4"));
        assert!(!same_vehicle_type("c172x", "PX4"));
        assert_eq!(
            adapted_from(
                &serde_json::json!({"airframe": "px4_sih_airplane", "adapted_from": "c172x"})
            ),
            Some("c172x")
        );
        assert_eq!(adapted_from(&serde_json::json!({})), None);
        assert_eq!(flight_vehicle("id_test", "sim.csv", "sim#1"), None);
        assert_eq!(
            flight_vehicle("id_test", "logs/px4_sitl.csv", "x#1"),
            Some("PX4")
        );
    }
}
