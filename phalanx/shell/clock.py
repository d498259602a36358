"""Clocks of the shell: the realtime ticker, the shared epoch, a process's own load, latencies.

The core reads no clock; everything here does. A realtime process ticks on the wall clock from an
epoch every process shares (``phalanx up`` broadcasts it): tick k is due at epoch + k·dt. Each
process measures its own load (:class:`Load`): deadline misses and CPU time per tick over a
sliding window, so an overloaded run says so within a second instead of quietly diverging.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from phalanx.core.timing import RunTiming

LOAD_WINDOW_S = 0.5  # the window over which a process judges its own load
WARMUP_S = 1.0  # the first second of ticking is not judged (the first messages on fresh routes are slow)
OVERRUN_MISS_RATIO = 0.05  # more misses than this in the window: the process cannot keep its rate


class Ticker:
    """Realtime ticks on the wall clock: tick k is due at epoch + k·dt."""

    def __init__(
        self,
        epoch: float,
        dt: float,
        *,
        clock: Callable[[], float] | None = None,
        sleep: Callable[[float], None] | None = None,
    ):
        self.epoch = epoch
        self.dt = dt
        self.clock = clock if clock is not None else time.time  # the wall clock (or a test's fake one)
        self._sleep = sleep if sleep is not None else time.sleep
        self.load = Load(dt, clock=clock)

    @classmethod
    def of(cls, timing: RunTiming) -> Ticker:
        """The ticker of a started realtime run (its epoch fixed: :meth:`RunTiming.started`)."""
        if timing.epoch is None:
            raise ValueError("a realtime run ticks from an epoch; this timing has none yet")
        return cls(timing.epoch, timing.dt)

    @property
    def misses(self) -> int:
        return self.load.misses

    @property
    def ticks(self) -> int:
        return self.load.ticks

    def current(self) -> int:
        return max(0, int(math.floor((self.clock() - self.epoch) / self.dt)))

    def due(self, k: int) -> float:
        return self.epoch + k * self.dt

    def sleep_until(self, k: int, stop: threading.Event | None = None) -> None:
        # no spinning: a dozen processes on two cores would spend their CPU spinning; Linux
        # hrtimers wake a sleep within ~0.1 ms
        target = self.due(k)
        while True:
            left = target - self.clock()
            if left <= 0 or (stop is not None and stop.is_set()):
                return
            self._sleep(left)

    def finished(self, k: int) -> bool:
        """Tick k's work is done; True when it missed its deadline (the start of tick k + 1)."""
        missed = self.clock() > self.due(k + 1)
        self.load.tick(missed)
        return missed

    def skip_to_now(self, k: int) -> int:
        """The tick to work on next: k, or the current one when k is already past (newest wins:
        a process that fell behind never works through old ticks). Skipped ticks count as missed."""
        now = self.current()
        if now > k:
            self.load.skipped(now - k)
            return now
        return k


@dataclass(frozen=True)
class LoadReport:
    """A process's load over the last window (and in total)."""

    ticks: int
    misses: int
    window_ticks: int
    window_misses: int
    cpu_per_tick_ms: float
    overrun: bool

    @property
    def window_miss_ratio(self) -> float:
        return self.window_misses / self.window_ticks if self.window_ticks else 0.0


class Load:
    """Deadline misses and CPU time per tick over a sliding window (:data:`LOAD_WINDOW_S`).

    CPU is the whole process's (``time.process_time``: every thread, Zenoh's included), so
    ``cpu_per_tick_ms`` against the period says how much of a core this process needs.
    """

    def __init__(self, dt: float, window_s: float = LOAD_WINDOW_S, *, clock: Callable[[], float] | None = None):
        self.dt = dt
        self._clock = clock
        self.window_s = window_s
        self.ticks = 0
        self.misses = 0
        self._events: deque[tuple[float, int, int]] = deque()  # (wall, ticks, misses)
        self._n = self._miss = 0  # ticks and misses in the window
        self.worked = 0  # ticks actually computed (skipped ones are not)
        self._cpu: tuple[float, float, int] | None = None  # (wall s, process CPU s, worked) at the last report
        self._cpu_per_tick_ms = math.nan
        self._last_overrun = False
        self._t0: float | None = None

    def _now(self) -> float:
        # time.time looked up at the call (a test patches it), unless a clock was given
        return self._clock() if self._clock is not None else time.time()

    def tick(self, missed: bool) -> None:
        self.worked += 1
        self._add(1, int(missed))

    def caught_up(self, n: int) -> None:
        """n missed ticks computed late, without waiting (they cost CPU: counted as worked)."""
        self.worked += n
        self._add(n, n)

    def skipped(self, n: int) -> None:
        """n ticks that were never worked on in time (the process was behind): each a miss."""
        self._add(n, n)

    def _add(self, n: int, miss: int) -> None:
        self.ticks += n
        self.misses += miss
        now = self._now()  # (vDSO: the cheapest clock here; process_time costs µs, not for every tick)
        if self._t0 is None:
            self._t0 = now
        self._events.append((now, n, miss))
        self._n += n
        self._miss += miss
        self._trim(now)

    def _trim(self, now: float) -> None:
        cut = now - self.window_s
        while self._events and self._events[0][0] < cut:
            _, n, miss = self._events.popleft()
            self._n -= n
            self._miss -= miss

    @property
    def overrun(self) -> bool:
        """More than 5 % of the ticks of the last window, and more than one, missed their deadline
        (after the first second: a run's totals count every tick, the alarm does not sound for its
        start-up). One late tick is not an overrun: at 30 Hz the window holds 15 ticks, and a
        single late finish (a scheduling hiccup of a few ms) made 6.7 % and sounded the alarm."""
        if self._t0 is None or self._now() - self._t0 < WARMUP_S:
            return False
        return self._n >= 5 and self._miss > max(1.0, OVERRUN_MISS_RATIO * self._n)

    def report(self) -> LoadReport:
        """The load now; CPU per computed tick (all threads) is averaged since the previous report
        (about a second)."""
        now = self._now()
        self._trim(now)
        cpu_s = time.process_time()
        if self._cpu is not None:
            _, c0, k0 = self._cpu
            if self.worked > k0:
                self._cpu_per_tick_ms = (cpu_s - c0) / (self.worked - k0) * 1e3
        self._cpu = (now, cpu_s, self.worked)
        return LoadReport(self.ticks, self.misses, self._n, self._miss, self._cpu_per_tick_ms, self.overrun)

    def changed(self) -> bool:
        """True once each time the overrun state flips (publish the status at once then)."""
        now = self.overrun
        flipped = now != self._last_overrun
        self._last_overrun = now
        return flipped


class Epoch:
    """The shared time origin of a realtime run (unix seconds)."""

    @staticmethod
    def parse(spec: str) -> float | None:
        """``--epoch`` as given: a number, 'now', or None for 'auto' (take it from `phalanx up`)."""
        if spec in ("auto", ""):
            return None
        if spec == "now":
            return time.time()
        return float(spec)


class Latency:
    """A bounded sample of latencies (seconds) with p50/p99 in milliseconds."""

    def __init__(self, size: int = 20000):
        self.values: deque[float] = deque(maxlen=size)

    def add(self, seconds: float) -> None:
        self.values.append(seconds)

    def stats(self, name: str) -> dict[str, float]:
        if not self.values:
            return {}
        a = np.fromiter(self.values, float)
        return {
            f"{name}_p50_ms": float(np.percentile(a, 50) * 1e3),
            f"{name}_p99_ms": float(np.percentile(a, 99) * 1e3),
        }
