//! report.html: one self-contained page (inline CSS and SVG, no scripts) with the
//! summary tables, a flight-wise bar chart against Persistence (paper Fig. 15), the
//! normalised horizon curves (Fig. 9), the coverage diagram (Fig. 11) and per-state
//! overlays of recorded, one-step and rollout trajectories for every flight.

use std::fmt::Write as _;

use super::svg::{decimate, esc, legend, Axes};
use super::{markdown_tables_html, sig, Report};
use crate::replay::ReplayResult;
use ustar_episode::STATE_NAMES;

const C_MODEL: &str = "#1f77b4";
const C_PERS: &str = "#7f7f7f";
const C_PHYS: &str = "#2ca02c";
const C_REC: &str = "#111111";
const C_ROLL: &str = "#ff7f0e";

const UNITS: [&str; 12] = [
    "m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s", "rad", "rad", "rad", "m", "m", "m",
];

/// Renders the page.
/// The verdict block at the top of the page (verdict.rs decides, this renders).
fn verdict_html(r: &Report) -> String {
    let (head, per_flight) = super::verdict_lines(r);
    let mut o = String::from("<div class=\"verdict\"><h2>Verdict</h2><p>");
    for l in &head {
        let _ = write!(o, "{}<br>", esc(l.trim_start()));
    }
    o.push_str("</p><ul>");
    for l in &per_flight {
        let _ = write!(o, "<li>{}</li>", esc(l));
    }
    o.push_str("</ul></div>");
    o
}

pub fn render(r: &Report, result: &ReplayResult) -> String {
    let mut o = String::new();
    let _ = write!(
        o,
        r#"<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>ustar replay: {}</title><style>
body{{font-family:sans-serif;margin:24px;max-width:1400px;color:#222}}
table{{border-collapse:collapse;margin:8px 0 16px}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}
th{{background:#f0f0f0}}td:first-child,th:first-child{{text-align:left}}
.warn{{background:#fff6e0;border:1px solid #e0b040;padding:8px 12px}}
.grid{{display:flex;flex-wrap:wrap;gap:6px}} details{{margin:8px 0}} summary{{cursor:pointer;font-weight:bold}}
.note{{color:#555;font-size:90%}}
.verdict{{background:#eef4ff;border:1px solid #7090d0;padding:4px 12px;margin:8px 0}}
.findings{{background:#fff0f0;border:1px solid #d07070;padding:4px 12px;margin:8px 0}}
</style></head><body>"#,
        esc(&r.model.name)
    );
    let _ = write!(
        o,
        "<h1>ustar replay: {} ({}) on {} flight(s)</h1><p class=\"note\">Checkpoint <code>{}</code>, model.json sha256 <code>{}</code>, H = {}, dt = {} s, integrator {}.</p>",
        esc(&r.model.name),
        esc(&r.model.variant),
        r.flights.len(),
        esc(&r.model.dir),
        esc(&r.model.card_sha256),
        r.model.history,
        r.model.dt,
        esc(&r.model.integrator)
    );
    if let Some(l) = super::switch_line(r) {
        let _ = write!(o, "<p class=\"note\">{}</p>", esc(&l));
    }
    if let Some(c) = &r.comparison {
        o.push_str(&super::compare::html(c));
    }
    o.push_str(&super::diagnose_html::findings_html(r));
    o.push_str(&verdict_html(r));
    // Warnings first: they qualify every number below.
    let mut warns: Vec<String> = r
        .warnings
        .iter()
        .map(|w| {
            format!(
                "<code>{}</code>: {}",
                esc(&w.source.display().to_string()),
                esc(&w.message)
            )
        })
        .collect();
    for f in &r.flights {
        if let Some(k) = f
            .summary
            .rollout
            .as_ref()
            .and_then(|ro| ro.model.diverged_at_step)
        {
            warns.push(format!(
                "{}: the model's rollout became non-finite at step {k}; later horizons are blank",
                esc(&f.summary.name)
            ));
        }
    }
    if warns.is_empty() {
        o.push_str("<p class=\"note\">Input warnings: none (every input row was used).</p>");
    } else {
        let _ = write!(
            o,
            "<div class=\"warn\"><b>Input warnings ({})</b><ul>",
            warns.len()
        );
        for w in &warns {
            let _ = write!(o, "<li>{w}</li>");
        }
        o.push_str("</ul></div>");
    }
    o.push_str(&markdown_tables_html(r));
    o.push_str(&super::diagnose_html::sections_html(r, result));

    o.push_str("<h2>Flight-wise one-step all-state RMSE against Persistence</h2>");
    o.push_str(&bar_chart(r));
    if r.rollout {
        o.push_str("<h2>Normalised recursive rollout RMSE versus horizon</h2><p class=\"note\">Errors divided by the training scaler S<sub>x</sub>; RMSE over the first h seconds and all 12 states. Thin lines: flights; thick: mean over all flights, drawn only up to the horizon every flight reaches (the shortest flight), so its population never changes; band: ± one standard deviation (lower end clipped to the smallest flight where it would be ≤ 0).</p>");
        o.push_str(&horizon_chart(r));
    }
    if let Some(s) = &r.severity {
        o.push_str(&super::severity::html(s));
    }
    if let Some(svg) = super::intervals::horizon_coverage_svg(r) {
        o.push_str("<h2>Coverage of the rollout intervals versus horizon</h2>");
        o.push_str(&svg);
    }
    if r.pooled.uncertainty.is_some() {
        o.push_str("<h2>Coverage of the one-step prediction intervals</h2>");
        o.push_str(&coverage_chart(r));
    }
    o.push_str("<h2>Per-state trajectories</h2><p class=\"note\">Recorded (black), one-step prediction (blue) and recursive rollout (orange, clipped to the plotted range) for each flight. Long flights are thinned for plotting.</p>");
    for (i, f) in result.flights.iter().enumerate() {
        let Some(tr) = &f.traces else { continue };
        let _ = write!(o, "<details{}><summary>{} — {} samples, one-step all-state RMSE {} (Persistence {})</summary><div class=\"grid\">", if i == 0 { " open" } else { "" }, esc(&f.name), f.samples, sig(r.flights[i].summary.one_step.model.all), sig(r.flights[i].summary.one_step.persistence.all));
        for j in 0..12 {
            o.push_str(&state_panel(&format!("f{i}s{j}"), j, tr, result.history));
        }
        o.push_str("</div></details>");
    }
    o.push_str("<p class=\"note\">Written by ustar replay. Grouped RMSE, NLL and MPIW combine states with different units and are descriptive.</p></body></html>\n");
    o
}

fn bar_chart(r: &Report) -> String {
    let n = r.flights.len().max(1);
    let vals: Vec<(f64, f64)> = r
        .flights
        .iter()
        .map(|f| {
            (
                f.summary.one_step.model.all.unwrap_or(f64::NAN),
                f.summary.one_step.persistence.all.unwrap_or(f64::NAN),
            )
        })
        .collect();
    let (log_y, y) = super::svg::bar_y_range(vals.iter().flat_map(|(a, b)| [*a, *b]));
    let w = (160.0 + 48.0 * n as f64).clamp(480.0, 1300.0);
    // Full flight labels, rotated: the bottom margin grows with the longest one.
    let longest = r
        .flights
        .iter()
        .map(|f| f.summary.name.chars().count())
        .max()
        .unwrap_or(0) as f64;
    let bottom = 24.0 + 5.6 * longest * 0.64;
    let ax = Axes {
        x: (0.0, n as f64),
        y,
        log_y,
        size: (w, 230.0 + bottom),
        margin: (60.0, 10.0, 24.0, bottom),
        x_ticks: false,
    };
    let title = if log_y {
        "One-step all-state RMSE per flight (mixed units, log scale)"
    } else {
        "One-step all-state RMSE per flight (mixed units)"
    };
    let mut s = ax.open("bar", title, "", "RMSE");
    let base = ax.py(y.0);
    let slot = (ax.px(1.0) - ax.px(0.0)).max(1.0);
    let bw = (slot * 0.35).min(22.0);
    for (i, (m, p)) in vals.iter().enumerate() {
        let cx = ax.px(i as f64 + 0.5);
        for (k, (v, c)) in [(*m, C_MODEL), (*p, C_PERS)].iter().enumerate() {
            if v.is_finite() && (!log_y || *v > 0.0) {
                let x = cx - bw + k as f64 * bw;
                let y = ax.py(*v);
                let _ = write!(
                    s,
                    r#"<rect x="{x:.1}" y="{y:.1}" width="{bw:.1}" height="{:.1}" fill="{c}"><title>{}</title></rect>"#,
                    base - y,
                    sig(Some(*v))
                );
            }
        }
        let name = &r.flights[i].summary.name;
        let _ = write!(
            s,
            r#"<text transform="translate({:.1} {:.1}) rotate(-40)" text-anchor="end" font-size="10">{}</text>"#,
            cx + 3.0,
            base + 12.0,
            esc(name)
        );
    }
    s.push_str(&legend(
        70.0,
        40.0,
        &[
            (&r.model.variant.to_uppercase(), C_MODEL),
            ("Persistence", C_PERS),
        ],
    ));
    s.push_str("</svg>");
    s
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let sd = if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    (m, sd)
}

fn horizon_chart(r: &Report) -> String {
    type Pick = fn(&crate::replay::RolloutReport) -> Option<&crate::metrics::RolloutSummary>;
    let preds: [(&str, &str, Pick); 3] = [
        ("model", C_MODEL, |ro| Some(&ro.model)),
        ("Persistence", C_PERS, |ro| Some(&ro.persistence)),
        ("Physics-only", C_PHYS, |ro| ro.physics.as_ref()),
    ];
    let mut all: Vec<f64> = Vec::new();
    let mut tmax: f64 = 0.2;
    for f in &r.flights {
        if let Some(ro) = &f.summary.rollout {
            for (_, _, pick) in &preds {
                if let Some(s) = pick(ro) {
                    for p in &s.normalised_curve {
                        if p[1] > 0.0 && p[1].is_finite() {
                            all.push(p[1]);
                        }
                        tmax = tmax.max(p[0]);
                    }
                }
            }
        }
    }
    if all.is_empty() {
        return "<p>No rollout curve (flights shorter than H + 0.2 s).</p>".into();
    }
    let lo = all.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = all.iter().cloned().fold(0.0f64, f64::max);
    let ylo = 10f64.powf(lo.log10().floor());
    let yhi = 10f64.powf(hi.log10().ceil()).max(ylo * 10.0);
    let ax = Axes {
        x: (0.0, tmax),
        y: (ylo, yhi),
        log_y: true,
        size: (760.0, 360.0),
        margin: (60.0, 12.0, 24.0, 36.0),
        x_ticks: true,
    };
    let mut s = ax.open(
        "hz",
        "Normalised rollout RMSE (log scale)",
        "horizon (s)",
        "normalised RMSE",
    );
    let mut leg: Vec<(String, &str)> = Vec::new();
    for (label, color, pick) in &preds {
        let curves: Vec<&Vec<[f64; 2]>> = r
            .flights
            .iter()
            .filter_map(|f| {
                f.summary
                    .rollout
                    .as_ref()
                    .and_then(|ro| pick(ro))
                    .map(|s| &s.normalised_curve)
            })
            .collect();
        if curves.is_empty() {
            continue;
        }
        for c in &curves {
            let pts: Vec<(f64, f64)> = c.iter().map(|p| (p[0], p[1])).collect();
            s.push_str(
                &ax.line("hz", &pts, color, 0.6, None)
                    .replace("<path ", "<path stroke-opacity=\"0.35\" "),
            );
        }
        let longest = curves.iter().map(|c| c.len()).max().unwrap_or(0);
        let (mut xs, mut ms, mut lo, mut hi) = (vec![], vec![], vec![], vec![]);
        for i in 0..longest {
            let v: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.get(i).map(|p| p[1]))
                .filter(|v| v.is_finite())
                .collect();
            // The mean keeps one population: it stops where the shortest flight ends.
            if v.len() < curves.len() {
                break;
            }
            let t = curves
                .iter()
                .find_map(|c| c.get(i).map(|p| p[0]))
                .unwrap_or(0.0);
            let (m, sd) = mean_sd(&v);
            // On the log axis a lower end at or below zero is clipped to the smallest flight.
            let vmin = v.iter().cloned().fold(f64::INFINITY, f64::min);
            xs.push(t);
            ms.push(m);
            lo.push(if m - sd > 0.0 { m - sd } else { vmin });
            hi.push(m + sd);
        }
        s.push_str(&ax.band("hz", &xs, &lo, &hi, color, 0.15));
        let pts: Vec<(f64, f64)> = xs.iter().cloned().zip(ms.iter().cloned()).collect();
        s.push_str(&ax.line("hz", &pts, color, 2.2, None));
        leg.push((
            if *label == "model" {
                r.model.variant.to_uppercase()
            } else {
                label.to_string()
            },
            color,
        ));
    }
    let items: Vec<(&str, &str)> = leg.iter().map(|(a, b)| (a.as_str(), *b)).collect();
    s.push_str(&legend(70.0, 40.0, &items));
    s.push_str("</svg>");
    s
}

fn coverage_chart(r: &Report) -> String {
    let ax = Axes {
        x: (0.0, 1.0),
        y: (0.0, 1.0),
        log_y: false,
        size: (420.0, 400.0),
        margin: (56.0, 12.0, 24.0, 40.0),
        x_ticks: true,
    };
    let mut s = ax.open(
        "cov",
        "Nominal vs observed coverage (one-step)",
        "nominal coverage",
        "observed coverage (PICP)",
    );
    s.push_str(&ax.line("cov", &[(0.0, 0.0), (1.0, 1.0)], "#444", 1.0, Some("5 4")));
    let mut flight_leg: Vec<(String, &str)> = Vec::new();
    for (i, f) in r.flights.iter().enumerate() {
        if let Some(u) = &f.summary.uncertainty {
            let c = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = u.calibration_curve.iter().map(|p| (p[0], p[1])).collect();
            s.push_str(&ax.line("cov", &pts, c, 1.0, None));
            flight_leg.push((f.summary.name.clone(), c));
        }
    }
    if let Some(u) = &r.pooled.uncertainty {
        let pts: Vec<(f64, f64)> = u.calibration_curve.iter().map(|p| (p[0], p[1])).collect();
        s.push_str(&ax.line("cov", &pts, C_MODEL, 2.2, None));
        for (x, y) in &pts {
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{C_MODEL}"><title>nominal {x}: observed {}</title></circle>"#,
                ax.px(*x),
                ax.py(*y),
                sig(Some(*y))
            );
        }
    }
    s.push_str(&legend(
        66.0,
        40.0,
        &[("pooled", C_MODEL), ("ideal", "#444")],
    ));
    s.push_str("</svg>");
    // The per-flight lines' legend, one line each, beside the diagram.
    s.push_str(
        "<div class=\"note\" style=\"display:inline-block;vertical-align:top;margin-left:12px\">",
    );
    for (name, c) in &flight_leg {
        let _ = write!(
            s,
            "<div><span style=\"display:inline-block;width:14px;height:3px;background:{c};vertical-align:middle\"></span> {}</div>",
            esc(name)
        );
    }
    s.push_str("</div>");
    s
}

/// Line colours of the per-flight coverage curves.
const PALETTE: [&str; 8] = [
    "#1f77b4", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
];

const TAU: f64 = std::f64::consts::TAU;

/// `a` wrapped into (-π, π].
fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > std::f64::consts::PI {
        w - TAU
    } else {
        w
    }
}

/// A heading series made continuous (no ±π jumps), for display.
fn unwrap_series(v: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len());
    let mut prev: Option<(f64, f64)> = None; // (raw, unwrapped)
    for &x in v {
        let u = match prev {
            Some((raw, un)) if x.is_finite() && raw.is_finite() => un + wrap_pi(x - raw),
            _ => x,
        };
        out.push(u);
        if x.is_finite() {
            prev = Some((x, u));
        }
    }
    out
}

fn state_panel(id: &str, j: usize, tr: &crate::replay::Traces, h: usize) -> String {
    let n = tr.t.len();
    // psi (index 8) is unwrapped for display: the recorded heading made continuous, the
    // one-step predictions placed beside it, the rollout made continuous from its start.
    let psi = j == 8;
    let rec_full: Vec<f64> = tr.recorded.iter().map(|x| x[j]).collect();
    let rec_full = if psi {
        unwrap_series(&rec_full)
    } else {
        rec_full
    };
    let idx = decimate(n, 300);
    let rec: Vec<(f64, f64)> = idx.iter().map(|&i| (tr.t[i], rec_full[i])).collect();
    let k = tr.one_step.mean.len();
    let oidx = decimate(k, 300);
    let one: Vec<(f64, f64)> = oidx
        .iter()
        .map(|&i| {
            let v = tr.one_step.mean[i][j];
            let v = if psi && h + i < n {
                rec_full[h + i] + wrap_pi(v - tr.recorded[h + i][j])
            } else {
                v
            };
            (tr.t[h + i], v)
        })
        .collect();
    let roll: Vec<(f64, f64)> = tr
        .rollout
        .as_ref()
        .map(|ro| {
            let raw: Vec<f64> = ro.mean.iter().map(|x| x[j]).collect();
            let vals = if psi && !raw.is_empty() && h < n {
                let u = unwrap_series(&raw);
                let shift = TAU * ((rec_full[h] - u[0]) / TAU).round();
                u.iter().map(|v| v + shift).collect()
            } else {
                raw
            };
            decimate(ro.mean.len(), 300)
                .iter()
                .map(|&i| (tr.t[h + i], vals[i]))
                .collect()
        })
        .unwrap_or_default();
    let ys: Vec<f64> = rec
        .iter()
        .chain(one.iter())
        .map(|p| p.1)
        .filter(|v| v.is_finite())
        .collect();
    let (mut lo, mut hi) = ys
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        lo = -1.0;
        hi = 1.0;
    }
    let pad = ((hi - lo) * 0.15).max(1e-6 * hi.abs().max(1.0));
    let ax = Axes {
        x: (tr.t[0], tr.t[n - 1].max(tr.t[0] + 1e-9)),
        y: (lo - pad, hi + pad),
        log_y: false,
        size: (340.0, 190.0),
        margin: (58.0, 8.0, 20.0, 30.0),
        x_ticks: true,
    };
    let mut s = ax.open(
        id,
        &if psi {
            format!("{} ({}, unwrapped)", STATE_NAMES[j], UNITS[j])
        } else {
            format!("{} ({})", STATE_NAMES[j], UNITS[j])
        },
        "t (s)",
        "",
    );
    s.push_str(&ax.line(id, &rec, C_REC, 1.2, None));
    s.push_str(&ax.line(id, &one, C_MODEL, 1.0, Some("4 2")));
    s.push_str(&ax.line(id, &roll, C_ROLL, 1.2, None));
    let mut items = vec![("recorded", C_REC), ("one-step", C_MODEL)];
    if !roll.is_empty() {
        items.push(("rollout", C_ROLL));
    }
    s.push_str(&legend(64.0, 32.0, &items).replace("<text ", "<text font-size=\"9\" "));
    s.push_str("</svg>");
    s
}
