"""``phalanx conformance agent/ID [SCENARIO] -- CMD ARGS...``: does CMD behave like Phalanx's agent?

Runs a short lockstep case (``phalanx up --external agent/ID``) with CMD in that agent's place,
records what CMD publishes (its telemetry, estimate and sensor messages, every tick) and compares
it with ``phalanx simulate``'s trajectory tick by tick (:mod:`phalanx.core.conformance`): prints
``conforms: max deviation X over N ticks`` and exits 0, or the first divergence (tick, key, field,
expected, got) and exits 1. Then a realtime smoke (``--realtime S``, default 5 s; 0 skips it):
the same swarm in realtime with CMD, and its deadline misses and latencies, reported.

CMD is told where and what to run in two ways, so a program in any language can use either: its
arguments may hold ``{endpoint} {run} {design} {id} {scenario} {mode} {duration} {sample}``
(replaced), and its environment has the Phalanx settings of the agent it replaces
(``PHALANX_ZENOH_CONNECT``, ``PHALANX_RUN``, ``PHALANX_DESIGN``, ``PHALANX_ID``, ``PHALANX_MODE``,
``PHALANX_DURATION``, ``PHALANX_SAMPLE``), which Phalanx's own agent reads: ``phalanx conformance
agent/3 -- python -m agents paper-case1 --id 3`` checks the reference against itself.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from phalanx.core.errors import PhalanxError


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", metavar="agent/ID", help="the role it takes: agent/ID")
    p.add_argument("scenario", nargs="?", default="paper-case1", help="preset or scenario file (default paper-case1)")
    p.add_argument("--duration", type=float, default=1.0, help="run seconds of the lockstep case (default 1)")
    p.add_argument("--method", default=None, help="the method (default: the scenario's)")
    p.add_argument("--tolerance", type=float, default=1e-9, help="largest relative deviation allowed (default 1e-9)")
    p.add_argument("--realtime", type=float, default=5.0, metavar="S", help="the realtime smoke's length, s (0: none)")
    p.add_argument("--rate", default="auto", help="the realtime smoke's rate, Hz or auto (default auto)")
    p.add_argument("--timeout", type=float, default=300.0, help="give up on a run after this long, s")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the verdict and the smoke's figures")
    p.set_defaults(command_line=[])  # -- CMD ARGS...: the program to check (split off by the CLI)


class _Recorder:
    """What the external agent publishes, by key kind and tick (a Zenoh session of its own)."""

    def __init__(self, endpoint: str, run: str, ident: int):
        import zenoh

        from phalanx.core import wire

        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"peer"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        zenoh.init_log_from_env_or("error")
        self.session = zenoh.open(cfg)
        self.got: dict[str, dict[int, dict[str, Any]]] = {"telemetry": {}, "estimate": {}, "sensor": {}}
        self.bad = 0
        self.lock = threading.Lock()
        models: dict[str, type[wire.Message]] = {
            "telemetry": wire.TelemetryMsg,
            "estimate": wire.EstimateMsg,
            "sensor": wire.SensorMsg,
        }
        self._subs = []
        for kind, key in (
            ("telemetry", wire.telemetry_key(run, ident)),
            ("estimate", wire.estimate_key(run, ident)),
            ("sensor", wire.sensor_key(run, ident)),
        ):

            def cb(sample: Any, kind: str = kind) -> None:
                try:
                    m = wire.decode(sample.payload.to_bytes(), models[kind])
                except wire.BadMessage:
                    with self.lock:
                        self.bad += 1
                    return
                row = m.model_dump()
                with self.lock:
                    self.got[kind].setdefault(int(row["tick"]), row)  # the first (resends repeat it)

            self._subs.append(self.session.declare_subscriber(key, cb))

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.session.close()


def _env() -> dict[str, str]:
    root = Path(__file__).resolve().parents[3]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _start_up(
    args: argparse.Namespace, tmp: Path, run: str, mode: str, duration: float, extra: list[str]
) -> tuple[subprocess.Popen[str], str]:
    """`phalanx up` with the target external; (the process, its Zenoh endpoint)."""
    argv = [
        sys.executable,
        "-m",
        "phalanx",
        "up",
        args.scenario,
        "--mode",
        mode,
        "--duration",
        repr(duration),
        "--external",
        args.target,
        "--design-file",
        str(tmp / f"design-{mode}.json"),
        "--no-dashboard",
        "--quiet",
        "--run",
        run,
        *(["--method", args.method] if args.method else []),
        *extra,
    ]
    err = open(tmp / f"up-{mode}.log", "w")
    up = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, text=True, env=_env(), stdin=subprocess.DEVNULL)
    assert up.stdout is not None
    line = up.stdout.readline().strip()
    if not line.startswith("zenoh: "):
        up.wait(30)
        raise PhalanxError(f"phalanx up did not start ({(tmp / f'up-{mode}.log').read_text()[-400:].strip()})")
    return up, line.split(" ", 1)[1]


def _start_cmd(
    cmd: list[str], tmp: Path, fill: dict[str, str], mode: str, extra_env: dict[str, str] | None = None
) -> subprocess.Popen[bytes]:
    """Start CMD once `phalanx up` has written the design it needs (up designs while it starts the
    other processes; it writes the file whole, at once)."""
    end = time.monotonic() + 300.0
    while not Path(fill["design"]).exists():
        if time.monotonic() > end:
            raise PhalanxError("phalanx up wrote no design within 300 s")
        time.sleep(0.1)
    argv = [a.format(**fill) if "{" in a else a for a in cmd]
    env = _env()
    env.update(extra_env or {})
    env.update(
        {
            "PHALANX_ZENOH_CONNECT": fill["endpoint"],
            "PHALANX_RUN": fill["run"],
            "PHALANX_DESIGN": fill["design"],
            "PHALANX_ID": fill["id"],
            "PHALANX_MODE": mode,
            "PHALANX_DURATION": fill["duration"],
            "PHALANX_SAMPLE": fill["sample"],
        }
    )
    log = open(tmp / f"cmd-{mode}.log", "wb")
    try:
        return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    except OSError as err:
        raise PhalanxError(f"cannot start {argv[0]}: {err.strerror or err}") from None


def _wait(p: subprocess.Popen[Any], timeout: float) -> int | None:
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return None


def _run_both(
    up: subprocess.Popen[Any], proc: subprocess.Popen[Any], timeout: float, tmp: Path, mode: str
) -> int | None:
    """Wait for the run to end; a CMD that fails before it does ends it (nobody waits 2 minutes for
    a program that is not there). Returns up's exit code (None: timed out)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if up.poll() is not None:
            return up.returncode
        rc = proc.poll()
        if rc not in (None, 0):
            up.terminate()
            _wait(up, 30.0)
            log = (tmp / f"cmd-{mode}.log").read_text(errors="replace").strip().splitlines()
            raise PhalanxError(
                f"the program exited with code {rc} before the run ended: {log[-1] if log else '(no output)'}"
            )
        time.sleep(0.1)
    up.kill()
    up.wait()
    return None


def run(args: argparse.Namespace) -> int:
    from phalanx.core.conformance import compare, reference
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario

    role, _, ident_s = args.target.partition("/")
    if role != "agent" or not ident_s.isdigit():
        raise PhalanxError(f"{args.target}: conformance compares an agent: give agent/ID")
    ident = int(ident_s)
    cmd = list(args.command_line)
    if not cmd:
        raise PhalanxError("give the program to check after --, e.g. -- python -m agents paper-case1 --id 3")
    if not (args.duration > 0 and args.tolerance > 0 and args.realtime >= 0):
        raise PhalanxError("--duration and --tolerance must be > 0, --realtime >= 0")
    sc = load_scenario(args.scenario)
    if ident not in sc.follower_ids:
        raise PhalanxError(
            f"{args.target}: no agent {ident} in scenario '{sc.name}' (agents: {', '.join(map(str, sc.follower_ids))})"
        )
    method = args.method or sc.controller.method
    dt = sc.timing.dt
    n_ticks = int(round(args.duration / dt))
    out: dict[str, Any] = {"target": args.target, "scenario": sc.name, "method": method, "dt": dt}
    with tempfile.TemporaryDirectory(prefix="phalanx-conformance-") as tmpdir:
        tmp = Path(tmpdir)
        run_id = f"conf{os.getpid()}"
        print(
            f"conformance: {args.target} of {sc.name} ({method}), lockstep, {n_ticks} ticks at dt = {dt:g} s: {' '.join(cmd)}",
            file=sys.stderr,
        )
        want = reference(design(sc, method=method), method, dt, n_ticks, ident)
        up, endpoint = _start_up(args, tmp, run_id, "lockstep", args.duration, ["--sample", repr(dt)])
        rec = _Recorder(endpoint, run_id, ident)
        fill = {
            "endpoint": endpoint,
            "run": run_id,
            "design": str(tmp / "design-lockstep.json"),
            "id": str(ident),
            "scenario": args.scenario,
            "mode": "lockstep",
            "duration": repr(args.duration),
            "sample": repr(dt),
        }
        proc = _start_cmd(cmd, tmp, fill, "lockstep")
        try:
            rc_up = _run_both(up, proc, args.timeout, tmp, "lockstep")
            rc_cmd = _wait(proc, 30.0)
            time.sleep(0.3)  # the last messages in flight
        finally:
            for p in (up, proc):
                if p.poll() is None:
                    p.kill()
            rec.close()
        if rc_up is None:
            raise PhalanxError(f"the lockstep case did not end within {args.timeout:g} s (is {cmd[0]} in the loop?)")
        grid = range(0, n_ticks + 1)  # telemetry every tick (--sample dt), its estimate and sensor too
        verdict = compare(
            want,
            rec.got,
            tolerance=args.tolerance,
            ticks=grid,
            required={"telemetry": grid, "estimate": grid, "sensor": grid},
        )
        print(f"conformance: {verdict.line()}", file=sys.stderr)
        if rc_cmd not in (0, None):
            print(
                f"conformance: {cmd[0]} exited with code {rc_cmd} ({(tmp / 'cmd-lockstep.log').read_text(errors='replace')[-300:].strip()})",
                file=sys.stderr,
            )
        out.update(
            {
                "conforms": verdict.conforms,
                "max_deviation": verdict.max_deviation,
                "ticks": verdict.ticks,
                "first": verdict.first,
                "exit_code": rc_cmd,
            }
        )
        if args.realtime > 0:
            out["realtime"] = _smoke(args, tmp, cmd, ident, f"{run_id}rt")
    if args.json:
        Path(args.json).write_text(json.dumps(out, default=str))
    return 0 if out["conforms"] else 1


def _smoke(args: argparse.Namespace, tmp: Path, cmd: list[str], ident: int, run_id: str) -> dict[str, Any]:
    """The same swarm in realtime with CMD: its misses and latencies (reported, not judged)."""
    res = tmp / "realtime.json"
    up, endpoint = _start_up(
        args, tmp, run_id, "realtime", args.realtime, ["--rate", str(args.rate), "--json", str(res)]
    )
    fill = {
        "endpoint": endpoint,
        "run": run_id,
        "design": str(tmp / "design-realtime.json"),
        "id": str(ident),
        "scenario": args.scenario,
        "mode": "realtime",
        "duration": repr(args.realtime),
        "sample": "0.01",
    }
    proc = _start_cmd(cmd, tmp, fill, "realtime", {"PHALANX_RATE": str(args.rate)})
    try:
        rc_up = _run_both(up, proc, args.timeout, tmp, "realtime")
        _wait(proc, 30.0)
    finally:
        for p in (up, proc):
            if p.poll() is None:
                p.kill()
    if rc_up is None or not res.exists():
        print(
            f"conformance: realtime smoke: no result ({(tmp / 'up-realtime.log').read_text(errors='replace')[-300:].strip()})",
            file=sys.stderr,
        )
        return {"ran": False}
    health = json.loads(res.read_text()).get("realtime", {})
    row = health.get("processes", {}).get(f"agent/{ident}", {})
    lat = row.get("sensor_to_controller_ms", {})
    nb = row.get("neighbour_ms", {})
    line = (
        f"realtime smoke at {health.get('rate_hz', float('nan')):g} Hz for {args.realtime:g} s: agent/{ident} "
        f"{row.get('misses', '?')} of {row.get('ticks', '?')} deadlines missed"
        + (f", sensor to controller p50 {lat['p50']:.2f} ms p99 {lat['p99']:.2f} ms" if lat else "")
        + (f", neighbour p50 {nb['p50']:.2f} ms p99 {nb['p99']:.2f} ms" if nb else "")
        + (f", {row['cpu_per_tick_ms']:.3f} ms CPU per tick" if row.get("cpu_per_tick_ms") is not None else "")
        + (" (the run overran: up exited 3)" if rc_up == 3 else "")
    )
    print(f"conformance: {line}", file=sys.stderr)
    return {"ran": True, "exit_code": rc_up, "rate_hz": health.get("rate_hz"), "process": row}
