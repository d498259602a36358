"""The dashboard's Zenoh side and its process loop: the only file of the package that touches Zenoh.

Subscribes to (under ``phalanx/<run>/``) ``telemetry/*``, ``leader/*``, ``attack/*``,
``netem/topology``, ``status/**`` and the liveliness tokens ``alive/**``; publishes nothing.
Sends control commands to the queryables ``ctl/adversary``, ``ctl/netem`` and ``ctl/replay``.

Received messages go into a :class:`dashboard.feed.Feed` (its worker decodes them into the store);
a second thread polls the adversary's attack list every second, so neither a slow HTTP client nor
a command timeout can block a callback. :func:`serve` runs the process on the shell's
:class:`~phalanx.shell.node.Node` and :func:`~phalanx.shell.runtime.run_service`, the HTTP server
in a thread (:mod:`dashboard.server`): a stop signal sets the node's stop event, the server shuts
down, then the session closes.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from dashboard.feed import Feed
from dashboard.server import WebServer
from dashboard.store import Source, SourceUnavailable, Store
from phalanx.core.wire import AdversaryCommand, BadMessage, control_key, encode, key
from phalanx.shell.node import NoAnswer, Node, ask, drain_thread
from phalanx.shell.runtime import run_service
from phalanx.shell.settings import DashboardSettings

KINDS = {"telemetry": "telemetry/*", "leader": "leader/*", "attack": "attack/*", "topology": "netem/topology"}
KINDS["status"] = "status/**"  # (the feed's kinds: dashboard.feed.MODELS)


class DashboardNode(Source):
    """The dashboard's subscriptions and commands on ``node``'s session (a context manager)."""

    def __init__(self, store: Store, node: Node, *, mode: str | None = None, poll_s: float = 1.0):
        self.store, self.node, self.run, self.mode, self.poll_s = store, node, node.run, mode, poll_s
        self.feed = Feed(store)
        self._threads: list[threading.Thread] = []
        self._handles: list[Any] = []

    def __enter__(self) -> DashboardNode:
        s, feed = self.node.session, self.feed
        for kind, suffix in KINDS.items():
            # a Rust FIFO drained by a thread: an HTTP burst in this process never holds Zenoh's
            # receive thread (and so never the swarm's publishers; phalanx.shell.node.drain_thread)
            def cb(sample: zenoh.Sample, kind: str = kind) -> None:
                feed.put(kind, str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())

            self._handles.append(drain_thread(s, key(self.run, *suffix.split("/")), cb, name=f"dashboard-{kind}"))
        prefix = key(self.run, "alive") + "/"
        put = zenoh.SampleKind.PUT

        def on_alive(sample: zenoh.Sample) -> None:
            feed.alive(str(sample.key_expr)[len(prefix) :], sample.kind == put)

        handler = zenoh.handlers.Callback(on_alive, indirect=False)
        self._handles.append(s.liveliness().declare_subscriber(prefix + "**", handler, history=True))
        for target, name in ((lambda: feed.work(self.node.stop), "dashboard-decode"), (self._poll, "dashboard-poll")):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        self.connected = True
        return self

    def __exit__(self, *exc: Any) -> None:
        self.node.stop.set()  # the process ends: every loop of it
        self.feed.wake.set()
        for th in self._threads:
            th.join(timeout=3)
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:  # already gone with the session
                pass
        self._handles.clear()
        self.connected = False

    def _poll(self) -> None:
        payload = encode(AdversaryCommand(op="list"))
        while not self.node.stop.wait(self.poll_s):
            try:
                reply = self.command("adversary", payload, timeout_s=min(1.0, self.poll_s))
            except SourceUnavailable:
                continue
            if reply.get("ok"):
                self.store.set_attacks(list(reply.get("data", {}).get("attacks", [])))

    def command(self, role: str, payload: bytes, timeout_s: float = 2.0) -> dict[str, Any]:
        if not self.connected:
            raise SourceUnavailable("the dashboard's Zenoh session is closed")
        try:
            return ask(self.node.session, control_key(self.run, role), payload, timeout_s).model_dump()
        except BadMessage as err:
            return {"ok": False, "error": f"malformed reply from {role}: {err}", "data": {}}
        except NoAnswer as err:
            raise SourceUnavailable(f"{role}: {err}") from None


def serve(
    settings: DashboardSettings,
    store: Store,
    make_app: Callable[[Source, Callable[[], bool]], Any],
    sock: socket.socket,
    *,
    tls: tuple[Any, Any] | None,
    on_ready: Callable[[], None],
) -> int:
    """The process: ``make_app(source, stopping)`` served on ``sock`` until a stop signal."""
    node = Node(settings, "dashboard", raise_on_signal=False)
    with node, DashboardNode(store, node, mode=settings.mode) as src:
        app = make_app(src, node.stop.is_set)  # the SSE streams end at once on a stop
        on_ready()
        run_service(WebServer(app, sock, tls=tls), node.stop)
    return 0
