"""Faults as an experiment: ``phalanx up``'s processes killed, paused, resumed or restarted on
purpose, and what happens when one dies by itself (``--on-failure stop|continue|restart``).

A fault is asked for on ``phalanx up``'s queryable ``ctl/up`` (:class:`phalanx.core.wire.FaultCommand`;
the dashboard's ``POST /api/faults`` sends it) and applied at once to the named child: SIGKILL,
SIGSTOP, SIGCONT, or a kill and a start. With ``duration_s`` it is undone by itself (a killed
process is started again, a paused one resumed), so a user measures what a lost or hung agent
costs the formation and whether it recovers. A child that dies without being asked to is a
failure: ``stop`` (the default, today's validity rule) stops the swarm, ``continue`` lets it run on
without it, ``restart`` starts it again (at most :data:`MAX_RESTARTS` times). Every fault, asked for
or not, is published on ``faults`` (:class:`phalanx.core.wire.FaultMsg`: the recording and the
Foxglove events have it), kept for ``--json`` and listed by ``op: list``.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from phalanx.core import wire

MAX_RESTARTS = 5  # --on-failure restart: a child that keeps dying is given up on (the swarm stops)
RESTART_DELAY_S = 0.5


class Faults:
    """The supervisor's faults: commands from the queryable thread, timers from :meth:`poll`."""

    def __init__(
        self,
        children: list[Any],
        *,
        policy: str,
        start: Callable[[Any], None],
        publish: Callable[[bytes], None],
        now_s: Callable[[], float],
    ):
        self.children = {c.key: c for c in children if not getattr(c, "external", False)}
        self.policy = policy
        self._start, self._publish, self._now = start, publish, now_s
        self.lock = threading.Lock()
        self.events: list[dict[str, Any]] = []
        self._due: list[tuple[float, str, str, str]] = []  # (monotonic time, fault id, op to undo, target)
        self._expected: set[str] = set()  # children killed on purpose: their exit is not a failure
        self._restarts: dict[str, int] = {}
        self._n = 0

    # ---- the record ----------------------------------------------------------------------------
    def _event(
        self,
        op: str,
        target: str,
        state: str,
        *,
        duration_s: float | None = None,
        detail: str = "",
        ident: str | None = None,
    ) -> str:
        if ident is None:
            self._n += 1
            ident = f"f{self._n}"
        msg = wire.FaultMsg(
            id=ident, op=op, target=target, t=self._now(), state=state, duration_s=duration_s, detail=detail
        )
        self.events.append(msg.model_dump(mode="json"))
        try:
            self._publish(wire.encode(msg))
        except Exception:  # noqa: BLE001 - the session may be closing; the record stays
            pass
        print(
            f"\nphalanx up: fault {ident}: {op} {target} ({state}){': ' + detail if detail else ''}",
            file=sys.stderr,
            flush=True,
        )
        return ident

    # ---- commands (ctl/up) ---------------------------------------------------------------------
    def command(self, cmd: wire.FaultCommand) -> wire.CommandReply:
        with self.lock:
            if cmd.op == "list":
                return wire.CommandReply(ok=True, data={"faults": list(self.events), "policy": self.policy})
            target = cmd.target or ""
            c = self.children.get(target)
            if c is None:
                known = ", ".join(sorted(self.children))
                return wire.CommandReply(
                    ok=False, error=f"target: no process '{target}' in this run (processes: {known})"
                )
            if c.proc is None or (c.poll() is not None and cmd.op != "restart"):
                return wire.CommandReply(ok=False, error=f"target: {target} is not running")
            if cmd.op == "kill":
                self._expected.add(target)
                c.proc.send_signal(signal.SIGKILL)
            elif cmd.op == "pause":
                c.proc.send_signal(signal.SIGSTOP)
            elif cmd.op == "resume":
                c.proc.send_signal(signal.SIGCONT)
            else:  # restart
                self._expected.add(target)
                if c.poll() is None:
                    c.proc.send_signal(signal.SIGKILL)
                    c.proc.wait(10)
                self._restart(c)
            ident = self._event(cmd.op, target, "applied", duration_s=cmd.duration_s)
            if cmd.duration_s is not None:
                undo = "restart" if cmd.op == "kill" else "resume"
                self._due.append((time.monotonic() + cmd.duration_s, ident, undo, target))
            return wire.CommandReply(ok=True, data={"id": ident, "op": cmd.op, "target": target, "t": self._now()})

    def on_query(self, query: Any) -> None:
        """The ``ctl/up`` queryable's handler: a command in, one reply out, never an exception."""
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            cmd = wire.FaultCommand.model_validate_json(payload or b"{}")
        except Exception as err:  # noqa: BLE001 - a malformed command: the reason as the reply
            reply = wire.CommandReply(ok=False, error=wire.error_line(err))
        else:
            reply = self.command(cmd)
        query.reply(query.key_expr, wire.encode(reply))

    def _restart(self, c: Any) -> None:
        c.rc = None
        self._start(c)
        self._expected.discard(c.key)

    # ---- the supervisor's loop -----------------------------------------------------------------
    def poll(self) -> str | None:
        """Undo what is due; judge the children that died. None, or why the swarm must stop."""
        with self.lock:
            now = time.monotonic()
            for item in [d for d in self._due if d[0] <= now]:
                self._due.remove(item)
                _, ident, undo, target = item
                c = self.children[target]
                if undo == "resume":
                    if c.poll() is None and c.proc is not None:
                        c.proc.send_signal(signal.SIGCONT)
                    self._event("pause", target, "expired", ident=ident, detail="resumed")
                else:
                    if c.poll() is None and c.proc is not None:  # (restarted meanwhile by a command)
                        continue
                    self._restart(c)
                    self._event("kill", target, "expired", ident=ident, detail="restarted")
            for key, c in self.children.items():
                rc = c.poll()
                if rc in (None, 0):
                    continue
                if key in self._expected:
                    continue  # killed on purpose: down until its fault expires (or for good)
                if getattr(c, "judged", False):
                    continue
                c.judged = True
                detail = f"exit code {rc}"
                if self.policy == "stop":
                    self._event("died", key, "died", detail=detail + "; stopping the swarm (--on-failure stop)")
                    return f"{c.name} failed ({detail}); stopping the swarm"
                if self.policy == "restart":
                    n = self._restarts[key] = self._restarts.get(key, 0) + 1
                    if n > MAX_RESTARTS:
                        self._event("died", key, "died", detail=f"{detail}; died {n} times: giving up")
                        return f"{c.name} failed {n} times; stopping the swarm"
                    time.sleep(RESTART_DELAY_S)
                    c.judged = False
                    self._restart(c)
                    self._event(
                        "died",
                        key,
                        "restarted",
                        detail=f"{detail}; restarted (--on-failure restart, {n} of {MAX_RESTARTS})",
                    )
                else:
                    self._event(
                        "died", key, "died", detail=f"{detail}; the run goes on without it (--on-failure continue)"
                    )
            return None

    def coming_back(self, key: str) -> bool:
        """A fault on ``key`` is due to be undone (a kill or a pause with ``duration_s``): the run
        has not ended while it waits, even if every child is down."""
        with self.lock:
            return any(d[3] == key for d in self._due)

    def down(self, key: str) -> bool:
        """A child that is down and stays so for now (killed on purpose, or dead under continue)."""
        c = self.children.get(key)
        return c is not None and c.poll() not in (None, 0) and (key in self._expected or self.policy == "continue")
