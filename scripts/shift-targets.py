#!/usr/bin/env python3
"""Issue 17's acceptance figures for checkpoints, beside a reference checkpoint, by `ustar replay`.

For each model: id_test one-step RMSE (all states) and rollout position RMSE, each as a
multiple of the reference's (target <= 1.25x), ood_wind rollout position RMSE (target <= 50 m)
and ood_param one-step body-velocity RMSE as a multiple of the model's own id_test figure
(target <= 1.5x). Pooled over each preset's flights, as the model cards report them.

  .venv/bin/python scripts/shift-targets.py --work DATA [--reference models/e5-default] MODEL...

The data are those of scripts/shift-study.py (seed 42, generated under DATA where missing).
"""

from __future__ import annotations

import argparse
import importlib.util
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
              "| ood_param body vel. (x own id_test) |")
        print("|---|---|---|---|---|")
        for m in [a.reference, *a.models]:
            f = ref if m == a.reference else figures(m, csv, Path(tmp))
            print(f"| {Path(m).name} | {f['id_all']:.4g} ({f['id_all'] / ref['id_all']:.2f}x) "
                  f"| {f['id_roll']:.4g} ({f['id_roll'] / ref['id_roll']:.2f}x) | {f['wind_roll']:.4g} "
                  f"| {f['param_bv']:.4g} ({f['param_bv'] / f['id_bv']:.2f}x) |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
