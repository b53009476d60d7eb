//! The servo and motor layout of a vehicle ([`Allocation`]) and the one unmixing rule that
//! turns actuator values into normalised controls ([`Unmix`]).

use crate::{AirframeError, Params, SurfaceRole, MAX_MOTORS, MAX_SERVOS};

/// One servo slot (`actuator_servos.control[slot]`, `CA_SV_CS{slot}_*`).
#[derive(Debug, Clone, PartialEq)]
pub struct ServoDef {
    /// Index into `actuator_servos.control[]`.
    pub slot: usize,
    /// Surface role.
    pub role: SurfaceRole,
    /// Roll, pitch, yaw torque effectiveness (`CA_SV_CS{slot}_TRQ_R/_P/_Y`, PX4 signs).
    pub torque: [f64; 3],
    /// Trim (`CA_SV_CS{slot}_TRIM`), subtracted from the servo value before unmixing.
    pub trim: f64,
}

/// A servo/motor layout and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Allocation {
    /// Servo slots with a role, sorted by slot.
    pub servos: Vec<ServoDef>,
    /// `actuator_motors.control[]` slots (0-based motor index) averaged into the throttle:
    /// the rotors that push forward.
    pub throttle_motors: Vec<usize>,
    /// Where the layout came from, e.g. `log parameters CA_SV_CS*, CA_ROTOR*`.
    pub source: String,
}

/// `CA_AIRFRAME` of a fixed-wing vehicle: PX4 fixes its rotors' axes forward.
const CA_AIRFRAME_FIXED_WING: f64 = 1.0;

impl Allocation {
    /// The layout from PX4's `CA_SV_CS*`, `CA_ROTOR*` and `CA_AIRFRAME` parameters; `None`
    /// when there is no `CA_SV_CS_COUNT` (PX4 before 1.13). A servo whose torques are all
    /// absent gets PX4's default for its `CA_SV_CSn_TYPE`; one absent torque of three is 0.
    pub fn from_params(p: &Params, source: &str) -> Result<Option<Allocation>, AirframeError> {
        let Some(count) = p.get("CA_SV_CS_COUNT") else {
            return Ok(None);
        };
        let count = count.max(0.0) as usize;
        if count > MAX_SERVOS {
            return Err(AirframeError::Mapping(format!(
                "CA_SV_CS_COUNT is {count}, more than {MAX_SERVOS} servo slots"
            )));
        }
        let get = |name: String| p.get(&name).copied();
        let mut servos = Vec::new();
        for n in 0..count {
            let ps = |s: &str| get(format!("CA_SV_CS{n}_{s}"));
            let ty = ps("TYPE").unwrap_or(0.0) as i64;
            let role = SurfaceRole::from_px4(ty).unwrap_or(SurfaceRole::Custom);
            let given = [ps("TRQ_R"), ps("TRQ_P"), ps("TRQ_Y")];
            let torque = if given.iter().all(|v| v.is_none()) {
                role.default_torque()
            } else {
                given.map(|v| v.unwrap_or(0.0))
            };
            servos.push(ServoDef {
                slot: n,
                role,
                torque,
                trim: ps("TRIM").unwrap_or(0.0),
            });
        }
        Ok(Some(Allocation {
            servos,
            throttle_motors: forward_rotors(p),
            source: source.to_string(),
        }))
    }

    /// Rows roll, pitch, yaw of PX4's effectiveness matrix `B` over [`MAX_SERVOS`] slots,
    /// as the parameters give them: `τ = B (servo - trim)`. A zero row means the airframe
    /// has no surface for that axis.
    pub fn torque_rows(&self) -> [[f64; MAX_SERVOS]; 3] {
        let mut w = [[0.0; MAX_SERVOS]; 3];
        for s in &self.servos {
            for (a, row) in w.iter_mut().enumerate() {
                row[s.slot] = s.torque[a];
            }
        }
        w
    }

    /// The axes (`roll`, `pitch`, `yaw`) no servo makes torque for.
    pub fn missing_axes(&self) -> Vec<&'static str> {
        let w = self.torque_rows();
        ["roll", "pitch", "yaw"]
            .into_iter()
            .zip(w.iter())
            .filter(|(_, row)| row.iter().all(|v| *v == 0.0))
            .map(|(a, _)| a)
            .collect()
    }

    /// The unmixing this layout gives.
    pub fn unmix(&self) -> Unmix {
        let w = self.torque_rows();
        let used: Vec<usize> = (0..MAX_SERVOS)
            .filter(|&s| w.iter().any(|r| r[s] != 0.0))
            .collect();
        let trims = used
            .iter()
            .map(|s| {
                self.servos
                    .iter()
                    .find(|d| d.slot == *s)
                    .map_or(0.0, |d| d.trim)
            })
            .collect();
        // ctrl = S B (servo - trim), S = diag(-1 pitch->elevator, +1 roll->aileron, -1 yaw->rudder);
        // `+ 0.0` writes -0.0 as 0.0.
        let rows = SIGN_ROWS.map(|(axis, sg)| std::array::from_fn(|s| sg * w[axis][s] + 0.0));
        Unmix {
            used,
            trims,
            rows,
            motors: self
                .throttle_motors
                .iter()
                .copied()
                .filter(|&m| m < MAX_MOTORS)
                .collect(),
        }
    }
}

/// Control k of `[elevator, aileron, rudder]` is sign × PX4 torque axis (0 roll, 1 pitch, 2 yaw).
const SIGN_ROWS: [(usize, f64); 3] = [(1, -1.0), (0, 1.0), (2, -1.0)];

/// The rotors whose thrust points forward: on a fixed-wing vehicle (`CA_AIRFRAME` 1) PX4
/// fixes every rotor's axis forward; otherwise those with `CA_ROTORn_AX` > 0.5 (a VTOL's
/// pusher). Motor 0 when none qualifies.
fn forward_rotors(p: &Params) -> Vec<usize> {
    let rotors =
        (p.get("CA_ROTOR_COUNT").copied().unwrap_or(0.0).max(0.0) as usize).min(MAX_MOTORS);
    let fixed_wing = p.get("CA_AIRFRAME").copied() == Some(CA_AIRFRAME_FIXED_WING);
    let mut m: Vec<usize> = (0..rotors)
        .filter(|i| fixed_wing || p.get(&format!("CA_ROTOR{i}_AX")).copied().unwrap_or(0.0) > 0.5)
        .collect();
    if m.is_empty() {
        m.push(0);
    }
    m
}

/// The unmixing of an [`Allocation`]: which servo slots it reads and how they and the
/// motors become `[elevator, aileron, rudder, throttle]`.
///
/// `ctrl_k = clamp(Σ_j rows[k][used[j]] (servo_j - trims[j]), -1, 1)` over the used slots,
/// `throttle = clamp(mean of the motors, 0, 1)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Unmix {
    /// Servo slots with a non-zero torque share, ascending.
    pub used: Vec<usize>,
    /// Trim of each used slot.
    pub trims: Vec<f64>,
    /// Elevator, aileron, rudder rows over all [`MAX_SERVOS`] slots, signs applied.
    pub rows: [[f64; MAX_SERVOS]; 3],
    /// Motor slots averaged into the throttle.
    pub motors: Vec<usize>,
}

impl Unmix {
    /// Elevator, aileron, rudder from the used servos' values: `servo(j)` is the value of
    /// slot `used[j]`.
    #[inline]
    pub fn surfaces(&self, servo: impl Fn(usize) -> f64) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (k, row) in self.rows.iter().enumerate() {
            let mut acc = 0.0;
            for (j, &s) in self.used.iter().enumerate() {
                acc += row[s] * (servo(j) - self.trims[j]);
            }
            out[k] = acc.clamp(-1.0, 1.0);
        }
        out
    }

    /// Throttle from the motors' values: `motor(j)` is the value of slot `motors[j]`.
    #[inline]
    pub fn throttle(&self, motor: impl Fn(usize) -> f64) -> f64 {
        let n = self.motors.len();
        if n == 0 {
            return 0.0;
        }
        ((0..n).map(motor).sum::<f64>() / n as f64).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(kv: &[(&str, f64)]) -> Params {
        kv.iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }

    #[test]
    fn halved_torques_recover_px4_torque_not_full_deflection() {
        // PX4: servo = pinv(B) tau; B row roll = [-0.25, 0.25] -> pinv column [-2, 2]:
        // tau_roll = 0.3 moves the ailerons to -0.6 / +0.6. Inverting gives back 0.3.
        let p = params(&[
            ("CA_SV_CS_COUNT", 2.0),
            ("CA_SV_CS0_TRQ_R", -0.25),
            ("CA_SV_CS1_TRQ_R", 0.25),
        ]);
        let a = Allocation::from_params(&p, "test").unwrap().unwrap();
        let u = a.unmix();
        let s = [-0.6, 0.6];
        let c = u.surfaces(|j| s[j]);
        assert!((c[1] - 0.3).abs() < 1e-12, "{c:?}");
        assert_eq!(a.missing_axes(), vec!["pitch", "yaw"]);
    }

    #[test]
    fn elevons_unmix_roll_and_pitch_with_jsbsim_signs() {
        let p = params(&[
            ("CA_SV_CS_COUNT", 2.0),
            ("CA_SV_CS0_TYPE", 5.0),
            ("CA_SV_CS1_TYPE", 6.0),
        ]);
        let u = Allocation::from_params(&p, "test")
            .unwrap()
            .unwrap()
            .unmix();
        // PX4 defaults: left elevon [-0.5, 0.5, 0], right [0.5, 0.5, 0]; nose-up pitch 0.4 and
        // roll 0.2 -> left 0.2, right 0.6 (pinv of B = [[-1, 1], [1, 1]]).
        let s = [0.2, 0.6];
        let c = u.surfaces(|j| s[j]);
        assert!(
            (c[0] + 0.4).abs() < 1e-12 && (c[1] - 0.2).abs() < 1e-12 && c[2] == 0.0,
            "{c:?}"
        );
    }

    #[test]
    fn fixed_wing_rotors_all_push_forward_vtol_lift_rotors_do_not() {
        let fw = params(&[
            ("CA_SV_CS_COUNT", 0.0),
            ("CA_AIRFRAME", 1.0),
            ("CA_ROTOR_COUNT", 2.0),
        ]);
        assert_eq!(
            Allocation::from_params(&fw, "t")
                .unwrap()
                .unwrap()
                .throttle_motors,
            vec![0, 1]
        );
        let vtol = params(&[
            ("CA_SV_CS_COUNT", 0.0),
            ("CA_AIRFRAME", 2.0),
            ("CA_ROTOR_COUNT", 5.0),
            ("CA_ROTOR4_AX", 1.0),
        ]);
        let a = Allocation::from_params(&vtol, "t").unwrap().unwrap();
        assert_eq!(a.throttle_motors, vec![4]);
        assert!((a.unmix().throttle(|_| 0.7) - 0.7).abs() < 1e-15);
    }

    #[test]
    fn too_many_servos_is_an_error_and_no_count_is_no_layout() {
        assert!(Allocation::from_params(&params(&[("CA_SV_CS_COUNT", 9.0)]), "t").is_err());
        assert!(Allocation::from_params(&params(&[]), "t")
            .unwrap()
            .is_none());
    }
}
