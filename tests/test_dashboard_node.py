"""The dashboard process over Zenoh, against the stand-in swarm of :mod:`dashboard.fake`.

Starts ``python -m dashboard`` as a real process on explicit loopback endpoints (multicast off),
checks what it heard (state, liveliness, the SSE stream), that commands reach the queryables,
the printed address and token, the heartbeat file, and a clean exit on SIGTERM and SIGINT with a
stream client still connected.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import httpx
import pytest
import zenoh

from dashboard.fake import FakeSwarm
from phalanx.core.scenario import load_scenario
from phalanx.shell.ports import free_port as _free_port

pytestmark = [pytest.mark.processes, pytest.mark.timeout(180)]


@pytest.fixture()
def fake():
    port = _free_port()
    cfg = zenoh.Config()
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("open/return_conditions/declares", "false")
    zenoh.init_log_from_env_or("error")
    with zenoh.open(cfg) as s:
        f = FakeSwarm(load_scenario("paper-case1"), s, run="nodetest", dt=0.01, rate_hz=50).start()
        f.endpoint = f"tcp/127.0.0.1:{port}"
        try:
            yield f
        finally:
            f.close()


def _start(fake, tmp_path, *, token: str | None):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHALANX_")}
    if token:
        env["PHALANX_TOKEN"] = token
    hb = tmp_path / "hb"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dashboard",
            "paper-case1",
            "--run",
            "nodetest",
            "--port",
            "0",
            "--connect",
            fake.endpoint,
            "--heartbeat",
            str(hb),
            "--mode",
            "lockstep",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline().strip()
    assert line.startswith("dashboard: http://127.0.0.1:"), (
        line,
        proc.stderr.read() if proc.poll() is not None else "",
    )
    return proc, line, hb


def _wait(pred, timeout_s=60.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            v = pred()
            if v:
                return v
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError("timed out")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_dashboard_process_follows_the_run_and_stops_cleanly(fake, tmp_path, sig):
    proc, line, hb = _start(fake, tmp_path, token=None)
    try:
        url, _, token = line.split(" ", 1)[1].partition("#token=")
        assert len(token) >= 16, "a generated token is printed once, in the address"
        c = httpx.Client(base_url=url, timeout=10)
        st = _wait(lambda: (s := c.get("/api/state").json())["E"] is not None and s)
        assert st["mode"] == "lockstep" and st["topology"]["name"] in ("G1", "G2", "G3")
        assert st["tick"] > 0 and len(st["agents"]) == 6
        h = _wait(lambda: (h := c.get("/api/health").json())["processes"]["adversary/0"] and h)
        assert all(h["processes"][f"agent/{i}"] for i in range(1, 7))
        # a command reaches the fake adversary's queryable, with the printed token
        r = c.post(
            "/api/attacks",
            headers={"Authorization": f"Bearer {token}"},
            json={"agents": [3], "signal": {"kind": "bias", "value": [1, 2]}, "duration_s": 5},
        )
        assert r.status_code == 201, r.text
        starts = [x for x in fake.commands if x["op"] == "start"]
        assert len(starts) == 1 and starts[0]["attack"]["agents"] == [3] and starts[0]["attack"]["duration_s"] == 5
        assert c.post("/api/attacks", headers={"Authorization": "Bearer wrong"}, json={}).status_code == 403
        assert len([x for x in fake.commands if x["op"] == "start"]) == 1
        _wait(lambda: next(a for a in c.get("/api/state").json()["agents"] if a["id"] == 3)["ya"] == [1.0, 2.0])
        # the stream sends frames with the latest state
        frames = []
        with c.stream("GET", "/api/stream") as resp:
            assert resp.headers["content-type"].startswith("text/event-stream")
            for ln in resp.iter_lines():
                if ln.startswith("data: "):
                    frames.append(json.loads(ln[6:]))
                    if len(frames) == 3:
                        break
        assert frames[-1]["tick"] > frames[0]["tick"] and frames[-1]["agents"]["ids"] == [1, 2, 3, 4, 5, 6]
        # the heartbeat is kept: rewritten while the process runs (judged by it changing, not by its age
        # against the wall clock, which a stalled machine stretches)
        assert hb.exists()
        first = hb.stat().st_mtime_ns
        _wait(lambda: hb.stat().st_mtime_ns != first, 60.0)
        # stop with a stream client still connected: it must not hold the process
        holder = threading.Thread(target=lambda: _hold_stream(url), daemon=True)
        holder.start()
        time.sleep(1.0)
        proc.send_signal(sig)
        rc = proc.wait(timeout=30)
        assert rc == 0, proc.stderr.read()
        c.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def _hold_stream(url: str) -> None:
    try:
        with httpx.stream("GET", url + "api/stream", timeout=60) as r:
            for _ in r.iter_lines():
                pass
    except httpx.HTTPError:
        pass


def test_bad_flags_are_one_line_and_exit_2(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHALANX_")}
    for argv, words in [
        (["no-such-preset"], "unknown preset"),
        (["paper-case1", "--run", "a/b"], "run id"),
    ]:
        p = subprocess.run(
            [sys.executable, "-m", "dashboard", *argv, "--port", "0"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2, p.stderr
        assert words in p.stderr and "Traceback" not in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1


def test_overload_coalescing_serves_what_every_message_would(tmp_path):
    """A backlog far above COALESCE_ABOVE (a replay at 10x): the worker decodes only the first and
    last message per key and store sample, and the store serves exactly the series it serves when
    fed every message (the recorded run of tests/test_mcap.py's synthetic swarm)."""
    import numpy as np

    from dashboard import feed as dfeed
    from dashboard.store import Store, SwarmShape
    from phalanx.core import wire

    sc = load_scenario("paper-case1")
    rng = np.random.default_rng(3)
    msgs = []
    for k in range(3000):  # 3 s at dt = 1 ms: telemetry every tick, 6 agents, the attack truth
        t = k * 0.001
        for i in sc.follower_ids:
            v = lambda n, t=t: (rng.normal(size=n) * (1 + t)).tolist()  # noqa: E731
            tel = wire.TelemetryMsg(
                agent=i,
                tick=k,
                t=t,
                method="resilient",
                y=v(2),
                yh=v(2),
                zeta=v(2),
                xhat=v(3),
                ya_hat=v(2),
                eps_hat=v(1),
                u=v(1),
                topology="G1",
            )
            msgs.append(("telemetry", wire.telemetry_key("c", i), wire.encode(tel)))
            att = wire.AttackMsg(agent=i, tick=k, t=t, ya=v(2), active=["a1"] if k > 500 else [])
            msgs.append(("attack", wire.attack_key("c", i), wire.encode(att)))
        x = [np.cos(t), np.sin(t)]
        msgs.append(("leader", wire.leader_key("c", 0), wire.encode(wire.LeaderMsg(leader=0, tick=k, t=t, x=x, y=x))))
    shape = SwarmShape.of(sc)
    direct = Store(shape, sample_s=0.02)
    models = {"telemetry": wire.TelemetryMsg, "attack": wire.AttackMsg, "leader": wire.LeaderMsg}
    sinks = {"telemetry": direct.add_telemetry, "attack": direct.add_attack, "leader": direct.add_leader}
    for kind, _, payload in msgs:
        m = wire.decode(payload, models[kind])
        sinks[kind](m, 0) if kind == "telemetry" else sinks[kind](m)

    store = Store(shape, sample_s=0.02)
    feed = dfeed.Feed(store)  # no session: the worker alone
    for kind, ke, payload in msgs:
        feed.q.append((kind, ke, payload, 0))
    assert len(feed.q) > 10 * dfeed.COALESCE_ABOVE
    stop = threading.Event()
    worker = threading.Thread(target=feed.work, args=(stop,), daemon=True)
    worker.start()
    _wait(lambda: not feed.q and store.last_tick == 2999, 30)
    stop.set()
    feed.wake.set()
    worker.join(5)
    assert feed.coalesced > len(msgs) // 2  # it did skip most of the backlog
    got = store.series(None, max_points=20000, attack=True)
    want = direct.series(None, max_points=20000, attack=True)
    assert got == want
