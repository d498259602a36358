"""A synthetic run publisher for the recorder's tests and benchmark (``python -m recorder.synth``).

Publishes, per tick k, what a swarm publishes: ``sensor/i``, ``telemetry/i``, ``attack/i`` for
every follower, ``leader/k`` for every leader and ``netem/topology``, with values that follow
smooth functions of t (so plots and reports have something to show). Counts every put per key
and prints ``{"counts": {key: n}, "elapsed_s": ...}`` as one JSON line on stdout at the end.

With ``--wait-recorder`` it first waits for the recorder's liveliness token of the run.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter

import orjson

from phalanx.core import wire
from phalanx.shell.node import Node
from phalanx.shell.settings import RunSettings, add_arguments


def messages_of_tick(k: int, dt: float, agents: list[int], leaders: list[int]) -> list[tuple[str, wire.Message]]:
    """The synthetic messages of tick k, keyed by their key suffix parts (run-independent)."""
    t = k * dt
    out: list[tuple[str, wire.Message]] = []
    x0 = [math.cos(t), math.sin(t)]
    for ld in leaders:
        out.append((f"leader/{ld}", wire.LeaderMsg(leader=ld, tick=k, t=t, x=x0, y=[x0[0], -3 * x0[1]])))
    for i in agents:
        y = [x0[0] + 0.1 * i * math.exp(-t), -3 * x0[1] + 0.05 * i]
        ya = [0.1 * i * t, 0.2 * i * t]
        out.append((f"sensor/{i}", wire.SensorMsg(agent=i, tick=k, t=t, y=y)))
        out.append((f"attack/{i}", wire.AttackMsg(agent=i, tick=k, t=t, ya=ya, active=["ramp"])))
        out.append(
            (
                f"telemetry/{i}",
                wire.TelemetryMsg(
                    agent=i,
                    tick=k,
                    t=t,
                    method="resilient",
                    y=y,
                    yh=[0.0, 0.0],
                    zeta=x0,
                    xhat=[0.0, 0.0],
                    e=[y[0] - x0[0], y[1] + 3 * x0[1]],
                    zeta_error=0.0,
                    ya_hat=[v * (1 - math.exp(-t)) for v in ya],
                    eps_hat=[0.0, 0.0],
                    u=[0.0],
                    topology="G1",
                ),
            )
        )
    out.append(("netem/topology", wire.TopologyMsg(tick=k, t=t, topology="G1", edges=[[0, 1]])))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m recorder.synth")
    add_arguments(ap, RunSettings)
    ap.add_argument("--ticks", type=int, default=1000)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--agents", type=int, default=6)
    ap.add_argument("--rate", type=float, default=0.0, help="ticks per second (0 = as fast as possible)")
    ap.add_argument("--wait-recorder", action="store_true")
    args = ap.parse_args(argv)
    zs = RunSettings.from_args(args)
    import zenoh

    agents = list(range(1, args.agents + 1))
    counts: Counter[str] = Counter()
    with Node(zs, "synth") as node:
        s = node.session
        if args.wait_recorder:
            deadline = time.monotonic() + 90  # a loaded machine starts the recorder slowly
            while time.monotonic() < deadline:
                replies = list(s.liveliness().get(wire.alive_key(zs.run, "recorder"), timeout=1.0))
                if any(r.ok is not None for r in replies):
                    break
                time.sleep(0.05)
            else:
                print("synth: no recorder", file=sys.stderr)
                return 3
        pubs: dict[str, zenoh.Publisher] = {}
        t_start = time.monotonic()
        for k in range(args.ticks):
            for suffix, msg in messages_of_tick(k, args.dt, agents, [0]):
                key = wire.key(zs.run, *suffix.split("/"))
                pub = pubs.get(key)
                if pub is None:
                    pub = pubs[key] = s.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
                    )
                pub.put(wire.encode(msg))
                counts[key] += 1
            if args.rate > 0:
                delay = t_start + (k + 1) / args.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        elapsed = time.monotonic() - t_start
        time.sleep(0.2)  # let the last puts leave before the session closes
    sys.stdout.write(orjson.dumps({"counts": dict(counts), "elapsed_s": elapsed}).decode() + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
