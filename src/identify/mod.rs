//! `ustar identify`: re-identifies the compact 6DoF prior's `physics.nominal` for a target
//! vehicle from its own flights (docs/identification.md).
//!
//! Mass, inertia, geometry and (when known) thrust are fixed ([`fixed`]); the force and
//! moment coefficients are fitted per axis by ridge least squares toward the parent's
//! values on the recorded accelerations ([`data`], [`fit`]); the result is scored on
//! held-out flights and written as a complete checkpoint folder ([`write`]).

pub mod data;
pub mod fit;
pub mod fixed;
pub mod write;

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use crate::model::physics::Physics;
use crate::model::NOMINAL_KEYS;
use data::{Aero, Geometry, Sample};
use fit::{fit_axis, AxisFit, Column, FitSettings, Status};
use fixed::{Provenance, Resolved};

/// Settings of one identification. Every field documents its default ([`Default`]).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct IdentifyOptions {
    /// Width (samples, odd) of the centred moving average over the forward differences.
    /// Default 5 (0.1 s at 50 Hz).
    pub smooth: usize,
    /// Ridge weight toward the prior, per sample, on coefficients scaled to unit-RMS
    /// regressors. Default 1e-4.
    pub ridge: f64,
    /// Fewest airborne samples with the coefficient's signal excited (docs/identification.md
    /// "Excitation") for it to be fitted; also the fewest usable samples a fit flight must
    /// give. Default 250 (5 s at 50 Hz).
    pub min_excited: usize,
    /// Largest per-coefficient condition index of a fitted coefficient. Default 1000.
    pub max_condition: f64,
    /// Samples with a lower air-relative speed (m/s) are left out. Default 3.0.
    pub min_airspeed: f64,
    /// Alternations between the lift (z) and drag/thrust (x) fits. Default 3.
    pub lift_drag_passes: usize,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        IdentifyOptions {
            smooth: 5,
            ridge: 1e-4,
            min_excited: 250,
            max_condition: 1000.0,
            min_airspeed: 3.0,
            lift_drag_passes: 3,
        }
    }
}

/// Why identification failed. Each variant names the file, key or axis concerned.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// Two flights disagree on a log parameter.
    #[error("log parameter {name}: {first_value} in {} but {second_value} in {}: fit flights of one vehicle only", first.display(), second.display())]
    Conflict {
        /// Parameter.
        name: String,
        /// First file.
        first: PathBuf,
        /// Its value.
        first_value: f64,
        /// Disagreeing file.
        second: PathBuf,
        /// Its value.
        second_value: f64,
    },
    /// A `[physics]` entry of the airframe file is wrong.
    #[error("{}: [physics] {key}: {message}", path.display())]
    Airframe {
        /// The airframe file.
        path: PathBuf,
        /// Key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A fixed value is non-physical (negative mass or inertia...).
    #[error("{key} = {value}: {message} (from: {source_detail})")]
    NonPhysical {
        /// Key.
        key: String,
        /// Value.
        value: f64,
        /// Where it came from.
        source_detail: String,
        /// Why it is refused.
        message: String,
    },
    /// A fit flight gives too few usable airborne samples.
    #[error("{}: {samples} usable airborne samples, fewer than the {needed} required (--min-excited); the flight is refused", path.display())]
    TooFewSamples {
        /// The flight.
        path: PathBuf,
        /// Samples it gave.
        samples: usize,
        /// Required.
        needed: usize,
    },
    /// The parent checkpoint has no physics branch.
    #[error("{}: the checkpoint has no physics branch (components.physics false): nothing to identify", path.display())]
    NoPhysics {
        /// The checkpoint folder.
        path: PathBuf,
    },
    /// A fit failed numerically.
    #[error(transparent)]
    Fit(#[from] fit::FitError),
    /// Reading the parent checkpoint failed.
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    /// Writing the output failed.
    #[error(transparent)]
    Write(#[from] ustar_episode::atomic::AtomicWriteError),
    /// A parent file could not be read or is malformed.
    #[error("{}: {message}", path.display())]
    Parent {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// The prior to start from: the parent's `physics.nominal` and `physics.scales`.
#[derive(Debug, Clone)]
pub struct Prior {
    /// `physics.nominal`.
    pub nominal: BTreeMap<String, f64>,
    /// `exp(log_scales)`.
    pub scales: [f64; 7],
}

impl Prior {
    /// The nominal values with the scales folded in, so that the prior with scales 1 and
    /// these values computes the same accelerations: lift coefficients times λ_lift, drag
    /// times λ_drag (and `CDk` over λ_lift², as it multiplies the unscaled lift
    /// coefficient squared), side force, thrust, roll, pitch and yaw by their own λ.
    pub fn effective(&self) -> BTreeMap<String, f64> {
        let l = self.scales;
        let mut p = self.nominal.clone();
        let mul = |p: &mut BTreeMap<String, f64>, keys: &[&str], f: f64| {
            for k in keys {
                if let Some(v) = p.get_mut(*k) {
                    *v *= f;
                }
            }
        };
        mul(&mut p, &["CL0", "CLa", "CLq", "CLde"], l[0]);
        mul(&mut p, &["CD0"], l[1]);
        mul(&mut p, &["CDk"], l[1] / (l[0] * l[0]));
        mul(&mut p, &["CYb", "CYdr"], l[2]);
        mul(&mut p, &["T0", "T1"], l[3]);
        mul(&mut p, &["Clb", "Clp", "Clr", "Clda", "Cldr"], l[4]);
        mul(&mut p, &["Cm0", "Cma", "Cmq", "Cmde"], l[5]);
        mul(&mut p, &["Cnb", "Cnp", "Cnr", "Cnda", "Cndr"], l[6]);
        p
    }
}

/// R² and RMSE of one acceleration component.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AxisScore {
    /// `1 - SSE/SST`.
    pub r2: f64,
    /// Root mean square error (m/s² or rad/s²).
    pub rmse: f64,
    /// Mean error, prediction minus measurement (same unit).
    pub bias: f64,
    /// Standard deviation of the measured component (same unit).
    pub std: f64,
}

/// Names of the six acceleration components scored.
pub const ACCEL_NAMES: [&str; 6] = ["u_dot", "v_dot", "w_dot", "p_dot", "q_dot", "r_dot"];

/// Scores of the identified and the parent prior on one set of samples.
#[derive(Debug, Clone, Serialize)]
pub struct AccelScores {
    /// Samples scored.
    pub samples: usize,
    /// The identified prior (scales 1), per component in [`ACCEL_NAMES`] order.
    pub identified: BTreeMap<String, AxisScore>,
    /// The parent's prior (its own scales), same order.
    pub parent: BTreeMap<String, AxisScore>,
}

/// The outcome of one identification.
#[derive(Debug, Clone, Serialize)]
pub struct Identification {
    /// Every `physics.nominal` key, effective (to be used with scales 1).
    pub nominal: BTreeMap<String, f64>,
    /// Where each value came from.
    pub provenance: BTreeMap<String, Provenance>,
    /// The six regressions.
    pub axes: Vec<AxisFit>,
    /// Accelerations of the fit flights.
    pub fit_scores: AccelScores,
    /// Accelerations of the held-out flights, when given.
    pub holdout_scores: Option<AccelScores>,
    /// Every coefficient that kept its prior, one line each.
    pub kept: Vec<String>,
}

#[derive(Clone, Copy)]
enum Reg {
    One,
    Alpha,
    Beta,
    Ph,
    Qh,
    Rh,
    De,
    Da,
    Dr,
    Cln2,
    Thr,
    ThrVa,
}

/// Excitation thresholds (docs/identification.md, "Excitation").
const ANGLE_EXCITED: f64 = 0.5 * std::f64::consts::PI / 180.0;
const RATE_EXCITED: f64 = 0.05;
const CMD_EXCITED: f64 = 0.02;
const THR_EXCITED: f64 = 0.05;
const VA_EXCITED: f64 = 1.0;

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

struct Pre {
    s: Sample,
    a: Aero,
    /// m (v̇ + ω×v - g_b).
    f: [f64; 3],
    /// J ω̇ + ω × J ω.
    m: [f64; 3],
}

struct Medians {
    alpha: f64,
    beta: f64,
    cmd: [f64; 3],
    va: f64,
}

fn excited(r: Reg, p: &Pre, md: &Medians) -> bool {
    match r {
        Reg::One => true,
        Reg::Alpha | Reg::Cln2 => (p.a.alpha - md.alpha).abs() > ANGLE_EXCITED,
        Reg::Beta => (p.a.beta - md.beta).abs() > ANGLE_EXCITED,
        Reg::Ph => p.s.x[3].abs() > RATE_EXCITED,
        Reg::Qh => p.s.x[4].abs() > RATE_EXCITED,
        Reg::Rh => p.s.x[5].abs() > RATE_EXCITED,
        Reg::De => (p.s.u[0] - md.cmd[0]).abs() > CMD_EXCITED,
        Reg::Da => (p.s.u[1] - md.cmd[1]).abs() > CMD_EXCITED,
        Reg::Dr => (p.s.u[2] - md.cmd[2]).abs() > CMD_EXCITED,
        Reg::Thr => p.a.thr > THR_EXCITED,
        Reg::ThrVa => p.a.thr > THR_EXCITED && (p.a.va - md.va).abs() > VA_EXCITED,
    }
}

fn reg_value(r: Reg, a: &Aero, cln: f64) -> f64 {
    match r {
        Reg::One => 1.0,
        Reg::Alpha => a.alpha,
        Reg::Beta => a.beta,
        Reg::Ph => a.ph,
        Reg::Qh => a.qh,
        Reg::Rh => a.rh,
        Reg::De => a.de,
        Reg::Da => a.da,
        Reg::Dr => a.dr,
        Reg::Cln2 => cln * cln,
        Reg::Thr => a.thr,
        Reg::ThrVa => a.thr * a.va,
    }
}

/// Sign each coefficient must have (0: none): lift slope and drag positive, damping
/// derivatives negative, static thrust positive.
fn required_sign(key: &str) -> i8 {
    match key {
        "CLa" | "CD0" | "CDk" | "T0" => 1,
        "Clp" | "Cmq" | "Cnr" => -1,
        _ => 0,
    }
}

const LIFT: [(&str, Reg); 4] = [
    ("CL0", Reg::One),
    ("CLa", Reg::Alpha),
    ("CLq", Reg::Qh),
    ("CLde", Reg::De),
];
const SIDE: [(&str, Reg); 2] = [("CYb", Reg::Beta), ("CYdr", Reg::Dr)];
const ROLL: [(&str, Reg); 5] = [
    ("Clb", Reg::Beta),
    ("Clp", Reg::Ph),
    ("Clr", Reg::Rh),
    ("Clda", Reg::Da),
    ("Cldr", Reg::Dr),
];
const PITCH: [(&str, Reg); 4] = [
    ("Cm0", Reg::One),
    ("Cma", Reg::Alpha),
    ("Cmq", Reg::Qh),
    ("Cmde", Reg::De),
];
const YAW: [(&str, Reg); 5] = [
    ("Cnb", Reg::Beta),
    ("Cnp", Reg::Ph),
    ("Cnr", Reg::Rh),
    ("Cnda", Reg::Da),
    ("Cndr", Reg::Dr),
];

fn geometry(v: &BTreeMap<String, f64>) -> Geometry {
    Geometry {
        s: v["S"],
        b: v["b"],
        c: v["c"],
        rho: v["rho"],
        limits: [
            [v["de_max_pos"], v["de_max_neg"]],
            [v["da_max_pos"], v["da_max_neg"]],
            [v["dr_max_pos"], v["dr_max_neg"]],
        ],
    }
}

fn prepare(samples: &[Sample], v: &BTreeMap<String, f64>) -> Vec<Pre> {
    let g = geometry(v);
    let (m, grav) = (v["mass"], v["g"]);
    let (ixx, iyy, izz, ixz) = (v["Ixx"], v["Iyy"], v["Izz"], v["Ixz"]);
    samples
        .iter()
        .map(|s| {
            let a = Aero::at(s, &g);
            let (uu, vv, ww, p, q, r) = (s.x[0], s.x[1], s.x[2], s.x[3], s.x[4], s.x[5]);
            let (phi, th) = (s.x[6], s.x[7]);
            let wxv = [q * ww - r * vv, r * uu - p * ww, p * vv - q * uu];
            let gb = [
                -grav * th.sin(),
                grav * th.cos() * phi.sin(),
                grav * th.cos() * phi.cos(),
            ];
            let f = std::array::from_fn(|i| m * (s.a[i] + wxv[i] - gb[i]));
            let jm = |x: [f64; 3]| {
                [
                    ixx * x[0] - ixz * x[2],
                    iyy * x[1],
                    -ixz * x[0] + izz * x[2],
                ]
            };
            let jw = jm([p, q, r]);
            let wxjw = [
                q * jw[2] - r * jw[1],
                r * jw[0] - p * jw[2],
                p * jw[1] - q * jw[0],
            ];
            let jwd = jm([s.a[3], s.a[4], s.a[5]]);
            let mm = std::array::from_fn(|i| jwd[i] + wxjw[i]);
            Pre { s: *s, a, f, m: mm }
        })
        .collect()
}

fn columns(
    pre: &[Pre],
    md: &Medians,
    regs: &[(&'static str, Reg)],
    priors: &BTreeMap<String, f64>,
    scale: impl Fn(&Pre) -> f64,
    cln: &[f64],
) -> Vec<Column> {
    regs.iter()
        .map(|&(name, r)| Column {
            name,
            z: pre
                .iter()
                .zip(cln)
                .map(|(p, &c)| scale(p) * reg_value(r, &p.a, c))
                .collect(),
            prior: priors[name],
            excited: pre.iter().filter(|p| excited(r, p, md)).count(),
            sign: required_sign(name),
        })
        .collect()
}

fn values_of(fit: &AxisFit) -> BTreeMap<String, f64> {
    fit.coefficients
        .iter()
        .map(|c| (c.name.clone(), c.value))
        .collect()
}

fn cl_of(p: &Pre, v: &BTreeMap<String, f64>) -> f64 {
    v["CL0"] + v["CLa"] * p.a.alpha + v["CLq"] * p.a.qh + v["CLde"] * p.a.de
}

/// Scores `nominal` with `scales` against the measured accelerations of `samples`.
fn score(
    samples: &[Sample],
    nominal: &BTreeMap<String, f64>,
    scales: [f64; 7],
) -> BTreeMap<String, AxisScore> {
    let ph = Physics::new(nominal, scales.map(f64::ln));
    let preds: Vec<[f64; 6]> = samples.iter().map(|s| ph.f6dof(&s.x, &s.u, &s.w)).collect();
    ACCEL_NAMES
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let y: Vec<f64> = samples.iter().map(|s| s.a[i]).collect();
            let p: Vec<f64> = preds.iter().map(|p| p[i]).collect();
            let (r2, rmse) = fit::r2_rmse(&y, &p);
            let n = y.len().max(1) as f64;
            let bias = p.iter().zip(&y).map(|(a, b)| a - b).sum::<f64>() / n;
            let mean = y.iter().sum::<f64>() / n;
            let std = (y.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt();
            (
                name.to_string(),
                AxisScore {
                    r2,
                    rmse,
                    bias,
                    std,
                },
            )
        })
        .collect()
}

/// Identifies the coefficients on `fit_samples` with the fixed values of `resolved`,
/// scores the result and the parent prior on the fit and the held-out samples.
pub fn identify(
    prior: &Prior,
    resolved: &Resolved,
    fit_samples: &[Sample],
    holdout_samples: &[Sample],
    opts: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    let v = &resolved.values;
    let pri = &resolved.priors;
    let settings = FitSettings {
        ridge: opts.ridge,
        min_excited: opts.min_excited,
        max_condition: opts.max_condition,
    };
    let pre = prepare(fit_samples, v);
    let md = Medians {
        alpha: median(pre.iter().map(|p| p.a.alpha).collect()),
        beta: median(pre.iter().map(|p| p.a.beta).collect()),
        cmd: std::array::from_fn(|i| median(pre.iter().map(|p| p.s.u[i]).collect())),
        va: median(pre.iter().map(|p| p.a.va).collect()),
    };
    let m = v["mass"];
    let (ixx, iyy, izz) = (v["Ixx"], v["Iyy"], v["Izz"]);
    let (b, c) = (v["b"], v["c"]);
    let zeros = vec![0.0; pre.len()];

    // Lift (z) and drag/thrust (x), alternated.
    let mut lift_v: BTreeMap<String, f64> =
        LIFT.iter().map(|(k, _)| (k.to_string(), pri[*k])).collect();
    let mut drag_v: BTreeMap<String, f64> = ["CD0", "CDk", "T0", "T1"]
        .iter()
        .map(|k| (k.to_string(), pri[*k]))
        .collect();
    let mut lift_fit = None;
    let mut drag_fit = None;
    for _ in 0..opts.lift_drag_passes.max(1) {
        // z: -F_z/m - qS CD sinα / m = (qS cosα / m) CL.
        let cd: Vec<f64> = pre
            .iter()
            .map(|p| {
                let cl = cl_of(p, &lift_v);
                drag_v["CD0"] + drag_v["CDk"] * cl * cl
            })
            .collect();
        let y: Vec<f64> = pre
            .iter()
            .zip(&cd)
            .map(|(p, cd)| -p.f[2] / m - p.a.qs * cd * p.a.alpha.sin() / m)
            .collect();
        let cols = columns(
            &pre,
            &md,
            &LIFT,
            pri,
            |p| p.a.qs * p.a.alpha.cos() / m,
            &zeros,
        );
        let lf = fit_axis("lift (z)", &y, &cols, &settings)?;
        lift_v = values_of(&lf);
        lift_fit = Some(lf);
        // x: F_x/m - qS CL sinα / m = -(qS cosα/m) CD + T/m.
        let cln: Vec<f64> = pre.iter().map(|p| cl_of(p, &lift_v)).collect();
        let y: Vec<f64> = pre
            .iter()
            .zip(&cln)
            .map(|(p, cl)| p.f[0] / m - p.a.qs * cl * p.a.alpha.sin() / m)
            .collect();
        let mut cols = columns(
            &pre,
            &md,
            &[("CD0", Reg::One), ("CDk", Reg::Cln2)],
            pri,
            |p| -p.a.qs * p.a.alpha.cos() / m,
            &cln,
        );
        cols.extend(columns(
            &pre,
            &md,
            &[("T0", Reg::Thr), ("T1", Reg::ThrVa)],
            pri,
            |_| 1.0 / m,
            &cln,
        ));
        let df = fit_axis("drag/thrust (x)", &y, &cols, &settings)?;
        drag_v = values_of(&df);
        drag_fit = Some(df);
    }
    let y: Vec<f64> = pre.iter().map(|p| p.f[1] / m).collect();
    let side = fit_axis(
        "side (y)",
        &y,
        &columns(&pre, &md, &SIDE, pri, |p| p.a.qs / m, &zeros),
        &settings,
    )?;
    let y: Vec<f64> = pre.iter().map(|p| p.m[0] / ixx).collect();
    let roll = fit_axis(
        "roll",
        &y,
        &columns(&pre, &md, &ROLL, pri, |p| p.a.qs * b / ixx, &zeros),
        &settings,
    )?;
    let y: Vec<f64> = pre.iter().map(|p| p.m[1] / iyy).collect();
    let pitch = fit_axis(
        "pitch",
        &y,
        &columns(&pre, &md, &PITCH, pri, |p| p.a.qs * c / iyy, &zeros),
        &settings,
    )?;
    let y: Vec<f64> = pre.iter().map(|p| p.m[2] / izz).collect();
    let yaw = fit_axis(
        "yaw",
        &y,
        &columns(&pre, &md, &YAW, pri, |p| p.a.qs * b / izz, &zeros),
        &settings,
    )?;
    let axes = vec![
        lift_fit.expect("at least one pass"),
        drag_fit.expect("at least one pass"),
        side,
        roll,
        pitch,
        yaw,
    ];

    let mut nominal = v.clone();
    let mut provenance = resolved.provenance.clone();
    let mut kept = Vec::new();
    for ax in &axes {
        for co in &ax.coefficients {
            nominal.insert(co.name.clone(), co.value);
            let prev = provenance.get(&co.name).cloned();
            let p = if co.status == Status::Fitted {
                Provenance {
                    source: "identified".into(),
                    detail: format!(
                        "{} fit on {} samples ({} excited), condition index {:.3}",
                        ax.axis,
                        ax.samples,
                        co.excited_samples,
                        co.condition_index.unwrap_or(f64::NAN)
                    ),
                }
            } else {
                let line = format!(
                    "{} ({}): {}",
                    co.name,
                    ax.axis,
                    co.note.clone().unwrap_or_default()
                );
                kept.push(line.clone());
                let from = prev
                    .map(|p| format!("; prior from {}", p.detail))
                    .unwrap_or_else(|| "; prior: the parent's effective value".into());
                Provenance {
                    source: "prior_kept".into(),
                    detail: format!("{line}{from}"),
                }
            };
            provenance.insert(co.name.clone(), p);
        }
    }
    debug_assert!(NOMINAL_KEYS.iter().all(|k| nominal.contains_key(*k)));
    let parent_eff = prior.effective();
    let sc = |s: &[Sample]| AccelScores {
        samples: s.len(),
        identified: score(s, &nominal, [1.0; 7]),
        parent: score(s, &parent_eff, [1.0; 7]),
    };
    Ok(Identification {
        fit_scores: sc(fit_samples),
        holdout_scores: (!holdout_samples.is_empty()).then(|| sc(holdout_samples)),
        nominal,
        provenance,
        axes,
        kept,
    })
}
