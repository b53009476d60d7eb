"""`ustar-train fleet`: replays many flights with one or several checkpoints on Ray.

The inputs (globs, `**` recursive) are expanded here, sorted, and split into N shards;
each Ray task runs the Rust binary `ustar replay --shard I/N` on the whole file list (so
every shard sees the same batch), and returns its part (`part-I-of-N.json`) as bytes, so
the workers need the binary and the inputs at the same paths but no shared output folder.
A failed task is retried (`--retries`); the driver then runs `ustar report merge`, which
checks that every file is in exactly one part (no flight counted twice) and writes the
same report.json as one `ustar replay` over the same files. Without `--address` a local
Ray is started on this machine (`--workers` CPUs, no dashboard) and stopped at the end;
with one (`auto`, `ray://host:10001`) the existing cluster is used and left running.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from . import errors

EXAMPLES = [
    "ustar-train fleet --inputs 'logs/**/*.ulg' --model models/e5-default --out reports/fleet",
    "ustar-train fleet --inputs 'data/samples/*.csv' --model models/e5-default --model models/e2-gru "
    "--out reports/cmp --shards 4 --workers 2",
    "ustar-train fleet --inputs '/data/**/*.ulg' --model models/e5-default --out r --address auto",
]

# Exit statuses of `ustar replay --shard` that carry a part: 0, and 4 (some input of the
# shard gave no flight; listed in the part's warnings).
PART_OK = (0, 4)


def _default_ustar() -> str:
    """$USTAR_BIN, else the checkout's target/release/ustar, else `ustar` on PATH."""
    env = os.environ.get("USTAR_BIN")
    if env:
        return env
    here = os.path.dirname(os.path.abspath(__file__))
    built = os.path.join(here, "..", "..", "target", "release", "ustar")
    if os.path.isfile(built):
        return os.path.normpath(built)
    return shutil.which("ustar") or "ustar"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train fleet`."""
    p.add_argument("--inputs", action="append", required=True, metavar="GLOB",
                   help="input files or globs (`**` recursive; quote them); repeatable")
    p.add_argument("--model", action="append", required=True, metavar="DIR",
                   help="checkpoint folder; repeat to compare checkpoints")
    p.add_argument("--out", required=True, metavar="DIR", help="report folder (as `ustar replay --out`)")
    p.add_argument("--address", default=None,
                   help="Ray cluster to use (`auto`, `ray://host:10001`); default: start a local Ray")
    p.add_argument("--workers", type=errors.positive_int, default=2,
                   help="CPUs of the local Ray (default 2; ignored with --address)")
    p.add_argument("--shards", type=errors.positive_int, default=None,
                   help="number of shards (default: 2 per worker, at most one per file)")
    p.add_argument("--retries", type=int, default=2, help="retries of a failed shard task (default 2)")
    p.add_argument("--threads", type=errors.positive_int, default=1,
                   help="threads of each `ustar replay` task (default 1)")
    p.add_argument("--no-rollout", action="store_true", help="one-step metrics only")
    p.add_argument("--ustar", default=None,
                   help="the ustar binary (default: $USTAR_BIN, else target/release/ustar, else PATH)")


def expand_inputs(patterns: list[str]) -> list[str]:
    """Every file matching a pattern (or named), sorted, each once."""
    files: set[str] = set()
    for pat in patterns:
        hits = glob.glob(pat, recursive=True)
        if not hits and os.path.exists(pat):
            hits = [pat]
        if not hits:
            raise errors.UserError(f"--inputs {pat}: matches nothing")
        files.update(h for h in hits if os.path.isfile(h) or os.path.isdir(h))
    return sorted(files)


def shard_command(ustar: str, models: list[str], files: list[str], i: int, n: int, out: str,
                  threads: int, no_rollout: bool) -> list[str]:
    """`ustar replay --shard i/n` over the whole file list, its part into `out`."""
    cmd = [ustar, "replay", "--shard", f"{i}/{n}", "--threads", str(threads), "--out", out]
    for m in models:
        cmd += ["--model", m]
    if no_rollout:
        cmd.append("--no-rollout")
    return cmd + ["--"] + files


def run_shard(cmd: list[str], i: int, n: int, cwd: str) -> dict:
    """Runs one shard (in `cwd`, the driver's folder: relative paths mean the same) with its
    part in a private folder; returns the part bytes and timings."""
    import ray

    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="ustar-shard-") as tmp:
        full = [c if c != "@OUT@" else tmp for c in cmd]
        p = subprocess.run(full, capture_output=True, text=True, cwd=cwd)
        if p.returncode not in PART_OK:
            raise RuntimeError(f"shard {i}/{n}: ustar replay exited {p.returncode}: {p.stderr.strip()}")
        with open(os.path.join(tmp, f"part-{i}-of-{n}.json"), "rb") as f:
            part = f.read()
    doc = json.loads(part)
    flights = sum(len(f["flights"][0]) if f["flights"] else 0 for f in doc["files"])
    ctx = ray.get_runtime_context()
    return {"shard": i, "part": part, "seconds": time.monotonic() - start, "files": len(doc["files"]),
            "flights": flights, "worker": f"{ctx.get_node_id()[:8]}/pid {os.getpid()}"}


def run(args: argparse.Namespace) -> int:
    """`ustar-train fleet`: shards on Ray, then `ustar report merge`; returns merge's exit status."""
    ustar = args.ustar or _default_ustar()
    if shutil.which(ustar) is None and not os.path.isfile(ustar):
        raise errors.UserError(f"--ustar {ustar}: no such binary (cargo build --release, or pass --ustar)")
    for m in args.model:
        errors.model_dir(m)
    files = expand_inputs(args.inputs)
    n = args.shards or min(len(files), 2 * args.workers)
    n = max(1, min(n, len(files)))
    try:
        import ray
    except ImportError as e:
        raise errors.UserError(f"ray is not installed ({e}); pip install -r training/requirements.txt") from e

    started_here = args.address is None
    if started_here:
        ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    else:
        ray.init(address=args.address, log_to_driver=False)
    t0 = time.monotonic()
    try:
        task = ray.remote(max_retries=args.retries, retry_exceptions=True)(run_shard)
        futures = [task.remote(shard_command(ustar, args.model, files, i, n, "@OUT@", args.threads,
                                             args.no_rollout), i, n, os.getcwd())
                   for i in range(1, n + 1)]
        results = ray.get(futures)
    finally:
        if started_here:
            ray.shutdown()
    wall = time.monotonic() - t0
    parts = tempfile.mkdtemp(prefix=".ustar-fleet-parts-")
    try:
        for r in results:
            with open(os.path.join(parts, f"part-{r['shard']}-of-{n}.json"), "wb") as f:
                f.write(r["part"])
        merge = subprocess.run([ustar, "report", "merge", parts, "--out", args.out])
    finally:
        shutil.rmtree(parts, ignore_errors=True)
    by_worker: dict[str, list[dict]] = {}
    for r in results:
        by_worker.setdefault(r["worker"], []).append(r)
    total = sum(r["flights"] for r in results)
    print(f"fleet: {len(files)} input(s), {total} flight(s), {n} shard(s) in {wall:.2f} s "
          f"({60.0 * total / max(wall, 1e-9):.1f} flights/min)", file=sys.stderr)
    for w, rs in sorted(by_worker.items()):
        secs = sum(r["seconds"] for r in rs)
        fl = sum(r["flights"] for r in rs)
        print(f"  worker {w}: {len(rs)} shard(s), {sum(r['files'] for r in rs)} file(s), {fl} flight(s) "
              f"in {secs:.2f} s ({60.0 * fl / max(secs, 1e-9):.1f} flights/min)", file=sys.stderr)
    return merge.returncode
