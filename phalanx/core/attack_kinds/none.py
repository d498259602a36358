"""``none``: no injection (y^a = 0): a placeholder a sweep can switch on."""

from __future__ import annotations

import numpy as np

from phalanx.core.attack import Exosystem, Signal


class NoAttack(Signal):
    name = "none"
    summary = "y^a = 0"
    in_form = False

    def exosystem(self, dt: float, tau0: float) -> Exosystem:
        return Exosystem(np.zeros((0, 0)), np.zeros((self.p, 0)), np.zeros(0))
