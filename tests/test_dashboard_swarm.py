"""The dashboard against a real swarm started by ``phalanx up`` (agents, leader, netem, adversary).

Realtime at 100 Hz (dt = 0.01 s) so a few seconds of run time take a few seconds; the scenario's
own attacks are cleared first, then a ramp is started on agent 2 over REST and followed in
``/api/state``: the adversary injects it (the true y^a of agent 2 in telemetry), agent 2's
ŷ^a tracks it, E stays bounded and comes back down under the resilient method and grows under the
standard one; the attack ends by itself after duration_s. Forcing a topology shows in netem's
published topology and counters; resume restores the schedule.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid

import httpx
import numpy as np
import pytest

from phalanx.shell.ports import free_port as _free_port

pytestmark = [pytest.mark.processes, pytest.mark.slow, pytest.mark.timeout(600)]

TOKEN = "swarm-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SLOPE = [0.5, 1.0]


class Swarm:
    def __init__(self, method: str):
        self.port = _free_port()
        self.run = f"dash-{method}-{uuid.uuid4().hex[:6]}"
        env = {**os.environ, "PHALANX_TOKEN": TOKEN}
        env.pop("PHALANX_ZENOH_CONNECT", None)
        env.pop("PHALANX_ZENOH_LISTEN", None)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "phalanx",
                "up",
                "paper-case1",
                "--mode",
                "realtime",
                "--rate",
                "auto",
                "--method",
                method,
                "--run",
                self.run,
                "--port",
                str(self.port),
                "--quiet",
                "--start-timeout",
                "240",
            ],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=10)

    def wait_running(self, t_min: float, timeout_s: float = 300) -> dict:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"phalanx up exited with {self.proc.returncode}:\n{self.proc.stdout.read()}")
            try:
                st = self.http.get("/api/state").json()
                if st["t"] is not None and st["t"] >= t_min and st["E"] is not None:
                    return st
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        raise AssertionError(f"the swarm did not reach t = {t_min} s within {timeout_s} s")

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def wait_until_t(self, t: float, timeout_s: float = 300) -> dict:
        """Until the run's own time reaches t (the wall clock only bounds the wait)."""
        return self.wait_running(t, timeout_s)

    def close(self) -> int:
        self.http.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()
        return self.proc.returncode


def _agent(st: dict, i: int) -> dict:
    return next(a for a in st["agents"] if a["id"] == i)


def _ramp_episode(sw: Swarm, duration_s: float = 4.0) -> dict:
    """Clear the scenario's attacks, let E settle, ramp agent 2 for duration_s, watch.

    Every wait is in the run's own time (``t`` of /api/state), so a slow machine (a lower --rate
    auto, late ticks) sees the same episode; the wall clock only bounds how long a test may wait."""
    sw.wait_running(0.5)
    assert sw.http.delete("/api/attacks", headers=AUTH).status_code == 200
    t_clear = sw.state()["t"]
    # let E settle without attacks (slowly under the standard method): at least 2 s and at most 20 s
    # of run time
    sw.wait_until_t(t_clear + 2.0)
    deadline = time.monotonic() + 300
    while (st := sw.state())["t"] < t_clear + 20.0 and (st["E"] or 0.0) > 0.3 and time.monotonic() < deadline:
        time.sleep(0.5)
    before = sw.state()
    r = sw.http.post(
        "/api/attacks",
        headers=AUTH,
        json={"agents": [2], "signal": {"kind": "ramp", "slope": SLOPE}, "start_s": None, "duration_s": duration_s},
    )
    assert r.status_code == 201, r.text
    ident = r.json()["id"]
    listed = sw.http.get("/api/attacks").json()
    assert any(a["id"] == ident for a in listed["attacks"]), listed
    samples = []
    t_end = before["t"] + duration_s + 3.0
    deadline = time.monotonic() + 300
    while True:
        st = sw.state()
        a2 = _agent(st, 2)
        samples.append((st["t"], st["E"], a2["ya"], a2["ya_hat"], a2["attacked"]))
        if st["t"] >= t_end:
            break
        assert time.monotonic() < deadline, f"the run did not reach t = {t_end:g} s in 300 s (at {st['t']})"
        time.sleep(0.2)
    after = sw.http.get("/api/attacks").json()
    series = sw.http.get(
        "/api/series", params={"since": before["t"], "agents": "2", "attack": True, "max_points": 5000}
    ).json()
    return {
        "before": before,
        "id": ident,
        "samples": samples,
        "after": after,
        "series": series,
        "duration_s": duration_s,
    }


@pytest.fixture(scope="module")
def resilient():
    sw = Swarm("resilient")
    try:
        yield sw
    finally:
        sw.close()


def test_ramp_by_rest_is_injected_tracked_and_expires_resilient(resilient):
    ep = _ramp_episode(resilient)
    s = ep["series"]
    t = np.array([v if v is not None else np.nan for v in s["t"]])
    ya = np.array([v if v is not None else [np.nan, np.nan] for v in s["attack"]["2"]["true"]], dtype=float)
    yah = np.array([v if v is not None else [np.nan, np.nan] for v in s["attack"]["2"]["estimated"]], dtype=float)
    E = np.array([v if v is not None else np.nan for v in s["E"]], dtype=float)
    on = np.linalg.norm(ya, axis=1) > 1e-9
    assert on.any(), "the adversary's true injection never appeared in telemetry"
    t_on = t[on]
    start, stop = t_on[0], t_on[-1]
    # the true injection is the ramp slope · (t − start) while in force: it rises steadily in
    # the direction of the slope to slope · duration_s (checked without pairing each sample's
    # time with its y^a, which under a loaded realtime run can be a tick or two apart)
    k = np.flatnonzero(on)
    assert np.median(ya[k, 1] / ya[k, 0]) == pytest.approx(SLOPE[1] / SLOPE[0], rel=0.05)
    assert ya[k].max(axis=0) == pytest.approx(np.array(SLOPE) * ep["duration_s"], rel=0.15)
    assert np.mean(np.diff(ya[k, 0]) < -1e-9) < 0.1
    assert stop - start == pytest.approx(ep["duration_s"], abs=0.3)
    # ŷ^a of agent 2 tracks it: in the last second of the attack the estimate is within 20 %
    late = k[t[k] > stop - 1.0]
    err = np.linalg.norm(ya[late] - yah[late], axis=1) / np.linalg.norm(ya[late], axis=1)
    assert np.median(err) < 0.2, f"ŷ^a does not track y^a: relative error {np.median(err):.2f}"
    # E stays bounded and comes back down (resilient): the end is below the peak
    during = E[(t >= start) & (t <= stop + 2.0)]
    assert np.nanmax(during) < 5.0
    assert np.nanmean(E[t > stop + 1.0]) < 0.7 * np.nanmax(during)
    # the attack expired by itself: no true injection after stop, and not in force any more
    assert not on[t > stop + 0.3].any()
    assert not any(a["id"] == ep["id"] and a.get("active", True) for a in ep["after"]["attacks"])
    assert not ep["samples"][-1][4], "agent 2 still reported as attacked"


def test_forced_topology_loss_and_resume(resilient):
    """Counters are judged by what netem itself reports (its slots, its counters), never by how many
    slots a second of wall clock holds: every wait is for a condition, with a deadline a machine
    several times slower than this one meets."""
    sw = resilient
    sw.wait_running(0.5)

    def net() -> dict:
        return sw.http.get("/api/network").json()

    def topo() -> dict:
        return net()["topology"]

    def wait_for(what: str, cond, timeout_s: float = 60.0) -> dict:
        end = time.monotonic() + timeout_s
        while True:
            tp = topo()
            if cond(tp):
                return tp
            assert time.monotonic() < end, f"timed out ({timeout_s:g} s) waiting for {what}: {tp}"
            time.sleep(0.2)

    assert sw.http.post("/api/network", json={"topology": "G2"}, headers=AUTH).status_code == 200
    tp1 = wait_for("netem to publish G2 forced", lambda tp: tp["name"] == "G2" and tp["mode"] == "forced")
    n2 = net()
    assert n2["netem"] is not None and n2["netem"]["forced"] == "G2"
    assert sorted((int(e[0]), int(e[1])) for e in tp1["edges"]) == [(0, 1), (1, 2)]
    # netem's per-edge counters: G2's links deliver, G1-only links deliver nothing while forced
    tp2 = wait_for(
        "50 more deliveries on 0->1 under G2", lambda tp: tp["delivered"]["0->1"] >= tp1["delivered"]["0->1"] + 50
    )
    assert tp2["mode"] == "forced" and tp2["tick"] > tp1["tick"]
    assert tp2["delivered"]["1->3"] == tp1["delivered"]["1->3"]
    # loss on every link: the active links' drop counters grow, their deliveries stop
    assert sw.http.post("/api/network", json={"loss": {"edges": "all", "p": 1.0}}, headers=AUTH).status_code == 200
    tp3 = wait_for("netem to publish p = 1 loss", lambda tp: tp["loss"] and min(tp["loss"].values()) == 1.0)
    tp4 = wait_for(
        "50 more drops on 0->1 under p = 1",
        lambda tp: tp["dropped"].get("0->1", 0) >= tp3["dropped"].get("0->1", 0) + 50,
    )
    assert tp4["delivered"]["0->1"] == tp3["delivered"]["0->1"]
    assert sw.http.post("/api/network", json={"heal": True}, headers=AUTH).status_code == 200
    # resume: the schedule (G1 most of the time) again, and G1-only links deliver again
    assert sw.http.post("/api/network", json={"schedule": "resume"}, headers=AUTH).status_code == 200
    tp5 = wait_for(
        "the schedule to deliver 1->3 again",
        lambda tp: tp["mode"] == "schedule" and tp["delivered"]["1->3"] >= tp2["delivered"]["1->3"] + 20,
    )
    # what /api/state shows is what netem published
    st = sw.state()["topology"]
    assert st["mode"] == "schedule" and st["delivered"]["1->3"] >= tp5["delivered"]["1->3"]


def test_health_sees_every_process_and_the_mode(resilient):
    resilient.wait_running(0.5)  # (alone, it runs first: wait for the swarm as the others do)
    h = resilient.http.get("/api/health").json()
    assert h["status"] == "ok" and h["mode"] == "realtime"
    for p in ["agent/1", "agent/6", "leader/0", "netem/0", "adversary/0"]:
        assert h["processes"][p] is True, p


def test_refused_requests_change_nothing_in_the_swarm(resilient):
    sw = resilient
    sw.wait_running(0.5)
    before = sw.http.get("/api/attacks").json()["attacks"]
    body = {"agents": [2], "signal": {"kind": "ramp", "slope": [1.0, 1.0]}, "duration_s": 5}
    assert sw.http.post("/api/attacks", json=body).status_code == 401
    assert sw.http.post("/api/attacks", json=body, headers={"Authorization": "Bearer nope"}).status_code == 403
    assert sw.http.post("/api/attacks", json={**body, "agents": [42]}, headers=AUTH).status_code == 422
    assert sw.http.post("/api/network", json={"topology": "G7"}, headers=AUTH).status_code == 422
    after = sw.http.get("/api/attacks").json()["attacks"]
    assert [a["id"] for a in after] == [a["id"] for a in before]


@pytest.mark.timeout(600)
def test_ramp_makes_E_grow_under_standard():
    sw = Swarm("standard")
    try:
        ep = _ramp_episode(sw)
    finally:
        rc = sw.close()
    s = ep["series"]
    t = np.array(s["t"], dtype=float)
    E = np.array([v if v is not None else np.nan for v in s["E"]], dtype=float)
    ya = np.array([v if v is not None else [np.nan, np.nan] for v in s["attack"]["2"]["true"]], dtype=float)
    on = np.linalg.norm(ya, axis=1) > 1e-9
    assert on.any(), "the adversary's true injection never appeared in telemetry"
    start, stop = t[on][0], t[on][-1]
    E_start = np.nanmean(E[(t >= start) & (t < start + 0.3)])
    E_end = np.nanmean(E[(t > stop - 0.5) & (t <= stop)])
    assert E_end > 2 * E_start and E_end > 0.1, (
        f"E did not grow under the standard method: {E_start:.3g} -> {E_end:.3g}"
    )
    assert rc in (0, 130, -2), rc
