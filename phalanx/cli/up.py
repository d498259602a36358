"""``phalanx up SCENARIO``: the whole swarm as processes over Zenoh, supervised.

Designs the scenario once and hands the design to the agents (``--design FILE``), then starts one
``python -m agents`` per follower, one ``python -m leader`` per leader, ``netem``, ``adversary``
(and the dashboard and recorder when asked/available) as separate executables, each from its
settings model (:mod:`phalanx.shell.settings`). The default Zenoh topology is embedded: this
process is the seed peer on ``tcp/127.0.0.1:<free port>``, every child connects to it and listens
on ``tcp/127.0.0.1:0`` (gossip builds the mesh; multicast is off). Above
:data:`~phalanx.shell.settings.STAR_ABOVE` processes (``--layout auto``; or ``--layout star``) this
process is a Zenoh router instead and every child its client: a mesh's links and their keep-alives
grow as the square of the processes. ``--connect``/``--listen`` point everything at other
endpoints instead.

It prints what runs where and a one-line progress status, stops everything on Ctrl-C/SIGTERM or
at ``--duration``, and exits non-zero when a process failed. In realtime it broadcasts the shared
epoch once every process is alive (``epoch``: an ``EpochMsg`` with the rate and dt) and watches every process's
load: when one cannot keep the rate it prints one line naming it and the rate this machine
sustains, and a run in which an agent missed more than 5 % of its ticks exits with code 3 (its
numbers are not a valid realtime result). ``--json FILE`` writes the ``phalanx simulate --json``
object computed (by :mod:`phalanx.core.telemetry`) from the telemetry the processes published, and,
in realtime, its health (``"realtime"``).

Exit codes: 0 fine, 1 a process failed, 2 a usage error, 3 a realtime run that overran.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from phalanx.cli.conductor import HEADROOM, REALTIME_SHARE, Conductor
from phalanx.cli.faults import Faults
from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.core.sampled import max_stable_dt
from phalanx.core.timing import RunTiming
from phalanx.shell.clock import Epoch
from phalanx.shell.context import SwarmContext
from phalanx.shell.node import Node, env_for_children
from phalanx.shell.ports import free_port as _free_port
from phalanx.shell.settings import (
    STAR_ABOVE,
    AdversarySettings,
    AgentSettings,
    DashboardSettings,
    LeaderSettings,
    NetemSettings,
    NodeSettings,
    RecorderSettings,
    UpSettings,
    add_arguments,
)

ROOT = Path(__file__).resolve().parent.parent.parent
EXIT_FAILED = 1
EXIT_OVERRUN = 3
OVERRUN_EXIT_RATIO = 0.05  # an agent that missed more of its ticks than this: the run is not valid


def configure(p: argparse.ArgumentParser) -> None:
    add_arguments(p, UpSettings)


def _has_module(name: str) -> bool:
    """Whether this build has the process package ``name`` and ``python -m name`` would run it."""
    try:
        package = _process_package(name)
    except ImportError:
        return False
    file = getattr(package, "__file__", None)  # None: a namespace package (a directory, no code)
    return file is not None and (Path(file).parent / "__main__.py").is_file()


def _process_package(name: str) -> ModuleType:
    """An ordinary import (up sits above the process packages; the layers contract sees it)."""
    match name:
        case "recorder":
            import recorder

            return recorder
        case "dashboard":
            import dashboard

            return dashboard
        case "bridge":
            import bridge

            return bridge
    raise ValueError(f"_has_module: {name} is not a process package up probes")


class Child:
    def __init__(self, role: str, ident: Any, argv: list[str]):
        self.role, self.ident, self.argv = role, ident, argv
        self.proc: subprocess.Popen | None = None
        self.rc: int | None = None
        self.external = False  # --external: the user runs it; argv is the reference it would have been
        self.judged = False  # its death was handled by the --on-failure policy
        self.env: dict[str, str] | None = None

    @property
    def name(self) -> str:
        return f"{self.role} {self.ident}" if self.ident is not None else self.role

    @property
    def key(self) -> str:
        return f"{self.role}/{self.ident if self.ident is not None else 0}"

    def start(self, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        """Start it (again: a restart reuses the environment of the first start)."""
        self.env = env if env is not None else self.env
        self.proc = proc = subprocess.Popen(self.argv, env=self.env, stdin=subprocess.DEVNULL)
        return proc

    def poll(self) -> int | None:
        if self.rc is None and self.proc is not None:
            self.rc = self.proc.poll()
        return self.rc


SWARM_ROLES = ("agent", "leader", "netem", "adversary")


def _check_externals(s: UpSettings, sc: Any) -> set[tuple[str, str]]:
    """``--external``'s processes, each a process of this swarm (else one line naming it)."""
    out: set[tuple[str, str]] = set()
    ids = {"agent": [str(i) for i in sc.follower_ids], "leader": [str(k) for k in sc.leader_ids]}
    for role, ident in s.externals:
        if role not in SWARM_ROLES:
            raise PhalanxError(f"--external {role}/{ident}: not a swarm role (roles: {', '.join(SWARM_ROLES)})")
        known = ids.get(role, ["0"])
        if ident not in known:
            raise PhalanxError(
                f"--external {role}/{ident}: no {role} {ident} in scenario '{sc.name}' ({role}s: {', '.join(known)})"
            )
        out.add((role, ident))
    return out


def external_instructions(p: Plan) -> list[str]:
    """What each external process must run: the reference command it replaces, the run, the
    endpoint, the design file, its keys (docs/protocol.md)."""
    s = p.settings
    lines = []
    for c in p.children:
        if not c.external:
            continue
        run = s.run
        ident = c.ident if c.ident is not None else 0
        keys_in, keys_out = _keys_of(c.role, ident, realtime=s.mode == "realtime")
        lines += [
            f"external {c.key}: start it now (up waits for its token alive/{c.key}, at most {s.start_timeout:g} s)",
            f"  the reference it replaces: {shlex.join(c.argv)}",
            f"  run id {run}; Zenoh: connect to {p.seed_ep or ','.join(s.connect) or '(Zenoh defaults)'}"
            + (
                f"; TLS identity '{c.role}-{ident}' from {s.secure}"
                if s.secure is not None and c.role in ("agent", "leader")
                else (f"; TLS identity '{c.role}' from {s.secure}" if s.secure is not None else "")
            ),
            f"  design (per-tick law under tick_maps, docs/protocol.md): {p.design_file}",
            f"  reads {', '.join(keys_in)}; writes {', '.join(keys_out)}"
            + ("; the realtime epoch (and rate) comes on epoch" if s.mode == "realtime" else "; lockstep"),
        ]
    return lines


def _keys_of(role: str, ident: Any, *, realtime: bool) -> tuple[list[str], list[str]]:
    """The keys a role reads and writes in this mode, from the key table (phalanx.core.acl; a key
    read only in realtime, the epoch, is not listed for a lockstep run)."""
    from phalanx.core import acl

    run = "<run>"
    reads, writes = [], []
    for ch in acl.CHANNELS:
        if ch.kind == "liveliness":
            continue
        for r, scope in ch.writers:
            if r == role:
                writes.append(ch.key(run, role, str(ident) if scope == "own" else "*").split(f"{run}/", 1)[1])
        for r, scope in ch.readers:
            if r == role and (realtime or "realtime" not in ch.reader_note):
                reads.append(ch.key(run, role, str(ident) if scope == "own" else "*").split(f"{run}/", 1)[1])
    return sorted(set(reads)), sorted(set(writes))


class Collector:
    """Callbacks append raw payloads; decoding happens after the run (or for the progress line)."""

    def __init__(self) -> None:
        self.raw: dict[str, list[bytes]] = defaultdict(list)
        self.latest_status: dict[str, bytes] = {}
        self.first: dict[str, float] = {}  # tag -> time.monotonic() of its first message

    def handler(self, tag: str) -> Any:
        import zenoh

        lst, first = self.raw[tag], self.first

        def cb(sample: Any) -> None:
            if not lst:
                first.setdefault(tag, time.monotonic())
            lst.append(sample.payload.to_bytes())

        return zenoh.handlers.Callback(cb, indirect=False)

    def status_handler(self) -> Any:
        import zenoh

        def cb(sample: Any) -> None:
            self.latest_status[str(sample.key_expr)] = sample.payload.to_bytes()

        return zenoh.handlers.Callback(cb, indirect=False)

    def decoded(self, tag: str, model: type[wire.M]) -> tuple[list[wire.M], int]:
        out, bad = [], 0
        for b in self.raw[tag]:
            try:
                out.append(wire.decode(b, model))
            except wire.BadMessage:
                bad += 1
        return out, bad

    def statuses(self) -> dict[str, wire.StatusMsg]:
        out = {}
        for b in list(self.latest_status.values()):
            try:
                m = wire.decode(b, wire.StatusMsg)
            except wire.BadMessage:
                continue
            if m.role != "up":
                out[f"{m.role}/{m.ident}"] = m
        return out


# --------------------------------------------------------------------------------------------
# The plan: what runs, with which flags


@dataclass
class Plan:
    settings: UpSettings
    ctx: SwarmContext
    children: list[Child]
    own: UpSettings  # this process's settings (the seed endpoint when embedded)
    seed_ep: str | None
    design_file: Path | None
    max_stable_dt: float = math.inf
    t_start: float = 0.0  # time.monotonic() when the children were started
    design: Any = None  # the Design, once computed
    tick_maps: dict[float, dict[str, Any]] = field(default_factory=dict)  # dt -> tickmap.tick_maps


def _star(s: UpSettings, processes: int) -> bool:
    """``--layout``: whether the embedded swarm is a star (this process a Zenoh router, every child its
    client) rather than a peer mesh. ``auto`` is a star above :data:`STAR_ABOVE` processes; a star
    needs the embedded topology (no --connect/--listen) and plain TCP: under ``--secure`` every peer
    enforces access control on its own links by the certificate of the process at the other end,
    which a router in between would hide."""
    embedded = not s.listen and not s.connect and s.zenoh_mode == "peer"
    if s.layout == "star":
        if not embedded:
            raise PhalanxError("--layout star: only for the embedded swarm (no --connect, --listen or --zenoh-mode)")
        if s.secure is not None:
            raise PhalanxError(
                "--layout star: not with --secure (access control is per link, by the certificate at its other end; "
                "a router would hide it): use --layout mesh"
            )
        return True
    return s.layout == "auto" and embedded and s.secure is None and processes > STAR_ABOVE


def plan(s: UpSettings, workdir: Path) -> Plan:
    """Every child's argv, from its settings model (the values up was given that the role has)."""
    ctx = SwarmContext.of(s)
    sc = ctx.scenario
    if s.record and not _has_module("recorder"):
        raise PhalanxError("--record: the recorder is not available in this build (recorder/__main__.py is missing)")
    want_dash = s.dashboard
    if want_dash and not _has_module("dashboard"):
        raise PhalanxError(
            "--dashboard: the dashboard is not available in this build (dashboard/__main__.py is missing)"
        )
    if want_dash is None:
        want_dash = _has_module("dashboard")
    if s.record is not None and not Path(s.record).parent.exists():
        raise PhalanxError(f"--record {s.record}: directory {Path(s.record).parent} does not exist")

    seed_ep = None
    own = s
    proto = "tcp" if s.secure is None else "tls"  # --secure: TLS endpoints only
    if want_dash and s.secure is not None:
        from phalanx.shell.secure import http_refusal

        refused = http_refusal(s.host, https=s.https, insecure_http=s.insecure_http)
        if refused:
            raise PhalanxError(refused)
    star = _star(s, 1 + len(sc.follower_ids) + len(sc.leader_ids) + 2 + bool(want_dash) + bool(s.record) + s.foxglove)
    if not s.listen and not s.connect:
        seed_ep = f"{proto}/127.0.0.1:{_free_port()}"
        own = s.model_copy(update={"zenoh_listen": seed_ep, **({"zenoh_mode": "router"} if star else {})})
    zenoh_flags: dict[str, Any] = {
        "zenoh_connect": ",".join([e for e in [seed_ep, *s.connect] if e]),
        "zenoh_listen": ",".join(s.listen)
        if s.listen
        else (f"{proto}/127.0.0.1:0" if s.zenoh_mode != "client" and not star else ""),
        "zenoh_mode": "client" if star else s.zenoh_mode,
        **({"secure": s.secure} if s.secure is not None else {}),
    }
    if s.rate == "auto" and s.mode != "realtime":
        raise PhalanxError("--rate auto: only with --mode realtime (lockstep has no rate)")
    # written by _run while the other processes start; where the user says, or with --external in
    # the working directory (an external process, maybe on another machine, must be given it)
    design_file = s.design_file or (
        Path(f"phalanx-design-{s.run}.json").resolve() if s.externals else workdir / "design.json"
    )
    node_common = {**s.values(fields_of=NodeSettings), **zenoh_flags, "design": design_file}
    node_common.pop("await_for", None)
    if s.mode == "realtime":
        node_common["rate"] = "auto" if s.rate == "auto" else ctx.timing.rate_hz
    rec_wait = "recorder/0" if s.record else ""
    py = [sys.executable, "-m"]
    children: list[Child] = []
    externals = _check_externals(s, sc)
    if s.native == "agents" and (sc.sensor_noise is not None or sc.detector is not None):
        raise PhalanxError(
            "--native agents: the native agent adds no sensor noise and runs no detector; its agents stay Python "
            "(drop --native, or sensor_noise and detector from the scenario)"
        )
    native = native_agent(ctx.method) if s.native == "agents" else None

    def add(role: str, ident: Any, pkg: str, cls: type[NodeSettings], **extra: Any) -> None:
        child = cls.build(**{k: v for k, v in {**node_common, **extra}.items() if k in cls.model_fields})
        # --native agents: the same argv, the program swapped
        prog = [str(native)] if native is not None and role == "agent" else py + [pkg]
        c = Child(role, ident, prog + child.argv())
        if (role, str(ident if ident is not None else 0)) in externals:
            c.external = True
        children.append(c)

    # with a recording, every process waits for the recorder before its first message (so the file
    # holds all of them); netem also waits for `up` itself before tick 0
    for i in sc.follower_ids:
        add("agent", i, "agents", AgentSettings, id=i, await_for=rec_wait)
    for k in sc.leader_ids:
        add("leader", k, "leader", LeaderSettings, id=k, await_for=rec_wait)
    add("netem", None, "netem", NetemSettings, await_for=",".join(["up/0", *([rec_wait] if rec_wait else [])]))
    add("adversary", None, "adversary", AdversarySettings, await_for=rec_wait)
    run_common = {"run": s.run, **zenoh_flags, **({"zenoh_config": s.zenoh_config} if s.zenoh_config else {})}
    if s.record:
        rec = RecorderSettings.build(
            out=s.record,
            scenario=s.scenario,
            duration=s.duration,
            dt=ctx.timing.dt if ctx.timing.retimed else None,
            sample=ctx.timing.sample_s if not math.isclose(ctx.timing.sample_s, sc.timing.sample_s) else None,
            **run_common,
        )
        children.append(Child("recorder", None, py + ["recorder", *rec.argv()]))
    if want_dash:
        https = {k: True for k in ("https", "insecure_http") if getattr(s, k)}
        dash = DashboardSettings.build(
            scenario=s.scenario, host=s.host, port=s.port, mode=s.mode, **https, **run_common
        )
        children.append(Child("dashboard", None, py + ["dashboard", *dash.argv()]))
    if s.foxglove:  # the live Foxglove view (bridge/): observes the run, not essential to it
        from phalanx.shell.settings import FoxgloveSettings

        if not _has_module("bridge"):
            raise PhalanxError("--foxglove: the bridge is not available in this build (bridge/__main__.py is missing)")
        fox = FoxgloveSettings.build(
            scenario=s.scenario,
            foxglove_port=s.foxglove_port,
            quiet=s.quiet,
            sample=ctx.timing.sample_s if not math.isclose(ctx.timing.sample_s, sc.timing.sample_s) else None,
            **run_common,
        )
        children.append(Child("foxglove", None, py + ["bridge", *fox.argv()]))
    return Plan(s, ctx, children, own, seed_ep, design_file)


def native_binary(name: str) -> Path | None:
    """A program of the Rust workspace native/ (built by ``scripts/setup.sh --native`` or
    native/ci.sh), or None. Looked for in cargo's target dir: ``$PHALANX_CARGO_TARGET_DIR``, then
    ``$CARGO_TARGET_DIR``, then the clone's ``native/target``, then native/ci.sh's default
    ``~/.cache/phalanx-cargo-target``; the first that holds ``release/<name>`` wins."""
    dirs = [os.environ.get("PHALANX_CARGO_TARGET_DIR"), os.environ.get("CARGO_TARGET_DIR")]
    dirs += [str(ROOT / "native" / "target"), str(Path.home() / ".cache" / "phalanx-cargo-target")]
    for d in dirs:
        if d and (exe := Path(d) / "release" / name).is_file() and os.access(exe, os.X_OK):
            return exe
    return None


def native_agent(method: str) -> Path:
    """``--native agents``: the native agent's binary (native/agent), which executes the design
    file's per-tick law; a nonlinear method has none (its agents stay Python)."""
    from phalanx.core.method import get_method

    if not get_method(method).linear:
        raise PhalanxError(
            f"--native agents: method '{method}' is nonlinear (it has no per-tick law): its agents stay Python; "
            "drop --native"
        )
    exe = native_binary("phalanx-agent")
    if exe is None:
        raise PhalanxError("--native: phalanx-agent is not built (scripts/setup.sh --native)")
    return exe


def write_design(p: Plan) -> None:
    """Design once, for every agent (a violated assumption is one line, exit 2); the sampled
    loop's largest stable dt comes with it."""
    from phalanx.core.design import design

    d = design(p.ctx.scenario, method=p.ctx.method)  # (the run's method's own design step too)
    p.design = d
    assert p.design_file is not None
    write_tick_maps(p, [p.ctx.timing.dt])
    p.max_stable_dt = max_stable_dt(d, p.ctx.method)


def write_tick_maps(p: Plan, dts: list[float]) -> None:
    """(Re)write the design file, with each agent's per-tick law at every dt of ``dts`` for a
    linear method (phalanx.core.tickmap: what an agent in another language executes); atomically,
    so a process reading it never sees half a file."""
    from phalanx.core.handoff import design_payload
    from phalanx.core.tickmap import NoTickMap, tick_maps

    assert p.design is not None and p.design_file is not None
    for dt in dts:
        if dt not in p.tick_maps:
            try:
                p.tick_maps[dt] = tick_maps(p.design, p.ctx.method, dt)
            except NoTickMap:
                break
    tmp = p.design_file.with_suffix(".tmp")
    tmp.write_bytes(design_payload(p.design, tick_maps=p.tick_maps))
    tmp.replace(p.design_file)


def stability_warning(method: str, dt: float, max_dt: float) -> str | None:
    """A line when the sampled loop that would run at dt is not stable (the certificate's
    sampled-data bound: :func:`phalanx.core.sampled.max_stable_dt`)."""
    if dt <= max_dt * (1 + 1e-9):
        return None
    if max_dt <= 0:
        return f"warning: method '{method}' has no stable sampled loop at any rate (see `phalanx design`)"
    return (
        f"warning: at {1 / dt:g} Hz (dt = {dt:g} s) the sampled loop of method '{method}' is not stable: its largest "
        f"stable dt is {max_dt:.4g} s, i.e. at least {1 / max_dt:.3g} Hz (see `phalanx design`)"
    )


# --------------------------------------------------------------------------------------------
# The run


def run(args: argparse.Namespace) -> int:
    s = UpSettings.from_args(args)
    with tempfile.TemporaryDirectory(prefix="phalanx-up-") as tmp:
        p = plan(s, Path(tmp))
        return _run(p)


def _run(p: Plan) -> int:
    s, ctx = p.settings, p.ctx
    sc, dt = ctx.scenario, ctx.timing.dt
    essential = [c for c in p.children if c.role in ("agent", "leader", "netem", "adversary", "recorder")]
    collector = Collector()
    out_lines: list[str] = []
    rc = 0
    stopped_by_signal = False
    with Node(p.own, "up", 0) as node:
        run_id = node.run
        ses = node.session
        if s.json_out:  # the run's results: only when asked (receiving them is ~10 % of a core at 100 Hz)
            for tag in ("telemetry", "leader", "attack"):
                node.keep(ses.declare_subscriber(wire.key(run_id, tag, "*"), collector.handler(tag)))
            node.keep(ses.declare_subscriber(wire.topology_key(run_id), collector.handler("topology")))
        node.keep(ses.declare_subscriber(wire.key(run_id, "status", "**"), collector.status_handler()))
        node.ready()
        env = env_for_children()
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        where = p.seed_ep or ",".join(s.connect) or "(Zenoh defaults)"
        # the endpoint others join on (stdout, one line: tools and tests read it)
        print(f"zenoh: {p.seed_ep or ','.join(s.listen) or ','.join(s.connect) or '(Zenoh defaults)'}", flush=True)
        print(
            f"phalanx up: scenario {sc.name}, run '{run_id}', mode {s.mode}"
            + (
                (" at a rate the probe decides (--rate auto)" if s.rate == "auto" else f" at {ctx.timing.rate_hz:g} Hz")
                if s.mode == "realtime"
                else f", dt = {dt:g} s"
            )
            + (f", duration {s.duration:g} s" if s.duration else "")
            + f"; Zenoh seed {where}"
            + (" (a router star: every process its client)" if p.own.zenoh_mode == "router" else ""),
            file=sys.stderr,
        )
        sup = Supervisor(node, p, essential, collector)
        try:
            p.t_start = time.monotonic()
            # everything but the agents starts at once; the design is computed meanwhile (seconds of
            # imports and solves that no longer come before every process), then the agents start,
            # and the adversary (an attack may need the design: worst-case)
            later = [c for c in p.children if c.role in ("agent", "adversary")]
            for c in [c for c in p.children if c not in later] + [None] + later:
                if c is None:
                    write_design(p)
                    warn = None if s.rate == "auto" else stability_warning(ctx.method, dt, p.max_stable_dt)
                    if warn:
                        print(f"phalanx up: {warn}", file=sys.stderr)
                    for line in external_instructions(p):
                        print(line, file=sys.stderr, flush=True)
                    continue
                if c.external:
                    continue
                proc = c.start(env)
                extra = f"  http{'s' if s.https else ''}://{s.host}:{s.port}/" if c.role == "dashboard" else ""
                what = c.argv[2:4] if c.argv[1:2] == ["-m"] else [Path(c.argv[0]).name, *c.argv[1:2]]
                print(f"  {c.name:<12} pid {proc.pid:<8} {' '.join(what)}{extra}", file=sys.stderr)
            rc = sup.supervise()
        except SystemExit:
            stopped_by_signal = True
            print("\nphalanx up: stopping (signal)", file=sys.stderr)
        finally:
            _stop_all(p.children)
        for c in p.children:
            crc = c.poll()
            if sup.faults.down(c.key):
                continue  # killed on purpose, or dead under --on-failure continue: in the --json's faults
            if crc not in (0, None) and not (stopped_by_signal and crc in (-signal.SIGTERM, -signal.SIGINT)):
                out_lines.append(f"phalanx up: {c.name} exited with code {crc}")
                rc = rc or EXIT_FAILED
        time.sleep(0.2)
        statuses = collector.statuses()
        if sup.conductor is not None and sup.conductor.timing is not None:  # its epoch, the rate --rate auto picked
            p.ctx = p.ctx.retimed(sup.conductor.timing)
    print("", file=sys.stderr)
    for line in out_lines:
        print(line, file=sys.stderr)
    for line in _summary(statuses):
        print(line, file=sys.stderr)
    timing = p.ctx.timing  # at the rate --rate auto picked
    health = realtime_health(statuses, timing.rate_hz, sup.cpu.load) if s.mode == "realtime" else None
    if health is not None and sup.auto:
        health["auto"] = sup.auto
    if health is not None:
        health["on_overrun"] = s.on_overrun
        health["first_overrun"] = sup.first_overrun
        health["stopped"] = sup.stopped
        if sup.stopped is not None:  # stopped at the alarm: invalid whatever the totals say
            health["overrun"] = health["invalid"] = True
    if health is not None and rc == 0 and health["invalid"]:
        worst = max(
            (kv for kv in health["processes"].items() if kv[0].startswith("agent/")), key=lambda kv: kv[1]["miss_ratio"]
        )
        print(
            f"phalanx up: realtime overrun: {worst[0]} missed {100 * worst[1]['miss_ratio']:.1f} % of its ticks "
            f"(> {100 * OVERRUN_EXIT_RATIO:g} %) at {timing.rate_hz:g} Hz: the results are not a valid realtime run"
            + ("" if stopped_by_signal else f" (exit code {EXIT_OVERRUN})")
            + "; --rate auto picks a rate this machine sustains",
            file=sys.stderr,
        )
        if not stopped_by_signal:  # a run stopped by hand ends as the user asked; one that ran its course did not hold
            rc = EXIT_OVERRUN
    missed = lockstep_misses(statuses) if s.mode == "lockstep" else None
    if missed:
        worst = max(missed.items(), key=lambda kv: sum(kv[1].values()))
        print(
            f"phalanx up: the lockstep run is not exact: {len(missed)} process(es) went on without an input "
            f"({worst[0]}: {', '.join(f'{k} {v}' for k, v in sorted(worst[1].items()))}): a process was dead, killed "
            f"or starved past --tick-timeout {s.tick_timeout:g} s; its numbers are not simulate's",
            file=sys.stderr,
        )
    if s.json_out:
        _write_json(p, collector, health, rc, sup.faults.events, missed)
    return rc


# what a lockstep process counts when it goes on without an input (the run is then not simulate's)
LOCKSTEP_MISSES = ("fallback_ticks", "net_timeouts", "timeouts", "skipped_ticks")


def lockstep_misses(statuses: dict[str, wire.StatusMsg]) -> dict[str, dict[str, int]]:
    """Per process, the inputs it went on without in a lockstep run (empty: the run was exact)."""
    out = {}
    for name, m in statuses.items():
        got = {c: int(m.counters[c]) for c in LOCKSTEP_MISSES if m.counters.get(c)}
        if got:
            out[name] = got
    return out


class Supervisor:
    """Wait for the run to end; broadcast the realtime epoch; watch the processes' load."""

    def __init__(self, node: Node, p: Plan, essential: list[Child], collector: Collector):
        self.node, self.p, self.essential, self.collector = node, p, essential, collector
        self.overrun_said: set[str] = set()
        # the first overrun alarm of the run ({process, t_s: its run time}) and, with --on-overrun
        # stop, why and when the run was stopped (run seconds): both go into --json
        self.first_overrun: dict[str, Any] | None = None
        self.stopped: dict[str, Any] | None = None
        self.cpu = ChildCPU(p.children)
        self._last_cpu = 0.0
        s = p.settings
        self.conductor: Conductor | None = None
        if s.mode == "realtime":
            expected = [(c.role, str(c.ident if c.ident is not None else 0)) for c in essential]
            epoch = Epoch.parse(s.epoch)
            self.conductor = Conductor(
                node,
                p.ctx.timing,
                auto=s.rate == "auto",
                expected=expected,
                epoch=epoch,
                delay_s=1.0,
                start_timeout_s=s.start_timeout,
                on_rate=self._rate_picked,
            )
        self._rate_said = False
        self.faults = Faults(
            p.children,
            policy=s.on_failure,
            start=lambda c: c.start(),
            publish=node.publisher(wire.fault_key(node.run)).put,
            now_s=self.run_time,
        )
        node.queryable(wire.control_key(node.run, "up"), self.faults.on_query)

    def run_time(self) -> float:
        """The run's time now: since the epoch in realtime; the newest agent tick's in lockstep."""
        if self.epoch is not None:
            return max(0.0, time.time() - self.epoch)
        ticks = [m.tick for n, m in self.collector.statuses().items() if n.startswith("agent/")]
        return self.p.ctx.timing.t(max(ticks, default=0))

    def _rate_picked(self, timing: RunTiming) -> None:
        """--rate auto decided: the per-tick law at that rate goes into the design file before the
        epoch is broadcast (an agent in another language reads it when the epoch comes)."""
        if self.p.design is not None:
            write_tick_maps(self.p, [timing.dt])

    @property
    def epoch(self) -> float | None:
        return self.conductor.epoch if self.conductor is not None else None

    @property
    def auto(self) -> dict[str, float]:
        return self.conductor.auto if self.conductor is not None else {}

    def supervise(self) -> int:
        s = self.p.settings
        last_print = last_load = 0.0
        tty = sys.stderr.isatty()
        while True:
            now = time.monotonic()
            why = self.faults.poll()  # faults due to expire; children that died (--on-failure)
            if why is not None:
                print(f"\nphalanx up: {why}", file=sys.stderr)
                return EXIT_FAILED
            if all(
                (c.poll() == 0 or self.faults.down(c.key)) and not self.faults.coming_back(c.key)
                for c in self.essential
                if c.role != "recorder" and not c.external
            ):
                return 0
            refused = self.refused()
            if refused:
                print(f"\nphalanx up: {refused}", file=sys.stderr)
                return EXIT_FAILED
            if self.conductor is not None:
                err = self.conductor.poll()
                if err is not None:
                    print(f"\nphalanx up: {err}", file=sys.stderr)
                    return EXIT_FAILED
                if self.auto and not self._rate_said:
                    self._rate_said = True
                    self.p.ctx = self.p.ctx.retimed(self.conductor.timing or self.p.ctx.timing)
                    print(
                        f"\nphalanx up: --rate auto: the swarm's lockstep probe ran {self.auto['probe_ticks_per_s']:.0f} "
                        f"ticks/s on this machine now; realtime at {self.auto['rate_hz']:g} Hz "
                        f"({REALTIME_SHARE / HEADROOM:g} of it: {HEADROOM:g}x headroom)",
                        file=sys.stderr,
                        flush=True,
                    )
                    warn = stability_warning(self.p.ctx.method, self.p.ctx.timing.dt, self.p.max_stable_dt)
                    if warn:
                        print(f"phalanx up: {warn}", file=sys.stderr, flush=True)
                if self.epoch is not None and s.duration is not None and time.time() > self.epoch + s.duration + 15.0:
                    print("\nphalanx up: the run did not end by itself; stopping it", file=sys.stderr)
                    return EXIT_FAILED
                if now - self._last_cpu > 1.0:
                    self._last_cpu = now
                    self.cpu.sample()
                if now - last_load > 0.1:
                    last_load = now
                    self.watch_load()
                    if self.stopped is not None:
                        return EXIT_OVERRUN
            if not s.quiet and now - last_print > (0.5 if tty else 2.0):
                last_print = now
                line = self.progress()
                print(("\r" + line + "\033[K") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)
            time.sleep(0.05)

    def refused(self) -> str | None:
        """A process of another protocol version (by its status): one line, and the run stops."""
        for b in list(self.collector.latest_status.values()):
            try:
                m = wire.decode(b, wire.StatusMsg)
            except wire.BadMessage:
                continue
            problem = wire.protocol_problem(m)
            if problem is not None:
                return problem
        return None

    def watch_load(self) -> None:
        """One line, the first time each process reports that it cannot keep the rate."""
        statuses = self.collector.statuses()
        for name, m in sorted(statuses.items(), key=lambda kv: kv[1].t):
            if m.stats.get("overrun", 0.0) >= 1.0 and name not in self.overrun_said:
                self.overrun_said.add(name)
                rate = self.p.ctx.timing.rate_hz
                miss = m.stats.get("window_miss_ratio", 0.0)
                print(
                    f"\nphalanx up: overrun: {name} missed {100 * miss:.0f} % of its deadlines in the last 0.5 s: "
                    f"this machine kept about {rate * (1 - miss):.0f} of its {rate:g} ticks/s on time; "
                    f"--rate auto measures a rate it sustains",
                    file=sys.stderr,
                    flush=True,
                )
                if self.first_overrun is None:
                    self.first_overrun = {"process": name, "t_s": m.t, "window_miss_ratio": miss}
        if self.first_overrun is not None and self.stopped is None and self.p.settings.on_overrun == "stop":
            now_s = time.time() - self.epoch if self.epoch is not None else math.nan
            self.stopped = {"reason": "overrun", **self.first_overrun, "stopped_at_s": now_s}
            print(
                f"phalanx up: --on-overrun stop: stopping the run at t = {now_s:.2f} s "
                f"({self.first_overrun['process']} overran at t = {self.first_overrun['t_s']:.2f} s)",
                file=sys.stderr,
                flush=True,
            )

    def progress(self) -> str:
        s, timing = self.p.settings, self.p.ctx.timing
        snap = self.node.alive.snapshot()
        agents = sum(1 for r, _ in snap if r == "agent")
        leaders = sum(1 for r, _ in snap if r == "leader")
        others = ",".join(sorted(r for r, _ in snap if r not in ("agent", "leader", "up")))
        ticks = [m.tick for n, m in self.collector.statuses().items() if n.startswith("agent/")]
        tick = max(ticks, default=0)
        total = f"/{timing.last_tick}" if timing.last_tick is not None else ""
        state = (
            "waiting for the epoch"
            if s.mode == "realtime" and self.epoch is None
            else f"tick {tick}{total} t={timing.t(tick):.2f} s"
        )
        over = f"  OVERRUN: {', '.join(sorted(self.overrun_said))}" if self.overrun_said else ""
        return f"[{s.mode}] {state}  alive: {agents} agents, {leaders} leaders, {others}{over}"


class ChildCPU:
    """CPU seconds per second of each child and of this process, from /proc (Linux; else nothing)."""

    def __init__(self, children: list[Child]):
        self.children = children
        self.tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self._last: dict[str, tuple[float, float]] = {}
        self.load: dict[str, float] = {}

    def _cpu_s(self, pid: int) -> float | None:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / self.tick
        except (OSError, IndexError, ValueError):
            return None

    def sample(self) -> None:
        now = time.monotonic()
        pids = {c.key: c.proc.pid for c in self.children if c.proc is not None and c.poll() is None}
        pids["up/0"] = os.getpid()
        for name, pid in pids.items():
            cpu = self._cpu_s(pid)
            if cpu is None:
                continue
            last = self._last.get(name)
            if last is not None and now > last[0]:
                self.load[name] = (cpu - last[1]) / (now - last[0])
            self._last[name] = (now, cpu)


def realtime_health(
    statuses: dict[str, wire.StatusMsg], rate_hz: float, cpu_load: dict[str, float] | None = None
) -> dict[str, Any]:
    """The ``"realtime"`` object of ``--json``: per process ticks, misses, superseded, CPU per tick
    and latencies; whether any agent missed more than 5 % of its ticks; and the rate this machine
    sustains for the swarm: its cores over the swarm's CPU time per tick (per tick computed, for the
    ticking processes; CPU load over the rate for the others: adversary, dashboard, recorder, up)."""
    procs: dict[str, Any] = {}
    cpu_total = 0.0
    cpu_load = cpu_load or {}
    for name, m in sorted(statuses.items()):
        st = m.stats
        if "ticks" not in st and m.role not in ("adversary",):
            continue
        ticks = int(st.get("ticks", 0))
        misses = int(st.get("deadline_misses", 0))
        row: dict[str, Any] = {
            "ticks": ticks,
            "misses": misses,
            "miss_ratio": misses / ticks if ticks else 0.0,
            "superseded": int(st.get("superseded", 0)),
            "cpu_per_tick_ms": st.get("cpu_per_tick_ms"),
        }
        for label, key in (
            ("sensor_to_controller_ms", "sensor_to_controller"),
            ("neighbour_ms", "neighbour"),
            ("input_age_ms", "input_age"),
            ("estimate_lateness_ms", "estimate_lateness"),
        ):
            if f"{key}_p50_ms" in st:
                row[label] = {"p50": st[f"{key}_p50_ms"], "p99": st[f"{key}_p99_ms"]}
        if name in cpu_load:
            row["cpu_load"] = cpu_load[name]
        if st.get("cpu_per_tick_ms") is not None and math.isfinite(st["cpu_per_tick_ms"]):
            cpu_total += st["cpu_per_tick_ms"]
        elif name in cpu_load:
            cpu_total += 1e3 * cpu_load[name] / rate_hz
        procs[name] = row
    for name, load in cpu_load.items():  # processes without a status of ticks: dashboard, recorder, up
        if name not in procs:
            procs[name] = {"cpu_load": load}
            cpu_total += 1e3 * load / rate_hz
    cores = os.cpu_count() or 1
    cpu_bound = cores * 1e3 / cpu_total if cpu_total > 0 else math.inf
    agents = [r for n, r in procs.items() if n.startswith("agent/")]
    overrun = any(r.get("miss_ratio", 0.0) > OVERRUN_EXIT_RATIO for r in agents)  # (a row of CPU only: no status)
    return {
        "rate_hz": rate_hz,
        "overrun": overrun,
        "invalid": overrun,
        "cores": cores,
        # an upper bound: the cores over the swarm's CPU per tick; the message path's latency
        # (several hops per tick) lowers what is sustained: --rate auto measures that
        "swarm_cpu_per_tick_ms": cpu_total,
        "cpu_bound_hz": min(cpu_bound, 1e6),
        "processes": procs,
    }


def _write_json(
    p: Plan,
    collector: Collector,
    health: dict[str, Any] | None,
    rc: int,
    faults: list[dict[str, Any]],
    missed: dict[str, dict[str, int]] | None,
) -> None:
    from phalanx.core.telemetry import results_from_messages

    s, ctx = p.settings, p.ctx
    tel, bad_t = collector.decoded("telemetry", wire.TelemetryMsg)
    lead, _ = collector.decoded("leader", wire.LeaderMsg)
    att, _ = collector.decoded("attack", wire.AttackMsg)
    top, _ = collector.decoded("topology", wire.TopologyMsg)
    timing = ctx.timing
    last_tick = timing.last_tick
    if last_tick is not None:
        tel = [m for m in tel if m.tick <= last_tick]
        if tel and s.mode == "realtime":
            last_tick = min(last_tick, max(m.tick for m in tel))
    res = results_from_messages(
        ctx.scenario,
        tel,
        lead,
        att,
        top,
        method=ctx.method,
        dt=timing.dt,
        sample_s=timing.sample_s,
        last_tick=last_tick,
    )
    res["run"] = {
        "mode": s.mode,
        "rate_hz": timing.rate_hz,
        "dt": timing.dt,
        "sample_s": timing.sample_s,
        "epoch": timing.epoch,
        "probe_ticks_per_s": timing.probe_ticks_per_s,
        "telemetry_messages": len(tel),
        "bad_messages": bad_t,
        "processes": {c.name: c.rc for c in p.children},
        "exit_code": rc,
        # lockstep: whether every process had every input of every tick (else what each went on without)
        **({"exact": not missed, "missed_inputs": missed} if missed is not None else {}),
        # from starting the children to the first tick's telemetry (lockstep: the first tick; realtime:
        # includes the epoch's wait and, at --rate auto, the probe)
        "startup_s": (collector.first["telemetry"] - p.t_start)
        if "telemetry" in collector.first and p.t_start
        else None,
    }
    if health is not None:
        res["realtime"] = health
    res["faults"] = faults  # injected by command, or processes that died (--on-failure)
    out = Path(s.json_out)  # type: ignore[arg-type]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res))
    e_last = next((v for v in reversed(res["E"]) if v is not None), None)
    print(
        f"wrote {out} ({len(res['times'])} samples, E(end) = {e_last if e_last is None else f'{e_last:.4g}'})",
        file=sys.stderr,
    )


def _stop_all(children: list[Child]) -> None:
    live = [c for c in children if c.proc is not None and c.poll() is None]
    for c in live:
        try:
            c.proc.send_signal(signal.SIGTERM)  # type: ignore[union-attr]
        except ProcessLookupError:
            pass
    end = time.monotonic() + 3.0
    for c in live:
        try:
            c.rc = c.proc.wait(max(0.05, end - time.monotonic()))  # type: ignore[union-attr]
        except subprocess.TimeoutExpired:
            c.proc.kill()  # type: ignore[union-attr]
            c.rc = c.proc.wait()  # type: ignore[union-attr]
            print(f"phalanx up: {c.name} did not stop on SIGTERM; killed", file=sys.stderr)


def _summary(statuses: dict[str, wire.StatusMsg]) -> list[str]:
    rows = []
    for _name, m in sorted(statuses.items()):
        st = m.stats
        parts = [f"{m.role + (' ' + str(m.ident) if m.role in ('agent', 'leader') else ''):<12} tick {m.tick:<7}"]
        if "deadline_misses" in st:
            parts.append(f"misses {int(st['deadline_misses'])}/{int(st.get('ticks', 0))}")
        if st.get("superseded"):
            parts.append(f"superseded {int(st['superseded'])}")
        if "cpu_per_tick_ms" in st:
            parts.append(f"cpu {st['cpu_per_tick_ms']:.3f} ms/tick")
        for name in ("sensor_to_controller", "neighbour", "estimate_lateness"):
            if f"{name}_p50_ms" in st:
                parts.append(f"{name} p50 {st[name + '_p50_ms']:.3f} ms p99 {st[name + '_p99_ms']:.3f} ms")
        bad = m.counters.get("dropped_bad", 0)
        if bad:
            parts.append(f"dropped_bad {bad}")
        for c in LOCKSTEP_MISSES:
            if m.counters.get(c):
                parts.append(f"{c} {m.counters[c]}")
        rows.append("  " + "  ".join(parts))
    return (["phalanx up: per-process status"] + rows) if rows else []
