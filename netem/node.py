"""The network emulator: relays neighbour messages along the active edges of σ(t) only.

Subscribes
    ``estimate/*``      ζ_j of every follower
    ``leader/*``        x_k of every leader
Queryable
    ``ctl/netem``       a :class:`phalanx.core.wire.NetemCommand` (topology, resume, partition, loss,
                        heal, state) → :class:`phalanx.core.wire.CommandReply`
Publishes
    ``net/<i>``         DeliveryMsg(k): what follower i hears at tick k, with the edge weights
    ``netem/topology``  TopologyMsg(k): the active topology and per-edge delivered/dropped
                        counters; in lockstep it also means "tick k is done"
    ``status/netem/0``, ``alive/netem/0``

Lockstep: tick k is delivered once every live follower's ζ(k) and every live leader's x(k) are in
(a process whose liveliness token is gone is not waited for; one that is alive but silent for
``--tick-timeout`` is counted as dropped and then not waited for until it speaks again).
Realtime: on its own clock, at the start of slot k, netem delivers the newest state it holds from
each in-neighbour stamped at or before t_k (agents and leaders send the state of tick k + 1 as
soon as tick k is computed, so on time it is the state of tick k itself; a state older than the
hold time counts as dropped; a delay impairment shifts the stamp looked for).
The rules (σ, partitions, loss, delay) are in :mod:`netem.logic`, on top of the scenario's
``network`` impairments (:mod:`phalanx.core.network`, the same functions ``phalanx simulate`` runs).
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Sequence

from netem.logic import NetemLogic
from phalanx.core import wire
from phalanx.core.schedule import build_schedule
from phalanx.shell.clock import Latency, Ticker
from phalanx.shell.context import SwarmContext, realtime_start, run_node
from phalanx.shell.node import CountedPublisher, Item, Node, log
from phalanx.shell.settings import NetemSettings, add_arguments


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, NetemSettings)


class Netem:
    def __init__(self, node: Node, sc, dt: float, horizon_s: float, seed: int, *, pubs: Netem | None = None):
        self.node = node
        self.sc = sc
        self.dt = dt
        self.followers = list(sc.follower_ids)
        self.leaders = list(sc.leader_ids)
        self.sources = self.followers + self.leaders
        self.r = len(sc.leader_dynamics.A0)
        self.logic = NetemLogic(sc, build_schedule(sc, horizon_s), seed, dt=dt)
        self.lock = threading.Lock()
        run = node.run
        self.pub_net: dict[int, CountedPublisher]
        self.pub_top: CountedPublisher
        if pubs is not None:  # the same publishers (declared once, before the token)
            self.pub_net, self.pub_top = pubs.pub_net, pubs.pub_top
        else:
            self.pub_net = {i: node.publisher(wire.delivery_key(run, i)) for i in self.followers}
            self.pub_top = node.publisher(wire.topology_key(run))
        self.applied: list[wire.NetemCommand] = []
        self.counters = node.counters
        for c in ("dropped_bad", "timeouts", "resends", "estimates", "leader_states", "commands"):
            self.counters.setdefault(c, 0)
        self.lat_in = Latency()
        self.ticker: Ticker | None = None

    def parse(self, tag: str, key: str, payload: bytes):
        msg: wire.EstimateMsg | wire.LeaderMsg
        try:
            msg = wire.decode(payload, wire.EstimateMsg) if tag == "estimate" else wire.decode(payload, wire.LeaderMsg)
        except wire.BadMessage as err:
            self.node.drops.drop(key, str(err))
            return None
        src = msg.agent if isinstance(msg, wire.EstimateMsg) else msg.leader
        key_id = key.rsplit("/", 1)[-1]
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

    def on_command(self, query) -> None:
        self.counters["commands"] += 1
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            cmd = wire.NetemCommand.model_validate_json(payload or b"{}")
        except Exception as err:  # a malformed command: reply with the reason
            reply = wire.CommandReply(ok=False, error=wire.error_line(err))
        else:
            reply = self.apply(cmd)
            if reply.ok and cmd.op != "state":
                log(self.node.who, f"command {cmd.op}: applied")
        query.reply(query.key_expr, wire.encode(reply))

    def apply(self, cmd: wire.NetemCommand) -> wire.CommandReply:
        with self.lock:
            reply = self.logic.command(cmd)
        if reply.ok and cmd.op != "state":
            self.applied.append(cmd)
        return reply

    def deliver(self, k: int, now: float, max_age: float, t: float) -> dict[int, bytes]:
        with self.lock:
            name, edges, inputs = self.logic.deliver(k, now, max_age=max_age)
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

    def status(self, k: int, t: float, force: bool = False) -> None:
        self.node.status(
            k,
            t,
            load=self.ticker.load if self.ticker else None,
            stats=lambda: self.lat_in.stats("estimate_lateness"),
            force=force,
        )


def run(args: argparse.Namespace) -> int:
    settings = NetemSettings.from_args(args)
    ctx = SwarmContext.of(settings)
    return run_node(settings, "netem", 0, ctx, serve)


def serve(node: Node, ctx: SwarmContext, settings: NetemSettings, *, realtime: bool) -> None:
    node.subscribe(wire.key(node.run, "estimate", "*"), "estimate")
    node.subscribe(wire.key(node.run, "leader", "*"), "leader")
    net = _netem(node, ctx, settings)
    holder = [net]
    node.queryable(wire.control_key(node.run, "netem"), lambda q: holder[0].on_command(q))
    node.ready()
    if not realtime:
        _lockstep(node, net, settings, ctx)
        return
    epoch, rt = realtime_start(node, ctx, settings)
    if rt.dt != ctx.dt:  # --rate auto: the schedule in ticks of the rate picked, the commands so far kept
        holder[0] = net = _netem(node, rt, settings, commands=net.applied, pubs=net)
    _realtime(node, net, settings, rt, epoch)


def _netem(
    node: Node,
    ctx: SwarmContext,
    settings: NetemSettings,
    *,
    commands: Sequence[wire.NetemCommand] = (),
    pubs: Netem | None = None,
) -> Netem:
    sc = ctx.scenario
    horizon = ctx.last_tick * ctx.dt if ctx.last_tick is not None else sc.timing.duration_s
    net = Netem(node, sc, ctx.dt, horizon, settings.seed if settings.seed is not None else sc.seed, pubs=pubs)
    for cmd in commands:
        net.apply(cmd)
    return net


def _lockstep(node: Node, net: Netem, settings: NetemSettings, ctx: SwarmContext) -> None:
    dt, last = ctx.dt, ctx.last_tick
    t_start = time.monotonic()
    who = [("agent", str(i)) for i in net.followers] + [("leader", str(k)) for k in net.leaders] + settings.awaited
    missing = node.wait_alive(who, settings.start_timeout)
    if missing:
        log(
            node.who,
            f"starting without {', '.join('/'.join(m) for m in missing)} (not alive after {settings.start_timeout:g} s)",
        )
    pending: dict[int, dict[tuple[str, int], list[float]]] = {}
    cache_net: dict[int, tuple[int, bytes]] = {}
    last_top: tuple[int, bytes] | None = None
    suspect: set[tuple[str, int]] = set()
    heard: set[tuple[str, int]] = set()  # sources that have sent anything
    k = 0
    while True:
        t = k * dt
        if last is not None and k >= last:
            net.topology(k, t, name=net.logic.topology_name(k))
            net.status(k, t, force=True)
            return
        t_tick = time.monotonic()
        got = pending.setdefault(k, {})
        while True:
            now = time.monotonic()
            waiting = []
            for role, ids in (("agent", net.followers), ("leader", net.leaders)):
                for s in ids:
                    if (role, s) in got or (role, s) in suspect:
                        continue
                    alive = node.alive.is_alive(role, s)
                    starting = not node.alive.was_seen(role, s) and now - t_start < settings.start_timeout
                    if alive or starting:
                        waiting.append((role, s))
            if not waiting:
                break
            # a process's first estimate may come long after its token (it loads the design first,
            # seconds on a loaded machine): until it has spoken, it gets the start-up's patience
            limit = settings.tick_timeout if all(w in heard for w in waiting) else settings.start_timeout
            if now - t_tick > limit:
                net.counters["timeouts"] += 1
                names = ", ".join(f"{r} {s}" for r, s in waiting)
                node.drops.drop(
                    f"tick-timeout/{names}",
                    f"tick {k}: nothing from {names} for {limit:g} s: "
                    "their links count as dropped until they speak again",
                    counter="timeouts_logged",
                )
                suspect.update(waiting)
                break
            item = node.inbox.get(0.05)
            if item is None:
                continue
            tag, key, payload, _recv = item
            parsed = net.parse(tag, key, payload)
            if parsed is None:
                continue
            src, msg, state = parsed
            role = "agent" if tag == "estimate" else "leader"
            heard.add((role, src))
            net.counters["estimates" if tag == "estimate" else "leader_states"] += 1
            suspect.discard((role, src))
            if msg.tick < k:
                # a re-publish of a tick already done: that process missed our answer
                if tag == "estimate" and cache_net.get(src, (-1,))[0] == msg.tick:
                    net.pub_net[src].put(cache_net[src][1])
                    net.counters["resends"] += 1
                elif tag == "leader" and last_top is not None and last_top[0] == msg.tick:
                    net.pub_top.put(last_top[1])
                    net.counters["resends"] += 1
                continue
            if msg.tick > k + 100000:
                node.drops.drop(key, f"tick {msg.tick} is far ahead of {k}")
                continue
            pending.setdefault(msg.tick, {})[(role, src)] = state
        with net.lock:
            # a source missing at tick k has no state stamped k: its links count as dropped
            for (_role, src), state in got.items():
                net.logic.observe(src, t, state)
        sent = net.deliver(k, t, max_age=dt * (1 - 1e-6), t=t)
        for i, payload in sent.items():
            cache_net[i] = (k, payload)
        last_top = (k, net.topology(k, t))
        pending.pop(k, None)
        with net.lock:
            net.logic.prune(t, 1.0 + _max_delay_s(net))
        net.status(k, t)
        k += 1


def _max_delay_s(net: Netem) -> float:
    return net.logic.max_delay_s()


def _realtime(node: Node, net: Netem, settings: NetemSettings, ctx: SwarmContext, epoch: float) -> None:
    dt, last = ctx.dt, ctx.last_tick
    ticker = net.ticker = Ticker(epoch, dt)
    hold_s = max(0.25, 20 * dt)
    ahead_s = max(0.5, 50 * dt)  # a state may arrive this far before its slot (sent a tick ahead)
    top_every = max(1, int(round(0.05 / dt)))
    k = ticker.current()
    prev_name = None
    while last is None or k <= last:
        ticker.sleep_until(k)
        t = k * dt
        for item in _recent(node, 2):
            tag, key, payload, recv_ns = item
            parsed = net.parse(tag, key, payload)
            if parsed is None:
                continue
            src, msg, state = parsed
            recv = recv_ns * 1e-9 - epoch
            problem = wire.stamp_problem(msg, dt, recv + ahead_s)
            if problem is not None:
                # a state is held for the slot of its stamp: one stamped far ahead (or whose t and
                # tick disagree) would shadow every later one of its source
                node.drops.drop(key, problem)
                continue
            net.counters["estimates" if tag == "estimate" else "leader_states"] += 1
            # lateness: arrival − start of its slot (< 0: in time, it waited for its slot)
            net.lat_in.add(recv - msg.t)
            with net.lock:
                # stamped with its tick's time, not the arrival: slot k delivers the newest state
                # of tick <= k (a state sent ahead is held for its slot, never delivered early)
                net.logic.observe(src, msg.t, state)
        snap = node.alive.snapshot()
        with net.lock:
            for role, ids in (("agent", net.followers), ("leader", net.leaders)):
                for s in ids:
                    if (role, str(s)) not in snap:
                        net.logic.forget(s)
        net.deliver(k, t, max_age=hold_s, t=t)
        name = net.last_topology[0]
        if k % top_every == 0 or name != prev_name:
            net.topology(k, t)
            prev_name = name
        with net.lock:
            net.logic.prune(t, 1.0 + _max_delay_s(net))
        ticker.finished(k)
        net.status(k, t)
        k = ticker.skip_to_now(k + 1)  # slots that passed while we were busy are not delivered late
    net.status(k, k * dt, force=True)


def _recent(node: Node, per_key: int) -> list[Item]:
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
