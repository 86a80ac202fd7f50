#!/usr/bin/env bash
# Runs fuzz targets one after another for SECONDS each (default 600), from their seeds.
# Usage: fuzz/run.sh [SECONDS] [TARGET...]   (default: all five)
# Build first: cargo +nightly fuzz build -s none -a [--features twin]
# (the scenario and mesh targets need --features twin; see README.md, Development).
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(hyperion dynamixel mjpeg scenario mesh)
bin_dir=${FUZZ_TARGET_DIR:-target}/x86_64-unknown-linux-gnu/release
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t" "artifacts/$t"
    cp -n seeds/"$t"/* "corpus/$t/" 2>/dev/null || true
    echo "== $t: ${secs} s"
    "$bin_dir/$t" "corpus/$t" -max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 -max_len=65536 \
        -print_final_stats=1 -artifact_prefix="artifacts/$t/" 2>&1 | grep -v "^#[0-9].*\(NEW\|REDUCE\|pulse\)" || true
    echo "== $t: exit ${PIPESTATUS[0]}"
done
