"""What a realtime agent feeds its controller at tick k, given what arrived when: pure logic.

A realtime agent samples its sensor at t_k, sends y_i(t_k) through the adversary and waits at most
a fraction of the period for y^c_i(t_k) and for netem's delivery of slot k. What it then uses is
decided here, from the arrivals (tick, value, receive time) and the clock reading, so the same
rules run in the agent process and in the simulator (:func:`phalanx.core.netsim.simulate_arrivals`),
and are unit-tested without processes:

- y^c(k) in hand: use it.
- only an earlier y^c(j), j < k (it came after its own tick's wait, or y^c(k) was lost): hold its
  innovation ỹ(j) = y^c(j) − ŷ(j) — this tick's input is ŷ(k) + ỹ(j) — until a newer one comes,
  for at most ``stale_ticks``; then predict only (ỹ = 0). Holding the innovation is the
  zero-order hold of the sampled-data correction the loop is designed for, stretched over the
  missing samples. The two alternatives both fail: holding the raw y^c(j) and comparing it with
  this tick's estimate puts the plant's motion since t_j into ỹ (it destabilised agent 6 of Case 1
  at 200 Hz under a one-tick delay), and predicting only (ỹ = 0 on every tick without fresh data)
  divides the observer's gain by the share of ticks that have it: with 80 % of the y^c lost,
  Case 1's open-loop-unstable agents diverge (E(10) ≈ 2e8 at dt = 1 ms, against 0.93 when the
  innovation is held; :func:`phalanx.core.netsim.simulate_arrivals` reproduces both).
- no y^c yet at start-up: predict only; the adversary's liveliness token gone, or nothing for
  ``sensor_hold_s``: the raw sensor (``fallback``; an occasional late y^c is not a reason — the
  jump by y^a would kick the estimator).
- the neighbours and leaders: the newest delivery stamped at or before k (an agent running behind
  must not hear the future), if it is this slot's or younger than ``net_hold_s``; else none (every
  link of the tick counts as dropped).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

Source = Literal["measured", "held", "predict", "raw"]

INPUT_WAIT = 0.8  # the share of the period a realtime agent waits for its inputs (``--input-wait``)


@dataclass(frozen=True)
class PolicyConfig:
    """The agent's patience, in seconds and ticks (defaults as a realtime agent uses them)."""

    dt: float
    sensor_hold_s: float = 1.0  # no y^c for this long: fall back to the raw sensor
    net_hold_s: float | None = None  # a delivery older than this is not used (default max(0.25 s, 20 dt))
    stale_ticks: int | None = None  # a late y^c older than this many ticks is not used (default max(2, 0.02 s / dt))
    hold_innovation: bool = True  # False: predict only on a tick without fresh y^c (for comparison)

    @property
    def net_hold(self) -> float:
        return self.net_hold_s if self.net_hold_s is not None else max(0.25, 20 * self.dt)

    @property
    def stale(self) -> int:
        return self.stale_ticks if self.stale_ticks is not None else max(2, int(round(0.02 / self.dt)))


@dataclass(frozen=True)
class TickInputs:
    """The inputs of one tick: the y^c the controller sees, the delivery it hears, and why."""

    yc: np.ndarray
    delivery: Any | None
    source: Source

    @property
    def fallback(self) -> bool:
        return self.source == "raw"


@dataclass
class InputPolicy:
    """Arrivals in (:meth:`measured`, :meth:`delivered`), one :class:`TickInputs` per tick out.

    Times are seconds on one clock (the caller's); ``start_s`` is when the agent began ticking.
    ``counters`` counts what happened (``measured``, ``deliveries``, ``stale``,
    ``late_measurements`` (a y^c first used after its tick), ``held_innovation_ticks``,
    ``stale_measurement_ticks`` (predict only), ``fallback_ticks``, ``net_timeouts``).
    """

    cfg: PolicyConfig
    start_s: float
    counters: dict[str, int] = field(default_factory=dict)
    _m: tuple[int, np.ndarray, float] | None = None  # newest y^c: (tick, value, receive time)
    _d: deque[tuple[int, Any, float]] = field(default_factory=lambda: deque(maxlen=256))
    _newest_d: int = -1
    _predicted: dict[int, np.ndarray] = field(default_factory=dict)
    _used: int = -1

    def __post_init__(self) -> None:
        for c in (
            "measured",
            "deliveries",
            "stale",
            "late_measurements",
            "held_innovation_ticks",
            "stale_measurement_ticks",
            "fallback_ticks",
            "net_timeouts",
        ):
            self.counters.setdefault(c, 0)

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    # ---- arrivals ----------------------------------------------------------------------------
    def measured(self, tick: int, yc: np.ndarray, recv_s: float) -> bool:
        """y^c(tick) arrived at recv_s; False when it is older than one already held (stale)."""
        self._count("measured")
        if self._m is None or tick >= self._m[0]:
            self._m = (tick, np.asarray(yc, float), recv_s)
            return True
        self._count("stale")
        return False

    def delivered(self, tick: int, delivery: Any, recv_s: float) -> bool:
        """netem's delivery for slot ``tick`` arrived at recv_s; False when older than the newest."""
        self._count("deliveries")
        self._d.append((tick, delivery, recv_s))
        if tick >= self._newest_d:
            self._newest_d = tick
            return True
        self._count("stale")
        return False

    def complete(self, k: int) -> bool:
        """Both of tick k's inputs are in (the agent may stop waiting)."""
        return self._m is not None and self._m[0] >= k and self._newest_d >= k

    @property
    def latest_measured_tick(self) -> int | None:
        return None if self._m is None else self._m[0]

    # ---- the decision ------------------------------------------------------------------------
    def inputs(self, k: int, now_s: float, y_pred: np.ndarray, y_raw: np.ndarray, adversary_alive: bool) -> TickInputs:
        """The inputs of tick k at time now_s; ``y_pred`` is the estimator's readout ŷ(k)
        (so ỹ = y^c − ŷ), ``y_raw`` the true sensor (the fallback)."""
        cfg = self.cfg
        self._predicted[k] = np.asarray(y_pred, float)
        if len(self._predicted) > 512:
            for old in sorted(self._predicted)[:-256]:
                del self._predicted[old]
        m = self._m
        gone = not adversary_alive and (m is not None or now_s - self.start_s > cfg.sensor_hold_s)
        source: Source
        if m is not None and not gone and now_s - m[2] <= cfg.sensor_hold_s:
            j = m[0]
            if j == k:
                yc, source = m[1], "measured"
            elif cfg.hold_innovation and j < k and j in self._predicted and k - j <= cfg.stale:
                yc, source = y_pred + (m[1] - self._predicted[j]), "held"
                self._count("held_innovation_ticks")
                if j > self._used:
                    self._count("late_measurements")
            else:
                yc, source = np.asarray(y_pred, float), "predict"
                self._count("stale_measurement_ticks")
            self._used = max(self._used, j)
        elif m is None and not gone and now_s - self.start_s <= cfg.sensor_hold_s:
            yc, source = np.asarray(y_pred, float), "predict"  # not yet a y^c: predict only
            self._count("stale_measurement_ticks")
        else:
            yc, source = np.asarray(y_raw, float), "raw"
            self._count("fallback_ticks")
        return TickInputs(yc, self._delivery(k, now_s), source)

    def _delivery(self, k: int, now_s: float) -> Any | None:
        for dk, msg, recv in reversed(self._d):
            if dk <= k:
                if dk == k or now_s - recv <= self.cfg.net_hold:
                    return msg
                break
        self._count("net_timeouts")
        return None
