"""The scenario a user writes: agents, leaders, graphs, schedule, attacks, controller and timing.

A scenario is plain data (pydantic v2), read from YAML or JSON or named by a shipped preset
(``paper-case1``, ``paper-case2``, ``stable-agents``). Shapes are checked here, once, with the
field path in every message (``followers[3].A: expected 3x3, got 3x2``); the code that applies a
scenario lives in :mod:`phalanx.core.design` and :mod:`phalanx.core.simulate`.

Conventions: an edge ``[j, i]`` or ``[j, i, w]`` means *i receives from j* (j→i) with weight w
(default 1). ``j`` may be a follower or a leader id; ``i`` must be a follower.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from phalanx.core.attack import AttackSignal, check_signal
from phalanx.core.errors import ScenarioError
from phalanx.core.network import Network, check_network, network_nodes

Matrix = list[list[float]]
Vector = list[float]
# the built-in methods (phalanx.core.methods), in the order reports list them; any installed method
# or module:Class is a valid controller.method (phalanx.core.components)
METHODS: tuple[str, ...] = ("resilient", "paper", "no-compensation", "standard")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------------------------
# Gains and design options


class K1Design(_Model):
    """How K1 is designed when not given: pole placement or LQR."""

    method: Literal["place", "lqr"] = "place"
    poles: list[float] | None = Field(None, description="closed-loop poles of A+B K1 (real); default -1-i spread")
    Q: Matrix | None = Field(None, description="LQR state weight (default I)")
    R: Matrix | None = Field(None, description="LQR input weight (default I)")


class FollowerGains(_Model):
    """Explicit gains; any left out are designed."""

    K1: Matrix | None = None
    L: Matrix | None = Field(None, description="observer gain of (ResilientObserver)")
    M: Matrix | None = Field(None, description="attack-estimator gain of (SensorAdaptive)")
    N: list[Matrix] | None = Field(None, description="internal-model gains N_1..N_d of the resilient estimator")
    L_im: Matrix | None = Field(None, description="observer gain used with the internal model")
    M_im: Matrix | None = Field(None, description="M used with the internal model")
    L_std: Matrix | None = Field(None, description="observer gain of the standard method")


class Follower(_Model):
    """A follower (FollowerDynamics) with its formation generator (FormationDynamics)."""

    id: int
    A: Matrix
    B: Matrix
    C: Matrix
    Ah: Matrix = Field(description="formation generator A_hi")
    Ch: Matrix = Field(description="formation output C_hi")
    h0: Vector | None = None
    x0: Vector | None = None
    xhat0: Vector | None = None
    ya_hat0: Vector | None = Field(None, description="initial attack estimate")
    eps_hat0: Vector | None = Field(None, description="initial adaptive gain (paper method)")
    zeta0: Vector | None = Field(None, description="initial leader estimate")
    gains: FollowerGains = FollowerGains()
    K1_design: K1Design | None = None
    observer_poles: list[float] | None = None


class Leader(_Model):
    """A leader (LeaderDynamics); all leaders share A0, C0."""

    id: int
    x0: Vector
    gamma: float | None = Field(None, gt=0, description="containment weight; default 1/M")


class Topology(_Model):
    """A communication graph; edges [from, to] or [from, to, weight]."""

    edges: list[list[float]] = Field(default_factory=list)
    connected: bool | None = Field(None, description="declare membership of Ξ_c; checked. Default: classified.")


class GeneratedSchedule(_Model):
    """A seeded random schedule with average dwell time tau_a and disconnected share <= pi."""

    topologies: list[str]
    tau_a: float = Field(gt=0)
    pi: float = Field(ge=0)
    seed: int = 0


class Schedule(_Model):
    """σ(t): explicit (topology, duration) segments that repeat, or generated."""

    segments: list[tuple[str, float]] | None = None
    repeat: bool = True
    generate: GeneratedSchedule | None = None


class Attack(_Model):
    """y^a_i(t) injected into agent i's sensor between start_s and stop_s (SensorFDIModel); the
    signal is ``{kind, ...params}``, validated by the attack component ``kind`` names
    (:mod:`phalanx.core.attack`)."""

    agent: int
    signal: AttackSignal
    start_s: float = Field(0.0, ge=0)
    stop_s: float | None = None


class K0Design(_Model):
    """Design inputs of Theorem 1: K0 = κ0 P0^{-1} C0^T R0^{-1}."""

    kappa0: float = Field(2.0, gt=0)
    R0: Matrix | None = None
    Q0: Matrix | None = None
    epsilon: float = Field(6.0, gt=0)
    P_max: float = Field(10.0, gt=0, description="bound λ_max(P0) <= P_max that makes 'minimise β' well-posed")


class InternalModel(_Model):
    """The attack model the resilient estimator carries (MATH.md §4): a polynomial of ``degree``
    (a chain of ``degree`` integrators behind ŷ^a) plus one oscillator per frequency. An attack
    inside the model is rejected exactly; the certificate's ``attack_response`` gives the gain
    at every other frequency."""

    degree: int = Field(1, ge=0, le=4, description="polynomial degree: 0 bias, 1 ramp, 2 parabola, ...")
    frequencies_hz: list[float] = Field(
        default_factory=list, description="sinusoid frequencies (Hz) the estimator rejects exactly"
    )

    @field_validator("frequencies_hz")
    @classmethod
    def _freqs(cls, v: list[float]) -> list[float]:
        for f in v:
            if not (math.isfinite(f) and f > 0):
                raise ValueError(f"frequencies must be finite and > 0 Hz, got {f}")
        if len(set(v)) != len(v):
            raise ValueError("frequencies must be distinct")
        return v

    @property
    def blocks(self) -> int:
        """p-sized states behind ŷ^a: ``degree`` rates and two per oscillator."""
        return self.degree + 2 * len(self.frequencies_hz)


class Controller(_Model):
    method: str = Field(
        "resilient",
        description="the controller: an installed method (`phalanx components`: resilient, paper, no-compensation, "
        "standard, and any a package registers) or module:Class",
    )
    params: dict[str, Any] = Field(
        default_factory=dict, description="the method's own parameters (its Params model; see `phalanx components`)"
    )
    K0: Matrix | None = Field(None, description="explicit K0; else designed (Theorem 1)")
    K0_design: K0Design = K0Design()
    internal_model_degree: int = Field(
        1, ge=1, le=4, description="shorthand for internal_model: {degree: d} (polynomial attacks only)"
    )
    internal_model: InternalModel | None = Field(
        None, description="the resilient estimator's attack model: polynomial degree and sinusoid frequencies"
    )
    theta0: float = Field(1.0, gt=0, description="ϑ_j(t) = exp(-theta0 t) (paper method)")
    paper_P: Literal["auto", "lyapunov", "identity"] = Field(
        "auto",
        description="P_i of (SensorCompensationSignal): the certified LMI solution when one "
        "exists (auto), else the Lyapunov solution of A_ρ",
    )

    @model_validator(mode="before")
    @classmethod
    def _mirror_degree(cls, data: Any) -> Any:
        # internal_model_degree mirrors internal_model.degree, so a dumped scenario reads back
        im = data.get("internal_model") if isinstance(data, dict) else None
        if isinstance(im, dict) and "internal_model_degree" not in data and isinstance(im.get("degree", 1), int):
            data = {**data, "internal_model_degree": max(1, min(4, im.get("degree", 1)))}
        return data

    @model_validator(mode="after")
    def _one_internal_model(self) -> Controller:
        im = self.internal_model
        if im is not None and self.internal_model_degree != max(1, im.degree):
            raise ValueError(
                f"internal_model_degree = {self.internal_model_degree} contradicts "
                f"internal_model.degree = {im.degree}; give one"
            )
        if im is not None and im.blocks == 0:
            raise ValueError(
                "internal_model: degree 0 without frequencies is no internal model (that is method 'no-compensation')"
            )
        return self

    @property
    def attack_model(self) -> InternalModel:
        """The internal model in force: ``internal_model``, else ``{degree: internal_model_degree}``."""
        if self.internal_model is not None:
            return self.internal_model
        return InternalModel(degree=self.internal_model_degree)


class NoiseLevel(_Model):
    """Gaussian sensor noise v_k ~ N(0, R) added to y_i(t_k) at every tick: give ``std`` (R =
    diag(std²)) or the covariance ``R`` (p×p, positive definite)."""

    std: Vector | None = Field(None, description="per-output standard deviation (R = diag(std^2))")
    R: Matrix | None = Field(None, description="the p×p covariance (positive definite)")


class SensorNoise(NoiseLevel):
    """Measurement noise on the followers' sensors (the paper has none): y^c_i(t_k) = y_i(t_k) + v_ik
    + y^a_i(t_k), v_ik ~ N(0, R_i), drawn per tick as a pure function of (seed, ``noise/<i>``, k)
    (:mod:`phalanx.core.draws`), so the simulator and an agent process add the same numbers. The
    level at the top applies to every follower; ``agents`` overrides it per follower id (a
    follower in neither has no noise)."""

    seed: int | None = Field(None, description="the draws' seed (default: the scenario's seed)")
    agents: dict[int, NoiseLevel] = Field(default_factory=dict, description="follower id -> its own level")


class DetectorSpec(_Model):
    """A residual detector run by every follower on its innovation ỹ_k (:mod:`phalanx.core.detector`)."""

    kind: str = Field(
        description="an installed detector (`phalanx components detectors`: chi2, cusum, and any a package "
        "registers) or module:Class"
    )
    params: dict[str, Any] = Field(default_factory=dict, description="the detector's own parameters (its Params model)")
    start_s: float = Field(
        0.0, ge=0, description="armed from this time on (the initial estimation transient is not an attack)"
    )
    covariance: Matrix | None = Field(
        None,
        description="the innovation covariance Σ (p×p, every follower); default: each follower's own, "
        "computed from its sampled loop and its sensor noise",
    )


class Timing(_Model):
    dt: float = Field(0.001, gt=0)
    duration_s: float = Field(20.0, gt=0)
    sample_s: float = Field(0.01, gt=0)  # shorter than dt: every tick (sample_period)


def sample_period(sample_s: float, dt: float) -> float:
    """The period a run samples at: ``sample_s``, or every tick when a tick is longer (dt > sample_s).

    One rule for ``phalanx simulate``, sweeps and ``phalanx up``: a scenario or a sweep with a
    coarse dt, ``simulate --dt``, or a realtime ``--rate`` (``--rate auto`` may pick 20 Hz) can make
    a tick longer than the sample period asked for; the run then samples every tick."""
    return max(sample_s, dt)


def sample_every(sample_s: float, dt: float) -> int:
    """The sample grid in ticks: every ``round(sample_s / dt)``-th tick, every tick when dt is longer
    than ``sample_s`` (:func:`sample_period`)."""
    return max(1, int(round(sample_s / dt)))


class LeaderDynamics(_Model):
    A0: Matrix
    C0: Matrix


class Scenario(_Model):
    """A whole scenario. ``description`` and ``notes`` are free text for the preset's choices."""

    name: str = "scenario"
    description: str = ""
    notes: list[str] = Field(default_factory=list)
    leader_dynamics: LeaderDynamics
    leaders: list[Leader]
    followers: list[Follower]
    topologies: dict[str, Topology]
    schedule: Schedule
    attacks: list[Attack] = Field(default_factory=list)
    controller: Controller = Controller()
    K1_design: K1Design = K1Design()
    timing: Timing = Timing()
    network: Network = Field(
        default_factory=Network, description="network impairments (loss, delay, partitions), drawn with `seed`"
    )
    seed: int = 0
    sensor_noise: SensorNoise | None = Field(None, description="Gaussian measurement noise (none by default)")
    detector: DetectorSpec | None = Field(None, description="a residual detector on every follower (none by default)")
    # the file or preset it was read from (not a field: errors found later name it too)
    _source: str | None = PrivateAttr(None)

    @property
    def source(self) -> str | None:
        return self._source

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return v.strip() or "scenario"

    # ---- convenient views (arrays) -------------------------------------------------------
    @property
    def follower_ids(self) -> list[int]:
        return [f.id for f in self.followers]

    @property
    def leader_ids(self) -> list[int]:
        return [k.id for k in self.leaders]

    def follower(self, agent_id: int) -> Follower:
        for f in self.followers:
            if f.id == agent_id:
                return f
        raise ScenarioError("", f"no follower with id {agent_id}")

    def gammas(self) -> np.ndarray:
        """Containment weights γ_k (default 1/M), normalised to sum 1."""
        g = np.array([k.gamma if k.gamma is not None else 1.0 for k in self.leaders])
        normalised: np.ndarray = g / g.sum()
        return normalised


# --------------------------------------------------------------------------------------------
# Shape and reference checks, with field paths


def _arr(path: str, value: Any, ndim: int) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (ValueError, TypeError):
        raise ScenarioError(path, "rows of different lengths (not a matrix)") from None
    if ndim == 2 and a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 0)
    if a.ndim != ndim:
        kind = "matrix" if ndim == 2 else "vector"
        raise ScenarioError(path, f"expected a {kind}, got {a.ndim}-d data")
    if not np.all(np.isfinite(a)):
        raise ScenarioError(path, "contains NaN or inf")
    return a


def _shape(path: str, value: Any, rows: int | None, cols: int | None) -> np.ndarray:
    a = _arr(path, value, 2)
    r, c = a.shape
    if (rows is not None and r != rows) or (cols is not None and c != cols):
        want = f"{rows if rows is not None else '?'}x{cols if cols is not None else '?'}"
        raise ScenarioError(path, f"expected {want}, got {r}x{c}")
    return a


def _vec(path: str, value: Any, n: int) -> np.ndarray:
    a = _arr(path, value, 1)
    if a.size != n:
        raise ScenarioError(path, f"expected length {n}, got {a.size}")
    return a


def check_scenario(sc: Scenario) -> None:
    """Check every shape, id and reference of a parsed scenario.

    Raises
    ------
    ScenarioError
        Naming the first offending field path.
    """
    A0 = _arr("leader_dynamics.A0", sc.leader_dynamics.A0, 2)
    if A0.shape[0] != A0.shape[1] or A0.shape[0] == 0:
        raise ScenarioError("leader_dynamics.A0", f"expected a square matrix, got {A0.shape[0]}x{A0.shape[1]}")
    r = A0.shape[0]
    C0 = _shape("leader_dynamics.C0", sc.leader_dynamics.C0, None, r)
    p = C0.shape[0]
    if p == 0:
        raise ScenarioError("leader_dynamics.C0", "has no rows (the output size p must be >= 1)")
    if not sc.followers:
        raise ScenarioError("followers", "the swarm is empty: give at least one follower")
    if not sc.leaders:
        raise ScenarioError("leaders", "give at least one leader")
    ids: dict[int, str] = {}
    for k, ld in enumerate(sc.leaders):
        if ld.id in ids:
            raise ScenarioError(f"leaders[{k}].id", f"duplicate id {ld.id} (also {ids[ld.id]})")
        ids[ld.id] = f"leaders[{k}]"
        _vec(f"leaders[{k}].x0", ld.x0, r)
    for i, f in enumerate(sc.followers):
        base = f"followers[{i}]"
        if f.id in ids:
            raise ScenarioError(f"{base}.id", f"duplicate id {f.id} (also {ids[f.id]})")
        ids[f.id] = base
        A = _arr(f"{base}.A", f.A, 2)
        if A.shape[0] != A.shape[1] or A.shape[0] == 0:
            raise ScenarioError(f"{base}.A", f"expected a square matrix, got {A.shape[0]}x{A.shape[1]}")
        n = A.shape[0]
        B = _shape(f"{base}.B", f.B, n, None)
        m = B.shape[1]
        if m == 0:
            raise ScenarioError(f"{base}.B", "has no columns (no input)")
        C = _arr(f"{base}.C", f.C, 2)
        if C.shape[1] != n:
            raise ScenarioError(f"{base}.C", f"expected {C.shape[0]}x{n}, got {C.shape[0]}x{C.shape[1]}")
        if C.shape[0] != p:
            raise ScenarioError(
                f"{base}.C", f"has {C.shape[0]} outputs but the leader's C0 has {p} (all outputs share p)"
            )
        Ah = _arr(f"{base}.Ah", f.Ah, 2)
        if Ah.shape[0] != Ah.shape[1] or Ah.shape[0] == 0:
            raise ScenarioError(f"{base}.Ah", f"expected a square matrix, got {Ah.shape[0]}x{Ah.shape[1]}")
        nh = Ah.shape[0]
        _shape(f"{base}.Ch", f.Ch, p, nh)
        for name, size in (("h0", nh), ("x0", n), ("xhat0", n), ("ya_hat0", p), ("eps_hat0", p), ("zeta0", r)):
            v = getattr(f, name)
            if v is not None:
                _vec(f"{base}.{name}", v, size)
        g = f.gains
        for name, rows, cols in (
            ("K1", m, n),
            ("L", n, p),
            ("M", p, p),
            ("L_im", n, p),
            ("M_im", p, p),
            ("L_std", n, p),
        ):
            v = getattr(g, name)
            if v is not None:
                _shape(f"{base}.gains.{name}", v, rows, cols)
        if g.N is not None:
            for k, Nk in enumerate(g.N):
                _shape(f"{base}.gains.N[{k}]", Nk, p, p)
        for where, d in ((f"{base}.K1_design", f.K1_design), ("K1_design", sc.K1_design)):
            if d is None:
                continue
            if d.poles is not None and where != "K1_design" and len(d.poles) != n:
                raise ScenarioError(f"{where}.poles", f"expected {n} poles, got {len(d.poles)}")
            if d.Q is not None:
                _shape(f"{where}.Q", d.Q, n if where != "K1_design" else None, n if where != "K1_design" else None)
            if d.R is not None:
                _shape(f"{where}.R", d.R, m if where != "K1_design" else None, m if where != "K1_design" else None)
        if f.observer_poles is not None:
            _arr(f"{base}.observer_poles", f.observer_poles, 1)
    follower_ids = {f.id for f in sc.followers}
    if not sc.topologies:
        raise ScenarioError("topologies", "give at least one topology")
    for name, topo in sc.topologies.items():
        seen: set[tuple[int, int]] = set()
        for e, edge in enumerate(topo.edges):
            path = f"topologies.{name}.edges[{e}]"
            if len(edge) not in (2, 3):
                raise ScenarioError(path, f"expected [from, to] or [from, to, weight], got {len(edge)} numbers")
            if not all(math.isfinite(v) for v in edge):
                raise ScenarioError(path, "contains NaN or inf")
            if edge[0] != int(edge[0]) or edge[1] != int(edge[1]):
                raise ScenarioError(path, "agent ids must be integers")
            j, i = int(edge[0]), int(edge[1])
            if j not in ids:
                raise ScenarioError(path, f"edge from agent {j}, which does not exist")
            if i not in follower_ids:
                what = "a leader (leaders have no incoming edges)" if i in ids else "which does not exist"
                raise ScenarioError(path, f"edge to agent {i}, {what}")
            if i == j:
                raise ScenarioError(path, f"self-loop on agent {i}")
            w = edge[2] if len(edge) == 3 else 1.0
            if w <= 0:
                raise ScenarioError(path, f"weight must be > 0, got {w}")
            if (j, i) in seen:
                raise ScenarioError(path, f"duplicate edge {j}->{i}")
            seen.add((j, i))
    s = sc.schedule
    if (s.segments is None) == (s.generate is None):
        raise ScenarioError("schedule", "give exactly one of 'segments' or 'generate'")
    if s.segments is not None:
        if not s.segments:
            raise ScenarioError("schedule.segments", "is empty")
        for k, (name, dur) in enumerate(s.segments):
            if name not in sc.topologies:
                raise ScenarioError(
                    f"schedule.segments[{k}]", f"unknown topology '{name}' (known: {', '.join(sc.topologies)})"
                )
            if not math.isfinite(dur) or dur <= 0:
                raise ScenarioError(f"schedule.segments[{k}]", f"duration must be > 0 s, got {dur}")
            if round(dur / sc.timing.dt) < 1:
                raise ScenarioError(
                    f"schedule.segments[{k}]", f"duration {dur} s is shorter than dt = {sc.timing.dt} s"
                )
    if s.generate is not None:
        if not s.generate.topologies:
            raise ScenarioError("schedule.generate.topologies", "is empty")
        for k, name in enumerate(s.generate.topologies):
            if name not in sc.topologies:
                raise ScenarioError(f"schedule.generate.topologies[{k}]", f"unknown topology '{name}'")
    for a, att in enumerate(sc.attacks):
        base = f"attacks[{a}]"
        if att.agent not in follower_ids:
            raise ScenarioError(f"{base}.agent", f"no follower with id {att.agent}")
        if att.stop_s is not None and att.stop_s <= att.start_s:
            raise ScenarioError(f"{base}.stop_s", f"must be after start_s = {att.start_s}")
        check_signal(f"{base}.signal", att.signal, p)
    c = sc.controller
    if c.K0 is not None:
        _shape("controller.K0", c.K0, r, p)
    if c.K0_design.R0 is not None:
        _shape("controller.K0_design.R0", c.K0_design.R0, p, p)
    if c.K0_design.Q0 is not None:
        _shape("controller.K0_design.Q0", c.K0_design.Q0, r, r)
    t = sc.timing
    for name in ("dt", "duration_s", "sample_s"):
        if not math.isfinite(getattr(t, name)):
            raise ScenarioError(f"timing.{name}", "must be finite")
    topologies = {name: topo.edges for name, topo in sc.topologies.items()}
    check_network(sc.network, network_nodes(follower_ids, sc.leader_ids, topologies), dt=t.dt)
    check_sensing(sc, p)


def _covariance(path: str, level: NoiseLevel, p: int) -> None:
    if level.std is not None and level.R is not None:
        raise ScenarioError(path, "give one of 'std' or 'R'")
    if level.std is not None:
        std = _vec(f"{path}.std", level.std, p)
        if np.any(std < 0):
            raise ScenarioError(f"{path}.std", "must be >= 0")
    if level.R is not None:
        check_covariance(f"{path}.R", level.R, p)


def check_covariance(path: str, value: Any, p: int) -> np.ndarray:
    """A p×p symmetric positive definite matrix, or a ScenarioError naming ``path``."""
    R = _shape(path, value, p, p)
    if not np.allclose(R, R.T, rtol=1e-9, atol=1e-12):
        raise ScenarioError(path, "is not symmetric")
    if np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 0:
        raise ScenarioError(path, f"is not positive definite (smallest eigenvalue {np.linalg.eigvalsh(R).min():.3g})")
    return R


def check_sensing(sc: Scenario, p: int) -> None:
    """The sensor noise's levels (sizes, signs, positive definiteness) and the detector: found,
    its parameters valid (:func:`phalanx.core.detector.check_spec`), its covariance p×p and
    positive definite."""
    sn = sc.sensor_noise
    if sn is not None:
        _covariance("sensor_noise", sn, p)
        follower_ids = set(sc.follower_ids)
        for i, level in sn.agents.items():
            if i not in follower_ids:
                raise ScenarioError(f"sensor_noise.agents.{i}", f"no follower with id {i}")
            _covariance(f"sensor_noise.agents.{i}", level, p)
    det = sc.detector
    if det is not None:
        from phalanx.core.detector import check_spec

        check_spec(det.kind, det.params)
        if det.covariance is not None:
            check_covariance("detector.covariance", det.covariance, p)
        else:
            for i in sc.follower_ids:  # Σ ⪰ R_i: a follower without noise on every output has no Σ⁻¹
                mine: NoiseLevel | None = sn.agents.get(i, sn) if sn is not None else None
                std = None if mine is None else mine.std
                noisy = mine is not None and (mine.R is not None or (std is not None and min(std) > 0))
                if not noisy:
                    raise ScenarioError(
                        "detector",
                        f"follower {i} has no sensor noise on every output: its innovation covariance is singular "
                        "(give sensor_noise for it, or detector.covariance)",
                    )


# --------------------------------------------------------------------------------------------
# Loading


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def error_message(e: Mapping[str, Any]) -> str:
    """One of pydantic's errors (an item of ``ValidationError.errors()``) in the words Phalanx uses
    for it: a validator's own text without pydantic's "Value error, " prefix."""
    kind, msg = e.get("type", ""), str(e.get("msg", "invalid"))
    if kind == "extra_forbidden":
        return "unknown field"
    if kind == "missing":
        return "field required"
    return msg.removeprefix("Value error, ") if kind == "value_error" else msg


def format_validation_error(err: ValidationError) -> tuple[str, str]:
    """The first error of a pydantic ValidationError as (field path, message)."""
    first = err.errors()[0]
    loc = tuple(first["loc"])
    msg = error_message(first)
    more = len(err.errors()) - 1
    if more:
        msg += f" (and {more} more problem{'s' if more > 1 else ''})"
    return _loc(loc), msg


def scenario_from_dict(data: Any, source: str | None = None, *, base_dir: str | Path | None = None) -> Scenario:
    """Validate plain data as a scenario (schema, shapes, references); a relative file an attack
    names (the replay's recording) is taken relative to ``base_dir``, the scenario file's folder."""
    if not isinstance(data, dict):
        raise ScenarioError("", f"a scenario must be a mapping, got {type(data).__name__}", source)
    try:
        ctx = {"scenario_dir": str(base_dir)} if base_dir is not None else None
        sc = Scenario.model_validate(data, context=ctx)
    except ValidationError as err:
        path, msg = format_validation_error(err)
        raise ScenarioError(path, msg, source) from None
    try:
        check_scenario(sc)
    except ScenarioError as err:
        raise ScenarioError(err.path, err.message, source) from None
    sc._source = source
    return sc


def preset_names() -> list[str]:
    files = resources.files("phalanx.core.presets")
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".yaml"))


def load_scenario(ref: str | Path) -> Scenario:
    """Load a scenario from a preset name, a YAML file or a JSON file.

    Raises
    ------
    ScenarioError
        For an unknown preset, an unreadable file, a syntax error or a validation error.
    """
    ref = str(ref)
    path = Path(ref)
    if path.suffix.lower() in {".yaml", ".yml", ".json"} or path.exists() or "/" in ref:
        source = ref
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ScenarioError("", "no such file", source) from None
        except (OSError, UnicodeDecodeError) as err:
            raise ScenarioError("", f"cannot read file ({err.__class__.__name__}: {err})", source) from None
    else:
        source = ref
        if ref not in preset_names():
            raise ScenarioError(
                "", f"unknown preset (presets: {', '.join(preset_names())}; or give a .yaml/.json file)", source
            )
        text = resources.files("phalanx.core.presets").joinpath(f"{ref}.yaml").read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            data = yaml.safe_load(text)
    except json.JSONDecodeError as err:
        raise ScenarioError(
            "", f"JSON syntax error at line {err.lineno}, column {err.colno}: {err.msg}", source
        ) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ScenarioError("", f"YAML syntax error{where}: {problem}", source) from None
    # a file an attack names (the replay's recording) is relative to the scenario file, not the cwd
    base = path.resolve().parent if path.suffix.lower() in {".yaml", ".yml", ".json"} or path.exists() else None
    return scenario_from_dict(data, source, base_dir=base)


# the signal models by their former names (``ReplaySignal``, ...): each is now its attack
# component's Params (phalanx.core.attack_kinds), found through the registry like any other
_FORMER_SIGNAL_MODELS = {
    "RampSignal": "ramp",
    "BiasSignal": "bias",
    "SineSignal": "sine",
    "PolynomialSignal": "polynomial",
    "RandomWalkSignal": "random_walk",
    "NoSignal": "none",
    "ReplaySignal": "replay",
}


def __getattr__(name: str) -> Any:
    kind = _FORMER_SIGNAL_MODELS.get(name)
    if kind is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from phalanx.core.attack import attack_class

    return attack_class(kind).Params


def scenario_json_schema() -> dict[str, Any]:
    """The JSON Schema of a scenario (``phalanx schema``)."""
    return Scenario.model_json_schema()
