"""How far split-conformal coverage on one set of flights can land from nominal when it is
calibrated on another set of flights of the same preset (issue 12's investigation).

Windows within a flight are not exchangeable; flights are. This pools the flights of two
splits (default id_val and id_test), then for `--trials` random partitions into a
calibration set of the first split's size and a test set of the second's, calibrates per
state (the finite-sample corrected quantile of |e| / sigma, as `ustar calibrate`) and
reports the pooled test PICP90/95: its spread is what flight-to-flight heterogeneity alone
gives, to compare with the one fixed split.

    .venv/bin/python scripts/conformal-exchangeability.py --model models/e5-default \
        --data DATA_FOLDER [--cal id_val] [--test id_test] [--trials 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))

from ustar_train.conformal import split_quantile  # noqa: E402
from ustar_train.evaluate import one_step_predictions, read_flights  # noqa: E402
from ustar_train.export import load_checkpoint  # noqa: E402
from ustar_train.metrics import state_error  # noqa: E402


def flight_scores(model, eps) -> list[np.ndarray]:
    H = model.cfg.history
    out = []
    for ep in eps:
        pr = one_step_predictions(model, ep)
        out.append(np.abs(state_error(pr["mean"], ep.x[H:])) / np.exp(pr["logvar"] / 2.0))
    return out


def coverage(cal: list[np.ndarray], test: list[np.ndarray], level: float) -> float:
    c = np.concatenate(cal)
    q = np.array([split_quantile(c[:, j], level) for j in range(12)])
    t = np.concatenate(test)
    return float((t <= q).mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--cal", default="id_val")
    ap.add_argument("--test", default="id_test")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    model, _ = load_checkpoint(Path(a.model))
    m = model.double().eval()
    cal_eps, _, _ = read_flights(Path(a.data), a.cal)
    test_eps, _, _ = read_flights(Path(a.data), a.test)
    sc, st = flight_scores(m, cal_eps), flight_scores(m, test_eps)
    print(f"{a.cal}: {len(sc)} flights, {a.test}: {len(st)} flights")
    for lv in (0.9, 0.95):
        print(f"fixed split ({a.cal} -> {a.test}): PICP{round(lv * 100)} {coverage(sc, st, lv):.4f}")
        per = [float((s <= np.array([split_quantile(np.concatenate(sc)[:, j], lv) for j in range(12)])).mean())
               for s in st]
        print(f"  per {a.test} flight: " + " ".join(f"{v:.3f}" for v in per)
              + f"  (sd {np.std(per, ddof=1):.4f})")
    pool = sc + st
    rng = np.random.default_rng(a.seed)
    for lv in (0.9, 0.95):
        covs = []
        for _ in range(a.trials):
            idx = rng.permutation(len(pool))
            covs.append(coverage([pool[i] for i in idx[:len(sc)]], [pool[i] for i in idx[len(sc):]], lv))
        c = np.array(covs)
        print(f"random {len(sc)}/{len(st)} flight splits of the {len(pool)} flights, {a.trials} trials, level {lv}: "
              f"mean {c.mean():.4f}, sd {c.std(ddof=1):.4f}, 5-95 % [{np.quantile(c, 0.05):.4f}, "
              f"{np.quantile(c, 0.95):.4f}], within 1 pp in {np.mean(np.abs(c - lv) <= 0.01) * 100:.0f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
