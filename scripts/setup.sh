#!/usr/bin/env bash
# Create .venv with Phalanx installed (editable). Usage: scripts/setup.sh [--dev]
# Needs only Python 3.11+ and PyPI; safe to run again (it reuses the venv).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${PHALANX_VENV:-.venv}"
PY="${PYTHON:-python3}"
"$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Phalanx needs Python 3.11 or newer")'
# A stamp of what was installed from which pyproject.toml: a second run (every quickstart) skips
# pip when nothing changed and the installed phalanx still starts (a dev install serves a plain one).
hash=$(sha256sum pyproject.toml | cut -d' ' -f1)
kind=$([ "${1:-}" = "--dev" ] && echo dev || echo plain)
stamp="$VENV/.phalanx-setup"
if [ -f "$stamp" ] && { [ "$(cat "$stamp")" = "$hash $kind" ] || [ "$(cat "$stamp")" = "$hash dev" ]; } \
    && "$VENV/bin/phalanx" --help >/dev/null 2>&1; then
    echo "Phalanx already installed in $VENV (pyproject.toml unchanged; ok)"
    exit 0
fi
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
rm -f "$stamp"
"$VENV/bin/python" -m pip install -q --upgrade pip
if [ "$kind" = dev ]; then
    "$VENV/bin/python" -m pip install -q -e '.[dev]'
else
    "$VENV/bin/python" -m pip install -q -e .
fi
"$VENV/bin/phalanx" --help >/dev/null
echo "$hash $kind" > "$stamp"
echo "Phalanx installed in $VENV (ok)"
