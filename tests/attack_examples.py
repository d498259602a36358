"""Attack components written as a user writes them (one module, named ``attack_examples:Class`` in
a scenario): the API's tests run them through the scenario, the simulator's steppers and the
adversary's book."""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from phalanx.core.attack import AttackContext, AttackParams, Exosystem, OutputVector, Signal, Strategy
from phalanx.core.errors import ScenarioError


class DecayParams(AttackParams):
    value: OutputVector
    rate: float = Field(1.0, gt=0, description="1/s")


class Decay(Signal):
    """y^a = value e^{−rate τ}: a signal with a linear exosystem of its own (the event-jumping
    steppers cover it)."""

    name = "decay"
    summary = "y^a = value · exp(−rate τ)"
    Params = DecayParams

    def value(self, tau):
        s = self.params
        return np.array(s.value) * np.exp(-s.rate * np.asarray(tau, float))[..., None]

    def exosystem(self, dt, tau0):
        s = self.params
        eye = np.eye(self.p)
        return Exosystem(math.exp(-s.rate * dt) * eye, eye, np.array(s.value) * math.exp(-s.rate * tau0))


class SquareParams(AttackParams):
    amplitude: OutputVector
    period_s: float = Field(gt=0)

    def half(self) -> float:
        return self.period_s / 2


class Square(Signal):
    """A square wave: no linear exosystem, the simulator steps it tick by tick."""

    name = "square"
    Params = SquareParams

    def check(self):
        if self.params.period_s > 1000:
            raise ScenarioError("period_s", "longer than any run")

    def value(self, tau):
        s = self.params
        sign = np.where(np.floor(np.asarray(tau, float) / s.half()) % 2 == 0, 1.0, -1.0)
        return np.array(s.amplitude) * sign[..., None]


class GainParams(AttackParams):
    k: float = 0.5


class Gain(Strategy):
    """Reads the live sensor: y^a = k y (so y^c = (1 + k) y), and remembers what it was told."""

    name = "gain"
    Params = GainParams
    reads_sensor = True
    seen: AttackContext | None = None

    def prepare(self, ctx):
        self.seen = ctx

    def inject(self, tau, y):
        return self.params.k * np.asarray(y, float)


class BadShape(Signal):
    """Returns one entry too many."""

    def value(self, tau):
        return np.zeros(np.shape(tau) + (self.p + 1,))


class BadExosystem(Signal):
    def exosystem(self, dt, tau0):
        return Exosystem(np.eye(3), np.zeros((self.p, 2)), np.zeros(2))


class NotAnAttack:
    pass
