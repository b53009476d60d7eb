"""`ustar-train datagen`: JSBSim C172x episodes for the paper's Table 3 presets.

For each preset it writes `<preset>.csv` (docs/data-format.md) and `<preset>.json`, a
manifest with the resolved ranges, the seed, the JSBSim version, every episode's sampled
parameters and excitation, the envelope results (redraws and reasons) and the CSV's sha256.

Every episode draws from its own RNG, `SeedSequence(seed, spawn_key=(preset index,
episode index, attempt))`, and runs in a fresh JSBSim instance, so the bytes do not depend
on the number of worker processes or on the order episodes run in. The protocol and its
deviations from the paper are in training/PROTOCOL.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import multiprocessing as mp
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from . import presets as P
from . import wind as W
from .angles import wrap_pi
from .c172x import C172x, body_to_ned, derived_aircraft_dir, jsbsim_version
from .episodes import Episode, write_episodes
from .errors import out_dir, positive_int

EXTRA_COLUMNS = ["pn_direct", "pe_direct", "pd_direct",
                 "applied_elevator", "applied_aileron", "applied_rudder", "applied_throttle"]
GENERATOR_VERSION = 1


class EnvelopeExit(Exception):
    """An episode left the flight envelope (message = reason)."""


def _rng(seed: int, preset: str, index: int, attempt: int) -> np.random.Generator:
    key = (P.PRESET_ORDER.index(preset), index, attempt)
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


def _uniform(rng: np.random.Generator, r: list[float]) -> float:
    lo, hi = r
    return float(lo + (hi - lo) * rng.random())


def sample_episode(cfg: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
    """Draw every random setting of one episode (plain floats/ints/lists, JSON-ready)."""
    n = int(round(cfg["duration_s"] / cfg["dt_s"])) + 1
    exc = cfg["excitation"]
    prm: dict[str, Any] = {}
    prm["trim_airspeed_mps"] = _uniform(rng, cfg["trim_airspeed_mps"])
    prm["heading_rad"] = float(wrap_pi(_uniform(rng, cfg["heading_rad"])))
    prm["altitude_m"] = float(cfg["altitude_m"])
    prm["ic_offsets"] = {k: float(rng.normal(0.0, s)) for k, s in cfg["ic_std"].items()}
    prm["mass_scale"] = _uniform(rng, cfg["mass_scale"])
    prm["aero_scale"] = _uniform(rng, cfg["aero_scale"])
    prm["density_scale"] = _uniform(rng, cfg["density_scale"])
    lo, hi = cfg["delay_steps"]
    prm["delay_steps"] = int(rng.integers(int(lo), int(hi) + 1))
    prm["wind_mean_mps"] = [_uniform(rng, cfg["wind_mean_mps"]) for _ in range(3)]
    prm["wind_std_mps"] = [_uniform(rng, cfg["wind_std_mps"]) for _ in range(3)]
    prm["wind_tau_s"] = [_uniform(rng, cfg["wind_tau_s"]) for _ in range(3)]
    prm["obs_noise_level"] = _uniform(rng, cfg["obs_noise_level"])
    prm["obs_noise_multiplier"] = float(cfg["obs_noise_multiplier"])
    prm["obs_noise_std"] = [cfg["obs_noise_std"][k] * prm["obs_noise_level"] * prm["obs_noise_multiplier"]
                            for k in P.STATE_KEYS]
    profile = exc["profiles"][int(rng.integers(len(exc["profiles"])))]
    ex: dict[str, Any] = {"profile": profile}
    if profile in ("elevator_doublet", "aileron_doublet", "rudder_doublet"):
        ex["amplitude"] = float(exc[profile + "_amplitude"]) * (1.0 if rng.random() < 0.5 else -1.0)
        ex["start_s"] = _uniform(rng, exc["start_s"])
        ex["half_s"] = _uniform(rng, exc["doublet_half_s"])
    elif profile == "throttle_step":
        ex["amplitude"] = float(exc["throttle_step_amplitude"]) * (1.0 if rng.random() < 0.5 else -1.0)
        ex["start_s"] = _uniform(rng, exc["start_s"])
    else:
        ex["amplitude"] = [float(a) for a in exc["chirp_amplitude"]]
        ex["start_s"] = _uniform(rng, exc["chirp_start_s"])
        ex["duration_s"] = _uniform(rng, exc["chirp_duration_s"])
        ex["freq_hz"] = [float(f) for f in exc["chirp_freq_hz"]]
        ex["phase_rad"] = [_uniform(rng, [0.0, 2 * math.pi]) for _ in range(3)]
    ex["sine_amplitude"] = [float(a) for a in exc["sine_amplitude"]]
    ex["sine_freq_hz"] = [_uniform(rng, exc["sine_freq_hz"]) for _ in range(4)]
    ex["sine_phase_rad"] = [_uniform(rng, [0.0, 2 * math.pi]) for _ in range(4)]
    prm["excitation"] = ex
    # stochastic sequences last, so the settings above do not depend on the episode length
    prm["_wind_normals"] = rng.standard_normal((n, 3))
    prm["_obs_normals"] = rng.standard_normal((n, 12))
    prm["_obs_missing"] = rng.random(n) < cfg["obs_dropout_prob"]
    if cfg["wind_model"] == "dryden":
        # drawn after everything else, so the paper presets' draws are unchanged
        prm["dryden"] = W.sample_dryden(cfg["dryden"], cfg["duration_s"], n, rng)
    return prm


def ou_wind(mean: list[float], std: list[float], tau: list[float], normals: np.ndarray, dt: float) -> np.ndarray:
    """Exact discretisation of a stationary Ornstein-Uhlenbeck process per axis.

    w[0] = mean + std z[0]; w[k+1] = mean + phi (w[k] - mean) + std sqrt(1 - phi^2) z[k+1],
    phi = exp(-dt / tau): stationary mean `mean`, standard deviation `std`, correlation time `tau`.
    """
    mean, std, tau = (np.asarray(a, dtype=np.float64) for a in (mean, std, tau))
    phi = np.exp(-dt / tau)
    q = std * np.sqrt(1.0 - phi ** 2)
    w = np.empty_like(normals)
    w[0] = mean + std * normals[0]
    for k in range(1, len(normals)):
        w[k] = mean + phi * (w[k - 1] - mean) + q * normals[k]
    return w


def excitation_commands(trim: dict[str, float], ex: dict[str, Any], t: np.ndarray) -> np.ndarray:
    """Commanded [elevator, aileron, rudder, throttle] over `t`: trim + small sines + the episode's profile, clipped."""
    u = np.tile([trim["elevator"], trim["aileron"], trim["rudder"], trim["throttle"]], (len(t), 1))
    for ch in range(4):
        u[:, ch] += ex["sine_amplitude"][ch] * np.sin(2 * math.pi * ex["sine_freq_hz"][ch] * t
                                                      + ex["sine_phase_rad"][ch])
    prof = ex["profile"]
    if prof.endswith("_doublet"):
        ch = {"elevator_doublet": 0, "aileron_doublet": 1, "rudder_doublet": 2}[prof]
        t0, h, a = ex["start_s"], ex["half_s"], ex["amplitude"]
        u[(t >= t0) & (t < t0 + h), ch] += a
        u[(t >= t0 + h) & (t < t0 + 2 * h), ch] -= a
    elif prof == "throttle_step":
        u[t >= ex["start_s"], 3] += ex["amplitude"]
    else:  # multi-axis linear chirp on elevator, aileron, rudder
        t0, d = ex["start_s"], ex["duration_s"]
        f0, f1 = ex["freq_hz"]
        tau = np.clip(t - t0, 0.0, d)
        phase = 2 * math.pi * (f0 * tau + 0.5 * (f1 - f0) / d * tau ** 2)
        on = (t >= t0) & (t <= t0 + d)
        for ch in range(3):
            u[on, ch] += ex["amplitude"][ch] * np.sin(phase[on] + ex["phase_rad"][ch])
    u[:, :3] = np.clip(u[:, :3], -1.0, 1.0)
    u[:, 3] = np.clip(u[:, 3], 0.0, 1.0)
    return u


def reconstruct_ne(x: np.ndarray, dt: float) -> np.ndarray:
    """pn, pe from 0 by trapezoidal integration of R_b^n(phi, theta, psi) [u, v, w] (paper §3.2)."""
    v_ned = np.empty((len(x), 3))
    for k in range(len(x)):
        v_ned[k] = body_to_ned(x[k, 6], x[k, 7], x[k, 8]) @ x[k, 0:3]
    out = np.zeros((len(x), 2))
    out[1:] = np.cumsum(0.5 * dt * (v_ned[1:, :2] + v_ned[:-1, :2]), axis=0)
    return out


def _check_envelope(env: dict[str, Any], k: int, dt: float, air: dict[str, float], phi: float,
                    extremes: dict[str, list[float]]) -> None:
    for key, val in (("altitude_m", air["altitude"]), ("airspeed_mps", air["airspeed"]), ("alpha_rad", air["alpha"])):
        ext = extremes[key]
        ext[0], ext[1] = min(ext[0], val), max(ext[1], val)
        lo, hi = env[key]
        if not (lo <= val <= hi):
            raise EnvelopeExit(f"{key.rsplit('_', 1)[0]} {val:.4g} outside [{lo}, {hi}] at t = {k * dt:.2f} s")
    extremes["bank_abs_max_rad"][0] = max(extremes["bank_abs_max_rad"][0], abs(phi))
    if not abs(phi) <= env["bank_abs_max_rad"]:
        raise EnvelopeExit(f"bank {phi:.4g} rad beyond +-{env['bank_abs_max_rad']} at t = {k * dt:.2f} s")


def simulate(cfg: dict[str, Any], prm: dict[str, Any]) -> dict[str, Any]:
    """Fly one episode with sampled settings `prm`; raises EnvelopeExit if it leaves the envelope."""
    dt = cfg["dt_s"]
    n = len(prm["_wind_normals"])
    t = np.arange(n) * dt
    off = dict(prm["ic_offsets"])
    sim = C172x(aero_scale=prm["aero_scale"], mass_scale=prm["mass_scale"], density_scale=prm["density_scale"])
    try:
        trim = sim.trim(prm["trim_airspeed_mps"], prm["altitude_m"], prm["heading_rad"])
    except RuntimeError as e:
        raise EnvelopeExit(str(e)) from None
    # paper: u clipped to [42, 58] m/s and theta to [-0.15, 0.15] rad after the perturbation
    u_lo, u_hi = cfg["u_clip_mps"]
    off["u"] = min(max(trim["u"] + off["u"], u_lo), u_hi) - trim["u"]
    th_lo, th_hi = cfg["theta_clip_rad"]
    off["theta"] = min(max(trim["theta"] + off["theta"], th_lo), th_hi) - trim["theta"]
    wind = ou_wind(prm["wind_mean_mps"], prm["wind_std_mps"], prm["wind_tau_s"], prm["_wind_normals"], dt)
    if "dryden" in prm:
        wind = wind + W.dryden_wind(prm["dryden"], t, dt, prm["trim_airspeed_mps"], prm["heading_rad"])
    cmd = excitation_commands(trim, prm["excitation"], t)
    d = prm["delay_steps"]
    trim_u = np.array([trim["elevator"], trim["aileron"], trim["rudder"], trim["throttle"]])
    # delay queue: the command applied at k is the one stored at k - d (trim before the start)
    applied = np.vstack([np.tile(trim_u, (d, 1)), cmd[: n - d]]) if d > 0 else cmd.copy()
    x = np.empty((n, 12))
    x[0] = sim.reset(prm["trim_airspeed_mps"], prm["altitude_m"], prm["heading_rad"], offsets=off,
                     wind_ned=wind[0], controls=applied[0])
    env = cfg["envelope"]
    extremes = {"altitude_m": [math.inf, -math.inf], "airspeed_mps": [math.inf, -math.inf],
                "alpha_rad": [math.inf, -math.inf], "bank_abs_max_rad": [0.0]}
    _check_envelope(env, 0, dt, sim.air_data(), x[0, 6], extremes)
    for k in range(n - 1):
        x[k + 1] = sim.step(applied[k], wind[k])
        if not np.all(np.isfinite(x[k + 1])):
            raise EnvelopeExit(f"non-finite state at t = {(k + 1) * dt:.2f} s")
        _check_envelope(env, k + 1, dt, sim.air_data(), x[k + 1, 6], extremes)
    direct = x[:, 9:12].copy()
    direct[:, 2] -= direct[0, 2]
    xs = x.copy()
    xs[:, 9:11] = reconstruct_ne(x, dt)
    std = np.asarray(prm["obs_noise_std"])
    y = xs + prm["_obs_normals"] * std
    y[:, 6] = wrap_pi(y[:, 6])
    y[:, 8] = wrap_pi(y[:, 8])
    mask = (~prm["_obs_missing"]).astype(np.int8)
    y[mask == 0] = np.nan
    return {"t": t, "u": cmd, "w": wind, "x": xs, "y": y, "obs_mask": mask, "direct": direct,
            "applied": applied, "trim": trim, "ic_offsets_applied": {k: float(v) for k, v in off.items()},
            "extremes": {k: [float(v) for v in vals] for k, vals in extremes.items()}}


def generate_episode(task: tuple[dict[str, Any], int, int]) -> tuple[Episode, dict[str, Any]]:
    """One episode with redraws: (config, seed, index within preset) -> (Episode, manifest entry)."""
    cfg, seed, index = task
    name = cfg["name"]
    redraws = []
    for attempt in range(cfg["max_redraws"] + 1):
        prm = sample_episode(cfg, _rng(seed, name, index, attempt))
        try:
            res = simulate(cfg, prm)
        except EnvelopeExit as e:
            redraws.append({"attempt": attempt, "reason": str(e)})
            continue
        break
    else:
        raise RuntimeError(f"preset {name} episode {index}: left the flight envelope in all "
                           f"{cfg['max_redraws'] + 1} draws; last reason: {redraws[-1]['reason']}")
    eid = P.first_episode_id(name) + index
    extra = {"pn_direct": res["direct"][:, 0], "pe_direct": res["direct"][:, 1], "pd_direct": res["direct"][:, 2]}
    for j, c in enumerate(("elevator", "aileron", "rudder", "throttle")):
        extra[f"applied_{c}"] = res["applied"][:, j]
    ep = Episode(id=eid, split=name, t=res["t"], u=res["u"], w=res["w"], obs_mask=res["obs_mask"],
                 x=res["x"], y=res["y"], extra=extra)
    entry = {"episode_id": eid, "index": index, "attempt": attempt, "redraw_count": len(redraws),
             "redraws": redraws,
             "params": {k: ({kk: vv for kk, vv in v.items() if not kk.startswith("_")} if k == "dryden" else v)
                        for k, v in prm.items() if not k.startswith("_") and k != "excitation"},
             "excitation": prm["excitation"],
             "trim": {k: float(v) for k, v in res["trim"].items()},
             # the drawn offsets after the paper's u and theta clips
             "ic_offsets_applied": res["ic_offsets_applied"],
             "envelope": {"passed": True, **res["extremes"]}}
    return ep, entry


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as f:
        json.dump(obj, f, indent=1, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_preset(job: tuple[Path, str, list[Episode]]) -> str:
    path, _name, eps = job
    write_episodes(path, eps)
    return _sha256(path)


def generate(preset_names: list[str], out_dir: str | os.PathLike, seed: int = 42,
             overrides: dict[str, dict[str, Any]] | None = None, max_episodes: int | None = None,
             workers: int | None = None, progress: bool = True) -> dict[str, Path]:
    """Generate the named presets into `out_dir`; returns {preset: csv path}.

    All configurations are validated before anything runs, and all episodes are generated
    before anything is written (each file atomically), so an error leaves no output.
    `overrides` maps a preset name to settings replacing its defaults; `max_episodes`
    keeps only the first N episodes of each preset (ids unchanged); `workers` defaults to
    the CPU count (the output does not depend on it).
    """
    if not isinstance(seed, int) or seed < 0:
        raise P.PresetError(f"seed must be a non-negative integer, got {seed!r}")
    overrides = overrides or {}
    unknown = [n for n in list(preset_names) + list(overrides) if n not in P.PRESET_OVERRIDES]
    if unknown:
        raise P.PresetError(f"unknown preset `{unknown[0]}` (known: {', '.join(P.PRESET_ORDER)})")
    if max_episodes is not None and max_episodes < 1:
        raise P.PresetError(f"max_episodes must be at least 1, got {max_episodes}")
    cfgs = {n: P.resolve(n, overrides.get(n)) for n in preset_names}
    tasks = []
    for n in preset_names:
        count = cfgs[n]["episodes"] if max_episodes is None else min(max_episodes, cfgs[n]["episodes"])
        tasks += [(cfgs[n], seed, i) for i in range(count)]
    out = Path(out_dir)
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks) or 1))
    results: list[tuple[Episode, dict[str, Any]]] = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), desc="datagen", unit="ep", file=sys.stderr)
    # made once here, so forked workers share it and the parent's exit handler removes it
    derived_aircraft_dir()
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    pool = ctx.Pool(workers) if workers > 1 else None
    try:
        it = pool.imap(generate_episode, tasks) if pool else map(generate_episode, tasks)
        for r in it:
            results.append(r)
            if bar:
                bar.update(1)
        if bar:
            bar.close()
        out.mkdir(parents=True, exist_ok=True)
        by_preset: dict[str, list[tuple[Episode, dict[str, Any]]]] = {n: [] for n in preset_names}
        for ep, entry in results:
            by_preset[ep.split].append((ep, entry))
        jobs = [(out / f"{n}.csv", n, [ep for ep, _ in by_preset[n]]) for n in preset_names]
        hashes = list(pool.imap(_write_preset, jobs)) if pool else [_write_preset(j) for j in jobs]
    finally:
        if pool:
            pool.close()
            pool.join()
    paths = {}
    for (path, n, eps), digest in zip(jobs, hashes, strict=True):
        cfg = {k: v for k, v in cfgs[n].items() if k != "name"}
        manifest = {
            "preset": n, "generator_version": GENERATOR_VERSION, "seed": seed,
            "jsbsim_version": jsbsim_version(), "aircraft": "c172x (derived copy with aero/scale-factor)",
            "integration": {"dt_substep_s": 0.005, "substeps_per_sample": 4},
            "episodes_configured": cfgs[n]["episodes"], "episodes_written": len(eps),
            "rows": int(sum(len(e) for e in eps)), "columns_extra": EXTRA_COLUMNS,
            "config": cfg, "csv": path.name, "csv_sha256": digest,
            "redraws_total": int(sum(en["redraw_count"] for _, en in by_preset[n])),
            "episodes": [en for _, en in by_preset[n]],
        }
        _write_json(out / f"{n}.json", manifest)
        paths[n] = path
    return paths


EXAMPLES = [
    "ustar-train datagen --preset all --out data/                  # the paper's Table 3 set (98 episodes)",
    "ustar-train datagen --preset id_val --out data/ --threads 2   # add one preset to a folder",
    "ustar-train datagen --preset graded --out data/               # severity ladders + combined shifts",
    "ustar-train datagen --preset all --episodes 2 --out ci-data/ --no-progress --json",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `ustar-train datagen`."""
    parser.add_argument("--preset", default="all",
                        help=f"preset or group to generate: `all` (the paper's Table 3), `nominal` "
                             f"({', '.join(P.NOMINAL_PRESETS)}), `graded` (severity ladders and combined "
                             f"shifts), `wide` ({', '.join(P.WIDE_PRESETS)}), or one of "
                             f"{', '.join(P.PRESET_ORDER)} (default: all)")
    parser.add_argument("--out", required=True, help="output folder (created if missing)")
    parser.add_argument("--seed", type=int, default=42, help="split seed driving every random draw (default: 42)")
    parser.add_argument("--threads", type=positive_int, default=None,
                        help="worker processes (default: CPU count); the output does not depend on it")
    # the old name of --threads, kept so existing scripts run
    parser.add_argument("--workers", type=positive_int, dest="threads", help=argparse.SUPPRESS)
    parser.add_argument("--episodes", type=positive_int, default=None,
                        help="keep only the first N episodes of each preset (default: all, as in Table 3)")
    parser.add_argument("--config", default=None,
                        help="JSON file {preset: {setting: value}} overriding preset settings (default: none)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--json", action="store_true",
                        help="print {preset: {csv, manifest}} as JSON on stdout (instead of one line per preset)")


def run(args: argparse.Namespace) -> int:
    """Entry point of `ustar-train datagen`; errors are raised (UserError: exit 2, see cli.py)."""
    try:
        names = P.expand(args.preset)
    except P.PresetError as e:
        raise P.PresetError(f"--preset: {e}") from None
    out = out_dir(args.out)
    overrides = None
    if args.config:
        try:
            with open(args.config, encoding="utf-8") as f:
                overrides = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise P.PresetError(f"{args.config}: cannot read the override JSON: {e}") from None
        if not isinstance(overrides, dict) or not all(isinstance(v, dict) for v in overrides.values()):
            raise P.PresetError(f"{args.config}: must be an object {{preset: {{setting: value}}}}")
    paths = generate(names, out, seed=args.seed, overrides=overrides, max_episodes=args.episodes,
                     workers=args.threads, progress=not args.no_progress)
    if args.json:
        print(json.dumps({n: {"csv": str(p), "manifest": str(p.with_suffix(".json"))} for n, p in paths.items()},
                         indent=1))
    else:
        for n, p in paths.items():
            print(f"{n}: {p} and {p.with_suffix('.json')}")
    return 0
