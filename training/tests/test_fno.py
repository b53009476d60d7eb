"""The operator variants E6-E8: the FNO encoder, their schedules, export and reload."""

from __future__ import annotations

import json
import math

import pytest
import torch
from safetensors.torch import load_file

import synth
from ustar_train.export import CheckpointError, load_checkpoint
from ustar_train.fno import FNOEncoder
from ustar_train.model import build_model, fit_scalers
from ustar_train.train import GAMMA, PROFILES, SCHEDULES, stage_rollout


def test_spectral_layer_is_the_truncated_rfft_pair():
    torch.manual_seed(1)
    f = FNOEncoder(50, 38, 16, 8, 2, 24).double()
    v = torch.randn(3, 50, 16, dtype=torch.float64)
    sp = f.spectral[0]
    ours = f._spectral(v, sp)
    X = torch.fft.rfft(v, dim=1)[:, :8]
    Y = torch.einsum("bmc,mco->bmo", X, torch.complex(sp.weight_re, sp.weight_im))
    full = torch.zeros(3, 26, 16, dtype=torch.complex128)
    full[:, :8] = Y
    ref = torch.fft.irfft(full, n=50, dim=1)
    assert (ours - ref).abs().max() < 1e-14 * ref.abs().max()


def test_fno_rejects_modes_beyond_the_window():
    with pytest.raises(ValueError, match="fno_modes"):
        FNOEncoder(50, 38, 16, 25, 2, 24)


@pytest.mark.parametrize("variant,heads", [("e6", {"res"}), ("e7", {"res", "gate", "phys"}),
                                           ("e8", {"res", "gate", "phys"})])
def test_operator_variants_have_the_fno_tensors_and_their_heads(variant, heads):
    eps = synth.make_episodes(1, 120, "id_train", seed=2)
    torch.manual_seed(0)
    m = build_model(variant)
    fit_scalers(m, eps, 0.02)
    sd = m.state_dict()
    assert {k for k in sd if k.startswith("encoder.")} == {
        "encoder.lift.weight", "encoder.lift.bias", "encoder.proj.weight", "encoder.proj.bias",
        *(f"encoder.spectral.{i}.weight_{p}" for i in range(2) for p in ("re", "im")),
        *(f"encoder.pointwise.{i}.{p}" for i in range(2) for p in ("weight", "bias"))}
    assert tuple(sd["encoder.spectral.0.weight_re"].shape) == (8, 32, 32)
    assert tuple(sd["encoder.proj.weight"].shape) == (64, 32)
    assert not any("dft" in k for k in sd)
    assert "logvar_offset" not in sd
    arch = m.cfg.architecture()
    assert arch["encoder"] == "fno" and (arch["fno_width"], arch["fno_modes"], arch["fno_layers"]) == (32, 8, 2)
    ep = eps[0]
    xw = torch.as_tensor(ep.x[None, :50])
    uw = torch.as_tensor(ep.u[None, :50])
    ww = torch.as_tensor(ep.w[None, :50])
    out = m.double()(xw, uw, ww)
    assert heads <= set(out) and "logvar" not in out
    assert torch.isfinite(out["mean"]).all()
    # the GRU variants keep their card keys
    assert "encoder" not in build_model("e2").cfg.architecture()


def test_operator_schedules_follow_table_4():
    assert [s.rollout_K for s in SCHEDULES["e6"]] == [50] == [s.rollout_K for s in SCHEDULES["e7"]]
    assert [(s.name, s.rollout_K) for s in SCHEDULES["e8"]] == [("S", 50), ("FT", 250)]
    assert SCHEDULES["e8"][0] == SCHEDULES["e7"][0]  # E8 starts as E7
    assert PROFILES["paper"]["epochs"]["e6"] == [45] and PROFILES["paper"]["epochs"]["e8"] == [45, 10]
    for prof in PROFILES.values():
        assert set(prof["epochs"]) == set(SCHEDULES)
        assert all(len(prof["epochs"][v]) == len(SCHEDULES[v]) for v in SCHEDULES)
    cpu = PROFILES["cpu"]
    assert stage_rollout(SCHEDULES["e5"][2], cpu) == (8, GAMMA, 64)
    k, g, n = stage_rollout(SCHEDULES["e8"][1], cpu)
    assert (k, n) == (250, 16) and math.isclose(g ** (k - 1), 0.5)


def test_e6_ci_train_exports_and_reload_gives_identical_outputs(ci_data, tmp_path):
    from ustar_train.cli import main

    rc = main(["train", "--variant", "e6", "--profile", "ci", "--data", str(ci_data), "--out", str(tmp_path),
               "--name", "e6-ci", "--threads", "1", "--no-eval", "--no-progress"])
    assert rc == 0
    d = tmp_path / "e6-ci"
    card = json.loads((d / "model.json").read_text())
    assert card["variant"] == "e6" and card["architecture"]["encoder"] == "fno"
    assert card["training"]["stages"][0]["rollout_K"] == 50
    model, _ = load_checkpoint(d)
    g = load_file(str(d / "golden.safetensors"))
    m = model.double().eval()
    with torch.no_grad():
        out = m(g["windows.x"], g["windows.u"], g["windows.w"])
        assert torch.equal(out["mean"], g["windows.mean"])
        pred, _ = m.rollout(g["rollout.x"][None], g["rollout.u"][None], g["rollout.w"][None],
                            g["rollout.mean"].shape[0])
    assert torch.equal(pred[0], g["rollout.mean"])
    # a card whose encoder does not match the variant is refused, naming the field
    card["architecture"].pop("encoder")
    (d / "model.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="architecture.encoder"):
        load_checkpoint(d)
