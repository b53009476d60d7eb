//! `ustar identify` on synthetic flights flown by the prior itself (closed loop, Euler at
//! 50 Hz, seeded noise on the recorded states): it recovers the coefficients it was flown
//! with, keeps the prior of an unexcited axis and says so, refuses non-physical fixed
//! values, and the command writes a checkpoint that loads.

use std::collections::BTreeMap;
use std::process::Command;

use ustar::identify::data::samples;
use ustar::identify::fit::Status;
use ustar::identify::fixed::{resolve, FlightParams};
use ustar::identify::{identify, IdentifyOptions, Prior};
use ustar::model::fixture::{nominal_c172, write_fixture, FixtureSpec, SplitMix};
use ustar::model::physics::{h_kin, Physics};
use ustar_episode::Episode;

/// Standard normal draw (Box-Muller) from the seeded generator.
fn normal(rng: &mut SplitMix) -> f64 {
    let u1 = (rng.uniform() + 1.0) / 2.0 + 1e-300;
    let u2 = (rng.uniform() + 1.0) / 2.0;
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// One closed-loop flight of `secs` seconds flown by `truth` (PD attitude and speed
/// loops plus multisine excitation); `rudder` false holds the rudder at 0. The recorded
/// states carry Gaussian noise (0.005 m/s, 0.0005 rad/s, 0.0005 rad, 0.05 m).
fn flight(truth: &BTreeMap<String, f64>, seed: u64, secs: f64, rudder: bool) -> Episode {
    let ph = Physics::new(truth, [0.0; 7]);
    let dt = 0.02;
    let n = (secs / dt) as usize;
    let mut rng = SplitMix(seed);
    let phase: Vec<f64> = (0..8).map(|_| rng.uniform() * 3.0).collect();
    let mut x: [f64; 12] = [
        50.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, -1000.0,
    ];
    let mut ep = Episode {
        id: seed as i64,
        split: "synthetic".into(),
        name: format!("synthetic#{seed}"),
        t: Vec::new(),
        controls: Vec::new(),
        wind: Vec::new(),
        obs_mask: Vec::new(),
        state: Vec::new(),
        obs: Vec::new(),
        extra_names: Vec::new(),
        extra: Vec::new(),
    };
    for k in 0..n {
        let t = k as f64 * dt;
        let s = |f: f64, i: usize| (f * t + phase[i]).sin();
        let phi_ref = 0.35 * s(0.31, 0) + 0.1 * s(1.13, 1);
        let theta_ref = 0.04 + 0.05 * s(0.47, 2);
        let va = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        // Loop signs from the truth's control derivatives (the fixture's elevator and
        // rudder signs are the opposite of the JSBSim convention).
        let (se, sa, sr) = (
            truth["Cmde"].signum(),
            truth["Clda"].signum(),
            truth["Cndr"].signum(),
        );
        let de =
            (-se * (2.0 * (x[7] - theta_ref) + 1.0 * x[4]) + 0.08 * s(2.3, 3)).clamp(-1.0, 1.0);
        let da = (-sa * (1.5 * (x[6] - phi_ref) + 0.8 * x[3]) + 0.1 * s(1.9, 4)).clamp(-1.0, 1.0);
        let dr = if rudder {
            (-sr * 2.0 * x[5] + 0.3 * s(0.9, 5) + 0.2 * s(2.7, 6)).clamp(-1.0, 1.0)
        } else {
            0.0
        };
        let thr = (0.7 + 0.1 * (50.0 - va) + 0.1 * s(0.7, 7)).clamp(0.0, 1.0);
        let u = [de, da, dr, thr];
        let w = [0.0; 3];
        let mut rec = x;
        for (i, sd) in [
            0.005, 0.005, 0.005, 5e-4, 5e-4, 5e-4, 5e-4, 5e-4, 5e-4, 0.05, 0.05, 0.05,
        ]
        .iter()
        .enumerate()
        {
            rec[i] += sd * normal(&mut rng);
        }
        ep.t.push(t);
        ep.controls.push(u);
        ep.wind.push(w);
        ep.obs_mask.push(0);
        ep.state.push(rec);
        let f = ph.f6dof(&x, &u, &w);
        let kin = h_kin(&x);
        for i in 0..6 {
            x[i] += dt * f[i];
            x[6 + i] += dt * kin[i];
        }
        let wrap = |a: f64| {
            (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
        };
        x[6] = wrap(x[6]);
        x[8] = wrap(x[8]);
    }
    ep
}

const COEFS: [&str; 22] = [
    "CL0", "CLa", "CLq", "CLde", "CD0", "CDk", "CYb", "CYdr", "Clb", "Clp", "Clr", "Clda", "Cldr",
    "Cm0", "Cma", "Cmq", "Cmde", "Cnb", "Cnp", "Cnr", "Cnda", "Cndr",
];

/// The truth with every aerodynamic coefficient and the thrust scaled by a seeded factor
/// in [0.7, 1.3]: the prior identification starts from.
fn perturbed(truth: &BTreeMap<String, f64>) -> BTreeMap<String, f64> {
    let mut rng = SplitMix(99);
    let mut p = truth.clone();
    for k in COEFS.iter().chain(&["T0", "T1"]) {
        *p.get_mut(*k).unwrap() *= 1.0 + 0.3 * rng.uniform();
    }
    p
}

fn run(
    rudder: bool,
) -> (
    BTreeMap<String, f64>,
    BTreeMap<String, f64>,
    ustar::identify::Identification,
) {
    let truth = nominal_c172();
    let prior = Prior {
        nominal: perturbed(&truth),
        scales: [1.0; 7],
    };
    let opts = IdentifyOptions::default();
    let fit: Vec<_> = [11u64, 12]
        .iter()
        .flat_map(|&s| {
            samples(
                &flight(&truth, s, 120.0, rudder),
                opts.smooth,
                opts.min_airspeed,
            )
        })
        .collect();
    let hold = samples(
        &flight(&truth, 13, 60.0, rudder),
        opts.smooth,
        opts.min_airspeed,
    );
    let params = [FlightParams {
        path: "synthetic.csv".into(),
        params: None,
    }];
    let resolved = resolve(&params, None, &prior.effective()).unwrap();
    let ident = identify(&prior, &resolved, &fit, &hold, &opts).unwrap();
    (truth, prior.nominal, ident)
}

/// Tolerance of a recovered coefficient: within `REL_TOL` of the truth, or within
/// `SE_TOL` of the fit's own standard errors (the weakly excited ones: CLq, CLde and the
/// thrust pair T0/T1, nearly collinear at one airspeed).
const REL_TOL: f64 = 0.05;
const SE_TOL: f64 = 4.0;

#[test]
fn recovers_the_coefficients_it_was_flown_with() {
    let (truth, prior, ident) = run(true);
    assert!(ident.kept.is_empty(), "kept: {:?}", ident.kept);
    let mut worst = Vec::new();
    for ax in &ident.axes {
        for c in &ax.coefficients {
            assert_eq!(c.status, Status::Fitted, "{}: {:?}", c.name, c.note);
            let (t, got) = (truth[&c.name], c.value);
            let err = (got - t).abs();
            let tol = (REL_TOL * t.abs()).max(SE_TOL * c.std_error.unwrap());
            worst.push(format!(
                "{} truth {t:.5} prior {:.5} got {got:.5} se {:?}",
                c.name, prior[&c.name], c.std_error
            ));
            assert!(
                err <= tol,
                "{}: truth {t}, got {got}, prior {}, tol {tol}",
                c.name,
                prior[&c.name]
            );
        }
    }
    // The thrust at the flights' airspeed (about 51 m/s) is recovered closely.
    let thrust = |v: &BTreeMap<String, f64>| v["T0"] + 51.0 * v["T1"];
    let rel = (thrust(&ident.nominal) - thrust(&truth)).abs() / thrust(&truth);
    assert!(rel < 0.02, "thrust at 51 m/s off by {rel}");
    // Held out: the identified prior explains the accelerations at least as well as the
    // perturbed prior on every axis, and well in absolute terms.
    let h = ident.holdout_scores.as_ref().unwrap();
    for (k, s) in &h.identified {
        assert!(
            s.rmse <= h.parent[k].rmse,
            "{k}: {s:?} vs {:?}",
            h.parent[k]
        );
        assert!(s.r2 > 0.9, "{k}: held-out R2 {}", s.r2);
    }
    // Every value has a provenance.
    for k in ustar::model::NOMINAL_KEYS {
        assert!(ident.provenance.contains_key(k), "{k} has no provenance");
    }
    println!("{}", worst.join("\n"));
}

#[test]
fn an_unexcited_axis_keeps_its_prior_and_says_so() {
    let (_truth, prior, ident) = run(false);
    for name in ["CYdr", "Cldr", "Cndr"] {
        let c = ident
            .axes
            .iter()
            .flat_map(|a| &a.coefficients)
            .find(|c| c.name == name)
            .unwrap();
        assert_eq!(c.status, Status::KeptUnexcited, "{name}");
        assert_eq!(c.excited_samples, 0, "{name}");
        assert_eq!(c.value, prior[name], "{name} must keep its prior");
        assert_eq!(ident.nominal[name], prior[name]);
        assert!(
            c.note.as_deref().unwrap().contains("prior kept"),
            "{name}: {:?}",
            c.note
        );
        assert!(
            ident.kept.iter().any(|k| k.starts_with(name)),
            "{name} not listed: {:?}",
            ident.kept
        );
        assert_eq!(ident.provenance[name].source, "prior_kept");
    }
    // The excited coefficients are still fitted.
    let fitted = ident
        .axes
        .iter()
        .flat_map(|a| &a.coefficients)
        .filter(|c| c.status == Status::Fitted)
        .count();
    assert_eq!(fitted, COEFS.len() + 2 - 3);
}

#[test]
fn non_physical_fixed_values_are_refused() {
    let prior = Prior {
        nominal: nominal_c172(),
        scales: [1.0; 7],
    };
    let mut af = BTreeMap::new();
    af.insert("mass".to_string(), -2.0);
    let err = resolve(
        &[],
        Some((std::path::Path::new("plane.toml"), &af)),
        &prior.effective(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("mass") && err.contains("must be > 0") && err.contains("plane.toml"),
        "{err}"
    );
    let mut af = BTreeMap::new();
    af.insert("Ixz".to_string(), 5000.0);
    let err = resolve(
        &[],
        Some((std::path::Path::new("plane.toml"), &af)),
        &prior.effective(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("not positive definite"), "{err}");
    let mut af = BTreeMap::new();
    af.insert("wingspan".to_string(), 1.0);
    let err = resolve(
        &[],
        Some((std::path::Path::new("plane.toml"), &af)),
        &prior.effective(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("wingspan") && err.contains("not a physics.nominal key"),
        "{err}"
    );
    // SIH log parameters are used, with Ixz's sign mapped.
    let mut p = BTreeMap::new();
    for (k, v) in [
        ("SIH_VEHICLE_TYPE", 1.0),
        ("SIH_MASS", 0.3),
        ("SIH_IXX", 0.004),
        ("SIH_IYY", 0.014),
        ("SIH_IZZ", 0.018),
        ("SIH_IXZ", 0.0005),
        ("SIH_T_MAX", 6.0),
    ] {
        p.insert(k.to_string(), v);
    }
    let r = resolve(
        &[FlightParams {
            path: "a.ulg".into(),
            params: Some(p.clone()),
        }],
        None,
        &prior.effective(),
    )
    .unwrap();
    assert_eq!(r.values["mass"], 0.3);
    assert_eq!(r.values["Ixz"], -0.0005);
    // Thrust is fitted, with SIH_T_MAX as its prior.
    assert!(!r.values.contains_key("T0"));
    assert_eq!(r.priors["T0"], 6.0);
    assert_eq!(r.priors["T1"], 0.0);
    assert_eq!(r.provenance["mass"].source, "log_parameter");
    // Two flights that disagree are refused.
    let mut q = p;
    q.insert("SIH_MASS".into(), 0.5);
    let err = resolve(
        &[
            FlightParams {
                path: "a.ulg".into(),
                params: Some(
                    r.values
                        .iter()
                        .map(|(k, v)| (k.clone(), *v))
                        .chain([
                            ("SIH_VEHICLE_TYPE".to_string(), 1.0),
                            ("SIH_MASS".to_string(), 0.3),
                        ])
                        .collect(),
                ),
            },
            FlightParams {
                path: "b.ulg".into(),
                params: Some(q),
            },
        ],
        None,
        &prior.effective(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("SIH_MASS") && err.contains("b.ulg"), "{err}");
}

#[test]
fn the_command_writes_a_checkpoint_that_loads() {
    let tmp = tempfile::tempdir().unwrap();
    let parent = tmp.path().join("parent");
    write_fixture(&parent, &FixtureSpec::default()).unwrap();
    let truth = nominal_c172();
    let fit = tmp.path().join("fit.csv");
    let hold = tmp.path().join("hold.csv");
    ustar_episode::write_episodes(&fit, &[flight(&truth, 21, 60.0, true)]).unwrap();
    ustar_episode::write_episodes(&hold, &[flight(&truth, 22, 30.0, true)]).unwrap();
    let out = tmp.path().join("identified");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["identify", "--model"])
        .arg(&parent)
        .arg("--flights")
        .arg(&fit)
        .arg("--holdout")
        .arg(&hold)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let m = ustar::model::Model::load(&out).unwrap();
    let parent_m = ustar::model::Model::load(&parent).unwrap();
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("model.json")).unwrap()).unwrap();
    assert_eq!(card["parent_sha256"], parent_m.card_sha256());
    assert_eq!(card["name"], "identified");
    let id = &card["identification"];
    assert_eq!(id["flights"].as_array().unwrap().len(), 2);
    assert_eq!(id["flights"][0]["role"], "fit");
    assert_eq!(id["flights"][0]["sha256"].as_str().unwrap().len(), 64);
    assert!(id["values"]["CLa"]["source"].is_string());
    assert!(id["axes"][0]["condition_number"].is_number());
    assert!(id["holdout_scores"]["identified"]["q_dot"]["r2"].is_number());
    assert_eq!(m.card().physics.as_ref().unwrap().scales, vec![1.0; 7]);
    assert!(!out.join("golden.safetensors").exists());
    // A flight given as both fit and held out is refused, and nothing is written.
    let out2 = tmp.path().join("twice");
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["identify", "--model"])
        .arg(&parent)
        .arg("--flights")
        .arg(&fit)
        .arg("--holdout")
        .arg(&fit)
        .arg("--out")
        .arg(&out2)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("both a fit and a held-out flight"));
    assert!(!out2.exists());
    // A flight too short to identify from is refused, naming it.
    let short = tmp.path().join("short.csv");
    ustar_episode::write_episodes(&short, &[flight(&truth, 23, 3.0, true)]).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ustar"))
        .args(["identify", "--model"])
        .arg(&parent)
        .arg("--flights")
        .arg(&short)
        .arg("--out")
        .arg(&out2)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("short.csv") && e.contains("refused"), "{e}");
}

#[test]
fn the_airframe_physics_table_is_read_and_checked() {
    let p = std::path::Path::new("plane.toml");
    let f = ustar_airframe::AirframeFile::parse(
        p,
        "[params]\nCA_AIRFRAME = 1\n[physics]\nS = 0.18\nmass = 2\n",
    )
    .unwrap();
    assert_eq!(f.physics["S"], 0.18);
    assert_eq!(f.physics["mass"], 2.0);
    let e = ustar_airframe::AirframeFile::parse(
        p,
        "[params]\nCA_AIRFRAME = 1\n[physics]\nS = \"big\"\n",
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("physics.S") && e.contains("expected a number"),
        "{e}"
    );
    // Files without the table still parse, with an empty one.
    let f = ustar_airframe::AirframeFile::parse(p, "[params]\nCA_AIRFRAME = 1\n").unwrap();
    assert!(f.physics.is_empty());
}
