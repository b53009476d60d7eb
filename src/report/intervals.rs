//! The interval tables of the reports (raw vs calibrated vs adaptive one-step intervals,
//! per group and per flight; Monte Carlo rollout intervals per horizon) and the
//! coverage-versus-horizon plot of report.html. Shown only when the run computed them
//! (`--calibration`, `--adaptive`, `--rollout-samples`).

use std::fmt::Write as _;

use super::svg::{legend, Axes};
use super::{sig, Report, Table};
use crate::metrics::HORIZONS;

/// Tables added after the pooled uncertainty table.
pub fn tables(r: &Report) -> Vec<Table> {
    let mut out = Vec::new();
    let p = &r.pooled;
    if let Some(u) = p
        .uncertainty
        .as_ref()
        .filter(|u| u.calibrated.is_some() || u.adaptive.is_some())
    {
        let header: Vec<String> = [
            "Intervals",
            "PICP90",
            "PICP95",
            "MPIW90",
            "MPIW95",
            "Interval score (95 %)",
            "Worst 10 s PICP95",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let mut rows = vec![vec![
            "Raw (Gaussian, z σ)".to_string(),
            sig(u.picp90),
            sig(u.picp95),
            sig(u.mpiw90),
            sig(u.mpiw95),
            sig(u.interval_score95),
            "–".into(),
        ]];
        if let Some(c) = &u.calibrated {
            rows.push(vec![
                "Split conformal (--calibration)".into(),
                sig(c.picp90),
                sig(c.picp95),
                sig(c.mpiw90),
                sig(c.mpiw95),
                sig(c.interval_score95),
                "–".into(),
            ]);
        }
        if let Some(a) = &u.adaptive {
            rows.push(vec![
                format!("Adaptive (--adaptive, γ = {})", a.gamma),
                "–".into(),
                sig(a.picp95),
                "–".into(),
                sig(a.mpiw95),
                sig(a.interval_score95),
                sig(a.worst_window_picp95),
            ]);
        }
        out.push(Table {
            title: "One-step intervals: raw, calibrated and adaptive, pooled".into(),
            header,
            rows,
            note: "MPIW and the interval score (Winkler: width plus 2/α times the miss distance; lower is better) mix units and are descriptive; an over-wide interval covers more but scores worse. Worst 10 s: the lowest coverage over any 10 s of one flight.".into(),
        });
        if let Some(c) = &u.calibrated {
            let header: Vec<String> = [
                "State group",
                "Raw PICP90",
                "Calibrated PICP90",
                "Raw PICP95",
                "Calibrated PICP95",
                "Raw MPIW95",
                "Calibrated MPIW95",
                "Raw interval score",
                "Calibrated interval score",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            let rows = c
                .groups
                .iter()
                .map(|g| {
                    let raw = u.groups.iter().find(|x| x.group == g.group);
                    vec![
                        g.group.to_string(),
                        sig(raw.and_then(|x| x.picp90)),
                        sig(g.picp90),
                        sig(raw.and_then(|x| x.picp95)),
                        sig(g.picp95),
                        sig(raw.and_then(|x| x.mpiw95)),
                        sig(g.mpiw95),
                        sig(raw.and_then(|x| x.interval_score95)),
                        sig(g.interval_score95),
                    ]
                })
                .collect();
            out.push(Table {
                title: "Calibrated intervals per state group, pooled".into(),
                header,
                rows,
                note: String::new(),
            });
        }
        let header: Vec<String> = [
            "Flight",
            "Raw PICP95",
            "Calibrated PICP90",
            "Calibrated PICP95",
            "Calibrated MPIW95",
            "Adaptive PICP95",
            "Adaptive worst 10 s",
            "Adaptive MPIW95",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let rows = r
            .flights
            .iter()
            .map(|f| {
                let u = f.summary.uncertainty.as_ref();
                let c = u.and_then(|u| u.calibrated.as_ref());
                let a = u.and_then(|u| u.adaptive.as_ref());
                vec![
                    f.summary.name.clone(),
                    sig(u.and_then(|u| u.picp95)),
                    sig(c.and_then(|c| c.picp90)),
                    sig(c.and_then(|c| c.picp95)),
                    sig(c.and_then(|c| c.mpiw95)),
                    sig(a.and_then(|a| a.picp95)),
                    sig(a.and_then(|a| a.worst_window_picp95)),
                    sig(a.and_then(|a| a.mpiw95)),
                ]
            })
            .collect();
        out.push(Table {
            title: "One-step intervals per flight".into(),
            header,
            rows,
            note: String::new(),
        });
    }
    if let Some(ru) = p.rollout.as_ref().and_then(|ro| ro.uncertainty.as_ref()) {
        let header: Vec<String> = [
            "Horizon",
            "Flights",
            "MC PICP95",
            "MC MPIW95",
            "Calibrated PICP95",
            "Calibrated MPIW95",
            "Sup-norm band coverage",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let rows = HORIZONS
            .iter()
            .zip(&ru.horizons.0)
            .map(|((label, _), h)| {
                let c = h.as_ref().and_then(|h| h.calibrated.as_ref());
                vec![
                    format!("{label} s"),
                    h.as_ref().map_or("0".into(), |h| h.flights.to_string()),
                    sig(h.as_ref().and_then(|h| h.picp95)),
                    sig(h.as_ref().and_then(|h| h.mpiw95)),
                    sig(c.and_then(|c| c.picp95)),
                    sig(c.and_then(|c| c.mpiw95)),
                    sig(c.and_then(|c| c.band_coverage)),
                ]
            })
            .collect();
        out.push(Table {
            title: format!(
                "Rollout intervals, pooled (Monte Carlo, {} samples per flight, seed {})",
                ru.samples, ru.seed
            ),
            header,
            rows,
            note: "Over the rollout steps of the first h seconds and all 12 states: centre ± 1.96 σ of the sampled trajectories, and with a calibration the per-horizon factor calibrated across the calibration flights; – where no flight is that long or no calibration was given.".into(),
        });
    }
    out
}

/// Coverage of the rollout intervals versus horizon (raw and calibrated), when run.
pub fn horizon_coverage_svg(r: &Report) -> Option<String> {
    let ru = r.pooled.rollout.as_ref()?.uncertainty.as_ref()?;
    let x_max = HORIZONS[HORIZONS.len() - 1].1;
    let ax = Axes {
        x: (0.0, x_max),
        y: (0.0, 1.0),
        log_y: false,
        size: (520.0, 320.0),
        margin: (56.0, 12.0, 24.0, 40.0),
        x_ticks: true,
    };
    let mut s = ax.open(
        "hcov",
        "Rollout interval coverage versus horizon (pooled)",
        "horizon h, s",
        "PICP95 over the first h seconds",
    );
    s.push_str(&ax.line(
        "hcov",
        &[(0.0, 0.95), (x_max, 0.95)],
        "#444",
        1.0,
        Some("5 4"),
    ));
    let pts = |f: &dyn Fn(usize) -> Option<f64>| -> Vec<(f64, f64)> {
        HORIZONS
            .iter()
            .enumerate()
            .filter_map(|(i, (_, hs))| f(i).map(|v| (*hs, v)))
            .collect()
    };
    let raw = pts(&|i| ru.horizons.0[i].as_ref().and_then(|h| h.picp95));
    let cal = pts(&|i| {
        ru.horizons.0[i]
            .as_ref()
            .and_then(|h| h.calibrated.as_ref())
            .and_then(|c| c.picp95)
    });
    for (p, c) in [(&raw, "#ff7f0e"), (&cal, "#1f77b4")] {
        s.push_str(&ax.line("hcov", p, c, 2.0, None));
        for (x, y) in p.iter() {
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{c}"><title>{x} s: {}</title></circle>"#,
                ax.px(*x),
                ax.py(*y),
                sig(Some(*y))
            );
        }
    }
    s.push_str(&legend(
        66.0,
        40.0,
        &[
            ("Monte Carlo (raw)", "#ff7f0e"),
            ("calibrated", "#1f77b4"),
            ("nominal 95 %", "#444"),
        ],
    ));
    s.push_str("</svg>");
    Some(s)
}
