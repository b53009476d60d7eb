#!/usr/bin/env bash
# The test command (README): all set-up, then every test of the project.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
echo "== Lint: cargo fmt, clippy (warnings are errors), ruff (training/pyproject.toml)"
cargo fmt --all --check
cargo clippy --workspace --all-targets --release --locked -- -D warnings
.venv/bin/ruff check --config training/pyproject.toml training tests/python scripts benches ulog_import/tests
echo "== CI data (2 episodes per preset) and the CI-profile E5 model"
.venv/bin/ustar-train datagen --preset all --episodes 2 --out target/ci/data --no-progress
.venv/bin/ustar-train train --variant e5 --profile ci --data target/ci/data --out target/ci/models --name e5-ci
# All ten id_test flights (seed 42, the bytes models/e5-default's card was evaluated on):
# tests/diagnose.rs checks each lies inside the shipped card's training envelope.
.venv/bin/ustar-train datagen --preset id_test --out target/ci/id_test --no-progress
# the operator variants (FNO encoder) for the Rust parity test: about a minute together
for v in e6 e7 e8; do
  .venv/bin/ustar-train train --variant $v --profile ci --data target/ci/data --out target/ci/models --name $v-ci \
    --no-eval --threads 1 --no-progress
done
# E5 with the innovation inputs, their hold and their carried context (checkpoint-format.md §3a), for the same parity test
.venv/bin/ustar-train train --variant e5 --profile ci --data target/ci/data --out target/ci/models --name e5-hold-ctx-ci \
  --innovation-hold --innovation-context --no-eval --threads 1 --no-progress
export USTAR_CI_DATA="$PWD/target/ci/data" USTAR_CI_MODEL="$PWD/target/ci/models/e5-ci"
export USTAR_ID_TEST_DATA="$PWD/target/ci/id_test/id_test.csv"
export USTAR_PARITY_EXTRA="$PWD/target/ci/models/e6-ci:$PWD/target/ci/models/e7-ci:$PWD/target/ci/models/e8-ci:$PWD/target/ci/models/e5-hold-ctx-ci"
echo "== Python tests (generator, model, CI-profile training and export)"
.venv/bin/python -m pytest -q training/tests
echo "== Rust tests (episode format, importer, predictor parity, replay, shadow)"
cargo test --workspace --release --locked
scripts/fuzz-smoke.sh
