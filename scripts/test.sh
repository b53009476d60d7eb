#!/usr/bin/env bash
# The test command (README): all set-up, then every test of the project.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
echo "== Python tests (generator, model, CI-profile training and export)"
.venv/bin/python -m pytest -q training/tests
echo "== Rust tests (episode format, importer, predictor parity, replay, shadow)"
cargo test --workspace --release --locked
