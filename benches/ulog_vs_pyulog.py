"""pyulog-based extraction of the importer's topics, the peer of `ulog_import` in the
benchmark `benches/ulog_vs_pyulog.rs`.

Usage: ulog_vs_pyulog.py LOG.ulg OUT_DIR [memory|write]
Reads the same topics and fields the Rust importer decodes (pyulog with a topic filter),
resamples them to one 50 Hz grid with numpy (linear; quaternion components linearly then
renormalised), converts attitude to Euler angles and velocity to body axes, and with
`write` writes one CSV (fsync'd, as the Rust writer does). Prints one JSON line:
{"seconds": compute time, "max_rss_kb": peak RSS}.
"""
import json
import os
import resource
import sys
import time

T0 = time.perf_counter()

import numpy as np  # noqa: E402
from pyulog import ULog  # noqa: E402

TOPICS = {
    "vehicle_attitude": ["q[0]", "q[1]", "q[2]", "q[3]", "quat_reset_counter"],
    "vehicle_angular_velocity": ["xyz[0]", "xyz[1]", "xyz[2]"],
    "vehicle_local_position": ["x", "y", "z", "vx", "vy", "vz", "xy_valid", "z_valid", "v_xy_valid",
                               "v_z_valid", "xy_reset_counter", "z_reset_counter", "vxy_reset_counter",
                               "vz_reset_counter", "heading_reset_counter"],
    "vehicle_status": ["vehicle_type", "arming_state", "nav_state"],
    "vehicle_land_detected": ["landed"],
    "actuator_servos": [f"control[{i}]" for i in range(8)],
    "actuator_motors": [f"control[{i}]" for i in range(12)],
    "actuator_controls_0": [f"control[{i}]" for i in range(4)],
    "airspeed_wind": ["windspeed_north", "windspeed_east", "source"],
    "wind": ["windspeed_north", "windspeed_east"],
}


def main(log_path: str, out_dir: str, write: bool) -> None:
    """Extract, resample and write; print timing and memory."""
    ulog = ULog(log_path, list(TOPICS.keys()))
    data = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
    att = data["vehicle_attitude"]
    t0, t1 = att["timestamp"][0] / 1e6, att["timestamp"][-1] / 1e6
    grid = np.arange(np.ceil(t0 / 0.02), np.floor(t1 / 0.02) + 1) * 0.02
    cols = {"t": grid}
    for topic, fields in TOPICS.items():
        if topic not in data:
            continue
        d = data[topic]
        ts = d["timestamp"] / 1e6
        order = np.argsort(ts, kind="stable")
        for f in fields:
            if f in d:
                cols[f"{topic}.{f}"] = np.interp(grid, ts[order], d[f][order].astype(np.float64))
    q = np.column_stack([cols[f"vehicle_attitude.q[{i}]"] for i in range(4)])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    cp, sp, ct, st, cf, sf = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    vn, ve, vd = (cols[f"vehicle_local_position.{k}"] for k in ("vx", "vy", "vz"))
    u = ct * cp * vn + ct * sp * ve - st * vd
    v = (sf * st * cp - cf * sp) * vn + (sf * st * sp + cf * cp) * ve + sf * ct * vd
    wb = (cf * st * cp + sf * sp) * vn + (cf * st * sp - sf * cp) * ve + cf * ct * vd
    cols.update({"phi": phi, "theta": theta, "psi": psi, "u": u, "v": v, "w": wb})
    # The columns of an episode row (the Rust side writes the same quantities).
    wanted = ["t", "actuator_servos.control[1]", "actuator_servos.control[0]", "actuator_servos.control[2]",
              "actuator_motors.control[0]", "airspeed_wind.windspeed_north", "airspeed_wind.windspeed_east",
              "u", "v", "w", "vehicle_angular_velocity.xyz[0]", "vehicle_angular_velocity.xyz[1]",
              "vehicle_angular_velocity.xyz[2]", "phi", "theta", "psi", "vehicle_local_position.x",
              "vehicle_local_position.y", "vehicle_local_position.z"]
    names = [n for n in wanted if n in cols]
    table = np.column_stack([cols[n] for n in names])
    if write:
        out = os.path.join(out_dir, os.path.basename(log_path) + ".pyulog.csv")
        with open(out, "w") as fh:
            np.savetxt(fh, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
            fh.flush()
            os.fsync(fh.fileno())
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"seconds": time.perf_counter() - T0, "max_rss_kb": rss, "rows": len(grid)}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], len(sys.argv) > 3 and sys.argv[3] == "write")
