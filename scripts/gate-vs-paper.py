#!/usr/bin/env python3
"""The trust-gate table of a `ustar replay` report.json (pooled `gate`, docs/metrics.md
"Gate") beside the paper's §4.4 numbers for the wind-OOD episodes, as Markdown.

Usage: python3 scripts/gate-vs-paper.py REPORT_JSON
(e.g. after `target/release/ustar replay --model models/e5-default --out reports/ood-wind
DATA/ood_wind.csv`, DATA the folder of `ustar-train datagen --preset all --seed 42`).
"""
import json
import sys

CHANNELS = ["u", "v", "w", "p", "q", "r"]
# Paper §4.4 (U-STAR-PIML, wind OOD, episodes 58-67): mean, sd, min, high-wind minus
# low-wind mean change, Spearman with wind magnitude, Spearman with raw physics mismatch.
PAPER = {
    "mean": [0.988317, 0.971110, 0.909010, 0.994318, 0.974340, 0.977636],
    "sd": [0.044000, 0.089715, 0.175155, 0.027090, 0.099239, 0.069551],
    "min": [0.321988, 0.087593, 0.083242, 0.408961, 0.071518, 0.363204],
    "change": [0.017067, 0.044974, 0.125510, 0.010410, 0.046235, 0.039794],
    "rho_wind": [0.355246, 0.141311, 0.375672, 0.345311, 0.399591, 0.293004],
    "rho_mismatch": [0.144642, 0.262004, 0.430499, 0.073019, 0.382312, 0.079727],
}


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    with open(sys.argv[1], encoding="utf-8") as f:
        rep = json.load(f)
    gate = (rep.get("pooled") or {}).get("gate")
    if not gate:
        print(f"{sys.argv[1]}: no pooled gate (checkpoint without a gate, or --no-diagnostics)", file=sys.stderr)
        return 2
    ours = {c["channel"]: c for c in gate["channels"]}
    print(f"Pooled over {gate['windows']} windows of {len(rep['flights'])} flights "
          f"(low wind: |wind| <= {gate['low_wind_max']:.3f} m/s, high wind: >= {gate['high_wind_min']:.3f} m/s).")
    print()
    print("| channel | mean (ours / paper) | SD | min | high − low wind | ρ with wind | ρ with physics mismatch |")
    print("|---|---|---|---|---|---|---|")

    def cell(a, b):
        return "–" if a is None else f"{a:.4f} / {b:.4f}"

    for k, ch in enumerate(CHANNELS):
        c = ours[ch]
        print(f"| {ch} | {cell(c['mean'], PAPER['mean'][k])} | {cell(c['sd'], PAPER['sd'][k])} | "
              f"{cell(c['min'], PAPER['min'][k])} | {cell(c['high_minus_low_wind'], PAPER['change'][k])} | "
              f"{cell(c['spearman_wind'], PAPER['rho_wind'][k])} | "
              f"{cell(c['spearman_physics_mismatch'], PAPER['rho_mismatch'][k])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
