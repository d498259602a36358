"""The run's timing, settled once (phalanx.core.timing.RunTiming) and broadcast once (wire.EpochMsg).

Pure: no Zenoh, no processes. What the swarm does with them is in test_processes.py (lockstep ==
simulate, realtime at --rate and --rate auto) and test_protocol.py (an epoch of another rate or
version is refused by a real process).
"""

from __future__ import annotations

import math

import pytest

from phalanx.core import wire
from phalanx.core.scenario import Timing, load_scenario
from phalanx.core.timing import PROBE_TICKS, RunTiming, TimingError

CASE1 = Timing(dt=0.001, duration_s=20.0, sample_s=0.01)


def test_lockstep_ticks_at_the_scenario_dt_whatever_the_rate():
    t = RunTiming.of(CASE1, mode="lockstep", rate=50.0, duration_s=2.0)
    assert (t.dt, t.every, t.last_tick, t.retimed) == (0.001, 10, 2000, False)
    assert t.sample_s == pytest.approx(0.01) and t.end_s == pytest.approx(2.0)
    assert [k for k in range(25) if t.on_grid(k)] == [0, 10, 20]
    assert t.on_grid(2000) and t.on_grid(2001) and not t.on_grid(1999)


def test_a_realtime_rate_sets_the_step_the_grid_and_the_last_tick():
    t = RunTiming.of(CASE1, mode="realtime", rate=200.0, duration_s=3.0)
    assert t.dt == 1.0 / 200.0 and t.rate_hz == pytest.approx(200.0) and t.retimed
    assert t.every == 2  # sample_s 0.01 at 5 ms ticks
    assert t.last_tick == 600 and t.t(600) == pytest.approx(3.0) and t.tick_at(1.2) == 240
    # a tick longer than the sample period: every tick is sampled (the one sample-grid rule)
    slow = RunTiming.of(CASE1, mode="realtime", rate=20.0)
    assert (slow.every, slow.sample_s, slow.last_tick) == (1, 0.05, None)
    given = RunTiming.of(CASE1, mode="realtime", rate=20.0, sample_s=0.2)
    assert given.every == 4


def test_auto_keeps_the_scenario_dt_until_the_epoch_brings_the_rate():
    t = RunTiming.of(CASE1, mode="realtime", rate="auto", duration_s=1.0)
    assert (t.dt, t.last_tick, t.rate_given) == (0.001, 1000, False)
    probe = t.probe()
    assert (probe.mode, probe.dt, probe.last_tick) == ("lockstep", 0.001, PROBE_TICKS)
    msg = wire.EpochMsg(epoch=1.7e9, rate_hz=40.0, dt=0.025, probe_ticks_per_s=290.0, probe_ticks=PROBE_TICKS)
    started = t.started(msg, probing=True)
    assert started.dt == pytest.approx(0.025) and started.last_tick == 40 and started.every == 1
    assert (started.epoch, started.probe_ticks_per_s, started.mode) == (1.7e9, 290.0, "realtime")
    with pytest.raises(TimingError, match="came without a rate"):
        t.started(wire.EpochMsg(epoch=1.7e9), probing=True)


def test_an_epoch_of_another_rate_is_refused_and_one_of_the_same_rate_taken():
    t = RunTiming.of(CASE1, mode="realtime", rate=100.0)
    same = t.started(wire.EpochMsg(epoch=5.0, rate_hz=100.0, dt=0.01), probing=False)
    assert same.epoch == 5.0 and same.dt == t.dt
    own = t.started(wire.EpochMsg(epoch=6.0, source="router"), probing=False)  # no rate: the processes' own
    assert own.epoch == 6.0 and own.dt == t.dt
    with pytest.raises(TimingError) as err:
        t.started(wire.EpochMsg(epoch=5.0, rate_hz=50.0, dt=0.02), probing=False)
    assert str(err.value) == (
        "the epoch from `phalanx up` is for a run at 50 Hz (dt = 0.02 s) but this process ticks at 100 Hz "
        "(dt = 0.01 s): give every process the same --rate"
    )


@pytest.mark.parametrize("rate", [0.0, -5.0, math.inf, math.nan])
def test_a_rate_that_is_not_a_positive_number_is_one_clear_error(rate):
    with pytest.raises(TimingError, match="positive number of ticks per second"):
        RunTiming.of(CASE1, mode="realtime").at_rate(rate)


def test_the_scenario_is_not_rewritten_with_the_run_dt():
    """SwarmContext keeps the scenario as written; the run's step is the timing's alone."""
    from phalanx.shell.context import SwarmContext
    from phalanx.shell.settings import AgentSettings

    s = AgentSettings.build(scenario="paper-case1", id=1, mode="realtime", rate=50.0, duration=2.0)
    ctx = SwarmContext.of(s)
    assert ctx.scenario == load_scenario("paper-case1")
    assert ctx.scenario.timing.dt == 0.001 and ctx.timing.dt == pytest.approx(0.02) and ctx.timing.last_tick == 100


@pytest.mark.parametrize(
    "fields, why",
    [
        ({"epoch": 1.0, "rate_hz": 50.0}, "come together"),
        ({"epoch": 1.0, "dt": 0.02}, "come together"),
        ({"epoch": 1.0, "rate_hz": 50.0, "dt": 0.03}, "is not 1/dt"),
        ({"epoch": 1.0, "rate_hz": -1.0, "dt": -1.0}, "greater than 0"),
    ],
)
def test_epoch_messages_say_one_rate(fields, why):
    import orjson

    with pytest.raises(wire.BadMessage, match=why):
        wire.decode(orjson.dumps({"kind": "epoch", **fields}), wire.EpochMsg)


def test_the_epoch_has_a_key_and_a_channel_of_its_own():
    from phalanx.core import acl

    assert wire.epoch_key("r1") == "phalanx/r1/epoch"
    assert wire.model_for_key("phalanx/r1/epoch") is wire.EpochMsg
    ch = next(c for c in acl.CHANNELS if c.shown == "epoch")
    assert {r for r, _ in ch.writers} == {"up", "router"}
    assert {"agent", "leader", "netem", "adversary"} <= {r for r, _ in ch.readers}
    # an epoch of a later version whose fields changed: one line naming the version, not a decode error
    line = wire.other_protocol(b'{"kind": "epoch", "epoch": 1.0, "new": 2, "protocol": 7}')
    assert (
        line == "the epoch's sender speaks protocol version 7; this swarm speaks version 2: refused (docs/protocol.md)"
    )
    assert wire.other_protocol(b'{"kind": "epoch", "epoch": "x"}') is None
