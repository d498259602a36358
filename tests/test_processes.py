"""The swarm as real processes over Zenoh (loopback, explicit endpoints, multicast off).

Timing is never asserted beyond generous timeouts; the numbers live in bench/.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import orjson
import pytest
from procs import ROOT, Harness

from phalanx.core import wire
from phalanx.shell.runtime import CATCH_UP_MAX

pytestmark = [pytest.mark.processes]

ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
# the realtime rate of the fault and garbage tests: what they test is not speed, so a rate a slow
# day sustains (auto picks ~20-30 Hz there, ~50 on a quiet day); counts below are in seconds × RT_HZ
RT_HZ = 25.0


def _phalanx(*args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phalanx", *args], capture_output=True, text=True, timeout=timeout, env=ENV, cwd=ROOT
    )


def _arr(v):
    return np.array([[math.nan if x is None else x for x in (r if isinstance(r, list) else [r])] for r in v], float)


@pytest.fixture
def harness_factory(tmp_path):
    made: list[Harness] = []

    def make(**kw) -> Harness:
        h = Harness(tmp_path, **kw)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


# --------------------------------------------------------------------------------------------
# Acceptance


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_lockstep_up_equals_simulate(tmp_path):
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario
    from phalanx.core.simulate import simulate

    out = tmp_path / "a.json"
    r = _phalanx(
        "up",
        "paper-case1",
        "--mode",
        "lockstep",
        "--duration",
        "2",
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        "eq" + str(os.getpid()),
        timeout=380,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    a = json.loads(out.read_text())
    assert a["run"]["exact"], a["run"]["missed_inputs"]  # every input of every tick (else a load problem)
    b = simulate(design(load_scenario("paper-case1")), duration_s=2.0, sample_s=0.01).to_json()
    assert a["times"] == b["times"] and a["topology"] == b["topology"]
    diffs = [np.max(np.abs(_arr(a[k]) - _arr(b[k]))) for k in ("E", "estimator_error")]
    diffs += [np.max(np.abs(_arr(a["tracking_error"][i]) - _arr(b["tracking_error"][i]))) for i in b["tracking_error"]]
    diffs += [np.max(np.abs(_arr(a["attack"][i]["true"]) - _arr(b["attack"][i]["true"]))) for i in b["attack"]]
    assert np.all(np.isfinite(diffs)), "a sample is missing"
    assert max(diffs) < 1e-9, diffs
    assert "phalanx up: per-process status" in r.stderr


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_lockstep_alarms_equal_simulate_with_sensor_noise_and_a_detector(tmp_path):
    """With sensor noise and a χ² detector (issue 20, item 5): the noise the agents' sensors add is
    the simulator's (drawn by tick), and the alarms the agents publish in their telemetry are the
    simulator's, tick by tick; the statistic at every sample and E(t) agree to round-off."""
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario, scenario_from_dict
    from phalanx.core.simulate import simulate

    data = load_scenario("paper-case1").model_dump(mode="json")
    data["sensor_noise"] = {"std": [0.05, 0.05], "seed": 11}
    data["detector"] = {"kind": "chi2", "params": {"false_alarm_rate": 0.02}, "start_s": 0.3}
    scen = tmp_path / "noisy.json"
    scen.write_text(json.dumps(data))
    out = tmp_path / "a.json"
    r = _phalanx(
        "up",
        str(scen),
        "--mode",
        "lockstep",
        "--duration",
        "1.5",
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        "det" + str(os.getpid()),
        timeout=380,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    a = json.loads(out.read_text())
    assert a["run"]["exact"], a["run"]["missed_inputs"]  # every input of every tick (else a load problem)
    b = simulate(design(scenario_from_dict(data)), duration_s=1.5, sample_s=0.01).to_json()
    da, db = a["detection"], b["detection"]
    assert sum(len(v) for v in db["alarm_ticks"].values()) > 50  # the attack from t = 0 and chance
    assert da["alarm_ticks"] == db["alarm_ticks"]
    assert da["summary"] == db["summary"] and da["threshold"] == pytest.approx(db["threshold"])
    for i in db["statistic"]:
        sa, sb = _arr(da["statistic"][i]), _arr(db["statistic"][i])
        assert np.array_equal(np.isnan(sa), np.isnan(sb))
        assert np.nanmax(np.abs(sa - sb) / np.maximum(1.0, np.abs(sb))) < 1e-9
    assert np.max(np.abs(_arr(a["E"]) - _arr(b["E"]))) < 1e-9


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.parametrize("method", ["paper", "no-compensation", "standard"])
def test_lockstep_equals_simulate_for_the_other_methods(tmp_path, method):
    """The processes step every method's law (the paper's nonlinear compensation included) as the
    simulator does; 0.3 s, relative to the values (the paper method grows at ~5 /s)."""
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario
    from phalanx.core.simulate import simulate

    out = tmp_path / "a.json"
    r = _phalanx(
        "up",
        "paper-case1",
        "--mode",
        "lockstep",
        "--duration",
        "0.3",
        "--method",
        method,
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        f"eq{method}{os.getpid()}",
        timeout=380,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    a = json.loads(out.read_text())
    assert a["run"]["exact"], a["run"]["missed_inputs"]  # every input of every tick (else a load problem)
    b = simulate(design(load_scenario("paper-case1")), method, duration_s=0.3, sample_s=0.01).to_json()
    assert a["method"] == b["method"] == method
    for k in ("E", "estimator_error"):
        x, y = _arr(a[k]), _arr(b[k])
        assert np.all(np.isfinite(x)), f"{k}: a sample is missing"
        assert np.max(np.abs(x - y) / np.maximum(1.0, np.abs(y))) < 1e-9, (k, np.max(np.abs(x - y)))


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_realtime_converges_at_the_rate_auto_picks_with_a_cpu_hog(tmp_path, cpu_hog):
    """Realtime (HIL) at the rate ``--rate auto`` picks on this machine today, with a CPU hog on one
    core: the run is valid (exit 0: no agent missed more than 5 % of its ticks) and E at 5, 10 and
    20 s is within 10 % of simulate's at that dt.

    This holds because a state is delivered in the slot it belongs to (agents and the leader send
    the state of tick k + 1 as soon as tick k is computed, netem delivers for slot k the newest
    state stamped <= k, an agent waits up to 0.8 dt for its inputs of tick k), and because the
    rate is the one the machine sustains now: 0.15 of the tick rate of a lockstep probe of the
    same swarm (at a fixed 200 Hz a slow day missed 92 % of the ticks and E(20) reached 1e53).
    """
    from phalanx.cli.conductor import auto_rate
    from phalanx.core.design import design
    from phalanx.core.scenario import load_scenario
    from phalanx.core.simulate import simulate

    out = tmp_path / "c.json"
    r = _phalanx(
        "up",
        "paper-case1",
        "--mode",
        "realtime",
        "--rate",
        "auto",
        "--duration",
        "20",
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        "rt" + str(os.getpid()),
        timeout=380,
    )
    a = json.loads(out.read_text())
    health = a["realtime"]
    rate = health["rate_hz"]
    print(f"--rate auto picked {rate:g} Hz (probe {health['auto']['probe_ticks_per_s']:.0f} ticks/s)")
    print("\n".join(line for line in r.stderr.splitlines() if "misses" in line or "auto" in line or "overrun" in line))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "sensor_to_controller p50" in r.stderr
    assert health["auto"]["rate_hz"] == rate == auto_rate(health["auto"]["probe_ticks_per_s"])
    assert not health["overrun"]
    b = simulate(
        design(load_scenario("paper-case1")), duration_s=20.0, dt=1 / rate, sample_s=a["times"][1] - a["times"][0]
    )
    times = np.array(a["times"], float)
    E_rt = np.array([np.nan if v is None else v for v in a["E"]], float)
    for t in (5.0, 10.0, 20.0):
        # the sample at t, or the nearest one before it a realtime run has (it ends at its last tick)
        have = np.flatnonzero(np.isfinite(E_rt) & (times <= t + 1e-9) & (times >= t - 0.05))
        assert have.size, f"no realtime sample near t = {t} s"
        i = have[-1]
        ref = float(b.E[int(np.argmin(np.abs(b.times - times[i])))])
        print(
            f"realtime {rate:g} Hz: E({times[i]:.2f}) = {E_rt[i]:.4g}, simulate {ref:.4g} (ratio {E_rt[i] / ref:.3f})"
        )
        assert abs(E_rt[i] / ref - 1) < 0.10, (t, E_rt[i], ref)


def _overload(tmp_path, *extra: str, duration: str = "8"):
    """`phalanx up` realtime at 1 kHz (far above what this machine sustains; a CPU hog runs)."""
    out = tmp_path / "o.json"
    r = _phalanx(
        "up",
        "paper-case1",
        "--mode",
        "realtime",
        "--rate",
        "1000",
        "--duration",
        duration,
        "--json",
        str(out),
        "--no-dashboard",
        "--quiet",
        "--run",
        "ov" + str(os.getpid()),
        *extra,
        timeout=380,
    )
    print("\n".join(line for line in r.stderr.splitlines() if "misses" in line or "overrun" in line))
    return r, json.loads(out.read_text())


OVERRUN_LINE = (
    r"overrun: \S+ missed \d+ % of its deadlines in the last 0.5 s: this machine kept about \d+ of its "
    r"1000 ticks/s on time"
)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_overload_is_flagged_and_its_inputs_stay_fresh_with_a_cpu_hog(tmp_path, cpu_hog):
    """Far above what the machine sustains (1 kHz, a CPU hog on one core), the run says it is not
    valid: exit code 3, ``overrun`` in the --json, a line naming a process and the rate this
    machine sustains; and newest wins: the inputs the agents use stay fresh (with FIFO inputs a
    backlog grew to seconds).

    What an overloaded run does *not* promise is a bounded E(t): Case 1's plants are open-loop
    unstable and an agent that is ~50 periods behind acts on stale inputs. E is asserted bounded
    only where the sampled loop must hold it: the y^c the agents acted on no older than the loop's
    input-delay margin at this dt (:func:`phalanx.core.sampled.input_delay_margin`) and than the
    agents' own staleness limit (older, they predict only: open loop), the deliveries within the
    network's margin. Otherwise a diverging run must be the one the flags call invalid.
    """
    from phalanx.core.design import design
    from phalanx.core.policy import PolicyConfig
    from phalanx.core.sampled import input_delay_margin
    from phalanx.core.scenario import load_scenario

    r, a = _overload(tmp_path)
    assert r.returncode == 3, r.stderr[-3000:]
    assert re.search(OVERRUN_LINE, r.stderr)
    health = a["realtime"]
    assert health["overrun"] and health["invalid"]
    assert health["first_overrun"] is not None and health["stopped"] is None  # --on-overrun continue
    ages, nets = [], []
    for i in range(1, 7):
        row = health["processes"][f"agent/{i}"]
        assert row["superseded"] > 0  # a backlog was read newest-first
        # the age of the y^c the controller acts on is reported, not judged: under this overload it
        # is the whole chain's lag (the agent's own, up to its catch-up window of CATCH_UP_MAX ticks,
        # plus the adversary's relay), which depends on the machine: p50 15 ms on a fast day, 565 ms
        # on a slow one, 1185 ms on the slow one with a second hog. Newest-wins is what is asserted
        # (superseded > 0 above: a backlog was read newest-first, never worked through).
        print(f"agent/{i}: y^c age p50 {row['input_age_ms']['p50']:.0f} ms (catch-up window {CATCH_UP_MAX} ticks)")
        ages.append(row["input_age_ms"]["p99"])
        nets.append(row["neighbour_ms"]["p99"])
    E = np.array([np.nan if v is None else v for v in a["E"]], float)
    bounded = bool(np.all(np.isfinite(E)) and np.nanmax(E) < 100 * E[0])
    dt = 1e-3
    m_y, m_net = math.ceil(max(ages) * 1e-3 / dt), math.ceil(max(nets) * 1e-3 / dt)
    stale = PolicyConfig(dt).stale
    must_hold = m_y <= stale
    if must_hold:
        margin = input_delay_margin(design(load_scenario("paper-case1")), "resilient", dt, max_ticks=max(m_y, m_net))
        must_hold = m_y <= margin["measurement"] and m_net <= margin["network"]
    print(
        f"overload: y^c age p99 {m_y} ticks (staleness limit {stale}), deliveries {m_net} ticks; "
        f"E bounded: {bounded} (E(0) {E[0]:.3g}, max {np.nanmax(E):.3g}); within the margins: {must_hold}"
    )
    if must_hold:
        assert bounded, (E[0], np.nanmax(E))
    # and when not: the run above is flagged invalid (asserted), whatever E did


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_on_overrun_stop_ends_the_run_at_the_first_overrun(tmp_path, cpu_hog):
    """``--on-overrun stop``: the first overrun alarm stops the whole run within a second of run
    time, exit code 3, and the --json says why (which process, when it overran, when it stopped);
    no telemetry past the stop is taken as a result."""
    r, a = _overload(tmp_path, "--on-overrun", "stop", duration="30")
    assert r.returncode == 3, r.stderr[-3000:]
    assert re.search(OVERRUN_LINE, r.stderr)
    assert "--on-overrun stop: stopping the run" in r.stderr
    health = a["realtime"]
    stopped = health["stopped"]
    assert health["invalid"] and health["on_overrun"] == "stop" and a["run"]["exit_code"] == 3
    assert stopped["reason"] == "overrun" and stopped["process"] == health["first_overrun"]["process"]
    # within 1 s of the alarm, in the run's own time (its epoch); the alarm itself sounds in its
    # first second after the one-second warm-up
    assert 0.0 <= stopped["stopped_at_s"] - stopped["t_s"] < 1.0, stopped
    assert stopped["t_s"] < 5.0, stopped
    times = [t for t, e in zip(a["times"], a["E"], strict=True) if e is not None]
    assert times and max(times) < stopped["stopped_at_s"] + 1.0, (max(times), stopped)


# --------------------------------------------------------------------------------------------
# Faults (realtime)


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_realtime_faults_kill_and_restart_each_role(harness_factory):
    h = harness_factory(mode="realtime", rate=RT_HZ)
    sec = int(RT_HZ)  # ticks per second of run time
    h.start_swarm()
    names = [f"agent/{i}" for i in range(1, 7)] + ["leader/0", "netem/0", "adversary/0"]
    h.wait_alive(names)
    h.begin_realtime()
    h.wait_until(
        lambda: all((m := h.latest(i)) is not None and m.topology for i in range(1, 7)), 60, "telemetry with deliveries"
    )

    # --- an agent dies: the others keep running, its links are down; restarted it rejoins
    h.kill("agent/3")
    t4 = h.latest(4).tick
    drop0 = h.topology[-1].dropped.get("3->4", 0)
    h.wait_until(lambda: h.latest(4).tick > t4 + 4 * sec, 60, "agent 4 keeps ticking without agent 3")
    h.wait_until(lambda: h.topology[-1].dropped.get("3->4", 0) > drop0 + 20, 60, "3->4 counted as dropped")
    n3 = len(h.telemetry[3])
    h.start("agent", 3)
    h.wait_until(lambda: len(h.telemetry[3]) > n3 + 2 * sec, 120, "agent 3 back")
    first = h.telemetry[3][n3 + 5]
    h.wait_until(lambda: h.latest(3).tick > first.tick + 5 * sec, 60, "agent 3 runs 5 s")
    # its leader estimate reconverges: ζ_3 against x_0 at the same tick, from the leader's
    # exact solution
    import scipy.linalg as sla

    from phalanx.core.scenario import load_scenario

    sc = load_scenario("paper-case1")
    A0 = np.array(sc.leader_dynamics.A0)
    x00 = np.array(sc.leaders[0].x0)

    def zerr(m):
        return float(np.linalg.norm(np.array(m.zeta) - sla.expm(A0 * m.t) @ x00))

    def others_at(tick):
        return [m for i in (1, 2, 4, 5, 6) for m in h.telemetry[i][-3000:] if m.tick == tick]

    def gap(m):
        # how far agent 3's estimate is from the rest of the swarm's at the same tick
        others = others_at(m.tick)
        assert len(others) >= 3, f"too few telemetry messages of the other agents at tick {m.tick}"
        return float(np.linalg.norm(np.array(m.zeta) - np.median([o.zeta for o in others], axis=0)))

    now = h.latest(3)
    while not others_at(now.tick):
        now = next(m for m in reversed(h.telemetry[3]) if m.tick < now.tick)
    print(
        f"agent 3 restarted: ζ error {zerr(first):.3g} -> {zerr(now):.3g} "
        f"(others' median {np.median([zerr(o) for o in others_at(first.tick)]):.3g} -> "
        f"{np.median([zerr(o) for o in others_at(now.tick)]):.3g}); gap to the others {gap(first):.3g} -> {gap(now):.3g}"
    )
    # it rejoined: 5 s on, its estimate is as good as the swarm's that never stopped (the swarm's
    # own error is not monotone over a few seconds — the printed K0 gives ~0.1 /s — so "it
    # shrank by half" is no test of the rejoin; being with the others is)
    swarm_now = float(np.median([zerr(o) for o in others_at(now.tick)]))
    assert zerr(now) < 1.5 * swarm_now + 0.05, (zerr(now), swarm_now)

    # --- netem dies: agents coast on their open-loop estimates; restarted, deliveries resume
    h.kill("netem")
    h.wait_until(lambda: all(h.latest(i).topology == "" for i in range(1, 7)), 60, "agents coasting (no deliveries)")
    t1 = h.latest(1).tick
    h.wait_until(lambda: h.latest(1).tick > t1 + 4 * sec, 60, "agents keep ticking without netem")
    h.start("netem")
    h.wait_until(lambda: all(h.latest(i).topology != "" for i in range(1, 7)), 120, "deliveries again")

    # --- the adversary dies: the swarm does not stall; fallback to the raw sensor is visible
    h.kill("adversary")
    h.wait_until(lambda: all(h.latest(i).fallback for i in range(1, 7)), 60, "fallback in telemetry")
    t1 = h.latest(1).tick
    h.wait_until(lambda: h.latest(1).tick > t1 + 4 * sec, 60, "agents keep ticking without the adversary")
    h.start("adversary")
    h.wait_until(lambda: not any(h.latest(i).fallback for i in range(1, 7)), 120, "y^c again")

    # --- every process exits 0 on SIGTERM within 2 s, leaving nothing behind
    res = h.terminate_all()
    for name, (rc, secs) in res.items():
        assert rc == 0, (name, rc, h.log(name)[-1500:])
        # bounded (a hang is forever): ~2 s on a quiet machine; the bound allows a slow day's 2.5x
        assert secs < 5.0, (name, secs)


# --------------------------------------------------------------------------------------------
# Lockstep: a dead process does not deadlock the swarm


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_lockstep_survives_a_dead_agent_and_takes_it_back(harness_factory):
    h = harness_factory(mode="lockstep", extra=["--tick-timeout", "2"])
    h.start_swarm()
    h.wait_alive([f"agent/{i}" for i in range(1, 7)] + ["leader/0", "netem/0", "adversary/0"])
    h.wait_until(lambda: h.topology and h.topology[-1].tick > 200, 120, "lockstep ticking")
    h.kill("agent/3")
    k = h.topology[-1].tick
    h.wait_until(lambda: h.topology[-1].tick > k + 300, 60, "ticks go on without agent 3")
    last = h.topology[-1]
    assert last.dropped.get("3->4", 0) > 250 and last.dropped.get("3->5", 0) > 250
    assert h.latest(4).tick > k + 250
    # restarted with the same id, it joins the running swarm at netem's tick (from the deliveries
    # it hears) and the lockstep waits for it again: its links deliver, its telemetry resumes
    n3 = len(h.telemetry[3])
    h.start("agent", 3)
    h.wait_until(lambda: len(h.telemetry[3]) > n3 + 20, 120, "agent 3 back in the lockstep")
    joined = h.telemetry[3][n3]
    assert joined.tick > k + 300, (joined.tick, k)
    d0 = h.topology[-1].delivered.get("3->4", 0)
    t0 = h.topology[-1].tick
    h.wait_until(lambda: h.topology[-1].tick > t0 + 200, 60, "ticks go on with agent 3")
    got = h.topology[-1].delivered.get("3->4", 0) - d0
    # 3->4 is an edge of some of the schedule's topologies: delivered on every tick it is active
    assert got > 0, "agent 3's links do not deliver after its restart"
    assert all(h.latest(i).tick > t0 + 150 for i in (1, 2, 3, 4, 5, 6))


# --------------------------------------------------------------------------------------------
# Garbage on every key


GARBAGE = [
    os.urandom(200),
    b"\xff\xfe\x00garbage",
    b"[1, 2, 3]",
    b'{"kind": "sensor"}',
    b'{"kind": "measured", "agent": 1, "tick": 5, "t": 0.1, "yc": [NaN, 1.0]}',
    b'{"kind": "measured", "agent": 1, "tick": 5, "t": 0.1, "yc": [1e999, 1.0]}',
    b'{"kind": "estimate", "agent": 99, "tick": 5, "t": 0.1, "zeta": [1.0, 2.0]}',
    b'{"kind": "estimate", "agent": 2, "tick": 5, "t": 0.1, "zeta": [1.0, 2.0, 3.0]}',
    orjson.dumps({"kind": "sensor", "agent": 1, "tick": 1, "t": 0.0, "y": [0.0] * 20000}),
    b"{" * 100000,
]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_garbage_on_every_key_is_dropped_and_counted(harness_factory):
    h = harness_factory(mode="realtime", rate=RT_HZ)
    sec = int(RT_HZ)
    h.start_swarm()
    names = [f"agent/{i}" for i in range(1, 7)] + ["leader/0", "netem/0", "adversary/0"]
    h.wait_alive(names)
    h.begin_realtime()
    h.wait_until(lambda: all(h.latest(i) is not None for i in range(1, 7)), 60, "telemetry")
    s = h.session
    run = h.run
    keys = []
    for i in range(1, 7):
        keys += [
            wire.sensor_key(run, i),
            wire.measured_key(run, i),
            wire.estimate_key(run, i),
            wire.delivery_key(run, i),
        ]
    keys += [wire.leader_key(run, 0), wire.topology_key(run), wire.key(run, "sensor", 99)]
    t_burst = time.monotonic()
    for _ in range(20):
        for key in keys:
            for g in GARBAGE:
                s.put(key, g)
        time.sleep(0.05)
    burst_s = time.monotonic() - t_burst  # ~1 s on a quiet machine, longer on a slow one
    # wrong ids on the right keys, valid otherwise
    s.put(wire.measured_key(run, 2), wire.encode(wire.MeasuredMsg(agent=5, tick=1, t=0.0, yc=[0.0, 0.0])))
    s.put(
        wire.delivery_key(run, 2),
        wire.encode(
            wire.DeliveryMsg(
                agent=2, tick=1, t=0.0, topology="G1", inputs=[wire.LinkInput(src=77, weight=1.0, state=[0.0, 0.0])]
            )
        ),
    )
    # a valid state stamped far in the future: netem holds states for the slot of their stamp, so
    # kept, it would shadow every later state of agent 3 (its links would die after the hold)
    s.put(
        wire.estimate_key(run, 3), wire.encode(wire.EstimateMsg(agent=3, tick=10**7, t=10**7 * 0.01, zeta=[0.0, 0.0]))
    )
    s.put(wire.estimate_key(run, 3), wire.encode(wire.EstimateMsg(agent=3, tick=5, t=1e6, zeta=[0.0, 0.0])))
    # and for the adversary's clock (it starts attacks "now" = the newest sensor time)
    s.put(wire.sensor_key(run, 4), wire.encode(wire.SensorMsg(agent=4, tick=10**7, t=10**5, y=[0.0, 0.0])))
    # the same for an agent's own inputs: a y^c and a delivery from the far future
    s.put(wire.measured_key(run, 2), wire.encode(wire.MeasuredMsg(agent=2, tick=10**7, t=10**5, yc=[0.0, 0.0])))
    s.put(
        wire.delivery_key(run, 2), wire.encode(wire.DeliveryMsg(agent=2, tick=10**7, t=10**5, topology="G1", inputs=[]))
    )
    stale0 = h.latest(2).counters.get("stale_measurement_ticks", 0)
    t0 = {i: h.latest(i).tick for i in range(1, 7)}
    h.wait_until(lambda: all(h.latest(i).tick > t0[i] + 8 * sec for i in range(1, 7)), 60, "the swarm goes on")
    # agent 2 still uses its measurements (not "stale" on every tick since)
    assert h.latest(2).counters.get("stale_measurement_ticks", 0) - stale0 < 2 * sec
    # an attack started now takes effect now, not at the far-future time
    cmd = wire.AdversaryCommand(
        op="start", attack=wire.AttackSpec(agents=[1], signal={"kind": "bias", "value": [0.5, 0.5]})
    )
    replies = list(s.get(wire.control_key(run, "adversary"), payload=wire.encode(cmd), timeout=10.0))
    reply = wire.CommandReply.model_validate_json(replies[0].ok.payload.to_bytes())
    assert reply.ok, reply.error
    assert reply.data["now_s"] < 1000.0, reply.data["now_s"]
    # agent 3's links still deliver (3->4 is active in G1 and G2, most of the schedule)
    # (waited for in deliveries, not in slots: a loaded netem skips slots it is late for)
    d34 = h.topology[-1].delivered.get("3->4", 0)
    h.wait_until(
        lambda: h.topology[-1].delivered.get("3->4", 0) > d34 + 50,
        60,
        "3->4 delivering (a future-stamped state would have shadowed agent 3's)",
    )
    for n, p in h.procs.items():
        assert p.poll() is None, (n, h.log(n)[-2000:])
    h.wait_until(
        lambda: all(h.latest(i).counters.get("dropped_bad", 0) > 0 for i in range(1, 7)), 60, "agents count drops"
    )
    h.wait_until(
        lambda: h.status.get("netem/0") and h.status["netem/0"].counters.get("dropped_bad", 0) > 0, 60, "netem counts"
    )
    h.wait_until(
        lambda: h.status.get("adversary/0") and h.status["adversary/0"].counters.get("dropped_bad", 0) > 0,
        60,
        "adversary counts",
    )
    h.wait_until(lambda: h.status.get("leader/0") and h.status["leader/0"].counters is not None, 60, "leader status")
    # logged at most once per second per key: the bursts took burst_s, and the garbage in the agent's
    # queue may be read up to a few seconds later: the first line, one a second, and slack
    log2 = h.log("agent/2")
    per_key = log2.count(f"dropped a message on {wire.measured_key(run, 2)}")
    assert 1 <= per_key <= math.ceil(burst_s) + 3, (per_key, burst_s)
    assert "Traceback" not in log2
    res = h.terminate_all()
    assert all(rc == 0 for rc, _ in res.values()), {n: (rc, h.log(n)[-800:]) for n, (rc, _) in res.items() if rc}


# --------------------------------------------------------------------------------------------
# Control queryables and bad input


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_control_commands_over_zenoh(harness_factory):
    h = harness_factory(mode="realtime", rate=RT_HZ)
    h.start("netem")
    h.start("adversary")
    h.wait_alive(["netem/0", "adversary/0"])

    def ask(role, cmd):
        replies = list(h.session.get(wire.control_key(h.run, role), payload=wire.encode(cmd), timeout=10.0))
        assert len(replies) == 1
        return wire.CommandReply.model_validate_json(replies[0].ok.payload.to_bytes())

    r = ask("netem", wire.NetemCommand(op="topology", name="G3"))
    assert r.ok and r.data["forced"] == "G3"
    r = ask("netem", wire.NetemCommand(op="topology", name="nope"))
    assert not r.ok and "unknown topology 'nope'" in r.error
    r = ask("netem", wire.NetemCommand(op="loss", edges="all", p=0.2, model="gilbert", p_good_bad=0.1, p_bad_good=0.5))
    assert r.ok and r.data["default_link"]["model"] == "gilbert"
    assert ask("netem", wire.NetemCommand(op="heal")).ok
    r = ask(
        "adversary",
        wire.AdversaryCommand(
            op="start", attack=wire.AttackSpec(agents=[2], signal={"kind": "bias", "value": [1, 2]}, duration_s=1.0)
        ),
    )
    assert r.ok and r.data["ids"] == ["a1"]
    r = ask(
        "adversary",
        wire.AdversaryCommand(op="start", attack=wire.AttackSpec(agents=[2], signal={"kind": "ramp", "slope": [1]})),
    )
    assert not r.ok and "slope: expected length 2" in r.error
    r = ask("adversary", wire.AdversaryCommand(op="list"))
    assert r.ok and {a["id"] for a in r.data["attacks"]} >= {"a1", "scenario-0"}
    # a malformed command gets a reply with the reason, not a crash
    replies = list(h.session.get(wire.control_key(h.run, "adversary"), payload=b'{"op": "explode"}', timeout=10.0))
    bad = wire.CommandReply.model_validate_json(replies[0].ok.payload.to_bytes())
    assert not bad.ok and "op" in bad.error


@pytest.mark.timeout(120)
def test_unknown_agent_id_is_one_line_exit_2():
    r = subprocess.run(
        [sys.executable, "-m", "agents", "paper-case1", "--id", "9", "--connect", "tcp/127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=110,
        env=ENV,
        cwd=ROOT,
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "phalanx: error: agent 9: not a follower of scenario 'paper-case1' (followers: 1, 2, 3, 4, 5, 6)"
    ]


@pytest.mark.timeout(400)
def test_a_large_swarm_runs_as_a_router_star_and_still_equals_simulate(tmp_path):
    """--layout auto: 20 agents (25 processes) run as a star, up a Zenoh router and every child its
    client (a peer mesh's keep-alives grow as the square of the processes); the numbers are the
    simulator's all the same."""
    from phalanx.core.design import design
    from phalanx.core.generate import random_scenario
    from phalanx.core.simulate import simulate

    sc = random_scenario(20, seed=3)
    f = tmp_path / "swarm20.json"
    f.write_text(json.dumps(sc.model_dump(mode="json")))
    out = tmp_path / "a.json"
    r = _phalanx(
        "up", str(f), "--mode", "lockstep", "--duration", "0.3", "--json", str(out), "--no-dashboard", "--quiet",
        "--run", "star" + str(os.getpid()), timeout=380,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "a router star" in r.stderr, r.stderr[-2000:]
    a = json.loads(out.read_text())
    assert a["run"]["exact"], a["run"]["missed_inputs"]  # every input of every tick (else a load problem)
    b = simulate(design(sc), duration_s=0.3, sample_s=0.01).to_json()
    assert a["times"] == b["times"]
    diffs = [np.max(np.abs(_arr(a["tracking_error"][i]) - _arr(b["tracking_error"][i]))) for i in b["tracking_error"]]
    assert len(diffs) == 20 and np.all(np.isfinite(diffs)), "a sample is missing"
    assert max(diffs) < 1e-9 * max(1.0, float(np.max(np.abs(_arr(b["E"]))))), diffs


@pytest.mark.timeout(120)
def test_up_bad_input_is_one_line_exit_2():
    r = _phalanx("up", "no-such-preset", "--no-dashboard", timeout=110)
    assert (
        r.returncode == 2 and r.stderr.count("\n") == 1 and "phalanx: error: no-such-preset: unknown preset" in r.stderr
    )
    r = _phalanx("up", "paper-case1", "--rate", "-5", "--no-dashboard", timeout=110)
    assert r.returncode == 2 and "--rate must be a positive number" in r.stderr
    r = _phalanx("up", "paper-case1", "--layout", "star", "--connect", "tcp/127.0.0.1:9", "--no-dashboard", timeout=110)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--layout star: only for the embedded swarm" in r.stderr
    r = _phalanx("leader", "paper-case1", "--id", "3", timeout=110)
    assert r.returncode == 2 and "leader 3: not a leader" in r.stderr


@pytest.mark.timeout(120)
def test_sigterm_during_startup_exits_0_fast():
    p = subprocess.Popen(
        [sys.executable, "-m", "agents", "paper-case1", "--id", "1", "--connect", "tcp/127.0.0.1:9"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=ENV,
        cwd=ROOT,
    )
    time.sleep(1.0)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    rc = p.wait(30)
    assert rc == 0
    assert time.monotonic() - t0 < 10.0  # bounded (a hang is forever), with a slow day's margin
