"""The nominal prior against JSBSim's own c172x at its 50 m/s trim: what the compact form
(Appendix A.1) leaves out, measured moment by moment (training/PROTOCOL.md, the prior's row)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ustar_train.c172x import FT, IN_TO_FT, C172x
from ustar_train.physics import Physics
from ustar_train.physics_params import LBF_TO_N, nominal_parameters

LBF_FT = LBF_TO_N * FT  # N m per lbf ft
INCH = IN_TO_FT * FT  # m per inch
ROLL_COEFFICIENTS = ("Clb", "Clp", "Clr", "Clda", "Cldr")


@pytest.fixture(scope="module")
def trimmed():
    """(JSBSim FDM at the trim, the prior's body moments there in N m)."""
    ac = C172x()
    t = ac.trim(50.0, 1000.0, 0.0)
    nom, _ = nominal_parameters()
    phys = Physics(nom).double()
    x = torch.tensor([[t["u"], t["v"], t["w"], 0, 0, 0, t["phi"], t["theta"], t["psi"], 0, 0, -1000.0]],
                     dtype=torch.float64)
    u = torch.tensor([[t["elevator"], t["aileron"], t["rudder"], t["throttle"]]], dtype=torch.float64)
    with torch.no_grad():
        omdot = phys(x, u, torch.zeros(1, 3, dtype=torch.float64))[0, 3:].numpy()
    return ac._fdm, phys._J @ omdot  # rates are zero at the trim: M = J omega_dot


def test_prior_roll_bias_is_the_lateral_cg_offset_and_the_propeller(trimmed):
    """Regression for PROTOCOL's old account of the prior's roll bias (-0.52 rad/s^2 at the
    trim), which named the propeller's rolling moment alone: that is 282 N m, a fifth of it."""
    fdm, prior = trimmed
    coeff = sum(fdm[f"aero/coefficient/{k}"] for k in ROLL_COEFFICIENTS) * LBF_FT
    # the prior's aerodynamic rolling moment is JSBSim's coefficient sum (about the aero reference point)
    assert prior[0] == pytest.approx(coeff, rel=1e-3)
    # JSBSim moves the aero force to the CG, which sits to the right of the aero reference
    # point because of the c172x's 80 lb point mass at y = 144 in
    force = np.array([fdm[f"forces/fb{k}-aero-lbs"] for k in "xyz"]) * LBF_TO_N
    cg = np.array([fdm[f"inertia/cg-{k}-in"] for k in "xyz"])
    arp = np.array([fdm[f"metrics/aero-rp-{k}-in"] for k in "xyz"])
    assert cg[1] * INCH > 0.1 and arp[1] == 0.0
    arm = (arp - cg) * INCH * np.array([-1.0, 1.0, -1.0])  # structural (x aft, z up) to body FRD
    transfer = np.cross(arm, force)
    assert fdm["moments/l-aero-lbsft"] * LBF_FT == pytest.approx(coeff + transfer[0], rel=1e-6)
    prop = fdm["moments/l-prop-lbsft"] * LBF_FT
    # trimmed: coefficients + transfer + propeller = 0, and the transfer is the larger missing part
    assert abs(coeff + transfer[0] + prop) < 1e-3 * abs(coeff)
    assert transfer[0] > 3.0 * prop > 0.0
    # so the prior's roll acceleration at the trim is what the two missing moments would cancel
    Ixx = nominal_parameters()[0]["Ixx"]
    assert prior[0] / Ixx == pytest.approx(-(transfer[0] + prop) / Ixx, rel=2e-3)
    assert prior[0] / Ixx == pytest.approx(-0.52, abs=0.01)


def test_prior_pitch_and_axial_balance_hold_at_the_trim(trimmed):
    """The CD0 / Cm0 trim calibration (physics_params._trim_calibrate) leaves no pitch or
    axial acceleration at the trim it was fitted to, although the same two missing moments
    act in pitch (the transfer about +1160 N m)."""
    fdm, prior = trimmed
    assert abs(prior[1]) / nominal_parameters()[0]["Iyy"] < 1e-3
    assert abs(fdm["moments/m-aero-lbsft"] + fdm["moments/m-prop-lbsft"]) * LBF_FT < 1.0
