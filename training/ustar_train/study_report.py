"""The report of `ustar-train study`: Tables 9 and 10 beside the paper's, seed-wise winners, Figure 14.

`build_report` turns the per-checkpoint replay numbers into one JSON document
(`schema: ustar-study-report`, see docs/study-report.md); `write_report`
writes study.json, study.md and study.html (inline SVG, no scripts) into the report folder,
each through a temporary file and a rename. The paper's values come from
`data/paper_tables.json` (transcribed from Tables 9 and 10 and §4.5). Table 10 statistics:
sample mean, sample SD (n - 1) and the two-sided 95 % Student t interval
`mean ± t_{0.975, n-1} SD / sqrt(n)` over the seeds.
"""

from __future__ import annotations

import html
import json
import math
import os
import tempfile
import time
from pathlib import Path

METRICS = ["one_step_rmse", "rollout_position_rmse", "rollout_rmse_20s", "picp95"]
#: the metrics of Table 10, the seed-wise winners and Figure 14 (lower is better)
SEED_METRICS = ["one_step_rmse", "rollout_position_rmse", "rollout_rmse_20s"]
LABELS = {"one_step_rmse": "One-step RMSE", "rollout_position_rmse": "Rollout pos. RMSE (m)",
          "rollout_rmse_20s": "20 s RMSE", "picp95": "PICP 95"}
DIGITS = {"one_step_rmse": 6, "rollout_position_rmse": 2, "rollout_rmse_20s": 3, "picp95": 4}
SCHEMA_VERSION = 1
WINNER_NOTE = ("§4.5 names seed-wise winners for the two rollout metrics only; for the one-step RMSE it says "
               "that E5's is below E2's at all five seeds.")


def paper_tables() -> dict:
    """The paper's Tables 9 and 10 and §4.5 seed-wise winners (data/paper_tables.json)."""
    with open(Path(__file__).with_name("data") / "paper_tables.json", encoding="utf-8") as f:
        return json.load(f)


def t_crit95(df: int) -> float:
    """t_{0.975, df}: scipy's when installed, else the exact incomplete-beta inversion of metrics.py."""
    try:
        from scipy.stats import t

        return float(t.ppf(0.975, df))
    except ImportError:
        from .metrics import t_quantile

        return t_quantile(0.975, df)


def seed_stats(values: list[float | None]) -> dict:
    """n, mean, sample SD and the two-sided 95 % t interval of the finite values (None where undefined)."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    n = len(v)
    out = {"n": n, "mean": None, "sd": None, "ci95_low": None, "ci95_high": None, "t_crit": None}
    if n:
        out["mean"] = sum(v) / n
    if n >= 2:
        m = out["mean"]
        sd = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1))
        t = t_crit95(n - 1)
        hw = t * sd / math.sqrt(n)
        out.update(sd=sd, t_crit=t, ci95_low=m - hw, ci95_high=m + hw)
    return out


def _winner(row: dict[str, float | None]) -> str | None:
    finite = {k: v for k, v in row.items() if v is not None and math.isfinite(v)}
    return min(finite, key=lambda k: (finite[k], k)) if finite else None


def build_report(trials: list[tuple[str, int, str]], variants: list[str], seeds: list[int], profile: str,
                 metrics: dict[str, dict[str, dict]], markers: dict[str, dict], runs: list[dict], machine: dict,
                 address: str | None, presets: list[str]) -> dict:
    """The study report document from `metrics[preset][trial name]` (study.replay_metrics)."""
    paper = paper_tables()
    by = {(v, s): name for v, s, name in trials}
    first = seeds[0]
    idt = metrics["id_test"]
    table9 = []
    for v in variants:
        name = by.get((v, first))
        if name is None:
            continue
        table9.append({"variant": v, "seed": first, "checkpoint": name,
                       "ours": {m: idt[name][m] for m in METRICS},
                       "paper": {m: paper["table9"].get(v, {}).get(m) for m in METRICS + ["runtime_ms"]}})
    multi = [v for v in variants if v != "e1"]

    def table10_of(preset: str, with_paper: bool) -> list[dict]:
        rows = []
        for v in multi:
            row = {"variant": v, "seeds": seeds, "metrics": {}}
            for m in METRICS:
                vals = [metrics[preset][by[(v, s)]][m] for s in seeds]
                st = seed_stats(vals)
                st["values"] = vals
                if with_paper:
                    p = paper["table10"].get(v, {}).get(m)
                    st["paper"] = {"mean": p[0], "sd": p[1]} if p else None
                row["metrics"][m] = st
            rows.append(row)
        return rows

    winners = {}
    for m in SEED_METRICS:
        rows = []
        for s in seeds:
            vals = {v: idt[by[(v, s)]][m] for v in multi}
            pw = paper["seed_winners"].get(m)
            rows.append({"seed": s, "winner": _winner(vals), "values": vals,
                         "paper_winner": pw[paper["seeds"].index(s)] if pw and s in paper["seeds"] else None})
        counts: dict[str, int] = {}
        for r in rows:
            if r["winner"]:
                counts[r["winner"]] = counts.get(r["winner"], 0) + 1
        means = {v: seed_stats([idt[by[(v, s)]][m] for s in seeds])["mean"] for v in multi}
        winners[m] = {"per_seed": rows, "wins": counts, "lowest_mean": _winner(means)}
    done_runs = [r for r in runs if r.get("wall_time_s") is not None]
    header = {"profile": profile, "variants": variants, "seeds": seeds, "trials": len(trials),
              "presets": presets, "wall_time_s": sum(r["wall_time_s"] for r in done_runs),
              "runs": len(done_runs),
              "train_time_s_sum": sum(markers[n]["train_wall_time_s"] for _, _, n in trials),
              "machine": machine, "ray_version": runs[-1].get("ray_version") if runs else None,
              "ray_address": address or "local", "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    try:
        import torch

        header["torch_version"] = torch.__version__
    except ImportError:
        header["torch_version"] = None
    return {"schema": "ustar-study-report", "schema_version": SCHEMA_VERSION, "header": header,
            "trials": [{"variant": v, "seed": s, "checkpoint": f"checkpoints/{n}",
                        "train_wall_time_s": markers[n]["train_wall_time_s"],
                        "model_safetensors_sha256": markers[n]["sha256"].get("model.safetensors")}
                       for v, s, n in trials],
            "metrics": metrics, "table9": table9, "table10": table10_of("id_test", True),
            "winners": winners,
            "shift": {p: table10_of(p, False) for p in presets if p != "id_test"},
            "paper_source": paper["source"]}


def _f(v: float | None, m: str) -> str:
    if v is None or not math.isfinite(v):
        return "–"
    return f"{v:.{DIGITS[m]}f}"


def _ms(st: dict, m: str) -> str:
    if st["mean"] is None:
        return "–"
    return _f(st["mean"], m) + ("" if st["sd"] is None else f" ± {_f(st['sd'], m)}")


def _ci(st: dict, m: str) -> str:
    if st["ci95_low"] is None:
        return "–"
    return f"[{_f(st['ci95_low'], m)}, {_f(st['ci95_high'], m)}]"


def _dur(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def header_lines(doc: dict) -> list[str]:
    """The header facts: profile, wall time, machine, Ray version."""
    h = doc["header"]
    mc = h["machine"]
    return [f"profile `{h['profile']}`; {h['trials']} trials (variants {', '.join(h['variants'])}; seeds "
            f"{', '.join(map(str, h['seeds']))}; E1 at the first seed only)",
            f"wall time {_dur(h['wall_time_s'])} over {h['runs']} completed run(s) of the command "
            f"(training time summed over trials {_dur(h['train_time_s_sum'])})",
            f"machine: {mc['cpu_model']}, {mc['cores']} cores ({mc['os']}); Ray {h['ray_version']} "
            f"({h['ray_address']}), torch {h['torch_version']}; created {h['created']}"]


def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def table9_rows(doc: dict) -> tuple[list[str], list[list[str]]]:
    head = ["Experiment"] + [x for m in METRICS for x in (f"{LABELS[m]}", "paper")]
    rows = [[r["variant"].upper()] + [x for m in METRICS for x in (_f(r["ours"][m], m), _f(r["paper"][m], m))]
            for r in doc["table9"]]
    return head, rows


def table10_rows(rows10: list[dict], paper: bool) -> tuple[list[str], list[list[str]]]:
    head = ["Experiment", "n"]
    for m in SEED_METRICS + ["picp95"]:
        head += [f"{LABELS[m]} mean ± SD", "95 % t interval"] + (["paper"] if paper and m != "picp95" else [])
    rows = []
    for r in rows10:
        n = r["metrics"]["one_step_rmse"]["n"]
        row = [r["variant"].upper(), str(n)]
        for m in SEED_METRICS + ["picp95"]:
            st = r["metrics"][m]
            row += [_ms(st, m), _ci(st, m)]
            if paper and m != "picp95":
                p = st.get("paper")
                row.append("–" if not p else f"{_f(p['mean'], m)} ± {_f(p['sd'], m)}")
        rows.append(row)
    return head, rows


def winner_rows(doc: dict) -> tuple[list[str], list[list[str]]]:
    head = ["Metric", "Seed", "Lowest (ours)", "Lowest (paper §4.5)"]
    rows = []
    for m in SEED_METRICS:
        w = doc["winners"][m]
        for r in w["per_seed"]:
            rows.append([LABELS[m], str(r["seed"]), (r["winner"] or "–").upper(), (r["paper_winner"] or "–").upper()])
        rows.append([LABELS[m], "lowest mean", (w["lowest_mean"] or "–").upper(), ""])
    return head, rows


def markdown(doc: dict) -> str:
    """study.md."""
    out = ["# Study: E1-E8 over seeds (paper Tables 9 and 10, Figure 14)", ""]
    out += [f"- {x}" for x in header_lines(doc)] + [""]
    out += ["## Table 9: ID test, seed " + str(doc["header"]["seeds"][0]), ""]
    out += _md_table(*table9_rows(doc))
    out += ["", "PICP 95 only for variants with the log-variance head (E5). The paper's runtime column "
            "(RTX 4070 GPU) is in study.json (`table9[].paper.runtime_ms`); this study does not time inference.", ""]
    out += ["## Table 10: ID test, E2-E8 over the seeds", ""]
    out += _md_table(*table10_rows(doc["table10"], True))
    out += ["", "Sample mean ± sample SD over the seeds; the interval is the two-sided 95 % Student t interval "
            "(n - 1 degrees of freedom). Paper: mean ± SD over seeds 42, 142, 242, 342, 442.", ""]
    out += ["## Seed-wise lowest-error variant (§4.5)", ""]
    out += _md_table(*winner_rows(doc))
    out += ["", WINNER_NOTE]
    for p, rows in doc["shift"].items():
        out += ["", f"## Shift preset `{p}`: E2-E8 over the seeds", ""]
        out += _md_table(*table10_rows(rows, False))
    out += ["", "Figure 14-style plots: study.html. The replays with every checkpoint (comparison, pairwise t tests): "
            "`../replay/<preset>/` of the study folder.", ""]
    return "\n".join(out)


def _svg_panel(rows10: list[dict], m: str, x0: float, w: float, h: float, zero: bool) -> str:
    """One Figure 14 panel: per variant the mean (dot) with its 95 % t interval (bar) and the paper's mean (ring)."""
    pts = []
    for r in rows10:
        st = r["metrics"][m]
        p = st.get("paper")
        vals = [x for x in (st["mean"], st["ci95_low"], st["ci95_high"], p and p["mean"]) if x is not None]
        pts.append((r["variant"], st, p, vals))
    allv = [v for *_, vals in pts for v in vals if math.isfinite(v)]
    if not allv:
        return ""
    lo, hi = (0.0 if zero else min(allv)), max(allv)
    if hi <= lo:
        hi = lo + (abs(lo) or 1.0)
    pad = 0.05 * (hi - lo)
    lo, hi = (lo if zero else lo - pad), hi + pad
    top, bot, left = 30.0, h - 30.0, x0 + 60.0

    def y(v: float) -> float:  # clipped to the panel (a t interval may reach below zero)
        return bot - (min(max(v, lo), hi) - lo) / (hi - lo) * (bot - top)

    s = [f'<text x="{x0 + w / 2:.1f}" y="16" text-anchor="middle" font-size="13">{html.escape(LABELS[m])}</text>',
         f'<line x1="{left}" y1="{top}" x2="{left}" y2="{bot}" stroke="#333"/>',
         f'<line x1="{left}" y1="{bot}" x2="{x0 + w - 10}" y2="{bot}" stroke="#333"/>']
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        s.append(f'<text x="{left - 4}" y="{y(v) + 4:.1f}" text-anchor="end" font-size="10">{v:.4g}</text>')
        s.append(f'<line x1="{left - 3}" y1="{y(v):.1f}" x2="{left}" y2="{y(v):.1f}" stroke="#333"/>')
    step = (x0 + w - 10 - left) / max(len(pts), 1)
    for i, (v, st, p, _) in enumerate(pts):
        cx = left + step * (i + 0.5)
        s.append(f'<text x="{cx:.1f}" y="{bot + 16}" text-anchor="middle" font-size="11">{v.upper()}</text>')
        if st["ci95_low"] is not None:
            s.append(f'<line x1="{cx:.1f}" y1="{y(st["ci95_low"]):.1f}" x2="{cx:.1f}" y2="{y(st["ci95_high"]):.1f}" '
                     f'stroke="#1f77b4" stroke-width="2"/>')
        if st["mean"] is not None:
            s.append(f'<circle cx="{cx:.1f}" cy="{y(st["mean"]):.1f}" r="4" fill="#1f77b4"/>')
        if p:
            s.append(f'<circle cx="{cx + 8:.1f}" cy="{y(p["mean"]):.1f}" r="4" fill="none" stroke="#d62728" '
                     f'stroke-width="1.5"/>')
    return "\n".join(s)


def figure14_svg(rows10: list[dict]) -> str:
    """Figure 14-style three panels (a: local scale, b, c: from zero), inline SVG."""
    w, h = 300.0, 260.0
    panels = [_svg_panel(rows10, m, i * w, w, h, zero=(i > 0)) for i, m in enumerate(SEED_METRICS)]
    legend = (f'<circle cx="20" cy="{h + 6}" r="4" fill="#1f77b4"/><text x="30" y="{h + 10}" font-size="11">'
              f'ours: mean, bar = 95 % t interval over seeds</text>'
              f'<circle cx="320" cy="{h + 6}" r="4" fill="none" stroke="#d62728"/><text x="330" y="{h + 10}" '
              f'font-size="11">paper Table 10 mean</text>')
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{3 * w:.0f}" height="{h + 20:.0f}" '
            f'viewBox="0 0 {3 * w:.0f} {h + 20:.0f}" font-family="sans-serif">' + "\n".join(panels) + legend + "</svg>")


def _html_table(head: list[str], rows: list[list[str]]) -> str:
    e = html.escape
    return ("<table><tr>" + "".join(f"<th>{e(c)}</th>" for c in head) + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows) + "</table>")


def html_page(doc: dict) -> str:
    """study.html: the tables and the Figure 14 plots (inline CSS and SVG)."""
    e = html.escape
    parts = ["<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>ustar study</title><style>"
             "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;margin:1em 0}"
             "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px;text-align:right}"
             "th{background:#eee}</style></head><body>",
             "<h1>Study: E1-E8 over seeds (paper Tables 9 and 10, Figure 14)</h1><ul>"]
    parts += [f"<li>{e(x)}</li>" for x in header_lines(doc)]
    parts.append("</ul>")
    parts += [f"<h2>Table 9: ID test, seed {doc['header']['seeds'][0]}</h2>", _html_table(*table9_rows(doc))]
    parts += ["<h2>Table 10: ID test, E2-E8 over the seeds</h2>", _html_table(*table10_rows(doc["table10"], True))]
    parts += ["<h2>Figure 14: ID test over the seeds</h2>", figure14_svg(doc["table10"])]
    parts += ["<h2>Seed-wise lowest-error variant (§4.5)</h2>", _html_table(*winner_rows(doc)),
              f"<p>{e(WINNER_NOTE)}</p>"]
    for p, rows in doc["shift"].items():
        parts += [f"<h2>Shift preset {e(p)}</h2>", _html_table(*table10_rows(rows, False)), figure14_svg(rows)]
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(doc: dict, report_dir: Path) -> list[Path]:
    """study.json, study.md, study.html into `report_dir`, each written to a temporary file and renamed."""
    report_dir.mkdir(parents=True, exist_ok=True)
    texts = {"study.json": json.dumps(doc, indent=1, allow_nan=False) + "\n", "study.md": markdown(doc),
             "study.html": html_page(doc)}
    paths = []
    for name, text in texts.items():
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", dir=report_dir)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, report_dir / name)
        paths.append(report_dir / name)
    return paths
