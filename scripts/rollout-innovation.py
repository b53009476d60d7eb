#!/usr/bin/env python3
"""What a rollout's innovation inputs carry, and what that costs: whole-flight rollout position
RMSE of one checkpoint with innovation inputs under four rules for its predicted samples.

A recursive rollout measures nothing, so its predicted samples have no innovation of their own
(docs/checkpoint-format.md 3a). The rules, per preset, pooled over its flights as `ustar replay`
pools them (the RMSE over every predicted sample and the three position components):
- `own`: the checkpoint's rule (none, or with `architecture.innovation_context` the warm
  start's mean), what `ustar replay` reports;
- `none`: predictions carry no innovation;
- `warm-mean`: predictions carry the mean innovation of the warm start (the
  `--innovation-context` rule, applied even to a checkpoint not trained with it);
- `measured`: every window step carries the innovation of the recorded flight at that step.
  This reads recorded states the rollout does not have: a bound on what the innovation's
  information is worth to this checkpoint, not a predictor.

  .venv/bin/python scripts/rollout-innovation.py --data DATA --model DIR [--presets id_test] [--rules own,none,...]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

import numpy as np
import torch

from ustar_train.cli import run_script
from ustar_train.errors import UserError
from ustar_train.evaluate import read_flights
from ustar_train.export import load_checkpoint

RULES = ("own", "none", "warm-mean", "measured")


@contextlib.contextmanager
def _context(model, on: bool):
    """The checkpoint with `innovation_context` set to `on` for the block."""
    was = model.cfg.innovation_context
    model.cfg.innovation_context = on
    try:
        yield
    finally:
        model.cfg.innovation_context = was


def _measured_rollout(model, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """The rollout with every window step's innovation taken from the recorded flight `x`."""
    H, n = model.cfg.history, x.shape[1]
    rec = model.innovation(x, u, w)  # [B, n, 6]; rec[:, k] is the step from k-1 to k
    buf, preds = x[:, :H], []
    for k in range(n - H):
        i = rec[:, k:k + H].clone()
        i[:, 0] = 0  # a window's first step has none (3a)
        model.innovation = lambda *a, i=i, **kw: i  # noqa: E731 (the one input replaced)
        try:
            mu = model(buf[:, -H:], u[:, k:k + H], w[:, k:k + H], logvar=False)["mean"]
        finally:
            del model.innovation
        preds.append(mu)
        buf = torch.cat([buf[:, 1:], mu[:, None]], 1)
    return torch.stack(preds, 1)


def rollout(model, eps, rule: str) -> np.ndarray:
    """Squared position errors of every predicted sample of every flight, [samples, 3]."""
    H, out = model.cfg.history, []
    by_len: dict[int, list] = {}
    for ep in eps:
        by_len.setdefault(len(ep), []).append(ep)
    for n, group in by_len.items():
        x, u, w = (torch.as_tensor(np.stack([getattr(e, k) for e in group])) for k in ("x", "u", "w"))
        with torch.no_grad():
            if rule == "measured":
                pred = _measured_rollout(model, x, u, w)
            elif rule == "own":
                pred, _ = model.rollout(x[:, :H], u, w, n - H)
            else:
                with _context(model, rule == "warm-mean"):
                    pred, _ = model.rollout(x[:, :H], u, w, n - H)
        out.append(((pred[..., 9:12] - x[:, H:, 9:12]) ** 2).reshape(-1, 3).numpy())
    return np.concatenate(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="episode folder (ustar-train datagen output)")
    ap.add_argument("--model", required=True, help="checkpoint folder with innovation inputs")
    ap.add_argument("--presets", default="id_test", help="presets, comma-separated (default: id_test)")
    ap.add_argument("--rules", default=",".join(RULES), help=f"rules, comma-separated (default: {','.join(RULES)})")
    args = ap.parse_args(argv)
    rules = [r for r in args.rules.split(",") if r]
    bad = [r for r in rules if r not in RULES]
    if bad:
        raise UserError(f"--rules: unknown rule {bad[0]!r}; expected some of {', '.join(RULES)}")
    torch.set_num_threads(1)
    model, _ = load_checkpoint(args.model)
    if not model.cfg.innovation:
        raise UserError(f"{args.model}: the checkpoint has no innovation inputs (architecture.innovation)")
    model = model.double().eval()
    H = model.cfg.history
    print(f"whole-flight rollout position RMSE, m ({Path(args.model).name}, warm start H = {H}, flights pooled)")
    print("| preset | flights | " + " | ".join(rules) + " |")
    print("|---|---|" + "---|" * len(rules))
    for preset in [p for p in args.presets.split(",") if p]:
        eps, _, found = read_flights(Path(args.data), preset)
        if not eps:
            raise UserError(f"{args.data}: no {preset} flights (found {', '.join(found) or 'none'})")
        short = [e.id for e in eps if len(e) <= H]
        if short:
            raise UserError(f"{args.data}: {preset} flight {short[0]} has no more samples than H = {H}")
        cells = [f"{np.sqrt(rollout(model, eps, r).mean()):.2f}" for r in rules]
        print(f"| {preset} | {len(eps)} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, "rollout-innovation.py"))
