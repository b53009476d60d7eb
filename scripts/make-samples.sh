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
# Real PX4 flights through the importer (the logs and their provenance: tests/data/ulog/).
cargo build --release --locked -q
target/release/ustar import tests/data/ulog/fw_sitl_sih_px4v1.16_mission_03_windpatch.ulg \
  tests/data/ulog/fw_real_v1.11_f16rc_manual_actctl0.ulg --out "$work/imported"
cp "$work/imported/fw_sitl_sih_px4v1.16_mission_03_windpatch.0.csv" data/samples/px4_sitl_mission_03_windpatch.csv
cp "$work/imported/fw_real_v1.11_f16rc_manual_actctl0.0.csv" data/samples/px4_real_f16rc_actctl0.csv
