"""``phalanx replay FILE``: republish a recording onto Zenoh with its recorded timing.

Publishes every recorded data message (the payload bytes as recorded) on the same key under
another run id — ``replay-<n>`` by default, the smallest n no other replay uses, or ``--run`` —
so a live swarm never takes replayed data for its own and a dashboard pointed at that run shows
the past run as if live. The schedule is the recorded receive times (``log_time``) scaled by
``--speed`` (``--speed max`` or 0: as fast as possible, congestion control BLOCK so nothing is
lost; ``--rate``, its name before, is one line saying so). Liveliness changes are not replayed.

Subscribes to nothing. Publishes ``phalanx/<replay run>/<kind>/...`` (the recorded keys),
``status/replay/0`` (a :class:`~phalanx.core.wire.StatusMsg` every 0.5 s: position, duration, speed,
paused) and declares ``alive/replay/0``.

Control: the queryable ``phalanx/<replay run>/ctl/replay`` takes a
:class:`~phalanx.core.wire.ReplayCommand` (the dashboard's POST /api/replay forwards one); what the
commands and the keys of a terminal do is :mod:`recorder.player`'s docstring.

The timeline and its player are :mod:`recorder.player`'s (no Zenoh); this runs them on the shell's
node and service loop (:class:`phalanx.shell.node.Node`, :func:`phalanx.shell.runtime.run_service`):
a SIGTERM/SIGINT or ``q`` sets the node's stop event, which ends the player, and then the last
puts are let out before the token and the queryable go.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from typing import Any

from phalanx.core import mcapio, wire
from phalanx.shell.node import Node
from phalanx.shell.runtime import ServiceRole, command_handler, run_service
from phalanx.shell.settings import ReplaySettings, add_arguments
from recorder.player import (  # noqa: F401 - the replay's API: tests and benchmarks use it from here
    Player,
    ReplayError,
    Timeline,
    keyboard,
    load_timeline,
    progress_bar,
    remap_key,
    report,
)
from recorder.writer import write_heartbeat

STATUS_EVERY_S = 0.5
LINGER_S = 0.2  # let the last puts leave before the token and the queryable go


class _RateIsNowSpeed(argparse.Action):
    """``--rate`` was replay's speed factor, while it is Hz for every process of a swarm: one line."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: Any, values: Any, option_string: Any = None) -> None:
        parser.error(
            "--rate: replay's speed factor is --speed now (--speed 2: twice the recorded pace, --speed max); "
            "--rate is the ticks per second of a swarm's processes"
        )


def configure(parser: argparse.ArgumentParser) -> None:
    add_arguments(parser, ReplaySettings)
    parser.add_argument("--rate", nargs="?", action=_RateIsNowSpeed, help=argparse.SUPPRESS)


class Replaying(ServiceRole):
    """The player's thread, watched every 0.1 s: the progress bar, ``status/replay/0`` every
    0.5 s and the heartbeat; done when the player is."""

    every_s = 0.1

    def __init__(self, player: Player, status_pub: Any, run_id: str, heartbeat: str | None, bar: Any):
        self.player, self.status_pub, self.run_id, self.heartbeat, self.bar = player, status_pub, run_id, heartbeat, bar
        self.thread = threading.Thread(target=player.run, name="replay", daemon=True)
        self.t0 = time.perf_counter()
        self.elapsed = 0.0
        self.last_status = 0.0
        self.thread.start()

    def poll(self) -> bool:
        if not self.thread.is_alive():
            return False
        s = self.player.state()
        if self.bar is not None:
            self.bar.n = round(s["position_s"] - s["start_s"], 3)
            self.bar.set_postfix_str(f"{s['state']} ×{s['speed'] or 'max'} {s['published']} msgs", refresh=True)
        now = time.perf_counter()
        if now - self.last_status >= STATUS_EVERY_S:
            self.last_status = now
            self.status_pub.put(wire.encode(self.player.status_msg(s)))
            write_heartbeat(self.heartbeat, {"role": "replay", "run": self.run_id, **s})
        return True

    def finish(self) -> None:
        player = self.player
        player.stop.set()  # (the node's stop event: the process ends)
        with player.cv:
            player.cv.notify_all()
        self.thread.join(2.0)
        if self.bar is not None:
            self.bar.close()
        self.elapsed = time.perf_counter() - self.t0
        time.sleep(LINGER_S)


def run(cli_args: argparse.Namespace) -> int:
    args = ReplaySettings.from_args(cli_args)
    globs = [g.strip() for item in (args.topics or []) for g in item.split(",") if g.strip()] or None
    tl = load_timeline(args.file, start_s=args.start, end_s=args.end, topics=globs)
    identity = None
    if args.secure is not None:
        from phalanx.shell.secure import identity_of

        identity = identity_of(args)
    # the replayer may not read the run's liveliness tokens (--secure): no watch of them
    base = args.on_run(args.replay_run or wire.DEFAULT_RUN)
    with Node(base, "replay", raise_on_signal=False, identity=identity, watch_alive=False) as node:
        run_id = args.replay_run or node.free_run("replay", "replay")
        with node.view(args.on_run(run_id)) as out:
            pubs = {t: out.publisher(remap_key(t, run_id) or "") for t in set(tl.topics)}

            def publish(topic: str, payload: bytes) -> None:
                pubs[topic].put(payload)

            player = Player(tl, publish, speed=args.speed_factor, loop=args.loop, paused=args.paused, stop=node.stop)
            apply = lambda cmd: wire.CommandReply(ok=True, data=player.command(cmd))  # noqa: E731
            out.queryable(
                wire.control_key(run_id, "replay"), command_handler(wire.ReplayCommand, apply, counters=node.counters)
            )
            out.ready()  # alive/replay/0
            status_pub = out.keep(node.session.declare_publisher(wire.status_key(run_id, "replay")))
            src = mcapio.open_recording(args.file).run or "?"
            speed_s = "max" if not math.isfinite(args.speed_factor) else f"{args.speed_factor:g}"
            print(
                f"replay: {len(tl)} messages of run '{src}' ({tl.duration_s:.3f} s) onto run '{run_id}' at speed {speed_s}"
                f"{' (paused)' if args.paused else ''}; control: {wire.control_key(run_id, 'replay')}",
                file=sys.stderr,
                flush=True,
            )
            if args.wait_s > 0:
                node.stop.wait(args.wait_s)
            if sys.stdin.isatty():
                threading.Thread(target=keyboard, args=(player, node.stop), daemon=True).start()
            heartbeat = str(args.heartbeat) if args.heartbeat else None
            role = Replaying(player, status_pub, run_id, heartbeat, progress_bar(tl, run_id, wanted=args.progress))
            run_service(role, node.stop)
    report(player, run_id, role.elapsed, args.stats_json)
    return 0
