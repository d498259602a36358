"""One leader process: the exosystem of :mod:`leader.logic` on the wire.

Subscribes
    ``netem/topology``  lockstep only: TopologyMsg(k) means tick k is done, so the leader advances
Publishes
    ``leader/<k>``      LeaderMsg(tick, x_k, y_k)
    ``status/leader/<k>``, ``alive/leader/<k>``

In lockstep the leader re-publishes its state every 50 ms until the tick is done, and goes on by
itself after ``--tick-timeout`` when netem is silent or gone. In realtime it publishes on the wall
clock, one tick ahead (x(k + 1) leaves during slot k, stamped k + 1, and netem holds it for its
slot); a leader that fell behind resumes at the wall clock's tick.
"""

from __future__ import annotations

import argparse
import time

from leader.logic import LeaderLogic
from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.shell.clock import Ticker
from phalanx.shell.context import SwarmContext, realtime_start, run_node
from phalanx.shell.node import Node
from phalanx.shell.settings import LeaderSettings, add_arguments

RESEND_S = 0.05


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, LeaderSettings)


def run(args: argparse.Namespace) -> int:
    settings = LeaderSettings.from_args(args)
    ctx = SwarmContext.of(settings)
    sc = ctx.scenario
    if settings.id not in sc.leader_ids:
        raise PhalanxError(
            f"leader {settings.id}: not a leader of scenario '{sc.name}' "
            f"(leaders: {', '.join(map(str, sc.leader_ids))})"
        )
    return run_node(settings, "leader", settings.id, ctx, serve)


def serve(node: Node, ctx: SwarmContext, s: LeaderSettings, *, realtime: bool) -> None:
    pub = node.publisher(wire.leader_key(node.run, s.id))
    if not realtime:
        node.subscribe(wire.topology_key(node.run), "topology")
    node.ready()
    if not realtime:
        _lockstep(node, LeaderLogic(ctx.scenario, ctx.dt, s.id), pub, ctx, s)
        return
    epoch, ctx = realtime_start(node, ctx, s)
    _realtime(node, LeaderLogic(ctx.scenario, ctx.dt, s.id), pub, ctx, epoch)


def _lockstep(node: Node, leader: LeaderLogic, pub, ctx: SwarmContext, s: LeaderSettings) -> None:
    t_start = time.monotonic()
    while True:
        k = leader.k
        pub.put(leader.message())
        if ctx.last_tick is not None and k >= ctx.last_tick:
            break
        t_tick = t_sent = time.monotonic()
        resend_s = RESEND_S  # doubling up to 1 s while the tick stays stalled (no resend flood)
        while True:
            now = time.monotonic()
            alive = node.alive.is_alive("netem")
            starting = not node.alive.was_seen("netem") and now - t_start < s.start_timeout
            if (not alive and not starting) or (alive and now - t_tick > s.tick_timeout):
                break  # netem gone or silent: go on by ourselves
            if now - t_sent > resend_s:
                pub.put(leader.message())
                t_sent = now
                resend_s = min(1.0, 2 * resend_s)
            item = node.inbox.get(RESEND_S)
            if item is None:
                continue
            try:
                msg = wire.decode(item[2], wire.TopologyMsg)
            except wire.BadMessage as err:
                node.drops.drop(item[1], str(err))
                continue
            if msg.tick > k:  # joined late or fell behind: resume exactly after netem's tick
                leader.jump(msg.tick)
                break
            if msg.tick == k:
                break
        leader.advance()
        node.status(leader.k, leader.k * ctx.dt)
    node.status(leader.k, leader.k * ctx.dt, force=True)


def _realtime(node: Node, leader: LeaderLogic, pub, ctx: SwarmContext, epoch: float) -> None:
    ticker = Ticker(epoch, ctx.dt)
    leader.jump(ticker.current())
    ticker.sleep_until(leader.k)
    pub.put(leader.message())
    last = ctx.last_tick
    while last is None or leader.k < last:
        k = leader.k
        # x(k + 1) is sent during slot k, stamped k + 1: netem holds it for its slot
        pub.put(leader.message(k + 1, leader.peek_next()))
        ticker.finished(k)
        leader.advance()
        now = ticker.current()
        if now > leader.k:  # fell behind: the exosystem is exact at any tick
            ticker.load.skipped(now - leader.k)
            leader.jump(now if last is None else min(now, last))
            pub.put(leader.message())
        node.status(leader.k, leader.k * ctx.dt, load=ticker.load)
        ticker.sleep_until(leader.k)
    node.status(leader.k, leader.k * ctx.dt, load=ticker.load, force=True)
