"""Sensor noise and residual detectors wired to a swarm: the innovation covariance, the per-tick
detector bank the simulator and an agent process both step, and what a run's alarms say.

**The innovation covariance.** Follower i's own loop, sampled exactly at dt, is
s_{k+1} = A_d s_k + B_d w_k with innovation ỹ_k = C_y s_k + w_k (:func:`phalanx.core.sampled.error_loops`,
:func:`~phalanx.core.sampled.hold_map`), where w_k is what enters with y^c beyond the plant: the
sensor noise v_k ~ N(0, R_i) (white, drawn per tick) plus any attack. Under noise alone s_k is
independent of v_k, so the stationary innovation covariance is exactly

    Σ_i = C_y P C_yᵀ + R_i,    P = A_d P A_dᵀ + B_d R_i B_dᵀ

(a discrete Lyapunov equation, solved by doubling on the part of the state the noise reaches, so
modes it never excites — the paper method's adaptive gain under its linear part — do not matter).
The leader estimate and the formation reference enter x and x̂ alike and never ỹ, so they leave Σ
alone. For a nonlinear method this is its linear part's Σ (the paper's: f^a = 0), an
approximation; a method that offers no linear loop at all needs ``detector.covariance``.
At dt = 1 ms Σ is within 1.5 % of R on Case 1 (the observer barely reacts within a tick); at coarser
ticks the observer's own correction shows and using R alone would miss the configured rate.

**The bank.** :class:`DetectorBank` holds a detector component over a batch of followers and its
state; :meth:`DetectorBank.step` is the detector's pure step at tick k (nothing before the arming
tick, ``detector.start_s``: the initial estimation transient is not an attack).

**What the alarms say.** :class:`Detection` is a run's alarms per follower and tick, the statistic
at the sample ticks and the attack windows of the scenario; :meth:`Detection.metrics` gives the
sweep columns (:data:`DETECTION_COLUMNS`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phalanx.core.components import ComponentError
from phalanx.core.detector import Detector, DetectorStep, DetectorSystem, detector_class, detector_params
from phalanx.core.dynamics import Swarm
from phalanx.core.noise import SensorNoise
from phalanx.core.sampled import NotCertified, error_loops, hold_map
from phalanx.core.scenario import Scenario
from phalanx.core.wire import TelemetryMsg, jsonable

DETECTION_COLUMNS: tuple[str, ...] = (
    "detector",
    "detected",
    "time_to_detect_s",
    "first_alarm_delay_s",
    "false_alarms",
    "false_alarm_rate",
    "detection_rate",
    "alarms",
)
SIGNIFICANCE = 1e-3  # an attack's alarms are more than chance when chance gives them less often than this
_DOUBLINGS = 80  # Smith's doubling: P after 2^80 ticks (converged long before, or not stable)


def per_tick_reason(sc: Scenario) -> str:
    """Why a run needs the per-tick stepper ('' when it does not): the sensor noise is drawn per
    tick, and a detector reads every tick's innovation."""
    if sc.sensor_noise is not None:
        return "sensor noise is drawn per tick"
    if sc.detector is not None:
        return "the detector reads every tick's innovation"
    return ""


def arm_tick(start_s: float, dt: float) -> int:
    """The first tick at or after ``start_s`` (the rule of the attack schedule: t >= start − 1e-12)."""
    return max(0, int(math.ceil((start_s - 1e-12) / dt)))


def stationary_covariance(A: np.ndarray, Q: np.ndarray) -> np.ndarray | None:
    """P = Σ_k A^k Q (A^k)ᵀ, the solution of P = A P Aᵀ + Q, by doubling; None when it does not
    converge (a mode that Q reaches is not stable)."""
    P = np.array(Q, float)
    Ak = np.array(A, float)
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(_DOUBLINGS):
            nxt = P + Ak @ P @ Ak.T
            if not np.all(np.isfinite(nxt)):
                return None
            done = np.max(np.abs(nxt - P)) <= 1e-15 * max(1.0, float(np.max(np.abs(nxt))))
            P = nxt
            Ak = Ak @ Ak
            if done:
                sym: np.ndarray = 0.5 * (P + P.T)
                return sym
    return None


def innovation_covariance(swarm: Swarm, index: int, R: np.ndarray) -> np.ndarray:
    """Σ of follower ``swarm.ids[index]`` under its method, at the swarm's dt, with noise R (see
    the module docstring). Raises a ComponentError naming ``detector`` when there is none."""
    sys = swarm.systems[index]
    try:
        loop = error_loops([sys], swarm.method)[0]
    except NotCertified:
        raise ComponentError(
            "detector",
            f"method '{swarm.method}' offers no linear loop to compute agent {sys.id}'s innovation covariance "
            "from: give detector.covariance",
            swarm.design.scenario.source,
        ) from None
    Ad, Bd = hold_map(loop.F, loop.J, loop.Cy, swarm.dt)
    P = stationary_covariance(Ad[0], Bd[0] @ R @ Bd[0].T)
    if P is None:
        raise ComponentError(
            "detector",
            f"agent {sys.id}: the sampled loop of method '{swarm.method}' is not stable at dt = {swarm.dt:g} s: "
            "its innovation has no stationary covariance (give detector.covariance)",
            swarm.design.scenario.source,
        )
    Cy = loop.Cy[0]
    S: np.ndarray = Cy @ P @ Cy.T + R
    sym: np.ndarray = 0.5 * (S + S.T)
    return sym


def detector_systems(sc: Scenario, swarm: Swarm, noise: SensorNoise | None) -> list[DetectorSystem]:
    """What the scenario's detector is given of each follower of ``swarm`` (its Σ, one by one, so a
    batch of one in an agent process computes exactly what the simulator's whole swarm does)."""
    spec = sc.detector
    assert spec is not None
    cls = detector_class(spec.kind, source=sc.source)
    params = detector_params(cls, spec.params, source=sc.source)
    p = swarm.layout.p
    out = []
    for g, i in enumerate(swarm.ids):
        if spec.covariance is not None:
            S, where = np.array(spec.covariance, float), "given"
        else:
            R = noise.covariance(i) if noise is not None else np.zeros((p, p))
            if np.linalg.eigvalsh(R).min() <= 0:
                raise ComponentError(
                    "detector",
                    f"agent {i} has no sensor noise on every output (R is singular): its innovation covariance "
                    "is singular; give sensor_noise for it, or detector.covariance",
                    sc.source,
                )
            S, where = innovation_covariance(swarm, g, R), "loop"
        out.append(DetectorSystem.of(i, S, swarm.dt, params, where))
    return out


class DetectorBank:
    """The scenario's detector over a batch of followers, and its state (see the module docstring)."""

    def __init__(self, detector: Detector, ids: Sequence[int], dt: float, start_s: float, kind: str):
        self.detector = detector
        self.ids = list(ids)
        self.kind = kind
        self.state = detector.initial()
        self.armed_tick = arm_tick(start_s, dt)
        G = len(self.ids)
        self._idle = DetectorStep(self.state, np.full(G, np.nan), np.zeros(G, bool))

    @classmethod
    def of(cls, sc: Scenario, swarm: Swarm, noise: SensorNoise | None) -> DetectorBank | None:
        """The bank of the scenario's detector for ``swarm`` (None without a detector)."""
        spec = sc.detector
        if spec is None:
            return None
        systems = detector_systems(sc, swarm, noise)
        det = detector_class(spec.kind, source=sc.source)(systems)
        return cls(det, swarm.ids, swarm.dt, spec.start_s, spec.kind)

    def threshold(self) -> float:
        return self.detector.threshold()

    @property
    def nominal_rate(self) -> float | None:
        return type(self.detector).nominal_rate(self.detector.params)

    def step(self, k: int, y_tilde: np.ndarray) -> DetectorStep:
        """Tick k's innovations (G, p) through the detector (idle before the arming tick)."""
        if k < self.armed_tick:
            return DetectorStep(self.state, self._idle.statistic.copy(), self._idle.alarm.copy())
        out = self.detector.step(self.state, y_tilde)
        self.state = out.state
        return out


class TickNoise:
    """The sensor noise of a batch of followers, drawn in chunks of ticks (the simulator's view)."""

    def __init__(self, noise: SensorNoise, ids: Sequence[int], n_ticks: int, chunk: int = 20000):
        self.noise, self.ids, self.n_ticks, self.chunk = noise, list(ids), n_ticks, chunk
        self._start, self._v = 0, np.zeros((len(self.ids), 0, noise.p))

    def at(self, k: int) -> np.ndarray:
        """v_ik of every follower at tick k, (G, p)."""
        if not (self._start <= k < self._start + self._v.shape[1]):
            self._start = k
            ticks = np.arange(k, min(self.n_ticks + 1, k + self.chunk))
            self._v = np.stack([self.noise.draw(i, ticks) for i in self.ids])
        return self._v[:, k - self._start]


def attack_windows(sc: Scenario) -> dict[int, list[tuple[float, float | None]]]:
    """Per follower, the [start_s, stop_s) of the scenario's attacks on its sensor (``none`` ones left out)."""
    out: dict[int, list[tuple[float, float | None]]] = {i: [] for i in sc.follower_ids}
    for a in sc.attacks:
        if a.signal.kind != "none":
            out.setdefault(a.agent, []).append((float(a.start_s), None if a.stop_s is None else float(a.stop_s)))
    return out


@dataclass
class Detection:
    """A run's alarms: per follower the ticks its detector alarmed (it ran on ticks [0, ``ticks``),
    armed from ``armed_tick``), the statistic at the sample ticks (sample s: the statistic of the
    tick before it, as an agent's telemetry of that tick carries it; NaN at tick 0 and while
    unarmed), the threshold, the detector's nominal false-alarm rate (None when it declares none)
    and the scenario's attack windows.

    What counts as a detection: a detector with a false-alarm rate p0 alarms by chance, and with
    many followers at 1 kHz a chance alarm follows an attack's start within milliseconds. So an
    attack is *detected* at the first alarm after its start by which the alarms since the start are
    more than chance explains: j alarms in the n armed ticks since the start with
    P(Binomial(n, p0) ≥ j) < :data:`SIGNIFICANCE`, where p0 is the larger of the detector's nominal
    rate and the run's own rate on its armed attack-free ticks ((false alarms + 1) / (ticks + 1)).
    The first alarm after the start, chance or not, is reported beside it (``first_alarm_delay_s``).
    """

    detector: str
    ids: list[int]
    dt: float
    armed_tick: int
    ticks: int
    alarm_ticks: dict[int, np.ndarray]
    statistic: np.ndarray  # (N, S)
    threshold: float
    windows: dict[int, list[tuple[float, float | None]]] = field(default_factory=dict)
    nominal_rate: float | None = None

    def _mask(self, windows: Sequence[tuple[float, float | None]]) -> np.ndarray:
        t = np.arange(self.ticks) * self.dt
        m = np.zeros(self.ticks, bool)
        for start, stop in windows:
            m |= (t >= start - 1e-12) & (t < (math.inf if stop is None else stop) - 1e-12)
        return m

    def _alarms(self, agent: int) -> np.ndarray:
        ticks = np.asarray(self.alarm_ticks.get(agent, np.zeros(0, np.int64)), np.int64)
        return ticks[(ticks >= 0) & (ticks < self.ticks)]

    def _counts(self) -> dict[int, dict[str, Any]]:
        armed = np.arange(self.ticks) >= self.armed_tick
        out: dict[int, dict[str, Any]] = {}
        for i in self.ids:
            ticks = self._alarms(i)
            alarm = np.zeros(self.ticks, bool)
            alarm[ticks] = True
            att = self._mask(self.windows.get(i, []))
            out[i] = {
                "alarms": int(ticks.size),
                "false_alarms": int(np.count_nonzero(alarm & armed & ~att)),
                "quiet_ticks": int(np.count_nonzero(armed & ~att)),
                "attacked_alarms": int(np.count_nonzero(alarm & armed & att)),
                "attacked_ticks": int(np.count_nonzero(armed & att)),
                "first_alarm_s": float(ticks[0] * self.dt) if ticks.size else None,
            }
        return out

    def baseline(self, counts: Mapping[int, Mapping[str, Any]] | None = None) -> float | None:
        """p0: the chance rate an attack's alarms are judged against (see the class docstring)."""
        c = counts if counts is not None else self._counts()
        fa = sum(a["false_alarms"] for a in c.values())
        quiet = sum(a["quiet_ticks"] for a in c.values())
        rates = [r for r in ((fa + 1) / (quiet + 1) if quiet else None, self.nominal_rate) if r is not None]
        return max(rates) if rates else None

    def _delays(self, agent: int, p0: float | None) -> tuple[float | None, float | None]:
        """(first alarm, detection) delay after the start of each of the agent's attacks: the
        smallest over its windows (None: none)."""
        from scipy.special import bdtrc  # here: a report's question, and ~0.1 s of every agent's start-up

        ticks = self._alarms(agent)
        ticks = ticks[ticks >= self.armed_tick]
        first: list[float] = []
        detect: list[float] = []
        for start, stop in self.windows.get(agent, []):
            k0 = arm_tick(start, self.dt)
            inside = ticks[self._mask([(start, stop)])[ticks]] if ticks.size else ticks
            if not inside.size:
                continue
            first.append(float(inside[0] * self.dt - start))
            if p0 is None:
                continue
            j = np.arange(1, inside.size + 1)
            n = inside - max(k0, self.armed_tick) + 1  # armed ticks since the start, at each alarm
            chance = bdtrc(j - 1, n, min(p0, 1.0))  # P(Binomial(n, p0) >= j)
            hit = np.flatnonzero(chance < SIGNIFICANCE)
            if hit.size:
                detect.append(float(inside[hit[0]] * self.dt - start))
        return (min(first) if first else None), (min(detect) if detect else None)

    def per_agent(self) -> dict[int, dict[str, Any]]:
        """Per follower: its alarms, false alarms (no attack on it in force) and the armed ticks
        they are out of, alarms while attacked and their ticks, the first alarm, the delay to the
        first alarm after an attack's start and the time to detect (the class docstring)."""
        counts = self._counts()
        p0 = self.baseline(counts)
        for i in self.ids:
            first, detect = self._delays(i, p0)
            counts[i]["first_alarm_delay_s"] = first
            counts[i]["time_to_detect_s"] = detect
        return counts

    def metrics(self) -> dict[str, Any]:
        """The sweep columns: ``detected`` (an attack was detected, as the class docstring says;
        None without an attack), ``time_to_detect_s`` (the earliest over the attacked followers,
        from its attack's start), ``first_alarm_delay_s`` (the first alarm after a start, chance or
        not), ``false_alarms`` (alarm ticks without an attack on that follower),
        ``false_alarm_rate`` (per armed follower-tick without attack), ``detection_rate`` (the
        share of armed attacked follower-ticks that alarmed: an attack is stealthy when it is no
        higher than the false-alarm rate) and ``alarms`` (all)."""
        per = self.per_agent()
        fa = sum(a["false_alarms"] for a in per.values())
        quiet = sum(a["quiet_ticks"] for a in per.values())
        hits = sum(a["attacked_alarms"] for a in per.values())
        attacked = sum(a["attacked_ticks"] for a in per.values())
        ttd = [a["time_to_detect_s"] for a in per.values() if a["time_to_detect_s"] is not None]
        first = [a["first_alarm_delay_s"] for a in per.values() if a["first_alarm_delay_s"] is not None]
        return {
            "detector": self.detector,
            "detected": bool(ttd) if attacked else None,
            "time_to_detect_s": min(ttd) if ttd else math.nan,
            "first_alarm_delay_s": min(first) if first else math.nan,
            "false_alarms": fa,
            "false_alarm_rate": fa / quiet if quiet else math.nan,
            "detection_rate": hits / attacked if attacked else math.nan,
            "alarms": sum(a["alarms"] for a in per.values()),
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "detector": self.detector,
            "dt": self.dt,
            "armed_tick": self.armed_tick,
            "ticks": self.ticks,
            "threshold": self.threshold,
            "nominal_rate": self.nominal_rate,
            "alarm_ticks": {str(i): [int(k) for k in self.alarm_ticks.get(i, [])] for i in self.ids},
            "statistic": {str(i): jsonable(self.statistic[n]) for n, i in enumerate(self.ids)},
            "windows": {str(i): [list(w) for w in self.windows.get(i, [])] for i in self.ids},
            "summary": {k: _finite_or_none(v) for k, v in self.metrics().items()},
            "agents": {str(i): v for i, v in self.per_agent().items()},
        }

    @classmethod
    def from_json(cls, j: Mapping[str, Any]) -> Detection:
        ids = [int(i) for i in j["alarm_ticks"]]
        rows = [[math.nan if x is None else x for x in j["statistic"][str(i)]] for i in ids]
        stat = np.array(rows, float).reshape(len(ids), -1)
        return cls(
            detector=str(j["detector"]),
            ids=ids,
            dt=float(j["dt"]),
            armed_tick=int(j["armed_tick"]),
            ticks=int(j["ticks"]),
            alarm_ticks={i: np.asarray(j["alarm_ticks"][str(i)], np.int64) for i in ids},
            statistic=stat,
            threshold=float(j["threshold"]) if j.get("threshold") is not None else math.nan,
            windows={
                i: [(float(a), None if b is None else float(b)) for a, b in j.get("windows", {}).get(str(i), [])]
                for i in ids
            },
            nominal_rate=None if j.get("nominal_rate") is None else float(j["nominal_rate"]),
        )


def _finite_or_none(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def no_detection() -> dict[str, Any]:
    """The sweep columns of a run without a detector."""
    return {k: None for k in DETECTION_COLUMNS}


def detection_from_telemetry(
    sc: Scenario, telemetry: Sequence[TelemetryMsg], *, dt: float, every: int, last_tick: int
) -> Detection | None:
    """A distributed run's :class:`Detection`, from its followers' telemetry (the alarm ticks each
    record lists, and the statistic of the records on the sample grid); None without a detector."""
    msgs = [m for m in telemetry if m.detector is not None]
    if sc.detector is None or not msgs:
        return None
    ids = list(sc.follower_ids)
    row = {i: n for n, i in enumerate(ids)}
    S = last_tick // every + 1
    stat = np.full((len(ids), S), np.nan)
    ticks: dict[int, set[int]] = {i: set() for i in ids}
    threshold = math.nan
    for m in msgs:
        n = row.get(m.agent)
        if n is None:
            continue
        ticks[m.agent].update(k for k in (m.alarm_ticks or []) if 0 <= k < last_tick)
        if m.tick % every == 0 and m.tick <= last_tick and m.statistic is not None:
            stat[n, m.tick // every] = m.statistic
        if m.threshold is not None:
            threshold = m.threshold
    return Detection(
        str(msgs[0].detector),
        ids,
        dt,
        arm_tick(sc.detector.start_s, dt),
        last_tick,
        {i: np.array(sorted(ticks[i]), np.int64) for i in ids},
        stat,
        threshold,
        attack_windows(sc),
        _nominal(sc),
    )


def _nominal(sc: Scenario) -> float | None:
    spec = sc.detector
    assert spec is not None
    cls = detector_class(spec.kind, source=sc.source)
    return cls.nominal_rate(detector_params(cls, spec.params, source=sc.source))
