"""The replay's player: a recording's messages as a timeline, and the clock and cursor that
publish them with their recorded timing (:mod:`recorder.replay` puts them on Zenoh).

No Zenoh here: :class:`Player` calls ``publish(recorded topic, payload)``; its :meth:`Player.command`
(pause, resume, step, seek, speed, status) is thread-safe, for the queryable and the keyboard.
Messages of the window are read into memory up front (a time-window read is cheap, chunks are
skipped), which gives random access for seek and the lowest lateness.

Control (the dashboard's REST maps onto it) — the Zenoh queryable ``phalanx/<replay run>/ctl/replay``
takes a JSON object and replies a :class:`~phalanx.core.wire.CommandReply` whose ``data`` is the state::

    {"op": "pause"} | {"op": "resume"} | {"op": "step", "n": 1} | {"op": "seek", "t": 2.5}
    | {"op": "speed", "speed": 4.0} | {"op": "status"}      (the speed factor, as --speed)

``t`` is seconds from the first recorded data message, clamped to the window
given by --start/--end; ``step`` publishes the next n messages while paused (and pauses if
playing). In a terminal: space pause/resume, ``s`` or ``.`` step, ←/→ seek ∓/± 5 s,
``+``/``-`` speed ×2/÷2, ``q`` quit.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from pydantic import ValidationError

from phalanx.core import mcapio, wire
from phalanx.core.errors import PhalanxError


class ReplayError(PhalanxError):
    pass


NS = 1_000_000_000


def remap_key(topic: str, run: str) -> str | None:
    """The recorded key ``phalanx/<old>/<rest>`` on run ``run``; None for non-data keys."""
    parts = topic.split("/", 2)
    if len(parts) < 3 or parts[0] != wire.ROOT or not mcapio.is_recorded_key(topic):
        return None
    if parts[2] == "alive":
        return None
    return wire.key(run, parts[2])


@dataclass
class Timeline:
    """The messages to replay: log times (ns from the recording start), keys, payloads."""

    offsets_ns: np.ndarray
    topics: list[str]
    payloads: list[bytes]
    start_ns: int  # absolute log time of the first data message (t = 0)
    window_ns: tuple[int, int]  # [from, to] offsets of the window

    def __len__(self) -> int:
        return len(self.topics)

    @property
    def duration_s(self) -> float:
        return (self.window_ns[1] - self.window_ns[0]) / NS


def load_timeline(
    path: str | Path, *, start_s: float | None = None, end_s: float | None = None, topics: list[str] | None = None
) -> Timeline:
    rec = mcapio.open_recording(path)
    if rec.message_count == 0:
        raise ReplayError(f"{path}: the recording holds no message")
    for name, v in (("--start", start_s), ("--end", end_s)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ReplayError(f"{name} must be a number of seconds >= 0, got {v}")
    keep = mcapio.topic_filter(topics)
    wanted = [t for t in rec.channels if keep(t) and remap_key(t, "x") is not None]
    if not wanted:
        raise ReplayError(f"{path}: no recorded topic matches {', '.join(topics or [])}")
    logs: list[int] = []
    tops: list[str] = []
    pays: list[bytes] = []
    for m in rec.messages(topics=wanted):
        logs.append(m.log_time_ns)
        tops.append(m.topic)
        pays.append(m.data)
    if not logs:
        raise ReplayError(f"{path}: no data message to replay")
    base = logs[0]  # t = 0 is the first data message (not the recorder's start)
    offs = np.array(logs, dtype=np.int64) - base
    dur_ns = int(offs[-1])
    a = int(round((start_s or 0.0) * NS))
    b = dur_ns if end_s is None else min(dur_ns, int(round(end_s * NS)))
    if a > dur_ns:
        raise ReplayError(f"--start {start_s} is past the end of the recording ({dur_ns / NS:.3f} s)")
    if b < a:
        raise ReplayError(f"--end {end_s} is before --start {start_s}")
    i0 = int(np.searchsorted(offs, a, side="left"))
    i1 = int(np.searchsorted(offs, b, side="right"))
    offs, tops, pays = offs[i0:i1], tops[i0:i1], pays[i0:i1]
    return Timeline(offs, tops, pays, base, (a, b))


@dataclass
class PlayerState:
    paused: bool
    speed: float  # math.inf = as fast as possible
    index: int = 0
    position_ns: int = 0
    published: int = 0
    loops: int = 0
    done: bool = False
    lateness_ns: list[int] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)


class Player:
    """The replay clock and cursor; :meth:`command` is thread-safe (queryable, keyboard)."""

    def __init__(
        self, tl: Timeline, publish, *, speed: float, loop: bool, paused: bool, stop: threading.Event | None = None
    ):
        self.tl = tl
        self.publish = publish  # publish(original_topic, payload)
        self.loop = loop
        self.st = PlayerState(paused=paused, speed=speed, position_ns=tl.window_ns[0])
        self.cv = threading.Condition()
        self.cmds: deque[dict[str, Any]] = deque()
        self._step = 0
        self._anchor_wall = 0.0
        self._anchor_pos = tl.window_ns[0]
        self.stop = stop if stop is not None else threading.Event()  # the process's: its node's stop event

    # ---- control ----
    def command(self, cmd: dict[str, Any] | wire.ReplayCommand) -> dict[str, Any]:
        """Queue a command (checked by its one model, :class:`~phalanx.core.wire.ReplayCommand`,
        as the queryable and the REST body are); returns the state. Raises ReplayError on bad input."""
        if not isinstance(cmd, wire.ReplayCommand):
            try:
                cmd = wire.ReplayCommand.model_validate(cmd)
            except ValidationError as err:
                raise ReplayError(wire.error_line(err)) from None
        if cmd.op != "status":
            with self.cv:
                self.cmds.append(cmd.model_dump(exclude_none=True))
                self.cv.notify_all()
        return self.state()

    def status_msg(self, s: dict[str, Any]) -> wire.StatusMsg:
        """``status/replay/0`` of the state ``s``: position, duration, speed (0: max), paused."""
        stats = {
            "position_s": s["position_s"],
            "duration_s": s["duration_s"],
            "speed": s["speed"] or 0.0,
            "paused": float(s["state"] == "paused"),
        }
        return wire.StatusMsg(role="replay", counters={"published": s["published"], "loops": s["loops"]}, stats=stats)

    def state(self) -> dict[str, Any]:
        st = self.st
        speed = st.speed if math.isfinite(st.speed) else None
        return {
            "state": "done" if st.done else ("paused" if st.paused else "playing"),
            "position_s": round(st.position_ns / NS, 6),
            "start_s": self.tl.window_ns[0] / NS,
            "end_s": self.tl.window_ns[1] / NS,
            "duration_s": self.tl.duration_s,
            "speed": speed,
            "published": st.published,
            "total": len(self.tl),
            "index": st.index,
            "loops": st.loops,
        }

    def _anchor(self) -> None:
        self._anchor_wall = time.perf_counter()
        self._anchor_pos = self.st.position_ns

    def _apply(self, cmd: dict[str, Any]) -> None:
        st, tl = self.st, self.tl
        op = cmd["op"]
        if op == "pause":
            st.paused = True
        elif op == "resume":
            st.paused = False
            self._step = 0
            self._anchor()
        elif op == "step":
            st.paused = True
            self._step += int(cmd.get("n", 1))
        elif op == "seek":
            pos = int(round(float(cmd["t"]) * NS))
            pos = min(max(pos, tl.window_ns[0]), tl.window_ns[1])
            st.index = int(np.searchsorted(tl.offsets_ns, pos, side="left"))
            st.position_ns = pos
            st.done = False
            self._anchor()
        elif op == "speed":
            r = float(cmd["speed"])
            st.speed = math.inf if r >= 1e9 else r
            self._anchor()

    # ---- the loop ----
    def run(self) -> None:
        st, tl = self.st, self.tl
        offs = tl.offsets_ns
        n = len(tl)
        self._anchor()
        cv = self.cv
        while not self.stop.is_set():
            with cv:
                while self.cmds:
                    self._apply(self.cmds.popleft())
                if st.index >= n:
                    if self.loop and n:
                        st.index = 0
                        st.position_ns = tl.window_ns[0]
                        st.loops += 1
                        self._anchor()
                        continue
                    st.done = True
                    st.position_ns = tl.window_ns[1]
                    return
                if st.paused and self._step == 0:
                    cv.wait(0.1)
                    continue
                if st.paused:  # stepping: one message at a time
                    end, timed = st.index + 1, False
                elif not math.isfinite(st.speed):
                    end, timed = min(n, st.index + 256), False
                else:
                    timed = True
                    speed, aw, ap = st.speed, self._anchor_wall, self._anchor_pos
                    now_pos = ap + (time.perf_counter() - aw) * speed * NS
                    end = min(n, st.index + 1024, int(np.searchsorted(offs, now_pos, side="right")))
                    if end == st.index:  # nothing due yet: sleep, then spin the last 2 ms
                        due = aw + (int(offs[st.index]) - ap) / NS / speed
                        delay = due - time.perf_counter()
                        if delay > 0.002:
                            cv.wait(min(delay - 0.0015, 0.1))
                        else:
                            while time.perf_counter() < due:
                                pass
                        continue
                begin = st.index
            # publish the due batch outside the lock (commands may arrive meanwhile)
            pub, topics, payloads, counts, lat = self.publish, tl.topics, tl.payloads, st.counts, st.lateness_ns
            for i in range(begin, end):
                pub(topics[i], payloads[i])
                if timed:
                    lat.append(int((time.perf_counter() - aw - (int(offs[i]) - ap) / NS / speed) * NS))
                counts[topics[i]] += 1
            st.published += end - begin
            with cv:
                if st.index == begin:  # no seek happened meanwhile
                    st.index = end
                    st.position_ns = int(offs[end - 1])
                if self._step:
                    self._step = max(0, self._step - (end - begin))


# --------------------------------------------------------------------------------------------
# Keyboard (only when stdin is a terminal)


def keyboard(player: Player, quit_: threading.Event) -> None:
    """The terminal's keys as commands (space, s/., arrows, +/-); ``q`` sets ``quit_``."""
    import select
    import termios
    import tty

    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        buf = b""
        while not quit_.is_set() and not player.st.done:
            r, _, _ = select.select([fd], [], [], 0.2)
            if not r:
                continue
            buf += os.read(fd, 16)
            while buf:
                if buf.startswith(b"\x1b[C") or buf.startswith(b"\x1b[D"):
                    dt = 5.0 if buf[2:3] == b"C" else -5.0
                    player.command({"op": "seek", "t": max(0.0, player.st.position_ns / NS + dt)})
                    buf = buf[3:]
                    continue
                if buf.startswith(b"\x1b") and len(buf) < 3:
                    break
                c, buf = buf[:1], buf[1:]
                if c == b" ":
                    player.command({"op": "resume" if player.st.paused else "pause"})
                elif c in (b"s", b"."):
                    player.command({"op": "step", "n": 1})
                elif c == b"+":
                    speed = player.st.speed
                    player.command({"op": "speed", "speed": 1e9 if not math.isfinite(speed) else speed * 2})
                elif c == b"-":
                    speed = player.st.speed
                    player.command({"op": "speed", "speed": 1e3 if not math.isfinite(speed) else speed / 2})
                elif c == b"q":
                    quit_.set()
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def progress_bar(tl: Timeline, run_id: str, *, wanted: bool) -> Any:
    """A tqdm bar of the replay's position on a terminal (``--progress``); else None."""
    if not (sys.stderr.isatty() and wanted):
        return None
    from tqdm import tqdm

    return tqdm(
        total=round(tl.duration_s, 3),
        unit="s",
        desc=f"replay {run_id}",
        file=sys.stderr,
        bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s {postfix}",
    )


def report(player: Player, run_id: str, elapsed: float, stats_json: Path | None) -> None:
    """The replay's last line (messages, lateness) and its ``--stats-json``."""
    st = player.st
    lat = np.array(st.lateness_ns, dtype=float) / 1e6
    p50, p99 = (float(np.percentile(lat, 50)), float(np.percentile(lat, 99))) if lat.size else (math.nan, math.nan)
    print(
        f"replay: published {st.published} messages in {elapsed:.2f} s"
        f"{f'; lateness p50 {p50:.3f} ms, p99 {p99:.3f} ms' if lat.size else ''}",
        file=sys.stderr,
    )
    if stats_json:
        Path(stats_json).write_text(
            orjson.dumps(
                {
                    "run": run_id,
                    "published": st.published,
                    "counts": dict(st.counts),
                    "elapsed_s": elapsed,
                    "lateness_ms_p50": p50 if lat.size else None,
                    "lateness_ms_p99": p99 if lat.size else None,
                    "loops": st.loops,
                }
            ).decode()
        )
