"""The network emulator's rules, pure (no Zenoh, no clock): which links are up at a tick, what each
follower hears, and the per-link impairments.

A link j→i is *active* at tick k when the edge is in the topology in force — σ(t_k) from the
scenario's schedule (:func:`phalanx.core.schedule.build_schedule`), or a topology forced by command —
and, under a partition, j and i are in the same group. On top, each link may lose messages
(Bernoulli, or Gilbert–Elliott: a good state that delivers and a bad state that loses with
probability p) and delay them (a fixed delay plus a uniform jitter in [0, jitter]). Every draw
comes from one seeded ``np.random.Generator``, so a lockstep run is reproducible.

Time is in one unit the caller chooses: virtual seconds (tick·dt) in lockstep, wall seconds since
the epoch in realtime. A source's states are kept with their stamps; a link with delay D delivers
the newest state stamped at or before now − D.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phalanx.core.errors import PhalanxError
from phalanx.core.wire import CommandReply, NetemCommand

EPS_T = 1e-9


class NetemError(PhalanxError):
    """A command netem cannot apply (names the offending topology, edge or agent)."""


@dataclass
class LinkModel:
    """Impairments of one link (or the default of every link)."""

    model: str = "bernoulli"
    p: float = 0.0
    p_good_bad: float = 0.0
    p_bad_good: float = 1.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    bad: bool = False

    def lost(self, rng: np.random.Generator) -> bool:
        if self.model == "gilbert":
            # transition first, then lose with p in the bad state
            if self.bad:
                if rng.random() < self.p_bad_good:
                    self.bad = False
            elif rng.random() < self.p_good_bad:
                self.bad = True
            return self.bad and rng.random() < self.p
        return self.p > 0 and rng.random() < self.p

    def delay_s(self, rng: np.random.Generator) -> float:
        d = self.delay_ms
        if self.jitter_ms > 0:
            d += rng.uniform(0.0, self.jitter_ms)
        return d * 1e-3

    def impaired(self) -> bool:
        return self.p > 0 or self.delay_ms > 0 or self.jitter_ms > 0

    def describe(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "p": self.p,
            "p_good_bad": self.p_good_bad,
            "p_bad_good": self.p_bad_good,
            "delay_ms": self.delay_ms,
            "jitter_ms": self.jitter_ms,
        }


@dataclass
class History:
    """The recent states of one source, with their stamps (oldest first)."""

    maxlen: int = 4096
    items: deque = field(default_factory=deque)

    def add(self, stamp: float, state: list[float]) -> None:
        if self.items and stamp < self.items[-1][0]:
            return  # out of order: keep the newest
        self.items.append((stamp, state))
        while len(self.items) > self.maxlen:
            self.items.popleft()

    def at_or_before(self, stamp: float) -> tuple[float, list[float]] | None:
        for s, v in reversed(self.items):
            if s <= stamp + EPS_T:
                return s, v
        return None

    def prune(self, before: float) -> None:
        # keep at least the newest state at or before `before`
        while len(self.items) >= 2 and self.items[1][0] <= before:
            self.items.popleft()


class NetemLogic:
    """Which links are up and what gets through.

    Parameters
    ----------
    scenario
        The scenario (its topologies' edges, follower and leader ids).
    schedule
        The :class:`phalanx.core.schedule.TickSchedule` of σ.
    rng
        Draws of loss and jitter.
    """

    def __init__(self, scenario, schedule, rng: np.random.Generator):
        self.sc = scenario
        self.schedule = schedule
        self.rng = rng
        self.followers = list(scenario.follower_ids)
        self.leaders = set(scenario.leader_ids)
        self.nodes = set(self.followers) | self.leaders
        self.forced: str | None = None
        self.groups: list[set[int]] | None = None
        self.default_link = LinkModel()
        self.links: dict[tuple[int, int], LinkModel] = {}
        self._defaults: dict[tuple[int, int], LinkModel] = {}
        self.delivered: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.history: dict[int, History] = {}
        self._edges_cache: dict[str, list[tuple[int, int, float]]] = {}

    # ---- topology ------------------------------------------------------------------------------
    def topology_name(self, tick: int) -> str:
        return self.forced if self.forced is not None else self.schedule.topology_at(tick)

    @property
    def mode(self) -> str:
        if self.groups is not None:
            return "partition"
        return "forced" if self.forced is not None else "schedule"

    def graph_edges(self, name: str) -> list[tuple[int, int, float]]:
        hit = self._edges_cache.get(name)
        if hit is None:
            hit = []
            for e in self.sc.topologies[name].edges:
                hit.append((int(e[0]), int(e[1]), float(e[2]) if len(e) == 3 else 1.0))
            self._edges_cache[name] = hit
        return hit

    def active_edges(self, tick: int) -> tuple[str, list[tuple[int, int, float]]]:
        name = self.topology_name(tick)
        edges = self.graph_edges(name)
        if self.groups is not None:
            edges = [e for e in edges if self._same_group(e[0], e[1])]
        return name, edges

    def _same_group(self, j: int, i: int) -> bool:
        assert self.groups is not None
        gj = next((n for n, g in enumerate(self.groups) if j in g), -1)
        gi = next((n for n, g in enumerate(self.groups) if i in g), -1)
        return gj == gi

    def link(self, j: int, i: int) -> LinkModel:
        """The link's model; a link under the default gets its own copy (its own G-E state)."""
        lm = self.links.get((j, i))
        if lm is None:
            lm = self._defaults.get((j, i))
            if lm is None:
                lm = self._defaults[(j, i)] = LinkModel(**{**self.default_link.__dict__})
        return lm

    # ---- data ----------------------------------------------------------------------------------
    def observe(self, src: int, stamp: float, state: list[float]) -> None:
        h = self.history.get(src)
        if h is None:
            h = self.history[src] = History()
        h.add(stamp, state)

    def forget(self, src: int) -> None:
        """A source is gone (its liveliness token disappeared): its links deliver nothing."""
        self.history.pop(src, None)

    def deliver(
        self, tick: int, now: float, *, max_age: float | None = None
    ) -> tuple[str, list[tuple[int, int, float]], dict[int, list[dict[str, Any]]]]:
        """(topology, active edges, inputs per follower) at ``now`` for tick ``tick``.

        A link delivers the newest state of its source stamped at or before now − delay, unless
        that state is more than ``max_age`` older than now − delay (a dead or silent source; in
        lockstep just under one tick, so only the state of the tick itself goes through), or the
        link loses it.
        """
        name, edges = self.active_edges(tick)
        out: dict[int, list[dict[str, Any]]] = {i: [] for i in self.followers}
        for j, i, w in edges:
            ek = f"{j}->{i}"
            lm = self.link(j, i)
            h = self.history.get(j)
            got = None
            if h is not None:
                target = now - lm.delay_s(self.rng) if lm.impaired() else now
                got = h.at_or_before(target)
                if got is not None and max_age is not None and target - got[0] > max_age + EPS_T:
                    got = None
            if got is None or (lm.impaired() and lm.lost(self.rng)):
                self.dropped[ek] = self.dropped.get(ek, 0) + 1
                continue
            self.delivered[ek] = self.delivered.get(ek, 0) + 1
            out[i].append({"src": j, "weight": w, "state": got[1], "leader": j in self.leaders})
        return name, edges, out

    def prune(self, now: float, horizon: float) -> None:
        for h in self.history.values():
            h.prune(now - horizon)

    # ---- commands ------------------------------------------------------------------------------
    def command(self, cmd: NetemCommand) -> CommandReply:
        try:
            data = self._apply(cmd)
        except NetemError as err:
            return CommandReply(ok=False, error=str(err))
        return CommandReply(ok=True, data=data)

    def state(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "forced": self.forced,
            "groups": [sorted(g) for g in self.groups] if self.groups is not None else None,
            "default_link": self.default_link.describe(),
            "links": {f"{j}->{i}": lm.describe() for (j, i), lm in sorted(self.links.items())},
            "delivered": dict(self.delivered),
            "dropped": dict(self.dropped),
        }

    def loss_map(self) -> dict[str, float]:
        out = {f"{j}->{i}": lm.p for (j, i), lm in self.links.items() if lm.p > 0}
        if self.default_link.p > 0:
            out["*"] = self.default_link.p
        return out

    def _apply(self, cmd: NetemCommand) -> dict[str, Any]:
        op = cmd.op
        if op == "topology":
            if not cmd.name:
                raise NetemError("topology: give a name")
            if cmd.name not in self.sc.topologies:
                raise NetemError(f"topology: unknown topology '{cmd.name}' (known: {', '.join(self.sc.topologies)})")
            self.forced = cmd.name
        elif op == "resume":
            self.forced = None
        elif op == "partition":
            if not cmd.groups:
                raise NetemError("partition: give groups, e.g. [[0, 1, 2], [3, 4, 5, 6]]")
            seen: set[int] = set()
            for g in cmd.groups:
                for a in g:
                    if a not in self.nodes:
                        raise NetemError(f"partition: agent {a} is not in the scenario")
                    if a in seen:
                        raise NetemError(f"partition: agent {a} is in two groups")
                    seen.add(a)
            self.groups = [set(g) for g in cmd.groups]
        elif op == "heal":
            self.groups = None
            self.links.clear()
            self._defaults.clear()
            self.default_link = LinkModel()
        elif op == "loss":
            if cmd.edges is None:
                raise NetemError("loss: give edges ('all' or [[j, i], ...])")
            lm = LinkModel(
                model=cmd.model,
                p=cmd.p if cmd.p is not None else (1.0 if cmd.model == "gilbert" else 0.0),
                p_good_bad=cmd.p_good_bad if cmd.p_good_bad is not None else 0.0,
                p_bad_good=cmd.p_bad_good if cmd.p_bad_good is not None else 1.0,
                delay_ms=cmd.delay_ms or 0.0,
                jitter_ms=cmd.jitter_ms or 0.0,
            )
            if cmd.edges == "all":
                self.default_link = lm
                self.links.clear()
                self._defaults.clear()
            else:
                for e in cmd.edges:
                    if len(e) != 2:
                        raise NetemError(f"loss: edge {e} must be [from, to]")
                    j, i = int(e[0]), int(e[1])
                    for a in (j, i):
                        if a not in self.nodes:
                            raise NetemError(f"loss: edge {j}->{i}: agent {a} is not in the scenario")
                    if i in self.leaders:
                        raise NetemError(f"loss: edge {j}->{i}: leaders have no incoming links")
                for e in cmd.edges:
                    self.links[(int(e[0]), int(e[1]))] = LinkModel(**{**lm.__dict__})
        elif op == "state":
            pass
        return self.state()
