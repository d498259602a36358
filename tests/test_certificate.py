"""The certificate of the loop that runs: sampled-data stability, attack frequency response, and
the smaller checks (worst-interval share, solver notes, rate-fit windows), each against the
simulator or an independent computation."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from phalanx.cli.main import main
from phalanx.core.certificate import Certificate
from phalanx.core.design import certify_compensation, design
from phalanx.core.frequency import transfer_matrix
from phalanx.core.method import agent_systems
from phalanx.core.ratefit import fit_rate, fit_rate_window, quiet_window
from phalanx.core.sampled import error_loops, hold_map, max_stable_dt
from phalanx.core.scenario import load_scenario, scenario_from_dict
from phalanx.core.simulate import simulate

# a chain with distinct in-degrees: H is diagonalisable, so the slowest mode decays at exactly
# its rate (on the paper's G1 four nodes share in-degree 1 along one path: a Jordan block, and
# the error decays as t³ρ^k, an apparent 0.184 /s against the 0.2447 /s of its spectral radius)
CHAIN = {"edges": [[0, 1, 1.0], [1, 2, 1.5], [2, 3, 2.0], [3, 4, 2.5], [4, 5, 3.0], [5, 6, 3.5]]}


def case1_data(**timing) -> dict:
    data = load_scenario("paper-case1").model_dump(mode="json", exclude_none=True)
    data["topologies"] = {"C": CHAIN}
    data["schedule"] = {"segments": [["C", 1000.0]]}
    data["attacks"] = []
    data["timing"] = {"dt": 0.001, "duration_s": 80.0, "sample_s": 0.01, **timing}
    return data


def decay_rate_of_peaks(t: np.ndarray, y: np.ndarray, t0: float, t1: float) -> float:
    """Exponential rate through the local maxima of y (a damped oscillation's envelope)."""
    m = (t >= t0) & (t <= t1)
    tt, ly = t[m], np.log(y[m])
    pk = np.flatnonzero((ly[1:-1] > ly[:-2]) & (ly[1:-1] >= ly[2:])) + 1
    assert pk.size >= 8
    return float(-np.polyfit(tt[pk], ly[pk], 1)[0])


# ---------------------------------------------------------------------------------------------
# Sampled data


def test_error_loop_one_tick_equals_the_swarm_step(case1_design):
    """The certificate's per-agent one-tick map is the simulator's: every method's own loop (its
    declared blocks but ζ and h), with the references at zero, steps as Swarm.step does, and its
    tracking error is C x."""
    from phalanx.core.dynamics import Swarm

    d = case1_design
    rng = np.random.default_rng(3)
    for method in ("resilient", "no-compensation", "standard"):
        sw = Swarm(d, method)
        sl = sw.layout.slices
        z = sw.z0 + rng.standard_normal(sw.z0.shape)
        # the references at zero: no leader estimate, no formation, nothing heard
        z[:, sl["zeta"]] = 0.0
        z[:, sl["h"]] = 0.0
        ya = rng.standard_normal((6, 2))
        y = sw.output(z)
        z1 = sw.step(0.0, z, y + ya, np.zeros((6, 2)), np.zeros(6))
        assert np.all(z1[:, sl["zeta"]] == 0.0) and np.all(z1[:, sl["h"]] == 0.0)
        for lp in error_loops(agent_systems(d, method), method):
            Ad, Bd = hold_map(lp.F, lp.J, lp.Cy, sw.dt)
            for g, aid in enumerate(lp.ids):
                k = sw.ids.index(aid)
                mdl = sw.local_models[k]
                pos = np.concatenate(
                    [np.arange(sl[b].start, sl[b].start + n) for b, n in mdl.blocks if b not in ("zeta", "h")]
                )
                got = Ad[g] @ z[k, pos] + Bd[g] @ ya[k]
                np.testing.assert_allclose(got, z1[k, pos], rtol=1e-9, atol=1e-9)
                np.testing.assert_allclose(lp.Ce[g] @ z[k, pos], y[k], rtol=1e-12, atol=1e-12)


def test_sampled_spectral_radius_matches_the_simulated_decay():
    """ρ of the one-tick maps = the per-tick decay the simulator shows, on a fixed topology (1 %)."""
    data = case1_data()
    d = design(scenario_from_dict(data))
    sd = d.certificate["sampled_data"]
    assert sd["dt"] == 0.001
    rho_lead = sd["methods"]["resilient"]["per_topology"]["C"]["leader_spectral_radius"]
    r = simulate(d, "resilient")
    measured = decay_rate_of_peaks(r.times, r.estimator_error, 40.0, 80.0)
    assert measured == pytest.approx(-math.log(rho_lead) / 0.001, rel=0.01)
    # an agent's own loop: the leader estimate exact from the start, no-compensation's slowest
    # agent (printed L, M: poles -0.118 ± 1.08j) sets the decay of its tracking error
    for f in data["followers"]:
        f["zeta0"] = list(data["leaders"][0]["x0"])
    d2 = design(scenario_from_dict(data))
    row = d2.certificate["sampled_data"]["methods"]["no-compensation"]["agents"]["1"]
    r2 = simulate(d2, "no-compensation")
    e1 = np.linalg.norm(r2.tracking_error[0], axis=1)
    measured = decay_rate_of_peaks(r2.times, e1, 40.0, 80.0)
    assert measured == pytest.approx(-math.log(row["spectral_radius"]) / 0.001, rel=0.01)
    # the two are the certificate's largest radii for those methods
    assert rho_lead == pytest.approx(sd["methods"]["resilient"]["max_spectral_radius"], abs=1e-15)
    assert row["spectral_radius"] == d2.certificate["sampled_data"]["methods"]["no-compensation"]["max_spectral_radius"]


def test_max_stable_dt_is_where_the_sampled_loop_turns_unstable():
    """design's largest stable dt splits simulations that converge from ones that blow up."""
    data = case1_data(duration_s=60.0, sample_s=0.5)
    sc = scenario_from_dict(data)
    d = design(sc)
    h = max_stable_dt(d, "resilient")
    assert h == d.certificate["sampled_data"]["methods"]["resilient"]["max_stable_dt"]
    assert 0.01 < h < 1.0
    below = design(sc, dt=0.97 * h).certificate["sampled_data"]["methods"]["resilient"]
    above = design(sc, dt=1.03 * h).certificate["sampled_data"]["methods"]["resilient"]
    assert below["stable"] and below["max_spectral_radius"] < 1
    assert not above["stable"] and above["max_spectral_radius"] > 1
    r_ok = simulate(design(sc, dt=0.97 * h), "resilient", dt=0.97 * h, sample_s=0.97 * h)
    r_bad = simulate(design(sc, dt=1.03 * h), "resilient", dt=1.03 * h, sample_s=1.03 * h)
    assert r_ok.diverged_at is None and r_ok.E[-1] < 1e-3 * r_ok.E[0]
    assert r_bad.diverged_at is not None or r_bad.E[-1] > r_bad.E[0]


def paper_gamma_scenario(duration_s: float) -> dict:
    """One Hurwitz agent whose compensation LMI holds with a large Γ: a slow residual channel
    (L = M = 0.002-0.003 I) needs Γ ≈ 1/(2m) to be strictly positive real (‖Γ‖ ≈ 8900)."""
    return {
        "name": "large-gamma",
        "leader_dynamics": {"A0": [[1.0, -3.0], [2.0, -1.0]], "C0": [[1.0, 0.0], [0.0, -3.0]]},
        "leaders": [{"id": 0, "x0": [1.0, -1.0]}],
        "followers": [
            {
                "id": 1,
                "A": [[1.0, 1.0], [-3.0, -2.0]],
                "B": [[0.0], [1.0]],
                "C": [[1.0, 0.0], [0.0, 1.0]],
                "Ah": [[0.0, 1.0], [-1.0, 0.0]],
                "Ch": [[1.0, 0.0], [-1.0, 1.0]],
                "gains": {"L": [[0.003, 0.0], [0.0, 0.003]], "M": [[0.002, 0.0], [0.0, 0.002]]},
                "x0": [0.5, -0.3],
                "xhat0": [0.2, 0.1],
                "zeta0": [1.0, -1.0],
                "h0": [0.0, 1.0],
            },
        ],
        "topologies": {"G1": {"edges": [[0, 1]]}},
        "schedule": {"segments": [["G1", 100.0]]},
        "attacks": [{"agent": 1, "signal": {"kind": "ramp", "slope": [0.1, 0.2]}}],
        "controller": {"method": "paper", "K0": [[0.0339, 0.0524], [-0.0175, -0.1517]]},
        "timing": {"dt": 0.001, "duration_s": duration_s, "sample_s": 0.01},
    }


def test_paper_compensation_certified_in_continuous_time_is_not_at_dt_1ms():
    """The continuous LMI holds, ‖Γ‖·dt ≈ 9: not certified at dt = 1 ms, certified at 0.1 ms, and
    the simulator agrees at both (the adaptive gain's drift at ‖Γ‖·dt/2 per second)."""
    sc = scenario_from_dict(paper_gamma_scenario(2.0))
    d1, d01 = design(sc), design(sc, dt=1e-4)
    a1, a01 = d1.certificate["agents"][0], d01.certificate["agents"][0]
    assert a1["paper_compensation_certified_continuous"] and a01["paper_compensation_certified_continuous"]
    gamma = a1["paper_gamma_norm"]
    assert gamma * 1e-3 > 5
    assert a1["paper_compensation_certified"] is False
    assert a01["paper_compensation_certified"] is True
    assert any("not for the loop sampled at dt = 0.001" in w for w in d1.certificate["warnings"])
    assert not d1.certificate["sampled_data"]["methods"]["paper"]["stable"]
    assert d01.certificate["sampled_data"]["methods"]["paper"]["stable"]
    h = d1.certificate["sampled_data"]["methods"]["paper"]["max_stable_dt"]
    assert 1e-4 < h < 1e-3
    # the simulator: at 1 ms the attack estimate runs away at about the drift rate ...
    r = simulate(d1, "paper")
    err = np.linalg.norm(r.attack_est[0] - r.attack_true[0], axis=1)
    assert err[-1] > 20 * err[np.searchsorted(r.times, 1.0)]
    grow = -fit_rate(r.times, err, 1.5, 2.0)
    assert grow == pytest.approx(a1["paper_sampled"]["drift_rate_per_s"], rel=0.35)
    # ... at 0.1 ms it converges over the same horizon
    r01 = simulate(d01, "paper", dt=1e-4)
    err01 = np.linalg.norm(r01.attack_est[0] - r01.attack_true[0], axis=1)
    assert err01[-1] < 0.5 * err01.max() and r01.times[int(np.argmax(err01))] < 1.0


def test_paper_drift_rate_matches_the_simulated_adaptive_gain(stable_design):
    """ε̂ grows at ‖Γ‖·dt/2 per second in the sampled loop (stable-agents, dt = 5 ms, agent 1)."""
    from phalanx.core import dynamics

    d = stable_design
    dt = 0.005
    sw = dynamics.Swarm(d, "paper", dt=dt)
    eps = sw.layout.slices["eps_hat"]
    sc = d.scenario
    # drive the agents as the simulator does, recording ε̂ (simulate does not report it)
    from phalanx.core.attacks import AttackSchedule
    from phalanx.core.dynamics import LeaderExosystem
    from phalanx.core.schedule import build_schedule

    exo = LeaderExosystem(sw.A0, sw.C0, dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    att = [AttackSchedule.from_attacks([a for a in sc.attacks if a.agent == i], 2) for i in sw.ids]
    timing = sc.timing.model_copy(update={"dt": dt})
    sched = build_schedule(sc.model_copy(update={"timing": timing}), 40.0)
    z = sw.z0.copy()
    t_rec, e_rec = [], []
    for k in range(int(40.0 / dt)):
        t = k * dt
        g = d.graphs[sched.topology_at(k)]
        yc = sw.output(z) + np.stack([a.value(t) for a in att])
        z = sw.step(t, z, yc, g.adjacency @ sw.zeta(z) + g.leader_adjacency @ xl, g.in_degree)
        xl = exo.step(xl)
        if k % 20 == 0:
            t_rec.append(t)
            e_rec.append(np.linalg.norm(z[0, eps]))
    t_rec, e_rec = np.array(t_rec), np.array(e_rec)
    grow = -fit_rate(t_rec, e_rec, 20.0, 40.0)
    want = 0.5 * np.linalg.norm(d.agent(1).paper_G, 2) * dt
    assert grow == pytest.approx(want, rel=0.1)


# ---------------------------------------------------------------------------------------------
# Attack frequency response


def measured_gain(d, method: str, agent: int, f_hz: float, direction: np.ndarray) -> float:
    """Steady-state ‖e_i‖ / ‖y^a_i‖ of a simulated sine (or, at 0 Hz, bias) attack along ``direction``."""
    sc = d.scenario
    if f_hz == 0:
        sig = {"kind": "bias", "value": np.real(direction).tolist()}
    else:
        sig = {
            "kind": "sine",
            "amplitude": np.abs(direction).tolist(),
            "frequency_hz": f_hz,
            "phase": np.angle(direction).tolist(),
        }
    data = sc.model_dump(mode="json", exclude_none=True)
    data["attacks"] = [{"agent": agent, "signal": sig}]
    dd = dataclasses.replace(d, scenario=scenario_from_dict(data))  # attacks do not change the gains
    r = simulate(dd, method)
    k = sc.follower_ids.index(agent)
    t, e = r.times, r.tracking_error[k]
    if f_hz == 0:
        return float(np.linalg.norm(e[-1]) / np.linalg.norm(direction))
    period = 1.0 / f_hz
    n = int(round((30.0 // period) * period / sc.timing.sample_s))
    tt, ee = t[-n:], e[-n:]
    X = np.column_stack([np.sin(2 * np.pi * f_hz * tt), np.cos(2 * np.pi * f_hz * tt), np.ones_like(tt)])
    coef, *_ = np.linalg.lstsq(X, ee, rcond=None)
    return float(np.linalg.norm(coef[0] + 1j * coef[1]) / np.linalg.norm(direction))


@pytest.fixture(scope="module")
def sweep_design():
    data = case1_data(duration_s=90.0)
    for f in data["followers"]:  # start every estimate exact: only the attack's response remains
        f["zeta0"] = list(data["leaders"][0]["x0"])
        f["xhat0"] = list(f["x0"])
    return design(scenario_from_dict(data))


@pytest.mark.parametrize("method", ["resilient", "no-compensation", "standard"])
def test_hinf_and_worst_frequency_match_a_simulated_sine_sweep(sweep_design, method):
    d = sweep_design
    agent = 1
    row = d.certificate["attack_response"][method][str(agent)]
    fw = row["worst_hz"]
    freqs = [0.7 * fw, fw, 1.4 * fw] if fw > 0 else [0.0, 0.05, 0.3]
    gains = []
    for f in freqs:
        if f == 0:
            H = transfer_matrix(agent_systems(d, method, [agent])[0], method, 0.001, np.array([1e-9]))[0].real
        else:
            H = transfer_matrix(agent_systems(d, method, [agent])[0], method, 0.001, np.array([f]))[0]
        _, S, Vh = np.linalg.svd(H)
        g = measured_gain(d, method, agent, f, Vh[0].conj())
        assert g == pytest.approx(S[0], rel=0.05), (f, g, S[0])
        gains.append(g)
    # the sweep peaks where the certificate says, at its H∞
    assert int(np.argmax(gains)) == freqs.index(fw)
    assert gains[freqs.index(fw)] == pytest.approx(row["hinf"], rel=0.05)


def test_resilient_rejects_ramps_standard_integrates_them(case1_design):
    ar = case1_design.certificate["attack_response"]
    for i in map(str, range(1, 7)):
        assert ar["resilient"][i]["dc_gain"] < 1e-9 and ar["resilient"][i]["ramp_offset"] < 1e-9
        assert ar["no-compensation"][i]["dc_gain"] < 1e-9 and ar["no-compensation"][i]["ramp_offset"] > 1e-3
        assert ar["standard"][i]["dc_gain"] > 0.5 and ar["standard"][i]["ramp_offset"] == math.inf
        assert ar["paper"][i]["stable"] is False and ar["paper"][i]["hinf"] == math.inf


# ---------------------------------------------------------------------------------------------
# The certificate object and its JSON


def test_certificate_is_a_typed_mapping_with_the_agreed_json(case1_design):
    c = case1_design.certificate
    assert isinstance(c, Certificate)
    assert c["eta"] == c.eta and c["holds"] is c.holds and "sampled_data" in c
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.eta = 1.0  # type: ignore[misc]
    j = json.loads(json.dumps(case1_design.to_json()))["certificate"]
    sd = j["sampled_data"]
    assert sd["dt"] == 0.001 and isinstance(sd["holds"], bool)
    for m in ("resilient", "paper", "no-compensation", "standard"):
        s = sd["methods"][m]
        assert {"stable", "max_spectral_radius", "max_stable_dt", "per_topology"} <= set(s)
        assert set(s["per_topology"]) == {"G1", "G2", "G3"}
        assert set(j["attack_response"][m]) == {str(i) for i in range(1, 7)}
        for r in j["attack_response"][m].values():
            assert {"hinf", "worst_hz", "dc_gain"} <= set(r)
    assert {"disconnected_share", "disconnected_share_worst", "t_epsilon"} <= set(j)


def test_design_json_holds_every_array_of_an_agent_design(case1_design):
    j = case1_design.to_json()
    for a, ja in zip(case1_design.agents, j["agents"], strict=True):
        for f in dataclasses.fields(a):
            v = getattr(a, f.name)
            if isinstance(v, np.ndarray) or f.name == "observer_poles":
                key = {
                    "residual_zeros": "residual_zeros",
                    "im_model": "im_model",
                    "observer_poles": "observer_poles_by_method",
                }.get(f.name, f.name)
                assert key in ja, f.name
        np.testing.assert_allclose(np.array(ja["paper_G"]), a.paper_G)
        np.testing.assert_allclose(np.array(ja["N"]), a.N)


# ---------------------------------------------------------------------------------------------
# The smaller items


def brute_worst_share(conn: np.ndarray, starts: list[int], dt: float) -> tuple[float, float]:
    """min over tε in ``starts`` of max over t > tε of T^b/T^c on [tε, t), tick by tick."""
    best = (math.inf, math.nan)
    for s in starts:
        c = np.cumsum(conn[s:]) * dt
        b = np.cumsum(~conn[s:]) * dt
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(c > 0, b / c, np.where(b > 0, np.inf, 0.0))
        best = min(best, (float(ratio.max()), s * dt))
    return best


def test_pi_check_uses_the_worst_interval_after_the_slack():
    data = case1_data(duration_s=20.0)
    data["topologies"] = {
        "G1": {"edges": [[0, 1], [1, 2], [1, 3], [2, 3], [3, 4], [3, 5], [4, 5], [5, 6]]},
        "G2": {"edges": [[0, 1]]},
    }
    data["schedule"] = {"segments": [["G1", 2.0], ["G2", 0.5], ["G1", 8.0], ["G2", 0.5], ["G1", 9.0]], "repeat": False}
    d = design(scenario_from_dict(data))
    c = d.certificate
    dt = 0.001
    conn = np.concatenate([np.ones(2000), np.zeros(500), np.ones(8000), np.zeros(500), np.ones(9000)]).astype(bool)
    starts = [0, 2500]  # the connected-segment starts in the first half of the horizon
    worst, t_eps = brute_worst_share(conn, starts, dt)
    assert c["disconnected_share"] == pytest.approx(1.0 / 19.0)
    assert c["disconnected_share_worst"] == pytest.approx(worst, rel=1e-9)
    assert c["disconnected_share_worst"] == pytest.approx(0.5 / 8.0)  # [2.5 s, 11 s)
    assert c["t_epsilon"] == pytest.approx(t_eps) == pytest.approx(2.5)
    # η is computed with the worst share (the π the schedule satisfies), not the total
    alpha, beta = c["alpha"], c["beta"]
    assert c["eta"] == pytest.approx((alpha - worst * beta) / (1 + worst))


def test_solver_warnings_become_notes_not_stderr(capfd, monkeypatch):
    """A badly conditioned LMI (a nearly defective slow mode). Whether Clarabel warns on it
    depends on the CPU's rounding (it did on one machine of this project, not on another), so the
    solver is made to warn as cvxpy does ("Solution may be inaccurate..."), through the real solve."""
    import warnings

    import cvxpy as cp

    real = cp.Problem.solve

    def solve(self, *args, **kwargs):
        warnings.warn("Solution may be inaccurate. Try another solver, adjusting the solver settings.", stacklevel=2)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", solve)
    a = -0.0003
    A = np.array([[a, 1.0], [0.0, a]])
    C = np.eye(2)
    A_rho = np.block([[A, np.zeros((2, 2))], [-2 * C, -2 * np.eye(2)]])
    B_rho = np.vstack([np.zeros((2, 2)), np.eye(2)])
    notes: list[str] = []
    certify_compensation(A_rho, B_rho, np.hstack([C, np.eye(2)]), notes=notes, what="agent 9: compensation LMI")
    out = capfd.readouterr()
    assert out.err == "" and out.out == ""
    assert "agent 9: compensation LMI: CLARABEL warned: Solution may be inaccurate" in notes, notes


def test_rate_fit_window_leaves_out_attack_and_schedule_events():
    data = case1_data(duration_s=20.0)
    data["attacks"] = [{"agent": 1, "signal": {"kind": "bias", "value": [1.0, 1.0]}, "start_s": 0.0, "stop_s": 12.0}]
    sc = scenario_from_dict(data)
    a, b, why = quiet_window(sc, 20.0)
    assert (a, b) == (12.0, 20.0) and why == "free of attack and schedule events"
    r = simulate(design(sc), "no-compensation")
    fit = fit_rate_window(r.times, r.E, sc)
    assert fit.t_from == 12.0 and "free of attack" in fit.describe()
    # the old window [T/4, T] takes in the stop: a rate that is not the loop's
    assert abs(fit_rate(r.times, r.E, 5.0, 20.0) - fit.rate) > 0.2 * abs(fit.rate)
    # Case 1's schedule switches every ~2 s: the window spans whole periods instead
    a, b, why = quiet_window(load_scenario("paper-case1"), 20.0)
    assert b == 20.0 and (b - a) % 4.0 == pytest.approx(0.0, abs=1e-9) and "whole periods" in why


def test_design_cli_prints_the_sampled_certificate_and_writes_the_bode_figure(tmp_path, capsys):
    assert main(["design", "paper-case1", "--rate", "500", "--plots", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "Sampled-data loop at dt = 0.002 s" in out.out
    for m in ("resilient", "paper", "no-compensation", "standard"):
        assert any(line.strip().startswith(m) and "Hz)" in line or "none" in line for line in out.out.splitlines())
    assert "Attack → tracking-error gain" in out.out
    fig = tmp_path / "attack_response.png"
    assert fig.exists() and fig.stat().st_size > 20_000
    assert main(["design", "paper-case1", "--json", "--dt", "0.004"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["certificate"]["sampled_data"]["dt"] == 0.004
    assert main(["design", "paper-case1", "--rate", "-3"]) == 2
    assert "--rate must be a positive number" in capsys.readouterr().err
