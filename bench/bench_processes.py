"""Benchmark of the swarm as processes, printed as tables (ratios measured side by side).

1. Lockstep ticks/s of Case 1 next to the raw Zenoh floor of the same message path
   (bench/raw_chain.py: the same processes and messages per tick, no control code).
2. Realtime: deadline-miss ratio and sensor→controller / neighbour latency p50/p99 at
   100, 200, 500 and 1000 Hz (Case 1).
3. Lockstep ticks/s for 6, 12, 24, 48 agents (phalanx.core.generate.random_scenario).

Rates are measured on the ticks after start-up (netem's TopologyMsg arrival times at the bench's
seed session), so the seconds of imports per process do not count.

    python bench/bench_processes.py [--quick] [--sizes 6,12,24,48] [--rates 100,200,500,1000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from procs import Harness  # noqa: E402

from phalanx.core import wire  # noqa: E402


def _rate_from(times: list[tuple[int, float]], skip: int) -> float:
    pts = [(k, t) for k, t in times if k >= skip]
    if len(pts) < 2:
        return float("nan")
    (k0, t0), (k1, t1) = pts[0], pts[-1]
    return (k1 - k0) / (t1 - t0) if t1 > t0 else float("nan")


def lockstep_rate(scenario: str, n_agents: int, ticks: int, tmp: Path) -> float:
    h = Harness(tmp, scenario, mode="lockstep", duration=ticks * 0.001)
    arrivals: list[tuple[int, float]] = []
    sub = h.session.declare_subscriber(
        wire.topology_key(h.run), lambda s: arrivals.append((_tick(s.payload.to_bytes()), time.perf_counter()))
    )
    try:
        from phalanx.core.scenario import load_scenario

        sc = load_scenario(scenario)
        h.start_swarm(followers=sc.follower_ids, leaders=sc.leader_ids)
        end = time.monotonic() + 600
        while time.monotonic() < end and all(p.poll() is None for p in h.procs.values()):
            time.sleep(0.2)
        end = time.monotonic() + 60
        while time.monotonic() < end and any(p.poll() is None for p in h.procs.values()):
            time.sleep(0.2)
        return _rate_from(arrivals, skip=min(200, ticks // 5))
    finally:
        sub.undeclare()
        h.close()


def _tick(b: bytes) -> int:
    import orjson

    try:
        return int(orjson.loads(b)["tick"])
    except Exception:
        return -1


def raw_rate(n_agents: int, ticks: int) -> float:
    from procs import free_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    run = f"raw{os.getpid()}"
    zenoh.init_log_from_env_or("off")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("open/return_conditions/declares", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([ep]))
    arrivals: list[tuple[int, float]] = []
    procs = []
    with zenoh.open(cfg) as s:
        sub = s.declare_subscriber(f"raw/{run}/topology", lambda smp: arrivals.append((_tick(smp.payload.to_bytes()), time.perf_counter())))
        token = s.liveliness().declare_token(f"raw/{run}/alive/bench/0")
        base = [sys.executable, str(ROOT / "bench" / "raw_chain.py")]
        common = ["--n", str(n_agents), "--run", run, "--connect", ep, "--ticks", str(ticks)]
        try:
            for i in range(1, n_agents + 1):
                procs.append(subprocess.Popen(base + ["agent", "--id", str(i), *common]))
            for role in ("leader", "netem", "adversary"):
                procs.append(subprocess.Popen(base + [role, *common]))
            end = time.monotonic() + 300
            while time.monotonic() < end and (not arrivals or arrivals[-1][0] < ticks - 1):
                if any(p.poll() not in (None, 0) for p in procs):
                    print("raw chain: a process failed", file=sys.stderr)
                    break
                time.sleep(0.1)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
            sub.undeclare()
            token.undeclare()
    return _rate_from(arrivals, skip=min(200, ticks // 5))


def realtime_stats(rate: float, seconds: float, tmp: Path) -> dict[str, float]:
    h = Harness(tmp, "paper-case1", mode="realtime", rate=rate)
    try:
        h.start_swarm()
        h.wait_alive([f"agent/{i}" for i in range(1, 7)] + ["leader/0", "netem/0", "adversary/0"])
        h.begin_realtime()
        h.wait_until(lambda: all(h.latest(i) is not None for i in range(1, 7)), 60, "telemetry")
        time.sleep(seconds)
        # the statuses carry totals since the start: take two snapshots and difference them
        time.sleep(1.2)
        st = [h.status.get(f"agent/{i}") for i in range(1, 7)]
        st = [m for m in st if m is not None]
        out: dict[str, float] = {}
        misses = sum(m.stats.get("deadline_misses", 0) for m in st)
        ticks = sum(m.stats.get("ticks", 0) for m in st)
        out["miss_ratio"] = misses / ticks if ticks else float("nan")
        for name in ("sensor_to_controller", "neighbour"):
            for q in ("p50", "p99"):
                vals = [m.stats.get(f"{name}_{q}_ms") for m in st if f"{name}_{q}_ms" in m.stats]
                out[f"{name}_{q}"] = float(np.median(vals)) if vals else float("nan")
        n = h.status.get("netem/0")
        out["netem_miss_ratio"] = (n.stats.get("deadline_misses", 0) / max(1, n.stats.get("ticks", 1))) if n else float("nan")
        return out
    finally:
        h.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer ticks and seconds")
    p.add_argument("--sizes", default="6,12,24,48")
    p.add_argument("--rates", default="100,200,500,1000")
    p.add_argument("--skip", default="", help="comma list of sections to skip: floor,realtime,scale")
    a = p.parse_args()
    import signal

    def _stop(*_):
        raise SystemExit(1)  # unwinds the harnesses' finally blocks: no child left behind

    signal.signal(signal.SIGTERM, _stop)
    skip = set(a.skip.split(","))
    ticks = 1500 if a.quick else 4000
    secs = 4.0 if a.quick else 10.0
    tmp = Path(tempfile.mkdtemp(prefix="phalanx-bench-"))
    print(f"# Phalanx processes benchmark ({os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f})", flush=True)
    if "floor" not in skip:
        lk = lockstep_rate("paper-case1", 6, ticks, tmp)
        raw = raw_rate(6, ticks)
        print("\n## Lockstep, Case 1 (6 agents, 1 leader, netem, adversary)")
        print(f"{'path':<40} {'ticks/s':>10}")
        print(f"{'phalanx lockstep':<40} {lk:>10.0f}")
        print(f"{'raw Zenoh relay chain (no control code)':<40} {raw:>10.0f}")
        print(f"{'phalanx / raw':<40} {lk / raw:>10.2f}   (target: phalanx >= 1000 ticks/s)", flush=True)
    if "realtime" not in skip:
        print("\n## Realtime, Case 1 (medians over agents)")
        print(f"{'rate Hz':>8} {'miss ratio':>11} {'netem miss':>11} {'s→c p50 ms':>11} {'s→c p99 ms':>11} {'nbr p50 ms':>11} {'nbr p99 ms':>11}")
        for r in [float(x) for x in a.rates.split(",") if x]:
            st = realtime_stats(r, secs, tmp)
            print(f"{r:>8.0f} {st['miss_ratio']:>11.3f} {st['netem_miss_ratio']:>11.3f} {st['sensor_to_controller_p50']:>11.3f} "
                  f"{st['sensor_to_controller_p99']:>11.3f} {st['neighbour_p50']:>11.3f} {st['neighbour_p99']:>11.3f}", flush=True)
    if "scale" not in skip:
        from phalanx.core.generate import random_scenario

        print("\n## Lockstep scale (random heterogeneous swarms, phalanx.core.generate)")
        print(f"{'agents':>7} {'processes':>10} {'ticks/s':>10}")
        for n in [int(x) for x in a.sizes.split(",") if x]:
            sc = random_scenario(n, seed=1)
            f = tmp / f"swarm{n}.json"
            f.write_text(json.dumps(sc.model_dump(mode="json")))
            t = max(600, ticks // max(1, n // 6))
            rate = lockstep_rate(str(f), n, t, tmp)
            print(f"{n:>7} {n + 3:>10} {rate:>10.0f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
