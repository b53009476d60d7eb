//! `golden.safetensors`: PyTorch inputs and outputs for the parity check
//! (docs/checkpoint-format.md, "golden.safetensors"), and the comparison itself.
//!
//! The golden file is read with the checkpoint's safetensors reader, F64 tensors only.

use std::path::Path;

use safetensors::Dtype;

use super::load::TensorFile;
use super::{Model, ModelError};

/// The contents of a golden file.
#[derive(Debug, Clone)]
pub struct Golden {
    /// One-step windows `[N][H]`.
    pub x: Vec<Vec<[f64; 12]>>,
    /// Controls `[N][H]`.
    pub u: Vec<Vec<[f64; 4]>>,
    /// Wind `[N][H]`.
    pub w: Vec<Vec<[f64; 3]>>,
    /// PyTorch means `[N]`.
    pub mean: Vec<[f64; 12]>,
    /// PyTorch derivatives `[N]`.
    pub xdot: Vec<[f64; 12]>,
    /// PyTorch log-variances, when present.
    pub logvar: Option<Vec<[f64; 12]>>,
    /// PyTorch gates, when present.
    pub gate: Option<Vec<[f64; 6]>>,
    /// PyTorch physics-only steps, when present.
    pub physics_mean: Option<Vec<[f64; 12]>>,
    /// Rollout warm start `[H]`.
    pub rollout_x: Vec<[f64; 12]>,
    /// Rollout controls `[H + K]`.
    pub rollout_u: Vec<[f64; 4]>,
    /// Rollout wind `[H + K]`.
    pub rollout_w: Vec<[f64; 3]>,
    /// PyTorch rollout means `[K]`.
    pub rollout_mean: Vec<[f64; 12]>,
    /// The PyTorch float32 outputs on the same inputs (`f32.*`), when the file has them.
    pub f32: Option<GoldenF32>,
}

/// The `f32.*` tensors of a golden file: PyTorch run in float32 on the inputs rounded to
/// float32 (docs/checkpoint-format.md), the reference of [`Precision::F32`](super::Precision).
#[derive(Debug, Clone)]
pub struct GoldenF32 {
    /// Means `[N]`.
    pub mean: Vec<[f64; 12]>,
    /// Derivatives `[N]`.
    pub xdot: Vec<[f64; 12]>,
    /// Log-variances, when present.
    pub logvar: Option<Vec<[f64; 12]>>,
    /// Gates, when present.
    pub gate: Option<Vec<[f64; 6]>>,
    /// Rollout means `[K]`.
    pub rollout_mean: Vec<[f64; 12]>,
}

fn rows<const D: usize>(v: &[f64]) -> Vec<[f64; D]> {
    v.chunks_exact(D)
        .map(|c| std::array::from_fn(|j| c[j]))
        .collect()
}

/// The leading dimension of tensor `name`, checked to have shape `[_, rest..]`.
fn leading(tf: &TensorFile, name: &str, rest: &[usize]) -> Result<usize, ModelError> {
    let (s, _) = tf.get_any(name)?;
    if s.len() != rest.len() + 1 || s[1..] != *rest {
        let expected = std::iter::once(s.first().copied().unwrap_or(0))
            .chain(rest.iter().copied())
            .collect();
        return Err(ModelError::Shape {
            path: tf.path.clone(),
            tensor: name.into(),
            expected,
            found: s.to_vec(),
        });
    }
    Ok(s[0])
}

impl Golden {
    /// Reads a golden file (F64 tensors) for a model with window length `history`.
    pub fn read(path: &Path, history: usize) -> Result<Golden, ModelError> {
        let tf = TensorFile::read(path, &[Dtype::F64])?;
        // Windows `[N, H, d]` and per-window outputs `[N, d]`.
        let n = leading(&tf, "windows.x", &[history, 12])?;
        let win = |name: &str, d: usize| -> Result<Vec<f64>, ModelError> {
            Ok(tf.get(name, &[n, history, d])?.to_vec())
        };
        let split = |v: Vec<f64>, d: usize| -> Vec<Vec<f64>> {
            v.chunks_exact(history * d).map(|c| c.to_vec()).collect()
        };
        let x = split(win("windows.x", 12)?, 12)
            .iter()
            .map(|c| rows::<12>(c))
            .collect();
        let u = split(win("windows.u", 4)?, 4)
            .iter()
            .map(|c| rows::<4>(c))
            .collect();
        let w = split(win("windows.w", 3)?, 3)
            .iter()
            .map(|c| rows::<3>(c))
            .collect();
        let opt = |name: &str, d: usize| -> Result<Option<Vec<f64>>, ModelError> {
            if tf.tensors.contains_key(name) {
                Ok(Some(tf.get(name, &[n, d])?.to_vec()))
            } else {
                Ok(None)
            }
        };
        let k = leading(&tf, "rollout.mean", &[12])?;
        let f32 = if tf.tensors.contains_key("f32.windows.mean") {
            Some(GoldenF32 {
                mean: rows(tf.get("f32.windows.mean", &[n, 12])?),
                xdot: rows(tf.get("f32.windows.xdot", &[n, 12])?),
                logvar: opt("f32.windows.logvar", 12)?.map(|v| rows(&v)),
                gate: opt("f32.windows.gate", 6)?.map(|v| rows(&v)),
                rollout_mean: rows(tf.get("f32.rollout.mean", &[k, 12])?),
            })
        } else {
            None
        };
        Ok(Golden {
            f32,
            x,
            u,
            w,
            mean: rows(tf.get("windows.mean", &[n, 12])?),
            xdot: rows(tf.get("windows.xdot", &[n, 12])?),
            logvar: opt("windows.logvar", 12)?.map(|v| rows(&v)),
            gate: opt("windows.gate", 6)?.map(|v| rows(&v)),
            physics_mean: opt("windows.physics_mean", 12)?.map(|v| rows(&v)),
            rollout_x: rows(tf.get("rollout.x", &[history, 12])?),
            rollout_u: rows(tf.get("rollout.u", &[history + k, 4])?),
            rollout_w: rows(tf.get("rollout.w", &[history + k, 3])?),
            rollout_mean: rows(tf.get("rollout.mean", &[k, 12])?),
        })
    }
}

/// The worst disagreement found for one output.
#[derive(Debug, Clone, PartialEq)]
pub struct Worst {
    /// Output name (`mean`, `xdot`, `logvar`, `gate`, `physics_mean`, `rollout`).
    pub output: String,
    /// Window (or rollout step) index.
    pub index: usize,
    /// State index.
    pub component: usize,
    /// Rust value.
    pub rust: f64,
    /// PyTorch value.
    pub torch: f64,
    /// `|a - b| / max(|b|, floor)`.
    pub error: f64,
}

/// Relative error with an absolute floor: `|a - b| / max(|b|, floor)`.
pub fn rel_err(a: f64, b: f64, floor: f64) -> f64 {
    (a - b).abs() / b.abs().max(floor)
}

/// [`rel_err`] with the difference wrapped for an angle; NaN counts as infinitely wrong.
fn error(a: f64, b: f64, floor: f64, angle: bool) -> f64 {
    let e = if angle {
        ustar_episode::frames::wrap_angle(a - b).abs() / b.abs().max(floor)
    } else {
        rel_err(a, b, floor)
    };
    if e.is_nan() {
        f64::INFINITY
    } else {
        e
    }
}

/// The one-step outputs of each golden window through [`Model::one_step_flight`] at the
/// model's precision (each window as a flight of H + 1 samples, the last one a copy: it
/// is only the target).
pub fn batched_outputs(model: &Model, g: &Golden) -> Vec<super::StepOutput> {
    let one = |v: &[[f64; 12]]| -> Vec<[f64; 12]> {
        let mut v = v.to_vec();
        v.push(*v.last().expect("a window"));
        v
    };
    g.x.iter()
        .zip(&g.u)
        .zip(&g.w)
        .map(|((x, u), w)| {
            let mut u = u.clone();
            u.push(*u.last().expect("a window"));
            let mut w = w.clone();
            w.push(*w.last().expect("a window"));
            let o = model.one_step_flight(&one(x), &u, &w);
            super::StepOutput {
                mean: o.mean[0],
                xdot: o.xdot[0],
                logvar: o.logvar.map(|v| v[0]),
                gate: o.gate.map(|v| v[0]),
                physics_mean: o.physics_mean.map(|v| v[0]),
            }
        })
        .collect()
}

/// Keeps, per output name, the case with the largest error (the first of equal ones).
fn keep_worst(
    worst: &mut Vec<Worst>,
    name: &str,
    index: usize,
    component: usize,
    rust: f64,
    torch: f64,
    error: f64,
) {
    let w = Worst {
        output: name.into(),
        index,
        component,
        rust,
        torch,
        error,
    };
    match worst.iter_mut().find(|w| w.output == name) {
        Some(old) if old.error >= error => {}
        Some(old) => *old = w,
        None => worst.push(w),
    }
}

/// Rows with every value rounded to float32 (and widened back, exactly).
fn round_f32<const D: usize>(v: &[[f64; D]]) -> Vec<[f64; D]> {
    v.iter()
        .map(|r| std::array::from_fn(|j| r[j] as f32 as f64))
        .collect()
}

/// The golden inputs rounded to float32, as PyTorch read them for its `f32.*` outputs: a
/// difference of two samples over dt (the held innovation, §3a) would otherwise carry the
/// rounding of the inputs, up to `ulp(x) / dt`, into `xdot`.
fn inputs_as_f32(g: &Golden) -> Golden {
    Golden {
        x: g.x.iter().map(|v| round_f32(v)).collect(),
        u: g.u.iter().map(|v| round_f32(v)).collect(),
        w: g.w.iter().map(|v| round_f32(v)).collect(),
        rollout_x: round_f32(&g.rollout_x),
        rollout_u: round_f32(&g.rollout_u),
        rollout_w: round_f32(&g.rollout_w),
        ..g.clone()
    }
}

/// Compares [`batched_outputs`] of the model (run it at [`Precision::F32`](super::Precision))
/// on the inputs rounded to float32 with the file's PyTorch float32 outputs, and the
/// model's rollout with the float32 rollout; the worst case per output (`mean`, `xdot`,
/// `logvar`, `gate`, `rollout`). None when the file has no `f32.*` outputs.
pub fn compare_f32(model: &Model, g: &Golden, floor: f64) -> Option<Vec<Worst>> {
    let r = g.f32.as_ref()?;
    let g = &inputs_as_f32(g);
    let outs = batched_outputs(model, g);
    let mut worst: Vec<Worst> = Vec::new();
    let mut track = |name: &str, idx: usize, comp: usize, a: f64, b: f64, angle: bool| {
        keep_worst(&mut worst, name, idx, comp, a, b, error(a, b, floor, angle));
    };
    for (i, o) in outs.iter().enumerate() {
        for j in 0..12 {
            track("mean", i, j, o.mean[j], r.mean[i][j], (6..9).contains(&j));
            track("xdot", i, j, o.xdot[j], r.xdot[i][j], false);
            if let (Some(l), Some(gl)) = (o.logvar, &r.logvar) {
                track("logvar", i, j, l[j], gl[i][j], false);
            }
        }
        if let (Some(a), Some(gg)) = (o.gate, &r.gate) {
            for j in 0..6 {
                track("gate", i, j, a[j], gg[i][j], false);
            }
        }
    }
    let k = r.rollout_mean.len();
    let mut x = g.rollout_x.clone();
    x.extend(std::iter::repeat_n([0.0; 12], k));
    let ro = model.rollout(&x, &g.rollout_u, &g.rollout_w, Some(k));
    for (i, (a, b)) in ro.mean.iter().zip(&r.rollout_mean).enumerate() {
        for j in 0..12 {
            track("rollout", i, j, a[j], b[j], (6..9).contains(&j));
        }
    }
    if ro.mean.len() != k || outs.len() != r.mean.len() {
        track("length", 0, 0, f64::NAN, 0.0, false);
    }
    Some(worst)
}

/// Compares the model with the golden outputs; returns the worst case per output. Angles
/// (states 6..9 of `mean` and `rollout`) are compared as wrapped differences.
pub fn compare(model: &Model, g: &Golden, floor: f64) -> Vec<Worst> {
    let outs: Vec<_> =
        g.x.iter()
            .zip(&g.u)
            .zip(&g.w)
            .map(|((x, u), w)| model.predict_one(x, u, w))
            .collect();
    let mut worst: Vec<Worst> = Vec::new();
    let mut track = |name: &str, idx: usize, comp: usize, a: f64, b: f64, angle: bool| {
        keep_worst(&mut worst, name, idx, comp, a, b, error(a, b, floor, angle));
    };
    for (i, o) in outs.iter().enumerate() {
        for j in 0..12 {
            track("mean", i, j, o.mean[j], g.mean[i][j], (6..9).contains(&j));
            track("xdot", i, j, o.xdot[j], g.xdot[i][j], false);
        }
        if let (Some(gl), Some(l)) = (&g.logvar, o.logvar) {
            for j in 0..12 {
                track("logvar", i, j, l[j], gl[i][j], false);
            }
        }
        if let (Some(gg), Some(a)) = (&g.gate, o.gate) {
            for j in 0..6 {
                track("gate", i, j, a[j], gg[i][j], false);
            }
        }
        if let (Some(gp), Some(p)) = (&g.physics_mean, o.physics_mean) {
            for j in 0..12 {
                track("physics_mean", i, j, p[j], gp[i][j], (6..9).contains(&j));
            }
        }
    }
    // Missing/extra outputs are disagreements too.
    let missing = |name: &str, model_has: bool, golden_has: bool, worst: &mut Vec<Worst>| {
        if model_has != golden_has {
            worst.push(Worst {
                output: format!("{name} (present in only one side)"),
                index: 0,
                component: 0,
                rust: f64::NAN,
                torch: f64::NAN,
                error: f64::INFINITY,
            });
        }
    };
    missing("logvar", model.has_logvar(), g.logvar.is_some(), &mut worst);
    missing("gate", model.has_gate(), g.gate.is_some(), &mut worst);
    missing(
        "physics_mean",
        model.has_physics(),
        g.physics_mean.is_some(),
        &mut worst,
    );

    let k = g.rollout_mean.len();
    let mut x = g.rollout_x.clone();
    x.extend(std::iter::repeat_n([0.0; 12], k));
    let r = model.rollout(&x, &g.rollout_u, &g.rollout_w, Some(k));
    let mut rw: Option<Worst> = None;
    for (i, (a, b)) in r.mean.iter().zip(&g.rollout_mean).enumerate() {
        for j in 0..12 {
            let e = error(a[j], b[j], floor, (6..9).contains(&j));
            if rw.as_ref().is_none_or(|w| e > w.error) {
                rw = Some(Worst {
                    output: "rollout".into(),
                    index: i,
                    component: j,
                    rust: a[j],
                    torch: b[j],
                    error: e,
                });
            }
        }
    }
    if r.mean.len() != k {
        rw = Some(Worst {
            output: "rollout (length)".into(),
            index: r.mean.len(),
            component: 0,
            rust: f64::NAN,
            torch: f64::NAN,
            error: f64::INFINITY,
        });
    }
    worst.extend(rw);
    worst
}
