"""Benchmark of the reference simulator (issues 3 and 14). Prints tables; asserts nothing.

1. Case 1, 20 s, dt = 1 ms, resilient, side by side in one run: Phalanx's event-jumping stepper
   (exact zero-order hold, cached matrix powers between samples, switches and attack events), its
   per-tick stepper (Swarm.step, as an agent process steps; exact and RK4), and scipy's solve_ivp
   (RK45, rtol 1e-8) on (a) the same sampled-data model (inputs held over each tick, one solve_ivp
   per tick) and (b) the continuous-time closed loop (one solve_ivp per switching segment).
   Accuracy next to time: every sampled-data result against a converged reference of that model
   (DOP853, rtol 1e-12, one solve per tick) over the first second; for (b), the sampled-data
   model's own O(dt) distance from continuous time.
2. Scale: 10, 100, 1000 random heterogeneous agents (seeded) for 20 s: design and simulate wall
   time, the stepper simulate chose, agent-steps/s.

BLAS runs on one thread (--blas-threads, default 1, set before numpy loads): on this shared
2-core machine a multi-threaded OpenBLAS spin-waits on the small products and a 110x110 matrix
product took 10 ms instead of 0.06 ms under load; every row of a table runs with the same setting.

Run: python bench/bench_simulate.py [--quick] [--blas-threads N]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

if __name__ == "__main__":  # before numpy is imported
    _n = sys.argv[sys.argv.index("--blas-threads") + 1] if "--blas-threads" in sys.argv else "1"
    for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_k] = _n

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from phalanx.core.design import design  # noqa: E402
from phalanx.core.dynamics import Swarm  # noqa: E402
from phalanx.core.generate import random_scenario  # noqa: E402
from phalanx.core.scenario import load_scenario  # noqa: E402
from phalanx.core.schedule import build_schedule  # noqa: E402
from phalanx.core.simulate import simulate  # noqa: E402


def global_model(d, method: str = "resilient"):
    """The whole closed loop as one linear system per topology: ż = A_σ z + b(t)."""
    sw = Swarm(d, method)
    N, nz = sw.z0.shape
    r = sw.layout.r
    ze = sw.layout.slices["zeta"]
    A0 = sw.A0
    sc = d.scenario
    slopes = np.zeros((N, sw.layout.p))
    for a in sc.attacks:
        slopes[sc.follower_ids.index(a.agent)] += np.array(a.signal.slope)
    mats = {}
    for name, g in d.graphs.items():
        dim = N * nz + r
        M = np.zeros((dim, dim))
        for i in range(N):
            blk = slice(i * nz, (i + 1) * nz)
            # continuous time: the innovation feeds back continuously (F0 − J Y)
            Fi = sw.F[i] - sw.J[i] @ sw.Y[i] - g.in_degree[i] * sw.Dz[i] + sw.J[i] @ sw.Cy[i]
            M[blk, blk] += Fi
            for j in range(N):
                if g.adjacency[i, j]:
                    M[blk, j * nz + ze.start : j * nz + ze.stop] += g.adjacency[i, j] * sw.E[i][:, :]
            M[blk, N * nz :] += g.leader_adjacency[i, 0] * sw.E[i]
        M[N * nz :, N * nz :] = A0
        mats[name] = M
    Jb = np.zeros((N * nz, 1))
    b_slope = np.concatenate([sw.J[i] @ slopes[i] for i in range(N)])
    z0 = np.concatenate([sw.z0.ravel(), np.array(sc.leaders[0].x0, float)])
    return sw, mats, b_slope, z0, Jb


def sampled_data_by_solve_ivp(d, T: float, dt: float, *, method: str, rtol: float, atol: float):
    """The sampled-data model integrated by solve_ivp, one solve per tick with the held inputs
    (ỹ_k, ξ_k formed at the tick, as the agents do); returns (y at T, wall s)."""
    from phalanx.core.attacks import AttackSchedule
    from phalanx.core.dynamics import LeaderExosystem

    sw = Swarm(d, "resilient", dt=dt)
    N, nz = sw.z0.shape
    sched = build_schedule(d.scenario, T)
    ticks = int(round(T / dt))
    seg = sched.topology_per_tick(ticks)
    zs = sw.z0.copy()
    xl = np.array(d.scenario.leaders[0].x0, float)
    exo = LeaderExosystem(sw.A0, sw.C0, dt)
    atk = [AttackSchedule.from_attacks([a for a in d.scenario.attacks if a.agent == i], 2) for i in sw.ids]
    Fb = np.zeros((N * nz, N * nz))
    for i in range(N):
        Fb[i * nz : (i + 1) * nz, i * nz : (i + 1) * nz] = sw.F[i]
    t0 = time.perf_counter()
    for k in range(ticks):
        t = k * dt
        g = d.graphs[sched.names[seg[k]]]
        yc = sw.output(zs) + np.stack([a.value(t) for a in atk])
        s = g.adjacency @ sw.zeta(zs) + g.leader_adjacency @ xl[None, :]
        yt = yc - np.einsum("gij,gj->gi", sw.Y, zs)
        c = (
            np.einsum("gij,gj->gi", sw.J, yt)
            + np.einsum("gij,gj->gi", sw.E, s)
            - g.in_degree[:, None] * np.einsum("gij,gj->gi", sw.Dz, zs)
        ).ravel()
        sol = solve_ivp(lambda _t, v, c=c: Fb @ v + c, (t, t + dt), zs.ravel(), method=method, rtol=rtol, atol=atol)
        zs = sol.y[:, -1].reshape(N, nz)
        xl = exo.step(xl[None, :])[0]
    return sw.output(zs), time.perf_counter() - t0


def bench_case1(quick: bool) -> None:
    d = design(load_scenario("paper-case1"))
    T = 5.0 if quick else 20.0
    dt = 1e-3
    simulate(d, "resilient", duration_s=0.1, dt=dt)  # imports and caches warm, for every row alike

    def timed(**kw):
        t0 = time.perf_counter()
        r = simulate(d, "resilient", duration_s=T, dt=dt, **kw)
        return r, time.perf_counter() - t0

    r_ev, t_ev = timed(stepper="events")
    _, t_tick = timed(stepper="ticks")
    _, t_rk4 = timed(stepper="ticks", integrator="rk4")

    sw, mats, b_slope, z0, _ = global_model(d)
    N, nz = sw.z0.shape
    sched = build_schedule(d.scenario, T)
    n_ticks = int(round(T / dt))
    seg = sched.topology_per_tick(n_ticks)
    ext = np.zeros(N * nz + 2)
    ext[: N * nz] = b_slope

    # (b) continuous time, one solve_ivp per switching segment
    t0 = time.perf_counter()
    z = z0.copy()
    bounds = np.r_[0, np.flatnonzero(np.diff(seg)) + 1, n_ticks]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        M = mats[sched.names[seg[a]]]
        sol = solve_ivp(lambda t, s, M=M: M @ s + ext * t, (a * dt, b * dt), z, method="RK45", rtol=1e-8, atol=1e-10)
        z = sol.y[:, -1]
    t_cont = time.perf_counter() - t0
    y_cont = np.stack([sw.Cy[i] @ z[i * nz : (i + 1) * nz] for i in range(N)])
    gap_cont = np.abs(y_cont - r_ev.y[:, -1]).max()

    # (a) the same sampled-data model by solve_ivp over the first second (scaled to T), and a
    # converged reference of that model to judge every sampled-data row by
    T_a = min(1.0, T)
    y_a, w_a = sampled_data_by_solve_ivp(d, T_a, dt, method="RK45", rtol=1e-8, atol=1e-10)
    t_same = w_a * (T / T_a)
    y_ref, _ = sampled_data_by_solve_ivp(d, T_a, dt, method="DOP853", rtol=1e-12, atol=1e-13)
    gaps = {}
    for name, kw in (
        ("events", {"stepper": "events"}),
        ("ticks", {"stepper": "ticks"}),
        ("rk4", {"stepper": "ticks", "integrator": "rk4"}),
    ):
        gaps[name] = np.abs(simulate(d, "resilient", duration_s=T_a, dt=dt, **kw).y[:, -1] - y_ref).max()
    gaps["rk45"] = np.abs(y_a - y_ref).max()

    print(
        f"\nCase 1, resilient, {T:g} s, dt = 1 ms (6 agents, {n_ticks} ticks); load average "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    print(f"{'integrator':<62} {'wall (s)':>9} {'vs events':>10} {'max |Δy| at 1 s [c]':>20}")
    rows = [
        ("Phalanx events: exact ZOH, cached powers between events", t_ev, gaps["events"]),
        ("Phalanx per tick: exact ZOH, Swarm.step (as the agents)", t_tick, gaps["ticks"]),
        ("Phalanx per tick: RK4 closed form (integrator='rk4')", t_rk4, gaps["rk4"]),
        ("solve_ivp RK45 rtol 1e-8, same sampled-data model [a]", t_same, gaps["rk45"]),
    ]
    for name, t, gap in rows:
        print(f"{name:<62} {t:9.3f} {t / t_ev:9.1f}x {gap:20.2e}")
    print(
        f"{'solve_ivp RK45 rtol 1e-8, continuous-time model [b]':<62} {t_cont:9.3f} {t_cont / t_ev:9.1f}x "
        f"{gap_cont:17.2e} [b]"
    )
    print("[a] measured over the first 1 s and scaled to the horizon.")
    print("[b] distance at the horizon of the sampled-data model (events) from continuous time: the O(dt) hold effect.")
    print("[c] against the sampled-data model solved by DOP853, rtol 1e-12, one solve per tick, at 1 s.")


def bench_scale(quick: bool) -> None:
    sizes = (10, 100) if quick else (10, 100, 1000)
    T = 2.0 if quick else 20.0
    print(f"\nScale: random heterogeneous agents, resilient, {T:g} s at dt = 1 ms")
    print(
        f"{'agents':>7} {'design (s)':>11} {'simulate (s)':>13} {'stepper':>8} {'agent-steps/s':>15} "
        f"{'µs per agent-step':>18}"
    )
    for n in sizes:
        sc = random_scenario(n, seed=1, duration_s=T)
        t0 = time.perf_counter()
        d = design(sc)
        t_design = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = simulate(d, "resilient", duration_s=T)
        t_sim = time.perf_counter() - t0
        steps = n * int(round(T / 1e-3))
        print(
            f"{n:7d} {t_design:11.2f} {t_sim:13.2f} {r.extra['stepper']:>8} {steps / t_sim:15.3g} "
            f"{1e6 * t_sim / steps:18.3f}"
        )
    print("load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--blas-threads", default="1", help="BLAS threads (set before numpy loads; default 1)")
    args = ap.parse_args()
    bench_case1(args.quick)
    bench_scale(args.quick)
