"""σ(t) in ticks (explicit and generated) and the attack signal kinds."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.core.attacks import AttackSchedule
from phalanx.core.graphs import classify_topologies
from phalanx.core.scenario import Attack, load_scenario, scenario_from_dict
from phalanx.core.schedule import build_schedule


def test_explicit_schedule_statistics(case1):
    s = build_schedule(case1)
    assert s.lengths == (1900, 50, 2000, 50) and s.repeat
    tau, share, switches = s.stats(20_000, classify_topologies(case1))
    assert switches == 19  # 4 per 4-s period, the first segment is no switch
    assert tau == pytest.approx(20.0 / 19)
    assert share == pytest.approx(0.1 / 3.9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generated_schedule_respects_tau_a_and_pi(case1, seed):
    data = case1.model_dump()
    data["schedule"] = {"generate": {"topologies": ["G1", "G2", "G3"], "tau_a": 1.0, "pi": 0.05, "seed": seed}}
    data["timing"]["duration_s"] = 200.0
    sc = scenario_from_dict(data)
    s = build_schedule(sc)
    conn = classify_topologies(sc)
    n = int(200 / sc.timing.dt)
    tau, share, _ = s.stats(n, conn)
    assert share <= 0.05
    assert 0.8 < tau < 1.25
    # T^b <= π T^c after every disconnected segment, not only on average
    seg = s.topology_per_tick(n)
    is_c = np.array([conn[s.names[i]] for i in seg])
    tc, tb = np.cumsum(is_c), np.cumsum(~is_c)
    ends = np.flatnonzero(np.diff(is_c.astype(int)) == 1)
    assert np.all(tb[ends] <= 0.05 * tc[ends] + 1)
    # seeded: the same seed gives the same schedule
    assert build_schedule(sc).lengths == s.lengths


def _sched(signal: dict, start=1.0, stop=None) -> AttackSchedule:
    return AttackSchedule.from_attacks(
        [Attack.model_validate({"agent": 1, "signal": signal, "start_s": start, "stop_s": stop})], 2
    )


def test_attack_kinds():
    t = np.array([0.5, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(_sched({"kind": "ramp", "slope": [1, 2]}).value(t), [[0, 0], [0, 0], [1, 2], [2, 4]])
    np.testing.assert_allclose(
        _sched({"kind": "bias", "value": [3, -1]}, stop=2.5).value(t), [[0, 0], [3, -1], [3, -1], [0, 0]]
    )
    sine = _sched({"kind": "sine", "amplitude": [1, 2], "frequency_hz": 0.25}, start=0.0).value(np.array([1.0]))
    np.testing.assert_allclose(sine, [[1.0, 2.0]], atol=1e-12)
    poly = _sched({"kind": "polynomial", "coefficients": [[1, 0], [0, 1], [1, 0]]}, start=0.0).value(np.array([2.0]))
    np.testing.assert_allclose(poly, [[5.0, 2.0]])
    assert not _sched({"kind": "none"}).value(t).any()


def test_random_walk_has_a_bounded_derivative_and_is_seeded():
    sig = {"kind": "random_walk", "max_rate": [0.5, 2.0], "hold_s": 0.3, "seed": 4}
    t = np.linspace(0, 30, 30001)
    y = _sched(sig, start=0.0).value(t)
    rate = np.abs(np.diff(y, axis=0)) / np.diff(t)[:, None]
    assert rate[:, 0].max() <= 0.5 + 1e-9 and rate[:, 1].max() <= 2.0 + 1e-9
    assert np.abs(y).max() > 1.0  # it wanders: unbounded over time, bounded rate
    np.testing.assert_array_equal(y, _sched(sig, start=0.0).value(t))
    # evaluation at scattered instants agrees with the dense evaluation
    np.testing.assert_allclose(
        _sched(sig, start=0.0).value(np.array([12.345])), _sched(sig, start=0.0).value(t)[[12345]], atol=1e-9
    )


def test_presets_ramp_is_the_papers():
    sc = load_scenario("paper-case1")
    for a in sc.attacks:
        v = AttackSchedule.from_attacks([a], 2).value(np.array([10.0]))[0]
        np.testing.assert_allclose(v, [0.1 * a.agent * 10, 0.2 * a.agent * 10])
