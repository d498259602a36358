"""The recorder and replay as real processes over Zenoh (loopback endpoints, multicast off).

Synthetic publishers (``python -m recorder.synth``) count every put per key; the recorder's file
must hold exactly those counts. SIGTERM/SIGINT lose nothing; after SIGKILL ``phalanx recover``
keeps at least everything the recorder had flushed (its heartbeat says how much). A replay at
rate 10 into a fresh dashboard makes the dashboard serve the recorded series. Every process is
stopped in a ``finally``; no assertion depends on timing.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import httpx
import orjson
import pytest
import zenoh
from procs import wait_for

from phalanx.core import mcapio, wire
from phalanx.core.scenario import load_scenario
from phalanx.shell.ports import free_port

pytestmark = [pytest.mark.processes, pytest.mark.slow, pytest.mark.timeout(240)]

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PHALANX_ZENOH_CONNECT": "", "PHALANX_ZENOH_LISTEN": ""}


class Procs:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.all: list[subprocess.Popen] = []

    def start(self, *args: str, name: str, stdout=None) -> subprocess.Popen:
        err = open(self.tmp / f"{name}.err", "wb")
        p = subprocess.Popen(
            [sys.executable, *args],
            env=ENV,
            cwd=ROOT,
            stdout=stdout or subprocess.DEVNULL,
            stderr=err,
            stdin=subprocess.DEVNULL,
        )
        self.all.append(p)
        return p

    def stderr(self, name: str) -> str:
        return (self.tmp / f"{name}.err").read_text(errors="replace")

    def stop_all(self) -> None:
        for p in self.all:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.all:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop_all()


def start_recorder(procs: Procs, out: Path, run: str, port: int, *extra: str, name: str = "recorder"):
    hb = procs.tmp / f"{name}.hb"
    p = procs.start(
        "-m",
        "recorder",
        str(out),
        "--run",
        run,
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--heartbeat",
        str(hb),
        *extra,
        name=name,
    )
    return p, hb


def synth(procs: Procs, run: str, port: int, *extra: str, name: str = "synth") -> subprocess.Popen:
    return procs.start(
        "-m",
        "recorder.synth",
        "--run",
        run,
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--wait-recorder",
        *extra,
        name=name,
        stdout=subprocess.PIPE,
    )


def synth_counts(p: subprocess.Popen) -> dict[str, int]:
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 0
    return json.loads(out.splitlines()[-1])["counts"]


def read_heartbeat(hb: Path) -> dict:
    return json.loads(hb.read_text())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A synthetic 6-agent run of 800 ticks recorded with --scenario; stopped with SIGINT."""
    tmp = tmp_path_factory.mktemp("rec")
    ps = Procs(tmp)
    try:
        port = free_port()
        out = tmp / "run.mcap"
        rec, hb = start_recorder(ps, out, "live-a", port, "--scenario", "paper-case1")
        pub = synth(ps, "live-a", port, "--ticks", "800", "--dt", "0.001", "--rate", "800")
        counts = synth_counts(pub)
        deadline = time.monotonic() + 120  # the certificate is computed off the hot path; wait for it
        while time.monotonic() < deadline:
            if hb.exists() and mcapio.ATT_DESIGN in read_heartbeat(hb).get("attachments", []):
                break
            time.sleep(0.1)
        rec.send_signal(signal.SIGINT)
        assert rec.wait(60) == 0, ps.stderr("recorder")
        yield out, counts
    finally:
        ps.stop_all()


def test_every_published_message_is_in_the_file_sigint_loses_nothing(recorded):
    out, counts = recorded
    rec = mcapio.open_recording(out)
    data_counts = {t: n for t, n in rec.counts.items()}
    assert data_counts == counts  # per key: the publishers' counters
    assert sum(counts.values()) == 800 * (1 + 6 * 3 + 1)
    by_channel = defaultdict(int)
    for m in rec.messages():
        by_channel[m.topic] += 1
    assert {t: n for t, n in by_channel.items() if not t.endswith("/alive")} == counts
    assert rec.run == "live-a"
    assert rec.scenario_dict()["name"] == "paper-case1"
    assert rec.design_json()["scenario"] == "paper-case1"  # the certificate is attached
    assert rec.metadata[mcapio.META_RECORDING]["version"]
    alive = [orjson.loads(m.data) for m in rec.messages(topics=[mcapio.alive_topic("live-a")])]
    assert {"token": wire.alive_key("live-a", "recorder"), "alive": True} in alive


def test_sigterm_mid_stream_loses_nothing_received(procs, tmp_path):
    port = free_port()
    out = tmp_path / "t.mcap"
    rec, hb = start_recorder(procs, out, "live-t", port, "--flush-s", "0.2")
    pub = synth(procs, "live-t", port, "--ticks", "100000", "--rate", "400", "--agents", "3")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (hb.exists() and read_heartbeat(hb)["messages"] > 2000):
        time.sleep(0.05)
    rec.send_signal(signal.SIGTERM)
    assert rec.wait(30) == 0, procs.stderr("recorder")
    final = read_heartbeat(hb)
    assert final["finished"]
    r = mcapio.open_recording(out)  # finished: the stock reader takes it as is
    assert sum(r.counts.values()) == final["messages"] > 2000
    # what was received is a per-key prefix of what was published: nothing in the middle is missing
    ticks = defaultdict(list)
    for m in r.messages():
        if not m.topic.endswith("/alive"):
            ticks[m.topic].append(m.sequence)
    for topic, seq in ticks.items():
        assert seq == list(range(len(seq))), topic
    pub.kill()


def test_sigkill_then_recover_keeps_every_flushed_message(procs, tmp_path):
    port = free_port()
    out = tmp_path / "k.mcap"
    rec, hb = start_recorder(procs, out, "live-k", port, "--flush-s", "0.5")
    pub = synth(procs, "live-k", port, "--ticks", "100000", "--rate", "400", "--agents", "3")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (hb.exists() and read_heartbeat(hb)["messages"] > 3000):
        time.sleep(0.05)
    rec.send_signal(signal.SIGKILL)
    rec.wait(10)
    flushed = read_heartbeat(hb)["messages"]  # written right after a flush
    pub.kill()
    with pytest.raises(mcapio.RecordingError, match="recover"):
        mcapio.open_recording(out)
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "phalanx", "recover", str(out), str(fixed)],
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "was torn" in r.stderr
    got = mcapio.open_recording(fixed)
    assert sum(got.counts.values()) >= flushed > 3000
    ticks = defaultdict(list)
    for m in got.messages():
        if not m.topic.endswith("/alive"):
            ticks[m.topic].append(m.sequence)
    for topic, seq in ticks.items():
        assert seq == list(range(len(seq))), topic
    assert got.metadata[mcapio.META_STATS]["recovered"] == "true"


def _store_from_recording(path: Path, sample_s: float):
    from dashboard.store import Store, SwarmShape

    store = Store(SwarmShape.of(load_scenario("paper-case1")), sample_s=sample_s)
    rec = mcapio.open_recording(path)
    sinks = {
        "telemetry": (wire.TelemetryMsg, store.add_telemetry),
        "leader": (wire.LeaderMsg, store.add_leader),
        "attack": (wire.AttackMsg, store.add_attack),
        "netem": (wire.TopologyMsg, store.add_topology),
    }
    for m in rec.messages():
        kind = m.topic.split("/")[2]
        if kind in sinks:
            model, sink = sinks[kind]
            sink(wire.decode(m.data, model))
    return store


def test_replay_at_rate_10_into_a_fresh_dashboard_serves_the_recorded_series(recorded, procs):
    pytest.importorskip("dashboard.app")
    out, counts = recorded
    port = free_port()
    dash = procs.start(
        "-m",
        "phalanx",
        "dashboard",
        "paper-case1",
        "--run",
        "replay-t",
        "--port",
        "0",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--sample",
        "0.02",
        name="dashboard",
        stdout=subprocess.PIPE,
    )
    line = dash.stdout.readline().decode()
    assert line.startswith("dashboard: http"), procs.stderr("dashboard")
    url = line.split()[1].split("#")[0].rstrip("/")
    client = httpx.Client(base_url=url, timeout=10)

    def healthy() -> bool:
        try:
            return client.get("/api/health").status_code == 200
        except httpx.HTTPError:
            return False

    wait_for(healthy, what="the dashboard's /api/health")
    stats = procs.tmp / "replay.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "replay",
            str(out),
            "--speed",
            "10",
            "--run",
            "replay-t",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--stats-json",
            str(stats),
            "--wait-s",
            "3",
        ],
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    st = json.loads(stats.read_text())
    assert st["published"] == sum(counts.values()) and st["run"] == "replay-t"
    expected = _store_from_recording(out, 0.02).series(None, max_points=20000, attack=True)

    def drained() -> dict | None:  # the dashboard's worker may still be draining its queue
        got = client.get("/api/series", params={"max_points": 20000, "attack": "true"}).json()
        return got if got["tick"] == expected["tick"] else None

    served = wait_for(drained, what="the dashboard to serve the recording's last tick")
    expected = json.loads(json.dumps(expected))
    # y^a "true" is the only series the dashboard takes across subscribers (attack/* vs telemetry/*):
    # zenoh-python runs each callback subscriber on its own thread, so which attack sample lands in
    # a bucket depends on thread timing, live or replayed. Everything else must be equal.
    for a in (served, expected):
        for v in a["attack"].values():
            v.pop("true")
    assert served == expected


def _query(session, key: str, cmd: dict) -> dict:
    for reply in session.get(key, payload=orjson.dumps(cmd), timeout=5.0):
        assert reply.ok is not None
        return orjson.loads(reply.ok.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


def test_replay_control_protocol_pause_step_seek_resume(recorded, procs):
    out, counts = recorded
    port = free_port()
    run = "replay-ctl"
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    got: list[tuple[str, int]] = []
    with zenoh.open(cfg) as s:
        sub = s.declare_subscriber(
            wire.key(run, "telemetry", "**"),
            lambda smp: got.append((str(smp.key_expr), orjson.loads(smp.payload.to_bytes())["tick"])),
        )
        stats = procs.tmp / "ctl.json"
        rp = procs.start(
            "-m",
            "phalanx",
            "replay",
            str(out),
            "--run",
            run,
            "--paused",
            "--speed",
            "max",
            "--topics",
            "telemetry/1",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--stats-json",
            str(stats),
            name="replay",
        )
        key = wire.control_key(run, "replay")

        def status() -> dict | None:
            try:
                return _query(s, key, {"op": "status"})
            except AssertionError:  # not up yet: no reply
                return None

        state = wait_for(status, what="the replay's control queryable")
        assert state["ok"] and state["data"]["state"] == "paused"
        assert state["data"]["total"] == counts[wire.telemetry_key("live-a", 1)]
        bad = _query(s, key, {"op": "warp"})
        assert not bad["ok"] and bad["error"].startswith("op: Input should be 'pause'"), bad
        assert _query(s, key, {"op": "step", "n": 3})["ok"]
        wait_for(lambda: len(got) >= 3, what="the three stepped messages")
        assert [t for _, t in got] == [0, 1, 2]
        st = _query(s, key, {"op": "status"})["data"]
        assert st["published"] == 3 and st["state"] == "paused"
        rec = mcapio.open_recording(out)
        t_seek = 0.5 * rec.duration_s
        assert _query(s, key, {"op": "seek", "t": t_seek})["ok"]
        assert _query(s, key, {"op": "resume"})["ok"]
        assert rp.wait(60) == 0, procs.stderr("replay")
        published = json.loads(stats.read_text())["published"]
        wait_for(lambda: len(got) >= published, 30, "every replayed message to arrive")
        sub.undeclare()
    ticks = [t for _, t in got]
    assert ticks[:3] == [0, 1, 2] and ticks[3] > 2
    assert ticks[3:] == list(range(ticks[3], 800))  # from the seek point to the end, in order
    assert json.loads(stats.read_text())["published"] == len(ticks)


def test_replay_keys_in_a_terminal_step_and_quit(recorded, procs):
    """stdin a terminal: 's' steps one message while paused, 'q' quits (exit 0)."""
    import pty

    out, _ = recorded
    master, slave = pty.openpty()
    stats = procs.tmp / "tty.json"
    err = open(procs.tmp / "tty.err", "wb")
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "phalanx",
            "replay",
            str(out),
            "--run",
            "replay-tty",
            "--paused",
            "--speed",
            "max",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--stats-json",
            str(stats),
        ],
        env=ENV,
        cwd=ROOT,
        stdin=slave,
        stdout=subprocess.DEVNULL,
        stderr=err,
    )
    procs.all.append(p)
    os.close(slave)
    try:
        for _ in range(600):  # the banner is printed once the keyboard can be read
            if "control:" in procs.stderr("tty"):
                break
            time.sleep(0.1)
        time.sleep(0.5)
        os.write(master, b"s")
        time.sleep(0.5)
        os.write(master, b"s")
        time.sleep(0.5)
        os.write(master, b"q")
        assert p.wait(60) == 0, procs.stderr("tty")
    finally:
        os.close(master)
    assert json.loads(stats.read_text())["published"] == 2
