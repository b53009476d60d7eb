"""A MAVLink peer that flies JSBSim (ustar_train.c172x) and streams it the way PX4 does.

It sends, from system 1 / component 1 like a PX4 autopilot, HEARTBEAT (1 Hz), ATTITUDE,
ATTITUDE_QUATERNION, LOCAL_POSITION_NED, SERVO_OUTPUT_RAW and WIND_COV at PX4's NORMAL
(ground-station) default rates (15, 10, 1, 1, 0.5 Hz) until a MAV_CMD_SET_MESSAGE_INTERVAL
raises them (answered with COMMAND_ACK, capped at the 50 Hz simulation rate, as PX4 caps at
its loop rate); it answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ with the PWM and
control-allocation parameters of a PX4 v1.16 fixed-wing (integers sent bytewise, as PX4
does). Surfaces: servo 1 aileron (CA_SV_CS0, TRQ_R 1), servo 2 elevator (CS1, TRQ_P 1),
servo 3 rudder (CS2, TRQ_Y 1), output 4 the motor; PWM = 1500 + 500 * torque command, with
PX4's torque convention (nose up / nose right positive), so JSBSim elevator = -pitch and
rudder = -yaw. The aircraft flies the integer-µs PWM it reports, so the commands the shadow
decodes are exactly those the simulator received.

Usage: python px4_peer.py --target 127.0.0.1:PORT [--duration 30] [--speed 3] [--seed 1]
       [--reboot-at S]   (sim seconds; the clock restarts near zero, as after a reboot)
Only 127.0.0.1 targets are accepted. Every socket read has a timeout; the run is bounded by
--duration (simulated) and --max-wall (seconds).
"""
from __future__ import annotations

import argparse
import math
import struct
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from ustar_train.c172x import C172x

NORMAL_RATES_HZ = {  # PX4 v1.16 NORMAL link defaults (shared notes)
    mav.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 1.0,
    mav.MAVLINK_MSG_ID_WIND_COV: 0.5,
}
SIM_HZ = 50.0

PARAMS: dict[str, tuple[float, int]] = {}
for n, f in zip(range(1, 9), (201, 202, 203, 101, 0, 0, 0, 0), strict=True):
    PARAMS[f"PWM_MAIN_FUNC{n}"] = (f, mav.MAV_PARAM_TYPE_INT32)
for n in range(1, 5):
    PARAMS[f"PWM_MAIN_MIN{n}"] = (1000, mav.MAV_PARAM_TYPE_INT32)
    PARAMS[f"PWM_MAIN_MAX{n}"] = (2000, mav.MAV_PARAM_TYPE_INT32)
    PARAMS[f"PWM_MAIN_DIS{n}"] = (900, mav.MAV_PARAM_TYPE_INT32)
PARAMS["PWM_MAIN_REV"] = (0, mav.MAV_PARAM_TYPE_INT32)
PARAMS["CA_AIRFRAME"] = (1, mav.MAV_PARAM_TYPE_INT32)
PARAMS["CA_SV_CS_COUNT"] = (3, mav.MAV_PARAM_TYPE_INT32)
for k, (ty, trq) in enumerate(((15, (1.0, 0.0, 0.0)), (3, (0.0, 1.0, 0.0)), (4, (0.0, 0.0, 1.0)))):
    PARAMS[f"CA_SV_CS{k}_TYPE"] = (ty, mav.MAV_PARAM_TYPE_INT32)
    for axis, v in zip("RPY", trq, strict=True):
        PARAMS[f"CA_SV_CS{k}_TRQ_{axis}"] = (v, mav.MAV_PARAM_TYPE_REAL32)
    PARAMS[f"CA_SV_CS{k}_TRIM"] = (0.0, mav.MAV_PARAM_TYPE_REAL32)
NAMES = sorted(PARAMS)


def param_msg(m: mav.MAVLink, name: str) -> None:
    """Sends one PARAM_VALUE; integer types carry their bits in the float (PX4 bytewise)."""
    v, ty = PARAMS[name]
    if ty == mav.MAV_PARAM_TYPE_INT32:
        fv = struct.unpack("<f", struct.pack("<i", int(v)))[0]
    else:
        fv = float(v)
    m.param_value_send(name.encode(), fv, ty, len(NAMES), NAMES.index(name))


def euler_to_quat(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles to a [w, x, y, z] quaternion."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def body_to_ned(phi: float, theta: float, psi: float, v: np.ndarray) -> np.ndarray:
    """Rotates a body FRD vector into NED."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    r = np.array([[ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
                  [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
                  [-st, sf * ct, cf * ct]])
    return r @ v


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", required=True, help="127.0.0.1:PORT of the shadow (udpin)")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds (default 30)")
    ap.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the excitation phases (default 1)")
    ap.add_argument("--reboot-at", type=float, default=None, help="simulated time of a clock restart")
    ap.add_argument("--max-wall", type=float, default=120.0, help="wall-clock bound, seconds (default 120)")
    a = ap.parse_args()
    host, port = a.target.rsplit(":", 1)
    if host != "127.0.0.1":
        print("px4_peer: only 127.0.0.1 targets are allowed", file=sys.stderr)
        return 2
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.0)
    dest = (host, int(port))

    class Out:
        def write(self, b: bytes) -> None:
            try:
                sock.sendto(b, dest)
            except OSError:
                pass

    m = mav.MAVLink(Out(), srcSystem=1, srcComponent=1)
    m.robust_parsing = True
    rng = np.random.default_rng(a.seed)
    ph = rng.uniform(0, 2 * math.pi, 6)
    wind = np.array([3.0, -2.0, 0.0])
    sim = C172x()
    x = sim.reset(airspeed_mps=50.0, altitude_m=1000.0, heading_rad=0.3, wind_ned=wind)
    tr = sim.trim_result
    trim_u = np.array([tr["elevator"], tr["aileron"], tr["rudder"], tr["throttle"]])
    theta0 = tr["theta"]
    rates = dict(NORMAL_RATES_HZ)
    boot_offset = 12.345  # the autopilot booted 12.345 s before the simulation started
    n_steps = int(round(a.duration * SIM_HZ))
    wall0 = time.monotonic()
    pending_params: list[str] = []
    acks = 0
    for k in range(n_steps):
        t_sim = k / SIM_HZ
        if a.reboot_at is not None and t_sim >= a.reboot_at:
            boot_offset = 0.5 - a.reboot_at  # the clock restarts at 0.5 s
            a.reboot_at = None
            rates = dict(NORMAL_RATES_HZ)  # as PX4 after a reboot
        t_boot = t_sim + boot_offset
        # pace
        due = wall0 + t_sim / a.speed
        now = time.monotonic()
        if now - wall0 > a.max_wall:
            print("px4_peer: --max-wall reached", file=sys.stderr)
            break
        if due > now:
            time.sleep(due - now)
        # requests from the shadow
        while True:
            try:
                data, _ = sock.recvfrom(4096)
            except (BlockingIOError, socket.timeout):
                break
            except OSError:
                break
            try:
                msgs = m.parse_buffer(data) or []
            except mav.MAVError:
                continue
            for r in msgs:
                t = r.get_type()
                if t == "COMMAND_LONG" and r.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                    mid, interval = int(r.param1), r.param2
                    if interval > 0:
                        rates[mid] = min(SIM_HZ, 1e6 / interval)
                    elif interval < 0:
                        rates[mid] = 0.0
                    m.command_ack_send(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_RESULT_ACCEPTED)
                    acks += 1
                elif t == "PARAM_REQUEST_LIST":
                    pending_params = list(NAMES)
                elif t == "PARAM_REQUEST_READ":
                    pid = r.param_id if isinstance(r.param_id, str) else r.param_id.decode()
                    name = pid.rstrip("\x00")
                    if name in PARAMS:
                        param_msg(m, name)
        for _ in range(min(20, len(pending_params))):  # PX4 streams the list over a few loops
            param_msg(m, pending_params.pop(0))
        # controls: trim + multisine excitation + pitch/bank hold, quantised to integer µs
        phi, theta, p, q = x[6], x[7], x[3], x[4]
        elev = (trim_u[0] + 0.04 * math.sin(2 * math.pi * 0.31 * t_sim + ph[0])
                + 0.8 * (theta - theta0) + 0.3 * q)
        bank_cmd = 0.25 * math.sin(2 * math.pi * 0.05 * t_sim + ph[1])
        ail = trim_u[1] - 0.6 * (phi - bank_cmd) - 0.2 * p + 0.03 * math.sin(2 * math.pi * 0.7 * t_sim + ph[2])
        rud = trim_u[2] + 0.03 * math.sin(2 * math.pi * 0.43 * t_sim + ph[3])
        thr = trim_u[3] + 0.05 * math.sin(2 * math.pi * 0.11 * t_sim + ph[4])
        pwm = [int(round(1500 + 500 * float(np.clip(ail, -1, 1)))),
               int(round(1500 + 500 * float(np.clip(-elev, -1, 1)))),
               int(round(1500 + 500 * float(np.clip(-rud, -1, 1)))),
               int(round(1000 + 1000 * float(np.clip(thr, 0, 1))))]
        u = np.array([-(pwm[1] - 1500) / 500.0, (pwm[0] - 1500) / 500.0,
                      -(pwm[2] - 1500) / 500.0, (pwm[3] - 1000) / 1000.0])
        # stream the state at this sample, then fly the commands to the next one
        ms = int(round(t_boot * 1000.0))
        if k % int(SIM_HZ) == 0:
            m.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_PX4,
                             mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                             mav.MAV_STATE_ACTIVE)

        def due_now(mid: int, rates=rates, k=k) -> bool:
            hz = rates.get(mid, 0.0)
            if hz <= 0:
                return False
            every = max(1, int(round(SIM_HZ / hz)))
            return k % every == 0

        vn = body_to_ned(x[6], x[7], x[8], x[0:3])
        if due_now(mav.MAVLINK_MSG_ID_ATTITUDE):
            m.attitude_send(ms, x[6], x[7], x[8], x[3], x[4], x[5])
        if due_now(mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            m.attitude_quaternion_send(ms, *euler_to_quat(x[6], x[7], x[8]), x[3], x[4], x[5])
        if due_now(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            m.local_position_ned_send(ms, x[9], x[10], x[11], vn[0], vn[1], vn[2])
        if due_now(mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW):
            m.servo_output_raw_send(int(round(t_boot * 1e6)) & 0xFFFFFFFF, 0,
                                    pwm[0], pwm[1], pwm[2], pwm[3], 0, 0, 0, 0)
        if due_now(mav.MAVLINK_MSG_ID_WIND_COV):
            m.wind_cov_send(int(round(t_boot * 1e6)), wind[0], wind[1], wind[2], 0.1, 0.1, 1000.0, 0.5, 0.5)
        x = sim.step(u, wind)
        if not np.all(np.isfinite(x)):
            print("px4_peer: the simulation diverged", file=sys.stderr)
            return 3
    print(f"px4_peer: flew {a.duration} s, {acks} rate requests acknowledged", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
