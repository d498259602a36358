"""`phalanx up --external ROLE/ID`: the swarm runs with a process the user starts by hand (a device,
a program in another language) in that role's place; here the reference agent itself, started
late from the command line up prints, and the run is still phalanx simulate's."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from phalanx.core.design import design
from phalanx.core.scenario import load_scenario
from phalanx.core.simulate import simulate

pytestmark = [pytest.mark.processes, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))


@pytest.mark.timeout(400)
def test_an_external_agent_started_late_by_hand_joins_a_lockstep_run(tmp_path):
    out = tmp_path / "ext.json"
    err = open(tmp_path / "up.err", "w+")
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            "paper-case1",
            "--mode",
            "lockstep",
            "--duration",
            "1",
            "--external",
            "agent/3",
            "--design-file",
            str(tmp_path / "design.json"),
            "--no-dashboard",
            "--quiet",
            "--json",
            str(out),
            "--run",
            f"ext{os.getpid()}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=err,
        text=True,
        env=ENV,
        cwd=tmp_path,
    )
    agent = None
    try:
        deadline = time.monotonic() + 240
        cmd = None
        while cmd is None and time.monotonic() < deadline and up.poll() is None:
            err.seek(0)
            for line in err.read().splitlines():
                if "the reference it replaces: " in line:
                    cmd = line.split("the reference it replaces: ", 1)[1]
            time.sleep(0.2)
        assert cmd is not None, open(tmp_path / "up.err").read()[-3000:]
        err.seek(0)
        text = err.read()
        assert "external agent/3: start it now" in text and "design (per-tick law under tick_maps" in text
        assert "reads measured/3, net/3" in text and "writes estimate/3" in text
        time.sleep(3.0)  # started late on purpose: the swarm waits for it
        agent = subprocess.run(shlex.split(cmd), capture_output=True, text=True, env=ENV, timeout=300)
        assert agent.returncode == 0, agent.stderr[-2000:]
        assert up.wait(120) == 0, open(tmp_path / "up.err").read()[-3000:]
    finally:
        for p in (up,):
            if p.poll() is None:
                p.kill()
    a = json.loads(out.read_text())
    b = simulate(design(load_scenario("paper-case1")), duration_s=1.0, sample_s=0.01).to_json()
    E, ref = np.array(a["E"], float), np.array(b["E"], float)
    assert np.all(np.isfinite(E)) and np.max(np.abs(E - ref)) < 1e-9, np.max(np.abs(E - ref))
    tm = json.loads((tmp_path / "design.json").read_text())["tick_maps"]
    assert list(tm) == ["0.001"] and set(tm["0.001"]["agents"]) == {str(i) for i in range(1, 7)}


def test_an_unknown_external_is_one_line_exit_2():
    r = subprocess.run(
        [sys.executable, "-m", "phalanx", "up", "paper-case1", "--external", "agent/9", "--no-dashboard"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=120,
    )
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "phalanx: error: --external agent/9: no agent 9 in scenario 'paper-case1' (agents: 1, 2, 3, 4, 5, 6)"
    ], r.stderr
