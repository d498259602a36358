"""The raw Zenoh floor of the lockstep message path: the same processes and messages per tick as
a Phalanx lockstep run, with no control code (no validation, no step, no telemetry model).

    agent i   --sensor/i-->  adversary  --measured/i-->  agent i
    agent i   --estimate/i--> netem (waits for all)  --net/i--> agent i, --netem/topology-->
    leader    --leader/0-->   netem;   leader advances on netem/topology

``python bench/raw_chain.py ROLE --n N --run RUN --connect EP [--id I] [--ticks T] [--path P] [--pace HZ]``;
the bench starts one process per role and agent, like `phalanx up`. ``--path`` is how a process
receives (the message path under test, everything else equal). ``--pace HZ`` has the leader start
tick k no earlier than k / HZ after its first: the chain at a realtime rate, whose CPU is the floor
of a realtime swarm's at that rate. ``RAW_ZENOH_SET='{"key": value, ...}'`` inserts Zenoh config
keys into every session of the chain, the bench's own included (for experiments: e.g.
``{"transport/unicast/lowlatency": true, "transport/unicast/qos/enabled": false}`` measured no
gain, 0.93x the lockstep ticks/s at the same paced CPU, three pairs on 2 cores):

- ``old``: a Python callback per subscription, each run on a Python thread of its own by
  zenoh-python (``indirect=True``, the default), into a ``queue.Queue`` (Phalanx before issue 12);
- ``direct``: ``handlers.Callback(indirect=False)`` — run on Zenoh's receive thread — into one
  ``queue.SimpleQueue`` (Phalanx's :class:`phalanx.shell.node.Inbox`);
- ``fifo``: a Rust ``FifoChannel`` handler read with a blocking ``recv()`` (no Python in Zenoh's
  receive thread at all); an agent's two inputs through one wildcard subscription.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import time

import orjson
import zenoh


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["agent", "adversary", "netem", "leader"])
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--id", type=int, default=0)
    p.add_argument("--run", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--ticks", type=int, default=2000)
    p.add_argument("--path", choices=["old", "direct", "fifo"], default="old")
    p.add_argument("--pace", type=float, default=0.0, help="leader: at most this many ticks/s (0: as fast as it goes)")
    a = p.parse_args()

    def stop(*_):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("open/return_conditions/declares", "false")
    cfg.insert_json5("connect/endpoints", json.dumps([a.connect]))
    cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    for key, value in json.loads(os.environ.get("RAW_ZENOH_SET", "{}")).items():  # experiments
        cfg.insert_json5(key, json.dumps(value))
    zenoh.init_log_from_env_or("error")
    root = f"raw/{a.run}"
    q: queue.Queue | queue.SimpleQueue = queue.Queue() if a.path == "old" else queue.SimpleQueue()
    fifos: list = []

    def cb(s):
        q.put_nowait((str(s.key_expr), s.payload.to_bytes()))

    def handler():
        if a.path == "direct":
            return zenoh.handlers.Callback(cb, indirect=False)
        return cb

    class Fifo:
        """recv() over FIFO subscriptions: blocking on the only one, else round-robin polling."""

        def get(self):
            if len(fifos) == 1:
                smp = fifos[0].handler.recv()
                return str(smp.key_expr), smp.payload.to_bytes()
            while True:
                for f in fifos:
                    smp = f.handler.try_recv()
                    if smp is not None:
                        return str(smp.key_expr), smp.payload.to_bytes()
                time.sleep(20e-6)

    def sub(key):
        if a.path == "fifo":
            s_ = s.declare_subscriber(key, zenoh.handlers.FifoChannel(4096))
            fifos.append(s_)
            return s_
        return s.declare_subscriber(key, handler())

    BLOCK = zenoh.CongestionControl.BLOCK
    with zenoh.open(cfg) as s:
        subs = []
        pubs = {}

        def pub(key):
            pubs[key] = s.declare_publisher(key, congestion_control=BLOCK)
            return pubs[key]

        ids = list(range(1, a.n + 1))
        if a.role == "agent":
            i = a.id
            if a.path == "fifo":  # one channel for both inputs: a wildcard, remote puts only
                s_ = s.declare_subscriber(
                    f"{root}/*/{i}", zenoh.handlers.FifoChannel(4096), allowed_origin=zenoh.Locality.REMOTE
                )
                fifos.append(s_)
                subs.append(s_)
            else:
                subs += [sub(f"{root}/measured/{i}"), sub(f"{root}/net/{i}")]
            ps, pe, pt = pub(f"{root}/sensor/{i}"), pub(f"{root}/estimate/{i}"), pub(f"{root}/telemetry/{i}")
        elif a.role == "adversary":
            subs.append(sub(f"{root}/sensor/*"))
            pm = {i: pub(f"{root}/measured/{i}") for i in ids}
        elif a.role == "netem":
            subs += [sub(f"{root}/estimate/*"), sub(f"{root}/leader/*")]
            pn = {i: pub(f"{root}/net/{i}") for i in ids}
            ptop = pub(f"{root}/topology")
        else:
            subs.append(sub(f"{root}/topology"))
            pl = pub(f"{root}/leader/0")
        token = s.liveliness().declare_token(f"{root}/alive/{a.role}/{a.id}")  # noqa: F841
        # wait for everyone (same barrier as netem's start in a Phalanx run)
        if a.role == "netem":
            seen: set[str] = set()
            want = {f"agent/{i}" for i in ids} | {"leader/0", "adversary/0", "bench/0"}
            lq: queue.Queue = queue.Queue()
            live = s.liveliness().declare_subscriber(
                f"{root}/alive/**", lambda smp: lq.put_nowait(str(smp.key_expr)), history=True
            )
            while not want <= seen:
                seen.add("/".join(lq.get().split("/")[-2:]))
            live.undeclare()
        elif a.role in ("agent", "leader"):
            # agents and the leader start once netem and the adversary (and their subscriptions) are up
            seen2: set[str] = set()
            want2 = {"netem/0", "adversary/0"}
            lq2: queue.Queue = queue.Queue()
            live = s.liveliness().declare_subscriber(
                f"{root}/alive/**", lambda smp: lq2.put_nowait(str(smp.key_expr)), history=True
            )
            while not want2 <= seen2:
                seen2.add("/".join(lq2.get().split("/")[-2:]))
            live.undeclare()
        if a.path == "fifo":
            q = Fifo()  # type: ignore[assignment]
        payload = {"agent": a.id, "tick": 0, "t": 0.0, "y": [0.123456789, -1.23456789], "zeta": [0.5, -0.25]}
        if a.role == "agent":
            for k in range(a.ticks):
                payload["tick"] = k
                b = orjson.dumps(payload)
                ps.put(b)
                pe.put(b)
                got = 0
                while got < 2:
                    key, v = q.get()
                    if key != "alive" and orjson.loads(v)["tick"] == k:
                        got += 1
                pt.put(b)
        elif a.role == "adversary":
            while True:
                key, v = q.get()
                if key != "alive":
                    pm[int(key.rsplit("/", 1)[1])].put(v)
        elif a.role == "netem":
            pending: dict[int, int] = {}
            k = 0
            while k < a.ticks:
                key, v = q.get()
                if key == "alive":
                    continue
                t = orjson.loads(v)["tick"]
                pending[t] = pending.get(t, 0) + 1
                while pending.get(k, 0) == a.n + 1:
                    del pending[k]
                    out = orjson.dumps({"tick": k, "inputs": [{"src": 1, "weight": 1.0, "state": [0.5, -0.25]}]})
                    for i in ids:
                        pn[i].put(out)
                    ptop.put(orjson.dumps({"tick": k}))
                    k += 1
        else:
            t0 = time.perf_counter()
            for k in range(a.ticks):
                if a.pace > 0 and (wait := t0 + k / a.pace - time.perf_counter()) > 0:
                    time.sleep(wait)
                pl.put(orjson.dumps({"tick": k, "x": [1.0, -1.0]}))
                while True:
                    key, v = q.get()
                    if key != "alive" and orjson.loads(v)["tick"] == k:
                        break
        time.sleep(0.3)
        for x in subs:
            x.undeclare()
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    raise SystemExit(main())
