"""netem's relay and its two modes as declarations for the runtime's drivers.

:class:`Netem` validates what arrives, applies commands and publishes deliveries and topologies
(the rules are :class:`netem.logic.NetemLogic`'s); :class:`Lockstep` and :class:`Realtime` say
when a tick may go on and what it does. No Zenoh, no timing loop: :mod:`phalanx.shell.runtime`.
"""

from __future__ import annotations

import threading
from typing import Any

from netem.logic import NetemLogic
from phalanx.core import wire
from phalanx.core.policy import PolicyConfig
from phalanx.core.schedule import build_schedule
from phalanx.shell.clock import Latency, Ticker
from phalanx.shell.context import SwarmContext
from phalanx.shell.node import CountedPublisher, Item, Node, log
from phalanx.shell.runtime import Awaited, LockstepRole, RealtimeRole, far_ahead
from phalanx.shell.settings import NetemSettings


class Netem:
    """The relay: states in, deliveries and the topology out; commands from the queryable thread."""

    def __init__(self, node: Node, ctx: SwarmContext, seed: int):
        self.node = node
        sc = self.sc = ctx.scenario
        self.followers = list(sc.follower_ids)
        self.leaders = list(sc.leader_ids)
        self.r = len(sc.leader_dynamics.A0)
        self.seed = seed
        self.lock = threading.Lock()
        self.applied: list[wire.NetemCommand] = []
        self.retime(ctx)
        run = node.run
        self.pub_net = {i: node.publisher(wire.delivery_key(run, i)) for i in self.followers}
        self.pub_top: CountedPublisher = node.publisher(wire.topology_key(run))
        self.counters = node.counters
        for c in ("dropped_bad", "timeouts", "resends", "estimates", "leader_states", "commands"):
            self.counters.setdefault(c, 0)
        self.lat_in = Latency()
        self.ticker: Ticker | None = None
        self.last_topology: tuple[str, list[tuple[int, int, float]], str] = ("", [], "")

    def retime(self, ctx: SwarmContext) -> None:
        """The schedule in ticks of ``ctx``'s dt (``--rate auto`` fixes it late), the commands so far kept."""
        horizon = ctx.timing.end_s or ctx.scenario.timing.duration_s
        logic = NetemLogic(
            ctx.scenario, build_schedule(ctx.scenario, horizon, dt=ctx.timing.dt), self.seed, dt=ctx.timing.dt
        )
        with self.lock:
            for cmd in self.applied:
                logic.command(cmd)
            self.logic, self.dt = logic, ctx.timing.dt

    def parse(self, tag: str, key: str, payload: bytes) -> tuple[int, Any, list[float]] | None:
        msg: wire.EstimateMsg | wire.LeaderMsg
        try:
            msg = wire.decode(payload, wire.EstimateMsg) if tag == "estimate" else wire.decode(payload, wire.LeaderMsg)
        except wire.BadMessage as err:
            self.node.drops.drop(key, str(err))
            return None
        src = msg.agent if isinstance(msg, wire.EstimateMsg) else msg.leader
        key_id = wire.index_of_key(key)
        if key_id != str(src):
            self.node.drops.drop(key, f"message of {src} on the key of {key_id}")
            return None
        if src not in (self.followers if tag == "estimate" else self.leaders):
            self.node.drops.drop(key, f"unknown {'follower' if tag == 'estimate' else 'leader'} {src}")
            return None
        state = msg.zeta if isinstance(msg, wire.EstimateMsg) else msg.x
        if len(state) != self.r:
            self.node.drops.drop(key, f"state has {len(state)} entries, expected {self.r}")
            return None
        return src, msg, state

    def apply(self, cmd: wire.NetemCommand) -> wire.CommandReply:
        with self.lock:
            reply = self.logic.command(cmd)
        if reply.ok and cmd.op != "state":
            self.applied.append(cmd)
        return reply

    def announce(self, cmd: wire.NetemCommand, reply: wire.CommandReply) -> None:
        if reply.ok and cmd.op != "state":
            log(self.node.who, f"command {cmd.op}: applied")

    def deliver(self, k: int, t: float, max_age: float) -> dict[int, bytes]:
        with self.lock:
            name, edges, inputs = self.logic.deliver(k, t, max_age=max_age)
            mode = self.logic.mode
        out = {}
        for i in self.followers:
            out[i] = payload = wire.encode_fields(
                wire.DeliveryMsg, agent=i, tick=k, t=t, topology=name, inputs=inputs[i]
            )
            self.pub_net[i].put(payload)
        self.last_topology = (name, edges, mode)
        return out

    def topology(self, k: int, t: float, name: str | None = None) -> bytes:
        with self.lock:
            if name is None:
                name, edges, mode = self.last_topology
            else:
                edges, mode = self.logic.active_edges(k)[1], self.logic.mode
            payload = wire.encode_fields(
                wire.TopologyMsg,
                tick=k,
                t=t,
                topology=name,
                mode=mode,
                edges=[[j, i, w] for j, i, w in edges],
                delivered=dict(self.logic.delivered),
                dropped=dict(self.logic.dropped),
                loss=self.logic.loss_map(),
            )
        self.pub_top.put(payload)
        return payload

    def prune(self, t: float) -> None:
        with self.lock:
            self.logic.prune(t, 1.0 + self.logic.max_delay_s())

    def status(self, k: int, force: bool = False) -> None:
        load = self.ticker.load if self.ticker else None
        stats = lambda: self.lat_in.stats("estimate_lateness")  # noqa: E731
        self.node.status(k, k * self.dt, load=load, stats=stats, force=force)


class Lockstep(LockstepRole):
    """Tick k is delivered once every live follower's ζ(k) and every live leader's x(k) are in (a
    process whose liveliness token is gone is not waited for; one alive but silent for
    --tick-timeout counts as dropped and is not waited for until it speaks again). A re-sent state
    of a tick already done is answered with that tick's delivery (its sender missed it)."""

    resends = False  # netem only answers

    def __init__(self, net: Netem, settings: NetemSettings):
        self.net, self.settings = net, settings
        self.sources = [("agent", i) for i in net.followers] + [("leader", k) for k in net.leaders]
        self.awaited = Awaited(net.node.alive, self.sources, settings.start_timeout)
        self.pending: dict[int, dict[tuple[str, int], list[float]]] = {}
        self.cache_net: dict[int, tuple[int, bytes]] = {}
        self.last_top: tuple[int, bytes] | None = None
        self.k = -1

    def first_tick(self) -> int:
        s, node = self.settings, self.net.node
        missing = node.wait_alive([(r, str(i)) for r, i in self.sources] + s.awaited, s.start_timeout)
        if missing:
            names = ", ".join("/".join(m) for m in missing)
            log(node.who, f"starting without {names} (not alive after {s.start_timeout:g} s)")
        return 0

    def take(self, k: int, item: Item) -> None:
        net = self.net
        tag, key, payload, _recv = item
        parsed = net.parse(tag, key, payload)
        if parsed is None:
            return
        src, msg, state = parsed
        role = "agent" if tag == "estimate" else "leader"
        net.counters["estimates" if tag == "estimate" else "leader_states"] += 1
        self.awaited.arrived((role, src), this_tick=msg.tick == k)
        if msg.tick < k:  # a re-send of a tick already done: that process missed our answer
            if tag == "estimate" and self.cache_net.get(src, (-1,))[0] == msg.tick:
                net.pub_net[src].put(self.cache_net[src][1])
                net.counters["resends"] += 1
            elif tag == "leader" and self.last_top is not None and self.last_top[0] == msg.tick:
                net.pub_top.put(self.last_top[1])
                net.counters["resends"] += 1
        elif far_ahead(msg.tick, k):
            net.node.drops.drop(key, f"tick {msg.tick} is far ahead of {k}")
        else:
            self.pending.setdefault(msg.tick, {})[(role, src)] = state

    def ready(self, k: int, waited_s: float, since_start_s: float) -> bool:
        if k != self.k:
            self.k = k
            self.awaited.begin(self.pending.setdefault(k, {}))
        if not self.awaited.pending(waited_s, since_start_s):
            return True
        timeout = self.awaited.patience(self.settings.tick_timeout, self.settings.start_timeout)
        if waited_s <= timeout:
            return False
        self.net.counters["timeouts"] += 1
        names = ", ".join(f"{r} {s}" for r, s in sorted(self.awaited.time_out()))
        self.net.node.drops.drop(
            f"tick-timeout/{names}",
            f"tick {k}: nothing from {names} for {timeout:g} s: their links count as dropped until they speak again",
            counter="timeouts_logged",
        )
        return True

    def step(self, k: int) -> int:
        net, t = self.net, k * self.net.dt
        with net.lock:  # a source missing at tick k has no state stamped k: its links count as dropped
            for (_role, src), state in self.pending.pop(k, {}).items():
                net.logic.observe(src, t, state)
        for i, payload in net.deliver(k, t, max_age=net.dt * (1 - 1e-6)).items():
            self.cache_net[i] = (k, payload)
        self.last_top = (k, net.topology(k, t))
        net.prune(t)
        net.status(k)
        return k + 1

    def finish(self, k: int) -> None:
        self.net.topology(k, k * self.net.dt, name=self.net.logic.topology_name(k))
        self.net.status(k, force=True)


class Realtime(RealtimeRole):
    """At the start of slot k, the newest state held from each in-neighbour stamped at or before
    t_k (states are sent a tick ahead, so on time it is tick k's own; older than the hold time it
    counts as dropped); slots that passed while netem was busy are skipped, never delivered late."""

    def __init__(self, net: Netem, ticker: Ticker):
        self.net, self.ticker, self.epoch = net, ticker, ticker.epoch
        net.ticker = ticker
        dt = net.dt
        self.hold_s = PolicyConfig(dt).net_hold  # the agents' own hold of a delivery: max(0.25 s, 20 dt)
        self.ahead_s = max(0.5, 50 * dt)  # a state may arrive this far before its slot (sent a tick ahead)
        self.top_every = max(1, int(round(0.05 / dt)))
        self.prev_name: str | None = None

    def step(self, k: int) -> None:
        net, dt = self.net, self.net.dt
        t = k * dt
        for tag, key, payload, recv_ns in recent(net.node, 2):
            parsed = net.parse(tag, key, payload)
            if parsed is None:
                continue
            src, msg, state = parsed
            recv = recv_ns * 1e-9 - self.epoch
            problem = wire.stamp_problem(msg, dt, recv + self.ahead_s)
            if problem is not None:
                # a state is held for the slot of its stamp: one stamped far ahead (or whose t and
                # tick disagree) would shadow every later one of its source
                net.node.drops.drop(key, problem)
                continue
            net.counters["estimates" if tag == "estimate" else "leader_states"] += 1
            net.lat_in.add(recv - msg.t)  # lateness: arrival − start of its slot (< 0: in time)
            with net.lock:  # stamped with its tick's time: slot k delivers the newest of tick <= k
                net.logic.observe(src, msg.t, state)
        snap = net.node.alive.snapshot()
        with net.lock:
            for role, ids in (("agent", net.followers), ("leader", net.leaders)):
                for s in ids:
                    if (role, str(s)) not in snap:
                        net.logic.forget(s)
        net.deliver(k, t, max_age=self.hold_s)
        name = net.last_topology[0]
        if k % self.top_every == 0 or name != self.prev_name:
            net.topology(k, t)
            self.prev_name = name
        net.prune(t)

    def after(self, k: int) -> None:
        self.net.status(k)

    def finish(self, k: int) -> None:
        self.net.status(k, force=True)


def recent(node: Node, per_key: int) -> list[Item]:
    """The last ``per_key`` arrivals of every key queued now (a source's state of this slot and the
    one it sent ahead); older ones are superseded, never delivered late."""
    items = node.inbox.drain()
    if len(items) <= per_key:
        return items
    keep: dict[str, list[Item]] = {}
    for it in items:
        lst = keep.setdefault(it[1], [])
        lst.append(it)
        if len(lst) > per_key:
            del lst[0]
            node.inbox.superseded += 1
    return sorted((it for lst in keep.values() for it in lst), key=lambda it: it[3])
