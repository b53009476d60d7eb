//! Identification samples: the recorded accelerations of a flight (smoothed forward
//! differences of the body velocity and rates) beside the state, controls and wind they
//! belong to, and the aerodynamic quantities of the compact prior at each sample.

use ustar_episode::Episode;

/// One airborne sample: state, controls and wind of row k, and the measured
/// `[u̇, v̇, ẇ, ṗ, q̇, ṙ]` over row k to row k + 1 (smoothed).
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// State `[u, v, w, p, q, r, phi, theta, psi, pn, pe, pd]`.
    pub x: [f64; 12],
    /// Controls `[elevator, aileron, rudder, throttle]`.
    pub u: [f64; 4],
    /// NED wind, m/s.
    pub w: [f64; 3],
    /// Measured body and angular accelerations (m/s², rad/s²).
    pub a: [f64; 6],
}

/// Samples of one episode. `smooth` (odd, >= 1) is the width in samples of the centred
/// moving average applied to the forward differences `(x[k+1] - x[k]) / dt`: the one-step
/// derivative the model's Euler step has to reproduce, with its noise averaged. Rows whose
/// air-relative speed is below `min_airspeed` (m/s) or whose values are not finite are
/// left out. Returns an empty list for an episode shorter than `smooth + 1` rows.
pub fn samples(ep: &Episode, smooth: usize, min_airspeed: f64) -> Vec<Sample> {
    let n = ep.len();
    if n < smooth + 1 || smooth == 0 {
        return Vec::new();
    }
    // Forward differences d[k], k in 0..n-1.
    let d: Vec<[f64; 6]> = (0..n - 1)
        .map(|k| {
            let dt = ep.t[k + 1] - ep.t[k];
            std::array::from_fn(|i| (ep.state[k + 1][i] - ep.state[k][i]) / dt)
        })
        .collect();
    let h = smooth / 2;
    let mut out = Vec::new();
    if d.len() < 2 * h + 1 {
        return out;
    }
    for k in h..d.len() - h {
        let mut a = [0.0; 6];
        for dk in &d[k - h..=k + h] {
            for i in 0..6 {
                a[i] += dk[i];
            }
        }
        for v in &mut a {
            *v /= (2 * h + 1) as f64;
        }
        let s = Sample {
            x: ep.state[k],
            u: ep.controls[k],
            w: ep.wind[k],
            a,
        };
        let finite =
            s.x.iter()
                .chain(&s.u)
                .chain(&s.w)
                .chain(&s.a)
                .all(|v| v.is_finite());
        if finite && Aero::airspeed(&s) >= min_airspeed {
            out.push(s);
        }
    }
    out
}

/// The prior's aerodynamic quantities at one sample (docs/checkpoint-format.md, f6dof).
#[derive(Debug, Clone, Copy)]
pub struct Aero {
    /// Airspeed, floored at 1 m/s as the prior does.
    pub va: f64,
    /// Angle of attack, rad.
    pub alpha: f64,
    /// Sideslip, rad.
    pub beta: f64,
    /// Dynamic pressure times wing area, N.
    pub qs: f64,
    /// Non-dimensional rates `p b / 2Va`, `q c / 2Va`, `r b / 2Va`.
    pub ph: f64,
    /// See `ph`.
    pub qh: f64,
    /// See `ph`.
    pub rh: f64,
    /// Surface deflections (rad) from the commands and the limits.
    pub de: f64,
    /// See `de`.
    pub da: f64,
    /// See `de`.
    pub dr: f64,
    /// Throttle command.
    pub thr: f64,
}

/// The fixed values the aerodynamic quantities need.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    /// Wing area, m².
    pub s: f64,
    /// Span, m.
    pub b: f64,
    /// Mean chord, m.
    pub c: f64,
    /// Air density, kg/m³.
    pub rho: f64,
    /// Surface limits (rad) `[pos, neg]` of elevator, aileron, rudder.
    pub limits: [[f64; 2]; 3],
}

impl Aero {
    /// Body-axis air-relative velocity `v - R^T w`.
    fn relative(s: &Sample) -> [f64; 3] {
        let rm = crate::model::physics::dcm(s.x[6], s.x[7], s.x[8]);
        let w = s.w;
        std::array::from_fn(|i| s.x[i] - (rm[0][i] * w[0] + rm[1][i] * w[1] + rm[2][i] * w[2]))
    }

    /// Air-relative speed (not floored).
    pub fn airspeed(s: &Sample) -> f64 {
        let v = Self::relative(s);
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }

    /// The quantities at sample `s`, exactly as the prior computes them.
    pub fn at(s: &Sample, g: &Geometry) -> Aero {
        let [ur, vr, wr] = Self::relative(s);
        let va = (ur * ur + vr * vr + wr * wr).sqrt().max(1.0);
        let surf = |cmd: f64, lim: [f64; 2]| {
            if cmd >= 0.0 {
                cmd * lim[0]
            } else {
                cmd * lim[1]
            }
        };
        Aero {
            va,
            alpha: wr.atan2(ur),
            beta: (vr / va).clamp(-1.0, 1.0).asin(),
            qs: 0.5 * g.rho * va * va * g.s,
            ph: s.x[3] * g.b / (2.0 * va),
            qh: s.x[4] * g.c / (2.0 * va),
            rh: s.x[5] * g.b / (2.0 * va),
            de: surf(s.u[0], g.limits[0]),
            da: surf(s.u[1], g.limits[1]),
            dr: surf(s.u[2], g.limits[2]),
            thr: s.u[3],
        }
    }
}
