//! `--precision f32` in the recursive rollout (the batch-1 GRU, `gru_one`): on the bundled
//! flights every rollout metric of the model (horizon RMSE, whole-flight RMSE per group,
//! the normalised curve) is within 1e-4 relative of the float64 run, and the float32 run
//! really differs from it (so the rollout follows the switch).

use std::path::Path;

use ustar::metrics::RolloutSummary;
use ustar::model::{Model, Precision};
use ustar::replay::{read_inputs, replay_flight, ReplayOptions};

fn summaries(model: &Model, samples: &Path) -> Vec<RolloutSummary> {
    let inputs = read_inputs(&[samples.to_path_buf()], model.history() + 1).expect("samples");
    assert!(inputs.flights.len() >= 4, "the bundled flights");
    let opts = ReplayOptions {
        rollout: true,
        keep_traces: false,
        ..Default::default()
    };
    inputs
        .flights
        .iter()
        .map(|f| {
            replay_flight(model, f, &opts)
                .rollout
                .expect("rollout requested")
                .model
                .summary()
        })
        .collect()
}

/// The numbers of a summary, in a fixed order.
fn numbers(s: &RolloutSummary) -> Vec<Option<f64>> {
    let g = &s.whole_flight;
    let mut v: Vec<Option<f64>> = s.horizons.0.to_vec();
    v.extend([
        g.all,
        g.body_velocity,
        g.angular_rate,
        g.attitude,
        g.position,
        s.position_rmse,
    ]);
    v.extend(s.normalised_curve.iter().map(|p| Some(p[1])));
    v
}

#[test]
fn f32_rollout_metrics_match_f64() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let m64 = Model::load(&root.join("models/e5-default")).unwrap();
    let m32 = m64.clone().with_precision(Precision::F32);
    let samples = root.join("data/samples");
    let (a, b) = (summaries(&m64, &samples), summaries(&m32, &samples));
    let (mut worst, mut differs, mut compared) = (0.0f64, false, 0);
    for (i, (sa, sb)) in a.iter().zip(&b).enumerate() {
        assert_eq!(sa.diverged_at_step, sb.diverged_at_step, "flight {i}");
        let (na, nb) = (numbers(sa), numbers(sb));
        assert_eq!(na.len(), nb.len(), "flight {i}: curve lengths");
        for (j, (x, y)) in na.iter().zip(&nb).enumerate() {
            assert_eq!(x.is_some(), y.is_some(), "flight {i} value {j}");
            let (Some(x), Some(y)) = (x, y) else { continue };
            let e = (x - y).abs() / x.abs().max(1e-12);
            assert!(
                e <= 1e-4,
                "flight {i} value {j}: f32 {y} vs f64 {x} ({e:e})"
            );
            worst = worst.max(e);
            differs |= x != y;
            compared += 1;
        }
    }
    assert!(compared > 50, "only {compared} rollout figures compared");
    assert!(
        differs,
        "f32 gave exactly the f64 rollout: is the switch live?"
    );
    println!("rollout f32 vs f64: worst relative difference {worst:.3e} over {compared} figures");
}
