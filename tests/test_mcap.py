"""The MCAP layer without Zenoh: writing, independent reading, salvage, the sensor series of the
replay attack, the report's equality with phalanx.core.telemetry, and the replay player's control."""

from __future__ import annotations

import argparse
import io
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from phalanx.core import mcapio, wire
from phalanx.core.scenario import load_scenario
from phalanx.core.telemetry import results_from_messages
from recorder import recover, replay, report
from recorder.synth import messages_of_tick

RUN = "rec-test"
T0_NS = 1_790_000_000_000_000_000  # an epoch time in 2026


def synth_recording(
    path: Path, ticks: int = 300, dt: float = 0.001, *, scenario: bool = True, flush_every: int | None = None
) -> dict[str, int]:
    """Write a synthetic run like the recorder does; returns the per-key counts written."""
    w = mcapio.RecordingWriter(path, chunk_size=64 * 1024)
    w.metadata(mcapio.META_RECORDING, {"run": RUN, "version": "test"})
    if scenario:
        sc = load_scenario("paper-case1")
        w.attach(mcapio.ATT_SCENARIO, orjson.dumps(sc.model_dump(mode="json")), T0_NS)
    w.write_liveliness(RUN, wire.alive_key(RUN, "agent", 1), True, T0_NS)
    n = 0
    for k in range(ticks):
        for suffix, msg in messages_of_tick(k, dt, [1, 2, 3, 4, 5, 6], [0]):
            w.write(wire.key(RUN, suffix), wire.encode(msg), T0_NS + k * 1_000_000 + n)
            n += 1
        if flush_every and k % flush_every == flush_every - 1:
            w.flush()
    counts = dict(w.counts)
    w.finish({"note": "synthetic"})
    return counts


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, dict[str, int]]:
    p = tmp_path_factory.mktemp("mcap") / "run.mcap"
    return p, synth_recording(p)


# --------------------------------------------------------------------------------------------
# Writing and independent reading


def test_independent_reader_validates_every_message_against_its_schema(recording):
    path, counts = recording
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == sum(counts.values()) + 1  # + the liveliness change
        validators = {}
        for sid, s in summary.schemas.items():
            doc = orjson.loads(s.data)
            jsonschema.Draft202012Validator.check_schema(doc)
            validators[sid] = jsonschema.Draft202012Validator(doc)
            assert s.encoding == "jsonschema"
        seen = 0
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            doc = orjson.loads(message.data)
            validators[channel.schema_id].validate(doc)
            assert schema is not None and doc.get("kind", "liveliness") in schema.name.lower()
            seen += 1
        assert seen == summary.statistics.message_count


def test_channel_per_key_schema_named_after_model_and_stamps(recording):
    path, counts = recording
    rec = mcapio.open_recording(path)
    assert set(rec.channels) == set(counts) | {mcapio.alive_topic(RUN)}
    for topic, ch in rec.channels.items():
        model = wire.model_for_key(topic)
        name = rec.schemas[ch.schema_id].name
        assert name == (model.__name__ if model else "Liveliness")
        assert json.loads(rec.schemas[ch.schema_id].data) == (wire.json_schema(model) if model else mcapio.ALIVE_SCHEMA)
    last = 0
    for m in rec.messages():
        assert m.log_time_ns >= last
        last = m.log_time_ns
        if m.topic.endswith("/alive"):
            continue
        doc = orjson.loads(m.data)
        assert m.publish_time_ns == round(doc["t"] * 1e9)
        assert m.sequence == doc["tick"]
    assert rec.counts == counts  # the counts metadata
    assert rec.run == RUN
    assert rec.scenario_dict()["name"] == "paper-case1"


def test_payload_bytes_are_written_as_received(tmp_path):
    raw = b'{"kind":"sensor","agent":1,"tick":7,"t":0.007,"y":[1.0,  2.0]}'  # odd spacing kept
    w = mcapio.RecordingWriter(tmp_path / "a.mcap")
    w.write(wire.sensor_key(RUN, 1), raw, T0_NS)
    w.write(wire.key(RUN, "custom", "x"), b"not json", T0_NS - 5)  # earlier receive time, foreign kind
    w.finish()
    msgs = list(mcapio.open_recording(tmp_path / "a.mcap").messages())
    assert msgs[0].data == raw and msgs[0].sequence == 7 and msgs[0].publish_time_ns == 7_000_000
    assert msgs[1].data == b"not json" and msgs[1].log_time_ns == T0_NS  # forced monotonic
    assert (msgs[1].publish_time_ns, msgs[1].sequence) == (0, 0)


def test_ctl_and_alive_keys_are_not_data():
    assert not mcapio.is_recorded_key(wire.control_key(RUN, "netem"))
    assert not mcapio.is_recorded_key(wire.alive_key(RUN, "agent", 1))
    assert mcapio.is_recorded_key(wire.telemetry_key(RUN, 1))


def test_open_recording_errors_name_the_file(tmp_path):
    with pytest.raises(mcapio.RecordingError, match="cannot open"):
        mcapio.open_recording(tmp_path / "missing.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(mcapio.RecordingError, match=r"bad\.mcap: not a readable MCAP file"):
        mcapio.open_recording(bad)


# --------------------------------------------------------------------------------------------
# Salvage (phalanx recover)


def test_salvage_of_every_truncation_is_readable_and_a_prefix(tmp_path):
    src = tmp_path / "full.mcap"
    counts = synth_recording(src, ticks=200, flush_every=20)
    data = src.read_bytes()
    total = sum(counts.values())
    full_order = [(m.topic, m.data) for m in mcapio.open_recording(src).messages() if not m.topic.endswith("/alive")]
    previous = -1
    for frac in (0.05, 0.2, 0.5, 0.8, 0.97, 1.0):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        out = tmp_path / f"rec{frac}.mcap"
        res = mcapio.salvage(cut, out)
        rec = mcapio.open_recording(out)  # the stock reader accepts it
        got = [(m.topic, m.data) for m in rec.messages() if not m.topic.endswith("/alive")]
        assert got == full_order[: len(got)]
        assert res.messages == len(got) == sum(rec.counts.values())
        assert rec.metadata[mcapio.META_STATS]["recovered"] == "true"
        assert len(got) >= previous
        previous = len(got)
        if frac == 1.0:
            assert not res.torn and len(got) == total
            assert rec.scenario_dict()["name"] == "paper-case1"


def test_salvage_loses_at_most_the_open_chunk(tmp_path):
    """A writer flushed every 20 ticks and then cut mid-chunk keeps every flushed chunk."""
    buf = io.BytesIO()
    w = mcapio.RecordingWriter(buf)
    for k in range(100):
        for suffix, msg in messages_of_tick(k, 0.001, [1, 2], [0]):
            w.write(wire.key(RUN, suffix), wire.encode(msg), T0_NS + k)
        if k == 59:
            w.flush()
            flushed_bytes, flushed = buf.tell(), sum(w.counts.values())
    torn = buf.getvalue()[: flushed_bytes + 10]  # some of the next (never flushed) data
    res = mcapio.salvage(io.BytesIO(torn), tmp_path / "r.mcap")
    assert res.messages == flushed and res.torn


def test_recover_cli_messages(tmp_path, capsys):
    args = argparse.Namespace(input=str(tmp_path / "nope.mcap"), output=str(tmp_path / "o.mcap"))
    with pytest.raises(mcapio.RecordingError, match="nope.mcap: no such file"):
        recover.run(args)
    (tmp_path / "x.mcap").write_bytes(b"0123456789abcdef")
    with pytest.raises(mcapio.RecordingError, match="not an MCAP file"):
        recover.run(argparse.Namespace(input=str(tmp_path / "x.mcap"), output=str(tmp_path / "o.mcap")))
    (tmp_path / "e.mcap").write_bytes(b"")
    with pytest.raises(mcapio.RecordingError, match="0 bytes"):
        recover.run(argparse.Namespace(input=str(tmp_path / "e.mcap"), output=str(tmp_path / "o.mcap")))


# --------------------------------------------------------------------------------------------
# The replay attack's loader


def test_recorded_sensor_series_offset_and_loop(recording):
    path, _ = recording
    s = mcapio.recorded_sensor_series(path, 3, offset_s=0.1, loop=True)
    direct = {
        m.tick: m.y
        for m in (
            wire.decode(r.data, wire.SensorMsg)
            for r in mcapio.open_recording(path).messages(topics=[wire.sensor_key(RUN, 3)])
        )
    }
    assert s.p == 2 and s.times.size == 300
    np.testing.assert_allclose(s(0.0), direct[100])
    np.testing.assert_allclose(s(0.0505), direct[150])
    period = 0.3  # 300 samples of 1 ms
    np.testing.assert_allclose(s(period), s(0.0))  # looped
    np.testing.assert_allclose(s(np.array([0.0, period + 0.01])), [direct[100], direct[110]])
    held = mcapio.recorded_sensor_series(path, 3, offset_s=0.0, loop=False)
    np.testing.assert_allclose(held(10.0), direct[299])  # no loop: the last value is held


def test_recorded_sensor_series_errors(recording):
    path, _ = recording
    with pytest.raises(mcapio.RecordingError, match="no sensor stream of agent 42"):
        mcapio.recorded_sensor_series(path, 42)
    with pytest.raises(mcapio.RecordingError, match="offset_s must be"):
        mcapio.recorded_sensor_series(path, 1, offset_s=-1)
    with pytest.raises(mcapio.RecordingError, match="past the end"):
        mcapio.recorded_sensor_series(path, 1, offset_s=5.0, loop=False)


# --------------------------------------------------------------------------------------------
# Report


def test_report_equals_telemetry_of_the_same_messages(recording, tmp_path):
    path, _ = recording
    sc = load_scenario("paper-case1")
    msgs = [msg for k in range(300) for _, msg in messages_of_tick(k, 0.001, [1, 2, 3, 4, 5, 6], [0])]
    expected = results_from_messages(
        sc,
        [m for m in msgs if isinstance(m, wire.TelemetryMsg)],
        [m for m in msgs if isinstance(m, wire.LeaderMsg)],
        [m for m in msgs if isinstance(m, wire.AttackMsg)],
        [m for m in msgs if isinstance(m, wire.TopologyMsg)],
        method="resilient",
        dt=sc.timing.dt,
        sample_s=sc.timing.sample_s,
    )
    out = tmp_path / "r.json"
    args = argparse.Namespace(
        file=str(path), out=None, json=str(out), scenario=None, dt=None, sample=None, last_tick=None
    )
    assert report.run(args) == 0
    # (and the faults of the run: none were recorded)
    assert json.loads(out.read_text()) == {**json.loads(json.dumps(expected)), "faults": []}


def test_report_without_scenario_says_so(tmp_path):
    p = tmp_path / "nosc.mcap"
    synth_recording(p, ticks=5, scenario=False)
    args = argparse.Namespace(
        file=str(p), out=None, json=str(tmp_path / "x.json"), scenario=None, dt=None, sample=None, last_tick=None
    )
    with pytest.raises(report.ReportError, match="holds no scenario"):
        report.run(args)
    with pytest.raises(report.ReportError, match="nothing to do"):
        report.run(argparse.Namespace(**{**vars(args), "json": None}))


# --------------------------------------------------------------------------------------------
# Replay: keys, windows and the player's control (no Zenoh: publish into a list)


def test_remap_key_moves_data_to_the_replay_run():
    assert replay.remap_key("phalanx/live/telemetry/3", "replay-1") == "phalanx/replay-1/telemetry/3"
    assert replay.remap_key("phalanx/live/netem/topology", "r") == "phalanx/r/netem/topology"
    assert replay.remap_key("phalanx/live/alive", "r") is None
    assert replay.remap_key("phalanx/live/ctl/netem", "r") is None


def test_timeline_window_and_topic_globs(recording):
    path, counts = recording
    tl = replay.load_timeline(path)
    assert len(tl) == sum(counts.values())
    assert tl.offsets_ns[0] == 0 and np.all(np.diff(tl.offsets_ns) >= 0)
    part = replay.load_timeline(path, start_s=0.1, end_s=0.2, topics=["telemetry/*"])
    assert set(part.topics) == {wire.telemetry_key(RUN, i) for i in range(1, 7)}
    assert part.offsets_ns[0] >= 100_000_000 and part.offsets_ns[-1] <= 200_000_000
    with pytest.raises(replay.ReplayError, match="no recorded topic matches nothing/*"):
        replay.load_timeline(path, topics=["nothing/*"])
    with pytest.raises(replay.ReplayError, match="past the end"):
        replay.load_timeline(path, start_s=99)
    with pytest.raises(replay.ReplayError, match="before --start"):
        replay.load_timeline(path, start_s=0.2, end_s=0.1)


def test_player_publishes_everything_in_order_as_fast_as_possible(recording):
    path, _ = recording
    tl = replay.load_timeline(path)
    out: list[tuple[str, bytes]] = []
    p = replay.Player(tl, lambda t, b: out.append((t, b)), speed=math.inf, loop=False, paused=False)
    p.run()
    assert out == list(zip(tl.topics, tl.payloads, strict=True))
    assert p.state()["state"] == "done" and p.state()["published"] == len(tl)


def test_player_pause_step_seek_and_bad_commands(recording):
    path, _ = recording
    tl = replay.load_timeline(path)
    out: list[str] = []
    p = replay.Player(tl, lambda t, b: out.append(t), speed=math.inf, loop=False, paused=True)
    import threading

    th = threading.Thread(target=p.run, daemon=True)
    th.start()
    p.command({"op": "step", "n": 5})
    for _ in range(200):
        if len(out) == 5:
            break
        th.join(0.01)
    assert out == tl.topics[:5]
    assert p.state()["state"] == "paused" and p.state()["index"] == 5
    for speed, shown in ((4.0, 4.0), (1e9, None)):  # 1e9 and up: as fast as possible (--speed max)
        p.command({"op": "speed", "speed": speed})
        for _ in range(500):  # the player's loop applies it
            if p.state()["speed"] == shown:
                break
            th.join(0.01)
        assert p.state()["speed"] == shown and p.status_msg(p.state()).stats["speed"] == (shown or 0.0)
    p.command({"op": "seek", "t": 0.2})
    p.command({"op": "resume"})
    th.join(5)
    assert not th.is_alive()
    first_after = int(np.searchsorted(tl.offsets_ns, 200_000_000))
    assert out[5:] == tl.topics[first_after:]
    for cmd, msg in (  # the one model of a replay command (wire.ReplayCommand) says what is wrong
        ({"op": "jump"}, "op: Input should be 'pause', 'resume', 'step', 'seek', 'speed' or 'status'"),
        ({"op": "seek"}, "^t: required for op 'seek'$"),
        ({"op": "step", "n": 0}, "n: Input should be greater than or equal to 1"),
        ({"op": "speed", "speed": -1}, "speed: Input should be greater than 0"),
        ({"op": "seek", "t": 1.0, "n": 2}, "n: only for op 'step', not 'seek'"),
    ):
        with pytest.raises(replay.ReplayError, match=msg):
            p.command(cmd)


def test_player_loops(recording):
    path, _ = recording
    tl = replay.load_timeline(path, end_s=0.01)
    out: list[str] = []

    def pub(t, b):
        out.append(t)
        if len(out) >= 3 * len(tl):
            p.stop.set()

    p = replay.Player(tl, pub, speed=math.inf, loop=True, paused=False)
    p.run()
    assert out[: 3 * len(tl)] == tl.topics * 3 and p.st.loops >= 2


@pytest.mark.parametrize("argv", [["--rate", "4"], ["--rate"], ["--rate=max"]])
def test_replay_rate_is_one_line_naming_speed(tmp_path, capsys, argv):
    """``--rate`` is Hz for the swarm's processes; replay's speed factor is ``--speed``."""
    from phalanx.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["replay", str(tmp_path / "r.mcap"), *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        "phalanx: error: --rate: replay's speed factor is --speed now (--speed 2: twice the recorded pace, "
        "--speed max); --rate is the ticks per second of a swarm's processes"
    ), err
    assert "--rate" not in "".join(err[:-1])  # not in the usage line: not a flag of replay


def test_parse_speed(tmp_path):
    from phalanx.shell.settings import ReplaySettings, SettingsError

    f = tmp_path / "r.mcap"
    assert ReplaySettings.build(file=f, speed="10").speed_factor == 10.0
    assert ReplaySettings.build(file=f, speed="max").speed_factor == math.inf
    for bad in ("-1", "nan", "x"):
        with pytest.raises(SettingsError, match="positive number or 'max'"):
            ReplaySettings.build(file=f, speed=bad)
