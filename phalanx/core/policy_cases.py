"""A table of arrival patterns and the realtime input policy's decisions, for other implementations.

The one rule an agent in another language must re-implement rather than execute from data is the
realtime agent's input policy (:mod:`phalanx.core.policy`: newest wins, the held innovation, the
staleness limit, the fallback to the raw sensor, the delivery's age). So that there is still one
definition, this module runs :class:`~phalanx.core.policy.InputPolicy` on seeded arrival patterns
and writes down every decision; a native implementation replays the same table in its own tests
(``native/agent``: ``cargo test``) and must decide identically.

A case is a config and a list of events, each one of::

    {"measured": [tick, [yc...], recv_s], "accepted": bool}      # y^c(tick) arrived
    {"delivered": [tick, recv_s], "accepted": bool}              # netem's delivery of slot `tick`
    {"complete": k, "expect": bool}                              # both of tick k's inputs in?
    {"inputs": [k, now_s, [y_pred...], [y_raw...], adversary_alive],
     "expect": {"yc": [...], "source": "measured|held|predict|raw", "delivery": tick | null}}

and ``"counters"``, the policy's counters after the last event. Numbers are exact doubles.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from phalanx.core.policy import InputPolicy, PolicyConfig

FORMAT = "phalanx-policy-cases/1"

# (name, dt, ticks, P(y^c late), P(y^c lost), P(delivery late), P(delivery lost), adversary dies at, config)
_PATTERNS: list[tuple[str, float, int, float, float, float, float, int | None, dict[str, Any]]] = [
    ("lossless", 0.01, 40, 0.0, 0.0, 0.0, 0.0, None, {}),
    ("late measurements", 0.01, 60, 0.4, 0.0, 0.0, 0.0, None, {}),
    ("lost measurements", 0.01, 60, 0.0, 0.5, 0.0, 0.0, None, {}),
    ("late and lost, both inputs", 0.005, 80, 0.3, 0.3, 0.3, 0.3, None, {}),
    ("beyond the staleness limit", 0.01, 60, 0.0, 0.9, 0.0, 0.0, None, {"stale_ticks": 3}),
    ("predict only (no held innovation)", 0.01, 50, 0.2, 0.4, 0.0, 0.0, None, {"hold_innovation": False}),
    ("the adversary dies", 0.01, 60, 0.1, 0.1, 0.0, 0.0, 30, {}),
    ("a long silence: fallback", 0.01, 150, 0.0, 0.0, 0.0, 0.0, None, {"sensor_hold_s": 0.3, "silent": [40, 120]}),
    ("old deliveries", 0.05, 40, 0.0, 0.0, 0.6, 0.2, None, {"net_hold_s": 0.12}),
    ("out of order", 0.01, 60, 0.5, 0.1, 0.5, 0.1, None, {"max_late": 4}),
]


def _vec(rng: np.random.Generator, p: int) -> list[float]:
    return [float(v) for v in rng.normal(size=p)]


def _case(
    name: str,
    dt: float,
    ticks: int,
    ml: float,
    mx: float,
    dl: float,
    dx: float,
    dies: int | None,
    extra: dict[str, Any],
    seed: int,
    p: int = 2,
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    extra = dict(extra)
    silent = extra.pop("silent", None)
    max_late = int(extra.pop("max_late", 2))
    cfg = PolicyConfig(dt, **extra)
    pol = InputPolicy(cfg, start_s=0.0)
    wait = 0.8 * dt
    # arrivals of each tick's y^c and delivery: (arrival time, kind, tick)
    arrivals: list[tuple[float, str, int, list[float]]] = []
    for k in range(ticks):
        t = k * dt
        for kind, late, lost in (("m", ml, mx), ("d", dl, dx)):
            if kind == "m" and silent is not None and silent[0] <= k < silent[1]:
                continue
            u = rng.random()
            if u < lost:
                continue
            delay = int(rng.integers(1, max_late + 1)) if u < lost + late else 0
            at = t + delay * dt + float(rng.uniform(0.05, 0.7)) * dt
            arrivals.append((at, kind, k, _vec(rng, p) if kind == "m" else []))
    arrivals.sort(key=lambda a: (a[0], a[1], a[2]))
    events: list[dict[str, Any]] = []
    j = 0
    for k in range(ticks):
        decide = k * dt + wait
        while j < len(arrivals) and arrivals[j][0] <= decide:
            at, kind, tick, yc = arrivals[j]
            if kind == "m":
                ok = pol.measured(tick, np.array(yc), at)
                events.append({"measured": [tick, yc, at], "accepted": ok})
            else:
                ok = pol.delivered(tick, tick, at)
                events.append({"delivered": [tick, at], "accepted": ok})
            j += 1
        events.append({"complete": k, "expect": pol.complete(k)})
        y_pred, y_raw = _vec(rng, p), _vec(rng, p)
        alive = dies is None or k < dies
        inp = pol.inputs(k, decide, np.array(y_pred), np.array(y_raw), alive)
        events.append(
            {
                "inputs": [k, decide, y_pred, y_raw, alive],
                "expect": {"yc": [float(v) for v in inp.yc], "source": inp.source, "delivery": inp.delivery},
            }
        )
    return {
        "name": name,
        "config": {
            "dt": cfg.dt,
            "sensor_hold_s": cfg.sensor_hold_s,
            "net_hold_s": cfg.net_hold,
            "stale_ticks": cfg.stale,
            "hold_innovation": cfg.hold_innovation,
            "start_s": 0.0,
        },
        "events": events,
        "counters": dict(sorted(pol.counters.items())),
    }


def policy_cases(seed: int = 2021) -> dict[str, Any]:
    """The table (see the module docstring): every pattern of :data:`_PATTERNS`, seeded."""
    return {
        "format": FORMAT,
        "cases": [_case(*pat, seed=seed + n) for n, pat in enumerate(_PATTERNS)],
    }
