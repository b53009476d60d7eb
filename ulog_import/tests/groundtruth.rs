//! Imported states against the simulator's ground truth in the PX4 SITL logs
//! (`vehicle_attitude_groundtruth`, `vehicle_angular_velocity_groundtruth`,
//! `vehicle_local_position_groundtruth`, published by SIH itself).
//!
//! The imported states are PX4's estimates (EKF2 attitude and position, filtered gyro),
//! so the errors are the estimator's, not the importer's: on these logs the heading
//! error is about 0.03 rad RMS (no time shift of the ground truth reduces it, so it is
//! not a clock offset), roll rate about 0.06 rad/s RMS (gyro noise and filtering), and
//! the body v error is the heading error times the airspeed (14 m/s x 0.033 rad = 0.46
//! m/s). The bounds sit about 1.5-2x above the values printed by the test, far below
//! what a frame, sign, clock or resampling error gives (errors the size of the signal):
//! - attitude: RMS rotation angle < 0.07 rad (4 deg), max < 0.35 rad (worst seen 0.23, in turns);
//! - angular rate: RMS per axis < 0.12 rad/s;
//! - body velocity: RMS per axis < 0.9 m/s;
//! - position: RMS per axis < 1.5 m (both are local NED about the same home).

mod common;

use ulog_import::source::{read_path, Values};
use ulog_import::{import_path, ImportOptions};
use ustar_episode::frames::{ned_to_body, quat_normalize, quat_to_euler};
use ustar_episode::resample;

fn sorted(ts: &[u64], cols: Vec<Values>) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mut idx: Vec<usize> = (0..ts.len()).collect();
    idx.sort_by_key(|&i| ts[i]);
    idx.dedup_by_key(|i| ts[*i]);
    (
        idx.iter().map(|&i| ts[i] as f64 / 1e6).collect(),
        cols.iter()
            .map(|c| idx.iter().map(|&i| c.get(i)).collect())
            .collect(),
    )
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn sitl_states_match_ground_truth_within_estimator_bounds() {
    for log in common::sitl_logs() {
        let imp = import_path(&log, &ImportOptions::default()).unwrap();
        let gt = read_path(&log, &common::GROUND_TRUTH).unwrap();
        let name = log.file_name().unwrap().to_string_lossy().into_owned();
        let att = gt
            .first("vehicle_attitude_groundtruth")
            .expect("attitude ground truth");
        let rat = gt
            .first("vehicle_angular_velocity_groundtruth")
            .expect("rate ground truth");
        let pos = gt
            .first("vehicle_local_position_groundtruth")
            .expect("position ground truth");
        let (ta, qa) = sorted(
            &att.timestamp,
            ["q[0]", "q[1]", "q[2]", "q[3]"]
                .iter()
                .map(|f| att.column(f).unwrap())
                .collect(),
        );
        let quats: Vec<[f64; 4]> = (0..ta.len())
            .map(|i| quat_normalize([qa[0][i], qa[1][i], qa[2][i], qa[3][i]]).unwrap())
            .collect();
        let (tr, rr) = sorted(
            &rat.timestamp,
            ["xyz[0]", "xyz[1]", "xyz[2]"]
                .iter()
                .map(|f| rat.column(f).unwrap())
                .collect(),
        );
        let (tp, pp) = sorted(
            &pos.timestamp,
            ["x", "y", "z", "vx", "vy", "vz"]
                .iter()
                .map(|f| pos.column(f).unwrap())
                .collect(),
        );
        for ep in &imp.episodes {
            let g = &ep.t;
            let qg = resample::slerp(&ta, &quats, g, 0.5);
            let rg: Vec<_> = (0..3)
                .map(|k| resample::linear(&tr, &rr[k], g, 0.5))
                .collect();
            let pg: Vec<_> = (0..6)
                .map(|k| resample::linear(&tp, &pp[k], g, 0.5))
                .collect();
            let (mut ang, mut er, mut ev, mut ep_) = (
                Vec::new(),
                [vec![], vec![], vec![]],
                [vec![], vec![], vec![]],
                [vec![], vec![], vec![]],
            );
            for i in 0..ep.len() {
                let (Some(qt), true, true) = (
                    qg[i],
                    rg.iter().all(|c| c[i].is_some()),
                    pg.iter().all(|c| c[i].is_some()),
                ) else {
                    continue;
                };
                let s = ep.state[i];
                let qe = ustar_episode::frames::euler_to_quat([s[6], s[7], s[8]]);
                let dot = (qe[0] * qt[0] + qe[1] * qt[1] + qe[2] * qt[2] + qe[3] * qt[3])
                    .abs()
                    .min(1.0);
                ang.push(2.0 * dot.acos());
                let et = quat_to_euler(qt);
                let vb = ned_to_body(
                    [pg[3][i].unwrap(), pg[4][i].unwrap(), pg[5][i].unwrap()],
                    et,
                );
                for k in 0..3 {
                    er[k].push(s[3 + k] - rg[k][i].unwrap());
                    ev[k].push(s[k] - vb[k]);
                    ep_[k].push(s[9 + k] - pg[k][i].unwrap());
                }
            }
            assert!(
                ang.len() > ep.len() * 9 / 10,
                "{name}: ground truth covers {} of {} rows",
                ang.len(),
                ep.len()
            );
            let att_rms = rms(&ang);
            let att_max = ang.iter().copied().fold(0.0, f64::max);
            let r: Vec<f64> = er.iter().map(|v| rms(v)).collect();
            let v: Vec<f64> = ev.iter().map(|v| rms(v)).collect();
            let p: Vec<f64> = ep_.iter().map(|v| rms(v)).collect();
            println!(
                "{name} episode {}: {} rows; attitude RMS {:.4} rad max {:.4}; rate RMS {:.4} {:.4} {:.4} rad/s; \
                 body velocity RMS {:.3} {:.3} {:.3} m/s; position RMS {:.2} {:.2} {:.2} m",
                ep.id, ang.len(), att_rms, att_max, r[0], r[1], r[2], v[0], v[1], v[2], p[0], p[1], p[2]
            );
            assert!(
                att_rms < 0.07 && att_max < 0.35,
                "{name}: attitude RMS {att_rms} max {att_max}"
            );
            assert!(r.iter().all(|x| *x < 0.12), "{name}: rate RMS {r:?}");
            assert!(
                v.iter().all(|x| *x < 0.9),
                "{name}: body velocity RMS {v:?}"
            );
            assert!(p.iter().all(|x| *x < 1.5), "{name}: position RMS {p:?}");
        }
    }
}
