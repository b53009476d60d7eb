"""Tests of the nominal-randomisation, wider-wind and graded-shift presets (issue 17):
the Dryden wind's spectrum, the ladders' ordering and determinism, and the severity tables."""

from __future__ import annotations

import json
import math

import numpy as np

from ustar_train import datagen as D
from ustar_train import presets as P
from ustar_train import severity as S
from ustar_train import wind as W
from ustar_train.cli import main
from ustar_train.episodes import read_episodes


def test_every_factor_has_a_four_level_ladder_and_the_paper_presets_keep_their_place():
    assert P.PRESET_ORDER[:7] == P.PAPER_PRESETS == P.PRESET_GROUPS["all"]
    assert P.first_episode_id("ood_delay") == 88  # ids of the paper presets unchanged
    for f in ("wind", "param", "noise", "delay"):
        assert [p for p in P.GRADED_PRESETS if p.startswith(f + "_s")] == [f"{f}_s{i}" for i in range(1, 5)]
    # each ladder climbs: level 4 lies beyond the paper's OOD range (Table 3, level 3)
    ood_p, p4 = P.resolve("ood_param"), P.resolve("param_s4")
    assert p4["mass_scale"][0] < ood_p["mass_scale"][0] and p4["mass_scale"][1] > ood_p["mass_scale"][1]
    assert P.resolve("delay_s4")["delay_steps"][0] > P.resolve("ood_delay")["delay_steps"][1]
    assert P.resolve("noise_s4")["obs_noise_multiplier"] > P.resolve("ood_noise")["obs_noise_multiplier"]
    sig = [P.resolve(f"wind_s{i}")["dryden"]["sigma_mps"] for i in range(1, 5)]
    assert all(a[1] <= b[0] for a, b in zip(sig, sig[1:], strict=False))
    # nominal randomisation lies strictly inside the OOD ranges
    nom = P.resolve("id_train_nominal")
    for k in ("mass_scale", "aero_scale", "density_scale"):
        assert ood_p[k][0] < nom[k][0] < 1.0 < nom[k][1] < ood_p[k][1], k
    assert nom["delay_steps"][1] < P.resolve("ood_delay")["delay_steps"][0]
    # the wide family (the robust model's training data) too, and it contains the nominal ranges
    for name in P.WIDE_PRESETS:
        wide = P.resolve(name)
        for k in ("mass_scale", "aero_scale", "density_scale"):
            assert ood_p[k][0] < wide[k][0] <= nom[k][0] and nom[k][1] <= wide[k][1] < ood_p[k][1], (name, k)
        assert wide["delay_steps"] == nom["delay_steps"]
    assert P.resolve("wide_train")["dryden"] == P.resolve("wind_train")["dryden"]
    assert P.resolve("wide_calm_train")["wind_model"] == P.resolve("id_train")["wind_model"]
    assert P.first_episode_id("wide_calm_train") == P.first_episode_id(P.GRADED_PRESETS[-1]) + 10
    combo = P.resolve("combo_all")
    assert combo["wind_model"] == "dryden" and combo["delay_steps"] == [6, 12] and combo["obs_noise_multiplier"] == 3.0


def test_dryden_turbulence_has_its_variance_and_longitudinal_correlation():
    # 200 sequences of 2001 samples at V = 50 m/s, L = 533.4 m, sigma = 1.5 m/s: the pooled
    # variance of each axis is sigma^2 within 5 % (the low-frequency part of a 40 s piece is
    # missing, so the expected piece variance is below sigma^2: the bound is one-sided
    # generous), and the longitudinal lag-0.5 s autocorrelation is exp(-V 0.5 / L) within 0.05
    rng = np.random.default_rng(1)
    sigma, L, V, n, dt = 1.5, 533.4, 50.0, 2001, 0.02
    var = np.zeros(3)
    lag = int(0.5 / dt)
    acf = []
    for _ in range(200):
        t = W.dryden_turbulence(rng.standard_normal((W.TURBULENCE_PAD * n, 3)), n, dt, sigma, L, V)
        var += (t ** 2).mean(0) / 200
        u = t[:, 0]
        acf.append(np.mean(u[:-lag] * u[lag:]) / np.mean(u * u))
    # the PSD integrates to sigma^2 (checked numerically), the 40 s pieces keep most of it
    omega = np.linspace(0, math.pi / dt, 200001)
    for axis in "uvw":
        total = np.trapezoid(W.dryden_psd(omega, sigma, L, V, axis), omega)
        assert abs(total / sigma ** 2 - 1) < 0.02, axis
    assert np.all(var < sigma ** 2 * 1.05) and np.all(var > sigma ** 2 * 0.6), var
    assert abs(np.mean(acf) - math.exp(-V * 0.5 / L)) < 0.05


def test_graded_presets_are_deterministic_and_the_manifest_says_what_was_drawn(tmp_path):
    names = ["wind_s4", "param_s4", "combo_all"]
    a, b = tmp_path / "a", tmp_path / "b"
    D.generate(names, a, seed=42, max_episodes=1, workers=1, progress=False)
    D.generate(names, b, seed=42, max_episodes=1, workers=2, progress=False)
    for n in names:
        assert (a / f"{n}.csv").read_bytes() == (b / f"{n}.csv").read_bytes(), n
    m = json.loads((a / "combo_all.json").read_text())
    e = m["episodes"][0]["params"]
    assert m["config"]["wind_model"] == "dryden"
    dry = e["dryden"]
    assert 3.0 <= dry["speed_mps"] <= 6.0 and 1.0 <= dry["sigma_mps"] <= 2.5
    assert 6 <= e["delay_steps"] <= 12 and e["obs_noise_multiplier"] == 3.0
    assert all("_turb" not in k for k in dry)
    ep = read_episodes(a / "wind_s4.csv")[0]
    mean_h = float(np.linalg.norm(ep.w[:, :2].mean(0)))
    assert mean_h > 3.0, mean_h  # a 6-10 m/s mean wind with turbulence on top


def test_severity_tables_order_levels_and_put_id_test_at_level_zero():
    res = {s: {"body_velocity": float(i), "picp95": 0.9} for i, s in
           enumerate(["wind_s2", "id_test", "wind_s1", "combo_all", "param_s3", "ood_wind"])}
    doc = S.table(res)
    assert [r["preset"] for r in doc["factors"]["wind"]] == ["id_test", "wind_s1", "wind_s2"]
    assert [r["level"] for r in doc["factors"]["param"]] == [0, 3]
    assert [r["preset"] for r in doc["combined"]] == ["combo_all"]
    assert "ood_wind" not in json.dumps(doc)  # not on a ladder
    md = S.markdown(doc, "t")
    assert "| wind_s1 | 1 | 2 |" in md
    assert S.ladder_position("wind_s10") is None and S.ladder_position("noise_s3") == ("noise", 3)


def test_evaluate_graded_without_graded_data_says_how_to_make_it(tmp_path, capsys):
    import os
    ci = os.environ.get("USTAR_CI_DATA")
    model = os.environ.get("USTAR_CI_MODEL")
    if not (ci and model):
        import pytest
        pytest.skip("USTAR_CI_DATA / USTAR_CI_MODEL not set (scripts/test.sh sets them)")
    rc = main(["evaluate", "--model", model, "--data", ci, "--preset", "graded", "--no-rollout"])
    assert rc == 2
    assert "datagen --preset graded" in capsys.readouterr().err
