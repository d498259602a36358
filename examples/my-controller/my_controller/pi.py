"""``pi-formation``: the resilient observer of Phalanx's default method, with integral action in
the formation law.

Each follower integrates the estimated tracking error of one of its outputs,

    q̇ = c_j (C x̂ − C_h h − C_0 ζ),              (j = ``integrate_output``)

and feeds it back with the rest of the state: u = K1' x̂ + K_I q + K2' ζ + K3' h, where
[K1' K_I] places the poles of the plant augmented with the integrator, and K2' = U − K1' X,
K3' = U_h − K1' X_h keep the regulator's feed-forward (the integrator rests at zero when the model
is exact; it removes a constant offset the model does not explain). The observer and its
internal-model attack estimator are Phalanx's (the common design's L_im, M_im, N), so this method
differs from ``resilient`` only in the formation law.

Everything Phalanx needs is declared here: a parameter model, a design step (pole placement,
once per follower, in ``phalanx design``/``up``), and the blocks of the local loop. Registered by
one entry point (pyproject.toml: ``phalanx.methods``); nothing in Phalanx was edited for it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.signal import place_poles

from phalanx.core.method import AgentSystem, LocalModel, LoopBuilder, Method


class PIParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    integrate_output: int = Field(0, ge=0, description="which output's estimated tracking error is integrated")
    integral_pole: float = Field(-0.6, lt=0, description="the extra closed-loop pole the integrator brings (real, < 0)")


class PIFormation(Method):
    name = "pi-formation"
    summary = "resilient observer + a PI-type formation law (integral action on one output)"
    Params = PIParams

    def design(self, sys: AgentSystem) -> Mapping[str, np.ndarray]:
        a, prm = sys.agent, sys.params
        assert isinstance(prm, PIParams)
        n, p = a.n, a.p
        if prm.integrate_output >= p:
            raise ValueError(f"integrate_output {prm.integrate_output} >= p = {p}")
        c = np.zeros((1, p))
        c[0, prm.integrate_output] = 1.0
        # the plant and the integrator of c C x: [ẋ; q̇] = [[A, 0], [c C, 0]] [x; q] + [B; 0] u
        A_aug = np.block([[a.A, np.zeros((n, 1))], [c @ a.C, np.zeros((1, 1))]])
        B_aug = np.vstack([a.B, np.zeros((1, a.m))])
        poles = np.concatenate([np.sort(np.real(a.closed_loop_poles)), [prm.integral_pole]])
        if len(set(np.round(poles, 9))) < len(poles):  # place_poles needs distinct poles for one input
            poles = poles + 1e-3 * np.arange(len(poles))
        K = -place_poles(A_aug, B_aug, poles).gain_matrix
        K1, KI = K[:, :n], K[:, n:]
        return {"K1": K1, "KI": KI, "K2": a.U - K1 @ a.X, "K3": a.Uh - K1 @ a.Xh, "c": c}

    def local_model(self, sys: AgentSystem) -> LocalModel:
        a, g = sys.agent, sys.gains
        n, p = a.n, a.p
        S = a.attack_model  # the internal model of the attack (a ramp by default)
        D = S.shape[0] - 1
        b = LoopBuilder(
            sys,
            [("x", n), ("xhat", n), ("ya_hat", p), ("rate", D * p), ("q", 1), ("zeta", sys.r), ("h", a.nh)],
        )
        u = {"xhat": g["K1"], "q": g["KI"], "zeta": g["K2"], "h": g["K3"]}
        b.plant(u)  # ẋ = A x + B u
        # the observer copies the plant: x̂̇ = A x̂ + B u + L ỹ, ỹ = y^c − C x̂ − ŷ^a
        b.F["xhat", "xhat"] += a.A
        for blk, gain in u.items():
            b.F["xhat", blk] += a.B @ gain
        b.J.rows("xhat")[:] += a.L_im
        b.Y[:, "xhat"] += a.C
        # the attack estimator with its internal model: χ̇ = (S ⊗ I) χ + [M; N] ỹ
        b.J.rows("ya_hat")[:] += a.M_im
        if D:
            b.J.rows("rate")[:] += np.vstack([a.N[k] for k in range(D)])
        lo, hi = b.slice("ya_hat").start, b.slice("rate").stop
        b.F.array[lo:hi, lo:hi] += np.kron(S, np.eye(p))
        b.Y[:, "ya_hat"] += np.eye(p)
        # the integrator of the estimated tracking error of one output
        c = g["c"]
        b.F["q", "xhat"] += c @ a.C
        b.F["q", "h"] -= c @ a.Ch
        b.F["q", "zeta"] -= c @ sys.C0
        b.leader_estimator()
        b.formation()
        b.readout("xhat", "xhat")
        b.readout("ya_hat", "ya_hat")
        f = sys.follower
        for blk, v in (("x", f.x0), ("xhat", f.xhat0), ("ya_hat", f.ya_hat0), ("zeta", f.zeta0), ("h", f.h0)):
            b.initial(blk, v)
        return b.build()
