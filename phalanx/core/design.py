"""Gain design and the paper's conditions, as a certificate.

From a :class:`~phalanx.core.scenario.Scenario` this module computes, per follower, the regulator
solutions (SystemDynamicRegulatedEquation, FormationRegulatorEquation), K1, K2, K3
(FormationTrackingCondition), the observer and attack-estimator gains for every method, and, for
the swarm, K0 (Theorem 1, made well-posed) with the certificate of Theorems 1/3, the LMI test of
whether the paper's compensation (SensorCompensationSignal) is sound on each agent (MATH.md §4),
and what holds for the loop that runs: its sampled-data stability per method at dt
(:mod:`phalanx.core.sampled`) and its attack frequency response (:mod:`phalanx.core.frequency`).

The design is a sequence of steps, each returning a named result:

    check_leader → agent_plants → check_agent_assumptions → solve_regulators → design_controllers
    → design_observers → design_internal_models → design_standard_observers   (per agent, batched)
    → design_topologies → design_K0 → certify                                  (per swarm)

The per-agent steps work on the whole swarm at once, agents of one shape stacked: pole placement
is :func:`phalanx.core.placement.place_batch`, eigenvalues and ranks are batched LAPACK calls, and
an SDP is solved only for agents whose residual channel can be strictly positive real (A Hurwitz).

Assumption violations raise :class:`~phalanx.core.errors.AssumptionError` naming the agent or graph;
sufficient conditions that fail are warnings in the certificate, solver warnings are notes.
"""

from __future__ import annotations

import dataclasses
import math
import warnings as _warnings
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla

from phalanx.core.certificate import AgentCertificate, Certificate, ScheduleShares
from phalanx.core.errors import AssumptionError, DesignError
from phalanx.core.frequency import attack_response
from phalanx.core.gains import AgentDesign, Design
from phalanx.core.graphs import (
    Graph,
    GraphCertificate,
    build_graph,
    classify_topologies,
    containment_target_report,
    graph_certificate,
)
from phalanx.core.method import check_method, design_method, systems_of
from phalanx.core.placement import place_batch
from phalanx.core.sampled import NotCertified, gamma_norms, paper_sampled, sampled_certificate
from phalanx.core.scenario import METHODS, Follower, InternalModel, Scenario
from phalanx.core.schedule import TickSchedule, build_schedule

TOL = 1e-8


# --------------------------------------------------------------------------------------------
# Linear-algebra building blocks


@dataclass(frozen=True)
class RegulatorSolution:
    """X S = A X + B U, R = C X solved by a Kronecker least-squares system."""

    X: np.ndarray
    U: np.ndarray
    residual: float


def _regulator_system(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, S: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape[-2:]
    q = S.shape[0]
    In, Iq = np.eye(n), np.eye(q)
    top = np.concatenate([np.kron(S.T, In) - np.kron(Iq, A), -np.kron(Iq, B)], axis=-1)
    bot = np.concatenate([np.kron(Iq, C), np.zeros((C.shape[-2] * q, m * q))], axis=-1)
    lhs = np.concatenate([top, bot], axis=-2)
    rhs = np.concatenate([np.zeros(n * q), R.reshape(-1, order="F")])
    return lhs, rhs


def solve_regulator(A: np.ndarray, B: np.ndarray, C: np.ndarray, S: np.ndarray, R: np.ndarray) -> RegulatorSolution:
    """Solve X S = A X + B U and C X = R for (X, U); the residual says whether it is exact."""
    n, m = B.shape
    q = S.shape[0]
    lhs, rhs = _regulator_system(A, B, C, S, R)
    sol, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    X = sol[: n * q].reshape((n, q), order="F")
    U = sol[n * q :].reshape((m, q), order="F")
    res = float(max(np.abs(X @ S - A @ X - B @ U).max(initial=0.0), np.abs(C @ X - R).max(initial=0.0)))
    return RegulatorSolution(X, U, res)


def _solve_regulators_batch(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, S: np.ndarray, R: np.ndarray
) -> list[RegulatorSolution]:
    """:func:`solve_regulator` for a stack of agents of one shape (minimum-norm least squares)."""
    G, n, m = B.shape
    q = S.shape[0]
    pc = C.shape[1]
    # the Kronecker system of solve_regulator, built for the whole stack at once:
    # kron(I_q, M) is block-diagonal with q copies of M
    Iq = np.eye(q)
    lhs = np.zeros((G, n * q + pc * q, n * q + m * q))
    lhs[:, : n * q, : n * q] = np.kron(S.T, np.eye(n))[None] - np.einsum("ij,gkl->gikjl", Iq, A).reshape(
        G, n * q, n * q
    )
    lhs[:, : n * q, n * q :] = -np.einsum("ij,gkl->gikjl", Iq, B).reshape(G, n * q, m * q)
    lhs[:, n * q :, : n * q] = np.einsum("ij,gkl->gikjl", Iq, C).reshape(G, pc * q, n * q)
    rhs = np.concatenate([np.zeros(n * q), R.reshape(-1, order="F")])
    sol = np.linalg.pinv(lhs) @ rhs
    X = sol[:, : n * q].reshape((G, q, n)).transpose(0, 2, 1)
    U = sol[:, n * q :].reshape((G, q, m)).transpose(0, 2, 1)
    r1 = np.abs(X @ S - A @ X - B @ U).max(axis=(1, 2), initial=0.0)
    r2 = np.abs(C @ X - R).max(axis=(1, 2), initial=0.0)
    return [RegulatorSolution(X[g], U[g], float(max(r1[g], r2[g]))) for g in range(G)]


def pbh_rank_deficiency(
    A: np.ndarray, other: np.ndarray, *, stacked: str, unstable_only: bool
) -> tuple[complex, int] | None:
    """First eigenvalue λ (Re λ >= 0 when ``unstable_only``) where [A−λI, B] (``stacked='h'``) or
    [A−λI; C] (``'v'``) loses rank; returns (λ, rank) or None."""
    out = _pbh_batch(A[None], other[None], stacked=stacked, unstable_only=unstable_only)
    return out[0]


def _rank(M: np.ndarray) -> np.ndarray:
    """np.linalg.matrix_rank(M, tol=1e-9·max(1, max|M|)) for each matrix of a stack."""
    s = np.linalg.svd(M, compute_uv=False)
    tol = 1e-9 * np.maximum(1.0, np.abs(M).max(axis=(-2, -1)))
    rank: np.ndarray = np.sum(s > tol[..., None], axis=-1)
    return rank


def _pbh_batch(
    A: np.ndarray, other: np.ndarray, *, stacked: str, unstable_only: bool
) -> list[tuple[complex, int] | None]:
    G, n, _ = A.shape
    lam = np.linalg.eigvals(A)  # (G, n)
    shifted = A[:, None] - lam[:, :, None, None] * np.eye(n)  # (G, n, n, n)
    oth = np.broadcast_to(other[:, None].astype(complex), (G, n) + other.shape[1:])
    Mx = np.concatenate([shifted, oth], axis=-1 if stacked == "h" else -2)
    rk = _rank(Mx)  # (G, n)
    out: list[tuple[complex, int] | None] = []
    for g in range(G):
        hit = None
        for k in range(n):
            if unstable_only and lam[g, k].real < -1e-9:
                continue
            if rk[g, k] < n:
                hit = (complex(lam[g, k]), int(rk[g, k]))
                break
        out.append(hit)
    return out


def obsv_rank(A: np.ndarray, C: np.ndarray) -> int:
    return int(_obsv_rank_batch(A[None], C[None])[0])


def _obsv_rank_batch(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    n = A.shape[-1]
    blocks, Ck = [], C
    for _ in range(n):
        blocks.append(Ck)
        Ck = Ck @ A
    return _rank(np.concatenate(blocks, axis=-2))


def place(A: np.ndarray, B: np.ndarray, poles: list[float] | np.ndarray, what: str) -> np.ndarray:
    """K with eig(A − B K) = poles (scipy's Yang–Tits placement), or a DesignError naming ``what``."""
    K: np.ndarray = _place_group(A[None], B[None], np.asarray(poles), [what])[0]
    return K


def _place_group(A: np.ndarray, B: np.ndarray, poles: np.ndarray, whats: Sequence[str]) -> np.ndarray:
    """K (G, m, n) with eig(A_g − B_g K_g) = poles for every g, or a DesignError naming the first miss."""
    poles = np.asarray(poles, dtype=complex)
    n = A.shape[-1]
    if poles.size != n:
        raise DesignError(f"{whats[0]}: expected {n} poles, got {poles.size}")
    target = poles if np.any(poles.imag) else poles.real
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")
        try:
            # three Yang–Tits sweeps maximise the robustness of the placement at a tenth of
            # scipy's default cost
            K = place_batch(A, B, target, maxiter=3)
        except (ValueError, np.linalg.LinAlgError):
            K = None
    if K is None or not np.all(np.isfinite(K)):
        for g in range(A.shape[0]):  # name the agent whose placement fails
            try:
                place_batch(A[g : g + 1], B[g : g + 1], target, maxiter=3)
            except (ValueError, np.linalg.LinAlgError) as err:
                raise DesignError(f"{whats[g]}: pole placement failed ({err})") from None
        raise DesignError(f"{whats[0]}: pole placement failed")
    want = np.sort(poles)
    got = np.sort(np.linalg.eigvals(A - B @ K), axis=-1)
    miss = np.max(np.abs(got - want), axis=-1) > 1e-4 * max(1.0, float(np.abs(want).max()))
    if np.any(miss):
        g = int(np.flatnonzero(miss)[0])
        raise DesignError(f"{whats[g]}: pole placement missed its poles (got {np.round(got[g], 4)})")
    return np.real(K)


def invariant_zeros(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Finite invariant zeros of a square system (A, B, C, 0) from the Rosenbrock pencil."""
    n, m = B.shape
    p = C.shape[0]
    Mx = np.block([[A, B], [C, np.zeros((p, m))]])
    Nx = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((p, n)), np.zeros((p, m))]])
    w = sla.eigvals(Mx, Nx)
    w = w[np.isfinite(w)]
    zeros: np.ndarray = w[np.abs(w) < 1e8]
    return zeros


def estimator_abscissa(H: np.ndarray, A0: np.ndarray, KC: np.ndarray, eig_H: np.ndarray | None = None) -> float:
    """Spectral abscissa of I⊗A0 − H⊗K0C0 (DistributedLeaderErrorSystem) for a fixed graph.

    With the Schur form H = U T U*, the matrix is similar to the block-triangular I⊗A0 − T⊗K0C0,
    so its eigenvalues are those of A0 − λ_j(H) K0C0 over the eigenvalues λ_j of H: N small
    eigenproblems instead of one of size N·r.
    """
    lam = np.linalg.eigvals(H) if eig_H is None else eig_H
    blocks = A0[None, :, :] - lam[:, None, None] * KC[None, :, :]
    return float(np.max(np.linalg.eigvals(blocks).real))


def default_poles(n: int, start: float, step: float = 0.5) -> list[float]:
    return [-(start + step * k) for k in range(n)]


def _solve_sdp(problem: Any, notes: list[str] | None = None, what: str = "SDP") -> str:
    """Solve with Clarabel (else SCS); solver warnings become ``notes``, never stderr."""
    import cvxpy as cp

    for solver in ("CLARABEL", "SCS"):
        if solver in cp.installed_solvers():
            with _warnings.catch_warnings(record=True) as caught:
                _warnings.simplefilter("always")
                try:
                    problem.solve(solver=solver)
                except cp.error.SolverError:
                    continue
            if notes is not None:
                for w in caught:
                    msg = str(w.message).split(". ")[0].rstrip(".")
                    note = f"{what}: {solver} warned: {msg}"
                    if note not in notes:
                        notes.append(note)
            return str(problem.status)
    raise DesignError("no SDP solver is installed for cvxpy (install clarabel or scs)")


def certify_compensation(
    A_rho: np.ndarray,
    B_rho: np.ndarray,
    C_bar: np.ndarray,
    *,
    notes: list[str] | None = None,
    what: str = "compensation LMI",
) -> tuple[bool, np.ndarray | None, np.ndarray | None]:
    """LMI of MATH.md §4: P > 0, A_ρ^T P + P A_ρ < 0, P B_ρ = C̄^T Γ.

    Homogeneous, so normalised as P >= I and A_ρ^T P + P A_ρ <= −I. Returns (feasible, P, Γ).
    """
    import cvxpy as cp

    k = A_rho.shape[0]
    p = B_rho.shape[1]
    P = cp.Variable((k, k), symmetric=True)
    G = cp.Variable((p, p))
    cons = [P >> np.eye(k), A_rho.T @ P + P @ A_rho << -np.eye(k), P @ B_rho == C_bar.T @ G]
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    status = _solve_sdp(prob, notes, what)
    if status not in ("optimal", "optimal_inaccurate") or P.value is None:
        return False, None, None
    Pv = 0.5 * (P.value + P.value.T)
    Gv = np.asarray(G.value)
    ok = (
        np.linalg.eigvalsh(Pv).min() > 0
        and np.linalg.eigvalsh(A_rho.T @ Pv + Pv @ A_rho).max() < 0
        and np.abs(Pv @ B_rho - C_bar.T @ Gv).max() < 1e-5 * max(1.0, np.abs(Pv).max())
    )
    if status == "optimal_inaccurate" and notes is not None:
        notes.append(
            f"{what}: the solver's solution is inaccurate; "
            + ("its checks pass" if ok else "it fails the checks and is rejected")
        )
    return bool(ok), Pv, Gv


def _fmt_c(z: complex) -> str:
    return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"


def _mat(v: Any) -> np.ndarray | None:
    return None if v is None else np.array(v, dtype=float)


def _groups(keys: Sequence[Hashable]) -> dict[Hashable, list[int]]:
    out: dict[Hashable, list[int]] = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return out


def _eig_batch(M: list[np.ndarray]) -> list[np.ndarray]:
    """Eigenvalues of a list of square matrices, batched per size."""
    out: list[np.ndarray] = [np.zeros(0)] * len(M)
    for _, idx in _groups([m.shape for m in M]).items():
        w = np.linalg.eigvals(np.stack([M[i] for i in idx]))
        for j, i in enumerate(idx):
            out[i] = w[j]
    return out


# --------------------------------------------------------------------------------------------
# Per-agent steps (each on the whole swarm, agents of one shape batched)


@dataclass(frozen=True)
class AgentPlant:
    """One follower's model and options, as arrays."""

    follower: Follower
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ah: np.ndarray
    Ch: np.ndarray

    @property
    def id(self) -> int:
        return self.follower.id

    @property
    def who(self) -> str:
        return f"agent {self.follower.id}"

    @property
    def n(self) -> int:
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        return int(self.B.shape[1])

    @property
    def p(self) -> int:
        return int(self.C.shape[0])


def agent_plants(followers: Sequence[Follower]) -> list[AgentPlant]:
    return [
        AgentPlant(
            f,
            np.array(f.A, float),
            np.array(f.B, float),
            np.array(f.C, float),
            np.array(f.Ah, float),
            np.array(f.Ch, float),
        )
        for f in followers
    ]


def check_agent_assumptions(plants: Sequence[AgentPlant]) -> None:
    """(A, B) stabilizable and (A, C·A) observable (Assumption 3), or an AssumptionError naming the agent."""
    errors: dict[int, str] = {}
    for _, idx in _groups([(pl.n, pl.m, pl.p) for pl in plants]).items():
        A = np.stack([plants[i].A for i in idx])
        B = np.stack([plants[i].B for i in idx])
        C = np.stack([plants[i].C for i in idx])
        stab = _pbh_batch(A, B, stacked="h", unstable_only=True)
        obs = _obsv_rank_batch(A, C @ A)
        for j, i in enumerate(idx):
            pl = plants[i]
            hit = stab[j]
            if hit is not None:
                lam, rk = hit
                errors[i] = f"{pl.who}: (A, B) is not stabilizable; rank [A-λI, B] = {rk} < {pl.n} at λ = {_fmt_c(lam)}"
            elif obs[j] < pl.n:
                errors[i] = f"{pl.who}: (A, C·A) is not observable (Assumption 3); rank {int(obs[j])} < {pl.n}"
    if errors:
        raise AssumptionError(errors[min(errors)])


@dataclass(frozen=True)
class Regulators:
    """Per agent: the leader and formation regulator solutions."""

    leader: tuple[RegulatorSolution, ...]
    formation: tuple[RegulatorSolution, ...]


def solve_regulators(sc: Scenario, plants: Sequence[AgentPlant]) -> Regulators:
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    lead: list[RegulatorSolution | None] = [None] * len(plants)
    form: list[RegulatorSolution | None] = [None] * len(plants)
    for _, idx in _groups([(pl.n, pl.m) for pl in plants]).items():
        A = np.stack([plants[i].A for i in idx])
        B = np.stack([plants[i].B for i in idx])
        C = np.stack([plants[i].C for i in idx])
        for j, sol in enumerate(_solve_regulators_batch(A, B, C, A0, C0)):
            lead[idx[j]] = sol
    for _, idx in _groups([(pl.n, pl.m, pl.Ah.tobytes(), pl.Ch.tobytes()) for pl in plants]).items():
        A = np.stack([plants[i].A for i in idx])
        B = np.stack([plants[i].B for i in idx])
        C = np.stack([plants[i].C for i in idx])
        pl0 = plants[idx[0]]
        for j, sol in enumerate(_solve_regulators_batch(A, B, C, pl0.Ah, pl0.Ch)):
            form[idx[j]] = sol
    for i, pl in enumerate(plants):
        r, f = lead[i], form[i]
        assert r is not None and f is not None
        if r.residual > 1e-6:
            raise AssumptionError(
                f"{pl.who}: regulator equation X A0 = A X + B U, C0 = C X has no solution (residual {r.residual:.3g})"
            )
        if f.residual > 1e-6:
            raise AssumptionError(
                f"{pl.who}: formation regulator equation Xh Ah = A Xh + B Uh, Ch = C Xh has no solution "
                f"(residual {f.residual:.3g})"
            )
    return Regulators(tuple(r for r in lead if r is not None), tuple(f for f in form if f is not None))


@dataclass(frozen=True)
class Controllers:
    """Per agent: K1 (A + B K1 Hurwitz), K2 = U − K1 X, K3 = U_h − K1 X_h and eig(A + B K1)."""

    K1: tuple[np.ndarray, ...]
    K2: tuple[np.ndarray, ...]
    K3: tuple[np.ndarray, ...]
    closed_loop_poles: tuple[np.ndarray, ...]


def design_controllers(sc: Scenario, plants: Sequence[AgentPlant], reg: Regulators) -> Controllers:
    K1: list[np.ndarray | None] = [_mat(pl.follower.gains.K1) for pl in plants]
    todo: list[tuple[int, tuple[float, ...]]] = []
    for i, pl in enumerate(plants):
        if K1[i] is not None:
            continue
        d = pl.follower.K1_design or sc.K1_design
        n, m = pl.n, pl.m
        if d.method == "lqr":
            Q = _mat(d.Q) if d.Q is not None else np.eye(n)
            R = _mat(d.R) if d.R is not None else np.eye(m)
            assert Q is not None and R is not None
            if Q.shape != (n, n) or R.shape != (m, m):
                raise DesignError(f"{pl.who}: LQR weights must be {n}x{n} and {m}x{m}")
            try:
                Pc = sla.solve_continuous_are(pl.A, pl.B, Q, R)
            except (ValueError, np.linalg.LinAlgError) as err:
                raise DesignError(f"{pl.who}: LQR Riccati equation failed ({err})") from None
            K1[i] = -np.linalg.solve(R, pl.B.T @ Pc)
        else:
            poles = d.poles if (d.poles is not None and len(d.poles) == n) else default_poles(n, 1.0, 1.0)
            todo.append((i, tuple(float(v) for v in poles)))
    for (_, _, poles), idx in _groups([(plants[i].n, plants[i].m, ps) for i, ps in todo]).items():  # type: ignore[misc]
        members = [todo[j][0] for j in idx]
        K = _place_group(
            np.stack([plants[i].A for i in members]),
            np.stack([plants[i].B for i in members]),
            np.array(poles),
            [f"{plants[i].who}: K1" for i in members],
        )
        for j, i in enumerate(members):
            K1[i] = -K[j]
    K1s = [k for k in K1 if k is not None]
    cl = _eig_batch([pl.A + pl.B @ k for pl, k in zip(plants, K1s, strict=True)])
    for pl, w in zip(plants, cl, strict=True):
        if w.real.max() >= 0:
            raise DesignError(f"{pl.who}: A + B K1 is not Hurwitz (poles {np.round(w, 4)})")
    K2 = [r.U - k @ r.X for r, k in zip(reg.leader, K1s, strict=True)]
    K3 = [f.U - k @ f.X for f, k in zip(reg.formation, K1s, strict=True)]
    return Controllers(tuple(K1s), tuple(K2), tuple(K3), tuple(cl))


@dataclass(frozen=True)
class Observers:
    """Per agent: the paper's observer (L, M), A_ρ, the residual channel and its certificate.

    ``zeros`` are the invariant zeros of (A_ρ, B_ρ, C̄): with C̄ B_ρ = I the zero dynamics on
    ker C̄ = {(x, −C x)} is exactly A, whatever L and M, so they are eig(A) (MATH.md §4).
    """

    L: tuple[np.ndarray, ...]
    M: tuple[np.ndarray, ...]
    A_rho: tuple[np.ndarray, ...]
    zeros: tuple[np.ndarray, ...]
    certified: tuple[bool, ...]
    passified: tuple[bool, ...]
    paper_G: tuple[np.ndarray, ...]
    paper_G_source: tuple[str, ...]
    notes: tuple[tuple[str, ...], ...]


def _A_rho(A: np.ndarray, C: np.ndarray, L: np.ndarray, M: np.ndarray) -> np.ndarray:
    return np.block([[A - L @ C, -L], [-M @ C, -M]])


def _lyapunov_batch(A: np.ndarray) -> np.ndarray:
    """P with A^T P + P A = −I for a stack of Hurwitz A (Kronecker form, row-major vec)."""
    G, k, _ = A.shape
    eye = np.eye(k)
    At = np.swapaxes(A, 1, 2)
    K = np.einsum("gij,kl->gikjl", At, eye).reshape(G, k * k, k * k) + np.einsum("ij,gkl->gikjl", eye, At).reshape(
        G, k * k, k * k
    )
    P = np.linalg.solve(K, np.broadcast_to(-eye.reshape(-1), (G, k * k))[..., None])[..., 0].reshape(G, k, k)
    return 0.5 * (P + np.swapaxes(P, 1, 2))


def design_observers(sc: Scenario, plants: Sequence[AgentPlant], notes: list[str]) -> Observers:
    N = len(plants)
    L: list[np.ndarray | None] = [_mat(pl.follower.gains.L) for pl in plants]
    M: list[np.ndarray | None] = [_mat(pl.follower.gains.M) for pl in plants]
    todo = []
    for i, pl in enumerate(plants):
        if L[i] is None or M[i] is None:
            ps = pl.follower.observer_poles
            poles = ps if (ps is not None and len(ps) == pl.n + pl.p) else default_poles(pl.n + pl.p, 2.0)
            todo.append((i, tuple(float(v) for v in poles)))
    for (_, poles), idx in _groups([(plants[i].n, ps) for i, ps in todo]).items():  # type: ignore[misc]
        members = [todo[j][0] for j in idx]
        p = plants[members[0]].p
        A_bar = np.stack([sla.block_diag(plants[i].A, np.zeros((p, p))) for i in members])
        C_bar = np.stack([np.hstack([plants[i].C, np.eye(p)]) for i in members])
        Gm = np.swapaxes(
            _place_group(
                np.swapaxes(A_bar, 1, 2),
                np.swapaxes(C_bar, 1, 2),
                np.array(poles),
                [f"{plants[i].who}: observer (L, M)" for i in members],
            ),
            1,
            2,
        )
        for j, i in enumerate(members):
            n = plants[i].n
            L[i] = Gm[j, :n] if L[i] is None else L[i]
            M[i] = Gm[j, n:] if M[i] is None else M[i]
    Ls = [x for x in L if x is not None]
    Ms = [x for x in M if x is not None]
    A_rho = [_A_rho(pl.A, pl.C, l_, m_) for pl, l_, m_ in zip(plants, Ls, Ms, strict=True)]
    ev = _eig_batch(A_rho)
    for pl, w in zip(plants, ev, strict=True):
        if w.real.max() >= 0:
            raise DesignError(f"{pl.who}: A_ρ is not Hurwitz with the given L, M (poles {np.round(w, 4)})")
    zeros = _eig_batch([pl.A for pl in plants])
    certified, passified = [False] * N, [False] * N
    Gamma: list[np.ndarray | None] = [None] * N
    agent_notes: list[list[str]] = [[] for _ in range(N)]
    cache: dict[bytes, tuple[bool, np.ndarray | None, np.ndarray | None]] = {}

    def lmi(i: int, Ar: np.ndarray) -> tuple[bool, np.ndarray | None, np.ndarray | None]:
        pl = plants[i]
        p = pl.p
        B_rho = np.vstack([np.zeros((pl.n, p)), np.eye(p)])
        C_bar = np.hstack([pl.C, np.eye(p)])
        key = Ar.tobytes() + C_bar.tobytes()
        if key not in cache:
            cache[key] = certify_compensation(Ar, B_rho, C_bar, notes=notes, what=f"{pl.who}: compensation LMI")
        return cache[key]

    for i, pl in enumerate(plants):
        if zeros[i].real.max() >= 0:
            # a zero in the closed right half-plane rules out strict positive realness: the LMI is
            # infeasible, no need to ask a solver
            continue
        ok, _, G = lmi(i, A_rho[i])
        certified[i], Gamma[i] = ok, G
        g = pl.follower.gains
        if not ok and g.L is None and g.M is None:
            # Passify the residual channel: with A Hurwitz, L = 0 and M = m I give the channel
            # transfer function I/(s+m), strictly positive real (MATH.md §4).
            m_gain = float(np.abs(default_poles(1, 2.0)[0]))
            L_try, M_try = np.zeros((pl.n, pl.p)), m_gain * np.eye(pl.p)
            A_try = _A_rho(pl.A, pl.C, L_try, M_try)
            ok2, _, G2 = lmi(i, A_try)
            if ok2:
                Ls[i], Ms[i], A_rho[i], Gamma[i], certified[i], passified[i] = L_try, M_try, A_try, G2, True, True
                agent_notes[i].append(
                    "L, M chosen to passify the residual channel (L = 0, M = 2I): the paper's compensation is certified"
                )
    # The paper's ρ̄ = B_ρ^T C̄^T C̄ P C̄^T C̄ ρ = (C̄ P C̄^T) ỹ, with P as configured.
    mode = sc.controller.paper_P
    paper_G: list[np.ndarray | None] = [None] * N
    src: list[str] = [""] * N
    lyap = []
    for i, pl in enumerate(plants):
        C_bar = np.hstack([pl.C, np.eye(pl.p)])
        if certified[i] and mode == "auto":
            paper_G[i], src[i] = np.asarray(Gamma[i]).T, "certified LMI: ρ̄ = Γ^T ỹ"
        elif mode == "identity":
            paper_G[i], src[i] = C_bar @ C_bar.T, "P = I: ρ̄ = C̄ C̄^T ỹ"
        else:
            lyap.append(i)
    for _, idx in _groups([A_rho[lyap[j]].shape for j in range(len(lyap))]).items():
        members = [lyap[j] for j in idx]
        P = _lyapunov_batch(np.stack([A_rho[i] for i in members]))
        for j, i in enumerate(members):
            C_bar = np.hstack([plants[i].C, np.eye(plants[i].p)])
            paper_G[i] = C_bar @ P[j] @ C_bar.T
            src[i] = "Lyapunov P (A_ρ^T P + P A_ρ = −I): ρ̄ = C̄ P C̄^T ỹ"
    return Observers(
        tuple(Ls),
        tuple(Ms),
        tuple(A_rho),
        tuple(zeros),
        tuple(certified),
        tuple(passified),
        tuple(g for g in paper_G if g is not None),
        tuple(src),
        tuple(tuple(n_) for n_ in agent_notes),
    )


def attack_model_matrix(im: InternalModel) -> np.ndarray:
    """S of χ̇ = (S ⊗ I_p) χ, χ = [ŷ^a, r̂_1..r̂_d, (u_1, v_1), ...] (MATH.md §4, with oscillators).

    ŷ̇^a = r̂_1 + Σ_k u_k, ṙ̂_j = r̂_{j+1}, u̇_k = ω_k v_k, v̇_k = −ω_k u_k: ŷ^a then follows any
    attack c_0 + c_1 t + … + c_d t^d + Σ_k a_k sin(ω_k t + φ_k) (u_k carries the derivative of
    the k-th sinusoid).
    """
    d, freqs = im.degree, im.frequencies_hz
    D = d + 2 * len(freqs)
    S = np.zeros((1 + D, 1 + D))
    for j in range(d):
        S[j, j + 1] = 1.0
    for k, f in enumerate(freqs):
        u, v = 1 + d + 2 * k, 2 + d + 2 * k
        w = 2.0 * math.pi * f
        S[0, u] = 1.0
        S[u, v] = w
        S[v, u] = -w
    return S


@dataclass(frozen=True)
class InternalModels:
    """Per agent: the resilient estimator's gains on the augmented pair and its observability."""

    S: np.ndarray
    L_im: tuple[np.ndarray, ...]
    M_im: tuple[np.ndarray, ...]
    N: tuple[np.ndarray, ...]
    A_im: tuple[np.ndarray, ...]
    observable: tuple[bool, ...]
    unobservable_at: tuple[complex | None, ...]


def _augmented_pair(pl: AgentPlant, S: np.ndarray, SI: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    n, p = pl.n, pl.p
    SI = np.kron(S, np.eye(p)) if SI is None else SI
    k = n + SI.shape[0]
    A_aug = np.zeros((k, k))
    A_aug[:n, :n] = pl.A
    A_aug[n:, n:] = SI
    C_aug = np.zeros((p, k))
    C_aug[:, :n] = pl.C
    C_aug[:, n : n + p] = np.eye(p)
    return A_aug, C_aug


def design_internal_models(sc: Scenario, plants: Sequence[AgentPlant]) -> InternalModels:
    """(L, M, N) placed on A_aug = diag(A, S ⊗ I_p), C_aug = [C, I, 0] (observable iff no
    eigenvalue of A is a mode of the attack model in a way C cannot tell apart)."""
    im = sc.controller.attack_model
    S = attack_model_matrix(im)
    D = S.shape[0] - 1
    SI = np.kron(S, np.eye(plants[0].p)) if plants else None
    pairs = [_augmented_pair(pl, S, SI) for pl in plants]
    N_ = len(plants)
    observable: list[bool] = [True] * N_
    where: list[complex | None] = [None] * N_
    for _, idx in _groups([pairs[i][0].shape for i in range(N_)]).items():
        A = np.stack([pairs[i][0] for i in idx])
        C = np.stack([pairs[i][1] for i in idx])
        rk = _obsv_rank_batch(A, C)
        bad = [j for j in range(len(idx)) if rk[j] < A.shape[1]]
        if bad:
            pbh = _pbh_batch(A[bad], C[bad], stacked="v", unstable_only=False)
            for j, hit in zip(bad, pbh, strict=True):
                observable[idx[j]] = False
                where[idx[j]] = None if hit is None else hit[0]
    L_im: list[np.ndarray | None] = []
    M_im: list[np.ndarray | None] = []
    Ns: list[np.ndarray | None] = []
    todo = []
    for i, pl in enumerate(plants):
        g = pl.follower.gains
        L_im.append(_mat(g.L_im))
        M_im.append(_mat(g.M_im))
        Ni = None if g.N is None else np.array(g.N, float)
        if Ni is not None and Ni.shape[0] != D:
            raise DesignError(
                f"{pl.who}: gains.N has {Ni.shape[0]} matrices but the internal model has {D} "
                f"(degree {im.degree} + 2 per frequency)"
            )
        Ns.append(Ni)
        if L_im[i] is None or M_im[i] is None or Ni is None:
            if not observable[i]:
                k_aug = pairs[i][0].shape[0]
                lam = where[i]
                at = f" at λ = {_fmt_c(lam)}" if lam is not None else ""
                why = (
                    "A has an eigenvalue at 0"
                    if (lam is not None and abs(lam) < 1e-9)
                    else "A shares a mode with the attack model"
                )
                raise AssumptionError(
                    f"{pl.who}: the internal-model estimator's augmented pair is not observable "
                    f"(rank {obsv_rank(*pairs[i])} < {k_aug}{at}; {why})"
                )
            todo.append(i)
    for _, idx in _groups([pairs[i][0].shape for i in todo]).items():
        members = [todo[j] for j in idx]
        k_aug = pairs[members[0]][0].shape[0]
        A = np.stack([pairs[i][0] for i in members])
        C = np.stack([pairs[i][1] for i in members])
        Gaug = np.swapaxes(
            _place_group(
                np.swapaxes(A, 1, 2),
                np.swapaxes(C, 1, 2),
                np.array(default_poles(k_aug, 1.5, 0.35)),
                [f"{plants[i].who}: internal-model estimator" for i in members],
            ),
            1,
            2,
        )
        for j, i in enumerate(members):
            n, p = plants[i].n, plants[i].p
            L_im[i] = Gaug[j, :n] if L_im[i] is None else L_im[i]
            M_im[i] = Gaug[j, n : n + p] if M_im[i] is None else M_im[i]
            if Ns[i] is None:
                Ns[i] = Gaug[j, n + p :].reshape(D, p, p)
    A_im = []
    for i, pl in enumerate(plants):
        A_aug, C_aug = pairs[i]
        Lm, Mm, Nm = L_im[i], M_im[i], Ns[i]
        assert Lm is not None and Mm is not None and Nm is not None
        A_im.append(A_aug - np.vstack([Lm, Mm, Nm.reshape(D * pl.p, pl.p)]) @ C_aug)
    return InternalModels(
        S,
        tuple(x for x in L_im if x is not None),
        tuple(x for x in M_im if x is not None),
        tuple(x for x in Ns if x is not None),
        tuple(A_im),
        tuple(observable),
        tuple(where),
    )


def design_standard_observers(plants: Sequence[AgentPlant], obs: Observers) -> tuple[np.ndarray, ...]:
    """L_std: the paper's L when A − L C is Hurwitz, else placed at −2, −2.5, ..."""
    L_std: list[np.ndarray | None] = [_mat(pl.follower.gains.L_std) for pl in plants]
    need = [i for i, x in enumerate(L_std) if x is None]
    ev = _eig_batch([plants[i].A - obs.L[i] @ plants[i].C for i in need])
    todo = []
    for i, w in zip(need, ev, strict=True):
        if w.real.max() < 0:
            L_std[i] = obs.L[i].copy()
        else:
            todo.append(i)
    for _, idx in _groups([(plants[i].n, plants[i].p) for i in todo]).items():
        members = [todo[j] for j in idx]
        n = plants[members[0]].n
        K = _place_group(
            np.stack([plants[i].A.T for i in members]),
            np.stack([plants[i].C.T for i in members]),
            np.array(default_poles(n, 2.0)),
            [f"{plants[i].who}: standard observer" for i in members],
        )
        for j, i in enumerate(members):
            L_std[i] = K[j].T
    return tuple(x for x in L_std if x is not None)


def design_agents(sc: Scenario, followers: Sequence[Follower] | None = None) -> tuple[AgentDesign, ...]:
    """Every gain of every follower (the per-agent steps, batched over the swarm)."""
    plants = agent_plants(sc.followers if followers is None else followers)
    check_agent_assumptions(plants)
    reg = solve_regulators(sc, plants)
    ctl = design_controllers(sc, plants, reg)
    solver_notes: list[str] = []
    obs = design_observers(sc, plants, solver_notes)
    ims = design_internal_models(sc, plants)
    L_std = design_standard_observers(plants, obs)
    A_std = [pl.A - l_ @ pl.C for pl, l_ in zip(plants, L_std, strict=True)]
    ev_im, ev_rho, ev_std = _eig_batch(list(ims.A_im)), _eig_batch(list(obs.A_rho)), _eig_batch(A_std)
    freqs = tuple(float(f) for f in sc.controller.attack_model.frequencies_hz)
    out = []
    for i, pl in enumerate(plants):
        out.append(
            AgentDesign(
                id=pl.id,
                n=pl.n,
                m=pl.m,
                p=pl.p,
                nh=pl.Ah.shape[0],
                A=pl.A,
                B=pl.B,
                C=pl.C,
                Ah=pl.Ah,
                Ch=pl.Ch,
                X=reg.leader[i].X,
                U=reg.leader[i].U,
                Xh=reg.formation[i].X,
                Uh=reg.formation[i].U,
                K1=ctl.K1[i],
                K2=ctl.K2[i],
                K3=ctl.K3[i],
                L=obs.L[i],
                M=obs.M[i],
                L_im=ims.L_im[i],
                M_im=ims.M_im[i],
                N=ims.N[i],
                L_std=L_std[i],
                paper_G=obs.paper_G[i],
                paper_G_source=obs.paper_G_source[i],
                A_rho=obs.A_rho[i],
                regulator_residual=reg.leader[i].residual,
                formation_residual=reg.formation[i].residual,
                residual_zeros=obs.zeros[i],
                paper_certified=obs.certified[i],
                passified=obs.passified[i],
                internal_model_observable=ims.observable[i],
                closed_loop_poles=ctl.closed_loop_poles[i],
                observer_poles={
                    "resilient": ev_im[i],
                    "paper": ev_rho[i],
                    "no-compensation": ev_rho[i],
                    "standard": ev_std[i],
                },
                notes=obs.notes[i] + tuple(n_[len(pl.who) + 2 :] for n_ in solver_notes if n_.startswith(f"{pl.who}:")),
                im_model=ims.S,
                im_frequencies_hz=freqs,
                internal_model_unobservable_at=_pair(ims.unobservable_at[i]),
            )
        )
    return tuple(out)


def _pair(z: complex | None) -> tuple[float, float] | None:
    return None if z is None else (float(z.real), float(z.imag))


# --------------------------------------------------------------------------------------------
# K0 (Theorem 1 / Theorem 3)


@dataclass(frozen=True)
class K0Result:
    K0: np.ndarray
    P0: np.ndarray | None
    beta: float
    alpha: float
    lmi1_max_eig: float
    lmi1_transposed_max_eig: float
    lmi2_max_eig: float
    source: str
    notes: tuple[str, ...]


def _k0_inputs(sc: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float, float]:
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    d = sc.controller.K0_design
    r, p = A0.shape[0], C0.shape[0]
    R0 = np.array(d.R0, float) if d.R0 is not None else np.eye(p)
    Q0 = np.array(d.Q0, float) if d.Q0 is not None else 4.0 * np.eye(r)
    return A0, C0, R0, Q0, d.kappa0, d.epsilon, d.P_max


def _lmi_eigs(
    P: np.ndarray, A0: np.ndarray, C0: np.ndarray, R0i: np.ndarray, Q0: np.ndarray, eps: float, beta: float
) -> tuple[float, float, float]:
    CRC = C0.T @ R0i @ C0
    l1 = np.linalg.eigvalsh(P @ A0 + A0.T @ P - CRC + Q0).max()
    l1t = np.linalg.eigvalsh(A0 @ P + P @ A0.T - CRC + Q0).max()
    l2 = np.linalg.eigvalsh(P @ A0 + A0.T @ P + eps * CRC - beta * P).max()
    return float(l1), float(l1t), float(l2)


def design_K0(sc: Scenario) -> K0Result:
    """K0 = κ0 P0^{-1} C0^T R0^{-1} with P0 from (optimization)-(ARE), made well-posed.

    As posed, "minimise β" is unbounded below (β → 0 as P0 → ∞, so K0 → 0, MATH.md §3). Phalanx
    adds λ_max(P0) <= P_max (scenario ``controller.K0_design.P_max``) and bisects on β: for a
    fixed β both LMIs are convex in P0 and are solved with cvxpy (Clarabel, else SCS). An explicit
    K0 is checked instead: its P0 = κ0 C0^T (K0 R0)^{-1} (when C0 is square) is tested against
    both LMIs and the transposed first LMI, and β is the least value the second LMI allows.
    """
    import cvxpy as cp

    A0, C0, R0, Q0, kappa0, eps, P_max = _k0_inputs(sc)
    r = A0.shape[0]
    R0i = np.linalg.inv(R0)
    CRC = C0.T @ R0i @ C0
    notes: list[str] = []
    solver_notes: list[str] = []
    if sc.controller.K0 is not None:
        K0 = np.array(sc.controller.K0, float)
        P0 = None
        if C0.shape[0] == r:
            try:
                P0 = kappa0 * C0.T @ np.linalg.inv(K0 @ R0)
            except np.linalg.LinAlgError:
                P0 = None
        if P0 is None:
            return K0Result(
                K0,
                None,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                "explicit",
                ("P0 cannot be recovered from K0 (C0 not square or K0 singular)",),
            )
        asym = float(np.abs(P0 - P0.T).max())
        P0 = 0.5 * (P0 + P0.T)
        if asym > 1e-6 * np.abs(P0).max():
            notes.append(
                f"the P0 implied by K0 is not symmetric (max |P0 - P0^T| = {asym:.3g}); its symmetric part is used"
            )
        ev = np.linalg.eigvalsh(P0)
        if ev.min() <= 0:
            notes.append(f"the P0 implied by K0 is not positive definite (eigenvalues {np.round(ev, 4).tolist()})")
        Pi = np.linalg.inv(sla.sqrtm(P0).real) if ev.min() > 0 else None
        beta = (
            float(np.linalg.eigvalsh(Pi @ (P0 @ A0 + A0.T @ P0 + eps * CRC) @ Pi).max()) if Pi is not None else math.nan
        )
        beta = max(beta, 0.0) + 1e-9 if math.isfinite(beta) else beta
        l1, l1t, l2 = _lmi_eigs(P0, A0, C0, R0i, Q0, eps, beta)
        alpha = float(np.linalg.eigvalsh(Q0).min() / ev.max())
        if l1 >= 0:
            e1 = np.linalg.eigvalsh(P0 @ A0 + A0.T @ P0 - CRC + Q0)
            notes.append(
                f"K0's P0 violates the first LMI of (ARE) as written (eigenvalues {np.round(e1, 1).tolist()})"
                + ("; it satisfies the transposed form A0 P + P A0^T - C0^T R0^-1 C0 + Q0 < 0" if l1t < 0 else "")
            )
        return K0Result(K0, P0, beta, alpha, l1, l1t, l2, "explicit", tuple(notes))

    # one parametrised problem (β a cvxpy Parameter: compiled once, re-solved per bisection step)
    P = cp.Variable((r, r), symmetric=True)
    beta_p = cp.Parameter(nonneg=True)
    margin = 1e-6
    prob = cp.Problem(
        cp.Minimize(0),
        [
            P >> margin * np.eye(r),
            P << P_max * np.eye(r),
            P @ A0 + A0.T @ P - CRC + Q0 << -margin * np.eye(r),
            P @ A0 + A0.T @ P + eps * CRC - beta_p * P << -margin * np.eye(r),
        ],
    )

    def feasible(beta: float) -> np.ndarray | None:
        beta_p.value = beta
        status = _solve_sdp(prob, solver_notes, "K0 SDP (bisection on β)")
        if status in ("optimal", "optimal_inaccurate") and P.value is not None:
            Pv: np.ndarray = 0.5 * (P.value + P.value.T)
            l1, _, l2 = _lmi_eigs(Pv, A0, C0, R0i, Q0, eps, beta)
            if l1 < 0 and l2 < 0 and np.linalg.eigvalsh(Pv).min() > 0:
                return Pv
        return None

    hi = 1.0
    P_hi = feasible(hi)
    while P_hi is None and hi < 1e6:
        hi *= 4.0
        P_hi = feasible(hi)
    if P_hi is None:
        raise DesignError(
            "K0: the LMIs of Theorem 1 (ARE) are infeasible for this A0, C0, Q0, R0, epsilon with "
            f"lambda_max(P0) <= P_max = {P_max}; raise P_max or lower Q0"
        )
    lo = 0.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        Pm = feasible(mid)
        if Pm is None:
            lo = mid
        else:
            hi, P_hi = mid, Pm
        if hi - lo < 1e-4 * max(1.0, hi):
            break
    P0 = P_hi
    K0 = kappa0 * np.linalg.solve(P0, C0.T @ R0i)
    l1, l1t, l2 = _lmi_eigs(P0, A0, C0, R0i, Q0, eps, hi)
    alpha = float(np.linalg.eigvalsh(Q0).min() / np.linalg.eigvalsh(P0).max())
    notes.append(f"minimise β made well-posed by λ_max(P0) <= P_max = {P_max}; bisection on β with cvxpy")
    return K0Result(K0, P0, float(hi), alpha, l1, l1t, l2, "designed", tuple(notes + solver_notes))


# --------------------------------------------------------------------------------------------
# Topologies and the schedule


@dataclass(frozen=True)
class Topologies:
    """The graphs, their membership of Ξ_c, the schedule in ticks and what Theorem 1 needs of them."""

    connected: dict[str, bool]
    graphs: dict[str, Graph]
    schedule: TickSchedule
    used: tuple[str, ...]
    certificate: GraphCertificate
    eig_H: dict[str, np.ndarray]


def design_topologies(sc: Scenario) -> Topologies:
    connected = classify_topologies(sc)
    graphs = {name: build_graph(sc, name) for name in sc.topologies}
    sched = build_schedule(sc, connected=connected)
    used = tuple(dict.fromkeys(sched.names))
    if not any(connected[n] for n in used):
        raise AssumptionError(
            "schedule: no topology it uses has a directed spanning tree rooted at the leader "
            f"(Assumption 1); topologies used: {', '.join(used)}"
        )
    gc = graph_certificate([graphs[n] for n in used], [connected[n] for n in used])
    eig_H = {n: np.linalg.eigvals(graphs[n].H) for n in used}
    return Topologies(connected, graphs, sched, used, gc, eig_H)


def schedule_shares(sched: TickSchedule, connected: dict[str, bool], n_ticks: int) -> ScheduleShares:
    """Assumption 1 on the schedule: the total share T^b/T^c and the worst over [tε, t), t > tε.

    The worst ratio of an interval starting at tε peaks at the end of a disconnected run; tε is
    taken at the start of a connected run in the first period (or the first half of the horizon)
    that makes the worst ratio least: Assumption 1 asks for one tε, before which the error may
    grow by a bounded factor; T_ε = tε − t0 is that slack.
    """
    seg = sched.topology_per_tick(n_ticks)
    conn = np.array([connected[sched.names[s]] for s in range(len(sched.names))])[seg]
    dt = sched.dt
    t_c, t_b = float(conn.sum()) * dt, float((~conn).sum()) * dt
    total = t_b / t_c if t_c > 0 else math.inf
    if t_b == 0:
        return ScheduleShares(total, 0.0, 0.0, math.nan)
    edges = np.flatnonzero(np.diff(conn.astype(np.int8))) + 1
    starts = np.r_[0, edges]
    lens = np.diff(np.r_[starts, conn.size])
    kind = conn[starts]
    cb = np.cumsum(np.where(kind, 0, lens)) * dt  # T^b at the end of each run
    cc = np.cumsum(np.where(kind, lens, 0)) * dt
    ends = (starts + lens) * dt
    # tε among the connected-run starts of the first period (repeating) or the first half of the
    # horizon, so every candidate is judged on intervals at least half the horizon long
    first = sched.period_ticks if sched.repeat else conn.size // 2
    cand = np.flatnonzero(kind & (starts < max(first, 1)))[:256]
    best = (math.inf, math.nan, math.nan)
    disc = np.flatnonzero(~kind)
    for s in cand:
        j = disc[disc > s]
        if j.size == 0:
            best = min(best, (0.0, float(starts[s] * dt), math.nan))
            continue
        b0 = cb[s - 1] if s > 0 else 0.0
        c0 = cc[s - 1] if s > 0 else 0.0
        ratio = (cb[j] - b0) / (cc[j] - c0)
        w = int(np.argmax(ratio))
        best = min(best, (float(ratio[w]), float(starts[s] * dt), float(ends[j[w]])))
    return ScheduleShares(total, best[0], best[1], best[2])


# --------------------------------------------------------------------------------------------
# The certificate


@dataclass(frozen=True)
class Theorem1:
    """The continuous-time conditions of Theorem 1 (3) and what they guarantee."""

    kappa_range: tuple[float, float]
    kappa_ok: bool
    tau_act: float
    tau_a_min: float
    shares: ScheduleShares
    switches: int
    pi_max: float
    eta: float
    abscissa: dict[str, float]
    holds: bool
    warnings: tuple[str, ...]


def theorem1(sc: Scenario, topo: Topologies, k0: K0Result) -> Theorem1:
    warnings: list[str] = []
    gc = topo.certificate
    d = sc.controller.K0_design
    kappa0, eps = d.kappa0, d.epsilon
    lo, hi = 1.0 / gc.lambda_m, (eps / gc.sigma_m if gc.sigma_m > 0 else math.inf)
    kappa_ok = lo < kappa0 < hi
    if not kappa_ok:
        warnings.append(f"κ0 = {kappa0} is outside ({lo:.4g}, {hi:.4g}) required by Theorem 1")
    n_ticks = max(1, int(round(sc.timing.duration_s / sc.timing.dt)))
    sched = topo.schedule
    horizon = max(n_ticks, sched.period_ticks if sched.repeat else n_ticks)
    tau_act, _, switches = sched.stats(horizon, topo.connected)
    shares = schedule_shares(sched, topo.connected, horizon)
    share = shares.worst
    alpha, beta, mu = k0.alpha, k0.beta, gc.mu
    lmi_ok = k0.lmi1_max_eig < 0 and k0.lmi2_max_eig < 0
    if not (k0.lmi1_max_eig < 0):
        warnings.append("the first LMI of (ARE) does not hold for K0's P0, so α is not certified")
    pi_max = (
        alpha / beta
        if (math.isfinite(alpha) and math.isfinite(beta) and beta > 0)
        else (math.inf if beta == 0 else math.nan)
    )
    eta_star_sup = (alpha - share * beta) / (1 + share) if math.isfinite(share) else -math.inf
    if mu == 1.0:
        tau_a_min = 0.0  # ln μ = 0: any dwell time will do
    else:
        tau_a_min = (math.log(mu) / eta_star_sup) if eta_star_sup > 0 else math.inf
    eta = eta_star_sup - (math.log(mu) / tau_act if math.isfinite(tau_act) and mu > 1 else 0.0)
    pi_ok = share < pi_max
    tau_ok = tau_act > tau_a_min or mu == 1.0
    holds = bool(kappa_ok and lmi_ok and pi_ok and tau_ok and eta > 0)
    if not pi_ok:
        warnings.append(
            f"the schedule's worst disconnected share {share:.4g} (over [tε, t), tε = {shares.t_epsilon:g} s; "
            f"total {shares.total:.4g}) is not below π_max = α/β = {pi_max:.4g}"
        )
    if not tau_ok:
        warnings.append(f"the schedule's average dwell time {tau_act:.4g} s is not above τ_a,min = {tau_a_min:.4g} s")
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    KC = k0.K0 @ C0
    abscissa = {n: estimator_abscissa(topo.graphs[n].H, A0, KC, topo.eig_H[n]) for n in topo.used}
    for n in topo.used:
        if topo.connected[n] and abscissa[n] >= 0:
            warnings.append(
                f"topology {n}: the leader-estimator error system is not Hurwitz with this K0 "
                f"(abscissa {abscissa[n]:.4g})"
            )
    if len(sc.leaders) > 1:
        for n in topo.used:
            bad = containment_target_report(topo.graphs[n])
            if bad:
                ids = [sc.follower_ids[i] for i in bad]
                warnings.append(
                    f"topology {n}: followers {ids} hear some but not all leaders (or with unequal weights); "
                    "their estimates converge to a point other than Σ γ_k x_k (MATH.md §2)"
                )
    return Theorem1(
        (lo, hi), kappa_ok, tau_act, tau_a_min, shares, switches, pi_max, eta, abscissa, holds, tuple(warnings)
    )


def _fmt_dt(h: float) -> str:
    if h == 0:
        return "no dt"
    if not math.isfinite(h):
        return "any dt"
    return f"dt <= {h:.3g} s ({1.0 / h:.3g} Hz)"


def certified_methods(method: str) -> list[str]:
    """The methods a certificate covers: the built-ins and the run's own."""
    return list(METHODS) + ([method] if method not in METHODS else [])


def certify(
    sc: Scenario,
    method: str,
    agents: Sequence[AgentDesign],
    topo: Topologies,
    k0: K0Result,
    *,
    dt: float | None = None,
    method_gains: dict[str, dict[int, dict[str, np.ndarray]]] | None = None,
) -> Certificate:
    """The certificate: Theorem 1, the compensation LMI, and the sampled loop at ``dt`` of every
    method of :func:`certified_methods` (a nonlinear one without a linear part is left out of the
    sampled data and the attack response, with a note: "nonlinear: not certified")."""
    t1 = theorem1(sc, topo, k0)
    gc = topo.certificate
    warnings = list(t1.warnings)
    notes = list(k0.notes)
    dt = float(dt if dt is not None else sc.timing.dt)
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    sched = topo.schedule if dt == sc.timing.dt else build_schedule(sc, connected=topo.connected, dt=dt)
    n_ticks = max(1, int(round(sc.timing.duration_s / dt)))
    gains = method_gains or {}
    systems = {m: systems_of(sc, agents, k0.K0, m, gains.get(m)) for m in certified_methods(method)}
    sampled = sampled_certificate(
        systems,
        method,
        topo.graphs,
        topo.connected,
        topo.used,
        topo.eig_H,
        sched,
        A0,
        k0.K0 @ C0,
        dt,
        sc.timing.duration_s,
        n_ticks,
    )
    # the paper's compensation, analysed for every agent (the certificate's paper_* rows)
    paper = paper_sampled(systems["paper"], dt, sc.timing.duration_s)
    response = {}
    for m, syss in systems.items():
        try:
            response[m] = attack_response(syss, m, dt)[0]
        except NotCertified as err:
            notes.append(f"{err}: no sampled certificate, no attack response")
    gammas = gamma_norms(agents)
    rows = []
    for a in agents:
        ps = paper.get(a.id)
        both = bool(a.paper_certified and ps is not None and ps.certified)
        if not a.paper_certified:
            unstable = [z for z in a.residual_zeros if z.real >= -1e-9]
            warnings.append(
                f"agent {a.id}: the paper's compensation is not certified (residual-channel zeros "
                f"{', '.join(_fmt_c(complex(z)) for z in sorted(unstable, key=lambda z: -z.real)) or 'none unstable'}"
                "): "
                "method 'paper' is expected to diverge"
            )
        elif not both and ps is not None:
            warnings.append(
                f"agent {a.id}: the paper's compensation is certified in continuous time but not for the loop "
                "sampled at "
                f"dt = {dt:g} s: its adaptive gain drifts at ‖Γ‖·dt/2 = {ps.drift_rate_per_s:.3g} /s "
                f"(‖Γ‖ = {gammas[a.id]:.3g}) over the {ps.horizon_s:g} s horizon"
                + (
                    f", and its linear part has spectral radius {ps.linear_spectral_radius:.4g}"
                    if ps.linear_spectral_radius >= 1
                    else ""
                )
                + f"; certified for dt <= {ps.max_dt:.3g} s"
            )
        for note in a.notes:
            notes.append(f"agent {a.id}: {note}")
        rows.append(
            AgentCertificate(
                id=a.id,
                residual_zeros=a.residual_zeros,
                paper_compensation_certified=both,
                paper_compensation_certified_continuous=bool(a.paper_certified),
                passified=bool(a.passified),
                internal_model_observable=bool(a.internal_model_observable),
                internal_model_unobservable_at=(
                    None if a.internal_model_unobservable_at is None else complex(*a.internal_model_unobservable_at)
                ),
                paper_rho_gain=a.paper_G_source,
                regulator_residual=a.regulator_residual,
                formation_residual=a.formation_residual,
                paper_gamma_norm=gammas[a.id],
                paper_sampled=ps,
            )
        )
    for m, sm in sampled.methods.items():
        if m == method and not sm.stable:
            warnings.append(
                f"method '{m}': the loop sampled at dt = {dt:g} s is not stable "
                f"(spectral radius {sm.max_spectral_radius:.6g}"
                + (
                    f", switched {sm.switched.spectral_radius_per_tick:.6g} per tick"
                    if sm.switched.stable is False
                    else ""
                )
                + f"); it is stable for {_fmt_dt(sm.max_stable_dt)}, limited by {sm.limited_by}"
            )
        if sm.switched.basis == "per-mode" and m == method:
            notes.append(f"sampled data: {sm.switched.note}")
    for m, resp in response.items():
        amp = {i: r for i, r in resp.items() if r.stable and r.hinf > 1.0}
        if amp:
            worst = max(amp.items(), key=lambda kv: kv[1].hinf)
            notes.append(
                f"method '{m}' amplifies sensor attacks on {len(amp)} of {len(resp)} agents "
                f"(H∞ up to {worst[1].hinf:.3g} "
                f"at {worst[1].worst_hz:.3g} Hz on agent {worst[0]}; see attack_response)"
            )
    im = sc.controller.attack_model
    return Certificate(
        leaders=len(sc.leaders),
        topologies_connected=tuple(gc.connected),
        topologies_disconnected=tuple(gc.disconnected),
        theta=gc.thetas,
        mu=gc.mu,
        lambda_m=gc.lambda_m,
        sigma_m=gc.sigma_m,
        sigma_m_singular_value=gc.sigma_m_singular,
        Phi=gc.Phi,
        alpha=k0.alpha,
        beta=k0.beta,
        kappa0=sc.controller.K0_design.kappa0,
        epsilon=sc.controller.K0_design.epsilon,
        kappa0_range=t1.kappa_range,
        kappa0_in_range=t1.kappa_ok,
        K0_source=k0.source,
        P0=k0.P0,
        lmi1_max_eig=k0.lmi1_max_eig,
        lmi1_transposed_max_eig=k0.lmi1_transposed_max_eig,
        lmi2_max_eig=k0.lmi2_max_eig,
        tau_a_min=t1.tau_a_min,
        pi_max=t1.pi_max,
        average_dwell_time=t1.tau_act,
        shares=t1.shares,
        switches=t1.switches,
        eta=t1.eta,
        estimator_abscissa=t1.abscissa,
        holds=t1.holds,
        warnings=tuple(warnings),
        notes=tuple(notes),
        agents=tuple(rows),
        internal_model={"degree": im.degree, "frequencies_hz": list(im.frequencies_hz), "blocks": im.blocks},
        sampled_data=sampled,
        attack_response=response,
    )


# --------------------------------------------------------------------------------------------
# Whole-scenario design


def _own_loop_poles(
    sc: Scenario,
    agents: Sequence[AgentDesign],
    K0: np.ndarray,
    method: str,
    gains: dict[int, dict[str, np.ndarray]] | None,
) -> tuple[AgentDesign, ...]:
    """A method other than the built-ins: the poles the design reports for it are those of each
    agent's own continuous-time loop (its declared blocks but ζ and h; for the built-ins, the
    observer's), none for a method that offers no linear part."""
    from phalanx.core.sampled import NotCertified, error_loops

    try:
        loops = error_loops(systems_of(sc, agents, K0, method, gains), method)
    except NotCertified:
        return tuple(dataclasses.replace(a, observer_poles={**a.observer_poles, method: np.zeros(0)}) for a in agents)
    poles = {i: np.linalg.eigvals(lp.F[g] + lp.J[g] @ lp.Cy[g]) for lp in loops for g, i in enumerate(lp.ids)}
    return tuple(dataclasses.replace(a, observer_poles={**a.observer_poles, method: poles[a.id]}) for a in agents)


def check_leader(sc: Scenario) -> None:
    """(A0, C0) detectable, or an AssumptionError."""
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    bad = pbh_rank_deficiency(A0, C0, stacked="v", unstable_only=True)
    if bad is not None:
        lam, rk = bad
        raise AssumptionError(
            f"leader: (A0, C0) is not detectable; rank [A0-λI; C0] = {rk} < {A0.shape[0]} at λ = {_fmt_c(lam)}"
        )


def design(sc: Scenario, *, method: str | None = None, dt: float | None = None) -> Design:
    """Design every gain of a scenario and compute the certificate.

    Parameters
    ----------
    sc
        The scenario.
    method
        The method the run uses (default: the scenario's); the certificate covers every method.
    dt
        The step the sampled-data certificate is computed for (default: the scenario's
        ``timing.dt``; for a realtime run at ``--rate R``, 1/R).

    Raises
    ------
    AssumptionError
        A standing assumption fails (names the agent or graph and the test).
    DesignError
        A design step fails.
    """
    method = method or sc.controller.method
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise DesignError(f"dt must be a positive number of seconds, got {dt}")
    check_method(sc, method)
    check_leader(sc)
    agents = design_agents(sc)
    topo = design_topologies(sc)
    k0 = design_K0(sc)
    gains = {m: g for m in certified_methods(method) if (g := design_method(sc, agents, k0.K0, m))}
    if any(method not in a.observer_poles for a in agents):
        agents = _own_loop_poles(sc, agents, k0.K0, method, gains.get(method))
    cert = certify(sc, method, agents, topo, k0, dt=dt, method_gains=gains)
    return Design(sc, method, agents, k0.K0, topo.graphs, topo.connected, cert, gains)
