"""The U-STAR-PIML model and its baselines E1-E5 (paper §3, Appendix A.1).

The forward pass is exactly the one written in docs/checkpoint-format.md, which the Rust
predictor implements too: normalised window features [z, dz], a one-layer GRU encoder,
residual / gate / log-variance heads, the compact 6DoF prior `f6dof` with learnable global
log-scales, a global physics coefficient tau = sigmoid(tau_logit), hard attitude and
position kinematics `h_kin`, forward Euler (or RK4) and psi/phi wrapping. The prior and the
kinematics are in physics.py, the wrap in angles.py.

The variant (e1..e8) decides which components exist (e6-e8 use the Fourier neural operator
encoder of fno.py in place of the GRU); only their tensors are in the
state_dict. The module runs in float32 for training and in float64 (`model.double()`) for
evaluation and export. Scalers are buffers fitted on id_train (`fit_scalers`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from .angles import wrap, wrap_np
from .fno import FNOEncoder
from .gru_fused import gru_last
from .physics import Physics, h_kin

STATE_DIM, CONTROL_DIM, WIND_DIM = 12, 4, 3
FEAT_DIM = STATE_DIM + CONTROL_DIM + WIND_DIM  # 19
INNOV_DIM = 6  # the prior's innovation: body and angular accelerations (`UStarModel.innovation`)
VARIANTS = ("e1", "e2", "e3", "e4", "e5", "e6", "e7", "e8")

COMPONENTS = {
    "e1": {"physics": True, "residual": False, "gate": False, "tau": False, "logvar": False},
    "e2": {"physics": False, "residual": True, "gate": False, "tau": False, "logvar": False},
    "e3": {"physics": True, "residual": True, "gate": False, "tau": True, "logvar": False},
    "e4": {"physics": True, "residual": True, "gate": True, "tau": True, "logvar": False},
    "e5": {"physics": True, "residual": True, "gate": True, "tau": True, "logvar": True},
    # operator variants (paper Table 4): the FNO encoder (fno.py) in place of the GRU
    "e6": {"physics": False, "residual": True, "gate": False, "tau": False, "logvar": False},
    "e7": {"physics": True, "residual": True, "gate": True, "tau": True, "logvar": False},
    "e8": {"physics": True, "residual": True, "gate": True, "tau": True, "logvar": False},
}
#: The temporal encoder of each variant: "gru" (docs/checkpoint-format.md §3) or "fno" (§3b).
ENCODERS = {v: ("fno" if v in ("e6", "e7", "e8") else "gru") for v in VARIANTS}
#: How each variant fuses the branches (checkpoint-format.md §7): e6 is data-only like e2,
#: e7/e8 gated like e4/e5.
FUSION = {"e1": "e1", "e2": "e2", "e3": "e3", "e4": "e4", "e5": "e5", "e6": "e2", "e7": "e4", "e8": "e4"}


@dataclass
class ModelConfig:
    """Architecture hyper-parameters (model.json `architecture`). Defaults are the contract's."""

    variant: str = "e5"
    history: int = 50
    dt: float = 0.02
    hidden_size: int = 64
    head_hidden: int = 64
    gate_floor: float = 0.02
    logvar_clip: tuple[float, float] = (-12.0, 6.0)
    integrator: str = "euler"
    tau_init: float = 0.35
    fno_width: int = 32
    fno_modes: int = 8
    fno_layers: int = 2
    #: the encoder also reads the prior's innovation at every window step (GRU only; off:
    #: the paper's inputs). Cards carry the key only when it is on.
    innovation: bool = False
    #: with `innovation`, the last window sample's innovation also enters the derivative
    #: through a learned per-state gain, `innovation_gain` (a disturbance held over one
    #: step; off: none). Cards carry the key only when it is on.
    innovation_hold: bool = False
    #: with `innovation`, a window sample with no innovation of its own (a prediction, or a
    #: hidden one) carries the warm start's: the mean over the window's measured steps, or in a
    #: rollout over its warm start's (off: zero). Cards carry the key only when it is on.
    innovation_context: bool = False
    nominal: dict[str, float] = field(default_factory=dict)

    def encoder(self) -> str:
        """The temporal encoder of the variant: "gru" or "fno"."""
        self.components()
        return ENCODERS[self.variant]

    def components(self) -> dict[str, bool]:
        """Which components (physics, residual, gate, tau, logvar) the variant has."""
        if self.variant not in COMPONENTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of {VARIANTS}")
        return dict(COMPONENTS[self.variant])

    def architecture(self) -> dict:
        """The model.json `architecture` block."""
        d = asdict(self)
        d.pop("nominal")
        d.pop("variant")
        if self.encoder() == "fno":  # GRU cards keep the keys they always had
            d["encoder"] = "fno"
        else:
            for k in ("fno_width", "fno_modes", "fno_layers"):
                d.pop(k)
        for k in ("innovation", "innovation_hold", "innovation_context"):
            if not d[k]:
                d.pop(k)
        d["logvar_clip"] = list(self.logvar_clip)
        return {"state_dim": STATE_DIM, "control_dim": CONTROL_DIM, "wind_dim": WIND_DIM, **d,
                "components": self.components()}


class Scaler(nn.Module):
    """Training-set scalers S_x, S_u, S_w, S_xdot as buffers (`scaler.*` in the state_dict)."""

    def __init__(self):
        super().__init__()
        for name, n in (("x", STATE_DIM), ("u", CONTROL_DIM), ("w", WIND_DIM), ("xdot", STATE_DIM)):
            self.register_buffer(f"{name}_mean", torch.zeros(n))
            self.register_buffer(f"{name}_scale", torch.ones(n))

    def set(self, name: str, mean: np.ndarray, scale: np.ndarray) -> None:
        """Set scaler `name` (x, u, w or xdot); every scale must be finite and positive."""
        scale = np.asarray(scale, dtype=np.float64)
        if np.any(~np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(f"scaler {name}: scale must be finite and positive, got {scale}")
        getattr(self, f"{name}_mean").copy_(torch.as_tensor(np.asarray(mean, dtype=np.float64)))
        getattr(self, f"{name}_scale").copy_(torch.as_tensor(scale))


def _mlp(n_in: int, n_hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_hidden), nn.Tanh(), nn.Linear(n_hidden, n_out))


class UStarModel(nn.Module):
    """E1-E8 (docs/checkpoint-format.md). `forward(xw, uw, ww)` takes windows [B, H, *]."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        comp = cfg.components()
        self.comp = comp
        if cfg.integrator not in ("euler", "rk4"):
            raise ValueError(f"integrator must be 'euler' or 'rk4', got {cfg.integrator!r}")
        self.scaler = Scaler()
        if cfg.innovation and not (comp["residual"] and comp["physics"] and cfg.encoder() == "gru"):
            raise ValueError(f"innovation inputs need a GRU residual and a physics prior; {cfg.variant} has not both")
        if cfg.innovation_hold and not cfg.innovation:
            raise ValueError("innovation_hold needs innovation inputs")
        if cfg.innovation_context and not cfg.innovation:
            raise ValueError("innovation_context needs innovation inputs")
        n_in = 2 * FEAT_DIM + (INNOV_DIM if cfg.innovation else 0)
        if comp["residual"] and cfg.encoder() == "fno":
            self.encoder = FNOEncoder(cfg.history, 2 * FEAT_DIM, cfg.fno_width, cfg.fno_modes, cfg.fno_layers,
                                      cfg.hidden_size)
            self.residual_head = _mlp(cfg.hidden_size, cfg.head_hidden, 6)
        elif comp["residual"]:
            self.encoder = nn.GRU(n_in, cfg.hidden_size, batch_first=True)
            self.residual_head = _mlp(cfg.hidden_size, cfg.head_hidden, 6)
        if comp["gate"]:
            self.gate_head = _mlp(cfg.hidden_size + FEAT_DIM, cfg.head_hidden, 6)
        if comp["logvar"]:
            self.logvar_head = _mlp(cfg.hidden_size + FEAT_DIM, cfg.head_hidden, STATE_DIM)
            self.logvar_offset = nn.Parameter(torch.zeros(STATE_DIM))
        if comp["tau"]:
            t = cfg.tau_init
            self.tau_logit = nn.Parameter(torch.tensor(math.log(t / (1 - t))))
        if comp["physics"]:
            self.physics = Physics(cfg.nominal)
        if cfg.innovation_hold:
            self.innovation_gain = nn.Parameter(torch.ones(INNOV_DIM))

    # ---- parameter groups -------------------------------------------------------------
    def mean_parameters(self) -> list[nn.Parameter]:
        """Every parameter of the mean predictor (all but the log-variance head)."""
        return [p for n, p in self.named_parameters() if not n.startswith(("logvar_head.", "logvar_offset"))]

    def uncertainty_parameters(self) -> list[nn.Parameter]:
        """Parameters of the log-variance head (trained alone in stages 5-6)."""
        return [p for n, p in self.named_parameters() if n.startswith(("logvar_head.", "logvar_offset"))]

    def tau(self) -> torch.Tensor:
        """The global physics coefficient sigmoid(tau_logit)."""
        return torch.sigmoid(self.tau_logit)

    # ---- forward ---------------------------------------------------------------------------
    def features(self, xw: torch.Tensor, uw: torch.Tensor, ww: torch.Tensor,
                 measured: torch.Tensor | None = None, context: torch.Tensor | None = None) -> torch.Tensor:
        """g_k = [z_k, dz_k] for every window step, shape [B, H, 38]; with `innovation`,
        [z_k, dz_k, i_k], shape [B, H, 44] (`innovation`; `measured` as there)."""
        s = self.scaler
        xt = xw[:, -1:, :]
        zx_a = (xw[..., :9] - s.x_mean[:9]) / s.x_scale[:9]
        zx_p = (xw[..., 9:] - xt[..., 9:]) / s.x_scale[9:]
        zu = (uw - s.u_mean) / s.u_scale
        zwd = (ww - s.w_mean) / s.w_scale
        z = torch.cat([zx_a, zx_p, zu, zwd], -1)
        dz = torch.zeros_like(z)
        d = z[:, 1:] - z[:, :-1]
        ang = wrap(xw[:, 1:, 6:9] - xw[:, :-1, 6:9]) / s.x_scale[6:9]
        d = torch.cat([d[..., :6], ang, d[..., 9:]], -1)
        dz = torch.cat([dz[:, :1], d], 1)
        if not self.cfg.innovation:
            return torch.cat([z, dz], -1)
        return torch.cat([z, dz, self.innovation(xw, uw, ww, measured, context)], -1)

    def innovation(self, xw: torch.Tensor, uw: torch.Tensor, ww: torch.Tensor,
                   measured: torch.Tensor | None = None, context: torch.Tensor | None = None) -> torch.Tensor:
        """i_k = ((x_k - x_{k-1}) / dt - f6dof(x_{k-1}, u_{k-1}, w_{k-1}))[:6] / S_xdot[:6], zero at k = 0.

        What the prior (with its learned scales, without tau) missed over each recorded step
        of the window: the accelerations a disturbance observer would estimate. Shape [B, H, 6].
        `measured` [B, H] (None: every sample) marks the recorded samples; i_k is zero unless
        samples k-1 and k are both recorded, so a rollout's predictions carry none (they
        would feed the model's own residual back as a measurement). With `innovation_context`
        those steps carry `context` [B, 6] when given (a rollout's: `warm_context`), else the
        mean of the window's measured steps, or where it has none (training's hidden windows)
        of all its steps: the estimate a rollout's warm start would have handed on.
        """
        B, H = xw.shape[:2]
        prev = (xw[:, :-1].reshape(-1, STATE_DIM), uw[:, :-1].reshape(-1, CONTROL_DIM),
                ww[:, :-1].reshape(-1, WIND_DIM))
        f = self.physics(*prev).reshape(B, H - 1, INNOV_DIM)
        i = ((xw[:, 1:, :INNOV_DIM] - xw[:, :-1, :INNOV_DIM]) / self.cfg.dt - f) / self.scaler.xdot_scale[:INNOV_DIM]
        if measured is not None:
            both = (measured[:, 1:] * measured[:, :-1]).to(i.dtype).unsqueeze(-1)
            if self.cfg.innovation_context and context is None:
                n = both.sum(1)
                context = torch.where(n > 0, (i * both).sum(1) / n.clamp(min=1.0), i.mean(1))
            i = i * both
            if self.cfg.innovation_context:
                i = i + (1.0 - both) * context.unsqueeze(1)
        return torch.cat([torch.zeros_like(i[:, :1]), i], 1)

    def _F(self, x, u, w, res, alpha, phys=None, hold=None):
        """Fused derivative F(x) [B, 12] with res, alpha (and `hold`) held fixed (for RK4 stages).

        `phys`, when given, is `self.physics(x, u, w)` already computed (at x = x_t). `hold`
        (`innovation_hold`): `innovation_gain * i_t` [B, 6], added to the dynamic states.
        """
        v = FUSION[self.cfg.variant]
        if v != "e2" and phys is None:
            phys = self.physics(x, u, w)
        if v == "e1":
            dyn = phys
        elif v == "e2":
            dyn = res
        elif v == "e3":
            dyn = self.tau() * phys + res
        else:
            dyn = self.tau() * phys + alpha * res
        if hold is not None:
            dyn = dyn + hold
        return torch.cat([dyn, h_kin(x)], -1)

    def _integrate(self, F, xt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        dt = self.cfg.dt
        if self.cfg.integrator == "euler":
            xdot = F(xt)
        else:
            k1 = F(xt)
            k2 = F(xt + 0.5 * dt * k1)
            k3 = F(xt + 0.5 * dt * k2)
            k4 = F(xt + dt * k3)
            xdot = (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
        mu = xt + dt * xdot
        mu = torch.cat([mu[:, :6], wrap(mu[:, 6:7]), mu[:, 7:8], wrap(mu[:, 8:9]), mu[:, 9:]], -1)
        return mu, xdot

    def forward(self, xw: torch.Tensor, uw: torch.Tensor, ww: torch.Tensor,
                logvar: bool = True, measured: torch.Tensor | None = None,
                context: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One step. Returns mean, xdot, and when present res, gate, gate_raw, logvar, phys, tau.

        `logvar=False` skips the log-variance head (the rollout loss does not use it).
        `measured` [B, H]: which window samples are recorded (`innovation`; None: all);
        `context` [B, 6]: what the others carry (`innovation_context`; `innovation`).
        """
        xt, ut, wt = xw[:, -1], uw[:, -1], ww[:, -1]
        out: dict[str, torch.Tensor] = {}
        res = alpha = hold = None
        if self.comp["residual"]:
            g = self.features(xw, uw, ww, measured, context)
            if self.cfg.innovation_hold:  # i_t unscaled: zero unless samples t-1 and t are recorded
                hold = self.innovation_gain * g[:, -1, 2 * FEAT_DIM:] * self.scaler.xdot_scale[:INNOV_DIM]
                out["hold"] = hold
            if isinstance(self.encoder, FNOEncoder):
                e = self.encoder(g)
            else:
                e = gru_last(self.encoder, g)
            c = g[:, -1, :FEAT_DIM]
            res = self.residual_head(e) * self.scaler.xdot_scale[:6]
            out["res"] = res
            ec = torch.cat([e, c], -1)
            if self.comp["gate"]:
                raw = torch.sigmoid(self.gate_head(ec))
                alpha = raw.clamp(min=self.cfg.gate_floor)
                out["gate"], out["gate_raw"] = alpha, raw
            if self.comp["logvar"] and logvar:
                lo, hi = self.cfg.logvar_clip
                out["logvar"] = self.logvar_head(ec).clamp(lo, hi) + self.logvar_offset
        if self.comp["physics"]:
            out["phys"] = self.physics(xt, ut, wt)
        if self.comp["tau"]:
            out["tau"] = self.tau()
        phys = out.get("phys")  # the prior at x_t: the first (Euler: only) stage reuses it
        mu, xdot = self._integrate(lambda x: self._F(x, ut, wt, res, alpha, phys if x is xt else None, hold), xt)
        out["mean"], out["xdot"] = mu, xdot
        return out

    def step(self, xw: torch.Tensor, uw: torch.Tensor, ww: torch.Tensor,
             logvar: bool = True, measured: torch.Tensor | None = None,
             context: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """`forward`, through `train_forward` (train.py's `torch.compile` of it) when that is set
        and gradients are on; without gradients (validation, evaluation, export) always eager."""
        f = self.__dict__.get("train_forward")
        if f is not None and torch.is_grad_enabled():
            return f(xw, uw, ww, logvar=logvar, measured=measured, context=context)
        return self.forward(xw, uw, ww, logvar=logvar, measured=measured, context=context)

    def physics_step(self, xt: torch.Tensor, ut: torch.Tensor, wt: torch.Tensor) -> torch.Tensor:
        """Physics-only baseline step (checkpoint-format.md §9): dyn = f6dof, learned scales, no tau."""
        def F(x: torch.Tensor) -> torch.Tensor:
            return torch.cat([self.physics(x, ut, wt), h_kin(x)], -1)

        mu, _ = self._integrate(F, xt)
        return mu

    def rollout_measured(self, B: int, k: int) -> torch.Tensor | None:
        """The `measured` mask of a rollout's window at step k (its last k samples are
        predictions); None for a model without innovation inputs, or at k = 0."""
        if not self.cfg.innovation or k == 0:
            return None
        H = self.cfg.history
        par = next(self.parameters())
        m = torch.ones(B, H, dtype=par.dtype, device=par.device)
        m[:, max(H - k, 0):] = 0
        return m

    def warm_innovations(self, x0: torch.Tensor, u0: torch.Tensor, w0: torch.Tensor) -> torch.Tensor:
        """The scaled innovation over a warm start's H - 1 steps, [B, H - 1, 6] (needs physics)."""
        return self.innovation(x0, u0, w0)[:, 1:]

    def warm_context(self, x0: torch.Tensor, u0: torch.Tensor, w0: torch.Tensor) -> torch.Tensor | None:
        """The innovation a rollout's predictions carry (`innovation_context`): the mean over the
        warm start's H - 1 steps, [B, 6]; None for a model without the option."""
        if not self.cfg.innovation_context:
            return None
        return self.warm_innovations(x0, u0, w0).mean(1)

    def rollout(self, x0: torch.Tensor, u: torch.Tensor, w: torch.Tensor, steps: int,
                keep: tuple[str, ...] = (), first: dict[str, torch.Tensor] | None = None,
                ) -> tuple[torch.Tensor, dict[str, list[torch.Tensor]]]:
        """Recursive rollout: x0 [B, H, 12] warm start, u [B, H+K, 4], w [B, H+K, 3].

        Returns the predicted means [B, K, 12] (indices H..H+K-1) and, for each name in
        `keep`, the list of per-step outputs (the log-variance head runs only when "logvar"
        is kept). `first`, when given, is the output of
        `forward(x0, u[:, :H], w[:, :H])` already computed (the one-step loss has it for the
        same windows): step 1 then reuses it instead of running the encoder again.
        """
        H = self.cfg.history
        buf = x0
        preds = []
        ctx = self.warm_context(x0, u[:, :H], w[:, :H])
        kept: dict[str, list[torch.Tensor]] = {k: [] for k in keep}
        for k in range(steps):
            if k == 0 and first is not None:
                out = first
            else:
                out = self.step(buf[:, -H:], u[:, k:k + H], w[:, k:k + H], logvar="logvar" in keep,
                                measured=self.rollout_measured(len(buf), k), context=ctx)
            mu = out["mean"]
            for name in keep:
                kept[name].append(out[name])
            preds.append(mu)
            buf = torch.cat([buf[:, 1:], mu.unsqueeze(1)], 1)
        return torch.stack(preds, 1), kept


def build_model(variant: str, nominal: dict[str, float] | None = None, **kw) -> UStarModel:
    """Build a variant with the c172x nominal physics (read from the jsbsim package when not given)."""
    comp = COMPONENTS.get(variant)
    if comp is None:
        raise ValueError(f"unknown variant {variant!r}; expected one of {VARIANTS}")
    if nominal is None and comp["physics"]:
        from .physics_params import nominal_parameters

        nominal, _ = nominal_parameters()
    return UStarModel(ModelConfig(variant=variant, nominal=dict(nominal or {}), **kw))


# ---- scalers and reference derivatives (numpy, float64) ------------------------------------

def reference_derivative(x: np.ndarray, dt: float) -> np.ndarray:
    """docs/metrics.md reference derivative of one flight x [N, 12] (angles wrapped)."""
    n = len(x)
    d = np.empty_like(x)
    if n < 2:
        raise ValueError("reference derivative needs at least 2 samples")
    diff_c = x[2:] - x[:-2]
    diff_c[:, 6:9] = wrap_np(diff_c[:, 6:9])
    d[1:-1] = diff_c / (2 * dt)
    a = x[1] - x[0]
    a[6:9] = wrap_np(a[6:9])
    b = x[-1] - x[-2]
    b[6:9] = wrap_np(b[6:9])
    d[0] = a / dt
    d[-1] = b / dt
    return d


def fit_scalers(model: UStarModel, episodes: list, dt: float) -> dict[str, dict[str, list[float]]]:
    """Fit S_x, S_u, S_w, S_xdot on the given (id_train) episodes: mean and population std.

    A std below its floor (1e-6 for states and derivatives, 1e-3 for controls and wind,
    which may be constant) is replaced by the floor so that no scale is zero.
    """
    if not episodes:
        raise ValueError("fit_scalers: no training episodes")
    X = np.concatenate([e.x for e in episodes])
    U = np.concatenate([e.u for e in episodes])
    W = np.concatenate([e.w for e in episodes])
    XD = np.concatenate([reference_derivative(e.x, dt) for e in episodes])
    out = {}
    for name, arr, floor in (("x", X, 1e-6), ("u", U, 1e-3), ("w", W, 1e-3), ("xdot", XD, 1e-6)):
        mean = arr.mean(0)
        scale = np.maximum(arr.std(0), floor)
        model.scaler.set(name, mean, scale)
        out[name] = {"mean": [float(v) for v in model.scaler.state_dict()[f"{name}_mean"].double()],
                     "scale": [float(v) for v in model.scaler.state_dict()[f"{name}_scale"].double()]}
    return out
