"""A Phalanx process's edge to the world: the Zenoh session, signals, liveliness, inputs, outputs.

Every process package's ``node.py`` has the same shape::

    settings = AgentSettings.from_args(args)          # phalanx.shell.settings
    with Node(settings, "agent", i) as node:          # session, signals, heartbeat
        node.subscribe(key, tag) ...; pub = node.publisher(key)
        node.ready()                                  # liveliness token: subscriptions exist
        run_lockstep(role, node.inbox, ...)           # or run_realtime: phalanx.shell.runtime

- :func:`zenoh_config` — Phalanx's defaults (multicast off, gossip on, no random 500 ms open, a
  5 s lease), then the user's ``--zenoh-config`` file, then the flags.
- :class:`Inbox` — every subscription feeds one queue from Zenoh's receive thread directly
  (``handlers.Callback(indirect=False)``: no Python thread per subscription, one thread hand-off
  per message fewer); :meth:`Inbox.newest` keeps the newest message per key of a backlog and
  counts the rest as ``superseded`` (a process that falls behind acts on fresh data, never on a
  queue of stale messages).
- :class:`DropLog` — a malformed, stale or foreign message is counted and logged at most once per
  second per key; the loop never dies of input.
- :class:`Alive` — who is alive, from the ``alive/<role>/<id>`` liveliness tokens.
"""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.shell.clock import Epoch, Load
from phalanx.shell.settings import NodeSettings, RunSettings, SettingsError, ZenohSettings

LINGER_S = 0.3  # before closing: let the last messages leave the tx queues
STATUS_EVERY_S = 1.0

# Phalanx's Zenoh defaults, applied where neither the user's --zenoh-config nor a flag says otherwise
ZENOH_DEFAULTS: dict[str, Any] = {
    "scouting/multicast/enabled": False,  # it joins whatever Zenoh is on the LAN
    "scouting/gossip/enabled": True,  # peers that listen build a mesh from one seed
    "open/return_conditions/declares": False,  # else a random 500 ms open in peer mode
    # A killed peer is noticed at once (its TCP link closes); the lease only decides when a hung one
    # is. 1 s (until 2026-12-20) declared live processes dead on a loaded 2-core machine (load 11:
    # starved > 1 s, their tokens dropped, lockstep went on without them and no longer equalled
    # simulate), and its 4 keep-alives a second per link grow as processes^2 in a mesh.
    "transport/link/tx/lease": 5000,  # a hung peer is noticed in ~5 s
}


# --------------------------------------------------------------------------------------------
# Zenoh configuration


def _leaves(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict) and d:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_leaves(v, f"{prefix}/{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def _zerr(err: Exception) -> str:
    """Zenoh's message without the Rust source location."""
    return str(err).split(" at /")[0].strip()


def zenoh_config(settings: ZenohSettings, *, identity: str | None = None) -> Any:
    """Phalanx defaults < the ``--zenoh-config`` file < the flags (mode, connect, listen) <
    ``--secure DIR`` (mutual TLS and access control as ``identity``, by default the process's own:
    :mod:`phalanx.shell.secure`)."""
    import zenoh

    user: dict[str, Any] = {}
    if settings.zenoh_config is not None:
        import json5

        path = Path(settings.zenoh_config)
        try:
            user = _leaves(json5.loads(path.read_text()))
        except (OSError, ValueError) as err:
            raise SettingsError(f"--zenoh-config {path}: {err}") from None
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as err:  # zenoh.ZError: an unknown key, a bad value
            raise SettingsError(f"--zenoh-config {path}: {_zerr(err)}") from None
    else:
        cfg = zenoh.Config()

    def user_sets(key: str) -> bool:
        return any(u == key or u.startswith(key + "/") or key.startswith(u + "/") for u in user)

    def put(key: str, value: Any, what: str) -> None:
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as err:
            raise SettingsError(f"{what}: {_zerr(err)}") from None

    for key, value in ZENOH_DEFAULTS.items():
        if not user_sets(key):
            put(key, value, key)
    if "zenoh_mode" in settings.model_fields_set or not user_sets("mode"):
        put("mode", settings.zenoh_mode, "--zenoh-mode")
    if settings.connect:
        put("connect/endpoints", settings.connect, "--connect")
    listen = settings.listen
    if not listen and settings.connect and settings.zenoh_mode != "client" and not user_sets("listen"):
        # so that peers connecting to us find us (gossip)
        listen = ["tls/127.0.0.1:0" if settings.secure is not None else "tcp/127.0.0.1:0"]
    if listen and settings.zenoh_mode != "client":
        put("listen/endpoints", listen, "--listen")
    if settings.secure is not None:
        if not listen and not user_sets("listen"):  # Zenoh's default listeners are tcp/[::]: loopback TLS instead
            put("listen/endpoints", [] if settings.zenoh_mode == "client" else ["tls/127.0.0.1:0"], "--secure")
        _apply_secure(cfg, put, settings, identity)
    return cfg


def _apply_secure(
    cfg: Any, put: Callable[[str, Any, str], None], settings: ZenohSettings, identity: str | None
) -> None:
    """TLS endpoints only, this identity's certificate, the access-control policy, the denial log."""
    from phalanx.shell import secure

    sd = secure.load_dir(settings.secure)  # type: ignore[arg-type]
    who = identity or secure.identity_of(settings)
    pieces = secure.zenoh_pieces(sd, who)
    for key, flag in (("connect/endpoints", "--connect"), ("listen/endpoints", "--listen")):
        secure.check_endpoints(secure.endpoints_of(cfg.get_json(key)), flag)
    secure.start_denial_log(who)
    for key, value in pieces.items():
        put(key, value, "--secure")


# --------------------------------------------------------------------------------------------
# Signals, logs, heartbeat


_STOP = threading.Event()
_INSTALLED = False


class _Stop(SystemExit):
    pass


def install_signal_handlers() -> threading.Event:
    """SIGTERM/SIGINT -> SystemExit(0) in the main thread (once), so ``with`` blocks unwind
    (Docker stops containers with SIGTERM, which does not unwind by default)."""
    global _INSTALLED
    if _INSTALLED:
        return _STOP
    _INSTALLED = True

    def handler(signum: int, frame: Any) -> None:  # noqa: ARG001
        if _STOP.is_set():
            return
        _STOP.set()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise _Stop(0)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return _STOP


def log(who: str, msg: str) -> None:
    print(f"[{who}] {msg}", file=sys.stderr, flush=True)


class Heartbeat:
    """Touch a file every second from a daemon thread (docker HEALTHCHECK test -f / age)."""

    def __init__(self, path: str | Path | None):
        self.path = Path(path) if path else None
        self._stop = threading.Event()

    def start(self) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._beat()
        threading.Thread(target=self._loop, name="heartbeat", daemon=True).start()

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
        self.counts: defaultdict[str, int] = defaultdict(int)
        self._last: dict[str, float] = {}
        self._suppressed: defaultdict[str, int] = defaultdict(int)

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


# --------------------------------------------------------------------------------------------
# Inputs


Item = tuple[str, str, bytes, int]  # (tag, key, payload, receive time ns)


class Inbox:
    """One queue for every subscription of a process, fed on Zenoh's receive thread.

    The callback only enqueues (a slow callback would stall every subscriber of the session);
    the process's loop takes items with :meth:`get` (one, waiting), :meth:`drain` (all there are)
    or :meth:`newest` (the newest per key of all there are; the rest count as superseded).
    """

    def __init__(self) -> None:
        # SimpleQueue (C, no Condition): ~25 µs less CPU per received message than queue.Queue
        self.q: queue.SimpleQueue[Item] = queue.SimpleQueue()
        self.superseded = 0

    def handler(self, tag: str) -> Any:
        import zenoh

        put = self.q.put_nowait
        clock = time.time_ns

        def cb(sample: Any) -> None:
            put((tag, str(sample.key_expr), sample.payload.to_bytes(), clock()))

        # indirect=False: run on Zenoh's receive thread, not on a Python thread of its own
        return zenoh.handlers.Callback(cb, indirect=False)

    def get(self, timeout: float | None) -> Item | None:
        try:
            if timeout is not None and timeout <= 0:
                return self.q.get_nowait()
            return self.q.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self) -> list[Item]:
        out: list[Item] = []
        get = self.q.get_nowait
        try:
            while True:
                out.append(get())
        except queue.Empty:
            return out

    def newest(self) -> list[Item]:
        """The newest item per key of everything queued (arrival order, which is each
        publisher's order); older ones are dropped unread and counted in :attr:`superseded`."""
        items = self.drain()
        if len(items) <= 1:
            return items
        last: dict[str, Item] = {}
        for it in items:
            last[it[1]] = it
        self.superseded += len(items) - len(last)
        return sorted(last.values(), key=lambda it: it[3])

    def put_back(self, items: list[Item]) -> None:
        for it in items:
            self.q.put_nowait(it)


def drain_thread(
    session: Any, key: str, on_sample: Callable[[Any], None], *, capacity: int = 200_000, name: str = "zenoh-drain"
) -> Any:
    """A subscriber for a *sink* (recorder, dashboard, ``phalanx up``'s collector): Zenoh's receive
    thread pushes into a Rust FIFO of ``capacity`` samples and never waits for the interpreter;
    one daemon thread takes them out (``recv`` releases the GIL while it waits) and calls
    ``on_sample``. With a direct callback instead, a sink busy in Python (a design computed in a
    thread, an HTTP burst) holds Zenoh's receive thread; with BLOCK congestion control that stalls
    the publishers, and past 5 s Zenoh closes the link and messages are lost (seen: a recorder that
    attached its design certificate lost half of a run). Returns the subscriber (undeclare it to
    end the thread)."""
    import zenoh

    sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))

    def loop() -> None:
        try:
            for sample in sub.handler:
                on_sample(sample)
        except Exception:  # noqa: BLE001 - the subscriber was undeclared (the session closes)
            return

    threading.Thread(target=loop, name=name, daemon=True).start()
    return sub


class Alive:
    """The live processes of a run, from liveliness tokens ``alive/<role>/<id>``."""

    def __init__(self, run: str):
        self.run = run
        self.now: set[tuple[str, str]] = set()
        self.ever: set[tuple[str, str]] = set()
        self.lock = threading.Lock()
        self.changed = threading.Event()

    def handler(self) -> Any:
        import zenoh

        put = zenoh.SampleKind.PUT

        def cb(sample: Any) -> None:
            k = wire.parse_key(sample.key_expr)
            who = k.who if k is not None and k.kind == "alive" else None
            if who is None:
                return
            with self.lock:
                if sample.kind == put:
                    self.now.add(who)
                    self.ever.add(who)
                else:
                    self.now.discard(who)
            self.changed.set()

        return zenoh.handlers.Callback(cb, indirect=False)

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


# --------------------------------------------------------------------------------------------
# The node


class Node:
    """A process's Zenoh session, signals, heartbeat and liveliness token (a context manager).

    Declare subscribers with :meth:`subscribe`, then call :meth:`ready` to declare the liveliness
    token: a peer that sees the token has therefore also seen the subscriptions (same link, in
    order). :meth:`status` publishes ``status/<role>/<id>`` with the counters and, for a ticking
    process, its load (:class:`phalanx.shell.clock.Load`).

    A stop signal sets :attr:`stop` and raises ``SystemExit`` in the main thread, so ``with``
    blocks unwind; with ``raise_on_signal=False`` it only sets :attr:`stop` (a role whose loop
    checks it and must end on its own terms: the recorder lingers, drains and finishes its file,
    the dashboard shuts its HTTP server down: :func:`phalanx.shell.runtime.run_service`).
    ``identity`` is the ``--secure`` identity when the settings' class does not say it, and
    ``watch_alive=False`` leaves :attr:`alive` empty, for a role that may not read the run's
    liveliness tokens (the replayer's identity may not).
    """

    def __init__(
        self,
        settings: RunSettings,
        role: str,
        ident: Any = 0,
        *,
        raise_on_signal: bool = True,
        identity: str | None = None,
        watch_alive: bool = True,
    ):
        self.settings = settings
        self.role = role
        self.ident = ident
        self.run = settings.run
        self.who = f"{role}" + (f" {ident}" if role in ("agent", "leader") else "")
        self.drops = DropLog(self.who)
        self.counters = self.drops.counts
        self.inbox = Inbox()
        self.alive = Alive(settings.run)
        self.session: Any = None
        self._handles: list[Any] = []
        self._token: Any = None
        self._heartbeat = Heartbeat(settings.heartbeat)
        self.published: defaultdict[str, int] = defaultdict(int)
        self._status_pub: CountedPublisher | None = None
        self._last_status = 0.0
        self._owns_session = True
        self.stop = _STOP  # set by SIGTERM/SIGINT: every driver's loop checks it
        self.raise_on_signal = raise_on_signal
        self.identity = identity
        self.watch_alive = watch_alive

    def __enter__(self) -> Node:
        import zenoh

        if self._owns_session:
            if self.raise_on_signal:
                install_signal_handlers()
            else:  # the stop event alone: the role's loop ends on its own terms
                for sig in (signal.SIGTERM, signal.SIGINT):
                    signal.signal(sig, lambda signum, frame: _STOP.set())
            if isinstance(self.settings, NodeSettings):
                # Zenoh's receive thread runs our callback under the GIL: a busy main thread holds
                # it at most this long
                sys.setswitchinterval(self.settings.switch_interval_s)
            # first: with --secure it sets Zenoh's log filter
            cfg = zenoh_config(self.settings, identity=self.identity)
            zenoh.init_log_from_env_or("error")
            if self.settings.secure is not None:
                from phalanx.shell.secure import denial_log

                denials = denial_log()
                if denials is not None:
                    denials.count_into(self.counters)  # acl_denied, acl_withheld, tls_refused in the status
            try:
                self.session = zenoh.open(cfg)
            except Exception as err:  # a bad endpoint string, a port in use
                raise PhalanxError(f"cannot open the Zenoh session: {_zerr(err)}") from None
            self._heartbeat.start()
        if self.watch_alive:
            self.keep(
                self.session.liveliness().declare_subscriber(
                    wire.key(self.run, "alive", "**"), self.alive.handler(), history=True
                )
            )
        return self

    def __exit__(self, *exc: Any) -> None:
        self._heartbeat.stop()
        try:
            if self._token is not None:
                self._token.undeclare()
        except Exception:
            pass
        if not self._owns_session:
            for h in self._handles:
                try:
                    h.undeclare()
                except Exception:
                    pass
            return
        try:
            self.session.close()
        except Exception:
            pass

    def view(self, settings: RunSettings) -> Node:
        """Another run on this process's session (the ``--rate auto`` probe): its own inbox,
        liveliness, counters and publishers; leaving it undeclares them, not the session."""
        v = Node(settings, self.role, self.ident, watch_alive=self.watch_alive)
        v.session = self.session
        v._owns_session = False
        return v

    def keep(self, handle: Any) -> Any:
        """Hold a reference (a dropped Publisher/Subscriber/token is undeclared at once)."""
        self._handles.append(handle)
        return handle

    def subscribe(self, key: str, tag: str) -> None:
        self.keep(self.session.declare_subscriber(key, self.inbox.handler(tag)))

    def publisher(self, key: str) -> CountedPublisher:
        import zenoh

        pub = self.keep(
            self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
        )
        return CountedPublisher(pub, key, self.published)

    def queryable(self, key: str, on_query: Any) -> None:
        self.keep(self.session.declare_queryable(key, on_query))

    # ---- lifecycle ---------------------------------------------------------------------------
    def ready(self) -> None:
        """Declare the liveliness token; then wait for the ``--await`` processes (a recorder that
        must hear this process's first message), at most ``--start-timeout``."""
        self._token = self.session.liveliness().declare_token(wire.alive_key(self.run, self.role, self.ident))
        s = self.settings
        if isinstance(s, NodeSettings) and s.awaited:
            missing = self.wait_alive(s.awaited, s.start_timeout)
            if missing:
                log(
                    self.who,
                    f"starting without {', '.join('/'.join(m) for m in missing)} "
                    f"(not alive after {s.start_timeout:g} s)",
                )

    def wait_alive(self, who: list[tuple[str, str]], timeout_s: float) -> list[tuple[str, str]]:
        """Wait until every (role, id) of ``who`` is alive; returns the missing ones at timeout."""
        end = time.monotonic() + timeout_s
        while True:
            snap = self.alive.snapshot()
            missing = [w for w in who if (w[0], str(w[1])) not in snap]
            if not missing or time.monotonic() >= end:
                return missing
            self.alive.changed.wait(min(0.05, max(0.0, end - time.monotonic())))
            self.alive.changed.clear()

    def free_run(self, role: str, prefix: str) -> str:
        """``<prefix>-<n>`` with the smallest n >= 1 under which no ``role`` holds a token (the
        run id ``phalanx replay`` takes when given none)."""
        used: set[str] = set()
        try:
            for reply in self.session.liveliness().get(f"{wire.ROOT}/*/alive/{role}/**", timeout=0.3):
                if reply.ok is not None:
                    used.add(wire.run_of_key(str(reply.ok.key_expr)) or "")
        except Exception:  # noqa: BLE001 - no answer is as good as nobody
            pass
        n = 1
        while f"{prefix}-{n}" in used:
            n += 1
        return f"{prefix}-{n}"

    def linger(self) -> None:
        """Before closing: say what was published, and let the last messages leave the tx queues."""
        self.publish_counts()
        time.sleep(LINGER_S)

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

    # ---- status ------------------------------------------------------------------------------
    def status(
        self,
        tick: int,
        t: float,
        *,
        load: Load | None = None,
        stats: Callable[[], dict[str, float]] | None = None,
        force: bool = False,
    ) -> None:
        """``status/<role>/<id>`` once a second (at once when ``force`` or when the overrun
        state flips): counters, the load over the last window, and ``stats()`` (computed only
        when a status goes out: percentiles are not for every tick)."""
        now = time.monotonic()
        flipped = load is not None and load.changed()
        if not (force or flipped) and now - self._last_status < STATUS_EVERY_S:
            return
        self._last_status = now
        if self._status_pub is None:
            ident = self.ident if isinstance(self.ident, int) else 0
            self._status_pub = self.publisher(wire.status_key(self.run, self.role, ident))
        out: dict[str, float] = dict(stats() if stats is not None else {})
        out["superseded"] = float(self.inbox.superseded)
        if load is not None:
            r = load.report()
            out.update(
                {
                    "ticks": float(r.ticks),
                    "deadline_misses": float(r.misses),
                    "deadline_miss_ratio": r.misses / max(1, r.ticks),
                    "window_miss_ratio": r.window_miss_ratio,
                    "overrun": float(r.overrun),
                    "rate_hz": 1.0 / load.dt,
                }
            )
            if math.isfinite(r.cpu_per_tick_ms):
                out["cpu_per_tick_ms"] = r.cpu_per_tick_ms

        ident = self.ident if isinstance(self.ident, int) else 0
        msg = wire.StatusMsg(role=self.role, ident=ident, tick=tick, t=t, counters=dict(self.counters), stats=out)
        self._status_pub.put(wire.encode(msg))

    # ---- realtime epoch ----------------------------------------------------------------------
    def epoch(self, spec: str, wait_s: float) -> wire.EpochMsg | float:
        """The shared time origin: ``--epoch`` as given (a float), else the run's
        :class:`~phalanx.core.wire.EpochMsg` that `phalanx up` broadcasts on ``epoch`` (epoch, rate,
        dt), else now (a float, warned). An epoch of another protocol version is refused."""
        given = Epoch.parse(spec)
        if given is not None:
            return given
        box: queue.Queue[wire.EpochMsg | str] = queue.Queue()

        def cb(sample: Any) -> None:
            payload = sample.payload.to_bytes()
            try:
                box.put_nowait(wire.decode(payload, wire.EpochMsg))
            except wire.BadMessage as err:
                other = wire.other_protocol(payload)
                if other is not None:
                    box.put_nowait(other)
                else:
                    self.drops.drop(str(sample.key_expr), str(err))

        sub = self.session.declare_subscriber(wire.epoch_key(self.run), cb)
        try:
            got = box.get(timeout=wait_s)
            if isinstance(got, str):
                raise PhalanxError(got)
            problem = wire.protocol_problem(got)
            if problem is not None:
                raise PhalanxError(problem)
            return got
        except queue.Empty:
            log(
                self.who,
                f"no epoch from `phalanx up` within {wait_s:g} s: using this process's clock (give --epoch to share one)",
            )
            return time.time()
        finally:
            sub.undeclare()


class NoAnswer(PhalanxError):
    """Nobody answered a control command within its timeout."""


# The error reply Zenoh itself sends when a queryable matched but did not reply in time (a paused or
# overloaded process): silence, not a refusal by the process.
ZENOH_TIMEOUT = "Timeout"


def ask(session: Any, key: str, payload: bytes, timeout_s: float) -> wire.CommandReply:
    """The first reply to one control command on ``key`` (a ``ctl/<role>`` queryable).

    A refusal (an error reply) comes back as ``ok=False`` with its text; a malformed reply raises
    :class:`wire.BadMessage`; silence raises :class:`NoAnswer` — no reply at all, or Zenoh's own
    ``Timeout`` error reply for a queryable that matched but did not answer in time (it was taken
    for the process's refusal: "netem refused: Timeout").
    """
    for reply in session.get(key, payload=payload, timeout=timeout_s):
        if reply.ok is not None:
            return wire.decode(reply.ok.payload.to_bytes(), wire.CommandReply)
        text = reply.err.payload.to_bytes().decode("utf-8", "replace") if reply.err is not None else "error"
        if text == ZENOH_TIMEOUT:
            break
        return wire.CommandReply(ok=False, error=text)
    raise NoAnswer(f"nobody answered on {key} within {timeout_s:g} s")


def attack_listing(session: Any, run: str, timeout_s: float = 1.0) -> dict[str, Any] | None:
    """The adversary's attacks (``ctl/adversary`` ``list``), or None when it refuses.

    Raises :class:`NoAnswer` or :class:`wire.BadMessage` like :func:`ask`.
    """
    payload = wire.encode(wire.AdversaryCommand(op="list"))
    reply = ask(session, wire.control_key(run, "adversary"), payload, timeout_s)
    return reply.data if reply.ok else None


def env_for_children() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env
