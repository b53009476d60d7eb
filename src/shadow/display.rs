//! The console of a session: event lines, the live status block (redrawn in place every
//! 250 ms on a terminal, one plain line every 10 s otherwise), the warnings collected for
//! the summary, and the plain-text summary printed at the end.

use std::collections::BTreeMap;
use std::io::Write;
use std::time::{Duration, Instant};

use super::assemble::AssembleStats;
use super::score::{Scorer, GROUPS};
use super::summary::Summary;

/// Where a session's lines go. `quiet` silences everything; warnings are still collected.
pub struct Display<'o> {
    out: &'o mut dyn Write,
    tty: bool,
    quiet: bool,
    /// Lines of the status block on screen (terminal only), erased before the next line.
    height: usize,
    last: Option<Instant>,
    /// Everything worth a warning, in order.
    pub warnings: Vec<String>,
}

/// The figures the status block shows.
pub struct Status<'s> {
    /// Time of the last row, vehicle clock.
    pub last_row_t: Option<f64>,
    /// Row assembly counts.
    pub assembly: &'s AssembleStats,
    /// The scores so far.
    pub scorer: &'s Scorer<'s>,
    /// Rows of history the model needs.
    pub history: usize,
    /// Vehicle frames lost.
    pub lost_frames: u64,
    /// Malformed frames.
    pub malformed: u64,
    /// Why nothing is scored yet, shown until scoring starts.
    pub waiting: Option<String>,
}

impl<'o> Display<'o> {
    /// A console on `out`; `tty` selects the refreshing block.
    pub fn new(out: &'o mut dyn Write, tty: bool, quiet: bool) -> Display<'o> {
        Display {
            out,
            tty,
            quiet,
            height: 0,
            last: None,
            warnings: Vec::new(),
        }
    }

    /// Prints one event line (above the status block).
    pub fn event(&mut self, line: &str) {
        if self.quiet {
            return;
        }
        if self.tty && self.height > 0 {
            let _ = write!(self.out, "\x1b[{}A\x1b[J", self.height);
            self.height = 0;
        }
        let _ = writeln!(self.out, "{line}");
        let _ = self.out.flush();
    }

    /// Prints a warning line and keeps it for the summary.
    pub fn warn(&mut self, line: &str) {
        self.warnings.push(line.to_string());
        self.event(line);
    }

    /// True when the status block is due again.
    pub fn due(&self) -> bool {
        let every = if self.tty {
            Duration::from_millis(250)
        } else {
            Duration::from_secs(10)
        };
        !self.quiet && self.last.is_none_or(|l| l.elapsed() >= every)
    }

    /// Draws the status block.
    pub fn status(&mut self, s: &Status) {
        let lines = self.status_lines(s);
        self.last = Some(Instant::now());
        if self.tty {
            if self.height > 0 {
                let _ = write!(self.out, "\x1b[{}A", self.height);
            }
            for l in &lines {
                let _ = writeln!(self.out, "\x1b[2K{l}");
            }
            self.height = lines.len();
        } else {
            let _ = writeln!(self.out, "{}", lines.join(" | "));
        }
        let _ = self.out.flush();
    }

    fn status_lines(&self, s: &Status) -> Vec<String> {
        let fmt = |v: Option<f64>| {
            v.map(|x| format!("{x:9.4}"))
                .unwrap_or_else(|| "        -".into())
        };
        let (a, sc) = (s.assembly, s.scorer);
        let mut lines = vec![format!(
            "t={} s  rows {}  scored {}  warm {}/{}  gaps {} ({} rows)  reboots {}  lost {}  malformed {}",
            s.last_row_t.map(|t| format!("{t:.2}")).unwrap_or_else(|| "-".into()),
            a.rows,
            sc.model.n,
            sc.warm(),
            s.history,
            a.gaps,
            a.missing_rows,
            a.reboots,
            s.lost_frames,
            s.malformed,
        )];
        if let Some(w) = &s.waiting {
            lines.push(format!("waiting: {w}"));
        }
        if self.tty {
            lines.push(format!(
                "{:<14} {:>9} {:>9}",
                "one-step RMSE", "model", "persist."
            ));
            for (name, r) in GROUPS {
                lines.push(format!(
                    "{:<14} {} {}",
                    name,
                    fmt(sc.model.group_rmse(r.clone())),
                    fmt(sc.persistence.group_rmse(r))
                ));
            }
            lines.push(format!(
                "PICP95 {}  alerts {}",
                sc.picp95()
                    .map(|p| format!("{p:.3}"))
                    .unwrap_or_else(|| "-".into()),
                sc.alerts.len()
            ));
        } else {
            lines.push(format!(
                "RMSE all: model {} persistence {}",
                fmt(sc.model.group_rmse(0..12)).trim(),
                fmt(sc.persistence.group_rmse(0..12)).trim()
            ));
        }
        lines
    }
}

/// Prints the final summary in plain text.
pub fn print_summary(s: &Summary, out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(out, "== ustar shadow summary: {}", s.link)?;
    writeln!(
        out,
        "rows {} over {:.1} s of vehicle time, {} one-step predictions scored, wall {:.1} s",
        s.rows, s.vehicle_span_s, s.scored_steps, s.wall_s
    )?;
    writeln!(
        out,
        "{:<14} {:>10} {:>12}",
        "one-step RMSE", "model", "persistence"
    )?;
    for (name, _) in GROUPS {
        let f = |m: &BTreeMap<&str, Option<f64>>| {
            m.get(name)
                .copied()
                .flatten()
                .map(|v| format!("{v:.5}"))
                .unwrap_or_else(|| "-".into())
        };
        writeln!(
            out,
            "{:<14} {:>10} {:>12}",
            name,
            f(&s.model_rmse),
            f(&s.persistence_rmse)
        )?;
    }
    let o = |v: Option<f64>, d: usize| v.map(|x| format!("{x:.d$}")).unwrap_or_else(|| "-".into());
    writeln!(
        out,
        "PICP95 {}  alerts {}  warm-up restarts {}",
        o(s.picp95, 3),
        s.alert_count,
        s.history_restarts
    )?;
    if let Some(iv) = &s.intervals {
        writeln!(
            out,
            "intervals: {} PICP95 {}, adaptive PICP95 {}, shift alerts {} (miss rate over 10 s above {})",
            if iv.calibrated { "calibrated" } else { "raw" },
            o(iv.fixed_picp95, 3),
            o(iv.adaptive_picp95, 3),
            iv.shift_alert_count,
            iv.miss_alert
        )?;
    }
    writeln!(
        out,
        "latency µs: p50 {} p99 {} max {}",
        o(s.latency_us["p50"], 1),
        o(s.latency_us["p99"], 1),
        o(s.latency_us["max"], 1)
    )?;
    let a = &s.assembly;
    let l = &s.link_stats;
    writeln!(
        out,
        "gaps {} ({} rows: state {}, controls {}, disarmed {}, wind {}), reboots {}, duplicates {}, reordered {}, late {}",
        a.gaps, a.missing_rows, a.missing_state, a.missing_controls, a.missing_disarmed, a.missing_wind, a.reboots, a.duplicates, a.reordered, a.late
    )?;
    writeln!(
        out,
        "link: frames {}, lost {}, out of sequence {}, malformed {}, unknown id {}, outages {} (longest {:.1} s)",
        l.decode.frames, l.lost_frames, l.out_of_sequence, l.decode.malformed, l.decode.unknown_id, l.outages, l.longest_outage_s
    )?;
    if let Some(c) = &s.switch {
        let part: Vec<String> = c
            .iter()
            .map(|c| format!("{} (score {:.4})", c.expert.as_str(), c.score))
            .collect();
        writeln!(
            out,
            "switch: the expert of each history segment: {}",
            if part.is_empty() {
                "none chosen (no segment reached H rows)".to_string()
            } else {
                part.join(", ")
            }
        )?;
    }
    if let Some(r) = &s.recorded {
        writeln!(out, "recorded {} rows to {}", s.recorded_rows, r.display())?;
    }
    for w in &s.warnings {
        writeln!(out, "warning: {w}")?;
    }
    Ok(())
}
