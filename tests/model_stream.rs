//! The streaming predictor (`Model::stream`, used by the live shadow) gives what
//! `predict_one` gives on the window of the last H rows, on every variant and integrator,
//! over a long sequence with a reset in the middle, ψ crossing ±π and positions far from
//! the origin.

use ustar::model::fixture::{synthetic_flight, write_fixture, FixtureSpec};
use ustar::model::{Model, StepOutput};
use ustar_episode::frames::wrap_angle;

/// Relative difference, with a floor of 1e-3 on the reference magnitude (states and
/// derivatives near zero are compared to 1e-15 absolute).
fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-3)
}

fn worst(s: &StepOutput, o: &StepOutput) -> f64 {
    let mut e: f64 = 0.0;
    for j in 0..12 {
        e = e
            .max(rel(s.mean[j], o.mean[j]))
            .max(rel(s.xdot[j], o.xdot[j]));
    }
    assert_eq!(s.logvar.is_some(), o.logvar.is_some());
    assert_eq!(s.gate.is_some(), o.gate.is_some());
    assert_eq!(s.physics_mean.is_some(), o.physics_mean.is_some());
    for (a, b) in s.logvar.iter().flatten().zip(o.logvar.iter().flatten()) {
        e = e.max(rel(*a, *b));
    }
    for (a, b) in s.gate.iter().flatten().zip(o.gate.iter().flatten()) {
        e = e.max(rel(*a, *b));
    }
    for (a, b) in s
        .physics_mean
        .iter()
        .flatten()
        .zip(o.physics_mean.iter().flatten())
    {
        e = e.max(rel(*a, *b));
    }
    e
}

#[test]
fn stream_matches_predict_one_across_a_reset_on_every_variant() {
    let n = 700;
    let reset_at = 333;
    let (mut x, u, w) = synthetic_flight(n, 11);
    // ψ crosses ±π near sample 500 (wrapped dz), and after the reset the aircraft is
    // 30 km from the origin (large positions, small relative ones).
    let c = std::f64::consts::PI - x[500][8] + 1e-3;
    for (i, s) in x.iter_mut().enumerate() {
        s[8] = wrap_angle(s[8] + c);
        if i >= reset_at {
            s[9] += 30_000.0;
            s[10] -= 12_000.0;
        }
    }
    assert!(
        (1..n).any(|i| (x[i][8] - x[i - 1][8]).abs() > 6.0),
        "ψ must wrap in the test data"
    );
    let variants = [
        "e1",
        "e2",
        "e3",
        "e4",
        "e5",
        "e6",
        "e7",
        "e8",
        "e5+innovation",
        "e5+innovation+hold",
        "e5+innovation+context+hold",
    ];
    for v in variants {
        for integ in ["euler", "rk4"] {
            for hidden in [16, 20] {
                let td = tempfile::tempdir().unwrap();
                let spec = FixtureSpec {
                    variant: v.split('+').next().unwrap().into(),
                    integrator: integ.into(),
                    hidden,
                    seed: 3,
                    innovation: v.contains("+innovation"),
                    innovation_hold: v.ends_with("+hold"),
                    innovation_context: v.contains("+context"),
                    ..Default::default()
                };
                write_fixture(td.path(), &spec).unwrap();
                let m = Model::load(td.path()).unwrap();
                let h = m.history();
                let mut s = m.stream();
                let (mut start, mut checked, mut err) = (0, 0, 0.0f64);
                for i in 0..n {
                    if i == reset_at {
                        s.reset();
                        start = i;
                    }
                    s.push(&x[i], &u[i], &w[i]);
                    let got = s.predict();
                    if i + 1 - start < h {
                        assert!(
                            got.is_none(),
                            "{v}/{integ}/{hidden}: prediction before H rows (row {i})"
                        );
                        assert!(!s.is_warm());
                        continue;
                    }
                    let got = got.expect("warm stream predicts");
                    let want =
                        m.predict_one(&x[i + 1 - h..=i], &u[i + 1 - h..=i], &w[i + 1 - h..=i]);
                    let e = worst(&got, &want);
                    assert!(e <= 1e-12, "{v}/{integ}/hidden {hidden} row {i}: relative difference {e:e}\n{got:?}\n{want:?}");
                    err = err.max(e);
                    checked += 1;
                }
                assert_eq!(checked, (reset_at - (h - 1)) + (n - reset_at - (h - 1)));
                eprintln!("{v}/{integ}/hidden {hidden}: {checked} windows, worst relative difference {err:e}");
            }
        }
    }
}
