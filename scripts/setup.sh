#!/usr/bin/env bash
# One-time set-up on a fresh machine: the release binary and the training venv.
# Idempotent: re-running only redoes what is missing or out of date.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
  echo "== ustar set-up: rustfmt and clippy (the test command's lint step)"
  rustup component add rustfmt clippy
fi
echo "== ustar set-up: cargo build --release"
cargo build --release --locked 2>&1 | tail -n 3

if [ ! -x .venv/bin/python ]; then
  echo "== ustar set-up: creating .venv"
  python3 -m venv .venv
fi
stamp=.venv/.ustar-requirements
if ! cmp -s training/requirements.txt "$stamp" 2>/dev/null; then
  echo "== ustar set-up: installing pinned Python packages (PyTorch is large: about 2 minutes)"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -r training/requirements.txt
  cp training/requirements.txt "$stamp"
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -e training
echo "== ustar set-up: done (target/release/ustar, .venv/bin/ustar-train)"
