"""A residual detector as a component: what every follower runs on its innovation, declared once.

Each follower forms its innovation at every tick, ỹ_k = y^c(t_k) − Y z(t_k) (what its observer
corrects with; :mod:`phalanx.core.method`). Without noise and without attack it is exactly zero
once the estimates have converged; with sensor noise v_k ~ N(0, R) it is a zero-mean Gaussian
whose covariance Σ follows from the follower's own sampled loop (:mod:`phalanx.core.detection`),
and an attack shows as a departure from it. A detector turns ỹ_k into a statistic and an alarm:

    (state, statistic, alarm) = step(state, ỹ_k)

a pure function over a batch of followers (G of them: the whole swarm in ``phalanx simulate``, one
in an agent process), so the simulator and the processes compute the same alarms. What a detector
is given of each follower is a :class:`DetectorSystem`: its output size p, the tick dt, Σ and a
whitening matrix W (Wᵀ W = Σ⁻¹, so ‖W ỹ‖² = ỹᵀ Σ⁻¹ ỹ, the normalised statistic
:meth:`Detector.normalised`; χ²_p under no attack), and its own parameters.

To write one: derive :class:`Detector`, set ``name``, ``summary``, a pydantic ``Params`` model (read
from the scenario's ``detector.params``) and ``state_size``, and implement :meth:`Detector.step`
(and :meth:`Detector.threshold` for reports). Register it as an entry point in the group
``phalanx.detectors`` (or name it ``module:Class`` in ``detector.kind``). The built-ins,
:mod:`phalanx.core.detectors.chi2` and :mod:`phalanx.core.detectors.cusum`, are written so.

This module imports nothing of the scenario (the scenario's checks call :func:`check_spec`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from phalanx.core.components import ComponentError, load


class NoParams(BaseModel):
    """A detector without parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class DetectorSystem:
    """What a detector is given of one follower: its id, output size, tick, the innovation's
    covariance Σ (p×p) with its whitening matrix W (Wᵀ W = Σ⁻¹), where Σ came from (``loop``: the
    follower's sampled loop and its noise; ``given``: ``detector.covariance``) and the parameters."""

    id: int
    p: int
    dt: float
    Sigma: np.ndarray
    W: np.ndarray
    params: BaseModel
    covariance_from: str = "loop"

    @classmethod
    def of(cls, ident: int, Sigma: np.ndarray, dt: float, params: BaseModel, covariance_from: str) -> DetectorSystem:
        S = 0.5 * (np.asarray(Sigma, float) + np.asarray(Sigma, float).T)
        L = np.linalg.cholesky(S)
        W = np.linalg.solve(L, np.eye(S.shape[0]))  # L⁻¹: ‖L⁻¹ ỹ‖² = ỹᵀ (L Lᵀ)⁻¹ ỹ
        return cls(int(ident), int(S.shape[0]), float(dt), S, W, params, covariance_from)


class DetectorStep(NamedTuple):
    """One tick of a batch: the new state (G, state_size), the statistic (G,) and the alarm (G,)."""

    state: np.ndarray
    statistic: np.ndarray
    alarm: np.ndarray


class Detector:
    """A detector component over a batch of followers. Subclass it; see the module docstring.

    Class attributes
    ----------------
    name
        The name it is registered under (``detector.kind`` in a scenario).
    summary
        One line for ``phalanx components`` and the docs.
    Params
        A pydantic model of its parameters, validated from ``detector.params``.
    state_size
        The length of its state per follower (0 for a memoryless test).
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = NoParams
    state_size: ClassVar[int] = 0

    def __init__(self, systems: Sequence[DetectorSystem]):
        if not systems:
            raise ValueError("a detector needs at least one follower")
        self.systems = tuple(systems)
        self.p = self.systems[0].p
        self.W = np.stack([s.W for s in self.systems])  # (G, p, p)
        self.params = self.systems[0].params

    def initial(self) -> np.ndarray:
        """The state before the first tick, (G, state_size): zeros by default."""
        return np.zeros((len(self.systems), self.state_size))

    def normalised(self, y_tilde: np.ndarray) -> np.ndarray:
        """ỹᵀ Σ⁻¹ ỹ per follower, (G,) from (G, p): χ²_p when ỹ ~ N(0, Σ)."""
        w = (self.W * np.asarray(y_tilde, float)[:, None, :]).sum(axis=-1)
        q: np.ndarray = (w * w).sum(axis=-1)
        return q

    def step(self, state: np.ndarray, y_tilde: np.ndarray) -> DetectorStep:
        """One tick for the batch: ``y_tilde`` (G, p) is the innovation ỹ_k of each follower."""
        raise NotImplementedError(f"detector '{self.name}' declares no step")

    def threshold(self) -> float:
        """What its statistic is compared with (for reports and the dashboard)."""
        return float("nan")

    @classmethod
    def nominal_rate(cls, params: BaseModel) -> float | None:
        """The share of ticks without attack it alarms on by design, when it declares one (what a
        run's alarms under attack are judged against; :class:`phalanx.core.detection.Detection`)."""
        return None

    def describe(self) -> dict[str, Any]:
        """Its parameters in force, for reports: the threshold and the Params as given."""
        return {"detector": self.name, "threshold": self.threshold(), **self.params.model_dump(mode="json")}


def detector_class(ref: str, *, field: str = "detector.kind", source: str | None = None) -> type[Detector]:
    """The detector class an installed name or ``module:Class`` names (:class:`ComponentError`)."""
    cls: type[Detector] = load("detectors", ref, field=field, base=Detector, source=source)
    return cls


def _first_error(err: ValidationError) -> tuple[str, str]:
    first = err.errors()[0]
    path = ".".join(str(x) for x in first["loc"])
    msg = "unknown field" if first["type"] == "extra_forbidden" else first["msg"]
    return path, msg


def detector_params(
    cls: type[Detector], params: Mapping[str, Any], *, field: str = "detector.params", source: str | None = None
) -> BaseModel:
    """``params`` validated by the detector's Params model, or a ComponentError naming the field."""
    try:
        return cls.Params.model_validate(dict(params))
    except ValidationError as err:
        path, msg = _first_error(err)
        raise ComponentError(f"{field}.{path}" if path else field, msg, source) from None


def check_spec(kind: str, params: Mapping[str, Any], source: str | None = None) -> type[Detector]:
    """A scenario's ``detector``: found and its parameters valid (a ComponentError otherwise)."""
    cls = detector_class(kind, source=source)
    detector_params(cls, params, source=source)
    return cls


def detector_schema_rules(defs: dict[str, Any], kinds: Sequence[str]) -> list[dict[str, Any]]:
    """JSON Schema ``if``/``then`` rules: ``detector.params`` follows the Params of the kind named
    (its own ``$defs`` merged into ``defs``)."""
    rules = []
    for k in kinds:
        cls = detector_class(k)
        ps = cls.Params.model_json_schema(ref_template="#/$defs/{model}")
        for name, v in ps.pop("$defs", {}).items():
            defs.setdefault(name, v)
        ps.setdefault("description", f"the parameters of detector '{k}'")
        rules.append({"if": {"properties": {"kind": {"const": k}}}, "then": {"properties": {"params": ps}}})
    return rules
