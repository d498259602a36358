"""Exponential rate fits on a window free of attack and schedule events, and which window.

A rate fitted across an event measures the event, not the loop: E(t) jumps when an attack starts
or stops (a run whose E fell by 1e4 once printed −0.163 /s because its window took in the jump
when an attack stopped), and a topology switch changes the decay rate. :func:`quiet_window` picks
the window; :func:`fit_rate_window` fits on it and says which window and why:

1. the longest interval of [T/4, T] free of attack events (starts, stops) and topology switches;
2. if switches leave no such interval of at least ``min_window_s`` (a schedule switching every
   second or two), the longest interval free of attack events, trimmed to whole periods of a
   repeating schedule so every topology is weighted as the schedule weights it — the average
   rate of the switched loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from phalanx.core.scenario import Scenario
from phalanx.core.schedule import build_schedule


@dataclass(frozen=True)
class RateFit:
    """λ of values ≈ c·exp(−λ t) on [t_from, t_to] (> 0: decays), and why this window."""

    rate: float
    t_from: float
    t_to: float
    basis: str

    def describe(self) -> str:
        return f"fit on [{self.t_from:.4g}, {self.t_to:.4g}] s, {self.basis}"


def fit_rate(times: np.ndarray, values: np.ndarray, t_from: float, t_to: float) -> float:
    """Exponential rate λ of values ≈ c·exp(−λ t) on [t_from, t_to] (least squares on log)."""
    m = (times >= t_from) & (times <= t_to) & np.isfinite(values) & (values > 0)
    if m.sum() < 3:
        return math.nan
    slope = np.polyfit(times[m], np.log(values[m]), 1)[0]
    return float(-slope)


def attack_events(sc: Scenario, t_end: float) -> list[float]:
    """Times in (0, t_end) at which an attack starts or stops."""
    out = set()
    for a in sc.attacks:
        for t in (a.start_s, a.stop_s):
            if t is not None and 0.0 < t < t_end:
                out.add(float(t))
    return sorted(out)


def switch_times(sc: Scenario, t_end: float, dt: float | None = None) -> tuple[list[float], float | None]:
    """Times in (0, t_end) at which the topology changes, and the schedule's period (None: not repeating)."""
    dt = float(dt if dt is not None else sc.timing.dt)
    sched = build_schedule(sc, t_end, dt=dt)
    n = int(round(t_end / dt)) + 1
    seg = sched.topology_per_tick(n)
    names = np.array(sched.names)[seg]
    k = np.flatnonzero(names[1:] != names[:-1]) + 1
    distinct = len(set(sched.names)) > 1
    period = sched.period_ticks * dt if (sched.repeat and distinct) else None
    return [float(t) for t in k * dt], period


def _longest_gap(lo: float, hi: float, events: list[float]) -> tuple[float, float]:
    cuts = [lo] + [t for t in events if lo < t < hi] + [hi]
    spans = [(b - a, a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    _, a, b = max(spans)
    return a, b


def quiet_window(
    sc: Scenario, t_end: float, *, t_from: float | None = None, min_window_s: float = 3.0, dt: float | None = None
) -> tuple[float, float, str]:
    """The window a rate is fitted on, inside [t_from (default T/4), t_end], and why (see module)."""
    lo = 0.25 * t_end if t_from is None else t_from
    a, b = _longest_gap(lo, t_end, attack_events(sc, t_end))
    switches, period = switch_times(sc, t_end, dt)
    inside = [t for t in switches if a < t < b]
    if not inside:
        return a, b, "free of attack and schedule events"
    qa, qb = _longest_gap(a, b, switches)
    if qb - qa >= min(min_window_s, 0.5 * (b - a)):
        return qa, qb, "free of attack and schedule events"
    if period is not None and b - a >= period:
        k = int((b - a) // period)
        a2 = b - k * period
        n_sw = sum(1 for t in switches if a2 < t < b)
        return a2, b, f"free of attack events; {k} whole period{'s' if k > 1 else ''} of the schedule ({n_sw} switches)"
    return a, b, f"free of attack events; across {len(inside)} topology switches"


def fit_rate_window(
    times: np.ndarray, values: np.ndarray, sc: Scenario, *, t_from: float | None = None, dt: float | None = None
) -> RateFit:
    """:func:`fit_rate` on :func:`quiet_window` (the run's own dt, when given)."""
    t_end = float(times[-1])
    a, b, why = quiet_window(sc, t_end, t_from=t_from, dt=dt)
    return RateFit(fit_rate(np.asarray(times), np.asarray(values), a, b), a, b, why)
