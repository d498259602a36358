"""Benchmark of `phalanx sweep` (issue 14). Prints tables; asserts nothing.

1. A 1,000-run Case 1 sweep, 20 s at dt = 1 ms each (resilient; 10 slope scales x 10 attack start
   times x 10 random slopes of agent 1, one design), end to end as a user runs it (`phalanx sweep`
   in a subprocess: start, validation, design, runs, one fsynced file per run, the table), with
   the local engine and with a local Ray, both on 2 workers. Ray's own start-up is timed apart.
2. Throughput per worker, 1 and 2 workers (local engine, 400 runs), from the sweep's own wall
   time (engine start to table).

Every run of a table is in this one process's run, side by side, the engines alternated
(--repeat, default 2) and the best of each kept; the load average before and after is printed
(the machine is shared, and its load moves the numbers more than anything measured here).

Run: python bench/bench_sweep.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SWEEP = """
base: paper-case1
methods: [resilient]
duration_s: {duration}
grid:
  attacks.*.signal.slope: {slopes}
  attacks.*.start_s: {starts}
random:
  n: {n}
  seed: 1
  params:
    attacks.0.signal.slope: {{uniform: [[0.0, 0.0], [1.0, 2.0]]}}
"""


def sweep_file(tmp: Path, n_slopes: int, n_starts: int, n_draws: int, duration: float) -> Path:
    slopes = [[round(0.1 * (k + 1), 3), round(0.2 * (k + 1), 3)] for k in range(n_slopes)]
    starts = [round(0.5 * k, 3) for k in range(n_starts)]
    f = tmp / f"bench-{n_slopes * n_starts * n_draws}.yaml"
    f.write_text(SWEEP.format(duration=duration, slopes=slopes, starts=starts, n=n_draws))
    return f


def run_sweep(f: Path, out: Path, *extra: str) -> tuple[float, float, str, float]:
    """(wall of the subprocess, the sweep's own wall, stderr, CPU seconds of the sweep's processes)."""
    import resource

    shutil.rmtree(out, ignore_errors=True)
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "phalanx.cli.main", "sweep", str(f), "--out", str(out), *extra],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)  # the driver and its waited-for workers
    if p.returncode != 0:
        raise SystemExit(f"sweep failed: {p.stderr}")
    m = re.search(r"computed, \d+ already done\) in ([0-9.]+) s", p.stderr)
    return wall, float(m[1]) if m else float("nan"), p.stderr, cpu


def ray_start_s() -> float:
    code = (
        "import logging, os, time; os.environ.setdefault('RAY_worker_niceness', '0'); "
        "t = time.perf_counter(); import ray; "
        "ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING); "
        "f = ray.remote(num_cpus=1)(lambda x: x); ray.get([f.remote(i) for i in range(2)]); "
        "print(time.perf_counter() - t); ray.shutdown()"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    try:
        return float(p.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="100 runs of 5 s instead of 1,000 of 20 s")
    ap.add_argument("--repeat", type=int, default=2, help="alternate the engines this many times; best of each")
    ap.add_argument("--part", choices=["all", "engines", "workers"], default="all")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    load0 = os.getloadavg()
    n = (10, 10, 10) if not args.quick else (5, 4, 5)
    T = 20.0 if not args.quick else 5.0
    big = sweep_file(tmp, *n, T)
    runs = n[0] * n[1] * n[2]
    locs, rays, starts = [], [], []
    # the engines alternated, so a change in the machine's load hits both
    for _ in range(args.repeat if args.part != "workers" else 0):
        locs.append(run_sweep(big, tmp / "local", "--engine", "local", "--workers", "2", "--quiet")[0])
        rays.append(run_sweep(big, tmp / "ray", "--engine", "ray", "--workers", "2", "--quiet")[0])
        starts.append(ray_start_s())
    if args.part != "workers":
        report_engines(tmp, runs, T, args.repeat, locs, rays, starts)
    if args.part != "engines":
        report_workers(tmp, T, args.quick, args.repeat)
    print(
        f"\nload average before: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}; after: "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
        + f" ({os.cpu_count()} cores)"
    )
    shutil.rmtree(tmp, ignore_errors=True)


def report_engines(
    tmp: Path, runs: int, T: float, repeat: int, locs: list[float], rays: list[float], starts: list[float]
) -> None:
    t_local, t_ray, ray0 = min(locs), min(rays), min(starts)
    same = (tmp / "local" / "results.csv").read_bytes() == (tmp / "ray" / "results.csv").read_bytes()
    print(
        f"\n{runs}-run Case 1 sweep, resilient, {T:g} s at dt = 1 ms each, one design; 2 workers; "
        f"best of {repeat} alternated runs"
    )
    print(f"{'engine':<34} {'wall (s)':>9} {'runs/s':>8} {'vs local':>9}   all runs (s)")
    print(
        f"{'local process pool (end to end)':<34} {t_local:9.1f} {runs / t_local:8.1f} {'1.00x':>9}   "
        + ", ".join(f"{v:.1f}" for v in locs)
    )
    print(
        f"{'Ray, local instance (end to end)':<34} {t_ray:9.1f} {runs / t_ray:8.1f} {t_ray / t_local:8.2f}x   "
        + ", ".join(f"{v:.1f}" for v in rays)
    )
    print(
        f"{'  of which Ray start + first tasks':<34} {ray0:9.1f} {'':>8} {'':>9}   "
        + ", ".join(f"{v:.1f}" for v in starts)
    )
    t_warm = t_ray - ray0
    print(f"{'Ray without its start-up':<34} {t_warm:9.1f} {runs / t_warm:8.1f} {t_warm / t_local:8.2f}x")
    print(f"identical tables (results.csv byte for byte): {same}")


def report_workers(tmp: Path, T: float, quick: bool, repeat: int) -> None:
    small = sweep_file(tmp, 4, 10, 10, T) if not quick else sweep_file(tmp, 2, 5, 4, T)
    n_small = 400 if not quick else 40
    own: dict[int, list[tuple[float, float]]] = {1: [], 2: []}
    for _ in range(repeat):
        for w in (1, 2):
            _, wall, _, cpu = run_sweep(small, tmp / f"w{w}", "--engine", "local", "--workers", str(w), "--quiet")
            own[w].append((wall, cpu))
    print(
        f"\nThroughput per worker, local engine, {n_small} runs of {T:g} s (the sweep's own wall: engine start "
        f"to table; CPU: every process of the sweep, user + system), best of {repeat}"
    )
    print(
        f"{'workers':>7} {'sweep (s)':>10} {'runs/s':>8} {'runs/s/worker':>14} {'vs 1 worker':>12} "
        f"{'CPU ms/run':>11} {'vs 1 worker':>12}   all runs (s)"
    )
    base = n_small / min(v[0] for v in own[1])
    cpu1 = min(v[1] for v in own[1]) / n_small
    for w in (1, 2):
        best = min(v[0] for v in own[w])
        cpu = min(v[1] for v in own[w]) / n_small
        per = n_small / best / w
        print(
            f"{w:7d} {best:10.1f} {n_small / best:8.1f} {per:14.1f} {per / base:11.2f}x {1e3 * cpu:11.1f} "
            f"{cpu1 / cpu:11.2f}x   " + ", ".join(f"{v[0]:.1f}" for v in own[w])
        )
    print("(CPU per run does not depend on the other engineers' load: flat means the workers do not slow each other)")


if __name__ == "__main__":
    main()
