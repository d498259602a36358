"""Write tests/data/reference-<commit>.json.gz: what the built-in methods computed before they became components.

Run once with the code of the commit the values are taken from (b6bfdc5), e.g. from a clean clone:
``python tools/make_reference.py OUT.json[.gz]``. tests/test_components.py compares today's code with it
(E(t), the estimator error and the attack estimates of every preset and method, and the design
certificate), to 1e-9 relative.
"""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path

from phalanx.core.design import design
from phalanx.core.scenario import load_scenario
from phalanx.core.simulate import simulate
from phalanx.core.wire import jsonable

PRESETS = ("paper-case1", "paper-case2", "stable-agents")
METHODS = ("resilient", "paper", "no-compensation", "standard")
DURATION_S = 10.0


def main() -> int:
    out = Path(sys.argv[1])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    ref: dict = {"commit": commit, "duration_s": DURATION_S, "presets": {}}
    for name in PRESETS:
        d = design(load_scenario(name))
        row: dict = {"certificate": d.to_json()["certificate"], "methods": {}}
        for m in METHODS:
            r = simulate(d, m, duration_s=DURATION_S).to_json()
            every = slice(None, None, 25)  # the attack estimates every 0.25 s (the file stays small)
            row["methods"][m] = {
                "E": r["E"],
                "estimator_error": r["estimator_error"],
                "attack_estimated": {i: v["estimated"][every] for i, v in r["attack"].items()},
                "diverged_at": r["diverged_at"],
            }
        row["times"] = r["times"]
        ref["presets"][name] = row
    text = json.dumps(jsonable(ref))
    out.write_bytes(gzip.compress(text.encode(), mtime=0) if out.suffix == ".gz" else text.encode())
    print(f"wrote {out} from {commit}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
