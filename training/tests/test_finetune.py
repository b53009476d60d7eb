"""`ustar-train finetune`: a short fine-tune of the CI checkpoint writes a loadable checkpoint
whose card names its parent and what was refit, trains only the chosen parameters, and
refuses a flight given as both data and holdout."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from safetensors.torch import load_file

from ustar_train.cli import main
from ustar_train.episodes import read_episodes, write_episodes
from ustar_train.export import load_checkpoint, sha256_file


@pytest.fixture(scope="module")
def flights(ci_data, tmp_path_factory):
    d = tmp_path_factory.mktemp("ft_flights")
    eps = read_episodes(ci_data / "id_test.csv")
    assert len(eps) >= 2

    def head(e, n=400):  # a short flight keeps the test to a few batches
        return dataclasses.replace(e, t=e.t[:n], u=e.u[:n], w=e.w[:n], obs_mask=e.obs_mask[:n], x=e.x[:n],
                                   y=e.y[:n], extra={k: v[:n] for k, v in e.extra.items()})

    write_episodes(d / "fit.csv", [head(eps[0])])
    write_episodes(d / "hold.csv", [head(eps[1])])
    return d


def _run(ci_model, flights, out, mode):
    # train.py's central-difference target and refit wind scaler: with them one epoch on this
    # short CI flight improves the held-out loss, so the best epoch is the trained one (these
    # tests are about which parameters learn)
    return main(["finetune", "--model", str(ci_model), "--data", str(flights / "fit.csv"), "--holdout",
                 str(flights / "hold.csv"), "--out", str(out), "--mode", mode, "--epochs", "1", "--seed", "3",
                 "--derivative-target", "central", "--wind-scaler", "refit"])


def test_heads_mode_writes_a_checkpoint_that_names_its_parent(ci_model, flights, tmp_path):
    out = tmp_path / "ft-heads"
    assert _run(ci_model, flights, out, "heads") == 0
    model, card = load_checkpoint(out)
    assert card["parent_sha256"] == sha256_file(ci_model / "model.json")
    ft = card["finetune"]
    assert ft["mode"] == "heads" and ft["seed"] == 3
    assert card["training"]["stages"][0]["best_epoch"] == 1
    assert "residual_head" in ft["refit"] and "encoder" not in ft["refit"]
    assert ft["data"][0]["sha256"] == sha256_file(flights / "fit.csv")
    assert (out / "golden.safetensors").is_file()
    # Only the heads (and the refitted scalers) changed: encoder, tau, physics are the parent's.
    a = load_file(str(ci_model / "model.safetensors"))
    b = load_file(str(out / "model.safetensors"))
    for k in a:
        same = torch.equal(a[k], b[k])
        if k.startswith(("encoder.", "tau_logit", "physics.")):
            assert same, k
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("residual_head."))
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("scaler.x_"))
    # The scalers are those of the fine-tuning data.
    eps = read_episodes(flights / "fit.csv")
    mean = torch.as_tensor(eps[0].x.mean(0), dtype=torch.float32)
    assert torch.allclose(b["scaler.x_mean"], mean, rtol=1e-5, atol=1e-5)
    json.dumps(card)  # a valid card


def test_residual_mode_keeps_the_physics_scales(ci_model, flights, tmp_path):
    out = tmp_path / "ft-res"
    assert _run(ci_model, flights, out, "residual") == 0
    a = load_file(str(ci_model / "model.safetensors"))
    b = load_file(str(out / "model.safetensors"))
    assert torch.equal(a["physics.log_scales"], b["physics.log_scales"])
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("encoder."))


def test_the_same_flight_as_data_and_holdout_is_refused(ci_model, flights, tmp_path, capsys):
    rc = main(["finetune", "--model", str(ci_model), "--data", str(flights / "fit.csv"), "--holdout",
               str(flights / "fit.csv"), "--out", str(tmp_path / "x"), "--mode", "heads"])
    assert rc == 2
    assert "never both fitted and held out" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_forward_reference_is_the_one_step_increment(ci_data):
    from ustar_train.finetune import forward_reference
    from ustar_train.train import WindowSet

    eps = read_episodes(ci_data / "id_test.csv")[:1]
    ws = WindowSet(eps, 50, 8, 0.02)
    forward_reference(ws, 0.02)
    t = ws.ends[:100]
    x = ws.x
    # x_t + dt * xdot_ref is x_{t+1} (angles up to the wrap)
    step = x[t] + 0.02 * ws.xdot[t]
    assert abs(step[:, :6] - x[t + 1][:, :6]).max() < 1e-9
    assert abs(step[:, 9:] - x[t + 1][:, 9:]).max() < 1e-9


def _without_wind(src, dst):
    eps = [dataclasses.replace(e, w=0.0 * e.w) for e in read_episodes(src)]
    write_episodes(dst, eps)


def test_wind_scaler_is_kept_from_the_parent_when_the_data_have_no_wind(ci_model, flights, tmp_path):
    calm = tmp_path / "calm.csv"
    _without_wind(flights / "fit.csv", calm)
    a = load_file(str(ci_model / "model.safetensors"))
    for how, kept in (("auto", True), ("refit", False)):
        out = tmp_path / f"ft-{how}"
        assert main(["finetune", "--model", str(ci_model), "--data", str(calm), "--holdout",
                     str(flights / "hold.csv"), "--out", str(out), "--mode", "heads", "--epochs", "1",
                     "--wind-scaler", how, "--airframe", "px4_test_vehicle"]) == 0
        b = load_file(str(out / "model.safetensors"))
        _, card = load_checkpoint(out)
        assert card["training"]["wind_scaler_kept"] is kept
        assert torch.equal(a["scaler.w_scale"], b["scaler.w_scale"]) is kept
        assert card["training"]["derivative_target"] == "forward"
        # what the card says it was adapted to, and from what (the report's verdict names both)
        assert card["training"]["airframe"] == "px4_test_vehicle"
        assert card["training"]["adapted_from"] == "c172x"
    # a refit scale of windless data is the floor: the reason auto keeps the parent's
    assert float(b["scaler.w_scale"].max()) <= 1e-3 + 1e-9
