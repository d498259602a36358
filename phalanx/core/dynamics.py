"""Per-agent step functions: plant, leader estimator, observer, attack estimator, controller.

One follower's local state is the vector

    z = [x (n) | x̂ (n) | ŷ^a (p) | r̂_1..r̂_d (d·p) | ε̂ (p) | ζ (r) | h (n_h)]

(plant, observer, attack estimate, internal-model rates, adaptive gain, leader estimate,
formation generator). What crosses the network is sampled at tick t_k and held over the step
(zero-order hold): the corrupted measurement y^c_i(t_k), and the neighbour sum
s_i = Σ_j a_ij ζ_j + Σ_k a_ik x_k with in-degree d_i. The agent forms its two correction terms at
the tick, from those samples and its own state there, and holds them too:

    ỹ_k = y^c_i(t_k) − C x̂(t_k) − ŷ^a(t_k)        (ResilientIndex)
    ξ_k = d_i ζ_i(t_k) − s_i                        (ConsensusTrackingError)

and the local state integrates over the step

    ż = F0 z + J ỹ_k + E s − d Dz z_k + g(t, z, ỹ_k)

F0 holds the plant, the model copies in the observer, the internal-model chain, A0 on ζ and
A_h on h, with u = K1 x̂ + K2 ζ + K3 h evaluated continuously inside the step; g is the paper's
nonlinear compensation f^a and ε̂ update (SensorCompensationSignal), zero for the other methods.

Why the correction terms, and not the raw samples, are held: holding y^c while C x̂(t) moves on
inside the step makes even a perfect estimate drift away from the sample, a steady error of order
dt·|ẏ| (E(t) stalls near 1e-2 on Case 1 at dt = 1 ms). With held corrections a perfect estimate
stays perfect, so E(t) keeps converging; both forms converge to the continuous-time model at first
order in dt (tests/test_simulate.py checks it against solve_ivp).

For the linear methods (g = 0) the step is z+ = (Φ0 − Γ0 (J Y + d Dz)) z + Γ0 J y^c + Γ0 E s, cached
per in-degree pattern d. By default (``integrator="exact"``) it is the exact zero-order hold of the
held corrections: Φ0 = exp(hF0) and Γ0 = ∫_0^h exp(sF0) ds, read off one matrix exponential of
[[F0, I], [0, 0]]·h per agent. ``integrator="rk4"`` gives classical RK4 instead, in closed form:
Φ0 = Σ_{k<=4} (hF0)^k/k!, Γ0 = h Σ_{k<=3} (hF0)^k/(k+1)! (algebraically the four stages); the two
differ by O((h‖F0‖)^5) per step, O(h^4‖F0‖^4) over a run. The exact step computes the sampled-data
model itself, so the simulator can jump over many ticks with powers of it
(:mod:`phalanx.core.simulate`) and land on what per-tick stepping (an agent process) computes.
The paper's method is nonlinear (g ≠ 0) and always takes four RK4 stages.

A :class:`Swarm` is a batch of followers padded to common block sizes (padded entries have zero
dynamics and stay zero), so the reference simulator steps the whole swarm with a few batched
products, and an agent process steps a batch of one. Both call :meth:`Swarm.step`: the control law
exists once.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from phalanx.core.gains import AgentDesign, Design
from phalanx.core.scenario import METHODS, Follower

INTEGRATORS: tuple[str, ...] = ("exact", "rk4")


@dataclass(frozen=True)
class Layout:
    """Block sizes of the local state, common to a batch (padded to the largest agent)."""

    n: int
    p: int
    d: int
    r: int
    nh: int
    m: int
    eps: int

    @cached_property
    def slices(self) -> dict[str, slice]:
        n, p, d, r, nh = self.n, self.p, self.d, self.r, self.nh
        sizes = [("x", n), ("xhat", n), ("ya_hat", p), ("rate", d * p), ("eps_hat", self.eps), ("zeta", r), ("h", nh)]
        out, k = {}, 0
        for name, s in sizes:
            out[name] = slice(k, k + s)
            k += s
        return out

    @property
    def nz(self) -> int:
        return 2 * self.n + self.p * (1 + self.d) + self.eps + self.r + self.nh


def _agent_blocks(
    a: AgentDesign, lay: Layout, method: str, K0: np.ndarray, C0: np.ndarray, A0: np.ndarray
) -> tuple[np.ndarray, ...]:
    """F, J, E, Dz, readouts for one agent, padded to the layout."""
    sl = lay.slices
    nz = lay.nz
    n, p, nh, r = a.n, a.p, a.nh, lay.r
    F = np.zeros((nz, nz))
    J = np.zeros((nz, p))
    E = np.zeros((nz, r))
    Dz = np.zeros((nz, nz))
    x, xh, ya, rt, ep, ze, hh = (sl[k] for k in ("x", "xhat", "ya_hat", "rate", "eps_hat", "zeta", "h"))
    xs = slice(x.start, x.start + n)
    xhs = slice(xh.start, xh.start + n)
    hs = slice(hh.start, hh.start + nh)
    BK1, BK2, BK3 = a.B @ a.K1, a.B @ a.K2, a.B @ a.K3
    # plant: ẋ = A x + B u, u = K1 x̂ + K2 ζ + K3 h
    F[xs, xs] = a.A
    F[xs, xhs] = BK1
    F[xs, ze] = BK2
    F[xs, hs] = BK3
    # observer: x̂̇ = A x̂ + B u + Lo ỹ
    F[xhs, xhs] = a.A + BK1
    F[xhs, ze] = BK2
    F[xhs, hs] = BK3
    if method == "resilient":
        Lo, Mo, N = a.L_im, a.M_im, a.N
    elif method == "standard":
        Lo, Mo, N = a.L_std, np.zeros((p, p)), np.zeros_like(a.N)
    else:
        Lo, Mo, N = a.L, a.M, np.zeros_like(a.N)
    # innovation ỹ = y^c − C x̂ − ŷ^a injected through inj
    inj = np.zeros((nz, p))
    inj[xhs] = Lo
    inj[ya] = Mo
    for k in range(lay.d):
        inj[rt.start + k * p : rt.start + (k + 1) * p] = N[k] if k < N.shape[0] else 0.0
    Y = np.zeros((p, nz))
    Y[:, xhs] = a.C
    if method != "standard":
        Y[:, ya] = np.eye(p)
    J += inj  # held innovation: c_k = J ỹ_k, with ỹ_k = y^c_k − Y z_k computed at the tick
    if method == "resilient" and lay.d:
        # the attack model χ̇ = (S ⊗ I_p) χ over χ = [ŷ^a, r̂_1..r̂_d, (u_k, v_k) per frequency]:
        # ŷ̇^a += r̂_1 + Σ u_k, ṙ̂_k += r̂_{k+1}, u̇_k = ω_k v_k, v̇_k = −ω_k u_k (MATH.md §4)
        S = a.attack_model
        D = S.shape[0] - 1
        if D > lay.d:
            raise ValueError(f"agent {a.id}: its internal model has {D} blocks, the layout {lay.d}")
        chi = slice(ya.start, ya.start + (1 + D) * p)
        F[chi, chi] += np.kron(S, np.eye(p))
    # leader estimator: ζ̇ = A0 ζ − K0 C0 (d ζ − s)
    KC = K0 @ C0
    F[ze, ze] = A0
    E[ze] = K0 @ C0
    Dz[ze, ze] = KC
    F[hs, hs] = a.Ah
    # readouts
    Cy = np.zeros((p, nz))
    Cy[:, xs] = a.C
    Ch = np.zeros((p, nz))
    Ch[:, hs] = a.Ch
    Ku = np.zeros((lay.m, nz))
    Ku[: a.m, xhs] = a.K1
    Ku[: a.m, ze] = a.K2
    Ku[: a.m, hs] = a.K3
    return F, J, E, Dz, Y, Cy, Ch, Ku


def initial_state(f: Follower, a: AgentDesign, lay: Layout, method: str) -> np.ndarray:
    sl = lay.slices
    z = np.zeros(lay.nz)

    def put(name: str, v: ArrayLike | None, size: int) -> None:
        if v is not None:
            s = sl[name]
            z[s.start : s.start + size] = np.asarray(v, float)

    put("x", f.x0, a.n)
    put("xhat", f.xhat0, a.n)
    if method != "standard":
        put("ya_hat", f.ya_hat0, a.p)
    if method == "paper":
        put("eps_hat", f.eps_hat0, a.p)
    put("zeta", f.zeta0, lay.r)
    put("h", f.h0, a.nh)
    return z


class Swarm:
    """A batch of followers under one method, stepped together.

    Parameters
    ----------
    design
        The scenario's design.
    method
        ``resilient``, ``paper``, ``no-compensation`` or ``standard``.
    ids
        The follower ids in the batch (all by default; one for an agent process).
    """

    def __init__(
        self,
        design: Design,
        method: str,
        ids: list[int] | None = None,
        *,
        dt: float | None = None,
        cache_size: int = 64,
        integrator: str = "exact",
    ):
        if method not in METHODS:
            raise ValueError(f"unknown method '{method}' (choose from {', '.join(METHODS)})")
        if integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator '{integrator}' (choose from {', '.join(INTEGRATORS)})")
        self.integrator = integrator
        sc = design.scenario
        ids = list(sc.follower_ids) if ids is None else list(ids)
        self.design = design
        self.method = method
        self.ids = ids
        by_id = {a.id: a for a in design.agents}
        f_by_id = {f.id: f for f in sc.followers}
        unknown = [i for i in ids if i not in by_id]
        if unknown:
            raise ValueError(f"no follower with id {unknown[0]} in scenario '{sc.name}'")
        agents = [by_id[i] for i in ids]
        followers = [f_by_id[i] for i in ids]
        A0 = np.array(sc.leader_dynamics.A0, float)
        C0 = np.array(sc.leader_dynamics.C0, float)
        self.A0, self.C0 = A0, C0
        self.dt = float(dt if dt is not None else sc.timing.dt)
        lay = Layout(
            n=max(a.n for a in agents),
            p=agents[0].p,
            d=max(a.N.shape[0] for a in agents) if method == "resilient" else 0,  # internal-model blocks
            r=A0.shape[0],
            nh=max(a.nh for a in agents),
            m=max(a.m for a in agents),
            eps=agents[0].p if method == "paper" else 0,
        )
        self.layout = lay
        blocks = [_agent_blocks(a, lay, method, design.K0, C0, A0) for a in agents]
        self.F, self.J, self.E, self.Dz, self.Y, self.Cy, self.Ch, self.Ku = (
            np.stack([b[k] for b in blocks]) for k in range(8)
        )
        self.z0 = np.stack([initial_state(f, a, lay, method) for f, a in zip(followers, agents, strict=True)])
        self.nonlinear = method == "paper"
        self.paper_G = np.stack([a.paper_G for a in agents])
        self.theta0 = float(sc.controller.theta0)
        self._cache: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._cache_size = cache_size
        sl = lay.slices
        self._ya, self._eps, self._zeta = sl["ya_hat"], sl["eps_hat"], sl["zeta"]
        self._phi0, self._gam0 = self._rk4_polynomials() if integrator == "rk4" else self._exact_hold()

    # ---- linear closed form ----------------------------------------------------------------
    def _discretization(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[Φ0 − Γ0 (J Y + d Dz), Γ0 J, Γ0 E] so that z+ = M [z; y^c; s] (cached per d)."""
        key = d.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        Phi0, Gam0 = self._phi0, self._gam0
        A = Phi0 - Gam0 @ (np.matmul(self.J, self.Y) + d[:, None, None] * self.Dz)
        step = np.concatenate([A, Gam0 @ self.J, Gam0 @ self.E], axis=2)
        out = (np.ascontiguousarray(step), Gam0)
        self._cache[key] = out
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return out

    def discretization(self, d: np.ndarray) -> np.ndarray:
        """The (G, nz, nz + p + r) one-tick map [Φ0 − Γ0 (J Y + d Dz) | Γ0 J | Γ0 E] of the linear
        methods: z+ = M [z; y^c; s] (cached per in-degree pattern d)."""
        if self.nonlinear:
            raise ValueError("the paper's method is nonlinear: it has no one-tick matrix")
        return self._discretization(np.asarray(d, float))[0]

    def _exact_hold(self) -> tuple[np.ndarray, np.ndarray]:
        """Φ0 = exp(hF0), Γ0 = ∫_0^h exp(sF0) ds: exp([[F0, I], [0, 0]] h) = [[Φ0, Γ0], [0, I]]."""
        h = self.dt
        G, nz, _ = self.F.shape
        Phi, Gam = np.empty_like(self.F), np.empty_like(self.F)
        aug = np.zeros((2 * nz, 2 * nz))
        aug[:nz, nz:] = h * np.eye(nz)
        done: dict[bytes, int] = {}
        for g in range(G):  # one 2-D expm per distinct agent (scipy's stacked expm is far slower)
            key = self.F[g].tobytes()
            if key in done:
                Phi[g], Gam[g] = Phi[done[key]], Gam[done[key]]
                continue
            aug[:nz, :nz] = h * self.F[g]
            ex = sla.expm(aug)
            Phi[g], Gam[g] = ex[:nz, :nz], ex[:nz, nz:]
            done[key] = g
        return Phi, Gam

    def _rk4_polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """Φ0 = Σ_{k<=4} (hF0)^k/k!, Γ0 = h Σ_{k<=3} (hF0)^k/(k+1)!: RK4 on ż = F0 z + c."""
        h = self.dt
        hF = h * self.F
        eye = np.broadcast_to(np.eye(hF.shape[-1]), hF.shape)
        hF2 = hF @ hF
        hF3 = hF2 @ hF
        hF4 = hF3 @ hF
        Phi = eye + hF + hF2 / 2.0 + hF3 / 6.0 + hF4 / 24.0
        Gam = h * (eye + hF / 2.0 + hF2 / 6.0 + hF3 / 24.0)
        return Phi, Gam

    # ---- nonlinear (paper) -----------------------------------------------------------------
    def _deriv(self, t: float, z: np.ndarray, c: np.ndarray, rho: np.ndarray) -> np.ndarray:
        dz: np.ndarray = np.matmul(self.F, z[..., None])[..., 0] + c
        vt = np.exp(-self.theta0 * t)
        den = np.sqrt(rho * rho + vt * vt)
        den = np.where(den > 0, den, np.inf)
        dz[:, self._ya] += rho / den * z[:, self._eps]
        dz[:, self._eps] += rho * rho / den
        return dz

    def step(self, t: float, z: np.ndarray, yc: np.ndarray, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Advance the batch's local states by one tick from t with held inputs.

        Parameters
        ----------
        t
            Time of the tick, s.
        z
            (G, nz) local states.
        yc
            (G, p) corrupted measurements y^c_i(t_k).
        s
            (G, r) neighbour sums Σ_j a_ij ζ_j + Σ_k a_ik x_k under σ(t_k).
        d
            (G,) in-degrees of the delivered links.
        """
        d = np.asarray(d, float)
        if not self.nonlinear:
            M, _ = self._discretization(d)
            z_next: np.ndarray = np.matmul(M, np.concatenate([z, yc, s], axis=1)[..., None])[..., 0]
            return z_next
        y_tilde = yc - np.matmul(self.Y, z[..., None])[..., 0]
        xi_term = d[:, None] * np.matmul(self.Dz, z[..., None])[..., 0]
        c = np.matmul(self.J, y_tilde[..., None])[..., 0] + np.matmul(self.E, s[..., None])[..., 0] - xi_term
        rho = np.matmul(self.paper_G, y_tilde[..., None])[..., 0]
        h = self.dt
        k1 = self._deriv(t, z, c, rho)
        k2 = self._deriv(t + h / 2, z + h / 2 * k1, c, rho)
        k3 = self._deriv(t + h / 2, z + h / 2 * k2, c, rho)
        k4 = self._deriv(t + h, z + h * k3, c, rho)
        out: np.ndarray = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return out

    # ---- readouts --------------------------------------------------------------------------
    def output(self, z: np.ndarray) -> np.ndarray:
        """True plant outputs y_i = C_i x_i, (G, p)."""
        y: np.ndarray = np.matmul(self.Cy, z[..., None])[..., 0]
        return y

    def formation_output(self, z: np.ndarray) -> np.ndarray:
        """y_hi = C_hi h_i, (G, p)."""
        yh: np.ndarray = np.matmul(self.Ch, z[..., None])[..., 0]
        return yh

    def control(self, z: np.ndarray) -> np.ndarray:
        u: np.ndarray = np.einsum("gij,gj->gi", self.Ku, z)
        return u

    def zeta(self, z: np.ndarray) -> np.ndarray:
        return z[:, self._zeta]

    def attack_estimate(self, z: np.ndarray) -> np.ndarray:
        return z[:, self.layout.slices["ya_hat"]]

    def block(self, z: np.ndarray, name: str, index: int = 0) -> np.ndarray:
        """A named block of one agent's state, unpadded (for telemetry)."""
        a = self.design.agent(self.ids[index])
        sl = self.layout.slices[name]
        size = {"x": a.n, "xhat": a.n, "h": a.nh}.get(name, sl.stop - sl.start)
        return z[index, sl.start : sl.start + size]


class LeaderExosystem:
    """Leaders x_k(t_{k+1}) = expm(A0 dt) x_k(t_k) (LeaderDynamics), exact at the ticks."""

    def __init__(self, A0: np.ndarray, C0: np.ndarray, dt: float):
        self.Phi: np.ndarray = sla.expm(np.asarray(A0, float) * dt)
        self.C0 = np.asarray(C0, float)

    def step(self, x: np.ndarray) -> np.ndarray:
        """(M, r) -> (M, r)."""
        x_next: np.ndarray = x @ self.Phi.T
        return x_next

    def output(self, x: np.ndarray) -> np.ndarray:
        y: np.ndarray = x @ self.C0.T
        return y
