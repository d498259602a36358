"""Faults as an experiment: a process killed mid-run under --on-failure restart rejoins and the run
completes; POST /api/faults kills with an expiry (restarted by itself) from the dashboard; the
--json records every fault; bad fault requests are one-line 4xx."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from procs import free_port, wait_for

pytestmark = [pytest.mark.processes, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
TOKEN = "fault-test-token"
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT), PHALANX_TOKEN=TOKEN)


class Up:
    def __init__(self, tmp: Path, *args: str):
        self.json = tmp / "up.json"
        self.err_path = tmp / "up.err"
        self.err = open(self.err_path, "w")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "phalanx",
                "up",
                "paper-case1",
                *args,
                "--json",
                str(self.json),
                "--run",
                f"flt{os.getpid()}{int(time.monotonic() * 1000) % 100000}",
            ],
            stdout=subprocess.PIPE,
            stderr=self.err,
            text=True,
            env=ENV,
            cwd=ROOT,
        )

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def pid_of(self, name: str) -> int:
        def find():
            m = re.search(rf"^\s+{name}\s+pid (\d+)", self.stderr(), re.M)
            return int(m.group(1)) if m else None

        return wait_for(find, 240, f"{name}'s pid in up's output")

    def tick(self) -> int:
        """The newest tick of up's progress line (printed every 2 s when not on a terminal)."""
        ticks = re.findall(r"\] tick (\d+)/", self.stderr())
        return int(ticks[-1]) if ticks else -1

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def completed(rc: int, res: dict, err: str) -> None:
    """The run completed: exit 0, or, in realtime on a machine too slow for its rate that day, exit 3
    with the overrun flagged in the --json (its numbers are then no valid realtime run; what these
    tests check, the fault and the rejoin, is not about keeping the rate: a slow day made 25 Hz miss
    6-11 % of the ticks)."""
    flagged = res.get("realtime") is not None and res["realtime"]["overrun"] and res["realtime"]["invalid"]
    assert rc == 0 or (rc == 3 and flagged), err[-3000:]
    assert res["run"]["exit_code"] == rc


@pytest.mark.timeout(500)
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_killed_agent_is_restarted_and_the_run_completes(tmp_path, mode):
    extra = [
        "--mode",
        mode,
        "--duration",
        "6" if mode == "lockstep" else "12",
        "--no-dashboard",
        "--on-failure",
        "restart",
    ]
    if mode == "realtime":
        extra += ["--rate", "25"]
    up = Up(tmp_path, *extra)
    try:
        pid = up.pid_of("agent 3")
        # mid-run: a fifth of the way through, by up's own progress line (ticks, not seconds)
        total = 6000 if mode == "lockstep" else 300
        wait_for(lambda: up.tick() > total // 5, 300, "the run to reach a fifth of its ticks")
        assert up.proc.poll() is None, up.stderr()[-2000:]
        os.kill(pid, signal.SIGKILL)
        rc = up.proc.wait(400)
    finally:
        up.close()
    err = up.stderr()
    res = json.loads(up.json.read_text())
    completed(rc, res, err)
    died = [f for f in res["faults"] if f["op"] == "died" and f["target"] == "agent/3"]
    assert died and died[0]["state"] == "restarted" and "exit code -9" in died[0]["detail"], res["faults"]
    # agent 3 rejoined: its telemetry goes on past the fault, to the end of the run
    seen = [t for t, v in zip(res["times"], res["tracking_error"]["3"], strict=True) if v and v[0] is not None]
    assert seen and seen[-1] >= res["times"][-1] - 0.5, (seen[-1:], res["times"][-1])
    assert seen[-1] > died[0]["t"] + 0.5


@pytest.mark.timeout(500)
def test_faults_from_the_dashboard_kill_with_expiry_and_bad_requests(tmp_path):
    port = free_port()
    up = Up(tmp_path, "--mode", "realtime", "--rate", "25", "--duration", "25", "--port", str(port))
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        c = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10)

        def running():
            try:
                st = c.get("/api/state").json()
            except httpx.HTTPError:
                return None
            return st if st.get("t") is not None and st["t"] > 1.0 else None

        wait_for(running, 300, "the realtime run to start")
        # bad requests: one line each, nothing applied
        for body, code, words in [
            ({"op": "kill", "target": "agent/9"}, 422, "no process 'agent/9' in this run"),
            ({"op": "explode", "target": "agent/3"}, 422, "op"),
            ({"op": "resume", "target": "agent/3", "duration_s": 2}, 422, "duration_s: only for kill and pause"),
            ({"op": "kill", "target": "agent/3", "duration_s": -1}, 422, "duration_s"),
        ]:
            r = c.post("/api/faults", json=body, headers=auth)
            assert r.status_code == code and words in r.json()["detail"] and "\n" not in r.json()["detail"], (
                body,
                r.text,
            )
        assert c.post("/api/faults", json={"op": "kill", "target": "agent/3"}).status_code == 401
        assert c.get("/api/faults").json()["data"]["faults"] == []
        r = c.post("/api/faults", json={"op": "kill", "target": "agent/3", "duration_s": 2.0}, headers=auth)
        assert r.status_code == 201, r.text
        ident = r.json()["data"]["id"]

        def expired():
            fs = c.get("/api/faults").json()["data"]["faults"]
            return fs if any(f["id"] == ident and f["state"] == "expired" for f in fs) else None

        faults = wait_for(expired, 60, "the kill to expire (agent 3 restarted)")
        applied = next(f for f in faults if f["id"] == ident and f["state"] == "applied")
        back = next(f for f in faults if f["id"] == ident and f["state"] == "expired")
        assert back["t"] - applied["t"] >= 2.0 - 0.2, (applied, back)

        def agent3_back():
            st = c.get("/api/health").json()
            return st["processes"].get("agent/3")

        wait_for(agent3_back, 60, "agent 3 alive again")
        rc = up.proc.wait(400)
    finally:
        up.close()
    res = json.loads(up.json.read_text())
    completed(rc, res, up.stderr())
    assert [(f["op"], f["state"]) for f in res["faults"] if f["target"] == "agent/3"] == [
        ("kill", "applied"),
        ("kill", "expired"),
    ]


def test_every_child_killed_with_an_expiry_is_not_the_end_of_the_run():
    """schemathesis against a live swarm killed every process with duration_s 5: the supervisor
    took "all children down" for the run's end and stopped the swarm before the restarts."""
    from phalanx.cli.faults import Faults
    from phalanx.core.wire import FaultCommand

    class Child:
        def __init__(self, key):
            self.key, self.name, self.rc = key, key, None
            self.proc = self

        def send_signal(self, sig):
            self.rc = -sig

        def poll(self):
            return self.rc

    kids = [Child("agent/1"), Child("netem/0")]
    faults = Faults(kids, policy="stop", start=lambda c: None, publish=lambda b: None, now_s=lambda: 0.0)
    assert faults.command(FaultCommand(op="kill", target="agent/1", duration_s=60)).ok
    assert faults.command(FaultCommand(op="kill", target="netem/0")).ok
    assert faults.poll() is None
    assert faults.down("agent/1") and faults.coming_back("agent/1")  # down, but due back
    assert faults.down("netem/0") and not faults.coming_back("netem/0")  # down for good
