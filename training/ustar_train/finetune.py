"""`ustar-train finetune`: adapt a checkpoint (zero-shot or identified by `ustar identify`) to
a target vehicle's flights.

The input scalers S_x, S_u, S_w and S_xdot are refitted to `--data`; then the parameters of
`--mode` are trained with train.py's losses (the S2 weight column, the rollout terms
included), early stopping on the `--holdout` flights (best epoch kept, `--patience` epochs
without improvement stop the stage); a checkpoint with a log-variance head then refits that
head alone (the S5-6 column), also early-stopped. Modes:
- `heads`: the residual, gate and log-variance heads (the GRU encoder, tau and the physics
  scales stay the parent's);
- `residual`: every network parameter and tau (the physics scales stay the parent's);
- `full`: everything, the physics scales included.
`--derivative-target` (default `forward`) sets the reference derivative of the derivative
terms (der, fast, res): `forward` is the one-step increment (x_{t+1} - x_t) / dt, the very
quantity the model's Euler step predicts; `central` is train.py's central difference
(x_{t+1} - x_{t-1}) / 2dt. On recorded flights whose rates carry white measurement noise
(the PX4 SITL logs: lag-1 autocorrelation of the rate increments about -0.55) the central
difference is a different target from the one-step one and pulls the one-step prediction
away from it (docs/identification.md, "Why one-step").
Every random draw is seeded (`--seed`). The result is a normal checkpoint (export.py, with
golden windows from the held-out flights for the Rust parity test) whose card records the
parent's model.json sha256 (`parent_sha256`) and what was refit (`finetune`).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from . import errors
from .episodes import Episode, read_episodes
from .errors import UserError, positive_int
from .export import build_card, load_checkpoint, sha256_file, write_checkpoint
from .model import UStarModel, fit_scalers
from .train import (
    GAMMA,
    PROFILES,
    STAGE_WEIGHTS,
    Stage,
    WindowSet,
    _init_uncertainty,
    _losses,
    _seed_all,
    _stage_weights,
    _validate,
    training_batch,
)

MODES = ("heads", "residual", "full")
DERIVATIVE_TARGETS = ("forward", "central")
WIND_SCALERS = ("auto", "refit", "parent")
#: The airframe of a parent card without `training.airframe` (ustar-train cards are trained
#: on JSBSim c172x; the report assumes the same).
DEFAULT_PARENT_AIRFRAME = "c172x"
#: Horizontal wind std (m/s, the larger of north and east) under which `--wind-scaler auto`
#: keeps the parent's S_w: data without wind cannot scale it (a refit scale of a few cm/s
#: puts a flight's real wind tens of scales out of range).
WIND_STD_MIN = 0.5
# Window stride per epoch, batch and rollout sizes: the `cpu` profile's.
PROFILE = "cpu"


class FinetuneError(UserError, RuntimeError):
    """Fine-tuning data or options are unusable."""


def _trainable(model: UStarModel, mode: str) -> list[torch.nn.Parameter]:
    """The mean-predictor parameters `mode` trains (the log-variance head is refit after)."""
    out = []
    for n, p in model.named_parameters():
        if n.startswith(("logvar_head.", "logvar_offset")):
            continue
        if mode == "heads" and not n.startswith(("residual_head.", "gate_head.")):
            continue
        if mode == "residual" and n.startswith("physics."):
            continue
        out.append(p)
    return out


def read_flights(paths: list[str], flag: str) -> tuple[list[Episode], list[dict]]:
    """Episodes of the episode CSVs (or folders of them) in `paths`, with each file's sha256."""
    files: list[Path] = []
    for p in paths:
        q = Path(p)
        if q.is_dir():
            found = sorted(q.glob("*.csv"))
            if not found:
                raise FinetuneError(f"{flag} {q}: folder holds no episode CSV")
            files.extend(found)
        elif q.is_file():
            files.append(q)
        else:
            raise FinetuneError(f"{flag} {q}: no such file or folder")
    eps: list[Episode] = []
    record = []
    for f in files:
        got = read_episodes(f)
        eps.extend(got)
        record.append({"file": f.name, "sha256": sha256_file(f), "episodes": len(got),
                       "samples": int(sum(len(e) for e in got))})
    return eps, record


def finetune(model: UStarModel, train_eps: list[Episode], hold_eps: list[Episode], mode: str, seed: int,
             epochs: int, patience: int, log=print, window_stride: int | None = None,
             derivative_target: str = "forward", wind_scaler: str = "auto") -> tuple[UStarModel, dict]:
    """Refit the scalers on `train_eps` and train `mode`'s parameters; returns the model and the record.

    `derivative_target` is the reference derivative of the der, fast and res terms
    (module docs): "forward" (x_{t+1} - x_t) / dt or "central" (train.py's). `wind_scaler`:
    "refit", "parent" (keep the parent's S_w) or "auto" (the parent's when the horizontal wind
    of `train_eps` has a std under WIND_STD_MIN, else refit).
    """
    if wind_scaler not in WIND_SCALERS:
        raise FinetuneError(f"--wind-scaler: {wind_scaler!r}, expected one of {', '.join(WIND_SCALERS)}")
    if mode not in MODES:
        raise FinetuneError(f"--mode: {mode!r}, expected one of {', '.join(MODES)}")
    if derivative_target not in DERIVATIVE_TARGETS:
        raise FinetuneError(f"--derivative-target: {derivative_target!r}, expected one of "
                            f"{', '.join(DERIVATIVE_TARGETS)}")
    _seed_all(seed)
    rng = np.random.default_rng(seed)
    prof = dict(PROFILES[PROFILE])
    if window_stride is not None:
        prof["window_stride"] = window_stride
        prof["val_stride"] = 2 * window_stride
    H, dt, K = model.cfg.history, model.cfg.dt, prof["rollout_K"]
    for what, eps in (("--data", train_eps), ("--holdout", hold_eps)):
        if not any(len(e) > H + K for e in eps):
            raise FinetuneError(f"{what}: no episode longer than H + K = {H + K} samples")
    parent_w = (model.scaler.w_mean.detach().clone(), model.scaler.w_scale.detach().clone())
    scalers = fit_scalers(model, train_eps, dt)
    wind_std = float(np.concatenate([e.w for e in train_eps])[:, :2].std(0).max())
    keep_w = wind_scaler == "parent" or (wind_scaler == "auto" and wind_std < WIND_STD_MIN)
    if keep_w:
        model.scaler.w_mean.copy_(parent_w[0])
        model.scaler.w_scale.copy_(parent_w[1])
        scalers.pop("w")
        log(f"[finetune {mode}] wind scaler kept from the parent (--wind-scaler {wind_scaler}; horizontal wind "
            f"std of --data {wind_std:.3g} m/s)")
    tset = WindowSet(train_eps, H, K, dt)
    vset = WindowSet(hold_eps, H, K, dt)
    if derivative_target == "forward":
        for ws in (tset, vset):
            forward_reference(ws, dt)
    vidx = np.arange(0, len(vset), prof["val_stride"])
    d = tset.dx[:, [1, 3, 4, 5]]
    consts = {"s_delta_H": torch.as_tensor(np.maximum(d.std(0), 1e-12), dtype=torch.float32)}
    device = torch.device("cpu")
    stages = [Stage("F1", "S2", 1e-3)]
    if model.comp["logvar"]:
        stages.append(Stage("F2", "S5-6", 1e-3, True))
    record: dict = {"mode": mode, "seed": seed, "profile": PROFILE, "window_stride": prof["window_stride"],
                    "val_stride": prof["val_stride"], "max_epochs": epochs, "patience": patience,
                    "derivative_target": derivative_target, "wind_scaler": wind_scaler,
                    "wind_std_data": wind_std, "wind_scaler_kept": keep_w, "train_windows": len(tset),
                    "holdout_windows": len(vidx), "rollout_K": K,
                    "rollout_gamma": GAMMA, "torch_version": torch.__version__, "stages": []}
    t0 = time.time()
    log(f"[finetune {mode}] {len(train_eps)} episode(s), {len(tset)} windows; held out {len(hold_eps)} "
        f"episode(s), {len(vidx)} validation windows; up to {epochs} epochs per stage, patience {patience}")
    for stage in stages:
        weights = _stage_weights(stage, model)
        for p in model.parameters():
            p.requires_grad_(False)
        if stage.uncertainty_only:
            params = model.uncertainty_parameters()
            record["logvar_offset_init"] = _init_uncertainty(model, tset, device, rng)
        else:
            params = _trainable(model, mode)
        for p in params:
            p.requires_grad_(True)
        opt = torch.optim.Adam(params, lr=stage.lr)
        rollout_n = prof["rollout_batch"] if any(weights.get(k, 0) for k in ("roll", "pos", "gate")) else 0
        val0 = _validate(model, vset, vidx, weights, stage.weights, consts, K, device, 512, 128 if rollout_n else 0)
        best = (val0, 0, copy.deepcopy(model.state_dict()))
        hist = [{"epoch": 0, "val_total": val0}]
        since = 0
        for ep in range(epochs):
            idx = np.arange(int(rng.integers(prof["window_stride"])), len(tset), prof["window_stride"])
            rng.shuffle(idx)
            nb = math.ceil(len(idx) / prof["batch"])
            tot = 0.0
            for bi in range(nb):
                b = training_batch(model, tset, idx[bi * prof["batch"]:(bi + 1) * prof["batch"]], device, rollout_n,
                                   rng)
                loss, _ = _losses(model, b, weights, stage.weights, consts, K)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()
                tot += float(loss.detach())
            val = _validate(model, vset, vidx, weights, stage.weights, consts, K, device, 512,
                            128 if rollout_n else 0)
            hist.append({"epoch": ep + 1, "train_total": tot / max(nb, 1), "val_total": val})
            log(f"[finetune {mode}] {stage.name} epoch {ep + 1}/{epochs}: train {tot / max(nb, 1):.6g} "
                f"held-out {val:.6g} {time.time() - t0:.0f}s")
            if val < best[0]:
                best, since = (val, ep + 1, copy.deepcopy(model.state_dict())), 0
            else:
                since += 1
                if since >= patience:
                    break
        model.load_state_dict(best[2])
        record["stages"].append({"stage": stage.name, "weights_column": stage.weights,
                                 "weights": STAGE_WEIGHTS[stage.weights], "lr": stage.lr,
                                 "uncertainty_only": stage.uncertainty_only, "best_epoch": best[1],
                                 "best_val": best[0], "history": hist})
    for p in model.parameters():
        p.requires_grad_(True)
    record["wall_time_s"] = time.time() - t0
    record["scalers_refit"] = sorted(scalers)
    return model, record


def forward_reference(ws: WindowSet, dt: float) -> None:
    """Replace the window set's reference derivative by the one-step increment dx / dt.

    `ws.dx` holds x_{t+1} - x_t (angles wrapped) for every row but each episode's last, which
    no window ends on; the model's Euler step is mean = x_t + dt xdot, so this reference is
    the xdot that predicts x_{t+1} exactly.
    """
    ws.xdot = ws.dx / dt


def card_markdown(card: dict) -> str:
    """A short MODEL_CARD.md for a fine-tuned checkpoint: parent, mode, flights, stages."""
    ft = card["finetune"]
    s = (f"# {card['name']}\n\nFine-tuned by `ustar-train finetune` (mode `{ft['mode']}`, seed {ft['seed']}) from "
         f"`{ft['parent_name']}` (model.json sha256 `{ft['parent_sha256']}`). Refit: {'; '.join(ft['refit'])}.\n\n"
         "| file | role | episodes | samples | sha256 |\n|---|---|---:|---:|---|\n")
    for role in ("data", "holdout"):
        for r in ft[role]:
            s += f"| {r['file']} | {role} | {r['episodes']} | {r['samples']} | `{r['sha256']}` |\n"
    s += "\n| stage | best epoch | best held-out loss |\n|---|---:|---:|\n"
    for st in card["training"]["stages"]:
        s += f"| {st['stage']} | {st['best_epoch']} | {st['best_val']:.6g} |\n"
    return s


EXAMPLES = [
    "ustar-train finetune --model models/e5-px4-sih-identified --data fit/ --holdout val/ --out models/e5-px4-sih "
    "--mode residual",
    "ustar-train finetune --model models/e5-default --data a.csv --holdout b.csv --out runs/ft --mode heads "
    "--seed 1 --epochs 5",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train finetune`."""
    p.add_argument("--model", required=True, help="parent checkpoint folder (zero-shot or from `ustar identify`)")
    p.add_argument("--data", required=True, nargs="+", help="target-vehicle episode CSVs or folders: fitted")
    p.add_argument("--holdout", required=True, nargs="+",
                   help="target-vehicle episode CSVs or folders for early stopping and the golden windows "
                        "(never the flights you evaluate on)")
    p.add_argument("--out", required=True, help="output checkpoint folder (replaced whole)")
    p.add_argument("--mode", required=True, choices=MODES, help="which parameters learn (module docs)")
    p.add_argument("--seed", type=int, default=42, help="seed of every random draw (default 42)")
    p.add_argument("--epochs", type=positive_int, default=12, help="most epochs per stage (default 12)")
    p.add_argument("--patience", type=positive_int, default=3,
                   help="epochs without held-out improvement that end a stage (default 3)")
    p.add_argument("--name", default=None, help="name in model.json (default: the --out folder's name)")
    p.add_argument("--window-stride", type=positive_int, default=4,
                   help="every N-th training window per epoch, a new random phase each epoch; held-out windows "
                        "every 2N-th (default 4)")
    p.add_argument("--derivative-target", choices=DERIVATIVE_TARGETS, default="forward",
                   help="reference derivative of the der/fast/res loss terms: forward = (x[t+1] - x[t]) / dt, "
                        "the one-step increment; central = train.py's (x[t+1] - x[t-1]) / 2dt (default forward)")
    p.add_argument("--wind-scaler", choices=WIND_SCALERS, default="auto",
                   help="wind scaler S_w: refit to --data, kept from the parent, or auto = the parent's when the "
                        f"--data horizontal wind std is under {WIND_STD_MIN} m/s (default auto)")
    p.add_argument("--airframe", default=None,
                   help="what the checkpoint is adapted to, written to training.airframe (the report's verdict "
                        "names it; a name containing px4 marks a PX4 vehicle), e.g. px4_sih_airplane (default: "
                        "'the vehicle of' and the --data file names)")
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads (default: 2)")
    p.add_argument("--json", action="store_true", help='print {"finetuned": folder} as JSON on stdout')


def run(args: argparse.Namespace) -> int:
    """`ustar-train finetune`; exit status."""
    torch.set_num_threads(args.threads)
    mdir = errors.model_dir(args.model)
    model, parent = load_checkpoint(mdir)
    out = Path(args.out)
    errors.out_dir(out.parent if str(out.parent) else Path("."), "--out")
    name = args.name or out.name
    if not name or "/" in name or name in (".", ".."):
        raise UserError(f"--name: {name!r} is not a folder name")
    train_eps, train_rec = read_flights(args.data, "--data")
    hold_eps, hold_rec = read_flights(args.holdout, "--holdout")
    shared = {r["sha256"] for r in train_rec} & {r["sha256"] for r in hold_rec}
    if shared:
        raise FinetuneError("--data and --holdout share a file (same sha256): a flight is never both fitted and "
                            "held out")
    parent_airframe = (parent.get("training") or {}).get("airframe") or DEFAULT_PARENT_AIRFRAME
    airframe = args.airframe or "the vehicle of " + ", ".join(r["file"] for r in train_rec)
    model, record = finetune(model, train_eps, hold_eps, args.mode, args.seed, args.epochs, args.patience,
                             window_stride=args.window_stride, derivative_target=args.derivative_target,
                             wind_scaler=args.wind_scaler)
    from .envelope import compute

    # what the checkpoint is adapted to: the report's verdict names it (src/report/verdict.rs)
    record["airframe"], record["adapted_from"] = airframe, parent_airframe

    phys_src = parent.get("physics", {}).get("source", "")
    card = build_card(model, name, training=record, metrics={}, physics_source=phys_src,
                      envelope=compute(train_eps, model.cfg.history, "finetune"))
    card["parent_sha256"] = sha256_file(mdir / "model.json")
    card["finetune"] = {"parent_name": parent.get("name"), "parent_sha256": card["parent_sha256"],
                        "mode": args.mode, "seed": args.seed, "derivative_target": args.derivative_target,
                        "refit": [f"scalers {', '.join(record['scalers_refit'])} (on --data)"
                                  + ("; scaler w kept from the parent" if record["wind_scaler_kept"] else "")]
                        + {"heads": ["residual_head", "gate_head"],
                           "residual": ["encoder", "residual_head", "gate_head", "tau"],
                           "full": ["encoder", "residual_head", "gate_head", "tau", "physics.log_scales"]}[args.mode]
                        + (["logvar_head", "logvar_offset"] if model.comp["logvar"] else []),
                        "data": train_rec, "holdout": hold_rec}
    if "identification" in parent:
        card["identification"] = parent["identification"]
    write_checkpoint(model, out, card, hold_eps, model_card=card_markdown(card))
    print(json.dumps({"finetuned": str(out)}) if args.json else f"fine-tuned {out}")
    return 0
