#!/usr/bin/env bash
# Issue 12's figures, reproducibly: split conformal (calibrated on id_val, evaluated on
# id_test), adaptive coverage on every preset and on PX4 flights, and the Monte Carlo
# rollout band. Writes calibration files and reports under OUT (default
# target/conformal-figures) and prints one line per figure. Slow parts: the Monte Carlo
# rollouts (a few minutes on 2 cores).
#
#   scripts/conformal-figures.sh DATA_FOLDER [OUT] [PX4_EPISODES_FOLDER...]
#
# DATA_FOLDER: the output of `ustar-train datagen --preset all` (id_val.csv, id_test.csv,
# ood_*.csv). PX4_EPISODES_FOLDER: `ustar import` outputs (the PX4 samples in data/samples
# are always included). Environment: MODEL (default models/e5-default), SAMPLES (Monte Carlo
# trajectories per flight, default 16; 0 skips the rollout), GAMMA (default 0.1).
set -euo pipefail
cd "$(dirname "$0")/.."
data=${1:?usage: scripts/conformal-figures.sh DATA_FOLDER [OUT] [PX4_EPISODES_FOLDER...]}
out=${2:-target/conformal-figures}
shift $(( $# >= 2 ? 2 : 1 ))
model=${MODEL:-models/e5-default}
samples=${SAMPLES:-16}
gamma=${GAMMA:-0.1}
bin=target/release/ustar
[ -x "$bin" ] || cargo build --release --locked
mkdir -p "$out"
py=.venv/bin/python
[ -x "$py" ] || py=python3

mc_flags=()
if [ "$samples" -gt 0 ]; then mc_flags=(--rollout-samples "$samples"); fi
"$bin" calibrate --model "$model" --out "$out/calibration.json" "${mc_flags[@]}" "$data/id_val.csv" >/dev/null
echo "== split conformal: calibrated on id_val, evaluated on id_test ($model)"
roll=(--no-rollout)
if [ "$samples" -gt 0 ]; then roll=(--rollout-samples "$samples"); fi
"$bin" replay --model "$model" --calibration "$out/calibration.json" --adaptive --gamma "$gamma" "${roll[@]}" \
  --out "$out/id_test" "$data/id_test.csv" >/dev/null
summary() {
  "$py" - "$1" "$2" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
what = sys.argv[2]
f = lambda v: "-" if v is None else f"{v:.4f}"
def line(s):
    u = s["uncertainty"] or {}
    c, a = u.get("calibrated"), u.get("adaptive")
    out = f"  {s['name']:<48} windows {s['windows']:>6}  raw PICP95 {f(u.get('picp95'))} MPIW95 {f(u.get('mpiw95'))}"
    if c and what in ("cal", "all"):
        out += f"  cal PICP90 {f(c['picp90'])} PICP95 {f(c['picp95'])} MPIW95 {f(c['mpiw95'])} IS95 {f(c['interval_score95'])}"
    if a and what in ("ada", "all"):
        out += f"  adaptive PICP95 {f(a['picp95'])} worst10s {f(a['worst_window_picp95'])} MPIW95 {f(a['mpiw95'])}"
    return out
p = r["pooled"]
print(line(p))
if what in ("cal", "all") and p["uncertainty"] and p["uncertainty"].get("calibrated"):
    for g, v in p["uncertainty"]["calibrated"]["groups"].items():
        raw = p["uncertainty"]["groups"].get(g, {})
        print(f"    {g:<14} raw PICP90 {f(raw.get('picp90'))} PICP95 {f(raw.get('picp95'))}  cal PICP90 {f(v['picp90'])} PICP95 {f(v['picp95'])} MPIW95 {f(v['mpiw95'])}")
for fl in r["flights"]:
    print(line(fl))
ro = p.get("rollout") or {}
ru = ro.get("uncertainty")
if ru:
    print(f"  rollout (Monte Carlo, {ru['samples']} samples, seed {ru['seed']}):")
    for h, v in ru["horizons"].items():
        if v is None:
            print(f"    {h:>4} s: -")
            continue
        c = v.get("calibrated") or {}
        print(f"    {h:>4} s: MC PICP95 {f(v['picp95'])} MPIW95 {f(v['mpiw95'])}  calibrated PICP95 {f(c.get('picp95'))} MPIW95 {f(c.get('mpiw95'))}  flights {v['flights']}")
PY
}
summary "$out/id_test/report.json" all
for preset in id_val id_test ood_wind ood_param ood_noise ood_delay; do
  [ -f "$data/$preset.csv" ] || continue
  echo "== adaptive (gamma $gamma) on $preset, $model; calibration from id_val${samples:+, rollout band}"
  "$bin" replay --model "$model" --calibration "$out/calibration.json" --adaptive --gamma "$gamma" "${roll[@]}" \
    --out "$out/$preset" "$data/$preset.csv" >/dev/null
  summary "$out/$preset/report.json" all
done
px4=(data/samples/px4_*.csv "$@")
echo "== adaptive (gamma $gamma) on PX4 flights, $model (no calibration: they are another airframe)"
"$bin" replay --model "$model" --adaptive --gamma "$gamma" --no-rollout --out "$out/px4" "${px4[@]}" >/dev/null
summary "$out/px4/report.json" ada
