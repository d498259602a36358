#!/usr/bin/env bash
# Create .venv with Phalanx installed (editable). Usage: scripts/setup.sh [--dev]
# Needs only Python 3.11+ and PyPI; safe to run again (it reuses the venv).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${PHALANX_VENV:-.venv}"
PY="${PYTHON:-python3}"
"$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Phalanx needs Python 3.11 or newer")'
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
if [ "${1:-}" = "--dev" ]; then
    "$VENV/bin/python" -m pip install -q -e '.[dev]'
else
    "$VENV/bin/python" -m pip install -q -e .
fi
echo "Phalanx installed in $VENV ($("$VENV/bin/phalanx" --help >/dev/null && echo ok))"
