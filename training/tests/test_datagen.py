"""Tests of the JSBSim C172x data generator (`ustar_train.datagen`, `c172x`, `presets`).

Fast: each test generates only a few episodes through the Python API.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ustar_train import datagen as D
from ustar_train import presets as P
from ustar_train.angles import wrap_pi
from ustar_train.c172x import C172x
from ustar_train.cli import main
from ustar_train.episodes import read_episodes


def _gen(tmp: Path, names, n=1, **kw) -> dict:
    D.generate(names, tmp, max_episodes=n, progress=False, **kw)
    return {name: (read_episodes(tmp / f"{name}.csv"), json.loads((tmp / f"{name}.json").read_text()))
            for name in names}


def test_same_seed_gives_byte_identical_files_for_any_worker_count(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    D.generate(["id_val", "ood_delay"], a, seed=42, max_episodes=2, workers=1, progress=False)
    D.generate(["id_val", "ood_delay"], b, seed=42, max_episodes=2, workers=2, progress=False)
    D.generate(["id_val"], c, seed=43, max_episodes=2, workers=1, progress=False)
    for name in ("id_val.csv", "id_val.json", "ood_delay.csv", "ood_delay.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert (a / "id_val.csv").read_bytes() != (c / "id_val.csv").read_bytes()
    m = json.loads((a / "id_val.json").read_text())
    import hashlib
    assert m["csv_sha256"] == hashlib.sha256((a / "id_val.csv").read_bytes()).hexdigest()


def test_episode_layout_ids_and_length(tmp_path):
    out = _gen(tmp_path, ["id_train", "ood_wind"], n=1)
    eps, m = out["ood_wind"]
    assert [e.id for e in eps] == [58] and eps[0].split == "ood_wind"
    assert len(eps[0]) == 2001 and abs(eps[0].t[-1] - 40.0) < 1e-9
    assert out["id_train"][0][0].id == 0
    assert list(eps[0].extra) == D.EXTRA_COLUMNS
    x = eps[0].x
    assert np.all(np.abs(x[:, 6]) <= math.pi) and np.all(np.abs(x[:, 8]) <= math.pi)
    assert x[0, 9] == 0.0 and x[0, 10] == 0.0
    # pd is minus the altitude above MSL (about 1 km)
    assert -1100 < x[0, 11] < -900
    assert m["jsbsim_version"] and m["seed"] == 42 and m["episodes_configured"] == 10


@pytest.mark.parametrize("name", P.PRESET_ORDER)
def test_every_sampled_parameter_lies_in_its_range(name):
    cfg = P.resolve(name)
    exc = cfg["excitation"]

    def inside(v, r):
        return r[0] <= v <= r[1]

    for i in range(200):
        prm = D.sample_episode(cfg, D._rng(42, name, i, 0))
        assert inside(prm["trim_airspeed_mps"], cfg["trim_airspeed_mps"])
        assert -math.pi < prm["heading_rad"] <= math.pi
        for key in ("mass_scale", "aero_scale", "density_scale", "obs_noise_level"):
            assert inside(prm[key], cfg[key]), key
        assert inside(prm["delay_steps"], cfg["delay_steps"]) and isinstance(prm["delay_steps"], int)
        for j in range(3):
            assert inside(prm["wind_mean_mps"][j], cfg["wind_mean_mps"])
            assert inside(prm["wind_std_mps"][j], cfg["wind_std_mps"])
            assert inside(prm["wind_tau_s"][j], cfg["wind_tau_s"])
        ex = prm["excitation"]
        assert ex["profile"] in exc["profiles"]
        if ex["profile"] == "chirp":
            assert inside(ex["start_s"], exc["chirp_start_s"]) and inside(ex["duration_s"], exc["chirp_duration_s"])
        else:
            assert inside(ex["start_s"], exc["start_s"])
        for f in ex["sine_freq_hz"]:
            assert inside(f, exc["sine_freq_hz"])
        if cfg["wind_model"] == "dryden":
            d, rd = prm["dryden"], cfg["dryden"]
            for key in ("speed_mps", "sigma_mps", "gust_rate_per_min"):
                assert inside(d[key], rd[key]), key
            assert inside(d["mean_ned_mps"][2], rd["vertical_mean_mps"])
            for g in d["gusts"]:
                assert inside(g["amplitude_mps"], rd["gust_amplitude_mps"])
                assert inside(g["duration_s"], rd["gust_duration_s"])
        else:
            assert "dryden" not in prm
    # the paper's shift presets really widen their factor, the others stay nominal
    if name not in P.PAPER_PRESETS:
        return  # the other families: test_shift_presets.py
    if name == "ood_param":
        assert cfg["mass_scale"] == [0.82, 1.18] and cfg["aero_scale"] == [0.85, 1.15]
        assert cfg["density_scale"] == [0.92, 1.08]
    elif name == "ood_delay":
        assert cfg["delay_steps"] == [3, 12]
    else:
        assert cfg["mass_scale"] == [1.0, 1.0] and cfg["delay_steps"] == [0, 0]


def test_manifest_parameters_lie_in_range(tmp_path):
    eps, m = _gen(tmp_path, ["ood_param"], n=3)["ood_param"]
    cfg = m["config"]
    for e in m["episodes"]:
        for key in ("mass_scale", "aero_scale", "density_scale"):
            lo, hi = cfg[key]
            assert lo <= e["params"][key] <= hi
        assert e["envelope"]["passed"]


def _ar1_mean_var(std: float, phi: float, n: int) -> float:
    """Exact variance of the sample mean of n samples of a stationary AR(1) with this std and phi."""
    k = np.arange(1, n)
    return std ** 2 / n ** 2 * (n + 2.0 * np.sum((n - k) * phi ** k))


def test_wind_process_mean_and_std_match_configuration():
    # Over an episode set (300 ood_wind episodes x 3 axes, settings drawn as datagen does):
    # (a) the standardised one-step innovations of the stored wind, using the configured
    #     mean, std and tau, must be N(0, 1): over n = 1.8e6 samples the mean lies within
    #     4/sqrt(n) of 0 and the variance within 4 sqrt(2/n) of 1 (4-sigma bounds);
    # (b) each episode's sample mean minus its configured mean, divided by the exact AR(1)
    #     standard error, is z ~ N(0, 1): over m = 900 axis-episodes mean(z) within 4/sqrt(m)
    #     and mean(z^2) within 1 +- 4 sqrt(2/m);
    # (c) the pooled sample variance matches sum E[s^2] = sum (std^2 - Var(mean)) within 10 %
    #     (one axis-episode's s^2 has relative sd about sqrt(2 tau / T) = 0.57; pooled over
    #     about 630 effective axis-episodes that is 0.023, so 10 % is about 4 sd).
    cfg = P.resolve("ood_wind")
    dt = cfg["dt_s"]
    innov, z, s2, es2 = [], [], [], []
    for i in range(300):
        prm = D.sample_episode(cfg, D._rng(42, "ood_wind", i, 0))
        w = D.ou_wind(prm["wind_mean_mps"], prm["wind_std_mps"], prm["wind_tau_s"], prm["_wind_normals"], dt)
        n = len(w)
        for a in range(3):
            mu, sd, tau = prm["wind_mean_mps"][a], prm["wind_std_mps"][a], prm["wind_tau_s"][a]
            phi = math.exp(-dt / tau)
            innov.append((w[1:, a] - mu - phi * (w[:-1, a] - mu)) / (sd * math.sqrt(1 - phi ** 2)))
            vm = _ar1_mean_var(sd, phi, n)
            z.append((w[:, a].mean() - mu) / math.sqrt(vm))
            s2.append(w[:, a].var())
            es2.append(sd ** 2 - vm)
    e = np.concatenate(innov)
    assert abs(e.mean()) < 4 / math.sqrt(len(e))
    assert abs(e.var() - 1) < 4 * math.sqrt(2 / len(e))
    z = np.asarray(z)
    assert abs(z.mean()) < 4 / math.sqrt(len(z))
    assert abs(np.mean(z ** 2) - 1) < 4 * math.sqrt(2 / len(z))
    assert abs(np.sum(s2) / np.sum(es2) - 1) < 0.10


def test_stored_wind_follows_the_manifest_process(tmp_path):
    eps, m = _gen(tmp_path, ["ood_wind"], n=2)["ood_wind"]
    e_all = []
    for ep, entry in zip(eps, m["episodes"], strict=True):
        p = entry["params"]
        for a in range(3):
            mu, sd, tau = p["wind_mean_mps"][a], p["wind_std_mps"][a], p["wind_tau_s"][a]
            phi = math.exp(-0.02 / tau)
            w = ep.w[:, a]
            e_all.append((w[1:] - mu - phi * (w[:-1] - mu)) / (sd * math.sqrt(1 - phi ** 2)))
    e = np.concatenate(e_all)  # 12 000 innovations, 4-sigma bounds as above
    assert abs(e.mean()) < 4 / math.sqrt(len(e))
    assert abs(e.var() - 1) < 4 * math.sqrt(2 / len(e))


@pytest.mark.parametrize("name", ["id_test", "ood_wind"])
def test_reconstructed_position_matches_direct_jsbsim_position(tmp_path, name):
    eps, _ = _gen(tmp_path, [name], n=1)[name]
    ep = eps[0]
    err = np.hypot(ep.x[:, 9] - ep.extra["pn_direct"], ep.x[:, 10] - ep.extra["pe_direct"])
    rmse = float(np.sqrt(np.mean(err ** 2)))
    assert rmse < 0.05, rmse
    # the aircraft actually travelled (about 2 km), so the agreement is not trivial
    assert np.hypot(ep.x[-1, 9], ep.x[-1, 10]) > 1000
    np.testing.assert_allclose(ep.extra["pd_direct"], ep.x[:, 11] - ep.x[0, 11], atol=1e-9)


def test_ood_delay_applied_commands_lag_stored_commands_by_the_drawn_delay(tmp_path):
    eps, m = _gen(tmp_path, ["ood_delay", "id_test"], n=2)["ood_delay"]
    for ep, entry in zip(eps, m["episodes"], strict=True):
        d = entry["params"]["delay_steps"]
        assert 3 <= d <= 12
        applied = np.column_stack([ep.extra[f"applied_{c}"] for c in ("elevator", "aileron", "rudder", "throttle")])
        np.testing.assert_array_equal(applied[d:], ep.u[:-d])
        trim = entry["trim"]
        trim_cmd = [trim["elevator"], trim["aileron"], trim["rudder"], trim["throttle"]]
        np.testing.assert_array_equal(applied[:d], np.tile(trim_cmd, (d, 1)))
        # with the delay one step shorter or longer the columns would not match
        assert not np.array_equal(applied[d - 1:], ep.u[:-(d - 1)])
        assert not np.array_equal(applied[d + 1:], ep.u[:-(d + 1)])
    id_eps = read_episodes(tmp_path / "id_test.csv")
    for ep in id_eps:
        applied = np.column_stack([ep.extra[f"applied_{c}"] for c in ("elevator", "aileron", "rudder", "throttle")])
        np.testing.assert_array_equal(applied, ep.u)


def _residual(ep):
    r = ep.y - ep.x
    r[:, 6] = wrap_pi(r[:, 6])
    r[:, 8] = wrap_pi(r[:, 8])
    return r


def test_stored_noise_scales_with_the_multiplier(tmp_path):
    # Same preset, seed and episode with multiplier 1 and 3: identical clean states, and every
    # observation residual exactly three times larger.
    one = _gen(tmp_path / "one", ["ood_noise"], n=1, overrides={"ood_noise": {"obs_noise_multiplier": 1.0}})
    three = _gen(tmp_path / "three", ["ood_noise"], n=1)
    e1 = one["ood_noise"][0][0]
    e3, m3 = three["ood_noise"][0][0], three["ood_noise"][1]
    np.testing.assert_array_equal(e1.x, e3.x)
    np.testing.assert_array_equal(e1.obs_mask, e3.obs_mask)
    ok = e1.obs_mask == 1
    assert 0 < np.count_nonzero(~ok) < 0.05 * len(ok)  # some dropped rows (1 % nominal)
    assert np.all(np.isnan(e1.y[~ok]))
    r1, r3 = _residual(e1)[ok], _residual(e3)[ok]
    np.testing.assert_allclose(r3, 3.0 * r1, rtol=1e-6, atol=1e-9)
    # and the residual std matches the configured std (2001 samples: 4-sigma relative bound 4/sqrt(2n) = 6.3 %)
    std3 = np.asarray(m3["episodes"][0]["params"]["obs_noise_std"])
    assert m3["episodes"][0]["params"]["obs_noise_multiplier"] == 3.0
    np.testing.assert_allclose(r3.std(axis=0) / std3, 1.0, atol=0.07)
    base = np.asarray([m3["config"]["obs_noise_std"][k] for k in P.STATE_KEYS])
    np.testing.assert_allclose(std3, 3.0 * base * m3["episodes"][0]["params"]["obs_noise_level"])


def test_unknown_preset_gives_clear_error_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(P.PresetError, match="unknown preset `id_trian`"):
        D.generate(["id_trian"], out, progress=False)
    assert not out.exists()
    # through the command line: one UserError, exit status 2 (cli.main)
    assert main(["datagen", "--preset", "bogus", "--out", str(out), "--threads", "1", "--episodes", "1",
                 "--no-progress"]) == 2
    assert not out.exists()


@pytest.mark.parametrize("override, message", [
    ({"ood_wind": {"wind_std_mps": [2.5, 1.0]}}, "`wind_std_mps` has min 2.5 > max 1.0"),
    ({"ood_param": {"mass_scale": [1.2, 0.8]}}, "`mass_scale` has min 1.2 > max 0.8"),
    ({"id_train": {"wind_std_mps": [-0.1, 0.5]}}, "`wind_std_mps` must not be negative"),
    ({"id_train": {"obs_noise_std": {"u": -0.1}}}, "`obs_noise_std.u` is a standard deviation"),
    ({"ood_delay": {"delay_steps": [12, 3]}}, "`delay_steps` has min 12 > max 3"),
    ({"id_train": {"wind_speed": [0, 1]}}, "unknown setting `wind_speed`"),
])
def test_impossible_range_gives_clear_error_and_writes_nothing(tmp_path, override, message):
    out = tmp_path / "out"
    names = list(override)
    with pytest.raises(P.PresetError, match=message.replace("[", r"\[").replace("]", r"\]")):
        D.generate(names + ["id_val"], out, overrides=override, max_episodes=1, progress=False)
    assert not out.exists()
    cfg_file = tmp_path / "bad.json"
    cfg_file.write_text(json.dumps(override))
    assert main(["datagen", "--preset", "all", "--out", str(out), "--threads", "1", "--episodes", "1",
                 "--config", str(cfg_file), "--no-progress"]) == 2
    assert not out.exists()


def test_envelope_exit_is_redrawn_with_reason_logged(tmp_path):
    # trim airspeeds below 50 m/s leave this envelope at t = 0 and are redrawn
    over = {"id_val": {"envelope": {"airspeed_mps": [50.0, 70.0]}}}
    eps, m = _gen(tmp_path, ["id_val"], n=4, overrides=over)["id_val"]
    assert m["redraws_total"] > 0
    for entry in m["episodes"]:
        assert entry["redraw_count"] == len(entry["redraws"]) == entry["attempt"]
        for r in entry["redraws"]:
            assert r["reason"].startswith("airspeed") and "outside [50.0, 70.0]" in r["reason"]
        assert entry["envelope"]["airspeed_mps"][0] >= 50.0
    # redraws come from the seeded stream: the kept episode is the one drawn at that attempt
    cfg = P.resolve("id_val", over["id_val"])
    for entry in m["episodes"]:
        prm = D.sample_episode(cfg, D._rng(42, "id_val", entry["index"], entry["attempt"]))
        assert prm["trim_airspeed_mps"] == entry["params"]["trim_airspeed_mps"]


def test_episode_that_never_fits_the_envelope_fails_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    over = {"id_val": {"envelope": {"airspeed_mps": [80.0, 90.0]}, "max_redraws": 2}}
    with pytest.raises(RuntimeError, match="left the flight envelope in all 3 draws"):
        D.generate(["id_val"], out, overrides=over, max_episodes=1, workers=1, progress=False)
    assert not out.exists()


def test_mass_scale_scales_weight_and_inertia_and_keeps_cg():
    ref = C172x()
    ref.trim(50.0, 1000.0, 0.0)
    m0, cg0, J0 = ref.inertia_si()
    for k in (0.82, 1.18):
        s = C172x(mass_scale=k)
        s.trim(50.0, 1000.0, 0.0)
        m, cg, J = s.inertia_si()
        # 1e-6: the trim's few engine runs burn a trace of fuel (a few 1e-9 of the mass)
        assert abs(m / m0 - k) < 1e-6
        np.testing.assert_allclose(cg, cg0, atol=1e-6)
        np.testing.assert_allclose(J, k * J0, rtol=1e-6, atol=1e-3)


def test_aero_scale_multiplies_every_aero_force_and_moment_and_not_thrust():
    s = C172x()
    s.trim(50.0, 1000.0, 0.0)
    fdm = s._fdm
    names = ["forces/fbx-aero-lbs", "forces/fby-aero-lbs", "forces/fbz-aero-lbs",
             "moments/l-aero-lbsft", "moments/m-aero-lbsft", "moments/n-aero-lbsft"]
    fdm.suspend_integration()
    fdm.run()
    a = np.array([fdm[n] for n in names])
    thrust = fdm["forces/fbx-prop-lbs"]
    fdm["aero/scale-factor"] = 1.1
    fdm.run()
    b = np.array([fdm[n] for n in names])
    np.testing.assert_allclose(b, 1.1 * a, rtol=1e-9, atol=1e-9)
    assert fdm["forces/fbx-prop-lbs"] == pytest.approx(thrust, rel=1e-12)


def test_c172x_api_trim_holds_level_flight_and_density_scale_applies():
    s = C172x(density_scale=1.05)
    trim = s.trim(50.0, 1000.0, 1.0)
    assert set(trim) >= {"elevator", "aileron", "rudder", "throttle"}
    rho = s.air_data()["rho"]
    x = s.reset(50.0, 1000.0, 1.0)
    assert x.shape == (12,)
    u = np.array([trim["elevator"], trim["aileron"], trim["rudder"], trim["throttle"]])
    for _ in range(500):  # 10 s
        x = s.step(u, np.zeros(3))
    assert abs(x[0] - trim["u"]) < 0.05 and abs(x[6]) < 0.01 and abs(-x[11] - 1000.0) < 1.0
    assert abs(x[8] - 1.0) < 0.01
    assert math.hypot(x[9], x[10]) == pytest.approx(500.0, rel=0.01)
    ref = C172x()
    ref.trim(50.0, 1000.0, 1.0)
    assert rho / ref.air_data()["rho"] == pytest.approx(1.05, rel=1e-6)
    with pytest.raises(ValueError, match="controls must have shape"):
        s.step(np.zeros(3), np.zeros(3))


def test_small_elevator_command_moves_the_surface_fcs_hysteresis_bypassed():
    # Through the c172x FCS an elevator step of 0.03 stays inside the actuator's 0.05 rad
    # hysteresis band and does nothing; with the bypass it moves the surface by exactly the
    # FCS mapping and pitches the aircraft nose down (positive elevator = nose down).
    s = C172x()
    trim = s.trim(50.0, 1000.0, 0.0)
    s.reset(50.0, 1000.0, 0.0)
    u = np.array([trim["elevator"], trim["aileron"], trim["rudder"], trim["throttle"]])
    q0 = s.state()[4]
    du = np.array([0.03, 0.0, 0.0, 0.0])
    for _ in range(10):
        x = s.step(u + du, np.zeros(3))
    assert s._fdm["fcs/elevator-pos-rad"] == pytest.approx((trim["elevator"] + 0.03) * 23 * 0.01745, rel=1e-12)
    assert x[4] - q0 < -0.005


def test_surface_mapping_is_the_asymmetric_c172x_mapping():
    from ustar_train.c172x import surfaces_from_commands
    up = surfaces_from_commands(np.array([0.5, 0.5, 0.5, 0.5]))
    dn = surfaces_from_commands(np.array([-0.5, -0.5, -0.5, 1.5]))
    assert up["fcs/elevator-pos-rad"] == pytest.approx(0.5 * 23 * 0.01745)
    assert dn["fcs/elevator-pos-rad"] == pytest.approx(-0.5 * 28 * 0.01745)
    assert up["fcs/left-aileron-pos-rad"] == pytest.approx(0.5 * 15 * 0.01745)
    assert up["fcs/right-aileron-pos-rad"] == pytest.approx(-0.5 * 20 * 0.01745)
    assert up["fcs/effective-aileron-pos"] == pytest.approx(-dn["fcs/effective-aileron-pos"])
    assert up["fcs/rudder-pos-rad"] == pytest.approx(0.5 * 16 * 0.01745)
    assert dn["fcs/throttle-pos-norm"] == 1.0  # clipped to [0, 1]
    assert surfaces_from_commands(np.array([-1.0, 0, 0, 0]))["fcs/elevator-pos-rad"] == -0.34  # actuator clip


def test_reset_starts_moving_with_the_air_mass():
    s = C172x()
    trim = s.trim(50.0, 1000.0, -2.0)
    x = s.reset(50.0, 1000.0, -2.0, offsets={"u": 0.3}, wind_ned=np.array([2.0, -1.0, 0.0]))
    va = math.sqrt((trim["u"] + 0.3) ** 2 + trim["v"] ** 2 + trim["w"] ** 2)
    assert s.air_data()["airspeed"] == pytest.approx(va, rel=1e-6)
    assert x[8] == pytest.approx(-2.0) and x[9] == 0.0 and x[10] == 0.0


def test_initial_state_is_the_trim_plus_the_recorded_perturbation(tmp_path):
    from ustar_train.c172x import body_to_ned
    eps, m = _gen(tmp_path, ["id_test"], n=2)["id_test"]
    for ep, entry in zip(eps, m["episodes"], strict=True):
        tr, off = entry["trim"], entry["ic_offsets_applied"]
        x0 = ep.x[0]
        phi, theta, psi = tr["phi"] + off["phi"], tr["theta"] + off["theta"], tr["psi"] + off["psi"]
        np.testing.assert_allclose(x0[3:6], [off["p"], off["q"], off["r"]], atol=1e-9)
        np.testing.assert_allclose(x0[6:9], [phi, theta, float(wrap_pi(psi))], atol=1e-9)
        assert x0[11] == pytest.approx(-(1000.0 - off["pd"]), abs=1e-6)
        v_air = np.array([tr["u"] + off["u"], tr["v"] + off["v"], tr["w"] + off["w"]])
        v_ground = v_air + body_to_ned(phi, theta, psi).T @ ep.w[0]
        np.testing.assert_allclose(x0[0:3], v_ground, atol=1e-6)
        assert 42.0 <= v_air[0] <= 58.0 and -0.15 <= theta <= 0.15
        assert abs(off["psi"]) < 0.05 and abs(off["pd"]) < 5.0  # 5-sigma of 0.010 rad and 1 m
