"""The Foxglove views (phalanx.core.foxglove), pure: scene, events and metrics from messages,
each validated against Foxglove's published JSON Schemas; the schemas against the installed SDK;
``phalanx report`` on recordings with and without the derived channels; the committed layout."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import orjson
import pytest

from phalanx.core import foxglove as fx
from phalanx.core import mcapio, wire
from phalanx.core.scenario import load_scenario
from recorder.synth import messages_of_tick

ROOT = Path(__file__).resolve().parents[1]
RUN = "fx"
T0 = 1_700_000_000 * fx.NS
DT = 0.001
IDS = [1, 2, 3, 4, 5, 6]
VALIDATORS: dict[str, jsonschema.Draft202012Validator] = {}


def validate(out: fx.Out, tap: fx.FoxgloveTap) -> dict:
    if not VALIDATORS:
        for spec in tap.channels():
            VALIDATORS[spec.schema_name] = jsonschema.Draft202012Validator(spec.schema)
    name = {tap.topics[0]: fx.SCENE_SCHEMA, tap.topics[1]: fx.LOG_SCHEMA, tap.topics[2]: fx.METRICS_SCHEMA}[out.topic]
    obj = orjson.loads(out.data)
    VALIDATORS[name].validate(obj)
    return obj


def synthetic(ticks: int, agents=IDS, leaders=(0,)):
    for k in range(ticks):
        for suffix, m in messages_of_tick(k, DT, list(agents), list(leaders)):
            yield wire.key(RUN, *suffix.split("/")), wire.encode(m), T0 + k * 1_000_000, m


def telemetry(agent: int, tick: int, t: float, y=(0.0, 0.0)) -> wire.TelemetryMsg:
    """A resilient agent's telemetry with zero estimates: what the tap needs of a tick."""
    return wire.TelemetryMsg(
        agent=agent,
        tick=tick,
        t=t,
        method="resilient",
        y=list(y),
        yh=[0.0, 0.0],
        zeta=[0.0, 0.0],
        xhat=[],
        ya_hat=[0.0, 0.0],
        eps_hat=[],
        u=[],
    )


def feed_all(tap, items):
    outs = []
    for topic, payload, ns, _m in items:
        outs += tap.feed(topic, payload, ns)
    return outs


@pytest.fixture(scope="module")
def case1():
    return load_scenario("paper-case1")


# ---- the schemas ---------------------------------------------------------------------------


def _fields(schema: dict, out: dict[str, tuple[set[str], set[str]]]) -> None:
    if schema.get("type") == "object" and "properties" in schema and schema.get("title", "").startswith("foxglove."):
        names, required = out.setdefault(schema["title"].removeprefix("foxglove."), (set(), set()))
        names.update(schema["properties"])
        required.update(schema.get("required", []))
    for v in schema.get("properties", {}).values():
        _fields(v, out)
    if isinstance(schema.get("items"), dict):
        _fields(schema["items"], out)


@pytest.mark.parametrize("name", [fx.SCENE_SCHEMA, fx.LOG_SCHEMA])
def test_vendored_schemas_agree_with_the_installed_sdk(name):
    """The vendored JSON Schemas name the fields the foxglove-sdk's protobuf descriptors do."""
    pytest.importorskip("foxglove")
    descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
    import foxglove.messages as fm

    schema = fx.published_schema(name)
    assert schema["title"] == name
    jsonschema.Draft202012Validator.check_schema(schema)
    sdk = getattr(fm, name.removeprefix("foxglove.")).get_schema()
    assert sdk.name == name
    fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(sdk.data))
    proto = {m.name: {f.name for f in m.field} for f_ in fds.file if f_.package == "foxglove" for m in f_.message_type}
    ours: dict[str, tuple[set[str], set[str]]] = {}
    _fields(schema, ours)
    assert ours, name
    for msg, (names, required) in ours.items():
        if msg not in proto:  # a type newer than the installed SDK (Log's optional lineage): never required
            assert msg in ("LineageInfo", "InputReference", "StateReference"), msg
            continue
        assert proto[msg] <= names, msg  # every field the SDK knows ...
        assert required <= proto[msg], msg  # ... and every required one is one it knows


# ---- the scene, metrics and events of a run ------------------------------------------------


def test_scene_and_metrics_follow_the_telemetry_and_validate(case1):
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT))
    items = list(synthetic(101))
    outs = feed_all(tap, items) + tap.finish(T0 + 10**9)
    tel = {(m.agent, m.tick): m for _t, _p, _n, m in items if isinstance(m, wire.TelemetryMsg)}
    lead = {m.tick: m for _t, _p, _n, m in items if isinstance(m, wire.LeaderMsg)}
    att = {(m.agent, m.tick): m for _t, _p, _n, m in items if isinstance(m, wire.AttackMsg)}
    scenes = [o for o in outs if o.topic == fx.scene_topic(RUN)]
    rows = [o for o in outs if o.topic == fx.metrics_topic(RUN)]
    assert [o.sequence for o in scenes] == list(range(0, 101, 10))  # the sample grid: every 10 ms at dt = 1 ms
    assert [o.sequence for o in rows] == [o.sequence for o in scenes]
    for o in scenes:
        k = o.sequence
        assert o.publish_ns == round(k * DT * fx.NS)
        ents = {e["id"]: e for e in validate(o, tap)["entities"]}
        y_ref = np.array(lead[k].y)  # one leader, γ = 1
        for i in IDS:
            m = tel[(i, k)]
            c = ents[f"agent/{i}"]["spheres"][0]["pose"]["position"]
            assert abs(c["x"] - m.y[0]) <= 1e-9 and abs(c["y"] - m.y[1]) <= 1e-9 and c["z"] == 0.0
            want = np.array(m.yh) + y_ref
            d = ents[f"desired/{i}"]["spheres"][0]["pose"]["position"]
            assert abs(d["x"] - want[0]) <= 1e-9 and abs(d["y"] - want[1]) <= 1e-9
            assert len(ents[f"agent/{i}"]["spheres"]) == 2  # the synthetic attack is in force: a red halo
            assert ents[f"agent/{i}"]["spheres"][1]["color"]["r"] > 0.8
            assert str(i) in ents[f"agent/{i}"]["texts"][0]["text"]
        lc = ents["leader/0"]["cubes"][0]["pose"]["position"]
        assert (lc["x"], lc["y"]) == tuple(lead[k].y)
        if k > 0:  # (tick 0's topology comes after its telemetry here: the sample is drawn without links)
            assert len(ents["links"]["lines"][0]["points"]) == 2  # the synthetic graph's one link, 0 -> 1
            assert ents["links"]["lines"][0]["points"][1] == ents[f"agent/{1}"]["spheres"][0]["pose"]["position"]
    for o in rows:
        k = o.sequence
        row = validate(o, tap)
        e = np.array([np.array(tel[(i, k)].y) - np.array(tel[(i, k)].yh) - np.array(lead[k].y) for i in IDS])
        assert row["E"] == pytest.approx(np.sqrt(np.sum(e * e)) / len(IDS), rel=1e-12, abs=1e-15)
        for n, i in enumerate(IDS):
            assert row[f"e_{i}"] == pytest.approx(np.linalg.norm(e[n]), rel=1e-12, abs=1e-15)
            assert row[f"ya_{i}_1"] == att[(i, k)].ya[1]
            assert row[f"ya_hat_{i}_0"] == tel[(i, k)].ya_hat[0]
            assert row[f"attacked_{i}"] == 1
        assert row["estimator_error"] == pytest.approx(
            max(np.linalg.norm(np.array(tel[(i, k)].zeta) - np.array(lead[k].x)) for i in IDS), abs=1e-12
        )


def test_a_learned_shape_draws_the_same_scene(case1):
    """Without a scenario (γ = 1/M, ids heard): the same positions and the same E."""
    items = list(synthetic(51))
    known = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT))
    learned = fx.FoxgloveTap(RUN)
    a = [o for o in feed_all(known, items) + known.finish(T0) if o.topic == fx.metrics_topic(RUN)]
    b = [o for o in feed_all(learned, items) + learned.finish(T0) if o.topic == fx.metrics_topic(RUN)]
    assert [o.sequence for o in a] == [o.sequence for o in b] == list(range(0, 51, 10))
    for x, y in zip(a, b, strict=True):
        rx, ry = orjson.loads(x.data), orjson.loads(y.data)
        assert rx["E"] == pytest.approx(ry["E"], rel=1e-12)
        assert rx["followers"] == ry["followers"] == 6


def test_a_leader_behind_its_followers_is_waited_for(case1):
    """Telemetry of tick k before the leader's tick k (a loaded machine): the sample waits for that
    leader state and E is measured against it, not against an older tick of the leader."""
    items = list(synthetic(31))
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT))
    lead = {m.tick: m for _t, _p, _n, m in items if isinstance(m, wire.LeaderMsg)}
    tel = {(m.agent, m.tick): m for _t, _p, _n, m in items if isinstance(m, wire.TelemetryMsg)}
    is_leader = [isinstance(it[3], wire.LeaderMsg) for it in items]
    late = [it for it, ld in zip(items, is_leader, strict=True) if ld]
    early = [it for it, ld in zip(items, is_leader, strict=True) if not ld]
    outs = feed_all(tap, early[: len(early) // 2])  # ticks 0..~15 of the followers, leader 0 silent so far
    assert not [o for o in outs if o.topic == fx.metrics_topic(RUN)]
    outs = feed_all(tap, late[:1])  # leader tick 0 arrives: sample 0 can be drawn, 10 still waits
    assert [o.sequence for o in outs if o.topic == fx.metrics_topic(RUN)] == [0]
    outs = feed_all(tap, late[1:] + early[len(early) // 2 :]) + tap.finish(T0 + 10**9)
    rows = [orjson.loads(o.data) for o in outs if o.topic == fx.metrics_topic(RUN)]
    assert [r["tick"] for r in rows] == [10, 20, 30]
    for r in rows:
        k = r["tick"]
        e = np.array([np.array(tel[(i, k)].y) - np.array(tel[(i, k)].yh) - np.array(lead[k].y) for i in IDS])
        assert r["E"] == pytest.approx(np.sqrt(np.sum(e * e)) / len(IDS), rel=1e-12, abs=1e-15)


def test_a_missing_follower_does_not_stall_the_scene(case1):
    """A dead agent's samples are drawn without it once later samples wait (E over the others)."""
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT))
    items = [it for it in synthetic(101) if not it[0].endswith("telemetry/4")]
    assert not [o for o in feed_all(tap, items) if o.topic == fx.metrics_topic(RUN)]  # 0.1 s: still waiting
    later = wire.encode(telemetry(1, 110, 0.11))
    outs = tap.feed(wire.telemetry_key(RUN, 1), later, T0 + fx.LATE_NS + 2 * 10**8)  # agent 4: over 2 s late
    rows = [orjson.loads(o.data) for o in outs if o.topic == fx.metrics_topic(RUN)]
    assert [r["tick"] for r in rows] == list(range(0, 101, 10))
    assert all(r["followers"] == 5 and "e_4" not in r and "e_5" in r for r in rows)


def _attack(agent: int, k: int, active: list[str], ya=(0.0, 0.0)) -> tuple[str, bytes]:
    m = wire.AttackMsg(agent=agent, tick=k, t=k * DT, ya=list(ya), active=active)
    return wire.attack_key(RUN, agent), wire.encode(m)


def test_attack_start_stop_and_expiry_are_logged_with_their_parameters(case1):
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT))
    logs = []

    def feed(k, agent, active, ya=(0.0, 0.0)):
        topic, payload = _attack(agent, k, active, ya)
        logs.extend(validate(o, tap) for o in tap.feed(topic, payload, T0 + k * 10**6))

    feed(0, 2, ["scenario-1"])  # the scenario's own attack on agent 2: parameters known at once
    assert (
        "attack scenario-1 started on agent 2 at t = 0.000 s: ramp slope=[0.2, 0.4], from 0 s (scenario)"
        in logs[-1]["message"]
    )
    assert logs[-1]["level"] == fx.WARNING and logs[-1]["name"] == "adversary"
    feed(300, 5, ["a1"], (1.0, -0.5))  # by command: parameters unknown until the adversary's listing
    assert tap.wanted_attacks == {"a1"} and len(logs) == 1
    listing = {
        "now_s": 0.301,
        "attacks": [
            {
                "id": "a1",
                "agent": 5,
                "signal": {"kind": "bias", "value": [1.0, -0.5]},
                "start_s": 0.3,
                "stop_s": 0.7,
                "source": "command",
            }
        ],
    }
    logs.extend(validate(o, tap) for o in tap.attack_listing(listing, T0 + 302 * 10**6))
    assert logs[-1]["message"] == (
        "attack a1 started on agent 5 at t = 0.300 s: bias value=[1, -0.5], "
        "from 0.3 s for 0.4 s (command); y^a = [1, -0.5]"
    )
    assert logs[-1]["timestamp"] == fx.stamp(T0 + 300 * 10**6)  # stamped when it was first seen in force
    assert not tap.wanted_attacks
    feed(700, 5, [])  # gone at its stop time: expired
    assert logs[-1]["message"] == "attack a1 on agent 5 expired at t = 0.700 s after 0.400 s (its duration elapsed)"
    assert logs[-1]["level"] == fx.INFO
    feed(800, 3, ["a2"])
    feed(900, 3, [])  # gone before the listing came: logged, parameters unknown, then its stop
    assert "attack a2 started on agent 3 at t = 0.800 s: parameters unknown" in logs[-2]["message"]
    assert logs[-1]["message"] == "attack a2 on agent 3 stopped at t = 0.900 s after 0.100 s"


def _status(role, ident, k, overrun=0.0, dropped=0):
    m = wire.StatusMsg(
        role=role,
        ident=ident,
        tick=k,
        t=k * DT,
        counters={"dropped_bad": dropped},
        stats={"overrun": overrun, "window_miss_ratio": 0.25, "cpu_per_tick_ms": 1.5},
    )
    return wire.status_key(RUN, role, ident), wire.encode(m)


def _topo(k, name, mode="schedule", edges=((0, 1, 1.0),), loss=None, dropped=None):
    m = wire.TopologyMsg(
        tick=k,
        t=k * DT,
        topology=name,
        mode=mode,
        edges=[list(e) for e in edges],
        loss=loss or {},
        dropped=dropped or {},
    )
    return wire.topology_key(RUN), wire.encode(m)


def test_network_process_and_overrun_events(case1):
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT))
    got = []

    def feed(topic_payload, k):
        got.extend(validate(o, tap) for o in tap.feed(*topic_payload, T0 + k * 10**6))

    feed(_topo(0, "G1"), 0)
    feed(_topo(1, "G1"), 1)  # no change: nothing
    feed(_topo(1900, "G2"), 1900)
    feed(_topo(2000, "G3", mode="forced", edges=()), 2000)
    feed(_topo(2100, "G1", mode="partition"), 2100)
    feed(_topo(2200, "G1"), 2200)
    feed(_topo(2300, "G1", loss={"1->2": 0.2}), 2300)
    feed(_status("agent", 3, 100), 100)
    feed(_status("agent", 3, 200, overrun=1.0), 200)
    feed(_status("agent", 3, 300, overrun=1.0, dropped=4), 300)
    feed(_status("agent", 3, 400), 400)
    msgs = [(g["level"], g["name"], g["message"]) for g in got]
    assert msgs == [
        (fx.INFO, "netem", "topology G1 (schedule, 1 active links) at t = 0.000 s"),
        (fx.INFO, "netem", "topology G1 -> G2 (schedule, 1 active links) at t = 1.900 s"),
        (fx.WARNING, "netem", "topology forced to G3 (0 active links) at t = 2.000 s"),
        (fx.WARNING, "netem", "network partitioned: 1 links of G1 left active at t = 2.100 s"),
        (fx.INFO, "netem", "partition healed: schedule resumed with G1 (1 active links) at t = 2.200 s"),
        (fx.WARNING, "netem", "link loss set: 1->2 p=0.2 at t = 2.300 s"),
        (
            fx.WARNING,
            "agent 3",
            "agent 3 overrun at t = 0.200 s: 25 % of deadlines missed in the last window, 1.50 ms CPU per tick",
        ),
        (fx.WARNING, "agent 3", "agent 3 dropped 4 bad messages (4 in all)"),
        (fx.INFO, "agent 3", "agent 3 keeps its rate again at t = 0.400 s"),
    ]
    alive = wire.alive_key(RUN, "agent", 3)
    got = [validate(o, tap) for o in tap.liveliness(alive, True, T0)]
    got += [validate(o, tap) for o in tap.liveliness(alive, False, T0 + 1)]  # no final message: killed
    tap.feed(wire.published_key(RUN, "agent", 3), b'{"kind": "published", "role": "agent", "ident": 3}', T0 + 2)
    got += [validate(o, tap) for o in tap.liveliness(alive, True, T0 + 3)]
    tap.feed(wire.published_key(RUN, "agent", 3), b'{"kind": "published", "role": "agent", "ident": 3}', T0 + 4)
    got += [validate(o, tap) for o in tap.liveliness(alive, False, T0 + 5)]
    assert [(g["level"], g["message"]) for g in got] == [
        (fx.INFO, "agent 3 joined"),
        (fx.ERROR, "agent 3 left without its final message (killed or lost)"),
        (fx.INFO, "agent 3 joined"),
        (fx.INFO, "agent 3 left"),
    ]


def test_bad_messages_are_logged_at_most_once_a_second_per_key(case1):
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT))
    key = wire.telemetry_key(RUN, 2)
    out = []
    for n, payload in enumerate([b"\xff garbage", b'{"kind": "telemetry"}', b"[1, 2]", b'{"nan": NaN}']):
        out += tap.feed(key, payload, T0 + n * 100_000_000)  # within one second
    out += tap.feed(key, b"{}", T0 + 1_500_000_000)
    out += tap.feed(
        wire.telemetry_key(RUN, 9),
        wire.encode(telemetry(9, 0, 0.0)),
        T0,
    )
    logs = [validate(o, tap)["message"] for o in out]
    assert len(logs) == 3, logs
    assert logs[0].startswith(f"dropped a bad message on {key}: not JSON")
    assert logs[1].endswith("(+3 more since the last report)")
    assert "agent 9 is not a follower" in logs[2]
    assert tap.samples == 0


def test_several_leaders_draw_their_hull():
    sc = load_scenario("paper-case2")
    lids = sc.leader_ids
    assert len(lids) >= 3
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(sc, dt=DT))
    corners = {lids[0]: [0.0, 0.0], lids[1]: [4.0, 0.0], lids[2]: [0.0, 3.0]}
    for k in lids:
        m = wire.LeaderMsg(leader=k, tick=0, t=0.0, x=[0.0, 0.0], y=corners[k])
        tap.feed(wire.leader_key(RUN, k), wire.encode(m), T0)
    outs = []
    for i in sc.follower_ids:
        m = telemetry(i, 0, 0.0, y=(1.0, 1.0))
        outs += tap.feed(wire.telemetry_key(RUN, i), wire.encode(m), T0)
    scene = validate(next(o for o in outs if o.topic == fx.scene_topic(RUN)), tap)
    hull = next(e for e in scene["entities"] if e["id"] == "hull")
    loop = hull["lines"][0]
    assert loop["type"] == 1  # LINE_LOOP
    assert {(p["x"], p["y"]) for p in loop["points"]} == {(0.0, 0.0), (4.0, 0.0), (0.0, 3.0)}
    ref = hull["cubes"][0]["pose"]["position"]
    g = sc.gammas()
    want = sum(g[n] * np.array(corners[k]) for n, k in enumerate(lids))
    assert (ref["x"], ref["y"]) == pytest.approx(tuple(want), abs=1e-12)


def test_outputs_map_to_three_dimensions():
    assert fx.vec3([2.0]) == {"x": 2.0, "y": 0.0, "z": 0.0}
    assert fx.vec3([1.0, 2.0]) == {"x": 1.0, "y": 2.0, "z": 0.0}
    assert fx.vec3([1.0, 2.0, 3.0, 4.0]) == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert fx.convex_hull([(0, 0), (2, 0), (1, 1), (2, 2), (0, 2), (1, 0)]) == [(0, 0), (2, 0), (2, 2), (0, 2)]


# ---- recordings: report before and after, and the layout ----------------------------------


def _write_recording(path: Path, case1, *, derived: bool) -> None:
    w = mcapio.RecordingWriter(path)
    w.metadata(mcapio.META_RECORDING, {"run": RUN, "duration_s": repr(0.1)})
    w.attach(mcapio.ATT_SCENARIO, orjson.dumps(case1.model_dump(mode="json")), T0)
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1, dt=DT)) if derived else None
    if tap is not None:
        for spec in tap.channels():
            w.declare(spec.topic, spec.schema_name, spec.schema)
    for topic, payload, ns, _m in synthetic(101):
        w.write(topic, payload, ns)
        for o in tap.feed(topic, payload, ns) if tap is not None else []:
            w.write_derived(o.topic, o.data, o.log_ns, o.publish_ns, o.sequence)
    w.finish()


def test_a_recording_holds_its_scenario_as_written_and_the_runs_grid_in_its_metadata(tmp_path, case1):
    """phalanx up --rate 20 --record: the recorder attaches the scenario unchanged (its dt 0.001)
    and says the run's dt and sample period in the file's metadata; the bridge's view of the file
    (and the report) take the run's grid from there."""
    from bridge.logic import shape_for

    def recording(name: str, meta: dict[str, str]) -> str:
        path = tmp_path / name
        w = mcapio.RecordingWriter(path)
        w.metadata(mcapio.META_RECORDING, {"run": RUN, **meta})
        w.attach(mcapio.ATT_SCENARIO, orjson.dumps(case1.model_dump(mode="json")), T0)
        w.finish()
        return str(path)

    at20 = recording("at20.mcap", {"dt": repr(0.05), "sample_s": repr(0.05), "duration_s": ""})
    rec = mcapio.open_recording(at20)
    assert (rec.timing_given("dt"), rec.timing_given("sample_s"), rec.timing_given("duration_s")) == (0.05, 0.05, None)
    assert rec.scenario_dict()["timing"]["dt"] == case1.timing.dt  # not rewritten with the run's step
    shape = shape_for(at20, None)
    assert (shape.dt, shape.sample_s) == (0.05, 0.05)
    assert shape_for(at20, 0.1).sample_s == 0.1  # the bridge's --sample wins
    own = shape_for(recording("own.mcap", {"dt": "", "sample_s": ""}), None)  # nothing overridden
    assert (own.dt, own.sample_s) == (case1.timing.dt, case1.timing.sample_s)


def test_report_reads_recordings_made_before_and_after_the_derived_channels(tmp_path, case1):
    old, new = tmp_path / "old.mcap", tmp_path / "new.mcap"
    _write_recording(old, case1, derived=False)
    _write_recording(new, case1, derived=True)
    r_old, r_new = mcapio.open_recording(old), mcapio.open_recording(new)
    assert not any(mcapio.is_derived(t) for t in r_old.channels)
    derived = {t for t in r_new.channels if mcapio.is_derived(t)}
    assert derived == {fx.scene_topic(RUN), fx.events_topic(RUN), fx.metrics_topic(RUN)}
    assert r_new.counts == r_old.counts  # the per-key counts are the received keys only
    assert int(r_new.metadata[mcapio.META_DERIVED][fx.scene_topic(RUN)]) == 11
    assert sum(1 for _ in r_new.messages()) == sum(1 for _ in r_old.messages())
    assert {m.topic for m in r_new.messages(derived=True)} >= derived
    schemas = {r_new.channels[t].schema_id: t for t in derived}
    assert {r_new.schemas[sid].name for sid in schemas} == {fx.SCENE_SCHEMA, fx.LOG_SCHEMA, fx.METRICS_SCHEMA}
    assert all(r_new.schemas[sid].encoding == "jsonschema" for sid in schemas)
    assert all(r_new.channels[t].message_encoding == "json" for t in derived)
    outs = {}
    for name, path in (("old", old), ("new", new)):
        js = tmp_path / f"{name}.json"
        r = subprocess.run(
            [sys.executable, "-m", "phalanx", "report", str(path), "--json", str(js)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        outs[name] = json.loads(js.read_text())
    assert outs["old"] == outs["new"]
    assert len(outs["old"]["times"]) == 11
    fixed = tmp_path / "fixed.mcap"  # phalanx recover keeps the derived channels and counts them apart
    res = mcapio.salvage(new, fixed)
    got = mcapio.open_recording(fixed)
    assert res.counts == r_new.counts == got.counts
    assert got.metadata[mcapio.META_DERIVED] == r_new.metadata[mcapio.META_DERIVED]
    assert sum(1 for m in got.messages(derived=True) if mcapio.is_derived(m.topic)) == sum(
        int(v) for v in r_new.metadata[mcapio.META_DERIVED].values()
    )


def test_the_committed_layout_is_current_and_names_real_fields(case1):
    committed = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    assert committed == fx.layout(wire.DEFAULT_RUN, case1.follower_ids)
    props = fx.metrics_schema(fx.Shape.of(case1), p=2)["properties"]
    paths = [p["value"] for c in committed["configById"].values() for p in c.get("paths", [])]
    assert paths and all(p.startswith(fx.metrics_topic(wire.DEFAULT_RUN) + ".") for p in paths)
    assert all(p.split(".", 1)[1] in props for p in paths)
    cfg = committed["configById"]
    assert cfg["RosOut!events"]["topicToRender"] == fx.events_topic(wire.DEFAULT_RUN)
    assert fx.scene_topic(wire.DEFAULT_RUN) in cfg["3D!phalanx"]["topics"]


def test_the_front_door_renames_only_a_legacy_handshake():
    from bridge.logic import LEGACY_PROTOCOL, SDK_PROTOCOL, rewrite_request, rewrite_response

    head = b"GET / HTTP/1.1\r\nHost: h\r\nsec-websocket-protocol: foxglove.websocket.v1\r\nX: y\r\n\r\n"
    new, legacy = rewrite_request(head)
    assert legacy and new == head.replace(
        b"sec-websocket-protocol: " + LEGACY_PROTOCOL.encode(), b"Sec-WebSocket-Protocol: " + SDK_PROTOCOL.encode()
    )
    both = b"GET / HTTP/1.1\r\nSec-WebSocket-Protocol: foxglove.websocket.v1, foxglove.sdk.v1\r\n\r\n"
    assert rewrite_request(both) == (both, False)  # a client that knows the new name is left alone
    assert rewrite_request(b"\x00\xff junk\r\n\r\n") == (b"\x00\xff junk\r\n\r\n", False)
    answer = b"HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
    assert rewrite_response(answer) == (
        b"HTTP/1.1 101 Switching Protocols\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n"
    )


def test_up_with_foxglove_starts_one_bridge_from_its_settings_model(tmp_path, monkeypatch):
    import argparse

    from phalanx.cli import up
    from phalanx.shell.settings import FoxgloveSettings, UpSettings, add_arguments

    for k in list(__import__("os").environ):
        if k.startswith("PHALANX_"):
            monkeypatch.delenv(k)
    plan = up.plan(
        UpSettings.build(scenario="paper-case1", run="r9", foxglove=True, foxglove_port=0, dashboard=False), tmp_path
    )
    bridges = [c for c in plan.children if c.role == "foxglove"]
    assert len(bridges) == 1 and bridges[0].argv[1:3] == ["-m", "bridge"]
    p = argparse.ArgumentParser()
    add_arguments(p, FoxgloveSettings)
    fox = FoxgloveSettings.from_args(p.parse_args(bridges[0].argv[3:]))
    assert (fox.run, fox.foxglove_port, fox.foxglove_host, fox.scenario) == ("r9", 0, "127.0.0.1", "paper-case1")
    assert fox.zenoh_connect == plan.seed_ep
    assert not [
        c
        for c in up.plan(UpSettings.build(scenario="paper-case1", dashboard=False), tmp_path).children
        if c.role == "foxglove"
    ]


def test_a_fault_is_one_event():
    """phalanx up's FaultMsg (faults injected by command, processes that died) becomes one Log event."""
    tap = fx.FoxgloveTap("r")
    msg = wire.FaultMsg(id="f1", op="kill", target="agent/3", t=2.5, state="applied", duration_s=2.0)
    outs = tap.feed(wire.fault_key("r"), wire.encode(msg), 10**18)
    assert len(outs) == 1 and tap.events == 1
    entry = orjson.loads(outs[0].data)
    assert entry["message"] == "fault f1: kill agent/3 applied for 2 s at t = 2.500 s"
    assert entry["level"] == fx.WARNING and entry["name"] == "phalanx up"


def test_detector_alarms_are_events_at_most_one_per_agent_per_second(case1):
    """An agent's first alarm is logged at once, later ones at most once per second of run time
    (with the count in between), from the alarm ticks its telemetry lists (issue 20, item 5)."""
    tap = fx.FoxgloveTap(RUN, fx.Shape.of(case1))
    logs = []
    for k, alarms in ((10, [3, 7]), (20, [15]), (1200, [1100]), (1210, [1201])):
        m = telemetry(2, k, k * DT).model_copy(
            update={
                "detector": "chi2",
                "statistic": 31.5,
                "alarm": True,
                "threshold": 13.8,
                "alarms": k,
                "alarm_ticks": alarms,
            }
        )
        for out in tap.feed(wire.telemetry_key(RUN, 2), wire.encode(m), T0 + k * 1_000_000):
            if out.topic == tap.topics[1]:
                logs.append(validate(out, tap))
    assert [entry["level"] for entry in logs] == [fx.WARNING, fx.WARNING]
    assert "chi2 first alarm on agent 2's innovation at t = 0.003 s (statistic 31.5 > 13.8" in logs[0]["message"]
    assert "alarm on agent 2's innovation at t = 1.100 s" in logs[1]["message"] and "2 more since" in logs[1]["message"]
    assert logs[0]["name"] == "agent 2"
