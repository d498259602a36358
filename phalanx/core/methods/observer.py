"""The observer-based formation-tracking law the four built-in methods share (the paper's (6)-(9)).

    ẋ  = A x + B u,        u = K1 x̂ + K2 ζ + K3 h                    (FollowerDynamics, (9))
    x̂̇  = A x̂ + B u + L ỹ,  ỹ = y^c − C x̂ − ŷ^a                      (ResilientObserver)
    χ̇  = (S ⊗ I_p) χ + G_χ ỹ,  χ = [ŷ^a, ...]                        (the attack estimator)
    ζ̇  = A0 ζ − K0 C0 (d ζ − s),  ḣ = A_h h                          (leader estimator, formation)

A method picks L, the attack estimator's model S and its injection G_χ (none for ``standard``);
:func:`observer_loop` builds the blocks ``x, xhat, [ya_hat, rate | eps_hat,] zeta, h`` from them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from phalanx.core.method import AgentSystem, LocalModel, LoopBuilder


def observer_loop(
    sys: AgentSystem,
    L: np.ndarray,
    *,
    estimator: Sequence[tuple[str, np.ndarray]] = (),
    S: np.ndarray | None = None,
    extra: Sequence[tuple[str, int]] = (),
) -> LocalModel:
    """The shared law with observer gain L and an attack estimator of blocks ``estimator``
    ([(name, injection gain (size × p))], the first being ``ya_hat``) under the model S
    (χ̇ = (S ⊗ I_p) χ over the estimator's blocks); ``extra`` blocks go before ``zeta`` (the paper's
    adaptive gain)."""
    a = sys.agent
    n, p = a.n, a.p
    est = [(name, np.asarray(g, float)) for name, g in estimator]
    blocks = [("x", n), ("xhat", n)] + [(name, g.shape[0]) for name, g in est] + list(extra)
    blocks += [("zeta", sys.r), ("h", a.nh)]
    b = LoopBuilder(sys, blocks)
    BK1, BK2, BK3 = a.B @ a.K1, a.B @ a.K2, a.B @ a.K3
    b.plant({"xhat": a.K1, "zeta": a.K2, "h": a.K3})
    # the observer copies the plant model
    b.F["xhat", "xhat"] += a.A + BK1
    b.F["xhat", "zeta"] += BK2
    b.F["xhat", "h"] += BK3
    b.J.rows("xhat")[:] += L
    b.Y[:, "xhat"] += a.C
    for name, gain in est:
        b.J.rows(name)[:] += gain
    if est:
        b.Y[:, "ya_hat"] += np.eye(p)
        if S is not None and S.shape[0] > 1:
            lo = b.slice(est[0][0]).start
            hi = b.slice(est[-1][0]).stop
            D = S.shape[0]  # S ⊗ I_p (np.kron costs 5x more at these sizes)
            b.F.array[lo:hi, lo:hi] += (S[:, None, :, None] * np.eye(p)[None, :, None, :]).reshape(D * p, D * p)
        b.readout("ya_hat", "ya_hat")
        b.initial("ya_hat", sys.follower.ya_hat0)
    b.leader_estimator()
    b.formation()
    b.readout("xhat", "xhat")
    f = sys.follower
    b.initial("x", f.x0)
    b.initial("xhat", f.xhat0)
    b.initial("zeta", f.zeta0)
    b.initial("h", f.h0)
    return b.build()
