"""Request and response models of the dashboard's REST API (what /docs shows).

Requests are strict: unknown fields, NaN and inf are refused, the attack signal is validated by
the attack component its kind names (:mod:`phalanx.core.attack`, as in the scenario; ``random
walk`` and ``random-walk`` name ``random_walk``), and :func:`check_attack` /
:func:`check_network` check what needs the running scenario (agent ids, vector length p, topology
names). Every refusal names the field: ``signal.slope: expected length 2, got 3``.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from phalanx.core.attack import RemoteAttackSignal, _is_int, check_signal
from phalanx.core.errors import ScenarioError
from phalanx.core.scenario import Scenario
from phalanx.core.wire import AttackSpec, Edges, FaultCommand, LinkLoss, ReplayCommand


class RequestError(ValueError):
    """A request that is well-formed JSON but wrong for this run; ``field`` is its path."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


def _walk_finite(path: str, v: Any) -> None:
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"{path}: must be a finite number, got {v}")
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 2**53:
        raise ValueError(f"{path}: integer out of range (|n| <= 2^53)")
    if isinstance(v, list):
        for k, x in enumerate(v):
            _walk_finite(f"{path}[{k}]", x)
    elif isinstance(v, dict):
        for k, x in v.items():
            _walk_finite(f"{path}.{k}" if path else str(k), x)


class _Request(BaseModel):
    # strict: a JSON true is not the number 1 (a schema-valid client never sends it; one that does
    # is told) — the schema and the server agree on every type
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)

    @model_validator(mode="before")
    @classmethod
    def _finite(cls, data: Any) -> Any:
        # Python's json accepts NaN/Infinity literals; nested scenario models would take them.
        if isinstance(data, dict):
            _walk_finite("", data)
            data = dict(data)
            for name, f in cls.model_fields.items():
                v = data.get(name)
                if isinstance(v, float) and v.is_integer() and _is_int(f.annotation):
                    data[name] = int(v)  # JSON Schema's integer: 3.0 is one (strict mode would refuse it)
        return data


# an attack as in the scenario, validated by the component its kind names (installed ones only:
# a request does not name modules to import); vectors have length p (check_attack)
AttackSignalIn = Annotated[
    RemoteAttackSignal, Field(description="an attack as in the scenario: {kind, ...its parameters}")
]


class AttackRequest(_Request, AttackSpec):
    """POST /api/attacks: inject y^a on a set of agents (SensorFDIModel). The wire model
    :class:`phalanx.core.wire.AttackSpec` (one definition of its fields) with the signal validated
    by the attack component its kind names."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        allow_inf_nan=False,
        strict=True,
        json_schema_extra={
            "examples": [
                {"agents": [2, 5], "signal": {"kind": "ramp", "slope": [0.1, 0.2]}, "start_s": None, "duration_s": 10}
            ]
        },
    )

    signal: AttackSignalIn  # type: ignore[assignment]  # (AttackSpec's plain mapping, validated here)


class _NoNulls(_Request):
    """A body whose optional fields are left out, never sent as null (the schema says so too)."""

    @model_validator(mode="before")
    @classmethod
    def _no_nulls(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for k, v in data.items():
                if v is None:
                    raise ValueError(f"{k}: null is no value here (leave the field out)")
        return data


class LossRequest(_NoNulls, LinkLoss):
    """POST /api/network loss: :class:`phalanx.core.wire.LinkLoss` as a request names it: edges
    default to all links, and p must be given."""

    edges: Edges = Field("all", description="'all' or a list of [from, to] edges")
    p: float = Field(ge=0, le=1, description="drop probability (bernoulli) or of the bad state (gilbert)")


class NetworkRequest(_NoNulls):
    """POST /api/network: exactly one of the fields."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "minProperties": 1,  # exactly one field: a rule the schema states, not only the server
            "maxProperties": 1,
            "examples": [
                {"topology": "G2"},
                {"schedule": "resume"},
                {"partition": [[1, 2, 3], [4, 5, 6]]},
                {"loss": {"edges": "all", "p": 0.2}},
                {"heal": True},
            ],
        },
    )

    topology: str | None = Field(None, description="force this topology of the scenario")
    schedule: Literal["resume"] | None = Field(None, description="'resume': back to the scenario's schedule")
    partition: list[list[int]] | None = Field(None, description="groups of agent ids; links between groups drop")
    loss: LossRequest | None = None
    heal: Literal[True] | None = Field(None, description="true: remove partitions and loss")

    @model_validator(mode="after")
    def _one(self) -> NetworkRequest:
        given = [k for k in ("topology", "schedule", "partition", "loss", "heal") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of topology, schedule, partition, loss, heal (got {', '.join(given) or 'none'})"
            )
        return self


def _branches(schema: dict[str, Any], cases: list[tuple[list[str], list[str], list[str]]]) -> None:
    """A command's schema as ``oneOf`` its ops: each (ops, its fields, which of them required), so
    the rule "op X needs field F" is in the schema a client reads, not only in the server."""
    props = schema["properties"]

    def field(name: str, required: bool) -> Any:
        f = dict(props[name])
        if "anyOf" in f:  # Optional in the model means "may be left out", never null (_NoNulls)
            f = {
                **{k: v for k, v in f.items() if k != "anyOf"},
                **next(x for x in f["anyOf"] if x.get("type") != "null"),
            }
        return f

    schema["oneOf"] = [
        {
            "type": "object",
            "additionalProperties": False,
            "properties": {"op": {"enum": ops}, **{f: field(f, f in req) for f in fields}},
            "required": ["op", *req],
        }
        for ops, fields, req in cases
    ]


def _replay_schema(schema: dict[str, Any]) -> None:
    _branches(
        schema,
        [
            (["pause", "resume", "status"], [], []),
            (["step"], ["n"], []),
            (["seek"], ["t"], ["t"]),
            (["speed"], ["speed"], ["speed"]),
        ],
    )
    schema["examples"] = [{"op": "pause"}, {"op": "seek", "t": 2.5}]


class ReplayRequest(_NoNulls, ReplayCommand):
    """POST /api/replay: forwarded to the replayer's queryable ctl/replay (``phalanx replay``);
    the wire model :class:`phalanx.core.wire.ReplayCommand` with the REST bodies' range checks."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, allow_inf_nan=False, strict=True, json_schema_extra=_replay_schema
    )


def _fault_schema(schema: dict[str, Any]) -> None:
    _branches(
        schema,
        [
            (["kill", "pause"], ["target", "duration_s"], ["target"]),
            (["resume", "restart"], ["target"], ["target"]),
            (["list"], [], []),
        ],
    )
    schema["examples"] = [{"op": "kill", "target": "agent/3", "duration_s": 5}, {"op": "pause", "target": "netem/0"}]


class FaultRequest(_NoNulls, FaultCommand):
    """POST /api/faults: forwarded to ``phalanx up``'s queryable ctl/up; the wire model
    :class:`phalanx.core.wire.FaultCommand` (one definition), its op rules in the schema."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, allow_inf_nan=False, strict=True, json_schema_extra=_fault_schema
    )


# ---- scenario-dependent checks ---------------------------------------------------------------


def check_attack(req: AttackRequest, sc: Scenario) -> None:
    ids = sc.follower_ids
    seen: set[int] = set()
    for k, a in enumerate(req.agents):
        if a not in ids:
            raise RequestError(f"agents[{k}]", f"unknown agent {a} (followers: {', '.join(map(str, ids))})")
        if a in seen:
            raise RequestError(f"agents[{k}]", f"agent {a} is listed twice")
        seen.add(a)
    p = len(sc.leader_dynamics.C0)
    try:
        check_signal("signal", req.signal, p)
    except ScenarioError as err:
        raise RequestError(err.path, err.message) from None


def check_network(req: NetworkRequest, sc: Scenario) -> None:
    followers = set(sc.follower_ids)
    known = followers | set(sc.leader_ids)
    if req.topology is not None and req.topology not in sc.topologies:
        raise RequestError("topology", f"unknown topology '{req.topology}' (known: {', '.join(sc.topologies)})")
    if req.partition is not None:
        if not req.partition:
            raise RequestError("partition", "give at least one group")
        seen: dict[int, int] = {}
        for g, group in enumerate(req.partition):
            if not group:
                raise RequestError(f"partition[{g}]", "is empty")
            for k, a in enumerate(group):
                if a not in known:
                    raise RequestError(f"partition[{g}][{k}]", f"unknown agent {a}")
                if a in seen:
                    raise RequestError(f"partition[{g}][{k}]", f"agent {a} is already in group {seen[a]}")
                seen[a] = g
    if req.loss is not None and req.loss.edges != "all":
        if not req.loss.edges:
            raise RequestError("loss.edges", "is empty (use 'all' or a list of [from, to])")
        for k, (j, i) in enumerate(req.loss.edges):
            if j not in known:
                raise RequestError(f"loss.edges[{k}]", f"edge from unknown agent {j}")
            if i not in followers:
                raise RequestError(f"loss.edges[{k}]", f"edge to {i}, which is not a follower")


# ---- responses -------------------------------------------------------------------------------


class ErrorResponse(BaseModel):
    detail: str = Field(description="what is wrong, starting with the field path")
    field: str | None = None


class HealthResponse(BaseModel):
    status: Literal["ok"] = "ok"
    run: str
    mode: str | None = Field(description="lockstep or realtime, when known")
    processes: dict[str, bool] = Field(description="role/id -> alive (liveliness token present)")
    zenoh: bool = Field(description="the dashboard's Zenoh session is open")
    secure: bool = Field(
        False,
        description="Zenoh over mutual TLS with access control (--secure): a connected "
        "role/id is the holder of that identity's certificate",
    )
    connected: list[str] = Field(
        default_factory=list, description="role/id of every process holding a liveliness token now, expected or not"
    )
    denials: dict[str, dict[str, int]] = Field(
        default_factory=dict,
        description="role/id -> its access-control denials (acl_denied) and refused TLS connections (tls_refused)",
    )


class AgentState(BaseModel):
    id: int
    tick: int
    e: list[float | None] = Field(description="tracking error e_i = y_i − y_hi − Σγ_k y_k")
    e_norm: float | None
    y: list[float | None]
    desired: list[float | None] = Field(description="y_hi + Σγ_k y_k: where agent i should be")
    ya: list[float | None] = Field(description="true injected y^a_i (from the adversary)")
    ya_hat: list[float | None] = Field(description="the controller's estimate ŷ^a_i")
    attacked: bool
    fallback: bool
    statistic: float | None = Field(None, description="the detector's latest statistic (a scenario with a detector)")
    alarm: bool | None = Field(None, description="the detector alarmed since the agent's previous telemetry")
    alarms: int | None = Field(None, description="the detector's alarm ticks so far")


class TopologyState(BaseModel):
    name: str | None
    mode: str | None = Field(description="schedule, forced or partition")
    tick: int | None = None
    edges: list[list[float]] = Field(default_factory=list)
    delivered: dict[str, int] = Field(default_factory=dict)
    dropped: dict[str, int] = Field(default_factory=dict)
    loss: dict[str, float] = Field(default_factory=dict)


class StateResponse(BaseModel):
    run: str
    scenario: str
    mode: str | None
    method: str | None
    t: float | None = Field(description="run time of the latest telemetry, s")
    tick: int | None
    topology: TopologyState
    E: float | None = Field(description="performance index E = (1/N) sqrt(Σ‖e_i‖²) at the latest closed sample")
    estimator_error: float | None = Field(description="max_i ‖ζ_i − Σγ_k x_k‖")
    agents: list[AgentState]
    leaders: dict[str, list[float | None]] = Field(description="leader id -> y_k")
    attacks: list[dict[str, Any]] = Field(description="attacks in force (the adversary's list)")
    processes: dict[str, bool]
    counters: dict[str, int]
    detector: str | None = Field(None, description="the residual detector every agent runs (none without one)")
    threshold: float | None = Field(None, description="what its statistic is compared with")


class AttackSeries(BaseModel):
    true: list[list[float | None]]
    estimated: list[list[float | None]]


class SeriesResponse(BaseModel):
    t: list[float | None]
    tick: list[int]
    E: list[float | None]
    estimator_error: list[float | None]
    errors: dict[str, list[float | None]] = Field(description="agent id -> ‖e_i‖ per sample")
    zeta_errors: dict[str, list[float | None]] = Field(description="agent id -> ‖ζ_i − Σγx‖ per sample")
    attack: dict[str, AttackSeries] | None = Field(None, description="with attack=true: y^a and ŷ^a per agent")


class AttacksResponse(BaseModel):
    attacks: list[dict[str, Any]]
    source: Literal["adversary", "cache"] = Field(description="live answer of the adversary, or the last one polled")
    active: dict[str, list[str]] = Field(description="agent id -> attack ids the adversary reports in telemetry")


class CreatedResponse(BaseModel):
    id: str = Field(
        description="DELETE /api/attacks/{id} stops it (the adversary keeps one attack per agent; "
        "with several agents this is their ids joined by commas)"
    )
    ids: list[str] = Field(description="the adversary's id of each agent's attack")
    agents: list[int]


class CommandResponse(BaseModel):
    ok: bool
    data: dict[str, Any] = Field(default_factory=dict)


class NetworkResponse(BaseModel):
    topology: TopologyState
    topologies: dict[str, list[list[float]]] = Field(description="the scenario's topologies (edges)")
    history: list[dict[str, Any]] = Field(description="recent switches: t, topology, mode")
    netem: dict[str, Any] | None = Field(None, description="netem's own state answer, when it replied")
