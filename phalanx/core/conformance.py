"""Does an implementation behave like the reference, tick by tick?

``phalanx conformance agent/3 -- CMD ...`` runs a short lockstep case with CMD in agent 3's place
and hands what it published here: for every tick, its telemetry (the state *at* tick k: y, y_h, ζ,
x̂, ŷ^a, ε̂, u), its estimate ζ(k) and its sensor y(k). :func:`reference` computes the same for the
same tick from ``phalanx simulate`` (the ``ticks`` stepper: the agents' own information pattern,
one :meth:`~phalanx.core.dynamics.Swarm.step` per tick), and :func:`compare` names the first
divergence — tick, key, field, index, expected, got — or the largest deviation over all ticks.

A deviation is relative: |got − expected| / max(1, |expected|) (a plant that is open-loop unstable
has states of any size). Lockstep equals simulate to round-off (~1e-13) for the Python agent, so
the default tolerance 1e-9 leaves room for another language's arithmetic and nothing else.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from phalanx.core.dynamics import Swarm
from phalanx.core.gains import Design
from phalanx.core.noise import SensorNoise
from phalanx.core.simulate import simulate

# what each published message of an agent carries that the reference predicts
TELEMETRY_FIELDS: tuple[str, ...] = ("y", "yh", "zeta", "xhat", "ya_hat", "eps_hat", "u")
KEYS: dict[str, tuple[str, ...]] = {
    "telemetry": TELEMETRY_FIELDS,
    "estimate": ("zeta",),
    "sensor": ("y",),
}

Published = Mapping[str, Mapping[int, Mapping[str, list[float]]]]  # key kind -> tick -> field -> values


def reference(
    design: Design, method: str, dt: float, n_ticks: int, agent_id: int
) -> dict[str, dict[int, dict[str, np.ndarray]]]:
    """What agent ``agent_id`` must publish at each tick 0..n_ticks of a lockstep run, by key kind."""
    sc = design.scenario
    idx = sc.follower_ids.index(agent_id)
    m = design.agent(agent_id).m
    tel: dict[int, dict[str, np.ndarray]] = {}

    def observe(k: int, sw: Swarm, z: np.ndarray) -> None:
        tel[k] = {
            "y": sw.output(z)[idx],
            "yh": sw.formation_output(z)[idx],
            "zeta": sw.zeta(z)[idx],
            "xhat": sw.block(z, "xhat", idx),
            "ya_hat": sw.attack_estimate(z)[idx],
            "eps_hat": sw.block(z, "eps_hat", idx),
            "u": sw.control(z)[idx][:m],
        }

    simulate(design, method, duration_s=n_ticks * dt, dt=dt, sample_s=dt, observe=observe)
    noise = SensorNoise.of(sc)  # the sensor's reading carries its noise (drawn by tick), telemetry's y does not
    return {
        "telemetry": tel,
        "estimate": {k: {"zeta": v["zeta"]} for k, v in tel.items()},
        "sensor": {k: {"y": v["y"] if noise is None else v["y"] + noise.at(agent_id, k)} for k, v in tel.items()},
    }


@dataclass(frozen=True)
class Verdict:
    """``conforms`` with the largest deviation over ``ticks`` ticks, or the first divergence."""

    conforms: bool
    max_deviation: float
    ticks: int
    first: dict[str, Any] | None = None  # tick, key, field, index, expected, got (or a missing message)

    def line(self) -> str:
        if self.conforms:
            return f"conforms: max deviation {self.max_deviation:.3g} over {self.ticks} ticks"
        f = self.first or {}
        if f.get("missing"):
            return f"diverges at tick {f['tick']}: no {f['key']} message for it ({f['missing']})"
        return (
            f"diverges at tick {f['tick']}: {f['key']}.{f['field']}[{f['index']}] expected {f['expected']!r}, "
            f"got {f['got']!r} (deviation {f['deviation']:.3g}; largest before it {self.max_deviation:.3g})"
        )


def compare(
    expected: Mapping[str, Mapping[int, Mapping[str, np.ndarray]]],
    got: Published,
    *,
    tolerance: float = 1e-9,
    ticks: range | None = None,
    required: Mapping[str, range] | None = None,
) -> Verdict:
    """The first tick where a published value leaves ``tolerance`` (relative, see the module), in
    tick order and, within a tick, telemetry before estimate before sensor. ``required`` says which
    ticks each key kind must have been published for (telemetry: the sample grid; default: all
    ticks of the reference)."""
    worst = 0.0
    all_ticks = sorted(set().union(*(set(v) for v in expected.values())))
    if ticks is not None:
        all_ticks = [k for k in all_ticks if k in ticks]
    for k in all_ticks:
        for kind, fields in KEYS.items():
            want = expected.get(kind, {}).get(k)
            if want is None:
                continue
            have = got.get(kind, {}).get(k)
            need = required.get(kind) if required is not None else None
            if have is None:
                if need is None or k in need:
                    return Verdict(False, worst, k, {"tick": k, "key": kind, "missing": "lost, or never sent"})
                continue
            for field in fields:
                e = np.asarray(want[field], float).ravel()
                g = np.asarray(have.get(field, []), float).ravel()
                if g.shape != e.shape:
                    return Verdict(
                        False,
                        worst,
                        k,
                        {
                            "tick": k,
                            "key": kind,
                            "field": field,
                            "index": "len",
                            "expected": e.size,
                            "got": g.size,
                            "deviation": np.inf,
                        },
                    )
                if not e.size:
                    continue
                dev = np.abs(g - e) / np.maximum(1.0, np.abs(e))
                dev = np.where(np.isfinite(dev), dev, np.inf)
                j = int(np.argmax(dev))
                if dev[j] > tolerance:
                    return Verdict(
                        False,
                        worst,
                        k,
                        {
                            "tick": k,
                            "key": kind,
                            "field": field,
                            "index": j,
                            "expected": float(e[j]),
                            "got": float(g[j]),
                            "deviation": float(dev[j]),
                        },
                    )
                worst = max(worst, float(dev[j]))
    return Verdict(True, worst, len(all_ticks))
