"""Model unit tests: gate floor, tau init, hard kinematics, yaw wrap, Euler vs RK4, NLL."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import synth
from ustar_train.losses import gaussian_nll
from ustar_train.metrics import Uncertainty, t_quantile, z_value
from ustar_train.model import build_model, fit_scalers
from ustar_train.physics import h_kin


@pytest.fixture(scope="module")
def episodes():
    return synth.make_episodes(2, 200, "id_train", seed=3)


def _windows(episodes, n=32, H=50):
    xs, us, ws = [], [], []
    for ep in episodes:
        for t in np.linspace(H - 1, len(ep) - 2, n // len(episodes)).astype(int):
            xs.append(ep.x[t - H + 1:t + 1])
            us.append(ep.u[t - H + 1:t + 1])
            ws.append(ep.w[t - H + 1:t + 1])
    def f(a):
        return torch.as_tensor(np.stack(a), dtype=torch.float64)

    return f(xs), f(us), f(ws)


def _model(variant, episodes, **kw):
    torch.manual_seed(0)
    m = build_model(variant, **kw)
    fit_scalers(m, episodes, 0.02)
    return m.double()


def test_gate_never_below_floor(episodes):
    m = _model("e5", episodes)
    xw, uw, ww = _windows(episodes)
    with torch.no_grad():
        m.gate_head[2].bias.fill_(-60.0)  # sigmoid ~ 1e-26, far below the floor
        out = m(xw, uw, ww)
    assert torch.all(out["gate"] >= m.cfg.gate_floor)
    assert torch.allclose(out["gate"], torch.full_like(out["gate"], m.cfg.gate_floor))
    with torch.no_grad():
        m.gate_head[2].bias.fill_(0.0)
        out = m(xw, uw, ww)
    assert torch.all(out["gate"] >= m.cfg.gate_floor) and torch.all(out["gate"] < 1)


def test_tau_starts_at_0_35(episodes):
    for v in ("e3", "e4", "e5"):
        m = build_model(v)
        assert abs(float(m.tau().detach()) - 0.35) < 1e-7


@pytest.mark.parametrize("variant", ["e1", "e2", "e3", "e5"])
def test_fused_kinematic_derivative_is_h_kin(episodes, variant):
    m = _model(variant, episodes)
    xw, uw, ww = _windows(episodes)
    with torch.no_grad():
        out = m(xw, uw, ww)
    assert torch.equal(out["xdot"][:, 6:], h_kin(xw[:, -1]))


def test_h_kin_matches_rotation():
    x = torch.zeros(1, 12, dtype=torch.float64)
    x[0, 0] = 10.0
    x[0, 8] = math.pi / 2  # heading east: body forward velocity goes to +pe
    k = h_kin(x)[0]
    assert abs(float(k[3])) < 1e-12 and abs(float(k[4]) - 10.0) < 1e-12 and abs(float(k[5])) < 1e-12


def test_yaw_stays_wrapped(episodes):
    m = _model("e5", episodes)
    xw, uw, ww = _windows(episodes, n=8)
    xw = xw.clone()
    xw[..., 8] = math.pi - 0.001  # heading just below +pi
    xw[..., 5] = 2.0  # strong right yaw rate: psi crosses +pi within one step
    with torch.no_grad():
        out = m(xw, uw, ww)
        assert torch.all(out["mean"][:, 8] <= math.pi) and torch.all(out["mean"][:, 8] > -math.pi)
        assert torch.all(out["mean"][:, 8] < 0)  # it wrapped to the negative side
        u = torch.cat([uw, uw[:, :30]], 1)
        w = torch.cat([ww, ww[:, :30]], 1)
        pred, _ = m.rollout(xw, u, w, 30)
    psi = pred[..., 8]
    phi = pred[..., 6]
    assert torch.all(psi <= math.pi) and torch.all(psi > -math.pi)
    assert torch.all(phi <= math.pi) and torch.all(phi > -math.pi)


def test_euler_and_rk4_agree_at_dt_002(episodes):
    me = _model("e5", episodes)
    mr = _model("e5", episodes, integrator="rk4")
    mr.load_state_dict(me.state_dict())
    xw, uw, ww = _windows(episodes)
    with torch.no_grad():
        a, b = me(xw, uw, ww), mr(xw, uw, ww)
    step = (a["mean"] - xw[:, -1]).abs()
    diff = (a["mean"] - b["mean"]).abs()
    # the RK4 correction is a small fraction of the one-step increment in every state group
    for idx in ([0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]):
        assert float(diff[:, idx].max()) <= 0.05 * float(step[:, idx].max()), idx
    assert float(diff.max()) > 0  # they are really different integrators


def test_nll_matches_formula():
    g = torch.Generator().manual_seed(1)
    e = torch.randn(64, 12, generator=g, dtype=torch.float64)
    s = torch.randn(64, 12, generator=g, dtype=torch.float64)
    pairs = zip(e.flatten().tolist(), s.flatten().tolist(), strict=True)
    expected = np.mean([0.5 * (ei ** 2 / math.exp(si) + si) for ei, si in pairs])
    assert abs(float(gaussian_nll(e, s)) - expected) < 1e-12
    ref = torch.nn.GaussianNLLLoss(eps=0.0)(torch.zeros_like(e), e, torch.exp(s))
    assert abs(float(gaussian_nll(e, s)) - float(ref)) < 1e-12
    rep = Uncertainty().add(e.numpy(), s.numpy()).report()
    assert abs(rep["nll"] - expected) < 1e-12
    inside = np.mean(np.abs(e.numpy()) <= 1.959963984540054 * np.exp(s.numpy() / 2))
    assert rep["picp95"] == inside


def test_quantiles():
    assert abs(z_value(0.95) - 1.959963984540054) < 1e-12
    assert abs(z_value(0.90) - 1.6448536269514722) < 1e-12
    assert abs(t_quantile(0.975, 9) - 2.2621571627409915) < 1e-9
    assert abs(t_quantile(0.975, 1) - 12.706204736174698) < 1e-7


def test_state_dict_names_follow_the_contract(episodes):
    m = _model("e5", episodes)
    names = set(m.state_dict())
    for n in ("scaler.x_mean", "scaler.xdot_scale", "encoder.weight_ih_l0", "residual_head.2.weight",
              "gate_head.0.weight", "logvar_head.2.bias", "logvar_offset", "tau_logit", "physics.log_scales"):
        assert n in names
    assert set(build_model("e2").state_dict()).isdisjoint({"tau_logit", "physics.log_scales", "gate_head.0.weight"})
    scalers = {f"scaler.{a}_{b}" for a in ("x", "u", "w", "xdot") for b in ("mean", "scale")}
    assert set(build_model("e1").state_dict()) == scalers | {"physics.log_scales"}
