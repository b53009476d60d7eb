//! Which `actuator_servos` slot moves which surface, and how much roll, pitch and yaw
//! torque it makes: from the log's `CA_SV_CS*` parameters (PX4 >= 1.13 control
//! allocation), or from a TOML airframe file that overrides them.
//!
//! TOML layout (every key but `slot` and `type` optional):
//! ```toml
//! # actuator_servos.control[slot]; type is a role name or PX4's CA_SV_CS{n}_TYPE number
//! [[servo]]
//! slot = 0
//! type = "left_aileron"
//! torque = [-0.5, 0.0, 0.0]   # roll, pitch, yaw shares; default: PX4's default for the type
//! trim = 0.0                  # subtracted before unmixing; default 0
//! [[servo]]
//! slot = 1
//! type = "right_aileron"
//! [throttle]
//! motors = [0]                # actuator_motors.control[] slots averaged; default [0]
//! ```
//! Torque shares follow PX4: positive roll = right wing down, positive pitch = nose up,
//! positive yaw = nose right, for a positive servo command.

use std::path::Path;

use serde::Deserialize;

use crate::source::Log;
use crate::ImportError;

/// Role of a control surface, numbered as PX4 v1.16's `CA_SV_CS{n}_TYPE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceRole {
    /// 0: not set.
    None,
    /// 1.
    LeftAileron,
    /// 2.
    RightAileron,
    /// 3.
    Elevator,
    /// 4.
    Rudder,
    /// 5.
    LeftElevon,
    /// 6.
    RightElevon,
    /// 7.
    LeftVTail,
    /// 8.
    RightVTail,
    /// 9.
    LeftFlap,
    /// 10.
    RightFlap,
    /// 11.
    Airbrake,
    /// 12.
    Custom,
    /// 13.
    LeftATail,
    /// 14.
    RightATail,
    /// 15.
    SingleChannelAileron,
    /// 16.
    SteeringWheel,
    /// 17.
    LeftSpoiler,
    /// 18.
    RightSpoiler,
}

const ROLES: [(SurfaceRole, &str); 19] = [
    (SurfaceRole::None, "none"),
    (SurfaceRole::LeftAileron, "left_aileron"),
    (SurfaceRole::RightAileron, "right_aileron"),
    (SurfaceRole::Elevator, "elevator"),
    (SurfaceRole::Rudder, "rudder"),
    (SurfaceRole::LeftElevon, "left_elevon"),
    (SurfaceRole::RightElevon, "right_elevon"),
    (SurfaceRole::LeftVTail, "left_v_tail"),
    (SurfaceRole::RightVTail, "right_v_tail"),
    (SurfaceRole::LeftFlap, "left_flap"),
    (SurfaceRole::RightFlap, "right_flap"),
    (SurfaceRole::Airbrake, "airbrake"),
    (SurfaceRole::Custom, "custom"),
    (SurfaceRole::LeftATail, "left_a_tail"),
    (SurfaceRole::RightATail, "right_a_tail"),
    (SurfaceRole::SingleChannelAileron, "single_channel_aileron"),
    (SurfaceRole::SteeringWheel, "steering_wheel"),
    (SurfaceRole::LeftSpoiler, "left_spoiler"),
    (SurfaceRole::RightSpoiler, "right_spoiler"),
];

impl SurfaceRole {
    /// From PX4's type number.
    pub fn from_px4(n: i64) -> Option<SurfaceRole> {
        usize::try_from(n)
            .ok()
            .and_then(|i| ROLES.get(i))
            .map(|r| r.0)
    }
    /// From a role name (`left_aileron`) or a type number as text.
    pub fn from_name(s: &str) -> Option<SurfaceRole> {
        if let Ok(n) = s.parse::<i64>() {
            return Self::from_px4(n);
        }
        let s = s.to_ascii_lowercase().replace(['-', ' '], "_");
        ROLES.iter().find(|r| r.1 == s).map(|r| r.0)
    }
    /// The role's name.
    pub fn name(self) -> &'static str {
        ROLES
            .iter()
            .find(|r| r.0 == self)
            .map(|r| r.1)
            .unwrap_or("none")
    }
    /// PX4's default torque shares (roll, pitch, yaw) for the role, used only when the
    /// log or airframe file gives none. Flaps, spoilers, airbrakes and wheels make no
    /// torque.
    pub fn default_torque(self) -> [f64; 3] {
        match self {
            SurfaceRole::LeftAileron => [-0.5, 0.0, 0.0],
            SurfaceRole::RightAileron => [0.5, 0.0, 0.0],
            SurfaceRole::SingleChannelAileron => [1.0, 0.0, 0.0],
            SurfaceRole::Elevator => [0.0, 1.0, 0.0],
            SurfaceRole::Rudder => [0.0, 0.0, 1.0],
            SurfaceRole::LeftElevon => [-0.5, 0.5, 0.0],
            SurfaceRole::RightElevon => [0.5, 0.5, 0.0],
            SurfaceRole::LeftVTail => [0.0, 0.5, 0.5],
            SurfaceRole::RightVTail => [0.0, 0.5, -0.5],
            SurfaceRole::LeftATail => [0.0, 0.5, -0.5],
            SurfaceRole::RightATail => [0.0, 0.5, 0.5],
            _ => [0.0, 0.0, 0.0],
        }
    }
}

/// One servo slot.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoDef {
    /// Index into `actuator_servos.control[]`.
    pub slot: usize,
    /// Surface role.
    pub role: SurfaceRole,
    /// Roll, pitch, yaw torque shares (PX4 signs).
    pub torque: [f64; 3],
    /// Trim subtracted from the servo command before unmixing.
    pub trim: f64,
}

/// A servo/motor layout and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Airframe {
    /// Servo slots with a role.
    pub servos: Vec<ServoDef>,
    /// `actuator_motors.control[]` slots averaged into the throttle.
    pub throttle_motors: Vec<usize>,
    /// `log parameters CA_SV_CS*` or `airframe file PATH`.
    pub source: String,
}

/// Most servo slots PX4 has (`actuator_servos.control[8]`).
pub const MAX_SERVOS: usize = 8;
/// Most motor slots PX4 has (`actuator_motors.control[12]`).
pub const MAX_MOTORS: usize = 12;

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
    #[serde(default)]
    servo: Vec<TomlServo>,
    throttle: Option<TomlThrottle>,
}

impl Airframe {
    /// Reads and checks an airframe TOML file (layout in the module docs).
    pub fn from_toml_file(path: &Path) -> Result<Airframe, ImportError> {
        let text = std::fs::read_to_string(path).map_err(|e| ImportError::Io {
            path: path.into(),
            source: e,
        })?;
        Self::from_toml_str(path, &text)
    }

    /// Parses airframe TOML text; `path` names it in errors.
    pub fn from_toml_str(path: &Path, text: &str) -> Result<Airframe, ImportError> {
        let bad = |reason: String| ImportError::Mapping {
            path: path.into(),
            reason,
        };
        let raw: TomlAirframe =
            toml::from_str(text).map_err(|e| bad(format!("invalid airframe TOML: {e}")))?;
        let mut servos = Vec::new();
        for s in raw.servo {
            if s.slot >= MAX_SERVOS {
                return Err(bad(format!(
                    "servo slot {} is out of range 0..{}",
                    s.slot,
                    MAX_SERVOS - 1
                )));
            }
            if servos.iter().any(|d: &ServoDef| d.slot == s.slot) {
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
        let throttle_motors = raw.throttle.map(|t| t.motors).unwrap_or_else(|| vec![0]);
        if throttle_motors.is_empty() || throttle_motors.iter().any(|&m| m >= MAX_MOTORS) {
            return Err(bad(format!(
                "throttle.motors must list slots in 0..{}",
                MAX_MOTORS - 1
            )));
        }
        servos.sort_by_key(|s| s.slot);
        Ok(Airframe {
            servos,
            throttle_motors,
            source: format!("airframe file {}", path.display()),
        })
    }

    /// The layout from the log's own `CA_SV_CS*` and `CA_ROTOR*` parameters; `None` when
    /// the log has no `CA_SV_CS_COUNT` (PX4 before 1.13, or a CSV folder without params).
    pub fn from_params(log: &Log) -> Result<Option<Airframe>, ImportError> {
        let Some(count) = log.param("CA_SV_CS_COUNT") else {
            return Ok(None);
        };
        let count = count.max(0.0) as usize;
        if count > MAX_SERVOS {
            return Err(ImportError::Mapping {
                path: log.path.clone(),
                reason: format!("CA_SV_CS_COUNT is {count}, more than {MAX_SERVOS} servo slots"),
            });
        }
        let mut servos = Vec::new();
        for n in 0..count {
            let p = |s: &str| log.param(&format!("CA_SV_CS{n}_{s}"));
            let ty = p("TYPE").unwrap_or(0.0) as i64;
            let role = SurfaceRole::from_px4(ty).unwrap_or(SurfaceRole::Custom);
            let given = [p("TRQ_R"), p("TRQ_P"), p("TRQ_Y")];
            let torque = if given.iter().all(|v| v.is_none()) {
                role.default_torque()
            } else {
                given.map(|v| v.unwrap_or(0.0))
            };
            servos.push(ServoDef {
                slot: n,
                role,
                torque,
                trim: p("TRIM").unwrap_or(0.0),
            });
        }
        // Throttle: the rotors that push forward (CA_ROTORn_AX > 0.5); else motor 0.
        let rotors = log.param("CA_ROTOR_COUNT").unwrap_or(0.0).max(0.0) as usize;
        let mut throttle_motors: Vec<usize> = (0..rotors.min(MAX_MOTORS))
            .filter(|i| log.param(&format!("CA_ROTOR{i}_AX")).unwrap_or(0.0) > 0.5)
            .collect();
        if throttle_motors.is_empty() {
            throttle_motors.push(0);
        }
        Ok(Some(Airframe {
            servos,
            throttle_motors,
            source: "log parameters CA_SV_CS*, CA_ROTOR*".into(),
        }))
    }

    /// Rows roll, pitch, yaw of the effectiveness matrix over [`MAX_SERVOS`] slots, each
    /// row scaled to unit L1 norm so that full deflection of the surfaces serving an
    /// axis reads +-1 (with trim removed, `torque = W (servo - trim)`). A zero row means
    /// the airframe has no surface for that axis.
    pub fn torque_rows(&self) -> [[f64; MAX_SERVOS]; 3] {
        let mut w = [[0.0; MAX_SERVOS]; 3];
        for s in &self.servos {
            for (a, row) in w.iter_mut().enumerate() {
                row[s.slot] = s.torque[a];
            }
        }
        for row in w.iter_mut() {
            let l1: f64 = row.iter().map(|v| v.abs()).sum();
            if l1 > 1e-9 {
                row.iter_mut().for_each(|v| *v /= l1);
            }
        }
        w
    }
}
