"""The C GRU recurrence of training (gru_fused) against PyTorch's nn.GRU: value and gradients."""

import math

import pytest
import torch
from torch import nn

from ustar_train import gru_fused
from ustar_train.model import build_model

needs_kernel = pytest.mark.skipif(gru_fused._load() is None, reason=f"no C kernel: {gru_fused.unavailable_reason}")


def _grads(f, gru, g, w):
    g = g.detach().clone().requires_grad_(True)
    gru.zero_grad()
    out = f(gru, g)
    (out * w).sum().backward()
    return out.detach(), [g.grad.clone()] + [p.grad.clone() for p in gru.parameters()]


@needs_kernel
@pytest.mark.parametrize("batch, steps, hidden", [(1, 1, 64), (7, 50, 64), (64, 13, 128)])
def test_fused_gru_matches_nn_gru_value_and_every_gradient(batch, steps, hidden):
    torch.manual_seed(batch * 1000 + steps)
    gru = nn.GRU(38, hidden, batch_first=True)
    with torch.no_grad():  # a larger input scale drives the gates into saturation too
        g = 3.0 * torch.randn(batch, steps, 38)
    w = torch.randn(batch, hidden)

    def ref(m, x):
        return m(x)[1][-1]

    with torch.enable_grad():
        assert gru_fused.applies(gru, g)
    v0, g0 = _grads(ref, gru, g, w)
    v1, g1 = _grads(gru_fused.gru_last, gru, g, w)
    assert torch.allclose(v1, v0, rtol=0, atol=2e-6)
    names = ["input"] + [n for n, _ in gru.named_parameters()]
    for name, a, b in zip(names, g1, g0, strict=True):
        scale = b.abs().max().item()
        assert (a - b).abs().max().item() <= 2e-6 * max(scale, 1.0), name


@needs_kernel
def test_kernel_tanh_relative_error_below_4e_7():
    # the kernel's sigmoid at large |x| exercises exp over the whole clamp range
    gru = nn.GRU(1, 64, batch_first=True)
    with torch.no_grad():
        for p in gru.parameters():
            p.zero_()
        b_n = torch.linspace(-9.0, 9.0, 64)
        gru.bias_ih_l0[128:].copy_(b_n)  # n gate pre-activation
    g = torch.zeros(1, 1, 1, requires_grad=True)
    h = gru_fused.gru_last(gru, g)  # h_1 = (1 - 1/2) tanh(b_n)
    expect = 0.5 * torch.tanh(b_n.double())
    rel = ((h.double()[0] - expect).abs() / expect.abs().clamp(min=1e-30)).max().item()
    assert rel < 4e-7, rel


def test_inference_and_float64_run_nn_gru_itself():
    gru = nn.GRU(38, 64, batch_first=True)
    g = torch.randn(2, 5, 38)
    with torch.no_grad():
        assert not gru_fused.applies(gru, g)
        assert torch.equal(gru_fused.gru_last(gru, g), gru(g)[1][-1])
    g64 = g.double()
    gru64 = gru.double()
    assert not gru_fused.applies(gru64, g64)
    assert not gru_fused.applies(nn.GRU(38, 48, batch_first=True), g)  # hidden not a multiple of 64


@needs_kernel
def test_model_training_step_matches_with_and_without_kernel(monkeypatch):
    """E5's one-step loss gradient through the whole model agrees with the nn.GRU path."""
    torch.manual_seed(3)
    m = build_model("e5")
    xw = torch.randn(16, m.cfg.history, 12) * 0.1
    uw = torch.rand(16, m.cfg.history, 4)
    ww = torch.randn(16, m.cfg.history, 3)

    def grads(enabled):
        monkeypatch.setattr(gru_fused, "_lib", gru_fused._lib if enabled else None)
        monkeypatch.setattr(gru_fused, "_tried", True)
        m.zero_grad()
        out = m(xw, uw, ww)
        (out["mean"].square().sum() + out["logvar"].sum()).backward()
        return {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}

    lib = gru_fused._lib
    a = grads(True)
    monkeypatch.setattr(gru_fused, "_lib", lib)
    b = grads(False)
    assert a.keys() == b.keys() and "encoder.weight_hh_l0" in a
    for n in a:
        s = b[n].abs().max().item()
        assert (a[n] - b[n]).abs().max().item() <= 1e-5 * max(s, 1e-3) + 1e-9, n
    assert math.isfinite(sum(v.abs().sum().item() for v in a.values()))
