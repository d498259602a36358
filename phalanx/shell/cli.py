"""The ``phalanx`` command line.

``phalanx design|simulate|schema`` are implemented here over the pure core. The process commands
(``up``, ``agent``, ``leader``, ``netem``, ``adversary``, ``dashboard``, ``record``, ``replay``,
``report``, ``recover``) live in their packages; each such module exposes
``configure(parser)`` and ``run(args) -> int`` and is imported only when its command runs, so
``phalanx design`` never loads Zenoh.

A user's mistake prints one line ``phalanx: error: ...`` and exits with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from pathlib import Path
from typing import Any

from phalanx.core.errors import PhalanxError

# name -> (module, help)
EXTERNAL: dict[str, tuple[str, str]] = {
    "up": ("phalanx.shell.up", "start the whole swarm as processes over Zenoh"),
    "agent": ("agents.node", "run one follower process"),
    "leader": ("leader.node", "run one leader process"),
    "netem": ("netem.node", "run the network emulator"),
    "adversary": ("adversary.node", "run the FDI adversary"),
    "dashboard": ("dashboard.app", "run the dashboard and REST API"),
    "record": ("recorder.node", "record a run to MCAP"),
    "replay": ("recorder.replay", "replay an MCAP recording onto Zenoh"),
    "report": ("recorder.report", "figures and JSON from an MCAP recording"),
    "recover": ("recorder.recover", "salvage a torn MCAP recording"),
}
BUILTIN = {
    "design": "design gains and check the paper's conditions",
    "simulate": "run the reference simulator",
    "schema": "print the scenario JSON Schema",
    "presets": "list the shipped scenario presets",
}


class UsageError(PhalanxError):
    pass


def fail(msg: str) -> int:
    print(f"phalanx: error: {msg}", file=sys.stderr)
    return 2


# --------------------------------------------------------------------------------------------
# design


def _fmt_num(v: Any) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}"
    return str(v)


def _fmt_poles(ps: list[list[float]]) -> str:
    out = []
    for re_, im in ps:
        out.append(f"{re_:.3g}" if abs(im) < 1e-9 else f"{re_:.3g}{im:+.3g}j")
    return ", ".join(out)


def _mat(m: list[list[float]]) -> str:
    return "[" + "; ".join(" ".join(f"{v:.4g}" for v in row) for row in m) + "]"


def print_design_table(j: dict[str, Any]) -> None:
    c = j["certificate"]
    print(f"Design of '{j['scenario']}' (method: {j['method']})")
    print()
    print(f"{'agent':>5}  {'K1':<28} {'K2':<22} {'K3':<22} {'eig(A+BK1)':<24} {'observer poles (' + j['method'] + ')'}")
    for a in j["agents"]:
        print(
            f"{a['id']:>5}  {_mat(a['K1']):<28} {_mat(a['K2']):<22} {_mat(a['K3']):<22} "
            f"{_fmt_poles(a['closed_loop_poles']):<24} {_fmt_poles(a['observer_poles'])}"
        )
    print()
    print(f"K0 = {_mat(j['K0'])}   ({c['K0_source']})")
    rows = [
        ("μ", c["mu"]),
        ("λ_m", c["lambda_m"]),
        ("σ_m (eigenvalue reading)", c["sigma_m"]),
        ("σ_m (singular-value reading)", c["sigma_m_singular_value"]),
        ("α = λmin(Q0)/λmax(P0)", c["alpha"]),
        ("β", c["beta"]),
        ("κ0", c["kappa0"]),
        ("κ0 interval (1/λ_m, ε/σ_m)", "(" + ", ".join(_fmt_num(v) for v in c["kappa0_range"]) + ")"),
        ("LMI 1 max eig (as written)", c["lmi1_max_eig"]),
        ("LMI 1 max eig (transposed)", c["lmi1_transposed_max_eig"]),
        ("LMI 2 max eig", c["lmi2_max_eig"]),
        ("average dwell time τ_a (s)", c["average_dwell_time"]),
        ("τ_a,min (s)", c["tau_a_min"]),
        ("disconnected share T^b/T^c", c["disconnected_share"]),
        ("π_max", c["pi_max"]),
        ("guaranteed rate η", c["eta"]),
        ("estimator abscissa per graph", ", ".join(f"{k}: {v:.4g}" for k, v in c["estimator_abscissa"].items())),
        ("Theorem 1 conditions hold", c["holds"]),
    ]
    print("Certificate")
    for k, v in rows:
        print(f"  {k:<32} {_fmt_num(v)}")
    print()
    print(f"{'agent':>5}  {'residual-channel zeros':<30} {'paper certified':<16} {'internal model observable'}")
    for a in c["agents"]:
        print(
            f"{a['id']:>5}  {_fmt_poles(a['residual_zeros']):<30} {str(a['paper_compensation_certified']):<16} "
            f"{a['internal_model_observable']}"
        )
    if c["notes"]:
        print()
        print("Notes")
        for n in c["notes"]:
            print(f"  - {n}")
    if c["warnings"]:
        print()
        print("Warnings")
        for w in c["warnings"]:
            print(f"  ! {w}")


def cmd_design(args: argparse.Namespace) -> int:
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario

    sc = load_scenario(args.scenario)
    d = design(sc, method=args.method)
    j = d.to_json()
    if args.json:
        print(json.dumps(j))
    else:
        print_design_table(j)
    return 0


# --------------------------------------------------------------------------------------------
# simulate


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


def cmd_simulate(args: argparse.Namespace) -> int:
    from phalanx.core.design import design
    from phalanx.core.scenario import METHODS, load_scenario
    from phalanx.core.simulate import simulate

    sc = load_scenario(args.scenario)
    for name in ("duration", "dt", "sample"):
        v = getattr(args, name)
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise UsageError(f"--{name} must be a positive number, got {v}")
    dt = args.dt if args.dt is not None else sc.timing.dt
    sample = args.sample if args.sample is not None else sc.timing.sample_s
    if sample < dt * (1 - 1e-9):
        raise UsageError(f"--sample {sample} must be >= dt = {dt}")
    methods = list(METHODS) if args.method == "all" else [args.method or sc.controller.method]
    loader = None
    if any(getattr(a.signal, "kind", "") == "replay" for a in sc.attacks):
        from phalanx.core.mcapio import recorded_sensor_series as loader  # the recording is read once, here
    d = design(sc)
    results = {}
    show = sys.stderr.isatty() and not args.quiet
    for m in methods:
        cb, close = _progress(f"{sc.name} {m}", show)
        try:
            results[m] = simulate(d, m, duration_s=args.duration, dt=args.dt, sample_s=sample, progress=cb, replay_loader=loader)
        finally:
            close()
        r = results[m]
        tail = f", diverged at t = {r.diverged_at:.3g} s" if r.diverged_at is not None else ""
        summary = "  ".join(f"E({t:g})={r.E_at(t):.3g}" for t in (5, 10, 20, 60) if t <= r.times[-1] + 1e-9)
        print(f"{sc.name} [{m}] {summary}{tail}", file=sys.stderr)
    if args.json:
        out = (
            {m: r.to_json() for m, r in results.items()}
            if args.method == "all"
            else next(iter(results.values())).to_json()
        )
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out))
        print(f"wrote {args.json}", file=sys.stderr)
    from phalanx.core.simulate import fit_rate

    r0 = next(iter(results.values()))
    t_end = float(r0.times[-1])
    if t_end >= 10:
        rate = fit_rate(r0.times, r0.estimator_error, 0.25 * t_end, t_end)
        eta = d.certificate["eta"]
        print(
            f"{sc.name}: leader-estimate error decays at {rate:.3g} /s (fit on [{0.25 * t_end:g}, {t_end:g}] s); "
            f"the certificate guarantees η/2 = {eta / 2:.3g} /s" + ("" if d.certificate["holds"] else " (its conditions do not hold)"),
            file=sys.stderr,
        )
        for m, r in results.items():
            if r.diverged_at is None:
                print(f"{sc.name} [{m}]: E(t) rate {fit_rate(r.times, r.E, 0.25 * t_end, t_end):.3g} /s", file=sys.stderr)
    if args.plots:
        from phalanx.core.plots import paper_divergence_figure, simulation_figures

        files = simulation_figures(d, results, Path(args.plots))
        if "paper" in results:
            files.append(paper_divergence_figure(d, Path(args.plots)))
        print(f"wrote {len(files)} figures to {args.plots}", file=sys.stderr)
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    from phalanx.core.scenario import scenario_json_schema

    print(json.dumps(scenario_json_schema(), indent=2))
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    from phalanx.core.scenario import load_scenario, preset_names

    for name in preset_names():
        sc = load_scenario(name)
        print(f"{name:<16} {sc.description.strip()[:100]}")
    return 0


# --------------------------------------------------------------------------------------------
# entry point


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 already; keep one line
        self.print_usage(sys.stderr)
        print(f"phalanx: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser(command: str | None) -> argparse.ArgumentParser:
    parser = _Parser(prog="phalanx", description="Resilient formation tracking over Zenoh (Feng & Hu).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    p = sub.add_parser("design", help=BUILTIN["design"])
    p.add_argument("scenario", help="preset name or .yaml/.json file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--method", choices=["resilient", "paper", "no-compensation", "standard"], default=None)
    p.set_defaults(func=cmd_design)
    p = sub.add_parser("simulate", help=BUILTIN["simulate"])
    p.add_argument("scenario")
    p.add_argument("--method", choices=["resilient", "paper", "no-compensation", "standard", "all"], default=None)
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--dt", type=float, default=None, help="step, seconds (default: the scenario's)")
    p.add_argument("--sample", type=float, default=None, help="output sample period, seconds (default: the scenario's timing.sample_s)")
    p.add_argument("--json", default=None, metavar="FILE")
    p.add_argument("--plots", default=None, metavar="DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("schema", help=BUILTIN["schema"])
    p.set_defaults(func=cmd_schema)
    p = sub.add_parser("presets", help=BUILTIN["presets"])
    p.set_defaults(func=cmd_presets)
    for name, (module, help_) in EXTERNAL.items():
        p = sub.add_parser(name, help=help_)
        if name == command:
            try:
                mod = importlib.import_module(module)
            except ModuleNotFoundError as err:
                if err.name and (err.name == module or module.startswith(err.name + ".")):
                    p.set_defaults(func=lambda a, n=name: fail(f"'{n}' is not available in this build"))
                    continue
                raise
            mod.configure(p)
            p.set_defaults(func=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except PhalanxError as err:
        return fail(str(err))
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
