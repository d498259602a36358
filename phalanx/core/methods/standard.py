"""``standard``: a Luenberger observer with no attack estimate (the baseline an attack breaks).

ỹ = y^c − C x̂; the observer gain is the common design's ``L_std``. A ramp attack makes E grow
without bound.
"""

from __future__ import annotations

from phalanx.core.method import AgentSystem, LocalModel, Method
from phalanx.core.methods.observer import observer_loop


class Standard(Method):
    name = "standard"
    summary = "a plain Luenberger observer, no attack estimate"

    def local_model(self, sys: AgentSystem) -> LocalModel:
        return observer_loop(sys, sys.agent.L_std)
