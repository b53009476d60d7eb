//! The three forward paths (per-window `predict_one`, batched `one_step_flight`,
//! incremental `rollout`) agree with each other on every variant and integrator, with and
//! without the innovation inputs, their hold and their context.

use ustar::model::fixture::{synthetic_flight, write_fixture, FixtureSpec};
use ustar::model::Model;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-10 * b.abs().max(1.0)
}

#[test]
fn batched_and_incremental_paths_match_predict_one() {
    let (x, u, w) = synthetic_flight(50 + 150, 7);
    let variants = [
        ("e1", false, false, false),
        ("e2", false, false, false),
        ("e3", false, false, false),
        ("e4", false, false, false),
        ("e5", false, false, false),
        ("e3", true, false, false),
        ("e4", true, false, false),
        ("e5", true, false, false),
        ("e3", true, true, false),
        ("e5", true, true, false),
        ("e5", true, false, true),
        ("e3", true, true, true),
        ("e5", true, true, true),
    ];
    for (v, innovation, innovation_hold, innovation_context) in variants {
        for integ in ["euler", "rk4"] {
            let td = tempfile::tempdir().unwrap();
            write_fixture(
                td.path(),
                &FixtureSpec {
                    variant: v.into(),
                    integrator: integ.into(),
                    innovation,
                    innovation_hold,
                    innovation_context,
                    ..Default::default()
                },
            )
            .unwrap();
            let v = if innovation_context {
                format!(
                    "{v}+innovation+context{}",
                    if innovation_hold { "+hold" } else { "" }
                )
            } else if innovation_hold {
                format!("{v}+innovation+hold")
            } else if innovation {
                format!("{v}+innovation")
            } else {
                v.to_string()
            };
            let m = Model::load(td.path()).unwrap();
            let h = m.history();
            let flight = m.one_step_flight(&x, &u, &w);
            assert_eq!(flight.mean.len(), x.len() - h);
            for i in [0, 1, 63, 64, 65, 149] {
                let t = h - 1 + i;
                let o = m.predict_one(&x[t + 1 - h..=t], &u[t + 1 - h..=t], &w[t + 1 - h..=t]);
                for j in 0..12 {
                    assert!(
                        close(flight.mean[i][j], o.mean[j]),
                        "{v}/{integ} window {i} mean[{j}]: {} vs {}",
                        flight.mean[i][j],
                        o.mean[j]
                    );
                    assert!(
                        close(flight.xdot[i][j], o.xdot[j]),
                        "{v}/{integ} window {i} xdot[{j}]"
                    );
                    if let Some(l) = o.logvar {
                        assert!(close(flight.logvar.as_ref().unwrap()[i][j], l[j]));
                    }
                    if let Some(p) = o.physics_mean {
                        assert!(close(flight.physics_mean.as_ref().unwrap()[i][j], p[j]));
                    }
                }
                assert!(o.mean.iter().all(|v| v.is_finite()));
            }
            // Rollout: step by step with predict_one on the growing buffer; with the
            // innovation inputs, whose predicted samples carry none (or the context), with
            // the stream fed the predictions as predicted rows.
            let k = 30;
            let r = m.rollout(&x, &u, &w, Some(k));
            assert_eq!(r.mean.len(), k);
            let mut buf = x[..h].to_vec();
            let mut phys = x[h - 1];
            let mut sp = m.stream();
            for t in 0..h {
                sp.push(&x[t], &u[t], &w[t]);
            }
            for s in 0..k {
                let t = h - 1 + s;
                let o = if innovation {
                    let o = sp.predict().unwrap();
                    sp.push_predicted(&o.mean, &u[t + 1], &w[t + 1]);
                    o
                } else {
                    m.predict_one(&buf[s..s + h], &u[s..s + h], &w[s..s + h])
                };
                buf.push(o.mean);
                for j in 0..12 {
                    assert!(
                        close(r.mean[s][j], o.mean[j]),
                        "{v}/{integ} rollout step {s} [{j}]: {} vs {}",
                        r.mean[s][j],
                        o.mean[j]
                    );
                }
                if let Some(pm) = &r.physics_mean {
                    phys = m.physics_step(&phys, &u[t], &w[t]).unwrap();
                    assert_eq!(pm[s], phys);
                }
            }
        }
    }
}

#[test]
fn short_flight_gives_no_windows() {
    let td = tempfile::tempdir().unwrap();
    write_fixture(td.path(), &FixtureSpec::default()).unwrap();
    let m = Model::load(td.path()).unwrap();
    let (x, u, w) = synthetic_flight(50, 1);
    assert!(m.one_step_flight(&x, &u, &w).mean.is_empty());
    assert!(m.rollout(&x, &u, &w, None).mean.is_empty());
}

/// A rollout's predicted samples carry no innovation inputs: with them, the rollout is
/// not what predict_one gives on the buffer of predictions (which takes every sample for
/// recorded), and the stream matches predict_one only while every row is recorded; with
/// and without the held innovation.
#[test]
fn predictions_carry_no_innovation() {
    for innovation_hold in [false, true] {
        predictions_carry_no_innovation_with(innovation_hold);
    }
}

fn predictions_carry_no_innovation_with(innovation_hold: bool) {
    let (x, u, w) = synthetic_flight(50 + 40, 7);
    let td = tempfile::tempdir().unwrap();
    write_fixture(
        td.path(),
        &FixtureSpec {
            innovation: true,
            innovation_hold,
            ..Default::default()
        },
    )
    .unwrap();
    let m = Model::load(td.path()).unwrap();
    let h = m.history();
    let r = m.rollout(&x, &u, &w, Some(5));
    let mut buf = x[..h].to_vec();
    buf.extend_from_slice(&r.mean[..4]);
    let o = m.predict_one(&buf[4..4 + h], &u[4..4 + h], &w[4..4 + h]);
    let d = (0..6)
        .map(|j| (o.mean[j] - r.mean[4][j]).abs())
        .fold(0.0, f64::max);
    assert!(
        d > 1e-9,
        "the rollout's step 5 must differ from predict_one's: {d:e}"
    );
    let mut sp = m.stream();
    for t in 0..h + 4 {
        sp.push(&buf[t], &u[t], &w[t]);
    }
    let s = sp.predict().unwrap();
    for j in 0..12 {
        assert!(close(s.mean[j], o.mean[j]), "stream of recorded rows [{j}]");
    }
}

/// With `architecture.innovation_context` a rollout's predictions carry the warm start's
/// mean innovation: the rollout differs from the same weights without it from its second
/// step on (the first window is all recorded); with and without the hold.
#[test]
fn predictions_carry_the_warm_context() {
    for innovation_hold in [false, true] {
        let (x, u, w) = synthetic_flight(50 + 40, 7);
        let rollouts: Vec<Vec<[f64; 12]>> = [false, true]
            .into_iter()
            .map(|innovation_context| {
                let td = tempfile::tempdir().unwrap();
                write_fixture(
                    td.path(),
                    &FixtureSpec {
                        innovation: true,
                        innovation_hold,
                        innovation_context,
                        ..Default::default()
                    },
                )
                .unwrap();
                Model::load(td.path())
                    .unwrap()
                    .rollout(&x, &u, &w, Some(5))
                    .mean
            })
            .collect();
        assert_eq!(rollouts[0][0], rollouts[1][0], "step 1 is all recorded");
        let d = (0..6)
            .map(|j| (rollouts[0][1][j] - rollouts[1][1][j]).abs())
            .fold(0.0, f64::max);
        assert!(
            d > 1e-9,
            "hold {innovation_hold}: step 2 must carry the context: {d:e}"
        );
    }
}
