"""A run's timing, settled once: its step, its sample grid, its last tick, and (realtime) its epoch.

Every process of a swarm and ``phalanx up`` build one :class:`RunTiming` from the same inputs
(the scenario's ``timing``, ``--mode``, ``--rate``, ``--sample``, ``--duration``) and pass it in;
nothing else converts a rate to a step or a duration to a tick. At ``--rate auto`` the rate is not
known until the swarm's lockstep probe has run: ``phalanx up`` (or the compose router) then fixes
it and the epoch, and broadcasts both as one :class:`phalanx.core.wire.EpochMsg`, which
:meth:`RunTiming.started` turns into the run's timing.

The scenario itself is never rewritten with the run's dt: the realtime step is the rate's, the
scenario keeps its own ``timing.dt`` (the reference a design or ``phalanx simulate`` starts from),
and every computation that depends on the step takes it from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

from phalanx.core.errors import PhalanxError
from phalanx.core.scenario import sample_every

if TYPE_CHECKING:
    from phalanx.core.scenario import Timing
    from phalanx.core.wire import EpochMsg

Mode = Literal["lockstep", "realtime"]

PROBE_TICKS = 300  # --rate auto: lockstep ticks of the probe (at the scenario's dt)
RATE_TOLERANCE = 1e-9  # two rates this close (relative) are the same rate
SOURCES = {"up": "`phalanx up`", "router": "the Zenoh router (phalanx-zenoh-router)"}  # EpochMsg.source


class TimingError(PhalanxError):
    """The run's timing cannot be settled (an epoch of another rate, no rate where one is needed)."""


@dataclass(frozen=True)
class RunTiming:
    """The timing of one run as every process of it sees it.

    ``dt`` is the step the processes tick at: the scenario's own (lockstep, or realtime without a
    rate) or ``1 / rate``. ``every`` is the sample grid in ticks (telemetry, attack truth), from
    ``--sample`` or the scenario's ``sample_s``, every tick when a tick is longer
    (:func:`phalanx.core.scenario.sample_every`). ``last_tick`` is ``round(duration / dt)``, None
    to run on. ``epoch`` (Unix seconds of tick 0) is known once the run has started (realtime).
    """

    mode: Mode
    dt: float
    every: int
    last_tick: int | None
    scenario_dt: float  # the scenario's own timing.dt
    sample_asked: float  # --sample, else the scenario's sample_s
    duration: float | None  # --duration (None: run on)
    rate_given: bool = False  # a rate was given (--rate HZ) or picked (--rate auto): dt = 1/rate
    epoch: float | None = None
    probe_ticks_per_s: float | None = None  # --rate auto: what the lockstep probe sustained

    # ---- building ----------------------------------------------------------------------------
    @classmethod
    def of(
        cls,
        timing: Timing,
        *,
        mode: Mode = "lockstep",
        rate: float | Literal["auto"] | None = None,
        sample_s: float | None = None,
        duration_s: float | None = None,
    ) -> RunTiming:
        """The timing of a run of a scenario whose ``timing`` is given. ``rate`` (Hz) counts in
        realtime only (None: the scenario's dt; ``"auto"``: the scenario's dt until the epoch brings
        the rate the probe led to, :meth:`started`)."""
        base = cls(
            mode=mode,
            dt=timing.dt,
            every=1,
            last_tick=None,
            scenario_dt=timing.dt,
            sample_asked=sample_s if sample_s is not None else timing.sample_s,
            duration=duration_s,
        )
        return base.at_rate(float(rate) if mode == "realtime" and isinstance(rate, (int, float)) else None)

    def at_rate(self, rate_hz: float | None) -> RunTiming:
        """The same run ticking at ``rate_hz`` (None: at the scenario's own dt), its sample grid
        and last tick recomputed."""
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
            raise TimingError(f"a rate must be a positive number of ticks per second, not {rate_hz!r}")
        dt = 1.0 / rate_hz if rate_hz is not None else self.scenario_dt
        return replace(
            self,
            dt=dt,
            every=sample_every(self.sample_asked, dt),
            last_tick=None if self.duration is None else int(round(self.duration / dt)),
            rate_given=rate_hz is not None,
        )

    def probe(self) -> RunTiming:
        """The ``--rate auto`` probe's timing: lockstep at the scenario's dt, PROBE_TICKS ticks."""
        return replace(
            self, mode="lockstep", duration=PROBE_TICKS * self.scenario_dt, epoch=None, probe_ticks_per_s=None
        ).at_rate(None)

    def started(self, msg: EpochMsg, *, probing: bool) -> RunTiming:
        """The run's timing once ``phalanx up`` has fixed its epoch (``msg``). A process at
        ``--rate auto`` (``probing``) takes the rate from it; any other must already tick at it
        (a swarm whose processes tick at two rates would compute nonsense, quietly)."""
        if probing:
            if msg.rate_hz is None:
                raise TimingError(
                    "--rate auto: the epoch came without a rate (a router given no --scenario picks none): "
                    "give every process --rate HZ"
                )
            return replace(self.at_rate(msg.rate_hz), epoch=msg.epoch, probe_ticks_per_s=msg.probe_ticks_per_s)
        if msg.dt is not None and not math.isclose(msg.dt, self.dt, rel_tol=RATE_TOLERANCE):
            raise TimingError(
                f"the epoch from {SOURCES[msg.source]} is for a run at {msg.rate_hz:g} Hz (dt = {msg.dt:g} s) but this "
                f"process ticks at {self.rate_hz:g} Hz (dt = {self.dt:g} s): give every process the same --rate"
            )
        return replace(self, epoch=msg.epoch, probe_ticks_per_s=msg.probe_ticks_per_s)

    def with_epoch(self, epoch: float) -> RunTiming:
        """An epoch given (``--epoch``) or taken from this process's clock."""
        return replace(self, epoch=epoch)

    # ---- reading -----------------------------------------------------------------------------
    @property
    def rate_hz(self) -> float:
        """Ticks per second of simulated time (in realtime, also of wall time)."""
        return 1.0 / self.dt

    @property
    def sample_s(self) -> float:
        """The sample period the grid makes: ``every`` ticks."""
        return self.every * self.dt

    @property
    def end_s(self) -> float | None:
        """The time of the last tick (None: the run goes on)."""
        return None if self.last_tick is None else self.last_tick * self.dt

    @property
    def retimed(self) -> bool:
        """The run's step is not the scenario's (a realtime rate)."""
        return not math.isclose(self.dt, self.scenario_dt, rel_tol=RATE_TOLERANCE)

    def t(self, k: int) -> float:
        """The time of tick k."""
        return k * self.dt

    def tick_at(self, t: float) -> int:
        """The tick of time ``t`` (the nearest)."""
        return int(round(t / self.dt))

    def on_grid(self, k: int) -> bool:
        """Tick k is sampled: on the grid, or the last tick."""
        return k % self.every == 0 or (self.last_tick is not None and k >= self.last_tick)
