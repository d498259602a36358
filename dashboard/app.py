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
import contextlib
import re
import secrets
import socket
import sys
from collections.abc import AsyncIterator, Callable
from typing import Any

import orjson
from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.responses import Response

from dashboard.deps import Dash, DesignCache
from dashboard.models import RequestError
from dashboard.openapi import AllowHeader
from dashboard.openapi import schema as openapi_schema
from dashboard.routes import attacks, faults, network, page, read, replay, stream
from dashboard.store import Source
from phalanx.core.scenario import Scenario, error_message

MAX_BODY_BYTES = 16 * 1024
STATIC = page.STATIC
plotly_js_path = page.plotly_js_path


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
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
            }
        )
        await send({"type": "http.response.body", "body": body})


def _loc(loc: tuple[Any, ...]) -> str:
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    out = ""
    for p in parts:
        if isinstance(p, str) and _UNION_BRANCH.match(p):  # "literal['all']", "list[...]": a union branch
            continue
        out += f"[{p}]" if isinstance(p, int) else (("." if out else "") + str(p))
    return out


_UNION_BRANCH = re.compile(r"^[a-z_-]+\[.*\]$")


def _validation_message(err: RequestValidationError) -> tuple[str, str]:
    errors = list(err.errors())
    # of a union's failed branches, report the structured one (a list) over a literal ('all')
    errors.sort(key=lambda e: any(isinstance(p, str) and p.startswith("literal[") for p in e.get("loc", ())))
    first = errors[0]
    field = _loc(tuple(first.get("loc", ())))
    msg = error_message(first)
    if first.get("type") == "json_invalid":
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
    """The dashboard app over ``source``: the routers of :mod:`dashboard.routes` on one
    :class:`dashboard.deps.Dash`. ``design_json`` is the certificate or a function computing it
    (run once, in a worker thread, at startup or on first use). ``stopping`` tells the endless SSE
    streams that the server is shutting down, so they end instead of holding it."""
    if not token:
        raise ValueError("token must be non-empty")
    dash = Dash(sc, source, token, DesignCache(sc, design_json), command_timeout_s, frame_interval_s, stopping, secure)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        dash.design.start()
        yield

    app = FastAPI(
        lifespan=lifespan,
        title="Phalanx dashboard",
        version="0.1.0",
        description="Live state and control of a Phalanx swarm. Mutating calls need `Authorization: Bearer <token>`.",
    )
    app.state.dash = dash
    app.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    if allowed_hosts:  # bound to loopback: refuse other Host headers (DNS rebinding)
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)
    app.add_exception_handler(RequestValidationError, _on_validation)  # type: ignore[arg-type]
    app.add_exception_handler(RequestError, _on_request_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _on_http_error)  # type: ignore[arg-type]
    routers = (
        read.router,
        attacks.router,
        network.router,
        faults.router,
        replay.router,
        stream.router,
        page.router,
    )
    for router in routers:
        app.include_router(router)
    app.mount("/static", StaticFiles(directory=page.STATIC), name="static")
    allowed: dict[str, list[str]] = {}
    for router in routers:  # (their routes: the app holds them wrapped)
        for route in router.routes:
            for m in sorted(getattr(route, "methods", None) or ()):
                allowed.setdefault(getattr(route, "path", ""), []).append(m)
    app.add_middleware(AllowHeader, allowed=allowed)

    def openapi() -> dict[str, Any]:  # the error model and the static rules (dashboard.openapi)
        if app.openapi_schema is None:
            from fastapi.openapi.utils import get_openapi

            base = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
            app.openapi_schema = openapi_schema(base, sc=sc)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


async def _on_validation(request: Request, err: RequestValidationError) -> JSONResponse:
    field, msg = _validation_message(err)
    return JSONResponse({"detail": f"{field}: {msg}" if field else msg, "field": field or None}, status_code=422)


async def _on_request_error(request: Request, err: RequestError) -> JSONResponse:
    return JSONResponse({"detail": str(err), "field": err.field}, status_code=422)


FASTAPI_BODY_UNREADABLE = "There was an error parsing the body"  # FastAPI's 400 for a non-UTF-8 body


async def _on_http_error(request: Request, err: StarletteHTTPException) -> Response:
    """A body FastAPI cannot even decode (not UTF-8) is refused like any body that is not JSON:
    422 with the one-line error, not a 400 in another shape."""
    if err.status_code == 400 and err.detail == FASTAPI_BODY_UNREADABLE:
        return JSONResponse({"detail": "body: invalid JSON (not UTF-8)", "field": "body"}, status_code=422)
    return await http_exception_handler(request, err)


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
    from dashboard.node import serve
    from dashboard.store import Store, SwarmShape
    from phalanx.core.scenario import load_scenario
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
    loopback = host in ("127.0.0.1", "::1", "localhost")

    def make_app(source: Source, stopping: Callable[[], bool]) -> FastAPI:
        return create_app(
            sc,
            source,
            token=token,
            stopping=stopping,
            allowed_hosts=["127.0.0.1", "localhost", "[::1]", "::1"] if loopback else None,
            secure=settings.secure is not None,
        )

    def on_ready() -> None:  # the session is open, the app made: the address
        shown = f"[{host}]" if ":" in host else host
        url = f"{'https' if tls else 'http'}://{shown}:{port}/"
        if env_token:
            print(f"dashboard: {url}  (token from PHALANX_TOKEN)", flush=True)
        else:
            print(f"dashboard: {url}#token={token}", flush=True)
        if not loopback:
            print(f"dashboard: warning: serving on {host}, reachable from other machines", file=sys.stderr, flush=True)

    # SIGTERM (docker stop, phalanx up) and SIGINT set the node's stop event: the server shuts
    # down, then the session closes (dashboard.node.serve)
    store = Store(SwarmShape.of(sc), sample_s=settings.sample)
    return serve(settings, store, make_app, sock, tls=tls, on_ready=on_ready)
