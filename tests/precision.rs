//! `ustar replay --precision f32` against the float64 reference on the bundled flights
//! (data/samples): every one-step metric of the pool within 1e-4 relative, and the
//! float32 run really differs from the float64 one (so the precision switch is live).

use std::path::{Path, PathBuf};

use ustar::metrics::OneStepAcc;
use ustar::model::{Model, Precision};
use ustar::replay::{read_inputs, replay_flight, ReplayOptions};

fn pool(model: &Model, samples: &Path) -> (OneStepAcc, Vec<[f64; 6]>) {
    let inputs = read_inputs(&[samples.to_path_buf()], model.history() + 1).expect("samples");
    assert!(inputs.flights.len() >= 4, "the bundled flights");
    let opts = ReplayOptions {
        rollout: false,
        keep_traces: false,
        ..Default::default()
    };
    let mut acc = OneStepAcc::default();
    let mut gates = Vec::new();
    for f in &inputs.flights {
        let r = replay_flight(model, f, &opts);
        acc.merge(&r.one_step);
        gates.extend(r.gate_mean);
    }
    (acc, gates)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

#[test]
fn f32_replay_metrics_match_f64() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let samples = root.join("data/samples");
    for name in ["e5-default", "e2-gru"] {
        let dir: PathBuf = root.join("models").join(name);
        let m64 = Model::load(&dir).unwrap();
        assert_eq!(m64.precision(), Precision::F64, "float64 is the default");
        let m32 = m64.clone().with_precision(Precision::F32);
        let (a, ga) = pool(&m64, &samples);
        let (b, gb) = pool(&m32, &samples);
        let mut worst: f64 = 0.0;
        let mut differs = false;
        let mut check = |what: &str, x: Option<f64>, y: Option<f64>| {
            let (x, y) = (x.expect(what), y.expect(what));
            let e = rel(y, x);
            differs |= x != y;
            worst = worst.max(e);
            assert!(
                e <= 1e-4,
                "{name} {what}: f32 {y} vs f64 {x} (relative {e:e})"
            );
        };
        for (j, (x, y)) in a
            .model
            .per_state()
            .iter()
            .zip(b.model.per_state())
            .enumerate()
        {
            check(&format!("one-step RMSE state {j}"), *x, y);
        }
        for (j, (x, y)) in a
            .derivative
            .per_state()
            .iter()
            .zip(b.derivative.per_state())
            .enumerate()
        {
            check(&format!("derivative RMSE state {j}"), *x, y);
        }
        if let (Some(ua), Some(ub)) = (&a.uncertainty, &b.uncertainty) {
            let (ua, ub) = (ua.summary(), ub.summary());
            check("NLL", ua.nll, ub.nll);
            check("MPIW95", ua.mpiw95, ub.mpiw95);
            check(
                "interval score 95",
                ua.interval_score95,
                ub.interval_score95,
            );
            check("PICP95", ua.picp95, ub.picp95);
        }
        for (x, y) in ga.iter().zip(&gb) {
            for j in 0..6 {
                check("mean gate", Some(x[j]), Some(y[j]));
            }
        }
        assert_eq!(
            a.persistence, b.persistence,
            "Persistence does not depend on the model"
        );
        assert!(
            differs,
            "{name}: f32 gave exactly the f64 metrics: is the switch live?"
        );
        println!("{name}: worst relative difference f32 vs f64 {worst:.3e}");
    }
}
