#!/usr/bin/env bash
# Short, bounded fuzz run of the ULog importer: the cargo-fuzz target
# fuzz/fuzz_targets/import_bytes.rs (any bytes through framing, px4-ulog parsing,
# decoding and the meaning layer) for FUZZ_SECONDS (default 45) seconds, seeded with
# the first 64 kB of each fixture log. Fails on a panic, a leak/overflow (AddressSanitizer),
# a run over 10 s, or more than 1 GB of memory. Only the stable toolchain is installed:
# RUSTC_BOOTSTRAP=1 lets cargo-fuzz use the nightly flags it needs.
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${FUZZ_SECONDS:-45}"
if ! cargo fuzz --version 2>/dev/null | grep -q "^cargo-fuzz 0.13.2$"; then
    echo "== installing cargo-fuzz 0.13.2 (crates.io)"
    cargo install cargo-fuzz --version 0.13.2 --locked
fi
corpus=fuzz/corpus/import_bytes
mkdir -p "$corpus"
for f in tests/data/ulog/*.ulg; do
    head -c 65536 "$f" > "$corpus/seed-$(basename "$f" .ulg)"
done
echo "== fuzzing ulog_import for ${secs} s (cargo fuzz run import_bytes)"
cd fuzz
log=target/fuzz-smoke.log
mkdir -p target
set +e
RUSTC_BOOTSTRAP=1 cargo fuzz run import_bytes "../$corpus" -- \
    -max_total_time="$secs" -max_len=131072 -timeout=10 -rss_limit_mb=1024 -print_final_stats=1 >"$log" 2>&1
rc=$?
set -e
grep -E "^(#[0-9]+.*(DONE|INITED)|stat::number_of_executed_units|stat::peak_rss_mb|Done )" "$log" || true
if [ "$rc" -ne 0 ]; then
    tail -n 60 "$log"
    echo "fuzz smoke run FAILED (exit $rc); the failing input is in fuzz/artifacts/import_bytes/" >&2
    exit "$rc"
fi
echo "== fuzz smoke run passed"
