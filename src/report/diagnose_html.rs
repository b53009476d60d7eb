//! The diagnostics in report.html: the ranked findings at the top of the page, then the
//! diagnostic tables, the regime small multiples, the wind-sensitivity curves and a
//! gate-over-time heatmap per flight (paper Fig. 13).

use std::fmt::Write as _;

use super::diagnose::{finding_lines, flight_envelope_lines, tables};
use super::svg::{decimate, esc, legend, Axes};
use super::{sig, Report};
use crate::diagnose::Diagnostics;
use crate::metrics::Groups;
use crate::replay::ReplayResult;

const C_MODEL: &str = "#1f77b4";
const C_PERS: &str = "#7f7f7f";
const C_PHYS: &str = "#2ca02c";

/// The findings block (empty without diagnostics).
pub fn findings_html(r: &Report) -> String {
    let fl = finding_lines(r);
    if fl.is_empty() {
        return String::new();
    }
    let mut o = String::from(
        "<div class=\"findings\"><h2>Findings</h2><p class=\"note\">Ranked by their share of the model's one-step squared error (each state in units of Persistence's error on it; docs/metrics.md).</p><ol>",
    );
    for l in &r.findings[..fl.len()] {
        let _ = write!(
            o,
            "<li>{} <span class=\"note\">[{:.0} % of the error]</span></li>",
            esc(&l.text),
            l.contribution * 100.0
        );
    }
    o.push_str("</ol>");
    let fe = flight_envelope_lines(r);
    if !fe.is_empty() {
        o.push_str("<p class=\"note\">Per flight:</p><ul>");
        for l in fe {
            let _ = write!(o, "<li>{}</li>", esc(&l));
        }
        o.push_str("</ul>");
    }
    o.push_str("</div>");
    o
}

/// The diagnostic tables and plots (empty without diagnostics).
pub fn sections_html(r: &Report, result: &ReplayResult) -> String {
    let Some(d) = &r.pooled.diagnostics else {
        return String::new();
    };
    let mut o = String::new();
    for t in tables(r) {
        o.push_str(&super::tables_html(std::slice::from_ref(&t)));
    }
    o.push_str("<h2>One-step RMSE by regime, pooled</h2><p class=\"note\">Model (blue), Persistence (grey), physics-only (green) per bin; log scale; bins without windows are absent.</p><div class=\"grid\">");
    o.push_str(&regime_plots(d));
    o.push_str("</div>");
    if d.wind_sweep.is_some() {
        o.push_str("<h2>Wind-estimate sensitivity, pooled</h2><p class=\"note\">One-step body-velocity RMSE against severity; dotted: the recorded wind. Persistence does not use the wind.</p><div class=\"grid\">");
        o.push_str(&wind_plots(d));
        o.push_str("</div>");
    }
    if d.gate.is_some() {
        o.push_str("<h2>Trust gate over time</h2><p class=\"note\">Gate α per channel (rows u, v, w, p, q, r) over each flight's one-step windows; dark = low (residual suppressed), light = high. Long flights are thinned.</p>");
        for (i, f) in result.flights.iter().enumerate() {
            let Some(g) = f.traces.as_ref().and_then(|t| t.one_step.gate.as_ref()) else {
                continue;
            };
            let t0 = f.traces.as_ref().map_or(0.0, |t| t.t[0]);
            o.push_str(&heatmap(
                &format!("gh{i}"),
                &f.name,
                g,
                t0,
                result.history,
                result.dt,
            ));
        }
    }
    o
}

fn group_of(g: &Groups, k: usize) -> Option<f64> {
    [g.body_velocity, g.angular_rate][k]
}

fn regime_plots(d: &Diagnostics) -> String {
    let mut o = String::new();
    for (k, gname) in ["body velocity (m/s)", "angular rate (rad/s)"]
        .iter()
        .enumerate()
    {
        for v in &d.regimes.variables {
            let n = v.bins.len();
            if n == 0 {
                continue;
            }
            let vals: Vec<[Option<f64>; 3]> = v
                .bins
                .iter()
                .map(|b| {
                    [
                        group_of(&b.one_step.model, k),
                        group_of(&b.one_step.persistence, k),
                        b.one_step.physics.as_ref().and_then(|p| group_of(p, k)),
                    ]
                })
                .collect();
            let fin: Vec<f64> = vals
                .iter()
                .flatten()
                .flatten()
                .copied()
                .filter(|x| x.is_finite() && *x > 0.0)
                .collect();
            if fin.is_empty() {
                continue;
            }
            let lo = fin.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = fin.iter().copied().fold(0.0f64, f64::max);
            let ax = Axes {
                x: (0.0, n as f64),
                y: (
                    10f64.powf(lo.log10().floor()),
                    10f64.powf(hi.log10().ceil()),
                ),
                log_y: true,
                size: (270.0, 210.0),
                margin: (48.0, 8.0, 22.0, 46.0),
                x_ticks: false,
            };
            let id = format!("rg{k}{}", v.variable);
            let mut s = ax.open(
                &id,
                &format!("{} by {}", gname, v.variable.replace('_', " ")),
                &format!("bin ({})", v.unit),
                "RMSE",
            );
            for (c, color) in [C_MODEL, C_PERS, C_PHYS].iter().enumerate() {
                let pts: Vec<(f64, f64)> = vals
                    .iter()
                    .enumerate()
                    .map(|(i, r)| (i as f64 + 0.5, r[c].unwrap_or(f64::NAN)))
                    .collect();
                s.push_str(&ax.line(&id, &pts, color, 1.5, None));
                for (x, y) in pts.iter().filter(|p| p.1.is_finite() && p.1 > 0.0) {
                    let _ = write!(
                        s,
                        r#"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="{color}"><title>{}</title></circle>"#,
                        ax.px(*x),
                        ax.py(*y),
                        sig(Some(*y))
                    );
                }
            }
            for (i, b) in v.bins.iter().enumerate() {
                let lo = b.range[0].map_or(String::new(), |x| format!("{x}"));
                let hi = b.range[1].map_or("∞".to_string(), |x| format!("{x}"));
                let _ = write!(
                    s,
                    r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="9">{}</text>"#,
                    ax.px(i as f64 + 0.5),
                    210.0 - 46.0 + 12.0,
                    esc(&format!("{lo}–{hi}"))
                );
            }
            s.push_str("</svg>");
            o.push_str(&s);
        }
    }
    o
}

fn wind_plots(d: &Diagnostics) -> String {
    let Some(w) = &d.wind_sweep else {
        return String::new();
    };
    let rec = w.rows.iter().find(|r| r.kind == "recorded");
    let mut o = String::new();
    for (kind, unit) in [
        ("bias", "m/s"),
        ("noise", "m/s"),
        ("delay", "s"),
        ("scale", "factor"),
    ] {
        let rows: Vec<_> = w.rows.iter().filter(|r| r.kind == kind).collect();
        if rows.is_empty() {
            continue;
        }
        let series =
            |f: &dyn Fn(&crate::diagnose::wind::SweepMetrics) -> Option<f64>| -> Vec<(f64, f64)> {
                rows.iter()
                    .map(|r| (r.severity, f(&r.metrics).unwrap_or(f64::NAN)))
                    .collect()
            };
        let m = series(&|x| x.one_step_model.body_velocity);
        let p = series(&|x| x.one_step_physics.and_then(|g| g.body_velocity));
        let base_m = rec.and_then(|r| r.metrics.one_step_model.body_velocity);
        let base_p = rec.and_then(|r| r.metrics.one_step_physics.and_then(|g| g.body_velocity));
        let mut ys: Vec<f64> = m.iter().chain(&p).map(|x| x.1).collect();
        ys.extend(base_m);
        ys.extend(base_p);
        let ys: Vec<f64> = ys.into_iter().filter(|y| y.is_finite()).collect();
        if ys.is_empty() {
            continue;
        }
        let hi = ys.iter().copied().fold(0.0f64, f64::max) * 1.1;
        let xs: Vec<f64> = rows.iter().map(|r| r.severity).collect();
        let (x0, x1) = (
            xs.iter().copied().fold(f64::INFINITY, f64::min).min(0.0),
            xs.iter().copied().fold(0.0f64, f64::max),
        );
        let ax = Axes {
            x: (x0, x1.max(x0 + 1e-9)),
            y: (0.0, hi.max(1e-12)),
            log_y: false,
            size: (300.0, 200.0),
            margin: (52.0, 8.0, 22.0, 30.0),
            x_ticks: true,
        };
        let id = format!("ws{kind}");
        let mut s = ax.open(
            &id,
            &format!("wind {kind}"),
            &format!("{kind} ({unit})"),
            "body vel. RMSE",
        );
        s.push_str(&ax.line(&id, &m, C_MODEL, 1.5, None));
        s.push_str(&ax.line(&id, &p, C_PHYS, 1.5, None));
        for (b, c) in [(base_m, C_MODEL), (base_p, C_PHYS)] {
            if let Some(b) = b {
                s.push_str(&ax.line(&id, &[(x0, b), (x1, b)], c, 1.0, Some("2 3")));
            }
        }
        s.push_str(&legend(
            60.0,
            36.0,
            &[("model", C_MODEL), ("physics-only", C_PHYS)],
        ));
        s.push_str("</svg>");
        o.push_str(&s);
    }
    o
}

/// Viridis-like colour of v in [0, 1] (five anchors, linear between).
fn colour(v: f64) -> String {
    const A: [(f64, [f64; 3]); 5] = [
        (0.0, [68.0, 1.0, 84.0]),
        (0.25, [59.0, 82.0, 139.0]),
        (0.5, [33.0, 145.0, 140.0]),
        (0.75, [94.0, 201.0, 98.0]),
        (1.0, [253.0, 231.0, 37.0]),
    ];
    let v = if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let k = A.iter().rposition(|a| v >= a.0).unwrap_or(0).min(3);
    let (a, b) = (A[k], A[k + 1]);
    let f = (v - a.0) / (b.0 - a.0);
    let c: [u8; 3] = std::array::from_fn(|i| (a.1[i] + (b.1[i] - a.1[i]) * f).round() as u8);
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

fn heatmap(id: &str, name: &str, g: &[[f64; 6]], t0: f64, h: usize, dt: f64) -> String {
    let cols = decimate(g.len(), 700);
    let (l, r, t, b) = (36.0, 70.0, 22.0, 30.0);
    let (w, hgt) = (1000.0, 6.0 * 18.0 + t + b);
    let cw = (w - l - r) / cols.len().max(1) as f64;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" id="{id}" width="{w}" height="{hgt}" viewBox="0 0 {w} {hgt}" font-family="sans-serif" font-size="11" shape-rendering="crispEdges"><text x="{:.1}" y="14" text-anchor="middle" font-weight="bold">{}</text>"#,
        w / 2.0,
        esc(&format!("Gate over time: {name}"))
    );
    for (j, ch) in crate::diagnose::gate::CHANNELS.iter().enumerate() {
        let y = t + j as f64 * 18.0;
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{ch}</text>"#,
            l - 4.0,
            y + 13.0
        );
        for (c, &i) in cols.iter().enumerate() {
            let _ = write!(
                s,
                r#"<rect x="{:.2}" y="{y:.1}" width="{:.2}" height="18" fill="{}"/>"#,
                l + c as f64 * cw,
                cw + 0.05,
                colour(g[i][j])
            );
        }
    }
    let t_first = t0 + (h - 1) as f64 * dt;
    let t_last = t_first + (g.len().saturating_sub(1)) as f64 * dt;
    let _ = write!(
        s,
        r#"<text x="{l}" y="{:.1}">{:.1} s</text><text x="{:.1}" y="{:.1}" text-anchor="end">{:.1} s</text>"#,
        hgt - 10.0,
        t_first,
        w - r,
        hgt - 10.0,
        t_last
    );
    let bh = 6.0 * 18.0 / 5.0;
    for k in 0..5 {
        let v = 1.0 - k as f64 / 4.0;
        let y = t + k as f64 * bh;
        let _ = write!(
            s,
            r#"<rect x="{:.1}" y="{y:.1}" width="12" height="{bh:.1}" fill="{}"/><text x="{:.1}" y="{:.1}">{v:.2}</text>"#,
            w - r + 8.0,
            colour(v),
            w - r + 24.0,
            y + bh / 2.0 + 4.0
        );
    }
    s.push_str("</svg>");
    s
}
