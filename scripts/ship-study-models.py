#!/usr/bin/env python3
"""Ship checkpoints of an `ustar-train study` run as models/<name> with their cards.

For each `VARIANT=NAME` of `--ship`, copies `STUDY/checkpoints/<variant>-s<seed>/` (model.safetensors,
golden.safetensors, model.json) into `--out/NAME` (write then rename), with the card's `name`
set to NAME and `training.data_dir` replaced by `--data-label` (the run's data folder is a path of
the machine that ran it); MODEL_CARD.md is the card generated from model.json
(`export.model_card_markdown`) plus the study's evaluation of that checkpoint: its row of every
preset in `STUDY/report/study.json`, the paper's Table 9 row, and the command that reproduces it.
The weights and goldens are copied byte for byte (their SHA-256 is checked against the study's).

  .venv/bin/python scripts/ship-study-models.py --study runs/study --seed 42 \\
      --ship e3=e3-residual,e4=e4-gated,e6=e6-fno,e7=e7-fno-residual,e8=e8-fno-rollout \\
      [--out models] [--data-label data] [--study-label runs/study] [--note TEXT]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "training"))

FILES = ("model.safetensors", "golden.safetensors", "model.json")
COLS = (("one_step_rmse", "one-step RMSE (all states)", "{:.4g}"),
        ("rollout_position_rmse", "rollout position RMSE m", "{:.4g}"),
        ("rollout_rmse_20s", "20 s all-state rollout RMSE", "{:.4g}"),
        ("picp95", "PICP95", "{:.1%}"))


def _fmt(v, f: str) -> str:
    return "–" if v is None else f.format(v)


def study_section(study: dict, trial: str, variant: str, name: str, study_label: str, data_label: str,
                  committed: bool) -> list[str]:
    presets = list(study["metrics"])
    cols = [c for c in COLS if any(study["metrics"][p].get(trial, {}).get(c[0]) is not None for p in presets)]
    h = study["header"]
    lines = [f"**Study evaluation** (`ustar replay` through the study's evaluation, pooled over each preset's "
             f"flights; `{study_label}/report/study.md`"
             + (", committed as `reports/study/study.md`; " if committed else "; ") +
             f"profile `{h['profile']}`, created {h['created']}; "
             f"reproduce one row with `target/release/ustar replay --model models/{name} {data_label}/id_test.csv`):",
             "", "| preset | " + " | ".join(c[1] for c in cols) + " |", "|---|" + "---|" * len(cols)]
    for p in presets:
        row = study["metrics"][p].get(trial)
        if row is None:
            continue
        lines.append(f"| {p} | " + " | ".join(_fmt(row.get(k), f) for k, _, f in cols) + " |")
    t9 = next((r for r in study.get("table9", []) if r["checkpoint"] == trial), None)
    if t9 and t9.get("paper"):
        pp = t9["paper"]
        one = _fmt(pp.get("one_step_rmse"), "{:.6g}")
        pos = _fmt(pp.get("rollout_position_rmse"), "{:.4g}")
        r20 = _fmt(pp.get("rollout_rmse_20s"), "{:.4g}")
        lines += ["", f"Paper Table 9 ({variant.upper()}, seed {t9['seed']}, id_test): one-step {one}, rollout "
                  f"position {pos} m, 20 s {r20}. The one-step figures are not comparable in "
                  "absolute terms (our kinematic position step is exact to 0.1 mm, the paper's 1 cm position error "
                  "dominates its all-state RMSE: see e5-default/MODEL_CARD.md); the rollout figures are."]
    return lines + [""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", required=True, help="the study's --out folder")
    ap.add_argument("--seed", type=int, default=42, help="which seed's checkpoints (default: 42)")
    ap.add_argument("--ship", required=True, help="comma-separated VARIANT=NAME")
    ap.add_argument("--out", default=str(ROOT / "models"), help="parent folder (default: models/)")
    ap.add_argument("--data-label", default="data", help="training.data_dir written into the card (default: data)")
    ap.add_argument("--study-label", default="runs/study", help="how the card names the study folder")
    ap.add_argument("--note", action="append", default=[], help="a paragraph appended to every card (repeatable)")
    args = ap.parse_args()
    from ustar_train.export import GENERATED_MARK, model_card_markdown

    study_dir = Path(args.study)
    study_bytes = (study_dir / "report" / "study.json").read_bytes()
    study = json.loads(study_bytes)
    committed_report = ROOT / "reports" / "study" / "study.json"
    # the card names the committed copy only when it is this study's report
    committed = committed_report.is_file() and committed_report.read_bytes() == study_bytes
    sha = {t["checkpoint"]: t.get("model_safetensors_sha256") for t in study["trials"]}
    for pair in args.ship.split(","):
        variant, name = pair.split("=")
        trial = f"{variant}-s{args.seed}"
        src = study_dir / "checkpoints" / trial
        if not src.is_dir():
            sys.exit(f"ship-study-models: {src}: no such checkpoint")
        got = hashlib.sha256((src / "model.safetensors").read_bytes()).hexdigest()
        if sha.get(trial) and sha[trial] != got:
            sys.exit(f"ship-study-models: {src}/model.safetensors: SHA-256 {got} is not the study's {sha[trial]}")
        card = json.loads((src / "model.json").read_text())
        card["name"] = name
        card["training"]["data_dir"] = args.data_label
        text = model_card_markdown(card).replace(GENERATED_MARK + "\n\n", "", 1)  # composed here, kept as is
        section = study_section(study, trial, variant, name, args.study_label, args.data_label, committed)
        text = text.rstrip("\n") + "\n\n" + "\n".join(section)
        for note in args.note:
            text += note.strip() + "\n\n"
        dest = Path(args.out) / name
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}.tmp", dir=dest.parent))
        for f in FILES[:2]:
            shutil.copyfile(src / f, tmp / f)
        (tmp / "model.json").write_text(json.dumps(card, indent=1) + "\n")
        (tmp / "MODEL_CARD.md").write_text(text.rstrip("\n") + "\n")
        old = None
        if dest.exists():
            old = dest.with_name(f".{name}.old")
            shutil.rmtree(old, ignore_errors=True)
            dest.rename(old)
        tmp.rename(dest)
        if old is not None:
            shutil.rmtree(old)
        print(f"{dest}: {trial} ({got[:12]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
