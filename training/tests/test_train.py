"""Training and export tests: frozen mean predictor in stages 5-6, CI train + export + reload."""

from __future__ import annotations

import json

import torch
from safetensors.torch import load_file

import synth
from ustar_train.export import CheckpointError, load_checkpoint
from ustar_train.train import train_model


def test_stages_5_6_leave_mean_predictor_unchanged():
    eps = synth.make_episodes(3, 160, "id_train", seed=11) + synth.make_episodes(1, 160, "id_val", seed=12, first_id=3)
    groups = {"id_train": eps[:3], "id_val": eps[3:]}
    snap = {}

    def grab(stage, model):
        snap[stage] = {k: v.detach().clone() for k, v in model.state_dict().items()}

    torch.set_num_threads(1)
    model, rec = train_model("e5", "ci", groups, seed=5, log=lambda s: None, on_stage_end=grab)
    assert [s["stage"] for s in rec["stages"]] == ["S1", "S2", "S3", "S4", "S5", "S6"]
    mean_names = [n for n in snap["S4"] if not n.startswith(("logvar_head.", "logvar_offset"))]
    unc_names = [n for n in snap["S4"] if n.startswith(("logvar_head.", "logvar_offset"))]
    assert mean_names and unc_names
    for stage in ("S5", "S6"):
        for n in mean_names:
            assert torch.equal(snap[stage][n], snap["S4"][n]), f"{stage} changed {n}"
    # the uncertainty head did learn (so the test above is not vacuous)
    assert any(not torch.equal(snap["S6"][n], snap["S4"][n]) for n in unc_names)
    # and stage 4 did change the mean predictor relative to stage 3
    assert any(not torch.equal(snap["S4"][n], snap["S3"][n]) for n in mean_names if not n.startswith("scaler."))


def test_ci_train_exports_and_reload_gives_identical_outputs(ci_model):
    card = json.loads((ci_model / "model.json").read_text())
    assert card["format"] == "ustar-checkpoint" and card["format_version"] == 1
    assert card["variant"] == "e5" and card["training"]["profile"] == "ci"
    assert abs(card["architecture"]["tau_init"] - 0.35) < 1e-12
    assert set(card["metrics"]) >= {"id_val", "id_test"}
    model, _ = load_checkpoint(ci_model)
    g = load_file(str(ci_model / "golden.safetensors"))
    assert g["windows.x"].shape[0] >= 64 and g["rollout.mean"].shape[0] >= 50
    m = model.double().eval()
    with torch.no_grad():
        out = m(g["windows.x"], g["windows.u"], g["windows.w"])
        for k in ("mean", "xdot", "logvar", "gate"):
            assert torch.equal(out[k], g[f"windows.{k}"]), k
        phys = m.physics_step(g["windows.x"][:, -1], g["windows.u"][:, -1], g["windows.w"][:, -1])
        assert torch.equal(phys, g["windows.physics_mean"])
        pred, _ = m.rollout(g["rollout.x"][None], g["rollout.u"][None], g["rollout.w"][None],
                            g["rollout.mean"].shape[0])
    assert torch.equal(pred[0], g["rollout.mean"])
    sd = load_file(str(ci_model / "model.safetensors"))
    assert all(v.dtype == torch.float32 for v in sd.values())
    assert all(v.dtype == torch.float64 for v in g.values())


def test_load_rejects_a_tampered_card(ci_model, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(ci_model, bad)
    card = json.loads((bad / "model.json").read_text())
    card["scalers"]["x"]["scale"][0] *= 1.01
    (bad / "model.json").write_text(json.dumps(card))
    try:
        load_checkpoint(bad)
    except CheckpointError as e:
        assert "scalers.x.scale" in str(e)
    else:
        raise AssertionError("tampered scaler accepted")


def test_evaluate_cli_writes_metrics(ci_model, ci_data, tmp_path):
    from ustar_train.cli import main

    out = tmp_path / "ev.json"
    argv = ["evaluate", "--model", str(ci_model), "--data", str(ci_data), "--preset", "id_test", "--out", str(out)]
    assert main(argv) == 0
    d = json.loads(out.read_text())
    p = d["pooled"]
    assert p["one_step"]["model"]["groups"]["all"] > 0
    assert 0 <= p["uncertainty"]["picp95"] <= 1
    assert p["rollout"]["model"]["position_rmse"] >= 0
    # pooled = sqrt(summed squared errors / counts) over the flights
    eps = d["episodes"]
    num = sum(e["one_step"]["model"]["groups"]["all"] ** 2 * e["windows"] * 12 for e in eps)
    den = sum(e["windows"] * 12 for e in eps)
    assert abs((num / den) ** 0.5 - p["one_step"]["model"]["groups"]["all"]) < 1e-12
