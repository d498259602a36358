"""The `phalanx simulate --json` object, computed from the messages a distributed run published.

Pure (no Zenoh): ``phalanx up --json`` feeds it what it heard live, ``phalanx report`` what an
MCAP recording holds. The sampling rule is the reference simulator's: sample s is tick
``k = s·every`` with ``every = round(sample_s / dt)``, and every quantity of sample s is the state
*at* tick k, before the step from k (an agent's TelemetryMsg(k) carries exactly that). The metrics
are :func:`phalanx.core.metrics.swarm_metrics`, so the numbers are those of ``phalanx simulate`` whenever the
messages are.

Gaps are tolerated: a follower with no TelemetryMsg at a sampled tick (dead, restarting, lost)
is NaN there (null in JSON) and E is computed over the followers that reported; a leader state
missing at a tick is propagated exactly from the latest earlier one with expm(A0·dt·Δk).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg as sla

from phalanx.core.detection import detection_from_telemetry
from phalanx.core.metrics import reference, swarm_metrics
from phalanx.core.scenario import Scenario, sample_every
from phalanx.core.simulate import DIVERGED, SimResult, result_json
from phalanx.core.wire import AttackMsg, LeaderMsg, TelemetryMsg, TopologyMsg


def _last_by(items: list[Any], key: Any) -> dict[Any, Any]:
    """Index messages by key; a later message for the same key wins (e.g. a restarted agent)."""
    out: dict[Any, Any] = {}
    for m in items:
        out[key(m)] = m
    return out


class _LeaderTrack:
    """x_k at any tick from the LeaderMsgs received, filling gaps exactly with the exosystem."""

    def __init__(self, msgs: dict[int, LeaderMsg], A0: np.ndarray, dt: float, x0: np.ndarray):
        self.ticks = np.array(sorted(msgs), dtype=int)
        self.x = {k: np.asarray(msgs[k].x, float) for k in self.ticks}
        self.A0, self.dt, self.x0 = A0, dt, np.asarray(x0, float)
        self._phi: dict[int, np.ndarray] = {}

    def _prop(self, x: np.ndarray, steps: int) -> np.ndarray:
        if steps == 0:
            return x
        P = self._phi.get(steps)
        if P is None:
            P = self._phi[steps] = sla.expm(self.A0 * self.dt * steps)
        x_later: np.ndarray = P @ x
        return x_later

    def at(self, tick: int) -> np.ndarray:
        if tick in self.x:
            return self.x[tick]
        if self.ticks.size == 0:
            return self._prop(self.x0, tick)
        j = int(np.searchsorted(self.ticks, tick, side="right")) - 1
        if j < 0:  # before the first message: from the initial state of the scenario
            return self._prop(self.x0, tick)
        k0 = int(self.ticks[j])
        return self._prop(self.x[k0], tick - k0)


def sim_result_from_messages(
    scenario: Scenario,
    telemetry: list[TelemetryMsg],
    leaders: list[LeaderMsg],
    attacks: list[AttackMsg],
    topologies: list[TopologyMsg],
    *,
    method: str,
    dt: float,
    sample_s: float,
    last_tick: int | None = None,
) -> SimResult:
    """A :class:`SimResult` rebuilt from a run's messages (see the module docstring).

    ``last_tick`` bounds the samples (default: the largest tick any follower reported).
    """
    sc = scenario
    ids = list(sc.follower_ids)
    lids = list(sc.leader_ids)
    N, M = len(ids), len(lids)
    A0 = np.array(sc.leader_dynamics.A0, float)
    C0 = np.array(sc.leader_dynamics.C0, float)
    p, r = C0.shape
    gammas = sc.gammas()
    every = sample_every(sample_s, dt)

    tel = _last_by([m for m in telemetry if m.agent in ids], lambda m: (m.agent, m.tick))
    att = _last_by([m for m in attacks if m.agent in ids], lambda m: (m.agent, m.tick))
    top = _last_by(topologies, lambda m: m.tick)
    by_leader: dict[int, dict[int, LeaderMsg]] = {k: {} for k in lids}
    for m in leaders:
        if m.leader in by_leader:
            by_leader[m.leader][m.tick] = m
    tracks = [_LeaderTrack(by_leader[k], A0, dt, np.array(sc.leaders[n].x0, float)) for n, k in enumerate(lids)]

    if last_tick is None:
        last_tick = max((k for (_, k) in tel), default=0)
    S = last_tick // every + 1
    nan = np.nan
    E = np.full(S, nan)
    est = np.full(S, nan)
    e_all = np.full((N, S, p), nan)
    zerr_all = np.full((N, S, r), nan)
    ya = np.full((N, S, p), nan)
    yah = np.full((N, S, p), nan)
    y_all = np.full((N, S, p), nan)
    yh_all = np.full((N, S, p), nan)
    ly = np.full((M, S, p), nan)
    ry = np.full((S, p), nan)
    topo_names: list[str] = []
    diverged_at: float | None = None
    for s in range(S):
        k = s * every
        xl = np.stack([tr.at(k) for tr in tracks]) if M else np.zeros((0, r))
        ly[:, s] = xl @ C0.T
        ry[s] = C0 @ reference(gammas, xl)
        rows = [(n, tel.get((i, k))) for n, i in enumerate(ids)]
        have = [(n, m) for n, m in rows if m is not None]
        name = top[k].topology if k in top else (have[0][1].topology if have else "")
        topo_names.append(name)
        for n, i in enumerate(ids):
            a = att.get((i, k))
            if a is not None and len(a.ya) == p:
                ya[n, s] = a.ya
        if not have:
            continue
        idx = [n for n, _ in have]
        y = np.array([m.y for _, m in have], float)
        yh = np.array([m.yh for _, m in have], float)
        zeta = np.array([m.zeta for _, m in have], float)
        # E = (1/N) sqrt(Σ‖e_i‖²) over the followers that reported (metrics.performance_index)
        e, E_s, est_s, zerr = swarm_metrics(y, yh, xl, zeta, gammas, C0)
        E[s], est[s] = E_s, est_s
        e_all[idx, s] = e
        zerr_all[idx, s] = zerr
        y_all[idx, s] = y
        yh_all[idx, s] = yh
        yah[idx, s] = np.array([m.ya_hat[:p] for _, m in have], float)
        if diverged_at is None and not (math.isfinite(E_s) and abs(E_s) < DIVERGED):
            diverged_at = k * dt
    out = SimResult(
        scenario=sc.name,
        method=method,
        dt=dt,
        ids=ids,
        leader_ids=lids,
        times=np.arange(S) * every * dt,
        E=E,
        estimator_error=est,
        tracking_error=e_all,
        zeta_error=zerr_all,
        attack_true=ya,
        attack_est=yah,
        y=y_all,
        yh=yh_all,
        leader_y=ly,
        reference_y=ry,
        topology=topo_names,
        diverged_at=diverged_at,
    )
    # the detectors' alarms: every record lists the alarm ticks since the previous one
    out.detection = detection_from_telemetry(sc, telemetry, dt=dt, every=every, last_tick=last_tick)
    return out


def results_from_messages(
    scenario: Scenario,
    telemetry: list[TelemetryMsg],
    leaders: list[LeaderMsg],
    attacks: list[AttackMsg],
    topologies: list[TopologyMsg],
    *,
    method: str,
    dt: float,
    sample_s: float,
    last_tick: int | None = None,
) -> dict[str, Any]:
    """The ``phalanx simulate --json`` object of a distributed run (same keys, same sampling)."""
    r = sim_result_from_messages(
        scenario, telemetry, leaders, attacks, topologies, method=method, dt=dt, sample_s=sample_s, last_tick=last_tick
    )
    return result_json(r)
