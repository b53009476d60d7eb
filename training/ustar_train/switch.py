"""`ustar-train switch`: two checkpoints and a rule that picks one of them per flight.

A switch folder holds a nominal expert (`nominal/`, trained on the airframe and wind it
knows), a robust expert (`robust/`, trained for the shifts) and `switch.json`. The rule
reads only a rollout's warm start, the first H recorded samples: its features are, per
dynamic component, the mean and the standard deviation of the nominal expert's scaled
innovation over those H - 1 steps (what its prior missed), and the mean wind speed over the
H samples (a steady wind the prior models leaves little innovation; 13 values). The score is their
squared Mahalanobis distance from the calibration flights' features (covariance shrunk
towards its diagonal by `shrinkage`). A flight whose score is at most the threshold is
replayed, one-step and recursively, by the nominal expert, any other by the robust one.
The threshold is the split-conformal (1 - alpha) quantile of the calibration flights'
leave-one-out scores: a flight exchangeable with them keeps the nominal expert with
probability at least 1 - alpha. docs/checkpoint-format.md "Switch" has the file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from . import errors
from .episodes import Episode, read_split_file
from .errors import UserError
from .export import CheckpointError, load_checkpoint, replace_folder, sha256_file

SWITCH_FILE = "switch.json"
SWITCH_FORMAT = "ustar-switch"
SWITCH_VERSION = 1
EXPERTS = ("nominal", "robust")
DEFAULT_SHRINKAGE = 0.2
DEFAULT_ALPHA = 0.05
DEFAULT_SPLITS = "id_train,id_val"
FEATURES = [f"{s}_{c}" for s in ("mean", "sd") for c in ("u_dot", "v_dot", "w_dot", "p_dot", "q_dot", "r_dot")] + [
    "mean_wind_speed"]

EXAMPLES = [
    "ustar-train switch --nominal runs/e5-nominal --robust runs/e5-wide --data data/ --out models/e5-robust",
]


def is_switch(path: str | os.PathLike) -> bool:
    """True when `path` is a switch folder (holds switch.json)."""
    return (Path(path) / SWITCH_FILE).is_file()


@torch.no_grad()
def warm_features(model, x0: np.ndarray, u0: np.ndarray, w0: np.ndarray) -> np.ndarray:
    """The rule's features of warm starts x0 [B, H, 12], u0 [B, H, 4], w0 [B, H, 3]: [B, 13],
    the mean then the population SD of the scaled innovation over the H - 1 steps, then the
    mean wind speed (m/s) over the H samples."""
    m = model.double().eval()
    x, u, w = (torch.as_tensor(np.asarray(a), dtype=torch.float64) for a in (x0, u0, w0))
    i = m.warm_innovations(x, u, w)
    return torch.cat([i.mean(1), i.std(1, unbiased=False), w.norm(dim=2).mean(1, keepdim=True)], 1).numpy()


def flight_features(model, episodes: list[Episode]) -> np.ndarray:
    """[flights, 13] features of each flight's warm start (every flight has >= H samples)."""
    H = model.cfg.history
    return warm_features(model, *(np.stack([getattr(e, k)[:H] for e in episodes]) for k in ("x", "u", "w")))


def shrunk_covariance(F: np.ndarray, shrinkage: float) -> np.ndarray:
    """(1 - s) S + s diag(S), S the sample covariance (denominator n - 1) of the rows of F."""
    S = np.cov(F.T)
    return (1.0 - shrinkage) * S + shrinkage * np.diag(np.diag(S))


def scores(F: np.ndarray, mean: np.ndarray, inv_cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of each row of F."""
    z = np.asarray(F) - mean
    return np.einsum("ij,jk,ik->i", z, inv_cov, z)


def fit(F: np.ndarray, shrinkage: float, alpha: float) -> dict:
    """The rule's parameters from calibration features F [n, 13] (module doc)."""
    n = len(F)
    k = math.ceil((n + 1) * (1.0 - alpha))
    if k > n:
        raise UserError(f"switch: {n} calibration flights are too few for alpha = {alpha}: "
                        f"the conformal quantile needs n >= {math.ceil(1.0 / alpha) - 1}")
    loo = np.empty(n)
    for j in range(n):
        rest = np.delete(F, j, 0)
        loo[j] = scores(F[j:j + 1], rest.mean(0), np.linalg.inv(shrunk_covariance(rest, shrinkage)))[0]
    cov = shrunk_covariance(F, shrinkage)
    if not np.all(np.isfinite(cov)) or np.linalg.cond(cov) > 1e12:
        raise UserError("switch: the calibration features' covariance is singular (are the flights identical?)")
    return {"mean": F.mean(0), "inv_cov": np.linalg.inv(cov), "threshold": float(np.sort(loo)[k - 1]),
            "loo_scores": loo}


def check_experts(nominal, robust, where: str) -> None:
    """The experts must share what a replay fixes once: H, dt, integrator, heads."""
    if not nominal.comp["physics"]:
        raise UserError(f"{where}: the nominal expert has no physics branch; the rule reads its prior's innovation")
    for what, a, b in (("history", nominal.cfg.history, robust.cfg.history), ("dt", nominal.cfg.dt, robust.cfg.dt),
                       ("integrator", nominal.cfg.integrator, robust.cfg.integrator),
                       ("log-variance head", nominal.comp["logvar"], robust.comp["logvar"]),
                       ("physics branch", nominal.comp["physics"], robust.comp["physics"])):
        if a != b:
            raise UserError(f"{where}: the experts differ in {what} (nominal {a}, robust {b})")


def load_switch(path: str | os.PathLike) -> tuple[dict, dict]:
    """(switch.json, {expert: (model, card)}) of a switch folder, checked."""
    path = Path(path)
    spath = path / SWITCH_FILE
    try:
        doc = json.loads(spath.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{spath}: {e}") from None
    if doc.get("format") != SWITCH_FORMAT or doc.get("format_version") != SWITCH_VERSION:
        raise CheckpointError(f"{spath}: format {doc.get('format')!r} version {doc.get('format_version')!r}, "
                              f"expected {SWITCH_FORMAT!r} {SWITCH_VERSION}")
    rule = doc.get("rule")
    try:
        mean = np.asarray(rule["mean"], dtype=float)
        inv = np.asarray(rule["inv_cov"], dtype=float)
        thr = float(rule["threshold"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{spath}: rule: missing or malformed field ({e})") from None
    k = len(FEATURES)
    if mean.shape != (k,) or inv.shape != (k, k) or not (np.all(np.isfinite(mean)) and np.all(np.isfinite(inv))
                                                           and math.isfinite(thr)):
        raise CheckpointError(f"{spath}: rule.mean must be {k} finite numbers, rule.inv_cov {k} x {k}, "
                              "rule.threshold finite")
    experts = {}
    for e in EXPERTS:
        sub = doc.get("experts", {}).get(e)
        if not isinstance(sub, str) or "/" in sub or sub in ("", ".", ".."):
            raise CheckpointError(f"{spath}: experts.{e} must name a sub-folder")
        experts[e] = load_checkpoint(path / sub)
        want = doc.get("expert_cards", {}).get(e, {}).get("card_sha256")
        got = sha256_file(path / sub / "model.json")
        if want is not None and want != got:
            raise CheckpointError(f"{spath}: expert_cards.{e}.card_sha256 is {want} but {path / sub}/model.json has "
                                  f"{got}: the rule was fitted for another checkpoint; rebuild the switch")
    check_experts(experts["nominal"][0], experts["robust"][0], str(spath))
    return doc, experts


def choose(doc: dict, nominal, episodes: list[Episode]) -> tuple[list[str], np.ndarray]:
    """Each flight's expert name and score by the rule of switch.json `doc`."""
    r = doc["rule"]
    s = scores(flight_features(nominal, episodes), np.asarray(r["mean"]), np.asarray(r["inv_cov"]))
    return ["nominal" if v <= r["threshold"] else "robust" for v in s], s


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train switch`."""
    p.add_argument("--nominal", required=True, help="checkpoint folder of the nominal expert (with physics)")
    p.add_argument("--robust", required=True, help="checkpoint folder of the robust expert")
    p.add_argument("--data", required=True, help="folder holding <split>.csv of the calibration splits")
    p.add_argument("--splits", default=DEFAULT_SPLITS,
                   help=f"calibration splits, the nominal expert's own flights (default: {DEFAULT_SPLITS})")
    p.add_argument("--shrinkage", type=float, default=DEFAULT_SHRINKAGE,
                   help=f"weight of the diagonal in the covariance, in [0, 1] (default: {DEFAULT_SHRINKAGE})")
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA,
                   help=f"share of nominal flights the rule may hand to the robust expert (default: {DEFAULT_ALPHA})")
    p.add_argument("--name", default=None, help="the switch's name (default: the --out folder's name)")
    p.add_argument("--out", required=True, help="switch folder to write (replaced as a whole)")


def run(args: argparse.Namespace) -> int:
    """`ustar-train switch`: fit the rule and write the switch folder; exit status."""
    if not 0.0 <= args.shrinkage <= 1.0:
        raise UserError(f"--shrinkage must be in [0, 1], got {args.shrinkage}")
    if not 0.0 < args.alpha < 1.0:
        raise UserError(f"--alpha must be in (0, 1), got {args.alpha}")
    out = errors.out_dir(args.out)
    srcs = {"nominal": errors.model_dir(args.nominal, "--nominal"), "robust": errors.model_dir(args.robust, "--robust")}
    for e, d in srcs.items():
        if out.exists() and Path(d).resolve().is_relative_to(out.resolve()):
            raise UserError(f"--{e} {d}: lies inside --out {out}, which is replaced")
    models = {e: load_checkpoint(d) for e, d in srcs.items()}
    nominal = models["nominal"][0]
    check_experts(nominal, models["robust"][0], "--nominal/--robust")
    torch.set_num_threads(1)
    splits = [s for s in args.splits.split(",") if s]
    if not splits:
        raise UserError("--splits: no split named")
    data = errors.data_dir(args.data)
    eps = [e for s in splits for e in read_split_file(data, s, nominal.cfg.history)]
    F = flight_features(nominal, eps)
    r = fit(F, args.shrinkage, args.alpha)
    from safetensors.numpy import load_file

    g = load_file(str(Path(srcs["nominal"]) / "golden.safetensors"))
    golden = scores(warm_features(nominal, g["windows.x"], g["windows.u"], g["windows.w"]), r["mean"], r["inv_cov"])
    kept = int((r["loo_scores"] <= r["threshold"]).sum())
    doc = {
        "format": SWITCH_FORMAT, "format_version": SWITCH_VERSION, "name": args.name or out.name,
        "experts": {e: e for e in EXPERTS},
        "expert_cards": {e: {"name": models[e][1].get("name"), "card_sha256": sha256_file(Path(d) / "model.json")}
                         for e, d in srcs.items()},
        "rule": {"features": FEATURES, "mean": r["mean"].tolist(), "inv_cov": r["inv_cov"].tolist(),
                 "threshold": r["threshold"], "shrinkage": args.shrinkage, "alpha": args.alpha},
        "calibration": {"splits": splits, "flights": len(eps), "kept_nominal_leave_one_out": kept},
        "golden": {"what": "scores of nominal/golden.safetensors windows.x/u/w read as warm starts",
                   "scores": golden.tolist()},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp", dir=out.parent))
    try:
        for e, d in srcs.items():
            shutil.copytree(d, tmp / e)
        keep = [p for p in (out.glob("*.md") if out.exists() else []) if p.is_file()]
        for p in keep:  # a hand-written MODEL_CARD.md survives a rebuild
            shutil.copy2(p, tmp / p.name)
        (tmp / SWITCH_FILE).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"switch {doc['name']}: {len(eps)} calibration flights ({', '.join(splits)}); "
          f"threshold {r['threshold']:.4g}; {kept} of {len(eps)} keep the nominal expert left out; wrote {out}")
    return 0


def route(doc: dict, experts: dict, episodes: list[Episode]) -> tuple[list, list[str], list[float | None]]:
    """Per episode: the expert model that replays it, its name and the score (flights shorter
    than H, which no replay scores, go to the nominal expert with no score)."""
    nominal = experts["nominal"][0]
    H = nominal.cfg.history
    names: list[str] = ["nominal"] * len(episodes)
    sc: list[float | None] = [None] * len(episodes)
    idx = [i for i, e in enumerate(episodes) if len(e) >= H]
    if idx:
        n, s = choose(doc, nominal, [episodes[i] for i in idx])
        for i, a, b in zip(idx, n, s, strict=True):
            names[i], sc[i] = a, float(b)
    return [experts[n][0] for n in names], names, sc


def report_info(sw: tuple[dict, dict], path: str | os.PathLike) -> dict:
    """The `model.switch` block of a report of the loaded switch `sw` (load_switch), as
    `ustar replay` writes it (docs/report-schema.md)."""
    doc, experts = sw
    path = Path(path)

    def expert(e: str) -> dict:
        d = path / doc["experts"][e]
        return {"name": experts[e][1].get("name"), "card_sha256": sha256_file(d / "model.json"), "dir": str(d)}

    return {"name": doc.get("name") or path.name, "dir": str(path), "switch_sha256": sha256_file(path / SWITCH_FILE),
            "threshold": doc["rule"]["threshold"], "nominal": expert("nominal"), "robust": expert("robust")}
