"""What a swarm process derives from its settings: the scenario, method, step, sample grid, design.

One definition for every role and for ``phalanx up``: the run's timing is one
:class:`phalanx.core.timing.RunTiming` (the realtime step is 1/rate, telemetry and attack truth go
out on the ``--sample`` grid of ticks), and the design is read from the file
``phalanx up`` hands over (``--design``) or, when none is given, computed here (importing the
design stack: seconds of start-up per process on a small machine).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from phalanx.core.errors import PhalanxError
from phalanx.core.gains import Design
from phalanx.core.scenario import Scenario, load_scenario
from phalanx.core.timing import RunTiming
from phalanx.shell.node import Node
from phalanx.shell.settings import NodeSettings


def probe_run(run: str) -> str:
    return f"{run}-probe"


def probe_settings(settings: NodeSettings) -> NodeSettings:
    """The settings of the ``--rate auto`` probe: the same process, lockstep, ``PROBE_TICKS`` ticks,
    under a run id of its own (nothing of it reaches the run's recorder or dashboard)."""
    return settings.model_copy(
        update={"run": probe_run(settings.run), "mode": "lockstep", "rate": None, "await_for": "", "duration": None}
    )


@dataclass(frozen=True)
class SwarmContext:
    """The run as one process sees it: the scenario (as written: its ``timing.dt`` is not the
    run's step in realtime), the method, the design, and the run's :class:`RunTiming`."""

    scenario: Scenario
    method: str
    design: Design | None
    timing: RunTiming

    @classmethod
    def of(cls, settings: NodeSettings, *, with_design: bool = False) -> SwarmContext:
        """The run of ``settings``; at ``--rate auto`` the scenario's dt until the epoch."""
        sc = load_scenario(settings.scenario)
        design = load_design(sc, settings.design) if with_design else None
        s = settings
        timing = RunTiming.of(sc.timing, mode=s.mode, rate=s.rate, sample_s=s.sample, duration_s=s.duration)
        return cls(sc, s.method or sc.controller.method, design, timing)

    def retimed(self, timing: RunTiming) -> SwarmContext:
        return replace(self, timing=timing)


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


def realtime_start(node: Node, ctx: SwarmContext, settings: NodeSettings) -> SwarmContext:
    """The context once the realtime run has started: its timing with the epoch (``--epoch``, or
    the one `phalanx up` broadcasts, with the rate it picked at ``--rate auto``)."""
    msg = node.epoch(settings.epoch, settings.start_timeout)
    if isinstance(msg, float):  # --epoch, or this process's own clock (warned)
        if settings.probing:
            raise PhalanxError(
                "--rate auto: no rate came with the epoch; it is picked by `phalanx up` (or the compose "
                "router) from the probe: give --rate HZ when running a process alone"
            )
        return ctx.retimed(ctx.timing.with_epoch(msg))
    return ctx.retimed(ctx.timing.started(msg, probing=settings.probing))


# the roles with an id of the scenario's: which ids, and what the scenario calls them
MEMBERS = {"agent": ("follower", "follower_ids"), "leader": ("leader", "leader_ids")}


def run_node(settings: NodeSettings, role: str, ident: int, ctx: SwarmContext, serve: Callable[..., None]) -> int:
    """A swarm process's life, the same for every role: check that the scenario has it (an agent's
    or a leader's id); open the node; at ``--rate auto`` first serve the lockstep probe on
    ``<run>-probe``; serve the run; say what was published, close.
    ``serve(node, ctx, settings, realtime=...)`` subscribes, declares the token and loops."""
    if role in MEMBERS:
        what, field = MEMBERS[role]
        ids: list[int] = list(getattr(ctx.scenario, field))
        if ident not in ids:
            raise PhalanxError(
                f"{role} {ident}: not a {what} of scenario '{ctx.scenario.name}' ({what}s: {', '.join(map(str, ids))})"
            )
    with Node(settings, role, ident) as node:
        try:
            if settings.probing:
                probe_s = probe_settings(settings)
                with node.view(probe_s) as probe:
                    serve(probe, ctx.retimed(ctx.timing.probe()), probe_s, realtime=False)
            serve(node, ctx, settings, realtime=settings.mode == "realtime")
        finally:
            node.linger()
    return 0
