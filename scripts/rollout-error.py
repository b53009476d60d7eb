#!/usr/bin/env python3
"""How one flight's recursive rollout error grows, state by state: the predicted minus the
recorded state at chosen times, for one or more checkpoints.

The rollout is the checkpoint's own (`UStarModel.rollout`, float64, the warm start the first
H samples, the recorded controls and wind after it): the one `ustar replay` runs, whose
parity with it tests/model_parity.rs checks. Times are seconds from the flight's start; a
time inside the warm start or past the end is refused.

  .venv/bin/python scripts/rollout-error.py --data DATA --preset id_test --episode 54 --at 5,10,30 MODEL...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from ustar_train.cli import run_script
from ustar_train.episodes import STATE_NAMES
from ustar_train.errors import UserError
from ustar_train.evaluate import read_flights
from ustar_train.export import load_checkpoint


def errors_at(model, x: np.ndarray, u: np.ndarray, w: np.ndarray, times: list[float]) -> np.ndarray:
    """Rollout error [len(times), 12] (predicted - recorded) of one flight at `times` (s)."""
    H, dt, n = model.cfg.history, model.cfg.dt, len(x)
    idx = [round(t / dt) for t in times]
    bad = [t for t, k in zip(times, idx, strict=True) if not H <= k < n]
    if bad:
        raise UserError(f"--at {bad[0]:g} s: outside the rollout, {H * dt:g} to {(n - 1) * dt:g} s")
    xt, ut, wt = (torch.as_tensor(a)[None] for a in (x, u, w))
    with torch.no_grad():
        pred, _ = model.rollout(xt[:, :H], ut, wt, n - H)
    err = (pred[0] - xt[0, H:]).numpy()
    return err[[k - H for k in idx]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="checkpoint folders")
    ap.add_argument("--data", required=True, help="episode folder (ustar-train datagen output)")
    ap.add_argument("--preset", default="id_test", help="preset holding the flight (default: id_test)")
    ap.add_argument("--episode", type=int, required=True, help="episode id of the flight")
    ap.add_argument("--at", default="5,10,20,30", help="times in s, comma-separated (default: 5,10,20,30)")
    a = ap.parse_args(argv)
    try:
        times = [float(t) for t in a.at.split(",") if t]
    except ValueError:
        raise UserError(f"--at: {a.at!r} is not a list of numbers") from None
    eps, _, found = read_flights(Path(a.data), a.preset)
    ep = next((e for e in eps if e.id == a.episode), None)
    if ep is None:
        raise UserError(f"{a.data}: no episode {a.episode} in {a.preset} (presets found: {', '.join(found) or 'none'})")
    torch.set_num_threads(1)
    print(f"rollout error, predicted - recorded ({a.preset} episode {a.episode}; SI: m/s, rad/s, rad, m)")
    print("| model | t s | " + " | ".join(STATE_NAMES) + " |")
    print("|---|---|" + "---|" * len(STATE_NAMES))
    for m in a.models:
        model, _ = load_checkpoint(m)
        model = model.double().eval()
        for t, e in zip(times, errors_at(model, ep.x, ep.u, ep.w, times), strict=True):
            print(f"| {Path(m).name} | {t:g} | " + " | ".join(f"{v:+.3g}" for v in e) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, "rollout-error.py"))
