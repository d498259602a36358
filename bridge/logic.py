"""The bridge's pure part: which keys it hears, and received items → derived Foxglove messages.

No Zenoh, no clock, no socket: :class:`BridgeLogic` wraps the one
:class:`phalanx.core.foxglove.FoxgloveTap` (the recorder's too) and counts what it saw, so the
live channels are the recorded ones, message for message; :func:`write_layout` writes the
``--layout`` file.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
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
        # the run's grid as recorded (phalanx up --rate/--sample), not the scenario's own
        return Shape.of(sc, dt=rec.timing_given("dt"), sample_s=sample_s or rec.timing_given("sample_s"))
    from phalanx.core.scenario import load_scenario

    return Shape.of(load_scenario(scenario), sample_s=sample_s)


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


def write_layout(path: Path, run: str, followers: list[int]) -> int:
    """``--layout FILE``: docs/foxglove-layout.json's panels for another run id or swarm."""
    from phalanx.core.foxglove import layout

    if not followers:
        raise PhalanxError("--layout: give --scenario (the layout plots each follower's error)")
    try:
        path.write_text(json.dumps(layout(run, followers), indent=2, ensure_ascii=False) + "\n")
    except OSError as err:
        raise PhalanxError(f"--layout {path}: cannot write ({err.strerror})") from None
    print(f"wrote {path} (run '{run}', followers {', '.join(map(str, followers))})", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------------------------
# The protocol's two names: foxglove-sdk's server accepts only "foxglove.sdk.v1", the renamed
# "foxglove.websocket.v1" (the same messages); clients built before the rename (Lichtblick before
# late 2025, foxglove/ws-protocol clients) offer only the old name. The bridge's front door
# rewrites the handshake for them (and nothing after it).

SDK_PROTOCOL = "foxglove.sdk.v1"
LEGACY_PROTOCOL = "foxglove.websocket.v1"
MAX_HEAD_BYTES = 64 * 1024


def _split_head(head: bytes) -> tuple[list[bytes], bytes]:
    text, sep, rest = head.partition(b"\r\n\r\n")
    return text.split(b"\r\n"), sep + rest


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """(the request head for the SDK's server, whether the client asked only for the old name).

    A ``Sec-WebSocket-Protocol`` offering ``foxglove.websocket.v1`` without ``foxglove.sdk.v1`` is
    rewritten to offer the new name; anything else passes unchanged.
    """
    lines, tail = _split_head(head)
    legacy = False
    out = []
    for line in lines:
        name, colon, value = line.partition(b":")
        if colon and name.strip().lower() == b"sec-websocket-protocol":
            offered = [p.strip() for p in value.decode("latin-1").split(",") if p.strip()]
            if LEGACY_PROTOCOL in offered and SDK_PROTOCOL not in offered:
                legacy = True
                offered = [SDK_PROTOCOL if p == LEGACY_PROTOCOL else p for p in offered]
                line = b"Sec-WebSocket-Protocol: " + ", ".join(offered).encode("latin-1")
        out.append(line)
    return b"\r\n".join(out) + tail, legacy


def rewrite_response(head: bytes) -> bytes:
    """The SDK's handshake answer with the subprotocol named as the legacy client asked for it."""
    lines, tail = _split_head(head)
    out = []
    for line in lines:
        name, colon, value = line.partition(b":")
        if colon and name.strip().lower() == b"sec-websocket-protocol" and value.strip() == SDK_PROTOCOL.encode():
            line = b"Sec-WebSocket-Protocol: " + LEGACY_PROTOCOL.encode()
        out.append(line)
    return b"\r\n".join(out) + tail
