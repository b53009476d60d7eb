"""The training envelope of a checkpoint (docs/metrics.md "Training envelope"): for every
model input and a few derived quantities (airspeed, angle of attack, sideslip, wind
speed), the 0.5 / 50 / 99.5 % quantiles and the min/max over the current samples of the
training windows. `ustar-train export` and `ustar-train train` write it into model.json
(`envelope`); `ustar-train envelope --model DIR --data DIR` (envelope_cmd.py) adds it to an
existing card (model.json is the only file rewritten). `ustar replay` reads it and reports how far a
flight lies outside (src/diagnose/envelope.rs computes the same quantities).
"""

from __future__ import annotations

import numpy as np

from .episodes import Episode
from .errors import UserError

#: Quantiles stored for every quantity (fractions).
QUANTILES = (0.005, 0.5, 0.995)
#: Version of the `envelope` block.
ENVELOPE_VERSION = 1

#: (name, unit) of every quantity, in card order. States 0-8, controls, NED wind, derived.
#: Positions are left out: the model sees them relative to the current position only.
QUANTITIES = [
    ("u", "m/s"), ("v", "m/s"), ("w", "m/s"), ("p", "rad/s"), ("q", "rad/s"), ("r", "rad/s"),
    ("phi", "rad"), ("theta", "rad"), ("psi", "rad"),
    ("elevator", "1"), ("aileron", "1"), ("rudder", "1"), ("throttle", "1"),
    ("wind_n", "m/s"), ("wind_e", "m/s"), ("wind_d", "m/s"),
    ("airspeed", "m/s"), ("alpha", "rad"), ("beta", "rad"), ("wind_speed", "m/s"),
]


def derived(x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """[N, len(QUANTITIES)] values for states x [N, 12], controls u [N, 4], NED wind w [N, 3].

    Air-relative body velocity `v_r = [u, v, w] - R^T w_ned` with `R = Rz(psi) Ry(theta)
    Rx(phi)` (body FRD to NED); airspeed `|v_r|`, `alpha = atan2(w_r, u_r)`, `beta =
    asin(clamp(v_r / |v_r|, -1, 1))` (0 where |v_r| = 0), wind speed `|w_ned|`.
    """
    phi, th, psi = x[:, 6], x[:, 7], x[:, 8]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    # Rows of R^T (NED -> body): R^T = Rx^T Ry^T Rz^T.
    wn, we, wd = w[:, 0], w[:, 1], w[:, 2]
    wb0 = ct * cp * wn + ct * sp * we - st * wd
    wb1 = (sf * st * cp - cf * sp) * wn + (sf * st * sp + cf * cp) * we + sf * ct * wd
    wb2 = (cf * st * cp + sf * sp) * wn + (cf * st * sp - sf * cp) * we + cf * ct * wd
    ur, vr, wr = x[:, 0] - wb0, x[:, 1] - wb1, x[:, 2] - wb2
    va = np.sqrt(ur * ur + vr * vr + wr * wr)
    alpha = np.arctan2(wr, ur)
    with np.errstate(invalid="ignore", divide="ignore"):
        beta = np.where(va > 0, np.arcsin(np.clip(vr / np.where(va > 0, va, 1.0), -1.0, 1.0)), 0.0)
    ws = np.sqrt(wn * wn + we * we + wd * wd)
    return np.column_stack([x[:, :9], u, w, va, alpha, beta, ws])


def window_samples(episodes: list[Episode], history: int) -> np.ndarray:
    """The quantities at the current sample of every one-step window (t = H-1 .. N-2)."""
    parts = [derived(ep.x[history - 1:len(ep) - 1], ep.u[history - 1:len(ep) - 1], ep.w[history - 1:len(ep) - 1])
             for ep in episodes if len(ep) > history]
    if not parts:
        raise UserError(f"envelope: no episode longer than the history ({history} samples)")
    return np.concatenate(parts)


def compute(episodes: list[Episode], history: int, split: str = "id_train", manifest: dict | None = None) -> dict:
    """The `envelope` block of model.json for the training episodes."""
    v = window_samples(episodes, history)
    qs = {}
    for k, (name, unit) in enumerate(QUANTITIES):
        col = v[:, k]
        q = np.quantile(col, QUANTILES, method="linear")
        qs[name] = {"unit": unit, "q005": float(q[0]), "q50": float(q[1]), "q995": float(q[2]),
                    "min": float(col.min()), "max": float(col.max())}
    out = {"version": ENVELOPE_VERSION, "split": split, "samples": int(v.shape[0]),
           "quantiles": list(QUANTILES), "quantities": qs}
    if manifest:
        out["data_manifest_sha256"] = manifest.get("data_manifest_sha256")
    return out
