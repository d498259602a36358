#!/usr/bin/env bash
# Set up and run the paper's Case 1 swarm with its dashboard (http://127.0.0.1:8000).
# Extra arguments go to `phalanx up`, e.g. scripts/quickstart.sh --duration 60
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# --rate auto: a short lockstep probe of the swarm decides: 0.15 of the lockstep tick rate this machine
# sustains today (realtime keeps its deadlines up to ~0.3 of it; 2x headroom)
exec .venv/bin/phalanx up paper-case1 --mode realtime --rate auto "$@"
