"""PyTorch peer of benches/replay_vs_torch.rs: times the reference implementation on the
same checkpoint, windows and thread count, and prints one JSON line.

(a) one-step, every window of the flights, model outputs plus the physics-only step:
    - `evaluate_f64`: `ustar_train.evaluate.one_step_predictions` as `ustar-train evaluate`
      runs it (float64, batch 256);
    - per precision (`f64`, `f32`): the same computation under `torch.inference_mode()`
      at each batch size of `--batches` (default 64..8192), the best one kept;
    - `f32_compiled`: the float32 model through `torch.compile` at the best float32 batch
      (windows padded to whole batches so one graph serves, the padding counted; under
      `torch.no_grad()`, as dynamo's guards fail under inference mode here); when
      compiling fails or is skipped (`--no-compile`) the reason is recorded instead.
(b) rollout: `UStarModel.rollout` at batch 1 (eager, inference mode), per-step latency,
    float64 and float32, the best of `--repeats` runs (as the Rust side).

Run by the Rust bench; by hand: .venv/bin/python benches/replay_vs_torch.py --model DIR --data CSV.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np
import torch

from ustar_train.episodes import read_episodes
from ustar_train.evaluate import _windows, one_step_predictions
from ustar_train.export import load_checkpoint


def one_step(m, eps, batch: int, dtype, pad: bool = False) -> None:
    """Every window's outputs and physics step, `batch` windows at a time (float `dtype`)."""
    H = m.cfg.history
    for ep in eps:
        xw, uw, ww = (torch.as_tensor(_windows(a, H), dtype=dtype) for a in (ep.x, ep.u, ep.w))
        n = xw.shape[0]
        if pad and n % batch:
            extra = batch - n % batch
            xw, uw, ww = (torch.cat([a, a[-1:].expand(extra, *a.shape[1:])]) for a in (xw, uw, ww))
        for s in range(0, xw.shape[0], batch):
            X, U, W = xw[s:s + batch], uw[s:s + batch], ww[s:s + batch]
            o = m(X, U, W)
            o["mean"].numpy()
            if m.comp["physics"]:
                m.physics_step(X[:, -1], U[:, -1], W[:, -1]).numpy()


def best_of(repeats: int, f) -> float:
    """The fastest of `repeats` timed calls of `f` (after one untimed warm-up)."""
    f()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True, help="one episode CSV")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", default="64,128,256,512,1024,2048,4096,8192", help="batch sizes swept")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rollout-steps", type=int, default=100)
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile attempt")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model, _ = load_checkpoint(a.model)
    models = {"f64": (copy.deepcopy(model).double().eval().cpu(), torch.float64),
              "f32": (copy.deepcopy(model).float().eval().cpu(), torch.float32)}
    eps = read_episodes(Path(a.data))
    H = model.cfg.history
    windows = sum(max(0, len(e) - H) for e in eps)
    res: dict = {"windows": windows, "threads": a.threads, "torch": torch.__version__}
    # (a) one-step.
    m64 = models["f64"][0]
    with torch.no_grad():
        t = best_of(a.repeats, lambda: [one_step_predictions(m64, e, batch=256) for e in eps])
    res["evaluate_f64"] = {"batch": 256, "ms_per_window": t / windows * 1e3}
    batches = [int(b) for b in a.batches.split(",")]
    for p, (m, dt) in models.items():
        sweep = {}
        with torch.inference_mode():
            for b in batches:
                sweep[b] = best_of(a.repeats, lambda m=m, b=b, dt=dt: one_step(m, eps, b, dt)) / windows * 1e3
        b = min(sweep, key=sweep.get)
        res[p] = {"batch": b, "ms_per_window": sweep[b], "sweep_ms_per_window": sweep}
    if a.no_compile:
        res["f32_compiled"] = {"error": "skipped (--no-compile)"}
    else:
        b = res["f32"]["batch"]
        m, dt = models["f32"]
        try:
            t0 = time.perf_counter()
            mc = torch.compile(m, dynamic=False)
            mc.cfg, mc.comp, mc.physics_step = m.cfg, m.comp, m.physics_step
            # no_grad, not inference_mode: the model's buffers were made outside inference
            # mode, and dynamo's guards fail on that ("dispatch key set mismatch").
            with torch.no_grad():
                one_step(mc, eps, b, dt, pad=True)  # compiles
                compile_s = time.perf_counter() - t0
                t = best_of(a.repeats, lambda: one_step(mc, eps, b, dt, pad=True))
            res["f32_compiled"] = {"batch": b, "ms_per_window": t / windows * 1e3, "compile_s": compile_s}
        except Exception as e:  # noqa: BLE001 - any failure is the recorded result
            res["f32_compiled"] = {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"}
    # (b) rollout latency at batch 1.
    e = max(eps, key=len)
    k = min(a.rollout_steps, len(e) - H)
    res["rollout_steps"] = k
    for p, (m, dt) in models.items():
        x0 = torch.as_tensor(np.asarray(e.x[:H]), dtype=dt)[None]
        u = torch.as_tensor(np.asarray(e.u[: H + k]), dtype=dt)[None]
        w = torch.as_tensor(np.asarray(e.w[: H + k]), dtype=dt)[None]
        with torch.inference_mode():
            m.rollout(x0, u[:, : H + 2], w[:, : H + 2], 2)  # warm-up
            t = best_of(a.repeats, lambda m=m, x0=x0, u=u, w=w: m.rollout(x0, u, w, k))
            res[f"rollout_step_ms_{p}"] = t / k * 1e3
    print(json.dumps(res))


if __name__ == "__main__":
    main()
