"""Benchmark of the swarm as processes, printed as tables (ratios measured side by side, one run).

1. floor: lockstep ticks/s of Case 1 next to the raw Zenoh floor of the same message path
   (bench/raw_chain.py: the same processes and messages per tick, no control code), for each way
   of receiving: ``old`` (a Python thread per subscription, zenoh-python's default, Phalanx before
   issue 12), ``direct`` (on Zenoh's receive thread: Phalanx now), ``fifo`` (a Rust FIFO read with
   recv()); and the same chain in Rust (native/rawchain, no Python at all: the machine's physical
   floor), flat out and its CPU paced at 100 ticks/s beside the Python chain's; each measured
   twice, interleaved. The Rust rows need ``scripts/setup.sh --native`` (else they say so).
2. realtime: `phalanx up` at each rate for 20 s: the worst agent's miss ratio, latencies, E(20)
   against `phalanx simulate --dt 1/rate`; the sustained rate (the highest with < 1 % misses per
   agent and E(20) within 5 %) against the raw chain; and what --rate auto picks; the same with
   native agents (``--native agents``: native/agent, when built) and the ratio of the two rates.
3. cost: the swarm's CPU at 100 Hz (every process, /proc), start-up to the first tick; CPU per tick
   of each process at 100 Hz with Python agents and with native agents, beside the same role in
   the Python and the Rust raw chains (paced at 100 ticks/s): what bounds the rate, against its floor.
4. scale: lockstep ticks/s of `phalanx up` for 6, 12, 24, 48 agents (phalanx.core.generate.random_scenario)
   in each Zenoh layout (--layout mesh and star), with Python and native agents, beside the Python
   (``direct`` path) and the Rust raw chains at the same sizes.
5. profile (--profile): py-spy of every process of a 100 Hz run, the top functions (GIL held).
6. against (--against REV): the realtime --rate auto swarm of this checkout and of commit REV (a
   git worktree), interleaved: the rate picked, the worst agent's misses, E(20), CPU, start-up.

    python bench/bench_processes.py [--quick] [--skip floor,realtime,cost,scale] [--profile] [--native-rates HZ,..]
        [--against REV]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from procs import Harness  # noqa: E402

from phalanx.cli.conductor import HEADROOM, REALTIME_SHARE  # noqa: E402
from phalanx.cli.up import native_binary  # noqa: E402
from phalanx.core import wire  # noqa: E402


def _rate_from(times: list[tuple[int, float]], skip: int) -> float:
    pts = [(k, t) for k, t in times if k >= skip]
    if len(pts) < 2:
        return float("nan")
    (k0, t0), (k1, t1) = pts[0], pts[-1]
    return (k1 - k0) / (t1 - t0) if t1 > t0 else float("nan")


def lockstep_rate(scenario: str, n_agents: int, ticks: int, tmp: Path, resends: dict[str, int] | None = None) -> float:
    """Lockstep ticks/s of a swarm of ``scenario``; ``resends`` (if given) gets each role's re-sends
    from the final statuses (agents and the leader re-send a stalled tick's outputs, netem answers a
    re-sent state of a tick already done)."""
    h = Harness(tmp, scenario, mode="lockstep", duration=ticks * 0.001)
    arrivals: list[tuple[int, float]] = []
    sub = h.session.declare_subscriber(
        wire.topology_key(h.run), lambda s: arrivals.append((_tick(s.payload.to_bytes()), time.perf_counter()))
    )
    try:
        from phalanx.core.scenario import load_scenario

        sc = load_scenario(scenario)
        h.start_swarm(followers=sc.follower_ids, leaders=sc.leader_ids)
        end = time.monotonic() + 600
        while time.monotonic() < end and all(p.poll() is None for p in h.procs.values()):
            time.sleep(0.2)
        end = time.monotonic() + 60
        while time.monotonic() < end and any(p.poll() is None for p in h.procs.values()):
            time.sleep(0.2)
        if resends is not None:
            time.sleep(1.0)  # the final statuses
            for name, st in list(h.status.items()):
                role = name.split("/")[0]
                resends[role] = resends.get(role, 0) + int(st.counters.get("resends", 0))
        return _rate_from(arrivals, skip=min(200, ticks // 5))
    finally:
        sub.undeclare()
        h.close()


def up_lockstep_rate(
    scenario: str,
    ticks: int,
    layout: str,
    native: bool,
    tmp: Path,
    resends: dict[str, int] | None = None,
    limit_s: float = 240,
) -> float:
    """Lockstep ticks/s of `phalanx up SCENARIO --layout LAYOUT` (the product, as a user starts it),
    from the arrival times of netem's topology messages at a client of up's endpoint; a run still
    going after ``limit_s`` is stopped and measured on what it did. ``resends`` (if given) gets each
    role's re-sends from its last status."""
    run = f"s{os.getpid()}{time.monotonic_ns() % 100000}"
    argv = [sys.executable, "-m", "phalanx", "up", scenario, "--mode", "lockstep", "--duration", f"{ticks * 0.001:g}"]
    argv += ["--layout", layout, "--no-dashboard", "--quiet", "--run", run, *(["--native", "agents"] if native else [])]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    arrivals: list[tuple[int, float]] = []
    session = None
    try:
        ep = ""
        for line in proc.stdout:  # type: ignore[union-attr]
            if line.startswith("zenoh: "):
                ep = line.split()[1]
                break
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([ep]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(cfg)
        sub = session.declare_subscriber(
            wire.topology_key(run), lambda s: arrivals.append((_tick(s.payload.to_bytes()), time.perf_counter()))
        )
        last: dict[str, bytes] = {}
        st_sub = session.declare_subscriber(
            wire.key(run, "status", "**"), lambda s: last.__setitem__(str(s.key_expr), s.payload.to_bytes())
        )
        try:
            proc.wait(timeout=limit_s)
        except subprocess.TimeoutExpired:
            pass
        sub.undeclare()
        st_sub.undeclare()
        for b in last.values():
            if resends is not None:
                m = wire.decode(b, wire.StatusMsg)
                resends[m.role] = resends.get(m.role, 0) + int(m.counters.get("resends", 0))
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        if session is not None:
            session.close()
    return _rate_from(arrivals, skip=min(200, ticks // 5))


def _tick(b: bytes) -> int:
    import orjson

    try:
        return int(orjson.loads(b)["tick"])
    except Exception:
        return -1


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) a live process has used, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


NOT_BUILT = "not built: run scripts/setup.sh --native"


def rawchain_binary() -> Path | None:
    """The Rust raw chain's binary (native/rawchain), or None: found as ``phalanx up --native``
    finds the native agent (:func:`phalanx.cli.up.native_binary`)."""
    return native_binary("phalanx-rawchain")


# what every Phalanx process sets beyond Zenoh's defaults that changes its traffic (phalanx/shell/node.py
# ZENOH_DEFAULTS; the raw chain already runs multicast off and declares not awaited): a 5 s lease, so a
# keep-alive on every link every 1.25 s instead of every 2.5 s (1 s and 4 a second until 2026-12-20)
PHALANX_ZENOH: dict[str, object] = {"transport/link/tx/lease": 5000}


def native_agent_built() -> bool:
    return native_binary("phalanx-agent") is not None


def raw_rate(n_agents: int, ticks: int, path: str = "old", impl: str = "python") -> float:
    """Lockstep ticks/s of the raw chain (bench/raw_chain.py receiving by ``path``, or the Rust one)."""
    return raw_chain(n_agents, ticks, path, impl=impl)[0]


def raw_chain(
    n_agents: int,
    ticks: int,
    path: str = "old",
    pace: float = 0.0,
    impl: str = "python",
    cores_by_role: dict[str, list[float]] | None = None,
    zenoh_set: dict[str, object] | None = None,
) -> tuple[float, float]:
    """Run the raw chain: (its ticks/s, the CPU of all its processes in cores over the measured
    ticks). ``pace`` > 0 paces the leader at that many ticks/s. ``impl`` is ``"python"``
    (bench/raw_chain.py, receiving by ``path``) or ``"rust"`` (native/rawchain's binary, one
    receive path; :func:`rawchain_binary`, FileNotFoundError if it is not built). With
    ``cores_by_role``, each process's own cores over the same ticks go in it, by role;
    ``zenoh_set`` adds Zenoh config keys for every process of the chain (as ``RAW_ZENOH_SET``)."""
    from procs import free_port

    if impl == "rust":
        exe = rawchain_binary()
        if exe is None:
            raise FileNotFoundError(f"the Rust raw chain is {NOT_BUILT}")
        base = [str(exe)]
        common_path: list[str] = []
    elif impl == "python":
        base = [sys.executable, str(ROOT / "bench" / "raw_chain.py")]
        common_path = ["--path", path]
    else:
        raise ValueError(f"raw chain: unknown implementation {impl!r} (python or rust)")

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    run = f"raw{os.getpid()}"
    zenoh.init_log_from_env_or("off")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("open/return_conditions/declares", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([ep]))
    zset = {**json.loads(os.environ.get("RAW_ZENOH_SET", "{}")), **(zenoh_set or {})}
    env = {**os.environ, "RAW_ZENOH_SET": json.dumps(zset)}
    for key, value in zset.items():  # as raw_chain.py
        cfg.insert_json5(key, json.dumps(value))
    arrivals: list[tuple[int, float]] = []
    procs = []
    with zenoh.open(cfg) as s:
        sub = s.declare_subscriber(
            f"raw/{run}/topology", lambda smp: arrivals.append((_tick(smp.payload.to_bytes()), time.perf_counter()))
        )
        token = s.liveliness().declare_token(f"raw/{run}/alive/bench/0")
        common = ["--n", str(n_agents), "--run", run, "--connect", ep, "--ticks", str(ticks), *common_path]
        common += ["--pace", str(pace)]
        skip = min(200, ticks // 5)
        cpu0: tuple[float, float, list[float]] | None = None
        cpu1: tuple[float, float, list[float]] = (float("nan"), float("nan"), [])
        roles = ["agent"] * n_agents + ["leader", "netem", "adversary"]
        try:
            for i in range(1, n_agents + 1):
                procs.append(subprocess.Popen(base + ["agent", "--id", str(i), *common], env=env))
            for role in ("leader", "netem", "adversary"):
                procs.append(subprocess.Popen(base + [role, *common], env=env))
            end = time.monotonic() + 300
            while time.monotonic() < end and (not arrivals or arrivals[-1][0] < ticks - 1):
                if any(p.poll() not in (None, 0) for p in procs):
                    print("raw chain: a process failed", file=sys.stderr)
                    break
                if arrivals and arrivals[-1][0] >= skip and all(p.poll() is None for p in procs):
                    try:  # the CPU from the skip-th tick to the last sample taken while all live
                        each = [_cpu_s(p.pid) for p in procs]
                        sample = (time.perf_counter(), sum(each), each)
                    except (FileNotFoundError, ProcessLookupError):
                        pass
                    else:
                        cpu0, cpu1 = cpu0 or sample, sample
                time.sleep(0.02)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
            sub.undeclare()
            token.undeclare()
    measured = cpu0 is not None and cpu1[0] > cpu0[0]
    cores = (cpu1[1] - cpu0[1]) / (cpu1[0] - cpu0[0]) if cpu0 is not None and measured else float("nan")
    if cores_by_role is not None and cpu0 is not None and measured:
        for role, c0, c1 in zip(roles, cpu0[2], cpu1[2], strict=True):
            cores_by_role.setdefault(role, []).append((c1 - c0) / (cpu1[0] - cpu0[0]))
    return _rate_from(arrivals, skip=skip), cores


def realtime_stats(rate: float, seconds: float, tmp: Path) -> dict[str, float]:
    h = Harness(tmp, "paper-case1", mode="realtime", rate=rate)
    try:
        h.start_swarm()
        h.wait_alive([f"agent/{i}" for i in range(1, 7)] + ["leader/0", "netem/0", "adversary/0"])
        h.begin_realtime()
        h.wait_until(lambda: all(h.latest(i) is not None for i in range(1, 7)), 60, "telemetry")
        time.sleep(seconds)
        # the statuses carry totals since the start: take two snapshots and difference them
        time.sleep(1.2)
        st = [m for m in (h.status.get(f"agent/{i}") for i in range(1, 7)) if m is not None]
        out: dict[str, float] = {}
        misses = sum(m.stats.get("deadline_misses", 0) for m in st)
        ticks = sum(m.stats.get("ticks", 0) for m in st)
        out["miss_ratio"] = misses / ticks if ticks else float("nan")
        for name in ("sensor_to_controller", "neighbour"):
            for q in ("p50", "p99"):
                vals = [m.stats[f"{name}_{q}_ms"] for m in st if f"{name}_{q}_ms" in m.stats]
                out[f"{name}_{q}"] = float(np.median(vals)) if vals else float("nan")
        n = h.status.get("netem/0")
        out["netem_miss_ratio"] = (
            (n.stats.get("deadline_misses", 0) / max(1, n.stats.get("ticks", 1))) if n else float("nan")
        )
        return out
    finally:
        h.close()


def up_json(tmp: Path, *args: str, timeout: float = 300, tree: Path = ROOT) -> dict:
    """`phalanx up paper-case1 ARGS --json` and its object (with the exit code); ``tree``: the
    checkout whose code runs (another commit's, for --against)."""
    out = tmp / f"up{time.monotonic_ns()}.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            "paper-case1",
            *args,
            "--json",
            str(out),
            "--no-dashboard",
            "--quiet",
            "--run",
            f"b{os.getpid()}{time.monotonic_ns() % 100000}",
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=tree,
        env={**os.environ, "PYTHONPATH": str(tree)} if tree != ROOT else None,
    )
    j = json.loads(out.read_text()) if out.exists() else {}
    j["_rc"], j["_stderr"] = r.returncode, r.stderr
    return j


def _hog() -> subprocess.Popen:
    """A busy loop on core 0 (a slow day on demand, as tests/conftest.py's cpu_hog)."""
    code = "import os; os.sched_setaffinity(0, {0}) if hasattr(os, 'sched_setaffinity') else None\nwhile True: pass"
    return subprocess.Popen([sys.executable, "-c", code])


def realtime_row(tmp: Path, rate: float | str, seconds: float = 20.0, native: bool = False, tree: Path = ROOT) -> dict:
    """One realtime run of Case 1 at ``rate`` (Hz or "auto"), with Python agents or native ones,
    of this checkout's code or ``tree``'s."""
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario
    from phalanx.core.simulate import simulate

    agents_flag = ["--native", "agents"] if native else []
    j = up_json(tmp, "--mode", "realtime", "--rate", str(rate), "--duration", str(seconds), *agents_flag, tree=tree)
    h = j.get("realtime", {})
    r = h.get("rate_hz", float("nan"))
    agents = {k: v for k, v in h.get("processes", {}).items() if k.startswith("agent/")}
    E = [v for v in j.get("E", []) if v is not None]
    ref = simulate(design(load_scenario("paper-case1")), duration_s=seconds, dt=1 / r)
    cpu = sum(v.get("cpu_load") or 0.0 for v in h.get("processes", {}).values())
    med = lambda key, q: float(np.median([a[key][q] for a in agents.values() if key in a])) if agents else float("nan")  # noqa: E731
    return {
        "rate": r,
        "auto": h.get("auto"),
        "rc": j["_rc"],
        "miss": max((a["miss_ratio"] for a in agents.values()), default=float("nan")),
        "E_ratio": (E[-1] / ref.E[-1]) if E else float("nan"),
        "cpu": cpu,
        "s2c_p50": med("sensor_to_controller_ms", "p50"),
        "s2c_p99": med("sensor_to_controller_ms", "p99"),
        "age_p50": med("input_age_ms", "p50"),
        "age_p99": med("input_age_ms", "p99"),
        "startup_s": j.get("run", {}).get("startup_s"),
        "agent_cpu_ms": float(np.median([a["cpu_per_tick_ms"] for a in agents.values() if a.get("cpu_per_tick_ms")]))
        if agents
        else float("nan"),
        "per_process_ms": {k: process_ms(v, r) for k, v in h.get("processes", {}).items()},
    }


def against(tmp: Path, rev: str, runs: int = 2, seconds: float = 20.0) -> None:
    """This checkout's realtime swarm against commit ``rev``'s, interleaved in one run: the rate
    --rate auto picks, what the agents kept, E(20) against simulate, the CPU, start-up."""
    tree = tmp / f"tree-{rev}"
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev], check=True, capture_output=True
    )
    try:
        here = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        names = {ROOT: here.stdout.strip() + ("+" if _dirty() else ""), tree: rev}
        rows: dict[Path, list[dict]] = {ROOT: [], tree: []}
        for _ in range(runs):
            for t in (tree, ROOT):
                rows[t].append(realtime_row(tmp, "auto", seconds=seconds, tree=t))
        print(f"\n## Realtime --rate auto, this checkout against {rev} (interleaved), load {os.getloadavg()[0]:.1f}")
        print(
            "| code | run | exit | probe ticks/s | rate picked | worst agent miss | E(20)/simulate | swarm CPU | agent ms/tick | start-up s |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for t, rs in rows.items():
            for n, r in enumerate(rs, 1):
                probe = (r["auto"] or {}).get("probe_ticks_per_s", float("nan"))
                up = r["startup_s"]
                print(
                    f"| {names[t]} | {n} | {r['rc']} | {probe:.0f} | {r['rate']:g} Hz | {100 * r['miss']:.2f} % | "
                    f"{r['E_ratio']:.3f} | {100 * r['cpu']:.0f} % | {r['agent_cpu_ms']:.2f} | "
                    f"{'n/a' if up is None else f'{up:.2f}'} |"
                )
        mean = {t: float(np.mean([r["rate"] for r in rs])) for t, rs in rows.items()}
        print(
            f"rate picked, mean: {names[ROOT]} {mean[ROOT]:g} Hz, {rev} {mean[tree]:g} Hz (ratio {mean[ROOT] / mean[tree]:.2f})"
        )
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)


def _dirty() -> bool:
    r = subprocess.run(
        ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    )
    return bool(r.stdout.strip())


def process_ms(row: dict, rate_hz: float) -> float:
    """A process's CPU per tick, ms: its own report (a ticking process), else its /proc load over
    the rate (the adversary, up)."""
    if row.get("cpu_per_tick_ms") is not None:
        return float(row["cpu_per_tick_ms"])
    if row.get("cpu_load") is not None and rate_hz > 0:
        return 1e3 * float(row["cpu_load"]) / rate_hz
    return float("nan")


def _thread_cpu(pid: str) -> dict[str, float]:
    """CPU seconds per thread name of a process, from /proc."""
    out: dict[str, float] = {}
    tck = os.sysconf("SC_CLK_TCK")
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            st = Path(f"/proc/{pid}/task/{t}/stat").read_text()
        except OSError:
            continue
        name = st[st.index("(") + 1 : st.rindex(")")]
        f = st[st.rindex(")") + 2 :].split()
        out[name] = out.get(name, 0.0) + (int(f[11]) + int(f[12])) / tck
    return out


def profile(tmp: Path, seconds: float = 6.0) -> list[str]:
    """Every process of a 100 Hz run: its CPU (per thread kind, from /proc: the interpreter vs
    Zenoh's runtime threads) and, from py-spy --gil, where its interpreter time goes."""
    import shutil
    from collections import Counter

    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    have_spy = Path(spy).exists()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            "paper-case1",
            "--mode",
            "realtime",
            "--rate",
            "100",
            "--duration",
            "30",
            "--quiet",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rows = [
        "| process | CPU (% of a core) | interpreter threads / Zenoh threads | top functions holding the GIL (py-spy) |",
        "|---|---|---|---|",
    ]
    try:
        time.sleep(14)
        kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        names = {}
        for pid in kids + [str(proc.pid)]:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            names[pid] = (
                "up"
                if pid == str(proc.pid)
                else cmd[2].decode() + ("/" + cmd[cmd.index(b"--id") + 1].decode() if b"--id" in cmd else "")
            )
        before = {pid: _thread_cpu(pid) for pid in names}
        jobs = {}
        for pid in names:
            if have_spy:
                outf = tmp / f"spy-{pid}.txt"
                jobs[pid] = (
                    outf,
                    subprocess.Popen(
                        [
                            spy,
                            "record",
                            "--gil",
                            "--nonblocking",
                            "-r",
                            "500",
                            "-d",
                            str(int(seconds)),
                            "-f",
                            "raw",
                            "-o",
                            str(outf),
                            "-p",
                            pid,
                        ],
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    ),
                )
        t0 = time.monotonic()
        time.sleep(seconds)
        after = {pid: _thread_cpu(pid) for pid in names}
        wall = time.monotonic() - t0
        total = 0.0
        for pid, name in sorted(names.items(), key=lambda kv: kv[1]):
            d = {k: after[pid].get(k, 0.0) - before[pid].get(k, 0.0) for k in after[pid]}
            py = sum(v for k, v in d.items() if k.split("-")[0] not in ("rx", "tx", "acc", "net", "app"))
            zn = sum(d.values()) - py
            total += py + zn
            top = "-"
            if pid in jobs:
                outf, j = jobs[pid]
                j.wait(60)
                leaf: Counter[str] = Counter()
                n_all = 0
                for line in outf.read_text().splitlines() if outf.exists() else []:
                    stack, _, n = line.rpartition(" ")
                    leaf[stack.split(";")[-1].split(" (")[0]] += int(n)
                    n_all += int(n)
                top = ", ".join(f"{f} {100 * c / n_all:.0f} %" for f, c in leaf.most_common(4)) if n_all else "-"
            rows.append(
                f"| {name} | {100 * (py + zn) / wall:.1f} | {100 * py / wall:.1f} / {100 * zn / wall:.1f} | {top} |"
            )
        rows.append(f"| all | {100 * total / wall:.0f} | | |")
    finally:
        proc.terminate()
        proc.wait(30)
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer ticks and rates")
    p.add_argument("--sizes", default="6,12,24,48")
    p.add_argument("--rates", default="50,100,150,200,300,500")
    p.add_argument("--native-rates", default="100,200,300,400,500", help="realtime rates of the native agents' rows")
    p.add_argument("--skip", default="", help="comma list of sections to skip: floor,realtime,cost,scale")
    p.add_argument("--profile", action="store_true", help="also py-spy every process of a 100 Hz run")
    p.add_argument("--hog", action="store_true", help="a busy loop on one core through the realtime section")
    p.add_argument(
        "--against", metavar="REV", help="also run the realtime --rate auto swarm of commit REV beside this one's"
    )
    a = p.parse_args()
    import signal

    def _stop(*_):
        raise SystemExit(1)  # unwinds the harnesses' finally blocks: no child left behind

    signal.signal(signal.SIGTERM, _stop)
    skip = set(a.skip.split(","))
    ticks = 1500 if a.quick else 4000
    tmp = Path(tempfile.mkdtemp(prefix="phalanx-bench-"))
    print(f"# Phalanx processes benchmark ({os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f})", flush=True)
    raw_new = float("nan")
    rust = rawchain_binary() is not None  # the Rust raw chain's rows, or NOT_BUILT in their place
    paced_ticks = 600 if a.quick else 1200
    if "floor" not in skip:
        runs: dict[str, list[float]] = {"old": [], "direct": [], "fifo": [], "rust": [], "phalanx": []}
        paced_cpu: dict[str, list[float]] = {"direct": [], "rust": []}
        for _ in range(2):
            for path in ("old", "direct", "fifo"):
                runs[path].append(raw_rate(6, ticks, path))
            if rust:
                runs["rust"].append(raw_rate(6, ticks, impl="rust"))
            runs["phalanx"].append(lockstep_rate("paper-case1", 6, ticks, tmp))
        for _ in range(2):  # the CPU floor at a realtime rate, Python and Rust side by side
            paced_cpu["direct"].append(raw_chain(6, paced_ticks, "direct", pace=100.0)[1])
            if rust:
                paced_cpu["rust"].append(raw_chain(6, paced_ticks, pace=100.0, impl="rust")[1])
        m = {k: float(np.mean(v)) if v else float("nan") for k, v in runs.items()}
        raw_new = m["direct"]
        print(f"\n## Lockstep, Case 1 (6 agents, leader, netem, adversary), load {os.getloadavg()[0]:.1f}")
        print("| path | ticks/s (two runs) | mean |\n|---|---|---|")
        for k, label in (
            ("old", "raw chain, old path (a Python thread per subscription)"),
            ("direct", "raw chain, new path (callbacks on Zenoh's receive thread)"),
            ("fifo", "raw chain, Rust FIFO + recv()"),
            ("rust", "raw chain in Rust (native/rawchain: the machine's floor)"),
            ("phalanx", "Phalanx lockstep (new path)"),
        ):
            if runs[k]:
                print(f"| {label} | {' / '.join(f'{x:.0f}' for x in runs[k])} | {m[k]:.0f} |")
            else:
                print(f"| {label} | {NOT_BUILT} | |")
        print(
            f"\nnew raw / old raw = {m['direct'] / m['old']:.2f} (target >= 2); "
            f"Phalanx / its raw chain = {m['phalanx'] / m['direct']:.2f} (target >= 0.7)"
            + (
                f"; Rust raw / Python raw (new path) = {m['rust'] / m['direct']:.2f}, "
                f"Phalanx / Rust raw = {m['phalanx'] / m['rust']:.2f}"
                if rust
                else ""
            ),
            flush=True,
        )
        print("\n| raw chain paced at 100 ticks/s | CPU of all its processes, cores (two runs) | mean |\n|---|---|---|")
        for k, label in (("direct", "Python, new path"), ("rust", "Rust")):
            if paced_cpu[k]:
                mean = float(np.mean(paced_cpu[k]))
                print(f"| {label} | {' / '.join(f'{x:.2f}' for x in paced_cpu[k])} | {mean:.2f} |")
            else:
                print(f"| {label} | {NOT_BUILT} | |")
        if rust:
            ratio = float(np.mean(paced_cpu["direct"])) / float(np.mean(paced_cpu["rust"]))
            print(f"\nPython raw / Rust raw CPU at 100 ticks/s = {ratio:.2f}", flush=True)
    native = native_agent_built()  # the native agents' rows, or "not built" in their place
    if "realtime" not in skip:
        rates = [float(x) for x in a.rates.split(",") if x] if not a.quick else [100.0, 200.0]
        native_rates = [float(x) for x in a.native_rates.split(",") if x] if not a.quick else [200.0, 400.0]
        print(
            f"\n## Realtime, Case 1, 20 s per rate (worst agent's misses; medians over agents), load {os.getloadavg()[0]:.1f}"
        )
        print(
            "| agents | rate Hz | exit | worst miss | E(20)/simulate | s→c p50/p99 ms | input age p50/p99 ms "
            "| agent CPU ms/tick | swarm CPU (cores) |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        kinds = [("python", rates)] + ([("native", native_rates)] if native else [])
        sustained = {kind: 0.0 for kind, _ in kinds}
        probe = {kind: float("nan") for kind, _ in kinds}
        hog = _hog() if a.hog else None
        # Python and native rows interleaved: a machine whose load changes under the bench (a shared
        # one) loads both alike
        seq = {kind: ["auto", *rs] for kind, rs in kinds}
        order = [(k, seq[k][i]) for i in range(max(len(v) for v in seq.values())) for k in seq if i < len(seq[k])]
        try:
            done = {kr: realtime_row(tmp, kr[1], native=kr[0] == "native") for kr in order}
            rows = [(kind, r, done[(kind, r)]) for kind, rs in kinds for r in ["auto", *rs]]
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
        for kind, r, row in rows:
            if r == "auto" and row["auto"]:
                probe[kind] = float(row["auto"]["probe_ticks_per_s"])
            label = f"auto → {row['rate']:g}" if r == "auto" else f"{row['rate']:g}"
            print(
                f"| {kind} | {label} | {row['rc']} | {row['miss']:.3f} | {row['E_ratio']:.3f} "
                f"| {row['s2c_p50']:.1f} / {row['s2c_p99']:.1f} | {row['age_p50']:.1f} / {row['age_p99']:.1f} "
                f"| {row['agent_cpu_ms']:.3f} | {row['cpu']:.2f} |",
                flush=True,
            )
            if r != "auto" and row["miss"] < 0.01 and abs(row["E_ratio"] - 1) < 0.05:
                sustained[kind] = max(sustained[kind], row["rate"])
        if not native:
            print(f"| native | {NOT_BUILT} (native/agent) | | | | | | | |")
        for kind, _ in kinds:
            print(
                f"\n{kind} agents: sustained rate (< 1 % misses, E(20) within 5 %): {sustained[kind]:g} Hz"
                + (
                    f"; / raw chain (new path) = {sustained[kind] / raw_new:.2f} (target >= 0.5)"
                    if raw_new == raw_new
                    else ""
                )
            )
            print(
                f"--rate auto's lockstep probe: {probe[kind]:.0f} ticks/s; sustained / probe = "
                f"{sustained[kind] / probe[kind]:.2f} (auto assumes {REALTIME_SHARE:g} and runs {HEADROOM:g}x below it)"
                + (" [with a CPU hog on one core]" if a.hog else "")
            )
        if native:
            ratio = sustained["native"] / sustained["python"] if sustained["python"] else float("inf")
            print(f"\nsustained rate, native agents / Python agents = {ratio:.2f} (target >= 2)", flush=True)
    if "cost" not in skip:
        # the CPU comparison at 100 Hz: each native row beside a Rust raw chain measured right after
        # it (Zenoh's defaults, and Phalanx's own Zenoh settings: the floor of a Phalanx process), twice
        by_role: dict[str, dict[str, list[float]]] = {"direct": {}, "fifo": {}, "rust": {}, "rust-phalanx": {}}
        rates: dict[str, list[float]] = {k: [] for k in by_role}
        natives: list[dict] = []
        for _ in range(2):
            if native:
                natives.append(realtime_row(tmp, 100.0, seconds=10.0, native=True))
            if rust:
                for key, zset in (("rust", None), ("rust-phalanx", PHALANX_ZENOH)):
                    rr, _ = raw_chain(6, 1200, pace=100.0, impl="rust", cores_by_role=by_role[key], zenoh_set=zset)
                    rates[key].append(rr)
        row = realtime_row(tmp, 100.0, seconds=10.0)
        row_native = natives[0] if natives else None
        if len(natives) > 1:  # the two native rows' medians, averaged
            row_native = {
                **natives[0],
                "cpu": float(np.mean([n["cpu"] for n in natives])),
                "agent_cpu_ms": float(np.mean([n["agent_cpu_ms"] for n in natives])),
                "per_process_ms": {
                    k: float(np.mean([n["per_process_ms"].get(k, np.nan) for n in natives]))
                    for k in natives[0]["per_process_ms"]
                },
            }
        lock = up_json(tmp, "--duration", "1")
        paced = {}
        for path in ("direct", "fifo"):
            paced[path] = raw_chain(6, 1200, path, pace=100.0, cores_by_role=by_role[path])
            rates[path].append(paced[path][0])
        paced_rust = (float(np.mean(rates["rust"])), float("nan")) if rust else None
        print(f"\n## Cost, load {os.getloadavg()[0]:.1f}")
        print(
            f"swarm CPU at 100 Hz (every process incl. up, /proc): {100 * row['cpu']:.0f} % of one core (target <= 50 %)"
        )
        if row_native is not None:
            print(f"  with native agents: {100 * row_native['cpu']:.0f} % of one core")
        for path, (r, cores) in paced.items():
            print(
                f"  floor: the raw chain ({path} path, no control code) paced at 100 ticks/s ({r:.0f} reached): "
                f"{100 * cores:.0f} % of one core"
            )
        if paced_rust is not None:
            for key, label in (("rust", "Zenoh's defaults"), ("rust-phalanx", "Phalanx's Zenoh settings")):
                cores = sum(float(np.mean(v)) * (6 if role == "agent" else 1) for role, v in by_role[key].items())
                print(
                    f"  floor: the Rust raw chain (native/rawchain, {label}) paced at 100 ticks/s "
                    f"({float(np.mean(rates[key])):.0f} reached): {100 * cores:.0f} % of one core"
                )
        else:
            print(f"  floor: the Rust raw chain paced at 100 ticks/s: {NOT_BUILT}")
        # CPU per tick of each role: Phalanx with Python agents, with native agents, and the same role
        # in the raw chains (no control code) paced at the same 100 ticks/s: what bounds the rate
        raw_ms = {
            path: {role: 1e3 * float(np.mean(v)) / float(np.mean(rates[path])) for role, v in by_role[path].items()}
            for path in by_role
            if rates[path]
        }

        def role_ms(r: dict | None, role: str) -> str:
            if r is None:
                return "not built"
            vals = [v for k, v in r["per_process_ms"].items() if k.split("/")[0] == role and v == v]
            return f"{float(np.median(vals)):.3f}" if vals else "-"

        print(
            "\n| process (median per role), CPU ms per tick at 100 Hz | Phalanx, Python agents | Phalanx, native agents "
            "| raw chain, Python (direct) | raw chain, Rust | raw chain, Rust, Phalanx's Zenoh settings |"
            "\n|---|---|---|---|---|---|"
        )

        def raw_cell(path: str, role: str) -> str:
            if path.startswith("rust") and not rust:
                return NOT_BUILT
            v = raw_ms.get(path, {}).get(role)
            return "-" if v is None else f"{v:.3f}"

        for role in ("agent", "leader", "netem", "adversary", "up"):
            print(
                f"| {role} | {role_ms(row, role)} | {role_ms(row_native, role)} | {raw_cell('direct', role)} "
                f"| {raw_cell('rust', role)} | {raw_cell('rust-phalanx', role)} |"
            )
        if row_native is not None:
            nat = row_native["agent_cpu_ms"]
            print(
                f"\nagent CPU per tick at 100 Hz: Python {row['agent_cpu_ms']:.3f} ms, native {nat:.3f} ms "
                f"(Python / native = {row['agent_cpu_ms'] / nat:.2f})"
                + "".join(
                    f"; native / the Rust raw agent{label} ({raw_ms[key]['agent']:.3f} ms) = "
                    f"{nat / raw_ms[key]['agent']:.2f}"
                    for key, label in (("rust", ""), ("rust-phalanx", " under Phalanx's Zenoh settings"))
                    if "agent" in raw_ms.get(key, {})
                )
                + " (target <= 1.5)",
                flush=True,
            )
        print(
            f"start-up to the first tick (lockstep, from starting the processes): {lock['run']['startup_s']:.2f} s (target <= 5 s)"
        )
    if "scale" not in skip:
        from phalanx.core.generate import random_scenario

        print("\n## Lockstep scale (random heterogeneous swarms, phalanx.core.generate)")
        print("ticks/s of `phalanx up --mode lockstep` in each Zenoh layout (mesh: peers; star: up a router, the")
        print("children its clients; --layout auto picks the star above STAR_ABOVE processes), with Python and native")
        print("agents, beside the Python (direct path) and the Rust raw chains (a peer mesh) at the same sizes;")
        print("agent-ticks/s = agents x ticks/s; re-sends/tick = the agents' re-sends of a stalled tick's outputs")
        print("per tick (start-up included), per column")
        cols = [("mesh", False), ("star", False)] + ([("mesh", True), ("star", True)] if native_agent_built() else [])
        head = " ".join(f"{lay + (' native' if nat else ''):>12}" for lay, nat in cols)
        print(
            f"{'agents':>7} {'processes':>10} {head} {'raw py':>8} {'raw rust':>9}   agent-ticks/s: {head}   re-sends/tick"
        )
        for n in [int(x) for x in a.sizes.split(",") if x]:
            sc = random_scenario(n, seed=1)
            f = tmp / f"swarm{n}.json"
            f.write_text(json.dumps(sc.model_dump(mode="json")))
            t = max(600, ticks // max(1, n // 6))
            resends = [dict[str, int]() for _ in cols]
            rates = [
                up_lockstep_rate(str(f), t, lay, nat, tmp, rs) for (lay, nat), rs in zip(cols, resends, strict=True)
            ]
            raw_py = raw_rate(n, t, "direct")
            raw_rust = f"{raw_rate(n, t, impl='rust'):>9.0f}" if rust else f"{'not built':>9}"
            cells = " ".join(f"{r:>12.0f}" for r in rates)
            per_agent = " ".join(f"{n * r:>12.0f}" for r in rates)
            per_tick = " ".join(f"{rs.get('agent', 0) / t:.2f}" for rs in resends)
            print(
                f"{n:>7} {n + 3:>10} {cells} {raw_py:>8.0f} {raw_rust}                  {per_agent}   {per_tick}",
                flush=True,
            )
        if not rust:
            print(f"raw rust: {NOT_BUILT}")
    if a.against:
        against(tmp, a.against, runs=1 if a.quick else 2)
    if a.profile:
        print(
            f"\n## Profile of a 100 Hz run (6 s: /proc per thread, py-spy --gil at 500 Hz), load {os.getloadavg()[0]:.1f}"
        )
        print("\n".join(profile(tmp)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
