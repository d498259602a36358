"""What a swarm process derives from its settings: the scenario, method, step, sample grid, design.

One definition for every role and for ``phalanx up``: the realtime step is 1/rate, telemetry and
attack truth go out on the ``--sample`` grid of ticks, and the design is read from the file
``phalanx up`` hands over (``--design``) or, when none is given, computed here (importing the
design stack: seconds of start-up per process on a small machine).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from phalanx.core.errors import PhalanxError
from phalanx.core.gains import Design
from phalanx.core.scenario import Scenario, load_scenario
from phalanx.shell.settings import NodeSettings


@dataclass(frozen=True)
class SwarmContext:
    """The run as one process sees it."""

    scenario: Scenario
    method: str
    dt: float
    every: int  # telemetry/attack truth at ticks k with k % every == 0 (and the last)
    last_tick: int | None  # None: run on
    design: Design | None
    base_dt: float  # the scenario's own dt (a realtime rate replaces it)

    @property
    def sample_s(self) -> float:
        return self.every * self.dt

    def on_grid(self, k: int) -> bool:
        return k % self.every == 0 or (self.last_tick is not None and k >= self.last_tick)

    @classmethod
    def of(cls, settings: NodeSettings, *, with_design: bool = False) -> SwarmContext:
        sc = load_scenario(settings.scenario)
        base_dt = sc.timing.dt
        method = settings.method or sc.controller.method
        rate = settings.rate if isinstance(settings.rate, float) else None
        dt = 1.0 / rate if (settings.mode == "realtime" and rate) else sc.timing.dt
        if dt != sc.timing.dt:
            sc = sc.model_copy(update={"timing": sc.timing.model_copy(update={"dt": dt})})
        sample = settings.sample if settings.sample is not None else sc.timing.sample_s
        if sample < dt * (1 - 1e-9):
            raise PhalanxError(f"--sample {sample:g} must be >= dt = {dt:g}")
        every = max(1, int(round(sample / dt)))
        last = None if settings.duration is None else int(round(settings.duration / dt))
        design = load_design(sc, settings.design) if with_design else None
        return cls(sc, method, dt, every, last, design, base_dt)


def load_design(sc: Scenario, path: Path | None) -> Design:
    """The design handed over in ``path``, else computed (the scenario's timing does not enter)."""
    if path is not None:
        from phalanx.core.handoff import design_from_payload

        try:
            data = Path(path).read_bytes()
        except OSError as err:
            raise PhalanxError(f"--design {path}: cannot read ({err.strerror or err})") from None
        return design_from_payload(data, sc, source=f"--design {path}")
    from phalanx.core.design import design

    return design(sc)

