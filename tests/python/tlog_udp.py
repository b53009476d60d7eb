"""Replays a MAVLink .tlog over UDP loopback, one datagram per recorded frame.

A .tlog record is an 8-byte big-endian UNIX timestamp in microseconds and one raw MAVLink
frame (v1 0xFE or v2 0xFD; a v2 frame is 12 + payload bytes, + 13 when signed). Frames are
sent to --target at --speed times the recorded pace (0: as fast as possible). Only
127.0.0.1 is accepted. Prints the number of frames sent.
"""
from __future__ import annotations

import argparse
import socket
import struct
import sys
import time


def records(data: bytes):
    """Yields (timestamp_us, frame bytes) of each complete record."""
    pos = 0
    while pos + 8 + 3 <= len(data):
        (ts,) = struct.unpack(">Q", data[pos:pos + 8])
        magic, plen = data[pos + 8], data[pos + 9]
        if magic == 0xFD:
            n = 12 + plen + (13 if data[pos + 10] & 1 else 0)
        elif magic == 0xFE:
            n = 8 + plen
        else:
            raise SystemExit(f"tlog_udp: no frame start at byte {pos + 8}")
        if pos + 8 + n > len(data):
            return
        yield ts, data[pos + 8:pos + 8 + n]
        pos += 8 + n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tlog", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--speed", type=float, default=1.0)
    a = ap.parse_args()
    host, port = a.target.rsplit(":", 1)
    if host != "127.0.0.1":
        raise SystemExit("tlog_udp: only 127.0.0.1 targets are allowed")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    data = open(a.tlog, "rb").read()
    t0 = None
    w0 = time.monotonic()
    sent = 0
    for ts, frame in records(data):
        if t0 is None:
            t0 = ts
        if a.speed > 0:
            due = w0 + (ts - t0) * 1e-6 / a.speed
            d = due - time.monotonic()
            if d > 0.002:
                time.sleep(d)
        sock.sendto(frame, (host, int(port)))
        sent += 1
    print(f"tlog_udp: sent {sent} frames", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
