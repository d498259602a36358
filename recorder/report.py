"""``phalanx report FILE --out DIR [--json FILE]``: figures and JSON from a recording alone.

Reads the scenario stored in the recording (``scenario.json`` attachment; ``--scenario``
overrides or replaces it), decodes the ``telemetry/*``, ``leader/*``, ``attack/*`` and
``netem/topology`` channels against the wire models, and rebuilds the result with
:func:`phalanx.core.telemetry.sim_result_from_messages` — the function ``phalanx up --json`` uses on
live messages — so the JSON is the ``phalanx simulate --json`` object of the recorded run, and
the figures are :func:`phalanx.core.plots.simulation_figures`'. Pure reading: no Zenoh.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from phalanx.core import mcapio, wire
from phalanx.core.errors import PhalanxError


class ReportError(PhalanxError):
    pass


@dataclass(frozen=True)
class _Topologies:
    """What the run figures read of a design (a report computes none): Ξ_c membership per topology."""

    connected: dict[str, bool]


@dataclass
class RunMessages:
    """The decoded evaluation messages of a recording (bad payloads are counted, not fatal)."""

    telemetry: list[wire.TelemetryMsg] = field(default_factory=list)
    leaders: list[wire.LeaderMsg] = field(default_factory=list)
    attacks: list[wire.AttackMsg] = field(default_factory=list)
    topologies: list[wire.TopologyMsg] = field(default_factory=list)
    faults: list[wire.FaultMsg] = field(default_factory=list)
    bad: Counter[str] = field(default_factory=Counter)
    read: int = 0


_KINDS: dict[str, tuple[str, type[wire.Message]]] = {
    "telemetry": ("telemetry", wire.TelemetryMsg),
    "leader": ("leaders", wire.LeaderMsg),
    "attack": ("attacks", wire.AttackMsg),
    "netem": ("topologies", wire.TopologyMsg),
    "faults": ("faults", wire.FaultMsg),
}


def read_run_messages(rec: mcapio.Recording) -> RunMessages:
    out = RunMessages()
    kinds = {t: k.kind for t in rec.channels if (k := wire.parse_key(t)) is not None and k.kind in _KINDS}
    for m in rec.messages(topics=list(kinds) or None):
        kind = kinds.get(m.topic)
        if kind is None:
            continue
        attr, model = _KINDS[kind]
        if kind == "netem" and not m.topic.endswith("/topology"):
            continue
        out.read += 1
        try:
            getattr(out, attr).append(wire.decode(m.data, model))
        except wire.BadMessage:
            out.bad[m.topic] += 1
    return out


def load_recorded_scenario(rec: mcapio.Recording, override: str | None):
    from phalanx.core.scenario import load_scenario, scenario_from_dict

    if override:
        return load_scenario(override)
    d = rec.scenario_dict()
    if d is None:
        raise ReportError(
            f"{rec.path}: the recording holds no scenario (record with --scenario, or pass --scenario here)"
        )
    return scenario_from_dict(d, f"{rec.path}:{mcapio.ATT_SCENARIO}")


def dt_of_telemetry(telemetry: list[wire.TelemetryMsg]) -> float | None:
    """The step a recorded run ticked at: the median t/tick of its telemetry (None: too few)."""
    ratios = sorted(m.t / m.tick for m in telemetry if m.tick > 0)
    return ratios[len(ratios) // 2] if ratios else None


def results_from_recording(
    rec: mcapio.Recording,
    *,
    scenario: str | None = None,
    dt: float | None = None,
    sample_s: float | None = None,
    last_tick: int | None = None,
):
    """(scenario, {method: SimResult}, RunMessages) of a recording."""
    from phalanx.core.scenario import sample_period
    from phalanx.core.telemetry import sim_result_from_messages

    sc = load_recorded_scenario(rec, scenario)
    msgs = read_run_messages(rec)
    if not msgs.telemetry:
        raise ReportError(f"{rec.path}: no valid telemetry message (channels phalanx/<run>/telemetry/<id>)")
    # the run's own step, from its stamps (t = tick·dt): a realtime run at a rate `--rate auto`
    # picked ticks at a dt no attachment knew when the recording began
    dt = float(dt or dt_of_telemetry(msgs.telemetry) or rec.timing_given("dt") or sc.timing.dt)
    # the processes' grid: the run's (phalanx up --sample), else the scenario's sample_s, or every
    # tick when dt is longer
    sample = float(sample_s or rec.timing_given("sample_s") or sample_period(sc.timing.sample_s, dt))
    if last_tick is None:
        # a run of a given duration (phalanx up --duration, passed to the recorder) ends at its last
        # tick, as `phalanx up --json` counts it; otherwise at the last telemetry recorded
        dur = rec.timing_given("duration_s")
        if dur:
            last_tick = int(round(dur / dt))
    telemetry = [m for m in msgs.telemetry if last_tick is None or m.tick <= last_tick]
    by_method: dict[str, list[wire.TelemetryMsg]] = defaultdict(list)
    for m in telemetry:
        by_method[m.method].append(m)
    results = {
        method: sim_result_from_messages(
            sc,
            tel,
            msgs.leaders,
            msgs.attacks,
            msgs.topologies,
            method=method,
            dt=dt,
            sample_s=sample,
            last_tick=last_tick,
        )
        for method, tel in by_method.items()
    }
    return sc, results, msgs


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="an MCAP recording (phalanx record / phalanx up --record)")
    parser.add_argument("--out", default=None, metavar="DIR", help="write the figures here")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the simulate --json object here")
    parser.add_argument("--scenario", default=None, help="use this scenario instead of the recorded one")
    parser.add_argument("--dt", type=float, default=None, help="override the scenario's dt")
    parser.add_argument("--sample", type=float, default=None, help="sample period (default: the scenario's)")
    parser.add_argument("--last-tick", type=int, default=None, help="last tick to report (default: the last telemetry)")


def run(args: argparse.Namespace) -> int:
    from phalanx.core.simulate import result_json

    if not args.out and not args.json:
        raise ReportError("nothing to do: give --out DIR and/or --json FILE")
    t0 = time.perf_counter()
    rec = mcapio.open_recording(args.file)
    sc, results, msgs = results_from_recording(
        rec, scenario=args.scenario, dt=args.dt, sample_s=args.sample, last_tick=args.last_tick
    )
    elapsed = time.perf_counter() - t0
    for m, r in results.items():
        tail = f", diverged at t = {r.diverged_at:.3g} s" if r.diverged_at is not None else ""
        summary = "  ".join(f"E({t:g})={r.E_at(t):.3g}" for t in (1, 5, 10, 20, 60) if t <= r.times[-1] + 1e-9)
        print(f"{sc.name} [{m}] {summary}{tail}", file=sys.stderr)
    bad = sum(msgs.bad.values())
    print(
        f"report: {rec.message_count} messages in {rec.path}, {msgs.read} evaluation messages read "
        f"({bad} invalid) in {elapsed:.2f} s ({msgs.read / max(elapsed, 1e-9):.0f} msg/s)",
        file=sys.stderr,
    )
    if args.json:
        out: dict[str, Any] = (
            result_json(next(iter(results.values())))
            if len(results) == 1
            else {m: result_json(r) for m, r in results.items()}
        )
        # the faults of the run, as `phalanx up --json` has them (phalanx up published each)
        out["faults"] = [f.model_dump(mode="json") for f in msgs.faults]
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out))
        print(f"wrote {args.json}", file=sys.stderr)
    if args.out:
        from phalanx.core.graphs import classify_topologies
        from phalanx.core.plots import simulation_figures

        files = simulation_figures(_Topologies(classify_topologies(sc)), results, Path(args.out))
        print(f"wrote {len(files)} figures to {args.out}", file=sys.stderr)
    return 0
