//! The three forward paths (per-window `predict_one`, batched `one_step_flight`,
//! incremental `rollout`) agree with each other on every variant and integrator.

use ustar::model::fixture::{synthetic_flight, write_fixture, FixtureSpec};
use ustar::model::Model;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-10 * b.abs().max(1.0)
}

#[test]
fn batched_and_incremental_paths_match_predict_one() {
    let (x, u, w) = synthetic_flight(50 + 150, 7);
    for v in ["e1", "e2", "e3", "e4", "e5"] {
        for integ in ["euler", "rk4"] {
            let td = tempfile::tempdir().unwrap();
            write_fixture(
                td.path(),
                &FixtureSpec {
                    variant: v.into(),
                    integrator: integ.into(),
                    ..Default::default()
                },
            )
            .unwrap();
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
            // Rollout: step by step with predict_one on the growing buffer.
            let k = 30;
            let r = m.rollout(&x, &u, &w, Some(k));
            assert_eq!(r.mean.len(), k);
            let mut buf = x[..h].to_vec();
            let mut phys = x[h - 1];
            for s in 0..k {
                let t = h - 1 + s;
                let o = m.predict_one(&buf[s..s + h], &u[s..s + h], &w[s..s + h]);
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
