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
    the WebSocket server of the ``foxglove-sdk`` package, bound to ``--host`` (127.0.0.1 unless told
    otherwise); it publishes nothing on Zenoh but its liveliness token ``alive/foxglove/0``.

The server (the SDK's, in its own threads) handles the clients: one that disconnects or sends
garbage is dropped by it and the others keep their streams (tested). This is the only file of the
bridge that touches Zenoh or the server.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import orjson

from bridge.logic import BridgeLogic, shape_for, subscriptions
from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.shell.node import Node, log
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
    try:
        host, port = settings.foxglove_host, settings.foxglove_port
        server = foxglove.start_server(name=f"phalanx {settings.run}", host=host, port=port, context=ctx)
    except Exception as err:  # the port is taken, the address is not ours
        raise PhalanxError(f"--host {host} --port {port}: cannot serve ({err})") from None
    channels = {
        spec.topic: foxglove.Channel(spec.topic, message_encoding="json", context=ctx, schema=foxglove.Schema(
            name=spec.schema_name, encoding="jsonschema", data=orjson.dumps(spec.schema)))
        for spec in logic.channels()
    }
    print(f"foxglove: ws://{settings.foxglove_host}:{server.port} run '{settings.run}' "
          f"({', '.join(channels)})", flush=True)
    try:
        with Node(settings, "foxglove", 0) as node:
            serve(node, logic, channels, quiet=settings.quiet)
    finally:
        server.stop()
    return 0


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

    node.keep(node.session.liveliness().declare_subscriber(
        wire.key(run, "alive", "**"), zenoh.handlers.Callback(on_alive, indirect=False), history=True))
    node.ready()
    if not quiet:
        log(node.who, f"serving {wire.key(run, '**')} as {len(channels)} Foxglove channels")
    last_listing = 0.0
    while True:
        first = node.inbox.get(0.2)
        items = ([first] if first is not None else []) + node.inbox.drain()
        for tag, key, payload, recv_ns in items:
            outs = (logic.liveliness(key, bool(payload), recv_ns) if tag == "alive"
                    else logic.handle(key, payload, recv_ns))
            for o in outs:
                channels[o.topic].log(o.data, log_time=o.log_ns)
        if logic.wants_listing() and time.monotonic() - last_listing > LISTING_EVERY_S:
            last_listing = time.monotonic()
            data = _attack_listing(node.session, run)
            if data is not None:
                for o in logic.listing(data, time.time_ns()):
                    channels[o.topic].log(o.data, log_time=o.log_ns)


def _attack_listing(session: Any, run: str, timeout_s: float = 1.0) -> dict[str, Any] | None:
    try:
        for reply in session.get(wire.control_key(run, "adversary"), payload=orjson.dumps({"op": "list"}),
                                 timeout=timeout_s):
            if reply.ok is not None:
                msg = wire.decode(reply.ok.payload.to_bytes(), wire.CommandReply)
                return msg.data if msg.ok else None
    except Exception as err:  # noqa: BLE001 - the log then says "parameters unknown"
        print(f"[foxglove] attack listing: {err}", file=sys.stderr)
    return None
