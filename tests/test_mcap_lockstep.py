"""A real lockstep swarm recorded with ``phalanx up --record``: the file holds every tick of every
stream, passes an independent reader's checks, and ``phalanx report`` on it reproduces the live
run's ``--json`` exactly (the ``run`` block, which describes the processes, exists only live)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import jsonschema
import orjson
import pytest
from mcap.reader import make_reader

from phalanx.core import mcapio
from phalanx.core.scenario import load_scenario

pytestmark = [pytest.mark.processes, pytest.mark.slow, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PHALANX_ZENOH_CONNECT": "", "PHALANX_ZENOH_LISTEN": ""}
DURATION = 0.3
DT = 0.001
SAMPLE = 0.01  # the preset's timing.sample_s


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    pytest.importorskip("phalanx.cli.up")
    tmp = tmp_path_factory.mktemp("lockstep")
    rec, live = tmp / "run.mcap", tmp / "live.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            "paper-case1",
            "--mode",
            "lockstep",
            "--duration",
            str(DURATION),
            "--record",
            str(rec),
            "--json",
            str(live),
            "--no-dashboard",
            "--quiet",
            "--run",
            "lockstep-rec",
        ],
        env=ENV,
        cwd=tmp,
        capture_output=True,
        text=True,
        timeout=500,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return tmp, rec, live


def test_every_tick_of_every_stream_is_recorded(lockstep_run):
    _, path, _ = lockstep_run
    rec = mcapio.open_recording(path)
    n = int(round(DURATION / DT))
    ticks: dict[str, set[int]] = defaultdict(set)
    for m in rec.messages():
        if not m.topic.endswith("/alive"):
            ticks[m.topic].add(m.sequence)
    kinds = defaultdict(list)
    for topic in ticks:
        kinds[topic.split("/")[2]].append(topic)
    for kind in ("sensor", "measured", "estimate", "attack", "telemetry", "net"):
        assert len(kinds[kind]) == 6, kind
    for topic in [*kinds["sensor"], *kinds["measured"], *kinds["estimate"], *kinds["leader"]]:
        assert set(range(n + 1)) <= ticks[topic], topic  # (lockstep resends may repeat a tick)
    every = int(round(SAMPLE / DT))
    grid = set(range(0, n + 1, every)) | {n}
    for topic in [*kinds["attack"], *kinds["telemetry"]]:
        # telemetry and the attack truth go out on the sample grid (phalanx.shell.context.SwarmContext.every)
        assert grid <= ticks[topic], (topic, sorted(grid - ticks[topic])[:5])
        assert ticks[topic] == grid, (topic, sorted(ticks[topic] - grid)[:5])
    for topic in [*kinds["net"], *kinds["netem"]]:
        assert set(range(n)) <= ticks[topic], topic
    assert rec.counts == {t: c for t, c in rec.counts.items() if c > 0}
    assert sum(rec.counts.values()) == sum(1 for m in rec.messages() if not m.topic.endswith("/alive"))
    # the scenario is attached as written; the run's --duration is the recording's own metadata
    assert rec.timing_given("duration_s") == DURATION
    assert rec.scenario_dict()["timing"] == load_scenario("paper-case1").timing.model_dump(mode="json")
    assert rec.timing_given("dt") is None  # lockstep at the scenario's dt: nothing overridden
    assert rec.design_json() is None or rec.design_json()["scenario"] == "paper-case1"


def test_per_key_counts_equal_what_every_process_says_it_published(lockstep_run):
    """Every process's last message (published/<role>/<id>) carries its per-key put counts; the
    recording holds exactly that many messages on each key (lockstep resends included)."""
    _, path, _ = lockstep_run
    rec = mcapio.open_recording(path)
    said: dict[str, int] = defaultdict(int)
    speakers = set()
    for m in rec.messages():
        if m.topic.split("/")[2] == "published":
            msg = orjson.loads(m.data)
            speakers.add((msg["role"], msg["ident"]))
            for key, c in msg["counts"].items():
                said[key] += c
    assert speakers == {("agent", i) for i in range(1, 7)} | {("leader", 0), ("netem", 0), ("adversary", 0)}
    recorded = {t: c for t, c in rec.counts.items() if t.split("/")[2] not in ("alive", "status") or t in said}
    assert recorded == dict(said)


def test_the_file_passes_an_independent_reader_with_schemas(lockstep_run):
    _, path, _ = lockstep_run
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        validators = {sid: jsonschema.Draft202012Validator(orjson.loads(s.data)) for sid, s in summary.schemas.items()}
        n = 0
        for _schema, channel, message in reader.iter_messages():
            validators[channel.schema_id].validate(orjson.loads(message.data))
            n += 1
    assert n == summary.statistics.message_count


def test_report_reproduces_the_live_json_exactly(lockstep_run):
    tmp, path, live = lockstep_run
    out = tmp / "r.json"
    r = subprocess.run(
        [sys.executable, "-m", "phalanx", "report", str(path), "--out", str(tmp / "figs"), "--json", str(out)],
        env=ENV,
        cwd=tmp,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    live_json = json.loads(live.read_text())
    live_json.pop("run")
    assert json.loads(out.read_text()) == live_json
    assert any((tmp / "figs").glob("*.png"))
