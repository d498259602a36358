"""The result of a design as frozen data: :class:`AgentDesign` per follower and :class:`Design`.

Kept apart from :mod:`phalanx.core.design` (which needs scipy.signal and cvxpy) so that the
dynamics, the simulator and every process can hold a design without importing the design stack.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phalanx.core.graphs import Graph
from phalanx.core.scenario import Scenario
from phalanx.core.wire import jsonable


@dataclass(frozen=True)
class AgentDesign:
    """Everything designed for one follower; arrays are read-only by convention."""

    id: int
    n: int
    m: int
    p: int
    nh: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ah: np.ndarray
    Ch: np.ndarray
    X: np.ndarray
    U: np.ndarray
    Xh: np.ndarray
    Uh: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    K3: np.ndarray
    L: np.ndarray
    M: np.ndarray
    L_im: np.ndarray
    M_im: np.ndarray
    N: np.ndarray  # (d, p, p)
    L_std: np.ndarray
    paper_G: np.ndarray  # ρ̄ = paper_G ỹ
    paper_G_source: str
    A_rho: np.ndarray
    regulator_residual: float
    formation_residual: float
    residual_zeros: np.ndarray
    paper_certified: bool
    passified: bool
    internal_model_observable: bool
    closed_loop_poles: np.ndarray
    observer_poles: dict[str, np.ndarray]
    notes: tuple[str, ...] = ()
    # the resilient estimator's attack model χ̇ = (S ⊗ I_p) χ over χ = [ŷ^a, χ_1..χ_D]
    # (a chain of integrators, then an oscillator pair per frequency); None: the plain chain
    im_model: np.ndarray | None = None
    im_frequencies_hz: tuple[float, ...] = ()
    # (Re λ, Im λ) where the augmented pair loses observability (plain floats: JSON-safe)
    internal_model_unobservable_at: tuple[float, float] | None = None

    @property
    def attack_model(self) -> np.ndarray:
        """S of the internal model, (1 + D) × (1 + D) with D = N.shape[0]."""
        if self.im_model is not None:
            return self.im_model
        D = self.N.shape[0]
        return np.eye(1 + D, k=1)


@dataclass(frozen=True)
class Design:
    """The design of a whole scenario: per-agent gains, K0 and the certificate."""

    scenario: Scenario
    method: str
    agents: tuple[AgentDesign, ...]
    K0: np.ndarray
    graphs: dict[str, Graph]
    connected: dict[str, bool]
    # a phalanx.core.certificate.Certificate (read-only mapping: d.certificate["eta"]) or,
    # for a design read back from JSON, the plain dict
    certificate: Any = field(default_factory=dict)
    # what each method's own design step computed (phalanx.core.method.Method.design): by method
    # name, then follower id, then gain name (the built-ins' gains are the AgentDesign fields)
    method_gains: dict[str, dict[int, dict[str, np.ndarray]]] = field(default_factory=dict)

    def agent(self, agent_id: int) -> AgentDesign:
        for a in self.agents:
            if a.id == agent_id:
                return a
        raise KeyError(agent_id)

    def to_json(self) -> dict[str, Any]:
        return design_to_json(self)


# --------------------------------------------------------------------------------------------
# JSON


def _cplx(z: np.ndarray) -> list[list[float]]:
    z = np.asarray(z, dtype=complex)
    order = np.lexsort((z.imag, z.real))
    return [[float(v.real), float(v.imag)] for v in z[order]]


def _clean(v: Any) -> Any:
    return jsonable(v, inf_as_string=True)


def design_to_json(d: Design) -> dict[str, Any]:
    agents = []
    for a in d.agents:
        agents.append(
            {
                "id": a.id,
                "K1": a.K1.tolist(),
                "K2": a.K2.tolist(),
                "K3": a.K3.tolist(),
                "L": a.L.tolist(),
                "M": a.M.tolist(),
                "N": a.N.tolist(),
                "L_im": a.L_im.tolist(),
                "M_im": a.M_im.tolist(),
                "L_std": a.L_std.tolist(),
                "X": a.X.tolist(),
                "U": a.U.tolist(),
                "Xh": a.Xh.tolist(),
                "Uh": a.Uh.tolist(),
                "closed_loop_poles": _cplx(a.closed_loop_poles),
                "observer_poles": _cplx(a.observer_poles[d.method]),
                "observer_poles_by_method": {k: _cplx(v) for k, v in a.observer_poles.items()},
                # the rest of AgentDesign, so that a design can be read back from its JSON
                "n": a.n,
                "m": a.m,
                "p": a.p,
                "nh": a.nh,
                "A": a.A.tolist(),
                "B": a.B.tolist(),
                "C": a.C.tolist(),
                "Ah": a.Ah.tolist(),
                "Ch": a.Ch.tolist(),
                "paper_G": a.paper_G.tolist(),
                "paper_G_source": a.paper_G_source,
                "A_rho": a.A_rho.tolist(),
                "regulator_residual": a.regulator_residual,
                "formation_residual": a.formation_residual,
                "residual_zeros": _cplx(a.residual_zeros),
                "paper_certified": bool(a.paper_certified),
                "passified": bool(a.passified),
                "internal_model_observable": bool(a.internal_model_observable),
                "internal_model_unobservable_at": (
                    None if a.internal_model_unobservable_at is None else list(a.internal_model_unobservable_at)
                ),
                "im_model": a.attack_model.tolist(),
                "im_frequencies_hz": list(a.im_frequencies_hz),
                "notes": list(a.notes),
            }
        )
    cert = d.certificate.to_json() if hasattr(d.certificate, "to_json") else d.certificate
    out: dict[str, Any] = _clean(
        {
            "scenario": d.scenario.name,
            "method": d.method,
            "agents": agents,
            "K0": d.K0.tolist(),
            "certificate": cert,
        }
    )
    return out
