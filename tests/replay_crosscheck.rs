//! Cross-check: `ustar replay` of a preset gives the metrics `ustar-train evaluate`
//! computes for the same checkpoint, to 1e-6 relative (docs/metrics.md).
//!
//! Needs `.venv/bin/ustar-train`, `$USTAR_CI_MODEL` (a checkpoint folder) and
//! `$USTAR_CI_DATA` (an episode folder); `$USTAR_CI_PRESET` picks the split (default
//! `id_test`). Without them the test prints why it is skipped. `$USTAR_CI_EVAL_JSON`
//! reuses the output of an earlier `ustar-train evaluate --out` for the same model, data
//! and preset instead of running it again.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;
use ustar::model::Model;
use ustar::replay::{read_inputs, replay, InputFlight, Inputs, ReplayOptions, Summary};

const TOL: f64 = 1e-6;

struct Checker {
    compared: usize,
    worst: (f64, String),
    failures: Vec<String>,
}

impl Checker {
    fn num(&mut self, what: &str, rust: Option<f64>, py: &Value) {
        match (rust, py.as_f64()) {
            (None, None) => {}
            (Some(a), Some(b)) => {
                self.compared += 1;
                let rel = (a - b).abs() / a.abs().max(b.abs()).max(1e-300);
                if rel > self.worst.0 {
                    self.worst = (rel, what.to_string());
                }
                let ok = (a - b).abs() <= TOL * a.abs().max(b.abs()) + 1e-300;
                if !ok {
                    self.failures.push(format!(
                        "{what}: rust {a} vs python {b} (rel {:.3e})",
                        (a - b).abs() / b.abs().max(1e-300)
                    ));
                }
            }
            (a, _) => self
                .failures
                .push(format!("{what}: rust {a:?} vs python {py}")),
        }
    }

    fn groups(&mut self, what: &str, g: &ustar::metrics::Groups, py: &Value) {
        self.num(&format!("{what}.all"), g.all, &py["all"]);
        self.num(
            &format!("{what}.body_velocity"),
            g.body_velocity,
            &py["body_velocity"],
        );
        self.num(
            &format!("{what}.angular_rate"),
            g.angular_rate,
            &py["angular_rate"],
        );
        self.num(&format!("{what}.attitude"), g.attitude, &py["attitude"]);
        self.num(&format!("{what}.position"), g.position, &py["position"]);
    }

    fn per_state(&mut self, what: &str, m: &ustar::metrics::StateValues, py: &Value) {
        for (j, name) in ustar_episode::STATE_NAMES.iter().enumerate() {
            self.num(&format!("{what}.per_state[{name}]"), m.0[j], &py[*name]);
        }
    }

    fn rollout(&mut self, what: &str, r: &ustar::metrics::RolloutSummary, py: &Value) {
        for (k, (label, _)) in ustar::metrics::HORIZONS.iter().enumerate() {
            self.num(
                &format!("{what}.horizon[{label}]"),
                r.horizons.0[k],
                &py["horizons"][label],
            );
        }
        self.num(
            &format!("{what}.whole"),
            r.whole_flight.all,
            &py["whole_flight"]["all"],
        );
        self.groups(
            &format!("{what}.groups"),
            &r.whole_flight,
            &py["whole_flight"],
        );
        self.num(
            &format!("{what}.position_rmse"),
            r.position_rmse,
            &py["position_rmse"],
        );
        let pc = py["normalised_curve"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        if pc.len() != r.normalised_curve.len() {
            self.failures.push(format!(
                "{what}.normalised_curve: {} points vs python {}",
                r.normalised_curve.len(),
                pc.len()
            ));
        }
        for (i, (a, b)) in r.normalised_curve.iter().zip(&pc).enumerate() {
            self.num(&format!("{what}.curve[{i}].t"), Some(a[0]), &b[0]);
            self.num(&format!("{what}.curve[{i}].rmse"), Some(a[1]), &b[1]);
        }
    }

    fn summary(&mut self, what: &str, s: &Summary, py: &Value) {
        let os = &py["one_step"];
        self.groups(
            &format!("{what}.one_step.model"),
            &s.one_step.model,
            &os["model"],
        );
        self.per_state(
            &format!("{what}.one_step.model"),
            &s.one_step_per_state.model,
            &py["one_step_per_state"]["model"],
        );
        self.groups(
            &format!("{what}.one_step.persistence"),
            &s.one_step.persistence,
            &os["persistence"],
        );
        self.per_state(
            &format!("{what}.one_step.persistence"),
            &s.one_step_per_state.persistence,
            &py["one_step_per_state"]["persistence"],
        );
        if let Some(ph) = &s.one_step.physics {
            self.groups(&format!("{what}.one_step.physics"), ph, &os["physics"]);
        }
        self.groups(
            &format!("{what}.derivative"),
            &s.derivative.groups,
            &py["derivative"],
        );
        self.per_state(
            &format!("{what}.derivative"),
            &s.derivative.per_state,
            &py["derivative"]["per_state"],
        );
        if let Some(u) = &s.uncertainty {
            let pu = &py["uncertainty"];
            for (k, v) in [
                ("picp90", u.picp90),
                ("picp95", u.picp95),
                ("mpiw90", u.mpiw90),
                ("mpiw95", u.mpiw95),
                ("nll", u.nll),
                ("calibration_error95", u.calibration_error95),
                ("interval_score95", u.interval_score95),
            ] {
                self.num(&format!("{what}.uncertainty.{k}"), v, &pu[k]);
            }
            for (i, c) in u.calibration_curve.iter().enumerate() {
                self.num(
                    &format!("{what}.calibration_curve[{i}]"),
                    Some(c[1]),
                    &pu["calibration_curve"][i][1],
                );
            }
            for g in &u.groups {
                let pg = &pu["groups"][&g.group];
                self.num(
                    &format!("{what}.uncertainty.{}.picp90", g.group),
                    g.picp90,
                    &pg["picp90"],
                );
                self.num(
                    &format!("{what}.uncertainty.{}.picp95", g.group),
                    g.picp95,
                    &pg["picp95"],
                );
                self.num(
                    &format!("{what}.uncertainty.{}.mpiw95", g.group),
                    g.mpiw95,
                    &pg["mpiw95"],
                );
            }
        } else if !py["uncertainty"].is_null() {
            self.failures
                .push(format!("{what}.uncertainty: missing on the Rust side"));
        }
        if let Some(ro) = &s.rollout {
            self.rollout(&format!("{what}.rollout.model"), &ro.model, &py["rollout"]);
            self.rollout(
                &format!("{what}.rollout.persistence"),
                &ro.persistence,
                &py["rollout"]["persistence"],
            );
        }
    }
}

fn skip(why: &str) {
    println!("SKIP replay_crosscheck: {why}");
}

#[test]
fn replay_matches_ustar_train_evaluate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let exe = root.join(".venv/bin/ustar-train");
    if !exe.is_file() {
        return skip(&format!(
            "{} not found (run scripts/setup.sh)",
            exe.display()
        ));
    }
    let (Ok(model_dir), Ok(data_dir)) = (
        std::env::var("USTAR_CI_MODEL"),
        std::env::var("USTAR_CI_DATA"),
    ) else {
        return skip("USTAR_CI_MODEL and USTAR_CI_DATA are not both set");
    };
    let preset = std::env::var("USTAR_CI_PRESET").unwrap_or_else(|_| "id_test".into());
    let td = tempfile::tempdir().unwrap();
    let out = match std::env::var("USTAR_CI_EVAL_JSON") {
        Ok(p) => PathBuf::from(p),
        Err(_) => {
            let out = td.path().join("eval.json");
            let st = Command::new(&exe)
                .args([
                    "evaluate", "--model", &model_dir, "--data", &data_dir, "--preset", &preset,
                    "--out",
                ])
                .arg(&out)
                // This checkout's ustar_train, whichever checkout the venv was installed from.
                .env("PYTHONPATH", root.join("training"))
                .status()
                .expect("run ustar-train evaluate");
            assert!(st.success(), "ustar-train evaluate failed: {st}");
            out
        }
    };
    let py: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();

    let model = Model::load(Path::new(&model_dir)).unwrap();
    let all = read_inputs(&[PathBuf::from(&data_dir)], model.history() + 1).unwrap();
    let flights: Vec<InputFlight> = all
        .flights
        .into_iter()
        .filter(|f| f.episode.split == preset)
        .collect();
    assert!(!flights.is_empty(), "no {preset} flights in {data_dir}");
    let inputs = Inputs {
        flights,
        warnings: all.warnings,
    };
    let res = replay(
        &model,
        &inputs,
        &ReplayOptions {
            rollout: true,
            keep_traces: false,
            ..Default::default()
        },
        &|_| {},
    );

    let mut c = Checker {
        compared: 0,
        worst: (0.0, String::new()),
        failures: Vec::new(),
    };
    let eps = py["flights"].as_array().expect("flights list");
    assert_eq!(
        eps.len(),
        res.flights.len(),
        "flight count: python {} vs rust {}",
        eps.len(),
        res.flights.len()
    );
    for (f, s) in res.flights.iter().zip(res.flight_summaries()) {
        let pe = eps
            .iter()
            .find(|e| e["episode_id"].as_i64() == Some(f.episode_id))
            .unwrap_or_else(|| panic!("episode {} missing in python output", f.episode_id));
        assert_eq!(
            pe["windows"].as_u64(),
            Some(s.windows as u64),
            "{}: window count",
            f.name
        );
        c.summary(&f.name, &s, pe);
    }
    c.summary("pooled", &res.pooled(), &py["pooled"]);
    let pp = &py["paired"];
    let pr = res.paired();
    c.num("paired.mean_diff", pr.mean_diff, &pp["mean_diff"]);
    c.num("paired.sd", pr.sd, &pp["sd"]);
    c.num("paired.ci95_low", pr.ci95_low, &pp["ci95_low"]);
    c.num("paired.ci95_high", pr.ci95_high, &pp["ci95_high"]);
    println!("replay_crosscheck: {} values compared on {} {preset} flights; worst relative difference {:.3e} ({})", c.compared, res.flights.len(), c.worst.0, c.worst.1);
    assert!(c.compared > 100, "too few values compared ({})", c.compared);
    assert!(
        c.failures.is_empty(),
        "{} mismatches:\n{}",
        c.failures.len(),
        c.failures
            .iter()
            .take(40)
            .cloned()
            .collect::<Vec<_>>()
            .join("\n")
    );
}
