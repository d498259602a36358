"""Design and certificate against the paper's printed numbers and independent computations."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import PAPER_PARAMS, paper_plant

from phalanx.core.design import certify_compensation, design, invariant_zeros
from phalanx.core.errors import AssumptionError
from phalanx.core.scenario import load_scenario, scenario_from_dict

# Printed in Section V (Case 1)
K2_PRINTED = [[2, -12], [4.5, -9], [6, -8], [50.25, -74.25], [69.6, -82.8], [90.5, -91.5]]
K3_PRINTED = [[2, 4], [3.5, 3], [4.6667, 2.6666], [43.5, 25.75], [58.8, 28.4], [76, 31.1666]]
K1_POLES = [[-1, -3], [-2, -4], [-3, -5], [-4, -6, -8], [-5, -7, -9], [-6, -8, -10]]


def paper_regulator(i: int):
    """X, U, Xh, Uh as printed in Section V, from the agent's parameters."""
    a, b, c, _, _ = PAPER_PARAMS[i - 1]
    if i <= 3:
        X = np.array([[1, 0], [0, -3]], float)
        U = np.array([[-6 / b, 3 * (a + 1) / b]])
        Xh = np.array([[1, 0], [-1, 1]], float)
        Uh = np.array([[(a - 1) / b, -(a + 1) / b]])
    else:
        X = np.array([[1, 0, -6], [0, -3, 0]], float).T
        U = np.array([[6 * (c - 1) / b, 3 * (a + 6) / b]])
        Xh = np.array([[1, -1, -2], [0, 1, 0]], float).T
        Uh = np.array([[(a + 2 * c) / b, -(a + 2) / b]])
    return X, U, Xh, Uh


@pytest.mark.parametrize("i", range(1, 7))
def test_regulator_solutions_equal_the_printed_ones(case1_design, i):
    a = case1_design.agent(i)
    X, U, Xh, Uh = paper_regulator(i)
    np.testing.assert_allclose(a.X, X, atol=1e-10)
    np.testing.assert_allclose(a.U, U, atol=1e-10)
    np.testing.assert_allclose(a.Xh, Xh, atol=1e-10)
    np.testing.assert_allclose(a.Uh, Uh, atol=1e-10)
    assert a.regulator_residual < 1e-10 and a.formation_residual < 1e-10


@pytest.mark.parametrize("i", range(1, 7))
def test_K2_K3_equal_the_printed_ones_to_their_digits(case1_design, i):
    a = case1_design.agent(i)
    # printed to 4 decimals (K1_3 and K1_6 are rounded in print, hence 1.5e-4)
    np.testing.assert_allclose(a.K2[0], K2_PRINTED[i - 1], atol=1.5e-4)
    np.testing.assert_allclose(a.K3[0], K3_PRINTED[i - 1], atol=1.5e-4)


@pytest.mark.parametrize("i", range(1, 7))
def test_printed_K1_places_the_printed_poles(case1, i):
    A, B, _ = paper_plant(i)
    K1 = np.array(case1.follower(i).gains.K1)
    got = np.sort(np.linalg.eigvals(A + B @ K1).real)
    np.testing.assert_allclose(got, sorted(K1_POLES[i - 1]), atol=2e-3)


def test_printed_L_M_make_A_rho_hurwitz_and_zeros_are_eig_A(case1, case1_design):
    for i in range(1, 7):
        A, _, C = paper_plant(i)
        f = case1.follower(i)
        L, M = np.array(f.gains.L), np.array(f.gains.M)
        n, p = A.shape[0], C.shape[0]
        A_rho = np.block([[A - L @ C, -L], [-M @ C, -M]])
        ev = np.linalg.eigvals(A_rho)
        assert ev.real.max() < 0, f"agent {i}: {ev}"
        np.testing.assert_allclose(
            np.sort_complex(case1_design.agent(i).observer_poles["paper"]), np.sort_complex(ev), atol=1e-9
        )
        # the paper's own sign (with -M in the attack estimator) is not Hurwitz: MATH.md §4
        A_bad = np.block([[A - L @ C, -L], [M @ C, M]])
        assert np.linalg.eigvals(A_bad).real.max() > 0
        # invariant zeros of (A_rho, B_rho, C_bar) are the eigenvalues of A_i
        B_rho = np.vstack([np.zeros((n, p)), np.eye(p)])
        C_bar = np.hstack([C, np.eye(p)])
        z = np.sort_complex(invariant_zeros(A_rho, B_rho, C_bar))
        np.testing.assert_allclose(z, np.sort_complex(np.linalg.eigvals(A)), atol=1e-7)
    slow = sorted(case1_design.agent(1).observer_poles["paper"], key=lambda v: -v.real)[0]
    assert abs(slow.real + 0.12) < 0.02 and abs(abs(slow.imag) - 1.08) < 0.03


def test_certificate_reproduces_the_papers_graph_numbers(case1_design):
    c = case1_design.certificate
    assert c["mu"] == 1.0
    assert round(c["lambda_m"], 4) == 0.7262
    assert round(c["sigma_m"], 4) == 2.7071
    assert round(c["sigma_m_singular_value"], 4) == 2.7656
    assert c["theta"]["G1"] == pytest.approx([6, 3, 2, 2, 1, 1])


def _theta_independent(H):
    q = np.linalg.inv(H.T) @ np.ones(H.shape[0])
    T = np.diag(q)
    return T, np.linalg.eigvals(np.linalg.inv(T) @ H.T @ T + H).real


def test_kappa0_interval_is_consistent_with_the_graphs(case1_design):
    c = case1_design.certificate
    g1, g2 = case1_design.graphs["G1"].H, case1_design.graphs["G2"].H
    T, ev = _theta_independent(g1)
    lam = ev.min()
    sig = np.linalg.eigvals(np.linalg.inv(T) @ g2.T @ T + g2).real.max()
    lo, hi = c["kappa0_range"]
    assert lo == pytest.approx(1 / lam, rel=1e-9)
    assert hi == pytest.approx(c["epsilon"] / sig, rel=1e-9)
    assert c["kappa0_in_range"] == (lo < c["kappa0"] < hi)


def test_printed_K0_violates_the_first_LMI_as_written(case1_design):
    c = case1_design.certificate
    P0 = np.array(c["P0"])
    A0 = np.array([[1.0, -3.0], [2.0, -1.0]])
    C0 = np.array([[1.0, 0.0], [0.0, -3.0]])
    ev = np.linalg.eigvalsh(P0 @ A0 + A0.T @ P0 - C0.T @ C0 + 4 * np.eye(2))
    assert ev.max() > 250 and ev.min() < -250  # MATH.md §3: about -277 and +273
    evt = np.linalg.eigvalsh(A0 @ P0 + P0 @ A0.T - C0.T @ C0 + 4 * np.eye(2))
    assert evt.max() < 0
    assert c["holds"] is False
    assert any("first LMI" in w for w in c["warnings"])
    # yet the estimator converges under G1 (spectral abscissa -0.2445)
    assert c["estimator_abscissa"]["G1"] == pytest.approx(-0.2445, abs=2e-4)


def test_case1_agents_are_not_certified_for_the_paper_compensation(case1_design):
    rows = case1_design.certificate["agents"]
    assert [r["paper_compensation_certified"] for r in rows] == [False] * 6
    for r in rows:
        zeros = [complex(a, b) for a, b in r["residual_zeros"]]
        assert any(abs(z - 1) < 1e-7 for z in zeros)
        assert r["internal_model_observable"] is True
    assert sum("expected to diverge" in w for w in case1_design.certificate["warnings"]) == 6


def _strip_printed(sc):
    followers = [
        f.model_copy(update={"gains": f.gains.model_copy(update={"K1": None, "L": None, "M": None})})
        for f in sc.followers
    ]
    ctrl = sc.controller.model_copy(update={"K0": None})
    return sc.model_copy(update={"followers": tuple(followers), "controller": ctrl})


def test_designed_gains_satisfy_every_check(case1):
    sc = _strip_printed(case1)
    d = design(sc)
    for a in d.agents:
        A, B = a.A, a.B
        assert np.linalg.eigvals(A + B @ a.K1).real.max() < 0
        np.testing.assert_allclose(
            np.sort(np.linalg.eigvals(A + B @ a.K1).real), sorted(-(1.0 + k) for k in range(a.n)), atol=1e-6
        )
        np.testing.assert_allclose(a.X @ np.array(sc.leader_dynamics.A0), A @ a.X + B @ a.U, atol=1e-9)
        np.testing.assert_allclose(a.K2, a.U - a.K1 @ a.X, atol=1e-12)
        for m in ("resilient", "paper", "standard"):
            assert a.observer_poles[m].real.max() < 0
    c = d.certificate
    assert c["K0_source"] == "designed"
    # both LMIs of (ARE) hold with margin, checked from P0 here
    P0 = np.array(c["P0"])
    A0 = np.array(sc.leader_dynamics.A0)
    C0 = np.array(sc.leader_dynamics.C0)
    CRC = C0.T @ C0
    assert np.linalg.eigvalsh(P0).min() > 0
    assert np.linalg.eigvalsh(P0 @ A0 + A0.T @ P0 - CRC + 4 * np.eye(2)).max() < -1e-5
    assert np.linalg.eigvalsh(P0 @ A0 + A0.T @ P0 + c["epsilon"] * CRC - c["beta"] * P0).max() < 0
    np.testing.assert_allclose(d.K0, c["kappa0"] * np.linalg.solve(P0, C0.T), rtol=1e-9)
    assert c["alpha"] == pytest.approx(4.0 / np.linalg.eigvalsh(P0).max())
    assert c["holds"] is True and c["eta"] > 0
    assert c["disconnected_share"] < c["pi_max"]


def test_stable_agents_certify_the_paper_compensation(stable_design):
    for row in stable_design.certificate["agents"]:
        assert row["paper_compensation_certified"] is True
    for a in stable_design.agents:
        assert np.linalg.eigvals(a.A).real.max() < 0


def test_passification_of_a_hurwitz_agent_is_certified_by_an_independent_check():
    A = np.array([[1.0, 1.0], [-3.0, -2.0]])  # eigenvalues -0.5 ± 0.87j
    C = np.eye(2)
    n = p = 2
    L, M = np.zeros((n, p)), 2 * np.eye(p)
    A_rho = np.block([[A - L @ C, -L], [-M @ C, -M]])
    B_rho = np.vstack([np.zeros((n, p)), np.eye(p)])
    C_bar = np.hstack([C, np.eye(p)])
    ok, P, G = certify_compensation(A_rho, B_rho, C_bar)
    assert ok
    assert np.linalg.eigvalsh(P).min() > 0
    assert np.linalg.eigvalsh(A_rho.T @ P + P @ A_rho).max() < 0
    np.testing.assert_allclose(P @ B_rho, C_bar.T @ G, atol=1e-6)
    # and an unstable agent cannot be certified whatever the gains
    A_u = np.array([[1.0, 1.0], [0.0, -1.0]])
    A_rho_u = np.block([[A_u - 2 * C, -2 * np.eye(2)], [-M @ C, -M]])
    assert certify_compensation(A_rho_u, B_rho, C_bar)[0] is False


def test_containment_certificate(case2_design):
    c = case2_design.certificate
    assert c["containment"] is True and c["leaders"] == 3
    T, ev = _theta_independent(case2_design.graphs["G1"].H)
    assert c["lambda_m"] == pytest.approx(ev.min(), rel=1e-9)
    assert not any("hear some but not all" in w for w in c["warnings"])


def test_design_json_has_the_agreed_names(case1_design):
    j = json.loads(json.dumps(case1_design.to_json()))
    assert {"agents", "K0", "certificate"} <= set(j)
    for a in j["agents"]:
        assert {"id", "K1", "K2", "K3", "L", "M", "X", "U", "Xh", "Uh", "closed_loop_poles", "observer_poles"} <= set(a)
        assert all(len(pole) == 2 for pole in a["closed_loop_poles"])
    c = j["certificate"]
    for k in (
        "mu",
        "lambda_m",
        "sigma_m",
        "alpha",
        "beta",
        "kappa0",
        "kappa0_range",
        "tau_a_min",
        "pi_max",
        "average_dwell_time",
        "disconnected_share",
        "eta",
        "holds",
        "warnings",
        "agents",
    ):
        assert k in c
    for a in c["agents"]:
        assert {"id", "residual_zeros", "paper_compensation_certified", "internal_model_observable"} <= set(a)


# ---------------------------------------------------------------------------------------------
# Assumption violations, one at a time, on a small hand-made scenario


def base_scenario(**over):
    data = {
        "leader_dynamics": {"A0": [[1.0, -3.0], [2.0, -1.0]], "C0": [[1.0, 0.0], [0.0, -3.0]]},
        "leaders": [{"id": 0, "x0": [1.0, 0.0]}],
        "followers": [
            {
                "id": 1,
                "A": [[1.0, 1.0], [0.0, -1.0]],
                "B": [[0.0], [1.0]],
                "C": [[1.0, 0.0], [0.0, 1.0]],
                "Ah": [[0.0, 1.0], [-1.0, 0.0]],
                "Ch": [[1.0, 0.0], [-1.0, 1.0]],
            },
            {
                "id": 2,
                "A": [[1.0, 1.0], [0.0, -2.0]],
                "B": [[0.0], [2.0]],
                "C": [[1.0, 0.0], [0.0, 1.0]],
                "Ah": [[0.0, 1.0], [-1.0, 0.0]],
                "Ch": [[1.0, 0.0], [-1.0, 1.0]],
            },
        ],
        "topologies": {"G1": {"edges": [[0, 1], [1, 2]]}, "G2": {"edges": [[0, 1]]}},
        "schedule": {"segments": [["G1", 1.0], ["G2", 0.05]]},
        "controller": {"K0_design": {"kappa0": 1.5, "epsilon": 10.0}},
    }
    for path, value in over.items():
        node = data
        parts = path.split(".")
        for p_ in parts[:-1]:
            node = node[int(p_)] if p_.isdigit() else node[p_]
        last = parts[-1]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    return scenario_from_dict(data)


def test_base_scenario_designs():
    d = design(base_scenario())
    assert d.certificate["topologies_connected"] == ["G1"]


@pytest.mark.parametrize(
    "over, match",
    [
        (
            {"followers.0.A": [[1.0, 0.0], [0.0, 1.0]], "followers.0.B": [[1.0], [1.0]]},
            r"agent 1: \(A, B\) is not stabilizable; rank \[A-λI, B\] = 1 < 2 at λ = 1",
        ),
        ({"followers.1.C": [[1.0, 0.0], [1.0, 0.0]]}, r"agent 2: .*(not observable|no solution)"),
        ({"followers.0.A": [[1.0, 1.0], [0.0, 0.0]]}, r"agent 1: .*(internal-model|observable)"),
        ({"leader_dynamics.C0": [[0.0, 0.0], [0.0, 0.0]]}, r"leader: \(A0, C0\) is not detectable"),
        (
            {"topologies.G1": {"connected": True, "edges": [[1, 2]]}},
            r"topology G1: declared connected but has no directed spanning tree",
        ),
        ({"topologies.G1": {"edges": [[1, 2]]}}, r"schedule: no topology it uses has a directed spanning tree"),
        ({"followers.0.Ch": [[1.0, 0.0], [0.0, 0.0]], "followers.0.C": [[1.0, 0.0], [1.0, 0.0]]}, r"agent 1: .*"),
    ],
)
def test_assumption_violations_name_the_culprit(over, match):
    with pytest.raises(AssumptionError, match=match):
        design(base_scenario(**over))


def test_unsolvable_regulator_equation_names_agent_and_equation():
    # B = 0 in the second row: X A0 = A X + B U cannot hold with C X = C0
    sc = base_scenario(**{"followers.1.A": [[-1.0, 0.0], [0.0, -1.0]], "followers.1.B": [[1.0], [1.0]]})
    with pytest.raises(
        AssumptionError, match=r"agent 2: regulator equation X A0 = A X \+ B U, C0 = C X has no solution"
    ):
        design(sc)


def test_presets_load():
    for name in ("paper-case1", "paper-case2", "stable-agents"):
        sc = load_scenario(name)
        assert len(sc.followers) == 6


# ---------------------------------------------------------------------------------------------
# Batched placement (the design of a whole swarm at once)


def test_batched_placement_is_scipys_yang_tits():
    """place_batch runs scipy's algorithm on a stack: the same gains (to rounding, which the
    unconverged sweeps can amplify a little) and poles placed as accurately as scipy places them."""
    import warnings

    from scipy.signal import place_poles

    from phalanx.core.placement import place_batch

    rng = np.random.default_rng(5)
    for n, m in ((4, 2), (6, 2), (7, 3), (3, 1)):
        A, B = rng.standard_normal((30, n, n)), rng.standard_normal((30, n, m))
        poles = -np.linspace(1.5, 1.5 + 0.35 * (n - 1), n)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for maxiter in (3, 30):
                K = place_batch(A, B, poles, maxiter=maxiter)
                Ks = np.stack([place_poles(A[g], B[g], poles, maxiter=maxiter).gain_matrix for g in range(30)])
                err = np.abs(K - Ks).max(axis=(1, 2)) / np.abs(Ks).max(axis=(1, 2))
                assert np.median(err) < 1e-7 and err.max() < 1e-5, (n, m, maxiter, err.max())
                ours = np.abs(np.sort(np.linalg.eigvals(A - B @ K).real, axis=1) - np.sort(poles)).max()
                theirs = np.abs(np.sort(np.linalg.eigvals(A - B @ Ks).real, axis=1) - np.sort(poles)).max()
                assert ours < 3 * theirs + 1e-10


def test_case1_designed_gains_equal_the_per_agent_scipy_design(case1):
    """The swarm design (batched) equals scipy's placement agent by agent, on Case 1 without the
    printed gains: the internal-model estimator and the observer (L, M)."""
    from scipy.signal import place_poles

    from phalanx.core.design import default_poles

    d = design(_strip_printed(case1))
    for a in d.agents:
        n, p = a.n, a.p
        k = n + 2 * p
        A_aug = np.zeros((k, k))
        A_aug[:n, :n] = a.A
        A_aug[n : n + p, n + p :] = np.eye(p)
        C_aug = np.hstack([a.C, np.eye(p), np.zeros((p, p))])
        with __import__("warnings").catch_warnings():
            __import__("warnings").simplefilter("ignore")  # scipy: "convergence was not reached" (3 sweeps)
            G = place_poles(A_aug.T, C_aug.T, default_poles(k, 1.5, 0.35), maxiter=3).gain_matrix.T
        np.testing.assert_allclose(np.vstack([a.L_im, a.M_im, a.N[0]]), G, rtol=1e-5, atol=1e-5 * np.abs(G).max())
