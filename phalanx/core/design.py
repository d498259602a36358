"""Gain design and the paper's conditions, as a certificate.

From a :class:`~phalanx.core.scenario.Scenario` this module computes, per follower, the regulator
solutions (SystemDynamicRegulatedEquation, FormationRegulatorEquation), K1, K2, K3
(FormationTrackingCondition), the observer and attack-estimator gains for every method, and, for
the swarm, K0 (Theorem 1, made well-posed) with the certificate of Theorems 1/3 and the LMI test of
whether the paper's compensation (SensorCompensationSignal) is sound on each agent (MATH.md §4).

Assumption violations raise :class:`~phalanx.core.errors.AssumptionError` naming the agent or graph;
sufficient conditions that fail are warnings in the certificate.
"""

from __future__ import annotations

import math
import warnings as _warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from scipy.signal import place_poles

from phalanx.core.errors import AssumptionError, DesignError
from phalanx.core.graphs import (
    build_graph,
    classify_topologies,
    containment_target_report,
    graph_certificate,
)
from phalanx.core.gains import AgentDesign, Design, _cplx
from phalanx.core.scenario import Follower, Scenario
from phalanx.core.schedule import build_schedule

TOL = 1e-8


# --------------------------------------------------------------------------------------------
# Linear-algebra building blocks


@dataclass(frozen=True)
class RegulatorSolution:
    """X S = A X + B U, R = C X solved by a Kronecker least-squares system."""

    X: np.ndarray
    U: np.ndarray
    residual: float


def solve_regulator(A: np.ndarray, B: np.ndarray, C: np.ndarray, S: np.ndarray, R: np.ndarray) -> RegulatorSolution:
    """Solve X S = A X + B U and C X = R for (X, U); the residual says whether it is exact."""
    n, m = B.shape
    q = S.shape[0]
    In, Iq = np.eye(n), np.eye(q)
    top = np.hstack([np.kron(S.T, In) - np.kron(Iq, A), -np.kron(Iq, B)])
    bot = np.hstack([np.kron(Iq, C), np.zeros((C.shape[0] * q, m * q))])
    lhs = np.vstack([top, bot])
    rhs = np.concatenate([np.zeros(n * q), R.reshape(-1, order="F")])
    sol, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    X = sol[: n * q].reshape((n, q), order="F")
    U = sol[n * q :].reshape((m, q), order="F")
    res = float(max(np.abs(X @ S - A @ X - B @ U).max(initial=0.0), np.abs(C @ X - R).max(initial=0.0)))
    return RegulatorSolution(X, U, res)


def pbh_rank_deficiency(A: np.ndarray, other: np.ndarray, *, stacked: str, unstable_only: bool) -> tuple[float, int] | None:
    """First eigenvalue λ (Re λ >= 0 when ``unstable_only``) where [A−λI, B] (``stacked='h'``) or
    [A−λI; C] (``'v'``) loses rank; returns (λ, rank) or None."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if unstable_only and lam.real < -1e-9:
            continue
        Mx = np.hstack([A - lam * np.eye(n), other]) if stacked == "h" else np.vstack([A - lam * np.eye(n), other])
        rk = np.linalg.matrix_rank(Mx, tol=1e-9 * max(1.0, np.abs(Mx).max()))
        if rk < n:
            return complex(lam), int(rk)
    return None


def obsv_rank(A: np.ndarray, C: np.ndarray) -> int:
    n = A.shape[0]
    O = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
    return int(np.linalg.matrix_rank(O, tol=1e-9 * max(1.0, np.abs(O).max())))


def place(A: np.ndarray, B: np.ndarray, poles: list[float] | np.ndarray, what: str) -> np.ndarray:
    """K with eig(A − B K) = poles (scipy's place_poles), or a DesignError naming ``what``."""
    poles = np.asarray(poles, dtype=complex)
    if poles.size != A.shape[0]:
        raise DesignError(f"{what}: expected {A.shape[0]} poles, got {poles.size}")
    want = np.sort_complex(poles)
    target = poles if np.any(poles.imag) else poles.real

    def ok(K: np.ndarray) -> bool:
        got = np.sort_complex(np.linalg.eigvals(A - B @ K))
        return bool(np.max(np.abs(got - want)) <= 1e-4 * max(1.0, np.abs(want).max()))

    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")
        try:
            # Yang–Tits (scipy) maximises the robustness of the placement; three sweeps are
            # enough here and a tenth of the default cost
            K = np.real(place_poles(A, B, target, maxiter=3).gain_matrix)
        except (ValueError, np.linalg.LinAlgError) as err:
            raise DesignError(f"{what}: pole placement failed ({err})") from None
    if not ok(K):
        got = np.sort_complex(np.linalg.eigvals(A - B @ K))
        raise DesignError(f"{what}: pole placement missed its poles (got {np.round(got, 4)})")
    return K


def invariant_zeros(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Finite invariant zeros of a square system (A, B, C, 0) from the Rosenbrock pencil."""
    n, m = B.shape
    p = C.shape[0]
    Mx = np.block([[A, B], [C, np.zeros((p, m))]])
    Nx = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((p, n)), np.zeros((p, m))]])
    w = sla.eigvals(Mx, Nx)
    w = w[np.isfinite(w)]
    return w[np.abs(w) < 1e8]


def spectral_abscissa(Mx: np.ndarray) -> float:
    return float(np.max(np.linalg.eigvals(Mx).real))


def estimator_abscissa(H: np.ndarray, A0: np.ndarray, KC: np.ndarray) -> float:
    """Spectral abscissa of I⊗A0 − H⊗K0C0 (DistributedLeaderErrorSystem) for a fixed graph.

    With the Schur form H = U T U*, the matrix is similar to the block-triangular I⊗A0 − T⊗K0C0,
    so its eigenvalues are those of A0 − λ_j(H) K0C0 over the eigenvalues λ_j of H: N small
    eigenproblems instead of one of size N·r.
    """
    lam = np.linalg.eigvals(H)
    blocks = A0[None, :, :] - lam[:, None, None] * KC[None, :, :]
    return float(np.max(np.linalg.eigvals(blocks).real))


def default_poles(n: int, start: float, step: float = 0.5) -> list[float]:
    return [-(start + step * k) for k in range(n)]


def _solve_sdp(problem: Any) -> str:
    import cvxpy as cp

    for solver in ("CLARABEL", "SCS"):
        if solver in cp.installed_solvers():
            try:
                problem.solve(solver=solver)
                return str(problem.status)
            except cp.error.SolverError:
                continue
    raise DesignError("no SDP solver is installed for cvxpy (install clarabel or scs)")


def certify_compensation(A_rho: np.ndarray, B_rho: np.ndarray, C_bar: np.ndarray) -> tuple[bool, np.ndarray | None, np.ndarray | None]:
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
    status = _solve_sdp(prob)
    if status not in ("optimal", "optimal_inaccurate") or P.value is None:
        return False, None, None
    Pv = 0.5 * (P.value + P.value.T)
    Gv = np.asarray(G.value)
    ok = (
        np.linalg.eigvalsh(Pv).min() > 0
        and np.linalg.eigvalsh(A_rho.T @ Pv + Pv @ A_rho).max() < 0
        and np.abs(Pv @ B_rho - C_bar.T @ Gv).max() < 1e-5 * max(1.0, np.abs(Pv).max())
    )
    return bool(ok), Pv, Gv


# --------------------------------------------------------------------------------------------
# Results


# --------------------------------------------------------------------------------------------
# Per-agent design


def _mat(v: Any) -> np.ndarray | None:
    return None if v is None else np.array(v, dtype=float)


def design_agent(sc: Scenario, f: Follower) -> AgentDesign:
    A, B, C = np.array(f.A, float), np.array(f.B, float), np.array(f.C, float)
    Ah, Ch = np.array(f.Ah, float), np.array(f.Ch, float)
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    n, m = B.shape
    p = C.shape[0]
    who = f"agent {f.id}"
    notes: list[str] = []

    bad = pbh_rank_deficiency(A, B, stacked="h", unstable_only=True)
    if bad is not None:
        lam, rk = bad
        raise AssumptionError(f"{who}: (A, B) is not stabilizable; rank [A-λI, B] = {rk} < {n} at λ = {_fmt_c(lam)}")
    rk = obsv_rank(A, C @ A)
    if rk < n:
        raise AssumptionError(f"{who}: (A, C·A) is not observable (Assumption 3); rank {rk} < {n}")

    reg = solve_regulator(A, B, C, A0, C0)
    if reg.residual > 1e-6:
        raise AssumptionError(
            f"{who}: regulator equation X A0 = A X + B U, C0 = C X has no solution (residual {reg.residual:.3g})"
        )
    form = solve_regulator(A, B, C, Ah, Ch)
    if form.residual > 1e-6:
        raise AssumptionError(
            f"{who}: formation regulator equation Xh Ah = A Xh + B Uh, Ch = C Xh has no solution "
            f"(residual {form.residual:.3g})"
        )

    g = f.gains
    K1 = _mat(g.K1)
    if K1 is None:
        d = f.K1_design or sc.K1_design
        if d.method == "lqr":
            Q = _mat(d.Q) if d.Q is not None else np.eye(n)
            R = _mat(d.R) if d.R is not None else np.eye(m)
            if Q.shape != (n, n) or R.shape != (m, m):
                raise DesignError(f"{who}: LQR weights must be {n}x{n} and {m}x{m}")
            try:
                Pc = sla.solve_continuous_are(A, B, Q, R)
            except (ValueError, np.linalg.LinAlgError) as err:
                raise DesignError(f"{who}: LQR Riccati equation failed ({err})") from None
            K1 = -np.linalg.solve(R, B.T @ Pc)
        else:
            poles = d.poles if (d.poles is not None and len(d.poles) == n) else default_poles(n, 1.0, 1.0)
            K1 = -place(A, B, poles, f"{who}: K1")
    cl = np.linalg.eigvals(A + B @ K1)
    if cl.real.max() >= 0:
        raise DesignError(f"{who}: A + B K1 is not Hurwitz (poles {np.round(cl, 4)})")
    K2 = reg.U - K1 @ reg.X
    K3 = form.U - K1 @ form.X

    # Observer of the paper (Proposition 0): A_ρ = Ā − [L; M] C̄.
    A_bar = sla.block_diag(A, np.zeros((p, p)))
    C_bar = np.hstack([C, np.eye(p)])
    B_rho = np.vstack([np.zeros((n, p)), np.eye(p)])
    obs_poles = f.observer_poles
    L, M = _mat(g.L), _mat(g.M)
    passified = False
    if L is None or M is None:
        poles = obs_poles if (obs_poles is not None and len(obs_poles) == n + p) else default_poles(n + p, 2.0)
        Gm = place(A_bar.T, C_bar.T, poles, f"{who}: observer (L, M)").T
        L = Gm[:n] if L is None else L
        M = Gm[n:] if M is None else M
    A_rho = np.block([[A - L @ C, -L], [-M @ C, -M]])
    if np.linalg.eigvals(A_rho).real.max() >= 0:
        raise DesignError(f"{who}: A_ρ is not Hurwitz with the given L, M (poles {np.round(np.linalg.eigvals(A_rho), 4)})")
    zeros = invariant_zeros(A_rho, B_rho, C_bar)
    if zeros.size and zeros.real.max() >= 0:
        # a zero in the closed right half-plane rules out strict positive realness: the LMI
        # is infeasible, no need to ask a solver
        certified, P_cert, Gamma = False, None, None
    else:
        certified, P_cert, Gamma = certify_compensation(A_rho, B_rho, C_bar)
    if not certified and (g.L is None and g.M is None) and np.linalg.eigvals(A).real.max() < 0:
        # Passify the residual channel: with A Hurwitz, L = 0 and M = m I give the channel
        # transfer function I/(s+m), strictly positive real (MATH.md §4).
        m_gain = float(np.abs(default_poles(1, 2.0)[0]))
        L_try, M_try = np.zeros((n, p)), m_gain * np.eye(p)
        A_try = np.block([[A - L_try @ C, -L_try], [-M_try @ C, -M_try]])
        ok, P_try, G_try = certify_compensation(A_try, B_rho, C_bar)
        if ok:
            L, M, A_rho, P_cert, Gamma, certified, passified = L_try, M_try, A_try, P_try, G_try, True, True
            zeros = invariant_zeros(A_rho, B_rho, C_bar)
            notes.append("L, M chosen to passify the residual channel (L = 0, M = 2I): the paper's compensation is certified")

    # The paper's ρ̄ = B_ρ^T C̄^T C̄ P C̄^T C̄ ρ = (C̄ P C̄^T) ỹ, with P as configured.
    mode = sc.controller.paper_P
    if certified and mode == "auto":
        paper_G, src = np.asarray(Gamma).T, "certified LMI: ρ̄ = Γ^T ỹ"
    elif mode == "identity":
        paper_G, src = C_bar @ C_bar.T, "P = I: ρ̄ = C̄ C̄^T ỹ"
    else:
        P_lyap = sla.solve_continuous_lyapunov(A_rho.T, -np.eye(n + p))
        paper_G, src = C_bar @ P_lyap @ C_bar.T, "Lyapunov P (A_ρ^T P + P A_ρ = −I): ρ̄ = C̄ P C̄^T ỹ"

    # Internal-model attack estimator (MATH.md §4), degree d.
    dgr = sc.controller.internal_model_degree
    k_aug = n + p * (1 + dgr)
    A_aug = np.zeros((k_aug, k_aug))
    A_aug[:n, :n] = A
    for k in range(dgr):
        r0 = n + p * k
        A_aug[r0 : r0 + p, r0 + p : r0 + 2 * p] = np.eye(p)
    C_aug = np.hstack([C, np.eye(p), np.zeros((p, p * dgr))])
    im_observable = obsv_rank(A_aug, C_aug) == k_aug
    L_im, M_im = _mat(g.L_im), _mat(g.M_im)
    N = None if g.N is None else np.array(g.N, float)
    if N is not None and N.shape[0] != dgr:
        raise DesignError(f"{who}: gains.N has {N.shape[0]} matrices but internal_model_degree is {dgr}")
    if L_im is None or M_im is None or N is None:
        if not im_observable:
            raise AssumptionError(
                f"{who}: the internal-model estimator's augmented pair is not observable "
                f"(rank {obsv_rank(A_aug, C_aug)} < {k_aug}; A has an eigenvalue at 0)"
            )
        poles = default_poles(k_aug, 1.5, 0.35)
        Gaug = place(A_aug.T, C_aug.T, poles, f"{who}: internal-model estimator").T
        L_im = Gaug[:n] if L_im is None else L_im
        M_im = Gaug[n : n + p] if M_im is None else M_im
        if N is None:
            N = Gaug[n + p :].reshape(dgr, p, p)
    A_im = A_aug - np.vstack([L_im, M_im, N.reshape(dgr * p, p)]) @ C_aug

    L_std = _mat(g.L_std)
    if L_std is None:
        if np.linalg.eigvals(A - L @ C).real.max() < 0:
            L_std = L.copy()
        else:
            L_std = place(A.T, C.T, default_poles(n, 2.0), f"{who}: standard observer").T
    A_std = A - L_std @ C

    return AgentDesign(
        id=f.id, n=n, m=m, p=p, nh=Ah.shape[0], A=A, B=B, C=C, Ah=Ah, Ch=Ch,
        X=reg.X, U=reg.U, Xh=form.X, Uh=form.U, K1=K1, K2=K2, K3=K3, L=L, M=M,
        L_im=L_im, M_im=M_im, N=N, L_std=L_std, paper_G=paper_G, paper_G_source=src, A_rho=A_rho,
        regulator_residual=reg.residual, formation_residual=form.residual, residual_zeros=zeros,
        paper_certified=certified, passified=passified, internal_model_observable=im_observable,
        closed_loop_poles=cl,
        observer_poles={
            "resilient": np.linalg.eigvals(A_im),
            "paper": np.linalg.eigvals(A_rho),
            "no-compensation": np.linalg.eigvals(A_rho),
            "standard": np.linalg.eigvals(A_std),
        },
        notes=tuple(notes),
    )


def _fmt_c(z: complex) -> str:
    return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"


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


def _lmi_eigs(P: np.ndarray, A0: np.ndarray, C0: np.ndarray, R0i: np.ndarray, Q0: np.ndarray, eps: float, beta: float) -> tuple[float, float, float]:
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
    if sc.controller.K0 is not None:
        K0 = np.array(sc.controller.K0, float)
        P0 = None
        if C0.shape[0] == r:
            try:
                P0 = kappa0 * C0.T @ np.linalg.inv(K0 @ R0)
            except np.linalg.LinAlgError:
                P0 = None
        if P0 is None:
            return K0Result(K0, None, math.nan, math.nan, math.nan, math.nan, math.nan, "explicit", ("P0 cannot be recovered from K0 (C0 not square or K0 singular)",))
        asym = float(np.abs(P0 - P0.T).max())
        P0 = 0.5 * (P0 + P0.T)
        if asym > 1e-6 * np.abs(P0).max():
            notes.append(f"the P0 implied by K0 is not symmetric (max |P0 - P0^T| = {asym:.3g}); its symmetric part is used")
        ev = np.linalg.eigvalsh(P0)
        if ev.min() <= 0:
            notes.append(f"the P0 implied by K0 is not positive definite (eigenvalues {np.round(ev, 4).tolist()})")
        Pi = np.linalg.inv(sla.sqrtm(P0).real) if ev.min() > 0 else None
        beta = float(np.linalg.eigvalsh(Pi @ (P0 @ A0 + A0.T @ P0 + eps * CRC) @ Pi).max()) if Pi is not None else math.nan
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

    def feasible(beta: float) -> np.ndarray | None:
        P = cp.Variable((r, r), symmetric=True)
        margin = 1e-6
        cons = [
            P >> margin * np.eye(r),
            P << P_max * np.eye(r),
            P @ A0 + A0.T @ P - CRC + Q0 << -margin * np.eye(r),
            P @ A0 + A0.T @ P + eps * CRC - beta * P << -margin * np.eye(r),
        ]
        prob = cp.Problem(cp.Minimize(0), cons)
        status = _solve_sdp(prob)
        if status in ("optimal", "optimal_inaccurate") and P.value is not None:
            Pv = 0.5 * (P.value + P.value.T)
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
    return K0Result(K0, P0, float(hi), alpha, l1, l1t, l2, "designed", tuple(notes))


# --------------------------------------------------------------------------------------------
# Whole-scenario design and certificate




def design(sc: Scenario, *, method: str | None = None) -> Design:
    """Design every gain of a scenario and compute the certificate.

    Raises
    ------
    AssumptionError
        A standing assumption fails (names the agent or graph and the test).
    DesignError
        A design step fails.
    """
    method = method or sc.controller.method
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    bad = pbh_rank_deficiency(A0, C0, stacked="v", unstable_only=True)
    if bad is not None:
        lam, rk = bad
        raise AssumptionError(f"leader: (A0, C0) is not detectable; rank [A0-λI; C0] = {rk} < {A0.shape[0]} at λ = {_fmt_c(lam)}")
    agents = tuple(design_agent(sc, f) for f in sc.followers)
    connected = classify_topologies(sc)
    graphs = {name: build_graph(sc, name) for name in sc.topologies}
    sched = build_schedule(sc, connected=connected)
    used = list(dict.fromkeys(sched.names))
    if not any(connected[n] for n in used):
        raise AssumptionError(
            "schedule: no topology it uses has a directed spanning tree rooted at the leader "
            f"(Assumption 1); topologies used: {', '.join(used)}"
        )
    gc = graph_certificate([graphs[n] for n in used], [connected[n] for n in used])
    k0 = design_K0(sc)
    cert = _certificate(sc, agents, graphs, connected, used, gc, k0, sched)
    return Design(sc, method, agents, k0.K0, graphs, connected, cert)


def _certificate(sc, agents, graphs, connected, used, gc, k0: K0Result, sched) -> dict[str, Any]:
    warnings: list[str] = []
    notes: list[str] = list(k0.notes)
    d = sc.controller.K0_design
    kappa0, eps = d.kappa0, d.epsilon
    lo, hi = 1.0 / gc.lambda_m, (eps / gc.sigma_m if gc.sigma_m > 0 else math.inf)
    kappa_ok = lo < kappa0 < hi
    if not kappa_ok:
        warnings.append(f"κ0 = {kappa0} is outside ({lo:.4g}, {hi:.4g}) required by Theorem 1")
    n_ticks = max(1, int(round(sc.timing.duration_s / sc.timing.dt)))
    horizon = max(n_ticks, sched.period_ticks if sched.repeat else n_ticks)
    tau_act, share, switches = sched.stats(horizon, connected)
    alpha, beta, mu = k0.alpha, k0.beta, gc.mu
    lmi_ok = k0.lmi1_max_eig < 0 and k0.lmi2_max_eig < 0
    if not (k0.lmi1_max_eig < 0):
        warnings.append("the first LMI of (ARE) does not hold for K0's P0, so α is not certified")
    pi_max = alpha / beta if (math.isfinite(alpha) and math.isfinite(beta) and beta > 0) else (math.inf if beta == 0 else math.nan)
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
        warnings.append(f"the schedule's disconnected share {share:.4g} is not below π_max = α/β = {pi_max:.4g}")
    if not tau_ok:
        warnings.append(f"the schedule's average dwell time {tau_act:.4g} s is not above τ_a,min = {tau_a_min:.4g} s")
    # Convergence as it is, independent of the sufficient conditions: the error system of each Ξ_c graph.
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    abscissa = {n: estimator_abscissa(graphs[n].H, A0, k0.K0 @ C0) for n in used}
    for n in used:
        if connected[n] and abscissa[n] >= 0:
            warnings.append(f"topology {n}: the leader-estimator error system is not Hurwitz with this K0 (abscissa {abscissa[n]:.4g})")
    if len(sc.leaders) > 1:
        for n in used:
            bad = containment_target_report(graphs[n])
            if bad:
                ids = [sc.follower_ids[i] for i in bad]
                warnings.append(
                    f"topology {n}: followers {ids} hear some but not all leaders (or with unequal weights); "
                    "their estimates converge to a point other than Σ γ_k x_k (MATH.md §2)"
                )
    agent_rows = []
    for a in agents:
        if not a.paper_certified:
            zr = a.residual_zeros
            unstable = [z for z in zr if z.real >= -1e-9]
            warnings.append(
                f"agent {a.id}: the paper's compensation is not certified (residual-channel zeros "
                f"{', '.join(_fmt_c(complex(z)) for z in sorted(unstable, key=lambda z: -z.real)) or 'none unstable'}): "
                "method 'paper' is expected to diverge"
            )
        for note in a.notes:
            notes.append(f"agent {a.id}: {note}")
        agent_rows.append(
            {
                "id": a.id,
                "residual_zeros": _cplx(a.residual_zeros),
                "paper_compensation_certified": bool(a.paper_certified),
                "passified": bool(a.passified),
                "internal_model_observable": bool(a.internal_model_observable),
                "paper_rho_gain": a.paper_G_source,
                "regulator_residual": a.regulator_residual,
                "formation_residual": a.formation_residual,
            }
        )
    return {
        "leaders": len(sc.leaders),
        "containment": len(sc.leaders) > 1,
        "topologies_connected": list(gc.connected),
        "topologies_disconnected": list(gc.disconnected),
        "theta": gc.thetas,
        "q": gc.thetas,
        "mu": mu,
        "lambda_m": gc.lambda_m,
        "sigma_m": gc.sigma_m,
        "sigma_m_reading": "maximum eigenvalue of the symmetric part (Φ^{-1/2}(H^T Φ + Φ H)Φ^{-1/2})",
        "sigma_m_singular_value": gc.sigma_m_singular,
        "Phi": gc.Phi,
        "alpha": alpha,
        "beta": beta,
        "kappa0": kappa0,
        "epsilon": eps,
        "kappa0_range": [lo, hi],
        "kappa0_in_range": kappa_ok,
        "K0_source": k0.source,
        "P0": None if k0.P0 is None else k0.P0.tolist(),
        "lmi1_max_eig": k0.lmi1_max_eig,
        "lmi1_transposed_max_eig": k0.lmi1_transposed_max_eig,
        "lmi2_max_eig": k0.lmi2_max_eig,
        "tau_a_min": tau_a_min,
        "pi_max": pi_max,
        "average_dwell_time": tau_act,
        "disconnected_share": share,
        "switches": switches,
        "eta": eta,
        "eta_state_rate": eta / 2 if math.isfinite(eta) else eta,
        "estimator_abscissa": abscissa,
        "holds": holds,
        "warnings": warnings,
        "notes": notes,
        "agents": agent_rows,
    }
