//! The FNO encoder of the operator variants e6-e8 (docs/checkpoint-format.md §3b) on
//! fixture checkpoints: every entry point gives what `predict_one` gives, and a card or
//! tensor that does not fit is refused naming the field or the tensor. Parity with
//! PyTorch is tests/model_parity.rs (CI-profile e6/e7/e8 checkpoints, scripts/test.sh).

use std::path::Path;

use ustar::model::fixture::{synthetic_flight, write_fixture, FixtureSpec, FIXTURE_FNO};
use ustar::model::{EncoderKind, Model, Variant};

fn fixture(dir: &Path, variant: &str) -> Model {
    let spec = FixtureSpec {
        variant: variant.into(),
        seed: 7,
        ..Default::default()
    };
    write_fixture(dir, &spec).unwrap();
    Model::load(dir).unwrap()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-3)
}

#[test]
fn operator_variants_load_with_their_components() {
    for (v, variant, gate, physics) in [
        ("e6", Variant::E6, false, false),
        ("e7", Variant::E7, true, true),
        ("e8", Variant::E8, true, true),
    ] {
        let td = tempfile::tempdir().unwrap();
        let m = fixture(td.path(), v);
        assert_eq!(m.variant(), variant);
        assert_eq!(m.card().architecture.encoder, EncoderKind::Fno);
        assert_eq!(m.card().architecture.fno_modes, Some(FIXTURE_FNO.1));
        assert_eq!(
            (m.has_gate(), m.has_physics(), m.has_logvar()),
            (gate, physics, false)
        );
    }
}

#[test]
fn flight_rollout_and_window_paths_agree() {
    let (x, u, w) = synthetic_flight(160, 5);
    for v in ["e6", "e7", "e8"] {
        let td = tempfile::tempdir().unwrap();
        let m = fixture(td.path(), v);
        let h = m.history();
        let flight = m.one_step_flight(&x, &u, &w);
        assert_eq!(flight.mean.len(), x.len() - h);
        for i in (0..flight.mean.len()).step_by(7) {
            let one = m.predict_one(&x[i..i + h], &u[i..i + h], &w[i..i + h]);
            for j in 0..12 {
                assert!(
                    rel(flight.mean[i][j], one.mean[j]) < 1e-14,
                    "{v} window {i}"
                );
                assert!(
                    rel(flight.xdot[i][j], one.xdot[j]) < 1e-14,
                    "{v} window {i}"
                );
            }
            assert!(one.mean.iter().all(|a| a.is_finite()));
        }
        // the rollout feeds its means back: step k is predict_one on the buffer
        let r = m.rollout(&x, &u, &w, Some(20));
        let mut buf = x[..h].to_vec();
        for k in 0..20 {
            let one = m.predict_one(&buf[k..k + h], &u[k..k + h], &w[k..k + h]);
            for j in 0..12 {
                assert!(
                    rel(r.mean[k][j], one.mean[j]) < 1e-13,
                    "{v} rollout step {k}"
                );
            }
            buf.push(one.mean);
        }
        assert_eq!(r.physics_mean.is_some(), m.has_physics());
    }
}

/// An edit of a parsed `model.json`.
type CardEdit = Box<dyn Fn(&mut serde_json::Value)>;

fn edit_card(dir: &Path, f: impl Fn(&mut serde_json::Value)) {
    let p = dir.join("model.json");
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut card);
    std::fs::write(&p, serde_json::to_string(&card).unwrap()).unwrap();
}

#[test]
fn cards_and_tensors_that_do_not_fit_are_refused_by_name() {
    let td = tempfile::tempdir().unwrap();
    fixture(td.path(), "e7");
    let cases: Vec<(CardEdit, &str)> = vec![
        (
            Box::new(|c| {
                c["architecture"]
                    .as_object_mut()
                    .unwrap()
                    .remove("fno_modes");
            }),
            "architecture.fno_modes",
        ),
        (
            Box::new(|c| c["architecture"]["fno_modes"] = serde_json::json!(25)),
            "architecture.fno_modes",
        ),
        (
            Box::new(|c| {
                c["architecture"].as_object_mut().unwrap().remove("encoder");
            }),
            "architecture.encoder",
        ),
        (
            // the tensors are width 8: a card saying 12 names the first tensor that differs
            Box::new(|c| c["architecture"]["fno_width"] = serde_json::json!(12)),
            "encoder.lift.weight",
        ),
        (
            Box::new(|c| c["architecture"]["fno_layers"] = serde_json::json!(3)),
            "encoder.spectral.2.weight_re",
        ),
    ];
    for (edit, want) in cases {
        let d = tempfile::tempdir().unwrap();
        for f in ["model.json", "model.safetensors"] {
            std::fs::copy(td.path().join(f), d.path().join(f)).unwrap();
        }
        edit_card(d.path(), edit);
        let err = Model::load(d.path()).unwrap_err().to_string();
        assert!(err.contains(want), "expected `{want}` in: {err}");
    }
    // a GRU variant's card over FNO tensors: the first FNO tensor is unexpected
    let d = tempfile::tempdir().unwrap();
    for f in ["model.json", "model.safetensors"] {
        std::fs::copy(td.path().join(f), d.path().join(f)).unwrap();
    }
    edit_card(d.path(), |c| {
        c["variant"] = serde_json::json!("e4");
        c["architecture"]["encoder"] = serde_json::json!("gru");
    });
    let err = Model::load(d.path()).unwrap_err().to_string();
    assert!(err.contains("tensor `encoder."), "{err}");
}
