//! Checkpoint loading (`model.safetensors` + `model.json`) and the float64 forward pass.
//!
//! The model math is fixed by `docs/checkpoint-format.md`; this module implements it
//! and nothing else. Weights are stored as F32 and widened to F64 on load; every check
//! the page lists is done on load, and every failure names the file and the tensor or
//! field ([`ModelError`]).
//!
//! Four entry points run the network:
//! - [`Model::predict_one`]: one window, batch 1, no heap allocation per call;
//! - [`Model::one_step_flight`]: every one-step window of a flight, batched, with the GRU
//!   input projection shared between overlapping windows and the recurrence done as
//!   matrix-matrix products;
//! - [`Model::rollout`]: the recursive rollout of a flight at batch 1, reusing the input
//!   projection of the states already in the buffer;
//! - [`Model::stream`]: a [`StreamPredictor`] fed one row at a time that keeps each
//!   row's input projection, so a live one-step prediction (the shadow) costs only the
//!   recurrence over the window.
//!
//! Modules: `card` parses `model.json`; `tensors` declares every tensor of
//! `model.safetensors` once; `load` reads and checks a checkpoint against both; `layers`
//! holds the GRU and the heads; `fno` the operator variants' FNO encoder and its entry
//! points; `envelope` the card's training envelope (and the one loop over a window's steps); `forward` is
//! the forward pass behind the entry points above, `stream` the streaming predictor,
//! `simd` the fast elementwise math,
//! `gru_kernel` the lockstep GRU of a flight's windows and `gru_one` the batch-1 GRU of
//! the other entry points (each at float64 or float32, [`Precision`]); `physics` is the 6DoF prior, `golden` the parity
//! check against PyTorch, `fixture` small random checkpoints for tests.

mod batched;
mod card;
pub mod ensemble;
pub mod envelope;
pub mod fixture;
mod fno;
mod forward;
pub mod golden;
mod gru_kernel;
mod gru_one;
mod gru_pair;
#[doc(hidden)]
pub mod kernel_bench;
mod layers;
mod load;
pub mod physics;
mod simd;
mod stream;
pub mod switch;
mod tensors;

use std::path::PathBuf;

pub use card::{
    Architecture, Components, EncoderKind, Integrator, MeanScale, ModelCard, PhysicsCard, Scalers,
    Variant, FORMAT_VERSION, MAX_FNO_LAYERS, MAX_HIDDEN, MAX_HISTORY, MIN_FORMAT_VERSION,
    NOMINAL_KEYS, SCALE_NAMES,
};
pub use forward::{FlightOneStep, RolloutOutput};
pub use stream::StreamPredictor;

use layers::{Gru, Mlp};
use physics::Physics;

/// Everything that can go wrong loading a checkpoint or a golden file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// `model.json` is not valid JSON or a field has the wrong type or is missing.
    #[error("{path}: invalid model card: {message}")]
    Json { path: PathBuf, message: String },
    /// A card field has an invalid value.
    #[error("{path}: field `{field}`: {message}")]
    Card {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// `format_version` is not one this reader knows.
    #[error("{path}: field `format_version`: unknown format version {found} (this ustar reads versions 1 to {supported})")]
    UnknownVersion {
        path: PathBuf,
        found: u64,
        supported: u64,
    },
    /// The safetensors container is truncated or corrupt.
    #[error("{path}: truncated or corrupt safetensors file: {message}")]
    Container { path: PathBuf, message: String },
    /// A tensor the card's components need is absent.
    #[error("{path}: missing tensor `{tensor}`")]
    MissingTensor { path: PathBuf, tensor: String },
    /// A tensor is present that the card's components do not use.
    #[error("{path}: tensor `{tensor}` is not used by the card's components ({components})")]
    UnexpectedTensor {
        path: PathBuf,
        tensor: String,
        components: String,
    },
    /// A tensor has the wrong shape.
    #[error("{path}: tensor `{tensor}` has shape {found:?}, expected {expected:?}")]
    Shape {
        path: PathBuf,
        tensor: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    /// A tensor has a dtype other than F32/F64.
    #[error("{path}: tensor `{tensor}` has dtype {found}, expected {expected}")]
    Dtype {
        path: PathBuf,
        tensor: String,
        found: String,
        expected: String,
    },
    /// A tensor holds NaN or infinity.
    #[error("{path}: tensor `{tensor}` has a non-finite value {value} at flat index {index}")]
    NonFinite {
        path: PathBuf,
        tensor: String,
        index: usize,
        value: f64,
    },
    /// The card and the tensors disagree.
    #[error("{path}: field `{field}` does not match tensor `{tensor}`: {message}")]
    Mismatch {
        path: PathBuf,
        field: String,
        tensor: String,
        message: String,
    },
    /// The checkpoint folder does not exist or is not a folder.
    #[error("{path}: not a checkpoint folder (expected model.safetensors and model.json in it)")]
    NotADir { path: PathBuf },
    /// The folder is a switch of two checkpoints ([`switch`]), not one.
    #[error("{path}: a switch (switch.json) of two checkpoints, not one; `ustar replay --model {path}` replays it, elsewhere name an expert ({path}/nominal or {path}/robust)")]
    IsSwitch { path: PathBuf },
}

/// The outputs of one step (docs/checkpoint-format.md §8-9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Next-state mean μ (φ and ψ wrapped).
    pub mean: [f64; 12],
    /// Fused derivative ẋ.
    pub xdot: [f64; 12],
    /// Log-variance s (physical units²), when the checkpoint has `logvar`.
    pub logvar: Option<[f64; 12]>,
    /// Trust gate α, when the checkpoint has `gate`.
    pub gate: Option<[f64; 6]>,
    /// The physics-only baseline step, when the checkpoint has `physics`.
    pub physics_mean: Option<[f64; 12]>,
}

/// Normalisation constants, from the `scaler.*` tensors.
#[derive(Debug, Clone)]
pub(crate) struct Norm {
    pub x_mean: [f64; 12],
    pub x_scale: [f64; 12],
    pub u_mean: [f64; 4],
    pub u_scale: [f64; 4],
    pub w_mean: [f64; 3],
    pub w_scale: [f64; 3],
    /// Checked against the card on load; the forward pass scales the residual by
    /// `xdot_scale` only (checkpoint-format.md §5).
    #[allow(dead_code)]
    pub xdot_mean: [f64; 12],
    pub xdot_scale: [f64; 12],
}

/// The encoder and residual head (`components.residual`).
#[derive(Debug, Clone)]
pub(crate) struct Encoder {
    pub gru: Gru,
    pub residual_head: Mlp,
}

/// A loaded checkpoint, ready to run.
#[derive(Debug, Clone)]
pub struct Model {
    card: ModelCard,
    card_sha256: String,
    dir: PathBuf,
    history: usize,
    dt: f64,
    integrator: Integrator,
    variant: Variant,
    gate_floor: f64,
    logvar_clip: [f64; 2],
    norm: Norm,
    encoder: Option<Encoder>,
    /// The FNO encoder and residual head (e6-e8; `encoder` is then None).
    fno: Option<fno::Fno>,
    gate_head: Option<Mlp>,
    logvar_head: Option<(Mlp, [f64; 12])>,
    tau: Option<f64>,
    physics: Option<Physics>,
    precision: Precision,
    /// Width of a sample's difference part: `dz` (19), or `[dz, i]` (25) when the GRU
    /// reads the innovation inputs (`architecture.innovation`).
    dz_len: usize,
    /// The gain of the held innovation (`architecture.innovation_hold`, §3a).
    innovation_gain: Option<[f64; 6]>,
    /// Predictions carry the warm start's mean innovation (`architecture.innovation_context`,
    /// §3a) instead of none.
    innovation_context: bool,
}

/// The float type the GRU encoder runs in (`ustar replay --precision`, `ustar shadow
/// --precision`): in [`Model::one_step_flight`], [`Model::rollout`],
/// [`Model::predict_one`] and [`Model::stream`] alike. The input projections, the heads,
/// the physics prior and the integration always run in float64.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// float64: the default and the parity reference.
    #[default]
    F64,
    /// float32 (the checkpoint's own precision): faster; within 1e-4 relative of float64
    /// (tests/model_parity.rs, tests/precision.rs).
    F32,
}

impl Precision {
    /// `"f64"` or `"f32"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }
}

impl Model {
    /// Loads `dir/model.safetensors` and `dir/model.json` and checks them against each
    /// other (docs/checkpoint-format.md, "On load").
    pub fn load(dir: &std::path::Path) -> Result<Model, ModelError> {
        load::load(dir)
    }
    /// The parsed `model.json`.
    pub fn card(&self) -> &ModelCard {
        &self.card
    }
    /// SHA-256 (hex) of the `model.json` bytes.
    pub fn card_sha256(&self) -> &str {
        &self.card_sha256
    }
    /// The folder the checkpoint was loaded from.
    pub fn dir(&self) -> &std::path::Path {
        &self.dir
    }
    /// Window length H.
    pub fn history(&self) -> usize {
        self.history
    }
    /// Sample interval, seconds.
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// True when the checkpoint has a log-variance head.
    pub fn has_logvar(&self) -> bool {
        self.logvar_head.is_some()
    }
    /// True when the checkpoint has the physics prior (and so a physics-only baseline).
    pub fn has_physics(&self) -> bool {
        self.physics.is_some()
    }
    /// True when the checkpoint has a trust gate.
    pub fn has_gate(&self) -> bool {
        self.gate_head.is_some()
    }
    /// The state scaler `scalers.x.scale` (used by the normalised horizon curve).
    pub fn x_scale(&self) -> [f64; 12] {
        self.norm.x_scale
    }
    /// The variant.
    pub fn variant(&self) -> Variant {
        self.variant
    }
    /// The encoder's float type ([`Precision`]; default float64).
    pub fn precision(&self) -> Precision {
        self.precision
    }
    /// Sets [`Model::precision`].
    pub fn set_precision(&mut self, p: Precision) {
        self.precision = p;
    }
    /// This model at precision `p`.
    pub fn with_precision(mut self, p: Precision) -> Model {
        self.precision = p;
        self
    }

    /// One window, oldest first, each slice of length [`Model::history`]; the current
    /// sample is the last one. Panics if a slice has another length (a caller bug).
    pub fn predict_one(&self, x: &[[f64; 12]], u: &[[f64; 4]], w: &[[f64; 3]]) -> StepOutput {
        let h = self.history;
        assert!(
            x.len() == h && u.len() == h && w.len() == h,
            "predict_one: window slices must have length {h} (got {}, {}, {})",
            x.len(),
            u.len(),
            w.len()
        );
        forward::predict_one(self, x, u, w)
    }
}
