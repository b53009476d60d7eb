//! What the summary says about one input: the per-topic rates and gaps, the warnings
//! about the input as a whole, and the assembled [`ImportSummary`].

use std::path::Path;

use crate::source::{Log, LogFormat};
use crate::{
    Completeness, ControlMappingSummary, ImportSummary, SegmentSummary, TopicSummary, WindSummary,
};

/// ` (the file is truncated at byte N of M: why)` for a truncated log, else empty: the
/// tail of errors whose cause may be the truncation.
pub(super) fn truncation_note(log: &Log) -> String {
    match &log.completeness {
        Completeness::Complete => String::new(),
        Completeness::Truncated {
            at_byte,
            file_bytes,
            reason,
        } => {
            format!(" (the file is truncated at byte {at_byte} of {file_bytes}: {reason})")
        }
    }
}

/// The format layer's warnings, and one for a truncated file.
pub(super) fn log_warnings(log: &Log) -> Vec<String> {
    let mut warnings = log.warnings.clone();
    if let Completeness::Truncated {
        at_byte,
        file_bytes,
        reason,
    } = &log.completeness
    {
        warnings.push(format!(
            "file truncated at byte {at_byte} of {file_bytes} ({reason}); data before it are used"
        ));
    }
    warnings
}

/// The warning for a control-mapping parameter changed during the log, if one was.
pub(super) fn param_change_warning(log: &Log) -> Option<String> {
    let (name, _) = log
        .param_changes
        .iter()
        .find(|(n, _)| n.starts_with("CA_SV_CS") || n == "CA_SV_CS_COUNT")?;
    Some(format!(
        "parameter {name} changed during the log; the mapping uses the initial values"
    ))
}

/// What was decided for one input, beside the log's own facts.
pub(super) struct Decided {
    /// The vehicle classification in words.
    pub(super) vehicle: String,
    /// The control mapping.
    pub(super) control_mapping: ControlMappingSummary,
    /// The wind source.
    pub(super) wind: WindSummary,
    /// The exported segments.
    pub(super) segments: Vec<SegmentSummary>,
    /// Every warning, in the order found.
    pub(super) warnings: Vec<String>,
}

/// The summary of importing `log` from `path` (topic gaps counted against `gap`).
pub(super) fn summary(path: &Path, log: &Log, gap: f64, d: Decided) -> ImportSummary {
    ImportSummary {
        input: path.to_path_buf(),
        format: match log.format {
            LogFormat::Ulog => "ulog".into(),
            LogFormat::Ulog2Csv => "ulog2csv".into(),
        },
        px4_version: log.px4_version(),
        vehicle: d.vehicle,
        topics: topic_summaries(log, gap),
        dropouts: log.dropouts,
        dropout_ms: log.dropout_ms,
        control_mapping: d.control_mapping,
        wind: d.wind,
        completeness: log.completeness.clone(),
        segments: d.segments,
        warnings: d.warnings,
    }
}

/// Rate, gaps longer than `gap` (none for [`crate::SLOW_TOPICS`]) and reordering of every
/// topic instance read;
/// `airspeed_validated` only where it was used (no land detector: the evidence rule).
fn topic_summaries(log: &Log, gap: f64) -> Vec<TopicSummary> {
    let land = log.first("vehicle_land_detected").is_some();
    log.topics
        .iter()
        .filter(|td| !(land && td.topic == "airspeed_validated"))
        .map(|td| {
            let non_monotonic = td.timestamp.windows(2).filter(|w| w[1] <= w[0]).count();
            // Sorted timestamps: borrowed when already in order (the usual case).
            let sorted_copy;
            let ts: &[u64] = if non_monotonic == 0 {
                &td.timestamp
            } else {
                let mut v = td.timestamp.clone();
                v.sort_unstable();
                sorted_copy = v;
                &sorted_copy
            };
            let sec = |x: u64| x as f64 / 1e6;
            let (first, last) = (
                ts.first().map_or(0.0, |&x| sec(x)),
                ts.last().map_or(0.0, |&x| sec(x)),
            );
            let (mut gaps, mut max_gap) = (0usize, 0.0f64);
            // Slow topics publish on change: a long interval there is no gap.
            let counts_gaps = !crate::is_slow_topic(&td.topic);
            for w in ts.windows(2) {
                let d = sec(w[1]) - sec(w[0]);
                gaps += (counts_gaps && d > gap) as usize;
                max_gap = max_gap.max(d);
            }
            let span = last - first;
            TopicSummary {
                topic: td.topic.clone(),
                instance: td.instance,
                messages: td.len(),
                t_first: first,
                t_last: last,
                rate_hz: if span > 0.0 {
                    (ts.len() - 1) as f64 / span
                } else {
                    0.0
                },
                gaps,
                max_gap_s: max_gap,
                non_monotonic,
            }
        })
        .collect()
}
