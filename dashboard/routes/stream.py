"""GET /api/stream: Server-Sent Events, a JSON frame of new samples and the latest state."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Any

import orjson
from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse

from dashboard.deps import Dash, DashDep

router = APIRouter(tags=["read"])


def frame(dash: Dash, since: float | None, max_points: int, min_dt: float) -> tuple[dict[str, Any], float | None]:
    store = dash.store
    s = store.series(since, max_points=max_points, attack=True, min_dt=min_dt)
    last_t = next((t for t in reversed(s["t"]) if t is not None), since)
    with store.lock:
        attacks = list(store.attacks)
        counters = dict(store.counters)
        hist = [{"t": t, "topology": n, "mode": m} for t, n, m in store.topology_history[-10:]]
        t_now, tick, method = store.last_t, store.last_tick, store.method
    return (
        {
            "server_ns": time.time_ns(),
            "t": t_now if tick >= 0 else None,
            "tick": tick,
            "series": s,
            "agents": store.agents_view(),
            "topology": dash.topology_state().model_dump(),
            "history": hist,
            "attacks": attacks,
            "processes": dash.processes(),
            "connected": dash.connected(),
            "secure": dash.secure,
            "denials": dash.denials(),
            "mode": dash.mode(),
            "method": method or None,
            "counters": counters,
        },
        last_t,
    )


@router.get("/api/stream", response_class=StreamingResponse)
async def stream(
    request: Request,
    dash: DashDep,
    since: float | None = Query(None, allow_inf_nan=False),
    max_points: int = Query(50, ge=2, le=1000, description="per frame"),
    min_dt: float = Query(
        0.1, ge=0, le=60, allow_inf_nan=False, description="at most one sample per min_dt of run time"
    ),
) -> StreamingResponse:
    """Server-Sent Events: a JSON frame (new samples + latest state) whenever data changed,
    at most every 50 ms, and a keep-alive comment every second otherwise."""
    store = dash.store

    async def gen() -> AsyncIterator[bytes]:
        cursor = since
        seen, last_sent, epoch = -1, 0.0, store.epoch
        yield b"retry: 1000\n\n"
        while not dash.stopping() and not await request.is_disconnected():
            now = time.monotonic()
            v = store.version
            if v != seen and now - last_sent >= dash.frame_interval_s:
                seen, last_sent = v, now
                restarted = store.epoch != epoch
                if restarted:  # time went back (replay seek, new run): start over
                    epoch, cursor = store.epoch, None
                data, cursor = frame(dash, cursor, max_points, min_dt)
                data["restart"] = restarted
                yield b"data: " + orjson.dumps(data) + b"\n\n"
            elif now - last_sent > 1.0:
                last_sent = now
                yield b": keep-alive\n\n"
            await asyncio.sleep(0.01)

    return StreamingResponse(
        gen(), media_type="text/event-stream", headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
    )
