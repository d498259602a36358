"""Recorder, replay and report benchmarks; prints one table.

    python bench/bench_mcap.py [--ticks 4000] [--lockstep run.mcap]

- recorder: ``python -m recorder`` and ``python -m recorder.synth`` (6 agents, 20 messages per
  tick, ~200 B each) at several offered rates; sustained msg/s with 0 lost (the publisher's
  per-key counters against the file), recorder CPU per message (its /proc utime+stime), bytes
  per agent-second of run time;
- replay: lateness p50/p99 at rate 1 of a recording made at 1 kHz ticks, and as fast as possible;
- report: evaluation messages decoded and reduced per second (on a lockstep recording if given).

Timing lives here only; the tests assert invariants.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PHALANX_ZENOH_CONNECT": "", "PHALANX_ZENOH_LISTEN": ""}

from phalanx.core import mcapio  # noqa: E402
from phalanx.shell.ports import free_port  # noqa: E402


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def record_run(tmp: Path, ticks: int, rate: float, dt: float, run: str) -> dict:
    port = free_port()
    out = tmp / f"{run}.mcap"
    hb = tmp / f"{run}.hb"
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "recorder",
            str(out),
            "--run",
            run,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--quiet",
            "--no-liveliness",
            "--heartbeat",
            str(hb),
        ],
        env=ENV,
        cwd=ROOT,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while not hb.exists() and time.monotonic() < deadline:  # started (imports, session) before counting
            time.sleep(0.05)
        cpu0 = cpu_s(rec.pid)
        pub = subprocess.run(
            [
                sys.executable,
                "-m",
                "recorder.synth",
                "--run",
                run,
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--wait-recorder",
                "--ticks",
                str(ticks),
                "--dt",
                str(dt),
                "--rate",
                str(rate),
            ],
            env=ENV,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
        )
        res = json.loads(pub.stdout.splitlines()[-1])
        sent = sum(res["counts"].values())
        deadline = time.monotonic() + 60  # let the recorder drain what it has received
        while time.monotonic() < deadline:
            try:
                if json.loads(hb.read_text())["messages"] >= sent:
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.1)
        cpu = cpu_s(rec.pid) - cpu0
        rec.send_signal(signal.SIGTERM)
        rec.wait(30)
    finally:
        if rec.poll() is None:
            rec.kill()
    r = mcapio.open_recording(out)
    got = sum(r.counts.get(k, 0) for k in res["counts"])
    return {
        "path": out,
        "offered": rate * 20 if rate else None,
        "sent": sent,
        "recorded": got,
        "lost": sent - got,
        "msg_s": sent / res["elapsed_s"],
        "cpu_us_per_msg": 1e6 * cpu / max(got, 1),
        "bytes_per_agent_s": out.stat().st_size / (6 * ticks * dt),
        "bytes_per_msg": out.stat().st_size / max(got, 1),
    }


def replay_lateness(path: Path, rate: str, run: str) -> dict:
    stats = path.with_suffix(f".{run}.json")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "replay",
            str(path),
            "--speed",
            rate,
            "--run",
            run,
            "--no-progress",
            "--stats-json",
            str(stats),
        ],
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if r.returncode != 0:
        raise SystemExit(r.stderr)
    return json.loads(stats.read_text())


def report_throughput(path: Path) -> dict:
    from recorder.report import results_from_recording

    t0 = time.perf_counter()
    rec = mcapio.open_recording(path)
    _, results, msgs = results_from_recording(rec)
    el = time.perf_counter() - t0
    return {
        "messages": msgs.read,
        "s": el,
        "msg_s": msgs.read / el,
        "file_msgs": rec.message_count,
        "file_msg_s": rec.message_count / el,
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=4000)
    ap.add_argument("--lockstep", default=None, help="a `phalanx up --record` file for report/replay rows")
    args = ap.parse_args()
    rows: list[tuple[str, str]] = []
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        best = None
        for rate in (1000, 2500, 0):  # ticks/s offered (x20 msg/s); 0 = as fast as the publisher goes
            r = record_run(tmp, args.ticks, rate, 0.001, f"bench-{rate}")
            label = f"{rate * 20} msg/s offered" if rate else "max offered"
            rows.append(
                (
                    f"recorder, {label}",
                    f"{r['msg_s']:,.0f} msg/s, lost {r['lost']} of {r['sent']}, "
                    f"{r['cpu_us_per_msg']:.1f} µs CPU/msg, {r['bytes_per_msg']:.0f} B/msg",
                )
            )
            if r["lost"] == 0 and (best is None or r["msg_s"] > best["msg_s"]):
                best = r
            if rate == 1000:
                rows.append(("bytes per agent-second (synthetic, 1 kHz ticks)", f"{r['bytes_per_agent_s']:,.0f} B"))
                one_khz = r["path"]
        if best:
            rows.append(("recorder sustained with 0 lost", f"{best['msg_s']:,.0f} msg/s"))
        lat = replay_lateness(one_khz, "1", "replay-bench-1")
        rows.append(
            (
                "replay lateness at rate 1 (synthetic 20 kmsg/s)",
                f"p50 {lat['lateness_ms_p50']:.3f} ms, p99 {lat['lateness_ms_p99']:.3f} ms ({lat['published']} msgs)",
            )
        )
        fast = replay_lateness(one_khz, "max", "replay-bench-max")
        rows.append(
            ("replay as fast as possible (no subscriber)", f"{fast['published'] / fast['elapsed_s']:,.0f} msg/s")
        )
        target = Path(args.lockstep) if args.lockstep else one_khz
        if args.lockstep:
            rec = mcapio.open_recording(target)
            dur = rec.duration_s
            rows.append(
                (
                    "lockstep file: bytes per agent-second of run time",
                    f"{target.stat().st_size / (6 * float(rec.scenario_dict()['timing']['duration_s'])):,.0f} B "
                    f"({rec.message_count} msgs, {target.stat().st_size / rec.message_count:.0f} B/msg, "
                    f"{dur:.1f} s wall)",
                )
            )
            lat = replay_lateness(target, "1", "replay-bench-ls")
            rows.append(
                (
                    "replay lateness at rate 1 (lockstep file)",
                    f"p50 {lat['lateness_ms_p50']:.3f} ms, p99 {lat['lateness_ms_p99']:.3f} ms ({lat['published']} msgs)",
                )
            )
        if args.lockstep:
            rt = report_throughput(target)
            rows.append(
                (
                    "report throughput",
                    f"{rt['msg_s']:,.0f} evaluation msg/s ({rt['messages']} in {rt['s']:.2f} s; "
                    f"{rt['file_msg_s']:,.0f} file msg/s)",
                )
            )
    w = max(len(a) for a, _ in rows)
    print(f"{'benchmark':<{w}}  result")
    print("-" * (w + 60))
    for a, b in rows:
        print(f"{a:<{w}}  {b}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
