"""Conformal intervals as `ustar replay --calibration FILE --adaptive` computes them
(docs/metrics.md "Conformal intervals"; the Rust side is src/conformal/).

- `split_quantile`: the finite-sample corrected split-conformal quantile.
- `read_calibration`: a calibration file of `ustar calibrate`, checked against a card hash.
- `local_sigma`: sigma times the flight's running residual scale (the calibration's
  `local_scale`, src/conformal/local.rs).
- `IntervalSums`: PICP90/95, MPIW90/95 and the 95 % interval score of mu +- q sigma.
- `AdaptiveSums`: quantile tracking on the log score, per state, on one flight's
  time-ordered windows (long-run coverage, worst 10 s window, MPIW, interval score).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .episodes import GROUPS, STATE_NAMES
from .errors import UserError
from .metrics import GROUP_ORDER, interval_score

REPORT_LEVELS = (0.9, 0.95)
ALPHA = 0.05
WINDOW_S = 10.0
DEFAULT_GAMMA = 0.1


def split_quantile(scores: np.ndarray, level: float) -> float | None:
    """The ceil((n + 1) level)-th smallest score; None when that rank exceeds n."""
    s = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    n = len(s)
    if n == 0 or not np.all(np.isfinite(s)):
        return None
    r = (n + 1) * level
    k = max(1, math.ceil(r - 1e-9 * max(r, 1.0)))
    return None if k > n else float(s[k - 1])


def read_calibration(path: str | Path, card_sha256: str) -> dict:
    """A calibration file (format ustar-calibration, version 1 or 2) for the card `card_sha256`."""
    p = Path(path)
    try:
        c = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise UserError(f"--calibration {p}: not a ustar calibration file: {e}") from None
    if not isinstance(c, dict) or c.get("format") != "ustar-calibration":
        raise UserError(f"--calibration {p}: format is not 'ustar-calibration'")
    if c.get("version") not in (1, 2):
        raise UserError(f"--calibration {p}: version {c.get('version')!r} is not supported (expected 1 or 2)")
    ls = c.get("local_scale")
    if ls is not None:
        ok = isinstance(ls, dict) and c.get("version") == 2 and all(
            isinstance(ls.get(k), (int, float)) and math.isfinite(ls[k]) and ls[k] > 0
            for k in ("half_life_windows", "prior_windows"))
        if not ok:
            raise UserError(f"--calibration {p}: local_scale {ls!r} is not two positive numbers "
                            "half_life_windows, prior_windows (version 2)")
    if c.get("card_sha256") != card_sha256:
        raise UserError(f"--calibration {p}: made for model.json sha256 {c.get('card_sha256')} "
                        f"({c.get('model_name')}), but the checkpoint's model.json has sha256 {card_sha256}")
    if c.get("states") != list(STATE_NAMES):
        raise UserError(f"--calibration {p}: states are not the 12 states in order")
    for lv in REPORT_LEVELS:
        f = factors(c, lv)
        if f is None or f.shape != (12,) or not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise UserError(f"--calibration {p}: level {lv} missing or its factors are not 12 positive numbers")
    return c


def local_sigma(err: np.ndarray, sigma: np.ndarray, params: dict | None) -> np.ndarray:
    """sigma of one flight's time-ordered windows times its local scale: with z = |e| / sigma,
    s_t^2 = (k + sum_{i<t} a^(t-1-i) z_i^2) / (k + sum_{i<t} a^(t-1-i)), a = 0.5^(1 / half-life);
    sigma unchanged when `params` is None."""
    s = np.asarray(sigma, dtype=np.float64).reshape(-1, 12)
    if params is None:
        return s
    z = np.asarray(err, dtype=np.float64).reshape(-1, 12) / s
    z2 = np.where(np.isfinite(z), z * z, 1.0)
    a = 0.5 ** (1.0 / float(params["half_life_windows"]))
    k = float(params["prior_windows"])
    out = np.empty_like(s)
    acc, w = np.zeros(12), 0.0
    for t in range(s.shape[0]):
        out[t] = s[t] * np.sqrt((k + acc) / (k + w))
        w = a * w + 1.0
        acc = a * acc + z2[t]
    return out


def factors(cal: dict, level: float) -> np.ndarray | None:
    """The per-state factors of `level` in a calibration, or None."""
    for lv in cal.get("levels", []):
        if abs(float(lv.get("level", -1)) - level) < 1e-12:
            return np.asarray(lv.get("factors"), dtype=np.float64)
    return None


def _group_map(fn) -> dict:
    return {g: fn(GROUPS[g]) for g in GROUP_ORDER if g != "all"}


class IntervalSums:
    """Sums of the calibrated intervals mu_j +- q_{l,j} sigma_j at REPORT_LEVELS."""

    def __init__(self) -> None:
        self.inside = np.zeros((2, 12))
        self.width = np.zeros((2, 12))
        self.score = np.zeros(12)
        self.n = 0

    def add(self, err: np.ndarray, sigma: np.ndarray, q: np.ndarray) -> "IntervalSums":
        a = np.abs(np.asarray(err, dtype=np.float64).reshape(-1, 12))
        s = np.asarray(sigma, dtype=np.float64).reshape(-1, 12)
        for li in range(2):
            w = q[li] * s
            self.inside[li] += (a <= w).sum(0)
            self.width[li] += (2.0 * w).sum(0)
        self.score += interval_score(a, q[1] * s, ALPHA).sum(0)
        self.n += a.shape[0]
        return self

    def merge(self, o: "IntervalSums") -> "IntervalSums":
        self.inside += o.inside
        self.width += o.width
        self.score += o.score
        self.n += o.n
        return self

    def report(self) -> dict | None:
        if self.n == 0:
            return None
        n = self.n

        def frac(li, idx):
            return float(self.inside[li][idx].sum() / (n * len(idx)))

        def mean(v, idx):
            return float(v[idx].sum() / (n * len(idx)))

        al = list(range(12))
        return {"picp90": frac(0, al), "picp95": frac(1, al), "mpiw90": mean(self.width[0], al),
                "mpiw95": mean(self.width[1], al), "interval_score95": mean(self.score, al),
                "groups": _group_map(lambda idx: {"picp90": frac(0, idx), "picp95": frac(1, idx),
                                                  "mpiw95": mean(self.width[1], idx),
                                                  "interval_score95": mean(self.score, idx)})}


def track(err: np.ndarray, sigma: np.ndarray, q1: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Quantile tracking per state on the log score: the interval at step t is |e| <= q_t sigma,
    then ln q_{t+1} = ln q_t + gamma (miss_t - alpha). Returns (inside [T, 12] bool, half-width [T, 12])."""
    a = np.abs(np.asarray(err, dtype=np.float64).reshape(-1, 12))
    s = np.asarray(sigma, dtype=np.float64).reshape(-1, 12)
    logq = np.log(np.asarray(q1, dtype=np.float64))
    inside = np.zeros(a.shape, dtype=bool)
    half = np.zeros(a.shape)
    for t in range(a.shape[0]):
        w = np.exp(logq) * s[t]
        ok = a[t] <= w
        inside[t], half[t] = ok, w
        logq = logq + gamma * (np.where(ok, 0.0, 1.0) - ALPHA)
    return inside, half


class AdaptiveSums:
    """Adaptive intervals of one flight or a pool (worst window: the worst flight's)."""

    def __init__(self, gamma: float) -> None:
        self.gamma = gamma
        self.inside = 0
        self.width = 0.0
        self.score = 0.0
        self.n = 0
        self.worst: float | None = None

    def add_flight(self, err: np.ndarray, sigma: np.ndarray, q1: np.ndarray, dt: float) -> "AdaptiveSums":
        ins, half = track(err, sigma, q1, self.gamma)
        a = np.abs(np.asarray(err, dtype=np.float64).reshape(-1, 12))
        self.inside += int(ins.sum())
        self.width += float((2.0 * half).sum())
        self.score += float(interval_score(a, half, ALPHA).sum())
        self.n += a.shape[0]
        L = round(WINDOW_S / dt)
        per = ins.sum(1)
        if L > 0 and len(per) >= L:
            c = np.concatenate([[0], np.cumsum(per)])
            w = float((c[L:] - c[:-L]).min() / (L * 12))
            self.worst = w if self.worst is None else min(self.worst, w)
        return self

    def merge(self, o: "AdaptiveSums") -> "AdaptiveSums":
        self.inside += o.inside
        self.width += o.width
        self.score += o.score
        self.n += o.n
        if o.worst is not None:
            self.worst = o.worst if self.worst is None else min(self.worst, o.worst)
        return self

    def report(self) -> dict:
        pairs = self.n * 12
        ok = self.n > 0
        return {"picp95": self.inside / pairs if ok else None, "worst_window_picp95": self.worst,
                "window_s": WINDOW_S, "mpiw95": self.width / pairs if ok else None,
                "interval_score95": self.score / pairs if ok else None, "gamma": self.gamma, "windows": self.n}
