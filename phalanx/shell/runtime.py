"""What every Phalanx process shares: settings, the Zenoh session, liveliness, drop logging, clocks.

The math modules stay Zenoh-free; this module is the edge every process package (``agents``,
``leader``, ``netem``, ``adversary``, ``phalanx.shell.up``) builds on:

- :class:`Settings` — the common flags with environment overrides (``PHALANX_RUN``,
  ``PHALANX_MODE``, ``PHALANX_ZENOH_CONNECT``, ``PHALANX_ZENOH_LISTEN``, ``PHALANX_ZENOH_MODE``,
  ``PHALANX_EPOCH``); flags win over the environment, which wins over the defaults.
- :func:`zenoh_config` — multicast scouting off, gossip on, explicit endpoints,
  ``open/return_conditions/declares: false`` (no random 500 ms open), a 1 s lease (a hung peer is
  noticed in ~1 s), zenoh logs at ``error``.
- :class:`Node` — ``with Node(settings, role, ident) as node:`` opens the session, turns SIGTERM and
  SIGINT into :class:`SystemExit` (so the ``with`` unwinds and closes the session: a session with
  callbacks that is not closed hangs the process at exit), starts the heartbeat file, and declares
  the liveliness token once the caller's subscribers exist (:meth:`Node.ready`).
- :class:`Inbox` — subscriber callbacks only enqueue ``(tag, key, bytes, recv_ns)``; the main loop
  does the work (one slow callback would stall every subscriber of the session).
- :class:`DropLog` — a malformed, stale or foreign message is counted and logged at most once
  per second per key; the loop never dies of input.
- :class:`Alive` — who is alive, from the ``alive/<role>/<id>`` liveliness tokens.
- :class:`Latency` — p50/p99 of a bounded sample of latencies.
"""

from __future__ import annotations

import argparse
import math
import os
import queue
import signal
import sys
import threading
import time
from collections import defaultdict, deque
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from phalanx.core import wire
from phalanx.core.errors import PhalanxError

RESEND_S = 0.05  # lockstep: re-publish this tick's messages when nothing moved for this long
LINGER_S = 0.3  # before closing: let the last messages leave the tx queues


class RuntimeError_(PhalanxError):
    """A user error in a process's flags (one line, exit 2)."""


# --------------------------------------------------------------------------------------------
# Settings


class Settings(BaseSettings):
    """The common process settings (flags > ``PHALANX_*`` environment > defaults)."""

    model_config = SettingsConfigDict(env_prefix="PHALANX_", extra="ignore")

    scenario: str = ""
    run: str = wire.DEFAULT_RUN
    mode: Literal["lockstep", "realtime"] = "lockstep"
    rate: float | None = Field(None, gt=0)
    duration: float | None = Field(None, gt=0)
    method: str | None = None
    zenoh_connect: str = ""
    zenoh_listen: str = ""
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    heartbeat: str | None = None
    id: int | None = None
    epoch: str = "auto"
    await_: str = Field("", alias="await")
    tick_timeout: float = Field(5.0, gt=0)
    sensor_timeout: float = Field(5.0, gt=0)
    start_timeout: float = Field(120.0, gt=0)
    seed: int | None = None
    sample: float | None = Field(None, gt=0)

    @property
    def connect(self) -> list[str]:
        return [e.strip() for e in self.zenoh_connect.split(",") if e.strip()]

    @property
    def listen(self) -> list[str]:
        return [e.strip() for e in self.zenoh_listen.split(",") if e.strip()]

    @property
    def awaited(self) -> list[tuple[str, str]]:
        out = []
        for item in self.await_.split(","):
            item = item.strip()
            if item:
                role, _, ident = item.partition("/")
                out.append((role, ident or "0"))
        return out


def add_common_args(p: argparse.ArgumentParser, *, ident: bool = False) -> None:
    """The flags every process takes (``phalanx up`` forwards them)."""
    p.add_argument("scenario", help="preset name or .yaml/.json file")
    if ident:
        p.add_argument("--id", type=int, required=True, help="which follower/leader of the scenario")
    p.add_argument("--run", default=None, help="run id: every key lives under phalanx/<run>/ (env PHALANX_RUN)")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default=None, help="env PHALANX_MODE; default lockstep")
    p.add_argument("--rate", type=float, default=None, help="realtime tick rate, Hz (default 1/dt)")
    p.add_argument("--duration", type=float, default=None, help="stop after this much run time, s (default: run on)")
    p.add_argument("--method", default=None, choices=["resilient", "paper", "no-compensation", "standard"])
    p.add_argument("--connect", default=None, metavar="EP[,EP]", help="Zenoh endpoints to connect to (env PHALANX_ZENOH_CONNECT)")
    p.add_argument("--listen", default=None, metavar="EP[,EP]", help="Zenoh endpoints to listen on (env PHALANX_ZENOH_LISTEN)")
    p.add_argument("--zenoh-mode", default=None, choices=["peer", "client", "router"], help="env PHALANX_ZENOH_MODE")
    p.add_argument("--heartbeat", default=None, metavar="FILE", help="touch FILE every second (container healthchecks)")
    p.add_argument("--epoch", default=None, help="realtime: shared time origin, unix seconds; 'auto' (default) takes it from `phalanx up`")
    p.add_argument("--await", dest="await_", default=None, metavar="ROLE/ID[,..]", help="wait for these liveliness tokens before the first message (e.g. recorder/0), at most --start-timeout")
    p.add_argument("--tick-timeout", type=float, default=None, help="lockstep: a missing input counts as dropped after this long, s (default 5; a dead process is noticed at once)")
    p.add_argument("--sensor-timeout", type=float, default=None, help="fall back to the raw sensor after this long without y^c, s")
    p.add_argument("--start-timeout", type=float, default=None, help="wait this long for the other processes at start, s (default 120)")
    p.add_argument("--seed", type=int, default=None, help="seed of netem's loss/jitter draws (default: the scenario's)")
    p.add_argument("--sample", type=float, default=None, metavar="S",
                   help="telemetry and attack messages every S of run time (default: the scenario's sample_s, "
                        "0.01; every tick when dt is longer); the --json, the recording and the dashboard sample on it")


def settings_from_args(args: argparse.Namespace) -> Settings:
    install_signal_handlers()
    given: dict[str, Any] = {}
    names = {
        "scenario": "scenario", "run": "run", "mode": "mode", "rate": "rate", "duration": "duration",
        "method": "method", "connect": "zenoh_connect", "listen": "zenoh_listen", "zenoh_mode": "zenoh_mode",
        "heartbeat": "heartbeat", "id": "id", "epoch": "epoch", "await_": "await", "tick_timeout": "tick_timeout",
        "sensor_timeout": "sensor_timeout", "start_timeout": "start_timeout", "seed": "seed", "sample": "sample",
    }
    for attr, field in names.items():
        v = getattr(args, attr, None)
        if v is not None:
            given[field] = v
    for name in ("rate", "duration", "tick_timeout", "sensor_timeout", "start_timeout", "sample"):
        v = getattr(args, name, None)
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise RuntimeError_(f"--{name.replace('_', '-')} must be a positive number, got {v}")
    try:
        s = Settings(**given)
    except Exception as err:  # pydantic ValidationError from the environment
        first = getattr(err, "errors", lambda: [{"loc": ("?",), "msg": str(err)}])()[0]
        raise RuntimeError_(f"settings: {'.'.join(str(x) for x in first['loc'])}: {first['msg']}") from None
    try:
        wire.key(s.run)
    except ValueError as err:
        raise RuntimeError_(str(err)) from None
    return s


def load(settings: Settings, *, with_design: bool = True):
    """(scenario, design or None, method, dt) of the settings; user errors as PhalanxError.

    Only the agents need the design (importing it pulls in scipy.signal and cvxpy: seconds of
    start-up on a small machine), so the other processes ask for the scenario alone.
    """
    from phalanx.core.scenario import load_scenario

    sc = load_scenario(settings.scenario)
    method = settings.method or sc.controller.method
    dt = 1.0 / settings.rate if (settings.mode == "realtime" and settings.rate) else sc.timing.dt
    if dt != sc.timing.dt:
        sc = sc.model_copy(update={"timing": sc.timing.model_copy(update={"dt": dt})})
    if not with_design:
        return sc, None, method, dt
    from phalanx.core.design import design

    return sc, design(sc), method, dt


def sample_every(settings: Settings, sc, dt: float) -> int:
    """Telemetry and attack messages go out at ticks k with k % every == 0 (and at the last tick).

    Per-tick telemetry would be most of a swarm's messages (and of its CPU: each message costs
    ~50–100 µs of Zenoh and kernel work here); everything that reads it samples on this grid, the
    way ``phalanx simulate`` samples its output, so nothing is lost to the ``--json``.
    """
    sample = settings.sample if settings.sample is not None else sc.timing.sample_s
    return max(1, int(round(sample / dt)))


def stamp_problem(msg: Any, dt: float, latest_ok_t: float | None) -> str | None:
    """Why a well-formed message's stamp cannot be used, or None.

    Its ``t`` must be its ``tick`` times dt, and (when ``latest_ok_t`` is given) not later than
    that: a state, measurement or sensor time far in the future would otherwise be a source's
    "newest" for good and shadow every real one (netem, agents, the adversary's clock).
    """
    if abs(msg.t - msg.tick * dt) > 0.5 * dt:
        return f"stamped t = {msg.t:.6g} s but tick {msg.tick} (dt = {dt:g} s)"
    if latest_ok_t is not None and msg.t > latest_ok_t:
        return f"stamped t = {msg.t:.6g} s (tick {msg.tick}), far ahead of {latest_ok_t:.3f} s"
    return None


def n_ticks(settings: Settings, dt: float) -> int | None:
    return None if settings.duration is None else int(round(settings.duration / dt))


# --------------------------------------------------------------------------------------------
# Zenoh


def zenoh_config(settings: Settings):
    import json

    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.zenoh_mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "true")
    cfg.insert_json5("open/return_conditions/declares", "false")
    cfg.insert_json5("transport/link/tx/lease", "1000")
    if settings.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.zenoh_mode != "client":
        listen = settings.listen or (["tcp/127.0.0.1:0"] if settings.connect else [])
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(listen))
    return cfg


class _Stop(SystemExit):
    pass


_STOP = threading.Event()
_INSTALLED = False


def install_signal_handlers() -> threading.Event:
    """SIGTERM/SIGINT -> SystemExit(0) in the main thread (once), so ``with`` blocks unwind.

    Called first thing by every process (start-up imports take seconds on a loaded machine, and
    a SIGTERM then must still exit 0), and again by :class:`Node` (idempotent).
    """
    global _INSTALLED
    stop = _STOP
    if _INSTALLED:
        return stop
    _INSTALLED = True

    def handler(signum, frame):  # noqa: ARG001
        if stop.is_set():
            return
        stop.set()
        if os.environ.get("PHALANX_TRACE_EXIT"):
            import atexit

            print(f"signal {signum} at {time.time():.3f}", file=sys.stderr, flush=True)
            atexit.register(lambda: print(f"atexit at {time.time():.3f}", file=sys.stderr, flush=True))
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise _Stop(0)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return stop


class Heartbeat:
    """Touch a file every second from a daemon thread (docker HEALTHCHECK test -f / age)."""

    def __init__(self, path: str | None):
        self.path = Path(path) if path else None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._beat()
        self._thread = threading.Thread(target=self._loop, name="heartbeat", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        try:
            self.path.touch()  # type: ignore[union-attr]
        except OSError:
            pass

    def _loop(self) -> None:
        while not self._stop.wait(1.0):
            self._beat()

    def stop(self) -> None:
        self._stop.set()


class DropLog:
    """Counts dropped messages per reason and logs at most once per second per key."""

    def __init__(self, who: str, interval_s: float = 1.0):
        self.who = who
        self.interval_s = interval_s
        self.counts: dict[str, int] = defaultdict(int)
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = defaultdict(int)

    def drop(self, key: str, reason: str, counter: str = "dropped_bad") -> None:
        self.counts[counter] += 1
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._suppressed[key] += 1
            return
        self._last[key] = now
        more = self._suppressed.pop(key, 0)
        tail = f" (+{more} more since last report)" if more else ""
        log(self.who, f"dropped a message on {key}: {reason[:200]}{tail}")


def log(who: str, msg: str) -> None:
    print(f"[{who}] {msg}", file=sys.stderr, flush=True)


class Inbox:
    """One queue for every subscription of a process; callbacks only enqueue."""

    def __init__(self) -> None:
        # SimpleQueue (C, no Condition): ~25 µs less CPU per received message than queue.Queue
        # here (paced 3 kHz publisher: 85–92 vs 102–128 µs per message, all costs included)
        self.q: queue.SimpleQueue[tuple[str, str, bytes, int]] = queue.SimpleQueue()

    def callback(self, tag: str):
        put = self.q.put_nowait
        clock = time.time_ns

        def cb(sample) -> None:
            put((tag, str(sample.key_expr), sample.payload.to_bytes(), clock()))

        return cb

    def get(self, timeout: float | None) -> tuple[str, str, bytes, int] | None:
        try:
            if timeout is not None and timeout <= 0:
                return self.q.get_nowait()
            return self.q.get(timeout=timeout)
        except queue.Empty:
            return None


class Alive:
    """The live processes of a run, from liveliness tokens ``alive/<role>/<id>``."""

    def __init__(self, run: str):
        self.run = run
        self.now: set[tuple[str, str]] = set()
        self.ever: set[tuple[str, str]] = set()
        self.lock = threading.Lock()
        self.changed = threading.Event()

    def callback(self):
        import zenoh

        put = zenoh.SampleKind.PUT

        def cb(sample) -> None:
            parts = str(sample.key_expr).split("/")
            if len(parts) < 5:
                return
            who = (parts[3], parts[4])
            with self.lock:
                if sample.kind == put:
                    self.now.add(who)
                    self.ever.add(who)
                else:
                    self.now.discard(who)
            self.changed.set()

        return cb

    def is_alive(self, role: str, ident: Any = 0) -> bool:
        return (role, str(ident)) in self.now

    def was_seen(self, role: str, ident: Any = 0) -> bool:
        return (role, str(ident)) in self.ever

    def snapshot(self) -> set[tuple[str, str]]:
        with self.lock:
            return set(self.now)


class CountedPublisher:
    """A Zenoh publisher that counts its puts (a recording is checked against the counts)."""

    __slots__ = ("_pub", "_key", "_counts")

    def __init__(self, pub: Any, key: str, counts: defaultdict[str, int]):
        self._pub, self._key, self._counts = pub, key, counts

    def put(self, payload: bytes) -> None:
        self._counts[self._key] += 1
        self._pub.put(payload)


class Node:
    """A process's Zenoh session, signals, heartbeat and liveliness token (a context manager).

    Declare subscribers on :attr:`session`, then call :meth:`ready` to declare the liveliness
    token: a peer that sees the token has therefore also seen the subscriptions (same link,
    in order).
    """

    def __init__(self, settings: Settings, role: str, ident: Any = 0):
        self.settings = settings
        self.role = role
        self.ident = ident
        self.run = settings.run
        self.who = f"{role}" + (f" {ident}" if role in ("agent", "leader") else "")
        self.drops = DropLog(self.who)
        self.inbox = Inbox()
        self.alive = Alive(settings.run)
        self.session: Any = None
        self._handles: list[Any] = []
        self._token: Any = None
        self._heartbeat = Heartbeat(settings.heartbeat)
        self.published: defaultdict[str, int] = defaultdict(int)

    def __enter__(self) -> "Node":
        import zenoh

        install_signal_handlers()
        # Zenoh's receive threads need the GIL to run a callback; with CPython's default 5 ms
        # switch interval a busy main thread can hold a received message up to 5 ms. Defensive:
        # these loops mostly wait, and no change in latency or lockstep rate was measured here.
        sys.setswitchinterval(float(os.environ.get("PHALANX_SWITCH_INTERVAL_S", "0.0002")))
        zenoh.init_log_from_env_or("error")
        try:
            self.session = zenoh.open(zenoh_config(self.settings))
        except Exception as err:  # a bad endpoint string, a port in use
            raise RuntimeError_(f"cannot open the Zenoh session: {err}") from None
        self._heartbeat.start()
        self.keep(self.session.liveliness().declare_subscriber(wire.key(self.run, "alive", "**"), self.alive.callback(), history=True))
        return self

    def __exit__(self, *exc: Any) -> None:
        trace = os.environ.get("PHALANX_TRACE_EXIT")
        t0 = time.monotonic()
        self._heartbeat.stop()
        try:
            if self._token is not None:
                self._token.undeclare()
        except Exception:
            pass
        t1 = time.monotonic()
        try:
            self.session.close()
        except Exception:
            pass
        if trace:
            log(self.who, f"exit at {time.time():.3f}: token {t1 - t0:.3f} s, close {time.monotonic() - t1:.3f} s")

    def keep(self, handle: Any) -> Any:
        """Hold a reference (a dropped Publisher/Subscriber/token is undeclared at once)."""
        self._handles.append(handle)
        return handle

    def subscribe(self, key: str, tag: str) -> None:
        self.keep(self.session.declare_subscriber(key, self.inbox.callback(tag)))

    def publisher(self, key: str) -> "CountedPublisher":
        import zenoh

        pub = self.keep(
            self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
        )
        return CountedPublisher(pub, key, self.published)

    def publish_counts(self) -> None:
        """The last word: per-key put counts on ``published/<role>/<id>`` (this message included)."""
        ident = self.ident if isinstance(self.ident, int) else 0
        key = wire.published_key(self.run, self.role, ident)
        counts = dict(self.published)
        counts[key] = counts.get(key, 0) + 1
        try:
            self.session.put(key, wire.encode(wire.PublishedMsg(role=self.role, ident=ident, counts=counts)))
        except Exception:
            pass

    def ready(self) -> None:
        """Declare the liveliness token; then wait for the ``--await`` processes (a recorder that
        must hear this process's first message), at most ``--start-timeout``."""
        self._token = self.session.liveliness().declare_token(wire.alive_key(self.run, self.role, self.ident))
        if self.settings.awaited:
            missing = self.wait_alive(self.settings.awaited, self.settings.start_timeout)
            if missing:
                log(self.who, f"starting without {', '.join('/'.join(m) for m in missing)} "
                              f"(not alive after {self.settings.start_timeout:g} s)")

    def wait_alive(self, who: list[tuple[str, str]], timeout_s: float, what: str = "") -> list[tuple[str, str]]:
        """Wait until every (role, id) of ``who`` is alive; returns the missing ones at timeout."""
        end = time.monotonic() + timeout_s
        while True:
            snap = self.alive.snapshot()
            missing = [w for w in who if (w[0], str(w[1])) not in snap]
            if not missing or time.monotonic() >= end:
                return missing
            self.alive.changed.wait(min(0.05, max(0.0, end - time.monotonic())))
            self.alive.changed.clear()

    def linger(self) -> None:
        """Before closing: say what was published, and let the last messages leave the tx queues."""
        self.publish_counts()
        time.sleep(LINGER_S)


# --------------------------------------------------------------------------------------------
# Realtime clock


class Epoch:
    """The shared time origin of a realtime run (unix seconds)."""

    @staticmethod
    def resolve(node: Node, *, wait_s: float | None = None) -> float:
        """``--epoch`` as given, else the one `phalanx up` broadcasts, else now (with a warning)."""
        spec = node.settings.epoch
        if spec not in ("auto", ""):
            if spec == "now":
                return time.time()
            try:
                return float(spec)
            except ValueError:
                raise RuntimeError_(f"--epoch must be unix seconds, 'now' or 'auto', got {spec!r}") from None
        box: queue.Queue[float] = queue.Queue()

        def cb(sample) -> None:
            try:
                msg = wire.decode(sample.payload.to_bytes(), wire.StatusMsg)
                e = msg.stats.get("epoch")
                if e is not None and math.isfinite(e):
                    box.put_nowait(float(e))
            except wire.BadMessage:
                pass

        sub = node.session.declare_subscriber(wire.status_key(node.run, "up", 0), cb)
        wait_s = node.settings.start_timeout if wait_s is None else wait_s
        try:
            return box.get(timeout=wait_s)
        except queue.Empty:
            log(node.who, f"no epoch from `phalanx up` within {wait_s:g} s: using this process's clock (give --epoch to share one)")
            return time.time()
        finally:
            sub.undeclare()


class Latency:
    """A bounded sample of latencies (seconds) with p50/p99 in milliseconds."""

    def __init__(self, size: int = 20000):
        self.values: deque[float] = deque(maxlen=size)

    def add(self, seconds: float) -> None:
        self.values.append(seconds)

    def stats(self, name: str) -> dict[str, float]:
        if not self.values:
            return {}
        a = np.fromiter(self.values, float)
        return {f"{name}_p50_ms": float(np.percentile(a, 50) * 1e3), f"{name}_p99_ms": float(np.percentile(a, 99) * 1e3)}


class Ticker:
    """Realtime ticks on the wall clock: tick k is due at epoch + k·dt."""

    def __init__(self, epoch: float, dt: float):
        self.epoch = epoch
        self.dt = dt
        self.misses = 0
        self.ticks = 0

    def current(self) -> int:
        return max(0, int(math.floor((time.time() - self.epoch) / self.dt)))

    def due(self, k: int) -> float:
        return self.epoch + k * self.dt

    def sleep_until(self, k: int, stop: threading.Event | None = None) -> None:
        # no spinning: a dozen processes on two cores would spend their CPU spinning; Linux
        # hrtimers wake a sleep within ~0.1 ms
        target = self.due(k)
        while True:
            left = target - time.time()
            if left <= 0 or (stop is not None and stop.is_set()):
                return
            time.sleep(left)

    def finished(self, k: int) -> None:
        """Tick k's work is done: a deadline miss when past its period."""
        self.ticks += 1
        if time.time() > self.due(k + 1):
            self.misses += 1


def env_for_children() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def exit_now(command: str) -> None:
    """Run ``phalanx <command> argv...`` and leave with ``os._exit``.

    The session is closed and the output flushed by then; what is left is the interpreter's
    finalization, in which Zenoh's runtime takes seconds to wind down when the whole swarm stops
    at once (measured: ~4 s after atexit for nine processes SIGTERMed together). Skipping it keeps
    "exit 0 within 2 s of SIGTERM".
    """
    from phalanx.shell.cli import main

    try:
        rc = main([command, *sys.argv[1:]])
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(int(rc or 0))
