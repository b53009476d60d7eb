//! From PWM outputs to the model's controls, live: the vehicle's PX4 parameters (read over
//! the link, or from an airframe file) are collected here ([`Params`]); the output channels
//! and the unmixing come from the `ustar-airframe` crate, the rule `ustar import` uses too.
//! This module only adds the step from SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS pulses to
//! actuator values ([`ustar_airframe::OutputChannel::actuator_value`]: servo in [-1, 1]
//! about the channel's centre, motor in [0, 1]) and the disarmed test.

use ustar_airframe::{
    Actuator, AirframeFile, Allocation, Outputs, Unmix, MAX_MOTORS, MAX_SERVOS, PWM_DEFAULTS,
};

/// Parameter values by PX4 name (integers stored as f64).
#[derive(Debug, Clone, Default)]
pub struct Params {
    values: ustar_airframe::Params,
    /// The airframe file the fixed values came from.
    file: Option<AirframeFile>,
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
    /// The values of an airframe file's `[params]`, which link values never replace; its
    /// `[[servo]]` / `[throttle]` overrides are kept for [`Mixer::new`].
    pub fn from_file(file: AirframeFile) -> Params {
        Params {
            values: file.params.clone(),
            fixed: file.params.keys().cloned().collect(),
            file: Some(file),
            ..Params::default()
        }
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
        self.missing().is_empty()
            && (!self.fixed.is_empty() || self.list_settled || self.list_received())
    }

    /// True when every index the vehicle announced has arrived.
    pub fn list_received(&self) -> bool {
        matches!(self.announced_count, Some(c) if c > 0 && self.received.len() >= c as usize)
    }

    /// Essential names not known yet (`PWM_MAIN_FUNCn` stands for "no output function at all").
    pub fn missing(&self) -> Vec<String> {
        let mut m = Vec::new();
        if !Outputs::any_function(&self.values) {
            m.push("PWM_MAIN_FUNCn".to_string());
        }
        if self.file.as_ref().is_some_and(|f| f.servos.is_some()) {
            return m; // the file lists the servos
        }
        match self.get("CA_SV_CS_COUNT") {
            None => m.push("CA_SV_CS_COUNT".to_string()),
            Some(c) => {
                for k in 0..(c.max(0.0) as usize).min(MAX_SERVOS) {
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

    /// Every known value by PX4 name (file and link), for `--write-airframe`.
    pub fn values(&self) -> &ustar_airframe::Params {
        &self.values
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

/// The output mapping built from [`Params`].
#[derive(Debug, Clone)]
pub struct Mixer {
    outputs: Outputs,
    unmix: Unmix,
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
        let alloc = match &p.file {
            Some(f) => f.allocation(&p.values, "vehicle parameters"),
            None => Allocation::from_params(&p.values, "vehicle parameters"),
        };
        let alloc = alloc.ok().flatten()?;
        let outputs = Outputs::from_params(&p.values);
        let mut unmix = alloc.unmix();
        let mut desc: Vec<String> = outputs
            .channels
            .iter()
            .map(|c| match c.actuator {
                Actuator::Motor(m) => format!("ch{}=motor{}", c.index + 1, m + 1),
                Actuator::Servo(k) => format!("ch{}=CS{k}", c.index + 1),
            })
            .collect();
        for d in &alloc.servos {
            let ty = p
                .get(&format!("CA_SV_CS{}_TYPE", d.slot))
                .map(|t| t.to_string())
                .unwrap_or_else(|| "?".into());
            desc.push(format!(
                "CS{} type {ty} trq [{}, {}, {}] trim {}",
                d.slot, d.torque[0], d.torque[1], d.torque[2], d.trim
            ));
        }
        let drives = |a: Actuator| outputs.channels.iter().any(|c| c.actuator == a);
        let unwired: Vec<usize> = unmix
            .used
            .iter()
            .copied()
            .filter(|&k| !drives(Actuator::Servo(k)))
            .collect();
        if !unwired.is_empty() {
            desc.push(format!(
                "servo slot(s) {unwired:?} drive no output channel: their torque share is left out"
            ));
        }
        let (wired, idle): (Vec<usize>, Vec<usize>) = unmix
            .motors
            .iter()
            .partition(|&&m| drives(Actuator::Motor(m)));
        if !idle.is_empty() {
            desc.push(format!(
                "throttle motor(s) {idle:?} drive no output channel: left out of the mean"
            ));
        }
        unmix.motors = wired;
        desc.push(format!(
            "throttle = mean of motor slot(s) {:?}",
            unmix.motors
        ));
        let mut description = desc.join(", ");
        if !outputs.defaulted.is_empty() {
            description.push_str(&format!(
                "; PWM_MAIN_MIN/MAX/DIS not sent for {} channel value(s), PX4 defaults {}/{}/{} µs used (SITL has none)",
                outputs.defaulted.len(),
                PWM_DEFAULTS[0],
                PWM_DEFAULTS[1],
                PWM_DEFAULTS[2]
            ));
        }
        Some(Mixer {
            outputs,
            unmix,
            description,
        })
    }

    /// Controls `[elevator, aileron, rudder, throttle]` (JSBSim convention) from output
    /// values in µs indexed by channel (0-based); 0 or NaN means "not sent".
    pub fn controls(&self, pwm: &[f64]) -> Result<[f64; 4], MixError> {
        let mut servo = [f64::NAN; MAX_SERVOS];
        let mut motor = [0.0f64; MAX_MOTORS];
        let mut disarmed = true;
        for ch in &self.outputs.channels {
            let v = pwm.get(ch.index).copied().unwrap_or(0.0);
            if !(v.is_finite() && v > 0.0) {
                return Err(MixError::ChannelMissing);
            }
            if (v - ch.disarmed).abs() > 0.5 {
                disarmed = false;
            }
            match ch.actuator {
                Actuator::Motor(m) => motor[m] = ch.actuator_value(v),
                Actuator::Servo(k) => servo[k] = ch.actuator_value(v),
            }
        }
        if disarmed && !self.outputs.channels.is_empty() {
            return Err(MixError::Disarmed);
        }
        let u = &self.unmix;
        // A slot that drives no channel contributes nothing: it reads as its trim.
        let [e, a, r] = u.surfaces(|j| {
            let s = servo[u.used[j]];
            if s.is_nan() {
                u.trims[j]
            } else {
                s
            }
        });
        Ok([e, a, r, u.throttle(|j| motor[u.motors[j]])])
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
        assert!(
            (c[2] - 0.4).abs() < 1e-12,
            "yaw -0.4 (nose left) -> rudder +0.4"
        );
        assert!((c[3] - 0.25).abs() < 1e-12);
    }

    #[test]
    fn disarmed_outputs_give_no_controls() {
        let m = Mixer::new(&sih()).unwrap();
        assert_eq!(
            m.controls(&[900.0, 900.0, 900.0, 900.0]),
            Err(MixError::Disarmed)
        );
        assert_eq!(
            m.controls(&[1500.0, 1500.0, 1500.0]),
            Err(MixError::ChannelMissing)
        );
    }

    #[test]
    fn split_ailerons_recover_the_roll_torque() {
        let mut p = sih();
        p.set_from_link("CA_SV_CS_COUNT", 4.0, 0, 1);
        p.set_from_link("PWM_MAIN_FUNC5", 204.0, 0, 1);
        for (k, v) in [
            ("CA_SV_CS0_TRQ_R", -0.5),
            ("CA_SV_CS3_TRQ_R", 0.5),
            ("CA_SV_CS3_TRQ_P", 0.0),
            ("CA_SV_CS3_TRQ_Y", 0.0),
        ] {
            p.set_from_link(k, v, 0, 1);
        }
        let m = Mixer::new(&p).unwrap();
        // allocation for roll 0.3: left -0.3, right +0.3
        let c = m
            .controls(&[1350.0, 1500.0, 1500.0, 1000.0, 1650.0])
            .unwrap();
        assert!((c[1] - 0.3).abs() < 1e-12, "{c:?}");
    }
}
