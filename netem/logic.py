"""The network emulator's rules, pure (no Zenoh, no clock): which links are up at a tick, what each
follower hears, and netem's run-time commands on top of the scenario's impairments.

A link j→i is *active* at tick k when the edge is in the topology in force — σ(t_k) from the
scenario's schedule (:func:`phalanx.core.schedule.build_schedule`), or a topology forced by command —
and it is not cut by a partition (a command's groups, or a partition of the scenario's
``network.partitions`` in force). What the network does to an active link — loss (Bernoulli or
Gilbert–Elliott), delay and jitter in whole ticks — is the core's
(:mod:`phalanx.core.network`, the components of :mod:`phalanx.core.impairments`): the very
functions ``phalanx simulate`` runs, every draw a pure function of (seed, link, tick), so a lockstep
swarm and the simulator give the same run. A ``loss`` command replaces the scenario's ``loss`` and
``delay`` on the links it names (or on all of them) with the same components (its ``delay_ms`` and
``jitter_ms`` rounded up to ticks); ``heal`` removes what commands set (the scenario's network
stays).

Time is in one unit the caller chooses: virtual seconds (tick·dt) in lockstep, wall seconds since
the epoch in realtime. A source's states are kept with their stamps; a link delayed by d ticks
delivers the newest state stamped at or before now − d·dt.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phalanx.core.errors import PhalanxError
from phalanx.core.network import (
    DelaySpec,
    Link,
    LinkEffect,
    LossSpec,
    NetworkModel,
    bind,
    build_network,
)
from phalanx.core.wire import CommandReply, NetemCommand

EPS_T = 1e-9
WINDOW = 512  # ticks of a link's effect computed at once (a pure function of the tick: cached)


class NetemError(PhalanxError):
    """A command netem cannot apply (names the offending topology, edge or agent)."""


@dataclass
class LinkModel:
    """A ``loss`` command's impairments of one link (or of every link), as the command gives them."""

    model: str = "bernoulli"
    p: float = 0.0
    p_good_bad: float = 0.0
    p_bad_good: float = 1.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    _net: NetworkModel | None = field(default=None, repr=False, compare=False)

    def impaired(self) -> bool:
        return self.p > 0 or self.delay_ms > 0 or self.jitter_ms > 0

    def network(self, *, seed: int, dt: float) -> NetworkModel:
        """The core's components for it: loss in the ``loss`` slot, delay in the ``delay`` slot (the
        scenario's streams: a command gives the draws the same entry in the scenario gives)."""
        if self._net is None:
            if self.model == "gilbert":
                loss = LossSpec.model_validate(
                    {
                        "model": "gilbert-elliott",
                        "p": self.p,
                        "p_good_bad": self.p_good_bad,
                        "p_bad_good": self.p_bad_good,
                    }
                )
            else:
                loss = LossSpec.model_validate({"model": "bernoulli", "p": self.p})
            ticks = [max(0, int(math.ceil(ms * 1e-3 / dt - 1e-9))) for ms in (self.delay_ms, self.jitter_ms)]
            delay = DelaySpec.model_validate({"ticks": ticks[0], "jitter_ticks": ticks[1]})
            self._net = NetworkModel([bind("loss", loss, seed=seed, dt=dt), bind("delay", delay, seed=seed, dt=dt)])
        return self._net

    def copy(self) -> LinkModel:
        return LinkModel(self.model, self.p, self.p_good_bad, self.p_bad_good, self.delay_ms, self.jitter_ms)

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


@dataclass(frozen=True)
class _Window:
    """Every edge's (cut, lost, delay) of one topology over ticks k0 .. k0 + W − 1 (rows: edges)."""

    k0: int
    edges: list[tuple[int, int, float]]
    cut: np.ndarray
    lost: np.ndarray
    delay: np.ndarray


class NetemLogic:
    """Which links are up and what gets through.

    Parameters
    ----------
    scenario
        The scenario (its topologies' edges, follower and leader ids, its ``network``).
    schedule
        The :class:`phalanx.core.schedule.TickSchedule` of σ.
    seed
        The seed of every draw (default: the scenario's ``seed``, as ``phalanx simulate``); a
        ``np.random.Generator`` is taken as one integer drawn from it.
    dt
        The run's tick (default: the scenario's): delays are whole ticks of it.
    """

    def __init__(
        self,
        scenario,
        schedule,
        seed: int | np.random.Generator | None = None,
        *,
        dt: float | None = None,
    ):
        self.sc = scenario
        self.schedule = schedule
        if isinstance(seed, np.random.Generator):
            seed = int(seed.integers(0, 2**63))
        self.seed = int(scenario.seed if seed is None else seed)
        self.dt = float(dt if dt is not None else scenario.timing.dt)
        self.followers = list(scenario.follower_ids)
        self.leaders = set(scenario.leader_ids)
        self.nodes = set(self.followers) | self.leaders
        self.network = build_network(scenario.network, seed=self.seed, dt=self.dt)
        self.forced: str | None = None
        self.groups: list[set[int]] | None = None
        self.command_link: LinkModel | None = None  # a loss command on every link
        self.links: dict[tuple[int, int], LinkModel] = {}  # loss commands per link
        self.delivered: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.history: dict[int, History] = {}
        self._edges_cache: dict[str, list[tuple[int, int, float]]] = {}
        self._windows: dict[str, _Window] = {}
        self._edge_keys: dict[tuple[int, int], str] = {}
        self._cut = False

    @property
    def default_link(self) -> LinkModel:
        """What a ``loss`` command on every link set (no impairment when none did)."""
        return self.command_link if self.command_link is not None else LinkModel()

    # ---- topology ------------------------------------------------------------------------------
    def topology_name(self, tick: int) -> str:
        return self.forced if self.forced is not None else self.schedule.topology_at(tick)

    @property
    def mode(self) -> str:
        if self.groups is not None or self._cut:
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
        """The topology in force and its links that are not cut (a command's partition, or one of
        the scenario's in force at ``tick``)."""
        name, edges, cut, _lost, _delay = self._decisions(tick)
        return name, [e for e, c in zip(edges, cut, strict=True) if not c]

    def _same_group(self, j: int, i: int) -> bool:
        assert self.groups is not None
        gj = next((n for n, g in enumerate(self.groups) if j in g), -1)
        gi = next((n for n, g in enumerate(self.groups) if i in g), -1)
        return gj == gi

    def effect(self, j: int, i: int, tick: int) -> tuple[bool, bool, int]:
        """(cut, lost, delay in ticks) of link j→i at ``tick``: the scenario's impairments, with a
        loss command's in place of its ``loss`` and ``delay`` on the links the command names."""
        return self._effect((j, i), tick, tick + 1).at(tick)

    def _decisions(self, tick: int) -> tuple[str, list[tuple[int, int, float]], list[bool], list[bool], list[int]]:
        """(topology, its edges, and per edge: cut, lost, delay) at ``tick``, taken from a window of
        every edge's effects over WINDOW ticks computed at once (the effects are a pure function of
        the tick: the window is thrown away only when a command changes the rules)."""
        name = self.topology_name(tick)
        win = self._windows.get(name)
        if win is None or not (win.k0 <= tick < win.k0 + win.cut.shape[1]):
            win = self._windows[name] = self._window(name, tick, tick + WINDOW)
        m = tick - win.k0
        cut = win.cut[:, m].tolist()
        self._cut = any(cut)
        return name, win.edges, cut, win.lost[:, m].tolist(), win.delay[:, m].tolist()

    def _window(self, name: str, k0: int, k1: int) -> _Window:
        edges = self.graph_edges(name)
        n = max(0, k1 - k0)
        cut = np.zeros((len(edges), n), bool)
        lost = np.zeros((len(edges), n), bool)
        delay = np.zeros((len(edges), n), np.int64)
        for r, (j, i, _w) in enumerate(edges):
            eff = self._effect((j, i), k0, k1)
            cut[r], lost[r], delay[r] = eff.cut, eff.lost, eff.delay
            if self.groups is not None and not self._same_group(j, i):
                cut[r] = True
        return _Window(k0, edges, cut, lost, delay)

    def _effect(self, link: Link, k0: int, k1: int) -> LinkEffect:
        lm = self.links.get(link, self.command_link)
        if lm is None:
            return self.network.effect(link, k0, k1)
        eff = self.network.effect(link, k0, k1, without=("loss", "delay"))
        for b in lm.network(seed=self.seed, dt=self.dt).bound:
            b.impairment.apply(link, k0, k1, eff)
        return eff

    def max_delay_s(self) -> float:
        """The longest delay any link may have now (the history netem keeps)."""
        nets = [self.network] + [lm.network(seed=self.seed, dt=self.dt) for lm in self._commands()]
        return max(n.max_delay_ticks for n in nets) * self.dt

    def _commands(self) -> list[LinkModel]:
        return ([self.command_link] if self.command_link is not None else []) + list(self.links.values())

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

        A link delivers the newest state of its source stamped at or before now − delay·dt, unless
        the network loses it at this tick, or that state is more than ``max_age`` older than
        now − delay·dt (a dead or silent source; in lockstep just under one tick, so only the state
        of the tick itself goes through).
        """
        name, edges, cut, lost, delay = self._decisions(tick)
        out: dict[int, list[dict[str, Any]]] = {i: [] for i in self.followers}
        active = []
        for (j, i, w), c, x, d in zip(edges, cut, lost, delay, strict=True):
            if c:
                continue
            active.append((j, i, w))
            ek = self._edge_keys.get((j, i)) or self._edge_keys.setdefault((j, i), f"{j}->{i}")
            h = self.history.get(j)
            got = None
            if h is not None and not x:
                target = now - d * self.dt
                got = h.at_or_before(target)
                if got is not None and max_age is not None and target - got[0] > max_age + EPS_T:
                    got = None
            if got is None:
                self.dropped[ek] = self.dropped.get(ek, 0) + 1
                continue
            self.delivered[ek] = self.delivered.get(ek, 0) + 1
            out[i].append({"src": j, "weight": w, "state": got[1], "leader": j in self.leaders})
        return name, active, out

    def prune(self, now: float, horizon: float) -> None:
        for h in self.history.values():
            h.prune(now - horizon)

    # ---- commands ------------------------------------------------------------------------------
    def command(self, cmd: NetemCommand) -> CommandReply:
        try:
            data = self._apply(cmd)
        except NetemError as err:
            return CommandReply(ok=False, error=str(err))
        self._windows.clear()
        return CommandReply(ok=True, data=data)

    def state(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "forced": self.forced,
            "groups": [sorted(g) for g in self.groups] if self.groups is not None else None,
            "default_link": self.default_link.describe(),
            "links": {f"{j}->{i}": lm.describe() for (j, i), lm in sorted(self.links.items())},
            "network": self.sc.network.model_dump(mode="json"),
            "delivered": dict(self.delivered),
            "dropped": dict(self.dropped),
        }

    def loss_map(self) -> dict[str, float]:
        """The loss probability in force per link ("*": every link not listed); a Gilbert–Elliott
        link shows its bad state's."""
        out: dict[str, float] = {}
        if self.command_link is not None:
            if self.command_link.p > 0:
                out["*"] = self.command_link.p
        else:
            loss = self.sc.network.loss
            p = float(loss.params.get("p", 0.0) or 0.0)
            if p > 0:
                if loss.edges == "all":
                    out["*"] = p
                else:
                    out.update({f"{int(e[0])}->{int(e[1])}": p for e in loss.edges})
        for (j, i), lm in self.links.items():
            if lm.p > 0:
                out[f"{j}->{i}"] = lm.p
            else:
                out.pop(f"{j}->{i}", None)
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
        elif op == "heal":  # back to the scenario's network
            self.groups = None
            self.links.clear()
            self.command_link = None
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
                self.command_link = lm
                self.links.clear()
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
                    self.links[(int(e[0]), int(e[1]))] = lm.copy()
        elif op == "state":
            pass
        return self.state()
