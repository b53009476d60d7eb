"""Small synthetic episodes for the model and training tests (no JSBSim data needed).

The flights integrate the nominal compact 6DoF prior (all scales 1) with RK4 at
dt = 0.02 s from a near-trim state at 50 m/s, with seeded sinusoidal control excitation and
an Ornstein-Uhlenbeck wind. They exercise every code path; they are not c172x data.
"""

from __future__ import annotations

import numpy as np
import torch

from ustar_train.angles import wrap_np
from ustar_train.episodes import DT, Episode
from ustar_train.physics import Physics, h_kin
from ustar_train.physics_params import nominal_parameters


def make_episodes(n: int, samples: int, split: str, seed: int, first_id: int = 0) -> list[Episode]:
    """`n` seeded synthetic episodes of `samples` rows labelled `split`."""
    rng = np.random.default_rng(seed)
    phys = Physics(nominal_parameters()[0]).double()
    out = []
    for i in range(n):
        x = np.zeros(12)
        x[0] = 50.0 + rng.normal(0, 0.5)
        x[2] = 1.05 + rng.normal(0, 0.02)
        x[7] = 0.021 + rng.normal(0, 0.004)
        x[8] = rng.normal(0, 0.01)
        x[11] = -1000.0
        t = np.arange(samples) * DT
        f = rng.uniform(0.2, 0.8, 4)
        ph = rng.uniform(0, 2 * np.pi, 4)
        amp = np.array([0.02, 0.02, 0.02, 0.02])
        u = np.stack([0.121, 0.0, 0.0, 0.73] + np.zeros(4), 0) + amp * np.sin(2 * np.pi * f * t[:, None] + ph)
        w = np.zeros((samples, 3))
        for k in range(1, samples):
            w[k] = w[k - 1] - DT / 5.0 * w[k - 1] + 0.3 * np.sqrt(2 * DT / 5.0) * rng.normal(size=3)
        xs = np.zeros((samples, 12))
        xs[0] = x

        def F(s, uk, wk):
            st = torch.as_tensor(s)[None]
            d = phys(st, torch.as_tensor(uk)[None], torch.as_tensor(wk)[None])
            return torch.cat([d, h_kin(st)], -1)[0].numpy()

        with torch.no_grad():
            for k in range(samples - 1):
                s = xs[k]
                k1 = F(s, u[k], w[k])
                k2 = F(s + DT / 2 * k1, u[k], w[k])
                k3 = F(s + DT / 2 * k2, u[k], w[k])
                k4 = F(s + DT * k3, u[k], w[k])
                nxt = s + DT * (k1 + 2 * k2 + 2 * k3 + k4) / 6
                nxt[6] = wrap_np(nxt[6])
                nxt[8] = wrap_np(nxt[8])
                xs[k + 1] = nxt
        y = xs + rng.normal(0, 0.01, xs.shape)
        out.append(Episode(id=first_id + i, split=split, t=t, u=u, w=w, obs_mask=np.ones(samples, np.int8), x=xs, y=y))
    return out


def make_dataset(directory, samples: int = 400, seed: int = 7) -> None:
    """Write id_train (4), id_val (2), id_test (2), ood_wind (1) synthetic episodes to a folder."""
    from pathlib import Path

    from ustar_train.episodes import write_episodes

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    nid = 0
    for split, n in (("id_train", 4), ("id_val", 2), ("id_test", 2), ("ood_wind", 1)):
        eps = make_episodes(n, samples, split, seed + nid, first_id=nid)
        write_episodes(d / f"{split}.csv", eps)
        nid += n
