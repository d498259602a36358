"""The protocol as files (docs/protocol/, `phalanx protocol --out`) is current, its policy table
is the policy's own decisions, and a process of another protocol version is refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from phalanx.core import wire
from phalanx.core.policy import InputPolicy, PolicyConfig
from phalanx.core.protocol import protocol_files

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))


def test_the_committed_protocol_files_are_current(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "phalanx", "protocol", "--out", str(tmp_path)], capture_output=True, text=True, env=ENV
    )
    assert r.returncode == 0, r.stderr
    want = protocol_files()
    got = {str(p.relative_to(tmp_path)): p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert got == want
    committed = {
        str(p.relative_to(ROOT / "docs/protocol")): p.read_bytes()
        for p in (ROOT / "docs/protocol").rglob("*")
        if p.is_file()
    }
    assert committed == want, "run: phalanx protocol --out docs/protocol"
    keys = json.loads(want["keys.json"])
    assert {"phalanx/<run>/sensor/<i>", "phalanx/<run>/net/<i>", "phalanx/<run>/alive/<role>/<id>"} <= {
        k["key"] for k in keys
    }
    assert json.loads(want["version.json"])["protocol"] == wire.PROTOCOL_VERSION
    assert set(json.loads(want["schemas/StatusMsg.json"])["properties"]) >= {"protocol", "stats", "tick"}


def test_the_policy_table_replays_on_the_policy():
    """Replaying policy_cases.json on phalanx.core.policy gives every recorded decision (what a
    re-implementation's tests do), and the table exercises every source and both acceptances."""
    table = json.loads(protocol_files()["policy_cases.json"])
    sources, accepted = set(), set()
    for case in table["cases"]:
        c = case["config"]
        pol = InputPolicy(
            PolicyConfig(c["dt"], c["sensor_hold_s"], c["net_hold_s"], c["stale_ticks"], c["hold_innovation"]),
            start_s=c["start_s"],
        )
        for ev in case["events"]:
            if "measured" in ev:
                tick, yc, at = ev["measured"]
                assert pol.measured(tick, np.array(yc), at) == ev["accepted"]
                accepted.add(ev["accepted"])
            elif "delivered" in ev:
                tick, at = ev["delivered"]
                assert pol.delivered(tick, tick, at) == ev["accepted"]
            elif "complete" in ev:
                assert pol.complete(ev["complete"]) == ev["expect"]
            else:
                k, now, y_pred, y_raw, alive = ev["inputs"]
                inp = pol.inputs(k, now, np.array(y_pred), np.array(y_raw), alive)
                assert inp.yc.tolist() == ev["expect"]["yc"] and inp.source == ev["expect"]["source"]
                assert inp.delivery == ev["expect"]["delivery"]
                sources.add(inp.source)
        assert dict(sorted(pol.counters.items())) == case["counters"]
    assert sources == {"measured", "held", "predict", "raw"} and accepted == {True, False}


@pytest.mark.processes
@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    "epoch, line",
    [
        (
            {"rate_hz": 20.0, "dt": 0.05, "protocol": 99},
            "the epoch's sender (up) speaks protocol version 99; this swarm speaks version 2: refused (docs/protocol.md)",
        ),
        (
            {"rate_hz": 50.0, "dt": 0.02},
            "the epoch from `phalanx up` is for a run at 50 Hz (dt = 0.02 s) but this process ticks at 20 Hz "
            "(dt = 0.05 s): give every process the same --rate",
        ),
    ],
    ids=["another-version", "another-rate"],
)
def test_an_epoch_the_process_cannot_tick_by_is_refused(epoch, line):
    """A leader at --rate 20 handed an epoch by an `up` of version 99, or one for a run at 50 Hz,
    exits 2 with one line naming both (a swarm ticking at two rates would compute nonsense)."""
    import zenoh
    from procs import free_port

    port = free_port()
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    run = f"proto{os.getpid()}"
    with zenoh.open(cfg) as s:
        pub = s.declare_publisher(wire.epoch_key(run))
        p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "leader",
                "paper-case1",
                "--id",
                "0",
                "--run",
                run,
                "--mode",
                "realtime",
                "--rate",
                "20",
                "--connect",
                f"tcp/127.0.0.1:{port}",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
        )
        try:
            msg = wire.EpochMsg(epoch=time.time() + 1.0, **epoch)
            end = time.monotonic() + 120
            while p.poll() is None and time.monotonic() < end:
                pub.put(wire.encode(msg))
                time.sleep(0.2)
            _, err = p.communicate(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
    assert p.returncode == 2, err
    assert err.strip().splitlines()[-1] == f"phalanx: error: {line}", err


def test_phalanx_up_refuses_a_process_of_another_version():
    """phalanx up reads every process's status: one of another version is named in one line."""
    from types import SimpleNamespace

    from phalanx.cli.up import Collector, Supervisor

    col = Collector()
    col.latest_status["a"] = wire.encode(wire.StatusMsg(role="agent", ident=1))
    sup = SimpleNamespace(collector=col)
    assert Supervisor.refused(sup) is None  # type: ignore[arg-type]
    col.latest_status["b"] = wire.encode(wire.StatusMsg(role="agent", ident=3, protocol=1))
    assert Supervisor.refused(sup) == (  # type: ignore[arg-type]
        "agent/3 speaks protocol version 1; this swarm speaks version 2: refused (docs/protocol.md)"
    )
