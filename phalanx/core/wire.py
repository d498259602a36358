"""Key expressions and message schemas, defined once for every process, the recorder, the
dashboard and the tests.

Every key lives under ``phalanx/<run id>/``, so two swarms, or a replay and a live run, never mix.
Payloads are JSON (orjson: compact, fast, and what MCAP viewers plot); each message kind is a
pydantic model, which gives the validation of received messages, the FastAPI response models and
the MCAP channel schemas (``jsonschema`` encoding) from one definition.

Data path of one tick k (lockstep and realtime alike)::

    agent i  --sensor/i (y_i)-->  adversary  --measured/i (y^c_i)-->  agent i
    agent j  --estimate/j (ζ_j)-->  netem  --net/i (the ζ_j and x_k i may hear under σ)-->  agent i
    leader k --leader/k (x_k)-->    netem
    agent i  --telemetry/i-->  recorder, dashboard, `phalanx up --json`
    netem    --netem/topology--> (active graph, per-edge counters; in lockstep also "tick k done")
    adversary --attack/i--> (the true injected y^a_i, for evaluation)

Every process's last message is ``published/<role>/<id>``: its per-key put counts.
Control: ``ctl/<role>`` are Zenoh queryables taking a JSON command and replying with JSON.
Liveliness tokens: ``alive/<role>/<id>``.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
import orjson
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

ROOT = "phalanx"
DEFAULT_RUN = "default"
# The version of the protocol these keys and messages make (docs/protocol.md). Every process says
# it in its status; a process of another version is refused by the one that reads it.
PROTOCOL_VERSION = 2  # 2: the realtime epoch and rate on ``epoch`` (EpochMsg), no longer in status/up/0
MAX_PAYLOAD_BYTES = 64 * 1024


def _check_run(run: str) -> str:
    if not run or any(c in run for c in "/*$?#") or run != run.strip():
        raise ValueError(f"run id {run!r} must be non-empty and contain none of / * $ ? # or spaces")
    return run


def key(run: str, *parts: Any) -> str:
    """``phalanx/<run>/<part>/...``; the only place key expressions are built."""
    return "/".join([ROOT, _check_run(run), *(str(p) for p in parts)])


def sensor_key(run: str, agent: int | str) -> str:
    return key(run, "sensor", agent)


def measured_key(run: str, agent: int | str) -> str:
    return key(run, "measured", agent)


def estimate_key(run: str, agent: int | str) -> str:
    return key(run, "estimate", agent)


def leader_key(run: str, leader: int | str) -> str:
    return key(run, "leader", leader)


def delivery_key(run: str, agent: int | str) -> str:
    return key(run, "net", agent)


def telemetry_key(run: str, agent: int | str) -> str:
    return key(run, "telemetry", agent)


def attack_key(run: str, agent: int | str) -> str:
    return key(run, "attack", agent)


def topology_key(run: str) -> str:
    return key(run, "netem", "topology")


def control_key(run: str, role: str) -> str:
    return key(run, "ctl", role)


def alive_key(run: str, role: str, ident: int | str = 0) -> str:
    return key(run, "alive", role, ident)


def status_key(run: str, role: str, ident: int | str = 0) -> str:
    return key(run, "status", role, ident)


def published_key(run: str, role: str, ident: int | str = 0) -> str:
    return key(run, "published", role, ident)


def fault_key(run: str) -> str:
    return key(run, "faults")


def epoch_key(run: str) -> str:
    return key(run, "epoch")


def all_keys(run: str) -> str:
    return key(run, "**")


# --------------------------------------------------------------------------------------------
# Messages


class Message(BaseModel):
    # allow_inf_nan=False: a NaN or inf anywhere is a validation error, decided in pydantic-core
    # (no second walk over the payload in Python)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class SensorMsg(Message):
    """The plant's output y_i(t_k) as its sensor reads it, published by agent i (the "hardware"):
    the true output, plus the sensor noise v_ik when the scenario has ``sensor_noise``."""

    kind: Literal["sensor"] = "sensor"
    agent: int
    tick: int = Field(ge=0)
    t: float
    y: list[float]


class MeasuredMsg(Message):
    """y^c_i = y_i + φ_i y^a_i, republished by the adversary (SensorFDIModel)."""

    kind: Literal["measured"] = "measured"
    agent: int
    tick: int = Field(ge=0)
    t: float
    yc: list[float]
    attacked: bool = False


class EstimateMsg(Message):
    """ζ_i(t_k), the leader estimate agent i shares with its out-neighbours."""

    kind: Literal["estimate"] = "estimate"
    agent: int
    tick: int = Field(ge=0)
    t: float
    zeta: list[float]


class LeaderMsg(Message):
    """x_k(t_k) and y_k(t_k) of leader k."""

    kind: Literal["leader"] = "leader"
    leader: int
    tick: int = Field(ge=0)
    t: float
    x: list[float]
    y: list[float]


class LinkInput(Message):
    src: int
    weight: float
    state: list[float]
    leader: bool = False


class DeliveryMsg(Message):
    """What netem delivers to agent i for tick k: every in-neighbour's state on an active link."""

    kind: Literal["delivery"] = "delivery"
    agent: int
    tick: int = Field(ge=0)
    t: float
    topology: str
    inputs: list[LinkInput]


class TopologyMsg(Message):
    """netem's active topology and per-edge counters ("j->i": count)."""

    kind: Literal["topology"] = "topology"
    tick: int = Field(ge=0)
    t: float
    topology: str
    mode: Literal["schedule", "forced", "partition"] = "schedule"
    edges: list[list[float]]
    delivered: dict[str, int] = Field(default_factory=dict)
    dropped: dict[str, int] = Field(default_factory=dict)
    loss: dict[str, float] = Field(default_factory=dict)


class AttackMsg(Message):
    """The true injected y^a_i(t_k) (for evaluation only; agents never read it)."""

    kind: Literal["attack"] = "attack"
    agent: int
    tick: int = Field(ge=0)
    t: float
    ya: list[float]
    active: list[str] = Field(default_factory=list)


class TelemetryMsg(Message):
    """Agent i's evaluation record of tick k."""

    kind: Literal["telemetry"] = "telemetry"
    agent: int
    tick: int = Field(ge=0)
    t: float
    method: str
    y: list[float]
    yh: list[float]
    e: list[float] | None = Field(
        None,
        description="e_i at tick k, if the agent computes it: no built-in agent does (the dashboard and "
        "report compute it from y, ŷ and the leader's state); a device in an agent's place may, and the "
        "dashboard then shows its value",
    )
    zeta: list[float]
    zeta_error: float | None = Field(None, description="‖ζ_i − Σγ_k x_k‖ at tick k, if the agent computes it (as e)")
    xhat: list[float]
    ya_hat: list[float]
    eps_hat: list[float]
    u: list[float]
    topology: str = ""
    fallback: bool = False
    counters: dict[str, int] = Field(default_factory=dict)
    # the residual detector (a scenario with ``detector``; absent in older recordings): its
    # steps through tick k − 1 (tick k's innovation is tested in tick k's step, after this record)
    detector: str | None = Field(None, description="the detector's kind")
    statistic: float | None = Field(None, description="its statistic at tick k − 1 (none while unarmed)")
    alarm: bool | None = Field(None, description="tick k − 1 alarmed")
    threshold: float | None = Field(None, description="what the statistic is compared with")
    alarms: int | None = Field(None, ge=0, description="alarm ticks so far")
    alarm_ticks: list[int] | None = Field(None, description="the ticks that alarmed since the previous telemetry")


class StatusMsg(Message):
    """A process's periodic status line: tick, counters, latencies."""

    kind: Literal["status"] = "status"
    role: str
    ident: int = 0
    tick: int = 0
    t: float = 0.0
    counters: dict[str, int] = Field(default_factory=dict)
    stats: dict[str, float] = Field(default_factory=dict)
    protocol: int = Field(PROTOCOL_VERSION, description="the protocol version the process speaks")


class EpochMsg(Message):
    """The realtime run's timing, fixed once by ``phalanx up`` (or the compose router) when every
    process is alive, and broadcast every half second: tick k is due at ``epoch + k·dt``
    (:class:`phalanx.core.timing.RunTiming`). At ``--rate auto`` it carries the rate the swarm's
    lockstep probe led to, and what the probe sustained. Without ``rate_hz`` and ``dt`` (a compose
    router given no scenario and no rate) the processes tick at their own dt."""

    kind: Literal["epoch"] = "epoch"
    source: Literal["up", "router"] = Field("up", description="who fixed it: `phalanx up` or the compose router")
    epoch: float = Field(description="Unix seconds of tick 0")
    rate_hz: float | None = Field(None, gt=0, description="ticks per second of the run (1/dt)")
    dt: float | None = Field(None, gt=0, description="the run's step, s")
    probe_ticks_per_s: float | None = Field(None, gt=0, description="--rate auto: lockstep ticks/s the probe sustained")
    probe_ticks: int | None = Field(None, ge=0, description="--rate auto: the probe's length in ticks")
    protocol: int = Field(PROTOCOL_VERSION, description="the protocol version the sender speaks")

    @model_validator(mode="after")
    def _rate_is_one_over_dt(self) -> EpochMsg:
        if (self.rate_hz is None) != (self.dt is None):
            raise ValueError("rate_hz and dt come together (or neither: the processes' own dt)")
        if (
            self.rate_hz is not None
            and self.dt is not None
            and not math.isclose(self.rate_hz * self.dt, 1.0, rel_tol=1e-9)
        ):
            raise ValueError(f"rate_hz {self.rate_hz:g} is not 1/dt (dt = {self.dt:g} s)")
        return self


class PublishedMsg(Message):
    """A process's last word: how many messages it put on each key (this one included).

    Sent once, as the process stops; a recording's per-key counts are checked against these.
    """

    kind: Literal["published"] = "published"
    role: str
    ident: int = 0
    counts: dict[str, int] = Field(default_factory=dict)


FaultOp = Literal["kill", "pause", "resume", "restart", "died"]


class FaultMsg(Message):
    """A fault of a process, as ``phalanx up`` applied or saw it: injected by command (kill,
    pause, resume, restart; expiring after ``duration_s``) or a process that died by itself
    (``died``, with what the ``--on-failure`` policy did)."""

    kind: Literal["fault"] = "fault"
    id: str
    op: FaultOp
    target: str = Field(description="role/id, e.g. agent/3")
    t: float = Field(description="run time, s (wall seconds since start in lockstep)")
    state: Literal["applied", "expired", "restarted", "died", "refused"] = "applied"
    duration_s: float | None = None
    detail: str = ""


MESSAGE_TYPES: dict[str, type[Message]] = {
    m.model_fields["kind"].default: m
    for m in (
        SensorMsg,
        MeasuredMsg,
        EstimateMsg,
        LeaderMsg,
        DeliveryMsg,
        TopologyMsg,
        AttackMsg,
        TelemetryMsg,
        StatusMsg,
        EpochMsg,
        PublishedMsg,
        FaultMsg,
    )
}

CHANNEL_KINDS: dict[str, type[Message]] = {
    "sensor": SensorMsg,
    "measured": MeasuredMsg,
    "estimate": EstimateMsg,
    "leader": LeaderMsg,
    "net": DeliveryMsg,
    "telemetry": TelemetryMsg,
    "attack": AttackMsg,
    "netem": TopologyMsg,
    "status": StatusMsg,
    "epoch": EpochMsg,
    "published": PublishedMsg,
    "faults": FaultMsg,
}


class Key(BaseModel):
    """A key expression read back: ``phalanx/<run>/<kind>/<rest...>`` (the only place keys are
    parsed, as :func:`key` is the only place they are built)."""

    model_config = ConfigDict(frozen=True)

    run: str
    kind: str = ""
    rest: tuple[str, ...] = ()

    @property
    def who(self) -> tuple[str, str] | None:
        """(role, id) of ``alive/<role>/<id>``, ``status/...``, ``published/...``; None otherwise."""
        return (self.rest[0], self.rest[1]) if len(self.rest) >= 2 else None

    @property
    def index(self) -> str | None:
        """The last part of ``<kind>/<i>`` (an agent's or leader's id), None without one."""
        return self.rest[-1] if self.rest else None


def parse_key(keyexpr: Any) -> Key | None:
    """The parts of a Phalanx key (also a recording's topic); None for anything else."""
    parts = str(keyexpr).split("/")
    if len(parts) < 2 or parts[0] != ROOT or not parts[1]:
        return None
    return Key(run=parts[1], kind=parts[2] if len(parts) > 2 else "", rest=tuple(parts[3:]))


def model_for_key(keyexpr: str) -> type[Message] | None:
    """The message model of a data key (``phalanx/<run>/<kind>/...``), None for ctl/alive."""
    k = parse_key(keyexpr)
    return CHANNEL_KINDS.get(k.kind) if k is not None else None


def run_of_key(keyexpr: str) -> str | None:
    k = parse_key(keyexpr)
    return k.run if k is not None else None


def index_of_key(keyexpr: str) -> str:
    """The last part of ``phalanx/<run>/<kind>/<i>``, as :attr:`Key.index` without the model: the
    hot paths (netem, the adversary) check every message's key against its sender with it."""
    return str(keyexpr).rsplit("/", 1)[-1]


# --------------------------------------------------------------------------------------------
# Encoding


def jsonable(v: Any, *, inf_as_string: bool = False, flush_below: float = 0.0) -> Any:
    """Plain JSON values of numbers, arrays, lists, tuples and dicts: JSON has no NaN or inf, so
    they become null (or "inf"/"-inf" with ``inf_as_string``, as the design JSON keeps them);
    with ``flush_below``, smaller magnitudes become 0 (a chart's autorange fails on 1e-322).
    The one place that turns arrays into lists (the simulator's and the design's JSON, the
    dashboard's series)."""
    if isinstance(v, np.ndarray):
        if v.dtype.kind == "f" and flush_below > 0:
            v = np.where(np.abs(v) < flush_below, 0.0, v)
        return jsonable(v.tolist(), inf_as_string=inf_as_string)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isfinite(f):
            return 0.0 if abs(f) < flush_below else f
        return ("inf" if f > 0 else "-inf") if inf_as_string and not math.isnan(f) else None
    if isinstance(v, dict):
        return {str(k): jsonable(x, inf_as_string=inf_as_string, flush_below=flush_below) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x, inf_as_string=inf_as_string, flush_below=flush_below) for x in v]
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def encode(msg: Message) -> bytes:
    """Compact JSON bytes of a message (NaN/inf become null, which fails validation on receipt)."""
    return orjson.dumps(msg.model_dump(mode="python"), option=orjson.OPT_SERIALIZE_NUMPY)


_FIELDS: dict[type[Message], frozenset[str]] = {}


def encode_fields(model: type[Message], /, **fields: Any) -> bytes:
    """The JSON of a ``model`` message from its field values, without building the model.

    The hot-path encoder (a quarter of :func:`encode`'s cost): every field name is checked against
    the model's fields, so there is still one definition of each (a round-trip test decodes what
    every publisher sends). Values must already be JSON types (lists, not arrays).
    """
    names = _FIELDS.get(model)
    if names is None:
        names = _FIELDS[model] = frozenset(model.model_fields)
    if not fields.keys() <= names:
        raise TypeError(f"{model.__name__} has no field {sorted(fields.keys() - names)[0]!r}")
    kind = model.model_fields["kind"].default if "kind" in names else None
    obj = {"kind": kind, **fields} if kind is not None else fields
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


def stamp_problem(msg: Any, dt: float, latest_ok_t: float | None) -> str | None:
    """Why a well-formed message's stamp cannot be used, or None.

    Its ``t`` must be its ``tick`` times dt, and (when ``latest_ok_t`` is given) not later than
    that: a state, measurement or sensor time far in the future would otherwise be a source's
    "newest" for good and shadow every real one (netem, agents, the adversary's clock).
    """
    if abs(msg.t - msg.tick * dt) > 0.5 * dt:
        return f"stamped t = {msg.t:.6g} s but tick {msg.tick} (dt = {dt:g} s)"
    if latest_ok_t is not None and msg.t > latest_ok_t:
        return f"stamped t = {msg.t:.6g} s (tick {msg.tick}), far ahead of {latest_ok_t:.3f} s"
    return None


def protocol_problem(msg: StatusMsg | EpochMsg) -> str | None:
    """One line when a process speaks another protocol version than this one, else None."""
    if msg.protocol == PROTOCOL_VERSION:
        return None
    who = f"{msg.role}/{msg.ident}" if isinstance(msg, StatusMsg) else f"the epoch's sender ({msg.source})"
    return (
        f"{who} speaks protocol version {msg.protocol}; this swarm speaks version "
        f"{PROTOCOL_VERSION}: refused (docs/protocol.md)"
    )


def other_protocol(payload: bytes) -> str | None:
    """A message that failed to decode: one line when it says it speaks another protocol version
    (its fields may have changed with it), else None (it is merely malformed)."""
    try:
        obj = orjson.loads(payload)
    except orjson.JSONDecodeError:
        return None
    version = obj.get("protocol") if isinstance(obj, dict) else None
    if not isinstance(version, int) or version == PROTOCOL_VERSION:
        return None
    who = f"{obj.get('role')}/{obj.get('ident', 0)}" if "role" in obj else f"the {obj.get('kind', 'message')}'s sender"
    return f"{who} speaks protocol version {version}; this swarm speaks version {PROTOCOL_VERSION}: refused (docs/protocol.md)"


def error_line(err: Exception) -> str:
    """One line for a command that failed to validate: ``field.path: what is wrong``."""
    if isinstance(err, ValidationError):
        from phalanx.core.scenario import format_validation_error

        path, msg = format_validation_error(err)
        return f"{path}: {msg}" if path else msg
    return str(err)


class BadMessage(ValueError):
    """A received payload that is not a valid message of the expected kind."""


M = TypeVar("M", bound=Message)


def decode(payload: bytes | bytearray | memoryview, model: type[M]) -> M:
    """Parse and validate a payload in one pass (pydantic-core's JSON parser: about half the cost
    of orjson then model_validate then a finiteness walk); raises :class:`BadMessage` (never
    anything else): not JSON, not an object, a wrong field, NaN/inf/null where a number belongs."""
    data = bytes(payload)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise BadMessage(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        return model.model_validate_json(data)
    except ValidationError as err:
        e = err.errors()[0]
        if e["type"] == "json_invalid":
            raise BadMessage(f"not JSON: {e['msg']}") from None
        if e["type"] in ("model_type", "model_attributes_type") and not e["loc"]:
            raise BadMessage("not a JSON object") from None
        raise BadMessage(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}") from None


def json_schema(model: type[Message]) -> dict[str, Any]:
    """The JSON Schema of a message model (MCAP ``jsonschema`` channel schema)."""
    return model.model_json_schema()


# --------------------------------------------------------------------------------------------
# Control commands (queryables ctl/adversary and ctl/netem; the dashboard's REST calls map 1:1)


class AttackSpec(Message):
    """An attack started at run time: the scenario's signal kinds on a set of agents."""

    agents: list[int] = Field(min_length=1, max_length=4096, description="follower ids")
    signal: dict[str, Any] = Field(description="an attack signal as in the scenario, e.g. {kind: ramp, slope: [..]}")
    start_s: float | None = Field(None, ge=0, description="run time to start; null = now")
    duration_s: float | None = Field(None, gt=0, description="reverts by itself after this long")


class AdversaryCommand(Message):
    """op: start (attack), stop (id), clear, list."""

    op: Literal["start", "stop", "clear", "list"]
    attack: AttackSpec | None = None
    id: str | None = None


Edges = Literal["all"] | list[Annotated[list[int], Field(min_length=2, max_length=2)]]
"""'all' links or a list of [from, to] edges."""


class LinkLoss(Message):
    """Drop (and delay) states on links: the fields of netem's ``loss`` command, also the body of
    the dashboard's POST /api/network ``loss`` (one definition)."""

    edges: Edges | None = Field(None, description="'all' or a list of [from, to] edges")
    p: float | None = Field(None, ge=0, le=1, description="drop probability (bernoulli) or of the bad state (gilbert)")
    model: Literal["bernoulli", "gilbert"] = "bernoulli"
    p_good_bad: float | None = Field(None, ge=0, le=1)
    p_bad_good: float | None = Field(None, ge=0, le=1)
    delay_ms: float | None = Field(None, ge=0)
    jitter_ms: float | None = Field(None, ge=0)


class NetemCommand(LinkLoss):
    """op: topology (name), resume, partition (groups), loss (edges, p, model...), heal, state."""

    op: Literal["topology", "resume", "partition", "loss", "heal", "state"]
    name: str | None = None
    groups: list[list[int]] | None = None


class ReplayCommand(Message):
    """A command for ``phalanx replay``'s queryable ``ctl/replay`` (and the dashboard's POST /api/replay)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    op: Literal["pause", "resume", "step", "seek", "speed", "status"]
    t: float | None = Field(None, ge=0, description="seek: seconds from the recording start")
    n: int | None = Field(None, ge=1, description="step: number of messages (default 1)")
    speed: float | None = Field(
        None,
        gt=0,
        description="speed: the playback speed factor, as --speed (1: the recorded pace; >= 1e9: as fast as possible)",
    )

    @model_validator(mode="after")
    def _args(self) -> ReplayCommand:
        if self.op == "seek" and self.t is None:
            raise ValueError("t: required for op 'seek'")
        if self.op == "speed" and self.speed is None:
            raise ValueError("speed: required for op 'speed'")
        for name, op in (("t", "seek"), ("n", "step"), ("speed", "speed")):
            if getattr(self, name) is not None and self.op != op:
                raise ValueError(f"{name}: only for op '{op}', not '{self.op}'")
        return self


REPLAY_OPS: tuple[str, ...] = tuple(ReplayCommand.model_fields["op"].annotation.__args__)  # type: ignore[union-attr]


class FaultCommand(Message):
    """A command for ``phalanx up``'s queryable ``ctl/up`` (and the dashboard's POST /api/faults):
    kill, pause (SIGSTOP) or resume (SIGCONT) or restart a process of the run, optionally undone
    after ``duration_s`` (a kill restarts it, a pause resumes it); ``list`` the faults so far."""

    op: Literal["kill", "pause", "resume", "restart", "list"]
    target: str | None = Field(None, pattern=r"^[a-z]+/[0-9]+$", description="role/id of a process of the run")
    duration_s: float | None = Field(None, gt=0, description="undo after this long (kill: restart; pause: resume)")

    @model_validator(mode="after")
    def _args(self) -> FaultCommand:
        if self.op != "list" and self.target is None:
            raise ValueError(f"target: required for op '{self.op}'")
        if self.op == "list" and self.target is not None:
            raise ValueError("target: not for op 'list'")
        if self.duration_s is not None and self.op not in ("kill", "pause"):
            raise ValueError(f"duration_s: only for kill and pause, not '{self.op}'")
        return self


class CommandReply(Message):
    ok: bool
    error: str | None = None
    data: dict[str, Any] = Field(default_factory=dict)
