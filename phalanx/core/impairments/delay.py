"""``delay``: a state delivered ``ticks`` late, plus a jitter of 0..``jitter_ticks`` more ticks,
uniform and drawn per link and tick. A lockstep run has no wall clock: delays are whole ticks of
the run's dt (netem's ``delay_ms`` commands are rounded up to ticks the same way). A delivery at
tick k carries the state stamped k − delay; before tick ``delay`` there is none (the link counts
as dropped).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from phalanx.core.network import Impairment, Link, LinkEffect


class DelayParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    ticks: int = Field(0, ge=0, description="fixed delay, ticks")
    jitter_ticks: int = Field(0, ge=0, description="extra delay drawn uniformly from 0..jitter_ticks per tick")


class Delay(Impairment):
    name = "delay"
    summary = "a fixed delay plus a uniform jitter, in whole ticks"
    Params = DelayParams
    params: DelayParams

    def inert(self) -> bool:
        return self.params.ticks == 0 and self.params.jitter_ticks == 0

    def max_delay_ticks(self) -> int:
        return self.params.ticks + self.params.jitter_ticks

    def apply(self, link: Link, k0: int, k1: int, effect: LinkEffect) -> None:
        q = self.params
        effect.delay += q.ticks
        if q.jitter_ticks:
            u = self.uniform(link, k0, k1)
            effect.delay += np.minimum(np.floor(u * (q.jitter_ticks + 1)).astype(np.int64), q.jitter_ticks)
