"""A UDP loopback proxy between a MAVLink peer and the shadow that injects link faults.

Datagrams from the peer (received on --listen) go to --forward; replies come back to the
peer. In the peer-to-shadow direction, each datagram is, with the given probabilities and a
seeded generator: dropped, duplicated, held back and sent after the next one (reordering),
or corrupted (one byte flipped). Between --cut-at and --cut-at + --cut-for seconds after the
first datagram, nothing passes in either direction (the link drops and comes back).
Counts are printed at the end. Only 127.0.0.1 addresses are accepted; every read has a
timeout and the run ends after --idle seconds without traffic or --max-wall seconds.
"""
from __future__ import annotations

import argparse
import random
import select
import socket
import sys
import time


def addr(s: str) -> tuple[str, int]:
    """Parses 127.0.0.1:PORT."""
    h, p = s.rsplit(":", 1)
    if h != "127.0.0.1":
        raise SystemExit("fault_proxy: only 127.0.0.1 addresses are allowed")
    return h, int(p)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, type=addr)
    ap.add_argument("--forward", required=True, type=addr)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--drop", type=float, default=0.03)
    ap.add_argument("--dup", type=float, default=0.02)
    ap.add_argument("--reorder", type=float, default=0.03)
    ap.add_argument("--corrupt", type=float, default=0.02)
    ap.add_argument("--cut-at", type=float, default=4.0)
    ap.add_argument("--cut-for", type=float, default=5.0)
    ap.add_argument("--idle", type=float, default=5.0)
    ap.add_argument("--max-wall", type=float, default=120.0)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    peer_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer_side.bind(a.listen)
    shadow_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    shadow_side.bind(("127.0.0.1", 0))
    peer = None
    held = None
    n = {"in": 0, "dropped": 0, "duplicated": 0, "reordered": 0, "corrupted": 0, "cut": 0, "back": 0}
    t0 = None
    start = time.monotonic()
    last = time.monotonic()
    while time.monotonic() - start < a.max_wall:
        r, _, _ = select.select([peer_side, shadow_side], [], [], 0.2)
        now = time.monotonic()
        if not r:
            if t0 is not None and now - last > a.idle and not (a.cut_at <= now - t0 < a.cut_at + a.cut_for + a.idle):
                break
            continue
        last = now
        cut = t0 is not None and a.cut_at <= now - t0 < a.cut_at + a.cut_for
        for s in r:
            data, src = s.recvfrom(65536)
            if s is shadow_side:
                if peer is not None and not cut:
                    peer_side.sendto(data, peer)
                    n["back"] += 1
                continue
            peer = src
            if t0 is None:
                t0 = now
            n["in"] += 1
            if cut:
                n["cut"] += 1
                continue
            x = rng.random()
            if x < a.drop:
                n["dropped"] += 1
                continue
            x -= a.drop
            if x < a.corrupt:
                b = bytearray(data)
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
                data = bytes(b)
                n["corrupted"] += 1
            elif x - a.corrupt < a.reorder and held is None:
                held = data
                n["reordered"] += 1
                continue
            shadow_side.sendto(data, a.forward)
            if rng.random() < a.dup:
                shadow_side.sendto(data, a.forward)
                n["duplicated"] += 1
            if held is not None:
                shadow_side.sendto(held, a.forward)
                held = None
    print("fault_proxy: " + " ".join(f"{k}={v}" for k, v in n.items()), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
