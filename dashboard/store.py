"""The dashboard's memory of a run: bounded ring buffers of E(t), errors and attacks, plus the
latest topology, attacks and process liveliness. Pure Python/numpy; no Zenoh, no HTTP.

:mod:`dashboard.node` feeds it decoded messages from one worker thread; the FastAPI side reads
snapshots under the same lock (every read copies, so a reader never holds the lock for long and
never sees a half-written sample).

Telemetry arrives per agent and per tick. Samples are bucketed on a grid of ``sample_s`` of run
time (server-side downsampling at ingest: an agent publishing every 1 ms tick costs one dict
assignment per message). A bucket is closed when every follower has reported in it, or when a
bucket ``max_pending`` later has started; missing agents are filled with their latest values.
At a closed bucket the paper's metrics are computed (defined once, in :mod:`phalanx.core.metrics`):
E = (1/N) sqrt(Σ‖e_i‖²) and the leader-estimate error max_i ‖ζ_i − Σ_k γ_k x_k‖. (A telemetry
message may carry its own e_i and ζ error; no agent sends them, only the synthetic source of the
recorder's tests, recorder/synth.py, and then they win.)
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from phalanx.core.metrics import estimator_error, performance_index, reference, tracking_error
from phalanx.core.scenario import Scenario
from phalanx.core.wire import AttackMsg, LeaderMsg, StatusMsg, TelemetryMsg, TopologyMsg, jsonable


@dataclass(frozen=True)
class SwarmShape:
    """What the store needs of a scenario: ids, sizes, γ and C0."""

    ids: tuple[int, ...]
    leader_ids: tuple[int, ...]
    p: int
    r: int
    gammas: np.ndarray
    C0: np.ndarray

    @classmethod
    def of(cls, sc: Scenario) -> SwarmShape:
        C0 = np.array(sc.leader_dynamics.C0, dtype=float)
        return cls(tuple(sc.follower_ids), tuple(sc.leader_ids), C0.shape[0], C0.shape[1], sc.gammas(), C0)


def _clean(a: np.ndarray) -> list[Any]:
    """A float array as nested lists with NaN/inf as None and subnormal values as 0."""
    out: list[Any] = jsonable(np.asarray(a), flush_below=1e-300)
    return out


def decimate_index(n: int, max_points: int) -> np.ndarray:
    """Indices 0..n-1 thinned to at most max_points, evenly, always keeping the last one."""
    if n <= max_points:
        return np.arange(n)
    if max_points <= 1:
        return np.array([n - 1])
    return np.unique(np.linspace(0, n - 1, max_points).round().astype(int))


class Store:
    """Ring buffers of one run. Thread-safe: one writer (the node's worker), many readers."""

    def __init__(self, shape: SwarmShape, *, sample_s: float = 0.02, capacity: int = 15000, max_pending: int = 4):
        self.shape = shape
        self.sample_s = float(sample_s)
        self.capacity = int(capacity)
        self.max_pending = int(max_pending)
        self.lock = threading.Lock()
        N, M, p = len(shape.ids), len(shape.leader_ids), shape.p
        self._index = {a: k for k, a in enumerate(shape.ids)}
        self._lindex = {a: k for k, a in enumerate(shape.leader_ids)}
        cap = self.capacity
        self.t = np.full(cap, np.nan)
        self.tick = np.zeros(cap, dtype=np.int64)
        self.E = np.full(cap, np.nan)
        self.est = np.full(cap, np.nan)
        self.err = np.full((cap, N), np.nan)  # ‖e_i‖
        self.zerr = np.full((cap, N), np.nan)  # ‖ζ_i − Σγx‖
        self.ya = np.full((cap, N, p), np.nan)  # true injected y^a_i
        self.yah = np.full((cap, N, p), np.nan)  # controller's ŷ^a_i
        self.n = 0  # samples written in total (ring position = n % cap)
        # latest values, per agent (row k = shape.ids[k])
        self.y = np.full((N, p), np.nan)
        self.yh = np.full((N, p), np.nan)
        self.e = np.full((N, p), np.nan)
        self.zeta = np.full((N, shape.r), np.nan)
        self.latest_ya = np.zeros((N, p))
        self.latest_yah = np.full((N, p), np.nan)
        self.agent_tick = np.full(N, -1, dtype=np.int64)
        self.agent_t = np.full(N, -np.inf)
        self.agent_recv_ns = np.zeros(N, dtype=np.int64)
        self.fallback = np.zeros(N, dtype=bool)
        # the residual detector, per agent: its latest statistic, whether it alarmed, alarms so far
        self.detector: str | None = None
        self.threshold: float | None = None
        self.statistic = np.full(N, np.nan)
        self.alarm = np.zeros(N, dtype=bool)
        self.alarms = np.zeros(N, dtype=np.int64)
        self.method = ""
        self.attack_active: dict[int, list[str]] = {}
        self.leader_x = np.full((M, shape.r), np.nan)
        self.leader_y = np.full((M, p), np.nan)
        self.topology: TopologyMsg | None = None
        self.topology_history: list[tuple[float, str, str]] = []  # (t, name, mode)
        self.attacks: list[dict[str, Any]] = []  # the adversary's list, polled
        self.attacks_polled_ns = 0
        self.alive: dict[str, bool] = {}
        self.status: dict[str, StatusMsg] = {}
        self.counters = {"telemetry": 0, "leader": 0, "attack": 0, "topology": 0, "status": 0, "bad": 0, "foreign": 0}
        self.version = 0  # bumped on every change a browser should see
        self.epoch = 0  # bumped when time goes back (a replay seeks back, a run restarts): series restart
        self.last_t = math.nan
        self.last_tick = -1
        self._pending: dict[int, dict[int, TelemetryMsg]] = {}
        self._pending_attack: dict[int, dict[int, list[float]]] = {}
        self._last_bucket = -1
        self._leader_hist: dict[int, np.ndarray] = {}  # tick -> (M, r): e_i uses x_k at the agent's tick

    # ---- ingest (called by the node's worker thread) ----------------------------------------
    def bucket(self, t: float) -> int:
        """The sample a run time falls in (the grid of ``sample_s``)."""
        return int(math.floor(t / self.sample_s + 1e-9))

    def add_telemetry(self, msg: TelemetryMsg, recv_ns: int | None = None) -> None:
        k = self._index.get(msg.agent)
        if k is None or len(msg.y) != self.shape.p:
            self.counters["foreign"] += 1
            return
        with self.lock:
            # this agent's own time went back by > 1 s: a replay seeked back or the run restarted
            # (an agent merely lagging behind the others does not count)
            went_back = msg.t < self.agent_t[k] - 1.0
            self.counters["telemetry"] += 1
            self.y[k] = msg.y
            self.yh[k] = msg.yh
            self.zeta[k, : len(msg.zeta)] = msg.zeta[: self.shape.r]
            self.latest_yah[k] = msg.ya_hat
            self.fallback[k] = msg.fallback
            self.agent_tick[k] = msg.tick
            self.agent_t[k] = msg.t
            self.agent_recv_ns[k] = recv_ns if recv_ns is not None else time.time_ns()
            self.method = msg.method
            if msg.detector is not None:
                self.detector, self.threshold = msg.detector, msg.threshold
                self.statistic[k] = msg.statistic if msg.statistic is not None else np.nan
                self.alarm[k] = bool(msg.alarm) or bool(msg.alarm_ticks)  # an alarm since the last record
                self.alarms[k] = msg.alarms or 0
            if msg.tick > self.last_tick:
                self.last_tick, self.last_t = msg.tick, msg.t
            b = self.bucket(msg.t)
            if went_back:
                self._restart()
            if b > self._last_bucket:
                self._pending.setdefault(b, {})[msg.agent] = msg
                if len(self._pending[b]) == len(self.shape.ids):
                    self._close_through(b)
                elif len(self._pending) > self.max_pending:
                    self._close_through(sorted(self._pending)[-self.max_pending - 1])
            self.version += 1

    def add_leader(self, msg: LeaderMsg) -> None:
        k = self._lindex.get(msg.leader)
        if k is None:
            self.counters["foreign"] += 1
            return
        with self.lock:
            self.counters["leader"] += 1
            self.leader_x[k, : len(msg.x)] = msg.x[: self.shape.r]
            self.leader_y[k, : len(msg.y)] = msg.y[: self.shape.p]
            row = self._leader_hist.get(msg.tick)
            if row is None:
                row = self._leader_hist[msg.tick] = np.full((len(self.shape.leader_ids), self.shape.r), np.nan)
                if len(self._leader_hist) > 1024:
                    for old in sorted(self._leader_hist)[:256]:
                        del self._leader_hist[old]
            row[k, : len(msg.x)] = msg.x[: self.shape.r]

    def add_attack(self, msg: AttackMsg) -> None:
        k = self._index.get(msg.agent)
        if k is None or len(msg.ya) != self.shape.p:
            self.counters["foreign"] += 1
            return
        with self.lock:
            self.counters["attack"] += 1
            self.latest_ya[k] = msg.ya
            self.attack_active[msg.agent] = list(msg.active)
            b = self.bucket(msg.t)
            if b > self._last_bucket:
                self._pending_attack.setdefault(b, {})[msg.agent] = msg.ya
            self.version += 1

    def add_topology(self, msg: TopologyMsg) -> None:
        with self.lock:
            self.counters["topology"] += 1
            prev = self.topology
            if prev is None or prev.topology != msg.topology or prev.mode != msg.mode:
                self.topology_history.append((msg.t, msg.topology, msg.mode))
                del self.topology_history[:-50]
            self.topology = msg
            self.version += 1

    def add_status(self, msg: StatusMsg) -> None:
        with self.lock:
            self.counters["status"] += 1
            self.status[f"{msg.role}/{msg.ident}"] = msg

    def set_alive(self, name: str, alive: bool) -> None:
        with self.lock:
            self.alive[name] = alive
            self.version += 1

    def set_attacks(self, attacks: list[dict[str, Any]]) -> None:
        with self.lock:
            self.attacks = attacks
            self.attacks_polled_ns = time.time_ns()
            self.version += 1

    def count_bad(self) -> None:
        with self.lock:
            self.counters["bad"] += 1

    def _restart(self) -> None:
        """Time went back by more than a second: forget the series (lock held)."""
        self.n = 0
        self._pending.clear()
        self._pending_attack.clear()
        self._leader_hist.clear()
        self._last_bucket = -1
        self.last_tick, self.last_t = -1, math.nan
        self.agent_tick[:] = -1
        self.agent_t[:] = -np.inf
        self.topology_history.clear()
        self.epoch += 1

    # ---- bucket closing (lock held) ----------------------------------------------------------
    def _close_through(self, last: int) -> None:
        for b in sorted(x for x in self._pending if x <= last):
            self._close(b, self._pending.pop(b))
        for b in [x for x in self._pending_attack if x <= last]:
            del self._pending_attack[b]
        self._last_bucket = max(self._last_bucket, last)

    def _close(self, b: int, msgs: dict[int, TelemetryMsg]) -> None:
        sh = self.shape
        N, p = len(sh.ids), sh.p
        y = self.y.copy()
        yh = self.yh.copy()
        zeta = self.zeta.copy()
        e_msg = np.full((N, p), np.nan)  # e_i as sent by the agents of this bucket
        yah = self.latest_yah.copy()
        zerr_msg = np.full(N, np.nan)
        t = max(m.t for m in msgs.values())
        tick = max(m.tick for m in msgs.values())
        for a, m in msgs.items():
            k = self._index[a]
            y[k], yh[k], yah[k] = m.y, m.yh, m.ya_hat
            zeta[k, : len(m.zeta)] = m.zeta[: sh.r]
            if m.e is not None:
                e_msg[k] = m.e
            if m.zeta_error is not None:
                zerr_msg[k] = m.zeta_error
        # x_ref per agent row: Σ_k γ_k x_k at the tick of that agent's sample when heard
        x_latest = reference(sh.gammas, self.leader_x)
        x_ref = np.tile(x_latest, (N, 1))
        for a, m in msgs.items():
            row = self._leader_hist.get(m.tick)
            if row is not None and np.all(np.isfinite(row)):
                x_ref[self._index[a]] = reference(sh.gammas, row)
        e = tracking_error(y, yh, x_ref @ sh.C0.T)
        zerr = np.linalg.norm(estimator_error(zeta, x_ref)[0], axis=1)
        # an agent's own e_i / ζ error wins: it is computed at the agent's exact tick
        e = np.where(np.isfinite(e_msg), e_msg, e)
        zerr = np.where(np.isfinite(zerr_msg), zerr_msg, zerr)
        self.e = e
        ya = self.latest_ya.copy()
        for a, v in self._pending_attack.get(b, {}).items():
            ya[self._index[a]] = v
        j = self.n % self.capacity
        err = np.linalg.norm(e, axis=1)
        self.t[j] = t
        self.tick[j] = tick
        self.E[j] = float(performance_index(e)) if np.all(np.isfinite(e)) else np.nan
        self.est[j] = float(np.max(zerr)) if np.any(np.isfinite(zerr)) else np.nan
        self.err[j] = err
        self.zerr[j] = zerr
        self.ya[j] = ya
        self.yah[j] = yah
        self.n += 1

    # ---- reads (any thread) ------------------------------------------------------------------
    def _ordered(self) -> np.ndarray:
        """Ring indices of the stored samples, oldest first (lock held)."""
        n, cap = self.n, self.capacity
        if n <= cap:
            return np.arange(n)
        return (np.arange(cap) + n) % cap

    def series(
        self,
        since: float | None = None,
        *,
        max_points: int = 1000,
        agents: list[int] | None = None,
        attack: bool = False,
        min_dt: float | None = None,
    ) -> dict[str, Any]:
        """Samples with t > since, thinned to one per ``min_dt`` of run time (the first of each
        bin after the bin of ``since``), then decimated to max_points; per-agent arrays for
        ``agents`` (default all)."""
        with self.lock:
            idx = self._ordered()
            if since is not None and idx.size:
                idx = idx[self.t[idx] > since]
            if min_dt and min_dt >= 1e-6 and idx.size:  # below a µs thinning means nothing (and overflows)
                b = np.floor(self.t[idx] / min_dt + 1e-9)
                first = np.concatenate([[True], b[1:] != b[:-1]])
                if since is not None:
                    first &= b > np.floor(since / min_dt + 1e-9)
                idx = idx[first]
            idx = idx[decimate_index(idx.size, max_points)]
            ids = list(self.shape.ids) if agents is None else [a for a in agents if a in self._index]
            cols = [self._index[a] for a in ids]
            out: dict[str, Any] = {
                "t": _clean(self.t[idx]),
                "tick": self.tick[idx].tolist(),
                "E": _clean(self.E[idx]),
                "estimator_error": _clean(self.est[idx]),
                "errors": {str(a): _clean(self.err[idx, c]) for a, c in zip(ids, cols, strict=True)},
                "zeta_errors": {str(a): _clean(self.zerr[idx, c]) for a, c in zip(ids, cols, strict=True)},
                "attack": None,
            }
            if attack:
                out["attack"] = {
                    str(a): {"true": _clean(self.ya[idx, c]), "estimated": _clean(self.yah[idx, c])}
                    for a, c in zip(ids, cols, strict=True)
                }
            return out

    def latest_sample(self) -> dict[str, Any] | None:
        with self.lock:
            if self.n == 0:
                return None
            j = (self.n - 1) % self.capacity
            return {
                "t": float(self.t[j]),
                "tick": int(self.tick[j]),
                "E": _f(self.E[j]),
                "estimator_error": _f(self.est[j]),
            }

    def agents_view(self) -> dict[str, Any]:
        """Latest per-agent values, columnar (row k is ids[k])."""
        sh = self.shape
        with self.lock:
            if np.all(np.isfinite(self.leader_x)):
                y_ref = sh.C0 @ reference(sh.gammas, self.leader_x)
            else:
                y_ref = np.full(sh.p, np.nan)
            return {
                "ids": list(sh.ids),
                "tick": self.agent_tick.tolist(),
                "y": _clean(self.y),
                "desired": _clean(self.yh + y_ref),
                "e": _clean(self.e),
                "e_norm": _clean(np.linalg.norm(self.e, axis=1)),
                "ya": _clean(self.latest_ya),
                "ya_hat": _clean(self.latest_yah),
                "fallback": self.fallback.tolist(),
                "attacked": [bool(self.attack_active.get(a)) for a in sh.ids],
                "detector": self.detector,
                "threshold": self.threshold,
                "statistic": _clean(self.statistic),
                "alarm": self.alarm.tolist(),
                "alarms": self.alarms.tolist(),
                "leader_ids": list(sh.leader_ids),
                "leader_y": _clean(self.leader_y),
                "reference_y": _clean(np.asarray(y_ref)),
            }


def _f(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


# ---- what the app reads: a store plus a way to send control commands ---------------------------


class SourceUnavailable(RuntimeError):
    """Nobody answered a control command (the process is down or not started yet)."""


class Source:
    """The app's data source: :class:`dashboard.node.DashboardNode` live, a fake in tests.

    ``command`` sends one JSON command to the queryable ``ctl/<role>`` and returns the reply's JSON
    object; it blocks (the app calls it from a worker thread) and raises :class:`SourceUnavailable`
    when no reply arrives within ``timeout_s``.
    """

    store: Store
    run: str = "default"
    mode: str | None = None
    connected: bool = False

    def command(self, role: str, payload: bytes, timeout_s: float = 2.0) -> dict[str, Any]:
        raise SourceUnavailable(f"no Zenoh session: cannot reach {role}")

    def processes(self) -> dict[str, bool]:
        with self.store.lock:
            return dict(self.store.alive)

    def inferred_mode(self) -> str | None:
        """lockstep/realtime from the agents' StatusMsg: only a realtime agent runs on a deadline
        clock and reports ``deadline_misses``."""
        with self.store.lock:
            agents = [st for name, st in self.store.status.items() if name.startswith("agent/")]
        if not agents:
            return None
        return "realtime" if any("deadline_misses" in st.stats for st in agents) else "lockstep"
