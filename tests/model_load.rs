//! Loading errors: every corrupt-checkpoint case of docs/checkpoint-format.md gets a
//! typed error that names the file and the tensor or field.

use std::path::{Path, PathBuf};

use ustar::model::fixture::{write_fixture, FixtureSpec};
use ustar::model::{Model, ModelError};

fn fixture(spec: &FixtureSpec) -> (tempfile::TempDir, PathBuf) {
    let td = tempfile::tempdir().unwrap();
    let dir = td.path().join("m");
    write_fixture(&dir, spec).unwrap();
    (td, dir)
}

fn card(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("model.json")).unwrap()).unwrap()
}

fn write_card(dir: &Path, v: &serde_json::Value) {
    std::fs::write(dir.join("model.json"), serde_json::to_string(v).unwrap()).unwrap();
}

/// Rewrites model.safetensors through `edit(name, shape, f32 values)`; None drops it.
fn edit_tensors(
    dir: &Path,
    edit: impl Fn(&str, Vec<usize>, Vec<f32>) -> Option<(Vec<usize>, Vec<f32>)>,
    extra: Option<(&str, Vec<usize>, Vec<f32>)>,
) {
    let bytes = std::fs::read(dir.join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, view) in st.tensors() {
        let vals: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some((shape, vals)) = edit(&name, view.shape().to_vec(), vals) {
            out.push((
                name,
                shape,
                vals.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ));
        }
    }
    if let Some((n, s, v)) = extra {
        out.push((
            n.to_string(),
            s,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        ));
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = out
        .iter()
        .map(|(n, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                    .unwrap(),
            )
        })
        .collect();
    let data = safetensors::tensor::serialize(views, &None).unwrap();
    std::fs::write(dir.join("model.safetensors"), data).unwrap();
}

fn err(dir: &Path) -> ModelError {
    match Model::load(dir) {
        Ok(_) => panic!("expected a loading error for {}", dir.display()),
        Err(e) => e,
    }
}

#[test]
fn fixture_loads_for_every_variant() {
    for v in ["e1", "e2", "e3", "e4", "e5"] {
        for integ in ["euler", "rk4"] {
            let (_td, dir) = fixture(&FixtureSpec {
                variant: v.into(),
                integrator: integ.into(),
                ..Default::default()
            });
            let m = Model::load(&dir).unwrap_or_else(|e| panic!("{v}/{integ}: {e}"));
            assert_eq!(m.card().variant.as_str(), v);
            assert_eq!(m.history(), 50);
            assert_eq!(m.has_physics(), v != "e2");
            assert_eq!(m.has_logvar(), v != "e1");
            assert_eq!(m.card_sha256().len(), 64);
        }
    }
}

#[test]
fn missing_tensor_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    edit_tensors(
        &dir,
        |n, s, v| {
            if n == "gate_head.2.bias" {
                None
            } else {
                Some((s, v))
            }
        },
        None,
    );
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::MissingTensor { tensor, .. } if tensor == "gate_head.2.bias"),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("model.safetensors") && msg.contains("gate_head.2.bias"),
        "{msg}"
    );
}

#[test]
fn wrong_shape_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    edit_tensors(
        &dir,
        |n, s, v| {
            if n == "encoder.weight_hh_l0" {
                Some((vec![v.len() / 8, 8], v))
            } else {
                Some((s, v))
            }
        },
        None,
    );
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Shape { tensor, expected, .. } if tensor == "encoder.weight_hh_l0" && expected == &vec![48, 16]),
        "{e}"
    );
    assert!(e.to_string().contains("model.safetensors"));
}

#[test]
fn non_finite_weight_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    edit_tensors(
        &dir,
        |n, s, mut v| {
            if n == "residual_head.0.weight" {
                v[7] = f32::NAN;
            }
            Some((s, v))
        },
        None,
    );
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::NonFinite { tensor, index: 7, .. } if tensor == "residual_head.0.weight"),
        "{e}"
    );
}

#[test]
fn infinite_weight_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    edit_tensors(
        &dir,
        |n, s, mut v| {
            if n == "tau_logit" {
                v[0] = f32::INFINITY;
            }
            Some((s, v))
        },
        None,
    );
    assert!(matches!(err(&dir), ModelError::NonFinite { tensor, .. } if tensor == "tau_logit"));
}

#[test]
fn unknown_format_version_is_reported() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["format_version"] = serde_json::json!(3);
    write_card(&dir, &c);
    let e = err(&dir);
    assert!(
        matches!(
            &e,
            ModelError::UnknownVersion {
                found: 3,
                supported: 2,
                ..
            }
        ),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("model.json") && msg.contains("format_version"),
        "{msg}"
    );
}

#[test]
fn wrong_format_name_is_reported() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["format"] = serde_json::json!("something-else");
    write_card(&dir, &c);
    assert!(matches!(err(&dir), ModelError::Card { field, .. } if field == "format"));
}

#[test]
fn truncated_safetensors_is_reported() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let p = dir.join("model.safetensors");
    let bytes = std::fs::read(&p).unwrap();
    for cut in [bytes.len() - 10, 200, 9, 3, 0] {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = err(&dir);
        assert!(matches!(&e, ModelError::Container { .. }), "cut {cut}: {e}");
        assert!(e.to_string().contains("model.safetensors"));
    }
}

#[test]
fn corrupt_safetensors_header_is_reported() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let p = dir.join("model.safetensors");
    let mut bytes = std::fs::read(&p).unwrap();
    for b in &mut bytes[8..40] {
        *b = b'#';
    }
    std::fs::write(&p, &bytes).unwrap();
    assert!(matches!(err(&dir), ModelError::Container { .. }));
}

#[test]
fn scaler_mismatch_between_card_and_tensor_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["scalers"]["x"]["scale"][4] = serde_json::json!(123.0);
    write_card(&dir, &c);
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Mismatch { field, tensor, .. } if field == "scalers.x.scale[4]" && tensor == "scaler.x_scale"),
        "{e}"
    );
}

#[test]
fn tau_mismatch_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["tau"] = serde_json::json!(0.9);
    write_card(&dir, &c);
    assert!(
        matches!(err(&dir), ModelError::Mismatch { field, tensor, .. } if field == "tau" && tensor == "tau_logit")
    );
}

#[test]
fn physics_scale_mismatch_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["physics"]["scales"][3] = serde_json::json!(2.0);
    write_card(&dir, &c);
    assert!(
        matches!(err(&dir), ModelError::Mismatch { field, .. } if field == "physics.scales[3]")
    );
}

#[test]
fn tensor_not_used_by_components_is_an_error() {
    let (_td, dir) = fixture(&FixtureSpec {
        variant: "e3".into(),
        ..Default::default()
    });
    edit_tensors(
        &dir,
        |_, s, v| Some((s, v)),
        Some(("gate_head.2.bias", vec![6], vec![0.0; 6])),
    );
    assert!(
        matches!(err(&dir), ModelError::UnexpectedTensor { tensor, .. } if tensor == "gate_head.2.bias")
    );
}

#[test]
fn variant_against_components_is_checked() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["architecture"]["components"]["gate"] = serde_json::json!(false);
    write_card(&dir, &c);
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Card { field, .. } if field == "architecture.components"),
        "{e}"
    );
}

#[test]
fn missing_nominal_parameter_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["physics"]["nominal"]
        .as_object_mut()
        .unwrap()
        .remove("Cmq");
    write_card(&dir, &c);
    assert!(matches!(err(&dir), ModelError::Card { field, .. } if field == "physics.nominal.Cmq"));
}

#[test]
fn missing_card_field_is_reported_with_file() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["architecture"].as_object_mut().unwrap().remove("history");
    write_card(&dir, &c);
    let e = err(&dir);
    let msg = e.to_string();
    assert!(
        matches!(&e, ModelError::Json { .. })
            && msg.contains("history")
            && msg.contains("model.json"),
        "{msg}"
    );
}

#[test]
fn card_that_is_not_json_is_reported() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    std::fs::write(dir.join("model.json"), "{ not json").unwrap();
    assert!(matches!(err(&dir), ModelError::Json { .. }));
}

#[test]
fn missing_files_and_folders_are_reported() {
    let td = tempfile::tempdir().unwrap();
    assert!(matches!(
        err(&td.path().join("nope")),
        ModelError::NotADir { .. }
    ));
    let (_td, dir) = fixture(&FixtureSpec::default());
    std::fs::remove_file(dir.join("model.safetensors")).unwrap();
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Io { path, .. } if path.ends_with("model.safetensors")),
        "{e}"
    );
}

#[test]
fn wrong_dtype_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let bytes = std::fs::read(dir.join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, safetensors::Dtype, Vec<u8>)> = Vec::new();
    for (n, v) in st.tensors() {
        if n == "logvar_offset" {
            owned.push((
                n,
                v.shape().to_vec(),
                safetensors::Dtype::I32,
                v.data().to_vec(),
            ));
        } else {
            owned.push((n, v.shape().to_vec(), v.dtype(), v.data().to_vec()));
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = owned
        .iter()
        .map(|(n, s, d, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    std::fs::write(
        dir.join("model.safetensors"),
        safetensors::tensor::serialize(views, &None).unwrap(),
    )
    .unwrap();
    assert!(matches!(err(&dir), ModelError::Dtype { tensor, .. } if tensor == "logvar_offset"));
}

/// A card that turns the innovation inputs on or off must come with a GRU input of the
/// matching width (44 or 38 columns); the loader names the tensor and both shapes.
#[test]
fn innovation_flag_without_matching_gru_width_is_named() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["architecture"]["innovation"] = serde_json::json!(true);
    write_card(&dir, &c);
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Shape { tensor, expected, .. } if tensor == "encoder.weight_ih_l0" && expected == &vec![48, 44]),
        "{e}"
    );
    let (_td2, dir2) = fixture(&FixtureSpec {
        innovation: true,
        ..Default::default()
    });
    let m = Model::load(&dir2).unwrap();
    assert!(m.card().architecture.innovation);
    let mut c = card(&dir2);
    c["architecture"]
        .as_object_mut()
        .unwrap()
        .remove("innovation");
    write_card(&dir2, &c);
    let e = err(&dir2);
    assert!(
        matches!(&e, ModelError::Shape { tensor, expected, .. } if tensor == "encoder.weight_ih_l0" && expected == &vec![48, 38]),
        "{e}"
    );
}

/// Innovation inputs need the GRU and the physics prior: e1 (no encoder), e2 (no prior)
/// and the FNO variants are refused by name, before any tensor is read.
#[test]
fn innovation_on_a_variant_without_gru_and_prior_is_refused() {
    for v in ["e1", "e2", "e6", "e7"] {
        let (_td, dir) = fixture(&FixtureSpec {
            variant: v.into(),
            ..Default::default()
        });
        let mut c = card(&dir);
        c["architecture"]["innovation"] = serde_json::json!(true);
        write_card(&dir, &c);
        let e = err(&dir);
        assert!(
            matches!(&e, ModelError::Card { field, .. } if field == "architecture.innovation"),
            "{v}: {e}"
        );
        assert!(e.to_string().contains("model.json"), "{v}: {e}");
    }
}

/// `architecture.innovation_hold` needs the innovation it holds: without
/// `architecture.innovation` the card is refused by name.
#[test]
fn innovation_hold_without_innovation_is_refused() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["architecture"]["innovation_hold"] = serde_json::json!(true);
    write_card(&dir, &c);
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Card { field, .. } if field == "architecture.innovation_hold"),
        "{e}"
    );
}

/// `architecture.innovation_context` needs the innovation it carries: without
/// `innovation` the card is refused, naming the field.
#[test]
fn innovation_context_without_innovation_is_refused() {
    let (_td, dir) = fixture(&FixtureSpec::default());
    let mut c = card(&dir);
    c["architecture"]["innovation_context"] = serde_json::json!(true);
    write_card(&dir, &c);
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Card { field, .. } if field == "architecture.innovation_context"),
        "{e}"
    );
}

/// A fixture with the innovation inputs and their hold.
fn held_spec() -> FixtureSpec {
    FixtureSpec {
        innovation: true,
        innovation_hold: true,
        ..Default::default()
    }
}

/// The held innovation's gain is a tensor of its own: a card with `innovation_hold` and
/// no `innovation_gain` names the missing tensor, a gain of the wrong length is named with
/// its shape, and a gain without the flag is an unexpected tensor.
#[test]
fn innovation_gain_tensor_is_checked_against_the_flag() {
    let spec = held_spec();
    let (_td, dir) = fixture(&spec);
    let m = Model::load(&dir).unwrap();
    assert!(m.card().architecture.innovation_hold);
    edit_tensors(
        &dir,
        |n, s, v| (n != "innovation_gain").then_some((s, v)),
        None,
    );
    let e = err(&dir);
    assert!(e.to_string().contains("innovation_gain"), "{e}");
    edit_tensors(
        &dir,
        |_, s, v| Some((s, v)),
        Some(("innovation_gain", vec![5], vec![1.0; 5])),
    );
    let e = err(&dir);
    assert!(
        matches!(&e, ModelError::Shape { tensor, expected, .. } if tensor == "innovation_gain" && expected == &vec![6]),
        "{e}"
    );
    let (_td2, dir2) = fixture(&FixtureSpec {
        innovation: true,
        ..Default::default()
    });
    edit_tensors(
        &dir2,
        |_, s, v| Some((s, v)),
        Some(("innovation_gain", vec![6], vec![1.0; 6])),
    );
    let e = err(&dir2);
    assert!(
        matches!(&e, ModelError::UnexpectedTensor { tensor, .. } if tensor == "innovation_gain"),
        "{e}"
    );
}

/// With Euler, the held innovation moves the one-step mean by exactly
/// `dt * gain ⊙ ((x_t - x_{t-1}) / dt - f6dof(x_{t-1}))` on the dynamic states: the same
/// checkpoint with its gain zeroed differs from it by that, and by nothing elsewhere.
#[test]
fn held_innovation_moves_the_mean_by_dt_gain_innovation() {
    let spec = held_spec();
    let (_td, dir) = fixture(&spec);
    let m1 = Model::load(&dir).unwrap();
    let mut gain = Vec::new();
    let (_td0, dir0) = fixture(&spec);
    edit_tensors(
        &dir0,
        |n, s, v| {
            if n == "innovation_gain" {
                Some((s, vec![0.0; 6]))
            } else {
                Some((s, v))
            }
        },
        None,
    );
    let bytes = std::fs::read(dir.join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    for c in st.tensor("innovation_gain").unwrap().data().chunks_exact(4) {
        gain.push(f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64);
    }
    let m0 = Model::load(&dir0).unwrap();
    let (x, u, w) = ustar::model::fixture::synthetic_flight(80, 5);
    let h = m1.history();
    let dt = m1.dt();
    for t in [h - 1, h + 7, 79 - 1] {
        let s = t + 1 - h;
        let o1 = m1.predict_one(&x[s..=t], &u[s..=t], &w[s..=t]);
        let o0 = m0.predict_one(&x[s..=t], &u[s..=t], &w[s..=t]);
        let p = m1.physics_step(&x[t - 1], &u[t - 1], &w[t - 1]).unwrap();
        for j in 0..12 {
            let want = if j < 6 {
                let f = (p[j] - x[t - 1][j]) / dt;
                dt * gain[j] * ((x[t][j] - x[t - 1][j]) / dt - f)
            } else {
                0.0
            };
            let got = o1.mean[j] - o0.mean[j];
            assert!(
                (got - want).abs() <= 1e-9 * want.abs() + 1e-12 * x[t][j].abs().max(1.0),
                "t {t} state {j}: moved {got:e}, expected {want:e}"
            );
        }
        assert!(
            (0..6).any(|j| (o1.mean[j] - o0.mean[j]).abs() > 1e-8),
            "t {t}: the hold changed nothing"
        );
    }
}
