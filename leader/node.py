"""One leader process: the exosystem ẋ_k = A0 x_k, sampled exactly (LeaderDynamics).

Subscribes
    ``netem/topology``  lockstep: TopologyMsg(k) means tick k is done, so the leader advances
Publishes
    ``leader/<k>``      LeaderMsg(tick, x_k, y_k)
    ``status/leader/<k>``, ``alive/leader/<k>``

In lockstep the leader re-publishes its state every 50 ms until the tick is done, and goes on by
itself after ``--tick-timeout`` when netem is silent or gone. In realtime it publishes on the wall
clock, one tick ahead (x(k + 1) leaves during slot k, stamped k + 1). A restarted leader resumes
exactly: x_k(t) = expm(A0 t) x_k(0).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.linalg as sla

from phalanx.core import wire
from phalanx.shell.runtime import (
    RESEND_S,
    Epoch,
    Node,
    RuntimeError_,
    Ticker,
    add_common_args,
    load,
    n_ticks,
    settings_from_args,
)


def configure(p: argparse.ArgumentParser) -> None:
    add_common_args(p, ident=True)


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    sc, _d, _method, dt = load(settings, with_design=False)
    ident = settings.id
    if ident not in sc.leader_ids:
        raise RuntimeError_(
            f"leader {ident}: not a leader of scenario '{sc.name}' (leaders: {', '.join(map(str, sc.leader_ids))})"
        )
    A0 = np.array(sc.leader_dynamics.A0, float)
    C0 = np.array(sc.leader_dynamics.C0, float)
    # the exosystem exactly as phalanx.core.dynamics.LeaderExosystem steps it (x @ expm(A0 dt)^T),
    # without importing the design stack
    Phi_T = sla.expm(A0 * dt).T
    x0 = np.array(sc.leaders[sc.leader_ids.index(ident)].x0, float)
    last = n_ticks(settings, dt)
    with Node(settings, "leader", ident) as node:
        pub = node.publisher(wire.leader_key(node.run, ident))
        pub_status = node.publisher(wire.status_key(node.run, "leader", ident))
        if settings.mode == "lockstep":
            node.subscribe(wire.topology_key(node.run), "topology")
        node.ready()

        def publish(k: int, x: np.ndarray) -> None:
            y = C0 @ x
            pub.put(wire.encode_dict({"kind": "leader", "leader": ident, "tick": k, "t": k * dt, "x": x.tolist(), "y": y.tolist()}))

        def status(k: int, stats: dict | None = None) -> None:
            msg = wire.StatusMsg(role="leader", ident=ident, tick=k, t=k * dt, counters=dict(node.drops.counts), stats=stats or {})
            pub_status.put(wire.encode(msg))

        try:
            if settings.mode == "lockstep":
                k = 0
                x = x0.copy()
                t_start = time.monotonic()
                last_status = 0.0
                while True:
                    publish(k, x)
                    if last is not None and k >= last:
                        break
                    t_tick = t_sent = time.monotonic()
                    done = False
                    while not done:
                        now = time.monotonic()
                        alive = node.alive.is_alive("netem")
                        starting = not node.alive.was_seen("netem") and now - t_start < settings.start_timeout
                        if (not alive and not starting) or (alive and now - t_tick > settings.tick_timeout):
                            break
                        if now - t_sent > RESEND_S:
                            publish(k, x)
                            t_sent = now
                        item = node.inbox.get(RESEND_S)
                        if item is None:
                            continue
                        try:
                            msg = wire.decode(item[2], wire.TopologyMsg)
                        except wire.BadMessage as err:
                            node.drops.drop(item[1], str(err))
                            continue
                        if msg.tick > k:  # joined late or fell behind: resume exactly at netem's tick
                            k = msg.tick
                            x = sla.expm(A0 * dt * k) @ x0
                            done = True
                        elif msg.tick == k:
                            done = True
                    x = (x[None] @ Phi_T)[0]
                    k += 1
                    if time.monotonic() - last_status > 1.0:
                        status(k)
                        last_status = time.monotonic()
            else:
                epoch = Epoch.resolve(node)
                ticker = Ticker(epoch, dt)
                k = ticker.current()
                x = sla.expm(A0 * dt * k) @ x0
                last_status = 0.0
                # x(k + 1) is sent during slot k, stamped k + 1: netem holds it for its slot
                ticker.sleep_until(k)
                publish(k, x)
                while last is None or k < last:
                    x_next = (x[None] @ Phi_T)[0]
                    publish(k + 1, x_next)
                    ticker.finished(k)
                    x = x_next
                    k += 1
                    behind = ticker.current() - k
                    if behind > 50:
                        k += behind
                        x = sla.expm(A0 * dt * k) @ x0
                        publish(k, x)
                    if time.monotonic() - last_status > 1.0:
                        status(k, {"deadline_misses": float(ticker.misses), "ticks": float(ticker.ticks)})
                        last_status = time.monotonic()
                    ticker.sleep_until(k)
            status(k)
        finally:
            node.linger()
    return 0
