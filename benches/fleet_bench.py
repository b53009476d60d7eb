#!/usr/bin/env python3
"""Benchmark: N copies of the bundled flights replayed with two checkpoints, one process
(`ustar replay --threads W`) against `ustar-train fleet` on a local Ray with W workers, in
one run. Two batches: the bundled sample CSVs (flights per minute) and the repository's
fixed-wing PX4 logs (flights per minute and seconds per GB of ULog). Each pair of runs is
checked to give the same report.json bytes. Not a test (minutes); run it by hand:

    cargo build --release
    .venv/bin/python benches/fleet_bench.py [--copies 4] [--workers 2] [--no-rollout]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODELS = ["models/e5-default", "models/e2-gru"]
# Fixed-wing logs that give flights (the trimmed 5-topic log gives none).
ULOGS = ["fw_real_v1.11_f16rc_manual_actctl0.ulg", "fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg"]


def build(dst: str, copies: int) -> tuple[list[str], list[str]]:
    """Copies of the sample CSVs and of the PX4 logs; returns both file lists."""
    csvs, ulgs = [], []
    samples = sorted(glob.glob(os.path.join(ROOT, "data", "samples", "*.csv")))
    for k in range(copies):
        os.makedirs(os.path.join(dst, "csv", f"c{k}"))
        os.makedirs(os.path.join(dst, "ulg", f"c{k}"))
        for s in samples:
            p = os.path.join(dst, "csv", f"c{k}", f"{k}_{os.path.basename(s)}")
            shutil.copy(s, p)
            csvs.append(p)
        for u in ULOGS:
            p = os.path.join(dst, "ulg", f"c{k}", f"{k}_{u}")
            shutil.copy(os.path.join(ROOT, "tests", "data", "ulog", u), p)
            ulgs.append(p)
    return csvs, ulgs


def timed(cmd: list[str], env: dict | None = None) -> float:
    t = time.monotonic()
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    secs = time.monotonic() - t
    if p.returncode not in (0, 4):
        sys.exit(f"fleet_bench: {' '.join(cmd[:3])} ... exited {p.returncode}: {p.stderr[-2000:]}")
    return secs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--copies", type=int, default=4, help="copies of each flight (default 4)")
    ap.add_argument("--workers", type=int, default=2, help="threads / Ray workers (default 2)")
    ap.add_argument("--no-rollout", action="store_true", help="one-step only")
    ap.add_argument("--ustar", default=os.path.join(ROOT, "target", "release", "ustar"))
    a = ap.parse_args()
    if not os.path.isfile(a.ustar):
        sys.exit(f"fleet_bench: {a.ustar}: build it first (cargo build --release)")
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "training"), USTAR_BIN=a.ustar)
    models = [x for m in MODELS for x in ("--model", m)]
    extra = ["--no-rollout"] if a.no_rollout else []
    with tempfile.TemporaryDirectory(prefix="ustar-fleet-bench-") as td:
        csvs, ulgs = build(td, a.copies)
        print(f"fleet_bench: {a.copies} copies, checkpoints {', '.join(MODELS)}, "
              f"{a.workers} threads / workers, rollout {'off' if a.no_rollout else 'on'}")
        for name, files in [("sample CSVs", csvs), ("PX4 ULogs", ulgs)]:
            gb = sum(os.path.getsize(f) for f in files) / 1e9
            one = os.path.join(td, f"one-{name[:3]}")
            fleet = os.path.join(td, f"fleet-{name[:3]}")
            s1 = timed([a.ustar, "replay", "--threads", str(a.workers), *models, *extra, "--out", one, "--", *files])
            s2 = timed([sys.executable, "-c", "import sys; from ustar_train.cli import main; sys.exit(main())",
                        "fleet", "--workers", str(a.workers), *models, *extra, "--out", fleet,
                        *[x for f in files for x in ("--inputs", f)]], env=env)
            with open(os.path.join(one, "report.json"), "rb") as f:
                ref = f.read()
            with open(os.path.join(fleet, "report.json"), "rb") as f:
                same = f.read() == ref
            flights = len(json.loads(ref)["flights"])
            for label, s in [("one process", s1), (f"local Ray, {a.workers} workers", s2)]:
                line = f"  {name}: {len(files)} files, {flights} flights, {label}: {s:.1f} s, " \
                       f"{60.0 * flights / s:.1f} flights/min"
                if name == "PX4 ULogs":
                    line += f", {s / gb:.1f} s/GB of ULog ({gb * 1e3:.0f} MB)"
                print(line)
            print(f"  {name}: report.json identical: {same}")


if __name__ == "__main__":
    main()
