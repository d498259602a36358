"""The native agent (native/agent, ``phalanx-agent``: a follower in Rust) takes the Python agent's
place and the run stays ``phalanx simulate``'s.

- ``phalanx up SCEN --mode lockstep --native agents --json`` equals ``phalanx simulate`` to 1e-9
  (relative to max(1, |value|)) for resilient, standard and no-compensation on paper-case1,
  paper-case2 and a random 8-agent swarm;
- a mixed swarm: ``phalanx up --external agent/3`` with the native agent started by hand from the
  command line up prints (the program swapped), the other agents Python, lockstep and realtime,
  over TCP and under ``--secure`` (mutual TLS as agent-3: the binary's default feature ``tls``);
- realtime at ``--rate auto`` with native agents and a CPU hog: exit 0, E(5, 10, 20) within 10 %
  of simulate at the rate picked (as tests/test_processes.py judges the Python agents);
- SIGTERM exits 0 within 2 s, after its last word (``published/agent/<i>``); bad flags, bad
  design files and an epoch of another protocol version are one line and exit 2.

Skipped, saying why, when the binary is not built (scripts/setup.sh --native); the refusals of
``phalanx up --native`` need no binary and always run.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import orjson
import pytest
import zenoh
from procs import ROOT, free_port, narrator, wait_for

from phalanx.cli.up import native_binary

pytestmark = [pytest.mark.processes, pytest.mark.slow]

say, _ = narrator("native agent", __name__)
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
BINARY = native_binary("phalanx-agent")
needs_binary = pytest.mark.skipif(
    BINARY is None, reason="native/agent's phalanx-agent is not built: run scripts/setup.sh --native"
)
if BINARY is None:
    print("\nnative agent tests: phalanx-agent is not built (scripts/setup.sh --native)", file=sys.stderr)

METHODS = ("resilient", "standard", "no-compensation")
SCENARIOS = ("paper-case1", "paper-case2", "random-8")


def _phalanx(*args: str, timeout: float, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phalanx", *args], capture_output=True, text=True, timeout=timeout, env=ENV, cwd=cwd
    )


def _arr(v) -> np.ndarray:
    return np.array([[math.nan if x is None else x for x in (r if isinstance(r, list) else [r])] for r in v], float)


def _rel(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.max(np.abs(x - y) / np.maximum(1.0, np.abs(y))))


def deviations(a: dict, b: dict) -> dict[str, float]:
    """The largest relative deviation of every series of an up --json from simulate's."""
    out = {k: _rel(_arr(a[k]), _arr(b[k])) for k in ("E", "estimator_error")}
    for i in b["tracking_error"]:
        out[f"tracking_error/{i}"] = _rel(_arr(a["tracking_error"][i]), _arr(b["tracking_error"][i]))
    for i in b["attack"]:
        for f in ("true", "estimated"):
            out[f"attack/{i}/{f}"] = _rel(_arr(a["attack"][i][f]), _arr(b["attack"][i][f]))
    return out


@pytest.fixture(scope="module")
def scenario_files(tmp_path_factory) -> dict[str, str]:
    """Each scenario's reference for `phalanx up`: a preset name, or the random swarm's JSON file
    (made as bench/bench_processes.py makes its scale swarms)."""
    from phalanx.core.generate import random_scenario

    f = tmp_path_factory.mktemp("native") / "random-8.json"
    f.write_text(json.dumps(random_scenario(8, seed=1).model_dump(mode="json")))
    return {"paper-case1": "paper-case1", "paper-case2": "paper-case2", "random-8": str(f)}


def _simulate(ref: str, method: str, duration_s: float, **kw):
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario
    from phalanx.core.simulate import simulate

    return simulate(design(load_scenario(ref)), method, duration_s=duration_s, **kw)


# --------------------------------------------------------------------------------------------
# Conformance: lockstep == simulate


@needs_binary
@pytest.mark.timeout(300)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_lockstep_with_native_agents_equals_simulate(tmp_path, scenario_files, scenario, method):
    ref = scenario_files[scenario]
    out = tmp_path / "a.json"
    r = _phalanx(
        "up",
        ref,
        "--mode",
        "lockstep",
        "--native",
        "agents",
        "--method",
        method,
        "--duration",
        "1",
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        f"nat{os.getpid()}{SCENARIOS.index(scenario)}{METHODS.index(method)}",
        timeout=280,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "phalanx-agent" in r.stderr, "the followers were not the native agent"
    a = json.loads(out.read_text())
    b = _simulate(ref, method, 1.0, sample_s=0.01).to_json()
    assert a["method"] == b["method"] == method
    assert a["times"] == b["times"] and a["topology"] == b["topology"]
    dev = deviations(a, b)
    worst = max(dev, key=dev.get)  # type: ignore[arg-type]
    say(f"{scenario} {method}: max relative deviation {dev[worst]:.3g} ({worst}) over {len(a['times'])} samples")
    # (a lockstep run equals simulate unless a timeout fired: its per-process status says which)
    status = "\n".join(ln for ln in r.stderr.splitlines() if ln.startswith("  ") and "tick" in ln)
    assert all(np.isfinite(v) for v in dev.values()), f"a sample is missing\n{status}"
    assert dev[worst] <= 1e-9, f"{dev}\n{status}"


# --------------------------------------------------------------------------------------------
# A mixed swarm: the native agent by hand in agent 3's place, the other agents Python


def _by_hand(cmd: str) -> list[str]:
    """The reference command `up --external` prints (python -m agents ...), the program swapped."""
    argv = shlex.split(cmd)
    i = argv.index("-m")
    assert argv[i + 1] == "agents", cmd
    return [str(BINARY), *argv[i + 2 :]]


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    """The swarm's certificates (`phalanx certs`) for the --secure runs."""
    d = tmp_path_factory.mktemp("native-certs") / "certs"
    p = _phalanx("certs", str(d), "--scenario", "paper-case1", "--days", "1", timeout=120)
    assert p.returncode == 0, p.stderr
    return d


@needs_binary
@pytest.mark.timeout(400)
@pytest.mark.parametrize("secure", [False, True], ids=["tcp", "secure"])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_native_agent_started_by_hand_in_a_python_swarm(tmp_path, request, mode, secure):
    """The HIL recipe: `phalanx up --external agent/3` (with --secure: mutual TLS as agent-3),
    and the native agent started by hand from the command line up prints."""
    duration = 1.0 if mode == "lockstep" else 10.0
    # realtime at the rate the swarm's probe (the hand-started agent in it) says this machine
    # sustains now: a fixed rate overran on a day other work loaded both cores (load 6-13)
    rate = ["--rate", "auto"] if mode == "realtime" else []
    sec = ["--secure", str(request.getfixturevalue("certs"))] if secure else []
    out = tmp_path / "mixed.json"
    err = open(tmp_path / "up.err", "w+")
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            "paper-case1",
            "--mode",
            mode,
            *rate,
            "--duration",
            str(duration),
            "--external",
            "agent/3",
            *sec,
            "--design-file",
            str(tmp_path / "design.json"),
            "--no-dashboard",
            "--quiet",
            "--json",
            str(out),
            "--run",
            f"mix{mode[0]}{int(secure)}{os.getpid()}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=err,
        text=True,
        env=ENV,
        cwd=tmp_path,
    )
    try:

        def printed() -> str | None:
            err.seek(0)
            for line in err.read().splitlines():
                if "the reference it replaces: " in line:
                    return line.split("the reference it replaces: ", 1)[1]
            return None

        cmd = wait_for(lambda: printed() or up.poll() is not None, 240, "up's instructions for agent/3")
        assert isinstance(cmd, str), open(tmp_path / "up.err").read()[-3000:]
        argv = _by_hand(cmd)
        say(f"{mode}: starting by hand {shlex.join(argv[:4])} ...")
        agent = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert agent.returncode == 0, agent.stderr[-2000:]
        assert up.wait(120) == 0, open(tmp_path / "up.err").read()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
    if secure:  # a healthy swarm: nothing the native agent sent was denied by the others' policy
        assert "access control: denied" not in open(tmp_path / "up.err").read()
        assert "--secure" in cmd and "tls/" in cmd
    a = json.loads(out.read_text())
    if mode == "lockstep":
        b = _simulate("paper-case1", "resilient", duration, sample_s=0.01).to_json()
        dev = deviations(a, b)
        say(f"mixed lockstep: max relative deviation {max(dev.values()):.3g}")
        status = "\n".join(
            ln for ln in open(tmp_path / "up.err").read().splitlines() if ln.startswith("  ") and "tick" in ln
        )
        assert max(dev.values()) <= 1e-9, f"{dev}\n{status}\nagent 3: {agent.stderr[-1500:]}"
    else:
        health = a["realtime"]
        st = health["processes"]["agent/3"]
        say(f"mixed realtime at {health['rate_hz']:g} Hz (probe {health['auto']['probe_ticks_per_s']:.0f} ticks/s)")
        assert st["miss_ratio"] <= 0.05 and st["ticks"] >= 0.9 * health["rate_hz"] * duration, st
        _converges_like_simulate(a, times=(5.0, 10.0))


# --------------------------------------------------------------------------------------------
# Realtime at --rate auto


def _converges_like_simulate(a: dict, times: tuple[float, ...]) -> None:
    """E at each of ``times`` within 10 % of simulate's at the run's dt (test_processes's judge)."""
    rate = a["realtime"]["rate_hz"]
    b = _simulate("paper-case1", "resilient", max(times), dt=1 / rate, sample_s=a["times"][1] - a["times"][0])
    t_rt = np.array(a["times"], float)
    E_rt = np.array([np.nan if v is None else v for v in a["E"]], float)
    for t in times:
        have = np.flatnonzero(np.isfinite(E_rt) & (t_rt <= t + 1e-9) & (t_rt >= t - 0.05))
        assert have.size, f"no realtime sample near t = {t} s"
        i = have[-1]
        ref = float(b.E[int(np.argmin(np.abs(b.times - t_rt[i])))])
        say(f"realtime {rate:g} Hz: E({t_rt[i]:.2f}) = {E_rt[i]:.4g}, simulate {ref:.4g} (ratio {E_rt[i] / ref:.3f})")
        assert abs(E_rt[i] / ref - 1) < 0.10, (t, E_rt[i], ref)


@needs_binary
@pytest.mark.timeout(400)
def test_realtime_with_native_agents_converges_at_the_rate_auto_picks_with_a_cpu_hog(tmp_path, cpu_hog):
    from phalanx.cli.conductor import auto_rate

    out = tmp_path / "rt.json"
    r = _phalanx(
        "up",
        "paper-case1",
        "--mode",
        "realtime",
        "--rate",
        "auto",
        "--native",
        "agents",
        "--duration",
        "20",
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        f"natrt{os.getpid()}",
        timeout=380,
    )
    a = json.loads(out.read_text())
    health = a["realtime"]
    say(f"--rate auto picked {health['rate_hz']:g} Hz (probe {health['auto']['probe_ticks_per_s']:.0f} ticks/s)")
    assert r.returncode == 0, r.stderr[-3000:]
    assert health["auto"]["rate_hz"] == health["rate_hz"] == auto_rate(health["auto"]["probe_ticks_per_s"])
    assert not health["overrun"]
    agents = {k: v for k, v in health["processes"].items() if k.startswith("agent/")}
    assert len(agents) == 6 and all(v["cpu_per_tick_ms"] is not None for v in agents.values()), agents
    assert "sensor_to_controller p50" in r.stderr  # the native agents' latency statistics
    _converges_like_simulate(a, times=(5.0, 10.0, 20.0))


# --------------------------------------------------------------------------------------------
# Signals, refusals


@pytest.fixture
def seed():
    """A Zenoh peer listening on loopback for one native agent to connect to, with what it heard."""
    port = free_port()
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    heard: dict[str, list[bytes]] = {}
    with zenoh.open(cfg) as s:
        sub = s.declare_subscriber(
            "phalanx/**", lambda smp: heard.setdefault(str(smp.key_expr), []).append(smp.payload.to_bytes())
        )
        alive: set[str] = set()
        live = s.liveliness().declare_subscriber(
            "phalanx/**",
            lambda smp: (
                alive.add(str(smp.key_expr)) if smp.kind == zenoh.SampleKind.PUT else alive.discard(str(smp.key_expr))
            ),
            history=True,
        )
        yield s, f"tcp/127.0.0.1:{port}", heard, alive
        sub.undeclare()
        live.undeclare()


@pytest.fixture(scope="module")
def case1_design(tmp_path_factory) -> Path:
    """A design file of paper-case1 with its per-tick law at dt = 1 ms (what `phalanx up` writes)."""
    from phalanx.core.design import design
    from phalanx.core.handoff import design_payload
    from phalanx.core.scenario import load_scenario
    from phalanx.core.tickmap import tick_maps

    d = design(load_scenario("paper-case1"))
    f = tmp_path_factory.mktemp("native-design") / "design.json"
    f.write_bytes(design_payload(d, tick_maps={0.001: tick_maps(d, "resilient", 0.001)}))
    return f


@needs_binary
@pytest.mark.timeout(120)
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_sigterm_exits_0_fast_after_its_last_word(seed, case1_design, mode):
    """Waiting for a swarm that never comes (lockstep: its inputs; realtime: the epoch)."""
    _, ep, heard, alive = seed
    run = f"term{mode[0]}{os.getpid()}"
    p = subprocess.Popen(
        [
            str(BINARY),
            "paper-case1",
            "--id",
            "2",
            "--run",
            run,
            "--connect",
            ep,
            "--mode",
            mode,
            "--design",
            str(case1_design),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: f"phalanx/{run}/alive/agent/2" in alive, 30, "the agent's token")
        p.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        rc = p.wait(10)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    say(f"{mode}: SIGTERM -> exit {rc} in {took:.2f} s")
    assert rc == 0 and took < 2.0, (rc, took, p.stderr.read() if p.stderr else "")
    key = f"phalanx/{run}/published/agent/2"
    wait_for(lambda: key in heard, 5, "the last word")
    last = orjson.loads(heard[key][-1])
    assert last["kind"] == "published" and last["role"] == "agent" and last["ident"] == 2
    assert last["counts"][key] == 1
    if mode == "lockstep":  # it had published tick 0's estimate and sensor (and re-published them)
        assert last["counts"][f"phalanx/{run}/estimate/2"] >= 1 and last["counts"][f"phalanx/{run}/sensor/2"] >= 1
        assert len(heard[f"phalanx/{run}/estimate/2"]) == last["counts"][f"phalanx/{run}/estimate/2"]


@needs_binary
@pytest.mark.timeout(60)
def test_an_epoch_of_another_protocol_version_is_refused(seed, case1_design):
    s, ep, _, alive = seed
    run = f"proto{os.getpid()}"
    p = subprocess.Popen(
        [
            str(BINARY),
            "paper-case1",
            "--id",
            "1",
            "--run",
            run,
            "--connect",
            ep,
            "--mode",
            "realtime",
            "--design",
            str(case1_design),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: f"phalanx/{run}/alive/agent/1" in alive, 30, "the agent's token")
        msg = {"kind": "epoch", "source": "up", "epoch": time.time() + 1, "rate_hz": 1000.0, "dt": 0.001, "protocol": 3}
        end = time.monotonic() + 20
        while p.poll() is None and time.monotonic() < end:
            s.put(f"phalanx/{run}/epoch", orjson.dumps(msg))
            time.sleep(0.2)
        rc = p.wait(5)
    finally:
        if p.poll() is None:
            p.kill()
    lines = [ln for ln in (p.stderr.read() if p.stderr else "").splitlines() if ln.strip()]
    assert rc == 2, lines
    assert lines == [
        "phalanx-agent: error: the epoch's sender (up) speaks protocol version 3; this swarm speaks version 2: "
        "refused (docs/protocol.md)"
    ]


@needs_binary
def test_bad_command_lines_and_design_files_are_one_line_exit_2(tmp_path, case1_design):
    from phalanx.core.design import design
    from phalanx.core.handoff import design_payload
    from phalanx.core.scenario import load_scenario

    no_law = tmp_path / "no-law.json"
    no_law.write_bytes(design_payload(design(load_scenario("paper-case1"))))  # no tick_maps
    d = str(case1_design)
    cases = [
        (["paper-case1", "--id", "1", "--bogus"], "unrecognized arguments: --bogus"),
        (["paper-case1"], "--id is required (or env PHALANX_ID)"),
        (["paper-case1", "--id", "1", "--rate", "-1", "--design", d], "--rate must be a positive number, got -1.0"),
        (["paper-case1", "--id", "1", "--mode", "fast"], "--mode Input should be 'lockstep' or 'realtime'"),
        (["paper-case1", "--id", "1", "--input-wait", "2"], "--input-wait Input should be less than 1"),
        (["paper-case1", "--id", "1"], "--design FILE is required"),
        (["paper-case1", "--id", "1", "--design", str(tmp_path / "none.json")], "cannot read"),
        (["paper-case1", "--id", "9", "--design", d], "agent 9: not a follower of scenario 'paper-case1'"),
        (["paper-case2", "--id", "1", "--design", d], "computed for another scenario ('paper-case1')"),
        (["paper-case1", "--id", "1", "--design", str(no_law)], "no per-tick law in it"),
        (
            ["paper-case1", "--id", "1", "--design", d, "--method", "standard"],
            "the design file's per-tick law is method 'resilient'",
        ),
        (
            ["paper-case1", "--id", "1", "--design", d, "--mode", "realtime", "--rate", "50"],
            "no per-tick law at dt = 0.02 s",
        ),
        (["no-such-preset", "--id", "1", "--design", d], "scenario no-such-preset: no such preset"),
    ]
    for args, want in cases:
        r = subprocess.run([str(BINARY), *args], capture_output=True, text=True, timeout=30)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, (args, r.returncode, r.stderr)
        assert lines[0].startswith("phalanx-agent: error: ") and want in lines[0], (args, lines[0])
    r = subprocess.run([str(BINARY), "--help"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and "PHALANX_ZENOH_CONNECT" in r.stdout and "--input-wait" in r.stdout


@needs_binary
def test_environment_variables_stand_for_flags(tmp_path, case1_design):
    """PHALANX_* as for the Python agent: here PHALANX_ID names a follower that does not exist."""
    env = dict(os.environ, PHALANX_ID="7", PHALANX_DESIGN=str(case1_design), PHALANX_RUN="bad/run")
    r = subprocess.run([str(BINARY), "paper-case1"], capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 2 and "--run run id 'bad/run'" in r.stderr and "(or env PHALANX_RUN)" in r.stderr, r.stderr
    env["PHALANX_RUN"] = "ok"
    r = subprocess.run([str(BINARY), "paper-case1"], capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 2 and "agent 7: not a follower" in r.stderr, r.stderr


# ---- phalanx up --native's refusals (no binary needed) ------------------------------------------


def _up_in_process(monkeypatch, capsys, *args: str) -> tuple[int, list[str]]:
    from phalanx.cli import main as cli

    monkeypatch.chdir(ROOT)
    rc = cli.main(["up", "paper-case1", "--no-dashboard", *args])
    return rc, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def test_up_native_refuses_a_nonlinear_method(monkeypatch, capsys):
    rc, lines = _up_in_process(monkeypatch, capsys, "--native", "agents", "--method", "paper")
    assert rc == 2 and lines == [
        "phalanx: error: --native agents: method 'paper' is nonlinear (it has no per-tick law): its agents stay "
        "Python; drop --native"
    ], lines


def test_up_native_when_the_agent_is_not_built(monkeypatch, capsys):
    import phalanx.cli.up as up

    monkeypatch.setattr(up, "native_binary", lambda name: None)
    rc, lines = _up_in_process(monkeypatch, capsys, "--native", "agents")
    assert rc == 2 and lines == ["phalanx: error: --native: phalanx-agent is not built (scripts/setup.sh --native)"]
    rc, lines = _up_in_process(monkeypatch, capsys, "--native", "relays")
    assert rc == 2 and len(lines) == 1 and "--native must be 'agents'" in lines[0], lines


def test_the_binary_is_found_as_the_raw_chains_is(tmp_path, monkeypatch):
    exe = tmp_path / "release" / "phalanx-agent"
    exe.parent.mkdir()
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    monkeypatch.setenv("PHALANX_CARGO_TARGET_DIR", str(tmp_path))
    assert native_binary("phalanx-agent") == exe
    assert native_binary("phalanx-nothing") is None or native_binary("phalanx-nothing") != exe
