"""One leader process: the exosystem of :mod:`leader.logic` on the wire.

Subscribes
    ``netem/topology``  lockstep only: TopologyMsg(k) means tick k is done, so the leader advances
Publishes
    ``leader/<k>``      LeaderMsg(tick, x_k, y_k)
    ``status/leader/<k>``, ``alive/leader/<k>``

In lockstep the leader re-publishes its state while the tick stalls (the runtime's schedule:
:func:`phalanx.shell.runtime.resend_delay`) until the tick is done, and goes on by itself after
``--tick-timeout`` when netem is silent or gone. In realtime it publishes on the wall
clock, one tick ahead (x(k + 1) leaves during slot k, stamped k + 1, and netem holds it for its
slot); a leader that fell behind resumes at the wall clock's tick.
"""

from __future__ import annotations

import argparse

from leader.logic import LeaderLogic
from phalanx.core import wire
from phalanx.shell.clock import Ticker
from phalanx.shell.context import SwarmContext, realtime_start, run_node
from phalanx.shell.node import CountedPublisher, Item, Node
from phalanx.shell.runtime import LockstepRole, RealtimeRole, run_lockstep, run_realtime
from phalanx.shell.settings import LeaderSettings, add_arguments


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, LeaderSettings)


def run(args: argparse.Namespace) -> int:
    settings = LeaderSettings.from_args(args)
    ctx = SwarmContext.of(settings)
    return run_node(settings, "leader", settings.id, ctx, serve)


def serve(node: Node, ctx: SwarmContext, s: LeaderSettings, *, realtime: bool) -> None:
    pub = node.publisher(wire.leader_key(node.run, s.id))
    if not realtime:
        node.subscribe(wire.topology_key(node.run), "topology")
    node.ready()
    if not realtime:
        role = Lockstep(node, LeaderLogic(ctx.scenario, ctx.timing.dt, s.id), pub, ctx, s)
        run_lockstep(role, node.inbox, ctx.timing.last_tick, counters=node.counters, stop=node.stop)
        return
    ctx = realtime_start(node, ctx, s)
    ticker = Ticker.of(ctx.timing)
    role_rt = Realtime(node, LeaderLogic(ctx.scenario, ctx.timing.dt, s.id), pub, ctx, ticker)
    run_realtime(role_rt, node.inbox, ticker, ctx.timing.last_tick, stop=node.stop)


class _Leader:
    def __init__(self, node: Node, leader: LeaderLogic, pub: CountedPublisher, ctx: SwarmContext):
        self.node, self.leader, self.pub, self.dt = node, leader, pub, ctx.timing.dt
        self.ticker: Ticker | None = None

    def status(self, force: bool = False) -> None:
        k = self.leader.k
        self.node.status(k, k * self.dt, load=self.ticker.load if self.ticker else None, force=force)

    def finish(self, k: int) -> None:
        self.status(force=True)


class Lockstep(_Leader, LockstepRole):
    """Tick k is done when netem's topology of tick k (or a later one: resume after it) arrives."""

    def __init__(self, node: Node, leader: LeaderLogic, pub: CountedPublisher, ctx: SwarmContext, s: LeaderSettings):
        super().__init__(node, leader, pub, ctx)
        self.settings = s
        self.done = False

    def first_tick(self) -> int:
        return self.leader.k

    def send(self, k: int) -> None:
        self.pub.put(self.leader.message())

    def take(self, k: int, item: Item) -> None:
        try:
            msg = wire.decode(item[2], wire.TopologyMsg)
        except wire.BadMessage as err:
            self.node.drops.drop(item[1], str(err))
            return
        if msg.tick > k:  # joined late or fell behind: resume exactly after netem's tick
            self.leader.jump(msg.tick)
        self.done = self.done or msg.tick >= k

    def ready(self, k: int, waited_s: float, since_start_s: float) -> bool:
        s, alive = self.settings, self.node.alive
        up = alive.is_alive("netem")
        starting = not alive.was_seen("netem") and since_start_s < s.start_timeout
        # netem gone or silent: go on by ourselves
        return self.done or (not up and not starting) or (up and waited_s > s.tick_timeout)

    def step(self, k: int) -> int:
        self.done = False
        self.leader.advance()
        return self.leader.k

    def after(self, k: int) -> None:
        self.status()


class Realtime(_Leader, RealtimeRole):
    """x(k + 1) leaves during slot k, stamped k + 1 (netem holds it for its slot); a leader that
    fell behind resumes at the wall clock's tick (the exosystem is exact at any tick)."""

    def __init__(self, node: Node, leader: LeaderLogic, pub: CountedPublisher, ctx: SwarmContext, ticker: Ticker):
        super().__init__(node, leader, pub, ctx)
        self.ticker, self.last = ticker, ctx.timing.last_tick
        self.first = True

    def first_tick(self, now: int) -> int:
        self.leader.jump(now)
        return now

    def begin(self, k: int) -> bool:
        if self.first:
            self.pub.put(self.leader.message())
            self.first = False
        return self.last is None or k < self.last

    def step(self, k: int) -> None:
        self.pub.put(self.leader.message(k + 1, self.leader.peek_next()))

    def after(self, k: int) -> None:
        self.leader.advance()
        self.status()

    def behind(self, k: int, now: int) -> None:
        self.leader.jump(now)
        self.pub.put(self.leader.message())
