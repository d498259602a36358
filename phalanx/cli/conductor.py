"""The start of a realtime run: its rate (``--rate auto``) and its shared epoch.

Realtime processes tick from one epoch; someone has to fix it once they are all up, and, at
``--rate auto``, first time a short lockstep probe of the very processes of the run (each runs
:data:`~phalanx.shell.context.PROBE_TICKS` lockstep ticks under the run id ``<run>-probe``) and
pick 0.15 of the tick rate it sustained (:func:`auto_rate`). ``phalanx up`` plays that part on one machine; the compose
router (``phalanx-zenoh-router --scenario S``) plays it in containers. Both use :class:`Conductor`.
It broadcasts ``status/up/0`` with ``stats = {"epoch", "rate_hz"}`` every half second.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import orjson

from phalanx.core import wire
from phalanx.shell.context import PROBE_TICKS, probe_run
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
    alive; call :meth:`poll` in a loop. ``rate`` is Hz or "auto"; ``epoch`` a given one or None."""

    def __init__(
        self,
        node: Node,
        *,
        rate: float | str,
        expected: list[tuple[str, str]],
        epoch: float | None = None,
        delay_s: float = 1.0,
        start_timeout_s: float = 120.0,
        on_rate: Callable[[float], None] | None = None,
    ):
        self.node = node
        self.expected = expected
        self.delay_s = delay_s
        self.start_timeout_s = start_timeout_s
        self.t0 = time.monotonic()
        self.probe = Probe(node) if rate == "auto" else None
        self.rate_hz: float | None = None if rate == "auto" else float(rate)
        self.auto: dict[str, float] = {}
        self.epoch: float | None = epoch if self.probe is None else None
        self._given_epoch = epoch
        self._on_rate = on_rate  # called once the probe has picked the rate, before the epoch is fixed
        self._pub: CountedPublisher = node.publisher(wire.status_key(node.run, "up", 0))
        self._last_put = 0.0

    def poll(self) -> str | None:
        """Advance; returns a one-line error when the start failed (nothing alive, no probe)."""
        now = time.monotonic()
        if self.rate_hz is None and self.probe is not None:
            if self.probe.done():
                measured = self.probe.rate()
                self.rate_hz = auto_rate(measured)
                self.auto = {"probe_ticks_per_s": measured, "probe_ticks": float(PROBE_TICKS), "rate_hz": self.rate_hz}
                if self._on_rate is not None:
                    self._on_rate(self.rate_hz)
            elif now - self.t0 > self.start_timeout_s:
                return (
                    f"--rate auto: the probe did not finish within {self.start_timeout_s:g} s "
                    f"({self.probe.ticks()} of {PROBE_TICKS} ticks)"
                )
        if self.epoch is None and self.rate_hz is not None:
            snap = self.node.alive.snapshot()
            if all(w in snap for w in self.expected):
                self.epoch = self._given_epoch if self._given_epoch is not None else time.time() + self.delay_s
            elif now - self.t0 > self.start_timeout_s:
                missing = [f"{r}/{i}" for r, i in self.expected if (r, i) not in snap]
                return f"not alive after {self.start_timeout_s:g} s: {', '.join(missing)}"
        if self.epoch is not None and now - self._last_put > 0.5:
            self._last_put = now
            t = max(0.0, time.time() - self.epoch)
            self._pub.put(
                wire.encode(wire.StatusMsg(role="up", t=t, stats={"epoch": self.epoch, "rate_hz": self.rate_hz or 0.0}))
            )
        return None
