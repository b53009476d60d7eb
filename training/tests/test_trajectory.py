"""The Monte Carlo draws of trajectory.py: SplitMix64, Box-Muller and the stream seeds as
src/conformal/trajectory.rs makes them (the full agreement with `ustar replay` is
tests/mc_rollout_crosscheck.rs)."""

import math

import numpy as np

from ustar_train import trajectory as T


def test_splitmix64_matches_the_reference_sequence():
    # The published SplitMix64 outputs for seed 0 (Steele et al.; Vigna's splitmix64.c).
    r = T.SplitMix64([0, 0])
    assert [int(v) for v in r.next_u64()] == [0xE220A8397B1DCDAF] * 2
    assert int(r.next_u64()[0]) == 0x6E789E6AA1B965F4


def test_normal_is_box_muller_on_two_draws():
    r, ref = T.SplitMix64([7]), T.SplitMix64([7])
    z = float(r.normal()[0])
    a, b = int(ref.next_u64()[0]), int(ref.next_u64()[0])
    u1 = ((a >> 11) + 0.5) / 2.0**53
    u2 = (b >> 11) / 2.0**53
    assert z == math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)
    # Many draws: mean 0, variance 1.
    zs = T.SplitMix64(list(range(20000))).normal()
    assert abs(zs.mean()) < 0.03 and abs(zs.var() - 1.0) < 0.05


def test_stream_seed_depends_on_tag_and_sample_and_wraps():
    s = T.stream_seed(3, "f#1@50", 2)
    assert 0 <= s < 2**64
    assert s != T.stream_seed(3, "f#1@300", 2) and s != T.stream_seed(3, "f#1@50", 1)
    # FNV-1a of the empty tag is its offset basis.
    assert T.stream_seed(0, "", 0) == 0xCBF29CE484222325


def test_local_scales_start_at_one_and_use_earlier_windows_only():
    p = {"half_life_windows": 1.0, "prior_windows": 1.0}
    e = np.full((2, 12), 3.0)
    s = np.ones((2, 12))
    ls = T.local_scales(e, s, p)
    assert np.all(ls[0] == 1.0)
    assert np.allclose(ls[1], math.sqrt(5.0))
    assert np.all(T.local_scales(e, s, None) == 1.0)


def test_rollout_flags_are_checked_as_replay_checks_them():
    import argparse
    from types import SimpleNamespace

    import pytest

    from ustar_train.errors import UserError
    from ustar_train.evaluate import _mc_settings

    m = SimpleNamespace(comp={"logvar": True})

    def ns(**kw):
        return argparse.Namespace(**{"rollout_samples": None, "rollout_seed": None, "no_rollout": False, **kw})

    assert _mc_settings(ns(), m) is None
    assert _mc_settings(ns(rollout_samples=4), m) == (4, 0)
    assert _mc_settings(ns(rollout_samples=4, rollout_seed=9), m) == (4, 9)
    for bad, msg in [(ns(rollout_samples=1), "at least 2"), (ns(rollout_seed=3), "needs --rollout-samples"),
                     (ns(rollout_samples=4, no_rollout=True), "drop --no-rollout"),
                     (ns(rollout_samples=4, rollout_seed=-1), "--rollout-seed")]:
        with pytest.raises(UserError, match=msg):
            _mc_settings(bad, m)
    with pytest.raises(UserError, match="no log-variance head"):
        _mc_settings(ns(rollout_samples=4), SimpleNamespace(comp={"logvar": False}))
