"""FDI attack signals y^a_i(t) (SensorFDIModel): ramp, bias, sine, polynomial, random walk, replay.

A signal is evaluated at time since its start; an :class:`AttackSchedule` sums every attack on an
agent that is in force at t (start_s <= t < stop_s). Every signal but replay is a pure function of
t. Replay substitutes a recorded sensor stream, y^a = y_recorded(τ) − y(t): it needs the live
y_i(t), so it is kept apart (:meth:`AttackSchedule.replay_value`). The simulator and the adversary
process both use this class, so they inject the same thing.

Recordings are read by a *loader* the caller passes (``phalanx.core.mcapio.recorded_sensor_series``):
the core does not read MCAP itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phalanx.core.errors import PhalanxError, ScenarioError
from phalanx.core.scenario import Attack, ReplaySignal

# loader(file, source_agent, offset_s, loop) -> series, with series(τ) -> y_recorded (p,) and .p
ReplayLoader = Callable[[str, int, float, bool], Any]


def load_replay(signal: ReplaySignal, agent: int, p: int, loader: ReplayLoader | None, where: str) -> Any:
    """The recorded stream a replay attack on ``agent`` plays back; errors name ``where``."""
    if loader is None:
        raise ScenarioError(where, "a replay attack needs its recording read (no recording loader given)")
    src = signal.source_agent if signal.source_agent is not None else agent
    try:
        series = loader(signal.file, src, signal.offset_s, signal.loop)
    except PhalanxError as err:
        raise ScenarioError(where, str(err)) from None
    if series.p != p:
        raise ScenarioError(where, f"the recorded y of agent {src} has {series.p} entries, expected {p}")
    return series


@dataclass
class SignalEval:
    """Evaluates one attack signal at τ = t − start (τ >= 0)."""

    spec: Any
    p: int
    _rates: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        s = self.spec
        k = s.kind
        t = tau[..., None]
        if k == "ramp":
            off = np.array(s.offset) if s.offset is not None else 0.0
            ramp: np.ndarray = off + np.array(s.slope) * t
            return ramp
        if k == "bias":
            return np.broadcast_to(np.array(s.value), tau.shape + (self.p,)).copy()
        if k == "sine":
            ph = np.array(s.phase) if s.phase is not None else 0.0
            sine: np.ndarray = np.array(s.amplitude) * np.sin(2 * np.pi * s.frequency_hz * t + ph)
            return sine
        if k == "polynomial":
            out = np.zeros(tau.shape + (self.p,))
            for c in reversed(s.coefficients):  # Horner
                out = out * t + np.array(c)
            return out
        if k == "random_walk":
            return self._random_walk(tau)
        return np.zeros(tau.shape + (self.p,))

    def _random_walk(self, tau: np.ndarray) -> np.ndarray:
        s = self.spec
        hold = s.hold_s
        need = int(np.max(tau, initial=0.0) // hold) + 2
        if self._rates.shape[0] < need:
            rng = np.random.default_rng(s.seed)
            n = max(need, 2 * self._rates.shape[0], 64)
            self._rates = rng.uniform(-1.0, 1.0, size=(n, self.p)) * np.array(s.max_rate)
        cum = np.vstack([np.zeros((1, self.p)), np.cumsum(self._rates * hold, axis=0)])
        idx = np.floor(tau / hold).astype(int)
        walk: np.ndarray = cum[idx] + self._rates[idx] * (tau - idx * hold)[..., None]
        return walk


@dataclass
class AttackSchedule:
    """All attacks on one agent; y^a_i(t) = ``value(t)`` + ``replay_value(t, y)``."""

    p: int
    attacks: list[tuple[float, float, SignalEval]] = field(default_factory=list)
    replays: list[tuple[float, float, Any]] = field(default_factory=list)

    @classmethod
    def from_attacks(
        cls, attacks: list[Attack], p: int, loader: ReplayLoader | None = None, where: list[str] | None = None
    ) -> AttackSchedule:
        out = cls(p)
        for n, a in enumerate(attacks):
            if isinstance(a.signal, ReplaySignal):
                path = where[n] if where else "attack.signal"
                out.add_replay(load_replay(a.signal, a.agent, p, loader, path), a.start_s, a.stop_s)
            else:
                out.add(a.signal, a.start_s, a.stop_s)
        return out

    def add(self, signal: Any, start_s: float, stop_s: float | None) -> None:
        self.attacks.append((start_s, np.inf if stop_s is None else stop_s, SignalEval(signal, self.p)))

    def add_replay(self, series: Any, start_s: float, stop_s: float | None) -> None:
        self.replays.append((start_s, np.inf if stop_s is None else stop_s, series))

    def replay_value(self, t: float, y: np.ndarray) -> np.ndarray:
        """The replay part of y^a_i(t): Σ over replays in force of y_recorded(t − start) − y."""
        out = np.zeros(self.p)
        for start, stop, series in self.replays:
            if start - 1e-12 <= t < stop - 1e-12:
                out = out + np.asarray(series(t - start), float) - np.asarray(y, float)
        return out

    def value(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (self.p,))
        for start, stop, sig in self.attacks:
            active = (t >= start - 1e-12) & (t < stop - 1e-12)
            if np.any(active):
                out = out + np.where(active[..., None], sig(np.maximum(t - start, 0.0)), 0.0)
        return out

    def active(self, t: float) -> bool:
        return any(start - 1e-12 <= t < stop - 1e-12 for start, stop, _ in [*self.attacks, *self.replays])
