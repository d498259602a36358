"""The OpenAPI schema says what the API does (issue 21, item 6: a generated client must read every
answer right).

FastAPI documents its own validation error (``HTTPValidationError``: ``detail`` an array) for every
route with a body or parameters; this API answers every refusal with one line,
``{"detail": "<field path>: <what is wrong>", "field": ...}`` (:class:`dashboard.models.ErrorResponse`).
:func:`schema` post-processes FastAPI's schema: every 422 (a body that is not JSON, or not even
UTF-8, is one too) refers to ``ErrorResponse``, FastAPI's two models are gone, and the rules that
need the running scenario but not the running swarm are put into the schema where a client can
read them: an attack ``signal`` is one of the installed attacks' parameter models (``kind`` a
constant, every output vector of exactly p numbers). What only the run knows (an agent id of this swarm, a topology's
name, a process that is running) stays a documented 422 or 409.

:class:`AllowHeader` answers a method a path does not take with ``405`` and an ``Allow`` header that
lists every method the path does take (Starlette lists the first matching route's only).
"""

from __future__ import annotations

from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from phalanx.core.attack import _fields_marked, _OutputVector, _OutputVectors, attack_class, kinds
from phalanx.core.scenario import Scenario

ERROR_REF = {"$ref": "#/components/schemas/ErrorResponse"}


def _signal_schema(p: int) -> dict[str, Any]:
    """oneOf the installed, remotely allowed attacks' parameter models, vectors of length p."""
    options = []
    for name in kinds():
        try:
            cls = attack_class(name, field="signal.kind")
        except Exception:  # noqa: BLE001 - a broken user component is not offered
            continue
        params = cls.Params
        sch = params.model_json_schema(ref_template="#/components/schemas/{model}")
        sch.pop("$defs", None)
        props = sch.setdefault("properties", {})
        props["kind"] = {"const": name, "description": f"the attack '{name}'"}
        sch["required"] = sorted(set(sch.get("required", [])) | {"kind"})
        vectors, lists = _fields_marked(params, _OutputVector), _fields_marked(params, _OutputVectors)
        for fname in [*vectors, *lists]:
            prop = props.get(fname)
            if prop is None:
                continue
            target = prop
            if "anyOf" in prop:  # Optional[...]: the array branch
                target = next((x for x in prop["anyOf"] if x.get("type") == "array"), prop)
            if fname in vectors:
                target.update({"minItems": p, "maxItems": p})
            else:
                target.setdefault("items", {}).update({"minItems": p, "maxItems": p})
                target["minItems"] = 1
        sch["title"] = f"Signal_{name}"
        options.append(sch)
    return {"oneOf": options, "description": "an attack: {kind, ...its parameters} (`phalanx components attacks`)"}


def _non_null(prop: dict[str, Any]) -> dict[str, Any]:
    """An Optional field's schema without null (null would mean "not given": leave it out)."""
    if "anyOf" in prop:
        rest = [x for x in prop["anyOf"] if x.get("type") != "null"]
        if len(rest) == 1:
            out = {k: v for k, v in prop.items() if k != "anyOf"}
            out.update(rest[0])
            return out
    return prop


def schema(base: dict[str, Any], *, sc: Scenario) -> dict[str, Any]:
    """FastAPI's schema with the error model and the static rules as this API has them, for the
    running scenario ``sc`` (its output size, agent ids, topologies and processes)."""
    p = len(sc.leader_dynamics.C0)
    followers = list(sc.follower_ids)
    nodes = sorted([*sc.follower_ids, *sc.leader_ids])
    processes = [f"agent/{i}" for i in followers] + [f"leader/{k}" for k in sc.leader_ids] + ["netem/0", "adversary/0"]
    comps = base.setdefault("components", {}).setdefault("schemas", {})
    for ops in base.get("paths", {}).values():
        for op in ops.values():
            responses = op.get("responses", {})
            if "422" in responses:
                responses["422"] = {
                    "description": responses["422"].get("description", "invalid request; detail names the field"),
                    "content": {"application/json": {"schema": ERROR_REF}},
                }
    for name in ("HTTPValidationError", "ValidationError"):
        comps.pop(name, None)
    paths = base.get("paths", {})
    stop = paths.get("/api/attacks/{attack_id}", {}).get("delete")
    created = paths.get("/api/attacks", {}).get("post", {}).get("responses", {}).get("201")
    if stop is not None and created is not None:  # a client (and schemathesis) can follow it
        created["links"] = {
            "StopAttack": {
                "operationId": stop["operationId"],
                "parameters": {"attack_id": "$response.body#/id"},
                "description": "the attack just started, stopped by its id",
            }
        }
    attack = comps.get("AttackRequest")
    if attack is not None:
        attack["properties"]["signal"] = _signal_schema(p)
        attack["properties"]["agents"]["items"] = {"type": "integer", "enum": followers}
        attack["properties"]["agents"]["uniqueItems"] = True
        attack["properties"]["agents"]["maxItems"] = len(followers)
    fault = comps.get("FaultRequest")
    if fault is not None:
        for branch in fault.get("oneOf", []):
            if "target" in branch["properties"]:
                branch["properties"]["target"] = {"type": "string", "enum": processes}
    net = comps.get("NetworkRequest")
    if net is not None:
        props = net["properties"]
        for k in list(props):
            props[k] = _non_null(props[k])
        props["topology"] = {**props["topology"], "enum": list(sc.topologies)}
        props["topology"].pop("type", None)
        props["partition"]["items"] = {
            "type": "array",
            "items": {"type": "integer", "enum": nodes},
            "minItems": 1,
            "uniqueItems": True,
        }
        props["partition"]["minItems"] = 1
    loss = comps.get("LossRequest")
    if loss is not None:
        props = loss["properties"]
        for k in list(props):
            props[k] = _non_null(props[k])
        edges = props.get("edges", {})
        for alt in edges.get("anyOf", []):
            if alt.get("type") == "array":  # [from (any agent), to (a follower)]
                alt["minItems"] = 1
                alt["items"] = {
                    "type": "array",
                    "prefixItems": [{"type": "integer", "enum": nodes}, {"type": "integer", "enum": followers}],
                    "items": False,
                    "minItems": 2,
                    "maxItems": 2,
                }
    for name in ("AttackRequest", "NetworkRequest", "LossRequest", "FaultRequest", "ReplayRequest"):
        if name in comps:
            _bound_integers(comps[name])
    return base


INT_LIMIT = 2**53  # the REST bodies' integers (dashboard.models: exact in a double)


def _bound_integers(node: Any) -> None:
    """Every integer of a request schema within ±2^53, as the server checks."""
    if isinstance(node, dict):
        if node.get("type") == "integer" and "enum" not in node:
            node.setdefault("minimum", -INT_LIMIT)
            node.setdefault("maximum", INT_LIMIT)
        for v in node.values():
            _bound_integers(v)
    elif isinstance(node, list):
        for v in node:
            _bound_integers(v)


class AllowHeader:
    """ASGI middleware: a 405 lists in ``Allow`` every method the path takes (all its routes)."""

    def __init__(self, app: ASGIApp, allowed: dict[str, list[str]]):
        self.app = app
        self.allowed = allowed  # path -> methods

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path") not in self.allowed:
            await self.app(scope, receive, send)
            return
        methods = ", ".join(self.allowed[scope["path"]])

        async def send_allow(message: Message) -> None:
            if message["type"] == "http.response.start" and message["status"] == 405:
                headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"allow"]
                headers.append((b"allow", methods.encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_allow)
