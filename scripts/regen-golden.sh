#!/usr/bin/env bash
# Regenerates tests/golden/ (console summary and report.md of `ustar replay` on the
# bundled samples, timings and output paths masked). Review the diff before committing.
set -euo pipefail
cd "$(dirname "$0")/.."
USTAR_REGEN_GOLDEN=1 cargo test --release --test replay_verdict -- --test-threads 1
git --no-pager diff --stat -- tests/golden
