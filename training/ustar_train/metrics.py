"""The paper's metrics (§4, Tables 5, 7, 8, 9), exactly as written in docs/metrics.md.

Everything here is float64 NumPy on predictions already computed by `evaluate.py`; the Rust
replay implements the same page and must agree to 1e-6 relative. Pooled values are built
from summed squared errors and counts, never from means of per-flight RMSEs. The `report`
dicts have the keys of the Rust report.json (docs/report-schema.md): GROUPS maps, STATES
maps keyed by state name, `[x, y]` pairs for curves, null where a value does not exist.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

from .angles import wrap_np
from .episodes import GROUPS, STATE_NAMES

HORIZONS_S = (0.2, 1.0, 3.0, 5.0, 10.0, 20.0)
CALIBRATION_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)


def z_value(p: float) -> float:
    """z_p = Phi^-1((1 + p) / 2)."""
    return NormalDist().inv_cdf((1.0 + p) / 2.0)


# report.json group order (docs/report-schema.md GROUPS)
GROUP_ORDER = ("all", "body_velocity", "angular_rate", "attitude", "position")


def finite(v: float | None) -> float | None:
    """v, or None when it is missing or not finite (JSON null)."""
    return float(v) if v is not None and math.isfinite(v) else None


def state_error(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """pred - ref with the angle columns 6-8 wrapped (`wrap_np`, atan2(sin, cos))."""
    e = np.asarray(pred, dtype=np.float64) - np.asarray(ref, dtype=np.float64)
    e[..., 6:9] = wrap_np(e[..., 6:9])
    return e


def interval_score(a: np.ndarray, w: np.ndarray, alpha: float) -> np.ndarray:
    """Winkler score of the interval mu +- w at miscoverage alpha for |y - mu| = a:
    2 w + (2 / alpha) max(0, a - w) (docs/metrics.md)."""
    return 2.0 * w + (2.0 / alpha) * np.maximum(a - w, 0.0)


class SSE:
    """Summed squared errors and counts per state, for pooled and grouped RMSE."""

    def __init__(self) -> None:
        self.sse = np.zeros(12)
        self.n = np.zeros(12)

    def add(self, err: np.ndarray) -> "SSE":
        err = np.asarray(err, dtype=np.float64).reshape(-1, 12)
        self.sse += (err * err).sum(0)
        self.n += err.shape[0]
        return self

    def merge(self, other: "SSE") -> "SSE":
        self.sse += other.sse
        self.n += other.n
        return self

    def per_state(self) -> dict[str, float | None]:
        """STATES: RMSE per state, keyed by state name (null: no samples, or not finite)."""
        return {name: finite(math.sqrt(s / n)) if n > 0 else None
                for name, s, n in zip(STATE_NAMES, self.sse, self.n, strict=True)}

    def groups(self) -> dict[str, float | None]:
        """GROUPS: RMSE of all, body_velocity, angular_rate, attitude, position."""
        out = {}
        for g in GROUP_ORDER:
            idx = GROUPS[g]
            n = self.n[idx].sum()
            out[g] = finite(math.sqrt(self.sse[idx].sum() / n)) if n > 0 else None
        return out


class Uncertainty:
    """Accumulates (e, s) pairs for PICP, MPIW, NLL and the calibration curve."""

    def __init__(self) -> None:
        self.levels = sorted(set(CALIBRATION_LEVELS) | {0.9, 0.95})
        self.inside = {p: np.zeros(12) for p in self.levels}
        self.width = {p: np.zeros(12) for p in self.levels}
        self.nll = np.zeros(12)
        self.score95 = np.zeros(12)
        self.n = np.zeros(12)

    def add(self, err: np.ndarray, logvar: np.ndarray) -> "Uncertainty":
        e = np.abs(np.asarray(err, dtype=np.float64).reshape(-1, 12))
        s = np.asarray(logvar, dtype=np.float64).reshape(-1, 12)
        sigma = np.exp(s / 2.0)
        for p in self.levels:
            z = z_value(p)
            self.inside[p] += (e <= z * sigma).sum(0)
            self.width[p] += (2.0 * z * sigma).sum(0)
        self.nll += (0.5 * (e * e / (sigma * sigma) + s)).sum(0)
        self.score95 += interval_score(e, z_value(0.95) * sigma, 0.05).sum(0)
        self.n += e.shape[0]
        return self

    def merge(self, other: "Uncertainty") -> "Uncertainty":
        for p in self.levels:
            self.inside[p] += other.inside[p]
            self.width[p] += other.width[p]
        self.nll += other.nll
        self.score95 += other.score95
        self.n += other.n
        return self

    def _picp(self, p: float, idx) -> float:
        return float(self.inside[p][idx].sum() / self.n[idx].sum())

    def _mpiw(self, p: float, idx) -> float:
        return float(self.width[p][idx].sum() / self.n[idx].sum())

    def report(self) -> dict | None:
        if self.n.sum() == 0:
            return None
        al = list(range(12))
        return {
            "picp90": self._picp(0.9, al), "mpiw90": self._mpiw(0.9, al),
            "picp95": self._picp(0.95, al), "mpiw95": self._mpiw(0.95, al),
            "nll": float(self.nll.sum() / self.n.sum()),
            "calibration_error95": abs(self._picp(0.95, al) - 0.95),
            "interval_score95": self._score(al),
            "calibration_curve": [[p, self._picp(p, al)] for p in CALIBRATION_LEVELS],
            "groups": {g: {"picp90": self._picp(0.9, GROUPS[g]), "picp95": self._picp(0.95, GROUPS[g]),
                           "mpiw95": self._mpiw(0.95, GROUPS[g]), "interval_score95": self._score(GROUPS[g])}
                       for g in GROUP_ORDER if g != "all"},
            "calibrated": None, "adaptive": None,
        }

    def _score(self, idx) -> float:
        return float(self.score95[idx].sum() / self.n[idx].sum())


class Rollout:
    """Recursive-rollout errors of one or more flights: horizons, whole flight, position."""

    def __init__(self, dt: float, x_scale: np.ndarray) -> None:
        self.dt = dt
        self.x_scale = np.asarray(x_scale, dtype=np.float64)
        self.whole = SSE()
        self.h_sse: dict[float, float] = {h: 0.0 for h in HORIZONS_S}
        self.h_n: dict[float, float] = {h: 0.0 for h in HORIZONS_S}
        self.curve_sse: dict[int, float] = {}
        self.curve_n: dict[int, float] = {}
        self.diverged_at: int | None = None

    def add(self, err: np.ndarray) -> "Rollout":
        """err [K, 12] of one flight (rollout steps k = 0..K-1). A non-finite error marks the
        rollout as diverged at its first step; every value it touches reports null."""
        err = np.asarray(err, dtype=np.float64)
        K = err.shape[0]
        bad = ~np.isfinite(err).all(1)
        if self.diverged_at is None and bad.any():
            self.diverged_at = int(np.argmax(bad))
        self.whole.add(err)
        sq = err * err
        cum = np.cumsum(sq.sum(1))
        for h in HORIZONS_S:
            nh = int(round(h / self.dt))
            if K >= nh:
                self.h_sse[h] += cum[nh - 1]
                self.h_n[h] += nh * 12
        en = err / self.x_scale
        cumn = np.cumsum((en * en).sum(1))
        step = int(round(0.2 / self.dt))
        for nh in range(step, K + 1, step):
            self.curve_sse[nh] = self.curve_sse.get(nh, 0.0) + cumn[nh - 1]
            self.curve_n[nh] = self.curve_n.get(nh, 0.0) + nh * 12
        return self

    def merge(self, other: "Rollout") -> "Rollout":
        self.whole.merge(other.whole)
        for h in HORIZONS_S:
            self.h_sse[h] += other.h_sse[h]
            self.h_n[h] += other.h_n[h]
        for k, v in other.curve_sse.items():
            self.curve_sse[k] = self.curve_sse.get(k, 0.0) + v
            self.curve_n[k] = self.curve_n.get(k, 0.0) + other.curve_n[k]
        if self.diverged_at is None:
            self.diverged_at = other.diverged_at
        return self

    def report(self) -> dict:
        """ROLLOUT of docs/report-schema.md: horizons, whole_flight, position_rmse,
        normalised_curve ([[h_s, v], ...]), diverged_at_step."""
        g = self.whole.groups()
        curve = []
        for k in sorted(self.curve_sse):
            v = finite(math.sqrt(self.curve_sse[k] / self.curve_n[k]))
            if v is not None:
                curve.append([math.floor(k * self.dt * 1e9 + 0.5) / 1e9, v])
        return {
            "horizons": {f"{h:g}": (finite(math.sqrt(self.h_sse[h] / self.h_n[h])) if self.h_n[h] > 0 else None)
                         for h in HORIZONS_S},
            "whole_flight": g,
            "position_rmse": g["position"],
            "normalised_curve": curve,
            "diverged_at_step": self.diverged_at,
        }


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the regularised incomplete beta (modified Lentz)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        de = d * c
        h *= de
        if abs(de - 1.0) < 1e-16:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    lbt = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1) / (a + b + 2):
        return math.exp(lbt) * _betacf(a, b, x) / a
    return 1.0 - math.exp(lbt) * _betacf(b, a, 1 - x) / b


def t_cdf(t: float, df: float) -> float:
    """Student t CDF."""
    x = df / (df + t * t)
    tail = 0.5 * _betainc(df / 2.0, 0.5, x)
    return 1.0 - tail if t > 0 else tail


def t_quantile(p: float, df: float) -> float:
    """Student t quantile by bisection on t_cdf (to 1e-13)."""
    lo, hi = -1e3, 1e3
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-13:
            break
    return 0.5 * (lo + hi)


def paired_comparison(persistence_rmse: list[float], model_rmse: list[float]) -> dict:
    """Flight-level d_i = RMSE_all(Persistence) - RMSE_all(model): PAIRED of docs/report-schema.md
    (mean_diff, sd, ci95_low, ci95_high, t_crit, n, model_wins)."""
    d = np.asarray(persistence_rmse, dtype=np.float64) - np.asarray(model_rmse, dtype=np.float64)
    n = len(d)
    out: dict = {"mean_diff": float(d.mean()) if n else None, "sd": None, "ci95_low": None, "ci95_high": None,
                 "t_crit": None, "n": n, "model_wins": int((d > 0).sum())}
    if n >= 2:
        sd = float(d.std(ddof=1))
        t = t_quantile(0.975, n - 1)
        hw = t * sd / math.sqrt(n)
        out.update(sd=sd, t_crit=t, ci95_low=float(d.mean()) - hw, ci95_high=float(d.mean()) + hw)
    return out


# High-manoeuvre segments (docs/metrics.md "Regimes"; src/diagnose/regimes.rs does the same).
MANOEUVRE_QUANTILE = 0.75
MANOEUVRE_MERGE_S = 0.10
MANOEUVRE_MIN_S = 0.20


def manoeuvre_score(x: np.ndarray, x_scale: np.ndarray) -> np.ndarray:
    """m_t = min(1, ||(p, q, r) / S_x[3:6]|| / sqrt 3) per sample of x [N, 12]."""
    return np.minimum(1.0, np.linalg.norm(x[:, 3:6] / x_scale[3:6], axis=1) / math.sqrt(3.0))


def manoeuvre_segments(x: np.ndarray, x_scale: np.ndarray, history: int, dt: float) -> list[tuple[int, int]]:
    """Inclusive sample ranges [start, end] of the high-manoeuvre segments of one flight.

    Post-warm-start samples t >= history with a score at or above the flight's 75th
    percentile (numpy linear) qualify; runs whose gap (next start - previous end) is at most
    0.10 s are merged; merged runs with (end - start) dt >= 0.20 s are kept.
    """
    if len(x) <= history:
        return []
    score = manoeuvre_score(x[history:], np.asarray(x_scale, dtype=np.float64))
    thr = float(np.quantile(score, MANOEUVRE_QUANTILE))
    runs: list[list[int]] = []
    for i in np.flatnonzero(score >= thr):
        t = history + int(i)
        if runs and (t - runs[-1][1]) * dt <= MANOEUVRE_MERGE_S + 1e-9:
            runs[-1][1] = t
        else:
            runs.append([t, t])
    return [(s, e) for s, e in runs if (e - s) * dt >= MANOEUVRE_MIN_S - 1e-9]


def noise_sigma(y: np.ndarray, order: int = 1) -> float:
    """White-noise sigma of a recorded series (docs/metrics.md "Noise floor"): with
    d = diff(y, order), gamma0 = var(d), gamma1 = lag-1 autocovariance,
    sigma = sqrt(max(0, (gamma0 - gamma1) / c)), c = 3 for order 1 and 10 for order 2."""
    d = np.diff(np.asarray(y, dtype=np.float64), n=order)
    g0 = float(np.mean(d * d) - np.mean(d) ** 2)
    a, b = d[:-1], d[1:]
    g1 = float(np.mean(a * b) - np.mean(a) * np.mean(b))
    c = math.comb(2 * order, order) + math.comb(2 * order, order - 1)
    return math.sqrt(max(0.0, (g0 - g1) / c))
