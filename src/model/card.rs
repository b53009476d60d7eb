//! The model card `model.json` (docs/checkpoint-format.md): parsed with serde, then
//! checked field by field so that every problem names the field.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use super::ModelError;

/// The newest `format_version` this reader understands (2 added the optional `envelope`;
/// version 1 cards still load).
pub const FORMAT_VERSION: u64 = 2;
/// The oldest `format_version` this reader understands.
pub const MIN_FORMAT_VERSION: u64 = 1;
/// Largest `architecture.history` accepted. The GRU has no length limit of its own; this
/// bound (200 s at 50 Hz) keeps every buffer a window sizes small (docs/checkpoint-format.md).
pub const MAX_HISTORY: usize = 10_000;
/// Largest `architecture.hidden_size` and `architecture.head_hidden` accepted (the
/// tensors must match them; this bound keeps `3 * hidden * 38` and the per-window
/// buffers far from overflow before the tensors are read).
pub const MAX_HIDDEN: usize = 4096;
/// Names of the learnable physics scales, in `physics.log_scales` order.
pub const SCALE_NAMES: [&str; 7] = ["lift", "drag", "side", "thrust", "roll", "pitch", "yaw"];
/// Every key `physics.nominal` must hold (SI units).
pub const NOMINAL_KEYS: [&str; 40] = [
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
    "CL0",
    "CLa",
    "CLq",
    "CLde",
    "CD0",
    "CDk",
    "CYb",
    "CYdr",
    "Clb",
    "Clp",
    "Clr",
    "Clda",
    "Cldr",
    "Cm0",
    "Cma",
    "Cmq",
    "Cmde",
    "Cnb",
    "Cnp",
    "Cnr",
    "Cnda",
    "Cndr",
    "T0",
    "T1",
    "de_max_pos",
    "de_max_neg",
    "da_max_pos",
    "da_max_neg",
    "dr_max_pos",
    "dr_max_neg",
];

/// Which parts a checkpoint has (`architecture.components`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize, Default)]
pub struct Components {
    /// The compact 6DoF prior with learnable scales (`physics.log_scales`).
    #[serde(default)]
    pub physics: bool,
    /// The GRU encoder and the residual head.
    #[serde(default)]
    pub residual: bool,
    /// The trust gate head.
    #[serde(default)]
    pub gate: bool,
    /// The global physics weight `tau_logit`.
    #[serde(default)]
    pub tau: bool,
    /// The log-variance head.
    #[serde(default)]
    pub logvar: bool,
}

/// The integration scheme (`architecture.integrator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// `mu = x + dt F(x)`.
    Euler,
    /// Classical fourth-order Runge-Kutta with the learned terms frozen over the step.
    Rk4,
}

/// Model variant (paper Table 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// Physics only.
    E1,
    /// GRU data-driven.
    E2,
    /// Physics plus residual.
    E3,
    /// Gated fusion.
    E4,
    /// Gated fusion with uncertainty (full U-STAR-PIML).
    E5,
    /// Operator data model: the FNO encoder's residual alone (fused like e2).
    E6,
    /// Operator residual model: prior plus gated FNO residual (fused like e4).
    E7,
    /// Operator rollout model: e7 after rollout fine-tuning (fused like e4).
    E8,
}

impl Variant {
    /// Lower-case name as in `model.json`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Variant::E1 => "e1",
            Variant::E2 => "e2",
            Variant::E3 => "e3",
            Variant::E4 => "e4",
            Variant::E5 => "e5",
            Variant::E6 => "e6",
            Variant::E7 => "e7",
            Variant::E8 => "e8",
        }
    }

    /// The temporal encoder the variant uses.
    pub fn encoder(&self) -> EncoderKind {
        match self {
            Variant::E6 | Variant::E7 | Variant::E8 => EncoderKind::Fno,
            _ => EncoderKind::Gru,
        }
    }
}

/// The temporal encoder (`architecture.encoder`; absent means `gru`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum EncoderKind {
    /// One-layer GRU (docs/checkpoint-format.md §3).
    #[default]
    Gru,
    /// Fourier neural operator (§3b).
    Fno,
}

/// Largest `architecture.fno_layers` accepted.
pub const MAX_FNO_LAYERS: usize = 16;

/// `architecture` of the card.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
pub struct Architecture {
    /// Must be 12.
    pub state_dim: usize,
    /// Must be 4.
    pub control_dim: usize,
    /// Must be 3.
    pub wind_dim: usize,
    /// Window length H.
    pub history: usize,
    /// Sample interval, seconds.
    pub dt: f64,
    /// GRU hidden size.
    pub hidden_size: usize,
    /// Hidden width of each head.
    pub head_hidden: usize,
    /// Lower bound of the gate.
    #[serde(default)]
    pub gate_floor: f64,
    /// Clamp of the raw log-variance `[lo, hi]`.
    #[serde(default = "default_clip")]
    pub logvar_clip: [f64; 2],
    /// Integration scheme.
    pub integrator: Integrator,
    /// Initial physics weight (informational).
    #[serde(default)]
    pub tau_init: Option<f64>,
    /// Which parts exist.
    pub components: Components,
    /// The temporal encoder (default `gru`: cards before the operator variants have no key).
    #[serde(default)]
    pub encoder: EncoderKind,
    /// FNO channel width (`encoder` = `fno`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fno_width: Option<usize>,
    /// FNO kept Fourier modes (`encoder` = `fno`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fno_modes: Option<usize>,
    /// FNO spectral layers (`encoder` = `fno`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fno_layers: Option<usize>,
    /// The GRU also reads the prior's innovation (§3a; default false: cards before it
    /// have no key, and it is written only when true).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub innovation: bool,
    /// The last sample's innovation also enters the derivative, times the learned gain
    /// `innovation_gain` (§3a; needs `innovation`; default false, written only when true).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub innovation_hold: bool,
    /// A sample without an innovation of its own (a prediction) carries the warm start's
    /// mean innovation (§3a; needs `innovation`; default false, written only when true).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub innovation_context: bool,
}

fn default_clip() -> [f64; 2] {
    [-12.0, 6.0]
}

/// Mean and scale of one scaler.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
pub struct MeanScale {
    /// Per-dimension mean.
    pub mean: Vec<f64>,
    /// Per-dimension scale (standard deviation or similar), > 0.
    pub scale: Vec<f64>,
}

/// `scalers` of the card.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
pub struct Scalers {
    /// State scaler (12).
    pub x: MeanScale,
    /// Control scaler (4).
    pub u: MeanScale,
    /// Wind scaler (3).
    pub w: MeanScale,
    /// State-derivative scaler (12).
    pub xdot: MeanScale,
}

/// `physics` of the card.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
pub struct PhysicsCard {
    /// Nominal parameters by name (SI).
    pub nominal: BTreeMap<String, f64>,
    /// Must equal [`SCALE_NAMES`].
    pub scale_names: Vec<String>,
    /// `exp(log_scales)` as trained.
    pub scales: Vec<f64>,
    /// Where the nominal values came from.
    #[serde(default)]
    pub source: Option<String>,
}

/// The parsed `model.json`.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
pub struct ModelCard {
    /// Must be `ustar-checkpoint`.
    pub format: String,
    /// [`MIN_FORMAT_VERSION`] ..= [`FORMAT_VERSION`].
    pub format_version: u64,
    /// Checkpoint name (e.g. `e5-default`).
    pub name: String,
    /// Variant.
    pub variant: Variant,
    /// Architecture.
    pub architecture: Architecture,
    /// Scalers (checked against the `scaler.*` tensors).
    pub scalers: Scalers,
    /// `sigmoid(tau_logit)`, when the checkpoint has `tau`.
    #[serde(default)]
    pub tau: Option<f64>,
    /// Physics parameters, when the checkpoint has `physics`.
    #[serde(default)]
    pub physics: Option<PhysicsCard>,
    /// Training record (free form).
    #[serde(default)]
    pub training: serde_json::Value,
    /// Metrics computed at training time (free form).
    #[serde(default)]
    pub metrics: serde_json::Value,
    /// The training envelope (format version 2; absent in older cards).
    #[serde(default)]
    pub envelope: Option<super::envelope::EnvelopeCard>,
}

fn card_err(path: &Path, field: &str, message: impl Into<String>) -> ModelError {
    ModelError::Card {
        path: path.to_path_buf(),
        field: field.to_string(),
        message: message.into(),
    }
}

impl ModelCard {
    /// Parses and checks `model.json` (everything that does not need the tensors).
    pub fn parse(path: &Path, text: &str) -> Result<ModelCard, ModelError> {
        // Check the format fields first, so an unknown version is reported as such and
        // not as whatever field a future version renamed.
        let raw: serde_json::Value = serde_json::from_str(text).map_err(|e| ModelError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        match raw.get("format").and_then(|v| v.as_str()) {
            Some("ustar-checkpoint") => {}
            Some(other) => {
                return Err(card_err(
                    path,
                    "format",
                    format!("expected \"ustar-checkpoint\", found {other:?}"),
                ))
            }
            None => return Err(card_err(path, "format", "missing or not a string")),
        }
        match raw.get("format_version").and_then(|v| v.as_u64()) {
            Some(v) if (MIN_FORMAT_VERSION..=FORMAT_VERSION).contains(&v) => {}
            Some(v) => {
                return Err(ModelError::UnknownVersion {
                    path: path.to_path_buf(),
                    found: v,
                    supported: FORMAT_VERSION,
                })
            }
            None => {
                return Err(card_err(
                    path,
                    "format_version",
                    "missing or not an unsigned integer",
                ))
            }
        }
        let card: ModelCard = serde_json::from_value(raw).map_err(|e| ModelError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        card.check(path)?;
        Ok(card)
    }

    fn check(&self, path: &Path) -> Result<(), ModelError> {
        let a = &self.architecture;
        for (field, got, want) in [
            ("architecture.state_dim", a.state_dim, 12),
            ("architecture.control_dim", a.control_dim, 4),
            ("architecture.wind_dim", a.wind_dim, 3),
        ] {
            if got != want {
                return Err(card_err(
                    path,
                    field,
                    format!("must be {want}, found {got}"),
                ));
            }
        }
        if a.history < 1 {
            return Err(card_err(path, "architecture.history", "must be at least 1"));
        }
        if a.history > MAX_HISTORY {
            return Err(card_err(
                path,
                "architecture.history",
                format!("must be at most {MAX_HISTORY}, found {}", a.history),
            ));
        }
        for (field, v) in [
            ("architecture.hidden_size", a.hidden_size),
            ("architecture.head_hidden", a.head_hidden),
        ] {
            if v > MAX_HIDDEN {
                return Err(card_err(
                    path,
                    field,
                    format!("must be at most {MAX_HIDDEN}, found {v}"),
                ));
            }
        }
        if !(a.dt.is_finite() && a.dt > 0.0) {
            return Err(card_err(
                path,
                "architecture.dt",
                format!("must be finite and > 0, found {}", a.dt),
            ));
        }
        if !a.gate_floor.is_finite() || a.gate_floor < 0.0 || a.gate_floor >= 1.0 {
            return Err(card_err(
                path,
                "architecture.gate_floor",
                format!("must be in [0, 1), found {}", a.gate_floor),
            ));
        }
        if !(a.logvar_clip[0].is_finite()
            && a.logvar_clip[1].is_finite()
            && a.logvar_clip[0] <= a.logvar_clip[1])
        {
            return Err(card_err(
                path,
                "architecture.logvar_clip",
                format!(
                    "must be finite [lo, hi] with lo <= hi, found {:?}",
                    a.logvar_clip
                ),
            ));
        }
        let c = a.components;
        if c.residual && (a.hidden_size == 0 || a.head_hidden == 0) {
            return Err(card_err(
                path,
                "architecture.hidden_size",
                "hidden_size and head_hidden must be > 0",
            ));
        }
        // Variant against components (docs/checkpoint-format.md §7).
        let need = |ok: bool, what: &str| -> Result<(), ModelError> {
            if ok {
                Ok(())
            } else {
                Err(card_err(
                    path,
                    "architecture.components",
                    format!(
                        "variant {} {what} (components {:?})",
                        self.variant.as_str(),
                        c
                    ),
                ))
            }
        };
        match self.variant {
            Variant::E1 => need(
                c.physics && !c.residual && !c.gate && !c.tau,
                "needs physics and no residual, gate or tau",
            )?,
            Variant::E2 | Variant::E6 => need(
                c.residual && !c.gate && !c.tau,
                "needs residual and no gate or tau",
            )?,
            Variant::E3 => need(
                c.physics && c.residual && c.tau && !c.gate,
                "needs physics, residual and tau and no gate",
            )?,
            Variant::E4 | Variant::E5 | Variant::E7 | Variant::E8 => need(
                c.physics && c.residual && c.tau && c.gate,
                "needs physics, residual, tau and gate",
            )?,
        }
        self.check_encoder(path)?;
        need(
            !c.logvar || c.residual,
            "has a logvar head, which needs the encoder (residual)",
        )?;
        // Scalers.
        for (name, ms, n) in [
            ("scalers.x", &self.scalers.x, 12),
            ("scalers.u", &self.scalers.u, 4),
            ("scalers.w", &self.scalers.w, 3),
            ("scalers.xdot", &self.scalers.xdot, 12),
        ] {
            if ms.mean.len() != n || ms.scale.len() != n {
                return Err(card_err(
                    path,
                    name,
                    format!(
                        "mean and scale must have {n} values, found {} and {}",
                        ms.mean.len(),
                        ms.scale.len()
                    ),
                ));
            }
            if let Some(k) = ms.mean.iter().position(|v| !v.is_finite()) {
                return Err(card_err(path, &format!("{name}.mean[{k}]"), "not finite"));
            }
            if let Some(k) = ms.scale.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(card_err(
                    path,
                    &format!("{name}.scale[{k}]"),
                    format!("must be finite and > 0, found {}", ms.scale[k]),
                ));
            }
        }
        if c.tau {
            match self.tau {
                Some(t) if t.is_finite() && t > 0.0 && t < 1.0 => {}
                Some(t) => {
                    return Err(card_err(
                        path,
                        "tau",
                        format!("must be in (0, 1), found {t}"),
                    ))
                }
                None => return Err(card_err(path, "tau", "missing (components.tau is true)")),
            }
        }
        if c.physics {
            let p = self
                .physics
                .as_ref()
                .ok_or_else(|| card_err(path, "physics", "missing (components.physics is true)"))?;
            for k in NOMINAL_KEYS {
                match p.nominal.get(k) {
                    Some(v) if v.is_finite() => {}
                    Some(v) => {
                        return Err(card_err(
                            path,
                            &format!("physics.nominal.{k}"),
                            format!("not finite ({v})"),
                        ))
                    }
                    None => return Err(card_err(path, &format!("physics.nominal.{k}"), "missing")),
                }
            }
            for k in ["mass", "Ixx", "Iyy", "Izz", "S", "b", "c", "rho"] {
                if p.nominal[k] <= 0.0 {
                    return Err(card_err(
                        path,
                        &format!("physics.nominal.{k}"),
                        format!("must be > 0, found {}", p.nominal[k]),
                    ));
                }
            }
            let det = p.nominal["Ixx"] * p.nominal["Izz"] - p.nominal["Ixz"].powi(2);
            if det <= 0.0 {
                return Err(card_err(
                    path,
                    "physics.nominal.Ixz",
                    "inertia matrix is not positive definite",
                ));
            }
            if p.scale_names
                .iter()
                .map(String::as_str)
                .ne(SCALE_NAMES.iter().copied())
            {
                return Err(card_err(
                    path,
                    "physics.scale_names",
                    format!("must be {SCALE_NAMES:?}, found {:?}", p.scale_names),
                ));
            }
            if p.scales.len() != 7 {
                return Err(card_err(
                    path,
                    "physics.scales",
                    format!("must have 7 values, found {}", p.scales.len()),
                ));
            }
            if let Some(k) = p.scales.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(card_err(
                    path,
                    &format!("physics.scales[{k}]"),
                    "must be finite and > 0",
                ));
            }
        }
        if let Some(e) = &self.envelope {
            e.check(path)?;
        }
        Ok(())
    }

    /// `architecture.encoder` against the variant, and the FNO sizes (§3b) when it is `fno`.
    fn check_encoder(&self, path: &Path) -> Result<(), ModelError> {
        let a = &self.architecture;
        let want = self.variant.encoder();
        if a.encoder != want {
            return Err(card_err(
                path,
                "architecture.encoder",
                format!(
                    "variant {} uses the {want:?} encoder, found {:?}",
                    self.variant.as_str(),
                    a.encoder
                ),
            ));
        }
        if a.innovation
            && !(want == EncoderKind::Gru && a.components.physics && a.components.residual)
        {
            return Err(card_err(
                path,
                "architecture.innovation",
                format!(
                    "needs the GRU encoder and a physics prior, which variant {} has not both",
                    self.variant.as_str()
                ),
            ));
        }
        if a.innovation_hold && !a.innovation {
            return Err(card_err(
                path,
                "architecture.innovation_hold",
                "needs architecture.innovation (the innovation it holds)".to_string(),
            ));
        }
        if a.innovation_context && !a.innovation {
            return Err(card_err(
                path,
                "architecture.innovation_context",
                "needs architecture.innovation (the innovation it carries)".to_string(),
            ));
        }
        if want != EncoderKind::Fno {
            return Ok(());
        }
        let max_modes = (a.history.saturating_sub(1)) / 2;
        for (field, v, max) in [
            ("architecture.fno_width", a.fno_width, MAX_HIDDEN),
            ("architecture.fno_modes", a.fno_modes, max_modes),
            ("architecture.fno_layers", a.fno_layers, MAX_FNO_LAYERS),
        ] {
            match v {
                Some(v) if (1..=max).contains(&v) => {}
                Some(v) => {
                    return Err(card_err(
                        path,
                        field,
                        format!("must be in 1..={max}, found {v}"),
                    ))
                }
                None => {
                    return Err(card_err(
                        path,
                        field,
                        "missing (architecture.encoder is fno)",
                    ))
                }
            }
        }
        Ok(())
    }
}
