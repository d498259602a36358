"""What every route of the dashboard shares, as FastAPI dependencies.

:class:`Dash` (``app.state.dash``) holds the running scenario, the :class:`~dashboard.store.Source`
(the Zenoh node live, a fake in tests), the token and the design certificate cache; routes get it
with ``dash: DashDep``. :func:`require_token` guards every mutating route (401 without a token,
403 with a wrong one).
"""

from __future__ import annotations

import asyncio
import hmac
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from dashboard.models import ErrorResponse, TopologyState
from dashboard.store import Source, SourceUnavailable, Store
from phalanx.core.scenario import Scenario

ERR_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorResponse, "description": "no bearer token"},
    403: {"model": ErrorResponse, "description": "wrong token"},
    413: {"model": ErrorResponse, "description": "body too large"},
    409: {
        "model": ErrorResponse,
        "description": "the process that executes it refused, or a fault holds it down (paused, killed, died)",
    },
    422: {"model": ErrorResponse, "description": "invalid body; detail names the field"},
    503: {
        "model": ErrorResponse,
        "description": "the process that executes the command did not answer in time (and no fault holds it down)",
        "headers": {
            "Retry-After": {"description": "seconds to wait before trying again", "schema": {"type": "integer"}}
        },
    },
}
ROLE_PROCESS = {"netem": "netem/0", "adversary": "adversary/0"}  # ctl/<role> -> the process that answers it
DENIAL_COUNTERS = ("acl_denied", "acl_withheld", "tls_refused")


class DesignCache:
    """The design certificate, computed once off the event loop (at startup or on first use)."""

    def __init__(self, sc: Scenario, design_json: Callable[[], dict[str, Any]] | dict[str, Any] | None):
        self.sc = sc
        self.make = design_json
        self.future: Future[dict[str, Any]] = Future()
        if isinstance(design_json, dict):
            self.future.set_result(design_json)

    def compute(self) -> None:
        if self.future.done() or not self.future.set_running_or_notify_cancel():
            return
        try:
            if callable(self.make):
                self.future.set_result(self.make())
            else:
                from phalanx.core.design import design

                self.future.set_result(design(self.sc).to_json())
        except Exception as err:  # a scenario that cannot be designed: report, do not crash
            self.future.set_exception(err)

    def start(self) -> None:
        threading.Thread(target=self.compute, name="design", daemon=True).start()

    async def get(self) -> dict[str, Any]:
        if not self.future.done():
            await asyncio.to_thread(self.compute)
        try:
            return await asyncio.wrap_future(self.future)
        except Exception as err:
            raise HTTPException(409, f"the scenario cannot be designed: {err}") from None


@dataclass
class Dash:
    """The state every route reads: one per app."""

    sc: Scenario
    source: Source
    token: str
    design: DesignCache
    command_timeout_s: float = 2.0
    frame_interval_s: float = 0.05
    stopping: Callable[[], bool] = field(default=lambda: False)
    secure: bool = False

    @property
    def store(self) -> Store:
        return self.source.store

    @property
    def run(self) -> str:
        return self.source.run

    async def command(self, role: str, payload: bytes, timeout_s: float | None = None) -> dict[str, Any]:
        """The reply of ``ctl/<role>``. When nobody answers: 409 if a fault of the run holds the
        process down (paused or killed on purpose: an ordinary state the client made, not a server
        failure) or its liveliness token is gone (starting after a restart, or stopped), else 503
        with ``Retry-After`` (alive but not answering in time: an overloaded machine)."""
        timeout_s = timeout_s or self.command_timeout_s
        try:
            return await asyncio.to_thread(self.source.command, role, payload, timeout_s)
        except SourceUnavailable as err:
            held = await self.why_down(ROLE_PROCESS.get(role))
            if held is not None:
                raise HTTPException(409, f"{role}: {held}") from None
            raise HTTPException(503, str(err), headers={"Retry-After": str(max(1, round(timeout_s)))}) from None

    async def why_down(self, process: str | None) -> str | None:
        """Why ``process`` is not there now: a fault holds it down (``phalanx up``'s list), or its
        liveliness token is gone; None when it is alive as far as the dashboard knows."""
        if process is None:
            return None
        try:
            reply = await asyncio.to_thread(self.source.command, "up", b'{"op":"list"}', 1.0)
        except SourceUnavailable:
            reply = {}
        held = fault_in_force(reply.get("data", {}).get("faults", []), process)
        if held is None and not self.source.processes().get(process, False):
            held = f"{process} is not connected (no liveliness token: starting after a restart, or stopped)"
        return held

    def mode(self) -> str | None:
        return self.source.mode or self.source.inferred_mode()

    def processes(self) -> dict[str, bool]:
        sc = self.sc
        expected = {f"agent/{i}": False for i in sc.follower_ids}
        expected.update({f"leader/{k}": False for k in sc.leader_ids})
        expected.update({"netem/0": False, "adversary/0": False})
        expected.update(self.source.processes())
        return expected

    def connected(self) -> list[str]:
        return sorted(n for n, ok in self.source.processes().items() if ok)

    def denials(self) -> dict[str, dict[str, int]]:
        """Per process, the access-control denials and refused TLS connections it counted."""
        store = self.store
        with store.lock:
            out = {
                n: {k: int(m.counters[k]) for k in DENIAL_COUNTERS if k in m.counters} for n, m in store.status.items()
            }
        if self.secure:
            from phalanx.shell.secure import denial_log

            own = denial_log()
            if own is not None:
                out["dashboard/0"] = {k: int(own.counts.get(k, 0)) for k in DENIAL_COUNTERS}
        return {n: v for n, v in sorted(out.items()) if v}

    def topology_state(self) -> TopologyState:
        store = self.store
        with store.lock:
            tp = store.topology
        if tp is None:
            return TopologyState(name=None, mode=None)
        return TopologyState(
            name=tp.topology,
            mode=tp.mode,
            tick=tp.tick,
            edges=tp.edges,
            delivered=tp.delivered,
            dropped=tp.dropped,
            loss=tp.loss,
        )

    def active_map(self) -> dict[str, list[str]]:
        store = self.store
        with store.lock:
            return {str(a): list(v) for a, v in store.attack_active.items() if v}


def fault_in_force(faults: list[dict[str, Any]], process: str) -> str | None:
    """The fault that holds ``process`` down after ``faults`` (in order), or None: a pause until a
    resume or its expiry, a kill until a restart or its expiry."""
    held: dict[str, Any] | None = None
    for f in faults:
        if f.get("target") != process:
            continue
        op, state = f.get("op"), f.get("state")
        if (op in ("pause", "kill") and state == "applied") or state == "died":
            held = f
        elif op in ("resume", "restart") or state in ("expired", "restarted"):
            held = None
    if held is None:
        return None
    if held["op"] == "died":
        return f'{process} died ({held.get("detail", "")}); POST /api/faults {{"op": "restart"}} starts it again'
    verb, undo = ("paused", "resume") if held["op"] == "pause" else ("killed", "restart")
    return f'{process} is {verb} by fault {held.get("id")}; POST /api/faults {{"op": "{undo}"}} brings it back'


def get_dash(request: Request) -> Dash:
    dash: Dash = request.app.state.dash
    return dash


DashDep = Annotated[Dash, Depends(get_dash)]
bearer = HTTPBearer(auto_error=False, description="the token printed at start, or PHALANX_TOKEN")


def require_token(dash: DashDep, creds: Annotated[HTTPAuthorizationCredentials | None, Security(bearer)]) -> None:
    if creds is None or not creds.credentials:
        raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
    if not hmac.compare_digest(creds.credentials.encode(), dash.token.encode()):
        raise HTTPException(403, "wrong token")


AUTH = [Depends(require_token)]
