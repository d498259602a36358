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
garbage is dropped by it and the others keep their streams (tested); the front door is
:mod:`bridge.door`'s. This is the only file of the bridge that touches Zenoh or the server; it runs
on the shell's node and service loop (:class:`phalanx.shell.node.Node`,
:func:`phalanx.shell.runtime.run_service`: a stop signal sets the node's stop event).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import orjson

from bridge.door import FrontDoor
from bridge.logic import BridgeLogic, shape_for, subscriptions, write_layout
from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.shell.node import Item, Node, attack_listing, log
from phalanx.shell.runtime import ServiceRole, run_service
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
        with Node(settings, "foxglove", 0, raise_on_signal=False) as node:
            run_service(Bridging(node, logic, channels, quiet=settings.quiet), node.stop, inbox=node.inbox)
    finally:
        door.stop()
        server.stop()
    return 0


class Bridging(ServiceRole):
    """The run's messages and liveliness (one inbox, in order) into the Foxglove channels; every
    0.5 s, while the tap waits for an attack's parameters, the adversary's listing."""

    every_s = LISTING_EVERY_S

    def __init__(self, node: Node, logic: BridgeLogic, channels: dict[str, Any], *, quiet: bool = False):
        import zenoh

        self.node, self.logic, self.channels = node, logic, channels
        for key in subscriptions(node.run):
            node.subscribe(key, "data")
        put = node.inbox.q.put_nowait
        alive_kind = zenoh.SampleKind.PUT

        def on_alive(sample: Any) -> None:  # into the same queue as the data, in order
            put(("alive", str(sample.key_expr), b"1" if sample.kind == alive_kind else b"", time.time_ns()))

        node.keep(
            node.session.liveliness().declare_subscriber(
                wire.key(node.run, "alive", "**"), zenoh.handlers.Callback(on_alive, indirect=False), history=True
            )
        )
        node.ready()
        if not quiet:
            log(node.who, f"serving {wire.key(node.run, '**')} as {len(channels)} Foxglove channels")

    def take(self, item: Item) -> None:
        tag, key, payload, recv_ns = item
        logic = self.logic
        outs = logic.liveliness(key, bool(payload), recv_ns) if tag == "alive" else logic.handle(key, payload, recv_ns)
        for o in outs:
            self.channels[o.topic].log(o.data, log_time=o.log_ns)

    def poll(self) -> bool:
        if self.logic.wants_listing():
            try:
                data = attack_listing(self.node.session, self.node.run, 1.0)  # None: the adversary refused
            except Exception as err:  # noqa: BLE001 - NoAnswer, BadMessage or a closed session
                log(self.node.who, f"attack listing: {err}")  # (the log then says "parameters unknown")
                return True
            for o in self.logic.listing(data, time.time_ns()) if data is not None else ():
                self.channels[o.topic].log(o.data, log_time=o.log_ns)
        return True
