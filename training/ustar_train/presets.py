"""The data-generation presets, as data: the paper's Table 3, nominal randomisation, severity ladders.

`NOMINAL` holds every generator setting; each preset is `NOMINAL` with a few keys
overridden (`PRESET_OVERRIDES`). A range is `[min, max]` (inclusive; min = max fixes the
value). `validate_config` checks one resolved preset and raises `PresetError` naming the
key. Deviations from the paper's literal text are listed in training/PROTOCOL.md.
"""

from __future__ import annotations

import copy
import math
from typing import Any

from .errors import UserError

# The paper's Table 3 presets (`--preset all`); their bytes are pinned by the tests.
PAPER_PRESETS = ["id_train", "id_val", "id_test", "ood_wind", "ood_param", "ood_noise", "ood_delay"]

# Nominal randomisation (issue 17): mass/inertia, aerodynamic and density scales and a small
# control delay drawn from ranges strictly inside Table 3's OOD ranges (training/PROTOCOL.md).
NOMINAL_RANDOMISATION: dict[str, Any] = {"mass_scale": [0.90, 1.10], "aero_scale": [0.92, 1.08],
                                         "density_scale": [0.96, 1.04], "delay_steps": [0, 2]}

# Wide randomisation (the `wide_*` presets, for training the robust model): as far as Table 3's
# OOD ranges allow while staying strictly inside them (margins 0.03 mass, 0.02 aero, 0.01
# density), so that only ood_param's edges and the param_s4 level lie outside (PROTOCOL.md).
WIDE_RANDOMISATION: dict[str, Any] = {"mass_scale": [0.85, 1.15], "aero_scale": [0.87, 1.13],
                                      "density_scale": [0.93, 1.07], "delay_steps": [0, 2]}

# The wider wind of training (`wind_train`, `wind_val`): mean wind of any direction and 0-6 m/s,
# vertical mean +-1.5 m/s, Dryden turbulence sigma 0.1-2.5 m/s, up to 2 discrete gusts a minute;
# the paper's small OU wind stays on top.
WIND_TRAIN: dict[str, Any] = {"wind_model": "dryden", "dryden": {
    "speed_mps": [0.0, 6.0], "vertical_mean_mps": [-1.5, 1.5], "sigma_mps": [0.1, 2.5],
    "gust_rate_per_min": [0.0, 2.0], "gust_amplitude_mps": [0.5, 3.0]}}

# Severity ladders, level 1 (mild) to 4 (beyond Table 3's OOD range); level 0 is id_test.
# Each entry overrides NOMINAL; the paper's OOD range sits at level 3.
SEVERITY: dict[str, list[dict[str, Any]]] = {
    "wind": [
        {"wind_model": "dryden", "dryden": {"speed_mps": [0.0, 1.0], "vertical_mean_mps": [-0.3, 0.3],
                                            "sigma_mps": [0.2, 0.5], "gust_rate_per_min": [0.0, 0.5],
                                            "gust_amplitude_mps": [0.3, 1.0]}},
        {"wind_model": "dryden", "dryden": {"speed_mps": [1.0, 3.0], "vertical_mean_mps": [-0.8, 0.8],
                                            "sigma_mps": [0.5, 1.0], "gust_rate_per_min": [0.5, 1.0],
                                            "gust_amplitude_mps": [1.0, 2.0]}},
        {"wind_model": "dryden", "dryden": {"speed_mps": [3.0, 6.0], "vertical_mean_mps": [-2.0, 2.0],
                                            "sigma_mps": [1.0, 2.5], "gust_rate_per_min": [1.0, 2.0],
                                            "gust_amplitude_mps": [2.0, 3.0]}},
        {"wind_model": "dryden", "dryden": {"speed_mps": [6.0, 10.0], "vertical_mean_mps": [-3.0, 3.0],
                                            "sigma_mps": [2.5, 4.0], "gust_rate_per_min": [2.0, 3.0],
                                            "gust_amplitude_mps": [3.0, 5.0]}},
    ],
    "param": [
        {"mass_scale": [0.96, 1.04], "aero_scale": [0.97, 1.03], "density_scale": [0.98, 1.02]},
        {"mass_scale": [0.90, 1.10], "aero_scale": [0.92, 1.08], "density_scale": [0.96, 1.04]},
        {"mass_scale": [0.82, 1.18], "aero_scale": [0.85, 1.15], "density_scale": [0.92, 1.08]},
        {"mass_scale": [0.75, 1.25], "aero_scale": [0.80, 1.20], "density_scale": [0.88, 1.12]},
    ],
    "noise": [{"obs_noise_multiplier": m} for m in (1.5, 2.0, 3.0, 5.0)],
    "delay": [{"delay_steps": r} for r in ([1, 2], [3, 5], [6, 12], [13, 20])],
}
# Combined shifts at the paper's OOD level (3) of each factor named.
COMBINED: dict[str, list[str]] = {"combo_wind_param": ["wind", "param"], "combo_wind_delay": ["wind", "delay"],
                                  "combo_all": ["wind", "param", "noise", "delay"]}


def _combine(*overs: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for o in overs:
        for k, v in o.items():
            out[k] = {**out[k], **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


NOMINAL_PRESETS = ["id_train_nominal", "id_val_nominal", "id_test_nominal", "wind_train", "wind_val"]
GRADED_PRESETS = [f"{f}_s{i}" for f in SEVERITY for i in range(1, 5)] + list(COMBINED)
WIDE_PRESETS = ["wide_calm_train", "wide_calm_val", "wide_train", "wide_val"]

# Order fixes the global episode ids (docs/data-format.md) and the RNG spawn keys: new
# presets are only ever appended.
PRESET_ORDER = PAPER_PRESETS + NOMINAL_PRESETS + GRADED_PRESETS + WIDE_PRESETS
# `--preset` also takes these group names.
PRESET_GROUPS: dict[str, list[str]] = {"all": PAPER_PRESETS, "nominal": NOMINAL_PRESETS,
                                       "graded": GRADED_PRESETS, "wide": WIDE_PRESETS}


def expand(name: str) -> list[str]:
    """The presets named by `name`: a group (`all`, `nominal`, `graded`, `wide`) or one preset."""
    if name in PRESET_GROUPS:
        return list(PRESET_GROUPS[name])
    if name in PRESET_ORDER:
        return [name]
    raise PresetError(f"unknown preset `{name}` (known: {', '.join(PRESET_ORDER)}; "
                      f"groups: {', '.join(PRESET_GROUPS)})")

STATE_KEYS = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "pn", "pe", "pd"]

NOMINAL: dict[str, Any] = {
    "episodes": 0,
    "duration_s": 40.0,           # 2001 stored samples at dt
    "dt_s": 0.02,
    "altitude_m": 1000.0,         # trim altitude, MSL ("approximately 1 km")
    "trim_airspeed_mps": [44.0, 56.0],  # true airspeed of the full trim, uniform
    "heading_rad": [-math.pi, math.pi],  # base heading, uniform in (-pi, pi] (lead's decision)
    # Gaussian initial-condition perturbations around the trim (paper §4.1), standard deviations
    "ic_std": {"u": 0.5, "v": 0.02, "w": 0.02, "p": 0.0015, "q": 0.0015, "r": 0.0015,
               "phi": 0.004, "theta": 0.004, "psi": 0.010, "pd": 1.0},
    "u_clip_mps": [42.0, 58.0],
    "theta_clip_rad": [-0.15, 0.15],
    # Ornstein-Uhlenbeck wind, per axis (N, E, D): mean, std uniform per episode and axis
    "wind_mean_mps": [-0.10, 0.10],
    "wind_std_mps": [0.05, 0.60],
    "wind_tau_s": [3.0, 10.0],
    # physical-parameter scale factors (dimensionless multipliers)
    "mass_scale": [1.0, 1.0],
    "aero_scale": [1.0, 1.0],
    "density_scale": [1.0, 1.0],
    # control delay in 0.02 s steps (integer, inclusive)
    "delay_steps": [0, 0],
    # stored noisy observations y = x + n, n ~ N(0, (base * level * multiplier)^2)
    "obs_noise_std": {"u": 0.1, "v": 0.1, "w": 0.1, "p": 0.005, "q": 0.005, "r": 0.005,
                      "phi": 0.005, "theta": 0.005, "psi": 0.005, "pn": 0.5, "pe": 0.5, "pd": 0.5},
    "obs_noise_level": [0.8, 1.2],   # per-episode factor on the base std
    "obs_noise_multiplier": 1.0,
    "obs_dropout_prob": 0.01,        # probability that a row's observation is missing (obs_mask = 0)
    # excitation: one profile per episode, drawn uniformly from `profiles`
    "excitation": {
        "profiles": ["elevator_doublet", "aileron_doublet", "rudder_doublet", "throttle_step", "chirp"],
        # fixed moderate amplitudes (normalised command units)
        "elevator_doublet_amplitude": 0.08,
        "aileron_doublet_amplitude": 0.10,
        "rudder_doublet_amplitude": 0.15,
        "throttle_step_amplitude": 0.10,
        "chirp_amplitude": [0.04, 0.05, 0.06],   # elevator, aileron, rudder
        "start_s": [5.0, 20.0],            # doublet / step start time
        "doublet_half_s": [0.5, 1.5],      # duration of each half of a doublet
        "chirp_start_s": [2.0, 8.0],
        "chirp_duration_s": [15.0, 25.0],
        "chirp_freq_hz": [0.1, 1.5],       # linear sweep from the first to the second
        # small sinusoidal excitation on every channel, always present
        "sine_amplitude": [0.01, 0.01, 0.01, 0.01],  # elevator, aileron, rudder, throttle
        "sine_freq_hz": [0.05, 0.30],
    },
    # flight envelope; an episode that leaves it is redrawn
    "envelope": {"altitude_m": [700.0, 1300.0], "airspeed_mps": [35.0, 70.0],
                 "alpha_rad": [-0.0873, 0.2094], "bank_abs_max_rad": 1.0472},
    "max_redraws": 20,
    # "ou": the paper's wind only; "dryden": plus a drawn mean wind, Dryden turbulence and
    # discrete gusts (`dryden`), generated and applied as JSBSim wind (training/PROTOCOL.md)
    "wind_model": "ou",
    "dryden": {
        "speed_mps": [0.0, 0.0],          # horizontal mean wind speed, uniform
        "direction_rad": [-math.pi, math.pi],  # direction the air moves toward, uniform
        "vertical_mean_mps": [0.0, 0.0],  # mean down component (+ = downdraft), uniform
        "sigma_mps": [0.0, 0.0],          # turbulence intensity, all three axes (medium altitude)
        "length_m": 533.4,                # Dryden scale length above 2000 ft (MIL-F-8785C: 1750 ft)
        "gust_rate_per_min": [0.0, 0.0],  # Poisson rate of 1-cosine gusts, drawn per episode
        "gust_amplitude_mps": [0.0, 0.0],
        "gust_duration_s": [1.0, 4.0],
    },
}

PRESET_OVERRIDES: dict[str, dict[str, Any]] = {
    "id_train": {"episodes": 40},
    "id_val": {"episodes": 8},
    "id_test": {"episodes": 10},
    "ood_wind": {"episodes": 10, "wind_mean_mps": [-2.0, 2.0], "wind_std_mps": [1.0, 2.5]},
    "ood_param": {"episodes": 10, "mass_scale": [0.82, 1.18], "aero_scale": [0.85, 1.15],
                  "density_scale": [0.92, 1.08]},
    "ood_noise": {"episodes": 10, "obs_noise_multiplier": 3.0},
    "ood_delay": {"episodes": 10, "delay_steps": [3, 12]},
    "id_train_nominal": {"episodes": 40, **NOMINAL_RANDOMISATION},
    "id_val_nominal": {"episodes": 8, **NOMINAL_RANDOMISATION},
    "id_test_nominal": {"episodes": 10, **NOMINAL_RANDOMISATION},
    "wind_train": {"episodes": 40, **NOMINAL_RANDOMISATION, **WIND_TRAIN},
    "wind_val": {"episodes": 8, **NOMINAL_RANDOMISATION, **WIND_TRAIN},
}
PRESET_OVERRIDES.update({
    "wide_calm_train": {"episodes": 40, **WIDE_RANDOMISATION},
    "wide_calm_val": {"episodes": 8, **WIDE_RANDOMISATION},
    "wide_train": {"episodes": 40, **WIDE_RANDOMISATION, **WIND_TRAIN},
    "wide_val": {"episodes": 8, **WIDE_RANDOMISATION, **WIND_TRAIN},
})
for _factor, _levels in SEVERITY.items():
    for _i, _over in enumerate(_levels, 1):
        PRESET_OVERRIDES[f"{_factor}_s{_i}"] = {"episodes": 10, **copy.deepcopy(_over)}
for _name, _factors in COMBINED.items():
    PRESET_OVERRIDES[_name] = {"episodes": 10, **_combine(*(SEVERITY[f][2] for f in _factors))}

# keys whose value is a [min, max] range, and whether the values must be positive
_RANGES = {
    "trim_airspeed_mps": True, "heading_rad": False, "u_clip_mps": True, "theta_clip_rad": False,
    "wind_mean_mps": False, "wind_std_mps": None, "wind_tau_s": True, "mass_scale": True,
    "aero_scale": True, "density_scale": True, "delay_steps": None, "obs_noise_level": None,
}
_DRYDEN_RANGES = {"speed_mps": None, "direction_rad": False, "vertical_mean_mps": False, "sigma_mps": None,
                  "gust_rate_per_min": None, "gust_amplitude_mps": None, "gust_duration_s": True}
_EXC_RANGES = {"start_s": None, "doublet_half_s": True, "chirp_start_s": None,
               "chirp_duration_s": True, "chirp_freq_hz": True, "sine_freq_hz": True}
KNOWN_PROFILES = {"elevator_doublet", "aileron_doublet", "rudder_doublet", "throttle_step", "chirp"}


class PresetError(UserError, ValueError):
    """An unknown preset name or an impossible setting."""


def _merge(base: dict[str, Any], over: dict[str, Any], where: str) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in base:
            raise PresetError(f"{where}: unknown setting `{k}` (known: {sorted(base)})")
        if isinstance(base[k], dict) and isinstance(v, dict):
            out[k] = _merge(base[k], v, f"{where}.{k}")
        else:
            out[k] = copy.deepcopy(v)
    return out


def resolve(name: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The full, validated configuration of preset `name`, with optional extra overrides."""
    if name not in PRESET_OVERRIDES:
        raise PresetError(f"unknown preset `{name}` (known: {', '.join(PRESET_ORDER)})")
    cfg = _merge(NOMINAL, PRESET_OVERRIDES[name], f"preset {name}")
    if overrides:
        cfg = _merge(cfg, overrides, f"preset {name} (override)")
    cfg["name"] = name
    validate_config(cfg)
    return cfg


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_range(cfg: dict[str, Any], key: str, positive: bool | None, where: str) -> None:
    r = cfg[key]
    if not (isinstance(r, list) and len(r) == 2 and all(_num(x) for x in r)):
        raise PresetError(f"{where}: `{key}` must be a [min, max] pair of finite numbers, got {r!r}")
    lo, hi = r
    if lo > hi:
        raise PresetError(f"{where}: `{key}` has min {lo} > max {hi}")
    if positive is True and lo <= 0:
        raise PresetError(f"{where}: `{key}` must be positive, got min {lo}")
    if positive is None and lo < 0:
        raise PresetError(f"{where}: `{key}` must not be negative, got min {lo}")


def validate_config(cfg: dict[str, Any]) -> None:
    """Raise PresetError naming the preset and setting if `cfg` is impossible."""
    where = f"preset {cfg.get('name', '?')}"
    if not (isinstance(cfg["episodes"], int) and cfg["episodes"] >= 0):
        raise PresetError(f"{where}: `episodes` must be a non-negative integer, got {cfg['episodes']!r}")
    for key, positive in _RANGES.items():
        _check_range(cfg, key, positive, where)
    for key in ("delay_steps",):
        if any(int(x) != x for x in cfg[key]):
            raise PresetError(f"{where}: `{key}` must be integers, got {cfg[key]!r}")
    for key in ("duration_s", "dt_s", "altitude_m"):
        if not (_num(cfg[key]) and cfg[key] > 0):
            raise PresetError(f"{where}: `{key}` must be a positive number, got {cfg[key]!r}")
    if abs(cfg["dt_s"] - 0.02) > 1e-12:
        raise PresetError(f"{where}: `dt_s` must be 0.02 (the episode format's sample interval), got {cfg['dt_s']}")
    n = cfg["duration_s"] / cfg["dt_s"]
    if abs(n - round(n)) > 1e-9:
        raise PresetError(f"{where}: `duration_s` {cfg['duration_s']} is not a whole number of {cfg['dt_s']} s steps")
    for group in ("ic_std", "obs_noise_std"):
        d = cfg[group]
        keys = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "pd"] if group == "ic_std" else STATE_KEYS
        if not isinstance(d, dict) or sorted(d) != sorted(keys):
            got = sorted(d) if isinstance(d, dict) else d
            raise PresetError(f"{where}: `{group}` must have exactly the keys {keys}, got {got!r}")
        for k, v in d.items():
            if not (_num(v) and v >= 0):
                raise PresetError(f"{where}: `{group}.{k}` is a standard deviation and must be >= 0, got {v!r}")
    if not (_num(cfg["obs_noise_multiplier"]) and cfg["obs_noise_multiplier"] >= 0):
        raise PresetError(f"{where}: `obs_noise_multiplier` must be >= 0, got {cfg['obs_noise_multiplier']!r}")
    if not (_num(cfg["obs_dropout_prob"]) and 0 <= cfg["obs_dropout_prob"] < 1):
        raise PresetError(f"{where}: `obs_dropout_prob` must be in [0, 1), got {cfg['obs_dropout_prob']!r}")
    lo, hi = cfg["u_clip_mps"]
    a, b = cfg["trim_airspeed_mps"]
    if a < lo or b > hi:
        raise PresetError(f"{where}: `trim_airspeed_mps` {cfg['trim_airspeed_mps']} "
                          f"lies outside `u_clip_mps` {cfg['u_clip_mps']}")
    if cfg["wind_model"] not in ("ou", "dryden"):
        raise PresetError(f"{where}: `wind_model` must be \"ou\" or \"dryden\", got {cfg['wind_model']!r}")
    dry = cfg["dryden"]
    for key, positive in _DRYDEN_RANGES.items():
        _check_range(dry, key, positive, f"{where} dryden")
    if not (_num(dry["length_m"]) and dry["length_m"] > 0):
        raise PresetError(f"{where}: `dryden.length_m` must be a positive number, got {dry['length_m']!r}")
    exc = cfg["excitation"]
    for key, positive in _EXC_RANGES.items():
        _check_range(exc, key, positive, f"{where} excitation")
    profiles = exc["profiles"]
    if not (isinstance(profiles, list) and profiles and set(profiles) <= KNOWN_PROFILES):
        raise PresetError(f"{where}: `excitation.profiles` must be a non-empty list from {sorted(KNOWN_PROFILES)}, "
                          f"got {profiles!r}")
    for key in ("elevator_doublet_amplitude", "aileron_doublet_amplitude", "rudder_doublet_amplitude",
                "throttle_step_amplitude"):
        if not (_num(exc[key]) and 0 <= exc[key] <= 1):
            raise PresetError(f"{where}: `excitation.{key}` must be in [0, 1], got {exc[key]!r}")
    for key, n_ch in (("chirp_amplitude", 3), ("sine_amplitude", 4)):
        v = exc[key]
        if not (isinstance(v, list) and len(v) == n_ch and all(_num(x) and 0 <= x <= 1 for x in v)):
            raise PresetError(f"{where}: `excitation.{key}` must be {n_ch} numbers in [0, 1], got {v!r}")
    dur = cfg["duration_s"]
    if exc["start_s"][1] + 2 * exc["doublet_half_s"][1] > dur:
        raise PresetError(f"{where}: a doublet starting at {exc['start_s'][1]} s does not end within {dur} s")
    env = cfg["envelope"]
    for key in ("altitude_m", "airspeed_mps", "alpha_rad"):
        _check_range(env, key, None if key != "alpha_rad" else False, f"{where} envelope")
    if not (_num(env["bank_abs_max_rad"]) and env["bank_abs_max_rad"] > 0):
        raise PresetError(f"{where}: `envelope.bank_abs_max_rad` must be positive, got {env['bank_abs_max_rad']!r}")
    if not (isinstance(cfg["max_redraws"], int) and cfg["max_redraws"] >= 0):
        raise PresetError(f"{where}: `max_redraws` must be a non-negative integer, got {cfg['max_redraws']!r}")


def first_episode_id(name: str) -> int:
    """Global id of the preset's first episode (id_train 0, id_val 40, ..., ood_delay 88)."""
    total = 0
    for p in PRESET_ORDER:
        if p == name:
            return total
        total += PRESET_OVERRIDES[p]["episodes"]
    raise PresetError(f"unknown preset `{name}`")
