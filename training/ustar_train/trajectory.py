"""Monte Carlo rollout intervals as `ustar replay --rollout-samples N [--calibration FILE]`
computes them (docs/metrics.md "Rollout uncertainty"; the Rust side is
src/conformal/trajectory.rs), with the same draws bit for bit:

- `SplitMix64` streams seeded by `stream_seed(seed, tag, s)` (FNV-1a of the tag), a
  Box-Muller `normal` per state and step, vectorised over the sample paths;
- a trajectory every `start_every_s` of a flight (the calibration's, else 5 s), each at most
  the longest horizon long, its spread scaled by the flight's one-step local scale at its
  start and (with `previous_scale`) by the RMS calibrated score of the trajectory before;
- `HorizonSums`: raw `centre +- z95 sigma_MC` and calibrated `centre +- q_{h,j} sigma_MC s`
  PICP95/MPIW95 at each horizon and the sup-norm band coverage.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .metrics import state_error

HORIZONS = (("0.2", 0.2), ("1", 1.0), ("3", 3.0), ("5", 5.0), ("10", 10.0), ("20", 20.0))
START_EVERY_S = 5.0
Z95 = 1.959963984540054
MIN_SPREAD = 1e-12
_MASK = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15


def horizon_steps(h: float, dt: float) -> int:
    """Steps of horizon `h` seconds at row interval `dt` (round half away from zero, as Rust)."""
    return int(math.floor(h / dt + 0.5))


def stream_seed(seed: int, tag: str, s: int) -> int:
    """The seed of sample path `s` of the trajectory `tag` (FNV-1a of its UTF-8 bytes)."""
    h = 0xCBF29CE484222325
    for b in tag.encode("utf-8"):
        h = ((h ^ b) * 0x100000001B3) & _MASK
    return (seed ^ h ^ ((s * _GOLDEN) & _MASK)) & _MASK


class SplitMix64:
    """SplitMix64 streams, one per entry of `seeds` (uint64 arithmetic wraps as in Rust)."""

    def __init__(self, seeds: list[int]) -> None:
        self.state = np.array(seeds, dtype=np.uint64)

    def next_u64(self) -> np.ndarray:
        self.state = self.state + np.uint64(_GOLDEN)
        z = self.state
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))

    def normal(self) -> np.ndarray:
        """One standard normal draw per stream (Box-Muller, the cosine branch)."""
        d = float(1 << 53)
        u1 = ((self.next_u64() >> np.uint64(11)).astype(np.float64) + 0.5) / d
        u2 = (self.next_u64() >> np.uint64(11)).astype(np.float64) / d
        return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * math.pi * u2)


@torch.no_grad()
def mc_rollouts(model, slices: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
                samples: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Monte Carlo rollouts of some slices (tag, `x`, `u`, `w` of length N > H; `model` in
    float64), batched: warm start from the first H recorded states, K = N - H sampled steps.
    Returns per slice the centre (sample mean) and spread (sample std, N - 1) [K, 12].
    Shorter slices are padded with their last controls and wind and cut after: a path's
    draws and outputs at a step depend only on its own earlier steps."""
    H = model.cfg.history
    ks = [len(x) - H for _, x, _, _ in slices]
    kmax = max(ks)

    def pad(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, np.repeat(a[-1:], H + kmax - len(a), 0)])

    seeds = [stream_seed(seed, tag, s) for tag, _, _, _ in slices for s in range(samples)]
    rng = SplitMix64(seeds)

    def batch(i: int) -> torch.Tensor:
        return torch.as_tensor(np.stack([np.repeat(pad(sl[i])[None], samples, 0) for sl in slices])
                               .reshape(len(slices) * samples, H + kmax, -1), dtype=torch.float64)

    X, U, W = batch(1), batch(2), batch(3)
    buf = X[:, :H]
    paths = np.empty((len(seeds), kmax, 12))
    for k in range(kmax):
        o = model.forward(buf[:, -H:], U[:, k:k + H], W[:, k:k + H], logvar=True,
                          measured=model.rollout_measured(len(buf), k))
        mu, sd = o["mean"].numpy(), np.exp(o["logvar"].numpy() / 2.0)
        z = np.stack([rng.normal() for _ in range(12)], 1)
        xs = mu + sd * z
        paths[:, k] = xs
        buf = torch.cat([buf[:, 1:], torch.as_tensor(xs).unsqueeze(1)], 1)
    out = []
    for i, k in enumerate(ks):
        p = paths[i * samples:(i + 1) * samples, :k]
        out.append((p.mean(0), p.std(0, ddof=1)))
    return out


def local_scales(err: np.ndarray, sigma: np.ndarray, params: dict | None) -> np.ndarray:
    """The one-step local scale before each window and after the last, [T + 1, 12] (all 1
    without `params`): row t uses windows < t (src/conformal/local.rs)."""
    e = np.asarray(err, dtype=np.float64).reshape(-1, 12)
    out = np.ones((e.shape[0] + 1, 12))
    if params is None:
        return out
    z = e / np.asarray(sigma, dtype=np.float64).reshape(-1, 12)
    z2 = np.where(np.isfinite(z), z * z, 1.0)
    a = 0.5 ** (1.0 / float(params["half_life_windows"]))
    k = float(params["prior_windows"])
    acc, wt = np.zeros(12), 0.0
    for t in range(e.shape[0] + 1):
        out[t] = np.sqrt((k + acc) / (k + wt))
        if t < e.shape[0]:
            wt = a * wt + 1.0
            acc = a * acc + z2[t]
    return out


def _scores(x: np.ndarray, start: int, centre: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """|e_{k,j}| / sigma_MC,k,j against the recorded states from `start`."""
    e = state_error(centre, x[start:start + len(centre)])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(e) / np.fmax(spread, MIN_SPREAD)


def trajectories(model, name: str, x, u, w, samples: int, seed: int, traj_cal: dict | None,
                 err: np.ndarray | None, sigma: np.ndarray | None) -> list[dict]:
    """The Monte Carlo trajectories of one flight laid out as the calibration's (else one every
    START_EVERY_S, scale 1): dicts with start, centre, spread, scale [12]."""
    H, dt = model.cfg.history, model.cfg.dt
    n = min(len(x), len(u), len(w))
    longest = horizon_steps(HORIZONS[-1][1], dt)
    if traj_cal is None:
        every_s, local, previous = START_EVERY_S, None, False
    else:
        every_s, local = traj_cal.get("start_every_s"), traj_cal.get("local_scale")
        previous = bool(traj_cal.get("previous_scale", False))
    every = None if every_s is None else max(1, horizon_steps(float(every_s), dt))
    previous = previous and every is not None
    starts = list(range(H, n, every)) if every is not None else [H]
    ls = local_scales(err, sigma, local) if local is not None and err is not None else None
    slices = []
    for i, t0 in enumerate(starts):
        length = every if (previous and i == 0) else longest
        end = min(n, t0 + length)
        tag = f"{name}@{t0}" if every is not None else name
        slices.append((tag, x[t0 - H:end], u[t0 - H:end], w[t0 - H:end]))
    out = []
    for t0, (c, s) in zip(starts, mc_rollouts(model, slices, samples, seed), strict=True):
        scale = ls[t0 - H].copy() if ls is not None else np.ones(12)
        out.append({"start": t0, "centre": c, "spread": s, "scale": scale})
    if previous:
        past = [previous_scale(x, t, every) for t in out]
        for t, r in zip(out[1:], past, strict=False):
            t["scale"] = t["scale"] * r
        out = out[1:]
    return out


def previous_scale(x: np.ndarray, t: dict, every: int) -> np.ndarray:
    """RMS per state of the calibrated scores of `t` over its first `every` steps (non-finite
    skipped; 1 when none; at least the smallest positive double)."""
    sc = _scores(x, t["start"], t["centre"], t["spread"]) / t["scale"]
    seen = sc[:every]
    out = np.ones(12)
    for j in range(12):
        v = seen[:, j][np.isfinite(seen[:, j])]
        if len(v):
            out[j] = max(math.sqrt(float((v * v).sum()) / len(v)), np.finfo(np.float64).tiny)
    return out


class RolloutUncSums:
    """Per-horizon sums of the Monte Carlo intervals of one flight or a pool."""

    def __init__(self, samples: int, seed: int) -> None:
        self.samples, self.seed = samples, seed
        self.h: list[dict | None] = [None] * len(HORIZONS)

    def add_trajectory(self, x: np.ndarray, dt: float, t: dict, traj_cal: dict | None) -> "RolloutUncSums":
        sc = _scores(x, t["start"], t["centre"], t["spread"])
        sd = np.fmax(t["spread"], MIN_SPREAD)
        scale = t["scale"]
        for i, (_, hs) in enumerate(HORIZONS):
            nh = horizon_steps(hs, dt)
            if nh == 0 or len(sc) < nh:
                continue
            q = None if traj_cal is None else traj_cal["per_horizon"][i]
            band = None if traj_cal is None else traj_cal["sup_band"][i]
            s, d, cs = sc[:nh], sd[:nh], sc[:nh] / scale
            r = {"n": s.size, "inside": int((s <= Z95).sum()), "width": float((2.0 * Z95 * d).sum()),
                 "cal_inside": 0, "cal_width": 0.0, "band_inside": 0, "flights": 1,
                 "calibrated": q is not None, "band": band is not None}
            if q is not None:
                qa = np.asarray(q, dtype=np.float64)
                r["cal_inside"] = int((cs <= qa).sum())
                r["cal_width"] = float((2.0 * qa * d * scale).sum())
            if band is not None:
                sup = float(cs.max()) if np.all(np.isfinite(cs)) else math.inf
                r["band_inside"] = int(sup <= float(band))
            self._merge_one(i, r)
        return self

    def _merge_one(self, i: int, b: dict) -> None:
        a = self.h[i]
        if a is None:
            self.h[i] = dict(b)
            return
        for k in ("n", "inside", "width", "cal_inside", "cal_width", "band_inside", "flights"):
            a[k] += b[k]
        a["calibrated"] &= b["calibrated"]
        a["band"] &= b["band"]

    def merge(self, o: "RolloutUncSums") -> "RolloutUncSums":
        for i, b in enumerate(o.h):
            if b is not None:
                self._merge_one(i, b)
        return self

    def report(self) -> dict:
        """`rollout.uncertainty` of report.json."""
        def fin(v: float) -> float | None:
            return v if math.isfinite(v) else None

        hz = {}
        for (label, _), s in zip(HORIZONS, self.h, strict=True):
            if s is None:
                hz[label] = None
                continue
            n = float(s["n"])
            cal = None
            if s["calibrated"]:
                cal = {"picp95": s["cal_inside"] / n, "mpiw95": fin(s["cal_width"] / n),
                       "band_coverage": s["band_inside"] / s["flights"] if s["band"] else None}
            hz[label] = {"picp95": s["inside"] / n, "mpiw95": fin(s["width"] / n), "calibrated": cal,
                         "flights": s["flights"]}
        return {"method": "mc", "samples": self.samples, "seed": self.seed, "horizons": hz}
