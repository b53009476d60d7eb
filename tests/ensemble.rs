//! Ensembles (`ustar replay --ensemble`): the one-step mixture equals the formula computed
//! from the members' own outputs, an ensemble of one is the member, mismatched members
//! are refused naming the member, and the CLI names the members in report.json.

use std::path::{Path, PathBuf};
use std::process::Command;

use ustar::model::ensemble::Ensemble;
use ustar::model::Model;
use ustar::replay::read_inputs;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn model(name: &str) -> Model {
    Model::load(&root().join("models").join(name)).expect("bundled checkpoint")
}

/// States, controls and wind of a flight.
type Series = (Vec<[f64; 12]>, Vec<[f64; 4]>, Vec<[f64; 3]>);

/// The first bundled flight, cut to H + `k` samples (k one-step windows).
fn flight(h: usize, k: usize) -> Series {
    let p = root().join("data/samples/px4_real_f16rc_actctl0.csv");
    let inputs = read_inputs(&[p], h + 1).expect("sample flight");
    let ep = &inputs.flights[0].episode;
    let n = (h + k).min(ep.len());
    (
        ep.state[..n].to_vec(),
        ep.controls[..n].to_vec(),
        ep.wind[..n].to_vec(),
    )
}

#[test]
fn mixture_matches_the_formula_on_the_members_outputs() {
    let a = model("e5-default");
    let b = model("e5-robust/robust");
    let (x, u, w) = flight(a.history(), 6);
    let oa = a.one_step_flight(&x, &u, &w);
    let ob = b.one_step_flight(&x, &u, &w);
    let e = Ensemble::new(vec![a, b]).unwrap();
    let oe = e.one_step_flight(&x, &u, &w);
    assert_eq!(oe.mean.len(), 6);
    let (la, lb) = (oa.logvar.unwrap(), ob.logvar.unwrap());
    let mut spread_seen = false;
    for i in 0..6 {
        for j in 0..12 {
            let (ma, mb) = (oa.mean[i][j], ob.mean[i][j]);
            let mu = (ma + mb) / 2.0;
            let var = (la[i][j].exp() + ma * ma + lb[i][j].exp() + mb * mb) / 2.0 - mu * mu;
            assert!((oe.mean[i][j] - mu).abs() <= 1e-12 * mu.abs().max(1.0));
            let ve = oe.logvar.as_ref().unwrap()[i][j].exp();
            // The formula as written cancels two squares of size μ²: allow its rounding.
            let tol = 1e-9 * var + 4.0 * f64::EPSILON * (ma * ma + mb * mb);
            assert!(
                (ve - var).abs() <= tol,
                "window {i} state {j}: {ve} vs {var}"
            );
            // The mixture is wider than the mean of the members' variances when they differ.
            let within = (la[i][j].exp() + lb[i][j].exp()) / 2.0;
            assert!(ve >= within * (1.0 - 1e-12));
            spread_seen |= ve > within * (1.0 + 1e-9);
        }
    }
    assert!(spread_seen, "the two members' means differ somewhere");
}

#[test]
fn an_ensemble_of_one_is_the_member() {
    let a = model("e5-default");
    let (x, u, w) = flight(a.history(), 40);
    let oa = a.one_step_flight(&x, &u, &w);
    let ra = a.rollout(&x, &u, &w, None);
    let e = Ensemble::new(vec![a]).unwrap();
    let oe = e.one_step_flight(&x, &u, &w);
    assert_eq!(oe.mean, oa.mean);
    assert_eq!(oe.xdot, oa.xdot);
    for (le, la) in oe.logvar.unwrap().iter().zip(oa.logvar.unwrap()) {
        for j in 0..12 {
            assert!((le[j] - la[j]).abs() < 1e-12, "{} vs {}", le[j], la[j]);
        }
    }
    let (re, physics) = e.rollout(&x, &u, &w);
    assert_eq!(re.centre, ra.mean);
    assert_eq!(physics, ra.physics_mean);
    assert!(re.spread.iter().all(|r| r.iter().all(|&s| s == 0.0)));
}

#[test]
fn mismatched_members_are_refused_naming_the_member() {
    let err = Ensemble::new(vec![model("e5-default"), model("e2-gru")])
        .unwrap_err()
        .to_string();
    assert!(err.contains("e2-gru"), "{err}");
    assert!(err.contains("log-variance head"), "{err}");

    // A copy of e5-default whose card says another history length.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("h40");
    std::fs::create_dir(&dir).unwrap();
    let src = root().join("models/e5-default");
    std::fs::copy(src.join("model.safetensors"), dir.join("model.safetensors")).unwrap();
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("model.json")).unwrap()).unwrap();
    card["architecture"]["history"] = serde_json::json!(40);
    std::fs::write(dir.join("model.json"), card.to_string()).unwrap();
    let other = Model::load(&dir).expect("history is not a tensor shape");
    let err = Ensemble::new(vec![model("e5-default"), other])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("h40") && err.contains("history length"),
        "{err}"
    );
}

fn ustar(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap()
}

#[test]
fn replay_ensemble_names_the_members_and_scores_the_rollout_spread() {
    let tmp = tempfile::tempdir().unwrap();
    // A folder of checkpoints counts as all of them.
    let fleet = tmp.path().join("fleet");
    std::fs::create_dir(&fleet).unwrap();
    for m in ["e5-default", "e5-robust/robust"] {
        let d = fleet.join(m.replace('/', "-"));
        std::fs::create_dir(&d).unwrap();
        for f in ["model.json", "model.safetensors"] {
            std::fs::copy(root().join("models").join(m).join(f), d.join(f)).unwrap();
        }
    }
    let out: PathBuf = tmp.path().join("out");
    let o = ustar(&[
        "replay",
        "--ensemble",
        fleet.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-diagnostics",
        "--threads",
        "1",
        "data/samples/px4_real_f16rc_actctl0.csv",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["schema_version"], 4);
    let members = r["model"]["ensemble"].as_array().expect("model.ensemble");
    assert_eq!(members.len(), 2);
    assert_eq!(members[0]["name"], "e5-default");
    assert_eq!(members[1]["card_sha256"].as_str().unwrap().len(), 64);
    let ru = &r["pooled"]["rollout"]["uncertainty"];
    assert_eq!(ru["method"], "ensemble");
    assert_eq!(ru["samples"], 2);
    let h1 = &ru["horizons"]["1"];
    let picp = h1["picp95"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&picp));
    assert!(h1["mpiw95"].as_f64().unwrap() > 0.0);

    // --model keeps meaning a comparison: the two are not combined.
    let o = ustar(&[
        "replay",
        "--ensemble",
        fleet.to_str().unwrap(),
        "--model",
        "models/e5-robust",
        "--out",
        tmp.path().join("out2").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--ensemble replaces --model"));
}
