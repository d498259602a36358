"""``bias``: a constant injection, y^a(τ) = value."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from phalanx.core.attack import AttackParams, Exosystem, OutputVector, Signal


class BiasParams(AttackParams):
    value: OutputVector = Field(description="the constant y^a", examples=[[1.0, -1.0]])


class Bias(Signal):
    name = "bias"
    summary = "y^a = value (a constant)"
    Params = BiasParams

    def value(self, tau: np.ndarray) -> np.ndarray:
        s = self.params
        assert isinstance(s, BiasParams)
        return np.broadcast_to(np.array(s.value), np.shape(tau) + (self.p,)).copy()

    def exosystem(self, dt: float, tau0: float) -> Exosystem:
        s = self.params
        assert isinstance(s, BiasParams)
        eye = np.eye(self.p)
        return Exosystem(eye.copy(), eye.copy(), np.asarray(s.value, float).copy())
