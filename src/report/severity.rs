//! Metric versus severity over the graded presets: when the replayed flights include
//! severity-ladder splits (`<factor>_s<k>`, `combo_*`; docs/metrics.md "Severity ladders",
//! the same rule as `training/ustar_train/severity.py`), one row per preset with its flights
//! pooled, ordered by level, `id_test` as level 0 of every factor.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::svg::{esc, legend, Axes};
use crate::metrics::Groups;
use crate::replay::{pool, ReplayResult};

/// The shift factors with a ladder, in report order.
pub const FACTORS: [&str; 4] = ["wind", "param", "noise", "delay"];
/// The split that is level 0 of every ladder.
pub const LEVEL0: &str = "id_test";

/// `(factor, level)` of a split on a ladder; `id_test` is `("*", 0)`.
pub fn ladder_position(split: &str) -> Option<(&str, u32)> {
    if split == LEVEL0 {
        return Some(("*", 0));
    }
    let (f, k) = split.rsplit_once("_s")?;
    let level: u32 = k
        .parse()
        .ok()
        .filter(|l| (1..=9).contains(l) && k.len() == 1)?;
    FACTORS.contains(&f).then_some((f, level))
}

/// One preset on a ladder, its flights pooled.
#[derive(Debug, Clone, Serialize)]
pub struct SeverityRow {
    /// Split label.
    pub preset: String,
    /// Ladder level (null for a combined shift).
    pub level: Option<u32>,
    /// Flights pooled.
    pub flights: usize,
    /// One-step RMSE of the model per group.
    pub model: Groups,
    /// One-step RMSE of Persistence per group.
    pub persistence: Groups,
    /// Whole-flight rollout position RMSE, metres (null without the rollout).
    pub rollout_position_rmse: Option<f64>,
    /// Persistence's whole-flight rollout position RMSE, metres.
    pub persistence_rollout_position_rmse: Option<f64>,
    /// One-step PICP at 95 % (null without intervals).
    pub picp95: Option<f64>,
}

/// report.json `severity`: rows per factor (level order) and the combined shifts.
#[derive(Debug, Clone, Serialize)]
pub struct Severity {
    /// Factor -> rows, level 0 first.
    pub factors: BTreeMap<String, Vec<SeverityRow>>,
    /// `combo_*` presets.
    pub combined: Vec<SeverityRow>,
}

fn row(result: &ReplayResult, split: &str, level: Option<u32>) -> SeverityRow {
    let fl: Vec<_> = result.flights.iter().filter(|f| f.split == split).collect();
    let s = pool(split, fl.iter().copied());
    let ro = s.rollout.as_ref();
    SeverityRow {
        preset: split.to_string(),
        level,
        flights: fl.len(),
        model: s.one_step.model,
        persistence: s.one_step.persistence,
        rollout_position_rmse: ro.and_then(|r| r.model.position_rmse),
        persistence_rollout_position_rmse: ro.and_then(|r| r.persistence.position_rmse),
        picp95: s.uncertainty.as_ref().and_then(|u| u.picp95),
    }
}

/// The severity tables, or None when no replayed flight lies on a ladder above level 0.
pub fn severity(result: &ReplayResult) -> Option<Severity> {
    let mut splits: Vec<&str> = result.flights.iter().map(|f| f.split.as_str()).collect();
    splits.sort_unstable();
    splits.dedup();
    let graded = splits
        .iter()
        .any(|s| s.starts_with("combo_") || matches!(ladder_position(s), Some((_, l)) if l > 0));
    if !graded {
        return None;
    }
    let mut factors: BTreeMap<String, Vec<SeverityRow>> = BTreeMap::new();
    for f in FACTORS {
        let mut rows: Vec<SeverityRow> = splits
            .iter()
            .filter_map(|s| match ladder_position(s) {
                Some((g, l)) if g == f || g == "*" => Some(row(result, s, Some(l))),
                _ => None,
            })
            .collect();
        rows.sort_by_key(|r| r.level);
        if rows.iter().any(|r| r.level != Some(0)) {
            factors.insert(f.to_string(), rows);
        }
    }
    let combined = splits
        .iter()
        .filter(|s| s.starts_with("combo_"))
        .map(|s| row(result, s, None))
        .collect();
    Some(Severity { factors, combined })
}

fn cell(v: Option<f64>) -> String {
    super::sig(v)
}

/// The severity tables as Markdown.
pub fn markdown(s: &Severity) -> String {
    let mut o = String::from("\n## Metric versus severity\n\nOne-step RMSE of the model (Persistence in brackets) per group, whole-flight rollout position RMSE and one-step PICP95, each preset's flights pooled; level 0 is `id_test`, level 3 the paper's OOD range (training/PROTOCOL.md).\n");
    let sections = FACTORS
        .iter()
        .filter_map(|f| Some((*f, s.factors.get(*f)?)))
        .chain((!s.combined.is_empty()).then_some(("combined", &s.combined)));
    for (name, rows) in sections {
        let _ = write!(o, "\n### {name}\n\n| preset | level | flights | body velocity | angular rate | attitude | position | rollout position m | PICP95 |\n|---|---|---|---|---|---|---|---|---|\n");
        for r in rows {
            let pair = |m: Option<f64>, p: Option<f64>| format!("{} ({})", cell(m), cell(p));
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                super::escape::md_code(&r.preset),
                r.level.map(|l| l.to_string()).unwrap_or_else(|| "-".into()),
                r.flights,
                pair(r.model.body_velocity, r.persistence.body_velocity),
                pair(r.model.angular_rate, r.persistence.angular_rate),
                pair(r.model.attitude, r.persistence.attitude),
                pair(r.model.position, r.persistence.position),
                pair(r.rollout_position_rmse, r.persistence_rollout_position_rmse),
                cell(r.picp95),
            );
        }
    }
    o
}

/// Small multiples: per factor, body-velocity one-step RMSE and rollout position RMSE
/// against level (log y), model and Persistence.
pub fn html(s: &Severity) -> String {
    let mut o = String::from("<h2>Metric versus severity</h2><p class=\"note\">Per factor, level 0 = id_test, level 3 = the paper's OOD range. Blue: the model; grey dashed: Persistence.</p><div class=\"grid\">");
    type Get = fn(&SeverityRow) -> (Option<f64>, Option<f64>);
    let metrics: [(&str, &str, Get); 2] = [
        ("one-step body velocity RMSE", "m/s", |r| {
            (r.model.body_velocity, r.persistence.body_velocity)
        }),
        ("rollout position RMSE", "m", |r| {
            (r.rollout_position_rmse, r.persistence_rollout_position_rmse)
        }),
    ];
    for (f, rows) in FACTORS
        .iter()
        .filter_map(|f| Some((*f, s.factors.get(*f)?)))
    {
        for (mi, (title, unit, get)) in metrics.iter().enumerate() {
            let pts: Vec<(f64, Option<f64>, Option<f64>)> = rows
                .iter()
                .filter_map(|r| {
                    let (m, p) = get(r);
                    Some((f64::from(r.level?), m, p))
                })
                .collect();
            let ys: Vec<f64> = pts
                .iter()
                .flat_map(|(_, m, p)| [*m, *p])
                .flatten()
                .filter(|v| v.is_finite() && *v > 0.0)
                .collect();
            if ys.is_empty() {
                continue;
            }
            let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ys.iter().copied().fold(0.0, f64::max);
            let ax = Axes {
                x: (0.0, 4.0),
                y: (lo / 1.5, hi * 1.5),
                log_y: true,
                size: (330.0, 220.0),
                margin: (56.0, 10.0, 24.0, 32.0),
                x_ticks: true,
            };
            let id = format!("sev-{}-{mi}", esc(f));
            o.push_str(&ax.open(&id, &format!("{f}: {title}"), "severity level", unit));
            let m: Vec<(f64, f64)> = pts
                .iter()
                .map(|(x, m, _)| (*x, m.unwrap_or(f64::NAN)))
                .collect();
            let p: Vec<(f64, f64)> = pts
                .iter()
                .map(|(x, _, p)| (*x, p.unwrap_or(f64::NAN)))
                .collect();
            o.push_str(&ax.line(&id, &p, "#888", 1.5, Some("4 3")));
            o.push_str(&ax.line(&id, &m, "#1f5fbf", 2.0, None));
            o.push_str(&legend(
                60.0,
                30.0,
                &[("model", "#1f5fbf"), ("Persistence", "#888")],
            ));
            o.push_str("</svg>");
        }
    }
    o.push_str("</div>");
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight(split: &str) -> crate::replay::FlightResult {
        crate::replay::FlightResult {
            name: format!("x#{split}"),
            source: "x.csv".into(),
            split: split.into(),
            episode_id: 0,
            samples: 0,
            t_range: (0.0, 0.0),
            one_step: Default::default(),
            rollout: None,
            gate_mean: None,
            switch: None,
            traces: None,
            conformal: None,
            rollout_uncertainty: None,
        }
    }

    fn result(splits: &[&str]) -> ReplayResult {
        ReplayResult {
            flights: splits.iter().map(|s| flight(s)).collect(),
            warnings: Vec::new(),
            history: 50,
            dt: 0.02,
            calibration_sha256: None,
        }
    }

    #[test]
    fn severity_rows_are_in_level_order_with_id_test_first_and_absent_without_graded_flights() {
        assert!(severity(&result(&["id_test", "ood_wind", "real"])).is_none());
        let s = severity(&result(&[
            "wind_s2",
            "id_test",
            "wind_s1",
            "wind_s2",
            "combo_all",
            "param_s4",
            "ood_wind",
        ]))
        .unwrap();
        let w: Vec<_> = s.factors["wind"]
            .iter()
            .map(|r| (r.preset.as_str(), r.level, r.flights))
            .collect();
        assert_eq!(
            w,
            [
                ("id_test", Some(0), 1),
                ("wind_s1", Some(1), 1),
                ("wind_s2", Some(2), 2)
            ]
        );
        assert_eq!(s.factors["param"].len(), 2);
        assert!(!s.factors.contains_key("noise"));
        assert_eq!(s.combined[0].preset, "combo_all");
        let md = markdown(&s);
        assert!(md.find("### wind").unwrap() < md.find("### param").unwrap());
        assert!(md.contains("| `wind_s2` | 2 | 2 |"), "{md}");
    }

    #[test]
    fn ladder_positions_follow_the_documented_rule() {
        assert_eq!(ladder_position("wind_s3"), Some(("wind", 3)));
        assert_eq!(ladder_position("id_test"), Some(("*", 0)));
        assert_eq!(ladder_position("delay_s4"), Some(("delay", 4)));
        for s in [
            "wind_s0",
            "wind_s10",
            "gust_s1",
            "ood_wind",
            "combo_all",
            "wind_sx",
        ] {
            assert_eq!(ladder_position(s), None, "{s}");
        }
    }
}
