"""A ground station built on MAVSDK (`mavsdk` from PyPI, its bundled libcmavsdk, the
MavlinkDirect plugin) that reads back what `ustar shadow --republish` sends.

It listens on udpin://127.0.0.1:PORT as a ground station, waits for a system to appear
(ustar sends its HEARTBEAT on the republish link), subscribes to NAMED_VALUE_FLOAT,
DEBUG_VECT, DEBUG_FLOAT_ARRAY and STATUSTEXT through MavlinkDirect, and after --duration
seconds (or once every name in --expect has arrived) writes JSON to --out:
{"system_ids": [...], "component_ids": [...], "named": {name: last value},
 "vectors": {name: [x, y, z]}, "arrays": {name: count}, "statustext": [text, ...]}.

Usage: python mavsdk_listener.py --port PORT --out FILE [--duration 20]
       [--expect rmse_mdl,pred_vel,...]   (NAMED_VALUE_FLOAT or DEBUG_VECT names)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mavlink_direct import MavlinkDirect


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--expect", default="")
    a = ap.parse_args()
    expect = {e for e in a.expect.split(",") if e}
    got: dict = {"system_ids": set(), "component_ids": set(), "named": {}, "vectors": {},
                 "arrays": {}, "statustext": []}
    lock = threading.Lock()

    def on_message(m, _ud) -> None:
        try:
            f = json.loads(m.fields_json)
        except ValueError:
            return
        with lock:
            got["system_ids"].add(m.system_id)
            got["component_ids"].add(m.component_id)
            name = str(f.get("name", "")).rstrip("\x00")
            if m.message_name == "NAMED_VALUE_FLOAT":
                got["named"][name] = f.get("value")
            elif m.message_name == "DEBUG_VECT":
                got["vectors"][name] = [f.get("x"), f.get("y"), f.get("z")]
            elif m.message_name == "DEBUG_FLOAT_ARRAY":
                got["arrays"][name] = got["arrays"].get(name, 0) + 1
            elif m.message_name == "STATUSTEXT":
                got["statustext"].append(str(f.get("text", "")).rstrip("\x00"))

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    res = sdk.add_any_connection(f"udpin://127.0.0.1:{a.port}")
    print(f"mavsdk_listener: listening on {a.port}: {res}", flush=True)
    deadline = time.monotonic() + a.duration
    direct = None
    while time.monotonic() < deadline:
        if direct is None:
            systems = sdk.get_systems()
            if systems:
                direct = MavlinkDirect(systems[0])
                for msg in ("NAMED_VALUE_FLOAT", "DEBUG_VECT", "DEBUG_FLOAT_ARRAY", "STATUSTEXT"):
                    direct.subscribe_message(msg, on_message)
                print(f"mavsdk_listener: system {systems[0].get_system_id()} found", flush=True)
        with lock:
            have = set(got["named"]) | set(got["vectors"])
        if expect and expect <= have:
            break
        time.sleep(0.05)
    with lock:
        doc = {k: sorted(v) if isinstance(v, set) else v for k, v in got.items()}
    tmp = a.out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh)
    os.replace(tmp, a.out)
    # The C library's threads: leave without waiting on them.
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
