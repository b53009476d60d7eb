//! Reading `model.safetensors` + `model.json` and every consistency check between them.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};
use sha2::{Digest, Sha256};

use super::card::{Components, ModelCard};
use super::forward::{Gru, Mlp};
use super::physics::Physics;
use super::{Encoder, Model, ModelError, Norm};

/// Input width of the GRU: `[z, dz]`.
pub(crate) const GRU_IN: usize = 38;
/// Width of the current-feature vector `c`.
pub(crate) const FEAT: usize = 19;

/// A safetensors file read into F64 vectors by name, with its path for error messages.
pub(crate) struct TensorFile {
    pub path: PathBuf,
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f64>)>,
}

impl TensorFile {
    /// Reads every tensor, widening F32 to F64. `allowed` lists the dtypes accepted.
    pub fn read(path: &Path, allowed: &[Dtype]) -> Result<TensorFile, ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::Io { path: path.into(), source: e })?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| ModelError::Container { path: path.into(), message: format!("{e:?}") })?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let dtype = view.dtype();
            if !allowed.contains(&dtype) {
                return Err(ModelError::Dtype {
                    path: path.into(),
                    tensor: name,
                    found: format!("{dtype:?}"),
                    expected: allowed.iter().map(|d| format!("{d:?}")).collect::<Vec<_>>().join(" or "),
                });
            }
            let data = view.data();
            let values: Vec<f64> = match dtype {
                Dtype::F32 => data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64).collect(),
                Dtype::F64 => data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                    .collect(),
                _ => unreachable!("dtype checked above"),
            };
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(ModelError::NonFinite { path: path.into(), tensor: name, index, value: values[index] });
            }
            tensors.insert(name, (view.shape().to_vec(), values));
        }
        Ok(TensorFile { path: path.into(), tensors })
    }

    /// The values of `name`, checked to have `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<&[f64], ModelError> {
        let (s, v) = self
            .tensors
            .get(name)
            .ok_or_else(|| ModelError::MissingTensor { path: self.path.clone(), tensor: name.into() })?;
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
            .ok_or_else(|| ModelError::MissingTensor { path: self.path.clone(), tensor: name.into() })?;
        Ok((s, v))
    }
}

fn arr<const N: usize>(v: &[f64]) -> [f64; N] {
    let mut a = [0.0; N];
    a.copy_from_slice(v);
    a
}

/// Every tensor name and shape the components call for.
pub(crate) fn expected_tensors(c: &Components, hidden: usize, head: usize) -> Vec<(String, Vec<usize>)> {
    let mut v: Vec<(String, Vec<usize>)> = Vec::new();
    for (n, d) in [("x", 12), ("u", 4), ("w", 3), ("xdot", 12)] {
        v.push((format!("scaler.{n}_mean"), vec![d]));
        v.push((format!("scaler.{n}_scale"), vec![d]));
    }
    if c.residual {
        v.push(("encoder.weight_ih_l0".into(), vec![3 * hidden, GRU_IN]));
        v.push(("encoder.weight_hh_l0".into(), vec![3 * hidden, hidden]));
        v.push(("encoder.bias_ih_l0".into(), vec![3 * hidden]));
        v.push(("encoder.bias_hh_l0".into(), vec![3 * hidden]));
        v.push(("residual_head.0.weight".into(), vec![head, hidden]));
        v.push(("residual_head.0.bias".into(), vec![head]));
        v.push(("residual_head.2.weight".into(), vec![6, head]));
        v.push(("residual_head.2.bias".into(), vec![6]));
    }
    if c.gate {
        v.push(("gate_head.0.weight".into(), vec![head, hidden + FEAT]));
        v.push(("gate_head.0.bias".into(), vec![head]));
        v.push(("gate_head.2.weight".into(), vec![6, head]));
        v.push(("gate_head.2.bias".into(), vec![6]));
    }
    if c.logvar {
        v.push(("logvar_head.0.weight".into(), vec![head, hidden + FEAT]));
        v.push(("logvar_head.0.bias".into(), vec![head]));
        v.push(("logvar_head.2.weight".into(), vec![12, head]));
        v.push(("logvar_head.2.bias".into(), vec![12]));
        v.push(("logvar_offset".into(), vec![12]));
    }
    if c.tau {
        v.push(("tau_logit".into(), vec![]));
    }
    if c.physics {
        v.push(("physics.log_scales".into(), vec![7]));
    }
    v
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-12)
}

fn mlp(tf: &TensorFile, prefix: &str, inp: usize, hid: usize, out: usize) -> Result<Mlp, ModelError> {
    Ok(Mlp::new(
        inp,
        hid,
        out,
        tf.get(&format!("{prefix}.0.weight"), &[hid, inp])?,
        tf.get(&format!("{prefix}.0.bias"), &[hid])?,
        tf.get(&format!("{prefix}.2.weight"), &[out, hid])?,
        tf.get(&format!("{prefix}.2.bias"), &[out])?,
    ))
}

pub(crate) fn load(dir: &Path) -> Result<Model, ModelError> {
    if !dir.is_dir() {
        return Err(ModelError::NotADir { path: dir.into() });
    }
    let card_path = dir.join("model.json");
    let st_path = dir.join("model.safetensors");
    let card_bytes = std::fs::read(&card_path).map_err(|e| ModelError::Io { path: card_path.clone(), source: e })?;
    let card_text = std::str::from_utf8(&card_bytes)
        .map_err(|e| ModelError::Json { path: card_path.clone(), message: format!("not UTF-8: {e}") })?;
    let card = ModelCard::parse(&card_path, card_text)?;
    let card_sha256 = Sha256::digest(&card_bytes).iter().map(|b| format!("{b:02x}")).collect::<String>();
    let tf = TensorFile::read(&st_path, &[Dtype::F32, Dtype::F64])?;

    let a = &card.architecture;
    let c = a.components;
    let (nh, hh) = (a.hidden_size, a.head_hidden);
    let expected = expected_tensors(&c, nh, hh);
    let names: BTreeSet<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
    for name in tf.tensors.keys() {
        if !names.contains(name.as_str()) {
            return Err(ModelError::UnexpectedTensor { path: st_path, tensor: name.clone(), components: format!("{c:?}") });
        }
    }
    for (name, shape) in &expected {
        tf.get(name, shape)?;
    }

    // Scalers: tensors are the truth; the card must agree.
    let mut norm_parts: BTreeMap<&str, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for (n, ms) in [("x", &card.scalers.x), ("u", &card.scalers.u), ("w", &card.scalers.w), ("xdot", &card.scalers.xdot)] {
        let d = ms.mean.len();
        let mean = tf.get(&format!("scaler.{n}_mean"), &[d])?.to_vec();
        let scale = tf.get(&format!("scaler.{n}_scale"), &[d])?.to_vec();
        for (what, card_v, tens, tname) in
            [("mean", &ms.mean, &mean, format!("scaler.{n}_mean")), ("scale", &ms.scale, &scale, format!("scaler.{n}_scale"))]
        {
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
                field: format!("scaler.{n}_scale[{k}]"),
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

    let encoder = if c.residual {
        Some(Encoder {
            gru: Gru::new(
                nh,
                GRU_IN,
                tf.get("encoder.weight_ih_l0", &[3 * nh, GRU_IN])?,
                tf.get("encoder.weight_hh_l0", &[3 * nh, nh])?,
                tf.get("encoder.bias_ih_l0", &[3 * nh])?,
                tf.get("encoder.bias_hh_l0", &[3 * nh])?,
            ),
            residual_head: mlp(&tf, "residual_head", nh, hh, 6)?,
        })
    } else {
        None
    };
    let gate_head = if c.gate { Some(mlp(&tf, "gate_head", nh + FEAT, hh, 6)?) } else { None };
    let logvar_head = if c.logvar {
        Some((mlp(&tf, "logvar_head", nh + FEAT, hh, 12)?, arr(tf.get("logvar_offset", &[12])?)))
    } else {
        None
    };
    let tau = if c.tau {
        let logit = tf.get("tau_logit", &[])?[0];
        let tau = 1.0 / (1.0 + (-logit).exp());
        let card_tau = card.tau.expect("checked by the card parser");
        if !rel_close(tau, card_tau, 1e-6) {
            return Err(ModelError::Mismatch {
                path: card_path.clone(),
                field: "tau".into(),
                tensor: "tau_logit".into(),
                message: format!("card tau {card_tau} but sigmoid(tau_logit) = {tau}"),
            });
        }
        Some(tau)
    } else {
        None
    };
    let physics = if c.physics {
        let pc = card.physics.as_ref().expect("checked by the card parser");
        let ls: [f64; 7] = arr(tf.get("physics.log_scales", &[7])?);
        for k in 0..7 {
            if !rel_close(ls[k].exp(), pc.scales[k], 1e-6) {
                return Err(ModelError::Mismatch {
                    path: card_path.clone(),
                    field: format!("physics.scales[{k}]"),
                    tensor: "physics.log_scales".into(),
                    message: format!("card {} but exp(log_scales[{k}]) = {}", pc.scales[k], ls[k].exp()),
                });
            }
        }
        Some(Physics::new(&pc.nominal, ls))
    } else {
        None
    };

    Ok(Model {
        history: a.history,
        dt: a.dt,
        integrator: a.integrator,
        variant: card.variant,
        gate_floor: a.gate_floor,
        logvar_clip: a.logvar_clip,
        norm,
        encoder,
        gate_head,
        logvar_head,
        tau,
        physics,
        card_sha256,
        dir: dir.to_path_buf(),
        card,
    })
}
