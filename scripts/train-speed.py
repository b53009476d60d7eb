#!/usr/bin/env python3
"""Training speed, old code against new, measured in one run on one machine.

Extracts `training/ustar_train` of an older commit (`--old`, by `git archive`) next to the
working tree's, then, interleaved (old, new, old, new, ...) and repeated, runs in a fresh
process each:
- one epoch of one stage per variant with the `cpu` profile's batch settings (E5: stage S3,
  the most expensive one, rollout loss with gate and L_pos sub-terms; E1-E4: their single
  stage); the epoch time is the stage's wall time as train.py records it (batches and the
  validation pass), and the process CPU time of the epoch is printed beside it;
- with `--curves`, a short multi-epoch training of each variant from the same seed with the
  old and the new code, whose per-epoch validation losses and chosen epochs are printed side
  by side (the same-seed selection check).

The machine may be shared: the minimum over the repeats is the figure reported, for the
wall time and for the CPU time of the epoch (on a loaded machine the CPU time is the
steadier of the two).

  .venv/bin/python scripts/train-speed.py --data DIR [--old REF] [--variants e1,e2,e3,e4,e5]
      [--repeats 3] [--train-episodes 20] [--threads 1] [--curves] [--out FILE.md]

Defaults: --old 1423827 (the last commit before the speed-up), all five variants, 3 repeats,
the first 20 id_train episodes, 1 thread, no curves, Markdown on stdout.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VARIANTS = ["e1", "e2", "e3", "e4", "e5"]
# the measured stage of each variant (index into train.SCHEDULES[variant])
TIMED_STAGE = {"e5": 2}
# --curves: epochs per stage, at most 8 batches of 256 per epoch (same seed, old and new)
CURVE_EPOCHS = {"e5": [2, 2, 2, 2, 1, 1], "e4": [4], "e3": [4], "e2": [4], "e1": [4]}


def worker(code: str, mode: str, variant: str, data: str, n_train: int, threads: int) -> dict:
    """Run in a child process with `code` first on sys.path; returns the measurement."""
    sys.path.insert(0, code)
    import torch

    from ustar_train import train as T
    from ustar_train.episodes import read_dir

    torch.set_num_threads(threads)
    groups = read_dir(data)
    groups = {"id_train": groups["id_train"][:n_train], "id_val": groups["id_val"]}
    cpu = dict(T.PROFILES["cpu"])
    if mode == "epoch":
        stage = T.SCHEDULES[variant][TIMED_STAGE.get(variant, 0)]
        T.SCHEDULES[variant] = [stage]
        cpu["epochs"] = {variant: [1]}
        T.PROFILES["speed"] = cpu
        marks: list[float] = []  # process CPU time at the start-up line and at the epoch line
        _, rec = T.train_model(variant, "speed", groups, seed=42, device=torch.device("cpu"),
                               log=lambda s: marks.append(time.process_time()))
        cpu_s = marks[-1] - marks[0]
        st = rec["stages"][0]
        return {"stage": st["stage"], "epoch_s": st["wall_time_s"], "process_cpu_s": cpu_s,
                "train_windows": rec["train_windows"]}
    cpu["epochs"] = {variant: CURVE_EPOCHS[variant]}
    cpu["max_batches"] = 8
    T.PROFILES["speed"] = cpu
    _, rec = T.train_model(variant, "speed", groups, seed=42, device=torch.device("cpu"), log=lambda s: None)
    return {"stages": [{"stage": s["stage"], "best_epoch": s["best_epoch"],
                        "val": [h["val_total"] for h in s["history"]]} for s in rec["stages"]],
            "wall_time_s": rec["wall_time_s"]}


def child(code: str, mode: str, variant: str, args) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", code, mode, variant, "--data", args.data,
           "--train-episodes", str(args.train_episodes), "--threads", str(args.threads)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        sys.exit(f"train-speed: worker {mode} {variant} ({code}) failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="episode folder with id_train and id_val")
    p.add_argument("--old", default="1423827", help="git ref of the code before the speed-up (default: 1423827)")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated (default: e1,...,e5)")
    p.add_argument("--repeats", type=int, default=3, help="interleaved repeats, minimum reported (default: 3)")
    p.add_argument("--train-episodes", type=int, default=20, help="first N id_train episodes (default: 20)")
    p.add_argument("--threads", type=int, default=1, help="torch threads in each run (default: 1)")
    p.add_argument("--curves", action="store_true", help="also the same-seed validation curves, old and new")
    p.add_argument("--out", default=None, help="Markdown file (default: stdout)")
    p.add_argument("--worker", nargs=3, metavar=("CODE", "MODE", "VARIANT"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        code, mode, variant = args.worker
        print(json.dumps(worker(code, mode, variant, args.data, args.train_episodes, args.threads)))
        return 0
    variants = [v for v in args.variants.split(",") if v]
    with tempfile.TemporaryDirectory() as tmp:
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", args.old, "training/ustar_train"],
                              capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=arch, check=True)
        codes = {"old": str(Path(tmp) / "training"), "new": str(ROOT / "training")}
        times: dict = {(v, k): [] for v in variants for k in codes}
        for rep in range(args.repeats):
            for v in variants:
                for k, code in codes.items():
                    r = child(code, "epoch", v, args)
                    times[(v, k)].append(r)
                    print(f"repeat {rep + 1} {v} {k}: epoch {r['epoch_s']:.2f} s (CPU {r['process_cpu_s']:.2f} s)",
                          file=sys.stderr, flush=True)
        curves = {}
        if args.curves:
            for v in variants:
                for k, code in codes.items():
                    curves[(v, k)] = child(code, "curve", v, args)
                    print(f"curves {v} {k} done", file=sys.stderr, flush=True)
    lines = [f"Old code: `{args.old}`; new: the working tree. {args.train_episodes} id_train episodes, "
             f"`cpu` profile batches, {args.threads} thread(s), minimum of {args.repeats} interleaved repeats.", "",
             "| variant | stage | windows | old epoch s | new epoch s | speed-up | old CPU s | new CPU s | CPU ratio |",
             "|---|---|---|---|---|---|---|---|---|"]
    for v in variants:
        o = min(r["epoch_s"] for r in times[(v, "old")])
        n = min(r["epoch_s"] for r in times[(v, "new")])
        oc = min(r["process_cpu_s"] for r in times[(v, "old")])
        nc = min(r["process_cpu_s"] for r in times[(v, "new")])
        r0 = times[(v, "new")][0]
        lines.append(f"| {v} | {r0['stage']} | {r0['train_windows']} | {o:.2f} | {n:.2f} | {o / n:.2f}x | "
                     f"{oc:.2f} | {nc:.2f} | {oc / nc:.2f}x |")
    if curves:
        lines += ["", "Same seed (42), validation loss per epoch (old / new) and the chosen epoch of each stage:", "",
                  "| variant | stage | val old | val new | best old | best new |", "|---|---|---|---|---|---|"]
        for v in variants:
            for so, sn in zip(curves[(v, "old")]["stages"], curves[(v, "new")]["stages"], strict=True):
                lines.append(f"| {v} | {so['stage']} | {' '.join(f'{x:.5g}' for x in so['val'])} | "
                             f"{' '.join(f'{x:.5g}' for x in sn['val'])} | {so['best_epoch']} | {sn['best_epoch']} |")
    text = "\n".join(lines) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
