"""``gilbert-elliott``: bursty loss. Each link is a two-state Markov chain (good, bad) that moves
first at every tick — good → bad with p_good_bad, bad → good with p_bad_good — and then loses the
state with ``p`` in the bad state and ``p_good`` in the good one. The chain starts good before tick
0; its stationary bad share is p_good_bad / (p_good_bad + p_bad_good) (tested).

Draws: index 0 of the link's stream moves the chain, index 1 decides the loss.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from phalanx.core.network import Impairment, Link, LinkEffect, gilbert_elliott_chain


class GilbertElliottParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    p_good_bad: float = Field(0.0, ge=0, le=1, description="good → bad transition probability per tick")
    p_bad_good: float = Field(1.0, ge=0, le=1, description="bad → good transition probability per tick")
    p: float = Field(1.0, ge=0, le=1, description="loss probability in the bad state")
    p_good: float = Field(0.0, ge=0, le=1, description="loss probability in the good state")


class GilbertElliott(Impairment):
    name = "gilbert-elliott"
    summary = "bursty loss: a good/bad Markov chain per link, loss p in the bad state (p_good in the good)"
    Params = GilbertElliottParams
    params: GilbertElliottParams

    def __init__(self, params: BaseModel, *, seed: int, stream: str, dt: float):
        super().__init__(params, seed=seed, stream=stream, dt=dt)
        self._chain: dict[Link, tuple[int, bool]] = {}  # per link: (next tick, bad before it)

    def inert(self) -> bool:
        q = self.params
        return q.p_good <= 0 and (q.p <= 0 or q.p_good_bad <= 0)

    def bad(self, link: Link, k0: int, k1: int) -> np.ndarray:
        """The chain's bad-state indicator at ticks [k0, k1) (from tick 0; the state before k0 is
        kept per link, so consecutive ranges cost only their own ticks)."""
        k_next, bad_before = self._chain.get(link, (0, False))
        if k0 < k_next:
            k_next, bad_before = 0, False
        q = self.params
        step = 1 << 16
        while k_next < k0:  # walk the chain up to k0 (a late start, or a command applied mid-run)
            k_to = min(k0, k_next + step)
            run = gilbert_elliott_chain(self.uniform(link, k_next, k_to), q.p_good_bad, q.p_bad_good, bad_before)
            k_next, bad_before = k_to, bool(run[-1])
        out = gilbert_elliott_chain(self.uniform(link, k0, k1), q.p_good_bad, q.p_bad_good, bad_before)
        if out.size:
            self._chain[link] = (k1, bool(out[-1]))
        return out

    def apply(self, link: Link, k0: int, k1: int, effect: LinkEffect) -> None:
        q = self.params
        bad = self.bad(link, k0, k1)
        u = self.uniform(link, k0, k1, index=1)
        effect.lost |= np.where(bad, u < q.p, u < q.p_good)
