"""Nominal c172x parameters for the compact 6DoF prior (docs/checkpoint-format.md, f6dof).

Every value comes from the aircraft definition shipped in the `jsbsim` package, converted to
SI at this boundary:
- mass and inertia: c172x is loaded in JSBSim and `inertia/*` is read after `run_ic()`
  (the empty airframe plus the point masses and full tanks of the shipped file);
- geometry: `metrics/Sw-sqft`, `metrics/bw-ft`, `metrics/cbarw-ft` after load;
- air density: JSBSim's standard atmosphere at the generator's 1000 m reference altitude;
- aerodynamic coefficients: read from c172x.xml, tables linearised over the clean-flight
  range (flaps 0, small alpha and beta) by least squares;
- thrust: `T = dt (T0 + T1 Va)` fitted by least squares to JSBSim's own engine/propeller
  thrust at full trims over 35-60 m/s;
- surface deflection limits: the FCS `aerosurface_scale` ranges of the c172x file.

`nominal_parameters()` returns the dict and a `source` text for model.json. The result is
cached in-process; the computation takes about a second.
"""

from __future__ import annotations

import functools
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch

from .physics import NOMINAL_KEYS, Physics

SLUG_TO_KG = 14.59390293720636
FT_TO_M = 0.3048
SLUGFT2_TO_KGM2 = SLUG_TO_KG * FT_TO_M**2
LBF_TO_N = 4.4482216152605
SLUGFT3_TO_KGM3 = SLUG_TO_KG / FT_TO_M**3
DEG = math.pi / 180.0
REF_ALTITUDE_M = 1000.0
# Linearisation ranges (rad): the clean-flight envelope the generator keeps to (alpha < 12 deg).
ALPHA_FIT = (-0.05, 0.12)
BETA_FIT = (-0.1, 0.1)


class PhysicsParamsError(RuntimeError):
    """The shipped aircraft definition does not have the structure this module reads."""


def _root_dir() -> Path:
    import jsbsim

    return Path(jsbsim.get_default_root_dir())


def _xml_path() -> Path:
    return _root_dir() / "aircraft" / "c172x" / "c172x.xml"


def _function(root: ET.Element, name: str, path: Path) -> ET.Element:
    for f in root.iter("function"):
        if f.get("name") == name:
            return f
    raise PhysicsParamsError(f"{path}: no <function name=\"{name}\">")


def _value(root: ET.Element, name: str, path: Path) -> float:
    f = _function(root, name, path)
    v = f.find(".//value")
    if v is None:
        raise PhysicsParamsError(f"{path}: function {name} has no <value>")
    return float(v.text)


def _table_1d(root: ET.Element, name: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    f = _function(root, name, path)
    td = f.find(".//tableData")
    if td is None:
        raise PhysicsParamsError(f"{path}: function {name} has no <tableData>")
    arr = np.array([[float(t) for t in line.split()] for line in td.text.strip().splitlines() if line.strip()])
    return arr[:, 0], arr[:, 1]


def _table_2d(td: ET.Element) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lines = [line.split() for line in td.text.strip().splitlines() if line.strip()]
    cols = np.array([float(t) for t in lines[0]])
    rows = np.array([float(line[0]) for line in lines[1:]])
    data = np.array([[float(t) for t in line[1:]] for line in lines[1:]])
    return rows, cols, data


def _slope(xs: np.ndarray, ys: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    """Least-squares line through the linear interpolant of (xs, ys) sampled on [lo, hi]."""
    grid = np.linspace(lo, hi, 41)
    yi = np.interp(grid, xs, ys)
    a, b = np.polyfit(grid, yi, 1)
    return float(a), float(b)


def _aero_from_xml(alpha_ref: float) -> tuple[dict[str, float], list[str]]:
    path = _xml_path()
    root = ET.parse(path).getroot()
    notes: list[str] = []
    p: dict[str, float] = {}
    # Lift: CLwbh(alpha) (stall-hysteresis column 0) + alpha * CLalpha_table(alpha_deg, beta=0, flaps 0).
    f = _function(root, "aero/coefficient/CLwbh", path)
    rows, _cols, data = _table_2d(f.find(".//tableData"))
    grid = np.linspace(*ALPHA_FIT, 41)
    cl = np.interp(grid, rows, data[:, 0])
    f = _function(root, "aero/coefficient/CLalpha", path)
    tds = {td.get("breakPoint"): td for td in f.iter("tableData")}
    if "0" not in tds:
        raise PhysicsParamsError(f"{path}: CLalpha has no flap breakPoint 0")
    r2, c2, d2 = _table_2d(tds["0"])
    beta0 = d2[:, int(np.argmin(np.abs(c2)))]
    cl = cl + grid * np.interp(grid / DEG, r2, beta0)
    p["CLa"], p["CL0"] = (float(v) for v in np.polyfit(grid, cl, 1))
    notes.append("CL0, CLa: least-squares line over alpha in [-0.05, 0.12] rad of "
                 "CLwbh(alpha) + alpha*CLalpha(alpha, beta=0, flaps 0)")
    p["CLq"] = _value(root, "aero/coefficient/CLq", path)
    p["CLde"] = _value(root, "aero/coefficient/CLDe", path)
    # Drag: CDo + CDwbh(alpha, flaps 0) fitted as CD0 + CDk * CL(alpha)^2 with the fitted CL line.
    cdo = _value(root, "aero/coefficient/CDo", path)
    f = _function(root, "aero/coefficient/CDwbh", path)
    rows, cols, data = _table_2d(f.find(".//tableData"))
    cd = cdo + np.interp(grid, rows, data[:, int(np.argmin(np.abs(cols)))])
    cln = p["CL0"] + p["CLa"] * grid
    A = np.stack([np.ones_like(grid), cln**2], axis=1)
    (cd0, cdk), *_ = np.linalg.lstsq(A, cd, rcond=None)
    p["CD0"], p["CDk"] = float(cd0), float(cdk)
    notes.append("CD0, CDk: least squares of CDo + CDwbh(alpha, flaps 0) = CD0 + CDk*CL^2 over the same alpha range "
                 "(CDDe |de| and CDbeta |beta| terms dropped: not in the compact form)")
    # Side force, moments: tables in beta are linear through 0; slopes over BETA_FIT.
    for key, fname in (("CYb", "CYb"), ("Clb", "Clb"), ("Cnb", "Cnb")):
        xs, ys = _table_1d(root, f"aero/coefficient/{fname}", path)
        p[key] = _slope(xs, ys, *BETA_FIT)[0]
    p["CYdr"] = _value(root, "aero/coefficient/CYdr", path)
    p["Clp"] = _value(root, "aero/coefficient/Clp", path)
    xs, ys = _table_1d(root, "aero/coefficient/Clr", path)
    p["Clr"] = float(np.interp(alpha_ref, xs, ys))
    notes.append(f"Clr: table value at the trim alpha {alpha_ref:.4f} rad")
    p["Clda"] = _value(root, "aero/coefficient/Clda", path)
    p["Cldr"] = _value(root, "aero/coefficient/Cldr", path)
    p["Cm0"] = _value(root, "aero/coefficient/Cmo", path)
    p["Cma"] = _value(root, "aero/coefficient/Cmalpha", path)
    p["Cmq"] = _value(root, "aero/coefficient/Cmq", path)
    p["Cmde"] = _value(root, "aero/coefficient/Cmde", path)
    p["Cnp"] = _value(root, "aero/coefficient/Cnp", path)
    p["Cnr"] = _value(root, "aero/coefficient/Cnr", path)
    p["Cnda"] = _value(root, "aero/coefficient/Cnda", path)
    p["Cndr"] = _value(root, "aero/coefficient/Cndr", path)
    notes.append("CYb, Clb, Cnb: slopes of the beta tables over [-0.1, 0.1] rad; CLq, CLde, CYdr, Clp, Clda, Cldr, "
                 "Cm0 (Cmo), Cma, Cmq, Cmde, Cnp, Cnr, Cnda, Cndr: <value> of the c172x.xml functions "
                 "(CLadot, Cmadot, CYda, CYp, CYr and flap terms are not in the compact form)")
    # Surface limits: FCS aerosurface_scale ranges (deg).
    fcs = {c.get("name"): c for c in root.iter("aerosurface_scale")}
    try:
        el = fcs["fcs/elevator-control"].find("range")
        left = fcs["fcs/left-aileron-control"].find("range")
        rud = None
        for c in root.iter("aerosurface_scale"):
            if c.find("output") is not None and c.find("output").text.strip() == "fcs/rudder-pos-rad":
                rud = c.find("range")
        if rud is None:
            raise KeyError("rudder")
    except (KeyError, AttributeError) as e:
        raise PhysicsParamsError(f"{path}: FCS aerosurface_scale not found ({e})") from None
    emin, emax = float(el.find("min").text), float(el.find("max").text)
    amin, amax = float(left.find("min").text), float(left.find("max").text)
    rmin, rmax = float(rud.find("min").text), float(rud.find("max").text)
    p["de_max_pos"], p["de_max_neg"] = emax * DEG, -emin * DEG
    # Effective aileron = (left - right)/2 with right driven by -cmd: |min| and max average.
    p["da_max_pos"] = p["da_max_neg"] = 0.5 * (amax - amin) * DEG
    p["dr_max_pos"], p["dr_max_neg"] = rmax * DEG, -rmin * DEG
    notes.append("surface limits: FCS aerosurface_scale ranges (elevator -28/+23 deg, "
                 "effective aileron (|-20|+15)/2 deg, rudder +-16 deg)")
    return p, notes


def _jsbsim_fdm():
    import jsbsim

    fdm = jsbsim.FGFDMExec(str(_root_dir()))
    fdm.set_debug_level(0)
    fdm.disable_output()
    fdm.load_model("c172x")
    fdm.set_output_filename(0, os.devnull)
    fdm.set_dt(1.0 / 120.0)
    return fdm


def _mass_geometry_thrust() -> tuple[dict[str, float], list[str], float]:
    fdm = _jsbsim_fdm()
    fdm["ic/h-sl-ft"] = REF_ALTITUDE_M / FT_TO_M
    fdm["ic/vt-fps"] = 50.0 / FT_TO_M
    fdm.run_ic()
    p = {
        "mass": fdm["inertia/mass-slugs"] * SLUG_TO_KG,
        "Ixx": fdm["inertia/ixx-slugs_ft2"] * SLUGFT2_TO_KGM2,
        "Iyy": fdm["inertia/iyy-slugs_ft2"] * SLUGFT2_TO_KGM2,
        "Izz": fdm["inertia/izz-slugs_ft2"] * SLUGFT2_TO_KGM2,
        "Ixz": fdm["inertia/ixz-slugs_ft2"] * SLUGFT2_TO_KGM2,
        "S": fdm["metrics/Sw-sqft"] * FT_TO_M**2,
        "b": fdm["metrics/bw-ft"] * FT_TO_M,
        "c": fdm["metrics/cbarw-ft"] * FT_TO_M,
        "rho": fdm["atmosphere/rho-slugs_ft3"] * SLUGFT3_TO_KGM3,
        "g": 9.80665,
    }
    # Full trim at 50 m/s: reference alpha (for the alpha-dependent Clr table) and the trim
    # state/commands used by `_trim_calibrate`.
    fdm["propulsion/set-running"] = -1
    try:
        fdm.do_trim(1)
    except Exception as e:  # noqa: BLE001 - jsbsim raises its own TrimFailureError
        raise PhysicsParamsError(f"c172x trim at 50 m/s failed: {e}") from None
    alpha_ref = float(fdm["aero/alpha-rad"])
    trim = {"x": [fdm["velocities/u-fps"] * FT_TO_M, fdm["velocities/v-fps"] * FT_TO_M,
                  fdm["velocities/w-fps"] * FT_TO_M,
                  0.0, 0.0, 0.0, fdm["attitude/phi-rad"], fdm["attitude/theta-rad"], 0.0, 0.0, 0.0, 0.0],
            "de": fdm["fcs/elevator-pos-rad"], "da": fdm["fcs/effective-aileron-pos"],
            "dr": fdm["fcs/rudder-pos-rad"], "throttle": fdm["fcs/throttle-pos-norm"]}
    p["_trim"] = trim  # type: ignore[assignment]
    # Thrust fit: JSBSim trims at 35..60 m/s (engine at steady state); thrust over throttle there.
    rows, target = [], []
    for va in (35.0, 40.0, 45.0, 50.0, 55.0, 60.0):
        f2 = _jsbsim_fdm()
        f2["ic/h-sl-ft"] = REF_ALTITUDE_M / FT_TO_M
        f2["ic/vt-fps"] = va / FT_TO_M
        f2.run_ic()
        f2["propulsion/set-running"] = -1
        try:
            f2.do_trim(1)
        except Exception as e:  # noqa: BLE001 - jsbsim raises its own TrimFailureError
            raise PhysicsParamsError(f"c172x trim at {va} m/s failed: {e}") from None
        th = f2["fcs/throttle-pos-norm"]
        v = f2["velocities/vt-fps"] * FT_TO_M
        rows.append([th, th * v])
        target.append(f2["propulsion/engine/thrust-lbs"] * LBF_TO_N)
    (t0, t1), *_ = np.linalg.lstsq(np.array(rows), np.array(target), rcond=None)
    p["T0"], p["T1"] = float(t0), float(t1)
    notes = [
        "mass, Ixx, Iyy, Izz, Ixz: JSBSim 1.3.3 c172x loaded, inertia/* read after run_ic "
        "(slug, slug ft^2 -> kg, kg m^2)",
        "S, b, c: metrics/Sw-sqft, bw-ft, cbarw-ft (ft -> m)",
        f"rho: JSBSim standard atmosphere at {REF_ALTITUDE_M:.0f} m; g: standard gravity 9.80665",
        "T0, T1: least squares of propulsion/engine/thrust-lbs (lbf -> N) = throttle*(T0 + T1*Va) "
        "over JSBSim full trims at Va = 35, 40, ..., 60 m/s, 1000 m (steady engine; throttle 0.60-0.83)",
    ]
    return p, notes, alpha_ref


def _trim_calibrate(p: dict, trim: dict) -> tuple[float, float]:
    """Shift CD0 and Cm0 so that the compact prior is in equilibrium (u_dot = q_dot = 0) at
    JSBSim's own 50 m/s trim. This absorbs, at the trim point, what the compact form lacks:
    the propeller pitching moment, the transfer of the aero moments from the aero reference
    point to the CG and the |de| / |beta| drag terms. Returns (dCD0, dCm0)."""
    x = torch.tensor([trim["x"]], dtype=torch.float64)
    e = trim["de"] / p["de_max_pos"] if trim["de"] >= 0 else trim["de"] / p["de_max_neg"]
    a = trim["da"] / p["da_max_pos"] if trim["da"] >= 0 else trim["da"] / p["da_max_neg"]
    r = trim["dr"] / p["dr_max_pos"] if trim["dr"] >= 0 else trim["dr"] / p["dr_max_neg"]
    u = torch.tensor([[e, a, r, trim["throttle"]]], dtype=torch.float64)
    w = torch.zeros(1, 3, dtype=torch.float64)
    with torch.no_grad():
        d = Physics(p).double()(x, u, w)[0]
    va = math.sqrt(sum(v * v for v in trim["x"][:3]))
    alpha = math.atan2(trim["x"][2], trim["x"][0])
    qs = 0.5 * p["rho"] * va * va * p["S"]
    dcd0 = float(d[0]) * p["mass"] / (qs * math.cos(alpha))
    dcm0 = -float(d[4]) * p["Iyy"] / (qs * p["c"])
    return dcd0, dcm0


@functools.lru_cache(maxsize=1)
def _compute() -> tuple[tuple[tuple[str, float], ...], str]:
    mg, notes1, alpha_ref = _mass_geometry_thrust()
    trim = mg.pop("_trim")
    aero, notes2 = _aero_from_xml(alpha_ref)
    p = {**mg, **aero}
    dcd0, dcm0 = _trim_calibrate(p, trim)
    p["CD0"] += dcd0
    p["Cm0"] += dcm0
    notes2.append(f"trim calibration: CD0 {dcd0:+.5f} and Cm0 {dcm0:+.5f} so that u_dot = q_dot = 0 "
                  "under this prior at JSBSim's 50 m/s trim "
                  "(absorbs the propeller pitching moment, the aero-reference-point-to-CG transfer "
                  "and the |de|, |beta| drag terms the compact form lacks; "
                  "the rolling and yawing moments of the propeller and of the lateral CG offset "
                  "(the c172x's 80 lb point mass at y = 144 in puts the CG 0.107 m right of the aero "
                  "reference point) have no term in the compact form and are left to the residual)")
    missing = [k for k in NOMINAL_KEYS if k not in p]
    if missing:
        raise PhysicsParamsError(f"nominal parameters missing: {missing}")
    bad = [k for k in NOMINAL_KEYS if not math.isfinite(p[k])]
    if bad:
        raise PhysicsParamsError(f"nominal parameters not finite: {bad}")
    source = f"from {_xml_path().name} of the jsbsim package: " + "; ".join(notes1 + notes2)
    return tuple((k, float(p[k])) for k in NOMINAL_KEYS), source


def nominal_parameters() -> tuple[dict[str, float], str]:
    """Return (parameters in SI keyed as docs/checkpoint-format.md `physics.nominal`, source text)."""
    items, source = _compute()
    return dict(items), source


if __name__ == "__main__":
    import json

    params, src = nominal_parameters()
    print(json.dumps(params, indent=1))
    print(src)
