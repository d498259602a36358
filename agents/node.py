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

The loop: inputs of tick k → :class:`agents.logic.AgentLogic` (the control law of ``phalanx
simulate``) → ζ(k + 1) at once, telemetry on the grid. Lockstep waits for y^c(k) and delivery(k)
(re-publishing every 50 ms, timing out on a silent or dead process). Realtime ticks on the wall
clock: it samples its sensor at t_k, waits up to ``--input-wait`` (0.8) dt for y^c(k) and delivery(k), and lets
:class:`phalanx.core.policy.InputPolicy` decide what it then uses; a backlog is read newest-first
(older messages are superseded, never replayed), and an agent that fell behind steps the ticks it
missed without waiting (its plant keeps the wall clock's time) and counts them as misses.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agents.logic import AgentLogic
from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.core.policy import InputPolicy, PolicyConfig
from phalanx.shell.clock import Latency, Ticker
from phalanx.shell.context import SwarmContext, realtime_start, run_node
from phalanx.shell.node import Item, Node, log
from phalanx.shell.settings import AgentSettings, add_arguments

RESEND_S = 0.05  # lockstep: re-publish this tick's messages when nothing moved for this long
RESEND_MAX_S = 1.0  # ... and back off, doubling, while the tick stays stalled: a swarm waiting for a late
# process (an --external one started by hand) would otherwise flood the adversary with resends; it
# relayed each and the backlog made later measurements seconds late
CATCH_UP_MAX = 1000  # realtime: step at most this many missed ticks; beyond, jump (a stalled process)


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, AgentSettings)


def run(args: argparse.Namespace) -> int:
    settings = AgentSettings.from_args(args)
    ctx = SwarmContext.of(settings, with_design=True)
    sc = ctx.scenario
    if settings.id not in sc.follower_ids:
        raise PhalanxError(
            f"agent {settings.id}: not a follower of scenario '{sc.name}' "
            f"(followers: {', '.join(map(str, sc.follower_ids))})"
        )
    return run_node(settings, "agent", settings.id, ctx, serve)


def serve(node: Node, ctx: SwarmContext, settings: AgentSettings, *, realtime: bool) -> None:
    """Subscribe, declare the token, run the loop of one mode on ``node`` (the run or the probe)."""
    i = settings.id
    node.subscribe(wire.measured_key(node.run, i), "measured")
    node.subscribe(wire.delivery_key(node.run, i), "delivery")
    loop = Loop(node, ctx, settings)  # publishers declared before the token: routes are up by tick 0
    node.ready()
    if not realtime:
        loop.lockstep()
        return
    epoch, loop.ctx = realtime_start(node, ctx, settings)
    loop.realtime(epoch)


class Loop:
    """The agent's tick loop in both modes (the Zenoh side of :class:`AgentLogic`)."""

    def __init__(self, node: Node, ctx: SwarmContext, settings: AgentSettings):
        self.node, self.ctx, self.settings = node, ctx, settings
        run, i = node.run, settings.id
        self.pub_sensor = node.publisher(wire.sensor_key(run, i))
        self.pub_est = node.publisher(wire.estimate_key(run, i))
        self.pub_tel = node.publisher(wire.telemetry_key(run, i))
        self.c = node.counters
        for c in ("dropped_bad", "stale", "fallback_ticks", "net_timeouts", "resends", "measured", "deliveries"):
            self.c.setdefault(c, 0)
        self.lat_sensor = Latency()
        self.lat_neigh = Latency()
        self.input_age = Latency()  # realtime: how old the newest y^c is when a tick decides
        self.ticker: Ticker | None = None

    def publish_inputs(self, k: int) -> None:
        # ζ first: netem waits for every agent's, the longer path of a lockstep tick
        t = k * self.ctx.dt
        self.pub_est.put(self.agent.estimate(k, t))
        self.pub_sensor.put(self.agent.sensor(k, t))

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
        self.node.status(
            k, k * self.ctx.dt, load=self.ticker.load if self.ticker else None, stats=self._stats, force=force
        )

    def _stats(self) -> dict[str, float]:
        return {
            **self.lat_sensor.stats("sensor_to_controller"),
            **self.lat_neigh.stats("neighbour"),
            **self.input_age.stats("input_age"),
        }

    @property
    def agent(self) -> AgentLogic:
        """The follower at the loop's rate (built on first use: --rate auto fixes dt late)."""
        a = self.__dict__.get("_agent")
        if a is None or a.dt != self.ctx.dt:
            c = self.ctx
            a = self.__dict__["_agent"] = AgentLogic(c.scenario, c.design, c.method, c.dt, self.settings.id)  # type: ignore[arg-type]
        return a

    # ---- lockstep ------------------------------------------------------------------------------
    def lockstep(self) -> None:
        ctx, agent = self.ctx, self.agent
        t_start = time.monotonic()
        k = self._join_tick()
        measured: dict[int, wire.MeasuredMsg] = {}
        delivered: dict[int, wire.DeliveryMsg] = {}
        self.publish_inputs(k)
        while True:
            t = k * ctx.dt
            if ctx.last_tick is not None and k >= ctx.last_tick:
                self.pub_tel.put(agent.telemetry(k, t, self.c))
                self.status(k, force=True)
                return
            jump = self._wait_inputs(k, measured, delivered, t_start)
            if jump is not None:
                if ctx.last_tick is not None:
                    jump = min(jump, ctx.last_tick)
                self.c["skipped_ticks"] = self.c.get("skipped_ticks", 0) + jump - k
                k = jump
                self.publish_inputs(k)
                continue
            m = measured.pop(k, None)
            dl = delivered.pop(k, None)
            if m is None:
                self.c["fallback_ticks"] += 1
            if dl is None:
                self.c["net_timeouts"] += 1
            yc = agent.output() if m is None else np.asarray(m.yc, float)  # no y^c: the raw sensor
            agent.set_inputs_seen(dl, fallback=m is None)
            tel = agent.telemetry(k, t, self.c) if ctx.on_grid(k) else None
            agent.step(t, yc, dl)
            k += 1
            # the next tick's inputs first: they are on the critical path, the telemetry is not
            self.publish_inputs(k)
            if tel is not None:
                self.pub_tel.put(tel)
            self.status(k)
            for book in (measured, delivered):
                for old in [x for x in book if x < k]:
                    del book[old]

    def _join_tick(self) -> int:
        """0 at a fresh start; the tick after netem's latest when joining a running swarm.

        netem delivers to every follower at every tick, alive or not, so the deliveries say where a
        running swarm is (no subscription to netem/topology).
        """
        k = 0
        end = time.monotonic() + 0.2
        early: list[Item] = []
        while time.monotonic() < end:
            item = self.node.inbox.get(end - time.monotonic())
            if item is None:
                break
            if item[0] == "delivery":
                msg = self.parse(item)
                if msg is not None and msg.tick + 1 > k:
                    k = msg.tick + 1
            else:
                early.append(item)
        self.node.inbox.put_back(early)
        if k:
            log(self.node.who, f"joining a running swarm at tick {k}")
        return k

    def _wait_inputs(
        self, k: int, measured: dict[int, wire.MeasuredMsg], delivered: dict[int, wire.DeliveryMsg], t_start: float
    ) -> int | None:
        """Wait for y^c(k) and delivery(k), re-publishing on a stall; a missing input times out.

        Returns a tick to jump to when netem finished tick k without this agent, else None.
        """
        node, s = self.node, self.settings
        sensor_timeout = s.sensor_timeout if s.sensor_timeout is not None else 5.0
        t_tick = t_sent = time.monotonic()
        resend_s = RESEND_S
        while True:
            have_m, have_d = k in measured, k in delivered
            now = time.monotonic()
            # before the first answer, wait for the others to start (up to --start-timeout); then a
            # process that is gone is not waited for, one that is silent is waited for a timeout
            # (netem's own timeout decides for the neighbours; the agent's is twice as long)
            if not have_m:
                starting = self.c["measured"] == 0 and now - t_start < s.start_timeout
                limit = s.start_timeout if starting else sensor_timeout
                have_m = (not node.alive.is_alive("adversary") and not starting) or now - t_tick > limit
            if not have_d:
                starting = self.c["deliveries"] == 0 and now - t_start < s.start_timeout
                limit = s.start_timeout if starting else 2 * s.tick_timeout
                have_d = (not node.alive.is_alive("netem") and not starting) or now - t_tick > limit
            if have_m and have_d:
                return None
            if now - t_sent > resend_s:
                self.publish_inputs(k)
                self.c["resends"] += 1
                t_sent = now
                resend_s = min(RESEND_MAX_S, 2 * resend_s)
            item = node.inbox.get(RESEND_S)
            if item is None:
                continue
            msg = self.parse(item)
            if msg is None:
                continue
            if isinstance(msg, wire.DeliveryMsg) and msg.tick > k + 1 and k not in delivered:
                # netem went on two ticks ahead without us (we were counted as dropped): catch up
                return msg.tick + 1
            if msg.tick < k or msg.tick > k + 100000:
                self.c["stale"] += 1
                continue
            if isinstance(msg, wire.MeasuredMsg):
                measured[msg.tick] = msg
                self.c["measured"] += 1
            else:
                delivered[msg.tick] = msg
                self.c["deliveries"] += 1

    # ---- realtime ------------------------------------------------------------------------------
    def realtime(self, epoch: float) -> None:
        node, agent, ctx, s = self.node, self.agent, self.ctx, self.settings
        dt, last = ctx.dt, ctx.last_tick
        ticker = self.ticker = Ticker(epoch, dt)
        cfg = PolicyConfig(
            dt,
            sensor_hold_s=s.sensor_timeout if s.sensor_timeout is not None else 1.0,
            hold_innovation=s.hold_innovation,
        )
        policy = self.policy = InputPolicy(cfg, start_s=time.time(), counters=self.c)
        self.epoch = epoch
        self.sent_at: dict[int, float] = {}
        self.ahead = max(60, int(round(0.5 / dt)))
        wait_s = s.input_wait * dt  # how long a tick waits for its own y^c(k) and delivery(k)
        self.was_fallback = False
        k = ticker.current()
        estimate_sent = -1
        while last is None or k <= last:
            ticker.sleep_until(k)
            t = k * dt
            self.absorb(node.inbox.newest(), k)  # a backlog: the newest per key, the rest superseded
            # the sensor is sampled now; ζ(k) normally left at the end of tick k − 1 (below)
            self.sent_at[k] = time.time()
            if len(self.sent_at) > 256:
                for old in sorted(self.sent_at)[:-64]:
                    del self.sent_at[old]
            self.pub_sensor.put(agent.sensor(k, t))
            if estimate_sent < k:
                self.pub_est.put(agent.estimate(k, t))
            if last is not None and k >= last:
                self.pub_tel.put(agent.telemetry(k, t, self.c))
                break
            deadline = ticker.due(k) + wait_s
            while not policy.complete(k):
                left = deadline - time.time()
                if left <= 0:
                    break
                item = node.inbox.get(left)
                if item is not None:
                    self.absorb([item], k)
            self.tick(k)
            # ζ(k + 1) is known now: send it at once, stamped k + 1, so netem holds it when tick
            # k + 1 begins (a time-triggered network: a state is delivered in the slot it belongs to)
            self.pub_est.put(agent.estimate(k + 1, t + dt))
            estimate_sent = k + 1
            ticker.finished(k)
            self.status(k)
            k = self.catch_up(k + 1, last)
            if k != estimate_sent:
                estimate_sent = -1
        self.status(k, force=True)

    def absorb(self, items: list[Item], k: int) -> None:
        dt = self.ctx.dt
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
        agent, ctx = self.agent, self.ctx
        now = time.time()
        inp = self.policy.inputs(
            k, now, agent.predicted_output(), agent.output(), self.node.alive.is_alive("adversary")
        )
        j = self.policy.latest_measured_tick
        if j is not None:
            self.input_age.add(now - (self.epoch + j * ctx.dt))
        if inp.fallback != self.was_fallback and (self.policy.latest_measured_tick is not None or not inp.fallback):
            log(self.node.who, "no y^c from the adversary: using the raw sensor" if inp.fallback else "y^c is back")
            self.was_fallback = inp.fallback
        agent.set_inputs_seen(inp.delivery, fallback=inp.fallback)
        if ctx.on_grid(k):
            self.pub_tel.put(agent.telemetry(k, k * ctx.dt, self.c))
        agent.step(k * ctx.dt, inp.yc, inp.delivery)

    def catch_up(self, k: int, last: int | None) -> int:
        """The next tick to work on: k, or the current one when the wall clock is past k (the
        ticks in between are stepped without waiting, so the plant keeps real time; each is a
        miss). A process stalled for longer than CATCH_UP_MAX ticks jumps instead."""
        assert self.ticker is not None
        now = self.ticker.current()
        if last is not None:
            now = min(now, last)
        if now <= k:
            return k
        behind = now - k
        self.c["skipped_ticks"] = self.c.get("skipped_ticks", 0) + behind
        if behind > CATCH_UP_MAX:
            self.ticker.load.skipped(behind)
            return now
        self.ticker.load.caught_up(behind)
        self.absorb(self.node.inbox.newest(), now)
        for j in range(k, now):
            self.tick(j)
        return now
