"""FDI attacks over time (SensorFDIModel): every attack on an agent, armed for a run and summed.

An attack is a component (:mod:`phalanx.core.attack`): its ``kind`` names it, its parameters are
validated by its model, and :func:`arm` prepares it once for the run (the attacked agent, the run's
dt, the method in force, the design, the recording loader). An :class:`AttackSchedule` sums every
attack on one agent that is in force at t (start_s <= t < stop_s), each evaluated at τ = t − start:
``value(t)`` those that are functions of τ alone (vectorised over t), ``sensor_value(t, y)`` those
that read the live sensor (the replay attack: y^a = y_recorded − y). The simulator and the
adversary process both use this module, so they inject the same thing.

Recordings are read by a *loader* the caller passes (``phalanx.core.mcapio.recorded_sensor_series``):
the core does not read MCAP itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from phalanx.core.attack import (
    AttackComponent,
    AttackContext,
    AttackParams,
    AttackSignal,
    Exosystem,
    RemoteAttackSignal,
    ReplayLoader,
    check_signal,
    exosystem_of,
    prepared,
    with_field,
)
from phalanx.core.components import ComponentError
from phalanx.core.errors import ScenarioError
from phalanx.core.scenario import Attack, format_validation_error

__all__ = ["Armed", "AttackSchedule", "ReplayLoader", "arm", "arm_all", "arm_signal", "parse_signal"]

_SIGNAL = TypeAdapter(AttackSignal)
_REMOTE = TypeAdapter(RemoteAttackSignal)


def parse_signal(data: Any, p: int, field: str = "attack.signal", *, remote: bool = False) -> AttackParams:
    """A signal mapping validated by its component and checked against p: a ScenarioError naming
    ``field.<parameter>`` otherwise. ``remote``: a command from the network (installed kinds only)."""
    try:
        params = (_REMOTE if remote else _SIGNAL).validate_python(data)
    except ValidationError as err:
        path, msg = format_validation_error(err)
        raise ScenarioError(f"{field}.{path}" if path else field, msg) from None
    check_signal(field, params, p)
    return params


@dataclass
class Armed:
    """One attack ready to run on ``agent``: its prepared component and when it is in force."""

    agent: int
    start_s: float
    stop_s: float
    component: AttackComponent
    field: str = "attack.signal"

    @property
    def kind(self) -> str:
        return self.component.params.kind

    @property
    def reads_sensor(self) -> bool:
        return bool(self.component.reads_sensor)

    def in_force(self, t: np.ndarray | float) -> Any:
        return (np.asarray(t) >= self.start_s - 1e-12) & (np.asarray(t) < self.stop_s - 1e-12)

    def value(self, tau: np.ndarray) -> np.ndarray:
        """The component's y^a at τ, its shape checked (a ComponentError naming the field)."""
        out = np.asarray(self.component.value(tau), float)
        want = np.shape(tau) + (self.component.p,)
        if out.shape != want:
            raise ComponentError(
                self.field, f"attack '{self.kind}': value(τ) returned shape {out.shape}, expected {want}"
            )
        return out

    def inject(self, tau: float, y: np.ndarray) -> np.ndarray:
        out = np.asarray(self.component.inject(tau, y), float)
        if out.shape != (self.component.p,):
            raise ComponentError(
                self.field,
                f"attack '{self.kind}': inject(τ, y) returned shape {out.shape}, expected ({self.component.p},)",
            )
        return out

    def exosystem(self, dt: float) -> Exosystem | None:
        """Its generator at dt from tick 0 on (g0 at τ = −start_s), or None."""
        if self.reads_sensor:
            return None
        return exosystem_of(self.component, dt, -float(self.start_s), self.field)


def arm_signal(
    agent: int, signal: AttackParams, start_s: float, stop_s: float | None, context: AttackContext, field: str
) -> Armed:
    """An attack on ``agent`` checked and prepared for the run ``context`` describes (errors name
    ``field``)."""
    comp = prepared(signal, with_field(context, agent=agent, field=field))
    return Armed(agent, float(start_s), np.inf if stop_s is None else float(stop_s), comp, field)


def arm(attack: Attack, context: AttackContext, field: str) -> Armed:
    """A scenario attack checked and prepared for the run ``context`` describes."""
    return arm_signal(attack.agent, attack.signal, attack.start_s, attack.stop_s, context, field)


def arm_all(attacks: Sequence[Attack], context: AttackContext, where: Sequence[str] | None = None) -> list[Armed]:
    """:func:`arm` for each attack (fields ``where[n]``, by default ``attacks[n].signal``)."""
    return [arm(a, context, where[n] if where else f"attacks[{n}].signal") for n, a in enumerate(attacks)]


@dataclass
class AttackSchedule:
    """All attacks on one agent; y^a_i(t) = ``value(t)`` + ``sensor_value(t, y)``."""

    p: int
    entries: list[Armed] = field(default_factory=list)

    @classmethod
    def from_attacks(
        cls,
        attacks: Sequence[Attack],
        p: int,
        loader: ReplayLoader | None = None,
        where: Sequence[str] | None = None,
        *,
        dt: float | None = None,
        method: str | None = None,
        design: Any = None,
    ) -> AttackSchedule:
        """The attacks of one agent, armed for a run at ``dt`` under ``method`` with ``design``
        (what their components may ask for; fields ``where[n]``, by default ``attack.signal``)."""
        ctx = AttackContext(p=p, dt=dt, method=method, design=design, loader=loader)
        names = list(where) if where else ["attack.signal"] * len(attacks)
        return cls(p, [arm(a, ctx, names[n]) for n, a in enumerate(attacks)])

    @property
    def reads_sensor(self) -> bool:
        """Some attack in it reads the live sensor (the simulator then steps tick by tick)."""
        return any(e.reads_sensor for e in self.entries)

    def add(self, entry: Armed) -> None:
        self.entries.append(entry)

    def sensor_value(self, t: float, y: np.ndarray) -> np.ndarray:
        """The part of y^a_i(t) that reads the live sensor y_i(t) (replay: y_recorded − y)."""
        out = np.zeros(self.p)
        for e in self.entries:
            if e.reads_sensor and e.start_s - 1e-12 <= t < e.stop_s - 1e-12:
                out = out + e.inject(t - e.start_s, np.asarray(y, float))
        return out

    def value(self, t: np.ndarray | float) -> np.ndarray:
        """The part of y^a_i that is a function of time alone, at t (any shape)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (self.p,))
        for e in self.entries:
            if e.reads_sensor:
                continue
            active = e.in_force(t)
            if np.any(active):
                out = out + np.where(active[..., None], e.value(np.maximum(t - e.start_s, 0.0)), 0.0)
        return out

    def active(self, t: float) -> bool:
        return any(e.start_s - 1e-12 <= t < e.stop_s - 1e-12 for e in self.entries)
