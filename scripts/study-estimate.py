#!/usr/bin/env python3
"""How long `ustar-train study` takes with a profile: measured per batch, then computed.

For every variant and every stage of its schedule, on the real id_train / id_val of
`--data` with one torch thread (what each study trial gets), measures
- the CPU time of one training batch (forward, backward: `train._measure_batch` with the
  stage's loss weights and rollout), median of `--repeats` after one warm-up;
- the CPU time of one validation pass of that stage (the profile's `val_stride`);
and, once, the per-trial fixed cost (reading the data folder as `ustar-train train` does,
fitting the scalers) and one `ustar replay` of one checkpoint on id_test (`--model`,
one thread). A trial's estimate is sum over stages of epochs x (batches x batch time +
validation time) + the fixed cost; the study's is the longest-first schedule of the trials
(E1 at the first seed, every other variant at every seed) on `--workers` cores, plus the
replays (5 presets, 36 checkpoints, on the same cores). CPU time is used because the
machine may be shared: on an idle core the wall time of a one-thread trial is its CPU time.

  .venv/bin/python scripts/study-estimate.py --data DIR [--profile study] [--workers 2]
      [--seeds 5] [--repeats 3] [--model models/e5-default]
"""

from __future__ import annotations

import argparse
import heapq
import math
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "training"))


def cpu() -> float:
    return time.process_time()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--profile", default="study")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--variants", default="e1,e2,e3,e4,e5,e6,e7,e8")
    ap.add_argument("--model", default=str(ROOT / "models" / "e5-default"))
    ap.add_argument("--ustar", default=str(ROOT / "target" / "release" / "ustar"))
    a = ap.parse_args()

    import numpy as np
    import torch

    from ustar_train import train as T
    from ustar_train.episodes import read_dir
    from ustar_train.model import build_model, fit_scalers

    torch.set_num_threads(1)
    prof = T.PROFILES[a.profile]
    c0, w0 = cpu(), time.time()
    groups = read_dir(a.data)
    read_cpu = cpu() - c0
    print(f"read {a.data}: {time.time() - w0:.1f} s wall, {read_cpu:.1f} s CPU "
          f"({len(groups['id_train'])} id_train, {len(groups['id_val'])} id_val episodes)", flush=True)
    rows = []
    per_trial = {}
    for v in a.variants.split(","):
        torch.manual_seed(0)
        model = build_model(v)
        c0 = cpu()
        fit_scalers(model, groups["id_train"], model.cfg.dt)
        fixed = read_cpu + cpu() - c0
        H, dt = model.cfg.history, model.cfg.dt
        sets = {}
        total = fixed
        for stage, n_ep in zip(T.SCHEDULES[v], prof["epochs"][v], strict=True):
            K, gamma, rb = T.stage_rollout(stage, prof)
            if K not in sets:
                sets[K] = (T.WindowSet(groups["id_train"], H, K, dt), T.WindowSet(groups["id_val"], H, K, dt))
            tset, vset = sets[K]
            w = T._stage_weights(stage, model)
            d = tset.dx[:, [1, 3, 4, 5]]
            consts = {"s_delta_H": torch.as_tensor(np.maximum(d.std(0), 1e-12), dtype=torch.float32)}
            rollout_n = rb if any(w.get(k, 0) for k in ("roll", "pos", "gate")) else 0
            times = []
            for i in range(a.repeats + 1):
                c0 = cpu()
                T._measure_batch(model, tset, torch.device("cpu"), prof, w, stage.weights, consts, (K, gamma, rb))
                if i:
                    times.append(cpu() - c0)
            tb = float(np.median(times))
            vidx = np.arange(0, len(vset), prof["val_stride"])
            c0 = cpu()
            T._validate(model, vset, vidx, w, stage.weights, consts, K, torch.device("cpu"), 512,
                        128 if rollout_n else 0, gamma)
            tv = cpu() - c0
            nb = T._batches_per_epoch(len(tset), prof)
            stage_s = n_ep * (nb * tb + tv)
            total += stage_s
            rows.append((v, stage.name, n_ep, nb, tb, tv, stage_s))
            print(f"{v} {stage.name}: {n_ep} epochs x ({nb} batches x {tb:.3f} s + validation {tv:.2f} s) "
                  f"= {stage_s:.0f} s CPU", flush=True)
        per_trial[v] = total
    c0 = time.time()
    r = subprocess.run([a.ustar, "replay", "--no-diagnostics", "--threads", "1", "--model", a.model,
                        "--out", str(ROOT / "target" / "study-estimate-replay"), "--",
                        str(Path(a.data) / "id_test.csv")], capture_output=True, text=True)
    replay_s = time.time() - c0
    if r.returncode not in (0, 4):
        print(r.stderr, file=sys.stderr)
        return 1
    seeds = list(range(a.seeds))
    trials = [(per_trial[v], v) for v in per_trial for _ in (seeds[:1] if v == "e1" else seeds)]
    # longest first onto the least-loaded worker (what max_concurrent = workers gives, roughly)
    load = [0.0] * a.workers
    heapq.heapify(load)
    for t, _ in sorted(trials, reverse=True):
        heapq.heappush(load, heapq.heappop(load) + t)
    makespan = max(load)
    evals = len(trials) * 5 * replay_s / a.workers
    print()
    print("| variant | stage | epochs | batches/epoch | CPU s/batch | CPU s/validation | stage CPU s |")
    print("|---|---|---|---|---|---|---|")
    for v, s, e, nb, tb, tv, ss in rows:
        print(f"| {v} | {s} | {e} | {nb} | {tb:.3f} | {tv:.2f} | {ss:.0f} |")
    print()
    print("| variant | trial CPU s (incl. data read and scalers) | trials |")
    print("|---|---|---|")
    for v, t in per_trial.items():
        print(f"| {v} | {t:.0f} | {1 if v == 'e1' else a.seeds} |")
    total = sum(t for t, _ in trials)
    print()
    print(f"profile {a.profile}: {len(trials)} trials, {total / 60:.0f} CPU min of training; on {a.workers} workers "
          f"(longest first) {makespan / 60:.0f} min; replays {replay_s:.1f} s per checkpoint and preset "
          f"x {len(trials)} x 5 / {a.workers} = {evals / 60:.1f} min; study about "
          f"{math.ceil((makespan + evals) / 60)} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
