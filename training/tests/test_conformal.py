"""Cross-checks of the conformal code (training/ustar_train/conformal.py, mirrored by the
Rust src/conformal/) against independent implementations written out here: the
split-conformal quantile as the definition states it (the smallest score whose empirical
count reaches (n + 1) level), and the quantile-tracking recursion of Angelopoulos, Candes &
Tibshirani (2023) as a scalar loop, on the same residuals; plus the long-run coverage bound
on an adversarial stream, and `ustar calibrate`'s factors against Python's on the CI data
(when the Rust binary is built).
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ustar_train import conformal

ROOT = Path(__file__).resolve().parents[2]


def _quantile_by_definition(scores, level):
    """min{s : #{i : s_i <= s} >= (n + 1) level}, or None (the infinite quantile)."""
    s = sorted(float(v) for v in scores)
    need = (len(s) + 1) * level
    for v in s:
        if sum(1 for w in s if w <= v) >= need - 1e-9 * max(need, 1.0):
            return v
    return None


@pytest.mark.parametrize("n", [1, 18, 19, 20, 99, 1000, 4321])
@pytest.mark.parametrize("level", [0.5, 0.9, 0.95])
def test_split_quantile_matches_the_definition(n, level):
    rng = np.random.default_rng(n)
    scores = np.abs(rng.standard_t(3, size=n))
    assert conformal.split_quantile(scores, level) == _quantile_by_definition(scores, level)


def test_split_quantile_covers_in_finite_samples():
    # Exchangeable scores: the coverage of a new score averaged over many calibrations is
    # >= level and < level + 1 / (n + 1) (Vovk et al.; Lei et al. 2018).
    rng = np.random.default_rng(7)
    n, level, trials = 39, 0.9, 20000
    cal = rng.exponential(size=(trials, n))
    new = rng.exponential(size=trials)
    q = np.array([conformal.split_quantile(c, level) for c in cal])
    cov = float(np.mean(new <= q))
    se = math.sqrt(level * (1 - level) / trials)
    assert level - 4 * se <= cov <= level + 1 / (n + 1) + 4 * se


def _tracking_written_out(scores, q1, lr, alpha):
    """Quantile tracking on the log score, one state, as a plain loop: covered_t = s_t <= q_t,
    q_{t+1} = q_t + lr (err_t - alpha) with q on the log scale."""
    lq, cov = math.log(q1), []
    for s in scores:
        c = math.log(s) <= lq if s > 0 else True
        cov.append(c)
        lq += lr * ((0.0 if c else 1.0) - alpha)
    return np.array(cov), lq


def test_tracking_matches_the_written_out_recursion_on_the_same_residuals():
    rng = np.random.default_rng(3)
    T = 3000
    # A regime change half-way: the errors grow tenfold.
    sigma = np.exp(rng.normal(size=(T, 12)) * 0.3)
    err = rng.normal(size=(T, 12)) * sigma * np.where(np.arange(T)[:, None] < T // 2, 1.0, 10.0)
    q1 = np.full(12, 1.96)
    ins, half = conformal.track(err, sigma, q1, 0.05)
    for j in range(12):
        cov, _ = _tracking_written_out(np.abs(err[:, j]) / sigma[:, j], 1.96, 0.05, 0.05)
        assert np.array_equal(cov, ins[:, j])
    assert np.all(np.isfinite(half)) and np.all(half > 0)  # never an infinite interval
    # ACI recovers after the change: about ln(10) / gamma / (1 - alpha) ~ 50 steps of misses,
    # then the rest of the second half is covered near 95 %.
    assert ins[T // 2:T // 2 + 20].mean() < 0.5
    assert abs(ins[T // 2 + 200:].mean() - 0.95) < 0.02


def test_long_run_bound_on_an_adversarial_stream():
    # The adversary puts each score just above q_t while it stays below b (a miss), else at a.
    a, b, alpha = 0.1, 50.0, 0.05
    for gamma in (0.005, 0.05, 0.5):
        for T in (200, 5000):
            lq, misses = math.log(1.96), 0
            for _ in range(T):
                s = math.exp(lq) * 1.0001
                s = s if s <= b else a
                miss = s > math.exp(lq)
                misses += miss
                lq += gamma * (float(miss) - alpha)
            bound = (math.log(b) - math.log(a) + gamma) / (gamma * T)
            assert abs(misses / T - alpha) <= bound
            # the same stream through conformal.track gives the same misses
            err = np.zeros((T, 12))
            lq2 = math.log(1.96)
            for t in range(T):
                s = math.exp(lq2) * 1.0001
                s = s if s <= b else a
                err[t] = s
                lq2 += gamma * (float(s > math.exp(lq2)) - alpha)
            ins, _ = conformal.track(err, np.ones((T, 12)), np.full(12, 1.96), gamma)
            assert int((~ins[:, 0]).sum()) == misses


def test_interval_sums_and_adaptive_report_keys():
    rng = np.random.default_rng(0)
    e, s = rng.normal(size=(600, 12)), np.ones((600, 12))
    r = conformal.IntervalSums().add(e, s, np.stack([np.full(12, 1.645), np.full(12, 1.96)])).report()
    assert set(r) == {"picp90", "picp95", "mpiw90", "mpiw95", "interval_score95", "groups"}
    assert abs(r["picp95"] - 0.95) < 0.02 and abs(r["mpiw95"] - 2 * 1.96) < 1e-12
    a = conformal.AdaptiveSums(0.05).add_flight(e, s, np.full(12, 1.96), 0.02).report()
    assert a["worst_window_picp95"] <= a["picp95"] and a["windows"] == 600


def test_rust_calibrate_factors_match_python_on_the_same_residuals(ci_model, ci_data, tmp_path):
    exe = ROOT / "target" / "release" / "ustar"
    if not exe.is_file():
        pytest.skip(f"{exe} not built (cargo build --release)")
    from ustar_train.evaluate import one_step_predictions, read_flights
    from ustar_train.export import load_checkpoint
    from ustar_train.metrics import state_error

    out = tmp_path / "cal.json"
    subprocess.run([str(exe), "calibrate", "--model", str(ci_model), "--out", str(out),
                    str(Path(ci_data) / "id_val.csv")], check=True, capture_output=True)
    cal = json.loads(out.read_text())
    model, _ = load_checkpoint(ci_model)
    m = model.double().eval()
    eps, _, _ = read_flights(Path(ci_data), "id_val")
    H = m.cfg.history
    scores = []
    for ep in eps:
        pr = one_step_predictions(m, ep)
        e = state_error(pr["mean"], ep.x[H:])
        # The default local scale (5 s); the file records it.
        sig = conformal.local_sigma(e, np.exp(pr["logvar"] / 2.0), cal["local_scale"])
        scores.append(np.abs(e) / sig)
    assert cal["local_scale"] == {"half_life_windows": 250.0, "prior_windows": 1.0}
    sc = np.concatenate(scores)
    assert cal["windows"] == len(sc)
    for lv in cal["levels"]:
        py = [conformal.split_quantile(sc[:, j], lv["level"]) for j in range(12)]
        np.testing.assert_allclose(lv["factors"], py, rtol=1e-6)


def test_local_sigma_uses_only_earlier_windows():
    # Half-life 1 window, prior 1: s_0 = 1, s_1^2 = (1 + 9) / 2, s_2^2 = (1 + 0.5 * 9 + 1) / 2.5.
    err = np.array([[3.0] * 12, [2.0] * 12, [0.0] * 12])
    sigma = np.array([[1.0] * 12, [2.0] * 12, [1.0] * 12])
    s = conformal.local_sigma(err, sigma, {"half_life_windows": 1.0, "prior_windows": 1.0})
    np.testing.assert_allclose(s[:, 0], [1.0, 2.0 * 5.0 ** 0.5, 2.6 ** 0.5], rtol=1e-12)
    np.testing.assert_array_equal(conformal.local_sigma(err, sigma, None), sigma)
