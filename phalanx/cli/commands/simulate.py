"""``phalanx simulate SCENARIO``: the reference simulator, with a progress bar, JSON and figures."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from phalanx.core.errors import PhalanxError
from phalanx.core.method import check_method

if TYPE_CHECKING:
    from phalanx.core.attacks import ReplayLoader


def _progress(desc: str, enabled: bool):
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=100, desc=desc, unit="%", leave=False, file=sys.stderr, mininterval=0.5)

    def cb(done: int, total: int) -> None:
        pct = int(100 * done / max(total, 1))
        if pct > bar.n:
            bar.update(pct - bar.n)

    return cb, bar.close


def replay_loader(file: str, agent: int, offset_s: float, loop: bool) -> Any:
    """Reads the recording a replay attack names (:mod:`phalanx.core.mcapio`, imported only when
    an attack asks for one)."""
    from phalanx.core.mcapio import recorded_sensor_series

    return recorded_sensor_series(file, agent, offset_s, loop)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="preset name or .yaml/.json file")
    p.add_argument(
        "--method",
        default=None,
        metavar="METHOD",
        help="an installed method (`phalanx components`), module:Class, or 'all' (the built-ins and the "
        "scenario's own); default: the scenario's",
    )
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--dt", type=float, default=None, help="step, seconds (default: the scenario's)")
    p.add_argument(
        "--sample",
        type=float,
        default=None,
        help="output sample period, seconds (default: the scenario's timing.sample_s)",
    )
    p.add_argument("--json", default=None, metavar="FILE")
    p.add_argument("--plots", default=None, metavar="DIR")
    g = p.add_argument_group("a realtime network (each agent's inputs decided by the realtime agent's own policy)")
    g.add_argument(
        "--late",
        type=float,
        default=None,
        metavar="P",
        help="probability that a y^c misses its tick's wait (arrives 1..--max-late ticks late)",
    )
    g.add_argument("--lost", type=float, default=None, metavar="P", help="probability that a y^c never arrives")
    g.add_argument("--net-late", type=float, default=0.0, metavar="P", help="the same for netem's deliveries")
    g.add_argument("--net-lost", type=float, default=0.0, metavar="P", help="the same for netem's deliveries")
    g.add_argument("--max-late", type=int, default=1, metavar="TICKS", help="a late message is 1..TICKS ticks late")
    g.add_argument(
        "--predict-only",
        action="store_true",
        help="on a tick without fresh y^c, predict only instead of holding the innovation (to compare)",
    )
    g.add_argument("--seed", type=int, default=0, help="seed of the arrival draws")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _arrivals(args: argparse.Namespace):
    """The realtime network of the flags, or None (the reference simulator's perfect one)."""
    given = any(v for v in (args.late, args.lost, args.net_late, args.net_lost)) or args.predict_only
    if not given:
        return None
    from phalanx.core.netsim import Arrivals

    try:
        return Arrivals(
            late=args.late or 0.0,
            lost=args.lost or 0.0,
            net_late=args.net_late,
            net_lost=args.net_lost,
            max_late_ticks=args.max_late,
            seed=args.seed,
        )
    except ValueError as err:
        raise PhalanxError(f"--late/--lost/--net-late/--net-lost/--max-late: {err}") from None


def run(args: argparse.Namespace) -> int:
    from phalanx.core.design import certified_methods, design
    from phalanx.core.scenario import load_scenario, sample_period
    from phalanx.core.simulate import simulate

    sc = load_scenario(args.scenario)
    for name in ("duration", "dt", "sample"):
        v = getattr(args, name)
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise PhalanxError(f"--{name} must be a positive number, got {v}")
    dt = args.dt if args.dt is not None else sc.timing.dt
    sample = args.sample if args.sample is not None else sc.timing.sample_s
    sample = sample_period(sample, dt)  # a sample period shorter than a tick: every tick
    if args.method == "all":
        methods = certified_methods(sc.controller.method)
    else:
        methods = [args.method or sc.controller.method]
    for m in methods:
        check_method(sc, m)  # an unknown or broken method: one line, before anything runs
    loader: ReplayLoader = replay_loader  # a recording an attack names is read once, as it is prepared
    arrivals = _arrivals(args)
    if arrivals is not None and (sc.sensor_noise is not None or sc.detector is not None):
        raise PhalanxError(
            "--late/--lost/--net-late/--net-lost: the lossy-network simulator adds no sensor noise and runs no "
            "detector (leave sensor_noise and detector out of the scenario, or these flags)"
        )
    d = design(sc, method=methods[0] if len(methods) == 1 else None, dt=dt)  # the method's own design step too
    results = {}
    show = sys.stderr.isatty() and not args.quiet
    for m in methods:
        cb, close = _progress(f"{sc.name} {m}", show)
        try:
            if arrivals is None:
                results[m] = simulate(
                    d, m, duration_s=args.duration, dt=args.dt, sample_s=sample, progress=cb, replay_loader=loader
                )
            else:
                from phalanx.core.netsim import simulate_arrivals
                from phalanx.core.policy import PolicyConfig

                results[m] = simulate_arrivals(
                    d,
                    m,
                    arrivals,
                    duration_s=args.duration,
                    dt=dt,
                    sample_s=sample,
                    policy=PolicyConfig(dt, hold_innovation=not args.predict_only),
                    progress=cb,
                )
        finally:
            close()
        r = results[m]
        tail = f", diverged at t = {r.diverged_at:.3g} s" if r.diverged_at is not None else ""
        summary = "  ".join(f"E({t:g})={r.E_at(t):.3g}" for t in (5, 10, 20, 60) if t <= r.times[-1] + 1e-9)
        print(f"{sc.name} [{m}] {summary}{tail}", file=sys.stderr)
        if r.detection is not None:
            print(f"{sc.name} [{m}] {_detection_line(r.detection.metrics())}", file=sys.stderr)
        if arrivals is not None:
            c = r.extra["counters"]
            print(
                f"{sc.name} [{m}]: y^c used {c['measured']}, innovation held {c['held_innovation_ticks']}, "
                f"predict-only {c['stale_measurement_ticks']}, no delivery {c['net_timeouts']} agent-ticks",
                file=sys.stderr,
            )
    if args.json:
        out = (
            {m: r.to_json() for m, r in results.items()}
            if args.method == "all"
            else next(iter(results.values())).to_json()
        )
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out))
        print(f"wrote {args.json}", file=sys.stderr)
    from phalanx.core.ratefit import fit_rate_window

    r0 = next(iter(results.values()))
    t_end = float(r0.times[-1])
    if t_end >= 10:
        # the leader estimator does not see the attacks: only schedule events bound its window
        est = fit_rate_window(r0.times, r0.estimator_error, sc.model_copy(update={"attacks": []}), dt=dt)
        eta = d.certificate["eta"]
        print(
            f"{sc.name}: leader-estimate error decays at {est.rate:.3g} /s ({est.describe()}); "
            f"the certificate guarantees η/2 = {eta / 2:.3g} /s"
            + ("" if d.certificate["holds"] else " (its conditions do not hold)"),
            file=sys.stderr,
        )
        for m, r in results.items():
            if r.diverged_at is None:
                fit = fit_rate_window(r.times, r.E, sc, dt=dt)
                print(f"{sc.name} [{m}]: E(t) rate {fit.rate:.3g} /s ({fit.describe()})", file=sys.stderr)
    sd = d.certificate["sampled_data"]
    for m in results:
        s_m = sd["methods"][m]
        if not s_m["stable"]:
            h = s_m["max_stable_dt"]
            where = "at no dt" if h == 0 else f"for dt <= {h:.3g} s"
            print(
                f"{sc.name} [{m}]: warning: the certificate finds this loop unstable at dt = {dt:g} s "
                f"(spectral radius {s_m['max_spectral_radius']:.6g}; stable {where}, limited by {s_m['limited_by']})",
                file=sys.stderr,
            )
    if args.plots:
        from phalanx.core.plots import paper_divergence_figure, simulation_figures

        files = simulation_figures(d, results, Path(args.plots))
        if "paper" in results:
            files.append(paper_divergence_figure(d, Path(args.plots)))
        print(f"wrote {len(files)} figures to {args.plots}", file=sys.stderr)
    return 0


def _detection_line(m: dict[str, Any]) -> str:
    """One line of a run's detection metrics (phalanx.core.detection.Detection.metrics)."""
    rate = m["false_alarm_rate"]
    fa = (
        f"false alarms {m['false_alarms']} ({rate:.3g} per tick)"
        if math.isfinite(rate)
        else "no attack-free armed tick"
    )
    if m["detected"] is None:
        return f"{m['detector']}: no attack; {fa}"
    if not m["detected"]:
        return (
            f"{m['detector']}: not detected (alarms on {m['detection_rate']:.3g} of the attacked ticks, "
            f"no more than chance); {fa}"
        )
    return (
        f"{m['detector']}: detected {m['time_to_detect_s']:.3g} s after the attack's start (first alarm after "
        f"{m['first_alarm_delay_s']:.3g} s), alarms on {m['detection_rate']:.3g} of the attacked ticks; {fa}"
    )
