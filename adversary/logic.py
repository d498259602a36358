"""The adversary's book of attacks, pure (no Zenoh, no clock).

y^c_i = y_i + φ_i y^a_i(t) (SensorFDIModel): y^a_i(t) is the sum of every attack on agent i in
force at t, evaluated with :class:`phalanx.core.attacks.AttackSchedule` — the same code the reference
simulator uses, so a lockstep run injects exactly what ``phalanx simulate`` does. The scenario's
attacks are loaded at start (ids ``scenario-<n>``); attacks started by command (ids ``a<n>``) use
the scenario's signal models, start at ``start_s`` (run time; null = now) and, with a
``duration_s``, revert by themselves.

Replay attack (in the scenario or by command): ``{"kind": "replay", "file": "run.mcap", "source_agent": 3,
"offset_s": 0.0, "loop": true}`` substitutes agent i's sensor stream with agent ``source_agent``'s
(default i) recorded y from an MCAP recording, from ``offset_s`` into it, looped:
y^a_i = y_recorded(t − start + offset) − y_i(t), so y^c_i = y_recorded. The recording is read
once at start by :func:`phalanx.core.mcapio.recorded_sensor_series`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from phalanx.core.attacks import AttackSchedule, load_replay
from phalanx.core.errors import PhalanxError, ScenarioError
from phalanx.core.scenario import AttackSignal, ReplaySignal, check_signal, format_validation_error
from phalanx.core.wire import AdversaryCommand, AttackSpec, CommandReply

_SIGNAL = TypeAdapter(AttackSignal)


def _loader():
    from phalanx.core.mcapio import recorded_sensor_series

    return recorded_sensor_series


class AttackError(PhalanxError):
    """An attack the adversary cannot start (names the field or agent)."""


@dataclass(frozen=True)
class Attack:
    id: str
    agent: int
    signal: Any
    start_s: float
    stop_s: float | None
    source: str  # "scenario" or "command"

    def describe(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "agent": self.agent,
            "signal": self.signal.model_dump(),
            "start_s": self.start_s,
            "stop_s": self.stop_s,
            "source": self.source,
        }


class AttackBook:
    """Every attack per agent; :meth:`value` is y^a_i(t)."""

    def __init__(self, scenario, p: int):
        self.p = p
        self.agents = list(scenario.follower_ids)
        self.attacks: dict[str, Attack] = {}
        self._n = 0
        self._schedules: dict[int, AttackSchedule] = {}
        self._replays: dict[str, Any] = {}  # attack id -> recorded sensor series
        for n, a in enumerate(scenario.attacks):
            aid = f"scenario-{n}"
            self.attacks[aid] = Attack(aid, a.agent, a.signal, a.start_s, a.stop_s, "scenario")
            if isinstance(a.signal, ReplaySignal):
                try:
                    self._replays[aid] = load_replay(a.signal, a.agent, p, _loader(), f"attacks[{n}].signal")
                except ScenarioError as err:
                    raise AttackError(str(err)) from None
        self._rebuild()

    def _rebuild(self) -> None:
        self._schedules = {}
        for i in self.agents:
            s = AttackSchedule(self.p)
            for aid, a in self.attacks.items():
                if a.agent != i:
                    continue
                if isinstance(a.signal, ReplaySignal):
                    s.add_replay(self._replays[aid], a.start_s, a.stop_s)
                else:
                    s.add(a.signal, a.start_s, a.stop_s)
            self._schedules[i] = s
        self._active_cache: dict[int, list[Attack]] = {
            i: [a for a in self.attacks.values() if a.agent == i] for i in self.agents
        }

    def value(self, agent: int, t: float, y: Any = None) -> np.ndarray:
        """y^a_i(t); a replay attack in force needs the true y_i(t) (y^a = y_recorded − y)."""
        sched = self._schedules[agent]
        out = sched.value(t)
        if sched.replays:
            out = out + sched.replay_value(t, np.zeros(self.p) if y is None else np.asarray(y, dtype=float))
        return out

    def active_ids(self, agent: int, t: float) -> list[str]:
        return [
            a.id
            for a in self._active_cache.get(agent, [])
            if a.start_s - 1e-12 <= t < (np.inf if a.stop_s is None else a.stop_s) - 1e-12
        ]

    def start(self, spec: AttackSpec, now_s: float) -> list[str]:
        """Register ``spec`` on each of its agents (ids ``a<n>``); nothing changes on an error."""
        try:
            signal = _SIGNAL.validate_python(spec.signal)
        except ValidationError as err:
            path, msg = format_validation_error(err)
            raise AttackError(f"attack.signal{('.' + path) if path else ''}: {msg}") from None
        try:
            check_signal("attack.signal", signal, self.p)
        except ScenarioError as err:
            raise AttackError(str(err)) from None
        for i in spec.agents:
            if i not in self.agents:
                raise AttackError(
                    f"attack.agents: agent {i} is not a follower (followers: {', '.join(map(str, self.agents))})"
                )
        series = {}
        if isinstance(signal, ReplaySignal):  # read every recording before anything is registered
            for i in spec.agents:
                try:
                    series[i] = load_replay(signal, i, self.p, _loader(), "attack.signal")
                except ScenarioError as err:
                    raise AttackError(str(err)) from None
        start = now_s if spec.start_s is None else float(spec.start_s)
        stop = None if spec.duration_s is None else start + float(spec.duration_s)
        ids = []
        for i in spec.agents:
            self._n += 1
            aid = f"a{self._n}"
            self.attacks[aid] = Attack(aid, i, signal, start, stop, "command")
            if i in series:
                self._replays[aid] = series[i]
            ids.append(aid)
        self._rebuild()
        return ids

    def stop(self, aid: str, now_s: float) -> None:
        if aid not in self.attacks:
            raise AttackError(f"stop: no attack with id '{aid}' (ids: {', '.join(self.attacks) or 'none'})")
        del self.attacks[aid]
        self._replays.pop(aid, None)
        self._rebuild()

    def clear(self) -> None:
        self.attacks.clear()
        self._replays.clear()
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
