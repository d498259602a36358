"""One follower process: the simulated plant ("the hardware") plus the resilient controller.

Subscribes
    ``measured/<i>``   y^c_i from the adversary (the controller never reads y_i directly, except
                      as the fallback when the adversary is gone: ``fallback`` in telemetry)
    ``net/<i>``        what netem delivers: in-neighbours' ζ_j and the leader states under σ(t)
Publishes
    ``sensor/<i>``     the plant's true y_i(t_k)
    ``estimate/<i>``   ζ_i(t_k)
    ``telemetry/<i>``  y_i, y_hi, ζ_i, x̂_i, ŷ^a_i, ε̂_i, u_i, tick, counters (the state *at* tick k),
                      at the ticks of the sample grid (``--sample``) and the last one
    ``status/agent/<i>`` once a second (and at once when it starts or stops overrunning): counters,
                      load (misses, CPU per tick), latencies p50/p99
    ``alive/agent/<i>`` liveliness token

Each tick: inputs of tick k → :class:`agents.logic.AgentLogic` (the control law of ``phalanx
simulate``) → ζ(k + 1) at once, telemetry on the grid. The two modes are declarations the
runtime's drivers run (:mod:`phalanx.shell.runtime`): :class:`agents.ticks.Lockstep` waits for
y^c(k) and delivery(k) (re-sent on a stall, timing out on a silent or dead process);
:class:`agents.ticks.Realtime` ticks on the wall clock, waits up to ``--input-wait`` (0.8) dt for
y^c(k) and delivery(k), and lets :class:`phalanx.core.policy.InputPolicy` decide what it then
uses (a backlog is read newest-first; an agent that fell behind steps the ticks it missed without
waiting, so its plant keeps the wall clock's time, and counts them as misses).
"""

from __future__ import annotations

import argparse

from agents.ticks import JOIN_S, Lockstep, Outputs, Realtime
from phalanx.core import wire
from phalanx.shell.clock import Ticker
from phalanx.shell.context import SwarmContext, realtime_start, run_node
from phalanx.shell.node import Node
from phalanx.shell.runtime import run_lockstep, run_realtime
from phalanx.shell.settings import AgentSettings, add_arguments


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, AgentSettings)


def run(args: argparse.Namespace) -> int:
    settings = AgentSettings.from_args(args)
    ctx = SwarmContext.of(settings, with_design=True)
    return run_node(settings, "agent", settings.id, ctx, serve)


def serve(node: Node, ctx: SwarmContext, settings: AgentSettings, *, realtime: bool) -> None:
    """Subscribe, declare the token, run the loop of one mode on ``node`` (the run or the probe)."""
    run, i = node.run, settings.id
    node.subscribe(wire.measured_key(run, i), "measured")
    node.subscribe(wire.delivery_key(run, i), "delivery")
    out = Outputs(  # publishers declared before the token: routes are up by tick 0
        node.publisher(wire.sensor_key(run, i)),
        node.publisher(wire.estimate_key(run, i)),
        node.publisher(wire.telemetry_key(run, i)),
    )
    node.ready()
    if not realtime:
        role = Lockstep(node, ctx, settings, out)
        run_lockstep(role, node.inbox, ctx.timing.last_tick, counters=node.counters, stop=node.stop, join_s=JOIN_S)
        return
    ctx = realtime_start(node, ctx, settings)
    ticker = Ticker.of(ctx.timing)
    run_realtime(Realtime(node, ctx, settings, out, ticker), node.inbox, ticker, ctx.timing.last_tick, stop=node.stop)
