"""``cusum``: Page's cumulative sum on the normalised innovation.

With g_k = ỹ_kᵀ Σ⁻¹ ỹ_k (χ²_p without attack: mean p, standard deviation √(2p)),

    S_k = max(0, S_{k−1} + g_k − b),   alarm when S_k > h (then S_k restarts from 0)

The drift b (default p + √(2p), one standard deviation above the mean) makes S drift down without
attack; the threshold h sets the false-alarm rate (for p = 2 and the default b, h = 20 alarms on
about 4e-5 of the ticks). Unlike χ² it accumulates: a small persistent bias that never moves one
innovation past a χ² threshold adds up until it crosses h.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from phalanx.core.detector import Detector, DetectorStep, DetectorSystem


class CusumParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    drift: float | None = Field(None, gt=0, description="b, subtracted at every tick (default p + sqrt(2p))")
    threshold: float = Field(20.0, gt=0, description="h: alarm when the sum exceeds it")
    reset: bool = Field(True, description="restart the sum from 0 after an alarm")


class Cusum(Detector):
    name = "cusum"
    summary = "CUSUM S = max(0, S + ỹᵀΣ⁻¹ỹ − b), alarm when S > h (accumulates small biases)"
    Params = CusumParams
    state_size = 1

    def __init__(self, systems: Sequence[DetectorSystem]):
        super().__init__(systems)
        prm = self.params
        assert isinstance(prm, CusumParams)
        self.drift = float(prm.drift) if prm.drift is not None else self.p + math.sqrt(2.0 * self.p)
        self.h = float(prm.threshold)
        self.reset = bool(prm.reset)

    def threshold(self) -> float:
        return self.h

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "drift": self.drift}

    def step(self, state: np.ndarray, y_tilde: np.ndarray) -> DetectorStep:
        S = np.maximum(0.0, state[:, 0] + self.normalised(y_tilde) - self.drift)
        alarm = S > self.h
        stat = S.copy()
        if self.reset:
            S = np.where(alarm, 0.0, S)
        return DetectorStep(S[:, None], stat, alarm)
