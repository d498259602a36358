"""One follower, pure: the plant ("the hardware") and the resilient controller, and its messages.

:class:`AgentLogic` holds the local state z of follower i and steps it with
:meth:`phalanx.core.dynamics.Swarm.step` — the control law of ``phalanx simulate``, as a batch of
one. It validates what the agent receives (y^c from the adversary, netem's deliveries) against the
scenario and builds what it sends (sensor, estimate, telemetry) as wire messages. No Zenoh, no
clock: :mod:`agents.node` feeds it. With ``sensor_noise`` its sensor message carries the noisy
reading (:mod:`phalanx.core.noise`, drawn by tick as the simulator draws it); with ``detector`` it
runs the detector on every tick's innovation and reports the alarms in its telemetry.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from phalanx.core import wire
from phalanx.core.detection import DetectorBank
from phalanx.core.dynamics import Swarm
from phalanx.core.gains import Design
from phalanx.core.noise import SensorNoise
from phalanx.core.scenario import Scenario


class AgentLogic:
    """The state and the step of follower ``ident``."""

    def __init__(self, sc: Scenario, design: Design, method: str, dt: float, ident: int):
        self.sc = sc
        self.i = ident
        self.method = method
        self.dt = dt
        self.swarm = Swarm(design, method, ids=[ident], dt=dt)
        self.z = self.swarm.z0.copy()
        self.p = self.swarm.layout.p
        self.r = self.swarm.layout.r
        self.known_src = (set(sc.follower_ids) | set(sc.leader_ids)) - {ident}
        self.topology = ""
        self.fallback = False
        self.diverged = 0
        # the sensor's noise (drawn by tick, as the simulator draws it) and the residual detector
        self.noise = SensorNoise.of(sc)
        self.detector = DetectorBank.of(sc, self.swarm, self.noise)
        th = self.detector.threshold() if self.detector is not None else float("nan")
        self.threshold = th if np.isfinite(th) else None
        self.k = 0  # the tick of the state z (advanced by step)
        self.statistic: float | None = None
        self.alarm = False
        self.alarms = 0
        self._alarm_ticks: list[int] = []

    # ---- messages in: a validated message addressed to this agent, or the reason it is not ----
    def parse_measured(self, payload: bytes) -> wire.MeasuredMsg | str:
        try:
            msg = wire.decode(payload, wire.MeasuredMsg)
        except wire.BadMessage as err:
            return str(err)
        if msg.agent != self.i:
            return f"for agent {msg.agent}, not {self.i}"
        if len(msg.yc) != self.p:
            return f"yc has {len(msg.yc)} entries, expected {self.p}"
        return msg

    def parse_delivery(self, payload: bytes) -> wire.DeliveryMsg | str:
        try:
            msg = wire.decode(payload, wire.DeliveryMsg)
        except wire.BadMessage as err:
            return str(err)
        if msg.agent != self.i:
            return f"for agent {msg.agent}, not {self.i}"
        for li in msg.inputs:
            if li.src not in self.known_src:
                return f"input from unknown source {li.src}"
            if len(li.state) != self.r or not (li.weight > 0):
                return f"input from {li.src}: bad state size or weight"
        return msg

    # ---- the step ------------------------------------------------------------------------------
    def neighbour_sum(self, delivery: wire.DeliveryMsg | None) -> tuple[np.ndarray, float]:
        """s_i = Σ a_ij ζ_j + Σ a_ik x_k and d_i = Σ a_ij + Σ a_ik of what was delivered."""
        s = np.zeros(self.r)
        d = 0.0
        if delivery is not None:
            for li in delivery.inputs:
                s = s + li.weight * np.asarray(li.state, float)
                d += li.weight
        return s, d

    def predicted_output(self) -> np.ndarray:
        """ŷ = C x̂ + ŷ^a at this tick: the innovation is ỹ = y^c − ŷ."""
        return self.swarm.Y[0] @ self.z[0]

    def output(self) -> np.ndarray:
        """What the sensor reads at the state's tick: y_i, plus its noise when there is any."""
        return self.sensed(self.k)

    def sensed(self, k: int) -> np.ndarray:
        """The sensor's reading of tick k (the state must be at tick k): y_i(t_k) + v_ik."""
        y = self.swarm.output(self.z)[0]
        return y if self.noise is None else y + self.noise.at(self.i, k)

    def set_inputs_seen(self, delivery: wire.DeliveryMsg | None, *, fallback: bool) -> None:
        """What the telemetry of this tick reports: the topology heard and whether y^c was missing."""
        self.fallback = fallback
        self.topology = delivery.topology if delivery is not None else ""

    def step(self, t: float, yc: np.ndarray, delivery: wire.DeliveryMsg | None) -> None:
        """Advance one tick from t with held y^c and the delivered neighbour states."""
        s, d = self.neighbour_sum(delivery)
        k = int(round(t / self.dt))
        if self.detector is not None:
            self.detect(k, np.asarray(yc, float) - self.predicted_output())
        with np.errstate(over="ignore", invalid="ignore"):
            self.z = self.swarm.step(t, self.z, np.asarray(yc, float)[None], s[None], np.array([d]))
        self.k = k + 1
        if not np.all(np.isfinite(self.z)):
            self.diverged += 1

    def detect(self, k: int, y_tilde: np.ndarray) -> None:
        """Tick k's innovation ỹ_k through the detector (the simulator's step, a batch of one)."""
        assert self.detector is not None
        with np.errstate(over="ignore", invalid="ignore"):
            st = self.detector.step(k, y_tilde[None])
        g = float(st.statistic[0])
        self.statistic = g if np.isfinite(g) else None
        self.alarm = bool(st.alarm[0])
        if self.alarm:
            self.alarms += 1
            self._alarm_ticks.append(k)

    # ---- messages out --------------------------------------------------------------------------
    def sensor(self, k: int, t: float) -> bytes:
        return wire.encode_fields(wire.SensorMsg, agent=self.i, tick=k, t=t, y=self.sensed(k).tolist())

    def estimate(self, k: int, t: float) -> bytes:
        return wire.encode_fields(wire.EstimateMsg, agent=self.i, tick=k, t=t, zeta=self.swarm.zeta(self.z)[0].tolist())

    def telemetry(self, k: int, t: float, counters: dict[str, Any]) -> bytes:
        """The evaluation record of the state *at* tick k."""
        sw, z = self.swarm, self.z
        return wire.encode_fields(
            wire.TelemetryMsg,
            agent=self.i,
            tick=k,
            t=t,
            method=self.method,
            y=sw.output(z)[0].tolist(),
            yh=sw.formation_output(z)[0].tolist(),
            zeta=sw.zeta(z)[0].tolist(),
            xhat=sw.block(z, "xhat").tolist(),
            ya_hat=sw.attack_estimate(z)[0].tolist(),
            eps_hat=sw.block(z, "eps_hat").tolist(),
            u=sw.control(z)[0].tolist(),
            topology=self.topology,
            fallback=self.fallback,
            counters=dict(counters),
            **self._detector_fields(),
        )

    def _detector_fields(self) -> dict[str, Any]:
        """The detector's part of a telemetry record (none without a detector); the alarm ticks
        it lists are not listed again."""
        if self.detector is None:
            return {}
        ticks, self._alarm_ticks = self._alarm_ticks, []
        return {
            "detector": self.detector.kind,
            "statistic": self.statistic,
            "alarm": self.alarm,
            "threshold": self.threshold,
            "alarms": self.alarms,
            "alarm_ticks": ticks,
        }
