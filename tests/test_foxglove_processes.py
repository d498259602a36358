"""Foxglove views of real runs: a recorded lockstep run carries the scene, events and metrics
channels (every message valid against Foxglove's published schemas, agents where the telemetry
says, attacks started by query logged with their start and their end); the live bridge serves
them over Foxglove's WebSocket protocol to a client, survives clients that vanish or send
garbage, and what it serves matches the telemetry."""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import jsonschema
import numpy as np
import orjson
import pytest

from phalanx.core import foxglove as fx
from phalanx.core import mcapio, wire

pytestmark = [pytest.mark.processes, pytest.mark.slow, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PHALANX_ZENOH_CONNECT": "", "PHALANX_ZENOH_LISTEN": ""}
# the protocol's old name, which Lichtblick (before late 2025) and ws-protocol clients offer; the
# SDK's server takes only the new one, foxglove.sdk.v1, and the bridge's front door lets both in
SUBPROTOCOLS = ["foxglove.websocket.v1"]
NEW_NAME = ["foxglove.sdk.v1"]


def validators() -> dict[str, jsonschema.Draft202012Validator]:
    names = (fx.SCENE_SCHEMA, fx.LOG_SCHEMA)
    return {name: jsonschema.Draft202012Validator(fx.published_schema(name)) for name in names}


def agent_positions(scene: dict) -> dict[int, tuple[float, float, float]]:
    out = {}
    for e in scene["entities"]:
        if e["id"].startswith("agent/"):
            p = e["spheres"][0]["pose"]["position"]
            out[int(e["id"].split("/")[1])] = (p["x"], p["y"], p["z"])
    return out


def scene_tick(scene: dict) -> int:
    meta = {m["key"]: m["value"] for m in scene["entities"][0]["metadata"]}
    return int(meta["tick"])


# ---- a recorded lockstep run with attacks started by query ---------------------------------


def _session(port: int):
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("open/return_conditions/declares", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    zenoh.init_log_from_env_or("error")
    return zenoh.open(cfg)


def _command(session, run: str, cmd: dict) -> dict:
    replies = list(session.get(wire.control_key(run, "adversary"), payload=orjson.dumps(cmd), timeout=10.0))
    reply = orjson.loads(replies[0].ok.payload.to_bytes())
    assert reply["ok"], reply
    return reply["data"]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    pytest.importorskip("phalanx.cli.up")
    from procs import free_port

    tmp = tmp_path_factory.mktemp("fxrec")
    out, run, port = tmp / "f.mcap", "fx-rec", free_port()
    session = _session(port)
    alive: set[str] = set()
    last_t = [0.0]
    handles = [
        session.liveliness().declare_subscriber(
            wire.key(run, "alive", "**"), lambda s: alive.add("/".join(str(s.key_expr).split("/")[3:5])), history=True
        ),
        session.declare_subscriber(
            wire.telemetry_key(run, 1), lambda s: last_t.__setitem__(0, orjson.loads(s.payload.to_bytes())["t"])
        ),
    ]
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
            "2",
            "--record",
            str(out),
            "--no-dashboard",
            "--quiet",
            "--run",
            run,
            "--connect",
            f"tcp/127.0.0.1:{port}",
        ],
        env=ENV,
        cwd=tmp,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 300
        while "adversary/0" not in alive and time.monotonic() < deadline and up.poll() is None:
            time.sleep(0.05)
        assert "adversary/0" in alive, up.stderr.read().decode()[-3000:] if up.poll() is not None else "no adversary"
        # a bias on agent 2 from t = 0.5 s for 0.4 s (it expires), a ramp on agent 5 from 1.1 s (stopped by command)
        bias = {"kind": "bias", "value": [1.0, -0.5]}
        ramp = {"kind": "ramp", "slope": [0.5, 0.0]}
        a = _command(
            session, run, {"op": "start", "attack": {"agents": [2], "signal": bias, "start_s": 0.5, "duration_s": 0.4}}
        )
        b = _command(session, run, {"op": "start", "attack": {"agents": [5], "signal": ramp, "start_s": 1.1}})
        (bias_id,), (ramp_id,) = a["ids"], b["ids"]
        while last_t[0] < 1.4 and time.monotonic() < deadline and up.poll() is None:
            time.sleep(0.01)
        stopped = _command(session, run, {"op": "stop", "id": ramp_id})
        _, err = up.communicate(timeout=300)
        assert up.returncode == 0, err.decode()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
        for h in handles:
            h.undeclare()
        session.close()
    return out, run, bias_id, ramp_id, stopped["now_s"]


def test_the_recording_has_the_foxglove_channels_and_every_message_validates(recorded_run):
    out, run, *_ = recorded_run
    rec = mcapio.open_recording(out)
    want = {
        fx.scene_topic(run): fx.SCENE_SCHEMA,
        fx.events_topic(run): fx.LOG_SCHEMA,
        fx.metrics_topic(run): fx.METRICS_SCHEMA,
    }
    for topic, name in want.items():
        ch = rec.channels[topic]
        assert ch.message_encoding == "json"
        assert rec.schemas[ch.schema_id].name == name and rec.schemas[ch.schema_id].encoding == "jsonschema"
    val = validators()
    metrics_schema = rec.schemas[rec.channels[fx.metrics_topic(run)].schema_id]
    val[fx.METRICS_SCHEMA] = jsonschema.Draft202012Validator(orjson.loads(metrics_schema.data))
    n = defaultdict(int)
    for m in rec.messages(topics=list(want)):
        val[want[m.topic]].validate(orjson.loads(m.data))
        n[m.topic] += 1
    assert n[fx.scene_topic(run)] == n[fx.metrics_topic(run)] == 201  # every 10 ms of 2 s, both ends
    assert n[fx.events_topic(run)] >= 10


def test_the_scene_puts_each_agent_where_its_telemetry_says(recorded_run):
    out, run, *_ = recorded_run
    rec = mcapio.open_recording(out)
    tel = {}
    for m in rec.messages(topics=[wire.telemetry_key(run, i) for i in range(1, 7)]):
        t = wire.decode(m.data, wire.TelemetryMsg)
        tel[(t.agent, t.tick)] = t
    scenes = [orjson.loads(m.data) for m in rec.messages(topics=[fx.scene_topic(run)])]
    assert [scene_tick(s) for s in scenes] == list(range(0, 2001, 10))
    for s in scenes:
        k = scene_tick(s)
        pos = agent_positions(s)
        assert sorted(pos) == [1, 2, 3, 4, 5, 6]
        for i, p in pos.items():
            y = tel[(i, k)].y
            assert abs(p[0] - y[0]) <= 1e-9 and abs(p[1] - y[1]) <= 1e-9 and p[2] == 0.0


def test_query_started_attacks_are_logged_with_their_start_and_end(recorded_run):
    out, run, bias_id, ramp_id, stop_s = recorded_run
    rec = mcapio.open_recording(out)
    logs = [orjson.loads(m.data) for m in rec.messages(topics=[fx.events_topic(run)])]
    text = [g["message"] for g in logs]
    start_a = next(g for g in logs if g["message"].startswith(f"attack {bias_id} started"))
    assert start_a["message"].startswith(
        f"attack {bias_id} started on agent 2 at t = 0.500 s: bias value=[1, -0.5], from 0.5 s for 0.4 s (command)"
    )
    assert start_a["level"] == fx.WARNING
    assert f"attack {bias_id} on agent 2 expired at t = 0.900 s after 0.400 s (its duration elapsed)" in text
    assert any(
        t.startswith(f"attack {ramp_id} started on agent 5 at t = 1.100 s: ramp slope=[0.5, 0], from 1.1 s (command)")
        for t in text
    )
    stop = next(t for t in text if t.startswith(f"attack {ramp_id} on agent 5 stopped at t = "))
    t_stop = float(stop.split("t = ")[1].split(" s")[0])
    assert 1.4 <= t_stop <= min(2.0, stop_s + 0.002), stop
    # the scenario's own ramps (on every agent from t = 0) are there with their parameters too
    assert sum(t.startswith("attack scenario-") and "(scenario)" in t for t in text) == 6
    assert any(t.startswith("topology G1 -> G2") for t in text)
    # and the metrics carry the true injection: agent 2's first component is its scenario ramp
    # 0.2 t, plus the bias while it is in force
    rows = {r["tick"]: r for r in (orjson.loads(m.data) for m in rec.messages(topics=[fx.metrics_topic(run)]))}
    assert rows[600]["ya_2_0"] == pytest.approx(0.2 * 0.6 + 1.0, abs=1e-9)
    assert rows[1000]["ya_2_0"] == pytest.approx(0.2 * 1.0, abs=1e-9)
    assert rows[1300]["ya_5_0"] == pytest.approx(0.5 * 1.3 + 0.5 * (1.3 - 1.1), abs=1e-9)


# ---- the live bridge -----------------------------------------------------------------------


async def _client(url: str, *, want: dict[str, int], timeout_s: float = 90.0, subprotocols=SUBPROTOCOLS):
    """Connect, check the advertisement, subscribe to ``want``'s topics, collect that many messages each."""
    import websockets

    got: dict[str, list[tuple[int, dict]]] = defaultdict(list)
    async with websockets.connect(url, subprotocols=subprotocols, max_size=None) as ws:
        assert ws.subprotocol == subprotocols[0]
        channels: dict[int, dict] = {}
        subs: dict[int, str] = {}
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and any(len(got[t]) < n for t, n in want.items()):
            msg = await asyncio.wait_for(ws.recv(), timeout=max(0.1, end - time.monotonic()))
            if isinstance(msg, str):
                d = json.loads(msg)
                if d["op"] == "advertise":
                    for c in d["channels"]:
                        channels[c["id"]] = c
                    mine = [c for c in d["channels"] if c["topic"] in want]
                    await ws.send(
                        json.dumps(
                            {
                                "op": "subscribe",
                                "subscriptions": [{"id": 100 + n, "channelId": c["id"]} for n, c in enumerate(mine)],
                            }
                        )
                    )
                    subs.update({100 + n: c["topic"] for n, c in enumerate(mine)})
            elif msg[0] == 0x01:  # Message Data: opcode, subscription id (u32), log time (u64), payload
                sid, log_ns = struct.unpack_from("<IQ", msg, 1)
                got[subs[sid]].append((log_ns, json.loads(msg[13:])))
    return channels, got


async def _vanish(url: str) -> None:
    """Subscribe to everything, take one message, then drop the TCP connection without a close."""
    import websockets

    ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None)
    while True:
        msg = await ws.recv()
        if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
            chans = json.loads(msg)["channels"]
            await ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [{"id": n + 1, "channelId": c["id"]} for n, c in enumerate(chans)],
                    }
                )
            )
        elif isinstance(msg, bytes):
            ws.transport.abort()
            return


async def _garbage(url: str) -> None:
    import websockets

    try:
        async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
            for junk in (
                b"\x00\xff\xfe garbage",
                "not json {",
                json.dumps({"op": "subscribe", "subscriptions": "x"}),
                json.dumps({"op": "no-such-op"}),
                b"\x02" + os.urandom(64),
                "[]" * 1000,
            ):
                await ws.send(junk)
            await asyncio.sleep(0.5)
    except websockets.ConnectionClosed:
        pass  # the server may hang up on it: that is its answer


def test_the_bridge_serves_the_run_live_and_survives_bad_clients(tmp_path):
    pytest.importorskip("foxglove")
    pytest.importorskip("websockets")
    from procs import Harness

    h = Harness(tmp_path)
    leader: dict[int, wire.LeaderMsg] = {}
    h._handles.append(
        h.session.declare_subscriber(
            wire.leader_key(h.run, 0),
            lambda s: leader.__setitem__(*(lambda m: (m.tick, m))(wire.decode(s.payload.to_bytes(), wire.LeaderMsg))),
        )
    )
    bridge = None
    try:
        h.start_swarm()
        env = dict(ENV)
        bridge = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bridge",
                "--run",
                h.run,
                "--connect",
                h.endpoint,
                "--listen",
                "tcp/127.0.0.1:0",
                "--port",
                "0",
                "--scenario",
                "paper-case1",
            ],
            env=env,
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=open(tmp_path / "bridge.log", "wb"),
            stdin=subprocess.DEVNULL,
        )
        line = bridge.stdout.readline().decode()
        assert line.startswith("foxglove: ws://127.0.0.1:"), (tmp_path / "bridge.log").read_text()
        url = line.split()[1]
        h.wait_alive(["agent/1", "agent/6", "leader/0", "netem/0", "adversary/0", "foxglove/0"])
        scene_t, metrics_t = fx.scene_topic(h.run), fx.metrics_topic(h.run)
        channels, got = asyncio.run(_client(url, want={scene_t: 5, metrics_t: 5}))
        by_topic = {c["topic"]: c for c in channels.values()}
        assert set(by_topic) == {scene_t, fx.events_topic(h.run), metrics_t}
        for topic, name in (
            (scene_t, fx.SCENE_SCHEMA),
            (fx.events_topic(h.run), fx.LOG_SCHEMA),
            (metrics_t, fx.METRICS_SCHEMA),
        ):
            assert by_topic[topic]["schemaName"] == name
            assert by_topic[topic]["encoding"] == "json" and by_topic[topic]["schemaEncoding"] == "jsonschema"
        val = validators()
        metrics_val = jsonschema.Draft202012Validator(json.loads(by_topic[metrics_t]["schema"]))
        # the harness's own subscriptions hear the same ticks (wait for them: a slow machine delivers late)
        need = {scene_tick(scene) for _ns, scene in got[scene_t]} | {row["tick"] for _ns, row in got[metrics_t]}

        def heard() -> bool:
            with h.lock:
                have = {(m.agent, m.tick) for ms in h.telemetry.values() for m in ms}
            return all((i, k) in have for k in need for i in range(1, 7)) and all(k in leader for k in need)

        h.wait_until(heard, 60, "the harness to hear the ticks the bridge served")
        with h.lock:
            tel = {(m.agent, m.tick): m for ms in h.telemetry.values() for m in ms}
        for _ns, scene in got[scene_t]:
            val[fx.SCENE_SCHEMA].validate(scene)
            k = scene_tick(scene)
            for i, p in agent_positions(scene).items():
                assert abs(p[0] - tel[(i, k)].y[0]) <= 1e-9 and abs(p[1] - tel[(i, k)].y[1]) <= 1e-9
        for _ns, row in got[metrics_t]:
            metrics_val.validate(row)
            k = row["tick"]
            e = np.array([np.array(tel[(i, k)].y) - tel[(i, k)].yh - np.array(leader[k].y) for i in range(1, 7)])
            assert row["E"] == pytest.approx(np.sqrt(np.sum(e * e)) / 6, rel=1e-12)
            assert row["e_3"] == pytest.approx(np.linalg.norm(e[2]), rel=1e-12)
        # a client that vanishes mid-stream and one that sends garbage: the bridge serves on
        asyncio.run(_vanish(url))
        asyncio.run(_garbage(url))
        _, again = asyncio.run(_client(url, want={metrics_t: 3}, subprotocols=NEW_NAME))
        ticks = [row["tick"] for _ns, row in again[metrics_t]]
        assert len(ticks) == 3 and ticks[0] > got[metrics_t][-1][1]["tick"]  # fresh samples, still flowing
        assert bridge.poll() is None, (tmp_path / "bridge.log").read_text()
    finally:
        if bridge is not None and bridge.poll() is None:
            bridge.terminate()
            try:
                assert bridge.wait(10) == 0
            except subprocess.TimeoutExpired:
                bridge.kill()
        h.close()


def test_a_replay_watched_through_the_bridge_shows_what_was_recorded(recorded_run, tmp_path):
    """`phalanx replay` under a run of its own, `phalanx foxglove --run <it> --scenario <the file>`:
    the live metrics are the recording's own metrics channel, sample for sample."""
    pytest.importorskip("foxglove")
    pytest.importorskip("websockets")
    import websockets
    from procs import free_port

    out, run, *_ = recorded_run
    recorded = {
        r["tick"]: r
        for r in (orjson.loads(m.data) for m in mcapio.open_recording(out).messages(topics=[fx.metrics_topic(run)]))
    }
    port, replay_run = free_port(), "replay-fx"
    bridge = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge",
            "--run",
            replay_run,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--port",
            "0",
            "--scenario",
            str(out),
            "--quiet",
        ],
        env=ENV,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=open(tmp_path / "bridge.log", "wb"),
        stdin=subprocess.DEVNULL,
    )
    replay = None

    async def watch() -> list[dict]:
        nonlocal replay
        rows: list[dict] = []
        async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
            end = time.monotonic() + 120
            while time.monotonic() < end and len(rows) < 60:
                msg = await asyncio.wait_for(ws.recv(), timeout=max(0.1, end - time.monotonic()))
                if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                    ch = next(c for c in json.loads(msg)["channels"] if c["topic"] == fx.metrics_topic(replay_run))
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]}))
                    await asyncio.sleep(0.5)
                    replay = subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "phalanx",
                            "replay",
                            str(out),
                            "--run",
                            replay_run,
                            "--speed",
                            "4",
                            "--connect",
                            f"tcp/127.0.0.1:{port}",
                            "--no-progress",
                            "--wait-s",
                            "1",
                        ],
                        env=ENV,
                        cwd=ROOT,
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                elif isinstance(msg, bytes) and msg[0] == 0x01:
                    rows.append(json.loads(msg[13:]))
        return rows

    try:
        line = bridge.stdout.readline().decode()
        assert line.startswith("foxglove: ws://"), (tmp_path / "bridge.log").read_text()
        url = line.split()[1]
        rows = asyncio.run(watch())
        assert len(rows) == 60, len(rows)
        for row in rows:
            assert row == recorded[row["tick"]]
    finally:
        for p in (replay, bridge):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
