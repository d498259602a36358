"""A controller as a component: what one follower computes, declared once and run everywhere.

A method says, per follower, what its local state is and how it moves, as continuous-time blocks
(Drake's ``LeafSystem`` declares its state and ports the same way)::

    z = [named blocks ...]   — must hold "x" (the plant, n), "zeta" (the leader estimate, r) and "h"
                               (the formation generator, n_h); the rest is the method's
    ż = F z + J ỹ_k + E s − d Dz z_k (+ g(t, z, ỹ_k) for a nonlinear method)
    ỹ_k = y^c(t_k) − Y z(t_k)        (the innovation, formed at the tick and held)
    y = Cy z,  y_h = Ch z,  u = Ku z (the read-outs), and named read-outs such as "xhat", "ya_hat"

with s the neighbour sum Σ a_ij ζ_j + Σ a_ik x_k and d the in-degree of the links delivered at the
tick. From that declaration alone Phalanx runs it everywhere: the exact zero-order hold and the
event/block steppers of ``phalanx simulate`` (:mod:`phalanx.core.dynamics`), the sampled-data
certificate and the attack frequency response (:mod:`phalanx.core.sampled`,
:mod:`phalanx.core.frequency`; a nonlinear method without a linear part is reported "nonlinear:
not certified"), sweeps, the lockstep and realtime agent processes, telemetry, dashboard,
Foxglove and the recorder.

To write one: derive :class:`Method`, set ``name``, optionally a pydantic ``Params`` model (read
from the scenario's ``controller.params``) and a ``design`` step (may use cvxpy; it runs once, in
``phalanx design`` / ``up``, never in the step), and build the blocks with :class:`LoopBuilder` in
``local_model``. Register it as an entry point in the group ``phalanx.methods`` (or name it
``module:Class`` in the scenario). The four built-ins (:mod:`phalanx.core.methods`) are written
exactly so.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from phalanx.core.components import ComponentError, load
from phalanx.core.gains import AgentDesign, Design
from phalanx.core.scenario import Follower, Scenario, format_validation_error

REQUIRED_BLOCKS: tuple[str, ...] = ("x", "zeta", "h")
# blocks fed from outside the agent's own loop (the network and the formation reference): the
# certificate's error loop of an agent is its local loop with these held at zero
REFERENCE_BLOCKS: tuple[str, ...] = ("zeta", "h")


class NoParams(BaseModel):
    """A method without parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class AgentSystem:
    """What a method builds one follower's loop on.

    ``agent`` is the scenario's common design for that follower (plant A, B, C; formation Ah, Ch;
    the regulator's X, U and the formation law's K1, K2, K3; the built-in observer gains), the
    scenario's ``follower`` entry gives the initial states; the leader estimator's A0, C0, K0 are
    the swarm's. ``gains`` are what the method's own :meth:`Method.design` returned for it.
    """

    agent: AgentDesign
    follower: Follower
    A0: np.ndarray
    C0: np.ndarray
    K0: np.ndarray
    params: BaseModel
    gains: Mapping[str, np.ndarray] = field(default_factory=dict)
    method: str = ""  # the method as the scenario names it (for errors)
    source: str | None = None  # the scenario's file or preset (for errors)

    @property
    def id(self) -> int:
        return self.agent.id

    @property
    def n(self) -> int:
        return self.agent.n

    @property
    def p(self) -> int:
        return self.agent.p

    @property
    def m(self) -> int:
        return self.agent.m

    @property
    def r(self) -> int:
        return int(self.A0.shape[0])

    @property
    def nh(self) -> int:
        return self.agent.nh


@dataclass(frozen=True)
class LocalModel:
    """One follower's local loop under a method, unpadded (see the module docstring)."""

    blocks: tuple[tuple[str, int], ...]
    F: np.ndarray
    J: np.ndarray
    E: np.ndarray
    Dz: np.ndarray
    Y: np.ndarray
    Cy: np.ndarray
    Ch: np.ndarray
    Ku: np.ndarray
    z0: np.ndarray
    readouts: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def nz(self) -> int:
        return int(sum(s for _, s in self.blocks))

    def slice(self, name: str) -> slice:
        k = 0
        for b, s in self.blocks:
            if b == name:
                return slice(k, k + s)
            k += s
        raise KeyError(name)

    def own(self) -> np.ndarray:
        """Indices of the states of the agent's own loop (all but the reference blocks)."""
        keep = np.ones(self.nz, bool)
        for b in REFERENCE_BLOCKS:
            keep[self.slice(b)] = False
        return np.flatnonzero(keep)


class LoopBuilder:
    """Builds a :class:`LocalModel` from named blocks: the matrices start at zero and are filled
    by block name (``b.F["xhat", "zeta"] = B @ K2``), with helpers for the parts most methods share:
    the plant driven by u, the leader estimator and the formation generator."""

    def __init__(self, sys: AgentSystem, blocks: Sequence[tuple[str, int]]):
        self.sys = sys
        self.blocks = tuple((str(b), int(s)) for b, s in blocks)
        names = [b for b, _ in self.blocks]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate block names in {names}")
        self._sl: dict[str, slice] = {}
        k = 0
        for b, s in self.blocks:
            self._sl[b] = slice(k, k + s)
            k += s
        nz, p, r, m = k, sys.p, sys.r, sys.m
        self.nz = nz
        self.F = _Blocked(np.zeros((nz, nz)), self._sl, self._sl)
        self.J = _Blocked(np.zeros((nz, p)), self._sl, None)
        self.E = _Blocked(np.zeros((nz, r)), self._sl, None)
        self.Dz = _Blocked(np.zeros((nz, nz)), self._sl, self._sl)
        self.Y = _Blocked(np.zeros((p, nz)), None, self._sl)
        self.Cy = _Blocked(np.zeros((p, nz)), None, self._sl)
        self.Ch = _Blocked(np.zeros((p, nz)), None, self._sl)
        self.Ku = _Blocked(np.zeros((m, nz)), None, self._sl)
        self.z0 = np.zeros(nz)
        self._readouts: dict[str, np.ndarray] = {}

    def slice(self, name: str) -> slice:
        return self._sl[name]

    # ---- the shared parts -------------------------------------------------------------------
    def plant(self, u: Mapping[str, np.ndarray]) -> None:
        """ẋ = A x + B u with u = Σ_block U_block z_block (evaluated continuously inside the step),
        y = C x, and u's read-out."""
        a = self.sys.agent
        self.F["x", "x"] += a.A
        for blk, gain in u.items():
            self.Ku[:, blk] += gain
        self.F.rows("x")[:] += a.B @ self.Ku.array
        self.Cy[:, "x"] += a.C

    def leader_estimator(self) -> None:
        """ζ̇ = A0 ζ − K0 C0 (d ζ − s) (the paper's DistributedLeaderEstimator)."""
        KC = self.sys.K0 @ self.sys.C0
        self.F["zeta", "zeta"] += self.sys.A0
        self.E.rows("zeta")[:] += KC
        self.Dz["zeta", "zeta"] += KC

    def formation(self) -> None:
        """ḣ = A_h h, y_h = C_h h."""
        self.F["h", "h"] += self.sys.agent.Ah
        self.Ch[:, "h"] += self.sys.agent.Ch

    def readout(self, name: str, block: str, size: int | None = None) -> None:
        """A named read-out: the first ``size`` entries of ``block`` (all of it by default)."""
        s = self._sl[block]
        k = (s.stop - s.start) if size is None else size
        R = np.zeros((k, self.nz))
        R[:, s.start : s.start + k] = np.eye(k)
        self._readouts[name] = R

    def initial(self, block: str, value: Any) -> None:
        """The block's initial value (left at zero when ``value`` is None)."""
        if value is None:
            return
        v = np.asarray(value, float).ravel()
        s = self._sl[block]
        self.z0[s.start : s.start + v.size] = v

    def build(self) -> LocalModel:
        return LocalModel(
            self.blocks,
            self.F.array,
            self.J.array,
            self.E.array,
            self.Dz.array,
            self.Y.array,
            self.Cy.array,
            self.Ch.array,
            self.Ku.array,
            self.z0,
            dict(self._readouts),
        )


class _Blocked:
    """A matrix indexed by block names (rows and/or columns), or by plain indices."""

    def __init__(self, array: np.ndarray, rows: dict[str, slice] | None, cols: dict[str, slice] | None):
        self.array = array
        self._rows, self._cols = rows, cols

    def _key(self, key: Any) -> Any:
        if not isinstance(key, tuple):
            key = (key,)
        rows, cols = self._rows, self._cols
        r = key[0]
        if rows is not None and isinstance(r, str):
            r = rows[r]
        if len(key) == 1:
            return (r,)
        c = key[1]
        if cols is not None and isinstance(c, str):
            c = cols[c]
        return (r, c, *key[2:])

    def rows(self, name: str) -> np.ndarray:
        assert self._rows is not None
        return self.array[self._rows[name]]

    def __getitem__(self, key: Any) -> np.ndarray:
        v: np.ndarray = self.array[self._key(key)]
        return v

    def __setitem__(self, key: Any, value: Any) -> None:
        self.array[self._key(key)] = value


NonlinearTerm = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Batch:
    """What a nonlinear term is built for: the followers of one batch under one method, padded
    to common block sizes (``slices`` of the padded local state), with their systems."""

    systems: tuple[AgentSystem, ...]
    slices: Mapping[str, slice]
    nz: int


@dataclass(frozen=True)
class SampledLimits:
    """What a method adds to the sampled certificate of its (linear part's) loop: whether its
    continuous-time loop is certified, a largest step of its own (``max_dt``, with what limits it),
    and whether it is certified at the step asked; see the paper's method."""

    continuous_stable: bool
    max_dt: float
    limited_by: str
    certified: bool
    note: str = ""


class Method:
    """A controller component. Subclass it; see the module docstring.

    Class attributes
    ----------------
    name
        The name it is registered under (``controller.method`` in a scenario).
    summary
        One line for ``phalanx components`` and the docs.
    Params
        A pydantic model of its parameters, validated from ``controller.params``.
    linear
        False when it has a nonlinear term g (then :meth:`nonlinear` must return it).
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = NoParams
    linear: ClassVar[bool] = True

    # ---- what a method declares -------------------------------------------------------------
    def params(self, sc: Scenario, *, own: bool = True) -> BaseModel:
        """Its parameters for a scenario: ``controller.params`` validated by :attr:`Params` when it
        is the scenario's own method (``own``), else its defaults (a method a run is compared with)."""
        try:
            return self.Params.model_validate(sc.controller.params if own else {})
        except ValidationError as err:
            path, msg = format_validation_error(err)
            raise ComponentError(f"controller.params.{path}" if path else "controller.params", msg) from None

    def design(self, sys: AgentSystem) -> Mapping[str, np.ndarray]:
        """Its own gains for one follower (``sys.gains`` is empty here); none by default."""
        return {}

    def local_model(self, sys: AgentSystem) -> LocalModel:
        """The follower's blocks (build them with :class:`LoopBuilder`)."""
        raise NotImplementedError(f"method '{self.name}' declares no local_model")

    def nonlinear(self, batch: Batch) -> NonlinearTerm | None:
        """g(t, z, ỹ) over a padded batch, (G, nz) from t, (G, nz) and (G, p); None when linear."""
        return None

    def linear_part(self, sys: AgentSystem) -> LocalModel | None:
        """A nonlinear method's linear part, which the sampled certificate judges (None: it is
        reported "nonlinear: not certified"). A linear method's own model by default."""
        return self.local_model(sys) if self.linear else None

    def response_model(self, sys: AgentSystem) -> LocalModel | None:
        """The loop the attack frequency response is computed on (a linearisation for a
        nonlinear method); the linear part by default."""
        return self.linear_part(sys)

    def sampled_limits(self, systems: Sequence[AgentSystem], dt: float, horizon_s: float) -> SampledLimits | None:
        """Limits of its own on the sampled certificate at dt (None: its loop's alone decide)."""
        return None


def method_class(ref: str, *, field: str = "controller.method", source: str | None = None) -> type[Method]:
    """The method class an installed name or ``module:Class`` names (:class:`ComponentError`)."""
    cls: type[Method] = load("methods", ref, field=field, base=Method, source=source)
    return cls


def get_method(ref: str, *, field: str = "controller.method", source: str | None = None) -> Method:
    """An instance of the method ``ref`` names."""
    return method_class(ref, field=field, source=source)()


def check_model(model: LocalModel, sys: AgentSystem) -> None:
    """Every block present and every matrix of the right shape and finite, or a ComponentError
    naming ``controller.method``, the method and the agent."""

    def fail(msg: str) -> ComponentError:
        return ComponentError("controller.method", f"method '{sys.method}', agent {sys.id}: {msg}", sys.source)

    names = [b for b, _ in model.blocks]
    for b in REQUIRED_BLOCKS:
        if b not in names:
            raise fail(f"no block '{b}' (blocks: {', '.join(names)})")
    sizes = dict(model.blocks)
    for b, want in (("x", sys.n), ("zeta", sys.r), ("h", sys.nh)):
        if sizes[b] != want:
            raise fail(f"block '{b}' has {sizes[b]} states, expected {want}")
    nz, p, r, m = model.nz, sys.p, sys.r, sys.m
    for name, arr, shape in (
        ("F", model.F, (nz, nz)),
        ("J", model.J, (nz, p)),
        ("E", model.E, (nz, r)),
        ("Dz", model.Dz, (nz, nz)),
        ("Y", model.Y, (p, nz)),
        ("Cy", model.Cy, (p, nz)),
        ("Ch", model.Ch, (p, nz)),
        ("Ku", model.Ku, (m, nz)),
        ("z0", model.z0, (nz,)),
    ):
        a = np.asarray(arr)
        if a.shape != shape:
            got = "x".join(map(str, a.shape)) or "a scalar"
            raise fail(f"{name} is {got}, expected {'x'.join(map(str, shape))} (nz = {nz}, p = {p})")
        if not np.isfinite(a.sum()) and not np.all(np.isfinite(a)):  # (one reduction when all is well)
            raise fail(f"{name} has NaN or inf entries")
    for name, R in model.readouts.items():
        R = np.asarray(R)
        if R.ndim != 2 or R.shape[1] != nz:
            raise fail(f"read-out '{name}' is not a k x {nz} matrix")


def systems_of(
    sc: Scenario,
    agents: Sequence[AgentDesign],
    K0: np.ndarray,
    method: str,
    own_gains: Mapping[int, Mapping[str, np.ndarray]] | None = None,
    ids: Sequence[int] | None = None,
) -> list[AgentSystem]:
    """The :class:`AgentSystem` of each follower (all by default) under ``method``: the common
    design's ``agents`` and K0, the method's parameters and its own gains by follower id."""
    comp = get_method(method)
    params = comp.params(sc, own=method == sc.controller.method)
    own = own_gains or {}
    by_id = {a.id: a for a in agents}
    f_by_id = {f.id: f for f in sc.followers}
    A0 = np.array(sc.leader_dynamics.A0, float)
    C0 = np.array(sc.leader_dynamics.C0, float)
    K0 = np.asarray(K0, float)
    return [
        AgentSystem(by_id[i], f_by_id[i], A0, C0, K0, params, own.get(i, {}), method, sc.source)
        for i in (list(sc.follower_ids) if ids is None else list(ids))
    ]


def agent_systems(design: Design, method: str, ids: Sequence[int] | None = None) -> list[AgentSystem]:
    """:func:`systems_of` for a design (its own gains from ``design.method_gains``)."""
    return systems_of(design.scenario, design.agents, design.K0, method, design.method_gains.get(method), ids)


def checked_models(
    design: Design, method: str, ids: Sequence[int] | None = None
) -> tuple[tuple[AgentSystem, ...], tuple[LocalModel, ...]]:
    """The followers' systems under ``method`` and their local models, checked
    (:func:`check_model`). A pure function of the (frozen) design, so it is built once per design
    and method: a sweep's runs of one design, or an agent's every rate, share it."""
    key = (method, None if ids is None else tuple(ids))
    memo: dict[Any, tuple[tuple[AgentSystem, ...], tuple[LocalModel, ...]]]
    memo = design.__dict__.setdefault("_checked_models", {})
    hit = memo.get(key)
    if hit is None:
        comp = get_method(method)
        systems = tuple(agent_systems(design, method, ids))
        models = tuple(comp.local_model(s) for s in systems)
        for mdl, sys in zip(models, systems, strict=True):
            check_model(mdl, sys)
        hit = memo[key] = (systems, models)
    return hit


def design_method(
    sc: Scenario, agents: Sequence[AgentDesign], K0: np.ndarray, method: str
) -> dict[int, dict[str, np.ndarray]]:
    """Run ``method``'s own design step for every follower ({} for a method without one); what it
    returns must be arrays (checked: a ComponentError names the agent and the gain)."""
    comp = get_method(method)
    out: dict[int, dict[str, np.ndarray]] = {}
    for sys in systems_of(sc, agents, K0, method):
        gains = comp.design(sys)
        if not isinstance(gains, Mapping):
            raise ComponentError("controller.method", f"method '{method}': design() returned {type(gains).__name__}")
        row: dict[str, np.ndarray] = {}
        for k, v in gains.items():
            try:
                arr = np.asarray(v, float)
            except (TypeError, ValueError):
                raise ComponentError(
                    "controller.method", f"method '{method}', agent {sys.id}: gain '{k}' is not a numeric array"
                ) from None
            if not np.all(np.isfinite(arr)):
                raise ComponentError(
                    "controller.method", f"method '{method}', agent {sys.id}: gain '{k}' has NaN or inf"
                )
            row[str(k)] = arr
        if row:
            out[sys.id] = row
    return out


def check_method(sc: Scenario, method: str | None = None) -> Method:
    """The scenario's method (or ``method``) found, and its parameters valid: a ComponentError
    naming ``controller.method`` or ``controller.params.<field>`` otherwise."""
    ref = method or sc.controller.method
    comp = get_method(ref, source=sc.source)
    try:
        comp.params(sc, own=ref == sc.controller.method)
    except ComponentError as err:
        raise ComponentError(err.path, err.message, sc.source) from None
    return comp


def scenario_schema(
    methods: Sequence[str] | None = None,
    attacks: Sequence[str] | None = None,
    detectors: Sequence[str] | None = None,
) -> dict[str, Any]:
    """The scenario JSON Schema with each method's parameter model: ``controller.params`` must
    follow the ``Params`` of the ``controller.method`` named (JSON Schema ``if``/``then``), each
    attack's: ``attacks[n].signal`` must follow the ``Params`` of the ``kind`` it names, and
    ``detector.params`` the ``Params`` of the ``detector.kind``. ``methods``: the installed ones by
    default (the committed docs/scenario.schema.json holds the built-ins); ``attacks`` and
    ``detectors``: the installed ones too, or the built-ins when ``methods`` is given."""
    from phalanx.core.attack import signal_schema_rules
    from phalanx.core.components import BUILTIN, names
    from phalanx.core.detector import detector_schema_rules
    from phalanx.core.scenario import scenario_json_schema

    schema = scenario_json_schema()
    defs = schema.setdefault("$defs", {})
    ctrl = defs["Controller"]
    rules = []
    for m in list(methods) if methods is not None else names("methods"):
        cls = method_class(m)
        ps = cls.Params.model_json_schema(ref_template="#/$defs/{model}")
        for k, v in ps.pop("$defs", {}).items():
            defs.setdefault(k, v)
        ps.setdefault("description", f"the parameters of method '{m}'")
        rules.append({"if": {"properties": {"method": {"const": m}}}, "then": {"properties": {"params": ps}}})
    ctrl["allOf"] = rules
    signal = defs["Attack"]["properties"]["signal"]
    if attacks is None and methods is not None:
        attacks = list(BUILTIN["attacks"])
    signal["allOf"] = signal_schema_rules(defs, None if attacks is None else list(attacks))
    # the network impairments' parameters likewise (the built-ins when the methods are the built-ins)
    from phalanx.core.network import BUILTIN_IMPAIRMENTS, add_schema_rules

    add_schema_rules(schema, None if methods is None else BUILTIN_IMPAIRMENTS)
    if detectors is None:
        detectors = names("detectors") if methods is None else list(BUILTIN["detectors"])
    defs["DetectorSpec"]["allOf"] = detector_schema_rules(defs, detectors)
    return schema
