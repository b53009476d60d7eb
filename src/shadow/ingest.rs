//! From received MAVLink messages to the assembler's measurements: attitude
//! (ATTITUDE_QUATERNION, with ATTITUDE only while no quaternion came for 1 s), local
//! position, wind, and the PWM outputs of one control source (SERVO_OUTPUT_RAW or
//! ACTUATOR_OUTPUT_STATUS) turned into controls by the controls mapping. It also keeps the
//! receive-side link counts: frames lost or out of sequence, silences.

use mavlink::dialects::common::*;
use mavlink::MessageData;

use super::airframe::{MixError, Mixer};
use super::assemble::Assembler;
use super::display::Display;
use super::summary::LinkSummary;

/// The receive side of a session.
#[derive(Debug)]
pub struct Ingest {
    seq: Option<u8>,
    /// Lost and out-of-sequence frames and outages (the other counts are the link's).
    pub health: LinkSummary,
    last_rx: Option<f64>,
    silent_reported: bool,
    ctl_source: Option<u32>,
    ctl_last_rx: f64,
    prefer_quat_until: f64,
}

impl Default for Ingest {
    fn default() -> Self {
        Ingest {
            seq: None,
            health: LinkSummary::default(),
            last_rx: None,
            silent_reported: false,
            ctl_source: None,
            ctl_last_rx: f64::NEG_INFINITY,
            prefer_quat_until: f64::NEG_INFINITY,
        }
    }
}

impl Ingest {
    /// The latest receive time, seconds (never goes back).
    pub fn last_rx(&self) -> Option<f64> {
        self.last_rx
    }

    /// The message id the controls come from, once one was seen.
    pub fn controls_source(&self) -> Option<u32> {
        self.ctl_source
    }

    /// Takes note of a message received at `rx`: a silence longer than `silence_s` before
    /// it counts as an outage.
    pub fn arrival(&mut self, rx: f64, silence_s: f64, display: &mut Display) {
        if let Some(last) = self.last_rx {
            let silence = rx - last;
            if silence > silence_s {
                self.health.outages += 1;
                self.health.longest_outage_s = self.health.longest_outage_s.max(silence);
                display.event(&format!(
                    "link: {silence:.1} s without data, now receiving again"
                ));
            }
        }
        self.silent_reported = false;
        self.last_rx = Some(match self.last_rx {
            Some(l) if l > rx => l,
            _ => rx,
        });
    }

    /// Reports, once per silence, a live link silent for longer than `silence_s` at `now`.
    pub fn silence(&mut self, now: f64, silence_s: f64, display: &mut Display) {
        if self.silent_reported {
            return;
        }
        if let Some(l) = self.last_rx {
            if now - l > silence_s {
                self.silent_reported = true;
                display.event(&format!("link: no data for {:.1} s", now - l));
            }
        }
    }

    /// Counts the vehicle's sequence number `seq`: gaps are lost frames; a duplicate, or a
    /// frame behind a newer one, is out of sequence (and was not lost after all).
    pub fn sequence(&mut self, seq: u8) {
        if let Some(prev) = self.seq {
            let d = seq.wrapping_sub(prev);
            if d == 0 || d > 128 {
                self.health.out_of_sequence += 1;
                if d > 128 {
                    self.health.lost_frames = self.health.lost_frames.saturating_sub(1);
                }
            } else {
                self.health.lost_frames += (d - 1) as u64;
                self.seq = Some(seq);
            }
        } else {
            self.seq = Some(seq);
        }
    }

    /// Adds what `msg` (received at `rx`) measures to the assembler. Controls need the
    /// mapping `mixer`; without one, outputs are dropped. Other messages are ignored.
    pub fn measure(
        &mut self,
        msg: &MavMessage,
        rx: f64,
        asm: &mut Assembler,
        mixer: Option<&Mixer>,
    ) {
        let t_ref = asm.vehicle_time().unwrap_or(0.0);
        match msg {
            MavMessage::ATTITUDE_QUATERNION(a) => {
                let t = a.time_boot_ms as f64 * 1e-3;
                self.prefer_quat_until = rx + 1.0;
                asm.add_attitude(
                    t,
                    [a.q1 as f64, a.q2 as f64, a.q3 as f64, a.q4 as f64],
                    [a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64],
                );
            }
            MavMessage::ATTITUDE(a) if rx > self.prefer_quat_until => {
                let t = a.time_boot_ms as f64 * 1e-3;
                let q = ustar_episode::frames::euler_to_quat([
                    a.roll as f64,
                    a.pitch as f64,
                    a.yaw as f64,
                ]);
                asm.add_attitude(
                    t,
                    q,
                    [a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64],
                );
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                let t = p.time_boot_ms as f64 * 1e-3;
                asm.add_position(
                    t,
                    [p.x as f64, p.y as f64, p.z as f64],
                    [p.vx as f64, p.vy as f64, p.vz as f64],
                );
            }
            MavMessage::SERVO_OUTPUT_RAW(s)
                if s.port == 0 && self.use_controls(SERVO_OUTPUT_RAW_DATA::ID, rx) =>
            {
                // time_usec is a u32 of µs since boot: unwrap it next to the state clock
                let wrap = 4294.967296;
                let mut t = s.time_usec as f64 * 1e-6;
                t += ((t_ref - t) / wrap).round() * wrap;
                let pwm = [
                    s.servo1_raw,
                    s.servo2_raw,
                    s.servo3_raw,
                    s.servo4_raw,
                    s.servo5_raw,
                    s.servo6_raw,
                    s.servo7_raw,
                    s.servo8_raw,
                    s.servo9_raw,
                    s.servo10_raw,
                    s.servo11_raw,
                    s.servo12_raw,
                    s.servo13_raw,
                    s.servo14_raw,
                    s.servo15_raw,
                    s.servo16_raw,
                ]
                .map(|v| v as f64);
                controls(asm, mixer, t, &pwm);
            }
            MavMessage::ACTUATOR_OUTPUT_STATUS(a)
                if self.use_controls(ACTUATOR_OUTPUT_STATUS_DATA::ID, rx) =>
            {
                let t = a.time_usec as f64 * 1e-6;
                let pwm: Vec<f64> = (0..32)
                    .map(|i| {
                        if a.active & (1 << i) != 0 || a.active == 0 {
                            a.actuator[i] as f64
                        } else {
                            0.0
                        }
                    })
                    .collect();
                controls(asm, mixer, t, &pwm);
            }
            MavMessage::ODOMETRY(o) => {
                asm.add_reset_counter(o.time_usec as f64 * 1e-6, o.reset_counter);
            }
            MavMessage::WIND_COV(w) => {
                let t = w.time_usec as f64 * 1e-6;
                asm.add_wind(t, [w.wind_x as f64, w.wind_y as f64, w.wind_z as f64]);
            }
            _ => {}
        }
    }

    /// Locks the control source to the first one seen; switches when it has been silent for 1 s.
    fn use_controls(&mut self, id: u32, rx: f64) -> bool {
        match self.ctl_source {
            Some(s) if s == id => {
                self.ctl_last_rx = rx;
                true
            }
            Some(_) if rx - self.ctl_last_rx < 1.0 => false,
            _ => {
                self.ctl_source = Some(id);
                self.ctl_last_rx = rx;
                true
            }
        }
    }
}

/// Maps PWM outputs to controls: disarmed outputs give a row without controls, outputs
/// the mapping cannot use give nothing.
fn controls(asm: &mut Assembler, mixer: Option<&Mixer>, t: f64, pwm: &[f64]) {
    let Some(m) = mixer else { return };
    match m.controls(pwm) {
        Ok(u) => asm.add_controls(t, Some(u)),
        Err(MixError::Disarmed) => asm.add_controls(t, None),
        Err(MixError::ChannelMissing) => {}
    }
}
