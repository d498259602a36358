"""Random heterogeneous swarms for benchmarks and scale tests (seeded, plain scenario data).

Two families, as in the paper's Section V: 2-state agents A = [[1, 1], [0, a]], B = [0; b],
C = I, and 3-state agents A = [[1, 1, 0], [0, -1, 1], [0, a, c]], B = [0; 0; b],
C = [[1, 0, 0], [0, 1, 0]], with random parameters that keep every assumption of the paper
(stabilizable, (A, CA) observable, no eigenvalue at 0, solvable regulator equations). The graph is
a random spanning tree rooted at the leader plus random extra edges (G1) and a disconnected subgraph
(G2) for 2.5 % of the time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from phalanx.core.scenario import Scenario, scenario_from_dict


def random_scenario(
    n_agents: int, *, seed: int = 0, extra_edges: float = 0.5, duration_s: float = 20.0, dt: float = 0.001
) -> Scenario:
    """A scenario of ``n_agents`` random heterogeneous followers tracking one leader under ramp attacks."""
    if n_agents < 1:
        raise ValueError("n_agents must be >= 1")
    rng = np.random.default_rng(seed)
    followers: list[dict[str, Any]] = []
    for i in range(1, n_agents + 1):
        if rng.random() < 0.5:
            a, b = rng.uniform(-3.0, -0.5), rng.uniform(1.0, 5.0)
            A, B, C = [[1, 1], [0, a]], [[0], [b]], [[1, 0], [0, 1]]
        else:
            a, c, b = rng.uniform(2.0, 4.0), rng.uniform(3.0, 6.0), rng.uniform(3.0, 7.0)
            A, B, C = [[1, 1, 0], [0, -1, 1], [0, a, c]], [[0], [0], [b]], [[1, 0, 0], [0, 1, 0]]
        n = len(A)
        ang = 2 * math.pi * (i - 1) / n_agents
        followers.append(
            {
                "id": i,
                "A": A,
                "B": B,
                "C": C,
                "Ah": [[0, 1], [-1, 0]],
                "Ch": [[1, 0], [-1, 1]],
                "h0": [10 * math.sin(ang), 10 * math.cos(ang)],
                "x0": rng.uniform(-1, 1, n).tolist(),
                "xhat0": rng.uniform(-1, 1, n).tolist(),
                "zeta0": rng.uniform(-0.5, 0.5, 2).tolist(),
            }
        )
    # spanning tree rooted at the leader 0: node i hears a random earlier node
    edges = [[0, 1]]
    for i in range(2, n_agents + 1):
        edges.append([int(rng.integers(0, i)) if rng.random() < 0.2 else int(rng.integers(1, i)), i])
    n_extra = int(extra_edges * n_agents)
    have = {(e[0], e[1]) for e in edges}
    for _ in range(n_extra):
        j, i = int(rng.integers(1, n_agents + 1)), int(rng.integers(1, n_agents + 1))
        if i != j and (j, i) not in have:
            edges.append([j, i])
            have.add((j, i))
    sub = [e for e in edges if rng.random() < 0.3]
    data = {
        "name": f"random-{n_agents}-seed{seed}",
        "leader_dynamics": {"A0": [[1, -3], [2, -1]], "C0": [[1, 0], [0, -3]]},
        "leaders": [{"id": 0, "x0": [1, -1]}],
        "followers": followers,
        "topologies": {"G1": {"connected": True, "edges": edges}, "G2": {"connected": False, "edges": sub}},
        "schedule": {"segments": [["G1", 1.95], ["G2", 0.05]], "repeat": True},
        "attacks": [
            {"agent": i, "signal": {"kind": "ramp", "slope": [0.1 * (1 + i % 6), 0.2 * (1 + i % 6)]}, "start_s": 0.0}
            for i in range(1, n_agents + 1)
        ],
        "controller": {"method": "resilient"},
        "timing": {"dt": dt, "duration_s": duration_s, "sample_s": 0.01},
    }
    return scenario_from_dict(data, source=f"random_scenario({n_agents}, seed={seed})")
