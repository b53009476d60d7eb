"""Metric-versus-severity tables over the graded presets (`ustar-train evaluate --preset graded`).

A flight's split label says where it sits on a ladder, the rule of docs/metrics.md
("Severity ladders"), the same in `ustar replay`: `<factor>_s<k>` is level k (1-4) of
factor `wind`, `param`, `noise` or `delay`; `id_test` is level 0 of every factor;
`combo_*` are the combined shifts, listed after the ladders.
"""

from __future__ import annotations

import re
from typing import Any

from . import presets as P

LEVEL0 = "id_test"
_LADDER = re.compile(r"^(wind|param|noise|delay)_s([1-9])$")
# the headline columns of a severity row (keys of evaluate.summary)
COLUMNS = ["body_velocity", "angular_rate", "attitude", "position", "rollout_position_rmse", "picp95"]


def ladder_position(split: str) -> tuple[str, int] | None:
    """(factor, level) of a split label on a ladder, or None; `id_test` is level 0 of "*"."""
    if split == LEVEL0:
        return ("*", 0)
    m = _LADDER.match(split)
    return (m.group(1), int(m.group(2))) if m else None


def presets_needed() -> list[str]:
    """The splits a severity report reads: level 0 then every graded preset."""
    return [LEVEL0] + list(P.GRADED_PRESETS)


def table(results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """{split: summary} -> {"factors": {factor: [row, ...]}, "combined": [row, ...]}; rows are
    `{"preset", "level", **summary}` in level order. Splits not present are left out."""
    factors: dict[str, list[dict[str, Any]]] = {f: [] for f in P.SEVERITY}
    combined = []
    for split, s in results.items():
        pos = ladder_position(split)
        if pos is not None:
            targets = list(factors) if pos[0] == "*" else [pos[0]]
            for f in targets:
                factors[f].append({"preset": split, "level": pos[1], **s})
        elif split.startswith("combo_"):
            combined.append({"preset": split, "level": None, **s})
    for rows in factors.values():
        rows.sort(key=lambda r: r["level"])
    return {"factors": {f: r for f, r in factors.items() if r}, "combined": combined}


def markdown(doc: dict[str, Any], title: str) -> str:
    """The severity tables as Markdown (one table per factor, then the combined shifts)."""
    def fmt(v: Any) -> str:
        return "-" if v is None else f"{v:.4g}"

    head = "| preset | level | " + " | ".join(COLUMNS) + " |\n|" + "---|" * (len(COLUMNS) + 2) + "\n"
    out = [f"### {title}\n"]
    sections = list(doc["factors"].items()) + ([("combined", doc["combined"])] if doc["combined"] else [])
    for f, rows in sections:
        out.append(f"\n{f}\n\n{head}")
        for r in rows:
            lvl = "-" if r["level"] is None else str(r["level"])
            out.append(f"| {r['preset']} | {lvl} | " + " | ".join(fmt(r.get(c)) for c in COLUMNS) + " |\n")
    return "".join(out)
