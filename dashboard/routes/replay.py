"""POST /api/replay: pause, resume, step, seek or change the speed of a replay, through ctl/replay."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from dashboard.deps import AUTH, ERR_RESPONSES, DashDep
from dashboard.models import CommandResponse, ReplayRequest
from phalanx.core.wire import ReplayCommand, encode_fields

router = APIRouter(tags=["replay"])


@router.post("/api/replay", response_model=CommandResponse, dependencies=AUTH, responses=ERR_RESPONSES)
async def replay(req: ReplayRequest, dash: DashDep) -> CommandResponse:
    """Pause, resume, step or seek a replay (forwarded to ctl/replay)."""
    try:
        reply = await dash.command("replay", encode_fields(ReplayCommand, **req.model_dump(exclude_none=True)))
    except HTTPException as err:
        if err.status_code == 503:  # nobody replays under this run id: an ordinary state, not a failure
            raise HTTPException(409, "no replay is running under this run id (start one with phalanx replay)") from None
        raise
    if not reply.get("ok"):
        raise HTTPException(409, f"replayer refused: {reply.get('error')}")
    return CommandResponse(ok=True, data=reply.get("data", {}))
