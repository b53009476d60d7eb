//! Several checkpoints replayed on the same windows (`ustar replay --model A --model B`):
//! a leaderboard per state group (pooled and per flight) with Persistence and every
//! physics-only branch as rows, and for every pair of checkpoints the flight-level paired
//! difference of the one-step all-state RMSE with its two-sided 95 % Student t interval,
//! its p-value and the Holm-adjusted p-value over all pairs; a win/loss count per flight.
//! report.json `comparison` (docs/report-schema.md); the tables here feed report.md, the
//! console and report.html, which show the comparison first.

use serde::Serialize;

use super::{sig, ModelInfo, Table};
use crate::metrics::{paired, stats, Groups, GROUPS};
use crate::replay::{ReplayResult, Summary};

/// One checkpoint of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct CompareModel {
    /// Short unique label (the checkpoint folder's name), used in every row.
    pub label: String,
    /// The model block, as report.json `model` has it for the first checkpoint.
    #[serde(flatten)]
    pub info: ModelInfo,
}

/// One predictor's value in a leaderboard.
#[derive(Debug, Clone, Serialize)]
pub struct BoardRow {
    /// `<label>`, `Persistence` or `<label> physics-only`.
    pub predictor: String,
    /// RMSE of the group (null without data).
    pub rmse: Option<f64>,
}

/// The ranking of one state group: one-step and whole-flight rollout, best first (null
/// values last, ties in row order).
#[derive(Debug, Clone, Serialize)]
pub struct GroupBoard {
    /// Group name (`body_velocity` .. `all`).
    pub group: String,
    /// One-step RMSE, best first.
    pub one_step: Vec<BoardRow>,
    /// Whole-flight rollout RMSE, best first (empty with `--no-rollout`).
    pub rollout: Vec<BoardRow>,
}

/// The leaderboards of one flight or of the pool.
#[derive(Debug, Clone, Serialize)]
pub struct Board {
    /// Flight name, or `pooled`.
    pub name: String,
    /// One per state group, in [`GROUPS`] order.
    pub groups: Vec<GroupBoard>,
}

/// Flight-level paired comparison of two checkpoints.
#[derive(Debug, Clone, Serialize)]
pub struct PairStat {
    /// First checkpoint's label.
    pub a: String,
    /// Second checkpoint's label.
    pub b: String,
    /// Flights with both values.
    pub n: usize,
    /// Mean of `d_i = RMSE_all(b) - RMSE_all(a)` (one-step); positive: `a` better.
    pub mean_diff: Option<f64>,
    /// Standard deviation of d (denominator n - 1).
    pub sd: Option<f64>,
    /// Lower end of the two-sided 95 % Student t interval.
    pub ci95_low: Option<f64>,
    /// Upper end.
    pub ci95_high: Option<f64>,
    /// `t_{0.975, n-1}`.
    pub t_crit: Option<f64>,
    /// `mean / (sd / sqrt(n))` (null when n < 2 or sd = 0).
    pub t_stat: Option<f64>,
    /// Two-sided p-value of `t_stat` (n - 1 degrees of freedom).
    pub p_value: Option<f64>,
    /// Holm-adjusted p-value over every pair with a p-value.
    pub p_holm: Option<f64>,
    /// Flights where `a` has the lower RMSE.
    pub a_wins: usize,
    /// Flights where `b` has the lower RMSE.
    pub b_wins: usize,
    /// Flights with equal RMSE.
    pub ties: usize,
}

/// One flight of the comparison: every checkpoint's one-step all-state RMSE.
#[derive(Debug, Clone, Serialize)]
pub struct CompareFlight {
    /// Flight name.
    pub name: String,
    /// Input file.
    pub source: String,
    /// One-step all-state RMSE per checkpoint, in `models` order (the values the pairwise
    /// intervals are computed from).
    pub one_step_all: Vec<Option<f64>>,
    /// Persistence's (the same windows for every checkpoint).
    pub persistence_all: Option<f64>,
    /// Whole-flight rollout all-state RMSE per checkpoint (null with `--no-rollout`).
    pub rollout_all: Vec<Option<f64>>,
    /// Label of the checkpoint with the lowest one-step all-state RMSE (null if none).
    pub best: Option<String>,
}

/// Per checkpoint: flights where it is the best of the checkpoints (one-step all-state).
#[derive(Debug, Clone, Serialize)]
pub struct WinCount {
    /// Label.
    pub label: String,
    /// Flights where it has the lowest RMSE among the checkpoints.
    pub best_on: usize,
    /// Flights where it beats Persistence.
    pub beats_persistence: usize,
    /// Flights compared.
    pub flights: usize,
}

/// report.json `comparison`.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// What the pairwise statistics compare: `one_step_all_rmse`.
    pub metric: &'static str,
    /// The checkpoints, as given on the command line.
    pub models: Vec<CompareModel>,
    /// Pooled leaderboard.
    pub pooled: Board,
    /// Leaderboard per flight.
    pub flight_boards: Vec<Board>,
    /// Every pair (i < j, command-line order).
    pub pairs: Vec<PairStat>,
    /// Per-flight values.
    pub flights: Vec<CompareFlight>,
    /// Win counts per checkpoint.
    pub wins: Vec<WinCount>,
    /// Pooled normalised rollout curve per checkpoint (`[horizon_s, value]`), and
    /// Persistence's last; for the overlaid horizon curves.
    #[serde(skip)]
    pub curves: Vec<(String, Vec<[f64; 2]>)>,
}

/// Why checkpoints cannot be compared.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// Different window length or sample interval: the windows would differ.
    #[error("--model {a} has H = {ha}, dt = {da} s but --model {b} has H = {hb}, dt = {db} s; checkpoints are compared on the same windows, so they must share H and dt")]
    Windows {
        a: String,
        ha: usize,
        da: f64,
        b: String,
        hb: usize,
        db: f64,
    },
}

/// Refuses checkpoints that would not see the same windows.
pub fn check_same_windows(models: &[ModelInfo]) -> Result<(), CompareError> {
    let Some(first) = models.first() else {
        return Ok(());
    };
    for m in &models[1..] {
        if m.history != first.history || m.dt != first.dt {
            return Err(CompareError::Windows {
                a: first.dir.clone(),
                ha: first.history,
                da: first.dt,
                b: m.dir.clone(),
                hb: m.history,
                db: m.dt,
            });
        }
    }
    Ok(())
}

/// Unique short labels: the folder names, suffixed `#k` where two are equal.
pub fn labels(models: &[ModelInfo]) -> Vec<String> {
    let base: Vec<String> = models
        .iter()
        .map(|m| {
            std::path::Path::new(&m.dir)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .filter(|n| !n.is_empty())
                .unwrap_or_else(|| m.variant.clone())
        })
        .collect();
    base.iter()
        .enumerate()
        .map(|(i, b)| {
            if base.iter().filter(|x| *x == b).count() > 1 {
                format!("{b}#{}", i + 1)
            } else {
                b.clone()
            }
        })
        .collect()
}

fn group_value(g: &Groups, i: usize) -> Option<f64> {
    [
        g.body_velocity,
        g.angular_rate,
        g.attitude,
        g.position,
        g.all,
    ][i]
}

fn ranked(mut rows: Vec<BoardRow>) -> Vec<BoardRow> {
    // Stable: ties and nulls keep row order; nulls and NaN last.
    rows.sort_by(|a, b| {
        let key = |v: Option<f64>| v.filter(|x| x.is_finite());
        match (key(a.rmse), key(b.rmse)) {
            (Some(x), Some(y)) => x.total_cmp(&y),
            (Some(_), None) => std::cmp::Ordering::Less,
            (None, Some(_)) => std::cmp::Ordering::Greater,
            (None, None) => std::cmp::Ordering::Equal,
        }
    });
    rows
}

/// The leaderboard of one flight (or the pool) from every checkpoint's summary of it.
fn board(name: &str, labels: &[String], sums: &[&Summary]) -> Board {
    let groups = GROUPS
        .iter()
        .enumerate()
        .map(|(i, (g, _))| {
            let mut os = Vec::new();
            let mut ro = Vec::new();
            for (l, s) in labels.iter().zip(sums) {
                os.push(BoardRow {
                    predictor: l.clone(),
                    rmse: group_value(&s.one_step.model, i),
                });
                if let Some(r) = &s.rollout {
                    ro.push(BoardRow {
                        predictor: l.clone(),
                        rmse: group_value(&r.model.whole_flight, i),
                    });
                }
            }
            if let Some(s) = sums.first() {
                os.push(BoardRow {
                    predictor: "Persistence".into(),
                    rmse: group_value(&s.one_step.persistence, i),
                });
                if let Some(r) = &s.rollout {
                    ro.push(BoardRow {
                        predictor: "Persistence".into(),
                        rmse: group_value(&r.persistence.whole_flight, i),
                    });
                }
            }
            for (l, s) in labels.iter().zip(sums) {
                if let Some(p) = &s.one_step.physics {
                    os.push(BoardRow {
                        predictor: format!("{l} physics-only"),
                        rmse: group_value(p, i),
                    });
                }
                if let Some(p) = s.rollout.as_ref().and_then(|r| r.physics.as_ref()) {
                    ro.push(BoardRow {
                        predictor: format!("{l} physics-only"),
                        rmse: group_value(&p.whole_flight, i),
                    });
                }
            }
            GroupBoard {
                group: g.to_string(),
                one_step: ranked(os),
                rollout: ranked(ro),
            }
        })
        .collect();
    Board {
        name: name.to_string(),
        groups,
    }
}

/// Builds the comparison of the checkpoints `models` (command-line order) from their
/// replays of the same flights (`results[m].flights[i]` is flight i for checkpoint m).
pub fn compare(models: &[ModelInfo], results: &[&ReplayResult]) -> Comparison {
    let labels = labels(models);
    let flight_sums: Vec<Vec<Summary>> = results.iter().map(|r| r.flight_summaries()).collect();
    let pooled: Vec<Summary> = results.iter().map(|r| r.pooled()).collect();
    let nf = results.first().map_or(0, |r| r.flights.len());
    let all = |m: usize, i: usize| flight_sums[m][i].one_step.model.all;

    let flights: Vec<CompareFlight> = (0..nf)
        .map(|i| {
            let vals: Vec<Option<f64>> = (0..models.len()).map(|m| all(m, i)).collect();
            let best = vals
                .iter()
                .enumerate()
                .filter_map(|(m, v)| v.filter(|x| x.is_finite()).map(|x| (m, x)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(m, _)| labels[m].clone());
            CompareFlight {
                name: results[0].flights[i].name.clone(),
                source: results[0].flights[i].source.display().to_string(),
                one_step_all: vals,
                persistence_all: flight_sums[0][i].one_step.persistence.all,
                rollout_all: (0..models.len())
                    .map(|m| {
                        flight_sums[m][i]
                            .rollout
                            .as_ref()
                            .and_then(|r| r.model.whole_flight.all)
                    })
                    .collect(),
                best,
            }
        })
        .collect();

    let mut pairs = Vec::new();
    for a in 0..models.len() {
        for b in a + 1..models.len() {
            let d: Vec<f64> = (0..nf)
                .filter_map(|i| Some(all(b, i)? - all(a, i)?))
                .collect();
            let p = paired(&d);
            let t_stat = match (p.mean_diff, p.sd) {
                (Some(m), Some(sd)) if sd > 0.0 && p.n >= 2 => Some(m / (sd / (p.n as f64).sqrt())),
                _ => None,
            };
            pairs.push(PairStat {
                a: labels[a].clone(),
                b: labels[b].clone(),
                n: p.n,
                mean_diff: p.mean_diff,
                sd: p.sd,
                ci95_low: p.ci95_low,
                ci95_high: p.ci95_high,
                t_crit: p.t_crit,
                t_stat,
                p_value: t_stat.map(|t| stats::t_two_sided_p(t, (p.n - 1) as f64)),
                p_holm: None,
                a_wins: d.iter().filter(|v| **v > 0.0).count(),
                b_wins: d.iter().filter(|v| **v < 0.0).count(),
                ties: d.iter().filter(|v| **v == 0.0).count(),
            });
        }
    }
    let with_p: Vec<usize> = (0..pairs.len())
        .filter(|&k| pairs[k].p_value.is_some())
        .collect();
    let ps: Vec<f64> = with_p.iter().filter_map(|&k| pairs[k].p_value).collect();
    for (&k, h) in with_p.iter().zip(stats::holm(&ps)) {
        pairs[k].p_holm = Some(h);
    }

    let wins = labels
        .iter()
        .enumerate()
        .map(|(m, l)| WinCount {
            label: l.clone(),
            best_on: flights
                .iter()
                .filter(|f| f.best.as_ref() == Some(l))
                .count(),
            beats_persistence: (0..nf)
                .filter(|&i| {
                    flight_sums[m][i]
                        .diff_vs_persistence
                        .is_some_and(|d| d.is_finite() && d > 0.0)
                })
                .count(),
            flights: nf,
        })
        .collect();

    let mut curves: Vec<(String, Vec<[f64; 2]>)> = labels
        .iter()
        .zip(&pooled)
        .filter_map(|(l, s)| {
            Some((
                l.clone(),
                s.rollout.as_ref()?.model.normalised_curve.clone(),
            ))
        })
        .collect();
    if let Some(r) = pooled.first().and_then(|s| s.rollout.as_ref()) {
        curves.push(("Persistence".into(), r.persistence.normalised_curve.clone()));
    }

    let pooled_refs: Vec<&Summary> = pooled.iter().collect();
    Comparison {
        metric: "one_step_all_rmse",
        models: labels
            .iter()
            .zip(models)
            .map(|(l, m)| CompareModel {
                label: l.clone(),
                info: m.clone(),
            })
            .collect(),
        pooled: board("pooled", &labels, &pooled_refs),
        flight_boards: (0..nf)
            .map(|i| {
                let s: Vec<&Summary> = flight_sums.iter().map(|f| &f[i]).collect();
                board(&results[0].flights[i].name, &labels, &s)
            })
            .collect(),
        pairs,
        flights,
        wins,
        curves,
    }
}

fn pval(v: Option<f64>) -> String {
    match v {
        Some(p) if p < 1e-4 => format!("{p:.1e}"),
        Some(p) => format!("{p:.4}"),
        None => "–".into(),
    }
}

/// The comparison tables: pooled leaderboard, pairwise differences, per flight.
pub fn tables(c: &Comparison) -> Vec<Table> {
    let mut out = Vec::new();
    // Pooled leaderboard: rows ranked by one-step all-state RMSE, every group beside.
    let all = &c.pooled.groups[4];
    let mut header = vec!["Rank".to_string(), "Predictor".to_string()];
    header.extend(
        [
            "Body velocity",
            "Angular rate",
            "Attitude",
            "Position",
            "All-state",
        ]
        .iter()
        .map(|s| format!("{s} (1-step)")),
    );
    header.push("All-state (rollout, whole flight)".into());
    let value = |rows: &[BoardRow], who: &str| {
        rows.iter()
            .find(|r| r.predictor == who)
            .and_then(|r| r.rmse)
    };
    let rows = all
        .one_step
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let mut row = vec![(k + 1).to_string(), r.predictor.clone()];
            for g in &c.pooled.groups {
                row.push(sig(value(&g.one_step, &r.predictor)));
            }
            row.push(sig(value(&all.rollout, &r.predictor)));
            row
        })
        .collect();
    let wins: Vec<String> = c
        .wins
        .iter()
        .map(|w| {
            format!(
                "{} best on {} of {} flights (beats Persistence on {})",
                w.label, w.best_on, w.flights, w.beats_persistence
            )
        })
        .collect();
    out.push(Table {
        title: format!(
            "Checkpoint comparison: pooled leaderboard of {} checkpoints on the same windows (RMSE; grouped values mix units)",
            c.models.len()
        ),
        header,
        rows,
        note: format!("Per-group rankings, pooled and per flight, are in report.json `comparison`. {}.", wins.join("; ")),
    });
    let header = [
        "A",
        "B",
        "Flights",
        "Mean Δ (B − A)",
        "95 % t interval",
        "p",
        "p (Holm)",
        "A better",
        "B better",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rows = c
        .pairs
        .iter()
        .map(|p| {
            vec![
                p.a.clone(),
                p.b.clone(),
                p.n.to_string(),
                sig(p.mean_diff),
                format!("[{}, {}]", sig(p.ci95_low), sig(p.ci95_high)),
                pval(p.p_value),
                pval(p.p_holm),
                p.a_wins.to_string(),
                p.b_wins.to_string(),
            ]
        })
        .collect();
    out.push(Table {
        title: "Checkpoint comparison: flight-level paired difference of one-step all-state RMSE".into(),
        header,
        rows,
        note: "Δ = RMSE(B) − RMSE(A) per flight; positive: A better. Two-sided 95 % Student t interval over flights; p two-sided, Holm-adjusted over all pairs.".into(),
    });
    let mut header = vec!["Flight".to_string()];
    header.extend(c.models.iter().map(|m| m.label.clone()));
    header.push("Persistence".into());
    header.push("Best".into());
    let rows = c
        .flights
        .iter()
        .map(|f| {
            let mut row = vec![f.name.clone()];
            row.extend(f.one_step_all.iter().map(|v| sig(*v)));
            row.push(sig(f.persistence_all));
            row.push(f.best.clone().unwrap_or_else(|| "–".into()));
            row
        })
        .collect();
    out.push(Table {
        title: "Checkpoint comparison per flight (one-step all-state RMSE)".into(),
        header,
        rows,
        note: format!(
            "The verdict and the tables after this comparison are those of the first --model, {}.",
            c.models.first().map_or("", |m| m.label.as_str())
        ),
    });
    out
}

/// Colours of the checkpoints (cycled), Persistence grey.
const PALETTE: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
];
const C_PERS: &str = "#7f7f7f";

/// The comparison block at the top of report.html: the tables, bars per flight for every
/// checkpoint and Persistence, and the pooled horizon curves overlaid.
pub(crate) fn html(c: &Comparison) -> String {
    use super::svg::{esc, legend, Axes};
    use std::fmt::Write as _;
    let mut o = String::from("<div class=\"compare\"><h2>Checkpoint comparison</h2>");
    o.push_str(&super::tables_html(&tables(c)));
    // Bars: one group per flight.
    let nf = c.flights.len().max(1);
    let k = c.models.len() + 1;
    let vals: Vec<Vec<f64>> = c
        .flights
        .iter()
        .map(|f| {
            f.one_step_all
                .iter()
                .chain(std::iter::once(&f.persistence_all))
                .map(|v| v.unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    let (log_y, y) = super::svg::bar_y_range(vals.iter().flatten().cloned());
    let longest = c
        .flights
        .iter()
        .map(|f| f.name.chars().count())
        .max()
        .unwrap_or(0) as f64;
    let bottom = 24.0 + 5.6 * longest * 0.64;
    let w = (160.0 + (14.0 * k as f64 + 12.0) * nf as f64).clamp(480.0, 1300.0);
    let ax = Axes {
        x: (0.0, nf as f64),
        y,
        log_y,
        size: (w, 230.0 + bottom),
        margin: (60.0, 10.0, 24.0, bottom),
        x_ticks: false,
    };
    let mut s = ax.open(
        "cmpbar",
        if log_y {
            "One-step all-state RMSE per flight and checkpoint (mixed units, log scale)"
        } else {
            "One-step all-state RMSE per flight and checkpoint (mixed units)"
        },
        "",
        "RMSE",
    );
    let base = ax.py(y.0);
    let slot = (ax.px(1.0) - ax.px(0.0)).max(1.0);
    let bw = (slot * 0.8 / k as f64).min(16.0);
    let colour = |m: usize| {
        if m + 1 == k {
            C_PERS
        } else {
            PALETTE[m % PALETTE.len()]
        }
    };
    for (i, row) in vals.iter().enumerate() {
        let cx = ax.px(i as f64 + 0.5);
        let x0 = cx - bw * k as f64 / 2.0;
        for (m, v) in row.iter().enumerate() {
            if v.is_finite() && (!log_y || *v > 0.0) {
                let yv = ax.py(*v);
                let _ = write!(
                    s,
                    r#"<rect x="{:.1}" y="{yv:.1}" width="{bw:.1}" height="{:.1}" fill="{}"><title>{}</title></rect>"#,
                    x0 + m as f64 * bw,
                    base - yv,
                    colour(m),
                    sig(Some(*v))
                );
            }
        }
        let _ = write!(
            s,
            r#"<text transform="translate({:.1} {:.1}) rotate(-40)" text-anchor="end" font-size="10">{}</text>"#,
            cx + 3.0,
            base + 12.0,
            esc(&c.flights[i].name)
        );
    }
    let mut items: Vec<(&str, &str)> = c
        .models
        .iter()
        .enumerate()
        .map(|(m, x)| (x.label.as_str(), colour(m)))
        .collect();
    items.push(("Persistence", C_PERS));
    s.push_str(&legend(70.0, 40.0, &items));
    s.push_str("</svg>");
    o.push_str(&s);
    // Pooled normalised horizon curves, overlaid.
    let pts: Vec<f64> = c
        .curves
        .iter()
        .flat_map(|(_, v)| v.iter().map(|p| p[1]))
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if !pts.is_empty() {
        let lo = pts.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = pts.iter().cloned().fold(0.0f64, f64::max);
        let tmax = c
            .curves
            .iter()
            .flat_map(|(_, v)| v.iter().map(|p| p[0]))
            .fold(0.2f64, f64::max);
        let ylo = 10f64.powf(lo.log10().floor());
        let ax = Axes {
            x: (0.0, tmax),
            y: (ylo, 10f64.powf(hi.log10().ceil()).max(ylo * 10.0)),
            log_y: true,
            size: (760.0, 360.0),
            margin: (60.0, 12.0, 24.0, 36.0),
            x_ticks: true,
        };
        let mut s = ax.open(
            "cmphz",
            "Pooled normalised rollout RMSE versus horizon, every checkpoint (log scale)",
            "horizon (s)",
            "normalised RMSE",
        );
        let mut items: Vec<(&str, &str)> = Vec::new();
        for (m, (label, curve)) in c.curves.iter().enumerate() {
            let col = if label == "Persistence" {
                C_PERS
            } else {
                colour(m)
            };
            let p: Vec<(f64, f64)> = curve.iter().map(|p| (p[0], p[1])).collect();
            s.push_str(&ax.line("cmphz", &p, col, 2.0, None));
            items.push((label.as_str(), col));
        }
        s.push_str(&legend(70.0, 40.0, &items));
        s.push_str("</svg>");
        o.push_str("<p class=\"note\">Pooled over all flights: errors divided by each checkpoint's training scaler S<sub>x</sub>, RMSE over the first h seconds and all 12 states.</p>");
        o.push_str(&s);
    }
    o.push_str("</div>");
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(dir: &str, history: usize) -> ModelInfo {
        ModelInfo {
            name: "m".into(),
            variant: "e5".into(),
            card_sha256: String::new(),
            dir: dir.into(),
            history,
            dt: 0.02,
            integrator: "euler".into(),
            has_physics: false,
            has_logvar: false,
            tau: None,
            training_profile: None,
            calibration_sha256: None,
            ensemble: None,
            switch: None,
        }
    }

    #[test]
    fn labels_are_folder_names_made_unique() {
        let l = labels(&[info("models/a", 50), info("x/a", 50), info("models/b/", 50)]);
        assert_eq!(l, ["a#1", "a#2", "b"]);
    }

    #[test]
    fn checkpoints_with_other_windows_are_refused_naming_both() {
        assert!(check_same_windows(&[info("a", 50), info("b", 50)]).is_ok());
        let e = check_same_windows(&[info("a", 50), info("b", 20)])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--model a has H = 50") && e.contains("--model b has H = 20"),
            "{e}"
        );
    }

    #[test]
    fn ranking_puts_nulls_and_nan_last_and_keeps_ties_in_order() {
        let row = |p: &str, v: Option<f64>| BoardRow {
            predictor: p.into(),
            rmse: v,
        };
        let r = ranked(vec![
            row("a", None),
            row("b", Some(2.0)),
            row("c", Some(f64::NAN)),
            row("d", Some(1.0)),
            row("e", Some(2.0)),
        ]);
        let order: Vec<&str> = r.iter().map(|x| x.predictor.as_str()).collect();
        assert_eq!(order, ["d", "b", "e", "a", "c"]);
    }
}
