"""Foxglove views: the tap's cost per received message, and the live bridge's latency; one table.

    python bench/bench_foxglove.py [--ticks 2000] [--lockstep run.mcap]

- tap: every message of a synthetic run (``recorder.synth``: 6 agents, 20 messages per tick,
  telemetry every tick, thinned to the 10 ms grid) fed to :class:`phalanx.core.foxglove.FoxgloveTap`
  with the scenario's shape and with a learned one, against a loop that only parses the payloads
  (what the recorder did before); on a ``phalanx up --record`` file too if given;
- bridge: ``python -m bridge`` fed by ``python -m recorder.synth`` at 250 ticks/s (a Case 1
  lockstep swarm's pace here; synth publishes telemetry and the attack truth every tick, 14 of
  its 20 messages per tick reach the bridge); a Foxglove WebSocket client, through the bridge's
  front door with the protocol's old name, measures per scene message its arrival minus its log
  time (the bridge's receive time of the telemetry that completed the sample): the bridge's own
  latency, p50/p99.

Timing lives here only; the tests assert what the messages say.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import orjson

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PHALANX_ZENOH_CONNECT": "", "PHALANX_ZENOH_LISTEN": ""}

from phalanx.core import foxglove as fx  # noqa: E402
from phalanx.core import mcapio, wire  # noqa: E402
from phalanx.core.scenario import load_scenario  # noqa: E402
from phalanx.shell.ports import free_port  # noqa: E402


def synthetic(ticks: int) -> list[tuple[str, bytes, int]]:
    from recorder.synth import messages_of_tick

    out = []
    for k in range(ticks):
        for suffix, m in messages_of_tick(k, 0.001, [1, 2, 3, 4, 5, 6], [0]):
            out.append((wire.key("bench", *suffix.split("/")), wire.encode(m), 10**18 + k * 10**6))
    return out


def tap_cost(msgs: list[tuple[str, bytes, int]], run: str, shape: fx.Shape | None, reps: int = 3) -> tuple[float, int]:
    """(µs per message over parsing alone, samples drawn), best of ``reps``."""
    best, samples = float("inf"), 0
    for _ in range(reps):
        t0 = time.perf_counter()
        for _topic, payload, _ns in msgs:
            orjson.loads(payload)
        base = time.perf_counter() - t0
        tap = fx.FoxgloveTap(run, shape)
        t0 = time.perf_counter()
        for topic, payload, ns in msgs:
            tap.feed(topic, payload, ns, orjson.loads(payload))
        tap.finish(10**19)
        best = min(best, (time.perf_counter() - t0 - base) / len(msgs))
        samples = tap.samples
    return 1e6 * best, samples


async def _collect(url: str, n: int, timeout_s: float) -> list[int]:
    import websockets

    lat: list[int] = []
    async with websockets.connect(url, subprotocols=["foxglove.websocket.v1"], max_size=None) as ws:
        end = time.monotonic() + timeout_s
        while len(lat) < n and time.monotonic() < end:
            msg = await asyncio.wait_for(ws.recv(), timeout=max(0.1, end - time.monotonic()))
            if isinstance(msg, str):
                d = json.loads(msg)
                if d["op"] == "advertise":
                    scene = [c for c in d["channels"] if c["topic"].endswith("/scene")]
                    await ws.send(
                        json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": scene[0]["id"]}]})
                    )
            elif msg[0] == 1:
                _sid, log_ns = struct.unpack_from("<IQ", msg, 1)
                lat.append(time.time_ns() - log_ns)
    return lat


def bridge_latency(ticks: int, rate: float) -> dict:
    port, run = free_port(), "bench-fx"
    bridge = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge",
            "--run",
            run,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--port",
            "0",
            "--scenario",
            "paper-case1",
            "--quiet",
        ],
        env=ENV,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    try:
        url = bridge.stdout.readline().decode().split()[1]
        time.sleep(1.0)
        pub = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "recorder.synth",
                "--run",
                run,
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--ticks",
                str(ticks),
                "--dt",
                "0.001",
                "--rate",
                str(rate),
            ],
            env=ENV,
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
        )
        lat = asyncio.run(_collect(url, n=ticks // 10 - 20, timeout_s=ticks / rate + 60))
        pub.wait(120)
    finally:
        bridge.terminate()
        bridge.wait(10)
    a = np.array(lat[5:], float) / 1e6  # ms; the first few include the client's start
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)) if a.size else float("nan"),
        "p99": float(np.percentile(a, 99)) if a.size else float("nan"),
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--lockstep", default=None, help="a `phalanx up --record` file: the tap on its real messages")
    ap.add_argument("--bridge-rate", type=float, default=250.0, help="synthetic ticks/s fed to the bridge")
    args = ap.parse_args()
    sc = load_scenario("paper-case1")
    import phalanx.core.simulate  # noqa: F401 - the views import it at their first sample; not timed here

    rows: list[tuple[str, str]] = []
    msgs = synthetic(args.ticks)
    for label, shape in (("scenario shape", fx.Shape.of(sc, dt=0.001)), ("learned shape", None)):
        us, n = tap_cost(msgs, "bench", shape)
        rows.append(
            (
                f"tap, synthetic run ({label})",
                f"{us:.2f} µs per received message over parsing ({len(msgs)} messages, {n} samples drawn)",
            )
        )
    if args.lockstep:
        rec = mcapio.open_recording(args.lockstep)
        real = [(m.topic, m.data, m.log_time_ns) for m in rec.messages()]
        us, n = tap_cost(real, rec.run or "default", fx.Shape.of(load_scenario("paper-case1")), reps=2)
        rows.append(
            (
                "tap, lockstep recording",
                f"{us:.2f} µs per received message over parsing ({len(real)} messages, {n} samples drawn)",
            )
        )
    lat = bridge_latency(args.ticks, args.bridge_rate)
    rows.append(
        (
            "bridge: telemetry at the bridge -> scene at a WebSocket client",
            f"p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms ({lat['n']} scenes, synthetic "
            f"{args.bridge_rate:g} ticks/s)",
        )
    )
    w = max(len(a) for a, _ in rows)
    print(f"{'benchmark':<{w}}  result")
    print("-" * (w + 60))
    for a, b in rows:
        print(f"{a:<{w}}  {b}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
