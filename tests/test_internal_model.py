"""Sinusoid internal models: the resilient estimator carries oscillators for named frequencies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.cli.main import main
from phalanx.core.design import attack_model_matrix, design
from phalanx.core.errors import AssumptionError, ScenarioError
from phalanx.core.frequency import transfer_matrix
from phalanx.core.method import agent_systems
from phalanx.core.scenario import InternalModel, load_scenario, scenario_from_dict
from phalanx.core.simulate import simulate

SINES = [  # the amplified case: 0.2 Hz sines on three agents (bounded derivative)
    {"agent": i, "signal": {"kind": "sine", "amplitude": [0.5 * i, 0.3 * i], "frequency_hz": 0.2, "phase": [0.0, 1.0]}}
    for i in (1, 2, 3)
]


def case1_with(controller: dict, attacks: list[dict], duration_s: float = 60.0) -> dict:
    data = load_scenario("paper-case1").model_dump(mode="json", exclude_none=True)
    data["controller"] = {
        k: v
        for k, v in data["controller"].items()
        if not ("internal_model" in controller and k == "internal_model_degree")
    }
    data["controller"].update(controller)
    data["attacks"] = attacks
    data["timing"] = {"dt": 0.001, "duration_s": duration_s, "sample_s": 0.01}
    return data


@pytest.fixture(scope="module")
def modelled():
    return design(
        scenario_from_dict(
            case1_with(
                {"internal_model": {"degree": 1, "frequencies_hz": [0.2]}},
                SINES
                + [
                    {"agent": 4, "signal": {"kind": "ramp", "slope": [0.4, 0.8]}},
                ],
            )
        )
    )


def test_attack_model_matrix_generates_a_ramp_plus_sine():
    S = attack_model_matrix(InternalModel(degree=1, frequencies_hz=[0.2]))
    w = 2 * math.pi * 0.2
    # χ(t) = expm(S t) χ(0) reproduces ŷ^a = c0 + c1 t + a sin(ωt + φ) with the oscillator state
    # carrying the sinusoid's derivative: u = a ω cos(ωt + φ), v = −a ω sin(ωt + φ)
    c0, c1, a, ph = 0.3, -0.7, 1.3, 0.4
    chi0 = np.array([c0 + a * math.sin(ph), c1, a * w * math.cos(ph), -a * w * math.sin(ph)])
    import scipy.linalg as sla

    for t in (0.5, 2.0, 7.3):
        chi = sla.expm(S * t) @ chi0
        assert chi[0] == pytest.approx(c0 + c1 * t + a * math.sin(w * t + ph), abs=1e-12)


def test_sine_at_a_modelled_frequency_is_rejected(modelled):
    r = simulate(modelled, "resilient")
    assert r.diverged_at is None
    assert r.E_at(60) < 1e-3 * r.E_at(5)
    # the attack estimate follows the injected sine on the attacked agents
    err = np.abs(r.attack_est[:4, -1] - r.attack_true[:4, -1]).max()
    assert err < 1e-3 * np.abs(r.attack_true[:4]).max()
    # and the certificate says why: H(e^{jω dt}) = 0 at 0.2 Hz, not at 0.3 Hz
    for sys in agent_systems(modelled, "resilient"):
        H = transfer_matrix(sys, "resilient", 0.001, np.array([0.2, 0.3]))
        assert np.abs(H[0]).max() < 1e-8 * max(1.0, np.abs(H[1]).max())
        assert np.abs(H[1]).max() > 1e-3


def test_without_the_oscillator_the_same_sines_are_not_rejected():
    d = design(scenario_from_dict(case1_with({}, SINES)))
    r = simulate(d, "resilient")
    assert r.E_at(60) > 0.1 * r.E_at(5)
    g = d.certificate["attack_response"]["resilient"]["1"]
    # 0.2 Hz is near the degree-1 estimator's peak gain on Case 1 (H∞ 13.7 at 0.39 Hz)
    H = transfer_matrix(agent_systems(d, "resilient", [1])[0], "resilient", 0.001, np.array([0.2]))[0]
    assert np.linalg.norm(H, 2) > 5 and g["hinf"] > np.linalg.norm(H, 2)


def test_internal_model_degree_keeps_working():
    a = design(scenario_from_dict(case1_with({"internal_model_degree": 2}, [])))
    b = design(scenario_from_dict(case1_with({"internal_model": {"degree": 2}}, [])))
    for x, y in zip(a.agents, b.agents, strict=True):
        assert x.N.shape == (2, 2, 2)
        np.testing.assert_array_equal(x.N, y.N)
        np.testing.assert_array_equal(x.L_im, y.L_im)
    assert a.certificate["internal_model"] == {"degree": 2, "frequencies_hz": [], "blocks": 2}
    # a scenario written out and read back keeps its internal model
    from phalanx.core.scenario import Scenario

    sc = b.scenario
    again = scenario_from_dict(sc.model_dump(mode="json"))
    assert again.controller.attack_model == sc.controller.attack_model
    osc = scenario_from_dict(case1_with({"internal_model": {"degree": 0, "frequencies_hz": [0.2]}}, []))
    assert Scenario.model_validate(osc.model_dump(mode="json")).controller.attack_model.degree == 0


def test_oscillator_states_are_placed_and_reported(modelled):
    for a in modelled.agents:
        k = a.n + a.p * 4  # x, ŷ^a, r̂, and the oscillator pair
        assert a.N.shape == (3, a.p, a.p)
        poles = np.sort(modelled.agent(a.id).observer_poles["resilient"].real)
        np.testing.assert_allclose(poles, np.sort([-(1.5 + 0.35 * j) for j in range(k)]), atol=1e-6)
    assert all(r["internal_model_observable"] for r in modelled.certificate["agents"])
    assert modelled.certificate["internal_model"]["frequencies_hz"] == [0.2]


def test_an_agent_with_the_modelled_mode_is_unobservable_and_named():
    w = 2 * math.pi * 0.25
    data = {
        "leader_dynamics": {"A0": [[0.0, 1.0], [-1.0, 0.0]], "C0": [[1.0, 0.0], [0.0, 1.0]]},
        "leaders": [{"id": 0, "x0": [1.0, 0.0]}],
        "followers": [
            {
                "id": 7,
                "A": [[0.0, 1.0], [-w * w, 0.0]],
                "B": [[0.0], [1.0]],
                "C": [[1.0, 0.0], [0.0, 1.0]],
                "Ah": [[0.0, 1.0], [-1.0, 0.0]],
                "Ch": [[1.0, 0.0], [0.0, 1.0]],
            },
        ],
        "topologies": {"G1": {"edges": [[0, 7]]}},
        "schedule": {"segments": [["G1", 10.0]]},
        "controller": {"K0": [[1.0, 0.0], [0.0, 1.0]], "internal_model": {"degree": 1, "frequencies_hz": [0.25]}},
    }
    with pytest.raises(
        AssumptionError,
        match=r"agent 7: the internal-model estimator's augmented pair is not observable "
        r".*λ = 0\+1\.571j; A shares a mode",
    ):
        design(scenario_from_dict(data))
    data["controller"]["internal_model"]["frequencies_hz"] = [0.3]
    d = design(scenario_from_dict(data))
    assert d.certificate["agents"][0]["internal_model_observable"] is True


@pytest.mark.parametrize(
    "controller, match",
    [
        ({"internal_model": {"degree": 2}, "internal_model_degree": 1}, "contradicts internal_model.degree"),
        ({"internal_model": {"degree": 1, "frequencies_hz": [0.2, 0.2]}}, "frequencies must be distinct"),
        ({"internal_model": {"degree": 1, "frequencies_hz": [-1.0]}}, "must be finite and > 0"),
        ({"internal_model": {"degree": 0}}, "degree 0 without frequencies"),
    ],
)
def test_bad_internal_models_name_the_field(controller, match):
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(case1_with(controller, []))


def test_bad_internal_model_on_the_command_line_is_one_line(tmp_path, capsys):
    import yaml

    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(case1_with({"internal_model": {"degree": 1, "frequencies_hz": [0.2, 0.2]}}, [])))
    assert main(["design", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller.internal_model.frequencies_hz" in err[0] and "distinct" in err[0]


def test_a_handed_over_design_keeps_the_oscillators(modelled):
    """The design `phalanx up` hands to the processes carries the internal model: same step maps."""
    from phalanx.core.dynamics import Swarm
    from phalanx.core.handoff import design_from_payload, design_payload
    from phalanx.core.sampled import max_stable_dt

    again = design_from_payload(design_payload(modelled), modelled.scenario)
    a, b = Swarm(modelled, "resilient"), Swarm(again, "resilient")
    np.testing.assert_array_equal(a.F, b.F)
    np.testing.assert_array_equal(a.J, b.J)
    assert max_stable_dt(again, "resilient") == max_stable_dt(modelled, "resilient") > 0
