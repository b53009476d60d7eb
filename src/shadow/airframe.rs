//! From PWM outputs to the model's controls: the vehicle's own PX4 output and
//! control-allocation parameters (read over the link, or from a TOML airframe file) turn
//! SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS microseconds into roll, pitch and yaw torque
//! commands and throttle, then into the JSBSim sign convention of `docs/data-format.md`.
//!
//! Per output channel n (1-based): `PWM_MAIN_FUNCn` (101-112 motor 1-12, 201-208 servo 1-8),
//! `PWM_MAIN_MINn` / `MAXn` / `DISn` (defaults 1000 / 2000 / 900 µs, PX4's defaults and the
//! fixed values of SITL, which has no such parameters), bit n-1 of `PWM_MAIN_REV`.
//! A servo's normalised position is `s = (pwm - (min+max)/2) / ((max-min)/2)`, a motor's
//! `(pwm - min) / (max - min)`. Servo k's torque effectiveness is
//! `CA_SV_CSk_TRQ_R/_P/_Y`, so the commanded torque is `τ = Σ_k TRQ_k (s_k - CA_SV_CSk_TRIM)`,
//! which inverts PX4's allocation `s = pinv(B) τ + trim` for any surface layout.
//! PX4 torque is roll right / nose up / nose right positive; the episode convention is
//! aileron = roll, elevator = -pitch (nose down positive), rudder = -yaw (nose left positive).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Errors reading an airframe file.
#[derive(Debug, thiserror::Error)]
pub enum AirframeError {
    /// The file could not be read.
    #[error("{path}: {err}")]
    Io { path: PathBuf, err: std::io::Error },
    /// The file is not valid TOML or a value is not a number.
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

/// Parameter values by PX4 name (integers stored as f64).
#[derive(Debug, Clone, Default)]
pub struct Params {
    values: BTreeMap<String, f64>,
    /// Names set from the airframe file; link values never replace them.
    fixed: std::collections::BTreeSet<String>,
    /// Set by the session when the vehicle's parameter list stopped arriving.
    pub list_settled: bool,
    /// `param_count` announced by the vehicle, when known.
    pub announced_count: Option<u16>,
    /// Distinct parameter indices received over the link.
    pub received: std::collections::BTreeSet<u16>,
}

impl Params {
    /// Reads an airframe TOML file: a `[params]` table of PX4 parameter names and numbers.
    /// ```toml
    /// [params]
    /// PWM_MAIN_FUNC1 = 201
    /// CA_SV_CS0_TRQ_R = 1.0
    /// ```
    pub fn from_toml(path: &Path) -> Result<Params, AirframeError> {
        let text = std::fs::read_to_string(path).map_err(|e| AirframeError::Io { path: path.into(), err: e })?;
        let fmt = |m: String| AirframeError::Format { path: path.into(), message: m };
        let doc: toml::Table = text.parse().map_err(|e: toml::de::Error| fmt(e.to_string()))?;
        let table = doc
            .get("params")
            .and_then(|v| v.as_table())
            .ok_or_else(|| fmt("no [params] table (PX4 parameter names = numbers)".into()))?;
        let mut p = Params::default();
        for (k, v) in table {
            let x = match v {
                toml::Value::Integer(i) => *i as f64,
                toml::Value::Float(f) => *f,
                toml::Value::Boolean(b) => f64::from(u8::from(*b)),
                other => return Err(fmt(format!("params.{k}: expected a number, found {}", other.type_str()))),
            };
            p.values.insert(k.clone(), x);
            p.fixed.insert(k.clone());
        }
        Ok(p)
    }

    /// Records a value from a PARAM_VALUE message (file values take precedence).
    pub fn set_from_link(&mut self, name: &str, value: f64, index: u16, count: u16) {
        if index != u16::MAX {
            self.received.insert(index);
            self.announced_count = Some(count);
        }
        if !self.fixed.contains(name) {
            self.values.insert(name.to_string(), value);
        }
    }

    /// A parameter value.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.values.get(name).copied()
    }

    /// True when the mapping can be built: nothing essential is missing, and either an
    /// airframe file gave the values or the link's parameter list is in (`list_settled`:
    /// all indices received, or no new value for a while).
    pub fn complete(&self) -> bool {
        self.missing().is_empty() && (!self.fixed.is_empty() || self.list_settled || self.list_received())
    }

    /// True when every index the vehicle announced has arrived.
    pub fn list_received(&self) -> bool {
        matches!(self.announced_count, Some(c) if c > 0 && self.received.len() >= c as usize)
    }

    /// Essential names not known yet (`PWM_MAIN_FUNCn` stands for "no output function at all").
    pub fn missing(&self) -> Vec<String> {
        let mut m = Vec::new();
        if !(1..=16).any(|n| self.get(&format!("PWM_MAIN_FUNC{n}")).is_some()) {
            m.push("PWM_MAIN_FUNCn".to_string());
        }
        match self.get("CA_SV_CS_COUNT") {
            None => m.push("CA_SV_CS_COUNT".to_string()),
            Some(c) => {
            for k in 0..(c.max(0.0) as usize).min(8) {
                for s in ["TRQ_R", "TRQ_P", "TRQ_Y"] {
                    let n = format!("CA_SV_CS{k}_{s}");
                    if self.get(&n).is_none() {
                        m.push(n);
                    }
                }
            }
            }
        }
        m
    }

    /// Number of known values.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True when no value is known.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
}

/// What one output channel does.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    Motor,
    /// Control-allocation servo index (0-based, `CA_SV_CSk`).
    Servo(usize),
}

#[derive(Debug, Clone, Copy)]
struct Channel {
    index: usize,
    role: Role,
    min: f64,
    max: f64,
    dis: f64,
    rev: bool,
}

/// The output mapping built from [`Params`].
#[derive(Debug, Clone)]
pub struct Mixer {
    channels: Vec<Channel>,
    /// Per servo k: (TRQ_R, TRQ_P, TRQ_Y, TRIM).
    servos: Vec<[f64; 4]>,
    /// Human-readable description of the mapping and the defaults used.
    pub description: String,
}

/// Why a PWM sample gave no controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MixError {
    /// Every mapped output reads its disarmed value: the vehicle is disarmed.
    Disarmed,
    /// A mapped channel is missing in the message (0 µs or beyond its channel count).
    ChannelMissing,
}

impl Mixer {
    /// Builds the mapping; `None` while needed parameters are missing.
    pub fn new(p: &Params) -> Option<Mixer> {
        if !p.complete() {
            return None;
        }
        let rev = p.get("PWM_MAIN_REV").unwrap_or(0.0) as u32;
        let mut channels = Vec::new();
        let mut defaults = Vec::new();
        let mut desc = Vec::new();
        for n in 1..=16usize {
            let Some(f) = p.get(&format!("PWM_MAIN_FUNC{n}")) else { continue };
            let f = f as i64;
            let role = match f {
                101..=112 => Role::Motor,
                201..=208 => Role::Servo((f - 201) as usize),
                _ => continue,
            };
            let get = |what: &str, d: f64, defaults: &mut Vec<String>| match p.get(&format!("PWM_MAIN_{what}{n}")) {
                Some(v) => v,
                None => {
                    defaults.push(format!("{what}{n}"));
                    d
                }
            };
            let min = get("MIN", 1000.0, &mut defaults);
            let max = get("MAX", 2000.0, &mut defaults);
            let dis = get("DIS", 900.0, &mut defaults);
            let ch = Channel { index: n - 1, role, min, max, dis, rev: rev & (1 << (n - 1)) != 0 };
            desc.push(match role {
                Role::Motor => format!("ch{n}=motor{}", f - 100),
                Role::Servo(k) => format!("ch{n}=CS{k}"),
            });
            channels.push(ch);
        }
        let count = p.get("CA_SV_CS_COUNT").unwrap_or(0.0).max(0.0) as usize;
        let servos: Vec<[f64; 4]> = (0..count.min(8))
            .map(|k| {
                let g = |s: &str| p.get(&format!("CA_SV_CS{k}_{s}")).unwrap_or(0.0);
                [g("TRQ_R"), g("TRQ_P"), g("TRQ_Y"), g("TRIM")]
            })
            .collect();
        for (k, s) in servos.iter().enumerate() {
            let ty = p.get(&format!("CA_SV_CS{k}_TYPE")).map(|t| t.to_string()).unwrap_or_else(|| "?".into());
            desc.push(format!("CS{k} type {ty} trq [{}, {}, {}] trim {}", s[0], s[1], s[2], s[3]));
        }
        let mut description = desc.join(", ");
        if !defaults.is_empty() {
            description.push_str(&format!(
                "; PWM_MAIN_MIN/MAX/DIS not sent for {} channel value(s), PX4 defaults 1000/2000/900 µs used (SITL has none)",
                defaults.len()
            ));
        }
        Some(Mixer { channels, servos, description })
    }

    /// Controls `[elevator, aileron, rudder, throttle]` (JSBSim convention) from output
    /// values in µs indexed by channel (0-based); 0 or NaN means "not sent".
    pub fn controls(&self, pwm: &[f64]) -> Result<[f64; 4], MixError> {
        let mut torque = [0.0f64; 3];
        let mut thr_sum = 0.0;
        let mut motors = 0usize;
        let mut disarmed = true;
        for ch in &self.channels {
            let v = pwm.get(ch.index).copied().unwrap_or(0.0);
            if !(v.is_finite() && v > 0.0) {
                return Err(MixError::ChannelMissing);
            }
            if (v - ch.dis).abs() > 0.5 {
                disarmed = false;
            }
            match ch.role {
                Role::Motor => {
                    let mut m = ((v - ch.min) / (ch.max - ch.min)).clamp(0.0, 1.0);
                    if ch.rev {
                        m = 1.0 - m;
                    }
                    thr_sum += m;
                    motors += 1;
                }
                Role::Servo(k) => {
                    let half = (ch.max - ch.min) / 2.0;
                    let mut s = ((v - (ch.min + ch.max) / 2.0) / half).clamp(-1.0, 1.0);
                    if ch.rev {
                        s = -s;
                    }
                    if let Some(e) = self.servos.get(k) {
                        for a in 0..3 {
                            torque[a] += e[a] * (s - e[3]);
                        }
                    }
                }
            }
        }
        if disarmed && !self.channels.is_empty() {
            return Err(MixError::Disarmed);
        }
        let thr = if motors > 0 { thr_sum / motors as f64 } else { 0.0 };
        Ok([
            (-torque[1]).clamp(-1.0, 1.0),
            torque[0].clamp(-1.0, 1.0),
            (-torque[2]).clamp(-1.0, 1.0),
            thr,
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sih() -> Params {
        let mut p = Params::default();
        for (k, v) in [
            ("PWM_MAIN_FUNC1", 201.0),
            ("PWM_MAIN_FUNC2", 202.0),
            ("PWM_MAIN_FUNC3", 203.0),
            ("PWM_MAIN_FUNC4", 101.0),
            ("PWM_MAIN_FUNC5", 0.0),
            ("PWM_MAIN_FUNC6", 0.0),
            ("PWM_MAIN_FUNC7", 0.0),
            ("PWM_MAIN_FUNC8", 0.0),
            ("PWM_MAIN_REV", 0.0),
            ("CA_SV_CS_COUNT", 3.0),
            ("CA_SV_CS0_TRQ_R", 1.0),
            ("CA_SV_CS0_TRQ_P", 0.0),
            ("CA_SV_CS0_TRQ_Y", 0.0),
            ("CA_SV_CS1_TRQ_R", 0.0),
            ("CA_SV_CS1_TRQ_P", 1.0),
            ("CA_SV_CS1_TRQ_Y", 0.0),
            ("CA_SV_CS2_TRQ_R", 0.0),
            ("CA_SV_CS2_TRQ_P", 0.0),
            ("CA_SV_CS2_TRQ_Y", 1.0),
        ] {
            p.set_from_link(k, v, 0, 1);
        }
        p.list_settled = true;
        p
    }

    #[test]
    fn px4_nose_up_pitch_becomes_negative_jsbsim_elevator() {
        let m = Mixer::new(&sih()).unwrap();
        // servo 2 (elevator) at 1750 µs = +0.5 pitch torque (nose up) -> elevator -0.5
        let c = m.controls(&[1600.0, 1750.0, 1300.0, 1250.0]).unwrap();
        assert!((c[0] + 0.5).abs() < 1e-12, "{c:?}");
        assert!((c[1] - 0.2).abs() < 1e-12);
        assert!((c[2] - 0.4).abs() < 1e-12, "yaw -0.4 (nose left) -> rudder +0.4");
        assert!((c[3] - 0.25).abs() < 1e-12);
    }

    #[test]
    fn disarmed_outputs_give_no_controls() {
        let m = Mixer::new(&sih()).unwrap();
        assert_eq!(m.controls(&[900.0, 900.0, 900.0, 900.0]), Err(MixError::Disarmed));
        assert_eq!(m.controls(&[1500.0, 1500.0, 1500.0]), Err(MixError::ChannelMissing));
    }

    #[test]
    fn split_ailerons_recover_the_roll_torque() {
        let mut p = sih();
        p.set_from_link("CA_SV_CS_COUNT", 4.0, 0, 1);
        p.set_from_link("PWM_MAIN_FUNC5", 204.0, 0, 1);
        for (k, v) in [("CA_SV_CS0_TRQ_R", -0.5), ("CA_SV_CS3_TRQ_R", 0.5), ("CA_SV_CS3_TRQ_P", 0.0), ("CA_SV_CS3_TRQ_Y", 0.0)] {
            p.set_from_link(k, v, 0, 1);
        }
        let m = Mixer::new(&p).unwrap();
        // allocation for roll 0.3: left -0.3, right +0.3
        let c = m.controls(&[1350.0, 1500.0, 1500.0, 1000.0, 1650.0]).unwrap();
        assert!((c[1] - 0.3).abs() < 1e-12, "{c:?}");
    }
}
