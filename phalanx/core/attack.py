"""An attack as a component: what the adversary injects into one agent's sensor, declared once.

y^c_i = y_i + y^a_i (SensorFDIModel). A scenario names an attack by its ``kind`` and gives its
parameters beside it, ``attacks[n].signal = {kind: <installed name or module:Class>, ...params}``;
the REST body of ``POST /api/attacks`` and the adversary's ``start`` command take the same mapping
and validate it through the same component. There are two sorts:

- a **signal** (:class:`Signal`) is y^a as a vectorised pure function of τ, the time since the
  attack's start: ``value(τ)`` maps an array of τ of any shape to ``τ.shape + (p,)``. It may also
  declare the linear exosystem that generates it at the ticks (:meth:`AttackComponent.exosystem`:
  g(t_{k+1}) = Φ g(t_k), y^a(t_k) = R g(t_k)); then the event-jumping steppers of
  ``phalanx simulate`` cover it (it becomes part of the swarm's one-tick map), else the simulator
  steps it tick by tick;
- a **strategy** (:class:`Strategy`) may read the live sensor stream (``reads_sensor = True``:
  ``inject(τ, y)`` gives y^a from the agent's true y at the tick; the replay attack is one,
  y^a = y_recorded − y) and may need to know the run it attacks.

Whatever a component needs from the run comes through one step, :meth:`AttackComponent.prepare`,
called once before the run with an :class:`AttackContext` — the attacked agent, the output size,
the run's dt, the method in force, the design, the recording loader — in ``phalanx simulate`` (and
sweeps) and in the adversary process alike, so both inject the same numbers. The built-in
``worst-case`` strategy reads the design's attack response there.

To write one: derive :class:`Signal` or :class:`Strategy`, set ``name`` and ``summary``, give a
pydantic ``Params`` model deriving :class:`AttackParams` (vectors of length p typed
:data:`OutputVector`: their length and finiteness are checked against the scenario's p with the
field path in the message; a file named relative to the scenario file typed :data:`ScenarioFile`),
and implement ``value`` (a signal) or ``inject`` (a strategy that reads the sensor). Register it as
an entry point in the group ``phalanx.attacks`` (or name it ``module:Class`` in a scenario). The
built-ins (:mod:`phalanx.core.attack_kinds`) are written exactly so.

This module validates and describes; :mod:`phalanx.core.attacks` runs attacks over time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, ClassVar, Union, get_args, get_origin

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    SerializeAsAny,
    ValidationError,
    ValidationInfo,
    WithJsonSchema,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from phalanx.core.components import ComponentError, available, load, names
from phalanx.core.errors import ScenarioError

# loader(file, source_agent, offset_s, loop) -> series, with series(τ) -> y_recorded (p,) and .p
ReplayLoader = Callable[[str, int, float, bool], Any]


# --------------------------------------------------------------------------------------------
# Parameters


class AttackParams(BaseModel):
    """The base of every attack's parameter model: ``kind`` and nothing else; strict."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: str = Field(description="the attack: an installed name (`phalanx components attacks`) or module:Class")


class _OutputVector:
    """Marks a parameter as a vector of the output size p (one entry per sensor output)."""

    def __repr__(self) -> str:
        return "OutputVector"


class _OutputVectors:
    """Marks a parameter as a non-empty list of vectors of the output size p."""

    def __repr__(self) -> str:
        return "OutputVectors"


class _ScenarioFile:
    """Marks a parameter as a file path, relative to the scenario file it is written in."""

    def __repr__(self) -> str:
        return "ScenarioFile"


OutputVector = Annotated[list[float], _OutputVector()]
OutputVectors = Annotated[list[list[float]], _OutputVectors()]
ScenarioFile = Annotated[str, _ScenarioFile()]


def _marked(annotation: Any, metadata: list[Any], marker: type) -> bool:
    if any(isinstance(m, marker) for m in metadata):
        return True
    stack = [annotation]
    while stack:
        a = stack.pop()
        if get_origin(a) is Annotated:
            if any(isinstance(m, marker) for m in a.__metadata__):
                return True
            stack.append(get_args(a)[0])
        else:
            stack.extend(get_args(a))
    return False


def _fields_marked(model: type[BaseModel], marker: type) -> list[str]:
    return [n for n, f in model.model_fields.items() if _marked(f.annotation, list(f.metadata), marker)]


# --------------------------------------------------------------------------------------------
# What a component is given, and what it may declare


@dataclass(frozen=True)
class Exosystem:
    """The linear system that generates an attack signal exactly at the ticks:
    g(t_{k+1}) = Φ g(t_k), y^a(t_k) = R g(t_k), with ``g0`` = g at the τ asked for."""

    Phi: np.ndarray
    R: np.ndarray
    g0: np.ndarray


@dataclass(frozen=True)
class AttackContext:
    """What the run is, for :meth:`AttackComponent.prepare` (given once, before the run).

    ``design`` is a :class:`phalanx.core.gains.Design` or a zero-argument callable that returns one
    (a process loads it only when a component asks: :meth:`need_design`); ``loader`` reads a
    recording (``phalanx.core.mcapio.recorded_sensor_series``); ``field`` is the scenario field
    (or ``attack.signal`` for a command) that errors name.
    """

    agent: int = 0
    p: int = 0
    dt: float | None = None
    method: str | None = None
    design: Any = None
    loader: ReplayLoader | None = None
    field: str = "attack.signal"
    seed: int = 0

    def need_design(self, who: str) -> Any:
        """The design, or a ScenarioError naming the field when this run has none."""
        d = self.design
        if callable(d):
            d = d()
        if d is None:
            raise ScenarioError(self.field, f"{who} needs the design, and this run has none")
        return d

    def need_dt(self, who: str) -> float:
        if self.dt is None or not (self.dt > 0):
            raise ScenarioError(self.field, f"{who} needs the run's dt, and none was given")
        return float(self.dt)

    def need_method(self, who: str) -> str:
        if not self.method:
            raise ScenarioError(self.field, f"{who} needs the method in force, and none was given")
        return self.method


class AttackComponent:
    """An attack component: subclass :class:`Signal` or :class:`Strategy` (see the module docstring).

    Class attributes
    ----------------
    name
        The name it is registered under (``kind`` in a scenario).
    summary
        One line for ``phalanx components`` and the docs.
    Params
        Its pydantic parameter model (derives :class:`AttackParams`).
    reads_sensor
        True when y^a depends on the live sensor y (then :meth:`inject` gives it, tick by tick).
    in_form
        Offered by the dashboard's attack form (False for one that needs a file, or does nothing).
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Params: ClassVar[type[AttackParams]] = AttackParams
    reads_sensor: ClassVar[bool] = False
    in_form: ClassVar[bool] = True

    def __init__(self, params: AttackParams, p: int):
        self.params = params
        self.p = int(p)

    # ---- what a component declares ----------------------------------------------------------
    def check(self) -> None:
        """Checks of its own beyond the vector lengths (raise ScenarioError(field, message) with
        the field relative to the signal, e.g. ``ScenarioError("max_rate", "must be >= 0")``)."""

    def prepare(self, ctx: AttackContext) -> None:
        """Once before the run: read what it needs from the run (nothing by default)."""

    def value(self, tau: np.ndarray) -> np.ndarray:
        """y^a at the times τ since the start (any shape): ``τ.shape + (p,)``."""
        return np.zeros(np.shape(tau) + (self.p,))

    def inject(self, tau: float, y: np.ndarray) -> np.ndarray:
        """y^a at τ given the agent's true y at that tick, (p,) (a component that reads the sensor)."""
        out: np.ndarray = self.value(np.asarray(tau, float))
        return out

    def exosystem(self, dt: float, tau0: float) -> Exosystem | None:
        """Its generator at the ticks of length dt, g0 taken at τ = tau0 (negative when the attack
        starts after the run does), or None when no linear exosystem generates it."""
        return None

    def describe(self) -> dict[str, Any]:
        """What :meth:`prepare` resolved, for listings (the worst frequency of ``worst-case``)."""
        return {}


class Signal(AttackComponent):
    """y^a is a function of τ alone: implement :meth:`value` (and :meth:`exosystem` if linear)."""


class Strategy(AttackComponent):
    """y^a may read the live sensor (``reads_sensor = True``: implement :meth:`inject`) and what
    the run is (:meth:`prepare`)."""


# --------------------------------------------------------------------------------------------
# Finding a component by kind


def kinds() -> list[str]:
    """The installed attack names: the built-ins first, then a user's packages'."""
    return names("attacks")


def _norm(name: str) -> str:
    return name.strip().lower().replace(" ", "_").replace("-", "_")


def canonical(ref: str) -> str | None:
    """The installed name ``ref`` means (``random walk``, ``random-walk`` and ``random_walk`` are
    one name; so are ``worst-case`` and ``worst_case``), ``ref`` itself for ``module:Class``, or
    None when nothing installed has that name."""
    if ":" in ref:
        return ref
    entries = available("attacks")
    if ref in entries:
        return ref
    hits = [n for n in entries if _norm(n) == _norm(ref)]
    return hits[0] if len(hits) == 1 else None


def attack_class(ref: str, *, field: str = "attack.signal.kind", source: str | None = None) -> type[AttackComponent]:
    """The component class an installed name or ``module:Class`` names (:class:`ComponentError`)."""
    cls: type[AttackComponent] = load(
        "attacks", canonical(ref) or ref, field=field, base=AttackComponent, source=source
    )
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, AttackParams)):
        raise ComponentError(field, f"attack '{ref}': its Params must derive phalanx.core.attack.AttackParams", source)
    return cls


def _known() -> str:
    return ", ".join(kinds()) or "none installed"


def _error(loc: tuple[str | int, ...], message: str, value: Any) -> ValidationError:
    return ValidationError.from_exception_data(
        "attack signal",
        [
            InitErrorDetails(
                type=PydanticCustomError("attack_signal", "{message}", {"message": message}), loc=loc, input=value
            )
        ],
    )


def _is_int(annotation: Any) -> bool:
    return annotation is int or (get_origin(annotation) in (Union, UnionType) and int in get_args(annotation))


def strict_json(model: type[BaseModel], data: dict[str, Any]) -> BaseModel:
    """``model`` from JSON data as JSON Schema reads it: strict types (true is no number, 0 no
    boolean) but a whole number written 3.0 is an integer. For what comes over the network."""
    fixed = dict(data)
    for name, f in model.model_fields.items():
        v = fixed.get(name)
        if isinstance(v, float) and v.is_integer() and _is_int(f.annotation):
            fixed[name] = int(v)
    return model.model_validate(fixed, strict=True)


def resolve_signal(
    data: Any, *, allow_modules: bool = True, base_dir: str | None = None, strict: bool = False
) -> AttackParams:
    """Validate ``{kind, ...params}`` with the component ``kind`` names: its ``Params`` instance,
    ``kind`` set to the installed name. Raises a pydantic ValidationError located at the field
    (``kind``, ``slope``, ...): unknown kind, a module that fails to import, bad parameters.

    ``allow_modules`` False refuses ``module:Class`` (a command from the network names installed
    components only: importing a module by a request's say-so is not the adversary's to do);
    ``base_dir`` makes a relative :data:`ScenarioFile` parameter relative to it."""
    if isinstance(data, AttackParams):
        return data
    if not isinstance(data, dict):
        raise _error((), f"expected a mapping with a 'kind' (kinds: {_known()}; or module:Class)", data)
    ref = data.get("kind")
    if ref is None:
        raise _error(("kind",), f"field required (kinds: {_known()}; or module:Class)", data)
    if not isinstance(ref, str):
        raise _error(("kind",), f"must be a string (kinds: {_known()}; or module:Class)", ref)
    name = canonical(ref)
    if name is None:
        raise _error(("kind",), f"unknown kind {ref!r} (kinds: {_known()}; or module:Class)", ref)
    if ":" in name and not allow_modules:
        raise _error(
            ("kind",),
            f"{ref!r}: a module:Class attack is named in a scenario, not started by command (kinds: {_known()})",
            ref,
        )
    try:
        cls = attack_class(name, field="kind")
    except ComponentError as err:
        raise _error(("kind",), err.message, ref) from None
    payload = {**data, "kind": name}
    params = strict_json(cls.Params, payload) if strict else cls.Params.model_validate(payload)
    assert isinstance(params, AttackParams)
    if base_dir is not None:
        update = {}
        for f in _fields_marked(cls.Params, _ScenarioFile):
            v = getattr(params, f)
            if isinstance(v, str) and v and not Path(v).is_absolute():
                update[f] = str(Path(base_dir) / v)
        if update:
            params = params.model_copy(update=update)
    return params


def _validate(data: Any, info: ValidationInfo) -> AttackParams:
    ctx = info.context if isinstance(info.context, dict) else {}
    base = ctx.get("scenario_dir")
    return resolve_signal(data, base_dir=str(base) if base is not None else None)


def _validate_remote(data: Any) -> AttackParams:
    # a command from the network: installed attacks only, its JSON typed as its schema says
    return resolve_signal(data, allow_modules=False, strict=True)


_SIGNAL_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": ["kind"],
    "properties": {"kind": {"type": "string", "description": AttackParams.model_fields["kind"].description}},
    "description": "an attack: {kind: <an installed attack or module:Class>, ...its parameters} (see `phalanx components attacks`)",
}

# the scenario's ``attacks[n].signal``: validated by the component its ``kind`` names
AttackSignal = Annotated[
    SerializeAsAny[AttackParams], BeforeValidator(_validate), WithJsonSchema(_SIGNAL_SCHEMA, mode="validation")
]
# the same for a command from the network (REST, ctl/adversary): installed components only
RemoteAttackSignal = Annotated[
    SerializeAsAny[AttackParams], BeforeValidator(_validate_remote), WithJsonSchema(_SIGNAL_SCHEMA, mode="validation")
]


# --------------------------------------------------------------------------------------------
# Checks against the scenario's output size, and a ready component


def _vector(path: str, value: Any, n: int) -> None:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(path, "rows of different lengths (not a vector)") from None
    if a.ndim != 1:
        raise ScenarioError(path, f"expected a vector, got {a.ndim}-d data")
    if not np.all(np.isfinite(a)):
        raise ScenarioError(path, "contains NaN or inf")
    if a.size != n:
        raise ScenarioError(path, f"expected length {n}, got {a.size}")


def component(params: AttackParams, p: int, *, field: str = "attack.signal") -> AttackComponent:
    """The component for validated ``params`` at output size p, its vectors and its own checks
    done (a ScenarioError naming ``field.<parameter>`` otherwise); not yet prepared."""
    cls = attack_class(params.kind, field=f"{field}.kind")
    for name in _fields_marked(cls.Params, _OutputVector):
        v = getattr(params, name, None)
        if v is not None:
            _vector(f"{field}.{name}", v, p)
    for name in _fields_marked(cls.Params, _OutputVectors):
        vs = getattr(params, name, None)
        if vs is None:
            continue
        if not vs:
            raise ScenarioError(f"{field}.{name}", "is empty")
        for k, v in enumerate(vs):
            _vector(f"{field}.{name}[{k}]", v, p)
    comp = cls(params, p)
    try:
        comp.check()
    except ScenarioError as err:
        raise ScenarioError(f"{field}.{err.path}" if err.path else field, err.message) from None
    return comp


def check_signal(path: str, params: Any, p: int) -> None:
    """Check an attack's parameters against the output size p (field paths under ``path``)."""
    component(params, p, field=path)


def prepared(params: AttackParams, ctx: AttackContext) -> AttackComponent:
    """The component for ``params``, checked and prepared for the run ``ctx`` describes."""
    comp = component(params, ctx.p, field=ctx.field)
    comp.prepare(ctx)
    return comp


def with_field(ctx: AttackContext, *, agent: int, field: str) -> AttackContext:
    """``ctx`` for one attack: its agent and the field its errors name."""
    return replace(ctx, agent=agent, field=field)


def exosystem_of(comp: AttackComponent, dt: float, tau0: float, field: str) -> Exosystem | None:
    """The component's exosystem with its shapes checked (a ComponentError naming ``field``)."""
    ex = comp.exosystem(dt, tau0)
    if ex is None:
        return None
    Phi, R, g0 = (np.asarray(a, float) for a in (ex.Phi, ex.R, ex.g0))
    k = g0.size
    for what, arr, shape in (("Phi", Phi, (k, k)), ("R", R, (comp.p, k)), ("g0", g0, (k,))):
        if arr.shape != shape:
            got = "x".join(map(str, arr.shape)) or "a scalar"
            raise ComponentError(
                field, f"attack '{comp.params.kind}': exosystem {what} is {got}, expected {'x'.join(map(str, shape))}"
            )
        if not np.all(np.isfinite(arr)):
            raise ComponentError(field, f"attack '{comp.params.kind}': exosystem {what} has NaN or inf")
    return Exosystem(Phi, R, g0)


# --------------------------------------------------------------------------------------------
# Schema and listings


def signal_schema_rules(defs: dict[str, Any], attacks: list[str] | None = None) -> list[dict[str, Any]]:
    """JSON Schema ``if``/``then`` rules, one per attack: the signal must follow the ``Params`` of
    the ``kind`` it names (their sub-models go into ``defs``). ``attacks``: the installed ones by
    default."""
    rules = []
    for name in kinds() if attacks is None else attacks:
        cls = attack_class(name)
        ps = cls.Params.model_json_schema(ref_template="#/$defs/{model}")
        for k, v in ps.pop("$defs", {}).items():
            defs.setdefault(k, v)
        ps.setdefault("description", cls.summary or f"the parameters of attack '{name}'")
        ps.pop("title", None)
        ps.setdefault("properties", {})["kind"] = {"const": name}
        rules.append({"if": {"properties": {"kind": {"const": name}}, "required": ["kind"]}, "then": ps})
    return rules


def form_fields(name: str, p: int | None = None) -> list[tuple[str, str, str]]:
    """The dashboard form's inputs of attack ``name``, from its parameter model: (parameter, type,
    initial text) with type ``vector``, ``vectors`` (vectors separated by ``|``), ``number``,
    ``integer``, ``boolean`` or ``text``; the initial text is the field's first example (its
    vectors cut or padded to length ``p``), else its default."""
    cls = attack_class(name)
    out = []
    vec, vecs = set(_fields_marked(cls.Params, _OutputVector)), set(_fields_marked(cls.Params, _OutputVectors))
    for n, f in cls.Params.model_fields.items():
        if n == "kind":
            continue
        if n in vec:
            t = "vector"
        elif n in vecs:
            t = "vectors"
        elif f.annotation in (bool, bool | None):
            t = "boolean"
        elif f.annotation in (int, int | None):
            t = "integer"
        elif f.annotation in (float, float | None):
            t = "number"
        else:
            t = "text"
        v = f.examples[0] if f.examples else (None if f.is_required() else f.default)
        if p and v and t == "vector":
            v = _resized(v, p)
        elif p and v and t == "vectors":
            v = [_resized(x, p) for x in v]
        out.append((n, t, _form_text(v)))
    return out


def _resized(v: list[Any], p: int) -> list[Any]:
    return (list(v) + [v[-1]] * p)[:p] if v else v


def _form_text(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, list):
        if v and isinstance(v[0], list):
            return " | ".join(_form_text(x) for x in v)
        return ", ".join(_form_text(x) for x in v)
    return str(v)
