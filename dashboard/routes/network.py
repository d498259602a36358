"""GET/POST /api/network: the topology, partitions and loss, through ctl/netem."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, HTTPException

from dashboard.deps import AUTH, ERR_RESPONSES, DashDep
from dashboard.models import CommandResponse, NetworkRequest, NetworkResponse, check_network
from dashboard.store import SourceUnavailable
from phalanx.core.wire import NetemCommand, encode

router = APIRouter(tags=["network"])


@router.get("/api/network", response_model=NetworkResponse)
async def network(dash: DashDep) -> NetworkResponse:
    """The active topology, per-edge delivered/dropped counters, loss, and netem's state."""
    netem: dict[str, Any] | None = None
    try:
        reply = await asyncio.to_thread(dash.source.command, "netem", encode(NetemCommand(op="state")), 1.0)
        netem = reply.get("data") if reply.get("ok") else None
    except SourceUnavailable:
        pass
    store = dash.store
    with store.lock:
        hist = [{"t": t, "topology": n, "mode": m} for t, n, m in store.topology_history]
    return NetworkResponse(
        topology=dash.topology_state(),
        topologies={k: v.edges for k, v in dash.sc.topologies.items()},
        history=hist,
        netem=netem,
    )


@router.post("/api/network", response_model=CommandResponse, dependencies=AUTH, responses=ERR_RESPONSES)
async def set_network(req: NetworkRequest, dash: DashDep) -> CommandResponse:
    """Force a topology, resume the schedule, partition, add loss, or heal."""
    check_network(req, dash.sc)
    if req.topology is not None:
        cmd = NetemCommand(op="topology", name=req.topology)
    elif req.schedule is not None:
        cmd = NetemCommand(op="resume")
    elif req.partition is not None:
        cmd = NetemCommand(op="partition", groups=req.partition)
    elif req.loss is not None:
        cmd = NetemCommand(op="loss", **req.loss.model_dump())
    else:
        cmd = NetemCommand(op="heal")
    reply = await dash.command("netem", encode(cmd))
    if not reply.get("ok"):
        raise HTTPException(409, f"netem refused: {reply.get('error')}")
    return CommandResponse(ok=True, data=reply.get("data", {}))
