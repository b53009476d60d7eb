"""`ustar-train study`: the paper's E1-E8 x seeds study (Tables 9, 10, Figure 14) in one command.

One Ray Tune trial per variant x seed (E1 only at the first seed: the paper keeps it as a
single-run reference), each calling the normal `ustar-train train` entry point with one
torch thread and writing a normal checkpoint folder `OUT/checkpoints/<variant>-s<seed>/`.
Then every checkpoint is replayed with `ustar replay` on `id_test` and the shift presets,
and `OUT/report/` gets study.json, study.md and study.html (`study_report.py`).

Resuming rests on our own done-markers, not on Tune's experiment restore: a trial trains
into `OUT/checkpoints/.partial/<name>.<random>/`, writes `STUDY_DONE.json` (variant, seed,
profile, the SHA-256 of model.json and model.safetensors) into the finished folder and
renames it to its final name. A folder with a marker whose hashes match is finished and
never trained again ("skipped" in the log); anything under `.partial/` is a killed trial's
leftover and is deleted at the next start. Tune only schedules the trials still missing,
in a new experiment per run (`OUT/tune/run-<time>/`). A local Ray (the default) is started
and shut down by the command; with `--address` the existing cluster is used and left
running (its workers need ustar_train installed and the same paths).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from . import errors
from .errors import UserError
from .export import sha256_file

VARIANTS = ["e1", "e2", "e3", "e4", "e5", "e6", "e7", "e8"]
PAPER_SEEDS = [42, 142, 242, 342, 442]
#: the presets every checkpoint is replayed on (Table 3: id_test and the four shifts)
EVAL_PRESETS = ["id_test", "ood_wind", "ood_param", "ood_noise", "ood_delay"]
DONE_MARKER = "STUDY_DONE.json"
PARTIAL = ".partial"
# Exit statuses of `ustar replay` that carry a report: 0, and 4 (some input gave no flight).
REPLAY_OK = (0, 4)

EXAMPLES = [
    "ustar-train study --variants e1,e2,e3,e4,e5,e6,e7,e8 --seeds 42,142,242,342,442 --profile study "
    "--data data/ --out runs/study",
    "ustar-train study --variants e2,e5 --seeds 42,142 --profile ci --data ci-data/ --out runs/s --max-concurrent 1",
    "ustar-train study --variants e5 --seeds 42,142,242,342,442 --profile paper --data data/ --out runs/gpu "
    "--address auto",
]


class StudyError(UserError):
    """The study's options or data are unusable (exit status 2)."""


class TrialError(RuntimeError):
    """A trial failed or did not finish (exit status 1; its log names the cause)."""


@dataclass(frozen=True)
class Trial:
    """One variant x seed: its checkpoint folder is `checkpoints/<name>`."""

    variant: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.variant}-s{self.seed}"


def plan(variants: list[str], seeds: list[int]) -> list[Trial]:
    """Every variant at every seed, except E1 at the first seed only (paper §4.5)."""
    out = []
    for v in variants:
        for s in (seeds[:1] if v == "e1" else seeds):
            out.append(Trial(v, s))
    return out


def _csv_list(text: str, flag: str) -> list[str]:
    items = [x.strip().lower() for x in text.split(",") if x.strip()]
    if not items:
        raise StudyError(f"{flag}: empty list")
    if len(set(items)) != len(items):
        raise StudyError(f"{flag}: {text!r} names an item twice")
    return items


def parse_variants(text: str) -> list[str]:
    """`e1,e2,...` -> the list, each a known variant, in the order given."""
    v = _csv_list(text, "--variants")
    bad = [x for x in v if x not in VARIANTS]
    if bad:
        raise StudyError(f"--variants: unknown variant(s) {', '.join(bad)}; expected some of {','.join(VARIANTS)}")
    return v


def parse_seeds(text: str) -> list[int]:
    """`42,142` -> [42, 142] (non-negative integers)."""
    out = []
    for x in _csv_list(text, "--seeds"):
        try:
            s = int(x)
        except ValueError:
            raise StudyError(f"--seeds: {x!r} is not an integer") from None
        if s < 0:
            raise StudyError(f"--seeds: {s} is negative")
        out.append(s)
    return out


def finished(folder: Path) -> dict | None:
    """The done-marker of a finished trial's folder, or None when the folder is missing,
    has no marker, or its files no longer match the marker's hashes."""
    try:
        marker = json.loads((folder / DONE_MARKER).read_text(encoding="utf-8"))
        for f, sha in marker["sha256"].items():
            if sha256_file(folder / f) != sha:
                return None
        return marker
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def train_trial(variant: str, seed: int, profile: str, data: str, checkpoints: str, log_dir: str) -> dict:
    """Train one trial through `ustar-train train` into `.partial/`, mark it done, rename it
    into place; returns its done-marker. A finished folder is returned as is, untouched."""
    from . import train

    t = Trial(variant, seed)
    root = Path(checkpoints)
    final = root / t.name
    done = finished(final)
    if done is not None:
        return dict(done, skipped=True)
    partial = root / PARTIAL
    partial.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{t.name}.", dir=partial))
    p = argparse.ArgumentParser()
    train.add_arguments(p)
    args = p.parse_args(["--variant", variant, "--profile", profile, "--data", data, "--out", str(tmp),
                         "--name", t.name, "--seed", str(seed), "--threads", "1", "--no-eval", "--no-progress",
                         "--json"])
    start = time.time()
    Path(log_dir).mkdir(parents=True, exist_ok=True)
    with open(Path(log_dir) / f"{t.name}.log", "w", encoding="utf-8") as logf, \
            contextlib.redirect_stdout(logf), contextlib.redirect_stderr(logf):
        train.run(args)
    folder = tmp / t.name
    files = sorted(f.name for f in folder.iterdir() if f.is_file() and f.suffix in (".json", ".safetensors"))
    marker = {"variant": variant, "seed": seed, "profile": profile, "name": t.name,
              "train_wall_time_s": time.time() - start,
              "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "host": platform.node(), "sha256": {f: sha256_file(folder / f) for f in files}}
    with open(folder / DONE_MARKER, "w", encoding="utf-8") as f:
        json.dump(marker, f, indent=1)
        f.write("\n")
    if final.exists():  # a folder without a valid marker (a hand edit): set it aside, then replace it
        old = Path(tempfile.mkdtemp(prefix=f"{t.name}.stale.", dir=partial))
        os.rename(final, old / t.name)
    os.rename(folder, final)
    shutil.rmtree(tmp, ignore_errors=True)
    return marker


def _tune_trial(config: dict) -> None:
    """The Ray Tune function trainable: one torch thread, one `train_trial` of
    `config["config"]` (its keyword arguments), one report."""
    import torch
    from ray import tune

    torch.set_num_threads(1)
    marker = train_trial(**config["config"])
    tune.report({"train_wall_time_s": marker["train_wall_time_s"], "skipped": bool(marker.get("skipped"))})


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def machine() -> dict:
    """CPU model, cores and OS of this machine (the report header)."""
    model = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu_model": model or "unknown", "cores": _cores(), "os": platform.platform(), "host": platform.node()}


def run_trials(pending: list[Trial], cfg: dict, address: str | None, max_concurrent: int, tune_dir: Path,
               say) -> None:
    """Schedule `pending` on Ray Tune (one CPU each, at most `max_concurrent` at once)."""
    try:
        import ray
        from ray import tune
    except ImportError as e:
        raise StudyError(f"ray[tune] is not installed ({e}); pip install -r training/requirements.txt") from e
    started_here = address is None
    if started_here:
        ray.init(num_cpus=max(_cores(), max_concurrent), include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    else:
        ray.init(address=address, log_to_driver=False)
    # ray.init installs a SIGTERM handler that aborts the driver; ours makes SIGTERM a
    # KeyboardInterrupt, so that the `finally` below shuts the local Ray down
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        say(f"study: {len(pending)} trial(s) on Ray {ray.__version__} "
            f"({'local, ' + str(_cores()) + ' CPUs' if started_here else address}), at most {max_concurrent} at once: "
            f"{', '.join(t.name for t in pending)}")
        # one grid axis over the pending trials (variant and seed vary together)
        configs = [dict(cfg, variant=t.variant, seed=t.seed) for t in pending]
        space = {"config": tune.grid_search(configs)}

        tuner = tune.Tuner(
            tune.with_resources(_tune_trial, {"cpu": 1}), param_space=space,
            tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent,
                                        trial_name_creator=lambda tr: Trial(tr.config["config"]["variant"],
                                                                            tr.config["config"]["seed"]).name,
                                        trial_dirname_creator=lambda tr: Trial(tr.config["config"]["variant"],
                                                                               tr.config["config"]["seed"]).name),
            run_config=tune.RunConfig(name=f"run-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}",
                                      storage_path=str(tune_dir.resolve()), verbose=0,
                                      failure_config=tune.FailureConfig(max_failures=0)))
        grid = tuner.fit()
        failed = [r for r in grid if r.error is not None]
        if failed:
            first = failed[0]
            raise TrialError(f"{len(failed)} trial(s) failed; first: {first.config['config']['variant']}-s"
                             f"{first.config['config']['seed']}: {str(first.error).strip().splitlines()[-1]} "
                             f"(log: {cfg['log_dir']})")
    finally:
        if started_here:
            ray.shutdown()


def replay_metrics(report: dict) -> dict:
    """The Table 9/10 numbers of one checkpoint from its `ustar replay` report.json."""
    p = report["pooled"]
    r = p.get("rollout") or {}
    u = p.get("uncertainty") or {}
    return {"one_step_rmse": p["one_step"]["model"]["all"],
            "rollout_position_rmse": r.get("position_rmse"),
            "rollout_rmse_20s": (r.get("horizons") or {}).get("20"),
            "picp95": u.get("picp95"),
            "flights": len(report["flights"])}


def _replay(cmd: list[str], what: str) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode not in REPLAY_OK:
        raise StudyError(f"{what}: `{' '.join(cmd[:2])} ...` exited {p.returncode}: {p.stderr.strip()[-800:]}")
    return p


def evaluate(ustar: str, trials: list[Trial], checkpoints: Path, data: Path, presets: list[str], out: Path,
             threads: int, say) -> dict:
    """{preset: {trial name: metrics}}: per preset, one `ustar replay` with every checkpoint
    (the comparison report in OUT/replay/<preset>/, its results cached in OUT/.replay-cache),
    then each checkpoint's pooled numbers from a replay served by that cache."""
    cache = out / ".replay-cache"
    models = [str(checkpoints / t.name) for t in trials]
    res: dict[str, dict] = {}
    for preset in presets:
        t0 = time.time()
        inp = str(data / f"{preset}.csv")
        cmd = [ustar, "replay", "--no-diagnostics", "--threads", str(threads), "--cache", str(cache),
               "--out", str(out / "replay" / preset)]
        for m in models:
            cmd += ["--model", m]
        _replay(cmd + ["--", inp], f"replay of {preset}")
        res[preset] = {}
        with tempfile.TemporaryDirectory(prefix=".ustar-study-") as tmp:
            for t, m in zip(trials, models, strict=True):
                p = _replay([ustar, "replay", "--no-diagnostics", "--threads", str(threads), "--cache", str(cache),
                             "--json", "--out", tmp, "--model", m, "--", inp], f"replay of {t.name} on {preset}")
                res[preset][t.name] = replay_metrics(json.loads(p.stdout))
        say(f"study: replayed {len(models)} checkpoint(s) on {preset} ({time.time() - t0:.0f} s)")
    return res


class _Lock:
    """An exclusive flock on OUT/.study.lock: one study per output folder at a time."""

    def __init__(self, out: Path):
        self.path = out / ".study.lock"
        self.f = None

    def __enter__(self):
        self.f = open(self.path, "a+")
        try:
            fcntl.flock(self.f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.f.close()
            raise StudyError(f"{self.path}: another `ustar-train study` is running on this --out") from None
        return self

    def __exit__(self, *exc):
        fcntl.flock(self.f, fcntl.LOCK_UN)
        self.f.close()


def _sigterm(signum, frame):
    """SIGTERM as Ctrl-C: unwinds through the `finally` blocks (Ray shut down, lock released)."""
    raise KeyboardInterrupt


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train study`."""
    from .train import PROFILES

    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated variants (default: e1,...,e8)")
    p.add_argument("--seeds", default=",".join(map(str, PAPER_SEEDS)),
                   help="comma-separated training seeds; E1 runs only at the first (default: 42,142,242,342,442)")
    p.add_argument("--profile", default="study", choices=sorted(PROFILES), help="training schedule (default: study)")
    p.add_argument("--data", required=True,
                   help="episode folder with id_train, id_val and, for the evaluation, <preset>.csv of each --presets")
    p.add_argument("--out", required=True,
                   help="study folder: checkpoints/, logs/, tune/, replay/, report/ (study.json, .md, .html)")
    p.add_argument("--address", default=None,
                   help="Ray cluster to use (`auto`, `ray://host:10001`); default: start a local Ray and stop it")
    p.add_argument("--max-concurrent", type=errors.positive_int, default=None,
                   help="trials at once (default: the CPU cores of this machine)")
    p.add_argument("--presets", default=",".join(EVAL_PRESETS),
                   help="presets to evaluate on, id_test first "
                   "(default: id_test,ood_wind,ood_param,ood_noise,ood_delay)")
    p.add_argument("--threads", type=errors.positive_int, default=None,
                   help="threads of each `ustar replay` (default: the CPU cores)")
    p.add_argument("--ustar", default=None,
                   help="the ustar binary (default: $USTAR_BIN, else target/release/ustar, else PATH)")
    p.add_argument("--json", action="store_true",
                   help="print the result (report files, trials trained and skipped) as JSON on stdout; "
                   "log lines and Tune's output go to stderr")


def run(args: argparse.Namespace) -> int:
    """`ustar-train study`: train the missing trials on Ray Tune, replay all, write the report."""
    from .fleet import _default_ustar
    from .study_report import build_report, write_report

    variants = parse_variants(args.variants)
    seeds = parse_seeds(args.seeds)
    presets = _csv_list(args.presets, "--presets")
    if presets[0] != "id_test":
        raise StudyError(f"--presets: {args.presets!r} must start with id_test (Tables 9 and 10)")
    data = errors.data_dir(args.data).resolve()
    for preset in presets:
        if not (data / f"{preset}.csv").is_file():
            raise StudyError(f"{data / (preset + '.csv')}: --presets {preset}: no such file; "
                             f"`ustar-train datagen --preset {preset} --out {args.data}` writes it")
    ustar = args.ustar or _default_ustar()
    if shutil.which(ustar) is None and not os.path.isfile(ustar):
        raise StudyError(f"--ustar {ustar}: no such binary (cargo build --release, or pass --ustar)")
    out = errors.out_dir(args.out)
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()
    max_conc = args.max_concurrent or _cores()
    threads = args.threads or _cores()
    trials = plan(variants, seeds)
    checkpoints = out / "checkpoints"

    log = sys.stderr if args.json else sys.stdout

    def say(text: str) -> None:
        print(text, file=log, flush=True)

    old = signal.signal(signal.SIGTERM, _sigterm)
    try:
        with _Lock(out):
            t0 = time.time()
            shutil.rmtree(checkpoints / PARTIAL, ignore_errors=True)  # killed trials' leftovers
            pending = []
            for t in trials:
                m = finished(checkpoints / t.name)
                if m is None:
                    pending.append(t)
                else:
                    say(f"study: skipped {t.name}: finished earlier ({DONE_MARKER} "
                        f"model.safetensors {m['sha256'].get('model.safetensors', '?')[:12]})")
                    if m.get("profile") != args.profile:
                        raise StudyError(f"{checkpoints / t.name}: trained with profile {m.get('profile')!r}, "
                                         f"not --profile {args.profile}; use another --out")
            cfg = {"profile": args.profile, "data": str(data), "checkpoints": str(checkpoints),
                   "log_dir": str(out / "logs")}
            if pending:
                with contextlib.redirect_stdout(log):  # Tune's tables too: stdout is for --json
                    run_trials(pending, cfg, args.address, max_conc, out / "tune", say)
            missing = [t.name for t in trials if finished(checkpoints / t.name) is None]
            if missing:
                raise TrialError(f"{checkpoints}: trial(s) {', '.join(missing)} did not finish")
            t_train = time.time() - t0
            with contextlib.suppress(OSError):
                (checkpoints / PARTIAL).rmdir()  # empty once every trial has been renamed into place
            metrics = evaluate(ustar, trials, checkpoints, data, presets, out, threads, say)
            runs = _append_run(out, t0, t_train, len(pending), len(trials) - len(pending))
            doc = build_report(trials=[(t.variant, t.seed, t.name) for t in trials], variants=variants,
                               seeds=seeds, profile=args.profile, metrics=metrics,
                               markers={t.name: finished(checkpoints / t.name) for t in trials},
                               runs=runs, machine=machine(), address=args.address, presets=presets)
            paths = write_report(doc, out / "report")
            say(f"study: {len(trials)} trial(s) ({len(pending)} trained now, {len(trials) - len(pending)} skipped); "
                f"report: {', '.join(str(p) for p in paths)}")
            if args.json:
                print(json.dumps({"report": [str(p) for p in paths], "trials": [t.name for t in trials],
                                  "trained": [t.name for t in pending],
                                  "skipped": [t.name for t in trials if t not in pending],
                                  "wall_time_s": doc["header"]["wall_time_s"]}, indent=1))
    finally:
        signal.signal(signal.SIGTERM, old)
    return 0


def _append_run(out: Path, t0: float, t_train: float, trained: int, skipped: int) -> list[dict]:
    """Add this invocation to OUT/runs.json (every run of this study, for the wall time)."""
    path = out / "runs.json"
    try:
        runs = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        runs = []
    runs.append({"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)), "wall_time_s": time.time() - t0,
                 "train_wall_time_s": t_train, "trained": trained, "skipped": skipped,
                 "ray_version": _ray_version(), "argv": sys.argv[1:]})
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(runs, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return runs


def _ray_version() -> str | None:
    try:
        import ray

        return ray.__version__
    except ImportError:
        return None
