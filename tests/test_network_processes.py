"""The network defined once, as real processes: a lockstep swarm (``phalanx up --mode lockstep``)
with the scenario's impairments — loss, delay with jitter, a partition, a Gilbert–Elliott link —
equals ``phalanx simulate`` of the same scenario and seed to 1e-9 (issue 20, item 4)."""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest
import yaml
from procs import ROOT

pytestmark = [pytest.mark.processes]

ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
NETWORK = {
    "loss": {"model": "bernoulli", "p": 0.3},
    "delay": {"ticks": 2, "jitter_ticks": 1},
    "partitions": [{"groups": [[0, 1, 2, 3], [4, 5, 6]], "start_s": 0.6, "stop_s": 0.9}],
    "impairments": [{"model": "gilbert-elliott", "edges": [[1, 3]], "p_good_bad": 0.05, "p_bad_good": 0.2}],
}


def _arr(v):
    return np.array([[math.nan if x is None else x for x in (r if isinstance(r, list) else [r])] for r in v], float)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_lockstep_with_impairments_equals_simulate(tmp_path):
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario
    from phalanx.core.simulate import simulate

    data = yaml.safe_load(resources.files("phalanx.core.presets").joinpath("paper-case1.yaml").read_text())
    data = copy.deepcopy(data)
    data["network"] = NETWORK
    data["seed"] = 2027
    scen = tmp_path / "impaired.json"
    scen.write_text(json.dumps(data))
    out = tmp_path / "a.json"
    argv = ["up", str(scen), "--mode", "lockstep", "--duration", "1.5", "--json", str(out)]
    argv += ["--no-dashboard", "--quiet", "--run", f"net{os.getpid()}"]
    r = subprocess.run(
        [sys.executable, "-m", "phalanx", *argv], capture_output=True, text=True, timeout=380, env=ENV, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr[-3000:]
    a = json.loads(out.read_text())
    assert a["run"]["exact"], a["run"]["missed_inputs"]  # every input of every tick (else a load problem)
    sim = simulate(design(load_scenario(str(scen))), duration_s=1.5, sample_s=0.01)
    assert sim.extra["stepper"] == "ticks"
    b = sim.to_json()
    assert a["times"] == b["times"] and a["topology"] == b["topology"]
    diffs = {k: float(np.max(np.abs(_arr(a[k]) - _arr(b[k])))) for k in ("E", "estimator_error")}
    for i in b["tracking_error"]:
        diffs[f"e{i}"] = float(np.max(np.abs(_arr(a["tracking_error"][i]) - _arr(b["tracking_error"][i]))))
    assert all(np.isfinite(v) for v in diffs.values()), "a sample is missing"
    assert max(diffs.values()) < 1e-9, diffs
    # the impairments acted: without them the same swarm estimates the leader differently
    clean = simulate(design(load_scenario("paper-case1")), duration_s=1.5, sample_s=0.01)
    assert float(np.max(np.abs(clean.estimator_error - sim.estimator_error))) > 1e-3
