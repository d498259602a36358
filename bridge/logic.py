"""The bridge's pure part: which keys it hears, and received items → derived Foxglove messages.

No Zenoh, no clock, no socket: :class:`BridgeLogic` wraps the one
:class:`phalanx.core.foxglove.FoxgloveTap` (the recorder's too) and counts what it saw, so the
live channels are the recorded ones, message for message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.core.foxglove import ChannelSpec, FoxgloveTap, Out, Shape

# the evaluation keys the views are built from (not sensor/measured/estimate/net: the bulk of a run)
KINDS = ("telemetry/*", "leader/*", "attack/*", "netem/topology", "status/**", "published/**")


class BridgeError(PhalanxError):
    """A bridge setting that cannot be used (names the setting)."""


def subscriptions(run: str) -> list[str]:
    return [wire.key(run, *k.split("/")) for k in KINDS]


def shape_for(scenario: str | None, sample_s: float | None) -> Shape:
    """The swarm's shape from a preset, a scenario file or a recording holding one; else learned."""
    if not scenario:
        return Shape(sample_s=sample_s or 0.01)
    if scenario.lower().endswith(".mcap"):
        from phalanx.core import mcapio
        from phalanx.core.scenario import scenario_from_dict

        rec = mcapio.open_recording(scenario)
        d = rec.scenario_dict()
        if d is None:
            raise BridgeError(f"--scenario {scenario}: the recording holds no scenario")
        sc = scenario_from_dict(d, f"{scenario}:{mcapio.ATT_SCENARIO}")
    else:
        from phalanx.core.scenario import load_scenario

        sc = load_scenario(scenario)
    return Shape.of(sc, sample_s=sample_s)


@dataclass
class BridgeLogic:
    """Items in (``(tag, key, payload, receive ns)``, liveliness, attack listings), :class:`Out` out."""

    run: str
    shape: Shape
    tap: FoxgloveTap = field(init=False)
    received: int = 0
    sent: int = 0

    def __post_init__(self) -> None:
        self.tap = FoxgloveTap(self.run, self.shape)

    def channels(self) -> list[ChannelSpec]:
        return self.tap.channels()

    def handle(self, key: str, payload: bytes, recv_ns: int) -> list[Out]:
        self.received += 1
        return self._count(self.tap.feed(key, payload, recv_ns))

    def liveliness(self, key: str, alive: bool, recv_ns: int) -> list[Out]:
        return self._count(self.tap.liveliness(key, alive, recv_ns))

    def listing(self, data: dict[str, Any], recv_ns: int) -> list[Out]:
        return self._count(self.tap.attack_listing(data, recv_ns))

    def wants_listing(self) -> bool:
        return bool(self.tap.wanted_attacks)

    def _count(self, outs: list[Out]) -> list[Out]:
        self.sent += len(outs)
        return outs
