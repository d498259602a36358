"""``phalanx router`` (the image's ``phalanx-zenoh-router``): a Zenoh router that starts realtime runs.

Every other process connects to it (``PHALANX_ZENOH_CONNECT=tcp/<router>:7447``): Docker networks
and most multi-host setups have no multicast, so one well-known endpoint seeds the mesh. It is a
Phalanx node in Zenoh router mode (multicast scouting off).

Realtime processes started with ``--epoch auto`` take their shared time origin from
``phalanx/<run>/epoch`` (an :class:`~phalanx.core.wire.EpochMsg`), which ``phalanx up`` publishes; without ``phalanx up`` (docker
compose) this router plays that part through the same :class:`~phalanx.cli.conductor.Conductor`:
with ``--scenario`` it waits until every process of the run is alive, at ``--rate auto`` times their
lockstep probe first and picks the rate, then fixes the epoch and re-publishes it (and the rate)
every 0.5 s, so a process restarted later ticks on the same clock. Without ``--scenario``, the
epoch is its start + ``--epoch-delay`` (or ``--epoch``). It touches ``--heartbeat`` every second;
SIGTERM/SIGINT end its service loop (:func:`~phalanx.shell.runtime.run_service`), close the session and exit 0.
"""

from __future__ import annotations

import argparse
import sys
import time

from phalanx.cli.conductor import Conductor
from phalanx.core.errors import PhalanxError
from phalanx.core.scenario import Timing, load_scenario
from phalanx.core.timing import RunTiming
from phalanx.shell.clock import Epoch
from phalanx.shell.node import Node, log
from phalanx.shell.runtime import ServiceRole, run_service
from phalanx.shell.settings import RouterSettings, add_arguments


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, RouterSettings)


class Starting(ServiceRole):
    """The router's periodic work: drive the :class:`Conductor` (if it has a run to start) and say
    the epoch once it is fixed. Run by :func:`run_service` on the node's stop event, as every
    service role is: SIGTERM/SIGINT end the loop, and the session closes with the node."""

    every_s = 0.1

    def __init__(self, conductor: Conductor | None) -> None:
        self.conductor = conductor
        self.said = False
        self.error: str | None = None

    def poll(self) -> bool:
        c = self.conductor
        if c is None:
            return True
        self.error = c.poll()
        if self.error is not None:
            log("router", self.error)
            return False
        if c.epoch is not None and not self.said:
            self.said = True
            auto = f" (--rate auto: the probe ran {c.auto['probe_ticks_per_s']:.0f} ticks/s)" if c.auto else ""
            rate = f"{c.rate_hz:g} Hz" if c.rate_hz else "the processes' own rate"
            print(f"realtime epoch {c.epoch:.3f} (in {c.epoch - time.time():.1f} s) at {rate}{auto}", flush=True)
        return True


def run(args: argparse.Namespace) -> int:
    s = RouterSettings.from_args(args)
    sc = load_scenario(s.scenario) if s.scenario else None
    if s.rate == "auto" and sc is None:
        raise PhalanxError("--rate auto needs --scenario (the run's processes to probe)")
    with Node(s, "router", 0, raise_on_signal=False) as node:
        print(f"zenoh router {node.session.zid()} listening on {', '.join(s.listen)}", flush=True)
        node.ready()
        conductor = None
        if not s.no_epoch and s.mode == "realtime":
            given = Epoch.parse(s.epoch)
            if sc is not None:
                expected = (
                    [("agent", str(i)) for i in sc.follower_ids]
                    + [("leader", str(k)) for k in sc.leader_ids]
                    + [("netem", "0"), ("adversary", "0")]
                )
                timing: RunTiming | None = RunTiming.of(sc.timing, mode="realtime", rate=s.rate)
            else:  # no scenario: the rate if one is given, else the processes' own dt
                expected = []
                timing = RunTiming.of(Timing(), mode="realtime", rate=s.rate) if isinstance(s.rate, float) else None
                given = given if given is not None else time.time() + s.epoch_delay
            conductor = Conductor(
                node,
                timing,
                auto=s.rate == "auto",
                expected=expected,
                epoch=given,
                start_timeout_s=s.start_timeout,
                source="router",
            )
        role = Starting(conductor)
        run_service(role, node.stop)
    if role.error is not None:
        return 1
    print("zenoh router stopped", file=sys.stderr, flush=True)
    return 0
