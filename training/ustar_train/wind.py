"""Wind of the wider-wind presets: a drawn mean wind, Dryden turbulence and discrete gusts.

The turbulence is generated here with the Dryden spectra of MIL-F-8785C from the episode's
own seeded draws and applied as JSBSim wind, like the paper's OU wind, rather than with
JSBSim's turbulence settings: so the wind the episode records (the model's input) is exactly
the wind the aircraft flew in, and its spectrum and seed are ours (training/PROTOCOL.md).

Dryden one-sided power spectral densities, temporal frequency omega (rad/s), airspeed V,
scale length L, intensity sigma (each integrates to sigma^2 over omega in [0, inf)):
  longitudinal  Phi_u = sigma^2 (2 L / (pi V)) / (1 + (L omega / V)^2)
  lateral/vert. Phi_v = sigma^2 (L / (pi V)) (1 + 3 (L omega / V)^2) / (1 + (L omega / V)^2)^2
A white sequence is shaped in the frequency domain (amplitude sqrt(Phi pi / dt) per bin) on
four times the episode length, of which the first part is kept (no wrap-around correlation).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

TURBULENCE_PAD = 4  # the shaped sequence is this many times the episode length


def dryden_psd(omega: np.ndarray, sigma: float, length_m: float, airspeed: float, axis: str) -> np.ndarray:
    """One-sided Dryden PSD of `axis` ("u" longitudinal, "v"/"w" lateral, vertical), (m/s)^2 s/rad."""
    a = length_m * omega / airspeed
    if axis == "u":
        return sigma ** 2 * (2.0 * length_m / (math.pi * airspeed)) / (1.0 + a ** 2)
    return sigma ** 2 * (length_m / (math.pi * airspeed)) * (1.0 + 3.0 * a ** 2) / (1.0 + a ** 2) ** 2


def dryden_turbulence(normals: np.ndarray, n: int, dt: float, sigma: float, length_m: float,
                      airspeed: float) -> np.ndarray:
    """Turbulence [n, 3] in the flight-path axes (longitudinal, lateral, vertical), m/s.

    `normals` is `[TURBULENCE_PAD * n, 3]` standard normals (the episode's own draw)."""
    m = normals.shape[0]
    omega = 2.0 * math.pi * np.fft.rfftfreq(m, dt)
    out = np.empty((n, 3))
    for j, axis in enumerate("uvw"):
        amp = np.sqrt(dryden_psd(omega, sigma, length_m, airspeed, axis) * math.pi / dt)
        amp[0] = 0.0  # zero mean: the mean wind is drawn separately
        out[:, j] = np.fft.irfft(np.fft.rfft(normals[:, j]) * amp, m)[:n]
    return out


def gusts(t: np.ndarray, events: list[dict[str, Any]]) -> np.ndarray:
    """Sum of 1-cosine gusts [len(t), 3] NED, m/s: `amplitude/2 (1 - cos(2 pi (t - t0) / d))`."""
    out = np.zeros((len(t), 3))
    for g in events:
        t0, d = g["start_s"], g["duration_s"]
        on = (t >= t0) & (t <= t0 + d)
        shape = 0.5 * g["amplitude_mps"] * (1.0 - np.cos(2.0 * math.pi * (t[on] - t0) / d))
        out[on] += shape[:, None] * np.asarray(g["direction_ned"])[None, :]
    return out


def sample_dryden(dry: dict[str, Any], duration_s: float, n: int, rng: np.random.Generator) -> dict[str, Any]:
    """Every random setting of one episode's Dryden wind (JSON-ready), normals under `_turb_normals`."""
    def uni(r: list[float]) -> float:
        return float(r[0] + (r[1] - r[0]) * rng.random())

    speed, direction = uni(dry["speed_mps"]), uni(dry["direction_rad"])
    prm: dict[str, Any] = {
        "mean_ned_mps": [speed * math.cos(direction), speed * math.sin(direction), uni(dry["vertical_mean_mps"])],
        "speed_mps": speed, "direction_rad": direction,
        "sigma_mps": uni(dry["sigma_mps"]), "length_m": float(dry["length_m"]),
        "gust_rate_per_min": uni(dry["gust_rate_per_min"]),
    }
    count = int(rng.poisson(prm["gust_rate_per_min"] * duration_s / 60.0))
    events = []
    for _ in range(count):
        d = uni(dry["gust_duration_s"])
        az, el = uni([-math.pi, math.pi]), uni([-0.3, 0.3])
        events.append({"start_s": uni([0.0, max(duration_s - d, 0.0)]), "duration_s": d,
                       "amplitude_mps": uni(dry["gust_amplitude_mps"]),
                       "direction_ned": [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]})
    prm["gusts"] = events
    prm["_turb_normals"] = rng.standard_normal((TURBULENCE_PAD * n, 3))
    return prm


def dryden_wind(prm: dict[str, Any], t: np.ndarray, dt: float, airspeed: float, heading_rad: float) -> np.ndarray:
    """The episode's Dryden wind [len(t), 3] NED, m/s: mean + turbulence (flight-path axes turned
    by the base heading) + gusts."""
    n = len(t)
    turb = dryden_turbulence(prm["_turb_normals"], n, dt, prm["sigma_mps"], prm["length_m"], airspeed)
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    ned = np.empty((n, 3))
    ned[:, 0] = c * turb[:, 0] - s * turb[:, 1]
    ned[:, 1] = s * turb[:, 0] + c * turb[:, 1]
    ned[:, 2] = turb[:, 2]
    return np.asarray(prm["mean_ned_mps"])[None, :] + ned + gusts(t, prm["gusts"])
