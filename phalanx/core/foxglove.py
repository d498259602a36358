"""Foxglove/Lichtblick views of a run: a 3D scene, an event log and flat metrics, from the
messages the swarm already publishes. Pure: no Zenoh, no clock (every time is passed in).

One definition for the recorder (the channels are written into every recording) and for the
live bridge (``phalanx foxglove``, the same channels over Foxglove's WebSocket protocol):
:class:`FoxgloveTap` takes received messages (``telemetry/*``, ``leader/*``, ``attack/*``,
``netem/topology``, ``status/**``, ``published/**``), liveliness changes and the adversary's
attack listing, and returns the derived messages, each as JSON bytes:

``/phalanx/<run>/scene`` — ``foxglove.SceneUpdate`` (jsonschema, json), one per sample tick
    (the ``--sample`` grid the telemetry is published on): per follower ``agent/<i>`` a sphere at
    its output y_i coloured by ‖e_i‖ (log scale, 1e-3 green → 1 orange) with a red halo while an
    attack is in force on its sensor, and a label; ``desired/<i>`` a translucent sphere at the
    output it should have, yh_i + Σ_k γ_k y_k, joined to y_i by a thin line; ``leader/<k>`` a cube
    at y_k; ``hull`` the convex hull of the leaders' outputs (two or more leaders) and a small cube
    at the reference Σ γ_k y_k; ``links`` the active links j → i (the graph netem applies, from
    y_j to y_i) as solid lines and the dropped ones (lost since the previous sample, or in the
    scenario's graphs but not in the active one) as faded dashes. Outputs with one component are
    drawn on the x axis, two on the xy plane (z = 0), more by their first three. One frame,
    ``world``: no transform is needed.
``/phalanx/<run>/events`` — ``foxglove.Log``: attacks starting (with their parameters), stopped or
    expired; topology switches, forced topologies, partitions and loss; processes joining and
    leaving (gracefully, after their ``published`` message, or not); realtime overruns starting
    and ending (a status's ``overrun`` flips); a residual detector's alarms (an agent's first one,
    then at most one line per agent per second of run time, with the count in between); bad messages dropped (from the processes' status
    counters, and those this tap could not read, at most one line per key per second).
``/phalanx/<run>/metrics`` — ``phalanx.Metrics``, flat numbers per sample: ``E``,
    ``estimator_error``, ``e_<i>`` = ‖e_i‖, ``zeta_error_<i>`` = ‖ζ_i − Σγ_k x_k‖, ``ya_<i>_<c>``
    (the true injection) and ``ya_hat_<i>_<c>`` (its estimate), ``attacked_<i>`` (0/1); a Plot
    path is e.g. ``/phalanx/<run>/metrics.E``. E and the errors are
    :mod:`phalanx.core.metrics` on the followers that reported, as ``phalanx report``
    computes them.

The topics start with ``/`` (so Foxglove message paths read naturally) and are not Zenoh keys:
:func:`phalanx.core.mcapio.is_derived` tells them apart, a replay skips them, and a recording's
per-key counts leave them out. The two Foxglove schemas are the published JSON Schemas of foxglove-sdk, shipped in
``phalanx/core/foxglove_schemas/`` (see the SOURCE.md there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, NamedTuple

import numpy as np
import orjson

from phalanx.core import wire
from phalanx.core.mcapio import is_derived
from phalanx.core.metrics import estimator_error, performance_index, reference, swarm_metrics, tracking_error
from phalanx.core.scenario import sample_every

__all__ = ["FoxgloveTap", "Shape", "Sample", "is_derived", "layout", "scene_update", "metrics_row", "log_entry"]

SCENE_SCHEMA = "foxglove.SceneUpdate"
LOG_SCHEMA = "foxglove.Log"
METRICS_SCHEMA = "phalanx.Metrics"
FRAME = "world"

# foxglove.LogLevel
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5

NS = 1_000_000_000
LISTING_WAIT_S = 1.0  # run time to wait for an attack's parameters before logging its start without them
BAD_LOG_EVERY_NS = NS  # at most one "bad message" line per key per second (of receive time)
ALARM_LOG_EVERY_S = 1.0  # at most one detector-alarm line per agent per second of run time
# a sample waits this long (receive time) for a follower's telemetry before it is drawn without it:
# lockstep followers drift tens of ticks apart (they are coupled only through their neighbours)
LATE_NS = 2 * NS
LEARN_WAIT_NS = NS // 4  # learned shape: a sample waits this long for followers not heard of yet
PENDING_SAMPLES = 1000  # and at most this many samples wait
SWARM_ROLES = frozenset({"agent", "leader", "netem", "adversary"})  # each ends with published/<role>/<id>


# --------------------------------------------------------------------------------------------
# Topics and schemas


def scene_topic(run: str) -> str:
    return "/" + wire.key(run, "scene")


def events_topic(run: str) -> str:
    return "/" + wire.key(run, "events")


def metrics_topic(run: str) -> str:
    return "/" + wire.key(run, "metrics")


def published_schema(name: str) -> dict[str, Any]:
    """The published JSON Schema of a Foxglove message (``foxglove.SceneUpdate``, ``foxglove.Log``)."""
    fname = {SCENE_SCHEMA: "SceneUpdate.json", LOG_SCHEMA: "Log.json"}[name]
    schema: dict[str, Any] = orjson.loads((resources.files("phalanx.core") / "foxglove_schemas" / fname).read_bytes())
    return schema


class ChannelSpec(NamedTuple):
    topic: str
    schema_name: str
    schema: dict[str, Any]  # JSON Schema (encoding ``jsonschema``; messages are ``json``)


class Out(NamedTuple):
    """One derived message: where, when (receive time ns; run time ns), which tick, the JSON."""

    topic: str
    log_ns: int
    publish_ns: int
    sequence: int
    data: bytes


# --------------------------------------------------------------------------------------------
# What the tap knows of the swarm


def _edge_set(edges: Any) -> set[tuple[int, int]]:
    return {(int(e[0]), int(e[1])) for e in edges if len(e) >= 2}


@dataclass(frozen=True)
class Shape:
    """The swarm as the tap knows it: from a scenario, or learned from the messages (``None`` fields).

    Learned: followers and leaders are those heard, γ_k = 1/M, no scenario attack parameters and
    no graph union (only links lost by netem are "dropped"). dt is always taken from the messages
    (t/tick of the first stamp past tick 0); ``sample_s`` sets the grid the scene is drawn on.
    """

    followers: tuple[int, ...] | None = None
    leaders: tuple[int, ...] | None = None
    gammas: dict[int, float] | None = None
    C0: np.ndarray | None = None
    dt: float | None = None
    sample_s: float = 0.01
    graph_union: frozenset[tuple[int, int]] = frozenset()
    attacks: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def of(cls, scenario: Any, *, dt: float | None = None, sample_s: float | None = None) -> Shape:
        sc = scenario
        g = sc.gammas()
        union: set[tuple[int, int]] = set()
        for topo in sc.topologies.values():
            union |= _edge_set(topo.edges)
        attacks = {
            f"scenario-{n}": {
                "id": f"scenario-{n}",
                "agent": a.agent,
                "signal": a.signal.model_dump(mode="json"),
                "start_s": a.start_s,
                "stop_s": a.stop_s,
                "source": "scenario",
            }
            for n, a in enumerate(sc.attacks)
        }
        return cls(
            followers=tuple(sc.follower_ids),
            leaders=tuple(sc.leader_ids),
            gammas={k: float(g[n]) for n, k in enumerate(sc.leader_ids)},
            C0=np.array(sc.leader_dynamics.C0, float),
            dt=float(dt if dt is not None else sc.timing.dt),
            sample_s=float(sample_s if sample_s is not None else sc.timing.sample_s),
            graph_union=frozenset(union),
            attacks=attacks,
        )


def metrics_schema(shape: Shape, p: int | None = None) -> dict[str, Any]:
    """The JSON Schema of the metrics channel: the per-agent names of a known swarm, numbers only."""
    props: dict[str, Any] = {
        "t": {"type": "number", "description": "run time, s"},
        "tick": {"type": "integer", "minimum": 0},
        "E": {"type": "number", "description": "E = (1/N) sqrt(sum_i ||e_i||^2) over the followers that reported"},
        "estimator_error": {"type": "number", "description": "max_i ||zeta_i - sum_k gamma_k x_k||"},
        "followers": {"type": "integer", "minimum": 0, "description": "followers that reported this sample"},
    }
    if shape.followers is not None:
        p = p if p is not None else (shape.C0.shape[0] if shape.C0 is not None else None)
        for i in shape.followers:
            props[f"e_{i}"] = {"type": "number", "description": f"||e_{i}||, agent {i}'s tracking error"}
            props[f"zeta_error_{i}"] = {"type": "number", "description": f"agent {i}'s leader-estimate error"}
            props[f"attacked_{i}"] = {"type": "integer", "minimum": 0, "maximum": 1}
            for c in range(p or 0):
                props[f"ya_{i}_{c}"] = {"type": "number", "description": f"y^a_{i}[{c}], the true injection"}
                props[f"ya_hat_{i}_{c}"] = {"type": "number", "description": f"its estimate, yhat^a_{i}[{c}]"}
    return {
        "title": METRICS_SCHEMA,
        "description": "Phalanx per-sample metrics (flat numbers; non-finite values are left out)",
        "type": "object",
        "properties": props,
        "required": ["t", "tick", "followers"],
        "additionalProperties": {"type": "number"},
    }


def channel_specs(run: str, shape: Shape) -> list[ChannelSpec]:
    return [
        ChannelSpec(scene_topic(run), SCENE_SCHEMA, published_schema(SCENE_SCHEMA)),
        ChannelSpec(events_topic(run), LOG_SCHEMA, published_schema(LOG_SCHEMA)),
        ChannelSpec(metrics_topic(run), METRICS_SCHEMA, metrics_schema(shape)),
    ]


# --------------------------------------------------------------------------------------------
# Message building (plain dicts in Foxglove's field names)


def stamp(log_ns: int) -> dict[str, int]:
    """A foxglove ``time``: {sec, nsec}."""
    ns = max(0, int(log_ns))
    return {"sec": ns // NS, "nsec": ns % NS}


def vec3(v: Any) -> dict[str, float]:
    """An output as a point: 1 component on x, 2 on the xy plane, 3 or more by the first three."""
    a = [float(x) for x in list(v)[:3]] + [0.0, 0.0, 0.0]
    return {"x": a[0], "y": a[1], "z": a[2]}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def error_color(e_norm: float, lo: float = 1e-3, hi: float = 1.0) -> dict[str, float]:
    """‖e_i‖ on a log scale: ≤ lo green, mid yellow, ≥ hi orange (red is kept for attacks)."""
    if not math.isfinite(e_norm):
        return color(0.5, 0.5, 0.5)
    s = (math.log10(max(e_norm, lo)) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
    s = min(1.0, max(0.0, s))
    stops = [(0.0, (0.10, 0.70, 0.35)), (0.5, (0.95, 0.85, 0.15)), (1.0, (1.00, 0.50, 0.05))]
    for (s0, c0), (s1, c1) in zip(stops, stops[1:], strict=False):
        if s <= s1:
            w = (s - s0) / (s1 - s0)
            return color(*(c0[j] + w * (c1[j] - c0[j]) for j in range(3)))
    return color(*stops[-1][1])


ATTACK_RED = color(0.90, 0.10, 0.10, 0.35)
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def pose(position: dict[str, float]) -> dict[str, Any]:
    return {"position": position, "orientation": dict(_IDENTITY)}


def sphere(at: dict[str, float], diameter: float, c: dict[str, float]) -> dict[str, Any]:
    return {"pose": pose(at), "size": {"x": diameter, "y": diameter, "z": diameter}, "color": c}


def cube(at: dict[str, float], size: float, c: dict[str, float]) -> dict[str, Any]:
    return {"pose": pose(at), "size": {"x": size, "y": size, "z": size}, "color": c}


def text(at: dict[str, float], label: str, c: dict[str, float] | None = None, font_px: float = 14.0) -> dict[str, Any]:
    return {
        "pose": pose(at),
        "billboard": True,
        "font_size": font_px,
        "scale_invariant": True,
        "color": c or color(1.0, 1.0, 1.0),
        "text": label,
    }


def line(points: list[dict[str, float]], c: dict[str, float], *, kind: int = 2, px: float = 2.0) -> dict[str, Any]:
    """A ``foxglove.LinePrimitive`` (kind 0 strip, 1 loop, 2 list), thickness in screen pixels."""
    return {
        "type": kind,
        "pose": pose({"x": 0.0, "y": 0.0, "z": 0.0}),
        "thickness": px,
        "scale_invariant": True,
        "points": points,
        "color": c,
        "colors": [],
        "indices": [],
    }


def entity(
    eid: str,
    log_ns: int,
    *,
    spheres: list[Any] | None = None,
    cubes: list[Any] | None = None,
    lines: list[Any] | None = None,
    texts: list[Any] | None = None,
    metadata: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` in the ``world`` frame that stays until replaced (same id)."""
    return {
        "timestamp": stamp(log_ns),
        "frame_id": FRAME,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": k, "value": str(v)} for k, v in (metadata or {}).items()],
        "arrows": [],
        "cubes": cubes or [],
        "spheres": spheres or [],
        "cylinders": [],
        "lines": lines or [],
        "triangles": [],
        "texts": texts or [],
        "models": [],
    }


def log_entry(log_ns: int, level: int, name: str, message: str) -> dict[str, Any]:
    """A ``foxglove.Log``."""
    return {"timestamp": stamp(log_ns), "level": int(level), "message": message, "name": name, "file": "", "line": 0}


def convex_hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Andrew's monotone chain: the hull's vertices counter-clockwise (collinear points dropped)."""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    upper: list[tuple[float, float]] = []
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return lower[:-1] + upper[:-1]


def _dashes(a: dict[str, float], b: dict[str, float], n: int = 6) -> list[dict[str, float]]:
    """A LINE_LIST of n dashes from a to b (half of each step drawn)."""
    out = []
    for s in range(n):
        f0, f1 = s / n, (s + 0.5) / n
        out.append({k: a[k] + f0 * (b[k] - a[k]) for k in ("x", "y", "z")})
        out.append({k: a[k] + f1 * (b[k] - a[k]) for k in ("x", "y", "z")})
    return out


@dataclass
class Sample:
    """Everything one sample tick shows: what the followers reported, the leaders, attacks, links."""

    tick: int
    t: float
    ids: list[int]
    y: np.ndarray  # (n, p) outputs of the followers that reported
    yh: np.ndarray  # (n, p) formation offsets yh_i
    zeta: np.ndarray  # (n, r) leader estimates
    ya_hat: np.ndarray  # (n, p) attack estimates
    leader_ids: list[int]
    leader_x: np.ndarray  # (M, r)
    leader_y: np.ndarray  # (M, p)
    gammas: np.ndarray  # (M,)
    C0: np.ndarray | None
    attacked: dict[int, list[str]] = field(default_factory=dict)
    ya: dict[int, list[float]] = field(default_factory=dict)
    topology: str = ""
    active: list[tuple[int, int]] = field(default_factory=list)
    dropped: list[tuple[int, int]] = field(default_factory=list)

    def errors(self) -> tuple[np.ndarray, float, float, np.ndarray]:
        """(e (n, p), E, estimator error, ζ errors (n, r)): :mod:`phalanx.core.metrics`."""
        with np.errstate(all="ignore"):
            if self.C0 is not None and self.leader_x.shape[0] == self.gammas.size:
                return swarm_metrics(self.y, self.yh, self.leader_x, self.zeta, self.gammas, self.C0)
            # learned shape (no C0): y_ref = Σ γ_k y_k, the same quantity (y_k = C0 x_k)
            e = tracking_error(self.y, self.yh, self.reference())
            zerr, est = estimator_error(self.zeta, reference(self.gammas, self.leader_x))
            return e, float(performance_index(e)), float(est), zerr

    def reference(self) -> np.ndarray:
        """Σ γ_k y_k, the point the formation is built around."""
        return reference(self.gammas, self.leader_y)


def scene_update(s: Sample, log_ns: int) -> dict[str, Any]:
    """The ``foxglove.SceneUpdate`` of one sample (see the module docstring for what is drawn)."""
    e, E, _est, _zerr = s.errors()
    y_ref = s.reference()
    ents: list[dict[str, Any]] = []
    pos: dict[int, dict[str, float]] = {}
    for n, i in enumerate(s.ids):
        at = vec3(s.y[n])
        pos[i] = at
        en = float(np.linalg.norm(e[n]))
        attacked = bool(s.attacked.get(i))
        spheres = [sphere(at, 0.6, error_color(en))]
        if attacked:
            spheres.append(sphere(at, 1.2, ATTACK_RED))
        label = f"{i}  |e|={en:.3g}" + ("  ATTACKED" if attacked else "")
        ents.append(
            entity(
                f"agent/{i}",
                log_ns,
                spheres=spheres,
                texts=[
                    text({**at, "y": at["y"] + 0.7}, label, color(1.0, 0.3, 0.3) if attacked else color(1.0, 1.0, 1.0))
                ],
                metadata={
                    "tick": s.tick,
                    "t": repr(s.t),
                    "e_norm": repr(en),
                    "attacked": attacked,
                    "attacks": ",".join(s.attacked.get(i, [])),
                },
            )
        )
        want = vec3(s.yh[n] + y_ref)
        ents.append(
            entity(
                f"desired/{i}",
                log_ns,
                spheres=[sphere(want, 0.35, color(0.6, 0.8, 1.0, 0.45))],
                lines=[line([at, want], color(0.6, 0.8, 1.0, 0.5), kind=0, px=1.0)],
                metadata={"tick": s.tick},
            )
        )
    for m, k in enumerate(s.leader_ids):
        at = vec3(s.leader_y[m])
        pos[k] = at
        ents.append(
            entity(
                f"leader/{k}",
                log_ns,
                cubes=[cube(at, 0.7, color(0.25, 0.55, 1.0))],
                texts=[text({**at, "y": at["y"] + 0.7}, f"leader {k}", color(0.6, 0.8, 1.0))],
                metadata={"tick": s.tick},
            )
        )
    hull_lines = []
    if len(s.leader_ids) >= 2:
        hull = convex_hull([(p["x"], p["y"]) for p in (vec3(v) for v in s.leader_y)])
        if len(hull) >= 2:
            hull_lines.append(
                line(
                    [{"x": x, "y": y, "z": 0.0} for x, y in hull],
                    color(0.25, 0.55, 1.0, 0.8),
                    kind=1 if len(hull) > 2 else 0,
                )
            )
    ents.append(
        entity(
            "hull",
            log_ns,
            lines=hull_lines,
            cubes=[cube(vec3(y_ref), 0.25, color(0.6, 0.8, 1.0, 0.8))],
            metadata={"tick": s.tick, "leaders": len(s.leader_ids)},
        )
    )
    solid, dashed = [], []
    dropped = set(s.dropped)
    for j, i in s.active:
        if j in pos and i in pos and (j, i) not in dropped:
            solid += [pos[j], pos[i]]
    for j, i in s.dropped:
        if j in pos and i in pos:
            dashed += _dashes(pos[j], pos[i])
    links = []
    if solid:
        links.append(line(solid, color(0.85, 0.85, 0.85, 0.9)))
    if dashed:
        links.append(line(dashed, color(0.85, 0.85, 0.85, 0.25), px=1.5))
    ents.append(
        entity(
            "links",
            log_ns,
            lines=links,
            metadata={
                "tick": s.tick,
                "topology": s.topology,
                "active": len(s.active),
                "dropped": len(s.dropped),
                "E": repr(E),
            },
        )
    )
    return {"deletions": [], "entities": ents}


def metrics_row(s: Sample) -> dict[str, Any]:
    """The flat metrics of one sample (non-finite values are left out)."""
    e, E, est, zerr = s.errors()
    row: dict[str, Any] = {"t": s.t, "tick": s.tick, "followers": len(s.ids)}

    def put(name: str, v: float) -> None:
        v = float(v)
        if math.isfinite(v):
            row[name] = v

    put("E", E)
    put("estimator_error", est)
    for n, i in enumerate(s.ids):
        put(f"e_{i}", float(np.linalg.norm(e[n])))
        put(f"zeta_error_{i}", float(np.linalg.norm(zerr[n])))
        row[f"attacked_{i}"] = 1 if s.attacked.get(i) else 0
        for c, v in enumerate(s.ya.get(i, [])):
            put(f"ya_{i}_{c}", v)
        for c, v in enumerate(s.ya_hat[n]):
            put(f"ya_hat_{i}_{c}", v)
    return row


def describe_attack(a: dict[str, Any]) -> str:
    """``ramp slope=[0.1, 0.2], from 0.5 s for 2 s (command)`` from an attack description."""
    sig = dict(a.get("signal") or {})
    kind = sig.pop("kind", "?")
    params = ", ".join(f"{k}={_short(v)}" for k, v in sig.items() if v is not None)
    start, stop = a.get("start_s"), a.get("stop_s")
    when = f"from {start:g} s" if isinstance(start, (int, float)) else ""
    if isinstance(stop, (int, float)) and isinstance(start, (int, float)):
        when += f" for {stop - start:g} s"
    src = a.get("source")
    # what a strategy resolved for the run (worst-case: its frequency, H∞ and direction)
    got = ", ".join(f"{k}={_short(v)}" for k, v in dict(a.get("resolved") or {}).items() if v is not None)
    return (
        f"{kind}"
        + (f" {params}" if params else "")
        + (f" -> {got}" if got else "")
        + (f", {when}" if when else "")
        + (f" ({src})" if src else "")
    )


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return str(v)


# --------------------------------------------------------------------------------------------
# The tap


def _ts(obj: Any) -> tuple[int, float] | None:
    """(tick, t) of a parsed payload, or None."""
    if not isinstance(obj, dict):
        return None
    k, t = obj.get("tick"), obj.get("t")
    if isinstance(k, int) and not isinstance(k, bool) and k >= 0 and isinstance(t, (int, float)) and math.isfinite(t):
        return k, float(t)
    return None


class _Bounded(dict[int, Any]):
    """tick -> value, keeping the newest ``cap`` ticks."""

    def __init__(self, cap: int = 64):
        super().__init__()
        self.cap = cap

    def put(self, k: int, v: Any) -> None:
        self[k] = v
        if len(self) > self.cap:
            for old in sorted(self)[: len(self) - self.cap]:
                del self[old]

    def at_or_before(self, k: int) -> Any:
        if k in self:
            return self[k]
        best = max((j for j in self if j <= k), default=None)
        return self[best] if best is not None else None


class FoxgloveTap:
    """Received messages in, derived Foxglove messages out (:class:`Out`); see the module docstring.

    Not thread-safe: one thread feeds it (the recorder's writer thread, the bridge's loop).
    :attr:`wanted_attacks` names attacks whose parameters the tap does not know (started by
    command): the caller asks the adversary (``ctl/adversary`` ``{"op": "list"}``) and hands the
    reply's data to :meth:`attack_listing`.
    """

    def __init__(self, run: str, shape: Shape | None = None):
        self.run = run
        self.shape = shape or Shape()
        self.topics = (scene_topic(run), events_topic(run), metrics_topic(run))
        self.dt = self.shape.dt  # until a message tells
        self._dt_seen = False
        self.every = self._every()
        self.followers: set[int] = set(self.shape.followers or ())
        self.leaders: set[int] = set(self.shape.leaders or ())
        self._pending: dict[int, dict[int, wire.TelemetryMsg]] = {}
        self._pending_t: dict[int, float] = {}
        self._pending_ns: dict[int, int] = {}
        self._done_upto = -1
        self._leader: dict[int, _Bounded] = {}
        self._topo = _Bounded()
        self._topo_last: dict[str, Any] | None = None
        self._topo_raw: tuple[int, bytes] | None = None
        self._dropped_prev: dict[str, int] = {}
        self._attack: dict[int, _Bounded] = {}
        self._active: dict[int, list[str]] = {}
        self._attack_info: dict[str, dict[str, Any]] = dict(self.shape.attacks)
        # (agent, attack id) -> (tick, t) it was first seen in force; and its start not yet logged
        self._attack_start: dict[tuple[int, str], tuple[int, float]] = {}
        self._pending_start: dict[tuple[int, str], tuple[int, float, int, list[float]]] = {}  # tick, t, ns, y^a
        self.wanted_attacks: set[str] = set()
        self._status: dict[str, dict[str, float]] = {}
        self._graceful: set[str] = set()
        self._bad_last: dict[str, int] = {}
        self._bad_more: dict[str, int] = {}
        self._alarm_last: dict[int, float] = {}  # agent -> run time of its latest logged alarm
        self._alarm_more: dict[int, int] = {}
        self.samples = 0
        self.events = 0

    # ---- public --------------------------------------------------------------------------------
    def channels(self) -> list[ChannelSpec]:
        return channel_specs(self.run, self.shape)

    def feed(self, topic: str, payload: bytes, log_ns: int, obj: Any = None) -> list[Out]:
        """One received message (``obj``: its parsed JSON, if the caller has it)."""
        k = wire.parse_key(topic)
        if k is None or k.run != self.run:
            return []
        handler = self._HANDLERS.get(k.kind)
        if handler is None:
            return []
        if obj is None:
            try:
                obj = orjson.loads(payload)
            except orjson.JSONDecodeError:
                return self._bad(topic, "not JSON", log_ns)
        return handler(self, topic, payload, obj, log_ns)

    def liveliness(self, token: str, alive: bool, log_ns: int) -> list[Out]:
        """A liveliness change of ``phalanx/<run>/alive/<role>/<id>``."""
        k = wire.parse_key(token)
        if k is None or k.run != self.run or k.kind != "alive" or k.who is None:
            return []
        role, ident = k.who
        who = f"{role}/{ident}"
        name = _who(role, ident)
        if alive:
            self._graceful.discard(who)
            return self._event(log_ns, INFO, name, f"{name} joined", 0, 0)
        if who in self._graceful or role not in SWARM_ROLES:  # observers send no final message
            return self._event(log_ns, INFO, name, f"{name} left", 0, 0)
        return self._event(log_ns, ERROR, name, f"{name} left without its final message (killed or lost)", 0, 0)

    def attack_listing(self, listing: dict[str, Any], log_ns: int) -> list[Out]:
        """The adversary's ``list`` reply data: fills in the parameters of attacks started by command."""
        out: list[Out] = []
        for a in listing.get("attacks", []) or []:
            if isinstance(a, dict) and isinstance(a.get("id"), str):
                self._attack_info[a["id"]] = a
        now = listing.get("now_s")
        for key in list(self._pending_start):
            started_t = self._pending_start[key][1]
            if key[1] in self._attack_info or (isinstance(now, (int, float)) and now >= started_t):
                out += self._emit_start(key, log_ns)
        self.wanted_attacks = {aid for _agent, aid in self._pending_start if aid not in self._attack_info}
        return out

    def finish(self, log_ns: int) -> list[Out]:
        """The run is over: draw what is still waiting and log pending attack starts."""
        out: list[Out] = []
        for key in list(self._pending_start):
            out += self._emit_start(key, log_ns)
        for k in sorted(self._pending):
            out += self._emit_sample(k, log_ns)
        return out

    # ---- handlers ------------------------------------------------------------------------------
    def _every(self) -> int | None:
        if self.dt is None or not self.dt > 0:
            return None
        return sample_every(self.shape.sample_s, self.dt)

    def _learn_dt(self, tick: int, t: float) -> None:
        """dt from the first stamp with tick > 0 (t = tick·dt on every message): a run at another
        rate than the scenario's dt (realtime ``--rate``) is sampled on its own grid."""
        if not self._dt_seen and tick > 0 and t > 0:
            self._dt_seen = True
            self.dt = t / tick
            self.every = self._every()

    def _on_grid(self, tick: int) -> bool:
        return self.every is None or tick % self.every == 0

    def _telemetry(self, topic: str, payload: bytes, obj: Any, log_ns: int) -> list[Out]:
        ts = _ts(obj)
        alarmed = isinstance(obj, dict) and bool(obj.get("alarm_ticks"))
        if ts is not None:  # off the sample grid (or already drawn), and no alarm: nothing to decode
            self._learn_dt(*ts)
            if (not self._on_grid(ts[0]) or ts[0] <= self._done_upto) and not alarmed:
                return []
        try:
            m = wire.decode(payload, wire.TelemetryMsg)
        except wire.BadMessage as err:
            return self._bad(topic, str(err), log_ns)
        if self.shape.followers is not None and m.agent not in self.followers:
            return self._bad(topic, f"agent {m.agent} is not a follower of the scenario", log_ns)
        self._learn_dt(m.tick, m.t)
        events = self._alarm_events(m, log_ns) if m.alarm_ticks else []
        if not self._on_grid(m.tick) or m.tick <= self._done_upto:
            return events
        if self.shape.followers is None:
            self.followers.add(m.agent)
        self._pending.setdefault(m.tick, {})[m.agent] = m
        self._pending_t[m.tick] = m.t
        self._pending_ns.setdefault(m.tick, log_ns)  # when its first report arrived
        return events + self._drain(log_ns)

    def _alarm_events(self, m: wire.TelemetryMsg, log_ns: int) -> list[Out]:
        """A detector's alarms as log lines: the first at once, then at most one per agent per
        ALARM_LOG_EVERY_S of run time (with the count of those in between)."""
        ticks = m.alarm_ticks or []
        first = int(ticks[0])
        t_first = first * self.dt if self.dt else m.t
        last = self._alarm_last.get(m.agent)
        if last is not None and t_first - last < ALARM_LOG_EVERY_S:
            self._alarm_more[m.agent] = self._alarm_more.get(m.agent, 0) + len(ticks)
            return []
        more = self._alarm_more.pop(m.agent, 0)  # those after the previous line's, before this one
        self._alarm_more[m.agent] = len(ticks) - 1
        self._alarm_last[m.agent] = t_first
        stat = f"statistic {m.statistic:.4g}" if m.statistic is not None else "statistic –"
        thr = f" > {m.threshold:.4g}" if m.threshold is not None else ""
        what = "first alarm" if last is None else "alarm"
        tail = f"; {more} more since the previous line" if more else ""
        msg = f"{m.detector} {what} on agent {m.agent}'s innovation at t = {t_first:.3f} s ({stat}{thr}; {m.alarms} so far{tail})"
        return self._event(log_ns, WARNING, _who("agent", m.agent), msg, first, t_first)

    def _drain(self, log_ns: int) -> list[Out]:
        out: list[Out] = []
        for k in sorted(self._pending):
            waited = log_ns - self._pending_ns.get(k, log_ns)
            # complete: every follower's report and every leader's state of this very tick (a leader
            # behind its followers would otherwise be drawn, and measured against, an older tick)
            complete = set(self._pending[k]) >= self.followers and all(self._leader_has(ld, k) for ld in self.leaders)
            if self.shape.followers is None:  # learned: the swarm may have members not heard of yet
                complete = complete and waited >= LEARN_WAIT_NS
            if complete or waited > LATE_NS or len(self._pending) > PENDING_SAMPLES:
                out += self._emit_sample(k, log_ns)
            else:
                break
        return out

    def _leader_has(self, ld: int, k: int) -> bool:
        """Leader ``ld``'s tick ``k`` is here, or will never be (it is past the ticks kept)."""
        got = self._leader.get(ld)
        return got is not None and (k in got or min(got) > k)

    def _leader_msg(self, topic: str, payload: bytes, obj: Any, log_ns: int) -> list[Out]:
        ts = _ts(obj)
        if ts is None:
            return self._bad(topic, "no tick/t", log_ns)
        self._learn_dt(*ts)
        if not self._on_grid(ts[0]):
            return []
        try:
            m = wire.decode(payload, wire.LeaderMsg)
        except wire.BadMessage as err:
            return self._bad(topic, str(err), log_ns)
        if self.shape.leaders is not None and m.leader not in self.leaders:
            return self._bad(topic, f"leader {m.leader} is not a leader of the scenario", log_ns)
        self.leaders.add(m.leader)
        self._leader.setdefault(m.leader, _Bounded()).put(m.tick, (np.asarray(m.x, float), np.asarray(m.y, float)))
        return self._drain(log_ns)  # a sample may have been waiting for this leader's tick

    def _attack_msg(self, topic: str, payload: bytes, obj: Any, log_ns: int) -> list[Out]:
        ts = _ts(obj)
        agent: Any = obj.get("agent") if isinstance(obj, dict) else None  # unvalidated JSON
        if ts is not None and not self._on_grid(ts[0]) and obj.get("active") == self._active.get(agent):
            return []  # off the grid and nothing changed
        try:
            m = wire.decode(payload, wire.AttackMsg)
        except wire.BadMessage as err:
            return self._bad(topic, str(err), log_ns)
        if self.shape.followers is not None and m.agent not in self.followers:
            return self._bad(topic, f"agent {m.agent} is not a follower of the scenario", log_ns)
        self._attack.setdefault(m.agent, _Bounded()).put(m.tick, (list(m.active), list(m.ya)))
        before = self._active.get(m.agent, [])
        self._active[m.agent] = list(m.active)
        out: list[Out] = []
        for aid in m.active:
            if aid not in before:
                self._attack_start[(m.agent, aid)] = (m.tick, m.t)
                self._pending_start[(m.agent, aid)] = (m.tick, m.t, log_ns, list(m.ya))
                if aid in self._attack_info:
                    out += self._emit_start((m.agent, aid), log_ns)
                else:
                    self.wanted_attacks.add(aid)
        for aid in before:
            if aid not in m.active:
                out += self._emit_stop((m.agent, aid), m.tick, m.t, log_ns)
        for key, (_k, t0, _ns, _ya) in list(self._pending_start.items()):
            if m.t - t0 > LISTING_WAIT_S:
                out += self._emit_start(key, log_ns)
        return out

    def _emit_start(self, key: tuple[int, str], log_ns: int) -> list[Out]:
        pend = self._pending_start.pop(key, None)
        if pend is None:
            return []
        agent, aid = key
        if not any(k[1] == aid for k in self._pending_start):
            self.wanted_attacks.discard(aid)
        tick, t, first_ns, ya = pend
        info = self._attack_info.get(aid)
        what = describe_attack(info) if info is not None else "parameters unknown (not listed by the adversary)"
        msg = f"attack {aid} started on agent {agent} at t = {t:.3f} s: {what}; y^a = {_short(ya)}"
        return self._event(first_ns, WARNING, "adversary", msg, tick, t, log_ns=log_ns)

    def _emit_stop(self, key: tuple[int, str], tick: int, t: float, log_ns: int) -> list[Out]:
        out = self._emit_start(key, log_ns) if key in self._pending_start else []
        agent, aid = key
        info = self._attack_info.get(aid) or {}
        stop = info.get("stop_s")
        dt = self.dt or 0.0
        t0 = self._attack_start.get(key, (0, math.nan))[1]
        lasted = f" after {t - t0:.3f} s" if math.isfinite(t0) else ""
        if isinstance(stop, (int, float)) and -1e-9 <= t - stop < max(dt, 1e-9) + 1e-9:
            msg = f"attack {aid} on agent {agent} expired at t = {t:.3f} s{lasted} (its duration elapsed)"
        else:
            msg = f"attack {aid} on agent {agent} stopped at t = {t:.3f} s{lasted}"
        return out + self._event(log_ns, INFO, "adversary", msg, tick, t)

    def _topology(self, topic: str, payload: bytes, obj: Any, log_ns: int) -> list[Out]:
        if not topic.endswith("/topology"):
            return []
        ts = _ts(obj)
        if ts is None:
            return self._bad(topic, "no tick/t", log_ns)
        self._learn_dt(*ts)
        last = self._topo_last
        changed = (
            last is None
            or obj.get("topology") != last.get("topology")
            or obj.get("mode") != last.get("mode")
            or obj.get("loss") != last.get("loss")
        )
        if not (changed or self._on_grid(ts[0])):
            self._topo_raw = (ts[0], payload)  # the newest, decoded only if a sample needs it
            return []
        try:
            m = wire.decode(payload, wire.TopologyMsg)
        except wire.BadMessage as err:
            return self._bad(topic, str(err), log_ns)
        self._topo.put(m.tick, m)
        out: list[Out] = []
        if changed:
            self._topo_last = {"topology": m.topology, "mode": m.mode, "loss": dict(m.loss)}
            out += self._topology_events(last, m, log_ns)
        return out

    def _topology_events(self, last: dict[str, Any] | None, m: wire.TopologyMsg, log_ns: int) -> list[Out]:
        ev: list[tuple[int, str]] = []
        n = len(m.edges)
        if last is None:
            ev.append((INFO, f"topology {m.topology} ({m.mode}, {n} active links)"))
        else:
            if m.mode != last["mode"]:
                if m.mode == "forced":
                    ev.append((WARNING, f"topology forced to {m.topology} ({n} active links)"))
                elif m.mode == "partition":
                    ev.append((WARNING, f"network partitioned: {n} links of {m.topology} left active"))
                elif last["mode"] == "partition":
                    ev.append((INFO, f"partition healed: schedule resumed with {m.topology} ({n} active links)"))
                else:
                    ev.append((INFO, f"schedule resumed: {m.topology} ({n} active links)"))
            elif m.topology != last["topology"]:
                ev.append((INFO, f"topology {last['topology']} -> {m.topology} ({m.mode}, {n} active links)"))
            if m.loss != last["loss"]:
                lossy = {k: v for k, v in m.loss.items() if v}
                ev.append((WARNING, f"link loss set: {_short_loss(lossy)}") if lossy else (INFO, "link loss cleared"))
        out: list[Out] = []
        for level, msg in ev:
            out += self._event(log_ns, level, "netem", f"{msg} at t = {m.t:.3f} s", m.tick, m.t)
        return out

    def _status_msg(self, topic: str, payload: bytes, obj: Any, log_ns: int) -> list[Out]:
        try:
            m = wire.decode(payload, wire.StatusMsg)
        except wire.BadMessage as err:
            return self._bad(topic, str(err), log_ns)
        if m.role == "up":
            return []
        key = f"{m.role}/{m.ident}"
        name = _who(m.role, m.ident)
        prev = self._status.get(key)
        now = {"overrun": float(m.stats.get("overrun", 0.0)), "dropped_bad": float(m.counters.get("dropped_bad", 0))}
        self._status[key] = now
        out: list[Out] = []
        if prev is None:
            prev = {"overrun": 0.0, "dropped_bad": 0.0}
        if now["overrun"] >= 1.0 > prev["overrun"]:
            miss = m.stats.get("window_miss_ratio")
            cpu = m.stats.get("cpu_per_tick_ms")
            detail = (f": {100 * miss:.0f} % of deadlines missed in the last window" if miss is not None else "") + (
                f", {cpu:.2f} ms CPU per tick" if cpu is not None else ""
            )
            out += self._event(log_ns, WARNING, name, f"{name} overrun at t = {m.t:.3f} s{detail}", m.tick, m.t)
        elif now["overrun"] < 1.0 <= prev["overrun"]:
            out += self._event(log_ns, INFO, name, f"{name} keeps its rate again at t = {m.t:.3f} s", m.tick, m.t)
        if now["dropped_bad"] > prev["dropped_bad"]:
            d = int(now["dropped_bad"] - prev["dropped_bad"])
            out += self._event(
                log_ns,
                WARNING,
                name,
                f"{name} dropped {d} bad message{'s' if d != 1 else ''} ({int(now['dropped_bad'])} in all)",
                m.tick,
                m.t,
            )
        return out

    def _fault(self, topic: str, payload: bytes, obj: Any, log_ns: int) -> list[Out]:
        """A fault injected by command, or a process that died (phalanx up's ``faults``): one event."""
        try:
            m = wire.decode(payload, wire.FaultMsg)
        except wire.BadMessage as err:
            return self._bad(topic, str(err), log_ns)
        level = WARNING if m.op in ("kill", "died") and m.state in ("applied", "died") else INFO
        until = f" for {m.duration_s:g} s" if m.duration_s is not None and m.state == "applied" else ""
        text = f"fault {m.id}: {m.op} {m.target} {m.state}{until} at t = {m.t:.3f} s" + (
            f" ({m.detail})" if m.detail else ""
        )
        return self._event(log_ns, level, "phalanx up", text, 0, m.t)

    def _published(self, topic: str, payload: bytes, obj: Any, log_ns: int) -> list[Out]:
        k = wire.parse_key(topic)
        if k is not None and k.who is not None:
            self._graceful.add("/".join(k.who))
        return []

    _HANDLERS = {
        "telemetry": _telemetry,
        "leader": _leader_msg,
        "attack": _attack_msg,
        "netem": _topology,
        "status": _status_msg,
        "published": _published,
        "faults": _fault,
    }

    # ---- output --------------------------------------------------------------------------------
    def _event(
        self, stamp_ns: int, level: int, name: str, message: str, tick: int, t: float, *, log_ns: int | None = None
    ) -> list[Out]:
        self.events += 1
        data = orjson.dumps(log_entry(stamp_ns, level, name, message))
        pub = int(round(t * NS)) if math.isfinite(t) and 0 <= t < 1e9 else 0
        return [Out(self.topics[1], stamp_ns if log_ns is None else log_ns, pub, min(max(tick, 0), 2**32 - 1), data)]

    def _bad(self, topic: str, reason: str, log_ns: int) -> list[Out]:
        last = self._bad_last.get(topic)
        if last is not None and log_ns - last < BAD_LOG_EVERY_NS:
            self._bad_more[topic] = self._bad_more.get(topic, 0) + 1
            return []
        self._bad_last[topic] = log_ns
        more = self._bad_more.pop(topic, 0)
        tail = f" (+{more} more since the last report)" if more else ""
        msg = f"dropped a bad message on {topic}: {reason[:200]}{tail}"
        return self._event(log_ns, WARNING, "phalanx", msg, 0, math.nan)

    def _sample(self, k: int) -> Sample | None:
        have = self._pending.get(k, {})
        ids = sorted(have)
        if not ids:
            return None
        p = len(have[ids[0]].y)
        rows = [have[i] for i in ids if len(have[i].y) == p and len(have[i].yh) == p]
        ids = [m.agent for m in rows]
        lids = sorted(self.leaders)
        xs, ys = [], []
        for ld in lids:
            got = self._leader.get(ld)
            v = got.at_or_before(k) if got is not None else None
            if v is None:  # no state of this leader yet: the sample cannot be placed
                return None
            xs.append(v[0])
            ys.append(v[1])
        if self.shape.gammas is not None:
            g = np.array([self.shape.gammas.get(ld, 0.0) for ld in lids])
        else:
            g = np.full(len(lids), 1.0 / max(1, len(lids)))
        r = len(rows[0].zeta)
        s = Sample(
            tick=k,
            t=self._pending_t[k],
            ids=ids,
            y=np.array([m.y for m in rows], float),
            yh=np.array([m.yh for m in rows], float),
            zeta=np.array([m.zeta if len(m.zeta) == r else [math.nan] * r for m in rows], float),
            ya_hat=np.array([(m.ya_hat + [math.nan] * p)[:p] for m in rows], float),
            leader_ids=lids,
            leader_x=np.array(xs, float).reshape(len(lids), -1) if lids else np.zeros((0, r)),
            leader_y=np.array(ys, float).reshape(len(lids), -1) if lids else np.zeros((0, p)),
            gammas=g,
            C0=self.shape.C0 if self.shape.C0 is not None and self.shape.C0.shape == (p, r) else None,
        )
        if s.leader_y.shape[1] != p or s.leader_x.shape[1] != r:
            return None
        for i in ids:
            a = self._attack.get(i)
            v = a.at_or_before(k) if a is not None else None
            if v is not None:
                s.attacked[i], s.ya[i] = v
        topo = self._topo.at_or_before(k)
        raw = self._topo_raw
        if raw is not None and raw[0] <= k and (topo is None or raw[0] > topo.tick):
            try:
                topo = wire.decode(raw[1], wire.TopologyMsg)
            except wire.BadMessage:
                pass
        if topo is not None:
            s.topology = topo.topology
            active = _edge_set(topo.edges)
            lost = set()
            for key, c in topo.dropped.items():
                if c > self._dropped_prev.get(key, 0):
                    j, _, i = key.partition("->")
                    try:
                        lost.add((int(j), int(i)))
                    except ValueError:
                        pass
            self._dropped_prev = dict(topo.dropped)
            s.active = sorted(active)
            s.dropped = sorted(lost | (set(self.shape.graph_union) - active))
        return s

    def _emit_sample(self, k: int, log_ns: int) -> list[Out]:
        s = self._sample(k)
        self._pending.pop(k, None)
        t = self._pending_t.pop(k, 0.0)
        self._pending_ns.pop(k, None)
        self._done_upto = max(self._done_upto, k)
        for older in [j for j in self._pending if j < k]:
            self._pending.pop(older, None)
        if s is None:
            return []
        self.samples += 1
        pub = int(round(t * NS)) if 0 <= t < 1e9 else 0
        seq = min(k, 2**32 - 1)
        return [
            Out(self.topics[0], log_ns, pub, seq, orjson.dumps(scene_update(s, log_ns))),
            Out(self.topics[2], log_ns, pub, seq, orjson.dumps(metrics_row(s))),
        ]


def _who(role: str, ident: Any) -> str:
    return f"{role} {ident}" if role in ("agent", "leader") else str(role)


def _short_loss(loss: dict[str, float]) -> str:
    items = sorted(loss.items())
    shown = ", ".join(f"{k} p={v:g}" for k, v in items[:6])
    return shown + (f" (+{len(items) - 6} more)" if len(items) > 6 else "")


# --------------------------------------------------------------------------------------------
# A Foxglove/Lichtblick layout for these channels


def layout(run: str, followers: list[int], p: int = 2) -> dict[str, Any]:
    """A layout (Foxglove "Import layout", Lichtblick too): the 3D scene, E(t) and the estimator
    error, per-agent ‖e_i‖, y^a vs ŷ^a per agent (first component), the events log."""
    mt = metrics_topic(run)

    def path(field_name: str, label: str) -> dict[str, Any]:
        return {"value": f"{mt}.{field_name}", "enabled": True, "timestampMethod": "receiveTime", "label": label}

    def plot(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "foxglovePanelTitle": title,
            "paths": paths,
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "showLegend": True,
            "legendDisplay": "floating",
            "isSynced": True,
            "xAxisVal": "timestamp",
        }

    attack_paths = []
    for i in followers:
        attack_paths.append(path(f"ya_{i}_0", f"y^a_{i}[0]"))
        attack_paths.append(path(f"ya_hat_{i}_0", f"ŷ^a_{i}[0]"))
    config = {
        "3D!phalanx": {
            "foxglovePanelTitle": f"Formation ({run})",
            "followMode": "follow-none",
            "followTf": FRAME,
            "cameraState": {
                "perspective": False,
                "distance": 60.0,
                "phi": 0.0,
                "thetaOffset": 0.0,
                "target": [0, 0, 0],
                "targetOffset": [0, 0, 0],
                "targetOrientation": [0, 0, 0, 1],
                "fovy": 45,
                "near": 0.5,
                "far": 5000,
            },
            "scene": {"enableStats": False, "backgroundColor": "#15181d", "labelScaleFactor": 1},
            "layers": {
                "grid": {
                    "layerId": "foxglove.Grid",
                    "visible": True,
                    "frameId": FRAME,
                    "size": 60,
                    "divisions": 30,
                    "lineWidth": 1,
                    "color": "#ffffff20",
                    "position": [0, 0, 0],
                    "rotation": [0, 0, 0],
                    "order": 1,
                }
            },
            "topics": {scene_topic(run): {"visible": True}},
            "transforms": {},
        },
        "Plot!E": plot("E(t) and estimator error", [path("E", "E"), path("estimator_error", "estimator error")]),
        "Plot!errors": plot("per-agent tracking error ‖e_i‖", [path(f"e_{i}", f"‖e_{i}‖") for i in followers]),
        "Plot!attacks": plot("attack y^a vs estimate ŷ^a (first component)", attack_paths),
        "RosOut!events": {
            "foxglovePanelTitle": "Events",
            "topicToRender": events_topic(run),
            "searchTerms": [],
            "minLogLevel": 1,
        },
    }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": {"direction": "column", "first": "3D!phalanx", "second": "RosOut!events", "splitPercentage": 70},
            "second": {
                "direction": "column",
                "first": "Plot!E",
                "second": {
                    "direction": "column",
                    "first": "Plot!errors",
                    "second": "Plot!attacks",
                    "splitPercentage": 50,
                },
                "splitPercentage": 34,
            },
            "splitPercentage": 55,
        },
    }
