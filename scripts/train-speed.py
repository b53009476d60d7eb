#!/usr/bin/env python3
"""Training speed, old code against new, measured in one run on one machine.

Extracts `training/ustar_train` of an older commit (`--old`, by `git archive`) next to the
working tree's, then, interleaved (old, new, old, new, ...) and repeated, runs in a fresh
process each:
- two epochs of one stage per variant with the `cpu` profile's batch settings (E5: stage S3,
  the most expensive one, rollout loss with gate and L_pos sub-terms; E8: its 250-step
  fine-tuning; the others: their single stage); the epoch time is the second epoch's wall
  time (batches and the validation pass), with its process CPU time beside it; the first
  epoch's, which holds `torch.compile`'s one-off compilation where the new code compiles
  (E6-E8: `compile_mode="on"`, what `--compile auto` does in a study's runs), is printed too;
- with `--curves`, a short multi-epoch training of each variant from the same seed with the
  old and the new code, whose per-epoch validation losses and chosen epochs are printed side
  by side (the same-seed selection check).

The minimum over the repeats is the figure reported, for the wall time and for the CPU
time of the epoch. The 1-minute load average is read before the first run and after each;
when it was above 0.5 per core before the first run, or above that plus the one core this
script's own run holds at any later reading, the ratios are withheld ("ratio withheld: load
X") unless `--allow-load` is given, and then they are marked as measured under load.

  .venv/bin/python scripts/train-speed.py --data DIR [--old REF] [--old-operator REF]
      [--variants e1,e2,e3,e4,e5] [--repeats 3] [--train-episodes 20] [--threads 1] [--curves]
      [--allow-load] [--out FILE.md]

Defaults: --old 1423827 (the last commit before the speed-ups), --old-operator a4e00a6 (the
operator variants E6-E8, which 1423827 does not have: the last commit before the C GRU
kernel, which they do not use), variants e1-e5, 3 repeats, the first 20 id_train episodes,
1 thread, no curves, Markdown on stdout.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VARIANTS = ["e1", "e2", "e3", "e4", "e5"]
OPERATOR = {"e6", "e7", "e8"}
# the measured stage of each variant (index into train.SCHEDULES[variant]): E5's S3 and E8's
# 250-step fine-tuning are their most expensive stages
TIMED_STAGE = {"e5": 2, "e8": 1}
# --curves: epochs per stage, at most 8 batches of 256 per epoch (same seed, old and new)
CURVE_EPOCHS = {"e5": [2, 2, 2, 2, 1, 1], "e4": [4], "e3": [4], "e2": [4], "e1": [4], "e6": [4], "e7": [4],
                "e8": [2, 1]}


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
    kw = {}
    if "compile_mode" in inspect.signature(T.train_model).parameters:
        # the operator variants' runs in a study are long enough for `--compile auto` to compile
        kw["compile_mode"] = "on" if variant in OPERATOR else "off"
    if mode == "epoch":
        stage = T.SCHEDULES[variant][TIMED_STAGE.get(variant, 0)]
        T.SCHEDULES[variant] = [stage]
        cpu["epochs"] = {variant: [2]}
        T.PROFILES["speed"] = cpu
        marks: list[tuple[float, float]] = []  # (wall, process CPU) at the start-up line and each epoch line
        _, rec = T.train_model(variant, "speed", groups, seed=42, device=torch.device("cpu"),
                               log=lambda s: marks.append((time.perf_counter(), time.process_time())), **kw)
        (w0, c0), (w1, c1), (w2, c2) = marks[-3:]
        st = rec["stages"][0]
        return {"stage": st["stage"], "epoch_s": w2 - w1, "process_cpu_s": c2 - c1, "first_epoch_s": w1 - w0,
                "train_windows": rec["train_windows"], "compiled": bool(rec.get("compiled_step"))}
    cpu["epochs"] = {variant: CURVE_EPOCHS[variant]}
    cpu["max_batches"] = 8
    T.PROFILES["speed"] = cpu
    _, rec = T.train_model(variant, "speed", groups, seed=42, device=torch.device("cpu"), log=lambda s: None, **kw)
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
    p.add_argument("--old-operator", default="a4e00a6",
                   help="git ref of the old code for e6-e8 (default: a4e00a6)")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated (default: e1,...,e5)")
    p.add_argument("--allow-load", action="store_true",
                   help="print the ratios even when the machine was not quiet, marked so (default: withheld)")
    p.add_argument("--repeats", type=int, default=3,
                   help="interleaved repeats, minimum reported; 0: only the --curves (default: 3)")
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
    cores = os.cpu_count() or 1
    loads = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory() as tmp:
        olds = {}
        for ref in {args.old, args.old_operator}:
            arch = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "training/ustar_train"],
                                  capture_output=True, check=True).stdout
            (Path(tmp) / ref).mkdir()
            subprocess.run(["tar", "-x", "-C", str(Path(tmp) / ref)], input=arch, check=True)
            olds[ref] = str(Path(tmp) / ref / "training")

        def codes(v: str) -> dict[str, str]:
            return {"old": olds[args.old_operator if v in OPERATOR else args.old], "new": str(ROOT / "training")}

        times: dict = {(v, k): [] for v in variants for k in ("old", "new")}
        for rep in range(args.repeats):
            for v in variants:
                for k, code in codes(v).items():
                    r = child(code, "epoch", v, args)
                    times[(v, k)].append(r)
                    loads.append(os.getloadavg()[0])
                    print(f"repeat {rep + 1} {v} {k}: epoch {r['epoch_s']:.2f} s (CPU {r['process_cpu_s']:.2f} s), "
                          f"load {loads[-1]:.2f}", file=sys.stderr, flush=True)
        curves = {}
        if args.curves:
            for v in variants:
                for k, code in codes(v).items():
                    curves[(v, k)] = child(code, "curve", v, args)
                    print(f"curves {v} {k} done", file=sys.stderr, flush=True)
    peak = max(loads[1:], default=0.0)
    busy = loads[0] > 0.5 * cores or peak > 0.5 * cores + args.threads
    load_note = (f"1-minute load average {loads[0]:.2f} before the first run, at most {peak:.2f} after a run"
                 f" (this script's own run holds {args.threads} of the {cores} cores)")
    old_refs = f"`{args.old}`" + (f" (e6-e8: `{args.old_operator}`)" if OPERATOR & set(variants) else "")
    lines = [f"Old code: {old_refs}; new: the working tree. {args.train_episodes} id_train episodes, "
             f"`cpu` profile batches, {args.threads} thread(s), minimum of {args.repeats} interleaved repeats; "
             f"{load_note}" + (": **measured under load**" if busy and args.allow_load else "") + ".", "",
             "| variant | stage | windows | old epoch s | new epoch s | speed-up | old CPU s | new CPU s | CPU ratio "
             "| first epoch old / new s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    if args.repeats == 0:  # the curves only
        lines = [f"Old code: {old_refs}; new: the working tree. {args.train_episodes} id_train episodes, "
                 "`cpu` profile batches, at most 8 per epoch (the curves, no timings)."]
    for v in variants if args.repeats > 0 else []:
        o = min(r["epoch_s"] for r in times[(v, "old")])
        n = min(r["epoch_s"] for r in times[(v, "new")])
        oc = min(r["process_cpu_s"] for r in times[(v, "old")])
        nc = min(r["process_cpu_s"] for r in times[(v, "new")])
        r0 = times[(v, "new")][0]
        withheld = f"ratio withheld: load {max(loads):.2f}"
        ratio, cratio = ((withheld, withheld) if busy and not args.allow_load
                         else (f"{o / n:.2f}x", f"{oc / nc:.2f}x"))
        fo = min(r["first_epoch_s"] for r in times[(v, "old")])
        fn = min(r["first_epoch_s"] for r in times[(v, "new")])
        lines.append(f"| {v} | {r0['stage']} | {r0['train_windows']} | {o:.2f} | {n:.2f} | {ratio} | "
                     f"{oc:.2f} | {nc:.2f} | {cratio} | {fo:.1f} / {fn:.1f}"
                     + (" (compiles)" if r0.get("compiled") else "") + " |")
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
