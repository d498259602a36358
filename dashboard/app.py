"""``phalanx dashboard``: the live page and the REST control API of a running swarm.

:func:`create_app` builds the FastAPI app over a :class:`dashboard.store.Source` (the Zenoh node
live; a fake in tests, so REST validation and auth tests need no Zenoh). The page is
``static/index.html``; it loads the history once from ``/api/series`` and then follows
``/api/stream`` (Server-Sent Events, one frame per ≥ 50 ms when data changed; decimated on the
server). plotly.min.js is served from the installed plotly package, never from a CDN.

REST (OpenAPI at /docs): GET /api/health, /api/state, /api/series, /api/attacks, /api/network,
/api/design; POST/DELETE /api/attacks, POST /api/network, POST /api/replay. Every mutating call
needs ``Authorization: Bearer <token>`` (401 without, 403 with a wrong one); bodies are
limited in size (413) and validated against the running scenario (422 naming the field) before
anything is sent to the swarm.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hmac
import re
import secrets
import signal
import socket
import sys
import threading
import time
from concurrent.futures import Future
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import orjson
from fastapi import Depends, FastAPI, HTTPException, Query, Request, Security
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from starlette.middleware.trustedhost import TrustedHostMiddleware

from dashboard.models import (
    AgentState,
    AttackRequest,
    AttacksResponse,
    CommandResponse,
    CreatedResponse,
    ErrorResponse,
    HealthResponse,
    NetworkRequest,
    NetworkResponse,
    ReplayRequest,
    RequestError,
    SeriesResponse,
    StateResponse,
    TopologyState,
    check_attack,
    check_network,
)
from dashboard.store import Source, SourceUnavailable
from phalanx.core.scenario import Scenario
from phalanx.core.wire import AdversaryCommand, AttackSpec, NetemCommand, ReplayCommand, encode, encode_fields

MAX_BODY_BYTES = 16 * 1024
STATIC = Path(__file__).with_name("static")
SIGNAL_KINDS = ("ramp", "bias", "sine", "polynomial", "random_walk")


def plotly_js_path() -> Path:
    """plotly.min.js of the installed plotly package (the chart library; no CDN)."""
    return Path(str(resources.files("plotly").joinpath("package_data", "plotly.min.js")))


# --------------------------------------------------------------------------------------------
# Middleware and error formatting


class BodyLimit:
    """Refuse request bodies over ``max_bytes`` with 413, before the app reads them.

    Bodies are read here whole (they are small by construction) and replayed to the app, so a
    chunked body without Content-Length is bounded too.
    """

    def __init__(self, app: Any, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    if int(value) > self.max_bytes:
                        await self._refuse(send)
                        return
                except ValueError:
                    pass
        chunks, size = [], 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            body = msg.get("body", b"")
            size += len(body)
            if size > self.max_bytes:
                await self._refuse(send)
                return
            chunks.append(body)
            if not msg.get("more_body", False):
                break
        whole = b"".join(chunks)
        sent = False

        async def replay() -> dict:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": whole, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, send: Callable) -> None:
        body = orjson.dumps({"detail": f"request body exceeds {self.max_bytes} bytes", "field": None})
        await send({"type": "http.response.start", "status": 413, "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


def _loc(loc: tuple[Any, ...]) -> str:
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    out = ""
    prev = None
    for p in parts:
        if prev == "signal" and p in SIGNAL_KINDS:  # the discriminated union's tag, not a field
            prev = p
            continue
        if isinstance(p, str) and _UNION_BRANCH.match(p):  # "literal['all']", "list[...]": a union branch
            continue
        out += f"[{p}]" if isinstance(p, int) else (("." if out else "") + str(p))
        prev = p
    return out


_UNION_BRANCH = re.compile(r"^[a-z_-]+\[.*\]$")


def _validation_message(err: RequestValidationError) -> tuple[str, str]:
    errors = list(err.errors())
    # of a union's failed branches, report the structured one (a list) over a literal ('all')
    errors.sort(key=lambda e: any(isinstance(p, str) and p.startswith("literal[") for p in e.get("loc", ())))
    first = errors[0]
    field = _loc(tuple(first.get("loc", ())))
    msg = str(first.get("msg", "invalid"))
    kind = first.get("type", "")
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        field = f"{field}.kind" if field else "kind"
        got = (first.get("ctx") or {}).get("tag")
        msg = f"unknown kind {got!r} (kinds: {', '.join(SIGNAL_KINDS)})" if got else f"missing (kinds: {', '.join(SIGNAL_KINDS)})"
    elif kind == "extra_forbidden":
        msg = "unknown field"
    elif kind == "missing":
        msg = "field required"
    elif kind == "json_invalid":
        field, msg = "body", "invalid JSON"
    if not field and ":" in msg:  # a model-level check that names its field itself
        field, msg = msg.split(":", 1)
        msg = msg.strip()
    return field, msg


# --------------------------------------------------------------------------------------------
# The app


def create_app(
    sc: Scenario,
    source: Source,
    *,
    token: str,
    design_json: Callable[[], dict[str, Any]] | dict[str, Any] | None = None,
    command_timeout_s: float = 2.0,
    frame_interval_s: float = 0.05,
    max_body_bytes: int = MAX_BODY_BYTES,
    stopping: Callable[[], bool] = lambda: False,
    allowed_hosts: list[str] | None = None,
    secure: bool = False,
) -> FastAPI:
    """The dashboard app over ``source``. ``design_json`` is the certificate or a function
    computing it (run once, in a worker thread, on first use or at startup). ``stopping`` tells
    the endless SSE streams that the server is shutting down, so they end instead of holding it."""
    if not token:
        raise ValueError("token must be non-empty")
    store = source.store
    run = source.run
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        threading.Thread(target=compute_design, name="design", daemon=True).start()
        yield

    app = FastAPI(
        lifespan=lifespan,
        title="Phalanx dashboard",
        version="0.1.0",
        description="Live state and control of a Phalanx swarm. Mutating calls need `Authorization: Bearer <token>`.",
    )
    app.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    if allowed_hosts:  # bound to loopback: refuse other Host headers (DNS rebinding)
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)
    bearer = HTTPBearer(auto_error=False, description="the token printed at start, or PHALANX_TOKEN")

    # ---- the design certificate: computed once, off the event loop -----------------------
    design_future: Future[dict[str, Any]] = Future()
    if isinstance(design_json, dict):
        design_future.set_result(design_json)

    def compute_design() -> None:
        if design_future.done() or not design_future.set_running_or_notify_cancel():
            return
        try:
            if callable(design_json):
                design_future.set_result(design_json())
            else:
                from phalanx.core.design import design

                design_future.set_result(design(sc).to_json())
        except Exception as err:  # a scenario that cannot be designed: report, do not crash
            design_future.set_exception(err)

    # ---- errors ------------------------------------------------------------------------------
    @app.exception_handler(RequestValidationError)
    async def _on_validation(request: Request, err: RequestValidationError) -> JSONResponse:
        field, msg = _validation_message(err)
        return JSONResponse({"detail": f"{field}: {msg}" if field else msg, "field": field or None}, status_code=422)

    @app.exception_handler(RequestError)
    async def _on_request_error(request: Request, err: RequestError) -> JSONResponse:
        return JSONResponse({"detail": str(err), "field": err.field}, status_code=422)

    def require_token(creds: HTTPAuthorizationCredentials | None = Security(bearer)) -> None:
        if creds is None or not creds.credentials:
            raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
        if not hmac.compare_digest(creds.credentials.encode(), token.encode()):
            raise HTTPException(403, "wrong token")

    auth = [Depends(require_token)]
    err_responses: dict[int | str, dict[str, Any]] = {
        401: {"model": ErrorResponse, "description": "no bearer token"},
        403: {"model": ErrorResponse, "description": "wrong token"},
        413: {"model": ErrorResponse, "description": "body too large"},
        422: {"model": ErrorResponse, "description": "invalid body; detail names the field"},
        503: {"model": ErrorResponse, "description": "the process that executes the command did not answer"},
    }

    async def command(role: str, payload: bytes) -> dict[str, Any]:
        try:
            return await asyncio.to_thread(source.command, role, payload, command_timeout_s)
        except SourceUnavailable as err:
            raise HTTPException(503, str(err)) from None

    # ---- reads -------------------------------------------------------------------------------
    def mode() -> str | None:
        return source.mode or source.inferred_mode()

    def processes() -> dict[str, bool]:
        expected = {f"agent/{i}": False for i in sc.follower_ids}
        expected.update({f"leader/{k}": False for k in sc.leader_ids})
        expected.update({"netem/0": False, "adversary/0": False})
        expected.update(source.processes())
        return expected

    def topology_state() -> TopologyState:
        with store.lock:
            tp = store.topology
        if tp is None:
            return TopologyState(name=None, mode=None)
        return TopologyState(
            name=tp.topology, mode=tp.mode, tick=tp.tick, edges=tp.edges, delivered=tp.delivered, dropped=tp.dropped, loss=tp.loss
        )

    def connected() -> list[str]:
        return sorted(n for n, ok in source.processes().items() if ok)

    def denials() -> dict[str, dict[str, int]]:
        """Per process, the access-control denials and refused TLS connections it counted."""
        keys = ("acl_denied", "acl_withheld", "tls_refused")
        with store.lock:
            out = {n: {k: int(m.counters[k]) for k in keys if k in m.counters} for n, m in store.status.items()}
        if secure:
            from phalanx.shell.secure import denial_log

            own = denial_log()
            if own is not None:
                out["dashboard/0"] = {k: int(own.counts.get(k, 0)) for k in keys}
        return {n: v for n, v in sorted(out.items()) if v}

    @app.get("/api/health", response_model=HealthResponse, tags=["read"])
    async def health() -> HealthResponse:
        """Liveness of the dashboard and of every process of the run (liveliness tokens): who is
        connected, whether the links are mutual TLS with access control, and the denials counted."""
        return HealthResponse(run=run, mode=mode(), processes=processes(), zenoh=source.connected, secure=secure,
                              connected=connected(), denials=denials())

    @app.get("/api/state", response_model=StateResponse, tags=["read"])
    async def state() -> StateResponse:
        """The latest time, tick, topology, E, per-agent errors and the attacks in force."""
        v = store.agents_view()
        last = store.latest_sample() or {}
        with store.lock:
            attacks = list(store.attacks)
            counters = dict(store.counters)
            t, tick, method = store.last_t, store.last_tick, store.method
        agents = [
            AgentState(
                id=a, tick=v["tick"][k], e=v["e"][k], e_norm=v["e_norm"][k], y=v["y"][k], desired=v["desired"][k],
                ya=v["ya"][k], ya_hat=v["ya_hat"][k], attacked=v["attacked"][k], fallback=v["fallback"][k],
            )
            for k, a in enumerate(v["ids"])
        ]
        return StateResponse(
            run=run, scenario=sc.name, mode=mode(), method=method or None,
            t=t if tick >= 0 else None, tick=tick if tick >= 0 else None,
            topology=topology_state(), E=last.get("E"), estimator_error=last.get("estimator_error"),
            agents=agents, leaders={str(a): v["leader_y"][k] for k, a in enumerate(v["leader_ids"])},
            attacks=attacks, processes=processes(), counters=counters,
        )

    @app.get("/api/series", response_model=SeriesResponse, tags=["read"])
    async def series(
        since: float | None = Query(None, allow_inf_nan=False, description="run time; samples with t > since"),
        max_points: int = Query(1000, ge=2, le=20000, description="decimated on the server to at most this many"),
        agents: str | None = Query(None, pattern=r"^\d+(,\d+)*$", description="comma-separated agent ids (default all)"),
        attack: bool = Query(False, description="include y^a and ŷ^a per agent"),
        min_dt: float | None = Query(None, ge=0, le=3600, allow_inf_nan=False, description="at most one sample per min_dt of run time"),
    ) -> dict[str, Any]:
        """Time series of E, the leader-estimate error and per-agent errors since T."""
        ids = [int(a) for a in agents.split(",")] if agents else None
        return store.series(since, max_points=max_points, agents=ids, attack=attack, min_dt=min_dt)

    @app.get("/api/design", tags=["read"], response_model=dict[str, Any])
    async def get_design() -> dict[str, Any]:
        """The design certificate of the running scenario (as `phalanx design --json`)."""
        if not design_future.done():
            await asyncio.to_thread(compute_design)
        try:
            return await asyncio.wrap_future(design_future)
        except Exception as err:
            raise HTTPException(409, f"the scenario cannot be designed: {err}") from None

    # ---- attacks -----------------------------------------------------------------------------
    def active_map() -> dict[str, list[str]]:
        with store.lock:
            return {str(a): list(v) for a, v in store.attack_active.items() if v}

    @app.get("/api/attacks", response_model=AttacksResponse, tags=["attacks"])
    async def list_attacks() -> AttacksResponse:
        """The attacks in force: the adversary's live answer (or the last one polled)."""
        try:
            reply = await asyncio.to_thread(source.command, "adversary", encode(AdversaryCommand(op="list")), 1.0)
        except SourceUnavailable:
            with store.lock:
                cached = list(store.attacks)
            return AttacksResponse(attacks=cached, source="cache", active=active_map())
        attacks = list(reply.get("data", {}).get("attacks", [])) if reply.get("ok") else []
        store.set_attacks(attacks)
        return AttacksResponse(attacks=attacks, source="adversary", active=active_map())

    @app.post("/api/attacks", status_code=201, response_model=CreatedResponse, dependencies=auth, responses=err_responses, tags=["attacks"])
    async def start_attack(req: AttackRequest) -> CreatedResponse:
        """Start an attack now (start_s null) or at run time start_s; it ends after duration_s."""
        check_attack(req, sc)
        spec = AttackSpec(agents=req.agents, signal=req.signal.model_dump(exclude_none=True), start_s=req.start_s, duration_s=req.duration_s)
        reply = await command("adversary", encode(AdversaryCommand(op="start", attack=spec)))
        if not reply.get("ok"):
            raise HTTPException(409, f"adversary refused: {reply.get('error')}")
        data = reply.get("data", {})
        ids = [str(i) for i in (data.get("ids") or [data.get("id")]) if i is not None]
        if not ids:
            raise HTTPException(502, "the adversary accepted the attack but returned no id")
        return CreatedResponse(id=",".join(ids), ids=ids, agents=req.agents)

    @app.delete("/api/attacks/{attack_id}", response_model=CommandResponse, dependencies=auth, responses={**err_responses, 404: {"model": ErrorResponse}}, tags=["attacks"])
    async def stop_attack(attack_id: str) -> CommandResponse:
        """Stop an attack: an id of POST /api/attacks (comma-separated ids stop each)."""
        if len(attack_id) > 1024:
            raise RequestError("attack_id", "longer than 1024 characters")
        reply: dict[str, Any] = {}
        for one in [a for a in attack_id.split(",") if a] or [attack_id]:
            reply = await command("adversary", encode(AdversaryCommand(op="stop", id=one)))
            if not reply.get("ok"):
                raise HTTPException(404, f"attack {one!r}: {reply.get('error') or 'not found'}")
        return CommandResponse(ok=True, data=reply.get("data", {}))

    @app.delete("/api/attacks", response_model=CommandResponse, dependencies=auth, responses=err_responses, tags=["attacks"])
    async def clear_attacks() -> CommandResponse:
        """Stop every attack (including the scenario's)."""
        reply = await command("adversary", encode(AdversaryCommand(op="clear")))
        if not reply.get("ok"):
            raise HTTPException(409, f"adversary refused: {reply.get('error')}")
        return CommandResponse(ok=True, data=reply.get("data", {}))

    # ---- network -----------------------------------------------------------------------------
    @app.get("/api/network", response_model=NetworkResponse, tags=["network"])
    async def network() -> NetworkResponse:
        """The active topology, per-edge delivered/dropped counters, loss, and netem's state."""
        netem: dict[str, Any] | None = None
        try:
            reply = await asyncio.to_thread(source.command, "netem", encode(NetemCommand(op="state")), 1.0)
            netem = reply.get("data") if reply.get("ok") else None
        except SourceUnavailable:
            pass
        with store.lock:
            hist = [{"t": t, "topology": n, "mode": m} for t, n, m in store.topology_history]
        return NetworkResponse(
            topology=topology_state(), topologies={k: v.edges for k, v in sc.topologies.items()}, history=hist, netem=netem
        )

    @app.post("/api/network", response_model=CommandResponse, dependencies=auth, responses=err_responses, tags=["network"])
    async def set_network(req: NetworkRequest) -> CommandResponse:
        """Force a topology, resume the schedule, partition, add loss, or heal."""
        check_network(req, sc)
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
        reply = await command("netem", encode(cmd))
        if not reply.get("ok"):
            raise HTTPException(409, f"netem refused: {reply.get('error')}")
        return CommandResponse(ok=True, data=reply.get("data", {}))

    @app.post("/api/replay", response_model=CommandResponse, dependencies=auth, responses=err_responses, tags=["replay"])
    async def replay(req: ReplayRequest) -> CommandResponse:
        """Pause, resume, step or seek a replay (forwarded to ctl/replay)."""
        reply = await command("replay", encode_fields(ReplayCommand, **req.model_dump(exclude_none=True)))
        if not reply.get("ok"):
            raise HTTPException(409, f"replayer refused: {reply.get('error')}")
        return CommandResponse(ok=True, data=reply.get("data", {}))

    # ---- live stream -------------------------------------------------------------------------
    def frame(since: float | None, max_points: int, min_dt: float) -> tuple[dict[str, Any], float | None]:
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
                "topology": topology_state().model_dump(),
                "history": hist,
                "attacks": attacks,
                "processes": processes(),
                "connected": connected(),
                "secure": secure,
                "denials": denials(),
                "mode": mode(),
                "method": method or None,
                "counters": counters,
            },
            last_t,
        )

    @app.get("/api/stream", tags=["read"], response_class=StreamingResponse)
    async def stream(
        request: Request,
        since: float | None = Query(None, allow_inf_nan=False),
        max_points: int = Query(50, ge=2, le=1000, description="per frame"),
        min_dt: float = Query(0.1, ge=0, le=60, allow_inf_nan=False, description="at most one sample per min_dt of run time"),
    ) -> StreamingResponse:
        """Server-Sent Events: a JSON frame (new samples + latest state) whenever data changed,
        at most every 50 ms, and a keep-alive comment every second otherwise."""

        async def gen():
            cursor = since
            seen, last_sent, epoch = -1, 0.0, store.epoch
            yield b"retry: 1000\n\n"
            while not stopping() and not await request.is_disconnected():
                now = time.monotonic()
                v = store.version
                if v != seen and now - last_sent >= frame_interval_s:
                    seen, last_sent = v, now
                    restarted = store.epoch != epoch
                    if restarted:  # time went back (replay seek, new run): start over
                        epoch, cursor = store.epoch, None
                    data, cursor = frame(cursor, max_points, min_dt)
                    data["restart"] = restarted
                    yield b"data: " + orjson.dumps(data) + b"\n\n"
                elif now - last_sent > 1.0:
                    last_sent = now
                    yield b": keep-alive\n\n"
                await asyncio.sleep(0.01)

        return StreamingResponse(gen(), media_type="text/event-stream", headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    # ---- the page ----------------------------------------------------------------------------
    @app.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/static/plotly.min.js", include_in_schema=False)
    async def plotly_js() -> FileResponse:
        return FileResponse(plotly_js_path(), media_type="application/javascript", headers={"Cache-Control": "max-age=86400"})

    @app.get("/api/config", include_in_schema=False)
    async def page_config() -> dict[str, Any]:
        """What the page needs to draw the scenario (ids, topologies, p)."""
        return {
            "run": run,
            "scenario": sc.name,
            "followers": sc.follower_ids,
            "leaders": sc.leader_ids,
            "p": len(sc.leader_dynamics.C0),
            "topologies": {k: v.edges for k, v in sc.topologies.items()},
            "kinds": list(SIGNAL_KINDS),
        }

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon() -> Response:
        return Response(status_code=204)

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


# --------------------------------------------------------------------------------------------
# The process


def configure(parser: argparse.ArgumentParser) -> None:
    from phalanx.shell.settings import DashboardSettings, add_arguments

    add_arguments(parser, DashboardSettings)


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        from phalanx.core.errors import PhalanxError

        raise PhalanxError(f"cannot bind {host}:{port}: {err.strerror}") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from dashboard.node import DashboardNode
    from dashboard.store import Store, SwarmShape
    from phalanx.core.scenario import load_scenario
    from phalanx.shell.node import Heartbeat, zenoh_config
    from phalanx.shell.settings import DashboardSettings

    settings = DashboardSettings.from_args(args)
    sc = load_scenario(settings.scenario)
    tls = None  # (certificate, key) of HTTPS
    if settings.https or settings.tls_cert is not None or settings.tls_key is not None or settings.secure is not None:
        from phalanx.shell.secure import http_refusal, https_files

        tls = https_files(https=settings.https, cert=settings.tls_cert, key=settings.tls_key, secure=settings.secure)
        if settings.secure is not None:  # the token must not cross the network in clear
            refused = http_refusal(settings.host, https=tls is not None, insecure_http=settings.insecure_http)
            if refused:
                from phalanx.core.errors import PhalanxError

                raise PhalanxError(refused)
    env_token = settings.token
    token = env_token or secrets.token_urlsafe(24)
    sock = _bind(settings.host, settings.port)
    host, port = sock.getsockname()[:2]
    store = Store(SwarmShape.of(sc), sample_s=settings.sample)
    cfg = zenoh_config(settings)
    server: uvicorn.Server | None = None

    def on_signal(signum: int, frame: Any) -> None:  # uvicorn re-raises it after its shutdown
        if server is not None:
            server.should_exit = True

    # SIGTERM (docker stop, phalanx up) and SIGINT end the server, then the `with` closes Zenoh
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    with DashboardNode(store, cfg, run=settings.run, mode=settings.mode) as node:
        loopback = host in ("127.0.0.1", "::1", "localhost")
        app = create_app(
            sc, node, token=token, stopping=lambda: server is not None and server.should_exit,
            allowed_hosts=["127.0.0.1", "localhost", "[::1]", "::1"] if loopback else None,
            secure=settings.secure is not None,
        )
        shown = f"[{host}]" if ":" in host else host
        url = f"{'https' if tls else 'http'}://{shown}:{port}/"
        if env_token:
            print(f"dashboard: {url}  (token from PHALANX_TOKEN)", flush=True)
        else:
            print(f"dashboard: {url}#token={token}", flush=True)
        if host not in ("127.0.0.1", "::1", "localhost"):
            print(f"dashboard: warning: serving on {host}, reachable from other machines", file=sys.stderr, flush=True)
        beat = Heartbeat(settings.heartbeat)
        beat.start()
        ssl = {"ssl_certfile": str(tls[0]), "ssl_keyfile": str(tls[1])} if tls else {}
        server = uvicorn.Server(
            uvicorn.Config(app, log_level="warning", timeout_graceful_shutdown=1, lifespan="on", access_log=False, **ssl)
        )
        try:
            server.run(sockets=[sock])
        finally:
            beat.stop()
            sock.close()
    return 0
