"""The switching signal σ(t), in whole ticks.

Switching happens at tick boundaries: every segment boundary is rounded to a multiple of dt once,
here, so the simulator, netem and the certificate agree on which topology is active at tick k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phalanx.core.graphs import classify_topologies
from phalanx.core.scenario import Scenario


@dataclass(frozen=True)
class TickSchedule:
    """σ as a list of (topology, length in ticks) segments; repeats when ``repeat``."""

    names: tuple[str, ...]
    lengths: tuple[int, ...]
    repeat: bool
    dt: float

    @property
    def period_ticks(self) -> int:
        return int(sum(self.lengths))

    def index_at(self, tick: int) -> int:
        """Segment index active at ``tick`` (the last segment holds when not repeating)."""
        total = self.period_ticks
        if self.repeat:
            tick = tick % total
        elif tick >= total:
            return len(self.lengths) - 1
        acc = 0
        for k, n in enumerate(self.lengths):
            acc += n
            if tick < acc:
                return k
        return len(self.lengths) - 1

    def topology_at(self, tick: int) -> str:
        return self.names[self.index_at(tick)]

    def topology_per_tick(self, n_ticks: int) -> np.ndarray:
        """Index into ``names`` of the segment active at each tick 0..n_ticks-1 (vectorised)."""
        seg = np.repeat(np.arange(len(self.lengths)), self.lengths)
        if self.repeat:
            reps = -(-n_ticks // len(seg))
            seg = np.tile(seg, reps)
        elif len(seg) < n_ticks:
            seg = np.concatenate([seg, np.full(n_ticks - len(seg), len(self.lengths) - 1)])
        return seg[:n_ticks]

    def stats(self, n_ticks: int, connected: dict[str, bool]) -> tuple[float, float, int]:
        """(average dwell time τ_a, disconnected share T^b/T^c, switches) over n_ticks.

        τ_a is measured as horizon / number of switches (N_σ(0, t) <= t/τ_a with N0 = 0);
        inf when there is no switch.
        """
        seg = self.topology_per_tick(n_ticks)
        names = np.array([self.names[s] for s in seg[np.r_[0, np.flatnonzero(np.diff(seg)) + 1]]])
        switches = int(np.count_nonzero(np.diff(seg)))
        # switches between two segments of the same topology are not switches of σ
        same = sum(1 for a, b in zip(names[:-1], names[1:], strict=True) if a == b)
        switches -= same
        conn = np.array([connected[self.names[s]] for s in range(len(self.names))])[seg]
        t_c = float(conn.sum()) * self.dt
        t_b = float((~conn).sum()) * self.dt
        tau = (n_ticks * self.dt / switches) if switches else float("inf")
        share = t_b / t_c if t_c > 0 else float("inf")
        return tau, share, switches


def build_schedule(
    sc: Scenario,
    horizon_s: float | None = None,
    *,
    connected: dict[str, bool] | None = None,
    dt: float | None = None,
) -> TickSchedule:
    """The scenario's σ in ticks. A generated schedule is drawn (seeded) to cover the horizon.

    ``connected`` (membership of Ξ_c per topology) is computed when not given; ``dt`` is the run's
    step (a realtime rate's), by default the scenario's.
    """
    dt = dt if dt is not None else sc.timing.dt
    s = sc.schedule
    if s.segments is not None:
        seg_names = tuple(n for n, _ in s.segments)
        seg_lengths = tuple(max(1, int(round(d / dt))) for _, d in s.segments)
        return TickSchedule(seg_names, seg_lengths, s.repeat, dt)
    g = s.generate
    assert g is not None
    if connected is None:
        connected = classify_topologies(sc)
    conn = [n for n in g.topologies if connected[n]]
    disc = [n for n in g.topologies if not connected[n]]
    rng = np.random.default_rng(g.seed)
    horizon = max(horizon_s or sc.timing.duration_s, dt)
    names: list[str] = []
    lengths: list[int] = []
    total = 0.0
    # Pairs (connected c, disconnected d) with d <= pi * c keep T^b <= pi T^c at every instant
    # after each pair; the mean pair length 2 tau_a gives an average dwell time of tau_a.
    while total < horizon + 2 * g.tau_a:
        if conn:
            c = g.tau_a * 2.0 / (1.0 + 0.75 * g.pi if disc else 2.0) * rng.uniform(0.75, 1.25)
            if not disc:
                c = g.tau_a * rng.uniform(0.75, 1.25)
            names.append(str(rng.choice(conn)))
            lengths.append(max(1, int(round(c / dt))))
            total += lengths[-1] * dt
            if disc and g.pi > 0:
                d = lengths[-1] * dt * g.pi * rng.uniform(0.5, 1.0)
                n = int(np.floor(d / dt))
                if n >= 1:
                    names.append(str(rng.choice(disc)))
                    lengths.append(n)
                    total += n * dt
        else:
            names.append(str(rng.choice(disc)))
            lengths.append(max(1, int(round(g.tau_a / dt))))
            total += lengths[-1] * dt
    return TickSchedule(tuple(names), tuple(lengths), False, dt)
