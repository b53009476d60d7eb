#!/usr/bin/env python3
"""Each wind source of the SIH fixed-wing logs against the ground truth (issue 19).

Truth: the SIH_WIND_N / SIH_WIND_E parameters (the patched SIH of mission_03_windpatch);
absent = 0 (stock v1.16 SIH has no wind). Compared over the airborne time only
(vehicle_land_detected.landed == 0). Prints per log and source: mean N/E error and
the RMS of the horizontal error vector, in m/s.
Usage: .venv/bin/python scripts/wind-source-evidence.py [LOG.ulg ...]
"""
import glob
import os
import sys

import numpy as np
from pyulog import ULog

here = os.path.dirname(os.path.abspath(__file__))
shared = os.path.join(here, "..", "..", "shared", "data")  # the shared data folder beside the checkout
found = (
    glob.glob(os.path.join(shared, "ulog", "fw_sitl_sih_*.ulg"))
    + glob.glob(os.path.join(shared, "mavlink", "fw_sitl_sih_*.ulg"))
    + glob.glob(os.path.join(here, "..", "tests/data/ulog/fw_sitl_*.ulg"))
)
# one path per log name: the repository's copy of mission_03 is the shared file
default = sorted({os.path.basename(p): p for p in found}.values(), key=os.path.basename)
logs = sys.argv[1:] or default


def airborne(u, t):
    ld = [d for d in u.data_list if d.name == "vehicle_land_detected"]
    if not ld:
        return np.ones_like(t, dtype=bool)
    lt, landed = ld[0].data["timestamp"], ld[0].data["landed"]
    i = np.searchsorted(lt, t, side="right") - 1
    return (i >= 0) & (landed[np.clip(i, 0, None)] == 0)


print(f"{'log':52} {'source':30} {'n':>5} {'truth N,E':>12} {'mean err N':>10} {'mean err E':>10} {'RMS err':>8}")
for f in logs:
    u = ULog(f, ["airspeed_wind", "wind", "wind_estimate", "vehicle_land_detected"])
    tn = u.initial_parameters.get("SIH_WIND_N", 0.0)
    te = u.initial_parameters.get("SIH_WIND_E", 0.0)
    for d in sorted(u.data_list, key=lambda d: (d.name, d.multi_id)):
        if d.name == "vehicle_land_detected":
            continue
        t = d.data["timestamp"]
        m = airborne(u, t)
        n = d.data["windspeed_north"][m] - tn
        e = d.data["windspeed_east"][m] - te
        ok = np.isfinite(n) & np.isfinite(e)
        n, e = n[ok], e[ok]
        name = f"{d.name}[{d.multi_id}]"
        if "source" in d.data:
            vals, cnt = np.unique(d.data["source"], return_counts=True)
            name += f" source {int(vals[np.argmax(cnt)])}"
        rms = float(np.sqrt(np.mean(n * n + e * e))) if len(n) else float("nan")
        print(
            f"{os.path.basename(f):52} {name:30} {len(n):5d} {tn:+5.1f},{te:+5.1f} "
            f"{np.mean(n):+10.2f} {np.mean(e):+10.2f} {rms:8.2f}"
        )
