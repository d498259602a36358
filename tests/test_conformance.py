"""`phalanx conformance agent/ID -- CMD`: the reference agent conforms to the reference to round-off,
a deliberately wrong one (one gain's sign flipped) is named at the first tick it diverges, and a
realtime smoke reports its deadlines and latencies."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import orjson
import pytest

from phalanx.core.design import design
from phalanx.core.handoff import design_payload
from phalanx.core.scenario import load_scenario

pytestmark = [pytest.mark.processes, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
AGENT = [sys.executable, "-m", "agents", "paper-case1", "--id", "3"]


def _conformance(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phalanx", "conformance", *args],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=ROOT,
        timeout=timeout,
    )


@pytest.mark.timeout(700)
def test_the_reference_agent_conforms_and_the_smoke_reports(tmp_path):
    out = tmp_path / "v.json"
    r = _conformance("agent/3", "--realtime", "3", "--json", str(out), "--", *AGENT)
    assert r.returncode == 0, r.stderr[-3000:]
    m = re.search(r"conforms: max deviation (\S+) over (\d+) ticks", r.stderr)
    assert m and float(m.group(1)) < 1e-9 and int(m.group(2)) == 1001, r.stderr
    v = json.loads(out.read_text())
    assert v["conforms"] and v["realtime"]["ran"] and v["realtime"]["process"]["ticks"] > 0
    assert re.search(r"realtime smoke at \S+ Hz for 3 s: agent/3 \d+ of \d+ deadlines missed", r.stderr), r.stderr


@pytest.mark.timeout(400)
def test_a_wrong_agent_is_named_at_its_first_divergent_tick(tmp_path):
    """The reference agent handed a design with one sign flipped (agent 3's observer gain L_im[0][0])."""
    d = design(load_scenario("paper-case1"))
    obj = orjson.loads(design_payload(d))
    a3 = next(a for a in obj["agents"] if a["id"] == 3)
    a3["L_im"]["data"][0][0] *= -1.0
    wrong = tmp_path / "wrong.json"
    wrong.write_bytes(orjson.dumps(obj))
    r = _conformance("agent/3", "--realtime", "0", "--duration", "0.2", "--", *AGENT, "--design", str(wrong))
    assert r.returncode == 1, r.stderr[-3000:]
    line = next(ln for ln in r.stderr.splitlines() if "diverges" in ln)
    assert re.search(r"diverges at tick 1: telemetry\.\w+\[\d\] expected \S+, got \S+ \(deviation", line), line


def test_bad_usage_is_one_line_exit_2():
    for args, words in [
        (["agent/3"], "give the program to check after --"),
        (["leader/0", "--", "true"], "leader/0: conformance compares an agent: give agent/ID"),
        (["agent/9", "--", "true"], "agent/9: no agent 9 in scenario 'paper-case1'"),
    ]:
        r = _conformance(*args, timeout=120)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and words in r.stderr, (args, r.stderr)
