#!/usr/bin/env bash
# The main job (README): all set-up, then replay the shipped model on the bundled flights.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec target/release/ustar replay "$@"
