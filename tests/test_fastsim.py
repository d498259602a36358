"""The exact sampled-data step and the event-jumping simulator (issue 14, item 3).

- Swarm's default step is the exact zero-order hold of the held corrections (checked against
  solve_ivp on one tick); it equals the RK4 closed form to fourth order in dt, and both converge
  to the continuous-time model at first order (the independent model of tests/test_simulate.py).
- simulate(stepper="events") (cached powers of the whole swarm's one-tick map, jumping between
  samples, topology switches and attack starts/stops) equals stepping every tick with
  Swarm.step, for every linear method and every generated attack kind, blow-ups included.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_simulate import continuous_closed_loop

from phalanx.core.design import design
from phalanx.core.dynamics import Swarm
from phalanx.core.scenario import scenario_from_dict
from phalanx.core.simulate import simulate

LINEAR = ("resilient", "no-compensation", "standard")


def test_exact_step_is_the_zero_order_hold(case1_design):
    """One tick of Swarm.step against solve_ivp of ż = F0 z + c with c held (DOP853, tight)."""
    sw = Swarm(case1_design, "resilient")
    rng = np.random.default_rng(3)
    z = rng.standard_normal(sw.z0.shape)
    yc, s = rng.standard_normal((6, 2)), rng.standard_normal((6, 2))
    dvec = np.array([1.0, 1, 2, 1, 2, 1])
    y_tilde = yc - np.einsum("gij,gj->gi", sw.Y, z)
    c = (
        np.einsum("gij,gj->gi", sw.J, y_tilde)
        + np.einsum("gij,gj->gi", sw.E, s)
        - dvec[:, None] * np.einsum("gij,gj->gi", sw.Dz, z)
    )
    got = sw.step(0.0, z, yc, s, dvec)
    for g in range(6):
        f = lambda _t, v, g=g: sw.F[g] @ v + c[g]  # noqa: E731
        sol = solve_ivp(f, (0, sw.dt), z[g], method="DOP853", rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(got[g], sol.y[:, -1], rtol=1e-10, atol=1e-12)


def test_exact_and_rk4_differ_at_fourth_order(case1_design):
    """|y_exact − y_rk4| at T shrinks 16x per halving of dt (O(dt⁴)) and is within (dt‖F‖)⁴."""
    diffs = []
    for dt in (4e-3, 2e-3):
        a = simulate(case1_design, "resilient", duration_s=2.0, dt=dt)
        b = simulate(case1_design, "resilient", duration_s=2.0, dt=dt, integrator="rk4")
        assert a.extra["integrator"] == "exact" and b.extra["integrator"] == "rk4"
        diffs.append(np.abs(a.y[:, -1] - b.y[:, -1]).max())
        nF = max(np.linalg.norm(f, 2) for f in Swarm(case1_design, "resilient", dt=dt).F)
        assert diffs[-1] < (dt * nF) ** 4 * np.abs(a.y).max()
    assert 10 < diffs[0] / diffs[1] < 24, diffs


def test_exact_and_rk4_both_converge_to_continuous_time_at_first_order(case1):
    sc = case1.model_copy(update={"schedule": case1.schedule.model_copy(update={"segments": [("G1", 100.0)]})})
    d = design(sc)
    T = 2.0
    y_ref, _ = continuous_closed_loop(d, T)
    for integrator in ("exact", "rk4"):
        errs = []
        for dt in (1e-3, 5e-4, 2.5e-4):
            r = simulate(d, "resilient", duration_s=T, dt=dt, sample_s=0.01, integrator=integrator)
            errs.append(np.abs(r.y[:, -1] - y_ref).max())
        for e1, e2 in zip(errs, errs[1:], strict=False):
            assert 0.45 < e2 / e1 < 0.55, (integrator, errs)


def _every_generated_kind(sc):
    """Case 1 with ramps (offset), a bias, a sine and a cubic, starting and stopping off the sample grid."""
    attacks = [
        {"agent": 1, "signal": {"kind": "ramp", "slope": [0.1, 0.2], "offset": [0.3, -0.1]}, "start_s": 0.0},
        {"agent": 2, "signal": {"kind": "bias", "value": [0.5, -0.4]}, "start_s": 0.3333, "stop_s": 2.1117},
        {
            "agent": 3,
            "signal": {"kind": "sine", "amplitude": [0.4, 0.2], "frequency_hz": 0.7, "phase": [0.3, 1.0]},
            "start_s": 0.5005,
        },
        {
            "agent": 4,
            "signal": {"kind": "polynomial", "coefficients": [[0.1, 0.0], [0.0, 0.2], [0.05, -0.03], [0.002, 0.001]]},
            "start_s": 1.0013,
        },
        {"agent": 6, "signal": {"kind": "ramp", "slope": [0.6, 1.2]}, "start_s": 0.0, "stop_s": 3.0},
        {"agent": 6, "signal": {"kind": "none"}, "start_s": 0.0},
    ]
    data = sc.model_dump(mode="json")
    data["attacks"] = attacks
    return scenario_from_dict(data)


@pytest.fixture(scope="module")
def every_kind_design(case1):
    return design(_every_generated_kind(case1))


@pytest.mark.parametrize("stepper", ("events", "blocks"))
@pytest.mark.parametrize("method", LINEAR)
def test_jumps_equal_ticks_for_every_linear_method_and_attack_kind(every_kind_design, method, stepper):
    d = every_kind_design
    a = simulate(d, method, duration_s=4.0, stepper="ticks")
    b = simulate(d, method, duration_s=4.0, stepper=stepper)
    assert (a.extra["stepper"], b.extra["stepper"]) == ("ticks", stepper)
    assert a.topology == b.topology
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.attack_true, b.attack_true)  # the same function of t
    scale = max(1.0, float(np.abs(a.y).max()))
    names = ("E", "estimator_error", "y", "yh", "tracking_error", "zeta_error", "attack_est", "leader_y", "reference_y")
    for name in names:
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-10 * scale, err_msg=name)
    # the attacks really start and stop inside the run
    k = np.searchsorted(a.times, 2.2)
    assert np.all(a.attack_true[1, k] == 0) and np.any(a.attack_true[1, np.searchsorted(a.times, 1.0)] != 0)


@pytest.mark.parametrize("stepper", ("events", "blocks"))
def test_jumps_find_the_same_blow_up_tick(case1, stepper):
    """A K0 of the wrong sign and 100x too large makes the leader estimator unstable: every
    stepper stops the followers at the same tick and keeps the leader going."""
    K0 = (-100 * np.array(case1.controller.K0)).tolist()
    sc = case1.model_copy(update={"controller": case1.controller.model_copy(update={"K0": K0})})
    d = design(sc)
    a = simulate(d, "no-compensation", duration_s=5.0, stepper="ticks")
    b = simulate(d, "no-compensation", duration_s=5.0, stepper=stepper)
    assert a.diverged_at is not None and 1.0 < a.diverged_at < 5.0
    assert b.diverged_at == a.diverged_at
    np.testing.assert_array_equal(np.isnan(a.E), np.isnan(b.E))
    assert np.isnan(a.E[-1]) and np.isfinite(b.leader_y[:, -1]).all()
    np.testing.assert_allclose(b.leader_y, a.leader_y, atol=1e-10)
    ok = np.isfinite(a.E) & (a.E < 1e100)
    np.testing.assert_allclose(b.E[ok], a.E[ok], rtol=1e-9)


def test_events_stepper_says_when_it_does_not_apply(case1, case1_design):
    data = case1.model_dump(mode="json")
    data["attacks"] = [{"agent": 1, "signal": {"kind": "random_walk", "max_rate": [0.1, 0.1]}}]
    d = design(scenario_from_dict(data))
    for stepper in ("events", "blocks"):
        with pytest.raises(ValueError, match=rf"stepper '{stepper}' .*attacks\[0\] is a random_walk signal"):
            simulate(d, "resilient", duration_s=0.1, stepper=stepper)
    assert simulate(d, "resilient", duration_s=0.1).extra["stepper"] == "ticks"
    with pytest.raises(ValueError, match="method 'paper' is nonlinear"):
        simulate(case1_design, "paper", duration_s=0.1, stepper="events")
    with pytest.raises(ValueError, match="integrator 'rk4'"):
        simulate(case1_design, "resilient", duration_s=0.1, stepper="events", integrator="rk4")
    assert simulate(case1_design, "resilient", duration_s=0.1).extra["stepper"] == "events"


def test_large_swarms_take_the_block_stepper_and_agree_with_ticks():
    """120 random heterogeneous agents (more states than the dense jump takes): auto picks
    blocks, equal to per-tick stepping."""
    from phalanx.core.generate import random_scenario

    d = design(random_scenario(120, seed=4, duration_s=1.0))
    a = simulate(d, "resilient", duration_s=1.0, stepper="ticks")
    b = simulate(d, "resilient", duration_s=1.0)
    assert b.extra["stepper"] == "blocks"
    scale = max(1.0, float(np.abs(a.y).max()))
    for name in ("E", "estimator_error", "y", "tracking_error", "attack_est"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-10 * scale, err_msg=name)
