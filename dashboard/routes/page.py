"""The page: index.html, plotly.min.js from the installed plotly package (no CDN), its config."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import APIRouter
from fastapi.responses import FileResponse, Response

from dashboard.deps import DashDep
from phalanx.core.attack import attack_class, form_fields, kinds

STATIC = Path(__file__).resolve().parent.parent / "static"


def form_kinds() -> list[str]:
    """The attacks the page's form offers: every installed one that says it belongs in a form
    (``in_form``: not replay, which needs a recording file, nor none, which is nothing to start)."""
    return [k for k in kinds() if attack_class(k).in_form]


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
    kinds_ = form_kinds()
    return {
        "run": dash.run,
        "scenario": sc.name,
        "followers": sc.follower_ids,
        "leaders": sc.leader_ids,
        "p": len(sc.leader_dynamics.C0),
        "topologies": {k: v.edges for k, v in sc.topologies.items()},
        "kinds": kinds_,
        # per kind, the form's inputs from the component's parameter model: [name, type, example]
        "attack_fields": {k: form_fields(k, len(sc.leader_dynamics.C0)) for k in kinds_},
    }


@router.get("/favicon.ico")
async def favicon() -> Response:
    return Response(status_code=204)
