//! Alert lines on the console, rate-limited and aggregated: at most one line per state per
//! [`ALERT_LINE_S`] seconds of vehicle time, each saying how many alerts of that state were
//! held back since its last line. The summary and `--republish` still see every alert.

use std::collections::BTreeMap;

use super::score::Alert;

/// Seconds (vehicle clock) between two console lines of the same state.
pub const ALERT_LINE_S: f64 = 5.0;

/// Decides which alerts get a console line.
#[derive(Debug, Default)]
pub struct AlertLines {
    /// Per state: vehicle time of its last line and the alerts held back since.
    last: BTreeMap<&'static str, (f64, u64)>,
}

/// A number with 4 significant digits (the report's rule).
fn num(v: f64) -> String {
    crate::report::sig(Some(v))
}

impl AlertLines {
    /// The line for `a`, or `None` when one for the same state went out less than
    /// [`ALERT_LINE_S`] ago (then it is counted into that state's next line). `total` is the
    /// number of alerts so far.
    pub fn line(&mut self, a: &Alert, total: usize) -> Option<String> {
        let entry = self.last.entry(a.state).or_insert((f64::NEG_INFINITY, 0));
        if a.t >= entry.0 && a.t - entry.0 < ALERT_LINE_S {
            entry.1 += 1;
            return None;
        }
        let held = entry.1;
        *entry = (a.t, 0);
        let more = if held > 0 {
            format!(
                ", +{held} more for {} in the last {ALERT_LINE_S:.0} s",
                a.state
            )
        } else {
            String::new()
        };
        Some(format!(
            "ALERT t={:.2} s: {} outside the 95 % interval for {} steps (error {}, half-width {}) [alert {total}{more}]",
            a.t,
            a.state,
            a.steps,
            num(a.error),
            num(a.half_width)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alert(t: f64, state: &'static str) -> Alert {
        Alert {
            t,
            state,
            steps: 10,
            error: 1.234567e-5,
            half_width: 2e-6,
        }
    }

    #[test]
    fn one_line_per_state_per_window_with_a_count() {
        let mut g = AlertLines::default();
        let first = g.line(&alert(0.0, "u"), 1).unwrap();
        assert!(first.contains("error 1.235e-5"), "{first}");
        assert!(g.line(&alert(1.0, "u"), 2).is_none());
        assert!(g.line(&alert(2.0, "u"), 3).is_none());
        assert!(g.line(&alert(2.0, "v"), 4).is_some());
        let next = g.line(&alert(5.5, "u"), 5).unwrap();
        assert!(next.contains("+2 more for u"), "{next}");
    }
}
