#!/usr/bin/env bash
# CI of the Rust workspace: format, lints, unit tests, the release build (which the Python tests
# and the bench then run). Each step names itself when it fails; every step runs, and the script
# fails at the end if any did. Without cargo it skips with one line and exits 0 (the Python side
# needs no Rust).
#
# CARGO_TARGET_DIR defaults to ~/.cache/phalanx-cargo-target: outside the clone, so a fresh CI
# clone reuses the previous run's build (zenoh's first build is ~6 min on 2 cores).
set -uo pipefail
cd "$(dirname "$0")"
if ! command -v cargo >/dev/null 2>&1; then
    echo "native ci: cargo not found; Rust checks skipped"
    exit 0
fi
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/phalanx-cargo-target}"
echo "native ci: CARGO_TARGET_DIR=$CARGO_TARGET_DIR"
failed=0
step() {
    local name=$1; shift
    local t0=$SECONDS
    if "$@"; then
        echo "native ci: $name passed ($(( SECONDS - t0 )) s)"
    else
        echo "native ci: $name failed"
        failed=1
    fi
}
step "cargo fmt" cargo fmt --all --check
step "cargo clippy" cargo clippy --locked --all-targets -- -D warnings
step "cargo test" cargo test --locked
step "cargo build --release" cargo build --locked --release
if [ "$failed" -ne 0 ]; then
    echo "native ci: a step failed (see 'native ci: ... failed' above)"
    exit 1
fi
