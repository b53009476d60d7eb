"""The Fourier neural operator (FNO) temporal encoder of the operator variants E6-E8.

Paper §3.2 replaces the GRU encoder E_psi by "a Fourier neural operator ... [that
parameterises] integral kernels in Fourier space" (Li et al., ICLR 2021) and leaves the
architecture open; PROTOCOL.md lists what we chose and why. The forward pass, written out
in docs/checkpoint-format.md §3b and implemented in Rust by src/model/fno.rs:

    v_k     = lift(g_k)                                  g_k = [z_k, dz_k], k = 0..T-1 (T = H)
    V_m     = sum_k v_k exp(-2 pi i m k / T)             m = 0..M-1 (the kept modes)
    Y_m[o]  = sum_c V_m[c] W_m[c, o]                     W = weight_re + i weight_im
    s_k     = (1/T) (Re Y_0 + 2 sum_{m>=1} Re(Y_m exp(2 pi i m k / T)))   (irfft of the kept modes)
    v_k     = act(s_k + pointwise(v_k))                  act = GELU (tanh form), not after the last layer
    e       = proj(v_{T-1})                              the embedding the heads read

The DFT over the window's T = 50 steps is done with explicit cosine/sine matrices
restricted to the M kept modes (exactly the rfft/irfft pair with the other bins zero), so
the Rust side has no FFT to match. There is no padding: the window is not periodic, and the
pointwise path carries what the truncated spectrum cannot.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def gelu_tanh(x: torch.Tensor) -> torch.Tensor:
    """GELU in its tanh form, 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))."""
    return torch.nn.functional.gelu(x, approximate="tanh")


class SpectralConv(nn.Module):
    """Per-mode complex channel mixing: `weight_re`, `weight_im` of shape [modes, width, width] (mode, in, out)."""

    def __init__(self, width: int, modes: int):
        super().__init__()
        scale = 1.0 / (width * width)  # Li et al.'s initialisation: uniform [0, 1/(in*out))
        self.weight_re = nn.Parameter(scale * torch.rand(modes, width, width))
        self.weight_im = nn.Parameter(scale * torch.rand(modes, width, width))


class FNOEncoder(nn.Module):
    """FNO over a window of features g [B, T, n_in] -> embedding [B, n_out] (see the module doc)."""

    def __init__(self, history: int, n_in: int, width: int, modes: int, layers: int, n_out: int):
        super().__init__()
        if not 1 <= modes <= (history - 1) // 2:
            raise ValueError(f"fno_modes must be in 1..{(history - 1) // 2} for a {history}-step window, got {modes}")
        if layers < 1 or width < 1:
            raise ValueError(f"fno_layers and fno_width must be >= 1, got {layers}, {width}")
        self.lift = nn.Linear(n_in, width)
        self.spectral = nn.ModuleList([SpectralConv(width, modes) for _ in range(layers)])
        self.pointwise = nn.ModuleList([nn.Linear(width, width) for _ in range(layers)])
        self.proj = nn.Linear(width, n_out)
        k = torch.arange(history, dtype=torch.float64)
        m = torch.arange(modes, dtype=torch.float64)
        ang = 2 * math.pi * torch.outer(k, m) / history  # [T, M]
        amp = (1.0 + (m > 0).to(torch.float64)) / history  # irfft weights of the kept bins: 1/T, 2/T, ...
        # Not buffers: they follow from history and modes, and must stay float64 when the
        # module is cast (export rounds a copy to float32 with `.float()` before `.double()`).
        self._dft64 = (torch.cos(ang), torch.sin(ang), (torch.cos(ang) * amp).T.contiguous(),
                       (torch.sin(ang) * amp).T.contiguous())
        self._dft_cache: dict = {}

    def dft(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, ...]:
        """(cos [T, M], sin [T, M], inverse cos [M, T], inverse sin [M, T]) in `dtype` on `device`."""
        key = (dtype, device)
        if key not in self._dft_cache:
            self._dft_cache[key] = tuple(a.to(device=device, dtype=dtype) for a in self._dft64)
        return self._dft_cache[key]

    def _spectral(self, v: torch.Tensor, layer: SpectralConv) -> torch.Tensor:
        c, s, ic, is_ = self.dft(v.dtype, v.device)
        xr = torch.einsum("btc,tm->bmc", v, c)
        xi = -torch.einsum("btc,tm->bmc", v, s)
        wr, wi = layer.weight_re, layer.weight_im
        yr = torch.einsum("bmc,mco->bmo", xr, wr) - torch.einsum("bmc,mco->bmo", xi, wi)
        yi = torch.einsum("bmc,mco->bmo", xr, wi) + torch.einsum("bmc,mco->bmo", xi, wr)
        return torch.einsum("bmo,mt->bto", yr, ic) - torch.einsum("bmo,mt->bto", yi, is_)

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        """Embedding [B, n_out] of window features g [B, T, n_in]."""
        v = self.lift(g)
        n = len(self.spectral)
        for i, (sp, pw) in enumerate(zip(self.spectral, self.pointwise, strict=True)):
            v = self._spectral(v, sp) + pw(v)
            if i < n - 1:
                v = gelu_tanh(v)
        return self.proj(v[:, -1])
