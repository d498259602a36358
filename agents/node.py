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
    ``status/agent/<i>`` once a second: counters, deadline misses, latencies p50/p99
    ``alive/agent/<i>`` liveliness token

One tick k: publish sensor(k) and estimate(k); with y^c_i(k) and delivery(k) in hand compute
s_i = Σ a_ij ζ_j + Σ a_ik x_k and d_i = Σ a_ij + Σ a_ik, call :meth:`phalanx.core.dynamics.Swarm.step`
(the same control law as ``phalanx simulate``), publish telemetry(k) on the sample grid. Both
modes send ζ(k + 1) as soon as tick k is computed. In lockstep the agent waits for its inputs
(re-publishing every 50 ms, falling back after the timeouts); in realtime it steps on the wall
clock, samples its sensor at t_k, waits up to 0.8 dt for y^c(k) and delivery(k) and otherwise uses
the newest inputs it holds (netem delivers a state in the slot of its tick: a time-triggered
network, so on time the realtime loop is the simulator's).
"""

from __future__ import annotations

import argparse
import os
import time
from collections import deque

import numpy as np

from phalanx.core import wire
from phalanx.shell.runtime import (
    RESEND_S,
    Epoch,
    Latency,
    Node,
    RuntimeError_,
    Ticker,
    add_common_args,
    load,
    log,
    n_ticks,
    sample_every,
    settings_from_args,
    stamp_problem,
)

STATUS_EVERY_S = 1.0


def configure(p: argparse.ArgumentParser) -> None:
    add_common_args(p, ident=True)


class Agent:
    """The state and the step of one follower; the Zenoh loop is in :func:`run`."""

    def __init__(self, node: Node, sc, design, method: str, dt: float, ident: int):
        from phalanx.core.dynamics import Swarm

        self.node = node
        self.sc = sc
        self.i = ident
        self.method = method
        self.dt = dt
        self.swarm = Swarm(design, method, ids=[ident], dt=dt)
        self.z = self.swarm.z0.copy()
        self.p = self.swarm.layout.p
        self.r = self.swarm.layout.r
        self.known_src = set(sc.follower_ids) | set(sc.leader_ids)
        run = node.run
        self.pub_sensor = node.publisher(wire.sensor_key(run, ident))
        self.pub_est = node.publisher(wire.estimate_key(run, ident))
        self.pub_tel = node.publisher(wire.telemetry_key(run, ident))
        self.pub_status = node.publisher(wire.status_key(run, "agent", ident))
        self.counters: dict[str, int] = node.drops.counts
        for c in ("dropped_bad", "stale", "fallback_ticks", "net_timeouts", "resends", "measured", "deliveries"):
            self.counters.setdefault(c, 0)
        self.topology = ""
        self.fallback = False
        self.lat_sensor = Latency()
        self.lat_neigh = Latency()
        self.ticker: Ticker | None = None
        self._last_status = 0.0

    # ---- messages in -------------------------------------------------------------------------
    def parse(self, tag: str, key: str, payload: bytes):
        """A validated message of the tag's kind addressed to this agent, or None (counted)."""
        model = {"measured": wire.MeasuredMsg, "delivery": wire.DeliveryMsg}[tag]
        try:
            msg = wire.decode(payload, model)
        except wire.BadMessage as err:
            self.node.drops.drop(key, str(err))
            return None
        if tag == "measured":
            if msg.agent != self.i:
                self.node.drops.drop(key, f"for agent {msg.agent}, not {self.i}")
                return None
            if len(msg.yc) != self.p:
                self.node.drops.drop(key, f"yc has {len(msg.yc)} entries, expected {self.p}")
                return None
        elif tag == "delivery":
            if msg.agent != self.i:
                self.node.drops.drop(key, f"for agent {msg.agent}, not {self.i}")
                return None
            for li in msg.inputs:
                if li.src not in self.known_src or li.src == self.i:
                    self.node.drops.drop(key, f"input from unknown source {li.src}")
                    return None
                if len(li.state) != self.r or not (li.weight > 0):
                    self.node.drops.drop(key, f"input from {li.src}: bad state size or weight")
                    return None
        return msg

    def neighbour_sum(self, delivery) -> tuple[np.ndarray, float]:
        s = np.zeros(self.r)
        d = 0.0
        if delivery is not None:
            for li in delivery.inputs:
                s = s + li.weight * np.asarray(li.state, float)
                d += li.weight
        return s, d

    # ---- messages out ------------------------------------------------------------------------
    def publish_inputs(self, k: int, t: float) -> None:
        # ζ first: netem waits for every agent's, the longer path of a lockstep tick
        self.publish_estimate(k, t)
        self.publish_sensor(k, t)

    def publish_sensor(self, k: int, t: float) -> None:
        y = self.swarm.output(self.z)[0]
        self.pub_sensor.put(wire.encode_dict({"kind": "sensor", "agent": self.i, "tick": k, "t": t, "y": y.tolist()}))

    def publish_estimate(self, k: int, t: float) -> None:
        zeta = self.swarm.zeta(self.z)[0]
        self.pub_est.put(wire.encode_dict({"kind": "estimate", "agent": self.i, "tick": k, "t": t, "zeta": zeta.tolist()}))

    def telemetry(self, k: int, t: float) -> bytes:
        sw, z = self.swarm, self.z
        return wire.encode_dict(
            {
                "kind": "telemetry",
                "agent": self.i,
                "tick": k,
                "t": t,
                "method": self.method,
                "y": sw.output(z)[0].tolist(),
                "yh": sw.formation_output(z)[0].tolist(),
                "zeta": sw.zeta(z)[0].tolist(),
                "xhat": sw.block(z, "xhat").tolist(),
                "ya_hat": sw.attack_estimate(z)[0].tolist(),
                "eps_hat": sw.block(z, "eps_hat").tolist(),
                "u": sw.control(z)[0].tolist(),
                "topology": self.topology,
                "fallback": self.fallback,
                "counters": dict(self.counters),
            }
        )

    def step(self, k: int, t: float, yc: np.ndarray, delivery, *, telemetry: bool = True) -> bytes | None:
        """Step tick k; the telemetry of the state at k when asked for (else None)."""
        s, d = self.neighbour_sum(delivery)
        tel = self.telemetry(k, t) if telemetry else None
        with np.errstate(over="ignore", invalid="ignore"):
            self.z = self.swarm.step(t, self.z, yc[None], s[None], np.array([d]))
        if not np.all(np.isfinite(self.z)):
            self.counters["diverged"] = self.counters.get("diverged", 0) + 1
        return tel

    def status(self, k: int, t: float, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < STATUS_EVERY_S:
            return
        self._last_status = now
        stats: dict[str, float] = {}
        stats.update(self.lat_sensor.stats("sensor_to_controller"))
        stats.update(self.lat_neigh.stats("neighbour"))
        if self.ticker is not None:
            stats["deadline_misses"] = float(self.ticker.misses)
            stats["ticks"] = float(self.ticker.ticks)
            stats["deadline_miss_ratio"] = self.ticker.misses / max(1, self.ticker.ticks)
        msg = wire.StatusMsg(role="agent", ident=self.i, tick=k, t=t, counters=dict(self.counters), stats=stats)
        self.pub_status.put(wire.encode(msg))


def run(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    sc, d, method, dt = load(settings)
    ident = settings.id
    if ident not in sc.follower_ids:
        raise RuntimeError_(
            f"agent {ident}: not a follower of scenario '{sc.name}' (followers: {', '.join(map(str, sc.follower_ids))})"
        )
    with Node(settings, "agent", ident) as node:
        agent = Agent(node, sc, d, method, dt, ident)
        run_id = node.run
        node.subscribe(wire.measured_key(run_id, ident), "measured")
        node.subscribe(wire.delivery_key(run_id, ident), "delivery")
        node.ready()
        try:
            if settings.mode == "lockstep":
                _lockstep(node, agent, settings, dt)
            else:
                _realtime(node, agent, settings, dt)
        finally:
            node.linger()
    return 0


def _lockstep(node: Node, agent: Agent, settings, dt: float) -> None:
    last = n_ticks(settings, dt)
    every = sample_every(settings, agent.sc, dt)
    t_start = time.monotonic()
    k = _join_tick(node, agent)
    measured: dict[int, tuple[np.ndarray, int]] = {}
    delivered: dict[int, object] = {}
    agent.publish_inputs(k, k * dt)
    while True:
        t = k * dt
        if last is not None and k >= last:
            agent.pub_tel.put(agent.telemetry(k, t))
            agent.status(k, t, force=True)
            return
        jump = _wait_inputs(node, agent, settings, k, measured, delivered, t_start)
        if jump is not None and last is not None:
            jump = min(jump, last)
        if jump is not None:
            agent.counters["skipped_ticks"] = agent.counters.get("skipped_ticks", 0) + jump - k
            k = jump
            agent.publish_inputs(k, k * dt)
            continue
        m = measured.pop(k, None)
        dl = delivered.pop(k, None)
        if m is None:
            yc = agent.swarm.output(agent.z)[0]  # the raw sensor
            agent.counters["fallback_ticks"] += 1
            agent.fallback = True
        else:
            yc = m[0]
            agent.fallback = False
        if dl is None:
            agent.counters["net_timeouts"] += 1
            agent.topology = ""
        else:
            agent.topology = dl.topology
        tel = agent.step(k, t, yc, dl, telemetry=k % every == 0)
        k += 1
        # the next tick's inputs first: they are on the critical path, the telemetry is not
        agent.publish_inputs(k, k * dt)
        if tel is not None:
            agent.pub_tel.put(tel)
        agent.status(k, t)
        for book in (measured, delivered):
            for old in [x for x in book if x < k]:
                book.pop(old, None)


def _join_tick(node: Node, agent: Agent) -> int:
    """0 at a fresh start; the tick after netem's latest when joining a running swarm.

    netem delivers to every follower at every tick, alive or not, so the deliveries say where a
    running swarm is (no subscription to netem/topology: six fewer messages per tick).
    """
    k = 0
    end = time.monotonic() + 0.2
    early = []
    while time.monotonic() < end:
        item = node.inbox.get(end - time.monotonic())
        if item is None:
            break
        if item[0] == "delivery":
            msg = agent.parse(*item[:3])
            if msg is not None and msg.tick + 1 > k:
                k = msg.tick + 1
        else:
            early.append(item)
    for item in early:
        node.inbox.q.put_nowait(item)
    if k:
        log(node.who, f"joining a running swarm at tick {k}")
    return k


def _wait_inputs(node: Node, agent: Agent, settings, k: int, measured, delivered, t_start: float) -> int | None:
    """Wait for y^c(k) and delivery(k), re-publishing on a stall; a missing input times out.

    Returns a tick to jump to when netem finished tick k without this agent, else None.
    """
    t_tick = time.monotonic()
    t_sent = t_tick
    dt = agent.dt
    while True:
        have_m = k in measured
        have_d = k in delivered
        now = time.monotonic()
        # before the first answer, wait for the others to start (up to --start-timeout); then a
        # process that is gone is not waited for, one that is silent is waited for a timeout
        # (netem's own timeout decides for the neighbours; the agent's is twice as long)
        if not have_m:
            alive = node.alive.is_alive("adversary")
            starting = agent.counters["measured"] == 0 and now - t_start < settings.start_timeout
            limit = settings.start_timeout if starting else settings.sensor_timeout
            have_m = (not alive and not starting) or (now - t_tick > limit)
        if not have_d:
            alive = node.alive.is_alive("netem")
            starting = agent.counters["deliveries"] == 0 and now - t_start < settings.start_timeout
            limit = settings.start_timeout if starting else 2 * settings.tick_timeout
            have_d = (not alive and not starting) or (now - t_tick > limit)
        if have_m and have_d:
            return None
        if now - t_sent > RESEND_S:
            agent.publish_inputs(k, k * dt)
            agent.counters["resends"] += 1
            t_sent = now
        item = node.inbox.get(RESEND_S)
        if item is None:
            continue
        tag, key, payload, recv_ns = item
        msg = agent.parse(tag, key, payload)
        if msg is None:
            continue
        if tag == "delivery" and msg.tick > k + 1 and k not in delivered:
            # netem went on two ticks ahead without us (we were counted as dropped): catch up
            return msg.tick + 1
        if msg.tick < k or msg.tick > k + 100000:
            agent.counters["stale"] += 1
            continue
        if tag == "measured":
            measured[msg.tick] = (np.asarray(msg.yc, float), recv_ns)
            agent.counters["measured"] += 1
        else:
            delivered[msg.tick] = msg
            agent.counters["deliveries"] += 1


def _realtime(node: Node, agent: Agent, settings, dt: float) -> None:
    last = n_ticks(settings, dt)
    every = sample_every(settings, agent.sc, dt)
    epoch = Epoch.resolve(node)
    ticker = agent.ticker = Ticker(epoch, dt)
    explicit = "sensor_timeout" in settings.model_fields_set
    sensor_hold_s = settings.sensor_timeout if explicit else 1.0
    net_hold_s = max(0.25, 20 * dt)
    wait_s = 0.8 * dt  # how long a tick waits for its own y^c(k)
    late_innovation = os.environ.get("PHALANX_LATE_INNOVATION", "1") == "1"
    stale_ticks = max(2, int(round(0.02 / dt)))  # a y^c older than this is not used
    predicted: dict[int, np.ndarray] = {}
    used_tick = -1
    latest_m: tuple[int, np.ndarray, float] | None = None  # (tick, yc, recv time)
    latest_d: tuple[object, float] | None = None
    recent_d: deque = deque(maxlen=256)  # (tick, delivery, recv time), in arrival order
    sent_at: dict[int, float] = {}
    k = ticker.current()
    t_begin = time.time()
    was_fallback = False
    estimate_sent = -1
    ahead_ticks = max(60, int(round(0.5 / dt)))

    def absorb(item) -> None:
        nonlocal latest_m, latest_d
        tag, key, payload, recv_ns = item
        msg = agent.parse(tag, key, payload)
        if msg is None:
            return
        problem = stamp_problem(msg, dt, (k + ahead_ticks) * dt)
        if problem is not None:
            # nothing real is that far ahead of this agent's tick; kept, it would be the "newest"
            # input for good and every real one would count as stale
            node.drops.drop(key, problem)
            return
        now = recv_ns * 1e-9
        if tag == "measured":
            agent.counters["measured"] += 1
            sent = sent_at.pop(msg.tick, None)
            if sent is not None:
                agent.lat_sensor.add(now - sent)
            if latest_m is None or msg.tick >= latest_m[0]:
                latest_m = (msg.tick, np.asarray(msg.yc, float), now)
            else:
                agent.counters["stale"] += 1
        elif tag == "delivery":
            agent.counters["deliveries"] += 1
            agent.lat_neigh.add(now - (epoch + msg.t))
            recent_d.append((msg.tick, msg, now))
            if latest_d is None or msg.t >= latest_d[0].t:  # type: ignore[attr-defined]
                latest_d = (msg, now)
            else:
                agent.counters["stale"] += 1

    while last is None or k <= last:
        ticker.sleep_until(k)
        t = k * dt
        while (item := node.inbox.get(0)) is not None:
            absorb(item)
        sent_at[k] = time.time()
        if len(predicted) > 512:
            for old in sorted(predicted)[:-256]:
                predicted.pop(old)
        if len(sent_at) > 256:
            for old in sorted(sent_at)[:-64]:
                sent_at.pop(old)
        # the sensor is sampled now; ζ(k) normally left at the end of tick k − 1 (below)
        agent.publish_sensor(k, t)
        if estimate_sent < k:
            agent.publish_estimate(k, t)
            estimate_sent = k
        if last is not None and k >= last:
            agent.pub_tel.put(agent.telemetry(k, t))
            break
        deadline = ticker.due(k) + wait_s
        while latest_m is None or latest_m[0] < k or latest_d is None or latest_d[0].tick < k:  # type: ignore[attr-defined]
            left = deadline - time.time()
            if left <= 0:
                break
            item = node.inbox.get(left)
            if item is not None:
                absorb(item)
        now = time.time()
        y_pred = agent.swarm.Y[0] @ agent.z[0]  # the innovation readout: ỹ = y^c − y_pred
        predicted[k] = y_pred
        adversary_gone = not node.alive.is_alive("adversary") and (latest_m is not None or now - t_begin > sensor_hold_s)
        if latest_m is not None and not adversary_gone and now - latest_m[2] <= sensor_hold_s:
            agent.fallback = False
            j = latest_m[0]
            if j == k:
                yc = latest_m[1]
            elif late_innovation and j > used_tick and j in predicted and k - j <= stale_ticks:
                # y^c of an earlier tick j (it came after this tick's wait): apply its
                # innovation y^c(j) − ŷ(j) once, now
                yc = y_pred + (latest_m[1] - predicted[j])
                agent.counters["late_measurements"] = agent.counters.get("late_measurements", 0) + 1
            else:
                # a held raw y^c(j < k) would be compared with this tick's estimate, which
                # destabilises a fast observer (agent 6 of Case 1 at 200 Hz) under a one-tick
                # delay:
                # nothing new, or too old: predict only this tick (ỹ = 0)
                yc = y_pred
                agent.counters["stale_measurement_ticks"] = agent.counters.get("stale_measurement_ticks", 0) + 1
            used_tick = max(used_tick, j)
        elif not adversary_gone and (latest_m is not None or now - t_begin <= sensor_hold_s) and (
            latest_m is None or now - latest_m[2] <= sensor_hold_s
        ):
            yc = y_pred  # not yet a y^c: predict only
            agent.counters["stale_measurement_ticks"] = agent.counters.get("stale_measurement_ticks", 0) + 1
        else:
            # the adversary's token is gone, or no y^c for --sensor-timeout (1 s): the raw sensor
            # (an occasional late y^c is not a reason: the jump by y^a would kick the estimator)
            yc = agent.swarm.output(agent.z)[0]
            agent.fallback = True
            agent.counters["fallback_ticks"] += 1
        if agent.fallback != was_fallback and (latest_m is not None or not agent.fallback):
            log(node.who, "no y^c from the adversary: using the raw sensor" if agent.fallback else "y^c is back")
            was_fallback = agent.fallback
        # the newest delivery stamped at or before this tick: an agent running behind the wall
        # clock must not hear its neighbours' and the leader's future states
        dl = None
        for dk, dmsg, drecv in reversed(recent_d):
            if dk <= k:
                if now - drecv <= net_hold_s or dk == k:
                    dl = dmsg
                break
        if dl is None:
            agent.counters["net_timeouts"] += 1
            agent.topology = ""
        else:
            agent.topology = dl.topology  # type: ignore[attr-defined]
        tel = agent.step(k, t, yc, dl, telemetry=k % every == 0)
        # ζ(k + 1) is known now: send it at once, stamped k + 1, so netem holds it when tick k + 1
        # begins (a time-triggered network: a state is delivered in the slot it belongs to)
        agent.publish_estimate(k + 1, t + dt)
        estimate_sent = k + 1
        if tel is not None:
            agent.pub_tel.put(tel)
        ticker.finished(k)
        agent.status(k, t)
        k += 1
        behind = ticker.current() - k
        if behind > 50:  # stalled (SIGSTOP, overload): skip ahead rather than replay
            agent.counters["skipped_ticks"] = agent.counters.get("skipped_ticks", 0) + behind
            k += behind
    agent.status(k, k * dt, force=True)
