"""Each agent's per-tick law as data: the exact sampled-data map a linear method steps with.

For a linear method one follower's local state advances, tick to tick, by

    z(k+1) = (A_0 + d_k A_1) z(k) + B_y y^c(k) + B_s s(k)

with y^c(k) the measurement it was handed for tick k, s(k) = Σ_j a_ij ζ_j + Σ_k a_ik x_k the
weighted sum of the states netem delivered for slot k and d_k = Σ a of those same links
(:meth:`phalanx.core.dynamics.Swarm.affine_map`: these are the arrays the Python agent itself
steps with). Its read-outs are matrices too: the sensor y = C_y z, the leader estimate ζ, the
prediction ŷ = Y z (the innovation is ỹ = y^c − ŷ: what a realtime agent holds when a y^c is
late, :mod:`phalanx.core.policy`), and the telemetry's y_h, u, x̂, ŷ^a, ε̂. An implementation in
any language executes this map and needs no Phalanx code and no matrix exponential: the map is
exact at the ticks for the dt it was computed for.

The format (``phalanx-tickmap/1``, in the design file ``phalanx up`` hands to the agents under
``tick_maps``, one entry per dt; docs/protocol.md)::

    {"format": "phalanx-tickmap/1", "scenario": ..., "scenario_hash": ..., "method": ..., "dt": ...,
     "agents": {"<id>": {"id", "n", "p", "r", "m", "nz", "blocks": [[name, size], ...],
                         "A0", "A1", "By", "Bs", "z0",
                         "readouts": {"y", "yhat", "zeta", "yh", "u", "xhat", "ya_hat", "eps_hat"},
                         "sources": [ids this agent may hear], "degrees": [d of each topology]}}}

Matrices are lists of rows; floats are written in their shortest round-tripping form, so the file
holds the exact doubles.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from phalanx.core.dynamics import Swarm
from phalanx.core.gains import Design
from phalanx.core.handoff import scenario_hash

FORMAT = "phalanx-tickmap/1"
# the read-outs every map carries (empty rows where a method has none): what the agent publishes
READOUTS: tuple[str, ...] = ("y", "yhat", "zeta", "yh", "u", "xhat", "ya_hat", "eps_hat")


class NoTickMap(ValueError):
    """The method has no one-tick matrix (nonlinear)."""


def agent_tick_map(design: Design, method: str, dt: float, agent_id: int) -> dict[str, Any]:
    """The map of one follower (a batch of one, exactly as its agent process builds it)."""
    sw = Swarm(design, method, ids=[agent_id], dt=dt)
    if sw.nonlinear:
        raise NoTickMap(f"method '{method}' is nonlinear: it has no one-tick map (its agents stay Python)")
    A0, A1, By, Bs = (m[0] for m in sw.affine_map)
    lay = sw.layout
    ze = lay.slices["zeta"]
    sel = np.zeros((lay.r, lay.nz))
    sel[:, ze] = np.eye(lay.r)
    a = design.agent(agent_id)
    reads = {
        "y": sw.Cy[0],
        "yhat": sw.Y[0],
        "zeta": sel,
        "yh": sw.Ch[0],
        "u": sw.Ku[0][: a.m],
    }
    for name in ("xhat", "ya_hat", "eps_hat"):
        R = sw.readouts.get(name)
        k = sw._readout_sizes[name][0] if R is not None else 0
        reads[name] = R[0][:k] if R is not None else np.zeros((0, lay.nz))
    sc = design.scenario
    sources = sorted(
        {int(e[0]) for t in sc.topologies.values() for e in t.edges if int(e[1]) == agent_id},
    )
    degrees = sorted({float(g.in_degree[sc.follower_ids.index(agent_id)]) for g in design.graphs.values()})
    return {
        "id": agent_id,
        "n": a.n,
        "p": lay.p,
        "r": lay.r,
        "m": a.m,
        "nz": lay.nz,
        "blocks": [[b, s] for b, s in lay.blocks],
        "A0": A0.tolist(),
        "A1": A1.tolist(),
        "By": By.tolist(),
        "Bs": Bs.tolist(),
        "z0": sw.z0[0].tolist(),
        "readouts": {k: np.asarray(v, float).tolist() for k, v in reads.items()},
        "sources": sources,
        "degrees": degrees,
    }


def tick_maps(design: Design, method: str, dt: float) -> dict[str, Any]:
    """Every follower's map at dt, with what it was computed for (see the module docstring)."""
    sc = design.scenario
    return {
        "format": FORMAT,
        "scenario": sc.name,
        "scenario_hash": scenario_hash(sc),
        "method": method,
        "dt": float(dt),
        "agents": {str(i): agent_tick_map(design, method, dt, i) for i in sc.follower_ids},
    }


def step(tm: dict[str, Any], z: np.ndarray, yc: np.ndarray, s: np.ndarray, d: float) -> np.ndarray:
    """One tick of one agent's map (the reference an implementation is compared with)."""
    A = np.asarray(tm["A0"]) + d * np.asarray(tm["A1"])
    out: np.ndarray = A @ z + np.asarray(tm["By"]) @ yc + np.asarray(tm["Bs"]) @ s
    return out
