"""The sampled-data loop that runs, as exact discrete-time error systems.

Every Phalanx loop is sampled: at tick k agent i forms its corrections ỹ_k = y^c(t_k) − C x̂ − ŷ^a
and ξ_k = d_i ζ_i(t_k) − s_i from the samples and *holds* them over the step, while its own state
integrates continuously (:mod:`phalanx.core.dynamics`). This module writes that loop's linear
error dynamics and discretises them exactly (zero-order hold by one matrix exponential), so the
certificate speaks about the loop the simulator and the processes run, at their dt.

Per agent and method (the error state s = [x̄, e_x, χ]: tracking error x̄ = x − X x_0 − X_h h,
observer error e_x = x − x̂, and the attack estimator χ = [ŷ^a, r̂_1, ..., oscillators]):

    ṡ = F s + J ỹ_k,    ỹ_k = C_y s_k + y^a_k,    e = C_e s

with F = [[A + B K1, −B K1, 0], [0, A, 0], [0, 0, S ⊗ I_p]], J = [0; −L; G_χ], C_y = [0, C, −I 0],
C_e = [C, 0, 0] (G_χ = [M; N_1; ...] for ``resilient``, M for ``no-compensation``, nothing for
``standard``, whose ỹ has no ŷ^a). The plant block is driven continuously (u is evaluated inside
the step), so sampling never destabilises it: the one-tick map is block-triangular and its
spectral radius is max(e^{dt·α(A+BK1)}, ρ(observer block)).

The leader estimator's error δ = ζ − 1⊗x_0 obeys, under a fixed topology σ with H_σ = L + B,
δ_{k+1} = (I ⊗ Φ_0 − H_σ ⊗ Γ_0 K_0 C_0) δ_k with Φ_0 = e^{A_0 dt}, Γ_0 = ∫_0^dt e^{A_0 s} ds;
its eigenvalues are those of Φ_0 − λ_j Γ_0 K_0 C_0 over the eigenvalues λ_j of H_σ (Schur form,
as :func:`phalanx.core.design.estimator_abscissa`). Under the schedule that runs it is a switched
system; for a swarm small enough the exact product of the one-tick maps over one period decides it.

The paper's method is nonlinear; :class:`~phalanx.core.certificate.PaperSampled` explains how it
is judged (its linear part, and the drift of its adaptive gain).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from phalanx.core.certificate import PaperSampled, SampledData, SampledMethod, SwitchedCheck, TopologyRadius
from phalanx.core.gains import AgentDesign, Design
from phalanx.core.graphs import Graph
from phalanx.core.method import AgentSystem, LocalModel, Method, agent_systems, check_model, get_method
from phalanx.core.schedule import TickSchedule

# dense monodromy of the leader estimator up to this many states (N·r); above, per-mode only
MONODROMY_MAX_STATES = 160
# max_stable_dt is searched on dt·2^k for k in this range, then bisected
_GRID_LO, _GRID_HI = -12, 14


# --------------------------------------------------------------------------------------------
# Per-agent error loops


@dataclass(frozen=True)
class ErrorLoop:
    """The linear error loop of one method for a batch of agents of one shape (see the module)."""

    ids: tuple[int, ...]
    F: np.ndarray  # (G, k, k)
    J: np.ndarray  # (G, k, p)
    Cy: np.ndarray  # (G, p, k)
    Ce: np.ndarray  # (G, p, k)

    @property
    def observer(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, J, C_y) of the loop (what decides sampled stability: its plant part, driven
        continuously by u, is stable at every step)."""
        return self.F, self.J, self.Cy


class NotCertified(ValueError):
    """A method that offers no linear loop to certify (a nonlinear one without a linear part)."""


def own_loop(model: LocalModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(F, J, C_y, C_e) of a follower's own loop from its local model: every state but the
    reference blocks (ζ, h: the network and the formation, held at zero), with ỹ = (C − Y) z + y^a
    and the tracking error e = C x (its references at zero)."""
    own = model.own()
    Cy = (model.Cy - model.Y)[:, own]
    return model.F[np.ix_(own, own)], model.J[own], Cy, model.Cy[:, own]


def error_loops(systems: Sequence[AgentSystem], method: str, *, which: str = "linear") -> list[ErrorLoop]:
    """The error loops of ``method`` for the followers of ``systems``, one :class:`ErrorLoop` per
    shape, from the method's declared blocks (:mod:`phalanx.core.method`).

    ``which`` is ``linear`` (its linear part: the model of a linear method; for ``paper`` f^a = 0)
    or ``response`` (the loop the attack response is computed on: for ``paper`` the compensation
    linearised at the LMI's gain, f^a = ρ̄). :class:`NotCertified` when the method has none.
    """
    comp = get_method(method)
    if which == "response" and type(comp).response_model is Method.response_model:
        which = "linear"  # (the same loop: built once)
    groups: dict[int, list[tuple[int, tuple[np.ndarray, ...]]]] = {}
    for sys in systems:
        # a system's loops are a pure function of it: built once, however many checks read them
        memo = sys.__dict__.setdefault("_own_loops", {})
        parts = memo.get((method, which))
        if parts is None:
            model = comp.linear_part(sys) if which == "linear" else comp.response_model(sys)
            if model is None:
                raise NotCertified(
                    f"method '{comp.name or method}' is nonlinear: not certified (it declares no linear part)"
                )
            check_model(model, sys)
            parts = memo[(method, which)] = own_loop(model)
        groups.setdefault(parts[0].shape[0], []).append((sys.id, parts))
    out = []
    for members in groups.values():
        F, J, Cy, Ce = (np.stack([pt[i] for _, pt in members]) for i in range(4))
        out.append(ErrorLoop(tuple(i for i, _ in members), F, J, Cy, Ce))
    return out


def hold_map(F: np.ndarray, J: np.ndarray, Cy: np.ndarray, h: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact one-tick map of ṡ = F s + J ỹ_k, ỹ_k = C_y s_k + w_k held: s+ = A_d s + B_d w.

    exp([[F, J], [0, 0]] h) = [[Φ, Γ J], [0, I]] with Φ = e^{Fh}, Γ = ∫_0^h e^{Fs} ds, so
    A_d = Φ + ΓJ C_y and B_d = ΓJ. ``h`` may be one step or one per batch item.
    """
    G, k, _ = F.shape
    p = J.shape[2]
    hh = np.broadcast_to(np.asarray(h, float), (G,))[:, None, None]
    Z = np.zeros((G, k + p, k + p))
    Z[:, :k, :k] = F * hh
    Z[:, :k, k:] = J * hh
    with np.errstate(over="ignore", invalid="ignore"):
        E = sla.expm(Z)
        Bd = E[:, :k, k:]
        Ad = E[:, :k, :k] + Bd @ Cy
    return Ad, Bd


def spectral_radius(M: np.ndarray) -> np.ndarray:
    """max |eig| per batch item; inf when the matrix is not finite (an overflowed exponential)."""
    ok = np.all(np.isfinite(M), axis=(-2, -1))
    out = np.full(M.shape[:-2], np.inf)
    if not np.any(ok):
        return out
    Mk = M[ok]
    if Mk.shape[-1] == 2:  # closed form: λ = tr/2 ± √(tr²/4 − det)
        tr = Mk[..., 0, 0] + Mk[..., 1, 1]
        det = Mk[..., 0, 0] * Mk[..., 1, 1] - Mk[..., 0, 1] * Mk[..., 1, 0]
        disc = np.sqrt((0.25 * tr * tr - det).astype(complex))
        out[ok] = np.maximum(np.abs(0.5 * tr + disc), np.abs(0.5 * tr - disc))
    else:
        out[ok] = np.max(np.abs(np.linalg.eigvals(Mk)), axis=-1)
    return out


def schur_stable(M: np.ndarray, squarings: int = 16) -> np.ndarray:
    """ρ(M) < 1 for each matrix of a stack, decided mostly without eigenvalues.

    ρ(M) <= ‖M^N‖^(1/N) for every N (Gelfand), so ‖M^(2^s)‖^(2^-s) < 1 proves stability; it is
    computed by s rescaled squarings. The items it cannot prove stable (unstable, or ρ within
    about log(cond)/2^s of 1) are decided by their eigenvalues.
    """
    finite = np.all(np.isfinite(M), axis=(-2, -1))
    out = np.zeros(M.shape[:-2], dtype=bool)
    idx = np.flatnonzero(finite.reshape(-1))
    if idx.size == 0:
        return out
    B = M.reshape((-1,) + M.shape[-2:])[idx]
    logn = np.zeros(idx.size)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for _ in range(squarings):
            s = np.abs(B).max(axis=(1, 2))
            s = np.where(s > 0, s, 1.0)
            B = B / s[:, None, None]
            logn = 2.0 * (logn + np.log(s))
            B = B @ B
        bound = (logn + np.log(np.maximum(np.abs(B).max(axis=(1, 2)), 1e-300))) / 2.0**squarings
    proven = np.isfinite(bound) & (bound < -1e-12)
    flat = out.reshape(-1)
    flat[idx[proven]] = True
    rest = idx[~proven]
    if rest.size:
        flat[rest] = spectral_radius(M.reshape((-1,) + M.shape[-2:])[rest]) < 1.0
    return out


def loop_radius(loop: ErrorLoop, h: float | np.ndarray) -> np.ndarray:
    """Spectral radius of each agent's one-tick map at step h."""
    Ad, _ = hold_map(loop.F, loop.J, loop.Cy, h)
    rho: np.ndarray = spectral_radius(Ad)
    return rho


def _continuous_stable(loop: ErrorLoop) -> np.ndarray:
    F, J, Cy = loop.observer
    stable: np.ndarray = np.max(np.linalg.eigvals(F + J @ Cy).real, axis=-1) < 0
    return stable


# --------------------------------------------------------------------------------------------
# The leader estimator


def _leader_hold(A0: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Φ0 = e^{A0 h}, Γ0 = ∫_0^h e^{A0 s} ds for each h (H, r, r)."""
    r = A0.shape[0]
    hh = np.asarray(h, float).reshape(-1)
    Z = np.zeros((hh.size, 2 * r, 2 * r))
    Z[:, :r, :r] = A0[None] * hh[:, None, None]
    Z[:, :r, r:] = np.eye(r)[None] * hh[:, None, None]
    with np.errstate(over="ignore", invalid="ignore"):
        E = sla.expm(Z)
    return E[:, :r, :r], E[:, :r, r:]


def leader_radius(eig_H: np.ndarray, A0: np.ndarray, KC: np.ndarray, h: float | np.ndarray) -> np.ndarray:
    """ρ(I ⊗ Φ0 − H ⊗ Γ0 K0 C0) from the eigenvalues of H, for each step h: shape of ``h``."""
    hh = np.asarray(h, float)
    Phi, Gam = _leader_hold(A0, hh)
    GK = Gam @ KC  # (H, r, r)
    blocks = Phi[:, None] - eig_H[None, :, None, None] * GK[:, None]  # (H, N, r, r)
    rho: np.ndarray = spectral_radius(blocks).max(axis=1).reshape(hh.shape)
    return rho


def leader_monodromy(
    graphs: dict[str, Graph], sched: TickSchedule, A0: np.ndarray, KC: np.ndarray, h: float, n_ticks: int
) -> SwitchedCheck:
    """The leader estimator under the schedule that runs: one period (repeating) or the horizon."""
    N = next(iter(graphs.values())).H.shape[0]
    r = A0.shape[0]
    if sched.repeat:
        segs = list(zip(sched.names, sched.lengths, strict=True))
        where = "one period of the repeating schedule"
    else:
        segs, left = [], n_ticks
        for name, ln in zip(sched.names, sched.lengths, strict=True):
            if left <= 0:
                break
            segs.append((name, min(ln, left)))
            left -= ln
        if left > 0 and segs:
            segs[-1] = (segs[-1][0], segs[-1][1] + left)
        where = "the horizon (as if it repeated)"
    ticks = int(sum(ln for _, ln in segs))
    if N * r > MONODROMY_MAX_STATES:
        return SwitchedCheck(
            "per-mode",
            math.nan,
            None,
            ticks,
            f"the exact product over the schedule is not formed for N·r = {N * r} > {MONODROMY_MAX_STATES} states; "
            "stability is checked per connected topology only",
        )
    Phi, Gam = _leader_hold(A0, np.array([h]))
    GK = Gam[0] @ KC
    one = {name: np.kron(np.eye(N), Phi[0]) - np.kron(graphs[name].H, GK) for name in {s for s, _ in segs}}
    rho = _product_radius_per_tick(one, segs)
    return SwitchedCheck("monodromy", rho, bool(rho < 1.0), ticks, f"exact product of the one-tick maps over {where}")


def _power_log(M: np.ndarray, e: int) -> tuple[np.ndarray, float]:
    """M^e = exp(log_scale) · R by squaring, rescaled at every product (no overflow)."""
    n = M.shape[0]
    R, lr = np.eye(n), 0.0
    B, lb = M.copy(), 0.0
    while e:
        if e & 1:
            R = B @ R
            lr += lb
            s = float(np.abs(R).max())
            if not (math.isfinite(s) and s > 0):
                return R, (math.inf if not math.isfinite(s) else -math.inf)
            R /= s
            lr += math.log(s)
        e >>= 1
        if e:
            B = B @ B
            lb *= 2.0
            s = float(np.abs(B).max())
            if not (math.isfinite(s) and s > 0):
                return R, (math.inf if not math.isfinite(s) else -math.inf)
            B /= s
            lb += math.log(s)
    return R, lr


def _product_radius_per_tick(one: dict[str, np.ndarray], segs: list[tuple[str, int]]) -> float:
    """ρ(Π)^(1/ticks) for Π = Π_s M_s^{l_s} (later segments on the left), scale kept in logs."""
    n = next(iter(one.values())).shape[0]
    Pi, log_scale, ticks = np.eye(n), 0.0, 0
    with np.errstate(over="ignore", invalid="ignore"):
        for name, ln in segs:
            R, lr = _power_log(one[name], int(ln))
            if not math.isfinite(lr):
                return math.inf if lr > 0 else 0.0
            Pi = R @ Pi
            s = float(np.abs(Pi).max())
            if not (math.isfinite(s) and s > 0):
                return math.inf if not math.isfinite(s) else 0.0
            Pi /= s
            log_scale += lr + math.log(s)
            ticks += int(ln)
    rho = float(np.max(np.abs(np.linalg.eigvals(Pi))))
    if rho == 0.0:
        return 0.0
    return math.exp((math.log(rho) + log_scale) / max(ticks, 1))


# --------------------------------------------------------------------------------------------
# The largest stable step


def _expm(Z: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        E: np.ndarray = sla.expm(Z)
    return E


Stable = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _bracket(Z: np.ndarray, stable: Stable, dt: float, only_min: bool) -> np.ndarray:
    """Per item, h with the loop stable at h and unstable at 2h (NaN: not the first to fail, with
    ``only_min``; inf: stable up to dt·2^14; 0: unstable down to dt·2^-12)."""
    B = Z.shape[0]
    lo = np.full(B, np.nan)
    every = np.arange(B)
    E_dt = _expm(Z * dt)
    ok_dt = stable(E_dt, every, np.full(B, dt))
    up = every[ok_dt]
    E, h = E_dt[up], dt
    for _ in range(_GRID_HI):
        if up.size == 0 or (only_min and not np.all(ok_dt)):
            break
        E2 = E @ E  # exp(2Zh) = exp(Zh)²
        bad = ~stable(E2, up, np.full(up.size, 2 * h))
        if np.any(bad):
            lo[up[bad]] = h
            up, E = (up[:0], E2[:0]) if only_min else (up[~bad], E2[~bad])
        else:
            E = E2
        h *= 2
    lo[up] = math.inf
    down = every[~ok_dt]
    h = dt
    for _ in range(-_GRID_LO):
        if down.size == 0:
            break
        h /= 2
        good = stable(_expm(Z[down] * h), down, np.full(down.size, h))
        lo[down[good]] = h
        down = down[~good]
    lo[down] = 0.0
    return lo


def _refine(Z: np.ndarray, stable: Stable, idx: np.ndarray, lo: np.ndarray, *, only_min: bool = False) -> np.ndarray:
    """Within [lo, 2 lo] (stable at lo, unstable at 2 lo): two rounds of 16 sub-steps, by the
    semigroup property exp(Z(h + s)) = exp(Zh) exp(Zs); stable and within lo/256 of the edge.
    With ``only_min`` the items that cannot hold the minimum are dropped after the first round
    (their value is then only a lower bound)."""
    x, span = lo.astype(float).copy(), lo.astype(float).copy()
    live = np.arange(idx.size)
    Ex = _expm(Z[idx] * x[:, None, None])
    for rnd in range(2):
        step = span[live] / 16.0
        Es = _expm(Z[idx[live]] * step[:, None, None])
        cur, keep, found = Ex[live].copy(), Ex[live].copy(), np.zeros(live.size, bool)
        best = x[live].copy()
        for j in range(1, 17):
            if found.all():
                break
            cur = cur @ Es
            st = stable(cur, idx[live], x[live] + j * step)
            adv = st & ~found
            best = np.where(adv, x[live] + j * step, best)
            keep[adv] = cur[adv]
            found |= ~st
        x[live], Ex[live], span[live] = best, keep, step
        if only_min and rnd == 0:
            live = live[x[live] <= np.min(x[live] + span[live]) * (1 + 1e-12)]
    return x


def largest_stable_step(Z: np.ndarray, stable: Stable, dt: float, *, only_min: bool = True) -> np.ndarray:
    """Per item, the largest h at which the one-tick map from exp(Z h) is Schur-stable, from dt.

    ``Z`` (B, K, K) are the augmented generators (exp(Z h) is the one-tick map's block matrix), and
    ``stable(E, idx, h)`` says whether the one-tick maps of items ``idx`` built from their
    exp(Z h) = E are Schur-stable. Upward from dt by squaring, downward by halving, then refined
    (:func:`_refine`): stable, and within dt/256 relative of the first unstable step. inf: stable
    up to dt·2^14; 0: unstable down to dt·2^-12. With ``only_min`` the upward search stops at the
    first level where an item fails (the others get NaN: they are not the minimum).
    """
    lo = _bracket(Z, stable, dt, only_min)
    out = lo.copy()
    todo = np.flatnonzero(np.isfinite(lo) & (lo > 0))
    if todo.size:
        out[todo] = _refine(Z, stable, todo, lo[todo])
    return out


def _min_step(h: np.ndarray, ids: Sequence[object], label: str) -> tuple[float, str]:
    finite = np.where(np.isnan(h), np.inf, h)
    g = int(np.argmin(finite))
    return float(finite[g]), f"{label} {ids[g]}"


def loops_max_stable_dt(loops: Sequence[ErrorLoop], dt: float) -> tuple[float, str]:
    """Largest h at which every agent's loop stays Schur-stable, and the agent that limits it.

    (0, ...) when a loop is unstable in continuous time; (inf, "") when none fails up to dt·2^14.
    Every group is bracketed first; only the items at the smallest bracket are refined.
    """
    prepared = []
    for loop in loops:
        F, J, Cy = loop.observer
        G, k, _ = F.shape
        p = J.shape[2]
        cont = _continuous_stable(loop)
        if not np.all(cont):
            g = int(np.flatnonzero(~cont)[0])
            return 0.0, f"agent {loop.ids[g]} (its continuous-time loop is unstable)"
        Z = np.zeros((G, k + p, k + p))
        Z[:, :k, :k] = F
        Z[:, :k, k:] = J

        def stable(E: np.ndarray, idx: np.ndarray, h: np.ndarray, k: int = k, Cy: np.ndarray = Cy) -> np.ndarray:
            # the plant block e^{(A+BK1)h} is stable at every h: only the observer block decides
            Ad = E[:, :k, :k] + E[:, :k, k:] @ Cy[idx]
            return schur_stable(Ad) if idx.size > 16 else spectral_radius(Ad) < 1.0

        prepared.append((loop, Z, stable, _bracket(Z, stable, dt, True)))
    lows = [np.nanmin(np.where(np.isnan(lo), np.inf, lo)) for *_, lo in prepared]
    if not prepared or min(lows) == math.inf:
        return math.inf, ""
    low = min(lows)
    best, who = math.inf, ""
    for (loop, Z, stable, lo), m in zip(prepared, lows, strict=True):
        if m != low:
            continue
        todo = np.flatnonzero(lo == low)
        h = _refine(Z, stable, todo, lo[todo], only_min=True) if low > 0 else np.zeros(todo.size)
        g = int(np.argmin(h))
        if h[g] < best or not who:
            best, who = float(h[g]), f"agent {loop.ids[int(todo[g])]}"
    return best, who


def leader_max_stable_dt(eig_H: dict[str, np.ndarray], A0: np.ndarray, KC: np.ndarray, dt: float) -> tuple[float, str]:
    """Largest h at which every given (connected) topology's leader estimator stays Schur-stable."""
    names = list(eig_H)
    if not names:
        return math.inf, ""
    r = A0.shape[0]
    Z1 = np.zeros((2 * r, 2 * r))
    Z1[:r, :r] = A0
    Z1[:r, r:] = np.eye(r)
    Z = np.broadcast_to(Z1, (len(names), 2 * r, 2 * r)).copy()

    def stable(E: np.ndarray, idx: np.ndarray, h: np.ndarray) -> np.ndarray:
        out = np.empty(idx.size, dtype=bool)
        for j, t in enumerate(idx):
            Phi, GK = E[j, :r, :r], E[j, :r, r:] @ KC
            out[j] = bool(spectral_radius(Phi[None] - eig_H[names[t]][:, None, None] * GK[None]).max() < 1.0)
        return out

    h, w = _min_step(largest_stable_step(Z, stable, dt), names, "topology")
    return h, (w if math.isfinite(h) else "")


# --------------------------------------------------------------------------------------------
# The paper's method, sampled


def gamma_norms(agents: Sequence[AgentDesign]) -> dict[int, float]:
    """‖paper_G‖_2 per agent (the compensation's gain ρ̄ = paper_G ỹ), batched."""
    out: dict[int, float] = {}
    by_shape: dict[tuple[int, ...], list[AgentDesign]] = {}
    for a in agents:
        by_shape.setdefault(a.paper_G.shape, []).append(a)
    for members in by_shape.values():
        sv = np.linalg.svd(np.stack([a.paper_G for a in members]), compute_uv=False)[:, 0]
        out.update({a.id: float(v) for a, v in zip(members, sv, strict=True)})
    return out


def paper_sampled(systems: Sequence[AgentSystem], dt: float, horizon_s: float) -> dict[int, PaperSampled]:
    """Per agent: the paper's loop at dt (see :class:`~phalanx.core.certificate.PaperSampled`)."""
    out: dict[int, PaperSampled] = {}
    lin = {
        i: float(r) for lp in error_loops(systems, "paper") for i, r in zip(lp.ids, loop_radius(lp, dt), strict=True)
    }
    lz = {
        i: float(r)
        for lp in error_loops(systems, "paper", which="response")
        for i, r in zip(lp.ids, loop_radius(lp, dt), strict=True)
    }
    agents = [s.agent for s in systems]
    gammas = gamma_norms(agents)
    for a in agents:
        gamma = gammas[a.id]
        drift = 0.5 * gamma * dt
        # the drift bound over the horizon: ε̂ grows by at most e, i.e. dt <= 2 / (‖Γ‖ T)
        drift_dt = 2.0 / (gamma * horizon_s) if gamma > 0 else math.inf
        ok = bool(a.paper_certified and lin[a.id] < 1.0 and drift * horizon_s <= 1.0)
        out[a.id] = PaperSampled(lin[a.id], lz[a.id], drift, horizon_s, drift_dt if a.paper_certified else 0.0, ok)
    return out


# --------------------------------------------------------------------------------------------
# The sampled-data certificate


def sampled_certificate(
    systems: Mapping[str, Sequence[AgentSystem]],
    own_method: str,
    graphs: dict[str, Graph],
    connected: dict[str, bool],
    used: Sequence[str],
    eig_H: dict[str, np.ndarray],
    sched: TickSchedule,
    A0: np.ndarray,
    KC: np.ndarray,
    dt: float,
    horizon_s: float,
    n_ticks: int,
) -> SampledData:
    """Every method's sampled loop at dt (``systems``: the followers' systems by method name; a
    method without a linear loop is left out: "nonlinear: not certified")."""
    lead = {name: float(leader_radius(eig_H[name], A0, KC, dt)) for name in used}
    conn_used = [n for n in used if connected[n]]
    switched = leader_monodromy({n: graphs[n] for n in used}, sched, A0, KC, dt, n_ticks)
    lead_dt, lead_who = leader_max_stable_dt({n: eig_H[n] for n in conn_used}, A0, KC, dt)
    out: dict[str, SampledMethod] = {}
    for m, syss in systems.items():
        try:
            loops = error_loops(syss, m)
        except NotCertified:
            continue
        radii: dict[int, float] = {}
        cont = True
        for lp in loops:
            for i, r in zip(lp.ids, loop_radius(lp, dt), strict=True):
                radii[i] = float(r)
            cont = cont and bool(np.all(_continuous_stable(lp)))
        agent_max = max(radii.values())
        per_topo = {n: TopologyRadius(max(agent_max, lead[n]), lead[n], connected[n]) for n in used}
        max_rho = max([agent_max] + [lead[n] for n in conn_used])
        a_dt, a_who = loops_max_stable_dt(loops, dt)
        note = ""
        limits = get_method(m).sampled_limits(syss, dt, horizon_s)
        certified = True
        if limits is not None:
            cont, note, certified = limits.continuous_stable, limits.note, limits.certified
            if limits.max_dt < a_dt or not cont:
                a_dt, a_who = limits.max_dt, limits.limited_by
        h_max, who = (a_dt, a_who) if a_dt <= lead_dt else (lead_dt, lead_who)
        stable = bool(cont and max_rho < 1.0 and switched.stable is not False and certified)
        out[m] = SampledMethod(stable, max_rho, h_max, who, radii, per_topo, switched, cont, note)
    return SampledData(dt, own_method, out)


def max_stable_dt(design: Design, method: str) -> float:
    """The largest step (s) at which ``method``'s sampled loop stays stable (``phalanx up --rate``
    warns below 1/this): every agent's loop and every connected topology's leader estimator
    Schur-stable, and the method's own limits (for ``paper`` its compensation within bounds over
    the horizon). 0: unstable at any dt; inf: stable up to dt·2^14 (or a method that is not
    certified). Read from the certificate when it has it."""
    cert = design.certificate
    try:
        v = cert["sampled_data"]["methods"][method]["max_stable_dt"]
        return float({"inf": math.inf}.get(v, v)) if isinstance(v, str) else float(v)
    except (KeyError, TypeError):
        pass
    sc = design.scenario
    dt = sc.timing.dt
    A0, C0 = np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float)
    systems = agent_systems(design, method)
    try:
        h, _ = loops_max_stable_dt(error_loops(systems, method), dt)
    except NotCertified:
        return math.inf
    limits = get_method(method).sampled_limits(systems, dt, sc.timing.duration_s)
    if limits is not None:
        h = 0.0 if not limits.continuous_stable else min(h, limits.max_dt)
    eig = {n: np.linalg.eigvals(g.H) for n, g in design.graphs.items() if design.connected.get(n)}
    hl, _ = leader_max_stable_dt(eig, A0, design.K0 @ C0, dt)
    return min(h, hl)


# --------------------------------------------------------------------------------------------
# Stale inputs: the loop when what it acts on is m ticks old

DELAY_MAX_STATES = 1500  # the largest companion matrix formed (a dense eigenvalue problem)


def delayed_unstable_roots(A: np.ndarray, B: np.ndarray, m: int) -> int:
    """How many roots of x_{k+1} = A x_k + B x_{k−m} lie on or outside the unit circle (0: stable):
    the eigenvalues of its companion matrix, of size n(m+1) (at most :data:`DELAY_MAX_STATES`).

    (The argument principle on χ(z) = det(z^{m+1} I − z^m A − B) is cheaper, but a loop sampled
    fast has its roots within dt·|Re λ| of the circle, clustered near z = 1, and the winding count
    miscounted them on Case 1's leader estimator at dt = 1 ms even with adaptive refinement.)
    """
    n = int(A.shape[0])
    deg = n * (m + 1)
    if deg > DELAY_MAX_STATES:
        raise ValueError(f"a delay of {m} ticks on {n} states is {deg} > {DELAY_MAX_STATES} states")
    comp = np.zeros((deg, deg))
    comp[:n, :n] = A
    comp[:n, m * n :] += B
    if m:
        comp[n:, :-n] = np.eye(m * n)
    if not np.all(np.isfinite(comp)):
        return deg
    return int(np.sum(np.abs(np.linalg.eigvals(comp)) >= 1.0 - 1e-12))


def input_delay_margin(design: Design, method: str, dt: float, *, max_ticks: int = 100) -> dict[str, int]:
    """The largest constant age, in ticks of dt, of the inputs each loop acts on for which every
    loop stays stable (each age from 0 up to it): ``measurement`` for the agents' observers (the
    innovation ỹ of a y^c m ticks old, held: the rule of a realtime agent that has no fresh y^c)
    and ``network`` for the leader estimator of every connected topology (the neighbours' ζ_j and
    the leader states of a delivery m ticks old). -1: unstable even when fresh; the cap (``max_ticks``,
    or fewer when the companion matrix would pass :data:`DELAY_MAX_STATES` states): stable up to there (found by doubling and bisection: the stable ages are taken to run from 0
    to the margin). A linear method only (``paper``'s linear part otherwise).

    The delayed loops, with Φ = e^{F dt}, Γ = ∫_0^dt e^{F s} ds of each error loop
    (:func:`error_loops`) and of the leader estimator:

        s_{k+1} = Φ s_k + Γ J C_y s_{k−m}
        δ_{k+1} = (I ⊗ Φ0 − D_σ ⊗ Γ0 K0 C0) δ_k + (A_σ ⊗ Γ0 K0 C0) δ_{k−m}

    (the leader states enter δ through a bounded forcing term and do not change its stability).
    A constant age is the model: a realtime run's ages vary from tick to tick, so this is a
    necessary condition for a stale loop to hold, and the measure of how much staleness it has.
    """
    loops = error_loops(agent_systems(design, method), method)
    steps: list[tuple[np.ndarray, np.ndarray]] = []
    for lp in loops:
        F, J, Cy = lp.observer
        G, k, _ = F.shape
        p = J.shape[2]
        Z = np.zeros((G, k + p, k + p))
        Z[:, :k, :k] = F * dt
        Z[:, :k, k:] = J * dt
        E = _expm(Z)
        for g in range(G):
            steps.append((E[g, :k, :k], E[g, :k, k:] @ Cy[g]))
    sc = design.scenario
    A0 = np.array(sc.leader_dynamics.A0, float)
    KC = design.K0 @ np.array(sc.leader_dynamics.C0, float)
    Phi0, Gam0 = _leader_hold(A0, np.array([dt]))
    GK = Gam0[0] @ KC
    N = len(design.agents)
    nets: list[tuple[np.ndarray, np.ndarray]] = []
    for name, graph in design.graphs.items():
        if design.connected.get(name):
            A = np.kron(np.eye(N), Phi0[0]) - np.kron(np.diag(graph.in_degree), GK)
            nets.append((A, np.kron(graph.adjacency, GK)))

    def stable(pairs: list[tuple[np.ndarray, np.ndarray]], m: int) -> bool:
        return not any(delayed_unstable_roots(A, B, m) for A, B in pairs)

    def cap(pairs: list[tuple[np.ndarray, np.ndarray]]) -> int:  # the largest age a companion can hold
        n = max((A.shape[0] for A, _ in pairs), default=1)
        return min(max_ticks, DELAY_MAX_STATES // n - 1)

    def margin(pairs: list[tuple[np.ndarray, np.ndarray]]) -> int:
        # the first unstable age by doubling, then bisection (the delay margin: stable ages are
        # taken to run from 0 to it, as they do for a loop that is stable when fresh)
        top = cap(pairs)
        if not stable(pairs, 0):
            return -1
        ok, m = 0, 1
        while m <= top and stable(pairs, m):
            ok, m = m, 2 * m
        if m > top:
            return top if stable(pairs, top) else _bisect(ok, top, pairs)
        return _bisect(ok, m, pairs)

    def _bisect(ok: int, bad: int, pairs: list[tuple[np.ndarray, np.ndarray]]) -> int:
        while bad - ok > 1:
            mid = (ok + bad) // 2
            ok, bad = (mid, bad) if stable(pairs, mid) else (ok, mid)
        return ok

    return {"measurement": margin(steps), "network": margin(nets)}
