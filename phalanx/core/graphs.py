"""Graphs of the paper: adjacency, information-exchange matrices, Θ, μ, λ_m, σ_m.

Edges are j→i (i receives from j). For one leader, H = L + B (Section II); for several leaders,
H̄ = Σ_k (γ_k L + Λ_k) (Section IV, DistributedContainmentLeaderErrorSystem).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phalanx.core.errors import AssumptionError
from phalanx.core.scenario import Scenario, Topology


@dataclass(frozen=True)
class Graph:
    """A topology as matrices over the follower order of the scenario.

    Attributes
    ----------
    name
        The topology's name in the scenario.
    adjacency
        (N, N): adjacency[i, j] = a_ij > 0 when follower i receives from follower j.
    leader_adjacency
        (N, M): leader_adjacency[i, k] = a_ik > 0 when follower i receives from leader k.
    """

    name: str
    adjacency: np.ndarray
    leader_adjacency: np.ndarray

    @property
    def laplacian(self) -> np.ndarray:
        L: np.ndarray = np.diag(self.adjacency.sum(axis=1)) - self.adjacency
        return L

    @property
    def H(self) -> np.ndarray:
        """Information-exchange matrix: L + B for one leader; for several, Σ_k (γ_k L + Λ_k),
        which is L + diag(Σ_k a_ik) because Σ_k γ_k = 1."""
        H: np.ndarray = self.laplacian + np.diag(self.leader_adjacency.sum(axis=1))
        return H

    @property
    def in_degree(self) -> np.ndarray:
        """d_i = Σ_j a_ij + Σ_k a_ik: ξ_i = d_i ζ_i − Σ_j a_ij ζ_j − Σ_k a_ik x_k."""
        d: np.ndarray = self.adjacency.sum(axis=1) + self.leader_adjacency.sum(axis=1)
        return d


def build_graph(sc: Scenario, name: str, topo: Topology | None = None) -> Graph:
    topo = topo if topo is not None else sc.topologies[name]
    fidx = {fid: i for i, fid in enumerate(sc.follower_ids)}
    lidx = {lid: k for k, lid in enumerate(sc.leader_ids)}
    A = np.zeros((len(fidx), len(fidx)))
    Bl = np.zeros((len(fidx), len(lidx)))
    for edge in topo.edges:
        j, i = int(edge[0]), int(edge[1])
        w = float(edge[2]) if len(edge) == 3 else 1.0
        if j in lidx:
            Bl[fidx[i], lidx[j]] = w
        else:
            A[fidx[i], fidx[j]] = w
    return Graph(name, A, Bl)


def reachable_from(adjacency: np.ndarray, roots: np.ndarray) -> np.ndarray:
    """Boolean mask of followers reachable along edges from the followers in ``roots``."""
    seen = roots.astype(bool).copy()
    frontier = seen.copy()
    while frontier.any():
        # i is reached when it receives from a reached j
        nxt = (adjacency[:, frontier] > 0).any(axis=1) & ~seen
        seen |= nxt
        frontier = nxt
    return seen


def spanning_tree_report(g: Graph) -> tuple[bool, list[int]]:
    """(ok, unreached follower indices) for the condition the paper needs of a Ξ_c graph.

    One leader: a directed spanning tree rooted at the leader (every follower reachable from it).
    Several leaders (Assumption 5): every uninformed follower is reached from a well-informed
    one (a follower that hears all leaders); followers that hear some but not all leaders are
    allowed but reported by :func:`containment_target_report`.
    """
    Bl = g.leader_adjacency
    if Bl.shape[1] == 1:
        roots = Bl[:, 0] > 0
    else:
        roots = np.all(Bl > 0, axis=1)
    reached = reachable_from(g.adjacency, roots)
    if Bl.shape[1] > 1:
        informed_some = (Bl > 0).any(axis=1)
        reached = reached | informed_some
    return bool(reached.all()), [int(i) for i in np.flatnonzero(~reached)]


def theta(H: np.ndarray) -> np.ndarray:
    """q = H^{-T} 1 (Lemma definedlemma); Θ = diag(q)."""
    return np.linalg.solve(H.T, np.ones(H.shape[0]))


def sym_eigs(Theta_diag: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Eigenvalues of Θ^{-1} H^T Θ + H, computed as those of the similar symmetric matrix
    Θ^{-1/2}(H^T Θ + Θ H)Θ^{-1/2}."""
    s = 1.0 / np.sqrt(Theta_diag)
    Q = H.T * Theta_diag + (Theta_diag[:, None] * H)
    S = s[:, None] * Q * s[None, :]
    return np.linalg.eigvalsh(0.5 * (S + S.T))


@dataclass(frozen=True)
class GraphCertificate:
    """Θ_σ, μ, λ_m and σ_m of (mu) and (Eigenvalues) for the topologies a schedule uses."""

    connected: tuple[str, ...]
    disconnected: tuple[str, ...]
    thetas: dict[str, list[float]]
    mu: float
    lambda_m: float
    sigma_m: float
    sigma_m_singular: float
    Phi: list[float]


def graph_certificate(graphs: list[Graph], connected: list[bool]) -> GraphCertificate:
    Hs = {g.name: g.H for g in graphs}
    conn = [g.name for g, c in zip(graphs, connected, strict=True) if c]
    disc = [g.name for g, c in zip(graphs, connected, strict=True) if not c]
    thetas = {name: theta(Hs[name]) for name in conn}
    if len(conn) > 1:
        mu = max(float(t.max() / t.min()) for t in thetas.values())
    else:
        mu = 1.0
    lam = min(float(sym_eigs(thetas[n], Hs[n]).min()) for n in conn)
    Phi = np.mean([thetas[n] for n in conn], axis=0)
    sig = 0.0
    sig_sv = 0.0
    for n in disc:
        H = Hs[n]
        sig = max(sig, float(sym_eigs(Phi, H).max()))
        Mtx = (H.T * Phi[None, :]) / Phi[:, None] + H  # Φ^{-1} H^T Φ + H
        sig_sv = max(sig_sv, float(np.linalg.svd(Mtx, compute_uv=False).max()))
    return GraphCertificate(
        connected=tuple(conn),
        disconnected=tuple(disc),
        thetas={k: v.tolist() for k, v in thetas.items()},
        mu=mu,
        lambda_m=lam,
        sigma_m=sig,
        sigma_m_singular=sig_sv,
        Phi=Phi.tolist(),
    )


def containment_target_report(g: Graph) -> list[int]:
    """Follower indices that hear some but not all leaders, or with unequal leader weights.

    For these the containment estimator converges to a target other than Σ_k γ_k x_k
    (MATH.md §2); the design reports them as a warning.
    """
    Bl = g.leader_adjacency
    if Bl.shape[1] <= 1:
        return []
    bad = []
    for i, row in enumerate(Bl):
        heard = row[row > 0]
        if 0 < heard.size < row.size or (heard.size and not np.allclose(heard, heard[0])):
            bad.append(i)
    return bad


def classify_topologies(sc: Scenario) -> dict[str, bool]:
    """Membership of Ξ_c for every topology: declared (and checked) or classified."""
    out: dict[str, bool] = {}
    for name, topo in sc.topologies.items():
        g = build_graph(sc, name, topo)
        ok, unreached = spanning_tree_report(g)
        if topo.connected is True and not ok:
            ids = [sc.follower_ids[i] for i in unreached]
            what = (
                "has no directed spanning tree rooted at the leader"
                if len(sc.leaders) == 1
                else "does not reach every uninformed follower from a well-informed one (Assumption 5)"
            )
            raise AssumptionError(f"topology {name}: declared connected but {what}; followers {ids} are not reached")
        out[name] = ok if topo.connected is None else bool(topo.connected)
    return out
