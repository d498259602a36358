"""GET/POST/DELETE /api/attacks: the adversary's attacks, through ctl/adversary."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException

from dashboard.deps import AUTH, ERR_RESPONSES, DashDep
from dashboard.models import (
    AttackRequest,
    AttacksResponse,
    CommandResponse,
    CreatedResponse,
    ErrorResponse,
    RequestError,
    check_attack,
)
from dashboard.store import SourceUnavailable
from phalanx.core.wire import AdversaryCommand, AttackSpec, encode

router = APIRouter(tags=["attacks"])


@router.get("/api/attacks", response_model=AttacksResponse)
async def list_attacks(dash: DashDep) -> AttacksResponse:
    """The attacks in force: the adversary's live answer (or the last one polled)."""
    import asyncio

    store = dash.store
    try:
        reply = await asyncio.to_thread(dash.source.command, "adversary", encode(AdversaryCommand(op="list")), 1.0)
    except SourceUnavailable:
        with store.lock:
            cached = list(store.attacks)
        return AttacksResponse(attacks=cached, source="cache", active=dash.active_map())
    attacks = list(reply.get("data", {}).get("attacks", [])) if reply.get("ok") else []
    store.set_attacks(attacks)
    return AttacksResponse(attacks=attacks, source="adversary", active=dash.active_map())


@router.post(
    "/api/attacks", status_code=201, response_model=CreatedResponse, dependencies=AUTH, responses=ERR_RESPONSES
)
async def start_attack(req: AttackRequest, dash: DashDep) -> CreatedResponse:
    """Start an attack now (start_s null) or at run time start_s; it ends after duration_s."""
    check_attack(req, dash.sc)
    spec = AttackSpec(
        agents=req.agents,
        signal=req.signal.model_dump(exclude_none=True),
        start_s=req.start_s,
        duration_s=req.duration_s,
    )
    reply = await dash.command("adversary", encode(AdversaryCommand(op="start", attack=spec)))
    if not reply.get("ok"):
        raise HTTPException(409, f"adversary refused: {reply.get('error')}")
    data = reply.get("data", {})
    ids = [str(i) for i in (data.get("ids") or [data.get("id")]) if i is not None]
    if not ids:
        raise HTTPException(502, "the adversary accepted the attack but returned no id")
    return CreatedResponse(id=",".join(ids), ids=ids, agents=req.agents)


@router.delete(
    "/api/attacks/{attack_id}",
    response_model=CommandResponse,
    dependencies=AUTH,
    responses={**ERR_RESPONSES, 404: {"model": ErrorResponse}},
)
async def stop_attack(attack_id: str, dash: DashDep) -> CommandResponse:
    """Stop an attack: an id of POST /api/attacks (comma-separated ids stop each)."""
    if len(attack_id) > 1024:
        raise RequestError("attack_id", "longer than 1024 characters")
    reply: dict[str, Any] = {}
    for one in [a for a in attack_id.split(",") if a] or [attack_id]:
        reply = await dash.command("adversary", encode(AdversaryCommand(op="stop", id=one)))
        if not reply.get("ok"):
            raise HTTPException(404, f"attack {one!r}: {reply.get('error') or 'not found'}")
    return CommandResponse(ok=True, data=reply.get("data", {}))


@router.delete("/api/attacks", response_model=CommandResponse, dependencies=AUTH, responses=ERR_RESPONSES)
async def clear_attacks(dash: DashDep) -> CommandResponse:
    """Stop every attack (including the scenario's)."""
    reply = await dash.command("adversary", encode(AdversaryCommand(op="clear")))
    if not reply.get("ok"):
        raise HTTPException(409, f"adversary refused: {reply.get('error')}")
    return CommandResponse(ok=True, data=reply.get("data", {}))
