"""``phalanx up SCENARIO``: the whole swarm as processes over Zenoh, supervised.

Starts one ``python -m agents`` per follower, one ``python -m leader`` per leader, ``netem``,
``adversary`` (and the dashboard and recorder when asked/available) as separate executables. The
default Zenoh topology is embedded: this process is the seed peer on ``tcp/127.0.0.1:<free port>``,
every child connects to it and listens on ``tcp/127.0.0.1:0`` (gossip builds the mesh; multicast
is off). ``--connect``/``--listen`` (or ``PHALANX_ZENOH_CONNECT``/``PHALANX_ZENOH_LISTEN``) point
everything at other endpoints instead.

It prints what runs where, a one-line progress status, stops everything on Ctrl-C/SIGTERM or at
``--duration``, and exits non-zero when a process failed. ``--json FILE`` writes the
``phalanx simulate --json`` object computed (by :mod:`phalanx.core.telemetry`) from the telemetry the
processes published. In realtime it broadcasts the shared epoch once every process is alive
(``status/up/0``, ``stats.epoch``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict
from importlib.util import find_spec
from pathlib import Path
from typing import Any

from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.shell.runtime import Node, add_common_args, env_for_children, sample_every, settings_from_args

ROOT = Path(__file__).resolve().parent.parent


def configure(p: argparse.ArgumentParser) -> None:
    add_common_args(p)
    p.add_argument("--json", default=None, metavar="FILE", help="write the `phalanx simulate --json` object of the run")
    p.add_argument("--record", default=None, metavar="OUT.mcap", help="also record the run (starts `python -m recorder`)")
    p.add_argument("--dashboard", dest="dashboard", action="store_true", default=None, help="start the dashboard (default: when available)")
    p.add_argument("--no-dashboard", dest="dashboard", action="store_false")
    p.add_argument("--host", default="127.0.0.1", help="dashboard bind address")
    p.add_argument("--port", type=int, default=8000, help="dashboard port")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _has_module(name: str) -> bool:
    try:
        return find_spec(name) is not None and find_spec(f"{name}.__main__") is not None
    except (ImportError, ValueError):
        return False


class Child:
    def __init__(self, role: str, ident: Any, argv: list[str]):
        self.role, self.ident, self.argv = role, ident, argv
        self.proc: subprocess.Popen | None = None
        self.rc: int | None = None

    @property
    def name(self) -> str:
        return f"{self.role} {self.ident}" if self.ident is not None else self.role

    def start(self, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(self.argv, env=env, stdin=subprocess.DEVNULL)

    def poll(self) -> int | None:
        if self.rc is None and self.proc is not None:
            self.rc = self.proc.poll()
        return self.rc


class Collector:
    """Callbacks append raw payloads; decoding happens after the run (or for the progress line)."""

    def __init__(self) -> None:
        self.raw: dict[str, list[bytes]] = defaultdict(list)
        self.latest_status: dict[str, bytes] = {}
        self.latest_tel: dict[str, bytes] = {}

    def cb(self, tag: str):
        lst = self.raw[tag]
        append = lst.append

        def f(sample) -> None:
            append(sample.payload.to_bytes())

        return f

    def cb_status(self, sample) -> None:
        self.latest_status[str(sample.key_expr)] = sample.payload.to_bytes()

    def decoded(self, tag: str, model):
        out = []
        bad = 0
        for b in self.raw[tag]:
            try:
                out.append(wire.decode(b, model))
            except wire.BadMessage:
                bad += 1
        return out, bad


def run(args: argparse.Namespace) -> int:
    from phalanx.core.scenario import load_scenario

    settings = settings_from_args(args)
    sc = load_scenario(settings.scenario)  # (a design error is reported by the agents, one line each)
    method = settings.method or sc.controller.method
    dt = 1.0 / settings.rate if (settings.mode == "realtime" and settings.rate) else sc.timing.dt
    if settings.sample is not None and settings.sample < dt * (1 - 1e-9):
        raise PhalanxError(f"--sample {settings.sample} must be >= dt = {dt}")
    # the grid the processes publish telemetry on (phalanx.shell.runtime.sample_every), and so the --json's
    sample = sample_every(settings, sc, dt) * dt
    if args.record and not _has_module("recorder"):
        raise PhalanxError("--record: the recorder is not available in this build (recorder/__main__.py is missing)")
    want_dash = args.dashboard
    if want_dash and not _has_module("dashboard"):
        raise PhalanxError("--dashboard: the dashboard is not available in this build (dashboard/__main__.py is missing)")
    if want_dash is None:
        want_dash = _has_module("dashboard")

    seed_ep = None
    own = settings
    if not settings.listen and not settings.connect:
        seed_ep = f"tcp/127.0.0.1:{_free_port()}"
        own = settings.model_copy(update={"zenoh_listen": seed_ep})
    child_connect = ",".join([e for e in [seed_ep, *settings.connect] if e])
    child_listen = ",".join(settings.listen) if settings.listen else ("tcp/127.0.0.1:0" if settings.zenoh_mode != "client" else "")

    common: list[str] = ["--run", settings.run, "--mode", settings.mode]
    if settings.mode == "realtime":
        common += ["--rate", repr(1.0 / dt)]
    if settings.duration is not None:
        common += ["--duration", repr(settings.duration)]
    if settings.method:
        common += ["--method", settings.method]
    if child_connect:
        common += ["--connect", child_connect]
    if child_listen:
        common += ["--listen", child_listen]
    common += ["--zenoh-mode", settings.zenoh_mode]
    for flag, field in (("--tick-timeout", "tick_timeout"), ("--sensor-timeout", "sensor_timeout"), ("--start-timeout", "start_timeout")):
        if field in settings.model_fields_set:
            common += [flag, repr(getattr(settings, field))]
    if settings.seed is not None:
        common += ["--seed", str(settings.seed)]
    if settings.sample is not None:
        common += ["--sample", repr(settings.sample)]
    awaited = ["up/0"] + (["recorder/0"] if args.record else [])
    py = [sys.executable, "-m"]
    children: list[Child] = []
    # with a recording, every process waits for the recorder before its first message (so the
    # file holds all of them); netem also waits for `up` itself before tick 0
    rec_wait = ["--await", "recorder/0"] if args.record else []
    for i in sc.follower_ids:
        children.append(Child("agent", i, py + ["agents", settings.scenario, "--id", str(i), *common, *rec_wait]))
    for k in sc.leader_ids:
        children.append(Child("leader", k, py + ["leader", settings.scenario, "--id", str(k), *common, *rec_wait]))
    children.append(Child("netem", None, py + ["netem", settings.scenario, *common, "--await", ",".join(awaited)]))
    children.append(Child("adversary", None, py + ["adversary", settings.scenario, *common, *rec_wait]))
    zflags = (["--connect", child_connect] if child_connect else []) + (["--listen", child_listen] if child_listen else [])
    if args.record:
        rec = py + ["recorder", args.record, "--run", settings.run, "--scenario", settings.scenario, *zflags]
        if settings.duration is not None:
            rec += ["--duration", repr(settings.duration)]
        if dt != sc.timing.dt:
            rec += ["--dt", repr(dt)]
        if not math.isclose(sample, sc.timing.sample_s, rel_tol=1e-9):
            rec += ["--sample", repr(sample)]
        children.append(Child("recorder", None, rec))
    if want_dash:
        dash = py + ["dashboard", settings.scenario, "--run", settings.run, "--host", args.host, "--port", str(args.port),
                     "--mode", settings.mode, *zflags]
        children.append(Child("dashboard", None, dash))
    essential = [c for c in children if c.role in ("agent", "leader", "netem", "adversary", "recorder")]

    collector = Collector()
    status_rc = 0
    out_lines: list[str] = []
    with Node(own, "up", 0) as node:
        run_id = node.run
        s = node.session
        for tag, kind in (("telemetry", "telemetry"), ("leader", "leader"), ("attack", "attack")):
            node.keep(s.declare_subscriber(wire.key(run_id, kind, "*"), collector.cb(tag)))
        node.keep(s.declare_subscriber(wire.topology_key(run_id), collector.cb("topology")))
        node.keep(s.declare_subscriber(wire.key(run_id, "status", "**"), collector.cb_status))
        node.ready()
        pub_epoch = node.publisher(wire.status_key(run_id, "up", 0))
        env = env_for_children()
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        where = seed_ep or child_connect or "(Zenoh defaults)"
        print(f"phalanx up: scenario {sc.name}, run '{run_id}', mode {settings.mode}"
              + (f" at {1.0 / dt:g} Hz" if settings.mode == "realtime" else f", dt = {dt:g} s")
              + (f", duration {settings.duration:g} s" if settings.duration else "")
              + f"; Zenoh seed {where}", file=sys.stderr)
        stopped_by_signal = False
        t0 = time.monotonic()
        epoch: float | None = None
        try:
            for c in children:
                c.start(env)
                extra = f"  http://{args.host}:{args.port}/" if c.role == "dashboard" else ""
                print(f"  {c.name:<12} pid {c.proc.pid:<8} {' '.join(c.argv[2:4])}{extra}", file=sys.stderr)
            status_rc, epoch = _supervise(node, settings, args, children, essential, collector, pub_epoch, dt, t0)
        except SystemExit:
            stopped_by_signal = True
            print("\nphalanx up: stopping (signal)", file=sys.stderr)
        finally:
            _stop_all(children)
        for c in children:
            rc = c.poll()
            if rc not in (0, None) and not (stopped_by_signal and rc in (-signal.SIGTERM, -signal.SIGINT)):
                out_lines.append(f"phalanx up: {c.name} exited with code {rc}")
                status_rc = status_rc or 1
        time.sleep(0.2)
        summary = _summary(collector)
    print("", file=sys.stderr)
    for line in out_lines:
        print(line, file=sys.stderr)
    for line in summary:
        print(line, file=sys.stderr)
    if args.json:
        from phalanx.core.telemetry import results_from_messages

        tel, bad_t = collector.decoded("telemetry", wire.TelemetryMsg)
        lead, _ = collector.decoded("leader", wire.LeaderMsg)
        att, _ = collector.decoded("attack", wire.AttackMsg)
        top, _ = collector.decoded("topology", wire.TopologyMsg)
        last_tick = None
        if settings.duration is not None:
            last_tick = int(round(settings.duration / dt))
            tel = [m for m in tel if m.tick <= last_tick]
            if tel and settings.mode == "realtime":
                last_tick = min(last_tick, max(m.tick for m in tel))
        if settings.mode == "realtime" and tel:
            # realtime ticks count from the epoch; a swarm that starts late has no early samples
            pass
        res = results_from_messages(sc, tel, lead, att, top, method=method, dt=dt, sample_s=sample, last_tick=last_tick)
        res["run"] = {
            "mode": settings.mode, "rate_hz": 1.0 / dt, "telemetry_messages": len(tel), "bad_messages": bad_t,
            "processes": {c.name: c.rc for c in children},
        }
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res))
        e_last = next((v for v in reversed(res["E"]) if v is not None), None)
        print(f"wrote {args.json} ({len(res['times'])} samples, E(end) = {e_last if e_last is None else f'{e_last:.4g}'})", file=sys.stderr)
    return status_rc


def _supervise(node, settings, args, children, essential, collector, pub_epoch, dt, t0) -> tuple[int, float | None]:
    """Wait for the run to end; returns (exit code, epoch)."""
    epoch = None
    expected = [(c.role, str(c.ident if c.ident is not None else 0)) for c in essential]
    last_print = 0.0
    last_epoch_put = 0.0
    tty = sys.stderr.isatty()
    while True:
        now = time.monotonic()
        failed = [c for c in essential if c.poll() not in (None, 0)]
        if failed:
            for c in failed:
                print(f"\nphalanx up: {c.name} failed (exit code {c.rc}); stopping the swarm", file=sys.stderr)
            return 1, epoch
        if all(c.poll() == 0 for c in essential if c.role != "recorder"):
            return 0, epoch
        if settings.mode == "realtime":
            if epoch is None:
                snap = node.alive.snapshot()
                if all(w in snap for w in expected):
                    epoch = time.time() + 0.5
                elif now - t0 > settings.start_timeout:
                    missing = [f"{r}/{i}" for r, i in expected if (r, i) not in snap]
                    print(f"\nphalanx up: not alive after {settings.start_timeout:g} s: {', '.join(missing)}", file=sys.stderr)
                    return 1, epoch
            if epoch is not None and now - last_epoch_put > 0.5:
                pub_epoch.put(wire.encode(wire.StatusMsg(role="up", stats={"epoch": epoch})))
                last_epoch_put = now
            if epoch is not None and settings.duration is not None and time.time() > epoch + settings.duration + 15.0:
                print("\nphalanx up: the run did not end by itself; stopping it", file=sys.stderr)
                return 1, epoch
        if not args.quiet and now - last_print > (0.5 if tty else 2.0):
            last_print = now
            line = _progress(node, collector, settings, dt, epoch)
            print(("\r" + line + "\033[K") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)
        time.sleep(0.05)


def _progress(node, collector, settings, dt, epoch) -> str:
    snap = node.alive.snapshot()
    agents = sum(1 for r, _ in snap if r == "agent")
    leaders = sum(1 for r, _ in snap if r == "leader")
    others = ",".join(sorted(r for r, _ in snap if r not in ("agent", "leader", "up")))
    tel = collector.raw["telemetry"]
    tick = 0
    if tel:
        try:
            tick = wire.decode(tel[-1], wire.TelemetryMsg).tick
        except wire.BadMessage:
            pass
    total = f"/{int(round(settings.duration / dt))}" if settings.duration else ""
    state = "waiting for the epoch" if settings.mode == "realtime" and epoch is None else f"tick {tick}{total} t={tick * dt:.2f} s"
    return f"[{settings.mode}] {state}  alive: {agents} agents, {leaders} leaders, {others}  telemetry {len(tel)}"


def _stop_all(children: list[Child]) -> None:
    live = [c for c in children if c.proc is not None and c.poll() is None]
    for c in live:
        try:
            c.proc.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            pass
    end = time.monotonic() + 3.0
    for c in live:
        try:
            c.rc = c.proc.wait(max(0.05, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.rc = c.proc.wait()
            print(f"phalanx up: {c.name} did not stop on SIGTERM; killed", file=sys.stderr)


def _summary(collector: Collector) -> list[str]:
    rows = []
    for key in sorted(collector.latest_status):
        try:
            m = wire.decode(collector.latest_status[key], wire.StatusMsg)
        except wire.BadMessage:
            continue
        if m.role == "up":
            continue
        st = m.stats
        parts = [f"{m.role + (' ' + str(m.ident) if m.role in ('agent', 'leader') else ''):<12} tick {m.tick:<7}"]
        if "deadline_misses" in st:
            parts.append(f"misses {int(st['deadline_misses'])}/{int(st.get('ticks', 0))}")
        for name in ("sensor_to_controller", "neighbour", "estimate_lateness"):
            if f"{name}_p50_ms" in st:
                parts.append(f"{name} p50 {st[name + '_p50_ms']:.3f} ms p99 {st[name + '_p99_ms']:.3f} ms")
        bad = m.counters.get("dropped_bad", 0)
        if bad:
            parts.append(f"dropped_bad {bad}")
        for c in ("fallback_ticks", "net_timeouts", "timeouts"):
            if m.counters.get(c):
                parts.append(f"{c} {m.counters[c]}")
        rows.append("  " + "  ".join(parts))
    return (["phalanx up: per-process status"] + rows) if rows else []
