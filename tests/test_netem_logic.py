"""netem's pure rules: σ, forced topologies, partitions, loss models, delay, counters."""

from __future__ import annotations

import numpy as np
import pytest

from netem.logic import NetemLogic
from phalanx.core.scenario import load_scenario
from phalanx.core.schedule import build_schedule
from phalanx.core.wire import NetemCommand


@pytest.fixture
def net():
    sc = load_scenario("paper-case1")
    return NetemLogic(sc, build_schedule(sc, 20.0), np.random.default_rng(0))


def _feed(net, tick, dt=0.001):
    t = tick * dt
    for src in [0, 1, 2, 3, 4, 5, 6]:
        net.observe(src, t, [float(src), float(tick)])


def _deliver(net, tick, dt=0.001):
    return net.deliver(tick, tick * dt, max_age=dt * (1 - 1e-6))


def test_schedule_edges_follow_sigma(net):
    sched = net.schedule
    for tick in (0, 1899, 1900, 1949, 1950, 3949, 3950, 3999, 4000):
        _feed(net, tick)
        name, edges, inputs = _deliver(net, tick)
        assert name == sched.topology_at(tick)
        want = {(int(e[0]), int(e[1])) for e in net.sc.topologies[name].edges}
        assert {(j, i) for j, i, _ in edges} == want
        got = {(li["src"], i) for i, lst in inputs.items() for li in lst}
        assert got == want
        for lst in inputs.values():
            for li in lst:
                assert li["state"] == [float(li["src"]), float(tick)]
                assert li["leader"] == (li["src"] == 0)


def test_missing_source_counts_as_dropped(net):
    _feed(net, 0)
    _deliver(net, 0)
    # tick 1: agent 3 sends nothing; its links 3->4 and 3->5 are dropped, not fed with tick 0's ζ
    for src in [0, 1, 2, 4, 5, 6]:
        net.observe(src, 0.001, [0.0, 1.0])
    _, _, inputs = _deliver(net, 1)
    assert all(li["src"] != 3 for li in inputs[4] + inputs[5])
    assert net.dropped == {"3->4": 1, "3->5": 1}
    assert net.delivered["0->1"] == 2


def test_forced_topology_resume_and_unknown_name(net):
    r = net.command(NetemCommand(op="topology", name="G3"))
    assert r.ok and r.data["mode"] == "forced"
    _feed(net, 0)
    name, edges, _ = _deliver(net, 0)
    assert (name, edges) == ("G3", [])
    r = net.command(NetemCommand(op="topology", name="G9"))
    assert not r.ok and "unknown topology 'G9'" in r.error and "G1" in r.error
    assert net.command(NetemCommand(op="resume")).ok
    assert _deliver(net, 0)[0] == "G1"


def test_partition_cuts_cross_group_links_and_heal(net):
    r = net.command(NetemCommand(op="partition", groups=[[0, 1, 2, 3], [4, 5, 6]]))
    assert r.ok and r.data["mode"] == "partition"
    _feed(net, 0)
    _, edges, _ = _deliver(net, 0)
    assert {(j, i) for j, i, _ in edges} == {(0, 1), (1, 2), (1, 3), (2, 3), (4, 5), (5, 6)}
    bad = net.command(NetemCommand(op="partition", groups=[[1, 2], [2, 3]]))
    assert not bad.ok and "agent 2 is in two groups" in bad.error
    bad = net.command(NetemCommand(op="partition", groups=[[1, 42]]))
    assert not bad.ok and "agent 42" in bad.error
    assert net.command(NetemCommand(op="heal")).ok
    assert len(_deliver(net, 0)[1]) == 8


def test_bernoulli_loss_is_seeded_and_counted(net):
    net.command(NetemCommand(op="loss", edges=[[0, 1]], p=0.3))
    for k in range(2000):
        _feed(net, k)
        _deliver(net, k)
    lost = net.dropped["0->1"]
    assert 450 < lost < 750  # ~600 of 2000
    assert net.delivered["0->1"] + lost == 2000
    assert "1->2" not in net.dropped
    sc = net.sc
    again = NetemLogic(sc, build_schedule(sc, 20.0), np.random.default_rng(0))
    again.command(NetemCommand(op="loss", edges=[[0, 1]], p=0.3))
    for k in range(2000):
        _feed(again, k)
        _deliver(again, k)
    assert again.dropped["0->1"] == lost


def test_gilbert_elliott_bursts(net):
    net.command(NetemCommand(op="loss", edges="all", model="gilbert", p=1.0, p_good_bad=0.05, p_bad_good=0.2))
    seq = []
    for k in range(3000):
        _feed(net, k)
        before = net.dropped.get("0->1", 0)
        _deliver(net, k)
        seq.append(net.dropped.get("0->1", 0) - before)
    seq = np.array(seq)
    ratio = seq.mean()
    assert 0.1 < ratio < 0.35  # stationary bad share 0.05 / 0.25 = 0.2
    # bursts: a loss is followed by a loss far more often than the loss ratio
    follow = seq[1:][seq[:-1] == 1].mean()
    assert follow > 0.6


def test_fixed_delay_delivers_older_states(net):
    net.command(NetemCommand(op="loss", edges=[[0, 1]], delay_ms=3.0))
    for k in range(10):
        _feed(net, k)
        _, _, inputs = _deliver(net, k)
        got = [li for li in inputs[1] if li["src"] == 0]
        if k < 3:
            assert got == []
        else:
            assert got[0]["state"] == [0.0, float(k - 3)]


def test_loss_rejects_unknown_edges(net):
    r = net.command(NetemCommand(op="loss", edges=[[1, 99]], p=0.5))
    assert not r.ok and "agent 99" in r.error
    r = net.command(NetemCommand(op="loss", edges=[[1, 0]], p=0.5))
    assert not r.ok and "leaders have no incoming links" in r.error
    r = net.command(NetemCommand(op="loss", p=0.5))
    assert not r.ok and "give edges" in r.error
