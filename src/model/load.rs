//! Reading `model.safetensors` + `model.json` and every consistency check between them.
//!
//! The tensors a card's components call for come from the one table in
//! [`super::tensors`]; this module reads a safetensors file ([`TensorFile`], also used for
//! golden files), checks it against that table and the card, and builds the [`Model`].

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};

use super::card::EncoderKind;
use super::card::ModelCard;
use super::fno::Fno;
use super::layers::{Gru, Mlp, FEAT, INNOV};
use super::physics::Physics;
use super::tensors::{FnoSizes, Layout, Tensor, SCALERS};
use super::{Encoder, Model, ModelError, Norm};

/// A safetensors file read into F64 vectors by name, with its path for error messages.
pub(crate) struct TensorFile {
    pub path: PathBuf,
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f64>)>,
}

impl TensorFile {
    /// Reads every tensor, widening F32 to F64. `allowed` lists the dtypes accepted.
    pub fn read(path: &Path, allowed: &[Dtype]) -> Result<TensorFile, ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::Io {
            path: path.into(),
            source: e,
        })?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| ModelError::Container {
            path: path.into(),
            message: format!("{e:?}"),
        })?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let dtype = view.dtype();
            if !allowed.contains(&dtype) {
                return Err(ModelError::Dtype {
                    path: path.into(),
                    tensor: name,
                    found: format!("{dtype:?}"),
                    expected: allowed
                        .iter()
                        .map(|d| format!("{d:?}"))
                        .collect::<Vec<_>>()
                        .join(" or "),
                });
            }
            let data = view.data();
            let values: Vec<f64> = match dtype {
                Dtype::F32 => data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                    .collect(),
                Dtype::F64 => data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                    .collect(),
                _ => unreachable!("dtype checked above"),
            };
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(ModelError::NonFinite {
                    path: path.into(),
                    tensor: name,
                    index,
                    value: values[index],
                });
            }
            tensors.insert(name, (view.shape().to_vec(), values));
        }
        Ok(TensorFile {
            path: path.into(),
            tensors,
        })
    }

    /// The values of `name`, checked to have `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<&[f64], ModelError> {
        let (s, v) = self
            .tensors
            .get(name)
            .ok_or_else(|| ModelError::MissingTensor {
                path: self.path.clone(),
                tensor: name.into(),
            })?;
        if s != shape {
            return Err(ModelError::Shape {
                path: self.path.clone(),
                tensor: name.into(),
                expected: shape.to_vec(),
                found: s.clone(),
            });
        }
        Ok(v)
    }

    /// The values of `name` (any shape) with its shape.
    pub fn get_any(&self, name: &str) -> Result<(&[usize], &[f64]), ModelError> {
        let (s, v) = self
            .tensors
            .get(name)
            .ok_or_else(|| ModelError::MissingTensor {
                path: self.path.clone(),
                tensor: name.into(),
            })?;
        Ok((s, v))
    }
}

fn arr<const N: usize>(v: &[f64]) -> [f64; N] {
    let mut a = [0.0; N];
    a.copy_from_slice(v);
    a
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-12)
}

impl TensorFile {
    /// The values of a tensor of the table, checked to have its shape.
    fn tensor(&self, t: &Tensor) -> Result<&[f64], ModelError> {
        self.get(&t.name, &t.shape)
    }

    /// The values of a layer's four tensors.
    fn layer(&self, t: &[Tensor; 4]) -> Result<[&[f64]; 4], ModelError> {
        Ok([
            self.tensor(&t[0])?,
            self.tensor(&t[1])?,
            self.tensor(&t[2])?,
            self.tensor(&t[3])?,
        ])
    }
}

/// A GRU from its tensors (`weight_ih_l0`, `weight_hh_l0`, `bias_ih_l0`, `bias_hh_l0`).
fn gru(tf: &TensorFile, t: &[Tensor; 4]) -> Result<Gru, ModelError> {
    let [w_ih, w_hh, b_ih, b_hh] = tf.layer(t)?;
    let (nh, inp) = (t[1].shape[1], t[0].shape[1]);
    Ok(Gru::new(nh, inp, w_ih, w_hh, b_ih, b_hh))
}

/// A head from its tensors (`0.weight` `[hid, inp]`, `0.bias`, `2.weight` `[out, hid]`,
/// `2.bias`).
fn mlp(tf: &TensorFile, t: &[Tensor; 4]) -> Result<Mlp, ModelError> {
    let [w0, b0, w2, b2] = tf.layer(t)?;
    let (hid, inp, out) = (t[0].shape[0], t[0].shape[1], t[2].shape[0]);
    Ok(Mlp::new(inp, hid, out, w0, b0, w2, b2))
}

/// Loads and checks a checkpoint folder (see [`Model::load`]).
pub(crate) fn load(dir: &Path) -> Result<Model, ModelError> {
    if !dir.is_dir() {
        return Err(ModelError::NotADir { path: dir.into() });
    }
    if super::switch::is_switch(dir) {
        return Err(ModelError::IsSwitch { path: dir.into() });
    }
    let card_path = dir.join("model.json");
    let st_path = dir.join("model.safetensors");
    let card_bytes = std::fs::read(&card_path).map_err(|e| ModelError::Io {
        path: card_path.clone(),
        source: e,
    })?;
    let card_text = std::str::from_utf8(&card_bytes).map_err(|e| ModelError::Json {
        path: card_path.clone(),
        message: format!("not UTF-8: {e}"),
    })?;
    let card = ModelCard::parse(&card_path, card_text)?;
    let card_sha256 = crate::conformal::file::sha256_bytes(&card_bytes);
    let tf = TensorFile::read(&st_path, &[Dtype::F32, Dtype::F64])?;

    let a = &card.architecture;
    let c = a.components;
    let (nh, hh) = (a.hidden_size, a.head_hidden);
    let fno_sizes = (a.encoder == EncoderKind::Fno).then(|| FnoSizes {
        width: a.fno_width.expect("checked by the card parser"),
        modes: a.fno_modes.expect("checked by the card parser"),
        layers: a.fno_layers.expect("checked by the card parser"),
    });
    let mut layout = match fno_sizes {
        Some(f) => Layout::new(&c, nh, hh).with_fno(f, nh),
        None if a.innovation => Layout::new(&c, nh, hh).with_innovation(nh),
        None => Layout::new(&c, nh, hh),
    };
    if a.innovation_hold {
        layout = layout.with_innovation_gain();
    }
    let names: BTreeSet<&str> = layout.all().map(|t| t.name.as_str()).collect();
    for name in tf.tensors.keys() {
        if !names.contains(name.as_str()) {
            return Err(ModelError::UnexpectedTensor {
                path: st_path,
                tensor: name.clone(),
                components: format!("{c:?}"),
            });
        }
    }
    for t in layout.all() {
        tf.tensor(t)?;
    }

    // Scalers: tensors are the truth; the card must agree.
    let mut norm_parts: BTreeMap<&str, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    let card_scalers = [
        &card.scalers.x,
        &card.scalers.u,
        &card.scalers.w,
        &card.scalers.xdot,
    ];
    for (((n, _), ms), [tm, ts]) in SCALERS.iter().zip(card_scalers).zip(&layout.scalers) {
        let d = ms.mean.len();
        let mean = tf.tensor(tm)?.to_vec();
        let scale = tf.tensor(ts)?.to_vec();
        for (what, card_v, tens, tname) in [
            ("mean", &ms.mean, &mean, &tm.name),
            ("scale", &ms.scale, &scale, &ts.name),
        ] {
            for k in 0..d {
                if !rel_close(card_v[k], tens[k], 1e-6) {
                    return Err(ModelError::Mismatch {
                        path: card_path.clone(),
                        field: format!("scalers.{n}.{what}[{k}]"),
                        tensor: tname.clone(),
                        message: format!("card {} vs tensor {}", card_v[k], tens[k]),
                    });
                }
            }
        }
        if let Some(k) = scale.iter().position(|s| *s <= 0.0) {
            return Err(ModelError::Card {
                path: st_path.clone(),
                field: format!("{}[{k}]", ts.name),
                message: format!("scale must be > 0, found {}", scale[k]),
            });
        }
        norm_parts.insert(n, (mean, scale));
    }
    let norm = Norm {
        x_mean: arr(&norm_parts["x"].0),
        x_scale: arr(&norm_parts["x"].1),
        u_mean: arr(&norm_parts["u"].0),
        u_scale: arr(&norm_parts["u"].1),
        w_mean: arr(&norm_parts["w"].0),
        w_scale: arr(&norm_parts["w"].1),
        xdot_mean: arr(&norm_parts["xdot"].0),
        xdot_scale: arr(&norm_parts["xdot"].1),
    };

    let encoder = match (&layout.encoder, &layout.residual_head) {
        (Some(g), Some(r)) => Some(Encoder {
            gru: gru(&tf, g)?,
            residual_head: mlp(&tf, r)?,
        }),
        _ => None,
    };
    let fno = match (&layout.fno_encoder, &layout.residual_head, fno_sizes) {
        (Some(t), Some(r), Some(f)) => Some(Fno::new(&tf, t, f, a.history, nh, mlp(&tf, r)?)?),
        _ => None,
    };
    let gate_head = layout.gate_head.as_ref().map(|t| mlp(&tf, t)).transpose()?;
    let logvar_head = match (&layout.logvar_head, &layout.logvar_offset) {
        (Some(l), Some(off)) => Some((mlp(&tf, l)?, arr(tf.tensor(off)?))),
        _ => None,
    };
    let tau = if let Some(t) = &layout.tau_logit {
        let logit = tf.tensor(t)?[0];
        let tau = 1.0 / (1.0 + (-logit).exp());
        let card_tau = card.tau.expect("checked by the card parser");
        if !rel_close(tau, card_tau, 1e-6) {
            return Err(ModelError::Mismatch {
                path: card_path.clone(),
                field: "tau".into(),
                tensor: t.name.clone(),
                message: format!("card tau {card_tau} but sigmoid({}) = {tau}", t.name),
            });
        }
        Some(tau)
    } else {
        None
    };
    let physics = if let Some(t) = &layout.physics_log_scales {
        let pc = card.physics.as_ref().expect("checked by the card parser");
        let ls: [f64; 7] = arr(tf.tensor(t)?);
        for (k, l) in ls.iter().enumerate() {
            if !rel_close(l.exp(), pc.scales[k], 1e-6) {
                return Err(ModelError::Mismatch {
                    path: card_path.clone(),
                    field: format!("physics.scales[{k}]"),
                    tensor: t.name.clone(),
                    message: format!(
                        "card {} but exp(log_scales[{k}]) = {}",
                        pc.scales[k],
                        l.exp()
                    ),
                });
            }
        }
        Some(Physics::new(&pc.nominal, ls))
    } else {
        None
    };

    let innovation_gain = layout
        .innovation_gain
        .as_ref()
        .map(|t| tf.tensor(t).map(arr))
        .transpose()?;

    Ok(Model {
        history: a.history,
        dt: a.dt,
        integrator: a.integrator,
        variant: card.variant,
        gate_floor: a.gate_floor,
        logvar_clip: a.logvar_clip,
        norm,
        encoder,
        fno,
        gate_head,
        logvar_head,
        tau,
        physics,
        precision: super::Precision::F64,
        dz_len: if a.innovation { FEAT + INNOV } else { FEAT },
        innovation_gain,
        innovation_context: a.innovation_context,
        card_sha256,
        dir: dir.to_path_buf(),
        card,
    })
}
