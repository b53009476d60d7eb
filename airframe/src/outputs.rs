//! PX4's PWM output channels: which actuator each `PWM_MAIN` channel drives and its
//! pulse range, from `PWM_MAIN_FUNCn`, `PWM_MAIN_MINn` / `MAXn` / `DISn` and `PWM_MAIN_REV`.

use crate::{Params, MAX_MOTORS, MAX_OUTPUTS, MAX_SERVOS};

/// PX4's default `PWM_MAIN_MIN` / `MAX` / `DIS` in µs, also the fixed values of SITL,
/// which has no such parameters.
pub const PWM_DEFAULTS: [f64; 3] = [1000.0, 2000.0, 900.0];

/// What an output channel drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Actuator {
    /// Motor slot (0-based; `PWM_MAIN_FUNCn` 101..112).
    Motor(usize),
    /// Servo slot (0-based, `CA_SV_CSk`; `PWM_MAIN_FUNCn` 201..208).
    Servo(usize),
}

/// One PWM output channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputChannel {
    /// Channel index, 0-based (`PWM_MAIN_FUNC{index + 1}`).
    pub index: usize,
    /// What it drives.
    pub actuator: Actuator,
    /// Pulse at actuator value -1 (servo) or 0 (motor), µs.
    pub min: f64,
    /// Pulse at actuator value +1, µs.
    pub max: f64,
    /// Pulse while disarmed, µs.
    pub disarmed: f64,
    /// Bit `index` of `PWM_MAIN_REV`: the output is reversed.
    pub reversed: bool,
}

/// The channels that drive a motor or a servo, and the range values PX4's defaults filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// Mapped channels, ascending.
    pub channels: Vec<OutputChannel>,
    /// `MINn`, `MAXn`, `DISn` names not given, for which [`PWM_DEFAULTS`] were used.
    pub defaulted: Vec<String>,
}

impl Outputs {
    /// The output channels from `PWM_MAIN_*` parameters; channels with another function
    /// (or none) are left out.
    pub fn from_params(p: &Params) -> Outputs {
        let rev = p.get("PWM_MAIN_REV").copied().unwrap_or(0.0) as u32;
        let mut channels = Vec::new();
        let mut defaulted = Vec::new();
        for n in 1..=MAX_OUTPUTS {
            let Some(&f) = p.get(&format!("PWM_MAIN_FUNC{n}")) else {
                continue;
            };
            let f = f as i64;
            let actuator = match f {
                101..=112 if ((f - 101) as usize) < MAX_MOTORS => {
                    Actuator::Motor((f - 101) as usize)
                }
                201..=208 if ((f - 201) as usize) < MAX_SERVOS => {
                    Actuator::Servo((f - 201) as usize)
                }
                _ => continue,
            };
            let mut range = |what: &str, d: f64| match p.get(&format!("PWM_MAIN_{what}{n}")) {
                Some(&v) => v,
                None => {
                    defaulted.push(format!("{what}{n}"));
                    d
                }
            };
            let min = range("MIN", PWM_DEFAULTS[0]);
            let max = range("MAX", PWM_DEFAULTS[1]);
            let disarmed = range("DIS", PWM_DEFAULTS[2]);
            channels.push(OutputChannel {
                index: n - 1,
                actuator,
                min,
                max,
                disarmed,
                reversed: rev & (1 << (n - 1)) != 0,
            });
        }
        Outputs {
            channels,
            defaulted,
        }
    }

    /// True when some channel drives an output function (`PWM_MAIN_FUNCn` given at all).
    pub fn any_function(p: &Params) -> bool {
        (1..=MAX_OUTPUTS).any(|n| p.contains_key(&format!("PWM_MAIN_FUNC{n}")))
    }
}

impl OutputChannel {
    /// The actuator value a pulse of `pwm` µs stands for: a servo's in [-1, 1] about the
    /// centre `(min + max) / 2`, a motor's in [0, 1] from `min`; reversal applied.
    pub fn actuator_value(&self, pwm: f64) -> f64 {
        match self.actuator {
            Actuator::Motor(_) => {
                let m = ((pwm - self.min) / (self.max - self.min)).clamp(0.0, 1.0);
                if self.reversed {
                    1.0 - m
                } else {
                    m
                }
            }
            Actuator::Servo(_) => {
                let half = (self.max - self.min) / 2.0;
                let s = ((pwm - (self.min + self.max) / 2.0) / half).clamp(-1.0, 1.0);
                if self.reversed {
                    -s
                } else {
                    s
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn functions_ranges_and_reversal() {
        let p: Params = [
            ("PWM_MAIN_FUNC1", 201.0),
            ("PWM_MAIN_FUNC2", 101.0),
            ("PWM_MAIN_FUNC3", 0.0),
            ("PWM_MAIN_MIN1", 1100.0),
            ("PWM_MAIN_MAX1", 1900.0),
            ("PWM_MAIN_REV", 2.0),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), *v))
        .collect();
        let o = Outputs::from_params(&p);
        assert_eq!(o.channels.len(), 2);
        assert_eq!(o.channels[0].actuator, Actuator::Servo(0));
        assert!((o.channels[0].actuator_value(1700.0) - 0.5).abs() < 1e-12);
        assert_eq!(o.channels[1].actuator, Actuator::Motor(0));
        assert!(
            (o.channels[1].actuator_value(1250.0) - 0.75).abs() < 1e-12,
            "reversed"
        );
        assert_eq!(o.defaulted, vec!["DIS1", "MIN2", "MAX2", "DIS2"]);
    }
}
