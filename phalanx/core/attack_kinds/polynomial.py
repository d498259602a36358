"""``polynomial``: y^a(τ) = c0 + c1 τ + c2 τ² + ... (the attack class of the internal model)."""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from phalanx.core.attack import AttackParams, Exosystem, OutputVectors, Signal


class PolynomialParams(AttackParams):
    coefficients: OutputVectors = Field(
        description="c0, c1, c2, ...: y = c0 + c1 t + c2 t^2 ...", examples=[[[0.0, 0.0], [0.1, 0.1]]]
    )


class Polynomial(Signal):
    name = "polynomial"
    summary = "y^a = c0 + c1 τ + c2 τ² + ..."
    Params = PolynomialParams

    def value(self, tau: np.ndarray) -> np.ndarray:
        s = self.params
        assert isinstance(s, PolynomialParams)
        tau = np.asarray(tau, float)
        t = tau[..., None]
        out = np.zeros(tau.shape + (self.p,))
        for c in reversed(s.coefficients):  # Horner
            out = out * t + np.array(c)
        return out

    def exosystem(self, dt: float, tau0: float) -> Exosystem:
        """Of degree D: g = [b_0..b_D], b_m(τ) = Σ_{j>=m} C(j, m) c_j τ^{j−m} (the Taylor
        coefficients at τ), shifted by the Pascal matrix of dt."""
        s = self.params
        assert isinstance(s, PolynomialParams)
        p = self.p
        eye = np.eye(p)
        coef = [np.asarray(cf, float) for cf in s.coefficients]
        D = len(coef) - 1
        Phi = np.zeros(((D + 1) * p, (D + 1) * p))
        g0 = np.zeros((D + 1) * p)
        for m in range(D + 1):
            g0[m * p : (m + 1) * p] = sum(math.comb(j, m) * coef[j] * tau0 ** (j - m) for j in range(m, D + 1))
            for j in range(m, D + 1):
                Phi[m * p : (m + 1) * p, j * p : (j + 1) * p] = math.comb(j, m) * dt ** (j - m) * eye
        R = np.zeros((p, (D + 1) * p))
        R[:, :p] = eye
        return Exosystem(Phi, R, g0)
