"""Rewrites a PX4 ULog so that its actuator_servos / actuator_motors hold exactly the
actuator values the same flight's tlog outputs stand for, so the importer (ULog) and the
shadow (tlog) see one set of actuator values (tests/allocation_paths.rs).

For every output message of the tlog (SERVO_OUTPUT_RAW port 0, or ACTUATOR_OUTPUT_STATUS)
the channel pulses become actuator values through the airframe file's PWM_MAIN_FUNCn /
MINn / MAXn (servo: (pwm - centre) / half-range, motor: (pwm - min) / range, clamped), and
one actuator_servos and one actuator_motors record is written at the message's time_usec.
All other records are copied unchanged; the original actuator records are dropped and
the new ones appended at the end of the data section. Pick MIN/MAX with a power-of-two
range so that the values are exact in float32.

Usage: python ulog_actuators_from_tlog.py --ulog IN.ulg --tlog IN.tlog --airframe A.toml
       --source SERVO_OUTPUT_RAW|ACTUATOR_OUTPUT_STATUS --out OUT.ulg
"""

import argparse
import re
import struct
import sys

import tomllib
from pymavlink import mavutil

TYPES = {"int8_t": "b", "uint8_t": "B", "bool": "?", "char": "c", "int16_t": "h",
         "uint16_t": "H", "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q",
         "float": "f", "double": "d"}


def records(data, start):
    """(offset, type, body) of each ULog message after the 16-byte header."""
    off = start
    while off + 3 <= len(data):
        size, typ = struct.unpack_from("<HB", data, off)
        body = data[off + 3:off + 3 + size]
        if len(body) < size:
            break
        yield off, chr(typ), body
        off += 3 + size


def fields(fmt):
    """[(name, struct char, count)] of a simple ULog format (no nested types)."""
    out = []
    for f in fmt.split(";"):
        if not f:
            continue
        typ, name = f.split(" ")
        m = re.fullmatch(r"(\w+)\[(\d+)\]", typ)
        base, n = (m.group(1), int(m.group(2))) if m else (typ, 1)
        if base not in TYPES:
            sys.exit(f"unsupported field type {base} in {fmt}")
        out.append((name, TYPES[base], n))
    while out and out[-1][0].startswith("_padding"):
        out.pop()  # PX4's logger does not write trailing padding
    return out


def pack(layout, values):
    """A data payload: named values (scalars or lists), zeros for the rest."""
    parts = []
    for name, ch, n in layout:
        v = values.get(name, [0] * n if n > 1 else 0)
        v = v if isinstance(v, list) else [v]
        v = (v + [0] * n)[:n]
        parts.append(struct.pack("<" + ch * n, *v))
    return b"".join(parts)


def main():
    ap = argparse.ArgumentParser()
    for a in ("--ulog", "--tlog", "--airframe", "--source", "--out"):
        ap.add_argument(a, required=True)
    args = ap.parse_args()
    params = tomllib.load(open(args.airframe, "rb"))["params"]
    chans = []
    for n in range(1, 17):
        f = int(params.get(f"PWM_MAIN_FUNC{n}", 0))
        lo = float(params.get(f"PWM_MAIN_MIN{n}", 1000))
        hi = float(params.get(f"PWM_MAIN_MAX{n}", 2000))
        if 201 <= f <= 208:
            chans.append((n - 1, "servo", f - 201, lo, hi))
        elif 101 <= f <= 112:
            chans.append((n - 1, "motor", f - 101, lo, hi))

    data = open(args.ulog, "rb").read()
    if data[:7] != b"ULog\x01\x12\x35":
        sys.exit(f"{args.ulog}: not a ULog file")
    formats, ids = {}, {}
    for _, typ, body in records(data, 16):
        if typ == "B" and any(body[8:16]):
            sys.exit(f"{args.ulog}: incompat flags set (appended data): not supported")
        if typ == "F":
            name, fmt = body.decode().split(":", 1)
            if name in ("actuator_servos", "actuator_motors"):
                formats[name] = fields(fmt)
        if typ == "A":
            multi, msg_id = struct.unpack_from("<BH", body)
            name = body[3:].decode()
            if name in ("actuator_servos", "actuator_motors") and multi == 0:
                ids[name] = msg_id
    if set(ids) != {"actuator_servos", "actuator_motors"}:
        sys.exit(f"{args.ulog}: no actuator_servos/actuator_motors topics")

    mav = mavutil.mavlink_connection(args.tlog, dialect="common")
    new = []
    while True:
        m = mav.recv_match(type=args.source)
        if m is None:
            break
        if args.source == "SERVO_OUTPUT_RAW":
            if m.port != 0:
                continue
            pwm = [getattr(m, f"servo{i}_raw") for i in range(1, 17)]
        else:
            pwm = list(m.actuator)
        servo, motor = [float("nan")] * 8, [float("nan")] * 12
        for idx, kind, k, lo, hi in chans:
            v = float(pwm[idx]) if idx < len(pwm) else 0.0
            if kind == "servo":
                servo[k] = min(1.0, max(-1.0, (v - (lo + hi) / 2) / ((hi - lo) / 2)))
            else:
                motor[k] = min(1.0, max(0.0, (v - lo) / (hi - lo)))
        t = int(m.time_usec)
        for topic, vals in (("actuator_servos", servo), ("actuator_motors", motor)):
            payload = pack(formats[topic], {"timestamp": t, "timestamp_sample": t, "control": vals})
            body = struct.pack("<H", ids[topic]) + payload
            new.append(struct.pack("<HB", len(body), ord("D")) + body)

    out = bytearray(data[:16])
    drop = set(ids.values())
    for off, typ, body in records(data, 16):
        if typ == "D" and struct.unpack_from("<H", body)[0] in drop:
            continue
        out += data[off:off + 3 + len(body)]
    for rec in new:
        out += rec
    open(args.out, "wb").write(out)
    print(f"{args.out}: {len(new) // 2} actuator samples from {args.source}")


if __name__ == "__main__":
    main()
