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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phalanx.core.attack import AttackContext, Exosystem
from phalanx.core.attacks import Armed, AttackSchedule, ReplayLoader, arm_all
from phalanx.core.detection import Detection, DetectorBank, TickNoise, attack_windows, per_tick_reason
from phalanx.core.dynamics import LeaderExosystem, Swarm
from phalanx.core.gains import Design
from phalanx.core.metrics import estimator_error, performance_index, reference, swarm_metrics, tracking_error
from phalanx.core.network import NeighbourSums, NetworkModel, build_network
from phalanx.core.noise import SensorNoise
from phalanx.core.scenario import Attack, sample_every
from phalanx.core.schedule import TickSchedule, build_schedule
from phalanx.core.wire import jsonable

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
    detection: Detection | None = None  # the detectors' alarms (a scenario with a detector)

    def to_json(self) -> dict[str, Any]:
        return result_json(self)

    def E_at(self, t: float) -> float:
        k = int(np.argmin(np.abs(self.times - t)))
        return float(self.E[k])


def result_json(r: SimResult) -> dict[str, Any]:
    """The `phalanx simulate --json` object (shared by `phalanx up --json` and `phalanx report`)."""
    return {
        "scenario": r.scenario,
        "method": r.method,
        "dt": r.dt,
        "times": [round(float(t), 12) for t in r.times],
        "E": jsonable(r.E),
        "estimator_error": jsonable(r.estimator_error),
        "tracking_error": {str(i): jsonable(r.tracking_error[k]) for k, i in enumerate(r.ids)},
        "attack": {
            str(i): {"true": jsonable(r.attack_true[k]), "estimated": jsonable(r.attack_est[k])}
            for k, i in enumerate(r.ids)
        },
        "topology": list(r.topology),
        "diverged_at": r.diverged_at,
        **({"detection": r.detection.to_json()} if r.detection is not None else {}),
    }


STEPPERS: tuple[str, ...] = ("auto", "events", "blocks", "ticks")
# the event-jumping stepper holds the whole swarm's one-tick map as one dense matrix: past this
# many states a tick of batched per-agent products is cheaper than a dense matrix power
EVENTS_MAX_STATES = 400


def simulate(
    design: Design,
    method: str | None = None,
    *,
    duration_s: float | None = None,
    dt: float | None = None,
    sample_s: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    replay_loader: ReplayLoader | None = None,
    integrator: str = "exact",
    stepper: str = "auto",
    observe: Callable[[int, Swarm, np.ndarray], None] | None = None,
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
        needed only when the scenario has one. Every attack is prepared once, before the run, with
        the run's dt, ``method`` and ``design`` and this loader (:class:`~phalanx.core.attack.AttackContext`).
    integrator
        ``exact`` (zero-order hold by matrix exponential, default) or ``rk4``, for the linear
        methods (:class:`~phalanx.core.dynamics.Swarm`); ``paper`` always takes RK4 stages.
    stepper
        ``ticks``: one :meth:`Swarm.step` per tick, as an agent process does. ``events``: the
        whole swarm, the leaders and the attack signals as one autonomous linear system between
        events (samples, topology switches, attack starts and stops), advanced by cached powers
        of its exact one-tick map: the same numbers to round-off, without per-tick Python work.
        ``blocks``, for large swarms: the leader-estimate network (ζ, which reads nothing but ζ
        and the leaders) one sparse product per tick, and every agent's own state jumped from
        event to event by batched per-agent powers driven by the neighbour sums it heard.
        Both need a linear method, the exact integrator and attacks whose component declares a
        linear exosystem (:meth:`phalanx.core.attack.AttackComponent.exosystem`: every built-in
        but random_walk and replay), and no sensor noise or detector (those need every tick's y^c
        and innovation: :func:`phalanx.core.detection.per_tick_reason`). ``auto`` (default) takes
        ``events`` up to ``EVENTS_MAX_STATES`` states, else ``blocks``, else ``ticks``.
    observe
        Called as ``observe(k, swarm, z)`` with every agent's local state at each tick k (before
        its step): what an agent publishes at that tick is read from it (``phalanx conformance``
        compares an implementation with this); needs ``stepper="ticks"`` (chosen when given).
    """
    if stepper not in STEPPERS:
        raise ValueError(f"unknown stepper '{stepper}' (choose from {', '.join(STEPPERS)})")
    sc = design.scenario
    method = method or sc.controller.method
    dt = float(dt if dt is not None else sc.timing.dt)
    duration = float(duration_s if duration_s is not None else sc.timing.duration_s)
    sample = float(sample_s if sample_s is not None else sc.timing.sample_s)
    n_ticks = int(round(duration / dt))
    every = sample_every(sample, dt)
    sched = build_schedule(sc, duration, dt=dt)
    seg_of_tick = sched.topology_per_tick(n_ticks + 1)

    swarm = Swarm(design, method, dt=dt, integrator=integrator)
    ids = swarm.ids
    p = swarm.layout.p
    # every attack prepared once for this run (what its component needs: the agent, dt, the method
    # in force, the design, the recording loader), in the scenario's order
    context = AttackContext(p=p, dt=dt, method=method, design=design, loader=replay_loader, seed=sc.seed)
    armed = arm_all(sc.attacks, context)
    attacks = [AttackSchedule(p, [e for e in armed if e.agent == i]) for i in ids]
    gens = [e.exosystem(dt) for e in armed]  # None: no linear exosystem generates it
    net = build_network(sc.network, seed=sc.seed, dt=dt, source=sc.source)
    per_tick = per_tick_reason(sc)  # sensor noise and detectors: every tick's y^c and innovation
    why_not = {
        "events": per_tick or _events_unavailable(swarm, armed, gens, len(sc.leaders), network=net),
        "blocks": per_tick or _blocks_unavailable(swarm, armed, gens, network=net),
        "ticks": "",
    }
    if stepper != "auto" and why_not[stepper]:
        raise ValueError(f"stepper '{stepper}' is not available here: {why_not[stepper]}")
    if observe is not None and stepper not in ("auto", "ticks"):
        raise ValueError(f"observe needs stepper 'ticks' (every tick's state), not '{stepper}'")
    chosen = (
        "ticks"
        if observe is not None
        else (stepper if stepper != "auto" else next(k for k in ("events", "blocks", "ticks") if not why_not[k]))
    )
    if chosen == "ticks":
        res = _run_ticks(
            design,
            swarm,
            sched,
            seg_of_tick,
            attacks,
            n_ticks,
            every,
            dt,
            progress,
            network=net if net.impaired else None,
            observe=observe,
        )
    else:
        jump = {"events": _run_events, "blocks": _run_blocks}[chosen]
        exos = [g for g in gens if g is not None]
        res = jump(design, swarm, sched, seg_of_tick, attacks, n_ticks, every, dt, progress, exos)
    res.extra["stepper"] = chosen
    res.extra["integrator"] = swarm.integrator if not swarm.nonlinear else "rk4"
    return res


def _linear_unavailable(swarm: Swarm, armed: list[Armed], gens: list[Exosystem | None]) -> str:
    """Why neither jumping stepper can run this swarm ('' when they can)."""
    if swarm.nonlinear:
        return f"method '{swarm.method}' is nonlinear"
    if swarm.integrator != "exact":
        return f"integrator '{swarm.integrator}' is not the exact hold"
    for n, (a, g) in enumerate(zip(armed, gens, strict=True)):
        if g is None:
            what = "reads the live sensor" if a.reads_sensor else "not generated by a linear exosystem"
            return f"attacks[{n}] is a {a.kind} signal ({what})"
    return ""


def _network_unavailable(network: NetworkModel | None) -> str:
    """Why neither jumping stepper can run under this network ('' when it can): an impairment
    changes who hears whom tick by tick (loss, delay, partitions), so the one-tick map is not
    constant between the events the jumping steppers know."""
    if network is None or not network.impaired:
        return ""
    return f"the network impairs links tick by tick ({network.describe()})"


def _events_unavailable(
    swarm: Swarm,
    armed: list[Armed],
    gens: list[Exosystem | None],
    n_leaders: int,
    *,
    network: NetworkModel | None = None,
) -> str:
    """Why the whole-swarm event-jumping stepper cannot run this swarm ('' when it can)."""
    why = _network_unavailable(network) or _linear_unavailable(swarm, armed, gens)
    if why:
        return why
    n_states = swarm.z0.size + n_leaders * swarm.layout.r + sum(g.g0.size for g in gens if g is not None)
    if n_states > EVENTS_MAX_STATES:
        return f"{n_states} states is more than {EVENTS_MAX_STATES}"
    return ""


def _blocks_unavailable(
    swarm: Swarm, armed: list[Armed], gens: list[Exosystem | None], *, network: NetworkModel | None = None
) -> str:
    """Why the per-agent block stepper cannot run this swarm ('' when it can): besides a linear
    method, the leader estimate ζ must read only ζ and the network (F, J, Dz zero from the rest
    into ζ's rows), so that the network part can run apart from the agents' own states."""
    why = _network_unavailable(network) or _linear_unavailable(swarm, armed, gens)
    if why:
        return why
    ze = swarm.layout.slices["zeta"]
    rest = np.ones(swarm.layout.nz, bool)
    rest[ze] = False
    if np.any(swarm.F[:, ze][:, :, rest]) or np.any(swarm.J[:, ze]) or np.any(swarm.Dz[:, ze][:, :, rest]):
        return "the leader estimate reads more than the network"
    return ""


def _empty_outputs(N: int, S: int, p: int, r: int, M: int) -> dict[str, np.ndarray]:
    return {
        "E": np.full(S, np.nan),
        "est": np.full(S, np.nan),
        "e": np.full((N, S, p), np.nan),
        "zerr": np.full((N, S, r), np.nan),
        "ya": np.full((N, S, p), np.nan),
        "yah": np.full((N, S, p), np.nan),
        "y": np.full((N, S, p), np.nan),
        "yh": np.full((N, S, p), np.nan),
        "ly": np.full((M, S, p), np.nan),
        "ry": np.full((S, p), np.nan),
    }


def _record(
    out: dict[str, np.ndarray],
    s_idx: int,
    swarm: Swarm,
    exo: LeaderExosystem,
    z: np.ndarray,
    y: np.ndarray,
    ya: np.ndarray,
    xl: np.ndarray,
    gammas: np.ndarray,
) -> None:
    """Sample ``s_idx`` of every output series (the tick-by-tick steppers share it)."""
    C0 = swarm.C0
    yh = swarm.formation_output(z)
    e, E, est, zerr = swarm_metrics(y, yh, xl, swarm.zeta(z), gammas, C0)
    out["E"][s_idx], out["est"][s_idx] = E, est
    out["e"][:, s_idx], out["zerr"][:, s_idx] = e, zerr
    out["ya"][:, s_idx], out["yah"][:, s_idx] = ya, swarm.attack_estimate(z)
    out["y"][:, s_idx], out["yh"][:, s_idx] = y, yh
    out["ly"][:, s_idx] = exo.output(xl)
    out["ry"][s_idx] = C0 @ reference(gammas, xl)


def _result(
    design: Design,
    swarm: Swarm,
    out: dict[str, np.ndarray],
    S: int,
    every: int,
    dt: float,
    topo_names: list[str],
    diverged_at: float | None,
) -> SimResult:
    sc = design.scenario
    return SimResult(
        scenario=sc.name,
        method=swarm.method,
        dt=dt,
        ids=list(swarm.ids),
        leader_ids=list(sc.leader_ids),
        times=np.arange(S) * every * dt,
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


def _graph_matrices(
    design: Design, names: tuple[str, ...], N: int
) -> tuple[dict[str, Any], dict[str, Any], dict[str, np.ndarray]]:
    import scipy.sparse as sp

    # sparse pays off only for large swarms
    as_mat: Callable[[np.ndarray], Any] = sp.csr_matrix if N > 200 else np.asarray
    W = {name: as_mat(design.graphs[name].adjacency) for name in names}
    Bl = {name: as_mat(design.graphs[name].leader_adjacency) for name in names}
    D = {name: design.graphs[name].in_degree for name in names}
    return W, Bl, D


def _run_ticks(
    design: Design,
    swarm: Swarm,
    sched: TickSchedule,
    seg_of_tick: np.ndarray,
    attacks: list[AttackSchedule],
    n_ticks: int,
    every: int,
    dt: float,
    progress: Callable[[int, int], None] | None,
    *,
    network: NetworkModel | None = None,
    observe: Callable[[int, Swarm, np.ndarray], None] | None = None,
) -> SimResult:
    """One :meth:`Swarm.step` per tick (the agents' own information pattern, any method); under an
    impairing ``network``, each agent hears what netem's lockstep delivery rule lets through
    (:class:`~phalanx.core.network.NeighbourSums`)."""
    sc = design.scenario
    ids = swarm.ids
    N = len(ids)
    p = swarm.layout.p
    gammas = sc.gammas()
    C0 = swarm.C0
    exo = LeaderExosystem(swarm.A0, C0, dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    replayed = [n for n, a in enumerate(attacks) if a.reads_sensor]
    W, Bl, D = _graph_matrices(design, sched.names, N)
    heard = _neighbour_sums(design, network, swarm.layout.r)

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
    out = _empty_outputs(N, S, p, swarm.layout.r, len(xl))
    topo_names: list[str] = []
    # sensor noise (drawn per tick, as the agents' sensors add it) and the detectors on ỹ_k
    sensor_noise = SensorNoise.of(sc)
    noise = TickNoise(sensor_noise, ids, n_ticks) if sensor_noise is not None else None
    bank = DetectorBank.of(sc, swarm, sensor_noise)
    alarms: list[list[int]] = [[] for _ in ids]
    stat_samples = np.full((N, S), np.nan)
    last_stat = np.full(N, np.nan)
    z = swarm.z0.copy()
    diverged_at = None
    report_every = max(1, n_ticks // 200)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_ticks + 1):
            t = k * dt
            name = sched.names[seg_of_tick[k]]
            y = swarm.output(z)
            y_sensor = y if noise is None else y + noise.at(k)  # what the sensor reads (and sends)
            ya = attack_at(k)
            if replayed:
                ya = ya.copy()
                for n in replayed:  # e.g. replay, y^a = y_recorded − y: a function of the live output
                    ya[n] += attacks[n].sensor_value(t, y_sensor[n])
            if k % every == 0:
                _record(out, k // every, swarm, exo, z, y, ya, xl, gammas)
                topo_names.append(name)
                stat_samples[:, k // every] = last_stat
            if observe is not None:
                observe(k, swarm, z)
            if k == n_ticks:
                break
            if diverged_at is None and not _finite_state(z):
                diverged_at = t
            if diverged_at is not None:
                # keep the leader going for the plots; the followers' state is no longer finite
                z = np.full_like(z, np.nan)
                xl = exo.step(xl)
                continue
            yc = y_sensor + ya
            if bank is not None:
                st = bank.step(k, yc - np.matmul(swarm.Y, z[..., None])[..., 0])
                last_stat = st.statistic
                for g in np.flatnonzero(st.alarm):
                    alarms[g].append(k)
            zeta = swarm.zeta(z)
            if heard is None:
                s, d = W[name] @ zeta + Bl[name] @ xl, D[name]
            else:
                s, d = heard(k, name, zeta, xl)
            z = swarm.step(t, z, yc, s, d)
            xl = exo.step(xl)
            if progress is not None and k % report_every == 0:
                progress(k, n_ticks)
    if progress is not None:
        progress(n_ticks, n_ticks)
    res = _result(design, swarm, out, S, every, dt, topo_names, diverged_at)
    if bank is not None:
        res.detection = Detection(
            bank.kind,
            list(ids),
            dt,
            bank.armed_tick,
            n_ticks,
            {i: np.asarray(alarms[g], np.int64) for g, i in enumerate(ids)},
            stat_samples,
            bank.threshold(),
            attack_windows(sc),
            bank.nominal_rate,
        )
    return res


def _neighbour_sums(design: Design, network: NetworkModel | None, r: int) -> NeighbourSums | None:
    """The per-tick neighbour sums under an impairing network (None: the topology's own)."""
    if network is None or not network.impaired:
        return None
    sc = design.scenario
    topologies = {
        name: [(int(e[0]), int(e[1]), float(e[2]) if len(e) == 3 else 1.0) for e in topo.edges]
        for name, topo in sc.topologies.items()
    }
    return NeighbourSums(network, topologies, sc.follower_ids, sc.leader_ids, r)


def _finite_state(z: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(z)) and np.abs(z).max() < DIVERGED)


# ---- the event-jumping stepper ---------------------------------------------------------------


def _event_ticks(
    attacks: list[Attack], seg_of_tick: np.ndarray, n_ticks: int, every: int, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(the configuration in force from each stop on [topology, attacks in force...], the stops,
    the sample ticks, the last tick whose state the divergence rule checks). Between two stops the
    configuration holds; the stops are the samples, the ticks where the topology or the set of
    attacks in force changes, the last checked tick and the end."""
    seg = seg_of_tick[: n_ticks + 1]
    changes = [np.flatnonzero(np.diff(seg)) + 1]
    masks = []
    for a in attacks:  # one attack at a time: memory O(ticks), not O(ticks x attacks)
        on = _active_per_tick(a, n_ticks, dt)
        changes.append(np.flatnonzero(np.diff(on)) + 1)
        masks.append(on)
    ch = np.concatenate(changes)
    sample_ticks = np.arange(n_ticks // every + 1) * every
    last_checked = n_ticks - 1  # the per-tick loop checks the state of every tick before its step
    stops = np.unique(np.concatenate([sample_ticks, ch[ch < n_ticks], [n_ticks, max(last_checked, 0)]]))
    rows = np.empty((len(stops), 1 + len(attacks)), dtype=np.int64)
    rows[:, 0] = seg[stops]
    for n, on in enumerate(masks):
        rows[:, 1 + n] = on[stops]
    return rows, stops, sample_ticks, last_checked


def _active_per_tick(a: Attack, n_ticks: int, dt: float) -> np.ndarray:
    """Ticks at which the attack is in force, by the rule of AttackSchedule.value."""
    t = np.arange(n_ticks + 1) * dt
    stop = np.inf if a.stop_s is None else a.stop_s
    return (t >= a.start_s - 1e-12) & (t < stop - 1e-12)


def _run_events(
    design: Design,
    swarm: Swarm,
    sched: TickSchedule,
    seg_of_tick: np.ndarray,
    attacks: list[AttackSchedule],
    n_ticks: int,
    every: int,
    dt: float,
    progress: Callable[[int, int], None] | None,
    exos: list[Exosystem],
) -> SimResult:
    """The swarm, its leaders and its attack generators as X(t_{k+1}) = G_c X(t_k), G_c constant
    between events; X is advanced from event to event by cached powers G_c^L.

    X = [z_1..z_N | x_1..x_M | g_1..g_A]. Row block i of G_c is agent i's exact one-tick map
    (:meth:`Swarm.discretization` under the topology in force) with y^c_i = C_i x_i + Σ R_a g_a
    over the attacks a in force on i and s_i = Σ_j a_ij ζ_j + Σ_k a_ik x_k substituted; the
    leaders advance by exp(A0 dt), each generator by its Φ_a.
    """
    sc = design.scenario
    ids = swarm.ids
    N = len(ids)
    lay = swarm.layout
    p, r, nz = lay.p, lay.r, lay.nz
    M = len(sc.leaders)
    C0 = swarm.C0
    gammas = sc.gammas()
    exo = LeaderExosystem(swarm.A0, C0, dt)
    row = {fid: k for k, fid in enumerate(ids)}
    gens = [(g.Phi, g.R, g.g0) for g in exos]
    g_off = np.cumsum([0] + [g[0].shape[0] for g in gens])
    nzN, nl = N * nz, M * r
    dim = nzN + nl + int(g_off[-1])
    ze = swarm.layout.slices["zeta"]

    # constant part: leaders and generators
    base = np.zeros((dim, dim))
    for k in range(M):
        o = nzN + k * r
        base[o : o + r, o : o + r] = exo.Phi
    for n, (Phi_g, _, _) in enumerate(gens):
        o = nzN + nl + g_off[n]
        base[o : o + Phi_g.shape[0], o : o + Phi_g.shape[0]] = Phi_g

    stop_rows, stops, sample_ticks, last_checked = _event_ticks(sc.attacks, seg_of_tick, n_ticks, every, dt)

    maps: dict[bytes, np.ndarray] = {}

    def one_tick(j: int) -> np.ndarray:
        """G_c for the configuration in force from stop j on."""
        key = stop_rows[j].tobytes()
        hit = maps.get(key)
        if hit is not None:
            return hit
        g = design.graphs[sched.names[int(stop_rows[j, 0])]]
        step = swarm.discretization(g.in_degree)
        G = base.copy()
        for i in range(N):
            o = i * nz
            Byc = step[i, :, nz : nz + p]
            Bs = step[i, :, nz + p :]
            G[o : o + nz, o : o + nz] = step[i, :, :nz] + Byc @ swarm.Cy[i]
            for nb in np.flatnonzero(g.adjacency[i]):
                G[o : o + nz, nb * nz + ze.start : nb * nz + ze.stop] += g.adjacency[i, nb] * Bs
            for k_ in np.flatnonzero(g.leader_adjacency[i]):
                G[o : o + nz, nzN + k_ * r : nzN + (k_ + 1) * r] += g.leader_adjacency[i, k_] * Bs
        for n, a in enumerate(sc.attacks):
            R = gens[n][1]
            if stop_rows[j, 1 + n] and R.shape[1]:
                i = row[a.agent]
                go = nzN + nl + g_off[n]
                G[i * nz : (i + 1) * nz, go : go + R.shape[1]] += step[i, :, nz : nz + p] @ R
        maps[key] = G
        return G

    S = len(sample_ticks)
    # one matrix per interval between stops: G_c^L, computed once per (configuration, L)
    keys = np.column_stack([stop_rows[:-1], np.diff(stops)])
    starts = np.r_[0, np.flatnonzero(np.any(np.diff(keys, axis=0) != 0, axis=1)) + 1]
    ends = np.r_[starts[1:], len(keys)]
    index: dict[bytes, int] = {}
    powers: list[np.ndarray] = []
    run_of = np.empty(len(starts), dtype=np.int64)
    for q, a in enumerate(starts.tolist()):
        kb = keys[a].tobytes()
        if kb not in index:
            index[kb] = len(powers)
            powers.append(np.linalg.matrix_power(one_tick(a), int(keys[a, -1])))
        run_of[q] = index[kb]
    which = np.repeat(run_of, ends - starts)  # the power used by each interval between stops
    X = np.zeros(dim)
    X[:nzN] = swarm.z0.ravel()
    X[nzN : nzN + nl] = np.array([ld.x0 for ld in sc.leaders], float).ravel()
    for n, (_, _, g0) in enumerate(gens):
        X[nzN + nl + g_off[n] : nzN + nl + g_off[n + 1]] = g0
    at_stop = np.empty((len(stops), dim))
    at_stop[0] = X
    # runs of equal consecutive jumps (the samples between two events) are advanced by doubling:
    # [x, Px] -> [x, Px, P²x, P³x] -> ..., log2(run) matrix products instead of one per sample
    with np.errstate(over="ignore", invalid="ignore"):
        for q, (a, b) in enumerate(zip(starts.tolist(), ends.tolist(), strict=True)):
            _orbit(powers[run_of[q]], at_stop, a, b - a)
            if progress is not None:
                progress(int(stops[b]), n_ticks)
        # the per-tick loop's divergence rule, checked at every stop, then located to the tick
        checked = stops <= last_checked
        ok = np.abs(at_stop[:, :nzN]).max(axis=1) < DIVERGED
        bad = np.flatnonzero(checked & ~ok)
        diverged_tick: int | None = None
        if bad.size:
            nb = int(bad[0])  # stop 0 is the validated initial state
            diverged_tick = _first_bad_tick(at_stop[nb - 1], int(stops[nb - 1]), int(stops[nb]), one_tick(nb - 1), nzN)
            # leaders and generators are autonomous: redo them from there without the swarm
            lg = slice(nzN, dim)
            for n in range(nb, len(stops)):
                at_stop[n, lg] = powers[which[n - 1]][lg, lg] @ at_stop[n - 1, lg]
    if progress is not None:
        progress(n_ticks, n_ticks)

    # the samples, all at once: every readout is one product with the stacked sample states
    Xs = at_stop[np.searchsorted(stops, sample_ticks)]
    if diverged_tick is not None:
        Xs[sample_ticks > diverged_tick, :nzN] = np.nan
    ze_s = swarm.layout.slices["zeta"]
    Ra = swarm.attack_estimate_matrix
    R = np.zeros((N, 2 * p + r + p, N * nz))  # per agent: y, y_h, ζ, ŷ^a
    for i in range(N):
        blk = slice(i * nz, (i + 1) * nz)
        R[i, :p, blk] = swarm.Cy[i]
        R[i, p : 2 * p, blk] = swarm.Ch[i]
        R[i, 2 * p + np.arange(r), i * nz + ze_s.start + np.arange(r)] = 1.0
        R[i, 2 * p + r :, blk] = Ra[i]
    reads = (Xs[:, :nzN] @ R.reshape(-1, nzN).T).reshape(S, N, 2 * p + r + p)
    y, yh = reads[:, :, :p], reads[:, :, p : 2 * p]
    zeta, yah = reads[:, :, 2 * p : 2 * p + r], reads[:, :, 2 * p + r :]
    xl = Xs[:, nzN : nzN + nl].reshape(S, M, r)
    x_ref = reference(gammas, xl)
    y_ref = x_ref @ C0.T
    e = tracking_error(y, yh, y_ref)
    zerr, est = estimator_error(zeta, x_ref)
    out = {
        "E": performance_index(e),
        "est": est,
        "e": e.transpose(1, 0, 2),
        "zerr": zerr.transpose(1, 0, 2),
        "ya": np.stack([a.value(sample_ticks * dt) for a in attacks], axis=0),
        "yah": yah.transpose(1, 0, 2),
        "y": y.transpose(1, 0, 2),
        "yh": yh.transpose(1, 0, 2),
        "ly": (xl @ C0.T).transpose(1, 0, 2),
        "ry": y_ref,
    }
    topo_names = [sched.names[seg_of_tick[k]] for k in sample_ticks]
    diverged_at = None if diverged_tick is None else diverged_tick * dt
    return _result(design, swarm, out, S, every, dt, topo_names, diverged_at)


def _run_blocks(
    design: Design,
    swarm: Swarm,
    sched: TickSchedule,
    seg_of_tick: np.ndarray,
    attacks: list[AttackSchedule],
    n_ticks: int,
    every: int,
    dt: float,
    progress: Callable[[int, int], None] | None,
    exos: list[Exosystem],
) -> SimResult:
    """Large swarms: the network part per tick, every agent's own state from event to event.

    The leader estimates ζ_i read only ζ_j and the leaders (:func:`_blocks_unavailable`), so
    [ζ_1..ζ_N | x_1..x_M] is advanced alone, one sparse product per tick, which also yields each
    agent's neighbour sum s_i(t_k). Given those, agent i's state with its attack generators,
    v_i = [z_i | g_i], is a linear system of its own, v(t_{k+1}) = A_i v(t_k) + B_i s_i(t_k); over
    an interval of L ticks without events v(t_{k+L}) = A_i^L v(t_k) + Σ_m A_i^{L−1−m} B_i s_i(t_{k+m}),
    one batched product per interval for the whole swarm, with A_i^L and the sum's matrix cached
    per (configuration, L).
    """
    import scipy.sparse as sp

    sc = design.scenario
    ids = swarm.ids
    N = len(ids)
    lay = swarm.layout
    p, r, nz = lay.p, lay.r, lay.nz
    M = len(sc.leaders)
    C0 = swarm.C0
    gammas = sc.gammas()
    exo = LeaderExosystem(swarm.A0, C0, dt)
    row = {fid: k for k, fid in enumerate(ids)}
    ze = lay.slices["zeta"]

    # every agent's attack generators, stacked after its own state
    gens = [(g.Phi, g.R, g.g0) for g in exos]
    used = np.zeros(N, dtype=np.int64)
    g_off: list[int] = []
    for a, (Phi_g, _, _) in zip(sc.attacks, gens, strict=True):
        i = row[a.agent]
        g_off.append(int(used[i]))
        used[i] += Phi_g.shape[0]
    ng = int(used.max(initial=0))
    nv = nz + ng
    V = np.zeros((N, nv))
    V[:, :nz] = swarm.z0
    Phig = np.zeros((N, ng, ng))
    for a, (Phi_g, _, g0), o in zip(sc.attacks, gens, g_off, strict=True):
        i, k = row[a.agent], Phi_g.shape[0]
        Phig[i, o : o + k, o : o + k] = Phi_g
        V[i, nz + o : nz + o + k] = g0

    stop_rows, stops, sample_ticks, last_checked = _event_ticks(sc.attacks, seg_of_tick, n_ticks, every, dt)
    S = len(sample_ticks)

    nets: dict[int, Any] = {}

    def network(seg: int) -> Any:
        """[s; ζ+; x+] = H [ζ; x] under topology seg (sparse)."""
        hit = nets.get(seg)
        if hit is not None:
            return hit
        g = design.graphs[sched.names[seg]]
        step = swarm.discretization(g.in_degree)
        Azz = step[:, ze][:, :, ze]
        Bzs = step[:, ze, nz + p :]
        eye_r = sp.identity(r, format="csr")
        Ssum = sp.hstack(
            [sp.kron(sp.csr_matrix(g.adjacency), eye_r), sp.kron(sp.csr_matrix(g.leader_adjacency), eye_r)]
        )
        top = sp.hstack([sp.block_diag(list(Azz)), sp.csr_matrix((N * r, M * r))]) + sp.block_diag(list(Bzs)) @ Ssum
        lead = sp.hstack([sp.csr_matrix((M * r, N * r)), sp.kron(sp.identity(M), sp.csr_matrix(exo.Phi))])
        H = sp.vstack([Ssum, top, lead]).tocsr()
        nets[seg] = H
        return H

    # per agent, the readouts y, y_h, ζ, ŷ^a of its own state
    n_read = 2 * p + r + p
    R_out = np.zeros((N, n_read, nv))
    R_out[:, :p, :nz] = swarm.Cy
    R_out[:, p : 2 * p, :nz] = swarm.Ch
    R_out[:, 2 * p + np.arange(r), ze.start + np.arange(r)] = 1.0
    R_out[:, 2 * p + r :, :nz] = swarm.attack_estimate_matrix

    locals_: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def local(j: int) -> tuple[np.ndarray, np.ndarray]:
        """(A_i, B_i) of every agent's own state in the configuration in force from stop j on."""
        key = stop_rows[j].tobytes()
        hit = locals_.get(key)
        if hit is not None:
            return hit
        g = design.graphs[sched.names[int(stop_rows[j, 0])]]
        step = swarm.discretization(g.in_degree)
        Byc = step[:, :, nz : nz + p]
        Av = np.zeros((N, nv, nv))
        Av[:, :nz, :nz] = step[:, :, :nz] + np.matmul(Byc, swarm.Cy)
        Av[:, nz:, nz:] = Phig
        for n, (a, (_, R, _), o) in enumerate(zip(sc.attacks, gens, g_off, strict=True)):
            if stop_rows[j, 1 + n] and R.shape[1]:
                i = row[a.agent]
                Av[i, :nz, nz + o : nz + o + R.shape[1]] += Byc[i] @ R
        Bv = np.zeros((N, nv, r))
        Bv[:, :nz] = step[:, :, nz + p :]
        locals_[key] = (Av, Bv)
        return Av, Bv

    jumps: dict[tuple[bytes, int], np.ndarray] = {}

    def jump(j: int, L: int) -> np.ndarray:
        """[[A^L, A^{L−1} B .. A B, B], [R A^L, R (A^{L−1} B .. B)]] per agent: from [v(t_k); s over
        the interval] to [v(t_{k+L}); its readouts], one batched product."""
        key = (stop_rows[j].tobytes(), L)
        hit = jumps.get(key)
        if hit is not None:
            return hit
        Av, Bv = local(j)
        W = np.empty((N, nv + n_read, nv + L * r))
        W[:, :nv, :nv] = np.linalg.matrix_power(Av, L)
        T = Bv
        for m in range(L - 1, -1, -1):
            W[:, :nv, nv + m * r : nv + (m + 1) * r] = T
            if m:
                T = np.matmul(Av, T)
        W[:, nv:] = np.matmul(R_out, W[:, :nv])
        jumps[key] = W
        return W

    sample_stop = np.searchsorted(stops, sample_ticks)
    is_sample = np.zeros(len(stops), bool)
    is_sample[sample_stop] = True
    reads = np.full((S, N, n_read), np.nan)
    lead = np.empty((S, M * r))
    Zt = np.concatenate([swarm.z0[:, ze].ravel(), np.array([ld.x0 for ld in sc.leaders], float).ravel()])
    Nr = N * r
    reads[0] = np.matmul(R_out, V[..., None])[..., 0]
    lead[0] = Zt[Nr:]
    j_sample = 1
    diverged_tick: int | None = None
    report_every = max(1, len(stops) // 200)
    u = np.empty((N, nv + 20 * r, 1))
    with np.errstate(over="ignore", invalid="ignore"):
        for n in range(1, len(stops)):
            k0, k1 = int(stops[n - 1]), int(stops[n])
            L = k1 - k0
            H = network(int(stop_rows[n - 1, 0]))
            if u.shape[1] != nv + L * r:
                u = np.empty((N, nv + L * r, 1))
            s_part = u[:, nv:, 0].reshape(N, L, r)
            for m in range(L):  # the network, tick by tick; the neighbour sums go straight into u
                nxt = H @ Zt
                s_part[:, m] = nxt[:Nr].reshape(N, r)
                Zt = nxt[Nr:]
            if diverged_tick is None:
                u[:, :nv, 0] = V
                vr = np.matmul(jump(n - 1, L), u)[..., 0]
                V_next = vr[:, :nv]
                if k1 <= last_checked and not _finite_state(V_next[:, :nz]):
                    diverged_tick = k1
                    Av, Bv = local(n - 1)
                    Vt = V
                    for m in range(L):
                        if not _finite_state(Vt[:, :nz]):
                            diverged_tick = k0 + m
                            break
                        Vt = np.matmul(Av, Vt[..., None])[..., 0] + np.matmul(Bv, s_part[:, m, :, None])[..., 0]
                V = V_next
            if is_sample[n]:
                if diverged_tick is None or k1 <= diverged_tick:
                    reads[j_sample] = vr[:, nv:]
                lead[j_sample] = Zt[Nr:]
                j_sample += 1
            if progress is not None and n % report_every == 0:
                progress(k1, n_ticks)
    if progress is not None:
        progress(n_ticks, n_ticks)
    y, yh = reads[:, :, :p], reads[:, :, p : 2 * p]
    zeta, yah = reads[:, :, 2 * p : 2 * p + r], reads[:, :, 2 * p + r :]
    xl = lead.reshape(S, M, r)
    x_ref = reference(gammas, xl)
    y_ref = x_ref @ C0.T
    e = tracking_error(y, yh, y_ref)
    zerr, est = estimator_error(zeta, x_ref)
    out = {
        "E": performance_index(e),
        "est": est,
        "e": e.transpose(1, 0, 2),
        "zerr": zerr.transpose(1, 0, 2),
        "yah": yah.transpose(1, 0, 2),
        "y": y.transpose(1, 0, 2),
        "yh": yh.transpose(1, 0, 2),
        "ly": (xl @ C0.T).transpose(1, 0, 2),
        "ry": y_ref,
    }
    out["ya"] = np.stack([a.value(sample_ticks * dt) for a in attacks], axis=0)
    topo_names = [sched.names[seg_of_tick[k]] for k in sample_ticks]
    diverged_at = None if diverged_tick is None else diverged_tick * dt
    return _result(design, swarm, out, S, every, dt, topo_names, diverged_at)


def _orbit(P: np.ndarray, at: np.ndarray, first: int, count: int) -> None:
    """at[first + m] = P^m at[first] for m = 1..count, by doubling (log2(count) products)."""
    have = 1  # at[first .. first + have - 1] are known, Pk = P^have
    Pk = P
    while have <= count:
        take = min(have, count + 1 - have)
        at[first + have : first + have + take] = at[first : first + take] @ Pk.T
        have += take
        if have <= count:
            Pk = Pk @ Pk
    return None


def _first_bad_tick(X: np.ndarray, k_from: int, k_to: int, G: np.ndarray, nzN: int) -> int:
    """The first tick in [k_from, k_to] whose swarm state is not finite or past DIVERGED, stepping
    X (the state at k_from) by the one-tick map G in force over the interval; k_to is bad."""
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(k_from, k_to):
            if not _finite_state(X[:nzN]):
                return k
            X = G @ X
    return k_to


def fit_rate(times: np.ndarray, values: np.ndarray, t_from: float, t_to: float) -> float:
    """Exponential rate λ of values ≈ c·exp(−λ t) on [t_from, t_to] (least squares on log)."""
    m = (times >= t_from) & (times <= t_to) & np.isfinite(values) & (values > 0)
    if m.sum() < 3:
        return math.nan
    slope = np.polyfit(times[m], np.log(values[m]), 1)[0]
    return float(-slope)
