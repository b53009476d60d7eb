"""The 13 loss terms of the paper's Table 2 (definitions: §3.3, Eqs. 15, 17, 18, Appendix A.2).

All terms act on a training batch prepared by `train.py` (positions re-centred on the
current position, float32, reference quantities precomputed in float64). Norms are means
over the listed state components (not sums), so terms of different dimension stay on one
scale; PROTOCOL.md lists this and the other choices the paper leaves open (the maneuver
score of L_pos, the band windows on a K = 8 rollout, gamma).

Term names: state, der, fast, slope, res, kin, roll, freq, nav, pos, gate, nll, reg.
"""

from __future__ import annotations

import math

import torch

from .angles import wrap
from .model import UStarModel
from .physics import h_kin

FAST = [1, 2, 3, 4, 5]  # F = {v, w, p, q, r}
SLOPE = [1, 3, 4, 5]  # H = {v, p, q, r}
HORIZ = [9, 10]  # horizontal position pn, pe
TERMS = ("state", "der", "fast", "slope", "res", "kin", "roll", "freq", "nav", "pos", "gate", "nll", "reg")
BETA_S = 2.5  # maneuver weight of the position-slope term (Appendix A.2)
BETA_T = 4.0  # turning-point weight (Appendix A.2)
BAND_WINDOWS = ((41, 1.0), (11, 1.5), (1, 0.8))  # (steps, relative weight), Appendix A.2


def state_diff(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a - b with phi, theta, psi wrapped."""
    d = a - b
    return torch.cat([d[..., :6], wrap(d[..., 6:9]), d[..., 9:]], -1)


def gaussian_nll(err: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Paper Eq. 18: mean over states and samples of 1/2 (e^2 / exp(s) + s)."""
    return (0.5 * (err * err * torch.exp(-logvar) + logvar)).mean()


def one_step_terms(model: UStarModel, out: dict, batch: dict, consts: dict) -> dict[str, torch.Tensor]:
    """state, der, fast, slope, res, kin, freq, nav, nll, reg from one forward pass."""
    s = model.scaler
    dt = model.cfg.dt
    xt = batch["xw"][:, -1]
    d_pred = state_diff(out["mean"], xt)  # mu - x_t (wrapped)
    d_ref = batch["dx"]  # x_{t+1} - x_t (wrapped, float64-exact)
    xdot_ref = batch["xdot_ref"]
    xs, xds = s.x_scale, s.xdot_scale
    t: dict[str, torch.Tensor] = {}
    t["state"] = (((d_pred - d_ref) / xs) ** 2).mean()
    der = ((out["xdot"] - xdot_ref) / xds) ** 2
    t["der"] = der.mean()
    t["fast"] = der[:, FAST].mean()
    slope = (((d_pred - d_ref) / dt) / xds) ** 2
    t["slope"] = slope[:, SLOPE].mean()
    if "res" in out and "phys" in out:
        # E3 (no gate) fuses tau*phys + res: its residual targets what that prior leaves
        # (PROTOCOL.md "L_res of E3"); the gated variants keep the paper's x_dot - x_dot_phys,
        # less the held innovation where there is one (it takes that share of the residual).
        phys = out["phys"].detach()
        if model.cfg.variant == "e3":
            phys = out["tau"].detach() * phys
        target = xdot_ref[:, :6] - phys
        if "hold" in out:
            target = target - out["hold"].detach()
        t["res"] = (((out["res"] - target) / xds[:6]) ** 2).mean()
    t["kin"] = (((out["xdot"][:, 6:] - h_kin(xt)) / xds[6:]) ** 2).mean()
    t["freq"] = (((d_pred[:, SLOPE] - d_ref[:, SLOPE]) / consts["s_delta_H"]) ** 2).mean()
    t["nav"] = ((((d_pred[:, 9:] / dt) - xdot_ref[:, 9:]) / xds[9:]) ** 2).mean()
    if "logvar" in out:
        err = (d_ref - d_pred).detach()
        t["nll"] = gaussian_nll(err, out["logvar"])
    if "gate_raw" in out:
        a = out["gate_raw"].clamp(1e-6, 1 - 1e-6)
        ent = -(a * torch.log(a) + (1 - a) * torch.log(1 - a))
        t["reg"] = (math.log(2.0) - ent).mean()
    return t


def rollout_terms(model: UStarModel, batch: dict, K: int, gamma: float, pos_turn: float,
                  pos_band: float, one_step: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """roll (Eq. 17), pos (A.2: slope, turning point, band) and gate smoothness on a K-step rollout.

    `one_step`, when given, is the model's output on the batch's windows `xw`, whose first
    rows are the rollout's start windows `rx0` (train.py's batches): the rollout's first step
    reuses those rows.
    """
    s = model.scaler
    dt = model.cfg.dt
    keep = ("gate",) if model.comp["gate"] else ()
    first = None
    if one_step is not None:
        n = len(batch["rx0"])
        first = {k: one_step[k][:n] for k in ("mean", *keep)}
    pred, kept = model.rollout(batch["rx0"], batch["ru"], batch["rw"], K, keep=keep, first=first)
    tgt = batch["rtgt"]  # [B, K, 12] x_{t+1..t+K}
    err = state_diff(pred, tgt) / s.x_scale
    w = torch.tensor([gamma ** (k + 1) for k in range(K)], dtype=pred.dtype, device=pred.device)
    t: dict[str, torch.Tensor] = {"roll": ((err ** 2).mean(-1) * w).mean(-1).mean()}
    # horizontal position slope along the rollout
    x0 = batch["rx0"][:, -1:, :]
    pp = torch.cat([x0[..., HORIZ], pred[..., HORIZ]], 1)
    pr = torch.cat([x0[..., HORIZ], tgt[..., HORIZ]], 1)
    sp = s.xdot_scale[HORIZ]
    vp = (pp[:, 1:] - pp[:, :-1]) / dt
    vr = (pr[:, 1:] - pr[:, :-1]) / dt
    e_slope = (((vp - vr) / sp) ** 2).mean(-1)  # [B, K]
    om = tgt[..., 3:6] / s.x_scale[3:6]
    man = (om.norm(dim=-1) / math.sqrt(3.0)).clamp(0.0, 1.0)
    pos = ((1.0 + BETA_S * man) * e_slope).mean()
    if pos_turn > 0:
        vr_prev = torch.cat([vr[:, :1], vr[:, :-1]], 1)
        c = (0.5 * torch.sigmoid((((vr_prev - vr) / sp) ** 2).sum(-1))
             + 0.5 * torch.exp(-((vr / sp) ** 2).sum(-1))).clamp(0, 1)
        pos = pos + pos_turn * ((1.0 + BETA_T * c) * e_slope).mean()
    if pos_band > 0:
        ep = (pred[..., HORIZ] - tgt[..., HORIZ]) / s.x_scale[HORIZ]
        band = 0.0
        tot = 0.0
        for width, wt in BAND_WINDOWS:
            wd = min(width, K)
            m = ep.unfold(1, wd, 1).mean(-1)  # trailing means [B, K-wd+1, 2]
            band = band + wt * (m ** 2).mean()
            tot += wt
        pos = pos + pos_band * band / tot
    t["pos"] = pos
    if "gate" in kept and len(kept["gate"]) > 1:
        g = torch.stack(kept["gate"], 1)
        t["gate"] = ((g[:, 1:] - g[:, :-1]) ** 2).mean()
    return t


def weighted_total(terms: dict[str, torch.Tensor], weights: dict[str, float]) -> torch.Tensor:
    """Sum of weight x term over the terms present with a non-zero weight."""
    total = None
    for k, w in weights.items():
        if k in TERMS and w and k in terms:
            v = w * terms[k]
            total = v if total is None else total + v
    if total is None:
        raise ValueError(f"no loss term with a non-zero weight among {sorted(terms)}")
    return total
