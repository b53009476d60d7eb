#!/usr/bin/env python3
"""Where the nominal physics prior fails: the residual that `ustar-train train --oversample` ranks.

For the training splits given, with scalers fitted on them as training fits them: the prior's
constant offset per derivative (the mean of (xdot_ref - f6dof) / S_xdot over all samples),
each split's share of the windows in the top quarter of the offset-free window residual
(`WindowSet.prior_residual`), and the correlation of that residual with the wind magnitude
and with its change per sample at the window's end.

  .venv/bin/python scripts/prior-residual.py --data DATA [--splits id_train,wide_train,wide_calm_train]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from ustar_train.cli import run_script
from ustar_train.episodes import read_dir
from ustar_train.errors import UserError
from ustar_train.model import build_model, fit_scalers
from ustar_train.train import OVERSAMPLE_QUANTILE, WindowSet, high_residual

DERIVATIVES = ("du", "dv", "dw", "dp", "dq", "dr")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="episode folder (ustar-train datagen output)")
    ap.add_argument("--splits", default="id_train,wide_train,wide_calm_train",
                    help="training splits, comma-separated (default: e5-robust's)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    groups = read_dir(args.data)
    splits = [s for s in args.splits.split(",") if s]
    missing = [s for s in splits if not groups.get(s)]
    if missing:
        raise UserError(f"{args.data}: no {', '.join(missing)} episodes (found {sorted(groups)})")
    eps = [e for s in splits for e in groups[s]]
    model = build_model("e5")
    fit_scalers(model, eps, model.cfg.dt)
    ws = WindowSet(eps, model.cfg.history, 8, model.cfg.dt)
    scale = model.scaler.xdot_scale[:6].double().numpy()
    e = ws.prior_error(model.physics, scale)
    print(f"{len(eps)} flights, {len(ws)} windows (H = {ws.H}, K = 8)")
    print("prior offset, mean (xdot_ref - f6dof) / S_xdot: "
          + ", ".join(f"{n} {m:+.3g}" for n, m in zip(DERIVATIVES, e.mean(0), strict=True)))
    print("spread about it, std: " + ", ".join(f"{n} {v:.3g}" for n, v in zip(DERIVATIVES, e.std(0), strict=True)))
    r = ws.prior_residual(model.physics, scale)
    high = high_residual(r)
    print(f"share of each split's windows in the top {1 - OVERSAMPLE_QUANTILE:.0%} of the residual: "
          + ", ".join(f"{s} {high[ws.split == s].mean():.1%}" for s in splits))
    t = ws.ends
    wind = np.linalg.norm(ws.w[t], axis=1)
    dwind = np.linalg.norm(ws.w[t] - ws.w[t - 1], axis=1)
    print(f"correlation of the window residual with |wind| {np.corrcoef(r, wind)[0, 1]:.3f}, "
          f"with |wind change per sample| {np.corrcoef(r, dwind)[0, 1]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, "prior-residual"))
