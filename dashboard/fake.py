"""A stand-in swarm for the dashboard's tests and benchmark (``python -m dashboard.fake SCENARIO``).

Not a simulation: smooth made-up signals with the right shapes and the same keys, queryables and
liveliness tokens as the real processes, so the dashboard can be exercised without them and at
sizes (48 agents) the 2-core test machine cannot run as real processes.

Publishes (under ``phalanx/<run>/``) ``telemetry/i``, ``attack/i``, ``leader/k``,
``netem/topology`` each tick and declares ``alive/agent/i``, ``alive/leader/k``, ``alive/netem/0``,
``alive/adversary/0``; answers ``ctl/adversary`` (start/stop/clear/list) and ``ctl/netem``
(topology/resume/partition/loss/heal/state) with :class:`phalanx.core.wire.CommandReply`.
The tracking error decays like exp(-t) plus, under an attack, ``leak`` times the estimate lag
(``--no-attack-estimate`` lets it grow with the attack instead, as a method without an attack
estimate does; ``--method`` is only the label its telemetry carries).
"""

from __future__ import annotations

import argparse
import itertools
import math
import threading
import time
from typing import Any

import numpy as np
import zenoh

from phalanx.core.attack import AttackContext, component
from phalanx.core.attacks import parse_signal
from phalanx.core.errors import ScenarioError
from phalanx.core.scenario import Scenario, load_scenario
from phalanx.core.schedule import build_schedule
from phalanx.core.wire import (
    AdversaryCommand,
    AttackMsg,
    AttackSpec,
    BadMessage,
    CommandReply,
    LeaderMsg,
    NetemCommand,
    TelemetryMsg,
    TopologyMsg,
    alive_key,
    attack_key,
    control_key,
    decode,
    encode,
    leader_key,
    telemetry_key,
    topology_key,
)


class FakeSwarm:
    """Publishes a made-up run of scenario ``sc`` at ``rate_hz`` ticks per wall second."""

    def __init__(
        self,
        sc: Scenario,
        session: zenoh.Session,
        *,
        run: str,
        dt: float = 0.01,
        rate_hz: float = 100.0,
        method: str = "resilient",
        attack_estimate: bool = True,
    ):
        self.sc, self.s, self.run, self.dt, self.rate_hz, self.method = sc, session, run, dt, rate_hz, method
        self.attack_estimate = attack_estimate
        self.ids = sc.follower_ids
        self.p = len(sc.leader_dynamics.C0)
        self.C0 = np.array(sc.leader_dynamics.C0)
        self.schedule = build_schedule(sc)
        self.lock = threading.Lock()
        self.attacks: dict[str, dict[str, Any]] = {}
        self._ids = itertools.count(1)
        self.forced: str | None = None
        self.partition: list[list[int]] | None = None
        self.loss: float = 0.0
        self.delivered: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.tick = 0
        self.publish_ns: dict[int, int] = {}  # tick -> wall time the first agent's telemetry was put
        self.commands: list[dict[str, Any]] = []
        self.stop = threading.Event()
        self._yah = np.zeros((len(self.ids), self.p))
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._handles: list[Any] = []
        self._rng = np.random.default_rng(0)

    def _pub(self, ke: str) -> zenoh.Publisher:
        p = self._pubs.get(ke)
        if p is None:
            p = self._pubs[ke] = self.s.declare_publisher(ke)
        return p

    def start(self) -> FakeSwarm:
        s, run = self.s, self.run
        for i in self.ids:
            self._handles.append(s.liveliness().declare_token(alive_key(run, "agent", i)))
        for k in self.sc.leader_ids:
            self._handles.append(s.liveliness().declare_token(alive_key(run, "leader", k)))
        self._handles.append(s.liveliness().declare_token(alive_key(run, "netem")))
        self._handles.append(s.liveliness().declare_token(alive_key(run, "adversary")))
        self._handles.append(s.declare_queryable(control_key(run, "adversary"), self._on_adversary))
        self._handles.append(s.declare_queryable(control_key(run, "netem"), self._on_netem))
        self._thread = threading.Thread(target=self._loop, name="fake-swarm", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self._thread.join(timeout=3)
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:
                pass
        self._handles.clear()
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()

    # ---- control -----------------------------------------------------------------------------
    def _reply(self, query: zenoh.Query, reply: CommandReply) -> None:
        query.reply(query.key_expr, encode(reply))

    def _on_adversary(self, query: zenoh.Query) -> None:
        try:
            cmd = decode(query.payload.to_bytes() if query.payload is not None else b"{}", AdversaryCommand)
        except BadMessage as err:
            return self._reply(query, CommandReply(ok=False, error=str(err)))
        t = self.tick * self.dt
        with self.lock:
            self.commands.append({"role": "adversary", **cmd.model_dump()})
            if cmd.op == "start":
                a: AttackSpec = cmd.attack  # type: ignore[assignment]
                try:  # validated and prepared as the adversary does (no design, no recordings here)
                    sig = parse_signal(a.signal, self.p, remote=True)
                    comp = component(sig, self.p)
                    if not comp.reads_sensor:
                        comp.prepare(AttackContext(p=self.p, dt=self.dt, method=self.sc.controller.method))
                except ScenarioError as err:
                    return self._reply(query, CommandReply(ok=False, error=str(err)))
                ident = f"a{next(self._ids)}"
                start = a.start_s if a.start_s is not None else t
                stop = start + a.duration_s if a.duration_s is not None else None
                self.attacks[ident] = {
                    "id": ident,
                    "agents": a.agents,
                    "signal": a.signal,
                    "start_s": start,
                    "stop_s": stop,
                    "_eval": (lambda tau, c=comp: np.zeros(c.p) if c.reads_sensor else c.value(tau)),
                }
                return self._reply(query, CommandReply(ok=True, data={"id": ident}))
            if cmd.op == "stop":
                if cmd.id not in self.attacks:
                    return self._reply(query, CommandReply(ok=False, error=f"no attack {cmd.id!r}"))
                del self.attacks[cmd.id]
                return self._reply(query, CommandReply(ok=True, data={"stopped": cmd.id}))
            if cmd.op == "clear":
                n = len(self.attacks)
                self.attacks.clear()
                return self._reply(query, CommandReply(ok=True, data={"stopped": n}))
            return self._reply(query, CommandReply(ok=True, data={"attacks": self._attack_list()}))

    def _attack_list(self) -> list[dict[str, Any]]:
        return [{k: v for k, v in a.items() if not k.startswith("_")} for a in self.attacks.values()]

    def _on_netem(self, query: zenoh.Query) -> None:
        try:
            cmd = decode(query.payload.to_bytes() if query.payload is not None else b"{}", NetemCommand)
        except BadMessage as err:
            return self._reply(query, CommandReply(ok=False, error=str(err)))
        with self.lock:
            self.commands.append({"role": "netem", **cmd.model_dump()})
            if cmd.op == "topology":
                if cmd.name not in self.sc.topologies:
                    return self._reply(query, CommandReply(ok=False, error=f"unknown topology {cmd.name!r}"))
                self.forced = cmd.name
            elif cmd.op == "resume":
                self.forced = None
            elif cmd.op == "partition":
                self.partition = cmd.groups
            elif cmd.op == "loss":
                self.loss = cmd.p or 0.0
            elif cmd.op == "heal":
                self.partition, self.loss = None, 0.0
            return self._reply(
                query,
                CommandReply(ok=True, data={"topology": self._topology(), "forced": self.forced, "loss": self.loss}),
            )

    def _topology(self) -> str:
        return self.forced or self.schedule.topology_at(self.tick)

    # ---- the tick loop -----------------------------------------------------------------------
    def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.perf_counter()
        run, ids, p, dt = self.run, self.ids, self.p, self.dt
        N = len(ids)
        h = np.array(
            [
                [10 * math.cos(2 * math.pi * k / N), 10 * math.sin(2 * math.pi * k / N)][:p] + [0.0] * max(0, p - 2)
                for k in range(N)
            ]
        )
        e0 = np.array([[0.5 + 0.1 * k, -0.3][:p] + [0.0] * max(0, p - 2) for k in range(N)])
        while not self.stop.is_set():
            k = self.tick
            t = k * dt
            x = np.array([math.cos(t), math.sin(t)] + [0.0] * (self.C0.shape[1] - 2))[: self.C0.shape[1]]
            yl = self.C0 @ x
            with self.lock:
                name = self._topology()
                ya = np.zeros((N, p))
                active: list[list[str]] = [[] for _ in ids]
                for a in list(self.attacks.values()):
                    if a["stop_s"] is not None and t >= a["stop_s"]:
                        del self.attacks[a["id"]]
                        continue
                    if t < a["start_s"]:
                        continue
                    v = a["_eval"](np.array(t - a["start_s"]))
                    for ag in a["agents"]:
                        if ag in ids:
                            j = ids.index(ag)
                            ya[j] += v
                            active[j].append(a["id"])
                edges = self.sc.topologies[name].edges
                for edge in self.sc.topologies["G1" if "G1" in self.sc.topologies else name].edges + edges:
                    key = f"{int(edge[0])}->{int(edge[1])}"
                    self.delivered.setdefault(key, 0)
                    self.dropped.setdefault(key, 0)
                on = {f"{int(e[0])}->{int(e[1])}" for e in edges}
                for key in self.delivered:
                    if key in on and self._rng.random() >= self.loss:
                        self.delivered[key] += 1
                    else:
                        self.dropped[key] += 1
                delivered, dropped = dict(self.delivered), dict(self.dropped)
            # the estimate follows the attack with a 0.3 s lag, or there is none (E grows with y^a)
            if not self.attack_estimate:
                self._yah[:] = 0.0
                e = e0 * math.exp(-t) + ya
            else:
                self._yah += (ya - self._yah) * min(1.0, dt / 0.3)
                e = e0 * math.exp(-t) + 0.2 * (ya - self._yah)
            y = h + yl + e
            for ld in self.sc.leader_ids:
                self._pub(leader_key(run, ld)).put(
                    encode(LeaderMsg(leader=ld, tick=k, t=t, x=x.tolist(), y=yl.tolist()))
                )
            for j, i in enumerate(ids):
                self._pub(attack_key(run, i)).put(
                    encode(AttackMsg(agent=i, tick=k, t=t, ya=ya[j].tolist(), active=active[j]))
                )
            for j, i in enumerate(ids):
                msg = TelemetryMsg(
                    agent=i,
                    tick=k,
                    t=t,
                    method=self.method,
                    y=y[j].tolist(),
                    yh=h[j].tolist(),
                    zeta=x.tolist(),
                    xhat=[0.0, 0.0],
                    ya_hat=self._yah[j].tolist(),
                    eps_hat=[0.0] * p,
                    u=[0.0],
                    topology=name,
                )
                if j == 0:
                    self.publish_ns[k] = time.time_ns()
                    if len(self.publish_ns) > 100_000:
                        for old in list(self.publish_ns)[:50_000]:
                            del self.publish_ns[old]
                self._pub(telemetry_key(run, i)).put(encode(msg))
            mode = "forced" if self.forced else ("partition" if self.partition else "schedule")
            self._pub(topology_key(run)).put(
                encode(
                    TopologyMsg(
                        tick=k, t=t, topology=name, mode=mode, edges=edges, delivered=delivered, dropped=dropped
                    )
                )
            )
            self.tick += 1
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                self.stop.wait(delay)
            elif delay < -1.0:
                next_t = time.perf_counter()


def main(argv: list[str] | None = None) -> int:
    from phalanx.shell.node import Node
    from phalanx.shell.settings import RunSettings, add_arguments

    ap = argparse.ArgumentParser(prog="python -m dashboard.fake")
    ap.add_argument("scenario")
    add_arguments(ap, RunSettings)  # --run, --listen, --connect, ... as every process has them
    ap.add_argument("--rate", type=float, default=100.0, help="ticks per wall second")
    ap.add_argument("--dt", type=float, default=0.01, help="run seconds per tick")
    ap.add_argument("--method", default="resilient", help="the method its telemetry names")
    ap.add_argument("--no-attack-estimate", action="store_true", help="no ŷ^a: E grows with the attack")
    args = ap.parse_args(argv)
    settings = RunSettings.from_args(args)
    sc = load_scenario(args.scenario)
    # the shell's node: the session (Phalanx's Zenoh defaults and flags), the stop event of SIGTERM/SIGINT
    with Node(settings, "fake", raise_on_signal=False) as node:
        fake = FakeSwarm(
            sc,
            node.session,
            run=settings.run,
            dt=args.dt,
            rate_hz=args.rate,
            method=args.method,
            attack_estimate=not args.no_attack_estimate,
        ).start()
        try:
            node.stop.wait()
        finally:
            fake.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
