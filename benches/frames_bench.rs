//! The frame and rotation calls of the importer's and the rollout's hot paths, timed in
//! one run: the nalgebra versions in `ustar_episode::frames` against the hand-written
//! functions they replaced (kept here only, as the peer), and `Physics::f6dof` (its
//! rigid-body equations in nalgebra) against the hand-written prior it replaced. Prints ns per call, the ratio new / old and the
//! 1-minute load average; ratios taken under load (above 0.5) are marked.
//!
//! Run: `cargo bench --bench frames_bench` (about ten seconds).

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;
use ustar::model::fixture::nominal_c172;
use ustar::model::physics::Physics;
use ustar_episode::frames;

/// The hand-written functions `frames.rs` had before nalgebra, verbatim (`quat_to_euler`
/// is still hand-written there and is timed against nalgebra's `euler_angles`).
mod old {
    use std::f64::consts::PI;

    pub fn wrap_angle(a: f64) -> f64 {
        let w = a.sin().atan2(a.cos());
        if w <= -PI {
            w + 2.0 * PI
        } else {
            w
        }
    }

    pub fn dcm_body_to_ned(phi: f64, theta: f64, psi: f64) -> [[f64; 3]; 3] {
        let (sf, cf) = phi.sin_cos();
        let (st, ct) = theta.sin_cos();
        let (sp, cp) = psi.sin_cos();
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    }

    pub fn body_to_ned(v: [f64; 3], euler: [f64; 3]) -> [f64; 3] {
        let r = dcm_body_to_ned(euler[0], euler[1], euler[2]);
        [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
        ]
    }

    pub fn ned_to_body(v: [f64; 3], euler: [f64; 3]) -> [f64; 3] {
        let r = dcm_body_to_ned(euler[0], euler[1], euler[2]);
        [
            r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
            r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
            r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
        ]
    }

    pub fn quat_normalize(q: [f64; 4]) -> Option<[f64; 4]> {
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if !n.is_finite() || n < 1e-9 {
            return None;
        }
        Some([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
    }

    pub fn euler_to_quat(e: [f64; 3]) -> [f64; 4] {
        let (sr, cr) = (e[0] * 0.5).sin_cos();
        let (sp, cp) = (e[1] * 0.5).sin_cos();
        let (sy, cy) = (e[2] * 0.5).sin_cos();
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    }

    pub fn quat_slerp(q0: [f64; 4], q1: [f64; 4], s: f64) -> [f64; 4] {
        let mut dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3];
        let mut b = q1;
        if dot < 0.0 {
            dot = -dot;
            b = [-q1[0], -q1[1], -q1[2], -q1[3]];
        }
        let (k0, k1) = if dot > 0.9995 {
            (1.0 - s, s)
        } else {
            let th = dot.clamp(-1.0, 1.0).acos();
            let sth = th.sin();
            (((1.0 - s) * th).sin() / sth, (s * th).sin() / sth)
        };
        let q = [
            k0 * q0[0] + k1 * b[0],
            k0 * q0[1] + k1 * b[1],
            k0 * q0[2] + k1 * b[2],
            k0 * q0[3] + k1 * b[3],
        ];
        quat_normalize(q).unwrap_or(q0)
    }
}

/// `Physics::f6dof` as physics.rs had it before nalgebra (hand-written rigid-body
/// equations, the DCM of the hand-written `dcm_body_to_ned`), verbatim.
#[derive(Debug, Clone)]
struct HandPrior {
    mass: f64,
    // J and J^-1 (x-z block plus Iyy).
    j: [[f64; 3]; 3],
    jinv: [[f64; 3]; 3],
    s: f64,
    b: f64,
    c: f64,
    rho: f64,
    g: f64,
    cl0: f64,
    cla: f64,
    clq: f64,
    clde: f64,
    cd0: f64,
    cdk: f64,
    cyb: f64,
    cydr: f64,
    clb: f64,
    clp: f64,
    clr: f64,
    clda: f64,
    cldr: f64,
    cm0: f64,
    cma: f64,
    cmq: f64,
    cmde: f64,
    cnb: f64,
    cnp: f64,
    cnr: f64,
    cnda: f64,
    cndr: f64,
    t0: f64,
    t1: f64,
    de: [f64; 2],
    da: [f64; 2],
    dr: [f64; 2],
    /// `exp(log_scales)`: lift, drag, side, thrust, roll, pitch, yaw.
    lambda: [f64; 7],
}

impl HandPrior {
    fn new(nominal: &BTreeMap<String, f64>, log_scales: [f64; 7]) -> HandPrior {
        let n = |k: &str| nominal[k];
        let (ixx, iyy, izz, ixz) = (n("Ixx"), n("Iyy"), n("Izz"), n("Ixz"));
        let det = ixx * izz - ixz * ixz;
        let j = [[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]];
        let jinv = [
            [izz / det, 0.0, ixz / det],
            [0.0, 1.0 / iyy, 0.0],
            [ixz / det, 0.0, ixx / det],
        ];
        HandPrior {
            mass: n("mass"),
            j,
            jinv,
            s: n("S"),
            b: n("b"),
            c: n("c"),
            rho: n("rho"),
            g: n("g"),
            cl0: n("CL0"),
            cla: n("CLa"),
            clq: n("CLq"),
            clde: n("CLde"),
            cd0: n("CD0"),
            cdk: n("CDk"),
            cyb: n("CYb"),
            cydr: n("CYdr"),
            clb: n("Clb"),
            clp: n("Clp"),
            clr: n("Clr"),
            clda: n("Clda"),
            cldr: n("Cldr"),
            cm0: n("Cm0"),
            cma: n("Cma"),
            cmq: n("Cmq"),
            cmde: n("Cmde"),
            cnb: n("Cnb"),
            cnp: n("Cnp"),
            cnr: n("Cnr"),
            cnda: n("Cnda"),
            cndr: n("Cndr"),
            t0: n("T0"),
            t1: n("T1"),
            de: [n("de_max_pos"), n("de_max_neg")],
            da: [n("da_max_pos"), n("da_max_neg")],
            dr: [n("dr_max_pos"), n("dr_max_neg")],
            lambda: log_scales.map(f64::exp),
        }
    }

    fn f6dof(&self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) -> [f64; 6] {
        let surf = |cmd: f64, lim: [f64; 2]| {
            if cmd >= 0.0 {
                cmd * lim[0]
            } else {
                cmd * lim[1]
            }
        };
        let de = surf(u[0], self.de);
        let da = surf(u[1], self.da);
        let dr = surf(u[2], self.dr);
        let dt = u[3];
        let (uu, vv, ww, p, q, r) = (x[0], x[1], x[2], x[3], x[4], x[5]);
        let (phi, theta, psi) = (x[6], x[7], x[8]);
        let rm = old::dcm_body_to_ned(phi, theta, psi);
        // R^T w_ned: body components of the wind.
        let wb = [
            rm[0][0] * w[0] + rm[1][0] * w[1] + rm[2][0] * w[2],
            rm[0][1] * w[0] + rm[1][1] * w[1] + rm[2][1] * w[2],
            rm[0][2] * w[0] + rm[1][2] * w[1] + rm[2][2] * w[2],
        ];
        let (ur, vr, wr) = (uu - wb[0], vv - wb[1], ww - wb[2]);
        let va = (ur * ur + vr * vr + wr * wr).sqrt().max(1.0);
        let alpha = wr.atan2(ur);
        let beta = (vr / va).clamp(-1.0, 1.0).asin();
        let qbar = 0.5 * self.rho * va * va;
        let ph = p * self.b / (2.0 * va);
        let qh = q * self.c / (2.0 * va);
        let rh = r * self.b / (2.0 * va);
        let l = &self.lambda;
        let cln = self.cl0 + self.cla * alpha + self.clq * qh + self.clde * de;
        let cl = l[0] * cln;
        let cd = l[1] * (self.cd0 + self.cdk * cln * cln);
        let cy = l[2] * (self.cyb * beta + self.cydr * dr);
        let croll = l[4]
            * (self.clb * beta + self.clp * ph + self.clr * rh + self.clda * da + self.cldr * dr);
        let cm = l[5] * (self.cm0 + self.cma * alpha + self.cmq * qh + self.cmde * de);
        let cn = l[6]
            * (self.cnb * beta + self.cnp * ph + self.cnr * rh + self.cnda * da + self.cndr * dr);
        let thrust = l[3] * dt * (self.t0 + self.t1 * va);
        let (sa, ca) = alpha.sin_cos();
        let qs = qbar * self.s;
        let fx = qs * (cl * sa - cd * ca) + thrust;
        let fy = qs * cy;
        let fz = qs * (-cl * ca - cd * sa);
        let mom = [qs * self.b * croll, qs * self.c * cm, qs * self.b * cn];
        let (st, ct) = theta.sin_cos();
        let (sf, cf) = phi.sin_cos();
        let m = self.mass;
        let g = self.g;
        // omega x v
        let wxv = [q * ww - r * vv, r * uu - p * ww, p * vv - q * uu];
        let vdot = [
            fx / m - wxv[0] - g * st,
            fy / m - wxv[1] + g * ct * sf,
            fz / m - wxv[2] + g * ct * cf,
        ];
        let j = &self.j;
        let jw = [
            j[0][0] * p + j[0][1] * q + j[0][2] * r,
            j[1][0] * p + j[1][1] * q + j[1][2] * r,
            j[2][0] * p + j[2][1] * q + j[2][2] * r,
        ];
        let wxjw = [
            q * jw[2] - r * jw[1],
            r * jw[0] - p * jw[2],
            p * jw[1] - q * jw[0],
        ];
        let rhs = [mom[0] - wxjw[0], mom[1] - wxjw[1], mom[2] - wxjw[2]];
        let ji = &self.jinv;
        let wdot = [
            ji[0][0] * rhs[0] + ji[0][1] * rhs[1] + ji[0][2] * rhs[2],
            ji[1][0] * rhs[0] + ji[1][1] * rhs[1] + ji[1][2] * rhs[2],
            ji[2][0] * rhs[0] + ji[2][1] * rhs[1] + ji[2][2] * rhs[2],
        ];
        [vdot[0], vdot[1], vdot[2], wdot[0], wdot[1], wdot[2]]
    }
}

/// `Physics::f6dof` as physics.rs has it now (rigid-body equations in nalgebra), copied
/// so that it is compiled in the same crate as [`HandPrior`] (inlining and code layout
/// alike); the production `Physics::f6dof` is timed too.
#[derive(Debug, Clone)]
struct NaPrior {
    mass: f64,
    // J and J^-1 (x-z block plus Iyy).
    j: Matrix3<f64>,
    jinv: Matrix3<f64>,
    s: f64,
    b: f64,
    c: f64,
    rho: f64,
    g: f64,
    cl0: f64,
    cla: f64,
    clq: f64,
    clde: f64,
    cd0: f64,
    cdk: f64,
    cyb: f64,
    cydr: f64,
    clb: f64,
    clp: f64,
    clr: f64,
    clda: f64,
    cldr: f64,
    cm0: f64,
    cma: f64,
    cmq: f64,
    cmde: f64,
    cnb: f64,
    cnp: f64,
    cnr: f64,
    cnda: f64,
    cndr: f64,
    t0: f64,
    t1: f64,
    de: [f64; 2],
    da: [f64; 2],
    dr: [f64; 2],
    /// `exp(log_scales)`: lift, drag, side, thrust, roll, pitch, yaw.
    lambda: [f64; 7],
}

impl NaPrior {
    fn new(nominal: &BTreeMap<String, f64>, log_scales: [f64; 7]) -> NaPrior {
        let n = |k: &str| nominal[k];
        let (ixx, iyy, izz, ixz) = (n("Ixx"), n("Iyy"), n("Izz"), n("Ixz"));
        let det = ixx * izz - ixz * ixz;
        let j = Matrix3::new(ixx, 0.0, -ixz, 0.0, iyy, 0.0, -ixz, 0.0, izz);
        // The closed-form inverse of the x-z block and Iyy (as docs/checkpoint-format.md).
        let jinv = Matrix3::new(
            izz / det,
            0.0,
            ixz / det,
            0.0,
            1.0 / iyy,
            0.0,
            ixz / det,
            0.0,
            ixx / det,
        );
        NaPrior {
            mass: n("mass"),
            j,
            jinv,
            s: n("S"),
            b: n("b"),
            c: n("c"),
            rho: n("rho"),
            g: n("g"),
            cl0: n("CL0"),
            cla: n("CLa"),
            clq: n("CLq"),
            clde: n("CLde"),
            cd0: n("CD0"),
            cdk: n("CDk"),
            cyb: n("CYb"),
            cydr: n("CYdr"),
            clb: n("Clb"),
            clp: n("Clp"),
            clr: n("Clr"),
            clda: n("Clda"),
            cldr: n("Cldr"),
            cm0: n("Cm0"),
            cma: n("Cma"),
            cmq: n("Cmq"),
            cmde: n("Cmde"),
            cnb: n("Cnb"),
            cnp: n("Cnp"),
            cnr: n("Cnr"),
            cnda: n("Cnda"),
            cndr: n("Cndr"),
            t0: n("T0"),
            t1: n("T1"),
            de: [n("de_max_pos"), n("de_max_neg")],
            da: [n("da_max_pos"), n("da_max_neg")],
            dr: [n("dr_max_pos"), n("dr_max_neg")],
            lambda: log_scales.map(f64::exp),
        }
    }

    fn f6dof(&self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) -> [f64; 6] {
        let surf = |cmd: f64, lim: [f64; 2]| {
            if cmd >= 0.0 {
                cmd * lim[0]
            } else {
                cmd * lim[1]
            }
        };
        let de = surf(u[0], self.de);
        let da = surf(u[1], self.da);
        let dr = surf(u[2], self.dr);
        let dt = u[3];
        let v = Vector3::new(x[0], x[1], x[2]);
        let om = Vector3::new(x[3], x[4], x[5]);
        let (p, q, r) = (om.x, om.y, om.z);
        let rot = Rotation3::from_euler_angles(x[6], x[7], x[8]);
        // R^T w_ned: body components of the wind.
        let wb = rot.inverse_transform_vector(&Vector3::from(*w));
        let rel = v - wb;
        let (ur, vr, wr) = (rel.x, rel.y, rel.z);
        let va = rel.norm().max(1.0);
        let alpha = wr.atan2(ur);
        let beta = (vr / va).clamp(-1.0, 1.0).asin();
        let qbar = 0.5 * self.rho * va * va;
        let ph = p * self.b / (2.0 * va);
        let qh = q * self.c / (2.0 * va);
        let rh = r * self.b / (2.0 * va);
        let l = &self.lambda;
        let cln = self.cl0 + self.cla * alpha + self.clq * qh + self.clde * de;
        let cl = l[0] * cln;
        let cd = l[1] * (self.cd0 + self.cdk * cln * cln);
        let cy = l[2] * (self.cyb * beta + self.cydr * dr);
        let croll = l[4]
            * (self.clb * beta + self.clp * ph + self.clr * rh + self.clda * da + self.cldr * dr);
        let cm = l[5] * (self.cm0 + self.cma * alpha + self.cmq * qh + self.cmde * de);
        let cn = l[6]
            * (self.cnb * beta + self.cnp * ph + self.cnr * rh + self.cnda * da + self.cndr * dr);
        let thrust = l[3] * dt * (self.t0 + self.t1 * va);
        let (sa, ca) = alpha.sin_cos();
        let qs = qbar * self.s;
        let force = Vector3::new(
            qs * (cl * sa - cd * ca) + thrust,
            qs * cy,
            qs * (-cl * ca - cd * sa),
        );
        let mom = Vector3::new(qs * self.b * croll, qs * self.c * cm, qs * self.b * cn);
        // Gravity in the body frame: R^T (0, 0, g).
        let grav = rot.inverse_transform_vector(&Vector3::new(0.0, 0.0, self.g));
        let vdot = force / self.mass - om.cross(&v) + grav;
        let wdot = self.jinv * (mom - om.cross(&(self.j * om)));
        [vdot.x, vdot.y, vdot.z, wdot.x, wdot.y, wdot.z]
    }
}

/// Seeded inputs (a 64-bit LCG): uniform in [-1, 1).
fn uniform(n: usize, seed: u64) -> Vec<f64> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        })
        .collect()
}

fn load_1min() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Best of `reps` timings of `f` over all inputs, ns per call.
fn time<I: Copy, O>(inputs: &[I], reps: usize, f: impl Fn(I) -> O) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        for &i in inputs {
            black_box(f(black_box(i)));
        }
        best = best.min(t.elapsed().as_secs_f64() * 1e9 / inputs.len() as f64);
    }
    best
}

/// Times old and new alternately (so drift in load affects both) and prints one line.
fn pair<I: Copy, O>(
    name: &str,
    inputs: &[I],
    old: impl Fn(I) -> O + Copy,
    new: impl Fn(I) -> O + Copy,
) {
    let (mut to, mut tn) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..5 {
        to = to.min(time(inputs, 3, old));
        tn = tn.min(time(inputs, 3, new));
    }
    println!(
        "  {name:<22} hand {to:>7.2} ns   nalgebra {tn:>7.2} ns   nalgebra/hand {:.3}",
        tn / to
    );
}

fn main() {
    let n = 20_000;
    let r = uniform(12 * n, 42);
    let angles: Vec<[f64; 3]> = (0..n)
        .map(|i| [r[3 * i] * 3.1, r[3 * i + 1] * 1.5, r[3 * i + 2] * 3.1])
        .collect();
    let vec_angle: Vec<([f64; 3], [f64; 3])> = (0..n)
        .map(|i| {
            (
                [r[6 * i] * 30.0, r[6 * i + 1] * 5.0, r[6 * i + 2]],
                angles[i],
            )
        })
        .collect();
    let quats: Vec<[f64; 4]> = angles.iter().map(|&e| old::euler_to_quat(e)).collect();
    // Slerp as the resampler calls it: neighbouring samples of a turning aircraft (the
    // linear branch) and, for the other branch, quaternions far apart.
    let near: Vec<([f64; 4], [f64; 4], f64)> = (0..n)
        .map(|i| {
            let e = angles[i];
            let e1 = [e[0] + 0.01, e[1] - 0.005, e[2] + 0.02];
            (quats[i], old::euler_to_quat(e1), 0.5 * (r[i] + 1.0))
        })
        .collect();
    let far: Vec<([f64; 4], [f64; 4], f64)> = (0..n)
        .map(|i| (quats[i], quats[(i * 7919 + 1) % n], 0.5 * (r[i] + 1.0)))
        .collect();

    let load = load_1min();
    println!(
        "frames_bench: {n} seeded inputs per call, best of 15 passes; 1-minute load average {}",
        load.map_or("unreadable".into(), |l| format!("{l:.2}"))
    );
    pair(
        "dcm_body_to_ned",
        &angles,
        |e: [f64; 3]| old::dcm_body_to_ned(e[0], e[1], e[2]),
        |e: [f64; 3]| frames::dcm_body_to_ned(e[0], e[1], e[2]),
    );
    pair(
        "body_to_ned",
        &vec_angle,
        |(v, e)| old::body_to_ned(v, e),
        |(v, e)| frames::body_to_ned(v, e),
    );
    pair(
        "ned_to_body",
        &vec_angle,
        |(v, e)| old::ned_to_body(v, e),
        |(v, e)| frames::ned_to_body(v, e),
    );
    // quat_to_euler stayed hand-written (frames.rs): this line is the nalgebra candidate.
    pair(
        "quat_to_euler",
        &quats,
        frames::quat_to_euler,
        |q: [f64; 4]| {
            let u = UnitQuaternion::new_unchecked(Quaternion::new(q[0], q[1], q[2], q[3]));
            let (phi, theta, psi) = u.euler_angles();
            [old::wrap_angle(phi), theta, old::wrap_angle(psi)]
        },
    );
    pair(
        "euler_to_quat",
        &angles,
        old::euler_to_quat,
        frames::euler_to_quat,
    );
    pair(
        "quat_normalize",
        &quats,
        old::quat_normalize,
        frames::quat_normalize,
    );
    pair(
        "quat_slerp (near)",
        &near,
        |(a, b, s)| old::quat_slerp(a, b, s),
        |(a, b, s)| frames::quat_slerp(a, b, s),
    );
    pair(
        "quat_slerp (far)",
        &far,
        |(a, b, s)| old::quat_slerp(a, b, s),
        |(a, b, s)| frames::quat_slerp(a, b, s),
    );

    // f6dof: the production (hand) prior against the nalgebra one on the same inputs.
    let nominal = nominal_c172();
    let scales = [0.05, -0.1, 0.02, 0.0, 0.1, -0.05, 0.03];
    let hand = HandPrior::new(&nominal, scales);
    let na = NaPrior::new(&nominal, scales);
    let prod = Physics::new(&nominal, scales);
    let states: Vec<([f64; 12], [f64; 4], [f64; 3])> = (0..n)
        .map(|i| {
            let q = &r[12 * i..12 * i + 12];
            let x = [
                50.0 + 5.0 * q[0],
                2.0 * q[1],
                3.0 * q[2],
                0.5 * q[3],
                0.3 * q[4],
                0.2 * q[5],
                0.8 * q[6],
                0.4 * q[7],
                3.0 * q[8],
                0.0,
                0.0,
                -300.0,
            ];
            (
                [
                    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11],
                ],
                [0.3 * q[9], 0.2 * q[10], 0.1 * q[11], 0.6],
                [4.0 * q[0], -3.0 * q[1], 0.0],
            )
        })
        .collect();
    let mut worst = 0.0f64;
    for (x, u, w) in &states {
        let a = hand.f6dof(x, u, w);
        let b = prod.f6dof(x, u, w);
        assert_eq!(b, na.f6dof(x, u, w), "the bench copy is physics.rs");
        for i in 0..6 {
            worst = worst.max((a[i] - b[i]).abs() / a[i].abs().max(1e-3));
        }
    }
    pair(
        "f6dof (both in bench)",
        &states,
        |(x, u, w)| hand.f6dof(&x, &u, &w),
        |(x, u, w)| na.f6dof(&x, &u, &w),
    );
    pair(
        "f6dof (nalgebra: lib)",
        &states,
        |(x, u, w)| hand.f6dof(&x, &u, &w),
        |(x, u, w)| prod.f6dof(&x, &u, &w),
    );
    println!("  f6dof nalgebra against hand: worst relative difference {worst:.1e}");
    match load {
        Some(l) if l <= 0.5 => println!("  quiet machine (load {l:.2}): ratios stand"),
        Some(l) => println!("  UNDER LOAD ({l:.2} > 0.5): ratios are indicative only"),
        None => println!("  load unknown: ratios are indicative only"),
    }
}
