"""The reference simulator with a realtime network: messages that come late or never.

:func:`simulate_arrivals` runs the same closed loop as :func:`phalanx.core.simulate.simulate`
(``stepper="ticks"``: one :meth:`~phalanx.core.dynamics.Swarm.step` per tick for the whole swarm,
under the scenario's ``network`` impairments as there), but every agent decides what it feeds its controller at tick k with the realtime agent's own
rules, :class:`phalanx.core.policy.InputPolicy`, from arrivals drawn by an :class:`Arrivals`
model: each y^c_i(t_k) and each netem delivery of slot k arrives within its tick's wait, some
ticks late, or never. With no late or lost message it is ``simulate`` to round-off (tested); with
them it shows what a slow day does to the loop, without processes (``phalanx simulate --late P
--lost P``).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from phalanx.core.attack import attack_class
from phalanx.core.attacks import AttackSchedule
from phalanx.core.dynamics import LeaderExosystem, Swarm
from phalanx.core.gains import Design
from phalanx.core.network import build_network
from phalanx.core.policy import INPUT_WAIT, InputPolicy, PolicyConfig
from phalanx.core.scenario import Attack, sample_every
from phalanx.core.schedule import build_schedule
from phalanx.core.simulate import (
    SimResult,
    _empty_outputs,
    _finite_state,
    _graph_matrices,
    _neighbour_sums,
    _record,
    _result,
)


@dataclass(frozen=True)
class Arrivals:
    """When messages arrive: per message, independently, late by 1..``max_late_ticks`` ticks with
    probability ``late``, lost with probability ``lost``, else within its own tick's wait.
    ``net_*`` are the same for netem's deliveries. Seeded: the same draws every run."""

    late: float = 0.0
    lost: float = 0.0
    net_late: float = 0.0
    net_lost: float = 0.0
    max_late_ticks: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("late", "lost", "net_late", "net_lost"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if self.late + self.lost > 1 or self.net_late + self.net_lost > 1:
            raise ValueError("late + lost must not exceed 1")
        if self.max_late_ticks < 1:
            raise ValueError(f"max_late_ticks must be >= 1, got {self.max_late_ticks}")

    def draw(self, rng: np.random.Generator, n: int, late: float, lost: float) -> np.ndarray:
        """Delays in ticks of n messages (-1: lost)."""
        u = rng.random(n)
        d = np.zeros(n, int)
        is_late = (u >= lost) & (u < lost + late)
        d[u < lost] = -1
        d[is_late] = rng.integers(1, self.max_late_ticks + 1, size=int(is_late.sum()))
        return d


@dataclass(frozen=True)
class _Delivery:
    """What netem delivers for one slot to one agent, as the policy sees it."""

    tick: int
    s: np.ndarray
    d: float


def simulate_arrivals(
    design: Design,
    method: str | None = None,
    arrivals: Arrivals = Arrivals(),
    *,
    duration_s: float | None = None,
    dt: float | None = None,
    sample_s: float | None = None,
    policy: PolicyConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """The closed loop with each agent's inputs decided by :class:`InputPolicy` from ``arrivals``.

    ``result.extra["counters"]`` sums the policies' counters over the agents (late
    measurements used, predict-only ticks, network timeouts, ...).
    """
    sc = design.scenario
    method = method or sc.controller.method
    dt = float(dt if dt is not None else sc.timing.dt)
    duration = float(duration_s if duration_s is not None else sc.timing.duration_s)
    sample = float(sample_s if sample_s is not None else sc.timing.sample_s)
    sc_t = sc.model_copy(
        update={"timing": sc.timing.model_copy(update={"dt": dt, "duration_s": duration, "sample_s": sample})}
    )
    n_ticks = int(round(duration / dt))
    every = sample_every(sample, dt)
    sched = build_schedule(sc_t, duration)
    seg_of_tick = sched.topology_per_tick(n_ticks + 1)
    swarm = Swarm(design, method, dt=dt)
    ids = swarm.ids
    N, p = len(ids), swarm.layout.p
    gammas, C0 = sc.gammas(), swarm.C0
    exo = LeaderExosystem(swarm.A0, C0, dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    W, Bl, D = _graph_matrices(design, sched.names, N)
    # the scenario's network impairments decide what netem's delivery of slot k holds, as in simulate
    heard = _neighbour_sums(design, build_network(sc.network, seed=sc.seed, dt=dt, source=sc.source), swarm.layout.r)
    by_agent: dict[int, list[Attack]] = {i: [] for i in ids}
    for a in sc.attacks:
        by_agent[a.agent].append(a)
    if any(attack_class(a.signal.kind).reads_sensor for a in sc.attacks):
        raise ValueError(
            "simulate_arrivals: attacks that read the live sensor (replay) are not modelled here (use simulate)"
        )
    attacks = [AttackSchedule.from_attacks(by_agent[i], p, None, [], dt=dt, method=method, design=design) for i in ids]
    cfg = policy or PolicyConfig(dt)
    counters: dict[str, int] = defaultdict(int)
    policies = [InputPolicy(cfg, start_s=0.0) for _ in ids]
    rng = np.random.default_rng(arrivals.seed)
    # arrivals[j] = messages that arrive during tick j: (agent index, kind, tick, value)
    pending: dict[int, list[tuple[int, str, int, object]]] = defaultdict(list)

    S = n_ticks // every + 1
    out = _empty_outputs(N, S, p, swarm.layout.r, len(xl))
    topo_names: list[str] = []
    z = swarm.z0.copy()
    diverged_at = None
    report_every = max(1, n_ticks // 200)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_ticks + 1):
            t = k * dt
            name = sched.names[seg_of_tick[k]]
            y = swarm.output(z)
            ya = np.stack([a.value(np.array([t]))[0] for a in attacks])
            if k % every == 0:
                _record(out, k // every, swarm, exo, z, y, ya, xl, gammas)
                topo_names.append(name)
            if k == n_ticks:
                break
            if diverged_at is None and not _finite_state(z):
                diverged_at = t
            if diverged_at is not None:
                z = np.full_like(z, np.nan)
                xl = exo.step(xl)
                continue
            # what tick k sends: y^c_i(t_k) through the adversary, netem's slot-k deliveries
            yc_now = y + ya
            if heard is None:
                s_now, d_now = W[name] @ swarm.zeta(z) + Bl[name] @ xl, D[name]
            else:
                s_now, d_now = heard(k, name, swarm.zeta(z), xl)
            dm = arrivals.draw(rng, N, arrivals.late, arrivals.lost)
            dd = arrivals.draw(rng, N, arrivals.net_late, arrivals.net_lost)
            for n in range(N):
                if dm[n] >= 0:
                    pending[k + dm[n]].append((n, "m", k, yc_now[n]))
                if dd[n] >= 0:
                    pending[k + dd[n]].append((n, "d", k, _Delivery(k, s_now[n], float(d_now[n]))))
            for n, kind, tick, value in pending.pop(k, ()):
                recv = (k + (0.5 * INPUT_WAIT if tick == k else 0.0)) * dt  # late ones: at the tick's start
                if kind == "m":
                    policies[n].measured(tick, value, recv)  # type: ignore[arg-type]
                else:
                    policies[n].delivered(tick, value, recv)
            now = (k + INPUT_WAIT) * dt
            y_pred = np.matmul(swarm.Y, z[..., None])[..., 0]
            YC = np.empty_like(yc_now)
            Ssum = np.zeros_like(s_now)
            Din = np.zeros(N)
            for n in range(N):
                inp = policies[n].inputs(k, now, y_pred[n], y[n], adversary_alive=True)
                YC[n] = inp.yc
                if inp.delivery is not None:
                    Ssum[n], Din[n] = inp.delivery.s, inp.delivery.d
            z = swarm.step(t, z, YC, Ssum, Din)
            xl = exo.step(xl)
            if progress is not None and k % report_every == 0:
                progress(k, n_ticks)
    if progress is not None:
        progress(n_ticks, n_ticks)
    res = _result(design, swarm, out, S, every, dt, topo_names, diverged_at)
    for pol in policies:
        for c, v in pol.counters.items():
            counters[c] += v
    res.extra["counters"] = dict(counters)
    res.extra["arrivals"] = arrivals.__dict__.copy()
    return res
