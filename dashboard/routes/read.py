"""GET /api/health, /api/state, /api/series, /api/design: what the swarm is doing."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query

from dashboard.deps import DashDep
from dashboard.models import AgentState, HealthResponse, SeriesResponse, StateResponse

router = APIRouter(tags=["read"])


@router.get("/api/health", response_model=HealthResponse)
async def health(dash: DashDep) -> HealthResponse:
    """Liveness of the dashboard and of every process of the run (liveliness tokens): who is
    connected, whether the links are mutual TLS with access control, and the denials counted."""
    return HealthResponse(
        run=dash.run,
        mode=dash.mode(),
        processes=dash.processes(),
        zenoh=dash.source.connected,
        secure=dash.secure,
        connected=dash.connected(),
        denials=dash.denials(),
    )


@router.get("/api/state", response_model=StateResponse)
async def state(dash: DashDep) -> StateResponse:
    """The latest time, tick, topology, E, per-agent errors, the attacks in force and, with a
    detector, each agent's statistic and alarms."""
    store, sc = dash.store, dash.sc
    v = store.agents_view()
    last = store.latest_sample() or {}
    with store.lock:
        attacks = list(store.attacks)
        counters = dict(store.counters)
        t, tick, method = store.last_t, store.last_tick, store.method
    agents = [
        AgentState(
            id=a,
            tick=v["tick"][k],
            e=v["e"][k],
            e_norm=v["e_norm"][k],
            y=v["y"][k],
            desired=v["desired"][k],
            ya=v["ya"][k],
            ya_hat=v["ya_hat"][k],
            attacked=v["attacked"][k],
            fallback=v["fallback"][k],
            **(
                {"statistic": v["statistic"][k], "alarm": v["alarm"][k], "alarms": v["alarms"][k]}
                if v["detector"] is not None
                else {}
            ),
        )
        for k, a in enumerate(v["ids"])
    ]
    return StateResponse(
        run=dash.run,
        scenario=sc.name,
        mode=dash.mode(),
        method=method or None,
        t=t if tick >= 0 else None,
        tick=tick if tick >= 0 else None,
        topology=dash.topology_state(),
        E=last.get("E"),
        estimator_error=last.get("estimator_error"),
        agents=agents,
        leaders={str(a): v["leader_y"][k] for k, a in enumerate(v["leader_ids"])},
        attacks=attacks,
        processes=dash.processes(),
        counters=counters,
        detector=v["detector"],
        threshold=v["threshold"],
    )


@router.get("/api/series", response_model=SeriesResponse)
async def series(
    dash: DashDep,
    since: float | None = Query(None, allow_inf_nan=False, description="run time; samples with t > since"),
    max_points: int = Query(1000, ge=2, le=20000, description="decimated on the server to at most this many"),
    agents: str | None = Query(None, pattern=r"^\d+(,\d+)*$", description="comma-separated agent ids (default all)"),
    attack: bool = Query(False, description="include y^a and ŷ^a per agent"),
    min_dt: float | None = Query(
        None, ge=0, le=3600, allow_inf_nan=False, description="at most one sample per min_dt of run time"
    ),
) -> dict[str, Any]:
    """Time series of E, the leader-estimate error and per-agent errors since T."""
    ids = [int(a) for a in agents.split(",")] if agents else None
    return dash.store.series(since, max_points=max_points, agents=ids, attack=attack, min_dt=min_dt)


@router.get("/api/design", response_model=dict[str, Any])
async def get_design(dash: DashDep) -> dict[str, Any]:
    """The design certificate of the running scenario (as `phalanx design --json`)."""
    return await dash.design.get()
