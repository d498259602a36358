"""The network, defined once: impairments as components that netem and the simulator both run.

A link j→i (i hears j) is *active* at tick k when the edge is in the topology in force, σ(t_k).
What the network then does to it at tick k is a :class:`LinkEffect` — whether the link is **cut**
(a partition: it is not in the graph at all), whether the state is **lost**, and how many ticks
**late** it is (the delivery carries the state stamped k − delay) — as a pure function of the
scenario's seed, the link, the tick and the impairments' parameters. A lockstep run has no wall
clock, so every delay is in whole ticks of the run's dt; in realtime a delay of d ticks shifts the
stamp netem looks for by d·dt.

Every random number is a counter-based draw (:mod:`phalanx.core.draws`) of the stream
``netem/<slot>/<j>-><i>`` at the tick, where the slot is the scenario field that holds the
impairment (``loss``, ``delay``, ``partitions[0]``, ``impairments[2]``): the simulator, netem in
lockstep or realtime, a test and a replay get the same numbers for tick k whoever asks first and in
whatever batch. A Gilbert–Elliott chain is the one stateful impairment; its state at tick k is the
chain's from tick 0 under those draws (computed vectorised, :func:`gilbert_elliott_chain`), so it
is the same everywhere too.

The scenario's ``network`` field::

    network:
      loss:  {model: bernoulli, p: 0.1, edges: all}        # or gilbert-elliott: p_good_bad, p_bad_good, p, p_good
      delay: {model: delay, ticks: 2, jitter_ticks: 1, edges: [[0, 1], [1, 2]]}
      partitions:                                          # links between groups are cut while in force
        - {groups: [[0, 1, 2, 3], [4, 5, 6]], start_s: 5, stop_s: 8}
      impairments:                                         # any further component (a user's)
        - {model: my_pkg.net:Burst, edges: all, rate: 3}

Each entry is an :class:`ImpairmentSpec`: ``model`` names a component (an installed name of the
entry-point group ``phalanx.impairments``, or ``module:Class``), ``edges`` the links it acts on
(``all`` or ``[[j, i], ...]``), and every other key is a parameter of the component's ``Params``
model (so a sweep varies ``network.loss.p`` as it varies any field). The defaults — Bernoulli loss
with p = 0, no delay, no partition — impair nothing, and then the simulator keeps its fast
steppers and every number of a run without impairments is what it was.

To write an impairment: derive :class:`Impairment`, set ``name``, ``summary`` and a pydantic
``Params``, and implement :meth:`Impairment.apply` (OR into ``cut``/``lost``, add to ``delay``,
drawing with :meth:`Impairment.uniform`); register it in ``phalanx.impairments``. The built-ins
(:mod:`phalanx.core.impairments`) are written exactly so.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from phalanx.core import draws
from phalanx.core.components import BUILTIN, load, names
from phalanx.core.errors import ScenarioError

Link = tuple[int, int]
"""(j, i): the link on which i hears j."""

EdgeSelection = Literal["all"] | list[list[int]]


# --------------------------------------------------------------------------------------------
# The scenario's fields


class ImpairmentSpec(BaseModel):
    """One impairment in a scenario: a component, the links it acts on, and its parameters (the
    other keys, validated by the component's ``Params``)."""

    model_config = ConfigDict(extra="allow", frozen=True)

    model: str = Field(
        description="an installed impairment (`phalanx components impairments`: bernoulli, gilbert-elliott, "
        "delay, partition, and any a package registers) or module:Class"
    )
    edges: EdgeSelection = Field("all", description="'all' or the links [[from, to], ...] it acts on")

    @property
    def params(self) -> dict[str, Any]:
        """The component's parameters as written (every key but ``model`` and ``edges``)."""
        return dict(self.model_extra or {})


class LossSpec(ImpairmentSpec):
    """``network.loss``: which states are lost (default: Bernoulli with p = 0, nothing lost)."""

    model: str = Field("bernoulli", description="bernoulli, gilbert-elliott, or any installed impairment")


class DelaySpec(ImpairmentSpec):
    """``network.delay``: how many ticks late a state is delivered (default: none)."""

    model: str = Field("delay", description="delay (ticks + uniform jitter_ticks), or any installed impairment")


class PartitionSpec(ImpairmentSpec):
    """One entry of ``network.partitions``: groups whose cross links are cut while in force."""

    model: str = Field("partition", description="partition, or any installed impairment")


class Network(BaseModel):
    """The scenario's network impairments (netem and the simulator run the same ones)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    loss: LossSpec = Field(default_factory=lambda: LossSpec.model_validate({"p": 0.0}))
    delay: DelaySpec = Field(default_factory=lambda: DelaySpec.model_validate({"ticks": 0, "jitter_ticks": 0}))
    partitions: list[PartitionSpec] = Field(default_factory=list)
    impairments: list[ImpairmentSpec] = Field(default_factory=list, description="further impairments, in order")

    def slots(self) -> list[tuple[str, ImpairmentSpec]]:
        """Every impairment with its slot (the field path below ``network``)."""
        out: list[tuple[str, ImpairmentSpec]] = [("loss", self.loss), ("delay", self.delay)]
        out += [(f"partitions[{n}]", s) for n, s in enumerate(self.partitions)]
        out += [(f"impairments[{n}]", s) for n, s in enumerate(self.impairments)]
        return out


# --------------------------------------------------------------------------------------------
# The component API


class NoParams(BaseModel):
    """An impairment without parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class ImpairmentError(ValueError):
    """A parameter that does not fit the scenario: ``path`` below the impairment's own field."""

    def __init__(self, path: str, message: str):
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


@dataclass(frozen=True)
class Nodes:
    """What an impairment may check its parameters against: the scenario's ids and links."""

    followers: frozenset[int]
    leaders: frozenset[int]
    links: frozenset[Link]  # every edge of every topology

    @property
    def all(self) -> frozenset[int]:
        return self.followers | self.leaders


@dataclass
class LinkEffect:
    """What the network does to one link at ticks ``k0 .. k0 + len − 1``: ``cut`` (not in the
    graph: a partition), ``lost`` (in the graph, nothing delivered), ``delay`` (ticks late)."""

    k0: int
    cut: np.ndarray
    lost: np.ndarray
    delay: np.ndarray

    @classmethod
    def clear(cls, k0: int, k1: int) -> LinkEffect:
        n = max(0, k1 - k0)
        return cls(k0, np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, np.int64))

    def __len__(self) -> int:
        return int(self.cut.size)

    def at(self, k: int) -> tuple[bool, bool, int]:
        """(cut, lost, delay) at tick k."""
        m = k - self.k0
        return bool(self.cut[m]), bool(self.lost[m]), int(self.delay[m])


class Impairment:
    """A network impairment component. Subclass it; see the module docstring.

    Class attributes
    ----------------
    name
        The name it is registered under (``model`` in a scenario's impairment).
    summary
        One line for ``phalanx components`` and the docs.
    Params
        A pydantic model of its parameters (the impairment's keys besides ``model`` and ``edges``).

    An instance is built for one run: its validated ``params``, the scenario's ``seed``, its draw
    ``stream`` (``netem/<slot>``) and the run's ``dt`` (to turn seconds into ticks).
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = NoParams

    def __init__(self, params: BaseModel, *, seed: int, stream: str, dt: float):
        self.params = params
        self.seed = int(seed)
        self.stream = stream
        self.dt = float(dt)

    # ---- what an impairment declares ---------------------------------------------------------
    def apply(self, link: Link, k0: int, k1: int, effect: LinkEffect) -> None:
        """Its effect on ``link`` over ticks [k0, k1): OR into ``effect.cut`` / ``effect.lost``,
        add to ``effect.delay`` (arrays of k1 − k0 entries). A pure function of (seed, link, tick,
        params): draw with :meth:`uniform`, never from a generator whose state advances."""
        raise NotImplementedError(f"impairment '{self.name}' declares no apply")

    def inert(self) -> bool:
        """True when it does nothing (p = 0, no delay): the simulator's fast steppers then apply."""
        return False

    def max_delay_ticks(self) -> int:
        """The most ticks it delays a state (netem keeps that much history)."""
        return 0

    def check(self, nodes: Nodes) -> None:
        """Check the parameters against the scenario; raise :class:`ImpairmentError` naming the
        parameter (``groups[1][0]``)."""

    # ---- helpers -----------------------------------------------------------------------------
    def uniform(self, link: Link, k0: int, k1: int, index: int = 0) -> np.ndarray:
        """Uniforms in [0, 1) of ticks k0..k1−1 on the link's own stream, ``index`` within a tick."""
        return draws.uniform(self.seed, f"{self.stream}/{link[0]}->{link[1]}", np.arange(k0, k1), index)

    def in_force(self, k0: int, k1: int, start_s: float, stop_s: float | None) -> np.ndarray:
        """Ticks of [k0, k1) with start_s <= t_k < stop_s (the attacks' rule)."""
        t = np.arange(k0, k1) * self.dt
        stop = math.inf if stop_s is None else stop_s
        out: np.ndarray = (t >= start_s - 1e-12) & (t < stop - 1e-12)
        return out

    def ticks(self, seconds: float) -> int:
        """Whole ticks of ``seconds`` at this run's dt, rounded up (a state is late by whole slots)."""
        return max(0, int(math.ceil(seconds / self.dt - 1e-9)))


def gilbert_elliott_chain(u: np.ndarray, p_good_bad: float, p_bad_good: float, bad_before: bool) -> np.ndarray:
    """The bad-state indicator of a Gilbert–Elliott chain over the ticks of ``u`` (one uniform per
    tick, the transition first): a good tick turns bad when u < p_good_bad, a bad one turns good
    when u < p_bad_good. ``bad_before`` is the state before the first tick.

    Vectorised: whatever the state before it, a tick sets the state bad (u < p_good_bad and
    u >= p_bad_good), sets it good (u >= p_good_bad and u < p_bad_good), flips it (u below both)
    or keeps it (u above both); so the state is the last set value XOR the parity of the flips
    since. Equal to the sequential loop (tested).
    """
    u = np.asarray(u, float)
    to_bad = u < p_good_bad  # what a good tick does
    stay_bad = u >= p_bad_good  # what a bad tick does
    set_bad = to_bad & stay_bad
    set_good = ~to_bad & ~stay_bad
    flip = to_bad & ~stay_bad
    is_set = set_bad | set_good
    idx = np.arange(u.size)
    last = np.maximum.accumulate(np.where(is_set, idx, -1)) if u.size else idx
    flips = np.cumsum(flip)
    has = last >= 0
    lc = np.where(has, last, 0)
    base = np.where(has, set_bad[lc], bad_before)
    since: np.ndarray = flips - np.where(has, flips[lc], 0)
    out: np.ndarray = base ^ (since % 2 == 1)
    return out


# --------------------------------------------------------------------------------------------
# A scenario's impairments, bound to their links


def impairment_class(ref: str, *, field: str, source: str | None = None) -> type[Impairment]:
    """The impairment class an installed name or ``module:Class`` names (:class:`ComponentError`)."""
    cls: type[Impairment] = load("impairments", ref, field=field, base=Impairment, source=source)
    return cls


def _first_error(err: ValidationError) -> tuple[str, str]:
    first = err.errors()[0]
    loc = ""
    for part in first["loc"]:
        loc += f"[{part}]" if isinstance(part, int) else (("." if loc else "") + str(part))
    msg = {"extra_forbidden": "unknown field", "missing": "field required"}.get(first["type"], first["msg"])
    return loc, msg


@dataclass(frozen=True)
class Bound:
    """One impairment of a run with its slot and the links it acts on (None: every link)."""

    slot: str
    impairment: Impairment
    edges: frozenset[Link] | None

    def applies(self, link: Link) -> bool:
        return self.edges is None or link in self.edges


def bind(
    slot: str,
    spec: ImpairmentSpec,
    *,
    seed: int,
    dt: float,
    nodes: Nodes | None = None,
    source: str | None = None,
) -> Bound:
    """The component of one scenario entry, its parameters validated (and checked against
    ``nodes`` when given): a :class:`ScenarioError` naming ``network.<slot>.<field>`` otherwise."""
    where = f"network.{slot}"
    cls = impairment_class(spec.model, field=f"{where}.model", source=source)
    try:
        params = cls.Params.model_validate(spec.params)
    except ValidationError as err:
        path, msg = _first_error(err)
        raise ScenarioError(f"{where}.{path}" if path else where, msg, source) from None
    edges: frozenset[Link] | None = None
    if spec.edges != "all":
        got: set[Link] = set()
        for k, e in enumerate(spec.edges):
            if len(e) != 2:
                raise ScenarioError(f"{where}.edges[{k}]", f"expected [from, to], got {len(e)} numbers", source)
            link = (int(e[0]), int(e[1]))
            if nodes is not None and link not in nodes.links:
                raise ScenarioError(
                    f"{where}.edges[{k}]", f"{link[0]}->{link[1]} is not an edge of any topology", source
                )
            got.add(link)
        if not got:
            raise ScenarioError(f"{where}.edges", "is empty (use 'all' or a list of [from, to])", source)
        edges = frozenset(got)
    imp = cls(params, seed=seed, stream=f"netem/{slot}", dt=dt)
    if nodes is not None:
        try:
            imp.check(nodes)
        except ImpairmentError as err:
            raise ScenarioError(f"{where}.{err.path}" if err.path else where, err.message, source) from None
    return Bound(slot, imp, edges)


class NetworkModel:
    """The impairments of one run; :meth:`effect` is what they do to a link over a range of ticks.

    Inert impairments (p = 0, no delay) are left out: :attr:`impaired` is False for a network that
    does nothing, and then every consumer takes its unimpaired path.
    """

    def __init__(self, bound: Iterable[Bound]):
        self.bound: tuple[Bound, ...] = tuple(b for b in bound if not b.impairment.inert())

    @property
    def impaired(self) -> bool:
        return bool(self.bound)

    @property
    def max_delay_ticks(self) -> int:
        return max((b.impairment.max_delay_ticks() for b in self.bound), default=0)

    def describe(self) -> str:
        """One line: what impairs the links (for why a stepper does not apply)."""
        return ", ".join(f"network.{b.slot} ({b.impairment.name})" for b in self.bound) or "nothing"

    def effect(self, link: Link, k0: int, k1: int, *, without: Sequence[str] = ()) -> LinkEffect:
        """The combined effect of every impairment acting on ``link`` over ticks [k0, k1) (cut and
        lost OR, delays add: the order of the impairments does not matter); ``without`` leaves out
        the impairments of those slots (netem's commands override them)."""
        eff = LinkEffect.clear(k0, k1)
        for b in self.bound:
            if b.slot not in without and b.applies(link):
                b.impairment.apply(link, k0, k1, eff)
        return eff


def network_nodes(
    follower_ids: Iterable[int], leader_ids: Iterable[int], topologies: Mapping[str, Sequence[Sequence[float]]]
) -> Nodes:
    """:class:`Nodes` from a scenario's ids and topologies' edge lists."""
    links = {(int(e[0]), int(e[1])) for edges in topologies.values() for e in edges}
    return Nodes(frozenset(int(i) for i in follower_ids), frozenset(int(k) for k in leader_ids), frozenset(links))


def build_network(
    spec: Network, *, seed: int, dt: float, nodes: Nodes | None = None, source: str | None = None
) -> NetworkModel:
    """Every impairment of a scenario's ``network`` for a run at ``dt`` with draws of ``seed``."""
    return NetworkModel(bind(slot, s, seed=seed, dt=dt, nodes=nodes, source=source) for slot, s in spec.slots())


def check_network(spec: Network, nodes: Nodes, *, dt: float, source: str | None = None) -> None:
    """Every impairment found, its parameters valid and fitting the scenario, or one
    :class:`ScenarioError` naming the field (``network.loss.p``, ``network.partitions[0].groups``)."""
    build_network(spec, seed=0, dt=dt, nodes=nodes, source=source)


# --------------------------------------------------------------------------------------------
# The information pattern under impairments (the simulator's side of netem's lockstep rule)


class NeighbourSums:
    """s_i = Σ a_ij ζ_j(k − d_ij) + Σ a_ik x_k(k − d_ik) and d_i = Σ a_ij + Σ a_ik over the links
    of σ(t_k) that the network delivers at tick k — netem's lockstep delivery rule: a link that is
    cut or loses the state at tick k is absent from both sums; a delayed one carries the state
    stamped k − delay, and none before tick 0 exists (absent too).

    Call it once per tick, in order, with the states *of that tick* (it keeps the history the
    delays reach back to).
    """

    def __init__(
        self,
        model: NetworkModel,
        topologies: Mapping[str, Sequence[tuple[int, int, float]]],
        follower_ids: Sequence[int],
        leader_ids: Sequence[int],
        r: int,
        *,
        chunk: int = 4096,
    ):
        self.model = model
        row = {int(i): n for n, i in enumerate(follower_ids)}
        src = {**row, **{int(k): len(row) + n for n, k in enumerate(leader_ids)}}
        self.N = len(row)
        links: list[Link] = sorted({(int(j), int(i)) for edges in topologies.values() for j, i, _ in edges})
        index = {lk: n for n, lk in enumerate(links)}
        self.links = links
        self.src = np.array([src[j] for j, _ in links], np.int64)
        self.dst = np.array([row[i] for _, i in links], np.int64)
        self.by_topology: dict[str, tuple[np.ndarray, np.ndarray]] = {
            name: (
                np.array([index[(int(j), int(i))] for j, i, _ in edges], np.int64),
                np.array([float(w) for _, _, w in edges], float),
            )
            for name, edges in topologies.items()
        }
        self.depth = model.max_delay_ticks + 1
        self.hist = np.zeros((self.depth, len(src), r))
        self.chunk = max(1, int(chunk))
        self._k0 = 0
        self._k1 = 0
        self._ok = np.zeros((len(links), 0), bool)
        self._delay = np.zeros((len(links), 0), np.int64)

    def _fill(self, k: int) -> None:
        k0, k1 = k, k + self.chunk
        ok = np.ones((len(self.links), k1 - k0), bool)
        delay = np.zeros((len(self.links), k1 - k0), np.int64)
        for n, lk in enumerate(self.links):
            e = self.model.effect(lk, k0, k1)
            ok[n] = ~e.cut & ~e.lost & (np.arange(k0, k1) - e.delay >= 0)
            delay[n] = e.delay
        self._k0, self._k1, self._ok, self._delay = k0, k1, ok, delay

    def __call__(self, k: int, name: str, zeta: np.ndarray, xl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s (N, r), d (N,)) at tick k under topology ``name``."""
        slot = k % self.depth
        self.hist[slot, : self.N] = zeta
        self.hist[slot, self.N :] = xl
        if not (self._k0 <= k < self._k1):
            self._fill(k)
        m = k - self._k0
        sel, w = self.by_topology[name]
        ok = self._ok[sel, m]
        sel, w = sel[ok], w[ok]
        rows = (k - self._delay[sel, m]) % self.depth
        s = np.zeros((self.N, self.hist.shape[2]))
        np.add.at(s, self.dst[sel], w[:, None] * self.hist[rows, self.src[sel]])
        d = np.bincount(self.dst[sel], weights=w, minlength=self.N).astype(float)
        return s, d


# --------------------------------------------------------------------------------------------
# The JSON Schema of the impairments' parameters


def add_schema_rules(schema: dict[str, Any], impairments: Sequence[str] | None = None) -> dict[str, Any]:
    """Add each impairment's ``Params`` to the scenario schema: an impairment entry whose ``model``
    is m must follow m's parameters (JSON Schema ``if``/``then``); an entry without ``model``
    follows its slot's default. ``impairments``: the installed ones by default (the committed
    docs/scenario.schema.json holds the built-ins)."""
    defs = schema.setdefault("$defs", {})
    chosen = list(impairments) if impairments is not None else names("impairments")
    then: dict[str, dict[str, Any]] = {}
    for m in chosen:
        cls = impairment_class(m, field="impairments")
        ps = cls.Params.model_json_schema(ref_template="#/$defs/{model}")
        for k, v in ps.pop("$defs", {}).items():
            defs.setdefault(k, v)
        props = {"model": {"type": "string"}, "edges": {}, **ps.get("properties", {})}
        rule: dict[str, Any] = {
            "description": f"the parameters of impairment '{m}'",
            "properties": props,
            "additionalProperties": False,
        }
        if ps.get("required"):
            rule["required"] = list(ps["required"])
        key = f"ImpairmentParams_{m}"
        defs[key] = rule
        then[m] = {"$ref": f"#/$defs/{key}"}
    for spec in (ImpairmentSpec, LossSpec, DelaySpec, PartitionSpec):
        d = defs.get(spec.__name__)
        if d is None:
            continue
        rules: list[dict[str, Any]] = [
            {"if": {"properties": {"model": {"const": m}}, "required": ["model"]}, "then": rule}
            for m, rule in then.items()
        ]
        default = spec.model_fields["model"].default
        if isinstance(default, str) and default in then:
            rules.append({"if": {"not": {"required": ["model"]}}, "then": then[default]})
        d["allOf"] = rules
    return schema


BUILTIN_IMPAIRMENTS: tuple[str, ...] = tuple(BUILTIN["impairments"])
