//! The end-of-session summary: what was scored, what the link and the vehicle did, and
//! the rates and requests; printed by [`super::print_summary`] and written as
//! JSON with `--summary`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::assemble::AssembleStats;
use super::link::DecodeStats;
use super::score::{percentile, Alert, Scorer, GROUPS};
use super::session::ShadowError;

/// One rate request and what became of it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RateRequest {
    /// Message name.
    pub message: &'static str,
    /// Requested interval, µs.
    pub interval_us: f32,
    /// Times sent.
    pub tries: u32,
    /// COMMAND_ACK result (`MAV_RESULT_*`), or null when none came.
    pub result: Option<String>,
}

/// Measured rate of one message.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Rate {
    /// Messages received.
    pub count: u64,
    /// Mean rate over the session (receive clock), Hz.
    pub mean_hz: f64,
    /// Rate over the last full 5 s window, Hz.
    pub last_window_hz: f64,
}

/// Link-level counts.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LinkSummary {
    /// Decoder counts.
    pub decode: DecodeStats,
    /// Vehicle frames missing from the sequence numbers.
    pub lost_frames: u64,
    /// Vehicle frames that arrived behind a newer sequence number (or twice).
    pub out_of_sequence: u64,
    /// Silences longer than the loss limit.
    pub outages: u64,
    /// Longest silence, seconds.
    pub longest_outage_s: f64,
    /// TCP connects and serial reopens ([`crate::shadow::link::Link::reconnects`]).
    pub reconnects: u64,
    /// Frames that could not be sent.
    pub send_failures: u64,
}

/// The end-of-session summary (also written as JSON with `--summary`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    /// Vehicle link address.
    pub link: String,
    /// Calibrated / adaptive intervals and shift alerts (`--calibration`, `--adaptive`),
    /// else null.
    pub intervals: Option<super::intervals::IntervalsSummary>,
    /// Vehicle system and component id.
    pub vehicle: Option<(u8, u8)>,
    /// Wall time of the session, seconds.
    pub wall_s: f64,
    /// Vehicle-clock span covered by rows, seconds.
    pub vehicle_span_s: f64,
    /// Rows assembled.
    pub rows: u64,
    /// One-step predictions scored.
    pub scored_steps: u64,
    /// One-step RMSE per group, model.
    pub model_rmse: BTreeMap<&'static str, Option<f64>>,
    /// One-step RMSE per group, Persistence.
    pub persistence_rmse: BTreeMap<&'static str, Option<f64>>,
    /// PICP(0.95) over all states, for models with intervals.
    pub picp95: Option<f64>,
    /// PICP(0.95) per group.
    pub picp95_by_group: BTreeMap<&'static str, Option<f64>>,
    /// Alerts raised.
    pub alert_count: usize,
    /// The first 100 alerts.
    pub alerts: Vec<Alert>,
    /// Prediction latency, µs: p50, p99, max.
    pub latency_us: BTreeMap<&'static str, Option<f64>>,
    /// Warm-up restarts (gaps, reboots).
    pub history_restarts: u64,
    /// Row assembly counts (gaps, duplicates, reordering, reboots).
    pub assembly: AssembleStats,
    /// Link counts.
    pub link_stats: LinkSummary,
    /// Measured message rates.
    pub rates: BTreeMap<&'static str, Rate>,
    /// Rate requests sent and their answers.
    pub rate_requests: Vec<RateRequest>,
    /// Where the parameters came from and the output mapping used.
    pub controls_mapping: Option<String>,
    /// Parameters known.
    pub params_known: usize,
    /// Source of the controls (`SERVO_OUTPUT_RAW` or `ACTUATOR_OUTPUT_STATUS`).
    pub controls_source: Option<&'static str>,
    /// The episode CSV written.
    pub recorded: Option<PathBuf>,
    /// Rows written to it.
    pub recorded_rows: usize,
    /// Everything worth a warning.
    pub warnings: Vec<String>,
    /// Why nothing was scored (null when something was): see [`failure_reason`].
    pub failure: Option<String>,
    /// The airframe file written with `--write-airframe`, if any.
    pub airframe_written: Option<PathBuf>,
    /// With a switch: each history segment's expert and score, in order (absent otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub switch: Option<Vec<crate::model::switch::SwitchChoice>>,
}

impl Summary {
    /// Writes the summary as pretty JSON to `path`, atomically (`ustar_episode::atomic`).
    pub fn write_json(&self, path: &Path) -> Result<(), ShadowError> {
        let text = serde_json::to_string_pretty(self).expect("summary serialises");
        ustar_episode::atomic::write_atomic(path, text.as_bytes()).map_err(|e| ShadowError::Io {
            path: e.path,
            err: e.source,
        })
    }
}

/// Prediction latency, µs: p50, p99 and max.
pub fn latency_us(scorer: &Scorer) -> BTreeMap<&'static str, Option<f64>> {
    let lat = &scorer.latencies_us;
    let mut latency = BTreeMap::new();
    latency.insert("p50", percentile(lat, 50.0));
    latency.insert("p99", percentile(lat, 99.0));
    latency.insert("max", lat.iter().copied().reduce(f64::max));
    latency
}

/// PICP(0.95) per group, for models with intervals.
pub fn picp95_by_group(scorer: &Scorer) -> BTreeMap<&'static str, Option<f64>> {
    let mut picp_g = BTreeMap::new();
    for (name, r) in GROUPS {
        let inside: u64 = scorer.inside95[r.clone()].iter().sum();
        let n = scorer.with_interval * r.len() as u64;
        picp_g.insert(name, (n > 0).then(|| inside as f64 / n as f64));
    }
    picp_g
}

/// Why a session scored nothing, in the order a user would check: no frames, no rows,
/// no controls mapping (which parameters are missing and which airframe file would do),
/// the vehicle stayed disarmed. `None` when something was scored.
pub fn failure_reason(s: &Summary, params_missing: &[String]) -> Option<String> {
    if s.scored_steps > 0 {
        return None;
    }
    if s.link_stats.decode.frames == 0 {
        return Some(format!(
            "no MAVLink frames arrived on {} ({} bytes read, {} skipped as non-MAVLink)",
            s.link, s.link_stats.decode.bytes, s.link_stats.decode.skipped_bytes
        ));
    }
    if s.controls_mapping.is_none() {
        let presets = bundled_airframes();
        return Some(format!(
            "no controls mapping: the parameters {} are missing ({} known; the capture has no usable PARAM_VALUE list). Pass --airframe FILE.toml (docs/airframe-format.md) or a preset from airframes/ ({}), e.g. --airframe px4_sih_airplane for the PX4 SIH airplane; or write one from a capture that holds PARAM_VALUE messages with --write-airframe FILE.toml",
            params_missing.join(", "),
            s.params_known,
            if presets.is_empty() { "none found".to_string() } else { presets.join(", ") }
        ));
    }
    if s.assembly.missing_disarmed > 0 && s.assembly.missing_disarmed >= s.assembly.missing_rows / 2
    {
        return Some(format!(
            "the vehicle stayed disarmed: {} row(s) had every output at its disarmed value, so there were no controls to predict from",
            s.assembly.missing_disarmed
        ));
    }
    if s.rows == 0 {
        return Some(format!(
            "{} frames arrived but no complete 50 Hz row was assembled ({} rows missing: state {}, controls {}, wind {})",
            s.link_stats.decode.frames,
            s.assembly.missing_rows,
            s.assembly.missing_state,
            s.assembly.missing_controls,
            s.assembly.missing_wind
        ));
    }
    Some(format!(
        "{} rows assembled but none scored (fewer than the model's warm-up of consecutive rows)",
        s.rows
    ))
}

/// Names of the airframe files shipped in `airframes/` (without `.toml`).
pub fn bundled_airframes() -> Vec<String> {
    let mut v: Vec<String> = [
        std::path::PathBuf::from("airframes"),
        ustar_airframe::bundled_dir(),
    ]
    .iter()
    .filter_map(|d| std::fs::read_dir(d).ok())
    .flatten()
    .filter_map(|e| {
        let p = e.ok()?.path();
        if p.extension()? != "toml" {
            return None;
        }
        Some(p.file_stem()?.to_string_lossy().into_owned())
    })
    .collect();
    v.sort();
    v.dedup();
    v
}

/// The airframe file (docs/airframe-format.md) for the parameters a session collected: the
/// `CA_*` and `PWM_MAIN_*` values the controls mapping uses. `None` when there are none.
pub fn airframe_toml(params: &ustar_airframe::Params, link: &str) -> Option<String> {
    let keep: Vec<(&String, &f64)> = params
        .iter()
        .filter(|(k, _)| k.starts_with("CA_") || k.starts_with("PWM_MAIN_"))
        .collect();
    if keep.is_empty() {
        return None;
    }
    let mut o = String::new();
    o.push_str("# Written by `ustar shadow --write-airframe` from the PARAM_VALUE messages of\n");
    o.push_str(&format!("# {link}. Format: docs/airframe-format.md.\n"));
    o.push_str(&format!("name = {:?}\n[params]\n", format!("from {link}")));
    for (k, v) in keep {
        if v.fract() == 0.0 && v.abs() < 1e15 {
            o.push_str(&format!("{k} = {}\n", *v as i64));
        } else {
            o.push_str(&format!("{k} = {v:?}\n"));
        }
    }
    Some(o)
}
