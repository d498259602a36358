"""Methods that are wrong in one way each (named ``tests.components.broken:Name`` in a scenario)."""

from __future__ import annotations

import numpy as np

from phalanx.core.method import AgentSystem, LocalModel, LoopBuilder, Method


class NoZeta(Method):
    """Forgets the leader estimate's block."""

    name = "no-zeta"

    def local_model(self, sys: AgentSystem) -> LocalModel:
        b = LoopBuilder(sys, [("x", sys.n), ("h", sys.nh)])
        return b.build()


class WrongJ(Method):
    """Declares an injection J with one column too few."""

    name = "wrong-j"

    def local_model(self, sys: AgentSystem) -> LocalModel:
        b = LoopBuilder(sys, [("x", sys.n), ("zeta", sys.r), ("h", sys.nh)])
        b.leader_estimator()
        m = b.build()
        return LocalModel(**{**m.__dict__, "J": np.zeros((m.nz, sys.p - 1))})


class NonlinearOnly(Method):
    """A nonlinear method with no linear part: it runs, but cannot be certified."""

    name = "nonlinear-only"
    linear = False

    def local_model(self, sys: AgentSystem) -> LocalModel:
        b = LoopBuilder(sys, [("x", sys.n), ("zeta", sys.r), ("h", sys.nh)])
        b.plant({})
        b.leader_estimator()
        b.formation()
        b.initial("x", sys.follower.x0)
        return b.build()

    def nonlinear(self, batch):  # noqa: ANN001, ANN201
        def g(t, z, y_tilde):  # noqa: ANN001, ANN202
            return np.zeros_like(z)

        return g


class NotAMethod:
    """Not derived from Method."""
