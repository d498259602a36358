"""The dashboard's Zenoh side: the only file of the package that touches Zenoh.

Subscribes to (under ``phalanx/<run>/``) ``telemetry/*``, ``leader/*``, ``attack/*``,
``netem/topology``, ``status/**`` and the liveliness tokens ``alive/**``; publishes nothing.
Sends control commands to the queryables ``ctl/adversary``, ``ctl/netem`` and ``ctl/replay``.

Zenoh callbacks only append ``(kind, key, bytes, receive time)`` to a bounded deque (a slow reader
never stalls the session: the oldest message is dropped and counted); one worker thread decodes
(under overload only the first and last message per key and store sample of what queued up) and feeds the
:class:`dashboard.store.Store`; a second thread polls the adversary's attack list
every second, so neither a slow HTTP client nor a command timeout can block a callback.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

import orjson
import zenoh

from dashboard.store import Source, SourceUnavailable, Store
from phalanx.core.wire import (
    AdversaryCommand,
    AttackMsg,
    BadMessage,
    LeaderMsg,
    Message,
    StatusMsg,
    TelemetryMsg,
    TopologyMsg,
    alive_key,
    attack_key,
    control_key,
    decode,
    encode,
    key,
    leader_key,
    telemetry_key,
    topology_key,
)
from phalanx.shell.node import NoAnswer, ask, drain_thread

QUEUE_LEN = 200_000
COALESCE_ABOVE = 1000  # a batch longer than this is coalesced (see DashboardNode._slot)


class DashboardNode(Source):
    """A Zenoh session feeding a Store; use as a context manager (closes the session)."""

    def __init__(self, store: Store, cfg: zenoh.Config, *, run: str, mode: str | None = None, poll_s: float = 1.0):
        self.store = store
        self.cfg = cfg
        self.run = run
        self.mode = mode
        self.poll_s = poll_s
        self.connected = False
        self.dropped = 0
        self.coalesced = 0  # messages skipped because a newer one on the same key was queued
        self._q: collections.deque[tuple[str, str, bytes, int]] = collections.deque(maxlen=QUEUE_LEN)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._handles: list[Any] = []
        self.session: zenoh.Session | None = None

    # ---- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> DashboardNode:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def start(self) -> None:
        zenoh.init_log_from_env_or("error")
        self.session = s = zenoh.open(self.cfg)
        self.connected = True
        run = self.run
        for kind, ke in (
            ("telemetry", telemetry_key(run, "*")),
            ("leader", leader_key(run, "*")),
            ("attack", attack_key(run, "*")),
            ("topology", topology_key(run)),
            ("status", key(run, "status", "**")),
        ):
            # a Rust FIFO drained by a thread: an HTTP burst in this process never holds Zenoh's
            # receive thread (and so never the swarm's publishers; phalanx.shell.node.drain_thread)
            self._handles.append(drain_thread(s, ke, self._enqueuer(kind), name=f"dashboard-{kind}"))
        prefix = alive_key(run, "x", 0).rsplit("/", 2)[0] + "/"
        self._alive_prefix = prefix
        self._handles.append(
            s.liveliness().declare_subscriber(
                prefix + "**", zenoh.handlers.Callback(self._on_alive, indirect=False), history=True
            )
        )
        for target, name in ((self._work, "dashboard-decode"), (self._poll, "dashboard-poll")):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        for th in self._threads:
            th.join(timeout=3)
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:  # already gone with the session
                pass
        self._handles.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
        self.connected = False

    # ---- callbacks: enqueue only -------------------------------------------------------------
    def _enqueuer(self, kind: str):
        q, wake = self._q, self._wake

        def cb(sample: zenoh.Sample) -> None:
            if len(q) == q.maxlen:
                self.dropped += 1
            q.append((kind, str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
            wake.set()

        return cb

    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr)[len(self._alive_prefix) :]
        self._q.append(("alive:" + name, "", b"1" if sample.kind == zenoh.SampleKind.PUT else b"0", 0))
        self._wake.set()

    # ---- worker ------------------------------------------------------------------------------
    def _work(self) -> None:
        q, st = self._q, self.store
        models: dict[str, type[Message]] = {
            "telemetry": TelemetryMsg,
            "leader": LeaderMsg,
            "attack": AttackMsg,
            "topology": TopologyMsg,
            "status": StatusMsg,
        }
        sinks: dict[str, Callable[[Any], None]] = {  # each takes the model decoded for its kind
            "telemetry": st.add_telemetry,
            "leader": st.add_leader,
            "attack": st.add_attack,
            "topology": st.add_topology,
            "status": st.add_status,
        }
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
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
                    msg = decode(payload, models[kind])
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

    def _poll(self) -> None:
        payload = encode(AdversaryCommand(op="list"))
        while not self._stop.wait(self.poll_s):
            try:
                reply = self.command("adversary", payload, timeout_s=min(1.0, self.poll_s))
            except SourceUnavailable:
                continue
            if reply.get("ok"):
                self.store.set_attacks(list(reply.get("data", {}).get("attacks", [])))

    # ---- commands ----------------------------------------------------------------------------
    def command(self, role: str, payload: bytes, timeout_s: float = 2.0) -> dict[str, Any]:
        s = self.session
        if s is None:
            raise SourceUnavailable("the dashboard's Zenoh session is closed")
        try:
            return ask(s, control_key(self.run, role), payload, timeout_s).model_dump()
        except BadMessage as err:
            return {"ok": False, "error": f"malformed reply from {role}: {err}", "data": {}}
        except NoAnswer as err:
            raise SourceUnavailable(f"{role}: {err}") from None
