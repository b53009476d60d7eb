"""Replays a MAVLink .tlog to a live `ustar shadow` link: UDP, TCP (either side connects)
or a pseudo-terminal standing in for a serial port.

A .tlog record is an 8-byte big-endian UNIX timestamp in microseconds and one raw MAVLink
frame (v1 0xFE or v2 0xFD; a v2 frame is 12 + payload bytes, + 13 when signed). Frames are
sent at --speed times the recorded pace (0: as fast as possible), one datagram per frame
over UDP, as a byte stream otherwise. Whatever the other side sends back is read and
dropped. Only 127.0.0.1 is accepted.

--target forms:
  udp:127.0.0.1:PORT (or 127.0.0.1:PORT)   send datagrams to the shadow's udpin
  tcp-connect:127.0.0.1:PORT               connect to the shadow's tcpin
  tcp-listen:127.0.0.1:PORT                accept the shadow's tcpout
  pty                                      open a pseudo-terminal, print its device path
                                           on the first stdout line, wait --pty-wait s
                                           for the shadow to open it (serial:DEVICE:BAUD)
Prints the number of frames sent on stderr.
"""
from __future__ import annotations

import argparse
import os
import socket
import struct
import sys
import threading
import time
import tty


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
            raise SystemExit(f"tlog_send: no frame start at byte {pos + 8}")
        if pos + 8 + n > len(data):
            return
        yield ts, data[pos + 8:pos + 8 + n]
        pos += 8 + n


def loopback(hostport: str) -> tuple[str, int]:
    """Splits HOST:PORT, refusing anything but 127.0.0.1."""
    host, port = hostport.rsplit(":", 1)
    if host != "127.0.0.1":
        raise SystemExit("tlog_send: only 127.0.0.1 targets are allowed")
    return host, int(port)


def drain(read) -> None:
    """Reads and drops what the shadow sends back, until the link closes."""
    def run():
        try:
            while read(4096):
                pass
        except OSError:
            pass
    threading.Thread(target=run, daemon=True).start()


def open_sender(target: str, pty_wait: float):
    """Returns (send(frame), close()) for the target."""
    kind, _, rest = target.partition(":")
    if kind not in ("udp", "tcp-connect", "tcp-listen", "pty"):
        kind, rest = "udp", target
    if kind == "udp":
        addr = loopback(rest)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        return (lambda f: sock.sendto(f, addr)), sock.close
    if kind == "tcp-connect":
        addr = loopback(rest)
        deadline = time.monotonic() + 10
        while True:
            try:
                sock = socket.create_connection(addr, timeout=5)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        drain(sock.recv)
        return sock.sendall, sock.close
    if kind == "tcp-listen":
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(loopback(rest))
        srv.listen(1)
        srv.settimeout(20)
        sock, _ = srv.accept()
        srv.close()
        drain(sock.recv)
        return sock.sendall, sock.close
    master, slave = os.openpty()
    tty.setraw(slave)
    print(os.ttyname(slave), flush=True)
    time.sleep(pty_wait)
    drain(lambda n: os.read(master, n))

    def send(frame: bytes) -> None:
        view = memoryview(frame)
        while view:
            view = view[os.write(master, view):]

    def close() -> None:
        # let the shadow read what is buffered before the terminal goes away
        time.sleep(0.5)
        os.close(master)
        os.close(slave)
    return send, close


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tlog", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--pty-wait", type=float, default=1.5)
    a = ap.parse_args()
    data = open(a.tlog, "rb").read()
    send, close = open_sender(a.target, a.pty_wait)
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
        send(frame)
        sent += 1
    close()
    print(f"tlog_send: sent {sent} frames", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
