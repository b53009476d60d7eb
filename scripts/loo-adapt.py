#!/usr/bin/env python3
"""Leave-one-flight-out evaluation of cross-airframe adaptation (docs/identification.md).

For each flight F of the given PX4 logs: `ustar identify` on the other flights (F held out
and only scored), `ustar-train finetune` of the identified checkpoint on the other flights
(the last of them held out for early stopping), then `ustar replay` of F with the zero-shot
parent, the identified and the fine-tuned checkpoints. Prints one table per held-out flight
and a pooled one: one-step RMSE per state group (checkpoint, its physics-only branch,
Persistence) and rollout RMSE at 1, 5 and 10 s. F is never used for fitting or early
stopping. Needs at least three flights.

    scripts/loo-adapt.py --parent models/e5-default --work target/loo \
        ../shared/data/ulog/fw_sitl_sih_px4v1.16_mission_01.ulg \
        ../shared/data/ulog/fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg \
        ../shared/data/mavlink/fw_sitl_sih_px4v1.16_mission_05.ulg

Slow (a fine-tune per flight): about 5 minutes per flight on two shared CPU cores with the
defaults; not part of the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GROUPS = ["body_velocity", "angular_rate", "attitude", "position", "all"]
HORIZONS = ["1", "5", "10"]


def sh(cmd: list[str], log: Path) -> None:
    print("+", " ".join(cmd), file=sys.stderr)
    with open(log, "a", encoding="utf-8") as f:
        env = {**os.environ, "PYTHONPATH": str(ROOT / "training")}
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if r.returncode != 0:
        sys.exit(f"loo-adapt: {' '.join(cmd)} failed with status {r.returncode}; see {log}")


def replay(ustar: str, model: Path, flight: Path, out: Path, log: Path) -> dict:
    sh([ustar, "replay", "--model", str(model), "--no-diagnostics", "--out", str(out), str(flight)], log)
    return json.loads((out / "report.json").read_text(encoding="utf-8"))["pooled"]


def rows(name: str, p: dict) -> list[tuple[str, list[float]]]:
    one, ro = p["one_step"], p["rollout"]
    out = [(name, [one["model"][g] for g in GROUPS] + [ro["horizons"].get(h, float("nan")) for h in HORIZONS]),
           (f"{name} physics-only", [one["physics"][g] for g in GROUPS]
            + [ro["physics"]["horizons"].get(h, float("nan")) for h in HORIZONS])]
    return out


def persistence(p: dict) -> tuple[str, list[float]]:
    one, ro = p["one_step"], p["rollout"]
    return ("Persistence", [one["persistence"][g] for g in GROUPS]
            + [ro["persistence"]["horizons"].get(h, float("nan")) for h in HORIZONS])


def table(title: str, lines: list[tuple[str, list[float]]]) -> str:
    head = ["predictor"] + [f"{g} 1-step" for g in GROUPS] + [f"rollout {h} s" for h in HORIZONS]
    s = f"\n{title}\n| " + " | ".join(head) + " |\n|" + "---|" * len(head) + "\n"
    for name, vals in lines:
        s += f"| {name} | " + " | ".join(f"{v:.5g}" for v in vals) + " |\n"
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flights", nargs="+", help="PX4 .ulg logs of one vehicle (at least three)")
    ap.add_argument("--parent", default="models/e5-default", help="zero-shot checkpoint (default models/e5-default)")
    ap.add_argument("--work", default="target/loo-adapt", help="work folder (default target/loo-adapt)")
    ap.add_argument("--mode", default="residual", choices=["heads", "residual", "full"], help="finetune --mode")
    ap.add_argument("--epochs", default="30", help="finetune --epochs (default 30, as models/e5-px4-sih)")
    ap.add_argument("--patience", default="4", help="finetune --patience (default 4)")
    ap.add_argument("--window-stride", default="4", help="finetune --window-stride (default 4)")
    ap.add_argument("--threads", default="1",
                    help="finetune --threads (default 1: on a machine shared with other jobs, more torch threads "
                         "than free cores made one fine-tune 10x slower)")
    ap.add_argument("--seed", default="42", help="finetune --seed (default 42)")
    ap.add_argument("--airframe", default="px4_sih_airplane", help="finetune --airframe (default px4_sih_airplane)")
    ap.add_argument("--ustar", default=str(ROOT / "target/release/ustar"), help="the ustar binary")
    ap.add_argument("--python", default=sys.executable, help="Python with ustar_train's requirements")
    a = ap.parse_args()
    flights = [Path(f) for f in a.flights]
    if len(flights) < 3:
        sys.exit("loo-adapt: give at least three flights (fit, early stopping, held out)")
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    log = work / "loo-adapt.log"
    csv = work / "csv"
    sh([a.ustar, "import", *map(str, flights), "--out", str(csv)], log)
    csvs = {f: sorted(csv.glob(f"{f.stem}.*.csv")) for f in flights}
    pooled: dict[str, list[list[float]]] = {}
    for f in flights:
        others = [o for o in flights if o != f]
        d = work / f.stem
        ident, tuned = d / "identified", d / "finetuned"
        sh([a.ustar, "identify", "--model", a.parent, "--flights", *map(str, others), "--holdout", str(f),
            "--out", str(ident)], log)
        data = [str(c) for o in others[:-1] for c in csvs[o]]
        hold = [str(c) for c in csvs[others[-1]]]
        sh([a.python, "-m", "ustar_train.cli", "finetune", "--model", str(ident), "--data", *data, "--holdout", *hold,
            "--out", str(tuned), "--mode", a.mode, "--epochs", a.epochs, "--seed", a.seed, "--patience", a.patience,
            "--window-stride", a.window_stride, "--threads", a.threads, "--airframe", a.airframe], log)
        lines = []
        for name, m in (("zero-shot", Path(a.parent)), ("identified", ident), ("fine-tuned", tuned)):
            p = replay(a.ustar, m, f, d / f"replay-{name}", log)
            lines += rows(name, p)
        lines.append(persistence(p))
        print(table(f"Held out {f.name} (fit: {', '.join(o.name for o in others)})", lines))
        for name, vals in lines:
            pooled.setdefault(name, []).append(vals)
    mean = [(n, [sum(c) / len(c) for c in zip(*v, strict=True)]) for n, v in pooled.items()]
    print(table(f"Mean over the {len(flights)} held-out flights", mean))
    return 0


if __name__ == "__main__":
    sys.exit(main())
