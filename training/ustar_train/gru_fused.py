"""The GRU recurrence of training as one C call per pass (gru_fused.c), instead of PyTorch's
per-step autograd graph.

PyTorch's CPU GRU under autograd records about 20 nodes per time step; a training batch runs
eight 50-step recurrences forward and backward, so per-operation overhead, not arithmetic,
is what it costs (PROTOCOL.md "Training speed"). `gru_last(gru, g)` returns the last hidden
state of `nn.GRU` `gru` over `g` [B, T, I] (h_0 = 0): the input projection stays a PyTorch
product (autograd as usual), the recurrence and its backward through time run in C on one
thread, and dW_hh, db_hh are one product over all steps. Same arithmetic as PyTorch's GRU up to
float32 rounding and the kernel's exp (relative error below 2e-7).

Used only where it applies: float32 CPU tensors with gradients enabled, one layer,
hidden size a multiple of 64, and a C compiler found (`$CC`, else `cc`). Everything else
(inference, float64, the golden exports) runs `nn.GRU` itself. The shared library is
compiled once per source, compiler and CPU into `$USTAR_KERNEL_CACHE` (default
`$XDG_CACHE_HOME/ustar-train`, else `~/.cache/ustar-train`), written then renamed;
`USTAR_FUSED_GRU=0` turns the kernel off.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from torch import nn

_SRC = Path(__file__).with_name("gru_fused.c")
_BLK = 64
_lib: ctypes.CDLL | None = None
_tried = False
#: why the kernel is not in use (None while it is, or before the first call)
unavailable_reason: str | None = None


def _cache_dir() -> Path:
    if os.environ.get("USTAR_KERNEL_CACHE"):
        return Path(os.environ["USTAR_KERNEL_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ustar-train"


def _cpu_key() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return os.uname().machine


def _load() -> ctypes.CDLL | None:
    """Compile (once) and load the kernel; None, with `unavailable_reason` set, when it cannot."""
    global _lib, _tried, unavailable_reason
    if _tried:
        return _lib
    _tried = True
    if os.environ.get("USTAR_FUSED_GRU", "1") == "0":
        unavailable_reason = "USTAR_FUSED_GRU=0"
        return None
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        unavailable_reason = "no C compiler (cc, gcc, $CC)"
        return None
    base = ["-O3", "-march=native", "-fno-math-errno", "-shared", "-fPIC"]
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
        key = hashlib.sha256("\n".join([_SRC.read_text(), cc, version, _cpu_key()]).encode()).hexdigest()[:16]
        so = _cache_dir() / f"gru_fused-{key}.so"
        if not so.exists():
            so.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=so.parent)
            os.close(fd)
            # 512-bit vectors where the CPU has them (x86 only: elsewhere the plain flags)
            for flags in ([*base, "-mprefer-vector-width=512"], base):
                r = subprocess.run([cc, *flags, "-o", tmp, str(_SRC)], capture_output=True, text=True, timeout=120)
                if r.returncode == 0:
                    break
            if r.returncode != 0:
                os.unlink(tmp)
                unavailable_reason = f"{cc} failed on {_SRC.name}: {r.stderr.strip()[:300]}"
                return None
            os.replace(tmp, so)
        lib = ctypes.CDLL(str(so))
    except (OSError, subprocess.SubprocessError) as e:
        unavailable_reason = f"kernel not built: {e}"
        return None
    f = ctypes.c_int
    p = ctypes.c_void_p
    lib.ustar_gru_forward.argtypes = [f, f, f, p, p, p, p, p, p]
    lib.ustar_gru_backward.argtypes = [f, f, f, p, p, p, p, p, p, p]
    lib.ustar_gru_forward.restype = lib.ustar_gru_backward.restype = f
    _lib = lib
    return lib


def _ptr(t: torch.Tensor) -> int:
    return t.data_ptr()


class _Recurrence(torch.autograd.Function):
    """h_T from gi [B, T, 3H] (= W_ih x + b_ih), W_hh [3H, H], b_hh [3H]."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, whh: torch.Tensor, bhh: torch.Tensor) -> torch.Tensor:
        lib = _lib
        gi = gi.contiguous()
        whh = whh.detach().contiguous()
        B, T, G = gi.shape
        H = G // 3
        whh_t = whh.t().contiguous()
        hs = torch.empty(T + 1, B, H)
        gates = torch.empty(T, B, 4 * H)
        scratch = torch.empty(B, G)
        rc = lib.ustar_gru_forward(B, T, H, _ptr(gi), _ptr(whh_t), _ptr(bhh.detach().contiguous()), _ptr(hs),
                                   _ptr(gates), _ptr(scratch))
        if rc != 0:
            raise RuntimeError(f"gru_fused forward: hidden size {H} is not a multiple of {_BLK}")
        ctx.save_for_backward(whh, hs, gates)
        return hs[T].clone()

    @staticmethod
    def backward(ctx, dh_last: torch.Tensor):
        whh, hs, gates = ctx.saved_tensors
        T1, B, H = hs.shape
        T = T1 - 1
        dgi = torch.empty(B, T, 3 * H)
        dgh = torch.empty(T, B, 3 * H)
        scratch = torch.empty(B, H)
        rc = _lib.ustar_gru_backward(B, T, H, _ptr(whh), _ptr(hs), _ptr(gates), _ptr(dh_last.contiguous()),
                                     _ptr(dgi), _ptr(dgh), _ptr(scratch))
        if rc != 0:
            raise RuntimeError(f"gru_fused backward: hidden size {H} is not a multiple of {_BLK}")
        flat = dgh.reshape(T * B, 3 * H)
        dwhh = flat.t() @ hs[:T].reshape(T * B, H)
        return dgi, dwhh, flat.sum(0)


def applies(gru: nn.GRU, g: torch.Tensor) -> bool:
    """Whether `gru_last` runs the C kernel for this call (else it runs `gru` itself)."""
    return (torch.is_grad_enabled() and g.dtype == torch.float32 and g.device.type == "cpu"
            and gru.num_layers == 1 and not gru.bidirectional and gru.bias and gru.batch_first
            and gru.hidden_size % _BLK == 0 and _load() is not None)


@torch.compiler.disable
def gru_last(gru: nn.GRU, g: torch.Tensor) -> torch.Tensor:
    """The last hidden state [B, H] of `gru` over `g` [B, T, I] from h_0 = 0.

    Never traced by `torch.compile` (the C call writes through data pointers, which a traced
    graph's placeholder tensors do not have): a compiled model runs it eagerly.
    """
    if not applies(gru, g):
        _, h = gru(g)
        return h[-1]
    gi = torch.nn.functional.linear(g, gru.weight_ih_l0, gru.bias_ih_l0)
    return _Recurrence.apply(gi, gru.weight_hh_l0, gru.bias_hh_l0)


def describe() -> str:
    """One line for training logs: whether the C kernel is in use."""
    if _load() is not None:
        return "GRU recurrence: C kernel (gru_fused.c)"
    return f"GRU recurrence: PyTorch ({unavailable_reason})"


if __name__ == "__main__":  # pragma: no cover - manual check
    print(describe(), file=sys.stderr)
