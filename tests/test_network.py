"""The network, defined once (issue 20, item 4): impairments as scenario fields and components that
netem and the simulator both run, every draw a pure function of (seed, link, tick).

Numbers are checked against independent computations: the draws recomputed here from
:mod:`phalanx.core.draws` and the documented stream names, a sequential Gilbert–Elliott loop,
binomial and Markov-chain confidence bounds, and netem's own lockstep rule run in this process
beside ``phalanx simulate``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml

from netem.logic import NetemLogic
from phalanx.core import draws
from phalanx.core.attacks import AttackSchedule
from phalanx.core.components import names
from phalanx.core.dynamics import LeaderExosystem
from phalanx.core.errors import ScenarioError
from phalanx.core.metrics import swarm_metrics
from phalanx.core.network import LinkEffect, LossSpec, NetworkModel, bind, build_network, gilbert_elliott_chain
from phalanx.core.scenario import scenario_from_dict
from phalanx.core.schedule import build_schedule
from phalanx.core.simulate import simulate
from phalanx.core.wire import NetemCommand

BASE = yaml.safe_load(resources.files("phalanx.core.presets").joinpath("paper-case1.yaml").read_text())
ROOT = Path(__file__).resolve().parents[1]


def scenario(network, **extra):
    data = copy.deepcopy(BASE)
    data["network"] = network
    data.update(extra)
    return scenario_from_dict(data)


def one(slot, spec, seed=5, dt=0.001):
    """One built-in impairment bound as the scenario binds it."""
    return bind(slot, LossSpec.model_validate(spec), seed=seed, dt=dt).impairment


def effect(imp, link, k0, k1):
    eff = LinkEffect.clear(k0, k1)
    imp.apply(link, k0, k1, eff)
    return eff


# --------------------------------------------------------------------------------------------
# The built-ins' statistics and purity


def test_the_builtins_are_registered_components():
    assert names("impairments")[:4] == ["bernoulli", "gilbert-elliott", "delay", "partition"]
    text = (ROOT / "pyproject.toml").read_text()
    assert '[project.entry-points."phalanx.impairments"]' in text
    for n in ("bernoulli", "gilbert-elliott", "delay", "partition"):
        assert f"\n{n} = " in text


@pytest.mark.parametrize("p", [0.02, 0.1, 0.3, 0.7])
def test_bernoulli_loss_rate_over_1e5_draws_is_p_within_4_sigma(p):
    n = 100_000
    lost = effect(one("loss", {"model": "bernoulli", "p": p}), (3, 4), 0, n).lost
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(lost.mean() - p) < 4 * sigma, (lost.mean(), p, sigma)
    # and independent from tick to tick: P(lost | lost before) is p as well
    follow = lost[1:][lost[:-1]].mean()
    assert abs(follow - p) < 4 * math.sqrt(p * (1 - p) / lost[:-1].sum())


def test_bernoulli_draws_are_the_documented_stream():
    """Another implementation needs only draws.uniform and the stream name netem/<slot>/<j>-><i>."""
    lost = effect(one("loss", {"model": "bernoulli", "p": 0.25}, seed=11), (0, 1), 0, 5000).lost
    u = draws.uniform(11, "netem/loss/0->1", np.arange(5000))
    assert np.array_equal(lost, u < 0.25)


def test_gilbert_elliott_chain_equals_the_sequential_loop():
    rng = np.random.default_rng(1)
    for p_gb, p_bg in ((0.05, 0.2), (0.5, 0.5), (0.9, 0.1), (0.0, 1.0), (1.0, 0.0), (0.3, 0.8)):
        for bad_before in (False, True):
            u = rng.random(3000)
            bad, want = bad_before, []
            for x in u:  # the transition first: bad -> good with p_bg, good -> bad with p_gb
                bad = (x >= p_bg) if bad else (x < p_gb)
                want.append(bad)
            assert np.array_equal(gilbert_elliott_chain(u, p_gb, p_bg, bad_before), want), (p_gb, p_bg, bad_before)


@pytest.mark.parametrize("p_gb, p_bg", [(0.05, 0.2), (0.01, 0.1), (0.2, 0.6)])
def test_gilbert_elliott_stationary_bad_share_is_p_gb_over_p_gb_plus_p_bg(p_gb, p_bg):
    n = 200_000
    imp = one("loss", {"model": "gilbert-elliott", "p_good_bad": p_gb, "p_bad_good": p_bg, "p": 0.9, "p_good": 0.01})
    bad = imp.bad((1, 2), 0, n)
    pi = p_gb / (p_gb + p_bg)
    lam = 1 - p_gb - p_bg  # the chain's second eigenvalue: the share's variance grows by (1 + λ) / (1 − λ)
    sigma = math.sqrt(pi * (1 - pi) / n * (1 + lam) / (1 - lam))
    assert abs(bad.mean() - pi) < 4 * sigma, (bad.mean(), pi, sigma)
    # bad bursts last 1 / p_bg ticks on average
    starts = np.flatnonzero(bad[1:] & ~bad[:-1])
    assert abs(bad.sum() / max(1, len(starts)) - 1 / p_bg) < 0.1 / p_bg
    # the loss share: p in the bad state, p_good in the good one
    lost = effect(imp, (1, 2), 0, n).lost
    assert abs(lost[bad].mean() - 0.9) < 4 * math.sqrt(0.09 / bad.sum())
    assert abs(lost[~bad].mean() - 0.01) < 4 * math.sqrt(0.0099 / (~bad).sum())


def test_every_effect_is_the_same_whatever_the_batch_or_order():
    """Netem asks tick by tick, the simulator in chunks, a late joiner from the middle: the same."""
    specs = [
        ("loss", {"model": "bernoulli", "p": 0.3}),
        ("loss", {"model": "gilbert-elliott", "p_good_bad": 0.05, "p_bad_good": 0.3, "p": 0.8}),
        ("delay", {"model": "delay", "ticks": 2, "jitter_ticks": 3}),
    ]
    for slot, spec in specs:
        whole = effect(one(slot, spec), (5, 6), 0, 3000)
        fresh = one(slot, spec)  # a new instance (a restarted netem): no cached chain
        late = effect(fresh, (5, 6), 1700, 3000)
        assert np.array_equal(late.lost, whole.lost[1700:]) and np.array_equal(late.delay, whole.delay[1700:])
        again = one(slot, spec)
        ticks = np.random.default_rng(0).permutation(3000)[:300]
        for k in ticks:  # one tick at a time, out of order
            e = effect(again, (5, 6), int(k), int(k) + 1)
            assert (bool(e.lost[0]), int(e.delay[0])) == (bool(whole.lost[k]), int(whole.delay[k]))


def test_delay_and_jitter_are_uniform_whole_ticks():
    n, J = 60_000, 3
    d = effect(one("delay", {"model": "delay", "ticks": 2, "jitter_ticks": J}), (0, 1), 0, n).delay
    counts = np.bincount(d, minlength=2 + J + 1)
    assert counts[:2].sum() == 0 and counts.sum() == n and d.max() == 2 + J
    expected = n / (J + 1)
    chi2 = float(((counts[2:] - expected) ** 2 / expected).sum())
    assert chi2 < 16.3  # chi-square, 3 degrees of freedom, p = 0.001
    u = draws.uniform(5, "netem/delay/0->1", np.arange(n))
    assert np.array_equal(d, 2 + np.floor(u * (J + 1)).astype(int))


def test_defaults_impair_nothing():
    sc = scenario({})
    net = build_network(sc.network, seed=sc.seed, dt=sc.timing.dt)
    assert not net.impaired and net.bound == ()
    assert sc.network.model_dump(mode="json") == {
        "loss": {"model": "bernoulli", "edges": "all", "p": 0.0},
        "delay": {"model": "delay", "edges": "all", "ticks": 0, "jitter_ticks": 0},
        "partitions": [],
        "impairments": [],
    }


# --------------------------------------------------------------------------------------------
# netem: its counters are the draws


def _feed(net, k, dt):
    for src in [0, 1, 2, 3, 4, 5, 6]:
        net.observe(src, k * dt, [float(src), float(k)])


NET = {
    "loss": {"model": "bernoulli", "p": 0.2, "edges": [[0, 1], [1, 2], [3, 4], [5, 6]]},
    "delay": {"ticks": 1, "jitter_ticks": 2},
    "partitions": [{"groups": [[0, 1, 2, 3], [4, 5, 6]], "start_s": 1.0, "stop_s": 1.5}],
    "impairments": [{"model": "gilbert-elliott", "edges": [[3, 5]], "p_good_bad": 0.1, "p_bad_good": 0.3, "p": 1.0}],
}


def test_netem_counters_reproduce_the_draws():
    """netem's per-edge delivered/dropped counters and the stamps it delivers equal what the draws
    say, recomputed here from draws.uniform and the stream names (not through the components)."""
    sc = scenario(NET, seed=42)
    dt, n = sc.timing.dt, 3000
    sched = build_schedule(sc, 20.0)
    net = NetemLogic(sc, sched, dt=dt)
    assert net.seed == 42
    ticks = np.arange(n)
    ge_bad = gilbert_elliott_chain(draws.uniform(42, "netem/impairments[0]/3->5", ticks), 0.1, 0.3, False)
    ge_lost = ge_bad & (draws.uniform(42, "netem/impairments[0]/3->5", ticks, 1) < 1.0)
    want_del: dict[str, int] = {}
    want_drop: dict[str, int] = {}
    for k in range(n):
        _feed(net, k, dt)
        _, edges, inputs = net.deliver(k, k * dt, max_age=dt * (1 - 1e-6))
        got = {(li["src"], i): li["state"] for i, lst in inputs.items() for li in lst}
        for e in sc.topologies[sched.topology_at(k)].edges:
            j, i = int(e[0]), int(e[1])
            ek = f"{j}->{i}"
            cut = 1.0 <= k * dt < 1.5 and ((j <= 3) != (i <= 3))
            if cut:
                assert (j, i) not in got and all((a, b) != (j, i) for a, b, _ in edges)
                continue
            lost = (j, i) in {(0, 1), (1, 2), (3, 4), (5, 6)} and draws.uniform(42, f"netem/loss/{ek}", k)[()] < 0.2
            lost = lost or ((j, i) == (3, 5) and bool(ge_lost[k]))
            d = 1 + int(np.floor(draws.uniform(42, f"netem/delay/{ek}", k)[()] * 3))
            if lost or k - d < 0:
                want_drop[ek] = want_drop.get(ek, 0) + 1
                assert (j, i) not in got
            else:
                want_del[ek] = want_del.get(ek, 0) + 1
                assert got[(j, i)] == [float(j), float(k - d)]  # the state stamped k − delay
        net.prune(k * dt, 1.0 + net.max_delay_s())
    assert net.delivered == want_del and net.dropped == want_drop
    assert sum(want_drop.values()) > 500 and want_drop["3->5"] > 100  # the impairments did act


def test_a_command_draws_what_the_same_scenario_entry_draws_and_heal_restores_the_scenario():
    dt = 0.001
    sc_lossy = scenario({"loss": {"p": 0.3}, "delay": {"ticks": 3}})
    sc_clean = scenario({})

    def run(sc, cmds, n=1500, at=0):
        net = NetemLogic(sc, build_schedule(sc, 20.0), dt=dt)
        for k in range(n):
            if k == at:
                for c in cmds:
                    assert net.command(c).ok
            _feed(net, k, dt)
            net.deliver(k, k * dt, max_age=dt * (1 - 1e-6))
        return net

    scen = run(sc_lossy, [])
    cmd = run(sc_clean, [NetemCommand(op="loss", edges="all", p=0.3, delay_ms=3.0)])
    assert cmd.dropped == scen.dropped and cmd.delivered == scen.delivered and sum(scen.dropped.values()) > 2000
    # a command on one link replaces the scenario's loss and delay there only
    one_link = run(sc_lossy, [NetemCommand(op="loss", edges=[[0, 1]], p=0.0)])
    assert "0->1" not in one_link.dropped and one_link.dropped["1->2"] == scen.dropped["1->2"]
    # heal drops what the commands set: the scenario's own network again, with its own draws
    healed = run(sc_lossy, [NetemCommand(op="loss", edges="all", p=0.0), NetemCommand(op="heal")])
    assert healed.dropped == scen.dropped
    state = healed.state()
    assert state["network"]["loss"]["p"] == 0.3 and state["default_link"]["p"] == 0.0
    assert healed.loss_map() == {"*": 0.3}


def test_a_scenario_partition_is_a_cut_not_a_drop():
    sc = scenario({"partitions": [{"groups": [[0, 1, 2, 3], [4, 5, 6]], "start_s": 0.01, "stop_s": 0.02}]})
    net = NetemLogic(sc, build_schedule(sc, 20.0), dt=0.001)
    for k in range(30):
        _feed(net, k, 0.001)
        _, edges, _ = net.deliver(k, k * 0.001, max_age=0.001 * (1 - 1e-6))
        cut = 10 <= k < 20
        assert ((3, 4) in {(j, i) for j, i, _ in edges}) == (not cut)
        assert (net.mode == "partition") == cut
    assert net.dropped == {} and net.delivered["3->4"] == 20


# --------------------------------------------------------------------------------------------
# The simulator's information pattern is netem's lockstep delivery rule


def _lockstep_in_process(d, n_ticks, every):
    """The lockstep swarm's data path without Zenoh: each agent's AgentLogic (the process's own
    step), netem's NetemLogic deciding what it hears, the leader's exosystem and the adversary's
    y^c = y + y^a; E and the estimator error sampled as `phalanx up --json` computes them."""
    from agents.logic import AgentLogic

    sc = d.scenario
    dt = sc.timing.dt
    ids = sc.follower_ids
    agents = {i: AgentLogic(sc, d, sc.controller.method, dt, i) for i in ids}
    p = agents[ids[0]].p
    net = NetemLogic(sc, build_schedule(sc, n_ticks * dt), dt=dt)
    exo = LeaderExosystem(np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float), dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    att = {i: AttackSchedule.from_attacks([a for a in sc.attacks if a.agent == i], p, None, []) for i in ids}
    C0 = np.array(sc.leader_dynamics.C0, float)
    E, est = [], []
    for k in range(n_ticks + 1):
        t = k * dt
        if k % every == 0:
            sw = {i: agents[i].swarm for i in ids}
            y = np.array([agents[i].output() for i in ids])
            yh = np.array([sw[i].formation_output(agents[i].z)[0] for i in ids])
            zeta = np.array([sw[i].zeta(agents[i].z)[0] for i in ids])
            _, e_, s_, _ = swarm_metrics(y, yh, xl, zeta, sc.gammas(), C0)
            E.append(e_)
            est.append(s_)
        if k == n_ticks:
            break
        for i in ids:
            net.observe(i, t, agents[i].swarm.zeta(agents[i].z)[0].tolist())
        for n_, ld in enumerate(sc.leaders):
            net.observe(ld.id, t, xl[n_].tolist())
        _, _, inputs = net.deliver(k, t, max_age=dt * (1 - 1e-6))
        for i in ids:
            a = agents[i]
            yc = a.output() + att[i].value(np.array([t]))[0]
            s = np.zeros(a.r)
            dd = 0.0
            for li in inputs[i]:
                s = s + li["weight"] * np.asarray(li["state"], float)
                dd += li["weight"]
            a.z = a.swarm.step(t, a.z, yc[None], s[None], np.array([dd]))
        xl = exo.step(xl)
    return np.array(E), np.array(est), net


IMPAIRED = {
    "loss": {"model": "bernoulli", "p": 0.3},
    "delay": {"ticks": 2, "jitter_ticks": 1},
    "partitions": [{"groups": [[0, 1, 2, 3], [4, 5, 6]], "start_s": 0.3, "stop_s": 0.5}],
    "impairments": [{"model": "gilbert-elliott", "edges": [[1, 3]], "p_good_bad": 0.05, "p_bad_good": 0.2}],
}


def test_simulate_equals_netems_lockstep_rule_under_impairments(case1_design):
    sc = scenario(IMPAIRED, seed=7)
    d = dataclasses.replace(case1_design, scenario=sc)
    r = simulate(d, duration_s=1.0, sample_s=0.01)
    assert r.extra["stepper"] == "ticks"
    E, est, net = _lockstep_in_process(d, 1000, 10)
    assert np.max(np.abs(E - r.E)) < 1e-9 and np.max(np.abs(est - r.estimator_error)) < 1e-9
    assert sum(net.dropped.values()) > 1000  # the impairments acted
    # and they matter: the same run without them differs by far more than round-off
    clean = simulate(case1_design, duration_s=1.0, sample_s=0.01)
    assert np.max(np.abs(clean.estimator_error - r.estimator_error)) > 1e-3


def test_no_impairments_keep_the_fast_steppers_and_the_numbers(case1_design):
    base = simulate(case1_design, duration_s=2.0)
    inert = dataclasses.replace(case1_design, scenario=scenario({"loss": {"p": 0.0}, "delay": {"ticks": 0}}))
    same = simulate(inert, duration_s=2.0)
    assert base.extra["stepper"] == same.extra["stepper"] == "events"
    assert np.array_equal(base.E, same.E) and np.array_equal(base.estimator_error, same.estimator_error)


def test_under_impairments_the_jumping_steppers_say_why(case1_design):
    d = dataclasses.replace(case1_design, scenario=scenario({"loss": {"p": 0.1}}))
    for stepper in ("events", "blocks"):
        with pytest.raises(ValueError, match=r"network impairs links tick by tick \(network.loss \(bernoulli\)\)"):
            simulate(d, duration_s=0.1, stepper=stepper)


def test_a_delay_delivers_the_neighbours_old_state(case1_design):
    """With every link late by 5 ticks and nothing lost, the neighbour sums are those of the clean
    run 5 ticks back: the first 5 ticks hear nothing."""
    from phalanx.core.network import NeighbourSums

    sc = scenario({"delay": {"ticks": 5}})
    net = build_network(sc.network, seed=0, dt=sc.timing.dt)
    topo = {"A": [(0, 1, 1.0), (1, 2, 2.0), (2, 3, 1.0)]}
    sums = NeighbourSums(net, topo, [1, 2, 3], [0], 2)
    states = np.random.default_rng(0).normal(size=(40, 4, 2))  # rows: followers 1..3, leader 0
    for k in range(40):
        s, dd = sums(k, "A", states[k, :3], states[k, 3:])
        if k < 5:
            assert np.all(s == 0) and np.all(dd == 0)
        else:
            old = states[k - 5]
            assert np.allclose(s, [old[3], 2 * old[0], old[1]]) and np.array_equal(dd, [1.0, 2.0, 1.0])


# --------------------------------------------------------------------------------------------
# Sweeps vary network.*


def test_a_sweep_over_network_loss_p_runs_and_more_loss_slows_convergence(tmp_path, case1_design):
    from phalanx.core.sweep import load_sweep, plan_sweep, result_metrics

    f = tmp_path / "loss.yaml"
    f.write_text("base: paper-case1\nmethods: [resilient]\nduration_s: 20\ngrid:\n  network.loss.p: [0.0, 0.5, 0.9]\n")
    plan = plan_sweep(load_sweep(f))
    assert [r.params for r in plan.runs] == [{"network.loss.p": p} for p in (0.0, 0.5, 0.9)]
    assert len(plan.designs) == 1  # the network is no design input: designed once
    assert [r.scenario.network.loss.params["p"] for r in plan.runs] == [0.0, 0.5, 0.9]
    assert len({r.run_hash for r in plan.runs}) == 3
    rows = []
    for run in plan.runs:
        res = simulate(dataclasses.replace(case1_design, scenario=run.scenario), run.method)
        rows.append((res.extra["stepper"], result_metrics(res), res))
    assert [s for s, _, _ in rows] == ["events", "ticks", "ticks"]
    est = [m["estimator_error_final"] for _, m, _ in rows]
    est_rate = [m["estimator_rate"] for _, m, _ in rows]
    rate = [m["rate"] for _, m, _ in rows]
    # losing the leader's and the neighbours' states slows the leader estimator (it integrates its
    # correction only on the ticks a link delivers) and with it the formation: the estimator's
    # error at 20 s grows with p, and both decay rates fall with p (lossless 0.072 and 0.100 /s,
    # p = 0.9 about 0.004 and 0.009 /s), still converging
    assert est[0] < est[1] < est[2], est
    assert est_rate[0] > est_rate[1] > est_rate[2] > 0, est_rate
    assert rate[0] > rate[1] > rate[2] > 0, rate
    assert rate[2] < 0.25 * rate[0] and est_rate[2] < 0.25 * est_rate[0]
    assert all(m["outcome"] == "converges" for _, m, _ in rows)


def test_the_sweep_command_runs_a_network_sweep(tmp_path):
    import subprocess
    import sys

    f = tmp_path / "loss.yaml"
    f.write_text(
        "base: paper-case1\nmethods: [resilient]\nduration_s: 2\nsample_s: 0.05\n"
        "grid:\n  network.loss.p: [0.0, 0.6]\n  network.delay.ticks: [0, 3]\n"
    )
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "phalanx", "sweep", str(f), "--out", str(out), "--workers", "1"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    import pyarrow.parquet as pq

    t = pq.read_table(out / "results.parquet").to_pylist()
    assert sorted((row["network.loss.p"], row["network.delay.ticks"]) for row in t) == [
        (0.0, 0),
        (0.0, 3),
        (0.6, 0),
        (0.6, 3),
    ]
    by = {(row["network.loss.p"], row["network.delay.ticks"]): row for row in t}
    assert len({row["estimator_error_final"] for row in t}) == 4  # four different runs
    assert by[(0.6, 0)]["estimator_error_final"] > by[(0.0, 0)]["estimator_error_final"]


def test_a_bad_network_value_in_a_sweep_is_one_line(tmp_path):
    from phalanx.core.sweep import SweepError, load_sweep, plan_sweep

    f = tmp_path / "bad.yaml"
    f.write_text("base: paper-case1\nmethods: [resilient]\ngrid:\n  network.loss.p: [0.1, 1.5]\n")
    with pytest.raises(SweepError) as err:
        plan_sweep(load_sweep(f))
    assert str(err.value) == (
        f"{f}: grid.network.loss.p[1] = 1.5: network.loss.p: Input should be less than or equal to 1"
    )


# --------------------------------------------------------------------------------------------
# Bad values: one line naming the field, exit 2


BAD = [
    ({"loss": {"p": 1.5}}, "network.loss.p: Input should be less than or equal to 1"),
    ({"loss": {"model": "laser"}}, "network.loss.model: unknown impairment 'laser' (installed: bernoulli,"),
    ({"loss": {"model": "no_such_module:X"}}, "network.loss.model: impairment 'no_such_module:X' cannot be imported"),
    ({"loss": {"model": "phalanx.core.network:NetworkModel"}}, "network.loss.model: impairment"),
    ({"delay": {"tics": 2}}, "network.delay.tics: unknown field"),
    ({"delay": {"ticks": -1}}, "network.delay.ticks: Input should be greater than or equal to 0"),
    ({"delay": {"ticks": 1.5}}, "network.delay.ticks: Input should be a valid integer"),
    ({"loss": {"p": 0.1, "edges": [[2, 1]]}}, "network.loss.edges[0]: 2->1 is not an edge of any topology"),
    ({"loss": {"p": 0.1, "edges": [[0, 1, 2]]}}, "network.loss.edges[0]: expected [from, to], got 3 numbers"),
    ({"loss": {"p": 0.1, "edges": []}}, "network.loss.edges: is empty"),
    (
        {"partitions": [{"groups": [[1, 2], [42]]}]},
        "network.partitions[0].groups[1][0]: agent 42 is not in the scenario",
    ),
    ({"partitions": [{"groups": [[1, 2], [2]]}]}, "network.partitions[0].groups[1][0]: agent 2 is already in group 0"),
    ({"partitions": [{"groups": [[1]], "start_s": 2, "stop_s": 1}]}, "network.partitions[0].stop_s: must be after"),
    ({"partitions": [{}]}, "network.partitions[0].groups: field required"),
    ({"impairments": [{"p": 0.1}]}, "network.impairments[0].model: field required"),
    ({"jitter": 1}, "network.jitter: unknown field"),
]


@pytest.mark.parametrize("net, fragment", BAD, ids=[b[1].split(":")[0] + f"-{n}" for n, b in enumerate(BAD)])
def test_bad_network_is_one_line_naming_the_field(tmp_path, capsys, net, fragment):
    from phalanx.cli.main import main

    data = copy.deepcopy(BASE)
    data["network"] = net
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    rc = main(["simulate", str(f), "--duration", "0.01", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith(f"phalanx: error: {f}: "), err
    assert fragment in err, err
    with pytest.raises(ScenarioError):
        scenario_from_dict(data)


def test_the_json_schema_checks_the_impairments_parameters():
    import jsonschema

    schema = json.loads((ROOT / "docs" / "scenario.schema.json").read_text())
    data = copy.deepcopy(BASE)
    data["network"] = IMPAIRED
    jsonschema.validate(data, schema)
    for net, where in (
        ({"loss": {"p": 1.5}}, "1.5"),
        ({"loss": {"model": "gilbert-elliott", "q": 1}}, "'q'"),
        ({"delay": {"ticks": -2}}, "-2"),
        ({"partitions": [{"groups": "x"}]}, "'x'"),
    ):
        data["network"] = net
        with pytest.raises(jsonschema.ValidationError, match=where):
            jsonschema.validate(data, schema)


def test_an_impairment_of_ones_own_is_a_module_class(tmp_path, monkeypatch, case1_design):
    """One file, named module:Class in the scenario: run by the simulator and by netem alike."""
    (tmp_path / "my_burst.py").write_text(
        "from pydantic import BaseModel, ConfigDict, Field\n"
        "from phalanx.core.network import Impairment\n\n"
        "class Params(BaseModel):\n"
        "    model_config = ConfigDict(extra='forbid')\n"
        "    every: int = Field(ge=1)\n\n"
        "class EveryNth(Impairment):\n"
        "    name = 'every-nth'\n"
        "    summary = 'loses every n-th state'\n"
        "    Params = Params\n\n"
        "    def apply(self, link, k0, k1, effect):\n"
        "        import numpy as np\n"
        "        effect.lost |= np.arange(k0, k1) % self.params.every == 0\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    sc = scenario({"impairments": [{"model": "my_burst:EveryNth", "every": 4, "edges": [[0, 1]]}]})
    net = NetemLogic(sc, build_schedule(sc, 20.0), dt=0.001)
    for k in range(100):
        _feed(net, k, 0.001)
        net.deliver(k, k * 0.001, max_age=0.001 * (1 - 1e-6))
    assert net.dropped == {"0->1": 25}
    d = dataclasses.replace(case1_design, scenario=sc)
    assert simulate(d, duration_s=0.2).extra["stepper"] == "ticks"
    with pytest.raises(ScenarioError, match=r"network.impairments\[0\].every: Input should be greater than or equal"):
        scenario({"impairments": [{"model": "my_burst:EveryNth", "every": 0}]})


def test_network_model_effect_combines_in_any_order():
    a = bind("loss", LossSpec.model_validate({"p": 0.4}), seed=3, dt=0.001)
    b = bind("delay", LossSpec.model_validate({"model": "delay", "ticks": 1, "jitter_ticks": 4}), seed=3, dt=0.001)
    e1 = NetworkModel([a, b]).effect((0, 1), 0, 500)
    e2 = NetworkModel([b, a]).effect((0, 1), 0, 500)
    assert np.array_equal(e1.lost, e2.lost) and np.array_equal(e1.delay, e2.delay)
    assert e1.lost.any() and (e1.delay > 1).any()


def test_the_realtime_network_simulator_runs_the_same_impairments(case1_design):
    """simulate_arrivals (--late/--lost) puts the scenario's impairments under its own arrivals:
    with every message on time it is simulate under the impairments, to round-off."""
    from phalanx.core.netsim import Arrivals, simulate_arrivals

    d = dataclasses.replace(case1_design, scenario=scenario(IMPAIRED, seed=3))
    a = simulate_arrivals(d, arrivals=Arrivals(), duration_s=0.5)
    b = simulate(d, duration_s=0.5)
    assert np.max(np.abs(a.E - b.E)) < 1e-12 and np.max(np.abs(a.estimator_error - b.estimator_error)) < 1e-12
    assert np.max(np.abs(b.E - simulate(case1_design, duration_s=0.5).E)) > 1e-6
