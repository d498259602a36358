"""The Rust raw chain (native/rawchain) speaks the Python one's protocol (bench/raw_chain.py).

Real mixed chains over loopback: Rust agents with a Python netem, adversary and leader, and Python
agents with a Rust netem, adversary and leader (and an all-Rust chain), 2 agents, 200 lockstep
ticks. Judged by behaviour only: netem's topology reaches the last tick, every agent's telemetry
does too, the agents, the leader and netem exit 0 by themselves and the adversary exits 0 on
SIGTERM. This is what proves that the `zenoh` crate and zenoh-python interoperate, with the same
keys, payloads and start barrier. Skipped when the binary is not built (scripts/setup.sh --native).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import orjson
import pytest
import zenoh
from procs import ROOT, free_port, narrator

pytestmark = pytest.mark.processes

say, skip = narrator("native rawchain", __name__)


def _bench():
    """bench/bench_processes.py as a module: its rawchain_binary() is the one place that finds
    the built binary."""
    spec = importlib.util.spec_from_file_location("bench_processes", ROOT / "bench" / "bench_processes.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BINARY = _bench().rawchain_binary()
if BINARY is None:
    skip("the Rust raw chain (native/rawchain) is not built: run scripts/setup.sh --native")

N_AGENTS = 2
TICKS = 200


def _command(impl: str, role: str, common: list[str], path: str) -> list[str]:
    if impl == "rust":
        return [str(BINARY), role, *common]
    return [sys.executable, str(ROOT / "bench" / "raw_chain.py"), role, *common, "--path", path]


def _tail(log: Path) -> str:
    return log.read_text(errors="replace")[-2000:] if log.exists() else "(no log)"


def run_chain(tmp_path: Path, impls: dict[str, str], path: str = "direct") -> None:
    """Run one chain with ``impls[role]`` ("rust" or "python") for agent, netem, adversary and
    leader, as bench_processes.raw_chain() does, and check that it completes."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    run = "n" + uuid.uuid4().hex[:8]
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("open/return_conditions/declares", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([ep]))
    lock = threading.Lock()
    topology: list[int] = []
    telemetry: dict[int, int] = {}

    def on_topology(smp: zenoh.Sample) -> None:
        with lock:
            topology.append(int(orjson.loads(smp.payload.to_bytes())["tick"]))

    def on_telemetry(smp: zenoh.Sample) -> None:
        m = orjson.loads(smp.payload.to_bytes())
        with lock:
            telemetry[int(m["agent"])] = max(telemetry.get(int(m["agent"]), -1), int(m["tick"]))

    common = ["--n", str(N_AGENTS), "--run", run, "--connect", ep, "--ticks", str(TICKS)]
    roles = [(f"agent/{i}", "agent", ["--id", str(i)]) for i in range(1, N_AGENTS + 1)]
    roles += [("leader/0", "leader", []), ("netem/0", "netem", []), ("adversary/0", "adversary", [])]
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    with zenoh.open(cfg) as s:
        subs = [
            s.declare_subscriber(f"raw/{run}/topology", on_topology),
            s.declare_subscriber(f"raw/{run}/telemetry/*", on_telemetry),
        ]
        token = s.liveliness().declare_token(f"raw/{run}/alive/bench/0")  # netem waits for it
        try:
            for name, role, extra in roles:
                logs[name] = tmp_path / f"{name.replace('/', '-')}.log"
                with logs[name].open("wb") as out:
                    cmd = _command(impls[role], role, common + extra, path)
                    procs[name] = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
            say(f"started {', '.join(f'{n} ({impls[r]})' for n, r, _ in roles)}")
            # the agents, the leader and netem end by themselves after the last tick
            finite = [n for n in procs if n != "adversary/0"]
            end = time.monotonic() + 120
            while time.monotonic() < end and any(procs[n].poll() is None for n in finite):
                failed = {n: p.returncode for n, p in procs.items() if p.poll() not in (None, 0)}
                assert not failed, f"exited early: {failed}\n" + "\n".join(
                    f"--- {n}:\n{_tail(logs[n])}" for n in failed
                )
                time.sleep(0.1)
            running = [n for n in finite if procs[n].poll() is None]
            assert not running, f"still running after 120 s: {running}; topology reached {max(topology, default=-1)}"
            procs["adversary/0"].terminate()  # it relays until stopped, as in the bench
            procs["adversary/0"].wait(30)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
            for sub in subs:
                sub.undeclare()
            token.undeclare()
    rcs = {n: p.returncode for n, p in procs.items()}
    assert all(rc == 0 for rc in rcs.values()), f"exit codes {rcs}\n" + "\n".join(
        f"--- {n}:\n{_tail(logs[n])}" for n, rc in rcs.items() if rc != 0
    )
    with lock:
        assert max(topology, default=-1) == TICKS - 1, f"netem's topology reached {max(topology, default=-1)}"
        assert sorted(set(topology)) == list(range(TICKS)), "netem delivered every tick once, in order"
        assert telemetry == {i: TICKS - 1 for i in range(1, N_AGENTS + 1)}, f"agents' last telemetry: {telemetry}"
    say(f"{impls}: {TICKS} ticks, every process exited 0")


def test_rust_agents_with_python_relays(tmp_path):
    run_chain(tmp_path, {"agent": "rust", "netem": "python", "adversary": "python", "leader": "python"})


@pytest.mark.parametrize("path", ["direct", "fifo"])
def test_python_agents_with_rust_relays(tmp_path, path):
    # fifo: the Python agent's one wildcard subscription (remote origin only) over Rust relays
    run_chain(tmp_path, {"agent": "python", "netem": "rust", "adversary": "rust", "leader": "rust"}, path)


def test_rust_chain_alone(tmp_path):
    run_chain(tmp_path, {"agent": "rust", "netem": "rust", "adversary": "rust", "leader": "rust"})


def test_bad_command_line_exits_2_naming_the_error():
    r = subprocess.run([str(BINARY), "router", "--n", "1"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "invalid value 'router'" in r.stderr, r.stderr
