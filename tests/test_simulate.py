"""The reference simulator: convergence to the continuous-time model, and the paper's claims."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from phalanx.cli.main import main
from phalanx.core.design import design
from phalanx.core.dynamics import Swarm
from phalanx.core.simulate import fit_rate, simulate

METHODS = ("resilient", "paper", "no-compensation", "standard")


def continuous_closed_loop(d, T: float):
    """Independent continuous-time closed loop (resilient method) under one fixed topology.

    Written from the paper's equations (DistributedLeaderEstimator, ResilientObserver, the
    internal-model attack estimator of MATH.md §4, ResilientDistributedSensorAlgorithm), not
    from phalanx.core.dynamics, and integrated by solve_ivp with tight tolerances.
    """
    sc = d.scenario
    A0 = np.array(sc.leader_dynamics.A0)
    C0 = np.array(sc.leader_dynamics.C0)
    g = d.graphs["G1"]
    Adj, b = g.adjacency, g.leader_adjacency[:, 0]
    agents = d.agents
    slopes = {a.agent: np.array(a.signal.slope) for a in sc.attacks}
    sizes = [(a.n, a.p, a.nh) for a in agents]
    offs = []
    k = 0
    for n, p, nh in sizes:
        offs.append(k)
        k += n + n + p + p + 2 + nh
    total = k + 2

    def unpack(s, i):
        n, p, nh = sizes[i]
        o = offs[i]
        parts = np.split(s[o : o + 2 * n + 2 * p + 2 + nh], np.cumsum([n, n, p, p, 2])[:])
        return parts  # x, xh, ya, r, zeta, h

    def f(t, s):
        out = np.zeros_like(s)
        x0 = s[-2:]
        zetas = [unpack(s, i)[4] for i in range(len(agents))]
        for i, a in enumerate(agents):
            x, xh, ya, r, zeta, h = unpack(s, i)
            yc = a.C @ x + slopes.get(a.id, 0) * t
            yt = yc - a.C @ xh - ya
            u = a.K1 @ xh + a.K2 @ zeta + a.K3 @ h
            xi = sum(Adj[i, j] * (zeta - zetas[j]) for j in range(len(agents))) + b[i] * (zeta - x0)
            parts = [
                a.A @ x + a.B @ u,
                a.A @ xh + a.B @ u + a.L_im @ yt,
                a.M_im @ yt + r,
                a.N[0] @ yt,
                A0 @ zeta - d.K0 @ C0 @ xi,
                a.Ah @ h,
            ]
            o = offs[i]
            out[o : o + len(np.concatenate(parts))] = np.concatenate(parts)
        out[-2:] = A0 @ x0
        return out

    s0 = np.zeros(total)
    for i, a in enumerate(agents):
        f_ = sc.follower(a.id)
        n, p, nh = sizes[i]
        vals = [f_.x0, f_.xhat0, f_.ya_hat0, [0.0] * p, f_.zeta0, f_.h0]
        s0[offs[i] : offs[i] + 2 * n + 2 * p + 2 + nh] = np.concatenate([np.asarray(v, float) for v in vals])
    s0[-2:] = sc.leaders[0].x0
    sol = solve_ivp(f, (0, T), s0, method="DOP853", rtol=1e-11, atol=1e-12)
    sT = sol.y[:, -1]
    return np.stack([agents[i].C @ unpack(sT, i)[0] for i in range(len(agents))]), np.stack(
        [unpack(sT, i)[4] for i in range(len(agents))]
    )


def test_converges_to_the_continuous_time_model(case1):
    sc = case1.model_copy(update={"schedule": case1.schedule.model_copy(update={"segments": [("G1", 100.0)]})})
    d = design(sc)
    T = 2.0
    y_ref, z_ref = continuous_closed_loop(d, T)
    errs, ys = [], []
    for dt in (1e-3, 5e-4, 2.5e-4):
        r = simulate(d, "resilient", duration_s=T, dt=dt, sample_s=0.01)
        assert r.times[-1] == pytest.approx(T)
        ys.append(r.y[:, -1])
        errs.append(np.abs(r.y[:, -1] - y_ref).max())
    # zero-order hold of the sampled inputs: the error is first order in dt ...
    for e1, e2 in zip(errs, errs[1:], strict=False):
        assert 0.45 < e2 / e1 < 0.55, errs
    # ... so Richardson extrapolation of the last two runs lands on the continuous model
    rich = 2 * ys[2] - ys[1]
    assert np.abs(rich - y_ref).max() < 0.02 * errs[-1]
    assert errs[-1] < 0.005 * np.abs(y_ref).max()


def test_rk4_closed_form_equals_four_stages(case1_design):
    """The linear closed form of Swarm.step is the RK4 step, computed the long way here."""
    sw = Swarm(case1_design, "resilient", integrator="rk4")
    rng = np.random.default_rng(0)
    z = rng.standard_normal(sw.z0.shape)
    yc = rng.standard_normal((6, 2))
    s = rng.standard_normal((6, 2))
    dvec = np.array([1.0, 1, 2, 1, 2, 1])
    h = sw.dt
    # corrections formed at the tick and held: ỹ_k, ξ_k
    y_tilde = yc - np.einsum("gij,gj->gi", sw.Y, z)
    c = (
        np.einsum("gij,gj->gi", sw.J, y_tilde)
        + np.einsum("gij,gj->gi", sw.E, s)
        - dvec[:, None] * np.einsum("gij,gj->gi", sw.Dz, z)
    )

    def f(zz):
        return np.einsum("gij,gj->gi", sw.F, zz) + c

    k1 = f(z)
    k2 = f(z + h / 2 * k1)
    k3 = f(z + h / 2 * k2)
    k4 = f(z + h * k3)
    want = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(sw.step(0.0, z, yc, s, dvec), want, rtol=1e-12, atol=1e-13)


def test_batch_of_one_equals_the_swarm(case1_design):
    """An agent process steps a batch of one: the same numbers as the whole swarm."""
    full = Swarm(case1_design, "resilient")
    rng = np.random.default_rng(1)
    z = full.z0 + 0.1 * rng.standard_normal(full.z0.shape)
    yc, s, dvec = rng.standard_normal((6, 2)), rng.standard_normal((6, 2)), np.array([1.0, 1, 2, 1, 2, 1])
    zf = full.step(0.3, z, yc, s, dvec)
    for k, i in enumerate(case1_design.scenario.follower_ids):
        one = Swarm(case1_design, "resilient", ids=[i])
        nz = one.layout.nz
        # the batch of one has its own (unpadded) layout: compare the named blocks
        z1 = np.zeros((1, nz))
        for name, sl in one.layout.slices.items():
            size = sl.stop - sl.start
            z1[0, sl] = z[k, full.layout.slices[name].start : full.layout.slices[name].start + size]
        out = one.step(0.3, z1, yc[k : k + 1], s[k : k + 1], dvec[k : k + 1])
        for name, sl in one.layout.slices.items():
            size = sl.stop - sl.start
            fs = full.layout.slices[name].start
            np.testing.assert_allclose(out[0, sl], zf[k, fs : fs + size], rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def case1_runs(case1_design):
    return {m: simulate(case1_design, m, duration_s=60.0) for m in METHODS}


def test_leader_estimator_converges_exponentially(case1_runs, case1_design):
    r = case1_runs["resilient"]
    rate = fit_rate(r.times, r.estimator_error, 5.0, 60.0)
    assert rate > 0.05
    assert r.estimator_error[-1] < 0.05 * r.estimator_error[0]
    # the estimator does not depend on the method
    np.testing.assert_allclose(case1_runs["standard"].estimator_error, r.estimator_error, rtol=1e-9)


def test_resilient_converges_under_unbounded_ramps(case1_runs):
    r = case1_runs["resilient"]
    assert r.diverged_at is None
    assert r.E_at(60) < r.E_at(5) / 100
    assert fit_rate(r.times, r.E, 10.0, 60.0) > 0.05
    # the attack estimate tracks the unbounded injection
    err = np.abs(r.attack_est[:, -1] - r.attack_true[:, -1]).max()
    assert err < 0.01 * np.abs(r.attack_true[:, -1]).max()


def test_paper_method_diverges_on_case1(case1_runs):
    r = case1_runs["paper"]
    assert r.E_at(20) > 1e20
    assert fit_rate(r.times, r.E, 5.0, 20.0) < -3.0  # grows at about +5 /s


def test_paper_method_diverges_without_attack(case1_design):
    sc = case1_design.scenario.model_copy(update={"attacks": []})
    r = simulate(design(sc), "paper", duration_s=15.0)
    assert r.E_at(15) > 1e10


def test_no_compensation_settles_at_an_offset(case1_runs):
    r = case1_runs["no-compensation"]
    tail = r.E[(r.times >= 40)]
    assert tail.min() > 0.5
    assert (tail.max() - tail.min()) / tail.mean() < 0.5
    assert r.E_at(60) > 50 * case1_runs["resilient"].E_at(60)


def test_standard_grows_without_bound(case1_runs):
    r = case1_runs["standard"]
    assert r.E_at(60) > 2.5 * r.E_at(20) > 2.5 * r.E_at(10)
    # linear growth: equal increments over equal intervals
    inc1, inc2 = r.E_at(40) - r.E_at(20), r.E_at(60) - r.E_at(40)
    assert 0.7 < inc2 / inc1 < 1.3


def test_stable_agents_paper_converges_as_certified(stable_design):
    assert all(a["paper_compensation_certified"] for a in stable_design.certificate["agents"])
    r = simulate(stable_design, "paper", duration_s=60.0)
    assert r.diverged_at is None
    assert r.E_at(60) < 0.01 * r.E_at(5)


def test_containment_converges_to_the_convex_combination(case2_design):
    r = simulate(case2_design, "resilient", duration_s=60.0)
    assert r.estimator_error[-1] < 0.05 * r.estimator_error[0]
    # every follower at its offset around Σ γ_k y_k
    final = np.linalg.norm(r.tracking_error[:, -1], axis=1)
    initial = np.linalg.norm(r.tracking_error[:, 0], axis=1)
    assert np.all(final < 0.02 * initial.max())
    # the reference is the leaders' average (γ = 1/3)
    np.testing.assert_allclose(r.reference_y[-1], r.leader_y[:, -1].mean(axis=0), atol=1e-12)


def test_cli_simulate_json_and_plots(tmp_path, capsys):
    out = tmp_path / "out.json"
    figs = tmp_path / "figs"
    rc = main(
        [
            "simulate",
            "paper-case1",
            "--method",
            "all",
            "--duration",
            "1",
            "--json",
            str(out),
            "--plots",
            str(figs),
            "--quiet",
        ]
    )
    assert rc == 0
    j = json.loads(out.read_text())
    assert set(j) == set(METHODS)
    one = j["resilient"]
    assert {"scenario", "method", "dt", "times", "E", "estimator_error", "tracking_error", "attack", "topology"} <= set(
        one
    )
    assert len(one["times"]) == 101 and one["times"][-1] == pytest.approx(1.0)
    assert set(one["tracking_error"]) == {str(i) for i in range(1, 7)}
    assert len(one["attack"]["3"]["true"][-1]) == 2
    assert one["attack"]["3"]["true"][-1] == pytest.approx([0.3, 0.6])
    names = {p.name for p in figs.iterdir()}
    assert {
        "attacks.png",
        "estimator_error.png",
        "formation.png",
        "tracking_error.png",
        "performance_index.png",
        "topology.png",
        "attack_estimates.png",
    } <= names
    for p in figs.iterdir():
        assert p.stat().st_size > 10_000


def test_topology_follows_the_schedule(case1_design):
    r = simulate(case1_design, "resilient", duration_s=4.0, sample_s=0.01)
    topo = dict(zip(np.round(r.times, 2), r.topology, strict=True))
    assert topo[0.0] == "G1" and topo[1.89] == "G1"
    assert topo[1.9] == "G2" and topo[1.94] == "G2"
    assert topo[1.95] == "G1" and topo[3.95] == "G3"


def test_one_sample_grid_rule_every_tick_when_dt_is_longer_than_sample_s(tmp_path, capsys):
    """simulate, sweeps and phalanx up sample on scenario.sample_every / sample_period: every tick
    when dt > sample_s (issue 21: `simulate paper-case1 --dt 0.05` exited 2 while `up --rate 20`
    sampled every tick)."""
    from phalanx.core.scenario import load_scenario, sample_every, sample_period, scenario_from_dict
    from phalanx.shell.context import SwarmContext
    from phalanx.shell.settings import AgentSettings

    assert (sample_every(0.01, 0.05), sample_period(0.01, 0.05)) == (1, 0.05)
    assert (sample_every(0.02, 0.01), sample_period(0.02, 0.01)) == (2, 0.02)
    # phalanx simulate --dt 0.05 (paper-case1's sample_s is 0.01): every tick
    out = tmp_path / "s.json"
    assert main(["simulate", "paper-case1", "--dt", "0.05", "--duration", "1", "--json", str(out), "--quiet"]) == 0
    times = json.loads(out.read_text())["times"]
    assert len(times) == 21 and np.allclose(np.diff(times), 0.05), times
    # a scenario whose dt is longer than its sample_s loads and samples every tick (a sweep's grid too)
    sc = load_scenario("paper-case1")
    assert sc.timing.sample_s == 0.01
    coarse = scenario_from_dict(
        {**sc.model_dump(mode="json"), "timing": {**sc.timing.model_dump(), "dt": 0.05, "duration_s": 1.0}}
    )
    r = simulate(design(coarse), "resilient")
    assert np.allclose(r.times, times)
    # phalanx up at 20 Hz (its children's context): the same grid
    ctx = SwarmContext.of(AgentSettings.build(scenario="paper-case1", id=1, mode="realtime", rate=20.0))
    assert (ctx.timing.every, ctx.timing.sample_s) == (1, 0.05)
