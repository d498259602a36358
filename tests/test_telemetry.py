"""phalanx.core.telemetry rebuilds `phalanx simulate --json` from per-agent messages."""

from __future__ import annotations

import numpy as np

from phalanx.core.attacks import AttackSchedule
from phalanx.core.design import design
from phalanx.core.dynamics import LeaderExosystem, Swarm
from phalanx.core.scenario import load_scenario
from phalanx.core.schedule import build_schedule
from phalanx.core.simulate import simulate
from phalanx.core.telemetry import results_from_messages
from phalanx.core.wire import AttackMsg, LeaderMsg, TelemetryMsg, TopologyMsg


def _messages(d, duration, drop_leader_every=0):
    """One Swarm per agent (as the agent processes do), wired as simulate wires them."""
    sc = d.scenario
    dt = sc.timing.dt
    method = sc.controller.method
    ids = sc.follower_ids
    swarms = {i: Swarm(d, method, ids=[i]) for i in ids}
    z = {i: swarms[i].z0.copy() for i in ids}
    exo = LeaderExosystem(np.array(sc.leader_dynamics.A0), np.array(sc.leader_dynamics.C0), dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    p = swarms[ids[0]].layout.p
    att = {i: AttackSchedule.from_attacks([a for a in sc.attacks if a.agent == i], p) for i in ids}
    sched = build_schedule(sc, duration)
    tel, lead, atk, top = [], [], [], []
    n_ticks = int(round(duration / dt))
    for k in range(n_ticks + 1):
        t = k * dt
        g = d.graphs[sched.topology_at(k)]
        for n, ld in enumerate(sc.leaders):
            if not (drop_leader_every and k % drop_leader_every == 3):
                lead.append(LeaderMsg(leader=ld.id, tick=k, t=t, x=xl[n].tolist(), y=(exo.output(xl)[n]).tolist()))
        top.append(TopologyMsg(tick=k, t=t, topology=g.name, edges=[]))
        zetas = {i: swarms[i].zeta(z[i])[0] for i in ids}
        new = {}
        for n, i in enumerate(ids):
            sw = swarms[i]
            y = sw.output(z[i])[0]
            ya = att[i].value(t)
            atk.append(AttackMsg(agent=i, tick=k, t=t, ya=ya.tolist()))
            tel.append(
                TelemetryMsg(
                    agent=i,
                    tick=k,
                    t=t,
                    method=method,
                    y=y.tolist(),
                    yh=sw.formation_output(z[i])[0].tolist(),
                    zeta=zetas[i].tolist(),
                    xhat=sw.block(z[i], "xhat").tolist(),
                    ya_hat=sw.attack_estimate(z[i])[0].tolist(),
                    eps_hat=sw.block(z[i], "eps_hat").tolist(),
                    u=sw.control(z[i])[0].tolist(),
                    topology=g.name,
                )
            )
            s = sum(g.adjacency[n, m] * zetas[j] for m, j in enumerate(ids)) + g.leader_adjacency[n] @ xl
            new[i] = sw.step(t, z[i], (y + ya)[None], s[None], np.array([g.in_degree[n]]))
        z = new
        xl = exo.step(xl)
    return tel, lead, atk, top


def test_messages_reproduce_simulate():
    sc = load_scenario("paper-case1")
    d = design(sc)
    duration = 0.3
    ref = simulate(d, duration_s=duration, sample_s=0.01).to_json()
    tel, lead, atk, top = _messages(d, duration, drop_leader_every=7)
    got = results_from_messages(sc, tel, lead, atk, top, method="resilient", dt=sc.timing.dt, sample_s=0.01)
    assert got["times"] == ref["times"]
    assert got["topology"] == ref["topology"]
    for name in ("E", "estimator_error"):
        assert np.max(np.abs(np.array(got[name]) - np.array(ref[name]))) < 1e-9
    for i in ref["tracking_error"]:
        assert np.max(np.abs(np.array(got["tracking_error"][i]) - np.array(ref["tracking_error"][i]))) < 1e-9
        assert np.max(np.abs(np.array(got["attack"][i]["true"]) - np.array(ref["attack"][i]["true"]))) < 1e-12


def test_missing_agent_is_null_and_E_over_reporters():
    sc = load_scenario("paper-case1")
    d = design(sc)
    tel, lead, atk, top = _messages(d, 0.05)
    tel = [m for m in tel if not (m.agent == 3 and m.tick >= 20)]
    got = results_from_messages(sc, tel, lead, atk, top, method="resilient", dt=sc.timing.dt, sample_s=0.01)
    assert got["tracking_error"]["3"][2] == [None, None]
    assert got["tracking_error"]["3"][1] is not None
    assert all(v is not None for v in got["E"])
