"""The hard physics of the model: the compact 6DoF prior `f6dof` (paper Appendix A.1) and
the rigid-body kinematics `h_kin`, as docs/checkpoint-format.md writes them.

Python twin of the Rust src/model/physics.rs: `Physics` holds the nominal parameters
(`NOMINAL_KEYS`, the model.json `physics.nominal` block) and the seven learned global
log-scales (`SCALE_NAMES`). The nominal values themselves are computed in physics_params.py,
which imports this module and is never imported by it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

SCALE_NAMES = ["lift", "drag", "side", "thrust", "roll", "pitch", "yaw"]

NOMINAL_KEYS = [
    "mass", "Ixx", "Iyy", "Izz", "Ixz", "S", "b", "c", "rho", "g",
    "CL0", "CLa", "CLq", "CLde", "CD0", "CDk", "CYb", "CYdr", "Clb", "Clp", "Clr", "Clda",
    "Cldr", "Cm0", "Cma", "Cmq", "Cmde", "Cnb", "Cnp", "Cnr", "Cnda", "Cndr", "T0", "T1",
    "de_max_pos", "de_max_neg", "da_max_pos", "da_max_neg", "dr_max_pos", "dr_max_neg",
]


def rotation_body_to_ned(phi: torch.Tensor, theta: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
    """R = Rz(psi) Ry(theta) Rx(phi), shape [..., 3, 3]."""
    cph, sph = torch.cos(phi), torch.sin(phi)
    cth, sth = torch.cos(theta), torch.sin(theta)
    cps, sps = torch.cos(psi), torch.sin(psi)
    r00 = cth * cps
    r01 = sph * sth * cps - cph * sps
    r02 = cph * sth * cps + sph * sps
    r10 = cth * sps
    r11 = sph * sth * sps + cph * cps
    r12 = cph * sth * sps - sph * cps
    r20 = -sth
    r21 = sph * cth
    r22 = cph * cth
    return torch.stack([torch.stack([r00, r01, r02], -1), torch.stack([r10, r11, r12], -1),
                        torch.stack([r20, r21, r22], -1)], -2)


def h_kin(x: torch.Tensor) -> torch.Tensor:
    """Hard kinematics: [phi_dot, theta_dot, psi_dot, pn_dot, pe_dot, pd_dot] of state x [..., 12]."""
    u, v, w, p, q, r, phi, theta, psi = (x[..., i] for i in range(9))
    cph, sph = torch.cos(phi), torch.sin(phi)
    cth = torch.cos(theta)
    cth = torch.where(cth >= 0, cth.clamp(min=1e-4), cth.clamp(max=-1e-4))
    tth = torch.sin(theta) / cth
    qs_rc = q * sph + r * cph
    phid = p + tth * qs_rc
    thd = q * cph - r * sph
    psid = qs_rc / cth
    R = rotation_body_to_ned(phi, theta, psi)
    vel = torch.stack([u, v, w], -1).unsqueeze(-1)
    pos = (R @ vel).squeeze(-1)
    return torch.cat([torch.stack([phid, thd, psid], -1), pos], -1)


class Physics(nn.Module):
    """Compact 6DoF prior f6dof (Appendix A.1) with global learnable log-scales (7)."""

    def __init__(self, nominal: dict[str, float]):
        super().__init__()
        missing = [k for k in NOMINAL_KEYS if k not in nominal]
        if missing:
            raise ValueError(f"physics nominal parameters missing: {missing}")
        self.P = {k: float(nominal[k]) for k in NOMINAL_KEYS}
        self.log_scales = nn.Parameter(torch.zeros(len(SCALE_NAMES)))
        P = self.P
        J = np.array([[P["Ixx"], 0.0, -P["Ixz"]], [0.0, P["Iyy"], 0.0], [-P["Ixz"], 0.0, P["Izz"]]])
        self._J = J
        self._Jinv = np.linalg.inv(J)

    def forward(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Body acceleration and angular acceleration [..., 6] at state x, control u, wind w."""
        P = self.P
        lam = torch.exp(self.log_scales).to(x.dtype)
        l_lift, l_drag, l_side, l_thr, l_roll, l_pitch, l_yaw = (lam[i] for i in range(7))
        vb = x[..., 0:3]
        om = x[..., 3:6]
        phi, theta, psi = x[..., 6], x[..., 7], x[..., 8]
        e, a, rr, thr = u[..., 0], u[..., 1], u[..., 2], u[..., 3]
        de = torch.where(e >= 0, e * P["de_max_pos"], e * P["de_max_neg"])
        da = torch.where(a >= 0, a * P["da_max_pos"], a * P["da_max_neg"])
        dr = torch.where(rr >= 0, rr * P["dr_max_pos"], rr * P["dr_max_neg"])
        R = rotation_body_to_ned(phi, theta, psi)
        w_body = (R.transpose(-1, -2) @ w.unsqueeze(-1)).squeeze(-1)
        vr = vb - w_body
        ur, vvr, wr = vr[..., 0], vr[..., 1], vr[..., 2]
        Va = torch.sqrt((vr * vr).sum(-1)).clamp(min=1.0)
        alpha = torch.atan2(wr, ur)
        beta = torch.asin((vvr / Va).clamp(-1.0, 1.0))
        qbar = 0.5 * P["rho"] * Va * Va
        p, q, r = om[..., 0], om[..., 1], om[..., 2]
        ph = p * P["b"] / (2 * Va)
        qh = q * P["c"] / (2 * Va)
        rh = r * P["b"] / (2 * Va)
        CLn = P["CL0"] + P["CLa"] * alpha + P["CLq"] * qh + P["CLde"] * de
        CL = l_lift * CLn
        CD = l_drag * (P["CD0"] + P["CDk"] * CLn * CLn)
        CY = l_side * (P["CYb"] * beta + P["CYdr"] * dr)
        Cl = l_roll * (P["Clb"] * beta + P["Clp"] * ph + P["Clr"] * rh + P["Clda"] * da + P["Cldr"] * dr)
        Cm = l_pitch * (P["Cm0"] + P["Cma"] * alpha + P["Cmq"] * qh + P["Cmde"] * de)
        Cn = l_yaw * (P["Cnb"] * beta + P["Cnp"] * ph + P["Cnr"] * rh + P["Cnda"] * da + P["Cndr"] * dr)
        T = l_thr * thr * (P["T0"] + P["T1"] * Va)
        qS = qbar * P["S"]
        sa, ca = torch.sin(alpha), torch.cos(alpha)
        Fx = qS * (CL * sa - CD * ca) + T
        Fy = qS * CY
        Fz = qS * (-CL * ca - CD * sa)
        F = torch.stack([Fx, Fy, Fz], -1)
        M = torch.stack([qS * P["b"] * Cl, qS * P["c"] * Cm, qS * P["b"] * Cn], -1)
        g = P["g"]
        cth = torch.cos(theta)
        grav = g * torch.stack([-torch.sin(theta), cth * torch.sin(phi), cth * torch.cos(phi)], -1)
        vdot = F / P["mass"] - torch.cross(om, vb, dim=-1) + grav
        J = torch.as_tensor(self._J, dtype=x.dtype, device=x.device)
        Jinv = torch.as_tensor(self._Jinv, dtype=x.dtype, device=x.device)
        Jom = om @ J.T
        omdot = (M - torch.cross(om, Jom, dim=-1)) @ Jinv.T
        return torch.cat([vdot, omdot], -1)
