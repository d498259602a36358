"""``replay``: agent i's sensor stream replaced by one recorded in an MCAP file.

y^c_i becomes the recorded stream, y^a = y_recorded(τ + offset) − y: a strategy that reads the live
sensor. The recording is read once, when the attack is prepared, by the loader the run is given
(``phalanx.core.mcapio.recorded_sensor_series``: the core reads no MCAP itself); in a scenario a
relative ``file`` is taken relative to the scenario file.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from phalanx.core.attack import AttackContext, AttackParams, ScenarioFile, Strategy
from phalanx.core.errors import PhalanxError, ScenarioError


class ReplayParams(AttackParams):
    """The replay attack: y^c_i becomes a sensor stream recorded in an MCAP file, i.e.
    y^a = y_recorded − y (it depends on the live y_i, so it is not a function of t alone)."""

    file: ScenarioFile = Field(description="an MCAP recording holding phalanx/<run>/sensor/<source_agent>")
    source_agent: int | None = Field(None, description="whose recorded sensor stream (default: the attacked agent)")
    offset_s: float = Field(0.0, ge=0, description="start this far into the recorded stream")
    loop: bool = True


class Replay(Strategy):
    name = "replay"
    summary = "y^c = a sensor stream recorded in an MCAP file (y^a = y_recorded − y)"
    Params = ReplayParams
    reads_sensor = True
    in_form = False

    series: Any = None

    def prepare(self, ctx: AttackContext) -> None:
        s = self.params
        assert isinstance(s, ReplayParams)
        if ctx.loader is None:
            raise ScenarioError(ctx.field, "a replay attack needs its recording read (no recording loader given)")
        src = s.source_agent if s.source_agent is not None else ctx.agent
        try:
            series = ctx.loader(s.file, src, s.offset_s, s.loop)
        except PhalanxError as err:
            raise ScenarioError(ctx.field, str(err)) from None
        if series.p != self.p:
            raise ScenarioError(ctx.field, f"the recorded y of agent {src} has {series.p} entries, expected {self.p}")
        self.series = series

    def inject(self, tau: float, y: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.asarray(self.series(tau), float) - np.asarray(y, float)
        return out
