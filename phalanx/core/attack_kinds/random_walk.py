"""``random_walk``: a walk with a bounded rate, y^a(τ) = ∫ r(s) ds with r piecewise constant.

The rate is redrawn every ``hold_s``: r_j on [h·hold, (h+1)·hold) is uniform in
[−max_rate_j, max_rate_j], drawn by :func:`phalanx.core.draws.uniform` as a pure function of
(seed, ``attack/random_walk``, h, j) — the same numbers in ``phalanx simulate`` and in the adversary
process, whoever evaluates which instant first. Unbounded over time, |dy^a/dt| <= max_rate: outside
the internal model's class (a bounded second derivative only between the switches). No linear
exosystem generates it: the simulator steps it tick by tick.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from phalanx.core import draws
from phalanx.core.attack import AttackParams, OutputVector, Signal
from phalanx.core.errors import ScenarioError

STREAM = "attack/random_walk"
MIN_HOLD_S = 1e-3


class RandomWalkParams(AttackParams):
    max_rate: OutputVector = Field(
        description="bound on |dy/dt| per output (each >= 0)",
        examples=[[0.5, 0.5]],
        json_schema_extra={"items": {"type": "number", "minimum": 0}},  # (check() enforces it)
    )
    # at least 1 ms: a redraw faster than the fastest tick (1 kHz) is below the run's resolution, and
    # the walk's table grows as t / hold_s (hold_s 6e-306 from a REST client killed the adversary)
    hold_s: float = Field(0.5, ge=MIN_HOLD_S, description="the rate is redrawn every hold_s (>= 1 ms)")
    seed: int = 0


class RandomWalk(Signal):
    name = "random_walk"
    summary = "a walk whose rate, redrawn every hold_s, is uniform in ±max_rate"
    Params = RandomWalkParams

    def __init__(self, params: RandomWalkParams, p: int):
        super().__init__(params, p)
        self._rates = np.zeros((0, p))
        self._cum = np.zeros((1, p))

    def check(self) -> None:
        s = self.params
        assert isinstance(s, RandomWalkParams)
        if any(v < 0 for v in s.max_rate):
            raise ScenarioError("max_rate", "must be >= 0")

    def _grow(self, need: int) -> None:
        s = self.params
        assert isinstance(s, RandomWalkParams)
        n = max(need, 2 * self._rates.shape[0], 64)
        u = draws.uniform(s.seed, STREAM, np.arange(n)[:, None], np.arange(self.p)[None, :])
        self._rates = (2.0 * u - 1.0) * np.array(s.max_rate)
        self._cum = np.vstack([np.zeros((1, self.p)), np.cumsum(self._rates * s.hold_s, axis=0)])

    def value(self, tau: np.ndarray) -> np.ndarray:
        s = self.params
        assert isinstance(s, RandomWalkParams)
        tau = np.asarray(tau, float)
        hold = s.hold_s
        need = int(np.max(tau, initial=0.0) // hold) + 2
        if self._rates.shape[0] < need:
            self._grow(need)
        idx = np.floor(tau / hold).astype(int)
        walk: np.ndarray = self._cum[idx] + self._rates[idx] * (tau - idx * hold)[..., None]
        return walk
