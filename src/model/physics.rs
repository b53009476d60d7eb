//! The hard physics of the model: the compact 6DoF prior `f6dof` (paper Appendix A.1)
//! and the rigid-body kinematics `h_kin`, exactly as docs/checkpoint-format.md writes them.
//! The rigid-body equations of `f6dof` (wind and gravity into the body frame, `ω × v`,
//! `J⁻¹ (M - ω × J ω)`) are nalgebra's `Rotation3`, `Matrix3` and `Vector3`
//! (`benches/frames_bench.rs` times them against the former hand-written lines).

use nalgebra::{Matrix3, Rotation3, Vector3};
use std::collections::BTreeMap;

/// Nominal aircraft parameters with the learned scales folded in.
#[derive(Debug, Clone)]
pub struct Physics {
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

impl Physics {
    /// Builds the prior from `physics.nominal` (all keys checked present beforehand) and
    /// the learned `log_scales`.
    pub fn new(nominal: &BTreeMap<String, f64>, log_scales: [f64; 7]) -> Physics {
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
