"""The training envelope (`ustar-train envelope`, export) and the Python mirrors of the
replay diagnostics (high-manoeuvre segments, noise floor; docs/metrics.md)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from ustar_train.cli import main
from ustar_train.envelope import QUANTITIES, derived
from ustar_train.export import load_checkpoint
from ustar_train.metrics import manoeuvre_segments, noise_sigma


def test_manoeuvre_segments():
    # The same series as src/diagnose/regimes.rs `segments_merge_and_drop_as_documented`.
    x = np.zeros((200, 12))
    for a, b in ((20, 40), (44, 60), (100, 105)):
        x[a:b, 3] = 1.0
    x[:, 4] = 1e-3 * np.arange(200) / 200.0
    seg = manoeuvre_segments(x, np.ones(12), 10, 0.02)
    assert seg[0] == (20, 59)
    assert not any(100 <= s < 105 for s, _ in seg)


def test_noise_sigma_recovers_white_noise_on_a_smooth_signal():
    rng = np.random.default_rng(3)
    t = np.arange(6000) * 0.02
    for sigma in (0.002, 0.01, 0.05):
        y = 0.8 * np.sin(0.3 * t) + 0.1 * np.cos(1.1 * t) + sigma * rng.standard_normal(len(t))
        assert abs(noise_sigma(y) / sigma - 1.0) < 0.10
        assert abs(noise_sigma(y, 2) / noise_sigma(y) - 1.0) < 0.15  # white: both orders agree


def test_derived_quantities():
    # The same case as src/diagnose/envelope.rs `derived_quantities_of_a_head_wind`.
    x = np.zeros((1, 12))
    x[0, 0], x[0, 2] = 50.0, 5.0  # level, heading north
    w = np.array([[-10.0, 0.0, 0.0]])  # wind from the north (blowing south): a 10 m/s head wind
    q = derived(x, np.zeros((1, 4)), w)[0]
    names = [n for n, _ in QUANTITIES]
    assert q[names.index("airspeed")] == pytest.approx(np.hypot(60.0, 5.0))
    assert q[names.index("alpha")] == pytest.approx(np.arctan2(5.0, 60.0))
    assert q[names.index("beta")] == pytest.approx(0.0)
    assert q[names.index("wind_speed")] == pytest.approx(10.0)


def test_envelope_command_adds_the_envelope_to_an_old_card(ci_model, ci_data, tmp_path):
    m = tmp_path / "m"
    shutil.copytree(ci_model, m)
    card = json.loads((m / "model.json").read_text())
    card.pop("envelope", None)
    card["format_version"] = 1
    (m / "model.json").write_text(json.dumps(card, indent=2))
    before = {p.name: p.read_bytes() for p in m.iterdir() if p.name != "model.json"}
    load_checkpoint(m)  # a version 1 card still loads
    assert main(["envelope", "--model", str(m), "--data", str(ci_data)]) == 0
    _, new = load_checkpoint(m)
    assert new["format_version"] == 2
    env = new["envelope"]
    assert set(env["quantities"]) == {n for n, _ in QUANTITIES}
    for q in env["quantities"].values():
        assert q["min"] <= q["q005"] <= q["q50"] <= q["q995"] <= q["max"]
    # Only model.json changed.
    assert before == {p.name: p.read_bytes() for p in m.iterdir() if p.name != "model.json"}
    # Data the card was not trained on is refused (unless --force).
    new["training"]["data_manifest_sha256"] = "0" * 64
    (m / "model.json").write_text(json.dumps(new, indent=2))
    assert main(["envelope", "--model", str(m), "--data", str(ci_data)]) == 2
    assert main(["envelope", "--model", str(m), "--data", str(ci_data), "--force"]) == 0
