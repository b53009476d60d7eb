#!/usr/bin/env bash
# Regenerates the bundled sample flights in data/samples/ from scratch:
# simulated episodes from the seed-42 JSBSim presets, and real PX4 flights from the
# bundled logs through the importer. Usage: scripts/make-samples.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-work-data/samples-build}
mkdir -p "$work" data/samples
.venv/bin/ustar-train datagen --preset all --seed 42 --out "$work/data"
.venv/bin/python - "$work/data" <<'PY'
import sys
from ustar_train.episodes import read_episodes, write_episodes
picks = {"id_test": [48, 49], "ood_wind": [58], "ood_param": [68]}
for preset, ids in picks.items():
    for e in read_episodes(f"{sys.argv[1]}/{preset}.csv"):
        if e.id in ids:
            write_episodes(f"data/samples/sim_{preset}_{e.id}.csv", [e])
PY
