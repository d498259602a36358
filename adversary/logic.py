"""The adversary's book of attacks, pure (no Zenoh, no clock).

y^c_i = y_i + φ_i y^a_i(t) (SensorFDIModel): y^a_i(t) is the sum of every attack on agent i in
force at t, evaluated with :class:`phalanx.core.attacks.AttackSchedule` — the same code the reference
simulator uses, so a lockstep run injects exactly what ``phalanx simulate`` does. Every attack is a
component (:mod:`phalanx.core.attack`), prepared once for the run as the simulator prepares it:
the scenario's attacks at start (ids ``scenario-<n>``), attacks started by command (ids ``a<n>``,
installed kinds only, validated by the same component as the scenario's) when they are started;
they start at ``start_s`` (run time; null = now) and, with a ``duration_s``, revert by themselves.

Strategies get what they need through that preparation: a replay attack (``{"kind": "replay",
"file": "run.mcap", "source_agent": 3, "offset_s": 0.0, "loop": true}``, y^c_i = y_recorded) reads
its recording once, by :func:`phalanx.core.mcapio.recorded_sensor_series`; ``worst-case`` reads
the design (handed over by ``phalanx up``, loaded when an attack first asks) at the run's dt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from phalanx.core.attack import AttackContext, AttackParams
from phalanx.core.attacks import Armed, AttackSchedule, arm, arm_signal, parse_signal
from phalanx.core.errors import PhalanxError, ScenarioError
from phalanx.core.wire import AdversaryCommand, AttackSpec, CommandReply


def _loader(file: str, agent: int, offset_s: float, loop: bool) -> Any:
    from phalanx.core.mcapio import recorded_sensor_series

    return recorded_sensor_series(file, agent, offset_s, loop)


class AttackError(PhalanxError):
    """An attack the adversary cannot start (names the field or agent)."""


@dataclass(frozen=True)
class Attack:
    id: str
    agent: int
    signal: AttackParams
    start_s: float
    stop_s: float | None
    source: str  # "scenario" or "command"
    armed: Armed | None = None  # the component, prepared for this run

    def describe(self) -> dict[str, Any]:
        out = {
            "id": self.id,
            "agent": self.agent,
            "signal": self.signal.model_dump(),
            "start_s": self.start_s,
            "stop_s": self.stop_s,
            "source": self.source,
        }
        resolved = self.armed.component.describe() if self.armed is not None else {}
        if resolved:
            out["resolved"] = resolved
        return out


class AttackBook:
    """Every attack per agent; :meth:`value` is y^a_i(t).

    Each attack is prepared once for the run (:func:`phalanx.core.attacks.arm`) with what its
    component may ask for: ``dt`` and ``method`` (the scenario's by default), ``design`` (a
    :class:`~phalanx.core.gains.Design` or a callable that loads it when first needed) and the
    recording ``loader`` — as ``phalanx simulate`` prepares it, so both inject the same numbers.
    """

    def __init__(
        self,
        scenario,
        p: int,
        *,
        dt: float | None = None,
        method: str | None = None,
        design: Any = None,
        loader: Callable[..., Any] | None = None,
    ):
        self.p = p
        self.agents = list(scenario.follower_ids)
        self.attacks: dict[str, Attack] = {}
        self._n = 0
        self._schedules: dict[int, AttackSchedule] = {}
        self.context = AttackContext(
            p=p,
            dt=float(dt if dt is not None else scenario.timing.dt),
            method=method or scenario.controller.method,
            design=_once(design) if callable(design) else design,
            loader=loader or _loader,
            seed=scenario.seed,
        )
        for n, a in enumerate(scenario.attacks):
            aid = f"scenario-{n}"
            try:
                armed = arm(a, self.context, f"attacks[{n}].signal")
            except ScenarioError as err:
                raise AttackError(str(err)) from None
            self.attacks[aid] = Attack(aid, a.agent, a.signal, a.start_s, a.stop_s, "scenario", armed)
        self._rebuild()

    def retime(self, dt: float) -> None:
        """The run ticks at ``dt`` after all (a realtime rate picked by ``--rate auto``): every
        attack is prepared again for it (the worst frequency of ``worst-case`` depends on dt)."""
        if dt == self.context.dt:
            return
        self.context = replace(self.context, dt=float(dt))
        for aid, a in list(self.attacks.items()):
            assert a.armed is not None
            try:
                armed = self._arm(a, a.armed.field)
            except ScenarioError as err:
                raise AttackError(str(err)) from None
            self.attacks[aid] = replace(a, armed=armed)
        self._rebuild()

    def _arm(self, a: Attack, field: str) -> Armed:
        return arm_signal(a.agent, a.signal, a.start_s, a.stop_s, self.context, field)

    def _rebuild(self) -> None:
        self._schedules = {
            i: AttackSchedule(self.p, [a.armed for a in self.attacks.values() if a.agent == i and a.armed is not None])
            for i in self.agents
        }
        self._active_cache: dict[int, list[Attack]] = {
            i: [a for a in self.attacks.values() if a.agent == i] for i in self.agents
        }

    def value(self, agent: int, t: float, y: Any = None) -> np.ndarray:
        """y^a_i(t); an attack that reads the sensor needs the true y_i(t) (replay: y_recorded − y)."""
        sched = self._schedules[agent]
        out = sched.value(t)
        if sched.reads_sensor:
            out = out + sched.sensor_value(t, np.zeros(self.p) if y is None else np.asarray(y, dtype=float))
        return out

    def active_ids(self, agent: int, t: float) -> list[str]:
        return [
            a.id
            for a in self._active_cache.get(agent, [])
            if a.start_s - 1e-12 <= t < (np.inf if a.stop_s is None else a.stop_s) - 1e-12
        ]

    def start(self, spec: AttackSpec, now_s: float) -> list[str]:
        """Register ``spec`` on each of its agents (ids ``a<n>``); nothing changes on an error.

        The signal is validated by the component its ``kind`` names (installed ones only: a
        command does not name modules to import) and prepared for each agent before anything is
        registered (a replay reads its recording, ``worst-case`` the design's attack response)."""
        try:
            signal = parse_signal(spec.signal, self.p, "attack.signal", remote=True)
        except ScenarioError as err:
            raise AttackError(str(err)) from None
        for i in spec.agents:
            if i not in self.agents:
                raise AttackError(
                    f"attack.agents: agent {i} is not a follower (followers: {', '.join(map(str, self.agents))})"
                )
        start = now_s if spec.start_s is None else float(spec.start_s)
        stop = None if spec.duration_s is None else start + float(spec.duration_s)
        pending = []
        for i in spec.agents:
            a = Attack("", i, signal, start, stop, "command")
            try:
                pending.append(replace(a, armed=self._arm(a, "attack.signal")))
            except ScenarioError as err:
                raise AttackError(str(err)) from None
        ids = []
        for a in pending:
            self._n += 1
            aid = f"a{self._n}"
            self.attacks[aid] = replace(a, id=aid)
            ids.append(aid)
        self._rebuild()
        return ids

    def stop(self, aid: str, now_s: float) -> None:
        if aid not in self.attacks:
            raise AttackError(f"stop: no attack with id '{aid}' (ids: {', '.join(self.attacks) or 'none'})")
        del self.attacks[aid]
        self._rebuild()

    def clear(self) -> None:
        self.attacks.clear()
        self._rebuild()

    def listing(self, now_s: float) -> dict[str, Any]:
        return {
            "now_s": now_s,
            "attacks": [
                {
                    **a.describe(),
                    "active": a.start_s - 1e-12 <= now_s < (np.inf if a.stop_s is None else a.stop_s) - 1e-12,
                }
                for a in self.attacks.values()
            ],
        }

    def command(self, cmd: AdversaryCommand, now_s: float) -> CommandReply:
        try:
            if cmd.op == "start":
                if cmd.attack is None:
                    raise AttackError("start: give an attack")
                ids = self.start(cmd.attack, now_s)
                return CommandReply(ok=True, data={"ids": ids, **self.listing(now_s)})
            if cmd.op == "stop":
                if not cmd.id:
                    raise AttackError("stop: give an id")
                self.stop(cmd.id, now_s)
            elif cmd.op == "clear":
                self.clear()
            return CommandReply(ok=True, data=self.listing(now_s))
        except AttackError as err:
            return CommandReply(ok=False, error=str(err))


def _once(load: Callable[[], Any]) -> Callable[[], Any]:
    """``load`` called the first time only (the design, read when an attack first asks for it)."""
    box: list[Any] = []

    def get() -> Any:
        if not box:
            box.append(load())
        return box[0]

    return get
