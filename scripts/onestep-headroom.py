#!/usr/bin/env python3
"""How much of the one-step change of u, v, w, p, q, r is predictable from the recent past.

A linear autoregression of the next increment d_{k} = x_{k+1} - x_k on the last L increments
of u..r and the last C increments of the four controls (no intercept, least squares), fitted
on the `--fit` episode CSVs and scored on the `--eval` ones (never both), against
Persistence (predicted increment 0). Printed: the grouped one-step RMSE of body velocity
and angular rate (docs/metrics.md grouping: root mean square over the group's states) and
per state, for the AR fitted to the one-step increment and for the same AR fitted to the
central difference (x_{k+1} - x_{k-1}) / 2 (train.py's reference derivative times dt), and
the lag-1 autocorrelation of the increments on the evaluated flights (about -0.5: white
measurement noise on the level). docs/identification.md, "Why one-step", has the figures of
the PX4 SITL flights.

    .venv/bin/python scripts/onestep-headroom.py --fit target/sitl-episodes/*mission_01.0.csv \
        --eval target/sitl-episodes/*mission_03_windpatch.0.csv

Plain numpy; seconds. Not part of the tests.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "training"))
from ustar_train.episodes import read_episodes  # noqa: E402

STATES = ["u", "v", "w", "p", "q", "r"]


def design(paths: list[str], lags: int, control_lags: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Regressors, one-step targets and central-difference targets of every episode in `paths`."""
    xs, ys, cs = [], [], []
    for p in paths:
        for e in read_episodes(p):
            x, u = e.x[:, :6], e.u
            d, du = np.diff(x, axis=0), np.diff(u, axis=0)
            first = max(lags, control_lags) + 1
            for k in range(first, len(x) - 1):
                f = [d[k - 1 - j] for j in range(lags)] + [du[k - 1 - j] for j in range(control_lags)]
                xs.append(np.concatenate(f))
                ys.append(d[k])
                cs.append(0.5 * (x[k + 1] - x[k - 1]))
    if not xs:
        sys.exit(f"onestep-headroom: no episode in {paths} is longer than {max(lags, control_lags) + 2} samples")
    return np.array(xs), np.array(ys), np.array(cs)


def grouped(e: np.ndarray) -> str:
    return f"body velocity {np.sqrt(np.mean(e[:, :3] ** 2)):.5f}, angular rate {np.sqrt(np.mean(e[:, 3:] ** 2)):.5f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", nargs="+", required=True, help="episode CSVs the AR is fitted on")
    ap.add_argument("--eval", nargs="+", required=True, help="episode CSVs it is scored on (not fitted)")
    ap.add_argument("--lags", type=int, default=10, help="state increments used (default 10)")
    ap.add_argument("--control-lags", type=int, default=10, help="control increments used (default 10)")
    a = ap.parse_args()
    if {Path(p).resolve() for p in a.fit} & {Path(p).resolve() for p in a.eval}:
        sys.exit("onestep-headroom: a file is both --fit and --eval")
    xf, yf, cf = design(a.fit, a.lags, a.control_lags)
    xe, ye, _ = design(a.eval, a.lags, a.control_lags)
    print(f"{len(ye)} evaluated steps; lags {a.lags}, control lags {a.control_lags}")
    print(f"Persistence:            {grouped(ye)}; per state {np.sqrt((ye ** 2).mean(0)).round(5).tolist()}")
    for name, target in (("AR, one-step target", yf), ("AR, central difference", cf)):
        w = np.linalg.lstsq(xf, target, rcond=None)[0]
        e = ye - xe @ w
        print(f"{name + ':':23} {grouped(e)}; per state {np.sqrt((e ** 2).mean(0)).round(5).tolist()}")
    ac = [float(np.corrcoef(ye[:-1, j], ye[1:, j])[0, 1]) for j in range(6)]
    pairs = zip(STATES, ac, strict=True)
    print("lag-1 autocorrelation of the increments: " + ", ".join(f"{s} {v:.3f}" for s, v in pairs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
