"""The ``worst-case`` attack (issue 20, item 3): the sine at the certificate's worst frequency for
the method in force, in the direction that attains the peak, so a user sees the worst the attack
class can do to their controller.

Acceptance: in simulation, the steady-state amplitude of the attacked agent's tracking error e_i
under ``worst-case`` with amplitude A reaches the certificate's H∞ · A within 5 %. It is measured
from the simulator's samples alone — a least-squares fit of e_i(t) at the attack's frequency over
whole periods after the transient (the loop's decay rate from the certificate) — against the
certificate's number from ``phalanx design``; the attacked agent alone is attacked. Then: nothing
else of the class does worse (other frequencies, the weakest direction), the steppers and the
adversary process inject the same thing, the run's dt decides the frequency, and an unstable loop
is one line naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from phalanx.core.attacks import AttackSchedule
from phalanx.core.design import design
from phalanx.core.errors import ScenarioError
from phalanx.core.frequency import attack_response, transfer_matrix
from phalanx.core.method import agent_systems
from phalanx.core.scenario import scenario_from_dict
from phalanx.core.simulate import simulate
from phalanx.core.wire import AdversaryCommand, AttackSpec

A = 0.1  # the attack's amplitude (the norm of its complex amplitude vector)


def attacked(d, attacks, **timing):
    """The design ``d`` with only these attacks (a design does not read the attacks: sweeps reuse it so)."""
    data = d.scenario.model_dump(mode="json")
    data["attacks"] = attacks
    data["timing"].update(timing)
    return dataclasses.replace(d, scenario=scenario_from_dict(data))


def steady_amplitude(t: np.ndarray, e: np.ndarray, f_hz: float, t_from: float) -> float:
    """‖ê‖ of e(t) ≈ Re(ê e^{j2πft}) (each output fitted by cos and sin at f, ê their complex
    amplitudes) over the whole periods in [t_from, t_end]; at f = 0 the norm of the mean."""
    if f_hz == 0.0:
        m = t >= t_from
        return float(np.linalg.norm(e[m].mean(axis=0)))
    period = 1.0 / f_hz
    n = int((t[-1] - t_from) // period)
    assert n >= 5, f"only {n} periods to measure over"
    m = t >= t[-1] - n * period - 1e-9
    w = 2 * math.pi * f_hz
    X = np.column_stack([np.cos(w * t[m]), np.sin(w * t[m])])
    coef, *_ = np.linalg.lstsq(X, e[m], rcond=None)  # (2, p): e_j ≈ a_j cos + b_j sin
    return float(np.sqrt(np.sum(coef**2)))


def _measure(d, method: str, agent: int, attack: dict, *, f_hz: float, decay: float) -> float:
    """e_i's steady amplitude under ``attack`` on agent i alone, after the transient: the attack's
    (the loop's decay rate: e^{-10} of itself) and the swarm's own (the leader estimate and the
    formation converge at ~0.17 /s on Case 1: 60 s), checked to be gone in the attack-free run."""
    settle = max(60.0, min(80.0, 10.0 / decay))
    period = 1.0 / f_hz if f_hz > 0 else 1.0
    T = settle + 6 * period
    r = simulate(attacked(d, [{"agent": agent, "signal": attack}]), method, duration_s=T)
    k = r.ids.index(agent)
    others = [j for j in range(len(r.ids)) if j != k]
    assert not np.any(r.attack_true[others]), "the attacked agent alone"
    got = steady_amplitude(r.times, r.tracking_error[k], f_hz, settle)
    nominal = simulate(attacked(d, []), method, duration_s=T)
    late = nominal.times >= settle
    assert np.linalg.norm(nominal.tracking_error[k][late], axis=1).max() < 1e-3 * max(got, A), "a transient is left"
    return got


@pytest.mark.parametrize("agent", [1, 4])
@pytest.mark.parametrize("method", ["resilient", "no-compensation", "standard"])
def test_worst_case_reaches_the_certificates_hinf(case1_design, method, agent, record_property):
    cert = case1_design.certificate["attack_response"][method][str(agent)]
    hinf, f = cert["hinf"], cert["worst_hz"]
    got = _measure(
        case1_design, method, agent, {"kind": "worst-case", "amplitude": A}, f_hz=f, decay=cert["decay_rate"]
    )
    ratio = got / (hinf * A)
    record_property("ratio_to_hinf", ratio)
    print(f"\n{method} agent {agent}: worst {f:.4f} Hz, H∞ {hinf:.4f}, steady ‖e‖/A {got / A:.4f} (ratio {ratio:.6f})")
    assert abs(ratio - 1.0) < 0.05, (method, agent, got / A, hinf)
    assert abs(ratio - 1.0) < 1e-3  # what it does: the fit's own error and the transient's remains


def _sine(direction: np.ndarray, f_hz: float) -> dict:
    """The sine signal A · Re(u e^{j2πfτ}) for a unit complex direction u (the sine kind's phases)."""
    u = np.asarray(direction, complex)
    return {
        "kind": "sine",
        "amplitude": (A * np.abs(u)).tolist(),
        "frequency_hz": f_hz,
        "phase": (np.angle(u) + math.pi / 2).tolist(),
    }


def test_nothing_else_in_the_class_does_worse(case1_design):
    """The same amplitude at half and twice the worst frequency, or at the worst frequency in the
    weakest direction (the bottom right singular vector), moves e_1 less — by σ(H(f)) · A, which
    checks the measurement against the transfer matrix too."""
    method, agent = "resilient", 1
    cert = case1_design.certificate["attack_response"][method][str(agent)]
    hinf, f, decay = cert["hinf"], cert["worst_hz"], cert["decay_rate"]
    sys_ = agent_systems(case1_design, method, [agent])[0]
    dt = case1_design.scenario.timing.dt
    H = transfer_matrix(sys_, method, dt, np.array([f, 0.5 * f, 2.0 * f]))
    _, s_worst, Vh = np.linalg.svd(H[0])
    weakest = _measure(case1_design, method, agent, _sine(Vh[-1].conj(), f), f_hz=f, decay=decay)
    assert weakest / A == pytest.approx(s_worst[-1], abs=1e-3)
    assert weakest < 0.01 * hinf * A  # here the internal model nearly cancels that direction
    for n, g in ((1, 0.5 * f), (2, 2.0 * f)):
        _, sv, Vh = np.linalg.svd(H[n])
        other = _measure(case1_design, method, agent, _sine(Vh[0].conj(), g), f_hz=g, decay=decay)
        assert other / A == pytest.approx(sv[0], rel=1e-3)
        assert other < 0.95 * hinf * A


@pytest.mark.parametrize("stepper", ("events", "blocks"))
def test_steppers_agree_under_worst_case(case1_design, stepper):
    """A linear exosystem generates it: the event-jumping steppers cover it and equal the ticks."""
    d = attacked(
        case1_design,
        [
            {"agent": 2, "signal": {"kind": "worst-case", "amplitude": 0.3}, "start_s": 0.5005, "stop_s": 3.2117},
            {"agent": 5, "signal": {"kind": "worst-case", "amplitude": 0.2}, "start_s": 0.0},
        ],
    )
    a = simulate(d, "no-compensation", duration_s=4.0, stepper="ticks")
    b = simulate(d, "no-compensation", duration_s=4.0, stepper=stepper)
    np.testing.assert_array_equal(a.attack_true, b.attack_true)
    scale = max(1.0, float(np.abs(a.y).max()))
    for name in ("E", "y", "tracking_error", "attack_est"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-10 * scale, err_msg=name)
    assert simulate(d, "no-compensation", duration_s=0.1).extra["stepper"] == "events"


def test_the_adversary_injects_what_simulate_does(case1_design):
    """The adversary's book prepares the attack as the simulator does (the design, the method in
    force, the run's dt) and injects the same y^a at every tick."""
    from adversary.logic import AttackBook

    d = attacked(case1_design, [{"agent": 3, "signal": {"kind": "worst-case", "amplitude": A}, "start_s": 0.25}])
    r = simulate(d, "standard", duration_s=3.0, sample_s=0.001)
    book = AttackBook(d.scenario, 2, method="standard", design=lambda: d)
    got = np.stack([book.value(3, float(t)) for t in r.times[::7]])
    np.testing.assert_allclose(got, r.attack_true[2, ::7], rtol=0, atol=1e-12)
    listed = book.listing(1.0)["attacks"][0]
    assert listed["signal"] == {"kind": "worst-case", "amplitude": A}
    cert = case1_design.certificate["attack_response"]["standard"]["3"]
    assert listed["resolved"]["frequency_hz"] == pytest.approx(cert["worst_hz"], rel=1e-12)
    assert listed["resolved"]["hinf"] == pytest.approx(cert["hinf"], rel=1e-12)
    assert np.linalg.norm(listed["resolved"]["amplitude"]) == pytest.approx(A)
    # started by command, on two agents: each gets its own worst direction
    spec = AttackSpec(agents=[1, 4], signal={"kind": "worst_case", "amplitude": 0.2})
    r2 = book.command(AdversaryCommand(op="start", attack=spec), 2.0)
    assert r2.ok, r2.error
    rows = {a["agent"]: a["resolved"] for a in book.listing(2.5)["attacks"] if a["source"] == "command"}
    want = case1_design.certificate["attack_response"]["standard"]
    assert rows[1]["frequency_hz"] == pytest.approx(want["1"]["worst_hz"], abs=1e-12)
    assert rows[4]["frequency_hz"] == pytest.approx(want["4"]["worst_hz"], rel=1e-9)


def test_the_runs_dt_decides_the_frequency(case1_design):
    """At another dt the worst frequency is that of the loop sampled at that dt."""
    dt = 0.02
    d = attacked(case1_design, [{"agent": 1, "signal": {"kind": "worst-case", "amplitude": A}}])
    sched = AttackSchedule.from_attacks(d.scenario.attacks, 2, dt=dt, method="resilient", design=d)
    resolved = sched.entries[0].component.describe()
    want = attack_response(agent_systems(d, "resilient", [1]), "resilient", dt)[0][1]
    at_1ms = case1_design.certificate["attack_response"]["resilient"]["1"]["worst_hz"]
    assert resolved["frequency_hz"] == want.worst_hz and resolved["hinf"] == want.hinf
    assert abs(want.worst_hz - at_1ms) > 1e-4  # dt matters


def test_an_unstable_loop_or_a_run_without_a_design_is_one_line(case1_design):
    d = attacked(case1_design, [{"agent": 2, "signal": {"kind": "worst-case", "amplitude": A}}])
    with pytest.raises(
        ScenarioError, match=r"^attacks\[0\]\.signal: a worst-case attack: the sampled loop of agent 2 "
    ):
        simulate(d, "paper", duration_s=0.1)
    with pytest.raises(ScenarioError, match=r"^attack\.signal: a worst-case attack needs the design"):
        AttackSchedule.from_attacks(d.scenario.attacks, 2, dt=0.001, method="resilient")


def test_phalanx_simulate_runs_a_worst_case_scenario(tmp_path):
    """From the command line, as a user writes it: one file, `phalanx simulate`, and `paper`
    (unstable at every dt on Case 1) refused in one line with exit code 2."""
    from procs import ROOT

    from phalanx.core.scenario import load_scenario

    data = load_scenario("paper-case1").model_dump(mode="json")
    data["attacks"] = [{"agent": 1, "signal": {"kind": "worst-case", "amplitude": A}}]
    f = tmp_path / "worst.json"
    f.write_text(json.dumps(data))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = tmp_path / "r.json"
    cmd = [sys.executable, "-m", "phalanx", "simulate", str(f), "--duration", "2", "--json", str(out), "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    ya = np.array(json.loads(out.read_text())["attack"]["1"]["true"])
    assert np.linalg.norm(ya, axis=1).max() == pytest.approx(A, rel=0.05)
    r = subprocess.run([*cmd[:5], "--method", "paper"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert (
        "attacks[0].signal: a worst-case attack: the sampled loop of agent 1 under method 'paper' is unstable"
        in r.stderr
    )


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_lockstep_under_worst_case_equals_simulate(tmp_path):
    """The adversary process prepares worst-case from the design `phalanx up` hands over and
    injects what the simulator does: lockstep == simulate."""
    from procs import ROOT

    from phalanx.core.scenario import load_scenario

    data = load_scenario("paper-case1").model_dump(mode="json")
    data["attacks"] = [{"agent": 4, "signal": {"kind": "worst-case", "amplitude": 0.5}, "start_s": 0.1}]
    f = tmp_path / "worst.json"
    f.write_text(json.dumps(data))
    out = tmp_path / "a.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}
    args = ["up", str(f), "--mode", "lockstep", "--duration", "0.5", "--method", "no-compensation"]
    args += ["--tick-timeout", "120"]  # a loaded machine is no silent process: wait for it
    args += ["--json", str(out), "--no-dashboard", "--quiet", "--run", f"wc{os.getpid()}"]
    r = subprocess.run([sys.executable, "-m", "phalanx", *args], capture_output=True, text=True, env=env, timeout=380)
    assert r.returncode == 0, r.stderr[-3000:]
    a = json.loads(out.read_text())
    sc = scenario_from_dict(data)
    b = simulate(design(sc), "no-compensation", duration_s=0.5, sample_s=0.01).to_json()
    assert a["times"] == b["times"]
    ya, yb = np.array(a["attack"]["4"]["true"], float), np.array(b["attack"]["4"]["true"], float)
    assert np.abs(yb).max() > 0.1
    np.testing.assert_allclose(ya, yb, rtol=0, atol=1e-9)
    for i in b["tracking_error"]:
        np.testing.assert_allclose(
            np.array(a["tracking_error"][i], float), np.array(b["tracking_error"][i], float), rtol=0, atol=1e-9
        )
