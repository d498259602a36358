"""The paper's metrics, defined once: the tracking errors e_i, the performance index E(t) and the
leader-estimator error.

    e_i = y_i − y_hi − Σ_k γ_k y_k,    E = (1/N) sqrt(Σ_i ‖e_i‖²),    max_i ‖ζ_i − Σ_k γ_k x_k‖

(the paper's (10) and Fig. 5/12; N counts the followers in the sample: a sample that some agent's
telemetry has not reached is judged over the ones that did). Every place that shows them computes
them here: the simulator's steppers, ``phalanx up --json`` and ``phalanx report``
(:mod:`phalanx.core.telemetry`), the dashboard's store and the Foxglove scene and metrics. The
functions take any leading batch axes (samples, ...): the followers are the second to last axis.
"""

from __future__ import annotations

import numpy as np


def reference(gammas: np.ndarray, leader_x: np.ndarray) -> np.ndarray:
    """Σ_k γ_k x_k: the leaders' convex combination the formation is built around, (..., r) from
    leader states (..., M, r)."""
    out: np.ndarray = gammas @ leader_x
    return out


def tracking_error(y: np.ndarray, yh: np.ndarray, y_ref: np.ndarray) -> np.ndarray:
    """e_i = y_i − y_hi − y_ref, (..., N, p); ``y_ref`` (..., p) for every follower or (..., N, p)
    per follower (each at the tick of its own sample)."""
    ref = y_ref[..., None, :] if y_ref.ndim == y.ndim - 1 else y_ref
    e: np.ndarray = y - yh - ref
    return e


def performance_index(e: np.ndarray) -> np.ndarray:
    """E = (1/N) sqrt(Σ_i ‖e_i‖²) over the last two axes (N followers, p outputs)."""
    N = max(1, e.shape[-2])
    out: np.ndarray = np.sqrt(np.sum(e * e, axis=(-2, -1))) / N
    return out


def estimator_error(zeta: np.ndarray, x_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ζ_i − x_ref per follower (..., N, r), max_i ‖ζ_i − x_ref‖ (...)); ``x_ref`` (..., r) or per
    follower (..., N, r)."""
    ref = x_ref[..., None, :] if x_ref.ndim == zeta.ndim - 1 else x_ref
    zerr: np.ndarray = zeta - ref
    if not zerr.shape[-2]:
        return zerr, np.full(zerr.shape[:-2], np.nan)
    worst: np.ndarray = np.max(np.linalg.norm(zerr, axis=-1), axis=-1)
    return zerr, worst


def swarm_metrics(
    y: np.ndarray, yh: np.ndarray, leader_x: np.ndarray, zeta: np.ndarray, gammas: np.ndarray, C0: np.ndarray
) -> tuple[np.ndarray, float, float, np.ndarray]:
    """(e (N, p), E, estimator error, ζ errors (N, r)) at one instant, from the followers' y, y_h,
    ζ and the leaders' states."""
    x_ref = reference(gammas, leader_x)
    e = tracking_error(y, yh, C0 @ x_ref)
    zerr, est = estimator_error(zeta, x_ref)
    return e, float(performance_index(e)), float(est), zerr
