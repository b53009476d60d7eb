"""`ustar-train evaluate`: the paper's metrics (Tables 5, 7, 8, 9) for a checkpoint on a preset.

Predictions run in float64 (the F32 weights widened), then docs/metrics.md is applied by
`metrics.py`: one-step RMSE per state and group for the model, Persistence and (with a
physics branch) the physics-only baseline; derivative RMSE; one-step uncertainty (PICP,
MPIW, NLL, calibration); recursive rollout (horizons, whole flight, position, normalised
curve, also for Persistence and the physics-only rollout); and the flight-level paired
comparison with Persistence. Per flight and pooled. The JSON document has the keys of the
Rust `ustar replay` report.json (docs/report-schema.md), so the two need no translation.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import torch

from . import conformal, errors, switch, trajectory
from .episodes import Episode, read_episodes
from .errors import UserError, positive_int
from .export import sha256_file
from .metrics import SSE, Rollout, Uncertainty, paired_comparison, state_error, z_value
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
def rollout_predictions(model: UStarModel, episodes: list[Episode],
                        physics: bool = False) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Recursive rollout of every flight (warm start: first H recorded states), batched by length.

    With `physics` (and a physics branch), also the physics-only rollout from x_{H-1}:
    x_{t+1} = physics_step(x_t, u_t, w_t) (checkpoint-format.md §9), as the Rust replay does.
    """
    H = model.cfg.history
    par = next(model.parameters())  # the tensors follow the model's dtype and device
    res: list[tuple[np.ndarray, np.ndarray | None] | None] = [None] * len(episodes)
    by_len: dict[int, list[int]] = {}
    for i, ep in enumerate(episodes):
        by_len.setdefault(len(ep), []).append(i)
    for n, idx in by_len.items():
        def t(a: list[np.ndarray]) -> torch.Tensor:
            return torch.as_tensor(np.stack(a), dtype=par.dtype, device=par.device)
        x0 = t([episodes[i].x[:H] for i in idx])
        u = t([episodes[i].u for i in idx])
        w = t([episodes[i].w for i in idx])
        pred, _ = model.rollout(x0, u, w, n - H)
        phys = None
        if physics and model.comp["physics"]:
            xs, steps = x0[:, -1], []
            for t in range(H - 1, n - 1):
                xs = model.physics_step(xs, u[:, t], w[:, t])
                steps.append(xs)
            phys = torch.stack(steps, 1).cpu().numpy()
        pred = pred.cpu()
        for j, i in enumerate(idx):
            res[i] = (pred[j].numpy(), None if phys is None else phys[j])
    return res  # type: ignore[return-value]


def _diff(pers: float | None, model: float | None) -> float | None:
    return None if pers is None or model is None else pers - model


def _uncertainty(uncertainty: Uncertainty | None, cal: conformal.IntervalSums | None,
                 ada: conformal.AdaptiveSums | None) -> dict | None:
    """`uncertainty` of a SUMMARY: the raw intervals (null without a log-variance head) with
    the calibrated and adaptive ones beside."""
    if uncertainty is None and cal is None and ada is None:
        return None
    base = uncertainty.report() if uncertainty is not None else None
    if base is None:
        base = {k: None for k in ("picp90", "picp95", "mpiw90", "mpiw95", "nll", "calibration_error95",
                                  "interval_score95")}
        base.update(calibration_curve=[], groups={})
    base["calibrated"] = cal.report() if cal is not None else None
    base["adaptive"] = ada.report() if ada is not None else None
    return base


def _summary(name: str, samples: int, windows: int, acc: dict, uncertainty: Uncertainty | None,
             roll: dict[str, Rollout | None] | None, cal: conformal.IntervalSums | None = None,
             ada: conformal.AdaptiveSums | None = None,
             mc: trajectory.RolloutUncSums | None = None) -> dict:
    """SUMMARY of docs/report-schema.md from the accumulators of one flight or the pool."""
    ph = acc.get("physics")
    one = {"model": acc["model"].groups(), "persistence": acc["persistence"].groups(),
           "physics": ph.groups() if ph is not None else None}
    out: dict = {
        "name": name, "samples": samples, "windows": windows, "one_step": one,
        "one_step_per_state": {"model": acc["model"].per_state(), "persistence": acc["persistence"].per_state(),
                               "physics": ph.per_state() if ph is not None else None},
        "derivative": {**acc["derivative"].groups(), "per_state": acc["derivative"].per_state()},
        "rollout": None, "uncertainty": _uncertainty(uncertainty, cal, ada),
        "diff_vs_persistence": _diff(one["persistence"]["all"], one["model"]["all"]),
    }
    if roll is not None:
        out["rollout"] = {**roll["model"].report(), "persistence": roll["persistence"].report(),
                          "physics": roll["physics"].report() if roll.get("physics") is not None else None,
                          "uncertainty": mc.report() if mc is not None else None}
    return out


def evaluate_episodes(model: UStarModel, episodes: list[Episode], rollout: bool = True,
                      sources: list[str] | None = None, physics_rollout: bool = True,
                      calibration: dict | None = None, gamma: float | None = None,
                      mc: tuple[int, int] | None = None, route: list[UStarModel] | None = None) -> dict:
    """All metrics of docs/metrics.md for some flights, in the layout of the Rust report.json
    (docs/report-schema.md): {'warnings', 'flights', 'pooled', 'paired'}.

    `sources[i]` is the file episode i was read from (flight name `<file stem>#<episode_id>`,
    as `ustar replay` names it); without it the split label stands in for the stem.
    `physics_rollout=False` leaves out the physics-only rollout (`rollout.physics` null), which
    the training-time card metrics do not use. `calibration` (a file of `ustar calibrate`, see
    `conformal.read_calibration`) adds `uncertainty.calibrated`; `gamma` adds
    `uncertainty.adaptive` (quantile tracking, docs/metrics.md), as `ustar replay` does.
    `mc` = (samples, seed) adds `rollout.uncertainty`: the Monte Carlo rollout of
    `ustar replay --rollout-samples N --seed S` with the same draws, calibrated by the
    calibration's `trajectory` part when it has one (trajectory.py).
    `route[i]`, when given, is the checkpoint that replays episode i (a switch's choice,
    switch.py); `model` then sets H, dt and the rollout's state scale (a switch's nominal
    expert), and `mc` is not allowed.
    """
    if route is not None and mc is not None:
        raise ValueError("evaluate_episodes: a routed evaluation has no Monte Carlo rollout")
    m = copy.deepcopy(model).double().eval().cpu()
    copies = {id(model): m}

    def own(i: int) -> UStarModel:
        r = model if route is None else route[i]
        if id(r) not in copies:
            copies[id(r)] = copy.deepcopy(r).double().eval().cpu()
        return copies[id(r)]

    H, dt = m.cfg.history, m.cfg.dt
    x_scale = m.scaler.x_scale.double().numpy()
    sources = sources if sources is not None else [""] * len(episodes)
    keep = [i for i, ep in enumerate(episodes) if len(ep) >= H + 1]
    warnings = [{"source": sources[i], "episode": int(ep.id),
                 "message": f"episode {ep.id}: {len(ep)} samples, fewer than H + 1 = {H + 1}: skipped"}
                for i, ep in enumerate(episodes) if len(ep) < H + 1]
    usable = [episodes[i] for i in keep]
    has_phys, has_unc = bool(m.comp["physics"]), bool(m.comp["logvar"])

    def accs() -> dict:
        return {"model": SSE(), "persistence": SSE(), "physics": SSE() if has_phys else None, "derivative": SSE()}

    def rolls() -> dict:
        return {"model": Rollout(dt, x_scale), "persistence": Rollout(dt, x_scale),
                "physics": Rollout(dt, x_scale) if has_phys else None}

    pooled, pooled_unc = accs(), (Uncertainty() if has_unc else None)
    qcal = None if calibration is None else np.stack([conformal.factors(calibration, lv)
                                                      for lv in conformal.REPORT_LEVELS])
    pooled_cal = conformal.IntervalSums() if qcal is not None else None
    pooled_ada = conformal.AdaptiveSums(gamma) if gamma is not None else None
    q1 = qcal[1] if qcal is not None else np.full(12, z_value(0.95) if has_unc else 1.0)
    pooled_roll = rolls() if rollout else None
    mc_on = mc is not None and rollout and has_unc
    traj_cal = calibration.get("trajectory") if calibration is not None else None
    pooled_mc = trajectory.RolloutUncSums(*mc) if mc_on else None
    flights = []
    rp_all: list = [None] * len(usable)
    if rollout:
        by_model: dict[int, list[int]] = {}
        for j, i in enumerate(keep):
            by_model.setdefault(id(own(i)), []).append(j)
        for js in by_model.values():
            rps = rollout_predictions(own(keep[js[0]]), [usable[j] for j in js], physics=physics_rollout)
            for j, rp in zip(js, rps, strict=True):
                rp_all[j] = rp
    pers_all, model_all = [], []
    samples = windows = 0
    for i, ep, rp in zip(keep, usable, rp_all, strict=True):
        pr = one_step_predictions(own(i), ep)
        tgt = ep.x[H:]
        cur = ep.x[H - 1:-1]
        e_m = state_error(pr["mean"], tgt)
        acc = accs()
        acc["model"].add(e_m)
        acc["persistence"].add(state_error(cur, tgt))
        acc["derivative"].add(pr["xdot"] - reference_derivative(ep.x, dt)[H - 1:-1])
        if has_phys:
            acc["physics"].add(state_error(pr["physics_mean"], tgt))
        for k, a in acc.items():
            if a is not None:
                pooled[k].merge(a)
        unc = None
        if has_unc:
            unc = Uncertainty().add(e_m, pr["logvar"])
            pooled_unc.merge(unc)
        sigma = np.exp(pr["logvar"] / 2.0) if has_unc else np.ones_like(e_m)
        stem = Path(sources[i]).stem if sources[i] else ep.split
        mcs = None
        if mc_on:
            mcs = trajectory.RolloutUncSums(*mc)
            for t in trajectory.trajectories(m, f"{stem}#{ep.id}", ep.x, ep.u, ep.w, mc[0], mc[1],
                                             traj_cal, e_m, sigma):
                mcs.add_trajectory(ep.x, dt, t, traj_cal)
            pooled_mc.merge(mcs)
        if calibration is not None:
            # A local-scale calibration: both calibrated and adaptive intervals use it.
            sigma = conformal.local_sigma(e_m, sigma, calibration.get("local_scale"))
        cal = ada = None
        if qcal is not None:
            cal = conformal.IntervalSums().add(e_m, sigma, qcal)
            pooled_cal.merge(cal)
        if gamma is not None:
            ada = conformal.AdaptiveSums(gamma).add_flight(e_m, sigma, q1, dt)
            pooled_ada.merge(ada)
        roll = None
        if rp is not None:
            roll = rolls()
            roll["model"].add(state_error(rp[0], tgt))
            roll["persistence"].add(state_error(np.repeat(ep.x[H - 1:H], len(tgt), 0), tgt))
            if rp[1] is None:
                roll["physics"] = None
            else:
                roll["physics"].add(state_error(rp[1], tgt))
            for k, r in roll.items():
                if r is not None:
                    pooled_roll[k].merge(r)
                elif k == "physics":
                    pooled_roll[k] = None
        rec = _summary(f"{stem}#{ep.id}", len(ep), len(tgt), acc, unc, roll, cal, ada, mcs)
        d = rec["diff_vs_persistence"]
        rec.update({"source": sources[i], "split": ep.split, "episode_id": int(ep.id),
                    "t_start": float(ep.t[0]), "t_end": float(ep.t[-1]),
                    "gate_mean": [float(v) for v in pr["gate"].mean(0)] if "gate" in pr else None,
                    "beats_persistence": None if d is None else bool(d > 0)})
        flights.append(rec)
        samples += len(ep)
        windows += len(tgt)
        pers_all.append(acc["persistence"].groups()["all"])
        model_all.append(acc["model"].groups()["all"])
    paired = paired_comparison([p for p, q in zip(pers_all, model_all, strict=True) if p is not None and q is not None],
                               [q for p, q in zip(pers_all, model_all, strict=True) if p is not None and q is not None])
    return {"warnings": warnings, "flights": flights,
            "pooled": _summary("pooled", samples, windows, pooled, pooled_unc, pooled_roll, pooled_cal, pooled_ada,
                               pooled_mc),
            "paired": paired}


def summary(result: dict) -> dict:
    """The headline numbers (Tables 5, 8, 9) of an `evaluate_episodes` result (model.json `metrics`)."""
    p = result["pooled"]
    g = p["one_step"]["model"]
    s = {"one_step_rmse_all": g["all"], "body_velocity": g["body_velocity"], "angular_rate": g["angular_rate"],
         "attitude": g["attitude"], "position": g["position"],
         "persistence_rmse_all": p["one_step"]["persistence"]["all"]}
    if p["rollout"] is not None:
        r = p["rollout"]
        s["rollout_position_rmse"] = r["position_rmse"]
        s["rollout_rmse_20s"] = r["horizons"].get("20")
    if p["uncertainty"] is not None:
        u = p["uncertainty"]
        s.update(picp95=u["picp95"], picp90=u["picp90"], nll=u["nll"], mpiw95=u["mpiw95"],
                 calibration_error95=u["calibration_error95"])
    return s


def read_by_split(data: Path) -> dict[str, tuple[list[Episode], list[str]]]:
    """{split: (episodes, their source files)} from every *.csv of `data`, each file read
    once (sorted names, as `ustar replay` reads a folder)."""
    by_split: dict[str, tuple[list[Episode], list[str]]] = {}
    for f in sorted(Path(data).glob("*.csv")):
        for ep in read_episodes(f):
            e, s = by_split.setdefault(ep.split, ([], []))
            e.append(ep)
            s.append(str(f))
    return by_split


def read_flights(data: Path, preset: str) -> tuple[list[Episode], list[str], list[str]]:
    """Episodes of split `preset` from every *.csv of `data`, their source files, and every
    split label found."""
    by_split = read_by_split(data)
    eps, srcs = by_split.get(preset, ([], []))
    return eps, srcs, sorted(by_split)


def model_info(model: UStarModel, card: dict, model_dir: Path) -> dict:
    """The `model` block of report.json."""
    arch = card.get("architecture", {})
    return {"name": card.get("name"), "variant": card.get("variant"),
            "card_sha256": sha256_file(Path(model_dir) / "model.json"), "dir": str(model_dir),
            "history": model.cfg.history, "dt": model.cfg.dt, "integrator": str(arch.get("integrator")).lower(),
            "has_physics": bool(model.comp["physics"]), "has_logvar": bool(model.comp["logvar"]),
            "tau": card.get("tau"), "training_profile": (card.get("training") or {}).get("profile")}


def print_table(doc: dict, file=sys.stdout) -> None:
    """A few human-readable lines of an evaluate document."""
    p, pa = doc["pooled"], doc["paired"]
    print(f"{doc['model']['name']} ({doc['model']['variant']}) on {doc['preset']}: {len(doc['flights'])} flights, "
          f"{p['windows']} windows", file=file)
    for k in ("model", "persistence", "physics"):
        g = p["one_step"][k]
        if g is not None:
            print(f"  one-step {k:<12}" + " ".join(f"{n} {_fmt(g[n])}" for n in g), file=file)
    if p["rollout"] is not None:
        r = p["rollout"]
        print("  rollout horizons     " + " ".join(f"{h}s {_fmt(v)}" for h, v in r["horizons"].items())
              + f"  position {_fmt(r['position_rmse'])} m", file=file)
    if p["uncertainty"] is not None:
        u = p["uncertainty"]
        print("  uncertainty          " + " ".join(f"{k} {_fmt(u[k])}" for k in
                                                   ("picp90", "picp95", "mpiw95", "nll", "calibration_error95")),
              file=file)
        for k in ("calibrated", "adaptive"):
            c = u.get(k)
            if c is not None:
                print(f"  {k:<21}" + " ".join(f"{n} {_fmt(c.get(n))}" for n in
                                              ("picp90", "picp95", "worst_window_picp95", "mpiw95",
                                               "interval_score95") if n in c), file=file)
    print(f"  vs Persistence       mean_diff {_fmt(pa['mean_diff'])} 95% [{_fmt(pa['ci95_low'])}, "
          f"{_fmt(pa['ci95_high'])}], model wins {pa['model_wins']}/{pa['n']}", file=file)
    for w in doc["warnings"]:
        print(f"  warning: {w['source']}: {w['message']}", file=file)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


EXAMPLES = [
    "ustar-train evaluate --model models/e5-default --data data/ --preset id_test",
    "ustar-train evaluate --model models/e5-default --data data/ --preset ood_wind --out ood_wind.json",
    "ustar-train evaluate --model models/e2-gru --data data/ --preset id_test --no-rollout --json | jq .pooled",
    "ustar-train evaluate --model models/e5-default --data graded-data/ --preset graded --out severity.json",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train evaluate`."""
    p.add_argument("--model", required=True, help="checkpoint folder (model.json + model.safetensors)")
    p.add_argument("--data", required=True, help="episode folder (all *.csv; episodes selected by split label)")
    p.add_argument("--preset", required=True,
                   help="split label to evaluate, e.g. id_test, ood_wind; `graded`: every severity ladder level "
                        "found (and id_test as level 0) as metric-versus-severity tables")
    p.add_argument("--out", default=None,
                   help="also write the JSON document (the keys of `ustar replay`'s report.json) to this file")
    p.add_argument("--json", action="store_true",
                   help="print the JSON document on stdout instead of the summary lines")
    p.add_argument("--no-rollout", action="store_true", help="skip the recursive rollout (default: run it)")
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads (default: 2)")
    p.add_argument("--calibration", default=None,
                   help="calibration file of `ustar calibrate` for this checkpoint: adds uncertainty.calibrated "
                        "(default: none)")
    p.add_argument("--adaptive", action="store_true",
                   help="adds uncertainty.adaptive: quantile tracking per state on each flight (default: off)")
    p.add_argument("--gamma", type=float, default=None,
                   help=f"learning rate of --adaptive on the log score (default: {conformal.DEFAULT_GAMMA})")
    p.add_argument("--rollout-samples", type=int, default=None, metavar="N",
                   help="Monte Carlo rollout with N sampled trajectories (needs a log-variance head): "
                        "rollout.uncertainty, horizon-wise intervals as `ustar replay --rollout-samples N`, "
                        "calibrated with --calibration's trajectory part (default: off)")
    p.add_argument("--rollout-seed", type=int, default=None, metavar="S",
                   help="seed of the Monte Carlo draws, as `ustar replay --seed S` (default: 0)")


def run(args: argparse.Namespace) -> int:
    """`ustar-train evaluate`: metrics of a checkpoint on one preset (summary or --json on stdout, --out FILE)."""
    from . import __version__
    from .export import load_checkpoint

    mdir = errors.model_dir(args.model)
    data = errors.data_dir(args.data)
    out = errors.out_file(args.out) if args.out is not None else None
    torch.set_num_threads(args.threads)
    sw = None
    if switch.is_switch(mdir):
        sw = switch.load_switch(mdir)
        model, card = sw[1]["nominal"]
        if args.calibration is not None or args.adaptive or getattr(args, "rollout_samples", None) is not None:
            raise UserError(f"--model {mdir}: a switch does not combine with --calibration, --adaptive or "
                            "--rollout-samples in this version")
    else:
        model, card = load_checkpoint(mdir)
    if args.preset == "graded":
        return _run_graded(args, model, card, data, out, sw)
    eps, sources, found = read_flights(data, args.preset)
    if not eps:
        raise UserError(f"{data}: --preset: no episodes with split {args.preset!r} (found {found})")
    cal = (conformal.read_calibration(args.calibration, sha256_file(Path(mdir) / "model.json"))
           if args.calibration is not None else None)
    if args.gamma is not None and not args.adaptive:
        raise UserError("--gamma needs --adaptive")
    gamma = (args.gamma if args.gamma is not None else conformal.DEFAULT_GAMMA) if args.adaptive else None
    if gamma is not None and not (math.isfinite(gamma) and gamma > 0):
        raise UserError(f"--gamma must be a positive number, got {gamma}")
    mc = _mc_settings(args, model)
    res = _evaluate(model, eps, sources, not args.no_rollout, sw, calibration=cal, gamma=gamma, mc=mc)
    info = _info(model, card, mdir, sw)
    info["calibration_sha256"] = sha256_file(Path(args.calibration)) if cal is not None else None
    doc = {"schema": "ustar-evaluate-report", "schema_version": 3, "tool_version": __version__,
           "model": info, "inputs": [str(args.data)], "preset": args.preset,
           "rollout": not args.no_rollout, **res}
    text = json.dumps(doc, indent=1, allow_nan=False)
    _write(out, text)
    if args.json:
        print(text)
    else:
        print_table(doc)
        if out is not None:
            print(f"wrote {out}")
    return 0


def _mc_settings(args: argparse.Namespace, model: UStarModel) -> tuple[int, int] | None:
    """(samples, seed) of --rollout-samples/--rollout-seed, checked as `ustar replay` does."""
    n, seed = getattr(args, "rollout_samples", None), getattr(args, "rollout_seed", None)
    if n is None:
        if seed is not None:
            raise UserError("--rollout-seed needs --rollout-samples")
        return None
    if n < 2:
        raise UserError("--rollout-samples must be at least 2")
    if not model.comp["logvar"]:
        raise UserError("--rollout-samples: the checkpoint has no log-variance head, so there is nothing to sample")
    if args.no_rollout:
        raise UserError("--rollout-samples needs the rollout: drop --no-rollout")
    seed = 0 if seed is None else seed
    if not 0 <= seed < 2**64:
        raise UserError(f"--rollout-seed must be in 0 ..= 2^64 - 1, got {seed}")
    return n, seed


def _write(out: Path | None, text: str) -> None:
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(text + "\n", encoding="utf-8")
        os.replace(tmp, out)


def _info(model: UStarModel, card: dict, mdir: Path, sw: tuple | None) -> dict:
    """The report's model block; for a switch the nominal expert's, named after the switch,
    with `switch` (switch.report_info) added, as `ustar replay` writes it."""
    if sw is None:
        return model_info(model, card, mdir)
    info = model_info(model, card, Path(mdir) / sw[0]["experts"]["nominal"])
    info["name"] = sw[0].get("name") or info["name"]
    info["switch"] = switch.report_info(sw, mdir)
    return info


def _evaluate(model: UStarModel, eps: list[Episode], sources: list[str], rollout: bool, sw: tuple | None,
              **kw) -> dict:
    """evaluate_episodes of a checkpoint, or of a switch `sw` (switch.load_switch): each flight
    by the expert the rule picks, its record then naming the expert and the score."""
    if sw is None:
        return evaluate_episodes(model, eps, rollout=rollout, sources=sources, **kw)
    route, names, scores = switch.route(sw[0], sw[1], eps)
    res = evaluate_episodes(model, eps, rollout=rollout, sources=sources, route=route, **kw)
    kept = [i for i, ep in enumerate(eps) if len(ep) >= model.cfg.history + 1]
    for rec, i in zip(res["flights"], kept, strict=True):
        rec["expert"], rec["switch_score"] = names[i], scores[i]
    return res


def _run_graded(args: argparse.Namespace, model: UStarModel, card: dict, data: Path, out: Path | None,
                sw: tuple | None = None) -> int:
    """`--preset graded`: every ladder level present in `data` (and id_test as level 0), one
    summary each, as metric-versus-severity tables (severity.py)."""
    from . import __version__, severity

    by_split = read_by_split(data)
    results, found = {}, sorted(by_split)
    for split in severity.presets_needed():
        eps, sources = by_split.get(split, ([], []))
        if eps:
            print(f"evaluating {split} ({len(eps)} flights) ...", file=sys.stderr, flush=True)
            results[split] = summary(_evaluate(model, eps, sources, not args.no_rollout, sw))
    if not any(severity.ladder_position(s) not in (None, ("*", 0)) or s.startswith("combo_") for s in results):
        raise UserError(f"{data}: --preset graded: no graded episodes (found {found}); "
                        f"make them with `ustar-train datagen --preset graded --out {data}`")
    doc = {"schema": "ustar-severity-report", "schema_version": 1, "tool_version": __version__,
           "model": _info(model, card, Path(args.model), sw),
           "inputs": [str(args.data)],
           "rollout": not args.no_rollout, **severity.table(results)}
    text = json.dumps(doc, indent=1, allow_nan=False)
    _write(out, text)
    if args.json:
        print(text)
    else:
        print(severity.markdown(doc, f"{doc['model']['name']}: metric versus severity"))
        if out is not None:
            print(f"wrote {out}")
    return 0
