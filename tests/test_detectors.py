"""Sensor noise and residual detectors (issue 20, item 5): the noise is the same wherever it is drawn,
the χ² detector's false-alarm rate is the configured one, a ramp of the paper's slope is detected,
a run without noise is what it was, and an agent's own logic alarms on the simulator's ticks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.core.design import design
from phalanx.core.detection import Detection, DetectorBank, innovation_covariance, stationary_covariance
from phalanx.core.dynamics import LeaderExosystem, Swarm
from phalanx.core.noise import SensorNoise
from phalanx.core.scenario import load_scenario, scenario_from_dict
from phalanx.core.schedule import build_schedule
from phalanx.core.simulate import simulate

STD = 0.05


def noisy(
    base: str = "paper-case1",
    *,
    detector: dict | None = None,
    attacks_from: float | None = None,
    no_attacks: bool = False,
    **timing,
):
    """A preset with sensor noise of STD on every output and (optionally) a detector."""
    data = load_scenario(base).model_dump(mode="json")
    data["sensor_noise"] = {"std": [STD, STD]}
    if detector is not None:
        data["detector"] = detector
    if no_attacks:
        data["attacks"] = []
    if attacks_from is not None:
        for a in data["attacks"]:
            a["start_s"] = attacks_from
    data["timing"].update(timing)
    return scenario_from_dict(data)


@pytest.fixture(scope="module")
def case1_design():
    return design(load_scenario("paper-case1"))


def with_scenario(d, sc):
    import dataclasses

    return dataclasses.replace(d, scenario=sc)


# ---- the noise ------------------------------------------------------------------------------


def test_the_noise_is_the_same_drawn_for_a_run_or_for_one_tick():
    sc = noisy()
    noise = SensorNoise.of(sc)
    ticks = np.arange(5000)
    for i in sc.follower_ids:
        whole = noise.draw(i, ticks)
        assert whole.shape == (5000, 2)
        assert all(np.array_equal(noise.at(i, k), whole[k]) for k in range(0, 5000, 7))
        assert np.std(whole, axis=0) == pytest.approx([STD, STD], rel=0.05)
    # one stream per follower: no two share numbers
    assert abs(np.corrcoef(noise.draw(1, ticks)[:, 0], noise.draw(2, ticks)[:, 0])[0, 1]) < 0.05


def test_a_full_covariance_and_per_agent_levels():
    data = load_scenario("paper-case1").model_dump(mode="json")
    R = [[0.04, 0.01], [0.01, 0.02]]
    data["sensor_noise"] = {"R": R, "seed": 3, "agents": {"2": {"std": [0.5, 0.0]}}}
    sc = scenario_from_dict(data)
    noise = SensorNoise.of(sc)
    v = noise.draw(1, np.arange(100000))
    assert np.cov(v.T) == pytest.approx(np.array(R), abs=1e-3)
    v2 = noise.draw(2, np.arange(20000))
    assert np.all(v2[:, 1] == 0.0) and np.std(v2[:, 0]) == pytest.approx(0.5, rel=0.03)
    assert noise.seed == 3 and SensorNoise.of(load_scenario("paper-case1")) is None


def test_the_simulator_adds_the_noise_the_agents_sensor_reads(case1_design):
    """The agent's sensor message at tick k is y_i(t_k) + v_ik, the simulator's y^c − y^a."""
    from agents.logic import AgentLogic

    sc = noisy(no_attacks=True)
    d = with_scenario(case1_design, sc)
    noise = SensorNoise.of(sc)
    agent = AgentLogic(sc, d, "resilient", sc.timing.dt, 3)
    y0 = agent.swarm.output(agent.z)[0]
    assert np.array_equal(agent.sensed(0), y0 + noise.at(3, 0))
    assert np.array_equal(agent.output(), agent.sensed(0))


# ---- noise off: today's results ---------------------------------------------------------------


def test_without_noise_nothing_changes_and_the_jumping_steppers_still_run(case1_design):
    plain = simulate(case1_design, duration_s=2.0)
    assert plain.extra["stepper"] == "events" and plain.detection is None
    assert "detection" not in plain.to_json()
    unset = scenario_from_dict({**load_scenario("paper-case1").model_dump(mode="json"), "sensor_noise": None})
    same = simulate(with_scenario(case1_design, unset), duration_s=2.0)
    assert np.array_equal(same.E, plain.E)
    sc = noisy()
    r = simulate(with_scenario(case1_design, sc), duration_s=2.0)
    assert r.extra["stepper"] == "ticks"
    assert not np.array_equal(r.E, plain.E) and np.max(np.abs(r.E - plain.E)) < 0.2
    with pytest.raises(ValueError, match="stepper 'events' is not available here: sensor noise is drawn per tick"):
        simulate(with_scenario(case1_design, sc), duration_s=0.1, stepper="events")


# ---- the innovation covariance ----------------------------------------------------------------


def test_stationary_covariance_solves_the_lyapunov_equation():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 5))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(5, 2))
    Q = B @ B.T
    P = stationary_covariance(A, Q)
    assert P is not None and np.allclose(P, A @ P @ A.T + Q, atol=1e-12)
    assert stationary_covariance(1.01 * np.eye(2), np.eye(2)) is None
    # a marginal mode the noise never reaches does not matter
    A2 = np.block([[A, np.zeros((5, 1))], [np.zeros((1, 5)), np.ones((1, 1))]])
    P2 = stationary_covariance(A2, np.block([[Q, np.zeros((5, 1))], [np.zeros((1, 6))]]))
    assert P2 is not None and np.allclose(P2[:5, :5], P) and np.all(P2[5] == 0)


@pytest.mark.parametrize("method", ["resilient", "standard", "no-compensation"])
def test_the_normalised_innovation_is_chi2_at_a_coarse_tick(method):
    """At dt = 20 ms the observer's own correction within a tick shows (Σ differs from R by a few
    to tens of %): normalised by the loop's Σ (a discrete Lyapunov equation) the statistic has the
    χ²_2 mean 2 and the configured false-alarm rate; normalised by R alone it has neither. From a
    settled start (x̂(0) = x(0)), armed after 20 s, over 6 × 21 000 samples."""
    dt = 0.02
    data = noisy(no_attacks=True, dt=dt, sample_s=dt).model_dump(mode="json")
    for f in data["followers"]:
        f["xhat0"] = f["x0"]
    runs = {}
    for how, cov in (("loop", None), ("noise", [[STD**2, 0.0], [0.0, STD**2]])):
        det = {"kind": "chi2", "params": {"false_alarm_rate": 0.05}, "start_s": 20.0, "covariance": cov}
        sc = scenario_from_dict({**data, "detector": det})
        runs[how] = simulate(design(sc, dt=dt), method, duration_s=440.0).detection
    swarm = Swarm(design(scenario_from_dict(data), dt=dt), method, dt=dt)
    spread = max(
        np.max(np.abs(innovation_covariance(swarm, g, np.eye(2) * STD**2) / STD**2 - np.eye(2)))
        for g in range(len(swarm.ids))
    )
    assert spread > 0.02, "at this dt Σ should differ visibly from R"
    loop, raw = runs["loop"], runs["noise"]
    stat = loop.statistic[:, int(20.0 / dt) + 1 :]
    assert stat.size >= 1e5
    assert np.nanmean(stat) == pytest.approx(2.0, rel=0.02)
    assert loop.metrics()["false_alarm_rate"] == pytest.approx(0.05, rel=0.1)
    assert np.nanmean(raw.statistic[:, int(20.0 / dt) + 1 :]) > 2.0 * (1 + spread / 4)
    assert raw.metrics()["false_alarm_rate"] > loop.metrics()["false_alarm_rate"]


# ---- acceptance: the false-alarm rate --------------------------------------------------------


@pytest.mark.parametrize("method", ["resilient", "standard"])
def test_chi2_false_alarm_rate_is_the_configured_one(case1_design, method):
    """Noise on, no attack, χ² at α = 0.01, armed after the initial transient (5 s): over
    6 followers × 20 s at 1 kHz (120 000 samples) the measured rate is within 20 % of α."""
    sc = noisy(detector={"kind": "chi2", "params": {"false_alarm_rate": 0.01}, "start_s": 5.0}, no_attacks=True)
    r = simulate(with_scenario(case1_design, sc), method, duration_s=25.0)
    m = r.detection.metrics()
    samples = sum(a["quiet_ticks"] for a in r.detection.per_agent().values())
    assert samples >= 1e5
    assert m["detected"] is None and m["false_alarms"] == m["alarms"]
    assert m["false_alarm_rate"] == pytest.approx(0.01, rel=0.2)


# ---- acceptance: a ramp of the paper's slope ---------------------------------------------------


@pytest.fixture(scope="module")
def ramp_runs(case1_design):
    """The paper's ramps (0.1 i t, 0.2 i t on agent i) from t = 10 s on a swarm that has settled,
    χ² at α = 1e-3 armed from 5 s."""
    sc = noisy(detector={"kind": "chi2", "params": {"false_alarm_rate": 1e-3}, "start_s": 5.0}, attacks_from=10.0)
    d = with_scenario(case1_design, sc)
    return {m: simulate(d, m, duration_s=30.0) for m in ("resilient", "standard")}


def test_a_ramp_of_the_papers_slope_is_detected(ramp_runs):
    """Detected, with the time it took, under both methods: in the first few hundred ms the
    innovation is the attack itself (the observer has not reacted yet), whatever the method."""
    for method, r in ramp_runs.items():
        m = r.detection.metrics()
        assert m["detected"], method
        assert 0.0 < m["first_alarm_delay_s"] <= m["time_to_detect_s"] < 1.0, (method, m)
        per = r.detection.per_agent()
        steep = [per[i]["time_to_detect_s"] for i in (4, 5, 6)]
        assert all(t is not None and t < 1.0 for t in steep), (method, per)
    per = ramp_runs["standard"].detection.per_agent()
    assert all(a["time_to_detect_s"] is not None for a in per.values()), per


def test_the_resilient_estimator_absorbs_the_ramp_and_the_standard_observer_does_not(ramp_runs):
    """The internal model moves the ramp into ŷ^a: the innovation shows only its onset (a burst
    of alarms, then the false-alarm rate again) and the formation converges; the standard
    observer's innovation carries the ramp for good, and its formation error grows."""
    res, std = (ramp_runs[m] for m in ("resilient", "standard"))
    mr, ms = res.detection.metrics(), std.detection.metrics()
    assert ms["detection_rate"] > 0.9
    assert 5 * mr["false_alarm_rate"] < mr["detection_rate"] < 0.05
    late = sum(int(np.count_nonzero(np.asarray(t) >= 20_000)) for t in res.detection.alarm_ticks.values())
    assert late < 3 * 6 * 10_000 * 1e-3  # after 20 s: alarms at about the false-alarm rate
    assert res.E_at(30) < 0.1 and std.E_at(30) > 10


# ---- CUSUM ---------------------------------------------------------------------------------------


def test_cusum_accumulates_and_restarts(case1_design):
    from phalanx.core.detector import DetectorSystem
    from phalanx.core.detectors.cusum import Cusum, CusumParams

    sys = DetectorSystem.of(1, np.eye(2), 0.001, CusumParams(drift=4.0, threshold=10.0), "given")
    det = Cusum([sys])
    s = det.initial()
    stats, alarms = [], []
    for v in [0.0, 3.0, 3.0, 3.0, 0.0, 0.0]:  # g = 0, 9, 9, 9, 0, 0: S = 0, 5, 10, 15 -> alarm, 0, 0
        st = det.step(s, np.array([[v, 0.0]]))
        s = st.state
        stats.append(float(st.statistic[0]))
        alarms.append(bool(st.alarm[0]))
    assert stats == [0.0, 5.0, 10.0, 15.0, 0.0, 0.0]
    assert alarms == [False, False, False, True, False, False]
    assert Cusum([DetectorSystem.of(1, np.eye(2), 0.001, CusumParams(), "given")]).drift == 4.0  # p + sqrt(2p)


def test_detection_metrics_count_what_they_say():
    from scipy import stats

    det = Detection(
        "chi2",
        [1, 2],
        0.1,
        armed_tick=2,
        ticks=100,
        alarm_ticks={1: np.array([0, 5, *range(60, 70)]), 2: np.array([70])},
        statistic=np.zeros((2, 1)),
        threshold=1.0,
        windows={1: [(5.5, None)], 2: []},
    )
    per = det.per_agent()
    assert per[1]["false_alarms"] == 1 and per[1]["attacked_alarms"] == 10  # tick 0 is before arming
    assert per[1]["quiet_ticks"] == 53 and per[1]["attacked_ticks"] == 45
    assert per[2]["false_alarms"] == 1 and per[2]["quiet_ticks"] == 98 and per[2]["time_to_detect_s"] is None
    p0 = (2 + 1) / (53 + 98 + 1)
    assert det.baseline() == pytest.approx(p0)
    # detected at the j-th alarm after the start (tick 55) at which j alarms in n ticks are rare by chance
    j = next(j for j in range(1, 11) if stats.binom.sf(j - 1, 60 + j - 1 - 55 + 1, p0) < 1e-3)
    assert per[1]["time_to_detect_s"] == pytest.approx((60 + j - 1) * 0.1 - 5.5)
    assert per[1]["first_alarm_delay_s"] == pytest.approx(0.5)
    m = det.metrics()
    assert m["detected"] and m["time_to_detect_s"] == per[1]["time_to_detect_s"]
    assert m["false_alarms"] == 2 and m["false_alarm_rate"] == pytest.approx(2 / (53 + 98))
    assert m["detection_rate"] == pytest.approx(10 / 45)
    again = Detection.from_json(det.to_json())
    assert again.metrics() == m
    # one chance alarm is not a detection; a nominal rate higher than the run's raises the baseline
    lone = Detection("chi2", [1], 0.1, 0, 100, {1: np.array([60])}, np.zeros((1, 1)), 1.0, {1: [(5.5, None)]}, 0.05)
    assert lone.baseline() == 0.05 and lone.metrics()["detected"] is False
    assert lone.metrics()["first_alarm_delay_s"] == pytest.approx(0.5)


# ---- the agents' own logic alarms on the simulator's ticks ---------------------------------------


def test_agent_logic_alarms_on_the_simulators_ticks(case1_design):
    """Every follower's AgentLogic (the process's pure side), fed what netem and the adversary
    would deliver, raises the simulator's alarms tick by tick and reports them in its telemetry."""
    from agents.logic import AgentLogic
    from phalanx.core import wire
    from phalanx.core.attacks import AttackSchedule

    sc = noisy(detector={"kind": "cusum", "params": {"threshold": 8.0}, "start_s": 0.2}, duration_s=1.0)
    d = with_scenario(case1_design, sc)
    dt = sc.timing.dt
    n = int(round(1.0 / dt))
    ref = simulate(d, duration_s=1.0)
    ids = list(sc.follower_ids)
    agents = {i: AgentLogic(sc, d, "resilient", dt, i) for i in ids}
    sched = build_schedule(sc, 1.0)
    seg = sched.topology_per_tick(n + 1)
    exo = LeaderExosystem(np.array(sc.leader_dynamics.A0, float), np.array(sc.leader_dynamics.C0, float), dt)
    xl = np.array([ld.x0 for ld in sc.leaders], float)
    att = {i: AttackSchedule.from_attacks([a for a in sc.attacks if a.agent == i], 2) for i in ids}
    tel: list[wire.TelemetryMsg] = []
    for k in range(n):
        g = d.graphs[sched.names[seg[k]]]
        zeta = {i: agents[i].swarm.zeta(agents[i].z)[0] for i in ids}
        sensors = {i: wire.decode(agents[i].sensor(k, k * dt), wire.SensorMsg) for i in ids}
        for row, i in enumerate(ids):
            inputs = [
                wire.LinkInput(src=j, weight=float(g.adjacency[row, c]), state=zeta[j].tolist())
                for c, j in enumerate(ids)
                if g.adjacency[row, c] > 0
            ] + [
                wire.LinkInput(src=sc.leaders[c].id, weight=float(g.leader_adjacency[row, c]), state=xl[c].tolist())
                for c in range(len(sc.leaders))
                if g.leader_adjacency[row, c] > 0
            ]
            dl = wire.DeliveryMsg(agent=i, tick=k, t=k * dt, topology=sched.names[seg[k]], inputs=inputs)
            yc = np.asarray(sensors[i].y) + att[i].value(k * dt)
            if k % 10 == 0:
                tel.append(wire.decode(agents[i].telemetry(k, k * dt, {}), wire.TelemetryMsg))
            agents[i].step(k * dt, yc, dl)
        xl = exo.step(xl)
    for i in ids:
        tel.append(wire.decode(agents[i].telemetry(n, n * dt, {}), wire.TelemetryMsg))
    from phalanx.core.detection import detection_from_telemetry

    got = detection_from_telemetry(sc, tel, dt=dt, every=10, last_tick=n)
    want = ref.detection
    assert got is not None and want is not None
    assert sum(len(v) for v in want.alarm_ticks.values()) > 10
    for i in ids:
        assert np.array_equal(got.alarm_ticks[i], want.alarm_ticks[i]), i
    both = np.isfinite(want.statistic)
    assert np.array_equal(np.isfinite(got.statistic), both)
    assert np.allclose(got.statistic[both], want.statistic[both], rtol=1e-9, atol=1e-12)
    assert got.metrics() == want.metrics()
    assert math.isclose(got.threshold, 8.0)


def test_the_bank_is_idle_before_it_is_armed(case1_design):
    sc = noisy(detector={"kind": "chi2", "start_s": 0.0105})
    swarm = Swarm(with_scenario(case1_design, sc), "resilient")
    bank = DetectorBank.of(sc, swarm, SensorNoise.of(sc))
    assert bank is not None and bank.armed_tick == 11
    big = np.full((6, 2), 10.0)
    assert not bank.step(10, big).alarm.any() and np.isnan(bank.step(10, big).statistic).all()
    assert bank.step(11, big).alarm.all()


# ---- sweeps --------------------------------------------------------------------------------------


def test_a_sweep_over_detectors_designs_once_and_has_the_columns(tmp_path):
    from phalanx.cli.commands.sweep import Task, run_one
    from phalanx.core.sweep import (
        CERTIFICATE_COLUMNS,
        DETECTION_COLUMNS,
        load_sweep,
        plan_sweep,
        row,
        scenario_data,
        table_columns,
    )

    f = tmp_path / "s.yaml"
    f.write_text(
        "base: paper-case1\n"
        "methods: [resilient, standard]\n"
        "duration_s: 3\n"
        "set:\n"
        "  sensor_noise: {std: [0.05, 0.05]}\n"
        "  detector: {kind: chi2, params: {}, start_s: 1.0}\n"
        "  attacks.*.start_s: 2.0\n"
        "grid:\n"
        "  detector.kind: [chi2, cusum]\n"
        "  sensor_noise.std: [[0.05, 0.05], [0.01, 0.01]]\n"
    )
    plan = plan_sweep(load_sweep(f))
    assert len(plan.runs) == 8 and len(plan.designs) == 1  # neither the noise nor the detector is designed
    d = design(next(iter(plan.designs.values())))
    cert = dict.fromkeys(CERTIFICATE_COLUMNS)
    rows = [
        row(r, run_one(d, Task(r.index, r.run_hash, r.method, r.scenario), "reference"), cert) for r in plan.runs[:4]
    ]
    cols = table_columns(plan.param_names, rows)
    assert all(c in cols for c in ("detected", "time_to_detect_s", "false_alarms")) and set(DETECTION_COLUMNS) <= set(
        cols
    )
    assert [r["detector"] for r in rows] == ["chi2", "chi2", "chi2", "chi2"]
    assert all(r["detected"] for r in rows) and all(r["false_alarms"] >= 0 for r in rows)
    # a scenario without noise or detector keeps the run hash it had before they existed
    assert not {"sensor_noise", "detector"} & set(scenario_data(load_scenario("paper-case1")))
