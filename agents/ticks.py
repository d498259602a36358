"""The follower's two modes as declarations for the runtime's drivers (:mod:`phalanx.shell.runtime`).

No Zenoh and no timing loop here: the driver owns the clock, the waiting and the re-sends; these
classes say what a tick sends, what one input does, when a tick may go on and what it computes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from agents.logic import AgentLogic
from phalanx.core import wire
from phalanx.core.policy import InputPolicy, PolicyConfig
from phalanx.shell.clock import Latency, Ticker
from phalanx.shell.context import SwarmContext
from phalanx.shell.node import CountedPublisher, Item, Node, log
from phalanx.shell.runtime import CATCH_UP_MAX, LockstepRole, RealtimeRole, far_ahead
from phalanx.shell.settings import AgentSettings

JOIN_S = 0.2  # lockstep: how long deliveries are read before the first tick (joining a running swarm)


@dataclass(frozen=True)
class Outputs:
    sensor: CountedPublisher
    estimate: CountedPublisher
    telemetry: CountedPublisher


class _Agent:
    """What both modes share: the logic at the run's dt, parsing, status."""

    def __init__(self, node: Node, ctx: SwarmContext, settings: AgentSettings, out: Outputs):
        self.node, self.ctx, self.settings, self.out = node, ctx, settings, out
        self.agent = AgentLogic(ctx.scenario, ctx.design, ctx.method, ctx.timing.dt, settings.id)  # type: ignore[arg-type]
        self.c = node.counters
        for c in ("dropped_bad", "stale", "fallback_ticks", "net_timeouts", "resends", "measured", "deliveries"):
            self.c.setdefault(c, 0)
        self.lat_sensor = Latency()
        self.lat_neigh = Latency()
        self.input_age = Latency()  # realtime: how old the newest y^c is when a tick decides
        self.ticker: Ticker | None = None

    def parse(self, item: Item) -> wire.MeasuredMsg | wire.DeliveryMsg | None:
        tag, key, payload, _ = item
        msg = self.agent.parse_measured(payload) if tag == "measured" else self.agent.parse_delivery(payload)
        if isinstance(msg, str):
            self.node.drops.drop(key, msg)
            return None
        return msg

    def status(self, k: int, force: bool = False) -> None:
        if self.agent.diverged:
            self.c["diverged"] = self.agent.diverged
        load = self.ticker.load if self.ticker else None
        self.node.status(k, self.ctx.timing.t(k), load=load, stats=self._stats, force=force)

    def _stats(self) -> dict[str, float]:
        return {
            **self.lat_sensor.stats("sensor_to_controller"),
            **self.lat_neigh.stats("neighbour"),
            **self.input_age.stats("input_age"),
        }


class Lockstep(_Agent, LockstepRole):
    """Tick k waits for y^c(k) and delivery(k). Before the first answer it waits for the others to
    start (up to --start-timeout); then a process that is gone is not waited for, one that is
    silent is waited for a timeout (netem's own decides for the neighbours; the agent's is twice
    as long). netem two ticks ahead without this agent (counted as dropped): it catches up."""

    def __init__(self, node: Node, ctx: SwarmContext, settings: AgentSettings, out: Outputs):
        super().__init__(node, ctx, settings, out)
        self.measured: dict[int, wire.MeasuredMsg] = {}
        self.delivered: dict[int, wire.DeliveryMsg] = {}
        self.k0 = 0
        self.jump: int | None = None
        self.tel: bytes | None = None
        s = settings
        self.sensor_timeout = s.sensor_timeout if s.sensor_timeout is not None else 5.0

    def join(self, item: Item) -> bool:
        """0 at a fresh start; the tick after netem's latest when joining a running swarm (netem
        delivers to every follower at every tick, alive or not: no subscription to its topology)."""
        if item[0] != "delivery":
            return False
        msg = self.parse(item)
        if msg is not None and msg.tick + 1 > self.k0:
            self.k0 = msg.tick + 1
        return True

    def first_tick(self) -> int:
        if self.k0:
            log(self.node.who, f"joining a running swarm at tick {self.k0}")
        return self.k0

    def send(self, k: int) -> None:
        t = self.ctx.timing.t(k)  # ζ first: netem waits for every agent's, the longer path of a tick
        self.out.estimate.put(self.agent.estimate(k, t))
        self.out.sensor.put(self.agent.sensor(k, t))

    def take(self, k: int, item: Item) -> None:
        msg = self.parse(item)
        if msg is None:
            return
        if isinstance(msg, wire.DeliveryMsg) and msg.tick > k + 1 and k not in self.delivered:
            self.jump = msg.tick + 1
        elif msg.tick < k or far_ahead(msg.tick, k):
            self.c["stale"] += 1
        elif isinstance(msg, wire.MeasuredMsg):
            self.measured[msg.tick] = msg
            self.c["measured"] += 1
        else:
            self.delivered[msg.tick] = msg
            self.c["deliveries"] += 1

    def ready(self, k: int, waited_s: float, since_start_s: float) -> bool:
        if self.jump is not None:
            return True
        s, alive = self.settings, self.node.alive
        have_m, have_d = k in self.measured, k in self.delivered
        if not have_m:
            starting = self.c["measured"] == 0 and since_start_s < s.start_timeout
            limit = s.start_timeout if starting else self.sensor_timeout
            have_m = (not alive.is_alive("adversary") and not starting) or waited_s > limit
        if not have_d:
            starting = self.c["deliveries"] == 0 and since_start_s < s.start_timeout
            limit = s.start_timeout if starting else 2 * s.tick_timeout
            have_d = (not alive.is_alive("netem") and not starting) or waited_s > limit
        return have_m and have_d

    def step(self, k: int) -> int:
        ctx, agent = self.ctx, self.agent
        if self.jump is not None:
            jump = self.jump if ctx.timing.last_tick is None else min(self.jump, ctx.timing.last_tick)
            self.jump = None
            self.c["skipped_ticks"] = self.c.get("skipped_ticks", 0) + jump - k
            return jump
        t = ctx.timing.t(k)
        m, dl = self.measured.pop(k, None), self.delivered.pop(k, None)
        if m is None:
            self.c["fallback_ticks"] += 1
        if dl is None:
            self.c["net_timeouts"] += 1
        yc = agent.output() if m is None else np.asarray(m.yc, float)  # no y^c: the raw sensor
        agent.set_inputs_seen(dl, fallback=m is None)
        self.tel = agent.telemetry(k, t, self.c) if ctx.timing.on_grid(k) else None
        agent.step(t, yc, dl)
        return k + 1

    def after(self, k: int) -> None:
        if self.tel is not None:  # after the next tick's inputs: they are on the critical path
            self.out.telemetry.put(self.tel)
            self.tel = None
        self.status(k)
        for book in (self.measured, self.delivered):
            for old in [x for x in book if x < k]:
                del book[old]

    def finish(self, k: int) -> None:
        self.out.telemetry.put(self.agent.telemetry(k, self.ctx.timing.t(k), self.c))
        self.status(k, force=True)


class Realtime(_Agent, RealtimeRole):
    """Tick k at t_k: the sensor is sampled and sent, y^c(k) and delivery(k) are waited for up to
    --input-wait · dt, :class:`InputPolicy` decides what the controller uses; ζ(k + 1) leaves as
    soon as it is known, stamped k + 1, so netem holds it when slot k + 1 begins."""

    catch_up: Literal["step", "skip"] = "step"

    def __init__(self, node: Node, ctx: SwarmContext, settings: AgentSettings, out: Outputs, ticker: Ticker):
        super().__init__(node, ctx, settings, out)
        s, dt = settings, ctx.timing.dt
        self.ticker = ticker
        self.epoch = ticker.epoch
        cfg = PolicyConfig(
            dt,
            sensor_hold_s=s.sensor_timeout if s.sensor_timeout is not None else 1.0,
            hold_innovation=s.hold_innovation,
        )
        self.policy = InputPolicy(cfg, start_s=time.time(), counters=self.c)
        self.wait_s = s.input_wait * dt
        self.sent_at: dict[int, float] = {}
        self.ahead = max(60, int(round(0.5 / dt)))
        self.was_fallback = False
        self.estimate_sent = -1

    def begin(self, k: int) -> bool:
        agent, t, last = self.agent, self.ctx.timing.t(k), self.ctx.timing.last_tick
        self.absorb(self.node.inbox.newest(), k)  # a backlog: the newest per key, the rest superseded
        self.sent_at[k] = time.time()  # the sensor is sampled now
        if len(self.sent_at) > 256:
            for old in sorted(self.sent_at)[:-64]:
                del self.sent_at[old]
        self.out.sensor.put(agent.sensor(k, t))
        if self.estimate_sent < k:  # ζ(k) normally left at the end of tick k − 1
            self.out.estimate.put(agent.estimate(k, t))
        if last is not None and k >= last:
            self.out.telemetry.put(agent.telemetry(k, t, self.c))
            return False
        return True

    def complete(self, k: int) -> bool:
        return self.policy.complete(k)

    def take(self, k: int, item: Item) -> None:
        self.absorb([item], k)

    def step(self, k: int) -> None:
        self.tick(k)
        dt = self.ctx.timing.dt
        self.out.estimate.put(self.agent.estimate(k + 1, (k + 1) * dt))
        self.estimate_sent = k + 1

    def after(self, k: int) -> None:
        self.status(k)

    def behind(self, k: int, now: int) -> None:
        """The ticks k .. now − 1 stepped without waiting (the plant keeps real time); a process
        stalled for longer than CATCH_UP_MAX ticks jumps instead."""
        self.c["skipped_ticks"] = self.c.get("skipped_ticks", 0) + now - k
        if now - k > CATCH_UP_MAX:
            return
        self.absorb(self.node.inbox.newest(), now)
        for j in range(k, now):
            self.tick(j)

    def finish(self, k: int) -> None:
        self.status(k, force=True)

    def absorb(self, items: list[Item], k: int) -> None:
        dt = self.ctx.timing.dt
        for item in items:
            msg = self.parse(item)
            if msg is None:
                continue
            problem = wire.stamp_problem(msg, dt, (k + self.ahead) * dt)
            if problem is not None:
                # nothing real is that far ahead of this agent's tick; kept, it would be the
                # "newest" input for good and every real one would count as stale
                self.node.drops.drop(item[1], problem)
                continue
            now = item[3] * 1e-9
            if isinstance(msg, wire.MeasuredMsg):
                sent = self.sent_at.pop(msg.tick, None)
                if sent is not None:
                    self.lat_sensor.add(now - sent)
                self.policy.measured(msg.tick, np.asarray(msg.yc, float), now)
            else:
                self.lat_neigh.add(now - (self.epoch + msg.t))
                self.policy.delivered(msg.tick, msg, now)

    def tick(self, k: int) -> None:
        """Decide tick k's inputs, publish its telemetry on the grid, step."""
        agent, ctx, policy = self.agent, self.ctx, self.policy
        now = time.time()
        inp = policy.inputs(k, now, agent.predicted_output(), agent.output(), self.node.alive.is_alive("adversary"))
        j = policy.latest_measured_tick
        if j is not None:
            self.input_age.add(now - (self.epoch + j * ctx.timing.dt))
        if inp.fallback != self.was_fallback and (j is not None or not inp.fallback):
            log(self.node.who, "no y^c from the adversary: using the raw sensor" if inp.fallback else "y^c is back")
            self.was_fallback = inp.fallback
        agent.set_inputs_seen(inp.delivery, fallback=inp.fallback)
        if ctx.timing.on_grid(k):
            self.out.telemetry.put(agent.telemetry(k, ctx.timing.t(k), self.c))
        agent.step(ctx.timing.t(k), inp.yc, inp.delivery)
