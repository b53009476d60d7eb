"""Training and export tests: frozen mean predictor in stages 5-6, CI train + export + reload."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

import synth
from ustar_train.export import CheckpointError, load_checkpoint
from ustar_train.train import TrainError, train_model


def script_module(name: str):
    """A repository script under scripts/ loaded as a module (its `main` callable)."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "scripts" / name
    spec = importlib.util.spec_from_file_location(name.removesuffix(".py").replace("-", "_"), path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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
    # `ustar-train train` writes a MODEL_CARD.md generated from the card
    from ustar_train.export import GENERATED_MARK, model_card_markdown

    md = (ci_model / "MODEL_CARD.md").read_text()
    assert md.startswith(GENERATED_MARK) and md == model_card_markdown(card)
    assert card["format"] == "ustar-checkpoint" and card["format_version"] == 2 and "envelope" in card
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


# report.json keys (docs/report-schema.md, src/report/mod.rs): `ustar-train evaluate` writes the same
REPORT_KEYS = {"schema", "schema_version", "tool_version", "model", "inputs", "rollout", "warnings", "flights",
               "pooled", "paired"}
MODEL_KEYS = {"name", "variant", "card_sha256", "dir", "history", "dt", "integrator", "has_physics", "has_logvar",
              "tau", "training_profile", "calibration_sha256"}
SUMMARY_KEYS = {"name", "samples", "windows", "one_step", "one_step_per_state", "derivative", "rollout",
                "uncertainty", "diff_vs_persistence"}
FLIGHT_KEYS = SUMMARY_KEYS | {"source", "split", "episode_id", "t_start", "t_end", "gate_mean", "beats_persistence"}
GROUPS = {"all", "body_velocity", "angular_rate", "attitude", "position"}
STATES = {"u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "pn", "pe", "pd"}
ROLLOUT = {"horizons", "whole_flight", "position_rmse", "normalised_curve", "diverged_at_step"}
UNCERTAINTY = {"picp90", "picp95", "mpiw90", "mpiw95", "nll", "calibration_error95", "calibration_curve", "groups",
               "interval_score95", "calibrated", "adaptive"}
PAIRED = {"mean_diff", "sd", "ci95_low", "ci95_high", "t_crit", "n", "model_wins"}


def _check_summary(s: dict, keys: set) -> None:
    assert set(s) == keys
    assert set(s["one_step"]) == {"model", "persistence", "physics"}
    for k in ("model", "persistence", "physics"):
        assert set(s["one_step"][k]) == GROUPS and set(s["one_step_per_state"][k]) == STATES
    assert set(s["derivative"]) == GROUPS | {"per_state"} and set(s["derivative"]["per_state"]) == STATES
    r = s["rollout"]
    assert set(r) == ROLLOUT | {"persistence", "physics", "uncertainty"}
    for part in ({k: r[k] for k in ROLLOUT}, r["persistence"], r["physics"]):
        assert set(part) == ROLLOUT and set(part["horizons"]) == {"0.2", "1", "3", "5", "10", "20"}
        assert set(part["whole_flight"]) == GROUPS
        assert all(len(p) == 2 for p in part["normalised_curve"])
    u = s["uncertainty"]
    assert set(u) == UNCERTAINTY and set(u["groups"]) == GROUPS - {"all"}
    assert all(len(p) == 2 for p in u["calibration_curve"])


def test_evaluate_cli_writes_the_report_json_keys(ci_model, ci_data, tmp_path, capsys):
    from ustar_train.cli import main

    out = tmp_path / "ev.json"
    argv = ["evaluate", "--model", str(ci_model), "--data", str(ci_data), "--preset", "id_test", "--out", str(out),
            "--json", "--threads", "1"]
    assert main(argv) == 0
    d = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == d  # --json: the same document on stdout
    assert set(d) == REPORT_KEYS | {"preset"} and d["schema"] == "ustar-evaluate-report"
    assert set(d["model"]) == MODEL_KEYS and set(d["paired"]) == PAIRED
    _check_summary(d["pooled"], SUMMARY_KEYS)
    for f in d["flights"]:
        _check_summary(f, FLIGHT_KEYS)
        assert f["name"] == f"{Path(f['source']).stem}#{f['episode_id']}" and f["split"] == "id_test"
    p = d["pooled"]
    assert p["name"] == "pooled" and p["one_step"]["model"]["all"] > 0
    assert 0 <= p["uncertainty"]["picp95"] <= 1
    assert p["rollout"]["position_rmse"] >= 0
    # pooled = sqrt(summed squared errors / counts) over the flights
    eps = d["flights"]
    num = sum(e["one_step"]["model"]["all"] ** 2 * e["windows"] * 12 for e in eps)
    den = sum(e["windows"] * 12 for e in eps)
    assert abs((num / den) ** 0.5 - p["one_step"]["model"]["all"]) < 1e-12
    assert p["windows"] == sum(e["windows"] for e in eps) and d["paired"]["n"] == len(eps)


def test_model_card_markdown_from_the_card(ci_model):
    from ustar_train.export import GENERATED_MARK, model_card_markdown

    card = json.loads((ci_model / "model.json").read_text())
    md = model_card_markdown(card)
    assert md.startswith(GENERATED_MARK)
    for s in (card["name"], "`ci` profile", "Seed 42", str(card["training"]["epochs"]), "| id_test |",
              card["training"].get("data_manifest_sha256", "no manifest")):
        assert s in md, s
    q = card["envelope"]["quantities"]["airspeed"]
    assert f"airspeed 0.5-99.5 % {q['q005']:.3g}-{q['q995']:.3g} m/s" in md
    card["metrics"] = {}
    assert "--no-eval" in model_card_markdown(card)
    del card["envelope"]
    assert "ustar-train envelope" in model_card_markdown(card)


def test_compiled_training_step_is_used_only_with_gradients_and_never_leaves_training():
    """`UStarModel.step` dispatches to `train_forward` (train.py's torch.compile) only with gradients on."""
    from ustar_train.model import build_model

    m = build_model("e6")
    calls = []

    def fake(xw, uw, ww, logvar=True, measured=None, context=None):
        calls.append(torch.is_grad_enabled())
        return m.forward(xw, uw, ww, logvar=logvar)

    xw, uw, ww = torch.zeros(2, m.cfg.history, 12), torch.zeros(2, m.cfg.history, 4), torch.zeros(2, m.cfg.history, 3)
    m.train_forward = fake
    m.step(xw, uw, ww)
    with torch.no_grad():
        m.step(xw, uw, ww)
        m.rollout(xw, uw.repeat(1, 2, 1), ww.repeat(1, 2, 1), 2)
    m.rollout(xw, uw.repeat(1, 2, 1), ww.repeat(1, 2, 1), 2)
    assert calls == [True, True, True]

    eps = synth.make_episodes(2, 160, "id_train", seed=21) + synth.make_episodes(1, 160, "id_val", seed=22, first_id=2)
    groups = {"id_train": eps[:2], "id_val": eps[2:]}
    torch.set_num_threads(1)
    for mode in ("auto", "off"):  # a ci run is far below the 120 s at which auto compiles
        model, rec = train_model("e6", "ci", groups, seed=5, log=lambda s: None, compile_mode=mode)
        assert rec["compiled_step"] is False and "train_forward" not in model.__dict__
    with pytest.raises(TrainError, match="auto, on or off"):
        train_model("e6", "ci", groups, log=lambda s: None, compile_mode="yes")


@pytest.mark.parametrize("mode", ["rollout", "balanced"])
def test_rollout_selection_keeps_the_epoch_whose_rollouts_drift_least(mode):
    eps = synth.make_episodes(3, 160, "id_train", seed=11) + synth.make_episodes(2, 160, "id_val", seed=12, first_id=3)
    groups = {"id_train": eps[:3], "id_val": eps[3:]}
    torch.set_num_threads(1)
    prof = "ci"
    from ustar_train import train as T

    saved = T.PROFILES[prof]["epochs"]["e5"]
    T.PROFILES[prof]["epochs"]["e5"] = [3, 2, 1, 1, 1, 1]
    try:
        model, rec = train_model("e5", prof, groups, seed=5, log=lambda s: None, select=mode)
    finally:
        T.PROFILES[prof]["epochs"]["e5"] = saved
    assert rec["select"] == mode
    carried = None
    for st in rec["stages"]:
        if st["uncertainty_only"]:
            assert st["selected_by"] == "loss" and "best_val_rollout_position_m" not in st
            continue
        assert st["selected_by"] == mode
        assert all(len(h["val_rollout_position_m_per_flight"]) == 2 for h in st["history"])
        # the candidates: a later stage's start (epoch 0, the previous stage's choice), then its epochs
        cands = [(h["epoch"], h["val_total"], h["val_rollout_position_m"]) for h in st["history"]]
        if st["stage"] == "S1":
            assert "start" not in st
        else:
            assert st["start"]["val_rollout_position_m"] == carried
            cands.insert(0, (0, st["start"]["val_total"], carried))
        if mode == "balanced":
            vmin = min(c[1] for c in cands)
            cands = [c for c in cands if c[1] <= 1.1 * vmin]
        want = min(cands, key=lambda c: c[2])
        assert (st["best_epoch"], st["best_val"], st["best_val_rollout_position_m"]) == want
        carried = st["best_val_rollout_position_m"]
    # the kept weights are the selected epoch's: the final model's score is S4's choice
    score, _ = T.rollout_score(model, groups["id_val"])
    s4 = [s for s in rec["stages"] if s["stage"] == "S4"][0]
    assert score == pytest.approx(s4["best_val_rollout_position_m"], rel=1e-9)
    with pytest.raises(TrainError, match="selection"):
        train_model("e5", prof, groups, log=lambda s: None, select="best")


def test_oversample_draws_the_high_residual_windows_more_often():
    import numpy as np

    from ustar_train import train as T

    res = np.random.default_rng(0).gamma(2.0, size=4000)
    p, high = T.oversample_weights(res, 3.0)
    assert high.sum() == 1000 and p[high][0] == pytest.approx(3 * p[~high][0])
    a = T.epoch_windows(len(res), 4, np.random.default_rng(7), p)
    b = T.epoch_windows(len(res), 4, np.random.default_rng(7), p)
    assert np.array_equal(a, b) and len(np.unique(a)) == len(a) == 1000
    # without replacement a quarter weighing 3 gets about 45 % of a quarter-size draw (uniform: 25 %)
    share = high[a].mean()
    assert 0.38 < share < 0.52, share
    # no weights: the strided windows of the paper's sampling, shuffled
    c = T.epoch_windows(len(res), 4, np.random.default_rng(7), None)
    assert len(c) == 1000 and len(set(np.diff(np.sort(c)))) == 1
    assert T.oversample_weights(res, 1.0)[0] == pytest.approx(np.full(len(res), 1 / len(res)))


def test_prior_residual_is_the_window_mean_of_the_normalised_prior_error():
    import numpy as np

    from ustar_train import train as T
    from ustar_train.model import build_model, fit_scalers

    eps = synth.make_episodes(2, 120, "id_train", seed=3)
    model = build_model("e5", hidden_size=8, head_hidden=8)
    fit_scalers(model, eps, model.cfg.dt)
    ws = T.WindowSet(eps, model.cfg.history, 8, model.cfg.dt)
    scale = model.scaler.xdot_scale[:6].double().numpy()
    got = ws.prior_residual(model.physics, scale)
    assert got.shape == (len(ws),) and np.all(np.isfinite(got)) and np.all(got > 0)
    phys = model.physics.double()
    with torch.no_grad():
        f = phys(*(torch.as_tensor(a, dtype=torch.float64) for a in (ws.x, ws.u, ws.w))).numpy()
    e = (ws.xdot[:, :6] - f) / scale
    offset = e.mean(0)  # the prior's constant offset over all samples is not a residual
    for j in (0, len(ws) // 2, len(ws) - 1):
        t = ws.ends[j]
        want = np.mean([np.linalg.norm(e[i] - offset) for i in range(t - ws.H + 1, t + 1)])
        assert got[j] == pytest.approx(want, rel=1e-12)


def test_oversample_training_records_its_share_and_the_card_names_it():
    from ustar_train.export import model_card_markdown

    eps = synth.make_episodes(3, 160, "id_train", seed=11) + synth.make_episodes(1, 160, "id_val", seed=12, first_id=3)
    groups = {"id_train": eps[:3], "id_val": eps[3:]}
    torch.set_num_threads(1)
    _, rec = train_model("e4", "ci", groups, seed=5, log=lambda s: None, oversample=4.0)
    assert rec["oversample"] == 4.0
    # one split here: a quarter of its windows are the top quarter
    assert rec["high_residual_by_split"] == {"id_train": pytest.approx(0.25, abs=0.01)}
    # a top quarter weighing 4 is more than a third of what is drawn (uniform: a quarter)
    assert all(s["high_residual_share"] > 0.33 for s in rec["stages"]), rec["stages"]
    text = model_card_markdown({"name": "x", "variant": "e4", "training": rec})
    assert "--oversample 4" in text and "drawn 4 times as often" in text
    _, plain = train_model("e4", "ci", groups, seed=5, log=lambda s: None)
    assert plain["oversample"] == 1.0 and all("high_residual_share" not in s for s in plain["stages"])
    for bad, msg in ((0.5, "oversample: must be a finite number of at least 1"), (float("nan"), "got nan")):
        with pytest.raises(TrainError, match=msg):
            train_model("e4", "ci", groups, log=lambda s: None, oversample=bad)
    with pytest.raises(TrainError, match="no prior"):
        train_model("e2", "ci", groups, log=lambda s: None, oversample=2.0)


def test_history_option_sets_the_window_length():
    eps = synth.make_episodes(2, 160, "id_train", seed=11) + synth.make_episodes(1, 160, "id_val", seed=12, first_id=2)
    groups = {"id_train": eps[:2], "id_val": eps[2:]}
    torch.set_num_threads(1)
    model, rec = train_model("e4", "ci", groups, seed=5, log=lambda s: None, history=20)
    assert model.cfg.history == 20
    # a window ends at t with t - H + 1 >= 0 and t + K <= N - 1
    assert rec["train_windows"] == sum(len(e) - 1 - rec["rollout_K"] - 19 for e in groups["id_train"])
    with pytest.raises(TrainError, match="at least 2"):
        train_model("e4", "ci", groups, log=lambda s: None, history=1)


def test_prior_residual_script_prints_the_offset_and_the_split_shares(ci_data, capsys):
    mod = script_module("prior-residual.py")
    assert mod.main(["--data", str(ci_data), "--splits", "id_train"]) == 0
    out = capsys.readouterr().out
    assert "prior offset" in out and "dp " in out
    # one split: a quarter of its windows are the top quarter
    share = float(out.split("residual: id_train ")[1].split("%")[0])
    assert 24.0 <= share <= 26.0, out
    from ustar_train.errors import UserError

    with pytest.raises(UserError, match="no nonexistent_split episodes"):
        mod.main(["--data", str(ci_data), "--splits", "id_train,nonexistent_split"])


def test_innovation_inputs_are_what_the_prior_missed_and_survive_export(tmp_path):
    from ustar_train.export import build_card, load_checkpoint, write_checkpoint
    from ustar_train.model import FEAT_DIM, INNOV_DIM, build_model

    eps = synth.make_episodes(2, 160, "id_train", seed=21) + synth.make_episodes(1, 160, "id_val", seed=22, first_id=2)
    groups = {"id_train": eps[:2], "id_val": eps[2:]}
    torch.set_num_threads(1)
    model, rec = train_model("e5", "ci", groups, seed=5, log=lambda s: None, innovation=True)
    assert model.cfg.innovation and model.encoder.input_size == 2 * FEAT_DIM + INNOV_DIM
    assert model.cfg.architecture()["innovation"] is True
    assert "innovation" not in build_model("e5").cfg.architecture()  # cards without it keep their bytes
    # i_k by hand from the definition (checkpoint-format.md §3a) on one recorded window
    ep, H = eps[0], model.cfg.history
    model = model.double()
    X, U, W = (torch.as_tensor(a[None, 30:30 + H]) for a in (ep.x, ep.u, ep.w))
    g = model.features(X, U, W)
    i = g[0, :, 2 * FEAT_DIM:]
    assert torch.all(i[0] == 0)
    k = 17
    with torch.no_grad():
        f = model.physics(X[:, k - 1], U[:, k - 1], W[:, k - 1])[0]
    want = ((X[0, k, :6] - X[0, k - 1, :6]) / model.cfg.dt - f) / model.scaler.xdot_scale[:6]
    assert torch.allclose(i[k], want, rtol=1e-12, atol=1e-12)
    # a checkpoint carries the flag and rebuilds the same model
    out = write_checkpoint(model, tmp_path / "m", build_card(model, "m", rec, {}), eps[2:])
    back, card = load_checkpoint(out)
    assert card["architecture"]["innovation"] is True and back.cfg.innovation
    with torch.no_grad():
        a, b = model(X, U, W)["mean"], back.double()(X, U, W)["mean"]
    assert torch.allclose(a, b, rtol=1e-6, atol=1e-9)  # the file holds F32
    # variants without a GRU residual and a prior are refused before training
    for v in ("e1", "e2", "e6"):
        with pytest.raises(TrainError, match="innovation inputs need"):
            train_model(v, "ci", groups, log=lambda s: None, innovation=True)


def test_extrapolation_baseline_script_prints_persistence_extrapolation_and_the_model(ci_data, ci_model, capsys):
    import numpy as np

    from ustar_train.errors import UserError
    from ustar_train.evaluate import read_flights

    mod = script_module("extrapolation-baseline.py")
    assert mod.main(["--data", str(ci_data), "--model", str(ci_model), "--presets", "id_val"]) == 0
    row = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| id_val ")][0]
    per, lin, held, model = (float(c) for c in row.strip("|").split("|")[2:6])
    # the two baselines by hand on the same windows
    eps, _, _ = read_flights(ci_data, "id_val")
    H = 50
    v = [e.x[:, :3] for e in eps]
    want_per = np.sqrt(np.concatenate([(a[H:] - a[H - 1:-1]) ** 2 for a in v]).mean())
    want_lin = np.sqrt(np.concatenate([(a[H:] - 2 * a[H - 1:-1] + a[H - 2:-2]) ** 2 for a in v]).mean())
    assert abs(per - want_per) <= 1e-6 and abs(lin - want_lin) <= 1e-6, row
    # the held prior: v_t + dt (f(x_t) + (v_t - v_{t-1}) / dt - f(x_{t-1})), the model's learned scales
    m = load_checkpoint(ci_model)[0].double()
    sq = []
    for e in eps:
        with torch.no_grad():
            f = m.physics(*(torch.as_tensor(a) for a in (e.x, e.u, e.w)))[:, :3].numpy()
        a = e.x[:, :3]
        pred = a[H - 1:-1] + m.cfg.dt * (f[H - 1:-1] - f[H - 2:-2]) + (a[H - 1:-1] - a[H - 2:-2])
        sq.append((a[H:] - pred) ** 2)
    assert abs(held - np.sqrt(np.concatenate(sq).mean())) <= 1e-6, row
    assert model > 0
    with pytest.raises(UserError, match="no nonexistent flights"):
        mod.main(["--data", str(ci_data), "--presets", "nonexistent"])


def test_innovation_is_hidden_where_a_sample_is_not_recorded():
    import numpy as np

    from ustar_train.model import FEAT_DIM, build_model
    from ustar_train.train import innovation_mask

    model = build_model("e5", innovation=True).double()
    eps = synth.make_episodes(1, 120, "id_train", seed=23)
    H = model.cfg.history
    X, U, W = (torch.as_tensor(a[None, 10:10 + H]) for a in (eps[0].x, eps[0].u, eps[0].w))
    m = torch.ones(1, H, dtype=torch.float64)
    m[:, H - 3:] = 0  # the last three samples are predictions
    full = model.innovation(X, U, W)
    part = model.innovation(X, U, W, m)
    assert torch.equal(part[:, :H - 3], full[:, :H - 3]) and torch.all(part[:, H - 3:] == 0)
    assert torch.any(full[:, H - 3:] != 0)
    assert torch.equal(model.features(X, U, W, m)[..., 2 * FEAT_DIM:], part)
    # a rollout's window at step k hides its last k samples; none without innovation inputs
    assert torch.equal(model.rollout_measured(2, 3), torch.cat([torch.ones(2, H - 3), torch.zeros(2, 3)], 1).double())
    assert model.rollout_measured(2, 0) is None and build_model("e5").rollout_measured(2, 3) is None
    # the training mask: warm starts whole; of the rest a third whole, a third empty, a third cut
    rng = np.random.default_rng(0)
    mk = innovation_mask(3000, H, 64, rng)
    assert mk.shape == (3000, H) and np.all(mk[:64] == 1)
    kept = mk[64:].sum(1)
    for share in (np.mean(kept == H), np.mean(kept == 0), np.mean((kept > 0) & (kept < H))):
        assert 0.28 < share < 0.39, share
    assert np.all(np.diff(mk, axis=1) <= 0)  # a recorded prefix, then hidden samples


def test_held_innovation_moves_the_step_by_dt_gain_innovation_and_survives_export(tmp_path, ci_data, capsys):
    from ustar_train.export import build_card, load_checkpoint, model_card_markdown, write_checkpoint
    from ustar_train.model import build_model

    eps = synth.make_episodes(2, 160, "id_train", seed=31) + synth.make_episodes(1, 160, "id_val", seed=32, first_id=2)
    groups = {"id_train": eps[:2], "id_val": eps[2:]}
    torch.set_num_threads(1)
    model, rec = train_model("e5", "ci", groups, seed=6, log=lambda s: None, innovation=True, innovation_hold=True)
    assert model.cfg.architecture()["innovation_hold"] is True and rec["innovation_hold"] is True
    assert "innovation_hold" not in build_model("e5", innovation=True).cfg.architecture()
    model = model.double()
    with torch.no_grad():
        model.innovation_gain.copy_(torch.tensor([0.5, 1.0, 1.5, 0.8, 1.2, 0.9]))
    ep, H, dt = eps[0], model.cfg.history, model.cfg.dt
    X, U, W = (torch.as_tensor(a[None, 40:40 + H]) for a in (ep.x, ep.u, ep.w))
    with torch.no_grad():
        out = model(X, U, W)
        f = model.physics(X[:, -2], U[:, -2], W[:, -2])[0]
        want = model.innovation_gain * ((X[0, -1, :6] - X[0, -2, :6]) / dt - f)
        assert torch.allclose(out["hold"][0], want, rtol=1e-12, atol=1e-12)
        # Euler: the hold moves the mean by dt * hold on the dynamic states, nothing else
        g = model.innovation_gain.clone()
        model.innovation_gain.zero_()
        base = model(X, U, W)
        model.innovation_gain.copy_(g)
        d = out["mean"][0] - base["mean"][0]
        assert torch.allclose(d[:6], dt * want, rtol=1e-9, atol=1e-12) and torch.all(d[6:] == 0)
        # no hold once the last sample is a prediction
        m = torch.ones(1, H, dtype=torch.float64)
        m[:, -1] = 0
        assert torch.all(model(X, U, W, measured=m)["hold"] == 0)
    out_dir = write_checkpoint(model, tmp_path / "m", build_card(model, "m", rec, {}), eps[2:])
    back, card = load_checkpoint(out_dir)
    assert card["architecture"]["innovation_hold"] is True and back.cfg.innovation_hold
    text = model_card_markdown(card)
    assert "--innovation-hold" in text and "learned gain" in text
    with torch.no_grad():
        assert torch.allclose(back.double()(X, U, W)["mean"], out["mean"], rtol=1e-6, atol=1e-9)
    with pytest.raises(TrainError, match="innovation_hold needs innovation"):
        train_model("e5", "ci", groups, log=lambda s: None, innovation_hold=True)
    # extrapolation-baseline's last column: the same checkpoint with its gain zeroed
    import numpy as np

    from ustar_train.evaluate import one_step_predictions, read_flights

    mod = script_module("extrapolation-baseline.py")
    capsys.readouterr()
    assert mod.main(["--data", str(ci_data), "--model", str(out_dir), "--presets", "id_val"]) == 0
    out = capsys.readouterr().out
    assert "model, hold gain 0" in out
    row = [r for r in out.splitlines() if r.startswith("| id_val ")][0]
    got_on, got_off = (float(c) for c in row.strip("|").split("|")[5:7])
    flights, _, _ = read_flights(ci_data, "id_val")
    back = back.double().eval()
    g_file = back.innovation_gain.detach().clone()
    sq_on, sq_off = [], []
    for e in flights:
        with torch.no_grad():
            sq_on.append((one_step_predictions(back, e)["mean"][:, :3] - e.x[H:, :3]) ** 2)
            back.innovation_gain.zero_()
            sq_off.append((one_step_predictions(back, e)["mean"][:, :3] - e.x[H:, :3]) ** 2)
            back.innovation_gain.copy_(g_file)
    want_on, want_off = (float(np.sqrt(np.concatenate(s).mean())) for s in (sq_on, sq_off))
    assert abs(got_on - want_on) <= 1e-6 and abs(got_off - want_off) <= 1e-6, row
    assert abs(got_on - got_off) > 1e-6, row  # the gain moves the figure


def test_innovation_context_is_carried_by_predictions_and_survives_export(tmp_path, ci_data, capsys):
    from ustar_train.export import build_card, model_card_markdown, write_checkpoint
    from ustar_train.model import FEAT_DIM, build_model

    eps = synth.make_episodes(2, 160, "id_train", seed=41) + synth.make_episodes(1, 160, "id_val", seed=42, first_id=2)
    groups = {"id_train": eps[:2], "id_val": eps[2:]}
    torch.set_num_threads(1)
    model, rec = train_model("e5", "ci", groups, seed=7, log=lambda s: None, innovation=True,
                             innovation_hold=True, innovation_context=True)
    assert model.cfg.architecture()["innovation_context"] is True and rec["innovation_context"] is True
    assert "innovation_context" not in build_model("e5", innovation=True).cfg.architecture()
    model = model.double().eval()
    ep, H = eps[0], model.cfg.history
    X, U, W = (torch.as_tensor(a[None, :H + 6]) for a in (ep.x, ep.u, ep.w))
    with torch.no_grad():
        full = model.innovation(X[:, :H], U[:, :H], W[:, :H])
        ctx = model.warm_context(X[:, :H], U[:, :H], W[:, :H])
        assert torch.allclose(ctx, full[:, 1:].mean(1), rtol=0, atol=0)
        # the training rule: hidden steps carry the mean of the window's measured ones ...
        m = torch.ones(1, H, dtype=torch.float64)
        m[:, 30:] = 0
        got = model.innovation(X[:, :H], U[:, :H], W[:, :H], m)
        assert torch.allclose(got[0, 1:30], full[0, 1:30]) and torch.allclose(
            got[0, 30:], full[0, 1:30].mean(0).expand(H - 30, -1), rtol=1e-12, atol=1e-15)
        # ... or of all of them where none is measured; a given context wins
        none = torch.zeros(1, H, dtype=torch.float64)
        assert torch.allclose(model.innovation(X[:, :H], U[:, :H], W[:, :H], none)[0, 1:],
                              full[0, 1:].mean(0).expand(H - 1, -1), rtol=1e-12, atol=1e-15)
        c = torch.full((1, 6), 0.25, dtype=torch.float64)
        assert torch.all(model.innovation(X[:, :H], U[:, :H], W[:, :H], none, c)[0, 1:] == 0.25)
        # the rollout: every step after the first carries the warm context, in the
        # features and (with the hold) in the derivative
        pred, _ = model.rollout(X[:, :H], U, W, 4)
        buf = torch.cat([X[:, :H], pred[:, :2]], 1)
        mk = model.rollout_measured(1, 2)
        out = model(buf[:, 2:2 + H], U[:, 2:2 + H], W[:, 2:2 + H], measured=mk, context=ctx)
        assert torch.allclose(out["mean"], pred[:, 2], rtol=1e-12, atol=1e-12)
        g = model.features(buf[:, 2:2 + H], U[:, 2:2 + H], W[:, 2:2 + H], mk, ctx)
        assert torch.allclose(g[0, -2:, 2 * FEAT_DIM:], ctx.expand(2, -1), rtol=0, atol=0)
        want = model.innovation_gain * ctx[0] * model.scaler.xdot_scale[:6]
        assert torch.allclose(out["hold"][0], want, rtol=1e-12, atol=1e-15)
        # without the context the same weights roll out otherwise
        model.cfg.innovation_context = False
        other, _ = model.rollout(X[:, :H], U, W, 4)
        model.cfg.innovation_context = True
        assert torch.equal(other[:, 0], pred[:, 0]) and not torch.allclose(other[:, 1:], pred[:, 1:])
    out_dir = write_checkpoint(model, tmp_path / "m", build_card(model, "m", rec, {}), eps[2:])
    back, card = load_checkpoint(out_dir)
    assert card["architecture"]["innovation_context"] is True and back.cfg.innovation_context
    assert "--innovation-context" in model_card_markdown(card)
    with torch.no_grad():
        again, _ = back.double().rollout(X[:, :H], U, W, 4)
    assert torch.allclose(again, pred, rtol=1e-6, atol=1e-9)
    with pytest.raises(TrainError, match="innovation_context needs innovation"):
        train_model("e5", "ci", groups, log=lambda s: None, innovation_context=True)
    # scripts/rollout-innovation.py: the checkpoint's own rule is the warm mean, not none
    mod = script_module("rollout-innovation.py")
    capsys.readouterr()
    assert mod.main(["--data", str(ci_data), "--model", str(out_dir), "--presets", "id_val"]) == 0
    row = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| id_val ")][0]
    own, none, warm, measured = (float(c) for c in row.strip("|").split("|")[2:6])
    assert own == warm and own != none and measured > 0


def test_rollout_by_excitation_pools_each_profile_over_its_rollout_steps():
    mod = script_module("rollout-by-excitation.py")
    manifest = {"episodes": [{"episode_id": 1, "excitation": {"profile": "chirp"}},
                             {"episode_id": 2, "excitation": {"profile": "chirp"}},
                             {"episode_id": 3, "excitation": {"profile": "throttle_step"}}]}
    report = {"model": {"history": 50}, "flights": [
        {"name": "a#1", "episode_id": 1, "samples": 150, "rollout": {"position_rmse": 3.0}},
        {"name": "a#2", "episode_id": 2, "samples": 350, "rollout": {"position_rmse": 6.0}},
        {"name": "a#3", "episode_id": 3, "samples": 150, "rollout": {"position_rmse": 10.0}},
        {"name": "a#9", "episode_id": 9, "samples": 40, "rollout": None}]}  # too short: no rollout
    g = mod.by_profile(report, mod.profiles(manifest))
    # chirp: steps 100 and 300, sqrt((100*9 + 300*36) / 400)
    assert g["chirp"][0] == 2 and g["chirp"][1] == pytest.approx(math.sqrt((900 + 10800) / 400))
    assert g["throttle_step"] == (1, 10.0, 10000.0)
    rows = mod.table(["m"], [g])
    assert rows[2].startswith("| chirp | 2 | 5.41 |") and rows[3] == "| throttle_step | 1 | 10.00 | 46% |"
    report["flights"].append({"name": "a#7", "episode_id": 7, "samples": 150, "rollout": {"position_rmse": 1.0}})
    with pytest.raises(KeyError, match="a#7"):
        mod.by_profile(report, mod.profiles(manifest))


def test_rollout_error_script_reads_the_rollout_at_the_times_asked():
    import numpy as np

    from ustar_train.errors import UserError
    from ustar_train.model import build_model, fit_scalers

    mod = script_module("rollout-error.py")
    ep = synth.make_episodes(1, 120, "id_test", seed=3)[0]
    torch.manual_seed(0)
    model = build_model("e5", history=20)
    fit_scalers(model, [ep], 0.02)
    model = model.double().eval()
    got = mod.errors_at(model, ep.x, ep.u, ep.w, [0.4, 1.0, 2.38])
    x, u, w = (torch.as_tensor(a)[None] for a in (ep.x, ep.u, ep.w))
    with torch.no_grad():
        pred, _ = model.rollout(x[:, :20], u, w, 100)
    want = (pred[0] - x[0, 20:]).numpy()[[0, 30, 99]]  # samples 20, 50, 119
    assert got.shape == (3, 12) and np.array_equal(got, want)
    for t in (0.38, 2.4):  # inside the warm start; past the last sample
        with pytest.raises(UserError, match=f"--at {t:g} s: outside the rollout, 0.4 to 2.38 s"):
            mod.errors_at(model, ep.x, ep.u, ep.w, [t])


def test_warm_context_script_reads_the_airframe_a_warm_start_fixes():
    import numpy as np

    from ustar_train.model import build_model, fit_scalers

    mod = script_module("warm-context.py")
    # R^2: an exact line is 1, a constant is 0, a second column that explains nothing adds nothing
    x = np.arange(6.0)
    assert mod.r2(2 * x + 1, [x]) == pytest.approx(1.0)
    assert mod.r2(np.ones(6), [x]) == 0.0
    y = np.array([0.0, 1.0, 0.0, 1.0, 0.0, 1.0])
    assert mod.r2(y, [x, y]) == pytest.approx(1.0) and mod.r2(y, [x]) < 0.2
    def ep(i, m, a, d):
        return {"episode_id": i, "params": {"mass_scale": m, "aero_scale": a, "density_scale": d}}

    manifest = {"episodes": [ep(4, 1.1, 0.9, 1.0), ep(5, 1.0, 1.0, 0.95)]}
    assert mod.airframes(manifest, [5, 4]).tolist() == [[1.0, 1.0, 0.95], [1.1, 0.9, 1.0]]
    with pytest.raises(KeyError, match="episode 6"):
        mod.airframes(manifest, [6])
    # the context of each flight is the model's own warm_context over its first H samples
    eps = synth.make_episodes(2, 60, "id_test", seed=5)
    torch.manual_seed(0)
    model = build_model("e5", history=20, innovation=True, innovation_context=True)
    fit_scalers(model, eps, 0.02)
    model = model.double().eval()
    got = mod.contexts(model, eps)
    x, u, w = (torch.as_tensor(np.stack([getattr(e, k)[:20] for e in eps])) for k in ("x", "u", "w"))
    with torch.no_grad():
        want = model.warm_context(x, u, w).numpy()
    assert got.shape == (2, 6) and np.allclose(got, want, rtol=0, atol=1e-12) and np.abs(got).max() > 0
