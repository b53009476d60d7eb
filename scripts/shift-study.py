#!/usr/bin/env python3
"""The shift study of the model cards: every checkpoint on every evaluation preset, by `ustar replay`.

Generates (or reuses) the paper presets, the nominal family and the graded ladders under
WORK, replays each checkpoint on each preset's CSV (one-step and rollout, as the cards report
them) and on all graded presets together (the severity tables), and prints Markdown tables:
one row per preset with each model's figures side by side and the paper's E5 (Tables 5 and 8)
where it reports that preset, then each model's severity tables.

  .venv/bin/python scripts/shift-study.py --models models/e5-default models/e5-robust [--work DIR] [--out FILE]

Replay and `ustar-train evaluate` agree on these figures (tests/replay_crosscheck.rs); replay is
used because it is about ten times faster. Nothing random happens here: the data come from
seed 42, the replay is deterministic.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "training"))

from ustar_train import presets as P  # noqa: E402

EVAL_PRESETS = ["id_test", "ood_wind", "ood_param", "ood_noise", "ood_delay", "id_test_nominal", "wind_val"]
COLS = [("body vel.", lambda p: p["one_step"]["model"]["body_velocity"]),
        ("ang. rate", lambda p: p["one_step"]["model"]["angular_rate"]),
        ("rollout pos. m", lambda p: (p["rollout"] or {}).get("position_rmse")),
        ("PICP95", lambda p: (p["uncertainty"] or {}).get("picp95"))]


# The paper's E5 (Table 5: body velocity, angular rate, rollout position; Table 8: PICP95), for
# the presets it reports, in COLS order.
PAPER = {"id_test": (0.00321, 0.000295, 18.82, 1.0000), "ood_wind": (0.02853, 0.001920, 72.76, 0.9668),
         "ood_param": (0.00306, 0.000266, 15.31, 0.9999), "ood_noise": (0.00309, 0.000267, 12.97, 0.9999),
         "ood_delay": (0.00295, 0.000348, 13.73, 0.9999)}


def fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def ensure_data(work: Path) -> dict[str, Path]:
    """{preset: csv}: generated with seed 42 where missing."""
    ustar_train = ROOT / ".venv" / "bin" / "ustar-train"
    for group in ("all", "nominal", "graded"):
        names = P.expand(group)
        if not all((work / f"{n}.csv").is_file() for n in names):
            subprocess.run([str(ustar_train), "datagen", "--preset", group, "--seed", "42", "--out", str(work),
                            "--no-progress"], check=True, stdout=subprocess.DEVNULL)
    return {n: work / f"{n}.csv" for n in P.PRESET_ORDER}


def replay(model: str, inputs: list[Path], out: Path) -> dict:
    r = subprocess.run([str(ROOT / "target" / "release" / "ustar"), "replay", "--model", model, "--out", str(out),
                        "--no-diagnostics", "--json", *map(str, inputs)], check=True, capture_output=True, text=True)
    return json.loads(r.stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", required=True, help="checkpoint folders")
    ap.add_argument("--work", default=None, help="data folder (default: a temporary folder)")
    ap.add_argument("--out", default=None, help="also write the Markdown here (default: stdout only)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.work) if a.work else Path(tmp) / "data"
        work.mkdir(parents=True, exist_ok=True)
        csv = ensure_data(work)
        names = [Path(m).name for m in a.models]
        lines = ["| preset | " + " | ".join(f"{c} {n}" for n in [*names, "paper"] for c, _ in COLS) + " |",
                 "|---|" + "---|" * (len(COLS) * (len(names) + 1))]
        for preset in EVAL_PRESETS:
            cells = []
            for m in a.models:
                doc = replay(m, [csv[preset]], Path(tmp) / "r")
                cells += [fmt(get(doc["pooled"])) for _, get in COLS]
            cells += [fmt(v) for v in PAPER.get(preset, (None,) * len(COLS))]
            lines.append(f"| {preset} | " + " | ".join(cells) + " |")
        text = "\n".join(lines) + "\n"
        for m in a.models:
            graded = [csv["id_test"]] + [csv[p] for p in P.GRADED_PRESETS]
            out = Path(tmp) / "g"
            replay(m, graded, out)
            md = (out / "report.md").read_text()
            sev = md[md.index("## Metric versus severity"):]
            text += f"\n### {Path(m).name}: metric versus severity\n" + sev.split("\n", 1)[1]
    print(text)
    if a.out:  # written whole, then renamed into place
        out = Path(a.out)
        tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
