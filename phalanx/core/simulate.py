"""The reference simulator: every follower, leader, the network and the adversary in one process.

It wires the step functions of :mod:`phalanx.core.dynamics` with the sampled-data information pattern
the distributed runtime uses: at tick k every agent samples y^c_i(t_k) = y_i(t_k) + y^a_i(t_k),
the estimates ζ_j(t_k) of its in-neighbours under σ(t_k) and the leader states it hears; these
are held over the step. Results are sampled every ``sample_s`` and carry the paper's metrics:
E(t) = (1/N) sqrt(Σ‖e_i‖²) with e_i = y_i − y_hi − Σ_k γ_k y_k, and the estimator error
max_i ‖ζ_i − Σ_k γ_k x_k‖.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from phalanx.core.attacks import AttackSchedule, ReplayLoader
from phalanx.core.gains import Design
from phalanx.core.dynamics import LeaderExosystem, Swarm
from phalanx.core.schedule import build_schedule

DIVERGED = 1e150


@dataclass
class SimResult:
    """Sampled trajectories of one run (arrays indexed [agent, sample, component])."""

    scenario: str
    method: str
    dt: float
    ids: list[int]
    leader_ids: list[int]
    times: np.ndarray
    E: np.ndarray
    estimator_error: np.ndarray
    tracking_error: np.ndarray
    zeta_error: np.ndarray
    attack_true: np.ndarray
    attack_est: np.ndarray
    y: np.ndarray
    yh: np.ndarray
    leader_y: np.ndarray
    reference_y: np.ndarray
    topology: list[str]
    diverged_at: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return result_json(self)

    def E_at(self, t: float) -> float:
        k = int(np.argmin(np.abs(self.times - t)))
        return float(self.E[k])


def _clean_list(a: np.ndarray) -> list[Any]:
    out = np.where(np.isfinite(a), a, np.nan).tolist()

    def fix(v: Any) -> Any:
        if isinstance(v, list):
            return [fix(x) for x in v]
        return None if (isinstance(v, float) and math.isnan(v)) else v

    return fix(out)


def result_json(r: SimResult) -> dict[str, Any]:
    """The `phalanx simulate --json` object (shared by `phalanx up --json` and `phalanx report`)."""
    return {
        "scenario": r.scenario,
        "method": r.method,
        "dt": r.dt,
        "times": [round(float(t), 12) for t in r.times],
        "E": _clean_list(r.E),
        "estimator_error": _clean_list(r.estimator_error),
        "tracking_error": {str(i): _clean_list(r.tracking_error[k]) for k, i in enumerate(r.ids)},
        "attack": {
            str(i): {"true": _clean_list(r.attack_true[k]), "estimated": _clean_list(r.attack_est[k])}
            for k, i in enumerate(r.ids)
        },
        "topology": list(r.topology),
        "diverged_at": r.diverged_at,
    }


def metrics(
    y: np.ndarray, yh: np.ndarray, leader_x: np.ndarray, zeta: np.ndarray, gammas: np.ndarray, C0: np.ndarray
) -> tuple[np.ndarray, float, float, np.ndarray]:
    """(e (N, p), E, estimator error, ζ errors (N, r)) at one instant.

    One definition for the simulator, `phalanx up --json` and `phalanx report`.
    """
    x_ref = gammas @ leader_x
    y_ref = C0 @ x_ref
    e = y - yh - y_ref
    N = y.shape[0]
    E = float(np.sqrt(np.sum(e * e)) / N)
    zerr = zeta - x_ref
    est = float(np.max(np.linalg.norm(zerr, axis=1)))
    return e, E, est, zerr


def simulate(
    design: Design,
    method: str | None = None,
    *,
    duration_s: float | None = None,
    dt: float | None = None,
    sample_s: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    replay_loader: ReplayLoader | None = None,
) -> SimResult:
    """Run the closed loop of the paper for one method.

    Parameters
    ----------
    design
        The scenario's design (gains and K0).
    method
        One of ``resilient``, ``paper``, ``no-compensation``, ``standard`` (default: the scenario's).
    duration_s, dt, sample_s
        Override the scenario's timing.
    progress
        Called as ``progress(done_ticks, total_ticks)`` now and then.
    replay_loader
        Reads the recording of a replay attack (``phalanx.core.mcapio.recorded_sensor_series``);
        needed only when the scenario has one.
    """
    sc = design.scenario
    method = method or sc.controller.method
    dt = float(dt if dt is not None else sc.timing.dt)
    duration = float(duration_s if duration_s is not None else sc.timing.duration_s)
    sample = float(sample_s if sample_s is not None else sc.timing.sample_s)
    timing = sc.timing.model_copy(update={"dt": dt, "duration_s": duration, "sample_s": sample})
    sc_t = sc.model_copy(update={"timing": timing})
    n_ticks = int(round(duration / dt))
    every = max(1, int(round(sample / dt)))
    sched = build_schedule(sc_t, duration)
    seg_of_tick = sched.topology_per_tick(n_ticks + 1)

    swarm = Swarm(design, method, dt=dt)
    ids = swarm.ids
    N = len(ids)
    p = swarm.layout.p
    gammas = sc.gammas()
    C0 = swarm.C0
    exo = LeaderExosystem(swarm.A0, C0, dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    by_agent: dict[int, list] = {i: [] for i in ids}
    for a in sc.attacks:
        by_agent[a.agent].append(a)
    where = {id(a): f"attacks[{n}].signal" for n, a in enumerate(sc.attacks)}
    attacks = [
        AttackSchedule.from_attacks(by_agent[i], p, replay_loader, [where[id(a)] for a in by_agent[i]]) for i in ids
    ]
    replayed = [n for n, a in enumerate(attacks) if a.replays]
    # per-topology matrices over the follower order
    import scipy.sparse as sp

    as_mat = sp.csr_matrix if N > 200 else np.asarray  # sparse pays off only for large swarms
    W = {name: as_mat(design.graphs[name].adjacency) for name in sched.names}
    Bl = {name: as_mat(design.graphs[name].leader_adjacency) for name in sched.names}
    D = {name: design.graphs[name].in_degree for name in sched.names}

    # attack signals, vectorised over chunks of ticks (memory stays O(N · chunk))
    chunk = max(1, min(n_ticks + 1, 2_000_000 // max(1, N * p)))
    ya_chunk = np.zeros((N, 0, p))
    chunk_start = 0

    def attack_at(k: int) -> np.ndarray:
        nonlocal ya_chunk, chunk_start
        if not (chunk_start <= k < chunk_start + ya_chunk.shape[1]):
            chunk_start = k
            t_c = np.arange(k, min(n_ticks + 1, k + chunk)) * dt
            ya_chunk = np.stack([a.value(t_c) for a in attacks], axis=0)
        return ya_chunk[:, k - chunk_start]

    S = n_ticks // every + 1
    out = {
        "E": np.full(S, np.nan),
        "est": np.full(S, np.nan),
        "e": np.full((N, S, p), np.nan),
        "zerr": np.full((N, S, swarm.layout.r), np.nan),
        "ya": np.full((N, S, p), np.nan),
        "yah": np.full((N, S, p), np.nan),
        "y": np.full((N, S, p), np.nan),
        "yh": np.full((N, S, p), np.nan),
        "ly": np.full((len(xl), S, p), np.nan),
        "ry": np.full((S, p), np.nan),
    }
    topo_names: list[str] = []
    z = swarm.z0.copy()
    diverged_at = None
    report_every = max(1, n_ticks // 200)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_ticks + 1):
            t = k * dt
            name = sched.names[seg_of_tick[k]]
            y = swarm.output(z)
            ya = attack_at(k)
            if replayed:
                ya = ya.copy()
                for n in replayed:  # y^a = y_recorded − y: a function of the live output
                    ya[n] += attacks[n].replay_value(t, y[n])
            if k % every == 0:
                s_idx = k // every
                yh = swarm.formation_output(z)
                e, E, est, zerr = metrics(y, yh, xl, swarm.zeta(z), gammas, C0)
                out["E"][s_idx] = E
                out["est"][s_idx] = est
                out["e"][:, s_idx] = e
                out["zerr"][:, s_idx] = zerr
                out["ya"][:, s_idx] = ya
                out["yah"][:, s_idx] = swarm.attack_estimate(z)
                out["y"][:, s_idx] = y
                out["yh"][:, s_idx] = yh
                out["ly"][:, s_idx] = exo.output(xl)
                out["ry"][s_idx] = C0 @ (gammas @ xl)
                topo_names.append(name)
            if k == n_ticks:
                break
            if diverged_at is None and not (np.all(np.isfinite(z)) and np.abs(z).max() < DIVERGED):
                diverged_at = t
            if diverged_at is not None:
                # keep the leader going for the plots; the followers' state is no longer finite
                z = np.full_like(z, np.nan)
                xl = exo.step(xl)
                continue
            yc = y + ya
            zeta = swarm.zeta(z)
            s = W[name] @ zeta + Bl[name] @ xl
            z = swarm.step(t, z, yc, s, D[name])
            xl = exo.step(xl)
            if progress is not None and k % report_every == 0:
                progress(k, n_ticks)
    if progress is not None:
        progress(n_ticks, n_ticks)
    times = np.arange(S) * every * dt
    return SimResult(
        scenario=sc.name,
        method=method,
        dt=dt,
        ids=list(ids),
        leader_ids=list(sc.leader_ids),
        times=times,
        E=out["E"],
        estimator_error=out["est"],
        tracking_error=out["e"],
        zeta_error=out["zerr"],
        attack_true=out["ya"],
        attack_est=out["yah"],
        y=out["y"],
        yh=out["yh"],
        leader_y=out["ly"],
        reference_y=out["ry"],
        topology=topo_names,
        diverged_at=diverged_at,
    )


def fit_rate(times: np.ndarray, values: np.ndarray, t_from: float, t_to: float) -> float:
    """Exponential rate λ of values ≈ c·exp(−λ t) on [t_from, t_to] (least squares on log)."""
    m = (times >= t_from) & (times <= t_to) & np.isfinite(values) & (values > 0)
    if m.sum() < 3:
        return math.nan
    slope = np.polyfit(times[m], np.log(values[m]), 1)[0]
    return float(-slope)
