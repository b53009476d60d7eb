#!/usr/bin/env python3
"""Whole-flight rollout position RMSE per excitation profile of a generated preset, by `ustar replay`.

Which manoeuvres a checkpoint's recursive drift comes from: the flights of one preset are
grouped by the excitation their manifest records (`episodes[].excitation.profile`:
elevator, aileron and rudder doublets, throttle steps, chirps), and each group's rollout
position RMSE is pooled over its flights' rollout steps (sqrt of the step-weighted mean of
the squared per-flight RMSE, as `ustar replay` pools a preset). The share column is the
group's part of the preset's summed squared error under the first model.

  .venv/bin/python scripts/rollout-by-excitation.py --data DATA [--preset id_test] MODEL...

DATA holds `<preset>.csv` and its manifest `<preset>.json` (`ustar-train datagen`).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import tempfile
from pathlib import Path

from ustar_train.cli import run_script
from ustar_train.errors import UserError

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("shift_study", ROOT / "scripts" / "shift-study.py")
study = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(study)  # type: ignore[union-attr]  # its `replay`: `ustar replay --json`


def profiles(manifest: dict) -> dict[int, str]:
    """Episode id -> excitation profile, from a datagen manifest."""
    return {int(e["episode_id"]): str(e["excitation"]["profile"]) for e in manifest["episodes"]}


def by_profile(report: dict, profile_of: dict[int, str]) -> dict[str, tuple[int, float, float]]:
    """Profile -> (flights, pooled rollout position RMSE m, summed squared error m^2 x steps)
    over the report's flights (`report.json` of `ustar replay`); a flight without a rollout
    (too short) is left out. Raises KeyError naming a flight whose episode the manifest lacks."""
    acc: dict[str, list[float]] = {}
    for f in report["flights"]:
        roll = f.get("rollout")
        if not roll or roll.get("position_rmse") is None:
            continue
        eid = int(f["episode_id"])
        if eid not in profile_of:
            raise KeyError(f"flight {f['name']}: episode {eid} is not in the manifest")
        steps = f["samples"] - report["model"]["history"]
        a = acc.setdefault(profile_of[eid], [0, 0.0, 0.0])
        a[0] += 1
        a[1] += steps
        a[2] += steps * roll["position_rmse"] ** 2
    return {p: (int(n), math.sqrt(sse / steps), sse) for p, (n, steps, sse) in sorted(acc.items())}


def table(names: list[str], groups: list[dict[str, tuple[int, float, float]]]) -> list[str]:
    """Markdown rows: profile, flights, each model's pooled RMSE, the first model's share."""
    total = sum(g[2] for g in groups[0].values()) or 1.0
    lines = ["| excitation | flights | " + " | ".join(f"{n} m" for n in names) + f" | share of {names[0]} |",
             "|---|---|" + "---|" * (len(names) + 1)]
    for p in sorted(set().union(*groups)):
        n = max(g.get(p, (0, 0.0, 0.0))[0] for g in groups)
        cells = [f"{g[p][1]:.2f}" if p in g else "-" for g in groups]
        share = groups[0][p][2] / total if p in groups[0] else 0.0
        lines.append(f"| {p} | {n} | " + " | ".join(cells) + f" | {share:.0%} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="checkpoint folders")
    ap.add_argument("--data", required=True, help="folder with <preset>.csv and <preset>.json")
    ap.add_argument("--preset", default="id_test", help="preset to break down (default: id_test)")
    a = ap.parse_args(argv)
    csv, man = Path(a.data) / f"{a.preset}.csv", Path(a.data) / f"{a.preset}.json"
    for p in (csv, man):
        if not p.is_file():
            raise UserError(f"{p}: no such file (ustar-train datagen --preset {a.preset})")
    profile_of = profiles(json.loads(man.read_text(encoding="utf-8")))
    with tempfile.TemporaryDirectory() as tmp:
        groups = [by_profile(study.replay(m, [csv], Path(tmp) / "r"), profile_of) for m in a.models]
    names = [Path(m).name for m in a.models]
    if len(set(names)) < len(names):  # two folders of one name: name them by their paths
        names = list(a.models)
    print("\n".join(table(names, groups)))
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, "rollout-by-excitation"))
