"""The design certificate as frozen, typed data with one JSON form.

:class:`Certificate` holds what :func:`phalanx.core.design.design` proves or measures about a
scenario: the paper's continuous-time conditions (Theorem 1/3: κ0 interval, LMIs, dwell time,
disconnected share, η), the per-agent compensation and internal-model checks, and, for the loop
that actually runs, the sampled-data stability of every method (:class:`SampledData`) and the gain
from an injected attack to the tracking error over frequency (:class:`AttackResponse`).

It is a read-only mapping over its JSON-shaped view, so ``design.certificate["eta"]`` and
``design.certificate["agents"][0]["paper_compensation_certified"]`` read as they always did;
:meth:`Certificate.to_json` is what ``phalanx design --json`` prints (inf as ``"inf"``, NaN as
``null``). This module holds data only (no solver, no design code), so the dynamics, the shell
and the processes can import it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from phalanx.core.wire import jsonable


def clean_json(v: Any) -> Any:
    """Plain JSON values: arrays to lists, numpy scalars to Python, inf to "inf", NaN to None."""
    return jsonable(v, inf_as_string=True)


def complex_pairs(z: np.ndarray) -> list[list[float]]:
    """Complex numbers as sorted [re, im] pairs (the JSON form of poles and zeros)."""
    z = np.asarray(z, dtype=complex).ravel()
    order = np.lexsort((z.imag, z.real))
    return [[float(v.real), float(v.imag)] for v in z[order]]


# --------------------------------------------------------------------------------------------
# Per agent


@dataclass(frozen=True)
class AgentCertificate:
    """What the design found for one follower.

    ``paper_compensation_certified`` is the verdict for the loop that runs: the continuous-time
    LMI of MATH.md §4 holds *and* the sampled loop at the certificate's dt stays within bounds
    (``paper_sampled``); ``paper_compensation_certified_continuous`` is the LMI alone.
    """

    id: int
    residual_zeros: np.ndarray
    paper_compensation_certified: bool
    paper_compensation_certified_continuous: bool
    passified: bool
    internal_model_observable: bool
    internal_model_unobservable_at: complex | None
    paper_rho_gain: str
    regulator_residual: float
    formation_residual: float
    paper_gamma_norm: float
    paper_sampled: PaperSampled | None = None

    def as_dict(self) -> dict[str, Any]:
        u = self.internal_model_unobservable_at
        return {
            "id": self.id,
            "residual_zeros": complex_pairs(self.residual_zeros),
            "paper_compensation_certified": bool(self.paper_compensation_certified),
            "paper_compensation_certified_continuous": bool(self.paper_compensation_certified_continuous),
            "passified": bool(self.passified),
            "internal_model_observable": bool(self.internal_model_observable),
            "internal_model_unobservable_at": None if u is None else [u.real, u.imag],
            "paper_rho_gain": self.paper_rho_gain,
            "regulator_residual": self.regulator_residual,
            "formation_residual": self.formation_residual,
            "paper_gamma_norm": self.paper_gamma_norm,
            "paper_sampled": None if self.paper_sampled is None else self.paper_sampled.as_dict(),
        }


@dataclass(frozen=True)
class PaperSampled:
    """The paper's compensation in the sampled loop, for one agent (MATH.md §4, sampled).

    Sampled, the compensation f^a = ρ̄/√(ρ̄² + ϑ²) ε̂ never reaches ρ̄ = 0: once ϑ is small it acts
    as a relay of height ε̂, ỹ chatters with amplitude ≈ dt·ε̂/2 and the adaptation
    ε̂̇ = ρ̄²/√(ρ̄² + ϑ²) ≈ |Γ^T ỹ| makes ε̂ grow by (1 + ‖Γ‖dt²/2) per tick: an exponential drift at
    ``drift_rate_per_s`` ≈ ‖Γ‖·dt/2 that no dt removes, only slows. The loop is judged over the
    scenario's horizon: certified when its linear part (f^a = 0) is Schur-stable at dt and the
    drift grows ε̂ by at most e over the horizon (``drift_rate_per_s · horizon_s <= 1``).
    ``linearised_spectral_radius`` is the loop with f^a linearised at the LMI's gain (f^a = ρ̄),
    for reference: the gain ε̂/ϑ it assumes is not where the loop stays.
    """

    linear_spectral_radius: float
    linearised_spectral_radius: float
    drift_rate_per_s: float
    horizon_s: float
    max_dt: float
    certified: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            "linear_spectral_radius": self.linear_spectral_radius,
            "linearised_spectral_radius": self.linearised_spectral_radius,
            "drift_rate_per_s": self.drift_rate_per_s,
            "horizon_s": self.horizon_s,
            "max_dt": self.max_dt,
            "certified": bool(self.certified),
        }


# --------------------------------------------------------------------------------------------
# Sampled data


@dataclass(frozen=True)
class TopologyRadius:
    """The swarm under one fixed topology, sampled at dt: spectral radius of the one-tick map."""

    spectral_radius: float
    leader_spectral_radius: float
    connected: bool

    def as_dict(self, dt: float) -> dict[str, Any]:
        return {
            "spectral_radius": self.spectral_radius,
            "leader_spectral_radius": self.leader_spectral_radius,
            "rate_per_s": _rate(self.spectral_radius, dt),
            "connected": bool(self.connected),
        }


@dataclass(frozen=True)
class SwitchedCheck:
    """The leader estimator under the schedule that runs (a discrete switched system).

    ``monodromy``: the exact product of the one-tick maps over one period of a repeating
    schedule (over the horizon otherwise); its spectral radius per tick decides stability of that
    switching sequence (necessary and sufficient for a periodic schedule). ``per-mode``: every
    connected topology Schur-stable, switching not checked (the swarm was too large for the dense
    product; see ``note``).
    """

    basis: str
    spectral_radius_per_tick: float
    stable: bool | None
    ticks: int
    note: str = ""

    def as_dict(self, dt: float) -> dict[str, Any]:
        return {
            "basis": self.basis,
            "spectral_radius_per_tick": self.spectral_radius_per_tick,
            "rate_per_s": _rate(self.spectral_radius_per_tick, dt),
            "stable": self.stable,
            "ticks": self.ticks,
            "note": self.note,
        }


@dataclass(frozen=True)
class SampledMethod:
    """One method's sampled loop at dt: every agent's error loop and the leader estimator."""

    stable: bool
    max_spectral_radius: float
    max_stable_dt: float
    limited_by: str
    agents: dict[int, float]
    per_topology: dict[str, TopologyRadius]
    switched: SwitchedCheck
    continuous_stable: bool
    note: str = ""

    def as_dict(self, dt: float) -> dict[str, Any]:
        return {
            "stable": bool(self.stable),
            "max_spectral_radius": self.max_spectral_radius,
            "rate_per_s": _rate(self.max_spectral_radius, dt),
            "max_stable_dt": self.max_stable_dt,
            "min_rate_hz": (1.0 / self.max_stable_dt) if self.max_stable_dt > 0 else math.inf,
            "limited_by": self.limited_by,
            "continuous_stable": bool(self.continuous_stable),
            "agents": {str(k): {"spectral_radius": v, "rate_per_s": _rate(v, dt)} for k, v in self.agents.items()},
            "per_topology": {k: v.as_dict(dt) for k, v in self.per_topology.items()},
            "switched": self.switched.as_dict(dt),
            "note": self.note,
        }


@dataclass(frozen=True)
class SampledData:
    """Sampled-data stability of every method at ``dt`` (zero-order hold of the held corrections)."""

    dt: float
    method: str
    methods: dict[str, SampledMethod]

    @property
    def holds(self) -> bool:
        """The scenario's own method is stable at dt (False for one that is not certified)."""
        own = self.methods.get(self.method)
        return own is not None and own.stable

    def as_dict(self) -> dict[str, Any]:
        return {
            "dt": self.dt,
            "method": self.method,
            "holds": self.holds,
            "methods": {k: v.as_dict(self.dt) for k, v in self.methods.items()},
        }


def _rate(rho: float, dt: float) -> float:
    """Decay rate per second of a per-tick factor ρ (negative: growth)."""
    if not (math.isfinite(rho) and rho > 0):
        return math.inf if rho == 0 else math.nan
    return -math.log(rho) / dt


# --------------------------------------------------------------------------------------------
# Attack frequency response


@dataclass(frozen=True)
class AttackResponse:
    """Gain from the attack y^a_i injected in agent i's sensor to its tracking error e_i.

    The sampled loop's transfer matrix H(e^{jωdt}) (p × p); gains are its largest singular value.
    ``hinf`` at ``worst_hz`` (0: at DC); ``dc_gain`` = ‖H(1)‖, which is also the growth of the
    residual per second under a ramp of unit slope (``ramp_rate``); when that is 0 the ramp leaves
    the constant residual ``ramp_offset`` per unit slope; ``decay_rate`` is how fast the residual
    settles (1/s, from the loop's spectral radius). ``stable`` False: the loop diverges at this
    dt and the gains are infinite.
    """

    hinf: float
    worst_hz: float
    dc_gain: float
    ramp_rate: float
    ramp_offset: float
    decay_rate: float
    stable: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            "hinf": self.hinf,
            "worst_hz": self.worst_hz,
            "dc_gain": self.dc_gain,
            "ramp_rate": self.ramp_rate,
            "ramp_offset": self.ramp_offset,
            "decay_rate": self.decay_rate,
            "stable": bool(self.stable),
        }


# --------------------------------------------------------------------------------------------
# The whole certificate


@dataclass(frozen=True)
class ScheduleShares:
    """Assumption 1 on the schedule that runs: T^b_{tε}(t) <= π T^c_{tε}(t) for every t >= tε.

    ``total`` is T^b/T^c over the horizon; ``worst`` is the largest T^b/T^c over every interval
    [tε, t) with t > tε, at the tε (a segment start, ``t_epsilon``) that makes it least: the π the
    schedule actually satisfies. T_ε = tε − t0 is the slack Assumption 1 allows before the bound
    starts.
    """

    total: float
    worst: float
    t_epsilon: float
    worst_at: float


@dataclass(frozen=True, eq=False)
class Certificate(Mapping[str, Any]):
    """Everything the design certifies; a read-only mapping over :meth:`as_dict`."""

    leaders: int
    topologies_connected: tuple[str, ...]
    topologies_disconnected: tuple[str, ...]
    theta: dict[str, list[float]]
    mu: float
    lambda_m: float
    sigma_m: float
    sigma_m_singular_value: float
    Phi: list[float]
    alpha: float
    beta: float
    kappa0: float
    epsilon: float
    kappa0_range: tuple[float, float]
    kappa0_in_range: bool
    K0_source: str
    P0: np.ndarray | None
    lmi1_max_eig: float
    lmi1_transposed_max_eig: float
    lmi2_max_eig: float
    tau_a_min: float
    pi_max: float
    average_dwell_time: float
    shares: ScheduleShares
    switches: int
    eta: float
    estimator_abscissa: dict[str, float]
    holds: bool
    warnings: tuple[str, ...]
    notes: tuple[str, ...]
    agents: tuple[AgentCertificate, ...]
    internal_model: dict[str, Any]
    sampled_data: SampledData
    attack_response: dict[str, dict[int, AttackResponse]]
    extra: dict[str, Any] = field(default_factory=dict)

    # ---- the mapping -----------------------------------------------------------------------
    @cached_property
    def _view(self) -> dict[str, Any]:
        return self.as_dict()

    def __getitem__(self, key: str) -> Any:
        return self._view[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._view)

    def __len__(self) -> int:
        return len(self._view)

    def __hash__(self) -> int:
        return id(self)

    def __eq__(self, other: object) -> bool:
        return self is other

    # ---- views -----------------------------------------------------------------------------
    def as_dict(self) -> dict[str, Any]:
        """The certificate as plain Python values (floats may be inf or NaN)."""
        return {
            "leaders": self.leaders,
            "containment": self.leaders > 1,
            "topologies_connected": list(self.topologies_connected),
            "topologies_disconnected": list(self.topologies_disconnected),
            "theta": self.theta,
            "q": self.theta,
            "mu": self.mu,
            "lambda_m": self.lambda_m,
            "sigma_m": self.sigma_m,
            "sigma_m_reading": "maximum eigenvalue of the symmetric part (Φ^{-1/2}(H^T Φ + Φ H)Φ^{-1/2})",
            "sigma_m_singular_value": self.sigma_m_singular_value,
            "Phi": self.Phi,
            "alpha": self.alpha,
            "beta": self.beta,
            "kappa0": self.kappa0,
            "epsilon": self.epsilon,
            "kappa0_range": list(self.kappa0_range),
            "kappa0_in_range": self.kappa0_in_range,
            "K0_source": self.K0_source,
            "P0": None if self.P0 is None else np.asarray(self.P0).tolist(),
            "lmi1_max_eig": self.lmi1_max_eig,
            "lmi1_transposed_max_eig": self.lmi1_transposed_max_eig,
            "lmi2_max_eig": self.lmi2_max_eig,
            "tau_a_min": self.tau_a_min,
            "pi_max": self.pi_max,
            "average_dwell_time": self.average_dwell_time,
            "disconnected_share": self.shares.total,
            "disconnected_share_worst": self.shares.worst,
            "disconnected_share_worst_at": self.shares.worst_at,
            "t_epsilon": self.shares.t_epsilon,
            "switches": self.switches,
            "eta": self.eta,
            "eta_state_rate": self.eta / 2 if math.isfinite(self.eta) else self.eta,
            "estimator_abscissa": dict(self.estimator_abscissa),
            "holds": self.holds,
            "warnings": list(self.warnings),
            "notes": list(self.notes),
            "agents": [a.as_dict() for a in self.agents],
            "internal_model": dict(self.internal_model),
            "sampled_data": self.sampled_data.as_dict(),
            "attack_response": {
                m: {str(i): r.as_dict() for i, r in rows.items()} for m, rows in self.attack_response.items()
            },
            **self.extra,
        }

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``phalanx design --json`` (its ``certificate``)."""
        out: dict[str, Any] = clean_json(self.as_dict())
        return out

    def max_stable_dt(self, method: str) -> float:
        """Largest dt at which ``method``'s sampled loop stays stable (s; 0: not at any dt)."""
        return self.sampled_data.methods[method].max_stable_dt
