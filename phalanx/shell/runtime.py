"""The two drivers every ticking role runs on: the lockstep barrier and the realtime ticker.

A role is its logic plus a declaration (:class:`LockstepRole`, :class:`RealtimeRole`): what it
sends at a tick, what it does with one input message, when a tick may go on, what a tick
computes. The driver owns the rest — the clock, waiting on the inbox, re-sending on a stall, the
stop event — so each role states its rules once and the timing is written once:

- :func:`run_lockstep` — tick k waits until the role says its inputs are in (or timed out);
  while it waits, the role's outputs of tick k are re-sent on the :func:`resend_delay` schedule.
- :func:`run_realtime` — tick k starts at epoch + k·dt; it waits up to ``wait_s`` past that for
  the role's inputs, is stepped, and its deadline is judged (:class:`phalanx.shell.clock.Load`:
  misses and overruns); a role that fell behind catches up by stepping the missed ticks or skips
  them, as it declares.

Also here, written once for every role: the command queryable (:func:`declare_commands`), the
guard against a tick stamped absurdly far ahead (:func:`far_ahead`), and the liveness-aware
waiting set of a barrier over many sources (:class:`Awaited`).

Nothing here reads Zenoh: the inbox is anything with ``get(timeout)``, ``newest()`` and
``put_back(items)`` (:class:`phalanx.shell.node.Inbox`), so ``tests/test_runtime.py`` runs the
drivers on a fake one and a fake clock.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Literal, Protocol, TypeVar

from phalanx.core import wire
from phalanx.shell.clock import Ticker

Item = tuple[str, str, bytes, int]  # (tag, key, payload, receive time ns): phalanx.shell.node.Item

# ---- re-sending a stalled lockstep tick -----------------------------------------------------

RESEND_MIN_S = 0.05  # the first re-send of a stalled tick, at the earliest
RESEND_MAX_S = 1.0  # the longest gap between re-sends of a tick that stays stalled
RESEND_TICKS = 4.0  # the first re-send waits this many recent tick durations
PACE_ALPHA = 0.2  # the weight of the newest tick in the recent tick duration (EWMA)
FAR_AHEAD_TICKS = 100_000  # a message stamped this far past the current tick is not real
POLL_S = 0.05  # a waiting barrier looks at its role's rules at least this often


def resend_delay(tick_s: float | None, resent: int) -> float:
    """How long a stalled lockstep tick waits before re-sending its outputs once more.

    The first re-send comes after ``max(RESEND_MIN_S, RESEND_TICKS · tick_s)`` (``tick_s``: the
    recent tick duration, None before the first tick), each later one after twice the previous
    gap, at most ``RESEND_MAX_S``; ``resent`` is how many re-sends this tick has made. A fixed
    50 ms flooded the mesh when a large swarm ticks slowly (48 agents at ~10 ticks/s: every
    process re-sent every tick, 1807 agent re-sends in 366 ticks), and re-sending forever at
    50 ms to a process that is late (an external agent started by hand) fills its peers' queues.
    """
    first = RESEND_MIN_S if tick_s is None else max(RESEND_MIN_S, RESEND_TICKS * tick_s)
    return min(RESEND_MAX_S, first * 2.0 ** min(resent, 30))


class Pace:
    """The recent duration of a tick (an EWMA), as :func:`resend_delay` wants it.

    One tick's sample counts at most ``RESEND_MAX_S / RESEND_TICKS``: a tick that stalled on a
    timeout says nothing about how fast the swarm ticks, and must not delay the next re-sends
    past ``RESEND_MAX_S``.
    """

    def __init__(self, alpha: float = PACE_ALPHA):
        self.alpha = alpha
        self.tick_s: float | None = None

    def tick(self, seconds: float) -> None:
        s = min(max(0.0, seconds), RESEND_MAX_S / RESEND_TICKS)
        self.tick_s = s if self.tick_s is None else (1.0 - self.alpha) * self.tick_s + self.alpha * s


def far_ahead(tick: int, k: int) -> bool:
    """A message of ``tick`` while the process is at tick ``k`` cannot be real (a forged or
    corrupted stamp: kept, it would wait in a barrier's books for good)."""
    return tick > k + FAR_AHEAD_TICKS


# ---- the inbox and the waiting set ----------------------------------------------------------


class InboxLike(Protocol):
    def get(self, timeout: float | None) -> Item | None: ...

    def newest(self) -> list[Item]: ...

    def put_back(self, items: list[Item]) -> None: ...


class AliveLike(Protocol):
    def is_alive(self, role: str, ident: Any = 0) -> bool: ...

    def was_seen(self, role: str, ident: Any = 0) -> bool: ...


Source = tuple[str, int]  # (role, id)


class Awaited:
    """The sources a barrier tick still waits for, for a role that hears many (netem).

    A source is waited for unless its input of the tick is in, it is suspect (silent past a
    timeout; it is waited for again once it speaks), or it is gone: its liveliness token is
    gone, or it has never been seen and the start-up grace (``start_timeout`` since the run began)
    is over. Liveness is rescanned at most every ``rescan_s`` of the tick (and when the set looks
    empty, before the tick goes on), not at every message: at 48 agents a full scan per message
    made a tick O(N²).
    """

    def __init__(self, alive: AliveLike, sources: Iterable[Source], start_timeout: float, rescan_s: float = POLL_S):
        self.alive = alive
        self.sources = list(sources)
        self.start_timeout = start_timeout
        self.rescan_s = rescan_s
        self.suspect: set[Source] = set()
        self.heard: set[Source] = set()  # the sources that have spoken at all
        self.got: set[Source] = set()
        self.waiting: set[Source] = set()
        self._scanned_at = -1e30

    def begin(self, got: Iterable[Source]) -> None:
        """A new tick, whose inputs from ``got`` are in already."""
        self.got = set(got)
        self._scanned_at = -1e30

    def arrived(self, src: Source, this_tick: bool) -> None:
        """``src`` spoke (its input of this tick when ``this_tick``): it is no longer suspect."""
        self.heard.add(src)
        if src in self.suspect:
            self.suspect.discard(src)
            self._scanned_at = -1e30  # it may be waited for again at this tick
        if this_tick:
            self.got.add(src)
            self.waiting.discard(src)

    def pending(self, waited_s: float, since_start_s: float) -> set[Source]:
        """Who tick k still waits for (``waited_s`` into the tick, ``since_start_s`` into the run)."""
        if self.waiting and waited_s - self._scanned_at < self.rescan_s:
            return self.waiting
        self._scanned_at = waited_s
        starting = since_start_s < self.start_timeout
        self.waiting = {
            s
            for s in self.sources
            if s not in self.got
            and s not in self.suspect
            and (self.alive.is_alive(*s) or (starting and not self.alive.was_seen(*s)))
        }
        return self.waiting

    def patience(self, tick_timeout: float, start_timeout: float) -> float:
        """How long the tick waits for who it waits for: ``tick_timeout``, but the start-up's
        patience while one of them has never spoken (a process loads its design after its token
        appears: seconds on a loaded machine, which a 5 s tick timeout took for a death)."""
        return tick_timeout if self.waiting <= self.heard else max(tick_timeout, start_timeout)

    def time_out(self) -> set[Source]:
        """The tick goes on without the ones it waits for: they are suspect until they speak."""
        late = set(self.waiting)
        self.suspect |= late
        self.waiting = set()
        return late


# ---- the lockstep barrier -------------------------------------------------------------------


class LockstepRole:
    """What a role declares to run in lockstep (every method is called from the driver only).

    The defaults: no input before the first tick, start at tick 0, nothing to send (re-send),
    nothing off the critical path, nothing at the end.
    """

    resends: bool = True  # re-send :meth:`send` while a tick stalls (False: the role only answers)

    def join(self, item: Item) -> bool:
        """An input seen before the first tick (``join_s``); True: taken (else kept for later)."""
        return False

    def first_tick(self) -> int:
        return 0

    def send(self, k: int) -> None:
        """Tick k's outputs: at its start, and again while it stalls."""

    def take(self, k: int, item: Item) -> None:
        """One input message while tick k waits."""
        raise NotImplementedError(f"{type(self).__name__} declares no take() (a role must)")

    def ready(self, k: int, waited_s: float, since_start_s: float) -> bool:
        """May tick k go on (its inputs are in, or the role's timeouts decided)?"""
        raise NotImplementedError(f"{type(self).__name__} declares no ready() (a role must)")

    def step(self, k: int) -> int:
        """Compute tick k; the tick to go to (k + 1, or further on a jump)."""
        raise NotImplementedError(f"{type(self).__name__} declares no step() (a role must)")

    def after(self, k: int) -> None:
        """Off the critical path, once the outputs of tick k (the next one) are out: telemetry, status."""

    def finish(self, k: int) -> None:
        """The last tick (``last_tick``) is reached."""


def run_lockstep(
    role: LockstepRole,
    inbox: InboxLike,
    last_tick: int | None,
    *,
    counters: dict[str, int] | None = None,
    stop: threading.Event | None = None,
    join_s: float = 0.0,
    clock: Callable[[], float] = time.monotonic,
    pace: Pace | None = None,
) -> int:
    """Run ``role`` tick by tick until ``last_tick`` (or ``stop``); returns the tick reached.

    Re-sends are counted in ``counters["resends"]`` when ``counters`` is given.
    """
    pace = pace if pace is not None else Pace()
    t_start = clock()
    if join_s > 0:
        early: list[Item] = []
        end = t_start + join_s
        while (left := end - clock()) > 0:
            item = inbox.get(left)
            if item is None:
                break
            if not role.join(item):
                early.append(item)
        inbox.put_back(early)
    k = role.first_tick()
    role.send(k)
    while stop is None or not stop.is_set():
        if last_tick is not None and k >= last_tick:
            role.finish(k)
            return k
        t_tick = t_sent = clock()
        resent = 0
        while True:
            now = clock()
            if role.ready(k, now - t_tick, now - t_start):
                break
            if stop is not None and stop.is_set():
                return k
            wait = POLL_S
            if role.resends:
                due = t_sent + resend_delay(pace.tick_s, resent)
                if now >= due:
                    role.send(k)
                    resent += 1
                    if counters is not None:
                        counters["resends"] = counters.get("resends", 0) + 1
                    t_sent = now
                    due = now + resend_delay(pace.tick_s, resent)
                wait = min(POLL_S, max(1e-4, due - now))  # (≥ 0.1 ms: no busy loop on rounding)
            item = inbox.get(wait)
            if item is not None:
                role.take(k, item)
        nxt = role.step(k)
        role.send(nxt)
        role.after(nxt)
        pace.tick(clock() - t_tick)
        k = nxt
    return k


# ---- the realtime ticker --------------------------------------------------------------------

CATCH_UP_MAX = 1000  # a role that catches up steps at most this many missed ticks; beyond, it jumps


class RealtimeRole:
    """What a role declares to run on the wall clock (the defaults: start at the clock's tick, no
    input to wait for, skip the ticks missed)."""

    catch_up: Literal["step", "skip"] = "skip"  # behind the clock: step the missed ticks, or skip them
    wait_s: float = 0.0  # how long past its due time a tick waits for :meth:`complete`

    def first_tick(self, now: int) -> int:
        return now

    def begin(self, k: int) -> bool:
        """Tick k is due (take the inbox, sample, publish); False: the run ends here."""
        return True

    def complete(self, k: int) -> bool:
        """Tick k's inputs are all in (it need not wait longer)."""
        return True

    def take(self, k: int, item: Item) -> None:
        """One input message while tick k waits."""

    def step(self, k: int) -> None:
        raise NotImplementedError(f"{type(self).__name__} declares no step() (a role must)")

    def after(self, k: int) -> None:
        """Once tick k's deadline is judged (status)."""

    def behind(self, k: int, now: int) -> None:
        """The clock is at ``now`` past ``k``: the ticks k .. now − 1 are to be stepped at once
        (``catch_up == "step"``, at most ``CATCH_UP_MAX``) or were skipped; ``now`` is next."""

    def finish(self, k: int) -> None:
        """The run ends at tick k."""


def run_realtime(
    role: RealtimeRole,
    inbox: InboxLike,
    ticker: Ticker,
    last_tick: int | None,
    *,
    stop: threading.Event | None = None,
) -> int:
    """Run ``role`` on ``ticker``'s clock until ``last_tick`` (or ``stop``); returns the tick
    reached. Each tick's deadline is judged by ``ticker.load`` (misses, overrun)."""
    k = role.first_tick(ticker.current())
    while (last_tick is None or k <= last_tick) and (stop is None or not stop.is_set()):
        ticker.sleep_until(k, stop)
        if not role.begin(k):
            break
        deadline = ticker.due(k) + role.wait_s
        while not role.complete(k):
            left = deadline - ticker.clock()
            if left <= 0:
                break
            item = inbox.get(left)
            if item is not None:
                role.take(k, item)
        role.step(k)
        ticker.finished(k)
        role.after(k)
        k += 1
        now = ticker.current()
        if last_tick is not None:
            now = min(now, last_tick)
        if now > k:
            behind = now - k
            if role.catch_up == "step" and behind <= CATCH_UP_MAX:
                ticker.load.caught_up(behind)
            else:
                ticker.load.skipped(behind)
            role.behind(k, now)
            k = now
    role.finish(k)
    return k


# ---- the command queryable ------------------------------------------------------------------

Cmd = TypeVar("Cmd", bound=Any)


def command_handler(
    model: type[Cmd],
    apply: Callable[[Cmd], wire.CommandReply],
    *,
    counters: dict[str, int],
    announce: Callable[[Cmd, wire.CommandReply], None] | None = None,
) -> Callable[[Any], None]:
    """A ``ctl/<role>`` queryable's callback: the query's payload validated as ``model``
    (malformed: an error reply with the reason), applied, answered with the reply; ``announce``
    may log what was applied."""

    def on_query(query: Any) -> None:
        counters["commands"] = counters.get("commands", 0) + 1
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            cmd = model.model_validate_json(payload or b"{}")
        except Exception as err:  # a malformed command: reply with the reason
            reply = wire.CommandReply(ok=False, error=wire.error_line(err))
        else:
            reply = apply(cmd)
            if announce is not None:
                announce(cmd, reply)
        query.reply(query.key_expr, wire.encode(reply))

    return on_query


# ---- the service loop (the roles that do not tick) ------------------------------------------


class StopLike(Protocol):
    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class ServiceRole:
    """What a role that does not tick declares (recorder, dashboard, bridge, replay): a periodic
    piece of work, what to do with one input message, and what to do at the end. The driver
    (:func:`run_service`) owns the loop and the stop event, so a SIGTERM ends every such role the
    same way: its loop ends at once and :meth:`finish` runs (in ``finally``) — the place to
    linger, drain, flush and close."""

    every_s: float = 0.5  # the period of :meth:`poll`

    def poll(self) -> bool:
        """The periodic work (the first at once); False: the role is done (as on a stop)."""
        return True

    def take(self, item: Item) -> None:
        """One input message, when the role is run with an inbox."""

    def finish(self) -> None:
        """Called once, last, however the loop ended (a stop, :meth:`poll` done, an exception)."""


def run_service(
    role: ServiceRole,
    stop: StopLike,
    *,
    inbox: InboxLike | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Run ``role`` until ``stop`` is set or its :meth:`~ServiceRole.poll` says it is done;
    :meth:`~ServiceRole.finish` in ``finally``. Returns the number of polls made.

    ``poll`` runs every ``role.every_s`` (one that overran its period is followed by one poll at
    once, not by a burst of the missed ones). Between polls the driver waits on ``stop`` or, given
    an ``inbox``, takes its messages one by one into :meth:`~ServiceRole.take` (looking at
    ``stop`` at least every ``POLL_S``).
    """
    polls = 0
    due = clock()
    try:
        while not stop.is_set():
            now = clock()
            if now >= due:
                polls += 1
                if role.poll() is False:
                    break
                due = max(due + role.every_s, clock())
                continue
            if inbox is None:
                stop.wait(due - now)
            else:
                item = inbox.get(min(POLL_S, due - now))
                if item is not None:
                    role.take(item)
    finally:
        role.finish()
    return polls
