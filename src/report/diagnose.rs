//! The diagnostics (src/diagnose) as report tables and lines: the ranked findings that
//! open the console summary, report.md and report.html, and the pooled envelope, noise
//! floor, regime, gate and wind-sensitivity tables after the summary tables.

use super::{sig, Report, Table};
use crate::diagnose::envelope::describe;
use crate::diagnose::Diagnostics;
use crate::metrics::Groups;

/// How many findings lead the summaries.
pub const TOP_FINDINGS: usize = 3;

/// The top findings, one line each ("1. ...").
pub fn finding_lines(r: &Report) -> Vec<String> {
    r.findings
        .iter()
        .take(TOP_FINDINGS)
        .enumerate()
        .map(|(k, f)| {
            format!(
                "{}. {} [{:.0} % of the error]",
                k + 1,
                f.text,
                f.contribution * 100.0
            )
        })
        .collect()
}

/// Each flight's envelope finding ("name: airspeed ...").
pub fn flight_envelope_lines(r: &Report) -> Vec<String> {
    r.flights
        .iter()
        .filter_map(|f| {
            let e = f.diagnostics.as_ref()?.envelope.as_ref()?;
            Some(format!("{}: {}", f.summary.name, e.finding.as_deref()?))
        })
        .collect()
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{:.1}", x * 100.0))
}

fn g3(g: &Groups) -> [Option<f64>; 3] {
    [g.body_velocity, g.angular_rate, g.attitude]
}

/// The diagnostic tables of the pool (empty when the diagnostics did not run).
pub fn tables(r: &Report) -> Vec<Table> {
    let Some(d) = &r.pooled.diagnostics else {
        return Vec::new();
    };
    let mut out = Vec::new();
    envelope_table(d, &mut out);
    noise_table(d, &mut out);
    regime_table(d, &mut out);
    gate_table(d, &mut out);
    wind_table(d, &mut out);
    out
}

fn envelope_table(d: &Diagnostics, out: &mut Vec<Table>) {
    let Some(e) = &d.envelope else { return };
    let rows = e
        .quantities
        .iter()
        .map(|q| {
            vec![
                q.name.to_string(),
                q.unit.to_string(),
                format!("{} – {}", sig(Some(q.trained[0])), sig(Some(q.trained[1]))),
                format!(
                    "{} – {}",
                    sig(Some(q.trained_min_max[0])),
                    sig(Some(q.trained_min_max[1]))
                ),
                q.flight.map_or("–".into(), |f| {
                    format!("{} – {}", sig(Some(f[0])), sig(Some(f[1])))
                }),
                pct(q.outside_fraction),
                pct(q.tail_fraction),
                sig(q.farthest_excursion),
            ]
        })
        .collect();
    let (i, o) = (&e.one_step_inside, &e.one_step_outside);
    out.push(Table {
        title: "Training envelope, pooled (card envelope: min–max and 0.5–99.5 % of the training windows)".into(),
        header: ["Quantity", "Unit", "Trained 0.5–99.5 %", "Trained min – max", "Here min – max", "Outside %", "Tail %", "Farthest (× trained width)"]
            .map(String::from)
            .to_vec(),
        rows,
        note: format!(
            "Outside: {} (values training never saw). Tail: beyond the trained 0.5–99.5 % (about 1 % on a flight drawn like the training flights). {} windows inside every range, {} outside some (body velocity / angular rate one-step RMSE, model vs Persistence: inside {} / {} vs {} / {}; outside {} / {} vs {} / {}).{}",
            e.outside_rule,
            i.windows,
            o.windows,
            sig(i.model.body_velocity),
            sig(i.model.angular_rate),
            sig(i.persistence.body_velocity),
            sig(i.persistence.angular_rate),
            sig(o.model.body_velocity),
            sig(o.model.angular_rate),
            sig(o.persistence.body_velocity),
            sig(o.persistence.angular_rate),
            crate::diagnose::envelope::ranked(&e.quantities)
                .first()
                .and_then(|q| describe(q))
                .map_or(String::new(), |t| format!(" Farthest out: {t}."))
        ),
    });
}

fn noise_table(d: &Diagnostics, out: &mut Vec<Table>) {
    let n = &d.noise_floor;
    let names = ustar_episode::STATE_NAMES;
    let rows = (0..12)
        .map(|j| {
            vec![
                names[j].to_string(),
                sig(n.sigma.0[j]),
                sig(n.sigma_second.0[j]),
                match n.white[j] {
                    Some(true) => "yes".into(),
                    Some(false) => "no".into(),
                    None => "–".into(),
                },
                sig(n.sigma_lag1.0[j]),
                n.lag1_autocorrelation.0[j].map_or("–".into(), |x| format!("{x:.2}")),
                sig(n.persistence_headroom.0[j]),
            ]
        })
        .collect();
    let groups: Vec<String> = n
        .groups
        .iter()
        .map(|g| {
            format!(
                "{}: floor {}, model {}, Persistence {} ({}× the floor)",
                g.group.replace('_', " "),
                sig(g.floor),
                sig(g.model),
                sig(g.persistence),
                g.persistence_over_floor
                    .map_or("–".into(), |x| format!("{x:.2}"))
            )
        })
        .collect();
    out.push(Table {
        title: "Noise floor of the recorded states, pooled (σ_n from the differenced series; docs/metrics.md)".into(),
        header: ["State", "σ_n = √((γ₀−γ₁)/3)", "from Δ²y", "white", "√(−γ₁)", "lag-1 autocorr. of Δy", "Persistence RMSE − σ_n"]
            .map(String::from)
            .to_vec(),
        rows,
        note: format!(
            "No predictor of the next recorded value can beat σ_n where the noise is white (σ_n from first and second differences agree within 15 %; a rough signal, e.g. turbulence-driven rates, gives a smaller second-difference value). {}.",
            groups.join("; ")
        ),
    });
}

fn regime_table(d: &Diagnostics, out: &mut Vec<Table>) {
    let mut rows = Vec::new();
    for v in &d.regimes.variables {
        for b in &v.bins {
            let lo = b.range[0].map_or("–".into(), |x| format!("{x}"));
            let hi = b.range[1].map_or("∞".into(), |x| format!("{x}"));
            let mut row = vec![
                v.variable.replace('_', " "),
                format!("{lo}–{hi} {}", v.unit),
                b.one_step.windows.to_string(),
            ];
            let m = g3(&b.one_step.model);
            let p = g3(&b.one_step.persistence);
            let ph = b.one_step.physics.as_ref().map(g3);
            for k in 0..3 {
                row.push(sig(m[k]));
                row.push(sig(p[k]));
                row.push(sig(ph.and_then(|x| x[k])));
            }
            rows.push(row);
        }
    }
    let hm = &d.regimes.high_manoeuvre;
    let mut row = vec![
        "high manoeuvre".into(),
        format!("{} segments, {:.1} s", hm.segments, hm.seconds),
        hm.one_step.windows.to_string(),
    ];
    let m = g3(&hm.one_step.model);
    let p = g3(&hm.one_step.persistence);
    let ph = hm.one_step.physics.as_ref().map(g3);
    for k in 0..3 {
        row.push(sig(m[k]));
        row.push(sig(p[k]));
        row.push(sig(ph.and_then(|x| x[k])));
    }
    rows.push(row);
    let mut header: Vec<String> = ["Variable", "Bin", "Windows"].map(String::from).to_vec();
    for g in ["body vel.", "ang. rate", "attitude"] {
        for w in ["model", "Persistence", "physics"] {
            header.push(format!("{g} {w}"));
        }
    }
    out.push(Table {
        title: "One-step RMSE by regime, pooled (bins at the window's current sample; docs/metrics.md)".into(),
        header,
        rows,
        note: format!(
            "High-manoeuvre fast-state (v, w, p, q, r) RMSE: model {}, Persistence {}, physics-only {}.",
            sig(hm.fast_state_rmse.model),
            sig(hm.fast_state_rmse.persistence),
            sig(hm.fast_state_rmse.physics)
        ),
    });
}

fn gate_table(d: &Diagnostics, out: &mut Vec<Table>) {
    let Some(g) = &d.gate else { return };
    let rows = g
        .channels
        .iter()
        .map(|c| {
            let q = |p: f64| {
                c.quantiles
                    .iter()
                    .find(|x| (x[0] - p).abs() < 1e-12)
                    .map(|x| x[1])
            };
            vec![
                c.channel.to_string(),
                format!("{:.4}", c.mean),
                format!("{:.4}", c.sd),
                format!("{:.4}", c.min),
                sig(q(0.05)),
                sig(q(0.5)),
                sig(q(0.95)),
                c.spearman_wind.map_or("–".into(), |x| format!("{x:.3}")),
                c.spearman_physics_mismatch
                    .map_or("–".into(), |x| format!("{x:.3}")),
                c.high_minus_low_wind
                    .map_or("–".into(), |x| format!("{x:.4}")),
            ]
        })
        .collect();
    out.push(Table {
        title: format!("Trust gate, pooled over {} windows (paper §4.4)", g.windows),
        header: ["Channel", "Mean", "SD", "Min", "q05", "Median", "q95", "ρ with wind speed", "ρ with physics mismatch", "High − low wind"]
            .map(String::from)
            .to_vec(),
        rows,
        note: format!(
            "Spearman ρ over the windows; physics mismatch = |physics-only one-step error| of the channel; low wind: |wind| ≤ {} m/s, high wind: ≥ {} m/s (lower and upper quartile).",
            sig(g.low_wind_max),
            sig(g.high_wind_min)
        ),
    });
}

fn wind_table(d: &Diagnostics, out: &mut Vec<Table>) {
    let Some(w) = &d.wind_sweep else { return };
    let rows = w
        .rows
        .iter()
        .map(|r| {
            let m = &r.metrics;
            vec![
                r.label.clone(),
                sig(m.one_step_model.body_velocity),
                sig(m.one_step_model.angular_rate),
                sig(m.one_step_persistence.body_velocity),
                sig(m.one_step_physics.and_then(|g| g.body_velocity)),
                sig(m.one_step_physics.and_then(|g| g.angular_rate)),
                sig(m.rollout_model_all),
                sig(m.rollout_model_position),
                sig(m.rollout_physics_all),
            ]
        })
        .collect();
    out.push(Table {
        title: format!("Wind-estimate sensitivity, pooled (seed {})", w.seed),
        header: [
            "Wind",
            "Model body vel.",
            "Model ang. rate",
            "Persistence body vel.",
            "Physics body vel.",
            "Physics ang. rate",
            "Rollout all",
            "Rollout pos. (m)",
            "Physics rollout all",
        ]
        .map(String::from)
        .to_vec(),
        rows,
        note: "One-step RMSE and whole-flight rollout RMSE with the recorded wind perturbed; Persistence does not use the wind.".into(),
    });
}
