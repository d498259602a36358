"""The dashboard's intake: received messages into the :class:`dashboard.store.Store`, off the
receive threads, with an overload guard. No Zenoh here (:mod:`dashboard.node` feeds it).

The receive threads only append ``(kind, key, bytes, receive time)`` to a bounded deque (a slow
reader never stalls the session: the oldest message is dropped and counted); one worker thread
(:meth:`Feed.work`) decodes and feeds the store — under overload only the first and last message
per key and store sample of what queued up.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Any

import orjson

from dashboard.store import Store
from phalanx.core.wire import (
    AttackMsg,
    BadMessage,
    LeaderMsg,
    Message,
    StatusMsg,
    TelemetryMsg,
    TopologyMsg,
    decode,
)

QUEUE_LEN = 200_000
COALESCE_ABOVE = 1000  # a batch longer than this is coalesced (see Feed._slot)

MODELS: dict[str, type[Message]] = {
    "telemetry": TelemetryMsg,
    "leader": LeaderMsg,
    "attack": AttackMsg,
    "topology": TopologyMsg,
    "status": StatusMsg,
}


class Feed:
    """The queue of received messages and the worker that decodes them into ``store``."""

    def __init__(self, store: Store, *, maxlen: int = QUEUE_LEN):
        self.store = store
        self.q: collections.deque[tuple[str, str, bytes, int]] = collections.deque(maxlen=maxlen)
        self.wake = threading.Event()
        self.dropped = 0
        self.coalesced = 0  # messages skipped because a newer one on the same key was queued

    # ---- from the receive threads: append only -----------------------------------------------
    def put(self, kind: str, key: str, payload: bytes, recv_ns: int) -> None:
        q = self.q
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append((kind, key, payload, recv_ns))
        self.wake.set()

    def alive(self, name: str, alive: bool) -> None:
        self.q.append(("alive:" + name, "", b"1" if alive else b"0", 0))
        self.wake.set()

    # ---- the worker --------------------------------------------------------------------------
    def work(self, stop: threading.Event) -> None:
        """Decode into the store until ``stop`` (the process's node's stop event)."""
        q, st = self.q, self.store
        sinks: dict[str, Callable[[Any], None]] = {  # each takes the model decoded for its kind
            "telemetry": st.add_telemetry,
            "leader": st.add_leader,
            "attack": st.add_attack,
            "topology": st.add_topology,
            "status": st.add_status,
        }
        while not stop.is_set():
            self.wake.wait(0.1)
            self.wake.clear()
            batch = []
            while q:
                batch.append(q.popleft())
            keep = self._keep(batch) if len(batch) > COALESCE_ABOVE else None
            for k, (kind, _ke, payload, recv_ns) in enumerate(batch):
                if kind.startswith("alive:"):
                    st.set_alive(kind[6:], payload == b"1")
                    continue
                if keep is not None and k not in keep:
                    self.coalesced += 1
                    continue
                try:
                    msg = decode(payload, MODELS[kind])
                except BadMessage:
                    st.count_bad()
                    continue
                if isinstance(msg, TelemetryMsg):  # kind == "telemetry"
                    st.add_telemetry(msg, recv_ns)
                else:
                    sinks[kind](msg)

    # Overload guard. Batches are a message or two when the worker keeps up; when it falls
    # behind (a replay at 10x, a burst) only the first and the last message per key *and per
    # sample of the store* are decoded: a sample closes on the first message of every agent in
    # it, and the latest values shown are the last one's, so what the store serves is the same
    # as with every message decoded. Leader states are kept per tick and never skipped.
    def _slot(self, kind: str, ke: str, payload: bytes) -> tuple[str, int] | None:
        if kind == "leader":
            return None
        if kind in ("telemetry", "attack"):
            try:
                t = orjson.loads(payload)["t"]
                return ke, self.store.bucket(float(t))
            except Exception:  # noqa: BLE001 - malformed: decoded (and counted) below
                return None
        return ke, 0

    def _keep(self, batch: list[tuple[str, str, bytes, int]]) -> set[int]:
        """Indices worth decoding: the first and the last message of each (key, sample) slot."""
        first: dict[tuple[str, int], int] = {}
        last: dict[tuple[str, int], int] = {}
        keep: set[int] = set()
        for k, (kind, ke, payload, _) in enumerate(batch):
            slot = self._slot(kind, ke, payload) if ke else None
            if slot is None:
                keep.add(k)
                continue
            first.setdefault(slot, k)
            last[slot] = k
        return keep | set(first.values()) | set(last.values())
