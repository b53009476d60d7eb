//! Rotations between the body FRD frame and the NED frame, Euler angles (ZYX) and
//! quaternions in PX4's `[w, x, y, z]` order. All angles in radians. The arithmetic is
//! nalgebra's (`Rotation3`, `UnitQuaternion`); the functions keep plain arrays so callers
//! need no nalgebra types.

use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};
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

/// The rotation body FRD to NED of ZYX Euler angles, `R = Rz(psi) Ry(theta) Rx(phi)`
/// (nalgebra's roll-pitch-yaw convention).
#[inline]
fn rotation(euler: [f64; 3]) -> Rotation3<f64> {
    Rotation3::from_euler_angles(euler[0], euler[1], euler[2])
}

/// The nalgebra unit quaternion of `[w, x, y, z]`, taken as unit as it stands.
#[inline]
fn unit(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// `[w, x, y, z]` of a nalgebra quaternion.
#[inline]
fn wxyz(q: &Quaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// Direction cosine matrix from body FRD to NED for ZYX Euler angles: `R = Rz(psi) Ry(theta) Rx(phi)`,
/// row-major (`r[i][j]` is row `i`, column `j`).
pub fn dcm_body_to_ned(phi: f64, theta: f64, psi: f64) -> [[f64; 3]; 3] {
    let m = rotation([phi, theta, psi]).into_inner();
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

/// Rotates a body-frame vector into NED.
pub fn body_to_ned(v: [f64; 3], euler: [f64; 3]) -> [f64; 3] {
    (rotation(euler) * Vector3::from(v)).into()
}

/// Rotates an NED vector into the body frame (transpose of [`dcm_body_to_ned`]).
pub fn ned_to_body(v: [f64; 3], euler: [f64; 3]) -> [f64; 3] {
    rotation(euler)
        .inverse_transform_vector(&Vector3::from(v))
        .into()
}

/// Normalises a quaternion `[w, x, y, z]`; `None` when its norm is not finite or below 1e-9.
pub fn quat_normalize(q: [f64; 4]) -> Option<[f64; 4]> {
    let q = Quaternion::new(q[0], q[1], q[2], q[3]);
    match UnitQuaternion::try_new_and_get(q, 1e-9) {
        Some((u, n)) if n.is_finite() => Some(wxyz(&u)),
        _ => None,
    }
}

/// ZYX Euler angles `[phi, theta, psi]` of a unit quaternion `[w, x, y, z]` (body to NED,
/// as PX4 `vehicle_attitude.q`). `phi` and `psi` are in (-pi, pi], `theta` in [-pi/2, pi/2].
/// Within about 1e-8 rad of gimbal lock (`|theta| = pi/2`) only `phi ∓ psi` is defined and
/// the rounding of `q` decides the split (the angles stay finite and in range).
///
/// Hand-written, not nalgebra's `UnitQuaternion::euler_angles` (same convention, checked
/// in the tests): that goes through the full rotation matrix and a `cos θ` and four
/// divisions and took 1.42x the time of these three lines in `benches/frames_bench.rs`
/// (one run, load 4.3), on the importer's per-sample path.
pub fn quat_to_euler(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let phi = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let theta = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let psi = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [wrap_angle(phi), theta, wrap_angle(psi)]
}

/// Unit quaternion `[w, x, y, z]` of ZYX Euler angles (inverse of [`quat_to_euler`]).
pub fn euler_to_quat(e: [f64; 3]) -> [f64; 4] {
    wxyz(&UnitQuaternion::from_euler_angles(e[0], e[1], e[2]))
}

/// Spherical linear interpolation between unit quaternions, `s` in [0, 1], shortest path
/// (`q1` and `-q1` give the same result). Nearly equal quaternions (`|q0 · q1| > 0.9995`) are
/// interpolated linearly and normalised; a result that is not finite (bad input) gives `q0`.
pub fn quat_slerp(q0: [f64; 4], q1: [f64; 4], s: f64) -> [f64; 4] {
    let a = unit(q0);
    let mut b = unit(q1);
    let mut dot = a.coords.dot(&b.coords);
    if dot < 0.0 {
        b = UnitQuaternion::new_unchecked(-b.into_inner());
        dot = -dot;
    }
    // After the flip the two are at most 90 degrees apart on the 4-sphere, so try_slerp
    // (None only for antipodal inputs) cannot fail on finite unit input; nlerp covers it.
    let q = if dot > 0.9995 {
        a.nlerp(&b, s)
    } else {
        a.try_slerp(&b, s, 1e-12).unwrap_or_else(|| a.nlerp(&b, s))
    };
    let q = wxyz(&q);
    if q.iter().all(|c| c.is_finite()) {
        q
    } else {
        q0
    }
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
    /// Seeded angles over the whole range (a 64-bit LCG, no external crate).
    fn angles(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut x = seed;
        let mut next = move || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                [
                    (2.0 * next() - 1.0) * PI,
                    (2.0 * next() - 1.0) * (PI / 2.0 - 1e-3),
                    (2.0 * next() - 1.0) * PI,
                ]
            })
            .collect()
    }

    fn matmul(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
        let mut c = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        c
    }

    fn max_diff(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> f64 {
        (0..9)
            .map(|k| (a[k / 3][k % 3] - b[k / 3][k % 3]).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn dcm_is_rz_ry_rx_of_the_elementary_rotations() {
        for [phi, theta, psi] in angles(200, 1) {
            let (sf, cf) = phi.sin_cos();
            let (st, ct) = theta.sin_cos();
            let (sp, cp) = psi.sin_cos();
            let rx = [[1.0, 0.0, 0.0], [0.0, cf, -sf], [0.0, sf, cf]];
            let ry = [[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]];
            let rz = [[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]];
            let want = matmul(rz, matmul(ry, rx));
            let got = dcm_body_to_ned(phi, theta, psi);
            assert!(max_diff(got, want) < 1e-15, "{phi} {theta} {psi}");
            // body_to_ned is R v, ned_to_body is R^T v.
            let v = [1.5, -0.25, 3.0];
            let n = body_to_ned(v, [phi, theta, psi]);
            let b = ned_to_body(v, [phi, theta, psi]);
            for i in 0..3 {
                let rv: f64 = (0..3).map(|k| want[i][k] * v[k]).sum();
                let rtv: f64 = (0..3).map(|k| want[k][i] * v[k]).sum();
                assert!((n[i] - rv).abs() < 1e-14 && (b[i] - rtv).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn quaternion_euler_match_the_px4_formulas() {
        for e in angles(200, 2) {
            // PX4 / Hamilton formulas for a body-to-NED unit quaternion, written out.
            let (sr, cr) = (e[0] * 0.5).sin_cos();
            let (sp, cp) = (e[1] * 0.5).sin_cos();
            let (sy, cy) = (e[2] * 0.5).sin_cos();
            let want = [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ];
            let q = euler_to_quat(e);
            for i in 0..4 {
                assert!((q[i] - want[i]).abs() < 1e-15, "{e:?}");
            }
            let [w, x, y, z] = q;
            let phi = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
            let theta = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
            let psi = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
            let got = quat_to_euler(q);
            // nalgebra's roll, pitch, yaw of the same quaternion: the same ZYX convention.
            let (nr, np, ny) = unit(q).euler_angles();
            let want = [nr, np, ny];
            for i in 0..3 {
                assert!(wrap_angle(got[i] - want[i]).abs() < 1e-9, "{e:?}: {got:?}");
            }
            let want = [phi, theta, psi];
            for i in 0..3 {
                assert!(wrap_angle(got[i] - want[i]).abs() < 1e-9, "{e:?}: {got:?}");
                assert!(wrap_angle(got[i] - e[i]).abs() < 1e-9, "{e:?}: {got:?}");
            }
            assert!(got[0] > -PI && got[0] <= PI && got[2] > -PI && got[2] <= PI);
            // q and -q are the same attitude.
            let neg = quat_to_euler(q.map(|c| -c));
            for i in 0..3 {
                assert!(wrap_angle(neg[i] - got[i]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn gimbal_lock_region_gives_the_same_rotation_and_finite_angles() {
        // Up to 1e-6 rad from the lock, the angles rebuild the rotation.
        for theta in [PI / 2.0 - 1e-6, -PI / 2.0 + 1e-6, PI / 2.0 - 1e-3] {
            for (phi, psi) in [(0.3, 0.1), (-2.0, 2.5), (0.0, 0.0), (PI, -PI / 3.0)] {
                let e = quat_to_euler(euler_to_quat([phi, theta, psi]));
                let got = dcm_body_to_ned(e[0], e[1], e[2]);
                let want = dcm_body_to_ned(phi, theta, psi);
                assert!(max_diff(got, want) < 1e-6, "{phi} {theta} {psi} -> {e:?}");
            }
        }
        // At the lock itself only phi -+ psi is defined and the rounding of q decides the
        // split (as with the former hand-written formula): the angles stay finite and in range.
        for theta in [PI / 2.0, -PI / 2.0] {
            for (phi, psi) in [(0.3, 0.1), (-2.0, 2.5), (0.0, 0.0), (PI, -PI / 3.0)] {
                let e = quat_to_euler(euler_to_quat([phi, theta, psi]));
                assert!(e.iter().all(|a| a.is_finite()), "{e:?}");
                assert!(e[1].abs() <= PI / 2.0 && (e[1].abs() - PI / 2.0).abs() < 1e-7);
                assert!(e[0] > -PI && e[0] <= PI && e[2] > -PI && e[2] <= PI);
            }
        }
        // An exactly locked rotation: pitch +90 degrees.
        let lock = [0.5f64.sqrt(), 0.0, 0.5f64.sqrt(), 0.0]; // pitch +90 degrees
        let e = quat_to_euler(lock);
        assert!(
            (e[1] - PI / 2.0).abs() < 1e-7 && e.iter().all(|a| a.is_finite()),
            "{e:?}"
        );
    }

    #[test]
    fn normalize_rejects_zero_tiny_and_non_finite_norms() {
        assert_eq!(quat_normalize([0.0; 4]), None);
        assert_eq!(quat_normalize([1e-10, 0.0, 0.0, 0.0]), None);
        assert_eq!(quat_normalize([f64::NAN, 0.0, 0.0, 1.0]), None);
        assert_eq!(quat_normalize([f64::INFINITY, 0.0, 0.0, 1.0]), None);
        assert_eq!(quat_normalize([1e300, 1e300, 0.0, 0.0]), None);
        let q = quat_normalize([2.0, 0.0, 0.0, -2.0]).unwrap();
        let h = 0.5f64.sqrt();
        assert!((q[0] - h).abs() < 1e-15 && (q[3] + h).abs() < 1e-15);
        assert_eq!(q[1], 0.0);
    }

    #[test]
    fn slerp_takes_the_short_path_and_never_panics() {
        let q0 = euler_to_quat([0.2, -0.1, 0.4]);
        let q1 = euler_to_quat([-0.5, 0.3, 2.0]);
        let neg = q1.map(|c| -c);
        for s in [0.0, 0.25, 0.5, 1.0] {
            let a = quat_slerp(q0, q1, s);
            let b = quat_slerp(q0, neg, s);
            for i in 0..4 {
                assert!((a[i] - b[i]).abs() < 1e-12, "s={s}");
            }
        }
        // End points, and a constant angular rate along the path.
        let e1 = quat_slerp(q0, q1, 1.0);
        assert!(max_diff(dcm_of(e1), dcm_of(q1)) < 1e-12);
        let angle = |a: [f64; 4], b: [f64; 4]| {
            let d: f64 = (0..4).map(|i| a[i] * b[i]).sum();
            2.0 * d.abs().min(1.0).acos()
        };
        let quarter = angle(q0, quat_slerp(q0, q1, 0.25));
        assert!((quarter - 0.25 * angle(q0, q1)).abs() < 1e-12);
        // 180 degrees of rotation apart (90 on the 4-sphere): defined, the midpoint is 90 degrees.
        let id = [1.0, 0.0, 0.0, 0.0];
        let yaw_pi = [0.0, 0.0, 0.0, 1.0];
        let m = quat_to_euler(quat_slerp(id, yaw_pi, 0.5));
        assert!((m[2] - PI / 2.0).abs() < 1e-12, "{m:?}");
        // The same attitude twice (q and -q, and equal), nearly equal, and bad input: no panic.
        assert_eq!(quat_slerp(q0, q0, 0.5), q0);
        let back = quat_slerp(q0, q0.map(|c| -c), 0.3);
        assert!((0..4).all(|i| (back[i] - q0[i]).abs() < 1e-15));
        let near = [q0[0] + 1e-17, q0[1], q0[2], q0[3]];
        assert!(quat_slerp(q0, near, 0.5).iter().all(|c| c.is_finite()));
        let nan = [f64::NAN; 4];
        assert_eq!(quat_slerp(q0, nan, 0.5), q0);
        assert!(quat_slerp(nan, q0, 0.5).iter().all(|c| c.is_nan()));
    }

    fn dcm_of(q: [f64; 4]) -> [[f64; 3]; 3] {
        let e = quat_to_euler(q);
        dcm_body_to_ned(e[0], e[1], e[2])
    }
}
