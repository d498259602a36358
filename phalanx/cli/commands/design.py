"""``phalanx design SCENARIO [--json] [--dt S | --rate HZ] [--plots DIR]``: the gains, the certificate
and its notes, as a table or JSON; the sampled-data certificate at dt (default the scenario's, or
1/rate for a realtime run) and the attack frequency response per method."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any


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
        ("worst share over [tε, t)", c["disconnected_share_worst"]),
        ("tε (Assumption 1's slack)", c["t_epsilon"]),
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
    _print_sampled(c)
    _print_attack_response(c)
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


def _num(v: Any) -> float:
    if isinstance(v, str):
        return {"inf": math.inf, "-inf": -math.inf}.get(v, math.nan)
    return math.nan if v is None else float(v)


def _dt_and_rate(h: Any) -> str:
    h = _num(h)
    if h == 0:
        return "none (unstable at any dt)"
    if not math.isfinite(h):
        return "any"
    return f"{h:.4g} s  ({1.0 / h:.4g} Hz)"


def _print_sampled(c: dict[str, Any]) -> None:
    sd = c["sampled_data"]
    print()
    print(f"Sampled-data loop at dt = {sd['dt']:g} s (zero-order hold of the held corrections)")
    print(
        f"  {'method':<16} {'stable':<7} {'max spectral radius':<20} {'rate /s':<9} "
        f"{'largest stable dt (smallest rate)':<34} limited by"
    )
    for m, s in sd["methods"].items():
        print(
            f"  {m:<16} {str(s['stable']):<7} {_num(s['max_spectral_radius']):<20.8f} "
            f"{_fmt_num(_num(s['rate_per_s'])):<9} "
            f"{_dt_and_rate(s['max_stable_dt']):<34} {s['limited_by']}"
        )
    sw = next(iter(sd["methods"].values()))["switched"]
    print(
        f"  leader estimator under the schedule: {sw['basis']}, "
        f"per-tick radius {_num(sw['spectral_radius_per_tick']):.8f}"
        f" (rate {_fmt_num(_num(sw['rate_per_s']))} /s); {sw['note']}"
    )


def _print_attack_response(c: dict[str, Any]) -> None:
    ar = c["attack_response"]
    print()
    print(
        "Attack → tracking-error gain (per agent: H∞ at the worst frequency, "
        "DC gain = residual slope under a unit ramp)"
    )
    ids = list(next(iter(ar.values())).keys())
    show = ids if len(ids) <= 12 else ids[:6]
    print(f"  {'agent':>5}  " + "  ".join(f"{m:<27}" for m in ar))
    for i in show:
        cells = []
        for m in ar:
            r = ar[m][i]
            if not r["stable"]:
                cells.append(f"{'unstable':<27}")
            else:
                cells.append(
                    f"{_num(r['hinf']):.3g} @ {_num(r['worst_hz']):.3g} Hz, dc {_num(r['dc_gain']):.2g}".ljust(27)
                )
        print(f"  {i:>5}  " + "  ".join(cells))
    if len(show) < len(ids):
        worst = {m: max((_num(r["hinf"]) for r in ar[m].values()), default=math.nan) for m in ar}
        print(
            f"  ... {len(ids) - len(show)} more; worst H∞: " + ", ".join(f"{m} {_fmt_num(v)}" for m, v in worst.items())
        )
    im = c.get("internal_model") or {}
    if im:
        print(
            f"  internal model (resilient): degree {im.get('degree')}, "
            f"frequencies {im.get('frequencies_hz') or 'none'} Hz"
        )


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="preset name or .yaml/.json file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--method",
        default=None,
        metavar="METHOD",
        help="the run's method: an installed one (`phalanx components`) or module:Class (default: the scenario's)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--dt", type=float, default=None, help="certify the loop sampled at this step, s (default: the scenario's)"
    )
    g.add_argument("--rate", type=float, default=None, help="certify the loop sampled at this rate, Hz (dt = 1/rate)")
    p.add_argument("--plots", default=None, metavar="DIR", help="write the attack-response (Bode-style) figure here")


def run(args: argparse.Namespace) -> int:
    from phalanx.core.design import design
    from phalanx.core.errors import PhalanxError
    from phalanx.core.scenario import load_scenario

    for name in ("dt", "rate"):
        v = getattr(args, name)
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise PhalanxError(f"--{name} must be a positive number, got {v}")
    sc = load_scenario(args.scenario)
    dt = args.dt if args.dt is not None else (1.0 / args.rate if args.rate is not None else None)
    d = design(sc, method=args.method, dt=dt)
    own = args.method or sc.controller.method
    if own not in d.certificate["sampled_data"]["methods"]:
        raise PhalanxError(
            f"method '{own}' is nonlinear: not certified (it declares no linear part; see `phalanx components`)"
        )
    j = d.to_json()
    if args.json:
        print(json.dumps(j))
    else:
        print_design_table(j)
    if args.plots:
        from pathlib import Path

        from phalanx.core.plots import attack_response_figure

        path = attack_response_figure(d, Path(args.plots))
        print(f"wrote {path}", file=sys.stderr)
    return 0
