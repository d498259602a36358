"""What a swarm process derives from its settings: the scenario, method, step, sample grid, design.

One definition for every role and for ``phalanx up``: the realtime step is 1/rate, telemetry and
attack truth go out on the ``--sample`` grid of ticks, and the design is read from the file
``phalanx up`` hands over (``--design``) or, when none is given, computed here (importing the
design stack: seconds of start-up per process on a small machine).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from phalanx.core.errors import PhalanxError
from phalanx.core.gains import Design
from phalanx.core.scenario import Scenario, load_scenario, sample_every
from phalanx.shell.node import Node
from phalanx.shell.settings import NodeSettings

PROBE_TICKS = 300  # --rate auto: lockstep ticks of the probe (at the scenario's dt)


def probe_run(run: str) -> str:
    return f"{run}-probe"


def probe_settings(settings: NodeSettings) -> NodeSettings:
    """The settings of the ``--rate auto`` probe: the same process, lockstep, PROBE_TICKS ticks,
    under a run id of its own (nothing of it reaches the run's recorder or dashboard)."""
    return settings.model_copy(
        update={"run": probe_run(settings.run), "mode": "lockstep", "rate": None, "await_for": "", "duration": None}
    )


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
    sample_given: float | None = None  # --sample
    duration: float | None = None  # --duration

    @property
    def sample_s(self) -> float:
        return self.every * self.dt

    def on_grid(self, k: int) -> bool:
        return k % self.every == 0 or (self.last_tick is not None and k >= self.last_tick)

    @classmethod
    def of(cls, settings: NodeSettings, *, with_design: bool = False) -> SwarmContext:
        """The run of ``settings``; at ``--rate auto`` the scenario's dt until :meth:`at_rate`."""
        sc = load_scenario(settings.scenario)
        rate = settings.rate if isinstance(settings.rate, float) and settings.mode == "realtime" else None
        design = load_design(sc, settings.design) if with_design else None
        base = cls(
            sc,
            settings.method or sc.controller.method,
            sc.timing.dt,
            1,
            None,
            design,
            sc.timing.dt,
            settings.sample,
            settings.duration,
        )
        return base.at_rate(rate)

    def at_rate(self, rate_hz: float | None, *, duration: float | None = None) -> SwarmContext:
        """The same run ticking at ``rate_hz`` (None: the scenario's own dt), its grid and last tick
        recomputed; ``duration`` overrides --duration (a probe)."""
        dt = 1.0 / rate_hz if rate_hz else self.base_dt
        sc = self.scenario
        if dt != sc.timing.dt:
            sc = sc.model_copy(update={"timing": sc.timing.model_copy(update={"dt": dt})})
        # --sample or the scenario's sample_s, on every tick when dt is longer (a rate --rate auto
        # picks may make it so: a slow day ran Case 1 at 20 Hz under --sample 0.02)
        every = sample_every(self.sample_given if self.sample_given is not None else sc.timing.sample_s, dt)
        dur = duration if duration is not None else self.duration
        last = None if dur is None else int(round(dur / dt))
        return SwarmContext(
            sc, self.method, dt, every, last, self.design, self.base_dt, self.sample_given, self.duration
        )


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


def realtime_start(node: Node, ctx: SwarmContext, settings: NodeSettings) -> tuple[float, SwarmContext]:
    """The realtime epoch (from ``--epoch`` or `phalanx up`), and the context at the rate `phalanx
    up` picked when probing (``--rate auto``)."""
    epoch, stats = node.epoch(settings.epoch, settings.start_timeout)
    if settings.probing:
        rate = stats.get("rate_hz")
        if rate is None or not rate > 0:
            raise PhalanxError(
                "--rate auto: no rate came with the epoch; it is picked by `phalanx up` (or the compose "
                "router) from the probe: give --rate HZ when running a process alone"
            )
        ctx = ctx.at_rate(float(rate))
    return epoch, ctx


def run_node(settings: NodeSettings, role: str, ident: int, ctx: SwarmContext, serve: Callable[..., None]) -> int:
    """A swarm process's life, the same for every role: open the node; at ``--rate auto`` first
    serve the lockstep probe on ``<run>-probe``; serve the run; say what was published, close.
    ``serve(node, ctx, settings, realtime=...)`` subscribes, declares the token and loops."""
    with Node(settings, role, ident) as node:
        try:
            if settings.probing:
                probe_s = probe_settings(settings)
                with node.view(probe_s) as probe:
                    serve(probe, ctx.at_rate(None, duration=PROBE_TICKS * ctx.base_dt), probe_s, realtime=False)
            serve(node, ctx, settings, realtime=settings.mode == "realtime")
        finally:
            node.linger()
    return 0
