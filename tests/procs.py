"""A harness for process tests: real Phalanx processes on loopback, explicit endpoints.

The test process is the seed peer (``tcp/127.0.0.1:<free port>``, multicast off); every child
connects to it and listens on ``tcp/127.0.0.1:0``. The harness records what the processes
publish (telemetry, topology, status), broadcasts the realtime epoch as ``phalanx up`` does, and
stops every child in ``close()`` (SIGTERM, then SIGKILL), whatever the test did.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import defaultdict
from pathlib import Path

import zenoh

from phalanx.core import wire
from phalanx.shell.ports import free_port

ROOT = Path(__file__).resolve().parent.parent


def narrator(tag: str, module: str):
    """(say, skip) for a long test: timestamped progress lines on stderr, and a module-level skip
    that says why in the output (not only in pytest's summary)."""
    import pytest

    t0 = time.monotonic()

    def say(msg: str) -> None:
        print(f"[{tag} {time.monotonic() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    def skip(reason: str):
        print(f"\nSKIPPED {module}: {reason}", file=sys.stderr, flush=True)
        pytest.skip(reason, allow_module_level=True)

    return say, skip


# How long a test waits for a condition of a run before it fails: what a machine several times
# slower than a quiet one still meets (a condition that holds never waits this long).
PATIENCE_S = 60.0


def wait_for(cond, timeout_s: float = PATIENCE_S, what: str = "a condition", every_s: float = 0.05):
    """Poll ``cond()`` until it returns something truthy (returned) or ``timeout_s`` passes (an
    AssertionError naming ``what``). Tests wait for behaviour this way, never for a fixed time."""
    end = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > end:
            raise AssertionError(f"timed out ({timeout_s:g} s) waiting for {what}")
        time.sleep(every_s)


class Harness:
    def __init__(
        self,
        tmp: Path,
        scenario: str = "paper-case1",
        *,
        mode: str = "lockstep",
        rate: float | None = None,
        duration: float | None = None,
        extra: list[str] | None = None,
    ):
        self.tmp = Path(tmp)
        self.scenario = scenario
        self.mode = mode
        self.run = "t" + uuid.uuid4().hex[:8]
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.rate = rate
        self.duration = duration
        self.extra = extra or []
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.lock = threading.Lock()
        self.telemetry: dict[int, list[wire.TelemetryMsg]] = defaultdict(list)
        self.topology: list[wire.TopologyMsg] = []
        self.status: dict[str, wire.StatusMsg] = {}
        self.epoch: float | None = None
        self._stop = threading.Event()
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"peer"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("open/return_conditions/declares", "false")
        cfg.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        zenoh.init_log_from_env_or("error")
        self.session = zenoh.open(cfg)
        self._handles = [
            self.session.declare_subscriber(wire.key(self.run, "telemetry", "*"), self._on_tel),
            self.session.declare_subscriber(wire.topology_key(self.run), self._on_top),
            self.session.declare_subscriber(wire.key(self.run, "status", "**"), self._on_status),
        ]
        self.alive: set[str] = set()
        self._handles.append(
            self.session.liveliness().declare_subscriber(
                wire.key(self.run, "alive", "**"), self._on_alive, history=True
            )
        )
        self._pub_epoch = self.session.declare_publisher(wire.epoch_key(self.run))
        self._token = self.session.liveliness().declare_token(wire.alive_key(self.run, "up", 0))
        self._thread = threading.Thread(target=self._epoch_loop, daemon=True)
        self._thread.start()

    # ---- recording ----------------------------------------------------------------------------
    def _on_tel(self, s) -> None:
        try:
            m = wire.decode(s.payload.to_bytes(), wire.TelemetryMsg)
        except wire.BadMessage:
            return
        with self.lock:
            self.telemetry[m.agent].append(m)

    def _on_top(self, s) -> None:
        try:
            m = wire.decode(s.payload.to_bytes(), wire.TopologyMsg)
        except wire.BadMessage:
            return
        with self.lock:
            self.topology.append(m)

    def _on_status(self, s) -> None:
        try:
            m = wire.decode(s.payload.to_bytes(), wire.StatusMsg)
        except wire.BadMessage:
            return
        with self.lock:
            self.status[f"{m.role}/{m.ident}"] = m

    def _on_alive(self, s) -> None:
        name = "/".join(str(s.key_expr).split("/")[3:5])
        with self.lock:
            if s.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)

    def _epoch_loop(self) -> None:
        while not self._stop.wait(0.5):
            if self.mode == "realtime" and self.epoch is not None:
                self._pub_epoch.put(wire.encode(wire.EpochMsg(epoch=self.epoch)))

    # ---- processes ----------------------------------------------------------------------------
    def argv(self, role: str, ident: int | None = None) -> list[str]:
        pkg = {"agent": "agents"}.get(role, role)
        a = [
            sys.executable,
            "-m",
            pkg,
            self.scenario,
            "--run",
            self.run,
            "--mode",
            self.mode,
            "--connect",
            self.endpoint,
            "--listen",
            "tcp/127.0.0.1:0",
            *self.extra,
        ]
        if ident is not None:
            a += ["--id", str(ident)]
        if self.rate:
            a += ["--rate", str(self.rate)]
        if self.duration:
            a += ["--duration", str(self.duration)]
        if role == "netem":
            a += ["--await", "up/0"]
        return a

    def start(self, role: str, ident: int | None = None) -> subprocess.Popen:
        name = role if ident is None else f"{role}/{ident}"
        log = self.tmp / f"{name.replace('/', '-')}.{len([k for k in self.logs if k.startswith(name)])}.log"
        self.logs[name] = log
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        with open(log, "wb") as fh:
            p = subprocess.Popen(
                self.argv(role, ident), stdout=fh, stderr=subprocess.STDOUT, env=env, stdin=subprocess.DEVNULL
            )
        self.procs[name] = p
        return p

    def start_swarm(self, followers=(1, 2, 3, 4, 5, 6), leaders=(0,)) -> None:
        for i in followers:
            self.start("agent", i)
        for k in leaders:
            self.start("leader", k)
        self.start("netem")
        self.start("adversary")

    def wait_alive(self, names: list[str], timeout: float = 180.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if all(n in self.alive for n in names):
                    return
            for n, p in self.procs.items():
                if p.poll() not in (None, 0) and n in names:
                    raise AssertionError(f"{n} exited with {p.returncode}: {self.log(n)[-2000:]}")
            time.sleep(0.1)
        raise AssertionError(f"not alive after {timeout} s: {sorted(set(names) - self.alive)}")

    def begin_realtime(self, delay_s: float = 0.5) -> None:
        self.epoch = time.time() + delay_s
        self._pub_epoch.put(wire.encode(wire.EpochMsg(epoch=self.epoch)))

    def log(self, name: str) -> str:
        try:
            return self.logs[name].read_text(errors="replace")
        except (KeyError, OSError):
            return ""

    def latest(self, agent: int) -> wire.TelemetryMsg | None:
        with self.lock:
            lst = self.telemetry.get(agent)
            return lst[-1] if lst else None

    def wait_until(self, cond, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out ({timeout} s) waiting for {what}")

    def kill(self, name: str, sig: int = signal.SIGKILL) -> int:
        p = self.procs[name]
        p.send_signal(sig)
        return p.wait(10)

    def terminate_all(self, timeout: float = 2.0) -> dict[str, tuple[int | None, float]]:
        """SIGTERM every live child; {name: (exit code, seconds to exit)}."""
        t0 = time.monotonic()
        live = {n: p for n, p in self.procs.items() if p.poll() is None}
        for p in live.values():
            p.send_signal(signal.SIGTERM)
        out = {}
        for n, p in live.items():
            try:
                rc = p.wait(max(0.01, timeout + 8.0 - (time.monotonic() - t0)))
            except subprocess.TimeoutExpired:
                rc = None
            out[n] = (rc, time.monotonic() - t0)
        return out

    def close(self) -> None:
        self._stop.set()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:
                pass
        self.session.close()
