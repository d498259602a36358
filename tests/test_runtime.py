"""The runtime's drivers on a fake transport and a fake clock (no Zenoh, no processes)."""

from __future__ import annotations

import pytest

from phalanx.shell.clock import Ticker
from phalanx.shell.runtime import (
    POLL_S,
    RESEND_MAX_S,
    RESEND_MIN_S,
    Awaited,
    Pace,
    ServiceRole,
    far_ahead,
    resend_delay,
    run_lockstep,
    run_realtime,
    run_service,
)


class FakeClock:
    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(0.0, s)


class FakeInbox:
    """Messages scheduled at times of the fake clock; ``get`` advances the clock as it waits."""

    def __init__(self, clock: FakeClock):
        self.clock = clock
        self.at: list[tuple[float, tuple]] = []  # (arrival time, item)
        self.back: list[tuple] = []

    def send_at(self, t: float, tag: str, tick: int) -> None:
        self.at.append((t, (tag, f"k/{tag}", str(tick).encode(), int(t * 1e9))))
        self.at.sort(key=lambda a: a[0])

    def get(self, timeout):
        if self.back:
            return self.back.pop(0)
        end = self.clock.t + (timeout or 0.0)
        if self.at and self.at[0][0] <= end:
            t, item = self.at.pop(0)
            self.clock.t = max(self.clock.t, t)
            return item
        self.clock.t = end
        return None

    def newest(self):
        out = []
        while self.at and self.at[0][0] <= self.clock.t:
            out.append(self.at.pop(0)[1])
        return out

    def put_back(self, items):
        self.back.extend(items)


# ---- the resend rule ----------------------------------------------------------------------


def test_the_first_resend_waits_four_recent_ticks_at_least_50_ms_then_doubles_up_to_1_s():
    assert resend_delay(None, 0) == RESEND_MIN_S  # before any tick: as fast as before
    assert resend_delay(0.002, 0) == RESEND_MIN_S  # a fast swarm: unchanged
    assert resend_delay(0.1, 0) == 0.4  # a 48-agent swarm at 10 ticks/s: 4 ticks
    assert [resend_delay(0.002, n) for n in range(6)] == [0.05, 0.1, 0.2, 0.4, 0.8, 1.0]
    assert [resend_delay(0.1, n) for n in range(3)] == [0.4, 0.8, 1.0]
    assert resend_delay(10.0, 0) == RESEND_MAX_S
    assert resend_delay(0.1, 10_000) == RESEND_MAX_S  # no overflow


def test_the_pace_is_an_ewma_of_tick_durations_and_one_stall_does_not_push_it_past_the_cap():
    p = Pace()
    assert p.tick_s is None
    p.tick(0.1)
    assert p.tick_s == 0.1
    for _ in range(50):
        p.tick(0.01)
    assert abs(p.tick_s - 0.01) < 1e-4
    p.tick(30.0)  # a tick that waited for a timeout
    assert resend_delay(p.tick_s, 0) <= RESEND_MAX_S
    assert p.tick_s < 0.07


def test_far_ahead():
    assert not far_ahead(100_010, 10)
    assert far_ahead(100_011, 10)


# ---- the lockstep barrier ------------------------------------------------------------------


class Barrier:
    """A role that waits for inputs 'a' and 'b' of each tick, newest tick wins; times out."""

    resends = True

    def __init__(self, timeout_s: float = 5.0):
        self.got: dict[int, set[str]] = {}
        self.sent: list[tuple[int, float]] = []
        self.steps: list[tuple[int, set[str]]] = []
        self.stale = 0
        self.timeout_s = timeout_s
        self.clock: FakeClock | None = None
        self.finished: int | None = None

    def join(self, item):
        return False

    def first_tick(self):
        return 0

    def send(self, k):
        self.sent.append((k, self.clock.t if self.clock else 0.0))

    def take(self, k, item):
        tick = int(item[2])
        if tick < k or far_ahead(tick, k):
            self.stale += 1
            return
        self.got.setdefault(tick, set()).add(item[0])

    def ready(self, k, waited_s, since_start_s):
        return self.got.get(k, set()) >= {"a", "b"} or waited_s > self.timeout_s

    def step(self, k):
        self.steps.append((k, self.got.pop(k, set())))
        return k + 1

    def after(self, k):
        pass

    def finish(self, k):
        self.finished = k


def test_the_barrier_waits_for_every_declared_input_and_drops_stale_ticks():
    clock = FakeClock()
    inbox = FakeInbox(clock)
    role = Barrier()
    role.clock = clock
    t0 = clock.t
    for k in range(3):
        inbox.send_at(t0 + 0.01 * k + 0.001, "a", k)
        inbox.send_at(t0 + 0.01 * k + 0.002, "a", k - 1)  # a re-send of the tick before: stale
        inbox.send_at(t0 + 0.01 * k + 0.005, "b", k)
    counters: dict[str, int] = {}
    assert run_lockstep(role, inbox, 3, counters=counters, clock=clock) == 3
    assert role.steps == [(0, {"a", "b"}), (1, {"a", "b"}), (2, {"a", "b"})]
    assert role.stale == 3 and role.finished == 3
    assert counters.get("resends", 0) == 0  # nothing stalled


def test_a_stalled_tick_resends_on_the_adaptive_schedule_and_then_times_out():
    clock = FakeClock()
    inbox = FakeInbox(clock)
    role = Barrier(timeout_s=5.0)
    role.clock = clock
    t0 = clock.t
    # ten ticks of 100 ms each, then tick 10 never completes ('b' is silent)
    for k in range(10):
        inbox.send_at(t0 + 0.1 * k + 0.05, "a", k)
        inbox.send_at(t0 + 0.1 * k + 0.1, "b", k)
    counters: dict[str, int] = {}
    run_lockstep(role, inbox, 11, counters=counters, clock=clock)
    assert [k for k, _ in role.steps] == list(range(11))
    assert role.steps[10] == (10, set())  # it went on without its inputs: the timeout
    start, *resends = [t for k, t in role.sent if k == 10]  # the first send is the tick's own
    first = resends[0] - start
    assert 0.39 < first < 0.41  # 4 × the recent tick (100 ms), not 50 ms
    steps = [b - a for a, b in zip(resends, resends[1:], strict=False)]
    assert all(abs(s - e) < 0.011 for s, e in zip(steps, [0.8, 1.0, 1.0, 1.0], strict=False)), steps
    assert len(resends) == 5  # in 5 s: 0.4, 1.2, 2.2, 3.2, 4.2
    assert counters["resends"] == 5 + 1  # and one at 50 ms in tick 0 (no pace yet)
    # at the default pace (fast ticks) the first resend comes after 50 ms again
    assert resend_delay(None, 0) == 0.05


def test_the_resend_schedule_resets_when_the_tick_advances():
    clock = FakeClock()
    inbox = FakeInbox(clock)
    role = Barrier()
    role.clock = clock
    t0 = clock.t
    pace = Pace(alpha=0.0)
    pace.tick_s = 0.01  # a fast swarm: the first resend after 50 ms
    # tick 0 stalls 1 s (resends back off to 400 ms), tick 1 stalls 0.2 s: it starts at 50 ms again
    inbox.send_at(t0 + 1.0, "a", 0)
    inbox.send_at(t0 + 1.0, "b", 0)
    inbox.send_at(t0 + 1.2, "a", 1)
    inbox.send_at(t0 + 1.2, "b", 1)
    run_lockstep(role, inbox, 2, clock=clock, pace=pace)
    tick0 = [t - t0 for k, t in role.sent if k == 0]
    tick1 = [t - tick0[-1] - t0 for k, t in role.sent if k == 1]
    gaps0 = [round(b - a, 3) for a, b in zip(tick0, tick0[1:], strict=False)]
    assert gaps0 == [0.05, 0.1, 0.2, 0.4], gaps0
    assert abs(tick1[1] - tick1[0] - 0.05) < 1e-3, tick1


def test_the_barrier_stops_on_the_stop_event():
    import threading

    clock = FakeClock()
    inbox = FakeInbox(clock)
    role = Barrier(timeout_s=1e9)
    role.clock = clock
    stop = threading.Event()
    calls = [0]
    real_ready = role.ready

    def ready(k, w, s):
        calls[0] += 1
        if calls[0] > 20:
            stop.set()
        return real_ready(k, w, s)

    role.ready = ready  # type: ignore[method-assign]
    assert run_lockstep(role, inbox, None, stop=stop, clock=clock) == 0


# ---- the waiting set over many sources -----------------------------------------------------


class FakeAlive:
    def __init__(self, alive):
        self.alive = set(alive)
        self.seen = set(alive)
        self.calls = 0

    def is_alive(self, role, ident=0):
        self.calls += 1
        return (role, ident) in self.alive

    def was_seen(self, role, ident=0):
        return (role, ident) in self.seen


def test_the_waiting_set_rescans_liveness_only_every_50_ms_not_per_message():
    n = 48
    sources = [("agent", i) for i in range(1, n + 1)]
    alive = FakeAlive(sources)
    aw = Awaited(alive, sources, start_timeout=5.0)
    aw.begin([])
    assert len(aw.pending(0.0, 10.0)) == n
    scans = alive.calls
    for i, s in enumerate(sources[:-1]):
        aw.arrived(s, this_tick=True)
        assert len(aw.pending(0.001 * i / n, 10.0)) == n - 1 - i
    assert alive.calls == scans  # no rescan within 50 ms: O(N) per tick, not O(N²)
    alive.alive.discard(sources[-1])  # the last one died: noticed at the next rescan
    assert aw.pending(0.06, 10.0) == set()


def test_a_timed_out_source_is_suspect_until_it_speaks_and_an_unseen_one_is_awaited_at_start():
    sources = [("agent", 1), ("agent", 2), ("leader", 0)]
    alive = FakeAlive([("agent", 1), ("leader", 0)])
    aw = Awaited(alive, sources, start_timeout=5.0)
    aw.begin([("leader", 0)])
    assert aw.pending(0.0, 1.0) == {("agent", 1), ("agent", 2)}  # agent 2 not seen yet: starting
    assert aw.pending(0.01, 6.0) == {("agent", 1), ("agent", 2)}  # (within 50 ms: no rescan)
    assert aw.pending(0.1, 6.0) == {("agent", 1)}  # past the start-up grace: not waited for
    assert aw.time_out() == {("agent", 1)}
    aw.begin([])
    assert aw.pending(0.0, 7.0) == {("leader", 0)}  # agent 1 is suspect
    aw.arrived(("agent", 1), this_tick=False)  # it speaks again (a stale tick)
    assert aw.pending(0.001, 7.0) == {("agent", 1), ("leader", 0)}


def test_a_source_that_never_spoke_gets_the_start_ups_patience_not_the_tick_timeout():
    """Its token came first and its first estimate later (it loads the design in between: seconds
    on a loaded machine); a 5 s tick timeout took that for a death and lockstep went on without it."""
    sources = [("agent", 1), ("agent", 2)]
    aw = Awaited(FakeAlive(sources), sources, start_timeout=120.0)
    aw.begin([])
    aw.pending(0.0, 200.0)
    assert aw.patience(5.0, 120.0) == 120.0  # neither has spoken
    aw.arrived(("agent", 1), this_tick=True)
    assert aw.patience(5.0, 120.0) == 120.0  # agent 2 still has not
    aw.arrived(("agent", 2), this_tick=False)  # (a stale tick: it has spoken)
    aw.pending(1.0, 200.0)
    assert aw.patience(5.0, 120.0) == 5.0


# ---- the realtime ticker -------------------------------------------------------------------


class Ticking:
    catch_up = "skip"

    def __init__(self, work_s, clock, wait_s=0.0):
        self.work_s, self.clock, self.wait_s = work_s, clock, wait_s
        self.steps: list[int] = []
        self.behinds: list[tuple[int, int]] = []
        self.took: list[tuple[int, tuple]] = []

    def first_tick(self, now):
        return now

    def begin(self, k):
        return True

    def complete(self, k):
        return any(int(it[2]) == k for kk, it in self.took if kk == k)

    def take(self, k, item):
        self.took.append((k, item))

    def step(self, k):
        self.steps.append(k)
        self.clock.t += self.work_s(k)

    def after(self, k):
        pass

    def behind(self, k, now):
        self.behinds.append((k, now))

    def finish(self, k):
        self.final = k


def test_the_realtime_ticker_keeps_time_and_waits_for_inputs_until_the_tick_deadline():
    clock = FakeClock(0.0)
    dt = 0.01
    ticker = Ticker(0.0, dt, clock=clock, sleep=clock.sleep)
    inbox = FakeInbox(clock)
    inbox.send_at(0.002, "a", 0)  # tick 0's input arrives 2 ms into the tick
    role = Ticking(lambda k: 0.001, clock, wait_s=0.008)
    assert run_realtime(role, inbox, ticker, 50) == 51
    assert role.steps == list(range(51)) and role.behinds == []
    assert ticker.load.misses == 0 and not ticker.load.report().overrun
    assert role.took and role.took[0][0] == 0


def test_the_realtime_ticker_flags_an_overrun_and_skips_or_catches_up():
    clock = FakeClock(0.0)
    dt = 0.01
    ticker = Ticker(0.0, dt, clock=clock, sleep=clock.sleep)
    # on time for 1.5 s (past the warm-up), then every tick takes 2.5 periods
    role = Ticking(lambda k: 0.001 if k < 150 else 0.025, clock)
    run_realtime(role, FakeInbox(clock), ticker, 300)
    assert ticker.load.overrun and ticker.load.report().overrun
    assert role.behinds and all(now > k for k, now in role.behinds)
    assert ticker.load.misses >= 2 * len(role.behinds)
    stepped = set(role.steps)
    assert not any(k in stepped for b, now in role.behinds for k in range(b, now))  # skipped, not stepped

    clock = FakeClock(0.0)
    ticker = Ticker(0.0, dt, clock=clock, sleep=clock.sleep)
    role = Ticking(lambda k: 0.001 if k != 20 else 0.1, clock)  # one tick stalls 10 periods
    role.catch_up = "step"
    run_realtime(role, FakeInbox(clock), ticker, 100)
    assert role.behinds == [(21, 30)]
    assert ticker.load.worked == len(role.steps) + 9  # the 9 missed ticks counted as worked late


# ---- the service loop -----------------------------------------------------------------------


class FakeStop:
    """A stop event on the fake clock: ``wait`` advances the clock; set at ``at`` (or never)."""

    def __init__(self, clock: FakeClock, at: float | None = None):
        self.clock, self.at = clock, at

    def is_set(self) -> bool:
        return self.at is not None and self.clock.t >= self.at

    def wait(self, timeout=None) -> bool:
        end = self.clock.t + (timeout or 0.0)
        self.clock.t = end if self.at is None else min(end, max(self.clock.t, self.at))
        return self.is_set()


class Service(ServiceRole):
    def __init__(self, clock: FakeClock, every_s: float = 0.5, work_s: float = 0.0, polls: int | None = None):
        self.clock, self.every_s, self.work_s, self.polls = clock, every_s, work_s, polls
        self.polled: list[float] = []
        self.took: list[tuple[float, tuple]] = []
        self.finished = 0

    def poll(self) -> bool:
        self.polled.append(self.clock.t)
        self.clock.t += self.work_s
        return self.polls is None or len(self.polled) < self.polls

    def take(self, item) -> None:
        self.took.append((self.clock.t, item))

    def finish(self) -> None:
        self.finished += 1


def test_a_service_polls_on_its_period_until_the_stop_and_finishes_once():
    clock = FakeClock(0.0)
    role = Service(clock, every_s=0.5)
    assert run_service(role, FakeStop(clock, at=2.2), clock=clock) == 5
    assert role.polled == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])  # the first at once
    assert role.finished == 1 and clock.t == 2.2  # the stop ends the wait at once


def test_a_service_that_says_it_is_done_ends_and_an_overrun_poll_is_not_followed_by_a_burst():
    clock = FakeClock(0.0)
    role = Service(clock, every_s=0.5, polls=3)
    assert run_service(role, FakeStop(clock), clock=clock) == 3
    assert role.polled == pytest.approx([0.0, 0.5, 1.0]) and role.finished == 1

    clock = FakeClock(0.0)
    role = Service(clock, every_s=0.5, work_s=1.7, polls=3)  # each poll takes 3.4 periods
    run_service(role, FakeStop(clock), clock=clock)
    assert role.polled == pytest.approx([0.0, 1.7, 3.4])  # one poll at once after each, not the missed ones


def test_a_service_with_an_inbox_takes_its_messages_between_polls_and_sees_the_stop_within_50_ms():
    clock = FakeClock(0.0)
    inbox = FakeInbox(clock)
    for t in (0.1, 0.7, 0.71, 1.3):
        inbox.send_at(t, "data", int(t * 100))
    role = Service(clock, every_s=1.0)
    assert run_service(role, FakeStop(clock, at=1.5), inbox=inbox, clock=clock) == 2
    assert [t for t, _ in role.took] == [0.1, 0.7, 0.71, 1.3]
    assert role.polled == pytest.approx([0.0, 1.0])
    assert role.finished == 1 and 1.5 <= clock.t <= 1.5 + POLL_S


def test_a_service_finishes_when_its_poll_raises():
    class Broken(Service):
        def poll(self) -> bool:
            raise RuntimeError("disk full")

    clock = FakeClock(0.0)
    role = Broken(clock)
    with pytest.raises(RuntimeError, match="disk full"):
        run_service(role, FakeStop(clock), clock=clock)
    assert role.finished == 1
