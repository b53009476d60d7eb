//! The diagnostics of `ustar replay` (src/diagnose): the noise floor recovers a known σ,
//! the training envelope names airspeed on the bundled PX4 SITL flight and finds the
//! id_test flights inside, the gate table exists for all six channels on an ood_wind
//! flight, and withholding the wind changes the physics-only one-step error but not
//! Persistence's, with the same seed giving the same bytes.

use std::path::{Path, PathBuf};

use ustar::diagnose::noise::NoiseAcc;
use ustar::diagnose::wind::{self, WindPerturbation};
use ustar::diagnose::{diagnose, DiagnoseReport};
use ustar::model::Model;
use ustar::replay::{read_inputs, replay, Inputs, ReplayOptions};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn model() -> Model {
    Model::load(&root().join("models/e5-default")).expect("load models/e5-default")
}

fn inputs(m: &Model, files: &[&str]) -> Inputs {
    let p: Vec<PathBuf> = files
        .iter()
        .map(|f| root().join("data/samples").join(f))
        .collect();
    read_inputs(&p, m.history() + 1).expect("read samples")
}

fn run(m: &Model, inp: &Inputs) -> DiagnoseReport {
    let opts = ReplayOptions {
        rollout: false,
        keep_traces: true,
        ..Default::default()
    };
    let r = replay(m, inp, &opts, &|_| {});
    diagnose(m, inp, &r)
}

/// splitmix64 normal draws (seeded) for the synthetic series.
fn normals(seed: u64, n: usize) -> Vec<f64> {
    let mut s = seed;
    let mut next = move || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| {
            let (a, b) = (1.0 - next(), next());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        })
        .collect()
}

#[test]
fn noise_floor_recovers_a_known_sigma_within_ten_percent() {
    // Smooth signals (a few sines at flight-like rates and amplitudes, sampled at 50 Hz)
    // plus white noise of a different σ per state.
    let n = 6000;
    let dt = 0.02;
    let sigma: [f64; 12] = std::array::from_fn(|j| 0.002 * (j as f64 + 1.0));
    let noise: Vec<Vec<f64>> = (0..12).map(|j| normals(100 + j as u64, n)).collect();
    let x: Vec<[f64; 12]> = (0..n)
        .map(|t| {
            let tt = t as f64 * dt;
            std::array::from_fn(|j| {
                let a = 0.5 + 0.1 * j as f64;
                let s = if (6..9).contains(&j) {
                    0.3 * (0.2 * tt + j as f64).sin()
                } else {
                    a * (0.3 * tt).sin() + 0.2 * a * (1.1 * tt + j as f64).cos()
                };
                s + sigma[j] * noise[j][t]
            })
        })
        .collect();
    let acc = NoiseAcc::of_flight(&x);
    let est = acc.sigmas();
    assert!(
        acc.white().iter().all(|w| *w == Some(true)),
        "{:?}",
        acc.white()
    );
    for j in 0..12 {
        let e = est[j].expect("estimate");
        assert!(
            (e / sigma[j] - 1.0).abs() < 0.10,
            "state {j}: estimated {e}, true {}",
            sigma[j]
        );
    }
}

#[test]
fn a_rough_signal_without_noise_is_not_called_white() {
    // White acceleration integrated twice (turbulence-like rates): no measurement noise;
    // first and second differences disagree, so the floor is not credited to noise.
    let a = normals(5, 6000);
    let (mut v, mut y) = (0.0, 0.0);
    let x: Vec<[f64; 12]> = a
        .iter()
        .map(|e| {
            v += 0.01 * e;
            y += v;
            [y; 12]
        })
        .collect();
    let acc = NoiseAcc::of_flight(&x);
    assert!(
        acc.white()[3] == Some(false),
        "{:?} {:?}",
        acc.sigmas(),
        acc.sigmas_second()
    );
}

#[test]
fn envelope_names_airspeed_on_the_px4_sitl_flight() {
    let m = model();
    let inp = inputs(&m, &["px4_sitl_mission_03_windpatch.csv"]);
    let d = run(&m, &inp);
    let e = d.flights[0]
        .envelope
        .as_ref()
        .expect("card has an envelope");
    let f = e.finding.as_deref().expect("a finding");
    assert!(f.contains("airspeed"), "{f}");
    assert!(f.contains("% of samples outside"), "{f}");
    let a = e
        .quantities
        .iter()
        .find(|q| q.name == "airspeed")
        .expect("airspeed");
    assert!(a.outside_fraction.unwrap() > 0.99, "{a:?}");
    assert!(a.flight.unwrap()[1] < a.trained[0], "{a:?}");
    // The finding leads the ranked findings, and a noise floor exists for all twelve states.
    assert_eq!(d.findings[0].kind, "envelope");
    assert!(d.flights[0].noise_floor.sigma.0.iter().all(|s| s.is_some()));
}

/// Every id_test flight: `USTAR_ID_TEST_DATA` (scripts/test.sh generates all ten with
/// `ustar-train datagen --preset id_test`), else the two bundled ones.
#[test]
fn id_test_flights_lie_inside_the_envelope() {
    let m = model();
    let inp = match std::env::var_os("USTAR_ID_TEST_DATA") {
        Some(p) => read_inputs(&[PathBuf::from(p)], m.history() + 1).expect("read id_test"),
        None => {
            eprintln!("USTAR_ID_TEST_DATA unset: the two bundled id_test flights only");
            inputs(&m, &["sim_id_test_48.csv", "sim_id_test_49.csv"])
        }
    };
    let d = run(&m, &inp);
    if std::env::var_os("USTAR_ID_TEST_DATA").is_some() {
        assert_eq!(d.flights.len(), 10, "id_test has ten flights");
    }
    for (k, fl) in d.flights.iter().chain([&d.pooled]).enumerate() {
        let e = fl.envelope.as_ref().expect("envelope");
        assert_eq!(e.quantities.len(), 20);
        for q in &e.quantities {
            let f = q.outside_fraction.expect("windows");
            assert!(
                f < 0.02,
                "flight {k}: {} outside the trained min–max on {:.2} %",
                q.name,
                f * 100.0
            );
        }
    }
}

#[test]
fn gate_table_has_all_six_channels_on_ood_wind() {
    let m = model();
    let inp = inputs(&m, &["sim_ood_wind_58.csv"]);
    let d = run(&m, &inp);
    let g = d.pooled.gate.as_ref().expect("e5 has a gate");
    let names: Vec<&str> = g.channels.iter().map(|c| c.channel).collect();
    assert_eq!(names, ["u", "v", "w", "p", "q", "r"]);
    for c in &g.channels {
        assert!(c.min <= c.mean && c.mean <= c.max, "{c:?}");
        assert!(c.spearman_wind.is_some_and(|r| r.abs() <= 1.0), "{c:?}");
        assert!(c.spearman_physics_mismatch.is_some(), "{c:?}");
        assert!(c.high_minus_low_wind.is_some(), "{c:?}");
    }
}

fn sweep_json(m: &Model, inp: &Inputs, seed: u64) -> String {
    let runs = [
        ("zero", 1.0, WindPerturbation::parse("zero").unwrap()),
        ("noise", 1.0, WindPerturbation::parse("noise=1").unwrap()),
    ];
    let (f, p) = wind::run(m, inp, &runs, false, seed);
    serde_json::to_string(&(f, p)).unwrap()
}

#[test]
fn withheld_wind_moves_physics_only_not_persistence_and_is_seeded() {
    let m = model();
    let inp = inputs(&m, &["sim_ood_wind_58.csv"]);
    let runs = [("zero", 1.0, WindPerturbation::parse("zero").unwrap())];
    let (_, p) = wind::run(&m, &inp, &runs, false, 42);
    assert_eq!(p.rows.len(), 2);
    let (rec, zero) = (&p.rows[0].metrics, &p.rows[1].metrics);
    assert_eq!(p.rows[0].kind, "recorded");
    assert_eq!(rec.one_step_persistence, zero.one_step_persistence);
    let (a, b) = (
        rec.one_step_physics.unwrap().body_velocity.unwrap(),
        zero.one_step_physics.unwrap().body_velocity.unwrap(),
    );
    assert!(
        (a - b).abs() > 1e-3 * a,
        "physics-only body velocity {a} vs {b}"
    );
    let a = sweep_json(&m, &inp, 7);
    assert_eq!(a, sweep_json(&m, &inp, 7));
    assert_ne!(a, sweep_json(&m, &inp, 8));
}

#[test]
fn diagnostics_need_no_envelope() {
    // A card without `envelope` (format version 1) still gives the other sections.
    let dir = tempfile::tempdir().unwrap();
    let src = root().join("models/e5-default");
    for f in ["model.safetensors", "golden.safetensors"] {
        std::fs::copy(src.join(f), dir.path().join(f)).unwrap();
    }
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("model.json")).unwrap()).unwrap();
    card.as_object_mut().unwrap().remove("envelope");
    card["format_version"] = serde_json::json!(1);
    std::fs::write(dir.path().join("model.json"), card.to_string()).unwrap();
    let m = Model::load(Path::new(dir.path())).expect("a version 1 card loads");
    let inp = inputs(&m, &["sim_id_test_48.csv"]);
    let d = run(&m, &inp);
    assert!(d.pooled.envelope.is_none());
    assert!(d.pooled.gate.is_some());
}
