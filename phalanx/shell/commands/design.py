"""``phalanx design SCENARIO [--json]``: the gains, the certificate and its notes, as a table or JSON."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from phalanx.core.scenario import METHODS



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


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="preset name or .yaml/.json file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--method", choices=METHODS, default=None)


def run(args: argparse.Namespace) -> int:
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


