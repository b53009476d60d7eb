"""`ustar-train evaluate`: the paper's metrics (Tables 5, 7, 8, 9) for a checkpoint on a preset.

Predictions run in float64 (the F32 weights widened), then docs/metrics.md is applied by
`metrics.py`: one-step RMSE per state and group for the model, Persistence and (with a
physics branch) the physics-only baseline; derivative RMSE; one-step uncertainty (PICP,
MPIW, NLL, calibration); recursive rollout (horizons, whole flight, position, normalised
curve); and the flight-level paired comparison with Persistence. Per episode and pooled.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

from .episodes import Episode, read_dir
from .metrics import SSE, Rollout, Uncertainty, paired_comparison, state_error
from .model import UStarModel, reference_derivative


def _windows(a: np.ndarray, H: int) -> np.ndarray:
    """Windows ending at t = H-1 .. N-2 of a [N, d] array: [N-H, H, d]."""
    v = np.lib.stride_tricks.sliding_window_view(a, H, axis=0)  # [N-H+1, d, H]
    return np.ascontiguousarray(np.swapaxes(v, 1, 2)[: len(a) - H])


@torch.no_grad()
def one_step_predictions(model: UStarModel, ep: Episode, batch: int = 512) -> dict[str, np.ndarray]:
    """Float64 one-step outputs for every window of a flight (model must be double)."""
    H = model.cfg.history
    xw, uw, ww = _windows(ep.x, H), _windows(ep.u, H), _windows(ep.w, H)
    keys = ["mean", "xdot"] + [k for k in ("logvar", "gate") if model.comp[k]]
    out: dict[str, list] = {k: [] for k in keys}
    if model.comp["physics"]:
        out["physics_mean"] = []
    for s in range(0, len(xw), batch):
        X = torch.as_tensor(xw[s:s + batch], dtype=torch.float64)
        U = torch.as_tensor(uw[s:s + batch], dtype=torch.float64)
        W = torch.as_tensor(ww[s:s + batch], dtype=torch.float64)
        o = model(X, U, W)
        for k in keys:
            out[k].append(o[k].numpy())
        if model.comp["physics"]:
            out["physics_mean"].append(model.physics_step(X[:, -1], U[:, -1], W[:, -1]).numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


@torch.no_grad()
def rollout_predictions(model: UStarModel, episodes: list[Episode]) -> list[np.ndarray]:
    """Recursive rollout of every flight (warm start: first H recorded states), batched by length."""
    H = model.cfg.history
    res: list[np.ndarray | None] = [None] * len(episodes)
    by_len: dict[int, list[int]] = {}
    for i, ep in enumerate(episodes):
        by_len.setdefault(len(ep), []).append(i)
    for n, idx in by_len.items():
        x0 = torch.as_tensor(np.stack([episodes[i].x[:H] for i in idx]), dtype=torch.float64)
        u = torch.as_tensor(np.stack([episodes[i].u for i in idx]), dtype=torch.float64)
        w = torch.as_tensor(np.stack([episodes[i].w for i in idx]), dtype=torch.float64)
        pred, _ = model.rollout(x0, u, w, n - H)
        for j, i in enumerate(idx):
            res[i] = pred[j].numpy()
    return res  # type: ignore[return-value]


def evaluate_episodes(model: UStarModel, episodes: list[Episode], rollout: bool = True) -> dict:
    """All metrics of docs/metrics.md for one preset's flights: {'pooled', 'episodes', 'skipped'}."""
    m = copy.deepcopy(model).double().eval().cpu()
    H, dt = m.cfg.history, m.cfg.dt
    x_scale = m.scaler.x_scale.double().numpy()
    usable = [ep for ep in episodes if len(ep) >= H + 1]
    skipped = [{"episode_id": int(ep.id), "samples": len(ep), "reason": f"fewer than H + 1 = {H + 1} samples"}
               for ep in episodes if len(ep) < H + 1]
    pooled = {"model": SSE(), "persistence": SSE(), "physics": SSE(), "derivative": SSE()}
    unc = Uncertainty()
    roll_m, roll_p = Rollout(dt, x_scale), Rollout(dt, x_scale)
    gate_sum, gate_n = np.zeros(6), 0
    per_ep = []
    rolls = rollout_predictions(m, usable) if rollout else [None] * len(usable)
    pers_all, model_all = [], []
    for ep, rp in zip(usable, rolls, strict=True):
        pr = one_step_predictions(m, ep)
        tgt = ep.x[H:]
        cur = ep.x[H - 1:-1]
        e_m = state_error(pr["mean"], tgt)
        e_p = state_error(cur, tgt)
        ref_d = reference_derivative(ep.x, dt)[H - 1:-1]
        e_d = pr["xdot"] - ref_d
        s_m, s_p, s_d = SSE().add(e_m), SSE().add(e_p), SSE().add(e_d)
        pooled["model"].merge(s_m)
        pooled["persistence"].merge(s_p)
        pooled["derivative"].merge(s_d)
        rec: dict = {"episode_id": int(ep.id), "split": ep.split, "samples": len(ep), "windows": len(tgt),
                     "one_step": {"model": s_m.report(), "persistence": s_p.report()},
                     "derivative": s_d.report()}
        if "physics_mean" in pr:
            s_ph = SSE().add(state_error(pr["physics_mean"], tgt))
            pooled["physics"].merge(s_ph)
            rec["one_step"]["physics"] = s_ph.report()
        if "logvar" in pr:
            u1 = Uncertainty().add(e_m, pr["logvar"])
            unc.merge(u1)
            rec["uncertainty"] = u1.report()
        if "gate" in pr:
            gate_sum += pr["gate"].sum(0)
            gate_n += len(pr["gate"])
            rec["gate_mean"] = [float(v) for v in pr["gate"].mean(0)]
        if rp is not None:
            r1 = Rollout(dt, x_scale).add(state_error(rp, tgt))
            rpers = Rollout(dt, x_scale).add(state_error(np.repeat(ep.x[H - 1:H], len(tgt), 0), tgt))
            roll_m.merge(r1)
            roll_p.merge(rpers)
            rec["rollout"] = {"model": r1.report(), "persistence": rpers.report()}
        pers_all.append(s_p.groups()["all"])
        model_all.append(s_m.groups()["all"])
        per_ep.append(rec)
    out_pooled: dict = {"one_step": {"model": pooled["model"].report(), "persistence": pooled["persistence"].report()},
                        "derivative": pooled["derivative"].report(),
                        "paired_vs_persistence": paired_comparison(pers_all, model_all)}
    if m.comp["physics"]:
        out_pooled["one_step"]["physics"] = pooled["physics"].report()
    if m.comp["logvar"]:
        out_pooled["uncertainty"] = unc.report()
    if gate_n:
        out_pooled["gate_mean"] = [float(v) for v in gate_sum / gate_n]
    if m.comp["tau"]:
        out_pooled["tau"] = float(m.tau().detach())
    if rollout:
        out_pooled["rollout"] = {"model": roll_m.report(), "persistence": roll_p.report()}
    return {"n_flights": len(usable), "skipped": skipped, "pooled": out_pooled, "episodes": per_ep}


def summary(result: dict) -> dict:
    """The headline numbers (Tables 5, 8, 9) of an `evaluate_episodes` result."""
    p = result["pooled"]
    g = p["one_step"]["model"]["groups"]
    s = {"one_step_rmse_all": g["all"], "body_velocity": g["body_velocity"], "angular_rate": g["angular_rate"],
         "attitude": g["attitude"], "position": g["position"],
         "persistence_rmse_all": p["one_step"]["persistence"]["groups"]["all"]}
    if "rollout" in p:
        r = p["rollout"]["model"]
        s["rollout_position_rmse"] = r["position_rmse"]
        s["rollout_rmse_20s"] = r["horizon_rmse"].get("20")
    if "uncertainty" in p:
        u = p["uncertainty"]
        s.update(picp95=u["picp95"], picp90=u["picp90"], nll=u["nll"], mpiw95=u["mpiw95"],
                 calibration_error95=u["calibration_error95"])
    return s


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train evaluate`."""
    p.add_argument("--model", required=True, help="checkpoint folder (model.json + model.safetensors)")
    p.add_argument("--data", required=True, help="episode folder (all *.csv; episodes selected by split label)")
    p.add_argument("--preset", required=True, help="split label to evaluate, e.g. id_test, ood_wind")
    p.add_argument("--out", default=None, help="write the JSON here (default: stdout)")
    p.add_argument("--no-rollout", action="store_true", help="skip the recursive rollout (default: run it)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default: 2)")


def run(args: argparse.Namespace) -> int:
    """`ustar-train evaluate`: metrics of a checkpoint on one preset as JSON (to --out or stdout); exit status."""
    from .export import load_checkpoint

    torch.set_num_threads(max(1, args.threads))
    model, card = load_checkpoint(args.model)
    groups = read_dir(args.data)
    eps = groups.get(args.preset)
    if not eps:
        print(f"ustar-train evaluate: {args.data}: no episodes with split {args.preset!r} (found {sorted(groups)})",
              file=sys.stderr)
        return 2
    res = evaluate_episodes(model, eps, rollout=not args.no_rollout)
    doc = {"checkpoint": card.get("name"), "variant": card.get("variant"), "preset": args.preset,
           "data": str(args.data), "summary": summary(res), **res}
    text = json.dumps(doc, indent=1)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(text + "\n", encoding="utf-8")
        os.replace(tmp, out)
        print(json.dumps(doc["summary"], indent=1))
    else:
        print(text)
    return 0
