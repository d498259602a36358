"""The Foxglove bridge: a run's scene, events and metrics, live over Foxglove's WebSocket protocol.

``phalanx foxglove [--run ID] [--port 8765] [--host 127.0.0.1] [--scenario S]`` (or ``python -m
bridge``; ``phalanx up --foxglove [--foxglove-port P]`` starts one). Foxglove or Lichtblick
connects to ``ws://127.0.0.1:8765`` ("Open connection", Foxglove WebSocket) and sees the channels
every recording carries (:mod:`phalanx.core.foxglove`): ``/phalanx/<run>/scene``
(``foxglove.SceneUpdate``), ``/phalanx/<run>/events`` (``foxglove.Log``) and
``/phalanx/<run>/metrics``; ``docs/foxglove-layout.json`` lays them out. A replay is watched
the same way: ``phalanx replay run.mcap`` publishes under ``replay-<n>``, so ``phalanx foxglove
--run replay-1 --scenario run.mcap``.

Subscribes
    ``telemetry/*``, ``leader/*``, ``attack/*``, ``netem/topology``, ``status/**``, ``published/**``
    and the liveliness tokens ``alive/**``
Queries
    ``ctl/adversary`` ``{"op": "list"}`` while an attack started by command is unknown (its parameters
    for the events log), at most every 0.5 s
Serves
    the WebSocket server of the ``foxglove-sdk`` package (on loopback), through a front door bound to
    ``--host`` (127.0.0.1 unless told otherwise) that also lets in clients offering only the
    protocol's old name, ``foxglove.websocket.v1`` (the SDK accepts only ``foxglove.sdk.v1``, the
    same protocol renamed: Lichtblick before late 2025 offers only the old one); it publishes
    nothing on Zenoh but its liveliness token ``alive/foxglove/0``.

The server (the SDK's, in its own threads) handles the clients: one that disconnects or sends
garbage is dropped by it and the others keep their streams (tested). This is the only file of the
bridge that touches Zenoh or the server.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import orjson

from bridge.logic import MAX_HEAD_BYTES, BridgeLogic, rewrite_request, rewrite_response, shape_for, subscriptions
from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.shell.node import Node, attack_listing, log
from phalanx.shell.settings import FoxgloveSettings, add_arguments

LISTING_EVERY_S = 0.5


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, FoxgloveSettings)


def run(args: argparse.Namespace) -> int:
    settings = FoxgloveSettings.from_args(args)
    logic = BridgeLogic(settings.run, shape_for(settings.scenario, settings.sample))
    if settings.layout is not None:
        return write_layout(settings.layout, settings.run, list(logic.shape.followers or ()))
    import foxglove

    ctx = foxglove.Context()
    host, port = settings.foxglove_host, settings.foxglove_port
    try:  # the SDK's server on loopback, behind the front door that clients reach
        server = foxglove.start_server(name=f"phalanx {settings.run}", host="127.0.0.1", port=0, context=ctx)
    except Exception as err:
        raise PhalanxError(f"cannot start the Foxglove server ({err})") from None
    try:
        door = FrontDoor(host, port, server.port)
    except OSError as err:  # the port is taken, the address is not ours
        server.stop()
        raise PhalanxError(f"--host {host} --port {port}: cannot serve ({err.strerror or err})") from None
    channels = {
        spec.topic: foxglove.Channel(
            spec.topic,
            message_encoding="json",
            context=ctx,
            schema=foxglove.Schema(name=spec.schema_name, encoding="jsonschema", data=orjson.dumps(spec.schema)),
        )
        for spec in logic.channels()
    }
    door.start()
    print(f"foxglove: ws://{host}:{door.port} run '{settings.run}' ({', '.join(channels)})", flush=True)
    try:
        with Node(settings, "foxglove", 0) as node:
            serve(node, logic, channels, quiet=settings.quiet)
    finally:
        door.stop()
        server.stop()
    return 0


class FrontDoor:
    """``--host:--port`` for the clients: each connection is piped to the SDK's server on loopback,
    its handshake rewritten for a client that offers only ``foxglove.websocket.v1`` (see
    :func:`bridge.logic.rewrite_request`); nothing after the handshake is touched. Its own event
    loop on a daemon thread; a connection that fails closes alone."""

    def __init__(self, host: str, port: int, upstream_port: int):
        self.upstream_port = upstream_port
        self.loop = asyncio.new_event_loop()
        self.server = self.loop.run_until_complete(asyncio.start_server(self._client, host, port, limit=MAX_HEAD_BYTES))
        self.port = int(self.server.sockets[0].getsockname()[1])
        self.thread = threading.Thread(target=self.loop.run_forever, name="front-door", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.server.close)
        self.loop.call_soon_threadsafe(self.loop.stop)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_w: asyncio.StreamWriter | None = None
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), timeout=10.0)
            head, legacy = rewrite_request(head)
            up_r, up_w = await asyncio.open_connection("127.0.0.1", self.upstream_port, limit=MAX_HEAD_BYTES)
            up_w.write(head)
            await up_w.drain()
            if legacy:
                answer = await asyncio.wait_for(up_r.readuntil(b"\r\n\r\n"), timeout=10.0)
                writer.write(rewrite_response(answer))
                await writer.drain()
            pipes = [asyncio.ensure_future(_pipe(reader, up_w)), asyncio.ensure_future(_pipe(up_r, writer))]
            _done, pending = await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
            for task in pending:
                task.cancel()
        except (TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, OSError):
            pass  # not a WebSocket handshake, or gone: this connection only
        finally:
            for w in (writer, up_w):
                if w is not None:
                    w.close()


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    try:
        while data := await src.read(1 << 16):
            dst.write(data)
            await dst.drain()
    except (OSError, asyncio.IncompleteReadError):
        pass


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


def serve(node: Node, logic: BridgeLogic, channels: dict[str, Any], *, quiet: bool = False) -> None:
    run = node.run
    for key in subscriptions(run):
        node.subscribe(key, "data")
    import zenoh

    put = node.inbox.q.put_nowait
    alive_kind = zenoh.SampleKind.PUT

    def on_alive(sample: Any) -> None:  # into the same queue as the data, in order
        put(("alive", str(sample.key_expr), b"1" if sample.kind == alive_kind else b"", time.time_ns()))

    node.keep(
        node.session.liveliness().declare_subscriber(
            wire.key(run, "alive", "**"), zenoh.handlers.Callback(on_alive, indirect=False), history=True
        )
    )
    node.ready()
    if not quiet:
        log(node.who, f"serving {wire.key(run, '**')} as {len(channels)} Foxglove channels")
    last_listing = 0.0
    while not node.stop.is_set():
        first = node.inbox.get(0.2)
        items = ([first] if first is not None else []) + node.inbox.drain()
        for tag, key, payload, recv_ns in items:
            outs = (
                logic.liveliness(key, bool(payload), recv_ns) if tag == "alive" else logic.handle(key, payload, recv_ns)
            )
            for o in outs:
                channels[o.topic].log(o.data, log_time=o.log_ns)
        if logic.wants_listing() and time.monotonic() - last_listing > LISTING_EVERY_S:
            last_listing = time.monotonic()
            data = _attack_listing(node.session, run)
            if data is not None:
                for o in logic.listing(data, time.time_ns()):
                    channels[o.topic].log(o.data, log_time=o.log_ns)


def _attack_listing(session: Any, run: str, timeout_s: float = 1.0) -> dict[str, Any] | None:
    """The adversary's attacks, or None when it does not answer (the log then says "parameters unknown")."""
    try:
        return attack_listing(session, run, timeout_s)
    except Exception as err:  # noqa: BLE001 - NoAnswer, BadMessage or a closed session
        print(f"[foxglove] attack listing: {err}", file=sys.stderr)
        return None
