"""The adversary's attack book: the scenario's attacks, attacks by command, validation."""

from __future__ import annotations

import numpy as np
import pytest

from adversary.logic import AttackBook
from phalanx.core.attacks import AttackSchedule
from phalanx.core.scenario import load_scenario
from phalanx.core.wire import AdversaryCommand, AttackSpec


@pytest.fixture
def sc():
    return load_scenario("paper-case1")


def test_scenario_attacks_equal_the_simulators(sc):
    book = AttackBook(sc, 2)
    t = np.arange(0, 2001) * 0.001
    for i in sc.follower_ids:
        ref = AttackSchedule.from_attacks([a for a in sc.attacks if a.agent == i], 2).value(t)
        got = np.stack([book.value(i, float(x)) for x in t[::97]])
        assert np.array_equal(got, ref[::97])
        assert book.active_ids(i, 1.0) == [f"scenario-{i - 1}"]


def test_start_with_duration_reverts_by_itself(sc):
    book = AttackBook(sc, 2)
    book.clear()
    assert np.array_equal(book.value(3, 5.0), [0.0, 0.0])
    r = book.command(
        AdversaryCommand(
            op="start", attack=AttackSpec(agents=[3, 4], signal={"kind": "bias", "value": [1.0, -2.0]}, duration_s=2.0)
        ),
        now_s=10.0,
    )
    assert r.ok and len(r.data["ids"]) == 2
    assert np.array_equal(book.value(3, 9.99), [0.0, 0.0])
    assert np.array_equal(book.value(3, 10.0), [1.0, -2.0])
    assert np.array_equal(book.value(4, 11.9), [1.0, -2.0])
    assert np.array_equal(book.value(4, 12.0), [0.0, 0.0])
    listing = book.command(AdversaryCommand(op="list"), now_s=11.0).data["attacks"]
    assert [a["active"] for a in listing] == [True, True]
    assert book.command(AdversaryCommand(op="stop", id=r.data["ids"][0]), now_s=11.0).ok
    assert np.array_equal(book.value(3, 11.0), [0.0, 0.0])


def test_ramp_started_later_runs_from_its_start(sc):
    book = AttackBook(sc, 2)
    book.clear()
    book.start(AttackSpec(agents=[1], signal={"kind": "ramp", "slope": [1.0, 2.0]}, start_s=3.0), now_s=0.0)
    assert np.allclose(book.value(1, 4.5), [1.5, 3.0])


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"agents": [1], "signal": {"kind": "laser"}}, "attack.signal"),
        ({"agents": [1], "signal": {"kind": "ramp", "slope": [1.0]}}, "attack.signal.slope: expected length 2, got 1"),
        ({"agents": [1], "signal": {"kind": "bias"}}, "value"),
        ({"agents": [42], "signal": {"kind": "bias", "value": [1, 1]}}, "agent 42 is not a follower"),
    ],
)
def test_bad_attacks_are_refused_with_the_reason(sc, spec, message):
    book = AttackBook(sc, 2)
    r = book.command(AdversaryCommand(op="start", attack=AttackSpec(**spec)), now_s=0.0)
    assert not r.ok and message in r.error


def test_stop_unknown_id(sc):
    r = AttackBook(sc, 2).command(AdversaryCommand(op="stop", id="nope"), now_s=0.0)
    assert not r.ok and "no attack with id 'nope'" in r.error


def test_a_stalled_realtime_adversary_takes_the_present_not_the_future():
    """In realtime the latest believable sensor time is the wall clock's run time, not the newest
    time seen: after a stall of more than 1 s, the swarm's messages are the present."""
    import time

    from adversary.node import Adversary

    adv = Adversary.__new__(Adversary)
    adv.epoch, adv.now_s, adv.seen_sensor = time.time() - 50.0, 10.0, True  # it saw t = 10 s, then stalled
    assert adv.latest_ok_t() > 49.0
    adv.epoch = None  # lockstep: the swarm ticks together
    assert adv.latest_ok_t() == 11.0
