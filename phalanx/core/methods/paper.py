"""``paper``: the paper's adaptive compensation, implemented as printed (it diverges on its own
example; MATH.md §4 says why and when it is sound).

    ŷ̇^a = M ỹ + f^a,  f^a = (ρ̄ / sqrt(ρ̄² + ϑ²)) ⊙ ε̂,  ε̂̇ = ρ̄² / sqrt(ρ̄² + ϑ²),  ϑ = exp(−θ0 t)
                                                        (SensorCompensationSignal, ρ̄ = Γ ỹ)

on top of the no-compensation observer (L, M). The term is nonlinear, so the step takes four
RK4 stages, and the sampled certificate judges the linear part (f^a = 0) and the drift of the
adaptive gain over the horizon (:func:`phalanx.core.sampled.paper_sampled`); the attack response
linearises the compensation at the LMI's gain (f^a = ρ̄, ε̂/ϑ = 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from phalanx.core.method import AgentSystem, Batch, LocalModel, Method, NonlinearTerm, SampledLimits
from phalanx.core.methods.observer import observer_loop
from phalanx.core.scenario import Scenario


class PaperParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    theta0: float = Field(1.0, gt=0, description="ϑ(t) = exp(-theta0 t)")


class Paper(Method):
    name = "paper"
    summary = "the paper's adaptive compensation as printed (nonlinear; diverges on Case 1)"
    Params = PaperParams
    linear = False

    def params(self, sc: Scenario, *, own: bool = True) -> BaseModel:
        # θ0 where it always was (controller.theta0), or as a parameter (controller.params.theta0)
        params = {"theta0": sc.controller.theta0, **(sc.controller.params if own else {})}
        ctl = sc.controller.model_copy(update={"params": params})
        return super().params(sc.model_copy(update={"controller": ctl}), own=True)

    def local_model(self, sys: AgentSystem) -> LocalModel:
        a = sys.agent
        model = observer_loop(sys, a.L, estimator=[("ya_hat", a.M)], extra=[("eps_hat", a.p)])
        sl = model.slice("eps_hat")
        z0 = model.z0.copy()
        if sys.follower.eps_hat0 is not None:
            z0[sl] = np.asarray(sys.follower.eps_hat0, float)
        R = np.zeros((a.p, model.nz))
        R[:, sl] = np.eye(a.p)
        return LocalModel(**{**model.__dict__, "z0": z0, "readouts": {**model.readouts, "eps_hat": R}})

    def nonlinear(self, batch: Batch) -> NonlinearTerm:
        G = np.stack([s.agent.paper_G for s in batch.systems])
        theta0 = float(batch.systems[0].params.theta0)  # type: ignore[attr-defined]
        ya, eps = batch.slices["ya_hat"], batch.slices["eps_hat"]

        def g(t: float, z: np.ndarray, y_tilde: np.ndarray) -> np.ndarray:
            rho = np.matmul(G, y_tilde[..., None])[..., 0]
            vt = np.exp(-theta0 * t)
            den = np.sqrt(rho * rho + vt * vt)
            den = np.where(den > 0, den, np.inf)
            out = np.zeros_like(z)
            out[:, ya] = rho / den * z[:, eps]
            out[:, eps] = rho * rho / den
            return out

        return g

    def linear_part(self, sys: AgentSystem) -> LocalModel:
        """f^a = 0: the no-compensation loop with the paper's L and M."""
        a = sys.agent
        return observer_loop(sys, a.L, estimator=[("ya_hat", a.M)])

    def response_model(self, sys: AgentSystem) -> LocalModel:
        """The compensation linearised at the LMI's gain: f^a = ρ̄ = Γ ỹ."""
        a = sys.agent
        return observer_loop(sys, a.L, estimator=[("ya_hat", a.M + a.paper_G)])

    def sampled_limits(self, systems: Sequence[AgentSystem], dt: float, horizon_s: float) -> SampledLimits:
        from phalanx.core.sampled import paper_sampled

        agents = [s.agent for s in systems]
        rows = paper_sampled(systems, dt, horizon_s)
        cont = all(a.paper_certified for a in agents)
        worst = min(rows, key=lambda i: rows[i].max_dt)
        if not cont:
            max_dt, who = 0.0, "the continuous-time loop (the compensation is not certified)"
        else:
            max_dt, who = rows[worst].max_dt, f"agent {worst} (adaptive-gain drift)"
        return SampledLimits(
            continuous_stable=cont,
            max_dt=max_dt,
            limited_by=who,
            certified=all(ps.certified for ps in rows.values()),
            note=(
                "nonlinear: judged by its linear part (f^a = 0) and the drift of its adaptive gain over "
                f"the {horizon_s:g} s horizon (the agents' paper_sampled rows)"
            ),
        )
