"""The start of a realtime run: its rate (``--rate auto``) and its shared epoch.

Realtime processes tick from one epoch; someone has to fix it once they are all up, and, at
``--rate auto``, first time a short lockstep probe of the very processes of the run (each runs
:data:`~phalanx.core.timing.PROBE_TICKS` lockstep ticks under the run id ``<run>-probe``) and
pick 0.15 of the tick rate it sustained (:func:`auto_rate`). ``phalanx up`` plays that part on one machine; the compose
router (``phalanx-zenoh-router --scenario S``) plays it in containers. Both use :class:`Conductor`.
It broadcasts the :class:`~phalanx.core.wire.EpochMsg` (epoch, rate, dt, the probe's result) on
``epoch`` every half second.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Literal

import orjson

from phalanx.core import wire
from phalanx.core.timing import PROBE_TICKS, RunTiming
from phalanx.shell.context import probe_run
from phalanx.shell.node import CountedPublisher, Node

# Realtime keeps its deadlines (< 1 % misses) up to about this share of the lockstep tick rate of
# the same processes: lockstep waits for every message, a realtime agent must have them within
# --input-wait (0.8) of a period and finish its tick before the next, scheduling delays included.
# Measured with bench/bench_processes.py (its realtime rate table, 2 cores): 0.23 quiet (70 Hz
# sustained, probe 301 ticks/s), 0.19 and 0.29 with a CPU hog on two days, 0.37 on an earlier day.
REALTIME_SHARE = 0.3
HEADROOM = 2.0  # and --rate auto stays this far below that: the machine's load changes under a run


def auto_rate(probe_ticks_per_s: float) -> float:
    """The realtime rate for a swarm whose lockstep probe ran at ``probe_ticks_per_s``: 2x below
    what realtime sustains (REALTIME_SHARE of it), i.e. 0.15 of it, rounded down to a multiple of
    10 Hz (of 1 Hz below 20 Hz), between 5 and 1000 Hz."""
    if not math.isfinite(probe_ticks_per_s) or probe_ticks_per_s <= 0:
        return 10.0
    target = probe_ticks_per_s * REALTIME_SHARE / HEADROOM
    r = math.floor(target / 10) * 10 if target >= 20 else math.floor(target)
    return float(min(1000, max(5, r)))


class Probe:
    """Times the ``--rate auto`` probe: netem's topology messages of the probe run, one per tick."""

    def __init__(self, node: Node):
        import zenoh

        self.arrivals: list[tuple[int, float]] = []

        def cb(sample: Any) -> None:
            try:
                self.arrivals.append((int(orjson.loads(sample.payload.to_bytes())["tick"]), time.perf_counter()))
            except Exception:  # noqa: BLE001 - not a topology message: not a tick
                pass

        node.keep(
            node.session.declare_subscriber(
                wire.topology_key(probe_run(node.run)), zenoh.handlers.Callback(cb, indirect=False)
            )
        )

    def ticks(self) -> int:
        return max((k for k, _ in self.arrivals), default=0)

    def done(self) -> bool:
        return self.ticks() >= PROBE_TICKS

    def rate(self) -> float:
        """Ticks per second after the first fifth (start-up transients), last tick included."""
        pts = sorted(p for p in self.arrivals if p[0] >= PROBE_TICKS // 5)
        if len(pts) < 2 or pts[-1][1] <= pts[0][1]:
            return math.nan
        return (pts[-1][0] - pts[0][0]) / (pts[-1][1] - pts[0][1])


class Conductor:
    """Fix (and at ``--rate auto`` measure) the rate, then the epoch once every expected process is
    alive, and broadcast them as one :class:`~phalanx.core.wire.EpochMsg`; call :meth:`poll` in a
    loop. ``timing`` is the run's (None: a router that knows no scenario and no rate: the
    processes tick at their own dt); ``epoch`` a given one or None."""

    def __init__(
        self,
        node: Node,
        timing: RunTiming | None,
        *,
        auto: bool = False,
        expected: list[tuple[str, str]],
        epoch: float | None = None,
        delay_s: float = 1.0,
        start_timeout_s: float = 120.0,
        on_rate: Callable[[RunTiming], None] | None = None,
        source: Literal["up", "router"] = "up",
    ):
        if auto and timing is None:
            raise ValueError("--rate auto needs the run's timing (the scenario)")
        self.node = node
        self.timing = timing
        self.expected = expected
        self.delay_s = delay_s
        self.start_timeout_s = start_timeout_s
        self.source: Literal["up", "router"] = source
        self.t0 = time.monotonic()
        self.probe = Probe(node) if auto else None
        self.rate_known = not auto
        self.auto: dict[str, float] = {}
        self.epoch: float | None = epoch if self.probe is None else None
        self._given_epoch = epoch
        self._on_rate = on_rate  # called once the probe has picked the rate, before the epoch is fixed
        self._pub: CountedPublisher = node.publisher(wire.epoch_key(node.run))
        self._last_put = 0.0

    @property
    def rate_hz(self) -> float | None:
        """The run's rate once known (None: not yet, or a router that knows none)."""
        return self.timing.rate_hz if self.timing is not None and self.rate_known else None

    def message(self) -> wire.EpochMsg:
        assert self.epoch is not None
        t = self.timing
        return wire.EpochMsg(
            source=self.source,
            epoch=self.epoch,
            rate_hz=t.rate_hz if t is not None else None,
            dt=t.dt if t is not None else None,
            probe_ticks_per_s=t.probe_ticks_per_s if t is not None else None,
            probe_ticks=PROBE_TICKS if self.auto else None,
        )

    def poll(self) -> str | None:
        """Advance; returns a one-line error when the start failed (nothing alive, no probe)."""
        now = time.monotonic()
        if not self.rate_known and self.probe is not None and self.timing is not None:
            if self.probe.done():
                measured = self.probe.rate()
                self.timing = replace(
                    self.timing.at_rate(auto_rate(measured)),
                    probe_ticks_per_s=measured if math.isfinite(measured) else None,
                )
                self.rate_known = True
                self.auto = {
                    "probe_ticks_per_s": measured,
                    "probe_ticks": float(PROBE_TICKS),
                    "rate_hz": self.timing.rate_hz,
                }
                if self._on_rate is not None:
                    self._on_rate(self.timing)
            elif now - self.t0 > self.start_timeout_s:
                return (
                    f"--rate auto: the probe did not finish within {self.start_timeout_s:g} s "
                    f"({self.probe.ticks()} of {PROBE_TICKS} ticks)"
                )
        if self.epoch is None and self.rate_known:
            snap = self.node.alive.snapshot()
            if all(w in snap for w in self.expected):
                self.epoch = self._given_epoch if self._given_epoch is not None else time.time() + self.delay_s
            elif now - self.t0 > self.start_timeout_s:
                missing = [f"{r}/{i}" for r, i in self.expected if (r, i) not in snap]
                return f"not alive after {self.start_timeout_s:g} s: {', '.join(missing)}"
        if self.epoch is not None:
            if self.timing is not None and self.timing.epoch is None:
                self.timing = self.timing.with_epoch(self.epoch)
            if now - self._last_put > 0.5:
                self._last_put = now
                self._pub.put(wire.encode(self.message()))
        return None
