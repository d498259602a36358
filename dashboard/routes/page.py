"""The page: index.html, plotly.min.js from the installed plotly package (no CDN), its config."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import APIRouter
from fastapi.responses import FileResponse, Response

from dashboard.deps import DashDep
from phalanx.core.scenario import SIGNAL_KIND_ORDER

STATIC = Path(__file__).resolve().parent.parent / "static"
# the attack kinds the page's form offers (replay needs a recording file, none is nothing to start)
FORM_KINDS = tuple(k for k in SIGNAL_KIND_ORDER if k not in ("none", "replay"))

router = APIRouter(include_in_schema=False)


def plotly_js_path() -> Path:
    """plotly.min.js of the installed plotly package (the chart library; no CDN)."""
    return Path(str(resources.files("plotly").joinpath("package_data", "plotly.min.js")))


@router.get("/")
async def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})


@router.get("/static/plotly.min.js")
async def plotly_js() -> FileResponse:
    return FileResponse(
        plotly_js_path(), media_type="application/javascript", headers={"Cache-Control": "max-age=86400"}
    )


@router.get("/api/config")
async def page_config(dash: DashDep) -> dict[str, Any]:
    """What the page needs to draw the scenario (ids, topologies, p)."""
    sc = dash.sc
    return {
        "run": dash.run,
        "scenario": sc.name,
        "followers": sc.follower_ids,
        "leaders": sc.leader_ids,
        "p": len(sc.leader_dynamics.C0),
        "topologies": {k: v.edges for k, v in sc.topologies.items()},
        "kinds": list(FORM_KINDS),
    }


@router.get("/favicon.ico")
async def favicon() -> Response:
    return Response(status_code=204)
