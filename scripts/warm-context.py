#!/usr/bin/env python3
"""What a rollout's warm start tells a checkpoint about the airframe it flies.

A checkpoint with `innovation_context` carries, on every predicted sample of a rollout, the
mean innovation of its warm start (`UStarModel.warm_context`: what the prior missed over the
first H samples, six scaled accelerations). This script computes that context for every
flight of the presets named and sets it beside the airframe the manifest says was drawn
(`params.mass_scale`, `aero_scale`, `density_scale`). Per component it prints the R^2 of a
least-squares line on mass / (aero x density), the ratio a trim fixes, and how much adding
the mass itself raises it: where the second is near zero, the warm start cannot tell two
airframes of the same ratio apart.

  .venv/bin/python scripts/warm-context.py --data DATA --model MODEL [--presets id_test,param_s2,ood_param]

DATA holds `<preset>.csv` and its manifest `<preset>.json` (`ustar-train datagen`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from ustar_train.cli import run_script
from ustar_train.episodes import read_split_file
from ustar_train.errors import UserError
from ustar_train.export import load_checkpoint

COMPONENTS = ["u_dot", "v_dot", "w_dot", "p_dot", "q_dot", "r_dot"]


def contexts(model, eps) -> np.ndarray:
    """The warm-start context of every flight, [flights, 6] (the model's own rule), in one batch."""
    H = model.cfg.history
    x, u, w = (torch.as_tensor(np.stack([getattr(ep, k)[:H] for ep in eps])) for k in ("x", "u", "w"))
    with torch.no_grad():
        return model.warm_context(x, u, w).numpy()


def airframes(manifest: dict, ids: list[int]) -> np.ndarray:
    """[mass, aero, density] scales of the episodes `ids`, from a datagen manifest."""
    by_id = {int(e["episode_id"]): e["params"] for e in manifest["episodes"]}
    missing = [i for i in ids if i not in by_id]
    if missing:
        raise KeyError(f"episode {missing[0]} is not in the manifest")
    return np.array([[by_id[i]["mass_scale"], by_id[i]["aero_scale"], by_id[i]["density_scale"]] for i in ids])


def r2(y: np.ndarray, cols: list[np.ndarray]) -> float:
    """R^2 of the least-squares fit of y on an intercept and `cols`; 0 where y is constant."""
    X = np.column_stack([np.ones_like(y)] + cols)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    ss = float(((y - y.mean()) ** 2).sum())
    return 0.0 if ss == 0.0 else 1.0 - float(((y - X @ coef) ** 2).sum()) / ss


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="episode folder (ustar-train datagen output)")
    ap.add_argument("--model", required=True, help="checkpoint folder with innovation_context")
    ap.add_argument("--presets", default="id_test,param_s2,ood_param",
                    help="presets, comma-separated (default: id_test,param_s2,ood_param)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    model, _ = load_checkpoint(args.model)
    if not model.cfg.innovation_context:
        raise UserError(f"{args.model}: the checkpoint carries no warm-start context (architecture.innovation_context)")
    model = model.double().eval()
    H = model.cfg.history
    ctx, air = [], []
    lines = [f"warm-start context ({Path(args.model).name}, H = {H}), scaled innovation, "
             "mean (SD) over each preset's flights",
             "| preset | flights | " + " | ".join(COMPONENTS) + " |", "|---|---|" + "---|" * len(COMPONENTS)]
    for preset in [p for p in args.presets.split(",") if p]:
        eps = read_split_file(args.data, preset, H)
        mpath = Path(args.data) / f"{preset}.json"
        try:
            manifest = json.loads(mpath.read_text())
            a = airframes(manifest, [e.id for e in eps])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise UserError(f"{mpath}: {e}") from None
        c = contexts(model, eps)
        ctx.append(c)
        air.append(a)
        cells = [f"{m:.3f} ({s:.3f})" for m, s in zip(c.mean(0), c.std(0), strict=True)]
        lines.append(f"| {preset} | {len(eps)} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    c, a = np.concatenate(ctx), np.concatenate(air)
    ratio = a[:, 0] / (a[:, 1] * a[:, 2])
    print(f"\nR^2 over all {len(c)} flights of a line in mass / (aero x density), and what adding the mass adds")
    print("| component | R^2 on the ratio | + mass |")
    print("|---|---|---|")
    for k, name in enumerate(COMPONENTS):
        base = r2(c[:, k], [ratio])
        print(f"| {name} | {base:.3f} | {r2(c[:, k], [ratio, a[:, 0]]) - base:+.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, "warm-context.py"))
