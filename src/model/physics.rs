//! The hard physics of the model: the compact 6DoF prior `f6dof` (paper Appendix A.1)
//! and the rigid-body kinematics `h_kin`, exactly as docs/checkpoint-format.md writes them.

use std::collections::BTreeMap;

/// Nominal aircraft parameters with the learned scales folded in.
#[derive(Debug, Clone)]
pub struct Physics {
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

impl Physics {
    /// Builds the prior from `physics.nominal` (all keys checked present beforehand) and
    /// the learned `log_scales`.
    pub fn new(nominal: &BTreeMap<String, f64>, log_scales: [f64; 7]) -> Physics {
        let n = |k: &str| nominal[k];
        let (ixx, iyy, izz, ixz) = (n("Ixx"), n("Iyy"), n("Izz"), n("Ixz"));
        let det = ixx * izz - ixz * ixz;
        let j = [[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]];
        let jinv = [
            [izz / det, 0.0, ixz / det],
            [0.0, 1.0 / iyy, 0.0],
            [ixz / det, 0.0, ixx / det],
        ];
        Physics {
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

    /// The learned scales `exp(log_scales)`.
    pub fn scales(&self) -> [f64; 7] {
        self.lambda
    }

    /// The 6DoF prior: `[u̇, v̇, ẇ, ṗ, q̇, ṙ]` at state `x`, controls `u`, NED wind `w`.
    pub fn f6dof(&self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) -> [f64; 6] {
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
        let rm = dcm(phi, theta, psi);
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

/// Body FRD to NED rotation `R = Rz(psi) Ry(theta) Rx(phi)`.
#[inline]
pub fn dcm(phi: f64, theta: f64, psi: f64) -> [[f64; 3]; 3] {
    ustar_episode::frames::dcm_body_to_ned(phi, theta, psi)
}

/// Kinematics `[φ̇, θ̇, ψ̇, ṗn, ṗe, ṗd]` at state `x`.
pub fn h_kin(x: &[f64; 12]) -> [f64; 6] {
    let (p, q, r) = (x[3], x[4], x[5]);
    let (phi, theta, psi) = (x[6], x[7], x[8]);
    let (sf, cf) = phi.sin_cos();
    let ct_raw = theta.cos();
    // |cos θ| floored at 1e-4 with its sign kept.
    let ct = if ct_raw.abs() < 1e-4 {
        if ct_raw < 0.0 {
            -1e-4
        } else {
            1e-4
        }
    } else {
        ct_raw
    };
    let qr = q * sf + r * cf;
    let phid = p + theta.tan() * qr;
    let thetad = q * cf - r * sf;
    let psid = qr / ct;
    let rm = dcm(phi, theta, psi);
    let v = [x[0], x[1], x[2]];
    let pos = [
        rm[0][0] * v[0] + rm[0][1] * v[1] + rm[0][2] * v[2],
        rm[1][0] * v[0] + rm[1][1] * v[1] + rm[1][2] * v[2],
        rm[2][0] * v[0] + rm[2][1] * v[1] + rm[2][2] * v[2],
    ];
    [phid, thetad, psid, pos[0], pos[1], pos[2]]
}
