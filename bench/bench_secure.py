"""What ``--secure`` costs: lockstep ticks/s of the Case 1 swarm over plain TCP, over mutual TLS with
access control, and the same without the denial log (``RUST_LOG=error``: Zenoh then writes no
per-message access-control trace), side by side in one run.

    python bench/bench_secure.py [--long 4] [--short 1] [--repeat 2]

Each variant runs ``phalanx up paper-case1 --no-dashboard`` for ``--long`` and ``--short`` seconds
of run time; ticks/s = (long - short) / dt / (wall(long) - wall(short)), so start-up (design,
imports, the mesh) cancels. Prints one table.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DT = 0.001  # paper-case1


def _up(duration: float, extra: list[str], env: dict[str, str]) -> float:
    t0 = time.monotonic()
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            "paper-case1",
            "--no-dashboard",
            "--quiet",
            "--duration",
            repr(duration),
            "--run",
            f"bench{os.getpid()}",
            *extra,
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=900,
    )
    if p.returncode != 0:
        raise SystemExit(f"phalanx up failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return time.monotonic() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", type=float, default=4.0)
    ap.add_argument("--short", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    base = {k: v for k, v in os.environ.items() if not k.startswith("PHALANX_") and k != "RUST_LOG"}
    base["PYTHONPATH"] = str(ROOT)
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp) / "certs"
        subprocess.run(
            [sys.executable, "-m", "phalanx", "certs", str(certs)], check=True, capture_output=True, cwd=ROOT, env=base
        )
        variants = {
            "plain TCP": ([], base),
            "--secure (mTLS + ACL + denial log)": (["--secure", str(certs)], base),
            "--secure, RUST_LOG=error (no denial log)": (["--secure", str(certs)], dict(base, RUST_LOG="error")),
        }
        walls: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
        for _ in range(a.repeat):
            for name, (extra, env) in variants.items():  # interleaved: the machine's speed drifts
                walls[name].append((_up(a.short, extra, env), _up(a.long, extra, env)))
    ticks = (a.long - a.short) / DT
    load = os.getloadavg()[0]
    print(f"\nCase 1 lockstep, {ticks:.0f} ticks between --duration {a.short:g} and {a.long:g}, load {load:.1f}")
    print("| variant | ticks/s (each repeat) | vs plain |")
    print("|---|---|---|")
    ref = None
    for name, ws in walls.items():
        rates = [ticks / max(1e-9, lo - sh) for sh, lo in ws]
        best = max(rates)
        ref = best if ref is None else ref
        print(f"| {name} | {', '.join(f'{r:.0f}' for r in rates)} | {best / ref:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
