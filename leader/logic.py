"""One leader, pure: the exosystem ẋ_k = A0 x_k sampled exactly (LeaderDynamics), and its message.

It steps :class:`phalanx.core.dynamics.LeaderExosystem`, the one the simulator uses, so a lockstep
run hears exactly the leader ``phalanx simulate`` computes; a restarted or late leader resumes at
any tick exactly: x_k(t) = expm(A0 t) x_k(0).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from phalanx.core import wire
from phalanx.core.dynamics import LeaderExosystem
from phalanx.core.scenario import Scenario


class LeaderLogic:
    """Leader ``ident`` of a scenario at tick k."""

    def __init__(self, sc: Scenario, dt: float, ident: int):
        self.ident = ident
        self.dt = dt
        self.A0 = np.array(sc.leader_dynamics.A0, float)
        self.exo = LeaderExosystem(self.A0, np.array(sc.leader_dynamics.C0, float), dt)
        self.x0 = np.array(sc.leaders[sc.leader_ids.index(ident)].x0, float)
        self.k = 0
        self.x = self.x0.copy()

    def advance(self) -> None:
        """x(k) -> x(k + 1)."""
        self.x = self.exo.step(self.x[None])[0]
        self.k += 1

    def jump(self, k: int) -> None:
        """Resume exactly at tick k (joined late, fell behind, restarted)."""
        self.k = k
        self.x = sla.expm(self.A0 * self.dt * k) @ self.x0

    def peek_next(self) -> np.ndarray:
        return self.exo.step(self.x[None])[0]

    def message(self, k: int | None = None, x: np.ndarray | None = None) -> bytes:
        k = self.k if k is None else k
        x = self.x if x is None else x
        y = self.exo.output(x[None])[0]
        return wire.encode_fields(wire.LeaderMsg, leader=self.ident, tick=k, t=k * self.dt, x=x.tolist(), y=y.tolist())
