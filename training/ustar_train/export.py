"""Checkpoint export and load (docs/checkpoint-format.md): `models/<name>/` with
model.safetensors (state_dict, F32), model.json (the card) and golden.safetensors (float64
inputs and PyTorch outputs for the Rust parity test).

Everything is written into a temporary sibling folder and renamed into place, so a reader
never sees a half-written checkpoint. `ustar-train export` re-exports an existing
checkpoint folder (e.g. to regenerate its golden file from other data).
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from . import errors
from .episodes import Episode, read_dir
from .errors import UserError
from .model import ModelConfig, UStarModel
from .physics import SCALE_NAMES
from .selection import BALANCED_TOL

FORMAT = "ustar-checkpoint"
FORMAT_VERSION = 2
#: Card versions `load_checkpoint` reads (1: no `envelope`; 2 adds it, optional).
READABLE_VERSIONS = (1, 2)
GOLDEN_WINDOWS = 64
GOLDEN_ROLLOUT = 60


class CheckpointError(UserError, ValueError):
    """A checkpoint folder is missing a file, tensor or field, or holds a wrong value."""


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def code_commit() -> str | None:
    """`git rev-parse HEAD` of the repository holding this file, or None."""
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                           capture_output=True, text=True, timeout=10)
        if r.returncode == 0:
            return r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def code_dirty() -> bool | None:
    """True when `git status --porcelain training` lists changes (the commit alone does not name the code)."""
    try:
        r = subprocess.run(["git", "status", "--porcelain", "training"], cwd=Path(__file__).resolve().parents[2],
                           capture_output=True, text=True, timeout=10)
        if r.returncode == 0:
            return bool(r.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def data_manifest(data_dir: str | os.PathLike, split: str = "id_train") -> dict:
    """Hashes of the training data: the split's .json manifest when present, and its .csv."""
    data_dir = Path(data_dir)
    out: dict = {}
    man = data_dir / f"{split}.json"
    csv = data_dir / f"{split}.csv"
    if man.exists():
        out["data_manifest_sha256"] = sha256_file(man)
        out["data_manifest_file"] = man.name
    if csv.exists():
        out["data_csv_sha256"] = sha256_file(csv)
        out.setdefault("data_manifest_sha256", out["data_csv_sha256"])
        out.setdefault("data_manifest_file", csv.name)
    return out


def _finite(obj, where: str) -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise CheckpointError(f"model.json: non-finite value at {where}")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _finite(v, f"{where}.{k}")
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            _finite(v, f"{where}[{i}]")


def _scalers_card(model: UStarModel) -> dict:
    sd = model.scaler.state_dict()
    return {n: {"mean": [float(v) for v in sd[f"{n}_mean"].double()],
                "scale": [float(v) for v in sd[f"{n}_scale"].double()]} for n in ("x", "u", "w", "xdot")}


def build_card(model: UStarModel, name: str, training: dict, metrics: dict,
               physics_source: str = "", envelope: dict | None = None) -> dict:
    """The model.json dict for `model` (values read back from the F32 tensors); `envelope`
    is the training envelope (envelope.py), written when given."""
    cfg = model.cfg
    card: dict = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": name,
        "variant": cfg.variant,
        "architecture": cfg.architecture(),
        "scalers": _scalers_card(model),
    }
    if model.comp["tau"]:
        card["tau"] = float(torch.sigmoid(model.tau_logit.detach().float().double()))
    if model.comp["physics"]:
        ls = model.physics.log_scales.detach().float().double()
        card["physics"] = {"nominal": dict(model.physics.P), "scale_names": list(SCALE_NAMES),
                           "log_scales": [float(v) for v in ls],
                           "scales": [float(v) for v in torch.exp(ls)],
                           "source": physics_source}
    card["training"] = training
    card["metrics"] = metrics
    if envelope is not None:
        card["envelope"] = envelope
    _finite(card, "card")
    return card


def _windows_from(episodes: list[Episode], H: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n one-step windows spread evenly over the episodes (deterministic)."""
    cands = [(i, t) for i, ep in enumerate(episodes) for t in range(H - 1, len(ep) - 1)]
    if len(cands) < n:
        raise CheckpointError(f"golden: only {len(cands)} windows available, need {n}")
    pick = np.linspace(0, len(cands) - 1, n).round().astype(int)
    xs, us, ws = [], [], []
    for j in pick:
        i, t = cands[j]
        ep = episodes[i]
        xs.append(ep.x[t - H + 1:t + 1])
        us.append(ep.u[t - H + 1:t + 1])
        ws.append(ep.w[t - H + 1:t + 1])
    return np.stack(xs), np.stack(us), np.stack(ws)


def golden_tensors(model: UStarModel, episodes: list[Episode], n_windows: int = GOLDEN_WINDOWS,
                   k_rollout: int = GOLDEN_ROLLOUT) -> dict[str, torch.Tensor]:
    """Inputs and float64 PyTorch outputs for the parity test (checkpoint-format.md)."""
    H = model.cfg.history
    m = copy.deepcopy(model).double().eval().cpu()
    xw, uw, ww = _windows_from(episodes, H, n_windows)
    def t(a) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float64)

    g: dict[str, torch.Tensor] = {"windows.x": t(xw), "windows.u": t(uw), "windows.w": t(ww)}
    with torch.no_grad():
        out = m(g["windows.x"], g["windows.u"], g["windows.w"])
        g["windows.mean"], g["windows.xdot"] = out["mean"], out["xdot"]
        if "logvar" in out:
            g["windows.logvar"] = out["logvar"]
        if "gate" in out:
            g["windows.gate"] = out["gate"]
        if m.comp["physics"]:
            g["windows.physics_mean"] = m.physics_step(g["windows.x"][:, -1], g["windows.u"][:, -1],
                                                       g["windows.w"][:, -1])
        ep = next((e for e in episodes if len(e) >= H + k_rollout), None)
        if ep is None:
            raise CheckpointError(f"golden: no episode with {H + k_rollout} samples for the rollout")
        rx, ru, rw = t(ep.x[:H]), t(ep.u[:H + k_rollout]), t(ep.w[:H + k_rollout])
        pred, _ = m.rollout(rx[None], ru[None], rw[None], k_rollout)
        g["rollout.x"], g["rollout.u"], g["rollout.w"], g["rollout.mean"] = rx, ru, rw, pred[0]
    g.update(golden_f32_tensors(model, g))
    return {k: v.contiguous() for k, v in g.items()}


def golden_f32_tensors(model: UStarModel, g: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The `f32.*` outputs of a golden file: the same inputs (`g`, float64) rounded to
    float32 and run through the model in float32 (the reference of `ustar replay
    --precision f32`), stored widened to float64 (exactly)."""
    m = copy.deepcopy(model).float().eval().cpu()
    def f(name: str) -> torch.Tensor:
        return g[name].to(torch.float32)

    out32: dict[str, torch.Tensor] = {}
    with torch.no_grad():
        out = m(f("windows.x"), f("windows.u"), f("windows.w"))
        for k in ("mean", "xdot", "logvar", "gate"):
            if k in out:
                out32[f"f32.windows.{k}"] = out[k]
        pred, _ = m.rollout(f("rollout.x")[None], f("rollout.u")[None], f("rollout.w")[None],
                            g["rollout.mean"].shape[0])
        out32["f32.rollout.mean"] = pred[0]
    return {k: v.to(torch.float64).contiguous() for k, v in out32.items()}


def add_f32_golden(ckpt: str | os.PathLike) -> Path:
    """Adds (or replaces) the `f32.*` outputs of `<ckpt>/golden.safetensors`, keeping its
    inputs and float64 outputs; written to a temporary file and renamed into place."""
    ckpt = Path(ckpt)
    model, _ = load_checkpoint(ckpt)
    path = ckpt / "golden.safetensors"
    g = {k: v for k, v in load_file(str(path)).items() if not k.startswith("f32.")}
    g.update(golden_f32_tensors(model, g))
    fd, tmp = tempfile.mkstemp(prefix=".golden.", suffix=".tmp", dir=ckpt)
    os.close(fd)
    try:
        save_file(g, tmp, metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION)})
        canonical_header(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def state_dict_f32(model: UStarModel) -> dict[str, torch.Tensor]:
    """The state_dict as contiguous float32 CPU tensors (the model.safetensors contents)."""
    return {k: v.detach().to(torch.float32).cpu().contiguous() for k, v in model.state_dict().items()}


def canonical_header(path: Path) -> None:
    """Rewrite a safetensors file's JSON header with its keys sorted, in place.

    safetensors writes `__metadata__` from a hash map, so the same tensors and metadata
    gave files that differed in key order from run to run; sorted, the same seed gives the
    same bytes. Offsets are explicit in the header, so only the order changes (the header
    keeps its length: same compact JSON, same space padding).
    """
    with open(path, "r+b") as f:
        n = int.from_bytes(f.read(8), "little")
        raw = f.read(n)
        text = json.dumps(json.loads(raw), sort_keys=True, separators=(",", ":")).encode()
        if len(text) > n:
            raise ValueError(f"{path}: canonical header longer than the original ({len(text)} > {n})")
        f.seek(8)
        f.write(text + b" " * (n - len(text)))


GENERATED_MARK = "<!-- generated by `ustar-train train` from model.json; delete this line to keep your edits -->"

_VARIANT_TEXT = {
    "e1": "physics-only baseline (E1): the compact 6DoF prior with 7 learned global scales",
    "e2": "data-driven GRU baseline (E2): the GRU branch alone predicts the dynamic derivatives",
    "e3": "physics + residual (E3): tau-weighted prior plus the GRU residual, no gate",
    "e4": "gated hybrid (E4): prior, GRU residual and trust gate, no uncertainty head",
    "e5": "full U-STAR-PIML (E5): prior, gated GRU residual, heteroscedastic log-variance head",
    "e6": "operator data model (E6): the FNO encoder branch alone predicts the dynamic derivatives",
    "e7": "operator residual model (E7): prior, gated FNO residual, trained with a 50-step rollout",
    "e8": "operator rollout model (E8): E7 plus 250-step rollout fine-tuning",
}
_METRIC_COLS = [("one_step_rmse_all", "one-step all"), ("body_velocity", "body vel. m/s"),
                ("angular_rate", "ang. rate rad/s"), ("attitude", "attitude rad"), ("position", "position m"),
                ("persistence_rmse_all", "Persistence all"), ("rollout_position_rmse", "rollout pos. m"),
                ("rollout_rmse_20s", "rollout 20 s"), ("picp95", "PICP95"), ("nll", "NLL")]


def _g(v) -> str:
    return "–" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))


def model_card_markdown(card: dict) -> str:
    """MODEL_CARD.md for a trained checkpoint, generated from its model.json `card`.

    Variant, architecture, data manifest, profile, seed, epochs, wall time and the metrics
    computed at training time, like the hand-written cards of models/*.
    """
    tr = card.get("training", {})
    arch = card.get("architecture", {})
    name, variant, profile = card.get("name"), card.get("variant"), tr.get("profile")
    comps = ", ".join(k for k, v in arch.get("components", {}).items() if v) or "none"
    enc_text = (f"FNO encoder (width {arch.get('fno_width')}, {arch.get('fno_modes')} modes, "
                f"{arch.get('fno_layers')} layers), embedding" if arch.get("encoder") == "fno" else "GRU hidden")
    lines = [GENERATED_MARK, "",
             f"# {name}: {_VARIANT_TEXT.get(variant, variant)}, `{profile}` profile", "",
             f"**What it is.** Variant {str(variant).upper()} ({comps}); history H = {arch.get('history')} "
             f"samples at dt = {arch.get('dt')} s, {enc_text} {arch.get('hidden_size')}, head hidden "
             f"{arch.get('head_hidden')}, integrator {arch.get('integrator')}"
             + (f", tau = {card['tau']:.4g}" if "tau" in card else "") + ". The machine card is `model.json`; "
             "the forward pass is docs/checkpoint-format.md.", ""]
    man = tr.get("data_manifest_file")
    fit = ", ".join(tr.get("train_splits") or ["id_train"])
    sel = ", ".join(tr.get("val_splits") or ["id_val"])
    lines += [f"**Data.** Folder `{tr.get('data_dir')}`: trained on {fit} ({tr.get('train_windows')} windows; "
              + (f"{man} sha256 {tr.get('data_manifest_sha256')}" if man else "no manifest") + "), scalers fitted "
              f"on {fit}, checkpoints chosen on {sel} ({tr.get('val_windows')} validation windows); id_test "
              "and the other presets are not used for fitting or selection.", ""]
    splits = "" if fit == "id_train" and sel == "id_val" else f" --train-split {fit.replace(', ', ',')} " \
        f"--val-split {sel.replace(', ', ',')}"
    if tr.get("select", "loss") != "loss":
        splits += f" --select {tr['select']}"
    over = tr.get("oversample", 1.0)
    if over > 1.0:
        splits += f" --oversample {over:g}"
    if arch.get("history", 50) != 50:
        splits += f" --history {arch['history']}"
    if arch.get("innovation_context"):
        splits += " --innovation-context"
    if arch.get("innovation_hold"):
        splits += " --innovation-hold"
    elif arch.get("innovation"):
        splits += " --innovation"
    stages = tr.get("stages", [])
    st = ", ".join(f"{s['stage']} {s['epochs']} (best {s['best_epoch']}"
                   + (f", val rollout {s['best_val_rollout_position_m']:.4g} m" if "best_val_rollout_position_m" in s
                      else "") + ")" for s in stages)
    commit = tr.get("code_commit")
    lines += [f"**Training.** `ustar-train train --variant {variant} --profile {profile} --data {tr.get('data_dir')} "
              f"--name {name} --seed {tr.get('seed')}{splits}`. Profile `{profile}`: epochs per stage "
              f"{tr.get('epochs')} ({st}); batch {tr.get('batch')}, every {tr.get('window_stride')}th window per "
              f"epoch, rollout loss on {tr.get('rollout_batch')} windows with K = {tr.get('rollout_K')}; "
              + ("each mean stage kept the epoch whose whole-flight rollouts of the selection flights drift "
                 "least (geometric mean of their position RMSE"
                 + (f", among the epochs within {BALANCED_TOL:.0%} of the stage's lowest validation loss"
                    if tr.get("select") == "balanced" else "")
                 + "), the uncertainty stages the lowest validation loss. "
                 if tr.get("select", "loss") != "loss" else "each stage kept its lowest-validation-loss epoch. ")
              + (f"Windows in the top quarter of the nominal prior's residual were drawn {over:g} times as often "
                 "as the others (" + ", ".join(f"{s['stage']} {s['high_residual_share']:.0%}" for s in stages
                                               if "high_residual_share" in s)
                 + " of the drawn windows). " if over > 1.0 else "")
              + ("The encoder also read the prior's innovation (docs/checkpoint-format.md 3a), hidden on a share "
                 "of each batch's samples as a rollout's predictions carry none"
                 + ("; the last sample's innovation also entered the derivative through a learned gain (3a). "
                    if arch.get("innovation_hold") else ". ") if arch.get("innovation") else "")
              + f"Seed {tr.get('seed')}, "
              f"device {tr.get('device')}, torch {tr.get('torch_version')}"
              + ({"c-kernel": " (GRU recurrence: the C kernel gru_fused.c)",
                  "pytorch": " (GRU recurrence: PyTorch's nn.GRU)"}.get(tr.get("gru_recurrence"), ""))
              + (" (training step compiled by torch.compile)" if tr.get("compiled_step") else "")
              + ", wall time "
              f"{tr.get('wall_time_s', 0):.0f} s, code {commit or 'unknown'}"
              + (" (with uncommitted changes)" if tr.get("code_dirty") else "") + ".", ""]
    metrics = card.get("metrics") or {}
    if metrics:
        lines += ["**Metrics** computed at training time (pooled over each preset's flights; docs/metrics.md; "
                  f"`ustar-train evaluate --model <dir>/{name} --data {tr.get('data_dir')} --preset P` gives "
                  "every metric):", "",
                  "| preset | " + " | ".join(c for _, c in _METRIC_COLS) + " |",
                  "|---|" + "---|" * len(_METRIC_COLS)]
        for split, m in metrics.items():
            lines.append(f"| {split} | " + " | ".join(_g(m.get(k)) for k, _ in _METRIC_COLS) + " |")
    else:
        lines += ["**Metrics.** Not computed at training time (`--no-eval`); run "
                  f"`ustar-train evaluate --model <dir>/{name} --data {tr.get('data_dir')} --preset id_test`."]
    lines += _envelope_lines(card.get("envelope"))
    return "\n".join(lines) + "\n"


def _envelope_lines(env: dict | None) -> list[str]:
    """The card's training envelope in words (airspeed, angle of attack, wind speed)."""
    qs = (env or {}).get("quantities") or {}
    if not qs:
        return ["", "**Training envelope.** None in model.json (add one with `ustar-train envelope`)."]
    parts = []
    for k, unit, scale in (("airspeed", "m/s", 1.0), ("alpha", "deg", 57.29577951308232),
                           ("wind_speed", "m/s", 1.0)):
        q = qs.get(k)
        if q:
            parts.append(f"{k} 0.5-99.5 % {q['q005'] * scale:.3g}-{q['q995'] * scale:.3g} {unit} "
                         f"(min-max {q['min'] * scale:.3g}-{q['max'] * scale:.3g})")
    return ["", f"**Training envelope** (model.json `envelope`, {env.get('split')}, {env.get('samples')} samples): "
            + "; ".join(parts) + ". `ustar replay` reports each flight's excursions from it "
            "(docs/metrics.md \"Training envelope\")."]


def write_checkpoint(model: UStarModel, out_dir: str | os.PathLike, card: dict,
                     golden_episodes: list[Episode], model_card: str | None = None) -> Path:
    """Write model.safetensors, model.json, golden.safetensors into `out_dir` atomically.

    The model is first rounded to F32 (what the file holds), so the golden outputs are
    exactly those of the stored weights. `model_card`, when given, is written as
    MODEL_CARD.md unless the folder holds a hand-written one (without `GENERATED_MARK`).
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    sd = state_dict_f32(model)
    m32 = copy.deepcopy(model).float()
    m32.load_state_dict(sd)
    golden = golden_tensors(m32, golden_episodes)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp", dir=out_dir.parent))
    try:
        meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION)}
        for name, tensors in (("model.safetensors", sd), ("golden.safetensors", golden)):
            save_file(tensors, str(tmp / name), metadata=meta)
            canonical_header(tmp / name)
        with open(tmp / "model.json", "w", encoding="utf-8") as f:
            json.dump(card, f, indent=2)
            f.write("\n")
        for p in tmp.iterdir():
            os.chmod(p, 0o644)
        keep = [p for p in (out_dir.glob("*.md") if out_dir.exists() else []) if p.is_file()]
        if model_card is not None:
            (tmp / "MODEL_CARD.md").write_text(model_card, encoding="utf-8")
            os.chmod(tmp / "MODEL_CARD.md", 0o644)
            keep = [p for p in keep if p.name != "MODEL_CARD.md"
                    or not p.read_text(encoding="utf-8", errors="replace").startswith(GENERATED_MARK)]
        for p in keep:  # a hand-written MODEL_CARD.md survives a re-export
            shutil.copy2(p, tmp / p.name)
        replace_folder(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def replace_folder(tmp: Path, out_dir: Path) -> None:
    """Put the finished folder `tmp` (a sibling of `out_dir`) in `out_dir`'s place by renames."""
    os.chmod(tmp, 0o755)
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old{os.getpid()}")
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _flag(arch: dict, key: str, card_path: Path) -> bool:
    """An optional boolean of the architecture block (absent: false)."""
    v = arch.get(key, False)
    if not isinstance(v, bool):
        raise CheckpointError(f"{card_path}: architecture.{key} must be true or false, got {v!r}")
    return v


def load_checkpoint(path: str | os.PathLike) -> tuple[UStarModel, dict]:
    """Load a checkpoint folder; checks format, variant/components, tensors, scalers and tau."""
    path = Path(path)
    if (path / "switch.json").is_file():
        raise CheckpointError(f"{path}: a switch (switch.json) of two checkpoints, not one; "
                              f"name an expert ({path / 'nominal'} or {path / 'robust'}), "
                              "or replay the switch with `ustar replay` or `ustar-train evaluate`")
    card_path, st_path = path / "model.json", path / "model.safetensors"
    for p in (card_path, st_path):
        if not p.exists():
            raise CheckpointError(f"{p}: missing")
    try:
        card = json.loads(card_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{card_path}: not valid JSON ({e})") from None
    if card.get("format") != FORMAT or card.get("format_version") not in READABLE_VERSIONS:
        raise CheckpointError(f"{card_path}: format {card.get('format')!r} version {card.get('format_version')!r}, "
                              f"expected {FORMAT!r} {' or '.join(map(str, READABLE_VERSIONS))}")
    arch = card.get("architecture", {})
    try:
        cfg = ModelConfig(variant=card["variant"], history=int(arch["history"]), dt=float(arch["dt"]),
                          hidden_size=int(arch["hidden_size"]), head_hidden=int(arch["head_hidden"]),
                          gate_floor=float(arch["gate_floor"]), logvar_clip=tuple(arch["logvar_clip"]),
                          integrator=arch["integrator"], tau_init=float(arch["tau_init"]),
                          nominal=dict(card.get("physics", {}).get("nominal", {})),
                          innovation=_flag(arch, "innovation", card_path),
                          innovation_hold=_flag(arch, "innovation_hold", card_path),
                          innovation_context=_flag(arch, "innovation_context", card_path),
                          **{k: int(arch[k]) for k in ("fno_width", "fno_modes", "fno_layers") if k in arch})
    except KeyError as e:
        raise CheckpointError(f"{card_path}: missing field {e}") from None
    except ValueError as e:
        raise CheckpointError(f"{card_path}: {e}") from None
    if arch.get("encoder", "gru") != cfg.encoder():
        raise CheckpointError(f"{card_path}: architecture.encoder {arch.get('encoder', 'gru')!r} does not match "
                              f"variant {cfg.variant} (encoder {cfg.encoder()!r})")
    if arch.get("components") != cfg.components():
        raise CheckpointError(f"{card_path}: components {arch.get('components')} do not match variant {cfg.variant}")
    try:
        model = UStarModel(cfg)
    except ValueError as e:
        raise CheckpointError(f"{card_path}: architecture: {e}") from None
    sd = load_file(str(st_path))
    want = model.state_dict()
    missing = sorted(set(want) - set(sd))
    extra = sorted(set(sd) - set(want))
    if missing or extra:
        raise CheckpointError(f"{st_path}: missing tensors {missing}, unexpected tensors {extra}")
    for k, v in sd.items():
        if tuple(v.shape) != tuple(want[k].shape):
            raise CheckpointError(f"{st_path}: tensor {k} has shape {list(v.shape)}, expected {list(want[k].shape)}")
        if not torch.isfinite(v).all():
            raise CheckpointError(f"{st_path}: tensor {k} holds non-finite values")
    model.load_state_dict(sd)
    for n in ("x", "u", "w", "xdot"):
        for part in ("mean", "scale"):
            a = np.asarray(card["scalers"][n][part])
            b = sd[f"scaler.{n}_{part}"].double().numpy()
            if a.shape != b.shape or np.any(np.abs(a - b) > 1e-6 * np.maximum(np.abs(b), 1e-30)):
                raise CheckpointError(f"{card_path}: scalers.{n}.{part} differs from tensor scaler.{n}_{part}")
    if cfg.components()["tau"] and abs(card["tau"] - float(torch.sigmoid(sd["tau_logit"].double()))) > 1e-9:
        raise CheckpointError(f"{card_path}: tau differs from sigmoid(tau_logit)")
    return model, card


def golden_split(groups: dict[str, list[Episode]]) -> list[Episode]:
    """Episodes for the golden file: id_test when present, else the first split there is."""
    for s in ("id_test", "id_val", "id_train"):
        if groups.get(s):
            return groups[s]
    return next(iter(groups.values()))


EXAMPLES = [
    "ustar-train export --model runs/e5-default --data data/ --out models/",
    "ustar-train export --model models/e5-default --data data/ --out models/ --name e5-copy --json",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `ustar-train export`."""
    p.add_argument("--model", required=True, help="existing checkpoint folder (model.json + model.safetensors)")
    p.add_argument("--data", required=True,
                   help="episode folder; the golden windows come from id_test (else id_val, id_train, any)")
    p.add_argument("--out", required=True, help="parent folder of the exported checkpoint, e.g. models/")
    p.add_argument("--name", default=None, help="checkpoint name (default: the card's name)")
    p.add_argument("--json", action="store_true", help='print {"exported": folder} as JSON on stdout')


def run(args: argparse.Namespace) -> int:
    """`ustar-train export`: re-export a checkpoint to <out>/<name>/ with fresh golden windows; exit status."""
    model, card = load_checkpoint(errors.model_dir(args.model))
    data = errors.data_dir(args.data)
    parent = errors.out_dir(args.out)
    name = args.name or card["name"]
    if not name or "/" in name or name in (".", ".."):
        raise UserError(f"--name: {name!r} is not a folder name")
    card["name"] = name
    errors.out_dir(parent / name, "--out/--name")
    groups = read_dir(data)
    eps = golden_split(groups)
    if groups.get("id_train"):  # the training envelope, from the data given (docs/metrics.md)
        from .envelope import compute

        card["envelope"] = compute(groups["id_train"], model.cfg.history, "id_train", data_manifest(data))
    card["format_version"] = FORMAT_VERSION
    out = write_checkpoint(model, parent / name, card, eps)
    print(json.dumps({"exported": str(out)}) if args.json else f"exported {out}")
    return 0
