//! Switches (`models/e5-robust`, `ustar replay --model` of a switch folder): the rule's
//! scores match PyTorch's, a switched flight is exactly its expert's replay, a bad
//! switch.json is refused naming the file and the field, and the CLI names the expert of
//! every flight and compares a switch with other checkpoints.

use std::path::{Path, PathBuf};
use std::process::Command;

use ustar::model::switch::{Expert, Switch};
use ustar::model::Model;
use ustar::replay::{read_inputs, replay, ReplayOptions};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn shipped() -> PathBuf {
    root().join("models/e5-robust")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// A copy of the shipped switch with switch.json edited by `edit`.
fn edited(tmp: &Path, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let d = tmp.join("sw");
    copy_dir(&shipped(), &d);
    let p = d.join("switch.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    d
}

const FLIGHTS: [&str; 3] = [
    "data/samples/sim_id_test_48.csv",
    "data/samples/sim_ood_param_68.csv",
    "data/samples/sim_ood_wind_58.csv",
];

fn inputs(h: usize) -> ustar::replay::Inputs {
    let paths: Vec<PathBuf> = FLIGHTS.iter().map(|f| root().join(f)).collect();
    read_inputs(&paths, h + 1).expect("bundled sample flights")
}

#[test]
fn shipped_switch_rule_matches_pytorch() {
    let sw = Switch::load(&shipped()).expect("models/e5-robust is a switch");
    let (worst, n) = sw
        .check_golden()
        .expect("golden windows")
        .expect("switch.json has golden scores");
    assert_eq!(n, 64);
    assert!(worst <= 1e-9, "worst relative score error {worst:e}");
}

#[test]
fn shipped_switch_keeps_a_nominal_flight_and_hands_a_windy_one_on() {
    let sw = Switch::load(&shipped()).unwrap();
    let inp = inputs(sw.nominal().history());
    let pick = |i: usize| {
        let ep = &inp.flights[i].episode;
        sw.choose(&ep.state, &ep.controls, &ep.wind).1.unwrap()
    };
    let (id, wind) = (pick(0), pick(2));
    assert_eq!(id.expert, Expert::Nominal, "id_test#48 score {}", id.score);
    assert_eq!(
        wind.expert,
        Expert::Robust,
        "ood_wind#58 score {}",
        wind.score
    );
    assert!(wind.score > id.score);
}

/// With the threshold moved so that every flight goes to one expert, each flight's
/// result equals that expert's own replay (the rollout's errors in state units; its
/// normalised curve is on the nominal expert's scale by design).
#[test]
fn a_switched_flight_is_its_experts_replay() {
    let tmp = tempfile::tempdir().unwrap();
    for (threshold, expert) in [(1e300, Expert::Nominal), (-1.0, Expert::Robust)] {
        let dir = edited(tmp.path(), |v| v["rule"]["threshold"] = threshold.into());
        let sw = std::sync::Arc::new(Switch::load(&dir).unwrap());
        let inp = inputs(sw.nominal().history());
        let opts = ReplayOptions {
            keep_traces: false,
            switch: Some(sw.clone()),
            ..Default::default()
        };
        let got = replay(sw.nominal(), &inp, &opts, &|_| {});
        let own = match expert {
            Expert::Nominal => sw.nominal(),
            Expert::Robust => sw.robust(),
        };
        let want = replay(
            own,
            &inp,
            &ReplayOptions {
                keep_traces: false,
                ..Default::default()
            },
            &|_| {},
        );
        assert_eq!(got.flights.len(), 3);
        for (g, w) in got.flights.iter().zip(&want.flights) {
            assert_eq!(g.switch.unwrap().expert, expert, "{}", g.name);
            assert_eq!(g.one_step, w.one_step, "{}", g.name);
            let (rg, rw) = (
                &g.rollout.as_ref().unwrap().model,
                &w.rollout.as_ref().unwrap().model,
            );
            assert_eq!(rg.whole, rw.whole, "{}", g.name);
            assert_eq!(rg.horizons, rw.horizons, "{}", g.name);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// An edit of switch.json.
type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;

#[test]
fn bad_switch_files_name_the_file_and_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|v| v["format_version"] = 2.into()),
            "format_version",
        ),
        (Box::new(|v| v["format"] = "other".into()), "`format`"),
        (
            Box::new(|v| {
                v["rule"]["mean"].as_array_mut().unwrap().pop();
            }),
            "rule.mean",
        ),
        (
            Box::new(|v| {
                v["rule"]["inv_cov"][3].as_array_mut().unwrap().pop();
            }),
            "rule.inv_cov",
        ),
        (
            Box::new(|v| v["rule"]["threshold"] = "high".into()),
            "invalid switch file",
        ),
        (
            Box::new(|v| {
                v["experts"].as_object_mut().unwrap().remove("robust");
            }),
            "experts.robust",
        ),
        (
            Box::new(|v| v["experts"]["nominal"] = "../e5-default".into()),
            "experts.nominal",
        ),
        (
            Box::new(|v| v["expert_cards"]["nominal"]["card_sha256"] = "00".into()),
            "expert_cards.nominal.card_sha256",
        ),
    ];
    for (edit, field) in cases {
        let dir = edited(tmp.path(), edit);
        let e = Switch::load(&dir).expect_err(field).to_string();
        assert!(e.contains("switch.json"), "{e}");
        assert!(e.contains(field), "{field}: {e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
    // An expert that does not load is named with the loader's own error.
    let dir = edited(tmp.path(), |_| {});
    std::fs::remove_file(dir.join("robust/model.safetensors")).unwrap();
    let e = Switch::load(&dir).unwrap_err().to_string();
    assert!(
        e.contains("expert `robust`") && e.contains("model.safetensors"),
        "{e}"
    );
}

#[test]
fn loading_a_switch_as_one_checkpoint_says_what_it_is() {
    let e = Model::load(&shipped()).unwrap_err().to_string();
    assert!(e.contains("a switch (switch.json)"), "{e}");
    assert!(e.contains("nominal"), "{e}");
}

fn ustar(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap()
}

#[test]
fn replay_of_a_switch_names_each_flights_expert() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let mut args = vec![
        "replay",
        "--model",
        "models/e5-robust",
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "1",
    ];
    args.extend(FLIGHTS);
    let o = ustar(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["model"]["name"], "e5-robust");
    let sw = &r["model"]["switch"];
    assert_eq!(sw["switch_sha256"].as_str().unwrap().len(), 64);
    assert!(sw["threshold"].as_f64().unwrap() > 0.0);
    let experts: Vec<&str> = r["flights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["expert"].as_str().unwrap())
        .collect();
    assert_eq!(experts[0], "nominal");
    assert_eq!(experts[2], "robust");
    let csv = std::fs::read_to_string(out.join("flights.csv")).unwrap();
    let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = head
        .iter()
        .position(|c| *c == "expert")
        .expect("expert column");
    assert_eq!(head[col + 1], "switch_score");
    assert_eq!(*head.last().unwrap(), "warnings");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("the nominal expert") && md.contains("replayed"),
        "{md}"
    );

    // Beside other checkpoints it is compared on the same windows, each flight still by
    // its expert: its pooled figures are those of the switch replayed alone.
    let cmp = tmp.path().join("cmp");
    let mut a = vec![
        "replay",
        "--model",
        "models/e5-default",
        "--model",
        "models/e5-robust",
        "--out",
        cmp.to_str().unwrap(),
        "--threads",
        "1",
    ];
    a.extend(FLIGHTS);
    let o = ustar(&a);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cmp.join("report.json")).unwrap()).unwrap();
    let models = c["comparison"]["models"].as_array().unwrap();
    assert_eq!(models[1]["name"], "e5-robust");
    assert_eq!(models[1]["switch"]["switch_sha256"], sw["switch_sha256"]);
    let body = &c["comparison"]["pooled"]["groups"][0];
    assert_eq!(body["group"], "body_velocity");
    let rmse = body["one_step"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["predictor"] == "e5-robust")
        .unwrap()["rmse"]
        .as_f64()
        .unwrap();
    let alone = r["pooled"]["one_step"]["model"]["body_velocity"]
        .as_f64()
        .unwrap();
    assert!((rmse - alone).abs() <= 1e-12 * alone, "{rmse} vs {alone}");

    // Options a switch does not support yet are refused, as is mixing it in an ensemble.
    let out2 = tmp.path().join("o2");
    let cache = tmp.path().join("c");
    for (extra, says) in [
        (
            &[
                "--model",
                "models/e5-robust",
                "--cache",
                cache.to_str().unwrap(),
            ][..],
            "a switch does not combine",
        ),
        (
            &["--ensemble", "models/e5-robust"][..],
            "is a switch, not a checkpoint to mix",
        ),
    ] {
        let mut a = vec!["replay", "--out", out2.to_str().unwrap()];
        a.extend(extra);
        a.push(FLIGHTS[0]);
        let o = ustar(&a);
        assert_eq!(o.status.code(), Some(2), "{extra:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(says), "{err}");
    }
}

/// The live shadow runs a switch one expert per history segment: on the PX4 capture (one
/// segment, far from the nominal airframe) it is the robust expert's own shadow.
#[test]
fn shadow_of_a_switch_is_its_chosen_experts_shadow() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |model: &str, name: &str| -> serde_json::Value {
        let summary = tmp.path().join(name);
        let o = ustar(&[
            "shadow",
            "--connect",
            "file:tests/data/mavlink/fw_sitl_sih_px4v1.16_gcslink_60s.tlog",
            "--model",
            model,
            "--airframe",
            "airframes/px4_sih_airplane.toml",
            "--summary",
            summary.to_str().unwrap(),
            "--plain",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap()
    };
    let sw = run("models/e5-robust", "sw.json");
    let robust = run("models/e5-robust/robust", "robust.json");
    let choices = sw["switch"].as_array().expect("summary.switch");
    assert_eq!(
        choices.len() as f64,
        sw["history_restarts"].as_f64().unwrap() + 1.0
    );
    assert!(
        choices.iter().all(|c| c["expert"] == "robust"),
        "{choices:?}"
    );
    assert!(robust.get("switch").is_none());
    assert!(sw["scored_steps"].as_f64().unwrap() > 2000.0);
    assert_eq!(sw["scored_steps"], robust["scored_steps"]);
    assert_eq!(sw["model_rmse"], robust["model_rmse"]);
}
