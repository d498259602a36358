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
``network`` impairments (:mod:`phalanx.core.network`, the same functions ``phalanx simulate`` runs);
the two modes are declarations (:mod:`netem.ticks`) the runtime's drivers run
(:mod:`phalanx.shell.runtime`).
"""

from __future__ import annotations

import argparse

from netem.ticks import Lockstep, Netem, Realtime
from phalanx.core import wire
from phalanx.shell.clock import Ticker
from phalanx.shell.context import SwarmContext, realtime_start, run_node
from phalanx.shell.node import Node
from phalanx.shell.runtime import command_handler, run_lockstep, run_realtime
from phalanx.shell.settings import NetemSettings, add_arguments


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, NetemSettings)


def run(args: argparse.Namespace) -> int:
    settings = NetemSettings.from_args(args)
    ctx = SwarmContext.of(settings)
    return run_node(settings, "netem", 0, ctx, serve)


def serve(node: Node, ctx: SwarmContext, settings: NetemSettings, *, realtime: bool) -> None:
    node.subscribe(wire.key(node.run, "estimate", "*"), "estimate")
    node.subscribe(wire.key(node.run, "leader", "*"), "leader")
    net = Netem(node, ctx, settings.seed if settings.seed is not None else ctx.scenario.seed)
    on_command = command_handler(wire.NetemCommand, net.apply, counters=node.counters, announce=net.announce)
    node.queryable(wire.control_key(node.run, "netem"), on_command)
    node.ready()
    if not realtime:
        run_lockstep(Lockstep(net, settings), node.inbox, ctx.timing.last_tick, stop=node.stop)
        return
    rt = realtime_start(node, ctx, settings)
    if rt.timing.dt != ctx.timing.dt:  # --rate auto: the schedule in ticks of the rate picked, the commands kept
        net.retime(rt)
    ticker = Ticker.of(rt.timing)
    run_realtime(Realtime(net, ticker), node.inbox, ticker, rt.timing.last_tick, stop=node.stop)
