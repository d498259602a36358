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
realtime inject alike; "now" for a command is the latest sensor time seen. The attacks live in
:mod:`adversary.logic`.
"""

from __future__ import annotations

import argparse
import threading
import time

from phalanx.core import wire
from phalanx.shell.runtime import Node, add_common_args, load, log, sample_every, settings_from_args, stamp_problem

from adversary.logic import AttackBook


def configure(p: argparse.ArgumentParser) -> None:
    add_common_args(p)


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    sc, _d, _method, dt = load(settings, with_design=False)
    p = len(sc.leader_dynamics.C0)
    ids = list(sc.follower_ids)
    book = AttackBook(sc, p)
    lock = threading.Lock()
    now_s = [0.0]
    end_s = settings.duration
    every = sample_every(settings, sc, dt)
    last_active: dict[int, list[str]] = {}
    with Node(settings, "adversary", 0) as node:
        run_id = node.run
        pub_m = {i: node.publisher(wire.measured_key(run_id, i)) for i in ids}
        pub_a = {i: node.publisher(wire.attack_key(run_id, i)) for i in ids}
        pub_status = node.publisher(wire.status_key(run_id, "adversary", 0))
        counters = node.drops.counts
        for c in ("dropped_bad", "relayed", "commands"):
            counters.setdefault(c, 0)

        def on_command(query) -> None:
            counters["commands"] += 1
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                cmd = wire.AdversaryCommand.model_validate_json(payload or b"{}")
            except Exception as err:
                first = getattr(err, "errors", lambda: [{"loc": (), "msg": str(err)}])()[0]
                where = ".".join(str(x) for x in first.get("loc", ()))
                reply = wire.CommandReply(ok=False, error=f"{where + ': ' if where else ''}{first['msg']}")
            else:
                with lock:
                    reply = book.command(cmd, now_s[0])
                if reply.ok and cmd.op in ("start", "stop", "clear"):
                    log(node.who, f"command {cmd.op}: applied at t = {now_s[0]:.3f} s")
            query.reply(query.key_expr, wire.encode(reply))

        node.subscribe(wire.key(run_id, "sensor", "*"), "sensor")
        node.keep(node.session.declare_queryable(wire.control_key(run_id, "adversary"), on_command))
        node.ready()

        def status() -> None:
            msg = wire.StatusMsg(role="adversary", ident=0, tick=int(round(now_s[0] / dt)), t=now_s[0], counters=dict(counters))
            pub_status.put(wire.encode(msg))

        last_status = 0.0
        seen_sensor = False
        final: set[int] = set()
        t_end = None if end_s is None or settings.mode == "lockstep" else time.monotonic() + end_s + 60.0
        try:
            while True:
                item = node.inbox.get(0.2)
                if time.monotonic() - last_status > 1.0:
                    last_status = time.monotonic()
                    status()
                if t_end is not None and time.monotonic() > t_end:
                    break
                if item is None:
                    continue
                tag, key, payload, _recv = item
                try:
                    m = wire.decode(payload, wire.SensorMsg)
                except wire.BadMessage as err:
                    node.drops.drop(key, str(err))
                    continue
                if m.agent not in pub_m or key.rsplit("/", 1)[-1] != str(m.agent):
                    node.drops.drop(key, f"sensor message of agent {m.agent} on {key}")
                    continue
                if len(m.y) != p:
                    node.drops.drop(key, f"y has {len(m.y)} entries, expected {p}")
                    continue
                problem = stamp_problem(m, dt, now_s[0] + 1.0 if seen_sensor else None)
                if problem is not None:
                    # "now" (for attacks started by command) is the newest sensor time: one message
                    # stamped far ahead would postpone every such attack
                    node.drops.drop(key, problem)
                    continue
                seen_sensor = True
                with lock:
                    if m.t > now_s[0]:
                        now_s[0] = m.t
                    ya = book.value(m.agent, m.t, m.y)
                    active = book.active_ids(m.agent, m.t)
                yc = [a + b for a, b in zip(m.y, ya.tolist())] if active else list(m.y)
                pub_m[m.agent].put(wire.encode_dict({
                    "kind": "measured", "agent": m.agent, "tick": m.tick, "t": m.t, "yc": yc, "attacked": bool(active),
                }))
                # the truth for evaluation: on the sample grid, at the end, and whenever the set of
                # attacks in force changes (so a short attack is never missed)
                if m.tick % every == 0 or active != last_active.get(m.agent) or (end_s is not None and m.t >= end_s - 1e-9):
                    pub_a[m.agent].put(wire.encode_dict({
                        "kind": "attack", "agent": m.agent, "tick": m.tick, "t": m.t, "ya": ya.tolist(), "active": active,
                    }))
                    last_active[m.agent] = active
                counters["relayed"] += 1
                if end_s is not None and m.t >= end_s - 1e-9:
                    final.add(m.agent)
                    if final >= set(ids):  # every agent's last sensor message is answered
                        break
                    # the others' last ones (or resends) come soon after; a dead agent's never
                    t_end = min(t_end or 1e30, time.monotonic() + (0.5 if settings.mode == "realtime" else 1.0))
            status()  # the final one: `phalanx up` prints the last status of every process
        finally:
            node.linger()
    return 0
