//! The values identification does not fit: mass, inertia, geometry, air density, gravity
//! and surface limits, and the priors of those it fits. Each comes from the flights' log parameters
//! (PX4 SIH: `SIH_MASS`, `SIH_IXX`...), else the airframe file's `[physics]`, else the
//! prior, and records where it came from (docs/identification.md, "Fixed values").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::IdentifyError;
use crate::model::NOMINAL_KEYS;

/// Keys taken as given (never fitted).
pub const FIXED_KEYS: [&str; 16] = [
    "mass",
    "Ixx",
    "Iyy",
    "Izz",
    "Ixz",
    "S",
    "b",
    "c",
    "rho",
    "g",
    "de_max_pos",
    "de_max_neg",
    "da_max_pos",
    "da_max_neg",
    "dr_max_pos",
    "dr_max_neg",
];

/// PX4 SIH parameters and the nominal key each gives (fixed-wing SIH only,
/// `SIH_VEHICLE_TYPE` = 1), with the sign that maps SIH's convention onto the prior's.
/// SIH's inertia matrix holds `SIH_IXZ` itself off the diagonal; the prior's holds `-Ixz`.
pub const SIH_PARAMS: [(&str, &str, f64); 5] = [
    ("SIH_MASS", "mass", 1.0),
    ("SIH_IXX", "Ixx", 1.0),
    ("SIH_IYY", "Iyy", 1.0),
    ("SIH_IZZ", "Izz", 1.0),
    ("SIH_IXZ", "Ixz", -1.0),
];

/// Where one value of `physics.nominal` came from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Provenance {
    /// `log_parameter`, `airframe`, `prior`, `identified` or `prior_kept`.
    pub source: String,
    /// Details (parameter name and flights, file, fit status).
    pub detail: String,
}

/// One flight's log parameters, when its format carries them.
#[derive(Debug, Clone)]
pub struct FlightParams {
    /// The file (named in messages).
    pub path: PathBuf,
    /// Initial parameter values; `None` for an episode CSV.
    pub params: Option<BTreeMap<String, f64>>,
}

/// The resolved fixed values.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// Values of [`FIXED_KEYS`].
    pub values: BTreeMap<String, f64>,
    /// Priors of the fitted coefficients (the parent's effective values, or the airframe's).
    pub priors: BTreeMap<String, f64>,
    /// Provenance of everything in `values` and of priors given by the logs or the airframe.
    pub provenance: BTreeMap<String, Provenance>,
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// One log parameter agreed on by every flight that has it (`None` when none has it).
fn log_param(
    flights: &[FlightParams],
    name: &str,
) -> Result<Option<(f64, Vec<String>)>, IdentifyError> {
    let mut found: Option<(f64, PathBuf)> = None;
    let mut names = Vec::new();
    for f in flights {
        let Some(v) = f.params.as_ref().and_then(|p| p.get(name)).copied() else {
            continue;
        };
        if let Some((v0, p0)) = &found {
            if (v - v0).abs() > 1e-6 * v0.abs().max(1e-12) {
                return Err(IdentifyError::Conflict {
                    name: name.into(),
                    first: p0.clone(),
                    first_value: *v0,
                    second: f.path.clone(),
                    second_value: v,
                });
            }
        } else {
            found = Some((v, f.path.clone()));
        }
        names.push(file_name(&f.path));
    }
    Ok(found.map(|(v, _)| (v, names)))
}

/// Resolves the fixed values. `prior_eff` is the parent's effective nominal (scales folded
/// in); `airframe` the `[physics]` table of `--airframe` and its path.
pub fn resolve(
    flights: &[FlightParams],
    airframe: Option<(&Path, &BTreeMap<String, f64>)>,
    prior_eff: &BTreeMap<String, f64>,
) -> Result<Resolved, IdentifyError> {
    if let Some((path, table)) = airframe {
        if let Some(k) = table.keys().find(|k| !NOMINAL_KEYS.contains(&k.as_str())) {
            return Err(IdentifyError::Airframe {
                path: path.into(),
                key: k.clone(),
                message: format!(
                    "not a physics.nominal key (expected one of {})",
                    NOMINAL_KEYS.join(", ")
                ),
            });
        }
    }
    let mut values = BTreeMap::new();
    let mut provenance = BTreeMap::new();
    let sih_fw = match log_param(flights, "SIH_VEHICLE_TYPE")? {
        Some((v, _)) => v == 1.0,
        None => false,
    };
    if sih_fw {
        for (param, key, sign) in SIH_PARAMS {
            if let Some((v, from)) = log_param(flights, param)? {
                values.insert(key.to_string(), sign * v);
                let conv = if sign < 0.0 {
                    " (negated: SIH's inertia matrix holds +SIH_IXZ off the diagonal, the prior's -Ixz)"
                } else {
                    ""
                };
                provenance.insert(
                    key.to_string(),
                    Provenance {
                        source: "log_parameter".into(),
                        detail: format!("{param} = {v} in {}{conv}", from.join(", ")),
                    },
                );
            }
        }
    }
    // Thrust is fitted; SIH_T_MAX gives its prior (SIH: thrust = SIH_T_MAX x throttle).
    let mut log_priors = BTreeMap::new();
    if sih_fw {
        if let Some((v, from)) = log_param(flights, "SIH_T_MAX")? {
            log_priors.insert("T0".to_string(), v);
            log_priors.insert("T1".to_string(), 0.0);
            provenance.insert(
                "T0".into(),
                Provenance {
                    source: "log_parameter".into(),
                    detail: format!(
                        "prior SIH_T_MAX = {v} in {} (SIH thrust = SIH_T_MAX x throttle)",
                        from.join(", ")
                    ),
                },
            );
            provenance.insert(
                "T1".into(),
                Provenance {
                    source: "log_parameter".into(),
                    detail: "prior 0: SIH_T_MAX x throttle has no airspeed term".into(),
                },
            );
        }
    }
    let mut priors = BTreeMap::new();
    for key in NOMINAL_KEYS {
        if values.contains_key(key) {
            continue;
        }
        if let Some(&v) = log_priors.get(key) {
            priors.insert(key.to_string(), v);
            continue;
        }
        let from_airframe = airframe.and_then(|(p, t)| t.get(key).map(|v| (p, *v)));
        let fixed = FIXED_KEYS.contains(&key);
        match from_airframe {
            Some((path, v)) => {
                let prov = Provenance {
                    source: "airframe".into(),
                    detail: format!("[physics] {key} in {}", file_name(path)),
                };
                if fixed {
                    values.insert(key.to_string(), v);
                } else {
                    priors.insert(key.to_string(), v);
                }
                provenance.insert(key.to_string(), prov);
            }
            None => {
                let v = prior_eff[key];
                if fixed {
                    values.insert(key.to_string(), v);
                    provenance.insert(
                        key.to_string(),
                        Provenance {
                            source: "prior".into(),
                            detail: "no log parameter or airframe [physics] value: the parent's \
                                     value is kept (the fitted coefficients absorb the scale)"
                                .into(),
                        },
                    );
                } else {
                    priors.insert(key.to_string(), v);
                }
            }
        }
    }
    check_physical(&values, &provenance)?;
    map_priors(&mut priors, &provenance, prior_eff, &values);
    Ok(Resolved {
        values,
        priors,
        provenance,
    })
}

/// Maps the parent's coefficients onto the target's mass, inertia and geometry: each
/// mapped coefficient gives the target the parent's acceleration per unit of its signal
/// (alpha, beta, p, q, r, deflection, throttle) at the same dynamic pressure
/// (docs/identification.md, "Prior"). Coefficients the airframe file gave are left as
/// given.
fn map_priors(
    priors: &mut BTreeMap<String, f64>,
    prov: &BTreeMap<String, Provenance>,
    parent: &BTreeMap<String, f64>,
    target: &BTreeMap<String, f64>,
) {
    // Column factor of a coefficient: qS * lever * rate-length / (mass or inertia).
    let factor = |v: &BTreeMap<String, f64>, key: &str| -> f64 {
        let (s, b, c) = (v["S"], v["b"], v["c"]);
        let force = s / v["mass"];
        match key {
            "CL0" | "CLa" | "CLde" | "CD0" | "CYb" | "CYdr" => force,
            "CLq" => force * c / 2.0,
            // CD = CD0 + CDk CL^2: CDk scales inversely with the lift coefficients.
            "CDk" => 1.0 / force,
            "T0" | "T1" => 1.0 / v["mass"],
            "Clb" | "Clda" | "Cldr" => s * b / v["Ixx"],
            "Clp" | "Clr" => s * b * b / 2.0 / v["Ixx"],
            "Cm0" | "Cma" | "Cmde" => s * c / v["Iyy"],
            "Cmq" => s * c * c / 2.0 / v["Iyy"],
            "Cnb" | "Cnda" | "Cndr" => s * b / v["Izz"],
            "Cnp" | "Cnr" => s * b * b / 2.0 / v["Izz"],
            _ => 1.0,
        }
    };
    for (k, val) in priors.iter_mut() {
        if prov
            .get(k)
            .is_some_and(|p| p.source == "airframe" || p.source == "log_parameter")
        {
            continue;
        }
        let (fp, ft) = (factor(parent, k), factor(target, k));
        *val *= fp / ft;
    }
}

/// Refuses a non-physical fixed value, naming it and where it came from.
fn check_physical(
    v: &BTreeMap<String, f64>,
    prov: &BTreeMap<String, Provenance>,
) -> Result<(), IdentifyError> {
    let bad = |key: &str, why: String| IdentifyError::NonPhysical {
        key: key.into(),
        value: v[key],
        source_detail: prov.get(key).map(|p| p.detail.clone()).unwrap_or_default(),
        message: why,
    };
    for key in FIXED_KEYS {
        let x = v[key];
        if !x.is_finite() {
            return Err(bad(key, "not finite".into()));
        }
        if key != "Ixz" && x <= 0.0 {
            return Err(bad(key, "must be > 0".into()));
        }
    }
    let det = v["Ixx"] * v["Izz"] - v["Ixz"] * v["Ixz"];
    if det <= 0.0 {
        return Err(bad(
            "Ixz",
            format!("Ixx Izz - Ixz^2 = {det:e} <= 0: the inertia matrix is not positive definite"),
        ));
    }
    Ok(())
}
