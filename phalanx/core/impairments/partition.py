"""``partition``: the swarm split into groups; a link between two groups is cut (not in the graph)
while the partition is in force, ``start_s <= t < stop_s``. An id in no group is in the group of
all unlisted ids (netem's ``partition`` command has the same rule)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from phalanx.core.network import Impairment, ImpairmentError, Link, LinkEffect, Nodes


class PartitionParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    groups: list[list[int]] = Field(description="groups of agent ids (followers and leaders)")
    start_s: float = Field(0.0, ge=0, description="in force from this time on")
    stop_s: float | None = Field(None, description="until this time (default: the end of the run)")


class Partition(Impairment):
    name = "partition"
    summary = "groups whose cross links are cut while in force (start_s <= t < stop_s)"
    Params = PartitionParams
    params: PartitionParams

    def inert(self) -> bool:
        return not self.params.groups

    def group(self, node: int) -> int:
        return next((n for n, g in enumerate(self.params.groups) if node in g), -1)

    def check(self, nodes: Nodes) -> None:
        q = self.params
        if not q.groups:
            raise ImpairmentError("groups", "give at least one group")
        seen: dict[int, int] = {}
        for g, members in enumerate(q.groups):
            if not members:
                raise ImpairmentError(f"groups[{g}]", "is empty")
            for k, a in enumerate(members):
                if a not in nodes.all:
                    raise ImpairmentError(f"groups[{g}][{k}]", f"agent {a} is not in the scenario")
                if a in seen:
                    raise ImpairmentError(f"groups[{g}][{k}]", f"agent {a} is already in group {seen[a]}")
                seen[a] = g
        if q.stop_s is not None and q.stop_s <= q.start_s:
            raise ImpairmentError("stop_s", f"must be after start_s = {q.start_s}")

    def apply(self, link: Link, k0: int, k1: int, effect: LinkEffect) -> None:
        q = self.params
        if self.group(link[0]) != self.group(link[1]):
            effect.cut |= self.in_force(k0, k1, q.start_s, q.stop_s)
