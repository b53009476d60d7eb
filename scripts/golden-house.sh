#!/usr/bin/env bash
# Golden outputs for refactors that must not change behaviour (issue 11): the default
# `ustar replay` report.json, the CSVs and summaries of `ustar import` on every bundled and
# shared log, and a shadow summary over the shared mission_05 tlog.
# Usage: scripts/golden-house.sh OUTDIR   (then: diff -r OLD NEW)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/golden-house.sh OUTDIR}
bin=target/release/ustar
shared=../shared/data
rm -rf "$out"; mkdir -p "$out/import" "$out/replay" "$out/shadow"
# replay replaces its --out folder as a whole and refuses one holding other files, so the
# console text is moved in afterwards (docs/report-schema.md)
rmdir "$out/replay"
"$bin" replay --out "$out/replay" > "$out/replay-console.txt"
mv "$out/replay-console.txt" "$out/replay/console.txt"
logs=(tests/data/ulog/*.ulg)
for f in "$shared"/ulog/*.ulg "$shared"/mavlink/*.ulg; do [ -f "$f" ] && logs+=("$f"); done
# one input per call, so the order of parallel workers cannot matter
for f in "${logs[@]}"; do
  "$bin" import "$f" --out "$out/import" > /dev/null 2>&1 || true
done
if [ -f "$shared/mavlink/fw_sitl_sih_px4v1.16_mission_05.tlog" ]; then
  "$bin" shadow --connect "file:$shared/mavlink/fw_sitl_sih_px4v1.16_mission_05.tlog" \
    --model models/e5-default --plain --summary "$out/shadow/mission_05.json" \
    --record "$out/shadow/mission_05.csv" > "$out/shadow/console.txt" 2>&1 || true
fi
# absolute paths and timings are not behaviour
find "$out" -type f \( -name '*.json' -o -name '*.txt' -o -name '*.md' \) -print0 |
  xargs -0 sed -i -E -e "s#$(pwd)#REPO#g" -e 's#"(elapsed|wall)[a-z_]*": *[0-9.e+-]+#"\1": T#g'
echo "golden outputs in $out"
