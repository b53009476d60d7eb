//! Republishing on a second link (`--republish`), for a ground station or a logger: each
//! next-step prediction as DEBUG_FLOAT_ARRAY `ustar_pred`, the running RMSE as
//! NAMED_VALUE_FLOAT `rmse_mdl` / `rmse_pers` once a second, the latest prediction's
//! 3-vectors as DEBUG_VECT (`pred_vel`, `pred_rate`, `hw95_vel`, `hw95_rate`) once a
//! second, alerts as STATUSTEXT (at most one a second, vehicle clock), and our heartbeat. Frames carry the vehicle's
//! system id once it is known.

use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::MavHeader;

use super::link::{connect, Link, LinkError};
use super::score::{Alert, Prediction, Scorer, Z95};
use super::vehicle::{OWN_COMPID, OWN_SYSID};

/// The republish link and what was last sent on it.
pub struct Republisher {
    link: Link,
    seq: u8,
    last_values: Option<Instant>,
    last_statustext: Option<f64>,
    last_error: Option<[f64; 12]>,
    last_prediction: Option<LastPrediction>,
}

/// The latest prediction, for the once-a-second DEBUG_VECT frames.
#[derive(Debug, Clone, Copy)]
struct LastPrediction {
    t_usec: u64,
    mean: [f32; 12],
    half: [f32; 12],
}

/// DEBUG_VECT name (at most 10 characters) and the first state index of its 3-vector:
/// predicted body velocity u v w and rates p q r, then their 95 % half-widths.
const VECTORS: [(&str, bool, usize); 4] = [
    ("pred_vel", false, 0),
    ("pred_rate", false, 3),
    ("hw95_vel", true, 0),
    ("hw95_rate", true, 3),
];

impl Republisher {
    /// Opens the republish link at `address`.
    pub fn open(address: &str) -> Result<Republisher, LinkError> {
        Ok(Republisher {
            link: connect(address, false)?,
            seq: 0,
            last_values: None,
            last_statustext: None,
            last_error: None,
            last_prediction: None,
        })
    }

    /// Sends one message, as the vehicle `vehicle` when known, else as ourselves.
    pub fn send(&mut self, vehicle: Option<(u8, u8)>, m: &MavMessage) {
        self.seq = self.seq.wrapping_add(1);
        let sys = vehicle.map(|v| v.0).unwrap_or(OWN_SYSID);
        self.link.send(
            MavHeader {
                system_id: sys.into(),
                component_id: OWN_COMPID,
                sequence: self.seq,
            },
            m,
        );
    }

    /// Keeps the latest one-step error, sent with the next prediction.
    pub fn scored(&mut self, error: Option<[f64; 12]>) {
        if let Some(e) = error {
            self.last_error = Some(e);
        }
    }

    /// An alert raised at row time `t`, as STATUSTEXT unless one went out less than 1 s before.
    pub fn alert(&mut self, vehicle: Option<(u8, u8)>, a: &Alert, t: f64) {
        if self.last_statustext.is_some_and(|s| t - s < 1.0 && t >= s) {
            return;
        }
        self.last_statustext = Some(t);
        let text = format!("ustar: {} out of 95% for {} steps", a.state, a.steps);
        let m = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: text.as_str().into(),
            id: 0,
            chunk_seq: 0,
        });
        self.send(vehicle, &m);
    }

    /// A shift alert as STATUSTEXT (always sent: one per rising edge of the miss rate).
    pub fn shift_alert(&mut self, vehicle: Option<(u8, u8)>, a: &super::intervals::ShiftAlert) {
        let text = format!(
            "ustar: shift? 95% interval missed {:.0}% of last {:.0}s",
            a.miss_rate * 100.0,
            a.window_s
        );
        let m = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: text.as_str().into(),
            id: 0,
            chunk_seq: 0,
        });
        self.send(vehicle, &m);
    }

    /// The prediction `p` for vehicle time `t_next`: means, 95 % half-widths and the last
    /// one-step errors per state, then the model's and Persistence's RMSE over all states.
    pub fn prediction(
        &mut self,
        vehicle: Option<(u8, u8)>,
        p: &Prediction,
        t_next: f64,
        scorer: &Scorer,
    ) {
        let mut data = [f32::NAN; 58];
        for j in 0..12 {
            data[j] = p.mean[j] as f32;
            match (&scorer.intervals, p.std) {
                (Some(li), s) => data[12 + j] = li.half_widths(&s.unwrap_or([1.0; 12]))[j] as f32,
                (None, Some(s)) => data[12 + j] = (Z95 * s[j]) as f32,
                (None, None) => {}
            }
            if let Some(e) = self.last_error {
                data[24 + j] = e[j] as f32;
            }
        }
        self.last_prediction = Some(LastPrediction {
            t_usec: (t_next * 1e6) as u64,
            mean: std::array::from_fn(|j| data[j]),
            half: std::array::from_fn(|j| data[12 + j]),
        });
        data[36] = scorer.model.group_rmse(0..12).unwrap_or(f64::NAN) as f32;
        data[37] = scorer.persistence.group_rmse(0..12).unwrap_or(f64::NAN) as f32;
        let m = MavMessage::DEBUG_FLOAT_ARRAY(DEBUG_FLOAT_ARRAY_DATA {
            time_usec: (t_next * 1e6) as u64,
            array_id: 0,
            name: "ustar_pred".into(),
            data,
        });
        self.send(vehicle, &m);
    }

    /// The running RMSE, once a second (wall clock), stamped with the last row's time.
    pub fn scores(&mut self, vehicle: Option<(u8, u8)>, last_row_t: Option<f64>, scorer: &Scorer) {
        if self
            .last_values
            .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return;
        }
        self.last_values = Some(Instant::now());
        let tb = (last_row_t.unwrap_or(0.0) * 1e3) as u32;
        let mut values: Vec<(&str, Option<f64>)> = vec![
            ("rmse_mdl", scorer.model.group_rmse(0..12)),
            ("rmse_pers", scorer.persistence.group_rmse(0..12)),
        ];
        if let Some(li) = &scorer.intervals {
            let s = li.summary();
            // names of at most 10 characters (NAMED_VALUE_FLOAT), docs/shadow-republish.md
            values.push(("miss_rate", li.window_miss_rate()));
            values.push(("picp_fix", s.fixed_picp95));
            values.push(("picp_ada", s.adaptive_picp95));
            values.push(("aci_q", li.adaptive_factor()));
        }
        for (name, v) in values {
            if let Some(v) = v {
                let m = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                    time_boot_ms: tb,
                    value: v as f32,
                    name: name.into(),
                });
                self.send(vehicle, &m);
            }
        }
        if let Some(p) = self.last_prediction {
            for (name, half, k) in VECTORS {
                let v = if half { &p.half } else { &p.mean };
                let m = MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
                    time_usec: p.t_usec,
                    x: v[k],
                    y: v[k + 1],
                    z: v[k + 2],
                    name: name.into(),
                });
                self.send(vehicle, &m);
            }
        }
    }
}
