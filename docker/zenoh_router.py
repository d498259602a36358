#!/usr/bin/env python3
"""A Zenoh router (and realtime epoch beacon) for Phalanx deployments without `phalanx up`.

    phalanx-zenoh-router [--listen tcp/0.0.0.0:7447[,EP...]] [--connect EP[,EP]] [--heartbeat FILE]
                         [--run ID] [--epoch-delay S | --no-epoch]

Every other process connects to it (PHALANX_ZENOH_CONNECT=tcp/<router>:7447): Docker networks and
most multi-host setups have no multicast, so one well-known endpoint seeds the mesh. It is a plain
eclipse-zenoh session in router mode with multicast scouting off.

Realtime processes started with ``--epoch auto`` (the default) take their shared time origin from
the status message that `phalanx up` publishes on ``phalanx/<run>/status/up/0``. With no `phalanx up`
(docker compose), this router plays that part: it fixes epoch = its start + ``--epoch-delay``
seconds (env PHALANX_EPOCH_DELAY, default 90: long enough for every container to start on a
loaded 2-core machine) and
re-publishes it every 0.5 s, so every process, even one restarted later, ticks on the same clock.
An explicit PHALANX_EPOCH (unix seconds) is published as it is.

It touches FILE every second for container healthchecks; SIGTERM/SIGINT close the session and exit 0.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path


def _eps(s: str | None) -> list[str]:
    return [e.strip() for e in (s or "").split(",") if e.strip()]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="phalanx-zenoh-router", description=__doc__.splitlines()[0])
    p.add_argument("--listen", default=os.environ.get("PHALANX_ZENOH_LISTEN") or "tcp/0.0.0.0:7447")
    p.add_argument("--connect", default=os.environ.get("PHALANX_ZENOH_CONNECT") or "")
    p.add_argument("--heartbeat", default=None, help="file touched every second")
    p.add_argument("--run", default=os.environ.get("PHALANX_RUN") or None, help="run id (env PHALANX_RUN)")
    p.add_argument("--epoch-delay", type=float, default=float(os.environ.get("PHALANX_EPOCH_DELAY") or 90.0))
    p.add_argument("--no-epoch", action="store_true", help="route only; publish no epoch")
    args = p.parse_args(argv)

    import zenoh

    zenoh.init_log_from_env_or("error")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(_eps(args.listen)))
    if _eps(args.connect):
        cfg.insert_json5("connect/endpoints", json.dumps(_eps(args.connect)))

    def _stop(signum, _frame):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    hb = Path(args.heartbeat) if args.heartbeat else None
    beacon = None
    if not args.no_epoch:
        from phalanx.core import wire

        run = args.run or wire.DEFAULT_RUN
        given = os.environ.get("PHALANX_EPOCH", "auto").strip()
        try:
            epoch = float(given)
        except ValueError:
            epoch = time.time() + args.epoch_delay
        beacon = (wire.status_key(run, "up", 0), epoch, wire, run)
    with zenoh.open(cfg) as session:
        print(f"zenoh router {session.zid()} listening on {', '.join(_eps(args.listen))}", flush=True)
        pub = None
        if beacon is not None:
            key, epoch, wire, run = beacon
            pub = session.declare_publisher(key)
            print(f"realtime epoch {epoch:.3f} (in {epoch - time.time():.1f} s) on {key}", flush=True)
        try:
            last_beat = 0.0
            while True:
                now = time.time()
                if pub is not None:
                    msg = wire.StatusMsg(role="up", ident=0, tick=0, t=max(0.0, now - epoch), stats={"epoch": epoch})
                    pub.put(wire.encode(msg))
                if hb is not None and now - last_beat >= 1.0:
                    hb.touch()
                    last_beat = now
                time.sleep(0.5)
        except SystemExit:
            pass
    print("zenoh router stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
