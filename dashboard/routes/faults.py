"""GET/POST /api/faults: kill, pause, resume or restart a process of the run on purpose (through
``phalanx up``'s ``ctl/up``), and list the faults so far (those asked for and processes that died)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException

from dashboard.deps import AUTH, ERR_RESPONSES, DashDep
from dashboard.models import CommandResponse, FaultRequest, RequestError
from phalanx.core.wire import FaultCommand, encode

router = APIRouter(tags=["faults"])

NO_UP = "no `phalanx up` supervises this run (faults are applied by it): start the swarm with phalanx up"


async def _ask(dash: DashDep, cmd: FaultCommand) -> dict[str, Any]:
    try:
        return await dash.command("up", encode(cmd))
    except HTTPException as err:
        if err.status_code == 503:
            raise HTTPException(409, NO_UP) from None
        raise


@router.get("/api/faults", response_model=CommandResponse, responses={409: ERR_RESPONSES[409]})
async def list_faults(dash: DashDep) -> CommandResponse:
    """The faults of the run so far, and the --on-failure policy (409 without a `phalanx up`)."""
    reply = await _ask(dash, FaultCommand(op="list"))
    return CommandResponse(ok=bool(reply.get("ok")), data=reply.get("data", {}))


@router.post("/api/faults", status_code=201, response_model=CommandResponse, dependencies=AUTH, responses=ERR_RESPONSES)
async def inject_fault(req: FaultRequest, dash: DashDep) -> CommandResponse:
    """Kill, pause (SIGSTOP), resume (SIGCONT) or restart a process now; with duration_s a kill is
    undone by a restart and a pause by a resume after that long."""
    if req.op == "list":
        return await list_faults(dash)
    sc = dash.sc
    known = (
        [f"agent/{i}" for i in sc.follower_ids] + [f"leader/{k}" for k in sc.leader_ids] + ["netem/0", "adversary/0"]
    )
    if req.target not in known:
        raise RequestError("target", f"no process '{req.target}' in this run (processes: {', '.join(known)})")
    reply = await _ask(dash, FaultCommand(**req.model_dump()))
    if not reply.get("ok"):
        raise HTTPException(409, f"phalanx up refused: {reply.get('error')}")
    return CommandResponse(ok=True, data=reply.get("data", {}))
