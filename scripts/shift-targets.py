#!/usr/bin/env python3
"""Issue 17's acceptance figures for checkpoints, beside a reference checkpoint, by `ustar replay`.

For each model: id_test one-step RMSE (all states) and rollout position RMSE, each as a
multiple of the reference's (target <= 1.25x), ood_wind rollout position RMSE (target <= 50 m)
and ood_param one-step body-velocity RMSE as a multiple of the model's own id_test figure
(target <= 1.5x). Pooled over each preset's flights, as the model cards report them. The last
column, the shortfall, is the sum over the four targets of max(0, ln(figure / target)): 0 when
all four are met; it ranks candidates that meet none (the e5-robust card's choice).

  .venv/bin/python scripts/shift-targets.py --work DATA [--reference models/e5-default] MODEL...

The data are those of scripts/shift-study.py (seed 42, generated under DATA where missing).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("shift_study", ROOT / "scripts" / "shift-study.py")
study = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(study)  # type: ignore[union-attr]


def figures(model: str, csv: dict[str, Path], tmp: Path) -> dict[str, float]:
    """The pooled figures the targets use."""
    def pooled(preset: str) -> dict:
        return study.replay(model, [csv[preset]], tmp / "r")["pooled"]

    idt, wind, par = pooled("id_test"), pooled("ood_wind"), pooled("ood_param")
    return {"id_all": idt["one_step"]["model"]["all"], "id_roll": idt["rollout"]["position_rmse"],
            "id_bv": idt["one_step"]["model"]["body_velocity"], "wind_roll": wind["rollout"]["position_rmse"],
            "param_bv": par["one_step"]["model"]["body_velocity"]}


TARGETS = {"id_all": 1.25, "id_roll": 1.25, "wind_roll": 50.0, "param_ratio": 1.5}


def shortfall(f: dict[str, float], ref: dict[str, float]) -> float:
    """Sum over the targets of max(0, ln(figure / target)) (the module doc)."""
    got = {"id_all": f["id_all"] / ref["id_all"], "id_roll": f["id_roll"] / ref["id_roll"],
           "wind_roll": f["wind_roll"], "param_ratio": f["param_bv"] / f["id_bv"]}
    return sum(max(0.0, math.log(got[k] / t)) for k, t in TARGETS.items())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="checkpoint folders")
    ap.add_argument("--reference", default=str(ROOT / "models" / "e5-default"),
                    help="the id_test reference (default: models/e5-default)")
    ap.add_argument("--work", required=True, help="data folder (presets generated there where missing)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        csv = study.ensure_data(Path(a.work))
        ref = figures(a.reference, csv, Path(tmp))
        print("| model | id_test one-step all (x ref) | id_test rollout m (x ref) | ood_wind rollout m "
              "| ood_param body vel. (x own id_test) | shortfall |")
        print("|---|---|---|---|---|---|")
        for m in [a.reference, *a.models]:
            f = ref if m == a.reference else figures(m, csv, Path(tmp))
            print(f"| {Path(m).name} | {f['id_all']:.4g} ({f['id_all'] / ref['id_all']:.2f}x) "
                  f"| {f['id_roll']:.4g} ({f['id_roll'] / ref['id_roll']:.2f}x) | {f['wind_roll']:.4g} "
                  f"| {f['param_bv']:.4g} ({f['param_bv'] / f['id_bv']:.2f}x) | {shortfall(f, ref):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
