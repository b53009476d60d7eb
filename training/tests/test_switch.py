"""`ustar-train switch` and the evaluation of a switch (switch.py): the rule's numbers, the
file it writes, and that a switched flight is exactly its expert's evaluation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import synth
from ustar_train import switch
from ustar_train.cli import main
from ustar_train.errors import UserError
from ustar_train.export import CheckpointError, load_checkpoint


def test_threshold_is_the_conformal_quantile_of_leave_one_out_scores():
    rng = np.random.default_rng(3)
    F = rng.normal(size=(30, 13)) * np.arange(1, 14)
    r = switch.fit(F, 0.2, 0.1)
    k = math.ceil(31 * 0.9)
    rest = F[1:]
    first = switch.scores(F[:1], rest.mean(0), np.linalg.inv(switch.shrunk_covariance(rest, 0.2)))[0]
    assert r["loo_scores"][0] == pytest.approx(first, rel=1e-12)
    assert r["threshold"] == np.sort(r["loo_scores"])[k - 1]
    # full shrinkage is the diagonal, none the sample covariance
    assert np.allclose(switch.shrunk_covariance(F, 1.0), np.diag(np.var(F, 0, ddof=1)))
    assert np.allclose(switch.shrunk_covariance(F, 0.0), np.cov(F.T))
    with pytest.raises(UserError, match="too few for alpha = 0.05"):
        switch.fit(F[:10], 0.2, 0.05)


def test_features_are_the_mean_and_sd_of_the_warm_starts_innovation():
    from ustar_train.model import build_model, fit_scalers

    eps = synth.make_episodes(3, 60, "id_test", seed=11)
    torch.manual_seed(0)
    model = build_model("e5", history=20)
    fit_scalers(model, eps, 0.02)
    got = switch.flight_features(model, eps)
    x, u, w = (torch.as_tensor(np.stack([getattr(e, k)[:20] for e in eps])) for k in ("x", "u", "w"))
    with torch.no_grad():
        i = model.double().innovation(x, u, w)[:, 1:].numpy()
    assert got.shape == (3, 13)
    assert np.allclose(got[:, :6], i.mean(1), rtol=0, atol=1e-12)
    assert np.allclose(got[:, 6:12], i.std(1), rtol=0, atol=1e-12) and got[:, 6:12].min() > 0
    assert np.allclose(got[:, 12], np.linalg.norm(w.numpy(), axis=2).mean(1), rtol=0, atol=1e-12)


def _build(ci_model, ci_data, out, *extra):
    return main(["switch", "--nominal", str(ci_model), "--robust", str(ci_model), "--data", str(ci_data),
                 "--splits", "id_train,id_val,id_test", "--alpha", "0.25", "--shrinkage", "0.5",
                 "--out", str(out), *extra])


def test_switch_folder_holds_both_experts_and_the_rule(ci_model, ci_data, tmp_path):
    out = tmp_path / "sw"
    assert _build(ci_model, ci_data, out) == 0
    doc = json.loads((out / "switch.json").read_text())
    assert doc["format"] == "ustar-switch" and doc["format_version"] == 1 and doc["name"] == "sw"
    assert (out / "nominal" / "model.json").read_bytes() == (ci_model / "model.json").read_bytes()
    assert len(doc["rule"]["mean"]) == 13 and np.array(doc["rule"]["inv_cov"]).shape == (13, 13)
    assert len(doc["golden"]["scores"]) == 64 and math.isfinite(doc["rule"]["threshold"])
    loaded, experts = switch.load_switch(out)
    assert loaded == doc and set(experts) == {"nominal", "robust"}
    with pytest.raises(CheckpointError, match="a switch"):
        load_checkpoint(out)
    # the same inputs give the same file (a rebuild replaces the folder, keeps a hand-written card)
    (out / "MODEL_CARD.md").write_text("# card\n")
    first = (out / "switch.json").read_bytes()
    assert _build(ci_model, ci_data, out) == 0
    assert (out / "switch.json").read_bytes() == first and (out / "MODEL_CARD.md").read_text() == "# card\n"
    # a tampered expert is refused: the rule was fitted for another checkpoint
    card = json.loads((out / "nominal" / "model.json").read_text())
    card["name"] = "other"
    (out / "nominal" / "model.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="expert_cards.nominal"):
        switch.load_switch(out)


@pytest.mark.parametrize("args, match", [
    (["--alpha", "1.5"], "--alpha"),
    (["--shrinkage", "-0.1"], "--shrinkage"),
    (["--splits", "id_train,nope"], "nope.csv: no such file"),
])
def test_switch_refuses_bad_options(ci_model, ci_data, tmp_path, capsys, args, match):
    assert _build(ci_model, ci_data, tmp_path / "sw", *args) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()


def test_evaluating_a_switch_is_each_flights_experts_evaluation(ci_model, ci_data, tmp_path):
    out = tmp_path / "sw"
    assert _build(ci_model, ci_data, out) == 0
    doc = json.loads((out / "switch.json").read_text())
    doc["rule"]["threshold"] = 1e300  # every flight to the nominal expert
    (out / "switch.json").write_text(json.dumps(doc))

    def evaluate(model, path):
        assert main(["evaluate", "--model", str(model), "--data", str(ci_data), "--preset", "id_test",
                     "--out", str(path)]) == 0
        return json.loads(path.read_text())

    got, want = evaluate(out, tmp_path / "s.json"), evaluate(ci_model, tmp_path / "m.json")
    assert got["model"]["switch"]["nominal"]["card_sha256"] == want["model"]["card_sha256"]
    assert got["model"]["name"] == "sw" and got["model"]["card_sha256"] == want["model"]["card_sha256"]
    assert [f["expert"] for f in got["flights"]] == ["nominal"] * len(want["flights"])
    assert all(f["switch_score"] >= 0 for f in got["flights"])
    assert got["pooled"]["one_step"] == want["pooled"]["one_step"]
    assert got["pooled"]["rollout"]["position_rmse"] == want["pooled"]["rollout"]["position_rmse"]
    # options a switch does not take yet are refused, naming the switch
    assert main(["evaluate", "--model", str(out), "--data", str(ci_data), "--preset", "id_test", "--adaptive"]) == 2
