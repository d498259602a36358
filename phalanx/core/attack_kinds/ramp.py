"""``ramp``: y^a(τ) = offset + slope τ, the paper's attack (Case 1: slope (0.1 i, 0.2 i))."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from phalanx.core.attack import AttackParams, Exosystem, OutputVector, Signal


class RampParams(AttackParams):
    slope: OutputVector = Field(description="dy^a/dt per output", examples=[[0.1, 0.2]])
    offset: OutputVector | None = Field(None, description="y^a at the start (default 0)")


class Ramp(Signal):
    name = "ramp"
    summary = "y^a = offset + slope τ (the paper's attack)"
    Params = RampParams

    def value(self, tau: np.ndarray) -> np.ndarray:
        s = self.params
        assert isinstance(s, RampParams)
        off = np.array(s.offset) if s.offset is not None else 0.0
        out: np.ndarray = off + np.array(s.slope) * np.asarray(tau, float)[..., None]
        return out

    def exosystem(self, dt: float, tau0: float) -> Exosystem:
        """g = [offset + slope τ, slope]."""
        s = self.params
        assert isinstance(s, RampParams)
        p = self.p
        eye = np.eye(p)
        off = np.asarray(s.offset, float) if s.offset is not None else np.zeros(p)
        slope = np.asarray(s.slope, float)
        Phi = np.block([[eye, dt * eye], [np.zeros((p, p)), eye]])
        return Exosystem(Phi, np.hstack([eye, np.zeros((p, p))]), np.concatenate([off + slope * tau0, slope]))
