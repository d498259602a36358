"""Attack frequency response: the gain from an injected y^a_i to the tracking error e_i.

The attack enters the loop only through agent i's sampled measurement, ỹ_k = C_y s_k + y^a(t_k)
(:mod:`phalanx.core.sampled`), and the tracking error is e = C_e s; the leader estimator does not see
it. So agent i's attack response is the p × p transfer matrix of its one-tick map,

    H(z) = C_e (z I − A_d)^{-1} B_d,    z = e^{j 2π f dt},

exact at the ticks for the loop the simulator runs. The certificate reports its H∞ norm (largest
singular value over 0 ≤ f ≤ 1/(2dt)) and where it peaks, the DC gain ‖H(1)‖ (also the slope of the
residual under a unit ramp), the constant residual a unit ramp leaves when that slope is 0, and
the decay rate of the loop. An internal model of the attack puts transmission zeros at its
frequencies (z = 1 for polynomials, e^{±jω dt} for sinusoids): H = 0 there, rejection is exact.

Evaluated for a whole swarm at once: one eigendecomposition per agent, then every frequency is a
batched rational sum (a solve per frequency for the few agents whose eigenvectors are
ill-conditioned).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from phalanx.core.certificate import AttackResponse
from phalanx.core.method import AgentSystem
from phalanx.core.sampled import ErrorLoop, error_loops, hold_map, spectral_radius

N_FREQ = 160
F_LO_HZ = 1e-4
_REFINE = 40
_GOLD = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Bode:
    """Gain curves of one method: ``gains[g, f]`` = σ_max(H_g(f)) for agent ``ids[g]``."""

    method: str
    ids: tuple[int, ...]
    freqs_hz: np.ndarray
    gains: np.ndarray
    stable: np.ndarray


@dataclass(frozen=True)
class _Discrete:
    ids: tuple[int, ...]
    Ad: np.ndarray
    Bd: np.ndarray
    Ce: np.ndarray
    w: np.ndarray  # eigenvalues (G, k)
    CV: np.ndarray  # (G, p, k)
    VB: np.ndarray  # (G, k, p)
    modal: np.ndarray  # (G,) bool: the modal form is accurate
    rho: np.ndarray


def _discrete(loop: ErrorLoop, dt: float) -> _Discrete:
    Ad, Bd = hold_map(loop.F, loop.J, loop.Cy, dt)
    finite = np.all(np.isfinite(Ad), axis=(1, 2))
    Ad = np.where(finite[:, None, None], Ad, 0.0)
    w, V = np.linalg.eig(Ad)
    cond = np.linalg.cond(V)
    modal = np.isfinite(cond) & (cond < 1e8)
    Vs = np.where(modal[:, None, None], V, np.eye(V.shape[1]))
    Vi = np.linalg.inv(Vs)
    rho = np.where(finite, spectral_radius(Ad), np.inf)
    return _Discrete(loop.ids, Ad, Bd, loop.Ce, w, loop.Ce @ Vs, Vi @ Bd, modal, rho)


def _H(dl: _Discrete, z: np.ndarray) -> np.ndarray:
    """H at the points z (F,), shared by every agent: (G, F, p, p)."""
    zz = z[None, :]  # (1, F)
    inv = 1.0 / (zz[:, :, None] - dl.w[:, None, :])  # (G, F, k)
    G, p, k = dl.CV.shape
    # H = Σ_k R_k / (z − λ_k) with the residues R_k = CV[:, k] VB[k, :]
    R = (dl.CV.transpose(0, 2, 1)[:, :, :, None] * dl.VB[:, :, None, :]).reshape(G, k, p * p)
    H: np.ndarray = (inv @ R).reshape(G, inv.shape[1], p, p)
    bad = np.flatnonzero(~dl.modal)
    if bad.size:
        k = dl.Ad.shape[1]
        M = zz[..., None, None] * np.eye(k) - dl.Ad[bad][:, None]  # (b, F, k, k)
        X = np.linalg.solve(M, np.broadcast_to(dl.Bd[bad][:, None], M.shape[:2] + dl.Bd.shape[1:]))
        H[bad] = np.einsum("bik,bfkj->bfij", dl.Ce[bad], X)
    return H


def sigma_max(H: np.ndarray) -> np.ndarray:
    """Largest singular value of each p × p matrix in the stack (closed form for p <= 2)."""
    p = H.shape[-1]
    s: np.ndarray
    if p == 1:
        s = np.abs(H[..., 0, 0])
    elif p == 2:
        fro2 = np.sum(np.abs(H) ** 2, axis=(-2, -1))
        det = np.abs(H[..., 0, 0] * H[..., 1, 1] - H[..., 0, 1] * H[..., 1, 0])
        s = np.sqrt(0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))))
    else:
        s = np.linalg.svd(H, compute_uv=False)[..., 0]
    return s


def _z(f_hz: np.ndarray, dt: float) -> np.ndarray:
    return np.exp(2j * np.pi * np.asarray(f_hz, float) * dt)


def _responses(dl: _Discrete, dt: float, n_freq: int) -> tuple[dict[int, AttackResponse], np.ndarray, np.ndarray]:
    k = dl.Ad.shape[1]
    f_hi = 0.5 / dt
    freqs = np.logspace(math.log10(min(F_LO_HZ, 0.01 * f_hi)), math.log10(f_hi), n_freq)
    gains = sigma_max(_H(dl, _z(freqs, dt)))  # (G, F)
    stable = dl.rho < 1.0
    # refine the peak per agent: golden section on log f within the neighbours of the grid maximum
    i = np.argmax(gains, axis=1)
    lo = np.log10(freqs[np.maximum(i - 1, 0)])
    hi = np.log10(freqs[np.minimum(i + 1, n_freq - 1)])

    def g_at(logf: np.ndarray) -> np.ndarray:
        z = _z(10.0**logf, dt)  # (G,)
        inv = 1.0 / (z[:, None] - dl.w)  # (G, k)
        H = (dl.CV * inv[:, None, :]) @ dl.VB
        bad = np.flatnonzero(~dl.modal)
        if bad.size:
            M = z[bad][:, None, None] * np.eye(k) - dl.Ad[bad]
            H[bad] = dl.Ce[bad] @ np.linalg.solve(M, dl.Bd[bad])
        return sigma_max(H)

    a, b = lo.copy(), hi.copy()
    c, d = b - _GOLD * (b - a), a + _GOLD * (b - a)
    gc, gd = g_at(c), g_at(d)
    for _ in range(_REFINE):
        left = gc > gd  # the maximum is in [a, d]
        a, b = np.where(left, a, c), np.where(left, d, b)
        c_new = np.where(left, b - _GOLD * (b - a), d)
        d_new = np.where(left, c, a + _GOLD * (b - a))
        g_new = g_at(np.where(left, c_new, d_new))
        gc, gd = np.where(left, g_new, gd), np.where(left, gc, g_new)
        c, d = c_new, d_new
    peak_logf = np.where(gc > gd, c, d)
    peak = np.maximum(np.maximum(gc, gd), gains.max(axis=1))
    peak_f = np.where(np.maximum(gc, gd) >= gains.max(axis=1), 10.0**peak_logf, freqs[i])
    # DC and the ramp
    eye = np.eye(k)
    with np.errstate(all="ignore"):
        X = np.linalg.solve(eye - dl.Ad, dl.Bd)  # (I − A)^{-1} B
        dc = sigma_max(dl.Ce @ X)
        off = sigma_max(dl.Ce @ np.linalg.solve(eye - dl.Ad, X)) * dt
    out: dict[int, AttackResponse] = {}
    for g, aid in enumerate(dl.ids):
        if not stable[g]:
            out[aid] = AttackResponse(
                math.inf,
                math.nan,
                math.inf,
                math.inf,
                math.inf,
                -math.log(dl.rho[g]) / dt if math.isfinite(dl.rho[g]) else -math.inf,
                False,
            )
            continue
        dcg = float(dc[g])
        hinf, worst = float(peak[g]), float(peak_f[g])
        if dcg >= hinf:
            hinf, worst = dcg, 0.0
        tol = 1e-9 * max(1.0, hinf)
        out[aid] = AttackResponse(
            hinf=hinf,
            worst_hz=worst,
            dc_gain=dcg,
            ramp_rate=dcg,
            ramp_offset=float(off[g]) if dcg <= tol else math.inf,
            decay_rate=-math.log(float(dl.rho[g])) / dt if dl.rho[g] > 0 else math.inf,
            stable=True,
        )
    return out, freqs, np.where(stable[:, None], gains, np.inf)


def attack_response(
    systems: Sequence[AgentSystem], method: str, dt: float, *, n_freq: int = N_FREQ
) -> tuple[dict[int, AttackResponse], Bode]:
    """Per agent, the attack → tracking-error response of ``method``'s sampled loop at dt, on the
    loop the method offers for it (:meth:`~phalanx.core.method.Method.response_model`: for
    ``paper`` the compensation linearised at the LMI's gain, f^a = ρ̄, ε̂/ϑ = 1).
    :class:`~phalanx.core.sampled.NotCertified` for a method that offers none."""
    rows: dict[int, AttackResponse] = {}
    curves: dict[int, np.ndarray] = {}
    freqs = np.zeros(0)
    for loop in error_loops(systems, method, which="response"):
        r, freqs, g = _responses(_discrete(loop, dt), dt, n_freq)
        rows.update(r)
        for aid, gg in zip(loop.ids, g, strict=True):
            curves[aid] = gg
    ids = tuple(s.id for s in systems)
    gains = np.stack([curves[i] for i in ids])
    stable = np.array([rows[i].stable for i in ids])
    return {i: rows[i] for i in ids}, Bode(method, ids, freqs, gains, stable)


def transfer_matrix(sys: AgentSystem, method: str, dt: float, freqs_hz: np.ndarray) -> np.ndarray:
    """H(e^{j2πf dt}) of one agent, (F, p, p): what a sine of frequency f in y^a does to e."""
    loop = error_loops([sys], method, which="response")[0]
    dl = _discrete(loop, dt)
    H: np.ndarray = _H(dl, _z(np.atleast_1d(freqs_hz), dt))[0]
    return H
