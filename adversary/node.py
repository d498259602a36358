"""The FDI adversary: a man in the middle on every sensor channel.

Subscribes
    ``sensor/*``        the plants' true y_i
Queryable
    ``ctl/adversary``   a :class:`phalanx.core.wire.AdversaryCommand` (start, stop, clear, list) →
                        :class:`phalanx.core.wire.CommandReply`
Publishes
    ``measured/<i>``    y^c_i = y_i + φ_i y^a_i(t) (pass-through when no attack is in force)
    ``attack/<i>``      the true injected y^a_i(t) and the active attack ids (evaluation only), on the
                        sample grid (``--sample``) and whenever the attacks in force change
    ``status/adversary/0``, ``alive/adversary/0``

Every sensor message is answered at once with the time it carries (t = tick·dt), so lockstep and
realtime inject alike; "now" for a command is the latest sensor time seen. In realtime a backlog
is answered newest-first: of several sensor messages of one agent queued, only the newest is
relayed (the others are superseded; an agent has moved on from them). The relay is
:class:`adversary.relay.Adversary`, the attacks :mod:`adversary.logic`.
"""

from __future__ import annotations

import argparse
import time

from adversary.relay import Adversary
from phalanx.core import wire
from phalanx.shell.context import SwarmContext, realtime_start, run_node
from phalanx.shell.node import Node
from phalanx.shell.runtime import command_handler
from phalanx.shell.settings import AdversarySettings, add_arguments


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, AdversarySettings)


def run(args: argparse.Namespace) -> int:
    settings = AdversarySettings.from_args(args)
    ctx = SwarmContext.of(settings)
    return run_node(settings, "adversary", 0, ctx, serve)


def serve(node: Node, ctx: SwarmContext, settings: AdversarySettings, *, realtime: bool) -> None:
    adv = Adversary(node, ctx, settings)  # publishers and the attack book before the token
    node.subscribe(wire.key(node.run, "sensor", "*"), "sensor")
    on_command = command_handler(wire.AdversaryCommand, adv.apply, counters=node.counters, announce=adv.announce)
    node.queryable(wire.control_key(node.run, "adversary"), on_command)
    node.ready()
    if realtime:
        adv.ctx = realtime_start(node, ctx, settings)  # (--rate auto: the rate picked)
        adv.epoch = adv.ctx.timing.epoch
        with adv.lock:
            adv.book.retime(adv.ctx.timing.dt)  # attacks prepared at the run's dt (worst-case's frequency)
    _loop(node, adv, adv.ctx, settings, realtime=realtime)
    adv.status(force=True)  # the final one: `phalanx up` prints the last status of every process


def _loop(node: Node, adv: Adversary, ctx: SwarmContext, settings: AdversarySettings, *, realtime: bool) -> None:
    end_s = ctx.timing.end_s
    final: set[int] = set()
    t_end = None if end_s is None or not realtime else time.monotonic() + end_s + 60.0
    while not node.stop.is_set():
        first = node.inbox.get(0.2)
        adv.status()
        if t_end is not None and time.monotonic() > t_end:
            return
        if first is None:
            continue
        # realtime: of a backlog, the newest sensor message per agent (the rest are superseded)
        batch = [first, *node.inbox.drain()]
        if realtime and len(batch) > 1:
            node.inbox.put_back(batch)
            batch = node.inbox.newest()
        for item in batch:
            m = adv.relay(item)
            if m is None or end_s is None or m.t < end_s - 1e-9:
                continue
            final.add(m.agent)
            if final >= set(adv.ids):  # every agent's last sensor message is answered
                return
            # the others' last ones (or resends) come soon after; a dead agent's never
            t_end = min(t_end or 1e30, time.monotonic() + (0.5 if realtime else 1.0))
