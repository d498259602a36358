"""Benchmark of the design and its certificate (issues 13 and 14). Prints tables; asserts nothing.

Side by side in one run, on the same scenarios: the design as it was before issue 13 (per-agent
``scipy.signal.place_poles``, continuous-time certificate only; loaded from git at BASELINE) and
the design now (batched Yang–Tits placement, batched per-agent steps, and the certificate of the
sampled loop: spectral radii and the largest stable dt of every method, the leader estimator's
monodromy, the attack frequency response of every method and agent). Its parts are timed
separately, and its *floor*: the parts whose cost the per-agent work does not set (the graph
certificate's dense N×N eigenproblems and the K0 SDP bisection), measured in the same run.

Scenarios: paper-case1, random_scenario(100), random_scenario(1000, seed=1) (issue 14's target:
design + simulate of 1000 agents × 20 s < 10 s). Then ``phalanx design paper-case1`` as a command
(process start, imports and the table), now and at BASELINE.

BLAS runs on one thread (--blas-threads, default 1, set before numpy loads): on this shared 2-core
machine a multi-threaded OpenBLAS spin-waits on small products (an expm of a 7×7 stack took 25 ms
instead of 0.1 ms under load). CPU seconds are printed next to wall seconds: the machine's load
varies 2-10x during a run, the CPU time of a single-threaded run much less.

Run: python bench/bench_design.py [--quick] [--blas-threads N] [--baseline COMMIT]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__":  # before numpy is imported
    _n = sys.argv[sys.argv.index("--blas-threads") + 1] if "--blas-threads" in sys.argv else "1"
    for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_k] = _n

import numpy as np  # noqa: E402

from phalanx.core import design as new_design  # noqa: E402
from phalanx.core.generate import random_scenario  # noqa: E402
from phalanx.core.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "bb5e3f0"  # the tree before issue 13's design work


def load_baseline(commit: str):
    """phalanx.core.design as it was at ``commit`` (its own module; the rest of the core is shared)."""
    src = subprocess.run(
        ["git", "show", f"{commit}:phalanx/core/design.py"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    path = Path(tempfile.mkdtemp()) / "baseline_design.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("baseline_design", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["baseline_design"] = mod
    spec.loader.exec_module(mod)
    return mod


def timed(f, repeat: int = 1):
    """(result, best wall s, its CPU s) over ``repeat`` runs."""
    best = None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = f()
        w, c = time.perf_counter() - w, time.process_time() - c
        if best is None or w < best[1]:
            best = (out, w, c)
    return best


def parts(sc):
    """The new design's steps, timed one by one (same calls as design())."""
    d = new_design
    rows = {}
    _, rows["agents"], _ = timed(lambda: d.design_agents(sc))
    agents = d.design_agents(sc)
    topo, rows["topologies"], _ = timed(lambda: d.design_topologies(sc))
    k0, rows["K0"], _ = timed(lambda: d.design_K0(sc))
    _, rows["certificate"], _ = timed(lambda: d.certify(sc, sc.controller.method, agents, topo, k0))
    # the floor: what no per-agent speed-up removes (dense graph eigenproblems, the K0 SDP)
    rows["floor"] = rows["topologies"] + rows["K0"]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the 1000-agent baseline (about 25 s)")
    ap.add_argument("--blas-threads", default="1")
    ap.add_argument("--baseline", default=BASELINE)
    args = ap.parse_args()
    old = load_baseline(args.baseline)
    cases = [
        ("paper-case1", load_scenario("paper-case1"), 3),
        ("random_scenario(100)", random_scenario(100), 1),
        ("random_scenario(1000, seed=1)", random_scenario(1000, seed=1), 1),
    ]
    new_design.design(cases[0][1])  # warm: imports (cvxpy), caches
    old.design(cases[0][1])
    print(f"design(), BLAS threads = {os.environ.get('OPENBLAS_NUM_THREADS')}, baseline {args.baseline}")
    print(
        f"{'scenario':<31} {'before s (cpu)':>15} {'now s (cpu)':>13} {'speed-up':>9} | "
        f"{'agents':>7} {'topolog.':>8} {'K0':>6} {'certif.':>8} {'floor':>7}"
    )
    for name, sc, rep in cases:
        if args.quick and sc is cases[2][1]:
            t_old = c_old = float("nan")
        else:
            _, t_old, c_old = timed(lambda sc=sc: old.design(sc), rep)
        d, t_new, c_new = timed(lambda sc=sc: new_design.design(sc), rep)
        p = parts(sc)
        print(
            f"{name:<31} {t_old:7.3f} ({c_old:5.2f}) {t_new:6.3f} ({c_new:5.2f}) {t_old / t_new:8.1f}x | "
            f"{p['agents']:7.3f} {p['topologies']:8.3f} {p['K0']:6.3f} {p['certificate']:8.3f} {p['floor']:7.3f}"
        )
        if name == "paper-case1":
            sd = d.certificate["sampled_data"]["methods"]
            case1 = {m: (s["max_stable_dt"], s["limited_by"]) for m, s in sd.items()}
    print()
    print("phalanx design paper-case1 as a process (start, imports, design, output), best of 3:")
    tmp = Path(tempfile.mkdtemp())
    src = subprocess.run(
        ["git", "show", f"{args.baseline}:phalanx/core/design.py"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    (tmp / "baseline_design.py").write_text(src)
    (tmp / "baseline_cli.py").write_text(  # the old command: its design, its JSON (the table costs nothing)
        "import json\nfrom baseline_design import design\nfrom phalanx.core.scenario import load_scenario\n"
        "print(json.dumps(design(load_scenario('paper-case1')).to_json()))\n"
    )
    commands = {
        "now": [sys.executable, "-m", "phalanx.cli.main", "design", "paper-case1"],
        "before": [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(tmp)!r}); import baseline_cli"],
    }
    for label, cmd in commands.items():
        best = min(
            timed(lambda cmd=cmd: subprocess.run(cmd, cwd=ROOT, capture_output=True, check=True))[1] for _ in range(3)
        )
        print(f"  {label:<7} {best:6.2f} s wall")
    print()
    print("paper-case1 at dt = 1 ms: the largest dt each method's sampled loop stays stable at")
    for m, (h, who) in case1.items():
        rate = f"{1 / h:.4g} Hz" if h > 0 else "-"
        print(f"  {m:<16} {h:10.4g} s  ({rate}), limited by {who}")
    _ = np  # numpy is imported first for the BLAS setting


if __name__ == "__main__":
    main()
