"""The adversary's relay: sensor in, y^c and the attack truth out, commands applied (no Zenoh:
:mod:`adversary.node` declares the subscriptions, publishers and the ``ctl/adversary`` queryable)."""

from __future__ import annotations

import threading
import time

from adversary.logic import AttackBook
from phalanx.core import wire
from phalanx.shell.context import SwarmContext, load_design
from phalanx.shell.node import Item, Node, log
from phalanx.shell.settings import AdversarySettings


class Adversary:
    """The relay: sensor in, y^c and the attack truth out; commands from the queryable thread."""

    def __init__(self, node: Node, ctx: SwarmContext, settings: AdversarySettings):
        self.node, self.ctx, self.settings = node, ctx, settings
        sc = ctx.scenario
        self.p = len(sc.leader_dynamics.C0)
        self.ids = list(sc.follower_ids)
        # attacks are prepared for this run: its dt, the method in force, the design `phalanx up`
        # hands over (read only when an attack asks for it: worst-case)
        self.book = AttackBook(
            sc, self.p, dt=ctx.timing.dt, method=ctx.method, design=lambda: load_design(sc, settings.design)
        )
        self.lock = threading.Lock()
        self.now_s = 0.0
        self.seen_sensor = False
        self.epoch: float | None = None  # realtime: the run's time origin (wall clock)
        self.last_active: dict[int, list[str]] = {}
        run = node.run
        self.pub_m = {i: node.publisher(wire.measured_key(run, i)) for i in self.ids}
        self.pub_a = {i: node.publisher(wire.attack_key(run, i)) for i in self.ids}
        self.c = node.counters
        for c in ("dropped_bad", "relayed", "commands"):
            self.c.setdefault(c, 0)

    def apply(self, cmd: wire.AdversaryCommand) -> wire.CommandReply:
        with self.lock:
            return self.book.command(cmd, self.now_s)

    def announce(self, cmd: wire.AdversaryCommand, reply: wire.CommandReply) -> None:
        if reply.ok and cmd.op in ("start", "stop", "clear"):
            log(self.node.who, f"command {cmd.op}: applied at t = {self.now_s:.3f} s")

    def relay(self, item: Item) -> wire.SensorMsg | None:
        """Answer one sensor message with y^c (and the truth on the grid); the message, or None."""
        _tag, key, payload, _recv = item
        try:
            m = wire.decode(payload, wire.SensorMsg)
        except wire.BadMessage as err:
            self.node.drops.drop(key, str(err))
            return None
        if m.agent not in self.pub_m or wire.index_of_key(key) != str(m.agent):
            self.node.drops.drop(key, f"sensor message of agent {m.agent} on {key}")
            return None
        if len(m.y) != self.p:
            self.node.drops.drop(key, f"y has {len(m.y)} entries, expected {self.p}")
            return None
        problem = wire.stamp_problem(m, self.ctx.timing.dt, self.latest_ok_t())
        if problem is not None:
            # "now" (for attacks started by command) is the newest sensor time: one message
            # stamped far ahead would postpone every such attack
            self.node.drops.drop(key, problem)
            return None
        self.seen_sensor = True
        with self.lock:
            if m.t > self.now_s:
                self.now_s = m.t
            ya = self.book.value(m.agent, m.t, m.y)
            active = self.book.active_ids(m.agent, m.t)
        yc = [a + b for a, b in zip(m.y, ya.tolist(), strict=True)] if active else list(m.y)
        self.pub_m[m.agent].put(
            wire.encode_fields(wire.MeasuredMsg, agent=m.agent, tick=m.tick, t=m.t, yc=yc, attacked=bool(active))
        )
        # the truth for evaluation: on the sample grid, at the end, and whenever the set of attacks
        # in force changes (so a short attack is never missed)
        if self.ctx.timing.on_grid(m.tick) or active != self.last_active.get(m.agent):
            self.pub_a[m.agent].put(
                wire.encode_fields(wire.AttackMsg, agent=m.agent, tick=m.tick, t=m.t, ya=ya.tolist(), active=active)
            )
            self.last_active[m.agent] = active
        self.c["relayed"] += 1
        return m

    def latest_ok_t(self) -> float | None:
        """The latest sensor time that can be real: in realtime, the wall clock's run time (+1 s of
        skew): an adversary that stalls must not take the swarm's present for "the future" (bounded
        by the newest time it had seen, a stall over 1 s made it drop every later message for good);
        in lockstep, 1 s past the newest time seen (the swarm ticks together)."""
        if self.epoch is not None:
            return time.time() - self.epoch + 1.0
        return self.now_s + 1.0 if self.seen_sensor else None

    def status(self, force: bool = False) -> None:
        self.node.status(self.ctx.timing.tick_at(self.now_s), self.now_s, force=force)
