"""The recorder process: every message of a run into one MCAP file (``phalanx record``).

Subscribes to ``phalanx/<run>/**`` (every data key; ``ctl/`` and ``alive/`` are skipped) and to
the liveliness tokens ``phalanx/<run>/alive/**`` (recorded on the ``phalanx/<run>/alive``
channel). Publishes nothing; declares the liveliness token ``phalanx/<run>/alive/recorder/0``
once it is subscribed, so ``phalanx up --record`` can wait for it before starting the run.
Queries ``ctl/adversary`` (``list``, from a thread of its own, at most every 0.5 s while an
attack started by command is unknown to the Foxglove views of the file).

The writing is :mod:`recorder.writer`'s; this is the only file of the recorder that touches Zenoh.
It runs on the shell's node and service loop (:class:`phalanx.shell.node.Node`,
:func:`phalanx.shell.runtime.run_service`): a SIGTERM/SIGINT only sets the node's stop event;
then, in ``finally``, the recorder waits ≤ 1 s for the design certificate (``--scenario``), keeps
receiving until nothing is in flight (≤ 1 s), undeclares its subscriptions and, once the session
is closed, drains the queue and finishes the file.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path
from typing import Any

import orjson

from phalanx.core import mcapio, wire
from phalanx.core.foxglove import FoxgloveTap
from phalanx.shell.node import Node, attack_listing, drain_thread
from phalanx.shell.runtime import ServiceRole, run_service
from phalanx.shell.settings import RecorderSettings, add_arguments
from recorder.writer import (
    Recorder,
    RecorderError,
    design_attachment,
    log,
    recording_meta,
    scenario_and_shape,
    warm_simulator,
)

DESIGN_WAIT_S = 1.0  # with the linger, within phalanx up's 3 s SIGTERM grace


class Recording(ServiceRole):
    """The recorder's subscriptions on ``node`` while the run lasts; :meth:`finish` lets the last
    messages in (the writer thread does the periodic work: nothing to poll)."""

    every_s = 0.2

    def __init__(self, rec: Recorder, node: Node, *, liveliness: bool, designer: threading.Thread | None):
        import zenoh

        self.rec, self.designer = rec, designer
        # a Rust FIFO drained by a thread: Zenoh's receive thread never waits for the interpreter
        # (the design is computed in a thread here; see phalanx.shell.node.drain_thread)
        self.sub = drain_thread(node.session, wire.all_keys(node.run), rec.on_sample, name="recorder-in")
        self.live: Any = None
        if liveliness:
            put = zenoh.SampleKind.PUT
            self.live = node.session.liveliness().declare_subscriber(
                wire.key(node.run, "alive", "**"),
                zenoh.handlers.Callback(lambda s: rec.on_liveliness(str(s.key_expr), s.kind == put), indirect=False),
                history=True,
            )
        node.ready()  # the token: the subscriptions exist

    def finish(self) -> None:
        rec, designer = self.rec, self.designer
        if designer is not None and designer.is_alive():
            designer.join(DESIGN_WAIT_S)
            if designer.is_alive():
                rec.errors.append("design: not finished at stop; design.json not attached")
        rec.linger()
        for handle in (self.live, self.sub):
            if handle is not None:
                handle.undeclare()


def _listings(rec: Recorder, node: Node) -> None:
    """While the tap waits for an attack's parameters, ask the adversary (off the main thread:
    a query never delays the stop)."""
    while not node.stop.wait(0.5):
        if rec.tap is not None and len(rec.tap.wanted_attacks):
            try:
                listing = attack_listing(node.session, node.run, 0.5)  # None: the adversary refused
            except Exception as err:  # noqa: BLE001 - NoAnswer, BadMessage or a closed session
                log.warning("attack listing: %s", err)  # (the log then says "parameters unknown")
                continue
            if listing is not None:
                rec.attack_listing(listing)


def record(settings: RecorderSettings) -> int:
    args = settings
    out = Path(settings.out)
    if out.parent and not out.parent.exists():
        raise RecorderError(f"{out}: directory {out.parent} does not exist")
    sc, shape = scenario_and_shape(args.scenario, dt=args.dt, sample_s=args.sample)
    rec: Recorder | None = None
    try:
        # the heartbeat file is the recorder's own (a JSON status after every flush), not the node's
        node_settings = settings.model_copy(update={"heartbeat": None})
        with Node(node_settings, "recorder", raise_on_signal=False) as node:
            rec = Recorder(
                out,
                args.run,
                flush_s=args.flush_s,
                chunk_size=args.chunk_size,
                heartbeat=str(args.heartbeat) if args.heartbeat else None,
                tap=FoxgloveTap(args.run, shape),
            )
            rec.start(recording_meta(rec, sc, dt=args.dt, duration_s=args.duration, sample_s=args.sample))
            if sc is not None:
                rec.attach_later(mcapio.ATT_SCENARIO, orjson.dumps(sc.model_dump(mode="json")))
            designer = None
            if sc is not None:
                designer = threading.Thread(target=design_attachment, args=(rec, sc, args.dt), daemon=True)
            role = Recording(rec, node, liveliness=args.liveliness, designer=designer)
            log.info("recording %s to %s", wire.all_keys(args.run), out)
            if not args.quiet:
                print(f"recorder: recording {wire.all_keys(args.run)} to {out}", file=sys.stderr, flush=True)
            if designer is not None:
                designer.start()
            # the scene's metrics import the simulator's: do it now, not on the writer thread at the first sample
            threading.Thread(target=warm_simulator, daemon=True).start()
            threading.Thread(target=_listings, args=(rec, node), name="listing", daemon=True).start()
            run_service(role, node.stop)
    finally:
        if rec is not None:
            rec.stop()  # the session is closed: drain the queue, finish the file
    assert rec is not None
    n = sum(rec.writer.counts.values())
    if not args.quiet:
        print(f"recorder: wrote {n} messages on {len(rec.writer.counts)} keys to {out}", file=sys.stderr)
    return 0


def configure(parser: argparse.ArgumentParser) -> None:
    add_arguments(parser, RecorderSettings)


def run(args: argparse.Namespace) -> int:
    return record(RecorderSettings.from_args(args))
