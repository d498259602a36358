"""The loop on stale inputs: :func:`phalanx.core.sampled.input_delay_margin` and the root count
under it, checked against a closed form and against the delayed loop stepped in time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.core.method import agent_systems
from phalanx.core.sampled import delayed_unstable_roots, error_loops, input_delay_margin


@pytest.mark.parametrize("m", [0, 1, 2, 3, 5, 8, 13])
def test_root_count_matches_levin_may(m):
    """x_{k+1} = x_k − κ x_{k−m} is stable iff 0 < κ < 2 cos(mπ / (2m + 1)) (Levin & May, 1976)."""
    edge = 2 * math.cos(m * math.pi / (2 * m + 1))
    one = np.eye(1)
    assert delayed_unstable_roots(one, -0.98 * edge * one, m) == 0
    assert delayed_unstable_roots(one, -1.02 * edge * one, m) > 0
    assert delayed_unstable_roots(one, 0.01 * one, m) > 0  # κ < 0: a root outside


def _grows(A: np.ndarray, B: np.ndarray, m: int, steps: int, seed: int = 0) -> float:
    """log10 of |x| after ``steps`` ticks of the delayed recursion from a random history."""
    rng = np.random.default_rng(seed)
    n = A.shape[0]
    hist = [rng.normal(size=n) for _ in range(m + 1)]  # x_{k-m} .. x_k
    for _ in range(steps):
        x = A @ hist[-1] + B @ hist[-1 - m]
        hist.append(x / max(1.0, np.abs(x).max()) if not np.all(np.isfinite(x)) else x)
        del hist[0]
    return math.log10(max(np.abs(hist[-1]).max(), 1e-300))


def test_case1_measurement_margin_is_where_the_stale_loop_turns_unstable(case1_design):
    """At dt = 10 ms the observers of Case 1 tolerate y^c a few ticks old: at the margin the delayed
    error loop, stepped in time, decays; one tick past it, some agent's grows."""
    dt = 0.01
    m = input_delay_margin(case1_design, "resilient", dt, max_ticks=40)["measurement"]
    assert 0 < m < 40
    pairs = []
    import scipy.linalg as sla

    for lp in error_loops(agent_systems(case1_design, "resilient"), "resilient"):
        F, J, Cy = lp.observer
        k, p = F.shape[1], J.shape[2]
        for g in range(F.shape[0]):
            Z = np.zeros((k + p, k + p))
            Z[:k, :k], Z[:k, k:] = F[g] * dt, J[g] * dt
            E = sla.expm(Z)
            pairs.append((E[:k, :k], E[:k, k:] @ Cy[g]))
    at = max(_grows(A, B, m, 20000) for A, B in pairs)
    past = max(_grows(A, B, m + 1, 20000) for A, B in pairs)
    assert at < -3 and past > 3, (m, at, past)
