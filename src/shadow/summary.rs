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
