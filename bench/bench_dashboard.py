"""Dashboard benchmark: telemetry publish → value in the browser (p50/p99), and the page's update
rate, with 6 and 48 agents. Prints a table.

``python bench/bench_dashboard.py [--seconds 8] [--rate 100] [--agents 6,48]``

A stand-in swarm (:mod:`dashboard.fake`, in this process) publishes telemetry, attack, leader and
topology messages for N agents at ``--rate`` ticks per second and records the wall time at which
the first agent's telemetry of each tick was put. The dashboard runs as its own process
(``python -m dashboard``) connected over tcp/127.0.0.1; headless Chromium (Playwright,
/usr/bin/chromium) loads the page and logs, for every SSE frame, its receive time and the newest
tick of that agent it carries. Latency = receive time in the browser − publish time of that tick
(both wall clock of this machine). Rates are counted in the browser over the measuring window:
SSE frames received, page redraws (one panel per animation frame) and E(t) chart redraws.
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
import yaml
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dashboard.fake import FakeSwarm  # noqa: E402
from phalanx.core.scenario import load_scenario, scenario_from_dict  # noqa: E402
from phalanx.shell.ports import free_port as _free_port  # noqa: E402


def scenario_file(n: int, tmp: Path) -> str:
    """paper-case1 for 6 agents; for n others, its agent 1 copied n times on a chain."""
    if n == 6:
        return "paper-case1"
    base = load_scenario("paper-case1").model_dump(mode="json", exclude_none=True)
    f1 = base["followers"][0]
    base["followers"] = [{**f1, "id": i} for i in range(1, n + 1)]
    chain = [[0, 1]] + [[i, i + 1] for i in range(1, n)]
    base["topologies"] = {"G1": {"edges": chain}, "G2": {"edges": chain[: n // 2]}, "G3": {"edges": []}}
    base["attacks"] = []
    base["name"] = f"bench-{n}"
    scenario_from_dict(base)  # valid
    path = tmp / f"bench-{n}.yaml"
    path.write_text(yaml.safe_dump(base))
    return str(path)


def measure(n: int, seconds: float, rate: float, tmp: Path) -> dict:
    from playwright.sync_api import sync_playwright

    ref = scenario_file(n, tmp)
    sc = load_scenario(ref)
    zport, hport = _free_port(), _free_port()
    run = f"bench{n}"
    cfg = zenoh.Config()
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("open/return_conditions/declares", "false")
    zenoh.init_log_from_env_or("error")
    env = {**os.environ, "PHALANX_TOKEN": "bench"}
    with zenoh.open(cfg) as s:
        fake = FakeSwarm(sc, s, run=run, dt=1.0 / rate, rate_hz=rate).start()
        dash = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "dashboard",
                ref,
                "--run",
                run,
                "--port",
                str(hport),
                "--connect",
                f"tcp/127.0.0.1:{zport}",
            ],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            dash.stdout.readline()  # "dashboard: http://..."
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox"])
                page = browser.new_page(viewport={"width": 1400, "height": 1650})
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(f"http://127.0.0.1:{hport}/")
                page.wait_for_function("() => phxStats.frames > 5", timeout=60_000)
                page.wait_for_timeout(2000)  # warm-up
                t0 = time.time() * 1000
                page.wait_for_timeout(seconds * 1000)
                t1 = time.time() * 1000
                st = page.evaluate("() => ({log: phxStats.log, renders: phxStats.renderTimes, e: phxStats.eDraws})")
                browser.close()
        finally:
            dash.terminate()
            dash.wait(timeout=20)
            fake.close()
    log = [row for row in st["log"] if t0 <= row[0] <= t1]
    lat, srv, seen = [], [], -1
    pub = fake.publish_ns
    for recv_ms, _tick, agent_tick, server_ms in log:
        if agent_tick is None or agent_tick <= seen or agent_tick not in pub:
            continue
        seen = agent_tick
        lat.append(recv_ms - pub[agent_tick] / 1e6)
        srv.append(server_ms - pub[agent_tick] / 1e6)
    win_s = (t1 - t0) / 1000

    def count(ts):
        return sum(1 for x in ts if t0 <= x <= t1) / win_s

    return {
        "agents": n,
        "msgs_per_s": rate * (2 * n + 2),
        "p50_ms": float(np.percentile(lat, 50)) if lat else float("nan"),
        "p99_ms": float(np.percentile(lat, 99)) if lat else float("nan"),
        "server_p50_ms": float(np.percentile(srv, 50)) if srv else float("nan"),
        "frames_hz": len(log) / win_s,
        "redraws_hz": count(st["renders"]),
        "E_hz": count(st["e"]),
        "samples": len(lat),
        "page_errors": errors,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--rate", type=float, default=100.0, help="ticks per second of the stand-in swarm")
    ap.add_argument("--agents", default="6,48")
    args = ap.parse_args()
    if not Path("/usr/bin/chromium").exists():
        print("bench_dashboard: needs /usr/bin/chromium", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in [int(x) for x in args.agents.split(",")]:
            rows.append(measure(n, args.seconds, args.rate, Path(tmp)))
    load = os.getloadavg()[0]
    print(
        f"dashboard latency and update rate ({args.seconds:g} s per row, {args.rate:g} ticks/s, load avg {load:.1f} on {os.cpu_count()} cores)"
    )
    print(
        f"{'agents':>6} {'msg/s in':>9} {'publish->browser p50':>21} {'p99':>8} {'publish->frame p50':>19} "
        f"{'SSE frames/s':>13} {'page redraws/s':>15} {'E(t) redraws/s':>15} {'n':>5}"
    )
    for r in rows:
        print(
            f"{r['agents']:>6} {r['msgs_per_s']:>9.0f} {r['p50_ms']:>18.1f} ms {r['p99_ms']:>5.1f} ms {r['server_p50_ms']:>16.1f} ms "
            f"{r['frames_hz']:>13.1f} {r['redraws_hz']:>15.1f} {r['E_hz']:>15.1f} {r['samples']:>5}"
        )
    for r in rows:
        if r["page_errors"]:
            print(f"  {r['agents']} agents: {len(r['page_errors'])} page errors, first: {r['page_errors'][0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
