"""Angle wrapping, one place for the whole training path.

`wrap` (torch) and `wrap_np` (NumPy) are the rule of docs/checkpoint-format.md and
docs/metrics.md, `wrap(a) = atan2(sin a, cos a)`, used by the model, the losses, the
reference derivatives and the metrics; the Rust predictor and replay use the same formula.

`wrap_pi` is the data generator's rule for stored angles (docs/data-format.md: phi and psi
in (-pi, pi]): a modulo that maps -pi to pi exactly. It agrees with `wrap` up to rounding
but not bit for bit, so the generator keeps it and the episode files stay byte-identical.
"""

from __future__ import annotations

import math

import numpy as np


def wrap(a):
    """Wrap a torch tensor of angles to (-pi, pi] as atan2(sin a, cos a)."""
    # Tensor methods, so that this module needs no torch import (the generator imports it).
    return a.sin().atan2(a.cos())


def wrap_np(a: np.ndarray) -> np.ndarray:
    """NumPy form of `wrap`: atan2(sin a, cos a)."""
    return np.arctan2(np.sin(a), np.cos(a))


def wrap_pi(a) -> np.ndarray:
    """The generator's wrap of stored angles to (-pi, pi]: modulo 2 pi, -pi mapped to pi."""
    a = np.asarray(a, dtype=np.float64)
    w = np.mod(a + math.pi, 2.0 * math.pi) - math.pi
    return np.where(w == -math.pi, math.pi, w)
