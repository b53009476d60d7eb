"""A small JSBSim C172x simulator in SI units, shared by the data generator and test peers.

It wraps the `jsbsim` package's bundled c172x with the choices of the project's JSBSim
c172x notes (training/PROTOCOL.md gives them and their reasons): integration at 0.005 s
with 4 sub-steps per stored 0.02 s sample; a full trim; the flight-control system (with its
actuator hysteresis) bypassed after the trim, so surface positions are written straight
from the normalised commands with the c172x limits; mass/inertia, aerodynamic and air-density scale factors
applied at run time without touching the shipped aircraft files (the aerodynamic scale
uses a derived copy of c172x.xml written to a per-process temporary folder).

State vector (docs/data-format.md): [u, v, w, p, q, r, phi, theta, psi, pn, pe, pd];
controls [elevator, aileron, rudder, throttle] (JSBSim signs: positive elevator = nose
down, positive aileron = roll right, positive rudder = nose left); wind NED in m/s
(direction the air moves toward).
"""

from __future__ import annotations

import atexit
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .angles import wrap_pi

os.environ.setdefault("JSBSIM_DEBUG", "0")
import jsbsim  # noqa: E402 - JSBSIM_DEBUG must be set before jsbsim is imported

FT = 0.3048  # metres per foot
SLUG_FT2 = 1.3558179483314004  # kg m^2 per slug ft^2
LB_TO_SLUG = 1.0 / 32.174049
IN_TO_FT = 1.0 / 12.0
P_SL_STD_PSF = 2116.228  # JSBSim's standard sea-level pressure, psf
DEG = 0.01745  # the c172x FCS uses this gain for degrees -> radians; we mirror it exactly

# c172x FCS limits (c172x.xml <flight_control>): aerosurface_scale ranges (deg) and
# actuator clip limits (rad).
ELEVATOR_RANGE_DEG = (-28.0, 23.0)
ELEVATOR_CLIP_RAD = (-0.34, 0.34)
AILERON_RANGE_DEG = (-20.0, 15.0)
AILERON_CLIP_RAD = (-0.350, 0.260)
RUDDER_RANGE_DEG = (-16.0, 16.0)

AERO_SCALE_PROPERTY = "aero/scale-factor"
N_POINTMASS = 6

_derived_dir: Path | None = None


def jsbsim_version() -> str:
    """Version string of the installed JSBSim package."""
    return str(jsbsim.__version__)


def _root_dir() -> Path:
    return Path(jsbsim.get_default_root_dir())


def derived_aircraft_dir() -> Path:
    """Folder holding `c172x/c172x.xml` with every aero coefficient multiplied by `aero/scale-factor`.

    The copy is made once per process in a temporary folder (removed at exit); the shipped
    files are only read. The multiplier is inserted next to each `aero/qbar-area` inside
    `<aerodynamics>`: every coefficient of the six axes is a product containing exactly one
    `aero/qbar-area`, so all aero forces and moments scale exactly; propulsion is untouched.
    The copy also drops the model's `<output>` directives (a CSV file and two sockets).
    """
    global _derived_dir
    if _derived_dir is not None and (_derived_dir / "c172x" / "c172x.xml").is_file():
        return _derived_dir
    src = _root_dir() / "aircraft" / "c172x"
    text = (src / "c172x.xml").read_text(encoding="utf-8")
    a0, a1 = text.find("<aerodynamics>"), text.find("</aerodynamics>")
    if a0 < 0 or a1 < 0:
        raise RuntimeError(f"{src / 'c172x.xml'}: no <aerodynamics> section")
    aero = text[a0:a1]
    n_axes_fn = len(re.findall(r'<function name="aero/coefficient/', aero))
    new_aero, n_sub = re.subn(
        r"<property>\s*aero/qbar-area\s*</property>",
        f"<property>aero/qbar-area</property><property>{AERO_SCALE_PROPERTY}</property>",
        aero,
    )
    if n_sub != n_axes_fn or n_sub == 0:
        raise RuntimeError(
            f"{src / 'c172x.xml'}: expected one aero/qbar-area per aero coefficient, "
            f"found {n_sub} for {n_axes_fn} coefficients")
    # Declare the property so it exists (value 1) before any coefficient reads it.
    decl = f'<aerodynamics>\n      <property value="1.0">{AERO_SCALE_PROPERTY}</property>'
    new_aero = new_aero.replace("<aerodynamics>", decl, 1)
    derived = text[:a0] + new_aero + text[a1:]
    # drop the file/socket <output> directives (CSV file in the root folder, UDP to localhost)
    derived, _ = re.subn(r"\n[ \t]*<output name=.*?</output>", "", derived, flags=re.S)
    if "<output name=" in derived:
        raise RuntimeError(f"{src / 'c172x.xml'}: could not remove the <output> directives")
    out = Path(tempfile.mkdtemp(prefix="ustar-c172x-"))
    atexit.register(shutil.rmtree, out, True)
    dst = out / "c172x"
    shutil.copytree(src, dst)
    (dst / "c172x.xml").write_text(derived, encoding="utf-8")
    _derived_dir = out
    return out


def _scale(cmd: float, rng_deg: tuple[float, float]) -> float:
    """JSBSim aerosurface_scale (zero-centred, domain [-1, 1]) followed by the FCS gain."""
    return (cmd * rng_deg[1] if cmd >= 0.0 else -cmd * rng_deg[0]) * DEG


def _unscale(pos_rad: float, rng_deg: tuple[float, float]) -> float:
    x = pos_rad / DEG
    return x / rng_deg[1] if x >= 0.0 else -x / rng_deg[0]


def surfaces_from_commands(controls: np.ndarray) -> dict[str, float]:
    """Surface positions (rad) and throttle position for normalised commands, as the c172x FCS maps them.

    Commands are clipped to [-1, 1] (throttle [0, 1]); the asymmetric ranges are elevator
    -28/+23 deg, aileron -20/+15 deg (right aileron driven by the negated command),
    rudder +-16 deg; the actuator clips (elevator +-0.34 rad, aileron -0.35/+0.26 rad) apply.
    """
    de, da, dr, dt = (float(c) for c in controls)
    de = min(max(de, -1.0), 1.0)
    da = min(max(da, -1.0), 1.0)
    dr = min(max(dr, -1.0), 1.0)
    dt = min(max(dt, 0.0), 1.0)
    elev = min(max(_scale(de, ELEVATOR_RANGE_DEG), ELEVATOR_CLIP_RAD[0]), ELEVATOR_CLIP_RAD[1])
    left = min(max(_scale(da, AILERON_RANGE_DEG), AILERON_CLIP_RAD[0]), AILERON_CLIP_RAD[1])
    right = min(max(_scale(-da, AILERON_RANGE_DEG), AILERON_CLIP_RAD[0]), AILERON_CLIP_RAD[1])
    return {
        "fcs/elevator-pos-rad": elev,
        "fcs/left-aileron-pos-rad": left,
        "fcs/right-aileron-pos-rad": right,
        "fcs/effective-aileron-pos": 0.5 * (left - right),
        "fcs/rudder-pos-rad": _scale(dr, RUDDER_RANGE_DEG),
        "fcs/throttle-pos-norm": dt,
    }


def _pm_inertia(m: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Inertia tensor (about the origin) of point masses m[i] at r[i] (any consistent units)."""
    J = np.zeros((3, 3))
    for mi, ri in zip(m, r, strict=True):
        J += mi * (np.dot(ri, ri) * np.eye(3) - np.outer(ri, ri))
    return J


class C172x:
    """JSBSim c172x advanced in 0.02 s samples (default 4 sub-steps of 0.005 s), SI in and out.

    Args:
        dt_substep: JSBSim integration step in seconds (default 0.005).
        substeps: sub-steps per `step` call (default 4, so a step is 0.02 s).
        aero_scale: factor on every aerodynamic force and moment coefficient (default 1).
        mass_scale: factor on total mass and on the whole inertia tensor about an unchanged
            centre of gravity (default 1), realised by re-placing the six point masses.
        density_scale: factor on air density at every altitude, via the sea-level pressure
            `atmosphere/P-sl-psf` (default 1; temperature unchanged).

    Every `trim`/`reset` builds a fresh JSBSim instance, so no hidden state (actuator
    hysteresis, fuel burn, engine state) carries over from one episode to the next and the
    result does not depend on what ran before.
    """

    def __init__(self, dt_substep: float = 0.005, substeps: int = 4, aero_scale: float = 1.0,
                 mass_scale: float = 1.0, density_scale: float = 1.0) -> None:
        for name, v in (("dt_substep", dt_substep), ("aero_scale", aero_scale),
                        ("mass_scale", mass_scale), ("density_scale", density_scale)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"C172x: {name} must be a positive finite number, got {v!r}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"C172x: substeps must be a positive integer, got {substeps!r}")
        self.dt_substep = float(dt_substep)
        self.substeps = int(substeps)
        self.dt = self.dt_substep * self.substeps
        self.aero_scale = float(aero_scale)
        self.mass_scale = float(mass_scale)
        self.density_scale = float(density_scale)
        self._fdm = None
        self._origin: tuple[float, float, float] | None = None
        self.trim_result: dict[str, float] | None = None
        self.mass_properties: dict[str, float] | None = None

    # ------------------------------------------------------------------ set-up
    def _new_fdm(self):
        fdm = jsbsim.FGFDMExec(str(_root_dir()))
        fdm.set_debug_level(0)
        root = _root_dir()
        ok = fdm.load_model_with_paths("c172x", str(derived_aircraft_dir()), str(root / "engine"),
                                       str(root / "systems"))
        if not ok:
            raise RuntimeError("C172x: JSBSim could not load the derived c172x model")
        fdm.disable_output()  # before the first run_ic, so c172x writes no JSBout172B.csv
        fdm.set_dt(self.dt_substep)
        fdm[AERO_SCALE_PROPERTY] = self.aero_scale
        self._apply_mass_scale(fdm)
        return fdm

    def _apply_mass_scale(self, fdm) -> None:
        """Re-place the six point masses: total weight k*W0, CG unchanged, inertia about CG k*J0.

        JSBSim's inertia about the origin of the structural frame is J_o = J_rest + sum of the
        point-mass terms; with an unchanged CG and J_cg' = k J_cg, M' = k M, the targets are
        J_o' = k J_o and first moment k M c, so the point masses must carry mass
        k Mp + (k-1) M_rest, first moment k S_p + (k-1) S_rest and second moment likewise.
        They are placed as three pairs symmetric about their centroid along the principal
        axes of the required second-moment tensor (weights may be negative for small k).
        """
        k = self.mass_scale
        w = np.array([fdm[f"inertia/pointmass-weight-lbs[{i}]"] for i in range(N_POINTMASS)])
        r = np.array([[fdm[f"inertia/pointmass-location-{a}-inches[{i}]"] for a in "XYZ"]
                      for i in range(N_POINTMASS)])
        self.mass_properties = {"weight_lbs_nominal": float(fdm["inertia/weight-lbs"])}
        if k == 1.0:
            return
        fdm.run_ic()  # the mass balance is evaluated at the first run_ic
        W = fdm["inertia/weight-lbs"]
        cg = np.array([fdm["inertia/cg-x-in"], fdm["inertia/cg-y-in"], fdm["inertia/cg-z-in"]])
        # Work in lbs and inches; the tensor is in the structural frame of the point masses.
        Jcg = self._inertia_lb_in2(fdm)
        J_o = Jcg + _pm_inertia(np.array([W]), cg[None, :])
        Jp = _pm_inertia(w, r)
        Mp, Sp = w.sum(), (w[:, None] * r).sum(0)
        M_rest, S_rest, J_rest = W - Mp, W * cg - Sp, J_o - Jp
        Mt = k * Mp + (k - 1.0) * M_rest
        St = k * Sp + (k - 1.0) * S_rest
        Jt = k * Jp + (k - 1.0) * J_rest
        # second-moment tensor sum m r r^T from the inertia tensor: S2 = tr(J)/2 I - J
        S2 = 0.5 * np.trace(Jt) * np.eye(3) - Jt
        g = St / Mt
        Q = S2 - Mt * np.outer(g, g)
        mu, E = np.linalg.eigh(Q)
        if not (Mt > 0 and mu[-1] > 0):
            raise ValueError(f"C172x: mass_scale {k} cannot be realised with six point masses "
                             f"(point-mass total {Mt:.1f} lb, principal second moments {mu})")
        # pair j: two masses m_j at g +- a_j e_j, so 2 sum m_j = Mt and 2 m_j a_j^2 = mu_j.
        # Negative moments get negative pairs 100 in from g; positive pairs share the rest.
        a_neg = 100.0
        m_pair = np.where(mu < 0, mu / (2.0 * a_neg ** 2), 0.0)
        pos = mu > 0
        rest = 0.5 * Mt - m_pair.sum()
        m_pair[pos] = rest * mu[pos] / mu[pos].sum()
        a = np.sqrt(np.where(m_pair != 0, mu / (2.0 * np.where(m_pair != 0, m_pair, 1.0)), 0.0))
        for j in range(3):
            for s, i in ((1.0, 2 * j), (-1.0, 2 * j + 1)):
                loc = g + s * a[j] * E[:, j]
                fdm[f"inertia/pointmass-weight-lbs[{i}]"] = float(m_pair[j])
                for ax, val in zip("XYZ", loc, strict=True):
                    fdm[f"inertia/pointmass-location-{ax}-inches[{i}]"] = float(val)

    @staticmethod
    def _inertia_lb_in2(fdm) -> np.ndarray:
        """JSBSim's inertia about the CG in lb in^2, as the matrix the point-mass terms add to.

        Checked: moving a point mass changes the reported `inertia/i**-slugs_ft2` (products
        included, no sign change) exactly by the structural-frame point-mass formula.
        """
        c = 1.0 / (LB_TO_SLUG * IN_TO_FT ** 2)
        ixx, iyy, izz = (fdm[f"inertia/i{a}{a}-slugs_ft2"] for a in "xyz")
        ixy, ixz, iyz = fdm["inertia/ixy-slugs_ft2"], fdm["inertia/ixz-slugs_ft2"], fdm["inertia/iyz-slugs_ft2"]
        J = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        return J * c

    def inertia_si(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(mass kg, CG in structural metres, inertia about the CG in kg m^2 as JSBSim reports it)."""
        fdm = self._require()
        m = fdm["inertia/mass-slugs"] * 14.593902937206364
        cg = np.array([fdm[f"inertia/cg-{a}-in"] for a in "xyz"]) * 0.0254
        J = np.array([[fdm["inertia/ixx-slugs_ft2"], fdm["inertia/ixy-slugs_ft2"], fdm["inertia/ixz-slugs_ft2"]],
                      [fdm["inertia/ixy-slugs_ft2"], fdm["inertia/iyy-slugs_ft2"], fdm["inertia/iyz-slugs_ft2"]],
                      [fdm["inertia/ixz-slugs_ft2"], fdm["inertia/iyz-slugs_ft2"], fdm["inertia/izz-slugs_ft2"]]])
        return m, cg, J * SLUG_FT2

    def _require(self):
        if self._fdm is None:
            raise RuntimeError("C172x: call reset() (or trim()) first")
        return self._fdm

    # ------------------------------------------------------------------ trim
    def trim(self, airspeed_mps: float, altitude_m: float, heading_rad: float) -> dict[str, float]:
        """Full trim (JSBSim `do_trim(1)`) in still air at the given true airspeed, altitude (MSL) and heading.

        Builds a fresh JSBSim instance, starts the engine, applies the scale factors and trims
        with the FCS active; then reads the resulting surface positions and returns them as
        normalised commands (`elevator`, `aileron`, `rudder` in [-1, 1] including the trim
        deflection, `throttle` in [0, 1]) together with the trimmed state (`u`, `v`, `w` m/s,
        `phi`, `theta`, `psi`, `alpha` rad). Raises RuntimeError naming the condition on failure.
        """
        fdm = self._new_fdm()
        fdm["ic/h-sl-ft"] = altitude_m / FT
        fdm["ic/vt-fps"] = airspeed_mps / FT
        fdm["ic/gamma-deg"] = 0.0
        fdm["ic/psi-true-rad"] = float(heading_rad) % (2.0 * math.pi)
        fdm.run_ic()
        fdm["propulsion/set-running"] = -1
        fdm["atmosphere/P-sl-psf"] = self.density_scale * P_SL_STD_PSF
        for c in ("elevator", "aileron", "rudder"):
            fdm[f"fcs/{c}-cmd-norm"] = 0.0
        fdm["fcs/throttle-cmd-norm"] = 0.6
        fdm["fcs/mixture-cmd-norm"] = 1.0
        fdm.run()
        try:
            fdm.do_trim(1)
        except Exception as e:  # jsbsim.TrimFailureError
            raise RuntimeError(f"C172x: full trim failed at {airspeed_mps:.2f} m/s, {altitude_m:.1f} m, "
                               f"scales aero {self.aero_scale}, mass {self.mass_scale}, "
                               f"density {self.density_scale}: {e}") from None
        left, right = fdm["fcs/left-aileron-pos-rad"], fdm["fcs/right-aileron-pos-rad"]
        eff = 0.5 * (left - right)
        res = {
            "elevator": _unscale(fdm["fcs/elevator-pos-rad"], ELEVATOR_RANGE_DEG),
            # effective aileron = 0.5 (left - right) = 17.5 deg per unit command either way
            "aileron": eff / (0.5 * (AILERON_RANGE_DEG[1] - AILERON_RANGE_DEG[0]) * DEG),
            "rudder": _unscale(fdm["fcs/rudder-pos-rad"], RUDDER_RANGE_DEG),
            "throttle": fdm["fcs/throttle-pos-norm"],
            "u": fdm["velocities/u-fps"] * FT, "v": fdm["velocities/v-fps"] * FT, "w": fdm["velocities/w-fps"] * FT,
            "phi": fdm["attitude/phi-rad"], "theta": fdm["attitude/theta-rad"],
            "psi": float(wrap_pi(fdm["attitude/psi-rad"])), "alpha": fdm["aero/alpha-rad"],
            "airspeed": airspeed_mps, "altitude": altitude_m,
        }
        self._fdm = fdm
        self.trim_result = res
        return dict(res)

    # ------------------------------------------------------------------ episode
    def reset(self, airspeed_mps: float = 50.0, altitude_m: float = 1000.0, heading_rad: float = 0.0,
              offsets: dict[str, float] | None = None, wind_ned: np.ndarray | None = None,
              controls: np.ndarray | None = None) -> np.ndarray:
        """Trim, perturb and start an episode; returns the initial 12-state.

        `offsets` adds to the trimmed state: keys `u`, `v`, `w` (m/s, body), `p`, `q`, `r`
        (rad/s), `phi`, `theta`, `psi` (rad), `pd` (m, positive = lower). The body velocity is
        air-relative at the start: with `wind_ned` (m/s, default 0) the ground velocity is
        the perturbed air velocity plus the wind, so the aircraft starts moving with the air
        mass. The FCS is then disabled and the surfaces are set from `controls`
        (default: the trim commands). pn, pe are zero at the start.
        """
        trim = self.trim(airspeed_mps, altitude_m, heading_rad)
        fdm = self._fdm
        off = {k: 0.0 for k in ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "pd")}
        if offsets:
            unknown = set(offsets) - set(off)
            if unknown:
                raise ValueError(f"C172x.reset: unknown offset key(s) {sorted(unknown)}")
            off.update({k: float(v) for k, v in offsets.items()})
        wind = np.zeros(3) if wind_ned is None else np.asarray(wind_ned, dtype=np.float64)
        phi = trim["phi"] + off["phi"]
        theta = trim["theta"] + off["theta"]
        psi = trim["psi"] + off["psi"]
        v_air = np.array([trim["u"] + off["u"], trim["v"] + off["v"], trim["w"] + off["w"]])
        v_ground = v_air + _ned_to_body(phi, theta, psi) @ wind
        fdm["ic/h-sl-ft"] = (altitude_m - off["pd"]) / FT
        fdm["ic/phi-rad"] = phi
        fdm["ic/theta-rad"] = theta
        fdm["ic/psi-true-rad"] = psi % (2.0 * math.pi)
        fdm["ic/u-fps"], fdm["ic/v-fps"], fdm["ic/w-fps"] = (float(x) / FT for x in v_ground)
        fdm["ic/p-rad_sec"], fdm["ic/q-rad_sec"], fdm["ic/r-rad_sec"] = off["p"], off["q"], off["r"]
        fdm["simulation/models/FGFCS/enabled"] = 0
        fdm.run_ic()
        self._set_wind(wind)
        if controls is None:
            u0 = np.array([trim["elevator"], trim["aileron"], trim["rudder"], trim["throttle"]])
        else:
            u0 = controls
        self._set_controls(u0)
        # refresh the derived outputs (airspeed, alpha, ...) for the wind just set; dt = 0, no motion
        fdm.suspend_integration()
        fdm.run()
        fdm.resume_integration()
        self._origin = (fdm["position/lat-geod-rad"], fdm["position/long-gc-rad"], fdm["position/h-sl-meters"])
        return self.state()

    def _set_wind(self, wind_ned: np.ndarray) -> None:
        fdm = self._fdm
        fdm["atmosphere/wind-north-fps"] = float(wind_ned[0]) / FT
        fdm["atmosphere/wind-east-fps"] = float(wind_ned[1]) / FT
        fdm["atmosphere/wind-down-fps"] = float(wind_ned[2]) / FT

    def _set_controls(self, controls: np.ndarray) -> None:
        fdm = self._fdm
        for prop, val in surfaces_from_commands(controls).items():
            fdm[prop] = val

    def step(self, controls: np.ndarray, wind_ned: np.ndarray) -> np.ndarray:
        """Hold `controls` (normalised [elevator, aileron, rudder, throttle]) and `wind_ned` (m/s)
        for one 0.02 s sample (`substeps` JSBSim steps) and return the new 12-state."""
        fdm = self._require()
        controls = np.asarray(controls, dtype=np.float64)
        wind_ned = np.asarray(wind_ned, dtype=np.float64)
        if controls.shape != (4,) or wind_ned.shape != (3,):
            raise ValueError(f"C172x.step: controls must have shape (4,), wind (3,); "
                             f"got {controls.shape}, {wind_ned.shape}")
        if not (np.all(np.isfinite(controls)) and np.all(np.isfinite(wind_ned))):
            raise ValueError("C172x.step: non-finite control or wind value")
        self._set_controls(controls)
        self._set_wind(wind_ned)
        for _ in range(self.substeps):
            fdm.run()
        return self.state()

    def state(self) -> np.ndarray:
        """Current 12-state in SI: body ground velocity, body rates, Euler angles (phi, psi wrapped),
        pn, pe (m, geodetic position relative to the reset point, local north/east) and pd = -altitude MSL."""
        fdm = self._require()
        if self._origin:
            lat0, lon0, _h0 = self._origin
        else:
            lat0, lon0, _h0 = fdm["position/lat-geod-rad"], fdm["position/long-gc-rad"], 0.0
        pn, pe = geodetic_to_ne(fdm["position/lat-geod-rad"], fdm["position/long-gc-rad"],
                                fdm["position/h-sl-meters"], lat0, lon0, _h0)
        return np.array([
            fdm["velocities/u-fps"] * FT, fdm["velocities/v-fps"] * FT, fdm["velocities/w-fps"] * FT,
            fdm["velocities/p-rad_sec"], fdm["velocities/q-rad_sec"], fdm["velocities/r-rad_sec"],
            float(wrap_pi(fdm["attitude/phi-rad"])), fdm["attitude/theta-rad"], float(wrap_pi(fdm["attitude/psi-rad"])),
            pn, pe, -fdm["position/h-sl-meters"],
        ])

    def air_data(self) -> dict[str, float]:
        """True airspeed (m/s), angle of attack and sideslip (rad), altitude MSL (m): for envelope checks."""
        fdm = self._require()
        return {"airspeed": fdm["velocities/vt-fps"] * FT, "alpha": fdm["aero/alpha-rad"],
                "beta": fdm["aero/beta-rad"], "altitude": fdm["position/h-sl-meters"],
                "rho": fdm["atmosphere/rho-slugs_ft3"] * 515.3788184}


WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


def geodetic_to_ne(lat, lon, h, lat0, lon0, h0):
    """North/east distance (m) of (lat, lon, h) from (lat0, lon0, h0) along the ellipsoid's curvilinear
    coordinates (meridian and prime-vertical radii at the mid latitude, mean altitude): the frame in
    which integrating the NED velocity gives the position."""
    latm = 0.5 * (lat + lat0)
    hm = 0.5 * (h + h0)
    s = math.sin(latm)
    den = math.sqrt(1.0 - WGS84_E2 * s * s)
    rn = WGS84_A / den
    rm = WGS84_A * (1.0 - WGS84_E2) / den ** 3
    return (rm + hm) * (lat - lat0), (rn + hm) * math.cos(latm) * (lon - lon0)


def _ned_to_body(phi: float, theta: float, psi: float) -> np.ndarray:
    return body_to_ned(phi, theta, psi).T


def body_to_ned(phi, theta, psi) -> np.ndarray:
    """ZYX Euler rotation matrix R_b^n (body FRD to NED)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct],
    ])
