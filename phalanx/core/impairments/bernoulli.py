"""``bernoulli``: every state on a link lost with probability p, independently per tick."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from phalanx.core.network import Impairment, Link, LinkEffect


class BernoulliParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    p: float = Field(0.0, ge=0, le=1, description="probability that a link loses the state of a tick")


class Bernoulli(Impairment):
    name = "bernoulli"
    summary = "each state lost with probability p, independently per link and tick"
    Params = BernoulliParams
    params: BernoulliParams

    def inert(self) -> bool:
        return self.params.p <= 0

    def apply(self, link: Link, k0: int, k1: int, effect: LinkEffect) -> None:
        effect.lost |= self.uniform(link, k0, k1) < self.params.p
