"""``sine``: y^a(τ) = amplitude ⊙ sin(2π f τ + phase)."""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from phalanx.core.attack import AttackParams, Exosystem, OutputVector, Signal


class SineParams(AttackParams):
    amplitude: OutputVector = Field(description="per output", examples=[[1.0, 1.0]])
    frequency_hz: float = Field(gt=0, examples=[0.5])
    phase: OutputVector | None = Field(None, description="per output, radians (default 0)")


class Sine(Signal):
    name = "sine"
    summary = "y^a = amplitude ⊙ sin(2π f τ + phase)"
    Params = SineParams

    def value(self, tau: np.ndarray) -> np.ndarray:
        s = self.params
        assert isinstance(s, SineParams)
        ph = np.array(s.phase) if s.phase is not None else 0.0
        out: np.ndarray = np.array(s.amplitude) * np.sin(
            2 * np.pi * s.frequency_hz * np.asarray(tau, float)[..., None] + ph
        )
        return out

    def exosystem(self, dt: float, tau0: float) -> Exosystem:
        """g = A ⊙ [sin(ωτ + φ), cos(ωτ + φ)], rotated by ω dt per tick."""
        s = self.params
        assert isinstance(s, SineParams)
        p = self.p
        eye = np.eye(p)
        w = 2 * math.pi * s.frequency_hz
        ph = np.asarray(s.phase, float) if s.phase is not None else np.zeros(p)
        amp = np.asarray(s.amplitude, float)
        c, sn = math.cos(w * dt), math.sin(w * dt)
        Phi = np.block([[c * eye, sn * eye], [-sn * eye, c * eye]])
        g0 = np.concatenate([amp * np.sin(w * tau0 + ph), amp * np.cos(w * tau0 + ph)])
        return Exosystem(Phi, np.hstack([eye, np.zeros((p, p))]), g0)
