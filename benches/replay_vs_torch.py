"""PyTorch peer of benches/replay_vs_torch.rs: times the reference implementation on the
same checkpoint, windows and thread count, and prints one JSON line.

(a) one-step: `ustar_train.evaluate.one_step_predictions` (the code `ustar-train evaluate`
    runs: float64, batches of `--batch` windows, model outputs plus the physics-only step)
    over every window of the flights;
(b) rollout: `UStarModel.rollout` at batch 1 (eager), per-step latency.

Run by the Rust bench; by hand: .venv/bin/python benches/replay_vs_torch.py --model DIR --data CSV.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import torch

from ustar_train.episodes import read_episodes
from ustar_train.evaluate import one_step_predictions
from ustar_train.export import load_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True, help="one episode CSV")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rollout-steps", type=int, default=100)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model, _ = load_checkpoint(a.model)
    m = copy.deepcopy(model).double().eval().cpu()
    eps = read_episodes(Path(a.data))
    H = m.cfg.history
    windows = sum(max(0, len(e) - H) for e in eps)
    # (a) one-step throughput: best of `repeats`.
    best = float("inf")
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        for e in eps:
            one_step_predictions(m, e, batch=a.batch)
        best = min(best, time.perf_counter() - t0)
    # (b) rollout latency at batch 1.
    e = max(eps, key=len)
    k = min(a.rollout_steps, len(e) - H)
    x0 = torch.as_tensor(e.x[:H], dtype=torch.float64)[None]
    u = torch.as_tensor(e.u[: H + k], dtype=torch.float64)[None]
    w = torch.as_tensor(e.w[: H + k], dtype=torch.float64)[None]
    with torch.no_grad():
        m.rollout(x0, u[:, : H + 2], w[:, : H + 2], 2)  # warm-up
        t0 = time.perf_counter()
        m.rollout(x0, u, w, k)
        roll = time.perf_counter() - t0
    print(json.dumps({"windows": windows, "one_step_s": best, "one_step_windows_per_s": windows / best,
                      "rollout_steps": k, "rollout_step_ms": roll / k * 1e3, "threads": a.threads,
                      "batch": a.batch, "torch": torch.__version__}))


if __name__ == "__main__":
    main()
