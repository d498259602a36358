"""Benchmark of the reference simulator (issue 3). Prints tables; asserts nothing.

1. Case 1, 20 s, dt = 1 ms, resilient: Phalanx against scipy's solve_ivp (RK45, rtol 1e-8) on
   (a) the same sampled-data model (inputs held over each tick, one solve_ivp per tick) and
   (b) the continuous-time closed loop (one solve_ivp per switching segment).
   Accuracy is reported next to time: for (a) the largest difference of the outputs from
   solve_ivp's, for (b) the sampled-data model's own O(dt) distance from continuous time.
2. Scale: 10, 100, 1000 random heterogeneous agents (seeded) for 20 s: wall time, agent-steps/s,
   and the design time on its own line.

Run: python bench/bench_simulate.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from phalanx.core.design import design
from phalanx.core.dynamics import Swarm
from phalanx.core.generate import random_scenario
from phalanx.core.scenario import load_scenario
from phalanx.core.schedule import build_schedule
from phalanx.core.simulate import simulate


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


def bench_case1(quick: bool) -> None:
    d = design(load_scenario("paper-case1"))
    T = 5.0 if quick else 20.0
    dt = 1e-3
    t0 = time.perf_counter()
    r = simulate(d, "resilient", duration_s=T, dt=dt)
    t_phalanx = time.perf_counter() - t0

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
    for a, b in zip(bounds[:-1], bounds[1:]):
        M = mats[sched.names[seg[a]]]
        sol = solve_ivp(lambda t, s, M=M: M @ s + ext * t, (a * dt, b * dt), z, method="RK45", rtol=1e-8, atol=1e-10)
        z = sol.y[:, -1]
    t_cont = time.perf_counter() - t0
    y_cont = np.stack([sw.Cy[i] @ z[i * nz : (i + 1) * nz] for i in range(N)])
    gap_cont = np.abs(y_cont - r.y[:, -1]).max()

    # (a) the same sampled-data model: held inputs over each tick (first second, extrapolated)
    T_a = min(1.0, T)
    ticks_a = int(round(T_a / dt))
    t0 = time.perf_counter()
    zs = sw.z0.copy()
    xl = np.array(d.scenario.leaders[0].x0, float)
    from phalanx.core.attacks import AttackSchedule
    from phalanx.core.dynamics import LeaderExosystem

    exo = LeaderExosystem(sw.A0, sw.C0, dt)
    atk = [AttackSchedule.from_attacks([a for a in d.scenario.attacks if a.agent == i], 2) for i in sw.ids]
    for k in range(ticks_a):
        t = k * dt
        g = d.graphs[sched.names[seg[k]]]
        yc = sw.output(zs) + np.stack([a.value(t) for a in atk])
        s = g.adjacency @ sw.zeta(zs) + g.leader_adjacency @ xl[None, :]
        yt = yc - np.einsum("gij,gj->gi", sw.Y, zs)
        c = (
            np.einsum("gij,gj->gi", sw.J, yt)
            + np.einsum("gij,gj->gi", sw.E, s)
            - g.in_degree[:, None] * np.einsum("gij,gj->gi", sw.Dz, zs)
        )
        Fb = np.zeros((N * nz, N * nz))
        for i in range(N):
            Fb[i * nz : (i + 1) * nz, i * nz : (i + 1) * nz] = sw.F[i]
        sol = solve_ivp(lambda _t, v: Fb @ v + c.ravel(), (t, t + dt), zs.ravel(), method="RK45", rtol=1e-8, atol=1e-10)
        zs = sol.y[:, -1].reshape(N, nz)
        xl = exo.step(xl[None, :])[0]
    t_same = (time.perf_counter() - t0) * (T / T_a)
    r_a = simulate(d, "resilient", duration_s=T_a, dt=dt)
    gap_same = np.abs(sw.output(zs) - r_a.y[:, -1]).max()

    print(f"\nCase 1, resilient, {T:g} s, dt = 1 ms (6 agents, {n_ticks} ticks)")
    print(f"{'integrator':<58} {'wall (s)':>9} {'vs Phalanx':>11} {'max |Δy| at end':>16}")
    print(f"{'Phalanx (RK4 closed form, batched)':<58} {t_phalanx:9.2f} {'1.0x':>11} {'-':>16}")
    print(f"{'solve_ivp RK45 rtol 1e-8, same sampled-data model [a]':<58} {t_same:9.2f} {t_same / t_phalanx:10.0f}x {gap_same:16.2e}")
    print(f"{'solve_ivp RK45 rtol 1e-8, continuous-time model [b]':<58} {t_cont:9.2f} {t_cont / t_phalanx:10.1f}x {gap_cont:16.2e}")
    print("[a] measured over the first 1 s and scaled; Δy is the RK4-vs-RK45 difference on one model.")
    print("[b] Δy is the zero-order-hold distance of the sampled-data model from continuous time (O(dt)).")


def bench_scale(quick: bool) -> None:
    sizes = (10, 100) if quick else (10, 100, 1000)
    T = 2.0 if quick else 20.0
    print(f"\nScale: random heterogeneous agents, resilient, {T:g} s at dt = 1 ms")
    print(f"{'agents':>7} {'design (s)':>11} {'simulate (s)':>13} {'agent-steps/s':>15} {'µs per agent-step':>18}")
    for n in sizes:
        sc = random_scenario(n, seed=1, duration_s=T)
        t0 = time.perf_counter()
        d = design(sc)
        t_design = time.perf_counter() - t0
        t0 = time.perf_counter()
        simulate(d, "resilient", duration_s=T)
        t_sim = time.perf_counter() - t0
        steps = n * int(round(T / 1e-3))
        print(f"{n:7d} {t_design:11.2f} {t_sim:13.2f} {steps / t_sim:15.3g} {1e6 * t_sim / steps:18.3f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    bench_case1(args.quick)
    bench_scale(args.quick)
