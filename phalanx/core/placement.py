"""Pole placement for a batch of systems: scipy's robust (Yang–Tits) algorithm, vectorised.

``scipy.signal.place_poles`` costs about 15 ms per multi-input system in Python overhead (QR,
SVD and ``allclose`` on 5×5 matrices, a few hundred times per call), which made the design of a
1000-agent swarm take 20 s. :func:`place_batch` runs the same algorithm — Kautsky–Nichols–Van
Dooren's initial transfer matrix, then the Yang–Tits sweeps over pairs of real poles in scipy's
update order, with scipy's branches and its per-system convergence test — on a stack of systems
of one shape at once, so a whole swarm costs a few dozen batched LAPACK calls. The result is the
gain scipy returns, to rounding (tests/test_design.py checks it against scipy).

Batched: distinct real poles (the design's defaults and most user choices). Anything else
(complex or repeated poles, rank-deficient or square B) goes to scipy one system at a time.
"""

from __future__ import annotations

import warnings

import numpy as np

_SQRT_EPS = float(np.sqrt(np.spacing(1)))


def _update_order(n: int) -> np.ndarray:
    """scipy's YT update order for n real poles (section 6.2 of Yang–Tits; no complex poles)."""
    hnb = n // 2
    o0: list[int] = [n]
    o1: list[int] = [1]
    r_p = np.arange(1, hnb + n % 2)
    o0 += list(2 * r_p)
    o1 += list(2 * r_p + 1)
    r_p = np.arange(1, hnb + 1)
    o0 += list(2 * r_p - 1)
    o1 += list(2 * r_p)
    r_j = [int(v) for v in np.arange(2, hnb + n % 2)]
    for j in r_j:
        for i in range(1, hnb + 1):
            o0.append(i)
            o1.append(i + j)
    for j in r_j:
        for i in range(hnb + 1, n + 1):
            idx = i + j
            if idx > n:
                idx = i + j - n
            o0.append(i)
            o1.append(idx)
    for i in range(1, hnb + 1):
        o0.append(i)
        o1.append(i + hnb)
    pairs: np.ndarray = np.array([o0, o1], dtype=int).T - 1
    return pairs


def _allclose0(x: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """np.allclose(x, 0) per batch item (|x| <= 1e-8 everywhere)."""
    zero: np.ndarray = np.all(np.abs(x) <= 1e-8, axis=axes)
    return zero


def _batchable(A: np.ndarray, B: np.ndarray, poles: np.ndarray) -> bool:
    n, m = B.shape[1], B.shape[2]
    poles = np.asarray(poles)
    if np.any(np.abs(poles.imag) > 0) or len(np.unique(poles.real)) != n or poles.size != n or m >= n:
        return False
    return bool(np.all(np.linalg.matrix_rank(B) == m))


def place_batch(A: np.ndarray, B: np.ndarray, poles: np.ndarray, *, maxiter: int = 3, rtol: float = 1e-3) -> np.ndarray:
    """Gains K (G, m, n) with eig(A_g − B_g K_g) = poles for every g, as scipy's ``place_poles``.

    Parameters
    ----------
    A, B
        (G, n, n) and (G, n, m) stacks of one shape.
    poles
        (n,) the same poles for every system.
    maxiter, rtol
        Yang–Tits sweeps and the relative tolerance on det(X) that stops them (scipy's meaning).

    Raises
    ------
    ValueError, numpy.linalg.LinAlgError
        As scipy does, when the poles cannot be placed.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    poles = np.asarray(poles)
    G, n, m = B.shape
    if not _batchable(A, B, poles):
        return _place_each(A, B, poles, maxiter=maxiter, rtol=rtol)
    P = np.sort(poles.real)
    # Step A (KNV p. 1132): B = [u0 u1] [z; 0]
    u, zfull = np.linalg.qr(B, mode="complete")
    u0, u1 = u[:, :, :m], u[:, :, m:]
    z = zfull[:, :m, :]
    # ker_pole[j]: orthonormal basis of the left kernel of u1^T (A − λ_j I), and X's columns
    eye = np.eye(n)
    ker = np.empty((G, n, n, m))  # [g, j] -> n × m
    X = np.empty((G, n, n))
    u1T = np.swapaxes(u1, 1, 2)
    for j in range(n):
        ps = np.swapaxes(u1T @ (A - P[j] * eye), 1, 2)  # (G, n, n − m)
        Q, _ = np.linalg.qr(ps, mode="complete")
        kj = Q[:, :, n - m :]
        ker[:, j] = kj
        xj = kj.sum(axis=2)
        X[:, :, j] = xj / np.linalg.norm(xj, axis=1, keepdims=True)
    order = _update_order(n)
    active = np.full(G, m > 1)  # one input: X is unique, nothing to optimise
    for _ in range(maxiter):
        if not active.any():
            break
        det_b = np.abs(np.linalg.det(X))
        for i, j in order:
            keep = [c for c in range(n) if c != i and c != j]
            Q, _ = np.linalg.qr(X[:, :, keep], mode="complete")
            uu, vv = Q[:, :, -2:-1], Q[:, :, -1:]
            ki, kj = ker[:, i], ker[:, j]  # (G, n, m)
            W = uu @ np.swapaxes(vv, 1, 2) - vv @ np.swapaxes(uu, 1, 2)
            mm = (np.swapaxes(ki, 1, 2) @ W) @ kj
            um, sm, vm = np.linalg.svd(mm)
            mu = np.swapaxes(um, 1, 2)[:, :2, :, None]  # mu1, mu2 as columns
            nu = vm[:, :2, :, None]
            both = np.abs(sm[:, 0] - sm[:, 1]) <= 1e-8 + 1e-5 * np.abs(sm[:, 1])
            xij = np.concatenate([X[:, :, i : i + 1], X[:, :, j : j + 1]], axis=1)
            # one pair of singular values: [ker_i mu1; ker_j nu1]; a double one: both pairs
            k1 = np.concatenate([ki @ mu[:, 0], kj @ nu[:, 0]], axis=1)  # (G, 2n, 1)
            kb = np.concatenate(
                [
                    np.concatenate([ki @ mu[:, 0], ki @ mu[:, 1]], axis=2),
                    np.concatenate([kj @ nu[:, 0], kj @ nu[:, 1]], axis=2),
                ],
                axis=1,
            )  # (G, 2n, 2)
            t1 = (k1 @ np.swapaxes(k1, 1, 2)) @ xij
            tb = (kb @ np.swapaxes(kb, 1, 2)) @ xij
            t = np.where(both[:, None, None], tb, t1)[:, :, 0]
            zero = _allclose0(t, (1,))
            nrm = np.linalg.norm(t, axis=1, keepdims=True)
            new = np.where(zero[:, None], k1[:, :, 0], np.sqrt(2.0) * t / np.where(zero[:, None], 1.0, nrm))
            upd = active[:, None]
            X[:, :, i] = np.where(upd, new[:, :n], X[:, :, i])
            X[:, :, j] = np.where(upd, new[:, n:], X[:, :, j])
        det_a = np.maximum(_SQRT_EPS, np.abs(np.linalg.det(X)))
        cur = np.abs((det_a - det_b) / det_a)
        active &= ~((cur < rtol) & (det_a > _SQRT_EPS))
    # m = X diag(P) X^{-1}, gain = z^{-1} u0^T (m − A), K = −gain
    XT = np.swapaxes(X, 1, 2)
    Mx = np.swapaxes(np.linalg.solve(XT, P[None, :, None] * XT), 1, 2)
    gain = np.linalg.solve(z, np.swapaxes(u0, 1, 2) @ (Mx - A))
    return -gain


def _place_each(A: np.ndarray, B: np.ndarray, poles: np.ndarray, *, maxiter: int, rtol: float) -> np.ndarray:
    # imported here, when needed: scipy.signal's imports take about 1 s, most of a process's
    # start-up, and the batched path does without it
    from scipy.signal import place_poles

    target = poles if np.any(np.asarray(poles).imag) else np.asarray(poles).real
    out = np.empty((A.shape[0], B.shape[2], A.shape[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for g in range(A.shape[0]):
            out[g] = np.real(place_poles(A[g], B[g], target, maxiter=maxiter, rtol=rtol).gain_matrix)
    return out
