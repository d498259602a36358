"""``chi2``: the χ² test of the normalised innovation (Mehra & Peschon's residual test).

At every tick, g_k = ỹ_kᵀ Σ⁻¹ ỹ_k is χ²_p-distributed when ỹ_k ~ N(0, Σ) (no attack, noise only);
the detector alarms when g_k exceeds the χ²_p quantile of 1 − α, so that a tick alarms with
probability α, the configured false-alarm rate. It has no memory: an attack is detected as soon as
it moves a single innovation far enough, and an attack that keeps g_k in the noise is stealthy.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.special import chdtri

from phalanx.core.detector import Detector, DetectorStep, DetectorSystem


class Chi2Params(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    false_alarm_rate: float = Field(
        0.001, gt=0, lt=1, description="α: the probability that a tick without attack alarms (per follower)"
    )


class Chi2(Detector):
    name = "chi2"
    summary = "χ² test of ỹᵀΣ⁻¹ỹ against the χ²_p quantile of 1 − α (memoryless)"
    Params = Chi2Params
    state_size = 0

    def __init__(self, systems: Sequence[DetectorSystem]):
        super().__init__(systems)
        assert isinstance(self.params, Chi2Params)
        self._threshold = float(chdtri(self.p, self.params.false_alarm_rate))

    def threshold(self) -> float:
        return self._threshold

    @classmethod
    def nominal_rate(cls, params: BaseModel) -> float | None:
        assert isinstance(params, Chi2Params)
        return float(params.false_alarm_rate)

    def step(self, state: np.ndarray, y_tilde: np.ndarray) -> DetectorStep:
        g = self.normalised(y_tilde)
        return DetectorStep(state, g, g > self._threshold)
