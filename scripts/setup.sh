#!/usr/bin/env bash
# Create .venv with Phalanx installed (editable). Usage: scripts/setup.sh [--dev] [--native]
# Needs only Python 3.11+ and PyPI; safe to run again (it reuses the venv).
# --native also builds the Rust workspace native/ in release (needs cargo): the Rust raw chain
# (bench/). Its target dir is $PHALANX_CARGO_TARGET_DIR, else $CARGO_TARGET_DIR, else native/target.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${PHALANX_VENV:-.venv}"
PY="${PYTHON:-python3}"
kind=plain
native=0
for arg in "$@"; do
    case "$arg" in
        --dev) kind=dev ;;
        --native) native=1 ;;
        *) echo "setup.sh: unknown option '$arg' (usage: scripts/setup.sh [--dev] [--native])" >&2; exit 2 ;;
    esac
done
# Asked for the native build and no toolchain: say so before spending minutes on pip.
if [ "$native" = 1 ] && ! command -v cargo >/dev/null 2>&1; then
    echo "setup.sh: --native needs cargo (the Rust toolchain, e.g. from rustup); not found on PATH" >&2
    exit 1
fi
"$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Phalanx needs Python 3.11 or newer")'
# A stamp of what was installed from which pyproject.toml: a second run (every quickstart) skips
# pip when nothing changed and the installed phalanx still starts (a dev install serves a plain one).
# (a dev install also installs the example packages under examples/: the tests run them as a user would)
hash=$(cat pyproject.toml examples/*/pyproject.toml 2>/dev/null | sha256sum | cut -d' ' -f1)
stamp="$VENV/.phalanx-setup"
if [ -f "$stamp" ] && { [ "$(cat "$stamp")" = "$hash $kind" ] || [ "$(cat "$stamp")" = "$hash dev" ]; } \
    && "$VENV/bin/phalanx" --help >/dev/null 2>&1; then
    echo "Phalanx already installed in $VENV (pyproject.toml files unchanged; ok)"
else
    if [ ! -x "$VENV/bin/python" ]; then
        "$PY" -m venv "$VENV"
    fi
    rm -f "$stamp"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    if [ "$kind" = dev ]; then
        "$VENV/bin/python" -m pip install -q -e '.[dev]'
        for ex in examples/*/; do  # packages that extend Phalanx from outside, installed as a user would
            [ -f "$ex/pyproject.toml" ] && "$VENV/bin/python" -m pip install -q --no-deps -e "$ex"
        done
    else
        "$VENV/bin/python" -m pip install -q -e .
    fi
    "$VENV/bin/phalanx" --help >/dev/null
    echo "$hash $kind" > "$stamp"
    echo "Phalanx installed in $VENV (ok)"
fi
# The Rust workspace: cargo's own incremental build is the stamp (a no-op build takes ~1 s).
# --locked: build exactly Cargo.lock's versions (zenoh must stay on the Python side's 1.x line).
if [ "$native" = 1 ]; then
    if [ -n "${PHALANX_CARGO_TARGET_DIR:-}" ]; then
        export CARGO_TARGET_DIR="$PHALANX_CARGO_TARGET_DIR"
    fi
    target="${CARGO_TARGET_DIR:-native/target}"
    echo "Building native/ (Rust, release) into $target; the first build takes ~6 min on 2 cores"
    cargo build --release --locked --manifest-path native/Cargo.toml
    echo "Native programs built in $target/release (ok)"
fi
