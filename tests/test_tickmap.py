"""Each agent's per-tick law as data (phalanx.core.tickmap): a swarm stepped from the exported maps
alone, with no Phalanx dynamics code, is phalanx simulate's swarm."""

from __future__ import annotations

import numpy as np
import orjson
import pytest

from phalanx.core.attacks import AttackSchedule
from phalanx.core.design import design
from phalanx.core.dynamics import LeaderExosystem
from phalanx.core.metrics import swarm_metrics
from phalanx.core.scenario import load_scenario
from phalanx.core.schedule import build_schedule
from phalanx.core.simulate import simulate
from phalanx.core.tickmap import FORMAT, NoTickMap, step, tick_maps


def _run_from_maps(d, tm: dict, n_ticks: int) -> np.ndarray:
    """E(t) at every tick of a swarm stepped with nothing but the maps (what a native agent does)."""
    sc = d.scenario
    dt = tm["dt"]
    ids = sc.follower_ids
    maps = {
        i: {
            k: np.asarray(v, float) if k in ("A0", "A1", "By", "Bs", "z0") else v
            for k, v in tm["agents"][str(i)].items()
        }
        for i in ids
    }
    R = {i: {k: np.asarray(v, float) for k, v in maps[i]["readouts"].items()} for i in ids}
    z = {i: maps[i]["z0"].copy() for i in ids}
    p = len(sc.leader_dynamics.C0)
    attacks = {i: AttackSchedule.from_attacks([a for a in sc.attacks if a.agent == i], p, None, []) for i in ids}
    exo = LeaderExosystem(np.array(sc.leader_dynamics.A0), np.array(sc.leader_dynamics.C0), dt)
    xl = {ld.id: np.array(ld.x0, float) for ld in sc.leaders}
    sched = build_schedule(sc, n_ticks * dt)
    seg = sched.topology_per_tick(n_ticks + 1)
    C0 = np.array(sc.leader_dynamics.C0, float)
    E = np.empty(n_ticks + 1)
    for k in range(n_ticks + 1):
        y = {i: R[i]["y"] @ z[i] for i in ids}
        zeta = {i: R[i]["zeta"] @ z[i] for i in ids}
        yh = np.array([R[i]["yh"] @ z[i] for i in ids])
        E[k] = swarm_metrics(
            np.array([y[i] for i in ids]),
            yh,
            np.array([xl[j] for j in sorted(xl)]),
            np.array([zeta[i] for i in ids]),
            sc.gammas(),
            C0,
        )[1]
        if k == n_ticks:
            break
        topo = sc.topologies[sched.names[seg[k]]]
        new = {}
        for i in ids:
            s, deg = np.zeros(R[i]["zeta"].shape[0]), 0.0
            for e in topo.edges:
                j, to, w = int(e[0]), int(e[1]), (e[2] if len(e) == 3 else 1.0)
                if to == i:
                    s += w * (zeta[j] if j in zeta else xl[j])
                    deg += w
            yc = y[i] + attacks[i].value(np.array([k * dt]))[0]
            new[i] = step(maps[i], z[i], yc, s, deg)
        z = new
        xl = {j: exo.step(v[None])[0] for j, v in xl.items()}
    return E


@pytest.mark.parametrize(
    "preset,method", [("paper-case1", "resilient"), ("paper-case1", "standard"), ("paper-case2", "no-compensation")]
)
def test_a_swarm_stepped_from_the_maps_alone_is_simulates(preset, method):
    d = design(load_scenario(preset))
    tm = tick_maps(d, method, 0.001)
    assert tm["format"] == FORMAT and tm["method"] == method
    tm = orjson.loads(orjson.dumps(tm))  # through JSON, as a file hands it over
    E = _run_from_maps(d, tm, 1000)
    ref = simulate(d, method, duration_s=1.0, sample_s=0.001, stepper="ticks")
    assert np.max(np.abs(E - ref.E) / np.maximum(1.0, np.abs(ref.E))) < 1e-9


def test_the_map_is_exact_json_and_says_what_it_holds(case1_design):
    tm = tick_maps(case1_design, "resilient", 0.01)
    assert orjson.loads(orjson.dumps(tm)) == tm  # floats round-trip exactly
    a = tm["agents"]["4"]
    nz = a["nz"]
    assert [b for b, _ in a["blocks"]] == ["x", "xhat", "ya_hat", "rate", "zeta", "h"]
    assert np.asarray(a["A0"]).shape == (nz, nz) and np.asarray(a["By"]).shape == (nz, a["p"])
    assert np.asarray(a["readouts"]["yhat"]).shape == (a["p"], nz) and a["sources"] == [3]
    assert a["readouts"]["eps_hat"] == []  # a read-out the method has not: no rows


def test_a_nonlinear_method_has_no_map(case1_design):
    with pytest.raises(NoTickMap, match="method 'paper' is nonlinear: it has no one-tick map"):
        tick_maps(case1_design, "paper", 0.001)
