//! Airframe files: the PX4 parameters a vehicle would report (`[params]`), plus optional
//! explicit servo and throttle overrides; one format for `ustar import` and `ustar shadow`
//! (`docs/airframe-format.md`).
//!
//! ```toml
//! name = "PX4 SIH airplane"          # optional
//! [params]                           # PX4 parameter names = numbers
//! CA_SV_CS_COUNT = 3
//! CA_SV_CS0_TYPE = 15
//! CA_SV_CS0_TRQ_R = 1.0
//! PWM_MAIN_FUNC1 = 201
//! [[servo]]                          # optional: the complete servo list, replacing CA_SV_CS*
//! slot = 0
//! type = "single_channel_aileron"    # role name or CA_SV_CS{n}_TYPE number
//! torque = [1.0, 0.0, 0.0]           # optional: roll, pitch, yaw (default: PX4's for the type)
//! trim = 0.0                         # optional, default 0
//! [throttle]                         # optional
//! motors = [0]                       # actuator_motors.control[] slots averaged
//! [physics]                          # optional: physics.nominal values (SI) for `ustar identify`
//! S = 0.18
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{AirframeError, Allocation, Params, ServoDef, SurfaceRole, MAX_MOTORS, MAX_SERVOS};

/// Largest airframe file read, bytes (a parameter list of every PX4 parameter is ~60 kB).
const MAX_FILE_BYTES: u64 = 4 << 20;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlServo {
    slot: usize,
    #[serde(rename = "type")]
    role: toml::Value,
    torque: Option<[f64; 3]>,
    trim: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlThrottle {
    motors: Vec<usize>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlAirframe {
    name: Option<String>,
    params: Option<toml::Table>,
    servo: Option<Vec<TomlServo>>,
    throttle: Option<TomlThrottle>,
    physics: Option<toml::Table>,
}

/// A parsed airframe file.
#[derive(Debug, Clone, PartialEq)]
pub struct AirframeFile {
    /// Where it was read from (named in errors and in the mapping's source).
    pub path: PathBuf,
    /// Its `name`, if given.
    pub name: Option<String>,
    /// `[params]`: PX4 parameter values, taking precedence over the log's or the link's.
    pub params: Params,
    /// `[[servo]]`: the complete servo list, when given (replaces `CA_SV_CS*`).
    pub servos: Option<Vec<ServoDef>>,
    /// `[throttle] motors`, when given (replaces the forward-rotor rule).
    pub throttle_motors: Option<Vec<usize>>,
    /// `[physics]`: values of the prior's `physics.nominal` keys (SI) that `ustar identify`
    /// uses where the log has no parameter for them; empty when the table is absent.
    pub physics: Params,
    /// One-line notices for the user (an old layout read, say).
    pub notices: Vec<String>,
}

impl AirframeFile {
    /// Reads and checks an airframe file; only regular files up to a few MB are read.
    pub fn read(path: &Path) -> Result<AirframeFile, AirframeError> {
        let io = |source| AirframeError::Io {
            path: path.into(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(io)?;
        let bad = |message: String| AirframeError::Format {
            path: path.into(),
            message,
        };
        if !meta.is_file() {
            return Err(bad("not a regular file".into()));
        }
        if meta.len() > MAX_FILE_BYTES {
            return Err(bad(format!(
                "{} bytes is more than an airframe file holds (at most {MAX_FILE_BYTES})",
                meta.len()
            )));
        }
        let text = std::fs::read_to_string(path).map_err(io)?;
        Self::parse(path, &text)
    }

    /// Parses airframe TOML text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<AirframeFile, AirframeError> {
        let bad = |message: String| AirframeError::Format {
            path: path.into(),
            message,
        };
        let raw: TomlAirframe =
            toml::from_str(text).map_err(|e| bad(format!("invalid airframe TOML: {e}")))?;
        let params = number_table(raw.params.as_ref(), "params", &bad)?;
        let physics = number_table(raw.physics.as_ref(), "physics", &bad)?;
        let servos = raw.servo.map(|list| servo_list(list, &bad)).transpose()?;
        let throttle_motors = match raw.throttle {
            Some(t) => {
                if t.motors.is_empty() || t.motors.iter().any(|&m| m >= MAX_MOTORS) {
                    return Err(bad(format!(
                        "throttle.motors must list slots in 0..{}",
                        MAX_MOTORS - 1
                    )));
                }
                Some(t.motors)
            }
            None => None,
        };
        let mut notices = Vec::new();
        if raw.params.is_none() {
            if servos.is_none() && throttle_motors.is_none() {
                return Err(bad(
                    "neither [params] nor [[servo]]/[throttle]: nothing to map the controls with"
                        .into(),
                ));
            }
            notices.push(format!(
                "{}: the importer-only layout ([[servo]] without [params]) is still read; \
                 add a [params] table to use the file with `ustar shadow` too (docs/airframe-format.md)",
                path.display()
            ));
        }
        Ok(AirframeFile {
            path: path.into(),
            name: raw.name,
            params,
            servos,
            throttle_motors,
            physics,
            notices,
        })
    }

    /// `base` (the log's or the link's parameters) with this file's `[params]` over it.
    pub fn merged_params(&self, base: &Params) -> Params {
        let mut p = base.clone();
        p.extend(self.params.iter().map(|(k, v)| (k.clone(), *v)));
        p
    }

    /// The layout for a vehicle whose own parameters are `base` (`base_source` says where
    /// they came from): the merged parameters, then the explicit `[[servo]]` list and
    /// `[throttle]` motors. `None` when neither gives servos (no `CA_SV_CS_COUNT`).
    pub fn allocation(
        &self,
        base: &Params,
        base_source: &str,
    ) -> Result<Option<Allocation>, AirframeError> {
        let merged = self.merged_params(base);
        let here = format!("airframe file {}", self.path.display());
        let mut a = match (&self.servos, Allocation::from_params(&merged, &here)?) {
            (Some(servos), from) => Allocation {
                servos: servos.clone(),
                throttle_motors: from.map_or_else(|| vec![0], |a| a.throttle_motors),
                source: here,
            },
            (None, Some(mut a)) => {
                if self.params.keys().all(|k| !k.starts_with("CA_")) {
                    a.source = format!("{base_source} (outputs from {here})");
                }
                a
            }
            (None, None) => return Ok(None),
        };
        if let Some(m) = &self.throttle_motors {
            a.throttle_motors = m.clone();
        }
        Ok(Some(a))
    }
}

/// A TOML table of numbers (`[params]`, `[physics]`): integers, floats and booleans as
/// numbers, each finite; `table` names it in errors.
fn number_table(
    raw: Option<&toml::Table>,
    table: &str,
    bad: &impl Fn(String) -> AirframeError,
) -> Result<Params, AirframeError> {
    let mut out = Params::new();
    for (k, v) in raw.into_iter().flatten() {
        let x = match v {
            toml::Value::Integer(i) => *i as f64,
            toml::Value::Float(f) => *f,
            toml::Value::Boolean(b) => f64::from(u8::from(*b)),
            other => {
                return Err(bad(format!(
                    "{table}.{k}: expected a number, found {}",
                    other.type_str()
                )))
            }
        };
        if !x.is_finite() {
            return Err(bad(format!("{table}.{k}: must be finite")));
        }
        out.insert(k.clone(), x);
    }
    Ok(out)
}

fn servo_list(
    list: Vec<TomlServo>,
    bad: &dyn Fn(String) -> AirframeError,
) -> Result<Vec<ServoDef>, AirframeError> {
    let mut servos: Vec<ServoDef> = Vec::new();
    for s in list {
        if s.slot >= MAX_SERVOS {
            return Err(bad(format!(
                "servo slot {} is out of range 0..{}",
                s.slot,
                MAX_SERVOS - 1
            )));
        }
        if servos.iter().any(|d| d.slot == s.slot) {
            return Err(bad(format!("servo slot {} is given twice", s.slot)));
        }
        let role = match &s.role {
            toml::Value::String(n) => SurfaceRole::from_name(n),
            toml::Value::Integer(n) => SurfaceRole::from_px4(*n),
            _ => None,
        }
        .ok_or_else(|| bad(format!("servo slot {}: unknown type {}", s.slot, s.role)))?;
        let torque = s.torque.unwrap_or(role.default_torque());
        if torque.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("servo slot {}: torque must be finite", s.slot)));
        }
        let trim = s.trim.unwrap_or(0.0);
        if !trim.is_finite() {
            return Err(bad(format!("servo slot {}: trim must be finite", s.slot)));
        }
        servos.push(ServoDef {
            slot: s.slot,
            role,
            torque,
            trim,
        });
    }
    servos.sort_by_key(|s| s.slot);
    Ok(servos)
}

/// The airframe files shipped with this source checkout (`airframes/`).
pub fn bundled_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("airframes")
}

/// An `--airframe` argument as a path: an existing file as given; a bare name (no folder,
/// no extension) as `NAME.toml` in the first of `dirs` that has it (commands pass
/// `./airframes` and [`bundled_dir`]); otherwise as given, so that reading it names it.
pub fn resolve(arg: &Path, dirs: &[PathBuf]) -> PathBuf {
    let bare = arg.components().count() == 1 && arg.extension().is_none();
    if arg.exists() || !bare {
        return arg.to_path_buf();
    }
    dirs.iter()
        .map(|d| d.join(arg).with_extension("toml"))
        .find(|p| p.is_file())
        .unwrap_or_else(|| arg.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(kv: &[(&str, f64)]) -> Params {
        kv.iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }

    #[test]
    fn file_params_override_the_vehicles() {
        let f = AirframeFile::parse(
            Path::new("a.toml"),
            "[params]\nCA_SV_CS_COUNT = 1\nCA_SV_CS0_TRQ_P = 0.5\n",
        )
        .unwrap();
        let base = p(&[("CA_SV_CS_COUNT", 3.0), ("CA_SV_CS0_TRQ_P", 1.0)]);
        let a = f.allocation(&base, "log").unwrap().unwrap();
        assert_eq!(a.servos.len(), 1);
        assert_eq!(a.servos[0].torque, [0.0, 0.5, 0.0]);
        assert!(f.notices.is_empty());
    }

    #[test]
    fn old_importer_layout_is_read_with_a_notice() {
        let f = AirframeFile::parse(
            Path::new("old.toml"),
            "[[servo]]\nslot = 1\ntype = \"elevator\"\n[throttle]\nmotors = [2]\n",
        )
        .unwrap();
        assert_eq!(f.notices.len(), 1);
        let a = f
            .allocation(&p(&[("CA_SV_CS_COUNT", 3.0)]), "log")
            .unwrap()
            .unwrap();
        assert_eq!(a.servos.len(), 1);
        assert_eq!(a.servos[0].torque, [0.0, 1.0, 0.0]);
        assert_eq!(a.throttle_motors, vec![2]);
        assert_eq!(a.source, "airframe file old.toml");
    }

    #[test]
    fn bad_files_name_the_file_and_the_field() {
        for (text, want) in [
            ("[params]\nX = \"a\"\n", "params.X: expected a number"),
            ("[[servo]]\nslot = 9\ntype = 3\n", "out of range"),
            ("[[servo]]\nslot = 0\ntype = \"wing\"\n", "unknown type"),
            ("[throttle]\nmotors = []\n", "throttle.motors"),
            ("name = \"x\"\n", "nothing to map"),
            ("[prams]\n", "invalid airframe TOML"),
        ] {
            let e = AirframeFile::parse(Path::new("bad.toml"), text)
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with("bad.toml: ") && e.contains(want),
                "{text:?}: {e}"
            );
        }
    }

    #[test]
    fn bare_names_resolve_to_the_bundled_files() {
        let r = resolve(Path::new("px4_sih_airplane"), &[bundled_dir()]);
        assert!(r.is_file(), "{}", r.display());
        assert_eq!(
            resolve(Path::new("no/such.toml"), &[bundled_dir()]),
            Path::new("no/such.toml")
        );
    }
}
