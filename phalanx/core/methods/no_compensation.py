"""``no-compensation``: the paper's observer and attack estimator with its compensation f^a = 0.

ŷ̇^a = M ỹ: a constant attack is estimated, a ramp leaves a constant offset (E settles, does not
converge). The gains are the common design's ``L`` and ``M``.
"""

from __future__ import annotations

from phalanx.core.method import AgentSystem, LocalModel, Method
from phalanx.core.methods.observer import observer_loop


class NoCompensation(Method):
    name = "no-compensation"
    summary = "the paper's observer and attack estimator without its compensation (f^a = 0)"

    def local_model(self, sys: AgentSystem) -> LocalModel:
        a = sys.agent
        return observer_loop(sys, a.L, estimator=[("ya_hat", a.M)])
