"""Campaigns: a sweep file expanded into runs, each run's metrics, and the table they make.

A sweep names a base scenario (a preset or a file), the methods, a duration, fixed overrides and
the parameters to vary, each by its dotted path in the scenario (``attacks.0.signal.slope``,
``schedule.generate.pi``, ``controller.K0_design.kappa0``, ``timing.dt``, ``network.loss.p``,
``network.delay.ticks``, ``seed``; ``*`` stands
for every element of a list, ``attacks.*.start_s``):

.. code-block:: yaml

    base: paper-case1                  # preset or path (relative to the sweep file)
    methods: [resilient, standard]
    duration_s: 20
    set:                               # optional: applied to the base first, in order
      controller.K0: null
    grid:                              # cartesian product, last axis fastest
      attacks.0.signal.slope: [[0.1, 0.2], [0.5, 1.0]]
      timing.dt: [0.001, 0.002]
    random:                            # optional: n seeded draws, crossed with the grid
      n: 10
      seed: 7
      params: {schedule.generate.pi: {uniform: [0.0, 0.05]}}

Runs = grid points × random draws × methods. Everything is checked before the first run: the
file's schema, every method, every path and value (each resolved scenario is validated as a
scenario), and a mistake is one :class:`SweepError` naming the file, the parameter and the value.

Each run is keyed by :func:`run_hash`, a hash of its resolved scenario, its method and the runner;
designs are keyed by :func:`design_key`, the resolved scenario without its attacks, its network
impairments and netem's seed (which no design reads), so a sweep over attack signals or
``network.loss.p`` designs once. This module is pure:
engines, the result store and the command line live in :mod:`phalanx.cli.commands.sweep`.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from phalanx.core.components import ComponentError
from phalanx.core.detection import DETECTION_COLUMNS, Detection, no_detection
from phalanx.core.errors import PhalanxError, ScenarioError
from phalanx.core.method import get_method
from phalanx.core.network import Network
from phalanx.core.scenario import Scenario, format_validation_error, load_scenario, scenario_from_dict
from phalanx.core.simulate import SimResult, fit_rate

SWEEP_VERSION = 1  # part of every run's hash: bump when what a run computes changes
RUNNERS: tuple[str, ...] = ("reference", "lockstep")


class SweepError(PhalanxError):
    """A sweep file that cannot be read, or a parameter that does not resolve (one line)."""


# --------------------------------------------------------------------------------------------
# The file


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Distribution(_Model):
    """One random parameter: exactly one of the keys. Bounds may be vectors (drawn per entry)."""

    uniform: tuple[Any, Any] | None = Field(None, description="[low, high]")
    loguniform: tuple[Any, Any] | None = Field(None, description="[low, high], low > 0")
    normal: tuple[Any, Any] | None = Field(None, description="[mean, std]")
    randint: tuple[int, int] | None = Field(None, description="[low, high], both included")
    choice: list[Any] | None = Field(None, description="values drawn with equal probability")

    @model_validator(mode="after")
    def _one(self) -> Distribution:
        given = [k for k in ("uniform", "loguniform", "normal", "randint", "choice") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of uniform, loguniform, normal, randint, choice")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in ("uniform", "loguniform", "normal", "randint", "choice") if getattr(self, k) is not None)


class RandomSection(_Model):
    n: int = Field(ge=1, description="number of draws")
    seed: int = 0
    params: dict[str, Distribution]


class SweepFile(_Model):
    name: str | None = None
    base: str = Field(description="a preset name or a scenario file (relative to the sweep file)")
    methods: list[str] = Field(min_length=1)
    duration_s: float | None = Field(None, gt=0, description="timing.duration_s of every run (default: the base's)")
    sample_s: float | None = Field(None, gt=0, description="timing.sample_s of every run (default: the base's)")
    set: dict[str, Any] = Field(default_factory=dict, description="fixed overrides, applied first, in order")
    grid: dict[str, Any] | None = None
    random: RandomSection | None = None


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file; ``source`` names it in every message."""

    spec: SweepFile
    source: str
    base_ref: str

    @property
    def name(self) -> str:
        return self.spec.name or Path(self.source).stem


def _fail(source: str, where: str, message: str) -> SweepError:
    return SweepError(f"{source}: {where}: {message}" if where else f"{source}: {message}")


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file's schema (paths and values are checked by :func:`plan_sweep`)."""
    source = str(path)
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SweepError(f"{source}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise SweepError(f"{source}: cannot read file ({err.__class__.__name__}: {err})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise SweepError(f"{source}: YAML syntax error{where}: {problem}") from None
    if not isinstance(data, dict):
        raise SweepError(f"{source}: a sweep must be a mapping, got {type(data).__name__}")
    try:
        spec = SweepFile.model_validate(data)
    except ValidationError as err:
        where, msg = format_validation_error(err)
        raise _fail(source, where, msg) from None
    base = spec.base
    rel = p.resolve().parent / base
    base_ref = str(rel) if (not Path(base).is_absolute() and rel.exists()) else base
    return Sweep(spec, source, base_ref)


# --------------------------------------------------------------------------------------------
# Dotted paths into a scenario's plain data

_INDEX = re.compile(r"\[(\d+|\*)\]")


def split_path(path: str) -> list[str]:
    """``attacks[0].signal.slope`` or ``attacks.0.signal.slope`` -> ['attacks', '0', 'signal', 'slope']."""
    parts = _INDEX.sub(r".\1", path).split(".")
    if not path or any(not s for s in parts):
        raise ValueError("not a dotted path (empty component)")
    return parts


def set_path(data: Any, parts: list[str], value: Any, done: str = "") -> None:
    """Set ``value`` at ``parts`` in nested dicts/lists (``*`` = every element). A missing mapping
    key is created (the scenario's validation then names an unknown field); a list index must
    exist and a value cannot be set under a null."""
    head, rest = parts[0], parts[1:]
    here = f"{done}.{head}" if done else head
    if isinstance(data, list):
        if head == "*":
            if not data:
                raise ValueError(f"'{done}' is an empty list ('*' selects nothing)")
            keys: list[Any] = list(range(len(data)))
        elif head.isdigit():
            if int(head) >= len(data):
                raise ValueError(f"'{done}' has {len(data)} entries, no index {head}")
            keys = [int(head)]
        else:
            raise ValueError(f"'{done}' is a list: expected an index or '*', got '{head}'")
    elif isinstance(data, dict):
        keys = list(data) if head == "*" else [head]
    elif data is None:
        raise ValueError(f"'{done}' is null in the base scenario: set it whole first (in 'set:')")
    else:
        raise ValueError(f"'{done}' is a {type(data).__name__}, it has no field '{head}'")
    for k in keys:
        if not rest:
            data[k] = _copy(value)
            continue
        if isinstance(data, dict) and k not in data:
            data[k] = {}
        set_path(data[k], rest, value, here)


def _copy(v: Any) -> Any:
    return orjson.loads(orjson.dumps(v))


def _canonical(v: Any) -> bytes:
    return orjson.dumps(v, option=orjson.OPT_SORT_KEYS | orjson.OPT_SERIALIZE_NUMPY)


def _hash(obj: Any) -> str:
    return hashlib.sha256(_canonical(obj)).hexdigest()[:20]


def scenario_data(sc: Scenario) -> dict[str, Any]:
    data = sc.model_dump(mode="json")
    for k in ("sensor_noise", "detector"):  # unset, they leave a run's hash what it was before them
        if data.get(k) is None:
            data.pop(k, None)
    return data


def run_hash(sc: Scenario, method: str, runner: str) -> str:
    """The key of one run's result: its resolved scenario, method and runner."""
    return _hash({"v": SWEEP_VERSION, "scenario": scenario_data(sc), "method": method, "runner": runner})


def design_input(sc: Scenario) -> Scenario:
    """What a design reads: the scenario without its attacks, its network impairments, netem's
    seed, the sensor noise and the detector (a run computes its detector's covariance from the
    design it is given)."""
    return sc.model_copy(
        update={"attacks": [], "seed": 0, "network": Network(), "sensor_noise": None, "detector": None}
    )


def design_key(sc: Scenario) -> str:
    return _hash({"v": SWEEP_VERSION, "design": scenario_data(design_input(sc))})


# --------------------------------------------------------------------------------------------
# Random draws


def _fmt(v: Any) -> str:
    s = orjson.dumps(v).decode()
    return s if len(s) <= 60 else s[:57] + "..."


def draw(dist: Distribution, rng: np.random.Generator, n: int, where: str, source: str) -> list[Any]:
    """n values of one distribution (plain floats/ints/lists)."""
    k = dist.kind
    if k == "choice":
        vals = dist.choice or []
        if not vals:
            raise _fail(source, where, "choice: is empty")
        return [_copy(vals[int(i)]) for i in rng.integers(0, len(vals), size=n)]
    a, b = getattr(dist, k)
    try:
        lo, hi = np.asarray(a, float), np.asarray(b, float)
        np.broadcast_shapes(lo.shape, hi.shape)
    except (TypeError, ValueError):
        raise _fail(
            source, where, f"{k}: expected two numbers (or two vectors of one length), got {_fmt([a, b])}"
        ) from None
    if lo.ndim > 1 or hi.ndim > 1 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise _fail(source, where, f"{k}: expected finite numbers or vectors, got {_fmt([a, b])}")
    shape = (n,) + np.broadcast_shapes(lo.shape, hi.shape)
    if k == "uniform":
        if np.any(hi < lo):
            raise _fail(source, where, f"uniform: high {_fmt(b)} is below low {_fmt(a)}")
        x = rng.uniform(lo, hi, size=shape)
    elif k == "loguniform":
        if np.any(lo <= 0) or np.any(hi < lo):
            raise _fail(source, where, f"loguniform: needs 0 < low <= high, got {_fmt([a, b])}")
        x = np.exp(rng.uniform(np.log(lo), np.log(hi), size=shape))
    elif k == "normal":
        if np.any(hi < 0):
            raise _fail(source, where, f"normal: std must be >= 0, got {_fmt(b)}")
        x = rng.normal(lo, hi, size=shape)
    else:  # randint, both ends included
        if hi < lo:
            raise _fail(source, where, f"randint: high {b} is below low {a}")
        return [int(v) for v in rng.integers(int(a), int(b), size=n, endpoint=True)]
    return [v.tolist() for v in x]


# --------------------------------------------------------------------------------------------
# The plan


@dataclass(frozen=True)
class Run:
    """One run: where it sits in the sweep, its parameters as written, its resolved scenario."""

    index: int
    point: int
    params: dict[str, Any]
    method: str
    scenario: Scenario
    run_hash: str
    design_key: str


@dataclass(frozen=True)
class Plan:
    sweep: Sweep
    runner: str
    param_names: tuple[str, ...]
    runs: tuple[Run, ...]
    designs: dict[str, Scenario]  # design key -> what to design

    @property
    def n_points(self) -> int:
        return len({r.point for r in self.runs})


def _validate(data: dict[str, Any], source: str, where: str) -> Scenario:
    try:
        return scenario_from_dict(data)
    except ScenarioError as err:
        raise _fail(source, where, f"{err.path}: {err.message}" if err.path else err.message) from None


def _apply(data: dict[str, Any], path: str, value: Any, source: str, where: str) -> None:
    try:
        set_path(data, split_path(path), value)
    except ValueError as err:
        raise _fail(source, where, str(err)) from None


def plan_sweep(sweep: Sweep, base: Scenario | None = None, *, runner: str = "reference") -> Plan:
    """Expand a sweep into its runs, validating every method, path and value first.

    Raises
    ------
    SweepError
        Naming the file, the section and parameter, and the value that does not resolve.
    """
    spec, src = sweep.spec, sweep.source
    if runner not in RUNNERS:
        raise SweepError(f"unknown runner '{runner}' (choose from {', '.join(RUNNERS)})")
    seen: set[str] = set()
    for k, m in enumerate(spec.methods):
        try:
            get_method(m, field=f"methods[{k}]")
        except ComponentError as err:
            raise _fail(src, f"methods[{k}]", err.message) from None
        if m in seen:
            raise _fail(src, f"methods[{k}]", f"'{m}' is listed twice")
        seen.add(m)
    if base is None:
        try:
            base = load_scenario(sweep.base_ref)
        except ScenarioError as err:
            raise _fail(src, "base", str(err)) from None
    data = scenario_data(base)
    if spec.duration_s is not None:
        data["timing"]["duration_s"] = spec.duration_s
    if spec.sample_s is not None:
        data["timing"]["sample_s"] = spec.sample_s
    for path, value in spec.set.items():
        _apply(data, path, value, src, f"set.{path}")
    _validate(_copy(data), src, "set" if spec.set else "base")

    grid: list[tuple[str, list[Any]]] = []
    if spec.grid is not None:
        if not spec.grid:
            raise _fail(src, "grid", "is empty (name at least one parameter, or leave 'grid' out)")
        for path, values in spec.grid.items():
            if not isinstance(values, list):
                raise _fail(src, f"grid.{path}", f"expected a list of values, got {_fmt(values)}")
            if not values:
                raise _fail(src, f"grid.{path}", "is empty (give at least one value)")
            grid.append((path, values))
    rand: list[tuple[str, list[Any]]] = []
    n_draws = 1
    if spec.random is not None:
        if not spec.random.params:
            raise _fail(src, "random.params", "is empty (name at least one parameter, or leave 'random' out)")
        rng = np.random.default_rng(spec.random.seed)
        n_draws = spec.random.n
        for path, dist in spec.random.params.items():
            if any(path == g for g, _ in grid):
                raise _fail(src, f"random.params.{path}", "is also a grid parameter")
            rand.append((path, draw(dist, rng, n_draws, f"random.params.{path}", src)))
    for section, axes in (("grid", grid), ("random.params", rand)):
        for path, values in axes:
            try:
                split_path(path)
            except ValueError as err:
                raise _fail(src, f"{section}.{path}", str(err)) from None
            # each value alone on the base: the message names the parameter and the value
            for k, v in enumerate(values):
                one = _copy(data)
                where = f"{section}.{path}[{k}] = {_fmt(v)}"
                _apply(one, path, v, src, where)
                _validate(one, src, where)

    names = tuple([p for p, _ in grid] + [p for p, _ in rand])
    runs: list[Run] = []
    designs: dict[str, Scenario] = {}
    point = 0
    for combo in itertools.product(*[range(len(v)) for _, v in grid]):
        for j in range(n_draws):
            params: dict[str, Any] = {p: vals[i] for (p, vals), i in zip(grid, combo, strict=True)}
            for p, vals in rand:
                params[p] = vals[j]
            one = _copy(data)
            for p, v in params.items():
                _apply(one, p, v, src, p)
            sc = _validate(one, src, "point " + ", ".join(f"{p} = {_fmt(v)}" for p, v in params.items()))
            dkey = design_key(sc)
            designs.setdefault(dkey, design_input(sc))
            for m in spec.methods:
                runs.append(Run(len(runs), point, params, m, sc, run_hash(sc, m, runner), dkey))
            point += 1
    return Plan(sweep, runner, names, tuple(runs), designs)


# --------------------------------------------------------------------------------------------
# One run's metrics

METRIC_COLUMNS: tuple[str, ...] = (
    "E_initial",
    "E_final",
    "E_max",
    "rate",
    "rate_from_s",
    "rate_to_s",
    "estimator_error_final",
    "estimator_rate",
    "attack_error_final",
    "blew_up",
    "diverged_at_s",
    "diverged",
    "outcome",
)
CERTIFICATE_COLUMNS: tuple[str, ...] = (
    "certificate_holds",
    "certificate_fails",
    "eta",
    "kappa0",
    "kappa0_lo",
    "kappa0_hi",
    "kappa0_ok",
    "lmi_ok",
    "average_dwell_time",
    "tau_a_min",
    "tau_ok",
    "disconnected_share",
    "pi_max",
    "pi_ok",
    "paper_compensation_certified",
    "sampled_data_holds",
    "sampled_data",
)


def _num(v: Any) -> float:
    """A certificate number (JSON may carry 'inf' / None)."""
    if v is None:
        return math.nan
    if isinstance(v, str):
        return {"inf": math.inf, "-inf": -math.inf}.get(v, math.nan)
    return float(v)


def certificate_columns(cert: dict[str, Any], method: str | None = None) -> dict[str, Any]:
    """The certificate's verdict per condition, for a table row (one per design and method).

    The sampled-data verdict is read, when the design reports one, as ``methods[method].holds``
    (or ``.stable``) when there is a per-method entry, else as its ``holds``; its JSON goes along
    whole."""
    lo, hi = (_num(v) for v in cert.get("kappa0_range", [math.nan, math.nan]))
    kappa_ok = bool(cert.get("kappa0_in_range"))
    lmi_ok = _num(cert.get("lmi1_max_eig")) < 0 and _num(cert.get("lmi2_max_eig")) < 0
    tau, tau_min, mu = _num(cert.get("average_dwell_time")), _num(cert.get("tau_a_min")), _num(cert.get("mu"))
    share, pi_max = _num(cert.get("disconnected_share")), _num(cert.get("pi_max"))
    tau_ok = bool(tau > tau_min or mu == 1.0)
    pi_ok = bool(share < pi_max)
    eta = _num(cert.get("eta"))
    fails = [
        name
        for name, ok in (("kappa0", kappa_ok), ("lmi", lmi_ok), ("pi", pi_ok), ("tau_a", tau_ok), ("eta", eta > 0))
        if not ok
    ]
    sd = cert.get("sampled_data")
    sd_holds = None
    if isinstance(sd, dict):
        per = sd.get("methods")
        mine = per.get(method) if isinstance(per, dict) and method is not None else None
        for v in ((mine or {}).get("holds"), (mine or {}).get("stable"), sd.get("holds")):
            if isinstance(v, bool):
                sd_holds = v
                break
    agents = cert.get("agents") or []
    return {
        "certificate_holds": bool(cert.get("holds")),
        "certificate_fails": ",".join(fails),
        "eta": eta,
        "kappa0": _num(cert.get("kappa0")),
        "kappa0_lo": lo,
        "kappa0_hi": hi,
        "kappa0_ok": kappa_ok,
        "lmi_ok": bool(lmi_ok),
        "average_dwell_time": tau,
        "tau_a_min": tau_min,
        "tau_ok": tau_ok,
        "disconnected_share": share,
        "pi_max": pi_max,
        "pi_ok": pi_ok,
        "paper_compensation_certified": bool(agents)
        and all(bool(a.get("paper_compensation_certified")) for a in agents),
        "sampled_data_holds": sd_holds,
        "sampled_data": None if sd is None else orjson.dumps(sd, option=orjson.OPT_SORT_KEYS).decode(),
    }


def series_metrics(
    times: np.ndarray, E: np.ndarray, estimator_error: np.ndarray, attack_error_final: float, diverged_at: float | None
) -> dict[str, Any]:
    """Metrics of one run from its sampled series.

    ``rate`` is the exponential rate of E fitted on [T/4, T] (> 0: decays). ``diverged``: the run
    blew up (the simulator stopped it: not finite or past 1e150), or E at least doubled over the
    last three quarters, E(T) >= 2 E(T/4). ``outcome``: ``blew up``, ``diverged``, ``converges``
    (E(T) at most half of E(T/4)) or ``bounded``.
    """
    times = np.asarray(times, float)
    E = np.asarray(E, float)
    est = np.asarray(estimator_error, float)
    T = float(times[-1])
    t_from, t_to = 0.25 * T, T
    blew_up = diverged_at is not None
    rate = fit_rate(times, E, t_from, t_to)
    est_rate = fit_rate(times, est, t_from, t_to)
    E_final = math.inf if blew_up else float(E[-1])
    E_max = math.inf if blew_up else float(np.nanmax(E))
    E0 = float(E[0])
    E_from = float(E[int(np.argmin(np.abs(times - t_from)))])
    diverged = blew_up or not (E_final < 2.0 * E_from)
    if blew_up:
        outcome = "blew up"
    elif diverged:
        outcome = "diverged"
    elif E_final <= 0.5 * E_from:
        outcome = "converges"
    else:
        outcome = "bounded"
    return {
        "E_initial": E0,
        "E_final": E_final,
        "E_max": E_max,
        "rate": rate,
        "rate_from_s": t_from,
        "rate_to_s": t_to,
        "estimator_error_final": math.inf if blew_up else float(est[-1]),
        "estimator_rate": est_rate,
        "attack_error_final": math.inf if blew_up else float(attack_error_final),
        "blew_up": blew_up,
        "diverged_at_s": diverged_at,
        "diverged": bool(diverged),
        "outcome": outcome,
    }


def result_metrics(r: SimResult) -> dict[str, Any]:
    """:func:`series_metrics` of a reference run, and its detection columns."""
    att = float(np.max(np.linalg.norm(r.attack_est[:, -1] - r.attack_true[:, -1], axis=1)))
    out = series_metrics(r.times, r.E, r.estimator_error, att, r.diverged_at)
    out.update(r.detection.metrics() if r.detection is not None else no_detection())
    return out


def json_metrics(j: dict[str, Any]) -> dict[str, Any]:
    """:func:`series_metrics` of a ``phalanx simulate --json`` / ``phalanx up --json`` object."""

    def arr(v: Any) -> np.ndarray:
        return np.array([np.nan if x is None else x for x in v], float)

    att = 0.0
    for a in j["attack"].values():
        t, e = a["true"][-1], a["estimated"][-1]
        if t is None or e is None or any(x is None for x in [*t, *e]):
            att = math.nan
            break
        att = max(att, float(np.linalg.norm(np.asarray(e, float) - np.asarray(t, float))))
    out = series_metrics(arr(j["times"]), arr(j["E"]), arr(j["estimator_error"]), att, j.get("diverged_at"))
    det = j.get("detection")
    out.update(Detection.from_json(det).metrics() if det else no_detection())
    return out


def row(run: Run, metrics: dict[str, Any], cert_cols: dict[str, Any]) -> dict[str, Any]:
    """One table row: the parameters as written, method, run_hash, metrics, certificate."""
    out: dict[str, Any] = dict(run.params)
    out["method"] = run.method
    out["run_hash"] = run.run_hash
    for k in METRIC_COLUMNS:
        out[k] = metrics[k]
    for k in DETECTION_COLUMNS:  # a result stored before detectors has none
        out[k] = metrics.get(k)
    for k in CERTIFICATE_COLUMNS:
        out[k] = cert_cols[k]
    return out


def table_columns(param_names: tuple[str, ...], rows: list[dict[str, Any]]) -> list[str]:
    return [*param_names, "method", "run_hash", *METRIC_COLUMNS, *DETECTION_COLUMNS, *CERTIFICATE_COLUMNS]


def why(r: dict[str, Any]) -> str:
    """Why a run diverged (or what the theory says about it), for the summary."""
    reasons: list[str] = []
    m = r.get("method")
    if m == "standard":
        reasons.append("no attack estimator: a ramp injection passes straight into the loop")
    if m == "paper" and not r.get("paper_compensation_certified"):
        reasons.append("the paper's compensation is not certified on every agent (residual-channel zeros in the RHP)")
    if m == "no-compensation":
        reasons.append("attack estimate without a rate state: a ramp leaves an offset that grows with its slope")
    fails = [f for f in str(r.get("certificate_fails") or "").split(",") if f]
    labels = {
        "kappa0": "κ0 outside (1/λ_m, ε/σ_m)",
        "lmi": "an LMI of Theorem 1 fails for P0",
        "pi": "disconnected share ≥ π_max",
        "tau_a": "average dwell time ≤ τ_a,min",
        "eta": "η ≤ 0",
    }
    if fails:
        reasons.append("certificate: " + "; ".join(labels.get(f, f) for f in fails))
    if r.get("sampled_data_holds") is False:
        reasons.append("the sampled-data condition fails at this dt")
    if not reasons:
        reasons.append("certificate holds: not explained by the theory")
    return "; ".join(reasons)
