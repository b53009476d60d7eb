#!/usr/bin/env python3
"""Builds a replay batch of at least 50 inputs in OUT (a fresh folder, e.g. under /tmp; never
committed): copies and cuts of the bundled sample flights, the repository's fixed-wing PX4
logs (and the shared ones beside the checkout when present), one ulog2csv folder, a
truncated log, and a few corrupt or unusable inputs (random bytes, a renamed column, an
empty file, multicopter logs), spread over nested folders. Deterministic (seed 42).

    .venv/bin/python scripts/make-batch.py OUT [--copies K]

Then, e.g. (the second run reads everything from the cache and prints its time):

    ustar replay --model models/e5-default --model models/e2-gru --cache C --out R OUT
"""

import argparse
import glob
import os
import random
import shutil
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SHARED = os.path.join(ROOT, "..", "shared", "data", "ulog")  # the shared logs beside the checkout


def cut_csv(src, dst, keep):
    """The header and the first `keep` fraction of the rows."""
    with open(src) as f:
        lines = f.readlines()
    n = max(2, int((len(lines) - 1) * keep))
    with open(dst, "w") as f:
        f.writelines(lines[: 1 + n])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="folder to create (must not exist)")
    ap.add_argument("--copies", type=int, default=5, help="copies of each sample CSV (default 5)")
    a = ap.parse_args()
    if os.path.exists(a.out):
        sys.exit(f"make-batch: {a.out} exists; give a new folder")
    rng = random.Random(42)
    samples = sorted(glob.glob(os.path.join(ROOT, "data", "samples", "*.csv")))
    made = []

    def dst(*parts):
        p = os.path.join(a.out, *parts)
        os.makedirs(os.path.dirname(p), exist_ok=True)
        made.append(p)
        return p

    for k in range(a.copies):
        for s in samples:
            shutil.copy(s, dst(f"copies/c{k}", f"{k}_{os.path.basename(s)}"))
    for s in samples:
        stem = os.path.splitext(os.path.basename(s))[0]
        cut_csv(s, dst("cuts", f"{stem}_half.csv"), 0.5)
        cut_csv(s, dst("cuts/deep", f"{stem}_fifth.csv"), 0.2)
    ulogs = sorted(glob.glob(os.path.join(ROOT, "tests", "data", "ulog", "*.ulg")))
    shared = sorted(glob.glob(os.path.join(SHARED, "fw_sitl_sih_*mission_01*.ulg")))
    for u in ulogs + shared:
        name = os.path.basename(u)
        sub = "px4/fixed_wing" if name.startswith("fw_") else "px4/other"  # mc/vtol: refused
        shutil.copy(u, dst(sub, name))
    fw = [u for u in ulogs if os.path.basename(u).startswith("fw_real_v1.11")]
    if fw:
        # A truncated copy (60 % of the bytes) and a ulog2csv folder of the same log.
        with open(fw[0], "rb") as f:
            b = f.read()
        with open(dst("px4/cut", "truncated_60pct.ulg"), "wb") as f:
            f.write(b[: int(len(b) * 0.6)])
        ulog2csv = os.path.join(os.path.dirname(sys.executable), "ulog2csv")
        if os.path.exists(ulog2csv):
            folder = os.path.join(a.out, "px4", "ulog2csv", "fw_real_v1.11")
            os.makedirs(folder)
            subprocess.run([ulog2csv, "-o", folder, fw[0]], check=True, capture_output=True)
            made.append(folder)
    # Corrupt or unusable inputs.
    with open(dst("bad", "random_bytes.ulg"), "wb") as f:
        f.write(b"ULog\x01\x12\x35" + bytes(rng.randrange(256) for _ in range(20000)))
    with open(samples[0]) as f:
        text = f.read()
    with open(dst("bad", "renamed_column.csv"), "w") as f:
        f.write(text.replace(",u,", ",u_renamed,", 1))
    open(dst("bad/deep", "empty.csv"), "w").close()
    with open(dst("bad", "garbage.csv"), "w") as f:
        f.write("".join(rng.choice("abc,;1\n") for _ in range(5000)))
    print(f"{len(made)} inputs in {a.out}")


if __name__ == "__main__":
    main()
