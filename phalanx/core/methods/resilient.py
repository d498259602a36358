"""``resilient`` (the default): the paper's architecture with an internal-model attack estimator.

The attack estimator carries a model of the attack class (MATH.md §4): ŷ̇^a = M ỹ + r̂_1 + ...,
ṙ̂_k = N_k ỹ + r̂_{k+1} (a chain of d integrators for polynomial attacks of degree d, then an
oscillator pair per frequency), with (L, M, N) placed on the augmented pair, so an attack inside
the model (a ramp, by default) is rejected exactly. Its gains are the common design's ``L_im``,
``M_im``, ``N`` and its model ``attack_model`` (:mod:`phalanx.core.design`).
"""

from __future__ import annotations

import numpy as np

from phalanx.core.method import AgentSystem, LocalModel, Method
from phalanx.core.methods.observer import observer_loop


class Resilient(Method):
    name = "resilient"
    summary = "observer + internal-model attack estimator: rejects attacks inside its model exactly (default)"

    def local_model(self, sys: AgentSystem) -> LocalModel:
        a = sys.agent
        S = a.attack_model
        D = S.shape[0] - 1
        p = a.p
        rates = np.vstack([a.N[k] for k in range(D)]) if D else np.zeros((0, p))
        return observer_loop(sys, a.L_im, estimator=[("ya_hat", a.M_im), ("rate", rates)], S=S)
