"""Sensor noise: what a follower's sensor adds to y_i(t_k), the same in every process.

A scenario's ``sensor_noise`` gives each follower i a covariance R_i (``std``: R = diag(std²), or
``R``; per follower under ``agents``). At tick k the sensor reads

    y_i(t_k) + v_ik,   v_ik = L_i n_ik,   L_i L_iᵀ = R_i,   n_ik = draws.normal(seed, "noise/<i>", k, p)

so v_ik is a pure function of (seed, i, k) (:mod:`phalanx.core.draws`): ``phalanx simulate``
draws a whole run at once, an agent process one tick at a time when it publishes its sensor
message, and both add the same numbers. The noise is per sample (its standard deviation does not
scale with dt); ``seed`` defaults to the scenario's.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from phalanx.core import draws
from phalanx.core.scenario import NoiseLevel, Scenario


def stream(agent: int) -> str:
    """The draws' stream of follower ``agent``'s sensor noise."""
    return f"noise/{int(agent)}"


def _covariance(level: NoiseLevel, p: int) -> np.ndarray:
    if level.R is not None:
        R = np.array(level.R, float)
        sym: np.ndarray = 0.5 * (R + R.T)
        return sym
    if level.std is not None:
        return np.diag(np.asarray(level.std, float) ** 2)
    return np.zeros((p, p))


def _factor(R: np.ndarray) -> np.ndarray:
    """L with L Lᵀ = R (a diagonal R: its square roots, so zero entries stay exactly zero)."""
    if np.count_nonzero(R - np.diag(np.diag(R))) == 0:
        return np.diag(np.sqrt(np.diag(R)))
    return np.linalg.cholesky(R)


@dataclass(frozen=True)
class SensorNoise:
    """Every follower's noise covariance R_i and factor L_i, and the draws' seed."""

    seed: int
    p: int
    R: Mapping[int, np.ndarray]
    L: Mapping[int, np.ndarray]

    @classmethod
    def of(cls, sc: Scenario) -> SensorNoise | None:
        """The scenario's sensor noise (None when it has none)."""
        sn = sc.sensor_noise
        if sn is None:
            return None
        p = len(sc.leader_dynamics.C0)
        R = {i: _covariance(sn.agents.get(i, sn), p) for i in sc.follower_ids}
        return cls(int(sn.seed if sn.seed is not None else sc.seed), p, R, {i: _factor(r) for i, r in R.items()})

    def covariance(self, agent: int) -> np.ndarray:
        return np.asarray(self.R[agent])

    def draw(self, agent: int, ticks: ArrayLike) -> np.ndarray:
        """v_ik for each tick, shape ``ticks.shape + (p,)``."""
        n = draws.normal(self.seed, stream(agent), ticks, self.p)
        L = np.asarray(self.L[agent])
        v: np.ndarray = (n[..., None, :] * L).sum(axis=-1)
        return v

    def at(self, agent: int, tick: int) -> np.ndarray:
        """v_ik of one tick, (p,): the numbers :meth:`draw` gives for that tick."""
        v: np.ndarray = self.draw(agent, np.array([int(tick)]))[0]
        return v
