//! Rotations between the body FRD frame and the NED frame, Euler angles (ZYX) and
//! quaternions in PX4's `[w, x, y, z]` order. All angles in radians.

use std::f64::consts::PI;

/// Wraps an angle to (-pi, pi] (`atan2(sin a, cos a)`, with -pi mapped to pi).
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.sin().atan2(a.cos());
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// Direction cosine matrix from body FRD to NED for ZYX Euler angles: `R = Rz(psi) Ry(theta) Rx(phi)`.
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

/// Rotates a body-frame vector into NED.
pub fn body_to_ned(v: [f64; 3], euler: [f64; 3]) -> [f64; 3] {
    let r = dcm_body_to_ned(euler[0], euler[1], euler[2]);
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// Rotates an NED vector into the body frame (transpose of [`dcm_body_to_ned`]).
pub fn ned_to_body(v: [f64; 3], euler: [f64; 3]) -> [f64; 3] {
    let r = dcm_body_to_ned(euler[0], euler[1], euler[2]);
    [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]
}

/// Normalises a quaternion `[w, x, y, z]`; `None` when its norm is not finite or near zero.
pub fn quat_normalize(q: [f64; 4]) -> Option<[f64; 4]> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if !n.is_finite() || n < 1e-9 {
        return None;
    }
    Some([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

/// ZYX Euler angles `[phi, theta, psi]` of a unit quaternion `[w, x, y, z]` (body to NED,
/// as PX4 `vehicle_attitude.q`). `phi` and `psi` are in (-pi, pi].
pub fn quat_to_euler(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let phi = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let theta = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let psi = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [wrap_angle(phi), theta, wrap_angle(psi)]
}

/// Unit quaternion `[w, x, y, z]` of ZYX Euler angles (inverse of [`quat_to_euler`]).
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

/// Spherical linear interpolation between unit quaternions, `s` in [0, 1], shortest path.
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_maps_into_half_open_interval() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(0.3) - 0.3).abs() < 1e-15);
    }

    #[test]
    fn euler_quaternion_round_trip() {
        for e in [[0.1, -0.2, 2.9], [-1.0, 0.5, -3.0], [0.0, 0.0, 0.0]] {
            let back = quat_to_euler(euler_to_quat(e));
            for i in 0..3 {
                assert!(
                    (wrap_angle(back[i] - e[i])).abs() < 1e-12,
                    "{e:?} -> {back:?}"
                );
            }
        }
    }

    #[test]
    fn body_ned_rotation_is_orthonormal_and_inverts() {
        let e = [0.3, -0.4, 1.2];
        let v = [10.0, -2.0, 1.5];
        let back = ned_to_body(body_to_ned(v, e), e);
        for i in 0..3 {
            assert!((back[i] - v[i]).abs() < 1e-12);
        }
        // nose up pitch: body x points partly up (negative down)
        let n = body_to_ned([1.0, 0.0, 0.0], [0.0, 0.2, 0.0]);
        assert!(n[2] < 0.0);
    }

    #[test]
    fn slerp_midpoint_of_yaw_rotation() {
        let q0 = euler_to_quat([0.0, 0.0, 0.0]);
        let q1 = euler_to_quat([0.0, 0.0, 1.0]);
        let e = quat_to_euler(quat_slerp(q0, q1, 0.5));
        assert!((e[2] - 0.5).abs() < 1e-9);
    }
}
