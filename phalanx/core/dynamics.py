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
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg as sla

from phalanx.core.components import ComponentError
from phalanx.core.gains import Design
from phalanx.core.method import AgentSystem, Batch, LocalModel, checked_models, get_method

INTEGRATORS: tuple[str, ...] = ("exact", "rk4")


@dataclass(frozen=True)
class Layout:
    """Named blocks of the local state, common to a batch (each padded to its largest agent)."""

    blocks: tuple[tuple[str, int], ...]
    p: int
    r: int
    m: int

    @cached_property
    def slices(self) -> dict[str, slice]:
        out, k = {}, 0
        for name, s in self.blocks:
            out[name] = slice(k, k + s)
            k += s
        return out

    @property
    def nz(self) -> int:
        return int(sum(s for _, s in self.blocks))


def _pad(models: Sequence[LocalModel], systems: Sequence[AgentSystem]) -> Layout:
    """The batch layout: every agent's blocks, in the first agent's order, at their largest size."""
    names = [b for b, _ in models[0].blocks]
    sizes = dict(models[0].blocks)
    for mdl, sys in zip(models[1:], systems[1:], strict=True):
        if [b for b, _ in mdl.blocks] != names:
            raise ComponentError(
                "controller.method",
                f"method '{sys.method}', agent {sys.id}: blocks {[b for b, _ in mdl.blocks]} differ from agent "
                f"{systems[0].id}'s {names} (every follower of a method needs the same block names, in the same order)",
                sys.source,
            )
        for b, n in mdl.blocks:
            sizes[b] = max(sizes[b], n)
    a0 = systems[0]
    return Layout(tuple((b, sizes[b]) for b in names), a0.p, a0.r, max(s.m for s in systems))


def _scatter(mdl: LocalModel, lay: Layout) -> np.ndarray:
    """Indices of the agent's states in the padded layout."""
    return np.concatenate([np.arange(lay.slices[b].start, lay.slices[b].start + n) for b, n in mdl.blocks])


class Swarm:
    """A batch of followers under one method, stepped together.

    Parameters
    ----------
    design
        The scenario's design.
    method
        An installed method's name (``resilient``, ``paper``, ``no-compensation``, ``standard``,
        or one a package registers) or ``module:Class`` (:mod:`phalanx.core.method`).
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
        if integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator '{integrator}' (choose from {', '.join(INTEGRATORS)})")
        self.integrator = integrator
        sc = design.scenario
        ids = list(sc.follower_ids) if ids is None else list(ids)
        self.design = design
        comp = get_method(method)
        self.component = comp
        self.method = method  # as the scenario names it: an installed name or module:Class
        self.ids = ids
        known = {a.id for a in design.agents}
        unknown = [i for i in ids if i not in known]
        if unknown:
            raise ValueError(f"no follower with id {unknown[0]} in scenario '{sc.name}'")
        systems, models = checked_models(design, method, ids)
        self.systems = systems
        self.A0, self.C0 = systems[0].A0, systems[0].C0
        self.dt = float(dt if dt is not None else sc.timing.dt)
        lay = _pad(models, systems)
        self.layout = lay
        G, nz, p, r, m = len(ids), lay.nz, lay.p, lay.r, lay.m
        self.F, self.Dz = np.zeros((G, nz, nz)), np.zeros((G, nz, nz))
        self.J, self.E = np.zeros((G, nz, p)), np.zeros((G, nz, r))
        self.Y, self.Cy, self.Ch = np.zeros((G, p, nz)), np.zeros((G, p, nz)), np.zeros((G, p, nz))
        self.Ku = np.zeros((G, m, nz))
        self.z0 = np.zeros((G, nz))
        names = sorted({k for mdl in models for k in mdl.readouts})
        sizes = {k: max(mdl.readouts[k].shape[0] for mdl in models if k in mdl.readouts) for k in names}
        self.readouts: dict[str, np.ndarray] = {k: np.zeros((G, sizes[k], nz)) for k in names}
        self._readout_sizes: dict[str, list[int]] = {k: [] for k in names}
        for g, mdl in enumerate(models):
            ix = _scatter(mdl, lay)
            self.F[g][np.ix_(ix, ix)] = mdl.F
            self.Dz[g][np.ix_(ix, ix)] = mdl.Dz
            self.J[g][ix] = mdl.J
            self.E[g][ix] = mdl.E
            self.Y[g][:, ix] = mdl.Y
            self.Cy[g][:, ix] = mdl.Cy
            self.Ch[g][:, ix] = mdl.Ch
            self.Ku[g][: mdl.Ku.shape[0], ix] = mdl.Ku
            self.z0[g, ix] = mdl.z0
            for k in names:
                R = mdl.readouts.get(k)
                if R is not None:
                    self.readouts[k][g][: R.shape[0]][:, ix] = R
                self._readout_sizes[k].append(0 if R is None else R.shape[0])
        self.local_models = tuple(models)
        term = comp.nonlinear(Batch(self.systems, lay.slices, nz))
        if comp.linear != (term is None):
            raise ComponentError(
                "controller.method",
                f"method '{self.method}' "
                + (
                    "declares linear = False but nonlinear() returned no term"
                    if term is None
                    else "returned a nonlinear term but declares linear = True"
                ),
                sc.source,
            )
        self._g = term
        self.nonlinear = term is not None
        self._cache: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._cache_size = cache_size
        self._zeta = lay.slices["zeta"]
        self._phi0, self._gam0 = self._rk4_polynomials() if integrator == "rk4" else self._exact_hold()

    # ---- linear closed form ----------------------------------------------------------------
    def _discretization(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[Φ0 − Γ0 (J Y + d Dz), Γ0 J, Γ0 E] so that z+ = M [z; y^c; s] (cached per d)."""
        key = d.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        A0, A1, By, Bs = self.affine_map
        A = A0 + d[:, None, None] * A1
        step = np.concatenate([A, By, Bs], axis=2)
        out = (np.ascontiguousarray(step), self._gam0)
        self._cache[key] = out
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return out

    @cached_property
    def affine_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A_0, A_1, B_y, B_s): the one-tick map of the linear methods, affine in the in-degree d,

            z+ = (A_0 + d A_1) z + B_y y^c + B_s s,
            A_0 = Φ0 − Γ0 J Y,  A_1 = −Γ0 Dz,  B_y = Γ0 J,  B_s = Γ0 E

        (each (G, nz, ·)). What every agent steps with, and what the design hands over to an
        implementation in another language (:mod:`phalanx.core.tickmap`): the same arrays, so
        both execute one law."""
        Phi0, Gam0 = self._phi0, self._gam0
        A0 = Phi0 - Gam0 @ np.matmul(self.J, self.Y)
        A1 = -(Gam0 @ self.Dz)
        return A0, A1, Gam0 @ self.J, Gam0 @ self.E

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

    # ---- nonlinear -------------------------------------------------------------------------
    def _deriv(self, t: float, z: np.ndarray, c: np.ndarray, y_tilde: np.ndarray) -> np.ndarray:
        dz: np.ndarray = np.matmul(self.F, z[..., None])[..., 0] + c
        assert self._g is not None
        return dz + self._g(t, z, y_tilde)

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
        h = self.dt
        k1 = self._deriv(t, z, c, y_tilde)
        k2 = self._deriv(t + h / 2, z + h / 2 * k1, c, y_tilde)
        k3 = self._deriv(t + h / 2, z + h / 2 * k2, c, y_tilde)
        k4 = self._deriv(t + h, z + h * k3, c, y_tilde)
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

    def readout(self, z: np.ndarray, name: str) -> np.ndarray:
        """A named read-out of every agent, (G, k) padded ((G, 0) when the method has none)."""
        R = self.readouts.get(name)
        if R is None:
            return np.zeros((z.shape[0], 0))
        out: np.ndarray = np.matmul(R, z[..., None])[..., 0]
        return out

    @property
    def attack_estimate_matrix(self) -> np.ndarray:
        """(G, p, nz): ŷ^a = R z (zero for a method without an attack estimate)."""
        R = self.readouts.get("ya_hat")
        return R if R is not None else np.zeros((len(self.ids), self.layout.p, self.layout.nz))

    def attack_estimate(self, z: np.ndarray) -> np.ndarray:
        """ŷ^a of every agent, (G, p) (zeros for a method without one)."""
        out: np.ndarray = np.matmul(self.attack_estimate_matrix, z[..., None])[..., 0]
        return out

    def block(self, z: np.ndarray, name: str, index: int = 0) -> np.ndarray:
        """A named read-out of one agent, unpadded (for telemetry; empty when it has none)."""
        R = self.readouts.get(name)
        if R is None:
            return np.zeros(0)
        k = self._readout_sizes[name][index]
        out: np.ndarray = R[index, :k] @ z[index]
        return out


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
