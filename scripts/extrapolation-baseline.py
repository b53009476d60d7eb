#!/usr/bin/env python3
"""What the recorded history alone predicts: one-step body-velocity RMSE of Persistence and of
linear extrapolation, per preset, beside a model's.

A one-step prediction of the body velocity (u, v, w) at sample t+1 from the window ending at t:
Persistence `v_t`; linear extrapolation `2 v_t - v_{t-1}` (the last acceleration held); and,
with `--model`, the checkpoint's one-step mean (ustar_train.evaluate) and, for a checkpoint
with a physics prior, the prior with its last innovation held (a disturbance observer with
no learning): `v_t + dt (f6dof(x_t) + i_t)`, `i_t = (v_t - v_{t-1}) / dt - f6dof(x_{t-1})`,
with the checkpoint's learned scales (docs/checkpoint-format.md 3a). The windows are the
replay's (t = H-1 .. N-2, H from the model, else 50), so the figures compare with
`ustar replay`'s one-step body-velocity RMSE. A model that loses to linear extrapolation is
not reading the acceleration its window holds; one that loses to the held prior is not
reading what its prior misses. For a checkpoint with the held innovation
(`architecture.innovation_hold`), a last column gives the same checkpoint with its
`innovation_gain` zeroed: how much of the model's one-step accuracy the hold carries.

  .venv/bin/python scripts/extrapolation-baseline.py --data DATA [--model DIR] [--presets id_test,ood_param]
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import torch

from ustar_train.cli import run_script
from ustar_train.errors import UserError
from ustar_train.evaluate import one_step_predictions, read_flights
from ustar_train.export import load_checkpoint
from ustar_train.model import INNOV_DIM, ModelConfig

DEFAULT_PRESETS = "id_test,id_test_nominal,ood_wind,ood_param,param_s3,param_s4"


def rmse(sq: list[np.ndarray]) -> float:
    """Root of the mean over every pooled sample and component."""
    return float(np.sqrt(np.concatenate(sq).mean()))


def held_prior(model, ep, H: int) -> np.ndarray:
    """`v_t + dt (f6dof(x_t) + i_t)` for t = H-1 .. N-2 (body velocity, [N-H, 3]), with
    `UStarModel.innovation` over the whole flight as one window (unscaled)."""
    x, u, w = (torch.as_tensor(a, dtype=torch.float64) for a in (ep.x, ep.u, ep.w))
    with torch.no_grad():
        f = model.physics(x, u, w)[:, :3].numpy()
        i = (model.innovation(x[None], u[None], w[None])[0] * model.scaler.xdot_scale[:INNOV_DIM])[:, :3].numpy()
    t = np.arange(H - 1, len(ep) - 1)
    return ep.x[t, :3] + model.cfg.dt * (f[t] + i[t])


def one_step_velocity(model, ep) -> np.ndarray:
    """The checkpoint's one-step body-velocity means, [N-H, 3]."""
    with torch.no_grad():
        return one_step_predictions(model, ep)["mean"][:, :3]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="episode folder (ustar-train datagen output)")
    ap.add_argument("--model", default=None, help="checkpoint folder to compare (default: none)")
    ap.add_argument("--presets", default=DEFAULT_PRESETS, help=f"presets, comma-separated (default: {DEFAULT_PRESETS})")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    model = None
    H = ModelConfig.history
    if args.model:
        model, _ = load_checkpoint(args.model)
        model = model.double().eval()
        H = model.cfg.history
    print(f"one-step body-velocity RMSE, m/s (windows of H = {H}, flights pooled)")
    held = model is not None and model.comp["physics"]
    off = None
    if model is not None and model.cfg.innovation_hold:
        off = copy.deepcopy(model)
        with torch.no_grad():
            off.innovation_gain.zero_()
    print("| preset | flights | Persistence | linear extrapolation |" + (" prior, innovation held |" if held else "")
          + (" model |" if model else "") + (" model, hold gain 0 |" if off else ""))
    print("|---|---|---|---|" + ("---|" if held else "") + ("---|" if model else "") + ("---|" if off else ""))
    for preset in [p for p in args.presets.split(",") if p]:
        eps, _, found = read_flights(Path(args.data), preset)
        if not eps:
            raise UserError(f"{args.data}: no {preset} flights (found {', '.join(found) or 'none'})")
        per, lin, hold, mod, mod_off = [], [], [], [], []
        for ep in eps:
            if len(ep) <= H:
                raise UserError(f"{args.data}: {preset} flight {ep.id} has {len(ep)} samples, "
                                f"not more than H = {H}")
            v = ep.x[:, :3]
            tgt, now, before = v[H:], v[H - 1:-1], v[H - 2:-2]
            per.append((tgt - now) ** 2)
            lin.append((tgt - (2 * now - before)) ** 2)
            if held:
                hold.append((tgt - held_prior(model, ep, H)) ** 2)
            if model is not None:
                mod.append((one_step_velocity(model, ep) - tgt) ** 2)
            if off is not None:
                mod_off.append((one_step_velocity(off, ep) - tgt) ** 2)
        row = f"| {preset} | {len(eps)} | {rmse(per):.6f} | {rmse(lin):.6f} |"
        print(row + (f" {rmse(hold):.6f} |" if held else "") + (f" {rmse(mod):.6f} |" if model else "")
              + (f" {rmse(mod_off):.6f} |" if off else ""))
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, "extrapolation-baseline"))
