"""`ustar-train train`: fit a variant E1-E8 with a profile, choose checkpoints on id_val, export.

Configs are data: `PROFILES` (paper / cpu / ci schedules), `STAGE_WEIGHTS` (the paper's
Table 2 columns) and `SCHEDULES` (which stages each variant runs). The data path:
- scalers S_x, S_u, S_w, S_xdot are fitted on `id_train` only;
- training windows come from `id_train`, checkpoint selection from `id_val` (the stage's
  weighted loss on a fixed validation subset, best epoch of each stage kept; with
  `select` rollout or balanced the mean stages keep the epoch whose whole-flight rollouts of
  the id_val flights drift least, `SELECT_NOTE`); each epoch takes every `window_stride`th
  window (a profile setting) from a random phase, or with `oversample` draws the
  high-residual windows more often (`OVERSAMPLE_NOTE`); with `innovation` the encoder also
  reads the prior's innovation, hidden on a share of each batch's samples (`INNOVATION_NOTE`);
- `id_test` is read only after training, for the card's metrics and the golden windows;
  shift presets are never read.
E5 runs six stages; in stages 5-6 only the log-variance head learns (every other parameter
has requires_grad False and is not in the optimiser). The operator variants E6-E8 (FNO
encoder) train with a 50-step rollout; E8 is E7's stage followed by a 250-step rollout
fine-tuning stage (paper §4.1, Table 4). Every random draw is seeded.
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch

from . import errors, gru_fused
from .angles import wrap, wrap_np
from .episodes import Episode, read_dir
from .errors import UserError, positive_int
from .losses import TERMS, one_step_terms, rollout_terms, weighted_total
from .model import ModelConfig, UStarModel, build_model, fit_scalers, reference_derivative
from .selection import SELECT_NOTE, SELECTIONS, choose

# Table 2 columns. Three-value rows are read as S1, S2, S3-4; two-value rows as S1, S2;
# single values (gate, reg) as S3-4 and nll as S5-6 (see PROTOCOL.md "Model and training").
STAGE_WEIGHTS: dict[str, dict[str, float]] = {
    "S1": {"state": 1.00, "der": 0.80, "fast": 1.00, "slope": 0.35, "res": 0.08, "kin": 0.10,
           "roll": 0.08, "freq": 0.08, "nav": 0.12, "pos": 0.08},
    "S2": {"state": 1.00, "der": 0.80, "fast": 1.00, "slope": 0.40, "res": 0.08, "kin": 0.10,
           "roll": 0.10, "freq": 0.08, "nav": 0.15, "pos": 0.10},
    "S3-4": {"state": 1.00, "der": 0.80, "fast": 1.00, "slope": 0.40, "roll": 0.10, "freq": 0.08,
             "nav": 0.15, "pos": 0.10, "gate": 0.010, "reg": 0.002},
    "S5-6": {"state": 0.20, "der": 0.10, "fast": 0.10, "nav": 0.05, "nll": 1.00},
    # single-stage baselines (Table 4): the S2 column; E4 adds the gate regularisers
    "single": {"state": 1.00, "der": 0.80, "fast": 1.00, "slope": 0.40, "res": 0.08, "kin": 0.10,
               "roll": 0.10, "freq": 0.08, "nav": 0.15, "pos": 0.10, "gate": 0.010, "reg": 0.002},
}
# L_pos sub-weights (Table 2 note): turning point 0.10 and band 0.06 in S3-4 only.
POS_SUBWEIGHTS = {"S3-4": (0.10, 0.06)}


@dataclass(frozen=True)
class Stage:
    """One training stage: weight column, learning rate, and whether only the uncertainty head learns."""

    name: str
    weights: str
    lr: float
    uncertainty_only: bool = False
    #: rollout steps K of this stage's rollout loss (None: the profile's `rollout_K`)
    rollout_K: int | None = None


SCHEDULES: dict[str, list[Stage]] = {
    "e5": [Stage("S1", "S1", 1e-3), Stage("S2", "S2", 1e-3), Stage("S3", "S3-4", 5e-4),
           Stage("S4", "S3-4", 2.5e-4), Stage("S5", "S5-6", 1e-3, True), Stage("S6", "S5-6", 3e-4, True)],
    "e4": [Stage("S", "single", 1e-3)],
    "e3": [Stage("S", "single", 1e-3)],
    "e2": [Stage("S", "single", 1e-3)],
    "e1": [Stage("S", "single", 1e-2)],
    # operator variants: 50 rollout training steps (§4.1); E8 = the E7 stage, then 250-step
    # rollout fine-tuning from its best epoch (Table 4: 45 + 10 epochs)
    "e6": [Stage("S", "single", 1e-3, rollout_K=50)],
    "e7": [Stage("S", "single", 1e-3, rollout_K=50)],
    "e8": [Stage("S", "single", 1e-3, rollout_K=50), Stage("FT", "single", 2.5e-4, rollout_K=250)],
}

# The `cpu` profile's epochs per stage and settings, the base of the CPU profiles below.
CPU_EPOCHS: dict[str, list[int]] = {"e5": [7, 9, 5, 5, 5, 3], "e4": [12], "e3": [12], "e2": [16], "e1": [60],
                                    "e6": [6], "e7": [6], "e8": [6, 2]}
CPU_SETTINGS: dict = {"batch": 256, "window_stride": 4, "rollout_batch": 64, "rollout_K": 8,
                      "rollout_batch_long": 16, "val_stride": 8, "max_batches": None}


def _cpu(times: int = 1, **over) -> dict:
    """The `cpu` profile with `times` its epochs in every stage and the settings in `over`."""
    return {"epochs": {v: [e * times for e in es] for v, es in CPU_EPOCHS.items()}, **CPU_SETTINGS, **over}


PROFILES: dict[str, dict] = {
    # The paper's schedule (§4.1, Table 4): batch 256, every window, K = 8 rollout on the whole batch.
    # E6-E8: 45, 45, 45 + 10 epochs; their long rollouts on `rollout_batch_long` windows.
    "paper": {"epochs": {"e5": [60, 80, 40, 40, 40, 20], "e4": [100], "e3": [100], "e2": [80], "e1": [60],
                         "e6": [45], "e7": [45], "e8": [45, 10]},
              "batch": 256, "window_stride": 1, "rollout_batch": 256, "rollout_K": 8, "rollout_batch_long": 256,
              "val_stride": 1, "max_batches": None},
    # 2 CPU cores shared with other work: an eighth of the paper's epochs per stage (stage
    # proportions kept), every 4th window per epoch (a new random phase each epoch, so all
    # windows are seen over the run), rollout loss on 64 of the 256 windows of a batch.
    # Measured: one E5 batch 0.28 s on one idle core (about 10 min for E5); at the load
    # average of 7-10 this machine had during the run, about 40 min.
    # E6-E8: an eighth of 45 (6) and 2 of E8's 10 fine-tuning epochs; the 50- and 250-step
    # rollouts on 16 windows of a batch (50 x 16 row-steps is about the 8 x 64 of E5).
    "cpu": _cpu(),
    # `cpu` for a training set twice the size (e.g. id_train + wind_train): every 8th window
    # per epoch, so an epoch costs what a `cpu` epoch on 40 episodes costs.
    "cpu2x": _cpu(window_stride=8, val_stride=16),
    # the same for three times the episodes (e.g. id_train + wind_train + id_train_nominal)
    "cpu3x": _cpu(window_stride=12, val_stride=24),
    # `cpu` with twice the epochs per stage, every 4th window whatever the training set's size:
    # the robust recipes (issue 17) on two or three 40-episode presets.
    "long": _cpu(2),
    # `long` on about 2.3 times the episodes (id_train + wide_train and wide_calm_train at 120
    # episodes each: 280): every 9th window per epoch, so an epoch costs about a `long` epoch
    # on 120 episodes; how far the robust recipe gains from more randomised flights
    "long-wide3": _cpu(2, window_stride=9),
    # the same for three times the episodes (360: id_train listed three times, to keep the
    # nominal flights' share at a third, + the two 120-episode wide splits): every 12th window
    "long-wide3-id3": _cpu(2, window_stride=12),
    # `cpu` with three times the epochs: how far the robust recipe gains from a longer schedule
    "long3": _cpu(3),
    # `long` with a 25-step (0.5 s) rollout loss on 32 windows of a batch, gamma 0.5^(1/24)
    "long-k25": _cpu(2, rollout_batch=32, rollout_K=25),
    # `ustar-train study` on 2 cores (E1 + E2-E8 x 5 seeds = 36 trials, one thread each, two at a
    # time): the `cpu` schedule, measured to take about 107 min there (PROTOCOL.md "The study profile").
    "study": _cpu(),
    # A few minutes, for tests.
    "ci": {"epochs": {"e5": [1, 1, 1, 1, 1, 1], "e4": [1], "e3": [1], "e2": [1], "e1": [1],
                      "e6": [1], "e7": [1], "e8": [1, 1]},
           "batch": 128, "window_stride": 16, "rollout_batch": 16, "rollout_K": 8, "rollout_batch_long": 4,
           "val_stride": 64, "max_batches": 12},
}
GAMMA = 0.9  # rollout discount (Eq. 17; the paper does not give it)

OVERSAMPLE_QUANTILE = 0.75  # `oversample`: the windows above this quantile of the prior residual are drawn more often
OVERSAMPLE_NOTE = ("FACTOR > 1 draws each epoch's windows (as many as the stride gives) without replacement, a "
                   "window in the top quarter of the prior residual FACTOR times as likely as another (the paper's "
                   "idea of sampling high-residual wind segments more often, §5.2); a window's residual is the mean "
                   "over its H samples of |xdot_ref - f6dof(x, u, w)| in S_xdot units less its mean over all "
                   "samples, the prior at its nominal scales before training; 1 keeps the paper's strided windows")
INNOVATION_NOTE = ("the encoder also reads, at every window step, what the prior (its learned scales) missed over the "
                   "step before it (docs/checkpoint-format.md 3a); a rollout's predicted samples carry none, so in "
                   "training a third of each batch's windows keep it on every sample, a third on none and a third "
                   "on the first H - m (m uniform in 1..H-1), the rollout's warm starts on all")

HOLD_NOTE = ("the last window sample's innovation also enters the derivative, times a learned per-state gain "
             "(innovation_gain, starting at 1): the disturbance it measured is held over the next step, and a "
             "linear path carries it beyond the range the training data spanned (docs/checkpoint-format.md 3a)")


def stage_rollout(stage: Stage, prof: dict) -> tuple[int, float, int]:
    """(K, gamma, rollout windows per batch) of a stage's rollout loss.

    K = 8 keeps GAMMA; a longer rollout (the operator variants' 50 and 250 steps, a profile's
    own K) uses gamma = 0.5^(1/(K-1)), so that its last step weighs half its first, as GAMMA
    does at K = 8 (0.9^7 = 0.48). A stage's own K runs on `rollout_batch_long` windows.
    """
    K = stage.rollout_K or prof["rollout_K"]
    gamma = GAMMA if K == 8 else 0.5 ** (1.0 / (K - 1))
    if K == prof["rollout_K"]:
        return K, gamma, prof["rollout_batch"]
    return K, gamma, prof.get("rollout_batch_long", prof["rollout_batch"])


class TrainError(UserError, RuntimeError):
    """Training data or options are unusable."""


class WindowSet:
    """All windows of some episodes, gathered per batch (positions re-centred on x_t).

    A window ends at t with t - H + 1 >= 0 and t + K <= N - 1, so that both the one-step
    target and the K-step rollout targets exist.
    """

    def __init__(self, episodes: list[Episode], H: int, K: int, dt: float):
        xs, us, ws, dxs, xds, ends, labels = [], [], [], [], [], [], []
        off = 0
        for ep in episodes:
            n = len(ep)
            if n < H + K + 1:
                continue
            xs.append(ep.x)
            us.append(ep.u)
            ws.append(ep.w)
            dx = np.zeros_like(ep.x)
            d = ep.x[1:] - ep.x[:-1]
            d[:, 6:9] = wrap_np(d[:, 6:9])
            dx[:-1] = d
            dxs.append(dx)
            xds.append(reference_derivative(ep.x, dt))
            ends.append(off + np.arange(H - 1, n - 1 - K))
            labels.append(np.full(len(ends[-1]), ep.split, dtype=object))
            off += n
        if not ends:
            raise TrainError(f"no episode has the {H + K + 1} samples a training window needs")
        self.x = np.concatenate(xs)
        self.u = np.concatenate(us)
        self.w = np.concatenate(ws)
        self.dx = np.concatenate(dxs)
        self.xdot = np.concatenate(xds)
        self.ends = np.concatenate(ends)
        self.split = np.concatenate(labels)  # the split label of each window's episode
        self.H, self.K = H, K

    def __len__(self) -> int:
        return len(self.ends)

    @torch.no_grad()
    def prior_error(self, physics: torch.nn.Module, xdot_scale: np.ndarray) -> np.ndarray:
        """Per sample [N, 6]: (xdot_ref - f6dof(x, u, w)) / S_xdot for the body and angular
        accelerations, the prior evaluated in float64 on CPU."""
        phys = copy.deepcopy(physics).cpu().double()
        e = np.empty((len(self.x), 6))
        for s in range(0, len(self.x), 65536):
            sl = slice(s, s + 65536)
            f = phys(*(torch.as_tensor(a[sl], dtype=torch.float64) for a in (self.x, self.u, self.w))).numpy()
            e[sl] = (self.xdot[sl, :6] - f) / xdot_scale
        return e

    def prior_residual(self, physics: torch.nn.Module, xdot_scale: np.ndarray) -> np.ndarray:
        """Per window: the mean over its H samples of |e - mean(e)|, e = `prior_error`.

        The mean over all samples is taken out because it is the prior's constant offset (on the
        c172x data mostly the roll acceleration, `scripts/prior-residual.py` prints it), which
        would otherwise rank every window alike; what is left is where the prior fails
        unusually: gusts, shifted parameters.
        """
        e = self.prior_error(physics, xdot_scale)
        r = np.linalg.norm(e - e.mean(0), axis=1)
        c = np.concatenate([[0.0], np.cumsum(r)])
        return (c[self.ends + 1] - c[self.ends - self.H + 1]) / self.H

    def batch(self, idx: np.ndarray, device: torch.device, rollout_n: int) -> dict[str, torch.Tensor]:
        H, K = self.H, self.K
        t = self.ends[idx]
        win = t[:, None] + np.arange(-H + 1, 1)
        xw = self.x[win].copy()
        pos0 = xw[:, -1:, 9:12].copy()
        xw[..., 9:12] -= pos0
        def f(a) -> torch.Tensor:
            return torch.as_tensor(a, dtype=torch.float32, device=device)

        b = {"xw": f(xw), "uw": f(self.u[win]), "ww": f(self.w[win]), "dx": f(self.dx[t]), "xdot_ref": f(self.xdot[t])}
        if rollout_n > 0:
            r = slice(0, min(rollout_n, len(idx)))
            tr = t[r]
            ru = tr[:, None] + np.arange(-H + 1, K + 1)
            tg = self.x[tr[:, None] + np.arange(1, K + 1)].copy()
            tg[..., 9:12] -= pos0[r]
            b.update(rx0=b["xw"][r], ru=f(self.u[ru]), rw=f(self.w[ru]), rtgt=f(tg))
        return b


CONTEXT_NOTE = ("implies --innovation; a window sample without an innovation of its own (a rollout's prediction, a "
                "hidden one in training) carries the mean innovation of the window's measured steps, in a rollout "
                "of its warm start's, in training of all the window's steps where it has no measured one: the "
                "disturbance the warm start measured stays in view after the window has slid past it "
                "(docs/checkpoint-format.md 3a)")


def innovation_mask(n: int, H: int, keep: int, rng: np.random.Generator) -> np.ndarray:
    """`measured` [n, H] of a training batch for a model with innovation inputs (`INNOVATION_NOTE`).

    The first `keep` windows (the rollout's warm starts) keep every sample; of the others,
    a third keep every sample, a third none, and a third the first H - m, m uniform in 1..H-1.
    """
    kind = rng.integers(3, size=n)
    part = rng.integers(1, max(H, 2), size=n)
    m = np.where(kind == 1, H, np.where(kind == 2, part, 0))
    m[:keep] = 0
    return (np.arange(H)[None, :] < (H - m)[:, None]).astype(np.float32)


def training_batch(model: UStarModel, tset: WindowSet, idx: np.ndarray, device: torch.device, rollout_n: int,
                   rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """`WindowSet.batch` for a training step; for a model with innovation inputs, with the
    `measured` mask of `innovation_mask` drawn from `rng` (train and finetune alike)."""
    b = tset.batch(idx, device, rollout_n)
    if model.cfg.innovation:
        m = innovation_mask(len(b["xw"]), model.cfg.history, rollout_n, rng)
        b["measured"] = torch.as_tensor(m, dtype=b["xw"].dtype, device=device)
    return b


def high_residual(residual: np.ndarray) -> np.ndarray:
    """Whether each window is in the top quarter: at or above the OVERSAMPLE_QUANTILE of `residual`."""
    return residual >= np.quantile(residual, OVERSAMPLE_QUANTILE)


def oversample_weights(residual: np.ndarray, factor: float) -> tuple[np.ndarray, np.ndarray]:
    """(draw probability per window, `high_residual`) for `oversample` FACTOR (OVERSAMPLE_NOTE):
    the top-quarter windows weigh FACTOR, the others 1."""
    high = high_residual(residual)
    w = np.where(high, factor, 1.0)
    return w / w.sum(), high


def epoch_windows(n: int, stride: int, rng: np.random.Generator, p: np.ndarray | None = None) -> np.ndarray:
    """One epoch's window indices, shuffled: every `stride`th window from a random phase, or, with draw
    probabilities `p` (`oversample_weights`), as many windows drawn without replacement by `p`."""
    phase = int(rng.integers(stride))
    if p is None:
        idx = np.arange(phase, n, stride)
    else:
        idx = rng.choice(n, size=len(range(phase, n, stride)), replace=False, p=p)
    rng.shuffle(idx)
    return idx


def _seed_all(seed: int) -> None:
    import random

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def _losses(model: UStarModel, b: dict, weights: dict[str, float], stage_key: str, consts: dict,
            K: int, gamma: float = GAMMA) -> tuple[torch.Tensor, dict[str, float]]:
    out = model.step(b["xw"], b["uw"], b["ww"], measured=b.get("measured"))
    terms = one_step_terms(model, out, b, consts)
    if any(weights.get(k, 0) for k in ("roll", "pos", "gate")) and "rx0" in b:
        turn, band = POS_SUBWEIGHTS.get(stage_key, (0.0, 0.0))
        # the rollout windows are the batch's first windows (WindowSet.batch): reuse step 1
        terms.update(rollout_terms(model, b, K, gamma, turn, band, one_step=out))
    total = weighted_total(terms, weights)
    return total, {k: float(v.detach()) for k, v in terms.items()}


def _stage_weights(stage: Stage, model: UStarModel) -> dict[str, float]:
    w = dict(STAGE_WEIGHTS[stage.weights])
    if not (model.comp["physics"] and model.comp["residual"]):
        w.pop("res", None)
    if not model.comp["gate"]:
        w.pop("gate", None)
        w.pop("reg", None)
    if not model.comp["logvar"]:
        w.pop("nll", None)
    return w


@torch.no_grad()
def _validate(model, vset, vidx, weights, stage_key, consts, K, device, batch, rollout_n, gamma=GAMMA) -> float:
    model.eval()
    tot, n = 0.0, 0
    for s in range(0, len(vidx), batch):
        idx = vidx[s:s + batch]
        b = vset.batch(idx, device, rollout_n)
        loss, _ = _losses(model, b, weights, stage_key, consts, K, gamma)
        tot += float(loss) * len(idx)
        n += len(idx)
    model.train()
    return tot / max(n, 1)


@torch.no_grad()
def rollout_score(model: UStarModel, episodes: list[Episode]) -> tuple[float, list[float]]:
    """(score, per-flight RMSE): the whole-flight rollout position RMSE (m) of each flight, as the
    reports compute it, and their geometric mean, so that a calm flight's 10 m counts as much
    as a gusty one's 100 m; inf when a rollout diverges (a non-finite state)."""
    from .evaluate import rollout_predictions
    from .metrics import SSE, state_error

    H = model.cfg.history
    rmse = []
    for ep, (pred, _) in zip(episodes, rollout_predictions(model, episodes), strict=True):
        v = SSE().add(state_error(pred, ep.x[H:])).groups()["position"]
        rmse.append(math.inf if v is None else v)
    if not all(math.isfinite(v) and v > 0 for v in rmse):
        return math.inf, rmse
    return math.exp(sum(math.log(v) for v in rmse) / len(rmse)), rmse


def _init_uncertainty(model: UStarModel, tset: WindowSet, device, rng, n: int = 4096) -> list[float]:
    """Stage-5 start: logvar_offset = log of the mean squared one-step error on id_train windows,
    and a small last layer, so the head starts at the training residual level."""
    idx = rng.choice(len(tset), size=min(n, len(tset)), replace=False)
    sq = torch.zeros(12, dtype=torch.float64)
    with torch.no_grad():
        for s in range(0, len(idx), 512):
            b = tset.batch(idx[s:s + 512], device, 0)
            out = model(b["xw"], b["uw"], b["ww"])
            xt = b["xw"][:, -1]
            d = out["mean"] - xt
            d = torch.cat([d[:, :6], wrap(d[:, 6:9]), d[:, 9:]], -1)
            sq += ((d - b["dx"]) ** 2).sum(0).double().cpu()
        mse = (sq / len(idx)).clamp(min=1e-20)
        model.logvar_offset.copy_(torch.log(mse).to(model.logvar_offset))
        last = model.logvar_head[2]
        last.weight.mul_(0.1)
        last.bias.zero_()
    return [float(v) for v in torch.log(mse)]


def _batches_per_epoch(n_windows: int, prof: dict) -> int:
    nb = math.ceil(math.ceil(n_windows / prof["window_stride"]) / prof["batch"])
    return min(nb, prof["max_batches"]) if prof["max_batches"] else nb


def _measure_batch(model: UStarModel, tset: "WindowSet", device, prof: dict, weights: dict, stage_key: str,
                   consts: dict, rollout: tuple[int, float, int]) -> float:
    """Seconds of one training batch (forward, backward) on a copy of the model.

    The copy and the fixed first windows draw no random numbers and change nothing, so the
    schedule (and the checkpoint bytes) stay those of the seed.
    """
    m = copy.deepcopy(model)
    idx = np.arange(min(prof["batch"], len(tset)))
    t = time.perf_counter()
    K, gamma, rb = rollout
    b = tset.batch(idx, device, rb)
    loss, _ = _losses(m, b, weights, stage_key, consts, K, gamma)
    loss.backward()
    return time.perf_counter() - t


#: `--compile auto` compiles the operator variants' (E6-E8) training step on CPU when the run
#: is estimated above this many seconds: compiling takes about a minute, then a batch of
#: their 50- and 250-step rollouts costs about half (PROTOCOL.md "Training speed"). The GRU
#: variants gain nothing from it (the C recurrence, which the compiler does not trace, is
#: most of their batch), E1's batches are too cheap to pay for it.
COMPILE_PAYS_S = 120.0
COMPILE_NOTE = ("auto: on for E6-E8 on CPU when the run is estimated above 120 s; on: always; off: never. "
                "Validation, evaluation and export always run the eager model.")


def train_model(variant: str, profile: str, groups: dict[str, list[Episode]], seed: int = 42,
                device: torch.device | None = None, hidden_size: int = 64, history: int | None = None, log=print,
                on_stage_end=None, progress: bool = False, compile_mode: str = "auto",
                select: str = "loss", oversample: float = 1.0, innovation: bool = False,
                innovation_hold: bool = False, innovation_context: bool = False) -> tuple[UStarModel, dict]:
    """Run the variant's schedule; returns the selected model and the training record.

    `log` gets the start-up line (data, threads, device, profile and its expected cost) and
    one line per epoch; `progress` shows a tqdm bar per epoch on stderr (it draws no random
    numbers). `on_stage_end(stage_name, model)`, when given, is called after each stage's best
    epoch has been restored (the tests use it to check that stages 5-6 leave the mean
    predictor alone). `compile_mode` (auto, on, off): whether the training steps run a
    `torch.compile` of the one-step forward (`COMPILE_NOTE`). `select` (loss, rollout, balanced): how each
    stage picks its epoch (`SELECT_NOTE`); rollout selection draws no random numbers, so the
    training trajectory is the same as with loss selection until a stage keeps another epoch.
    `history`: the window length H in samples (default: ModelConfig's 50, the paper's 1 s).
    `oversample` (>= 1, default 1: off): how much more often the high-residual windows are drawn
    (OVERSAMPLE_NOTE). `innovation`: the encoder also reads the prior's innovation
    (`UStarModel.innovation`, INNOVATION_NOTE; default off, the paper's inputs).
    `innovation_hold` (needs `innovation`): the last sample's innovation also enters the
    derivative through a learned gain (HOLD_NOTE; default off). `innovation_context` (needs
    `innovation`): samples without an innovation of their own carry the warm start's
    (CONTEXT_NOTE; default off).
    """
    if select not in SELECTIONS:
        raise TrainError(f"selection must be one of {', '.join(SELECTIONS)}, got {select!r}")
    if (problem := errors.factor_problem(oversample)) is not None:
        raise TrainError(f"oversample: {problem}")
    if compile_mode not in ("auto", "on", "off"):
        raise TrainError(f"compile mode must be auto, on or off, got {compile_mode!r}")
    if profile not in PROFILES:
        raise TrainError(f"unknown profile {profile!r}; expected one of {sorted(PROFILES)}")
    prof = PROFILES[profile]
    for split in ("id_train", "id_val"):
        if not groups.get(split):
            raise TrainError(f"no {split} episodes in the data folder (found {sorted(groups)})")
    _seed_all(seed)
    device = device or torch.device("cuda" if torch.cuda.is_available() else "cpu")
    rng = np.random.default_rng(seed)
    if history is not None and (problem := errors.window_length_problem(history)) is not None:
        raise TrainError(f"history: {problem}")
    try:
        model = build_model(variant, hidden_size=hidden_size, head_hidden=hidden_size, innovation=innovation,
                            innovation_hold=innovation_hold, innovation_context=innovation_context,
                            **({} if history is None else {"history": history}))
    except ValueError as e:
        raise TrainError(str(e)) from None
    if oversample > 1.0 and not model.comp["physics"]:
        raise TrainError(f"oversample ranks windows by the physics prior's residual; variant {variant} has no prior")
    H, dt, K = model.cfg.history, model.cfg.dt, prof["rollout_K"]
    fit_scalers(model, groups["id_train"], dt)
    model.to(device)
    stages = SCHEDULES[variant]
    epochs = prof["epochs"][variant]
    sets: dict[int, tuple[WindowSet, WindowSet]] = {}

    def windows(k: int) -> tuple[WindowSet, WindowSet]:
        """id_train and id_val windows with k rollout targets (a stage with a longer rollout has fewer)."""
        if k not in sets:
            sets[k] = (WindowSet(groups["id_train"], H, k, dt), WindowSet(groups["id_val"], H, k, dt))
        return sets[k]

    draws: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def draw_p(k: int) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """`oversample_weights` of the id_train windows with k rollout targets, (None, None) when off."""
        if oversample <= 1.0:
            return None, None
        if k not in draws:
            xs = model.scaler.xdot_scale[:6].double().cpu().numpy()
            draws[k] = oversample_weights(windows(k)[0].prior_residual(model.physics, xs), oversample)
        return draws[k]

    r0 = stage_rollout(stages[0], prof)
    tset, vset = windows(r0[0])
    vidx = np.arange(0, len(vset), prof["val_stride"])
    d = tset.dx[:, [1, 3, 4, 5]]
    consts = {"s_delta_H": torch.as_tensor(np.maximum(d.std(0), 1e-12), dtype=torch.float32, device=device)}
    uses_gru = isinstance(getattr(model, "encoder", None), torch.nn.GRU)
    per_batch = _measure_batch(model, tset, device, prof, _stage_weights(stages[0], model), stages[0].weights,
                               consts, r0)
    nb_epoch = _batches_per_epoch(len(tset), prof)
    n_batches = nb_epoch * sum(epochs)
    # validation: forward only over len(vidx) windows per epoch, about a third of a training window's cost
    est = per_batch * (n_batches + sum(epochs) * len(vidx) / prof["batch"] / 3)
    compiled = compile_mode == "on" or (compile_mode == "auto" and model.cfg.encoder() == "fno"
                                        and device.type == "cpu" and est > COMPILE_PAYS_S)
    log(f"[{variant} {profile}] id_train {len(groups['id_train'])} episodes, {len(tset)} windows; id_val "
        f"{len(groups['id_val'])} episodes, {len(vidx)} validation windows; threads {torch.get_num_threads()}, "
        f"device {device}; profile {profile}: {len(stages)} stage(s), epochs {list(epochs)} = {sum(epochs)}, "
        f"{nb_epoch} batches of {prof['batch']} per epoch; one batch {per_batch:.2f} s (measured now), "
        f"expected about {_duration(est)}" + (f"; {gru_fused.describe()}" if uses_gru else "")
        + ("; torch.compile of the training step (the first batch compiles it)" if compiled else ""))
    record: dict = {"profile": profile, "seed": seed, "epochs": list(epochs), "device": str(device),
                    "torch_version": torch.__version__, "batch": prof["batch"],
                    "window_stride": prof["window_stride"], "rollout_batch": prof["rollout_batch"],
                    "rollout_K": K, "rollout_gamma": r0[1], "train_windows": len(tset),
                    "val_windows": len(vidx), "select": select, "oversample": oversample, "innovation": innovation,
                    **({"innovation_hold": True} if innovation_hold else {}),
                    **({"innovation_context": True} if innovation_context else {}),
                    "stages": []}
    if uses_gru:  # which implementation ran the training recurrence (gru_fused.py)
        record["gru_recurrence"] = "c-kernel" if gru_fused._load() is not None else "pytorch"
    record["compiled_step"] = compiled
    if compiled:  # after _measure_batch: its deep copy must not share the compiled function
        model.train_forward = torch.compile(model.forward, dynamic=True)
    t0 = time.time()
    carried = None  # rollout selection: the rollout score of the weights the last mean stage kept
    for stage, n_ep in zip(stages, epochs, strict=True):
        weights = _stage_weights(stage, model)
        K, gamma, rollout_batch = stage_rollout(stage, prof)
        tset, vset = windows(K)
        vidx = np.arange(0, len(vset), prof["val_stride"])
        p_draw, high = draw_p(K)
        if high is not None and "high_residual_by_split" not in record:
            record["high_residual_by_split"] = {sp: float(high[tset.split == sp].mean())
                                                for sp in sorted(set(tset.split))}
            log(f"[{variant} {profile}] oversample {oversample:g}: share of each split's windows in the top quarter "
                + ", ".join(f"{k} {v:.0%}" for k, v in record["high_residual_by_split"].items()))
        drawn_high = drawn = 0
        if stage.uncertainty_only:
            for p in model.parameters():
                p.requires_grad_(False)
            params = model.uncertainty_parameters()
            if stage.name == "S5":
                record["logvar_offset_init"] = _init_uncertainty(model, tset, device, rng)
        else:
            for p in model.parameters():
                p.requires_grad_(True)
            params = model.mean_parameters()
        for p in params:
            p.requires_grad_(True)
        opt = torch.optim.Adam(params, lr=stage.lr)
        rollout_n = rollout_batch if any(weights.get(k, 0) for k in ("roll", "pos", "gate")) else 0
        mode = select if not stage.uncertainty_only else "loss"
        by_rollout = mode != "loss"
        cands: list[tuple[int, float, float, dict]] = []  # (epoch, validation loss, rollout score, weights)
        start_score = carried if by_rollout else None

        # the stage's weighted loss on its fixed validation windows (epoch 0 and every epoch)
        validate = functools.partial(_validate, model, vset, vidx, weights, stage.weights, consts, K, device, 512,
                                     128 if rollout_n else 0, gamma)
        if start_score is not None:  # epoch 0: the weights the stage started from
            v0 = validate()
            cands.append((0, v0, carried, copy.deepcopy(model.state_dict())))
        ts = time.time()
        hist = []
        for ep in range(n_ep):
            idx = epoch_windows(len(tset), prof["window_stride"], rng, p_draw)
            nb = math.ceil(len(idx) / prof["batch"])
            if prof["max_batches"]:
                nb = min(nb, prof["max_batches"])
            if high is not None:
                used = idx[:nb * prof["batch"]]
                drawn_high += int(high[used].sum())
                drawn += len(used)
            sums: dict[str, float] = {}
            bar = None
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=nb, desc=f"{stage.name} epoch {ep + 1}/{n_ep}", unit="batch", leave=False,
                           file=sys.stderr, dynamic_ncols=True)
            for bi in range(nb):
                b = training_batch(model, tset, idx[bi * prof["batch"]:(bi + 1) * prof["batch"]], device, rollout_n,
                                   rng)
                loss, terms = _losses(model, b, weights, stage.weights, consts, K, gamma)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v
                sums["total"] = sums.get("total", 0.0) + float(loss.detach())
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{sums['total'] / (bi + 1):.4g}", refresh=False)
            if bar is not None:
                bar.close()
            val = validate()
            avg = {k: v / nb for k, v in sums.items()}
            hist.append({"epoch": ep + 1, "train_total": avg["total"], "val_total": val})
            score, extra = math.nan, ""
            if by_rollout:
                score, per_flight = rollout_score(model, groups["id_val"])
                hist[-1]["val_rollout_position_m"] = score
                hist[-1]["val_rollout_position_m_per_flight"] = per_flight
                extra = f" rollout pos {score:.4g} m (geometric mean of {len(per_flight)} flights)"
            cands.append((ep + 1, val, score, copy.deepcopy(model.state_dict())))
            if mode != "balanced":  # only the running choice needs keeping
                cands = [choose(cands, mode)]
            log(f"[{variant} {profile}] {stage.name} epoch {ep + 1}/{n_ep}: train {avg['total']:.6g} val {val:.6g}"
                f"{extra} ({' '.join(f'{k}={avg[k]:.3g}' for k in TERMS if k in avg)}) {time.time() - t0:.0f}s")
        chosen = choose(cands, mode) if cands else (-1, math.inf, math.nan, None)
        if chosen[3] is not None:
            model.load_state_dict(chosen[3])
        if by_rollout:
            carried = chosen[2]
        if on_stage_end is not None:
            on_stage_end(stage.name, model)
        record["stages"].append({"stage": stage.name, "weights_column": stage.weights, "weights": weights,
                                 "pos_subweights": list(POS_SUBWEIGHTS.get(stage.weights, (0.0, 0.0))),
                                 "lr": stage.lr, "epochs": n_ep, "best_epoch": chosen[0], "best_val": chosen[1],
                                 "selected_by": mode,
                                 **({"high_residual_share": drawn_high / max(drawn, 1)} if high is not None else {}),
                                 **({"best_val_rollout_position_m": chosen[2]} if by_rollout else {}),
                                 **({"start": {"val_total": v0, "val_rollout_position_m": start_score}}
                                    if start_score is not None else {}),
                                 "uncertainty_only": stage.uncertainty_only, "wall_time_s": time.time() - ts,
                                 "rollout_K": K, "rollout_gamma": gamma, "rollout_batch": rollout_batch,
                                 "train_windows": len(tset), "val_windows": len(vidx),
                                 "history": hist})
    for p in model.parameters():
        p.requires_grad_(True)
    model.__dict__.pop("train_forward", None)
    record["wall_time_s"] = time.time() - t0
    model.cpu()
    return model, record


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else (f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h")


EXAMPLES = [
    "ustar-train train --variant e5 --profile cpu --data data/ --out models/ --name my-e5",
    "ustar-train train --variant e2 --profile ci --data ci-data/ --out models/ --no-eval --threads 1",
    "ustar-train datagen --preset id_train --out data/ && ustar-train datagen --preset id_val --out data/  "
    "# the two presets training needs",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train train`."""
    p.add_argument("--variant", required=True, choices=sorted(SCHEDULES),
                   help="E1..E8 (e6-e8: the FNO operator variants)")
    p.add_argument("--profile", default="cpu", choices=sorted(PROFILES), help="schedule (default: cpu)")
    p.add_argument("--data", required=True, help="episode folder with id_train and id_val episodes")
    p.add_argument("--out", default="models", help="parent folder of the exported checkpoint (default: models)")
    p.add_argument("--name", default=None, help="checkpoint name (default: <variant>-<profile>)")
    p.add_argument("--train-split", default="id_train",
                   help="split label(s) to fit on, comma-separated, e.g. wind_train (default: id_train)")
    p.add_argument("--val-split", default="id_val",
                   help="split label(s) that choose the checkpoints, comma-separated (default: id_val)")
    p.add_argument("--seed", type=int, default=42, help="seed of every random draw (default: 42)")
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads (default: 2)")
    p.add_argument("--hidden", type=positive_int, default=64, help="GRU and head hidden size (default: 64)")
    p.add_argument("--history", type=errors.window_length, default=None, metavar="H",
                   help=f"window length in samples (default: {ModelConfig.history}, the paper's H)")
    p.add_argument("--innovation", action="store_true",
                   help=f"{INNOVATION_NOTE} (GRU variants with a prior; default: off, the paper's inputs)")
    p.add_argument("--innovation-hold", action="store_true",
                   help=f"implies --innovation; {HOLD_NOTE} (default: off)")
    p.add_argument("--innovation-context", action="store_true", help=f"{CONTEXT_NOTE} (default: off)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    p.add_argument("--compile", default="auto", choices=["auto", "on", "off"],
                   help=f"torch.compile the training step: {COMPILE_NOTE} (default: auto)")
    p.add_argument("--select", default="loss", choices=list(SELECTIONS),
                   help=f"checkpoint selection per stage: {SELECT_NOTE.replace('%', '%%')} (default: loss)")
    p.add_argument("--oversample", type=errors.factor, default=1.0, metavar="FACTOR",
                   help=f"draw high-residual windows more often: {OVERSAMPLE_NOTE} (default: 1)")
    p.add_argument("--no-eval", action="store_true",
                   help="skip the card metrics on id_val and id_test after training (faster; the card says so)")
    p.add_argument("--no-progress", action="store_true",
                   help="hide the per-epoch progress bar (shown only when stderr is a terminal)")
    p.add_argument("--json", action="store_true",
                   help="print the result (folder, metrics) as JSON on stdout; progress and log lines go to stderr")


def run(args: argparse.Namespace) -> int:
    """`ustar-train train`: train a variant, evaluate it on id_val and id_test, export it; exit status."""
    from .evaluate import evaluate_episodes, summary
    from .export import (
        build_card,
        code_commit,
        code_dirty,
        data_manifest,
        golden_split,
        model_card_markdown,
        write_checkpoint,
    )
    from .physics_params import nominal_parameters

    out_stream = sys.stderr if args.json else sys.stdout

    def say(text: str) -> None:
        print(text, file=out_stream, flush=True)

    data = errors.data_dir(args.data)
    parent = errors.out_dir(args.out)
    name = args.name or f"{args.variant}-{args.profile}"
    if not name or "/" in name or name in (".", ".."):
        raise UserError(f"--name: {name!r} is not a folder name")
    errors.out_dir(parent / name, "--out/--name")
    device = None
    if args.device:
        try:
            device = torch.device(args.device)
        except RuntimeError:
            raise UserError(f"--device: {args.device!r} is not a device (cpu, cuda, cuda:N)") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise UserError(f"--device: {args.device} requested but no CUDA device is available")
    torch.set_num_threads(args.threads)
    train_splits = [x for x in args.train_split.split(",") if x]
    val_splits = [x for x in args.val_split.split(",") if x]
    # hashed before reading, so it names the data trained on
    manifest = data_manifest(data, train_splits[0] if train_splits else "id_train")
    groups = read_dir(data)
    for role, splits in (("--train-split", train_splits), ("--val-split", val_splits)):
        for split in splits or [""]:
            if not groups.get(split):
                raise TrainError(
                    f"{data}: {role}: no {split or '(empty)'} episodes (found {sorted(groups)}); training fits on "
                    f"{args.train_split} and chooses checkpoints on {args.val_split}, so it needs both: "
                    f"`ustar-train datagen --preset {split or 'id_train'} --out {data}`")
    if train_splits != ["id_train"] or val_splits != ["id_val"]:
        # the training code fits on `id_train` and selects on `id_val`: the chosen splits take those roles
        groups = {k: v for k, v in groups.items() if k not in ("id_train", "id_val")} | {
            "id_train": [e for sp in train_splits for e in groups[sp]],
            "id_val": [e for sp in val_splits for e in groups[sp]]}
        say(f"[{name}] fitting on {', '.join(train_splits)}; choosing checkpoints on {', '.join(val_splits)}")
    # the code that trains: read before training, not at export (a checkout may move meanwhile)
    commit, dirty = code_commit(), code_dirty()
    model, record = train_model(args.variant, args.profile, groups, seed=args.seed, device=device,
                                hidden_size=args.hidden, history=args.history, log=say,
                                progress=not args.no_progress and sys.stderr.isatty(), compile_mode=args.compile,
                                select=args.select, oversample=args.oversample,
                                innovation=args.innovation or args.innovation_hold or args.innovation_context,
                                innovation_hold=args.innovation_hold, innovation_context=args.innovation_context)
    record.update(manifest)
    record["train_splits"] = train_splits
    record["val_splits"] = val_splits
    record["data_dir"] = str(args.data)
    record["code_commit"] = commit
    record["code_dirty"] = dirty
    metrics = {}
    if args.no_eval:
        say(f"[{name}] --no-eval: card metrics skipped")
    for split in ("id_val", "id_test"):
        if groups.get(split) and not args.no_eval:
            t = time.time()
            label = ",".join(val_splits) if split == "id_val" else split  # the selection split's real name
            say(f"[{name}] evaluating on {label} ({len(groups[split])} flights: one-step, rollout, uncertainty) ...")
            metrics[label] = summary(evaluate_episodes(model, groups[split], physics_rollout=False))
            say(f"[{name}] {label}: {json.dumps(metrics[label])} ({time.time() - t:.0f}s)")
    src = nominal_parameters()[1] if model.comp["physics"] else ""
    from .envelope import compute as envelope_of

    env = envelope_of(groups["id_train"], model.cfg.history, ",".join(train_splits), manifest)
    card = build_card(model, name, record, metrics, src, envelope=env)
    golden = golden_split({k: v for k, v in groups.items() if k in ("id_test", "id_val")})
    out = write_checkpoint(model, parent / name, card, golden, model_card=model_card_markdown(card))
    if args.json:
        print(json.dumps({"exported": str(out), "name": name, "variant": args.variant, "profile": args.profile,
                          "seed": args.seed, "wall_time_s": record["wall_time_s"], "metrics": metrics}, indent=1))
    else:
        print(f"exported {out} with MODEL_CARD.md (training {record['wall_time_s']:.0f}s)")
    return 0
