//! The tensors of `model.safetensors` (docs/checkpoint-format.md, "Tensors in
//! `model.safetensors`"), each declared once with its name, shape and what it holds.
//!
//! The loader checks a file against this table and builds the layers from it; the test
//! fixture writes a file from it. PyTorch's names are spelled here and nowhere else.

use super::card::Components;
use super::layers::{FEAT, GRU_IN, INNOV};

/// The scalers, in `scaler.<name>_mean` / `scaler.<name>_scale` order, with their widths.
pub(crate) const SCALERS: [(&str, usize); 4] = [("x", 12), ("u", 4), ("w", 3), ("xdot", 12)];

/// What a tensor holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    /// `scaler.<name>_mean` (`mean`) or `scaler.<name>_scale` of `SCALERS[index]`.
    Scaler { index: usize, mean: bool },
    /// A weight matrix or bias vector of the GRU or a head.
    Layer,
    /// `logvar_offset`, added to the clipped log-variance.
    LogvarOffset,
    /// `tau_logit`, the scalar whose sigmoid is the physics weight τ.
    TauLogit,
    /// `physics.log_scales`, the logs of the seven physics scales.
    PhysicsLogScales,
    /// `innovation_gain`, the per-state gain of the held innovation (§3a).
    InnovationGain,
}

/// One tensor: its name in the file, its shape, and what it holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Tensor {
    /// Name in the safetensors file.
    pub name: String,
    /// Shape (`[]` for a scalar).
    pub shape: Vec<usize>,
    /// What it holds.
    pub role: Role,
}

fn tensor(name: String, shape: Vec<usize>, role: Role) -> Tensor {
    Tensor { name, shape, role }
}

/// The four tensors of a one-layer GRU with input width `inp` and hidden size `nh`:
/// `weight_ih_l0`, `weight_hh_l0`, `bias_ih_l0`, `bias_hh_l0` (PyTorch's order).
fn gru(prefix: &str, nh: usize, inp: usize) -> [Tensor; 4] {
    let t = |n: &str, shape: Vec<usize>| tensor(format!("{prefix}.{n}"), shape, Role::Layer);
    [
        t("weight_ih_l0", vec![3 * nh, inp]),
        t("weight_hh_l0", vec![3 * nh, nh]),
        t("bias_ih_l0", vec![3 * nh]),
        t("bias_hh_l0", vec![3 * nh]),
    ]
}

/// The four tensors of `Linear(inp, hid) → tanh → Linear(hid, out)`: `0.weight`,
/// `0.bias`, `2.weight`, `2.bias` (PyTorch's `nn.Sequential` indices).
fn mlp(prefix: &str, inp: usize, hid: usize, out: usize) -> [Tensor; 4] {
    let t = |n: &str, shape: Vec<usize>| tensor(format!("{prefix}.{n}"), shape, Role::Layer);
    [
        t("0.weight", vec![hid, inp]),
        t("0.bias", vec![hid]),
        t("2.weight", vec![out, hid]),
        t("2.bias", vec![out]),
    ]
}

/// The sizes of an FNO encoder (`architecture.fno_*`, docs/checkpoint-format.md §3b).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct FnoSizes {
    /// Channel width W.
    pub width: usize,
    /// Kept Fourier modes M.
    pub modes: usize,
    /// Spectral layers L.
    pub layers: usize,
}

/// The tensors of the FNO encoder with embedding width `hidden`, in load order:
/// `lift.weight` `[W, 38]`, `lift.bias`; per layer l `spectral.l.weight_re`,
/// `spectral.l.weight_im` `[M, W, W]` (mode, in, out), `pointwise.l.weight` `[W, W]`,
/// `pointwise.l.bias`; `proj.weight` `[hidden, W]`, `proj.bias`.
pub(crate) fn fno(prefix: &str, f: FnoSizes, hidden: usize) -> Vec<Tensor> {
    let t = |n: String, shape: Vec<usize>| tensor(format!("{prefix}.{n}"), shape, Role::Layer);
    let (w, m) = (f.width, f.modes);
    let mut v = vec![
        t("lift.weight".into(), vec![w, GRU_IN]),
        t("lift.bias".into(), vec![w]),
    ];
    for l in 0..f.layers {
        v.push(t(format!("spectral.{l}.weight_re"), vec![m, w, w]));
        v.push(t(format!("spectral.{l}.weight_im"), vec![m, w, w]));
        v.push(t(format!("pointwise.{l}.weight"), vec![w, w]));
        v.push(t(format!("pointwise.{l}.bias"), vec![w]));
    }
    v.push(t("proj.weight".into(), vec![hidden, w]));
    v.push(t("proj.bias".into(), vec![hidden]));
    v
}

/// Every tensor a checkpoint's components call for, grouped by what uses it.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    /// `[mean, scale]` per scaler, in [`SCALERS`] order.
    pub scalers: [[Tensor; 2]; 4],
    /// The GRU (`components.residual` with the GRU encoder).
    pub encoder: Option<[Tensor; 4]>,
    /// The FNO encoder (`components.residual` with `architecture.encoder` = `fno`).
    pub fno_encoder: Option<Vec<Tensor>>,
    /// The residual head, embedding → 6 (`components.residual`).
    pub residual_head: Option<[Tensor; 4]>,
    /// The gate head, `[embedding, c]` → 6 (`components.gate`).
    pub gate_head: Option<[Tensor; 4]>,
    /// The log-variance head, `[embedding, c]` → 12 (`components.logvar`).
    pub logvar_head: Option<[Tensor; 4]>,
    /// `logvar_offset` (`components.logvar`).
    pub logvar_offset: Option<Tensor>,
    /// `tau_logit` (`components.tau`).
    pub tau_logit: Option<Tensor>,
    /// `physics.log_scales` (`components.physics`).
    pub physics_log_scales: Option<Tensor>,
    /// `innovation_gain` [6] (`architecture.innovation_hold`).
    pub innovation_gain: Option<Tensor>,
}

impl Layout {
    /// The tensors of components `c` with GRU hidden size `hidden` and head width `head`.
    pub fn new(c: &Components, hidden: usize, head: usize) -> Layout {
        let scaler = |index: usize, mean: bool| {
            let (n, d) = SCALERS[index];
            let which = if mean { "mean" } else { "scale" };
            tensor(
                format!("scaler.{n}_{which}"),
                vec![d],
                Role::Scaler { index, mean },
            )
        };
        Layout {
            scalers: std::array::from_fn(|i| [scaler(i, true), scaler(i, false)]),
            encoder: c.residual.then(|| gru("encoder", hidden, GRU_IN)),
            fno_encoder: None,
            residual_head: c.residual.then(|| mlp("residual_head", hidden, head, 6)),
            gate_head: c.gate.then(|| mlp("gate_head", hidden + FEAT, head, 6)),
            logvar_head: c
                .logvar
                .then(|| mlp("logvar_head", hidden + FEAT, head, 12)),
            logvar_offset: c
                .logvar
                .then(|| tensor("logvar_offset".into(), vec![12], Role::LogvarOffset)),
            tau_logit: c
                .tau
                .then(|| tensor("tau_logit".into(), vec![], Role::TauLogit)),
            physics_log_scales: c
                .physics
                .then(|| tensor("physics.log_scales".into(), vec![7], Role::PhysicsLogScales)),
            innovation_gain: None,
        }
    }

    /// The same layout with the FNO encoder of sizes `f` in place of the GRU (nothing
    /// changes without `components.residual`).
    pub fn with_fno(mut self, f: FnoSizes, hidden: usize) -> Layout {
        if self.encoder.take().is_some() {
            self.fno_encoder = Some(fno("encoder", f, hidden));
        }
        self
    }

    /// The same layout with a GRU that also reads the innovation inputs: `weight_ih_l0`
    /// is `[3 nh, 44]` (nothing changes without the GRU encoder).
    pub fn with_innovation(mut self, hidden: usize) -> Layout {
        if self.encoder.is_some() {
            self.encoder = Some(gru("encoder", hidden, GRU_IN + INNOV));
        }
        self
    }

    /// The same layout with the held innovation's gain `innovation_gain` [6]
    /// (`architecture.innovation_hold`, which the card allows only beside `innovation`).
    pub fn with_innovation_gain(mut self) -> Layout {
        self.innovation_gain = Some(tensor(
            "innovation_gain".into(),
            vec![INNOV],
            Role::InnovationGain,
        ));
        self
    }

    /// Every tensor, in a fixed order: scalers, encoder (GRU or FNO), residual head, gate
    /// head, log-variance head and offset, `tau_logit`, `physics.log_scales`,
    /// `innovation_gain`.
    pub fn all(&self) -> impl Iterator<Item = &Tensor> {
        let layers = [
            &self.encoder,
            &self.residual_head,
            &self.gate_head,
            &self.logvar_head,
        ];
        self.scalers
            .iter()
            .flatten()
            .chain(self.fno_encoder.iter().flatten())
            .chain(layers.into_iter().flatten().flatten())
            .chain(
                [
                    &self.logvar_offset,
                    &self.tau_logit,
                    &self.physics_log_scales,
                    &self.innovation_gain,
                ]
                .into_iter()
                .flatten(),
            )
    }
}
