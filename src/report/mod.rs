//! Per-flight reports of a replay: `flights.csv`, `report.json` (schema:
//! docs/report-schema.md), `report.md` and a self-contained `report.html` with inline SVG
//! plots. All four are written to temporary names in the output folder first and renamed
//! only when every one is complete, so a reader never sees a half-written report.

pub mod compare;
pub mod diagnose;
mod diagnose_html;
mod escape;
mod html;
mod intervals;
pub mod publish;
pub mod severity;
mod svg;
pub mod verdict;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::metrics::{Groups, Paired, HORIZONS};
use crate::model::Model;
use crate::replay::{InputWarning, ReplayResult, Summary};

/// Version of the report.json layout (3 added the diagnostics: `envelope`, `regimes`,
/// `gate`, `noise_floor`, `wind_sweep`, `findings`, `fault`; the checkpoint `comparison`; `severity`; the interval keys `uncertainty.interval_score95`, `.calibrated`,
/// `.adaptive`, `rollout.uncertainty`, `model.calibration_sha256`).
pub const SCHEMA_VERSION: u32 = 4;

/// Errors writing reports.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The folder or a file could not be written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// `--out` holds something that is not a report file (it is replaced as a whole).
    #[error("{out}: holds {entry:?}, which is not a report file; the folder is replaced as a whole, so choose an empty or new folder (or one holding only reports)")]
    ForeignEntry { out: PathBuf, entry: String },
    /// JSON serialisation failed.
    #[error("report.json: {0}")]
    Json(#[from] serde_json::Error),
}

/// The model block of report.json.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct ModelInfo {
    /// `name` of the card.
    pub name: String,
    /// Variant (`e1` .. `e5`).
    pub variant: String,
    /// SHA-256 of model.json.
    pub card_sha256: String,
    /// Folder as given.
    pub dir: String,
    /// Window length H.
    pub history: usize,
    /// Sample interval, seconds.
    pub dt: f64,
    /// Integrator.
    pub integrator: String,
    /// Physics branch present.
    pub has_physics: bool,
    /// Log-variance head present.
    pub has_logvar: bool,
    /// `sigmoid(tau_logit)` when present.
    pub tau: Option<f64>,
    /// Training profile from the card, when recorded.
    pub training_profile: Option<String>,
    /// SHA-256 of the `--calibration` file applied, else null.
    pub calibration_sha256: Option<String>,
    /// With `--ensemble`: the members (name, dir, card_sha256); the other keys are then
    /// the first member's. Else null.
    #[serde(default)]
    pub ensemble: Option<Vec<crate::model::ensemble::MemberInfo>>,
    /// With a switch (`--model` of a switch folder): the switch and its experts; `name`
    /// and `dir` are then the switch's, the other keys its nominal expert's. Absent
    /// otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switch: Option<crate::model::switch::SwitchInfo>,
}

/// One flight in report.json: its metrics plus where it came from.
#[derive(Debug, Clone, Serialize)]
pub struct FlightEntry {
    /// Metrics (name, samples, one_step, rollout, uncertainty, ...).
    #[serde(flatten)]
    pub summary: Summary,
    /// Input file.
    pub source: String,
    /// `split` label of the episode.
    pub split: String,
    /// `episode_id`.
    pub episode_id: i64,
    /// First sample time, seconds.
    pub t_start: f64,
    /// Last sample time, seconds.
    pub t_end: f64,
    /// Mean gate over the windows (null without a gate).
    pub gate_mean: Option<[f64; 6]>,
    /// With a switch: the expert that replayed the flight (absent otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expert: Option<crate::model::switch::Expert>,
    /// With a switch: the rule's score of the flight's warm start (absent otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub switch_score: Option<f64>,
    /// True when the model's one-step all-state RMSE is below Persistence's.
    pub beats_persistence: Option<bool>,
    /// The diagnostics (src/diagnose), when run.
    #[serde(flatten)]
    pub diagnostics: Option<crate::diagnose::Diagnostics>,
}

/// `pooled` of report.json: the pooled metrics plus the pooled diagnostics.
#[derive(Debug, Clone, Serialize)]
pub struct PooledEntry {
    /// Metrics over all windows of all flights.
    #[serde(flatten)]
    pub summary: Summary,
    /// The pooled diagnostics, when run.
    #[serde(flatten)]
    pub diagnostics: Option<crate::diagnose::Diagnostics>,
}

impl std::ops::Deref for PooledEntry {
    type Target = Summary;
    fn deref(&self) -> &Summary {
        &self.summary
    }
}

/// report.json.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Always `ustar-replay-report`.
    pub schema: &'static str,
    /// [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// `ustar` version that wrote it.
    pub tool_version: &'static str,
    /// The checkpoint.
    pub model: ModelInfo,
    /// Inputs as given on the command line.
    pub inputs: Vec<String>,
    /// Whether the rollout ran.
    pub rollout: bool,
    /// Read warnings (gaps, dropped rows, truncation, skipped segments).
    pub warnings: Vec<InputWarning>,
    /// Per flight.
    pub flights: Vec<FlightEntry>,
    /// Pooled over all flights.
    pub pooled: PooledEntry,
    /// Flight-level paired comparison against Persistence.
    pub paired: Paired,
    /// Per state group, one-step and rollout, per flight and pooled (verdict.rs).
    pub verdict: verdict::Verdicts,
    /// What explains the model's error, most first (src/diagnose; empty when not run).
    pub findings: Vec<crate::diagnose::Finding>,
    /// Per state group lost to Persistence: the model's fault or the data's.
    pub fault: Vec<crate::diagnose::Fault>,
    /// Metric versus severity, present only when flights of the graded presets were
    /// replayed (severity.rs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub severity: Option<severity::Severity>,
    /// Several checkpoints on the same windows (compare.rs); absent with one `--model`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub comparison: Option<compare::Comparison>,
}

impl ModelInfo {
    /// The model block of a loaded checkpoint.
    pub fn of(model: &Model) -> ModelInfo {
        let card = model.card();
        ModelInfo {
            name: card.name.clone(),
            variant: card.variant.as_str().to_string(),
            card_sha256: model.card_sha256().to_string(),
            dir: model.dir().display().to_string(),
            history: model.history(),
            dt: model.dt(),
            integrator: format!("{:?}", card.architecture.integrator).to_lowercase(),
            has_physics: model.has_physics(),
            has_logvar: model.has_logvar(),
            tau: card.tau,
            training_profile: card
                .training
                .get("profile")
                .and_then(|v| v.as_str())
                .map(str::to_string),
            calibration_sha256: None,
            ensemble: None,
            switch: None,
        }
    }
}

impl Report {
    /// Assembles the report of a replay.
    pub fn new(model: &Model, inputs: &[PathBuf], result: &ReplayResult, rollout: bool) -> Report {
        Report::from_info(
            ModelInfo::of(model),
            &model.card().training,
            inputs,
            result,
            rollout,
        )
    }

    /// [`Report::new`] from the model block and the card's `training` object (what a
    /// shard part keeps of a checkpoint, `crate::batch`).
    pub fn from_info(
        model: ModelInfo,
        training: &serde_json::Value,
        inputs: &[PathBuf],
        result: &ReplayResult,
        rollout: bool,
    ) -> Report {
        let flights = result
            .flights
            .iter()
            .zip(result.flight_summaries())
            .map(|(f, s)| FlightEntry {
                beats_persistence: s
                    .diff_vs_persistence
                    .filter(|d| d.is_finite())
                    .map(|d| d > 0.0),
                summary: s,
                source: f.source.display().to_string(),
                split: f.split.clone(),
                episode_id: f.episode_id,
                t_start: f.t_range.0,
                t_end: f.t_range.1,
                gate_mean: f.gate_mean,
                expert: f.switch.map(|c| c.expert),
                switch_score: f.switch.map(|c| c.score),
                diagnostics: None,
            })
            .collect::<Vec<FlightEntry>>();
        let pooled = result.pooled();
        let metas: Vec<(&Summary, verdict::FlightMeta<'_>)> = flights
            .iter()
            .map(|f| {
                (
                    &f.summary,
                    verdict::FlightMeta {
                        split: &f.split,
                        source: &f.source,
                    },
                )
            })
            .collect();
        let verdict = verdict::verdicts(&metas, &pooled, training);
        Report {
            schema: "ustar-replay-report",
            schema_version: SCHEMA_VERSION,
            tool_version: env!("CARGO_PKG_VERSION"),
            model: ModelInfo {
                calibration_sha256: result.calibration_sha256.clone(),
                ..model
            },
            inputs: inputs.iter().map(|p| p.display().to_string()).collect(),
            rollout,
            warnings: result.warnings.clone(),
            flights,
            pooled: PooledEntry {
                summary: pooled,
                diagnostics: None,
            },
            paired: result.paired(),
            verdict,
            severity: severity::severity(result),
            comparison: None,
            findings: Vec::new(),
            fault: Vec::new(),
        }
    }

    /// Adds the diagnostics of the same replay: per flight, pooled, the findings, and one
    /// headline line per state group lost to Persistence saying whose fault it is.
    pub fn attach_diagnostics(&mut self, d: crate::diagnose::DiagnoseReport) {
        for (f, x) in self.flights.iter_mut().zip(d.flights) {
            f.diagnostics = Some(x);
        }
        self.pooled.diagnostics = Some(d.pooled);
        for f in &d.fault {
            self.verdict.headline.push(format!("  {}.", f.text));
        }
        self.findings = d.findings;
        self.fault = d.fault;
    }

    /// Adds the wind-perturbation reruns (per flight in input order, and pooled).
    pub fn attach_wind_sweep(
        &mut self,
        flights: Vec<crate::diagnose::wind::SweepReport>,
        pooled: crate::diagnose::wind::SweepReport,
    ) {
        for (f, x) in self.flights.iter_mut().zip(flights) {
            if let Some(d) = f.diagnostics.as_mut() {
                d.wind_sweep = Some(x);
            }
        }
        if let Some(d) = self.pooled.diagnostics.as_mut() {
            d.wind_sweep = Some(pooled);
        }
    }
}

/// Formats a number with 4 significant digits (plain for 1e-4 ≤ |v| < 1e5), `-` for none.
pub fn sig(v: Option<f64>) -> String {
    match v {
        None => "–".into(),
        Some(v) if !v.is_finite() => format!("{v}"),
        Some(0.0) => "0".into(),
        Some(v) => {
            let a = v.abs();
            if (1e-4..1e5).contains(&a) {
                let digits = (3 - a.log10().floor() as i32).max(0) as usize;
                format!("{v:.digits$}")
            } else {
                format!("{v:.3e}")
            }
        }
    }
}

fn csv_cell(s: &str) -> String {
    let s = escape::csv_text(s);
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.into_owned()
    }
}

fn num(v: Option<f64>) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v}"),
        Some(v) => format!("{v}"),
        None => String::new(),
    }
}

fn group_cells(g: &Groups) -> [Option<f64>; 5] {
    [
        g.all,
        g.body_velocity,
        g.angular_rate,
        g.attitude,
        g.position,
    ]
}

const GROUP_COLS: [&str; 5] = [
    "all",
    "body_velocity",
    "angular_rate",
    "attitude",
    "position",
];

/// flights.csv: one row per flight; the last column lists the read warnings of the
/// flight's file and episode (splits, dropped rows, skipped segments).
pub fn flights_csv(r: &Report) -> String {
    let mut head: Vec<String> = [
        "name",
        "source",
        "split",
        "episode_id",
        "samples",
        "windows",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for p in ["model", "persistence", "physics"] {
        for g in GROUP_COLS {
            head.push(format!("one_step_{p}_{g}"));
        }
    }
    head.push("diff_vs_persistence".into());
    head.push("beats_persistence".into());
    head.push("derivative_all".into());
    head.push("rollout_position_rmse".into());
    head.push("rollout_all".into());
    for (h, _) in HORIZONS {
        head.push(format!("rollout_{h}s"));
    }
    head.push("rollout_persistence_position_rmse".into());
    for k in [
        "picp90",
        "picp95",
        "mpiw90",
        "mpiw95",
        "nll",
        "calibration_error95",
    ] {
        head.push(k.into());
    }
    // A switch's replay adds which expert replayed each flight, and the rule's score.
    let switched = r.model.switch.is_some();
    if switched {
        head.push("expert".into());
        head.push("switch_score".into());
    }
    head.push("warnings".into());
    let mut out = head.join(",");
    out.push('\n');
    for f in &r.flights {
        let s = &f.summary;
        let mut row: Vec<String> = vec![
            csv_cell(&s.name),
            csv_cell(&f.source),
            csv_cell(&f.split),
            f.episode_id.to_string(),
            s.samples.to_string(),
            s.windows.to_string(),
        ];
        for g in [
            Some(&s.one_step.model),
            Some(&s.one_step.persistence),
            s.one_step.physics.as_ref(),
        ] {
            match g {
                Some(g) => row.extend(group_cells(g).map(num)),
                None => row.extend(std::iter::repeat_n(String::new(), 5)),
            }
        }
        row.push(num(s.diff_vs_persistence));
        row.push(
            f.beats_persistence
                .map(|b| b.to_string())
                .unwrap_or_default(),
        );
        row.push(num(s.derivative.groups.all));
        match &s.rollout {
            Some(ro) => {
                row.push(num(ro.model.position_rmse));
                row.push(num(ro.model.whole_flight.all));
                row.extend(ro.model.horizons.0.map(num));
                row.push(num(ro.persistence.position_rmse));
            }
            None => row.extend(std::iter::repeat_n(String::new(), 9)),
        }
        match &s.uncertainty {
            Some(u) => {
                row.extend(
                    [
                        u.picp90,
                        u.picp95,
                        u.mpiw90,
                        u.mpiw95,
                        u.nll,
                        u.calibration_error95,
                    ]
                    .map(num),
                );
            }
            None => row.extend(std::iter::repeat_n(String::new(), 6)),
        }
        if switched {
            row.push(f.expert.map(|e| e.as_str().to_string()).unwrap_or_default());
            row.push(num(f.switch_score));
        }
        let w: Vec<&str> = r
            .warnings
            .iter()
            .filter(|w| {
                w.source.display().to_string() == f.source
                    && w.episode.is_none_or(|e| e == f.episode_id)
            })
            .map(|w| w.message.as_str())
            .collect();
        row.push(csv_cell(&w.join(" | ")));
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}

/// The switch line of report.md and report.html: which expert replayed how many flights.
pub fn switch_line(r: &Report) -> Option<String> {
    let s = r.model.switch.as_ref()?;
    let n = |e| r.flights.iter().filter(|f| f.expert == Some(e)).count();
    Some(format!(
        "Switch {} (switch.json sha256 {}): the nominal expert {} replayed {} flight(s), the robust expert {} {}; a flight keeps the nominal expert when its warm-start score is at most {:.4} (docs/checkpoint-format.md, \"Switch\"); flights.csv `expert`, `switch_score`.",
        s.name,
        s.switch_sha256,
        s.nominal.name,
        n(crate::model::switch::Expert::Nominal),
        s.robust.name,
        n(crate::model::switch::Expert::Robust),
        s.threshold
    ))
}

/// One table of the summary: title, header, rows, and a note under it.
pub struct Table {
    /// Section title.
    pub title: String,
    /// Column names.
    pub header: Vec<String>,
    /// Cells.
    pub rows: Vec<Vec<String>>,
    /// Text under the table (may be empty).
    pub note: String,
}

/// The summary tables shared by report.md and report.html: pooled one-step (like the
/// paper's Table 11), pooled rollout, pooled uncertainty, and a row per flight.
pub fn tables(r: &Report) -> Vec<Table> {
    let p = &r.pooled;
    let v = r.model.variant.to_uppercase();
    let mut out = Vec::new();
    let phys = p.one_step.physics.is_some();
    let mut header = vec![
        "State group".to_string(),
        format!("{v} RMSE"),
        "Persistence RMSE".into(),
    ];
    if phys {
        header.push("Physics-only RMSE".into());
    }
    let mut rows = Vec::new();
    for (label, idx) in [
        ("Body velocity", 1usize),
        ("Angular rate", 2),
        ("Attitude", 3),
        ("Position", 4),
        ("All-state", 0),
    ] {
        let mut row = vec![
            label.to_string(),
            sig(group_cells(&p.one_step.model)[idx]),
            sig(group_cells(&p.one_step.persistence)[idx]),
        ];
        if let Some(g) = &p.one_step.physics {
            row.push(sig(group_cells(g)[idx]));
        }
        rows.push(row);
    }
    let pr = &r.paired;
    out.push(Table {
        title: format!("One-step RMSE, pooled over {} windows (grouped values mix units and are descriptive)", p.windows),
        header,
        rows,
        note: format!(
            "Flight-level paired difference (Persistence − model, one-step all-state RMSE; positive = model better): mean {}, 95 % t interval [{}, {}], n = {}; the model is better on {} of {} flights.",
            sig(pr.mean_diff), sig(pr.ci95_low), sig(pr.ci95_high), pr.n, pr.model_wins, pr.n
        ),
    });
    if let Some(ro) = &p.rollout {
        let mut header = vec!["Predictor".to_string()];
        header.extend(HORIZONS.iter().map(|(h, _)| format!("{h} s")));
        header.push("Whole flight".into());
        header.push("Position RMSE (m)".into());
        let line = |name: &str, s: &crate::metrics::RolloutSummary| {
            let mut row = vec![name.to_string()];
            row.extend(s.horizons.0.iter().map(|x| sig(*x)));
            row.push(sig(s.whole_flight.all));
            row.push(sig(s.position_rmse));
            row
        };
        let mut rows = vec![line(&v, &ro.model), line("Persistence", &ro.persistence)];
        if let Some(ph) = &ro.physics {
            rows.push(line("Physics-only", ph));
        }
        out.push(Table {
            title: "Recursive rollout, pooled (RMSE over the first h seconds, all states, mixed units)".into(),
            header,
            rows,
            note: "Warm start from the first H recorded states; predicted means fed back, recorded controls and wind; – where no flight is that long.".into(),
        });
    }
    if let Some(u) = &p.uncertainty {
        out.push(Table {
            title: "One-step uncertainty, pooled".into(),
            header: [
                "PICP90",
                "PICP95",
                "MPIW90",
                "MPIW95",
                "NLL",
                "Calibration error (95 %)",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect(),
            rows: vec![[
                u.picp90,
                u.picp95,
                u.mpiw90,
                u.mpiw95,
                u.nll,
                u.calibration_error95,
            ]
            .iter()
            .map(|x| sig(*x))
            .collect()],
            note: String::new(),
        });
    }
    out.extend(intervals::tables(r));
    let header: Vec<String> = [
        "Flight",
        "Samples",
        &format!("{v} all"),
        "Persistence all",
        "Δ (P − M)",
        "Better",
        "Rollout pos. RMSE (m)",
        "Persistence rollout pos. RMSE (m)",
        "Rollout whole flight",
        "Persistence rollout whole flight",
        "Rollout 20 s",
        "PICP95",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rows = r
        .flights
        .iter()
        .map(|f| {
            let s = &f.summary;
            let (pos, h20) = s.rollout.as_ref().map_or((None, None), |ro| {
                (ro.model.position_rmse, ro.model.horizons.0[5])
            });
            let (ppos, wf, pwf) = s.rollout.as_ref().map_or((None, None, None), |ro| {
                (
                    ro.persistence.position_rmse,
                    ro.model.whole_flight.all,
                    ro.persistence.whole_flight.all,
                )
            });
            vec![
                s.name.clone(),
                s.samples.to_string(),
                sig(s.one_step.model.all),
                sig(s.one_step.persistence.all),
                sig(s.diff_vs_persistence),
                match f.beats_persistence {
                    Some(true) => "model".into(),
                    Some(false) => "Persistence".into(),
                    None => "–".into(),
                },
                sig(pos),
                sig(ppos),
                sig(wf),
                sig(pwf),
                sig(h20),
                sig(s.uncertainty.as_ref().and_then(|u| u.picp95)),
            ]
        })
        .collect();
    out.push(Table {
        title: "Per flight (one-step all-state RMSE; rollout beside Persistence's, which holds the warm-start state)".into(),
        header,
        rows,
        note: String::new(),
    });
    out
}

/// The verdict as plain lines: the headline, then one line per flight. Shared by the
/// console summary, report.md and report.html.
pub fn verdict_lines(r: &Report) -> (Vec<String>, Vec<String>) {
    let v = &r.verdict;
    let per_flight = v
        .flights
        .iter()
        .map(|f| format!("{}: {}", f.name, f.headline))
        .collect();
    (v.headline.clone(), per_flight)
}

fn diverged_notes(r: &Report) -> Vec<String> {
    r.flights
        .iter()
        .filter_map(|f| {
            let k = f.summary.rollout.as_ref()?.model.diverged_at_step?;
            Some(format!("{}: the model's rollout became non-finite at step {k}; values that include it are blank", f.summary.name))
        })
        .collect()
}

/// report.md: the summary tables, then the warnings.
pub fn markdown(r: &Report) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "# ustar replay: {} ({}) on {} flight(s)\n",
        escape::md_text(&r.model.name),
        r.model.variant,
        r.flights.len()
    );
    let _ = writeln!(
        o,
        "Checkpoint {} (model.json sha256 `{}`), H = {}, dt = {} s, integrator {}{}.\n",
        escape::md_code(&r.model.dir),
        r.model.card_sha256,
        r.model.history,
        r.model.dt,
        r.model.integrator,
        if r.rollout {
            ""
        } else {
            "; rollout not run (--no-rollout)"
        }
    );
    if let Some(l) = switch_line(r) {
        let _ = writeln!(o, "{}\n", escape::md_text(&l));
    }
    if let Some(c) = &r.comparison {
        md_tables(&mut o, &compare::tables(c));
    }
    let (head, per_flight) = verdict_lines(r);
    let fl = diagnose::finding_lines(r);
    if !fl.is_empty() {
        let _ = writeln!(o, "## Findings\n");
        for l in &fl {
            let _ = writeln!(o, "{}  ", escape::md_text(l));
        }
        o.push('\n');
        for l in diagnose::flight_envelope_lines(r) {
            let _ = writeln!(o, "- {}", escape::md_text(&l));
        }
        o.push('\n');
    }
    let _ = writeln!(o, "## Verdict\n");
    for l in &head {
        let _ = writeln!(o, "{}  ", escape::md_text(l.trim_start()));
    }
    o.push('\n');
    for l in &per_flight {
        let _ = writeln!(o, "- {}", escape::md_text(l));
    }
    o.push('\n');
    let _ = writeln!(o, "## Input warnings\n");
    if r.warnings.is_empty() {
        let _ = writeln!(o, "None: every input row was used.");
    } else {
        for w in &r.warnings {
            let _ = writeln!(
                o,
                "- {}: {}",
                escape::md_code(&w.source.display().to_string()),
                escape::md_text(&w.message)
            );
        }
    }
    for d in diverged_notes(r) {
        let _ = writeln!(o, "- {}", escape::md_text(&d));
    }
    o.push('\n');
    let ts: Vec<Table> = tables(r).into_iter().chain(diagnose::tables(r)).collect();
    md_tables(&mut o, &ts);
    if let Some(s) = &r.severity {
        o.push_str(&severity::markdown(s));
    }
    o
}

fn md_tables(o: &mut String, ts: &[Table]) {
    for t in ts {
        let _ = writeln!(o, "## {}\n", t.title);
        let _ = writeln!(o, "| {} |", t.header.join(" | "));
        let _ = writeln!(o, "|{}", "---|".repeat(t.header.len()));
        for row in &t.rows {
            let cells: Vec<String> = row.iter().map(|c| escape::md_text(c)).collect();
            let _ = writeln!(o, "| {} |", cells.join(" | "));
        }
        if !t.note.is_empty() {
            let _ = writeln!(o, "\n{}", t.note);
        }
        o.push('\n');
    }
}

/// The summary tables as HTML.
pub(crate) fn markdown_tables_html(r: &Report) -> String {
    tables_html(&tables(r))
}

/// Tables as HTML.
pub(crate) fn tables_html(ts: &[Table]) -> String {
    use svg::esc;
    let mut o = String::new();
    for t in ts {
        let _ = write!(o, "<h2>{}</h2><table><tr>", esc(&t.title));
        for h in &t.header {
            let _ = write!(o, "<th>{}</th>", esc(h));
        }
        o.push_str("</tr>");
        for row in &t.rows {
            o.push_str("<tr>");
            for c in row {
                let _ = write!(o, "<td>{}</td>", esc(c));
            }
            o.push_str("</tr>");
        }
        o.push_str("</table>");
        if !t.note.is_empty() {
            let _ = write!(o, "<p class=\"note\">{}</p>", esc(&t.note));
        }
    }
    o
}

/// The summary printed by `ustar replay`: the pooled one-step table, the paired line and
/// the per-flight table, as plain text.
pub fn console_summary(r: &Report) -> String {
    let mut o = String::new();
    if let Some(c) = &r.comparison {
        console_tables(&mut o, compare::tables(c).iter());
    }
    let (head, per_flight) = verdict_lines(r);
    let fl = diagnose::finding_lines(r);
    if !fl.is_empty() {
        let _ = writeln!(
            o,
            "Findings (ranked by their share of the model's one-step error):"
        );
        for l in &fl {
            let _ = writeln!(o, "  {l}");
        }
    }
    for l in &head {
        let _ = writeln!(o, "{l}");
    }
    let _ = writeln!(o, "Per flight:");
    for l in &per_flight {
        let _ = writeln!(o, "  {l}");
    }
    o.push('\n');
    let ts = tables(r);
    console_tables(
        &mut o,
        ts.iter().filter(|t| {
            t.title.starts_with("One-step RMSE")
                || t.title.starts_with("Per flight")
                || t.title.starts_with("Recursive")
                || t.title.starts_with("One-step intervals: raw")
                || t.title.starts_with("Rollout intervals")
        }),
    );
    let nd = diverged_notes(r);
    if !r.warnings.is_empty() || !nd.is_empty() {
        let _ = writeln!(o, "Input warnings ({}):", r.warnings.len() + nd.len());
        for w in &r.warnings {
            let _ = writeln!(o, "  {}: {}", w.source.display(), w.message);
        }
        for d in nd {
            let _ = writeln!(o, "  {d}");
        }
    }
    o
}

fn console_tables<'a>(o: &mut String, ts: impl Iterator<Item = &'a Table>) {
    for t in ts {
        let _ = writeln!(o, "{}", t.title);
        let mut w: Vec<usize> = t.header.iter().map(|h| h.chars().count()).collect();
        for row in &t.rows {
            for (k, c) in row.iter().enumerate() {
                w[k] = w[k].max(c.chars().count());
            }
        }
        let fmt_row = |cells: &Vec<String>| -> String {
            cells
                .iter()
                .enumerate()
                .map(|(k, c)| format!("{:<width$}", c, width = w[k]))
                .collect::<Vec<_>>()
                .join("  ")
        };
        let _ = writeln!(o, "  {}", fmt_row(&t.header));
        for row in &t.rows {
            let _ = writeln!(o, "  {}", fmt_row(row));
        }
        if !t.note.is_empty() {
            let _ = writeln!(o, "  {}", t.note);
        }
        o.push('\n');
    }
}

/// Paths of the four files in an output folder.
pub fn report_paths(out: &Path) -> [PathBuf; 4] {
    ["flights.csv", "report.json", "report.md", "report.html"].map(|n| out.join(n))
}

/// Writes the four reports as one set in place of `out` (see [`publish`]; `out` may hold
/// only reports, and the caller holds [`ustar_episode::atomic::DirLock`] on it). Returns
/// their paths.
pub fn write_all(
    out: &Path,
    report: &Report,
    result: &ReplayResult,
) -> Result<[PathBuf; 4], ReportError> {
    let json = serde_json::to_string_pretty(report)?;
    let contents: [Vec<u8>; 4] = [
        flights_csv(report).into_bytes(),
        (json + "\n").into_bytes(),
        markdown(report).into_bytes(),
        html::render(report, result).into_bytes(),
    ];
    // Written and synced in a sibling folder, then published with one rename.
    let paths = report_paths(&publish::publish_set(out, &contents)?);
    Ok(paths)
}
